"""Fixed-step Gauss-Seidel co-simulation master over fmpy (FMI 2.0 co-simulation, and a
Model Exchange component where the SSD names its implementation so: :class:`_Integrator`).

Reads ClosedLoop.ssp (SystemStructure.ssd, the FMUs in resources/, the
parameter sets ``resources/<scenario>.<component>.ssv``), instantiates every
component with :class:`fmpy.fmi2.FMU2Slave`, and at each communication point
t_k = k h (a step count, never a running sum):

1. reads the outputs of the components without direct feedthrough
   (``command``, ``plant``: their outputs depend on their state only);
2. sets the controller's inputs and reads its outputs (direct feedthrough: u
   at t_k is computed from the inputs set at t_k, no extra delay);
3. sets the plant's input u;
4. records every connector and the controller's diagnostic outputs;
5. calls doStep(t_k, h) on every component.
"""

from __future__ import annotations

import logging
import shutil
import tempfile
from collections.abc import Callable
from dataclasses import dataclass
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np

from racfmu.battery.host import logging_callbacks
from racfmu.cosim.interrupt import deferred_interrupt
from racfmu.errors import RacfmuError
from racfmu.runtime.common import n_steps
from racfmu.runtime.core import MODE_NAMES
from racfmu.ssp import SSPArchive, SystemDescription
from racfmu.values import ValueRefused, parameter_value

logger = logging.getLogger(__name__)

MODES = {name: code for code, name in MODE_NAMES.items()}


class CosimError(RacfmuError):
    """A co-simulation could not be set up or an FMU call failed."""


class _Slave:
    """One FMU instance with cached value references, and its own log of warnings and errors
    (so that an error message quotes this FMU's last message, never another's).
    """

    def __init__(self, name: str, fmu_path: Path, workdir: Path,
                 implementation: str = "any") -> None:
        from fmpy import read_model_description
        from fmpy.fmi2 import FMU2Model, FMU2Slave

        from racfmu.battery.host import extract_fmu

        try:
            md = read_model_description(str(fmu_path), validate=False)
        except Exception as exc:  # noqa: BLE001 - fmpy raises plain exceptions
            raise CosimError(f"{name}: cannot read {fmu_path.name} ({exc})") from None
        self.name = name
        self.vars = {v.name: v for v in md.modelVariables}
        unzip = str(extract_fmu(fmu_path, workdir / name, f"{name}: {fmu_path.name}"))
        self.log: list[str] = []
        #: this run's warnings (fmi2Warning messages), each once
        self.warnings: list[str] = []
        self.fatal = False  # (it returned fmi2Fatal: no further call, not even a free)
        log, warnings = self.log, self.warnings

        def on_log(env: Any, inst: bytes, status: int, cat: bytes, msg: bytes) -> None:
            text = " ".join((msg.decode(errors="replace") if msg else "").split())
            if status >= 2:  # kept for the error message; shown live with --verbose
                # (one prefix: our FMUs name themselves, a foreign FMU may not)
                log.append(text if text.startswith(f"{name}: ") else f"{name}: {text}")
                logger.info("%s: %s", name, text)
            elif status == 1:  # a warning: said to the user once, with the result
                said = text if text.startswith(f"{name}: ") else f"{name}: {text}"
                if said not in warnings:
                    warnings.append(said)
                logger.debug("%s: %s", name, text)
            else:
                logger.debug("%s: %s", name, text)

        self._callbacks = logging_callbacks(on_log)
        #: Model Exchange (the SSD's implementation="ModelExchange"): the master integrates
        #: the FMU between communication points (:class:`_Integrator`)
        self.me: _Integrator | None = None
        if implementation == "ScheduledExecution":
            raise CosimError(f"{name}: implementation ScheduledExecution: not supported (the "
                             "master couples co-simulation and Model Exchange FMUs)")
        iface = md.modelExchange if implementation == "ModelExchange" else md.coSimulation
        if iface is None or not md.fmiVersion.startswith("2"):
            want = "Model Exchange" if implementation == "ModelExchange" else "co-simulation"
            raise CosimError(f"{name}: {fmu_path.name}: expected an FMI 2.0 FMU with "
                             f"{want}, got FMI {md.fmiVersion} without it")
        cls = FMU2Model if implementation == "ModelExchange" else FMU2Slave
        self.fmu = cls(guid=md.guid, unzipDirectory=unzip,
                       modelIdentifier=iface.modelIdentifier, instanceName=name)
        if implementation == "ModelExchange":
            self.me = _Integrator(self, md)
        self.call("instantiate", lambda: self.fmu.instantiate(callbacks=self._callbacks,
                                                             loggingOn=True))

    def call(self, what: str, fn: Callable[[], Any]) -> Any:
        try:
            return fn()
        except Exception as exc:  # noqa: BLE001 - FMICallException and friends
            if self.log:  # the FMU said why: that is the message
                raise CosimError(self.log[-1]) from None
            raise CosimError(f"{self.name}: {what} failed ({exc})") from None

    def vr(self, name: str) -> int:
        if name not in self.vars:
            raise CosimError(f"{self.name}: no variable '{name}' in the FMU")
        return self.vars[name].valueReference

    def set_parameter(self, name: str, value: bool | int | float) -> None:
        """Set a parameter to a value :func:`run_parameters` checked (in its type)."""
        v = self.vars[name]
        setter = {"Real": self.fmu.setReal, "Integer": self.fmu.setInteger,
                  "Boolean": self.fmu.setBoolean}[v.type]
        self.call(f"set{v.type}({name})", lambda: setter([v.valueReference], [value]))


