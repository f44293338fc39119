"""The whole offline design of a model folder (``racfmu design``): baseline, P, the K_rc
synthesis, Theorem 1 as printed, certificates, the ultimate bound and the FMU block.
"""

from __future__ import annotations

import logging
import time
from typing import Any

import numpy as np

from racfmu.design.certificate import (
    certify_gain,
    parameter_error_bounds,
    ultimate_bound,
)
from racfmu.design.document import Design
from racfmu.design.hinf import (
    eq16_nu_max,
    eq19_gamma,
    gain_lmi_gamma,
    synthesize_krc,
    theorem1_as_printed,
)
from racfmu.design.lqr import baseline_gain, lyapunov_P
from racfmu.model import Model, PlantData, controller_regressor
from racfmu.products import Products
from racfmu.runtime import core
from racfmu.runtime.fmu_design import FmuDesign
from racfmu.runtime.linear import augment, closed_loop_matrix, reference_matrix

logger = logging.getLogger(__name__)


def fmu_parameters(plant: PlantData, Kx: np.ndarray, Krc: np.ndarray, P: np.ndarray,
                   settings: Any, regressor: tuple[tuple, ...] | None = None
                   ) -> dict[str, Any]:
    """What the controller FMU starts from (``racfmu build --design``): the nominal plant
    A_p, B_p, C_p (eq. 33), K_x (eq. 7), K_rc (eq. 11), P (eq. 10, with ``P_auto`` false)
    and where each came from, JSON-ready: the block :class:`racfmu.runtime.fmu_design.FmuDesign`
    is made from, with the step limits and delay margins.
    """
    return {
        "Ap": plant.Ap.tolist(), "Bp": plant.Bp.tolist(), "Cp": plant.Cp.tolist(),
        "Kx": [float(v) for v in Kx], "Kx_source": settings.baseline_source,
        "Krc": [float(v) for v in Krc], "Krc_source": settings.fmu_Krc,
        "P": np.asarray(P).tolist(), "P_source": settings.P_source, "q_P": settings.q_P,
        "regressor": [list(b) for b in (plant.regressor if regressor is None else regressor)],
        "regressor_source": getattr(settings, "regressor", "paper"),
        "l1_omega": core.L1_OMEGA,
        "l1_As": reference_matrix(augment(plant.Ap, plant.Bp, plant.Cp), Kx).tolist(),
    }


def l1_controller(plant: PlantData, Kx: np.ndarray, Krc: np.ndarray) -> core.ControllerConfig:
    """Mode 4 with the design's defaults (l1_omega = core.L1_OMEGA, l1_As = A_m): what the
    step limit and delay margin of L1 are computed for
    (:func:`racfmu.design.frozen_loop.l1_gains`).
    """
    from racfmu.design.frozen_loop import l1_gains

    return l1_gains(plant.Ap, plant.Bp, plant.Cp, Kx, Krc, core.L1_OMEGA)


def l1_filter_condition(Am: np.ndarray, B: np.ndarray, theta_p: np.ndarray,
                        regressor: tuple[tuple[int, int], ...],
                        Lambda_range: tuple[float, float]) -> dict[str, Any]:
    """The L1 filter's condition ||H (1 - C)||_L1 L < 1 (:mod:`racfmu.design.l1`): the
    Lipschitz bound of the matched term, the smallest filter bandwidth that satisfies the
    condition over the Lambda range, and the condition at a few bandwidths.
    """
    from racfmu.design import l1

    L = l1.lipschitz_bound(theta_p, regressor, max(Lambda_range))
    best = l1.min_bandwidth(Am, B, L, Lambda_range)
    at = {f"{w:g}": l1.l1_condition(Am, B, w, L, Lambda_range).value
          for w in (1.0, 10.0, 100.0)}
    return {"lipschitz": L, "alpha_max": l1.ALPHA_MAX,
            "H_L1_norm": l1.l1_norm(Am, np.ravel(B), np.eye(Am.shape[0])),
            "min_bandwidth": None if best is None else best.bandwidth,
            "condition_at_min": None if best is None else best.value,
            "condition_at": at}


