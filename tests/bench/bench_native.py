"""Benchmark of the native twin (``make bench``): prints wall times against their
goals, asserts nothing.

1. per native FMU: one doStep at h = 1 ms through fmpy's wrapper and through the binary,
   and a whole communication step (as bench_cosim.py measures the Python FMUs);
2. the native controller against the Python one in the same C host (tests/c_host/
   loop_host.c), the same 120 000 steps with its inputs held (goal: >= 30x faster);
3. the native closed loop, 120 s at 1 ms, in the C host against real time (goal: >= 1000x
   real time, i.e. <= 0.12 s);
4. the same closed loop under our Python master (racfmu.cosim.run_ssp): the native SSP, the
   pythonfmu SSP and the plain scipy script (tests/bench/scipy_loop.py);
5. the native controller's doStep with steps an ulp off h, as fmusim hands them
   ((k+1)h - kh), against exact steps (goal: <= 1.1x; the step in force is kept).
"""

from __future__ import annotations

import subprocess
import sys
import sysconfig
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "tests"))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_cosim import INPUTS, per_step_costs  # noqa: E402
from chost import compile_loop_host, loop_command  # noqa: E402

BUILD = ROOT / "build"
NATIVE = BUILD / "native"
T, H = 120.0, 1e-3


def host_seconds(cmd: list[str], env: dict[str, str]) -> float:
    """The C host's own timing of its stepping loop (best of three runs)."""
    best = float("inf")
    for _ in range(3):
        res = subprocess.run(cmd, capture_output=True, text=True, env=env, check=True)
        line = next(x for x in res.stderr.splitlines() if x.startswith("loop_seconds="))
        best = min(best, float(line.split("=")[1]))
    return best


def controller_alone(exe: Path, fmu_dir: Path, work: Path) -> list[str]:
    """loop_host with the controller only, its inputs held (set at initialization)."""
    from fmpy import read_model_description

    fmu = fmu_dir / "RobustAdaptiveController.fmu"
    md = read_model_description(str(fmu))
    vr = {v.name: v.valueReference for v in md.modelVariables}
    dest = work / f"{fmu_dir.name}_ctrl"
    if not dest.is_dir():
        import zipfile

        with zipfile.ZipFile(fmu) as z:
            z.extractall(dest)
    held = [f"0.{vr[k]}={v!r}" for k, v in INPUTS["RobustAdaptiveController"].items()]
    return [str(exe), "--quiet", repr(T), repr(H),
            f"{dest}:{md.coSimulation.modelIdentifier}:{md.guid}", "--", "--", *held,
            "--", f"0.{vr['u']}"]


