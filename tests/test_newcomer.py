"""A newcomer's first hour, through the real CLI and the real Makefile.

Each test is something a newcomer met in that hour: the repository stands on its own (no file cites
../shared but the tests that read its test data), make says how long it took, Ctrl-C of a
campaign is one line, a diverging simulate says so, -v after the subcommand, the choices in
--help, default paths from any folder, numbers as a user writes them, one prefix per
message, and the campaign report's worst cases name their metric and quote their re-run.
"""

from __future__ import annotations

import json
import math
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
#: The console script a user runs (``python -m racfmu.cli`` interrupted inside an import
#: may end by SIGINT instead of exit 130: runpy's, not ours).
RACFMU = str(Path(sys.executable).parent / "racfmu")


def _cli(*args: str, cwd: Path | None = None, timeout: float = 600
         ) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "racfmu.cli", *args], capture_output=True,
                          text=True, timeout=timeout, cwd=cwd)


def test_no_project_file_cites_shared_but_tests_of_its_data():
    files = subprocess.run(["git", "ls-files"], cwd=ROOT, capture_output=True, text=True,
                           check=True).stdout.split()
    citing = [f for f in files if Path(ROOT, f).is_file()
              and "../shared" in Path(ROOT, f).read_text(errors="replace")]
    for f in citing:
        text = Path(ROOT, f).read_text()
        assert (f.startswith("tests/") or f == "README.md") and "test data" in text, f
    assert (ROOT / "docs" / "design.md").is_file()
    assert "docs/design.md" in (ROOT / "README.md").read_text()


def test_make_says_how_long_it_took():
    res = subprocess.run(["make", "lint"], cwd=ROOT, capture_output=True, text=True,
                         timeout=600)
    assert res.returncode == 0, res.stdout + res.stderr
    assert any(line.startswith("make lint: 0 min ") for line in res.stdout.splitlines()), \
        res.stdout


def _wait_for(what: str, cond, limit: float = 300.0) -> None:
    """Wait for an event (never for a fixed time: a busy machine is slower, not wrong)."""
    t0 = time.monotonic()
    while not cond():
        assert time.monotonic() - t0 < limit, f"waited {limit:.0f} s for {what}"
        time.sleep(0.05)


def _rows(out: Path) -> int:
    f = out / "cases.jsonl"
    return f.read_bytes().count(b"\n") if f.is_file() else 0


def _workers_started(pid: int) -> bool:
    """A worker process of the driver's local cluster exists (dask spawns them)."""
    import psutil

    try:
        kids = psutil.Process(pid).children(recursive=True)
        return any("multiprocessing" in " ".join(k.cmdline()) for k in kids)
    except psutil.Error:
        return False


def _main_started(pid: int) -> bool:
    """The command's main() runs: it catches SIGTERM (/proc's SigCgt), which it sets first
    thing, before it reads the spec or starts anything (a signal before that is Python's
    own start-up, not ours)."""
    try:
        status = Path(f"/proc/{pid}/status").read_text()
    except OSError:
        return False
    cgt = next(ln.split()[1] for ln in status.splitlines() if ln.startswith("SigCgt:"))
    return bool(int(cgt, 16) >> (signal.SIGTERM - 1) & 1)


def _signal_when(p: subprocess.Popen, events: list, sig: int, group: bool
                 ) -> tuple[list[str], float]:
    """Wait for each (name, event) in turn, send ``sig`` (to the process group, as a
    terminal's Ctrl-C, or to the process alone), and return the non-empty lines of stderr
    and the seconds from the signal to the exit, which must be 130."""
    try:
        for what, event in events:
            _wait_for(what, lambda ev=event: ev() or p.poll() is not None)
        assert p.poll() is None, "the command ended before the signal"
        t_sig = time.monotonic()
        if group:
            os.killpg(p.pid, sig)
        else:
            p.send_signal(sig)
        _, err = p.communicate(timeout=120)
        took = time.monotonic() - t_sig
    finally:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGKILL)
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert p.returncode == 130 and len(lines) == 1, err
    return lines, took


#: moment -> (the signal, to the process group as a terminal's Ctrl-C or to the driver
#: alone as a job scheduler, the event awaited before it, whether every case is kept)
MOMENTS = {
    "before anything starts": (signal.SIGINT, True,
                               lambda p, out, n: _main_started(p.pid), False),
    "while the cluster starts": (signal.SIGINT, True,
                                 lambda p, out, n: _workers_started(p.pid), False),
    "mid-run": (signal.SIGINT, True, lambda p, out, n: _rows(out) >= 5, False),
    "mid-run, SIGTERM to the driver": (signal.SIGTERM, False,
                                       lambda p, out, n: _rows(out) >= 5, False),
    "while the table and report are written": (signal.SIGINT, True,
                                               lambda p, out, n: _rows(out) >= n, True),
}


