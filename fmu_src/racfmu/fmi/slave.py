"""Shared machinery of the pythonfmu adapters (no equations here).

pythonfmu 0.7.0 turns any Python exception raised inside an FMI call into
fmi2Fatal, and later calls on such an instance can crash the host. So an
:class:`AdapterSlave` never lets one escape: a failure (a bad parameter at
exitInitializationMode, outputs or a step that would not be finite, a bad FMU
state) is logged with status fmi2Error, naming the variable, the expected and
the actual value, and the instance keeps its last valid state. pythonfmu itself
cannot return fmi2Error from Python; the FMU's own binary (:mod:`racfmu.export.shim`)
returns fmi2Error for any call during which the slave logged at fmi2Error. A
closed loop that diverges is not an error but a result: the plant logs a
warning and its doStep returns False (fmi2Discard, fmi2Terminated true).

The variables are those of the FMU's interface table (:mod:`racfmu.fmi.interface`),
registered in its order. Parameters and inputs are held in ``self.values`` (set by the
master; FMI structured names such as ``Kx[1]``, ``Ap[2,3]`` are the keys), the outputs in
``self.out_vals`` (computed, in table order).
"""

from __future__ import annotations

import hashlib
import math
import sys
import weakref
from collections.abc import Callable, Iterable
from functools import partial, wraps
from pathlib import Path
from typing import Any

from pythonfmu import Fmi2Causality, Fmi2Slave, Fmi2Variability
from pythonfmu.enums import Fmi2Initial, Fmi2Status
from pythonfmu.variables import Boolean, Integer, Real

# Every runtime module is imported here, with the first FMU that loads racfmu: pythonfmu
# shares that copy with every later FMU in the process, and a master may delete the first
# FMU's folder before a later FMU needs a module it did not import yet.
from racfmu import __version__, model  # noqa: F401
from racfmu.errors import Diverged, ParameterError, RacfmuError
from racfmu.fmi.interface import Interface, matrix_names  # noqa: F401 (re-exported)
from racfmu.runtime import assurance, command, common, core, linear, plant  # noqa: F401
from racfmu.runtime.fmu_design import FmuDesign

#: The racfmu folder (this file is racfmu/fmi/slave.py).
PACKAGE_DIR = Path(__file__).resolve().parents[1]

#: The modules an FMU bundles and executes (paths in racfmu/); the digest covers exactly
#: these, and nothing else of racfmu goes into an FMU.
RUNTIME_MODULES = (
    "__init__.py", "errors.py", "model.py", "runtime/__init__.py", "runtime/common.py",
    "runtime/linear.py", "runtime/core.py", "runtime/plant.py", "runtime/command.py",
    "runtime/fmu_design.py", "runtime/assurance.py",
    "fmi/__init__.py", "fmi/interface.py", "fmi/slave.py",
)


def package_digest(root: Path = PACKAGE_DIR) -> str:
    """SHA-256 over the runtime modules' sources (name and content, in order).

    Embedded in each FMU at build time and compared at instantiation, so that
    two FMUs bundling different racfmu builds are never silently mixed in one
    process (pythonfmu shares one imported copy per process).
    """
    h = hashlib.sha256()
    for name in RUNTIME_MODULES:
        h.update(name.encode())
        h.update((root / name).read_bytes())
    return h.hexdigest()


#: Digest of the racfmu copy this process imported, computed once at import: later
#: instantiations never read files of the first FMU's folder (a master may delete it).
RUNNING_DIGEST = package_digest()


