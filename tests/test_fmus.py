"""Built FMUs and ClosedLoop.ssp: validation, then runs under real masters (fmpy's
FMU2Slave, our Gauss-Seidel runner, fmpy.ssp.simulate_ssp); the FMI behaviours of
docs/design.md section 3 (error statuses, state round trip, reset, independence)."""

from __future__ import annotations

import math
import subprocess
import sys
import zipfile
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave
from fmpy.validation import validate_fmu
from racfmu.battery.host import logging_callbacks
from racfmu.cosim import run_ssp
from racfmu.fmi.interface import FMU_NAMES
from racfmu.runtime import command, core, plant
from racfmu.study import simulate


class Instance:
    """An FMU2Slave with captured log messages, addressed by variable name."""

    def __init__(self, fmu: Path, name: str = "inst", unzip: Path | None = None,
                 extracted: str | None = None) -> None:
        """``extracted``: the folder of an FMU extracted already (and maybe loaded: writing
        its binary again would pull it from under the process)."""
        self.md = read_model_description(str(fmu))
        self.vars = {v.name: v for v in self.md.modelVariables}
        self.unzip = extracted or extract(str(fmu), unzipdir=str(unzip) if unzip else None)
        self.log: list[tuple[int, str]] = []

        def on_log(env, inst, status, cat, msg):
            self.log.append((status, msg.decode()))

        self._cb = logging_callbacks(on_log)
        self.fmu = FMU2Slave(guid=self.md.guid, unzipDirectory=self.unzip,
                             modelIdentifier=self.md.coSimulation.modelIdentifier,
                             instanceName=name)
        self.fmu.instantiate(callbacks=self._cb, loggingOn=True)

    def init(self, **params) -> None:
        self.fmu.setupExperiment(startTime=0.0)
        self.set(**params)
        self.fmu.enterInitializationMode()
        self.fmu.exitInitializationMode()

    def set(self, **values) -> None:
        for name, v in values.items():
            var = self.vars[name]
            if var.type == "Real":
                self.fmu.setReal([var.valueReference], [float(v)])
            elif var.type == "Integer":
                self.fmu.setInteger([var.valueReference], [int(v)])
            else:
                self.fmu.setBoolean([var.valueReference], [bool(v)])

    def set_named(self, values: dict) -> None:
        for name, v in values.items():
            self.fmu.setReal([self.vars[name].valueReference], [float(v)])

    def get(self, *names: str) -> list[float]:
        return self.fmu.getReal([self.vars[n].valueReference for n in names])

    def close(self) -> None:
        from fmpy.fmi1 import FMICallException

        try:
            self.fmu.terminate()
        except FMICallException:
            pass  # not initialized, or in state Error: FMI 2.0 forbids fmi2Terminate there
        finally:
            self.fmu.freeInstance()


CTRL_OUT = ("u", "u_bl", "u_ad", "u_rc", "xe", "xm[1]", "xm[4]", "e[2]", "lambda_hat[1]",
            "theta_hat[2]")


def drive_controller(inst: Instance, n: int, h: float = 1e-3, t0: float = 0.0) -> np.ndarray:
    """Open-loop drive with smooth inputs; returns the recorded outputs per step."""
    rows = []
    for k in range(n):
        t = t0 + k * h
        inst.set_named({"r": 0.08, "alpha": 0.02 * math.sin(3 * t), "theta": 0.05 * t,
                        "q": 0.01 * math.cos(2 * t)})
        rows.append(inst.get(*CTRL_OUT))
        inst.fmu.doStep(t, h)
    return np.array(rows)


# ------------------------------------------------------------------ validation
@pytest.mark.parametrize("name", FMU_NAMES)
def test_fmpy_validate_has_no_problems(built, name):
    assert validate_fmu(str(built / f"{name}.fmu")) == []


@pytest.mark.parametrize("name", FMU_NAMES)
def test_every_real_declares_a_defined_unit(built, name):
    md = read_model_description(str(built / f"{name}.fmu"))
    defined = {u.name for u in md.unitDefinitions}
    assert {"rad"} <= defined
    for v in md.modelVariables:
        if v.type == "Real":
            assert v.unit in defined, v.name


