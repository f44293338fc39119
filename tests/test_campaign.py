"""Monte Carlo campaigns: ``racfmu campaign`` on dask.distributed.

Independent checks: the statistics against scipy's exact binomial interval and the published
Wilks table (59, 93, 124, 153 runs for the 1st-4th largest at 95 %/95 %); the Latin hypercube
against its defining property (one point per stratum and dimension); every case's metrics
against a co-simulation of its parameters run apart from the campaign; the same table with 1
and 2 workers, with a cluster started by dask's CLI, after a resume, and with a worker killed
half-way.
"""

from __future__ import annotations

import dataclasses
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from racfmu.campaign import (
    CampaignError,
    check_spec,
    load_results,
    overrides_of,
    read_spec,
    run_campaign,
    sample,
)
from racfmu.campaign.campaign_report import clopper_pearson, wilks_order, write_report
from racfmu.cosim import run_ssp
from racfmu.study.metrics import METRIC_NAMES, cosim_metrics

SPEC = """
samples = 20
seed = 7
stop_time = 5.0
step_size = 0.001
sampling = "lhs"
[fixed]
"controller.rho_lambda" = 1.0
[dispersions]
"plant.Lambda" = {uniform = [0.4, 1.0]}
"plant.d_scale" = {uniform = [0.0, 2.0]}
"plant.theta_p[1]" = {truncnormal = [0.1, 0.03, 0.05, 0.15]}
"controller.mode" = {discrete = [1, 2]}
[requirements]
rms_e = 0.008
max_u = 0.3
"""
#: The columns that depend on the machine, not on the spec.
MACHINE = {"wall_time", "t_startup", "t_cosim", "t_metrics", "worker"}


def _spec(tmp: Path, text: str = SPEC, name: str = "spec.toml"):
    p = tmp / name
    p.write_text(text)
    return read_spec(p)


def _same_table(a: dict, b: dict) -> None:
    assert set(a) == set(b)
    for k in a:
        if k in MACHINE:
            continue
        x, y = a[k], b[k]
        if x.dtype.kind == "f":
            assert np.array_equal(x, y, equal_nan=True), k
        else:
            assert list(x) == list(y), k


@pytest.fixture(scope="module")
def native_ssp(built):
    return built / "native" / "ClosedLoop.ssp"


@pytest.fixture(scope="module")
def native_loop(built):
    return built / "native" / "racloop.so"


@pytest.fixture(scope="module")
def reference(tmp_path_factory, native_ssp, native_loop):
    """The small campaign on a LocalCluster of 2 workers (the native engine: the C FMUs
    under the C loop)."""
    tmp = tmp_path_factory.mktemp("campaign")
    spec = _spec(tmp)
    res = run_campaign(spec, tmp / "out", ssp=native_ssp, loop=native_loop, workers=2,
                       progress=False)
    return spec, tmp / "out", res


# ------------------------------------------------------------------ the spec
@pytest.mark.parametrize("edit, message", [
    ("samples = 20", "samples = 0"), ("sampling = \"lhs\"", "sampling = \"grid\""),
    ("{uniform = [0.4, 1.0]}", "{uniform = [1.0, 0.4]}"),
    ("{uniform = [0.4, 1.0]}", "{beta = [1, 2]}"),
    ("{uniform = [0.4, 1.0]}", "{uniform = [0.4]}"),
    ("rms_e = 0.008", "rms_x = 0.008"),
    ("[fixed]", "bogus = 1\n[fixed]"),
])
def test_bad_spec_names_the_key(tmp_path, edit, message):
    with pytest.raises(CampaignError) as exc:
        _spec(tmp_path, SPEC.replace(edit, message))
    text = str(exc.value)
    key = message.split(" = ")[0].strip('"{[')
    assert key.split("[")[0] in text or "beta" in text or "lo < hi" in text, text


def test_names_must_be_fmu_parameters(tmp_path, native_ssp):
    for bad, what in (('"plant.Lambda_x"', "expected a parameter of plant"),
                      ('"pilot.Lambda"', "expected a component"),
                      ('"plant.alpha"', "got output")):
        spec = _spec(tmp_path, SPEC.replace('"plant.Lambda"', bad))
        with pytest.raises(CampaignError, match=what):
            check_spec(spec, native_ssp)
    spec = _spec(tmp_path, SPEC.replace('{discrete = [1, 2]}', '{uniform = [0, 3]}'))
    with pytest.raises(CampaignError, match="Integer parameter: expected a discrete"):
        check_spec(spec, native_ssp)


