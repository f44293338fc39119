"""``racfmu reproduce``: the paper's study (Figures 1-15) through the FMUs and the SSP.

Every run is a co-simulation of build/native/ClosedLoop.ssp (the native FMUs) under the C
loop, or with ``--engine python`` of build/ClosedLoop.ssp (the pythonfmu FMUs) with
:class:`racfmu.cosim.Session` (our Gauss-Seidel master, the same scheme), on the batch engine
of :mod:`racfmu.cosim.batch` (dask, the campaign's). The study:

- the paper's runs: each scenario of docs/design.md section 4 with MRAC and robust
  MRAC, and CRM in the last one (120 s, 1 ms);
- beyond the paper: a sensitivity sweep over rho at Lambda 0.8 and 0.5, the
  scenarios again with our synthesized K_rc, and a sweep of what could make
  MRAC's high-frequency oscillation appear (P from the LMI, larger rho, a coarser
  communication step, a first-order actuator).

The report (figures, metrics.json, index.html) is written by
:mod:`racfmu.study.reproduction_report`.
"""

from __future__ import annotations

import logging
import math
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from racfmu.errors import RacfmuError
from racfmu.files import C_SRC
from racfmu.study.metrics import cosim_metrics, diverged_text, rta_metrics

if TYPE_CHECKING:
    from racfmu.design import Design

logger = logging.getLogger(__name__)

#: The paper's scenarios (docs/design.md section 4) and the modes the study runs in each; their
#: numbers (Lambda, rho) are those of the SSP's parameter sets (:func:`scenario_values`).
#: L1 (mode 4, beyond the paper) flies beside the paper's controllers in each; it has no rho,
#: so its two runs at Lambda 0.8 are the same run.
SCENARIOS: dict[str, tuple[str, ...]] = {
    "lambda0.8-rho0.01": ("mrac", "robust", "l1"),
    "lambda0.8-rho1": ("mrac", "robust", "l1"),
    "lambda0.5-rho10": ("mrac", "robust", "crm", "l1"),
}
#: The L1 filter's bandwidths of the trade-off sweep [rad/s] (the shipped 10 in the middle),
#: flown at the paper's hardest Lambda (0.5) and in the noise condition.
L1_OMEGA_SWEEP = (1.0, 3.0, 10.0, 30.0, 100.0)
L1_SWEEP_SCENARIOS = {"tracking": "lambda0.5-rho10", "noise": "noise-lambda0.8-rho1"}
#: rho values of the sensitivity sweep (log scale, 0.01 to 100).
RHO_SWEEP = (0.01, 0.1, 1.0, 10.0, 100.0)
#: Communication steps of the oscillation investigation [s].
STEP_SWEEP = (0.005, 0.01, 0.02)
#: First-order actuator time constants of the oscillation investigation [s]
#: (bandwidths 50 and 20 rad/s; the paper's model has none).
ACTUATOR_SWEEP = (0.02, 0.05)

#: Beyond the paper: each condition is a scenario of the SSP (its numbers are in
#: its .ssv files) ...
ROBUSTNESS_CONDITIONS: dict[str, str] = {
    "failure": "fail-lambda1to0.4-t60",
    "noise": "noise-lambda0.8-rho1",
    "saturation": "sat3deg-lambda0.8-rho1",
}
#: ... flown by each variant: a mode and the controller parameters it changes.
ROBUSTNESS_VARIANTS: dict[str, tuple[str, dict[str, Any]]] = {
    "MRAC": ("mrac", {}),
    "robust MRAC": ("robust", {}),
    "CRM": ("crm", {}),
    "L1": ("l1", {}),
    # the modifications on MRAC: with the paper's K_rc robust MRAC barely adapts
    # (|lambda_hat| stays near 2e-3 in the failure case), so there they change nothing
    "MRAC + projection": ("mrac", {"projection": True, "lambda_hat_max": 0.1,
                                   "theta_hat_max": 3.0}),
    "MRAC + sigma-mod": ("mrac", {"sigma_mod": 0.1}),
    "MRAC + e-mod": ("mrac", {"e_mod": 1.0}),
    "MRAC + dead zone": ("mrac", {"dead_zone": 0.002}),
}
#: The saturation condition also flies robust MRAC without its anti-windup.
NO_ANTI_WINDUP = ("robust, no anti-windup", ("robust", {"anti_windup": False}))

