"""The FMI standard's own tools on every FMU we ship: fmusim and FMI Library.

fmusim 0.0.39 is the Modelica Association's reference simulator; FMI Library (FMIL) is the
C importer behind many FMI tools, with a strict modelDescription parser. Nobody here wrote
either: their source is test data beside the clone (../shared/tools, as their authors
publish it), built under build/tools by the build scripts there. What they found on our
FMUs before, and what each test holds:

- fmusim reads every Float64 variable after initialization, the independent variable
  ``time`` included (FMI 3.0 section 2.4.7.4): every FMI 3.0 FMU stopped at that read;
- fmusim steps by (k+1)h - kh, which differs from h by one ulp in most steps: the closed
  loop under it equals fmpy's run of the same container FMU;
- FMIL's FMI 3.0 parser refused ``max="INF"`` and ``start="INF"`` (see
  tests/c_host/fmil_host.c).

Each FMU runs with fmusim's defaults and must give exit 0 and not one warning or error.
"""

from __future__ import annotations

import csv
import os
import shutil
import site
import subprocess
import zipfile
from pathlib import Path

import pytest
from shared_data import TOOLS, need

ROOT = Path(__file__).resolve().parents[1]
#: The rows fmusim records of the 120 s default experiment at 1 ms: t = 0 to 119.999 (it
#: writes no row at the stop time itself: its own behaviour, the last step is taken)
FMUSIM_ROWS = 120_000
#: Where the tools are built (kept between runs: their source does not change).
TOOLS_OUT = ROOT / "build" / "tools"


def _shipped(built: Path) -> list[Path]:
    """Every FMU we ship: native FMI 2.0 and 3.0, pythonfmu, both containers."""
    native = built / "native"
    return (sorted((native / "fmi2").glob("*.fmu")) + sorted((native / "fmi3").glob("*.fmu"))
            + sorted(p for p in built.glob("*.fmu") if p.stem != "ClosedLoop")
            + [built / "ClosedLoop.fmu", native / "ClosedLoop.fmu"])


def _label(fmu: Path) -> str:
    parent = fmu.parent.name
    return f"{'pythonfmu' if parent.startswith('fmus') else parent}-{fmu.stem}"


@pytest.fixture(scope="session")
def fmusim() -> Path:
    """fmusim 0.0.39 built from ../shared/tools/fmusim (once; kept under build/tools)."""
    script = need(TOOLS / "build-fmusim.sh")
    exe = TOOLS_OUT / "fmusim"
    if not exe.is_file():
        res = subprocess.run(["bash", str(script), str(TOOLS_OUT)], capture_output=True,
                             text=True, timeout=900)
        assert res.returncode == 0, res.stdout + res.stderr
    return exe


def _run(fmusim: Path, fmu: Path, out: Path, *extra: str, env: dict[str, str] | None = None
         ) -> subprocess.CompletedProcess:
    return subprocess.run([str(fmusim), "--log-level", "warning", "--logging-on",
                           "--output-file", str(out), *extra, str(fmu)],
                          capture_output=True, text=True, timeout=1800, env=env)


def test_fmusim_runs_every_fmu_we_ship_clean(tmp_path, built, fmusim):
    """fmusim with its defaults (the DefaultExperiment: 120 s at 1 ms; every variable
    recorded and so read with its type's getter, ``time`` included in FMI 3.0): exit 0,
    no warning, no error, and a row per communication point before the stop time."""
    bad = {}
    for fmu in _shipped(built):
        assert fmu.is_file(), fmu
        out = tmp_path / f"{_label(fmu)}.csv"
        res = _run(fmusim, fmu, out)
        said = (res.stdout + res.stderr).strip()
        if res.returncode != 0 or said:
            bad[_label(fmu)] = f"exit {res.returncode}: {said[:600]}"
            continue
        with out.open() as f:
            rows = sum(1 for _ in f) - 1
        if rows != FMUSIM_ROWS:
            bad[_label(fmu)] = f"{rows} rows, expected {FMUSIM_ROWS}"
    assert bad == {}


@pytest.mark.parametrize("family", ["pythonfmu", "native"])
def test_the_container_under_fmusim_equals_fmpy(tmp_path, built, fmusim, family):
    """The closed loop (ClosedLoop.fmu, 120 s at 1 ms) under fmusim, whose steps differ
    from h by an ulp in most steps, and under fmpy's simulate_fmu (steps of exactly h):
    every value of every row equal at the 16 digits fmusim writes (%.16g)."""
    from fmpy import simulate_fmu

    fmu = built / "ClosedLoop.fmu" if family == "pythonfmu" else \
        built / "native" / "ClosedLoop.fmu"
    out = tmp_path / "fmusim.csv"
    res = _run(fmusim, fmu, out)
    assert res.returncode == 0 and not (res.stdout + res.stderr).strip(), res.stderr
    with out.open() as f:
        rows = list(csv.reader(f))
    names = [n.strip('"') for n in rows[0]]
    ref = simulate_fmu(str(fmu), stop_time=120.0, step_size=1e-3, output_interval=1e-3,
                       output=names[1:])
    assert len(rows) - 1 == FMUSIM_ROWS and len(ref) == FMUSIM_ROWS + 1
    differ = 0
    for k, row in enumerate(rows[1:]):
        want = [f"{float(ref[n][k]):.16g}" for n in names]
        differ += row != want
    assert differ == 0, f"{differ} of {len(ref)} rows differ"


