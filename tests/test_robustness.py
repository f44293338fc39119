"""Beyond the paper: the adaptive-law modifications (projection, sigma- and
e-modification, dead zone), the limits of u with anti-windup, and the plant's in-flight
failure, actuator limits and sensor noise: closed forms, bounds at every communication
point, and the FMUs under our master."""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.linalg as sla
from racfmu.cosim import run_ssp
from racfmu.errors import ParameterError
from racfmu.runtime import command, core, plant
from racfmu.study import simulate
from scipy.integrate import quad


def _ctrl(model, **kw):
    p, d = model.plant, model.design
    mods = kw.pop("mods", {})
    base = {"Ap": p.Ap, "Bp": p.Bp, "Cp": p.Cp, "Kx": d.Kx_paper, "Krc": d.Krc_paper,
            "rho_lambda": 1.0, "rho_theta": 1.0, "mode": core.MRAC}
    return core.make_controller(**{**base, **kw}, mods=core.make_mods(**mods))


def _run(model, T=30.0, Lam=0.5, d_scale=1.0, plant_kw=None, **kw):
    setup = simulate.LoopSetup(_ctrl(model, **kw),
                               plant.plant_from_model(model.plant, Lambda=Lam, d_scale=d_scale)
                               if not plant_kw else plant.make_plant(**{
                                   **_plant_base(model, Lam, d_scale), **plant_kw}),
                               command.make_command())
    return simulate.run(setup, T, 1e-3)


def _plant_base(model, Lam, d_scale):
    p = model.plant
    return dict(Ap=p.Ap, Bp=p.Bp, Lambda=Lam, theta_p=p.theta_p, regressor=p.regressor,
                disturbance=tuple((d.kind, d.amplitude, d.omega) for d in p.disturbance),
                d_scale=d_scale)


def _norms(rec, base, n):
    return np.sqrt(sum(rec[f"{base}[{i}]"] ** 2 for i in range(1, n + 1)))


# ------------------------------------------------------------------ projection
def test_projection_keeps_the_bound_where_the_plain_law_drifts(model):
    """Persistent disturbance (5x eq. 34) and rho = 100 drive |lambda_hat| far out with the
    paper's law; with the projection operator it stays within lambda_hat_max sqrt(1 + eps)
    at every communication point, and theta_hat within its own bound."""
    free = _run(model, T=20.0, d_scale=5.0, rho_lambda=100.0, rho_theta=100.0)
    far = float(np.max(_norms(free, "lambda_hat", 4)))
    vmax, tmax, eps = far / 8, float(np.max(_norms(free, "theta_hat", 2))) / 8, 0.2
    bounded = _run(model, T=20.0, d_scale=5.0, rho_lambda=100.0, rho_theta=100.0,
                   mods={"projection": True, "lambda_hat_max": vmax, "theta_hat_max": tmax,
                         "projection_eps": eps})
    lam, th = _norms(bounded, "lambda_hat", 4), _norms(bounded, "theta_hat", 2)
    assert far > 8 * vmax * 0.999  # the plain law does go far beyond the bound
    assert np.all(lam <= vmax * math.sqrt(1 + eps) * (1 + 1e-12))
    assert np.all(th <= tmax * math.sqrt(1 + eps) * (1 + 1e-12))
    assert np.max(lam) > vmax  # the bound is reached, not avoided by a frozen law


def test_projection_operator_closed_form():
    """Proj of Lavretsky & Wise: inside |v| <= vmax the update passes; in the boundary layer
    its outward part is scaled by 1 - f; an inward update passes unchanged there."""
    vmax, eps = 1.0, 0.5
    inside = core._project((0.5, 0.0), [0.1, 0.2], vmax, eps)
    assert inside == pytest.approx([0.6, 0.2], abs=1e-15)
    v0 = (1.1, 0.0)  # f = (1.21 - 1) / 0.5 = 0.42
    out = core._project(v0, [0.01, 0.03], vmax, eps)
    assert out == pytest.approx([1.1 + 0.01 * (1 - 0.42), 0.03], abs=1e-15)
    assert core._project(v0, [-0.05, 0.0], vmax, eps) == pytest.approx([1.05, 0.0])
    big = core._project((1.2, 0.0), [5.0, 0.0], vmax, eps)  # a step that would overshoot
    assert math.hypot(*big) == pytest.approx(math.sqrt(1.5), rel=1e-14)


