"""The verdict rules of the report (racfmu.study.claims: RULES and the engine), each tested
both ways.

Synthetic metrics put each claim just inside and just outside its stated threshold; NaN
in one of its inputs makes it "not evaluated". A judge that returned the same verdict for
every claim, or moved a threshold, fails here.
"""

from __future__ import annotations

import dataclasses
import math
from types import SimpleNamespace

import numpy as np
import pytest
from racfmu.study import claims as claims_mod
from racfmu.study.claims import HF_PRESENT, NOT_EVALUATED, judge_claims
from racfmu.study.metrics import METRIC_NAMES
from racfmu.study.reproduce import SCENARIOS

A, B, C = SCENARIOS  # lambda0.8-rho0.01, lambda0.8-rho1, lambda0.5-rho10
SWEEP = "sweep"
R, P, N = "reproduced", "partly", "not reproduced"
LIM = math.radians(0.5)  # the tracking limit of the Lambda = 0.5 claim
DREF = math.radians(0.1)


def _metrics() -> dict:
    """Neutral metrics for every run the claims read."""
    one = dict.fromkeys(METRIC_NAMES, 0.001)
    one.update(diverged_at=None, rms_tracking_original_ref=0.001,
               max_ref_model_diff_first_10s=0.001)
    m = {sid: {mode: dict(one) for mode in modes} for sid, modes in SCENARIOS.items()}
    m["beyond"] = {"rho_sweep": {k: {"mrac": dict(one)} for k in
                                 ("Lambda0.5-rho0.01", "Lambda0.5-rho100")}, "failed": {}}
    return m


def _design() -> SimpleNamespace:
    """The design numbers the claims read, in a stand-in with the attributes of a
    racfmu.design.Design (synthetic; the real design is in the last test)."""
    return SimpleNamespace(
        theorem1=SimpleNamespace(Krc=np.zeros(4), nu=0.1, gamma_inv_sq=-1.0),
        theorem1_degenerate=True,
        paper_eq19_gamma={"Lambda=0.5": None, "Lambda=1": None},
        paper_certificate=SimpleNamespace(hinf_norm=0.01), paper_gamma=0.02,
        ultimate={"paper_Krc_with_adaptive_law_P": {"lambda_min_Q": -1.0}})


def _set(m: dict, where: tuple, value: float) -> None:
    sid, mode, key = where
    if sid == SWEEP:
        m["beyond"]["rho_sweep"][mode]["mrac"][key] = value
    else:
        m[sid][mode][key] = value


