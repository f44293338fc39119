"""The native plant through both of its interfaces: Model Exchange integrated by fmpy's CVode
against co-simulation (our RK4), under the shipped input (``inputs/plant_in.csv``), for the
report and docs/fmus.md.

The input is held over each of its samples in both: fmpy's input interpolates linearly, so
the samples are given as steps (each switch time twice, an input event); the co-simulation
plant holds u over a communication step by construction. What the comparison shows is then
CVode's error at its tolerance (:data:`RTOL`), against RK4's below 1e-11.
"""

from __future__ import annotations

import math
import tempfile
import zipfile
from pathlib import Path
from typing import Any

import numpy as np

#: CVode's relative tolerance (its absolute one: rtol times the states' nominal, 1).
RTOL = 1e-8
#: The states compared.
STATES = ("alpha", "theta", "q")


def held_input(csv: Path) -> np.ndarray:
    """The input CSV as steps for an interpolating master: each switch time repeated, the
    value before it then the value after it.
    """
    data = np.genfromtxt(csv, delimiter=",", names=True)
    t, u = data["time"], data["u"]
    return np.array(list(zip(np.repeat(t, 2)[1:], np.repeat(u, 2)[:-1], strict=True)),
                    dtype=[("time", float), ("u", float)])


def compare(plant_fmu: Path, csv: Path, rtol: float = RTOL) -> dict[str, Any]:
    """The states alpha, theta, q at the input's samples: Model Exchange (fmpy's CVode at
    ``rtol``) and co-simulation (the FMU's RK4, one communication step per sample).

    Returns
    -------
    dict
        ``time``, ``me`` and ``cs`` (lists of rows), ``rtol``, ``max_difference`` (per
        state), ``t_end``.
    """
    import fmpy

    data = np.genfromtxt(csv, delimiter=",", names=True)
    t = data["time"]
    dt = float(t[1] - t[0])
    stop = float(t[-1])
    out_names = [f"x[{i + 1}]" for i in range(len(STATES))]
    me = fmpy.simulate_fmu(str(plant_fmu), fmi_type="ModelExchange", solver="CVode",
                           input=held_input(csv), stop_time=stop, output_interval=dt,
                           relative_tolerance=rtol, output=out_names)
    times, first = np.unique(me["time"], return_index=True)
    keep = first[np.isin(np.round(times, 9), np.round(t, 9))]
    x_me = np.c_[tuple(me[n] for n in out_names)][keep]
    cs = fmpy.simulate_fmu(str(plant_fmu), fmi_type="CoSimulation", input=data,
                           stop_time=stop, output_interval=dt, output=list(STATES))
    x_cs = np.c_[tuple(cs[n] for n in STATES)]
    if x_me.shape != x_cs.shape:
        raise ValueError(f"Model Exchange gave {x_me.shape[0]} samples, co-simulation "
                         f"{x_cs.shape[0]}")
    diff = np.abs(x_me - x_cs).max(axis=0)
    return {"time": t.tolist(), "me": x_me.tolist(), "cs": x_cs.tolist(), "rtol": rtol,
            "max_difference": dict(zip(STATES, diff.tolist(), strict=True)), "t_end": stop}


def from_ssp(ssp: Path, csv: Path) -> dict[str, Any]:
    """:func:`compare` on the plant FMU of a native SSP (its FMI 2.0 AircraftShortPeriod)."""
    from racfmu.ssp import SSPArchive

    arch = SSPArchive(ssp)
    plant = arch.ssd.components["plant"]
    with tempfile.TemporaryDirectory(prefix="racfmu_me_") as tmp:
        fmu = Path(tmp) / Path(plant.source).name
        fmu.write_bytes(arch.files[plant.source])
        with zipfile.ZipFile(fmu) as z:
            if "<ModelExchange" not in z.read("modelDescription.xml").decode():
                raise ValueError(f"{ssp}: its plant {fmu.name} has no Model Exchange "
                                 "interface")
        return compare(fmu, csv)


def checked(value: Any) -> dict[str, Any]:
    """A kept comparison read back: its keys and shapes checked (ValueError naming what is
    wrong).
    """
    if not isinstance(value, dict):
        raise ValueError("expected a dict")
    for key in ("time", "me", "cs", "rtol", "max_difference", "t_end"):
        if key not in value:
            raise ValueError(f"{key}: missing")
    n = len(value["time"])
    for key in ("me", "cs"):
        arr = np.asarray(value[key], dtype=float)
        if arr.shape != (n, len(STATES)) or not np.isfinite(arr).all():
            raise ValueError(f"{key}: expected {n} finite rows of {len(STATES)}")
    return value


def figure(value: dict[str, Any], path: Path) -> Path:
    """The states by both interfaces (degrees) and their difference (log scale)."""
    from racfmu.study.plots import subplots

    deg = 180.0 / math.pi
    t = np.asarray(value["time"])
    me, cs = np.asarray(value["me"]), np.asarray(value["cs"])
    fig, (ax1, ax2) = subplots(2, 1, sharex=True, figsize=(9, 6))
    for i, name in enumerate(STATES):
        unit = "deg/s" if name == "q" else "deg"
        ax1.plot(t, cs[:, i] * deg, lw=1.6, label=f"{name} [{unit}], co-simulation (RK4)")
        ax1.plot(t, me[:, i] * deg, "k--", lw=0.8,
                 label="Model Exchange (CVode)" if i == 0 else None)
        ax2.semilogy(t, np.maximum(np.abs(me[:, i] - cs[:, i]) * deg, 1e-16), lw=0.8,
                     label=name)
    ax1.set_ylabel("state")
    ax1.legend(loc="upper right", fontsize=8)
    ax1.set_title(f"the native plant: Model Exchange (fmpy CVode, rtol {value['rtol']:g}) "
                  "and co-simulation, the shipped input")
    ax2.set_ylabel("|ME - CS| [deg, deg/s]")
    ax2.set_xlabel("time [s]")
    ax2.legend(loc="lower right", fontsize=8)
    for ax in (ax1, ax2):
        ax.grid(True, alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    return path


def main(argv: list[str] | None = None) -> int:
    """``python -m racfmu.study.plant_interfaces PLANT.fmu INPUT.csv OUT.png``: the figure of
    docs/fmus.md.
    """
    import sys

    args = sys.argv[1:] if argv is None else argv
    if len(args) != 3:
        raise SystemExit("usage: python -m racfmu.study.plant_interfaces PLANT.fmu INPUT.csv "
                         "OUT.png")
    figure(compare(Path(args[0]), Path(args[1])), Path(args[2]))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
