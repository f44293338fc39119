"""Run-time assurance (not in the paper): the baseline's safe set from the design, the
monitor in both controller families, and what it does to the loops that break the adaptive
controller.

Independent of our code: the LMI's matrix against the eigenvalues of the closed loop on a
grid of Lambda (numpy), c_max against the ellipsoid's extent found by sampling its boundary,
V against numpy's own (x - x*)^T P_s (x - x*) with x* = -A_m^-1 B_r r from
numpy.linalg.solve, the switch times against the dwell, the fade against its straight line.
"""

from __future__ import annotations

import ctypes
import math
import struct

import numpy as np
import pytest
from racfmu.cosim import Session
from racfmu.cosim.cloop import CSession
from racfmu.design import envelope
from racfmu.errors import ParameterError
from racfmu.runtime import assurance, core
from racfmu.runtime.linear import augment, reference_matrix

RTA_COLS = ("controller.V", "controller.rta_active", "controller.rta_reason",
            "controller.rta_switches")


@pytest.fixture(scope="module")
def loops(built, native):
    """The study's SSP under our Python master (pythonfmu FMUs) and under the C loop
    (native FMUs)."""
    py = Session(built / "ClosedLoop.ssp")
    c = CSession(native / "ClosedLoop.ssp", native / "racloop.so")
    yield py, c
    py.close()
    c.close()


def _run(session, rta, stop=10.0, controller=None, plant=None, **kw):
    ov = {"controller": {"rta": rta, **(controller or {})}, "plant": dict(plant or {})}
    return session.run(scenario=kw.pop("scenario", "lambda0.8-rho1"), mode=kw.pop("mode", "robust"),
                       stop_time=stop, overrides=ov, **kw)


# ------------------------------------------------------------------ the design
def test_the_lmi_matrix_is_a_common_lyapunov_function(design, model):
    """P_s > 0 and A(Lambda)^T P_s + P_s A(Lambda) + 2 a P_s <= 0 on a grid of 41 Lambda over
    the range, not only at its ends (the loop is affine in Lambda), with A(Lambda) = A + Lambda
    B K_x^T built here from the plant's numbers (eq. 4, 7)."""
    rta = design.rta
    P = np.array(rta["P_s"])
    assert np.allclose(P, P.T) and np.linalg.eigvalsh(P).min() > 0
    p = model.plant
    A = np.zeros((4, 4))
    A[:3, :3] = p.Ap
    A[3, :3] = -np.asarray(p.Cp)
    B = np.r_[np.asarray(p.Bp, float), 0.0]
    worst = max(np.linalg.eigvalsh((A + lam * np.outer(B, design.Kx)).T @ P
                                   + P @ (A + lam * np.outer(B, design.Kx))
                                   + 2 * rta["decay"] * P).max()
                for lam in np.linspace(*design.Lambda_range, 41))
    assert worst < 1e-6 * np.abs(P).max()


def test_c_max_is_the_largest_level_inside_every_slab(design):
    """c_max against the ellipsoid itself: 20000 points of its boundary V = c_max have
    |alpha|, |theta - r| and |u| = |K_x^T x| within their bounds, and the slab that binds
    is reached to 0.5 % (a c_max too large by 1 % leaves a slab; b instead of b^2 fails)."""
    rta = design.rta
    P, c = np.array(rta["P_s"]), rta["c_max"]
    rng = np.random.default_rng(3)
    d = rng.standard_normal((20000, 4))
    x = d * np.sqrt(c / np.einsum("ij,jk,ik->i", d, P, d))[:, None]
    ext = {"alpha": np.abs(x[:, 0]).max(), "theta - r": np.abs(x[:, 1]).max(),
           "u": np.abs(x @ design.Kx).max()}
    lim = rta["limits"]
    assert lim == pytest.approx({"alpha": math.radians(30), "theta - r": math.radians(25),
                                 "u": math.radians(30)})
    assert all(ext[k] <= lim[k] * (1 + 1e-9) for k in lim), ext
    assert max(ext[k] / lim[k] for k in lim) > 0.995
    assert rta["V_trip"] == pytest.approx(0.5 * c) and rta["V_back"] == pytest.approx(0.25 * c)