def test_sampling_is_deterministic_and_follows_the_distributions(tmp_path):
    spec = dataclasses.replace(_spec(tmp_path), samples=400)
    a, b = sample(spec), sample(spec)
    assert a == b
    lam = np.array([c["plant.Lambda"] for c in a])
    th = np.array([c["plant.theta_p[1]"] for c in a])
    modes = {c["controller.mode"] for c in a}
    assert 0.4 <= lam.min() and lam.max() <= 1.0 and 0.05 <= th.min() and th.max() <= 0.15
    assert modes == {1, 2} and all(c["controller.rho_lambda"] == 1.0 for c in a)
    # Latin hypercube: exactly one point in each of the n strata of every dimension
    strata = np.floor((lam - 0.4) / 0.6 * 400).astype(int)
    assert sorted(strata.tolist()) == list(range(400))
    # random sampling: a normal with the requested moments
    spec = dataclasses.replace(spec, samples=4000, sampling="random", dispersions=(
        dataclasses.replace(spec.dispersions[0], kind="normal", args=(0.7, 0.05)),))
    x = np.array([c["plant.Lambda"] for c in sample(spec)])
    assert abs(x.mean() - 0.7) < 3 * 0.05 / np.sqrt(4000) * 1.5 and abs(x.std() - 0.05) < 3e-3


# ------------------------------------------------------------------ statistics
@pytest.mark.parametrize("k, n", [(0, 59), (3, 100), (17, 20), (20, 20), (1, 1)])
def test_clopper_pearson_is_scipys_exact_interval(k, n):
    from scipy.stats import binomtest

    ci = binomtest(k, n).proportion_ci(confidence_level=0.95, method="exact")
    assert clopper_pearson(k, n) == pytest.approx((ci.low, ci.high), abs=1e-12)


def test_wilks_orders_are_the_published_table():
    """95 %/95 % one-sided: 59 runs for the largest, 93 for the 2nd, 124 for the 3rd, 153 for
    the 4th (Wilks 1941; the table of nuclear safety analysis)."""
    assert [wilks_order(n) for n in (58, 59, 92, 93, 123, 124, 152, 153)] == \
        [None, 1, 1, 2, 2, 3, 3, 4]


# ------------------------------------------------------------------ campaigns
def test_every_case_is_the_co_simulation_of_its_parameters(reference, native_ssp):
    """A LocalCluster of 2 workers: one row per case in case order, the sampled parameters,
    and the metrics of the reproduction for those parameters (cases 0, 7, 19 re-run apart)."""
    spec, out, res = reference
    assert res.ran == 20 and res.counts == {"ok": 20, "diverged": 0, "failed": 0}
    table = load_results(out)
    assert list(table["case"]) == list(range(20))
    cases = sample(spec)
    for name in cases[0]:
        assert list(table[name]) == [c[name] for c in cases]
    assert len(set(table["worker"])) == 2  # both workers took cases
    for k in (0, 7, 19):
        r = run_ssp(native_ssp, stop_time=5.0, overrides=overrides_of(cases[k]))
        m = cosim_metrics(r.data)
        for name in METRIC_NAMES:
            assert table[name][k] == m[name], (k, name)
    index = write_report(spec, out, str(native_ssp))
    assert index == out / "index.html" and (out / "racfmu.css").is_file()
    text = index.read_text()
    for part in ("Requirement violations", "Clopper-Pearson", "Tolerance bounds", "Envelopes",
                 "Worst cases", "racfmu simulate"):
        assert part in text
    assert (out / "envelope.png").is_file() and (out / "scatter_rms_e.png").is_file()


