"""The runtime's parameter checks at their boundaries, and the noise generator's bits.

Issue 21: the mutants that survived ``make mutation`` in ``runtime/`` were mostly the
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
