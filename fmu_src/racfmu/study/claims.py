"""The paper's claims as data, and the small engine that judges them.

Each run-based claim is a :class:`Rule`: the claim's wording, the figures it is about, and
its checks. A check holds when all of its conditions hold; a condition compares one metric
of one run (:class:`Ref`: scenario, controller mode, metric) with a number or with a factor
times another metric. The verdict is "reproduced" when every check holds, "partly" when
some do, "not reproduced" when none does, and "not evaluated" when an input is missing or
NaN (a run that failed gives no verdict; docs/design.md section 5). Two claims are about the
design itself (Theorem 1 as printed, eq. 19) and read the design JSON.

Thresholds, with the paper's wording they stand for, live in :data:`RULES` only.
"""

from __future__ import annotations

import math
import operator
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from racfmu.study.metrics import HF_CUTOFF

if TYPE_CHECKING:
    from racfmu.design import Design

#: The three scenarios of the paper (ids of ssp/resources/<id>.*.ssv).
A, B, C = "lambda0.8-rho0.01", "lambda0.8-rho1", "lambda0.5-rho10"
#: The rho sweep at Lambda 0.5 (section 1 and the abstract), reported under "beyond".
SWEEP_LO, SWEEP_HI = "sweep:Lambda0.5-rho0.01", "sweep:Lambda0.5-rho100"

#: hf_fraction above which u "has high-frequency oscillation" (1 % of its power above the
#: cutoff of racfmu.study.metrics).
HF_PRESENT = 0.01
DEG = 180.0 / math.pi
#: rms tracking error below which a controller "tracks the command" (0.5 deg).
TRACK_LIMIT = math.radians(0.5)
#: How far CRM's reference model must move from the designed one to "differ" (0.1 deg).
REF_DIFF = math.radians(0.1)

#: The verdict of a claim whose inputs come from a run that failed (never a verdict).
NOT_EVALUATED = "not evaluated"

_OPS: dict[str, Callable[[float, float], bool]] = {
    "<": operator.lt, "<=": operator.le, ">": operator.gt, ">=": operator.ge}


@dataclass(frozen=True)
class Ref:
    """One metric of one run: ``run`` a scenario id or ``sweep:<id>``, ``mode`` a controller
    mode (baseline, mrac, robust, crm), ``metric`` a name of racfmu.study.metrics.
    """

    run: str
    mode: str
    metric: str

    @property
    def label(self) -> str:
        """How a missing input is named in the report."""
        return f"{self.mode} {self.metric}"


@dataclass(frozen=True)
class Cond:
    """``left op factor * right``; ``right`` a metric or a number."""

    left: Ref
    op: str
    right: Ref | float
    factor: float = 1.0


@dataclass(frozen=True)
class Rule:
    """A claim of the paper: wording, figures, checks (each a tuple of conditions that must
    all hold), how to print the numbers, and what the thresholds mean.
    """

    text: str
    figures: str
    checks: tuple[tuple[Cond, ...], ...]
    numbers: Callable[[Callable[[Ref], float]], str]
    why: str


@dataclass(frozen=True)
class Claim:
    """A judged claim, as the report shows it."""

    text: str
    figures: str
    numbers: str
    verdict: str
    why: str


def verdict(ok: int, total: int) -> str:
    """Reproduced (all checks hold), partly (some), not reproduced (none)."""
    return "reproduced" if ok == total else ("partly" if ok > 0 else "not reproduced")


def _div(a: float, b: float) -> float:
    """A / b for the printed ratios (inf or NaN instead of an exception)."""
    return a / b if b else (math.nan if a == 0 else math.copysign(math.inf, a))


def _r(run: str, mode: str, metric: str) -> Ref:
    return Ref(run, mode, metric)


_HF = "hf_fraction"
_TR = "rms_tracking"