def test_controller_interface_contract(built):
    """docs/design.md section 3: exact names, causalities, defaults; u depends on the inputs."""
    md = read_model_description(str(built / "RobustAdaptiveController.fmu"))
    v = {x.name: x for x in md.modelVariables}
    for n in ("r", "alpha", "theta", "q"):
        assert v[n].causality == "input"
    for n in ("u", "u_bl", "u_ad", "u_rc", "xe", *[f"xm[{i}]" for i in range(1, 5)],
              *[f"e[{i}]" for i in range(1, 5)], *[f"lambda_hat[{i}]" for i in range(1, 5)],
              "theta_hat[1]", "theta_hat[2]"):
        assert v[n].causality == "output", n
    assert [float(v[f"Kx[{i}]"].start) for i in range(1, 5)] == [-0.7406, 1.1521, 0.7718,
                                                                 -0.5157]
    assert [float(v[f"Krc[{i}]"].start) for i in range(1, 5)] == [17.9856, 251.507, 56.988,
                                                                  -181.7316]
    assert v["mode"].type == "Integer" and int(v["mode"].start) == 2
    assert v["P_auto"].type == "Boolean"
    assert v["Ap[3,1]"].start == "-2.6923" or float(v["Ap[3,1]"].start) == -2.6923
    assert v["alpha"].unit == "rad" and v["q"].unit == "rad/s" and v["xe"].unit == "rad.s"
    deps = {o.variable.name: {d.name for d in o.dependencies} for o in md.outputs}
    assert deps["u"] == {"alpha", "theta", "q"}  # r drives only the states' ODE
    assert deps["xm[1]"] == set()  # a state of the controller: no direct feedthrough
    assert deps["e[1]"] == {"alpha"} and deps["e[3]"] == {"q"} and deps["e[4]"] == set()


def test_declared_feedthrough_is_the_real_one(built):
    """ModelStructure (from the interface table) against the FMU itself: at one
    communication point, changing r leaves u and e unchanged, changing alpha moves u and
    e[1] but not e[2] or xm[1] (a wrong dependency list either hides a loop or invents one)."""
    inst = Instance(built / "RobustAdaptiveController.fmu")
    inst.init()
    inst.set(r=0.05, alpha=0.01, theta=0.02, q=0.0)
    inst.fmu.doStep(0.0, 1e-3)
    names = ("u", "e[1]", "e[2]", "e[4]", "xm[1]")
    base = inst.get(*names)
    inst.set(r=-0.3)
    assert inst.get(*names) == base
    inst.set(alpha=0.02)
    moved = dict(zip(names, (a != b for a, b in zip(inst.get(*names), base, strict=True)),
                     strict=True))
    assert moved == {"u": True, "e[1]": True, "e[2]": False, "e[4]": False, "xm[1]": False}
    inst.close()


# ------------------------------------------------------------------ FMU2Slave runs
def test_controller_fmu_matches_core(built, model):
    """The FMU is a thin adapter: its outputs equal the core's, step for step."""
    inst = Instance(built / "RobustAdaptiveController.fmu")
    inst.init(rho_lambda=10.0, rho_theta=10.0)
    got = drive_controller(inst, 200)
    inst.close()
    p, d = model.plant, model.design
    cfg = core.make_controller(Ap=p.Ap, Bp=p.Bp, Cp=p.Cp, Kx=d.Kx_paper, Krc=d.Krc_paper,
                               rho_lambda=10.0, rho_theta=10.0)
    s = core.initial_state(cfg)
    for k in range(200):
        t = k * 1e-3
        xp = (0.02 * math.sin(3 * t), 0.05 * t, 0.01 * math.cos(2 * t))
        co = core.control(cfg, s, xp)
        assert got[k, 0] == co.u and got[k, 3] == co.u_rc
        assert got[k, 8] == s[5]
        s = core.step(cfg, s, 0.08, xp, 1e-3)


def test_direct_feedthrough_same_communication_point(built):
    """u read after setting the inputs reflects them at once (no extra step of delay)."""
    inst = Instance(built / "RobustAdaptiveController.fmu")
    inst.init()
    inst.set_named({"theta": 0.1})
    u1 = inst.get("u")[0]
    inst.set_named({"theta": 0.2})
    u2 = inst.get("u")[0]
    inst.close()
    kx2, krc2 = 1.1521, 251.507
    assert u2 - u1 == pytest.approx(0.1 * (kx2 + krc2), rel=1e-12)


