"""Reliability battery for any FMI 2.0 or 3.0 co-simulation FMU (``racfmu check --battery``).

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
"""

from __future__ import annotations

import ctypes
import functools
import gc
import json
import logging
import math
import os
import shutil
import subprocess
import sys
import tempfile
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

logger = logging.getLogger(__name__)

#: Steps of the short runs the checks compare.
STEPS = 20
#: The leak check: warm-up cycles, then windows of cycles (the growth per cycle is the
#: least of the windows': a loss recurs in every window, a cache or allocator pool that
#: fills up does not), and the growth allowed per cycle [bytes].
LEAK_WARMUP = 100
LEAK_WINDOWS = 4
LEAK_CYCLES = 250
LEAK_LIMIT_BYTES = 64
#: A steady loss: the heap grows by the same number of bytes in at least this share of
#: a window's cycles (one block lost per cycle, as a free that forgets the instance).
STEADY_SHARE = 0.9
#: Seconds a check may take.
CHECK_TIMEOUT = 300.0
#: Seconds one FMI call may take before it counts as a hang of the FMU (--call-timeout).
CALL_TIMEOUT = 10.0
#: Bytes of an FMU's own output (stdout and stderr) kept per check: the last ones.
OUTPUT_CAP = 64 * 1024
#: Seconds a doStep with a NaN step size may take before it counts as a hang.
NAN_STEP_TIMEOUT = 5.0
LEVELS = ("error", "warning", "battery")

#: The rules the findings cite: FMI 2.0 by section number, FMI 3.0 by section title.
RULES = {
    2: {"status": "FMI 2.0 section 2.1.3, status returned by functions",
        "instance": "FMI 2.0 section 2.1.5, fmi2Instantiate / fmi2FreeInstance",
        "reset": "FMI 2.0 section 2.1.6, fmi2Reset",
        "values": "FMI 2.0 section 2.1.7, getting and setting variable values",
        "state": "FMI 2.0 section 2.1.8, getting and setting the complete FMU state",
        "step": "FMI 2.0 section 4.2.2, fmi2DoStep",
        "sequence": "FMI 2.0 section 4.2.4, the co-simulation state machine"},
    3: {"status": "FMI 3.0, Status Returned by Functions",
        "instance": "FMI 3.0, fmi3InstantiateCoSimulation / fmi3FreeInstance",
        "reset": "FMI 3.0, fmi3Reset",
        "values": "FMI 3.0, Getting and Setting Variable Values",
        "state": "FMI 3.0, Getting and Setting the Complete FMU State",
        "step": "FMI 3.0, fmi3DoStep",
        "sequence": "FMI 3.0, State Machine for Co-Simulation"},
}


@dataclass(frozen=True)
class Finding:
    """One result of the battery about one FMU."""

    fmu: str
    check: str
    level: str  # error | warning | battery
    message: str
    rule: str = ""

    def line(self) -> str:
        """The finding as the CLI prints it."""
        rule = f" [{self.rule}]" if self.rule else ""
        return f"{self.fmu}: {self.check}: {self.level}: {self.message}{rule}"


@dataclass
class CheckResult:
    """What one check of one FMU gave: findings, measurements, the FMU's own output."""

    fmu: str
    check: str
    findings: list[Finding] = field(default_factory=list)
    measured: dict[str, Any] = field(default_factory=dict)
    output: str = ""
    seconds: float = 0.0


class BatteryError(RuntimeError):
    """The battery could not carry out a step (reported at the ``battery`` level)."""


