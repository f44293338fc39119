"""The native twin: the C FMUs of build/native against the Python FMUs.

What is checked, and which mutation each check catches:

- the modelDescriptions (FMI 2.0 and 3.0) against the Python FMUs' in every attribute: a
  row dropped, a start value or a range not written from the interface table;
- cross-validation: the native closed loop against the Python FMUs' closed loop over 30 s at
  1 ms in every mode (eq. 6-11: modes 0-3), the paper's three scenarios (eq. 32-34), the
  robustness scenarios (failure, noise, saturation with anti-windup, a matched sin term),
  the RBF regressor and random parameter sets (every modification and limit). The two are
  independent implementations of the same algorithm (Python racfmu.runtime, C
  fmu_src/c): any wrong term of either shows here. Measured: they agree bit for bit
  (0.0) in every case; the test demands 1e-9.
- FMI 3.0 against FMI 2.0 bit for bit (the same model code behind both front ends);
- the masters: fmpy (FMI 2.0 and 3.0), the C host with an empty environment (no Python in
  the process), valgrind, fmpy's container FMU, libcosim with the native SSP, and the
  sources rebuilt by fmpy's cmake helper;
- the semantics of the Python FMUs' contract: fmi2Error/fmi3Error with a message naming variable,
  expected and given value; the communication-point check; FMU states (get/set/serialize,
  in another instance); reset; many instances with no shared state.
"""

from __future__ import annotations

import itertools
import re
import shutil
import struct
import subprocess
import sys
import zipfile
from ctypes import c_double, c_int32, c_uint32
from pathlib import Path
from typing import Any

import chost
import numpy as np
import pytest
from chost import compile_loop_host, loop_command
from fmpy import read_model_description
from racfmu.cosim import run_ssp
from racfmu.fmi import interface
from racfmu.fmi.interface import FMU_NAMES
from racfmu.model import load_model
from racfmu.ssp import SSPArchive

TOL = 1e-9  # the twins' agreement required; measured: 0.0


@pytest.fixture(scope="module")
def loop_host(tmp_path_factory):
    return compile_loop_host(tmp_path_factory.mktemp("loop_host"))


def _attrs(md):
    out = {}
    for v in md.modelVariables:
        if v.causality == "independent":
            continue
        out[v.name] = (v.valueReference, v.causality, v.variability,
                       {"Float64": "Real", "Int32": "Integer"}.get(v.type, v.type),
                       v.unit, None if v.start is None else str(v.start).lower(),
                       v.min, v.max, v.description)
    return out


@pytest.mark.parametrize("version", [2, 3])
@pytest.mark.parametrize("name", FMU_NAMES)
def test_model_description_is_the_python_fmus(built, native, name, version):
    """Names, value references, causality, variability, type, unit, start, min, max and the
    direct-feedthrough dependencies are those of the Python FMU (one interface table)."""
    py = read_model_description(str(built / f"{name}.fmu"))
    nat = read_model_description(str(native / f"fmi{version}" / f"{name}.fmu"))
    a, b = _attrs(py), _attrs(nat)
    # the native plant's Model Exchange rows (its states and their derivatives) come after
    # the rows both families declare
    rows = interface.of_model(name, load_model()).variables \
        if name == "AircraftShortPeriod" else ()
    only_native = [v.name for v in rows if v.family == "native"]
    assert list(b) == [*a, *only_native]
    for key in a:
        pa, na = a[key], b[key]
        # FMI 3.0 spells the starts of Booleans true/false, FMI 2.0 true/false too
        assert pa == na, (key, pa, na)
    deps = {u.variable.name: sorted(d.name for d in (u.dependencies or []))
            for u in py.outputs}
    # (Model Exchange's knowns: the native outputs depend on the states too)
    states = {v.derivative for v in rows if v.derivative}
    ndeps = {u.variable.name: sorted(d.name for d in (u.dependencies or [])
                                     if d.name not in states) for u in nat.outputs}
    assert deps == ndeps
    assert nat.coSimulation.canGetAndSetFMUstate and nat.coSimulation.canSerializeFMUstate


def test_six_fmus_the_ssp_and_the_container_pass_the_checks(native):
    """fmpy validate, the FMI 2.0/3.0 and buildDescription schemas, fmu-manipulation-toolbox
    and our SSP checks: no problem (what racfmu check reports for build/native)."""
    from racfmu.export.check import native_problems

    assert native_problems(native) == []
    for version, plat in ((2, "linux64"), (3, "x86_64-linux")):
        for name in FMU_NAMES:
            with zipfile.ZipFile(native / f"fmi{version}" / f"{name}.fmu") as z:
                names = z.namelist()
            assert f"binaries/{plat}/{name}.so" in names
            assert "sources/fmu_common.c" in names and "sources/model_vars.h" in names
            assert ("sources/buildDescription.xml" in names) == (version == 3)
            assert not any(n.endswith(".py") for n in names)  # no Python inside


# ------------------------------------------------------------------ cross-validation
def _max_diff(a: np.ndarray, b: np.ndarray) -> tuple[float, str]:
    assert a.dtype.names == b.dtype.names and len(a) == len(b)
    worst = (0.0, "")
    for n in a.dtype.names:
        d = float(np.max(np.abs(a[n].astype(float) - b[n].astype(float))))
        if not d <= worst[0]:
            worst = (d, n)
    return worst