class _Integrator:
    """A Model Exchange FMU (FMI 2.0) advanced over a communication step as a co-simulation
    slave is: the inputs held, the states integrated by scipy's ``solve_ivp`` (LSODA, the
    FMU's exact Jacobian from its directional derivatives where it provides them), time
    events taken at their time (enter event mode, the event iteration, continuous-time mode
    again), and every step completed (fmi2CompletedIntegratorStep: a request to terminate
    ends the run as a co-simulation slave's fmi2Discard does).

    Attributes
    ----------
    rtol, atol : float
        solve_ivp's tolerances (:data:`ME_RTOL`, :data:`ME_ATOL` times the states' nominals).
    """

    def __init__(self, slave: _Slave, md: Any) -> None:
        self.slave = slave
        self.nx = len(md.derivatives)
        self.der_vrs = [u.variable.valueReference for u in md.derivatives]
        self.x_vrs = [u.variable.derivative.valueReference for u in md.derivatives]
        self.jacobian = bool(md.modelExchange.providesDirectionalDerivative)
        self.rtol, self.atol = ME_RTOL, ME_ATOL
        self.next_event: float | None = None
        self.terminated = False

    def start(self) -> None:
        """After exitInitializationMode: the event iteration, continuous-time mode."""
        s = self.slave
        self._events()
        s.call("enterContinuousTimeMode", s.fmu.enterContinuousTimeMode)
        self.terminated = False

    def _events(self) -> None:
        s = self.slave
        for _ in range(100):
            need, term, _nom, _val, defined, t_next = s.call("newDiscreteStates",
                                                             s.fmu.newDiscreteStates)
            self.terminated = self.terminated or bool(term)
            if not need or term:
                break
        self.next_event = t_next if defined else None

    def _at(self, t: float, x: Any) -> Any:
        """The FMU at time t with the states x (fmi2SetTime, fmi2SetContinuousStates)."""
        from ctypes import c_double

        fmu = self.slave.fmu
        fmu.setTime(t)
        fmu.setContinuousStates((c_double * self.nx)(*x), self.nx)
        return fmu

    def _f(self, t: float, x: np.ndarray) -> np.ndarray:
        from ctypes import c_double

        dx = (c_double * self.nx)()
        self._at(t, x).getDerivatives(dx, self.nx)
        return np.array(dx[:], dtype=float)

    def _jac(self, t: float, x: np.ndarray) -> np.ndarray:
        fmu = self._at(t, x)
        return np.array([fmu.getDirectionalDerivative(self.der_vrs, [k], [1.0])
                         for k in self.x_vrs]).T

    def step(self, t: float, h: float) -> int:
        """Advance from t to t + h: the status (2 with :attr:`terminated`: the FMU ended
        the run).
        """
        from ctypes import c_double

        from scipy.integrate import solve_ivp

        s, fmu = self.slave, self.slave.fmu
        t_end = t + h
        tol = 8 * np.finfo(float).eps * max(abs(t_end), h)
        while True:
            ev = self.next_event
            stop = ev if ev is not None and t < ev < t_end - tol else t_end
            x0 = (c_double * self.nx)()
            fmu.getContinuousStates(x0, self.nx)
            sol = solve_ivp(self._f, (t, stop), np.array(x0[:], dtype=float),
                            method="LSODA", rtol=self.rtol, atol=self.atol,
                            jac=self._jac if self.jacobian else None)
            if not sol.success:
                raise CosimError(f"{s.name}: solve_ivp from t = {t:.9g} to {stop:.9g}: "
                                 f"{sol.message}{_last_log(s)}")
            self._at(stop, sol.y[:, -1])
            if ev is not None and abs(stop - ev) <= tol:  # (a time event: taken at it)
                s.call("enterEventMode", fmu.enterEventMode)
                self._events()
                s.call("enterContinuousTimeMode", fmu.enterContinuousTimeMode)
            if stop >= t_end - tol:
                break
            t = stop
        _enter, term = fmu.completedIntegratorStep()
        self.terminated = self.terminated or bool(term)
        return 2 if self.terminated else 0


