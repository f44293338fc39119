r"""The linear algebra of the paper's loop, written once (numpy only).

Called by the runtime (the FMUs and the in-process simulator), the offline design and the
tests' helpers; nothing else forms these matrices:

- :func:`augment`: the augmented open loop A, B, B_r, C of eq. 2-4;
- :func:`reference_matrix`: A_m = A + B K_x^T of eq. 5/7, refused unless Hurwitz;
- :func:`closed_loop_matrix`: A_m + Lambda B K_rc of the error dynamics (eq. 15);
- :func:`lyapunov_solve`: P of the adaptive law, A_m^T P + P A_m = -q I (eq. 10);
- :func:`expm`: the matrix exponential (the controller's exact step, numpy only);
- :func:`solve`: A X = B by Gaussian elimination on plain floats (L1's law, mode 4).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from racfmu.errors import NotHurwitzError


@dataclass(frozen=True)
class Augmented:
    """Augmented open-loop system of eq. 4 with x = [x_p; x_e].

    Attributes
    ----------
    A : ndarray, shape (n, n)
        [[A_p, 0], [-C_p, 0]].
    B : ndarray, shape (n, 1)
        [B_p; 0].
    Br : ndarray, shape (n, 1)
        [0; 1], the command input.
    C : ndarray, shape (1, n)
        [C_p, 0].
    """

    A: np.ndarray
    B: np.ndarray
    Br: np.ndarray
    C: np.ndarray


def augment(Ap: np.ndarray, Bp: np.ndarray, Cp: np.ndarray) -> Augmented:
    """Append the integral of the output error to the plant (eq. 2-4).

    Parameters
    ----------
    Ap : ndarray, shape (n_p, n_p)
    Bp : ndarray, shape (n_p,)
    Cp : ndarray, shape (n_p,)

    Returns
    -------
    Augmented
        A, B, B_r, C of eq. 4 (n = n_p + 1).

    Examples
    --------
    >>> aug = augment(np.array([[-1.0]]), np.array([2.0]), np.array([1.0]))
    >>> aug.A.tolist(), aug.B.ravel().tolist(), aug.Br.ravel().tolist()
    ([[-1.0, 0.0], [-1.0, 0.0]], [2.0, 0.0], [0.0, 1.0])
    """
    Ap = np.asarray(Ap, dtype=float)
    n_p = Ap.shape[0]
    n = n_p + 1
    A = np.zeros((n, n))
    A[:n_p, :n_p] = Ap
    A[n_p, :n_p] = -np.asarray(Cp, dtype=float).ravel()
    B = np.zeros((n, 1))
    B[:n_p, 0] = np.asarray(Bp, dtype=float).ravel()
    Br = np.zeros((n, 1))
    Br[n_p, 0] = 1.0
    C = np.zeros((1, n))
    C[0, :n_p] = np.asarray(Cp, dtype=float).ravel()
    return Augmented(A=A, B=B, Br=Br, C=C)


def is_hurwitz(A: np.ndarray) -> bool:
    """True when every eigenvalue of ``A`` has a negative real part."""
    return bool(np.all(np.linalg.eigvals(A).real < 0))


def reference_matrix(aug: Augmented, Kx: np.ndarray) -> np.ndarray:
    """A_m = A + B K_x^T of eq. 5/7.

    Raises
    ------
    NotHurwitzError
        A_m is not Hurwitz (names Kx and the eigenvalues' real parts).
    """
    Kx = np.asarray(Kx, dtype=float).ravel()
    Am = aug.A + aug.B @ Kx.reshape(1, -1)
    if not is_hurwitz(Am):
        re = np.round(np.sort(np.linalg.eigvals(Am).real), 6).tolist()
        raise NotHurwitzError(
            f"Kx: expected A_m = A + B Kx^T Hurwitz, got eigenvalue real parts {re} "
            f"for Kx = {Kx.tolist()}")
    return Am


def closed_loop_matrix(Am: np.ndarray, B: np.ndarray, Krc: np.ndarray, Lambda: float
                       ) -> np.ndarray:
    """A_m + Lambda B K_rc: the state-error dynamics with the robust compensator (eq. 15)."""
    return Am + Lambda * np.asarray(B, dtype=float).reshape(-1, 1) @ np.reshape(Krc, (1, -1))


def lyapunov_solve(Am: np.ndarray, q: float = 1.0) -> np.ndarray:
    """P of the adaptive law (eq. 10): A_m^T P + P A_m = -q I, by the Kronecker form.

    numpy only (the FMUs carry no scipy); the tests check it against
    ``scipy.linalg.solve_continuous_lyapunov``.

    Returns
    -------
    ndarray, shape (n, n)
        Symmetric (positive definite when A_m is Hurwitz and q > 0).
    """
    n = Am.shape[0]
    I = np.eye(n)
    K = np.kron(I, Am.T) + np.kron(Am.T, I)
    P = np.linalg.solve(K, (-q * I).reshape(-1, order="F")).reshape((n, n), order="F")
    return 0.5 * (P + P.T)


def expm(M: np.ndarray) -> np.ndarray:
    """Matrix exponential e^M by scaling and squaring of the Taylor series (numpy only).

    M is scaled by 2^-s until its 1-norm is at most 1/2; the Taylor series is then
    summed to degree 18 (remainder below 0.5^19 / 19! ~ 2e-23 of the norm) and squared
    s times. The FMUs carry no scipy; the tests check this against
    ``scipy.linalg.expm``.

    Raises
    ------
    ValueError
        M is not a finite square matrix.

    Examples
    --------
    >>> E = expm(np.array([[0.0, 1.0], [0.0, 0.0]]))  # nilpotent: e^M = I + M
    >>> E.tolist()
    [[1.0, 1.0], [0.0, 1.0]]
    """
    M = np.asarray(M, dtype=float)
    if M.ndim != 2 or M.shape[0] != M.shape[1] or not np.all(np.isfinite(M)):
        raise ValueError(f"expm: expected a finite square matrix, got shape {M.shape}")
    norm = float(np.max(np.sum(np.abs(M), axis=0))) if M.size else 0.0
    s = max(0, math.ceil(math.log2(norm / 0.5))) if norm > 0.5 else 0
    A = M / 2.0**s
    term = np.eye(M.shape[0])
    E = term.copy()
    for k in range(1, 19):
        term = term @ A / k
        E = E + term
    for _ in range(s):
        E = E @ E
    return E


def solve(A: list[tuple[float, ...]] | tuple[tuple[float, ...], ...],
          B: list[tuple[float, ...]] | tuple[tuple[float, ...], ...]
          ) -> tuple[tuple[float, ...], ...] | None:
    """X with A X = B (A n x n, B n x m) by Gaussian elimination with partial pivoting on
    plain Python floats, in the order of the C twin's ``la_solve`` (the same bits; numpy's
    LAPACK would round differently). None when a pivot is 0 (A singular).

    Examples
    --------
    >>> solve([(2.0, 0.0), (0.0, 4.0)], [(1.0,), (2.0,)])
    ((0.5,), (0.5,))
    >>> solve([(1.0, 2.0), (2.0, 4.0)], [(1.0,), (0.0,)]) is None
    True
    """
    n, m = len(A), len(B[0])
    K = [[*map(float, A[i]), *map(float, B[i])] for i in range(n)]
    for col in range(n):
        piv = col
        for r in range(col + 1, n):
            if abs(K[r][col]) > abs(K[piv][col]):
                piv = r
        if not abs(K[piv][col]) > 0.0:
            return None
        K[col], K[piv] = K[piv], K[col]
        for r in range(col + 1, n):
            f = K[r][col] / K[col][col]
            row, top = K[r], K[col]
            for c in range(col, n + m):
                row[c] -= f * top[c]
    X = [[0.0] * m for _ in range(n)]
    for j in range(m):
        for r in range(n - 1, -1, -1):
            acc = K[r][n + j]
            for c in range(r + 1, n):
                acc -= K[r][c] * X[c][j]
            X[r][j] = acc / K[r][r]
    if not all(math.isfinite(x) for row in X for x in row):
        return None
    return tuple(tuple(row) for row in X)
