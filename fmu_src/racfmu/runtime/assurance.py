"""Run-time assurance (RTA, not in the paper): a monitor that hands the aircraft to the
baseline controller before the adaptive controller loses it (the simplex architecture of
ASTM F3269-21).

The safe controller is the LQR-PI baseline (mode 0, eq. 7). Its safe set is an ellipsoid of
V(x) = (x - x*(r))^T P_s (x - x*(r)), with x = [x_p; x_e] (eq. 3) and x*(r) = -A_m^-1 B_r r
the baseline loop's equilibrium for a held command r (where u = 0 for every Lambda, so it
is the equilibrium of the whole Lambda range). ``racfmu design`` computes P_s and the
largest level c_max inside the envelope (:mod:`racfmu.design.envelope`).

At each communication point :func:`command` gives the u of the controller that flies and
:func:`advance` takes the monitor's decision at the step (it acts on u from the next point,
so that u depends on x_p alone, as without the monitor):

- from the active mode to the baseline when, in this order (the ``rta_reason`` codes,
  :data:`REASONS`): 1 V > V_trip; 2 u not finite; 3 lambda_hat or theta_hat beyond its
  projection bound v_max sqrt(1 + projection_eps); 4 |e| > e_max for longer than the dwell;
  5 u limited for longer than the dwell;
- back after the dwell, with V <= V_back and the baseline's u not limited, unless latched.
  The adaptive controller then starts again from x_m = x (e = 0) and zero estimates: what
  tripped the monitor is not flown again, and u has no jump.

While the baseline flies, x_e carries on (the baseline's own integrator, eq. 2), the
estimates are frozen (:func:`freeze`) and the adaptive and robust parts of u fade out
linearly over ``fade`` seconds (at once after a non-finite u). With the monitor on and no
switch, every output has the bits of the run without it.

Monitor state (flat tuple, :data:`MONITOR_SIZE` numbers, appended to the FMU state)::

    [active, reason, switches, t_e, t_sat, t_base, weight]

t_e and t_sat: how long |e| > e_max and u limited have lasted; t_base: the time since the
switch to the baseline; weight: the factor of the adaptive and robust parts of u (1 while
the active mode flies).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from operator import mul
from typing import NamedTuple

from racfmu.errors import ParameterError
from racfmu.runtime import core, linear
from racfmu.runtime.common import Vec, check_flag, check_limit, check_scalar, check_spd

#: ``rta_reason``: why the baseline flies (0: the active mode flies).
REASONS = {
    0: "the active mode flies",
    1: "V above rta_V_trip (the state leaves the baseline's safe set)",
    2: "u not finite",
    3: "an estimate beyond its projection bound",
    4: "|e| above rta_e_max for longer than rta_dwell",
    5: "u limited for longer than rta_dwell",
}
V_TRIP, NOT_FINITE, ESTIMATE, ERROR, SATURATED = 1, 2, 3, 4, 5

#: The monitor's state before the first point: the active mode flies, weight 1.
MONITOR_START: Vec = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0)
MONITOR_SIZE = len(MONITOR_START)


@dataclass(frozen=True)
class RtaConfig:
    """The monitor's numbers (validated by :func:`make_rta`).

    Attributes
    ----------
    enabled : bool
        ``rta``: the monitor switches (False: V is computed and reported, nothing else).
    P : tuple of tuple of float, (n, n)
        P_s of V(x).
    xr : tuple of float, length n
        x*(1) = -A_m^-1 B_r: the equilibrium per unit command.
    V_trip, V_back : float
        The levels of V to switch to the baseline above and back below (0 < V_back < V_trip).
    e_max : float
        Bound of |e| (Euclidean, as the dead zone's; inf: none).
    dwell : float
        [s] How long |e| > e_max or a limited u may last, and the least time on the baseline.
    fade : float
        [s] Time over which the adaptive and robust parts of u fade out (0: at once).
    latch : bool
        Stay on the baseline once switched.
    lambda_bound, theta_bound : float
        The projection bounds v_max sqrt(1 + projection_eps) of lambda_hat and theta_hat.
    """

    enabled: bool
    P: tuple[Vec, ...]
    xr: Vec
    V_trip: float
    V_back: float
    e_max: float
    dwell: float
    fade: float
    latch: bool
    lambda_bound: float
    theta_bound: float


def make_rta(cfg: core.ControllerConfig, *, rta: object, P_s: object, V_trip: float,
             V_back: float, e_max: float, dwell: float, fade: float,
             latch: object) -> RtaConfig:
    """Validate the monitor's parameters for the controller ``cfg`` (checked whether the
    monitor is on or not, as every parameter is).

    Raises
    ------
    ParameterError
        Naming the parameter, what was expected and what was given: P_s not symmetric
        positive definite, a level not > 0 or V_back >= V_trip, e_max not > 0, dwell or
        fade < 0, a flag not Boolean.
    """
    n = cfg.n
    P = check_spd("rta_P_s", P_s, n)
    trip = check_scalar("rta_V_trip", V_trip)
    back = check_scalar("rta_V_back", V_back)
    if not trip > 0:
        raise ParameterError(f"rta_V_trip: expected > 0, got {trip:g}")
    if not 0 < back < trip:
        raise ParameterError(f"rta_V_back: expected a value in (0, rta_V_trip = {trip:g}), "
                             f"got {back:g}")
    xr = linear.solve(cfg.Am, [(-b,) for b in cfg.Br])
    if xr is None:  # (A_m is Hurwitz, so this does not happen)
        raise ParameterError("Kx: expected an invertible A_m (x*(r) = -A_m^-1 B_r r)")
    m = cfg.mods
    root = math.sqrt(1.0 + m.projection_eps)
    return RtaConfig(
        enabled=check_flag("rta", rta), P=tuple(tuple(float(a) for a in row) for row in P),
        xr=tuple(row[0] for row in xr), V_trip=trip, V_back=back,
        e_max=check_limit("rta_e_max", e_max), dwell=check_scalar("rta_dwell", dwell, lo=0.0),
        fade=check_scalar("rta_fade", fade, lo=0.0), latch=check_flag("rta_latch", latch),
        lambda_bound=m.lambda_hat_max * root, theta_bound=m.theta_hat_max * root)


def lyapunov_value(rta: RtaConfig, x: Vec, r: float) -> float:
    """V(x) = (x - x*(r))^T P_s (x - x*(r)), x = [x_p; x_e] (the sums in the C twin's order)."""
    d = [a - r * b for a, b in zip(x, rta.xr, strict=True)]
    return sum([di * sum(map(mul, row, d)) for di, row in zip(d, rta.P, strict=True)])


def _norm(v: Vec) -> float:
    return math.sqrt(sum(a * a for a in v))


def weighted(cfg: core.ControllerConfig, state: Vec, xp: Vec, weight: float,
             u_prev: float | None, h_prev: float) -> core.ControlOutput:
    """The control law with the adaptive and robust parts times ``weight`` (the fade-out on
    the baseline): u = u_bl + w u_ad + w u_rc, then the limits of u (w = 0: u_bl alone,
    whatever the other parts are, non-finite ones included).
    """
    co = core.control(cfg, state, xp)
    if weight == 0.0:
        u_ad = u_rc = 0.0
    else:
        u_ad, u_rc = weight * co.u_ad, weight * co.u_rc
    u = co.u_bl + u_ad + u_rc
    if not cfg.mods.limited:
        return core.ControlOutput(u, co.u_bl, u_ad, u_rc, co.e, u, False)
    m = cfg.mods
    ul = core.limit(u, m.u_max, m.u_rate_max, u_prev, h_prev)
    return core.ControlOutput(ul, co.u_bl, u_ad, u_rc, co.e, u, ul != u)


def restart(cfg: core.ControllerConfig, state: Vec, xp: Vec) -> Vec:
    """The controller state as the adaptive controller takes over again: x_e kept, x_m = x
    (e = 0, :func:`racfmu.runtime.core.reference_from_plant`), every estimate 0 (mode 4: the
    predictor starts again).
    """
    s = core.reference_from_plant(state, xp)
    return (*s[: 1 + cfg.n], *(0.0,) * (cfg.state_size - 1 - cfg.n))


def freeze(cfg: core.ControllerConfig, before: Vec, after: Vec) -> Vec:
    """``after`` (the state a step made) with the estimates of ``before``: what the baseline
    keeps of the adaptive controller while it flies (x_e and x_m go on).
    """
    return (*after[: 1 + cfg.n], *before[1 + cfg.n :])


class Command(NamedTuple):
    """What the controller sends at a point (:func:`command`)."""

    #: the command and its parts as sent
    out: core.ControlOutput
    #: the active mode's own command at the point (what the monitor judges)
    active: core.ControlOutput
    #: V(x) at the point
    V: float
    #: the monitor as it stands at the point: the state kept at the last step, or the
    #: switch a non-finite u makes at once
    monitor: Vec


def command(cfg: core.ControllerConfig, rta: RtaConfig, monitor: Vec, state: Vec, r: float,
            xp: Vec, u_prev: float | None, h_prev: float) -> Command:
    """The command at a communication point under the monitor's state ``monitor``.

    The active mode's u while it flies, unless that u is not finite: then u_bl at once
    (the monitor's reason 2, kept at the step). On the baseline: u_bl + w (u_ad + u_rc), w
    the fading weight. u depends on the inputs x_p alone, as without the monitor (r only
    enters V and the decision at the step, :func:`advance`).

    Parameters
    ----------
    monitor : tuple of float
        The monitor's state kept at the last step (:data:`MONITOR_START` at the start).
    state : tuple of float
        The controller's state (:mod:`racfmu.runtime.core`).
    r, xp : float, tuple of float
        The command and the measured plant state at the point.
    u_prev, h_prev : float
        The command at the previous point and the time since (None, 0: none).
    """
    co = core.control(cfg, state, xp, u_prev, h_prev)
    V = lyapunov_value(rta, (*xp, state[0]), r)
    if not rta.enabled or not monitor[0] and math.isfinite(co.u_unlimited):
        return Command(co, co, V, monitor)
    if not monitor[0]:  # a non-finite u: the baseline at once
        mon = (1.0, float(NOT_FINITE), monitor[2] + 1.0, *monitor[3:6], 0.0)
        return Command(weighted(cfg, state, xp, 0.0, u_prev, h_prev), co, V, mon)
    return Command(weighted(cfg, state, xp, monitor[6], u_prev, h_prev), co, V, monitor)


def decide(cfg: core.ControllerConfig, rta: RtaConfig, sent: Command, state: Vec, xp: Vec,
           h: float, h_prev: float) -> tuple[Vec, Vec]:
    """The monitor's decision at the step from a point over h: the monitor's state for the
    next point and the controller state the step starts from.

    The active mode flying: |e| > e_max and a limited u count time (h_prev, the time since
    the last point); the first reason that holds (:data:`REASONS`) switches to the
    baseline, whose u from the next point on is u_bl + w (u_ad + u_rc) with w = 1 - h / fade
    (0 after a non-finite u). The baseline flying: w fades on; after the dwell, with
    V <= V_back and u not limited, and not latched, the active mode takes over again from
    :func:`restart`'s state.
    """
    active, reason, switches, t_e, t_sat, t_base, weight = sent.monitor
    if not rta.enabled:
        return sent.monitor, state
    if not active:
        co = sent.active
        t_e = t_e + h_prev if _norm(co.e) > rta.e_max else 0.0
        t_sat = t_sat + h_prev if co.limited else 0.0
        n = cfg.n
        why = 0
        if sent.V > rta.V_trip:
            why = V_TRIP
        elif cfg.mode in (core.MRAC, core.ROBUST, core.CRM) and (
                _norm(state[1 + n : 1 + 2 * n]) > rta.lambda_bound
                or _norm(state[1 + 2 * n : cfg.l1_offset]) > rta.theta_bound):
            why = ESTIMATE
        elif t_e > rta.dwell:
            why = ERROR
        elif t_sat > rta.dwell:
            why = SATURATED
        if not why:
            return (0.0, 0.0, switches, t_e, t_sat, 0.0, 1.0), state
        return (1.0, float(why), switches + 1.0, t_e, t_sat, h, _faded(rta, 1.0, h)), state
    # the baseline flies, since t_base
    if (not rta.latch and t_base >= rta.dwell and sent.V <= rta.V_back
            and not sent.out.limited):
        return (0.0, 0.0, switches, 0.0, 0.0, 0.0, 1.0), restart(cfg, state, xp)
    return (1.0, reason, switches, t_e, t_sat, t_base + h, _faded(rta, weight, h)), state


def _faded(rta: RtaConfig, weight: float, h: float) -> float:
    """The weight of the adaptive and robust parts h later: down by h / fade, at least 0."""
    return max(0.0, weight - h / rta.fade) if rta.fade > 0 else 0.0


def advance(cfg: core.ControllerConfig, rta: RtaConfig, sent: Command, state: Vec, r: float,
            xp: Vec, h: float, h_prev: float) -> tuple[Vec, Vec]:
    """The controller state and the monitor's state at t + h, from the point t where
    ``sent`` (:func:`command`) went out: the monitor's decision (:func:`decide`), then the
    controller's exact step (:func:`racfmu.runtime.core.step`) driven by the u sent, with
    the estimates frozen while the baseline flies (:func:`freeze`).
    """
    mon, s0 = decide(cfg, rta, sent, state, xp, h, h_prev)
    out = sent.out
    s1 = core.step(cfg, s0, r, xp, h, out.u_unlimited - out.u, out.u)
    return (freeze(cfg, s0, s1) if mon[0] else s1), mon


def check_monitor(monitor: Vec) -> str | None:
    """What is wrong with a monitor state read back (an FMU state), or None: active a flag,
    reason one of :data:`REASONS` (0 exactly when not active), switches a whole number,
    the times >= 0, weight in [0, 1].
    """
    if len(monitor) != MONITOR_SIZE:
        return f"expected {MONITOR_SIZE} numbers, got {len(monitor)}"
    active, reason, switches, t_e, t_sat, t_base, weight = monitor
    if active not in (0.0, 1.0) or reason not in REASONS or (reason == 0) != (active == 0):
        return f"expected active 0 or 1 and a reason 0-5 (0 exactly when not active), got " \
               f"{active:g}, {reason:g}"
    if not (switches >= 0 and switches == int(switches)):
        return f"expected a whole number of switches, got {switches:g}"
    if not (t_e >= 0 and t_sat >= 0 and t_base >= 0 and 0 <= weight <= 1):
        return "expected times >= 0 and a weight in [0, 1], got " \
               f"{t_e:g}, {t_sat:g}, {t_base:g}, {weight:g}"
    return None
