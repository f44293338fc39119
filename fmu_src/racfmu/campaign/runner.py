"""Running a campaign on dask.distributed (``racfmu campaign SPEC.toml``).

Every case is one co-simulation of the shipped SSP with our master
(:class:`racfmu.cosim.Session`, or the C loop :class:`racfmu.cosim.cloop.CSession`), its metrics
those of the reproduction (:func:`racfmu.study.metrics.cosim_metrics`).

- **Deterministic**: the parameters of every case are drawn up front from the seed
  (:func:`racfmu.campaign.spec.case_table`), and a case is a deterministic co-simulation: the
  same spec gives the same table whatever the number of workers.
- **Nothing lost** (:mod:`racfmu.campaign.store`): one campaign per folder (an OS lock);
  each finished case is appended to ``DIR/cases.jsonl`` at once (flushed and synced), and
  ``DIR/results.parquet`` is replaced from it every minute, at the end and when the campaign
  is interrupted; ``--resume`` validates what is there and runs only the missing cases; a
  case that raises is a row with status ``failed`` and its error; dask re-runs the cases of a
  worker that dies.
- **Bounded**: the batch engine of :mod:`racfmu.cosim.batch` (the one ``racfmu reproduce``
  uses too): cases go to the cluster through a window of a few per worker (the driver's
  memory does not grow with the number of samples); without a scheduler address a
  LocalCluster of at most one worker per core; with one, an existing cluster, reached
  within a timeout or refused. The SSP travels to the workers as bytes: no shared file
  system is assumed. Each worker extracts it once and keeps its FMU instances for all its
  cases (fmi2Reset between cases), and removes its folders when it closes.

Results: ``DIR/results.parquet`` (one row per case), ``DIR/series.npz`` (theta and u of
each case on a coarse grid, for the envelopes) and the report ``DIR/index.html``
(:mod:`racfmu.campaign.campaign_report`).
"""

from __future__ import annotations

import json
import logging
import math
import os
import shutil
import socket
import sys
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from itertools import islice
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from racfmu.campaign.spec import (
    CASE_EXTRAS,
    METRICS,
    SERIES_DT,
    STEP,
    CampaignError,
    CampaignSpec,
    case_table,
    check_spec,
    overrides_of,
    read_spec,
)
from racfmu.campaign.store import (
    FolderLock,
    append_rows,
    check_identity,
    identity,
    new_index,
    pack,
    read_rows,
    series_grid,
    write_results,
)
from racfmu.cosim.batch import check_workers, run_batches, worker_session
from racfmu.errors import RacfmuError
from racfmu.study.metrics import METRIC_COLUMNS

logger = logging.getLogger(__name__)

ENGINES = ("native", "python")
#: Seconds between two writes of results.parquet while a campaign runs (cases.jsonl gets
#: every case at once), at least: the rewrite reads every row so far (2.5 s for 10^4 cases),
#: so the wait is also at least 1 / TABLE_SHARE times the last rewrite's duration (the
#: driver spends at most that share of its time rewriting, at any number of cases).
TABLE_EVERY = 60.0
TABLE_SHARE = 0.1
#: Cases per dask task under the C loop (one case each under the Python master, which takes
#: seconds a case): dask's scheduler and client cost the driver about 4.6 ms of CPU a task,
#: taken from the workers' two cores (measured: 4.6 ms a task of one case, 1.8 ms a case in
#: tasks of four; ``make bench``).
CASES_PER_TASK = 4