def delay_margins(plant: PlantData, Kx: np.ndarray, Krc: np.ndarray,
                  Lambda_range: tuple[float, float]) -> list[float]:
    """The delay margin [s] at the plant input of each controller mode (0 baseline, 1
    MRAC, 2 robust MRAC, 3 CRM with l = 10 rad/s, the study's) for these gains: the smallest
    over the ends of the Lambda range of the frozen loop's phase margin / crossover
    (:func:`racfmu.design.frozen_loop.delay_margin`; inf: no crossover); for 4 (L1) the
    largest whole number of 1 ms steps its sampled loop stays stable with
    (:func:`racfmu.design.frozen_loop.l1_delay_margin`).
    """
    from racfmu.design.frozen_loop import FrozenLoop, delay_margin, l1_delay_margin

    out = []
    for mode in range(4):
        loop = FrozenLoop(np.asarray(plant.Ap, float), np.ravel(np.asarray(plant.Bp, float)),
                          np.ravel(np.asarray(plant.Cp, float)), np.ravel(Kx), np.ravel(Krc),
                          mode, 10.0 if mode == 3 else 0.0)
        out.append(float(min(delay_margin(loop, lam).delay for lam in Lambda_range)))
    l1 = l1_controller(plant, Kx, Krc)
    out.append(float(min(l1_delay_margin(l1, lam) for lam in Lambda_range)))
    return out


def step_limits(plant: PlantData, Kx: np.ndarray, Krc: np.ndarray,
                Lambda_range: tuple[float, float]) -> list[float]:
    """The largest stable communication step [s] of each controller mode (0 baseline, 1
    MRAC, 2 robust MRAC, 3 CRM, 4 L1) for these gains over the Lambda range, as our masters
    couple the loop (:func:`racfmu.design.frozen_loop.max_stable_step`, Gauss-Seidel): what the
    controller FMU warns above (``h_max[mode + 1]``).
    """
    from racfmu.design.frozen_loop import FrozenLoop, max_stable_step

    out = []
    for mode in range(4):
        loop = FrozenLoop(np.asarray(plant.Ap, float), np.ravel(plant.Bp).astype(float),
                          np.ravel(plant.Cp).astype(float), np.ravel(Kx).astype(float),
                          np.ravel(Krc).astype(float), mode, 0.0)
        out.append(float(max_stable_step(loop, tuple(Lambda_range))))
    out.append(float(max_stable_step(l1_controller(plant, Kx, Krc), tuple(Lambda_range))))
    return out


def rta_envelope(plant: PlantData, aug: Any, Kx: np.ndarray, settings: Any,
                 solver: str | None = None) -> dict[str, Any]:
    """Run-time assurance: the baseline loop's safe set over the Lambda range
    (:func:`racfmu.design.envelope.safe_envelope`: P_s by an LMI, c_max in closed form) and
    its check by simulation from the boundary (:func:`racfmu.design.envelope.check_envelope`),
    JSON-ready, with the monitor's levels.
    """
    from racfmu.design import envelope

    env = envelope.safe_envelope(aug, Kx, settings.Lambda_range, settings, solver)
    check = envelope.check_envelope(env, plant, Kx, settings.Lambda_range)
    return {"P_s": env.P_s.tolist(), "c_max": env.c_max, "V_trip": env.V_trip,
            "V_back": env.V_back, "limits": env.limits, "levels": env.levels,
            "decay": env.decay, "lmi_margin": env.lmi_margin,
            "r_max": envelope.R_MAX, "check": check}


