"""Benchmark of the closed loop and the FMUs' per-step cost (``make bench``): prints wall
times against their goals, asserts nothing.

1. per FMU: the cost of one doStep at h = 1 ms, through fmpy's FMU2Slave wrapper and
   through the binary's own fmi2DoStep (what a C master pays), and of a whole communication
   step (set the inputs, doStep, get every output);
2. the paper's 120 s scenario (Lambda 0.8, rho 1, robust MRAC) at h = 1 ms:
   the FMUs and ClosedLoop.ssp under our master (racfmu.cosim.run_ssp, in-process, and
   ``racfmu simulate`` with start-up and CSV), the in-process core
   (racfmu.study.simulate.run), and a plain scipy script of the continuous-time loop as a
   user would write it (tests/bench/scipy_loop.py: one solve_ivp, LSODA, rtol 1e-9);
3. how far each fixed-step run is from the continuous-time solution (max |theta - theta_CT|
   over the 1 ms grid; the CT solution from tests/reference_ct.py, DOP853 at rtol 1e-10).
"""

from __future__ import annotations

import ctypes
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "tests"))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from fmpy import extract, read_model_description  # noqa: E402
from fmpy.fmi2 import FMU2Slave  # noqa: E402

SSP = ROOT / "build" / "ClosedLoop.ssp"
T, H = 120.0, 1e-3
GOALS = {"RobustAdaptiveController": 15.0, "AircraftShortPeriod": 12.0}  # us per doStep
INPUTS = {"RobustAdaptiveController": {"r": 0.08, "alpha": 0.01, "theta": 0.02, "q": 0.0},
          "AircraftShortPeriod": {"u": 0.01}, "PitchCommand": {}}


def per_step_costs(fmu: Path, inputs: dict[str, float], n: int = 20000
                   ) -> tuple[float, float, float]:
    """(fmpy doStep, binary doStep, whole communication step) in seconds per call: the best
    of three rounds of n calls each."""
    md = read_model_description(str(fmu))
    vr = {v.name: v.valueReference for v in md.modelVariables}
    outs = [v.valueReference for v in md.modelVariables
            if v.causality == "output" and v.type == "Real"]
    f = FMU2Slave(guid=md.guid, unzipDirectory=extract(str(fmu)),
                  modelIdentifier=md.coSimulation.modelIdentifier, instanceName="bench")
    f.instantiate()
    f.setupExperiment(startTime=0.0)
    f.enterInitializationMode()
    f.exitInitializationMode()
    in_vr = (ctypes.c_uint * len(inputs))(*[vr[k] for k in inputs])
    in_val = (ctypes.c_double * len(inputs))(*inputs.values())
    out_vr = (ctypes.c_uint * len(outs))(*outs)
    out_val = (ctypes.c_double * len(outs))()
    c, dll = f.component, f.dll
    if inputs:
        dll.fmi2SetReal(c, in_vr, len(inputs), in_val)
    best = [np.inf, np.inf, np.inf]
    k = 0
    for _ in range(3):
        t0 = time.perf_counter()
        for _ in range(n):
            f.doStep(k * H, H)
            k += 1
        best[0] = min(best[0], (time.perf_counter() - t0) / n)
        t0 = time.perf_counter()
        for _ in range(n):
            dll.fmi2DoStep(c, k * H, H, 1)
            k += 1
        best[1] = min(best[1], (time.perf_counter() - t0) / n)
        t0 = time.perf_counter()
        for _ in range(n):
            if inputs:
                dll.fmi2SetReal(c, in_vr, len(inputs), in_val)
            dll.fmi2DoStep(c, k * H, H, 1)
            dll.fmi2GetReal(c, out_vr, len(outs), out_val)
            k += 1
        best[2] = min(best[2], (time.perf_counter() - t0) / n)
    f.terminate()
    f.freeInstance()
    return best[0], best[1], best[2]