CASES = {
    # the paper's headline scenario in every mode (eq. 6-11)
    "mode0": ("lambda0.8-rho1", "baseline", {}),
    "mode1": ("lambda0.8-rho1", "mrac", {}),
    "mode2": ("lambda0.8-rho1", "robust", {}),
    "mode3": ("lambda0.8-rho1", "crm", {"controller": {"crm_gain": 2.0}}),
    # mode 4, L1 (beyond the paper): alone, with sensor noise, saturation and a failure
    "mode4": ("lambda0.8-rho1", "l1", {}),
    "mode4-noise": ("noise-lambda0.8-rho1", "l1", {"controller": {"l1_omega": 25.0}}),
    "mode4-saturation": ("sat3deg-lambda0.8-rho1", "l1",
                         {"controller": {"u_max": 0.05, "u_rate_max": 0.5}}),
    "mode4-failure": ("fail-lambda1to0.4-t60", "l1", {"plant": {"t_fail": 10.0}}),
    # the paper's other two scenarios (eq. 32-34)
    "lambda0.5-rho10": ("lambda0.5-rho10", None, {}),
    "lambda0.8-rho0.01": ("lambda0.8-rho0.01", "mrac", {}),
    # beyond the paper: failure (brought forward to 10 s), noise, saturation, sin term
    "failure": ("fail-lambda1to0.4-t60", None, {"plant": {"t_fail": 10.0}}),
    "noise": ("noise-lambda0.8-rho1", None, {}),
    "saturation": ("sat3deg-lambda0.8-rho1", None, {}),
    "sin": ("sin-lambda0.8-rho1", None, {}),
}


def _random_case(seed: int) -> dict[str, dict[str, float]]:
    """A random parameter set over every modification and limit of both FMUs."""
    rng = np.random.default_rng(seed)
    return {
        "controller": {
            "mode": int(rng.integers(0, 5)), "rho_lambda": float(rng.uniform(0.1, 10)),
            "l1_omega": float(rng.uniform(1, 50)),
            "rho_theta": float(rng.uniform(0.1, 10)), "crm_gain": float(rng.uniform(0, 3)),
            "projection": bool(rng.integers(0, 2)), "lambda_hat_max": float(rng.uniform(0.1, 1)),
            "theta_hat_max": float(rng.uniform(0.1, 1)),
            "projection_eps": float(rng.uniform(0.05, 1)),
            "sigma_mod": float(rng.uniform(0, 0.5)), "e_mod": float(rng.uniform(0, 0.5)),
            "dead_zone": float(rng.uniform(0, 0.005)), "u_max": float(rng.uniform(0.05, 0.3)),
            "u_rate_max": float(rng.uniform(0.2, 2)), "anti_windup": bool(rng.integers(0, 2)),
            "P_auto": bool(rng.integers(0, 2)), "q_P": float(rng.uniform(0.5, 2)),
        },
        "plant": {
            "Lambda": float(rng.uniform(0.3, 1.2)), "d_scale": float(rng.uniform(0, 2)),
            "tau_act": float(rng.choice([0.0, 0.02])), "theta_sin": float(rng.uniform(-1, 1)),
            "alpha0": float(rng.uniform(-0.05, 0.05)), "u_limit": float(rng.uniform(0.05, 0.4)),
            "u_rate_limit": float(rng.uniform(0.5, 3)), "t_fail": float(rng.uniform(0, 30)),
            "Lambda_fail": float(rng.uniform(0.3, 1.0)),
            "noise_std[1]": float(rng.uniform(0, 1e-3)), "noise_seed": int(rng.integers(0, 1000)),
        },
    }


def _cross(built: Path, native: Path, scenario, mode, overrides, stop=30.0) -> None:
    ours = run_ssp(native / "ClosedLoop.ssp", scenario=scenario, mode=mode, stop_time=stop,
                   overrides=overrides)
    ref = run_ssp(built / "ClosedLoop.ssp", scenario=scenario, mode=mode, stop_time=stop,
                  overrides=overrides)
    assert ours.diverged_at == ref.diverged_at
    d, where = _max_diff(ours.data, ref.data)
    assert d <= TOL, f"native and Python FMUs differ by {d:g} in {where}"
    return ours


@pytest.mark.parametrize("case", list(CASES))
def test_native_closed_loop_equals_the_python_fmus(built, native, case):
    """30 s at 1 ms, every recorded signal (the controller's every output, the plant's
    states and the command) within 1e-9 of the Python FMUs' closed loop."""
    scenario, mode, overrides = CASES[case]
    _cross(built, native, scenario, mode, overrides)


@pytest.mark.parametrize("seed", [1, 2, 4, 11])  # modes 1, 3, 2 and 0
def test_native_equals_python_on_random_parameter_sets(built, native, seed):
    """Random sets over every modification, limit, failure and noise parameter."""
    _cross(built, native, None, None, _random_case(seed))


def test_native_rbf_regressor_equals_python(tmp_path):
    """The design's RBF regressor (point 3 of the robustness options), designed and built by
    the CLI: the native controller with the five RBFs compiled in gives the closed loop of
    the Python controller built from the same design."""
    from test_build_design import _build_variant

    _build_variant(tmp_path, {'regressor = "paper"': 'regressor = "rbf"'})
    out = tmp_path / "out"
    md = read_model_description(str(out / "native" / "fmi2" / "RobustAdaptiveController.fmu"))
    assert sum(v.name.startswith("theta_hat[") for v in md.modelVariables) == 5
    _cross(out, out / "native", "sin-lambda0.8-rho1", None, {})