#: The Model Exchange integration's tolerances (solve_ivp's rtol, and atol for states of
#: nominal 1): the closed loop with the ME plant then agrees with the CS plant's (RK4 at
#: 1 ms, whose own error is below 1e-11) within 1e-7 (tests/test_model_exchange.py).
ME_RTOL, ME_ATOL = 1e-10, 1e-12


class Columns:
    """A co-simulation record held column by column (what the C loop writes with
    ``layout="columns"``): every signal one contiguous array, so that a reader of whole
    signals (the metrics) streams each once instead of striding over every row.

    ``record["plant.theta"]`` is a column, ``len(record)`` the number of points and
    ``table`` the (points, columns) array whose every column is contiguous; ``names`` the
    columns, time first.
    """

    def __init__(self, table: np.ndarray, names: list[str] | tuple[str, ...]) -> None:
        if table.ndim != 2 or table.shape[1] != len(names) or \
                table.strides[0] != table.itemsize:
            raise ValueError(f"Columns: expected a (points, {len(names)}) array of "
                             f"contiguous columns, got shape {table.shape}, strides "
                             f"{table.strides}")
        self.table = table
        self.names = tuple(names)
        self._at = {n: i for i, n in enumerate(self.names)}

    def __getitem__(self, name: str) -> np.ndarray:
        return self.table[:, self._at[name]]

    def __len__(self) -> int:
        return self.table.shape[0]


@dataclass(frozen=True)
class CosimResult:
    """Recorded signals (structured array, time first; or :class:`Columns`) and run
    metadata.
    """

    data: np.ndarray | Columns
    scenario: str | None
    mode: str
    step_size: float
    parameters: dict[str, dict[str, Any]]
    #: time at which the plant reported that the closed loop diverged (the data end there),
    #: None for a run that went to the stop time
    diverged_at: float | None = None
    #: the FMUs' warnings of the run, each once, in order (e.g. the controller's step
    #: above its h_max: a run may diverge for it)
    warnings: tuple[str, ...] = ()


