"""The runtime's parameter checks at their boundaries, and the noise generator's bits.

The mutants that survived ``make mutation`` in ``runtime/`` were mostly the
checks of :func:`racfmu.runtime.plant.make_plant` and :func:`racfmu.runtime.core.make_mods`
(a boundary moved, a message changed: the FMU tests see them, the fast in-process tests did
not) and the hash constants of the sensor noise. These tests call the in-process API on
each side of every boundary and compare each message in full; the noise is checked against
splitmix64's published outputs (Vigna's reference code, seed 0), which our code did not
produce, and against Box-Muller computed here from them.

No equation of the paper is checked here: these are the options beyond it (DESIGN §10) and
the checks of the interface contract (DESIGN §3).
"""

from __future__ import annotations

import math
import re
import struct

import pytest
from racfmu.errors import ParameterError
from racfmu.runtime import core, plant


def _base(model, **kw):
    p = model.plant
    base = dict(Ap=p.Ap, Bp=p.Bp, Lambda=1.0, theta_p=p.theta_p, regressor=p.regressor,
                disturbance=tuple((d.kind, d.amplitude, d.omega) for d in p.disturbance))
    return {**base, **kw}


def _refused(message: str, make, **kw) -> None:
    with pytest.raises(ParameterError) as info:
        make(**kw)
    assert str(info.value) == message


# ------------------------------------------------------------------ make_plant
@pytest.mark.parametrize(("kw", "message"), [
    ({"Lambda": 0.0}, "Lambda: expected > 0, got 0"),
    ({"Lambda": -0.5}, "Lambda: expected > 0, got -0.5"),
    ({"Lambda_fail": 0.0}, "Lambda_fail: expected > 0, got 0"),
    ({"Lambda_fail": -1.0}, "Lambda_fail: expected > 0, got -1"),
    ({"t_fail": math.nan}, "t_fail: expected a time in s (inf: never), got nan"),
    ({"t_fail": -math.inf}, "t_fail: expected a time in s (inf: never), got -inf"),
    ({"noise_std": (0.0, -1e-9, 0.0)}, "noise_std[2]: expected >= 0, got -1e-09"),
    ({"noise_std": (-1.0, 0.0, 0.0)}, "noise_std[1]: expected >= 0, got -1"),
    ({"noise_std": (0.0, 0.0, -2.0)}, "noise_std[3]: expected >= 0, got -2"),
    ({"noise_seed": -1}, "noise_seed: expected an integer in [0, 2^31 - 1], got -1"),
    ({"noise_seed": 2**31}, "noise_seed: expected an integer in [0, 2^31 - 1], got 2147483648"),
    ({"noise_seed": 1.5}, "noise_seed: expected an integer in [0, 2^31 - 1], got 1.5"),
    ({"noise_seed": True}, "noise_seed: expected an integer in [0, 2^31 - 1], got True"),
    ({"u_delay": -1e-3}, "u_delay: expected >= 0, got -0.001"),
    ({"u_delay": 10.5}, "u_delay: expected a delay in [0, 10] s, got 10.5"),
    ({"u_delay": math.nan}, "u_delay: expected a finite number, got nan"),
])
def test_make_plant_refuses_with_the_whole_message(model, kw, message):
    base = _base(model)
    base.update(kw)
    _refused(message, plant.make_plant, **base)


def test_make_plant_refuses_a_disturbance_of_the_wrong_length(model):
    base = _base(model)
    base["disturbance"] = base["disturbance"][:2]
    _refused("disturbance: expected 3 components, got 2", plant.make_plant, **base)


def test_make_plant_accepts_each_boundary_and_keeps_the_values(model):
    cfg = plant.make_plant(**_base(model, Lambda_fail=1e-300, t_fail=-1e300,
                                   noise_std=(0.0, 0.0, 0.0), noise_seed=2**31 - 1,
                                   tau_act=0.0, d_scale=0.0, theta_sin=-0.25))
    assert cfg.Lambda == 1.0 and cfg.noise_seed == 2**31 - 1 and cfg.d_scale == 0.0
    assert cfg.t_fail == -1e300 and cfg.failed is not None
    assert cfg.failed.Lambda == 1e-300 and cfg.failed.theta_p == cfg.theta_p
    assert cfg.theta_sin == -0.25 and cfg.tau_act == 0.0
    zero = plant.make_plant(**_base(model, noise_seed=0, Lambda=1e-300))
    assert zero.noise_seed == 0 and zero.Lambda == 1e-300
    assert zero.t_fail == math.inf and zero.failed is None


def test_make_plant_failure_takes_the_failed_values(model):
    th = (0.5, -0.25)
    cfg = plant.make_plant(**_base(model, t_fail=5.0, Lambda_fail=0.4, theta_p_fail=th))
    assert cfg.t_fail == 5.0 and cfg.failed.Lambda == 0.4 and cfg.failed.theta_p == th
    assert cfg.Lambda == 1.0 and cfg.theta_p == tuple(float(v) for v in model.plant.theta_p)
    assert cfg.failed.failed is None and cfg.failed.t_fail == math.inf
    # the failed plant is the same plant otherwise
    assert (cfg.failed.Ap, cfg.failed.Bp, cfg.failed.disturbance) == (cfg.Ap, cfg.Bp,
                                                                      cfg.disturbance)


