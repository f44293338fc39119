"""The reproduction report: figures 1-15, metrics.json, index.html, a summary table.

Verdicts are computed from the measured metrics with the thresholds printed
next to them; nothing here is tuned to a figure of the paper.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from functools import partial
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from racfmu.study.assurance_report import rta_figure, rta_section
from racfmu.study.claims import (  # noqa: F401  (HF_PRESENT, NOT_EVALUATED: report API)
    HF_PRESENT,
    NOT_EVALUATED,
    Claim,
    judge_claims,
)
from racfmu.study.metrics import (
    HF_CUTOFF,
    HF_CUTOFFS_REPORTED,
    diverged_text,
    hf_fraction,
    power_spectrum,
)
from racfmu.study.plots import subplots
from racfmu.study.reproduce import RHO_SWEEP, SCENARIOS, JobResult

if TYPE_CHECKING:
    from racfmu.design import Design

DEG = 180.0 / math.pi
COLORS = {"mrac": "tab:red", "robust": "tab:blue", "crm": "tab:green", "ours": "tab:purple",
          "l1": "tab:orange"}
LABELS = {"mrac": "standard MRAC", "robust": "robust MRAC (paper K_rc)", "crm": "CRM",
          "ours": "robust MRAC (our K_rc)", "l1": "L1 adaptive control (mode 4)"}


# --------------------------------------------------------------------------- figures
def _series(results: dict[str, JobResult], sid: str, modes: tuple[str, ...]
            ) -> list[tuple[str, dict[str, np.ndarray]]]:
    out = []
    for m in modes:
        r = results.get(f"{sid}/{m}")
        if r is not None and r.signals is not None:
            out.append((m, r.signals))
    return out


def _fig(path: Path, title: str, series: list[tuple[str, dict[str, np.ndarray]]],
         panels: list[tuple[str, str, float]], ref: Callable[[Any, int], None] | None = None
         ) -> None:
    fig, axes = subplots(len(panels), 1, sharex=True, figsize=(9, 2.2 + 1.9 * len(panels)),
                             squeeze=False)
    for i, (ax, (key, ylabel, scale)) in enumerate(zip(axes[:, 0], panels, strict=True)):
        if ref is not None:
            ref(ax, i)
        for mode, s in series:
            ax.plot(s["time"], s[key] * scale, color=COLORS[mode], lw=0.8, label=LABELS[mode])
        ax.set_ylabel(ylabel)
        ax.grid(True, alpha=0.3)
    axes[0, 0].set_title(title, fontsize=10)
    axes[0, 0].legend(loc="upper right", fontsize=8)
    axes[-1, 0].set_xlabel("time [s]")
    fig.tight_layout()
    fig.savefig(path, dpi=100)


STATE_PANELS = [("plant.alpha", "alpha [deg]", DEG), ("plant.theta", "theta [deg]", DEG),
                ("plant.q", "q [deg/s]", DEG)]
ERROR_PANELS = [("controller.e[1]", "e_alpha [deg]", DEG),
                ("controller.e[2]", "e_theta [deg]", DEG),
                ("controller.e[3]", "e_q [deg/s]", DEG),
                ("controller.e[4]", "e_xe [deg s]", DEG)]
U_PANEL = [("controller.u", "elevator u [deg]", DEG)]
XM_PANELS = [("controller.xm[1]", "alpha_m [deg]", DEG),
             ("controller.xm[2]", "theta_m [deg]", DEG),
             ("controller.xm[3]", "q_m [deg/s]", DEG)]


def paper_figures(results: dict[str, JobResult], out: Path) -> dict[int, tuple[str, str]]:
    """Figures 1-15 of the paper as PNG files; returns {number: (file, caption)}."""
    figs: dict[int, tuple[str, str]] = {}
    for base, sid in ((1, "lambda0.8-rho0.01"), (5, "lambda0.8-rho1"), (9, "lambda0.5-rho10")):
        Lam, rho = _scenario_numbers(results, sid)
        tag = f"Lambda = {Lam:g}, rho_lambda = rho_theta = {rho:g}"
        series = _series(results, sid, ("mrac", "robust"))
        if not series:
            continue
        s0 = series[0][1]

        def tracking_ref(ax: Any, i: int, s0: dict[str, np.ndarray] = s0) -> None:
            ax.plot(s0["time"], s0["command.r"] * DEG, "k--", lw=0.8, label="command r")
            ax.plot(s0["time"], s0["controller.xm[2]"] * DEG, color="0.5", lw=1.2,
                    label="reference model y_m")

        specs = [
            (base, "tracking performance", [("plant.theta", "theta [deg]", DEG)], tracking_ref),
            (base + 1, "aircraft response", STATE_PANELS, None),
            (base + 2, "state errors e = x - x_m", ERROR_PANELS, None),
            (base + 3, "control signal", U_PANEL, None),
        ]
        for num, what, panels, ref in specs:
            name = f"fig{num:02d}.png"
            caption = f"Figure {num}: {what}, MRAC and robust MRAC, {tag}"
            _fig(out / name, caption, series, panels, ref)
            figs[num] = (name, caption)
    series = _series(results, "lambda0.5-rho10", ("crm", "robust"))
    if series:
        tag = "Lambda = 0.5, rho = 10"
        for num, what, panels in ((13, "aircraft response, CRM and robust MRAC", STATE_PANELS),
                                  (14, "control signal, CRM and robust MRAC", U_PANEL),
                                  (15, "reference model state, CRM and robust MRAC", XM_PANELS)):
            name = f"fig{num:02d}.png"
            caption = f"Figure {num}: {what}, {tag}"
            _fig(out / name, caption, series, panels)
            figs[num] = (name, caption)
    return figs


def sensitivity_figure(metrics: dict[str, Any], out: Path) -> str:
    """rms_e and hf_fraction against rho for MRAC and robust at Lambda 0.8 and 0.5."""
    fig, axes = subplots(2, 2, figsize=(10, 7), sharex=True)
    for col, Lam in enumerate((0.8, 0.5)):
        for mode in ("mrac", "robust"):
            rhos, rms, hf = [], [], []
            for rho in RHO_SWEEP:
                m = metrics["rho_sweep"].get(f"Lambda{Lam:g}-rho{rho:g}", {}).get(mode)
                if m:
                    rhos.append(rho)
                    rms.append(m["rms_e"])
                    hf.append(m["hf_fraction"])
            axes[0, col].loglog(rhos, rms, "o-", color=COLORS[mode], label=LABELS[mode])
            axes[1, col].semilogx(rhos, hf, "o-", color=COLORS[mode], label=LABELS[mode])
        axes[0, col].set_title(f"Lambda = {Lam:g}")
        axes[0, col].set_ylabel("rms |x - x_m|")
        axes[1, col].set_ylabel(f"fraction of u power above {HF_CUTOFF:g} rad/s")
        axes[1, col].set_xlabel("rho_lambda = rho_theta")
        for ax in axes[:, col]:
            ax.grid(True, which="both", alpha=0.3)
    axes[0, 0].legend(loc="upper right", fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "sensitivity_rho.png", dpi=100)
    return "sensitivity_rho.png"


def synthesized_figure(results: dict[str, JobResult], out: Path) -> str:
    """Control signal with the paper's and our K_rc, in each scenario."""
    fig, axes = subplots(3, 1, figsize=(9, 8), sharex=True)
    for ax, sid in zip(axes, SCENARIOS, strict=True):
        for key, mode in ((f"{sid}/robust", "robust"), (f"ours/{sid}/robust", "ours")):
            r = results.get(key)
            if r is not None and r.signals is not None:
                s = r.signals
                ax.plot(s["time"], s["controller.u"] * DEG, color=COLORS[mode], lw=0.8,
                        label=LABELS[mode])
        ax.set_title(sid, fontsize=9)
        ax.set_ylabel("u [deg]")
        ax.grid(True, alpha=0.3)
    axes[0].legend(loc="upper right", fontsize=8)
    axes[-1].set_xlabel("time [s]")
    fig.tight_layout()
    fig.savefig(out / "synthesized_krc.png", dpi=100)
    return "synthesized_krc.png"


