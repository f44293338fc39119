"""Documentation made from the interface tables: each FMU's ``documentation/index.html`` and
the interface table of ``docs/fmus.md``.

``python -m racfmu.export.docs docs/fmus.md`` rewrites that page's table between its
``<!-- interface-table -->`` markers; a test fails when the page and the tables differ.
"""

from __future__ import annotations

import math
import sys
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import numpy as np

from racfmu.fmi.interface import Interface, Var
from racfmu.runtime import common
from racfmu.runtime.fmu_design import FmuDesign

#: What a bad value gets, whatever the variable (the FMU binary and the adapter).
STATUS_RULES = (
    ("a Real that is not finite, at fmi2SetReal", "fmi2Error, the value is not applied; the "
     "log names the variable and the value"),
    ("a value outside the declared range (min/max), at fmi2SetReal/fmi2SetInteger",
     "fmi2Error, the value is not applied; the log names the variable, the range and the value"),
    ("a parameter that fails its check, at fmi2ExitInitializationMode",
     "fmi2Error, naming the variable, what was expected and what was given; fmi2Reset "
     "makes the instance usable again"),
    ("an input that is not finite, at fmi2DoStep", "fmi2Error, the state unchanged: set a "
     "finite input and step again"),
    ("outputs that would not be finite, at fmi2GetReal", "fmi2Error, the outputs keep their "
     "last values"),
    ("fmi2DoStep at a time other than the last communication point, or h <= 0",
     "fmi2Error, the state unchanged"),
    ("a closed loop that diverges (plant state beyond 1e6)", "fmi2Discard with a warning "
     "'diverged at t = ...' and fmi2Terminated: a result, not an error"),
)

BEGIN, END = "<!-- interface-table -->", "<!-- /interface-table -->"


def _fmt(x: Any) -> str:
    if isinstance(x, bool):
        return "true" if x else "false"
    if isinstance(x, int):
        return str(x)
    if x >= common.NONE:  # (the largest double, as the FMUs declare "none")
        return f"none ({x!r})" if math.isfinite(x) else "inf"
    return f"{x:.6g}"


def _range(v: Var) -> str:
    if v.min is not None and v.max is not None:
        return f"[{_fmt(v.min)}, {_fmt(v.max)}]"
    if v.min is not None:
        return f">= {_fmt(v.min)}"
    if v.max is not None:
        return f"<= {_fmt(v.max)}"
    return ""


#: How each platform's binary is tested by ``make test`` (tests/test_platforms.py).
PLATFORM_TESTS = {
    "linux64": "run by fmpy, our two masters, a C host and valgrind",
    "x86_64-linux": "run by fmpy and the battery",
    "win64": "cross-compiled with mingw-w64; the closed loop run in a C host under wine64, "
             "bit-identical to linux64",
    "x86_64-windows": "cross-compiled with mingw-w64; checked to export only the FMI "
                      "functions and import only KERNEL32 and msvcrt",
    "aarch64-linux": "cross-compiled with gcc-aarch64-linux-gnu; the closed loop run in a C "
                     "host under qemu-aarch64, bit-identical to x86_64-linux",
}


#: The modes of the controller's ``mode`` parameter, in the order of ``h_max[1..5]``.
MODE_NAMES = ("baseline", "mrac", "robust", "crm", "l1")


def html(iface: Interface, design: FmuDesign | None = None,
         platforms: dict[str, str] | None = None, family: str = "python",
         version: int = 2) -> str:
    """The FMU's ``documentation/index.html`` (template ``fmu.html.j2``): what it computes,
    every variable (value reference, causality, type, unit, start, range, checks), the
    status each bad input gets, with ``design`` the controller's design and step limits,
    and with ``platforms`` (folder under ``binaries/`` -> how it was tested) the platforms
    the FMU carries. It links :data:`racfmu.templates.STYLESHEET`, which
    :func:`documentation` puts beside it.
    """
    from racfmu.templates import render

    iface = iface.for_family(family)
    rows = []
    for vr, v in enumerate(iface.variables):
        check = "; ".join(c for c in (_range(v), v.check) if c)
        deps = ("" if v.depends is None else
                "depends on " + (", ".join(v.depends) if v.depends else "no input"))
        text = v.description + ("; " + deps if deps else "") + (
            f" (start: the {v.origin})" if v.origin else "")
        rows.append([str(vr), {"code": v.name}, v.causality, v.type, v.unit, _fmt(v.start),
                     check, text])
    h_max = [] if design is None else [
        [m, f"{h * 1e3:.3g}", "none" if d == math.inf else f"{d * 1e3:.3g}"]
        for m, h, d in zip(MODE_NAMES, design.h_max, design.delay_margin, strict=True)]
    return render("fmu.html.j2", model=iface.model, description=iface.description,
                  version=version, equations=iface.equations, notes=iface.notes,
                  kind="racfmu (pythonfmu)" if family == "python" else "racfmu (native C)",
                  design=design, h_max=h_max,
                  h_max_source="" if design is None else design.h_max_source,
                  variables=rows, status_rules=[list(r) for r in STATUS_RULES],
                  platforms=[[{"code": k}, v] for k, v in (platforms or {}).items()])


