"""Soak of the campaign driver (``make soak``): prints figures, asserts nothing.

A campaign of N cases (default 10^5) of the default spec shortened to 1 s, on the native
engine with 2 workers, the tables rewritten every minute as in any campaign (what the driver
holds while it writes them is what could grow). The driver's resident set size is sampled
every 1000 cases: its growth per case after the first 10 %. Beside it, the same number of
trivial tasks (abs) through the same batch engine: what dask itself adds per task.

usage: soak_campaign.py [N]
"""

from __future__ import annotations

import dataclasses
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
NATIVE = ROOT / "build" / "native"


def main() -> None:
    from racfmu.battery.leak import rss_bytes
    from racfmu.campaign import read_spec, run_campaign

    n = int(sys.argv[1]) if len(sys.argv) > 1 else 100_000
    spec = dataclasses.replace(read_spec(ROOT / "models" / "gtm_m08_30kft" / "campaign.toml"),
                               samples=n, stop_time=1.0)
    samples: list[tuple[int, int]] = []

    def on_result(k: int, row: dict) -> None:
        if k % 1000 == 0:
            samples.append((k, rss_bytes()))

    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="racfmu_soak_campaign_") as tmp:
        res = run_campaign(spec, Path(tmp) / "c", ssp=NATIVE / "ClosedLoop.ssp",
                           loop=NATIVE / "racloop.so", workers=2, on_result=on_result)
        size = (Path(tmp) / "c" / "cases.jsonl").stat().st_size
    wall = time.perf_counter() - t0
    print(f"soak campaign: {n} cases x {spec.stop_time:g} s in {wall:.0f} s "
          f"({res.counts}); cases.jsonl {size / 2**20:.0f} MiB")
    first = samples[max(0, len(samples) // 10 - 1)]
    last = samples[-1]
    per = (last[1] - first[1]) / max(last[0] - first[0], 1)
    print(f"soak campaign: driver RSS {first[1] / 2**20:.0f} MiB at case {first[0]}, "
          f"{last[1] / 2**20:.0f} MiB at case {last[0]}, peak "
          f"{max(r for _, r in samples) / 2**20:.0f} MiB: {per:+.1f} bytes per case")
    for k, r in samples[:: max(1, len(samples) // 10)]:
        print(f"  case {k:7d}: {r / 2**20:6.1f} MiB")
    dask_alone(n)


def dask_alone(n: int) -> None:
    """n trivial tasks through run_batch on a fresh process's cluster: dask's own growth."""
    import subprocess

    code = ("import sys; from racfmu.cosim.batch import batch_client, run_batch\n"
            "from racfmu.battery.leak import rss_bytes\n"
            "def main():\n"
            "    n, got = int(sys.argv[1]), []\n"
            "    def done(r):\n"
            "        if len(got) == 0 or r % 1000 == 0: got.append(rss_bytes())\n"
            "    with batch_client(2, None) as c:\n"
            "        run_batch(c, abs, ((f'case-{i}', (-i,)) for i in range(n)), done)\n"
            "    a, b = got[len(got) // 10], got[-1]\n"
            "    print(f'{a / 2**20:.0f} {b / 2**20:.0f} {(b - a) / (0.9 * n):.0f}')\n"
            "if __name__ == '__main__':\n    main()\n")
    res = subprocess.run([sys.executable, "-c", code, str(n)], capture_output=True, text=True)
    if res.returncode != 0:
        print(f"soak campaign: dask alone not measured: {res.stderr.strip()[-300:]}")
        return
    a, b, per = res.stdout.split()
    print(f"soak campaign: dask alone ({n} tasks of abs through run_batch): driver RSS {a} MiB "
          f"at 10 %, {b} MiB at the end: {per} bytes per task")


if __name__ == "__main__":
    main()
