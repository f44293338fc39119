"""Reliability of the FMU boundary (issue: any master, any number of times, any input).

Real FMUs under real masters: fmpy's FMU2Slave and simulate_fmu, fmpy's command line,
the C host. ``racfmu check --battery`` runs on our FMUs (no problem) and on
tests/c_fmu/sloppy.c, an FMU that breaks each rule on purpose (every rule reported): so
each check of the battery is shown to fail when its rule is broken.
"""

from __future__ import annotations

import json
import math
import shutil
import struct
import subprocess
import sys
import threading
import zipfile
from pathlib import Path

import numpy as np
import pytest
from fmpy.fmi1 import FMICallException
from racfmu.battery import CHECKS, findings_of, run_battery
from racfmu.fmi.interface import FMU_NAMES
from racfmu.runtime import core
from racfmu.values import admits_inf
from test_fmus import CTRL_OUT, Instance, drive_controller

C_FMU = Path(__file__).parent / "c_fmu"


@pytest.fixture(scope="module")
def sloppy(tmp_path_factory) -> Path:
    """tests/c_fmu/sloppy.c built into an FMU (gcc, fmpy's FMI 2.0 headers)."""
    import fmpy

    d = tmp_path_factory.mktemp("sloppy")
    cc = shutil.which("cc") or shutil.which("gcc")
    assert cc, "a C compiler is needed (make test checks for one)"
    so = d / "sloppy.so"
    subprocess.run([cc, "-std=c99", "-shared", "-fPIC", "-O1",
                    f"-I{Path(fmpy.__file__).parent / 'c-code'}", str(C_FMU / "sloppy.c"),
                    "-o", str(so)], check=True)
    fmu = d / "sloppy.fmu"
    with zipfile.ZipFile(fmu, "w") as z:
        z.write(C_FMU / "modelDescription.xml", "modelDescription.xml")
        z.write(so, "binaries/linux64/sloppy.so")
    return fmu


@pytest.mark.parametrize("name", FMU_NAMES)
def test_battery_finds_no_problem_in_our_fmus(built, name):
    """Every check with its defaults, the leak limit of 64 B a cycle included (pythonfmu
    0.7.0 loses 1.1 KB per fmi2Instantiate: the shim's instance pool keeps it from
    happening more than once per instance name)."""
    results = run_battery(built / f"{name}.fmu")
    assert [f.line() for f in findings_of(results)] == []
    leak = next(r for r in results if r.check == "leak").measured
    assert leak["limit_bytes_per_cycle"] == 64, leak


@pytest.mark.parametrize("container", ["ClosedLoop.fmu", "native/ClosedLoop.fmu"])
def test_our_containers_lose_nothing_per_instance(built, container):
    """fmpy's container loads its three FMUs at every fmi2Instantiate and unloads them at
    fmi2FreeInstance: the pythonfmu shim stays loaded (RTLD_NODELETE) and takes its
    instances back, so the container too stays within the default 64 B a cycle."""
    results = run_battery(built / container, ["leak"])
    assert [f.line() for f in findings_of(results)] == [], results[0].measured


def test_battery_reports_every_broken_rule_of_a_sloppy_fmu(sloppy):
    """sloppy returns OK to everything: each check but re-use, reset and state round trip
    (which sloppy keeps) finds it, at the level the standard gives it."""
    res = subprocess.run([sys.executable, "-m", "racfmu.cli", "check", "--battery",
                          str(sloppy)], capture_output=True, text=True, timeout=600)
    assert res.returncode == 1, res.stderr
    out = res.stdout
    for level, text in (
            ("error", "fmi2DoStep in state Instantiated (before initialization) returned OK"),
            ("error", "fmi2DoStep in state Terminated returned OK"),
            ("error", "fmi2EnterInitializationMode in state Terminated returned OK"),
            ("error", "(a skipped point) returned OK"), ("error", "repeating t = 0"),
            ("error", "with step size 0 returned OK"),
            ("warning", "step size nan returned OK"),
            ("warning", "input u = nan accepted with OK"),
            ("error", "fmi2SetReal on the unknown value reference"),
            ("error", "fmi2GetReal on the unknown value reference"),
            ("error", "fmi2SetReal on Integer k returned OK"),
            ("warning", "fmi2SetReal on the output x returned OK"),
            ("warning", "fmi2DeSerializeFMUstate of random bytes")):
        line = next((ln for ln in out.splitlines() if text in ln), None)
        assert line is not None and f": {level}: " in line, (text, out)
    assert ": battery: " not in out, out
    assert "racfmu check --battery: 11 error(s), 7 warning(s), 0 check(s) not evaluated" \
        in out, out


