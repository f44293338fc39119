r"""The L1 adaptive controller's filter condition (the design side of mode 4).

For the matched system x' = A_m x + b (Lambda u + f(x)) with f Lipschitz, |f(x_1) - f(x_2)|
<= L |x_1 - x_2|_inf on the set the design considers, the L1 adaptive controller with the
low-pass filter C(s) = Lambda w / (s + Lambda w) (first order, bandwidth w [rad/s], the
input gain Lambda acting through the control channel, as in Hovakimyan & Cao, *L1 Adaptive
Control Theory*, SIAM 2010, section 2.2) is stable when the L1-norm condition

.. math::
    \lVert G(s) \rVert_{\mathcal{L}_1} L < 1, \qquad G(s) = H(s) (1 - C(s)),
    \quad H(s) = (s I - A_m)^{-1} b

holds for every Lambda of the range. :func:`l1_norm` computes the L1 norm (the induced
infinity norm: the largest over the outputs of the integral of |g_i(t)|) by integrating the
impulse response; :func:`min_bandwidth` the smallest w that satisfies the condition, by
bisection (the L1 norm of G falls as w grows: 1 - C(s) vanishes).

This is the design of mode 4 (L1), which the controller FMUs do not have yet: the numbers
say which filter bandwidth such a controller needs on this plant.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

#: |alpha| bound [rad] of the set on which the Lipschitz constant of the matched term is
#: taken (30 deg: the short-period model's range, the margins' envelope).
ALPHA_MAX = 0.5236


def lipschitz_bound(theta_p: np.ndarray, regressor: tuple[tuple[int, int], ...],
                    Lambda_max: float, alpha_max: float = ALPHA_MAX) -> float:
    """L of f(x) = Lambda theta_p^T Theta(x) (eq. 32, 34) on |x_i| <= alpha_max: for the
    monomials x_i^a, |d/dx_i| = a |x_i|^(a-1) summed with |theta_p| weights, at the bound
    (the infinity norm of the gradient, the induced bound for |x|_inf), times Lambda_max.
    """
    grad = [0.0] * (1 + max((i for i, _ in regressor), default=0))
    for w, (i, a) in zip(np.ravel(theta_p), regressor, strict=True):
        grad[i] += abs(float(w)) * a * alpha_max ** (a - 1)
    return float(Lambda_max * sum(grad))


def filtered_system(Am: np.ndarray, b: np.ndarray, bandwidth: float
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(A, B, C) of G(s) = (s I - A_m)^-1 b (1 - C(s)), C(s) = w / (s + w): the filter's
    state z' = -w z + v, 1 - C's output v - w z drives H.
    """
    n = Am.shape[0]
    b = np.ravel(b).astype(float)
    A = np.zeros((n + 1, n + 1))
    A[:n, :n] = Am
    A[:n, n] = -bandwidth * b
    A[n, n] = -bandwidth
    B = np.concatenate([b, [1.0]])
    C = np.hstack([np.eye(n), np.zeros((n, 1))])
    return A, B, C


def l1_norm(A: np.ndarray, B: np.ndarray, C: np.ndarray, points: int = 20000) -> float:
    """||C (sI - A)^-1 B||_L1: the largest over the outputs of int_0^inf |g_i(t)| dt,
    g(t) = C e^{A t} B, by the trapezoid rule on a grid that is fine where the fastest mode
    lives and reaches 40 time constants of the slowest (A Hurwitz, diagonalizable).

    Raises
    ------
    ValueError
        A is not Hurwitz.
    """
    lam, V = np.linalg.eig(A)
    if not np.all(lam.real < 0):
        raise ValueError("l1_norm: expected A Hurwitz")
    slow, fast = float(np.min(-lam.real)), float(np.max(np.abs(lam)))
    t = np.unique(np.concatenate([np.linspace(0.0, 40.0 / fast, points),
                                  np.geomspace(1.0 / fast, 40.0 / slow, points)]))
    w = np.linalg.solve(V, B.astype(complex))
    g = ((C @ V) * w) @ np.exp(np.outer(lam, t))  # (outputs, times)
    a = np.abs(g.real)
    return float(np.max(np.sum(0.5 * (a[:, 1:] + a[:, :-1]) * np.diff(t), axis=1)))


@dataclass(frozen=True)
class L1Condition:
    """The L1-norm condition at a filter bandwidth.

    Attributes
    ----------
    bandwidth : float
        w of C(s) [rad/s].
    norms : dict
        ||G||_L1 per Lambda (str key), with the filter's bandwidth Lambda w.
    lipschitz : float
        L of the matched term.
    """

    bandwidth: float
    norms: dict[str, float]
    lipschitz: float

    @property
    def value(self) -> float:
        """Max over Lambda of ||G||_L1 L: the condition holds below 1."""
        return max(self.norms.values()) * self.lipschitz

    @property
    def holds(self) -> bool:
        """||G||_L1 L < 1 at every Lambda."""
        return self.value < 1.0


def l1_condition(Am: np.ndarray, b: np.ndarray, bandwidth: float, lipschitz: float,
                 Lambda_range: tuple[float, float]) -> L1Condition:
    """The condition at ``bandwidth`` over the ends of the Lambda range (the filter's
    bandwidth is Lambda w: the smallest Lambda is the hardest).
    """
    norms = {f"{lam:g}": l1_norm(*filtered_system(Am, b, lam * bandwidth))
             for lam in sorted(set(Lambda_range))}
    return L1Condition(bandwidth, norms, lipschitz)


def min_bandwidth(Am: np.ndarray, b: np.ndarray, lipschitz: float,
                  Lambda_range: tuple[float, float], w_max: float = 1e4,
                  rel: float = 1e-3) -> L1Condition | None:
    """The smallest w (to ``rel``) at which the condition holds over the Lambda range,
    by bisection on log w; None when even ``w_max`` does not satisfy it (then L >= 1 /
    ||H||_L1 and no filter can).
    """
    hi = l1_condition(Am, b, w_max, lipschitz, Lambda_range)
    if not hi.holds:
        return None
    lo_w, hi_w = 1e-3, w_max
    if l1_condition(Am, b, lo_w, lipschitz, Lambda_range).holds:
        return l1_condition(Am, b, lo_w, lipschitz, Lambda_range)
    while hi_w / lo_w > 1.0 + rel:
        mid = math.sqrt(lo_w * hi_w)
        if l1_condition(Am, b, mid, lipschitz, Lambda_range).holds:
            hi_w = mid
        else:
            lo_w = mid
    return l1_condition(Am, b, hi_w, lipschitz, Lambda_range)