# ---------------------------------------------------------------- one instance
class _Fmu:
    """One instance of an FMI 2.0 or 3.0 co-simulation FMU through its binary's own
    functions: every status returned (never raised), every log message kept, the current
    call written where the parent can read it when a time limit strikes.
    """

    def __init__(self, ctx: _Context, name: str, unzip: Path | None = None) -> None:
        from fmpy import fmi2, fmi3

        self.ctx, self.md, self.v = ctx, ctx.md, ctx.version
        self.dir = unzip or ctx.unzip
        self.name = name
        #: this instance's log messages (FMI 2.0: formatted by fmpy's variadic proxy)
        self.messages: list[str] = ctx.logs.setdefault(name, [])
        cs = self.md.coSimulation
        kw = dict(guid=self.md.guid, unzipDirectory=str(self.dir),
                  modelIdentifier=cs.modelIdentifier, instanceName=name)
        self.slave = fmi2.FMU2Slave(**kw) if self.v == 2 else fmi3.FMU3Slave(**kw)
        self.dll = self.slave.dll
        self.c: Any = None

    # -- bookkeeping
    def f(self, name: str) -> Callable[..., Any]:
        """The FMU's function fmi2/3<name>, noted as in progress while it runs."""
        fn = getattr(self.dll, f"fmi{self.v}{name}")
        call, at = f"fmi{self.v}{name}", self.ctx.at

        def noted(*args: Any) -> Any:
            at(call)
            r = fn(*args)
            at("")
            return r

        return noted

    def last_message(self) -> str:
        return " ".join(self.messages[-1].split())[:300] if self.messages else "(none)"

    # -- life cycle
    def instantiate(self) -> None:
        """Instantiate, or raise BatteryError quoting the FMU's last log message."""
        self.ctx.at(f"fmi{self.v}Instantiate")
        try:
            if self.v == 2:
                self.slave.instantiate(callbacks=self.ctx.callbacks(),
                                       loggingOn=self.ctx.logging)
            else:
                def log3(_e: Any, status: int, _c: Any, msg: bytes) -> None:
                    self.messages.append(msg.decode(errors="replace") if msg else "")

                self.slave.instantiate(loggingOn=self.ctx.logging, logMessage=log3)
        except Exception:  # noqa: BLE001 - fmpy raises a plain Exception on NULL
            raise BatteryError(f"fmi{self.v}Instantiate returned NULL; the FMU's last "
                               f"message: {self.last_message()}") from None
        self.ctx.at("")
        self.c = self.slave.component

    def enter_init(self) -> int:
        t0 = self.ctx.t0
        if self.v == 2:
            st = self.f("SetupExperiment")(self.c, 0, 0.0, t0, 0, 0.0)
            return st if st > 1 else max(st, self.f("EnterInitializationMode")(self.c))
        return self.f("EnterInitializationMode")(self.c, False, 0.0, t0, False, 0.0)

    def exit_init(self) -> int:
        return self.f("ExitInitializationMode")(self.c)

    def init(self) -> None:
        """Initialize with the defaults, or raise BatteryError (a step every check needs)."""
        st = self.enter_init()
        if st <= 1:
            st = self.exit_init()
        if st > 1:
            raise BatteryError(f"initialization with the FMU's defaults returned status {st}: "
                               f"{self.last_message()}")

    def step(self, t: float, h: float) -> int:
        if self.v == 2:
            return self.f("DoStep")(self.c, t, h, 1)
        a, b, e, last = ctypes.c_bool(), ctypes.c_bool(), ctypes.c_bool(), ctypes.c_double()
        return self.f("DoStep")(self.c, t, h, True, ctypes.byref(a), ctypes.byref(b),
                                ctypes.byref(e), ctypes.byref(last))

    def terminate(self) -> int:
        return self.f("Terminate")(self.c)

    def reset(self) -> int:
        return self.f("Reset")(self.c)

    def free(self) -> None:
        if self.c is not None:
            self.f("FreeInstance")(self.c)
            self.c = None

    # -- values
    def _real(self) -> str:
        return "Real" if self.v == 2 else "Float64"

    def get_real(self, vrs: list[int]) -> tuple[int, list[float]]:
        n = len(vrs)
        buf = (ctypes.c_double * max(n, 1))()
        args = (self.c, (ctypes.c_uint32 * max(n, 1))(*vrs), n, buf) + \
            (() if self.v == 2 else (n,))
        return self.f(f"Get{self._real()}")(*args), list(buf)[:n]

    def set_real(self, vrs: list[int], values: list[float]) -> int:
        n = len(vrs)
        args = (self.c, (ctypes.c_uint32 * n)(*vrs), n, (ctypes.c_double * n)(*values)) + \
            (() if self.v == 2 else (n,))
        return self.f(f"Set{self._real()}")(*args)

    def get_int(self, vr: int) -> int:
        fn = "GetInteger" if self.v == 2 else "GetInt32"
        args = (self.c, (ctypes.c_uint32 * 1)(vr), 1, (ctypes.c_int32 * 1)()) + \
            (() if self.v == 2 else (1,))
        return self.f(fn)(*args)

    # -- FMU states
    def _S(self) -> str:
        return "FMUstate" if self.v == 2 else "FMUState"

    def get_state(self) -> tuple[int, ctypes.c_void_p]:
        st = ctypes.c_void_p()
        return self.f(f"Get{self._S()}")(self.c, ctypes.byref(st)), st

    def set_state(self, st: ctypes.c_void_p) -> int:
        return self.f(f"Set{self._S()}")(self.c, st)

    def free_state(self, st: ctypes.c_void_p) -> int:
        return self.f(f"Free{self._S()}")(self.c, ctypes.byref(st))

    def serialize(self, st: ctypes.c_void_p) -> tuple[int, bytes]:
        n = ctypes.c_size_t()
        s = self.f(f"Serialized{self._S()}Size")(self.c, st, ctypes.byref(n))
        if s > 1:
            return s, b""
        byte = ctypes.c_char if self.v == 2 else ctypes.c_ubyte
        buf = (byte * max(n.value, 1))()
        return self.f(f"Serialize{self._S()}")(self.c, st, buf, n), bytes(buf)[: n.value]

    def deserialize(self, data: bytes) -> tuple[int, ctypes.c_void_p]:
        byte = ctypes.c_char if self.v == 2 else ctypes.c_ubyte
        buf = (byte * max(len(data), 1)).from_buffer_copy(data or b"\0")
        out = ctypes.c_void_p()
        fn = "DeSerializeFMUstate" if self.v == 2 else "DeserializeFMUState"
        return self.f(fn)(self.c, buf, ctypes.c_size_t(len(data)), ctypes.byref(out)), out

    # -- runs
    def run(self, steps: int, k0: int = 0) -> list[list[float]]:
        """DoStep ``steps`` times from step k0; the Real outputs after each (an error status
        is the battery's failure: the check's preconditions do not hold).
        """
        vrs = [v.valueReference for v in self.ctx.outputs]
        rows = []
        for k in range(k0, k0 + steps):
            st = self.step(self.ctx.t0 + k * self.ctx.h, self.ctx.h)
            if st > 1:
                raise BatteryError(f"doStep at t = {self.ctx.t0 + k * self.ctx.h:g} returned "
                                   f"status {st}: {self.last_message()}")
            st, vals = self.get_real(vrs) if vrs else (0, [])
            if st > 1:
                t_end = self.ctx.t0 + (k + 1) * self.ctx.h
                raise BatteryError(f"getting the outputs at t = {t_end:g} returned status "
                                   f"{st}: {self.last_message()}")
            rows.append(vals)
        return rows


