"""Command-line interface: ``racfmu design | build | simulate ...``.

Each command parses its arguments and hands them to one library function; every user error
ends with one readable line on stderr and exit code 2; heavy imports live inside the
command that needs them.
"""

from __future__ import annotations

import argparse
import logging
import sys
from collections.abc import Callable, Sequence
from pathlib import Path

from racfmu import __version__
from racfmu.errors import ClusterLost, RacfmuError

logger = logging.getLogger("racfmu")

EXIT_USAGE = 2


class _Parser(argparse.ArgumentParser):
    """ArgumentParser whose errors are one line and exit code 2."""

    def error(self, message: str) -> None:  # type: ignore[override]
        sys.stderr.write(f"{self.prog}: error: {message}\n")
        raise SystemExit(EXIT_USAGE)


def _positive(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got '{text}'") from None
    if not v > 0 or v == float("inf"):
        raise argparse.ArgumentTypeError(f"expected a positive number, got {text}")
    return v


def _say(command: str) -> Callable[[str], None]:
    """A note of ``command`` for the user, on stderr."""
    return lambda text: sys.stderr.write(f"racfmu {command}: {text}\n")


def _print(lines: list[str], code: int = 0) -> int:
    sys.stdout.write("".join(f"{line}\n" for line in lines))
    return code


def cmd_design(args: argparse.Namespace) -> int:
    """``racfmu design``: run the offline design and print it, or emit JSON."""
    from racfmu.design.summary import design_command

    return _print([design_command(args.model_dir, solver=args.solver, force=args.force,
                                  as_json=args.json, say=_say("design"))])


def cmd_build(args: argparse.Namespace) -> int:
    """``racfmu build``: the three FMUs and ClosedLoop.ssp (what ``make fmus`` runs)."""
    from racfmu.export.build import build_all

    return _print([str(p) for p in build_all(
        args.out_dir, Path(args.design) if args.design else None, progress=not args.quiet)])


def cmd_simulate(args: argparse.Namespace) -> int:
    """``racfmu simulate``: co-simulate ClosedLoop.ssp with the fmpy master."""
    from racfmu.cosim.master import parse_overrides
    from racfmu.files import default_ssp
    from racfmu.study.cosim_run import simulate_to_files

    return _print(simulate_to_files(
        default_ssp(args.ssp, "ClosedLoop.ssp"), Path(args.out),
        Path(args.plot) if args.plot else None, scenario=args.scenario, mode=args.mode,
        stop_time=args.stop_time, step_size=args.step_size,
        overrides=parse_overrides(args.set or []), progress=not args.quiet, say=_say("simulate")))


def cmd_campaign(args: argparse.Namespace) -> int:
    """``racfmu campaign``: a Monte Carlo campaign on dask.distributed, and its report."""
    from racfmu.campaign.runner import campaign_command

    return _print(*campaign_command(
        args.spec, out=args.out, build_dir=args.build_dir, engine=args.engine,
        workers=args.workers, scheduler=args.scheduler, resume=args.resume,
        progress=not args.quiet, say=_say("campaign")))


def cmd_reproduce(args: argparse.Namespace) -> int:
    """``racfmu reproduce``: the paper's study through the FMUs, and the report."""
    from racfmu.study.reproduction import reproduce

    return _print(*reproduce(
        args.ssp, out=args.out, engine=args.engine, model_dir=args.model_dir,
        stop_time=args.stop_time, workers=args.workers, scheduler=args.scheduler,
        sweeps=not args.no_sweeps, force=args.force, progress=not args.quiet,
        say=_say("reproduce")))


def cmd_margins(args: argparse.Namespace) -> int:
    """``racfmu margins``: the stable communication step and the delay margin per mode."""
    from racfmu.study.cosim_margins import margins_command

    return _print(margins_command(args.design, model_dir=args.model_dir, modes=args.modes,
                                  ssp=args.ssp, cosim=not args.no_cosim, out=args.out))


def cmd_check(args: argparse.Namespace) -> int:
    """``racfmu check``: compliance of the built FMUs and SSP and the cross-check artifacts,
    or, with ``--battery``, the reliability battery on any FMI 2.0 or 3.0 FMUs.
    """
    if args.battery:
        from racfmu.battery.harness import battery_command

        return _print(*battery_command(
            args.battery, args.checks, junit=args.junit, json_file=args.json,
            verbose=args.verbose, strict=args.strict, leak_limit=args.leak_limit,
            call_timeout=args.call_timeout))
    from racfmu.export.check import check_command

    return _print(*check_command(args.build_dir, cross_check=not args.no_cross_check))


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of the ``racfmu`` command."""
    from racfmu.ssp import scenario_ids

    parser = _Parser(prog="racfmu", description=__doc__.splitlines()[0])
    parser.add_argument("--version", action="version", version=f"racfmu {__version__}")
    parser.add_argument("-v", "--verbose", action="store_true", help="log progress to stderr")
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("-v", "--verbose", action="store_true", default=argparse.SUPPRESS,
                        help="log progress to stderr")  # (SUPPRESS: keeps a -v given before)
    quiet = argparse.ArgumentParser(add_help=False, parents=[common])
    quiet.add_argument("--quiet", action="store_true", help="no progress bar")
    cluster = argparse.ArgumentParser(add_help=False, parents=[quiet])
    cluster.add_argument("--workers", type=int, default=None,
                         help="workers of the local dask cluster (default: one per core)")
    cluster.add_argument("--scheduler", default=None, metavar="ADDRESS",
                         help="an existing dask scheduler instead, e.g. tcp://host:8786")
    cluster.add_argument("--engine", choices=("native", "python"), default="native",
                         help="native (default): build/native/ClosedLoop.ssp, the C FMUs (the "
                         "same bits, ten times faster) under the C loop; python: "
                         "build/ClosedLoop.ssp, the pythonfmu FMUs under the Python master")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)

    p = sub.add_parser("design", parents=[common],
                       help="offline design: Kx, P, K_rc and certificates")
    p.add_argument("model_dir", nargs="?", default=None,
                   help="model folder (default: models/gtm_m08_30kft)")
    p.add_argument("--json", action="store_true", help="one JSON object on stdout")
    p.add_argument("--solver", choices=["CLARABEL", "SCS"], default=None,
                   help="override the SDP solver of design.toml")
    p.add_argument("--force", action="store_true", help="compute it again (default: reuse "
                   "the one kept in build/cache for the same inputs)")
    p.set_defaults(func=cmd_design)

    p = sub.add_parser("build", parents=[quiet], help="build the FMUs and ClosedLoop.ssp")
    p.add_argument("--out-dir", default=None, help="output folder (default: build/)")
    p.add_argument("--design", default=None, metavar="DESIGN.json",
                   help="start the controller FMU from this design (racfmu design --json); "
                        "default: racfmu design of the shipped model")
    p.set_defaults(func=cmd_build)

    p = sub.add_parser("simulate", parents=[quiet],
                       help="co-simulate ClosedLoop.ssp with the fmpy master")
    p.add_argument("ssp", nargs="?", default=None,
                   help="SSP archive (default: build/ClosedLoop.ssp)")
    p.add_argument("--scenario", default=None,
                   help="scenario id, one of " + ", ".join(scenario_ids())
                   + " (default: the SSD's own parameters)")
    p.add_argument("--mode", choices=["baseline", "mrac", "robust", "crm", "l1"], default=None,
                   help="controller mode (default: the parameter set's, robust)")
    p.add_argument("--stop-time", type=_positive, default=None,
                   help="[s], default: the SSD's DefaultExperiment")
    p.add_argument("--step-size", type=_positive, default=None,
                   help="communication step [s], default 0.001; must divide the stop time")
    p.add_argument("--out", required=True, help="CSV file to write")
    p.add_argument("--plot", default=None, help="PNG file with r, theta and u")
    p.add_argument("--set", action="append", metavar="COMPONENT.VARIABLE=VALUE",
                   help="a parameter of one component, e.g. plant.Lambda=0.5 (repeatable)")
    p.set_defaults(func=cmd_simulate)

    p = sub.add_parser("campaign", parents=[cluster],
                       help="a Monte Carlo campaign on dask.distributed")
    p.add_argument("spec", help="campaign spec (TOML), e.g. models/gtm_m08_30kft/campaign.toml")
    p.add_argument("--out", default=None, help="results folder (default: build/campaign)")
    p.add_argument("--resume", action="store_true", help="run only the cases missing in --out")
    p.add_argument("--build-dir", default=None,
                   help="where make fmus / racfmu build wrote the FMUs (default build)")
    p.set_defaults(func=cmd_campaign)

    p = sub.add_parser("reproduce", parents=[cluster],
                       help="the paper's study through the FMUs; writes the report")
    p.add_argument("ssp", nargs="?", default=None,
                   help="SSP archive (default: build/native/ClosedLoop.ssp, with --engine "
                   "python build/ClosedLoop.ssp)")
    p.add_argument("--out", default=None, help="report folder (default build/report)")
    p.add_argument("--model-dir", default=None, help="model folder for the design summary")
    p.add_argument("--stop-time", type=_positive, default=None,
                   help="[s], default: the SSD's DefaultExperiment")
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
    p.add_argument("--no-cross-check", action="store_true", help="no build/cross-check/")
    p.add_argument("--battery", nargs="+", metavar="FMU", default=None,
                   help="instead: the reliability battery on these FMI 2.0 or 3.0 FMUs "
                   "(anybody's, co-simulation and Model Exchange; the checks: see --checks)")
    p.add_argument("--checks", default=None, help="with --battery: a subset of the checks: "
                   "reuse, reset, state, sequence, time, nonfinite, references, getters, "
                   "foreign-state, leak; me-sequence, me-derivatives, me-state, me-reset, "
                   "me-leak; directional")
    p.add_argument("--leak-limit", type=_positive, default=None, metavar="BYTES",
                   help="with --battery: heap growth allowed per instantiate/free (64)")
    p.add_argument("--call-timeout", type=_positive, default=None, metavar="SECONDS",
                   help="with --battery: an FMI call longer than this hangs (default 10)")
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
        from racfmu.campaign.runner import default_out, kept_text

        return kept_text(Path(args.out) if args.out else default_out(args.build_dir))
    if args.command == "reproduce":
        from racfmu.study.reproduction import kept_text as kept_runs

        return kept_runs(args.out)
    if args.command == "build":
        return ("the FMUs in the build folder may be partly rebuilt: run the same command "
                "again before using them")
    return "nothing was written (its files are written when it ends)"


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``racfmu`` console script."""
    from racfmu.cosim import interrupt

    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING,
                        format="racfmu: %(message)s")
    interrupt.install_stop_handlers()
    try:
        code = args.func(args)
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
    if interrupt.received():  # (a Ctrl-C some library caught: the command did not stop
        return _interrupted(args)  # where it came, but it is not lost)
    return int(code)


def _interrupted(args: argparse.Namespace) -> int:  # (a fresh line: after a progress bar)
    sys.stderr.write(f"\nracfmu {args.command}: interrupted: {_kept(args)}\n")
    return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
