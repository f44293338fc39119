"""Runtime core (eq. 2-11), plant (eq. 32-34), command: closed forms and an independent
continuous-time solution of the closed loop."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
import reference_ct as ref
import scipy.linalg as sla
from racfmu.design import augment, lyapunov_P
from racfmu.errors import ParameterError
from racfmu.runtime import command, core, plant
from racfmu.study import simulate


@pytest.fixture(scope="module")
def ctrl(model):
    p, d = model.plant, model.design
    base = {"Ap": p.Ap, "Bp": p.Bp, "Cp": p.Cp, "Kx": d.Kx_paper, "Krc": d.Krc_paper,
            "rho_lambda": 1.0, "rho_theta": 1.0}
    return lambda **kw: core.make_controller(**{**base, **kw})


def test_numpy_lyapunov_matches_scipy(model, ctrl):
    """P of eq. 10 in the runtime (numpy Kronecker form, which the design also calls) equals
    scipy's Bartels-Stewart solution, for q = 1 and q = 2.5, and solves A_m^T P + P A_m =
    -q I (A_m is not symmetric: a transposed equation would not)."""
    cfg = ctrl()
    Am = np.array(cfg.Am)
    for q in (1.0, 2.5):
        ref_P = sla.solve_continuous_lyapunov(Am.T, -q * np.eye(4))
        P = lyapunov_P(Am, q)
        np.testing.assert_allclose(P, ref_P, rtol=1e-10)
        assert np.max(np.abs(Am.T @ P + P @ Am + q * np.eye(4))) < 1e-9
    np.testing.assert_allclose(np.array(cfg.P), sla.solve_continuous_lyapunov(
        Am.T, -np.eye(4)), rtol=1e-10)
    aug = augment(model.plant.Ap, model.plant.Bp, model.plant.Cp)
    np.testing.assert_allclose(np.array(cfg.Am), aug.A + aug.B @ model.design.Kx_paper[None])


def test_control_law_parts_eq6_11(ctrl):
    """u = Kx.x + lambda.x + theta.Theta(x) + Krc.e, with e = x - xm (eq. 6-11, 14)."""
    cfg = ctrl(mode=core.ROBUST)
    xe, xm, lam, th = 0.3, [0.01, 0.02, -0.03, 0.1], [0.1, -0.2, 0.3, 0.05], [0.5, -0.7]
    state = (xe, *xm, *lam, *th)
    xp = (0.05, 0.08, -0.02)
    x = np.array([*xp, xe])
    co = core.control(cfg, state, xp)
    phi = np.array([xp[0] ** 2, xp[0] ** 3])
    assert co.u_bl == pytest.approx(np.dot(cfg.Kx, x), abs=1e-15)
    assert co.u_ad == pytest.approx(np.dot(lam, x) + np.dot(th, phi), abs=1e-15)
    assert co.u_rc == pytest.approx(np.dot(cfg.Krc, x - xm), abs=1e-13)
    assert co.u == pytest.approx(co.u_bl + co.u_ad + co.u_rc, abs=1e-15)
    assert core.control(ctrl(mode=core.MRAC), state, xp).u_rc == 0.0
    base = core.control(ctrl(mode=core.BASELINE), state, xp)
    assert base.u_ad == 0.0 and base.u_rc == 0.0


def test_adaptive_law_eq10(ctrl):
    """lambda_hat' = -rho_l x e^T P B, theta_hat' = -rho_t Theta(x) e^T P B (eq. 10)."""
    cfg = ctrl(rho_lambda=2.0, rho_theta=3.0, mode=core.MRAC)
    state = (0.3, 0.01, 0.02, -0.03, 0.1, 0, 0, 0, 0, 0, 0)
    xp = (0.05, 0.08, -0.02)
    d = core.derivatives(cfg, state, 0.1, xp)
    x = np.array([*xp, 0.3])
    e = x - np.array(state[1:5])
    s = e @ np.array(cfg.PB)
    np.testing.assert_allclose(d[5:9], -2.0 * x * s, rtol=1e-12)
    np.testing.assert_allclose(d[9:], -3.0 * np.array([xp[0] ** 2, xp[0] ** 3]) * s, rtol=1e-12)
    assert d[0] == pytest.approx(0.1 - 0.08)  # eq. 2: xe' = r - theta
    # baseline freezes adaptation
    assert core.derivatives(ctrl(mode=core.BASELINE), state, 0.1, xp)[5:] == (0.0,) * 6


def test_reference_model_step_closed_form(ctrl):
    """eq. 5 with r constant from xm = 0: xm(t) = Am^-1 (e^{Am t} - I) Br r (RK4 to 1e-12)."""
    cfg = ctrl(mode=core.BASELINE)
    Am = np.array(cfg.Am)
    r, t = 0.087, 0.25
    s = core.initial_state(cfg)
    for _ in range(25):
        s = core.step(cfg, s, r, (0.0, 0.0, 0.0), t / 25)
    exact = np.linalg.solve(Am, (sla.expm(Am * t) - np.eye(4)) @ np.array([0, 0, 0, r]))
    np.testing.assert_allclose(s[1:5], exact, atol=1e-12)
    assert s[0] == pytest.approx(r * t, rel=1e-12)  # xe with theta = 0


def test_substeps_divide_the_step():
    assert core.substeps(1e-3, 1e-3) == 1
    assert core.substeps(0.01, 1e-3) == 10
    assert core.substeps(0.0025, 1e-3) == 3


def test_crm_reference_model(ctrl):
    """Mode 3: xm' = Am xm + Br r + l (x - xm)."""
    cfg = ctrl(mode=core.CRM, crm_gain=5.0)
    state = (0.0, 0.01, 0.0, 0.0, 0.0) + (0.0,) * 6
    xp = (0.02, 0.0, 0.0)
    d = core.derivatives(cfg, state, 0.0, xp)
    Am = np.array(cfg.Am)
    e = np.array([0.02, 0, 0, 0]) - np.array(state[1:5])
    np.testing.assert_allclose(d[1:5], Am @ np.array(state[1:5]) + 5.0 * e, atol=1e-15)


