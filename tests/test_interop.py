"""Compliance and interoperability: `racfmu check`, the FMI cross-check
folders, the closed-loop container FMU from fmpy's command line, the SSP in
independent masters (libcosim; fmpy.ssp is in test_fmus.py), open-loop CLI runs."""

from __future__ import annotations

import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest
from chost import fmpy_rows, host_env, run_plant
from fmpy import read_model_description
from racfmu.cosim import run_ssp
from racfmu.export.build import MODEL_SRC
from racfmu.export.check import (
    ALL_FMUS,
    check_build,
    model_description_problems,
    ssp_problems,
    write_cross_check,
    xsd_problems,
)

FMPY = str(Path(sys.executable).parent / "fmpy")


def _rewrite(src: Path, dst: Path, name: str, edit) -> None:
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dst, "w") as zout:
        for item in zin.infolist():
            data = zin.read(item.filename)
            if item.filename == name:
                data = edit(data.decode()).encode()
            if data is not None:
                zout.writestr(item, data)


# ------------------------------------------------------------------ racfmu check
def test_check_finds_no_problem_in_the_build(built):
    assert check_build(built) == []


def test_check_cli_exit_status(built, tmp_path):
    good = subprocess.run([sys.executable, "-m", "racfmu.cli", "check", str(built),
                           "--no-cross-check"], capture_output=True, text=True, timeout=300)
    assert good.returncode == 0, good.stdout
    assert "0 problem(s)" in good.stdout
    bad_dir = tmp_path / "b"
    shutil.copytree(built, bad_dir, ignore=shutil.ignore_patterns("cross-check"))
    (bad_dir / "PitchCommand.fmu").unlink()
    bad = subprocess.run([sys.executable, "-m", "racfmu.cli", "check", str(bad_dir),
                          "--no-cross-check"], capture_output=True, text=True, timeout=300)
    assert bad.returncode == 1
    assert "PitchCommand.fmu: missing" in bad.stdout


@pytest.mark.parametrize("old,new,match", [
    ('startConnector="theta" endElement="controller"',
     'startConnector="pitch" endElement="controller"', "does not start at an output"),
    ('<ssd:Connector name="q" kind="input">', '<ssd:Connector name="qq" kind="input">',
     "connector controller.qq does not exist"),
    ('<ssd:Connector name="u" kind="output">', '<ssd:Connector name="u" kind="input">',
     "has kind 'input' but the FMU variable has causality 'output'"),
    ('<ssd:Connector name="mode" kind="parameter"><ssc:Integer/>',
     '<ssd:Connector name="mode" kind="parameter"><ssc:Real/>',
     "connector controller.mode is Real but the FMU variable is Integer"),
    ('version="1.0" name="ClosedLoop">', 'version="1.0" nombre="ClosedLoop">',
     "SystemStructure.ssd: line"),
])
def test_ssd_problems_are_found(built, tmp_path, old, new, match):
    bad = tmp_path / "bad.ssp"
    _rewrite(built / "ClosedLoop.ssp", bad, "SystemStructure.ssd",
             lambda t: t.replace(old, new) if old in t else pytest.fail(old))
    problems = ssp_problems(bad)
    assert any(match in p for p in problems), problems


@pytest.mark.parametrize("old,new,match", [
    ('name="rho_theta"', 'name="rho_omega"', "parameter 'rho_omega' does not exist"),
    ('name="rho_theta"', 'name="u"', "parameter 'u' of 'controller' is not settable"),
    ('ssv:Parameters>', 'ssv:Parameterz>', "lambda0.8-rho1.controller.ssv: line"),
])
def test_ssv_problems_are_found(built, tmp_path, old, new, match):
    bad = tmp_path / "bad.ssp"
    name = "resources/lambda0.8-rho1.controller.ssv"
    _rewrite(built / "ClosedLoop.ssp", bad, name, lambda t: t.replace(old, new))
    problems = ssp_problems(bad)
    assert any(match in p for p in problems), problems