def main() -> None:
    print("per-step cost of the native FMUs at h = 1 ms (best of 3 x 20000 steps), in "
          "microseconds:")
    print(f"  {'FMU':26s} {'doStep (fmpy)':>14s} {'doStep (binary)':>16s} {'set+doStep+get':>15s}")
    for name, inputs in INPUTS.items():
        a, b, c = per_step_costs(NATIVE / "fmi2" / f"{name}.fmu", inputs)
        print(f"  {name:26s} {a * 1e6:14.2f} {b * 1e6:16.3f} {c * 1e6:15.2f}", flush=True)

    with tempfile.TemporaryDirectory(prefix="racfmu_bench_native_") as tmp:
        work = Path(tmp)
        exe = compile_loop_host(work)
        py_env = {"PYTHONPATH": sysconfig.get_paths()["purelib"]}  # numpy for pythonfmu
        t_nat = host_seconds(controller_alone(exe, NATIVE / "fmi2", work), {})
        t_py = host_seconds(controller_alone(exe, BUILD, work), py_env)
        n = round(T / H)
        print(f"controller alone in the C host, {n} steps (set nothing, doStep, get u):")
        print(f"  native   {t_nat:8.4f} s  ({t_nat / n * 1e9:7.1f} ns a step)")
        print(f"  Python   {t_py:8.4f} s  ({t_py / n * 1e6:7.2f} us a step)")
        ratio = t_py / t_nat
        verdict = "met" if ratio >= 30 else "NOT met"
        print(f"  native is {ratio:.0f}x faster   goal >= 30x: {verdict}")

        from racfmu.ssp import SSPArchive

        params = SSPArchive(NATIVE / "ClosedLoop.ssp").parameters("lambda0.8-rho1")
        dirs = {c: NATIVE / "fmi2" for c in ("command", "controller", "plant")}
        cmd = loop_command(exe, dirs, work, params, [("plant", "theta")], T,
                           options=("--quiet",))
        t_loop = host_seconds(cmd, {})
        print(f"native closed loop in the C host, {T:g} s at h = 1 ms (Lambda 0.8, rho 1, "
              "robust MRAC):")
        print(f"  {t_loop:.4f} s = {T / t_loop:.0f}x real time   goal >= 1000x (<= 0.12 s): "
              f"{'met' if t_loop <= 0.12 else 'NOT met'}")

    import scipy_loop
    from racfmu.cosim import run_ssp

    print(f"closed loop, {T:g} s at h = 1 ms, under our Python master (racfmu.cosim.run_ssp):")
    times = {}
    for label, ssp in (("native FMUs (FMI 2.0)", NATIVE / "ClosedLoop.ssp"),
                       ("pythonfmu FMUs", BUILD / "ClosedLoop.ssp")):
        t0 = time.perf_counter()
        run_ssp(ssp, scenario="lambda0.8-rho1", mode="robust")
        times[label] = time.perf_counter() - t0
    t0 = time.perf_counter()
    scipy_loop.run(0.8, 1.0, T, H)
    times["scipy script (solve_ivp LSODA, rtol 1e-9)"] = time.perf_counter() - t0
    for label, t in times.items():
        print(f"  {label:44s} {t:7.2f} s")
    nat, py = times["native FMUs (FMI 2.0)"], times["pythonfmu FMUs"]
    print(f"  native / pythonfmu = {nat / py:.2f}; the rest is the master's Python loop "
          f"(about {nat / (T / H) * 1e6:.1f} us a step)")


def jittered_steps(n: int = 120_000) -> None:
    """The native controller (robust MRAC) stepped n times by its binary's fmi2DoStep, with
    steps of exactly h and with the steps fmusim computes, (k+1)h - kh."""
    from ctypes import c_double

    from fmpy import extract, read_model_description
    from fmpy.fmi2 import FMU2Slave

    fmu = NATIVE / "fmi2" / "RobustAdaptiveController.fmu"
    md = read_model_description(str(fmu))
    unzip = extract(str(fmu))
    jitter = sum(1 for k in range(n) if (k + 1) * H - k * H != H)
    best = {}
    for label in ("exact steps", "fmusim's steps"):
        s = FMU2Slave(guid=md.guid, unzipDirectory=unzip,
                      modelIdentifier=md.coSimulation.modelIdentifier, instanceName="c")
        s.instantiate()
        times = []
        for _ in range(3):
            s.setupExperiment(startTime=0.0)
            s.enterInitializationMode()
            s.exitInitializationMode()
            step, comp = s.dll.fmi2DoStep, s.component
            # (the arguments made before the clock starts: the loop is the same for both)
            args = [(c_double(k * H), c_double(H if label == "exact steps" else
                                               (k + 1) * H - k * H)) for k in range(n)]
            t0 = time.perf_counter()
            for t, h in args:
                step(comp, t, h, 1)
            times.append(time.perf_counter() - t0)
            s.reset()
        s.freeInstance()
        best[label] = min(times) / n
    ratio = best["fmusim's steps"] / best["exact steps"]
    print(f"native controller doStep, {n} steps ({jitter} of fmusim's differ from h by an "
          "ulp):")
    for label, t in best.items():
        print(f"  {label:16s} {t * 1e6:6.2f} us a step")
    print(f"  ratio {ratio:.2f}   goal <= 1.1x: {'met' if ratio <= 1.1 else 'NOT met'}")


if __name__ == "__main__":
    main()
    jittered_steps()
