"""Aircraft model and design settings read from ``models/<aircraft>/``.

A model folder holds ``plant.toml`` (eq. 1, 32-34: plant matrices, matched
uncertainty, disturbance) and ``design.toml`` (settings of the offline design).
Everything is validated here: shapes, finiteness, signs. Errors are
:class:`racfmu.errors.ModelError` with a message naming the file and the key.
"""

from __future__ import annotations

import math
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from racfmu.errors import ModelError

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - exercised on Python 3.10 only
    import tomli as tomllib

def data_dir(name: str) -> Path:
    """The shipped data folder ``models`` or ``ssp``.

    Looked up in this order: the source checkout (``<repo>/<name>``, beside ``fmu_src/``),
    then the installed wheel (``racfmu/data/<name>``, the package data ``racfmu.data.<name>``
    that pyproject.toml maps from the checkout's folders). When neither exists the
    checkout's path is returned, and whoever reads it reports it as not found.
    """
    here = Path(__file__).resolve().parent
    repo = here.parents[1] / name
    if repo.is_dir():
        return repo
    installed = here / "data" / name
    return installed if installed.is_dir() else repo


#: The model that ships with racfmu (models/gtm_m08_30kft).
DEFAULT_MODEL_DIR = data_dir("models") / "gtm_m08_30kft"

_DISTURBANCE_KINDS = ("cos", "sin", "const")


@dataclass(frozen=True)
class Disturbance:
    """One component of the unmatched disturbance d_p(t) of eq. 1/34.

    d_i(t) = amplitude * f(omega * t) with f one of cos, sin or 1 (``const``).
    """

    kind: str
    amplitude: float
    omega: float


@dataclass(frozen=True)
class PlantData:
    """Short-period plant of eq. 32-34.

    Attributes
    ----------
    Ap : ndarray, shape (3, 3)
        State matrix [1/s] for x_p = [alpha (rad), theta (rad), q (rad/s)].
    Bp : ndarray, shape (3,)
        Input vector for the elevator deflection u [rad].
    Cp : ndarray, shape (3,)
        Output row, y_p = Cp x_p = theta.
    Lambda : float
        Control effectiveness (eq. 1), 1 = nominal.
    theta_p : ndarray, shape (s,)
        Matched uncertainty weights (eq. 34).
    regressor : tuple of (int, int)
        Basis functions Theta(x_p) as (state index, power) monomials (eq. 32).
    disturbance : tuple of Disturbance
        d_p(t), one entry per state (eq. 34).
    states : tuple of str
        State names.
    """

    name: str
    Ap: np.ndarray
    Bp: np.ndarray
    Cp: np.ndarray
    Lambda: float
    theta_p: np.ndarray
    regressor: tuple[tuple[int, int], ...]
    disturbance: tuple[Disturbance, ...]
    states: tuple[str, ...]

    @property
    def d0(self) -> float:
        """Upper bound of sup_t ||d_p(t)|| (sum of squared amplitudes, eq. 1)."""
        return math.sqrt(sum(d.amplitude**2 for d in self.disturbance))


@dataclass(frozen=True)
class DesignSettings:
    """Settings of the offline design (``design.toml``)."""

    baseline_source: str
    Kx_paper: np.ndarray
    Q: np.ndarray
    R: float
    P_source: str
    q_P: float
    Krc_paper: np.ndarray
    fmu_Krc: str
    Lambda_range: tuple[float, float]
    sigma: float
    eps: float
    w_u: float
    communication_step: float
    max_pole_radius: float
    margin: float
    solver: str
    solver_options: dict[str, float]
    parameter_error_bounds: str
    rho_lambda: float
    rho_theta: float
    #: Theta(x) of the controller (eq. 8): "paper" (the plant's monomials, eq. 32) or "rbf"
    regressor: str = "paper"
    #: centres and width [rad] of the Gaussian RBFs over alpha (regressor = "rbf")
    rbf_centres: tuple[float, ...] = ()
    rbf_width: float = 0.0


@dataclass(frozen=True)
class Model:
    """An aircraft model folder: plant data plus design settings."""

    path: Path
    plant: PlantData
    design: DesignSettings


def _read_toml(path: Path) -> dict[str, Any]:
    if not path.is_file():
        raise ModelError(f"{path}: file not found")
    try:
        with path.open("rb") as fh:
            return tomllib.load(fh)
    except tomllib.TOMLDecodeError as exc:
        raise ModelError(f"{path}: malformed TOML ({exc})") from None
    except OSError as exc:
        raise ModelError(f"{path}: cannot read ({exc.strerror})") from None


def _get(table: dict[str, Any], key: str, where: str) -> Any:
    node: Any = table
    for part in key.split("."):
        if not isinstance(node, dict) or part not in node:
            raise ModelError(f"{where}: missing key '{key}'")
        node = node[part]
    return node


