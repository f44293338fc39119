"""Build and run tests/c_host/fmi2_host.c, an FMI 2.0 host in C with no Python in it."""

from __future__ import annotations

import os
import shutil
import subprocess
import sysconfig
import zipfile
from pathlib import Path

import numpy as np
from fmpy import read_model_description

C_HOST = Path(__file__).parent / "c_host" / "fmi2_host.c"


def exported_functions(so: Path) -> tuple[str, set[str]]:
    """The machine of an ELF shared object and the functions it exports (defined, global)."""
    from elftools.elf.elffile import ELFFile

    with so.open("rb") as fh:
        elf = ELFFile(fh)
        return elf["e_machine"], {
            s.name for s in elf.get_section_by_name(".dynsym").iter_symbols()
            if s["st_shndx"] != "SHN_UNDEF" and s["st_info"]["bind"] == "STB_GLOBAL"
            and s["st_info"]["type"] == "STT_FUNC"}


def compile_host(dest_dir: Path) -> Path | None:
    """Compile the host against the FMI 2.0 headers fmpy ships (None: no C compiler)."""
    import fmpy

    cc = shutil.which("cc") or shutil.which("gcc")
    if cc is None:
        return None
    exe = dest_dir / "fmi2_host"
    headers = Path(fmpy.__file__).parent / "c-code"
    subprocess.run([cc, "-std=c99", "-D_GNU_SOURCE", "-O1", "-Wall", "-Wextra", "-Werror",
                    f"-I{headers}", str(C_HOST), "-o", str(exe), "-ldl"], check=True)
    return exe


def host_env(preload: bool = True) -> dict[str, str]:
    """A non-Python host's environment: the venv's packages (numpy) on the embedded
    interpreter's path and, with ``preload``, libpython in LD_PRELOAD (no longer needed:
    kept to show that a host that still preloads it works too); without ``preload``
    neither variable is set."""
    env = {k: v for k, v in os.environ.items() if k not in ("LD_PRELOAD", "PYTHONPATH")}
    if preload:
        lib = Path(sysconfig.get_config_var("LIBDIR")) / sysconfig.get_config_var("LDLIBRARY")
        env.update(LD_PRELOAD=str(lib), PYTHONPATH=sysconfig.get_paths()["purelib"])
    return env


def run_plant(exe: Path, fmu: Path, unzip_dir: Path, env: dict[str, str],
              stop: float = 2.0) -> tuple[subprocess.CompletedProcess, list[int], dict[str, int]]:
    """Run AircraftShortPeriod.fmu in the host: u = 0.01 rad held, Lambda 0.8, h = 1 ms.

    Returns the finished process (stdout: time and alpha, theta, q per point), the value
    references printed, and all value references by name.
    """
    if not unzip_dir.is_dir():
        with zipfile.ZipFile(fmu) as z:
            z.extractall(unzip_dir)
    md = read_model_description(str(fmu))
    vr = {v.name: v.valueReference for v in md.modelVariables}
    out = [vr["alpha"], vr["theta"], vr["q"]]
    cmd = [str(exe), str(unzip_dir), md.coSimulation.modelIdentifier, md.guid, f"{stop:g}",
           "0.001", ",".join(map(str, out)), f"{vr['u']}=0.01", f"{vr['Lambda']}=0.8"]
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=300, env=env)
    return res, out, vr


def fmpy_rows(fmu_dir: Path, md, values: dict[int, float], out: list[int],
              stop: float, h: float = 1e-3) -> np.ndarray:
    """What the C host does, with fmpy's FMU2Slave in this process: ``values`` (value
    reference -> Real) set in initialization mode, ``out`` read at every point k h."""
    from fmpy.fmi2 import FMU2Slave

    s = FMU2Slave(guid=md.guid, unzipDirectory=str(fmu_dir),
                  modelIdentifier=md.coSimulation.modelIdentifier, instanceName="py")
    s.instantiate()
    s.setupExperiment(startTime=0.0, stopTime=stop)
    s.enterInitializationMode()
    s.setReal(list(values), list(values.values()))
    s.exitInitializationMode()
    n = round(stop / h)
    rows = []
    for k in range(n + 1):
        rows.append(s.getReal(out))
        if k < n:
            s.doStep(k * h, h)
    s.terminate()
    s.freeInstance()
    return np.array(rows)


