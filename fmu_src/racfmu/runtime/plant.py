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

import numpy as np

from racfmu.errors import ParameterError
from racfmu.runtime import linear
from racfmu.runtime.common import (
    Vec,
    check_array,
    check_max_step,
    check_scalar,
    regressor_values,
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


#: A plant state beyond this magnitude (rad, rad/s) means the closed loop diverged: the
#: plant FMU then ends the run (fmi2Discard) and the master reports "diverged at t".
DIVERGENCE_BOUND = 1e6


def make_plant(
    *, Ap: object, Bp: object, Lambda: float, theta_p: object,
    regressor: tuple[tuple[int, int], ...], disturbance: tuple[tuple[str, float, float], ...],
    d_scale: float = 1.0, max_step: float = 1e-3, tau_act: float = 0.0,
) -> PlantConfig:
    """Validate plant parameters; raises :class:`ParameterError` naming the bad one."""
    Ap_ = check_array("Ap", Ap, (3, 3) if np.ndim(Ap) != 2 else np.shape(Ap))
    n_p = Ap_.shape[0]
    if Ap_.shape != (n_p, n_p):
        raise ParameterError(f"Ap: expected a square matrix, got shape {Ap_.shape}")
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
    r"""Right-hand side of eq. 32.

    .. math:: \dot x_p = A_p x_p + B_p (\Lambda u + \theta_p^T \Theta(x_p)) + d_p(t)

    With an actuator (tau_act > 0) the deflection delta (last state) replaces u
    and :math:`\dot\delta = (u - \delta) / \tau`.
    """
    phi = regressor_values(cfg.regressor, xp)
    delta = xp[-1] if cfg.tau_act > 0 else u
    xs = xp[:-1] if cfg.tau_act > 0 else xp  # the aircraft's states (without delta)
    v = cfg.Lambda * delta + sum(a * b for a, b in zip(cfg.theta_p, phi, strict=True))
    d = disturbance(cfg, t)
    dx = tuple(
        sum(a * x for a, x in zip(row, xs, strict=True)) + b * v + di
        for row, b, di in zip(cfg.Ap, cfg.Bp, d, strict=True)
    )
    return dx + ((u - delta) / cfg.tau_act,) if cfg.tau_act > 0 else dx


def step(cfg: PlantConfig, t: float, xp: Vec, u: float, h: float) -> Vec:
    """Integrate eq. 32 over [t, t + h] with u held (RK4, equal substeps)."""
    return linear.rk4(lambda ti, x: derivatives(cfg, ti, x, u), t, xp, h,
                      substeps(h, cfg.max_step))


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