def test_make_plant_stores_floats(model):
    cfg = plant.make_plant(**_base(model, noise_std=(1, 2, 3), noise_seed=5.0))
    assert cfg.noise_std == (1.0, 2.0, 3.0) and all(type(v) is float for v in cfg.noise_std)
    assert cfg.noise_seed == 5 and type(cfg.noise_seed) is int
    assert all(type(v) is float for row in cfg.Ap for v in row)
    assert all(type(a) is float and type(w) is float for _, a, w in cfg.disturbance)


# ------------------------------------------------------------------ make_mods
@pytest.mark.parametrize(("kw", "message"), [
    ({"projection_eps": 0.0}, "projection_eps: expected a value in (0, 1], got 0"),
    ({"projection_eps": 1.0000001}, "projection_eps: expected a value in (0, 1], got 1"),
    ({"projection_eps": -0.5}, "projection_eps: expected a value in (0, 1], got -0.5"),
    ({"lambda_hat_max": 0.0}, "lambda_hat_max: expected > 0, got 0"),
    ({"theta_hat_max": -1.0}, "theta_hat_max: expected > 0, got -1"),
    ({"theta_hat_max": 0.0}, "theta_hat_max: expected > 0, got 0"),
])
def test_make_mods_refuses_with_the_whole_message(kw, message):
    _refused(message, core.make_mods, **kw)


@pytest.mark.parametrize("name", ["sigma_mod", "e_mod", "dead_zone"])
def test_make_mods_leakage_and_dead_zone_are_non_negative(name):
    with pytest.raises(ParameterError, match=rf"^{name}: expected >= 0"):
        core.make_mods(**{name: -1e-12})
    assert getattr(core.make_mods(**{name: 0.0}), name) == 0.0
    assert getattr(core.make_mods(**{name: 2.5}), name) == 2.5


def test_make_mods_keeps_every_value():
    m = core.make_mods(projection=True, lambda_hat_max=3.0, theta_hat_max=4.0,
                       projection_eps=1.0, sigma_mod=0.1, e_mod=0.2, dead_zone=0.3,
                       u_max=0.4, u_rate_max=0.5, anti_windup=False)
    assert (m.projection, m.lambda_hat_max, m.theta_hat_max, m.projection_eps, m.sigma_mod,
            m.e_mod, m.dead_zone, m.u_max, m.u_rate_max, m.anti_windup) == (
        True, 3.0, 4.0, 1.0, 0.1, 0.2, 0.3, 0.4, 0.5, False)
    d = core.make_mods()
    assert (d.projection, d.lambda_hat_max, d.theta_hat_max, d.projection_eps, d.sigma_mod,
            d.e_mod, d.dead_zone, d.u_max, d.u_rate_max, d.anti_windup) == (
        False, 10.0, 10.0, 0.1, 0.0, 0.0, 0.0, math.inf, math.inf, True)
    assert not d.law_modified and not d.limited
    assert core.make_mods(u_rate_max=1.0).limited and core.make_mods(u_max=1.0).limited
    assert core.make_mods(sigma_mod=0.1).law_modified
    assert core.make_mods(e_mod=0.1).law_modified
    assert core.make_mods(dead_zone=0.1).law_modified
    assert core.make_mods(projection=True).law_modified


# ------------------------------------------------------------------ the noise's bits
#: splitmix64 (Vigna, https://prng.di.unimi.it/splitmix64.c) from state 0: its first three
#: outputs, as published with the reference implementation.
SPLITMIX64_SEED0 = (0xE220A8397B1DCDAF, 0x6E789E6AA1B965F4, 0x06C45D188009454F)
GOLDEN = 0x9E3779B97F4A7C15


def test_mix_is_splitmix64():
    """_mix(x) is splitmix64's output for state x (the state advances by the golden gamma
    first), so from state 0 it gives the published sequence."""
    state = 0
    for want in SPLITMIX64_SEED0:
        assert plant._mix(state) == want
        state = (state + GOLDEN) % 2**64


def _box_muller(seed: int, t: float, ch: int, std: float) -> float:
    """The noise's definition, written again from the docstring of sensor_noise: two
    uniforms from the counter (seed, bits of t, channel), Box-Muller's cosine branch."""
    mix = plant._mix
    tb = struct.unpack("<Q", struct.pack("<d", t))[0]
    k1 = mix(mix(mix(seed) ^ tb) ^ ch)
    u1 = ((k1 >> 11) + 0.5) / 2**53
    u2 = (mix(k1) >> 11) / 2**53
    return std * math.sqrt(-2 * math.log(u1)) * math.cos(2 * math.pi * u2)


def test_sensor_noise_is_box_muller_of_the_counter(model):
    cfg = plant.make_plant(**_base(model, noise_std=(1e-3, 2e-3, 0.5), noise_seed=7))
    for t in (0.0, 0.001, 1.5, 120.0):
        got = plant.sensor_noise(cfg, t)
        want = tuple(_box_muller(7, t, ch, s) for ch, s in enumerate(cfg.noise_std))
        assert got == want