def check_package(expected_digest: str, fmu_name: str, resources: str | None = None) -> None:
    """Refuse to run with a racfmu copy other than the one the FMU was built with.

    pythonfmu shares one imported slave module and one ``racfmu`` per process (the
    first FMU loaded wins), so two checks are made: the digest this FMU's own
    ``resources/<fmu_name>.py`` was built with must equal the digest of the slave
    module already running, and of the ``racfmu`` package already imported.

    Raises
    ------
    RuntimeError
        At instantiation (the FMU then fails to instantiate, with this message
        in the log), naming both builds.
    """
    if expected_digest.startswith("@@"):
        return  # running from the source tree, not from a built FMU
    own = expected_digest
    if resources:
        script = Path(resources) / f"{fmu_name}.py"
        if script.is_file():
            text = script.read_text(errors="replace")
            key = 'PACKAGE_DIGEST = "'
            i = text.find(key)
            if i >= 0:
                own = text[i + len(key) : i + len(key) + 64]
    actual = RUNNING_DIGEST
    if own != expected_digest or actual != own:
        raise RuntimeError(
            f"{fmu_name}: racfmu package mismatch: this FMU was built with racfmu digest "
            f"{own[:12]}, but the process already runs racfmu {__version__} digest "
            f"{actual[:12]} (slave module digest {expected_digest[:12]}) loaded from "
            f"{PACKAGE_DIR} by another FMU built from a different version. Rebuild all "
            "racfmu FMUs together (make fmus) or run them in separate processes."
        )


def _undo_findclass_decref(resources: Path) -> None:
    """Give back the reference pythonfmu 0.7.0 takes from the entry module at instantiation.

    Its ``findClass`` calls ``Py_DECREF`` on the borrowed ``PyModule_GetDict`` of the slave
    module once per instantiation; with the entry stub (which defines no function that
    would leak a reference back) the module's dict would be freed after a few
    instantiations (the stub's ``_KEEP_ALIVE`` bridges the moment between that decref and
    this call). One ``Py_IncRef`` per instantiation balances it (one more on
    fmi2Reset, which does not run ``findClass``, only keeps a dict alive that lives as long
    as the process anyway).
    """
    import ctypes

    name = (resources / "slavemodule.txt").read_text().strip()
    module = sys.modules.get(name)
    if module is not None:
        ctypes.pythonapi.Py_IncRef(ctypes.py_object(vars(module)))


def bundled_model(resources: str | None) -> Any:
    """The model data bundled in an FMU's ``resources/model/`` (else the repository's)."""
    from racfmu.model import DEFAULT_MODEL_DIR, load_model

    res = Path(resources) / "model" if resources else None
    return load_model(res if res is not None and res.is_dir() else DEFAULT_MODEL_DIR)


#: The design a controller FMU was built from (``resources/design.json``).
DESIGN_FILE = "design.json"


def bundled_design(resources: str | None) -> FmuDesign:
    """The design in an FMU's ``resources/design.json`` (written by ``racfmu build``), checked:
    the start values of the controller's gains, P and nominal plant.
    """
    import json

    path = Path(resources or ".") / DESIGN_FILE
    try:
        doc = json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise RacfmuError(f"{path}: the design of this FMU is missing or unreadable ({exc}); "
                          "rebuild it with racfmu build") from None
    return FmuDesign.from_json(doc, str(path), model_on_disk=False)


class _OutputGetter:
    """Getter of an output through a weak reference to its slave.

    With closures over the slave, every instance would sit in a reference cycle
    (slave -> variables -> getter -> slave) that only the cyclic garbage collector frees,
    late: about 2 KB of memory growth per instantiate/free cycle until it runs.
    """

    __slots__ = ("slave", "index")

    def __init__(self, slave: AdapterSlave, index: int) -> None:
        self.slave = weakref.ref(slave)
        self.index = index

    def __call__(self) -> float:
        return self.slave().output(self.index)


class _IntegerGetter(_OutputGetter):
    """The getter of an Integer output: the value as an int (held as a float among the
    outputs, as the Booleans are).
    """

    __slots__ = ()

    def __call__(self) -> int:  # type: ignore[override]
        return int(self.slave().output(self.index))


#: Why the last instantiation of a racfmu slave failed: pythonfmu 0.7.0 drops the
#: exception, so the FMU's binary (racfmu.export.shim) reads this to tell the host.
LAST_INIT_ERROR: str | None = None