def _scenario_numbers(results: dict[str, JobResult], sid: str) -> tuple[float, float]:
    """(Lambda, rho) of a scenario as its runs had them (from the SSP's parameter sets)."""
    job = next(r.job for r in results.values() if r.job.group == "paper" and r.job.scenario == sid)
    return job.label["Lambda"], job.label["rho"]


def spectrum_figure(results: dict[str, JobResult], out: Path, omegas: list[float]) -> str:
    """Power spectrum of u for each mode in each of the paper's scenarios.

    Shows where u's power sits, so that the hf_fraction verdicts can be checked
    by eye: the frequencies ``omegas`` of the disturbance d_p (eq. 34, of the plant FMU
    the study ran) and HF_CUTOFF are marked.
    """
    fig, axes = subplots(len(SCENARIOS), 1, figsize=(9, 9), sharex=True)
    for ax, (sid, modes) in zip(axes, SCENARIOS.items(), strict=True):
        for mode in modes:
            r = results.get(f"{sid}/{mode}")
            if r is None or r.signals is None:
                continue
            t = r.signals["time"]
            w, spec = power_spectrum(r.signals["controller.u"] * DEG, float(t[1] - t[0]))
            # 2/N^2 scaling: the sum over the bins is the variance of u (deg^2)
            ax.loglog(w[1:], 2.0 * spec[1:] / t.size**2, color=COLORS[mode], lw=0.6,
                      label=LABELS[mode])
        for om in omegas:
            ax.axvline(om, color="k", ls=":", lw=1)
        ax.axvline(HF_CUTOFF, color="k", ls="--", lw=1)
        ax.set_title(f"{sid}: power spectrum of u (dotted: disturbance at "
                     f"{', '.join(f'{om:g}' for om in omegas)} rad/s; dashed: cutoff "
                     f"{HF_CUTOFF:g} rad/s)", fontsize=9)
        ax.set_ylabel("power [deg^2 per bin]")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(loc="upper right", fontsize=8)
    axes[-1].set_xlabel("angular frequency [rad/s]")
    fig.tight_layout()
    fig.savefig(out / "spectrum_u.png", dpi=100)
    return "spectrum_u.png"