#: The start: the plant away from trim, at the corner of the default campaign's
#: dispersion (alpha0, q0 in rad, rad/s), flown with x_m_init 0 (the paper's) and 1.
START_SCENARIO = "lambda0.8-rho1"
START_STATE = {"alpha0": 0.0349, "q0": 0.0349}

#: Signals returned for figures (besides time).
KEEP = ("command.r", "plant.alpha", "plant.theta", "plant.q", "controller.u",
        "controller.u_rc", "controller.xm[1]", "controller.xm[2]", "controller.xm[3]",
        "controller.xm[4]", "controller.e[1]", "controller.e[2]", "controller.e[3]",
        "controller.e[4]", "controller.V", "controller.rta_active")


@dataclass(frozen=True)
class Job:
    """One co-simulation of the study."""

    key: str
    scenario: str
    mode: str
    group: str
    overrides: dict[str, dict[str, Any]] = field(default_factory=dict)
    step_size: float | None = None  # None: the SSD's DefaultExperiment
    keep: bool = False
    label: dict[str, Any] = field(default_factory=dict)
    ssp: str | None = None  # another SSP than the study's (e.g. the RBF controller's)


@dataclass
class JobResult:
    """Metrics (or the error) of a job, and its signals when kept."""

    job: Job
    metrics: dict[str, float] | None
    error: str | None
    wall: float
    signals: dict[str, np.ndarray] | None = None


def _override(Lam: float | None = None, rho: float | None = None,
              controller: dict[str, Any] | None = None) -> dict[str, dict[str, Any]]:
    out: dict[str, dict[str, Any]] = {"controller": dict(controller or {}), "plant": {}}
    if Lam is not None:
        out["plant"]["Lambda"] = Lam
    if rho is not None:
        out["controller"].update(rho_lambda=rho, rho_theta=rho)
    return out


def scenario_values(ssp: str | Path) -> dict[str, tuple[float, float]]:
    """(Lambda, rho) of each scenario of :data:`SCENARIOS`, read from the SSP's parameter
    sets (``resources/<id>.plant.ssv``: Lambda; ``<id>.controller.ssv``: rho_lambda).

    Raises
    ------
    RacfmuError
        A scenario or one of its two numbers is missing from the SSP.
    """
    from racfmu.ssp import SSPArchive, SSPError

    arch = SSPArchive(ssp)
    out = {}
    for sid in SCENARIOS:
        try:
            params = arch.parameters(sid)
        except SSPError as exc:
            raise RacfmuError(f"{ssp}: {exc}") from None
        try:
            out[sid] = (float(params["plant"]["Lambda"]),
                        float(params["controller"]["rho_lambda"]))
        except KeyError as exc:
            raise RacfmuError(f"{ssp}: scenario {sid}: expected a value of {exc.args[0]} in "
                              "its parameter sets, got none") from None
    return out


def plant_disturbance(ssp: str | Path) -> tuple[Any, ...]:
    """d_p(t) of the plant FMU inside the SSP (its bundled resources/model/plant.toml)."""
    import io
    import tempfile
    import zipfile

    from racfmu.model import load_plant
    from racfmu.ssp import SSPArchive

    arch = SSPArchive(ssp)
    src = arch.ssd.components["plant"].source
    with zipfile.ZipFile(io.BytesIO(arch.files[src])) as z, \
            tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "plant.toml"
        path.write_bytes(z.read("resources/model/plant.toml"))
        return load_plant(path).disturbance


#: The regressor comparison: a plant with a matched sin(alpha) term, flown with
#: the paper's Theta(x) and with the RBF network of design.toml (built by racfmu reproduce).
REGRESSOR_SCENARIO = "sin-lambda0.8-rho1"


