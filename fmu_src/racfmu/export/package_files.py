"""What a tool user expects inside an FMU besides its binaries: a picture and the licenses.

- ``model.png`` (FMI 2.0, at the archive's root) and ``terminalsAndIcons/icon.png`` (FMI
  3.0): the block as a tool draws it, the model's name with its inputs on the left and its
  outputs on the right (the interface table's, in value-reference order), made with
  matplotlib at build time;
- ``documentation/licenses/``: racfmu's license (MIT) and the licenses of what else the FMU
  carries: the FMI standard's headers in a native FMU's ``sources/`` (2-clause BSD) and
  pythonfmu's binary in a Python FMU (MIT).
"""

from __future__ import annotations

import io
from pathlib import Path

from racfmu.fmi.interface import Interface
from racfmu.model import data_dir

#: The repository's LICENSE (a checkout), else the package's.
_LICENSE = Path(__file__).resolve().parents[3] / "LICENSE"

RACFMU_LICENSE_NOTE = "racfmu (the model code, the adapters, the shim): MIT, LICENSE.txt"

FMI_HEADERS_LICENSE = """The FMI 2.0 and FMI 3.0 header files in sources/ (fmi2*.h, fmi3*.h) are
Copyright (C) 2008-2011 MODELISAR consortium, 2012-2024 Modelica Association Project "FMI".
All rights reserved. They are provided under the 2-clause BSD license:

Redistribution and use in source and binary forms, with or without modification, are
permitted provided that the following conditions are met:
1. Redistributions of source code must retain the above copyright notice, this list of
   conditions and the following disclaimer.
2. Redistributions in binary form must reproduce the above copyright notice, this list of
   conditions and the following disclaimer in the documentation and/or other materials
   provided with the distribution.

THIS SOFTWARE IS PROVIDED BY THE COPYRIGHT HOLDERS AND CONTRIBUTORS "AS IS" AND ANY EXPRESS
OR IMPLIED WARRANTIES ARE DISCLAIMED. (the full text: https://fmi-standard.org)
"""

PYTHONFMU_LICENSE = """binaries/linux64/<Model>_pythonfmu.so and the Python entry point in
resources/ come from pythonfmu 0.7.0 (https://github.com/NTNU-IHB/PythonFMU), MIT license,
Copyright (c) 2020 NTNU Aalesund. racfmu patches its exit hook (racfmu.export.elfpatch) and
puts its own shim in front of it.
"""


def racfmu_license() -> str:
    """Racfmu's MIT license text (the repository's LICENSE)."""
    for candidate in (_LICENSE, data_dir("models").parent / "LICENSE"):
        if candidate.is_file():
            return candidate.read_text()
    return "MIT License: see https://opensource.org/license/mit (the LICENSE of racfmu)\n"


def licenses(family: str) -> dict[str, str]:
    """``documentation/licenses/<file>`` -> text for an FMU of ``family`` (python, native)."""
    out = {"LICENSE.txt": racfmu_license()}
    if family == "native":
        out["fmi-headers.txt"] = FMI_HEADERS_LICENSE
    else:
        out["pythonfmu.txt"] = PYTHONFMU_LICENSE
    out["README.txt"] = "\n".join([RACFMU_LICENSE_NOTE, *(
        f"{name}: {text.splitlines()[0]}" for name, text in out.items()
        if name != "LICENSE.txt")]) + "\n"
    return out


def block_png(iface: Interface) -> bytes:
    """The FMU as a block: its name, the inputs' names on the left, the outputs' on the right
    (structured arrays as ``name[1..n]``), 200 px wide or more, PNG bytes.
    """
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib.figure import Figure

    def ports(kind: str) -> list[str]:
        names: list[str] = []
        for v in iface.of(kind):
            if "[" in v.name:
                n = sum(1 for w in iface.of(kind) if w.base == v.base)
                label = f"{v.base}[1..{n}]"
                if label not in names:
                    names.append(label)
            else:
                names.append(v.name)
        return names

    ins, outs = ports("input"), ports("output")
    rows = max(len(ins), len(outs), 1)
    fig = Figure(figsize=(2.4, 0.6 + 0.22 * rows), dpi=100)
    ax = fig.add_axes((0, 0, 1, 1))
    ax.set_xlim(0, 1)
    ax.set_ylim(0, rows + 2)
    ax.axis("off")
    ax.add_patch(matplotlib.patches.FancyBboxPatch(
        (0.12, 0.3), 0.76, rows + 1.4, boxstyle="round,pad=0.02", facecolor="#e8eef8",
        edgecolor="#2a4d8f", linewidth=1.5))
    ax.text(0.5, rows + 1.15, iface.model, ha="center", va="center", fontsize=7,
            fontweight="bold", color="#1b2f57")
    for i, name in enumerate(ins):
        y = rows - i
        ax.plot([0.02, 0.12], [y, y], color="#2a4d8f", linewidth=1)
        ax.text(0.15, y, name, ha="left", va="center", fontsize=6)
    for i, name in enumerate(outs):
        y = rows - i
        ax.plot([0.88, 0.98], [y, y], color="#2a4d8f", linewidth=1)
        ax.text(0.85, y, name, ha="right", va="center", fontsize=6)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", metadata={"Software": None})
    return buf.getvalue()
