"""Benchmark of the closed loop (issue 3): prints wall times, asserts nothing.

The paper's 120 s scenario at h = 1 ms, three ways in one run:
1. through the FMUs and ClosedLoop.ssp with `racfmu simulate` (our fmpy master);
2. in-process with the core (racfmu.study.simulate.run);
3. a plain scipy solve_ivp of the continuous-time closed loop (tests/reference_ct.py);
and the per-call cost of each FMU's doStep.
"""

from __future__ import annotations

import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "tests"))

import reference_ct  # noqa: E402
from fmpy import extract, read_model_description  # noqa: E402
from fmpy.fmi2 import FMU2Slave  # noqa: E402
from racfmu.model import load_model  # noqa: E402
from racfmu.runtime import command, core, plant  # noqa: E402
from racfmu.study import simulate  # noqa: E402

SSP = ROOT / "build" / "ClosedLoop.ssp"
T, H = 120.0, 1e-3


def per_step_cost(fmu: Path, inputs: dict[str, float], n: int = 20000) -> float:
    md = read_model_description(str(fmu))
    vr = {v.name: v.valueReference for v in md.modelVariables}
    f = FMU2Slave(guid=md.guid, unzipDirectory=extract(str(fmu)),
                  modelIdentifier=md.coSimulation.modelIdentifier, instanceName="bench")
    f.instantiate()
    f.setupExperiment(startTime=0.0)
    f.enterInitializationMode()
    f.exitInitializationMode()
    if inputs:
        f.setReal([vr[k] for k in inputs], list(inputs.values()))
    t0 = time.perf_counter()
    for k in range(n):
        f.doStep(k * H, H)
    el = (time.perf_counter() - t0) / n
    f.terminate()
    f.freeInstance()
    return el


def main() -> None:
    m = load_model()
    p, d = m.plant, m.design
    print("closed-loop benchmark: 120 s, h = 1 ms, scenario lambda0.8-rho1, robust MRAC")
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        subprocess.run([sys.executable, "-m", "racfmu.cli", "simulate", str(SSP), "--scenario",
                        "lambda0.8-rho1", "--mode", "robust", "--quiet", "--out",
                        str(Path(tmp) / "o.csv")], check=True, stdout=subprocess.DEVNULL)
        t_fmu = time.perf_counter() - t0
    cfg = core.make_controller(Ap=p.Ap, Bp=p.Bp, Cp=p.Cp, Kx=d.Kx_paper, Krc=d.Krc_paper,
                               rho_lambda=1.0, rho_theta=1.0)
    setup = simulate.LoopSetup(cfg, plant.plant_from_model(p, Lambda=0.8),
                               command.make_command())
    t0 = time.perf_counter()
    simulate.run(setup, T, H)
    t_core = time.perf_counter() - t0
    t0 = time.perf_counter()
    reference_ct.solve(0.8, 1.0, True, np.arange(0, 120001) * H, rtol=1e-8)
    t_scipy = time.perf_counter() - t0
    print(f"  FMUs + SSP (racfmu simulate, incl. start-up, CSV)  {t_fmu:7.2f} s")
    print(f"  in-process core (racfmu.study.simulate.run)            {t_core:7.2f} s")
    print(f"  scipy solve_ivp DOP853, rtol 1e-8 (continuous)    {t_scipy:7.2f} s")
    ratio = t_fmu / t_scipy
    verdict = "met" if ratio <= 3 else "NOT met"
    print(f"  FMU run / scipy script = {ratio:.2f}   goal <= 3: {verdict}")
    with tempfile.TemporaryDirectory():
        build = ROOT / "build"
        c = per_step_cost(build / "RobustAdaptiveController.fmu",
                          {"r": 0.08, "alpha": 0.01, "theta": 0.02, "q": 0.0})
        pl = per_step_cost(build / "AircraftShortPeriod.fmu", {"u": 0.01})
        pc = per_step_cost(build / "PitchCommand.fmu", {})
    print(f"  doStep per call: controller {c*1e6:6.1f} us, plant {pl*1e6:6.1f} us, "
          f"command {pc*1e6:6.1f} us")


if __name__ == "__main__":
    main()
