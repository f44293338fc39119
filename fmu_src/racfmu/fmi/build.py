"""Build the three FMUs, ClosedLoop.ssp and ClosedLoop.fmu (``make fmus``), and their native
twins (:mod:`racfmu.fmi.native`: ``native/fmi2``, ``native/fmi3``, ``native/ClosedLoop.ssp``).

Steps per FMU: copy the slave script with the package digest filled in,
let pythonfmu 0.7.0 package it with ``racfmu/`` and the model data
(``resources/model/``), then complete its modelDescription.xml with what
pythonfmu cannot write: unit definitions (rad, rad/s with deg, deg/s display
units), the unit of every Real, and the output dependencies of ModelStructure
(direct feedthrough of the controller), and drop pythonfmu 0.7.0's exit-time
double release from the linux64 binary (:mod:`racfmu.fmi.elfpatch`), move that binary
aside as ``<Model>_pythonfmu.so`` and put our own in its place (:mod:`racfmu.fmi.shim`:
FMI call checks, error statuses, libpython for non-Python hosts). Finally zip
ssp/ with the FMUs into ClosedLoop.ssp.
"""

from __future__ import annotations

import json
import logging
import math
import shutil
import sys
import tempfile
import zipfile
from pathlib import Path
from typing import Any
from xml.etree import ElementTree as ET

from racfmu.errors import RacfmuError
from racfmu.fmi import docs, interface
from racfmu.fmi.elfpatch import drop_exit_hook
from racfmu.fmi.interface import Interface, unit_dims
from racfmu.fmi.shim import compile_shim
from racfmu.fmi.slave import (
    DESIGN_FILE,
    PACKAGE_DIR,
    RUNTIME_MODULES,
    package_digest,
)
from racfmu.model import DEFAULT_MODEL_DIR, data_dir, load_model
from racfmu.ssp import default_experiment

logger = logging.getLogger(__name__)

#: The slave scripts (pythonfmu's entry points), one per FMU.
SLAVES = Path(__file__).resolve().parent / "slaves"
SSP_SRC = data_dir("ssp")
MODEL_SRC = DEFAULT_MODEL_DIR
#: Where racfmu build writes without --out-dir: build/ of the current folder.
DEFAULT_OUT = Path("build")

FMU_NAMES = ("RobustAdaptiveController", "AircraftShortPeriod", "PitchCommand")

DISPLAY_UNITS = {"rad": ("deg", 180.0 / math.pi), "rad/s": ("deg/s", 180.0 / math.pi)}


def unit_definitions(units: set[str]) -> ET.Element:
    root = ET.Element("UnitDefinitions")
    for name in sorted(units):
        u = ET.SubElement(root, "Unit", name=name)
        rad, s = unit_dims(name)
        base = {}
        if rad:
            base["rad"] = str(rad)
        if s:
            base["s"] = str(s)
        ET.SubElement(u, "BaseUnit", base)
        if name in DISPLAY_UNITS:
            disp, factor = DISPLAY_UNITS[name]
            ET.SubElement(u, "DisplayUnit", name=disp, factor=repr(factor))
    return root


def xml_double(x: float) -> str:
    """``x`` as an xs:double: the shortest exact repr, or INF / -INF."""
    x = float(x)
    if math.isinf(x):
        return "INF" if x > 0 else "-INF"
    return repr(x)


