"""The paper's study end to end: what ``racfmu reproduce`` does.

Every input is checked before any work (the SSP, the C loop, the stop time, the output
folder, the workers or scheduler); then the design of the model (eq. 2-21), the RBF
controller's FMUs when the regressor comparison needs them (built again only when their
design or the FMU code moved), the co-simulations of :func:`racfmu.study.reproduce.run_study`
(reused from the run cache when nothing they depend on changed), the margins an integrator
needs (:mod:`racfmu.study.cosim_margins`) and the report
(:mod:`racfmu.study.reproduction_report`).
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

from racfmu.errors import RacfmuError
from racfmu.files import default_build_dir, default_ssp, writable_folder

if TYPE_CHECKING:
    from racfmu.design import Design

logger = logging.getLogger(__name__)


def check_stop_time(stop_time: float, step: float, what: str) -> None:
    """A stop time that holds at least one communication step (one line otherwise, before
    any run: every run would be "not evaluated").
    """
    if stop_time < step * (1 - 1e-12):
        raise RacfmuError(f"--stop-time: expected at least {what}, {step:g} s, got "
                          f"{stop_time:g} s")


def default_out() -> Path:
    """The report's folder when none is given: ``report/`` in the build folder."""
    return default_build_dir() / "report"


def kept_text(out: Path | None) -> str:
    """What an interrupted or failed reproduce kept, for its one line."""
    from racfmu.study import runcache

    cache = Path(out or default_out()) / ".cache"
    return (f"{runcache.count(cache)} runs kept in {cache}; the same command reuses them and "
            "runs the others")


def engine_ssp(ssp: str | Path | None, engine: str) -> tuple[Path, Path | None]:
    """The SSP of an engine (given, or the build's) and, for ``native``, the C loop beside it.

    Raises
    ------
    RacfmuError
        No such SSP, or no racloop.so beside a native one.
    """
    engine_dir = ("native",) if engine == "native" else ()
    path = default_ssp(ssp, *engine_dir, "ClosedLoop.ssp")
    if not path.is_file():
        raise RacfmuError(f"{path}: SSP file not found (run make fmus)")
    loop = path.parent / "racloop.so" if engine == "native" else None
    if loop is not None and not loop.is_file():
        raise RacfmuError(f"{path}: no racloop.so beside it: the native engine runs "
                          "build/native/ClosedLoop.ssp under the C loop (make fmus); for "
                          "another SSP use --engine python")
    return path, loop


def rbf_fmus(model: Any, out: Path, engine: str, force: bool
             ) -> tuple[Path, tuple[tuple[int, int], ...]]:
    """The controller FMUs with the RBFs of design.toml (the regressor comparison), in
    ``out/rbf_fmus``: built again only when their design or the FMU code moved (or
    ``force``). Returns their SSP and the RBF regressor.
    """
    import dataclasses
    import hashlib
    import json

    from racfmu.design import run_design
    from racfmu.export.build import build_all
    from racfmu.fmi.slave import package_digest

    rbf_model = dataclasses.replace(model, design=dataclasses.replace(model.design,
                                                                      regressor="rbf"))
    rbf_design = run_design(rbf_model)
    rbf_dir = out / "rbf_fmus"
    rbf_ssp = rbf_dir.joinpath(*(("native",) if engine == "native" else ()), "ClosedLoop.ssp")
    stamp = rbf_dir / "design-key.txt"
    want = hashlib.sha256((json.dumps(rbf_design.fmu.to_json(), sort_keys=True)
                           + package_digest()).encode()).hexdigest()
    if force or not rbf_ssp.is_file() or not stamp.is_file() or \
            stamp.read_text().strip() != want:
        build_all(rbf_dir, rbf_design)
        stamp.write_text(want + "\n")
    return rbf_ssp, rbf_design.fmu.regressor


def margins_section(model: Any, design: Design, ssp: Path, engine: str,
                    out: Path) -> dict[str, Any]:
    """The margins for the report: co-simulated with the native FMUs when they are there
    (the C loop), else the frozen loop's predictions alone.
    """
    from racfmu.study.cosim_margins import margins, report_section, write_margins

    nat = ssp if engine == "native" else default_build_dir() / "native" / "ClosedLoop.ssp"
    nat_loop = nat.parent / "racloop.so"
    cosim = nat.is_file() and nat_loop.is_file()
    lam = tuple(float(x) for x in model.design.Lambda_range)
    mres = margins(model, design.fmu, ssp=nat if cosim else None,
                   loop=nat_loop if cosim else None)
    _, fig = write_margins(mres, out, lam)
    return report_section(mres, lam, nat if cosim else None, fig)


