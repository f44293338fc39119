"""Command-line interface: ``racfmu design | build | simulate ...``.

Every user error ends with one readable line on stderr and exit code 2;
heavy imports live inside the branch that needs them.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from racfmu import __version__
from racfmu.errors import ClusterLost, RacfmuError
from racfmu.files import writable_folder

logger = logging.getLogger("racfmu")

EXIT_USAGE = 2


class _Parser(argparse.ArgumentParser):
    """ArgumentParser whose errors are one line and exit code 2."""

    def error(self, message: str) -> None:  # type: ignore[override]
        sys.stderr.write(f"{self.prog}: error: {message}\n")
        raise SystemExit(EXIT_USAGE)


def _fmt_vec(v: Sequence[float], fmt: str = "{:10.4f}") -> str:
    return "[" + ", ".join(fmt.format(x) for x in v) + "]"


def _design_summary(d: dict[str, Any]) -> str:
    paper = d["paper"]
    t1 = paper["theorem1_as_printed"]
    cert = d["certificate"]
    lines = [
        f"racfmu design: {d['model']}",
        f"  Kx ({d['Kx_source']:>5})      {_fmt_vec(d['Kx'])}   (eq. 7)",
        "  eig(A_m)          "
        + ", ".join(f"{re:.4f}{im:+.4f}j" for re, im in d["Am_eigenvalues"]),
        f"  Lambda range      {d['Lambda_range']}",
        "",
        "  robust gain K_rc (well-posed H-inf synthesis, z = [e; w_u u_rc], pole disk):",
        f"    ours            {_fmt_vec(d['Krc'])}",
        f"    gamma (eq. 20)  {d['gamma']:.6f}   LMI bound on ||T_we||inf over Lambda range",
        f"    ||T_we||inf     {d['hinf_norm']:.6f}   Hamiltonian bisection "
        f"(sweep {cert['hinf_norm_sweep']:.6f}), worst Lambda {cert['worst_Lambda']:.3g}",
        f"    fastest pole    {cert['fastest_pole']:.1f} rad/s",
        f"    paper           {_fmt_vec(paper['Krc'])}",
        f"    gamma (eq. 20)  {paper['gamma']:.6f}",
        f"    ||T_we||inf     {paper['hinf_norm']:.6f}, fastest pole "
        f"{paper['certificate']['fastest_pole']:.1f} rad/s",
        f"    eq. 19 with the adaptive-law P: {paper['eq19_gamma_with_adaptive_law_P']}",
        "",
        "  Theorem 1 as printed (eq. 21, minimize nu^-1):",
        f"    K_rc = {_fmt_vec(t1['Krc'], '{:.2e}')}, nu = {t1['nu']:.6f}, "
        f"gamma^-2 = nu - eps sigma^2 = {t1['gamma_inv_sq']:.6f}"
        + ("  -> degenerate: K_rc = 0 and no gamma" if t1["degenerate"] else ""),
    ]
    for name, ub in d["ultimate_bound"].items():
        if ub["valid"]:
            lines.append(
                f"  ultimate bound ({name}): alpha = {ub['alpha']:.4f}, beta = {ub['beta']:.4f}"
                + (f" ({ub['assumption']})" if "assumption" in ub else "")
            )
        else:
            lines.append(
                f"  ultimate bound ({name}): not available, lambda_min(Q) = "
                f"{ub['lambda_min_Q']:.4f} <= 0"
            )
    f = d["fmu"]
    lines += [
        "",
        "  the controller FMU (racfmu build) starts from:",
        f"    Kx ({f['Kx_source']}), K_rc ({f['Krc_source']}) {_fmt_vec(f['Krc'])}, "
        f"Theta(x) ({f['regressor_source']}, {len(f['regressor'])} functions),",
        f"    P ({f['P_source']}" + (f", q_P = {f['q_P']:g}" if f["P_source"] == "lyapunov"
                                    else "") + "); the ultimate bound 'fmu' above is for these",
    ]
    fu, alt = d["ultimate_bound"]["fmu"], d["certified"]["ultimate_bound"]
    if fu["valid"]:
        lines.append(f"  the shipped pair is certified (eq. 25-31): alpha = {fu['alpha']:.4f}, "
                     f"beta = {fu['beta']:.4f}")
    else:
        lines.append(f"  the shipped pair is NOT certified: lambda_min(Q) = "
                     f"{fu['lambda_min_Q']:.4f} <= 0 with its P (eq. 25)"
                     + (f"; adaptive_law.P = 'krc_lmi' in design.toml certifies it: alpha = "
                        f"{alt['alpha']:.4f}, beta = {alt['beta']:.4f}" if alt and alt["valid"]
                        else "; no common P of eq. 20's LMI certifies it either"))
    l1 = d.get("l1")
    if l1:
        at = ", ".join(f"{v:.3f} at {w} rad/s" for w, v in l1["condition_at"].items())
        lines += [
            "",
            "  L1 adaptive control (mode 4: designed here, not in the FMUs yet):",
            f"    Lipschitz bound of the matched term L = {l1['lipschitz']:.4f} (|alpha| <= "
            f"{l1['alpha_max']:g} rad, Lambda_max)",
            "    ||H (1 - C)||_L1 L < 1 (C(s) = Lambda w / (s + Lambda w), every Lambda): "
            + (f"for every w >= {l1['min_bandwidth']:.4g} rad/s" if l1["min_bandwidth"]
               else "for no w up to 1e4 rad/s") + f"; the condition is {at}",
        ]
    lines.append(f"  design time {d['timings']['total'] * 1e3:.0f} ms")
    return "\n".join(lines)


def cmd_design(args: argparse.Namespace) -> int:
    """``racfmu design``: run the offline design and print or emit JSON."""
    from racfmu.design import run_design
    from racfmu.model import load_model

    design = run_design(load_model(args.model_dir), solver=args.solver).to_dict()
    if args.json:
        json.dump(design, sys.stdout, indent=2)
        sys.stdout.write("\n")
    else:
        sys.stdout.write(_design_summary(design) + "\n")
    return 0


def cmd_build(args: argparse.Namespace) -> int:
    """``racfmu build``: the three FMUs and ClosedLoop.ssp (what ``make fmus`` runs)."""
    from racfmu.export.build import build_all

    for path in build_all(args.out_dir, Path(args.design) if args.design else None,
                          progress=not args.quiet):
        sys.stdout.write(f"{path}\n")
    return 0


class _Progress:
    """A tqdm bar on stderr for the master's ``progress(k, N)`` calls (only on a terminal,
    and not with --quiet).
    """

    def __init__(self, label: str, enabled: bool) -> None:
        self.label, self.enabled = label, enabled
        self.bar: Any = None

    def __call__(self, k: int, n: int) -> None:
        from tqdm import tqdm

        if self.bar is None:
            self.bar = tqdm(total=n, desc=self.label, unit="step", unit_scale=True,
                            disable=None if self.enabled else True, file=sys.stderr)
        self.bar.update(k - self.bar.n)
        if k >= n:
            self.close()

    def close(self) -> None:
        """End the bar (a run that diverged stops before N)."""
        if self.bar is not None:
            self.bar.close()


def _scenarios() -> list[str]:
    """The scenario ids of the shipped parameter sets (ssp/resources/<id>.<component>.ssv)."""
    from racfmu.model import data_dir

    return sorted({f.name.rsplit(".", 2)[0] for f in (data_dir("ssp") / "resources").glob(
        "*.ssv")})


def default_build_dir() -> Path:
    """``build/`` of the current folder if it has one, else the checkout's (the way
    ``racfmu design`` finds its model: from any folder).
    """
    here = Path("build")
    if here.is_dir():
        return here
    checkout = Path(__file__).resolve().parents[2] / "build"
    return checkout if checkout.is_dir() else here


def _default_ssp(given: str | None, *parts: str) -> Path:
    """The SSP given, or the default one under :func:`default_build_dir` (an error saying
    where it looked when there is none).
    """
    if given is not None:
        return Path(given)
    path = default_build_dir().joinpath(*parts)
    if not path.is_file():
        checkout = Path(__file__).resolve().parents[2] / "build"
        raise RacfmuError(f"no {'/'.join(parts)}: looked in {Path('build').resolve()} and "
                          f"{checkout}: run make fmus, or give the SSP file")
    return path


def _positive(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got '{text}'") from None
    if not v > 0 or v == float("inf"):
        raise argparse.ArgumentTypeError(f"expected a positive number, got {text}")
    return v


def cmd_simulate(args: argparse.Namespace) -> int:
    """``racfmu simulate``: co-simulate ClosedLoop.ssp with the fmpy master."""
    from racfmu.cosim import run_ssp, write_csv

    out = Path(args.out)
    for what, f in (("--out", out), ("--plot", Path(args.plot) if args.plot else None)):
        if f is None:
            continue
        if f.is_dir():  # checked before the run, not after it
            raise RacfmuError(f"{what}: {f} is a folder: expected a file name")
        if not f.parent.is_dir():
            raise RacfmuError(f"{what}: folder {f.parent} does not exist")
    label = f"{args.scenario or 'default'}/{args.mode or 'ssp'}"
    bar = _Progress(label, not args.quiet)
    try:
        res = run_ssp(_default_ssp(args.ssp, "ClosedLoop.ssp"), scenario=args.scenario,
                      mode=args.mode, stop_time=args.stop_time, step_size=args.step_size,
                      progress=bar, overrides=_overrides(args.set or []))
    finally:
        bar.close()
    write_csv(out, res.data)
    logger.info("wrote %s (%d rows)", out, len(res.data))
    import json

    meta = {"status": "ok" if res.diverged_at is None else "diverged",
            "diverged_at": res.diverged_at, "scenario": res.scenario, "mode": res.mode,
            "step_size": res.step_size, "rows": len(res.data), "parameters": res.parameters,
            "warnings": list(res.warnings)}
    side = out.with_name(out.name + ".json")
    side.write_text(json.dumps(meta, indent=1) + "\n")
    for w in res.warnings:  # (each once: the FMUs' own words)
        sys.stderr.write(f"racfmu simulate: warning: {w}\n")
    if res.diverged_at is not None:  # a result, said where the user looks (exit 0)
        from racfmu.study.metrics import step_above_h_max

        above = step_above_h_max(res.warnings)
        sys.stderr.write(f"racfmu simulate: the closed loop diverged at t = "
                         f"{res.diverged_at:.6g} s"
                         + (f", with the step h = {res.step_size:g} s above the controller's "
                            "h_max (its warning above)" if above else "")
                         + f"; {out} holds the run up to then ({side.name}: status "
                         "diverged)\n")
    if args.plot:
        from racfmu.study.plots import plot_run

        plot_run(res.data, Path(args.plot), title=f"{label}, h = {res.step_size:g} s")
    sys.stdout.write(f"{out}\n")
    return 0


def _overrides(items: list[str]) -> dict[str, dict[str, Any]]:
    """``--set component.variable=VALUE`` items as run_ssp overrides; each value is checked
    against its variable's type and range by the master (:func:`racfmu.cosim.run_parameters`),
    so ``controller.mode=2.7`` is refused, never cut to 2.
    """
    out: dict[str, dict[str, Any]] = {}
    for item in items:
        name, eq, text = item.partition("=")
        comp, dot, var = name.partition(".")
        if not (eq and dot and comp and var and text.strip()):
            raise RacfmuError(f"--set {item}: expected component.variable=VALUE, e.g. "
                              "plant.Lambda=0.5")
        out.setdefault(comp, {})[var] = text.strip()
    return out


def cmd_campaign(args: argparse.Namespace) -> int:
    """``racfmu campaign``: a Monte Carlo campaign on dask.distributed, and its report."""
    from racfmu.campaign import engine_files, read_spec, run_campaign
    from racfmu.campaign.campaign_report import write_report

    spec = read_spec(args.spec)
    build = Path(args.build_dir) if args.build_dir else default_build_dir()
    ssp, loop = engine_files(args.engine, build)
    if args.workers is not None and args.workers < 1:
        raise RacfmuError(f"--workers: expected >= 1, got {args.workers}")
    out = Path(args.out) if args.out else build / "campaign"
    where = args.scheduler or f"a local cluster of {args.workers or os.cpu_count()} workers"

    def announce(todo: int, before: int) -> None:
        sys.stderr.write(f"racfmu campaign: {todo} cases of {ssp} ({before} done before), "
                         f"{spec.stop_time:g} s each, on {where}\n")

    res = run_campaign(spec, out, ssp=ssp, loop=loop, workers=args.workers,
                       scheduler=args.scheduler, resume=args.resume,
                       progress=not args.quiet, on_start=None if args.quiet else announce)
    index = write_report(spec, out, str(ssp))
    c = res.counts
    sys.stdout.write(f"{res.ran} cases run ({res.done_before} done before) in "
                     f"{res.seconds:.1f} s: {c.get('ok', 0)} ok, {c.get('diverged', 0)} "
                     f"diverged, {c.get('failed', 0)} failed\nresults: "
                     f"{(out / 'results.parquet').resolve()}\nreport: {index.resolve()}\n")
    if c.get("failed", 0):
        sys.stderr.write(f"racfmu campaign: {c['failed']} cases failed and were not "
                         "evaluated (see the report)\n")
        return 1
    return 0


def _check_stop_time(stop_time: float, step: float, what: str) -> None:
    """A stop time that holds at least one communication step (one line otherwise, before
    any run: every run would be "not evaluated").
    """
    if stop_time < step * (1 - 1e-12):
        raise RacfmuError(f"--stop-time: expected at least {what}, {step:g} s, got "
                          f"{stop_time:g} s")


def cmd_reproduce(args: argparse.Namespace) -> int:
    """``racfmu reproduce``: the paper's study through the FMUs, and the report."""
    import time

    from racfmu.design import run_design
    from racfmu.model import load_model
    from racfmu.study.reproduce import (
        plant_disturbance,
        run_study,
        scenario_values,
        study_jobs,
    )
    from racfmu.study.reproduction_report import summary_table, write_report

    t0 = time.perf_counter()
    engine_dir = ("native",) if args.engine == "native" else ()
    ssp = _default_ssp(args.ssp, *engine_dir, "ClosedLoop.ssp")
    if args.out is None:
        args.out = str(default_build_dir() / "report")
    if not ssp.is_file():
        raise RacfmuError(f"{ssp}: SSP file not found (run make fmus)")
    loop = ssp.parent / "racloop.so" if args.engine == "native" else None
    if loop is not None and not loop.is_file():
        raise RacfmuError(f"{ssp}: no racloop.so beside it: the native engine runs "
                          "build/native/ClosedLoop.ssp under the C loop (make fmus); for "
                          "another SSP use --engine python")
    from racfmu.cosim.batch import check_workers, connect
    from racfmu.ssp import SSPArchive

    ssd = SSPArchive(ssp).ssd  # the default experiment of the study: the SSD's
    stop_time = args.stop_time if args.stop_time is not None else ssd.stop_time
    _check_stop_time(stop_time, ssd.step_size, "the SSP's communication step")
    out = Path(args.out)
    writable_folder(out)
    workers = check_workers(args.workers, args.scheduler)  # (all of it before the design)
    if args.scheduler is not None:
        connect(args.scheduler).close()
    model = load_model(args.model_dir)
    design = run_design(model).to_dict()
    rbf_ssp, rbf = None, None
    if not args.no_sweeps and model.design.rbf_centres:  # the regressor comparison needs
        import dataclasses  # a controller FMU with the RBFs of design.toml

        from racfmu.export.build import build_all

        rbf_model = dataclasses.replace(model, design=dataclasses.replace(
            model.design, regressor="rbf"))
        rbf_design = run_design(rbf_model).to_dict()
        rbf = rbf_design["fmu"]["regressor"]
        rbf_dir = out / "rbf_fmus"
        rbf_ssp = rbf_dir.joinpath(*engine_dir, "ClosedLoop.ssp")
        import hashlib
        import json

        from racfmu.fmi.slave import package_digest

        stamp = rbf_dir / "design-key.txt"  # (built again only when the design or code moved)
        want = hashlib.sha256((json.dumps(rbf_design, sort_keys=True, default=repr)
                               + package_digest()).encode()).hexdigest()
        if args.force or not rbf_ssp.is_file() or not stamp.is_file() or \
                stamp.read_text().strip() != want:
            build_all(rbf_dir, rbf_design)
            stamp.write_text(want + "\n")
    jobs = study_jobs(design, scenario_values(ssp), sweeps=not args.no_sweeps,
                      rbf_ssp=rbf_ssp)
    longest = max((j.step_size for j in jobs if j.step_size is not None),
                  default=ssd.step_size)
    _check_stop_time(stop_time, max(longest, ssd.step_size), "the study's longest step")
    where = args.scheduler or f"a local cluster of {workers} workers"
    if not args.quiet:
        sys.stderr.write(f"racfmu reproduce: {len(jobs)} co-simulations of {ssp} "
                         f"({args.engine} FMUs), {stop_time:g} s each, on {where}\n")
    results, reused = run_study(ssp, jobs, stop_time=stop_time, workers=workers,
                                progress=not args.quiet, cache=out / ".cache",
                                force=args.force, loop=loop, scheduler=args.scheduler)
    sys.stderr.write(f"racfmu reproduce: reused {reused} of {len(jobs)} runs (inputs "
                     f"unchanged), ran {len(jobs) - reused}"
                     + ("; --force runs every one again\n" if reused else "\n"))
    # what an integrator must know: the margins, co-simulated with the native
    # FMUs when they are there (the C loop), else the frozen loop's alone
    from racfmu.export.build import read_design
    from racfmu.study.cosim_margins import margins as loop_margins
    from racfmu.study.cosim_margins import report_section, write_margins

    nat = ssp if args.engine == "native" else default_build_dir() / "native" / "ClosedLoop.ssp"
    nat_loop = nat.parent / "racloop.so"
    cosim = nat.is_file() and nat_loop.is_file()
    margin_info = None
    if not args.no_sweeps:
        lam = tuple(float(x) for x in model.design.Lambda_range)
        mres = loop_margins(model, read_design(design), ssp=nat if cosim else None,
                            loop=nat_loop if cosim else None)
        _, fig = write_margins(mres, out, lam)
        margin_info = report_section(mres, lam, nat if cosim else None, fig)
    wall = time.perf_counter() - t0
    omegas = sorted({d.omega for d in plant_disturbance(ssp) if d.kind != "const" and d.omega > 0})
    info = {"stop_time": stop_time, "step_size": ssd.step_size, "n_runs": len(jobs), "wall": wall,
            "workers": where, "disturbance_omegas": omegas, "rbf_regressor": rbf,
            "engine": args.engine, "ssp": str(ssp), "guids": SSPArchive(ssp).fmu_guids(),
            "margins": margin_info}
    index, metrics, claims = write_report(out, results, design, info)
    sys.stdout.write(summary_table(metrics, claims) + "\n")
    sys.stdout.write(f"report: {index.resolve()}  ({wall:.0f} s, {args.engine} FMUs)\n")
    if args.engine == "native":
        sys.stdout.write("the same study through the pythonfmu FMUs: racfmu reproduce "
                         "--engine python\n")
    failed = sorted(k for k, r in results.items() if r.error is not None)
    if failed:
        sys.stderr.write(f"racfmu reproduce: {len(failed)} of {len(results)} runs failed and "
                         f"were not evaluated: {', '.join(failed)}\n")
        return 1
    return 0


