"""One FMU for every tool-chain. The native FMUs' other platforms, run here.

Each native FMU carries linux64 + win64 (FMI 2.0) and x86_64-linux + x86_64-windows +
aarch64-linux (FMI 3.0). The binaries are not only built: the closed loop of the paper's
scenarios runs in a C host compiled for each platform, under wine64 (Windows) and
qemu-aarch64 (ARM), and every recorded signal is compared bit for bit with the linux64
FMUs under our master. Each FMU's ``sources/`` alone (with its CMakeLists.txt) is built
again with cmake for each platform, and the rebuilt binaries give the same bits.

What makes the bits platform-independent is in the code, not tuned here: no FMA
contraction (``-ffp-contract=off``) and integer powers by multiplication (``la_power``:
mingw's pow() is not correctly rounded). What is left is the platforms' libm: aarch64's glibc
gives the same bits; msvcrt's sin and cos differ from glibc's by one ulp for some arguments
(measured below on the disturbance's own arguments), so on Windows the closed loop agrees to
within 1e-12 (measured: 8e-15 in u over 120 s), not to the bit, and the test says why.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import zipfile
from pathlib import Path

import numpy as np
import pytest
from chost import LOOP_FILES, exported_functions, loop_command
from racfmu.cosim import run_ssp
from racfmu.cosim.cloop import LOOP_SRC
from racfmu.export.toolchain import PLATFORMS, fmi_headers_dir
from racfmu.fmi.interface import FMU_NAMES
from racfmu.ssp import SSPArchive

HOSTS = Path(__file__).parent / "c_host"
WIN, ARM = PLATFORMS[1], PLATFORMS[2]
#: The scenarios flown on every platform (the paper's first and last, and a saturated one).
#: The runs: a scenario of the SSP, and "/l1" to fly it in mode 4 (L1, beyond the paper).
SCENARIOS = ("lambda0.8-rho0.01", "lambda0.5-rho10", "sat3deg-lambda0.8-rho1",
             "lambda0.5-rho10/l1")
RECORDS = [("plant", "alpha"), ("plant", "theta"), ("plant", "q"), ("controller", "u"),
           ("controller", "u_rc"), ("controller", "lambda_hat[1]"),
           ("controller", "theta_hat[2]"), ("controller", "sigma_m_hat")]


def _parameters(arch: SSPArchive, run: str) -> dict:
    """The parameter set of a run of SCENARIOS (mode 4 set for "/l1")."""
    scenario, _, mode = run.partition("/")
    params = arch.parameters(scenario)
    if mode:
        params["controller"]["mode"] = 4
    return params
WANT = {2: {"linux64", "win64"}, 3: {"x86_64-linux", "x86_64-windows", "aarch64-linux"}}


def _need(*commands: str) -> None:
    missing = [c for c in commands if shutil.which(c) is None and not Path(c).exists()]
    if missing:
        pytest.skip(f"{', '.join(missing)} not installed (make tools installs them)")


WINE = shutil.which("wine64") or "/usr/lib/wine/wine64"


@pytest.fixture(scope="session")
def wine_env(tmp_path_factory):
    _need(WINE)
    return {**os.environ, "WINEPREFIX": str(tmp_path_factory.mktemp("wineprefix")),
            "WINEDEBUG": "-all"}


def _run(platform, exe: Path, cmd: list[str], work: Path, env=None):
    """Run a host command line on ``platform`` (wine64, qemu-aarch64 or directly), with the
    FMU folders relative to ``work`` (a Windows program cannot open /tmp/...)."""
    rel = [a.replace(f"{work}/", "") for a in cmd]
    rel[0] = str(exe)
    runner = {WIN.name: [WINE], ARM.name: list(ARM.runner)}.get(platform.name, [])
    return subprocess.run([*runner, *rel], capture_output=True, text=True, cwd=work,
                          env=env, timeout=600)


def _host(platform, loop_c: Path, dest: Path) -> Path:
    """loop_host.c with ``loop_c`` (the C loop, FMI 2.0, or tests/c_host/loop3.c, FMI 3.0)
    compiled for ``platform``."""
    _need(platform.compiler)
    exe = dest / ("loop_host.exe" if platform is WIN else "loop_host")
    flags = ["-static", "-D__USE_MINGW_ANSI_STDIO=1"] if platform is WIN else ["-D_GNU_SOURCE"]
    libs = ["-lpthread"] if platform is WIN else ["-ldl"]
    cc = "cc" if platform is PLATFORMS[0] else platform.compiler
    subprocess.run([cc, "-std=c99", "-O2", "-Wall", "-Wextra", "-Werror", *flags,
                    f"-I{fmi_headers_dir()}", f"-I{LOOP_SRC}", str(HOSTS / "loop_host.c"),
                    str(loop_c), "-o", str(exe), *libs], check=True)
    return exe


def _compare(out: str, ref: np.ndarray, tol: float = 0.0) -> list[str]:
    """Every recorded signal against the reference: the signals that differ by more than
    ``tol`` (0: bit for bit), with the first time they do."""
    rows = np.loadtxt(out.splitlines()[1:], delimiter=",")
    assert rows.shape[0] == len(ref)
    bad = []
    for j, (c, n) in enumerate(RECORDS):
        d = rows[:, j + 1] - ref[f"{c}.{n}"]
        if np.any(np.abs(d) > tol):
            k = int(np.flatnonzero(np.abs(d) > tol)[0])
            bad.append(f"{c}.{n}: {np.count_nonzero(np.abs(d) > tol)} values differ, first at "
                       f"t = {rows[k, 0]:g} by {d[k]:.3g} (max {np.max(np.abs(d)):.3g})")
    return bad


#: A C program that prints sin and cos of the plant's disturbance arguments, omega t for
#: omega = 5 and 10 rad/s at every half millisecond of 120 s, as the doubles' bits.
LIBM_PROBE = r"""
#include <math.h>
#include <stdio.h>
#include <string.h>
#include <stdint.h>
static void put(double x) {
    uint64_t b; memcpy(&b, &x, 8);
    printf("%08lx%08lx\n", (unsigned long)(b >> 32), (unsigned long)(b & 0xffffffffu));
}
int main(void) {
    for (long k = 0; k <= 240000; k++) {
        double t = (double)k * 0.0005;
        put(sin(5.0 * t)); put(cos(5.0 * t)); put(sin(10.0 * t)); put(cos(10.0 * t));
    }
    return 0;
}
"""


def libm_disagreements(platform, tmp: Path, env) -> int:
    """How many of the probe's sin/cos values differ from this machine's libm (Python's
    math module, glibc) when computed on ``platform``."""
    import math
    import struct

    src = tmp / "probe.c"
    src.write_text(LIBM_PROBE)
    exe = tmp / ("probe.exe" if platform is WIN else "probe")
    subprocess.run([platform.compiler, "-std=c99", "-O0", "-ffp-contract=off", str(src), "-o",
                    str(exe), "-lm"], check=True)
    res = _run(platform, exe, [str(exe)], tmp, env)
    got = res.stdout.split()
    n = 0
    for k in range(240001):
        t = k * 0.0005
        for i, v in enumerate((math.sin(5.0 * t), math.cos(5.0 * t), math.sin(10.0 * t),
                               math.cos(10.0 * t))):
            n += got[4 * k + i] != struct.pack(">d", v).hex()
    return n


@pytest.fixture(scope="module")
def references(native):
    ssp = native / "ClosedLoop.ssp"
    return {s: run_ssp(ssp, scenario=s.partition("/")[0], mode=s.partition("/")[2] or None
                       ).data for s in SCENARIOS}


# ------------------------------------------------------------------ what each FMU carries
@pytest.mark.parametrize("version", [2, 3])
@pytest.mark.parametrize("name", FMU_NAMES)
def test_every_platform_is_in_every_native_fmu(native, name, version):
    with zipfile.ZipFile(native / f"fmi{version}" / f"{name}.fmu") as z:
        names = z.namelist()
        doc = z.read("documentation/index.html").decode()
    got = {n.split("/")[1] for n in names if n.startswith("binaries/") and n.count("/") == 2}
    assert got == WANT[version]
    for plat in got:
        assert f"<code>{plat}</code>" in doc  # the documentation names it and its test
    assert "sources/CMakeLists.txt" in names


@pytest.mark.parametrize("version", [2, 3])
@pytest.mark.parametrize("name", FMU_NAMES)
def test_the_windows_dll_exports_only_fmi_and_imports_only_the_system(native, name, version,
                                                                      tmp_path):
    _need("x86_64-w64-mingw32-objdump")
    folder = WIN.dir(version)
    with zipfile.ZipFile(native / f"fmi{version}" / f"{name}.fmu") as z:
        dll = tmp_path / f"{name}.dll"
        dll.write_bytes(z.read(f"binaries/{folder}/{name}.dll"))
    dump = subprocess.run(["x86_64-w64-mingw32-objdump", "-p", str(dll)], capture_output=True,
                          text=True, check=True).stdout
    imports = {line.split(":")[1].strip() for line in dump.splitlines()
               if "DLL Name:" in line}
    assert imports == {"KERNEL32.dll", "msvcrt.dll"}
    table = dump[dump.index("[Ordinal/Name Pointer] Table"):]
    exported = {line.split("]")[-1].strip() for line in table.splitlines()[1:]
                if line.strip().startswith("[")}
    assert exported and all(s.startswith(f"fmi{version}") for s in exported), exported


@pytest.mark.parametrize("name", FMU_NAMES)
def test_the_arm_binary_exports_only_fmi(native, name, tmp_path):
    with zipfile.ZipFile(native / "fmi3" / f"{name}.fmu") as z:
        so = tmp_path / f"{name}.so"
        so.write_bytes(z.read(f"binaries/aarch64-linux/{name}.so"))
    machine, exported = exported_functions(so)
    assert machine == "EM_AARCH64"
    assert exported and all(s.startswith("fmi3") for s in exported), exported


# ------------------------------------------------------------------ the closed loop, run
@pytest.mark.parametrize(("platform", "version"), [(WIN, 2), (WIN, 3), (ARM, 3)],
                         ids=["win64", "x86_64-windows", "aarch64-linux"])
def test_the_closed_loop_on_each_platform_is_bit_identical(native, references, platform,
                                                           version, tmp_path, wine_env):
    """The paper's scenarios, 120 s at 1 ms, in the C host compiled for the platform and
    run under its emulator, over the binaries the FMUs carry for it: every recorded signal
    equals the linux64 FMUs' under our master (racfmu.cosim), bit for bit on aarch64; on
    Windows within 1e-12, and only because its libm's sin/cos differ from glibc's (the probe
    finds them; if the loop differed with an agreeing libm, the test fails)."""
    _need(*(platform.runner[:1] if platform is ARM else ()))
    loop_c = LOOP_SRC / "loop.c" if version == 2 else HOSTS / "loop3.c"
    exe = _host(platform, loop_c, tmp_path)
    arch = SSPArchive(native / "ClosedLoop.ssp")
    env = wine_env if platform is WIN else None
    libm = libm_disagreements(platform, tmp_path, env)
    if platform is ARM:
        assert libm == 0  # aarch64's glibc: the same sin and cos, so the same bits
    tol = 0.0 if libm == 0 else 1e-12
    problems = []
    for scenario in SCENARIOS:
        work = tmp_path / scenario.replace("/", "-")
        work.mkdir()
        cmd = loop_command(exe, {c: native / f"fmi{version}" for c in LOOP_FILES}, work,
                           _parameters(arch, scenario), RECORDS, 120.0)
        res = _run(platform, exe, cmd, work, env)
        assert res.returncode == 0, res.stderr[-2000:]
        problems += [f"{scenario}: {p}" for p in _compare(res.stdout, references[scenario],
                                                          tol)]
    assert problems == [], f"the platform's libm disagrees with glibc on {libm} values"


# ------------------------------------------------------------------ a rebuild keeps the bits
def _cmake(platform, src: Path, build: Path) -> Path:
    """cmake over an FMU's sources/ alone, for ``platform``; the built library's path."""
    _need("cmake", platform.compiler)
    cross = [] if platform is PLATFORMS[0] else [
        f"-DCMAKE_C_COMPILER={platform.compiler}",
        f"-DCMAKE_SYSTEM_NAME={'Windows' if platform is WIN else 'Linux'}",
        f"-DCMAKE_SYSTEM_PROCESSOR={'x86_64' if platform is WIN else 'aarch64'}"]
    subprocess.run(["cmake", "-S", str(src), "-B", str(build), "-DCMAKE_BUILD_TYPE=Release",
                    *cross], check=True, capture_output=True)
    subprocess.run(["cmake", "--build", str(build)], check=True, capture_output=True)
    lib = [p for p in build.iterdir() if p.suffix == platform.suffix]
    assert len(lib) == 1, list(build.iterdir())
    return lib[0]


@pytest.mark.parametrize(("platform", "version"),
                         [(PLATFORMS[0], 2), (WIN, 2), (ARM, 3)],
                         ids=["linux64", "win64", "aarch64-linux"])
def test_a_rebuild_from_sources_alone_gives_the_same_bits(native, references, platform,
                                                          version, tmp_path, wine_env):
    """Each FMU's sources/ (C files, headers, model_vars.h, CMakeLists.txt) built with cmake
    for the platform, with nothing of racfmu's: the closed loop over the rebuilt binaries
    gives the bits of the binaries the FMU ships for that platform (the options that matter
    travel with the sources)."""
    if platform is ARM:
        _need(ARM.runner[0])
    loop_c = LOOP_SRC / "loop.c" if version == 2 else HOSTS / "loop3.c"
    exe = _host(platform, loop_c, tmp_path)
    scenario = SCENARIOS[0]
    work = tmp_path / "work"
    work.mkdir()
    cmd = loop_command(exe, {c: native / f"fmi{version}" for c in LOOP_FILES}, work,
                       SSPArchive(native / "ClosedLoop.ssp").parameters(scenario), RECORDS,
                       20.0)
    env = wine_env if platform is WIN else None
    shipped_run = _run(platform, exe, cmd, work, env)
    assert shipped_run.returncode == 0, shipped_run.stderr[-2000:]
    folder = platform.dir(version)
    for comp, model in LOOP_FILES.items():
        fmu_dir = work / f"fmi{version}_{comp}"
        lib = _cmake(platform, fmu_dir / "sources", tmp_path / f"cmake_{comp}")
        shipped = fmu_dir / "binaries" / folder / f"{model}{platform.suffix}"
        assert shipped.is_file()
        shutil.copy2(lib, shipped)  # the rebuilt binary in the shipped one's place
    res = _run(platform, exe, cmd, work, env)
    assert res.returncode == 0, res.stderr[-2000:]
    assert res.stdout == shipped_run.stdout  # every signal, every point, bit for bit


# ------------------------------------------------------------------ source FMUs, one program
def test_the_three_source_fmus_link_into_one_program(native, references, tmp_path):
    """Each native FMU's sources/ alone, compiled with FMI2_FUNCTION_PREFIX=<Model>_ (FMI
    2.0's mechanism for source FMUs), partially linked and left with only its prefixed fmi2
    functions global (objcopy): the three link into one C host with the C loop (no dlopen),
    and the closed loop gives the linux64 binaries' bits. Without hiding the internal
    symbols the link fails (fmu_new and friends are defined three times)."""
    _need("cc", "ld", "objcopy")
    objects = []
    for comp, model in LOOP_FILES.items():
        src = tmp_path / comp
        with zipfile.ZipFile(native / "fmi2" / f"{model}.fmu") as z:
            z.extractall(src, [n for n in z.namelist() if n.startswith("sources/")])
        files = sorted((src / "sources").glob("*.c"))
        objs = []
        for f in files:
            o = tmp_path / f"{model}_{f.stem}.o"
            subprocess.run(["cc", "-c", "-std=c99", "-O2", "-ffp-contract=off",
                            f"-DFMI2_FUNCTION_PREFIX={model}_", f"-I{src / 'sources'}",
                            str(f), "-o", str(o)], check=True)
            objs.append(str(o))
        merged = tmp_path / f"{model}.o"
        subprocess.run(["ld", "-r", "-o", str(merged), *objs], check=True)
        objects.append(merged)
    exe = tmp_path / "linked_host"
    build = ["cc", "-std=c99", "-O2", "-D_GNU_SOURCE", "-DRACLOOP_LINKED",
             f"-I{fmi_headers_dir()}", f"-I{LOOP_SRC}", str(HOSTS / "loop_host.c"),
             str(LOOP_SRC / "loop.c"), str(HOSTS / "linked_symbols.c")]
    clash = subprocess.run([*build, *map(str, objects), "-o", str(exe), "-lm", "-ldl"],
                           capture_output=True, text=True)
    assert clash.returncode != 0 and "multiple definition" in clash.stderr
    for obj in objects:  # keep only the FMU's own prefixed FMI functions global
        subprocess.run(["objcopy", "-w", f"--keep-global-symbol={obj.stem}_fmi2*", str(obj)],
                       check=True)
    subprocess.run([*build, *map(str, objects), "-o", str(exe), "-lm", "-ldl"], check=True)
    work = tmp_path / "work"
    work.mkdir()
    scenario = SCENARIOS[0]
    cmd = loop_command(exe, {c: native / "fmi2" for c in LOOP_FILES}, work,
                       SSPArchive(native / "ClosedLoop.ssp").parameters(scenario), RECORDS,
                       120.0)
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr[-2000:]
    assert _compare(res.stdout, references[scenario]) == []
