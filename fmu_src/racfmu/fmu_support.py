"""Shared machinery of the pythonfmu adapters (no equations here).

pythonfmu 0.7.0 turns any Python exception raised inside an FMI call into
fmi2Fatal, and later calls on such an instance can crash the host. So an
:class:`AdapterSlave` never lets one escape: a bad parameter at
exitInitializationMode or a bad input at doStep is logged with status
fmi2Error (naming the variable, the expected and the actual value), the
instance keeps its last valid state, and doStep returns False, which
pythonfmu reports as fmi2Discard, the only non-fatal failure status it can
return from Python.

Variables are held in two dicts: ``self.values`` (parameters and inputs, set
by the master) and ``self.outputs`` (computed). FMI structured names
(``Kx[1]``, ``Ap[2,3]``) are the keys.
"""

from __future__ import annotations

import hashlib
import math
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

from pythonfmu import Fmi2Causality, Fmi2Slave, Fmi2Variability
from pythonfmu.enums import Fmi2Initial, Fmi2Status
from pythonfmu.variables import Boolean, Integer, Real

from . import __version__
from .errors import RacfmuError

PACKAGE_DIR = Path(__file__).resolve().parent

#: The modules an FMU executes; the digest covers exactly these.
RUNTIME_MODULES = (
    "__init__.py", "errors.py", "model.py", "core.py", "plant.py", "command.py",
    "fmu_support.py",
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
    actual = package_digest()
    if own != expected_digest or actual != own:
        raise RuntimeError(
            f"{fmu_name}: racfmu package mismatch: this FMU was built with racfmu digest "
            f"{own[:12]}, but the process already runs racfmu {__version__} digest "
            f"{actual[:12]} (slave module digest {expected_digest[:12]}) loaded from "
            f"{PACKAGE_DIR} by another FMU built from a different version. Rebuild all "
            "racfmu FMUs together (make fmus) or run them in separate processes."
        )


def bundled_model(resources: str | None) -> Any:
    """The model data bundled in an FMU's ``resources/model/`` (else the repository's)."""
    from .model import DEFAULT_MODEL_DIR, load_model

    res = Path(resources) / "model" if resources else None
    return load_model(res if res is not None and res.is_dir() else DEFAULT_MODEL_DIR)


def matrix_names(name: str, rows: int, cols: int | None = None) -> list[str]:
    """FMI structured names: ``x[1]..x[n]`` or ``A[1,1]..A[r,c]`` (row-major, 1-based)."""
    if cols is None:
        return [f"{name}[{i + 1}]" for i in range(rows)]
    return [f"{name}[{i + 1},{j + 1}]" for i in range(rows) for j in range(cols)]


class AdapterSlave(Fmi2Slave):
    """Base of the racfmu slaves: variable registry, units, safe error handling.

    Subclasses implement :meth:`configure` (validate parameters, build the core
    configuration, set the initial state), :meth:`advance` (one doStep) and
    :meth:`compute_outputs`, and list the internal state in
    :meth:`internal_state` / :meth:`restore_internal_state`.
    """

    #: unit of every Real variable, by name (written into modelDescription.xml)
    fmi_units: dict[str, str]
    #: output name -> names of inputs it depends on directly (ModelStructure)
    fmi_dependencies: dict[str, list[str]]

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.values: dict[str, Any] = {}
        self.outputs: dict[str, float] = {}
        self.fmi_units = {}
        self.fmi_dependencies = {}
        self.error: str | None = None
        self.configured = False
        self.steps = 0
        self.stale = False  # outputs need recomputing (inputs set or a step taken)

    # ------------------------------------------------------------ registration
    def add_real(self, name: str, causality: Any, start: float, unit: str, description: str,
                 variability: Any = None) -> None:
        """Register a Real parameter, input or output."""
        self.fmi_units[name] = unit
        if causality == Fmi2Causality.output:
            self.outputs[name] = float(start)
            self.register_variable(Real(
                name, causality=causality, initial=Fmi2Initial.exact, description=description,
                variability=Fmi2Variability.continuous,
                getter=lambda n=name: self.output(n),
            ))
            return
        self.values[name] = float(start)
        if causality == Fmi2Causality.parameter:
            variability = variability or Fmi2Variability.fixed
        else:
            variability = Fmi2Variability.continuous
        self.register_variable(Real(
            name, causality=causality, variability=variability, description=description,
            getter=lambda n=name: self.values[n],
            setter=lambda v, n=name: self.values.__setitem__(n, v),
        ))

    def add_reals(self, names: Iterable[str], causality: Any, starts: Iterable[float],
                  unit: str, description: str) -> None:
        """Register several Reals (an FMI structured array)."""
        for name, start in zip(names, starts):
            self.add_real(name, causality, start, unit, description)

    def add_integer(self, name: str, start: int, description: str) -> None:
        """Register an Integer parameter (fixed, discrete)."""
        self._add_fixed(Integer, name, int(start), description)

    def add_boolean(self, name: str, start: bool, description: str) -> None:
        """Register a Boolean parameter (fixed)."""
        self._add_fixed(Boolean, name, bool(start), description)

    def _add_fixed(self, kind: type, name: str, start: Any, description: str) -> None:
        self.values[name] = start
        self.register_variable(kind(
            name, causality=Fmi2Causality.parameter, variability=Fmi2Variability.fixed,
            description=description, getter=lambda n=name: self.values[n],
            setter=lambda v, n=name: self.values.__setitem__(n, v),
        ))

    def vector(self, names: Iterable[str]) -> list[float]:
        """Values of several variables, in order."""
        return [float(self.values[n]) for n in names]

    def matrix(self, name: str, rows: int, cols: int) -> list[list[float]]:
        """The structured array ``name[i,j]`` as a list of rows."""
        flat = self.vector(matrix_names(name, rows, cols))
        return [flat[i * cols : (i + 1) * cols] for i in range(rows)]

    def output(self, name: str) -> float:
        """Value of an output, recomputed first if inputs or the state changed."""
        if self.stale:
            self.stale = False
            self.guarded("getReal", self.compute_outputs)
        return self.outputs[name]

    # ------------------------------------------------------------ error handling
    def fail(self, message: str) -> bool:
        """Log ``message`` at fmi2Error, remember it, and report a failed call."""
        self.error = message
        self.log(message, Fmi2Status.error)
        return False

    def guarded(self, what: str, fn: Callable[[], Any]) -> Any:
        """Run ``fn``; turn any exception into a logged error (never let it escape)."""
        try:
            return fn()
        except RacfmuError as exc:
            return self.fail(f"{self.instance_name}: {what}: {exc}")
        except Exception as exc:  # noqa: BLE001 - nothing may reach pythonfmu's C layer
            return self.fail(f"{self.instance_name}: {what}: internal error {exc!r}")

    def check_inputs(self, names: Iterable[str]) -> str | None:
        """Message naming the first non-finite input, or None."""
        for n in names:
            v = self.values[n]
            if not math.isfinite(v):
                return f"input {n}: expected a finite number, got {v}"
        return None

    # ------------------------------------------------------------ FMI calls
    def exit_initialization_mode(self) -> None:
        self.error = None

        def init() -> bool:
            self.configure()
            self.configured = True
            self.steps = 0
            self.compute_outputs()
            return True

        self.guarded("exitInitializationMode", init)

    def do_step(self, current_time: float, step_size: float) -> bool:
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
        bad = self.check_inputs(self.input_names())
        if bad is not None:
            # state left unchanged; the master may fix the input and retry
            self.log(f"{self.instance_name}: doStep at t = {current_time:.16g}: {bad}",
                     Fmi2Status.error)
            return False

        def step() -> bool:
            self.advance(current_time, step_size)
            self.steps += 1
            self.stale = True
            return True

        ok = self.guarded(f"doStep at t = {current_time:.16g}", step)
        if not ok:
            self.error = None  # a failed step left the state unchanged: allow a retry
        return bool(ok)

    def set_real(self, vrs: list[int], values: list[float]) -> None:
        self.guarded("setReal", lambda: super(AdapterSlave, self).set_real(vrs, values))
        if self.configured and self.error is None:
            self.stale = True  # u is direct feedthrough: recomputed when next read

    def _get_fmu_state(self) -> dict[str, Any]:
        if self.stale:
            self.output(next(iter(self.outputs)))
        return {
            "values": dict(self.values), "outputs": dict(self.outputs),
            "internal": self.internal_state(), "configured": self.configured,
            "error": self.error, "steps": self.steps,
        }

    def _set_fmu_state(self, state: dict[str, Any]) -> None:
        def restore() -> bool:
            self.values = dict(state["values"])
            self.error = state["error"]
            self.steps = int(state["steps"])
            self.configured = bool(state["configured"])
            if self.configured:
                self.configure()
                self.restore_internal_state(state["internal"])
            self.outputs = {k: float(v) for k, v in state["outputs"].items()}
            self.stale = False
            return True

        self.guarded("setFMUstate", restore)

    # ------------------------------------------------------------ subclass API
    def input_names(self) -> list[str]:
        """Names of the Real inputs checked at every doStep."""
        return []

    def configure(self) -> None:  # pragma: no cover - abstract
        raise NotImplementedError

    def advance(self, t: float, h: float) -> None:  # pragma: no cover - abstract
        raise NotImplementedError

    def compute_outputs(self) -> None:  # pragma: no cover - abstract
        raise NotImplementedError

    def internal_state(self) -> Any:  # pragma: no cover - abstract
        raise NotImplementedError

    def restore_internal_state(self, data: Any) -> None:  # pragma: no cover - abstract
        raise NotImplementedError


# ---------------------------------------------------------------- units
#: Exponents (rad, s) of the units used by the FMUs.
Dim = tuple[int, int]
RAD: Dim = (1, 0)
RAD_S: Dim = (1, -1)  # rad/s
STATE_DIMS: tuple[Dim, ...] = (RAD, RAD, RAD_S)  # alpha, theta, q


def unit_name(dim: Dim) -> str:
    """Unit string for rad^a s^b, e.g. (1, -1) -> 'rad/s', (0, -2) -> '1/s2'."""
    num, den = [], []
    for sym, p in zip(("rad", "s"), dim):
        if p:
            (num if p > 0 else den).append(sym + (str(abs(p)) if abs(p) != 1 else ""))
    top = ".".join(num) or "1"
    return top + ("/" + ".".join(den) if den else "")


def unit_dims(name: str) -> Dim:
    """Inverse of :func:`unit_name` for the units this package writes."""
    top, _, bottom = name.partition("/")
    dim = [0, 0]
    for part, sign in ((top, 1), (bottom, -1)):
        for tok in filter(None, part.split(".")):
            if tok == "1":
                continue
            sym = "rad" if tok.startswith("rad") else "s"
            p = int(tok[len(sym):] or 1)
            dim[0 if sym == "rad" else 1] += sign * p
    return dim[0], dim[1]


def div(a: Dim, b: Dim) -> Dim:
    """Dimension of a / b."""
    return a[0] - b[0], a[1] - b[1]


def mul(a: Dim, b: Dim) -> Dim:
    """Dimension of a * b."""
    return a[0] + b[0], a[1] + b[1]