# ---------------------------------------------------------------- one case (on a worker)
def run_case(case: int, params: dict[str, Any], spec: CampaignSpec,
             ssp_bytes: bytes, loop_bytes: bytes | None = None) -> dict[str, Any]:
    """One case: the co-simulation, its metrics, the coarse series (never raises: a
    failure is a row with status ``failed`` and the error).
    """
    from racfmu.study.metrics import cosim_metrics, late_tracking

    row: dict[str, Any] = {"case": case, "status": "ok", "error": "", "diverged_at": math.nan,
                           "worker": f"{socket.gethostname()}:{os.getpid()}"}
    row.update({k: math.nan for k in CASE_EXTRAS})
    h = float(params.get(STEP, spec.step_size))
    t_all = time.perf_counter()
    t_start = t_cosim = t_metrics = 0.0
    n = len(series_grid(spec))
    theta_s, u_s = np.full(n, np.nan), np.full(n, np.nan)
    try:
        session, t_start = worker_session(ssp_bytes, loop_bytes)
        t0 = time.perf_counter()
        kw: dict[str, Any] = {}
        if hasattr(session, "columns"):  # the C loop: record only what the metrics read,
            # column by column (the metrics read whole signals)
            kw["record"] = [*METRIC_COLUMNS, *(c for c in session.columns
                                               if c.startswith("controller.theta_hat[")),
                            *(c for c in ("controller.rta_switches",) if c in session.columns)]
            kw["layout"] = "columns"
        res = session.run(scenario=spec.scenario, stop_time=spec.stop_time,
                          step_size=h, overrides=overrides_of(params), **kw)
        t_cosim = time.perf_counter() - t0
        t0 = time.perf_counter()
        data = res.data
        names = data.names if hasattr(data, "names") else data.dtype.names
        row.update(max_alpha=float(np.max(np.abs(data["plant.alpha"]))),
                   max_theta=float(np.max(np.abs(data["plant.theta"]))),
                   late_tracking=late_tracking(data),
                   rta_switches=float(data["controller.rta_switches"][-1])
                   if "controller.rta_switches" in names else math.nan)
        stride = max(1, round(SERIES_DT / h))
        for into, name in ((theta_s, "plant.theta"), (u_s, "controller.u")):
            coarse = data[name][::stride][:n]
            into[: len(coarse)] = coarse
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
    row["theta_series"] = pack(theta_s)
    row["u_series"] = pack(u_s)
    return row


