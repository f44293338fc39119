"""``racfmu margins``: the stable communication step and the delay margin, predicted and
co-simulated.

The prediction is :mod:`racfmu.design.margins` (the frozen-parameter sampled-data loop, for
the Gauss-Seidel and the Jacobi coupling, and the continuous loop's delay margin). The
confirmation co-simulates the adaptive, nonlinear loop through the native FMUs under the C
loop (the Gauss-Seidel scheme of our masters) for steps h = T / N and finds, by bisection
on N, the largest h at which the run neither diverges nor leaves ``|theta - r| <=
bound`` after the first second.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from racfmu.design.margins import (
    MODES,
    ORDERS,
    FrozenLoop,
    delay_margin,
    max_stable_step,
)

logger = logging.getLogger(__name__)

#: The co-simulated run: the paper's square wave, 20 s (the first half period and the step
#: back), rho = 1, at the worst Lambda of the range for the step (the largest).
COSIM_SCENARIO = "lambda0.8-rho1"
COSIM_STOP = 20.0
#: |theta - r| [rad] above which a run that did not diverge still counts as lost (10 deg).
TRACKING_BOUND = 0.1745


@dataclass
class ModeMargins:
    """The margins of one controller mode.

    Attributes
    ----------
    h_max : dict
        Predicted largest stable step [s] over the Lambda range, per coupling order.
    h_max_at : dict
        Predicted at the co-simulated Lambda, per coupling order.
    h_max_cosim : float or None
        Co-simulated (Gauss-Seidel), None when not run.
    cosim_runs : list
        (h, verdict) of every co-simulation of the bisection.
    delay : dict
        Per Lambda of the range's ends: crossover [rad/s], phase margin [deg], delay [s].
    """

    h_max: dict[str, float]
    h_max_at: dict[str, float]
    h_max_cosim: float | None = None
    cosim_runs: list[tuple[float, str]] = field(default_factory=list)
    delay: dict[str, dict[str, float]] = field(default_factory=dict)

    @property
    def cosim_at_least(self) -> bool:
        """The co-simulation held at every step tried: h_max_cosim is a lower bound."""
        return bool(self.cosim_runs) and all(v == "ok" for _, v in self.cosim_runs)


def frozen_loop(model: Any, design: dict[str, Any], mode: str, crm_gain: float) -> FrozenLoop:
    """The frozen loop of ``mode`` for a design's ``fmu`` block and the model's plant."""
    p = model.plant
    return FrozenLoop(np.asarray(p.Ap, float), np.ravel(np.asarray(p.Bp, float)),
                      np.ravel(np.asarray(p.Cp, float)), np.ravel(np.asarray(design["Kx"])),
                      np.ravel(np.asarray(design["Krc"])), MODES[mode], crm_gain)


def _verdict(res: Any, bound: float) -> str:
    if res.diverged_at is not None:
        return f"diverged at t = {res.diverged_at:.3g} s"
    d = res.data
    late = d["time"] >= 1.0
    err = float(np.max(np.abs(d["plant.theta"][late] - d["command.r"][late])))
    return "ok" if err <= bound else f"|theta - r| reached {err:.3g} rad"


def cosim_max_step(ssp: Path, loop: Path, mode: str, Lambda: float,
                   overrides: dict[str, dict[str, Any]] | None = None,
                   stop_time: float = COSIM_STOP, bound: float = TRACKING_BOUND,
                   n_min: int = 100, n_max: int = 20000) -> tuple[float | None, list]:
    """The largest h = T / N (N from ``n_max`` down to ``n_min``) at which the co-simulated
    loop holds, by bisection on N after a scan; None when even T / n_max does not hold.
    Returns it and the (h, verdict) of every run."""
    from racfmu.cosim import CSession

    runs: list[tuple[float, str]] = []
    over = {"plant": {"Lambda": Lambda}, **(overrides or {})}
    session = CSession(ssp, loop)
    try:
        def holds(n: int) -> bool:
            h = stop_time / n
            res = session.run(scenario=COSIM_SCENARIO, mode=mode, stop_time=stop_time,
                              step_size=h, overrides=over,
                              record=["plant.theta", "command.r"])
            verdict = _verdict(res, bound)
            runs.append((h, verdict))
            return verdict == "ok"

        if not holds(n_max):
            return None, runs
        hi_n = n_max  # holds
        n = n_max
        lo_n = None
        while n > n_min:  # coarser steps: halve N until the loop is lost
            n = max(n_min, n // 2)
            if holds(n):
                hi_n = n
            else:
                lo_n = n
                break
        if lo_n is None:
            return stop_time / hi_n, runs
        while hi_n - lo_n > max(1, hi_n // 100):  # N to 1 %
            mid = (hi_n + lo_n) // 2
            if holds(mid):
                hi_n = mid
            else:
                lo_n = mid
        return stop_time / hi_n, runs
    finally:
        session.close()


def margins(model: Any, design: dict[str, Any], modes: tuple[str, ...] = ("mrac", "robust",
                                                                          "crm"),
            crm_gain: float = 10.0, ssp: Path | None = None, loop: Path | None = None,
            cosim_lambda: float | None = None) -> dict[str, ModeMargins]:
    """Every margin of each mode; with ``ssp`` and ``loop`` (the native SSP and racloop.so)
    the co-simulated step too, at ``cosim_lambda`` (default the range's largest Lambda, where
    the frozen loop's step limit is smallest for the robust compensator)."""
    lam_range = tuple(float(x) for x in model.design.Lambda_range)
    lam_c = lam_range[1] if cosim_lambda is None else cosim_lambda
    out = {}
    for mode in modes:
        fl = frozen_loop(model, design, mode, crm_gain)
        mm = ModeMargins(
            h_max={o: max_stable_step(fl, lam_range, o) for o in ORDERS},
            h_max_at={o: max_stable_step(fl, (lam_c, lam_c), o, n_lambda=1) for o in ORDERS})
        for lam in lam_range:
            dm = delay_margin(fl, lam)
            mm.delay[f"Lambda={lam:g}"] = {"crossover": dm.crossover,
                                           "phase_margin": dm.phase_margin,
                                           "delay": dm.delay}
        if ssp is not None and loop is not None:
            over = {"controller": {"crm_gain": crm_gain}} if mode == "crm" else None
            mm.h_max_cosim, mm.cosim_runs = cosim_max_step(ssp, loop, mode, lam_c, over)
        out[mode] = mm
        logger.info("margins of %s: %s", mode, mm)
    return out


def to_json(result: dict[str, ModeMargins], lambda_range: tuple[float, float],
            cosim_lambda: float) -> dict[str, Any]:
    """The margins as JSON (seconds, rad/s, degrees), with what they assume."""
    return {
        "assumptions": {
            "frozen": "adaptive estimates frozen at 0, Theta(x) linearized at 0, d_p = 0",
            "Lambda_range": list(lambda_range), "cosim_lambda": cosim_lambda,
            "cosim": f"{COSIM_SCENARIO}, {COSIM_STOP:g} s, native FMUs under the C loop "
                     f"(Gauss-Seidel), lost = diverged or |theta - r| > {TRACKING_BOUND} rad "
                     "after 1 s",
            "delay": "continuous-time frozen loop broken at the plant input: PM / crossover"},
        "modes": {mode: {"h_max_predicted": m.h_max, "h_max_predicted_at_cosim_lambda":
                         m.h_max_at, "h_max_cosimulated": m.h_max_cosim,
                         "h_max_cosimulated_is_a_lower_bound": m.cosim_at_least,
                         "cosim_runs": [{"h": h, "verdict": v} for h, v in m.cosim_runs],
                         "delay_margin": m.delay} for mode, m in result.items()}}


def table(result: dict[str, ModeMargins]) -> str:
    """The margins as a text table (ms, deg)."""
    def ms(x: float | None) -> str:
        return "-" if x is None else ("> 1000" if x >= 1.0 else f"{1e3 * x:.2f}")

    lines = ["mode     h_max GS  h_max Jacobi  (at Lambda: GS, Jacobi)  co-simulated GS  "
             "delay margin [ms] (crossover, PM) per Lambda"]
    for mode, m in result.items():
        dm = ", ".join(f"{k}: {1e3 * v['delay']:.1f} ({v['crossover']:.3g} rad/s, "
                       f"{v['phase_margin']:.0f} deg)" if math.isfinite(v["delay"]) else
                       f"{k}: none" for k, v in m.delay.items())
        lines.append(f"{mode:<8s} {ms(m.h_max['gauss-seidel']):>8s}  "
                     f"{ms(m.h_max['jacobi']):>12s}  ({ms(m.h_max_at['gauss-seidel'])}, "
                     f"{ms(m.h_max_at['jacobi'])}){'':>10s}"
                     f"{('>= ' if m.cosim_at_least else '') + ms(m.h_max_cosim):>15s}  {dm}")
    return "\n".join(lines)
