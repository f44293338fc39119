"""The run-time assurance part of the report (not in the paper): the baseline's envelope from
the design, the cases that break the adaptive controller with the monitor off, on and on and
latched, the nuisance trips over the paper's runs, and a figure of the first case.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from racfmu.study.metrics import diverged_text
from racfmu.study.plots import subplots

if TYPE_CHECKING:
    from racfmu.design import Design
    from racfmu.study.reproduce import JobResult

DEG = 180.0 / math.pi

#: The columns of the cases' table.
RTA_HEAD = ["case", "monitor", "result", "max |alpha| [deg]", "first switch [s]", "switches",
            "time on the baseline [s]", "rms track [deg]", "rms |theta - r| [deg]",
            "max |u| [deg]"]


def _row(case: str, arm: str, m: dict[str, Any] | None) -> list[Any]:
    if m is None:
        return [case, arm, {"text": "failed (not evaluated)", "cls": "na"}] + [""] * 7
    first = m.get("rta_first_switch")
    return [case, arm, diverged_text(m) or "ran to the end", f"{m['max_alpha'] * DEG:.3g}",
            "none" if first is None else f"{first:.3f}", f"{m.get('rta_switches', 0):.0f}",
            f"{m.get('rta_time_on_baseline', 0.0):.2f}", f"{m['rms_tracking'] * DEG:.4g}",
            f"{m['rms_command_error'] * DEG:.4g}", f"{m['max_u'] * DEG:.4g}"]


def _notes(cases: dict[str, dict[str, Any]]) -> list[str]:
    """What the numbers say, case by case (made from them, not written beforehand)."""
    out = []
    for case, arms in cases.items():
        off, on, lat = arms.get("off"), arms.get("on"), arms.get("on, latched")
        if not (off and on):
            continue
        d_off, d_on = off.get("diverged_at"), on.get("diverged_at")
        if d_off is not None and d_on is None:
            out.append(f"{case}: diverged at t = {d_off:.3g} s without the monitor; held with "
                       f"it (max |alpha| {on['max_alpha'] * DEG:.3g} deg, first switch at "
                       f"{on['rta_first_switch']:.3g} s, {on['rta_switches']:.0f} switches"
                       + (f"; latched: 1 switch, max |alpha| {lat['max_alpha'] * DEG:.3g} deg"
                          if lat and lat.get("diverged_at") is None else "") + ")")
        elif d_off is None and not on.get("rta_switches"):
            out.append(f"{case}: the adaptive controller holds it and the monitor never "
                       f"switches (max |alpha| {off['max_alpha'] * DEG:.3g} deg, max |u| "
                       f"{off['max_u'] * DEG:.3g} deg in both)")
        else:
            out.append(f"{case}: {diverged_text(off) or 'ran to the end'} without the monitor, "
                       f"{diverged_text(on) or 'ran to the end'} with it, "
                       f"{on.get('rta_switches', 0):.0f} switches")
    return out


def rta_section(beyond: dict[str, Any], design: Design) -> dict[str, Any] | None:
    """The report's run-time assurance section: the envelope, the cases' rows, the nuisance
    trips of the paper's runs and the reading (None: the study did not run the group).
    """
    cases, nominal = beyond.get("rta") or {}, beyond.get("rta_nominal") or {}
    if not cases and not nominal:
        return None
    from racfmu.study.reproduce import RTA_ARMS, RTA_CASES

    order = {c: i for i, c in enumerate(RTA_CASES)}
    arm_order = {a: i for i, a in enumerate(RTA_ARMS)}
    cases = dict(sorted(cases.items(), key=lambda kv: order.get(kv[0], len(order))))
    cases = {c: dict(sorted(arms.items(), key=lambda kv: arm_order.get(kv[0], 9)))
             for c, arms in cases.items()}
    rows = [_row(case, arm, m) for case, arms in cases.items() for arm, m in arms.items()]
    trips, runs, failed = [], 0, []
    for sid, by_mode in nominal.items():
        for mode, m in by_mode.items():
            if m is None:
                failed.append(f"{sid}/{mode}")
                continue
            runs += 1
            if m.get("rta_switches"):
                trips.append(f"{sid}/{mode} ({m['rta_switches']:.0f}, first at "
                             f"{m['rta_first_switch']:.3g} s)")
    env = design.rta
    ck = env.get("check", {})
    return {
        "rows": rows, "head": RTA_HEAD, "notes": _notes(cases),
        "nominal": {"runs": runs, "trips": trips, "failed": failed},
        "c_max": f"{env['c_max']:.6g}", "V_trip": f"{env['V_trip']:.6g}",
        "V_back": f"{env['V_back']:.6g}", "decay": f"{env['decay']:g}",
        "limits": ", ".join(f"|{k}| <= {v * DEG:g} deg" for k, v in env["limits"].items()),
        "P_s": "[" + "; ".join(", ".join(f"{a:.4g}" for a in r) for r in env["P_s"]) + "]",
        "check": ck.get("holds"), "check_points": ck.get("points"),
        "check_linear": ck.get("linear", {}), "check_nonlinear": ck.get("nonlinear", {}),
        "Lambda_range": list(design.Lambda_range),
    }


def rta_figure(results: dict[str, JobResult], out: Path) -> str | None:
    """Alpha and u of robust MRAC with a 20 ms transport delay, the monitor off and on."""
    runs = {r.job.label["arm"]: r for r in results.values()
            if r.job.group == "rta" and r.signals is not None}
    if not runs:
        return None
    fig, axes = subplots(3, 1, figsize=(9, 7.5), sharex=True)
    for arm, r in runs.items():
        s = r.signals
        t = s["time"]
        axes[0].plot(t, np.clip(s["plant.alpha"] * DEG, -40, 40), label=f"monitor {arm}")
        axes[1].plot(t, np.clip(s["controller.u"] * DEG, -200, 200), label=f"monitor {arm}")
        axes[2].plot(t, s["controller.rta_active"], label=f"monitor {arm}")
    axes[0].set_ylabel("alpha [deg] (clipped at 40)")
    axes[1].set_ylabel("u [deg] (clipped at 200)")
    axes[2].set_ylabel("rta_active")
    axes[2].set_xlabel("time [s]")
    axes[0].set_xlim(0, 20)
    for ax in axes:
        ax.legend(loc="upper right", fontsize=8)
        ax.grid(True, alpha=0.3)
    fig.suptitle("Robust MRAC with u_delay = 20 ms: the monitor off, on, on and latched")
    fig.tight_layout()
    fig.savefig(out / "rta_delay.png", dpi=100)
    return "rta_delay.png"