class _Context:
    """What the checks of one FMU share: its description, one extraction, the findings."""

    def __init__(self, fmu: Path, work: Path, check: str, where: Path | None) -> None:
        from fmpy import read_model_description

        from racfmu.ssp import extract_fmu

        self.fmu, self.work, self.check = fmu, work, check
        self.md = read_model_description(str(fmu))
        self.version = 2 if self.md.fmiVersion.startswith("2") else 3
        self.rules = RULES[self.version]
        self.unzip = extract_fmu(fmu, work / "fmu", fmu.name)  # (the SSP reader's caps)
        de = self.md.defaultExperiment
        self.h = float(de.stepSize) if de is not None and de.stepSize else 1e-3
        self.t0 = float(de.startTime) if de is not None and de.startTime else 0.0
        #: the scalar Real (Float64) variables (FMI 3.0 arrays are left out: their values
        #: need the dimensions' sizes)
        self.scalars = [v for v in self.md.modelVariables if v.type in ("Real", "Float64")
                        and not getattr(v, "dimensions", None)]
        self.outputs = [v for v in self.scalars if v.causality == "output"]
        self.inputs = [v for v in self.scalars if v.causality == "input"]
        self.result = CheckResult(fmu.name, check)
        #: an instance was left in a call that never returned: the child exits at once
        self.abandoned = False
        #: loggingOn of the instances (off for the leak check: an FMU may keep its log)
        self.logging = check != "leak"
        #: instance name -> its log messages
        self.logs: dict[str, list[str]] = {}
        self._callbacks: Any = None
        self._where = os.open(where, os.O_WRONLY | os.O_CREAT) if where else None

    def callbacks(self) -> Any:
        """The fmi2CallbackFunctions of every FMI 2.0 instance of this check: the FMU's
        printf-style messages formatted by fmpy's native proxy (ctypes cannot take the
        variadic arguments), each kept under its instance's name.
        """
        if self._callbacks is None:
            from racfmu.fmi.callbacks import logging_callbacks

            def log(_e: Any, inst: bytes, status: int, _c: Any, msg: bytes) -> None:
                name = inst.decode(errors="replace") if inst else ""
                self.logs.setdefault(name, []).append(msg.decode(errors="replace")
                                                      if msg else "")

            cb = logging_callbacks(log)
            try:
                from fmpy.logging import addLoggerProxy

                addLoggerProxy(ctypes.byref(cb))
            except (ImportError, OSError, AttributeError) as exc:  # (messages unformatted)
                logger.debug("fmpy's logger proxy is not available: %s", exc)
            self._callbacks = cb
        return self._callbacks

    def at(self, call: str) -> None:
        """Note the FMI call about to be made, or "" when it returned (read by the parent:
        the call in progress for longer than the call limit is a hang).
        """
        if self._where is not None:
            data = call.encode()[:120].ljust(120)
            os.pwrite(self._where, data, 0)

    def error(self, rule: str, message: str) -> None:
        self.result.findings.append(Finding(self.fmu.name, self.check, "error", message,
                                            self.rules[rule]))

    def warning(self, message: str) -> None:
        self.result.findings.append(Finding(self.fmu.name, self.check, "warning", message))

    def fresh(self, name: str, init: bool = True, steps: int = 0) -> _Fmu:
        """A new instance (initialized, and stepped ``steps`` times)."""
        x = _Fmu(self, name)
        x.instantiate()
        if init:
            x.init()
            if steps:
                x.run(steps)
        return x

    def fn(self, name: str) -> str:
        return f"fmi{self.version}{name}"


# ---------------------------------------------------------------- the checks
def check_reuse(ctx: _Context) -> None:
    """Three runs, each from a new extraction folder, the earlier folders deleted."""
    runs = []
    for i in range(3):
        d = ctx.work / f"reuse{i}"
        shutil.copytree(ctx.unzip, d)
        x = _Fmu(ctx, f"reuse{i}", unzip=d)
        x.instantiate()
        x.init()
        runs.append(x.run(STEPS))
        x.terminate()
        x.free()
        shutil.rmtree(d, ignore_errors=True)
    for i in (1, 2):
        if runs[i] != runs[0]:
            ctx.error("instance", f"run {i + 1} differs from run 1 (a new instance from a new "
                      "extraction folder, the earlier one deleted)")


def _continuation(ctx: _Context, x: _Fmu, rule: str, after: str, steps: int, k0: int
                  ) -> list[list[float]] | None:
    """The run after a restore or a reset; a doStep that fails there is the FMU's error (the
    restored point is the one the battery steps from), not the battery's.
    """
    try:
        return x.run(steps, k0)
    except BatteryError as exc:
        ctx.error(rule, f"after {after}, stepping on from the restored point failed ({exc})")
        return None


def check_reset(ctx: _Context) -> None:
    """fmi*Reset, then the same run again: the same results."""
    x = ctx.fresh("reset")
    first = x.run(STEPS)
    st = x.reset()
    if st > 1:
        ctx.error("reset", f"{ctx.fn('Reset')} after a run returned status {st}")
        x.free()
        return
    # after fmi*Reset the FMU is in the state that instantiation leaves (FMI 2.0 section
    # 2.1.6): a call the standard allows there that the FMU refuses is the FMU's error
    try:
        x.init()
    except BatteryError as exc:
        calls = (f"{ctx.fn('SetupExperiment')} / {ctx.fn('EnterInitializationMode')}"
                 if ctx.version == 2 else ctx.fn("EnterInitializationMode"))
        ctx.error("reset", f"after {ctx.fn('Reset')} returned OK, the FMU refused {calls} "
                  f"and {ctx.fn('ExitInitializationMode')}, which the standard allows in the "
                  f"state instantiation leaves ({exc})")
        x.free()
        return
    again = _continuation(ctx, x, "reset", ctx.fn("Reset"), STEPS, 0)
    if again is not None and again != first:
        ctx.error("reset", f"the run after {ctx.fn('Reset')} differs from the first")
    x.terminate()
    x.free()