def test_pythonfmu_fmus_start_in_an_empty_environment(tmp_path, built, fmusim):
    """fmusim started with ``env -i`` and PYTHONPATH alone (the packages the FMU imports):
    the embedded interpreter gets the home the FMU was built with, not the system
    Python's that /usr/bin/python3 on PATH would give it ("No module named 'math'")."""
    paths = [*site.getsitepackages(), str(ROOT / "fmu_src")]
    env = {"PATH": "/usr/bin:/bin", "PYTHONPATH": os.pathsep.join(paths)}
    for fmu in [p for p in built.glob("*.fmu")]:
        res = _run(fmusim, fmu, tmp_path / f"{fmu.stem}.csv", "--stop-time", "0.1", env=env)
        assert res.returncode == 0 and not (res.stdout + res.stderr).strip(), \
            (fmu.name, res.stdout + res.stderr)


# ------------------------------------------------------------------ FMI Library
#: FMIL's generated variable-name parsers, which its Linux build needs and the published
#: source in ../shared/tools/fmil lacks (src/XML/src-gen; its build script stops at
#: "Cannot find source file ... fmi3_xml_variable_name_parser.tab.c"): made here with
#: bison and flex, with the commands of FMIL's own Config.cmake/fmixml.cmake
def _generate_parsers(src: Path) -> None:
    xml = src / "src" / "XML"
    for v in (1, 2, 3):
        gen = xml / "src-gen" / f"FMI{v}"
        gen.mkdir(parents=True, exist_ok=True)
        for cmd in (["bison", "--no-lines", f"-Dapi.prefix=yyfmi{v}", "-d",
                     str(xml / "src" / f"FMI{v}" / f"fmi{v}_xml_variable_name_parser.y")],
                    ["flex", "--noline", f"--header-file=fmi{v}_xml_variable_name_lex.h",
                     f"-Pyyfmi{v}",
                     str(xml / "src" / f"FMI{v}" / f"fmi{v}_xml_variable_name_scan.l")]):
            res = subprocess.run(cmd, cwd=gen, capture_output=True, text=True, timeout=300)
            assert res.returncode == 0, res.stderr


@pytest.fixture(scope="session")
def fmil_host(tmp_path_factory) -> Path:
    """FMIL (static, the flags of ../shared/tools/build-fmil.sh) built once under
    build/tools, and tests/c_host/fmil_host.c linked against it."""
    need(TOOLS / "fmil")
    lib = TOOLS_OUT / "fmil" / "lib" / "libfmilib.a"
    if not lib.is_file():
        src = TOOLS_OUT / "fmil-src"
        shutil.rmtree(src, ignore_errors=True)
        shutil.copytree(TOOLS / "fmil", src)
        for d in [src, *src.rglob("*")]:  # (the shared copy is read-only)
            d.chmod(d.stat().st_mode | 0o200)
        _generate_parsers(src)
        for cmd in (["cmake", "-S", str(src), "-B", str(TOOLS_OUT / "fmil-build"),
                     "-DCMAKE_BUILD_TYPE=Release", f"-DCMAKE_INSTALL_PREFIX={TOOLS_OUT / 'fmil'}",
                     "-DFMILIB_BUILD_TESTS=OFF", "-DFMILIB_GENERATE_DOXYGEN_DOC=OFF"],
                    ["cmake", "--build", str(TOOLS_OUT / "fmil-build"), "-j2", "--target",
                     "install"]):
            res = subprocess.run(cmd, capture_output=True, text=True, timeout=1800)
            assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-3000:]
    exe = tmp_path_factory.mktemp("fmil") / "fmil_host"
    res = subprocess.run(["gcc", "-std=c99", "-Wall", "-Werror", "-Wno-unused-function", "-O1",
                          f"-I{TOOLS_OUT / 'fmil' / 'include'}",
                          str(ROOT / "tests" / "c_host" / "fmil_host.c"), str(lib), "-ldl",
                          "-lm", "-o", str(exe)], capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    return exe


def test_fmil_parses_and_runs_every_fmu_we_ship(tmp_path, built, fmil_host):
    """FMIL parses each FMU with its log at the most verbose level and runs it alone (1000
    steps, every Real / Float64 read at each point, ``time`` included): not one warning
    or error from FMIL or the FMU.

    FMIL's FMI 3.0 parser refuses INF in any attribute (a valid xs:double; its bounds
    check stops at the largest double). The five variables whose default is "none"
    (t_fail, u_limit, u_rate_limit, u_max, u_rate_max) start at the largest double, no
    bound is infinite, and this holds for both families.
    """
    results = {}
    for fmu in _shipped(built):
        unzip = tmp_path / _label(fmu)
        unzip.mkdir()
        with zipfile.ZipFile(fmu) as z:
            md = z.read("modelDescription.xml").decode()
        assert "INF" not in md, _label(fmu)
        res = subprocess.run([str(fmil_host), str(fmu), str(unzip), "1000"],
                             capture_output=True, text=True, timeout=900)
        lines = [ln for ln in res.stdout.splitlines()
                 if not any(w in ln for w in (" INFO]", " VERBOSE]", " DEBUG]"))]
        results[_label(fmu)] = (res.returncode, lines)
    unclean = {k: lines for k, (rc, lines) in results.items()
               if rc != 0 or lines[-1] != "fmil_host: 0 warnings, 0 errors"}
    assert unclean == {}
