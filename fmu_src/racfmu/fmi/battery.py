"""Reliability battery for any FMI 2.0 co-simulation FMU (``racfmu check --battery FMU``).

The checks need no knowledge of the FMU's variables beyond its modelDescription.xml:
re-use from fresh extraction folders (earlier ones deleted), reset, FMU state round
trips, the FMI 2.0 call sequence, communication points, non-finite inputs, wrong value
references and types, foreign or garbage FMU states, and memory growth over
instantiate/free cycles. Each check runs in a child process of its own, so an FMU that
crashes its host is reported ("crashed the host: signal 11") instead of taking the
battery down. A check returns a list of problems; an empty list is a pass.

What each check demands is what FMI 2.0 (section 2.1.3, the state machine of
co-simulation, and the status semantics) demands: a call that cannot be carried out
returns fmi2Error or fmi2Discard, never fmi2OK; a re-used or reset FMU gives the same
results as a new one.
"""

from __future__ import annotations

import json
import logging
import os
import shutil
import subprocess
import sys
import tempfile
from collections.abc import Callable
from ctypes import byref, c_char, c_size_t, c_void_p
from pathlib import Path
from typing import Any

logger = logging.getLogger(__name__)

#: Steps of the short runs the checks compare.
STEPS = 20
#: Instantiate/free cycles of the leak check and the allowed growth per cycle.
LEAK_CYCLES = 500
LEAK_LIMIT_BYTES = 1024


class _Run:
    """One extraction of the FMU and one FMU2Slave on it, with a status-returning API."""

    def __init__(self, fmu: Path, work: Path, name: str = "battery") -> None:
        from fmpy import extract, read_model_description
        from fmpy.fmi2 import FMU2Slave

        self.md = read_model_description(str(fmu))
        self.dir = Path(extract(str(fmu), unzipdir=str(work / name)))
        cs = self.md.coSimulation
        self.messages: list[str] = []

        def log(_env: Any, _inst: Any, status: int, _cat: Any, msg: bytes) -> None:
            self.messages.append(msg.decode(errors="replace") if msg else "")

        self.slave = FMU2Slave(guid=self.md.guid, unzipDirectory=str(self.dir),
                               modelIdentifier=cs.modelIdentifier, instanceName=name)
        self._log = log
        self._callbacks: Any = None
        de = self.md.defaultExperiment
        self.h = float(de.stepSize) if de is not None and de.stepSize else 1e-3
        self.t0 = float(de.startTime) if de is not None and de.startTime else 0.0

    def instantiate(self) -> None:
        from racfmu.cosim import logging_callbacks

        # the FMU's messages go to self.messages (fmpy would print them)
        if self._callbacks is None:
            self._callbacks = logging_callbacks(self._log)
        cb = self._callbacks
        self.slave.instantiate(callbacks=cb, loggingOn=False)

    def raw(self, name: str, *args: Any) -> int:
        """Call fmi2<name> of the binary directly and return its status (no exception)."""
        # fmpy's wrappers raise on a non-OK status; the binary's function (with the
        # argtypes fmpy gave it) returns the status
        return int(getattr(self.slave.dll, f"fmi2{name}")(self.slave.component, *args))

    def inputs(self) -> list[Any]:
        return [v for v in self.md.modelVariables if v.causality == "input" and v.type == "Real"]

    def outputs(self) -> list[Any]:
        return [v for v in self.md.modelVariables
                if v.causality == "output" and v.type == "Real"]

    def init(self) -> None:
        s = self.slave
        s.setupExperiment(startTime=self.t0)
        s.enterInitializationMode()
        s.exitInitializationMode()

    def run(self, steps: int, k0: int = 0) -> list[list[float]]:
        """doStep ``steps`` times from step k0 and return the outputs after each."""
        vrs = [v.valueReference for v in self.outputs()]
        rows = []
        for k in range(k0, k0 + steps):
            self.slave.doStep(self.t0 + k * self.h, self.h)
            rows.append(list(self.slave.getReal(vrs)) if vrs else [])
        return rows

    def free(self) -> None:
        try:
            self.slave.terminate()
        except Exception:  # noqa: BLE001 - a check may have left it in any state
            logger.debug("terminate failed", exc_info=True)
        self.slave.freeInstance()


def _fresh_run(fmu: Path, work: Path, name: str) -> list[list[float]]:
    r = _Run(fmu, work, name)
    r.instantiate()
    r.init()
    rows = r.run(STEPS)
    r.free()
    shutil.rmtree(r.dir, ignore_errors=True)
    return rows


