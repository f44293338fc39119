"""Benchmark of ``make demo``'s two commands, cold and again with nothing changed: prints wall
times, asserts nothing.

Run with ``make bench`` (after ``make fmus``). Each run is the real command line in a fresh
folder whose ``build/`` holds the products (racfmu.products): the first run finds none (as
on a fresh clone after ``make fmus``), the second finds every one. The SSP is the checkout's
native build; the report goes to the folder.
"""

from __future__ import annotations

import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
SSP = ROOT / "build" / "native" / "ClosedLoop.ssp"
#: The goal of a second demo with nothing changed [s].
GOAL = 10.0


def demo(folder: Path) -> tuple[float, str]:
    """``racfmu design`` then ``racfmu reproduce`` (the demo's commands) in ``folder``: the
    wall time and what they said on stderr."""
    t0 = time.perf_counter()
    said = []
    for args in (["design"], ["reproduce", str(SSP), "--out", str(folder / "report"),
                              "--quiet"]):
        res = subprocess.run([sys.executable, "-m", "racfmu.cli", *args], cwd=folder,
                             capture_output=True, text=True, check=False)
        if res.returncode != 0:
            raise SystemExit(f"racfmu {args[0]} failed: {res.stderr.strip()[-500:]}")
        said += res.stderr.strip().splitlines()
    return time.perf_counter() - t0, "\n".join(said)


def main() -> None:
    if not SSP.is_file():
        raise SystemExit(f"{SSP}: not built (make fmus)")
    with tempfile.TemporaryDirectory(prefix="racfmu-bench-demo-") as tmp:
        folder = Path(tmp)
        (folder / "build").mkdir()
        cold, _ = demo(folder)
        warm, said = demo(folder)
    print("make demo's commands (racfmu design; racfmu reproduce), fresh products and again:")
    print(f"  first run (nothing kept)              {cold:7.1f} s")
    print(f"  second run (nothing changed)          {warm:7.1f} s   goal <= {GOAL:g} s: "
          f"{'met' if warm <= GOAL else 'NOT met'}")
    print("  what the second run said:")
    for line in said.splitlines():
        print(f"    {line}")


if __name__ == "__main__":
    main()