# ------------------------------------------------------------------ FMI 3.0
def _fmi3_loop(fmi3: Path, work: Path, params: dict, stop: float, h: float = 1e-3):
    """The Gauss-Seidel loop of racfmu.cosim over the FMI 3.0 FMUs, through fmpy's FMU3Slave:
    returns the recorded signals as run_ssp does (same names)."""
    from fmpy.fmi3 import FMU3Slave

    order = {"command": "PitchCommand", "controller": "RobustAdaptiveController",
             "plant": "AircraftShortPeriod"}
    s, vr, md = {}, {}, {}
    for comp, name in order.items():
        d = work / f"fmi3_{comp}"
        with zipfile.ZipFile(fmi3 / f"{name}.fmu") as z:
            z.extractall(d)
        md[comp] = read_model_description(str(d))
        vr[comp] = {v.name: v.valueReference for v in md[comp].modelVariables}
        s[comp] = FMU3Slave(guid=md[comp].guid, unzipDirectory=str(d), modelIdentifier=name,
                            instanceName=comp)
        s[comp].instantiate()
        s[comp].enterInitializationMode(startTime=0.0, stopTime=stop)
        types = {v.name: v.type for v in md[comp].modelVariables}
        for k, v in params.get(comp, {}).items():
            if types[k] == "Float64":
                s[comp].setFloat64([vr[comp][k]], [float(v)])
            elif types[k] == "Int32":
                s[comp].setInt32([vr[comp][k]], [int(v)])
            else:
                s[comp].setBoolean([vr[comp][k]], [bool(v)])
        s[comp].exitInitializationMode()
    ctrl_rec = ["u"] + [v.name for v in md["controller"].modelVariables
                        if v.causality == "output" and v.type == "Float64" and v.name != "u"]
    n = round(stop / h)
    out = {k: np.empty(n + 1) for k in ["command.r", "plant.alpha", "plant.theta", "plant.q",
                                         *(f"controller.{x}" for x in ctrl_rec)]}

    def arr(c, names):
        return (c_uint32 * len(names))(*[vr[c][x] for x in names])

    r_vr, p_vr = arr("command", ["r"]), arr("plant", ["alpha", "theta", "q"])
    ci_vr, co_vr, pu_vr = arr("controller", ["r", "alpha", "theta", "q"]), \
        arr("controller", ctrl_rec), arr("plant", ["u"])
    rb, pb, cib, cob, pub = (c_double * 1)(), (c_double * 3)(), (c_double * 4)(), \
        (c_double * len(ctrl_rec))(), (c_double * 1)()
    K, C, P = s["command"], s["controller"], s["plant"]
    for k in range(n + 1):
        t = k * h
        K.fmi3GetFloat64(K.component, r_vr, 1, rb, 1)
        P.fmi3GetFloat64(P.component, p_vr, 3, pb, 3)
        cib[0], cib[1], cib[2], cib[3] = rb[0], pb[0], pb[1], pb[2]
        C.fmi3SetFloat64(C.component, ci_vr, 4, cib, 4)
        C.fmi3GetFloat64(C.component, co_vr, len(ctrl_rec), cob, len(ctrl_rec))
        pub[0] = cob[0]
        P.fmi3SetFloat64(P.component, pu_vr, 1, pub, 1)
        out["command.r"][k] = rb[0]
        for i, x in enumerate(("alpha", "theta", "q")):
            out[f"plant.{x}"][k] = pb[i]
        for i, x in enumerate(ctrl_rec):
            out[f"controller.{x}"][k] = cob[i]
        if k < n:
            for m in (K, C, P):
                m.doStep(t, h)
    for m in (K, C, P):
        m.terminate()
        m.freeInstance()
    return out


@pytest.mark.parametrize("case", ["mode2", "saturation", "mode4"])
def test_fmi3_build_equals_fmi2_bit_for_bit(native, tmp_path, case):
    """The FMI 3.0 FMUs under fmpy's FMU3Slave and the FMI 2.0 ones under our master: the
    same bits in every signal (one model code behind both front ends)."""
    scenario, mode, overrides = CASES[case]
    arch = SSPArchive(native / "ClosedLoop.ssp")
    params = arch.parameters(scenario)
    if mode is not None:
        params["controller"]["mode"] = {"robust": 2, "l1": 4}[mode]
    ref = run_ssp(native / "ClosedLoop.ssp", scenario=scenario, mode=mode, stop_time=10.0).data
    got = _fmi3_loop(native / "fmi3", tmp_path, params, 10.0)
    for name, values in got.items():
        assert np.array_equal(values, ref[name]), name


@pytest.mark.parametrize("version", [2, 3])
def test_fmpy_simulates_each_native_fmu(native, built, version):
    """fmpy's own simulate_fmu (its master, FMI 2.0 and 3.0): the command and the plant with
    a held input give the Python FMUs' values."""
    from fmpy import simulate_fmu

    for name, kw in (("PitchCommand", {}), ("AircraftShortPeriod",
                                             {"start_values": {"u": 0.01, "Lambda": 0.8}})):
        a = simulate_fmu(str(native / f"fmi{version}" / f"{name}.fmu"), stop_time=2.0,
                         output_interval=1e-3, **kw)
        b = simulate_fmu(str(built / f"{name}.fmu"), stop_time=2.0, output_interval=1e-3, **kw)
        for col in b.dtype.names:
            np.testing.assert_allclose(a[col], b[col], rtol=0, atol=TOL, err_msg=col)


# ------------------------------------------------------------------ other masters
@pytest.mark.parametrize("mode", [None, "l1"])
def test_c_host_with_an_empty_environment(native, loop_host, tmp_path, mode):
    """The native closed loop in the C host, env = {} (no Python, no PYTHONPATH, no
    LD_PRELOAD): the same bits as our master (the paper's mode 2, and mode 4, L1)."""
    params = SSPArchive(native / "ClosedLoop.ssp").parameters("lambda0.8-rho1")
    if mode:
        params["controller"]["mode"] = 4
    recs = [("plant", "alpha"), ("plant", "theta"), ("plant", "q"), ("controller", "u"),
            ("controller", "lambda_hat[4]"), ("controller", "theta_hat[2]"),
            ("controller", "sigma_m_hat"), ("controller", "sigma_um_hat[3]")]
    cmd = loop_command(loop_host, {c: native / "fmi2" for c in ("command", "controller",
                                                                 "plant")},
                       tmp_path, params, recs, 10.0)
    res = subprocess.run(cmd, capture_output=True, text=True, env={}, timeout=300)
    assert res.returncode == 0, res.stderr
    rows = np.loadtxt(res.stdout.splitlines()[1:], delimiter=",")
    ref = run_ssp(native / "ClosedLoop.ssp", scenario="lambda0.8-rho1", mode=mode,
                  stop_time=10.0).data
    for j, (c, n) in enumerate(recs):
        assert np.array_equal(rows[:, j + 1], ref[f"{c}.{n}"]), n
    assert (np.max(np.abs(ref["controller.sigma_m_hat"])) > 0) == (mode == "l1")