# ---------------------------------------------------------------- the checks
def check_reuse(fmu: Path, work: Path) -> list[str]:
    """Three runs, each from a new extraction folder, the earlier folders deleted."""
    runs = [_fresh_run(fmu, work, f"reuse{i}") for i in range(3)]
    return [f"re-use: run {i + 1} differs from run 1 (earlier extraction folder deleted)"
            for i in (1, 2) if runs[i] != runs[0]]


def check_reset(fmu: Path, work: Path) -> list[str]:
    """fmi2Reset, then the same run again: the same results."""
    r = _Run(fmu, work, "reset")
    r.instantiate()
    r.init()
    first = r.run(STEPS)
    r.slave.reset()
    r.init()
    second = r.run(STEPS)
    r.free()
    return [] if first == second else ["reset: the run after fmi2Reset differs from the first"]


def check_state(fmu: Path, work: Path) -> list[str]:
    """get/set FMU state and serialize/deserialize round trips give the same continuation."""
    r = _Run(fmu, work, "state")
    cs = r.md.coSimulation
    if not cs.canGetAndSetFMUstate:
        return []
    r.instantiate()
    r.init()
    r.run(5)
    state = r.slave.getFMUstate()
    a = r.run(10, 5)
    r.slave.setFMUstate(state)
    b = r.run(10, 5)
    problems = [] if a == b else ["FMU state: continuation after fmi2SetFMUstate differs"]
    if cs.canSerializeFMUstate:
        data = r.slave.serializeFMUstate(state)
        state2 = r.slave.deSerializeFMUstate(data)
        r.slave.setFMUstate(state2)
        c = r.run(10, 5)
        if c != a:
            problems.append("FMU state: continuation after a serialize round trip differs")
        r.slave.freeFMUstate(state2)
    r.slave.freeFMUstate(state)
    r.free()
    return problems


def check_sequence(fmu: Path, work: Path) -> list[str]:
    """Calls the FMI 2.0 state machine forbids must not return fmi2OK."""
    problems = []
    r = _Run(fmu, work, "sequence")
    r.instantiate()
    if r.raw("DoStep", r.t0, r.h, 1) == 0:
        problems.append("call sequence: fmi2DoStep before initialization returned fmi2OK")
    r.init()
    r.run(2)
    if r.raw("Terminate") != 0:
        problems.append("call sequence: fmi2Terminate after steps did not return fmi2OK")
    if r.raw("DoStep", r.t0 + 2 * r.h, r.h, 1) == 0:
        problems.append("call sequence: fmi2DoStep after fmi2Terminate returned fmi2OK")
    if r.raw("EnterInitializationMode") == 0:
        problems.append("call sequence: fmi2EnterInitializationMode after fmi2Terminate "
                        "returned fmi2OK")
    r.slave.freeInstance()
    return problems


def check_time(fmu: Path, work: Path) -> list[str]:
    """A skipped or repeated communication point must not return fmi2OK."""
    problems = []
    r = _Run(fmu, work, "time")
    r.instantiate()
    r.init()
    r.run(1)
    t1 = r.t0 + r.h
    if r.raw("DoStep", t1 + 5 * r.h, r.h, 1) == 0:
        problems.append(f"communication point: fmi2DoStep at t = {t1 + 5 * r.h:g} after a "
                        f"step to t = {t1:g} (a skipped point) returned fmi2OK")
    if r.raw("DoStep", r.t0, r.h, 1) == 0:
        problems.append(f"communication point: fmi2DoStep repeating t = {r.t0:g} returned "
                        "fmi2OK")
    for h in (0.0, -r.h, float("nan")):
        if r.raw("DoStep", t1, h, 1) == 0:
            problems.append(f"communication point: fmi2DoStep with step size {h} returned "
                            "fmi2OK")
    r.free()
    return problems


