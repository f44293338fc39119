"""Soak benchmark (``make soak``): prints figures, asserts nothing.

1. One hour simulated at 1 ms through ClosedLoop.ssp with our master (3.6 million
   communication steps of three FMUs), the resident set size sampled every simulated
   minute: growth over the run and per simulated hour.
2. 500 instantiate/initialize/step/free cycles of each FMU on one loaded binary
   (racfmu.battery's leak check): memory growth per cycle.
"""

from __future__ import annotations

import sys
import tempfile
import time
from pathlib import Path

from racfmu.battery.instance import Context, Instance
from racfmu.battery.leak import instance_cycle, rss_bytes
from racfmu.cosim import run_ssp

ROOT = Path(__file__).resolve().parents[2]
BUILD = ROOT / "build"
HOURS = float(sys.argv[1]) if len(sys.argv) > 1 else 1.0


def soak_run() -> None:
    from tqdm import tqdm

    samples: list[tuple[int, int]] = []
    stop = 3600.0 * HOURS
    bar = tqdm(total=round(stop * 1000), desc="soak", unit="step", unit_scale=True,
               disable=None, file=sys.stderr)

    def progress(k: int, n: int) -> None:
        bar.update(k - bar.n)
        if k % 60000 == 0:  # every simulated minute
            samples.append((k, rss_bytes()))

    t0 = time.perf_counter()
    with bar:
        res = run_ssp(BUILD / "ClosedLoop.ssp", stop_time=stop, progress=progress)
    wall = time.perf_counter() - t0
    k0, r0 = samples[1] if len(samples) > 1 else samples[0]  # after the first minute
    k1, r1 = samples[-1]
    # the recorded rows (allocated up front, touched as they are written) account for
    # rows * row_bytes of the growth; the rest is what the FMUs and the master add
    row_bytes = res.data.nbytes / len(res.data)
    rest = (r1 - r0) - (k1 - k0) * row_bytes
    minutes = (k1 - k0) / 60000
    print(f"soak: {stop:g} s simulated at 1 ms ({len(res.data) - 1} steps) in {wall:.0f} s "
          f"wall; diverged_at {res.diverged_at}")
    print(f"soak: RSS {r0 / 2**20:.1f} MiB after 1 min, {r1 / 2**20:.1f} MiB after "
          f"{k1 / 60000:.0f} min; the recorded rows account for "
          f"{(k1 - k0) * row_bytes / 2**20:.1f} MiB of it, the rest is {rest / 2**10:+.0f} KiB "
          f"over {minutes:.0f} simulated minutes ({rest / max(k1 - k0, 1):+.2f} bytes per step)")


def cycles(name: str, n: int = 500) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        ctx = Context(BUILD / f"{name}.fmu", Path(tmp), "soak", None)
        x = Instance(ctx, "soak")

        def cycle() -> None:
            instance_cycle(ctx, x)

        for _ in range(30):
            cycle()
        from tqdm import tqdm

        before, t0 = rss_bytes(), time.perf_counter()
        for _ in tqdm(range(n), desc=f"cycles {name}", disable=None, file=sys.stderr,
                      leave=False):
            cycle()
        per = (rss_bytes() - before) / n
        print(f"cycles: {name:<26s} {n} instantiate/free cycles, {per:7.0f} bytes per cycle, "
              f"{(time.perf_counter() - t0) / n * 1e3:.2f} ms per cycle")


if __name__ == "__main__":
    for model in ("RobustAdaptiveController", "AircraftShortPeriod", "PitchCommand"):
        cycles(model)
    soak_run()
