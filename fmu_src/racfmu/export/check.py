"""``make check`` / ``racfmu check``: FMU and SSP compliance, and FMI cross-check artifacts.

:func:`check_build` returns a list of problems, one line each (empty = compliant):

- fmpy's validator on every FMU;
- XSD validation of every modelDescription.xml (FMI 2.0 schema), of
  SystemStructure.ssd and of each .ssv (SSP 1.0 schemas), with the schemas fmpy ships;
- fmu-manipulation-toolbox's conformity and semantic checks, when installed;
- what the schemas cannot see: every Real has a unit defined in UnitDefinitions,
  value references are unique per type, every SSD component points at an FMU in
  the archive, every SSD connector exists in its FMU with the right causality and
  type, connections go from outputs to inputs, and every .ssv parameter exists in
  its component and is settable.

:func:`write_cross_check` writes ``build/cross-check/fmus/2.0/cs/linux64/racfmu/<version>/
<Model>/`` as the FMI cross-check rules ask (FMU, ``_in.csv``, ``_ref.csv``,
``_ref.opt``, ``ReadMe.txt``), with references from our own runs, confirmed by a
second simulation, and validates each folder with fmpy's cross-check validator.
"""

from __future__ import annotations

import io
import logging
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path
from xml.etree import ElementTree as ET

import numpy as np

from racfmu import __version__
from racfmu.errors import RacfmuError
from racfmu.export.elfpatch import find_exit_hook
from racfmu.fmi.interface import FMU_NAMES
from racfmu.model import DEFAULT_MODEL_DIR
from racfmu.ssp import NS, SSPArchive, SSPError, read_ssv

logger = logging.getLogger(__name__)

ALL_FMUS = (*FMU_NAMES, "ClosedLoop")
SSD_KIND = {"input": "input", "output": "output", "parameter": "parameter"}
SETTABLE = {("parameter", "fixed"), ("parameter", "tunable"), ("input", "continuous"),
            ("input", "discrete")}

#: Cross-check set-up per model: input CSV (or None) and the outputs recorded.
CROSS_CHECK = {
    "RobustAdaptiveController": ("controller_in.csv",
                                 ["u", "u_bl", "u_ad", "u_rc", "xe", "xm[2]", "lambda_hat[1]"]),
    "AircraftShortPeriod": ("plant_in.csv", ["alpha", "theta", "q"]),
    "PitchCommand": (None, ["r"]),
    "ClosedLoop": (None, ["r", "alpha", "theta", "q", "u", "u_rc"]),
}
CC_STOP, CC_STEP = 10.0, 0.01


def _schema(kind: str):  # noqa: ANN202 - lxml types
    import fmpy
    from lxml import etree

    root = Path(fmpy.__file__).parent
    path = {
        "fmi2": root / "schema" / "fmi2" / "fmi2ModelDescription.xsd",
        "fmi3": root / "schema" / "fmi3" / "fmi3ModelDescription.xsd",
        "fmi3build": root / "schema" / "fmi3" / "fmi3BuildDescription.xsd",
        "ssd": root / "ssp" / "schema" / "SystemStructureDescription.xsd",
        "ssv": root / "ssp" / "schema" / "SystemStructureParameterValues.xsd",
    }[kind]
    return etree.XMLSchema(etree.parse(str(path)))


def xsd_problems(xml: bytes, kind: str, where: str) -> list[str]:
    """Schema errors of one XML document, one line each."""
    from lxml import etree

    try:
        doc = etree.parse(io.BytesIO(xml))
    except etree.XMLSyntaxError as exc:
        return [f"{where}: not well-formed XML ({exc})"]
    schema = _schema(kind)
    if schema.validate(doc):
        return []
    return [f"{where}: line {e.line}: {e.message}" for e in schema.error_log]


