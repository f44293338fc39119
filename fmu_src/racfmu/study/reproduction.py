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
    from racfmu.products import Products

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


#: The source an FMU build is made from (with the C of :data:`racfmu.files.C_SRC`).
BUILD_SOURCES = ("export/*.py", "fmi/*.py", "fmi/slaves/*.py", "runtime/*.py", "model.py",
                 "errors.py", "__init__.py", "templates/*", "ssp.py")


def rbf_fmus(model: Any, out: Path, engine: str, products: Products
             ) -> tuple[Path, tuple[tuple[Any, ...], ...]]:
    """The controller FMUs with the RBFs of design.toml (the regressor comparison), in
    ``out/rbf_fmus``: built again only when their design (kept in ``products``), the FMU
    code or the SSP's sources moved (or ``products.force``). Returns their SSP and the RBF
    regressor.
    """
    import dataclasses

    from racfmu.design import designed
    from racfmu.export.build import SSP_SRC, build_all
    from racfmu.files import C_SRC
    from racfmu.products import digest, source_digest

    rbf_model = dataclasses.replace(model, design=dataclasses.replace(model.design,
                                                                      regressor="rbf"))
    rbf_design = designed(rbf_model, products=products,
                          what=f"design of {model.plant.name} with the RBF regressor")
    rbf_dir = out / "rbf_fmus"
    rbf_ssp = rbf_dir.joinpath(*(("native",) if engine == "native" else ()), "ClosedLoop.ssp")
    stamp = rbf_dir / "design-key.txt"
    want = digest("rbf-fmus", rbf_design.fmu.to_json(), source_digest((*BUILD_SOURCES, C_SRC)),
                  source_digest((SSP_SRC,)))
    if products.force or not rbf_ssp.is_file() or not stamp.is_file() or \
            stamp.read_text().strip() != want:
        t0 = time.perf_counter()
        build_all(rbf_dir, rbf_design)
        stamp.write_text(want + "\n")
        products.tell(f"the RBF controller's FMUs: built in {time.perf_counter() - t0:.1f} s, "
                      f"in {rbf_dir}")
    else:
        products.tell("the RBF controller's FMUs: reused (inputs unchanged)")
    return rbf_ssp, rbf_design.fmu.regressor


#: The source the margins are computed from (the frozen loop, the co-simulations' master).
MARGIN_SOURCES = ("study/cosim_margins.py", "design/frozen_loop.py", "runtime/*.py",
                  "cosim/*.py", "ssp.py", "values.py")


def _margin_engine(ssp: Path, engine: str) -> tuple[Path, Path, bool]:
    """The native SSP and C loop the margins co-simulate with, and whether both are there."""
    nat = ssp if engine == "native" else default_build_dir() / "native" / "ClosedLoop.ssp"
    nat_loop = nat.parent / "racloop.so"
    return nat, nat_loop, nat.is_file() and nat_loop.is_file()


def margins_key(model: Any, design: Design, ssp: Path, engine: str) -> str:
    """The key of the margins (:mod:`racfmu.products`): the model, the design's FMU part,
    the code, and the native SSP's content and C loop they co-simulate with.
    """
    import hashlib

    from racfmu.products import digest, source_digest
    from racfmu.ssp import SSPArchive

    nat, nat_loop, cosim = _margin_engine(ssp, engine)
    return digest("margins", model, design.fmu.to_json(), source_digest(MARGIN_SOURCES),
                  SSPArchive(nat).content_digest() if cosim else None,
                  hashlib.sha256(nat_loop.read_bytes()).hexdigest() if cosim else None)


def margins_section(model: Any, design: Design, ssp: Path, engine: str,
                    out: Path, products: Products, key: str) -> dict[str, Any]:
    """The margins for the report: co-simulated with the native FMUs when they are there
    (the C loop), else the frozen loop's predictions alone; kept in ``products`` under
    ``key`` (:func:`margins_key`).
    """
    from racfmu.study.cosim_margins import (
        margins,
        margins_from_json,
        margins_to_data,
        report_section,
        write_margins,
    )

    nat, nat_loop, cosim = _margin_engine(ssp, engine)
    lam = tuple(float(x) for x in model.design.Lambda_range)
    mres = products.get("margins", key, lambda: margins(
        model, design.fmu, ssp=nat if cosim else None, loop=nat_loop if cosim else None),
        margins_to_data, margins_from_json, "the margins (frozen loop and co-simulated)")
    _, fig = write_margins(mres, out, lam)
    return report_section(mres, lam, nat if cosim else None, fig)