def check_state(ctx: _Context) -> None:
    """get/set FMU state and serialize/deserialize round trips give the same continuation."""
    cs = ctx.md.coSimulation
    if not cs.canGetAndSetFMUstate:
        ctx.result.measured["skipped"] = "canGetAndSetFMUstate is false"
        return
    x = ctx.fresh("state", steps=5)
    set_fn = ctx.fn("Set" + x._S())
    st, state = x.get_state()
    if st > 1:
        ctx.error("state", f"{ctx.fn('Get' + x._S())} returned status {st} although "
                  "canGetAndSetFMUstate is true")
        x.free()
        return
    a = x.run(10, 5)
    if x.set_state(state) > 1:
        ctx.error("state", f"{set_fn} of its own state returned an error")
        x.free()
        return
    b = _continuation(ctx, x, "state", set_fn, 10, 5)
    if b is None:
        x.free()
        return
    if b != a:
        ctx.error("state", f"the continuation after {set_fn} differs")
    if cs.canSerializeFMUstate:
        st, data = x.serialize(state)
        st2, back = x.deserialize(data) if st <= 1 else (st, None)
        if st > 1 or st2 > 1 or back is None:
            ctx.error("state", f"serializing its own state returned status {max(st, st2)} "
                      "although canSerializeFMUstate is true")
        else:
            x.set_state(back)
            c = _continuation(ctx, x, "state", "a serialize round trip", 10, 5)
            if c is not None and c != a:
                ctx.error("state", "the continuation after a serialize round trip differs")
            x.free_state(back)
    x.free_state(state)
    x.terminate()
    x.free()


def check_sequence(ctx: _Context) -> None:
    """Calls the state machine forbids must not return OK; each on its own instance."""
    rule = "sequence"
    x = ctx.fresh("seq1", init=False)
    if x.step(ctx.t0, ctx.h) == 0:
        ctx.error(rule, f"{ctx.fn('DoStep')} in state Instantiated (before initialization) "
                  "returned OK")
    x.free()
    x = ctx.fresh("seq2", steps=2)
    st = x.terminate()
    if st > 1:
        ctx.error(rule, f"{ctx.fn('Terminate')} after steps returned status {st}: "
                  f"{x.last_message()}")
        x.free()
        return
    if x.step(ctx.t0 + 2 * ctx.h, ctx.h) == 0:
        ctx.error(rule, f"{ctx.fn('DoStep')} in state Terminated returned OK")
    x.free()
    x = ctx.fresh("seq3", steps=2)
    x.terminate()
    again = x.f("EnterInitializationMode")(x.c) if ctx.version == 2 else x.enter_init()
    if again == 0:  # (FMI 2.0: the call itself, not fmi2SetupExperiment before it)
        ctx.error(rule, f"{ctx.fn('EnterInitializationMode')} in state Terminated returned OK")
    x.free()


def check_time(ctx: _Context) -> None:
    """A skipped or repeated communication point, a step size <= 0: not OK (errors); a NaN
    step size: not OK and no hang (advice: the standard asks the master for h > 0).
    """
    import threading

    t1 = ctx.t0 + ctx.h
    cases = [(t1 + 5 * ctx.h, ctx.h, f"at t = {t1 + 5 * ctx.h:g} after a step to t = {t1:g} "
              "(a skipped point)"),
             (ctx.t0, ctx.h, f"repeating t = {ctx.t0:g} (no state restored)"),
             *((t1, h, f"with step size {h:g}") for h in (0.0, -ctx.h))]
    for i, (t, h, what) in enumerate(cases):
        x = ctx.fresh(f"time{i}", steps=1)
        if x.step(t, h) == 0:
            ctx.error("step", f"{ctx.fn('DoStep')} {what} returned OK")
        x.free()
    x = ctx.fresh("time-nan", steps=1)
    box: list[int] = []
    th = threading.Thread(target=lambda: box.append(x.step(t1, math.nan)), daemon=True)
    th.start()
    th.join(NAN_STEP_TIMEOUT)
    if th.is_alive():  # (the instance is left to the process's exit)
        ctx.warning(f"{ctx.fn('DoStep')} with step size nan did not return within "
                    f"{NAN_STEP_TIMEOUT:g} s (a test h <= 0 lets NaN through)")
        ctx.abandoned = True
        return
    if box and box[0] == 0:
        ctx.warning(f"{ctx.fn('DoStep')} with step size nan returned OK")
    x.free()


def check_nonfinite(ctx: _Context) -> None:
    """A NaN or infinite input accepted with OK (advice: FMI does not forbid it)."""
    for v in ctx.inputs:
        for bad in (math.nan, math.inf):
            x = ctx.fresh(f"nonfinite-{v.valueReference}", steps=1)
            st = x.set_real([v.valueReference], [bad])
            if st == 0:
                out = [o.valueReference for o in ctx.outputs]
                st = max(x.get_real(out)[0] if out else 0, x.step(ctx.t0 + ctx.h, ctx.h))
            if st == 0:
                ctx.warning(f"input {v.name} = {bad} accepted with OK (the standard allows "
                            "it; a physical model would say what it cannot compute)")
            x.free()


