"""build/ClosedLoop.fmu: the closed loop as one FMI 2.0 co-simulation FMU.

A container FMU made with :mod:`fmpy.container_fmu` (serial mode) from the three
FMUs and the connections of ssp/SystemStructure.ssd, so that
``fmpy simulate build/ClosedLoop.fmu --output-interval 0.001 --stop-time 120``
runs the paper's headline case from the command line. Its parameters default to
the SSP's default parameter set (robust MRAC, Lambda 0.8, rho 1).

Two details of fmpy 0.3.32's container, measured: its binary reserves value
reference 0 for time (so the container declares an ``independent`` variable
``time`` first), and it expects FMI 3 type names ("Float64") in the connection
records, which fmpy writes as FMI 2 "Real": connectors are passed as copies
typed "Float64" (only their type and value reference are read there).
"""

from __future__ import annotations

import tempfile
import uuid
import zipfile
from pathlib import Path
from typing import Any

from racfmu.errors import RacfmuError
from racfmu.ssp import SSPArchive

#: Container variables: name -> (causality, [(component, variable), ...]).
#: ``rho`` sets both adaptation gains.
EXPOSED: dict[str, tuple[str, list[tuple[str, str]]]] = {
    "r": ("output", [("command", "r")]),
    "alpha": ("output", [("plant", "alpha")]),
    "theta": ("output", [("plant", "theta")]),
    "q": ("output", [("plant", "q")]),
    "u": ("output", [("controller", "u")]),
    "u_bl": ("output", [("controller", "u_bl")]),
    "u_ad": ("output", [("controller", "u_ad")]),
    "u_rc": ("output", [("controller", "u_rc")]),
    "Lambda": ("parameter", [("plant", "Lambda")]),
    "d_scale": ("parameter", [("plant", "d_scale")]),
    "rho": ("parameter", [("controller", "rho_lambda"), ("controller", "rho_theta")]),
    "mode": ("parameter", [("controller", "mode")]),
    "crm_gain": ("parameter", [("controller", "crm_gain")]),
}


def build_container(build_dir: Path, ssp_path: Path | None = None,
                    fmu_dir: Path | None = None) -> Path:
    """Write ``build_dir/ClosedLoop.fmu`` from the FMUs (in ``fmu_dir``, default
    ``build_dir``) and the SSP in ``build_dir``.
    """
    import attrs
    from fmpy import read_model_description
    from fmpy.container_fmu.cli import create_container_fmu
    from fmpy.container_fmu.config import Component, Configuration, Connection
    from fmpy.model_description import (
        CoSimulation,
        DefaultExperiment,
        ModelDescription,
        ModelVariable,
        Unknown,
    )

    arch = SSPArchive(ssp_path or build_dir / "ClosedLoop.ssp")
    defaults = arch.parameters(None)  # the SSD's default parameter set
    comps: dict[str, Any] = {}
    for c in arch.ssd.components.values():
        fmu = (fmu_dir or build_dir) / Path(c.source).name
        comps[c.name] = Component(name=c.name, filename=fmu,
                                  modelDescription=read_model_description(str(fmu)))
    var_of = {n: {v.name: v for v in c.modelDescription.modelVariables} for n, c in comps.items()}
    ctrl_md = comps["controller"].modelDescription
    md = ModelDescription(
        fmiVersion="2.0", modelName="ClosedLoop", instantiationToken=f"{{{uuid.uuid4()}}}",
        description="racfmu closed loop: pitch command, robust adaptive controller, GTM plant",
        generationTool="racfmu (fmpy.container_fmu)", variableNamingConvention="structured",
        coSimulation=CoSimulation(modelIdentifier="container_fmu",
                                  fixedInternalStepSize=arch.ssd.step_size),
        defaultExperiment=DefaultExperiment(startTime=arch.ssd.start_time,
                                            stopTime=arch.ssd.stop_time,
                                            stepSize=arch.ssd.step_size),
    )
    md.unitDefinitions = list(ctrl_md.unitDefinitions)
    md.modelVariables.append(ModelVariable(name="time", type="Real", causality="independent",
                                           variability="continuous", description="time",
                                           unit="s"))
    mappings = {}
    for name, (causality, targets) in EXPOSED.items():
        first_c, first_v = targets[0]
        src = var_of[first_c][first_v]
        start = defaults.get(first_c, {}).get(first_v, src.start)
        output = causality == "output"  # computed at initialization, as inside (no start)
        v = ModelVariable(
            name=name, type=src.type, causality=causality,
            variability="fixed" if causality == "parameter" else "continuous",
            initial="calculated" if output else None,
            start=None if output else str(int(start) if src.type == "Integer"
                                           else float(start)),
            description=src.description, unit=src.unit, displayUnit=src.displayUnit,
        )
        md.modelVariables.append(v)
        mappings[v] = [(comps[c], var_of[c][t]) for c, t in targets]
    md.outputs = [Unknown(index=i + 1, variable=v) for i, v in enumerate(md.modelVariables)
                  if v.causality == "output"]
    md.initialUnknowns = list(md.outputs)

    def f64(v: Any) -> Any:
        return attrs.evolve(v, type="Float64") if v.type == "Real" else v

    connections = [
        Connection(startElement=comps[se], startConnectors=[f64(var_of[se][sc])],
                   endElement=comps[de], endConnectors=[f64(var_of[de][dc])])
        for se, sc, de, dc in arch.ssd.connections
    ]
    cfg = Configuration(parallelDoStep=False, modelDescription=md,
                        components=list(comps.values()), connections=connections,
                        variableMappings=mappings)
    dest = build_dir / "ClosedLoop.fmu"
    if dest.exists():
        dest.unlink()
    with tempfile.TemporaryDirectory(prefix="racfmu_container_") as tmp:
        try:
            create_container_fmu(cfg, Path(tmp), dest)
        except Exception as exc:  # noqa: BLE001 - fmpy raises plain exceptions
            raise RacfmuError(f"container FMU: fmpy.container_fmu failed ({exc})") from None
    keep_common_platforms(dest)
    return dest


def keep_common_platforms(container: Path) -> set[str]:
    """Drop the container's binaries for platforms not every inner FMU has.

    fmpy's container ships its runtime for linux64, win64 and darwin64; a container whose
    inner FMUs carry linux64 only would load on Windows and then fail on every inner FMU.
    Returns the platforms kept.
    """
    with zipfile.ZipFile(container) as z:
        names = z.namelist()
        inner = {n.split("/")[1] for n in names if n.startswith("resources/")
                 and n.count("/") > 2 and n.split("/")[2] == "binaries"}
        per_fmu = [{n.split("/")[3] for n in names if n.startswith(f"resources/{fmu}/binaries/")
                    and n.count("/") >= 4 and n.split("/")[3]} for fmu in sorted(inner)]
        common = set.intersection(*per_fmu) if per_fmu else set()
        drop = [n for n in names if n.startswith("binaries/") and n.count("/") >= 2
                and n.split("/")[1] and n.split("/")[1] not in common]
        if not drop:
            return common
        items = [(i, z.read(i.filename)) for i in z.infolist() if i.filename not in drop]
    with zipfile.ZipFile(container, "w", zipfile.ZIP_DEFLATED) as out:
        for info, data in items:
            out.writestr(info, data)
    return common