def check_nonfinite(fmu: Path, work: Path) -> list[str]:
    """A NaN or infinite input must give a non-OK status at setReal or at the next doStep."""
    from ctypes import c_double, c_uint

    problems = []
    r = _Run(fmu, work, "nonfinite")
    r.instantiate()
    r.init()
    r.run(1)
    t = r.t0 + r.h
    for v in r.inputs():
        for bad in (float("nan"), float("inf")):
            state = r.slave.getFMUstate() if r.md.coSimulation.canGetAndSetFMUstate else None
            st = r.raw("SetReal", (c_uint * 1)(v.valueReference), 1, (c_double * 1)(bad))
            if st == 0:
                out = [o.valueReference for o in r.outputs()]
                st = max(r.raw("GetReal", (c_uint * len(out))(*out), len(out),
                               (c_double * len(out))()) if out else 0,
                         r.raw("DoStep", t, r.h, 1))
            if st == 0:
                problems.append(f"non-finite input: {v.name} = {bad} accepted with fmi2OK")
            if state is not None:
                r.slave.setFMUstate(state)
                r.slave.freeFMUstate(state)
    r.free()
    return problems


def check_references(fmu: Path, work: Path) -> list[str]:
    """Unknown value references and wrong types must not return fmi2OK."""
    from ctypes import c_double, c_int, c_uint

    problems = []
    r = _Run(fmu, work, "refs")
    r.instantiate()
    used = {v.valueReference for v in r.md.modelVariables}
    unknown = max(used) + 1000
    one = (c_uint * 1)(unknown)
    if r.raw("SetReal", one, 1, (c_double * 1)(0.0)) == 0:
        problems.append(f"value references: fmi2SetReal on unknown reference {unknown} "
                        "returned fmi2OK")
    if r.raw("GetReal", one, 1, (c_double * 1)()) == 0:
        problems.append(f"value references: fmi2GetReal on unknown reference {unknown} "
                        "returned fmi2OK")
    ints = [v for v in r.md.modelVariables if v.type == "Integer"]
    reals = [v for v in r.md.modelVariables if v.type == "Real"]
    if ints and reals:
        iv = (c_uint * 1)(ints[0].valueReference)
        if r.raw("SetReal", iv, 1, (c_double * 1)(1.0)) == 0:
            problems.append(f"types: fmi2SetReal on Integer {ints[0].name} returned fmi2OK")
        rv = (c_uint * 1)(reals[0].valueReference)
        if r.raw("GetInteger", rv, 1, (c_int * 1)()) == 0:
            problems.append(f"types: fmi2GetInteger on Real {reals[0].name} returned fmi2OK")
    r.init()
    fixed = [v for v in r.md.modelVariables
             if v.causality == "parameter" and v.variability == "fixed" and v.type == "Real"]
    if fixed:
        vr = (c_uint * 1)(fixed[0].valueReference)
        if r.raw("SetReal", vr, 1, (c_double * 1)(float(fixed[0].start or 0.0))) == 0:
            problems.append(f"causality: fmi2SetReal on fixed parameter {fixed[0].name} after "
                            "initialization returned fmi2OK (FMI 2.0 forbids it)")
    outs = r.outputs()
    if outs:
        vr = (c_uint * 1)(outs[0].valueReference)
        if r.raw("SetReal", vr, 1, (c_double * 1)(0.0)) == 0:
            problems.append(f"causality: fmi2SetReal on output {outs[0].name} after "
                            "initialization returned fmi2OK")
    r.free()
    return problems