def test_battery_leak_check_measures_growth(built, sloppy, monkeypatch):
    """The leak check passes a C FMU that frees what it allocates and measures, not
    assumes: below a limit of -1 B a cycle, even no growth is reported, with the figures
    of every window (tests/test_battery_others.py has the FMUs that lose memory)."""
    assert findings_of(run_battery(sloppy, ["leak"])) == []
    monkeypatch.setenv("RACFMU_LEAK_LIMIT", "-1")
    (result,) = run_battery(built / "native" / "fmi2" / "PitchCommand.fmu", ["leak"])
    found = findings_of([result])
    assert len(found) == 1 and found[0].level == "error", [f.line() for f in found]
    assert "bytes per instantiate/free cycle (the least of 4 windows of 250 cycles" in \
        found[0].message and "the growth is not one block per cycle" in found[0].message
    assert len(result.measured["bytes_per_cycle_by_window"]) == 4
    assert result.measured["heap_bytes_per_cycle"] < 1


def test_pythonfmu_instances_taken_back_start_anew(built):
    """The shim's pool (racfmu_shim.c) gives a freed instance back only to an
    fmi2Instantiate of the same name, renewed by fmi2Reset: a parameter set before the free
    is back at its start, two live instances are two, and an instance of another name is
    a new one (the Python slave's messages name it, not the freed one)."""
    fmu = built / "PitchCommand.fmu"

    def free(inst: Instance) -> None:  # the binary stays loaded (fmpy's would unload it)
        inst.fmu.fmi2FreeInstance(inst.fmu.component)

    first = Instance(fmu, name="pool")
    start = first.get("amplitude")
    first.init(amplitude=0.25)
    first.fmu.doStep(0.0, 1.0)
    assert first.get("amplitude") == [0.25]
    free(first)
    again = Instance(fmu, name="pool", extracted=first.unzip)
    assert again.get("amplitude") == start
    twin = Instance(fmu, name="pool", extracted=first.unzip)  # while `again` lives
    twin.init(amplitude=0.5)
    again.init()
    assert again.get("amplitude") == start and twin.get("amplitude") == [0.5]
    free(twin)  # an idle "pool" waits
    other = Instance(fmu, name="other", extracted=first.unzip)
    with pytest.raises(FMICallException):
        other.init(omega=0.0)
    said = [m for _, m in other.log if "omega" in m]
    assert said and all(m.startswith("other: ") for m in said), other.log
    free(again)
    free(other)
    first.fmu.freeLibrary()


def test_battery_cli_errors_are_one_line(tmp_path):
    res = subprocess.run([sys.executable, "-m", "racfmu.cli", "check", "--battery",
                          str(tmp_path / "none.fmu")], capture_output=True, text=True)
    assert res.returncode == 2 and res.stderr.count("\n") == 1 and "not found" in res.stderr
    res = subprocess.run([sys.executable, "-m", "racfmu.cli", "check", "--battery", "x.fmu",
                          "--checks", "bogus"], capture_output=True, text=True)
    assert res.returncode == 2 and "unknown check bogus" in res.stderr
    assert set(CHECKS) >= {"reuse", "reset", "state", "sequence", "time", "leak"}


