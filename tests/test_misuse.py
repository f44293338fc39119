"""Nothing lost, nothing silently wrong (campaigns, values, the plant under misuse).

Each test is a misuse a user or a hostile file was seen to try, tried through the real CLI
(one readable line, exit 2) or the real engines. Independent checks: the actuator lag
against its closed form u (1 - e^(-t / tau)); the campaign's rows against the number of
cases it was asked for; the lock against a second real process; the driver's memory read
from /proc.
"""

from __future__ import annotations

import io
import json
import math
import os
import signal
import socket
import subprocess
import sys
import threading
import time
import zipfile
from pathlib import Path

import numpy as np
import pytest
from racfmu.campaign import CampaignError, load_results, read_spec, run_campaign
from racfmu.cosim import CosimError, Session
from racfmu.cosim.cloop import CSession
from racfmu.runtime import plant

SPEC = """
samples = {samples}
seed = 3
stop_time = {stop}
step_size = 0.001
[dispersions]
"plant.Lambda" = {{uniform = [0.5, 1.0]}}
"controller.mode" = {{discrete = [1, 2]}}
"""


def _cli(*args: str, timeout: float = 600, env: dict | None = None
         ) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "racfmu.cli", *args], capture_output=True,
                          text=True, timeout=timeout, env=env)


def _one_line_exit_2(res: subprocess.CompletedProcess, *words: str) -> None:
    lines = [ln for ln in res.stderr.splitlines() if ln.strip()]
    assert res.returncode == 2, (res.returncode, res.stderr[-3000:])
    assert len(lines) == 1 and ": error: " in lines[0], lines
    for w in words:
        assert w in lines[0], lines[0]


def _write(tmp: Path, text: str, name: str = "spec.toml") -> Path:
    p = tmp / name
    p.write_text(text)
    return p