def _valgrind(cmd: list[str]) -> str:
    res = subprocess.run(["valgrind", "--error-exitcode=3", "--leak-check=full",
                          "--errors-for-leak-kinds=definite,indirect", *cmd],
                         capture_output=True, text=True, env={}, timeout=600)
    assert res.returncode == 0, res.stderr[-3000:]
    assert "ERROR SUMMARY: 0 errors" in res.stderr
    return res.stderr


@pytest.mark.parametrize("mode", [2, 4])
def test_valgrind_clean_and_no_allocation_per_step(native, loop_host, tmp_path, mode):
    """Two instantiate/run/reset/run/free cycles of the closed loop (saturation and
    anti-windup on; robust MRAC and L1) with an FMU-state round trip (get, serialize,
    deserialize, set, free) half-way: no memory error, no leak; and the same number of heap
    allocations for 200 and for 600 steps (nothing is allocated per step)."""

    if shutil.which("valgrind") is None:
        pytest.skip("valgrind not installed")
    params = SSPArchive(native / "ClosedLoop.ssp").parameters("sat3deg-lambda0.8-rho1")
    params["controller"]["mode"] = mode
    dirs = {c: native / "fmi2" for c in ("command", "controller", "plant")}
    allocs = []
    for stop in (0.2, 0.6):
        cmd = loop_command(loop_host, dirs, tmp_path, params, [("plant", "theta")], stop,
                           options=("--cycles", "2", "--state", "--quiet"))
        log = _valgrind(cmd)
        allocs.append(int(re.search(r"total heap usage: ([\d,]+) allocs", log)
                          .group(1).replace(",", "")))
    assert allocs[0] == allocs[1], allocs


def test_native_container_equals_the_python_container(built, native):
    """fmpy's container FMU made of the native FMUs, run from fmpy: the same as
    the container of the Python FMUs (the same master, so the same bits)."""
    from fmpy import simulate_fmu

    a = simulate_fmu(str(native / "ClosedLoop.fmu"), stop_time=5.0, output_interval=1e-3)
    b = simulate_fmu(str(built / "ClosedLoop.fmu"), stop_time=5.0, output_interval=1e-3)
    for col in ("theta", "u", "u_rc"):
        np.testing.assert_allclose(a[col], b[col], rtol=0, atol=TOL, err_msg=col)


def test_native_ssp_in_libcosim(built, native, tmp_path):
    """libcosim runs the native ClosedLoop.ssp three times in one process (the same each
    time) and gives what it gives for the Python SSP."""
    pytest.importorskip("libcosimpy")
    from test_interop import LIBCOSIM_SCRIPT

    script = tmp_path / "lc.py"
    script.write_text(LIBCOSIM_SCRIPT)
    runs = []
    for ssp in (native / "ClosedLoop.ssp", built / "ClosedLoop.ssp"):
        out = tmp_path / f"{ssp.parent.name}.npy"
        res = subprocess.run([sys.executable, str(script), str(ssp), "3", str(out)],
                             capture_output=True, text=True, timeout=600)
        assert res.returncode == 0, res.stderr
        runs.append(np.load(out))
    np.testing.assert_allclose(runs[0], runs[1], rtol=0, atol=TOL)


@pytest.mark.parametrize("version", [2, 3])
def test_sources_rebuild_with_fmpy(native, tmp_path, version):
    """A user on another platform: the binary removed, fmpy's cmake helper compiles
    sources/ (FMI 2.0: the SourceFiles of the modelDescription; FMI 3.0:
    buildDescription.xml), and the rebuilt FMU gives the shipped binary's results."""
    from fmpy import simulate_fmu
    from fmpy.build import build_platform_binary

    if shutil.which("cmake") is None:
        pytest.skip("cmake not installed")
    name = "RobustAdaptiveController"
    d = tmp_path / "unzipped"
    with zipfile.ZipFile(native / f"fmi{version}" / f"{name}.fmu") as z:
        z.extractall(d)
    plat = "linux64" if version == 2 else "x86_64-linux"
    (d / "binaries" / plat / f"{name}.so").unlink()
    (tmp_path / "cmake").mkdir()
    build_platform_binary(d, build_dir=tmp_path / "cmake")
    assert (d / "binaries" / plat / f"{name}.so").is_file()
    kw = {"stop_time": 2.0, "output_interval": 1e-3,
          "start_values": {"alpha": 0.02, "r": 0.05, "mode": 2}}
    a = simulate_fmu(str(d), **kw)
    b = simulate_fmu(str(native / f"fmi{version}" / f"{name}.fmu"), **kw)
    for col in b.dtype.names:
        np.testing.assert_allclose(a[col], b[col], rtol=0, atol=1e-12, err_msg=col)