def run_ssp(
    ssp: str | Path, *, scenario: str | None = None, mode: str | None = None,
    stop_time: float | None = None, step_size: float | None = None,
    overrides: dict[str, dict[str, Any]] | None = None,
    progress: Callable[[int, int], None] | None = None, coupling: str = "gauss-seidel",
) -> CosimResult:
    """Co-simulate ClosedLoop.ssp with the fixed-step scheme of this module.

    Parameters
    ----------
    ssp : path
        The SSP archive (``make fmus`` writes build/ClosedLoop.ssp).
    scenario : str, optional
        Scenario id (docs/design.md section 4); default: the SSD's own bindings.
    mode : {"baseline", "mrac", "robust", "crm", "l1"}, optional
        Overrides the controller's mode of the parameter set.
    stop_time, step_size : float, optional
        Default: the SSD's DefaultExperiment (120 s, 1 ms). The step must
        divide the stop time.
    overrides : dict, optional
        Extra parameters per component, e.g. ``{"controller": {"Krc[1]": 9.2}}``.
    progress : callable, optional
        Called as ``progress(k, N)`` every 1000 steps.
    coupling : {"gauss-seidel", "jacobi"}
        The exchange at each communication point (:data:`COUPLINGS`).

    Returns
    -------
    CosimResult
    """
    with Session(ssp) as session:
        return session.run(scenario=scenario, mode=mode, stop_time=stop_time,
                           step_size=step_size, overrides=overrides, progress=progress,
                           coupling=coupling)


def run_parameters(arch: SSPArchive, scenario: str | None, mode: str | None,
                   overrides: dict[str, dict[str, Any]] | None,
                   variables: dict[str, dict[str, Any]]) -> dict[str, dict[str, Any]]:
    """The parameter set of a run: the scenario's (the SSD's own without one), the mode,
    then the overrides (component -> name -> value), each value checked against the
    variable its FMU declares (``variables``: component -> name -> ScalarVariable) by
    :func:`racfmu.values.parameter_value` and given in its type (both engines call this).

    Raises
    ------
    CosimError
        An unknown mode, component or variable, or a value its variable cannot take.
    """
    params = arch.parameters(scenario)
    if mode is not None:
        if mode not in MODES:
            raise CosimError(f"unknown mode '{mode}': expected one of {', '.join(MODES)}")
        params["controller"]["mode"] = MODES[mode]
    for comp, values in (overrides or {}).items():
        params.setdefault(comp, {}).update(values)
    checked: dict[str, dict[str, Any]] = {}
    for comp, values in params.items():
        if comp not in variables:
            raise CosimError(f"parameters for '{comp}': expected a component among "
                             f"{', '.join(variables)}, got {comp!r}")
        out = checked[comp] = {}
        for name, value in values.items():
            v = variables[comp].get(name)
            if v is None:
                raise CosimError(f"{comp}.{name}: no such variable in the FMU of {comp}")
            try:
                out[name] = parameter_value(f"{comp}.{name}", v, value)
            except ValueRefused as exc:
                raise CosimError(str(exc)) from None
    return checked


#: Largest record of one run [bytes] (every recorded column a double a point): a longer run
#: or a finer step is refused before anything is allocated.
MAX_RECORD_BYTES = 4 << 30


def check_record(n: int, columns: int) -> None:
    """Refuse a run of ``n`` steps recording ``columns`` doubles a point past
    :data:`MAX_RECORD_BYTES` (one line naming the stop time and step size).
    """
    need = (n + 1) * columns * 8
    if need > MAX_RECORD_BYTES:
        raise CosimError(f"stop time / step size = {n} steps: the record of {columns} columns "
                         f"would need {need / 2**30:.1f} GiB (limit "
                         f"{MAX_RECORD_BYTES / 2**30:g} GiB): shorten the stop time or enlarge "
                         "the step size")


#: How a master exchanges at each communication point after the first: ``gauss-seidel`` (our
#: masters' default, fmpy's container: the connections in their order, so the controller's
#: u at t_k reflects the plant's state at t_k) or ``jacobi`` (libcosim, Ecos, the toolbox's
#: container: every output read before any input is set, so u at t_k reflects x(t_{k-1})).
COUPLINGS = ("gauss-seidel", "jacobi")