def model_description_problems(md_xml: bytes, where: str) -> list[str]:
    """Our checks of a modelDescription.xml beyond the schema."""
    problems = []
    root = ET.fromstring(md_xml)
    units = {u.get("name") for u in root.findall("UnitDefinitions/Unit")}
    seen: dict[tuple[str, int], str] = {}
    for sv in root.findall("ModelVariables/ScalarVariable"):
        name = sv.get("name")
        typ = next(iter(sv)).tag
        if typ == "Real":
            unit = next(iter(sv)).get("unit")
            if not unit:
                problems.append(f"{where}: Real variable '{name}' declares no unit")
            elif unit not in units:
                problems.append(f"{where}: variable '{name}' uses unit '{unit}' that "
                                "UnitDefinitions does not define")
        key = (typ, int(sv.get("valueReference")))
        if key in seen:
            problems.append(f"{where}: value reference {key[1]} of type {typ} used by both "
                            f"'{seen[key]}' and '{name}'")
        seen[key] = name
    return problems


def _fmu_variables(fmu_bytes: bytes) -> dict[str, tuple[str, str, str]]:
    """Name -> (type, causality, variability) of an FMU given as bytes."""
    with zipfile.ZipFile(io.BytesIO(fmu_bytes)) as z:
        root = ET.fromstring(z.read("modelDescription.xml"))
    out = {}
    for sv in root.findall("ModelVariables/ScalarVariable"):
        out[sv.get("name")] = (next(iter(sv)).tag, sv.get("causality", "local"),
                               sv.get("variability", "continuous"))
    return out


def ssp_problems(ssp: Path) -> list[str]:
    """Schema and consistency problems of ClosedLoop.ssp."""
    try:
        arch = SSPArchive(ssp)
    except SSPError as exc:
        return [str(exc)]
    where = f"{ssp.name}/SystemStructure.ssd"
    problems = xsd_problems(arch.files["SystemStructure.ssd"], "ssd", where)
    root = ET.fromstring(arch.files["SystemStructure.ssd"])
    variables = {c.name: _fmu_variables(arch.files[c.source])
                 for c in arch.ssd.components.values()}
    for comp in root.findall("ssd:System/ssd:Elements/ssd:Component", NS):
        cname = comp.get("name")
        fvars = variables[cname]
        for k in comp.findall("ssd:Connectors/ssd:Connector", NS):
            name, kind = k.get("name"), k.get("kind")
            typ = next(iter(k)).tag.split("}")[-1]
            if name not in fvars:
                problems.append(f"{where}: connector {cname}.{name} does not exist in "
                                f"{comp.get('source')}")
                continue
            ftype, fcaus, _ = fvars[name]
            if SSD_KIND.get(kind) != fcaus:
                problems.append(f"{where}: connector {cname}.{name} has kind '{kind}' but the "
                                f"FMU variable has causality '{fcaus}'")
            if typ != ftype:
                problems.append(f"{where}: connector {cname}.{name} is {typ} but the FMU "
                                f"variable is {ftype}")
    kinds = {(c.name, k): kind for c in arch.ssd.components.values()
             for k, kind in c.connectors.items()}
    for se, sc, de, dc in arch.ssd.connections:
        if kinds.get((se, sc)) != "output":
            problems.append(f"{where}: connection {se}.{sc} -> {de}.{dc} does not start at an "
                            "output connector")
        if kinds.get((de, dc)) != "input":
            problems.append(f"{where}: connection {se}.{sc} -> {de}.{dc} does not end at an "
                            "input connector")
    for name, data in sorted(arch.files.items()):
        if not name.endswith(".ssv"):
            continue
        where_v = f"{ssp.name}/{name}"
        schema_problems = xsd_problems(data, "ssv", where_v)
        problems += schema_problems
        if any("not well-formed" in p for p in schema_problems):
            continue
        comp = Path(name).stem.rpartition(".")[2]
        if comp not in variables:
            problems.append(f"{where_v}: names no component of the SSD ('{comp}')")
            continue
        try:
            params = read_ssv(data, where_v)
        except SSPError as exc:
            problems.append(str(exc))
            continue
        for p in params:
            v = variables[comp].get(p)
            if v is None:
                problems.append(f"{where_v}: parameter '{p}' does not exist in component "
                                f"'{comp}'")
            elif (v[1], v[2]) not in SETTABLE:
                problems.append(f"{where_v}: parameter '{p}' of '{comp}' is not settable "
                                f"(causality {v[1]}, variability {v[2]})")
    return problems