#: claim (start of its text) -> cases: (settings {(scenario, mode, metric): value}, verdict)
CASES: dict[str, list[tuple[dict, str]]] = {
    "rho = 0.01: robust MRAC tracks": [
        ({(A, "mrac", "rms_tracking"): 3.01, (A, "robust", "rms_tracking"): 1.0}, R),
        ({(A, "mrac", "rms_tracking"): 2.99, (A, "robust", "rms_tracking"): 1.0}, P),
        ({(A, "mrac", "rms_tracking"): 1.51, (A, "robust", "rms_tracking"): 1.0}, P),
        ({(A, "mrac", "rms_tracking"): 1.49, (A, "robust", "rms_tracking"): 1.0}, N),
    ],
    "rho = 0.01: state errors": [
        ({(A, "mrac", "rms_e"): 3.01, (A, "robust", "rms_e"): 1.0}, R),
        ({(A, "mrac", "rms_e"): 2.99, (A, "robust", "rms_e"): 1.0}, P),
        ({(A, "mrac", "rms_e"): 1.49, (A, "robust", "rms_e"): 1.0}, N),
    ],
    "rho = 0.01: robust MRAC's control signal is smooth": [
        ({(A, "mrac", "hf_fraction"): 2.0, (A, "robust", "hf_fraction"): 2.0,
          (A, "mrac", "tv_u"): 2.0, (A, "robust", "tv_u"): 2.0}, R),  # equal counts
        ({(A, "mrac", "hf_fraction"): 2.0, (A, "robust", "hf_fraction"): 1.0,
          (A, "mrac", "tv_u"): 2.0, (A, "robust", "tv_u"): 2.01}, P),
        ({(A, "mrac", "hf_fraction"): 2.0, (A, "robust", "hf_fraction"): 2.01,
          (A, "mrac", "tv_u"): 2.0, (A, "robust", "tv_u"): 2.01}, N),
    ],
    "Raising rho from 0.01 to 1": [
        ({(A, "mrac", "rms_tracking"): 1.0, (B, "mrac", "rms_tracking"): 0.69}, R),
        ({(A, "mrac", "rms_tracking"): 1.0, (B, "mrac", "rms_tracking"): 0.71}, P),
        ({(A, "mrac", "rms_tracking"): 1.0, (B, "mrac", "rms_tracking"): 1.0}, N),
    ],
    "Higher adaptive gains decrease the state errors": [
        ({(A, "mrac", "rms_e"): 1.0, (A, "robust", "rms_e"): 1.0,
          (B, "mrac", "rms_e"): 0.79, (B, "robust", "rms_e"): 0.79}, R),
        ({(A, "mrac", "rms_e"): 1.0, (A, "robust", "rms_e"): 1.0,
          (B, "mrac", "rms_e"): 0.81, (B, "robust", "rms_e"): 0.79}, P),
        ({(A, "mrac", "rms_e"): 1.0, (A, "robust", "rms_e"): 1.0,
          (B, "mrac", "rms_e"): 0.81, (B, "robust", "rms_e"): 0.81}, N),
    ],
    "rho = 1: high-frequency oscillation arises": [
        ({(A, "mrac", "hf_fraction"): 0.005, (B, "mrac", "hf_fraction"): 0.0101,
          (B, "robust", "hf_fraction"): 0.00504}, R),
        ({(A, "mrac", "hf_fraction"): 0.005, (B, "mrac", "hf_fraction"): 0.0101,
          (B, "robust", "hf_fraction"): 0.0051}, P),
        ({(A, "mrac", "hf_fraction"): 0.005, (B, "mrac", "hf_fraction"): 0.0099,
          (B, "robust", "hf_fraction"): 0.0}, N),  # not above HF_PRESENT: no oscillation
        ({(A, "mrac", "hf_fraction"): 0.006, (B, "mrac", "hf_fraction"): 0.0101,
          (B, "robust", "hf_fraction"): 0.0}, N),  # not twice the rho = 0.01 value
    ],
    "Lambda = 0.5, rho = 10: both controllers track": [
        ({(C, "mrac", "rms_tracking"): 0.999 * LIM, (C, "robust", "rms_tracking"): 0.5 * LIM},
         R),
        ({(C, "mrac", "rms_tracking"): 1.001 * LIM, (C, "robust", "rms_tracking"): 0.5 * LIM},
         P),
        ({(C, "mrac", "rms_tracking"): 1.001 * LIM, (C, "robust", "rms_tracking"): 1.001 * LIM},
         N),
    ],
    "Lambda = 0.5, rho = 10: robust MRAC has no high-frequency": [
        ({(C, "robust", "hf_fraction"): 0.99 * HF_PRESENT, (C, "robust", "rms_tracking"): 1.0,
          (C, "mrac", "rms_tracking"): 1.01}, R),
        ({(C, "robust", "hf_fraction"): 1.01 * HF_PRESENT, (C, "robust", "rms_tracking"): 1.0,
          (C, "mrac", "rms_tracking"): 1.01}, P),
        ({(C, "robust", "hf_fraction"): 1.01 * HF_PRESENT, (C, "robust", "rms_tracking"): 1.0,
          (C, "mrac", "rms_tracking"): 1.0}, N),
    ],
    "Larger uncertainty needs a larger control signal": [
        ({(B, "mrac", "max_u"): 1.0, (C, "mrac", "max_u"): 1.01,
          (B, "mrac", "hf_fraction"): 0.01, (C, "mrac", "hf_fraction"): 0.0151}, R),
        ({(B, "mrac", "max_u"): 1.0, (C, "mrac", "max_u"): 1.01,
          (B, "mrac", "hf_fraction"): 0.01, (C, "mrac", "hf_fraction"): 0.0149}, P),
        ({(B, "mrac", "max_u"): 1.0, (C, "mrac", "max_u"): 1.0,
          (B, "mrac", "hf_fraction"): 0.005, (C, "mrac", "hf_fraction"): 0.0099}, N),
    ],
    "Neither CRM nor robust MRAC": [
        ({(C, "crm", "hf_fraction"): 0.99 * HF_PRESENT,
          (C, "robust", "hf_fraction"): 0.99 * HF_PRESENT}, R),
        ({(C, "crm", "hf_fraction"): 1.01 * HF_PRESENT,
          (C, "robust", "hf_fraction"): 0.99 * HF_PRESENT}, P),
        ({(C, "crm", "hf_fraction"): 1.01 * HF_PRESENT,
          (C, "robust", "hf_fraction"): 1.01 * HF_PRESENT}, N),
    ],
    "CRM's reference model differs": [
        ({(C, "crm", "max_ref_model_diff_first_10s"): 1.01 * DREF}, R),
        ({(C, "crm", "max_ref_model_diff_first_10s"): 0.99 * DREF}, N),
    ],
    "Robust MRAC's transient performance": [
        ({(C, "robust", "rms_tracking_original_ref"): 1.09,
          (C, "crm", "rms_tracking_original_ref"): 1.0}, R),
        ({(C, "robust", "rms_tracking_original_ref"): 1.11,
          (C, "crm", "rms_tracking_original_ref"): 1.0}, P),
        ({(C, "robust", "rms_tracking_original_ref"): 2.01,
          (C, "crm", "rms_tracking_original_ref"): 1.0}, N),
    ],
    "High adaptive gains produce high-frequency oscillation": [
        ({(SWEEP, "Lambda0.5-rho0.01", "hf_fraction"): 0.001,
          (SWEEP, "Lambda0.5-rho100", "hf_fraction"): 1.01 * HF_PRESENT}, R),
        ({(SWEEP, "Lambda0.5-rho0.01", "hf_fraction"): 0.001,
          (SWEEP, "Lambda0.5-rho100", "hf_fraction"): 0.99 * HF_PRESENT}, P),
        ({(SWEEP, "Lambda0.5-rho0.01", "hf_fraction"): 0.001,
          (SWEEP, "Lambda0.5-rho100", "hf_fraction"): 0.001}, N),
    ],
}