def test_the_check_by_simulation_holds_and_is_printed(design):
    """The design flew the baseline from 12 boundary points at both ends of the Lambda range:
    V stayed below c_max and every slab held (the linear guarantee); racfmu design prints
    P_s, c_max and the check."""
    from racfmu.design.summary import summary_text

    ck = design.rta["check"]
    assert ck["holds"] and ck["points"] == 12
    assert 0.9 < ck["linear"]["V"] <= 1.0 and ck["linear"]["alpha"] <= 1.0
    text = summary_text(design)
    assert "run-time assurance" in text and "c_max = 1.0000" in text and "holds" in text
    assert f"{design.rta['P_s'][0][0]:9.4f}" in text


def test_check_envelope_sees_a_set_that_is_not_invariant(design, model):
    """The check can fail: the same P_s with c_max tripled leaves the slabs."""
    env = envelope.Envelope(P_s=np.array(design.rta["P_s"]), c_max=3 * design.rta["c_max"],
                            limits=design.rta["limits"], levels={}, decay=0.05, lmi_margin=0.0)
    out = envelope.check_envelope(env, model.plant, design.Kx, design.Lambda_range)
    assert not out["holds"] and out["linear"]["alpha"] > 1.0


# ------------------------------------------------------------------ the monitor's numbers
def test_V_is_the_quadratic_form_about_the_equilibrium(loops, design, model):
    """controller.V at every point of a run against numpy: x* = -A_m^-1 B_r r by
    numpy.linalg.solve, V = (x - x*)^T P_s (x - x*) with x = [alpha, theta, q, xe]."""
    py, _ = loops
    d = _run(py, True, stop=3.0).data
    aug = augment(model.plant.Ap, model.plant.Bp, model.plant.Cp)
    xr = -np.linalg.solve(reference_matrix(aug, design.Kx), aug.Br[:, 0])
    P = np.array(design.rta["P_s"])
    x = np.c_[d["plant.alpha"], d["plant.theta"], d["plant.q"], d["controller.xe"]]
    dx = x - d["command.r"][:, None] * xr
    assert np.allclose(d["controller.V"], np.einsum("ij,jk,ik->i", dx, P, dx), rtol=1e-12,
                       atol=1e-15)


@pytest.mark.parametrize("scenario,mode", [("lambda0.8-rho1", "robust"),
                                           ("lambda0.5-rho10", "mrac"), ("lambda0.8-rho1", "l1")])
def test_no_trip_means_the_same_bits(loops, scenario, mode):
    """With rta on and no switch, every recorded signal has the bits of the run with rta off,
    in both families (the paper's runs keep their numbers)."""
    for s in loops:
        off = _run(s, False, stop=40.0, scenario=scenario, mode=mode).data
        on = _run(s, True, stop=40.0, scenario=scenario, mode=mode).data
        assert on["controller.rta_switches"][-1] == 0
        for k in off.dtype.names:
            if k not in RTA_COLS:
                assert np.array_equal(off[k], on[k]), (type(s).__name__, k)


def _first(d, col="controller.rta_active"):
    on = np.flatnonzero(d[col] > 0)
    return float(d["time"][on[0]]) if on.size else None


CASES = {  # reason: (overrides, what)
    1: ({"plant": {"u_delay": 0.02}}, "robust MRAC, 20 ms transport delay"),
    3: ({"controller": {"lambda_hat_max": 0.005}}, "an estimate beyond a tight bound"),
    4: ({"controller": {"rta_e_max": 0.003}}, "|e| above a tight e_max"),
    5: ({"controller": {"u_max": 0.02}}, "u limited to 1.1 deg"),
}