# ------------------------------------------------------------------ semantics
class Raw:
    """One instance of a native FMU (FMI 2.0 or 3.0) through its binary's own functions,
    every status returned (not raised) and every log message kept."""

    def __init__(self, fmu: Path, version: int, work: Path, name: str = "inst") -> None:
        from fmpy import fmi2, fmi3

        d = work / f"{fmu.stem}_{version}"
        if not d.is_dir():
            with zipfile.ZipFile(fmu) as z:
                z.extractall(d)
        self.md = read_model_description(str(d))
        self.vr = {v.name: v.valueReference for v in self.md.modelVariables}
        self.type = {v.name: v.type for v in self.md.modelVariables}
        self.version, self.log = version, []
        mid = self.md.coSimulation.modelIdentifier
        if version == 2:
            def logger(env, inst, status, cat, msg):
                self.log.append((status, msg.decode()))
            cb = fmi2.fmi2CallbackFunctions()
            cb.logger = fmi2.fmi2CallbackLoggerTYPE(logger)
            cb.allocateMemory = fmi2.fmi2CallbackAllocateMemoryTYPE(fmi2.calloc)
            cb.freeMemory = fmi2.fmi2CallbackFreeMemoryTYPE(fmi2.free)
            self.s = fmi2.FMU2Slave(guid=self.md.guid, unzipDirectory=str(d),
                                    modelIdentifier=mid, instanceName=name)
            self.s.instantiate(callbacks=cb)
        else:
            def log3(env, status, cat, msg):
                self.log.append((status, msg.decode()))
            self.s = fmi3.FMU3Slave(guid=self.md.guid, unzipDirectory=str(d),
                                    modelIdentifier=mid, instanceName=name)
            self.s.instantiate(logMessage=log3)
        self.dll, self.c = self.s.dll, self.s.component

    def f(self, name: str):
        return getattr(self.dll, f"fmi{self.version}{name}")

    def set(self, name: str, value) -> int:
        vr = (c_uint32 * 1)(self.vr[name])
        t = self.type[name]
        if t in ("Real", "Float64"):
            fn, val = ("SetReal" if self.version == 2 else "SetFloat64"), (c_double * 1)(value)
        elif t in ("Integer", "Int32"):
            fn, val = ("SetInteger" if self.version == 2 else "SetInt32"), (c_int32 * 1)(value)
        else:
            from ctypes import c_bool
            fn = "SetBoolean"
            val = (c_int32 * 1)(int(value)) if self.version == 2 else (c_bool * 1)(bool(value))
        args = (self.c, vr, 1, val) + (() if self.version == 2 else (1,))
        return self.f(fn)(*args)

    def get(self, names: list[str]) -> tuple[int, list[float]]:
        vr = (c_uint32 * len(names))(*[self.vr[n] for n in names])
        buf = (c_double * len(names))()
        fn = "GetReal" if self.version == 2 else "GetFloat64"
        args = (self.c, vr, len(names), buf) + (() if self.version == 2 else (len(names),))
        return self.f(fn)(*args), list(buf)

    def init(self, **values) -> int:
        if self.version == 2:
            assert self.f("SetupExperiment")(self.c, 0, 0.0, 0.0, 0, 0.0) == 0
            assert self.f("EnterInitializationMode")(self.c) == 0
        else:
            assert self.f("EnterInitializationMode")(self.c, False, 0.0, 0.0, False, 0.0) == 0
        for k, v in values.items():
            assert self.set(k, v) == 0, self.log
        return self.f("ExitInitializationMode")(self.c)

    def step(self, t: float, h: float = 1e-3) -> int:
        if self.version == 2:
            return self.f("DoStep")(self.c, t, h, 1)
        from ctypes import byref, c_bool
        a, b, e, last = c_bool(), c_bool(), c_bool(), c_double()
        return self.f("DoStep")(self.c, t, h, True, byref(a), byref(b), byref(e), byref(last))

    def run(self, k0: int, k1: int, out: list[str], inputs: dict | None = None):
        rows = []
        for k in range(k0, k1):
            for n, v in (inputs or {}).items():
                assert self.set(n, v(k * 1e-3)) == 0, self.log
            rows.append(self.get(out)[1])
            assert self.step(k * 1e-3) == 0, self.log
        return np.array(rows)

    def free(self) -> None:
        self.f("FreeInstance")(self.c)


ERRORS = {  # FMU -> (parameters, what the message must say)
    "AircraftShortPeriod": ({"Lambda": 0.0}, "Lambda: expected > 0, got 0"),
    "PitchCommand": ({"omega": 0.0}, "omega: expected > 0, got 0"),
    "RobustAdaptiveController": ({"Kx[4]": 10.0}, "Kx: expected A_m = A + B Kx^T Hurwitz"),
}


@pytest.mark.parametrize("version", [2, 3])
@pytest.mark.parametrize("name", FMU_NAMES)
def test_bad_parameter_is_an_error_naming_it_until_reset(native, tmp_path, name, version):
    """exitInitializationMode: fmi2Error/fmi3Error (3) with the variable, the expectation and
    the value in the message; doStep refused afterwards; reset makes it usable again."""
    x = Raw(native / f"fmi{version}" / f"{name}.fmu", version, tmp_path)
    params, text = ERRORS[name]
    assert x.init(**params) == 3
    assert any(s == 3 and text in m for s, m in x.log), x.log
    assert x.step(0.0) == 3  # (in state Error)
    assert x.f("Reset")(x.c) == 0
    assert x.init() == 0 and x.step(0.0) == 0
    x.free()


@pytest.mark.parametrize("version", [2, 3])
def test_controller_parameter_checks(native, tmp_path, version):
    """Each check of the controller's table: out of the declared range at set time, P not
    positive definite, projection_eps = 0, q_P = 0, +inf only where the table admits it."""
    fmu = native / f"fmi{version}" / "RobustAdaptiveController.fmu"
    x = Raw(fmu, version, tmp_path)
    assert x.set("mode", 7) == 3 and "mode: expected a value in [0, 4], got 7" in x.log[-1][1]
    assert x.set("rho_lambda", float("nan")) == 3 and "rho_lambda" in x.log[-1][1]
    assert x.set("u_max", float("inf")) == 0  # "no limit"
    assert x.set("rho_theta", float("inf")) == 3
    assert x.set("u", 1.0) == 0  # an output's start, before initialization (initial exact)
    for params, text in (({"P[1,1]": -1.0}, "P: expected positive definite"),
                         ({"P[1,2]": 5.0}, "P: expected a symmetric matrix"),
                         ({"projection_eps": 0.0}, "projection_eps: expected a value in (0, 1]"),
                         ({"P_auto": True, "q_P": 0.0}, "q_P: expected > 0, got 0"),
                         ({"u_max": 0.0}, "u_max: expected > 0 (inf: none), got 0"),
                         # mode 4 (L1), checked in every mode as the Python FMU does
                         ({"l1_omega": 0.0}, "l1_omega: expected > 0 rad/s, got 0"),
                         ({"l1_As[1,1]": 100.0}, "l1_As: expected a Hurwitz matrix"),
                         ({"mode": 4, "l1_As[2,2]": 100.0}, "l1_As: expected a Hurwitz")):
        assert x.f("Reset")(x.c) == 0
        assert x.init(**params) == 3, params
        assert text in x.log[-1][1], (params, x.log[-1])
    assert x.f("Reset")(x.c) == 0
    assert x.init(P_auto=True, q_P=2.0) == 0  # P from the Lyapunov equation (eq. 10)
    x.free()