def reproduce(ssp: str | Path | None = None, *, out: str | Path | None = None,
              engine: str = "native", model_dir: str | Path | None = None,
              stop_time: float | None = None, workers: int | None = None,
              scheduler: str | None = None, sweeps: bool = True, force: bool = False,
              progress: bool = True,
              say: Callable[[str], None] = logger.warning) -> tuple[list[str], int]:
    """The paper's study through the FMUs of ``ssp`` (default the build's, of ``engine``),
    and its report in ``out`` (default build/report).

    ``say`` tells the user what runs where (unless ``progress`` is off), how many runs were
    reused and which failed. Returns the lines for the user (the claims' table, the
    report's path) and the exit status: 1 when a run failed (not evaluated), else 0.

    Raises
    ------
    RacfmuError
        Any bad input, before the design is computed.
    """
    from racfmu.cosim.batch import check_workers, connect
    from racfmu.design import run_design
    from racfmu.model import load_model
    from racfmu.ssp import SSPArchive
    from racfmu.study.reproduce import plant_disturbance, run_study, scenario_values, study_jobs
    from racfmu.study.reproduction_report import summary_table, write_report

    t0 = time.perf_counter()
    path, loop = engine_ssp(ssp, engine)
    ssd = SSPArchive(path).ssd  # the default experiment of the study: the SSD's
    stop = stop_time if stop_time is not None else ssd.stop_time
    check_stop_time(stop, ssd.step_size, "the SSP's communication step")
    folder = Path(out) if out is not None else default_out()
    writable_folder(folder)
    n_workers = check_workers(workers, scheduler)  # (all of it before the design)
    if scheduler is not None:
        connect(scheduler).close()
    model = load_model(model_dir)
    design = run_design(model)
    rbf_ssp, rbf = rbf_fmus(model, folder, engine, force) if sweeps and \
        model.design.rbf_centres else (None, None)
    jobs = study_jobs(design, scenario_values(path), sweeps=sweeps, rbf_ssp=rbf_ssp)
    longest = max((j.step_size for j in jobs if j.step_size is not None),
                  default=ssd.step_size)
    check_stop_time(stop, max(longest, ssd.step_size), "the study's longest step")
    where = scheduler or f"a local cluster of {n_workers} workers"
    if progress:
        say(f"{len(jobs)} co-simulations of {path} ({engine} FMUs), {stop:g} s each, on "
            f"{where}")
    results, reused = run_study(path, jobs, stop_time=stop, workers=n_workers,
                                progress=progress, cache=folder / ".cache", force=force,
                                loop=loop, scheduler=scheduler)
    say(f"reused {reused} of {len(jobs)} runs (inputs unchanged), ran {len(jobs) - reused}"
        + ("; --force runs every one again" if reused else ""))
    margin_info = margins_section(model, design, path, engine, folder) if sweeps else None
    wall = time.perf_counter() - t0
    omegas = sorted({d.omega for d in plant_disturbance(path) if d.kind != "const"
                     and d.omega > 0})
    info = {"stop_time": stop, "step_size": ssd.step_size, "n_runs": len(jobs), "wall": wall,
            "workers": where, "disturbance_omegas": omegas, "rbf_regressor": rbf,
            "engine": engine, "ssp": str(path), "guids": SSPArchive(path).fmu_guids(),
            "margins": margin_info}
    index, metrics, claims = write_report(folder, results, design, info)
    lines = [summary_table(metrics, claims),
             f"report: {index.resolve()}  ({wall:.0f} s, {engine} FMUs)"]
    if engine == "native":
        lines.append("the same study through the pythonfmu FMUs: racfmu reproduce --engine "
                     "python")
    failed = sorted(k for k, r in results.items() if r.error is not None)
    if failed:
        say(f"{len(failed)} of {len(results)} runs failed and were not evaluated: "
            f"{', '.join(failed)}")
        return lines, 1
    return lines, 0