def cmd_margins(args: argparse.Namespace) -> int:
    """``racfmu margins``: the stable communication step and the delay margin per mode."""
    from racfmu.design import run_design
    from racfmu.export.build import read_design
    from racfmu.model import load_model
    from racfmu.study.cosim_margins import margins, table, write_margins

    modes = tuple(m.strip() for m in args.modes.split(",") if m.strip())
    bad = [m for m in modes if m not in ("mrac", "robust", "crm", "baseline", "l1")]
    if bad or not modes:
        raise RacfmuError(f"--modes: expected one or more of mrac, robust, crm, baseline, l1, "
                          f"got {', '.join(bad) if bad else repr(args.modes)}")
    out = Path(args.out) if args.out else default_build_dir() / "margins"
    writable_folder(out)
    model = load_model(args.model_dir)
    design = read_design(Path(args.design)) if args.design else \
        read_design(run_design(model).to_dict())
    ssp = loop = None
    if not args.no_cosim:
        ssp = _default_ssp(args.ssp, "native", "ClosedLoop.ssp")
        loop = ssp.parent / "racloop.so"
        if not loop.is_file():
            raise RacfmuError(f"{ssp}: no racloop.so beside it (make fmus), or --no-cosim")
    lam = tuple(float(x) for x in model.design.Lambda_range)
    result = margins(model, design, modes, ssp=ssp, loop=loop)
    path, fig = write_margins(result, out, lam)
    sys.stdout.write(table(result) + "\n")
    if fig:
        sys.stdout.write(f"figure: {fig.resolve()}\n")
    sys.stdout.write(f"margins: {path.resolve()} (Lambda in "
                     f"[{lam[0]:g}, {lam[1]:g}]; steps in ms)\n")
    return 0