@pytest.mark.parametrize("reason", sorted(CASES))
def test_each_reason_switches_in_both_families_with_the_same_bits(loops, reason):
    """Each trigger of the monitor: the baseline takes over with rta_reason naming it, the
    estimates freeze while it flies, and the two families agree bit for bit."""
    ov, _ = CASES[reason]
    res = [_run(s, True, stop=8.0, controller=ov.get("controller"), plant=ov.get("plant"),
                mode="mrac" if reason == 3 else "robust") for s in loops]
    d = res[0].data
    on = d["controller.rta_active"] > 0
    assert on.any() and d["controller.rta_reason"][np.argmax(on)] == reason
    assert d["controller.rta_switches"][-1] >= 1
    # frozen: lambda_hat does not move between two points on the baseline
    k = np.flatnonzero(on[:-1] & on[1:])
    assert k.size and np.array_equal(d["controller.lambda_hat[1]"][k],
                                     d["controller.lambda_hat[1]"][k + 1])
    for name in d.dtype.names:
        assert np.array_equal(d[name], res[1].data[name]), name


def test_the_delay_that_breaks_robust_mrac_is_held(loops):
    """Robust MRAC with a 20 ms transport delay (its delay margin is 7 ms): diverged at
    t < 1 s without the monitor; with it, no divergence in 20 s and |alpha| below 15 deg."""
    _, c = loops
    off = _run(c, False, stop=20.0, plant={"u_delay": 0.02})
    on = _run(c, True, stop=20.0, plant={"u_delay": 0.02})
    assert off.diverged_at is not None and off.diverged_at < 1.0
    assert on.diverged_at is None
    assert np.abs(on.data["plant.alpha"]).max() < math.radians(15)
    assert _first(on.data) < off.diverged_at


def test_the_dwell_and_the_way_back(loops):
    """|e| > e_max (tiny) trips after rta_dwell: the first switch comes dwell (to a step)
    after |e| first exceeds e_max; latched, the baseline stays; unlatched the active mode
    takes over again, from e = 0 and zero estimates at the point it decides (one step of
    1 ms later, e and lambda_hat are one step's worth away from 0)."""
    _, c = loops
    e_max, dwell = 0.003, 0.3
    ctl = {"rta_e_max": e_max, "rta_dwell": dwell}
    d = _run(c, True, stop=20.0, controller=ctl).data
    e = np.sqrt(sum(d[f"controller.e[{i}]"] ** 2 for i in range(1, 5)))
    t_over = float(d["time"][np.argmax(e > e_max)])
    assert _first(d) == pytest.approx(t_over + dwell, abs=3e-3)
    latched = _run(c, True, stop=20.0, controller={**ctl, "rta_latch": True}).data
    assert latched["controller.rta_switches"][-1] == 1 and latched["controller.rta_active"][-1]
    back = np.flatnonzero(np.diff(d["controller.rta_active"]) < 0) + 1
    assert back.size, "expected the way back after the dwell"
    k = back[0]
    e_k = np.sqrt(sum(d[f"controller.e[{i}]"][k] ** 2 for i in range(1, 5)))
    assert e_k < 1e-4 < e[k - 1], (e_k, e[k - 1])
    assert 0 < abs(d["controller.lambda_hat[1]"][k]) < 1e-7


def test_the_fade_is_a_straight_line_to_the_baseline(loops, design):
    """On the baseline the robust part fades out over rta_fade: at the j-th point after the
    switch (the first with rta_active), u_rc = (1 - (j + 1) h / fade) K_rc e (eq. 11 with the
    recorded e and the design's K_rc), and u = u_bl from fade on (latched: with a dwell of 0
    the way back would come at the next point)."""
    py, _ = loops
    fade, h = 0.05, 1e-3
    d = _run(py, True, stop=3.0, controller={"rta_e_max": 0.003, "rta_dwell": 0.0,
                                              "rta_fade": fade, "rta_latch": True}).data
    k0 = int(np.argmax(d["controller.rta_active"] > 0))
    assert k0 > 0 and d["controller.rta_reason"][k0] == 4
    e = np.c_[tuple(d[f"controller.e[{i}]"] for i in range(1, 5))]
    steps = round(fade / h)
    for j in range(steps - 1):
        w = 1 - (j + 1) * h / fade
        want = w * float(e[k0 + j] @ design.fmu.Krc)
        assert d["controller.u_rc"][k0 + j] == pytest.approx(want, rel=1e-9, abs=1e-15), j
    after = slice(k0 + steps, k0 + steps + 50)
    assert np.all(d["controller.u"][after] == d["controller.u_bl"][after])
    assert np.all(d["controller.rta_active"][after] == 1)


