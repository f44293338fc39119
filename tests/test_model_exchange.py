"""The native plant as Model Exchange (FMI 2.0 and 3.0): integrated by masters' own solvers
(fmpy's CVode, fmusim's CVode), its failure a time event, its directional derivatives exact.

The oracle is written here from the paper's numbers (eq. 32-34, tests/reference_ct.py's
A_p, B_p, theta_p), not from racfmu's runtime: the plant's ODE under the shipped input held
over each 10 ms interval, integrated by scipy's LSODA at 1e-12 between the input's switches.
"""

from __future__ import annotations

import ctypes
import functools
import json
import math
import subprocess
import sys
import zipfile
from pathlib import Path

import fmpy
import numpy as np
import pytest
from fmpy import read_model_description
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import FMU2Model
from fmpy.fmi3 import FMU3Model
from racfmu.fmi import interface
from racfmu.model import load_model
from racfmu.runtime import plant as plant_rt
from reference_ct import AP, BP, THETA_P
from scipy.integrate import solve_ivp

ROOT = Path(__file__).resolve().parents[1]
INPUT = ROOT / "models" / "gtm_m08_30kft" / "inputs" / "plant_in.csv"
#: The shipped input's sample interval [s] and the span the tests integrate.
DT, T_END = 0.01, 10.0
#: CVode's relative tolerance here (fmpy and fmusim take the absolute one as rtol times the
#: states' nominal, 1).
RTOL = 1e-8


def _plant_fmu(built: Path, version: int) -> Path:
    return built / "native" / f"fmi{version}" / "AircraftShortPeriod.fmu"


def _input() -> tuple[np.ndarray, np.ndarray]:
    data = np.genfromtxt(INPUT, delimiter=",", names=True)
    keep = data["time"] <= T_END + 1e-9
    return data["time"][keep], data["u"][keep]


def _held_input() -> np.ndarray:
    """The input as a master that interpolates reads it so that it is held: each switch a
    repeated time (fmpy and fmusim take a repeated time as a step: an input event)."""
    t, u = _input()
    tt = np.repeat(t, 2)[1:]
    uu = np.repeat(u, 2)[:-1]
    return np.array(list(zip(tt, uu, strict=True)), dtype=[("time", float), ("u", float)])


