"""The paper's closed loop as a user would write it with scipy, for ``make bench``.

One ``solve_ivp`` (LSODA, rtol 1e-9) over 0-120 s of the continuous-time loop: plant eq. 32
with the disturbance of eq. 34, integrator eq. 2, reference model eq. 5, control law
eq. 6-11, adaptive laws eq. 10; the 5 deg square-wave command inside the right-hand side;
outputs on the 1 ms grid. Numbers typed from the paper, nothing from racfmu.

Run alone: ``python tests/bench/scipy_loop.py`` prints its wall time.
"""

from __future__ import annotations

import time

import numpy as np
from scipy.integrate import solve_ivp
from scipy.linalg import solve_continuous_lyapunov

AP = np.array([[-0.7018, 0, 0.9761], [0, 0, 1], [-2.6923, 0, -0.7322]])
BP = np.array([-0.0573, 0, -3.5352])
KX = np.array([-0.7406, 1.1521, 0.7718, -0.5157])
KRC = np.array([17.9856, 251.507, 56.988, -181.7316])
THETA_P = np.array([0.1, 0.2])


def run(Lam: float = 0.8, rho: float = 1.0, stop: float = 120.0, h: float = 1e-3
        ) -> tuple[np.ndarray, np.ndarray]:
    """Robust MRAC (eq. 6-11) on the uncertain plant; returns (t, theta)."""
    A = np.zeros((4, 4))
    A[:3, :3] = AP
    A[3, 1] = -1.0
    B = np.r_[BP, 0.0]
    Am = A + np.outer(B, KX)
    PB = solve_continuous_lyapunov(Am.T, -np.eye(4)) @ B

    def rhs(t: float, z: np.ndarray) -> np.ndarray:
        r = np.deg2rad(5.0) * (1.0 if int(t // 30.0) % 2 == 0 else -1.0)
        xp, xe, xm, lam, th = z[:3], z[3], z[4:8], z[8:12], z[12:14]
        x = np.r_[xp, xe]
        e = x - xm
        phi = np.array([xp[0] ** 2, xp[0] ** 3])
        u = KX @ x + lam @ x + th @ phi + KRC @ e
        d = np.array([0.02 * np.cos(10 * t), 0.01 * np.sin(5 * t), 0.05])
        s = e @ PB
        return np.r_[AP @ xp + BP * (Lam * u + THETA_P @ phi) + d, r - xp[1],
                     Am @ xm + np.r_[0, 0, 0, r], -rho * x * s, -rho * phi * s]

    t_eval = np.arange(round(stop / h) + 1) * h
    sol = solve_ivp(rhs, (0.0, stop), np.zeros(14), method="LSODA", rtol=1e-9, atol=1e-12,
                    t_eval=t_eval)
    return sol.t, sol.y[1]


if __name__ == "__main__":
    t0 = time.perf_counter()
    run()
    print(f"scipy LSODA closed loop, 120 s: {time.perf_counter() - t0:.2f} s")
