"""Offline controller design (paper sections 3.1-3.4).

State augmentation (eq. 3-4), LQR-PI baseline (eq. 7), the matrix P of the
adaptive law (eq. 10), Theorem 1 exactly as printed (eq. 16/21) and its
certificate form (eq. 19/20), a well-posed robust H-infinity synthesis of
K_rc, independent certificates of every K_rc, and the ultimate bound of
eq. 27-31.

Conventions: m = 1 (one elevator), so K_x and K_rc are stored as 1-D arrays
of length n = 4 with u_bl = K_x . x (eq. 7) and u_rc = K_rc . e (eq. 11).
cvxpy is imported here only; the FMU runtime never imports this module.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import scipy.linalg as sla

from racfmu.design.norms import hinf_norm, hinf_norm_sweep
from racfmu.errors import DesignInfeasible, UncontrollableError
from racfmu.model import Model, PlantData, controller_regressor
from racfmu.runtime.linear import (  # noqa: F401  (part of the design API)
    Augmented,
    augment,
    closed_loop_matrix,
    is_hurwitz,
    lyapunov_solve,
    reference_matrix,
)

logger = logging.getLogger(__name__)


# --------------------------------------------------------------------------- eq. 3-4
def check_controllable(A: np.ndarray, B: np.ndarray, what: str = "(A, B)") -> None:
    """Raise :class:`UncontrollableError` if (A, B) is not controllable.

    Uses the rank of the controllability matrix with a tolerance relative to
    its largest singular value.
    """
    n = A.shape[0]
    blocks = [B]
    for _ in range(n - 1):
        blocks.append(A @ blocks[-1])
    ctrb = np.hstack(blocks)
    s = np.linalg.svd(ctrb, compute_uv=False)
    rank = int(np.sum(s > 1e-10 * max(1.0, s[0])))
    if rank < n:
        raise UncontrollableError(
            f"{what} is not controllable: controllability matrix has rank {rank}, expected {n}"
        )


# --------------------------------------------------------------------------- eq. 5, 7
def lqr_gain(A: np.ndarray, B: np.ndarray, Q: np.ndarray, R: float) -> np.ndarray:
    r"""Baseline gain K_x by LQR (eq. 7), in the paper's sign convention.

    Minimizes :math:`\int x^T Q x + R u^2 dt` for :math:`\dot x = A x + B u`;
    with S the stabilizing solution of the Riccati equation,
    :math:`u = -R^{-1} B^T S x = K_x^T x`, so :math:`K_x = -R^{-1} S B`.

    Parameters
    ----------
    A : ndarray, shape (n, n)
    B : ndarray, shape (n, 1)
    Q : ndarray, shape (n, n) or (n,)
        State weight (a vector is a diagonal).
    R : float
        Control weight, > 0.

    Returns
    -------
    ndarray, shape (n,)
        K_x with A_m = A + B K_x^T Hurwitz.

    Examples
    --------
    Scalar closed form: S = (a + sqrt(a^2 + q b^2 / r)) r / b^2, K = -b S / r.

    >>> k = lqr_gain(np.array([[1.0]]), np.array([[1.0]]), np.array([1.0]), 1.0)
    >>> round(float(k[0]), 9) == round(-(1 + 2**0.5), 9)
    True
    """
    check_controllable(A, B)
    Qm = np.diag(Q) if np.ndim(Q) == 1 else np.asarray(Q, float)
    S = sla.solve_continuous_are(A, B, Qm, np.array([[R]]))
    return -(S @ B).ravel() / R


def lyapunov_P(Am: np.ndarray, q_P: float = 1.0) -> np.ndarray:
    """P of the adaptive law (eq. 10): A_m^T P + P A_m = -q_P I.

    The runtime's solver (:func:`racfmu.runtime.linear.lyapunov_solve`), so that the P
    a design hands to the FMU is bit for bit the P the FMU computes when ``P_auto`` is true.
    """
    return lyapunov_solve(Am, q_P)


# --------------------------------------------------------------------------- LMI helpers
def _sym(M: Any) -> Any:
    """Symmetric part of a square cvxpy expression (identity on symmetric input)."""
    return 0.5 * (M + M.T)


def _solve(problem: Any, settings: Any, what: str, solver: str | None = None) -> dict[str, Any]:
    """Solve ``problem`` with the configured solver; raise if not optimal."""
    import cvxpy as cp

    name = solver or settings.solver
    if name == "CLARABEL":
        opts = dict(settings.solver_options)
    else:
        tol = min(settings.solver_options.values()) if settings.solver_options else 1e-9
        opts = {"eps_abs": max(tol, 1e-9), "eps_rel": max(tol, 1e-9), "max_iters": 200000}
    t0 = time.perf_counter()
    try:
        problem.solve(solver=getattr(cp, name), **opts)
    except cp.error.SolverError as exc:
        raise DesignInfeasible(f"{what}: solver {name} failed ({exc})") from None
    wall = time.perf_counter() - t0
    if problem.status not in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE):
        raise DesignInfeasible(f"{what}: solver {name} returned status '{problem.status}'")
    stats = problem.solver_stats
    return {
        "solver": name,
        "status": problem.status,
        "solve_time": float(stats.solve_time) if stats.solve_time is not None else wall,
        "wall_time": wall,
        "iterations": stats.num_iters,
    }


# --------------------------------------------------------------------------- Theorem 1
@dataclass(frozen=True)
class Theorem1Result:
    """What Theorem 1 (eq. 16/21) yields when solved as printed.

    Attributes
    ----------
    Krc : ndarray, shape (n,)
        The K_rc variable at the optimum.
    nu : float
        nu of eq. 16 at the optimum (nu^-1 is the minimized (2,2) block).
    gamma_inv_sq : float
        gamma^-2 = nu - eps sigma^2 (eq. 19); negative means no gamma exists.
    gamma : float or None
        gamma, or None when gamma^-2 <= 0.
    P : ndarray, shape (n, n)
    info : dict
        Solver record.
    """

    Krc: np.ndarray
    nu: float
    gamma_inv_sq: float
    gamma: float | None
    P: np.ndarray
    info: dict[str, Any]


def theorem1_as_printed(
    Am: np.ndarray, B: np.ndarray, sigma: float, eps: float, settings: Any,
    solver: str | None = None,
) -> Theorem1Result:
    r"""Solve the LMI of Theorem 1 exactly as printed (eq. 16/21).

    Variables P = P^T > 0, K_rc and :math:`\mu = \nu^{-1}`; minimize
    :math:`\mu` (maximize :math:`\nu`, i.e. minimize gamma through
    :math:`\gamma^{-2} = \nu - \varepsilon \sigma^2`) subject to

    .. math::
        \begin{bmatrix} A_m^T P + P A_m & P B & C_e^T & K_{rc}^T \\
        * & -\mu I & 0 & 0 \\ * & * & -I & 0 \\ * & * & * & -\varepsilon I
        \end{bmatrix} < 0, \quad C_e = I.

    K_rc enters only through the block :math:`\varepsilon^{-1} K_{rc}^T K_{rc}
    \ge 0` of eq. 17, so K_rc = 0 is always the most feasible choice, and the
    optimum is :math:`\nu = 1 / \|(sI - A_m)^{-1} B\|_\infty^2` (bounded real
    lemma). The problem is degenerate (docs/design.md section 6).
    """
    import cvxpy as cp

    n = Am.shape[0]
    I_n = np.eye(n)
    margin = settings.margin
    P = cp.Variable((n, n), symmetric=True, name="P")
    Krc = cp.Variable((1, n), name="K_rc")
    mu = cp.Variable(name="nu_inv")
    lmi = cp.bmat(
        [
            [Am.T @ P + P @ Am, P @ B, I_n, Krc.T],
            [B.T @ P, -mu * np.eye(1), np.zeros((1, n)), np.zeros((1, 1))],
            [I_n, np.zeros((n, 1)), -I_n, np.zeros((n, 1))],
            [Krc, np.zeros((1, 1)), np.zeros((1, n)), -eps * np.eye(1)],
        ]
    )
    size = 2 * n + 2
    problem = cp.Problem(
        cp.Minimize(mu), [P >> margin * I_n, _sym(lmi) << -margin * np.eye(size)]
    )
    info = _solve(problem, settings, "Theorem 1 (eq. 21) as printed", solver)
    nu = 1.0 / float(mu.value)
    g2 = nu - eps * sigma**2
    return Theorem1Result(
        Krc=np.asarray(Krc.value).ravel(),
        nu=nu,
        gamma_inv_sq=g2,
        gamma=(g2**-0.5) if g2 > 0 else None,
        P=np.asarray(P.value),
        info=info,
    )


def eq19_gamma(P: np.ndarray, Acl: np.ndarray, B: np.ndarray) -> float | None:
    r"""Smallest gamma for which eq. 19 holds with the given P (closed form).

    With :math:`M = A_{cl}^T P + P A_{cl} + C_e^T C_e` and :math:`b = P B`,
    :math:`M + \gamma^{-2} b b^T < 0` iff :math:`M < 0` and
    :math:`\gamma^2 > b^T (-M)^{-1} b` (Schur complement).

    Returns
    -------
    float or None
        The infimum of admissible gamma, or None when M is not negative
        definite (no gamma makes eq. 19 hold for this P).
    """
    M = Acl.T @ P + P @ Acl + np.eye(P.shape[0])
    M = 0.5 * (M + M.T)
    if np.max(np.linalg.eigvalsh(M)) >= 0:
        return None
    b = P @ B
    return float(np.sqrt((b.T @ np.linalg.solve(-M, b)).item()))


def eq16_nu_max(P: np.ndarray, Am: np.ndarray, B: np.ndarray, Krc: np.ndarray, eps: float
                ) -> float | None:
    r"""Largest nu for which eq. 16/17 holds with the given P and K_rc.

    :math:`N = A_m^T P + P A_m + I + \varepsilon^{-1} K_{rc}^T K_{rc}` must be
    negative definite; then eq. 17 holds for :math:`\nu < 1 / b^T (-N)^{-1} b`.
    Returns None when N is not negative definite.
    """
    k = Krc.reshape(1, -1)
    N = Am.T @ P + P @ Am + np.eye(P.shape[0]) + (k.T @ k) / eps
    N = 0.5 * (N + N.T)
    if np.max(np.linalg.eigvalsh(N)) >= 0:
        return None
    b = P @ B
    return float(1.0 / (b.T @ np.linalg.solve(-N, b)).item())


def gain_lmi_gamma(
    Am: np.ndarray, B: np.ndarray, Krc: np.ndarray, vertices: tuple[float, ...], settings: Any,
    solver: str | None = None,
) -> tuple[float, np.ndarray, dict[str, Any]]:
    r"""Best LMI bound of eq. 20 for a given K_rc over a Lambda polytope.

    Minimize :math:`\gamma^2` over a common :math:`P > 0` with, at every vertex,

    .. math::
        \begin{bmatrix} A_{cl}^T P + P A_{cl} & P B & I \\ * & -\gamma^2 & 0 \\
        * & * & -I \end{bmatrix} < 0, \quad A_{cl} = A_m + \Lambda B K_{rc}.

    Since the LMI is affine in Lambda for fixed P, the bound holds on the
    whole interval (quadratic stability).

    Returns
    -------
    gamma : float
    P : ndarray, shape (n, n)
    info : dict
    """
    import cvxpy as cp

    n = Am.shape[0]
    I_n = np.eye(n)
    P = cp.Variable((n, n), symmetric=True, name="P")
    g2 = cp.Variable(name="gamma_sq")
    cons = [P >> settings.margin * I_n]
    for lam in vertices:
        Acl = closed_loop_matrix(Am, B, Krc, lam)
        lmi = cp.bmat(
            [
                [Acl.T @ P + P @ Acl, P @ B, I_n],
                [B.T @ P, -g2 * np.eye(1), np.zeros((1, n))],
                [I_n, np.zeros((n, 1)), -I_n],
            ]
        )
        cons.append(_sym(lmi) << -settings.margin * np.eye(2 * n + 1))
    problem = cp.Problem(cp.Minimize(g2), cons)
    info = _solve(problem, settings, "eq. 20 bound for a given K_rc", solver)
    return float(np.sqrt(g2.value)), np.asarray(P.value), info


# --------------------------------------------------------------------------- synthesis
@dataclass(frozen=True)
class Synthesis:
    """Result of the well-posed robust H-infinity synthesis of K_rc.

    Attributes
    ----------
    Krc : ndarray, shape (n,)
        u_rc = K_rc . e (eq. 11).
    gamma : float
        LMI bound on ||T_wz||_inf with z = [e; w_u u_rc], for every Lambda in
        the range; also a bound on ||T_we||_inf.
    P : ndarray, shape (n, n)
        X^-1, the Lyapunov matrix of the certificate.
    info : dict
        Solver record.
    """

    Krc: np.ndarray
    gamma: float
    P: np.ndarray
    info: dict[str, Any]


def synthesize_krc(
    Am: np.ndarray, B: np.ndarray, settings: Any, solver: str | None = None
) -> Synthesis:
    r"""Robust state-feedback H-infinity synthesis of K_rc (well-posed Theorem 1).

    Error system of eq. 15, :math:`\dot e = (A_m + \Lambda B K_{rc}) e + B w`,
    performance output :math:`z = [e; w_u u_{rc}]`, Lambda in
    [Lambda_min, Lambda_max]. In the variables :math:`X = P^{-1}`,
    :math:`Y = K_{rc} X`, minimize gamma subject to, at each vertex,

    .. math::
        \begin{bmatrix} \mathrm{He}(A_m X + \Lambda B Y) & B & (C_z X + D_z Y)^T \\
        * & -\gamma I & 0 \\ * & * & -\gamma I \end{bmatrix} < 0,
        \quad C_z = \begin{bmatrix} I \\ 0 \end{bmatrix},
        D_z = \begin{bmatrix} 0 \\ w_u \end{bmatrix},

    and the pole-disk constraint
    :math:`\begin{bmatrix} -r X & A X + \Lambda B Y \\ * & -r X\end{bmatrix} < 0`
    (all closed-loop poles in :math:`|s| < r`, r = ``max_pole_radius``) so that
    the compensator stays compatible with the co-simulation step. Strictness:
    every LMI is :math:`\preceq -\text{margin}\, I` and :math:`X \succeq
    \text{margin}\, I`.

    Raises
    ------
    DesignInfeasible
        If the solver does not return an optimal solution.
    """
    import cvxpy as cp

    n = Am.shape[0]
    I_n = np.eye(n)
    lo, hi = settings.Lambda_range
    vertices = (lo,) if lo == hi else (lo, hi)
    r = settings.max_pole_radius
    eps = settings.margin
    X = cp.Variable((n, n), symmetric=True, name="X")
    Y = cp.Variable((1, n), name="Y")
    gamma = cp.Variable(name="gamma")
    Z = cp.vstack([X, settings.w_u * Y])  # C_z X + D_z Y, shape (n + 1, n)
    cons = [X >> eps * I_n]
    for lam in vertices:
        AX = Am @ X + lam * B @ Y
        lmi = cp.bmat(
            [
                [AX + AX.T, B, Z.T],
                [B.T, -gamma * np.eye(1), np.zeros((1, n + 1))],
                [Z, np.zeros((n + 1, 1)), -gamma * np.eye(n + 1)],
            ]
        )
        cons.append(_sym(lmi) << -eps * np.eye(2 * n + 2))
        disk = cp.bmat([[-r * X, AX], [AX.T, -r * X]])
        cons.append(_sym(disk) << -eps * np.eye(2 * n))
    problem = cp.Problem(cp.Minimize(gamma), cons)
    info = _solve(problem, settings, "robust H-inf synthesis of K_rc", solver)
    Xv = np.asarray(X.value)
    Xv = 0.5 * (Xv + Xv.T)
    Krc = np.linalg.solve(Xv, np.asarray(Y.value).ravel())  # K = Y X^-1, X symmetric
    return Synthesis(Krc=Krc, gamma=float(gamma.value), P=np.linalg.inv(Xv), info=info)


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


# --------------------------------------------------------------------------- whole design
@dataclass(frozen=True)
class Design:
    """Everything the offline design produces (serializable with :meth:`to_dict`)."""

    model: str
    Kx: np.ndarray
    Kx_source: str
    Am: np.ndarray
    P: np.ndarray
    P_source: str
    synthesis: Synthesis
    certificate: GainCertificate
    paper_Krc: np.ndarray
    paper_certificate: GainCertificate
    gamma_we: float
    paper_gamma: float
    paper_eq19_gamma: dict[str, float | None]
    theorem1: Theorem1Result
    theorem1_certificate: dict[str, Any]
    ultimate: dict[str, Any]
    Lambda_range: tuple[float, float]
    w_u: float
    max_pole_radius: float
    fmu: dict[str, Any] = field(default_factory=dict)
    timings: dict[str, float] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        """The design as JSON-ready nested lists and numbers."""

        def cert(c: GainCertificate) -> dict[str, Any]:
            return {
                "hinf_norm": c.hinf_norm, "hinf_norm_sweep": c.hinf_norm_sweep,
                "worst_Lambda": c.worst_Lambda, "omega_peak": c.omega_peak,
                "stable": c.stable, "fastest_pole": c.fastest_pole,
                "closed_loop_eigenvalues": c.eigenvalues,
            }

        am_eig = np.linalg.eigvals(self.Am)
        am_eig = am_eig[np.lexsort((am_eig.imag, am_eig.real))]
        t1 = self.theorem1
        return {
            "model": self.model,
            "Kx": self.Kx.tolist(),
            "Kx_source": self.Kx_source,
            "Am_eigenvalues": [[float(z.real), float(z.imag)] for z in am_eig],
            "P": self.P.tolist(),
            "P_source": self.P_source,
            "Krc": self.synthesis.Krc.tolist(),
            "gamma": self.gamma_we,
            "hinf_norm": self.certificate.hinf_norm,
            "Lambda_range": list(self.Lambda_range),
            "certificate": cert(self.certificate),
            "synthesis": {
                "gamma_wz": self.synthesis.gamma,
                "w_u": self.w_u,
                "max_pole_radius": self.max_pole_radius,
                "P": self.synthesis.P.tolist(),
                "solver": self.synthesis.info,
            },
            "paper": {
                "Krc": self.paper_Krc.tolist(),
                "gamma": self.paper_gamma,
                "hinf_norm": self.paper_certificate.hinf_norm,
                "certificate": cert(self.paper_certificate),
                "eq19_gamma_with_adaptive_law_P": self.paper_eq19_gamma,
                "theorem1_certificate": self.theorem1_certificate,
                "theorem1_as_printed": {
                    "Krc": t1.Krc.tolist(),
                    "Krc_norm": float(np.linalg.norm(t1.Krc)),
                    "nu": t1.nu,
                    "gamma_inv_sq": t1.gamma_inv_sq,
                    "gamma": t1.gamma,
                    "degenerate": bool(np.linalg.norm(t1.Krc) < 1e-4 and t1.gamma is None),
                    "solver": t1.info,
                },
            },
            "ultimate_bound": self.ultimate,
            "fmu": self.fmu,
            "timings": self.timings,
        }


def baseline_gain(aug: Augmented, model: Model) -> np.ndarray:
    """K_x from the design settings: the paper's, or LQR on (A, B) (eq. 7)."""
    s = model.design
    check_controllable(aug.A, aug.B, "augmented pair (A, B) of eq. 4")
    if s.baseline_source == "lqr":
        return lqr_gain(aug.A, aug.B, s.Q, s.R)
    return s.Kx_paper.copy()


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


