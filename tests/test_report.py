"""`racfmu reproduce` and the report: a short real study through the FMUs, and a
regression of the metrics against committed reference values.

Regenerate the reference values (after a deliberate change of the equations) with
``.venv/bin/python -m pytest tests/test_report.py --write-regression-data``.
"""

from __future__ import annotations

import itertools
import json
import math
import subprocess
import sys
from pathlib import Path

import pytest
from racfmu.study.metrics import METRIC_NAMES
from racfmu.study.reproduce import SCENARIOS, run_study, scenario_values, study_jobs
from racfmu.study.reproduction_report import collect_metrics

REF = Path(__file__).parent / "data" / "metrics_5s.json"


@pytest.fixture(scope="module")
def ssp(built) -> Path:
    return built / "ClosedLoop.ssp"


def test_reproduce_writes_the_report(built, tmp_path, design):
    """The whole study (1 s per run) with the default engine: the native FMUs under the C
    loop."""
    out = tmp_path / "report"
    res = subprocess.run(
        [sys.executable, "-m", "racfmu.cli", "reproduce", str(built / "native" /
                                                             "ClosedLoop.ssp"),
         "--out", str(out), "--stop-time", "1"], capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr
    assert "native FMUs" in res.stdout and "--engine python" in res.stdout
    for k in range(1, 16):
        assert (out / f"fig{k:02d}.png").stat().st_size > 5000
    for name in ("sensitivity_rho.png", "synthesized_krc.png", "spectrum_u.png"):
        assert (out / name).stat().st_size > 5000, name
    metrics = json.loads((out / "metrics.json").read_text())
    assert set(metrics) == set(SCENARIOS)  # exactly {scenario: {mode: {...}}}
    beyond = json.loads((out / "beyond.json").read_text())
    assert set(metrics["lambda0.5-rho10"]) == {"mrac", "robust", "crm", "l1"}
    # L1 beside them: its sweep and its section, with a reading from the numbers
    assert set(beyond["l1_sweep"]) == {"tracking", "noise"}
    assert len(beyond["l1_sweep"]["tracking"]) == len(beyond["l1_sweep"]["noise"]) == 5
    assert "L1" in beyond["robustness"]["failure"]
    for sid in SCENARIOS:
        for mode, m in metrics[sid].items():
            assert set(METRIC_NAMES) <= set(m), (sid, mode)
    assert len(beyond["rho_sweep"]) == 10
    assert "actuator, time constant 50 ms" in beyond["oscillation"]
    cut = beyond["hf_cutoff"]["lambda0.8-rho1"]["mrac"]
    assert list(cut) == ["12", "15", "20", "30", "50", "100"]
    values = list(cut.values())
    assert all(a >= b for a, b in itertools.pairwise(values))  # power above c falls with c
    assert values[2] == pytest.approx(metrics["lambda0.8-rho1"]["mrac"]["hf_fraction"])
    page = (out / "index.html").read_text()
    assert "The paper's claims" in page and "Theorem 1 as printed" in page
    assert 'id="l1-sweep"' in page and "the filter sets the trade-off" in page
    # (19, the delay margin against rho, the plant by Model Exchange against co-simulation,
    # run-time assurance)
    assert page.count("<img") == 22
    # run-time assurance: every case in every arm, the nuisance trips of the paper's runs
    assert "Beyond the paper: run-time assurance" in page and 'id="rta-cases"' in page
    assert (out / "rta_delay.png").stat().st_size > 5000
    from racfmu.study.reproduce import RTA_ARMS, RTA_CASES

    assert set(beyond["rta"]) == set(RTA_CASES)
    assert all(set(v) == set(RTA_ARMS) for v in beyond["rta"].values())
    delay = beyond["rta"]["robust MRAC, u_delay 20 ms"]
    assert delay["off"]["diverged_at"] < 1.0 and delay["on"]["diverged_at"] is None
    assert delay["on"]["rta_first_switch"] < delay["off"]["diverged_at"]
    assert sum(len(v) for v in beyond["rta_nominal"].values()) == 10
    assert "Nuisance trips over the paper's 10 runs with the monitor on: none" in " ".join(
        page.split())
    assert (out / "me_vs_cs.png").stat().st_size > 5000 and "me_vs_cs.png" in page
    assert "the native plant as Model Exchange (fmpy&#39;s CVode, rtol 1e-08)" in page
    assert "Beyond the paper: failure, sensor noise, a saturating actuator" in page
    assert set(beyond["robustness"]) == {"failure", "noise", "saturation"}
    assert len(beyond["robustness"]["saturation"]) == 9  # (with L1)
    assert "Beyond the paper: the controller's regressor" in page
    assert set(beyond["regressor"]) == {"paper", "rbf"}
    assert (out / "rbf_fmus" / "ClosedLoop.ssp").is_file()  # the RBF controller's build
    assert "How hf_fraction depends on the cutoff" in page
    # the margins (co-simulated with the native FMUs), the start both ways, the
    # certified P beside the paper's
    marg = json.loads((out / "margins.json").read_text())["modes"]
    assert set(marg["robust"]["h_max_cosimulated"]) == {"gauss-seidel", "jacobi"}
    assert set(marg["mrac"]["delay_margin_cosimulated"]) == {"0.01", "1", "10", "100"}
    assert 'id="margins"' in page and "delay_margin_rho.png" in page
    start = beyond["start"]["runs"]
    assert start["robust"]["0"]["max_u_first_s"] > 10 * start["robust"]["1"]["max_u_first_s"]
    # (a 1 s run: nothing after the first second, said as nan, not as a number)
    assert math.isnan(start["robust"]["0"]["max_u_after_1s"])
    assert set(beyond["certified"]) == set(SCENARIOS) and 'id="certified"' in page
    assert "alpha = " in page.split('id="certified"')[0].rsplit("<h2>", 1)[1]
    assert "report:" in res.stdout and "claims:" in res.stdout
    # the verdicts on the page are the rules applied to the metrics the page was made from
    import re

    from racfmu.study.reproduction_report import judge_claims

    shown = re.findall(r"<span class=[\"'](?:ok|part|no|na)[\"']>([^<]+)</span>", page)
    expected = judge_claims({**metrics, "beyond": beyond}, design)
    assert shown == [c.verdict for c in expected]
    assert len(shown) == 15


def test_both_engines_give_the_same_metrics_to_the_bit(built, tmp_path):
    """The paper's runs (2 s each) through the pythonfmu FMUs under our Python
    master and through the native FMUs under the C loop: metrics.json is the same file. A
    native SSP without the C loop beside it, or the Python SSP with the native engine, is
    refused with one line naming --engine."""
    outs = {}
    for engine, ssp in (("python", built / "ClosedLoop.ssp"),
                        ("native", built / "native" / "ClosedLoop.ssp")):
        outs[engine] = tmp_path / engine
        res = subprocess.run([sys.executable, "-m", "racfmu.cli", "reproduce", str(ssp),
                              "--engine", engine, "--out", str(outs[engine]), "--stop-time",
                              "2", "--no-sweeps"], capture_output=True, text=True, timeout=600)
        assert res.returncode == 0, res.stderr
        assert f"({engine} FMUs)" in res.stderr
        page = (outs[engine] / "index.html").read_text()
        assert f"{engine} family" in page and str(ssp) in page
    assert (outs["python"] / "metrics.json").read_bytes() == \
        (outs["native"] / "metrics.json").read_bytes()
    res = subprocess.run([sys.executable, "-m", "racfmu.cli", "reproduce",
                          str(built / "ClosedLoop.ssp"), "--out", str(tmp_path / "x")],
                         capture_output=True, text=True, timeout=600)
    assert res.returncode != 0 and "--engine python" in res.stderr
    assert len(res.stderr.strip().splitlines()) == 1


def test_metrics_regression(ssp, write_regression_data):
    """The paper's seven runs, 5 s each, through the FMUs: metrics equal the committed
    reference values to 1e-7 relative (deterministic fixed-step code; the margin covers
    floating-point differences between machines)."""
    results, _ = run_study(ssp, study_jobs(None, scenario_values(ssp), sweeps=False),
                           stop_time=5.0, workers=2)
    got = {k: v for k, v in collect_metrics(results).items() if k != "beyond"}
    if write_regression_data:
        REF.parent.mkdir(exist_ok=True)
        REF.write_text(json.dumps(got, indent=2, sort_keys=True) + "\n")
        pytest.skip("regression data written")
    ref = json.loads(REF.read_text())
    assert set(got) == set(ref)
    for sid, modes in ref.items():
        assert set(got[sid]) == set(modes)
        for mode, m in modes.items():
            for key, value in m.items():
                assert got[sid][mode][key] == pytest.approx(value, rel=1e-7, abs=1e-12), \
                    (sid, mode, key)


def _fake_metrics(value: float = 0.01) -> dict:
    m = dict.fromkeys(METRIC_NAMES, value)
    m.update(diverged_at=None, rms_tracking_original_ref=value,
             max_ref_model_diff_first_10s=value)
    return m


def test_a_failed_run_makes_its_claims_not_evaluated(design):
    """Claims whose inputs come from a run that failed get "not evaluated" naming what is
    missing; claims that do not need it keep a verdict (docs/design.md section 5)."""
    from racfmu.study.reproduction_report import NOT_EVALUATED, judge_claims

    full = {sid: {mode: _fake_metrics() for mode in modes}
            for sid, modes in SCENARIOS.items()}
    full["beyond"] = {"rho_sweep": {}, "failed": {}}
    judged = judge_claims(full, design)
    assert all(c.verdict != NOT_EVALUATED for c in judged[:-1])  # (the last needs the sweep)
    broken = json.loads(json.dumps(full))
    del broken["lambda0.8-rho0.01"]["mrac"]  # as collect_metrics leaves a failed run
    claims = judge_claims(broken, design)
    assert len(claims) == len(judged)
    na = [c for c in claims if c.verdict == NOT_EVALUATED]
    assert na and all("mrac" in c.why for c in na)
    pairs = [(c, j) for c, j in zip(claims, judged, strict=True) if c.verdict != NOT_EVALUATED]
    assert pairs and all(c.verdict == j.verdict for c, j in pairs)
    # the design claims (Theorem 1) never depend on a run
    assert claims[0].verdict != NOT_EVALUATED


def test_scenario_numbers_come_from_the_ssp(ssp, tmp_path):
    """The study's Lambda and rho of each scenario are its .ssv files' (their ids say the
    same numbers); an SSP without a scenario's Lambda is refused naming it."""
    import zipfile

    from racfmu.errors import RacfmuError
    from racfmu.study.reproduce import plant_disturbance

    got = scenario_values(ssp)
    assert got == {sid: (float(sid.split("-")[0][6:]), float(sid.split("-")[1][3:]))
                   for sid in SCENARIOS}
    assert [(d.kind, d.amplitude, d.omega) for d in plant_disturbance(ssp)] == \
        [("cos", 0.02, 10.0), ("sin", 0.01, 5.0), ("const", 0.05, 0.0)]  # eq. 34
    broken = tmp_path / "broken.ssp"
    with zipfile.ZipFile(ssp) as zin, zipfile.ZipFile(broken, "w") as zout:
        for item in zin.infolist():
            data = zin.read(item.filename)
            if item.filename == "resources/lambda0.5-rho10.plant.ssv":
                data = data.replace(b'name="Lambda"', b'name="Lambda_x"')
            zout.writestr(item, data)
    with pytest.raises(RacfmuError, match="scenario lambda0.5-rho10: expected a value of "
                       "Lambda"):
        scenario_values(broken)


def test_a_run_above_the_step_limit_is_named_so_by_both_engines(built, caplog):
    """Robust MRAC at 12.5 ms, above its h_max of 9.74 ms (the frozen loop's stability
    limit): under the C loop and under the Python master the run keeps the controller's
    warning (the FMU's own words, the same from both families), reproduce logs it once and
    its status says the divergence came with the step above h_max. The same SSP at 1 ms on
    the same session after it keeps no warning (a run's warnings are its own, cleared at each
    run). (The plant's Discard at the divergence is a warning of the run too.)"""
    import logging

    from racfmu.study.reproduce import Job, _status

    jobs = [Job("osc/h12.5ms/robust", "lambda0.8-rho1", "robust", "oscillation",
                step_size=0.0125),
            Job("lambda0.8-rho1/robust", "lambda0.8-rho1", "robust", "paper")]
    said = {}
    for engine, ssp, loop in (("native", built / "native" / "ClosedLoop.ssp",
                               built / "native" / "racloop.so"),
                              ("python", built / "ClosedLoop.ssp", None)):
        caplog.clear()
        with caplog.at_level(logging.WARNING, logger="racfmu"):
            results, _ = run_study(ssp, jobs, stop_time=10.0, workers=1, loop=loop)
        above, fine = results["osc/h12.5ms/robust"], results["lambda0.8-rho1/robust"]
        assert above.error is None and above.metrics["diverged_at"] is not None, engine
        assert _status(above).endswith("(the step above the controller's h_max)"), engine
        (w,) = [w for w in above.metrics["warnings"] if "above h_max" in w]
        assert "h = 0.0125 s is above h_max = 0.00974" in w, (engine, w)
        said[engine] = w.split(": ", 1)[1]  # (the instance's name: the C loop names it by
        # its model identifier, our master by the SSP's component name)
        assert fine.metrics["warnings"] == [] and _status(fine) == "ok", engine
        logged = [r.getMessage() for r in caplog.records if "is above h_max" in r.getMessage()]
        assert logged == [f"osc/h12.5ms/robust: warning: {w}"], (engine, logged)
    assert said["native"] == said["python"]
    from racfmu.cosim.cloop import CSession
    from racfmu.cosim.master import Session

    for session in (CSession(built / "native" / "ClosedLoop.ssp", built / "native" /
                             "racloop.so"), Session(built / "ClosedLoop.ssp")):
        with session:
            runs = [session.run(scenario="lambda0.8-rho1", mode="robust", stop_time=3.0,
                                step_size=h) for h in (0.0125, 0.001)]
        assert any("above h_max" in w for w in runs[0].warnings) and runs[1].warnings == ()