def run_cases(block: list[tuple[int, dict[str, Any]]], spec: CampaignSpec,
              ssp_bytes: bytes, loop_bytes: bytes | None = None) -> list[dict[str, Any]]:
    """The rows of :func:`run_case` for each ``(case, params)`` of ``block`` (one dask
    task).
    """
    return [run_case(k, params, spec, ssp_bytes, loop_bytes) for k, params in block]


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
    pythonfmu FMUs) under our Python master.
    """
    if engine not in ENGINES:
        raise CampaignError(f"--engine: expected one of {', '.join(ENGINES)}, got {engine!r}")
    if engine == "native":
        return build_dir / "native" / "ClosedLoop.ssp", build_dir / "native" / "racloop.so"
    return build_dir / "ClosedLoop.ssp", None


def run_campaign(spec: CampaignSpec, out: Path, *, ssp: Path, loop: Path | None = None,
                 workers: int | None = None, scheduler: str | None = None,
                 resume: bool = False, progress: bool = True,
                 on_result: Callable[[int, dict[str, Any]], None] | None = None,
                 on_start: Callable[[int, int], None] | None = None) -> CampaignResult:
    """Run the cases of ``spec`` not yet in ``out/cases.jsonl`` on a dask cluster.

    Parameters
    ----------
    spec : CampaignSpec
    out : Path
        The results folder (held with an OS lock while the campaign runs).
    ssp : Path
        The SSP every case co-simulates (its bytes go to the workers).
    loop : Path, optional
        The C loop (racloop.so, :mod:`racfmu.cosim.cloop`) to co-simulate with; its bytes go to the
        workers too. None: our Python master (:class:`racfmu.cosim.Session`).
    workers : int, optional
        Workers of the LocalCluster (default and at most: one per core); ignored with
        ``scheduler``.
    scheduler : str, optional
        Address of an existing dask scheduler (``tcp://host:port``).
    resume : bool
        Keep the cases already in ``out`` (validated against this spec, SSP and master) and
        run the others. Without it, ``out`` must not hold results of a campaign yet.
    on_result : callable, optional
        Called with the number of cases finished so far and the last case's row (tests use
        it).
    on_start : callable, optional
        Called with the number of cases to run and of those done before, once everything
        is checked and before the cluster starts (the CLI announces the campaign there).

    Raises
    ------
    CampaignError
        ``out`` is in use by another campaign, holds another campaign's results, or results
        without ``resume``, or damaged results; no cluster at ``scheduler``; a parameter
        name or value that the FMUs do not take; more workers than cores.
    """
    n_workers = check_workers(workers, scheduler)
    for f in (ssp, loop):
        if f is not None and not Path(f).is_file():
            raise CampaignError(f"{f}: not found (run make fmus)")
    types = check_spec(spec, Path(ssp))  # (names, scenario, values: before anything starts)
    from racfmu.ssp import SSPArchive

    ident = identity(spec, Path(ssp), None if loop is None else Path(loop),
                     SSPArchive(ssp).fmu_guids())
    lock = FolderLock(out)
    with lock:
        try:
            return _run_locked(spec, out, ssp, loop, types, ident, n_workers, scheduler,
                               resume, progress, on_result, on_start)
        except RacfmuError:  # (CampaignError, BatchError: no cluster)
            rows = out / "cases.jsonl"
            if lock.created and not (rows.is_file() and rows.stat().st_size > 0):
                shutil.rmtree(out, ignore_errors=True)  # (a run that never started)
            raise


def _run_locked(spec: CampaignSpec, out: Path, ssp: Path, loop: Path | None,
                types: dict[str, str], ident: dict[str, Any], workers: int,
                scheduler: str | None, resume: bool, progress: bool,
                on_result: Callable[[int, dict[str, Any]], None] | None,
                on_start: Callable[[int, int], None] | None) -> CampaignResult:
    meta_path, jsonl = out / "campaign.json", out / "cases.jsonl"
    has_rows = jsonl.is_file() and jsonl.stat().st_size > 0
    if meta_path.is_file():
        check_identity(out, ident)
        if has_rows and not resume:
            raise CampaignError(f"{out}: holds results of this campaign already: pass --resume "
                                "to run the missing cases, or use another --out")
    elif has_rows:
        raise CampaignError(f"{out}: holds cases.jsonl without campaign.json: expected an "
                            "empty folder or a campaign's results folder")
    cases = case_table(spec, types)
    counts = {"ok": 0, "diverged": 0, "failed": 0}
    index = new_index(spec)  # (where each finished case's row is: 8 bytes a sample)
    if resume:
        for row in read_rows(out, spec, cases, repair=True, index=index):
            counts[row["status"]] += 1
    n_done = int(np.count_nonzero(index >= 0))
    meta = dict(ident, samples=spec.samples, ssp=str(ssp),
                loop=None if loop is None else str(loop))
    meta_path.write_text(json.dumps(meta, indent=1))
    (out / "spec.toml").write_text(spec.text)
    todo = (int(k) for k in np.flatnonzero(index < 0))
    n_todo = spec.samples - n_done
    logger.info("campaign: %d cases, %d done before, %d to run", spec.samples, n_done,
                n_todo)
    if on_start is not None:
        on_start(n_todo, n_done)
    t0 = time.perf_counter()
    stats = {"finished": n_done, "t_write": 0.0}
    with tqdm(total=spec.samples, initial=n_done, unit="case", desc="campaign",
              disable=None if progress else True, file=sys.stderr) as bar:
        if n_todo:
            try:
                _collect(spec, out, cases, index, todo, Path(ssp), loop, workers, scheduler,
                         counts, bar, stats, on_result)
            except BaseException:  # (Ctrl-C, a lost scheduler): the table of what finished
                if jsonl.is_file():
                    write_results(spec, out, cases, index)
                raise
    if n_todo:  # (what writing a case cost the driver, for the report)
        meta["write_seconds_per_case"] = stats["t_write"] / n_todo
        meta["seconds"] = time.perf_counter() - t0
        meta_path.write_text(json.dumps(meta, indent=1))
    if jsonl.is_file():
        write_results(spec, out, cases, index)
    return CampaignResult(out=out, done_before=n_done, ran=n_todo, counts=counts,
                          seconds=time.perf_counter() - t0)


def _collect(spec: CampaignSpec, out: Path, cases: Any, index: np.ndarray,
             todo: Iterator[int], ssp: Path,
             loop: Path | None, workers: int, scheduler: str | None, counts: dict[str, int],
             bar: tqdm, stats: dict[str, Any],
             on_result: Callable[[int, dict[str, Any]], None] | None) -> None:
    """Run the cases ``todo`` with the batch engine, :data:`CASES_PER_TASK` a task under the
    C loop, and append each block's rows as it ends.
    """
    with (out / "cases.jsonl").open("ab") as f:
        last_table, wait = time.perf_counter(), TABLE_EVERY

        def done(rows: list[dict[str, Any]]) -> None:
            nonlocal last_table, wait
            tw = time.perf_counter()
            starts = append_rows(f, rows)  # (durable before any of them counts as done)
            stats["t_write"] += time.perf_counter() - tw
            for row, start in zip(rows, starts, strict=True):  # (all in the table, even
                index[row["case"]] = start  # when a callback below interrupts)
            for row in rows:
                counts[row["status"]] += 1
                stats["finished"] += 1
                bar.update(1)
                if counts["failed"]:
                    bar.set_postfix(failed=counts["failed"], refresh=False)
                if on_result is not None:
                    on_result(stats["finished"], row)
            if time.perf_counter() - last_table > wait:  # readable meanwhile
                t_table = time.perf_counter()
                write_results(spec, out, cases, index)
                last_table = time.perf_counter()
                wait = max(TABLE_EVERY, (last_table - t_table) / TABLE_SHARE)

        per_task = CASES_PER_TASK if loop is not None else 1
        blocks = iter(lambda: list(islice(todo, per_task)), [])
        shared = (Path(ssp).read_bytes(), Path(loop).read_bytes() if loop else None)
        run_batches(workers, scheduler, run_cases,
                    ((f"cases-{b[0]}", ([(k, cases[k]) for k in b], spec)) for b in blocks),
                    shared, done)


def default_out(build_dir: Path | None) -> Path:
    """A campaign's folder when none is given: ``campaign/`` in the build folder."""
    from racfmu.files import default_build_dir

    return (Path(build_dir) if build_dir else default_build_dir()) / "campaign"