@pytest.mark.parametrize("kw,match", [
    ({"rho_lambda": -1.0}, "rho_lambda: expected >= 0, got -1"),
    ({"crm_gain": -2.0}, "crm_gain: expected >= 0, got -2"),
    ({"mode": 7}, "mode: expected one of 0, 1, 2, 3, 4, got 7"),
    ({"Kx": [0, 0, 0, 0]}, "Kx: expected A_m = A \\+ B Kx\\^T Hurwitz"),
    ({"Krc": [1, float("nan"), 0, 0]}, "Krc\\[2\\]: expected a finite number, got nan"),
    ({"P": -np.eye(4)}, "P: expected positive definite"),
    ({"rho_theta": -0.5}, "rho_theta: expected >= 0, got -0.5"),
    ({"q_P": 0.0}, "q_P: expected > 0, got 0"),
    ({"Ap": np.zeros((2, 3))}, r"Ap: expected a square matrix, got shape \(2, 3\)"),
    ({"Bp": [1.0, 2.0]}, r"Bp: expected shape \(3,\), got \(2,\)"),
    ({"Cp": [0.0, 1.0, 0.0, 0.0]}, r"Cp: expected shape \(3,\), got \(4,\)"),
    ({"Kx": [1.0, 2.0]}, r"Kx: expected shape \(4,\), got \(2,\)"),
    ({"Krc": np.zeros(5)}, r"Krc: expected shape \(4,\), got \(5,\)"),
    ({"P": np.zeros((3, 3))}, r"P: expected shape \(4, 4\), got \(3, 3\)"),
])
def test_controller_parameter_errors_name_the_variable(ctrl, kw, match):
    with pytest.raises(ParameterError, match=match):
        ctrl(**kw)


