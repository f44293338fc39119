"""The stable communication step and the delay margin (racfmu margins).

Each prediction of :mod:`racfmu.design.frozen_loop` is checked against something it did not
compute: the sampled-data loop against one built here step by step from scipy's ZOH
discretization (``scipy.signal.cont2discrete``), the step limit against the spectral radius
of that matrix on both sides, the co-simulated onset of divergence through the native FMUs
against the prediction (the robust compensator's loop, where the frozen model applies), and
the delay margin (a frequency-domain number) against the eigenvalues of the loop closed
through a Pade approximant of the delay.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
from types import SimpleNamespace

import numpy as np
import pytest
from racfmu.design import frozen_loop as dm
from racfmu.study.cosim_margins import cosim_delay_margin, cosim_max_step, frozen_loop
from scipy.linalg import expm
from scipy.signal import cont2discrete, tf2ss


@pytest.fixture(scope="module")
def loops(model):
    d = model.design
    design = SimpleNamespace(Kx=d.Kx_paper, Krc=d.Krc_paper)  # the gains of an FmuDesign
    return {mode: frozen_loop(model, design, mode, 10.0) for mode in ("mrac", "robust", "crm")}


def _by_hand(model, Lambda, h, order):
    """The robust loop's one-step map, from the scheme's words: u_k from x_p (GS) or its
    last value (Jacobi), the plant's ZOH step, x_e += h (r - C_p x_p), x_m by e^{A_m h}."""
    p, d = model.plant, model.design
    Ap, Bp, Cp = np.asarray(p.Ap), np.ravel(p.Bp), np.ravel(p.Cp)
    Kx, Krc = np.ravel(d.Kx_paper), np.ravel(d.Krc_paper)
    Phi, Gam, *_ = cont2discrete((Ap, (Bp * Lambda).reshape(-1, 1), np.eye(3),
                                  np.zeros((3, 1))), h, method="zoh")
    A = np.block([[Ap, np.zeros((3, 1))], [-Cp.reshape(1, -1), np.zeros((1, 1))]])
    Em = expm((A + np.vstack([Bp.reshape(-1, 1), [[0.0]]]) @ Kx.reshape(1, -1)) * h)
    jac = order == "jacobi"
    dim = 8 + (3 if jac else 0)

    def f(z):
        xp, xe, xm = z[:3], z[3], z[4:8]
        x_seen = np.append(z[8:11] if jac else xp, xe)
        u = Kx @ x_seen + Krc @ (x_seen - xm)
        out = np.concatenate([Phi @ xp + Gam[:, 0] * u, [xe - h * Cp @ xp], Em @ xm])
        return np.concatenate([out, xp]) if jac else out

    return np.column_stack([f(np.eye(dim)[:, i]) for i in range(dim)])


@pytest.mark.parametrize("order", dm.ORDERS)
@pytest.mark.parametrize(("Lambda", "h"), [(0.5, 0.001), (1.0, 0.01), (0.8, 0.02)])
def test_the_sampled_loop_is_the_scheme(model, loops, order, Lambda, h):
    got = dm.sampled_loop(loops["robust"], Lambda, h, order)
    assert np.allclose(got, _by_hand(model, Lambda, h, order), rtol=1e-12, atol=1e-13)


@pytest.mark.parametrize("order", dm.ORDERS)
def test_h_max_is_where_the_radius_crosses_one(model, loops, order):
    """On the matrix built by hand: stable 1 % below the predicted step, unstable 1 % above
    (at Lambda = 1, the range's worst case for the compensator)."""
    h = dm.max_stable_step(loops["robust"], tuple(model.design.Lambda_range), order)
    assert 1e-3 < h < 0.05
    radius = [max(abs(np.linalg.eigvals(_by_hand(model, 1.0, k * h, order))))
              for k in (0.99, 1.01)]
    assert radius[0] < 1.0 <= radius[1]
    if order == "jacobi":  # one step of delay: about half the Gauss-Seidel limit
        gs = dm.max_stable_step(loops["robust"], tuple(model.design.Lambda_range))
        assert 0.35 * gs < h < 0.65 * gs