def test_hurwitz_check_agrees_with_the_eigenvalues(native, tmp_path):
    """eq. 5/7: the native check (A_m^T X + X A_m = -I has a positive definite solution)
    accepts a random Kx exactly when A_m's eigenvalues (numpy) all have negative real parts."""
    from racfmu.export.build import shipped_design
    from racfmu.runtime import linear

    d = shipped_design().fmu
    aug = linear.augment(d.Ap, d.Bp, d.Cp)
    x = Raw(native / "fmi2" / "RobustAdaptiveController.fmu", 2, tmp_path)
    rng = np.random.default_rng(5)
    verdicts = set()
    for _ in range(60):
        K = d.Kx * rng.uniform(-1.0, 3.0, 4)
        stable = linear.is_hurwitz(aug.A + aug.B @ K.reshape(1, -1))
        assert x.f("Reset")(x.c) == 0
        got = x.init(**{f"Kx[{i + 1}]": float(k) for i, k in enumerate(K)})
        assert got == (0 if stable else 3), (K, stable, x.log[-1:])
        verdicts.add(stable)
    assert verdicts == {True, False}
    x.free()


@pytest.mark.parametrize("version", [2, 3])
def test_communication_point_state_and_reset(native, tmp_path, version):
    """The communication-point check; an FMU state got at t = 0.5 s, serialized and restored
    in a second instance continues with the same bits as the first; a corrupted
    serialization is refused; a reset instance repeats its first run exactly."""
    from ctypes import addressof, byref, c_char, c_size_t, c_ubyte, c_void_p, memset

    fmu = native / f"fmi{version}" / "RobustAdaptiveController.fmu"
    out = ["u", "u_ad", "xe", "lambda_hat[1]", "theta_hat[2]"]
    inputs = {"alpha": lambda t: 0.02 * np.sin(3 * t), "r": lambda t: 0.05}
    a = Raw(fmu, version, tmp_path, "a")
    assert a.init(u_max=0.05) == 0
    first = a.run(0, 500, out, inputs)
    assert a.step(0.7) == 3 and "Expected currentCommunicationPoint = 0.5" in a.log[-1][1]
    st = c_void_p()
    S = "FMUstate" if version == 2 else "FMUState"
    assert a.f(f"Get{S}")(a.c, byref(st)) == 0
    n = c_size_t()
    assert a.f(f"Serialized{S}Size")(a.c, st, byref(n)) == 0
    byte = c_char if version == 2 else c_ubyte  # (fmi2Byte is char, fmi3Byte uint8_t)
    buf = (byte * n.value)()
    assert a.f(f"Serialize{S}")(a.c, st, buf, n) == 0
    cont = a.run(500, 1000, out, inputs)
    b = Raw(fmu, version, tmp_path, "b")
    assert b.init() == 0  # other parameters: the state carries them
    bst = c_void_p()
    deser = "DeSerializeFMUstate" if version == 2 else "DeserializeFMUState"
    bad = (byte * n.value).from_buffer_copy(buf)
    memset(addressof(bad) + n.value - 1, 0x5A, 1)
    assert b.f(deser)(b.c, bad, n, byref(bst)) == 3 and "corrupted" in b.log[-1][1]
    assert b.f(deser)(b.c, buf, n, byref(bst)) == 0
    assert b.f(f"Set{S}")(b.c, bst) == 0
    assert np.array_equal(b.run(500, 1000, out, inputs), cont)
    assert b.f(f"Set{S}")(b.c, st) == 3  # a's state is not b's
    assert a.f(f"Free{S}")(a.c, byref(st)) == 0 and b.f(f"Free{S}")(b.c, byref(bst)) == 0
    assert a.f("Reset")(a.c) == 0 and a.init(u_max=0.05) == 0
    assert np.array_equal(a.run(0, 500, out, inputs), first)
    a.free()
    b.free()


def test_many_instances_share_nothing(native, tmp_path):
    """20 controller instances with different gains stepped interleaved give what each
    gives alone (no global state)."""
    fmu = native / "fmi2" / "RobustAdaptiveController.fmu"
    out = ["u", "lambda_hat[4]"]
    inputs = {"alpha": lambda t: 0.01 * np.cos(2 * t), "r": lambda t: 0.05}
    xs = [Raw(fmu, 2, tmp_path, f"i{i}") for i in range(20)]
    for i, x in enumerate(xs):
        assert x.init(rho_lambda=0.5 + i, mode=i % 4) == 0
    together = [[] for _ in xs]
    for k in range(200):
        for i, x in enumerate(xs):
            together[i].append(x.run(k, k + 1, out, inputs)[0])
    for x in xs:
        x.free()
    for i in (0, 7, 19):
        alone = Raw(fmu, 2, tmp_path, "alone")
        assert alone.init(rho_lambda=0.5 + i, mode=i % 4) == 0
        assert np.array_equal(alone.run(0, 200, out, inputs), np.array(together[i]))
        alone.free()


@pytest.mark.parametrize("version", [2, 3])
def test_divergence_is_a_result(native, tmp_path, version):
    """A plant driven far away: doStep returns Discard (2) with a 'diverged at t' warning,
    the state stays at t; the next doStep is refused."""
    x = Raw(native / f"fmi{version}" / "AircraftShortPeriod.fmu", version, tmp_path)
    assert x.init(u=1e12) == 0
    assert x.step(0.0, 1.0) == 2
    assert any(s == 1 and "diverged at t = 1 s" in m for s, m in x.log), x.log
    assert x.get(["alpha"])[1] == [0.0]
    assert x.step(0.0) == 3
    x.free()