def _oracle(t_fail: float = math.inf, lam_fail: float = 1.0,
            theta_fail: np.ndarray = THETA_P, held: bool = True, with_input: bool = True,
            x0: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> np.ndarray:
    """alpha, theta, q at every input sample (:func:`_integrate_oracle`, computed once per
    set of arguments)."""
    return _integrate_oracle(t_fail, lam_fail, tuple(float(v) for v in theta_fail), held,
                             with_input, tuple(x0)).copy()


@functools.cache
def _integrate_oracle(t_fail: float, lam_fail: float, theta_fail: tuple[float, ...],
                      held: bool, with_input: bool, x0: tuple[float, ...]) -> np.ndarray:
    """alpha, theta, q at every input sample (eq. 32-34), the failure switched at t_fail
    exactly: LSODA between the switches. ``held``: u held over each interval (as the CS
    plant and our masters hold it), else interpolated linearly; without ``with_input``,
    u = 0 (the disturbance d_p(t) alone drives the plant from x0)."""
    t, u = _input()
    u = u if with_input else 0.0 * u
    slope = np.r_[np.diff(u) / np.diff(t), 0.0]

    def f(s, x, k, lam, th):
        uk = u[k] if held else u[k] + (s - t[k]) * slope[k]
        phi = np.array([x[0] ** 2, x[0] ** 3])
        d = np.array([0.02 * np.cos(10 * s), 0.01 * np.sin(5 * s), 0.05])
        return AP @ x + BP * (lam * uk + th @ phi) + d

    x = np.array(x0, dtype=float)
    out = [x]
    for k in range(len(t) - 1):
        cuts = [t[k], t_fail, t[k + 1]] if t[k] < t_fail < t[k + 1] else [t[k], t[k + 1]]
        for a, b in zip(cuts[:-1], cuts[1:], strict=False):
            after = a >= t_fail
            x = solve_ivp(f, (a, b), x, method="LSODA", rtol=1e-12, atol=1e-14,
                          args=(k, lam_fail if after else 1.0,
                                np.array(theta_fail) if after else THETA_P)).y[:, -1]
        out.append(x)
    return np.array(out)


_LOGGED = """
import json, sys
import fmpy
import numpy as np
args = json.loads(sys.argv[1])
log = []
kw = args["kwargs"]
if "input" in args:
    kw["input"] = np.load(args["input"])
try:
    res = fmpy.simulate_fmu(args["fmu"], debug_logging=True, logger=lambda *a: log.append(
        a[-1].decode() if isinstance(a[-1], bytes) else str(a[-1])), **kw)
    np.save(args["out"], res)
    error = ""
except Exception as e:
    error = str(e)
print(json.dumps({"log": log, "error": error}))
"""


def _simulate_logged(tmp: Path, fmu: Path, input: np.ndarray | None = None, **kwargs
                     ) -> tuple[np.ndarray | None, list[str], str]:
    """fmpy's simulate_fmu with the FMU's log messages, in a process of its own: fmpy's
    native logger proxy keeps the last logger given in a global, which a later instance in
    the same process would call after it is gone. Returns the result (None on an error), the
    messages and the error."""
    args: dict = {"fmu": str(fmu), "kwargs": kwargs, "out": str(tmp / "res.npy")}
    if input is not None:
        np.save(tmp / "input.npy", input)
        args["input"] = str(tmp / "input.npy")
    run = subprocess.run([sys.executable, "-c", _LOGGED, json.dumps(args)],
                         capture_output=True, text=True, timeout=600)
    assert run.returncode == 0, run.stderr
    said = json.loads(run.stdout.splitlines()[-1])
    res = None if said["error"] else np.load(tmp / "res.npy")
    return res, said["log"], said["error"]


def _bound(ref: np.ndarray, rtol: float = RTOL) -> float:
    """What CVode at RTOL may leave after the input's switches: each switch restarts the
    solver, so at least n = T_END / DT steps, each with a local error within
    rtol |x| + atol = rtol (max |x| + 1); the loop is stable (A_p's eigenvalues have
    negative real parts but theta's integrator, which adds them up), so the global error
    stays within their sum, n rtol (max |x| + 1)."""
    return T_END / DT * rtol * (np.abs(ref).max() + 1.0)


def _on_grid(res: np.ndarray) -> np.ndarray:
    """The rows at the input's samples (fmpy records an extra row at each event)."""
    t, _ = _input()
    times, first = np.unique(res["time"], return_index=True)
    keep = np.isin(np.round(times, 9), np.round(t, 9))
    return first[keep]


@pytest.mark.parametrize("version", [2, 3])
def test_fmpy_cvode_integrates_the_me_plant_as_the_oracle_and_the_cs_plant(built, version):
    """Eq. 32-34 under fmpy's CVode (Model Exchange) against the LSODA oracle, within the
    bound CVode's tolerance gives (:func:`_bound`); the CS plant (RK4, 1 ms) against the same
    oracle within 1e-9 (RK4's h^4 error); ME and CS within the sum."""
    fmu = _plant_fmu(built, version)
    ref = _oracle()
    bound = _bound(ref)
    me = fmpy.simulate_fmu(str(fmu), fmi_type="ModelExchange", solver="CVode",
                           input=_held_input(), stop_time=T_END, output_interval=DT,
                           relative_tolerance=RTOL, output=["x[1]", "x[2]", "x[3]", "alpha"])
    rows = _on_grid(me)
    x_me = np.c_[me["x[1]"], me["x[2]"], me["x[3]"]][rows]
    assert x_me.shape == ref.shape
    # (no sensor noise by default: the measured alpha is the state)
    assert np.array_equal(me["alpha"], me["x[1]"])
    t, u = _input()
    cs = fmpy.simulate_fmu(str(fmu), input=np.array(list(zip(t, u, strict=True)),
                                                     dtype=[("time", float), ("u", float)]),
                           stop_time=T_END, output_interval=DT, output=["alpha", "theta", "q"])
    x_cs = np.c_[cs["alpha"], cs["theta"], cs["q"]]
    err_me, err_cs = np.abs(x_me - ref).max(), np.abs(x_cs - ref).max()
    assert err_me <= bound, (err_me, bound)
    assert err_cs <= 1e-9, err_cs
    assert np.abs(x_me - x_cs).max() <= bound + 1e-9
    # and the bound is not loose by orders of magnitude: CVode's error is there to see
    assert err_me >= bound / 1e4, (err_me, bound)


@pytest.mark.parametrize("version", [2, 3])
def test_the_failure_is_a_time_event_at_t_fail(tmp_path, built, version):
    """t_fail off the output grid (7.123 s): the master is told the event time (fmpy records a
    row at exactly t_fail), the FMU logs the failure at t_fail, and the states follow the
    oracle that switches Lambda and theta_p at t_fail, not at the next output point."""
    fmu = _plant_fmu(built, version)
    t_fail, lam_f, th_f = 7.123, 0.2, np.array([2.0, 4.0])
    start = {"t_fail": t_fail, "Lambda_fail": lam_f, "theta_p_fail[1]": float(th_f[0]),
             "theta_p_fail[2]": float(th_f[1])}
    rtol = 1e-10  # (a switch 7 ms late moves the states by 4.5e-6: within 10 bounds at 1e-8)
    me, log, error = _simulate_logged(
        tmp_path, fmu, _held_input(), fmi_type="ModelExchange", solver="CVode",
        stop_time=T_END, output_interval=DT, relative_tolerance=rtol, start_values=start,
        output=["x[1]", "x[2]", "x[3]"])
    assert me is not None, error
    assert t_fail in set(me["time"])
    said = [m for m in log if "the failure" in m]
    assert len(said) == 1 and "t = 7.123:" in said[0], said
    x_me = np.c_[me["x[1]"], me["x[2]"], me["x[3]"]][_on_grid(me)]
    ref = _oracle(t_fail, lam_f, th_f)
    late = _oracle(7.13, lam_f, th_f)  # (what a switch at the next output point gives)
    err = np.abs(x_me - ref).max()
    assert err <= _bound(ref, rtol), err
    assert np.abs(late - ref).max() > 10 * _bound(ref, rtol)


@pytest.fixture(scope="module")
def fmusim_exe() -> Path:
    from test_standard_tools import TOOLS, TOOLS_OUT, need

    exe = TOOLS_OUT / "fmusim"
    if not exe.is_file():
        res = subprocess.run(["bash", str(need(TOOLS / "build-fmusim.sh")), str(TOOLS_OUT)],
                             capture_output=True, text=True, timeout=900)
        assert res.returncode == 0, res.stdout + res.stderr
    return exe


@pytest.mark.parametrize("version", [2, 3])
def test_fmusim_cvode_integrates_the_me_plant_as_the_oracle(tmp_path, built, fmusim_exe,
                                                            version):
    """fmusim 0.0.39 ``--interface-type me --solver cvode`` (the Modelica Association's
    reference simulator): exit 0, not a warning, a row at t_fail exactly (the time event), the
    states within the bound of the oracle.

    The plant runs from alpha0 = 0.1 rad under d_p(t) alone (u = 0), with a failure at 7.123 s.
    fmusim's CVode right-hand side sets the time and the states but not the inputs, and it
    restarts CVode after an event only when the FMU says its states changed: a held input
    CSV left 1.35e-4 at rtol 1e-8 (its steps run past each switch with the old u), and the
    failure (which changes Lambda and theta_p, not the states) leaves 3.5e-6 at rtol 1e-10.
    At rtol 1e-8 the bound of :func:`_bound` holds (measured 8.6e-6 against 1.1e-5)."""
    out = tmp_path / "out.csv"
    start = {"t_fail": "7.123", "Lambda_fail": "0.2", "theta_p_fail[1]": "2",
             "theta_p_fail[2]": "4", "alpha0": "0.1"}
    res = subprocess.run([str(fmusim_exe), "--log-level", "warning", "--logging-on",
                          "--interface-type", "me", "--solver", "cvode", "--tolerance",
                          repr(RTOL), *(a for k, v in start.items() for a in
                                        ("--start-value", k, v)),
                          "--output-interval", repr(DT), "--stop-time", repr(T_END),
                          "--output-variable", "x[1]", "--output-variable", "x[2]",
                          "--output-variable", "x[3]", "--output-file", str(out),
                          str(_plant_fmu(built, version))],
                         capture_output=True, text=True, timeout=600)
    assert res.returncode == 0 and not (res.stdout + res.stderr).strip(), res.stdout + res.stderr
    data = np.genfromtxt(out, delimiter=",", names=True, deletechars="")
    assert 7.123 in set(data["time"])
    x = np.c_[data["x[1]"], data["x[2]"], data["x[3]"]][_on_grid(data)]
    ref = _oracle(7.123, 0.2, np.array([2.0, 4.0]), with_input=False, x0=(0.1, 0.0, 0.0))
    assert x.shape == ref.shape
    assert np.abs(x - ref).max() <= _bound(ref)


# ---------------------------------------------------------------- the FMU's own functions
class MEPlant:
    """One Model Exchange instance of the native plant through fmpy's low-level classes, in
    continuous-time mode after initialization with ``start``."""

    def __init__(self, fmu: Path, where: Path, start: dict[str, float] | None = None):
        self.md = read_model_description(str(fmu))
        with zipfile.ZipFile(fmu) as z:
            z.extractall(where)
        self.version = int(self.md.fmiVersion[0])
        self.vr = {v.name: v.valueReference for v in self.md.modelVariables}
        args = {"unzipDirectory": str(where), "instanceName": "me",
                "modelIdentifier": self.md.modelExchange.modelIdentifier}
        self.log: list[str] = []
        if self.version == 2:
            self.fmu = FMU2Model(guid=self.md.guid, **args)
            self.fmu.instantiate()
            self.fmu.setupExperiment(startTime=0.0)
        else:
            self.fmu = FMU3Model(guid=self.md.guid, **args)
            self.fmu.instantiate()
        self.nx = len(self.md.derivatives)
        for name, value in (start or {}).items():
            self.set(name, value)
        if self.version == 2:
            self.fmu.enterInitializationMode()
            self.fmu.exitInitializationMode()
            self.fmu.newDiscreteStates()
        else:
            self.fmu.enterInitializationMode(startTime=0.0)
            self.fmu.exitInitializationMode()
            self.fmu.updateDiscreteStates()
        self.fmu.enterContinuousTimeMode()

    def set(self, name: str, value: float) -> None:
        f = self.fmu.setReal if self.version == 2 else self.fmu.setFloat64
        f([self.vr[name]], [float(value)])

    def get(self, names: list[str]) -> list[float]:
        f = self.fmu.getReal if self.version == 2 else self.fmu.getFloat64
        return list(f([self.vr[n] for n in names]))

    def set_x(self, x: np.ndarray) -> None:
        arr = (ctypes.c_double * self.nx)(*x)
        self.fmu.setContinuousStates(arr, self.nx)

    def dx(self) -> np.ndarray:
        arr = (ctypes.c_double * self.nx)()
        if self.version == 2:
            self.fmu.getDerivatives(arr, self.nx)
        else:
            self.fmu.getContinuousStateDerivatives(arr, self.nx)
        return np.array(arr[:])

    def directional(self, unknowns: list[str], knowns: list[str], seed: list[float]) -> list:
        return list(self.fmu.getDirectionalDerivative([self.vr[n] for n in unknowns],
                                                      [self.vr[n] for n in knowns], seed))

    def free(self) -> None:
        self.fmu.terminate()
        self.fmu.freeInstance()


STATES = ["x[1]", "x[2]", "x[3]", "x[4]"]
DERS = [f"der({x})" for x in STATES]
OUTPUTS = ["alpha", "theta", "q", "delta_e"]
#: Configurations whose Jacobians differ in form: the paper's plant; an actuator lag, a
#: sin(alpha) term, a deflection limit inside which u acts; failed (Lambda_fail, theta_p_fail)
CASES = {
    "paper": {},
    "actuator, sin term, limit": {"tau_act": 0.05, "theta_sin": 0.3, "u_limit": 0.4},
    "failed": {"t_fail": 0.0, "Lambda_fail": 0.3, "theta_p_fail[1]": 1.5,
               "theta_p_fail[2]": -2.0},
}


@pytest.mark.parametrize("version", [2, 3])
@pytest.mark.parametrize("case", list(CASES))
def test_directional_derivatives_are_the_jacobian(tmp_path, built, version, case):
    """Every (unknown, known) pair the ModelStructure declares: the FMU's directional
    derivative against central finite differences of the FMU's own derivatives and outputs
    (relative 1e-6, steps of 1e-6 of the nominal 1); undeclared pairs are 0; FMI 3.0's
    adjoint is the transpose; and the derivatives are the runtime's eq. 32 bit for bit
    (racfmu.runtime.plant.derivatives and jacobian, the C twin's source)."""
    m = MEPlant(_plant_fmu(built, version), tmp_path / "u", CASES[case])
    try:
        rng = np.random.default_rng(7)
        x = np.r_[rng.uniform(-0.3, 0.3, 3), 0.1 if CASES[case].get("tau_act") else 0.0]
        u = 0.2
        m.fmu.setTime(1.234)
        m.set_x(x)
        m.set("u", u)
        knowns = [*STATES, "u"]
        declared = {}
        for group in (m.md.derivatives, m.md.outputs):
            for unk in group:
                declared[unk.variable.name] = {d.name for d in unk.dependencies}
        h = 1e-6

        def unknowns_at(xv: np.ndarray, uv: float) -> np.ndarray:
            m.set_x(xv)
            m.set("u", uv)
            return np.r_[m.dx(), m.get(OUTPUTS)]

        for j, k in enumerate(knowns):
            e = np.zeros(5)
            e[j] = h
            fd = (unknowns_at(x + e[:4], u + e[4]) - unknowns_at(x - e[:4], u - e[4])) / (2 * h)
            unknowns_at(x, u)
            col = np.array(m.directional(DERS + OUTPUTS, [k], [1.0]))
            for i, name in enumerate(DERS + OUTPUTS):
                if k not in declared[name]:
                    assert col[i] == 0.0, (name, k)
                assert abs(col[i] - fd[i]) <= 1e-6 * max(1.0, abs(fd[i])), (name, k, col[i],
                                                                            fd[i])
        jac = np.array([m.directional(DERS + OUTPUTS, [k], [1.0]) for k in knowns]).T
        if version == 3:
            for i, name in enumerate(DERS + OUTPUTS):
                row = m.fmu.getAdjointDerivative([m.vr[name]], [m.vr[k] for k in knowns],
                                                 [1.0], nSensitivity=len(knowns))
                assert list(row) == list(jac[i]), name
        # the runtime's equations (the same bits): derivatives and jacobian of the plant acting
        cfg = _runtime_plant(CASES[case])
        act = cfg.tau_act > 0
        xs = tuple(x) if act else tuple(x[:3])
        ua = float(np.clip(u, -cfg.u_limit, cfg.u_limit))
        want = plant_rt.derivatives(cfg, 1.234, xs, ua)
        assert list(m.dx()[: len(want)]) == list(want)
        dfdx, dfdu = plant_rt.jacobian(cfg, xs)
        n = len(xs)
        assert [list(r) for r in jac[:n, :n]] == [list(r) for r in dfdx]
        assert list(jac[:n, 4]) == list(dfdu)
    finally:
        m.free()


def _runtime_plant(start: dict[str, float]) -> plant_rt.PlantConfig:
    cfg = plant_rt.plant_from_model(load_model().plant, tau_act=start.get("tau_act", 0.0))
    from dataclasses import replace

    cfg = replace(cfg, theta_sin=start.get("theta_sin", 0.0),
                  u_limit=start.get("u_limit", math.inf), kernel={})
    if "t_fail" in start:
        cfg = replace(cfg, Lambda=start["Lambda_fail"],
                      theta_p=(start["theta_p_fail[1]"], start["theta_p_fail[2]"]), kernel={})
    return cfg


@pytest.mark.parametrize("version", [2, 3])
@pytest.mark.parametrize(("name", "value", "why"), [
    ("u_delay", 0.02, "u_delay: expected 0 in Model Exchange"),
    ("u_rate_limit", 1.0, "u_rate_limit: expected none (inf) in Model Exchange"),
])
def test_me_refuses_what_acts_between_communication_points(tmp_path, built, version, name,
                                                           value, why):
    """u_delay (whole communication steps) and u_rate_limit (between communication points)
    have no meaning when the master's solver integrates: exitInitializationMode gives an
    error naming the variable, what is expected and what was given. The same values are
    accepted in co-simulation."""
    fmu = _plant_fmu(built, version)
    res, log, error = _simulate_logged(tmp_path, fmu, fmi_type="ModelExchange", stop_time=0.1,
                                       start_values={name: value})
    assert res is None and "xitInitializationMode" in error
    said = [m for m in log if why in m]
    assert said and f"got {value:g}" in said[0], log
    fmpy.simulate_fmu(str(fmu), stop_time=0.1, output_interval=0.01,
                      start_values={name: value})


@pytest.mark.parametrize("version", [2, 3])
def test_me_state_machine_refuses_calls_out_of_mode(tmp_path, built, version, capsys):
    """A state that is not finite, a wrong number of states, and SetContinuousStates in event
    mode are errors whose message names the call and the reason; the instance keeps its
    state."""
    m = MEPlant(_plant_fmu(built, version), tmp_path / "u")
    call = "fmi2SetContinuousStates" if version == 2 else "fmi3SetContinuousStates"
    try:
        x0 = m.get(STATES)
        for bad, said in (
                (lambda: m.set_x(np.array([np.nan, 0.0, 0.0, 0.0])),
                 f"{call}: x[1]: expected a finite number, got nan"),
                (lambda: m.fmu.setContinuousStates((ctypes.c_double * 3)(0.1, 0.0, 0.0), 3),
                 f"{call}: nx: expected 4 (the number of continuous states), got 3"),
                (lambda: (m.fmu.enterEventMode(), m.set_x(np.array([0.1, 0.0, 0.0, 0.0]))),
                 f"{call} must not be called in state EventMode")):
            with pytest.raises(FMICallException):
                bad()
            assert said in capsys.readouterr().out
            assert m.get(STATES) == x0
    finally:
        m.free()


def test_the_python_plant_stays_co_simulation(built):
    """pythonfmu 0.7 has no Model Exchange: the Python plant declares co-simulation only,
    without the native plant's state rows (the value references of the rest agree)."""
    py = read_model_description(str(built / "AircraftShortPeriod.fmu"))
    nat = read_model_description(str(_plant_fmu(built, 2)))
    assert py.modelExchange is None and nat.modelExchange is not None
    names_py = [v.name for v in py.modelVariables]
    assert [v.name for v in nat.modelVariables][: len(names_py)] == names_py
    table = interface.of_model("AircraftShortPeriod", load_model())
    assert [v.name for v in table.continuous_states] == STATES


# ---------------------------------------------------------------- our masters
def _me_variant(ssp: Path, dest: Path, implementation: str = "ModelExchange") -> Path:
    """The SSP with the plant's SSD component naming its implementation (SSP 1.0)."""
    with zipfile.ZipFile(ssp) as zin, zipfile.ZipFile(dest, "w") as zout:
        for item in zin.infolist():
            data = zin.read(item.filename)
            if item.filename == "SystemStructure.ssd":
                data = data.replace(b'<ssd:Component name="plant"',
                                    f'<ssd:Component name="plant" implementation='
                                    f'"{implementation}"'.encode())
            zout.writestr(item, data)
    return dest


@pytest.mark.parametrize(("scenario", "stop", "step"), [
    (None, 10.0, None), ("fail-lambda1to0.4-t60", 62.0, 0.005)])
def test_the_python_master_couples_the_me_plant(tmp_path, native, scenario, stop, step):
    """The closed loop of the native SSP with its plant as Model Exchange (the SSD's
    implementation="ModelExchange"): the Python master integrates it between the
    communication points by solve_ivp (LSODA at rtol 1e-10, the FMU's exact Jacobian), the
    failure at t = 60 s a time event. Every recorded signal agrees with the CS plant's loop
    (RK4 at 1 ms, within 1e-11 of the exact solution, as above) within 1e-7 (measured
    2.2e-9 and 1.0e-9): the integrator's tolerance, summed over the steps (1e4 x 1e-10 x
    max |x| <= 1e-7)."""
    from racfmu.cosim import run_ssp

    ssp = native / "ClosedLoop.ssp"
    cs = run_ssp(ssp, scenario=scenario, stop_time=stop, step_size=step)
    me = run_ssp(_me_variant(ssp, tmp_path / "me.ssp"), scenario=scenario, stop_time=stop,
                 step_size=step)
    assert me.diverged_at is None and cs.diverged_at is None
    names = cs.data.dtype.names
    assert me.data.dtype.names == names and len(me.data) == len(cs.data)
    worst = {n: float(np.abs(me.data[n] - cs.data[n]).max()) for n in names}
    assert max(worst.values()) <= 1e-7, worst
    assert worst["plant.q"] > 0  # (two integrators, not one run twice)


def test_the_ssd_names_the_interface_and_each_master_says_what_it_takes(tmp_path, built,
                                                                        native):
    """implementation="ModelExchange" of an FMU without Model Exchange (the Python plant),
    of the C loop (co-simulation only), and an implementation SSP 1.0 does not define: each
    a one-line error naming the component and what is expected."""
    from racfmu.cosim import run_ssp
    from racfmu.cosim.cloop import CSession
    from racfmu.cosim.master import CosimError
    from racfmu.ssp import SSPArchive, SSPError

    with pytest.raises(CosimError, match="plant: AircraftShortPeriod.fmu: expected an FMI "
                                         "2.0 FMU with Model Exchange"):
        run_ssp(_me_variant(built / "ClosedLoop.ssp", tmp_path / "py.ssp"), stop_time=0.01)
    with pytest.raises(CosimError, match="plant: implementation ModelExchange: the C loop "
                                         "couples co-simulation FMUs only"):
        CSession(_me_variant(native / "ClosedLoop.ssp", tmp_path / "c.ssp"),
                 native / "racloop.so")
    with pytest.raises(SSPError, match="plant: implementation: expected one of any, "
                                       "CoSimulation, ModelExchange, ScheduledExecution, got "
                                       "'ME'"):
        SSPArchive(_me_variant(native / "ClosedLoop.ssp", tmp_path / "bad.ssp", "ME"))


def test_the_report_comparison_is_cvode_against_rk4(tmp_path, native):
    """racfmu.study.plant_interfaces (the report's and docs/fmus.md's figure): on the native
    SSP's plant, the states by both interfaces within the bound of CVode at its rtol
    (:func:`_bound`, as the test against the oracle), and a kept value with a wrong shape is
    refused naming the key."""
    from racfmu.study import plant_interfaces as pi

    value = pi.from_ssp(native / "ClosedLoop.ssp", INPUT)
    me, cs = np.asarray(value["me"]), np.asarray(value["cs"])
    assert me.shape == cs.shape == (len(value["time"]), 3)
    assert 0 < max(value["max_difference"].values()) <= _bound(cs, value["rtol"])
    assert pi.checked(value) is value
    with pytest.raises(ValueError, match="me: expected 1001 finite rows of 3"):
        pi.checked({**value, "me": value["me"][:-1]})
    assert pi.figure(value, tmp_path / "f.png").stat().st_size > 10_000
