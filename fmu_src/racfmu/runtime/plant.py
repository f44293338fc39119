"""Aircraft short-period dynamics with uncertainties (eq. 1, 32-34).

Numpy and the standard library only; used by the ``AircraftShortPeriod`` FMU
and by the in-process simulator.

State x_p = [alpha (rad), theta (rad), q (rad/s)], input u = elevator
deflection (rad)::

    x_p' = A_p x_p + B_p (Lambda u + theta_p^T Theta(x_p)) + d_scale d_p(t)
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from racfmu.errors import ParameterError
from racfmu.runtime.common import (
    Vec,
    check_array,
    check_max_step,
    check_scalar,
    substeps,
)


@dataclass(frozen=True)
class PlantConfig:
    """Validated plant parameters (flattened for the per-step path).

    Attributes
    ----------
    Ap : (n_p, n_p) tuple of tuples
    Bp : tuple, length n_p
    Lambda : float
        Control effectiveness (eq. 1), > 0.
    theta_p : tuple, length s
        Matched uncertainty weights (eq. 34).
    regressor : tuple of (int, int)
        Theta(x_p) monomials (eq. 32).
    disturbance : tuple of (kind, amplitude, omega)
        d_p(t) per state, kind in {"cos", "sin", "const"} (eq. 34).
    d_scale : float
        Scale of d_p(t): 1 as in the paper, 0 none.
    max_step : float
        Largest internal RK4 step [s].
    tau_act : float
        Time constant [s] of an optional first-order elevator actuator,
        delta' = (u - delta) / tau_act, not part of the paper's model; 0 (default)
        applies u directly as in eq. 32. With tau_act > 0 the plant state carries
        delta as a fourth entry.
    """

    Ap: tuple[Vec, ...]
    Bp: Vec
    Lambda: float
    theta_p: Vec
    regressor: tuple[tuple[int, int], ...]
    disturbance: tuple[tuple[str, float, float], ...]
    d_scale: float
    max_step: float
    tau_act: float = 0.0

    @property
    def n_p(self) -> int:
        """Number of aircraft states (without the actuator)."""
        return len(self.Bp)


#: The short-period model's states: alpha, theta, q (eq. 33). The per-step path is written
#: out for them (four times faster than loops over a general n_p, measured in tests/bench).
N_P = 3

#: A plant state beyond this magnitude (rad, rad/s) means the closed loop diverged: the
#: plant FMU then ends the run (fmi2Discard) and the master reports "diverged at t".
DIVERGENCE_BOUND = 1e6


def make_plant(
    *, Ap: object, Bp: object, Lambda: float, theta_p: object,
    regressor: tuple[tuple[int, int], ...], disturbance: tuple[tuple[str, float, float], ...],
    d_scale: float = 1.0, max_step: float = 1e-3, tau_act: float = 0.0,
) -> PlantConfig:
    """Validate plant parameters; raises :class:`ParameterError` naming the bad one."""
    Ap_ = check_array("Ap", Ap, (N_P, N_P))
    n_p = N_P
    Bp_ = check_array("Bp", Bp, (n_p,))
    th = check_array("theta_p", theta_p, (len(regressor),))
    lam = check_scalar("Lambda", Lambda)
    if lam <= 0:
        raise ParameterError(f"Lambda: expected > 0, got {lam:g}")
    ds = check_scalar("d_scale", d_scale)
    hmax = check_max_step(max_step)
    tau = check_scalar("tau_act", tau_act, lo=0.0)
    if len(disturbance) != n_p:
        raise ParameterError(f"disturbance: expected {n_p} components, got {len(disturbance)}")
    return PlantConfig(
        Ap=tuple(tuple(float(v) for v in row) for row in Ap_), Bp=tuple(float(v) for v in Bp_),
        Lambda=lam, theta_p=tuple(float(v) for v in th), regressor=tuple(regressor),
        disturbance=tuple((k, float(a), float(w)) for k, a, w in disturbance), d_scale=ds,
        max_step=hmax, tau_act=tau,
    )


def initial_state(cfg: PlantConfig, xp0: Vec) -> Vec:
    """Plant state at t0: x_p(0), and the actuator at rest (delta = 0) when modelled."""
    return tuple(xp0) + ((0.0,) if cfg.tau_act > 0 else ())


def disturbance(cfg: PlantConfig, t: float) -> Vec:
    """d_p(t) scaled by d_scale (eq. 34: [0.02 cos 10t, 0.01 sin 5t, 0.05])."""
    out = []
    for kind, amp, omega in cfg.disturbance:
        if kind == "cos":
            out.append(cfg.d_scale * amp * math.cos(omega * t))
        elif kind == "sin":
            out.append(cfg.d_scale * amp * math.sin(omega * t))
        else:
            out.append(cfg.d_scale * amp)
    return tuple(out)


def derivatives(cfg: PlantConfig, t: float, xp: Vec, u: float) -> Vec:
    r"""Right-hand side of eq. 32 (the :func:`step` integrates it).

    .. math:: \dot x_p = A_p x_p + B_p (\Lambda u + \theta_p^T \Theta(x_p)) + d_p(t)

    With an actuator (tau_act > 0) the deflection delta (last state) replaces u
    and :math:`\dot\delta = (u - \delta) / \tau`.
    """
    tau = cfg.tau_act
    delta = xp[3] if tau > 0 else u
    d = disturbance(cfg, t)
    dx = _rhs(cfg.Ap, cfg.Bp, cfg.Lambda * delta, _terms(cfg), xp[0], xp[1], xp[2], d)
    return dx + ((u - delta) / tau,) if tau > 0 else dx


def _terms(cfg: PlantConfig) -> tuple[tuple[float, int, int], ...]:
    """theta_p^T Theta(x_p) as (weight, state index, power) terms (eq. 32)."""
    return tuple((c, i, p) for c, (i, p) in zip(cfg.theta_p, cfg.regressor, strict=True))


def _rhs(A: tuple[Vec, ...], B: Vec, lu: float, terms: tuple[tuple[float, int, int], ...],
         x1: float, x2: float, x3: float, d: Vec) -> Vec:
    """eq. 32 for the three states, with Lambda u (or Lambda delta) given as ``lu``."""
    x = (x1, x2, x3)
    acc = 0.0
    for c, i, p in terms:
        acc += c * x[i] ** p
    v = lu + acc
    (a11, a12, a13), (a21, a22, a23), (a31, a32, a33) = A
    return (a11 * x1 + a12 * x2 + a13 * x3 + B[0] * v + d[0],
            a21 * x1 + a22 * x2 + a23 * x3 + B[1] * v + d[1],
            a31 * x1 + a32 * x2 + a33 * x3 + B[2] * v + d[2])


def step(cfg: PlantConfig, t: float, xp: Vec, u: float, h: float) -> Vec:
    """Integrate eq. 32 over [t, t + h] with u held (classical RK4, equal substeps of at
    most ``max_step``; d_p is evaluated once per distinct stage time)."""
    m = substeps(h, cfg.max_step)
    A, B, lam, tau = cfg.Ap, cfg.Bp, cfg.Lambda, cfg.tau_act
    terms = _terms(cfg)
    act = tau > 0
    x1, x2, x3 = xp[0], xp[1], xp[2]
    dl = xp[3] if act else u  # the deflection acting on the aircraft
    dt = h / m
    hd = 0.5 * dt
    s6 = dt / 6.0
    for i in range(m):
        ti = t + i * dt
        d0, dm, d1 = disturbance(cfg, ti), disturbance(cfg, ti + hd), disturbance(cfg, ti + dt)
        k11, k12, k13 = _rhs(A, B, lam * dl, terms, x1, x2, x3, d0)
        k14 = (u - dl) / tau if act else 0.0
        y4 = dl + hd * k14
        k21, k22, k23 = _rhs(A, B, lam * y4, terms, x1 + hd * k11, x2 + hd * k12,
                             x3 + hd * k13, dm)
        k24 = (u - y4) / tau if act else 0.0
        y4 = dl + hd * k24
        k31, k32, k33 = _rhs(A, B, lam * y4, terms, x1 + hd * k21, x2 + hd * k22,
                             x3 + hd * k23, dm)
        k34 = (u - y4) / tau if act else 0.0
        y4 = dl + dt * k34
        k41, k42, k43 = _rhs(A, B, lam * y4, terms, x1 + dt * k31, x2 + dt * k32,
                             x3 + dt * k33, d1)
        x1 = x1 + s6 * (k11 + 2.0 * k21 + 2.0 * k31 + k41)
        x2 = x2 + s6 * (k12 + 2.0 * k22 + 2.0 * k32 + k42)
        x3 = x3 + s6 * (k13 + 2.0 * k23 + 2.0 * k33 + k43)
        if act:
            dl = dl + s6 * (k14 + 2.0 * k24 + 2.0 * k34 + (u - y4) / tau)
    return (x1, x2, x3, dl) if act else (x1, x2, x3)


def plant_from_model(plant_data: object, *, Lambda: float | None = None, d_scale: float = 1.0,
                     max_step: float = 1e-3, tau_act: float = 0.0) -> PlantConfig:
    """Build a :class:`PlantConfig` from :class:`racfmu.model.PlantData`."""
    p = plant_data
    return make_plant(
        Ap=p.Ap, Bp=p.Bp, Lambda=p.Lambda if Lambda is None else Lambda, theta_p=p.theta_p,
        regressor=p.regressor,
        disturbance=tuple((d.kind, d.amplitude, d.omega) for d in p.disturbance),
        d_scale=d_scale, max_step=max_step, tau_act=tau_act,
    )