def test_bad_parameter_is_an_error_naming_variable(built):
    """rho_lambda = -1 is outside its declared range (min 0): setReal returns fmi2Error
    naming variable, expected and actual value, and the value is not applied."""
    inst = Instance(built / "RobustAdaptiveController.fmu")
    inst.fmu.setupExperiment(startTime=0.0)
    with pytest.raises(Exception, match="status 3"):
        inst.set(rho_lambda=-1.0)
    assert any("rho_lambda: expected >= 0, got -1" in m for s, m in inst.log if s == 3)
    assert inst.get("rho_lambda") == [1.0]
    inst.close()


@pytest.mark.parametrize("params,match", [
    ({"Kx[4]": 0.0}, "Kx: expected A_m = A + B Kx^T Hurwitz"),
    ({"P_auto": False, "P[1,1]": -1.0}, "P: expected"),
])
def test_controller_parameter_checks(built, params, match):
    """A parameter set the runtime rejects at initialization: exitInitializationMode
    returns fmi2Error with the message, and doStep is then refused (state Error)."""
    inst = Instance(built / "RobustAdaptiveController.fmu")
    inst.fmu.setupExperiment(startTime=0.0)
    for k, v in params.items():
        inst.set(**{k: v})
    inst.fmu.enterInitializationMode()
    with pytest.raises(Exception, match="status 3"):
        inst.fmu.exitInitializationMode()
    assert any(match in m for s, m in inst.log if s == 3), inst.log
    with pytest.raises(Exception, match="status 3"):
        inst.fmu.doStep(0.0, 1e-3)
    assert "fmi2DoStep must not be called in state Error" in inst.log[-1][1]
    inst.fmu.reset()  # usable again after fmi2Reset
    inst.init()
    inst.fmu.doStep(0.0, 1e-3)
    inst.close()


@pytest.mark.parametrize("params,match", [
    ({"Krc[3]": float("nan")}, "fmi2SetReal: Krc[3]: expected a finite number, got nan"),
    ({"mode": 9}, "fmi2SetInteger: mode: expected a value in [0, 4], got 9"),
    ({"rho_theta": -1e-3}, "fmi2SetReal: rho_theta: expected >= 0, got -0.001"),
])
def test_controller_values_refused_at_set(built, params, match):
    inst = Instance(built / "RobustAdaptiveController.fmu")
    for k, v in params.items():
        with pytest.raises(Exception, match="status 3"):
            inst.set(**{k: v})
    assert any(match in m for s, m in inst.log if s == 3), inst.log
    inst.init()  # the refused value was not applied
    inst.close()


def test_plant_parameter_check(built):
    inst = Instance(built / "AircraftShortPeriod.fmu")
    with pytest.raises(Exception, match="status 3"):
        inst.init(Lambda=0.0)
    assert any("Lambda: expected > 0, got 0" in m for s, m in inst.log if s == 3), inst.log
    inst.close()


def test_non_finite_input_is_refused_and_state_unchanged(built):
    inst = Instance(built / "RobustAdaptiveController.fmu")
    inst.init()
    drive_controller(inst, 10)
    before = inst.get(*CTRL_OUT[4:])
    with pytest.raises(Exception, match="status 3"):
        inst.set_named({"alpha": float("nan")})
    assert any("fmi2SetReal: alpha: expected a finite number, got nan" in m
               for s, m in inst.log if s == 3)
    assert inst.get(*CTRL_OUT[4:]) == before
    inst.fmu.doStep(0.01, 1e-3)  # the instance goes on
    inst.close()


def test_state_round_trip_bit_for_bit(built):
    """getFMUstate / setFMUstate and (de)serialization reproduce a run exactly."""
    inst = Instance(built / "RobustAdaptiveController.fmu")
    inst.init(rho_lambda=10.0, rho_theta=10.0)
    drive_controller(inst, 100)
    st = inst.fmu.getFMUstate()
    blob = inst.fmu.serializeFMUstate(st)
    first = drive_controller(inst, 100, t0=0.1)
    inst.fmu.setFMUstate(st)
    second = drive_controller(inst, 100, t0=0.1)
    inst.fmu.setFMUstate(inst.fmu.deSerializeFMUstate(blob))
    third = drive_controller(inst, 100, t0=0.1)
    inst.close()
    assert np.array_equal(first, second) and np.array_equal(first, third)