#: The run-based claims, in the report's order.
RULES: tuple[Rule, ...] = (
    Rule("rho = 0.01: robust MRAC tracks as expected; standard MRAC's tracking is "
         "unsatisfactory", "Fig. 1",
         ((Cond(_r(A, "mrac", _TR), ">=", _r(A, "robust", _TR), 1.5),),
          (Cond(_r(A, "mrac", _TR), ">=", _r(A, "robust", _TR), 3.0),)),
         lambda v: (f"rms(theta - y_m): MRAC {v(_r(A, 'mrac', _TR)) * DEG:.3f} deg, robust "
                    f"{v(_r(A, 'robust', _TR)) * DEG:.3f} deg (ratio "
                    f"{_div(v(_r(A, 'mrac', _TR)), v(_r(A, 'robust', _TR))):.1f})"),
         "threshold: ratio >= 3 reproduced, >= 1.5 partly"),
    Rule("rho = 0.01: state errors of standard MRAC are much higher than robust MRAC's",
         "Fig. 3",
         ((Cond(_r(A, "mrac", "rms_e"), ">=", _r(A, "robust", "rms_e"), 1.5),),
          (Cond(_r(A, "mrac", "rms_e"), ">=", _r(A, "robust", "rms_e"), 3.0),)),
         lambda v: (f"rms |e|: MRAC {v(_r(A, 'mrac', 'rms_e')):.4f}, robust "
                    f"{v(_r(A, 'robust', 'rms_e')):.4f} (ratio "
                    f"{_div(v(_r(A, 'mrac', 'rms_e')), v(_r(A, 'robust', 'rms_e'))):.1f})"),
         "threshold: ratio >= 3 reproduced, >= 1.5 partly"),
    Rule("rho = 0.01: robust MRAC's control signal is smooth, unlike standard MRAC's",
         "Fig. 4",
         ((Cond(_r(A, "robust", _HF), "<=", _r(A, "mrac", _HF)),),
          (Cond(_r(A, "robust", "tv_u"), "<=", _r(A, "mrac", "tv_u")),)),
         lambda v: (f"hf_fraction MRAC {v(_r(A, 'mrac', _HF)):.2e}, robust "
                    f"{v(_r(A, 'robust', _HF)):.2e}; total variation of u MRAC "
                    f"{v(_r(A, 'mrac', 'tv_u')) * DEG:.1f} deg, robust "
                    f"{v(_r(A, 'robust', 'tv_u')) * DEG:.1f} deg"),
         "smoother = lower high-frequency fraction and lower total variation (both: "
         "reproduced). The robust term rejects the 10 rad/s disturbance, which raises the "
         "total variation."),
    Rule("Raising rho from 0.01 to 1 noticeably improves standard MRAC's tracking",
         "Fig. 5 vs 1",
         ((Cond(_r(B, "mrac", _TR), "<", _r(A, "mrac", _TR)),),
          (Cond(_r(B, "mrac", _TR), "<=", _r(A, "mrac", _TR), 0.7),)),
         lambda v: (f"rms(theta - y_m) of MRAC: {v(_r(A, 'mrac', _TR)) * DEG:.3f} deg -> "
                    f"{v(_r(B, 'mrac', _TR)) * DEG:.3f} deg"),
         "threshold: a drop of >= 30 % reproduced, any drop partly"),
    Rule("Higher adaptive gains decrease the state errors", "Fig. 7 vs 3",
         tuple((Cond(_r(B, m, "rms_e"), "<=", _r(A, m, "rms_e"), 0.8),)
               for m in ("mrac", "robust")),
         lambda v: "rms |e| rho 0.01 -> 1: " + ", ".join(
             f"{name} {v(_r(A, m, 'rms_e')):.4f} -> {v(_r(B, m, 'rms_e')):.4f}"
             for name, m in (("MRAC", "mrac"), ("robust", "robust"))),
         "threshold: a drop of >= 20 % for each controller"),
    Rule("rho = 1: high-frequency oscillation arises in standard MRAC's control and the "
         "robust compensator eliminates it", "Fig. 8",
         ((Cond(_r(B, "mrac", _HF), ">", HF_PRESENT),
           Cond(_r(B, "mrac", _HF), ">", _r(A, "mrac", _HF), 2.0)),
          (Cond(_r(B, "mrac", _HF), ">", HF_PRESENT),
           Cond(_r(B, "mrac", _HF), ">", _r(A, "mrac", _HF), 2.0),
           Cond(_r(B, "robust", _HF), "<", _r(B, "mrac", _HF), 0.5))),
         lambda v: (f"hf_fraction (power above {HF_CUTOFF:g} rad/s) MRAC "
                    f"{v(_r(B, 'mrac', _HF)):.2e} (rho 0.01: {v(_r(A, 'mrac', _HF)):.2e}), "
                    f"robust {v(_r(B, 'robust', _HF)):.2e}"),
         f"oscillation present = more than {HF_PRESENT:.0%} of u's power above "
         f"{HF_CUTOFF:g} rad/s and twice the rho = 0.01 value. With the Lyapunov P, MRAC "
         "shows little high-frequency content; see the oscillation sweep below."),
    Rule("Lambda = 0.5, rho = 10: both controllers track the command", "Fig. 9",
         tuple((Cond(_r(C, m, _TR), "<", TRACK_LIMIT),) for m in ("mrac", "robust")),
         lambda v: (f"rms(theta - y_m): MRAC {v(_r(C, 'mrac', _TR)) * DEG:.3f} deg, robust "
                    f"{v(_r(C, 'robust', _TR)) * DEG:.3f} deg"),
         "threshold: rms tracking error below 0.5 deg"),
    Rule("Lambda = 0.5, rho = 10: robust MRAC has no high-frequency oscillation and a "
         "further reduced tracking error", "Fig. 10-12",
         ((Cond(_r(C, "robust", _HF), "<", HF_PRESENT),),
          (Cond(_r(C, "robust", _TR), "<", _r(C, "mrac", _TR)),)),
         lambda v: (f"hf_fraction robust {v(_r(C, 'robust', _HF)):.2e} (MRAC "
                    f"{v(_r(C, 'mrac', _HF)):.2e}); rms tracking robust "
                    f"{v(_r(C, 'robust', _TR)) * DEG:.3f} deg vs MRAC "
                    f"{v(_r(C, 'mrac', _TR)) * DEG:.3f} deg"),
         f"no oscillation = hf_fraction < {HF_PRESENT:.0%}; smaller rms tracking error"),
    Rule("Larger uncertainty needs a larger control signal, and higher gains make MRAC's "
         "high-frequency oscillation more severe", "Fig. 12 vs 8",
         ((Cond(_r(C, "mrac", "max_u"), ">", _r(B, "mrac", "max_u")),),
          (Cond(_r(C, "mrac", _HF), ">", _r(B, "mrac", _HF), 1.5),
           Cond(_r(C, "mrac", _HF), ">", HF_PRESENT))),
         lambda v: (f"max |u| MRAC {v(_r(B, 'mrac', 'max_u')) * DEG:.2f} deg (Lambda 0.8, "
                    f"rho 1) -> {v(_r(C, 'mrac', 'max_u')) * DEG:.2f} deg (Lambda 0.5, rho "
                    f"10); hf_fraction {v(_r(B, 'mrac', _HF)):.2e} -> "
                    f"{v(_r(C, 'mrac', _HF)):.2e}"),
         f"both must hold: larger max |u|, and hf_fraction 1.5x higher and above "
         f"{HF_PRESENT:.0%}"),
    Rule("Neither CRM nor robust MRAC shows high-frequency components", "Fig. 13-14",
         tuple((Cond(_r(C, m, _HF), "<", HF_PRESENT),) for m in ("crm", "robust")),
         lambda v: (f"hf_fraction CRM {v(_r(C, 'crm', _HF)):.2e}, robust "
                    f"{v(_r(C, 'robust', _HF)):.2e}"),
         f"threshold: hf_fraction < {HF_PRESENT:.0%} (CRM gain l = 10 rad/s, our choice: "
         "the paper gives none)"),
    Rule("CRM's reference model differs from the designed one in the initial phase",
         "Fig. 15",
         ((Cond(_r(C, "crm", "max_ref_model_diff_first_10s"), ">", REF_DIFF),),),
         lambda v: (f"max |theta_m(CRM) - theta_m| over the first 10 s: "
                    f"{v(_r(C, 'crm', 'max_ref_model_diff_first_10s')) * DEG:.3f} deg"),
         "threshold: more than 0.1 deg"),
    Rule("Robust MRAC's transient performance is as good as CRM's without changing the "
         "reference model", "Fig. 13-15",
         ((Cond(_r(C, "robust", "rms_tracking_original_ref"), "<=",
                _r(C, "crm", "rms_tracking_original_ref"), 2.0),),
          (Cond(_r(C, "robust", "rms_tracking_original_ref"), "<=",
                _r(C, "crm", "rms_tracking_original_ref"), 1.1),)),
         lambda v: (f"rms(theta - y_m of the designed reference model): robust "
                    f"{v(_r(C, 'robust', 'rms_tracking_original_ref')) * DEG:.3f} deg, CRM "
                    f"{v(_r(C, 'crm', 'rms_tracking_original_ref')) * DEG:.3f} deg"),
         "threshold: within 10 % of CRM reproduced, within 2x partly"),
    Rule("High adaptive gains produce high-frequency oscillation in standard MRAC "
         "(abstract, section 1)", "sensitivity sweep",
         ((Cond(_r(SWEEP_HI, "mrac", _HF), ">", _r(SWEEP_LO, "mrac", _HF)),),
          (Cond(_r(SWEEP_HI, "mrac", _HF), ">", HF_PRESENT),)),
         lambda v: (f"MRAC hf_fraction at Lambda 0.5: rho 0.01 "
                    f"{v(_r(SWEEP_LO, 'mrac', _HF)):.2e} -> rho 100 "
                    f"{v(_r(SWEEP_HI, 'mrac', _HF)):.2e}"),
         f"reproduced if it grows with rho and exceeds {HF_PRESENT:.0%}"),
)