def test_the_tables_written_block_by_block_are_the_rows_in_case_order(reference, tmp_path,
                                                                     monkeypatch):
    """results.parquet and series.npz are written CHUNK_CASES rows at a time (what the driver
    holds does not grow with the cases): with blocks of 3 and the rows of cases.jsonl in
    reverse order (with a duplicate), the table and the series are those of the rows sorted
    by case, read here from the JSON lines themselves; numpy reads the npz without pickle."""
    from racfmu.campaign import store

    spec, out, _ = reference
    lines = (out / "cases.jsonl").read_text().splitlines()
    mixed = tmp_path / "mixed"
    mixed.mkdir()
    (mixed / "cases.jsonl").write_text("\n".join([*lines[::-1], lines[4]]) + "\n")
    monkeypatch.setattr(store, "CHUNK_CASES", 3)
    store.write_results(spec, mixed, sample(spec))
    import pyarrow.parquet as pq

    assert pq.ParquetFile(mixed / "results.parquet").num_row_groups == 7  # (20 rows by 3)
    rows = sorted((json.loads(x) for x in lines), key=lambda r: r["case"])
    table = load_results(mixed)
    assert list(table["case"]) == list(range(20))
    for key in ("status", "worker", "rms_e", "max_u", "t_cosim"):
        assert list(table[key]) == [r[key] for r in rows], key
    with np.load(mixed / "series.npz", allow_pickle=False) as npz:
        assert list(npz["case"]) == list(range(20))
        for key in ("theta", "u"):
            assert npz[key].dtype == np.float32 and npz[key].shape == (20, len(npz["time"]))
            expect = np.array([store.unpack(r[f"{key}_series"]) for r in rows])
            assert np.array_equal(npz[key], expect, equal_nan=True), key


def test_one_worker_gives_the_same_table(reference, tmp_path, native_ssp, native_loop):
    spec, out, _ = reference
    run_campaign(spec, tmp_path / "one", ssp=native_ssp, loop=native_loop, workers=1,
                 progress=False)
    _same_table(load_results(tmp_path / "one"), load_results(out))


def test_resume_runs_only_the_missing_cases(reference, tmp_path, native_ssp, native_loop):
    """A campaign stopped after 8 cases (the last line cut by the kill): --resume runs the
    other 12 and the table is that of the uninterrupted campaign."""
    spec, out, _ = reference
    part = tmp_path / "part"
    part.mkdir()
    for f in ("campaign.json", "spec.toml"):
        (part / f).write_bytes((out / f).read_bytes())
    lines = (out / "cases.jsonl").read_text().splitlines()
    (part / "cases.jsonl").write_text("\n".join(lines[:8]) + "\n" + lines[8][:40])
    with pytest.raises(CampaignError, match="pass --resume"):
        run_campaign(spec, part, ssp=native_ssp, loop=native_loop, workers=1, progress=False)
    res = run_campaign(spec, part, ssp=native_ssp, loop=native_loop, workers=2, resume=True,
                       progress=False)
    assert (res.done_before, res.ran) == (8, 12)
    _same_table(load_results(part), load_results(out))
    other = dataclasses.replace(spec, seed=8)
    with pytest.raises(CampaignError, match="the campaign spec changed"):
        run_campaign(other, part, ssp=native_ssp, loop=native_loop, resume=True,
                     progress=False)


def test_a_killed_worker_has_its_cases_run_elsewhere(reference, tmp_path, native_ssp,
                                                     native_loop):
    """SIGKILL to a worker process once both workers have finished a case (the victim is the
    one that just finished one, so it holds the next): dask re-runs what it held, every
    case ends ok with the table of the undisturbed campaign."""
    spec, out, _ = reference
    killed, seen = [], set()

    def kill_one(n: int, row: dict) -> None:
        seen.add(row["worker"])
        if len(seen) == 2 and not killed:
            pid = int(row["worker"].rsplit(":", 1)[1])
            os.kill(pid, signal.SIGKILL)
            killed.append(pid)

    res = run_campaign(spec, tmp_path / "k", ssp=native_ssp, loop=native_loop, workers=2,
                       progress=False, on_result=kill_one)
    assert killed and res.counts["ok"] == 20
    table = load_results(tmp_path / "k")
    _same_table(table, load_results(out))
    pids = {int(w.rsplit(":", 1)[1]) for w in table["worker"]}
    assert killed[0] in pids and len(pids) >= 2


