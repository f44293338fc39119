"""Campaign specs: read, check against the SSP, and the cases they draw.

A campaign is a TOML spec: how many cases, the seed, the run's stop time and step, the
parameters held fixed and the dispersed ones (``component.variable`` names of the FMUs),
the sampling plan and the requirements (a metric and its limit). :func:`read_spec` checks
everything the spec alone decides; :func:`check_spec` what needs the SSP (names, scenario,
every fixed and discrete value against its variable's type and range, through the check of
:mod:`racfmu.values` that the masters apply too). Both run before any cluster starts, so a
typo is one line and exit 2, never a campaign of failed cases.
"""

from __future__ import annotations

import hashlib
import json
import logging
import math
import re
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from racfmu.errors import RacfmuError
from racfmu.model import tomllib
from racfmu.study.metrics import METRIC_COLUMNS, METRIC_NAMES

logger = logging.getLogger(__name__)

#: Distributions of a dispersion: name -> the number of arguments it takes.
DISTRIBUTIONS = {"uniform": 2, "normal": 2, "truncnormal": 4, "discrete": None}
SAMPLING = ("random", "sobol", "lhs")
#: The metrics a requirement may name (those of the reproduction).
METRICS = METRIC_NAMES
#: Time step [s] of the stored theta and u series (the envelopes).
SERIES_DT = 0.5
#: Largest spec file read [bytes] (a spec is a page of TOML).
MAX_SPEC_BYTES = 1 << 20
#: Columns the C loop records for a case (the metrics', two theta_hat and the monitor's
#: switches).
CASE_COLUMNS = len(METRIC_COLUMNS) + 4
#: The name of a dispersion of the communication step itself (discrete values in s).
STEP = "step_size"
#: What a case records besides the metrics: max |alpha|, max |theta| [rad], max |theta -
#: theta_m| after the first second [rad] (the lost-run criterion,
#: :func:`racfmu.study.metrics.lost_reason`) and the monitor's switches to the baseline.
CASE_EXTRAS = ("max_alpha", "max_theta", "late_tracking", "rta_switches")
#: An arm's name (a folder of the results): letters, digits, _ and -.
ARM_NAME = re.compile(r"^[A-Za-z0-9_-]{1,40}$")


class CampaignError(RacfmuError):
    """A campaign spec, its results folder or its cluster is not usable."""


@dataclass(frozen=True)
class Dispersion:
    """One dispersed parameter: ``name`` (component.variable), its distribution and its
    arguments (uniform [lo, hi], normal [mean, std], truncnormal [mean, std, lo, hi],
    discrete [values...]).
    """

    name: str
    kind: str
    args: tuple[float, ...]

    def transform(self, u: np.ndarray) -> np.ndarray:
        """The values at the unit-interval points ``u`` (inverse CDF)."""
        from scipy import stats

        a = self.args
        if self.kind == "uniform":
            return a[0] + (a[1] - a[0]) * u
        if self.kind == "normal":
            return stats.norm.ppf(u, loc=a[0], scale=a[1])
        if self.kind == "truncnormal":
            lo, hi = (a[2] - a[0]) / a[1], (a[3] - a[0]) / a[1]
            return stats.truncnorm.ppf(u, lo, hi, loc=a[0], scale=a[1])
        idx = np.minimum((u * len(a)).astype(int), len(a) - 1)
        return np.asarray(a)[idx]


@dataclass(frozen=True)
class CampaignSpec:
    """A validated campaign spec (:func:`read_spec`)."""

    samples: int
    seed: int
    stop_time: float
    step_size: float
    sampling: str = "random"
    scenario: str | None = None
    fixed: dict[str, Any] = field(default_factory=dict)
    dispersions: tuple[Dispersion, ...] = ()
    requirements: dict[str, float] = field(default_factory=dict)
    text: str = ""
    #: the arms: each a name and the parameters it fixes besides ``fixed``; every case is
    #: flown in every arm (the same draw), each arm a campaign of its own (:meth:`arm`)
    arms: tuple[tuple[str, dict[str, Any]], ...] = ()

    @property
    def digest(self) -> str:
        """SHA-256 of what determines the results (the spec without comments)."""
        key = json.dumps([self.samples, self.seed, self.stop_time, self.step_size, self.sampling,
                          self.scenario, sorted(self.fixed.items()),
                          [(d.name, d.kind, d.args) for d in self.dispersions],
                          [(a, sorted(v.items())) for a, v in self.arms]], default=str)
        return hashlib.sha256(key.encode()).hexdigest()

    @property
    def steps(self) -> tuple[float, ...]:
        """The communication steps the cases take: the dispersed ones, else step_size."""
        d = next((d for d in self.dispersions if d.name == STEP), None)
        return tuple(sorted(set(d.args))) if d is not None else (self.step_size,)

    def arm(self, name: str) -> CampaignSpec:
        """The campaign of one arm: ``fixed`` with the arm's parameters, no arms."""
        values = dict(self.arms)[name]
        return replace(self, fixed={**self.fixed, **values}, arms=())