def test_plant_linear_part_closed_form(model):
    """eq. 32 with theta_p = 0, constant d and constant u: x(t) by the matrix exponential."""
    p = model.plant
    cfg = plant.make_plant(Ap=p.Ap, Bp=p.Bp, Lambda=0.8, theta_p=[0.0, 0.0],
                           regressor=p.regressor,
                           disturbance=(("const", 0.01, 0), ("const", 0.0, 0), ("const", 0.05, 0)))
    u, t = 0.02, 0.5
    x = (0.0, 0.0, 0.0)
    for k in range(50):
        x = plant.step(cfg, k * t / 50, x, u, t / 50)
    c = p.Bp * 0.8 * u + np.array([0.01, 0.0, 0.05])
    M = np.zeros((4, 4))
    M[:3, :3], M[:3, 3] = p.Ap, c
    exact = sla.expm(M * t)[:3, 3]
    np.testing.assert_allclose(x, exact, atol=1e-12)


@pytest.mark.parametrize("opts", [
    {}, {"tau_act": 0.05, "theta_sin": 0.3, "Lambda": 0.7},
    {"Lambda": 0.3, "theta_p": [1.5, -2.0]}],
    ids=["paper", "actuator and sin term", "other Lambda and theta_p"])
def test_plant_jacobian_is_the_derivative_of_eq32(model, opts):
    """plant.jacobian (the Model Exchange plant's directional derivatives) against central
    differences of plant.derivatives (eq. 32 itself), relative 1e-7, and the closed form
    at x = 0 without the sin term: A_p (+ B_p Lambda in the actuator column), B_p Lambda."""
    p = model.plant
    kw = {"Ap": p.Ap, "Bp": p.Bp, "Lambda": 1.0, "theta_p": p.theta_p,
          "regressor": p.regressor,
          "disturbance": tuple((d.kind, d.amplitude, d.omega) for d in p.disturbance)}
    cfg = plant.make_plant(**{**kw, **opts})
    n = 4 if cfg.tau_act > 0 else 3
    x = np.array([0.21, -0.13, 0.37, 0.05][:n])
    u, t, h = 0.07, 1.3, 1e-6
    dfdx, dfdu = plant.jacobian(cfg, tuple(x))
    for j in range(n):
        e = np.zeros(n)
        e[j] = h
        fd = (np.array(plant.derivatives(cfg, t, tuple(x + e), u))
              - np.array(plant.derivatives(cfg, t, tuple(x - e), u))) / (2 * h)
        np.testing.assert_allclose([r[j] for r in dfdx], fd, rtol=1e-7, atol=1e-9)
    fd = (np.array(plant.derivatives(cfg, t, tuple(x), u + h))
          - np.array(plant.derivatives(cfg, t, tuple(x), u - h))) / (2 * h)
    np.testing.assert_allclose(dfdu, fd, rtol=1e-7, atol=1e-9)
    if not cfg.theta_sin:
        A0, B0 = plant.jacobian(cfg, (0.0,) * n)
        lam = opts.get("Lambda", 1.0)
        assert np.array_equal(np.array(A0)[:3, :3], p.Ap)
        if n == 3:
            assert np.array_equal(B0, np.asarray(p.Bp) * lam)


def test_plant_disturbance_eq34(model):
    cfg = plant.plant_from_model(model.plant)
    t = 0.37
    np.testing.assert_allclose(plant.disturbance(cfg, t),
                               [0.02 * math.cos(10 * t), 0.01 * math.sin(5 * t), 0.05])
    cfg0 = plant.plant_from_model(model.plant, d_scale=0.0)
    assert plant.disturbance(cfg0, t) == (0.0, 0.0, 0.0)