def test_a_non_finite_u_goes_to_the_baseline_at_once():
    """The core: an active u that is not finite (theta_hat at +-1e308) sends u_bl at the same
    point, rta_reason 2, and the step keeps the count."""
    from racfmu.design.pipeline import designed
    from racfmu.model import load_model

    m = load_model()
    f = designed(m).fmu
    cfg = core.make_controller(Ap=f.Ap, Bp=f.Bp, Cp=f.Cp, Kx=f.Kx, Krc=f.Krc, P=f.P,
                               rho_lambda=1.0, rho_theta=1.0, mode=core.MRAC,
                               regressor=f.regressor)
    rta = assurance.make_rta(cfg, rta=True, P_s=f.rta_P_s, V_trip=f.rta_V_trip,
                             V_back=f.rta_V_back, e_max=math.inf, dwell=0.5, fade=0.1,
                             latch=False)
    s = list(core.initial_state(cfg))
    s[-1], s[-2] = 1e308, -1e308
    xp = (10.0, 0.0, 0.0)  # theta_hat^T Theta(x) = 1e308 100 - 1e308 1000: not finite
    sent = assurance.command(cfg, rta, assurance.MONITOR_START, tuple(s), 0.0, xp, None, 0.0)
    assert not math.isfinite(sent.active.u)
    assert sent.out.u == sent.out.u_bl == core.control(cfg, tuple(s), xp).u_bl
    assert sent.monitor[:3] == (1.0, 2.0, 1.0)
    _, mon = assurance.advance(cfg, rta, sent, tuple(s), 0.0, xp, 1e-3, 0.0)
    assert mon[:3] == (1.0, 2.0, 1.0) and mon[6] == 0.0


def test_make_rta_refuses_bad_values(design):
    """Each bad value is named: P_s not positive definite, V_back above V_trip, e_max 0, a
    negative dwell."""
    f = design.fmu
    cfg = core.make_controller(Ap=f.Ap, Bp=f.Bp, Cp=f.Cp, Kx=f.Kx, Krc=f.Krc, P=f.P,
                               rho_lambda=1.0, rho_theta=1.0, regressor=f.regressor)
    good = dict(rta=True, P_s=f.rta_P_s, V_trip=0.5, V_back=0.25, e_max=0.2, dwell=0.5,
                fade=0.1, latch=False)
    assert assurance.make_rta(cfg, **good).enabled
    for bad, msg in (({"P_s": -np.eye(4)}, "rta_P_s: expected positive definite"),
                     ({"V_back": 0.6}, "rta_V_back: expected a value in (0, rta_V_trip"),
                     ({"e_max": 0.0}, "rta_e_max: expected > 0"),
                     ({"dwell": -1.0}, "rta_dwell: expected >= 0"),
                     ({"latch": 2}, "rta_latch: expected true or false")):
        with pytest.raises(ParameterError, match=msg.replace("(", r"\(")):
            assurance.make_rta(cfg, **{**good, **bad})


