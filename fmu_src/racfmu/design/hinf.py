"""The robust compensator's LMIs: Theorem 1 exactly as printed (eq. 16/21), its
certificate form (eq. 19/20) and a well-posed H-infinity synthesis of K_rc.

cvxpy is imported inside the functions only; the FMU runtime never imports this module.
u_rc = K_rc . e (eq. 11), K_rc a 1-D array of length n = 4.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from racfmu.errors import DesignInfeasible
from racfmu.runtime.linear import closed_loop_matrix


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
