"""The design in words: what ``racfmu design`` prints."""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from racfmu.design.document import Design


def _fmt_vec(v: Sequence[float], fmt: str = "{:10.4f}") -> str:
    """A vector on one line, each entry in ``fmt``."""
    return "[" + ", ".join(fmt.format(x) for x in v) + "]"


def summary_text(d: Design) -> str:
    """The design as ``racfmu design`` prints it: K_x (eq. 7), eig(A_m), the robust gain K_rc
    with gamma (eq. 20) and ||T_we||inf (eq. 15), Theorem 1 as printed (eq. 21), the
    ultimate bounds (eq. 25-31), what the controller FMU starts from, and L1.
    """
    t1, cert, pc = d.theorem1, d.certificate, d.paper_certificate
    lines = [
        f"racfmu design: {d.model}",
        f"  Kx ({d.Kx_source:>5})      {_fmt_vec(d.Kx)}   (eq. 7)",
        "  eig(A_m)          "
        + ", ".join(f"{re:.4f}{im:+.4f}j" for re, im in d.am_eigenvalues),
        f"  Lambda range      {list(d.Lambda_range)}",
        "",
        "  robust gain K_rc (well-posed H-inf synthesis, z = [e; w_u u_rc], pole disk):",
        f"    ours            {_fmt_vec(d.synthesis.Krc)}",
        f"    gamma (eq. 20)  {d.gamma_we:.6f}   LMI bound on ||T_we||inf over Lambda range",
        f"    ||T_we||inf     {cert.hinf_norm:.6f}   Hamiltonian bisection "
        f"(sweep {cert.hinf_norm_sweep:.6f}), worst Lambda {cert.worst_Lambda:.3g}",
        f"    fastest pole    {cert.fastest_pole:.1f} rad/s",
        f"    paper           {_fmt_vec(d.paper_Krc)}",
        f"    gamma (eq. 20)  {d.paper_gamma:.6f}",
        f"    ||T_we||inf     {pc.hinf_norm:.6f}, fastest pole {pc.fastest_pole:.1f} rad/s",
        f"    eq. 19 with the adaptive-law P: {d.paper_eq19_gamma}",
        "",
        "  Theorem 1 as printed (eq. 21, minimize nu^-1):",
        f"    K_rc = {_fmt_vec(t1.Krc, '{:.2e}')}, nu = {t1.nu:.6f}, "
        f"gamma^-2 = nu - eps sigma^2 = {t1.gamma_inv_sq:.6f}"
        + ("  -> degenerate: K_rc = 0 and no gamma" if d.theorem1_degenerate else ""),
    ]
    for name, ub in d.ultimate.items():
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
    f = d.fmu
    lines += [
        "",
        "  the controller FMU (racfmu build) starts from:",
        f"    Kx ({f.Kx_source}), K_rc ({f.Krc_source}) {_fmt_vec(f.Krc)}, "
        f"Theta(x) ({f.regressor_source}, {len(f.regressor)} functions),",
        f"    P ({f.P_source}" + (f", q_P = {f.q_P:g}" if f.P_source == "lyapunov"
                                 else "") + "); the ultimate bound 'fmu' above is for these",
    ]
    fu, alt = d.ultimate["fmu"], d.ultimate.get("fmu_Krc_with_its_lmi_P")
    if fu["valid"]:
        lines.append(f"  the shipped pair is certified (eq. 25-31): alpha = {fu['alpha']:.4f}, "
                     f"beta = {fu['beta']:.4f}")
    else:
        lines.append(f"  the shipped pair is NOT certified: lambda_min(Q) = "
                     f"{fu['lambda_min_Q']:.4f} <= 0 with its P (eq. 25)"
                     + (f"; adaptive_law.P = 'krc_lmi' in design.toml certifies it: alpha = "
                        f"{alt['alpha']:.4f}, beta = {alt['beta']:.4f}" if alt and alt["valid"]
                        else "; no common P of eq. 20's LMI certifies it either"))
    l1 = d.l1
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
    rta = d.rta
    if rta:
        ck = rta["check"]

        def worst(kind: str) -> str:
            w = ck[kind]
            return (f"max V/c_max {w['V']:.4f}, |alpha| {w['alpha']:.3f}, |theta - r| "
                    f"{w['theta - r']:.3f}, |u| {w['u']:.3f} of their bounds")

        lim = ", ".join(f"|{k}| <= {math.degrees(v):g} deg" for k, v in rta["limits"].items())
        P_rows = ["      " + _fmt_vec(row, "{:9.4f}") for row in rta["P_s"]]
        lines += [
            "",
            "  run-time assurance (the baseline's safe set, V = (x - x*(r))^T P_s (x - x*(r))):",
            f"    P_s (common Lyapunov matrix of mode 0, Lambda in {list(d.Lambda_range)}, "
            f"decay {rta['decay']:g}/s, LMI margin {rta['lmi_margin']:.2e}):",
            *P_rows,
            f"    c_max = {rta['c_max']:.6f}: the ellipsoid inside {lim} (commands up to "
            f"{math.degrees(rta['r_max']):g} deg)",
            f"    levels: to the baseline above V_trip = {rta['V_trip']:.6f}, back below "
            f"V_back = {rta['V_back']:.6f}",
            f"    check, {ck['points']} boundary points x 2 Lambda, {ck['time']:g} s at "
            f"{ck['step'] * 1e3:g} ms: " + ("holds" if ck["holds"] else "FAILS"),
            f"      linear (the guarantee): {worst('linear')}",
            f"      with the plant's theta_p (not covered): {worst('nonlinear')}",
        ]
    lines.append(f"  design time {d.timings['total'] * 1e3:.0f} ms")
    return "\n".join(lines)


def design_command(model_dir: str | None = None, *, solver: str | None = None,
                   force: bool = False, as_json: bool = False,
                   say: Callable[[str], None] | None = None) -> str:
    """``racfmu design``: the design of a model folder (default the shipped one), as text
    (:func:`summary_text`) or as the JSON document (:meth:`Design.to_json`). The design kept
    in the build's product folder for the same inputs is reused (``force``: computed
    again); ``say`` is told which.
    """
    import json

    from racfmu.design.pipeline import designed
    from racfmu.files import product_folder
    from racfmu.model import load_model
    from racfmu.products import Products

    products = Products(product_folder(), force=force, say=say)
    design = designed(load_model(model_dir), solver, products)
    return json.dumps(design.to_json(), indent=2) if as_json else summary_text(design)