def me_plant_key(model: Any, ssp: Path, engine: str) -> str | None:
    """The key of the Model Exchange comparison (:mod:`racfmu.study.plant_interfaces`): the
    native SSP's content, the shipped input and the code; None without the native FMUs.
    """
    import hashlib

    from racfmu.products import digest, library_versions, source_digest
    from racfmu.ssp import SSPArchive

    nat, _, _ = _margin_engine(ssp, engine)
    csv = Path(model.path) / "inputs" / "plant_in.csv"
    if not (nat.is_file() and csv.is_file()):
        return None
    return digest("me-plant", SSPArchive(nat).content_digest(),
                  hashlib.sha256(csv.read_bytes()).hexdigest(),
                  source_digest(("study/plant_interfaces.py",)), library_versions(("fmpy",)))


def me_plant_section(model: Any, ssp: Path, engine: str, products: Products,
                     key: str | None) -> dict[str, Any] | None:
    """The native plant by Model Exchange (fmpy's CVode) and by co-simulation under the
    shipped input, kept in ``products`` under ``key`` (:func:`me_plant_key`); None without
    the native FMUs.
    """
    from racfmu.study import plant_interfaces as pi

    if key is None:
        return None
    nat, _, _ = _margin_engine(ssp, engine)
    csv = Path(model.path) / "inputs" / "plant_in.csv"
    return products.get("me-plant", key, lambda: pi.from_ssp(nat, csv), lambda v: v,
                        pi.checked, "the plant as Model Exchange against co-simulation")


#: The source of L1's predicted delay margin and filter condition.
L1_SOURCES = ("design/frozen_loop.py", "design/l1.py", "runtime/*.py")


def l1_predictions(design: Design, products: Products) -> Callable[[float], tuple[float, float]]:
    """L1's predicted delay margin and condition at each bandwidth of the study's sweep
    (:func:`racfmu.study.reproduction_report.l1_predicted`), kept in ``products`` by the
    design's FMU part and L1 condition and the code; another bandwidth is computed.
    """
    from functools import partial

    from racfmu.products import digest, source_digest
    from racfmu.study.reproduce import L1_OMEGA_SWEEP
    from racfmu.study.reproduction_report import l1_predicted

    def read(value: Any) -> dict[float, tuple[float, float]]:
        if not (isinstance(value, dict) and all(
                isinstance(v, list) and len(v) == 2 and all(isinstance(x, (int, float))
                                                           for x in v)
                for v in value.values())):
            raise ValueError("expected {omega: [delay, condition]}")
        return {float(w): (float(v[0]), float(v[1])) for w, v in value.items()}

    key = digest("l1-predictions", design.fmu.to_json(), design.l1, L1_OMEGA_SWEEP,
                 source_digest(L1_SOURCES))
    kept = products.get("l1-predictions", key,
                        lambda: {w: l1_predicted(design, w) for w in L1_OMEGA_SWEEP},
                        lambda d: {f"{w!r}": list(v) for w, v in d.items()}, read,
                        "L1's predicted delay margins")
    compute = partial(l1_predicted, design)
    return lambda w: kept[w] if w in kept else compute(w)


#: The source a report is written by (with the libraries of :data:`REPORT_LIBRARIES`).
REPORT_SOURCES = ("study/*.py", "templates/*", "design/*.py", "runtime/*.py", "cosim/*.py",
                  "model.py", "ssp.py", "values.py")
REPORT_LIBRARIES = ("matplotlib", "jinja2", "numpy", "scipy")


def _engine_note(engine: str) -> list[str]:
    """What the user can run next with the other engine."""
    return ["the same study through the pythonfmu FMUs: racfmu reproduce --engine python"] \
        if engine == "native" else []


def _file_digests(folder: Path) -> dict[str, str]:
    """The SHA-256 of every file of a report folder (not its caches or the RBF FMUs)."""
    import hashlib

    return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file()
            and p.relative_to(folder).parts[0] not in (".cache", "rbf_fmus")}


def _kept_report(folder: Path) -> Callable[[Any], list[str]]:
    """The reader of a kept report: its lines, when every file it wrote is still there,
    unchanged.
    """
    def read(value: Any) -> list[str]:
        if not (isinstance(value, dict) and isinstance(value.get("lines"), list)
                and isinstance(value.get("files"), dict) and value["files"]):
            raise ValueError("expected the report's lines and files")
        now = _file_digests(folder)
        changed = [f for f, h in value["files"].items() if now.get(f) != h]
        if changed:
            raise ValueError(f"{len(changed)} of its files changed or went since "
                             f"(e.g. {changed[0]})")
        return [str(x) for x in value["lines"]]
    return read