@pytest.mark.parametrize("kw,match", [
    ({"Ap": np.zeros(3)}, r"Ap: expected shape \(3, 3\), got \(3,\)"),
    ({"Bp": [1.0]}, r"Bp: expected shape \(3,\), got \(1,\)"),
    ({"theta_p": [0.1]}, r"theta_p: expected shape \(2,\), got \(1,\)"),
    ({"Lambda": float("nan")}, "Lambda: expected a finite number, got nan"),
])
def test_make_plant_errors_name_the_variable(model, kw, match):
    p = model.plant
    base = dict(Ap=p.Ap, Bp=p.Bp, Lambda=0.8, theta_p=p.theta_p, regressor=p.regressor,
                disturbance=tuple((d.kind, d.amplitude, d.omega) for d in p.disturbance))
    with pytest.raises(ParameterError, match=match):
        plant.make_plant(**{**base, **kw})


def test_plant_parameter_errors(model):
    p = model.plant
    with pytest.raises(ParameterError, match="Lambda: expected > 0, got 0"):
        plant.plant_from_model(p, Lambda=0.0)
    with pytest.raises(ParameterError, match="d_scale: expected a finite number"):
        plant.plant_from_model(p, d_scale=float("inf"))


def test_square_wave_command():
    """Section 4: 5 deg square wave, pi/30 rad/s, starting positive; switches at 30 s."""
    cfg = command.make_command()
    a = math.radians(5)
    assert command.pitch_command(cfg, 0.0) == a
    assert command.pitch_command(cfg, 29.999) == a
    assert command.pitch_command(cfg, 30000 * 0.001) == -a
    assert command.pitch_command(cfg, 59.999) == -a
    assert command.pitch_command(cfg, 60000 * 0.001) == a
    d = command.make_command(signal=command.DOUBLET, t0=1.0, width=2.0)
    assert [command.pitch_command(d, t) for t in (0.5, 1.0, 2.9, 3.0, 4.9, 5.0)] == \
        [0.0, a, a, -a, -a, 0.0]
    with pytest.raises(ParameterError, match="signal: expected one of"):
        command.make_command(signal=9)


@pytest.mark.parametrize("mode", [core.BASELINE, core.MRAC, core.ROBUST, core.CRM])
def test_short_inprocess_loop_matches_continuous_time_every_mode(model, ctrl, mode):
    """Every mode (eq. 2-7 baseline, eq. 8-10 MRAC, eq. 11 robust, CRM with l = 10 rad/s)
    over 2 s at h = 2 ms and 1 ms against tests/reference_ct.py, every state of the loop:
    x_p (eq. 1), x_e (eq. 3), x_m (eq. 5 or CRM), lambda_hat and theta_hat (eq. 10).
    Holding u over h is a first-order error, so the tolerances scale with h: x_p within
    0.05 h (measured <= 0.012 h), the other states within 5 % of their range per ms of h
    + 1e-3 h (measured <= 2.8 % at 1 ms: lambda_hat[4] in robust mode, whose estimates stay
    small), and halving h must halve the error of theta (ratio 1.6-2.4). The short twin of
    the 40-s test below, fast enough for make mutation."""
    crm = 10.0 if mode == core.CRM else 0.0
    cfg = ctrl(mode=mode, crm_gain=crm)
    setup = simulate.LoopSetup(cfg, plant.plant_from_model(model.plant, Lambda=0.6),
                               command.make_command())
    errs = {}
    for h in (2e-3, 1e-3):
        res = simulate.run(setup, 2.0, h)
        z = ref.solve(0.6, 1.0, mode == core.ROBUST, res["time"], mode=mode, crm_gain=crm)
        for i, col in enumerate(("alpha", "theta", "q")):
            err = np.max(np.abs(res[col] - z[:, i]))
            assert err < 0.05 * h, (col, h, err)
        errs[h] = np.max(np.abs(res["theta"] - z[:, 1]))
        cols = ["xe"] + [f"xm[{i}]" for i in range(1, 5)] + \
            [f"lambda_hat[{i}]" for i in range(1, 5)] + ["theta_hat[1]", "theta_hat[2]"]
        for k, col in enumerate(cols, start=3):
            scale = np.max(np.abs(z[:, k]))
            assert (scale == 0) == (mode == core.BASELINE and k >= 8), (col, scale)
            dev = np.max(np.abs(res[col] - z[:, k]))
            assert dev <= 0.05 * scale * (h / 1e-3) + 1e-3 * h, (col, h, dev, scale)
    assert 1.6 < errs[2e-3] / errs[1e-3] < 2.4, errs