class AdapterSlave(Fmi2Slave):
    """Base of the racfmu slaves: variables from an interface table, safe error handling.

    Subclasses call :meth:`register` with their table (:mod:`racfmu.fmi.interface`) and
    implement :meth:`configure` (validate parameters, build the core configuration, set
    the initial state), :meth:`advance` (one doStep) and :meth:`compute_outputs` (the
    outputs' values in table order), and list the internal state in
    :meth:`internal_state` / :meth:`restore_internal_state`.
    """

    def __init_subclass__(cls, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        init = cls.__init__

        @wraps(init)
        def recorded(self: AdapterSlave, *args: Any, **kw: Any) -> None:
            global LAST_INIT_ERROR
            try:
                init(self, *args, **kw)
            except Exception as exc:
                LAST_INIT_ERROR = f"{cls.__name__}: {exc}"
                raise

        cls.__init__ = recorded  # type: ignore[method-assign]

    def __init__(self, **kwargs: Any) -> None:
        res = kwargs.get("resources")
        if res and Path(res, "slavemodule.txt").is_file():  # inside an FMU
            _undo_findclass_decref(Path(res))  # first: before anything can fail
        super().__init__(**kwargs)
        self.values: dict[str, Any] = {}
        #: the outputs' names and current values, in table order
        self.out_names: list[str] = []
        self.out_vals: list[float] = []
        self.interface: Interface | None = None
        self.inputs: list[str] = []
        # pythonfmu puts every instance's resources folder first on sys.path before it
        # imports the slave module; once imported that entry is dead weight (and a folder a
        # master may delete, or a folder whose racfmu/ would shadow the host's own racfmu in
        # a process spawned later): take it off again so that nothing grows per
        # instantiation. Not necessarily at sys.path[0]: another thread may have inserted
        # its own entry in between.
        if res and Path(res, "slavemodule.txt").is_file() and res in sys.path:
            sys.path.remove(res)
        self.error: str | None = None
        self.configured = False
        self.steps = 0
        self.step_size: float | None = None  # (the step in force: runtime.common.step_in_force)
        self.stale = False  # outputs need recomputing (inputs set or a step taken)

    # ------------------------------------------------------------ registration
    def register(self, interface: Interface) -> None:
        """Register every variable of ``interface`` the python family declares, in its
        order (value reference = row).
        """
        interface = interface.for_family("python")
        self.interface = interface
        #: value reference of each Real -> (is an output, its index in out_vals, or its name)
        self._real: dict[int, tuple[bool, int | str]] = {}
        n_out = 0
        for vr, v in enumerate(interface.variables):
            if v.type == "Real" and v.causality == "output":
                self._real[vr] = (True, n_out)
            elif v.type == "Real":
                self._real[vr] = (False, v.name)
            n_out += v.causality == "output"
            causality = getattr(Fmi2Causality, v.causality)
            if v.causality == "output":
                getter = _OutputGetter(self, len(self.out_names))
                self.out_names.append(v.name)
                self.out_vals.append(float(v.start))
                # computed at exitInitializationMode: initial="calculated", no setter
                if v.type != "Real":  # (held as floats among the outputs)
                    kind = Boolean if v.type == "Boolean" else Integer
                    if v.type == "Integer":
                        getter = _IntegerGetter(self, len(self.out_names) - 1)
                    self.register_variable(kind(
                        v.name, causality=causality, initial=Fmi2Initial.calculated,
                        description=v.description, variability=Fmi2Variability.discrete,
                        getter=getter))
                    continue
                self.register_variable(Real(
                    v.name, causality=causality, initial=Fmi2Initial.calculated,
                    description=v.description, variability=Fmi2Variability.continuous,
                    getter=getter))
                continue
            kind = {"Real": Real, "Integer": Integer, "Boolean": Boolean}[v.type]
            start = {"Real": float, "Integer": int, "Boolean": bool}[v.type](v.start)
            self.values[v.name] = start
            variability = (Fmi2Variability.fixed if v.causality == "parameter"
                           else Fmi2Variability.continuous)
            self.register_variable(kind(
                v.name, causality=causality, variability=variability,
                description=v.description, getter=partial(self.values.__getitem__, v.name),
                setter=partial(self.values.__setitem__, v.name),
            ))
        self.inputs = interface.names("input")

    @property
    def outputs(self) -> dict[str, float]:
        """The outputs' current values by name (a copy)."""
        return dict(zip(self.out_names, self.out_vals, strict=True))

    def vector(self, names: Iterable[str]) -> list[float]:
        """Values of several variables, in order."""
        return [float(self.values[n]) for n in names]

    def matrix(self, name: str, rows: int, cols: int) -> list[list[float]]:
        """The structured array ``name[i,j]`` as a list of rows."""
        flat = self.vector(matrix_names(name, rows, cols))
        return [flat[i * cols : (i + 1) * cols] for i in range(rows)]

    def output(self, index: int) -> float:
        """Value of output ``index``, recomputed first if inputs or the state changed.

        When the outputs cannot be computed (e.g. an input of 1e200 makes u infinite)
        the failure is logged at fmi2Error, so that the getReal returns fmi2Error, and
        the outputs stay marked stale: they are computed again once the inputs are
        valid (the state itself is never touched by a getReal).
        """
        if self.stale:
            if self.guarded("getReal", self.compute_checked, remember=False) is not False:
                self.stale = False
        return self.out_vals[index]

    def compute_checked(self) -> bool:
        """compute_outputs, then refuse (ParameterError) any output that is not finite;
        the outputs keep their last values then.
        """
        try:
            vals = list(self.compute_outputs())
            # a finite sum means every term is finite (any inf or nan propagates); only a
            # sum that is not finite needs the search for the culprit
            bad = [] if math.isfinite(sum(vals)) else [
                (n, v) for n, v in zip(self.out_names, vals, strict=True) if not math.isfinite(v)]
        except (OverflowError, ZeroDivisionError):  # e.g. alpha**3 of a huge alpha
            bad = [(self.out_names[0], math.inf)]
        if bad:
            given = ", ".join(f"{n} = {self.values[n]:.6g}" for n in self.inputs)
            raise ParameterError(
                f"outputs {', '.join(n for n, _ in bad[:4])}: expected finite, got "
                f"{bad[0][1]} for the inputs {given or '(none)'} at step {self.steps}")
        self.out_vals = vals
        return True

    # ------------------------------------------------------------ error handling
    def fail(self, message: str, remember: bool = True) -> bool:
        """Log ``message`` at fmi2Error (the call returns fmi2Error) and report failure.

        ``remember``: refuse every later doStep until reset (a failed initialization).
        """
        if remember:
            self.error = message
        self.log(message, Fmi2Status.error)
        return False

    def guarded(self, what: str | Callable[[], str], fn: Callable[[], Any],
                remember: bool = True) -> Any:
        """Run ``fn``; turn any exception into a logged error (never let it escape).

        ``what`` names the call in the message; a callable is only called on failure (the
        per-step path formats nothing while all goes well).
        """
        try:
            return fn()
        except Diverged:
            raise  # a result: do_step reports it
        except RacfmuError as exc:
            name = what() if callable(what) else what
            return self.fail(f"{self.instance_name}: {name}: {exc}", remember)
        except Exception as exc:  # noqa: BLE001 - nothing may reach pythonfmu's C layer
            name = what() if callable(what) else what
            return self.fail(f"{self.instance_name}: {name}: internal error {exc!r}", remember)

    def check_inputs(self, names: Iterable[str]) -> str | None:
        """Message naming the first non-finite input, or None."""
        names = list(names)
        if math.isfinite(sum(map(self.values.__getitem__, names))):
            return None  # a finite sum: every input is finite
        for n in names:
            v = self.values[n]
            if not math.isfinite(v):
                return f"input {n}: expected a finite number, got {v}"
        return None

    # ------------------------------------------------------------ FMI calls
    def exit_initialization_mode(self) -> None:
        """fmi2ExitInitializationMode: the model configured from the parameters set
        (:meth:`configure`), its outputs computed and checked finite; a failure is an
        fmi2Error remembered until reset.
        """
        self.error = None

        def init() -> bool:
            self.configure()
            self.configured = True
            self.steps = 0
            self.step_size = None
            self.compute_checked()
            self.stale = False
            return True

        self.guarded("exitInitializationMode", init)

    def do_step(self, current_time: float, step_size: float) -> bool:
        """fmi2DoStep over [current_time, current_time + step_size] (:meth:`advance`).

        Refused with fmi2Error after an error, before initialization, for a step that is not
        a positive finite number and for a non-finite input (the state then unchanged). A
        state that would not stay finite is restored and the step is an fmi2Error; a
        divergence (:class:`Diverged`) is a warning and fmi2Discard, the state restored.
        """
        if self.error is not None:
            self.log(f"{self.instance_name}: doStep refused after an error: {self.error}",
                     Fmi2Status.error)
            return False
        if not self.configured:
            return self.fail(f"{self.instance_name}: doStep before exitInitializationMode")
        if not (math.isfinite(step_size) and step_size > 0):
            self.log(f"{self.instance_name}: doStep: communicationStepSize expected > 0, "
                     f"got {step_size}", Fmi2Status.error)
            return False
        vals = self.values
        if not math.isfinite(sum(map(vals.__getitem__, self.inputs))):
            # state left unchanged; the master may fix the input and retry
            self.log(f"{self.instance_name}: doStep at t = {current_time:.16g}: "
                     f"{self.check_inputs(self.inputs)}", Fmi2Status.error)
            return False
        saved = self.internal_state()
        h = common.step_in_force(self.step_size, step_size, current_time)
        try:
            self.advance(current_time, h)
            new = self.internal_state()
            if not math.isfinite(sum(new)):
                bad = next(x for x in new if not math.isfinite(x))
                self.restore_internal_state(saved)
                raise ParameterError(
                    f"the state would not stay finite over [{current_time:.16g}, "
                    f"{current_time + step_size:.16g}] s (got {bad}); state unchanged")
        except Diverged as exc:
            # a result, not an error: the master ends the run and reports the time
            self.restore_internal_state(saved)
            self.log(f"{self.instance_name}: {exc}", Fmi2Status.warning)
            return False
        except Exception as exc:  # noqa: BLE001 - nothing may reach pythonfmu's C layer
            self.restore_internal_state(saved)
            what = exc if isinstance(exc, RacfmuError) else f"internal error {exc!r}"
            return self.fail(f"{self.instance_name}: doStep at t = {current_time:.16g}: "
                             f"{what}", remember=False)
        self.steps += 1
        self.step_size = h
        self.stale = True
        return True

    def set_real(self, vrs: list[int], values: list[float]) -> None:
        """fmi2SetReal of ``vrs`` (parameters or inputs; the binary has checked each value
        against its declaration): the outputs are recomputed when next read.
        """

        def put() -> None:
            real, vals = self._real, self.values
            for vr, value in zip(vrs, values, strict=True):
                is_out, key = real[vr]  # KeyError: not a Real (the binary checks first)
                if is_out:
                    self.out_vals[key] = float(value)
                else:
                    vals[key] = value

        self.guarded("setReal", put, remember=False)
        if self.configured and self.error is None:
            self.stale = True  # u is direct feedthrough: recomputed when next read

    def get_real(self, vrs: list[int]) -> list[float]:
        """The Reals of ``vrs`` (outputs recomputed first when stale), without pythonfmu's
        per-variable getter calls: the per-step path of a master that records many outputs.
        """
        if self.stale:
            self.output(0)
        real, vals, outs = self._real, self.values, self.out_vals
        return [outs[key] if is_out else vals[key] for is_out, key in map(real.__getitem__, vrs)]

    def _get_fmu_state(self) -> dict[str, Any]:
        if self.stale:
            self.output(0)
        return {
            "values": dict(self.values), "outputs": dict(self.outputs),
            "internal": self.internal_state(), "configured": self.configured,
            "error": self.error, "steps": self.steps,
        }

    def _set_fmu_state(self, state: dict[str, Any]) -> None:
        def restore() -> bool:
            values, outputs, internal = self._checked_state(state)
            old = (dict(self.values), self.error, self.steps, self.configured,
                   list(self.out_vals))
            old_internal = self.internal_state() if self.configured else None
            try:  # (values and outputs change in place: the variables' getters hold them)
                self.values.update(values)
                self.error = state["error"]
                self.steps = int(state["steps"])
                self.configured = bool(state["configured"])
                if self.configured:
                    self.configure()
                    self.restore_internal_state(internal)
                self.out_vals = [outputs[n] for n in self.out_names]
            except Exception:
                self.values.update(old[0])
                self.out_vals = old[4]
                self.error, self.steps, self.configured = old[1:4]
                if old_internal is not None:
                    self.configure()
                    self.restore_internal_state(old_internal)
                raise
            self.stale = False
            return True

        self.guarded("setFMUstate", restore, remember=False)

    def _checked_state(self, state: Any) -> tuple[dict, dict, list[float]]:
        """Validate an FMU state before anything of it is applied (all or nothing)."""
        if not isinstance(state, dict) or not {"values", "outputs", "internal", "configured",
                                               "error", "steps"} <= set(state):
            raise ParameterError("FMU state: expected a state of this FMU, got "
                                 f"{type(state).__name__} without its fields")
        values, outputs = state["values"], state["outputs"]
        if not isinstance(values, dict) or set(values) != set(self.values):
            raise ParameterError("FMU state: variables do not match this FMU's "
                                 f"({len(self.values)} expected)")
        if not isinstance(outputs, dict) or set(outputs) != set(self.out_names):
            raise ParameterError("FMU state: outputs do not match this FMU's")
        internal = [float(x) for x in state["internal"]] if state["configured"] else []
        expected = len(self.internal_state()) if self.configured else None
        if state["configured"] and expected is not None and len(internal) != expected:
            raise ParameterError(f"FMU state: internal state: expected {expected} numbers, "
                                 f"got {len(internal)}")
        inf_ok = {v.name for v in self.interface.variables if v.max == math.inf}
        for name, v in [*values.items(), *outputs.items(), *enumerate(internal)]:
            if isinstance(v, float) and not math.isfinite(v) and not (
                    v == math.inf and name in inf_ok):  # ("no limit", "never")
                what = f"internal state [{name}]" if isinstance(name, int) else name
                raise ParameterError(f"FMU state: {what}: expected a finite number, got {v}")
        return dict(values), {k: float(v) for k, v in outputs.items()}, internal

    # ------------------------------------------------------------ subclass API
    def configure(self) -> None:  # pragma: no cover - abstract
        """Build the model from :attr:`values` at exitInitializationMode (a subclass's)."""
        raise NotImplementedError

    def advance(self, t: float, h: float) -> None:  # pragma: no cover - abstract
        """Integrate the model from ``t`` over the step ``h`` (a subclass's)."""
        raise NotImplementedError

    def compute_outputs(self) -> None:  # pragma: no cover - abstract
        """The outputs at the current state and inputs, in :attr:`out_names` order (a
        subclass's).
        """
        raise NotImplementedError

    def internal_state(self) -> Any:  # pragma: no cover - abstract
        """The model's state as a flat sequence of floats (FMU states, the finite check)."""
        raise NotImplementedError

    def restore_internal_state(self, data: Any) -> None:  # pragma: no cover - abstract
        """Set the model's state from what :meth:`internal_state` returned."""
        raise NotImplementedError