def run_grid(arch: SSPArchive, stop_time: float | None, step_size: float | None
             ) -> tuple[float, int]:
    """The step size and the number of steps of a run (default: the SSD's experiment)."""
    ssd = arch.ssd
    stop = stop_time if stop_time is not None else ssd.stop_time
    h = step_size if step_size is not None else ssd.step_size
    if stop is None or h is None:
        raise CosimError(f"{arch.path}: the SSD has no DefaultExperiment "
                         f"{'stopTime' if stop is None else 'step size'}: give the "
                         f"{'stop time' if stop is None else 'step size'}")
    return h, n_steps(stop, h)


class Session:
    """ClosedLoop.ssp extracted once and its FMUs instantiated once, for any number of runs
    (:meth:`run`): each run after the first resets every instance (fmi2Reset) instead of
    extracting and loading the FMUs again (what a Monte Carlo campaign repeats per case).

    Use it as a context manager; :meth:`close` frees every instance and the extraction.
    """

    def __init__(self, ssp: str | Path) -> None:
        self.arch = SSPArchive(ssp)
        ssd = self.arch.ssd
        for need in ("command", "controller", "plant"):
            if need not in ssd.components:
                raise CosimError(f"{self.arch.path}: component '{need}' missing from the SSD")
        self.work = Path(tempfile.mkdtemp(prefix="racfmu_cosim_"))
        self.slaves: dict[str, _Slave] = {}
        self.runs = 0
        try:  # (an instance made before a later one fails is freed too)
            with deferred_interrupt() as interrupted:  # (not inside an instantiate)
                for c in ssd.components.values():
                    fmu_path = self.work / Path(c.source).name
                    fmu_path.write_bytes(self.arch.files[c.source])
                    self.slaves[c.name] = _Slave(c.name, fmu_path, self.work,
                                                 c.implementation)
            if interrupted:
                raise KeyboardInterrupt
        except BaseException:
            self.close()
            raise

    def __enter__(self) -> Session:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def parameters(self, scenario: str | None, mode: str | None,
                   overrides: dict[str, dict[str, Any]] | None) -> dict[str, dict[str, Any]]:
        """The parameter set of a run (:func:`run_parameters`)."""
        return run_parameters(self.arch, scenario, mode, overrides,
                              {n: s.vars for n, s in self.slaves.items()})

    def run(self, *, scenario: str | None = None, mode: str | None = None,
            stop_time: float | None = None, step_size: float | None = None,
            overrides: dict[str, dict[str, Any]] | None = None,
            progress: Callable[[int, int], None] | None = None,
            coupling: str = "gauss-seidel") -> CosimResult:
        """One co-simulation (the parameters as :func:`run_ssp` takes them)."""
        if coupling not in COUPLINGS:
            raise CosimError(f"coupling: expected one of {', '.join(COUPLINGS)}, got "
                             f"{coupling!r}")
        ssd = self.arch.ssd
        params = self.parameters(scenario, mode, overrides)
        h, N = run_grid(self.arch, stop_time, step_size)
        if self.runs:
            for s in self.slaves.values():
                s.log.clear()
                s.warnings.clear()
                s.call("reset", s.fmu.reset)
        self.runs += 1
        # Ctrl-C is honoured at the next communication point (a pythonfmu slave runs in this
        # interpreter: a KeyboardInterrupt inside its call would become its fmi2Fatal)
        try:
            with deferred_interrupt() as interrupted:
                data, diverged_at = _loop(ssd, self.slaves, params, ssd.start_time, h, N,
                                          progress, coupling == "jacobi", interrupted)
            if interrupted:  # (a signal in the last step, after the loop's last look)
                raise KeyboardInterrupt
        finally:
            for s in self.slaves.values():
                if s.fatal:
                    continue
                try:
                    s.fmu.terminate()
                except Exception as exc:  # noqa: BLE001 - not allowed after an fmi2Error
                    logger.debug("%s: fmi2Terminate after the run: %s", s.name, exc)
        mode_code = params["controller"].get("mode", 2)
        said = tuple(w for s in self.slaves.values() for w in s.warnings)
        return CosimResult(data=data, scenario=scenario, mode=MODE_NAMES.get(mode_code, "?"),
                           step_size=h, parameters=params, diverged_at=diverged_at,
                           warnings=said)

    def close(self) -> None:
        """Free every instance and remove the extraction."""
        for s in self.slaves.values():
            if s.fatal:  # (FMI 2.0 section 2.1.3: no call at all after fmi2Fatal)
                logger.warning("%s: not freed: it returned fmi2Fatal", s.name)
                continue
            try:
                s.fmu.freeInstance()
            except Exception as exc:  # noqa: BLE001 - the other instances still go
                logger.warning("%s: fmi2FreeInstance failed (%s)", s.name, exc)
        self.slaves = {}
        shutil.rmtree(self.work, ignore_errors=True)