def test_component_fmu_missing_from_archive(built, tmp_path):
    bad = tmp_path / "bad.ssp"
    with zipfile.ZipFile(built / "ClosedLoop.ssp") as zin, zipfile.ZipFile(bad, "w") as z:
        for n in zin.namelist():
            if not n.endswith("PitchCommand.fmu"):
                z.writestr(n, zin.read(n))
    assert any("PitchCommand.fmu not in the archive" in p for p in ssp_problems(bad))


def test_model_description_checks(built):
    with zipfile.ZipFile(built / "RobustAdaptiveController.fmu") as z:
        md = z.read("modelDescription.xml").decode()
    assert model_description_problems(md.encode(), "md") == []
    no_unit = md.replace('unit="rad/s" displayUnit="deg/s"', "", 1)
    assert any("declares no unit" in p for p in model_description_problems(no_unit.encode(),
                                                                           "md"))
    undefined = md.replace('unit="rad/s"', 'unit="furlong"', 1)
    assert any("UnitDefinitions does not define" in p
               for p in model_description_problems(undefined.encode(), "md"))
    dup = md.replace('valueReference="1"', 'valueReference="0"', 1)
    assert any("value reference 0" in p for p in model_description_problems(dup.encode(), "md"))
    assert xsd_problems(md.encode(), "fmi2", "md") == []
    assert xsd_problems(md.replace('causality="input"', 'causality="inlet"', 1).encode(),
                        "fmi2", "md")


# ------------------------------------------------------------------ cross-check folders
def test_cross_check_folders_pass_fmpys_validator(built, tmp_path):
    from fmpy.cross_check.validate_vendor_repo import validate_test_fmu

    folders, problems = write_cross_check(built)
    assert problems == []
    assert [f.name for f in folders] == list(ALL_FMUS)
    for f in folders:
        m = f.name
        assert f.parts[-7:-1] == ("fmus", "2.0", "cs", "linux64", "racfmu", "0.1.0")
        for suffix in (".fmu", "_ref.csv", "_ref.opt"):
            assert (f / f"{m}{suffix}").is_file()
        assert (f / "ReadMe.txt").is_file()
    assert (folders[0] / "RobustAdaptiveController_in.csv").is_file()
    # the validator is not vacuous: a folder without _ref.opt fails it
    broken = tmp_path / "fmus/2.0/cs/linux64/racfmu/0.1.0/PitchCommand"
    shutil.copytree(folders[2], broken)
    (broken / "PitchCommand_ref.opt").unlink()
    assert validate_test_fmu(str(broken))