def print_per_step(build: Path, label: str) -> None:
    """The per-step table of the FMUs in ``build`` (this process must not have imported
    racfmu: each build's FMUs bring their own copy)."""
    print(f"per-step cost at h = 1 ms, {label} (best of 3 x 20000 steps), in microseconds:")
    print(f"  {'FMU':26s} {'doStep (fmpy)':>14s} {'doStep (binary)':>16s} "
          f"{'set+doStep+get':>15s}  goal")
    for name, inputs in INPUTS.items():
        a, b, c = per_step_costs(build / f"{name}.fmu", inputs)
        goal = GOALS.get(name)
        verdict = (f"<= {goal:g}: {'met' if a * 1e6 <= goal else 'NOT met'}" if goal
                   else "(the pythonfmu floor: r(t) only)")
        print(f"  {name:26s} {a * 1e6:14.1f} {b * 1e6:16.1f} {c * 1e6:15.1f}  {verdict}",
              flush=True)


def main() -> None:
    if len(sys.argv) == 3 and sys.argv[1] == "--per-step":
        print_per_step(Path(sys.argv[2]), f"the FMUs of {sys.argv[2]}")
        return
    baseline = None
    if len(sys.argv) == 3 and sys.argv[1] == "--baseline":
        baseline = Path(sys.argv[2])
    elif len(sys.argv) != 1:
        raise SystemExit("usage: bench_cosim.py [--baseline BUILD_DIR | --per-step BUILD_DIR]")
    # each build in a process of its own (pythonfmu shares one racfmu per process)
    for build in [b for b in (baseline, ROOT / "build") if b is not None]:
        subprocess.run([sys.executable, __file__, "--per-step", str(build)], check=True)

    import reference_ct
    import scipy_loop
    from racfmu.cosim import run_ssp
    from racfmu.model import load_model
    from racfmu.runtime import command, core, plant
    from racfmu.study import simulate

    m = load_model()
    p, d = m.plant, m.design
    print("closed loop, 120 s at h = 1 ms, Lambda 0.8, rho 1, robust MRAC:")
    t0 = time.perf_counter()
    res = run_ssp(SSP, scenario="lambda0.8-rho1", mode="robust")
    t_fmu = time.perf_counter() - t0
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        subprocess.run([sys.executable, "-m", "racfmu.cli", "simulate", str(SSP), "--scenario",
                        "lambda0.8-rho1", "--mode", "robust", "--quiet", "--out",
                        str(Path(tmp) / "o.csv")], check=True, stdout=subprocess.DEVNULL)
        t_cli = time.perf_counter() - t0
    cfg = core.make_controller(Ap=p.Ap, Bp=p.Bp, Cp=p.Cp, Kx=d.Kx_paper, Krc=d.Krc_paper,
                               rho_lambda=1.0, rho_theta=1.0)
    setup = simulate.LoopSetup(cfg, plant.plant_from_model(p, Lambda=0.8),
                               command.make_command())
    t0 = time.perf_counter()
    core_run = simulate.run(setup, T, H)
    t_core = time.perf_counter() - t0
    t0 = time.perf_counter()
    t_sp, theta_sp = scipy_loop.run(0.8, 1.0, T, H)
    t_scipy = time.perf_counter() - t0
    print(f"  FMUs + SSP, our master (run_ssp, in-process)      {t_fmu:7.2f} s")
    print(f"  FMUs + SSP, racfmu simulate (start-up, CSV)       {t_cli:7.2f} s")
    print(f"  in-process core (racfmu.study.simulate.run)       {t_core:7.2f} s")
    print(f"  scipy script (solve_ivp LSODA, rtol 1e-9)         {t_scipy:7.2f} s")
    ratio = t_fmu / t_scipy
    print(f"  FMU closed loop / scipy script = {ratio:.2f}   goal <= 3: "
          f"{'met' if ratio <= 3 else 'NOT met'}")

    grid = np.arange(round(T / H) + 1) * H
    ct = reference_ct.solve(0.8, 1.0, True, grid)[:, 1]
    print("distance to the continuous-time solution, max |theta - theta_CT| [rad]:")
    print(f"  FMUs (Gauss-Seidel, h = 1 ms)   {np.max(np.abs(res.data['plant.theta'] - ct)):.3e}")
    print(f"  in-process core (h = 1 ms)      {np.max(np.abs(core_run['theta'] - ct)):.3e}")
    print(f"  scipy LSODA script              {np.max(np.abs(theta_sp - ct[: t_sp.size])):.3e}")
    print(f"  FMUs vs in-process core         "
          f"{np.max(np.abs(res.data['plant.theta'] - core_run['theta'])):.3e}")


if __name__ == "__main__":
    main()