def run_design(model: Model, solver: str | None = None) -> Design:
    """Run the whole offline design for a model folder.

    Parameters
    ----------
    model : Model
        Loaded by :func:`racfmu.model.load_model`.
    solver : str, optional
        Override the configured SDP solver ("CLARABEL" or "SCS").

    Returns
    -------
    Design
    """
    s = model.design
    p = model.plant
    timings: dict[str, float] = {}
    t0 = time.perf_counter()
    aug = augment(p.Ap, p.Bp, p.Cp)
    Kx = baseline_gain(aug, model)
    Am = reference_matrix(aug, Kx)
    P = lyapunov_P(Am, s.q_P)
    timings["baseline_and_P"] = time.perf_counter() - t0

    t = time.perf_counter()
    syn = synthesize_krc(Am, aug.B, s, solver)
    timings["synthesis"] = time.perf_counter() - t
    if s.P_source == "lmi":  # P of the adaptive law = the synthesis certificate X^-1
        P = syn.P
    timings["synthesis_solve"] = syn.info["solve_time"]

    t = time.perf_counter()
    t1 = theorem1_as_printed(Am, aug.B, s.sigma, s.eps, s, solver)
    timings["theorem1"] = time.perf_counter() - t

    lo, hi = s.Lambda_range
    vertices = (lo,) if lo == hi else (lo, hi)
    t = time.perf_counter()
    gamma_we, _, _ = gain_lmi_gamma(Am, aug.B, syn.Krc, vertices, s, solver)
    paper_gamma, P_paper_lmi, _ = gain_lmi_gamma(Am, aug.B, s.Krc_paper, vertices, s, solver)
    timings["gain_lmi_bounds"] = time.perf_counter() - t
    Krc_fmu = s.Krc_paper if s.fmu_Krc == "paper" else syn.Krc
    # the common P of eq. 20's LMI for the shipped K_rc: it certifies the shipped pair
    P_fmu_lmi = P_paper_lmi if s.fmu_Krc == "paper" else \
        gain_lmi_gamma(Am, aug.B, syn.Krc, vertices, s, solver)[1]
    if s.P_source == "krc_lmi":
        P = P_fmu_lmi

    t = time.perf_counter()
    cert = certify_gain(Am, aug.B, syn.Krc, s.Lambda_range)
    paper_cert = certify_gain(Am, aug.B, s.Krc_paper, s.Lambda_range)
    timings["certificates"] = time.perf_counter() - t

    eq19 = {
        f"Lambda={lam:g}": eq19_gamma(P, closed_loop_matrix(Am, aug.B, s.Krc_paper, lam), aug.B)
        for lam in vertices
    }
    nu16 = eq16_nu_max(P, Am, aug.B, s.Krc_paper, s.eps)
    t1_cert = {
        "P": "adaptive-law P (Lyapunov)",
        "eq16_holds": nu16 is not None,
        "eq16_nu_max": nu16,
        "eq16_gamma_inv_sq": None if nu16 is None else nu16 - s.eps * s.sigma**2,
    }
    lt0, tt0 = parameter_error_bounds(p, Kx, s)
    ub_args = dict(
        Lambda_range=s.Lambda_range, d0=p.d0, lambda_tilde_0=lt0, theta_tilde_0=tt0,
        sigma=s.sigma, rho_lambda=s.rho_lambda, rho_theta=s.rho_theta,
    )
    ultimate = {
        "synthesized_Krc_with_its_P": ultimate_bound(syn.P, Am, aug.B, syn.Krc, **ub_args),
        "synthesized_Krc_with_adaptive_law_P": ultimate_bound(P, Am, aug.B, syn.Krc, **ub_args),
        "paper_Krc_with_adaptive_law_P": ultimate_bound(P, Am, aug.B, s.Krc_paper, **ub_args),
    }
    block = {"model_dir": str(model.path),
             **fmu_parameters(p, Kx, Krc_fmu, P, s, controller_regressor(model))}
    t_steps = time.perf_counter()
    block["h_max"] = step_limits(p, Kx, Krc_fmu, s.Lambda_range)
    block["h_max_source"] = (f"frozen-loop spectral radius < 1, Gauss-Seidel coupling, Lambda "
                             f"in [{s.Lambda_range[0]:g}, {s.Lambda_range[1]:g}] (racfmu margins)")
    block["delay_margin"] = delay_margins(p, Kx, Krc_fmu, s.Lambda_range)
    timings["step_limits"] = time.perf_counter() - t_steps
    t = time.perf_counter()
    rta = rta_envelope(p, aug, Kx, s, solver)
    block.update(rta_P_s=rta["P_s"], rta_c_max=rta["c_max"], rta_V_trip=rta["V_trip"],
                 rta_V_back=rta["V_back"])
    timings["rta_envelope"] = time.perf_counter() - t
    fmu = FmuDesign.from_json(block, f"design of {p.name}: fmu")
    ultimate["fmu"] = ultimate_bound(P, Am, aug.B, Krc_fmu, **ub_args)
    ultimate["fmu_Krc_with_its_lmi_P"] = ultimate_bound(P_fmu_lmi, Am, aug.B, Krc_fmu, **ub_args)
    t = time.perf_counter()
    l1 = l1_filter_condition(Am, aug.B, p.theta_p, p.regressor, s.Lambda_range)
    timings["l1_condition"] = time.perf_counter() - t
    if s.regressor != "paper" and s.parameter_error_bounds == "ideal":
        # the ideal weights of another basis are not known: say what the bound assumed
        ultimate["fmu"]["assumption"] = (
            "theta_tilde_0 is the paper regressor's ideal ||theta_p|| / Lambda_min; for the "
            f"'{s.regressor}' regressor the ideal weights are unknown, so it is an assumption")
    timings["total"] = time.perf_counter() - t0
    logger.info("design of %s done in %.3f s", p.name, timings["total"])
    return Design(
        model=p.name, Kx=Kx, Kx_source=s.baseline_source, Am=Am, P=P, P_source=s.P_source,
        synthesis=syn,
        certificate=cert, paper_Krc=s.Krc_paper.copy(), paper_certificate=paper_cert,
        gamma_we=gamma_we, paper_gamma=paper_gamma, paper_eq19_gamma=eq19, theorem1=t1,
        theorem1_certificate=t1_cert, ultimate=ultimate, Lambda_range=s.Lambda_range,
        w_u=s.w_u, max_pole_radius=s.max_pole_radius, fmu=fmu, timings=timings,
        certified_P=P_fmu_lmi, l1=l1, rta=rta,
    )