def test_plant_state_round_trip(built):
    inst = Instance(built / "AircraftShortPeriod.fmu")
    inst.init()
    for k in range(50):
        inst.set_named({"u": 0.01})
        inst.fmu.doStep(k * 1e-3, 1e-3)
    st = inst.fmu.getFMUstate()
    a = [inst.fmu.doStep((50 + k) * 1e-3, 1e-3) or inst.get("alpha", "q") for k in range(50)]
    inst.fmu.setFMUstate(st)
    b = [inst.fmu.doStep((50 + k) * 1e-3, 1e-3) or inst.get("alpha", "q") for k in range(50)]
    inst.close()
    assert a == b


def test_reset_returns_to_initial_state(built):
    inst = Instance(built / "RobustAdaptiveController.fmu")
    inst.init(rho_lambda=10.0, rho_theta=10.0)
    first = drive_controller(inst, 50)
    inst.fmu.reset()
    inst.init(rho_lambda=10.0, rho_theta=10.0)
    again = drive_controller(inst, 50)
    inst.close()
    assert np.array_equal(first, again)


def test_two_instances_are_independent(built, tmp_path):
    a = Instance(built / "RobustAdaptiveController.fmu", "a", tmp_path / "a")
    b = Instance(built / "RobustAdaptiveController.fmu", "b", tmp_path / "b")
    a.init(rho_lambda=10.0, rho_theta=10.0)
    b.init(rho_lambda=0.01, rho_theta=0.01)
    ra, rb = [], []
    for k in range(100):  # interleaved calls
        ra.append(drive_controller(a, 1, t0=k * 1e-3)[0])
        rb.append(drive_controller(b, 1, t0=k * 1e-3)[0])
    a.close()
    b.close()
    solo = Instance(built / "RobustAdaptiveController.fmu", "solo", tmp_path / "s")
    solo.init(rho_lambda=10.0, rho_theta=10.0)
    alone = drive_controller(solo, 100)
    solo.close()
    assert np.array_equal(np.array(ra), alone)
    assert not np.array_equal(np.array(ra), np.array(rb))


def test_variable_communication_step(built, model):
    """The step may change between calls; the result equals the core with the same steps."""
    inst = Instance(built / "RobustAdaptiveController.fmu")
    inst.init()
    p, d = model.plant, model.design
    cfg = core.make_controller(Ap=p.Ap, Bp=p.Bp, Cp=p.Cp, Kx=d.Kx_paper, Krc=d.Krc_paper,
                               rho_lambda=1.0, rho_theta=1.0)
    s = core.initial_state(cfg)
    t = 0.0
    for h in (1e-3, 2.5e-3, 5e-4, 1e-2, 1e-3):
        xp = (0.01, 0.02, 0.0)
        inst.set_named({"r": 0.05, "alpha": xp[0], "theta": xp[1], "q": xp[2]})
        inst.fmu.doStep(t, h)
        s = core.step(cfg, s, 0.05, xp, h)
        t += h
    got = inst.get("xe", "xm[1]", "lambda_hat[2]")
    inst.close()
    assert got == [s[0], s[1], s[6]]


def test_version_mismatch_is_refused(built, tmp_path):
    """An FMU built from another racfmu build refuses to share this process's copy."""
    src = built / "PitchCommand.fmu"
    dst = tmp_path / "PitchCommand.fmu"
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dst, "w") as zout:
        for item in zin.infolist():
            data = zin.read(item.filename)
            if item.filename == "resources/PitchCommand.py":
                text = data.decode()
                i = text.index('PACKAGE_DIGEST = "') + len('PACKAGE_DIGEST = "')
                data = (text[:i] + "0" * 64 + text[i + 64:]).encode()
            zout.writestr(item, data)
    md = read_model_description(str(dst))
    messages: list[str] = []
    cb = logging_callbacks(lambda env, inst, status, cat, msg: messages.append(msg.decode()))
    fmu = FMU2Slave(guid=md.guid, unzipDirectory=extract(str(dst)),
                    modelIdentifier=md.coSimulation.modelIdentifier, instanceName="old")
    with pytest.raises(Exception, match="instantiate"):
        fmu.instantiate(callbacks=cb)
    # pythonfmu drops the slave's exception; our binary still tells the host why
    assert any("racfmu package mismatch: this FMU was built with racfmu digest 000000000000"
               in m for m in messages), messages