def metric(metrics: dict[str, Any], ref: Ref) -> float:
    """The value of ``ref`` in the study's metrics (NaN when the run failed or is absent)."""
    if ref.run.startswith("sweep:"):
        run = metrics.get("beyond", {}).get("rho_sweep", {}).get(ref.run.removeprefix("sweep:"))
    else:
        run = metrics.get(ref.run)
    v = (run or {}).get(ref.mode, {}).get(ref.metric)
    return float(v) if isinstance(v, (int, float)) and not isinstance(v, bool) else math.nan


def _inputs(rule: Rule) -> list[Ref]:
    refs: list[Ref] = []
    for check in rule.checks:
        for c in check:
            refs += [c.left] + ([c.right] if isinstance(c.right, Ref) else [])
    return list(dict.fromkeys(refs))


def judge(rule: Rule, metrics: dict[str, Any]) -> Claim:
    """One rule on the study's metrics."""
    values = {ref: metric(metrics, ref) for ref in _inputs(rule)}
    # the numbers may show more than the checks read (e.g. MRAC's value beside robust's)
    numbers = rule.numbers(lambda ref: values[ref] if ref in values else metric(metrics, ref))
    bad = [ref.label for ref, x in values.items() if math.isnan(x)]
    if bad:
        return Claim(rule.text, rule.figures, numbers, NOT_EVALUATED,
                     "a run it needs failed or gave no value ("
                     + ", ".join(dict.fromkeys(bad)) + "); see the failed runs below")

    def holds(c: Cond) -> bool:
        right = values[c.right] if isinstance(c.right, Ref) else c.right
        return _OPS[c.op](values[c.left], c.factor * right)

    ok = sum(all(holds(c) for c in check) for check in rule.checks)
    return Claim(rule.text, rule.figures, numbers, verdict(ok, len(rule.checks)), rule.why)


