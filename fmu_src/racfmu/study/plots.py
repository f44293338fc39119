"""Figures with matplotlib's object API (no pyplot: no backend is switched, no global figure
state, safe in a host application); never imported by the FMU runtime.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np


def subplots(nrows: int, ncols: int, **kwargs: Any) -> tuple[Any, Any]:
    """A matplotlib Figure and its axes, like pyplot.subplots but without pyplot (the figure
    is saved with its own savefig and freed with its last reference).
    """
    from matplotlib.figure import Figure

    figsize = kwargs.pop("figsize", None)
    fig = Figure(figsize=figsize)
    return fig, fig.subplots(nrows, ncols, **kwargs)


def plot_run(data: np.ndarray, path: Path, title: str = "") -> None:
    """Plot r and theta, and u, in degrees, from a co-simulation result."""
    deg = 180.0 / math.pi
    t = data["time"]
    fig, (ax1, ax2) = subplots(2, 1, sharex=True, figsize=(9, 6))
    ax1.plot(t, data["command.r"] * deg, "k--", label="r")
    ax1.plot(t, data["plant.theta"] * deg, label="theta")
    ax1.set_ylabel("pitch angle [deg]")
    ax1.legend(loc="upper right")
    ax1.set_title(title)
    ax2.plot(t, data["controller.u"] * deg, lw=0.8)
    ax2.set_ylabel("elevator u [deg]")
    ax2.set_xlabel("time [s]")
    for ax in (ax1, ax2):
        ax.grid(True, alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
