"""Metrics of docs/design.md section 5 on synthetic signals with known answers."""

from __future__ import annotations

import math

import numpy as np
import pytest
from racfmu.study.metrics import (
    HF_CUTOFF,
    hf_fraction,
    power_spectrum,
    run_metrics,
    total_variation,
)


def test_total_variation_of_a_ramp_is_its_rise():
    t = np.linspace(0.0, 10.0, 10001)
    assert total_variation(3.0 * t - 1.0) == pytest.approx(30.0, rel=1e-12)
    assert total_variation(-3.0 * t) == pytest.approx(30.0, rel=1e-12)


def test_total_variation_of_a_sine_is_four_amplitudes_per_period():
    t = np.linspace(0, 5 * 2 * math.pi, 20001)  # samples on every peak (k * pi / 2)
    assert total_variation(0.5 * np.sin(t)) == pytest.approx(5 * 4 * 0.5, rel=1e-6)


def test_hf_fraction_of_a_sum_of_sines():
    """a1 sin(w1 t) + a2 sin(w2 t) with w1 < cutoff < w2 on exact FFT bins:
    the fraction above the cutoff is a2^2 / (a1^2 + a2^2)."""
    N = 4096
    dt = 2 * math.pi / N  # the record is exactly 2 pi long: bins every 1 rad/s
    t = np.arange(N) * dt
    a1, a2, w1, w2 = 1.0, 0.3, 5.0, 40.0
    assert w1 < HF_CUTOFF < w2
    u = 0.7 + a1 * np.sin(w1 * t) + a2 * np.sin(w2 * t)
    assert hf_fraction(u, dt) == pytest.approx(a2**2 / (a1**2 + a2**2), rel=1e-9)
    assert hf_fraction(np.full(100, 2.0), dt) == 0.0
    # the disturbance's 10 rad/s is below the cutoff
    assert hf_fraction(np.sin(10.0 * t), dt) < 1e-12


def test_power_spectrum_peaks_and_parseval():
    """A sine on an exact bin puts all its power in that bin; the spectrum scaled by
    1/N^2 sums to the variance (Parseval, one-sided, no Nyquist bin for a sine)."""
    N = 2048
    dt = 2 * math.pi / N
    t = np.arange(N) * dt
    u = 3.0 + 0.5 * np.sin(25.0 * t)
    w, spec = power_spectrum(u, dt)
    assert w[1] == pytest.approx(1.0) and w[-1] == pytest.approx(math.pi / dt)
    assert w[np.argmax(spec)] == pytest.approx(25.0)
    assert 2 * spec.sum() / N**2 == pytest.approx(np.var(u), rel=1e-9)


def test_run_metrics_constant_errors():
    n = 1001
    t = np.linspace(0, 1, n)
    xm = np.zeros((n, 4))
    x = np.tile([0.03, 0.04, 0.0, 0.0], (n, 1))  # |e| = 0.05
    theta = x[:, 1]
    u = np.linspace(0, 0.2, n)
    lam = np.tile([0.0, 3.0, 4.0, 0.0], (n, 1))
    th = np.tile([1.0, 0.0], (n, 1))
    m = run_metrics(t, theta, u, x, xm, lam, th)
    assert m["rms_e"] == pytest.approx(0.05) and m["max_e"] == pytest.approx(0.05)
    assert m["rms_tracking"] == pytest.approx(0.04) and m["max_tracking"] == pytest.approx(0.04)
    assert m["tv_u"] == pytest.approx(0.2) and m["max_u"] == pytest.approx(0.2)
    assert m["rms_u"] == pytest.approx(np.sqrt(np.mean(u**2)))
    assert m["max_lambda_hat"] == pytest.approx(5.0) and m["max_theta_hat"] == 1.0


def test_run_metrics_by_hand():
    """docs/design.md section 5 on hand-made signals: |e| = |x - x_m| row-wise (3-4-5
    triangles), tracking theta - x_m[:, 1] (or y_m), u's total variation, peak and rms,
    and the sample time taken from the grid (a 10 rad/s cosine at dt = 0.01 s lies above
    the 20 rad/s cutoff only if dt is read wrong)."""
    from racfmu.study.metrics import run_metrics

    t = np.arange(0.0, 10.0, 0.01)
    x = np.zeros((t.size, 4))
    xm = np.zeros((t.size, 4))
    x[:, 0], x[:, 2] = 3.0, 4.0  # |x - xm| = 5
    xm[:, 1] = x[:, 1] = 0.5
    theta = np.full(t.size, 2.0)
    u = 0.1 * np.cos(10.0 * t)
    lam = np.tile([1.0, 2.0, 2.0, 0.0], (t.size, 1))  # norm 3
    th = np.tile([0.0, 0.5], (t.size, 1))
    m = run_metrics(t, theta, u, x, xm, lam, th)
    assert m["rms_e"] == pytest.approx(5.0) and m["max_e"] == pytest.approx(5.0)
    assert m["rms_tracking"] == pytest.approx(1.5) and m["max_tracking"] == pytest.approx(1.5)
    assert m["max_u"] == pytest.approx(0.1)
    assert m["rms_u"] == pytest.approx(0.1 / np.sqrt(2), rel=1e-2)  # 15.9 periods, not whole
    assert m["tv_u"] == pytest.approx(np.sum(np.abs(np.diff(u))))
    assert m["max_lambda_hat"] == pytest.approx(3.0) and m["max_theta_hat"] == pytest.approx(0.5)
    assert m["hf_fraction"] < 1e-3  # all of u's power is at 10 rad/s, below the cutoff
    m2 = run_metrics(t, theta, u, x, xm, lam, th, ym=np.full(t.size, 1.0))
    assert m2["rms_tracking"] == pytest.approx(1.0)