def cutoff_sensitivity(results: dict[str, JobResult]) -> dict[str, dict[str, dict[str, float]]]:
    """hf_fraction of u at each of HF_CUTOFFS_REPORTED, per paper scenario and mode."""
    table: dict[str, dict[str, dict[str, float]]] = {}
    for sid, modes in SCENARIOS.items():
        for mode in modes:
            r = results.get(f"{sid}/{mode}")
            if r is None or r.signals is None:
                continue
            t, u = r.signals["time"], r.signals["controller.u"]
            table.setdefault(sid, {})[mode] = {
                f"{c:g}": hf_fraction(u, float(t[1] - t[0]), c) for c in HF_CUTOFFS_REPORTED}
    return table


# --------------------------------------------------------------------------- metrics
def collect_metrics(results: dict[str, JobResult]) -> dict[str, Any]:
    """The paper's scenarios at the top level (metrics.json), the rest under 'beyond'
    (written to beyond.json).
    """
    paper: dict[str, Any] = {}
    beyond: dict[str, Any] = {"rho_sweep": {}, "synthesized_krc": {}, "oscillation": {},
                              "hf_cutoff": cutoff_sensitivity(results), "failed": {},
                              "robustness": {}, "regressor": {}, "start": {},
                              "certified": {}, "l1_sweep": {}, "rta": {}, "rta_nominal": {}}
    for key, r in results.items():
        j = r.job
        if r.error is not None:
            beyond["failed"][key] = r.error
            continue
        if j.group == "paper":
            paper.setdefault(j.scenario, {})[j.mode] = r.metrics
        elif j.group == "rho_sweep":
            beyond["rho_sweep"].setdefault(key.split("/")[1], {})[j.mode] = r.metrics
        elif j.group == "synthesized_krc":
            beyond["synthesized_krc"].setdefault(j.scenario, {})[j.mode] = r.metrics
        elif j.group == "regressor":
            beyond["regressor"].setdefault(j.label["regressor"], {})[j.mode] = r.metrics
        elif j.group == "certified":
            beyond["certified"][j.scenario] = r.metrics
        elif j.group == "start":
            start = beyond["start"]
            if not start:
                start.update(scenario=j.scenario, runs={}, **j.overrides["plant"])
            start["runs"].setdefault(j.mode, {})[f"{j.label['x_m_init']}"] = r.metrics
        elif j.group == "l1_sweep":
            beyond["l1_sweep"].setdefault(j.label["condition"], {})[
                f"{j.label['omega']:g}"] = r.metrics
        elif j.group == "robustness":
            beyond["robustness"].setdefault(j.label["condition"], {})[
                j.label["variant"]] = r.metrics
        elif j.group == "rta":
            beyond["rta"].setdefault(j.label["case"], {})[j.label["arm"]] = r.metrics
        elif j.group == "rta_nominal":
            beyond["rta_nominal"].setdefault(j.scenario, {})[j.mode] = r.metrics
        else:
            entry = beyond["oscillation"].setdefault(j.label["factor"], {})
            entry[j.mode] = r.metrics
    paper = {sid: {m: paper[sid][m] for m in modes if m in paper.get(sid, {})}
             for sid, modes in SCENARIOS.items() if sid in paper}
    for sid in SCENARIOS:  # the sweep reuses the paper's runs
        if sid in paper:
            Lam, rho = _scenario_numbers(results, sid)
            beyond["rho_sweep"][f"Lambda{Lam:g}-rho{rho:g}"] = {
                m: v for m, v in paper[sid].items() if m in ("mrac", "robust")}
    # CRM changes the reference model: also measure its tracking of the unmodified one
    crm, rob = results.get("lambda0.5-rho10/crm"), results.get("lambda0.5-rho10/robust")
    if crm and rob and crm.signals is not None and rob.signals is not None:
        ym = rob.signals["controller.xm[2]"]
        for r, mode in ((crm, "crm"), (rob, "robust")):
            d = r.signals["plant.theta"] - ym
            paper["lambda0.5-rho10"][mode]["rms_tracking_original_ref"] = float(
                np.sqrt(np.mean(d**2)))
        dxm = np.abs(crm.signals["controller.xm[2]"] - ym)
        first = crm.signals["time"] <= 10.0
        paper["lambda0.5-rho10"]["crm"]["max_ref_model_diff_first_10s"] = float(dxm[first].max())
    return {**paper, "beyond": beyond}


# --------------------------------------------------------------------------- claims
# --------------------------------------------------------------------------- html
def metrics_rows(metrics: dict[str, Any]) -> list[list[str]]:
    """The table of the paper's runs: one row per scenario and mode (degrees where the
    paper plots degrees).
    """
    rows = []
    for sid in SCENARIOS:
        for mode, m in metrics.get(sid, {}).items():
            rows.append([sid, mode, f"{m['rms_e']:.5f}", f"{m['rms_tracking'] * DEG:.4f}",
                         f"{m['max_tracking'] * DEG:.3f}", f"{m['tv_u'] * DEG:.1f}",
                         f"{m['hf_fraction']:.2e}", f"{m['max_u'] * DEG:.2f}",
                         f"{m['max_lambda_hat']:.3f}", f"{m['max_theta_hat']:.3f}"])
    return rows