def test_a_case_that_fails_is_recorded_and_the_campaign_goes_on(tmp_path, built):
    """Lambda <= 0 is refused by the plant FMU: those cases are 'failed' with the FMU's
    message, the others run; the CLI exits 1 and the report lists them."""
    text = SPEC.replace("{uniform = [0.4, 1.0]}", "{uniform = [-0.5, 1.0]}").replace(
        "samples = 20", "samples = 8")
    (tmp_path / "s.toml").write_text(text)
    res = subprocess.run([sys.executable, "-m", "racfmu.cli", "campaign", str(tmp_path / "s.toml"),
                          "--out", str(tmp_path / "o"), "--workers", "2", "--build-dir",
                          str(built), "--quiet"], capture_output=True, text=True,
                         timeout=600)
    assert res.returncode == 1, res.stderr
    table = load_results(tmp_path / "o")
    failed = table["status"] == "failed"
    lam = table["plant.Lambda"]
    assert list(failed) == list(lam <= 0) and failed.any() and (~failed).any()
    assert all("Lambda: expected > 0" in e for e in table["error"][failed])
    assert "Failed cases (not evaluated)" in (tmp_path / "o" / "index.html").read_text()


def test_python_engine_and_masters_agree(tmp_path, built):
    """The same cases through the pythonfmu FMUs under the Python master, the native FMUs
    under the Python master and the native FMUs under the C loop: one table (the two
    implementations agree to the bit, tests/test_native.py, and so do the two masters)."""
    spec = dataclasses.replace(_spec(tmp_path), samples=3, stop_time=2.0)
    nat = built / "native"
    for name, ssp, loop in (("py", built / "ClosedLoop.ssp", None),
                            ("nat-py", nat / "ClosedLoop.ssp", None),
                            ("nat-c", nat / "ClosedLoop.ssp", nat / "racloop.so")):
        run_campaign(spec, tmp_path / name, ssp=ssp, loop=loop, workers=1, progress=False)
    _same_table(load_results(tmp_path / "py"), load_results(tmp_path / "nat-c"))
    _same_table(load_results(tmp_path / "nat-py"), load_results(tmp_path / "nat-c"))