@pytest.mark.slow
@pytest.mark.parametrize("Lam,rho,robust", [(0.8, 0.01, False), (0.5, 10.0, True)])
def test_inprocess_loop_matches_continuous_time_solution(model, ctrl, Lam, rho, robust):
    """Fixed-step loop (h = 1 ms, u held over each step) vs an independent solve_ivp of
    the paper's closed loop (eq. 1-14, tests/reference_ct.py), over 40 s including the
    30 s command switch. Holding u over h is a first-order error: measured max |dtheta|
    <= 8.3e-5 rad in these cases; tolerance 2e-4 rad (0.011 deg). Halving h must halve
    the error (first-order convergence), which a wrong equation would not do."""
    cfg = ctrl(rho_lambda=rho, rho_theta=rho, mode=core.ROBUST if robust else core.MRAC)
    setup = simulate.LoopSetup(cfg, plant.plant_from_model(model.plant, Lambda=Lam),
                               command.make_command())
    res = simulate.run(setup, 40.0, 1e-3)
    z = ref.solve(Lam, rho, robust, res["time"])
    err = np.max(np.abs(res["theta"] - z[:, 1]))
    assert err < 2e-4
    np.testing.assert_allclose(res["lambda_hat[1]"], z[:, 8], atol=2e-4)
    res2 = simulate.run(setup, 4.0, 2e-3)
    z2 = ref.solve(Lam, rho, robust, res2["time"])
    err_1ms = np.max(np.abs(res["theta"][:4001] - z[:4001, 1]))
    err_2ms = np.max(np.abs(res2["theta"] - z2[:, 1]))
    assert 1.6 < err_2ms / err_1ms < 2.4


def test_first_order_actuator_closed_form():
    """Optional actuator (not in the paper): with A_p = 0, B_p = [0, 0, 1], constant u,
    delta(t) = u (1 - e^{-t/tau}) and q(t) = Lambda u (t - tau (1 - e^{-t/tau}))."""
    cfg = plant.make_plant(Ap=np.zeros((3, 3)), Bp=[0.0, 0.0, 1.0], Lambda=0.8,
                           theta_p=[0.0, 0.0], regressor=((0, 2), (0, 3)),
                           disturbance=(("const", 0.0, 0),) * 3, tau_act=0.05)
    x = plant.initial_state(cfg, (0.0, 0.0, 0.0))
    assert len(x) == 4
    u, tau, T = 0.1, 0.05, 0.3
    for k in range(300):
        x = plant.step(cfg, k * 1e-3, x, u, 1e-3)
    assert x[3] == pytest.approx(u * (1 - math.exp(-T / tau)), rel=1e-9)
    assert x[2] == pytest.approx(0.8 * u * (T - tau * (1 - math.exp(-T / tau))), rel=1e-9)
    with pytest.raises(ParameterError, match="tau_act: expected >= 0"):
        plant.make_plant(Ap=np.zeros((3, 3)), Bp=[0, 0, 1], Lambda=1.0, theta_p=[0, 0],
                         regressor=((0, 2), (0, 3)), disturbance=(("const", 0, 0),) * 3,
                         tau_act=-1.0)


@pytest.mark.parametrize("kw,match", [
    ({"signal": command.SQUARE, "omega": 0.0}, "omega: expected > 0, got 0"),
    ({"signal": command.SINE, "omega": -1.0}, "omega: expected > 0, got -1"),
    ({"signal": command.DOUBLET, "width": 0.0}, "width: expected > 0, got 0"),
])
def test_command_parameter_checks(kw, match):
    """The command's periods and widths must be positive where the signal uses them..."""
    with pytest.raises(ParameterError, match=match):
        command.make_command(**kw)