def complete_model_description(
    xml_text: bytes, units: dict[str, str], dependencies: dict[str, list[str]],
    bounds: dict[str, tuple[float | None, float | None]] | None = None,
    starts: dict[str, float] | None = None,
    experiment: tuple[float, float, float] | None = None,
) -> bytes:
    """Add UnitDefinitions, Real units, min/max and output dependencies to a modelDescription,
    and write each Real start value as its shortest exact repr (pythonfmu 0.7.0 writes 16
    significant digits, which is not always the same double: a design's P would be off by
    one ulp)."""
    root = ET.fromstring(xml_text)
    variables = root.find("ModelVariables")
    index = {}
    for i, sv in enumerate(variables.findall("ScalarVariable")):
        index[sv.get("name")] = i + 1
        real = sv.find("Real")
        if real is not None:
            name = sv.get("name")
            if name not in units:
                raise RacfmuError(f"variable {name} has no declared unit")
            real.set("unit", units[name])
            if starts and name in starts and real.get("start") is not None:
                real.set("start", xml_double(starts[name]))
            if units[name] in DISPLAY_UNITS:
                real.set("displayUnit", DISPLAY_UNITS[units[name]][0])
        kind = next(iter(sv))
        lim = (bounds or {}).get(sv.get("name"), (None, None))
        for key, v in zip(("min", "max"), lim, strict=True):
            if v is not None:
                kind.set(key, str(int(v)) if kind.tag == "Integer" else xml_double(v))
    pos = list(root).index(root.find("CoSimulation")) + 1
    root.insert(pos, unit_definitions(set(units.values())))
    if experiment is not None:  # (start, stop, step) of the SSD: the one default run
        for old in root.findall("DefaultExperiment"):
            root.remove(old)
        start, stop, step = experiment
        root.insert(list(root).index(variables), ET.Element("DefaultExperiment", {
            "startTime": repr(start), "stopTime": repr(stop), "stepSize": repr(step)}))
    outputs = root.find("ModelStructure/Outputs")
    if outputs is not None:
        for unk in outputs.findall("Unknown"):
            sv = variables.findall("ScalarVariable")[int(unk.get("index")) - 1]
            deps = dependencies.get(sv.get("name"))
            if deps is not None:
                unk.set("dependencies", " ".join(str(index[d]) for d in deps))
                if deps:
                    unk.set("dependenciesKind", " ".join("dependent" for _ in deps))
    ET.indent(root)
    return b'<?xml version="1.0" encoding="UTF-8"?>\n' + ET.tostring(root, encoding="utf-8")


def stable_identity(md: bytes, digest: str) -> bytes:
    """The modelDescription with a guid made from what the FMU is (the description without
    guid and date, and the package digest) and without generationDateAndTime.

    pythonfmu 0.7.0 writes a time-based guid and the build's date, so two builds of the same
    sources were two FMUs; now a rebuild that changes nothing keeps the FMU's identity (which
    a campaign's resume and the reproduction's reuse of results compare), and any change of
    interface, start value, design or code gives a new guid.
    """
    import hashlib
    import uuid

    root = ET.fromstring(md)
    root.attrib.pop("generationDateAndTime", None)
    root.set("guid", "")
    body = ET.tostring(root, encoding="utf-8")
    seed = hashlib.sha256(body + digest.encode()).hexdigest()
    root.set("guid", str(uuid.uuid5(uuid.NAMESPACE_URL, "racfmu-python:" + seed)))
    return b'<?xml version="1.0" encoding="UTF-8"?>\n' + ET.tostring(root, encoding="utf-8")


#: What ``resources/<Model>.py`` holds in a built FMU. pythonfmu 0.7.0 compiles and runs
#: that file again at every instantiation (its ``findClass``), leaking a reference to every
#: class of the file's MRO and, per function it defines, one to the module: about 25 KB
#: per instantiate/free cycle with the whole adapter in it. With the adapter in a module
#: of its own (imported once) only this stub runs again.
ENTRY_STUB = '''"""pythonfmu entry point of {name}, written by racfmu build.

The adapter is {module}.py beside this file (imported once per process).
"""
from {module} import {name}  # noqa: F401

PACKAGE_DIGEST = "{digest}"
# pythonfmu 0.7.0 drops a reference to this module's dict it never took, once per
# instantiation, before the slave can give it back: these keep the dict alive meanwhile
_KEEP_ALIVE = [globals()] * 64
'''


def adapter_module(name: str) -> str:
    """Module name of an FMU's adapter inside the FMU (unique per FMU in one process)."""
    return f"racfmu_adapter_{name}"


def _table_metadata(iface: Interface) -> tuple[dict, dict, dict, dict]:
    """Units, output dependencies, min/max and the exact Real start values of an interface
    table (what pythonfmu 0.7.0 cannot write)."""
    reals = [v for v in iface.variables if v.type == "Real"]
    units = {v.name: v.unit for v in reals}
    deps = {v.name: list(v.depends) for v in iface.of("output") if v.depends is not None}
    bounds = {v.name: (v.min, v.max) for v in iface.variables
              if v.min is not None or v.max is not None}
    starts = {v.name: float(v.start) for v in reals}
    return units, deps, bounds, starts