def binary_problems(fmu: Path) -> list[str]:
    """Linux binaries of ``fmu`` (and of FMUs nested in it) that still run pythonfmu's exit hook.

    See :mod:`racfmu.export.elfpatch`: pythonfmu 0.7.0's library destructor releases
    its interpreter state a second time at process exit, which can abort any
    host that loaded the FMU.
    """
    problems: list[str] = []

    def scan(z: zipfile.ZipFile, where: str) -> None:
        for name in z.namelist():
            if name.endswith(".fmu"):
                with zipfile.ZipFile(io.BytesIO(z.read(name))) as inner:
                    scan(inner, f"{where}/{name}")
            elif name.endswith(".so") and "linux64" in name:
                try:
                    hook = find_exit_hook(z.read(name))
                except RacfmuError as exc:
                    problems.append(f"{where}/{name}: unreadable binary ({exc})")
                    continue
                if hook is not None:
                    problems.append(
                        f"{where}/{name}: runs pythonfmu's exit hook (double release of its "
                        "interpreter state at process exit; rebuild with racfmu build)")

    with zipfile.ZipFile(fmu) as z:
        scan(z, fmu.name)
    return problems


def fmutool_problems(fmu: Path) -> list[str]:
    """fmu-manipulation-toolbox's -check, when installed (lines it reports as ERROR/WARNING)."""
    exe = Path(sys.executable).parent / "fmutool"
    if not exe.is_file():
        return []
    res = subprocess.run([str(exe), "-input", str(fmu), "-check"], capture_output=True,
                         text=True, timeout=300)
    out = res.stdout + res.stderr
    bad = [line.strip() for line in out.splitlines()
           if line.lstrip().startswith(("ERROR", "WARNING", "CRITICAL"))]
    if res.returncode != 0 and not bad:
        bad = [f"fmutool exited with {res.returncode}"]
    return [f"{fmu.name}: fmu-manipulation-toolbox: {b}" for b in bad]


def fmu_problems(fmu: Path, where: str, version: int = 2) -> list[str]:
    """Every problem of one FMU: fmpy's validator, the FMI schema of its version (and for
    FMI 3.0 of sources/buildDescription.xml), our modelDescription checks, pythonfmu's exit
    hook and fmu-manipulation-toolbox (FMI 2.0).
    """
    from fmpy.validation import validate_fmu

    if not fmu.is_file():
        return [f"{fmu}: missing (run make fmus)"]
    problems = [f"{where}: fmpy validate: {p.strip()}" for p in validate_fmu(str(fmu))]
    with zipfile.ZipFile(fmu) as z:
        md = z.read("modelDescription.xml")
        problems += xsd_problems(md, f"fmi{version}", f"{where}/modelDescription.xml")
        if version == 3:
            problems += xsd_problems(z.read("sources/buildDescription.xml"), "fmi3build",
                                     f"{where}/sources/buildDescription.xml")
    if version == 2:
        problems += model_description_problems(md, f"{where}/modelDescription.xml")
        problems += binary_problems(fmu) + fmutool_problems(fmu)
    return problems


def _ssp_problems(ssp: Path, prefix: str = "") -> list[str]:
    if not ssp.is_file():
        return [f"{ssp}: missing (run make fmus)"]
    return [prefix + p for p in ssp_problems(ssp) + binary_problems(ssp)]


def check_build(build_dir: Path) -> list[str]:
    """Every problem of the built FMUs and SSP in ``build_dir`` (empty list: all good)."""
    problems: list[str] = []
    for name in ALL_FMUS:
        problems += fmu_problems(build_dir / f"{name}.fmu", f"{name}.fmu")
    problems += _ssp_problems(build_dir / "ClosedLoop.ssp")
    return problems + native_problems(build_dir / "native")


def native_problems(native_dir: Path) -> list[str]:
    """Every problem of the native FMUs (FMI 2.0 and 3.0), their SSP and their container."""
    problems: list[str] = []
    for version in (2, 3):
        for name in FMU_NAMES:
            problems += fmu_problems(native_dir / f"fmi{version}" / f"{name}.fmu",
                                     f"native/fmi{version}/{name}.fmu", version)
    problems += _ssp_problems(native_dir / "ClosedLoop.ssp", "native/")
    return problems + fmu_problems(native_dir / "ClosedLoop.fmu", "native/ClosedLoop.fmu")