@pytest.mark.parametrize("order", dm.ORDERS)
def test_the_cosimulated_onset_is_the_prediction(model, loops, built, order):
    """Robust MRAC through the native FMUs (C loop), Lambda = 1, with the C loop's
    Gauss-Seidel and Jacobi exchange: the largest step at which the adaptive nonlinear loop
    holds is within 20 % of the frozen prediction of that order (measured: 9.76 against
    9.74 ms, 4.83 against 4.83 ms); just above it the run is lost."""
    native = built / "native"
    predicted = dm.max_stable_step(loops["robust"], (1.0, 1.0), order, n_lambda=1)
    h, runs = cosim_max_step(native / "ClosedLoop.ssp", native / "racloop.so", "robust", 1.0,
                             coupling=order)
    assert h is not None and abs(h - predicted) <= 0.2 * predicted, (h, predicted, runs)
    assert any(v != "ok" and hh > h for hh, v in runs)


def test_jacobi_is_the_same_scheme_in_both_masters(built):
    """The Jacobi exchange of our Python master (pythonfmu FMUs) and of the C loop (native
    FMUs) give the same record to the bit, and it is not the Gauss-Seidel one: u at t_k
    reflects x(t_{k-1}), one step later."""
    from racfmu.cosim import CSession, run_ssp

    kw = {"scenario": "lambda0.8-rho1", "stop_time": 2.0, "step_size": 0.004}
    a = run_ssp(built / "ClosedLoop.ssp", coupling="jacobi", **kw)
    with CSession(built / "native" / "ClosedLoop.ssp", built / "native" / "racloop.so") as s:
        b = s.run(coupling="jacobi", **kw)
        gs = s.run(**kw)
        with pytest.raises(Exception, match="coupling: expected one of gauss-seidel, jacobi"):
            s.run(coupling="parallel", **kw)
    assert a.data.dtype.names == b.data.dtype.names
    for name in a.data.dtype.names:
        assert np.array_equal(a.data[name], b.data[name]), name
    # the plant's u at t_k is the controller's u of the GS exchange one point earlier only
    # at k = 1 (the states differ after that): check the first exchange after t0
    assert b.data["plant.u"][0] == gs.data["plant.u"][0]  # (t0: exchanged in order by both)
    assert not np.array_equal(b.data["plant.theta"], gs.data["plant.theta"])


@pytest.mark.parametrize("family", ["python", "native"])
def test_u_delay_delays_the_command(built, family):
    """The plant FMU alone: with u_delay = 3 h its deflection delta_e at t_k is the u it was
    given at t_{k-3} (0 before), exactly; a delay that is not a whole number of steps, and
    a step that changes during a delayed run, get fmi2Error naming u_delay."""
    from fmpy import extract, read_model_description
    from fmpy.fmi2 import FMU2Slave

    fmu = built / ("native/fmi2" if family == "native" else "") / "AircraftShortPeriod.fmu"
    md = read_model_description(str(fmu))
    vr = {v.name: v.valueReference for v in md.modelVariables}
    where = extract(str(fmu))
    logs: list[str] = []

    def run(u_delay: float, steps: list[float]) -> list[float]:
        s = FMU2Slave(guid=md.guid, unzipDirectory=where,
                      modelIdentifier=md.coSimulation.modelIdentifier, instanceName="p")
        s.instantiate(loggingOn=True, callbacks=None)
        s.setupExperiment(startTime=0.0)
        s.enterInitializationMode()
        s.setReal([vr["u_delay"]], [u_delay])
        s.exitInitializationMode()
        out, t = [], 0.0
        try:
            for k, h in enumerate(steps):
                s.setReal([vr["u"]], [0.01 * (k + 1)])
                out.append(s.getReal([vr["delta_e"]])[0])
                s.doStep(t, h)
                t += h
        except Exception as exc:  # noqa: BLE001 - fmpy raises on fmi2Error
            logs.append(str(exc))
        finally:
            s.terminate()
            s.freeInstance()
        return out

    h = 0.002
    got = run(3 * h, [h] * 8)
    assert got == [0.0, 0.0, 0.0] + [0.01 * (k - 2) for k in range(3, 8)]
    assert run(0.0, [h] * 3) == [0.01, 0.02, 0.03]  # no delay: u itself
    assert len(run(2.5 * h, [h] * 3)) == 1 and logs  # refused at the first doStep
    assert len(run(2 * h, [h, h, 2 * h, h])) == 3  # the step changed: refused at the third