@pytest.mark.parametrize("moment", list(MOMENTS))
def test_ctrl_c_of_a_campaign_is_one_line(tmp_path, built, moment):
    """SIGINT to the whole process group, as a terminal's Ctrl-C, at every moment of a
    campaign (and SIGTERM, as a job scheduler sends it): exit 130 within 10 s, one line on
    stderr that says how many cases it kept and that --resume continues; no worker prints
    a traceback, and the rows kept are whole cases."""
    sig, group, event, all_kept = MOMENTS[moment]
    n = 60 if all_kept else 2000
    spec = tmp_path / "s.toml"
    spec.write_text(f'samples = {n}\nseed = 1\nstop_time = 2.0\nstep_size = 0.001\n'
                    '[dispersions]\n"plant.Lambda" = {uniform = [0.5, 1.0]}\n')
    out = tmp_path / "o"
    p = subprocess.Popen([RACFMU, "campaign", str(spec), "--out",
                          str(out), "--workers", "2", "--build-dir", str(built), "--quiet"],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                         start_new_session=True)
    lines, took = _signal_when(p, [(moment, lambda: event(p, out, n))], sig, group)
    assert "interrupted" in lines[0] and "--resume" in lines[0] and "cases kept" in lines[0]
    kept = _rows(out)
    assert f" {kept} cases kept" in lines[0]
    assert took < 10, f"exit {took:.1f} s after the signal"
    if all_kept:
        assert kept == n
    for line in (out / "cases.jsonl").read_text().splitlines() if kept else []:
        json.loads(line)  # (whole rows only)


def _commands(built: Path, tmp: Path) -> dict[str, list[str]]:
    ssp = str(built / "native" / "ClosedLoop.ssp")
    return {
        "reproduce": ["reproduce", ssp, "--out", str(tmp / "r"), "--quiet"],
        "margins": ["margins", "--ssp", ssp, "--out", str(tmp / "m")],
        "simulate": ["simulate", str(built / "ClosedLoop.ssp"), "--stop-time", "600",
                     "--out", str(tmp / "x.csv"), "--quiet"],
        "build": ["build", "--out-dir", str(tmp / "b"), "--quiet"],
        "check --battery": ["check", "--battery", str(built / "AircraftShortPeriod.fmu")],
    }


#: command -> whether its interrupted line names what it kept, by words
KEPT = {"reproduce": "runs kept in", "margins": "nothing was written",
        "simulate": "nothing was written", "build": "partly rebuilt",
        "check --battery": "nothing was written"}


@pytest.mark.parametrize("started", [False, True], ids=["as it starts", "mid-work"])
@pytest.mark.parametrize("command", list(KEPT))
def test_every_command_that_starts_work_honours_ctrl_c(tmp_path, built, command, started):
    """Ctrl-C to the process group of each command that starts work, as soon as its main()
    runs and once it is working (a child process up or its CPU time past a second): exit
    130 and one line that says what was kept, within 10 s, never a traceback."""
    import psutil

    p = subprocess.Popen([RACFMU, *_commands(built, tmp_path)[
        command]], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        start_new_session=True)
    proc = psutil.Process(p.pid)

    def working() -> bool:
        try:
            return bool(proc.children()) or sum(proc.cpu_times()[:2]) > 3.0
        except psutil.Error:
            return False

    events = [("main()", lambda: _main_started(p.pid))] + ([("work", working)] if started
                                                             else [])
    lines, took = _signal_when(p, events, signal.SIGINT, True)
    assert lines[0].startswith(f"racfmu {command.split()[0]}: interrupted: "), lines[0]
    assert KEPT[command] in lines[0] and took < 10, (lines[0], took)


def test_a_ctrl_c_a_library_drops_still_ends_the_command_as_interrupted(monkeypatch,
                                                                        capsys, tmp_path):
    """A Ctrl-C that arrives inside code that catches and drops KeyboardInterrupt (a bare
    ``except:`` in a library, an exception ignored in a finalizer): the command runs on,
    but main() remembers the signal and ends it as interrupted (exit 130, the one line),
    not with exit 0 as if no one had pressed Ctrl-C. A command with no signal is not."""
    from racfmu import cli

    def build_that_drops_it(args) -> int:
        try:
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(5)  # (the handler raises at once)
        except KeyboardInterrupt:  # noqa: S110 - what a careless library does
            pass
        return 0

    old = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        monkeypatch.setattr(cli, "cmd_build", build_that_drops_it)
        assert cli.main(["build", "--out-dir", str(tmp_path), "--quiet"]) == 130
        err = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
        assert len(err) == 1 and err[0].startswith("racfmu build: interrupted: "), err
        monkeypatch.setattr(cli, "cmd_build", lambda args: 0)
        assert cli.main(["build", "--out-dir", str(tmp_path), "--quiet"]) == 0
        assert capsys.readouterr().err == ""
    finally:
        for s, handler in old.items():
            signal.signal(s, handler)