def check_against_table(xml_text: bytes, iface: Interface) -> None:
    """The modelDescription pythonfmu wrote has exactly the table's variables, in order.

    Raises
    ------
    RacfmuError
        A variable missing, extra, out of order or with another causality, variability or
        type (the adapter did not register its table).
    """
    root = ET.fromstring(xml_text)
    got = [(sv.get("name"), sv.get("causality"), sv.get("variability"), next(iter(sv)).tag)
           for sv in root.find("ModelVariables").findall("ScalarVariable")]
    want = [(v.name, v.causality, v.variability, v.type) for v in iface.variables]
    if got != want:
        bad = next((i for i, (g, w) in enumerate(zip(got, want, strict=False)) if g != w),
                   min(len(got), len(want)))
        raise RacfmuError(
            f"{iface.model}: modelDescription variable {bad + 1}: expected "
            f"{want[bad] if bad < len(want) else 'none'} (the interface table), got "
            f"{got[bad] if bad < len(got) else 'none'}")


#: Keys of a design's ``fmu`` block (:func:`racfmu.design.fmu_parameters`).
DESIGN_KEYS = ("model_dir", "Ap", "Bp", "Cp", "Kx", "Kx_source", "Krc", "Krc_source", "P",
               "P_source", "q_P", "regressor", "regressor_source")


def read_design(source: Path | dict[str, Any]) -> dict[str, Any]:
    """The ``fmu`` block of a design (``racfmu design --json`` output, a file or a dict),
    checked the way the controller FMU checks its parameters.

    Raises
    ------
    RacfmuError
        Not JSON, no ``fmu`` block or a key missing, the model folder missing, or a value
        the controller would refuse (shape, non-finite, A_m not Hurwitz, P not symmetric
        positive definite): the message names the key, what was expected and what was given.
    """
    from racfmu.runtime import core

    where = "design"
    if not isinstance(source, dict):
        where = str(source)
        try:
            source = json.loads(Path(source).read_text())
        except OSError as exc:
            raise RacfmuError(f"{where}: cannot read ({exc.strerror})") from None
        except json.JSONDecodeError as exc:
            raise RacfmuError(f"{where}: not JSON ({exc})") from None
    fmu = source.get("fmu") if isinstance(source, dict) else None
    if not isinstance(fmu, dict):
        raise RacfmuError(f"{where}: expected the output of 'racfmu design --json' "
                          "(an object with an 'fmu' block), got none")
    missing = [k for k in DESIGN_KEYS if k not in fmu]
    if missing:
        raise RacfmuError(f"{where}: fmu block: expected keys {', '.join(missing)}, "
                          "got none (made by an older racfmu? run racfmu design again)")
    if not (Path(fmu["model_dir"]) / "plant.toml").is_file():
        raise RacfmuError(f"{where}: fmu.model_dir: expected a model folder with plant.toml, "
                          f"got {fmu['model_dir']}")
    try:
        core.make_controller(Ap=fmu["Ap"], Bp=fmu["Bp"], Cp=fmu["Cp"], Kx=fmu["Kx"],
                             Krc=fmu["Krc"], P=fmu["P"], rho_lambda=1.0, rho_theta=1.0,
                             regressor=tuple(tuple(b) for b in fmu["regressor"]))
    except (RacfmuError, TypeError, ValueError) as exc:
        raise RacfmuError(f"{where}: fmu.{exc}") from None
    return {k: fmu[k] for k in DESIGN_KEYS}


def default_design() -> dict[str, Any]:
    """``racfmu design`` of the shipped model: what ``racfmu build`` uses without --design."""
    from racfmu.design import run_design
    from racfmu.model import load_model

    return run_design(load_model(DEFAULT_MODEL_DIR)).to_dict()


