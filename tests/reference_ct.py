"""Independent continuous-time closed loop, written from the paper's equations.

Does not import racfmu's runtime: eq. 1/32 plant, eq. 2 integrator, eq. 5 reference
model, eq. 6-11 control law and eq. 10 adaptive laws, as one ODE for scipy's solve_ivp,
integrated piecewise between the square-wave switches (r is discontinuous at 30 s).
"""

from __future__ import annotations

import numpy as np
from scipy.integrate import solve_ivp

AP = np.array([[-0.7018, 0, 0.9761], [0, 0, 1], [-2.6923, 0, -0.7322]])
BP = np.array([-0.0573, 0, -3.5352])
KX = np.array([-0.7406, 1.1521, 0.7718, -0.5157])
KRC = np.array([17.9856, 251.507, 56.988, -181.7316])
THETA_P = np.array([0.1, 0.2])
R_AMP = np.deg2rad(5.0)


#: Controller modes as the FMU numbers them (docs/design.md section 3).
BASELINE, MRAC, ROBUST, CRM = 0, 1, 2, 3


def closed_loop(Lam: float, rho: float, robust: bool, mode: int | None = None,
                crm_gain: float = 0.0):
    """Right-hand side of the closed loop; ``mode`` (if given) overrides ``robust``:
    baseline u = Kx x (eq. 7) without adaptation, MRAC eq. 6-10, robust MRAC adds
    Krc e (eq. 11), CRM feeds l (x - xm) into the reference model."""
    if mode is None:
        mode = ROBUST if robust else MRAC
    A = np.zeros((4, 4))
    A[:3, :3] = AP
    A[3, 1] = -1.0
    B = np.r_[BP, 0.0]
    Am = A + np.outer(B, KX)
    # P: Am^T P + P Am = -I (scipy, independent of the runtime's numpy solver)
    from scipy.linalg import solve_continuous_lyapunov

    P = solve_continuous_lyapunov(Am.T, -np.eye(4))
    PB = P @ B

    def rhs(t, z, r):
        xp, xe, xm, lam, th = z[:3], z[3], z[4:8], z[8:12], z[12:14]
        x = np.r_[xp, xe]
        e = x - xm
        phi = np.array([xp[0] ** 2, xp[0] ** 3])
        u = KX @ x
        if mode != BASELINE:
            u = u + lam @ x + th @ phi
        if mode == ROBUST:
            u = u + KRC @ e
        d = np.array([0.02 * np.cos(10 * t), 0.01 * np.sin(5 * t), 0.05])
        dxp = AP @ xp + BP * (Lam * u + THETA_P @ phi) + d
        dxe = r - xp[1]
        dxm = Am @ xm + np.r_[0, 0, 0, r]
        if mode == CRM:
            dxm = dxm + crm_gain * e
        s = e @ PB
        if mode == BASELINE:
            return np.r_[dxp, dxe, dxm, np.zeros(6)]
        return np.r_[dxp, dxe, dxm, -rho * x * s, -rho * phi * s]

    return rhs


#: Solutions already computed in this process (they do not depend on racfmu, so make
#: mutation's forked test runs reuse those of its first run).
_CACHE: dict[tuple, np.ndarray] = {}


def solve(Lam: float, rho: float, robust: bool, t_eval: np.ndarray, rtol: float = 1e-10,
          mode: int | None = None, crm_gain: float = 0.0):
    """The full state [x_p, x_e, x_m, lambda, theta] on ``t_eval`` (square wave 5 deg,
    half period 30 s)."""
    t_eval = np.asarray(t_eval, dtype=float)
    key = (Lam, rho, robust, t_eval.tobytes(), rtol, mode, crm_gain)
    if key not in _CACHE:
        _CACHE[key] = _solve(Lam, rho, robust, t_eval, rtol, mode, crm_gain)
    return _CACHE[key].copy()


def _solve(Lam: float, rho: float, robust: bool, t_eval: np.ndarray, rtol: float,
           mode: int | None, crm_gain: float) -> np.ndarray:
    rhs = closed_loop(Lam, rho, robust, mode, crm_gain)
    z = np.zeros(14)
    out = np.zeros((t_eval.size, 14))
    T = t_eval[-1]
    edges = np.arange(0.0, T + 30.0, 30.0)
    for i, (a, b) in enumerate(zip(edges[:-1], edges[1:], strict=True)):
        b = min(b, T)
        r = R_AMP if i % 2 == 0 else -R_AMP
        mask = (t_eval >= a - 1e-12) & (t_eval <= b + 1e-12)
        sol = solve_ivp(rhs, (a, b), z, method="DOP853", rtol=rtol, atol=1e-12,
                        t_eval=t_eval[mask], args=(r,))
        out[mask] = sol.y.T
        z = sol.y[:, -1] if sol.t[-1] == b else solve_ivp(
            rhs, (a, b), z, method="DOP853", rtol=rtol, atol=1e-12, args=(r,)).y[:, -1]
        if b >= T:
            break
    return out