def check_foreign_state(fmu: Path, work: Path) -> list[str]:
    """Garbage serialized states and states of another instance must not return fmi2OK."""
    r = _Run(fmu, work, "foreign")
    cs = r.md.coSimulation
    if not cs.canGetAndSetFMUstate:
        return []
    problems = []
    r.instantiate()
    r.init()
    r.run(2)
    if cs.canSerializeFMUstate:
        for what, data in (("random bytes", bytes(range(256)) * 4), ("empty", b"")):
            buf = (c_char * max(1, len(data))).from_buffer_copy(data or b"\0")
            out = c_void_p()
            st = r.raw("DeSerializeFMUstate", buf, c_size_t(len(data)), byref(out))
            if st == 0:
                problems.append(f"FMU state: fmi2DeSerializeFMUstate of {what} returned "
                                "fmi2OK")
        good = r.slave.serializeFMUstate(r.slave.getFMUstate())
        cut = bytes(good[: len(good) // 2])
        buf = (c_char * len(cut)).from_buffer_copy(cut)
        out = c_void_p()
        if r.raw("DeSerializeFMUstate", buf, c_size_t(len(cut)), byref(out)) == 0:
            problems.append("FMU state: fmi2DeSerializeFMUstate of a truncated state "
                            "returned fmi2OK")
    other = _Run(fmu, work, "foreign2")
    other.instantiate()
    other.init()
    theirs = other.slave.getFMUstate()
    st = r.raw("SetFMUstate", theirs)
    if st == 0:
        # FMI 2.0 defines an FMU state per instance; accepting another's is lenient, not
        # wrong, as long as the result equals that instance's continuation
        mine = r.run(3, 0)
        other.slave.setFMUstate(theirs)
        if mine != other.run(3, 0):
            problems.append("FMU state: a state of another instance was accepted but the "
                            "continuation differs from that instance's")
    other.slave.freeFMUstate(theirs)
    other.free()
    r.free()
    return problems


def check_leak(fmu: Path, work: Path) -> list[str]:
    """Memory growth per instantiate/free cycle: RSS over LEAK_CYCLES cycles.

    The cycles run on one loaded binary (instantiate, initialize, one step, terminate,
    free), so that the figure is the FMU's own: reloading the library each time, as
    fmpy's simulate_fmu does, adds about 2 KB per cycle of fmpy and loader overhead even
    for an FMU written in C (measured with tests/c_fmu/sloppy.c).
    """
    r = _Run(fmu, work, "leak")

    def cycle() -> None:
        r.instantiate()
        r.init()
        r.slave.doStep(r.t0, r.h)
        r.slave.terminate()
        r.slave.fmi2FreeInstance(r.slave.component)  # fmpy's freeInstance also unloads

    for _ in range(30):  # warm up caches and allocator pools
        cycle()
    before = rss_bytes()
    for _ in range(LEAK_CYCLES):
        cycle()
    per = (rss_bytes() - before) / LEAK_CYCLES
    limit = float(os.environ.get("RACFMU_LEAK_LIMIT", LEAK_LIMIT_BYTES))
    if per > limit:
        return [f"memory: {per:.0f} bytes per instantiate/free cycle over {LEAK_CYCLES} "
                f"cycles (limit {limit:g})"]
    return []


def rss_bytes() -> int:
    """Resident set size of this process (Linux /proc)."""
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")


CHECKS: dict[str, Callable[[Path, Path], list[str]]] = {
    "reuse": check_reuse, "reset": check_reset, "state": check_state,
    "sequence": check_sequence, "time": check_time, "nonfinite": check_nonfinite,
    "references": check_references, "foreign-state": check_foreign_state,
    "leak": check_leak,
}


def _run_one(name: str, fmu: Path) -> list[str]:
    with tempfile.TemporaryDirectory(prefix="racfmu_battery_") as tmp:
        try:
            return CHECKS[name](fmu, Path(tmp))
        except Exception as exc:  # noqa: BLE001 - a failed call is a finding of the check
            return [f"{name}: {type(exc).__name__}: {exc}"]


def run_battery(fmu: Path, checks: list[str] | None = None,
                timeout: float = 300.0) -> list[str]:
    """Run the battery on ``fmu``, each check in a child process; return the problems."""
    from fmpy import read_model_description

    fmu = Path(fmu).resolve()
    try:
        md = read_model_description(str(fmu))
    except Exception as exc:  # noqa: BLE001 - fmpy raises plain exceptions for bad files
        first = str(exc).strip().splitlines()
        return [f"{fmu.name}: not a readable FMU: {' '.join(first[:2])[:300]}"]
    if md.fmiVersion != "2.0" or md.coSimulation is None:
        return [f"{fmu.name}: the battery checks FMI 2.0 co-simulation FMUs only"]
    problems: list[str] = []
    for name in checks or list(CHECKS):
        cmd = [sys.executable, "-m", "racfmu.fmi.battery", name, str(fmu)]
        try:
            res = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout)
        except subprocess.TimeoutExpired:
            problems.append(f"{fmu.name}: {name}: no answer within {timeout:g} s")
            continue
        lines = res.stdout.strip().splitlines()
        if res.returncode < 0:
            problems.append(f"{fmu.name}: {name}: crashed the host: signal {-res.returncode}")
        elif res.returncode != 0 or not lines:
            tail = (res.stderr.strip().splitlines() or [f"exit {res.returncode}"])[-1]
            problems.append(f"{fmu.name}: {name}: the check could not run: {tail[:200]}")
        else:
            problems += [f"{fmu.name}: {p}" for p in json.loads(lines[-1])]
    return problems


if __name__ == "__main__":  # a child process of run_battery
    print(json.dumps(_run_one(sys.argv[1], Path(sys.argv[2]))))