#: sensor_noise(seed 7, std (1e-3, 2e-3, 0.5)) at t = 0 and t = 1 ms, as repr: the golden
#: sequence. Campaigns and reproductions with noise depend on these bits (a change of the
#: generator must be deliberate: update these and say so in the change).
GOLDEN_NOISE = {
    0.0: ("0.00046993073348374956", "0.0005432933209768221", "0.754792018161677"),
    0.001: ("0.0023626071838480146", "0.0016227645358390594", "0.8312356021217717"),
}


def test_sensor_noise_golden_sequence(model):
    cfg = plant.make_plant(**_base(model, noise_std=(1e-3, 2e-3, 0.5), noise_seed=7))
    for t, want in GOLDEN_NOISE.items():
        assert tuple(map(repr, plant.sensor_noise(cfg, t))) == want, t


def test_no_noise_is_exactly_zero_and_measure_adds_it(model):
    quiet = plant.make_plant(**_base(model))
    assert plant.sensor_noise(quiet, 3.0) == (0.0, 0.0, 0.0)
    assert plant.measure(quiet, (0.1, 0.2, 0.3), 3.0) == (0.1, 0.2, 0.3)
    noisy = plant.make_plant(**_base(model, noise_std=(0.0, 1e-3, 0.0), noise_seed=1))
    n = plant.sensor_noise(noisy, 3.0)
    assert n[0] == 0.0 and n[2] == 0.0 and n[1] != 0.0
    y = plant.measure(noisy, (0.1, 0.2, 0.3), 3.0)
    assert y == (0.1 + n[0], 0.2 + n[1], 0.3 + n[2])
    assert re.fullmatch(r"-?\d\.\d+e-0\d", f"{n[1]:.3e}")


# ------------------------------------------------------------------ every name in its message
@pytest.mark.parametrize("name", ["Lambda_fail", "theta_sin", "d_scale", "tau_act"])
def test_make_plant_names_a_non_finite_scalar(model, name):
    with pytest.raises(ParameterError) as info:
        plant.make_plant(**_base(model, **{name: math.nan}))
    assert str(info.value) == f"{name}: expected a finite number, got nan"


@pytest.mark.parametrize("name", ["u_limit", "u_rate_limit"])
def test_make_plant_names_a_bad_limit(model, name):
    with pytest.raises(ParameterError) as info:
        plant.make_plant(**_base(model, **{name: 0.0}))
    assert str(info.value) == f"{name}: expected > 0 (inf: none), got 0"


@pytest.mark.parametrize(("name", "value", "shape"), [
    ("noise_std", (0.0, 0.0), "(3,)"), ("theta_p_fail", (1.0,), "(2,)")])
def test_make_plant_names_an_array_of_the_wrong_shape(model, name, value, shape):
    with pytest.raises(ParameterError) as info:
        plant.make_plant(**_base(model, t_fail=1.0, **{name: value}))
    assert str(info.value).startswith(f"{name}: expected shape {shape}, got")


@pytest.mark.parametrize("name", ["projection_eps", "lambda_hat_max", "theta_hat_max"])
def test_make_mods_names_a_non_finite_value(name):
    with pytest.raises(ParameterError) as info:
        core.make_mods(**{name: math.nan})
    assert str(info.value) == f"{name}: expected a finite number, got nan"


@pytest.mark.parametrize("name", ["projection", "anti_windup"])
def test_make_mods_names_a_bad_flag(name):
    with pytest.raises(ParameterError) as info:
        core.make_mods(**{name: 2})
    assert str(info.value).startswith(f"{name}: expected true or false")


def test_the_defaults_of_make_plant(model):
    cfg = plant.make_plant(**_base(model))
    assert (cfg.noise_seed, cfg.noise_std, cfg.theta_sin, cfg.tau_act, cfg.d_scale,
            cfg.max_step, cfg.u_limit, cfg.u_rate_limit) == (
        0, (0.0, 0.0, 0.0), 0.0, 0.0, 1.0, 1e-3, math.inf, math.inf)
    assert plant.initial_state(cfg, (0.1, 0.2, 0.3)) == (0.1, 0.2, 0.3)  # no actuator state
    lag = plant.make_plant(**_base(model, tau_act=0.02))
    assert plant.initial_state(lag, (0.1, 0.2, 0.3)) == (0.1, 0.2, 0.3, 0.0)


# ------------------------------------------------------------------ the failure, in process
def test_the_failed_plant_acts_from_t_fail_on(model):
    """plant.step from t_fail on (to a round-off of 1e-9 max(1, t_fail)) is the failed
    plant's step, bit for bit; before it the nominal plant's. The two configurations do not
    share their per-step functions (each has its own Lambda)."""
    t_fail, lam_f, th_f = 5.0, 0.4, (0.5, -0.25)
    cfg = plant.make_plant(**_base(model, t_fail=t_fail, Lambda_fail=lam_f, theta_p_fail=th_f))
    nominal = plant.make_plant(**_base(model))
    failed = plant.make_plant(**_base(model, Lambda=lam_f, theta_p=th_f))
    x, u, h = (0.05, 0.02, -0.01), 0.1, 1e-3
    assert plant.step(cfg, 0.0, x, u, h) == plant.step(nominal, 0.0, x, u, h)
    tol = 1e-9 * t_fail
    for t, after in ((t_fail - 2 * tol, False), (t_fail - 0.5 * tol, True), (t_fail, True),
                     (t_fail + 1.0, True), (t_fail - 1e-3, False)):
        want = plant.step(failed if after else nominal, t, x, u, h)
        assert plant.step(cfg, t, x, u, h) == want, t
    assert plant.step(nominal, 1e9, x, u, h) == plant.step(nominal, 1e9, x, u, h)
    assert plant.step(cfg, t_fail, x, u, h) != plant.step(nominal, t_fail, x, u, h)