#: Cases exactly on a threshold: they fix which side of it is inclusive (>= vs >), and their
#: denominators are not 1, so a ratio computed as a product gives another verdict.
BOUNDARY: dict[str, list[tuple[dict, str]]] = {
    "rho = 0.01: robust MRAC tracks": [
        ({(A, "mrac", "rms_tracking"): 1.5, (A, "robust", "rms_tracking"): 0.5}, R),
        ({(A, "mrac", "rms_tracking"): 0.75, (A, "robust", "rms_tracking"): 0.5}, P),
    ],
    "rho = 0.01: state errors": [
        ({(A, "mrac", "rms_e"): 1.5, (A, "robust", "rms_e"): 0.5}, R),
        ({(A, "mrac", "rms_e"): 0.75, (A, "robust", "rms_e"): 0.5}, P),
        ({(A, "mrac", "rms_e"): 0.8, (A, "robust", "rms_e"): 0.5}, P),
    ],
    "Raising rho from 0.01 to 1": [
        ({(A, "mrac", "rms_tracking"): 0.5, (B, "mrac", "rms_tracking"): 0.35}, R),
        ({(A, "mrac", "rms_tracking"): 0.5, (B, "mrac", "rms_tracking"): 0.5}, N),
    ],
    "Higher adaptive gains decrease the state errors": [
        ({(A, "mrac", "rms_e"): 0.5, (A, "robust", "rms_e"): 0.25,
          (B, "mrac", "rms_e"): 0.4, (B, "robust", "rms_e"): 0.2}, R),
        ({(A, "mrac", "rms_e"): 0.5, (A, "robust", "rms_e"): 0.25,
          (B, "mrac", "rms_e"): 0.4, (B, "robust", "rms_e"): 0.25}, P),
    ],
    "rho = 1: high-frequency oscillation arises": [
        ({(A, "mrac", "hf_fraction"): 0.001, (B, "mrac", "hf_fraction"): HF_PRESENT,
          (B, "robust", "hf_fraction"): 0.0}, N),  # not above HF_PRESENT
        ({(A, "mrac", "hf_fraction"): 0.01, (B, "mrac", "hf_fraction"): 0.02,
          (B, "robust", "hf_fraction"): 0.0}, N),  # exactly twice: not more
        ({(A, "mrac", "hf_fraction"): 0.005, (B, "mrac", "hf_fraction"): 0.02,
          (B, "robust", "hf_fraction"): 0.01}, P),  # exactly half: not less
    ],
    "Lambda = 0.5, rho = 10: both controllers track": [
        ({(C, "mrac", "rms_tracking"): LIM, (C, "robust", "rms_tracking"): 0.5 * LIM}, P),
    ],
    "Lambda = 0.5, rho = 10: robust MRAC has no high-frequency": [
        ({(C, "robust", "hf_fraction"): HF_PRESENT, (C, "robust", "rms_tracking"): 0.5,
          (C, "mrac", "rms_tracking"): 0.75}, P),
        ({(C, "robust", "hf_fraction"): 0.0, (C, "robust", "rms_tracking"): 0.5,
          (C, "mrac", "rms_tracking"): 0.5}, P),
    ],
    "Larger uncertainty needs a larger control signal": [
        ({(B, "mrac", "max_u"): 0.5, (C, "mrac", "max_u"): 0.75,
          (B, "mrac", "hf_fraction"): 0.02, (C, "mrac", "hf_fraction"): 0.03}, P),
        ({(B, "mrac", "max_u"): 0.5, (C, "mrac", "max_u"): 0.75,
          (B, "mrac", "hf_fraction"): 0.5 * HF_PRESENT, (C, "mrac", "hf_fraction"): HF_PRESENT},
         P),
    ],
    "Neither CRM nor robust MRAC": [
        ({(C, "crm", "hf_fraction"): HF_PRESENT, (C, "robust", "hf_fraction"): 0.0}, P),
        ({(C, "crm", "hf_fraction"): 0.0, (C, "robust", "hf_fraction"): HF_PRESENT}, P),
    ],
    "CRM's reference model differs": [
        ({(C, "crm", "max_ref_model_diff_first_10s"): DREF}, N),
    ],
    "Robust MRAC's transient performance": [
        ({(C, "robust", "rms_tracking_original_ref"): 0.55,
          (C, "crm", "rms_tracking_original_ref"): 0.5}, R),
        ({(C, "robust", "rms_tracking_original_ref"): 1.0,
          (C, "crm", "rms_tracking_original_ref"): 0.5}, P),
    ],
    "High adaptive gains produce high-frequency oscillation": [
        ({(SWEEP, "Lambda0.5-rho0.01", "hf_fraction"): 0.5,
          (SWEEP, "Lambda0.5-rho100", "hf_fraction"): 0.5}, P),
        ({(SWEEP, "Lambda0.5-rho0.01", "hf_fraction"): 0.0,
          (SWEEP, "Lambda0.5-rho100", "hf_fraction"): HF_PRESENT}, P),
    ],
}