def documentation(iface: Interface, design: FmuDesign | None = None,
                  platforms: dict[str, str] | None = None, family: str = "python",
                  version: int = 2) -> dict[str, str]:
    """The files of an FMU's ``documentation/`` folder: index.html (:func:`html`) and the
    stylesheet it links.
    """
    from racfmu.templates import STYLESHEET, stylesheet

    return {"documentation/index.html": html(iface, design, platforms, family, version),
            f"documentation/{STYLESHEET}": stylesheet()}


def _groups(variables: Iterable[Var]) -> list[list[Var]]:
    """Consecutive variables with the same base name (an FMI structured array) together."""
    out: list[list[Var]] = []
    for v in variables:
        if out and out[-1][0].base == v.base and "[" in v.name:
            out[-1].append(v)
        else:
            out.append([v])
    return out


def _group_name(g: list[Var]) -> str:
    if len(g) == 1:
        return g[0].name
    idx = [v.name[len(v.base) + 1 :].partition("]")[0].split(",") for v in g]
    dims = [max(int(i[k]) for i in idx) for k in range(len(idx[0]))]
    tail = g[0].name.partition("]")[2]  # ``)`` of ``der(x[1])``
    return f"{g[0].base}[" + ",".join(f"1..{d}" for d in dims) + "]" + tail


def markdown(ifaces: Iterable[Interface]) -> str:
    """The interface table of docs/fmus.md: one row per variable or structured array."""
    lines = ["| FMU | variable | causality | unit | start | range, checks | meaning |",
             "|---|---|---|---|---|---|---|"]
    for iface in ifaces:
        for g in _groups(iface.variables):
            v = g[0]
            units = sorted({x.unit for x in g})
            unit = units[0] if len(units) == 1 else "per entry"
            if v.causality == "local":
                start = "calculated"
            elif v.origin:
                start = f"the {v.origin}'s"
            elif len({x.start for x in g}) == 1:
                start = _fmt(v.start)
            else:
                start = ", ".join(_fmt(x.start) for x in g)
            check = "; ".join(c for c in (_range(v), v.check) if c)
            meaning = v.description
            if v.family:  # (the Model Exchange states: one line says what each entry is)
                meaning = "; ".join(x.description for x in g) + f" ({v.family} FMUs only)"
            lines.append(f"| `{iface.model}` | `{_group_name(g)}` | {v.causality} | {unit} | "
                         f"{start} | {check} | {meaning} |")
    return "\n".join(lines)


def replace_block(text: str, table: str) -> str:
    """``text`` with the part between the interface-table markers replaced by ``table``.

    Raises
    ------
    ValueError
        The markers are missing.
    """
    a, b = text.find(BEGIN), text.find(END)
    if a < 0 or b < a:
        raise ValueError(f"expected the markers {BEGIN} and {END}, got none")
    return text[: a + len(BEGIN)] + "\n" + table + "\n" + text[b:]


def interface_table() -> str:
    """The table for the shipped model and the paper's gains (design-dependent start values
    are not printed: they show as "the design's").
    """
    from racfmu.fmi import interface
    from racfmu.model import load_model

    m = load_model()
    n = len(m.plant.states) + 1
    stand_in = FmuDesign(
        model_dir=m.path, Ap=m.plant.Ap, Bp=m.plant.Bp, Cp=m.plant.Cp, Kx=m.design.Kx_paper,
        Kx_source="paper", Krc=m.design.Krc_paper, Krc_source="paper", P=np.eye(n),
        P_source="stand-in", q_P=1.0, regressor=tuple(tuple(b) for b in m.plant.regressor),
        regressor_source="paper", h_max=(1.0,) * len(MODE_NAMES), h_max_source="stand-in",
        delay_margin=(math.inf,) * len(MODE_NAMES), l1_omega=10.0, l1_As=-np.eye(n),
        rta_P_s=np.eye(n), rta_c_max=1.0, rta_V_trip=0.5, rta_V_back=0.25)
    return markdown(interface.of_model(name, m, stand_in) for name in
                    ("RobustAdaptiveController", "AircraftShortPeriod", "PitchCommand"))


def main(argv: list[str] | None = None) -> int:
    """Rewrite the interface table of the page given as the only argument (docs/fmus.md)."""
    args = sys.argv[1:] if argv is None else argv
    if len(args) != 1:
        raise SystemExit("usage: python -m racfmu.export.docs docs/fmus.md")
    path = Path(args[0])
    path.write_text(replace_block(path.read_text(), interface_table()))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