def _number(where: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise CampaignError(f"{where}: expected a finite number, got {value!r}")
    return float(value)


def _component_variable(where: str, name: str) -> tuple[str, str]:
    comp, dot, var = name.partition(".")
    if not dot or not comp or not var:
        raise CampaignError(f"{where}: expected a name component.variable (e.g. "
                            f"plant.Lambda), got {name!r}")
    return comp, var


def _read_text(p: Path) -> str:
    try:
        size = p.stat().st_size
        if p.is_dir():
            raise CampaignError(f"{p}: is a folder: expected a campaign spec (TOML)")
        if size > MAX_SPEC_BYTES:
            raise CampaignError(f"{p}: {size} bytes: expected a TOML spec of at most "
                                f"{MAX_SPEC_BYTES} bytes")
        return p.read_bytes().decode("utf-8")
    except OSError as exc:
        raise CampaignError(f"{p}: cannot read ({exc.strerror})") from None
    except UnicodeDecodeError as exc:
        raise CampaignError(f"{p}: not a text file (byte {exc.start} is not UTF-8): expected "
                            "a campaign spec (TOML)") from None


def read_spec(path: str | Path) -> CampaignSpec:
    """Read and check a campaign spec (TOML).

    Raises
    ------
    CampaignError
        Not TOML, a key missing or unknown, a distribution unknown or with the wrong
        arguments, a metric unknown: the message names the key, what was expected and what
        was given.
    """
    p = Path(path)
    text = _read_text(p)
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise CampaignError(f"{p}: not TOML ({exc})") from None
    known = {"samples", "seed", "stop_time", "step_size", "sampling", "scenario", "fixed",
             "dispersions", "requirements", "arms"}
    extra = sorted(set(raw) - known)
    if extra:
        raise CampaignError(f"{p}: unknown key {extra[0]!r}: expected some of "
                            f"{', '.join(sorted(known))}")
    for key in ("samples", "seed", "stop_time", "step_size"):
        if key not in raw:
            raise CampaignError(f"{p}: {key}: expected a value, got none")
    samples, seed = raw["samples"], raw["seed"]
    if isinstance(samples, bool) or not isinstance(samples, int) or not 1 <= samples <= 10**7:
        raise CampaignError(f"{p}: samples: expected an integer in [1, 10^7], got {samples!r}")
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise CampaignError(f"{p}: seed: expected an integer >= 0, got {seed!r}")
    stop, h = _number(f"{p}: stop_time", raw["stop_time"]), _number(f"{p}: step_size",
                                                                     raw["step_size"])
    if not (stop > 0 and h > 0):
        raise CampaignError(f"{p}: stop_time, step_size: expected > 0, got {stop:g}, {h:g}")
    check_grid(f"{p}: ", stop, h)
    sampling = raw.get("sampling", "random")
    if sampling not in SAMPLING:
        raise CampaignError(f"{p}: sampling: expected one of {', '.join(SAMPLING)}, got "
                            f"{sampling!r}")
    fixed = dict(raw.get("fixed", {}))
    _check_values(f"{p}: [fixed]", fixed)
    disp = []
    for name, d in raw.get("dispersions", {}).items():
        where = f"{p}: [dispersions] {name!r}"
        if name != STEP:
            _component_variable(where, name)
        if name in fixed:
            raise CampaignError(f"{where}: expected either fixed or dispersed, got both")
        if not isinstance(d, dict) or len(d) != 1:
            raise CampaignError(f"{where}: expected one distribution, e.g. "
                                f"{{uniform = [0.4, 1.0]}}, got {d!r}")
        (kind, args), = d.items()
        if kind not in DISTRIBUTIONS:
            raise CampaignError(f"{where}: expected a distribution among "
                                f"{', '.join(DISTRIBUTIONS)}, got {kind!r}")
        if not isinstance(args, list) or not args:
            raise CampaignError(f"{where}: {kind}: expected a list of numbers, got {args!r}")
        vals = tuple(_number(f"{where}: {kind}", a) for a in args)
        n = DISTRIBUTIONS[kind]
        if n is not None and len(vals) != n:
            raise CampaignError(f"{where}: {kind}: expected {n} numbers, got {len(vals)}")
        if kind == "uniform" and not vals[0] < vals[1]:
            raise CampaignError(f"{where}: uniform: expected lo < hi, got {list(vals)}")
        if kind in ("normal", "truncnormal") and not vals[1] > 0:
            raise CampaignError(f"{where}: {kind}: expected a std > 0, got {vals[1]:g}")
        if kind == "truncnormal" and not vals[2] < vals[3]:
            raise CampaignError(f"{where}: truncnormal: expected lo < hi, got {list(vals[2:])}")
        if name == STEP:
            if kind != "discrete":
                raise CampaignError(f"{where}: expected a discrete distribution of steps, got "
                                    f"{kind}")
            for v in vals:
                if not v > 0:
                    raise CampaignError(f"{where}: expected steps > 0 s, got {v:g}")
                check_grid(f"{where}: ", stop, v)
        disp.append(Dispersion(name, kind, vals))
    arms = _read_arms(p, raw.get("arms", {}), fixed, disp)
    reqs = {}
    for metric, limit in raw.get("requirements", {}).items():
        if metric not in METRICS:
            raise CampaignError(f"{p}: [requirements] {metric!r}: expected a metric among "
                                f"{', '.join(METRICS)}, got {metric!r}")
        reqs[metric] = _number(f"{p}: [requirements] {metric}", limit)
    scenario = raw.get("scenario")
    if scenario is not None and not isinstance(scenario, str):
        raise CampaignError(f"{p}: scenario: expected a scenario id, got {scenario!r}")
    return CampaignSpec(samples=samples, seed=seed, stop_time=stop, step_size=h,
                        sampling=sampling, scenario=scenario, fixed=fixed,
                        dispersions=tuple(disp), requirements=reqs, text=text, arms=arms)


def _check_values(where: str, values: dict[str, Any]) -> None:
    """Fixed parameters: component.variable names, numbers or Booleans."""
    for name, value in values.items():
        _component_variable(f"{where} {name!r}", name)
        if not isinstance(value, (bool, int, float)) or (isinstance(value, float)
                                                         and math.isnan(value)):
            raise CampaignError(f"{where} {name!r}: expected a number or a Boolean, got "
                                f"{value!r}")


def _read_arms(p: Path, raw: Any, fixed: dict[str, Any], disp: list[Dispersion]
               ) -> tuple[tuple[str, dict[str, Any]], ...]:
    """The ``[arms]`` table: each arm a name (a folder) and the parameters it fixes."""
    if not isinstance(raw, dict) or (raw and len(raw) < 2):
        raise CampaignError(f"{p}: [arms]: expected at least two arms, e.g. off = "
                            f"{{\"controller.rta\" = false}}, got {raw!r}")
    out = []
    dispersed = {d.name for d in disp}
    for name, values in raw.items():
        where = f"{p}: [arms.{name}]"
        if not ARM_NAME.match(name):
            raise CampaignError(f"{where}: expected a name of letters, digits, _ and -, got "
                                f"{name!r}")
        if not isinstance(values, dict) or not values:
            raise CampaignError(f"{where}: expected the parameters the arm fixes, got "
                                f"{values!r}")
        _check_values(where, values)
        both = sorted(set(values) & dispersed)
        if both:
            raise CampaignError(f"{where} {both[0]!r}: expected either dispersed or fixed by "
                                "an arm, got both")
        out.append((name, dict(values)))
    return tuple(out)


class CaseTable(Sequence[dict[str, Any]]):
    """The parameters of every case, drawn up front as columns (8 bytes a case and
    dispersion) and made into a dict only when a case is asked for: a spec of 10^6 samples
    costs megabytes, not the gigabyte of a million dicts.
    """

    def __init__(self, spec: CampaignSpec, columns: list[np.ndarray],
                 types: dict[str, str] | None = None) -> None:
        self.spec, self.columns, self.types = spec, columns, types or {}

    def __len__(self) -> int:
        return self.spec.samples

    def _typed(self, name: str, v: Any) -> Any:
        v = v.item() if hasattr(v, "item") else v
        kind = self.types.get(name)
        if kind == "Integer":
            return int(v)
        if kind == "Boolean":
            return bool(v)
        return v

    def __getitem__(self, k: int) -> dict[str, Any]:  # type: ignore[override]
        if not 0 <= k < len(self):
            raise IndexError(k)
        case = {name: self._typed(name, v) for name, v in self.spec.fixed.items()}
        for disp, col in zip(self.spec.dispersions, self.columns, strict=True):
            case[disp.name] = self._typed(disp.name, col[k])
        return case

    def __iter__(self) -> Iterator[dict[str, Any]]:
        return (self[k] for k in range(len(self)))


def case_table(spec: CampaignSpec, types: dict[str, str] | None = None) -> CaseTable:
    """The parameters of every case: the fixed ones and a draw of the dispersed ones.

    ``random``: numpy's default generator seeded by ``seed``; ``sobol`` (scrambled) and
    ``lhs``: scipy.stats.qmc with the same seed. Each dispersion maps its column of unit
    points through its inverse CDF. ``types`` (name -> FMI type, from :func:`check_spec`)
    gives Integer and Boolean parameters their type, so that the table records the value
    that ran (2, not 2.0).
    """
    from scipy.stats import qmc

    n, d = spec.samples, len(spec.dispersions)
    if d == 0:
        u = np.zeros((n, 0))
    elif spec.sampling == "random":
        u = np.random.default_rng(spec.seed).random((n, d))
    elif spec.sampling == "sobol":
        import warnings

        with warnings.catch_warnings():  # (exact balance needs n = 2^k; any n is usable)
            warnings.simplefilter("ignore", UserWarning)
            u = qmc.Sobol(d, scramble=True, seed=spec.seed).random(n)
    else:
        u = qmc.LatinHypercube(d, seed=spec.seed).random(n)
    return CaseTable(spec, [disp.transform(u[:, j]) for j, disp in enumerate(spec.dispersions)],
                     types)


def sample(spec: CampaignSpec, types: dict[str, str] | None = None) -> list[dict[str, Any]]:
    """Every case's parameters as a list (:func:`case_table`, for small specs)."""
    return list(case_table(spec, types))


def check_grid(where: str, stop: float, h: float, columns: int = CASE_COLUMNS) -> int:
    """The number of steps of a run of ``stop`` s at ``h`` s, checked before anything is
    allocated: h divides stop and does not exceed it, and the record of a case
    (``columns`` doubles a step) stays under :data:`racfmu.cosim.MAX_RECORD_BYTES`.

    Raises
    ------
    CampaignError
        Naming stop_time and step_size.
    """
    from racfmu.runtime.common import n_steps
    from racfmu.values import number_text

    if h > stop:
        raise CampaignError(f"{where}step_size: expected at most stop_time = "
                            f"{number_text(stop)} s, got {number_text(h)} s")
    try:
        n = n_steps(stop, h)
    except RacfmuError as exc:
        raise CampaignError(f"{where}stop_time = {number_text(stop)} s, step_size = "
                            f"{number_text(h)} s: {exc}") from None
    from racfmu.cosim import CosimError, check_record

    try:
        check_record(n, columns)
    except CosimError as exc:
        raise CampaignError(f"{where}stop_time = {number_text(stop)} s, step_size = "
                            f"{number_text(h)} s: {exc}") from None
    return n


def overrides_of(params: dict[str, Any]) -> dict[str, dict[str, Any]]:
    """{"plant.Lambda": 0.8} -> {"plant": {"Lambda": 0.8}} (the step, :data:`STEP`, is not a
    parameter: the caller takes it).
    """
    out: dict[str, dict[str, Any]] = {}
    for name, value in params.items():
        if name == STEP:
            continue
        comp, var = _component_variable(name, name)
        out.setdefault(comp, {})[var] = value
    return out


def check_spec(spec: CampaignSpec, ssp: Path) -> dict[str, str]:
    """Check the spec against the SSP, before any cluster starts: every fixed or dispersed
    name is a parameter of its component's FMU, the scenario exists, every fixed value and
    every value of a discrete dispersion is one its variable takes
    (:func:`racfmu.values.parameter_value`, the masters' own check), an Integer or Boolean
    parameter is dispersed only by a discrete distribution.

    Returns
    -------
    dict
        name -> the variable's FMI type (Real, Integer, Boolean).

    Raises
    ------
    CampaignError
        Naming the variable, what the FMU offers and what was given.
    """
    import io

    from fmpy import read_model_description

    from racfmu.ssp import SSPArchive
    from racfmu.values import ValueRefused, parameter_value

    arch = SSPArchive(ssp)
    if spec.scenario is not None and spec.scenario not in arch.scenarios():
        raise CampaignError(f"scenario: expected one of {', '.join(arch.scenarios())}, got "
                            f"{spec.scenario!r}")
    variables, models = {}, {}
    for c in arch.ssd.components.values():
        md = read_model_description(io.BytesIO(arch.files[c.source]), validate=False)
        variables[c.name] = {v.name: v for v in md.modelVariables}
        models[c.name] = md.modelName
    types = {}
    names = [*parameter_names(spec), *(n for _, a in spec.arms for n in a)]
    for name in dict.fromkeys(names):
        if name == STEP:
            types[name] = "Real"
            continue
        comp, var = _component_variable(name, name)
        if comp not in variables:
            raise CampaignError(f"{name}: expected a component among "
                                f"{', '.join(variables)}, got {comp!r}")
        v = variables[comp].get(var)
        if v is None or v.causality != "parameter":
            raise CampaignError(f"{name}: expected a parameter of {comp} "
                                f"({arch.ssd.components[comp].source}), got "
                                f"{'none' if v is None else v.causality}")
        types[name] = v.type
        disp = next((d for d in spec.dispersions if d.name == name), None)
        if v.type in ("Integer", "Boolean") and disp is not None and disp.kind != "discrete":
            raise CampaignError(f"[dispersions] {name!r}: {v.type} parameter: expected a "
                                f"discrete distribution, got {disp.kind}")
        given = ([spec.fixed[name]] if name in spec.fixed else
                 [a[name] for _, a in spec.arms if name in a]) if disp is None else (
            list(disp.args) if disp.kind == "discrete" else [])
        where = f"[fixed] {name}" if disp is None else f"[dispersions] {name}"
        for value in given:
            try:
                parameter_value(where, v, value)
            except ValueRefused as exc:
                raise CampaignError(str(exc)) from None
        if var == "u_delay" and models[comp] == "AircraftShortPeriod":
            _check_delays(where, spec, disp, given)
    for line in step_limit_warnings(spec, arch, variables, models):
        logger.warning("%s", line)
    return types


def step_limit_warnings(spec: CampaignSpec, arch: Any, variables: dict[str, dict[str, Any]],
                        models: dict[str, str]) -> list[str]:
    """One line per mode of the campaign whose stable-step limit (the controller's
    ``h_max[mode + 1]``, the frozen loop's, from the design) the spec's step exceeds: its
    cases may diverge, and that is why (the FMU says so once per run, in a worker).
    """
    comp = next((c for c, m in models.items() if m == "RobustAdaptiveController"), None)
    if comp is None:
        return []
    name = f"{comp}.mode"
    disp = next((d for d in spec.dispersions if d.name == name), None)
    if disp is not None:
        modes = [int(m) for m in disp.args] if disp.kind == "discrete" else []
    elif name in spec.fixed:
        modes = [int(spec.fixed[name])]
    else:
        default = arch.parameters(spec.scenario).get(comp, {}).get(
            "mode", variables[comp]["mode"].start)
        modes = [int(float(default))]
    out = []
    for mode in sorted(set(modes)):
        v = variables[comp].get(f"h_max[{mode + 1}]")
        h_max = float(v.start) if v is not None and v.start is not None else math.inf
        if spec.steps[-1] > h_max:
            out.append(f"the step {spec.steps[-1]:g} s is above the controller's h_max = "
                       f"{h_max:.6g} s of mode {mode} (the frozen loop's stability limit, "
                       "racfmu margins): its cases may diverge for that reason")
    return out


def _check_delays(where: str, spec: CampaignSpec, disp: Dispersion | None,
                  given: list[Any]) -> None:
    """The plant's transport delay is a whole number of the spec's steps: every value is
    checked against step_size before any case runs (the FMU refuses the others at its
    first doStep, a case "not evaluated"), and only a discrete dispersion can give them.
    """
    from racfmu.errors import ParameterError
    from racfmu.runtime.plant import delay_steps

    if disp is not None and disp.kind != "discrete":
        raise CampaignError(f"{where}: a transport delay is a whole number of steps of "
                            f"{spec.steps[-1]!r} s: expected a discrete distribution of such "
                            f"delays, got {disp.kind}")
    for value in given:
        for h in spec.steps:
            try:
                delay_steps(float(value), h, 0.0)
            except ParameterError as exc:
                raise CampaignError(f"{where}: {exc}") from None


def parameter_names(spec: CampaignSpec) -> list[str]:
    """The fixed and the dispersed parameters' names, in spec order."""
    return [*spec.fixed, *(d.name for d in spec.dispersions)]