# ------------------------------------------------------------------ the FMU state
def test_the_fmu_state_carries_the_monitor(loops):
    """A get/serialize/deserialize/set round trip half-way through a run that has switched
    (the C loop's round trip) changes no bit of it."""
    _, c = loops
    ctl = {"rta_e_max": 0.003, "rta_dwell": 0.3}
    a = _run(c, True, stop=10.0, controller=ctl).data
    b = _run(c, True, stop=10.0, controller=ctl, round_trip=True).data
    assert a["controller.rta_switches"][5000] >= 1
    for name in a.dtype.names:
        assert np.array_equal(a[name], b[name]), name


@pytest.mark.parametrize("version", [2, 3])
def test_a_forged_monitor_is_refused(native, tmp_path, version):
    """The native controller's serialized state with the monitor's reason forged to 7 (the
    checksum recomputed) is refused at set FMU state, with the reason in the message."""
    from test_native import Raw, _fnv1a, serialized_state

    fmu = native / f"fmi{version}" / "RobustAdaptiveController.fmu"
    a = Raw(fmu, version, tmp_path, "a")
    assert a.init() == 0
    for k in range(5):
        assert a.step(k * 1e-3) == 0
    data, n, byte, S, deser = serialized_state(a, version)
    good = bytearray(data)
    # the monitor is the last 7 doubles: active, reason, ...
    at = len(good) - 7 * 8
    assert struct.unpack("<7d", good[at:]) == (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0)
    good[at + 8: at + 16] = struct.pack("<d", 7.0)
    good[80:88] = struct.pack("<Q", _fnv1a(bytes(good[88:])))
    b = Raw(fmu, version, tmp_path, "b")
    assert b.init() == 0
    bst = ctypes.c_void_p()
    data = (byte * n.value).from_buffer_copy(bytes(good))
    assert b.f(deser)(b.c, data, n, ctypes.byref(bst)) == 0
    assert b.f(f"Set{S}")(b.c, bst) == 3, b.log[-1:]
    b.free()
    a.free()


def test_the_python_fmu_refuses_a_forged_monitor():
    """check_monitor, which the Python FMU applies to a restored state, names each defect."""
    assert assurance.check_monitor(assurance.MONITOR_START) is None
    assert "reason" in assurance.check_monitor((0.0, 3.0, 0.0, 0.0, 0.0, 0.0, 1.0))
    assert "whole number" in assurance.check_monitor((1.0, 1.0, 0.5, 0.0, 0.0, 0.0, 1.0))
    assert "weight" in assurance.check_monitor((1.0, 1.0, 1.0, 0.0, 0.0, 0.0, 2.0))
    assert "expected 7 numbers" in assurance.check_monitor((0.0,))


def test_native_fmu_refuses_bad_rta_values_at_initialization(native, tmp_path):
    """The C twin's checks name the variable, the expected and the given value."""
    from test_native import Raw

    fmu = native / "fmi2" / "RobustAdaptiveController.fmu"
    for name, value, msg in (("rta_V_back", 0.75, "rta_V_back: expected a value in (0, "
                              "rta_V_trip = 0.5"),
                             ("rta_e_max", 0.0, "rta_e_max: expected > 0 (inf: none), got 0"),
                             ("rta_P_s[1,2]", 9.0, "rta_P_s: expected a symmetric matrix")):
        r = Raw(fmu, 2, tmp_path, name)
        assert r.init(**{name: value}) != 0
        assert any(msg in m for _, m in r.log), r.log[-2:]
        r.free()


# ------------------------------------------------------------------ the campaign
SHIPPED_SPEC = "models/gtm_m08_30kft/campaign_rta.toml"


@pytest.fixture(scope="module")
def rta_campaign(built, tmp_path_factory):
    """The shipped RTA spec (its dispersions, steps, delays and arms) with 40 samples of
    10 s, run by racfmu campaign on the native engine."""
    import re
    import subprocess
    import sys
    from pathlib import Path

    tmp = tmp_path_factory.mktemp("rta_campaign")
    text = Path(SHIPPED_SPEC).read_text()
    text = re.sub(r"^samples = \d+", "samples = 40", text, flags=re.M)
    text = re.sub(r"^stop_time = [\d.]+", "stop_time = 10.0", text, flags=re.M)
    spec_file = tmp / "rta.toml"
    spec_file.write_text(text)
    out = tmp / "out"
    res = subprocess.run([sys.executable, "-m", "racfmu.cli", "campaign", str(spec_file),
                          "--out", str(out), "--build-dir", str(built), "--workers", "2",
                          "--quiet"], capture_output=True, text=True, timeout=900)
    return spec_file, out, res


