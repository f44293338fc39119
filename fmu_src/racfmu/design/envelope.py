"""The safe controller's envelope for run-time assurance (not in the paper).

The baseline loop (mode 0, u = K_x^T x, eq. 7) of the augmented plant (eq. 4) with the
control effectiveness Lambda anywhere in the design's range is x' = (A + Lambda B K_x^T) x,
affine in Lambda: a matrix P_s with

    A_i^T P_s + P_s A_i <= -2 a P_s   at both ends Lambda_i of the range

makes V(x) = x^T P_s x decrease at least as e^(-2 a t) for every Lambda in it (a common
Lyapunov function). The envelope is a set of slabs |f_j^T x| <= b_j: |alpha| <= alpha_max,
|theta - r| <= theta_max - r_max (so |theta| <= theta_max for commands up to r_max) and
|u| = |K_x^T x| <= u_max. :func:`safe_envelope` takes the ellipsoid of largest volume
(cvxpy, log det of Q = P_s^-1 / c) inside them that the LMI keeps invariant, and c_max, the
largest level of V inside every slab: c_max = min_j b_j^2 / (f_j^T P_s^-1 f_j) (closed form).
:func:`check_envelope` then flies the baseline loop of the core and the plant's RK4 from
points on the ellipsoid's boundary (:mod:`racfmu.study.simulate`'s loop, one step at a time).

What this covers: the linear model (eq. 4) with the baseline, Lambda in the range and the
state measured exactly. The matched nonlinearity theta_p^T Theta(x) (eq. 32), d_p(t)
(eq. 34), the actuator and the sampling are not in the LMI; the simulation with the
plant's theta_p and its step shows what they do there, it does not prove it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from racfmu.runtime.linear import Augmented

#: Decay rate a of V [1/s] the LMI asks for: a margin of strictness (the ellipsoid is
#: invariant with room left for the sampling and the nonlinear term).
DECAY = 0.05
#: The envelope the issue states: |alpha|, |theta| <= 30 deg; commands up to 5 deg (the
#: paper's square wave); |u| <= 30 deg (the GTM's elevator travel) [rad].
ALPHA_MAX = math.radians(30.0)
THETA_MAX = math.radians(30.0)
R_MAX = math.radians(5.0)
U_MAX = math.radians(30.0)
#: The monitor's levels as fractions of c_max: to the baseline above V_trip (half-way, so
#: that the baseline can still recover inside the envelope), back below V_back.
TRIP_FRACTION = 0.5
BACK_FRACTION = 0.25


@dataclass(frozen=True)
class Envelope:
    """The safe set of the baseline loop (:func:`safe_envelope`).

    Attributes
    ----------
    P_s : ndarray, shape (n, n)
    c_max : float
        The largest level of V = x^T P_s x inside every slab.
    limits : dict of str to float
        The slabs' bounds b_j by name (alpha, theta - r, u) [rad].
    levels : dict of str to float
        c_j = b_j^2 / (f_j^T P_s^-1 f_j) of each slab (c_max is the least).
    decay : float
        The decay rate a the LMI holds at both ends of the Lambda range.
    lmi_margin : float
        The largest eigenvalue of A_i^T P_s + P_s A_i + 2 a P_s over the ends (< 0).
    """

    P_s: np.ndarray
    c_max: float
    limits: dict[str, float]
    levels: dict[str, float]
    decay: float
    lmi_margin: float

    @property
    def V_trip(self) -> float:
        """The level the monitor switches to the baseline above."""
        return TRIP_FRACTION * self.c_max

    @property
    def V_back(self) -> float:
        """The level below which the adaptive controller may take over again."""
        return BACK_FRACTION * self.c_max


def _slabs(Kx: np.ndarray) -> dict[str, tuple[np.ndarray, float]]:
    n = len(Kx)
    e = np.eye(n)
    return {"alpha": (e[0], ALPHA_MAX), "theta - r": (e[1], THETA_MAX - R_MAX),
            "u": (np.asarray(Kx, float), U_MAX)}


def levels(P_s: np.ndarray, Kx: np.ndarray) -> dict[str, float]:
    """The largest level of V = x^T P_s x inside each slab |f^T x| <= b: b^2 / (f^T P_s^-1 f)
    (the maximum of f^T x over the ellipsoid x^T P_s x <= c is sqrt(c f^T P_s^-1 f)).
    """
    return {k: float(b * b / (f @ np.linalg.solve(P_s, f)))
            for k, (f, b) in _slabs(Kx).items()}


def safe_envelope(aug: Augmented, Kx: np.ndarray, Lambda_range: tuple[float, float],
                  settings: Any, solver: str | None = None) -> Envelope:
    """P_s and c_max of the baseline loop over the Lambda range (module docstring), the LMI
    solved as the design's other SDPs are (:func:`racfmu.design.hinf._solve`: design.toml's
    solver and tolerances, or ``solver``).

    Raises
    ------
    racfmu.errors.DesignInfeasible
        The LMI has no solution (no common Lyapunov function with decay :data:`DECAY`).
    """
    import cvxpy as cp

    from racfmu.design import hinf

    A, B, K = np.asarray(aug.A, float), np.ravel(aug.B).astype(float), np.asarray(Kx, float)
    n = len(K)
    ends = sorted(set(Lambda_range))
    Q = cp.Variable((n, n), symmetric=True)
    cons = [Q >> 1e-9 * np.eye(n)]
    for lam in ends:
        Acl = A + lam * np.outer(B, K)
        cons.append(Acl @ Q + Q @ Acl.T + 2 * DECAY * Q << -1e-9 * np.eye(n))
    cons += [f @ Q @ f <= b * b for f, b in _slabs(K).values()]
    prob = cp.Problem(cp.Maximize(cp.log_det(Q)), cons)
    hinf._solve(prob, settings, "the baseline's safe set (run-time assurance)", solver)
    P = np.linalg.inv(Q.value)
    P = 0.5 * (P + P.T)
    margin = max(float(np.linalg.eigvalsh(
        (A + lam * np.outer(B, K)).T @ P + P @ (A + lam * np.outer(B, K)) + 2 * DECAY * P).max())
        for lam in ends)
    lv = levels(P, K)
    return Envelope(P_s=P, c_max=min(lv.values()),
                    limits={k: b for k, (_, b) in _slabs(K).items()}, levels=lv,
                    decay=DECAY, lmi_margin=margin)


#: The check's flight from each boundary point: 10 s at 10 ms.
CHECK_TIME, CHECK_STEP = 10.0, 0.01


def boundary_points(P_s: np.ndarray, c: float, count: int = 12, seed: int = 0) -> np.ndarray:
    """Points with x^T P_s x = c: +- the principal axes, then random directions."""
    w, U = np.linalg.eigh(P_s)
    pts = [s * U[:, i] * math.sqrt(c / w[i]) for i in range(len(w)) for s in (1, -1)]
    rng = np.random.default_rng(seed)
    for _ in range(max(0, count - len(pts))):
        d = rng.standard_normal(len(w))
        pts.append(d * math.sqrt(c / (d @ P_s @ d)))
    return np.array(pts)


def check_envelope(env: Envelope, plant_data: Any, Kx: np.ndarray,
                   Lambda_range: tuple[float, float]) -> dict[str, Any]:
    """Fly the baseline loop (the core's mode 0 and the plant's RK4, r = 0, d_p = 0) from
    points on the boundary V = c_max, at both ends of the Lambda range, linear (theta_p = 0)
    and with the plant's theta_p (eq. 32).

    Returns
    -------
    dict
        For ``linear`` and ``nonlinear``: the largest V(t) / c_max after the start, the largest
        |alpha|, |theta| and |u| over each slab's bound, and the runs; ``holds``: the linear
        runs stayed inside (V <= c_max, every slab).
    """
    from racfmu.runtime import assurance, core, plant

    pts = boundary_points(env.P_s, env.c_max)
    n_p = len(plant_data.states)
    out: dict[str, Any] = {"points": len(pts), "time": CHECK_TIME, "step": CHECK_STEP}
    steps = round(CHECK_TIME / CHECK_STEP)
    ctl = core.make_controller(Ap=plant_data.Ap, Bp=plant_data.Bp, Cp=plant_data.Cp, Kx=Kx,
                               Krc=np.zeros(len(Kx)), rho_lambda=0.0, rho_theta=0.0,
                               mode=core.BASELINE, regressor=tuple(plant_data.regressor))
    rta = assurance.make_rta(ctl, rta=False, P_s=env.P_s, V_trip=env.V_trip,
                             V_back=env.V_back, e_max=math.inf, dwell=0.0, fade=0.0,
                             latch=False)
    b_a, b_t, b_u = env.limits["alpha"], env.limits["theta - r"], env.limits["u"]
    for kind in ("linear", "nonlinear"):
        worst = {"V": 0.0, "alpha": 0.0, "theta - r": 0.0, "u": 0.0}
        for lam in sorted(set(Lambda_range)):
            theta = tuple(plant_data.theta_p) if kind == "nonlinear" else (0.0,) * len(
                plant_data.theta_p)
            pc = plant.make_plant(Ap=plant_data.Ap, Bp=plant_data.Bp, Lambda=lam,
                                  theta_p=theta, regressor=tuple(plant_data.regressor),
                                  disturbance=tuple((d.kind, d.amplitude, d.omega)
                                                    for d in plant_data.disturbance),
                                  d_scale=0.0, max_step=CHECK_STEP)
            for x0 in pts:
                xp = tuple(float(v) for v in x0[:n_p])
                s = (float(x0[n_p]), *core.initial_state(ctl)[1:])
                v_max = a_max = t_max = u_max = 0.0
                for k in range(steps):
                    co = core.control(ctl, s, xp)
                    if k:  # (the start is on the boundary)
                        v_max = max(v_max, assurance.lyapunov_value(rta, (*xp, s[0]), 0.0))
                    a_max, t_max = max(a_max, abs(xp[0])), max(t_max, abs(xp[1]))
                    u_max = max(u_max, abs(co.u))
                    s = core.step(ctl, s, 0.0, xp, CHECK_STEP)
                    xp = plant.step(pc, k * CHECK_STEP, xp, co.u, CHECK_STEP)
                for key, v in (("V", v_max / env.c_max), ("alpha", a_max / b_a),
                               ("theta - r", t_max / b_t), ("u", u_max / b_u)):
                    worst[key] = max(worst[key], v)
        out[kind] = worst
    out["holds"] = all(v <= 1.0 + 1e-9 for v in out["linear"].values())
    return out