_SWEEP = """
import sys, fmpy, numpy as np
runs = [fmpy.simulate_fmu(sys.argv[1], stop_time=0.2, output_interval=0.001,
                          debug_logging=sys.argv[2] == "1", logger=lambda *a: None)
        for _ in range(3)]
print(all(np.array_equal(np.array(r.tolist()), np.array(runs[0].tolist())) for r in runs),
      len(runs[0]))
"""


def _user_python(python: str = sys.executable) -> tuple[list[str], dict[str, str]]:
    """A Python as a tool user has it: fmpy and numpy importable, but not our editable
    install (its import hook would hand every FMU the source tree's racfmu instead of the
    copy bundled in the FMU): -S skips the .pth files, PYTHONPATH gives the packages."""
    import os
    import sysconfig

    env = dict(os.environ, PYTHONPATH=sysconfig.get_paths()["purelib"])
    return [python, "-S"], env


@pytest.mark.parametrize("name", [*FMU_NAMES, "ClosedLoop"])
@pytest.mark.parametrize("debug", ["0", "1"])
def test_sweep_loop_three_identical_runs_in_one_process(built, name, debug):
    """The most common fmpy use: simulate_fmu in a loop (each run extracts the FMU anew and
    deletes it after), with and without debug logging, ClosedLoop.fmu included."""
    cmd, env = _user_python()
    res = subprocess.run([*cmd, "-c", _SWEEP, str(built / f"{name}.fmu"), debug],
                         capture_output=True, text=True, timeout=300, env=env)
    assert res.returncode == 0, res.stderr[-2000:]
    assert res.stdout.split() == ["True", "201"], res.stdout


_MIXED = """
import sys, fmpy, numpy as np
for name in sys.argv[2:]:
    runs = [fmpy.simulate_fmu(f"{sys.argv[1]}/{name}.fmu", stop_time=0.05,
                              output_interval=0.001) for _ in range(3)]
    same = all(np.array_equal(np.array(r.tolist()), np.array(runs[0].tolist())) for r in runs)
    print(name, same)
"""


@pytest.mark.parametrize("python", ["venv", "system"])
def test_all_fmus_one_after_another_in_one_process(built, python):
    """Every FMU three times, one FMU after the other, in one process: a later FMU needs
    racfmu modules after the first FMU's folder is gone. In the venv's Python and in the
    system's python3 (another build of CPython 3.11, with libpython linked in statically)."""
    exe = sys.executable if python == "venv" else shutil.which("python3.11", path="/usr/bin")
    if exe is None:
        pytest.skip("no /usr/bin/python3.11 on this machine")
    cmd, env = _user_python(exe)
    names = [*FMU_NAMES, "ClosedLoop"]
    res = subprocess.run([*cmd, "-c", _MIXED, str(built), *names], capture_output=True,
                         text=True, timeout=300, env=env)
    assert res.returncode == 0, res.stderr[-2000:]
    assert res.stdout.split() == [x for n in names for x in (n, "True")], res.stdout


def test_ten_interleaved_instances_equal_each_alone(built, tmp_path):
    """10 controller instances with different rho stepped interleaved give what each gives
    alone (no state shared between instances)."""
    fmu = built / "RobustAdaptiveController.fmu"
    rhos = [0.1 * (i + 1) for i in range(10)]
    alone = []
    for rho in rhos:
        inst = Instance(fmu, unzip=tmp_path / f"a{rho:g}")
        inst.init(rho_lambda=rho, rho_theta=rho)
        alone.append(drive_controller(inst, 50))
        inst.close()
    insts = [Instance(fmu, name=f"i{i}", unzip=tmp_path / f"b{i}") for i in range(10)]
    for inst, rho in zip(insts, rhos, strict=True):
        inst.init(rho_lambda=rho, rho_theta=rho)
    rows: list[list] = [[] for _ in insts]
    for k in range(50):
        for i, inst in enumerate(insts):
            rows[i].append(drive_controller(inst, 1, t0=k * 1e-3)[0])
    for inst in insts:
        inst.close()
    for a, b in zip(alone, rows, strict=True):
        np.testing.assert_array_equal(a, np.array(b))
    assert not np.array_equal(alone[0], alone[-1])  # rho matters: not a trivial comparison


