"""Monte Carlo robustness campaigns (``racfmu campaign SPEC.toml``) on dask.distributed.

A campaign is a TOML spec: how many cases, the seed, the run's stop time and step, the
parameters held fixed and the dispersed ones (``component.variable`` names of the FMUs),
the sampling plan and the requirements (a metric and its limit). Every case is one
co-simulation of the shipped SSP with our master (:class:`racfmu.cosim.Session`), its
metrics those of the reproduction (:func:`racfmu.study.metrics.cosim_metrics`).

- **Deterministic**: the parameters of every case are drawn up front from the seed
  (:func:`sample`), and a case is a deterministic co-simulation: the same spec gives the same
  table whatever the number of workers.
- **Nothing lost**: each finished case is appended to ``DIR/cases.jsonl`` at once (flushed
  and synced), and ``DIR/results.parquet`` is rewritten from it every minute, at the end
  and when the campaign is interrupted; ``--resume`` runs only the cases missing there; a
  case that raises is a row with status ``failed`` and its error; dask re-runs the cases of
  a worker that dies.
- **Workers**: without a scheduler address a LocalCluster (processes, one per core);
  with one, an existing cluster (``dask scheduler`` / ``dask worker``). The SSP travels to
  the workers as bytes: no shared file system is assumed. Each worker extracts it once and
  keeps its FMU instances for all its cases (fmi2Reset between cases).

Results: ``DIR/results.parquet`` (one row per case), ``DIR/series.npz`` (theta and u of
each case on a coarse grid, for the envelopes) and the report ``DIR/index.html``
(:mod:`racfmu.study.campaign_report`).
"""

from __future__ import annotations

import hashlib
import json
import logging
import math
import os
import socket
import sys
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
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
ENGINES = ("native", "python")
#: Seconds between two writes of results.parquet while a campaign runs (cases.jsonl gets
#: every case at once).
TABLE_EVERY = 60.0


class CampaignError(RacfmuError):
    """A campaign spec, its results folder or its cluster is not usable."""


@dataclass(frozen=True)
class Dispersion:
    """One dispersed parameter: ``name`` (component.variable), its distribution and its
    arguments (uniform [lo, hi], normal [mean, std], truncnormal [mean, std, lo, hi],
    discrete [values...])."""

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

    @property
    def digest(self) -> str:
        """SHA-256 of what determines the results (the spec without comments)."""
        key = json.dumps([self.samples, self.seed, self.stop_time, self.step_size, self.sampling,
                          self.scenario, sorted(self.fixed.items()),
                          [(d.name, d.kind, d.args) for d in self.dispersions]], default=str)
        return hashlib.sha256(key.encode()).hexdigest()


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
    try:
        text = p.read_text()
        raw = tomllib.loads(text)
    except OSError as exc:
        raise CampaignError(f"{p}: cannot read ({exc.strerror})") from None
    except tomllib.TOMLDecodeError as exc:
        raise CampaignError(f"{p}: not TOML ({exc})") from None
    known = {"samples", "seed", "stop_time", "step_size", "sampling", "scenario", "fixed",
             "dispersions", "requirements"}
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
    sampling = raw.get("sampling", "random")
    if sampling not in SAMPLING:
        raise CampaignError(f"{p}: sampling: expected one of {', '.join(SAMPLING)}, got "
                            f"{sampling!r}")
    fixed = dict(raw.get("fixed", {}))
    for name, value in fixed.items():
        _component_variable(f"{p}: [fixed] {name!r}", name)
        if not isinstance(value, (bool, int, float)):
            raise CampaignError(f"{p}: [fixed] {name!r}: expected a number or a Boolean, got "
                                f"{value!r}")
    disp = []
    for name, d in raw.get("dispersions", {}).items():
        where = f"{p}: [dispersions] {name!r}"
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
        disp.append(Dispersion(name, kind, vals))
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
                        dispersions=tuple(disp), requirements=reqs, text=text)


