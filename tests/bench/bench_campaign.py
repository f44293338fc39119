"""Benchmark of ``racfmu campaign`` (``make bench``): prints figures, asserts nothing.

1. the per-case cost of each part (start-up, co-simulation, metrics, the rest) of the
   default campaign's cases (120 s at 1 ms, the native engine: the C FMUs under the C loop);
2. the per-case overhead of dask: the same cases in a plain loop in this process against a
   LocalCluster of one worker, in the steady state (the rate between the 10th and the 90th
   percent of the cases' ends: without the cluster's start and the drain, which a campaign
   of 10^4 cases pays once);
3. scaling from 1 to 2 workers (efficiency = t1 / (2 t2), goal >= 90 %);
4. what the full default campaign (10^4 cases) takes at the 2-worker rate (goal <= 4 min),
   beside what the bare C loop alone needs for it on 2 cores; the campaign itself:
   ``racfmu campaign models/gtm_m08_30kft/campaign.toml``;
5. one case's cost on the 2-worker campaign (worker seconds a case in the steady state),
   split into co-simulation / metrics / the rest, against the bare C-host loop of the same
   case (tests/c_host/loop_host.c: the same FMUs and parameters, no Python; it records
   theta, the campaign 15 signals), and the ratio (goal <= 1.3).

usage: bench_campaign.py [N]   (N cases per measurement, default 100)
"""

from __future__ import annotations

import dataclasses
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
NATIVE = ROOT / "build" / "native"
sys.path.insert(0, str(ROOT / "tests"))
sys.path.insert(0, str(Path(__file__).resolve().parent))


def bare_host_seconds(spec, case: dict, records: list[tuple[str, str]]) -> float:
    """The same case in the C host (its own timing of the stepping loop, best of three):
    the parameters the campaign's master would set (checked and typed by run_parameters),
    recording ``records`` at every point."""
    from bench_native import host_seconds
    from chost import compile_loop_host, loop_command
    from racfmu.campaign import overrides_of
    from racfmu.cosim.master import run_parameters
    from racfmu.ssp import SSPArchive

    arch = SSPArchive(NATIVE / "ClosedLoop.ssp")
    from fmpy import read_model_description

    with tempfile.TemporaryDirectory(prefix="racfmu_bench_case_") as tmp:
        work = Path(tmp)
        variables = {}
        for comp in arch.ssd.components.values():
            dest = work / f"{comp.name}.fmu"
            dest.write_bytes(arch.files[comp.source])
            variables[comp.name] = {v.name: v for v in
                                    read_model_description(str(dest)).modelVariables}
        params = run_parameters(arch, spec.scenario, None, overrides_of(case), variables)
        exe = compile_loop_host(work)
        dirs = {c: NATIVE / "fmi2" for c in ("command", "controller", "plant")}
        cmd = loop_command(exe, dirs, work, params, records, spec.stop_time,
                           spec.step_size, options=("--quiet",))
        return host_seconds(cmd, {})


def main() -> None:
    from racfmu.campaign import load_results, read_spec, run_campaign, run_case, sample

    n = int(sys.argv[1]) if len(sys.argv) > 1 else 100
    full = read_spec(ROOT / "models" / "gtm_m08_30kft" / "campaign.toml")
    spec = dataclasses.replace(full, samples=n)
    ssp, loop = NATIVE / "ClosedLoop.ssp", NATIVE / "racloop.so"
    ssp_bytes, loop_bytes = ssp.read_bytes(), loop.read_bytes()
    cases = sample(spec)
    print(f"racfmu campaign: {n} cases of the default campaign ({spec.stop_time:g} s at "
          f"{spec.step_size:g} s), native engine")
    t0 = time.perf_counter()
    rows = [run_case(k, cases[k], spec, ssp_bytes, loop_bytes) for k in range(n)]
    t_plain = time.perf_counter() - t0
    parts = {k: float(np.mean([r[k] for r in rows])) for k in
             ("t_startup", "t_cosim", "t_metrics", "wall_time")}
    print("  per case, in this process (a plain loop):")
    print(f"    start-up (extract, load, instantiate; once)  {rows[0]['t_startup']:.3f} s")
    print(f"    co-simulation (C loop, 120 000 steps)       {parts['t_cosim']:.3f} s")
    print(f"    metrics                                      {parts['t_metrics']:.3f} s")
    print(f"    whole case                                   {t_plain / n:.3f} s")
    times, writes, steady = {}, {}, {}
    with tempfile.TemporaryDirectory(prefix="racfmu_bench_campaign_") as tmp:
        for w in (1, 2):
            ends: list[float] = []
            t0 = time.perf_counter()
            run_campaign(spec, Path(tmp) / f"w{w}", ssp=ssp, loop=loop, workers=w,
                         progress=False,
                         on_result=lambda k, row, ends=ends: ends.append(time.perf_counter()))
            times[w] = time.perf_counter() - t0
            # the steady rate: between the 10th and the 90th percent of the cases' ends
            # (without the cluster's start, the workers' imports and extraction, the drain)
            a, b = len(ends) // 10, len(ends) - len(ends) // 10
            steady[w] = (ends[b - 1] - ends[a]) / (b - 1 - a)
            write = load_results(Path(tmp) / f"w{w}")["wall_time"].mean()
            meta = json.loads((Path(tmp) / f"w{w}" / "campaign.json").read_text())
            writes[w] = meta["write_seconds_per_case"]
            print(f"  LocalCluster, {w} worker{'s' if w > 1 else ''}: {times[w]:.1f} s, "
                  f"{steady[w] * 1e3:.1f} ms a case in the steady state (a case "
                  f"{write:.3f} s on its worker)")
    over = steady[1] - t_plain / n
    print(f"  dask's overhead per case in the steady state (scheduling, results, writing): "
          f"{over * 1e3:.1f} ms")
    eff = steady[1] / (2 * steady[2])
    print(f"  scaling 1 -> 2 workers (steady state): efficiency {eff:.0%}   goal >= 90 %: "
          f"{'met' if eff >= 0.9 else 'NOT met'} (2 workers on 2 cores share them with the "
          "driver and the scheduler)")
    start = times[2] - steady[2] * n
    est = start + full.samples * steady[2]
    # one case, part by part, on the 2-worker campaign against the bare C host
    t_case = 2 * steady[2]  # worker seconds per case
    bare = bare_host_seconds(spec, cases[0], [("plant", "theta")])
    print(f"  the full default campaign ({full.samples} cases) at this rate: {est / 60:.1f} "
          f"min   goal <= 4 min: {'met' if est <= 240 else 'NOT met'}; the bare C loop "
          f"alone on 2 cores: {full.samples * bare / 2 / 60:.1f} min")
    print(f"  one case on the 2-worker campaign: {t_case:.3f} worker-seconds")
    print(f"    co-simulation (C loop)   {parts['t_cosim']:.3f} s (in this process)")
    print(f"    metrics                  {parts['t_metrics']:.3f} s")
    print(f"    the rest (contention, dask, the driver's writing)  "
          f"{t_case - parts['t_cosim'] - parts['t_metrics']:.3f} s")
    print(f"      of which the driver writing a block of rows (cases.jsonl, fsync)  "
          f"{writes[2]:.4f} s a case (the driver's, beside the workers' seconds)")
    print(f"    the bare C-host loop of the same case (no Python)  {bare:.3f} s")
    verdict = 'met' if t_case <= 1.3 * bare else 'NOT met'
    print(f"    ratio {t_case / bare:.2f}   goal <= 1.3: {verdict}")


if __name__ == "__main__":
    main()
