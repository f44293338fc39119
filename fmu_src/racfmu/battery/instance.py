"""One instance of the FMU under test, and what the checks of one FMU share: the
rules the findings cite, the findings themselves, the extraction, the logs.
"""

from __future__ import annotations

import ctypes
import logging
import os
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from racfmu.battery.host import extract_fmu, logging_callbacks

logger = logging.getLogger(__name__)

#: Steps of the short runs the checks compare.
STEPS = 20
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
class Instance:
    """One instance of an FMI 2.0 or 3.0 co-simulation FMU through its binary's own
    functions: every status returned (never raised), every log message kept, the current
    call written where the parent can read it when a time limit strikes.
    """

    def __init__(self, ctx: Context, name: str, unzip: Path | None = None) -> None:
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
        """The FMU's last log message of this instance, on one line."""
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
        """fmi2EnterInitializationMode / fmi3EnterInitializationMode: its status."""
        t0 = self.ctx.t0
        if self.v == 2:
            st = self.f("SetupExperiment")(self.c, 0, 0.0, t0, 0, 0.0)
            return st if st > 1 else max(st, self.f("EnterInitializationMode")(self.c))
        return self.f("EnterInitializationMode")(self.c, False, 0.0, t0, False, 0.0)

    def exit_init(self) -> int:
        """fmi2/3ExitInitializationMode: its status."""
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
        """One doStep from ``t`` by ``h``: its status."""
        if self.v == 2:
            return self.f("DoStep")(self.c, t, h, 1)
        a, b, e, last = ctypes.c_bool(), ctypes.c_bool(), ctypes.c_bool(), ctypes.c_double()
        return self.f("DoStep")(self.c, t, h, True, ctypes.byref(a), ctypes.byref(b),
                                ctypes.byref(e), ctypes.byref(last))

    def terminate(self) -> int:
        """fmi2/3Terminate: its status."""
        return self.f("Terminate")(self.c)

    def reset(self) -> int:
        """fmi2/3Reset: its status."""
        return self.f("Reset")(self.c)

    def free(self) -> None:
        """fmi2/3FreeInstance, once (fmpy's freeInstance would also unload the binary)."""
        if self.c is not None:
            self.f("FreeInstance")(self.c)
            self.c = None

    # -- values
    def _real(self) -> str:
        return "Real" if self.v == 2 else "Float64"

    def get_real(self, vrs: list[int]) -> tuple[int, list[float]]:
        """The status and the values of Real (Float64) variables ``vrs``."""
        n = len(vrs)
        buf = (ctypes.c_double * max(n, 1))()
        args = (self.c, (ctypes.c_uint32 * max(n, 1))(*vrs), n, buf) + \
            (() if self.v == 2 else (n,))
        return self.f(f"Get{self._real()}")(*args), list(buf)[:n]

    def set_real(self, vrs: list[int], values: list[float]) -> int:
        """Set Real (Float64) variables ``vrs``: the status."""
        n = len(vrs)
        args = (self.c, (ctypes.c_uint32 * n)(*vrs), n, (ctypes.c_double * n)(*values)) + \
            (() if self.v == 2 else (n,))
        return self.f(f"Set{self._real()}")(*args)

    def get_int(self, vr: int) -> int:
        """An Integer (Int32) variable's value (raises BatteryError on a bad status)."""
        fn = "GetInteger" if self.v == 2 else "GetInt32"
        args = (self.c, (ctypes.c_uint32 * 1)(vr), 1, (ctypes.c_int32 * 1)()) + \
            (() if self.v == 2 else (1,))
        return self.f(fn)(*args)

    # -- FMU states
    def _S(self) -> str:
        return "FMUstate" if self.v == 2 else "FMUState"

    def get_state(self) -> tuple[int, ctypes.c_void_p]:
        """fmi2/3GetFMUState: the status and the new state."""
        st = ctypes.c_void_p()
        return self.f(f"Get{self._S()}")(self.c, ctypes.byref(st)), st

    def set_state(self, st: ctypes.c_void_p) -> int:
        """fmi2/3SetFMUState: the status."""
        return self.f(f"Set{self._S()}")(self.c, st)

    def free_state(self, st: ctypes.c_void_p) -> int:
        """fmi2/3FreeFMUState: the status."""
        return self.f(f"Free{self._S()}")(self.c, ctypes.byref(st))

    def serialize(self, st: ctypes.c_void_p) -> tuple[int, bytes]:
        """The status and the bytes of the serialized state ``st``."""
        n = ctypes.c_size_t()
        s = self.f(f"Serialized{self._S()}Size")(self.c, st, ctypes.byref(n))
        if s > 1:
            return s, b""
        byte = ctypes.c_char if self.v == 2 else ctypes.c_ubyte
        buf = (byte * max(n.value, 1))()
        return self.f(f"Serialize{self._S()}")(self.c, st, buf, n), bytes(buf)[: n.value]

    def deserialize(self, data: bytes) -> tuple[int, ctypes.c_void_p]:
        """The status and the state made from ``data``."""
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


class Context:
    """What the checks of one FMU share: its description, one extraction, the findings."""

    def __init__(self, fmu: Path, work: Path, check: str, where: Path | None) -> None:
        from fmpy import read_model_description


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
        """Record an error finding citing ``rule`` (a key of :data:`RULES`)."""
        self.result.findings.append(Finding(self.fmu.name, self.check, "error", message,
                                            self.rules[rule]))

    def warning(self, message: str) -> None:
        """Record a warning finding (advice beyond the standard)."""
        self.result.findings.append(Finding(self.fmu.name, self.check, "warning", message))

    def fresh(self, name: str, init: bool = True, steps: int = 0) -> Instance:
        """A new instance (initialized, and stepped ``steps`` times)."""
        x = Instance(self, name)
        x.instantiate()
        if init:
            x.init()
            if steps:
                x.run(steps)
        return x

    def fn(self, name: str) -> str:
        """The FMI function's name in this FMU's version (fmi2<name> or fmi3<name>)."""
        return f"fmi{self.version}{name}"



def continuation(ctx: Context, x: Instance, rule: str, after: str, steps: int, k0: int
                  ) -> list[list[float]] | None:
    """The run after a restore or a reset; a doStep that fails there is the FMU's error (the
    restored point is the one the battery steps from), not the battery's.
    """
    try:
        return x.run(steps, k0)
    except BatteryError as exc:
        ctx.error(rule, f"after {after}, stepping on from the restored point failed ({exc})")
        return None