def _verdict(claims: list, prefix: str):
    found = [c for c in claims if c.text.startswith(prefix)]
    assert len(found) == 1, prefix
    return found[0]


@pytest.mark.parametrize("prefix,settings,expected", [
    (prefix, settings, expected) for table in (CASES, BOUNDARY)
    for prefix, cases in table.items() for settings, expected in cases])
def test_verdict_rule_on_both_sides_of_its_threshold(prefix, settings, expected):
    m = _metrics()
    for where, value in settings.items():
        _set(m, where, value)
    assert _verdict(judge_claims(m, _design()), prefix).verdict == expected


@pytest.mark.parametrize("prefix", list(CASES))
def test_nan_in_an_input_makes_the_claim_not_evaluated(prefix):
    settings, _ = CASES[prefix][0]
    for where in settings:
        m = _metrics()
        for w, value in settings.items():
            _set(m, w, value)
        _set(m, where, float("nan"))
        claim = _verdict(judge_claims(m, _design()), prefix)
        assert claim.verdict == NOT_EVALUATED, (prefix, where)
        assert where[2] in claim.why


def test_every_run_based_claim_has_cases():
    """Every claim that reads run metrics is in CASES (a new claim needs its cases)."""
    claims = judge_claims(_metrics(), _design())
    design_claims = 2  # Theorem 1 as printed, eq. 19 with the adaptive law's P
    assert len(claims) == design_claims + len(CASES)
    for prefix in CASES:
        _verdict(claims, prefix)