def test_a_failure_below_one_second_uses_an_absolute_tolerance(model):
    """max(1, |t_fail|): near t = 0 the round-off allowance is 1e-9 s, not 1e-9 t_fail."""
    cfg = plant.make_plant(**_base(model, t_fail=1e-3, Lambda_fail=0.4))
    failed = plant.make_plant(**_base(model, Lambda=0.4))
    nominal = plant.make_plant(**_base(model))
    x = (0.05, 0.02, -0.01)
    assert plant.step(cfg, 1e-3 - 5e-10, x, 0.1, 1e-3) == \
        plant.step(failed, 1e-3 - 5e-10, x, 0.1, 1e-3)
    assert plant.step(cfg, 1e-3 - 2e-9, x, 0.1, 1e-3) == \
        plant.step(nominal, 1e-3 - 2e-9, x, 0.1, 1e-3)


def test_theta_sin_adds_the_matched_sine(model):
    """B_p theta_sin sin(alpha) (beyond the paper): the derivative changes by exactly that."""
    base = plant.make_plant(**_base(model))
    with_sin = plant.make_plant(**_base(model, theta_sin=0.3))
    x = (0.2, 0.0, 0.0)
    d0 = plant.derivatives(base, 0.0, x, 0.0)
    d1 = plant.derivatives(with_sin, 0.0, x, 0.0)
    bp = [float(v) for v in model.plant.Bp]
    for i in range(3):
        assert d1[i] - d0[i] == pytest.approx(bp[i] * 0.3 * math.sin(0.2), rel=1e-12, abs=0)
    assert plant.step(with_sin, 0.0, x, 0.0, 1e-3) != plant.step(base, 0.0, x, 0.0, 1e-3)


@pytest.mark.parametrize(("kw", "limited"), [({"u_limit": 0.1}, True),
                                             ({"u_rate_limit": 1.0}, True), ({}, False)])
def test_one_actuator_limit_alone_acts(model, kw, limited):
    cfg = plant.make_plant(**_base(model, **kw))
    got = plant.actuate(cfg, 0.5, 0.0, 0.01)
    assert (got != 0.5) is limited
    if "u_limit" in kw:
        assert got == 0.1
    if "u_rate_limit" in kw:
        assert got == pytest.approx(0.01)


def test_sensor_noise_at_negative_times(model):
    """A master may start before 0: the counter takes t's 64 bits unsigned (as the native
    FMU's uint64_t), so a negative time gives noise like any other."""
    cfg = plant.make_plant(**_base(model, noise_std=(1.0, 1.0, 1.0), noise_seed=3))
    for t in (-1.5, -1e-3):
        assert plant.sensor_noise(cfg, t) == tuple(_box_muller(3, t, ch, 1.0)
                                                   for ch in range(3))


# ------------------------------------------------------------------ the controller's step
def _controller(model, **kw):
    p, d = model.plant, model.design
    base = dict(Ap=p.Ap, Bp=p.Bp, Cp=p.Cp, Kx=d.Kx_paper, Krc=d.Krc_paper, rho_lambda=10.0,
                rho_theta=10.0, regressor=p.regressor)
    return core.make_controller(**{**base, **kw})


def test_projection_with_vmax_other_than_one():
    """Proj with vmax = 2 (the test of test_robustness uses vmax = 1, where vmax^2 = vmax):
    f = (|v|^2 - vmax^2) / (eps vmax^2) computed here by hand."""
    vmax, eps = 2.0, 0.5
    v0, dv = (2.2, 0.0), [0.1, 0.05]
    f = (2.2**2 - 4.0) / (0.5 * 4.0)  # 0.42
    assert core._project(v0, dv, vmax, eps) == pytest.approx(
        [2.2 + 0.1 * (1 - f), 0.05], abs=1e-15)


def test_crm_gain_acts_in_crm_mode_only(model):
    """l (the CRM gain, eq. of the closed-loop reference model) enters the reference model
    in mode 3 only: in robust MRAC a crm_gain changes nothing, in CRM it does."""
    state = core.initial_state(_controller(model))
    xp, r, h = (0.05, 0.03, -0.02), 0.1, 1e-3
    robust = [core.step(_controller(model, mode=core.ROBUST, crm_gain=g), state, r, xp, h)
              for g in (0.0, 10.0)]
    assert robust[0] == robust[1]
    crm = [core.step(_controller(model, mode=core.CRM, crm_gain=g), state, r, xp, h)
           for g in (0.0, 10.0)]
    assert crm[0] != crm[1]