def test_command_parameters_the_signal_does_not_use_are_free():
    """...and only there: a step ignores omega and width, a doublet omega, the square wave
    the width, so a 0 there is no error."""
    command.make_command(signal=command.STEP, omega=0.0, width=0.0)
    command.make_command(signal=command.DOUBLET, omega=0.0, width=0.5)
    command.make_command(signal=command.SQUARE, width=0.0)


def test_controller_defaults_and_shape_messages(ctrl, model):
    """make_controller's defaults are the paper's loop (CRM gain l = 0, P from q_P = 1), and
    a wrongly shaped A_p is named with the shape expected for the plant size."""
    cfg = ctrl(mode=core.CRM)
    assert cfg.crm_gain == 0.0 and cfg.mode == core.CRM
    assert cfg.Br == (0.0, 0.0, 0.0, 1.0)
    with pytest.raises(ParameterError, match=r"Ap: expected shape \(3, 3\), got \(3,\)"):
        ctrl(Ap=[1.0, 2.0, 3.0])
    with pytest.raises(ParameterError, match="mode: expected one of 0, 1, 2, 3, 4, got True"):
        ctrl(mode=True)


def test_plant_from_model_passes_every_option(model):
    cfg = plant.plant_from_model(model.plant, Lambda=0.7, d_scale=0.5, max_step=5e-4,
                                 tau_act=0.02)
    assert (cfg.Lambda, cfg.d_scale, cfg.max_step, cfg.tau_act) == (0.7, 0.5, 5e-4, 0.02)


def test_controller_p_and_regressor_checks(ctrl, model):
    """A given P is used as given when symmetric positive definite, refused when singular;
    q_P reaches the Lyapunov equation (eq. 10); the regressor's monomials must name a plant
    state with a power >= 0 (power 0 is a constant feature); the CRM term acts in CRM
    mode only."""
    cfg = ctrl(P=2.0 * np.eye(4))
    assert cfg.P == tuple(tuple(2.0 * v for v in row) for row in np.eye(4))
    with pytest.raises(ParameterError, match="P: expected positive definite, got smallest"):
        ctrl(P=np.zeros((4, 4)))
    with pytest.raises(ParameterError, match="P: expected a symmetric matrix"):
        ctrl(P=np.eye(4) + np.triu(np.ones((4, 4)), 1) * 1e-6)
    big = np.eye(4) * 1e4
    big[0, 1] += 1e-6  # asymmetry within the relative tolerance 1e-9 * max|P|
    ctrl(P=big)
    Am = np.array(ctrl().Am)
    np.testing.assert_allclose(np.array(ctrl(q_P=2.5).P),
                               sla.solve_continuous_lyapunov(Am.T, -2.5 * np.eye(4)), rtol=1e-10)
    with pytest.raises(ParameterError, match="q_P: expected a finite number, got nan"):
        ctrl(q_P=float("nan"))
    ctrl(regressor=((0, 0), (2, 1)))
    ctrl(regressor=((0, -0.1, 0.05), (0, 0.1, 0.05)))  # Gaussian RBFs over alpha
    for bad in (((3, 2),), ((0, -1),), ((0, 0.0, 0.0),), ((0, float("nan"), 1.0),),
                ((0, 1, 2, 3),)):
        with pytest.raises(ParameterError, match=r"regressor\[1\]: expected \(state, power"):
            ctrl(regressor=bad)
    s = (0.0, 0.01, -0.02, 0.03, 0.0) + (0.0,) * 6
    xp = (0.02, 0.01, -0.03)
    assert core.derivatives(ctrl(mode=core.ROBUST, crm_gain=5.0), s, 0.1, xp) == \
        core.derivatives(ctrl(mode=core.ROBUST), s, 0.1, xp)