def design_claims(design: Design) -> list[Claim]:
    """The two claims about the design (Theorem 1 as printed, eq. 19)."""
    t1 = design.theorem1
    lam_q = design.ultimate["paper_Krc_with_adaptive_law_P"]["lambda_min_Q"]
    eq19 = design.paper_eq19_gamma
    return [
        Claim("K_rc = [17.99, 251.5, 56.99, -181.7] is obtained by solving the LMI of "
              "Theorem 1", "eq. 16-21",
              f"Theorem 1 as printed returns K_rc = 0 (norm {np.linalg.norm(t1.Krc):.1e}), "
              f"nu = {t1.nu:.4f}, gamma^-2 = {t1.gamma_inv_sq:.3f}",
              "not reproduced" if design.theorem1_degenerate else "reproduced",
              "K_rc enters eq. 16 only through eps^-1 K_rc^T K_rc >= 0, so K_rc = 0 is always "
              "the most feasible choice; with sigma = eps = 1 gamma^-2 < 0 (no gamma)."),
        Claim("The paper's P and K_rc satisfy eq. 19, which guarantees the ultimate bound "
              "(eq. 25-31)", "eq. 19, 25-31",
              f"eq. 19 with the adaptive law's P: {eq19}; lambda_min(Q) = {lam_q:.2f}",
              "not reproduced" if all(v is None for v in eq19.values()) else "reproduced",
              "With P from A_m^T P + P A_m = -I (the P of the adaptive law) the closed-loop "
              "Lyapunov derivative is indefinite. The gain is nevertheless stable on Lambda "
              f"in [0.5, 1], ||T_we||inf = {design.paper_certificate.hinf_norm:.4f} "
              f"(measured), and another P certifies it (eq. 20 bound "
              f"{design.paper_gamma:.4f})."),
    ]


def judge_claims(metrics: dict[str, Any], design: Design) -> list[Claim]:
    """Every claim of the paper: the design's two, then :data:`RULES` on the metrics."""
    return design_claims(design) + [judge(rule, metrics) for rule in RULES]