def reproduce(ssp: str | Path | None = None, *, out: str | Path | None = None,
              engine: str = "native", model_dir: str | Path | None = None,
              stop_time: float | None = None, workers: int | None = None,
              scheduler: str | None = None, sweeps: bool = True, force: bool = False,
              progress: bool = True,
              say: Callable[[str], None] = logger.warning) -> tuple[list[str], int]:
    """The paper's study through the FMUs of ``ssp`` (default the build's, of ``engine``),
    and its report in ``out`` (default build/report).

    Every product is keyed by the content of its inputs (:mod:`racfmu.products`, kept in
    :func:`racfmu.files.product_folder`): the designs, the RBF controller's FMUs, each run
    (``out/.cache``), the margins, L1's predictions and the report itself; with nothing
    changed nothing is computed again, and ``force`` makes every one again.

    ``say`` tells the user what runs where and one line per product, reused or made (both
    unless ``progress`` is off), how many runs were reused and which failed. Returns the lines
    for the user (the claims' table, the report's path) and the exit status: 1 when a run
    failed (not evaluated), else 0.

    Raises
    ------
    RacfmuError
        Any bad input, before the design is computed.
    """
    from racfmu.cosim.batch import check_workers, connect
    from racfmu.design import designed
    from racfmu.design.pipeline import design_key
    from racfmu.files import product_folder
    from racfmu.model import load_model
    from racfmu.products import Products, digest, library_versions, source_digest
    from racfmu.ssp import SSPArchive
    from racfmu.study.reproduce import (
        plant_disturbance,
        run_study,
        scenario_values,
        study_jobs,
        study_keys,
    )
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
    products = Products(product_folder(), force=force, say=say if progress else None)
    design = designed(model, products=products)
    rbf_ssp, rbf = rbf_fmus(model, folder, engine, products) if sweeps and \
        model.design.rbf_centres else (None, None)
    jobs = study_jobs(design, scenario_values(path), sweeps=sweeps, rbf_ssp=rbf_ssp)
    longest = max((j.step_size for j in jobs if j.step_size is not None),
                  default=ssd.step_size)
    check_stop_time(stop, max(longest, ssd.step_size), "the study's longest step")
    where = scheduler or f"a local cluster of {n_workers} workers"
    keys = study_keys(path, jobs, stop)
    m_key = margins_key(model, design, path, engine) if sweeps else None
    me_key = me_plant_key(model, path, engine)
    report_key = digest(
        "report", keys, design_key(model), rbf, m_key, me_key,
        [stop, ssd.step_size, where, engine, str(path), str(folder)],
        source_digest(REPORT_SOURCES), library_versions(REPORT_LIBRARIES))
    lines = products.reuse("report", report_key, _kept_report(folder))
    if lines is not None:
        say(f"reused {len(jobs)} of {len(jobs)} runs (inputs unchanged), ran 0, and the "
            "report made from them (its runs, designs, margins and code did not change); "
            "--force makes everything again")
        return [*lines, f"report: {(folder / 'index.html').resolve()}  (reused)",
                *_engine_note(engine)], 0
    if progress:
        say(f"{len(jobs)} co-simulations of {path} ({engine} FMUs), {stop:g} s each, on "
            f"{where}")
    results, reused = run_study(path, jobs, stop_time=stop, workers=n_workers,
                                progress=progress, cache=folder / ".cache", force=force,
                                loop=loop, scheduler=scheduler, keys=keys)
    say(f"reused {reused} of {len(jobs)} runs (inputs unchanged), ran {len(jobs) - reused}"
        + ("; --force runs every one again" if reused else ""))
    margin_info = margins_section(model, design, path, engine, folder, products, m_key) \
        if m_key is not None else None
    predicted = l1_predictions(design, products)
    me_plant = me_plant_section(model, path, engine, products, me_key)
    wall = time.perf_counter() - t0
    omegas = sorted({d.omega for d in plant_disturbance(path) if d.kind != "const"
                     and d.omega > 0})
    info = {"stop_time": stop, "step_size": ssd.step_size, "n_runs": len(jobs), "wall": wall,
            "workers": where, "disturbance_omegas": omegas, "rbf_regressor": rbf,
            "engine": engine, "ssp": str(path), "guids": SSPArchive(path).fmu_guids(),
            "margins": margin_info, "me_plant": me_plant}
    index, metrics, claims = write_report(folder, results, design, info, predicted)
    summary = summary_table(metrics, claims)
    failed = sorted(k for k, r in results.items() if r.error is not None)
    if failed:
        say(f"{len(failed)} of {len(results)} runs failed and were not evaluated: "
            f"{', '.join(failed)}")
    else:  # (a report with a failed run is never kept: its runs are made again)
        products.store("report", report_key, {"lines": [summary],
                                              "files": _file_digests(folder)})
    return [summary, f"report: {index.resolve()}  ({wall:.0f} s, {engine} FMUs)",
            *_engine_note(engine)], 1 if failed else 0