#: Run-time assurance (not in the paper): the cases that break the adaptive controller, or
#: that the issue names, each a scenario, a mode, overrides and a step (None: the SSD's) ...
RTA_CASES: dict[str, tuple[str, str, dict[str, dict[str, Any]], float | None]] = {
    "robust MRAC, u_delay 20 ms": ("lambda0.8-rho1", "robust", {"plant": {"u_delay": 0.02}},
                                   None),
    "robust MRAC, 20 ms step": ("lambda0.8-rho1", "robust", {}, 0.02),
    "MRAC, rho 100, u_delay 200 ms": (
        "lambda0.8-rho1", "mrac", {"controller": {"rho_lambda": 100.0, "rho_theta": 100.0},
                                   "plant": {"u_delay": 0.2}}, None),
    "robust MRAC, sensor noise": (ROBUSTNESS_CONDITIONS["noise"], "robust", {}, None),
    "robust MRAC, elevator failure": (ROBUSTNESS_CONDITIONS["failure"], "robust", {}, None),
}
#: ... flown with the monitor off, on, and on and latched (the defaults otherwise).
RTA_ARMS: dict[str, dict[str, Any]] = {"off": {"rta": False}, "on": {"rta": True},
                                        "on, latched": {"rta": True, "rta_latch": True}}


def rta_jobs() -> list[Job]:
    """The run-time assurance group: each of :data:`RTA_CASES` in each of :data:`RTA_ARMS`,
    and the paper's runs (:data:`SCENARIOS`) with the monitor on (its nuisance trips).
    """
    jobs = []
    for case, (sid, mode, over, h) in RTA_CASES.items():
        for arm, ctl in RTA_ARMS.items():
            ov = {"controller": {**over.get("controller", {}), **ctl},
                  "plant": dict(over.get("plant", {}))}
            jobs.append(Job(f"rta/{case}/{arm}", sid, mode, "rta", ov, step_size=h,
                            keep=case == "robust MRAC, u_delay 20 ms",
                            label={"case": case, "arm": arm}))
    for sid, modes in SCENARIOS.items():
        for mode in modes:
            jobs.append(Job(f"rta/nominal/{sid}/{mode}", sid, mode, "rta_nominal",
                            {"controller": {"rta": True}}, label={"scenario": sid}))
    return jobs


