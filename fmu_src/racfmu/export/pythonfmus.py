"""Build the Python FMUs (the pythonfmu family): ``build/<Model>.fmu``.

:mod:`racfmu.export.build` calls :func:`build_fmu` for each model. Steps per FMU: copy the slave
script with the package digest filled in, let pythonfmu 0.7.0 package it with ``racfmu/``
and the model data (``resources/model/``), check the modelDescription.xml it wrote against
the interface table and replace it by ours (:mod:`racfmu.export.model_description`: unit
definitions with deg and deg/s display units, the unit of every Real, declared ranges, the
output dependencies, exact start values, a guid from the content), and drop pythonfmu
0.7.0's exit-time double release from the linux64 binary (:mod:`racfmu.export.elfpatch`),
move that binary aside as ``<Model>_pythonfmu.so`` and put our own in its place
(:mod:`racfmu.export.shim`: FMI call checks, error statuses, libpython for non-Python hosts).
"""

from __future__ import annotations

import json
import logging
import shutil
import sys
import tempfile
import zipfile
from pathlib import Path

from racfmu.errors import RacfmuError
from racfmu.export import docs, package_files
from racfmu.export.elfpatch import drop_exit_hook
from racfmu.export.model_description import (
    check_against_table,
    model_description,
    stable_identity,
)
from racfmu.export.shim import compile_shim
from racfmu.fmi import interface
from racfmu.fmi.slave import (
    DESIGN_FILE,
    PACKAGE_DIR,
    RUNTIME_MODULES,
    package_digest,
)
from racfmu.model import load_model
from racfmu.runtime.fmu_design import FmuDesign

logger = logging.getLogger(__name__)

#: The slave scripts (pythonfmu's entry points), one per FMU.
SLAVES = Path(__file__).resolve().parents[1] / "fmi" / "slaves"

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


def build_fmu(name: str, out_dir: Path, design: FmuDesign,
              experiment: tuple[float, float, float] | None = None) -> Path:
    """Build ``out_dir/<name>.fmu`` from ``racfmu/fmi/slaves/<name>.py``, with the model
    folder of ``design`` (:attr:`racfmu.design.Design.fmu`) and, in the controller, the design
    itself as ``resources/design.json`` (:meth:`FmuDesign.to_json`).
    """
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
        shutil.copytree(design.model_dir, model)
        files = [pkg, model]
        if name == "RobustAdaptiveController":
            files.append(tmp_dir / DESIGN_FILE)
            files[-1].write_text(json.dumps(design.to_json(), indent=1))
        iface = interface.of_model(name, load_model(design.model_dir), design)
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
            md = stable_identity(model_description(
                iface, 2, "", family="python", experiment=experiment), digest)
            for item in zin.infolist():
                if item.filename.startswith("binaries/") and \
                        not item.filename.startswith("binaries/linux64/"):
                    # pythonfmu's prebuilt win64 binary would run without our shim's checks
                    # and was never tested: a Python FMU carries linux64 only
                    continue
                data = zin.read(item.filename)
                if item.filename == "modelDescription.xml":
                    data = md
                elif item.filename == f"binaries/linux64/{name}.so":
                    # pythonfmu's binary moves aside; ours (racfmu.export.shim) takes its name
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
            zout.writestr("model.png", package_files.block_png(iface))
            for fname, text in package_files.licenses("python").items():
                zout.writestr(f"documentation/licenses/{fname}", text)
            for fname, text in docs.documentation(
                    iface, design if name == "RobustAdaptiveController" else None,
                    {"linux64": docs.PLATFORM_TESTS["linux64"]}).items():
                zout.writestr(fname, text)
    logger.info("built %s", dest)
    return dest