def record_plan(ssd: SystemDescription, ctrl_vars: dict[str, Any]
                ) -> tuple[list[str], list[str], list[str], list[str], list[str], list[str]]:
    """What a run records, in column order after the time: the command's and the plant's
    output connectors, the controller's inputs, every Real output of the controller (the
    connected ones first, then its table's order: theta_hat follows the design's regressor),
    the plant's inputs and the controller's Integer and Boolean outputs (columns
    ``component.variable``; a discrete value recorded as a float).
    """
    conns = ssd.connections
    ctrl_in = [dc for (_, _, de, dc) in conns if de == "controller"]
    plant_in = [dc for (_, _, de, dc) in conns if de == "plant"]
    cmd_out = [k for k, kind in ssd.components["command"].connectors.items() if kind == "output"]
    plant_out = [k for k, kind in ssd.components["plant"].connectors.items() if kind == "output"]
    ctrl_out = [k for k, kind in ssd.components["controller"].connectors.items()
                if kind == "output"]
    ctrl_rec = ctrl_out + [k for k, v in ctrl_vars.items() if v.causality == "output"
                           and v.type == "Real" and k not in ctrl_out]
    ctrl_disc = [k for k, v in ctrl_vars.items() if v.causality == "output"
                 and v.type in ("Integer", "Boolean") and k not in ctrl_out]
    return cmd_out, plant_out, ctrl_in, ctrl_rec, plant_in, ctrl_disc