def test_the_rta_campaign_runs_every_arm_on_the_same_draw(rta_campaign):
    """One campaign per arm (off, on, latched) in a folder each, the same parameters case by
    case, the step and the delay dispersed (every delay a whole number of every step), and
    the arms side by side in out/index.html."""
    from racfmu.campaign import load_results, read_spec

    spec_file, out, res = rta_campaign
    assert res.returncode == 0, res.stderr
    spec = read_spec(spec_file)
    assert [a for a, _ in spec.arms] == ["off", "on", "latched"]
    tables = {a: load_results(out / a) for a, _ in spec.arms}
    for name in ("plant.Lambda", "step_size", "plant.u_delay", "controller.mode"):
        assert np.array_equal(tables["off"][name], tables["on"][name]), name
    assert set(tables["off"]["step_size"]) <= {0.001, 0.002, 0.005, 0.01, 0.02}
    assert len(set(tables["off"]["controller.mode"])) == 5
    assert np.all(np.isnan(tables["off"]["rta_switches"]) | (tables["off"]["rta_switches"] == 0))
    page = (out / "index.html").read_text()
    assert 'id="lost"' in page and 'id="trips"' in page and "Clopper-Pearson" in page
    assert "lost runs, arm off:" in res.stdout and "nuisance trips, arm on:" in res.stdout


def test_the_lost_fractions_and_their_intervals(rta_campaign):
    """The side-by-side numbers recomputed here from each arm's cases.jsonl with the margins'
    criterion written out (diverged, |alpha| or |theta| > 30 deg, |theta - theta_m| > 10 deg
    after 1 s) and scipy's exact binomial interval."""
    import json

    from racfmu.campaign import read_spec
    from racfmu.campaign.campaign_report import arms_summary
    from scipy.stats import binomtest

    spec_file, out, _ = rta_campaign
    spec = read_spec(spec_file)
    summary = arms_summary(spec, out)
    rows = {r[1]: r for r in summary["lost"] if r[0] == "all modes"}
    for arm, _ in spec.arms:
        cases = [json.loads(x) for x in (out / arm / "cases.jsonl").read_text().splitlines()]
        lost = sum(c["status"] == "diverged" or (c["status"] == "ok" and (
            max(c["max_alpha"], c["max_theta"]) > 0.5236  # 30 deg, as docs/design.md states
            or c["late_tracking"] > 0.1745)) for c in cases)  # 10 deg
        n = sum(c["status"] != "failed" for c in cases)
        assert rows[arm][2] == f"{lost} / {n}", arm
        ci = binomtest(lost, n).proportion_ci(method="exact")
        assert rows[arm][4] == f"[{ci.low:.4f}, {ci.high:.4f}]"
    # the monitor turns divergence into something else: no case of the monitored arms diverged
    assert "diverged" in {c["status"] for c in (json.loads(x) for x in (
        out / "off" / "cases.jsonl").read_text().splitlines())}
    for arm in ("on", "latched"):
        assert all(json.loads(x)["status"] == "ok"
                   for x in (out / arm / "cases.jsonl").read_text().splitlines())