# ------------------------------------------------------------------ leakage
def test_sigma_and_e_modification_against_the_closed_form(model):
    """x = 0 and r = 0 hold the paper's update at zero, so only the leakage acts:
    lambda_hat(T) = lambda_hat(0) exp(-rho int (sigma + e_mod |e^T P B|) dt), with
    e = -x_m(t) = -e^{A_m t} x_m(0) (eq. 5) integrated by scipy's quad; the step uses e at
    each step's start, so the two agree to O(h)."""
    cfg = _ctrl(model, rho_lambda=2.0, rho_theta=3.0, mods={"sigma_mod": 0.3, "e_mod": 4.0})
    Am, PB = np.array(cfg.Am), np.array(cfg.PB)
    xm0 = np.array([0.02, -0.01, 0.03, 0.05])
    s = (0.0, *xm0, 0.1, -0.2, 0.3, 0.4, 0.5, -0.6)
    T, h = 2.0, 1e-3
    for _ in range(round(T / h)):
        s = core.step(cfg, s, 0.0, (0.0, 0.0, 0.0), h)
    integral = quad(lambda t: abs(PB @ (sla.expm(Am * t) @ xm0)), 0.0, T, limit=200)[0]
    for rho, got, start in ((2.0, s[5:9], (0.1, -0.2, 0.3, 0.4)), (3.0, s[9:], (0.5, -0.6))):
        want = np.array(start) * math.exp(-rho * (0.3 * T + 4.0 * integral))
        np.testing.assert_allclose(got, want, rtol=2e-3)
    # sigma alone: exactly exp(-rho sigma T)
    cfg = _ctrl(model, rho_lambda=2.0, mods={"sigma_mod": 0.3})
    s2 = (0.0, 0.0, 0.0, 0.0, 0.0, 0.1, -0.2, 0.3, 0.4, 0.0, 0.0)
    for _ in range(100):
        s2 = core.step(cfg, s2, 0.0, (0.0, 0.0, 0.0), 0.01)
    np.testing.assert_allclose(s2[5:9], np.array([0.1, -0.2, 0.3, 0.4]) * math.exp(-0.6),
                               rtol=1e-13)


def test_dead_zone_stops_adaptation_below_its_threshold(model):
    """With a dead zone above the largest |e| of the run without adaptation (mode 0) MRAC
    never adapts (and so flies the baseline's run); a step from a state with |e| just below
    the threshold leaves the estimates, just above it updates them."""
    ref = _run(model, T=10.0, mode=core.BASELINE)
    e_max = float(np.max(_norms(ref, "e", 4)))
    still = _run(model, T=10.0, mods={"dead_zone": 1.01 * e_max})
    assert np.all(still["lambda_hat[1]"] == 0.0) and np.all(still["theta_hat[2]"] == 0.0)
    assert np.array_equal(still["theta"], ref["theta"])
    assert np.max(np.abs(_run(model, T=10.0, mods={"dead_zone": 0.5 * e_max})
                         ["lambda_hat[1]"])) > 0
    cfg = _ctrl(model, mods={"dead_zone": 0.05})
    for xm1, moves in ((0.0499, False), (0.0501, True)):
        s = (0.0, xm1, 0.0, 0.0, 0.0) + (0.0,) * 6  # e = (-xm1, 0, 0, 0) with x = 0
        s1 = core.step(cfg, s, 0.1, (0.0, 0.0, 0.0), 1e-3)
        assert (s1[5:] != s[5:]) == moves