def sample(spec: CampaignSpec) -> list[dict[str, Any]]:
    """The parameters of every case: the fixed ones and a draw of the dispersed ones.

    ``random``: numpy's default generator seeded by ``seed``; ``sobol`` (scrambled) and
    ``lhs``: scipy.stats.qmc with the same seed. Each dispersion maps its column of unit
    points through its inverse CDF.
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
    cols = [disp.transform(u[:, j]) for j, disp in enumerate(spec.dispersions)]
    cases = []
    for k in range(n):
        case = dict(spec.fixed)
        for disp, col in zip(spec.dispersions, cols, strict=True):
            v = col[k]
            case[disp.name] = v.item() if hasattr(v, "item") else v
        cases.append(case)
    return cases


def overrides_of(params: dict[str, Any]) -> dict[str, dict[str, Any]]:
    """{"plant.Lambda": 0.8} -> {"plant": {"Lambda": 0.8}}."""
    out: dict[str, dict[str, Any]] = {}
    for name, value in params.items():
        comp, var = _component_variable(name, name)
        out.setdefault(comp, {})[var] = value
    return out


def check_names(spec: CampaignSpec, ssp: Path) -> None:
    """Every fixed or dispersed name is a settable parameter of its component's FMU
    (an Integer or Boolean one only takes values that are such).

    Raises
    ------
    CampaignError
        Naming the variable and what the FMU offers.
    """
    import tempfile

    from fmpy import read_model_description

    from racfmu.ssp import SSPArchive

    arch = SSPArchive(ssp)
    variables = {}
    with tempfile.TemporaryDirectory(prefix="racfmu_campaign_check_") as tmp:
        for c in arch.ssd.components.values():
            path = Path(tmp) / Path(c.source).name
            path.write_bytes(arch.files[c.source])
            md = read_model_description(str(path), validate=False)
            variables[c.name] = {v.name: v for v in md.modelVariables}
    names = list(spec.fixed) + [d.name for d in spec.dispersions]
    for name in names:
        comp, var = _component_variable(name, name)
        if comp not in variables:
            raise CampaignError(f"{name}: expected a component among "
                                f"{', '.join(variables)}, got {comp!r}")
        v = variables[comp].get(var)
        if v is None or v.causality != "parameter":
            raise CampaignError(f"{name}: expected a parameter of {comp} "
                                f"({arch.ssd.components[comp].source}), got "
                                f"{'none' if v is None else v.causality}")
        disp = next((d for d in spec.dispersions if d.name == name), None)
        if v.type in ("Integer", "Boolean") and disp is not None and disp.kind != "discrete":
            raise CampaignError(f"[dispersions] {name!r}: {v.type} parameter: expected a "
                                f"discrete distribution, got {disp.kind}")


# ---------------------------------------------------------------- one case (on a worker)
#: The worker's Session per SSP digest: extracted once, instances kept between cases.
_SESSIONS: dict[str, Any] = {}


def _session(ssp_bytes: bytes, loop_bytes: bytes | None) -> tuple[Any, float]:
    """The session of this worker for the SSP ``ssp_bytes`` (and the start-up time it cost
    now: 0 when it existed): under the C loop when ``loop_bytes`` (racloop.so) is given,
    else under the Python master."""
    import tempfile

    from racfmu.cloop import CSession
    from racfmu.cosim import Session

    key = hashlib.sha256(ssp_bytes + (loop_bytes or b"")).hexdigest()
    s = _SESSIONS.get(key)
    if s is not None:
        return s, 0.0
    t0 = time.perf_counter()
    d = Path(tempfile.mkdtemp(prefix="racfmu_campaign_worker_"))
    path = d / "ClosedLoop.ssp"
    path.write_bytes(ssp_bytes)
    if loop_bytes is not None:
        lib = d / "racloop.so"
        lib.write_bytes(loop_bytes)
        s = CSession(path, lib)
    else:
        s = Session(path)
    _SESSIONS[key] = s
    return s, time.perf_counter() - t0


def _pack(x: np.ndarray) -> str:
    """A float series as base64 float32 (the JSONL stays small: 1.3 KB for 241 points)."""
    import base64

    return base64.b64encode(np.asarray(x, np.float32).tobytes()).decode()


def _unpack(text: str) -> np.ndarray:
    import base64

    return np.frombuffer(base64.b64decode(text), np.float32)


def series_grid(spec: CampaignSpec) -> np.ndarray:
    """The coarse grid of the stored theta and u series."""
    return np.arange(0.0, spec.stop_time + 1e-9, SERIES_DT)


def run_case(case: int, params: dict[str, Any], spec: CampaignSpec,
             ssp_bytes: bytes, loop_bytes: bytes | None = None) -> dict[str, Any]:
    """One case: the co-simulation, its metrics, the coarse series (never raises: a
    failure is a row with status ``failed`` and the error)."""
    from racfmu.study.metrics import cosim_metrics

    row: dict[str, Any] = {"case": case, "status": "ok", "error": "", "diverged_at": math.nan,
                           "worker": f"{socket.gethostname()}:{os.getpid()}"}
    t_all = time.perf_counter()
    t_start = t_cosim = t_metrics = 0.0
    n = len(series_grid(spec))
    theta_s, u_s = np.full(n, np.nan), np.full(n, np.nan)
    try:
        session, t_start = _session(ssp_bytes, loop_bytes)
        t0 = time.perf_counter()
        kw = {}
        if hasattr(session, "columns"):  # the C loop: record only what the metrics read
            kw["record"] = [*METRIC_COLUMNS, *(c for c in session.columns
                                               if c.startswith("controller.theta_hat["))]
        res = session.run(scenario=spec.scenario, stop_time=spec.stop_time,
                          step_size=spec.step_size, overrides=overrides_of(params), **kw)
        t_cosim = time.perf_counter() - t0
        t0 = time.perf_counter()
        data = res.data
        stride = max(1, round(SERIES_DT / spec.step_size))
        theta_s[: len(data[::stride])] = data["plant.theta"][::stride][:n]
        u_s[: len(data[::stride])] = data["controller.u"][::stride][:n]
        if res.diverged_at is not None:
            row["status"] = "diverged"
            row["diverged_at"] = float(res.diverged_at)
            row.update({m: math.nan for m in METRICS})
        else:
            row.update(cosim_metrics(data))
        t_metrics = time.perf_counter() - t0
    except Exception as exc:  # noqa: BLE001 - a case that fails is a row, not a crash
        row["status"] = "failed"
        row["error"] = " ".join(str(exc).split())[:2000] or type(exc).__name__
        row.update({m: math.nan for m in METRICS})
    row.update({"t_startup": t_start, "t_cosim": t_cosim, "t_metrics": t_metrics,
                "wall_time": time.perf_counter() - t_all})
    row["params"] = params
    row["theta_series"] = _pack(theta_s)
    row["u_series"] = _pack(u_s)
    return row


# ---------------------------------------------------------------- the campaign (driver)
@dataclass
class CampaignResult:
    """What :func:`run_campaign` did."""

    out: Path
    done_before: int
    ran: int
    counts: dict[str, int]
    seconds: float


def engine_files(engine: str, build_dir: Path = Path("build")) -> tuple[Path, Path | None]:
    """The SSP and the C loop of an engine: ``native`` build/native/ClosedLoop.ssp (the C
    FMUs) under build/native/racloop.so (the C loop); ``python`` build/ClosedLoop.ssp (the
    pythonfmu FMUs) under our Python master."""
    if engine not in ENGINES:
        raise CampaignError(f"--engine: expected one of {', '.join(ENGINES)}, got {engine!r}")
    if engine == "native":
        return build_dir / "native" / "ClosedLoop.ssp", build_dir / "native" / "racloop.so"
    return build_dir / "ClosedLoop.ssp", None


def _read_done(path: Path) -> dict[int, dict[str, Any]]:
    done: dict[int, dict[str, Any]] = {}
    if not path.is_file():
        return done
    with path.open() as f:
        for line in f:
            line = line.strip()
            if not line:
                continue
            try:
                row = json.loads(line)
            except json.JSONDecodeError:
                continue  # a line cut by a kill: that case runs again
            done[int(row["case"])] = row
    return done


class Progress:
    """A progress line on stderr: count, rate, ETA (redrawn at most every 0.5 s)."""

    def __init__(self, total: int, enabled: bool) -> None:
        self.total, self.enabled = total, enabled
        self.t0 = time.perf_counter()
        self.last = 0.0
        self.n = 0

    def update(self, n: int, failed: int) -> None:
        self.n = n
        now = time.perf_counter()
        if not self.enabled or (now - self.last < 0.5 and n < self.total):
            return
        self.last = now
        rate = n / max(now - self.t0, 1e-9)
        eta = (self.total - n) / rate if rate > 0 else math.inf
        width = 30
        fill = int(width * n / max(self.total, 1))
        sys.stderr.write(f"\r[{'#' * fill}{'.' * (width - fill)}] {n}/{self.total} cases, "
                         f"{rate:.1f}/s, ETA {eta:.0f} s, {failed} failed ")
        if n >= self.total:
            sys.stderr.write("\n")
        sys.stderr.flush()


def run_campaign(spec: CampaignSpec, out: Path, *, ssp: Path, loop: Path | None = None,
                 workers: int | None = None, scheduler: str | None = None,
                 resume: bool = False, progress: bool = True,
                 on_result: Callable[[int, dict[str, Any]], None] | None = None
                 ) -> CampaignResult:
    """Run the cases of ``spec`` not yet in ``out/cases.jsonl`` on a dask cluster.

    Parameters
    ----------
    spec : CampaignSpec
    out : Path
        The results folder.
    ssp : Path
        The SSP every case co-simulates (its bytes go to the workers).
    loop : Path, optional
        The C loop (racloop.so, :mod:`racfmu.cloop`) to co-simulate with; its bytes go to the
        workers too. None: our Python master (:class:`racfmu.cosim.Session`).
    workers : int, optional
        Workers of the LocalCluster (default: one per core); ignored with ``scheduler``.
    scheduler : str, optional
        Address of an existing dask scheduler (``tcp://host:port``).
    resume : bool
        Keep the cases already in ``out`` and run the others. Without it, ``out`` must not
        hold results of a campaign yet.
    on_result : callable, optional
        Called with the number of cases finished so far and the last case's row (tests use
        it).

    Raises
    ------
    CampaignError
        ``out`` holds another campaign's results, or results without ``resume``; no
        cluster at ``scheduler``; a parameter name that is no FMU parameter.
    """
    from dask.distributed import Client, LocalCluster, as_completed

    if not logger.isEnabledFor(logging.INFO):  # dask's own INFO lines only with --verbose
        for name in [n for n in logging.root.manager.loggerDict if n.startswith("distributed")]:
            logging.getLogger(name).setLevel(logging.WARNING)
        logging.getLogger("distributed").setLevel(logging.WARNING)
    out.mkdir(parents=True, exist_ok=True)
    meta_path, jsonl = out / "campaign.json", out / "cases.jsonl"
    meta = {"digest": spec.digest, "samples": spec.samples, "ssp": str(ssp),
            "loop": None if loop is None else str(loop)}
    if meta_path.is_file():
        old = json.loads(meta_path.read_text())
        if old.get("digest") != spec.digest:
            raise CampaignError(f"{out}: holds the results of another campaign spec (digest "
                                f"{old.get('digest', '?')[:12]}, this spec {spec.digest[:12]}): "
                                "use another --out")
        if not resume and jsonl.is_file() and jsonl.stat().st_size:
            raise CampaignError(f"{out}: holds results of this campaign already: pass --resume "
                                "to run the missing cases, or use another --out")
    for f in (ssp, loop):
        if f is not None and not Path(f).is_file():
            raise CampaignError(f"{f}: not found (run make fmus)")
    check_names(spec, Path(ssp))
    meta_path.write_text(json.dumps(meta, indent=1))
    (out / "spec.toml").write_text(spec.text)
    cases = sample(spec)
    done = _read_done(jsonl) if resume else {}
    if resume and jsonl.is_file():  # drop a line cut by a kill before appending to the file
        tmp = jsonl.with_suffix(".tmp")
        tmp.write_text("".join(json.dumps(done[k]) + "\n" for k in sorted(done)))
        os.replace(tmp, jsonl)
    todo = [k for k in range(spec.samples) if k not in done]
    logger.info("campaign: %d cases, %d done before, %d to run", spec.samples, len(done),
                len(todo))
    t0 = time.perf_counter()
    ssp_bytes = Path(ssp).read_bytes()
    loop_bytes = Path(loop).read_bytes() if loop is not None else None
    counts = {"ok": 0, "diverged": 0, "failed": 0}
    for row in done.values():
        counts[row["status"]] = counts.get(row["status"], 0) + 1
    bar = Progress(spec.samples, progress)
    finished = len(done)
    t_write = 0.0
    last_table = time.perf_counter()
    if todo:
        cluster = None
        try:
            if scheduler:
                try:
                    client = Client(scheduler, timeout=30)
                except OSError as exc:
                    raise CampaignError(f"--scheduler {scheduler}: no dask scheduler there "
                                        f"({exc})") from None
            else:
                import dask

                if not logger.isEnabledFor(logging.INFO):  # (the workers' logs too)
                    dask.config.set({"logging.distributed": "warning"})
                cluster = LocalCluster(n_workers=workers or os.cpu_count() or 1,
                                       threads_per_worker=1, processes=True,
                                       dashboard_address=None, silence_logs=logging.WARNING)
                client = Client(cluster)
            with client, jsonl.open("a") as f:
                blob = client.scatter(ssp_bytes, broadcast=True)
                lib = client.scatter(loop_bytes, broadcast=True) if loop_bytes else None
                futures = [client.submit(run_case, k, cases[k], spec, blob, lib,
                                         key=f"case-{k}", pure=False) for k in todo]
                for fut in as_completed(futures):
                    row = fut.result()
                    tw = time.perf_counter()
                    f.write(json.dumps(row) + "\n")
                    f.flush()
                    os.fsync(f.fileno())
                    t_write += time.perf_counter() - tw
                    counts[row["status"]] = counts.get(row["status"], 0) + 1
                    finished += 1
                    bar.update(finished, counts["failed"])
                    if on_result is not None:
                        on_result(finished, row)
                    if time.perf_counter() - last_table > TABLE_EVERY:  # readable meanwhile
                        write_results(spec, out)
                        last_table = time.perf_counter()
                if cluster is not None:  # scheduler and workers down together, quietly
                    client.retire_workers(close_workers=True)
        except BaseException:  # (Ctrl-C, a lost scheduler): the table of what finished
            if jsonl.is_file():
                write_results(spec, out)
            raise
        finally:
            if cluster is not None:
                cluster.close()
    if not todo:
        bar.update(finished, counts["failed"])
    if todo:  # (what writing a case cost the driver, for the report)
        meta["write_seconds_per_case"] = t_write / len(todo)
        meta["seconds"] = time.perf_counter() - t0
        meta_path.write_text(json.dumps(meta, indent=1))
    write_results(spec, out)
    return CampaignResult(out=out, done_before=len(done), ran=len(todo), counts=counts,
                          seconds=time.perf_counter() - t0)


def write_results(spec: CampaignSpec, out: Path) -> Path:
    """``out/results.parquet`` (one row per case, in case order) and ``out/series.npz`` from
    ``out/cases.jsonl``."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    rows = _read_done(out / "cases.jsonl")
    names = list(spec.fixed) + [d.name for d in spec.dispersions]
    order = sorted(rows)
    cols: dict[str, list[Any]] = {"case": order,
                                  "status": [rows[k]["status"] for k in order],
                                  "error": [rows[k]["error"] for k in order],
                                  "diverged_at": [rows[k]["diverged_at"] for k in order]}
    for name in names:
        cols[name] = [rows[k]["params"].get(name) for k in order]
    for m in METRICS:
        cols[m] = [rows[k].get(m, math.nan) for k in order]
    for key in ("wall_time", "t_startup", "t_cosim", "t_metrics", "worker"):
        cols[key] = [rows[k][key] for k in order]
    dest = out / "results.parquet"
    pq.write_table(pa.table(cols), dest)
    grid = series_grid(spec)
    theta = np.array([_unpack(rows[k]["theta_series"]) for k in order],
                     dtype=np.float32).reshape(len(order), len(grid))
    u = np.array([_unpack(rows[k]["u_series"]) for k in order], dtype=np.float32).reshape(
        len(order), len(grid))
    np.savez_compressed(out / "series.npz", time=grid, case=np.array(order), theta=theta, u=u)
    return dest


def load_results(out: Path) -> dict[str, np.ndarray]:
    """``out/results.parquet`` as columns (numpy arrays)."""
    import pyarrow.parquet as pq

    table = pq.read_table(out / "results.parquet")
    return {name: table.column(name).to_numpy(zero_copy_only=False) for name in table.column_names}


def parameter_names(spec: CampaignSpec) -> Iterable[str]:
    """The fixed and the dispersed parameters' names, in spec order."""
    return [*spec.fixed, *(d.name for d in spec.dispersions)]