#: The source a design is computed from besides the model's data (the design, the runtime
#: it calls, the model's reader) and the libraries whose numbers it reports.
DESIGN_SOURCES = ("design/*.py", "runtime/*.py", "model.py", "errors.py")
DESIGN_LIBRARIES = ("numpy", "scipy", "cvxpy", "clarabel", "scs")


def design_key(model: Model, solver: str | None = None) -> str:
    """The key of a model's design (:mod:`racfmu.products`): the model's data (plant,
    design settings, folder), the solver asked for, the design's source and the libraries'
    versions; a comment in a TOML file changes nothing, a number does.
    """
    from racfmu.products import digest, library_versions, source_digest

    return digest("design", model, solver, source_digest(DESIGN_SOURCES),
                  library_versions(DESIGN_LIBRARIES))


def designed(model: Model, solver: str | None = None, products: Products | None = None,
             what: str | None = None) -> Design:
    """:func:`run_design`, or the design kept in ``products`` (a
    :class:`racfmu.products.Products`) for the same inputs (:func:`design_key`), checked by
    :meth:`Design.from_json` before it is trusted; ``what`` names it in the products' lines.
    """
    if products is None:
        return run_design(model, solver)
    return products.get("design", design_key(model, solver),
                        lambda: run_design(model, solver), Design.to_json,
                        lambda doc: Design.from_json(doc, "the kept design"),
                        what or f"design of {model.plant.name}")
