"""Metrics of a closed-loop run (docs/design.md section 5), numpy only.

All angles in rad, computed on the recorded communication grid (1 ms in the
paper's scenarios) over the whole run.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from racfmu.cosim.master import Columns

#: Cutoff of the high-frequency fraction [rad/s]. It sits above the 10 rad/s
#: component of the disturbance d_p (eq. 34): a controller that rejects that
#: disturbance moves u at 10 rad/s by design, which is not the "high-frequency
#: oscillation" the paper attributes to fast adaptation.
HF_CUTOFF = 20.0

#: Cutoffs [rad/s] at which the report also gives hf_fraction, so that a reader
#: can see how much a verdict depends on the choice of HF_CUTOFF.
HF_CUTOFFS_REPORTED = (12.0, 15.0, 20.0, 30.0, 50.0, 100.0)

#: Metric names, in report order.
METRIC_NAMES = (
    "rms_e", "max_e", "rms_tracking", "max_tracking", "tv_u", "hf_fraction", "max_u", "rms_u",
    "max_lambda_hat", "max_theta_hat",
)


def total_variation(u: np.ndarray) -> float:
    """Total variation sum_k |u[k+1] - u[k]| of a sampled signal."""
    return float(np.sum(np.abs(np.diff(np.asarray(u, float)))))


def power_spectrum(u: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """One-sided periodogram of u - mean(u).

    Parameters
    ----------
    u : ndarray, shape (N,)
        Uniformly sampled signal.
    dt : float
        Sample time [s].

    Returns
    -------
    w : ndarray, shape (N // 2 + 1,)
        Angular frequencies [rad/s], from 0 to the Nyquist frequency pi / dt.
    spec : ndarray, same shape
        |FFT(u - mean(u))|^2 at ``w`` (unnormalized: only ratios are used).
    """
    x = np.asarray(u, float)
    x = x - x.mean()
    return 2.0 * math.pi * np.fft.rfftfreq(x.size, dt), np.abs(np.fft.rfft(x)) ** 2


def hf_fraction(u: np.ndarray, dt: float, cutoff: float = HF_CUTOFF) -> float:
    """Fraction of the power of u - mean(u) at frequencies above ``cutoff`` [rad/s].

    Parameters
    ----------
    u : ndarray, shape (N,)
        Uniformly sampled signal.
    dt : float
        Sample time [s].
    cutoff : float
        Angular frequency [rad/s].

    Returns
    -------
    float
        sum of |U(w)|^2 over w > cutoff divided by the sum over w > 0 (one-sided
        periodogram); 0 for a constant signal.
    """
    w, spec = power_spectrum(u, dt)
    total = float(spec[1:].sum())
    if total == 0.0:
        return 0.0
    return float(spec[w > cutoff].sum() / total)


def run_metrics(time: np.ndarray, theta: np.ndarray, u: np.ndarray, x: np.ndarray,
                xm: np.ndarray, lambda_hat: np.ndarray, theta_hat: np.ndarray,
                ym: np.ndarray | None = None) -> dict[str, float]:
    """The metrics of docs/design.md section 5 for one run.

    Parameters
    ----------
    time : ndarray, shape (N,)
        Uniform grid [s].
    theta : ndarray, shape (N,)
        Pitch angle y = theta [rad].
    u : ndarray, shape (N,)
        Elevator command [rad].
    x, xm : ndarray, shape (N, n)
        Augmented state and reference model state.
    lambda_hat, theta_hat : ndarray, shape (N, n) and (N, s)
    ym : ndarray, shape (N,), optional
        Reference output to track; default C xm = xm[:, 1] (theta of the
        reference model). For CRM pass the unmodified reference model's output.

    Returns
    -------
    dict
        rms_e, max_e (of |x - xm|), rms_tracking, max_tracking (of theta - y_m),
        tv_u, hf_fraction, max_u, rms_u, max_lambda_hat, max_theta_hat (max over
        time of the Euclidean norm).
    """
    dt = float(time[1] - time[0])
    e2 = _squared_norms(x, xm)  # |x - x_m|^2 per point
    track = theta - (xm[:, 1] if ym is None else ym)
    u = np.asarray(u, float)
    return {
        "rms_e": float(np.sqrt(np.mean(e2))),
        "max_e": float(np.sqrt(np.max(e2))),  # (sqrt is monotone: the max of the norms)
        "rms_tracking": float(np.sqrt(np.mean(track**2))),
        "max_tracking": float(np.max(np.abs(track))),
        "tv_u": total_variation(u),
        "hf_fraction": hf_fraction(u, dt),
        "max_u": float(np.max(np.abs(u))),
        "rms_u": float(np.sqrt(np.mean(u**2))),
        "max_lambda_hat": _max_norm(lambda_hat),
        "max_theta_hat": _max_norm(theta_hat),
    }


def _squared_norms(v: np.ndarray, w: np.ndarray | None = None) -> np.ndarray:
    """|v_k - w_k|^2 of each row k (w = 0 when None), summed column by column: a few long
    vector operations instead of a reduction over a short axis (the same order of the
    sum, so the same bits).
    """
    acc = np.zeros(v.shape[0])
    for j in range(v.shape[1]):
        d = v[:, j] if w is None else v[:, j] - w[:, j]
        acc += d * d
    return acc


def _max_norm(v: np.ndarray) -> float:
    """Max over time of the Euclidean norm of the rows of ``v`` (0 for no columns)."""
    return float(np.sqrt(np.max(_squared_norms(v)))) if v.shape[1] else 0.0


#: The columns of a co-simulation record that :func:`cosim_metrics` reads (theta_hat: as
#: many as the controller has).
METRIC_COLUMNS = ("plant.alpha", "plant.theta", "plant.q", "controller.xe",
                  *(f"controller.xm[{i}]" for i in range(1, 5)),
                  *(f"controller.lambda_hat[{i}]" for i in range(1, 5)), "controller.u")


def cosim_metrics(data: np.ndarray | Columns, ym: np.ndarray | None = None
                  ) -> dict[str, float]:
    """:func:`run_metrics` from a :func:`racfmu.cosim.run_ssp` record (every theta_hat
    column it has: the paper's two or the design's RBFs), a structured array or the C
    loop's :class:`racfmu.cosim.master.Columns`.

    The record is read in place: a record of float64 fields (what both masters return) is
    viewed as a 2-D array and each group of consecutive columns (x, x_m, lambda_hat,
    theta_hat) is a strided view, not a copy.
    """
    c = "controller."
    table: np.ndarray | None
    if not isinstance(data, np.ndarray):  # Columns: each column contiguous (the C loop's)
        names, table = list(data.names), data.table
    else:
        names = list(data.dtype.names)
        packed = all(data.dtype[k] == np.float64 for k in names) and \
            data.dtype.itemsize == 8 * len(names) and data.flags.c_contiguous
        table = data.view(np.float64).reshape(len(data), len(names)) if packed else None

    def block(cols: list[str]) -> np.ndarray:
        idx = [names.index(k) for k in cols]
        if table is not None and idx == list(range(idx[0], idx[0] + len(idx))):
            return table[:, idx[0]: idx[0] + len(idx)] if idx else table[:, :0]
        return np.column_stack([data[k] for k in cols]) if cols else np.empty((len(data), 0))

    x = block(["plant.alpha", "plant.theta", "plant.q", c + "xe"])
    xm = block([f"{c}xm[{i}]" for i in range(1, 5)])
    lam = block([f"{c}lambda_hat[{i}]" for i in range(1, 5)])
    th = block([k for k in names if k.startswith(c + "theta_hat[")])
    return run_metrics(data["time"], data["plant.theta"], data[c + "u"], x, xm, lam, th, ym)


#: |theta - theta_m| [rad] above which a run that did not diverge still counts as lost
#: (10 deg: the loop no longer follows its reference model).
TRACKING_BOUND = 0.1745
#: |alpha|, |theta| [rad] beyond which the run counts as lost (30 deg: outside the
#: short-period model's range).
ENVELOPE = 0.5236
#: The first second is not judged by TRACKING_BOUND (the reference model's start).
SETTLE = 1.0


def lost_reason(diverged_at: float | None, max_alpha: float, max_theta: float,
                late_tracking: float, bound: float = TRACKING_BOUND) -> str:
    """``ok`` or why a run counts as lost (the margins' criterion, and the campaign's):
    diverged, alpha or theta left :data:`ENVELOPE` (the short-period model's range), or
    theta left the reference model's theta_m by more than ``bound`` after :data:`SETTLE`.

    Examples
    --------
    >>> lost_reason(None, 0.1, 0.1, 0.01), lost_reason(None, 0.6, 0.1, 0.01)
    ('ok', '|alpha| or |theta| reached 0.6 rad')
    """
    if diverged_at is not None and not math.isnan(diverged_at):
        return f"diverged at t = {diverged_at:.3g} s"
    worst = max(max_alpha, max_theta)
    if worst > ENVELOPE:
        return f"|alpha| or |theta| reached {worst:.3g} rad"
    return "ok" if late_tracking <= bound else f"|theta - theta_m| reached {late_tracking:.3g} rad"


def late_tracking(data: np.ndarray | Columns) -> float:
    """Max |theta - theta_m| after :data:`SETTLE` (0 for a run that ends before)."""
    late = np.asarray(data["time"]) >= SETTLE
    if not late.any():
        return 0.0
    return float(np.max(np.abs(np.asarray(data["plant.theta"])[late]
                               - np.asarray(data["controller.xm[2]"])[late])))


def rta_metrics(data: np.ndarray | Columns) -> dict[str, float | None]:
    """What the run-time assurance study reports of a record: max |alpha| [rad], and with the
    controller's monitor recorded, its switches to the baseline, the time of the first
    (None: none) and the time on the baseline [s].
    """
    names = data.names if not isinstance(data, np.ndarray) else data.dtype.names
    out: dict[str, float | None] = {"max_alpha": float(np.max(np.abs(data["plant.alpha"])))}
    if "controller.rta_active" not in names:
        return out
    t, on = np.asarray(data["time"]), np.asarray(data["controller.rta_active"]) > 0
    first = np.flatnonzero(on)
    out["rta_switches"] = float(data["controller.rta_switches"][-1])
    out["rta_first_switch"] = float(t[first[0]]) if first.size else None
    out["rta_time_on_baseline"] = float(np.sum(np.diff(t)[on[:-1]])) if len(t) > 1 else 0.0
    return out


#: What an FMU's warning says when the master's step is above the controller's h_max (the
#: frozen loop's stable-step limit, ``racfmu margins``): a divergence may be the step's.
ABOVE_H_MAX = "above h_max"


def diverged_text(m: dict[str, Any]) -> str | None:
    """``diverged at t = ... s`` for the metrics of a run that diverged (None otherwise),
    saying so when the run's step was above the controller's h_max (``m["warnings"]``: the
    FMUs' warnings of the run).
    """
    if m.get("diverged_at") is None:
        return None
    return f"diverged at t = {m['diverged_at']:.4g} s" + (
        " (the step above the controller's h_max)" if step_above_h_max(m.get("warnings"))
        else "")


def step_above_h_max(warnings: Iterable[str] | None) -> bool:
    """Whether an FMU's warning of a run says its step was above the controller's h_max."""
    return any(ABOVE_H_MAX in w for w in warnings or ())