def test_the_integral_state_gains_c_h_in_every_branch(model):
    """x_e(t + h) = x_e + (r - C x_p) h (eq. 2) whatever the adaptive law does: plain, in the
    dead zone, with leakage, with projection."""
    xp, r, h = (0.05, 0.03, -0.02), 0.1, 1e-3
    c = r - sum(a * b for a, b in zip(model.plant.Cp.ravel(), xp, strict=True))
    for mods in (core.make_mods(), core.make_mods(dead_zone=10.0),
                 core.make_mods(sigma_mod=0.5), core.make_mods(projection=True)):
        cfg = _controller(model, mods=mods)
        state = (0.25, *core.initial_state(cfg)[1:])
        assert core.step(cfg, state, r, xp, h)[0] == pytest.approx(0.25 + c * h, abs=1e-17)


def test_the_dead_zone_includes_its_boundary(model):
    """|e| <= dead_zone: no adaptation (the boundary itself included)."""
    xp, r, h = (0.3, 0.4, 0.0), 0.0, 1e-3
    cfg0 = _controller(model)
    state = core.initial_state(cfg0)
    e = math.sqrt(0.3**2 + 0.4**2)  # x_m = 0, x_e = 0: |e| = |x_p|
    n = cfg0.n
    inside = core.step(_controller(model, mods=core.make_mods(dead_zone=e)), state, r, xp, h)
    assert inside[1 + n:] == state[1 + n:]
    outside = core.step(_controller(model, mods=core.make_mods(dead_zone=e * (1 - 1e-12))),
                        state, r, xp, h)
    assert outside[1 + n:] != state[1 + n:]


def test_anti_windup_freezes_the_integrator_while_it_pushes_u_out(model):
    """Hedging (hedge = u_unlimited - u != 0, anti_windup on): x_e stops where integrating
    would push u further into the limit, and the reference model is hedged; off, or with
    hedge = 0, the step is the plain one."""
    xp, r, h = (0.0, 0.0, 0.0), 1.0, 1e-3  # c = r - theta = 1 > 0
    on = _controller(model, mods=core.make_mods(u_max=0.01))
    off = _controller(model, mods=core.make_mods(u_max=0.01, anti_windup=False))
    state = core.initial_state(on)
    plain = core.step(on, state, r, xp, h)
    assert core.step(on, state, r, xp, h, hedge=0.0) == plain
    assert core.step(off, state, r, xp, h, hedge=0.5) == core.step(off, state, r, xp, h)
    dudxe = on.Kx[-1] + state[2 * on.n] + on.Krc[-1]
    hedged = core.step(on, state, r, xp, h, hedge=math.copysign(0.5, dudxe))
    assert hedged[0] == state[0]  # frozen
    assert hedged[1:1 + on.n] != plain[1:1 + on.n]  # the reference model is hedged
    other = core.step(on, state, r, xp, h, hedge=-math.copysign(0.5, dudxe))
    assert other[0] == plain[0]  # integrating pulls u back in: x_e integrates


def test_control_without_limits_says_so_and_rate_limit_needs_the_time(model):
    cfg = _controller(model)
    state = core.initial_state(cfg)
    out = core.control(cfg, state, (0.05, 0.03, -0.02))
    assert out.limited is False and out.u == out.u_unlimited
    rated = _controller(model, mods=core.make_mods(u_rate_max=1.0))
    # h_prev defaults to 0: no time has passed, so the rate limit does not apply (limit())
    free = core.control(rated, state, (0.05, 0.03, -0.02), u_prev=0.0)
    assert free.u == free.u_unlimited and free.limited is False
    held = core.control(rated, state, (0.05, 0.03, -0.02), u_prev=0.0, h_prev=1e-3)
    assert held.u == pytest.approx(1e-3) and held.limited is True


def test_make_controller_checks_p_at_its_boundaries(model):
    """P symmetric to 1e-9 max(1, max|P|) (the boundary itself passes) and positive
    definite; each refusal names P and what it found."""
    eye = [[float(i == j) for j in range(4)] for i in range(4)]
    at = [row[:] for row in eye]
    at[0][1] = 1e-9  # |P - P^T| = 1e-9 exactly, max|P| = 1: accepted
    assert _controller(model, P=at).P[0][1] == 1e-9
    over = [row[:] for row in eye]
    over[0][1] = 1.5e-9
    with pytest.raises(ParameterError) as info:
        _controller(model, P=over)
    assert str(info.value) == "P: expected a symmetric matrix, got P != P^T"
    indefinite = [row[:] for row in eye]
    indefinite[3][3] = -0.5
    with pytest.raises(ParameterError) as info:
        _controller(model, P=indefinite)
    assert str(info.value) == "P: expected positive definite, got smallest eigenvalue -0.5"
    small = [row[:] for row in eye]
    small[2][2] = 0.25  # positive definite with every eigenvalue below 1
    assert _controller(model, P=small).P[2][2] == 0.25


