"""The baseline: controllability (eq. 3-4), the LQR-PI gain (eq. 7), the adaptive law's P
(eq. 10).

Conventions: m = 1 (one elevator), so K_x is a 1-D array of length n = 4 with
u_bl = K_x . x (eq. 7).
"""

from __future__ import annotations

import numpy as np
import scipy.linalg as sla

from racfmu.errors import UncontrollableError
from racfmu.model import Model
from racfmu.runtime.linear import Augmented, lyapunov_solve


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



def baseline_gain(aug: Augmented, model: Model) -> np.ndarray:
    """K_x from the design settings: the paper's, or LQR on (A, B) (eq. 7)."""
    s = model.design
    check_controllable(aug.A, aug.B, "augmented pair (A, B) of eq. 4")
    if s.baseline_source == "lqr":
        return lqr_gain(aug.A, aug.B, s.Q, s.R)
    return s.Kx_paper.copy()