def test_make_plant_is_the_three_state_short_period_model():
    """The plant's step is written out for alpha, theta, q (eq. 33): another size is refused
    with the shape, never integrated wrongly."""
    with pytest.raises(ParameterError, match=r"Ap: expected shape \(3, 3\), got \(2, 2\)"):
        plant.make_plant(Ap=-np.eye(2), Bp=[1.0, 0.0], Lambda=1.0, theta_p=[0.0],
                         regressor=((0, 2),), disturbance=(("const", 0.0, 0.0),) * 2)
    with pytest.raises(ParameterError, match=r"max_step: expected a value in \[1e-06, 1\] s"):
        plant.make_plant(Ap=-np.eye(3), Bp=[1.0, 0.0, 0.0], Lambda=1.0, theta_p=[0.0],
                         regressor=((0, 2),), disturbance=(("const", 0.0, 0.0),) * 3,
                         max_step=0.0)


def test_plant_step_is_rk4_of_eq32(model):
    """plant.step is the classical RK4 of eq. 32: written here once more, independently, as
    numpy stages (with the nonlinear regressor and the time-varying d_p of eq. 34 and the
    actuator), it agrees to rounding for one and for three substeps. The matrices have no
    zero entry and every disturbance component varies (the GTM's theta column and its
    constant d_3 would hide a wrong term). The actuator lag is integrated exactly (issue
    19): each stage takes its closed form delta(s) = u + (delta_0 - u) e^(-s / tau)."""
    rng = np.random.default_rng(5)
    A, B, th = rng.normal(size=(3, 3)), rng.normal(size=3), np.array([0.1, 0.2])
    dist = (("sin", 0.03, 4.0), ("cos", 0.02, 10.0), ("cos", 0.05, 2.0))
    for tau in (0.0, 0.05, 1e-6):
        cfg = plant.make_plant(Ap=A, Bp=B, Lambda=0.7, theta_p=th, regressor=((0, 2), (0, 3)),
                               disturbance=dist, tau_act=tau, max_step=1e-3)

        def f(t, x, dl, A=A, B=B, th=th):
            a = x[0]
            v = 0.7 * dl + th @ np.array([a ** 2, a ** 3])
            d = np.array([0.03 * math.sin(4 * t), 0.02 * math.cos(10 * t),
                          0.05 * math.cos(2 * t)])
            return A @ x[:3] + B * v + d

        x0 = np.array([0.05, -0.02, 0.3] + ([0.01] if tau else []))
        for h in (1e-3, 3e-3):
            t, u, x, m = 1.234, -0.04, x0[:3].copy(), round(h / 1e-3)
            d0 = x0[3] if tau else u
            for i in range(m):
                dt, ti = h / m, t + i * h / m
                def delta(s, d0=d0, u=u, tau=tau):
                    return u + (d0 - u) * math.exp(-s / tau) if tau else u

                k1 = f(ti, x, delta(0.0))
                k2 = f(ti + dt / 2, x + dt / 2 * k1, delta(dt / 2))
                k3 = f(ti + dt / 2, x + dt / 2 * k2, delta(dt / 2))
                k4 = f(ti + dt, x + dt * k3, delta(dt))
                x = x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
                d0 = delta(dt)
            want = np.append(x, d0) if tau else x
            np.testing.assert_allclose(plant.step(cfg, t, tuple(x0), u, h), want, rtol=0,
                                       atol=1e-15)


def test_expm_matches_scipy():
    """The runtime's matrix exponential (numpy only) against scipy's Pade algorithm, on
    small, large-norm, defective and non-normal matrices."""
    from racfmu.runtime import linear

    rng = np.random.default_rng(3)
    cases = [np.zeros((3, 3)), np.array([[0.0, 1.0], [0.0, 0.0]]),
             np.array([[-1.0, 50.0], [0.0, -1.0]]), rng.normal(size=(6, 6)),
             30 * rng.normal(size=(12, 12)) / 12, np.diag([-200.0, 0.0, 3.0])]
    for M in cases:
        np.testing.assert_allclose(linear.expm(M), sla.expm(M), rtol=1e-12,
                                   atol=1e-12 * np.max(np.abs(sla.expm(M))))
    for bad in (np.ones((2, 3)), np.array([[np.nan]])):
        with pytest.raises(ValueError, match="expected a finite square matrix"):
            linear.expm(bad)


