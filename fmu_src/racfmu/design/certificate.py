"""Independent certificates of a K_rc (frequency-domain norms over the Lambda range), the
ultimate bound of eq. 27-31 and the bounds of the parameter errors it needs.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from racfmu.design.norms import hinf_norm, hinf_norm_sweep
from racfmu.model import PlantData
from racfmu.runtime.linear import closed_loop_matrix


# --------------------------------------------------------------------------- certificates
@dataclass(frozen=True)
class GainCertificate:
    """Independent check of a robust gain over a Lambda grid (eq. 15).

    Attributes
    ----------
    hinf_norm : float
        max over the grid of ||(sI - A_m - Lambda B K_rc)^-1 B||_inf (C_e = I),
        by Hamiltonian bisection.
    hinf_norm_sweep : float
        The same maximum by a refined frequency sweep (second method).
    worst_Lambda : float
        Lambda at which the maximum occurs.
    omega_peak : float
        Frequency of the peak [rad/s].
    eigenvalues : dict
        Closed-loop eigenvalues at the two ends of the range.
    stable : bool
        True if the closed loop is Hurwitz at every grid point.
    fastest_pole : float
        Largest |eigenvalue| over the grid [rad/s].
    """

    hinf_norm: float
    hinf_norm_sweep: float
    worst_Lambda: float
    omega_peak: float
    eigenvalues: dict[str, list[list[float]]]
    stable: bool
    fastest_pole: float


def certify_gain(
    Am: np.ndarray, B: np.ndarray, Krc: np.ndarray, Lambda_range: tuple[float, float],
    n_grid: int = 11,
) -> GainCertificate:
    """Measure the H-infinity norm of eq. 15 for a given K_rc, without the LMI.

    Parameters
    ----------
    Am : ndarray, shape (n, n)
    B : ndarray, shape (n, 1)
    Krc : ndarray, shape (n,)
    Lambda_range : (float, float)
    n_grid : int
        Number of Lambda values (linearly spaced, ends included).
    """
    n = Am.shape[0]
    best = (-1.0, float("nan"), float("nan"))
    sweep_best = -1.0
    stable = True
    fastest = 0.0
    for lam in np.linspace(Lambda_range[0], Lambda_range[1], n_grid):
        Acl = closed_loop_matrix(Am, B, Krc, lam)
        eig = np.linalg.eigvals(Acl)
        fastest = max(fastest, float(np.max(np.abs(eig))))
        stable &= bool(np.all(eig.real < 0))
        norm, w = hinf_norm(Acl, B, np.eye(n))
        if norm > best[0]:
            best = (norm, float(lam), w)
        sweep_best = max(sweep_best, hinf_norm_sweep(Acl, B, np.eye(n))[0])
    eigs = {}
    for label, lam in (("Lambda_min", Lambda_range[0]), ("Lambda_max", Lambda_range[1])):
        ev = np.linalg.eigvals(closed_loop_matrix(Am, B, Krc, lam))
        ev = ev[np.lexsort((ev.imag, ev.real))]
        eigs[label] = [[float(z.real), float(z.imag)] for z in ev]
    return GainCertificate(
        hinf_norm=best[0], hinf_norm_sweep=sweep_best, worst_Lambda=best[1], omega_peak=best[2],
        eigenvalues=eigs, stable=stable, fastest_pole=fastest,
    )


# --------------------------------------------------------------------------- eq. 27-31
def ultimate_bound(
    P: np.ndarray, Am: np.ndarray, B: np.ndarray, Krc: np.ndarray,
    Lambda_range: tuple[float, float], d0: float, lambda_tilde_0: float, theta_tilde_0: float,
    sigma: float, rho_lambda: float, rho_theta: float,
) -> dict[str, Any]:
    r"""Ultimate bound of the state error (eq. 25-31).

    :math:`Q = -((A_m + \Lambda B K_{rc})^T P + P (A_m + \Lambda B K_{rc}))`
    (eq. 25), worst case over the ends of the Lambda range;
    :math:`\alpha = 2 \lambda_{max}(P) d_0 / \lambda_{min}(Q)` (eq. 27);
    :math:`c_0 = \sigma \tilde\lambda_0^2 / \rho_\lambda + \sigma \tilde\theta_0^2 / \rho_\theta`;
    :math:`\beta = \sqrt{(\lambda_{max}(P) \alpha^2 + c_0) / \lambda_{min}(P)}` (eq. 31).

    Returns
    -------
    dict
        ``valid`` (False when Q is not positive definite: the argument of
        eq. 26 does not apply to this P, K_rc pair), ``lambda_min_Q``,
        ``alpha``, ``c0``, ``beta`` and the inputs used.
    """
    lam_min_Q = np.inf
    for lam in Lambda_range:
        Acl = closed_loop_matrix(Am, B, Krc, lam)
        Q = -(Acl.T @ P + P @ Acl)
        lam_min_Q = min(lam_min_Q, float(np.min(np.linalg.eigvalsh(0.5 * (Q + Q.T)))))
    ev_P = np.linalg.eigvalsh(P)
    out: dict[str, Any] = {
        "d0": d0, "lambda_tilde_0": lambda_tilde_0, "theta_tilde_0": theta_tilde_0,
        "rho_lambda": rho_lambda, "rho_theta": rho_theta, "sigma": sigma,
        "lambda_min_Q": lam_min_Q, "lambda_max_P": float(ev_P[-1]),
        "lambda_min_P": float(ev_P[0]),
    }
    if lam_min_Q <= 0:
        out.update(valid=False, alpha=None, c0=None, beta=None)
        return out
    alpha = 2.0 * ev_P[-1] * d0 / lam_min_Q
    c0 = sigma * lambda_tilde_0**2 / rho_lambda + sigma * theta_tilde_0**2 / rho_theta
    beta = float(np.sqrt((ev_P[-1] * alpha**2 + c0) / ev_P[0]))
    out.update(valid=True, alpha=float(alpha), c0=float(c0), beta=beta)
    return out



def parameter_error_bounds(plant: PlantData, Kx: np.ndarray, settings: Any) -> tuple[float, float]:
    """Bounds on ||lambda~||, ||theta~|| used in eq. 28-31.

    ``"ideal"``: estimates started at zero, so the error is the ideal
    parameter of eq. 9 at the worst Lambda of the range:
    ||lambda*|| = (1/Lambda_min - 1) ||K_x||, ||theta*|| = ||theta_p|| / Lambda_min.
    """
    if settings.parameter_error_bounds != "ideal":
        lt, tt = settings.parameter_error_bounds
        return float(lt), float(tt)
    lam_min = settings.Lambda_range[0]
    return (
        float((1.0 / lam_min - 1.0) * np.linalg.norm(Kx)),
        float(np.linalg.norm(plant.theta_p) / lam_min),
    )
