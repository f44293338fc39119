"""pytest plugin of ``make mutation`` only: run the cheapest tests first.

mutmut runs a mutant's tests with ``-x`` in an arbitrary order; killing it with a
millisecond closed-form test before a test that needs the whole design (the session
fixture ``design``, seconds of SDP solves) is what keeps the run within its time budget.
Order: tests without the ``design`` fixture first, then by the call time mutmut measured.

A known limit: ``design`` is a session fixture, and mutmut credits a function only to the
tests during which it ran, so a design mutant is run against the first test that asked for
the design and the tests that call the design functions themselves, not against every test
that reads the fixture (a per-test design was tried: the design part alone had done 500
of its 1383 mutants after 13 minutes). The score is therefore conservative: a mutant
reported as surviving may be killed by a test that mutmut did not run for it.
"""

from __future__ import annotations

import json
from pathlib import Path

_STATS = Path("mutmut-stats.json")  # mutmut runs the tests from inside mutants/


def pytest_collection_modifyitems(session, config, items):  # noqa: ARG001
    try:
        durations = json.loads(_STATS.read_text())["duration_by_test"]
    except (OSError, ValueError, KeyError):
        return  # the stats run itself: nothing measured yet
    items.sort(key=lambda it: ("design" in it.fixturenames, durations.get(it.nodeid, 0.0)))

