"""``racfmu margins``: the stable communication step and the delay margin, predicted and
co-simulated.

The prediction is :mod:`racfmu.design.frozen_loop` (the frozen-parameter sampled-data loop, for
the Gauss-Seidel and the Jacobi coupling, and the continuous loop's delay margin). The
confirmation co-simulates the adaptive, nonlinear loop through the native FMUs under the C
loop, with the Gauss-Seidel and the Jacobi exchange, for steps h = T / N and finds, by
bisection on N, the largest h at which the run holds (:func:`_verdict`); and with the
plant's transport delay u_delay = m h (1 ms steps), by bisection on m, the largest delay
at which it holds, per adaptation gain rho.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from racfmu.design.frozen_loop import (
    MODES,
    ORDERS,
    FrozenLoop,
    delay_margin,
    l1_config,
    l1_delay_margin,
    max_stable_step,
)
from racfmu.runtime.common import is_number
from racfmu.runtime.fmu_design import FmuDesign
from racfmu.study.metrics import ENVELOPE, TRACKING_BOUND, late_tracking, lost_reason

logger = logging.getLogger(__name__)

#: The co-simulated run: the paper's square wave, 20 s (the first half period and the step
#: back), rho = 1, at the worst Lambda of the range for the step (the largest).
COSIM_SCENARIO = "lambda0.8-rho1"
COSIM_STOP = 20.0
#: The delay runs are longer: near its delay margin the loop's slowest growing mode needs
#: more than 20 s to leave the bound (MRAC at rho 0.01: 808 ms held 20 s, 624 ms 60 s,
#: against the frozen loop's 585 ms).
COSIM_DELAY_STOP = 60.0
@dataclass
class ModeMargins:
    """The margins of one controller mode.

    Attributes
    ----------
    h_max : dict
        Predicted largest stable step [s] over the Lambda range, per coupling order.
    h_max_at : dict
        Predicted at the co-simulated Lambda, per coupling order.
    h_max_cosim : dict
        Co-simulated largest step [s] per coupling order (None: even the finest step lost;
        absent: not run).
    cosim_runs : dict
        Per coupling order, (h, verdict) of every co-simulation of the bisection.
    delay : dict
        Per Lambda of the range's ends: crossover [rad/s], phase margin [deg], delay [s].
    delay_cosim : dict
        Per rho (the adaptation gain, str key): the largest co-simulated transport delay of
        u [s] at which the loop holds, at the co-simulated Lambda and a 1 ms step, with
        its runs.
    """

    h_max: dict[str, float]
    h_max_at: dict[str, float]
    h_max_cosim: dict[str, float | None] = field(default_factory=dict)
    cosim_runs: dict[str, list[tuple[float, str]]] = field(default_factory=dict)
    delay: dict[str, dict[str, float]] = field(default_factory=dict)
    delay_cosim: dict[str, dict[str, Any]] = field(default_factory=dict)

    def cosim_at_least(self, order: str) -> bool:
        """The co-simulation held at every step tried: h_max_cosim is a lower bound."""
        runs = self.cosim_runs.get(order, [])
        return bool(runs) and all(v == "ok" for _, v in runs)


def frozen_loop(model: Any, design: FmuDesign, mode: str, crm_gain: float) -> FrozenLoop:
    """The frozen loop of ``mode`` for a design's gains and the model's plant."""
    p = model.plant
    return FrozenLoop(np.asarray(p.Ap, float), np.ravel(np.asarray(p.Bp, float)),
                      np.ravel(np.asarray(p.Cp, float)), np.ravel(design.Kx),
                      np.ravel(design.Krc), MODES[mode], crm_gain)


def _verdict(res: Any, bound: float) -> str:
    """``ok`` or why the run counts as lost (:func:`racfmu.study.metrics.lost_reason`)."""
    d = res.data
    return lost_reason(res.diverged_at, float(np.max(np.abs(d["plant.alpha"]))),
                       float(np.max(np.abs(d["plant.theta"]))), late_tracking(d), bound)


#: What a margin run records (the verdict's signals).
RECORD = ["plant.alpha", "plant.theta", "controller.xm[2]"]


def _bisect_largest(holds: Any, n_start: int, n_limit: int, grow: bool) -> int | None:
    """The largest "good" index by doubling then bisection (to 1 %).

    ``grow``: indices grow towards losing (a delay of n steps), ``holds(n_start)`` first;
    else they shrink towards losing (h = T / n). Returns None when ``n_start`` is lost.
    """
    if not holds(n_start):
        return None
    good, bad, n = n_start, None, n_start
    while (n < n_limit) if grow else (n > n_limit):
        n = min(n_limit, 2 * n) if grow else max(n_limit, n // 2)
        if holds(n):
            good = n
        else:
            bad = n
            break
    if bad is None:
        return good
    while abs(bad - good) > max(1, min(good, bad) // 100):
        mid = (good + bad) // 2
        if holds(mid):
            good = mid
        else:
            bad = mid
    return good


def cosim_max_step(ssp: Path, loop: Path, mode: str, Lambda: float,
                   overrides: dict[str, dict[str, Any]] | None = None,
                   stop_time: float = COSIM_STOP, bound: float = TRACKING_BOUND,
                   n_min: int = 100, n_max: int = 20000, coupling: str = "gauss-seidel"
                   ) -> tuple[float | None, list]:
    """The largest h = T / N (N from ``n_max`` down to ``n_min``) at which the co-simulated
    loop holds with ``coupling``, by bisection on N after halving N; None when even
    T / n_max does not hold. Returns it and the (h, verdict) of every run.
    """
    from racfmu.cosim import CSession

    runs: list[tuple[float, str]] = []
    over = _merge({"plant": {"Lambda": Lambda}}, overrides)
    with CSession(ssp, loop) as session:
        def holds(n: int) -> bool:
            h = stop_time / n
            res = session.run(scenario=COSIM_SCENARIO, mode=mode, stop_time=stop_time,
                              step_size=h, overrides=over, coupling=coupling,
                              record=RECORD)
            runs.append((h, _verdict(res, bound)))
            return runs[-1][1] == "ok"

        n = _bisect_largest(holds, n_max, n_min, grow=False)
    return (None if n is None else stop_time / n), runs


def cosim_delay_margin(ssp: Path, loop: Path, mode: str, Lambda: float,
                       overrides: dict[str, dict[str, Any]] | None = None, h: float = 1e-3,
                       stop_time: float = COSIM_DELAY_STOP, bound: float = TRACKING_BOUND,
                       m_max: int = 2048) -> tuple[float | None, list]:
    """The largest transport delay u_delay = m h (the plant's parameter, m from 1 up to
    ``m_max``) at which the co-simulated loop holds (Gauss-Seidel), by doubling then
    bisection on m; None when even one step of delay is lost. Returns it and the
    (u_delay, verdict) of every run.
    """
    from racfmu.cosim import CSession

    runs: list[tuple[float, str]] = []
    with CSession(ssp, loop) as session:
        def holds(m: int) -> bool:
            over = _merge({"plant": {"Lambda": Lambda, "u_delay": m * h}}, overrides)
            res = session.run(scenario=COSIM_SCENARIO, mode=mode, stop_time=stop_time,
                              step_size=h, overrides=over,
                              record=RECORD)
            runs.append((m * h, _verdict(res, bound)))
            return runs[-1][1] == "ok"

        m = _bisect_largest(holds, 1, m_max, grow=True)
    return (None if m is None else m * h), runs


def _merge(base: dict[str, dict[str, Any]], extra: dict[str, dict[str, Any]] | None
           ) -> dict[str, dict[str, Any]]:
    out = {k: dict(v) for k, v in base.items()}
    for comp, values in (extra or {}).items():
        out.setdefault(comp, {}).update(values)
    return out


#: The adaptation gains (rho_lambda = rho_theta) of the co-simulated delay margin.
DELAY_RHOS = (0.01, 1.0, 10.0, 100.0)


def margins(model: Any, design: FmuDesign,
            modes: tuple[str, ...] = ("mrac", "robust", "crm", "l1"),
            crm_gain: float = 10.0, ssp: Path | None = None, loop: Path | None = None,
            cosim_lambda: float | None = None, rhos: tuple[float, ...] = DELAY_RHOS
            ) -> dict[str, ModeMargins]:
    """Every margin of each mode; with ``ssp`` and ``loop`` (the native SSP and racloop.so)
    the co-simulated step too, at ``cosim_lambda`` (default the range's largest Lambda, where
    the frozen loop's step limit is smallest for the robust compensator).

    L1 (mode 4) has no frozen estimate: its prediction is its whole sampled loop
    (:func:`racfmu.design.frozen_loop.l1_sampled_loop`), the delay in whole 1 ms steps; it has
    no rho, so its co-simulated delay margin is run once and stands for every rho.
    """
    lam_range = tuple(float(x) for x in model.design.Lambda_range)
    lam_c = lam_range[1] if cosim_lambda is None else cosim_lambda
    out = {}
    for mode in modes:
        fl = l1_config(design) if mode == "l1" else frozen_loop(model, design, mode, crm_gain)
        mm = ModeMargins(
            h_max={o: max_stable_step(fl, lam_range, o) for o in ORDERS},
            h_max_at={o: max_stable_step(fl, (lam_c, lam_c), o, n_lambda=1) for o in ORDERS})
        for lam in lam_range:
            if isinstance(fl, FrozenLoop):
                dm = delay_margin(fl, lam)
                mm.delay[f"Lambda={lam:g}"] = {"crossover": dm.crossover,
                                               "phase_margin": dm.phase_margin,
                                               "delay": dm.delay}
            else:
                mm.delay[f"Lambda={lam:g}"] = {"crossover": math.nan, "phase_margin": math.nan,
                                               "delay": l1_delay_margin(fl, lam)}
        if ssp is not None and loop is not None:
            over = {"controller": {"crm_gain": crm_gain}} if mode == "crm" else {}
            for order in ORDERS:
                mm.h_max_cosim[order], mm.cosim_runs[order] = cosim_max_step(
                    ssp, loop, mode, lam_c, over, coupling=order)
            for rho in rhos:
                if mode == "l1" and mm.delay_cosim:  # (no rho in L1: the same runs)
                    mm.delay_cosim[f"{rho:g}"] = next(iter(mm.delay_cosim.values()))
                    continue
                o = _merge(over, {"controller": {"rho_lambda": rho, "rho_theta": rho}})
                d, runs = cosim_delay_margin(ssp, loop, mode, lam_c, o)
                mm.delay_cosim[f"{rho:g}"] = {"delay": d, "runs": runs,
                                              "at_least": bool(runs) and all(
                                                  v == "ok" for _, v in runs)}
        out[mode] = mm
        logger.info("margins of %s: %s", mode, mm)
    return out


def margins_to_data(result: dict[str, ModeMargins]) -> dict[str, Any]:
    """The margins as plain data, every field of each mode (read back by
    :func:`margins_from_json`; what :mod:`racfmu.products` keeps).
    """
    return {mode: {
        "h_max": m.h_max, "h_max_at": m.h_max_at, "h_max_cosim": m.h_max_cosim,
        "cosim_runs": {o: [[h, v] for h, v in runs] for o, runs in m.cosim_runs.items()},
        "delay": m.delay,
        "delay_cosim": {rho: {"delay": d["delay"], "at_least": d["at_least"],
                              "runs": [[x, v] for x, v in d["runs"]]}
                        for rho, d in m.delay_cosim.items()},
    } for mode, m in result.items()}


def margins_from_json(data: Any) -> dict[str, ModeMargins]:
    """The margins of :func:`margins_to_data`, checked.

    Raises
    ------
    ValueError
        A mode or field missing, or a value of the wrong type (named).
    """
    def num(x: Any, none: bool = False) -> bool:
        return (none and x is None) or is_number(x)

    def runs(r: Any, what: str) -> list[tuple[float, str]]:
        if not (isinstance(r, list) and all(isinstance(e, list) and len(e) == 2 and num(e[0])
                                            and isinstance(e[1], str) for e in r)):
            raise ValueError(f"{what}: expected [[step or delay, verdict], ...]")
        return [(float(a), b) for a, b in r]

    if not isinstance(data, dict) or not data:
        raise ValueError("expected the margins of at least one mode")
    out = {}
    for mode, m in data.items():
        if mode not in MODES or not isinstance(m, dict):
            raise ValueError(f"{mode}: expected a controller mode's margins")
        for k in ("h_max", "h_max_at", "h_max_cosim", "cosim_runs", "delay", "delay_cosim"):
            if not isinstance(m.get(k), dict):
                raise ValueError(f"{mode}.{k}: expected an object")
        if not all(num(v) for v in (*m["h_max"].values(), *m["h_max_at"].values())) or \
                not all(num(v, none=True) for v in m["h_max_cosim"].values()):
            raise ValueError(f"{mode}.h_max: expected steps in s")
        if not all(isinstance(d, dict) and all(num(x) for x in d.values())
                   for d in m["delay"].values()):
            raise ValueError(f"{mode}.delay: expected crossover, phase margin and delay")
        cosim = {}
        for rho, d in m["delay_cosim"].items():
            if not (isinstance(d, dict) and num(d.get("delay"), none=True)
                    and isinstance(d.get("at_least"), bool)):
                raise ValueError(f"{mode}.delay_cosim.{rho}: expected delay and at_least")
            cosim[rho] = {"delay": d["delay"], "at_least": d["at_least"],
                          "runs": runs(d.get("runs"), f"{mode}.delay_cosim.{rho}.runs")}
        out[mode] = ModeMargins(
            h_max={k: float(v) for k, v in m["h_max"].items()},
            h_max_at={k: float(v) for k, v in m["h_max_at"].items()},
            h_max_cosim={k: None if v is None else float(v)
                         for k, v in m["h_max_cosim"].items()},
            cosim_runs={o: runs(r, f"{mode}.cosim_runs.{o}") for o, r in m["cosim_runs"].items()},
            delay={lam: {k: float(x) for k, x in d.items()} for lam, d in m["delay"].items()},
            delay_cosim=cosim)
    return out


def to_json(result: dict[str, ModeMargins], lambda_range: tuple[float, float],
            cosim_lambda: float) -> dict[str, Any]:
    """The margins as JSON (seconds, rad/s, degrees), with what they assume."""
    return {
        "assumptions": {
            "frozen": "adaptive estimates frozen at 0, Theta(x) linearized at 0, d_p = 0; L1: "
                      "its whole sampled loop (predictor, law, filter) at the design's "
                      "l1_omega and l1_As, its delay in whole 1 ms steps; L1 has no rho",
            "Lambda_range": list(lambda_range), "cosim_lambda": cosim_lambda,
            "cosim": f"{COSIM_SCENARIO}, {COSIM_STOP:g} s ({COSIM_DELAY_STOP:g} s for the "
                     "delay), native FMUs under the C loop "
                     f"(Gauss-Seidel and Jacobi exchange), lost = diverged, |theta - theta_m| > "
                     f"{TRACKING_BOUND} rad after 1 s or |alpha|, |theta| > {ENVELOPE} rad",
            "delay": "predicted: the continuous-time frozen loop broken at the plant input, "
                     "PM / crossover; co-simulated: the plant's u_delay, a whole number of "
                     "1 ms steps (the plant acts on u received u_delay earlier), Gauss-Seidel, "
                     "per adaptation gain rho = rho_lambda = rho_theta"},
        "modes": {mode: {
            "h_max_predicted": m.h_max, "h_max_predicted_at_cosim_lambda": m.h_max_at,
            "h_max_cosimulated": m.h_max_cosim or None,
            "h_max_cosimulated_is_a_lower_bound": {o: m.cosim_at_least(o)
                                                   for o in m.cosim_runs},
            "cosim_runs": {o: [{"h": h, "verdict": v} for h, v in runs]
                           for o, runs in m.cosim_runs.items()},
            "delay_margin": m.delay,
            "delay_margin_cosimulated": {
                rho: {"delay": d["delay"], "is_a_lower_bound": d["at_least"],
                      "runs": [{"u_delay": x, "verdict": v} for x, v in d["runs"]]}
                for rho, d in m.delay_cosim.items()} or None,
        } for mode, m in result.items()}}


def table(result: dict[str, ModeMargins]) -> str:
    """The margins as a text table (the rows of :func:`report_rows`, one block per mode)."""
    lines = []
    for row in report_rows(result):
        lines.append(row[0])
        lines += [f"  {h:<34s} {v}" for h, v in zip(REPORT_HEAD[1:], row[1:], strict=True)]
    return "\n".join(lines)


def delay_figure(result: dict[str, ModeMargins], path: Path) -> bool:
    """The co-simulated delay margin against rho per mode (log axes), with each mode's
    frozen-loop prediction at the co-simulated Lambda as a dashed line; False (no file) when
    nothing was co-simulated.
    """
    from racfmu.study.plots import subplots

    runs = {mode: m for mode, m in result.items() if m.delay_cosim}
    if not runs:
        return False
    fig, ax = subplots(1, 1, figsize=(7, 4.2))
    for i, (mode, m) in enumerate(runs.items()):
        color = f"C{i}"
        rhos = [float(r) for r in m.delay_cosim]
        vals = [1e3 * (d["delay"] or math.nan) for d in m.delay_cosim.values()]
        ax.plot(rhos, vals, "o-", color=color, label=f"{mode}, co-simulated")
        pred = min(v["delay"] for v in m.delay.values())
        if math.isfinite(pred):
            ax.axhline(1e3 * pred, color=color, ls="--", lw=0.8,
                       label=f"{mode}, frozen loop (smallest over Lambda)")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("adaptation gain rho = rho_lambda = rho_theta")
    ax.set_ylabel("delay margin at the plant input [ms]")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    return True


def report_rows(result: dict[str, ModeMargins]) -> list[list[str]]:
    """One row per mode for a report: the step limits (GS and Jacobi, predicted and
    co-simulated) and the delay margins (predicted, co-simulated per rho), in ms.
    """
    def ms(x: float | None, low: bool = False) -> str:
        if x is None:
            return "-"
        if not math.isfinite(x):
            return "none"
        return (">= " if low else "") + (f"{1e3 * x:.3g}" if x < 1.0 else "> 1000")

    rows = []
    for mode, m in result.items():
        row = [mode]
        for o in ORDERS:
            row += [ms(m.h_max[o]), ms(m.h_max_cosim.get(o), m.cosim_at_least(o))
                    if o in m.h_max_cosim else "not run"]
        row.append(", ".join(f"{k}: {ms(v['delay'])}" for k, v in m.delay.items()))
        row.append(", ".join(f"rho {rho}: {ms(d['delay'], d['at_least'])}"
                             for rho, d in m.delay_cosim.items()) or "not run")
        rows.append(row)
    return rows


#: The columns of :func:`report_rows`.
REPORT_HEAD = ["mode", "h_max GS, frozen [ms]", "h_max GS, co-simulated [ms]",
               "h_max Jacobi, frozen [ms]", "h_max Jacobi, co-simulated [ms]",
               "delay margin, frozen [ms]", "delay margin, co-simulated [ms]"]


def reading(result: dict[str, ModeMargins]) -> list[str]:
    """What the numbers say, one sentence per mode: the co-simulated against the frozen
    step limit, and how the co-simulated delay margin moves with rho.
    """
    notes = []
    for mode, m in result.items():
        parts = []
        for o in ORDERS:
            got, pred = m.h_max_cosim.get(o), m.h_max_at[o]
            if got is not None and not m.cosim_at_least(o):
                parts.append(f"{o} step limit co-simulated {1e3 * got:.3g} ms against "
                             f"{1e3 * pred:.3g} ms frozen ({got / pred - 1:+.0%})")
        d = {float(r): v["delay"] for r, v in m.delay_cosim.items() if v["delay"]}
        if mode == "l1" and d:
            got = next(iter(d.values()))
            pred = min(v["delay"] for v in m.delay.values())
            parts.append(f"delay margin co-simulated {1e3 * got:.3g} ms against {1e3 * pred:.3g}"
                         f" ms predicted by its sampled loop ({got / pred - 1:+.0%}; L1 has no "
                         "rho: one run stands for all)")
        elif len(d) >= 2:
            lo, hi = min(d), max(d)
            parts.append(f"delay margin {1e3 * d[lo]:.3g} ms at rho {lo:g} and "
                         f"{1e3 * d[hi]:.3g} ms at rho {hi:g} "
                         f"({d[hi] / d[lo] - 1:+.0%})")
        if parts:
            notes.append(f"{mode}: " + "; ".join(parts))
    return notes


def write_margins(result: dict[str, ModeMargins], out: Path,
                  lambda_range: tuple[float, float]) -> tuple[Path, Path | None]:
    """``out/margins.json`` (:func:`to_json`, co-simulated at the range's largest Lambda) and
    ``out/delay_margin_rho.png`` (:func:`delay_figure`, None when nothing was co-simulated).
    """
    import json

    out.mkdir(parents=True, exist_ok=True)
    path = out / "margins.json"
    path.write_text(json.dumps(to_json(result, lambda_range, lambda_range[1]), indent=1))
    fig = out / "delay_margin_rho.png"
    return path, (fig if delay_figure(result, fig) else None)


def report_section(result: dict[str, ModeMargins], lambda_range: tuple[float, float],
                   cosim_ssp: Path | None, figure: Path | None) -> dict[str, Any]:
    """What the study report shows of the margins: the table, a reading, the figure (by
    name, beside the report) and where the numbers come from.
    """
    lo, hi = lambda_range
    cosim = (f"{cosim_ssp} under the C loop at Lambda {hi:g}, the adaptation running, the "
             "step by bisection (Gauss-Seidel and Jacobi exchange), the delay with the plant's "
             "u_delay in 1 ms steps per adaptation gain rho; '>=' where every step tried held"
             if cosim_ssp is not None else "not run (no native FMUs)")
    return {"head": REPORT_HEAD, "rows": report_rows(result), "reading": reading(result),
            "figure": None if figure is None else figure.name,
            "source": f"Predicted: the frozen loop (estimates at 0) over Lambda in [{lo:g}, "
                      f"{hi:g}]; for L1 (no frozen estimate) its whole sampled loop, the "
                      f"delay in whole 1 ms steps. Co-simulated: {cosim}. margins.json has "
                      "every run."}


#: The modes ``racfmu margins`` knows.
MARGIN_MODES = ("mrac", "robust", "crm", "baseline", "l1")


def margins_command(design_file: str | Path | None = None, *,
                    model_dir: str | Path | None = None, modes: str = "mrac,robust,crm,l1",
                    ssp: str | Path | None = None, cosim: bool = True,
                    out: str | Path | None = None) -> list[str]:
    """``racfmu margins``: the stable communication step and the delay margin of each of
    the comma-separated ``modes``, predicted (:mod:`racfmu.design.frozen_loop`) and, with
    ``cosim``, co-simulated with the native FMUs of ``ssp`` (default the build's) under the
    C loop. Writes ``out/margins.json`` (default build/margins) and its figure; returns the
    lines for the user.

    Raises
    ------
    RacfmuError
        Unknown modes, an unwritable ``out``, no native SSP or C loop (before any work).
    """
    from racfmu.design import Design, run_design
    from racfmu.errors import RacfmuError
    from racfmu.files import default_build_dir, default_ssp, writable_folder
    from racfmu.model import load_model

    wanted = tuple(m.strip() for m in modes.split(",") if m.strip())
    bad = [m for m in wanted if m not in MARGIN_MODES]
    if bad or not wanted:
        raise RacfmuError(f"--modes: expected one or more of {', '.join(MARGIN_MODES)}, got "
                          f"{', '.join(bad) if bad else repr(modes)}")
    folder = Path(out) if out else default_build_dir() / "margins"
    writable_folder(folder)
    model = load_model(model_dir)
    design = (Design.read(Path(design_file)) if design_file else run_design(model)).fmu
    path = loop = None
    if cosim:
        path = default_ssp(ssp, "native", "ClosedLoop.ssp")
        loop = path.parent / "racloop.so"
        if not loop.is_file():
            raise RacfmuError(f"{path}: no racloop.so beside it (make fmus), or --no-cosim")
    lam = tuple(float(x) for x in model.design.Lambda_range)
    result = margins(model, design, wanted, ssp=path, loop=loop)
    written, fig = write_margins(result, folder, lam)
    return [table(result), *([f"figure: {fig.resolve()}"] if fig else []),
            f"margins: {written.resolve()} (Lambda in [{lam[0]:g}, {lam[1]:g}]; steps in ms)"]