@pytest.mark.parametrize("old, new, want", [
    ('on = {"controller.rta" = true}\nlatched = {"controller.rta" = true, '
     '"controller.rta_latch" = true}\n', "", "expected at least two arms"),
    ('"plant.u_delay" = {discrete = [0.0, 0.02, 0.04]}',
     '"plant.u_delay" = {discrete = [0.0, 0.01]}', "a whole number"),
    ("step_size = {discrete = [0.001, 0.002, 0.005, 0.01, 0.02]}",
     "step_size = {uniform = [0.001, 0.02]}", "expected a discrete distribution of steps"),
])
def test_a_bad_rta_spec_is_one_line(tmp_path, built, old, new, want):
    """Arms, dispersed steps and delays are checked before any case runs: one line, exit 2."""
    import subprocess
    import sys
    from pathlib import Path

    text = Path(SHIPPED_SPEC).read_text()
    assert old in text
    spec = tmp_path / "bad.toml"
    spec.write_text(text.replace(old, new))
    res = subprocess.run([sys.executable, "-m", "racfmu.cli", "campaign", str(spec), "--out",
                          str(tmp_path / "out"), "--build-dir", str(built), "--quiet"],
                         capture_output=True, text=True, timeout=300)
    assert res.returncode == 2, res.stderr
    lines = [x for x in res.stderr.splitlines() if x.strip()]
    assert len(lines) == 1 and want in lines[0], res.stderr


# ------------------------------------------------------------------ in process (the core alone)
def _loop(design, model, *, mode=core.ROBUST, rho=1.0, h=1e-3, T=6.0, Lam=0.8, mods=None,
          **rta_kw):
    """The in-process loop (racfmu.study.simulate) with the monitor: what the mutation run
    can exercise (no FMU)."""
    from racfmu.runtime import command, plant
    from racfmu.study import simulate

    f = design.fmu
    cfg = core.make_controller(Ap=f.Ap, Bp=f.Bp, Cp=f.Cp, Kx=f.Kx, Krc=f.Krc, P=f.P,
                               rho_lambda=rho, rho_theta=rho, mode=mode, regressor=f.regressor,
                               mods=core.make_mods(**(mods or {})))
    kw = dict(rta=True, P_s=f.rta_P_s, V_trip=f.rta_V_trip, V_back=f.rta_V_back, e_max=math.inf,
              dwell=0.5, fade=0.02, latch=False)
    kw.update(rta_kw)
    rta = None if kw.pop("off", False) else assurance.make_rta(cfg, **kw)
    setup = simulate.LoopSetup(cfg, plant.plant_from_model(model.plant, Lambda=Lam),
                               command.CommandConfig(), rta=rta)
    return simulate.run(setup, T, h), cfg


def _np_V(rec, design, model):
    aug = augment(model.plant.Ap, model.plant.Bp, model.plant.Cp)
    xr = -np.linalg.solve(reference_matrix(aug, design.Kx), aug.Br[:, 0])
    x = np.c_[rec["alpha"], rec["theta"], rec["q"], rec["xe"]] - rec["r"][:, None] * xr
    return np.einsum("ij,jk,ik->i", x, np.array(design.rta["P_s"]), x)


def test_in_process_no_trip_same_bits_and_V(design, model):
    """The core's monitor on, no trip: the loop's bits are those without it; V is numpy's."""
    on, _ = _loop(design, model, T=4.0)
    off, _ = _loop(design, model, T=4.0, off=True)
    assert on["rta_switches"][-1] == 0
    for k in off.dtype.names:
        assert np.array_equal(on[k], off[k]), k
    assert np.allclose(on["V"], _np_V(on, design, model), rtol=1e-12, atol=1e-15)


def test_in_process_V_trip_at_the_level(design, model):
    """Robust MRAC at a 20 ms step (above its h_max of 9.7 ms): the first point with V above
    V_trip (numpy's V) is followed by the switch, reason 1, at the next point; the baseline
    then holds the loop (|alpha| < 30 deg over 20 s)."""
    rec, _ = _loop(design, model, h=0.02, T=20.0, latch=True)
    V = _np_V(rec, design, model)
    k = int(np.argmax(V > design.rta["V_trip"]))
    assert k > 0 and not rec["rta_active"][: k + 1].any() and rec["rta_active"][k + 1] == 1
    assert rec["rta_reason"][k + 1] == 1 and rec["rta_switches"][-1] == 1
    assert np.abs(rec["alpha"]).max() < math.radians(30)