METRICS_HEAD = ["scenario", "mode", "rms |e| [rad, rad/s]", "rms track [deg]", "max track [deg]",
                "TV(u) [deg]", "hf_fraction", "max |u| [deg]", "max |lambda_hat|",
                "max |theta_hat|"]


def write_html(out: Path, metrics: dict[str, Any], claims: list[Claim], design: Design,
               figs: dict[int, tuple[str, str]], extra: list[tuple[str, str]],
               info: dict[str, Any], predicted: L1Prediction | None = None) -> Path:
    """Write index.html (template ``study.html.j2``, the stylesheet beside it);
    ``predicted`` gives L1's predicted delay margin and condition at a bandwidth (default
    :func:`l1_predicted` of the design).
    """
    from racfmu.templates import write_page

    verdict_css = {"reproduced": "ok", "partly": "part", "not reproduced": "no",
                   NOT_EVALUATED: "na"}
    claim_rows = [[c.text, c.figures, c.numbers, {"text": c.verdict, "cls": verdict_css[c.verdict]},
                   c.why] for c in claims]
    pc, cert, t1 = design.paper_certificate, design.certificate, design.theorem1
    vec = lambda v: "[" + ", ".join(f"{x:.4g}" for x in v) + "]"  # noqa: E731
    design_rows = [
        ["Kx (" + design.Kx_source + ")", vec(design.Kx), "eq. 7"],
        ["eig(A_m)", ", ".join(f"{a:.3f}{b:+.3f}j" for a, b in design.am_eigenvalues), "eq. 5"],
        ["K_rc, paper", vec(design.paper_Krc),
         f"||T_we||inf = {pc.hinf_norm:.5f}, eq. 20 bound {design.paper_gamma:.5f}, fastest "
         f"pole {pc.fastest_pole:.0f} rad/s"],
        ["K_rc, ours (well-posed H-inf, z = [e; w_u u_rc], pole disk)", vec(design.synthesis.Krc),
         f"gamma = {design.gamma_we:.5f}, ||T_we||inf = {cert.hinf_norm:.5f}, fastest "
         f"pole {cert.fastest_pole:.0f} rad/s"],
        ["Theorem 1 as printed", vec(t1.Krc),
         f"nu = {t1.nu:.4f}, gamma^-2 = {t1.gamma_inv_sq:.3f}: degenerate"],
    ]
    osc = metrics["beyond"]["oscillation"]
    base = {m: metrics.get("lambda0.5-rho10", {}).get(m) for m in ("mrac", "robust")}
    osc_rows = []
    for factor, d in [("paper setting (Lyapunov P, rho 10, h 1 ms)", base), *osc.items()]:
        row = [factor]
        for mode in ("mrac", "robust"):
            m = d.get(mode) if d else None
            if m and m.get("diverged_at") is not None:  # a result: the loop went unstable
                row += [diverged_text(m), "", ""]
            else:
                row += ([f"{m['hf_fraction']:.2e}", f"{m['tv_u'] * DEG:.0f}",
                         f"{m['rms_e']:.4f}"] if m else
                        [{"text": "failed (not evaluated)", "cls": "na"}, "", ""])
        osc_rows.append(row)
    syn = metrics["beyond"]["synthesized_krc"]
    syn_rows = []
    for sid in SCENARIOS:
        for label, m in (("paper K_rc", metrics.get(sid, {}).get("robust")),
                         ("our K_rc", syn.get(sid, {}).get("robust"))):
            if m:
                syn_rows.append([sid, label, f"{m['rms_e']:.5f}",
                                 f"{m['rms_tracking'] * DEG:.4f}", f"{m['tv_u'] * DEG:.1f}",
                                 f"{m['hf_fraction']:.2e}", f"{m['max_u'] * DEG:.2f}"])
    cut = metrics["beyond"].get("hf_cutoff", {})
    cut_rows = [[sid, mode] + [f"{v:.2e}" for v in vals.values()]
                for sid, by_mode in cut.items() for mode, vals in by_mode.items()]
    cut_max = {mode: max((v for by_mode in cut.values() for v in by_mode.get(mode, {}).values()),
                         default=float("nan")) for mode in ("mrac", "robust")}
    cut_note = (f"Largest value over all scenarios and cutoffs: MRAC {cut_max['mrac']:.2e}, "
                f"robust {cut_max['robust']:.2e}, against the {HF_PRESENT:.0%} that the claims "
                "table calls an oscillation: " + (
                    "no choice of cutoff in this range would change those verdicts."
                    if max(cut_max.values()) < HF_PRESENT else
                    "at some cutoffs a verdict would change; see the values.")) if cut else ""
    obs = []
    for sid in SCENARIOS:
        m = metrics.get(sid, {})
        if "mrac" in m and "robust" in m:
            obs.append(f"{sid}: max |lambda_hat| robust {m['robust']['max_lambda_hat']:.2e} vs "
                       f"MRAC {m['mrac']['max_lambda_hat']:.2e}; TV(u) robust "
                       f"{m['robust']['tv_u'] * DEG:.0f} deg vs MRAC {m['mrac']['tv_u'] * DEG:.0f}"
                       " deg")
    info = {"ssp": "build/ClosedLoop.ssp", "engine": "python", **info}
    return write_page(
        out, "study.html.j2", info=info,
        guids=", ".join(f"{k} {v}" for k, v in sorted(info.get("guids", {}).items())),
        hf_cutoff=HF_CUTOFF, claim_rows=claim_rows, observations=obs, design_rows=design_rows,
        margins=info.get("margins"), start_peak=start_peak_table(metrics["beyond"]),
        certified=certified_table(metrics, design),
        metrics_head=METRICS_HEAD, metrics_rows=metrics_rows(metrics), osc_rows=osc_rows,
        failed=metrics["beyond"]["failed"], cut_note=cut_note,
        cut_head=["scenario", "mode"] + [f"above {c:g} rad/s" for c in HF_CUTOFFS_REPORTED],
        cut_rows=cut_rows, robustness=robustness_sections(metrics["beyond"]["robustness"]),
        robustness_head=ROBUSTNESS_HEAD,
        regressor=regressor_section(metrics["beyond"]["regressor"], info.get("rbf_regressor")),
        syn_rows=syn_rows, extra=extra, figures=[fc for _, fc in sorted(figs.items())],
        l1=l1_section(metrics, design, predicted), l1_sweep_head=L1_SWEEP_HEAD,
        rta=rta_section(metrics["beyond"], design))