# ------------------------------------------------------------------ limits of u
def test_command_limits_hold_at_every_point_and_anti_windup_works(built):
    """Through the FMUs: |u| <= u_max and |u_k - u_k-1| <= u_rate_max h at every
    communication point, u_unlimited shows the law's wish; with anti-windup the integrator
    and the adaptation wind up less than without it (conditional integration and
    pseudo-control hedging)."""
    ssp = built / "ClosedLoop.ssp"
    lim = {"u_max": 0.02, "u_rate_max": 0.05}
    runs = {aw: run_ssp(ssp, scenario="lambda0.5-rho10", mode="mrac", stop_time=40.0,
                        overrides={"controller": {**lim, "anti_windup": aw}}).data
            for aw in (True, False)}
    for d in runs.values():
        u = d["controller.u"]
        assert np.max(np.abs(u)) <= 0.02 + 1e-15
        assert np.max(np.abs(np.diff(u))) <= 0.05 * 1e-3 * (1 + 1e-9)
        assert np.max(np.abs(d["controller.u_unlimited"])) > 0.02  # it does saturate
    wind = {aw: float(np.max(np.abs(d["controller.xe"]))) for aw, d in runs.items()}
    lam = {aw: float(np.max(np.abs(d["controller.lambda_hat[2]"]))) for aw, d in runs.items()}
    assert wind[True] < wind[False] and lam[True] < lam[False]


def test_limits_are_checked(model):
    for kw, match in (({"u_max": 0.0}, "u_max: expected > 0"),
                      ({"u_rate_max": float("nan")}, "u_rate_max: expected > 0"),
                      ({"projection_eps": 1.5}, r"projection_eps: expected a value in \(0, 1\]"),
                      ({"sigma_mod": -1.0}, "sigma_mod: expected >= 0"),
                      ({"projection": 2}, "projection: expected true or false")):
        with pytest.raises(ParameterError, match=match):
            core.make_mods(**kw)


# ------------------------------------------------------------------ the plant
def test_failure_leaves_the_run_before_t_fail_bit_for_bit(built):
    """Lambda 0.8 -> 0.4 and theta_p doubled at t_fail = 5 s: every recorded signal before
    5 s equals the unfailed run's bit for bit, after it differs."""
    ssp = built / "ClosedLoop.ssp"
    base = run_ssp(ssp, scenario="lambda0.8-rho1", stop_time=8.0).data
    fail = run_ssp(ssp, scenario="lambda0.8-rho1", stop_time=8.0, overrides={"plant": {
        "t_fail": 5.0, "Lambda_fail": 0.4, "theta_p_fail[1]": 0.2,
        "theta_p_fail[2]": 0.4}}).data
    before = base["time"] <= 5.0 + 1e-9  # (the step from 5 s is the first failed one)
    for name in base.dtype.names:
        assert np.array_equal(base[name][before], fail[name][before]), name
    assert np.max(np.abs(base["plant.alpha"][~before] - fail["plant.alpha"][~before])) > 1e-6


def test_actuator_limits_on_the_deflection(model):
    cfg = plant.make_plant(**_plant_base(model, 1.0, 1.0), u_limit=0.1, u_rate_limit=2.0)
    assert plant.actuate(cfg, 0.5, None, 0.0) == 0.1
    assert plant.actuate(cfg, -0.5, 0.05, 0.01) == pytest.approx(0.03)
    assert plant.actuate(cfg, 0.06, 0.05, 0.01) == 0.06


def test_sensor_noise_statistics_and_reproducibility(model):
    """Normal with the declared std on each channel over 10^5 communication points (mean
    within 5 standard errors of 0, std within 2 %), independent channels, the same for the
    same seed and time, different for another seed."""
    cfg = plant.make_plant(**_plant_base(model, 1.0, 1.0), noise_std=(1e-3, 2e-3, 0.0),
                           noise_seed=7)
    t = np.arange(100_000) * 1e-3
    x = np.array([plant.sensor_noise(cfg, ti) for ti in t])
    for ch, std in enumerate((1e-3, 2e-3)):
        assert abs(x[:, ch].mean()) < 5 * std / math.sqrt(t.size)
        assert x[:, ch].std() == pytest.approx(std, rel=0.02)
    assert np.all(x[:, 2] == 0.0)
    assert abs(np.corrcoef(x[:, 0], x[:, 1])[0, 1]) < 0.02
    again = np.array([plant.sensor_noise(cfg, ti) for ti in t[:1000]])
    assert np.array_equal(again, x[:1000])
    other = plant.make_plant(**_plant_base(model, 1.0, 1.0), noise_std=(1e-3, 2e-3, 0.0),
                             noise_seed=8)
    assert not np.array_equal([plant.sensor_noise(other, ti) for ti in t[:10]], x[:10])