def test_the_cosimulated_delay_margin_is_the_prediction(model, loops, built):
    """The plant's u_delay through the native FMUs, Lambda = 1: where the frozen model
    applies (robust MRAC, whose K_rc carries the loop; MRAC at rho = 0.01, whose estimates
    barely move) the largest delay at which the loop holds is within 20 % of the frozen
    loop's phase margin / crossover (measured 7 against 7.56 ms, 624 against 585 ms);
    where the adaptation is fast (MRAC at rho = 100) it is not: the delay margin falls
    with the adaptation gain, the classical objection to MRAC."""
    native = built / "native"
    ssp, lib = native / "ClosedLoop.ssp", native / "racloop.so"
    rho = lambda r: {"controller": {"rho_lambda": r, "rho_theta": r}}  # noqa: E731
    for mode, r in (("robust", 1.0), ("mrac", 0.01)):
        predicted = dm.delay_margin(loops[mode], 1.0).delay
        d, runs = cosim_delay_margin(ssp, lib, mode, 1.0, rho(r))
        assert d is not None and abs(d - predicted) <= 0.2 * predicted, (mode, d, predicted)
        assert any(v != "ok" and x > d for x, v in runs)
    fast, _ = cosim_delay_margin(ssp, lib, "mrac", 1.0, rho(100.0))
    slow, _ = cosim_delay_margin(ssp, lib, "mrac", 1.0, rho(0.01))
    assert fast is not None and slow is not None and fast < 0.5 * slow


def _closed_with_delay(loop, Lambda, tau, order=8):
    """Eigenvalues of the loop closed through e^{-s tau} at the plant input, the delay as
    its [N/N] Pade approximant: sum_k c_k (-s tau)^k / sum_k c_k (s tau)^k with
    c_k = (2N - k)! N! / ((2N)! k! (N - k)!)."""
    from math import factorial

    A, B, C, _ = dm.loop_at_plant_input(loop, Lambda)
    if tau == 0:
        return np.linalg.eigvals(A + B @ C)
    N = order
    c = [factorial(2 * N - k) * factorial(N) / (factorial(2 * N) * factorial(k) *
                                               factorial(N - k)) for k in range(N + 1)]
    num = [c[k] * (-tau) ** k for k in range(N, -1, -1)]  # highest power first
    den = [c[k] * tau ** k for k in range(N, -1, -1)]
    Ad, Bd, Cd, Dd = tf2ss(num, den)
    n, m = A.shape[0], Ad.shape[0]
    # u_in = delay(u_out), u_out = C x: x' = A x + B (Cd w + Dd C x), w' = Ad w + Bd C x
    big = np.block([[A + B @ Dd @ C, B @ Cd], [Bd @ C, Ad]])
    assert big.shape == (n + m, n + m)
    return np.linalg.eigvals(big)


@pytest.mark.parametrize("Lambda", [0.5, 1.0])
def test_the_delay_margin_by_the_eigenvalues_of_the_delayed_loop(loops, Lambda):
    """Robust MRAC's frozen loop: stable with 90 % of the delay margin, unstable with 110 %
    (the delay as a Pade approximant of order 8), and stable without delay."""
    loop = loops["robust"]
    m = dm.delay_margin(loop, Lambda)
    assert 1e-3 < m.delay < 0.1 and 60 < m.phase_margin < 120
    assert max(_closed_with_delay(loop, Lambda, 0.0).real) < 0
    assert max(_closed_with_delay(loop, Lambda, 0.9 * m.delay).real) < 0
    assert max(_closed_with_delay(loop, Lambda, 1.1 * m.delay).real) > 0


