"""H-infinity norm of a strictly proper LTI system, by two independent methods.

Used as the certificate of the robust gain K_rc (eq. 15, Theorem 1): the LMI
bound gamma is checked against the norm measured here, never against itself.
"""

from __future__ import annotations

import numpy as np

from racfmu.runtime.linear import is_hurwitz


def sigma_max(A: np.ndarray, B: np.ndarray, C: np.ndarray, omega: float) -> float:
    """Largest singular value of G(j omega) = C (j omega I - A)^-1 B."""
    n = A.shape[0]
    G = C @ np.linalg.solve(1j * omega * np.eye(n) - A, B)
    return float(np.linalg.norm(G, 2))


def sigma_max_grid(A: np.ndarray, B: np.ndarray, C: np.ndarray, omegas: np.ndarray
                   ) -> np.ndarray:
    """sigma_max(G(j w)) on a frequency grid (batched solves).

    Parameters
    ----------
    A, B, C : ndarray
        State-space matrices, shapes (n, n), (n, m), (p, n).
    omegas : ndarray, shape (N,)
        Frequencies [rad/s].

    Returns
    -------
    ndarray, shape (N,)
    """
    n = A.shape[0]
    w = np.asarray(omegas, float)
    M = 1j * w[:, None, None] * np.eye(n)[None] - A[None]
    G = C[None] @ np.linalg.solve(M, np.broadcast_to(B, (w.size,) + B.shape))
    return np.linalg.svd(G, compute_uv=False)[:, 0]


def hinf_norm(
    A: np.ndarray, B: np.ndarray, C: np.ndarray, rtol: float = 1e-9, max_iter: int = 100
) -> tuple[float, float]:
    r"""H-infinity norm by Hamiltonian bisection (Boyd-Balakrishnan-Bruinsma-Steinbuch).

    For :math:`G(s) = C (sI - A)^{-1} B` with A Hurwitz, :math:`\|G\|_\infty \ge \gamma`
    iff the Hamiltonian

    .. math:: H(\gamma) = \begin{bmatrix} A & \gamma^{-2} B B^T \\ -C^T C & -A^T \end{bmatrix}

    has an eigenvalue on the imaginary axis. The level-set iteration uses those
    crossing frequencies to raise a lower bound until H has none.

    Parameters
    ----------
    A : ndarray, shape (n, n)
    B : ndarray, shape (n, m)
    C : ndarray, shape (p, n)
    rtol : float
        Relative accuracy of the result.
    max_iter : int
        Iteration limit.

    Returns
    -------
    norm : float
        :math:`\|G\|_\infty` (``inf`` when A is not Hurwitz).
    omega_peak : float
        Frequency [rad/s] where the peak was found.

    Examples
    --------
    >>> import numpy as np
    >>> norm, w = hinf_norm(np.array([[-2.0]]), np.array([[1.0]]), np.array([[1.0]]))
    >>> round(norm, 9), round(w, 6)
    (0.5, 0.0)
    """
    A = np.atleast_2d(np.asarray(A, float))
    B = np.asarray(B, float).reshape(A.shape[0], -1)
    C = np.asarray(C, float).reshape(-1, A.shape[0])
    if not is_hurwitz(A):
        return float("inf"), float("nan")
    poles = np.linalg.eigvals(A)
    # Initial lower bound: DC gain and the gain at the most lightly damped pole.
    candidates = [0.0]
    damp = np.abs(poles.imag / poles.real / np.abs(poles))
    candidates.append(float(np.abs(poles[int(np.argmax(damp))])))
    lb, w_peak = max((sigma_max(A, B, C, w), w) for w in candidates)
    BBt = B @ B.T
    CtC = C.T @ C
    for _ in range(max_iter):
        gamma = (1.0 + 2.0 * rtol) * lb
        H = np.block([[A, BBt / gamma**2], [-CtC, -A.T]])
        ev = np.linalg.eigvals(H)
        scale = max(1.0, float(np.max(np.abs(ev))))
        on_axis = np.sort(ev[(np.abs(ev.real) < 1e-7 * scale) & (ev.imag >= 0)].imag)
        if on_axis.size == 0:
            break
        mids = on_axis if on_axis.size == 1 else 0.5 * (on_axis[:-1] + on_axis[1:])
        s_best, w_best = max((sigma_max(A, B, C, float(w)), float(w)) for w in mids)
        if s_best <= lb:  # crossings within round-off of the current level
            break
        lb, w_peak = s_best, w_best
    return float(lb), float(w_peak)


def hinf_norm_sweep(
    A: np.ndarray, B: np.ndarray, C: np.ndarray, w_min: float = 1e-4, w_max: float = 1e5,
    n_points: int = 4000, refine: int = 3,
) -> tuple[float, float]:
    """H-infinity norm by a log-spaced frequency sweep refined around the peak.

    A second, independent method for :func:`hinf_norm` (used in tests and in
    the design report).

    Parameters
    ----------
    A, B, C : ndarray
        State-space matrices of a strictly proper system.
    w_min, w_max : float
        Frequency range [rad/s]; 0 is always included.
    n_points : int
        Points of each sweep.
    refine : int
        Number of zoom-in sweeps around the current peak.

    Returns
    -------
    norm : float
        Peak of sigma_max(G(j w)) found (a lower bound of the true norm).
    omega_peak : float
        Frequency of that peak [rad/s].
    """
    if not is_hurwitz(A):
        return float("inf"), float("nan")
    grid = np.concatenate(([0.0], np.logspace(np.log10(w_min), np.log10(w_max), n_points)))
    s = sigma_max_grid(A, B, C, grid)
    i = int(np.argmax(s))
    best = (float(s[i]), float(grid[i]))
    for _ in range(refine):
        w0 = best[1]
        lo, hi = (0.0, w_min) if w0 == 0.0 else (w0 / 1.05, w0 * 1.05)
        fine = np.linspace(lo, hi, 400)
        s = sigma_max_grid(A, B, C, fine)
        i = int(np.argmax(s))
        if s[i] > best[0]:
            best = (float(s[i]), float(fine[i]))
    return best
