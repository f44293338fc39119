"""``racfmu build`` (``make fmus``): design -> every FMU family -> SSP, container, C loop.

The one place a build is put together. It reads (or computes) the design, then calls each
family's builder with it:

- :func:`racfmu.export.pythonfmus.build_fmu`: the Python FMUs ``build/<Model>.fmu``;
- :func:`racfmu.export.native.build_native_fmu`: the native FMUs ``build/native/fmi2/`` and
  ``build/native/fmi3/``;
- :func:`build_ssp`: ``ClosedLoop.ssp`` of each family (``ssp/`` and its FMUs), and
  :func:`racfmu.export.container.build_container`: ``ClosedLoop.fmu`` (fmpy's container);
- :func:`compile_loop`: the C master ``build/native/racloop.so``.

Both families write their modelDescription.xml through :mod:`racfmu.export.model_description`
and compile through :mod:`racfmu.export.toolchain`; no builder imports another.
"""

from __future__ import annotations

import logging
import os
import sys
import zipfile
from collections.abc import Callable
from functools import partial
from pathlib import Path

from racfmu.design.document import Design
from racfmu.errors import RacfmuError
from racfmu.fmi.interface import FMU_NAMES
from racfmu.model import DEFAULT_MODEL_DIR, data_dir
from racfmu.ssp import default_experiment

logger = logging.getLogger(__name__)

#: The SSP's sources (``ssp/``: SystemStructure.ssd and its .ssv parameter sets).
SSP_SRC = data_dir("ssp")
#: The shipped model folder (``models/gtm_m08_30kft``).
MODEL_SRC = DEFAULT_MODEL_DIR
#: Where racfmu build writes without --out-dir: build/ of the current folder.
DEFAULT_OUT = Path("build")


def shipped_design() -> Design:
    """``racfmu design`` of the shipped model: what ``racfmu build`` uses without --design
    (the one ``racfmu design`` kept for the same inputs, :func:`racfmu.design.designed`).
    """
    from racfmu.design import designed
    from racfmu.files import product_folder
    from racfmu.model import load_model
    from racfmu.products import Products

    return designed(load_model(DEFAULT_MODEL_DIR), products=Products(product_folder(),
                                                                     say=logger.info))


def build_ssp(out_dir: Path, fmu_dir: Path | None = None) -> Path:
    """Zip ssp/ and the built FMUs (of ``fmu_dir``, default ``out_dir``) into
    ``out_dir/ClosedLoop.ssp``.
    """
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


def compile_loop(dest: Path) -> Path:
    """Compile the C co-simulation loop (``loop.c`` of :data:`racfmu.cosim.cloop.LOOP_SRC`)
    into the shared library ``dest`` with the system C compiler.

    Raises
    ------
    RacfmuError
        No C compiler, or the compilation failed.
    """
    from racfmu.cosim.cloop import LOOP_SRC
    from racfmu.export.toolchain import compile_shared

    return compile_shared([LOOP_SRC / "loop.c"], dest, what="the C loop",
                          flags=("-D_GNU_SOURCE",), libs=("-ldl",))