def test_in_process_e_dwell_latch_and_way_back(design, model):
    """|e| > e_max: the switch comes a dwell after |e| first exceeds it (to a step), reason 4;
    latched it stays; unlatched the mode chosen comes back after the dwell with V <= V_back,
    from x_m = x (|e| one step's worth) and zero estimates."""
    e_max, dwell, h = 0.003, 0.3, 1e-3
    rec, _ = _loop(design, model, e_max=e_max, dwell=dwell, T=8.0)
    e = np.sqrt(sum(rec[f"e[{i}]"] ** 2 for i in range(1, 5)))
    k_over = int(np.argmax(e > e_max))
    k_on = int(np.argmax(rec["rta_active"] > 0))
    assert rec["rta_reason"][k_on] == 4
    assert abs(k_on - k_over - round(dwell / h)) <= 1  # (the dwell counted in steps)
    back = np.flatnonzero(np.diff(rec["rta_active"]) < 0) + 1
    assert back.size and back[0] - k_on >= round(dwell / h)
    assert _np_V(rec, design, model)[back[0] - 1] <= design.rta["V_back"]
    assert e[back[0]] < 1e-4 and 0 < abs(rec["lambda_hat[1]"][back[0]]) < 1e-7
    lat, _ = _loop(design, model, e_max=e_max, dwell=dwell, T=8.0, latch=True)
    assert lat["rta_switches"][-1] == 1 and np.all(lat["rta_active"][k_on:] == 1)


def test_in_process_fade_and_freeze(design, model):
    """On the baseline: u_rc = (1 - (j + 1) h / fade) K_rc e at the j-th point, u = u_bl from
    fade on, and the estimates do not move."""
    fade, h = 0.01, 1e-3
    rec, _ = _loop(design, model, e_max=0.003, dwell=0.0, fade=fade, latch=True, T=2.0)
    k0 = int(np.argmax(rec["rta_active"] > 0))
    e = np.c_[tuple(rec[f"e[{i}]"] for i in range(1, 5))]
    for j in range(round(fade / h) - 1):
        want = (1 - (j + 1) * h / fade) * float(e[k0 + j] @ design.fmu.Krc)
        assert rec["u_rc"][k0 + j] == pytest.approx(want, rel=1e-9, abs=1e-15), j
    after = slice(k0 + round(fade / h), None)
    assert np.all(rec["u"][after] == rec["u_bl"][after])
    for name in ("lambda_hat[1]", "lambda_hat[4]", "theta_hat[2]"):
        assert np.all(rec[name][k0 + 1:] == rec[name][k0 + 1]), name


def test_in_process_estimate_and_saturation_reasons(design, model):
    """An estimate beyond v_max sqrt(1 + eps) (reason 3) and u limited for longer than the
    dwell (reason 5), each at the first point it holds (estimates) or a dwell after u is first
    limited (saturation)."""
    rec, cfg = _loop(design, model, mode=core.MRAC, rho=10.0, mods={"lambda_hat_max": 0.01},
                     T=6.0)
    lam = np.sqrt(sum(rec[f"lambda_hat[{i}]"] ** 2 for i in range(1, 5)))
    k = int(np.argmax(lam > 0.01 * math.sqrt(1.1)))
    assert k > 0 and rec["rta_reason"][k + 1] == 3 and not rec["rta_active"][: k + 1].any()
    dwell = 0.2
    rec, _ = _loop(design, model, mods={"u_max": 0.01}, dwell=dwell, T=6.0)
    lim = np.abs(rec["u"]) >= 0.01 - 1e-15
    k_lim = int(np.argmax(lim))
    k_on = int(np.argmax(rec["rta_active"] > 0))
    assert rec["rta_reason"][k_on] == 5 and lim[k_lim: k_on].all()
    assert abs(k_on - k_lim - round(dwell / 1e-3)) <= 1