def check_references(ctx: _Context) -> None:
    """Unknown value references, wrong types, fixed parameters and outputs set after
    initialization: not OK (each probe on its own instance).
    """
    rule, real = "values", ctx.fn("SetReal" if ctx.version == 2 else "SetFloat64")
    get_real = ctx.fn("GetReal" if ctx.version == 2 else "GetFloat64")
    used = {v.valueReference for v in ctx.md.modelVariables}
    unknown = max(used, default=0) + 1000
    x = ctx.fresh("refs1", init=False)
    if x.set_real([unknown], [0.0]) == 0:
        ctx.error(rule, f"{real} on the unknown value reference {unknown} returned OK")
    x.free()
    x = ctx.fresh("refs2")
    if x.get_real([unknown])[0] == 0:
        ctx.error(rule, f"{get_real} on the unknown value reference {unknown} returned OK")
    x.free()
    # (FMI 2.0 numbers value references per type: a Real may share an Integer's number)
    real_vrs = {v.valueReference for v in ctx.md.modelVariables if v.type in ("Real",
                                                                               "Float64")}
    int_vrs = {v.valueReference for v in ctx.md.modelVariables if v.type in ("Integer",
                                                                              "Int32")}
    ints = [v for v in ctx.md.modelVariables if v.type in ("Integer", "Int32")
            and v.causality in ("parameter", "input") and v.valueReference not in real_vrs]
    if ints:
        x = ctx.fresh("refs3", init=False)
        if x.set_real([ints[0].valueReference], [1.0]) == 0:
            ctx.error(rule, f"{real} on {ints[0].type} {ints[0].name} returned OK")
        x.free()
    reals = [v for v in ctx.scalars if v.valueReference not in int_vrs]
    if reals:
        x = ctx.fresh("refs4")
        fn = ctx.fn("GetInteger" if ctx.version == 2 else "GetInt32")
        if x.get_int(reals[0].valueReference) == 0:
            ctx.error(rule, f"{fn} on {reals[0].type} {reals[0].name} returned OK")
        x.free()
    # the master may not make these calls; an FMU that carries them out is lenient (advice)
    fixed = [v for v in ctx.scalars if v.causality == "parameter" and v.variability == "fixed"]
    if fixed:
        x = ctx.fresh("refs5", steps=1)
        start = float(fixed[0].start) if fixed[0].start not in (None, "") else 0.0
        if x.set_real([fixed[0].valueReference], [start]) == 0:
            ctx.warning(f"{real} on the fixed parameter {fixed[0].name} after initialization "
                        f"returned OK (the master may not make this call: "
                        f"{ctx.rules['values']})")
        x.free()
    if ctx.outputs:
        x = ctx.fresh("refs6", steps=1)
        if x.set_real([ctx.outputs[0].valueReference], [0.0]) == 0:
            ctx.warning(f"{real} on the output {ctx.outputs[0].name} returned OK (the master "
                        f"may not make this call: {ctx.rules['values']})")
        x.free()


def check_getters(ctx: _Context) -> None:
    """After initialization and after a step, every scalar Real / Float64 and Integer /
    Int32 variable read with its type's getter, one at a time, the independent variable
    included (fmusim reads them all so): a refusal is the FMU's error. FMI 3.0 says of the
    independent variable that its value may be inquired with fmi3Get{VariableType}
    (section 2.4.7.4); FMI 2.0 says nothing of it, so there a refusal is advice.
    """
    ints = [v for v in ctx.md.modelVariables if v.type in ("Integer", "Int32")
            and not getattr(v, "dimensions", None)]
    for steps, when in ((0, "after initialization"), (1, "after one step")):
        x = ctx.fresh(f"getters{steps}", steps=steps)
        for v in ctx.scalars + ints:
            real = v.type in ("Real", "Float64")
            st = x.get_real([v.valueReference])[0] if real else x.get_int(v.valueReference)
            if st <= 1:
                continue
            fn = ctx.fn(("GetReal" if ctx.version == 2 else "GetFloat64") if real else
                        ("GetInteger" if ctx.version == 2 else "GetInt32"))
            what = (f"{fn} of {v.causality} {v.name} (value reference {v.valueReference}) "
                    f"{when} returned status {st}: {x.last_message()}")
            if v.causality == "independent" and ctx.version == 2:
                ctx.warning(f"{what} (FMI 2.0 does not say it must be readable; fmusim "
                            "reads it)")
            elif v.causality == "independent":
                ctx.error("values", f"{what} (section 2.4.7.4: the independent variable's "
                          "value may be inquired with fmi3Get{VariableType})")
            else:
                ctx.error("values", what)
            x.free()  # (a refusal may leave the instance in its error state: a new one)
            x = ctx.fresh(f"getters{steps}-{v.valueReference}", steps=steps)
        x.free()


