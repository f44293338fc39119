"""The report of a campaign (``DIR/index.html`` and its PNGs) and its statistics.

- requirement-violation probability per controller mode, with the exact (Clopper-Pearson)
  95 % interval (:func:`clopper_pearson`); a diverged case violates every requirement, a
  failed case is not evaluated (counted apart, never in a probability);
- the one-sided 95 %/95 % upper tolerance bound of each metric from order statistics
  (:func:`wilks_upper`: the largest value from 59 runs, a lower order statistic from more);
- envelopes of theta and u over time (percentiles over the cases);
- each requirement's metric against each dispersed parameter;
- the worst cases with their parameters and a ``racfmu simulate`` line to re-run each.
"""

from __future__ import annotations

import math
import shlex
import warnings
from pathlib import Path
from typing import Any

import numpy as np

from racfmu.campaign.spec import STEP, CampaignSpec, parameter_names
from racfmu.campaign.store import load_results
from racfmu.study.metrics import METRIC_NAMES
from racfmu.study.plots import subplots

CONFIDENCE = 0.95
COVERAGE = 0.95
WORST = 10


def clopper_pearson(k: int, n: int, confidence: float = CONFIDENCE) -> tuple[float, float]:
    """The exact two-sided interval of a binomial probability from k events in n trials.

    Examples
    --------
    >>> lo, hi = clopper_pearson(0, 59)
    >>> round(lo, 6), round(hi, 4)
    (0.0, 0.0606)
    """
    from scipy.stats import beta

    if n <= 0:
        return math.nan, math.nan
    a = 1.0 - confidence
    lo = 0.0 if k == 0 else float(beta.ppf(a / 2, k, n - k + 1))
    hi = 1.0 if k == n else float(beta.ppf(1 - a / 2, k + 1, n - k))
    return lo, hi


def wilks_order(n: int, coverage: float = COVERAGE, confidence: float = CONFIDENCE) -> int | None:
    """The largest r such that the r-th largest of n runs bounds the ``coverage`` quantile
    from above with probability ``confidence`` (Wilks): P(Bin(n, coverage) <= n - r) >=
    confidence. None when even the largest does not (n < 59 for 95 %/95 %).

    Examples
    --------
    >>> wilks_order(58), wilks_order(59), wilks_order(93)
    (None, 1, 2)
    """
    from scipy.stats import binom

    r = 0
    while r + 1 <= n and binom.cdf(n - (r + 1), n, coverage) >= confidence:
        r += 1
    return r or None


def wilks_upper(values: np.ndarray) -> tuple[float, int] | None:
    """The 95 %/95 % upper tolerance bound of ``values`` (finite ones) and the order used."""
    v = np.sort(np.asarray(values, float)[np.isfinite(values)])
    r = wilks_order(v.size)
    if r is None:
        return None
    return float(v[v.size - r]), r


def violations(res: dict[str, np.ndarray], spec: CampaignSpec) -> dict[str, np.ndarray]:
    """Per requirement (and ``any``): True where an evaluated case violates it (a diverged
    case violates all); failed cases are excluded by the caller.
    """
    diverged = res["status"] == "diverged"
    out = {m: diverged | (np.nan_to_num(res[m], nan=-np.inf) > lim)
           for m, lim in spec.requirements.items()}
    out["any"] = np.any(np.column_stack(list(out.values())), axis=1) if out else diverged
    return out