def study_jobs(design: Design | None, scenarios: dict[str, tuple[float, float]],
               sweeps: bool = True, rbf_ssp: str | Path | None = None) -> list[Job]:
    """All runs of the study; ``design`` (:class:`racfmu.design.Design`) is needed only for
    the sweeps (our K_rc and the LMI's P), ``scenarios`` the
    (Lambda, rho) of each scenario (:func:`scenario_values`), ``rbf_ssp`` the SSP whose
    controller has the RBF regressor (the comparison of regressors; None: not run).
    """
    jobs = [Job(f"{sid}/{mode}", sid, mode, "paper", keep=True,
                label={"Lambda": scenarios[sid][0], "rho": scenarios[sid][1]})
            for sid, modes in SCENARIOS.items() for mode in modes]
    if not sweeps:
        return jobs
    if design is None:
        raise ValueError("study_jobs: the sweeps need the design (our K_rc, the LMI's P)")
    main = set(scenarios.values())
    for Lam in sorted({Lam for Lam, _ in main}, reverse=True):  # the scenarios' Lambdas
        for rho in RHO_SWEEP:
            for mode in ("mrac", "robust"):
                if (Lam, rho) in main:
                    continue  # the paper's own run serves
                jobs.append(Job(f"sweep/Lambda{Lam:g}-rho{rho:g}/{mode}", "lambda0.8-rho1",
                                mode, "rho_sweep", _override(Lam, rho),
                                label={"Lambda": Lam, "rho": rho}))
    krc = {f"Krc[{i + 1}]": float(v) for i, v in enumerate(design.synthesis.Krc)}
    for sid, (Lam, rho) in scenarios.items():
        jobs.append(Job(f"ours/{sid}/robust", sid, "robust", "synthesized_krc",
                        _override(controller=krc), keep=True, label={"Lambda": Lam, "rho": rho}))
    # what could make MRAC's high-frequency oscillation appear (Lambda 0.5, rho 10)
    n = len(design.synthesis.P)
    P_lmi = {f"P[{i + 1},{j + 1}]": float(design.synthesis.P[i, j])
             for i in range(n) for j in range(n)}
    for mode in ("mrac", "robust"):
        jobs.append(Job(f"osc/P_lmi/{mode}", "lambda0.5-rho10", mode, "oscillation",
                        _override(controller={"P_auto": False, **P_lmi}),
                        label={"factor": "P from the LMI (X^-1)"}))
        jobs.append(Job(f"osc/rho1000/{mode}", "lambda0.5-rho10", mode, "oscillation",
                        _override(rho=1000.0), label={"factor": "rho = 1000"}))
        for tau in ACTUATOR_SWEEP:
            jobs.append(Job(f"osc/actuator{tau * 1e3:g}ms/{mode}", "lambda0.5-rho10", mode,
                            "oscillation", {"plant": {"tau_act": tau}},
                            label={"factor": f"actuator, time constant {tau * 1e3:g} ms"}))
        for h in STEP_SWEEP:
            jobs.append(Job(f"osc/h{h * 1e3:g}ms/{mode}", "lambda0.5-rho10", mode,
                            "oscillation", step_size=h,
                            label={"factor": f"communication step {h * 1e3:g} ms"}))
    for cond, sid in ROBUSTNESS_CONDITIONS.items():
        variants = list(ROBUSTNESS_VARIANTS.items())
        if cond == "saturation":
            variants.append(NO_ANTI_WINDUP)
        for name, (mode, params) in variants:
            jobs.append(Job(f"robustness/{cond}/{name}", sid, mode, "robustness",
                            {"controller": dict(params)}, keep=cond == "failure",
                            label={"condition": cond, "variant": name}))
    cP = design.certified_P
    if cP is not None:  # the shipped K_rc with the P that certifies it (eq. 25-31)
        P_cert = {f"P[{i + 1},{j + 1}]": float(cP[i, j]) for i in range(n) for j in range(n)}
        for sid, (Lam, rho) in scenarios.items():
            jobs.append(Job(f"certified/{sid}/robust", sid, "robust", "certified",
                            _override(controller={"P_auto": False, **P_cert}),
                            label={"Lambda": Lam, "rho": rho}))
    for what, sid in L1_SWEEP_SCENARIOS.items():
        for w in L1_OMEGA_SWEEP:
            jobs.append(Job(f"l1_sweep/{what}/omega{w:g}", sid, "l1", "l1_sweep",
                            {"controller": {"l1_omega": w}},
                            label={"condition": what, "omega": w}))
    for mode in ("mrac", "robust", "crm"):
        for init in (0, 1):
            jobs.append(Job(f"start/x_m_init{init}/{mode}", START_SCENARIO, mode, "start",
                            {"plant": dict(START_STATE), "controller": {"x_m_init": init}},
                            label={"x_m_init": init}))
    jobs += rta_jobs()
    if rbf_ssp is not None:
        for reg, path in (("paper", None), ("rbf", str(rbf_ssp))):
            for mode in ("mrac", "robust"):
                jobs.append(Job(f"regressor/{reg}/{mode}", REGRESSOR_SCENARIO, mode,
                                "regressor", label={"regressor": reg}, ssp=path))
    return jobs