def build_all(out_dir: Path | None = None,
              design: Path | Design | None = None, progress: bool = False
              ) -> list[Path]:
    """Build every FMU of both families, their SSPs and containers, and the C loop.

    Parameters
    ----------
    out_dir : Path, optional
        Default ``build/``.
    design : Path or Design, optional
        A design, or a file of ``racfmu design --json`` (read with :meth:`Design.read`).
        Default: the design of the shipped model, so that the default FMUs and
        ``racfmu design`` agree.
    progress : bool
        A tqdm bar on stderr (only on a terminal): the cross-compiled platforms take a
        while.

    Returns
    -------
    list of Path
        Every file written: ``<Model>.fmu``, ``ClosedLoop.ssp``, ``ClosedLoop.fmu``, then
        ``native/fmi2/*.fmu``, ``native/fmi3/*.fmu``, ``native/ClosedLoop.ssp``,
        ``native/ClosedLoop.fmu`` and ``native/racloop.so``.

    Raises
    ------
    RacfmuError
        A design file that does not read or check (:meth:`Design.read`), no C compiler, or a
        compilation that failed.
    """
    from tqdm import tqdm

    from racfmu.export.container import build_container
    from racfmu.export.native import build_native_fmu
    from racfmu.export.pythonfmus import build_fmu

    out = Path(out_dir) if out_dir is not None else DEFAULT_OUT
    if design is None:
        design = shipped_design()
    elif not isinstance(design, Design):
        design = Design.read(Path(design))
    checked = design.fmu
    experiment = default_experiment(SSP_SRC / "SystemStructure.ssd")
    native = out / "native"
    steps: list[tuple[str, Callable[[], Path]]] = [
        *((name, partial(build_fmu, name, out, checked, experiment)) for name in FMU_NAMES),
        ("ClosedLoop.ssp", partial(build_ssp, out)),
        ("ClosedLoop.fmu", partial(build_container, out)),
        *((f"native FMI {version}.0 {name}",
           partial(build_native_fmu, name, version, native / f"fmi{version}", checked,
                   experiment)) for version in (2, 3) for name in FMU_NAMES),
        ("native ClosedLoop.ssp", partial(build_ssp, native, native / "fmi2")),
        ("native ClosedLoop.fmu", partial(build_container, native, fmu_dir=native / "fmi2")),
        ("racloop.so", partial(compile_loop, native / "racloop.so")),
    ]
    paths = []
    with tqdm(steps, desc="build", unit="file", disable=None if progress else True,
              file=sys.stderr) as bar:
        for label, make in bar:
            bar.set_postfix_str(label, refresh=True)
            paths.append(make())
    return paths


def c_tables(build_dir: Path) -> dict[Path, str]:
    """The committed C tables (:data:`racfmu.files.C_SRC`) as a build of the shipped model
    in ``build_dir`` makes them: each native model's ``model_vars.h`` (the one in its FMU's
    sources/), and the shim's ``example_model.h`` (from the controller's modelDescription,
    with the placeholders of :mod:`racfmu.export.shim`), each in the house style
    (clang-format with the repository's ``.clang-format``).

    ``make c-tables`` writes them; a test checks that the committed files are these.

    Raises
    ------
    RacfmuError
        An FMU of the build is missing.
    """
    from racfmu.export.native import MODEL_FILES
    from racfmu.export.shim import EXAMPLE_GUID, EXAMPLE_MODEL, EXAMPLE_PYTHON, model_header
    from racfmu.files import C_SRC

    out = {}
    for name, model in MODEL_FILES.items():
        fmu = Path(build_dir) / "native" / "fmi2" / f"{name}.fmu"
        if not fmu.is_file():
            raise RacfmuError(f"{fmu}: not built (make fmus)")
        with zipfile.ZipFile(fmu) as z:
            out[C_SRC / "models" / model / "model_vars.h"] = z.read(
                "sources/model_vars.h").decode()
    fmu = Path(build_dir) / f"{EXAMPLE_MODEL}.fmu"
    if not fmu.is_file():
        raise RacfmuError(f"{fmu}: not built (make fmus)")
    with zipfile.ZipFile(fmu) as z:
        md = z.read("modelDescription.xml")
    out[C_SRC / "shim" / "example_model.h"] = model_header(md, EXAMPLE_PYTHON, EXAMPLE_GUID)
    return {path: _house_style(text, path) for path, text in out.items()}


def _house_style(text: str, path: Path) -> str:
    """``text`` through clang-format with the style file above ``path``."""
    import shutil
    import subprocess

    exe = shutil.which("clang-format", path=f"{Path(sys.executable).parent}:"
                       f"{os.environ.get('PATH', '')}")
    if exe is None:
        raise RacfmuError("clang-format not found: pip install clang-format (a dev "
                          "dependency of racfmu)")
    res = subprocess.run([exe, "--style=file", f"--assume-filename={path}"], input=text,
                         capture_output=True, text=True, check=False)
    if res.returncode != 0:
        raise RacfmuError(f"clang-format on {path.name}: {res.stderr.strip()[:300]}")
    return res.stdout