def test_two_threads_one_instance_each(built, tmp_path):
    fmu = built / "AircraftShortPeriod.fmu"
    results: dict[int, list] = {}

    def work(i: int) -> None:
        inst = Instance(fmu, name=f"t{i}", unzip=tmp_path / f"t{i}")
        inst.init(Lambda=0.5 + 0.3 * i)
        out = []
        for k in range(300):
            inst.set(u=0.01)
            inst.fmu.doStep(k * 1e-3, 1e-3)
            out.append(inst.get("alpha", "theta", "q"))
        inst.close()
        results[i] = out

    threads = [threading.Thread(target=work, args=(i,)) for i in range(2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(120)
    single = {}
    for i in range(2):
        inst = Instance(fmu, unzip=tmp_path / f"s{i}")
        inst.init(Lambda=0.5 + 0.3 * i)
        single[i] = []
        for k in range(300):
            inst.set(u=0.01)
            inst.fmu.doStep(k * 1e-3, 1e-3)
            single[i].append(inst.get("alpha", "theta", "q"))
        inst.close()
    assert results == single and results[0] != results[1]


# ------------------------------------------------------------------ statuses
def _status(fn, *args) -> int:
    from fmpy.fmi1 import FMICallException

    try:
        fn(*args)
    except FMICallException as exc:
        return exc.status
    return 0


def test_huge_input_is_an_error_then_recovers(built):
    """alpha = 1e200 makes u infinite: getReal returns fmi2Error (not a stale u with OK),
    naming the outputs and inputs; with a sane input the same instance goes on."""
    inst = Instance(built / "RobustAdaptiveController.fmu")
    inst.init()
    drive_controller(inst, 5)
    inst.set_named({"alpha": 1e200})
    assert _status(inst.get, "u") == 3
    assert any("outputs u" in m and "alpha = 1e+200" in m for s, m in inst.log if s == 3)
    inst.set_named({"alpha": 0.0})
    saved = inst.fmu.getFMUstate()
    for name in ("r", "theta", "q"):
        # u need not depend on the input directly (r enters through the states): the
        # getReal or the doStep after it must fail, and no non-finite u is ever OK
        inst.set_named({name: 1e200})
        statuses: list[int] = []
        values: list[list[float]] = []

        def read(out: list[list[float]] = values) -> None:
            out.append(inst.get(*CTRL_OUT))

        statuses = [_status(read), _status(inst.fmu.doStep, 0.005, 1e-3), _status(read)]
        assert 3 in statuses, (name, statuses)
        assert all(math.isfinite(x) for row in values for x in row), (name, values)
        inst.fmu.setFMUstate(saved)  # recovery: back to the state before
        inst.set_named({name: 0.0})
    assert all(math.isfinite(x) for x in inst.get(*CTRL_OUT))
    inst.fmu.doStep(0.005, 1e-3)
    inst.close()


def test_communication_points_and_call_sequence(built):
    inst = Instance(built / "AircraftShortPeriod.fmu")
    assert _status(inst.fmu.doStep, 0.0, 1e-3) == 3  # before initialization
    assert "fmi2DoStep must not be called in state Instantiated" in inst.log[-1][1]
    inst.init()
    inst.fmu.doStep(0.0, 1e-3)
    assert _status(inst.fmu.doStep, 0.5, 1e-3) == 3
    assert inst.log[-1][1].startswith(
        "fmi2DoStep: Expected currentCommunicationPoint = 0.001, but was 0.5")
    assert _status(inst.fmu.doStep, 0.0, 1e-3) == 3  # repeated
    inst.fmu.doStep(1e-3, 1e-3)  # the expected point still works
    inst.fmu.terminate()
    assert _status(inst.fmu.doStep, 2e-3, 1e-3) == 3
    assert "must not be called in state Terminated" in inst.log[-1][1]
    inst.fmu.freeInstance()


def test_bounded_work_per_step(built):
    """A doStep needing more than core.MAX_SUBSTEPS internal steps is refused at once."""
    inst = Instance(built / "AircraftShortPeriod.fmu")
    inst.init()
    h = 10 * core.MAX_SUBSTEPS * 1e-3  # 10x the largest step at max_step = 1 ms
    assert _status(inst.fmu.doStep, 0.0, h) == 3
    assert any("communicationStepSize: expected <= 100 s" in m for s, m in inst.log if s == 3)
    inst.fmu.doStep(0.0, 1e-3)  # state unchanged, the instance goes on
    inst.close()


def test_wrong_references_and_fixed_parameters(built):
    inst = Instance(built / "RobustAdaptiveController.fmu")
    mode = inst.vars["mode"].valueReference
    assert _status(inst.fmu.setReal, [mode], [1.0]) == 3
    assert "value reference" in inst.log[-1][1] and "(it is mode)" in inst.log[-1][1]
    assert _status(inst.fmu.setReal, [100000], [1.0]) == 3
    inst.init()
    assert _status(inst.fmu.setReal, [inst.vars["rho_lambda"].valueReference], [2.0]) == 3
    assert "rho_lambda is a fixed parameter" in inst.log[-1][1]
    assert inst.get("rho_lambda") == [1.0]
    inst.close()


def _reserialize(blob: bytes, edit) -> bytes:
    """Edit the JSON inside one of our serialized states and fix its header's checksum
    (the layout of fmu_src/shim/racfmu_shim.c), so that only the slave's check is left."""
    head, inner = bytes(blob[:108]), bytes(blob[108:])
    state = json.loads(inner)
    edit(state)
    inner = json.dumps(state).encode()
    h = 1469598103934665603
    for byte in inner:
        h = ((h ^ byte) * 1099511628211) % 2**64
    return head[:92] + struct.pack("<QQ", len(inner), h) + inner


def test_foreign_garbage_and_nan_states_are_refused(built, tmp_path):
    ctrl = Instance(built / "RobustAdaptiveController.fmu", unzip=tmp_path / "c")
    plant = Instance(built / "AircraftShortPeriod.fmu", unzip=tmp_path / "p")
    ctrl.init(rho_lambda=10.0, rho_theta=10.0)
    plant.init()
    drive_controller(ctrl, 20)
    before = ctrl.get(*CTRL_OUT)
    theirs = plant.fmu.serializeFMUstate(plant.fmu.getFMUstate())
    assert _status(ctrl.fmu.deSerializeFMUstate, theirs) == 3
    assert "state of FMU" in ctrl.log[-1][1]
    blob = ctrl.fmu.serializeFMUstate(ctrl.fmu.getFMUstate())
    bad = bytearray(blob)
    bad[-3] ^= 0x55
    assert _status(ctrl.fmu.deSerializeFMUstate, bytes(bad)) == 3
    assert "state corrupted" in ctrl.log[-1][1]
    nan = _reserialize(blob, lambda s: s["internal"].__setitem__(3, float("nan")))
    st = ctrl.fmu.deSerializeFMUstate(nan)
    assert _status(ctrl.fmu.setFMUstate, st) == 3
    assert any("internal state [3]: expected a finite number, got nan" in m
               for s, m in ctrl.log if s == 3)
    short = _reserialize(blob, lambda s: s["internal"].pop())
    assert _status(ctrl.fmu.setFMUstate, ctrl.fmu.deSerializeFMUstate(short)) == 3
    assert ctrl.get(*CTRL_OUT) == before  # nothing of the refused states was applied
    ctrl.fmu.doStep(0.02, 1e-3)
    ctrl.close()
    plant.close()


def test_fmpy_cli_bad_parameter_exits_nonzero_with_the_message(built, tmp_path):
    fmpy_cli = Path(sys.executable).parent / "fmpy"
    res = subprocess.run([str(fmpy_cli), "simulate", str(built / "RobustAdaptiveController.fmu"),
                          "--start-values", "rho_lambda", "-1", "--output-interval", "0.001",
                          "--stop-time", "0.01", "--output-file", str(tmp_path / "o.csv")],
                         capture_output=True, text=True, timeout=120)
    assert res.returncode != 0
    assert "rho_lambda: expected >= 0, got -1" in res.stdout + res.stderr


# ------------------------------------------------------------------ CLI and SSP reader
def _ssp_variant(built: Path, dest: Path, ssd_edit=None, ssv_edit=None) -> Path:
    """ClosedLoop.ssp with its SSD or default .ssv text edited."""
    with zipfile.ZipFile(built / "ClosedLoop.ssp") as zin, zipfile.ZipFile(dest, "w") as zout:
        for item in zin.infolist():
            data = zin.read(item.filename)
            if item.filename == "SystemStructure.ssd" and ssd_edit:
                data = ssd_edit(data.decode()).encode()
            if item.filename == "resources/lambda0.8-rho1.plant.ssv" and ssv_edit:
                data = ssv_edit(data.decode()).encode()
            zout.writestr(item, data)
    return dest


def _simulate(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "racfmu.cli", "simulate", *args,
                           "--quiet"], capture_output=True, text=True, timeout=300)


@pytest.mark.parametrize("edit,match", [
    (lambda t: t.replace('name="plant"', 'name="../x"', 1), "component name: expected a plain"),
    (lambda t: t.replace('source="resources/AircraftShortPeriod.fmu"',
                         'source="/abs/AircraftShortPeriod.fmu"'),
     "source: expected a relative path inside the SSP, got '/abs/"),
    (lambda t: t.replace('source="resources/AircraftShortPeriod.fmu"',
                         'source="../AircraftShortPeriod.fmu"'), "expected a relative path"),
    (lambda t: t.replace('baseStepSize="0.001"', 'baseStepSize="0"'),
     "baseStepSize: expected > 0, got 0"),
    (lambda t: t.replace('stopTime="120"', 'stopTime="soon"'),
     "stopTime: expected a Real number, got 'soon'"),
])
def test_bad_ssd_is_one_line_before_the_run(built, tmp_path, edit, match):
    ssp = _ssp_variant(built, tmp_path / "bad.ssp", ssd_edit=edit)
    res = _simulate(str(ssp), "--out", str(tmp_path / "o.csv"))
    assert res.returncode == 2, res.stderr
    assert match in res.stderr and res.stderr.count("\n") == 1, res.stderr
    assert not (tmp_path / "x").exists() and not (tmp_path / "o.csv").exists()


def test_bad_ssv_value_and_out_paths(built, tmp_path):
    ssp = _ssp_variant(built, tmp_path / "bad.ssp",
                       ssv_edit=lambda t: t.replace('value="0.8"', 'value="zero point eight"'))
    res = _simulate(str(ssp), "--out", str(tmp_path / "o.csv"))
    assert res.returncode == 2 and "parameter Lambda: expected a Real number" in res.stderr
    ssp = built / "ClosedLoop.ssp"
    for out, match in ((tmp_path, "is a folder"), (tmp_path / "no" / "o.csv", "does not exist")):
        res = _simulate(str(ssp), "--out", str(out), "--stop-time", "100")
        assert res.returncode == 2 and match in res.stderr, res.stderr
    for args, match in ((("--step-size", "1e-300"), "expected at most 1e+08 steps"),
                        (("--stop-time", "1e12"), "expected at most 1e+08 steps")):
        res = _simulate(str(ssp), "--out", str(tmp_path / "o.csv"), *args)
        assert res.returncode == 2 and match in res.stderr, res.stderr


@pytest.mark.parametrize("name", FMU_NAMES)
def test_every_parameter_nan_inf_and_out_of_range_is_refused(built, name):
    """Every parameter of every FMU, straight from its modelDescription: NaN and +-Inf,
    and for a declared min/max a value beyond it (a wrong sign where min is 0), each give
    fmi2Error naming the variable; the start value stays and initialization still works.
    +inf is a value only where the description admits it (racfmu.values.admits_inf: no
    max and a start of INF or the largest double, "no limit", "never"): accepted there."""
    inst = Instance(built / f"{name}.fmu")
    params = [v for v in inst.md.modelVariables if v.causality == "parameter"]
    checked = 0
    for v in params:
        bad: list[float] = []
        inf_ok = admits_inf(v)
        if v.type == "Real":
            bad += [float("nan"), -float("inf")] + ([] if inf_ok else [float("inf")])
        if inf_ok:
            assert _status(inst.fmu.setReal, [v.valueReference], [float("inf")]) == 0, v.name
        if v.min is not None:
            bad.append(float(v.min) - max(1.0, abs(float(v.min))))
        if v.max is not None and not inf_ok:
            bad.append(float(v.max) + max(1.0, abs(float(v.max))))
        for x in bad:
            n = len(inst.log)
            setter = inst.fmu.setReal if v.type == "Real" else inst.fmu.setInteger
            value = x if v.type == "Real" else int(x)
            assert _status(setter, [v.valueReference], [value]) == 3, (v.name, x)
            assert any(f": {v.name}: expected" in m for _, m in inst.log[n:]), (v.name, x)
            checked += 1
    assert checked >= 2 * sum(v.type == "Real" for v in params)
    inst.init()  # nothing refused was applied
    inst.close()


@pytest.mark.parametrize("fmu,params,match", [
    ("AircraftShortPeriod", {"Lambda": -0.5}, "Lambda: expected > 0, got -0.5"),
    ("AircraftShortPeriod", {"alpha0": 1e300, "theta0": 1e300}, None),
    ("PitchCommand", {"omega": 0.0}, "omega: expected > 0, got 0"),
    ("PitchCommand", {"signal": 2, "width": -1.0}, "width: expected > 0, got -1"),
    ("RobustAdaptiveController", {"Ap[1,1]": 5.0}, "Hurwitz"),
])
def test_parameters_the_runtime_rejects_give_error_at_initialization(built, fmu, params,
                                                                     match):
    inst = Instance(built / f"{fmu}.fmu")
    inst.fmu.setupExperiment(startTime=0.0)
    inst.fmu.enterInitializationMode()
    inst.set(**params)
    if match is None:  # a valid but huge initial state: the run diverges at once (a result)
        inst.fmu.exitInitializationMode()
        assert _status(inst.fmu.doStep, 0.0, 1e-3) == 2
        assert any("diverged at t = 0.001" in m for _, m in inst.log)
    else:
        assert _status(inst.fmu.exitInitializationMode) == 3
        assert any(match in m for s, m in inst.log if s == 3), inst.log
    inst.close()


def test_fmpy_cli_nan_in_an_input_file_exits_nonzero(built, tmp_path):
    """A NaN at t = 5 s in the input file: the run stops there with a non-zero exit and the
    message naming the input (it used to end silently at 4.99 s with exit 0)."""
    src = Path(__file__).parents[1] / "models" / "gtm_m08_30kft" / "inputs" / "controller_in.csv"
    lines = src.read_text().splitlines()
    i = next(k for k, line in enumerate(lines[1:], 1) if float(line.split(",")[0]) >= 5.0)
    cells = lines[i].split(",")
    cells[2] = "nan"  # alpha
    lines[i] = ",".join(cells)
    bad = tmp_path / "in.csv"
    bad.write_text("\n".join(lines) + "\n")
    fmpy_cli = Path(sys.executable).parent / "fmpy"
    res = subprocess.run([str(fmpy_cli), "simulate", str(built / "RobustAdaptiveController.fmu"),
                          "--input-file", str(bad), "--output-interval", "0.001",
                          "--stop-time", "10", "--output-file", str(tmp_path / "o.csv")],
                         capture_output=True, text=True, timeout=300)
    assert res.returncode != 0
    assert "alpha: expected a finite number, got nan" in res.stdout + res.stderr