def build_fmu(name: str, out_dir: Path, design: dict[str, Any]) -> Path:
    """Build ``out_dir/<name>.fmu`` from ``racfmu/fmi/slaves/<name>.py``, with the model
    folder of ``design`` (a checked ``fmu`` block, :func:`read_design`) and, in the
    controller, the design itself as ``resources/design.json``."""
    from pythonfmu.builder import FmuBuilder

    digest = package_digest()
    with tempfile.TemporaryDirectory(prefix=f"racfmu_{name}_") as tmp:
        tmp_dir = Path(tmp)
        script = tmp_dir / f"{name}.py"
        text = (SLAVES / f"{name}.py").read_text()
        if "@@PACKAGE_DIGEST@@" not in text:
            raise RacfmuError(f"{name}.py: PACKAGE_DIGEST placeholder missing")
        script.write_text(text.replace("@@PACKAGE_DIGEST@@", digest))
        pkg = tmp_dir / "racfmu"
        for rel in RUNTIME_MODULES:  # the runtime only: no design, study or build code
            (pkg / rel).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(PACKAGE_DIR / rel, pkg / rel)
        model = tmp_dir / "model"
        shutil.copytree(Path(design["model_dir"]), model)
        files = [pkg, model]
        if name == "RobustAdaptiveController":
            files.append(tmp_dir / DESIGN_FILE)
            files[-1].write_text(json.dumps(design, indent=1))
        iface = interface.of_model(name, load_model(Path(design["model_dir"])), design)
        units, deps, bounds, starts = _table_metadata(iface)
        before = list(sys.path)
        try:
            fmu = FmuBuilder.build_FMU(
                script, dest=tmp_dir / "out", project_files=files,
                canGetAndSetFMUstate=True, canSerializeFMUstate=True,
            )
        finally:  # pythonfmu's builder leaves the script's folder on sys.path
            sys.path[:] = [e for e in sys.path if e in before]
        out_dir.mkdir(parents=True, exist_ok=True)
        dest = out_dir / f"{name}.fmu"
        with zipfile.ZipFile(fmu) as zin, zipfile.ZipFile(dest, "w", zipfile.ZIP_DEFLATED) as zout:
            check_against_table(zin.read("modelDescription.xml"), iface)
            md = stable_identity(complete_model_description(
                zin.read("modelDescription.xml"), units, deps, bounds, starts,
                default_experiment(SSP_SRC / "SystemStructure.ssd")), digest)
            for item in zin.infolist():
                data = zin.read(item.filename)
                if item.filename == "modelDescription.xml":
                    data = md
                elif item.filename == f"binaries/linux64/{name}.so":
                    # pythonfmu's binary moves aside; ours (racfmu.fmi.shim) takes its name
                    zout.writestr(f"binaries/linux64/{name}_pythonfmu.so", drop_exit_hook(data))
                    info = zipfile.ZipInfo(item.filename, date_time=item.date_time)
                    info.external_attr = item.external_attr
                    info.compress_type = zipfile.ZIP_DEFLATED
                    zout.writestr(info, compile_shim(md))
                    continue
                elif item.filename == f"resources/{name}.py":
                    # the adapter moves to its own module; pythonfmu executes only the stub
                    # at each instantiation (see ENTRY_STUB)
                    zout.writestr(f"resources/{adapter_module(name)}.py", data)
                    data = ENTRY_STUB.format(name=name, module=adapter_module(name),
                                             digest=digest).encode()
                zout.writestr(item, data)
            zout.writestr("documentation/index.html",
                          docs.html(iface, design if name == "RobustAdaptiveController" else None))
    logger.info("built %s", dest)
    return dest


def build_ssp(out_dir: Path, fmu_dir: Path | None = None) -> Path:
    """Zip ssp/ and the built FMUs (of ``fmu_dir``, default ``out_dir``) into
    ``out_dir/ClosedLoop.ssp``."""
    dest = out_dir / "ClosedLoop.ssp"
    fmu_dir = out_dir if fmu_dir is None else fmu_dir
    with zipfile.ZipFile(dest, "w", zipfile.ZIP_DEFLATED) as z:
        z.write(SSP_SRC / "SystemStructure.ssd", "SystemStructure.ssd")
        for f in sorted((SSP_SRC / "resources").glob("*.ssv")):
            z.write(f, f"resources/{f.name}")
        for name in FMU_NAMES:
            z.write(fmu_dir / f"{name}.fmu", f"resources/{name}.fmu")
    logger.info("built %s", dest)
    return dest


def build_all(out_dir: Path | None = None,
              design: Path | dict[str, Any] | None = None) -> list[Path]:
    """Build every FMU and the SSP together (one package digest for all).

    Parameters
    ----------
    out_dir : Path, optional
        Default ``build/``.
    design : Path or dict, optional
        ``racfmu design --json`` output (file or dict). Default: the design of the shipped
        model, so that the default FMUs and ``racfmu design`` agree.
    """
    out = Path(out_dir) if out_dir is not None else DEFAULT_OUT
    from racfmu.fmi.container import build_container

    checked = read_design(default_design() if design is None else design)
    paths = [build_fmu(name, out, checked) for name in FMU_NAMES]
    paths.append(build_ssp(out))
    paths.append(build_container(out))
    from racfmu.fmi.native import build_native

    paths += build_native(out / "native", checked,
                          default_experiment(SSP_SRC / "SystemStructure.ssd"))
    return paths