@pytest.mark.parametrize("version", [2, 3])
@pytest.mark.parametrize("name", FMU_NAMES)
def test_battery_finds_no_problem_in_the_native_fmus(native, name, version):
    """racfmu check --battery (re-use, reset, states, call sequence, time, non-finite
    values, wrong references, foreign states, 500 instantiate/free cycles within 1 KB of
    heap), FMI 2.0 and 3.0: no finding at any level."""
    from racfmu.battery import findings_of, run_battery

    results = run_battery(native / f"fmi{version}" / f"{name}.fmu")
    assert [f.line() for f in findings_of(results)] == []
    leak = next(r for r in results if r.check == "leak").measured
    assert leak["heap_bytes_per_cycle"] < 16 and leak["rss_bytes_per_cycle"] < 1024, leak


# ------------------------------------------------------------------ the C loop
def test_c_loop_is_our_master_in_c(native):
    """racfmu.cosim.cloop (fmu_src/c/loop/loop.c under ctypes): every recorded signal equals our
    Python master's, bit for bit, in a normal run, with saturation and an FMU-state round
    trip half-way, and in a loop that diverges (the plant's Bp reversed: the same
    'diverged at t'); a run that fails at initialization leaves the session usable."""
    from racfmu.cosim import CosimError
    from racfmu.cosim.cloop import CSession
    from racfmu.study.metrics import cosim_metrics

    ssp = native / "ClosedLoop.ssp"
    with CSession(ssp, native / "racloop.so") as s:
        bp = {f"Bp[{i}]": -float(s.vars["plant"][f"Bp[{i}]"].start) for i in (1, 2, 3)}
        runs = [({"scenario": "lambda0.8-rho1"}, False),
                ({"scenario": "sat3deg-lambda0.8-rho1"}, True),
                ({"overrides": {"plant": bp, "controller": {"mode": 0}}}, False)]
        for kw, trip in runs:
            got = s.run(stop_time=30.0, round_trip=trip, **kw)
            ref = run_ssp(ssp, stop_time=30.0, **kw)
            assert got.diverged_at == ref.diverged_at
            assert got.data.dtype.names == ref.data.dtype.names
            assert np.array_equal(got.data, ref.data), kw
            # the column layout (the campaign's): the same points, each signal contiguous
            cols = s.run(stop_time=30.0, round_trip=trip, layout="columns", **kw)
            assert cols.diverged_at == ref.diverged_at and len(cols.data) == len(ref.data)
            assert cols.data.names == ref.data.dtype.names
            for name in ref.data.dtype.names:
                assert cols.data[name].flags.c_contiguous
                assert np.array_equal(cols.data[name], ref.data[name]), (kw, name)
            if ref.diverged_at is None:
                assert cosim_metrics(cols.data) == cosim_metrics(ref.data)
        assert got.diverged_at is not None and got.diverged_at < 30.0
        with pytest.raises(CosimError, match="Lambda: expected > 0, got -1"):
            s.run(stop_time=1.0, overrides={"plant": {"Lambda": -1.0}})
        again = s.run(stop_time=1.0)
        assert np.array_equal(again.data, run_ssp(ssp, stop_time=1.0).data)


def _fnv1a(data: bytes) -> int:
    """FNV-1a 64 (the checksum of a serialized native state, fmu_common.c)."""
    h = 1469598103934665603
    for b in data:
        h = ((h ^ b) * 1099511628211) & (2**64 - 1)
    return h


@pytest.mark.parametrize("version", [2, 3])
def test_communication_point_to_a_few_ulps(native, tmp_path, version):
    """The communication point must be the last one plus the step to a few
    ulps of t, not to a fraction of h: at h = 1e6 s a point off by 1 s is refused (the old
    tolerance, 1e-6 h, took it), at h = 1 ms one off by 1e-9 s too; one ulp off (a master that
    computes t0 + k h, or sums the steps) is taken."""
    fmu = native / f"fmi{version}" / "PitchCommand.fmu"
    a = Raw(fmu, version, tmp_path, "a")
    assert a.init() == 0
    assert a.step(0.0, 1e6) == 0
    assert a.step(1e6 + 1.0, 1e6) == 3 and "Expected currentCommunicationPoint = 1000000," \
        in a.log[-1][1]
    assert a.f("Reset")(a.c) == 0 and a.init() == 0
    assert a.step(0.0) == 0
    assert a.step(1e-3 + 1e-9) == 3
    assert a.f("Reset")(a.c) == 0 and a.init() == 0
    t = 0.0
    for k in range(1, 2001):  # t_k = k h (a product), the FMU's t_(k-1) + h (a sum)
        assert a.step(t) == 0, a.log[-1:]
        t = k * 1e-3 if k % 2 else float(np.nextafter(k * 1e-3, 1.0))
    a.free()


def serialized_state(a: Raw, version: int) -> tuple[bytes, Any, Any, str, str]:
    """The instance's FMU state serialized: its bytes, their size (a c_size_t), the byte type
    of the version's buffers, the state functions' infix and the deserializer's name."""
    from ctypes import byref, c_char, c_size_t, c_ubyte, c_void_p

    S = "FMUstate" if version == 2 else "FMUState"
    deser = "DeSerializeFMUstate" if version == 2 else "DeserializeFMUState"
    st = c_void_p()
    assert a.f(f"Get{S}")(a.c, byref(st)) == 0
    n = c_size_t()
    assert a.f(f"Serialized{S}Size")(a.c, st, byref(n)) == 0
    byte = c_char if version == 2 else c_ubyte
    buf = (byte * n.value)()
    assert a.f(f"Serialize{S}")(a.c, st, buf, n) == 0
    return bytes(buf), n, byte, S, deser