def run_job(job: Job, stop_time: float | None, ssp_bytes: dict[str, bytes],
            loop_bytes: bytes | None = None) -> JobResult:
    """Run one job on a worker of the batch engine (:mod:`racfmu.cosim.batch`): under our
    Python master, or with ``loop_bytes`` (``racloop.so``) under the C loop, the same
    scheme. ``ssp_bytes`` maps an SSP's name to its bytes: the study's (``""``) and the
    job's own (:attr:`Job.ssp`). Never raises: a run that fails is a result with its error.
    """
    from racfmu.cosim.batch import worker_session

    t0 = time.perf_counter()
    try:
        session, _ = worker_session(ssp_bytes[job.ssp or ""], loop_bytes)
        res = session.run(scenario=job.scenario, mode=job.mode, stop_time=stop_time,
                          step_size=job.step_size, overrides=job.overrides)
    except RacfmuError as exc:
        return JobResult(job, None, str(exc), time.perf_counter() - t0)
    except Exception as exc:  # noqa: BLE001 - a worker must return, not die (not all
        # exceptions survive pickling back to the parent)
        return JobResult(job, None, f"internal error {exc!r}", time.perf_counter() - t0)
    data = res.data
    signals = None
    if job.keep:
        signals = {"time": np.asarray(data["time"])}
        signals.update({k: np.asarray(data[k]) for k in KEEP})
    metrics: dict[str, Any] = cosim_metrics(data)
    metrics.update(rta_metrics(data))  # (the monitor's switches, max |alpha|)
    # a diverged closed loop is a result: its metrics cover the run up to that time
    metrics["diverged_at"] = res.diverged_at
    metrics["warnings"] = list(res.warnings)  # (the FMUs' own words, e.g. the step limit)
    t_fail = float(res.parameters.get("plant", {}).get("t_fail", np.inf))
    after = data["time"] >= t_fail - 1e-9
    if np.isfinite(t_fail) and after.sum() > 2:  # the same metrics after the failure alone
        metrics["after_failure"] = cosim_metrics(data[after])
    # tracking of the command itself: the hedged reference model of the anti-windup moves
    # with the limits, so rms_tracking alone would flatter a saturated run
    metrics["rms_command_error"] = float(np.sqrt(np.mean(
        (data["plant.theta"] - data["command.r"]) ** 2)))
    # the start (x_m_init): the peak of |u| in the first second and after it
    u, first = np.abs(data["controller.u"]), data["time"] <= 1.0
    metrics["max_u_first_s"] = float(u[first].max())
    metrics["max_u_after_1s"] = float(u[~first].max()) if (~first).any() else math.nan
    return JobResult(job, metrics, None, time.perf_counter() - t0, signals)


#: The modules whose code makes a run's result (a change in any of them: nothing reused).
_RESULT_CODE = tuple(Path(__file__).resolve().parents[1] / f for f in (
    "cosim/master.py", "cosim/cloop.py", "cosim/batch.py", "study/metrics.py",
    "study/reproduce.py", "values.py", "ssp.py", "battery/host.py")) + (C_SRC / "loop" / "loop.c",)


def job_key(job: Job, ssp_digest: str, stop_time: float | None) -> str:
    """What determines a job's result: the SSP's content, the job's scenario, mode,
    overrides, step and kept signals, the stop time and the code that runs and measures it.
    """
    import hashlib
    import json

    code = hashlib.sha256(b"".join(f.read_bytes() for f in _RESULT_CODE)).hexdigest()
    spec = json.dumps([ssp_digest, code, stop_time, job.key, job.scenario, job.mode,
                       job.overrides, job.step_size, job.keep], sort_keys=True, default=repr)
    return hashlib.sha256(spec.encode()).hexdigest()


def study_keys(ssp: str | Path, jobs: list[Job], stop_time: float | None) -> dict[str, str]:
    """The key of each job's result (:func:`job_key`), by job: the SSPs' contents read once."""
    from racfmu.ssp import SSPArchive

    digests: dict[str, str] = {}

    def key(job: Job) -> str:
        path = str(job.ssp or ssp)
        if path not in digests:
            digests[path] = SSPArchive(path).content_digest()
        return job_key(job, digests[path], stop_time)

    return {job.key: key(job) for job in jobs}