# --------------------------------------------------------------------------- cross-check
def _simulate(fmu: Path, input_csv: Path | None, outputs: list[str]) -> np.ndarray:
    from fmpy import simulate_fmu
    from fmpy.util import read_csv

    inputs = read_csv(str(input_csv)) if input_csv is not None else None
    return simulate_fmu(str(fmu), start_time=0.0, stop_time=CC_STOP, output_interval=CC_STEP,
                        input=inputs, output=outputs)


def _write_csv(path: Path, data: np.ndarray) -> None:
    names = data.dtype.names
    header = ",".join(f'"{n}"' for n in names)
    arr = np.column_stack([data[n] for n in names])
    np.savetxt(path, arr, delimiter=",", header=header, comments="", fmt="%.12g")


def write_cross_check(build_dir: Path) -> tuple[list[Path], list[str]]:
    """Write and validate the FMI cross-check folders; returns (folders, problems)."""
    from fmpy.cross_check.validate_vendor_repo import validate_test_fmu
    from fmpy.util import read_csv, validate_result

    root = build_dir / "cross-check" / "fmus" / "2.0" / "cs" / "linux64" / "racfmu" / __version__
    folders, problems = [], []
    for model, (input_name, outputs) in CROSS_CHECK.items():
        d = root / model
        if d.exists():
            shutil.rmtree(d)
        d.mkdir(parents=True)
        fmu = d / f"{model}.fmu"
        shutil.copy2(build_dir / f"{model}.fmu", fmu)
        input_csv = None
        if input_name is not None:
            input_csv = d / f"{model}_in.csv"
            shutil.copy2(DEFAULT_MODEL_DIR / "inputs" / input_name, input_csv)
        (d / f"{model}_ref.opt").write_text(
            f"StartTime,0.0\nStopTime,{CC_STOP}\nStepSize,{CC_STEP}\nRelTol,1e-06\n")
        ref = _simulate(fmu, input_csv, outputs)
        _write_csv(d / f"{model}_ref.csv", ref)
        (d / "ReadMe.txt").write_text(
            f"{model}.fmu, FMI 2.0 co-simulation, linux64, built by racfmu {__version__} with "
            "pythonfmu 0.7.0.\nThe FMU runs Python code: the importing process needs CPython "
            "with numpy (a non-Python host must preload libpython).\n"
            f"{model}_ref.csv was produced by racfmu (fmpy.simulate_fmu, communication step "
            f"{CC_STEP} s, 0-{CC_STOP} s"
            + (f", inputs from {model}_in.csv" if input_csv else "") + ") and confirmed by a "
            "second simulation.\n")
        again = _simulate(fmu, input_csv, outputs)
        if validate_result(again, read_csv(str(d / f"{model}_ref.csv"))) > 0:
            problems.append(f"{d}: a second simulation does not reproduce {model}_ref.csv")
        problems += [f"{d}: {p}" for p in validate_test_fmu(str(d))]
        folders.append(d)
    return folders, problems


def check_command(build_dir: str | Path | None = None,
                  cross_check: bool = True) -> tuple[list[str], int]:
    """``racfmu check``: :func:`check_build` on ``build_dir`` (default the build folder)
    and, with ``cross_check`` and every FMU there, :func:`write_cross_check`. Returns one
    line per problem and a count, and the exit status: 1 for any problem, else 0.
    """
    from racfmu.files import default_build_dir

    build = Path(build_dir) if build_dir else default_build_dir()
    problems = check_build(build)
    folders: list[Path] = []
    if cross_check and not any("missing" in p for p in problems):
        folders, cc_problems = write_cross_check(build)
        problems += cc_problems
    for f in folders:
        logger.info("cross-check folder %s", f)
    return [*problems, f"racfmu check: {len(problems)} problem(s); {len(folders)} "
            "cross-check folder(s) written"], 1 if problems else 0