def test_a_diverging_simulate_says_so(tmp_path, built):
    """Robust MRAC at a 20 ms step diverges: exit 0 (a result), one line on stderr, and the
    side file says diverged with the time."""
    out = tmp_path / "x.csv"
    res = _cli("simulate", str(built / "ClosedLoop.ssp"), "--stop-time", "20",
               "--step-size", "0.02", "--out", str(out), "--quiet")
    assert res.returncode == 0, res.stderr
    assert "the closed loop diverged at t = " in res.stderr
    meta = json.loads((tmp_path / "x.csv.json").read_text())
    assert meta["status"] == "diverged" and 0 < meta["diverged_at"] < 20
    res = _cli("simulate", str(built / "ClosedLoop.ssp"), "--stop-time", "0.5", "--out",
               str(out), "--quiet")
    assert res.returncode == 0 and res.stderr == ""
    assert json.loads((tmp_path / "x.csv.json").read_text())["status"] == "ok"


def test_verbose_after_the_subcommand(tmp_path, built):
    res = _cli("simulate", str(built / "ClosedLoop.ssp"), "--stop-time", "0.1", "--out",
               str(tmp_path / "x.csv"), "--quiet", "-v")
    assert res.returncode == 0 and "racfmu: wrote" in res.stderr, res.stderr


@pytest.mark.parametrize("command, words", [
    ("check", ["reuse", "references", "foreign-state", "leak", "me-derivatives",
               "directional"]),
    ("campaign", ["native", "python"]),
    ("simulate", ["baseline", "crm", "lambda0.8-rho1", "sat3deg-lambda0.8-rho1"]),
])
def test_every_choice_is_listed_in_help(command, words):
    res = _cli(command, "--help")
    text = " ".join(res.stdout.split())
    assert res.returncode == 0 and all(w in text for w in words), text


def test_default_paths_from_another_folder(tmp_path):
    """racfmu simulate with no SSP from a folder that has no build/: the checkout's
    build/ClosedLoop.ssp, the way racfmu design finds its model."""
    res = _cli("simulate", "--stop-time", "0.1", "--out", str(tmp_path / "x.csv"), "--quiet",
               cwd=tmp_path)
    assert res.returncode == 0, res.stderr
    assert (tmp_path / "x.csv").is_file()


def test_numbers_as_a_user_writes_them(built, tmp_path):
    """The native FMU's range message prints 1e-06 and 1e-07, not 9.9999999999999995e-07."""
    from ctypes import c_double, c_uint

    from fmpy import extract, read_model_description
    from fmpy.fmi2 import FMU2Slave
    from racfmu.battery.host import logging_callbacks

    fmu = built / "native" / "fmi2" / "AircraftShortPeriod.fmu"
    md = read_model_description(str(fmu))
    vr = next(v.valueReference for v in md.modelVariables if v.name == "max_step")
    log = []
    cb = logging_callbacks(lambda e, i, s, c, m: log.append(m.decode()))
    s = FMU2Slave(guid=md.guid, unzipDirectory=extract(str(fmu), str(tmp_path / "u")),
                  modelIdentifier=md.coSimulation.modelIdentifier, instanceName="p")
    s.instantiate(callbacks=cb)
    st = s.dll.fmi2SetReal(s.component, (c_uint * 1)(vr), 1, (c_double * 1)(1e-7))
    s.dll.fmi2FreeInstance(s.component)
    assert st == 3 and "expected a value in [1e-06, 1], got 1e-07" in log[-1], log


def test_one_prefix_per_message(built, tmp_path):
    res = _cli("simulate", str(built / "ClosedLoop.ssp"), "--stop-time", "0.1", "--set",
               "plant.Lambda=-1", "--out", str(tmp_path / "x.csv"))
    assert res.returncode == 2
    assert res.stderr.strip() == ("racfmu simulate: error: plant: exitInitializationMode: "
                                  "Lambda: expected > 0, got -1"), res.stderr


def test_campaign_report_names_the_metric_and_quotes_the_rerun(tmp_path, built):
    import html
    import re
    import shlex

    spec = tmp_path / "s.toml"
    spec.write_text('samples = 4\nseed = 2\nstop_time = 1.0\nstep_size = 0.001\n'
                    '[dispersions]\n"plant.theta_p[1]" = {uniform = [0.05, 0.15]}\n'
                    '[requirements]\nmax_u = 0.01\n')
    res = _cli("campaign", str(spec), "--out", str(tmp_path / "o"), "--build-dir", str(built),
               "--workers", "1", "--quiet")
    assert res.returncode == 0, res.stderr
    text = (tmp_path / "o" / "index.html").read_text()
    assert "<th>worst metric</th>" in text and "max_u = " in text and "its limit 0.01" in text
    cmd = html.unescape(re.search(r"<code>(racfmu simulate [^<]+)</code>", text).group(1))
    assert "'plant.theta_p[1]=" in cmd  # quoted: a glob in zsh otherwise
    args = shlex.split(cmd)
    assert any(a.startswith("plant.theta_p[1]=") for a in args)
    # the page links the one stylesheet, written beside it (the width that fits 1280 px;
    # tests/test_browser.py measures the page in Chromium)
    assert '<link rel="stylesheet" href="racfmu.css">' in text
    assert "max-width: 1260px" in (tmp_path / "o" / "racfmu.css").read_text()