def test_noise_in_the_fmu_is_reproducible_and_survives_reset(built):
    """The plant FMU's noisy alpha: the same in a second run and after fmi2Reset, other
    with another seed; the noise-free run is the paper's."""
    ssp = built / "ClosedLoop.ssp"
    noisy = {"plant": {"noise_std[1]": 1e-3, "noise_std[2]": 1e-3, "noise_seed": 3}}
    a = run_ssp(ssp, stop_time=2.0, overrides=noisy).data
    b = run_ssp(ssp, stop_time=2.0, overrides=noisy).data
    c = run_ssp(ssp, stop_time=2.0, overrides={"plant": {**noisy["plant"],
                                                          "noise_seed": 4}}).data
    clean = run_ssp(ssp, stop_time=2.0).data
    assert np.array_equal(a["plant.alpha"], b["plant.alpha"])
    assert not np.array_equal(a["plant.alpha"], c["plant.alpha"])
    assert 0.5e-3 < np.std(a["plant.alpha"] - clean["plant.alpha"]) < 5e-3


# ------------------------------------------------------------------ x_m_init
XM = [f"controller.xm[{i}]" for i in range(1, 5)]
E = [f"controller.e[{i}]" for i in range(1, 5)]
START = {"alpha0": 0.05, "theta0": 0.03, "q0": -0.04}  # a plant that does not start at rest


@pytest.mark.parametrize("family", ["python", "native"])
def test_x_m_init_plant_starts_the_reference_model_at_the_plant(built, family):
    """x_m_init = 1: at t = 0 the reference model is the plant's state, so e(0) = 0 and
    u_rc(0) = K_rc e(0) = 0 (eq. 11, 14); with the paper's x_m(0) = 0 the same start gives
    u_rc(0) = K_rc x(0), the jolt the default campaign saw at t = 0. From the first step on
    both follow eq. 5 (x_m is no longer reset to x)."""
    ssp = built / ("ClosedLoop.ssp" if family == "python" else "native/ClosedLoop.ssp")
    runs = {k: run_ssp(ssp, scenario="lambda0.8-rho1", stop_time=2.0, overrides={
        "plant": START, "controller": {"x_m_init": k}}).data for k in (0, 1)}
    paper, clean = runs[0], runs[1]
    x0 = [START["alpha0"], START["theta0"], START["q0"], 0.0]
    assert [clean[n][0] for n in XM] == x0
    assert [clean[n][0] for n in E] == [0.0] * 4
    assert clean["controller.u_rc"][0] == 0.0
    assert [paper[n][0] for n in XM] == [0.0] * 4
    k_rc = sum(k * x for k, x in zip((17.99, 251.5, 56.99, -181.7), x0, strict=True))
    assert paper["controller.u_rc"][0] == pytest.approx(k_rc, rel=1e-3)
    assert abs(clean["controller.u"][0]) < 0.1 * abs(paper["controller.u"][0])
    # after the first step x_m evolves by eq. 5: it is not pinned to x (e moves off 0)
    assert any(clean[n][5] != 0.0 for n in E)


def test_x_m_init_changes_nothing_for_a_plant_at_rest(built):
    """The plant at rest (x(0) = 0): x_m = x = 0 is x_m = 0, every signal is the same, bit
    for bit, in both families; the two families agree with x_m_init = 1 too."""
    for ssp in (built / "ClosedLoop.ssp", built / "native" / "ClosedLoop.ssp"):
        a = run_ssp(ssp, scenario="lambda0.8-rho1", stop_time=2.0).data
        b = run_ssp(ssp, scenario="lambda0.8-rho1", stop_time=2.0,
                    overrides={"controller": {"x_m_init": 1}}).data
        for name in a.dtype.names:
            assert np.array_equal(a[name], b[name]), (ssp, name)
    py, nat = (run_ssp(s, scenario="lambda0.8-rho1", stop_time=2.0, overrides={
        "plant": START, "controller": {"x_m_init": 1}}).data
        for s in (built / "ClosedLoop.ssp", built / "native" / "ClosedLoop.ssp"))
    for name in py.dtype.names:
        assert np.array_equal(py[name], nat[name]), name


def test_x_m_init_is_checked(built):
    from racfmu.cosim import CosimError

    with pytest.raises(CosimError, match=r"x_m_init.*2"):
        run_ssp(built / "native" / "ClosedLoop.ssp", stop_time=0.01,
                overrides={"controller": {"x_m_init": 2}})
