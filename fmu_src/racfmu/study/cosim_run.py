"""One co-simulation of an SSP to files: what ``racfmu simulate`` does.

The run (:func:`racfmu.cosim.run_ssp`, the fmpy master) goes to a CSV, a side file
``<out>.json`` with its status (ok or diverged, at which time), scenario, mode, step,
parameters and the FMUs' warnings, and optionally a PNG of r, theta and u.
"""

from __future__ import annotations

import json
import logging
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

from racfmu.errors import RacfmuError

logger = logging.getLogger(__name__)


class ProgressBar:
    """A tqdm bar on stderr for the master's ``progress(k, N)`` calls (only on a terminal,
    and not when ``enabled`` is False).
    """

    def __init__(self, label: str, enabled: bool) -> None:
        self.label, self.enabled = label, enabled
        self.bar: Any = None

    def __call__(self, k: int, n: int) -> None:
        """Step ``k`` of ``n`` done."""
        from tqdm import tqdm

        if self.bar is None:
            self.bar = tqdm(total=n, desc=self.label, unit="step", unit_scale=True,
                            disable=None if self.enabled else True, file=sys.stderr)
        self.bar.update(k - self.bar.n)
        if k >= n:
            self.close()

    def close(self) -> None:
        """End the bar (a run that diverged stops before N)."""
        if self.bar is not None:
            self.bar.close()


def simulate_to_files(ssp: Path, out: Path, plot: Path | None = None,
                      scenario: str | None = None, mode: str | None = None,
                      stop_time: float | None = None, step_size: float | None = None,
                      overrides: dict[str, dict[str, Any]] | None = None,
                      progress: bool = True,
                      say: Callable[[str], None] = logger.warning) -> list[str]:
    """Co-simulate ``ssp`` and write ``out`` (CSV), ``<out>.json`` and ``plot`` (PNG).

    The files' folders are checked before the run. A closed loop that diverges is a result:
    the CSV holds the run up to then, the side file says ``diverged``, and ``say`` tells
    the user (with the step limit, when the controller FMU warned of it); so does every
    warning of the FMUs, each once. Returns the lines for the user: the CSV's path.

    Raises
    ------
    RacfmuError
        A file given is a folder or lies in a missing folder; any error of the run.
    """
    from racfmu.cosim import run_ssp, write_csv
    from racfmu.study.metrics import step_above_h_max

    for what, f in (("--out", out), ("--plot", plot)):
        if f is None:
            continue
        if f.is_dir():  # checked before the run, not after it
            raise RacfmuError(f"{what}: {f} is a folder: expected a file name")
        if not f.parent.is_dir():
            raise RacfmuError(f"{what}: folder {f.parent} does not exist")
    label = f"{scenario or 'default'}/{mode or 'ssp'}"
    bar = ProgressBar(label, progress)
    try:
        res = run_ssp(ssp, scenario=scenario, mode=mode, stop_time=stop_time,
                      step_size=step_size, progress=bar, overrides=overrides or {})
    finally:
        bar.close()
    write_csv(out, res.data)
    logger.info("wrote %s (%d rows)", out, len(res.data))
    meta = {"status": "ok" if res.diverged_at is None else "diverged",
            "diverged_at": res.diverged_at, "scenario": res.scenario, "mode": res.mode,
            "step_size": res.step_size, "rows": len(res.data), "parameters": res.parameters,
            "warnings": list(res.warnings)}
    side = out.with_name(out.name + ".json")
    side.write_text(json.dumps(meta, indent=1) + "\n")
    for w in res.warnings:  # (each once: the FMUs' own words)
        say(f"warning: {w}")
    if res.diverged_at is not None:  # a result, said where the user looks (exit 0)
        above = step_above_h_max(res.warnings)
        say(f"the closed loop diverged at t = {res.diverged_at:.6g} s"
            + (f", with the step h = {res.step_size:g} s above the controller's h_max (its "
               "warning above)" if above else "")
            + f"; {out} holds the run up to then ({side.name}: status diverged)")
    if plot is not None:
        from racfmu.study.plots import plot_run

        plot_run(res.data, plot, title=f"{label}, h = {res.step_size:g} s")
    return [str(out)]