def summary_table(metrics: dict[str, Any], claims: list[Claim]) -> str:
    """One screen of text: the metrics and the verdict counts."""
    lines = [f"{'scenario':<18s} {'mode':<7s} {'rms|e|':>8s} {'rms trk':>8s} {'TV(u)':>7s} "
             f"{'hf_frac':>8s} {'max|u|':>7s}   (angles in deg)"]
    for sid in SCENARIOS:
        for mode, m in metrics.get(sid, {}).items():
            lines.append(f"{sid:<18s} {mode:<7s} {m['rms_e']:8.5f} {m['rms_tracking'] * DEG:8.4f}"
                         f" {m['tv_u'] * DEG:7.1f} {m['hf_fraction']:8.1e} "
                         f"{m['max_u'] * DEG:7.2f}")
    counts = {v: sum(c.verdict == v for c in claims)
              for v in ("reproduced", "partly", "not reproduced", NOT_EVALUATED)}
    lines.append("claims: " + ", ".join(f"{n} {v}" for v, n in counts.items()))
    return "\n".join(lines)


def robustness_figure(results: dict[str, JobResult], out: Path) -> str:
    """Theta against the command, and u, in the failure condition, for each variant."""
    runs = [(r.job.label["variant"], r.signals) for k, r in sorted(results.items())
            if r.job.group == "robustness" and r.job.label["condition"] == "failure"
            and r.signals is not None]
    fig, (ax1, ax2) = subplots(2, 1, figsize=(10, 7), sharex=True)
    if runs:
        s0 = runs[0][1]
        ax1.plot(s0["time"], s0["command.r"] * DEG, "k--", lw=0.8, label="command r")
    # (seven variants: colour and line style both change, so that each reads apart)
    styles = ["-", "--", "-.", ":"]
    for i, (name, sig) in enumerate(runs):
        kw = {"color": f"C{i % 10}", "ls": styles[i % len(styles)], "label": name}
        ax1.plot(sig["time"], sig["plant.theta"] * DEG, lw=0.9, **kw)
        ax2.plot(sig["time"], sig["controller.u"] * DEG, lw=0.7, **kw)
    ax1.set_ylabel("theta [deg]")
    ax2.set_ylabel("u [deg]")
    ax2.set_xlabel("time [s]")
    ax1.set_title("Lambda 1 -> 0.4 at t = 60 s (scenario fail-lambda1to0.4-t60)", fontsize=10)
    for ax in (ax1, ax2):
        ax.grid(True, alpha=0.3)
        ax.legend(loc="upper right", fontsize=7, ncol=2)
    fig.tight_layout()
    fig.savefig(out / "robustness_failure.png", dpi=100)
    return "robustness_failure.png"


#: The columns of each robustness condition's table.
ROBUSTNESS_HEAD = ["variant", "rms |theta - r| [deg]", "rms track [deg]", "rms |e| [rad, rad/s]",
                   "max |u| [deg]", "TV(u) [deg]", "max |lambda_hat|", "result"]