# ------------------------------------------------------------------ masters
@pytest.fixture(scope="module")
def inprocess_short(model):
    def run(Lam, rho, mode, T):
        p, d = model.plant, model.design
        cfg = core.make_controller(Ap=p.Ap, Bp=p.Bp, Cp=p.Cp, Kx=d.Kx_paper, Krc=d.Krc_paper,
                                   rho_lambda=rho, rho_theta=rho, mode=mode)
        return simulate.run(simulate.LoopSetup(cfg, plant.plant_from_model(p, Lambda=Lam),
                                               command.make_command()), T, 1e-3)
    return run


def test_runner_on_ssp_equals_inprocess_core(built, inprocess_short):
    """Our Gauss-Seidel master through the FMUs reproduces the in-process loop exactly."""
    res = run_ssp(built / "ClosedLoop.ssp", scenario="lambda0.5-rho10", mode="mrac",
                  stop_time=5.0)
    ref = inprocess_short(0.5, 10.0, core.MRAC, 5.0)
    np.testing.assert_array_equal(res.data["plant.theta"], ref["theta"])
    np.testing.assert_array_equal(res.data["controller.u"], ref["u"])
    np.testing.assert_array_equal(res.data["controller.lambda_hat[3]"], ref["lambda_hat[3]"])


def test_ssp_default_parameter_set_is_headline_case(built, inprocess_short):
    res = run_ssp(built / "ClosedLoop.ssp", stop_time=1.0)
    assert res.parameters["plant"]["Lambda"] == 0.8
    assert res.parameters["controller"]["rho_lambda"] == 1.0 and res.mode == "robust"
    ref = inprocess_short(0.8, 1.0, core.ROBUST, 1.0)
    np.testing.assert_array_equal(res.data["plant.alpha"], ref["alpha"])


def test_fmpy_simulate_ssp_agrees_within_one_step_lag(built, inprocess_short):
    """fmpy.ssp.simulate_ssp (a second master) ignores the SSD's own bindings (we pass the
    scenario as parameter_set) and lags every connection by one step (Jacobi exchange
    after doStep). Its theta matches our runner to 2e-4 rad over 3 s at 1 ms."""
    from fmpy.ssp.simulation import simulate_ssp

    ps = SimpleNamespace(parameters=[
        SimpleNamespace(name="controller.rho_lambda", value=1.0),
        SimpleNamespace(name="controller.rho_theta", value=1.0),
        SimpleNamespace(name="plant.Lambda", value=0.8),
    ])
    res = simulate_ssp(str(built / "ClosedLoop.ssp"), stop_time=3.0, step_size=1e-3,
                       parameter_set=ps)
    ref = inprocess_short(0.8, 1.0, core.ROBUST, 3.0)
    n = min(len(res), len(ref))
    # fmpy records after the step: row i holds the values at t_i + h
    theta_fmpy = res["plant.theta"][: n - 1]
    theta_ref = ref["theta"][1:n]
    assert np.max(np.abs(theta_fmpy - theta_ref)) < 2e-4


# ------------------------------------------------------------------ CLI
def _cli(*args):
    return subprocess.run([sys.executable, "-m", "racfmu.cli", *args], capture_output=True,
                          text=True, timeout=300)