def fmu_parameters(plant: PlantData, Kx: np.ndarray, Krc: np.ndarray, P: np.ndarray,
                   settings: Any, regressor: tuple[tuple, ...] | None = None
                   ) -> dict[str, Any]:
    """What the controller FMU starts from (``racfmu build --design``): the nominal plant
    A_p, B_p, C_p (eq. 33), K_x (eq. 7), K_rc (eq. 11), P (eq. 10, with ``P_auto`` false)
    and where each came from. JSON-ready; read back by :func:`racfmu.fmi.build.read_design`.
    """
    return {
        "Ap": plant.Ap.tolist(), "Bp": plant.Bp.tolist(), "Cp": plant.Cp.tolist(),
        "Kx": [float(v) for v in Kx], "Kx_source": settings.baseline_source,
        "Krc": [float(v) for v in Krc], "Krc_source": settings.fmu_Krc,
        "P": np.asarray(P).tolist(), "P_source": settings.P_source, "q_P": settings.q_P,
        "regressor": [list(b) for b in (plant.regressor if regressor is None else regressor)],
        "regressor_source": getattr(settings, "regressor", "paper"),
    }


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
    paper_gamma, _, _ = gain_lmi_gamma(Am, aug.B, s.Krc_paper, vertices, s, solver)
    timings["gain_lmi_bounds"] = time.perf_counter() - t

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
    Krc_fmu = s.Krc_paper if s.fmu_Krc == "paper" else syn.Krc
    fmu = {"model_dir": str(model.path),
           **fmu_parameters(p, Kx, Krc_fmu, P, s, controller_regressor(model))}
    ultimate["fmu"] = ultimate_bound(P, Am, aug.B, Krc_fmu, **ub_args)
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
    )