def robustness_sections(rob: dict[str, dict[str, Any]]) -> list[dict[str, Any]]:
    """The "beyond the paper" sections: each condition's rows and a reading made from the
    numbers (best and worst variant, what each modification changed against its base).
    """
    sections = []
    for cond, by_var in rob.items():
        rows: list[list[Any]] = []
        for name, m in by_var.items():
            if m is None:
                rows.append([name, {"text": "failed (not evaluated)", "cls": "na"}] + [""] * 6)
                continue
            res = diverged_text(m) or "ran to the end"
            aft = m.get("after_failure")
            track = f"{m['rms_tracking'] * DEG:.4f}" + (
                f" (after the failure {aft['rms_tracking'] * DEG:.4f})" if aft else "")
            rows.append([name, f"{m['rms_command_error'] * DEG:.3f}", track,
                         f"{m['rms_e']:.2e}", f"{m['max_u'] * DEG:.2f}",
                         f"{m['tv_u'] * DEG:.0f}", f"{m['max_lambda_hat']:.3g}", res])
        notes: list[str] = []
        ok = {k: v for k, v in by_var.items() if v and v.get("diverged_at") is None}
        if ok:
            key = "after_failure" if all(v.get("after_failure") for v in ok.values()) else None

            def track_of(v: dict[str, Any], key: str | None = key) -> float:
                return (v[key] if key else v)["rms_tracking"]

            def cmd(v: dict[str, Any]) -> float:
                return v["rms_command_error"]

            best = min(ok, key=lambda k: cmd(ok[k]))
            worst = max(ok, key=lambda k: cmd(ok[k]))
            loud = max(ok, key=lambda k: ok[k]["max_u"])
            notes = [f"rms |theta - r| lowest with {best} ({cmd(ok[best]) * DEG:.3f} deg), "
                     f"highest with {worst} ({cmd(ok[worst]) * DEG:.3f} deg)",
                     f"largest |u|: {loud} ({ok[loud]['max_u'] * DEG:.1f} deg, TV(u) "
                     f"{ok[loud]['tv_u'] * DEG:.0f} deg)"]
            for name, v in ok.items():
                base_name = name.split(" + ")[0] if " + " in name else (
                    "robust MRAC" if name.startswith("robust,") else None)
                ref = ok.get(base_name) if base_name else None
                if ref is None:
                    continue
                ch = track_of(v) / track_of(ref) - 1 if track_of(ref) else float("nan")
                notes.append(f"{name} against {base_name}: rms track"
                             f"{' after the failure' if key else ''} {ch:+.1%}, rms "
                             f"|theta - r| {cmd(v) * DEG:.3f} vs {cmd(ref) * DEG:.3f} deg, max "
                             f"|lambda_hat| {v['max_lambda_hat']:.3g} vs "
                             f"{ref['max_lambda_hat']:.3g}")
            diverged = [k for k, v in by_var.items() if v and v.get("diverged_at") is not None]
            if diverged:
                notes.append("diverged: " + ", ".join(diverged))
        sections.append({"name": cond, "rows": rows, "notes": notes})
    return sections


def regressor_section(reg: dict[str, dict[str, Any]], rbf: list[list[float]] | None
                      ) -> dict[str, Any] | None:
    """The comparison of the controller's Theta(x): the paper's monomials against the RBF
    network, on the plant with the matched sin(alpha) term, with a reading of the numbers
    (None: not run).
    """
    if not reg:
        return None
    rows: list[list[Any]] = []
    for name, by_mode in reg.items():
        for mode, m in by_mode.items():
            rows.append([name, mode] + (
                [f"{m['rms_tracking'] * DEG:.4f}", f"{m['rms_e']:.2e}",
                 f"{m['max_theta_hat']:.3g}", f"{m['tv_u'] * DEG:.0f}",
                 diverged_text(m) or "ran to the end"]
                if m else [{"text": "failed (not evaluated)", "cls": "na"}, "", "", "", ""]))
    notes = []
    for mode in ("mrac", "robust"):
        a, b = reg.get("paper", {}).get(mode), reg.get("rbf", {}).get(mode)
        if a and b and a["rms_tracking"] > 0:
            notes.append(f"{mode}: rms track with the RBF network "
                         f"{b['rms_tracking'] / a['rms_tracking'] - 1:+.1%} against the "
                         "paper's regressor")
    centres = (", ".join(f"{math.degrees(b[1]):g}" for b in rbf) + f" deg, width "
               f"{math.degrees(rbf[0][2]):g} deg") if rbf else "see design.toml"
    return {"rows": rows, "notes": notes, "centres": centres}