def test_mrac_and_crm_have_the_baseline_margins(loops):
    """With the estimates frozen at 0 MRAC and CRM are the LQR-PI loop: the same numbers,
    much larger than robust MRAC's (its K_rc is a high-gain error feedback)."""
    a, b, r = (dm.max_stable_step(loops[k], (0.5, 1.0)) for k in ("mrac", "crm", "robust"))
    assert a == b and a > 20 * r


@pytest.mark.parametrize("omega", [None, 30.0])
def test_l1_cosimulated_delay_margin_is_its_sampled_loops(model, design, built, omega):
    """L1 (mode 4) through the native FMUs (the nonlinear plant of eq. 32-34, d_p on),
    Lambda = 1, the shipped l1_omega and 30 rad/s: the largest u_delay at which the loop
    holds is within 10 % of the linear sampled loop's (racfmu.design.frozen_loop.l1_delay_margin;
    measured 111 against 109 ms at 10 rad/s), and a longer delay was lost; a faster filter
    has a smaller margin."""
    from racfmu.design.frozen_loop import l1_config

    native = built / "native"
    cfg = l1_config(design.fmu, omega)
    predicted = dm.l1_delay_margin(cfg, 1.0)
    over = {"controller": {"l1_omega": omega}} if omega else None
    d, runs = cosim_delay_margin(native / "ClosedLoop.ssp", native / "racloop.so", "l1", 1.0,
                                 over)
    assert d is not None and abs(d - predicted) <= 0.1 * predicted, (d, predicted)
    assert any(v != "ok" and x > d for x, v in runs)
    if omega is None:
        assert design.fmu.delay_margin[4] == pytest.approx(
            min(dm.l1_delay_margin(cfg, lam) for lam in (0.5, 1.0)))
    else:
        assert predicted < 0.6 * dm.l1_delay_margin(l1_config(design.fmu), 1.0)