# ------------------------------------------------------------------ container FMU
def _fmpy_simulate(fmu: Path, out: Path, *args: str) -> np.ndarray:
    res = subprocess.run([FMPY, "simulate", str(fmu), *args, "--output-file", str(out)],
                         capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr
    return np.genfromtxt(out, delimiter=",", names=True, deletechars="")


def test_container_fmu_from_fmpy_cli_equals_our_runner(built, tmp_path):
    """`fmpy simulate build/ClosedLoop.fmu --output-interval 0.001` runs the SSP's default
    case; fmpy's serial container evaluates in our Gauss-Seidel order, so the result is
    identical to our runner's (measured: bit for bit)."""
    d = _fmpy_simulate(built / "ClosedLoop.fmu", tmp_path / "cl.csv",
                       "--output-interval", "0.001", "--stop-time", "5")
    ours = run_ssp(built / "ClosedLoop.ssp", stop_time=5.0).data
    np.testing.assert_allclose(d["theta"], ours["plant.theta"], rtol=0, atol=1e-12)
    np.testing.assert_allclose(d["u"], ours["controller.u"], rtol=0, atol=1e-12)
    np.testing.assert_allclose(d["r"], ours["command.r"], rtol=0, atol=0)


@pytest.mark.parametrize(("code", "mode"), [("1", "mrac"), ("4", "l1")])
def test_container_fmu_parameters(built, tmp_path, code, mode):
    """Lambda, rho and mode of the container set the scenario (here lambda0.5-rho10, MRAC
    and L1)."""
    d = _fmpy_simulate(built / "ClosedLoop.fmu", tmp_path / "cl.csv",
                       "--output-interval", "0.001", "--stop-time", "3",
                       "--start-values", "Lambda", "0.5", "rho", "10", "mode", code)
    ours = run_ssp(built / "ClosedLoop.ssp", scenario="lambda0.5-rho10", mode=mode,
                   stop_time=3.0).data
    np.testing.assert_allclose(d["theta"], ours["plant.theta"], rtol=0, atol=1e-12)
    assert d["u_rc"].max() == 0.0  # MRAC: no robust term


# ------------------------------------------------------------------ libcosim
LIBCOSIM_SCRIPT = r"""
import sys, numpy as np
from libcosimpy.CosimExecution import CosimExecution
from libcosimpy.CosimObserver import CosimObserver
from libcosimpy.CosimEnums import CosimVariableType
from libcosimpy.CosimLogging import log_output_level, CosimLogLevel
log_output_level(CosimLogLevel.ERROR)
runs = []
for _ in range(3):  # three executions in one process: the same result each time
    ex = CosimExecution.from_ssp_file(sys.argv[1])   # step size from the SSD's OSP annotation
    ts = CosimObserver.create_time_series()
    ex.add_observer(ts)
    last = CosimObserver.create_last_value()
    ex.add_observer(last)
    idx = ex.slave_index_from_instance_name("plant")
    ref = {v.name.decode(): v.reference for v in ex.slave_variables(idx)}
    if len(sys.argv) > 4:  # the controller's mode, set as an initial value
        c = ex.slave_index_from_instance_name("controller")
        mode_vr = {v.name.decode(): v.reference for v in ex.slave_variables(c)}["mode"]
        ex.integer_initial_value(c, mode_vr, int(sys.argv[4]))
    ts.start_time_series(idx, ref["theta"], CosimVariableType.REAL)
    assert ex.simulate_until(int(float(sys.argv[2]) * 1e9))
    t, _, theta = ts.time_series_real_samples(idx, ref["theta"], from_step=0,
                                              sample_count=100000)
    runs.append(np.column_stack([np.array(t) * 1e-9, theta]))
assert all(np.array_equal(r, runs[0]) for r in runs), "libcosim runs differ"
np.save(sys.argv[3], runs[0])
cidx = ex.slave_index_from_instance_name("controller")
cref = {v.name.decode(): v.reference for v in ex.slave_variables(cidx)}
print(last.last_real_values(idx, [ref["Lambda"]])[0],
      last.last_real_values(cidx, [cref["rho_lambda"]])[0])
"""


def test_ssp_unchanged_in_libcosim_agrees_with_our_runner(built, tmp_path):
    """libcosim (Open Simulation Platform, from PyPI) loads ClosedLoop.ssp as it is: it
    applies the SSD's default parameter bindings and takes the 1 ms step from the OSP
    annotation. Its connections are exchanged after each step (Jacobi), a lag of one step
    on u: theta agrees with our Gauss-Seidel runner to 1e-4 rad over 5 s (measured 2.2e-5).
    Run in a subprocess: libcosim loads its own copies of the FMUs."""
    pytest.importorskip("libcosimpy")
    script = tmp_path / "lc.py"
    script.write_text(LIBCOSIM_SCRIPT)
    out = tmp_path / "lc.npy"
    res = subprocess.run([sys.executable, str(script), str(built / "ClosedLoop.ssp"), "5",
                          str(out)], capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr
    lc = np.load(out)
    ours = run_ssp(built / "ClosedLoop.ssp", stop_time=5.0).data
    n = len(lc)
    assert n >= 5000 and lc[1, 0] == pytest.approx(1e-3)
    dev = np.max(np.abs(lc[:, 1] - ours["plant.theta"][:n]))
    assert dev < 1e-4
    # the SSD's default bindings were applied (the FMU's own defaults are Lambda = 1)
    lam, rho = (float(x) for x in res.stdout.split())
    assert (lam, rho) == (0.8, 1.0)


def test_l1_in_libcosim_is_our_jacobi_run(built, tmp_path):
    """Mode 4 (L1) set through libcosim's initial values: libcosim exchanges after each
    step, and our runner with the Jacobi coupling gives theta within 1e-9 over 3 s (three
    runs in libcosim's process, the same each time)."""
    pytest.importorskip("libcosimpy")
    script = tmp_path / "lc.py"
    script.write_text(LIBCOSIM_SCRIPT)
    out = tmp_path / "lc.npy"
    res = subprocess.run([sys.executable, str(script), str(built / "ClosedLoop.ssp"), "3",
                          str(out), "4"], capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr
    lc = np.load(out)
    ours = run_ssp(built / "ClosedLoop.ssp", mode="l1", stop_time=3.0, coupling="jacobi").data
    n = len(lc)
    assert n >= 3000
    assert np.max(np.abs(ours["controller.sigma_m_hat"])) > 0
    dev = np.max(np.abs(lc[:, 1] - ours["plant.theta"][:n]))
    assert dev < 1e-9, dev


ECOS_SCRIPT = r"""
import sys, numpy as np
from ecospy import EcosSimulation
runs = []
for _ in range(3):  # three simulations in one process
    with EcosSimulation(step_size=1e-3, ssp_path=sys.argv[1]) as sim:
        # Ecos does not apply the SSD's parameter bindings: the default set, by hand
        sim.set_real("plant::Lambda", 0.8)
        sim.set_real("controller::rho_lambda", 1.0)
        sim.set_real("controller::rho_theta", 1.0)
        sim.init()
        theta = []
        for _ in range(int(float(sys.argv[2]) * 1000)):
            sim.step()
            theta.append(sim.get_real("plant::theta"))
        sim.terminate()
    runs.append(np.array(theta))
assert all(np.array_equal(r, runs[0]) for r in runs), "Ecos runs differ"
np.save(sys.argv[3], runs[0])
"""


def test_ssp_in_ecos_three_times_agrees_with_our_runner(built, tmp_path):
    """Ecos (ecospy from PyPI, with Intel's tbb) loads ClosedLoop.ssp as it is, runs it three
    times in one process with identical results; it exchanges after each step (a lag of
    one step on u, as libcosim): theta within 1e-4 rad of our runner over 2 s (measured
    2.1e-5 over 1 s). Its time is a running sum (0.9990000000000008 after 999 steps): our
    FMUs accept that as the expected communication point."""
    import os
    import sysconfig

    script = tmp_path / "ecos.py"  # (ecospy is a dev dependency; it loads only in the child)
    script.write_text(ECOS_SCRIPT)
    out = tmp_path / "ecos.npy"
    libdir = Path(sysconfig.get_paths()["purelib"]).parents[1]  # <venv>/lib, holds libtbb
    env = dict(os.environ, LD_LIBRARY_PATH=str(libdir))
    res = subprocess.run([sys.executable, str(script), str(built / "ClosedLoop.ssp"), "2",
                          str(out)], capture_output=True, text=True, timeout=600, env=env)
    assert res.returncode == 0, res.stderr[-2000:]
    theta = np.load(out)
    ours = run_ssp(built / "ClosedLoop.ssp", stop_time=2.0).data["plant.theta"]
    assert len(theta) == 2000 and np.max(np.abs(theta - ours[1:])) < 1e-4
    assert np.max(np.abs(theta)) > 0.01


TOOLBOX_SCRIPT = r"""
import sys, fmpy, numpy as np
runs = [np.array(fmpy.simulate_fmu(sys.argv[1], stop_time=1.0, output_interval=0.001,
                                   output=["aircraftshortperiod.theta"])
                 ["aircraftshortperiod.theta"]) for _ in range(3)]
assert all(np.array_equal(r, runs[0]) for r in runs), "container runs differ"
np.save(sys.argv[2], runs[0])
"""


def test_toolbox_container_from_the_ssp_three_times(built, tmp_path):
    """fmu-manipulation-toolbox's C container (fmucontainer) built from ClosedLoop.ssp: our
    three pythonfmu FMUs in its process, run three times by fmpy in one process with
    identical results. It ignores the SSP's parameter bindings (the FMUs' defaults apply:
    Lambda 1) and exchanges after each step: theta within 1e-4 rad of our runner with
    Lambda 1 (measured 2.1e-5 over 1 s)."""
    shutil.copy(built / "ClosedLoop.ssp", tmp_path / "ClosedLoop.ssp")
    tool = Path(sys.executable).parent / "fmucontainer"
    res = subprocess.run([str(tool), "-container", "ClosedLoop.ssp:0.001", "-fmu-directory",
                          str(tmp_path)], capture_output=True, text=True, timeout=600,
                         cwd=tmp_path)
    assert (tmp_path / "ClosedLoop.fmu").is_file(), res.stdout[-2000:] + res.stderr[-2000:]
    script = tmp_path / "tb.py"
    script.write_text(TOOLBOX_SCRIPT)
    out = tmp_path / "tb.npy"
    res = subprocess.run([sys.executable, str(script), str(tmp_path / "ClosedLoop.fmu"),
                          str(out)], capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr[-2000:]
    theta = np.load(out)
    ours = run_ssp(built / "ClosedLoop.ssp", stop_time=1.0,
                   overrides={"plant": {"Lambda": 1.0}}).data["plant.theta"]
    assert len(theta) == 1001 and np.max(np.abs(theta - ours)) < 1e-4


# ------------------------------------------------------------------ open-loop CLI runs
def test_open_loop_controller_from_fmpy_cli(built, tmp_path):
    """`fmpy simulate RobustAdaptiveController.fmu --input-file controller_in.csv` with the
    shipped inputs (a recorded closed loop, 10 ms samples). Checked through the integral
    state (eq. 2): xe(t_k) = sum_j<k h (r - theta)(t_j), the integral with each input held
    over its step (zero-order hold, as the FMU specifies), to 1e-9.
    (fmpy records the outputs at t + h after setting the inputs of t, so u, a direct
    feedthrough of inputs with gains up to 250, is not compared point by point.)"""
    inp = MODEL_SRC / "inputs" / "controller_in.csv"
    d = _fmpy_simulate(built / "RobustAdaptiveController.fmu", tmp_path / "c.csv",
                       "--input-file", str(inp), "--output-interval", "0.001",
                       "--stop-time", "10", "--output-variables", "u", "u_rc", "xe")
    rec = np.loadtxt(inp, delimiter=",", skiprows=1)
    t = d["time"]
    err = np.interp(t, rec[:, 0], rec[:, 1]) - np.interp(t, rec[:, 0], rec[:, 3])
    xe = np.concatenate([[0.0], np.cumsum(err[:-1] * np.diff(t))])
    assert np.max(np.abs(d["xe"] - xe)) < 1e-9
    assert np.all(np.isfinite(d["u"])) and np.max(np.abs(d["u"])) < 0.2


def test_open_loop_plant_from_fmpy_cli(built, tmp_path):
    inp = MODEL_SRC / "inputs" / "plant_in.csv"
    d = _fmpy_simulate(built / "AircraftShortPeriod.fmu", tmp_path / "p.csv",
                       "--input-file", str(inp), "--output-interval", "0.001",
                       "--stop-time", "10", "--start-values", "Lambda", "0.8")
    rec = np.loadtxt(MODEL_SRC / "inputs" / "controller_in.csv", delimiter=",", skiprows=1)
    theta_at = np.interp(rec[:, 0], d["time"], d["theta"])
    assert np.max(np.abs(theta_at - rec[:, 3])) < 5e-4



# ------------------------------------------------------------------ a host with no Python in it
def test_plant_fmu_in_a_c_host_without_preload_matches_fmpy(built, c_host, tmp_path):
    """A non-Python host needs no LD_PRELOAD: our binary (racfmu.export.shim) loads libpython
    itself; only numpy must be on the embedded interpreter's path (PYTHONPATH). Without
    it instantiation fails with the Python error in the log, not a crash. With it the
    plant FMU (eq. 32-34) in the C host gives, bit for bit, what fmpy's FMU2Slave gives in
    this Python process; the host exits 0."""
    fmu, fmu_dir = built / "AircraftShortPeriod.fmu", tmp_path / "plant"
    bare = host_env(preload=False)  # no LD_PRELOAD, no PYTHONPATH
    res, _, _ = run_plant(c_host, fmu, fmu_dir, dict(bare, RACFMU_LIBPYTHON="/nonexistent.so"))
    assert res.returncode == 1, res.stderr
    assert "cannot load libpython 3.11: tried /nonexistent.so" in res.stderr, res.stderr

    res, out, vr = run_plant(c_host, fmu, fmu_dir, dict(bare, PYTHONPATH=host_env()[
        "PYTHONPATH"]))
    assert res.returncode == 0, res.stderr[-2000:]
    c_rows = np.loadtxt(res.stdout.splitlines()[1:], delimiter=",")
    assert c_rows.shape == (2001, 4)

    md = read_model_description(str(fmu))
    py_rows = fmpy_rows(fmu_dir, md, {vr["u"]: 0.01, vr["Lambda"]: 0.8}, out, 2.0)
    np.testing.assert_array_equal(c_rows[:, 1:], py_rows)
    assert np.max(np.abs(py_rows[:, 1])) > 1e-4  # theta moved: not a trivial comparison


def test_controller_fmu_in_a_c_host_without_preload_matches_fmpy(built, c_host, tmp_path):
    """The controller (eq. 2, 5-11) in the C host, no LD_PRELOAD: inputs held (r = 0.08,
    alpha = 0.01, theta = 0.02, q = 0), 1 s at 1 ms; u, xe and lambda_hat[1] equal fmpy's
    FMU2Slave bit for bit."""
    fmu, fmu_dir = built / "RobustAdaptiveController.fmu", tmp_path / "ctrl"
    with zipfile.ZipFile(fmu) as z:
        z.extractall(fmu_dir)
    md = read_model_description(str(fmu))
    vr = {v.name: v.valueReference for v in md.modelVariables}
    out = [vr["u"], vr["xe"], vr["lambda_hat[1]"]]
    held = {"r": 0.08, "alpha": 0.01, "theta": 0.02, "q": 0.0}
    env = dict(host_env(preload=False), PYTHONPATH=host_env()["PYTHONPATH"])
    cmd = [str(c_host), str(fmu_dir), md.coSimulation.modelIdentifier, md.guid, "1", "0.001",
           ",".join(map(str, out)), *(f"{vr[k]}={v}" for k, v in held.items())]
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=300, env=env)
    assert res.returncode == 0, res.stderr[-2000:]
    c_rows = np.loadtxt(res.stdout.splitlines()[1:], delimiter=",")

    rows = fmpy_rows(fmu_dir, md, {vr[k]: v for k, v in held.items()}, out, 1.0)
    np.testing.assert_array_equal(c_rows[:, 1:], rows)
    assert abs(rows[-1][1]) > 0.01  # xe integrated r - theta: not a trivial comparison