def _mode_groups(res: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    modes = res.get("controller.mode")
    names = {0: "baseline", 1: "MRAC", 2: "robust MRAC", 3: "CRM", 4: "L1"}
    if modes is None:
        return {"all cases (the SSP's mode)": np.ones(len(res["case"]), bool)}
    return {names.get(int(m), str(m)): modes == m for m in sorted(set(modes.tolist()))}


def _envelope_png(out: Path) -> str:
    data = np.load(out / "series.npz")
    t = data["time"]
    fig, axes = subplots(2, 1, figsize=(8, 5.5), sharex=True)
    deg = 180.0 / math.pi
    for ax, key, label in ((axes[0], "theta", "theta [deg]"), (axes[1], "u", "u [deg]")):
        x = data[key].astype(float) * deg
        if x.size == 0 or not np.isfinite(x).any():
            continue
        with warnings.catch_warnings():  # (times where every case has diverged: no band)
            warnings.simplefilter("ignore", RuntimeWarning)
            p = np.nanpercentile(x, [0, 5, 50, 95, 100], axis=0)
        ax.fill_between(t, p[0], p[4], color="0.85", label="min-max")
        ax.fill_between(t, p[1], p[3], color="tab:blue", alpha=0.4, label="5-95 %")
        ax.plot(t, p[2], color="tab:blue", lw=1, label="median")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    axes[0].legend(loc="upper right", fontsize=8)
    axes[1].set_xlabel("t [s]")
    fig.suptitle(f"envelopes over {data['theta'].shape[0]} cases")
    fig.tight_layout()
    fig.savefig(out / "envelope.png", dpi=110)
    return "envelope.png"


def _scatter_pngs(res: dict[str, np.ndarray], spec: CampaignSpec, out: Path) -> list[str]:
    names = [d.name for d in spec.dispersions]
    files = []
    ok = res["status"] == "ok"
    for m, lim in spec.requirements.items():
        if not names:
            break
        cols = min(4, len(names))
        rows = math.ceil(len(names) / cols)
        fig, axes = subplots(rows, cols, figsize=(3.2 * cols, 2.6 * rows), squeeze=False)
        for ax, name in zip(axes.ravel(), names, strict=False):
            x = np.asarray(res[name], float)
            y = np.asarray(res[m], float)
            bad = ok & (y > lim)
            ax.scatter(x[ok & ~bad], y[ok & ~bad], s=4, color="tab:blue")
            ax.scatter(x[bad], y[bad], s=6, color="tab:red")
            dv = res["status"] == "diverged"
            if dv.any():
                top = np.nanmax(y[ok]) if ok.any() else lim
                ax.scatter(x[dv], np.full(dv.sum(), top), marker="x", color="k", s=12)
            ax.axhline(lim, color="tab:red", lw=0.8, ls="--")
            ax.set_xlabel(name, fontsize=8)
            ax.set_ylabel(m, fontsize=8)
            ax.tick_params(labelsize=7)
        for ax in axes.ravel()[len(names):]:
            ax.set_visible(False)
        fig.tight_layout()
        fname = f"scatter_{m}.png"
        fig.savefig(out / fname, dpi=100)
        files.append(fname)
    return files


def _plain(x: Any) -> str:
    """A parameter value as racfmu simulate --set takes it (numbers exact, true/false)."""
    x = x.item() if hasattr(x, "item") else x
    if isinstance(x, bool):
        return "true" if x else "false"
    return repr(x)


def _ordinal(r: int) -> str:
    return "the" if r == 1 else f"the {r}{'nd' if r == 2 else 'rd' if r == 3 else 'th'}"


def _fmt(x: Any) -> str:
    if isinstance(x, float):
        return "nan" if math.isnan(x) else f"{x:.4g}"
    return str(x)


def write_report(spec: CampaignSpec, out: Path, ssp: str) -> Path:
    """``out/index.html`` (template ``campaign.html.j2``) with its PNGs and the stylesheet,
    from ``out/results.parquet`` and ``series.npz``.
    """
    import json

    from racfmu.templates import write_page

    res = load_results(out)
    n = len(res["case"])
    status = res["status"]
    failed = status == "failed"
    evaluated = ~failed
    viol = violations(res, spec)
    violation_rows = []
    for label, grp in _mode_groups(res).items():
        g = grp & evaluated
        for req, v in viol.items():
            k, m = int((v & g).sum()), int(g.sum())
            lo, hi = clopper_pearson(k, m)
            limit = "any requirement, or diverged" if req == "any" else \
                f"{req} > {spec.requirements[req]:g}"
            violation_rows.append([label, limit, f"{k} / {m}",
                                   f"{k / m if m else math.nan:.4f}", f"[{lo:.4f}, {hi:.4f}]"])
    bound_rows = []
    for m in METRIC_NAMES:
        vals = np.asarray(res[m], float)[status == "ok"]
        b = wilks_upper(vals)
        bound_rows.append([m, _fmt(float(np.nanmedian(vals))) if vals.size else "-",
                           _fmt(float(np.nanmax(vals))) if vals.size else "-",
                           f"{b[0]:.4g} ({_ordinal(b[1])} largest of {vals.size})" if b else
                           f"not available: {vals.size} runs, 59 needed"])
    envelope = _envelope_png(out)
    scatters = [{"src": f, "title": f[8:-4]} for f in _scatter_pngs(res, spec, out)]
    # worst cases
    margin = np.full(n, -np.inf)
    which = np.full(n, "", dtype=object)  # the metric that sets each case's margin
    for m, lim in spec.requirements.items():
        ratio = np.asarray(res[m], float) / lim
        which = np.where(ratio > margin, m, which)
        margin = np.fmax(margin, ratio)
    margin[status == "diverged"] = np.inf
    margin[failed] = -np.inf
    order = [i for i in np.argsort(-margin, kind="stable")[:WORST] if np.isfinite(margin[i])
             or margin[i] == np.inf]
    names = list(parameter_names(spec))
    worst = []
    for i in order:
        # (each argument quoted for the shell: theta_p[1] is a glob in zsh)
        sets = " ".join(f"--set {shlex.quote(f'{nm}={_plain(res[nm][i])}')}" for nm in names
                        if nm != STEP)
        h = float(res[STEP][i]) if STEP in res else spec.step_size
        scen = "" if spec.scenario is None else f" --scenario {shlex.quote(spec.scenario)}"
        cmd = (f"racfmu simulate {shlex.quote(ssp)}{scen} --stop-time {spec.stop_time:g} "
               f"--step-size {h:g} {sets} --out case{int(res['case'][i])}.csv")
        if status[i] == "diverged":
            verdict = f"diverged at t = {float(res['diverged_at'][i]):.6g} s"
        else:
            lim = spec.requirements[which[i]]
            verdict = (f"{which[i]} = {_fmt(res[which[i]][i])}: {_fmt(float(margin[i]))} "
                       f"\u00d7 its limit {lim:g}")
        worst.append({"case": int(res["case"][i]), "status": status[i], "verdict": verdict,
                      "cells": [_fmt(res[nm][i]) for nm in names], "command": cmd})
    errors = [(int(res["case"][i]), str(res["error"][i])) for i in np.flatnonzero(failed)[:20]]
    meta = json.loads((out / "campaign.json").read_text())
    write = meta.get("write_seconds_per_case")
    cost_rows = [[label, f"{float(np.mean(res[k])):.4f}", f"{float(np.sum(res[k])):.2f}"]
                 for k, label in (("t_startup", "start-up (extract, instantiate; once a "
                                   "worker)"), ("t_cosim", "co-simulation"),
                                  ("t_metrics", "metrics"),
                                  ("wall_time", "whole case, on its worker"))]
    if write is not None:
        cost_rows.append(["writing it (the driver: cases.jsonl, synced)", f"{write:.4f}",
                          f"{write * n:.2f}"])
    return write_page(
        out, "campaign.html.j2", n=n, spec=spec, ssp=ssp,
        counts={k: int((status == k).sum()) for k in ("ok", "diverged", "failed")},
        confidence=f"{CONFIDENCE:.0%}", coverage=f"{COVERAGE:.0%}",
        violation_rows=violation_rows, bound_rows=bound_rows, envelope=envelope,
        scatters=scatters, names=names, worst=worst, failed=errors, cost_rows=cost_rows,
        seconds=meta.get("seconds"))


# ---------------------------------------------------------------- arms side by side
def lost_cases(res: dict[str, np.ndarray]) -> np.ndarray:
    """Which cases were lost (the margins' criterion, :func:`racfmu.study.metrics.lost_reason`):
    diverged, |alpha| or |theta| beyond the envelope, or theta off theta_m by more than the
    tracking bound after the first second. Failed cases are not lost: they are not evaluated.
    """
    from racfmu.study.metrics import ENVELOPE, TRACKING_BOUND

    status = res["status"]
    worst = np.fmax(np.asarray(res["max_alpha"], float), np.asarray(res["max_theta"], float))
    return (status == "diverged") | ((status == "ok") & (
        (worst > ENVELOPE) | (np.asarray(res["late_tracking"], float) > TRACKING_BOUND)))


def _share(k: int, m: int) -> list[str]:
    lo, hi = clopper_pearson(k, m)
    return [f"{k} / {m}", f"{k / m if m else math.nan:.4f}", f"[{lo:.4f}, {hi:.4f}]"]


def arms_summary(spec: CampaignSpec, out: Path) -> dict[str, Any]:
    """Each arm's lost runs per controller mode and in all, with their Clopper-Pearson
    intervals, and each monitored arm's nuisance trips: cases it switched to the baseline
    in although the same case was not lost in the first arm without the monitor.

    Returns
    -------
    dict
        ``lost``: rows (mode, arm, cases lost / evaluated, estimate, interval); ``trips``: the
        same for the nuisance trips; ``counts``: per arm the ok, diverged and failed counts;
        ``reference``: the arm the trips are judged against (None: no arm without the
        monitor).
    """
    res = {name: load_results(out / name) for name, _ in spec.arms}
    for name, r in res.items():
        if not np.array_equal(np.sort(r["case"]), np.arange(spec.samples)):
            raise ValueError(f"{out / name}: expected the {spec.samples} cases of the spec, "
                             f"got {len(r['case'])}")
    by_case = {name: {k: np.asarray(v)[np.argsort(r["case"])] for k, v in r.items()}
               for name, r in res.items()}
    ref = next((n for n, a in spec.arms if a.get("controller.rta") is False), None)
    lost, trips = [], []
    first = by_case[spec.arms[0][0]]
    groups = {"all modes": np.ones(spec.samples, bool), **_mode_groups(first)}
    for label, grp in groups.items():
        for name, _ in spec.arms:
            r = by_case[name]
            ev = grp & (r["status"] != "failed")
            lost.append([label, name, *_share(int((lost_cases(r) & ev).sum()), int(ev.sum()))])
        if ref is None:
            continue
        ok_ref = ~lost_cases(by_case[ref]) & (by_case[ref]["status"] != "failed")
        for name, arm in spec.arms:
            if not arm.get("controller.rta"):
                continue
            r = by_case[name]
            ev = grp & ok_ref & (r["status"] != "failed")
            tripped = np.asarray(r["rta_switches"], float) > 0
            trips.append([label, name, *_share(int((tripped & ev).sum()), int(ev.sum()))])
    counts = {name: {k: int((r["status"] == k).sum()) for k in ("ok", "diverged", "failed")}
              for name, r in by_case.items()}
    return {"lost": lost, "trips": trips, "counts": counts, "reference": ref}


def write_arms_report(spec: CampaignSpec, out: Path, ssp: str) -> Path:
    """``out/index.html``: the arms of a campaign side by side (:func:`arms_summary`), each
    arm's own report linked (``out/<arm>/index.html``).
    """
    from racfmu.templates import write_page

    summary = arms_summary(spec, out)
    return write_page(out, "campaign_arms.html.j2", spec=spec, ssp=ssp, arms=spec.arms,
                      confidence=f"{CONFIDENCE:.0%}", **summary)