def test_racfmu_margins_command(tmp_path):
    res = subprocess.run([sys.executable, "-m", "racfmu.cli", "margins", "--no-cosim",
                          "--out", str(tmp_path)], capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr
    got = json.loads((tmp_path / "margins.json").read_text())
    assert set(got["modes"]) == {"mrac", "robust", "crm", "l1"}
    assert 0.05 < got["modes"]["l1"]["delay_margin"]["Lambda=1"]["delay"] < 0.2
    robust = got["modes"]["robust"]
    assert 0.005 < robust["h_max_predicted"]["gauss-seidel"] < 0.02
    assert robust["h_max_cosimulated"] is None and robust["delay_margin_cosimulated"] is None
    assert "robust" in res.stdout and "margins.json" in res.stdout
    bad = subprocess.run([sys.executable, "-m", "racfmu.cli", "margins", "--modes", "lqr",
                          "--no-cosim"], capture_output=True, text=True, timeout=600)
    assert bad.returncode != 0 and "lqr" in bad.stderr
    assert len(bad.stderr.strip().splitlines()) == 1


def _controller_log(fmu, steps, mode=2):
    """The controller FMU alone (fmpy, our logging callbacks): ``steps`` doSteps from t = 0
    in ``mode``; the messages it logged and the statuses doStep returned."""
    from fmpy import extract, read_model_description
    from fmpy.fmi2 import FMU2Slave
    from racfmu.battery.host import logging_callbacks

    md = read_model_description(str(fmu))
    vr = {v.name: v.valueReference for v in md.modelVariables}
    log: list[tuple[int, str]] = []
    cb = logging_callbacks(lambda env, inst, status, cat, msg: log.append((status,
                                                                           msg.decode())))
    s = FMU2Slave(guid=md.guid, unzipDirectory=extract(str(fmu)),
                  modelIdentifier=md.coSimulation.modelIdentifier, instanceName="c")
    s.instantiate(callbacks=cb)
    statuses = []
    try:
        s.setupExperiment(startTime=0.0)
        s.enterInitializationMode()
        s.setInteger([vr["mode"]], [mode])
        s.exitInitializationMode()
        t = 0.0
        for h in steps:
            statuses.append(s.dll.fmi2DoStep(s.component, t, h, 1))
            t += h
        s.terminate()
    finally:
        s.freeInstance()
    return [m for st, m in log if st == 1], statuses


@pytest.mark.parametrize("family", ["python", "native"])
def test_the_controller_warns_once_above_its_stable_step(built, family):
    """h_max[mode + 1] (the design's, 9.74 ms for robust MRAC): a doStep above it
    logs one warning per run naming h and the limit, and still returns fmi2OK; below it and
    in a mode whose limit is larger nothing is logged."""
    fmu = (built if family == "python" else built / "native" / "fmi2") / \
        "RobustAdaptiveController.fmu"
    warned, statuses = _controller_log(fmu, [0.005, 0.02, 0.02])
    assert statuses == [0, 0, 0]
    assert len(warned) == 1 and "h = 0.02 s is above h_max = 0.00974" in warned[0]
    assert "mode 2" in warned[0]
    quiet, _ = _controller_log(fmu, [0.009, 0.009])
    assert quiet == []
    mrac, _ = _controller_log(fmu, [0.02, 0.5], mode=1)
    assert mrac == []


def test_the_design_carries_the_delay_margins(design, loops):
    """The design's fmu block (and so the controller's documentation) has each mode's delay
    margin, the smallest over the Lambda range: for robust MRAC the loop closed through the
    Pade delay is stable at 90 % of it and unstable at 110 % at the worst end (Lambda = 1);
    with the estimates frozen baseline, MRAC and CRM are the LQR-PI loop (one number)."""
    d = design.fmu.delay_margin
    # (the same loop computed three times: equal but for the last bits, which numpy's BLAS
    # kernel of the CPU decides)
    assert len(d) == 5 and d[2] < d[1] / 20
    assert math.isclose(d[0], d[1], rel_tol=1e-12) and math.isclose(d[1], d[3], rel_tol=1e-12)
    for lam, stable in ((1.0, (True, False)), (0.5, (True, True))):
        got = [max(_closed_with_delay(loops["robust"], lam, k * d[2]).real) < 0
               for k in (0.9, 1.1)]
        assert tuple(got) == stable, lam


def test_a_u_delay_refusal_says_the_same_in_both_families(built):
    """u_delay = 0.005 + 1e-10 s at 1 ms (2e-8 off 5 steps, beyond the 1e-9 accepted): both
    families refuse it at the first doStep with the Python runtime's words, which show the
    delay as given and the nearest delay that is accepted (never a rounded "0.005 s (5
    steps)" that looks valid)."""
    from racfmu.errors import ParameterError
    from racfmu.runtime import plant
    from test_fmus import Instance

    with pytest.raises(ParameterError) as info:
        plant.delay_steps(0.005 + 1e-10, 0.001, 0.0)
    words = str(info.value)
    assert "got 0.0050000001 s (5.0000001 steps)" in words and "e.g. 0.005 s (5 steps)" in words
    for fmu in (built / "AircraftShortPeriod.fmu",
                built / "native" / "fmi2" / "AircraftShortPeriod.fmu"):
        inst = Instance(fmu)
        inst.init(u_delay=0.005 + 1e-10)
        with pytest.raises(Exception):  # noqa: B017 - fmpy's plain exception on fmi2Error
            inst.fmu.doStep(0.0, 0.001)
        assert any(m.endswith(words) for _, m in inst.log), (fmu, inst.log)
        inst.fmu.freeInstance()


def test_the_step_search_stops_at_its_upper_end(model, loops):
    """max_stable_step returns h_hi itself when every step up to it is stable (its
    contract): half the limit as the upper end gives exactly that, not the limit beyond."""
    lam = tuple(model.design.Lambda_range)
    h = dm.max_stable_step(loops["robust"], lam)
    assert dm.max_stable_step(loops["robust"], lam, h_hi=0.5 * h) == 0.5 * h