def test_hf_fraction_lowest_bin_counts_as_low_frequency():
    """All the power in the lowest non-zero frequency bin: none of it is high-frequency, and
    a signal whose power is all above the cutoff gives 1."""
    dt, n = 0.001, 4000
    t = np.arange(n) * dt
    w1 = 2 * np.pi / (n * dt)  # the first bin
    assert hf_fraction(np.cos(w1 * t), dt) == pytest.approx(0.0, abs=1e-12)
    assert hf_fraction(np.cos(400 * w1 * t), dt) == pytest.approx(1.0)


def test_run_metrics_reads_the_step_from_the_time_axis_wherever_it_starts():
    """docs/design.md section 5: the sample time is the grid's step, whatever the start (a
    run from t = 5 s) and read from the first two points: u at 30 rad/s lies above the
    20 rad/s cutoff (hf_fraction near 1), and a step read as twice (or as t0 + t1) would put
    it below."""
    from racfmu.study.metrics import run_metrics

    dt = 0.001
    t = 5.0 + np.arange(4000) * dt
    zeros4, zeros2 = np.zeros((t.size, 4)), np.zeros((t.size, 2))
    u = np.cos(30.0 * t)
    m = run_metrics(t, np.zeros(t.size), u, zeros4, zeros4, zeros4, zeros2)
    assert m["hf_fraction"] == hf_fraction(u, dt) and m["hf_fraction"] > 0.99


def test_hf_fraction_counts_strictly_above_the_cutoff():
    """A cutoff exactly on a frequency bin: the power in that bin is not above it (the
    definition: the power over w > cutoff)."""
    dt, n = 0.001, 4000
    t = np.arange(n) * dt
    w, _ = power_spectrum(np.cos(t), dt)
    k = 40  # (the bin at 2 pi 40 / (n dt) = 62.8 rad/s, taken from the same grid)
    assert hf_fraction(np.cos(w[k] * t), dt, cutoff=float(w[k])) == pytest.approx(0.0,
                                                                                   abs=1e-9)
    assert hf_fraction(np.cos(w[k] * t), dt, cutoff=float(w[k - 1])) == pytest.approx(1.0)


def test_the_largest_adaptive_norm_of_no_parameters_is_zero():
    """max |theta_hat| of a controller without a regressor (no columns) is 0, not an error
    and not 1 (the norm of an empty vector)."""
    from racfmu.study.metrics import _max_norm

    assert _max_norm(np.zeros((7, 0))) == 0.0
    assert _max_norm(np.array([[3.0, 4.0], [0.0, 1.0]])) == 5.0


# ------------------------------------------------------------------ lost runs, the monitor
def test_lost_reason_on_both_sides_of_each_bound():
    """The margins' and the campaign's criterion: diverged (a time, not nan), |alpha| or
    |theta| above 0.5236 rad (30 deg), |theta - theta_m| after 1 s above 0.1745 rad."""
    from racfmu.study.metrics import lost_reason

    assert lost_reason(None, 0.5236, 0.5236, 0.1745) == "ok"
    assert lost_reason(math.nan, 0.1, 0.1, 0.0) == "ok"
    assert lost_reason(2.5, 0.1, 0.1, 0.0) == "diverged at t = 2.5 s"
    assert lost_reason(None, 0.52361, 0.1, 0.0).startswith("|alpha| or |theta| reached 0.524")
    assert lost_reason(None, 0.1, 0.52361, 0.0).startswith("|alpha| or |theta|")
    assert lost_reason(None, 0.1, 0.1, 0.17451) == "|theta - theta_m| reached 0.175 rad"
    assert lost_reason(None, 0.1, 0.1, 0.05, bound=0.04).startswith("|theta - theta_m|")


def test_late_tracking_skips_the_first_second():
    """max |theta - xm[2]| over t >= 1 s only; 0 for a run that ends before."""
    from racfmu.study.metrics import late_tracking

    t = np.array([0.0, 0.5, 0.999, 1.0, 1.5, 2.0])
    theta = np.array([9.0, 9.0, 9.0, 0.3, -0.2, 0.1])
    rec = np.rec.fromarrays([t, theta, np.zeros(6)],
                            names=["time", "plant.theta", "controller.xm[2]"])
    assert late_tracking(rec) == pytest.approx(0.3)
    assert late_tracking(rec[:3]) == 0.0


def test_rta_metrics_of_a_record():
    """Switches (the last value), the first switch's time, the time on the baseline (the
    steps that start with rta_active), max |alpha|; without the monitor's columns only the
    last."""
    from racfmu.study.metrics import rta_metrics

    t = np.arange(6) * 0.5
    active = np.array([0, 0, 1, 1, 0, 1.0])
    rec = np.rec.fromarrays([t, np.array([0.1, -0.4, 0.2, 0, 0, 0]), active,
                             np.array([0, 0, 1, 1, 1, 2.0])],
                            names=["time", "plant.alpha", "controller.rta_active",
                                   "controller.rta_switches"])
    m = rta_metrics(rec)
    assert m == {"max_alpha": 0.4, "rta_switches": 2.0, "rta_first_switch": 1.0,
                 "rta_time_on_baseline": 1.0}
    assert rta_metrics(rec[["time", "plant.alpha"]]) == {"max_alpha": 0.4}
    none = rta_metrics(np.rec.fromarrays([t, np.zeros(6), np.zeros(6), np.zeros(6)],
                                         names=rec.dtype.names))
    assert none["rta_first_switch"] is None and none["rta_time_on_baseline"] == 0.0