def check_foreign_state(ctx: _Context) -> None:
    """Garbage serialized states (advice) and another instance's state (its continuation
    must be that instance's).
    """
    cs = ctx.md.coSimulation
    if not cs.canGetAndSetFMUstate:
        ctx.result.measured["skipped"] = "canGetAndSetFMUstate is false"
        return
    if cs.canSerializeFMUstate:
        x = ctx.fresh("foreign0", steps=2)
        st, mine = x.get_state()
        st2, good = x.serialize(mine) if st <= 1 else (st, b"")
        x.free_state(mine)
        x.free()
        for i, (what, data) in enumerate((("random bytes", bytes(range(256)) * 4),
                                          ("empty", b""),
                                          ("a truncated state", good[: len(good) // 2]))):
            if what == "a truncated state" and st2 > 1:
                continue
            x = ctx.fresh(f"foreign{i + 1}", steps=2)
            if x.deserialize(data)[0] == 0:
                fn = "DeSerializeFMUstate" if ctx.version == 2 else "DeserializeFMUState"
                ctx.warning(f"{ctx.fn(fn)} of {what} ({len(data)} bytes) returned OK (a "
                            "checksum or a size check would refuse it)")
            x.free()
    a = ctx.fresh("foreign-a", steps=2)
    b = ctx.fresh("foreign-b")
    st, theirs = b.get_state()
    if st <= 1 and a.set_state(theirs) == 0:
        # a state is defined per instance; taking another's is lenient, not wrong, as long
        # as the continuation is that instance's
        mine = _continuation(ctx, a, "state", "taking another instance's state", 3, 0)
        b.set_state(theirs)
        if mine is not None and mine != b.run(3, 0):
            ctx.error("state", "a state of another instance was accepted but the "
                      "continuation differs from that instance's")
    if st <= 1:
        b.free_state(theirs)
    a.free()
    b.free()


class _MallInfo2(ctypes.Structure):
    _fields_ = [(n, ctypes.c_size_t) for n in ("arena", "ordblks", "smblks", "hblks",
                                                "hblkhd", "usmblks", "fsmblks", "uordblks",
                                                "fordblks", "keepcost")]


@functools.cache
def _mallinfo2() -> Callable[[], _MallInfo2] | None:
    fn = getattr(ctypes.CDLL(None), "mallinfo2", None)
    if fn is not None:
        fn.restype = _MallInfo2
    return fn


def heap_in_use() -> int | None:
    """Bytes the C allocator has handed out and not taken back (glibc's mallinfo2: small
    blocks in use plus mmapped blocks): an allocation counts whether or not its pages were
    ever touched. None where mallinfo2 does not exist. (The function is looked up once:
    a lookup per call would itself allocate.)
    """
    fn = _mallinfo2()
    if fn is None:
        return None
    m = fn()
    return int(m.uordblks + m.hblkhd)


def rss_bytes() -> int:
    """Resident set size of this process (Linux /proc)."""
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")


def steady_step(deltas: list[int]) -> tuple[int, int] | None:
    """The heap's growth per cycle when it is one and the same positive number of bytes in
    at least :data:`STEADY_SHARE` of the cycles, with how many cycles grew by it (a block
    of that size lost each cycle); None for any other pattern.
    """
    grew = [d for d in deltas if d > 0]
    if not grew:
        return None
    step = max(set(grew), key=grew.count)
    n = grew.count(step)
    return (step, n) if n >= STEADY_SHARE * len(deltas) else None


def check_leak(ctx: _Context) -> None:
    """Memory growth per instantiate/free cycle: the C allocator's own counters (bytes
    handed out and not taken back) and the resident set (which also sees Python's arenas
    and mapped memory), over :data:`LEAK_WINDOWS` windows of :data:`LEAK_CYCLES` cycles
    after :data:`LEAK_WARMUP`; the least window is the FMU's figure.

    The cycles run on one loaded binary (instantiate, initialize, one step, terminate,
    free), so that the figure is the FMU's own (reloading the library each time adds about
    2 KB per cycle of fmpy and loader overhead even for an FMU written in C). A heap that
    grows by the same bytes in nearly every cycle is named: one block lost per cycle.
    """
    x = _Fmu(ctx, "leak")

    def cycle() -> None:
        x.instantiate()
        x.init()
        x.step(ctx.t0, ctx.h)
        x.terminate()
        x.f("FreeInstance")(x.c)  # (fmpy's freeInstance would also unload the binary)
        x.c = None
        x.messages.clear()

    for _ in range(LEAK_WARMUP):  # warm up caches and allocator pools
        cycle()
    windows = []
    for _ in range(LEAK_WINDOWS):
        deltas = [0] * LEAK_CYCLES  # (made before the count: a growing list is heap too)
        gc.collect()
        heap0, rss0, blocks0 = heap_in_use(), rss_bytes(), sys.getallocatedblocks()
        last = heap0
        for i in range(LEAK_CYCLES):
            cycle()
            now = heap_in_use()
            if now is not None and last is not None:
                deltas[i] = now - last
            last = now
        gc.collect()
        heap1, rss1, blocks1 = heap_in_use(), rss_bytes(), sys.getallocatedblocks()
        per_heap = None if heap0 is None or heap1 is None else (heap1 - heap0) / LEAK_CYCLES
        per_rss = (rss1 - rss0) / LEAK_CYCLES
        windows.append({"bytes": max(per_rss, per_heap if per_heap is not None else -math.inf),
                        "heap": per_heap, "rss": per_rss,
                        "blocks": (blocks1 - blocks0) / LEAK_CYCLES, "deltas": deltas})
    least = min(windows, key=lambda w: w["bytes"])
    per = least["bytes"]
    limit = float(os.environ.get("RACFMU_LEAK_LIMIT", LEAK_LIMIT_BYTES))
    steady = steady_step(least["deltas"])
    ctx.result.measured.update(
        cycles=LEAK_CYCLES, windows=LEAK_WINDOWS, warmup=LEAK_WARMUP,
        bytes_per_cycle_by_window=[w["bytes"] for w in windows],
        heap_bytes_per_cycle=least["heap"], rss_bytes_per_cycle=least["rss"],
        python_blocks_per_cycle=least["blocks"], limit_bytes_per_cycle=limit,
        steady_block_bytes=steady[0] if steady else None)
    if per > limit:
        heap = least["heap"]
        what = (f"one block of {steady[0]} bytes (malloc's size of it) is lost in every "
                f"cycle ({steady[1]} of {LEAK_CYCLES} cycles grew the heap by exactly that)"
                if steady else "the growth is not one block per cycle")
        ctx.error("instance", f"{per:.0f} bytes per instantiate/free cycle (the least of "
                  f"{LEAK_WINDOWS} windows of {LEAK_CYCLES} cycles: heap "
                  f"{heap if heap is None else round(heap)}, RSS {least['rss']:.0f}; limit "
                  f"{limit:g}): {what}: {ctx.fn('FreeInstance')} does not give back what "
                  "the instance took")


CHECKS: dict[str, Callable[[_Context], None]] = {
    "reuse": check_reuse, "reset": check_reset, "state": check_state,
    "sequence": check_sequence, "time": check_time, "nonfinite": check_nonfinite,
    "references": check_references, "getters": check_getters,
    "foreign-state": check_foreign_state,
    "leak": check_leak,
}


# ---------------------------------------------------------------- the harness
def _child(name: str, fmu: Path, result: Path, where: Path, work: Path) -> None:
    """Run one check in this (child) process and write its CheckResult to ``result``;
    ``work`` is a folder of the parent's, which removes it whatever happens here.
    """
    import time

    t0 = time.perf_counter()
    ctx = _Context(fmu, work, name, where)
    try:
        CHECKS[name](ctx)
    except BatteryError as exc:
        ctx.result.findings.append(Finding(fmu.name, name, "battery", str(exc)))
    except Exception as exc:  # noqa: BLE001 - the battery's own failure, not the FMU's
        ctx.result.findings.append(Finding(fmu.name, name, "battery",
                                           f"battery error: {type(exc).__name__}: {exc}"))
    ctx.result.seconds = time.perf_counter() - t0
    result.write_text(json.dumps(asdict(ctx.result)))
    if ctx.abandoned:  # (a call that never returned: no unloading after it)
        sys.stdout.flush()
        os._exit(0)


def _instantiate_once(fmu: Path, work: Path, where: Path | None = None) -> str | None:
    """None if the FMU instantiates and initializes with its defaults, else why not."""
    ctx = _Context(fmu, work, "instantiate", where)
    try:
        x = ctx.fresh("battery")
    except BatteryError as exc:
        return str(exc)
    x.terminate()
    x.free()
    return None


def _tail(path: Path, cap: int = OUTPUT_CAP) -> str:
    """The last ``cap`` bytes of the output file ``path``, saying how much there was."""
    size = path.stat().st_size if path.is_file() else 0
    with open(path, "rb") if size else open(os.devnull, "rb") as f:
        if size > cap:
            f.seek(size - cap)
        text = f.read(cap).decode(errors="replace")
    if size > cap:
        text = f"[{size} bytes of output: the last {cap} kept]\n" + text
    return text


def _last_call(where: Path) -> str:
    call = where.read_text(errors="replace").strip() if where.is_file() else ""
    return call or "no FMI call yet"


def run_check(fmu: Path, name: str, timeout: float = CHECK_TIMEOUT,
              call_timeout: float | None = None) -> CheckResult:
    """One check of ``fmu`` in a child process of its own.

    The child's output goes to a file, of which the last :data:`OUTPUT_CAP` bytes are
    kept; its folders are the parent's, removed whatever the child did. An FMI call that
    takes more than ``call_timeout`` s (default :data:`CALL_TIMEOUT`, or
    ``RACFMU_CALL_TIMEOUT``) is a hang of the FMU; a check that takes more than
    ``timeout`` s is not evaluated. A child that ends without its result (a crash, an
    exit or an abort in the FMU) is the FMU's error, naming the call it was in.
    """
    import time

    if call_timeout is None:
        call_timeout = float(os.environ.get("RACFMU_CALL_TIMEOUT", CALL_TIMEOUT))
    with tempfile.TemporaryDirectory(prefix="racfmu_battery_run_") as tmp:
        result, where = Path(tmp) / "result.json", Path(tmp) / "where"
        work, log = Path(tmp) / "work", Path(tmp) / "output.log"
        work.mkdir()
        cmd = [sys.executable, "-m", "racfmu.fmi.battery", name, str(fmu), str(result),
               str(where), str(work)]
        t0 = time.monotonic()
        hang: str | None = None
        with open(log, "wb") as out_file:
            proc = subprocess.Popen(cmd, stdout=out_file, stderr=subprocess.STDOUT,
                                    stdin=subprocess.DEVNULL)
            while proc.poll() is None:
                time.sleep(0.05)
                now = time.monotonic()
                busy = where.is_file() and where.read_bytes().strip() != b""
                since = time.time() - where.stat().st_mtime if busy else None
                if since is not None and since > call_timeout:
                    hang = f"no answer within {call_timeout:g} s (in {_last_call(where)})"
                elif now - t0 > timeout:
                    hang = "battery"
                if hang:
                    proc.kill()
                    proc.wait()
                    break
        output = _tail(log)
        if hang == "battery":
            out = CheckResult(fmu.name, name, output=output)
            out.findings.append(Finding(fmu.name, name, "battery",
                                        f"no answer within {timeout:g} s (in "
                                        f"{_last_call(where)})"))
            return out
        if hang:
            out = CheckResult(fmu.name, name, output=output)
            out.findings.append(Finding(fmu.name, name, "error", f"{hang}: the FMU hangs",
                                        "a call must return a status"))
            return out
        code = proc.returncode
        if result.is_file():
            data = json.loads(result.read_text())
            data["findings"] = [Finding(**f) for f in data["findings"]]
            out = CheckResult(**{**data, "output": output})
            if code < 0:  # (after the result: while unloading)
                out.findings.append(Finding(fmu.name, name, "error",
                                            f"crashed the host while unloading: signal "
                                            f"{-code}", RULES[2]["instance"]))
            return out
        out = CheckResult(fmu.name, name, output=output)
        call = _last_call(where)
        if code < 0:
            out.findings.append(Finding(fmu.name, name, "error",
                                        f"crashed the host: signal {-code} (in {call})",
                                        "a call must return a status"))
        elif "Traceback (most recent call last)" not in output:
            out.findings.append(Finding(fmu.name, name, "error",
                                        f"ended the host process with exit status {code} "
                                        f"(in {call})", "a call must return a status"))
        else:
            tail = (output.strip().splitlines() or [f"exit {code}"])[-1]
            out.findings.append(Finding(fmu.name, name, "battery",
                                        f"battery error: the check could not run: "
                                        f"{tail[:300]}"))
        return out


def _text(x: Any) -> str:
    return x.decode(errors="replace") if isinstance(x, bytes) else (x or "")


def run_battery(fmu: Path, checks: list[str] | None = None,
                timeout: float = CHECK_TIMEOUT) -> list[CheckResult]:
    """The battery on ``fmu``: one result per check (an FMU that cannot be checked: one
    result ``instantiate`` saying why).
    """
    from fmpy import read_model_description

    fmu = Path(fmu).resolve()
    try:
        md = read_model_description(str(fmu))
    except Exception as exc:  # noqa: BLE001 - fmpy raises plain exceptions for bad files
        first = " ".join(str(exc).strip().splitlines()[:2])[:300]
        return [CheckResult(fmu.name, "read", [Finding(fmu.name, "read", "error",
                                                       f"not a readable FMU: {first}",
                                                       "FMI modelDescription.xml schema")])]
    if md.fmiVersion not in ("2.0",) and not md.fmiVersion.startswith("3."):
        return [CheckResult(fmu.name, "read", [Finding(
            fmu.name, "read", "warning", f"FMI {md.fmiVersion}: not checked (the battery "
            "checks FMI 2.0 and 3.0)")])]
    import zipfile

    from racfmu.ssp import SSPError, fmu_members

    try:
        with zipfile.ZipFile(fmu) as z:
            fmu_members(z, fmu.name)
    except SSPError as exc:  # a member that leaves the folder or an archive too large
        return [CheckResult(fmu.name, "read", [Finding(
            fmu.name, "read", "error", str(exc), "FMI 2.0 and 3.0, FMU Distribution (a zip "
            "archive whose members lie inside the FMU's folder)")])]
    if md.coSimulation is None:
        return [CheckResult(fmu.name, "read", [Finding(
            fmu.name, "read", "warning", "no co-simulation interface: not checked (the "
            "battery checks co-simulation)")])]
    first = run_check(fmu, "instantiate", timeout)
    if first.findings:
        return [first]
    return [run_check(fmu, name, timeout) for name in (checks or list(CHECKS))]


def findings_of(results: list[CheckResult]) -> list[Finding]:
    """Every finding of some results, in order."""
    return [f for r in results for f in r.findings]


def write_junit(results: list[CheckResult], path: Path) -> None:
    """JUnit XML: a testsuite per FMU, a testcase per check; errors are failures, battery
    errors are errors, warnings and measurements are properties and system-out.
    """
    from xml.etree import ElementTree as ET

    suites = ET.Element("testsuites", name="racfmu check --battery")
    by_fmu: dict[str, list[CheckResult]] = {}
    for r in results:
        by_fmu.setdefault(r.fmu, []).append(r)
    for fmu, rs in by_fmu.items():
        fails = sum(any(f.level == "error" for f in r.findings) for r in rs)
        errs = sum(any(f.level == "battery" for f in r.findings) for r in rs)
        suite = ET.SubElement(suites, "testsuite", name=fmu, tests=str(len(rs)),
                              failures=str(fails), errors=str(errs),
                              time=f"{sum(r.seconds for r in rs):.3f}")
        for r in rs:
            case = ET.SubElement(suite, "testcase", classname=fmu, name=r.check,
                                 time=f"{r.seconds:.3f}")
            props = ET.SubElement(case, "properties")
            for k, v in r.measured.items():
                ET.SubElement(props, "property", name=k, value=str(v))
            for f in r.findings:
                if f.level == "warning":
                    ET.SubElement(props, "property", name="warning", value=f.message)
            errors = [f for f in r.findings if f.level == "error"]
            if errors:
                el = ET.SubElement(case, "failure", message=errors[0].message,
                                   type=errors[0].rule or "error")
                el.text = "\n".join(f.line() for f in errors)
            battery = [f for f in r.findings if f.level == "battery"]
            if battery:
                el = ET.SubElement(case, "error", message=battery[0].message, type="battery")
                el.text = "\n".join(f.line() for f in battery)
            warnings = [f.line() for f in r.findings if f.level == "warning"]
            if warnings or r.output:
                ET.SubElement(case, "system-out").text = "\n".join(
                    warnings + ([r.output] if r.output else []))
    ET.indent(suites)
    path.write_text(ET.tostring(suites, encoding="unicode", xml_declaration=True) + "\n")


def write_json(results: list[CheckResult], path: Path) -> None:
    """Every result as JSON (a list of {fmu, check, findings, measured, output, seconds})."""
    path.write_text(json.dumps([asdict(r) for r in results], indent=1) + "\n")


if __name__ == "__main__":  # a child process of run_check
    if sys.argv[1] == "instantiate":
        _why = _instantiate_once(Path(sys.argv[2]), Path(sys.argv[5]), Path(sys.argv[4]))
        _res = CheckResult(Path(sys.argv[2]).name, "instantiate")
        if _why is not None:
            _res.findings.append(Finding(_res.fmu, "instantiate", "error", _why,
                                         "the FMU must instantiate and initialize with "
                                         "the defaults of its modelDescription.xml"))
        Path(sys.argv[3]).write_text(json.dumps(asdict(_res)))
    else:
        _child(sys.argv[1], Path(sys.argv[2]), Path(sys.argv[3]), Path(sys.argv[4]),
               Path(sys.argv[5]))