def test_a_kx_that_is_not_hurwitz_is_named_with_the_real_parts(model):
    import numpy as np
    from racfmu.runtime import linear

    p = model.plant
    aug = linear.augment(p.Ap, p.Bp, p.Cp)
    kx = np.zeros(4)
    Am = aug.A + aug.B @ kx.reshape(1, -1)
    re = sorted(round(float(v), 6) for v in np.linalg.eigvals(Am).real)
    with pytest.raises(ParameterError) as info:
        linear.reference_matrix(aug, kx)
    assert str(info.value) == (f"Kx: expected A_m = A + B Kx^T Hurwitz, got eigenvalue real "
                               f"parts {re} for Kx = {kx.tolist()}")


def test_the_actuator_state_in_the_derivatives(model):
    """With tau_act > 0 the deflection delta (the fourth state) drives the aircraft and
    delta' = (u - delta) / tau (the lag, beyond the paper)."""
    lag = plant.make_plant(**_base(model, tau_act=0.05))
    ideal = plant.make_plant(**_base(model))
    x = (0.02, 0.01, -0.03)
    d = plant.derivatives(lag, 0.3, (*x, 0.2), 0.7)
    assert d[3] == pytest.approx((0.7 - 0.2) / 0.05, rel=1e-15)
    assert d[:3] == plant.derivatives(ideal, 0.3, x, 0.2)  # delta, not u, acts
    assert len(plant.derivatives(ideal, 0.3, x, 0.7)) == 3


@pytest.mark.parametrize("mode", [core.ROBUST, core.CRM])
def test_hedge_map_against_quadrature(model, mode):
    """A unit hedge held over h (anti-windup): x_m' = (A_m - l I) x_m - B (x = 0, x_m(0) = 0)
    gives x_m(h), W_0 = int_0^h -PB^T x_m dt and W_1 = int_0^h t (-PB^T x_m) dt, here by
    scipy's quadrature of the matrix exponential (not the augmented exponential of the
    runtime). The CRM gain is set in every mode and only CRM's reference model may use it;
    two steps are asked for in turn (each its own entry of the cache)."""
    import numpy as np
    from scipy.integrate import quad
    from scipy.linalg import expm

    cfg = _controller(model, mode=mode, crm_gain=4.0)
    n = cfg.n
    F = np.array(cfg.Am) - (4.0 if mode == core.CRM else 0.0) * np.eye(n)
    B, PB = np.array(cfg.B), np.array(cfg.PB)

    def xm(t: float) -> np.ndarray:
        return np.array([-quad(lambda s, i=i: (expm(F * s) @ B)[i], 0.0, t,
                               epsabs=1e-15, epsrel=1e-12)[0] for i in range(n)])

    def w(t: float) -> float:
        return float(-PB @ xm(t))

    rows = {}
    for h in (0.01, 0.004):
        w0 = quad(w, 0.0, h, epsabs=1e-16, epsrel=1e-10)[0]
        w1 = quad(lambda t: t * w(t), 0.0, h, epsabs=1e-18, epsrel=1e-10)[0]
        core.step_map(cfg, h)  # the paper's map of the same h, cached first (another entry)
        row = core.hedge_map(cfg, h)
        assert row[:n] == pytest.approx(list(xm(h)), rel=1e-9, abs=1e-15)
        assert row[n] == pytest.approx(w0, rel=1e-7)
        assert row[n + 1] == pytest.approx(w1, rel=1e-7)
        rows[h] = row
    assert core.hedge_map(cfg, 0.01) == rows[0.01]  # (cached: the same again)


def test_the_limited_command_keeps_its_parts(model):
    """When a limit acts, u changes and u_bl, u_ad, u_rc and e are still the law's."""
    free = _controller(model)
    limited = _controller(model, mods=core.make_mods(u_max=1e-3))
    state = core.initial_state(free)
    xp = (0.05, 0.03, -0.02)
    a, b = core.control(free, state, xp), core.control(limited, state, xp)
    assert b.limited and b.u == 1e-3 * math.copysign(1.0, a.u)
    assert (b.u_bl, b.u_ad, b.u_rc, b.e, b.u_unlimited) == (a.u_bl, a.u_ad, a.u_rc, a.e, a.u)


# ------------------------------------------------------------------ u_delay
@pytest.mark.parametrize(("u_delay", "h", "h_first", "m"), [
    (0.0, 0.001, 0.0, 0), (0.0, 0.001, 0.002, 0),  # no delay: any step, no check
    (0.003, 0.001, 0.0, 3), (0.015, 0.001, 0.001, 15), (0.02, 0.02, 0.0, 1),
    (4.096, 0.001, 0.0, 4096),  # the most slots
    (0.003 * (1 + 5e-10), 0.001, 0.0, 3),  # within 1e-9 relative of a multiple
])
def test_delay_steps(u_delay, h, h_first, m):
    """u_delay as whole communication steps (the plant's transport delay of u)."""
    assert plant.delay_steps(u_delay, h, h_first) == m
    assert plant.MAX_DELAY_STEPS == 4096 and plant.MAX_DELAY == 10.0