def _loop(ssd: SystemDescription, slaves: dict[str, _Slave], params: dict[str, dict[str, Any]],
          t0: float, h: float, N: int, progress: Callable[[int, int], None] | None,
          jacobi: bool = False, interrupted: list[int] | None = None
          ) -> tuple[np.ndarray, float | None]:
    from ctypes import c_double, c_uint

    for name, s in slaves.items():
        s.call("setupExperiment", partial(s.fmu.setupExperiment, startTime=t0))
        for pname, value in params.get(name, {}).items():
            s.set_parameter(pname, value)
        s.call("enterInitializationMode", s.fmu.enterInitializationMode)
        s.call("exitInitializationMode", s.fmu.exitInitializationMode)
        if s.me is not None:
            s.me.start()

    # connections into each component, grouped: (src comp, src var) -> (dst comp, dst var)
    conns = ssd.connections
    ctrl, plant, command = slaves["controller"], slaves["plant"], slaves["command"]


    ctrl_src = [(se, sc) for (se, sc, de, _) in conns if de == "controller"]
    plant_src = [(se, sc) for (se, sc, de, _) in conns if de == "plant"]
    cmd_out, plant_out, ctrl_in, ctrl_rec, plant_in, ctrl_disc = record_plan(ssd, ctrl.vars)
    columns = (["time"] + [f"command.{x}" for x in cmd_out] + [f"plant.{x}" for x in plant_out]
               + [f"controller.{x}" for x in ctrl_in] + [f"controller.{x}" for x in ctrl_rec]
               + [f"plant.{x}" for x in plant_in] + [f"controller.{x}" for x in ctrl_disc])
    check_record(N, len(columns))
    out = np.empty((N + 1, len(columns)))
    # one record row; every value buffer of the FMI calls is a view into it, so the FMUs
    # write their outputs straight into the row and a step is recorded by one copy
    row = np.zeros(len(columns))
    at = [1]

    def io(slave: _Slave, names: list[str]) -> tuple[Any, Any, int]:
        n = len(names)
        buf = (c_double * n).from_buffer(row, at[0] * row.itemsize)  # type: ignore[arg-type]
        at[0] += n
        return (c_uint * n)(*[slave.vr(x) for x in names]), buf, n

    cmd_vr, cmd_buf, n_cmd = io(command, cmd_out)
    pl_vr, pl_buf, n_pl = io(plant, plant_out)
    ci_vr, ci_buf, n_ci = io(ctrl, ctrl_in)
    co_vr, co_buf, n_co = io(ctrl, ctrl_rec)
    pi_vr, pi_buf, n_pi = io(plant, plant_in)
    # the controller's discrete outputs: fmi2GetInteger / fmi2GetBoolean, then into the row
    from ctypes import c_int

    disc = [(getattr(ctrl.fmu.dll, f"fmi2Get{ctrl.vars[x].type}"), (c_uint * 1)(ctrl.vr(x)),
             (c_int * 1)(), at[0] + i) for i, x in enumerate(ctrl_disc)]
    # where each connected input reads from: (buffer of the source outputs, index)
    source = {("command", x): (cmd_buf, i) for i, x in enumerate(cmd_out)}
    source.update({("plant", x): (pl_buf, i) for i, x in enumerate(plant_out)})
    source.update({("controller", x): (co_buf, i) for i, x in enumerate(ctrl_rec)})
    for src in (*ctrl_src, *plant_src):
        if src not in source:
            raise CosimError(f"SSD connection from {src[0]}.{src[1]}: not an output connector "
                             "of command, plant or controller")
    ctrl_from = [source[src] for src in ctrl_src]
    plant_from = [source[src] for src in plant_src]
    fm_c, fm_p, fm_k = ctrl.fmu, plant.fmu, command.fmu
    c_c, c_p, c_k = fm_c.component, fm_p.component, fm_k.component
    # the binaries' own functions (fmpy set their argtypes; its Python wrappers cost about
    # 5 us a call): every status is checked below
    get_c, get_p, get_k = fm_c.dll.fmi2GetReal, fm_p.dll.fmi2GetReal, fm_k.dll.fmi2GetReal
    set_c, set_p = fm_c.dll.fmi2SetReal, fm_p.dll.fmi2SetReal
    # the binaries' own doStep (fmpy's wrapper raises on fmi2Discard, which the plant
    # returns when the closed loop diverged)
    def stepper(s: _Slave) -> tuple[_Slave, Callable[..., int], Any]:
        if s.me is not None:  # (Model Exchange: the master integrates it)
            integrate = s.me.step
            return s, lambda _c, t, h, _flag: integrate(t, h), None
        return s, s.fmu.dll.fmi2DoStep, s.fmu.component

    steppers = (stepper(command), stepper(ctrl), stepper(plant))

    def check(status: int, slave: _Slave, what: str, t: float) -> None:
        if status == 4:  # (fmi2Fatal: no further call to this FMU, fmi2FreeInstance included)
            slave.fatal = True
        if status > 1:  # fmi2Discard, fmi2Error, fmi2Fatal (when fmpy does not raise)
            raise CosimError(f"{slave.name}: {what} at t = {t:.6g} returned status {status}"
                             f"{_last_log(slave)}")

    k, stage, who = 0, "getReal", command
    try:
        for k in range(N + 1):
            if interrupted:  # (a signal came meanwhile: stop at this communication point)
                raise KeyboardInterrupt
            t = t0 + k * h
            stage, who = "getReal", command
            check(get_k(c_k, cmd_vr, n_cmd, cmd_buf), command, stage, t)
            who = plant
            check(get_p(c_p, pl_vr, n_pl, pl_buf), plant, stage, t)
            jac = jacobi and k > 0
            if jac:  # the plant gets the controller's outputs before its new inputs
                check(get_c(c_c, co_vr, n_co, co_buf), ctrl, stage, t)
                for i, (buf, j) in enumerate(plant_from):
                    pi_buf[i] = buf[j]
            for i, (buf, j) in enumerate(ctrl_from):
                ci_buf[i] = buf[j]
            stage, who = "setReal", ctrl
            check(set_c(c_c, ci_vr, n_ci, ci_buf), ctrl, stage, t)
            stage = "getReal"  # (recorded after the exchange, as the C loop records)
            check(get_c(c_c, co_vr, n_co, co_buf), ctrl, stage, t)
            for get_d, d_vr, d_buf, d_at in disc:
                check(get_d(c_c, d_vr, 1, d_buf), ctrl, "getInteger/getBoolean", t)
                row[d_at] = d_buf[0]
            if not jac:
                for i, (buf, j) in enumerate(plant_from):
                    pi_buf[i] = buf[j]
            stage, who = "setReal", plant
            check(set_p(c_p, pi_vr, n_pi, pi_buf), plant, stage, t)
            row[0] = t
            out[k] = row
            if k == N:
                break
            stage = "doStep"
            for s, do_step, comp in steppers:
                who = s
                status = do_step(comp, t, h, 1)
                if status == 2 and s is plant and _terminated(plant):
                    # the plant ended the run: the closed loop diverged (a result)
                    rec = np.rec.fromarrays(list(out[: k + 1].T), dtype=record_dtype(columns))
                    return rec, t + h
                check(status, s, stage, t)
            if progress is not None and k % 1000 == 0:
                progress(k, N)
    except CosimError:
        raise
    except Exception as exc:  # noqa: BLE001 - fmpy's FMICallException and friends
        raise CosimError(f"{who.name}: {stage} at t = {t0 + k * h:.6g} failed ({exc})"
                         f"{_last_log(who)}") from None
    if progress is not None:
        progress(N, N)
    return np.rec.fromarrays(list(out.T), dtype=record_dtype(columns)), None