# ------------------------------------------------------------------ the closed-loop host
LOOP_HOST = Path(__file__).parent / "c_host" / "loop_host.c"
#: The closed loop's FMUs in the host's stepping order (that of racfmu.cosim) and its
#: connections, evaluated in this order at every point (as racfmu.cosim does).
LOOP_ORDER = ("command", "controller", "plant")
LOOP_CONNECTIONS = (("command", "r", "controller", "r"), ("plant", "alpha", "controller", "alpha"),
                    ("plant", "theta", "controller", "theta"), ("plant", "q", "controller", "q"),
                    ("controller", "u", "plant", "u"))
LOOP_FILES = {"command": "PitchCommand", "controller": "RobustAdaptiveController",
              "plant": "AircraftShortPeriod"}


def compile_loop_host(dest_dir: Path) -> Path:
    """Compile tests/c_host/loop_host.c with racfmu's C loop (fmu_src/c/loop/loop.c)
    against the FMI 2.0 headers fmpy ships."""
    import fmpy
    from racfmu.cosim.cloop import LOOP_SRC

    cc = shutil.which("cc") or shutil.which("gcc")
    if cc is None:
        raise RuntimeError("no C compiler (cc or gcc)")
    exe = dest_dir / "loop_host"
    headers = Path(fmpy.__file__).parent / "c-code"
    subprocess.run([cc, "-std=c99", "-D_GNU_SOURCE", "-O2", "-Wall", "-Wextra", "-Werror",
                    f"-I{headers}", f"-I{LOOP_SRC}", str(LOOP_HOST), str(LOOP_SRC / "loop.c"),
                    "-o", str(exe), "-ldl"], check=True)
    return exe


def loop_command(exe: Path, fmu_dirs: dict[str, Path], work: Path,
                 params: dict[str, dict[str, object]], records: list[tuple[str, str]],
                 stop: float, h: float = 1e-3, options: tuple[str, ...] = ()) -> list[str]:
    """The loop_host command line for the closed loop of ``fmu_dirs`` (component -> folder of
    its .fmu files), with ``params`` (component -> name -> value) and ``records``."""
    args: list[str] = []
    vrs, types = {}, {}
    for comp in LOOP_ORDER:
        fmu = fmu_dirs[comp] / f"{LOOP_FILES[comp]}.fmu"
        dest = work / f"{fmu_dirs[comp].name}_{comp}"
        if not dest.is_dir():
            with zipfile.ZipFile(fmu) as z:
                z.extractall(dest)
        md = read_model_description(str(fmu))
        vrs[comp] = {v.name: v.valueReference for v in md.modelVariables}
        types[comp] = {v.name: v.type for v in md.modelVariables}
        args.append(f"{dest}:{md.coSimulation.modelIdentifier}:{md.guid}")
    idx = {c: i for i, c in enumerate(LOOP_ORDER)}
    args.append("--")
    args += [f"{idx[a]}.{vrs[a][x]}>{idx[b]}.{vrs[b][y]}" for a, x, b, y in LOOP_CONNECTIONS]
    args.append("--")
    for comp, values in params.items():
        for name, value in values.items():
            t = types[comp][name]
            if t in ("Real", "Float64"):  # (FMI 2.0, FMI 3.0)
                args.append(f"{idx[comp]}.{vrs[comp][name]}={float(value)!r}")
            elif t == "Boolean":
                args.append(f"{idx[comp]}.{vrs[comp][name]}?={int(bool(value))}")
            else:
                args.append(f"{idx[comp]}.{vrs[comp][name]}:={int(value)}")
    args.append("--")
    args += [f"{idx[c]}.{vrs[c][x]}" for c, x in records]
    return [str(exe), *options, repr(float(stop)), repr(float(h)), *args]