def kept_text(out: Path) -> str:
    """What an interrupted or failed campaign kept in ``out``, for its one line."""
    rows = out / "cases.jsonl"
    kept = rows.read_bytes().count(b"\n") if rows.is_file() else 0
    return f"{kept} cases kept in {out}; the same command with --resume runs the others"


def campaign_command(spec_file: str | Path, *, out: Path | None = None,
                     build_dir: Path | None = None, engine: str = "native",
                     workers: int | None = None, scheduler: str | None = None,
                     resume: bool = False, progress: bool = True,
                     say: Callable[[str], None] = logger.warning) -> tuple[list[str], int]:
    """``racfmu campaign``: the campaign of ``spec_file`` (:func:`run_campaign`) and its
    report (:func:`racfmu.campaign.campaign_report.write_report`).

    ``say`` tells the user what runs where before it starts (unless ``progress`` is off)
    and how many cases failed. Returns the lines for the user (counts, the table, the
    report) and the exit status: 1 when a case failed (not evaluated), else 0.

    Raises
    ------
    RacfmuError
        A bad spec, engine, worker count or scheduler (before any case runs).
    """
    from racfmu.campaign.campaign_report import write_report
    from racfmu.files import default_build_dir

    spec = read_spec(spec_file)
    ssp, loop = engine_files(engine, Path(build_dir) if build_dir else default_build_dir())
    if workers is not None and workers < 1:
        raise CampaignError(f"--workers: expected >= 1, got {workers}")
    out = Path(out) if out else default_out(build_dir)
    where = scheduler or f"a local cluster of {workers or os.cpu_count()} workers"

    def announce(todo: int, before: int) -> None:
        say(f"{todo} cases of {ssp} ({before} done before), {spec.stop_time:g} s each, on "
            f"{where}")

    arms = [(name, spec.arm(name), out / name) for name, _ in spec.arms] or [
        ("", spec, out)]
    lines: list[str] = []
    failed = 0
    for name, arm_spec, arm_out in arms:
        if name and progress:
            say(f"arm {name}: {', '.join(f'{k} = {v}' for k, v in dict(spec.arms)[name].items())}")
        res = run_campaign(arm_spec, arm_out, ssp=ssp, loop=loop, workers=workers,
                           scheduler=scheduler, resume=resume, progress=progress,
                           on_start=announce if progress else None)
        index = write_report(arm_spec, arm_out, str(ssp))
        c = res.counts
        lines += [f"{name + ': ' if name else ''}{res.ran} cases run ({res.done_before} done "
                  f"before) in {res.seconds:.1f} s: {c.get('ok', 0)} ok, "
                  f"{c.get('diverged', 0)} diverged, {c.get('failed', 0)} failed",
                  f"results: {(arm_out / 'results.parquet').resolve()}",
                  f"report: {index.resolve()}"]
        failed += c.get("failed", 0)
    if spec.arms:
        from racfmu.campaign.campaign_report import arms_summary, write_arms_report

        index = write_arms_report(spec, out, str(ssp))
        summary = arms_summary(spec, out)
        for row in summary["lost"]:
            if row[0] == "all modes":
                lines.append(f"lost runs, arm {row[1]}: {row[2]} = {row[3]} "
                             f"(95 % interval {row[4]})")
        for row in summary["trips"]:
            if row[0] == "all modes":
                lines.append(f"nuisance trips, arm {row[1]}: {row[2]} = {row[3]} "
                             f"(95 % interval {row[4]})")
        lines.append(f"arms side by side: {index.resolve()}")
    if failed:
        say(f"{failed} cases failed and were not evaluated (see the report)")
        return lines, 1
    return lines, 0