def record_dtype(columns: list[str]) -> np.dtype:
    """The record of a run: one float64 field per column (``time`` first)."""
    return np.dtype([(c, np.float64) for c in columns])


def _terminated(slave: _Slave) -> bool:
    """fmi2GetBooleanStatus(fmi2Terminated): the slave asked to end the simulation."""
    from ctypes import byref, c_int

    if slave.me is not None:  # (Model Exchange: terminateSimulation of the FMU)
        return slave.me.terminated
    flag = c_int(0)
    f = slave.fmu.dll.fmi2GetBooleanStatus
    return f(slave.fmu.component, 3, byref(flag)) == 0 and bool(flag.value)  # 3: fmi2Terminated


def _last_log(slave: _Slave) -> str:
    return f"; FMU log: {slave.log[-1]}" if slave.log else ""


def write_csv(path: str | Path, data: np.ndarray) -> None:
    """Write a structured array as CSV with a header row (time first)."""
    names = data.dtype.names
    if names is None:
        raise CosimError("write_csv: expected a structured array (named columns), got "
                         f"dtype {data.dtype}")
    arr = np.column_stack([data[n] for n in names])
    np.savetxt(path, arr, delimiter=",", header=",".join(names), comments="", fmt="%.17g")


def parse_overrides(items: list[str]) -> dict[str, dict[str, Any]]:
    """``component.variable=VALUE`` items (``racfmu simulate --set``) as :func:`run_ssp`
    overrides; each value is checked against its variable's type and range by
    :func:`run_parameters`, so ``controller.mode=2.7`` is refused, never cut to 2.

    Raises
    ------
    CosimError
        An item that is not ``component.variable=VALUE``.
    """
    out: dict[str, dict[str, Any]] = {}
    for item in items:
        name, eq, text = item.partition("=")
        comp, dot, var = name.partition(".")
        if not (eq and dot and comp and var and text.strip()):
            raise CosimError(f"--set {item}: expected component.variable=VALUE, e.g. "
                             "plant.Lambda=0.5")
        out.setdefault(comp, {})[var] = text.strip()
    return out