@pytest.mark.parametrize(("u_delay", "h", "h_first", "message"), [
    (0.0055, 0.001, 0.0, "u_delay: expected a whole number of communication steps of 0.001 s "
     "(within 1e-09 relative), e.g. 0.006 s (6 steps), got 0.0055 s (5.5 steps)"),
    # (a refusal never shows a number that looks valid: the delay as given, every digit)
    (0.003 * (1 + 3e-9), 0.001, 0.0, "u_delay: expected a whole number of communication "
     "steps of 0.001 s (within 1e-09 relative), e.g. 0.003 s (3 steps), got "
     "0.003000000009 s (3.000000009 steps)"),
    (0.005 + 1e-10, 0.001, 0.0, "u_delay: expected a whole number of communication steps of "
     "0.001 s (within 1e-09 relative), e.g. 0.005 s (5 steps), got 0.0050000001 s "
     "(5.0000001 steps)"),
    (0.0004, 0.001, 0.0, "u_delay: expected a whole number of communication steps of 0.001 s "
     "(within 1e-09 relative), e.g. 0.001 s (1 step), got 0.0004 s (0.4 steps)"),
    (4.097, 0.001, 0.0, "u_delay: expected at most 4096 communication steps of 0.001 s, got "
     "4097 (4.097 s)"),
    (0.004, 0.002, 0.001, "u_delay: a transport delay needs a constant communication step: "
     "expected h = 0.001 s (the first step), got 0.002 s"),
    (0.004, 0.001 * (1 + 2e-12), 0.001, "u_delay: a transport delay needs a constant "
     "communication step: expected h = 0.001 s (the first step), got 0.001000000000002 s"),
])
def test_delay_steps_refuses(u_delay, h, h_first, message):
    with pytest.raises(ParameterError) as info:
        plant.delay_steps(u_delay, h, h_first)
    assert str(info.value) == message


def test_make_plant_keeps_u_delay(model):
    assert plant.make_plant(**_base(model, u_delay=0.25)).u_delay == 0.25
    assert plant.make_plant(**_base(model, u_delay=10.0)).u_delay == 10.0
    assert plant.make_plant(**_base(model)).u_delay == 0.0


# ------------------------------------------------------------------ survivors of make mutation
def test_the_hedge_enters_the_adaptive_law_through_w0_and_w1(model):
    """Hedging adds v_h times the hedge map's [W_0, W_1] (checked against quadrature above)
    to the step's integrals, so the last lambda_hat moves by -rho_lambda (x_e dW_0 + c dW_1)
    (eq. 10) more than without it: x_e = 0 isolates the c W_1 term, x_e != 0 adds W_0's."""
    n = 4
    cfg = _controller(model, mode=core.MRAC, mods=core.make_mods(u_max=0.01))
    h, v = 1e-3, -0.3
    row = core.hedge_map(cfg, h)
    for xe, r in ((0.0, 1.0), (0.2, -0.5)):
        state = (xe, *core.initial_state(cfg)[1:])
        xp = (0.01, 0.02, -0.01)
        c = r - sum(a * b for a, b in zip(cfg.Cp, xp, strict=True))
        # (a hedge of the sign that lets x_e integrate: the plain step's c stays)
        dudxe = cfg.Kx[-1] + state[2 * n]
        v_in = -abs(v) if dudxe * c > 0 else abs(v)
        plain, hedged = core.step(cfg, state, r, xp, h), core.step(cfg, state, r, xp, h, v_in)
        d_lam = hedged[2 * n] - plain[2 * n]
        want = -cfg.rho_lambda * (xe * row[n] + c * row[n + 1]) * v_in
        assert d_lam == pytest.approx(want, rel=1e-9, abs=1e-18), (xe, r)
        assert abs(want) > 1e-12


def test_lyapunov_default_is_the_identity_right_hand_side():
    """lyapunov_solve(A_m) solves A_m^T P + P A_m = -I (q = 1 by default), checked here."""
    import numpy as np
    from racfmu.runtime import linear

    Am = np.array([[-1.0, 2.0], [0.0, -3.0]])
    P = linear.lyapunov_solve(Am)
    assert np.allclose(Am.T @ P + P @ Am, -np.eye(2), atol=1e-12)


def test_a_non_hurwitz_am_is_named_with_its_eigenvalues(model):
    """The whole message: the real parts rounded to 6 digits, and the Kx given."""
    import numpy as np
    from racfmu.errors import NotHurwitzError
    from racfmu.runtime import linear

    aug = linear.augment(np.array([[1.0 / 3.0]]), np.array([1.0]), np.array([1.0]))
    with pytest.raises(NotHurwitzError) as info:
        linear.reference_matrix(aug, np.array([0.0, 0.0]))
    assert str(info.value) == ("Kx: expected A_m = A + B Kx^T Hurwitz, got eigenvalue real "
                               "parts [0.0, 0.333333] for Kx = [0.0, 0.0]")


def test_plant_derivatives_read_every_state(model):
    """eq. 32 by hand for a plant whose A_p has no zero column (theta enters alpha' and q'),
    so that every state's place in the right-hand side counts."""
    Ap = ((-1.0, 0.3, 1.0), (0.2, -0.5, 1.0), (-2.0, 0.7, -1.5))
    p = model.plant
    cfg = plant.make_plant(**_base(model, Ap=Ap, Lambda=0.8, d_scale=0.0))
    xp, u = (0.05, -0.02, 0.03), 0.01
    got = plant.derivatives(cfg, 0.0, xp, u)
    reg = sum(w * xp[i] ** a for w, (i, a) in zip(cfg.theta_p, p.regressor, strict=True))
    want = [sum(Ap[i][j] * xp[j] for j in range(3)) + cfg.Bp[i] * (0.8 * u + reg)
            for i in range(3)]
    assert list(got) == pytest.approx(want, rel=1e-12)