def certified_table(metrics: dict[str, Any], design: Design) -> dict[str, Any] | None:
    """The paper's robust MRAC runs (the shipped K_rc, the Lyapunov P) beside the same runs
    with the P that certifies the shipped K_rc (eq. 25-31), and the bounds of each pair
    (None: not run).
    """
    cert = metrics["beyond"].get("certified") or {}
    if not cert:
        return None
    rows = []
    for sid in SCENARIOS:
        for label, m in (("Lyapunov P (the paper's)", metrics.get(sid, {}).get("robust")),
                         ("certified P (eq. 20's LMI)", cert.get(sid))):
            if m:
                rows.append([sid, label, f"{m['rms_tracking'] * DEG:.4f}", f"{m['rms_e']:.5f}",
                             f"{m['max_lambda_hat']:.3g}", f"{m['tv_u'] * DEG:.1f}",
                             f"{m['hf_fraction']:.2e}"])

    def bound(ub: dict[str, Any] | None) -> str:
        if not ub:
            return "not computed"
        if not ub["valid"]:
            return f"none: lambda_min(Q) = {ub['lambda_min_Q']:.4g} <= 0 (eq. 25)"
        return f"alpha = {ub['alpha']:.4g}, beta = {ub['beta']:.4g}"

    return {"rows": rows, "shipped": bound(design.ultimate.get("fmu")),
            "certified": bound(design.ultimate.get("fmu_Krc_with_its_lmi_P"))}


def start_peak_table(beyond: dict[str, Any]) -> dict[str, Any] | None:
    """The t = 0 peak of u with the reference model started at 0 and at the plant's state
    (``x_m_init``), from the ``start`` group of the study (None: not run).
    """
    start = beyond.get("start") or {}
    if not start:
        return None
    rows = []
    for mode, by_init in start["runs"].items():
        for init, m in by_init.items():
            what = {"0": "0: x_m(0) = 0 (the paper's)", "1": "1: x_m(0) = x(0)"}[init]
            rows.append([mode, what] + ([f"{m['max_u_first_s'] * DEG:.2f}",
                                         f"{m['max_u_after_1s'] * DEG:.2f}"] if m else
                                        [{"text": "failed (not evaluated)", "cls": "na"}, ""]))
    return {"rows": rows, "alpha0": f"{start['alpha0']:g}", "q0": f"{start['q0']:g}",
            "scenario": start["scenario"]}


#: The columns of the L1 filter's trade-off table.
L1_SWEEP_HEAD = ["l1_omega [rad/s]", "rms track, Lambda 0.5 [deg]", "max |u|, Lambda 0.5 [deg]",
                 "TV(u) with noise [deg]", "rms u with noise [deg]",
                 "delay margin, sampled loop [ms]", "L1 condition ||G||_L1 L"]


#: L1's predicted delay margin [s] and L1 condition at a filter bandwidth [rad/s].
L1Prediction = Callable[[float], tuple[float, float]]


def l1_predicted(design: Design, omega: float) -> tuple[float, float]:
    """L1's predicted delay margin [s] at ``omega`` (its sampled loop at 1 ms, the smallest
    over the design's Lambda range: :func:`racfmu.design.frozen_loop.l1_delay_margin`) and the
    L1 condition's value there (:func:`racfmu.design.l1.l1_condition`).
    """
    from racfmu.design import l1 as l1_design
    from racfmu.design.frozen_loop import l1_config, l1_delay_margin

    cfg = l1_config(design.fmu, omega)
    lams = design.Lambda_range
    cond = l1_design.l1_condition(np.array(cfg.Am), np.array(cfg.B), omega,
                                  design.l1["lipschitz"], lams).value
    return min(l1_delay_margin(cfg, lam) for lam in lams), cond