def test_reproduce_reuses_what_did_not_change(tmp_path, built):
    """A second racfmu reproduce with nothing changed reuses every run (and writes the same
    metrics); --force runs them all again."""
    def run(*extra: str) -> subprocess.CompletedProcess:
        return _cli("reproduce", str(built / "native" / "ClosedLoop.ssp"), "--out",
                    str(tmp_path / "r"),
                    "--stop-time", "2", "--no-sweeps", "--workers", "1", *extra)

    first = run()
    assert first.returncode == 0, first.stderr
    n = int(re.search(r"racfmu reproduce: (\d+) co-simulations", first.stderr)[1])
    assert f"reused 0 of {n} runs" in first.stderr
    metrics = (tmp_path / "r" / "metrics.json").read_text()
    again = run()
    assert again.returncode == 0 and f"reused {n} of {n} runs" in again.stderr, again.stderr
    assert "and the report made from them" in again.stderr  # (not written again)
    assert (tmp_path / "r" / "metrics.json").read_text() == metrics
    assert again.stdout.splitlines()[:-2] == first.stdout.splitlines()[:-2]  # the claims
    # a file of the report changed: the report is made again (from the kept runs), named
    with (tmp_path / "r" / "index.html").open("a") as fh:
        fh.write("<!-- edited -->")
    edited = run()
    assert "index.html" in edited.stderr and f"reused {n} of {n} runs" in edited.stderr
    assert "and the report made from them" not in edited.stderr
    assert "<!-- edited -->" not in (tmp_path / "r" / "index.html").read_text()
    forced = run("--force")
    assert f"reused 0 of {n} runs" in forced.stderr
    assert (tmp_path / "r" / "metrics.json").read_text() == metrics
    _attack_the_cache(tmp_path, n, run, metrics)


class _Planted:
    """An object whose unpickling creates a file: proof that a pickle ran."""

    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self):
        return (Path.touch, (self.marker,))


def _attack_the_cache(tmp_path: Path, n: int, run, metrics: str) -> None:
    """The per-run cache is data, checked (racfmu.study.runcache): a pickle planted beside
    the entries and one planted as an entry never run; an entry whose metric was edited
    and two entries swapped are each named in one line and run again; the metrics are the
    same as before."""
    import pickle

    cache = tmp_path / "r" / ".cache"
    entries = sorted(cache.glob("*.npz"))
    assert len(entries) == n >= 4
    ran = tmp_path / "pickle-ran"
    (cache / "planted.pkl").write_bytes(pickle.dumps(_Planted(ran)))
    with open(entries[0], "wb") as f:  # an object array, loadable only with pickle
        np.savez(f, meta=np.array([_Planted(ran)], dtype=object))
    with np.load(entries[1]) as z:
        arrays = {k: z[k] for k in z.files}
    meta = json.loads(str(arrays["meta"][()]))
    name = next(k for k, v in meta["metrics"].items()
                if isinstance(v, float) and math.isfinite(v) and v != 0)
    meta["metrics"][name] *= 1000.0
    with open(entries[1], "wb") as f:
        np.savez(f, **{**arrays, "meta": np.array(json.dumps(meta))})
    a, b = entries[2].read_bytes(), entries[3].read_bytes()
    entries[2].write_bytes(b)
    entries[3].write_bytes(a)
    # (a kept report needs no run read: without its page it is made again from the runs)
    (tmp_path / "r" / "index.html").unlink()
    res = run()
    assert res.returncode == 0 and f"reused {n - 4} of {n} runs" in res.stderr, res.stderr
    assert not ran.exists()
    ignored = [ln for ln in res.stderr.splitlines() if "cache: ignored" in ln]
    assert len(ignored) == 5, ignored
    assert any("planted.pkl" in ln and "never opened" in ln for ln in ignored)
    assert any(entries[0].name in ln and "not a readable entry" in ln for ln in ignored)
    assert any(entries[1].name in ln and "SHA-256" in ln for ln in ignored)
    assert sum("made for run" in ln for ln in ignored) == 2
    assert (tmp_path / "r" / "metrics.json").read_text() == metrics
