"""Runtime controller math (numpy and the standard library only).

The control law of eq. 6-11 in four modes, and the controller's own ODE
(integral state x_e, reference model x_m, adaptive parameters lambda_hat,
theta_hat) solved exactly over one communication step with the inputs held
(:func:`step`: with r and x_p constant the ODE is linear, so one matrix
exponential per step size gives its solution; no integrator, no substeps).
The FMU ``RobustAdaptiveController`` and the in-process simulator both call
this module; nothing else implements these equations.

The per-step path works on tuples of Python floats: for 4-vectors that is
several times faster than numpy (measured in ``tests/bench``).

Controller state vector, length n + n + n + s = 4 + 4 + 4 + 2 (flat tuple)::

    s = [x_e, x_m (n), lambda_hat (n), theta_hat (s)]

with n = n_p + 1 and x = [x_p; x_e] (eq. 3).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from operator import mul, sub
from typing import NamedTuple

import numpy as np

from racfmu.errors import ParameterError
from racfmu.runtime import linear
from racfmu.runtime.common import (  # noqa: F401  (re-exported: the step bookkeeping)
    MAX_STEP_RANGE,
    MAX_SUBSTEPS,
    Vec,
    check_array,
    check_scalar,
    regressor_values,
    substeps,
)

#: Modes of the ``mode`` parameter (DESIGN.md section 3).
BASELINE, MRAC, ROBUST, CRM = 0, 1, 2, 3
MODE_NAMES = {BASELINE: "baseline", MRAC: "mrac", ROBUST: "robust", CRM: "crm"}



@dataclass(frozen=True)
class ControllerConfig:
    """Validated controller parameters, flattened for the per-step path.

    Attributes
    ----------
    mode : int
        0 baseline, 1 MRAC, 2 robust MRAC, 3 CRM.
    Cp : tuple of float, length n_p
        Output row (y = theta).
    Am : tuple of tuple of float, (n, n)
        A + B K_x^T (eq. 5/7).
    Kx, Krc : tuple of float, length n
        Baseline (eq. 7) and robust (eq. 11) gains.
    PB : tuple of float, length n
        P B of the adaptive law (eq. 10).
    P : tuple of tuple of float, (n, n)
    Br : tuple of float, length n
        Command input of the reference model, [0; 1] (eq. 4/5).
    rho_lambda, rho_theta : float
        Adaptation gains, Gamma = rho I (eq. 10).
    crm_gain : float
        l >= 0 of the closed-loop reference model (mode 3).
    regressor : tuple of (int, int)
        Theta(x) as (state index, power) monomials of the plant states (eq. 32).
    """

    mode: int
    Cp: Vec
    Am: tuple[Vec, ...]
    Kx: Vec
    Krc: Vec
    PB: Vec
    P: tuple[Vec, ...]
    Br: Vec
    rho_lambda: float
    rho_theta: float
    crm_gain: float
    regressor: tuple[tuple[int, int], ...]
    #: the exact step maps already computed, by step size (see :func:`step_map`)
    maps: dict[float, StepMap] = field(default_factory=dict, compare=False, repr=False)

    @property
    def n(self) -> int:
        """Size of the augmented state x = [x_p; x_e]."""
        return len(self.Kx)

    @property
    def state_size(self) -> int:
        """Length of the controller state vector."""
        return 1 + 2 * self.n + len(self.regressor)


def make_controller(
    *, Ap: object, Bp: object, Cp: object, Kx: object, Krc: object,
    rho_lambda: float, rho_theta: float, mode: int = ROBUST, crm_gain: float = 0.0,
    P: object | None = None, q_P: float = 1.0,
    regressor: tuple[tuple[int, int], ...] = ((0, 2), (0, 3)),
) -> ControllerConfig:
    """Validate parameters and build a :class:`ControllerConfig`.

    Forms A, B of eq. 4 from the nominal plant, A_m = A + B K_x^T (eq. 5/7)
    and, when ``P`` is None, P from A_m^T P + P A_m = -q_P I (all in
    :mod:`racfmu.runtime.linear`).

    Raises
    ------
    ParameterError
        Naming the parameter, what was expected and what was given: wrong
        shape, non-finite value, negative rho or crm_gain, unknown mode,
        A_m not Hurwitz, P not symmetric positive definite.
    """
    if isinstance(mode, bool) or int(mode) != mode or int(mode) not in MODE_NAMES:
        raise ParameterError(f"mode: expected one of 0, 1, 2, 3, got {mode}")
    Ap_ = check_array("Ap", Ap, np.shape(Ap) if np.ndim(Ap) == 2 else (3, 3))
    n_p = Ap_.shape[0]
    if Ap_.shape != (n_p, n_p):
        raise ParameterError(f"Ap: expected a square matrix, got shape {Ap_.shape}")
    Bp_ = check_array("Bp", Bp, (n_p,))
    Cp_ = check_array("Cp", Cp, (n_p,))
    n = n_p + 1
    Kx_ = check_array("Kx", Kx, (n,))
    Krc_ = check_array("Krc", Krc, (n,))
    rl = check_scalar("rho_lambda", rho_lambda, lo=0.0)
    rt = check_scalar("rho_theta", rho_theta, lo=0.0)
    l = check_scalar("crm_gain", crm_gain, lo=0.0)
    aug = linear.augment(Ap_, Bp_, Cp_)
    Am = linear.reference_matrix(aug, Kx_)
    q = check_scalar("q_P", q_P)
    if not q > 0:
        raise ParameterError(f"q_P: expected > 0, got {q:g}")
    if P is None:
        P_ = linear.lyapunov_solve(Am, q)
    else:
        P_ = check_array("P", P, (n, n))
        if np.max(np.abs(P_ - P_.T)) > 1e-9 * max(1.0, float(np.max(np.abs(P_)))):
            raise ParameterError("P: expected a symmetric matrix, got P != P^T")
        lam_min = float(np.min(np.linalg.eigvalsh(0.5 * (P_ + P_.T))))
        if lam_min <= 0:
            raise ParameterError(
                f"P: expected positive definite, got smallest eigenvalue {lam_min:g}"
            )
    for idx, power in regressor:
        if not 0 <= idx < n_p or power < 0:
            raise ParameterError(f"regressor: invalid monomial (state {idx}, power {power})")

    def tup(v: np.ndarray) -> Vec:
        return tuple(float(x) for x in v)

    return ControllerConfig(
        mode=int(mode), Cp=tup(Cp_), Am=tuple(tup(r) for r in Am), Kx=tup(Kx_), Krc=tup(Krc_),
        PB=tup(P_ @ aug.B[:, 0]), P=tuple(tup(r) for r in P_), Br=tup(aug.Br[:, 0]),
        rho_lambda=rl, rho_theta=rt,
        crm_gain=l, regressor=tuple(regressor),
    )


def initial_state(cfg: ControllerConfig) -> Vec:
    """Zero controller state: x_e = 0, x_m = 0, lambda_hat = 0, theta_hat = 0."""
    return (0.0,) * cfg.state_size


class ControlOutput(NamedTuple):
    """The control signal and its parts at one instant (eq. 6-11)."""

    u: float
    u_bl: float
    u_ad: float
    u_rc: float
    e: Vec


def control(cfg: ControllerConfig, state: Vec, xp: Vec) -> ControlOutput:
    r"""Control law u = u_bl + u_ad + u_rc (eq. 6).

    .. math::
        u_{bl} = K_x^T x \;(7), \quad
        u_{ad} = \hat\lambda^T x + \hat\theta^T \Theta(x) \;(8), \quad
        u_{rc} = K_{rc} e \;(11), \quad e = x - x_m \;(14)

    Mode 0 uses u_bl only, modes 1 and 3 u_bl + u_ad, mode 2 all three.

    Parameters
    ----------
    cfg : ControllerConfig
    state : tuple of float
        Controller state [x_e, x_m, lambda_hat, theta_hat].
    xp : tuple of float, length n_p
        Measured plant state [alpha (rad), theta (rad), q (rad/s)].
    """
    n = cfg.n
    x = (*xp, state[0])
    e = tuple(map(sub, x, state[1 : 1 + n]))
    u_bl = sum(map(mul, cfg.Kx, x))
    mode = cfg.mode
    if mode == BASELINE:
        u_ad = 0.0
    else:
        u_ad = (sum(map(mul, state[1 + n : 1 + 2 * n], x))
                + sum(map(mul, state[1 + 2 * n :], regressor_values(cfg.regressor, x))))
    u_rc = sum(map(mul, cfg.Krc, e)) if mode == ROBUST else 0.0
    return ControlOutput(u_bl + u_ad + u_rc, u_bl, u_ad, u_rc, e)


def derivatives(cfg: ControllerConfig, state: Vec, r: float, xp: Vec) -> Vec:
    r"""Time derivative of the controller state with r and x_p held.

    .. math::
        \dot x_e = r - C_p x_p \;(2), \quad
        \dot x_m = A_m x_m + B_r r \;[+\, l (x - x_m)\ \text{in CRM}] \;(5),

        \dot{\hat\lambda} = -\rho_\lambda x\, e^T P B, \quad
        \dot{\hat\theta} = -\rho_\theta \Theta(x)\, e^T P B \;(10)

    The adaptive parameters are frozen in mode 0 (baseline).
    """
    n = cfg.n
    x = (*xp, state[0])
    xm = state[1 : 1 + n]
    e = tuple(a - b for a, b in zip(x, xm, strict=True))
    dxe = r - sum(c * v for c, v in zip(cfg.Cp, xp, strict=True))
    dxm = [sum(a * v for a, v in zip(row, xm, strict=True)) + b * r
           for row, b in zip(cfg.Am, cfg.Br, strict=True)]
    if cfg.mode == CRM and cfg.crm_gain:
        l = cfg.crm_gain
        dxm = [d + l * ei for d, ei in zip(dxm, e, strict=True)]
    if cfg.mode == BASELINE:
        return (dxe, *dxm) + (0.0,) * (n + len(cfg.regressor))
    ePB = sum(a * b for a, b in zip(e, cfg.PB, strict=True))
    gl = -cfg.rho_lambda * ePB
    gt = -cfg.rho_theta * ePB
    phi = regressor_values(cfg.regressor, x)
    return (dxe, *dxm, *(gl * v for v in x), *(gt * v for v in phi))


@dataclass(frozen=True)
class StepMap:
    """The exact solution of the controller's ODE over one step h with r, x_p held.

    With z = [x_m(t) (n), x(t) (n), r, c], c = r - C_p x_p (so x_e' = c and x(t + tau) =
    x(t) + c tau e_n), the dot products of ``rows`` with z give [x_m(t + h) (n), W_0, W_1]:
    x_m by eq. 5 (in mode 3 with the CRM feedback), W_0 = int_0^h w dtau and
    W_1 = int_0^h tau w dtau of w = e^T P B (eq. 10, 14).
    """

    h: float
    rows: tuple[Vec, ...]


def step_map(cfg: ControllerConfig, h: float) -> StepMap:
    r"""The matrix exponential of the controller's linear ODE over h (cached per h).

    y = [x_m, x, r, c, I_0, J] obeys the linear ODE

    .. math::
        \dot x_m = (A_m - l I) x_m + l x + B_r r \;(5), \quad \dot x = c\, e_n \;(2),
        \quad \dot I_0 = e^T P B \;(10, 14), \quad \dot J = I_0

    (l: the CRM gain in mode 3, else 0), so y(h) = e^{F h} y(0) with I_0(0) = J(0) = 0,
    and int tau w = h I_0(h) - J(h) (integration by parts).
    """
    m = cfg.maps.get(h)
    if m is not None:
        return m
    n = cfg.n
    N = 2 * n + 4
    ir, ic, i0, ij = 2 * n, 2 * n + 1, 2 * n + 2, 2 * n + 3
    l = cfg.crm_gain if cfg.mode == CRM else 0.0
    F = np.zeros((N, N))
    F[:n, :n] = np.array(cfg.Am) - l * np.eye(n)
    F[:n, n : 2 * n] = l * np.eye(n)
    F[:n, ir] = cfg.Br
    F[2 * n - 1, ic] = 1.0  # x_e' = c
    F[i0, n : 2 * n] = cfg.PB
    F[i0, :n] = -np.array(cfg.PB)
    F[ij, i0] = 1.0
    E = linear.expm(F * h)[:, : ic + 1]
    rows = np.vstack([E[:n], E[i0], h * E[i0] - E[ij]])
    m = StepMap(h=h, rows=tuple(tuple(float(a) for a in r) for r in rows))
    if len(cfg.maps) >= 8:  # a master that varies h: keep the cache small
        cfg.maps.clear()
    cfg.maps[h] = m
    return m


def step(cfg: ControllerConfig, state: Vec, r: float, xp: Vec, h: float) -> Vec:
    r"""The controller state at t + h, with r and x_p held over [t, t + h] (exact).

    x_e gains c h (eq. 2); x_m follows its step map (eq. 5); the adaptive parameters
    gain the exact integral of :func:`derivatives` (eq. 10):

    .. math::
        \Delta\hat\lambda_i = -\rho_\lambda x_{p,i} W_0, \quad
        \Delta\hat\lambda_n = -\rho_\lambda (x_e W_0 + c W_1), \quad
        \Delta\hat\theta = -\rho_\theta \Theta(x_p) W_0

    with W_0, W_1 of :class:`StepMap` (Theta depends on the held x_p only). Mode 0
    freezes the adaptive parameters.
    """
    m = step_map(cfg, h)
    n = cfg.n
    xe = state[0]
    c = r - sum(map(mul, cfg.Cp, xp))
    z = (*state[1 : 1 + n], *xp, xe, r, c)
    # plain float arithmetic, not BLAS: the same bits on every machine (BLAS kernels differ
    # by CPU in their summation order and use of FMA)
    *xm, w0, w1 = [sum(map(mul, row, z)) for row in m.rows]
    if cfg.mode == BASELINE:
        return (xe + c * h, *xm, *state[1 + n :])
    gl = -cfg.rho_lambda * w0
    gt = -cfg.rho_theta * w0
    lam = state[1 + n : 2 * n]  # the entries of x_p; the last one is x_e's
    th = state[1 + 2 * n :]
    return (xe + c * h, *xm, *[a + gl * v for a, v in zip(lam, xp, strict=True)],
            state[2 * n] - cfg.rho_lambda * (xe * w0 + c * w1),
            *[a + gt * p for a, p in zip(th, regressor_values(cfg.regressor, xp),
                                         strict=True)])
