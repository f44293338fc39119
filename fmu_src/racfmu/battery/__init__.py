"""Reliability battery for any FMI 2.0 or 3.0 FMU, co-simulation and Model Exchange
(``racfmu check --battery``).

The checks need nothing beyond the FMU's modelDescription.xml: re-use from fresh extraction
folders (earlier ones deleted), reset, FMU state round trips, the call sequence,
communication points, non-finite inputs, wrong value references and types, foreign or
garbage FMU states, and the heap allocated per instantiate/free cycle.

**Strict state machine.** Every probe that provokes an error does it on an instance of its
own, which is then only freed: after an error status the standard allows only the getters,
reset and free (FMI 2.0 section 2.1.3; FMI 3.0, *Status Returned by Functions*), and the
battery makes no other call the state machine forbids except the one illegal call it probes.

**Levels.** A finding is an ``error`` when the standard forbids what happened (it names the
rule and its section) and a ``warning`` when it is advice beyond the standard (a NaN input
accepted, garbage bytes accepted as a state, an FMU without co-simulation, not checked). A
check that fails in the battery itself (an exception, a time limit) keeps the findings
collected before it and adds a ``battery`` finding: never a verdict about the FMU.

**Harness.** Each check runs in a child process of its own (an FMU that crashes its host is
reported, "crashed the host: signal 11"); the child sends its findings in a file of its own,
so an FMU that prints on stdout cannot garble them (its output is kept and shown with
``--verbose``); each check has a time limit, and one that hits it says which FMI call it was
in; an instantiation that fails quotes the FMU's own last log message.

The room stands alone: it imports nothing of racfmu but itself and :mod:`racfmu.errors`
(and fmpy), so that it can be read and used without the rest.

- :mod:`~racfmu.battery.host`: what any host of an FMU needs (its archive extracted within
  caps, the FMI 2.0 logging callbacks);
- :mod:`~racfmu.battery.instance`: one instance of the FMU under test, and what the checks of
  one FMU share;
- one module per check: :mod:`~racfmu.battery.reset` (re-use, reset),
  :mod:`~racfmu.battery.state`, :mod:`~racfmu.battery.sequence`,
  :mod:`~racfmu.battery.timeline` (communication points), :mod:`~racfmu.battery.values`,
  :mod:`~racfmu.battery.leak`, :mod:`~racfmu.battery.model_exchange` (the Model Exchange
  checks and the directional derivatives);
- :mod:`~racfmu.battery.harness`: a child process per check (``python -m racfmu.battery``),
  time limits, the output cap;
- :mod:`~racfmu.battery.report`: the formats (text, JUnit, JSON).
"""

from racfmu.battery.harness import CHECKS, run_battery, run_check
from racfmu.battery.instance import CheckResult, Finding
from racfmu.battery.report import counts, failed, findings_of, text_lines, write_json, write_junit

__all__ = ["CHECKS", "CheckResult", "Finding", "counts", "failed", "findings_of", "run_battery",
           "run_check", "text_lines", "write_json", "write_junit"]
