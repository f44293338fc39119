"""Aircraft short-period dynamics with uncertainties (eq. 1, 32-34).

Numpy and the standard library only; used by the ``AircraftShortPeriod`` FMU
and by the in-process simulator.

State x_p = [alpha (rad), theta (rad), q (rad/s)], input u = elevator
deflection (rad)::

    x_p' = A_p x_p + B_p (Lambda u + theta_p^T Theta(x_p)) + d_scale d_p(t)
"""

from __future__ import annotations

import math
import struct
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Any

from racfmu.errors import ParameterError
from racfmu.runtime.common import (
    Vec,
    check_array,
    check_limit,
    check_max_step,
    check_scalar,
    limit,
    none_as_inf,
    power,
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
    t_fail : float
        From the first communication point at or after t_fail [s] on, Lambda and
        theta_p are those of ``failed`` (inf: never). Not in the paper.
    u_limit, u_rate_limit : float
        The physical actuator's deflection [rad] and rate [rad/s] limits on u
        (:func:`actuate`; inf: none). Not in the paper.
    noise_std : tuple of float
        Standard deviation of the sensor noise on alpha, theta, q (:func:`sensor_noise`).
    noise_seed : int
        Seed of the noise (0 to 2^31 - 1).
    u_delay : float
        Transport delay of u [s] (:func:`delay_steps`): the plant acts on the command it
        received u_delay earlier, 0 before that; a whole number of communication steps.
        Not in the paper (the delay margin, ``racfmu margins``).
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
    t_fail: float = math.inf
    #: the plant from t_fail on (Lambda_fail, theta_p_fail), None when it never fails
    failed: PlantConfig | None = None
    u_limit: float = math.inf
    u_rate_limit: float = math.inf
    noise_std: Vec = (0.0, 0.0, 0.0)
    noise_seed: int = 0
    #: weight of a matched sin(alpha) term, B_p theta_sin sin(alpha) (not in the paper)
    theta_sin: float = 0.0
    #: transport delay of u [s] (not in the paper): see :func:`delay_steps`
    u_delay: float = 0.0
    #: the per-step functions built from these numbers (see :func:`_kernel`)
    kernel: dict[str, Callable[..., Vec]] = field(default_factory=dict, compare=False,
                                                  repr=False)

    @property
    def n_p(self) -> int:
        """Number of aircraft states (without the actuator)."""
        return len(self.Bp)


#: The short-period model's states: alpha, theta, q (eq. 33). The per-step path is written
#: out for them (about twice as fast as loops over a general n_p: 9.5 against 20 us a step,
#: measured when it was written).
N_P = 3

#: A plant state beyond this magnitude (rad, rad/s) means the closed loop diverged: the
#: plant FMU then ends the run (fmi2Discard) and the master reports "diverged at t".
DIVERGENCE_BOUND = 1e6

#: The longest transport delay of u, in communication steps (the plant keeps one command
#: per step: 4096 doubles of state).
MAX_DELAY_STEPS = 4096
#: The largest u_delay a plant takes [s].
MAX_DELAY = 10.0


#: How near a whole number of steps a delay must be, relative (the stop time's tolerance
#: in n_steps): within it the delay is that whole number, in both families.
DELAY_TOLERANCE = 1e-9


def delay_steps(u_delay: float, h: float, h_first: float) -> int:
    """The transport delay u_delay as m whole communication steps of h (0 without delay).

    The plant acts over [t_k, t_k + h] on the command u(t_{k-m}) it received m
    communication points earlier (0, the trim deflection, before t_m): exact for a
    delay that is a multiple of the step, which this requires (an interpolated delay
    would switch u inside a step).

    Parameters
    ----------
    u_delay : float
        The delay [s], >= 0.
    h : float
        This communication step [s].
    h_first : float
        The run's first communication step with a delay (0: this is the first): the
        steps must stay equal, or the kept commands would stand for other times.

    Raises
    ------
    ParameterError
        u_delay not a whole number of steps h (within :data:`DELAY_TOLERANCE`), more than
        :data:`MAX_DELAY_STEPS` steps, or h other than the first step.
    """
    if u_delay == 0.0:
        return 0
    if h_first > 0.0 and abs(h - h_first) > 1e-12 * h_first:
        raise ParameterError(f"u_delay: a transport delay needs a constant communication "
                             f"step: expected h = {h_first:.16g} s (the first step), got "
                             f"{h:.16g} s")
    m = math.floor(u_delay / h + 0.5)
    if m < 1 or abs(m * h - u_delay) > DELAY_TOLERANCE * u_delay:
        near = max(m, 1)  # (the nearest valid delay, exactly as it is accepted)
        steps = f"{near} step{'s' if near != 1 else ''}"
        raise ParameterError(f"u_delay: expected a whole number of communication steps of "
                             f"{h!r} s (within {DELAY_TOLERANCE:g} relative), e.g. "
                             f"{near * h!r} s ({steps}), got {u_delay!r} s "
                             f"({u_delay / h:.10g} steps)")
    if m > MAX_DELAY_STEPS:
        raise ParameterError(f"u_delay: expected at most {MAX_DELAY_STEPS} communication "
                             f"steps of {h:.6g} s, got {m} ({u_delay:.6g} s)")
    return m


def make_plant(
    *, Ap: object, Bp: object, Lambda: float, theta_p: object,
    regressor: tuple[tuple[int, int], ...], disturbance: tuple[tuple[str, float, float], ...],
    d_scale: float = 1.0, max_step: float = 1e-3, tau_act: float = 0.0,
    t_fail: float = math.inf, Lambda_fail: float | None = None, theta_p_fail: object = None,
    u_limit: float = math.inf, u_rate_limit: float = math.inf,
    noise_std: object = (0.0, 0.0, 0.0), noise_seed: int = 0, theta_sin: float = 0.0,
    u_delay: float = 0.0,
) -> PlantConfig:
    """Validate plant parameters; raises :class:`ParameterError` naming the bad one.

    ``Lambda_fail`` and ``theta_p_fail`` default to Lambda and theta_p (a failure that
    changes nothing).
    """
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
    tf = none_as_inf(t_fail)
    if math.isnan(tf) or tf == -math.inf:
        raise ParameterError(f"t_fail: expected a time in s (inf: never), got {tf:g}")
    lam_f = lam if Lambda_fail is None else check_scalar("Lambda_fail", Lambda_fail)
    if lam_f <= 0:
        raise ParameterError(f"Lambda_fail: expected > 0, got {lam_f:g}")
    th_f = th if theta_p_fail is None else check_array("theta_p_fail", theta_p_fail,
                                                       (len(regressor),))
    noise = check_array("noise_std", noise_std, (n_p,))
    for i, v in enumerate(noise):
        if v < 0:
            raise ParameterError(f"noise_std[{i + 1}]: expected >= 0, got {v:g}")
    if isinstance(noise_seed, bool) or int(noise_seed) != noise_seed or \
            not 0 <= int(noise_seed) < 2**31:
        raise ParameterError(f"noise_seed: expected an integer in [0, 2^31 - 1], got "
                             f"{noise_seed}")
    ud = check_scalar("u_delay", u_delay, lo=0.0)
    if ud > MAX_DELAY:
        raise ParameterError(f"u_delay: expected a delay in [0, {MAX_DELAY:g}] s, got {ud:g}")
    cfg = PlantConfig(
        Ap=tuple(tuple(float(v) for v in row) for row in Ap_), Bp=tuple(float(v) for v in Bp_),
        Lambda=lam, theta_p=tuple(float(v) for v in th), regressor=tuple(regressor),
        disturbance=tuple((k, float(a), float(w)) for k, a, w in disturbance), d_scale=ds,
        max_step=hmax, tau_act=tau, u_limit=check_limit("u_limit", u_limit),
        u_rate_limit=check_limit("u_rate_limit", u_rate_limit),
        noise_std=tuple(float(v) for v in noise), noise_seed=int(noise_seed),
        theta_sin=check_scalar("theta_sin", theta_sin), u_delay=ud,
    )
    if tf == math.inf:
        return cfg
    failed = replace(cfg, Lambda=lam_f, theta_p=tuple(float(v) for v in th_f), kernel={})
    return replace(cfg, t_fail=tf, failed=failed, kernel={})


def initial_state(cfg: PlantConfig, xp0: Vec) -> Vec:
    """Plant state at t0: x_p(0), and the actuator at rest (delta = 0) when modelled."""
    return tuple(xp0) + ((0.0,) if cfg.tau_act > 0 else ())


def _kernel(cfg: PlantConfig) -> dict[str, Callable[..., Vec]]:
    """d_p(t) and the right-hand side of eq. 32 as closures over the configuration's numbers
    (built once per configuration: the per-step path reads no attribute and no tuple).
    """
    k = cfg.kernel
    if k:
        return k
    funcs = {"cos": math.cos, "sin": math.sin}
    comps = tuple((cfg.d_scale * amp, omega, funcs.get(kind))
                  for kind, amp, omega in cfg.disturbance)
    (d1a, d1w, d1f), (d2a, d2w, d2f), (d3a, d3w, d3f) = comps

    def dist(t: float) -> Vec:
        return (d1a * d1f(d1w * t) if d1f else d1a, d2a * d2f(d2w * t) if d2f else d2a,
                d3a * d3f(d3w * t) if d3f else d3a)

    terms = tuple((c, i, p) for c, (i, p) in zip(cfg.theta_p, cfg.regressor, strict=True))
    (a11, a12, a13), (a21, a22, a23), (a31, a32, a33) = cfg.Ap
    b1, b2, b3 = cfg.Bp

    ts = cfg.theta_sin
    sin = math.sin

    def rhs(lu: float, x1: float, x2: float, x3: float, d: Vec) -> Vec:
        """Eq. 32 for the three states, with Lambda u (or Lambda delta) given as ``lu``."""
        x = (x1, x2, x3)
        acc = 0.0
        for c, i, p in terms:
            acc += c * power(x[i], p)
        if ts:  # (beyond the paper: a matched term outside the span of its Theta)
            acc += ts * sin(x1)
        v = lu + acc
        return (a11 * x1 + a12 * x2 + a13 * x3 + b1 * v + d[0],
                a21 * x1 + a22 * x2 + a23 * x3 + b2 * v + d[1],
                a31 * x1 + a32 * x2 + a33 * x3 + b3 * v + d[2])

    k.update(dist=dist, rhs=rhs)
    return k


def disturbance(cfg: PlantConfig, t: float) -> Vec:
    """d_p(t) scaled by d_scale (eq. 34: [0.02 cos 10t, 0.01 sin 5t, 0.05])."""
    return _kernel(cfg)["dist"](t)


def derivatives(cfg: PlantConfig, t: float, xp: Vec, u: float) -> Vec:
    r"""Right-hand side of eq. 32 (the :func:`step` integrates it).

    .. math:: \dot x_p = A_p x_p + B_p (\Lambda u + \theta_p^T \Theta(x_p)) + d_p(t)

    With an actuator (tau_act > 0) the deflection delta (last state) replaces u
    and :math:`\dot\delta = (u - \delta) / \tau`.
    """
    tau = cfg.tau_act
    delta = xp[3] if tau > 0 else u
    k = _kernel(cfg)
    dx = k["rhs"](cfg.Lambda * delta, xp[0], xp[1], xp[2], k["dist"](t))
    return dx + ((u - delta) / tau,) if tau > 0 else dx


def jacobian(cfg: PlantConfig, xp: Vec) -> tuple[tuple[Vec, ...], Vec]:
    r"""The exact Jacobian of :func:`derivatives` (eq. 32) in x_p and in u.

    .. math:: \frac{\partial f}{\partial x_p} = A_p + B_p \frac{\partial}{\partial x_p}
              \left(\theta_p^T \Theta(x_p)\right), \qquad
              \frac{\partial f}{\partial u} = B_p \Lambda

    With an actuator (tau_act > 0) the state carries delta: column 4 is B_p Lambda, row 4
    is (0, 0, 0, -1 / tau) and d f / d u = (0, 0, 0, 1 / tau). d_p(t) does not depend on
    x_p or u, so neither does the Jacobian on t. The native plant's ``model_me_jacobian``
    is the same function (the same operations in the same order: the same bits).

    Parameters
    ----------
    cfg : PlantConfig
        The plant acting (``cfg.failed`` after t_fail).
    xp : sequence of float
        The state (3, or 4 with the actuator).

    Returns
    -------
    dfdx : tuple of tuple
        n x n, row i the gradient of x_p[i]'.
    dfdu : tuple
        n, the derivative in the deflection u acts with (u after the actuator's limits).

    Examples
    --------
    >>> cfg = make_plant(Ap=[[0, 1, 0], [0, 0, 1], [0, 0, 0]], Bp=[0, 0, 1], Lambda=2.0,
    ...                  theta_p=[3.0], regressor=((0, 2),), disturbance=(("const", 0, 0),) * 3)
    >>> dfdx, dfdu = jacobian(cfg, (0.5, 0.0, 0.0))
    >>> dfdx[2], dfdu
    ((3.0, 0.0, 0.0), (0.0, 0.0, 2.0))
    """
    g = [0.0, 0.0, 0.0]  # the gradient of theta_p^T Theta(x_p) (+ theta_sin sin alpha)
    for c, (i, p) in zip(cfg.theta_p, cfg.regressor, strict=True):
        if p:  # (a constant basis function has none)
            g[i] += c * p * power(xp[i], p - 1)
    if cfg.theta_sin:
        g[0] += cfg.theta_sin * math.cos(xp[0])
    tau = cfg.tau_act
    act = tau > 0
    rows = []
    for i in range(N_P):
        b = cfg.Bp[i]
        row = [cfg.Ap[i][j] + b * g[j] for j in range(N_P)]
        if act:
            row.append(b * cfg.Lambda)
        rows.append(tuple(row))
    if not act:
        return tuple(rows), tuple(b * cfg.Lambda for b in cfg.Bp)
    rows.append((0.0, 0.0, 0.0, -1.0 / tau))
    return tuple(rows), (0.0, 0.0, 0.0, 1.0 / tau)


def step(cfg: PlantConfig, t: float, xp: Vec, u: float, h: float) -> Vec:
    """Integrate eq. 32 over [t, t + h] with u held (classical RK4, equal substeps of at
    most ``max_step``; d_p is evaluated once per distinct stage time). From t_fail on the
    failed plant's Lambda and theta_p act.

    The actuator lag (tau_act > 0) is integrated exactly: with u held it is
    delta(s) = u + (delta_0 - u) e^(-s / tau) over a substep, and the aircraft's RK4 stages
    take that value at their times. Any tau_act >= 0 is stable at any step (an explicit RK4
    of the lag diverges for h / tau > 2.78).
    """
    if cfg.failed is not None and t >= cfg.t_fail - 1e-9 * max(1.0, abs(cfg.t_fail)):
        cfg = cfg.failed  # (a step starting at t_fail, to round-off, is after the failure)
    m = substeps(h, cfg.max_step)
    lam, tau = cfg.Lambda, cfg.tau_act
    k = _kernel(cfg)
    rhs, dist = k["rhs"], k["dist"]
    act = tau > 0
    x1, x2, x3 = xp[0], xp[1], xp[2]
    dl = xp[3] if act else u  # the deflection acting on the aircraft
    dt = h / m
    hd = 0.5 * dt
    s6 = dt / 6.0
    if act:  # the lag is linear: over a substep it decays exactly, e^(-s/tau), to u
        e_half, e_full = math.exp(-hd / tau), math.exp(-dt / tau)
    for i in range(m):
        ti = t + i * dt
        dm = dist(ti + hd)
        k11, k12, k13 = rhs(lam * dl, x1, x2, x3, dist(ti))
        if act:  # (RK4 for the aircraft, fed the actuator's exact value at each stage time)
            lm = lam * (u + (dl - u) * e_half)
            k21, k22, k23 = rhs(lm, x1 + hd * k11, x2 + hd * k12, x3 + hd * k13, dm)
            k31, k32, k33 = rhs(lm, x1 + hd * k21, x2 + hd * k22, x3 + hd * k23, dm)
            dl = u + (dl - u) * e_full
            k41, k42, k43 = rhs(lam * dl, x1 + dt * k31, x2 + dt * k32, x3 + dt * k33,
                                dist(ti + dt))
        else:
            lu = lam * u
            k21, k22, k23 = rhs(lu, x1 + hd * k11, x2 + hd * k12, x3 + hd * k13, dm)
            k31, k32, k33 = rhs(lu, x1 + hd * k21, x2 + hd * k22, x3 + hd * k23, dm)
            k41, k42, k43 = rhs(lu, x1 + dt * k31, x2 + dt * k32, x3 + dt * k33, dist(ti + dt))
        x1 = x1 + s6 * (k11 + 2.0 * k21 + 2.0 * k31 + k41)
        x2 = x2 + s6 * (k12 + 2.0 * k22 + 2.0 * k32 + k42)
        x3 = x3 + s6 * (k13 + 2.0 * k23 + 2.0 * k33 + k43)
    return (x1, x2, x3, dl) if act else (x1, x2, x3)


def actuate(cfg: PlantConfig, u: float, u_prev: float | None, h_prev: float) -> float:
    """The deflection the physical actuator delivers for the command u: within +-u_limit and
    within u_rate_limit h_prev of its previous value u_prev (None: no previous point).
    """
    if cfg.u_limit == math.inf and cfg.u_rate_limit == math.inf:
        return u  # (the paper's plant: no limits, nothing to compute per step)
    return limit(u, cfg.u_limit, cfg.u_rate_limit, u_prev, h_prev)


_M64 = (1 << 64) - 1


def _mix(x: int) -> int:
    """splitmix64's finalizer: a bijective scramble of 64-bit integers."""
    x = (x + 0x9E3779B97F4A7C15) & _M64
    x = ((x ^ (x >> 30)) * 0xBF58476D1CE4E5B9) & _M64
    x = ((x ^ (x >> 27)) * 0x94D049BB133111EB) & _M64
    return x ^ (x >> 31)


def sensor_noise(cfg: PlantConfig, t: float) -> Vec:
    """Noise on the measured alpha, theta, q at time t: normal, std ``noise_std``, a pure
    function of (noise_seed, t, channel) (counter-based, so a reset, a restored state or
    another run at the same communication points gives the same noise).
    """
    if not any(cfg.noise_std):
        return (0.0, 0.0, 0.0)
    tb = struct.unpack("<Q", struct.pack("<d", float(t)))[0]
    out = []
    for ch, std in enumerate(cfg.noise_std):
        k1 = _mix(_mix(_mix(cfg.noise_seed) ^ tb) ^ ch)
        k2 = _mix(k1)
        u1 = ((k1 >> 11) + 0.5) / 2.0**53  # in (0, 1)
        u2 = (k2 >> 11) / 2.0**53
        out.append(std * math.sqrt(-2.0 * math.log(u1)) * math.cos(2.0 * math.pi * u2))
    return tuple(out)


def measure(cfg: PlantConfig, xp: Vec, t: float) -> Vec:
    """The measured alpha, theta, q at time t: the plant state (without the actuator) plus
    the sensor noise (:func:`sensor_noise`; none by default).
    """
    y = tuple(xp[:N_P])
    if not any(cfg.noise_std):
        return y
    return tuple([a + b for a, b in zip(y, sensor_noise(cfg, t), strict=True)])


def plant_from_model(plant_data: Any, *, Lambda: float | None = None, d_scale: float = 1.0,
                     max_step: float = 1e-3, tau_act: float = 0.0) -> PlantConfig:
    """Build a :class:`PlantConfig` from :class:`racfmu.model.PlantData`."""
    p = plant_data
    return make_plant(
        Ap=p.Ap, Bp=p.Bp, Lambda=p.Lambda if Lambda is None else Lambda, theta_p=p.theta_p,
        regressor=p.regressor,
        disturbance=tuple((d.kind, d.amplitude, d.omega) for d in p.disturbance),
        d_scale=d_scale, max_step=max_step, tau_act=tau_act,
    )