def test_design_claims_follow_the_design(design):
    claims = judge_claims(_metrics(), design)
    assert claims[0].verdict == N  # Theorem 1 as printed is degenerate (docs/design.md 6)
    d2 = dataclasses.replace(design, theorem1=dataclasses.replace(
        design.theorem1, Krc=np.ones(4), gamma=1.0))
    assert judge_claims(_metrics(), d2)[0].verdict == R
    d2 = dataclasses.replace(d2, paper_eq19_gamma={k: 0.5 for k in design.paper_eq19_gamma})
    assert judge_claims(_metrics(), d2)[1].verdict == R
    assert claims[1].verdict == N


def test_rules_name_the_studys_runs():
    """The claims read the scenarios and sweep runs that racfmu.study.reproduce makes."""
    assert (claims_mod.A, claims_mod.B, claims_mod.C) == tuple(SCENARIOS)
    for rule in claims_mod.RULES:
        for check in rule.checks:
            for c in check:
                for ref in (c.left, c.right):
                    if isinstance(ref, claims_mod.Ref) and not ref.run.startswith("sweep:"):
                        assert ref.mode in SCENARIOS[ref.run], (rule.text, ref)


def test_a_zero_denominator_is_printed_not_raised():
    m = _metrics()
    _set(m, (A, "robust", "rms_tracking"), 0.0)
    claim = _verdict(judge_claims(m, _design()), "rho = 0.01: robust MRAC tracks")
    assert claim.verdict == R and "ratio inf" in claim.numbers


def test_claims_carry_their_rule_and_numbers():
    """Each run-based claim reports its rule's wording, figures and threshold text, and
    its numbers: a ratio of 1.5 / 0.5 prints as 3.0, 0 / 0 as nan."""
    m = _metrics()
    claims = judge_claims(m, _design())[2:]
    assert [c.text for c in claims] == [r.text for r in claims_mod.RULES]
    assert [c.figures for c in claims] == [r.figures for r in claims_mod.RULES]
    assert [c.why for c in claims] == [r.why for r in claims_mod.RULES]
    assert all(isinstance(c.numbers, str) and c.numbers for c in claims)
    _set(m, (A, "mrac", "rms_tracking"), 1.5)
    _set(m, (A, "robust", "rms_tracking"), 0.5)
    c = _verdict(judge_claims(m, _design()), "rho = 0.01: robust MRAC tracks")
    assert "(ratio 3.0)" in c.numbers and "MRAC 85.944 deg" in c.numbers
    _set(m, (A, "mrac", "rms_tracking"), 0.0)
    _set(m, (A, "robust", "rms_tracking"), 0.0)
    c = _verdict(judge_claims(m, _design()), "rho = 0.01: robust MRAC tracks")
    assert "(ratio nan)" in c.numbers


def test_missing_study_parts_are_not_evaluated():
    """No sweep ("beyond") in the metrics, or a scenario missing: those claims are "not
    evaluated", the others still judged, nothing raises."""
    m = _metrics()
    del m["beyond"]
    del m[C]
    claims = judge_claims(m, _design())
    sweep = _verdict(claims, "High adaptive gains produce high-frequency oscillation")
    assert sweep.verdict == NOT_EVALUATED and "hf_fraction" in sweep.why
    assert _verdict(claims, "Lambda = 0.5, rho = 10: both").verdict == NOT_EVALUATED
    assert _verdict(claims, "rho = 0.01: state errors").verdict != NOT_EVALUATED
    bad = _metrics()
    bad[A]["mrac"]["rms_e"] = "0.3"  # not a number: not used as one
    assert _verdict(judge_claims(bad, _design()), "rho = 0.01: state errors").verdict == \
        NOT_EVALUATED