def test_cli_simulate_writes_csv_and_plot(built, tmp_path):
    out, png = tmp_path / "o.csv", tmp_path / "o.png"
    res = _cli("simulate", str(built / "ClosedLoop.ssp"), "--scenario", "lambda0.8-rho0.01",
               "--mode", "mrac", "--stop-time", "0.5", "--out", str(out), "--plot", str(png))
    assert res.returncode == 0, res.stderr
    header = out.read_text().splitlines()[0].split(",")
    assert header[0] == "time" and "controller.u" in header and "plant.theta" in header
    assert len(out.read_text().splitlines()) == 502
    assert png.stat().st_size > 1000
    # the file holds the master's result to the last digit (%.17g round-trips doubles)
    csv = np.loadtxt(out, delimiter=",", skiprows=1)
    ref = run_ssp(built / "ClosedLoop.ssp", scenario="lambda0.8-rho0.01", mode="mrac",
                  stop_time=0.5).data
    for i, name in enumerate(header):
        np.testing.assert_array_equal(csv[:, i], ref[name], err_msg=name)


@pytest.mark.parametrize("args,match", [
    (["--scenario", "nope"], "unknown scenario 'nope'"),
    (["--mode", "fast"], "invalid choice: 'fast'"),
    (["--step-size", "0"], "expected a positive number"),
    (["--stop-time", "1", "--step-size", "0.3"], "expected a divisor of the stop time"),
])
def test_cli_simulate_bad_input(built, tmp_path, args, match):
    res = _cli("simulate", str(built / "ClosedLoop.ssp"), *args, "--out", str(tmp_path / "o"))
    assert res.returncode == 2
    assert "Traceback" not in res.stderr
    assert match in res.stderr.strip().splitlines()[-1]


def test_cli_simulate_corrupt_or_incomplete_ssp(built, tmp_path):
    bad = tmp_path / "bad.ssp"
    bad.write_bytes(b"not a zip")
    res = _cli("simulate", str(bad), "--out", str(tmp_path / "o.csv"))
    assert res.returncode == 2 and "not a valid SSP" in res.stderr
    partial = tmp_path / "partial.ssp"
    with zipfile.ZipFile(built / "ClosedLoop.ssp") as zin, zipfile.ZipFile(partial, "w") as z:
        for n in zin.namelist():
            if not n.endswith("AircraftShortPeriod.fmu"):
                z.writestr(n, zin.read(n))
    res = _cli("simulate", str(partial), "--out", str(tmp_path / "o.csv"))
    assert res.returncode == 2 and "AircraftShortPeriod.fmu not in the archive" in res.stderr
    res = _cli("simulate", str(tmp_path / "missing.ssp"), "--out", str(tmp_path / "o.csv"))
    assert res.returncode == 2 and "SSP file not found" in res.stderr


def test_runner_reports_divergence_as_a_result(built):
    """At h = 20 ms the paper's K_rc (fastest pole 201 rad/s) makes the sampled loop
    unstable: the plant ends the run (fmi2Discard, fmi2Terminated) once |x_p| leaves
    plant.DIVERGENCE_BOUND, and the runner returns the data up to then with the time:
    a result ("diverged at t"), not a failure."""
    res = run_ssp(built / "ClosedLoop.ssp", scenario="lambda0.5-rho10", mode="robust",
                  step_size=0.02, stop_time=10.0)
    assert res.diverged_at is not None and 2.0 < res.diverged_at < 5.0
    assert len(res.data) == round(res.diverged_at / 0.02)
    assert np.all(np.isfinite(res.data["plant.alpha"]))
    ok = run_ssp(built / "ClosedLoop.ssp", scenario="lambda0.5-rho10", mode="robust",
                 step_size=0.005, stop_time=1.0)
    assert ok.diverged_at is None and len(ok.data) == 201


def test_plant_fmu_actuator_option(built):
    """tau_act > 0 adds a first-order actuator (not in the paper): delta_e follows
    u (1 - e^{-t/tau}); with the default tau_act = 0, delta_e is u itself."""
    inst = Instance(built / "AircraftShortPeriod.fmu")
    inst.init(tau_act=0.05)
    for k in range(300):
        inst.set_named({"u": 0.1})
        inst.fmu.doStep(k * 1e-3, 1e-3)
    assert inst.get("delta_e")[0] == pytest.approx(0.1 * (1 - math.exp(-0.3 / 0.05)),
                                                   rel=1e-9)
    inst.close()
    plain = Instance(built / "AircraftShortPeriod.fmu", "plain")
    plain.init()
    plain.set_named({"u": 0.07})
    assert plain.get("delta_e")[0] == 0.07
    plain.close()