def cmd_check(args: argparse.Namespace) -> int:
    """``racfmu check``: compliance of the built FMUs and SSP, and cross-check artifacts."""
    from racfmu.export.check import check_build, write_cross_check

    if args.battery:
        if args.leak_limit is not None:  # read by the battery's child processes
            os.environ["RACFMU_LEAK_LIMIT"] = repr(args.leak_limit)
        if args.call_timeout is not None:
            os.environ["RACFMU_CALL_TIMEOUT"] = repr(args.call_timeout)
        return _battery(args)
    build = Path(args.build_dir) if args.build_dir else default_build_dir()
    problems = check_build(build)
    folders: list[Path] = []
    if not args.no_cross_check and not any("missing" in p for p in problems):
        folders, cc_problems = write_cross_check(build)
        problems += cc_problems
    for p in problems:
        sys.stdout.write(p + "\n")
    for f in folders:
        logger.info("cross-check folder %s", f)
    sys.stdout.write(f"racfmu check: {len(problems)} problem(s); "
                     f"{len(folders)} cross-check folder(s) written\n")
    return 1 if problems else 0


def _battery(args: argparse.Namespace) -> int:
    """``racfmu check --battery FMU ...``: the reliability battery on any FMI 2.0 or 3.0
    co-simulation FMU; exit 1 for an error (or a warning with --strict) or a check the
    battery could not carry out.
    """
    from racfmu.battery import CHECKS, failed, run_battery, text_lines, write_json, write_junit

    names = args.checks.split(",") if args.checks else list(CHECKS)
    unknown = [n for n in names if n not in CHECKS]
    if unknown:
        raise RacfmuError(f"--checks: unknown check {unknown[0]}: expected some of "
                          f"{', '.join(CHECKS)}")
    for f in args.battery:
        if not Path(f).is_file():
            raise RacfmuError(f"{f}: FMU file not found")
    for opt, dest in (("--junit", args.junit), ("--json", args.json)):
        if dest is not None and not Path(dest).parent.is_dir():
            raise RacfmuError(f"{opt}: folder {Path(dest).parent} does not exist")
    results = [r for f in args.battery for r in run_battery(Path(f), names)]
    sys.stdout.write("".join(line + "\n" for line in
                             text_lines(results, len(args.battery), len(names), args.verbose)))
    if args.junit:
        write_junit(results, Path(args.junit))
    if args.json:
        write_json(results, Path(args.json))
    return 1 if failed(results, args.strict) else 0


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of the ``racfmu`` command."""
    parser = _Parser(prog="racfmu", description=__doc__.splitlines()[0])
    parser.add_argument("--version", action="version", version=f"racfmu {__version__}")
    parser.add_argument("-v", "--verbose", action="store_true", help="log progress to stderr")
    # (-v also after the subcommand: its default leaves the one before it alone)
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("-v", "--verbose", action="store_true", default=argparse.SUPPRESS,
                        help="log progress to stderr")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)

    p = sub.add_parser("design", parents=[common],
                       help="offline design: Kx, P, K_rc and certificates")
    p.add_argument("model_dir", nargs="?", default=None,
                   help="model folder (default: models/gtm_m08_30kft)")
    p.add_argument("--json", action="store_true", help="one JSON object on stdout")
    p.add_argument("--solver", choices=["CLARABEL", "SCS"], default=None,
                   help="override the SDP solver of design.toml")
    p.set_defaults(func=cmd_design)

    p = sub.add_parser("build", parents=[common],
                       help="build the FMUs and ClosedLoop.ssp")
    p.add_argument("--out-dir", default=None, help="output folder (default: build/)")
    p.add_argument("--design", default=None, metavar="DESIGN.json",
                   help="start the controller FMU from this design (racfmu design --json); "
                        "default: racfmu design of the shipped model")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_build)

    p = sub.add_parser("simulate", parents=[common],
                       help="co-simulate ClosedLoop.ssp with the fmpy master")
    p.add_argument("ssp", nargs="?", default=None,
                   help="SSP archive (default: build/ClosedLoop.ssp)")
    p.add_argument("--scenario", default=None,
                   help="scenario id, one of " + ", ".join(_scenarios())
                   + " (default: the SSD's own parameters)")
    p.add_argument("--mode", choices=["baseline", "mrac", "robust", "crm", "l1"], default=None,
                   help="controller mode (default: the parameter set's, robust)")
    p.add_argument("--stop-time", type=_positive, default=None,
                   help="[s], default: the SSD's DefaultExperiment")
    p.add_argument("--step-size", type=_positive, default=None,
                   help="communication step [s], default 0.001; must divide the stop time")
    p.add_argument("--out", required=True, help="CSV file to write")
    p.add_argument("--plot", default=None, help="PNG file with r, theta and u")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--set", action="append", metavar="COMPONENT.VARIABLE=VALUE",
                   help="a parameter of one component, e.g. plant.Lambda=0.5 (repeatable)")
    p.set_defaults(func=cmd_simulate)

    p = sub.add_parser("campaign", parents=[common],
                       help="a Monte Carlo campaign on dask.distributed")
    p.add_argument("spec", help="campaign spec (TOML), e.g. models/gtm_m08_30kft/campaign.toml")
    p.add_argument("--out", default=None, help="results folder (default: build/campaign)")
    p.add_argument("--workers", type=int, default=None,
                   help="workers of the local cluster (default: one per core)")
    p.add_argument("--scheduler", default=None, metavar="ADDRESS",
                   help="an existing dask scheduler, e.g. tcp://host:8786")
    p.add_argument("--resume", action="store_true", help="run only the cases missing in --out")
    p.add_argument("--engine", choices=["native", "python"], default="native",
                   help="native: build/native/ClosedLoop.ssp (C FMUs) under the C loop "
                   "(default); python: build/ClosedLoop.ssp (pythonfmu FMUs) under the "
                   "Python master")
    p.add_argument("--build-dir", default=None,
                   help="where make fmus / racfmu build wrote the FMUs (default build)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_campaign)

    p = sub.add_parser("reproduce", parents=[common],
                       help="the paper's study through the FMUs; writes the report")
    p.add_argument("ssp", nargs="?", default=None,
                   help="SSP archive (default: build/native/ClosedLoop.ssp, with --engine "
                   "python build/ClosedLoop.ssp)")
    p.add_argument("--out", default=None, help="report folder (default build/report)")
    p.add_argument("--model-dir", default=None, help="model folder for the design summary")
    p.add_argument("--stop-time", type=_positive, default=None,
                   help="[s], default: the SSD's DefaultExperiment")
    p.add_argument("--workers", type=int, default=None,
                   help="workers of the local dask cluster (default: one per core)")
    p.add_argument("--scheduler", default=None, metavar="ADDRESS",
                   help="run on the dask cluster at ADDRESS (tcp://host:port) instead")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--engine", choices=("native", "python"), default="native",
                   help="native (default): build/native/ClosedLoop.ssp, the C FMUs (the same "
                   "bits, ten times faster); python: build/ClosedLoop.ssp, the pythonfmu FMUs")
    p.add_argument("--force", action="store_true",
                   help="run every co-simulation again (default: reuse the results in "
                   "OUT/.cache whose FMUs, SSP, scenario and settings did not change)")
    p.add_argument("--no-sweeps", action="store_true",
                   help="only the paper's runs (no rho sweep, K_rc comparison, oscillation sweep)")
    p.set_defaults(func=cmd_reproduce)

    p = sub.add_parser("margins", parents=[common],
                       help="the largest stable communication step (Gauss-Seidel, Jacobi) "
                       "and the delay margin of each mode, predicted and co-simulated")
    p.add_argument("design", nargs="?", default=None,
                   help="racfmu design --json output (default: the shipped model's design)")
    p.add_argument("--model-dir", default=None, help="model folder (default: the shipped one)")
    p.add_argument("--modes", default="mrac,robust,crm,l1", help="comma-separated modes")
    p.add_argument("--ssp", default=None,
                   help="native SSP to co-simulate (default build/native/ClosedLoop.ssp)")
    p.add_argument("--no-cosim", action="store_true", help="the predictions only")
    p.add_argument("--out", default=None, help="folder of margins.json (default build/margins)")
    p.set_defaults(func=cmd_margins)

    p = sub.add_parser("check", parents=[common],
                       help="FMU/SSP compliance checks and FMI cross-check artifacts")
    p.add_argument("build_dir", nargs="?", default=None,
                   help="folder with the built FMUs (default: build/, here or the checkout's)")
    p.add_argument("--no-cross-check", action="store_true",
                   help="skip writing build/cross-check/")
    p.add_argument("--battery", nargs="+", metavar="FMU", default=None,
                   help="instead: the reliability battery on these FMI 2.0 or 3.0 "
                   "co-simulation FMUs (any FMU: re-use, reset, state, call sequence, "
                   "communication points, non-finite inputs, value references, foreign "
                   "states, heap per instantiate/free cycle)")
    p.add_argument("--checks", default=None,
                   help="with --battery: comma-separated subset of the checks: reuse, reset, "
                   "state, sequence, time, nonfinite, references, getters, foreign-state, leak")
    p.add_argument("--leak-limit", type=_positive, default=None, metavar="BYTES",
                   help="with --battery: allowed memory growth per instantiate/free cycle "
                   "(default 64)")
    p.add_argument("--call-timeout", type=_positive, default=None, metavar="SECONDS",
                   help="with --battery: the longest an FMI call may take before it counts "
                   "as a hang of the FMU (default 10)")
    p.add_argument("--strict", action="store_true",
                   help="with --battery: warnings (advice beyond the standard) fail too")
    p.add_argument("--junit", default=None, metavar="FILE",
                   help="with --battery: write the findings as JUnit XML (CI test reports)")
    p.add_argument("--json", default=None, metavar="FILE",
                   help="with --battery: write the findings and measurements as JSON")
    p.set_defaults(func=cmd_check)
    return parser


def _kept(args: argparse.Namespace) -> str:
    """What an interrupted command kept, for its one line."""
    if args.command == "campaign":
        build = Path(args.build_dir) if args.build_dir else default_build_dir()
        out = Path(args.out) if args.out else build / "campaign"
        rows = out / "cases.jsonl"
        kept = rows.read_bytes().count(b"\n") if rows.is_file() else 0
        return (f"{kept} cases kept in {out}; the same command with --resume runs the "
                "others")
    if args.command == "reproduce":
        from racfmu.study import runcache

        cache = Path(args.out or default_build_dir() / "report") / ".cache"
        kept = runcache.count(cache)
        return (f"{kept} runs kept in {cache}; the same command reuses them and runs the "
                "others")
    if args.command == "build":
        return ("the FMUs in the build folder may be partly rebuilt: run the same command "
                "again before using them")
    return "nothing was written (its files are written when it ends)"


def _stop_on_signals() -> None:
    """A job scheduler's SIGTERM stops a command as Ctrl-C does (exit 130, one line, what
    was kept kept), from before the command starts any work to after it ends; both are
    remembered (:func:`racfmu.cosim.interrupt.received`), so that one a library caught and
    dropped still ends the command as interrupted.
    """
    import signal
    import threading

    from racfmu.cosim import interrupt

    interrupt.forget()
    if threading.current_thread() is threading.main_thread():
        for s in (signal.SIGTERM, signal.SIGINT):
            if signal.getsignal(s) is not signal.SIG_IGN:  # (ignored stays ignored)
                signal.signal(s, interrupt.stop_now)


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``racfmu`` console script."""
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(
        level=logging.INFO if args.verbose else logging.WARNING,
        format="racfmu: %(message)s",
    )
    func: Callable[[argparse.Namespace], int] = args.func
    _stop_on_signals()
    try:
        code = func(args)
    except ClusterLost as exc:
        sys.stderr.write(f"\nracfmu {args.command}: error: {exc}; {_kept(args)}\n")
        return EXIT_USAGE
    except RacfmuError as exc:
        sys.stderr.write(f"racfmu {args.command}: error: {exc}\n")
        return EXIT_USAGE
    except OSError as exc:  # a full or read-only disk, a lost connection, while working
        where = f" ({exc.filename})" if exc.filename else ""
        what = exc.strerror or " ".join(str(exc).split())[:300] or type(exc).__name__
        sys.stderr.write(f"\nracfmu {args.command}: error: {what}{where}; {_kept(args)}\n")
        return EXIT_USAGE
    except KeyboardInterrupt:
        return _interrupted(args)
    from racfmu.cosim import interrupt

    if interrupt.received():  # (a Ctrl-C some library caught: the command did not stop
        return _interrupted(args)  # where it came, but it is not lost)
    return code


def _interrupted(args: argparse.Namespace) -> int:
    # (a fresh line: a progress bar may stand on the current one)
    sys.stderr.write(f"\nracfmu {args.command}: interrupted: {_kept(args)}\n")
    return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
