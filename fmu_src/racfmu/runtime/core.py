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

Controller state vector, length 1 + n + n + s = 1 + 4 + 4 + 2 (flat tuple)::

    s = [x_e, x_m (n), lambda_hat (n), theta_hat (s)]

with n = n_p + 1 and x = [x_p; x_e] (eq. 3). Mode 4 (L1 adaptive control, beyond the
paper) appends its own 2 n + 2 entries::

    [x_hat (n), u_f, sigma_m_hat, sigma_um_hat (n - 1), started]

the state predictor, the low-pass filter's output, the estimates held over the last step
and whether the predictor has met the plant (:func:`l1_step`).
"""

from __future__ import annotations

import math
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
    check_flag,
    check_limit,
    check_regressor,
    check_scalar,
    check_spd,
    limit,
    matched_index,
    regressor_values,
    substeps,
)

#: Modes of the ``mode`` parameter (docs/design.md section 3).
BASELINE, MRAC, ROBUST, CRM, L1 = 0, 1, 2, 3, 4
MODE_NAMES = {BASELINE: "baseline", MRAC: "mrac", ROBUST: "robust", CRM: "crm", L1: "l1"}

#: The L1 filter's default bandwidth [rad/s] (docs/design.md, "L1 adaptive control"): about
#: 8 times the fastest pole of the shipped A_m (1.2 rad/s), so that C(s) passes the
#: compensation over the reference model's whole band; the design's L1 condition holds
#: from 0.025 rad/s, and the study's l1_omega sweep shows what a faster filter costs.
L1_OMEGA = 10.0



@dataclass(frozen=True)
class AdaptiveMods:
    """Robustness modifications of the adaptive laws and limits of the command u (beyond the
    paper; every default leaves the paper's law and an unlimited u).

    Attributes
    ----------
    projection : bool
        Projection operator (Lavretsky & Wise 2013, sec. 11.4) on lambda_hat and theta_hat
        with f(v) = (|v|^2 - v_max^2) / (eps v_max^2): the update's outward part is scaled
        down by f between |v| = v_max and v_max sqrt(1 + eps), and |v| never exceeds
        v_max sqrt(1 + eps) at a communication point.
    lambda_hat_max, theta_hat_max : float
        v_max of each (> 0).
    projection_eps : float
        eps, in (0, 1].
    sigma_mod : float
        sigma-modification: lambda_hat' = ... - rho sigma lambda_hat (>= 0).
    e_mod : float
        e-modification: the leakage rate is rho (sigma_mod + e_mod |e^T P B|) (>= 0).
    dead_zone : float
        No adaptation while |e| <= dead_zone (>= 0).
    u_max, u_rate_max : float
        Limits of the command u [rad] and of its rate between communication points
        [rad/s] (> 0, inf: none).
    anti_windup : bool
        While u is limited: conditional integration of x_e (frozen when integrating would
        push u further into the limit) and pseudo-control hedging of the reference model
        (x_m' gets -B (u_unlimited - u)), so that neither x_e nor the adaptation winds up.
    """

    projection: bool = False
    lambda_hat_max: float = 10.0
    theta_hat_max: float = 10.0
    projection_eps: float = 0.1
    sigma_mod: float = 0.0
    e_mod: float = 0.0
    dead_zone: float = 0.0
    u_max: float = math.inf
    u_rate_max: float = math.inf
    anti_windup: bool = True

    @property
    def law_modified(self) -> bool:
        """True when the adaptive law is not the paper's."""
        return bool(self.projection or self.sigma_mod or self.e_mod or self.dead_zone)

    @property
    def limited(self) -> bool:
        """True when u has a limit."""
        return self.u_max < math.inf or self.u_rate_max < math.inf


def make_mods(*, projection: object = False, lambda_hat_max: float = 10.0,
              theta_hat_max: float = 10.0, projection_eps: float = 0.1,
              sigma_mod: float = 0.0, e_mod: float = 0.0, dead_zone: float = 0.0,
              u_max: float = math.inf, u_rate_max: float = math.inf,
              anti_windup: object = True) -> AdaptiveMods:
    """Validate the modifications; raises :class:`ParameterError` naming the bad one."""
    eps = check_scalar("projection_eps", projection_eps)
    if not 0 < eps <= 1:
        raise ParameterError(f"projection_eps: expected a value in (0, 1], got {eps:g}")
    vmax = {}
    for name, v in (("lambda_hat_max", lambda_hat_max), ("theta_hat_max", theta_hat_max)):
        vmax[name] = check_scalar(name, v)
        if not vmax[name] > 0:
            raise ParameterError(f"{name}: expected > 0, got {vmax[name]:g}")
    return AdaptiveMods(
        projection=check_flag("projection", projection), projection_eps=eps, **vmax,
        sigma_mod=check_scalar("sigma_mod", sigma_mod, lo=0.0),
        e_mod=check_scalar("e_mod", e_mod, lo=0.0),
        dead_zone=check_scalar("dead_zone", dead_zone, lo=0.0),
        u_max=check_limit("u_max", u_max), u_rate_max=check_limit("u_rate_max", u_rate_max),
        anti_windup=check_flag("anti_windup", anti_windup))


@dataclass(frozen=True)
class L1Config:
    """The L1 adaptive controller's numbers (mode 4; Hovakimyan & Cao 2010, sec. 2.2 and
    the piecewise-constant law of sec. 3.3, with the unmatched estimate of Xargay,
    Hovakimyan & Cao 2010).

    Attributes
    ----------
    omega : float
        Bandwidth of the low-pass filter C(s) = omega / (s + omega) [rad/s] (> 0).
    As : tuple of tuple of float, (n, n)
        The state predictor's Hurwitz matrix: x_tilde' = A_s x_tilde + ... .
    Ap : tuple of tuple of float, (n_p, n_p)
        The nominal plant of the predictor (eq. 33).
    matched : int
        The index of B's largest entry: B_um is the unit vectors of the other states, so
        that [B B_um] is invertible whenever B != 0 (no SVD: the same bits in C).
    """

    omega: float
    As: tuple[Vec, ...]
    Ap: tuple[Vec, ...]
    matched: int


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
    B : tuple of float, length n
        Control input of the augmented plant, [B_p; 0] (eq. 4).
    rho_lambda, rho_theta : float
        Adaptation gains, Gamma = rho I (eq. 10).
    crm_gain : float
        l >= 0 of the closed-loop reference model (mode 3).
    regressor : tuple of Basis
        Theta(x): monomials (state index, power) (eq. 32) or Gaussian RBFs (state index,
        centre, width) of the plant states (:func:`racfmu.runtime.common.regressor_values`).
    mods : AdaptiveMods
        The robustness modifications of the adaptive law and the command limits (not in
        the paper; the defaults are the paper's law without limits).
    """

    mode: int
    Cp: Vec
    Am: tuple[Vec, ...]
    Kx: Vec
    Krc: Vec
    PB: Vec
    P: tuple[Vec, ...]
    Br: Vec
    B: Vec
    rho_lambda: float
    rho_theta: float
    crm_gain: float
    regressor: tuple[tuple[int, int], ...]
    mods: AdaptiveMods = field(default_factory=lambda: AdaptiveMods())
    #: mode 4's filter and predictor (None: the paper's modes 0-3 only were validated)
    l1: L1Config | None = None
    #: the exact step maps already computed, by step size (see :func:`step_map`)
    maps: dict[float, StepMap] = field(default_factory=dict, compare=False, repr=False)
    #: mode 4's maps, by step size (see :func:`l1_map`)
    l1_maps: dict[float, L1Map] = field(default_factory=dict, compare=False, repr=False)

    @property
    def n(self) -> int:
        """Size of the augmented state x = [x_p; x_e]."""
        return len(self.Kx)

    @property
    def l1_offset(self) -> int:
        """Where mode 4's part of the state starts (after theta_hat)."""
        return 1 + 2 * self.n + len(self.regressor)

    @property
    def state_size(self) -> int:
        """Length of the controller state vector (mode 4 adds 2 n + 2 entries)."""
        return self.l1_offset + (2 * self.n + 2 if self.mode == L1 else 0)


def make_controller(
    *, Ap: object, Bp: object, Cp: object, Kx: object, Krc: object,
    rho_lambda: float, rho_theta: float, mode: int = ROBUST, crm_gain: float = 0.0,
    P: object | None = None, q_P: float = 1.0,
    regressor: tuple[tuple[int, int], ...] = ((0, 2), (0, 3)),
    mods: AdaptiveMods | None = None, l1_omega: float = L1_OMEGA, l1_As: object | None = None,
) -> ControllerConfig:
    """Validate parameters and build a :class:`ControllerConfig`.

    Forms A, B of eq. 4 from the nominal plant, A_m = A + B K_x^T (eq. 5/7)
    and, when ``P`` is None, P from A_m^T P + P A_m = -q_P I (all in
    :mod:`racfmu.runtime.linear`). ``l1_omega`` and ``l1_As`` (None: A_m) are mode 4's
    filter bandwidth and predictor matrix, checked in every mode.

    Raises
    ------
    ParameterError
        Naming the parameter, what was expected and what was given: wrong
        shape, non-finite value, negative rho or crm_gain, unknown mode,
        A_m not Hurwitz, P not symmetric positive definite, l1_omega <= 0, l1_As not
        Hurwitz.
    """
    if isinstance(mode, bool) or int(mode) != mode or int(mode) not in MODE_NAMES:
        raise ParameterError(f"mode: expected one of 0, 1, 2, 3, 4, got {mode}")
    Ap_ = check_array("Ap", Ap, np.shape(Ap) if np.ndim(Ap) == 2 else (3, 3))  # type: ignore[call-overload, arg-type]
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
        P_ = check_spd("P", P, n)
    regressor = check_regressor(regressor, n_p)
    omega = check_scalar("l1_omega", l1_omega)
    if not omega > 0:
        raise ParameterError(f"l1_omega: expected > 0 rad/s, got {omega:g}")
    As = Am if l1_As is None else check_array("l1_As", l1_As, (n, n))
    if not linear.is_hurwitz(As):
        re = np.round(np.sort(np.linalg.eigvals(As).real), 6).tolist()
        raise ParameterError("l1_As: expected a Hurwitz matrix (the L1 state predictor's "
                             f"error dynamics), got eigenvalue real parts {re}")
    # the first of equal largest entries; B != 0, as A_m Hurwitz needs (with B = 0 the
    # integrator's column of A_m is 0), so [B B_um] is invertible
    matched = matched_index(aug.B[:, 0])

    def tup(v: np.ndarray) -> Vec:
        return tuple(float(x) for x in v)

    return ControllerConfig(
        mode=int(mode), Cp=tup(Cp_), Am=tuple(tup(r) for r in Am), Kx=tup(Kx_), Krc=tup(Krc_),
        PB=tup(P_ @ aug.B[:, 0]), P=tuple(tup(r) for r in P_), Br=tup(aug.Br[:, 0]),
        B=tup(aug.B[:, 0]), rho_lambda=rl, rho_theta=rt, crm_gain=l, regressor=tuple(regressor),
        mods=mods if mods is not None else AdaptiveMods(),
        l1=L1Config(omega=omega, As=tuple(tup(r) for r in As),
                    Ap=tuple(tup(r) for r in Ap_), matched=matched),
    )


def initial_state(cfg: ControllerConfig) -> Vec:
    """Zero controller state: x_e = 0, x_m = 0, lambda_hat = 0, theta_hat = 0 (mode 4: and
    x_hat = 0, u_f = 0, sigma_hat = 0, the predictor not started).
    """
    return (0.0,) * cfg.state_size


def reference_from_plant(state: Vec, xp: Vec) -> Vec:
    """The controller state with the reference model at the plant's state: x_m = x =
    [x_p; x_e], so that e = x - x_m = 0 (eq. 14) and u_rc = K_rc e = 0 (eq. 11) at the start.

    Not in the paper (its x_m starts at 0, which with a plant that does not start at rest
    gives u_rc = K_rc x(0) at t = 0); the usual practice of adaptive flight control.

    Parameters
    ----------
    state : tuple of float
        Controller state [x_e, x_m, lambda_hat, theta_hat].
    xp : tuple of float, length n_p
        Measured plant state [alpha (rad), theta (rad), q (rad/s)].

    Examples
    --------
    >>> reference_from_plant((0.5, 0.0, 0.0, 0.0, 0.0, 7.0), (0.1, 0.2, 0.3))
    (0.5, 0.1, 0.2, 0.3, 0.5, 7.0)
    """
    n = len(xp) + 1
    return (state[0], *xp, state[0], *state[1 + n :])


class ControlOutput(NamedTuple):
    """The control signal and its parts at one instant (eq. 6-11), and its limiting."""

    u: float
    u_bl: float
    u_ad: float
    u_rc: float
    e: Vec
    #: u_bl + u_ad + u_rc before the limits of u (equal to u without limits)
    u_unlimited: float = 0.0
    #: True when a limit changed u
    limited: bool = False


def control(cfg: ControllerConfig, state: Vec, xp: Vec, u_prev: float | None = None,
            h_prev: float = 0.0) -> ControlOutput:
    r"""Control law u = u_bl + u_ad + u_rc (eq. 6), then the limits of u.

    .. math::
        u_{bl} = K_x^T x \;(7), \quad
        u_{ad} = \hat\lambda^T x + \hat\theta^T \Theta(x) \;(8), \quad
        u_{rc} = K_{rc} e \;(11), \quad e = x - x_m \;(14)

    Mode 0 uses u_bl only, modes 1 and 3 u_bl + u_ad, mode 2 all three; mode 4 (L1)
    u_bl + u_f, the low-pass filter's output (:func:`l1_step`).

    Parameters
    ----------
    cfg : ControllerConfig
    state : tuple of float
        Controller state [x_e, x_m, lambda_hat, theta_hat].
    xp : tuple of float, length n_p
        Measured plant state [alpha (rad), theta (rad), q (rad/s)].
    u_prev, h_prev : float
        The command at the previous communication point and the time since then (for
        ``u_rate_max``; None: none).
    """
    n = cfg.n
    x = (*xp, state[0])
    e = tuple(map(sub, x, state[1 : 1 + n]))
    u_bl = sum(map(mul, cfg.Kx, x))
    mode = cfg.mode
    if mode == BASELINE:
        u_ad = 0.0
    elif mode == L1:
        u_ad = state[cfg.l1_offset + n]
    else:
        u_ad = (sum(map(mul, state[1 + n : 1 + 2 * n], x))
                + sum(map(mul, state[1 + 2 * n :], regressor_values(cfg.regressor, x))))
    u_rc = sum(map(mul, cfg.Krc, e)) if mode == ROBUST else 0.0
    u = u_bl + u_ad + u_rc
    if not cfg.mods.limited:
        return ControlOutput(u, u_bl, u_ad, u_rc, e, u, False)
    ul = limit(u, cfg.mods.u_max, cfg.mods.u_rate_max, u_prev, h_prev)
    return ControlOutput(ul, u_bl, u_ad, u_rc, e, u, ul != u)


def derivatives(cfg: ControllerConfig, state: Vec, r: float, xp: Vec) -> Vec:
    r"""Time derivative of the controller state with r and x_p held.

    .. math::
        \dot x_e = r - C_p x_p \;(2), \quad
        \dot x_m = A_m x_m + B_r r \;[+\, l (x - x_m)\ \text{in CRM}] \;(5),

        \dot{\hat\lambda} = -\rho_\lambda x\, e^T P B, \quad
        \dot{\hat\theta} = -\rho_\theta \Theta(x)\, e^T P B \;(10)

    The adaptive parameters are frozen in mode 0 (baseline). Mode 4's law is sampled
    (piecewise constant over each step), so it has no derivative here: see :func:`l1_step`.

    Raises
    ------
    ValueError
        In mode 4.
    """
    if cfg.mode == L1:
        raise ValueError("mode 4 (L1): the adaptation law is piecewise constant over each "
                         "communication step and has no time derivative; see l1_step")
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


def hedge_map(cfg: ControllerConfig, h: float) -> Vec:
    """What a unit hedge v_h held over h adds to [x_m(t + h), W_0, W_1]: the reference
    model with pseudo-control hedging, x_m' = ... - B v_h (anti-windup; cached per h).

    The constant v_h is one more state of the linear ODE of :func:`step_map`, exponentiated
    on its own so that the paper's map (and its bits) stay as they are.
    """
    key = -h  # (step maps are cached under h > 0)
    m = cfg.maps.get(key)
    if m is not None:
        return m.rows[0]
    n = cfg.n
    N = 2 * n + 5
    i0, ij, iv = 2 * n + 2, 2 * n + 3, 2 * n + 4
    l = cfg.crm_gain if cfg.mode == CRM else 0.0
    F = np.zeros((N, N))
    F[:n, :n] = np.array(cfg.Am) - l * np.eye(n)
    F[:n, n : 2 * n] = l * np.eye(n)
    F[:n, iv] = -np.array(cfg.B)
    F[i0, n : 2 * n] = cfg.PB
    F[i0, :n] = -np.array(cfg.PB)
    F[ij, i0] = 1.0
    col = linear.expm(F * h)[:, iv]
    row = (*(float(a) for a in col[:n]), float(col[i0]), float(h * col[i0] - col[ij]))
    cfg.maps[key] = StepMap(h=h, rows=(row,))
    return row


@dataclass(frozen=True)
class L1Map:
    """Mode 4's exact maps over one step h (:func:`l1_map`).

    Attributes
    ----------
    h : float
    rows : tuple of tuple of float, (n, 3 n + 2)
        x_hat(t + h) as dot products with z = [x_hat, x, c, u, v] at t (x = [x_p; x_e],
        c = x_e', u the command held, v = [B B_um] sigma_hat).
    law : tuple of tuple of float, (n, n)
        Phi(h)^-1 e^{A_s h}, Phi(h) = int_0^h e^{A_s tau} dtau: the piecewise-constant law
        is v = -law x_tilde.
    decay, gain : float
        e^{-omega h} and 1 - e^{-omega h}: the filter u_f' = omega (-sigma_m_hat - u_f)
        over the step.
    """

    h: float
    rows: tuple[Vec, ...]
    law: tuple[Vec, ...]
    decay: float
    gain: float


def l1_map(cfg: ControllerConfig, h: float) -> L1Map:
    r"""Mode 4's maps over h (cached per h): the state predictor's exact solution and the
    piecewise-constant adaptation law.

    The predictor (Hovakimyan & Cao 2010, sec. 2.2, with the unmatched estimate of
    Xargay et al. 2010) on the augmented state x = [x_p; x_e]:

    .. math::
        \dot{\hat x} = A_s (\hat x - x) + \begin{bmatrix} A_p x_p + B_p u \\ c \end{bmatrix}
        + B \hat\sigma_m + B_{um} \hat\sigma_{um}

    with u, x_p, c = x_e' held over the step (x_e ramps: x' = c e_n), is linear in
    y = [x_hat, x, c, u, v], so y(h) = e^{F h} y(0). The same exponential holds e^{A_s h}
    (the x_hat block) and Phi(h) (the v block), and the law

    .. math::
        [B\ B_{um}] \hat\sigma = -\Phi(h)^{-1} e^{A_s h} \tilde x

    makes x_tilde(t + h) = 0 were sigma constant and the plant the model. Phi(h)^-1 comes
    from :func:`racfmu.runtime.linear.solve` (plain floats, the C twin's elimination).

    Raises
    ------
    ParameterError
        Phi(h) singular (l1_As, h).
    """
    m = cfg.l1_maps.get(h)
    if m is not None:
        return m
    L = cfg.l1
    assert L is not None
    n, n_p = cfg.n, cfg.n - 1
    N = 3 * n + 2
    ic, iu, iv = 2 * n, 2 * n + 1, 2 * n + 2
    F = np.zeros((N, N))
    As = np.array(L.As)
    F[:n, :n] = As
    F[:n, n : 2 * n] = -As
    F[:n_p, n : n + n_p] += np.array(L.Ap)
    F[:n_p, iu] = cfg.B[:n_p]
    F[n_p, ic] = 1.0  # x_hat_e' gets c
    F[2 * n - 1, ic] = 1.0  # x_e' = c
    F[:n, iv:] = np.eye(n)
    E = linear.expm(F * h)
    rows = tuple(tuple(float(a) for a in r) for r in E[:n])
    eAs = [r[:n] for r in rows]
    Phi = [r[iv:] for r in rows]
    law = linear.solve(Phi, eAs)
    if law is None:
        raise ParameterError(f"l1_As: Phi(h) = int_0^h e^(A_s t) dt is singular at h = {h:g} "
                             "s: expected an invertible Phi (a Hurwitz l1_As)")
    a = math.exp(-L.omega * h)
    m = L1Map(h=h, rows=rows, law=law, decay=a, gain=-math.expm1(-L.omega * h))
    if len(cfg.l1_maps) >= 8:  # a master that varies h: keep the cache small
        cfg.l1_maps.clear()
    cfg.l1_maps[h] = m
    return m


def l1_sigma(cfg: ControllerConfig, v: Vec) -> Vec:
    """[sigma_m_hat, sigma_um_hat] from v = [B B_um] sigma_hat: B_um holds the unit vectors
    of every state but ``matched``, so sigma_m_hat = v_k / B_k and sigma_um_hat_j =
    v_j - B_j sigma_m_hat (j != k, in state order).
    """
    k = cfg.l1.matched  # type: ignore[union-attr]
    sm = v[k] / cfg.B[k]
    return (sm, *(v[j] - cfg.B[j] * sm for j in range(cfg.n) if j != k))


def l1_step(cfg: ControllerConfig, part: Vec, x: Vec, c: float, u: float, h: float) -> Vec:
    r"""Mode 4's part of the state at t + h (L1 adaptive control; not in the paper).

    At t: x_hat starts at x on the first step; the estimate is
    [B B_um] sigma_hat = v = -Phi(h)^-1 e^{A_s h} (x_hat - x) (:func:`l1_map`), held over
    [t, t + h] (adaptation period = the communication step). Over the step x_hat follows
    the predictor exactly and the filter C(s) = omega / (s + omega) (exactly, sigma held)

    .. math::
        u_f(t + h) = e^{-\omega h} u_f(t) + (1 - e^{-\omega h}) (-\hat\sigma_m)

    The control is u = u_bl + u_f (:func:`control`): the matched estimate is cancelled
    through C(s); the unmatched one is estimated (the predictor needs it) and not fed back:
    its constant part in theta is removed by the integral action of x_e (eq. 2).

    Parameters
    ----------
    part : tuple of float
        [x_hat (n), u_f, sigma_m_hat, sigma_um_hat (n - 1), started].
    x : tuple of float
        [x_p; x_e] at t.
    c : float
        x_e' over the step (eq. 2; 0 while the anti-windup freezes x_e).
    u : float
        The command sent at t (after its limits).
    """
    n = cfg.n
    m = l1_map(cfg, h)
    xh = part[:n] if part[-1] else x
    xt = tuple(map(sub, xh, x))
    v = tuple(-sum(map(mul, row, xt)) for row in m.law)
    z = (*xh, *x, c, u, *v)
    xh1 = [sum(map(mul, row, z)) for row in m.rows]
    sig = l1_sigma(cfg, v)
    uf = m.decay * part[n] + m.gain * -sig[0]
    return (*xh1, uf, *sig, 1.0)


def _project(v0: Vec, dv: list[float], vmax: float, eps: float) -> list[float]:
    """v0 + Proj(v0, dv): the projection operator with f(v) = (|v|^2 - vmax^2) /
    (eps vmax^2) (the outward part of dv scaled down by f where f > 0), then v kept within
    |v| <= vmax sqrt(1 + eps) (a discrete step may overshoot the exact flow's bound).
    """
    nn = sum(a * a for a in v0)
    f = (nn - vmax * vmax) / (eps * vmax * vmax)
    out = sum(map(mul, dv, v0))
    if f > 0 and out > 0:
        k = f * out / nn
        dv = [d - k * a for d, a in zip(dv, v0, strict=True)]
    v1 = [a + d for a, d in zip(v0, dv, strict=True)]
    bound = vmax * math.sqrt(1.0 + eps)
    norm = math.sqrt(sum(a * a for a in v1))
    return [a * (bound / norm) for a in v1] if norm > bound else v1


def step(cfg: ControllerConfig, state: Vec, r: float, xp: Vec, h: float,
         hedge: float = 0.0, u: float | None = None) -> Vec:
    r"""The controller state at t + h, with r and x_p held over [t, t + h] (exact).

    x_e gains c h (eq. 2); x_m follows its step map (eq. 5); the adaptive parameters
    gain the exact integral of :func:`derivatives` (eq. 10):

    .. math::
        \Delta\hat\lambda_i = -\rho_\lambda x_{p,i} W_0, \quad
        \Delta\hat\lambda_n = -\rho_\lambda (x_e W_0 + c W_1), \quad
        \Delta\hat\theta = -\rho_\theta \Theta(x_p) W_0

    with W_0, W_1 of :class:`StepMap` (Theta depends on the held x_p only). Mode 0
    freezes the adaptive parameters.

    The modifications of ``cfg.mods`` (all off by default) act on the step as a whole,
    with e taken at t (first-order operator splitting; the paper's part stays exact):
    ``hedge`` = u_unlimited - u at t (nonzero only while u is limited) drives the
    anti-windup; the dead zone skips the adaptation; the sigma/e-modification leakage
    multiplies the estimates by e^{-rho a h}, a = sigma_mod + e_mod |e^T P B|; the
    projection then bounds them (:func:`_project`).

    Mode 4 (L1) keeps lambda_hat and theta_hat at their values and advances its own part
    by :func:`l1_step`, driven by ``u``, the command sent at t (None: :func:`control`'s).
    """
    m = step_map(cfg, h)
    n = cfg.n
    mods = cfg.mods
    xe = state[0]
    c = r - sum(map(mul, cfg.Cp, xp))
    hedging = hedge != 0.0 and mods.anti_windup
    if hedging:
        # conditional integration: x_e frozen while integrating pushes u further out
        # du/dx_e of control(): K_x, lambda_hat's x_e entry (modes 1-3), K_rc (mode 2)
        dudxe = cfg.Kx[-1] + (state[2 * n] if cfg.mode in (MRAC, ROBUST, CRM) else 0.0) + (
            cfg.Krc[-1] if cfg.mode == ROBUST else 0.0)
        if hedge * dudxe * c > 0:
            c = 0.0
    z = (*state[1 : 1 + n], *xp, xe, r, c)
    # plain float arithmetic, not BLAS: the same bits on every machine (BLAS kernels differ
    # by CPU in their summation order and use of FMA)
    *xm, w0, w1 = [sum(map(mul, row, z)) for row in m.rows]
    if hedging:
        hv = hedge_map(cfg, h)
        xm = [a + b * hedge for a, b in zip(xm, hv[:n], strict=True)]
        w0, w1 = w0 + hv[n] * hedge, w1 + hv[n + 1] * hedge
    if cfg.mode == BASELINE:
        return (xe + c * h, *xm, *state[1 + n :])
    if cfg.mode == L1:
        i = cfg.l1_offset
        if u is None:
            u = control(cfg, state, xp).u
        return (xe + c * h, *xm, *state[1 + n : i],
                *l1_step(cfg, state[i:], (*xp, xe), c, u, h))
    lam, th = state[1 + n : 1 + 2 * n], state[1 + 2 * n :]
    gl, gt = -cfg.rho_lambda * w0, -cfg.rho_theta * w0
    dlam = [gl * v for v in xp] + [-cfg.rho_lambda * (xe * w0 + c * w1)]
    dth = [gt * p for p in regressor_values(cfg.regressor, xp)]
    leak = 0.0
    if mods.law_modified:
        e0 = [a - b for a, b in zip((*xp, xe), state[1 : 1 + n], strict=True)]
        if mods.dead_zone and math.sqrt(sum(a * a for a in e0)) <= mods.dead_zone:
            return (xe + c * h, *xm, *lam, *th)  # no adaptation inside the dead zone
        leak = mods.sigma_mod + mods.e_mod * abs(sum(map(mul, e0, cfg.PB)))
    if leak:
        kl, kt = math.exp(-cfg.rho_lambda * leak * h), math.exp(-cfg.rho_theta * leak * h)
        lam, th = tuple(a * kl for a in lam), tuple(a * kt for a in th)
    if mods.projection:
        return (xe + c * h, *xm,
                *_project(lam, dlam, mods.lambda_hat_max, mods.projection_eps),
                *_project(th, dth, mods.theta_hat_max, mods.projection_eps))
    return (xe + c * h, *xm, *[a + d for a, d in zip(lam, dlam, strict=True)],
            *[a + d for a, d in zip(th, dth, strict=True)])