def test_the_failed_plant_has_its_own_kernel_whichever_runs_first(model):
    """The nominal and the failed plant each build their per-step functions from their own
    numbers: stepping the nominal one first must not hand its kernel to the failed one."""
    th = tuple(3.0 * w for w in model.plant.theta_p)
    cfg = plant.make_plant(**_base(model, t_fail=1.0, Lambda_fail=0.4, theta_p_fail=th))
    fresh = plant.make_plant(**_base(model, Lambda=0.4, theta_p=th))
    xp, h = (0.05, 0.0, 0.02), 1e-3
    plant.step(cfg, 0.0, xp, 0.01, h)  # the nominal plant first
    assert plant.step(cfg, 2.0, xp, 0.01, h) == plant.step(fresh, 2.0, xp, 0.01, h)
    assert plant.step(cfg, 0.0, xp, 0.01, h) != plant.step(fresh, 0.0, xp, 0.01, h)


# ------------------------------------------------------------------ mode 4's elimination
def test_solve_against_numpy_and_its_pivoting():
    """linear.solve (L1's Phi(h)^-1 e^{A_s h}): random systems against numpy's LAPACK to
    1e-12; a column whose largest entry sits above the diagonal (a search that looked above
    would swap a used pivot row back); a zero diagonal whose only pivot is the next row; a
    singular and a non-finite system give None."""
    import numpy as np
    from racfmu.runtime import linear

    rng = np.random.default_rng(3)
    for n in (1, 4, 6):
        A = rng.normal(size=(n, n)) + n * np.eye(n)
        B = rng.normal(size=(n, 2))
        X = np.array(linear.solve([tuple(r) for r in A], [tuple(r) for r in B]))
        np.testing.assert_allclose(X, np.linalg.solve(A, B), rtol=1e-12, atol=1e-14)
    above = [(1.0, 9.0, 0.0), (2.0, 1.0, 1.0), (0.5, 0.1, 3.0)]
    rhs = [(1.0,), (2.0,), (3.0,)]
    np.testing.assert_allclose(np.ravel(linear.solve(above, rhs)),
                               np.linalg.solve(np.array(above), np.ravel(rhs)), rtol=1e-13)
    next_row = [(0.0, 2.0, 0.0), (3.0, 0.0, 1.0), (0.0, 0.0, 4.0)]
    np.testing.assert_allclose(np.ravel(linear.solve(next_row, rhs)),
                               np.linalg.solve(np.array(next_row), np.ravel(rhs)), rtol=1e-13)
    assert linear.solve([(1.0, 2.0), (2.0, 4.0)], [(1.0,), (0.0,)]) is None
    assert linear.solve([(1.0, 0.0), (0.0, 1e-300)], [(1.0,), (1e300,)]) is None  # inf


def test_conditional_integration_follows_du_dxe_in_every_mode(model):
    """The anti-windup's rule (x_e frozen while hedge * du/dx_e * c > 0) with du/dx_e of
    each mode's control law: K_x[4] (baseline, L1), + lambda_hat[4] (MRAC, CRM), + K_rc[4]
    (robust MRAC). lambda_hat[4] is set so that du/dx_e changes sign between modes, and to
    -K_x[4] (du/dx_e = 0 exactly: no freeze); small numbers (|hedge du/dx_e c| << 1); c = 0
    (nothing to freeze). The hedged reference model is the plain one plus the hedge map's
    column times the hedge, exactly."""
    h, hedge = 1e-3, 2e-3
    xp = (0.0, -0.05, 0.0)  # c = r - theta
    for lam4, r in ((1.0, 0.0), (-model.design.Kx_paper[-1], 0.0), (1.0, 0.05), (1.0, -0.05)):
        for mode in (core.BASELINE, core.MRAC, core.ROBUST, core.CRM, core.L1):
            cfg = _controller(model, mode=mode, crm_gain=3.0 if mode == core.CRM else 0.0,
                              mods=core.make_mods(u_max=0.01))
            state = list(core.initial_state(cfg))
            state[0] = 0.2
            state[2 * cfg.n] = lam4
            state = tuple(state)
            c = r - xp[1]
            dudxe = cfg.Kx[-1] + (lam4 if mode in (core.MRAC, core.CRM, core.ROBUST) else 0.0) \
                + (cfg.Krc[-1] if mode == core.ROBUST else 0.0)
            assert abs(hedge * dudxe * c) < 0.1
            got = core.step(cfg, state, r, xp, h, hedge=hedge)
            frozen = hedge * dudxe * c > 0
            assert got[0] == (state[0] if frozen else state[0] + c * h), (mode, lam4, r)
            plain = core.step(cfg, state, r, xp, h) if not frozen else None
            if plain is not None:
                hv = core.hedge_map(cfg, h)
                assert list(got[1 : 1 + cfg.n]) == [a + b * hedge for a, b in
                                                    zip(plain[1 : 1 + cfg.n], hv, strict=False)]