# ------------------------------------------------------------------ 1. one campaign per folder
def test_a_second_campaign_in_the_folder_is_refused_and_no_row_is_lost(tmp_path, built):
    """Campaign A runs; a --resume and a plain campaign into the same folder are refused at
    once naming A's pid; A ends with exactly one row per case (the race lost 97 of 300)."""
    spec = _write(tmp_path, SPEC.format(samples=300, stop=20.0))
    out = tmp_path / "o"
    a = subprocess.Popen([sys.executable, "-m", "racfmu.cli", "campaign", str(spec), "--out",
                          str(out), "--build-dir", str(built), "--workers", "1", "--quiet"],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        for _ in range(600):
            if (out / "cases.jsonl").is_file() and (out / "cases.jsonl").stat().st_size:
                break
            time.sleep(0.1)
        assert a.poll() is None, a.communicate()
        for extra in (["--resume"], []):
            res = _cli("campaign", str(spec), "--out", str(out), "--build-dir", str(built),
                       "--quiet", *extra)
            _one_line_exit_2(res, "a campaign is running there", f"pid {a.pid}")
        stdout, stderr = a.communicate(timeout=600)
    finally:
        if a.poll() is None:
            a.kill()
    assert a.returncode == 0, stderr
    table = load_results(out)
    assert sorted(table["case"]) == list(range(300))
    lines = (out / "cases.jsonl").read_text().splitlines()
    assert len(lines) == 300
    # the folder is free again: a resume finds nothing to do and exits 0
    res = _cli("campaign", str(spec), "--out", str(out), "--build-dir", str(built), "--quiet",
               "--resume")
    assert res.returncode == 0 and "0 cases run (300 done before)" in res.stdout, res.stderr


# ------------------------------------------------------------------ 2. resume validates
@pytest.fixture(scope="module")
def small(tmp_path_factory, native):
    """A finished 6-case campaign (native engine) to damage copies of."""
    tmp = tmp_path_factory.mktemp("small")
    spec = read_spec(_write(tmp, SPEC.format(samples=6, stop=1.0)))
    run_campaign(spec, tmp / "out", ssp=native / "ClosedLoop.ssp",
                 loop=native / "racloop.so", workers=1, progress=False)
    return spec, tmp / "out"


def _copy(src: Path, dest: Path, lines: list[bytes]) -> Path:
    dest.mkdir()
    for f in ("campaign.json", "spec.toml"):
        (dest / f).write_bytes((src / f).read_bytes())
    (dest / "cases.jsonl").write_bytes(b"".join(lines))
    return dest


def _lines(out: Path) -> list[bytes]:
    return (out / "cases.jsonl").read_bytes().splitlines(keepends=True)


def _edit(line: bytes, **changes) -> bytes:
    row = json.loads(line)
    row.update(changes)
    return (json.dumps(row) + "\n").encode()


@pytest.mark.parametrize("damage, message", [
    (lambda ls: ls + [_edit(ls[0], case=999)], "case: expected an integer in [0, 5], got 999"),
    (lambda ls: ls + [_edit(ls[0], case=-3)], "got -3"),
    (lambda ls: ls + [_edit(ls[0], case="x")], "got 'x'"),
    (lambda ls: ls + [b"[1, 2]\n"], "expected a JSON object, got list"),
    (lambda ls: ls + [b'{"status": "ok"}\n'], "expected the key 'case'"),
    (lambda ls: ls + [b"\xff\xfe{}\n"], "not UTF-8"),
    (lambda ls: ls + [b"{not json\n"], "not JSON"),
    (lambda ls: ls + [_edit(ls[0], theta_series="AAAA")], "theta_series: expected 3 points"),
    (lambda ls: ls + [_edit(ls[0], u_series="AAAAAAAAAAA=")], "u_series: expected 3 points (base64 "
                                                          "float32), got 2"),
    (lambda ls: ls + [_edit(ls[0], status="fine")], "status: expected one of"),
    (lambda ls: ls + [_edit(ls[0], rms_e=0.5)], "case 0 again, with other results"),
    (lambda ls: ls + [_edit(ls[1], case=0)], "params: expected case 0's parameters"),
])
def test_resume_refuses_damaged_results_naming_the_line(small, tmp_path, native, damage,
                                                        message):
    spec, out = small
    part = _copy(out, tmp_path / "p", damage(_lines(out)[:3]))
    with pytest.raises(CampaignError) as exc:
        run_campaign(spec, part, ssp=native / "ClosedLoop.ssp", loop=native / "racloop.so",
                     workers=1, resume=True, progress=False)
    assert message in str(exc.value) and "cases.jsonl line 4" in str(exc.value), exc.value


def test_resume_keeps_the_first_row_cuts_a_killed_line_and_takes_a_same_duplicate(
        small, tmp_path, native):
    """A duplicate that agrees (but for the timings) is taken once; a last line cut by a
    kill is cut off and its case runs again; the table is that of the whole campaign."""
    spec, out = small
    ls = _lines(out)
    dup = _edit(ls[1], wall_time=99.0, worker="elsewhere:1")
    part = _copy(out, tmp_path / "p", ls[:3] + [dup, ls[3][:50]])
    res = run_campaign(spec, part, ssp=native / "ClosedLoop.ssp", loop=native / "racloop.so",
                       workers=1, resume=True, progress=False)
    assert (res.done_before, res.ran) == (3, 3)
    a, b = load_results(part), load_results(out)
    for k in ("case", "rms_e", "max_u", "plant.Lambda", "controller.mode"):
        assert list(a[k]) == list(b[k]), k
    assert a["controller.mode"].dtype.kind == "i"  # the value that ran: 2, not 2.0


def test_resume_with_another_engine_or_ssp_is_refused(small, tmp_path, native, built):
    """The identity covers the master, the SSP's bytes (its FMUs and parameter sets) and the
    C loop: each change is refused, naming what changed."""
    spec, out = small
    ls = _lines(out)
    part = _copy(out, tmp_path / "p", ls[:3])
    with pytest.raises(CampaignError, match=r"the master \(--engine\) changed \(C loop there, "
                       r"Python now\)"):
        run_campaign(spec, part, ssp=native / "ClosedLoop.ssp", loop=None, resume=True,
                     progress=False)
    with pytest.raises(CampaignError, match="the FMUs' GUIDs changed"):
        run_campaign(spec, part, ssp=built / "ClosedLoop.ssp", loop=native / "racloop.so",
                     resume=True, progress=False)
    other = tmp_path / "other.ssp"  # the same FMUs, one parameter set edited
    with zipfile.ZipFile(native / "ClosedLoop.ssp") as z, zipfile.ZipFile(other, "w") as w:
        for info in z.infolist():
            data = z.read(info)
            if info.filename.endswith("lambda0.8-rho1.plant.ssv"):
                data = data.replace(b"</ssv:Parameters>", b"</ssv:Parameters>\n<!-- -->")
            w.writestr(info, data)
    with pytest.raises(CampaignError, match="the SSP's content"):
        run_campaign(spec, part, ssp=other, loop=native / "racloop.so", resume=True,
                     progress=False)


# ------------------------------------------------------------------ 3. values are what they say
@pytest.mark.parametrize("comp, name, value, message", [
    ("controller", "mode", 2.7, "controller.mode: Integer parameter: expected an integer in "
                                "[0, 4], got 2.7"),
    ("controller", "mode", 2**32 + 1, "expected an integer in [0, 4], got 4294967297"),
    ("plant", "noise_seed", 2**32 + 5, "plant.noise_seed: Integer parameter: expected an "
                                       "integer in [0, 2147483647], got 4294967301"),
    ("command", "signal", 3.9, "command.signal: Integer parameter"),
    ("controller", "projection", 0.5, "controller.projection: Boolean parameter: expected "
                                      "true or false (1 or 0), got 0.5"),
    ("controller", "P_auto", 2, "got 2"),
    ("controller", "u", 1.0, "controller.u: is an output, not a parameter"),
])
def test_both_engines_refuse_a_value_its_variable_cannot_take(native, built, comp, name,
                                                              value, message):
    """The same one-line refusal from the Python master over the pythonfmu FMUs and from the
    C loop over the native FMUs (before: 2.7 ran as 2, 2^32 + 5 as 5 in one engine and as
    -2147483648 in the other)."""
    got = []
    for session in (Session(built / "ClosedLoop.ssp"),
                    CSession(native / "ClosedLoop.ssp", native / "racloop.so")):
        with session, pytest.raises(CosimError) as exc:
            session.run(stop_time=0.01, overrides={comp: {name: value}})
        got.append(str(exc.value))
    assert got[0] == got[1] and message in got[0], got


def test_values_that_are_exact_run(native):
    """2.0 for an Integer and 1 for a Boolean are the values 2 and true: they run."""
    with CSession(native / "ClosedLoop.ssp", native / "racloop.so") as s:
        a = s.run(stop_time=0.05, overrides={"controller": {"mode": 2.0, "P_auto": 1}})
        b = s.run(stop_time=0.05, overrides={"controller": {"mode": 2, "P_auto": True}})
    assert np.array_equal(a.data["controller.u"], b.data["controller.u"])


@pytest.mark.parametrize("line, words", [
    ('"controller.mode" = 2.7', ["[fixed] controller.mode", "got 2.7"]),
    ('"plant.noise_seed" = 4294967301', ["[fixed] plant.noise_seed", "got 4294967301"]),
    ('"controller.P_auto" = 2', ["[fixed] controller.P_auto", "Boolean"]),
    ('"plant.d_scale" = nan', ["[fixed] 'plant.d_scale'", "got nan"]),
    ('"plant.d_scale" = inf', ["[fixed] plant.d_scale", "expected a finite number, got inf"]),
])
def test_campaign_refuses_a_fixed_value_at_once(tmp_path, built, line, words):
    text = SPEC.format(samples=4, stop=1.0).replace('"controller.mode" = {discrete = [1, 2]}',
                                                    "")
    spec = _write(tmp_path, text.replace("[dispersions]", f"[fixed]\n{line}\n[dispersions]"))
    t0 = time.perf_counter()
    res = _cli("campaign", str(spec), "--out", str(tmp_path / "o"), "--build-dir", str(built),
               "--quiet")
    _one_line_exit_2(res, *words)
    assert not (tmp_path / "o").exists()  # a run that never started leaves no folder
    # (no cluster was started: typically 2 s; the bound tells a refusal from a campaign
    # that ran, on a machine however busy)
    assert time.perf_counter() - t0 < 120


def test_campaign_refuses_a_discrete_value_that_is_not_integral(tmp_path, built):
    spec = _write(tmp_path, SPEC.format(samples=4, stop=1.0).replace("[1, 2]", "[1.5, 2.5]"))
    res = _cli("campaign", str(spec), "--out", str(tmp_path / "o"), "--build-dir", str(built),
               "--quiet")
    _one_line_exit_2(res, "[dispersions] controller.mode", "got 1.5")


def test_simulate_set_refuses_like_the_engines(tmp_path, built):
    res = _cli("simulate", str(built / "ClosedLoop.ssp"), "--stop-time", "0.01", "--set",
               "controller.mode=2.7", "--out", str(tmp_path / "x.csv"), "--quiet")
    _one_line_exit_2(res, "controller.mode: Integer parameter: expected an integer in [0, 4], "
                     "got 2.7")
    assert not (tmp_path / "x.csv").exists()


# ------------------------------------------------------------------ 4. the actuator lag
@pytest.mark.parametrize("h", [1e-3, 10e-3, 20e-3])
@pytest.mark.parametrize("tau", [1e-9, 1e-6, 1e-4, 3.5e-4, 2e-3, 0.05])
def test_actuator_lag_is_exact_at_any_step(model, tau, h):
    """The lag delta' = (u - delta) / tau with u held, stepped at h = 1, 10, 20 ms, equals
    its closed form u (1 - e^(-t / tau)) at every point (RK4 of it diverged for
    h / tau > 2.78: every tau_act <= 3.5e-4 at 1 ms)."""
    cfg = plant.plant_from_model(model.plant, tau_act=tau, d_scale=0.0)
    x = plant.initial_state(cfg, (0.0, 0.0, 0.0))
    u = 0.01
    for k in range(1, 51):
        x = plant.step(cfg, (k - 1) * h, x, u, h)
        assert x[3] == pytest.approx(u * -math.expm1(-k * h / tau), rel=1e-12, abs=1e-18)
    assert all(abs(v) < 1.0 for v in x)


@pytest.mark.parametrize("engine", ["native", "python"])
def test_a_fast_actuator_is_not_a_diverged_loop(native, built, engine):
    """tau_act = 1e-6 s at 1 ms: the closed loop runs to the end (before: diverged at
    0.002-0.174 s) and is within 1e-5 rad of the loop without actuator."""
    session = CSession(native / "ClosedLoop.ssp", native / "racloop.so") \
        if engine == "native" else Session(built / "ClosedLoop.ssp")
    with session:
        fast = session.run(stop_time=2.0, overrides={"plant": {"tau_act": 1e-6}})
        none = session.run(stop_time=2.0)
    assert fast.diverged_at is None
    assert np.max(np.abs(fast.data["plant.theta"] - none.data["plant.theta"])) < 1e-5


# ------------------------------------------------------------------ 5. bounded by design
def _rss_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    return math.nan


def test_a_million_samples_start_at_once_in_bounded_memory(tmp_path, built):
    """samples = 10^6: the first rows soon (within a minute here) and the driver under
    500 MB (before: no case after 3 min, 756 MB); SIGINT then stops it within 10 s and the
    table has what finished."""
    spec = _write(tmp_path, SPEC.format(samples=10**6, stop=0.1))
    out = tmp_path / "o"
    p = subprocess.Popen([sys.executable, "-m", "racfmu.cli", "campaign", str(spec), "--out",
                          str(out), "--build-dir", str(built), "--workers", "2", "--quiet"],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        t0, rss = time.perf_counter(), []
        while time.perf_counter() - t0 < 300:
            rss.append(_rss_mb(p.pid))
            f = out / "cases.jsonl"
            if f.is_file() and len(f.read_bytes().splitlines()) >= 20:
                break
            time.sleep(0.5)
        first = time.perf_counter() - t0
        for _ in range(10):  # a few seconds more of running: the memory stays flat
            rss.append(_rss_mb(p.pid))
            time.sleep(0.5)
        assert first < 300, "no results within 5 minutes"
        assert max(rss) < 500, max(rss)
    finally:
        t_sig = time.perf_counter()
        p.send_signal(signal.SIGINT)
        try:
            _, err = p.communicate(timeout=120)
        except subprocess.TimeoutExpired:
            p.kill()
            err = ""
        took = time.perf_counter() - t_sig
    assert p.returncode == 130, err
    assert took < 10, f"stopped {took:.1f} s after SIGINT (expected within 10 s)"
    assert "interrupted" in err and "--resume" in err and "Traceback" not in err, err
    assert len(load_results(out)["case"]) >= 20


@pytest.mark.parametrize("args, words", [
    (["--workers", "100000"], ["--workers: expected 1 to", "got 100000"]),
    (["--scheduler", "not an address"], ["--scheduler: expected an address tcp://HOST:PORT"]),
    (["--scheduler", "tcp://127.0.0.1:9"], ["no dask scheduler there"]),
])
def test_workers_and_scheduler_misuse(tmp_path, built, args, words):
    spec = _write(tmp_path, SPEC.format(samples=4, stop=1.0))
    t0 = time.perf_counter()
    res = _cli("campaign", str(spec), "--out", str(tmp_path / "o"), "--build-dir", str(built),
               "--quiet", *args)
    _one_line_exit_2(res, *words)
    assert time.perf_counter() - t0 < 120  # (typically 3 s: a refusal, not a hang)


@pytest.mark.parametrize("reply", [b"HTTP/1.1 400 Bad Request\r\nContent-Length: 0\r\n\r\n"
                                   + b"x" * 64, None])
def test_a_port_that_is_not_dask_is_refused_within_the_timeout(tmp_path, built, reply):
    """A server that answers something else (HTTP) or nothing: one line within 10 s plus the
    start-up (before: past 60 s, or 'Unable to allocate 3.07 EiB')."""
    srv = socket.socket()
    srv.bind(("127.0.0.1", 0))
    srv.listen(8)
    srv.settimeout(1.0)
    stop = threading.Event()
    held = []

    def serve() -> None:
        while not stop.is_set():
            try:
                conn, _ = srv.accept()
            except OSError:
                continue
            held.append(conn)
            if reply is not None:
                try:
                    conn.sendall(reply)
                except OSError:
                    pass

    th = threading.Thread(target=serve, daemon=True)
    th.start()
    try:
        spec = _write(tmp_path, SPEC.format(samples=4, stop=1.0))
        t0 = time.perf_counter()
        res = _cli("campaign", str(spec), "--out", str(tmp_path / "o"), "--build-dir",
                   str(built), "--quiet", "--scheduler",
                   f"tcp://127.0.0.1:{srv.getsockname()[1]}", timeout=120)
        took = time.perf_counter() - t0
    finally:
        stop.set()
        th.join(5)
        for c in held:
            c.close()
        srv.close()
    _one_line_exit_2(res, "no dask scheduler there")
    assert took < 120, took  # (typically 12 s: the 10 s timeout, not a hang)
    assert not (tmp_path / "o").exists()


def test_every_worker_removes_its_temporary_folders(tmp_path, built):
    """A campaign's workers (and its driver) leave nothing in the temporary folder."""
    tmp = tmp_path / "tmp"
    tmp.mkdir()
    spec = _write(tmp_path, SPEC.format(samples=4, stop=1.0))
    for engine in ("native", "python"):
        res = _cli("campaign", str(spec), "--out", str(tmp_path / engine), "--build-dir",
                   str(built), "--quiet", "--workers", "2", "--engine", engine,
                   env=dict(os.environ, TMPDIR=str(tmp)))
        assert res.returncode == 0, res.stderr
        left = [p.name for p in tmp.iterdir() if p.name.startswith("racfmu")]
        assert left == [], left


# ------------------------------------------------------------------ 6. one line, exit 2
def _bomb_ssp(src: Path, dest: Path) -> Path:
    """The SSP with one parameter set that inflates to 70 MB (a few hundred KB packed)."""
    with zipfile.ZipFile(src) as z, zipfile.ZipFile(dest, "w", zipfile.ZIP_DEFLATED) as w:
        for info in z.infolist():
            data = z.read(info)
            if info.filename.endswith("lambda0.8-rho1.plant.ssv"):
                data = data + b" " * (70 << 20)
            w.writestr(info.filename, data)
    return dest


def _absolute_member_ssp(src: Path, dest: Path) -> Path:
    """The SSP whose plant FMU has a member with an absolute name."""
    with zipfile.ZipFile(src) as z, zipfile.ZipFile(dest, "w") as w:
        for info in z.infolist():
            data = z.read(info)
            if info.filename.endswith("AircraftShortPeriod.fmu"):
                buf = io.BytesIO()
                with zipfile.ZipFile(io.BytesIO(data)) as f, zipfile.ZipFile(buf, "w") as g:
                    for i in f.infolist():
                        g.writestr(i, f.read(i))
                    g.writestr(zipfile.ZipInfo("/tmp/racfmu_absolute.txt"), b"x")
                data = buf.getvalue()
            w.writestr(info, data)
    return dest


def test_simulate_refuses_oversized_and_escaping_members(tmp_path, built):
    import resource

    before = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
    bomb = _bomb_ssp(built / "ClosedLoop.ssp", tmp_path / "bomb.ssp")
    res = _cli("simulate", str(bomb), "--scenario", "lambda0.8-rho1", "--stop-time", "0.01",
               "--out", str(tmp_path / "x.csv"), "--quiet")
    _one_line_exit_2(res, "lambda0.8-rho1.plant.ssv", "expected at most 67108864")
    peak = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
    assert max(peak, before) < 1_000_000  # KB: the 70 MB never reached the memory whole
    evil = _absolute_member_ssp(built / "ClosedLoop.ssp", tmp_path / "evil.ssp")
    res = _cli("simulate", str(evil), "--stop-time", "0.01", "--out", str(tmp_path / "x.csv"),
               "--quiet")
    _one_line_exit_2(res, "expected a relative path inside the FMU", "/tmp/racfmu_absolute")
    assert not Path("/tmp/racfmu_absolute.txt").exists()
    res = _cli("simulate", str(built / "ClosedLoop.ssp"), "--stop-time", "1e5", "--out",
               str(tmp_path / "x.csv"), "--quiet")
    _one_line_exit_2(res, "stop time / step size = 100000000 steps", "GiB")


def test_campaign_refuses_an_escaping_fmu_at_once(tmp_path, built):
    """An FMU in the SSP with an absolute member name: refused before the cluster starts
    (not a campaign of failed cases)."""
    evil = _absolute_member_ssp(built / "native" / "ClosedLoop.ssp", tmp_path / "evil.ssp")
    (tmp_path / "b" / "native").mkdir(parents=True)
    (tmp_path / "b" / "native" / "ClosedLoop.ssp").write_bytes(evil.read_bytes())
    (tmp_path / "b" / "native" / "racloop.so").write_bytes(
        (built / "native" / "racloop.so").read_bytes())
    spec = _write(tmp_path, SPEC.format(samples=4, stop=1.0))
    res = _cli("campaign", str(spec), "--out", str(tmp_path / "o"), "--build-dir",
               str(tmp_path / "b"), "--quiet")
    _one_line_exit_2(res, "expected a relative path inside the FMU")


@pytest.mark.parametrize("under", ["", "sub"])
def test_out_that_is_a_file(tmp_path, built, under):
    spec = _write(tmp_path, SPEC.format(samples=4, stop=1.0))
    (tmp_path / "f").write_text("x")
    res = _cli("campaign", str(spec), "--out", str(tmp_path / "f" / under), "--build-dir",
               str(built), "--quiet")
    _one_line_exit_2(res, f"{tmp_path / 'f'} is a file: expected a folder")


@pytest.mark.parametrize("text, words", [
    (None, ["not a text file"]),
    (SPEC.format(samples=4, stop=1.0).replace("step_size = 0.001", "step_size = 0.0007"),
     ["expected a divisor of the stop time"]),
    (SPEC.format(samples=4, stop=1.0).replace("step_size = 0.001", "step_size = 2.0"),
     ["step_size: expected at most stop_time = 1.0 s, got 2.0 s"]),
    (SPEC.format(samples=4, stop=1e11), ["stop_time = 100000000000.0 s"]),
    (SPEC.format(samples=4, stop=1e5), ["stop_time = 100000.0 s", "would need", "GiB"]),
    ('scenario = "lambda9"\n' + SPEC.format(samples=4, stop=1.0),
     ["scenario: expected one of", "got 'lambda9'"]),
    # the plant's transport delay against the spec's step, before any case runs
    (SPEC.format(samples=4, stop=1.0) + '[fixed]\n"plant.u_delay" = 0.0055\n',
     ["[fixed] plant.u_delay: u_delay: expected a whole number of communication steps of "
      "0.001 s", "got 0.0055 s (5.5 steps)"]),
    (SPEC.format(samples=4, stop=1.0) + '"plant.u_delay" = {uniform = [0.0, 0.01]}\n',
     ["[dispersions] plant.u_delay: a transport delay is a whole number of steps of 0.001 s:",
      "got uniform"]),
    (SPEC.format(samples=4, stop=1.0) + '"plant.u_delay" = {discrete = [0.003, 0.0045]}\n',
     ["[dispersions] plant.u_delay:", "got 0.0045 s (4.5 steps)"]),
])
def test_spec_misuse_is_refused_at_once(tmp_path, built, text, words):
    p = tmp_path / "spec.toml"
    if text is None:
        p.write_bytes(bytes(range(256)) * 4)
    else:
        p.write_text(text)
    res = _cli("campaign", str(p), "--out", str(tmp_path / "o"), "--build-dir", str(built),
               "--quiet")
    _one_line_exit_2(res, *words)
    assert not (tmp_path / "o").exists()


def test_a_damaged_results_file_on_resume_is_one_line(small, tmp_path, built):
    spec, out = small
    part = _copy(out, tmp_path / "p", _lines(out)[:2] + [b"\xff\n"])
    res = _cli("campaign", str(out / "spec.toml"), "--out", str(part), "--build-dir",
               str(built), "--quiet", "--resume")
    _one_line_exit_2(res, "cases.jsonl line 3: not UTF-8")


@pytest.mark.parametrize("command, args, words", [
    ("reproduce", ["--out", "{file}"], ["--out {file}:", "is a file: expected a folder"]),
    ("reproduce", ["--out", "/proc/racfmu"], ["--out /proc/racfmu: cannot make that folder"]),
    ("reproduce", ["--workers", "0"], ["--workers: expected 1 to"]),
    ("reproduce", ["--scheduler", "junk"], ["--scheduler: expected an address"]),
    ("reproduce", ["--stop-time", "0.0005"],
     ["--stop-time: expected at least the SSP's communication step, 0.001 s, got 0.0005 s"]),
    ("margins", ["--modes", ""], ["--modes: expected one or more of", "got ''"]),
    ("margins", ["--modes", "mrac,fast"], ["--modes: expected one or more of", "got fast"]),
    ("margins", ["--out", "{file}"], ["--out {file}:", "is a file: expected a folder"]),
    ("margins", ["--out", "/proc/racfmu"], ["--out /proc/racfmu: cannot make that folder"]),
])
def test_bad_flags_are_refused_before_any_work(tmp_path, built, command, args, words):
    """A bad --out, --workers, --scheduler, --stop-time or --modes is one line and exit 2
    before the design runs: the model folder given does not exist, so any work first
    would end in another message (about the model) instead."""
    file = tmp_path / "a-file"
    file.write_text("x")
    args = [a.format(file=file) for a in args]
    ssp = [str(built / "native" / "ClosedLoop.ssp")] if command == "reproduce" else \
        ["--ssp", str(built / "native" / "ClosedLoop.ssp")]
    out = [] if "--out" in args else ["--out", str(tmp_path / "o")]
    res = _cli(command, *ssp, "--model-dir", str(tmp_path / "no-model"), *out, *args)
    _one_line_exit_2(res, *[w.format(file=file) for w in words])
    assert not (tmp_path / "o").exists() or not any((tmp_path / "o").iterdir())


def test_a_full_disk_ends_in_one_line_and_the_resume_finishes(tmp_path, built):
    """ENOSPC while the rows and the table are written (a 200 KiB tmpfs, mounted in a user
    and mount namespace of its own): exit 2 and one line with the cases kept and --resume;
    every kept row is whole, and the resume on a disk with room finishes the campaign."""
    spec = _write(tmp_path, SPEC.format(samples=400, stop=5.0))
    full, real = tmp_path / "full", tmp_path / "real"
    full.mkdir()
    real.mkdir()
    racfmu = [sys.executable, "-m", "racfmu.cli"]
    script = (f"mount -t tmpfs -o size=200k tmpfs {full} && "
              f"{' '.join(racfmu)} campaign {spec} --out {full / 'o'} --build-dir {built} "
              f"--quiet --workers 2; echo \"rc=$?\" >&2; cp -a {full / 'o'}/. {real}/")
    res = subprocess.run(["unshare", "--user", "--map-root-user", "--mount", "sh", "-c",
                          script], capture_output=True, text=True, timeout=600)
    lines = [ln for ln in res.stderr.splitlines() if ln.strip()]
    assert lines[-1] == "rc=2", res.stderr[-3000:]
    (line,) = lines[:-1]
    rows = (real / "cases.jsonl").read_bytes().split(b"\n")
    whole = [json.loads(r) for r in rows[:-1]]
    assert "No space left on device" in line and f"{len(whole)} cases kept" in line \
        and "--resume" in line, line
    assert 0 < len(whole) < 400
    res = _cli("campaign", str(spec), "--out", str(real), "--build-dir", str(built),
               "--quiet", "--workers", "2", "--resume")
    assert res.returncode == 0, res.stderr
    assert f"({len(whole)} done before)" in res.stdout and "400 ok" in res.stdout


def test_a_read_only_file_system_is_one_line_and_loses_nothing(tmp_path, small, built):
    """EROFS: a results folder with a half campaign on a file system mounted read-only (a
    tmpfs remounted ro in a user and mount namespace of its own). ``campaign --resume``
    there, a new campaign, ``reproduce --out`` and ``margins --out`` under it: each is one
    line and exit 2 naming the read-only file system, before any work (no cluster starts,
    no design runs: the model folder given does not exist), and the rows are all still
    there, byte for byte."""
    spec, out = small
    part = _copy(out, tmp_path / "p", _lines(out)[:3])
    ro = tmp_path / "ro"
    ro.mkdir()
    racfmu = f"{sys.executable} -m racfmu.cli"
    nat = built / "native" / "ClosedLoop.ssp"
    no_model = tmp_path / "no-model"
    runs = [f"campaign {out / 'spec.toml'} --out {ro / 'p'} --build-dir {built} --quiet "
            "--resume",
            f"campaign {out / 'spec.toml'} --out {ro / 'new'} --build-dir {built} --quiet",
            f"reproduce {nat} --model-dir {no_model} --out {ro / 'report'}",
            f"margins --ssp {nat} --model-dir {no_model} --out {ro / 'margins'}"]
    script = " && ".join([f"mount -t tmpfs tmpfs {ro}", f"cp -a {part} {ro}/p",
                          f"mount -o remount,ro {ro}"])
    script += "".join(f"; {racfmu} {r}; echo \"rc=$?\" >&2; echo @@ >&2" for r in runs)
    script += f"; cp {ro}/p/cases.jsonl {tmp_path}/kept.jsonl"
    res = subprocess.run(["unshare", "--user", "--map-root-user", "--mount", "sh", "-c",
                          script], capture_output=True, text=True, timeout=600)
    said = [[ln for ln in part.splitlines() if ln.strip()]
            for part in res.stderr.split("@@")[:-1]]
    assert len(said) == len(runs), res.stderr[-3000:]
    for run, lines in zip(runs, said, strict=True):
        assert lines[-1] == "rc=2" and len(lines) == 2, (run, lines)
        assert "Read-only file system" in lines[0] and ": error: " in lines[0], (run, lines)
    assert (tmp_path / "kept.jsonl").read_bytes() == b"".join(_lines(out)[:3])


def test_workers_that_die_on_a_run_end_the_batch_in_one_error():
    """A run that kills every worker it is given (os._exit in the worker): once dask's
    retries are spent (allowed-failures 1 here, 3 by default) the batch ends in ClusterLost
    naming the run and how many ended before it, which the CLI says in one line (as for a
    lost scheduler)."""
    import dask
    from racfmu.cosim.batch import batch_client, run_batch
    from racfmu.errors import ClusterLost

    got: list = []
    with dask.config.set({"distributed.scheduler.allowed-failures": 1}), \
            batch_client(1, None) as client:
        with pytest.raises(ClusterLost, match=r"^the dask workers died running job-0 "
                           r"\(dask's retries spent\) after 0 runs$"):
            run_batch(client, os._exit, [("job-0", (3,))], got.append)
    assert got == []


def test_a_lost_scheduler_ends_in_one_line_with_the_cases_kept(tmp_path, built):
    """kill -9 of the dask scheduler in the middle of a campaign on it: exit 2 and one line
    naming the loss, the cases kept (every one a whole row) and --resume; no traceback."""
    dask = Path(sys.executable).parent / "dask"
    port = "8797"
    sched = subprocess.Popen([str(dask), "scheduler", "--port", port, "--no-dashboard"],
                             stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    worker = None
    try:
        address = f"tcp://127.0.0.1:{port}"
        for _ in range(100):
            try:
                socket.create_connection(("127.0.0.1", int(port)), timeout=1).close()
                break
            except OSError:
                time.sleep(0.2)
        worker = subprocess.Popen([str(dask), "worker", address, "--nworkers", "1",
                                   "--nthreads", "1", "--no-dashboard"],
                                  stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        spec = _write(tmp_path, SPEC.format(samples=3000, stop=30.0))
        out = tmp_path / "o"
        # (dask's client tries to reconnect for its connect timeout, 30 s, before it gives
        # up: 3 s here, so that the test does not wait for it)
        env = {**os.environ, "DASK_DISTRIBUTED__COMM__TIMEOUTS__CONNECT": "3s"}
        camp = subprocess.Popen([sys.executable, "-m", "racfmu.cli", "campaign", str(spec),
                                 "--scheduler", address, "--out", str(out), "--build-dir",
                                 str(built), "--quiet"], stdout=subprocess.PIPE,
                                stderr=subprocess.PIPE, text=True, env=env)
        rows = out / "cases.jsonl"
        for _ in range(1200):
            if rows.is_file() and rows.read_bytes().count(b"\n") >= 20:
                break
            time.sleep(0.1)
        sched.kill()
        _, err = camp.communicate(timeout=300)
    finally:
        for p in (sched, worker):
            if p is not None and p.poll() is None:
                p.kill()
    lines = [ln for ln in err.splitlines() if ln.strip()]
    kept = [json.loads(r) for r in rows.read_bytes().split(b"\n")[:-1]]
    assert camp.returncode == 2 and len(lines) == 1, err[-3000:]
    assert "lost the dask scheduler" in lines[0] and f"{len(kept)} cases kept" in lines[0] \
        and "--resume" in lines[0], lines[0]
    assert 20 <= len(kept) < 3000


def test_delays_on_the_steps_grid_are_taken(tmp_path, built):
    """The other side of the spec's delay check: no delay, and whole numbers of steps (to
    round-off: 0.005 + 1e-13 s is 5 steps of 1 ms) pass it."""
    from racfmu.campaign.spec import check_spec

    spec = read_spec(_write(tmp_path, SPEC.format(samples=4, stop=1.0)
                            + '"plant.u_delay" = {discrete = [0.0, 0.003, 0.0050000000001]}\n'))
    assert check_spec(spec, built / "native" / "ClosedLoop.ssp")["plant.u_delay"] == "Real"


def test_simulate_says_the_step_limit_and_names_it_when_the_loop_diverges(tmp_path, built):
    """Robust MRAC at 12.5 ms, above its h_max (9.74 ms, the frozen loop's stability limit
    the design computes): the controller's warning reaches the terminal once, the run
    diverges (a result: exit 0) and its line names the step limit; the side JSON keeps the
    FMUs' warnings. At 1 ms no warning at all."""
    out = tmp_path / "o.csv"
    res = _cli("simulate", str(built / "ClosedLoop.ssp"), "--mode", "robust", "--step-size",
               "0.0125", "--stop-time", "10", "--out", str(out), "--quiet")
    assert res.returncode == 0, res.stderr
    lines = res.stderr.splitlines()
    said = [ln for ln in lines if "is above h_max" in ln]
    assert len(said) == 1 and said[0].startswith("racfmu simulate: warning: controller: "), lines
    assert any(ln.startswith("racfmu simulate: the closed loop diverged at t = ") and
               "above the controller's h_max" in ln for ln in lines), lines
    meta = json.loads(out.with_name("o.csv.json").read_text())
    assert meta["status"] == "diverged" and any("above h_max" in w for w in meta["warnings"])
    res = _cli("simulate", str(built / "ClosedLoop.ssp"), "--mode", "robust", "--stop-time",
               "1", "--out", str(out), "--quiet")
    assert res.returncode == 0 and "warning" not in res.stderr, res.stderr


def test_a_campaign_above_the_step_limit_says_so_once(tmp_path, built):
    """A campaign of robust MRAC at 12.5 ms (above its h_max): one line before the cases
    run names the limit, the diverged cases are results, and nothing else is printed (no
    numpy warning from the report of a campaign whose every case diverged, no dask warning
    when its default HTTP port 8787 is held by another program)."""
    spec = _write(tmp_path, "samples = 4\nseed = 3\nstop_time = 5.0\nstep_size = 0.0125\n"
                  '[fixed]\n"controller.mode" = 2\n')
    taken = socket.socket()  # (dask's default HTTP port held by someone else: still quiet)
    try:
        taken.bind(("", 8787))
        taken.listen()
    except OSError:
        pass  # (held already)
    try:
        res = _cli("campaign", str(spec), "--out", str(tmp_path / "o"), "--build-dir",
                   str(built), "--quiet", "--workers", "1")
    finally:
        taken.close()
    assert res.returncode == 0 and "4 diverged" in res.stdout, res.stderr
    lines = [ln for ln in res.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and "the step 0.0125 s is above the controller's h_max = " \
        "0.00974" in lines[0] and "of mode 2" in lines[0], lines
