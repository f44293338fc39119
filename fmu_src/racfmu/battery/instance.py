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
#: Event iterations (newDiscreteStatesNeeded) the battery allows before it goes on.
MAX_EVENT_ITERATIONS = 100
#: Seconds a doStep with a NaN step size may take before it counts as a hang.
NAN_STEP_TIMEOUT = 5.0
LEVELS = ("error", "warning", "battery")

#: The rules the findings cite: FMI 2.0 by section number, FMI 3.0 by section title.
RULES = {
    2: {"status": "FMI 2.0 section 2.1.3, status returned by functions",
        "me-sequence": "FMI 2.0 section 3.2.3, the Model Exchange state machine",
        "me-functions": "FMI 2.0 section 3.2.2, evaluation of the model equations",
        "partials": "FMI 2.0 section 2.1.9, getting partial derivatives",
        "structure": "FMI 2.0 section 2.2.8, ModelStructure",
        "instance": "FMI 2.0 section 2.1.5, fmi2Instantiate / fmi2FreeInstance",
        "reset": "FMI 2.0 section 2.1.6, fmi2Reset",
        "values": "FMI 2.0 section 2.1.7, getting and setting variable values",
        "state": "FMI 2.0 section 2.1.8, getting and setting the complete FMU state",
        "step": "FMI 2.0 section 4.2.2, fmi2DoStep",
        "sequence": "FMI 2.0 section 4.2.4, the co-simulation state machine"},
    3: {"status": "FMI 3.0, Status Returned by Functions",
        "me-sequence": "FMI 3.0, State Machine for Model Exchange",
        "me-functions": "FMI 3.0, Model Exchange: Evaluation of the Model Equations",
        "partials": "FMI 3.0, Getting Partial Derivatives",
        "structure": "FMI 3.0, Model Structure",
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
    #: the interface the check used: "co-simulation" or "model exchange"
    interface: str = "co-simulation"


class BatteryError(RuntimeError):
    """The battery could not carry out a step (reported at the ``battery`` level)."""



# ---------------------------------------------------------------- one instance
class Instance:
    """One instance of an FMI 2.0 or 3.0 FMU (its co-simulation or, with the context's
    ``me``, its Model Exchange interface) through its binary's own functions: every status
    returned (never raised), every log message kept, the current call written where the
    parent can read it when a time limit strikes.
    """

    def __init__(self, ctx: Context, name: str, unzip: Path | None = None) -> None:
        from fmpy import fmi2, fmi3

        self.ctx, self.md, self.v = ctx, ctx.md, ctx.version
        self.dir = unzip or ctx.unzip
        self.name = name
        #: this instance's log messages (FMI 2.0: formatted by fmpy's variadic proxy)
        self.messages: list[str] = ctx.logs.setdefault(name, [])
        iface = self.md.modelExchange if ctx.me else self.md.coSimulation
        kw = dict(guid=self.md.guid, unzipDirectory=str(self.dir),
                  modelIdentifier=iface.modelIdentifier, instanceName=name)
        if ctx.me:
            self.slave = fmi2.FMU2Model(**kw) if self.v == 2 else fmi3.FMU3Model(**kw)
        else:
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

    # -- Model Exchange
    def event_update(self) -> tuple[int, float | None, bool]:
        """The event iteration of event mode (fmi2NewDiscreteStates /
        fmi3UpdateDiscreteStates until no more is needed): the worst status, the next time
        event (None: none) and whether the FMU asks to terminate.
        """
        worst, nxt, term = 0, None, False
        for _ in range(MAX_EVENT_ITERATIONS):
            if self.v == 2:
                from fmpy.fmi2 import fmi2EventInfo

                info = fmi2EventInfo()
                st = self.f("NewDiscreteStates")(self.c, ctypes.byref(info))
                need, term = bool(info.newDiscreteStatesNeeded), bool(info.terminateSimulation)
                nxt = info.nextEventTime if info.nextEventTimeDefined else None
            else:
                flags = [ctypes.c_bool() for _ in range(5)]
                t = ctypes.c_double()
                st = self.f("UpdateDiscreteStates")(self.c, *map(ctypes.byref, flags),
                                                     ctypes.byref(t))
                need, term = flags[0].value, flags[1].value
                nxt = t.value if flags[4].value else None
            worst = max(worst, st)
            if st > 1 or not need or term:
                break
        return worst, nxt, term

    def me_init(self) -> float | None:
        """Initialize, the event iteration, continuous-time mode; the next time event (or
        raise BatteryError: a step every Model Exchange check needs).
        """
        self.init()
        if self.v == 3 and not self.ctx.scalar_states:
            n = ctypes.c_size_t()
            if self.f("GetNumberOfContinuousStates")(self.c, ctypes.byref(n)) > 1:
                raise BatteryError(f"fmi3GetNumberOfContinuousStates returned an error: "
                                   f"{self.last_message()}")
            self.ctx.nx = n.value
        st, nxt, term = self.event_update()
        if st > 1 or term:
            raise BatteryError(f"the event iteration after initialization returned status "
                               f"{st}{' and asked to terminate' if term else ''}: "
                               f"{self.last_message()}")
        st = self.f("EnterContinuousTimeMode")(self.c)
        if st > 1:
            raise BatteryError(f"{self.ctx.fn('EnterContinuousTimeMode')} after "
                               f"initialization returned status {st}: {self.last_message()}")
        return nxt

    def set_time(self, t: float) -> int:
        """fmi2/3SetTime: its status."""
        return self.f("SetTime")(self.c, t)

    def set_x(self, x: list[float]) -> int:
        """fmi2/3SetContinuousStates: its status."""
        n = len(x)
        return self.f("SetContinuousStates")(self.c, (ctypes.c_double * max(n, 1))(*x), n)

    def _vector(self, name: str, n: int) -> tuple[int, list[float]]:
        buf = (ctypes.c_double * max(n, 1))()
        return self.f(name)(self.c, buf, n), list(buf)[:n]

    def get_x(self) -> tuple[int, list[float]]:
        """The status and the continuous states."""
        return self._vector("GetContinuousStates", self.ctx.nx)

    def get_dx(self) -> tuple[int, list[float]]:
        """The status and the state derivatives."""
        return self._vector("GetDerivatives" if self.v == 2 else
                            "GetContinuousStateDerivatives", self.ctx.nx)

    def nominals(self) -> tuple[int, list[float]]:
        """The status and the nominal values of the continuous states."""
        return self._vector("GetNominalsOfContinuousStates", self.ctx.nx)

    def completed_step(self) -> tuple[int, bool, bool]:
        """fmi2/3CompletedIntegratorStep (no FMU state set before the current point): the
        status, enter event mode, terminate.
        """
        b = ctypes.c_int if self.v == 2 else ctypes.c_bool
        enter, term = b(), b()
        st = self.f("CompletedIntegratorStep")(self.c, 1 if self.v == 2 else True,
                                                ctypes.byref(enter), ctypes.byref(term))
        return st, bool(enter.value), bool(term.value)

    def directional(self, unknowns: list[int], knowns: list[int], seed: list[float],
                    adjoint: bool = False) -> tuple[int, list[float]]:
        """The status and the directional (or, FMI 3.0, the adjoint) derivative of
        ``unknowns`` in ``knowns`` for ``seed``.
        """
        nu, nk = len(unknowns), len(knowns)
        u = (ctypes.c_uint32 * max(nu, 1))(*unknowns)
        k = (ctypes.c_uint32 * max(nk, 1))(*knowns)
        ns, nout = (nu, nk) if adjoint else (nk, nu)
        sd = (ctypes.c_double * max(ns, 1))(*seed)
        out = (ctypes.c_double * max(nout, 1))()
        if self.v == 2:
            st = self.f("GetDirectionalDerivative")(self.c, u, nu, k, nk, sd, out)
        else:
            fn = "GetAdjointDerivative" if adjoint else "GetDirectionalDerivative"
            st = self.f(fn)(self.c, u, nu, k, nk, sd, ns, out, nout)
        return st, list(out)[:nout]

    def me_run(self, steps: int, k0: int = 0, substeps: int = 4) -> list[list[float]]:
        """Integrate ``steps`` steps of the default step size from step k0 with classical
        RK4 (``substeps`` per step, the inputs held), each step completed
        (CompletedIntegratorStep): the states and the Real outputs after each. A status
        above warning, a request to enter event mode or to terminate is the battery's
        failure (the check's preconditions do not hold).
        """
        ctx = self.ctx
        vrs = [v.valueReference for v in ctx.outputs]
        st, x = self.get_x()
        rows = []
        dt = ctx.h / substeps

        def deriv(t: float, y: list[float]) -> list[float]:
            s = max(self.set_time(t), self.set_x(y))
            s2, d = self.get_dx()
            if max(s, s2) > 1:
                raise BatteryError(f"evaluating the derivatives at t = {t:g} returned "
                                   f"status {max(s, s2)}: {self.last_message()}")
            return d

        for k in range(k0, k0 + steps):
            for i in range(substeps):
                t = ctx.t0 + k * ctx.h + i * dt
                k1 = deriv(t, x)
                k2 = deriv(t + dt / 2, [a + dt / 2 * b for a, b in zip(x, k1, strict=True)])
                k3 = deriv(t + dt / 2, [a + dt / 2 * b for a, b in zip(x, k2, strict=True)])
                k4 = deriv(t + dt, [a + dt * b for a, b in zip(x, k3, strict=True)])
                x = [a + dt / 6 * (b + 2 * c + 2 * d + e)
                     for a, b, c, d, e in zip(x, k1, k2, k3, k4, strict=True)]
            t_end = ctx.t0 + (k + 1) * ctx.h
            st = max(self.set_time(t_end), self.set_x(x))
            st2, enter, term = self.completed_step()
            if max(st, st2) > 1 or enter or term:
                raise BatteryError(f"completing the integrator step at t = {t_end:g} gave "
                                   f"status {max(st, st2)}"
                                   f"{', enter event mode' if enter else ''}"
                                   f"{', terminate' if term else ''}: {self.last_message()}")
            st, vals = self.get_real(vrs) if vrs else (0, [])
            if st > 1:
                raise BatteryError(f"getting the outputs at t = {t_end:g} returned status "
                                   f"{st}: {self.last_message()}")
            rows.append([*x, *vals])
        return rows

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
    def start(self) -> None:
        """Initialize (in Model Exchange: and enter continuous-time mode), or raise
        BatteryError.
        """
        if self.ctx.me:
            self.me_init()
        else:
            self.init()

    def run(self, steps: int, k0: int = 0) -> list[list[float]]:
        """DoStep ``steps`` times from step k0 (in Model Exchange: :meth:`me_run`); the Real
        outputs after each (an error status is the battery's failure: the check's
        preconditions do not hold).
        """
        if self.ctx.me:
            return self.me_run(steps, k0)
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

    def __init__(self, fmu: Path, work: Path, check: str, where: Path | None,
                 me: bool = False) -> None:
        from fmpy import read_model_description

        self.fmu, self.work, self.check = fmu, work, check
        #: the check uses the Model Exchange interface (else co-simulation)
        self.me = me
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
        self.result = CheckResult(fmu.name, check,
                                  interface="model exchange" if me else "co-simulation")
        #: Model Exchange: the continuous states (in the order of the Derivatives), and
        #: the derivative variables
        self.derivatives = [u.variable for u in self.md.derivatives]
        self.states = [d.derivative for d in self.derivatives]
        #: every state a scalar (FMI 3.0 arrays are counted by the FMU: their sizes may
        #: depend on structural parameters)
        self.scalar_states = not any(getattr(v, "dimensions", None) for v in self.states)
        self.nx = len(self.states)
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

    def capability(self, attr: str) -> bool:
        """A capability flag of the interface in use, read from modelDescription.xml itself
        (fmpy 0.3 does not read FMI 3.0's providesDirectionalDerivatives and
        providesAdjointDerivatives).
        """
        from xml.etree import ElementTree as ET

        root = ET.parse(self.unzip / "modelDescription.xml").getroot()
        el = root.find("ModelExchange" if self.me else "CoSimulation")
        return el is not None and el.get(attr) in ("true", "1")

    def state_name(self, i: int, derivative: bool = False) -> str:
        """The name of state i (or of its derivative), ``state i + 1`` among arrays."""
        names = self.derivatives if derivative else self.states
        return names[i].name if self.scalar_states else f"state {i + 1}"

    def error(self, rule: str, message: str) -> None:
        """Record an error finding citing ``rule`` (a key of :data:`RULES`)."""
        self.result.findings.append(Finding(self.fmu.name, self.check, "error", message,
                                            self.rules[rule]))

    def warning(self, message: str) -> None:
        """Record a warning finding (advice beyond the standard)."""
        self.result.findings.append(Finding(self.fmu.name, self.check, "warning", message))

    def fresh(self, name: str, init: bool = True, steps: int = 0) -> Instance:
        """A new instance (initialized, and stepped ``steps`` times; in Model Exchange: in
        continuous-time mode, integrated ``steps`` steps).
        """
        x = Instance(self, name)
        x.instantiate()
        if init:
            x.start()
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