def as_array(value: Any, shape: tuple[int, ...], name: str) -> np.ndarray:
    """Convert ``value`` to a finite float array of the given shape.

    Parameters
    ----------
    value : array_like
        The value to convert.
    shape : tuple of int
        Expected shape.
    name : str
        Name used in the error message.

    Returns
    -------
    ndarray
        A new float64 array of shape ``shape``.

    Raises
    ------
    ModelError
        If the value is not numeric, has another shape, or is not finite.
    """
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise ModelError(f"{name}: expected numbers of shape {shape}, got {value!r}") from None
    if arr.shape != shape:
        raise ModelError(f"{name}: expected shape {shape}, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ModelError(f"{name}: expected finite numbers, got {arr.tolist()}")
    return arr


def _as_float(value: Any, name: str, *, positive: bool = False, nonneg: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ModelError(f"{name}: expected a number, got {value!r}")
    x = float(value)
    if not math.isfinite(x):
        raise ModelError(f"{name}: expected a finite number, got {x}")
    if positive and x <= 0:
        raise ModelError(f"{name}: expected a positive number, got {x}")
    if nonneg and x < 0:
        raise ModelError(f"{name}: expected a non-negative number, got {x}")
    return x


def load_plant(path: Path) -> PlantData:
    """Read and validate ``plant.toml`` (eq. 32-34)."""
    data = _read_toml(path)
    w = str(path)
    states = tuple(str(s) for s in _get(data, "meta.states", w))
    n = len(states)
    if n == 0:
        raise ModelError(f"{w}: meta.states is empty")
    Ap = as_array(_get(data, "plant.Ap", w), (n, n), f"{w}: plant.Ap")
    Bp = as_array(_get(data, "plant.Bp", w), (n,), f"{w}: plant.Bp")
    Cp = as_array(_get(data, "plant.Cp", w), (n,), f"{w}: plant.Cp")
    Lam = _as_float(_get(data, "uncertainty.Lambda", w), f"{w}: uncertainty.Lambda", positive=True)
    reg_raw = _get(data, "uncertainty.regressor", w)
    if not isinstance(reg_raw, list) or not reg_raw:
        raise ModelError(f"{w}: uncertainty.regressor must be a non-empty list")
    regressor = []
    for i, item in enumerate(reg_raw):
        key = f"{w}: uncertainty.regressor[{i}]"
        if not isinstance(item, dict) or item.get("state") not in states:
            raise ModelError(f"{key}: expected {{state = one of {list(states)}, power = int}}")
        power = item.get("power")
        if isinstance(power, bool) or not isinstance(power, int) or power < 0:
            raise ModelError(f"{key}: power must be a non-negative integer, got {power!r}")
        regressor.append((states.index(item["state"]), power))
    theta_p = as_array(
        _get(data, "uncertainty.theta_p", w), (len(regressor),), f"{w}: uncertainty.theta_p"
    )
    d_raw = _get(data, "disturbance.d_p", w)
    if not isinstance(d_raw, list) or len(d_raw) != n:
        raise ModelError(f"{w}: disturbance.d_p must list {n} components (one per state)")
    dist = []
    for i, item in enumerate(d_raw):
        key = f"{w}: disturbance.d_p[{i}]"
        if not isinstance(item, dict) or item.get("kind") not in _DISTURBANCE_KINDS:
            raise ModelError(f"{key}: kind must be one of {list(_DISTURBANCE_KINDS)}")
        dist.append(
            Disturbance(
                kind=item["kind"],
                amplitude=_as_float(item.get("amplitude"), f"{key}.amplitude"),
                omega=_as_float(item.get("omega", 0.0), f"{key}.omega"),
            )
        )
    return PlantData(
        name=str(data.get("meta", {}).get("name", path.parent.name)),
        Ap=Ap,
        Bp=Bp,
        Cp=Cp,
        Lambda=Lam,
        theta_p=theta_p,
        regressor=tuple(regressor),
        disturbance=tuple(dist),
        states=states,
    )


def load_design_settings(path: Path, n: int) -> DesignSettings:
    """Read and validate ``design.toml`` for an augmented state of size ``n``."""
    data = _read_toml(path)
    w = str(path)
    source = _get(data, "baseline.source", w)
    if source not in ("paper", "lqr"):
        raise ModelError(f"{w}: baseline.source must be 'paper' or 'lqr', got {source!r}")
    P_source = _get(data, "adaptive_law.P", w)
    if P_source not in ("lyapunov", "lmi", "krc_lmi"):
        raise ModelError(f"{w}: adaptive_law.P must be 'lyapunov', 'lmi' or 'krc_lmi', got "
                         f"{P_source!r}")
    fmu_Krc = data.get("robust", {}).get("fmu_Krc", "paper")
    if fmu_Krc not in ("paper", "synthesized"):
        raise ModelError(
            f"{w}: robust.fmu_Krc must be 'paper' or 'synthesized', got {fmu_Krc!r}")
    Q = as_array(_get(data, "baseline.Q", w), (n,), f"{w}: baseline.Q")
    if np.any(Q < 0):
        raise ModelError(f"{w}: baseline.Q must be non-negative, got {Q.tolist()}")
    lam = as_array(_get(data, "robust.Lambda_range", w), (2,), f"{w}: robust.Lambda_range")
    if not 0 < lam[0] <= lam[1]:
        raise ModelError(f"{w}: robust.Lambda_range must satisfy 0 < lo <= hi, got {lam.tolist()}")
    solver = _get(data, "solver.name", w)
    if solver not in ("CLARABEL", "SCS"):
        raise ModelError(f"{w}: solver.name must be 'CLARABEL' or 'SCS', got {solver!r}")
    solver_options = {
        k: _as_float(v, f"{w}: solver.{k}", positive=True)
        for k, v in data["solver"].items()
        if k != "name"
    }
    law = data.get("adaptive_law", {})
    regressor = law.get("regressor", "paper")
    if regressor not in ("paper", "rbf"):
        raise ModelError(f"{w}: adaptive_law.regressor must be 'paper' or 'rbf', got "
                         f"{regressor!r}")
    centres: tuple[float, ...] = ()
    width = 0.0
    if regressor == "rbf" or "rbf_centres_deg" in law:  # (also for racfmu reproduce)
        raw = _get(data, "adaptive_law.rbf_centres_deg", w)
        if not isinstance(raw, list) or not raw:
            raise ModelError(f"{w}: adaptive_law.rbf_centres_deg must be a non-empty list, "
                             f"got {raw!r}")
        centres = tuple(math.radians(float(c)) for c in as_array(
            raw, (len(raw),), f"{w}: adaptive_law.rbf_centres_deg"))
        width = math.radians(_as_float(_get(data, "adaptive_law.rbf_width_deg", w),
                                       f"{w}: adaptive_law.rbf_width_deg", positive=True))
    peb = _get(data, "ultimate_bound.parameter_error_bounds", w)
    if peb != "ideal":
        if not isinstance(peb, list):
            raise ModelError(
                f"{w}: ultimate_bound.parameter_error_bounds must be 'ideal' or "
                f"[lambda_tilde_0, theta_tilde_0], got {peb!r}"
            )
        as_array(peb, (2,), f"{w}: ultimate_bound.parameter_error_bounds")
    return DesignSettings(
        baseline_source=source,
        Kx_paper=as_array(_get(data, "baseline.Kx_paper", w), (n,), f"{w}: baseline.Kx_paper"),
        Q=Q,
        R=_as_float(_get(data, "baseline.R", w), f"{w}: baseline.R", positive=True),
        P_source=P_source,
        q_P=_as_float(_get(data, "adaptive_law.q_P", w), f"{w}: adaptive_law.q_P", positive=True),
        Krc_paper=as_array(_get(data, "robust.Krc_paper", w), (n,), f"{w}: robust.Krc_paper"),
        fmu_Krc=fmu_Krc,
        Lambda_range=(float(lam[0]), float(lam[1])),
        sigma=_as_float(_get(data, "robust.sigma", w), f"{w}: robust.sigma", positive=True),
        eps=_as_float(_get(data, "robust.eps", w), f"{w}: robust.eps", positive=True),
        w_u=_as_float(_get(data, "robust.w_u", w), f"{w}: robust.w_u", positive=True),
        communication_step=_as_float(
            _get(data, "robust.communication_step", w), f"{w}: robust.communication_step",
            positive=True,
        ),
        max_pole_radius=_as_float(
            _get(data, "robust.max_pole_radius", w), f"{w}: robust.max_pole_radius", positive=True
        ),
        margin=_as_float(_get(data, "robust.margin", w), f"{w}: robust.margin", positive=True),
        solver=solver,
        solver_options=solver_options,
        parameter_error_bounds=peb if peb == "ideal" else tuple(float(v) for v in peb),
        rho_lambda=_as_float(
            _get(data, "ultimate_bound.rho_lambda", w), f"{w}: ultimate_bound.rho_lambda",
            positive=True,
        ),
        rho_theta=_as_float(
            _get(data, "ultimate_bound.rho_theta", w), f"{w}: ultimate_bound.rho_theta",
            positive=True,
        ),
        regressor=regressor, rbf_centres=centres, rbf_width=width,
    )


def controller_regressor(model: Model) -> tuple[tuple, ...]:
    """Theta(x) of the controller: the plant's monomials (the paper, eq. 32) or Gaussian
    RBFs (alpha index, centre, width) over alpha (design.toml adaptive_law.regressor).
    """
    if model.design.regressor == "paper":
        return tuple(model.plant.regressor)
    i = model.plant.states.index("alpha")
    return tuple((i, c, model.design.rbf_width) for c in model.design.rbf_centres)


def load_model(model_dir: str | Path | None = None) -> Model:
    """Load a model folder (``plant.toml`` + ``design.toml``).

    Parameters
    ----------
    model_dir : path, optional
        Folder to read; default :data:`DEFAULT_MODEL_DIR`.

    Returns
    -------
    Model
        Validated plant data and design settings.

    Raises
    ------
    ModelError
        On a missing folder or file, malformed TOML, wrong shapes or
        non-finite numbers.
    """
    path = Path(model_dir) if model_dir is not None else DEFAULT_MODEL_DIR
    if not path.is_dir():
        raise ModelError(f"{path}: model folder not found")
    plant = load_plant(path / "plant.toml")
    design = load_design_settings(path / "design.toml", len(plant.states) + 1)
    return Model(path=path, plant=plant, design=design)