@pytest.mark.parametrize("mode", [core.BASELINE, core.MRAC, core.ROBUST, core.CRM])
def test_controller_step_is_the_exact_solution(ctrl, mode):
    """core.step (one matrix exponential per h) equals the held-input ODE of eq. 2, 5, 10
    solved by scipy's DOP853 at rtol 1e-13 from a state with every entry nonzero, for a
    short and a long step (the integral terms of x_e in lambda_hat[4] included)."""
    from scipy.integrate import solve_ivp

    cfg = ctrl(mode=mode, crm_gain=4.0 if mode == core.CRM else 0.0, rho_lambda=3.0,
               rho_theta=2.0)
    s0 = (0.02, 0.01, -0.03, 0.2, 0.015, 0.1, -0.2, 0.3, 0.05, 0.5, -0.7)
    r, xp = 0.087, (0.05, 0.08, -0.02)
    for h in (1e-3, 0.4):
        sol = solve_ivp(lambda _t, s: core.derivatives(cfg, tuple(s), r, xp), (0.0, h), s0,
                        method="DOP853", rtol=1e-13, atol=1e-15)
        np.testing.assert_allclose(core.step(cfg, s0, r, xp, h), sol.y[:, -1], rtol=1e-10,
                                   atol=1e-13)
    assert len(cfg.maps) == 2  # one exponential per step size, reused afterwards




GOLDEN = Path(__file__).parent / "data" / "paper_law_golden.json"


def _golden_runs(model) -> dict:
    """The paper's law in every mode, 10 s at 1 ms, Lambda 0.8, rho 10: every signal at
    every 200th step as exact hex floats."""
    p, d = model.plant, model.design
    out = {}
    for mode in (core.BASELINE, core.MRAC, core.ROBUST, core.CRM):
        cfg = core.make_controller(Ap=p.Ap, Bp=p.Bp, Cp=p.Cp, Kx=d.Kx_paper, Krc=d.Krc_paper,
                                   rho_lambda=10.0, rho_theta=10.0, mode=mode,
                                   crm_gain=5.0 if mode == core.CRM else 0.0)
        setup = simulate.LoopSetup(cfg, plant.plant_from_model(p, Lambda=0.8),
                                   command.make_command())
        rec = simulate.run(setup, 10.0, 1e-3)
        out[core.MODE_NAMES[mode]] = {name: [float(v).hex() for v in rec[name][::200]]
                                      for name in rec.dtype.names}
    return out


def test_default_runs_are_bit_identical_to_the_paper_law(model, write_regression_data):
    """Defaults change nothing: the runtime with every robustness option at its
    default gives, bit for bit, the runs recorded before the options existed (the paper's
    law alone; rewrite with --write-regression-data only on purpose)."""
    got = _golden_runs(model)
    if write_regression_data:
        GOLDEN.write_text(json.dumps(got, indent=0, sort_keys=True) + "\n")
        pytest.skip("golden runs written")
    ref = json.loads(GOLDEN.read_text())
    for mode, signals in ref.items():
        for name, values in signals.items():
            # bit for bit on the machine that recorded them; elsewhere within 1e-12 of each
            # signal's scale: numpy's BLAS picks its kernel by CPU, and another kernel
            # changes the last bits (measured: 5e-15 of the scale on another CPU); an
            # option's default that acted would move them by far more
            want = np.array([float.fromhex(v) for v in values])
            have = np.array([float.fromhex(v) for v in got[mode][name]])
            scale = max(float(np.abs(want).max()), 1e-300)
            assert float(np.abs(have - want).max()) <= 1e-12 * scale, (mode, name)