def l1_section(metrics: dict[str, Any], design: Design,
               predicted: L1Prediction | None = None) -> dict[str, Any] | None:
    """L1 beside the paper's controllers: its trade-off table over l1_omega (tracking at
    Lambda 0.5, u under sensor noise, the predicted delay margin and the L1 condition) and
    a reading made from the numbers (where L1 is better and where it is not). None when
    L1 did not fly.
    """
    beyond = metrics["beyond"]
    paper = {sid: m for sid, m in metrics.items() if sid != "beyond"}
    if not any("l1" in m for m in paper.values()):
        return None
    notes: list[str] = []
    names = {"mrac": "MRAC", "robust": "robust MRAC", "crm": "CRM"}
    better, worse = [], []
    for sid, by_mode in paper.items():
        l1 = by_mode.get("l1")
        if not l1:
            continue
        others = {m: v for m, v in by_mode.items() if m != "l1" and v}
        for m, v in others.items():
            (better if l1["rms_tracking"] < v["rms_tracking"] else worse).append(
                f"{names.get(m, m)} in {sid}")
        best = min(others, key=lambda m: others[m]["rms_tracking"]) if others else None
        if best:
            notes.append(f"{sid}: rms track L1 {l1['rms_tracking'] * DEG:.4f} deg, best of the "
                         f"others {names.get(best, best)} {others[best]['rms_tracking'] * DEG:.4f}"
                         f" deg; max |u| L1 {l1['max_u'] * DEG:.2f} deg, TV(u) "
                         f"{l1['tv_u'] * DEG:.0f} deg against "
                         f"{others[best]['tv_u'] * DEG:.0f}")
    notes.append("L1 tracks its reference model better than " + (", ".join(better) or "none")
                 + "; worse than " + (", ".join(worse) or "none"))
    for cond, by_var in beyond.get("robustness", {}).items():
        l1, mrac = by_var.get("L1"), by_var.get("MRAC")
        if not (l1 and mrac):
            continue
        if l1.get("diverged_at") is not None:
            notes.append(f"{cond}: L1 {diverged_text(l1)}")
            continue
        key = "after_failure" if l1.get("after_failure") and mrac.get("after_failure") else None
        a, b = (l1[key], mrac[key]) if key else (l1, mrac)
        notes.append(f"{cond}: rms track{' after the failure' if key else ''} L1 "
                     f"{a['rms_tracking'] * DEG:.4f} vs MRAC {b['rms_tracking'] * DEG:.4f} deg; "
                     f"TV(u) L1 {l1['tv_u'] * DEG:.0f} vs MRAC {mrac['tv_u'] * DEG:.0f} deg; "
                     f"rms |theta - r| L1 {l1['rms_command_error'] * DEG:.3f} vs MRAC "
                     f"{mrac['rms_command_error'] * DEG:.3f} deg")
    sweep = beyond.get("l1_sweep", {})
    rows, trade = [], []
    for w in sorted({float(k) for d in sweep.values() for k in d}):
        tr, nz = sweep.get("tracking", {}).get(f"{w:g}"), sweep.get("noise", {}).get(f"{w:g}")
        delay, cond = (predicted or partial(l1_predicted, design))(w)
        cell = (lambda m, k, f=DEG, fmt=".4f": "failed" if m is None else  # noqa: E731
                f"{m[k] * f:{fmt}}")
        rows.append([f"{w:g}", cell(tr, "rms_tracking"), cell(tr, "max_u", fmt=".2f"),
                     cell(nz, "tv_u", fmt=".0f"), cell(nz, "rms_u", fmt=".3f"),
                     f"{delay * 1e3:.0f}", f"{cond:.3f}"])
        if tr and nz:
            trade.append((w, tr["rms_tracking"], nz["tv_u"], delay))
    if len(trade) >= 2:
        (w0, t0, n0, d0), (w1, t1, n1, d1) = trade[0], trade[-1]
        notes.append(f"the filter sets the trade-off: from l1_omega {w0:g} to {w1:g} rad/s the "
                     f"rms track at Lambda 0.5 goes from {t0 * DEG:.4f} to {t1 * DEG:.4f} deg, "
                     f"TV(u) with sensor noise from {n0 * DEG:.0f} to {n1 * DEG:.0f} deg and the "
                     f"predicted delay margin from {d0 * 1e3:.0f} to {d1 * 1e3:.0f} ms")
    return {"rows": rows, "head": L1_SWEEP_HEAD, "notes": notes,
            "omega": design.fmu.l1_omega, "min_bandwidth": design.l1["min_bandwidth"]}


def write_report(out: Path, results: dict[str, JobResult], design: Design,
                 info: dict[str, Any], predicted: L1Prediction | None = None
                 ) -> tuple[Path, dict[str, Any], list[Claim]]:
    """Write figures, metrics.json and index.html into ``out`` (``predicted``: as for
    :func:`write_html`).
    """
    out.mkdir(parents=True, exist_ok=True)
    metrics = collect_metrics(results)
    paper = {k: v for k, v in metrics.items() if k != "beyond"}
    (out / "metrics.json").write_text(json.dumps(paper, indent=2))
    (out / "beyond.json").write_text(json.dumps(metrics["beyond"], indent=2))
    figs = paper_figures(results, out)
    extra = []
    if metrics["beyond"]["hf_cutoff"]:
        extra.append((spectrum_figure(results, out, info["disturbance_omegas"]),
                      "power spectrum of u, MRAC, robust MRAC, CRM and L1, in the paper's "
                      "scenarios"))
    if metrics["beyond"]["rho_sweep"]:
        extra.append((sensitivity_figure(metrics["beyond"], out),
                      "rms |e| and hf_fraction against rho, MRAC and robust, Lambda 0.8 and 0.5"))
    if metrics["beyond"]["synthesized_krc"]:
        extra.append((synthesized_figure(results, out),
                      "control signal with the paper's and our K_rc in the three scenarios"))
    if any(r.job.group == "robustness" and r.signals is not None for r in results.values()):
        extra.append((robustness_figure(results, out),
                      "beyond the paper: the failure scenario, theta and u for each variant"))
    rta_fig = rta_figure(results, out)
    if rta_fig:
        extra.append((rta_fig, "beyond the paper: run-time assurance, robust MRAC with a 20 ms "
                      "transport delay, the monitor off, on and on and latched"))
    me = info.get("me_plant")
    if me:
        from racfmu.study.plant_interfaces import figure

        worst = me["max_difference"]
        extra.append((figure(me, out / "me_vs_cs.png").name,
                      f"beyond the paper: the native plant as Model Exchange (fmpy's CVode, "
                      f"rtol {me['rtol']:g}) against co-simulation (RK4), the shipped input "
                      f"held over each sample, {me['t_end']:g} s: largest difference "
                      + ", ".join(f"{k} {v * 180 / math.pi:.2g}" for k, v in worst.items())
                      + " deg (deg/s for q)"))
    claims = judge_claims(metrics, design)
    return write_html(out, metrics, claims, design, figs, extra, info, predicted), metrics, \
        claims