def test_scheduler_and_workers_started_with_dasks_cli(reference, tmp_path, built):
    """`dask scheduler` and `dask worker` processes (as on a cluster), the campaign sent with
    --scheduler: the SSP travels as bytes (the workers run in another folder), and the table
    is that of the LocalCluster."""
    spec, out, _ = reference
    dask = Path(sys.executable).parent / "dask"
    sched_file = tmp_path / "scheduler.json"
    wdir = tmp_path / "elsewhere"
    wdir.mkdir()
    procs = [subprocess.Popen([str(dask), "scheduler", "--scheduler-file", str(sched_file),
                               "--port", "0", "--no-dashboard"], stdout=subprocess.DEVNULL,
                              stderr=subprocess.DEVNULL)]
    try:
        for _ in range(300):
            if sched_file.is_file() and sched_file.stat().st_size:
                break
            time.sleep(0.1)
        address = json.loads(sched_file.read_text())["address"]
        procs.append(subprocess.Popen([str(dask), "worker", address, "--nworkers", "2",
                                       "--nthreads", "1", "--no-dashboard"], cwd=wdir,
                                      stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
        from dask.distributed import Client

        with Client(address, timeout=60) as c:
            c.wait_for_workers(2, timeout=120)
        res = subprocess.run([sys.executable, "-m", "racfmu.cli", "campaign",
                              str(out / "spec.toml"), "--out", str(tmp_path / "o"),
                              "--scheduler", address, "--build-dir", str(built), "--quiet"],
                             capture_output=True, text=True, timeout=600)
        assert res.returncode == 0, res.stderr
    finally:
        for p in procs[::-1]:
            p.terminate()
        for p in procs:
            p.wait(timeout=60)
    _same_table(load_results(tmp_path / "o"), load_results(out))


def test_no_scheduler_at_the_address(reference, tmp_path, built):
    spec, _, _ = reference
    res = subprocess.run([sys.executable, "-m", "racfmu.cli", "campaign",
                          str(reference[1] / "spec.toml"), "--out", str(tmp_path / "o"),
                          "--scheduler", "tcp://127.0.0.1:9", "--build-dir", str(built),
                          "--quiet"], capture_output=True, text=True, timeout=600)
    assert res.returncode == 2 and "no dask scheduler there" in res.stderr
    assert len(res.stderr.strip().splitlines()) <= 2


def test_the_table_rewrites_take_a_bounded_share_of_the_driver(reference, tmp_path,
                                                                native_ssp, native_loop,
                                                                monkeypatch):
    """The rewrite of results.parquet reads every row so far: the wait before the next is
    at least 1 / TABLE_SHARE times the last one's duration (here a rewrite made to take
    0.4 s, TABLE_EVERY 0, TABLE_SHARE 0.5: at most one rewrite in any 0.8 s while the cases
    run), and the table at the end is whole."""
    import racfmu.campaign.runner as campaign

    spec, out, _ = reference
    real, ends = campaign.write_results, []

    def slow(*args, **kw):
        time.sleep(0.4)
        res = real(*args, **kw)
        ends.append(time.perf_counter())
        return res

    monkeypatch.setattr(campaign, "TABLE_EVERY", 0.0)
    monkeypatch.setattr(campaign, "TABLE_SHARE", 0.5)
    monkeypatch.setattr(campaign, "write_results", slow)
    run_campaign(spec, tmp_path / "t", ssp=native_ssp, loop=native_loop, workers=2,
                 progress=False)
    during = ends[:-1]  # (the last: the table at the end)
    assert during, "no rewrite while the campaign ran"
    # (20 short cases in 5 tasks: a rewrite after each task without the share, 5)
    assert len(during) <= 2, np.diff(during)
    assert (np.diff(during) >= 0.8 + 0.4 - 0.05).all(), np.diff(during)
    _same_table(load_results(tmp_path / "t"), load_results(out))


def test_an_interrupted_campaign_keeps_a_table_of_what_finished(reference, tmp_path,
                                                                 native_ssp, native_loop,
                                                                 monkeypatch):
    """results.parquet is rewritten while the campaign runs (here after every case) and
    when it is interrupted (Ctrl-C after 6 cases): the cases finished are in it; --resume
    then completes the table of the uninterrupted campaign."""
    import racfmu.campaign.runner as campaign

    spec, out, _ = reference
    monkeypatch.setattr(campaign, "TABLE_EVERY", 0.0)
    seen = []

    def interrupt(n: int, row: dict) -> None:
        if n >= 3 and (tmp_path / "i" / "results.parquet").is_file():
            seen.append(len(load_results(tmp_path / "i")["case"]))
        if n == 6:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        run_campaign(spec, tmp_path / "i", ssp=native_ssp, loop=native_loop, workers=2,
                     progress=False, on_result=interrupt)
    assert seen and seen[0] >= 2  # a table while it ran
    kept = load_results(tmp_path / "i")
    assert len(kept["case"]) >= 6 and set(kept["status"]) == {"ok"}
    res = run_campaign(spec, tmp_path / "i", ssp=native_ssp, loop=native_loop, workers=2,
                       resume=True, progress=False)
    assert res.done_before == len(kept["case"])
    _same_table(load_results(tmp_path / "i"), load_results(out))


def test_worst_case_command_reruns_the_case(reference, tmp_path, native_ssp):
    """The report's re-run line of the worst case, run as it stands (racfmu simulate with
    --set), gives that case's metrics (its CSV keeps 17 significant digits)."""
    import html as _html
    import re
    import shlex

    spec, out, _ = reference
    write_report(spec, out, str(native_ssp))
    cmd = _html.unescape(re.search(r"<code>(racfmu simulate [^<]+)</code>",
                                   (out / "index.html").read_text()).group(1))
    args = shlex.split(cmd)
    case = int(re.search(r"--out case(\d+)\.csv", cmd).group(1))
    args[args.index("--out") + 1] = str(tmp_path / "case.csv")
    res = subprocess.run([sys.executable, "-m", "racfmu.cli", *args[1:], "--quiet"],
                         capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    data = np.genfromtxt(tmp_path / "case.csv", delimiter=",", names=True, deletechars="")
    m = cosim_metrics(data)
    row = load_results(out)
    for name in METRIC_NAMES:
        assert m[name] == pytest.approx(row[name][case], rel=1e-12), name
    bad = subprocess.run([sys.executable, "-m", "racfmu.cli", *args[1:3], "--set",
                          "plant.Lambda", "--out", str(tmp_path / "x.csv")],
                         capture_output=True, text=True, timeout=300)
    assert bad.returncode == 2 and "expected component.variable=VALUE" in bad.stderr