def run_study(ssp: str | Path, jobs: list[Job], stop_time: float | None = None, workers: int = 2,
              progress: bool = False, cache: Path | None = None, force: bool = False,
              loop: str | Path | None = None, scheduler: str | None = None,
              keys: dict[str, str] | None = None) -> tuple[dict[str, JobResult], int]:
    """Run ``jobs`` with the batch engine (:mod:`racfmu.cosim.batch`, the campaign's): on a
    LocalCluster of ``workers`` processes, or on the dask cluster at ``scheduler``; under
    the C loop ``loop`` (racloop.so, native FMUs) when given, else our Python master.

    The SSPs and the loop go to the workers as bytes; each worker keeps its FMU instances
    between jobs (fmi2Reset). Long jobs are submitted first so the workers finish together.
    With ``cache`` (a folder), a job whose inputs did not change (:func:`job_key`) is read
    from there instead of run again, unless ``force``; each job is stored there as it ends
    (an interrupted study resumes where it stopped); a job that failed is never kept.
    ``progress``: a tqdm bar on stderr (only on a terminal); ``keys``: the jobs' keys when
    already computed (:func:`study_keys`). Returns the results and how many were reused.
    """
    from tqdm import tqdm

    from racfmu.cosim.batch import run_batches
    from racfmu.study import runcache

    ssp = str(ssp)
    results: dict[str, JobResult] = {}
    if cache is not None and keys is None:
        keys = study_keys(ssp, jobs, stop_time)
    keys = keys or {}
    other = runcache.foreign(cache) if cache is not None else []
    if other:
        logger.warning("cache: ignored %d file(s) that are not entries of this racfmu, never "
                       "opened (e.g. %s; an older racfmu's pickles can be deleted)",
                       len(other), other[0].name)
    if cache is not None and not force:
        for job in jobs:
            f = runcache.entry_path(cache, keys[job.key])
            if f.is_file():
                try:
                    metrics, wall, signals = runcache.read(f, keys[job.key], job)
                except runcache.EntryError as exc:  # named, and the run made again
                    logger.warning("cache: ignored %s: %s", f, exc)
                    continue
                results[job.key] = JobResult(job, metrics, None, wall, signals)
    reused = len(results)
    order = sorted((j for j in jobs if j.key not in results), key=lambda j: j.step_size or 0.0)
    if not order:
        return results, reused

    said: set[str] = set()
    with tqdm(total=len(jobs), initial=reused, unit="run", desc="reproduce",
              disable=None if progress else True, file=sys.stderr) as bar:

        def done(r: JobResult) -> None:
            results[r.job.key] = r
            if cache is not None and r.error is None and r.metrics is not None:
                runcache.write(cache, keys[r.job.key], r.job, r.metrics, r.wall, r.signals)
            status = _status(r)
            for w in (r.metrics or {}).get("warnings") or ():
                if w not in said:  # (each once in a reproduce: the FMU's own words)
                    said.add(w)
                    logger.warning("%s: warning: %s", r.job.key, w)
            (logger.warning if r.error is not None else logger.info)(
                "%s: %s (%.1f s)", r.job.key, status, r.wall)
            bar.update(1)
            if status != "ok":
                bar.set_postfix_str(f"{r.job.key}: {status[:40]}", refresh=False)

        blobs = {"": Path(ssp).read_bytes()}
        blobs.update({j.ssp: Path(j.ssp).read_bytes() for j in order if j.ssp})
        run_batches(workers, scheduler, run_job,
                    ((f"job-{i}", (job, stop_time)) for i, job in enumerate(order)),
                    (blobs, Path(loop).read_bytes() if loop else None), done)
    if cache is not None:  # (bounded: this study's entries and one study's worth of others)
        gone = runcache.prune(cache, set(keys.values()), len(jobs))
        if gone:
            logger.info("cache: removed %d entries of earlier studies (%s keeps this "
                        "study's and the %d newest others)", gone, cache, len(jobs))
    return results, reused


def _status(r: JobResult) -> str:
    """``ok``, ``diverged at t = ...`` or ``FAILED (not evaluated): ...``."""
    if r.error is not None:
        return "FAILED (not evaluated): " + r.error[:200]
    return (diverged_text(r.metrics) if r.metrics is not None else None) or "ok"