@pytest.mark.parametrize("version", [2, 3])
def test_a_forged_state_is_refused(native, tmp_path, version):
    """A serialized state whose checksum was recomputed after an edit is
    restored only if its life-cycle fields agree (mode vs configured vs steps vs time); a
    forged one is an error naming why, and doStep does not return OK on it."""
    from ctypes import byref, c_void_p

    fmu = native / f"fmi{version}" / "AircraftShortPeriod.fmu"
    a = Raw(fmu, version, tmp_path, "a")
    assert a.init() == 0
    for k in range(10):
        assert a.step(k * 1e-3) == 0
    good, n, byte, S, deser = serialized_state(a, version)
    head = 88  # tag 8, guid 64, size 8, checksum 8 (fmu_common.c)

    def forged(offset: int, value: int) -> bytes:
        b = bytearray(good)
        b[head + offset: head + offset + 4] = struct.pack("<i", value)
        b[80:88] = struct.pack("<Q", _fnv1a(bytes(b[head:])))
        return bytes(b)

    # Snapshot: mode (0), configured (4), stale (8), terminated (12), time_known (16)
    for offset, value, why in ((4, 0, "stepping but not initialized"),
                               (0, 0, "not initialized but configured"),
                               (12, 1, "terminated by the model"),
                               (8, 7, "neither 0 nor 1")):
        b = Raw(fmu, version, tmp_path, "b")
        assert b.init() == 0
        bst = c_void_p()
        data = (byte * n.value).from_buffer_copy(forged(offset, value))
        assert b.f(deser)(b.c, data, n, byref(bst)) == 0  # the checksum is right
        assert b.f(f"Set{S}")(b.c, bst) == 3 and why in b.log[-1][1], b.log[-1:]
        assert b.step(10e-3) != 0
        b.free()
    b = Raw(fmu, version, tmp_path, "b")  # the state as it was: restored, and it steps
    assert b.init() == 0
    bst = c_void_p()
    data = (byte * n.value).from_buffer_copy(good)
    assert b.f(deser)(b.c, data, n, byref(bst)) == 0 and b.f(f"Set{S}")(b.c, bst) == 0
    assert b.step(10e-3) == 0
    b.free()
    a.free()


# ------------------------------------------------------------------ symbols
@pytest.mark.parametrize("version", [2, 3])
@pytest.mark.parametrize("name", FMU_NAMES)
def test_only_the_fmi_functions_are_exported(native, name, version, tmp_path):
    """A native FMU's binary exports its fmi2* (fmi3*) functions and nothing else: no
    fmu_new, model_step or la_expm that a host loading FMUs RTLD_GLOBAL would mix up."""
    import fmpy

    plat = "linux64" if version == 2 else "x86_64-linux"
    with zipfile.ZipFile(native / f"fmi{version}" / f"{name}.fmu") as z:
        so = tmp_path / f"{name}.so"
        so.write_bytes(z.read(f"binaries/{plat}/{name}.so"))
    exported = chost.exported_functions(so)[1]
    prefix = f"fmi{version}"
    assert exported and all(s.startswith(prefix) for s in exported), \
        sorted(s for s in exported if not s.startswith(prefix))
    header = (Path(fmpy.__file__).parent / "c-code" / f"fmi{version}Functions.h").read_text()
    declared = set(re.findall(rf"FMI{version}_Export \w+TYPE\s+({prefix}\w+);", header))
    assert exported <= declared, sorted(exported - declared)


@pytest.mark.parametrize("order", list(itertools.permutations(("command", "controller",
                                                                "plant"))))
def test_the_closed_loop_with_every_fmu_loaded_global(native, loop_host, tmp_path, order):
    """The three native FMUs preloaded into the C host's global scope (LD_PRELOAD, as a host
    that dlopens with RTLD_GLOBAL), in every order: the closed loop gives the same bits as
    with each FMU in its own scope. Before the symbols were hidden, the first FMU's fmu_new
    and model_* served the others ("alpha is an output" in the controller's fmi2SetReal)."""
    params = SSPArchive(native / "ClosedLoop.ssp").parameters("lambda0.8-rho1")
    recs = [("plant", "theta"), ("controller", "u")]
    dirs = {c: native / "fmi2" for c in ("command", "controller", "plant")}
    cmd = loop_command(loop_host, dirs, tmp_path, params, recs, 1.0)
    alone = subprocess.run(cmd, capture_output=True, text=True, env={}, timeout=300)
    assert alone.returncode == 0, alone.stderr
    libs = [tmp_path / f"fmi2_{c}" / "binaries" / "linux64" / f"{chost.LOOP_FILES[c]}.so"
            for c in order]
    assert all(p.is_file() for p in libs)
    mixed = subprocess.run(cmd, capture_output=True, text=True, timeout=300,
                           env={"LD_PRELOAD": ":".join(map(str, libs))})
    assert mixed.returncode == 0, mixed.stderr[-2000:]
    assert mixed.stdout == alone.stdout


@pytest.mark.parametrize("version", [2, 3])
def test_a_rebuild_gives_the_same_bytes(tmp_path, version):
    """The same sources built twice, into folders of other names (the compilers run in
    temporary folders of their own): every member of the FMU is the same, every platform's
    binary included. Found: mingw's ld put the link time and an image base derived from the
    output path into each DLL, so every make fmus changed the SSP's content and no kept run
    was reused after any edit."""
    from racfmu.export.build import shipped_design
    from racfmu.export.native import build_native_fmu

    fmu = shipped_design().fmu
    crcs = []
    for folder in ("a", "other-name"):
        path = build_native_fmu("PitchCommand", version, tmp_path / folder, fmu)
        with zipfile.ZipFile(path) as z:
            crcs.append({i.filename: i.CRC for i in z.infolist()})
    assert any(name.endswith(".dll") for name in crcs[0]), sorted(crcs[0])
    assert crcs[0] == crcs[1]
