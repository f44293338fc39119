"""Mode 4, L1 adaptive control (beyond the paper): the state predictor, the
piecewise-constant adaptation law and the low-pass filter C(s), checked against things that
do not come from racfmu.runtime.core:

- an implementation in this file, written from the equations (Hovakimyan & Cao 2010,
  sec. 2.2 and 3.3; Xargay, Hovakimyan & Cao 2010 for the unmatched estimate) with scipy:
  Phi(T) in its closed form A_s^-1 (e^{A_s T} - I), LAPACK's solve for [B B_um]^-1 and the
  predictor over a step by its own variation-of-constants formula, on a scalar plant and on
  the GTM plant (eq. 33);
- the closed form of the law's steady estimate under a constant disturbance;
- the filter's bandwidth, read from the spectra of a co-simulation through the FMU.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.linalg as sla
from racfmu.cosim.master import run_ssp
from racfmu.errors import ParameterError
from racfmu.runtime import command, core, plant
from racfmu.study import simulate


@pytest.fixture
def ctrl(model):
    p, d = model.plant, model.design
    base = {"Ap": p.Ap, "Bp": p.Bp, "Cp": p.Cp, "Kx": d.Kx_paper, "Krc": d.Krc_paper,
            "rho_lambda": 1.0, "rho_theta": 1.0, "mode": core.L1}
    return lambda **kw: core.make_controller(**{**base, **kw})


class IndependentL1:
    """L1 adaptive control written from the equations with scipy (not the runtime's maps).

    Augmented x = [x_p; x_e], x_e' = r - C_p x_p. Predictor
    x_hat' = A_s (x_hat - x) + [A_p x_p + B_p u; r - C_p x_p] + B s_m + B_um s_um, with
    x_p and u held and x_e = x_e(t_k) + c tau over the step; law
    [B B_um] s = -Phi(T)^-1 e^{A_s T} (x_hat - x), Phi(T) = A_s^-1 (e^{A_s T} - I);
    u = K_x^T x + u_f, u_f' = omega (-s_m - u_f).
    """

    def __init__(self, Ap, Bp, Cp, Kx, As, omega, h):
        self.Ap, self.Bp, self.Cp = (np.atleast_2d(Ap), np.ravel(Bp), np.ravel(Cp))
        self.n_p = len(self.Bp)
        self.n = self.n_p + 1
        self.Kx, self.As, self.omega, self.h = np.ravel(Kx), np.asarray(As), omega, h
        self.B = np.append(self.Bp, 0.0)
        k = int(np.argmax(np.abs(self.B)))
        others = [np.eye(self.n)[:, j] for j in range(self.n) if j != k]
        self.BB = np.column_stack([self.B, *others])  # [B B_um]
        self.eA = sla.expm(self.As * h)
        self.Phi = np.linalg.solve(self.As, self.eA - np.eye(self.n))
        self.xh = None
        self.xe = 0.0
        self.uf = 0.0
        self.sigma = np.zeros(self.n)

    def u(self, xp):
        return float(self.Kx @ np.append(xp, self.xe)) + self.uf

    def step(self, r, xp, u):
        h, n = self.h, self.n
        x = np.append(xp, self.xe)
        if self.xh is None:
            self.xh = x.copy()
        self.sigma = np.linalg.solve(self.BB, -np.linalg.solve(self.Phi, self.eA @ (self.xh - x)))
        v = self.BB @ self.sigma
        c = r - float(self.Cp @ xp)
        f = np.append(self.Ap @ xp + self.Bp * u, c)  # the known dynamics, x_p held
        # x_hat(h) = e^{A_s h} x_hat + int_0^h e^{A_s (h - s)} (-A_s x(s) + f + v) ds with
        # x(s) = x + c s e_n: int e^{A_s (h-s)} ds = Phi and
        # int e^{A_s (h-s)} s ds = A_s^-1 (Phi - h I)
        en = np.eye(n)[:, -1]
        ramp = np.linalg.solve(self.As, self.Phi - h * np.eye(n))
        self.xh = (self.eA @ self.xh + self.Phi @ (-self.As @ x + f + v)
                   - ramp @ (self.As @ en) * c)
        a = math.exp(-self.omega * h)
        self.uf = a * self.uf + (1 - a) * -self.sigma[0]
        self.xe += c * h


def _against_independent(cfg, ind, plant_step, xp0, r_of, n_steps, h):
    """The in-process loop of the runtime (simulate.run's scheme) and the independent L1 on
    the same plant: the largest relative difference in u and sigma_hat."""
    s = core.initial_state(cfg)
    xp = xp2 = xp0
    i, n = cfg.l1_offset, cfg.n
    worst_u = worst_s = 0.0
    scale_u = scale_s = 1e-12
    for k in range(n_steps):
        t = k * h
        r = r_of(t)
        co = core.control(cfg, s, xp)
        u2 = ind.u(np.array(xp2))
        worst_u = max(worst_u, abs(co.u - u2))
        scale_u = max(scale_u, abs(u2))
        s = core.step(cfg, s, r, xp, h, u=co.u)
        ind.step(r, np.array(xp2), u2)
        sig = np.array(s[i + n + 1 : i + 2 * n + 1])
        worst_s = max(worst_s, float(np.max(np.abs(sig - ind.sigma))))
        scale_s = max(scale_s, float(np.max(np.abs(ind.sigma))))
        xp = plant_step(t, xp, co.u)
        xp2 = plant_step(t, xp2, u2)
    return worst_u / scale_u, worst_s / scale_s, scale_s


def test_l1_law_against_an_independent_implementation_on_the_gtm(model, ctrl):
    """Mode 4 on the GTM plant (eq. 33, Lambda 0.6, the paper's matched theta_p alpha^2,
    alpha^3 of eq. 34, 10 deg square wave): u and the estimates [sigma_m_hat, sigma_um_hat]
    of the runtime equal the scipy implementation above to 1e-8 of their range over 5 s at
    h = 1 ms. Catches a sign of the law, a wrong Phi, B_um, filter gain, a predictor
    without its A_s term or with x_e held."""
    cfg = ctrl(l1_omega=15.0)
    h = 1e-3
    p = model.plant
    ind = IndependentL1(p.Ap, p.Bp, p.Cp, model.design.Kx_paper, np.array(cfg.Am), 15.0, h)
    pcfg = plant.plant_from_model(p, Lambda=0.6)
    rcfg = command.make_command()
    du, ds, scale = _against_independent(
        cfg, ind, lambda t, x, u: plant.step(pcfg, t, x, u, h), (0.02, 0.0, 0.0),
        lambda t: command.pitch_command(rcfg, t), 5000, h)
    assert scale > 1e-3  # the estimates are not trivially 0
    assert du < 1e-8 and ds < 1e-8, (du, ds)


def test_l1_law_against_an_independent_implementation_on_a_scalar_plant():
    """A first-order plant x' = -2 x + 3 (Lambda u + d) (n_p = 1, x = [x; x_e], Lambda =
    0.5, d = 0.05, stepped exactly) with a predictor A_s that is not A_m (diagonal, -5 and
    -7), at h = 5 ms: the same agreement."""
    Ap, Bp, Cp, Kx = np.array([[-2.0]]), np.array([3.0]), np.array([1.0]), np.array([-1.0, 2.0])
    As = np.diag([-5.0, -7.0])
    h = 5e-3
    cfg = core.make_controller(Ap=Ap, Bp=Bp, Cp=Cp, Kx=Kx, Krc=np.zeros(2), rho_lambda=0.0,
                               rho_theta=0.0, mode=core.L1, l1_omega=4.0, l1_As=As,
                               regressor=((0, 2),))
    ind = IndependentL1(Ap, Bp, Cp, Kx, As, 4.0, h)
    e = math.exp(-2.0 * h)

    def step(t, x, u):
        return (e * x[0] + (e - 1.0) / -2.0 * 3.0 * (0.5 * u + 0.05),)

    du, ds, scale = _against_independent(cfg, ind, step, (0.02,),
                                         lambda t: 0.2 if t < 1 else -0.1, 800, h)
    assert scale > 1e-3
    assert du < 1e-8 and ds < 1e-8, (du, ds)


def test_piecewise_constant_estimate_on_a_constant_disturbance():
    """The law's closed form. On x_p' = a x_p + b (Lambda u + d), d constant, stepped
    exactly (zero-order hold), the loop settles with x_p = 0 (integral action) and x_hat -
    x constant, where x_tilde = e^{A_s T} x_tilde + Phi (v - B sigma_m) and
    v = -Phi^-1 e^{A_s T} x_tilde give v = e^{A_s T} B sigma_m with the true matched
    uncertainty sigma_m = (Lambda - 1) u + d: sigma_hat = [B B_um]^-1 e^{A_s T} B sigma_m.
    A law with the wrong sign, Phi or e^{A_s T} misses it."""
    a, b, Lam, d, h = -1.5, 2.0, 0.7, 0.3, 1e-2
    Kx = np.array([-1.0, 1.0])
    cfg = core.make_controller(Ap=[[a]], Bp=[b], Cp=[1.0], Kx=Kx, Krc=np.zeros(2),
                               rho_lambda=0.0, rho_theta=0.0, mode=core.L1, l1_omega=20.0,
                               regressor=((0, 2),))
    eA = math.exp(a * h)
    g = (eA - 1.0) / a * b
    s, xp = core.initial_state(cfg), 0.1
    for _ in range(4000):  # 40 s: every mode of the loop has settled
        u = core.control(cfg, s, (xp,)).u
        s = core.step(cfg, s, 0.0, (xp,), h, u=u)
        xp = eA * xp + g * (Lam * u + d)
    u = core.control(cfg, s, (xp,)).u
    assert abs(xp) < 1e-10
    sigma_m = (Lam - 1.0) * u + d
    As = np.array(cfg.l1.As)
    v = sla.expm(As * h) @ np.array([b, 0.0]) * sigma_m
    expected = np.linalg.solve(np.column_stack([[b, 0.0], [0.0, 1.0]]), v)
    i = cfg.l1_offset
    got = np.array(s[i + 3 : i + 5])
    np.testing.assert_allclose(got, expected, rtol=1e-7, atol=1e-12)
    assert abs(got[0] - sigma_m) > 1e-4 * abs(sigma_m)  # (the T-lag is there: not sigma_m)
    # and the filter's output cancels it: u_f = -sigma_m_hat in steady state
    assert s[i + 2] == pytest.approx(-got[0], rel=1e-9)


@pytest.mark.parametrize("omega", [5.0, 20.0])
def test_the_filter_bandwidth_in_the_spectrum_of_u(built, omega):
    """Through the FMU (our master, the noise scenario: sensor noise makes sigma_m_hat
    broadband): the transfer from -sigma_m_hat to u_ad = u_f estimated from their spectra
    (Welch, 60 s at 1 kHz) has its -3 dB point at l1_omega within 5 %, and the gain at 4
    times it within 2 dB of the first-order -12.3 dB."""
    from scipy import signal

    res = run_ssp(built / "ClosedLoop.ssp", scenario="noise-lambda0.8-rho1", mode="l1",
                  stop_time=60.0, overrides={"controller": {"l1_omega": omega}})
    assert res.diverged_at is None
    x = -res.data["controller.sigma_m_hat"]
    y = res.data["controller.u_ad"]
    fs = 1000.0
    f, Pxy = signal.csd(x, y, fs=fs, nperseg=2**15)
    _, Pxx = signal.welch(x, fs=fs, nperseg=2**15)
    w = 2 * np.pi * f
    band = (w > 0.1 * omega) & (w < 20 * omega)
    ws, gain_db = w[band], 20 * np.log10(np.abs(Pxy / Pxx)[band])
    assert abs(gain_db[0]) < 0.3  # the pass band: C(0) = 1
    j = int(np.argmax(gain_db < -3.0103))
    cross = np.interp(-3.0103, gain_db[[j, j - 1]], ws[[j, j - 1]])
    assert abs(cross / omega - 1.0) < 0.05, (cross, omega)
    at4 = np.interp(4 * omega, ws, gain_db)
    assert abs(at4 - 10 * np.log10(1 / 17)) < 2.0, at4


def test_l1_parameters_refused_just_outside_their_range(ctrl, model):
    """l1_omega > 0 (0 and -1e-9 refused, 1e-9 accepted), finite; l1_As Hurwitz (A_m with
    its largest eigenvalue moved to +1e-3 refused, to -1e-3 accepted); Bp = 0 refused (A_m
    cannot be Hurwitz); mode 5 refused."""
    for bad in (0.0, -1e-9, math.inf, math.nan):
        with pytest.raises(ParameterError, match="l1_omega: expected"):
            ctrl(l1_omega=bad)
    assert ctrl(l1_omega=1e-9).l1.omega == 1e-9
    Am = np.array(ctrl().Am)
    lam, V = np.linalg.eig(Am)
    for shift, ok in ((1e-3, False), (-1e-3, True)):
        top = np.argmax(lam.real)
        moved = lam.copy()
        moved[top] = shift + 1j * lam[top].imag
        if abs(lam[top].imag) > 0:  # keep the matrix real: move the pair
            pair = np.argmin(np.abs(lam - np.conj(lam[top])))
            moved[pair] = np.conj(moved[top])
        As = np.real(V @ np.diag(moved) @ np.linalg.inv(V))
        if ok:
            assert ctrl(l1_As=As).mode == core.L1
        else:
            with pytest.raises(ParameterError, match="l1_As: expected a Hurwitz matrix"):
                ctrl(l1_As=As)
    with pytest.raises(ParameterError, match=r"l1_As: expected shape \(4, 4\)"):
        ctrl(l1_As=np.eye(3))
    # B = 0 would leave [B B_um] singular: A_m Hurwitz already refuses it (x_e's column)
    with pytest.raises(ParameterError, match="Kx: expected A_m = A"):
        ctrl(Bp=np.zeros(3), Kx=np.zeros(4), Ap=-np.eye(3))
    with pytest.raises(ParameterError, match="mode: expected one of 0, 1, 2, 3, 4, got 5"):
        ctrl(mode=5)


def test_l1_in_process_equals_the_fmus(built, ctrl, model):
    """The in-process simulator and the pythonfmu FMUs under our master give the same bits
    in mode 4 (one implementation behind both)."""
    from fmpy import read_model_description

    md = read_model_description(str(built / "RobustAdaptiveController.fmu"))
    start = {v.name: float(v.start) for v in md.modelVariables
             if v.causality == "parameter" and v.type == "Real"}

    def arr(name, *shape):
        names = [f"{name}[{i + 1}]" for i in range(shape[0])] if len(shape) == 1 else [
            f"{name}[{i + 1},{j + 1}]" for i in range(shape[0]) for j in range(shape[1])]
        return np.array([start[k] for k in names]).reshape(shape)

    res = run_ssp(built / "ClosedLoop.ssp", scenario="lambda0.8-rho1", mode="l1",
                  stop_time=5.0)
    cfg = ctrl(Ap=arr("Ap", 3, 3), Bp=arr("Bp", 3), Cp=arr("Cp", 3), Kx=arr("Kx", 4),
               l1_As=arr("l1_As", 4, 4), l1_omega=start["l1_omega"])
    setup = simulate.LoopSetup(cfg, plant.plant_from_model(model.plant, Lambda=0.8),
                               command.make_command())
    sim = simulate.run(setup, 5.0, 1e-3)
    np.testing.assert_array_equal(sim["u"], res.data["controller.u"])


def test_derivatives_refuse_mode_4(ctrl):
    """The L1 law is sampled: asking for its time derivative is an error, not garbage."""
    cfg = ctrl()
    with pytest.raises(ValueError, match="piecewise constant"):
        core.derivatives(cfg, core.initial_state(cfg), 0.0, (0.0, 0.0, 0.0))


def test_l1_sampled_loop_is_the_independent_one(model, ctrl):
    """racfmu.design.frozen_loop.l1_sampled_loop (made from the runtime's functions) against the
    loop matrix of the independent implementation above with the plant stepped exactly
    (scipy), Lambda 0.7, h = 20 ms, Gauss-Seidel: every eigenvalue of the independent loop
    is one of the runtime's (which has the reference model's e^{A_m h} besides)."""
    from racfmu.design import frozen_loop as dm

    p = model.plant
    h, Lam = 0.02, 0.7
    cfg = ctrl(l1_omega=8.0)
    n_p = 3
    aug = np.zeros((4, 4))
    aug[:3, :3] = p.Ap
    aug[:3, 3] = np.ravel(p.Bp) * Lam
    E = sla.expm(aug * h)

    def one_step(w):
        ind = IndependentL1(p.Ap, p.Bp, p.Cp, model.design.Kx_paper, np.array(cfg.Am), 8.0, h)
        xp, ind.xe, ind.xh, ind.uf = w[:n_p], w[n_p], w[n_p + 1 : n_p + 5], w[-1]
        u = ind.u(xp)
        ind.step(0.0, xp, u)
        return np.concatenate([E[:3, :3] @ xp + E[:3, 3] * u, [ind.xe], ind.xh, [ind.uf]])

    T = np.column_stack([one_step(c) for c in np.eye(n_p + 6)])
    ours = np.linalg.eigvals(dm.l1_sampled_loop(cfg, Lam, h))
    for lam in np.linalg.eigvals(T):
        assert np.min(np.abs(ours - lam)) < 1e-8 * max(1.0, abs(lam)), lam


def test_l1_step_details(ctrl):
    """step() in mode 4 without u uses control()'s u, with u the one given (a limited
    command drives the predictor); the predictor's flag is exactly 1 after a step (the C
    twin's state check accepts 0 and 1 only); the messages whole."""
    cfg = ctrl()
    s, xp, h = core.initial_state(cfg), (0.02, 0.01, -0.01), 1e-3
    u = core.control(cfg, s, xp).u
    assert core.step(cfg, s, 0.1, xp, h) == core.step(cfg, s, 0.1, xp, h, u=u)
    other = core.step(cfg, s, 0.1, xp, h, u=u + 0.01)
    assert other != core.step(cfg, s, 0.1, xp, h, u=u)
    assert other[-1] == 1.0 and s[-1] == 0.0
    with pytest.raises(ValueError) as exc:
        core.derivatives(cfg, s, 0.0, xp)
    assert str(exc.value) == ("mode 4 (L1): the adaptation law is piecewise constant over "
                              "each communication step and has no time derivative; see "
                              "l1_step")
    As = np.array(cfg.Am) + 2.0 * np.eye(4)
    re = np.round(np.sort(np.linalg.eigvals(As).real), 6).tolist()
    with pytest.raises(ParameterError) as exc:
        ctrl(l1_As=As)
    assert str(exc.value) == ("l1_As: expected a Hurwitz matrix (the L1 state predictor's "
                              f"error dynamics), got eigenvalue real parts {re}")
    assert re != np.round(np.sort(np.linalg.eigvals(As).real), 7).tolist()
