"""pythonfmu 0.7.0's exit-time double release, and the build step that removes it.

Not an equation of the paper: this is what keeps a host process that loaded
our FMUs from aborting at exit (seen on CI as ``corrupted double-linked list``
after ``racfmu check``). The unit tests work on pythonfmu's own shipped
binary; the valgrind tests load a real FMU in a fresh process and show the
invalid read with pythonfmu's binary and its absence with ours.
"""

from __future__ import annotations

import re
import shutil
import struct
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest
import pythonfmu
from chost import host_env, run_plant
from racfmu.errors import RacfmuError
from racfmu.export.check import binary_problems
from racfmu.export.elfpatch import drop_exit_hook, find_exit_hook

PYTHONFMU_SO = (Path(pythonfmu.__file__).parent / "resources" / "binaries" / "linux64"
                / "libpythonfmu-export.so")


@pytest.fixture(scope="module")
def original() -> bytes:
    return PYTHONFMU_SO.read_bytes()


def test_shipped_binary_has_the_hook_in_its_last_fini_slot(original):
    hook = find_exit_hook(original)
    assert hook is not None
    assert (hook.slot, hook.slots) == (1, 2)
    (size,) = struct.unpack_from("<Q", original, hook.size_offset)
    assert size == 16


def test_drop_changes_one_word_and_is_idempotent(original):
    patched = drop_exit_hook(original)
    assert len(patched) == len(original)
    changed = [i for i, (a, b) in enumerate(zip(original, patched, strict=True)) if a != b]
    hook = find_exit_hook(original)
    assert changed and all(hook.size_offset <= i < hook.size_offset + 8 for i in changed)
    assert struct.unpack_from("<Q", patched, hook.size_offset) == (8,)
    assert find_exit_hook(patched) is None
    assert drop_exit_hook(patched) == patched


def test_non_elf_input_is_a_clear_error():
    with pytest.raises(RacfmuError, match="ELF"):
        find_exit_hook(b"MZ this is not an ELF file" + bytes(64))


def _with_binary(fmu: Path, so: bytes, dest: Path) -> Path:
    with zipfile.ZipFile(fmu) as zin, zipfile.ZipFile(dest, "w", zipfile.ZIP_DEFLATED) as zout:
        for item in zin.infolist():
            data = zin.read(item.filename)
            if item.filename.startswith("binaries/linux64/") and "_pythonfmu" in item.filename:
                data = so  # pythonfmu's binary, behind our own (racfmu.export.shim)
            zout.writestr(item, data)
    return dest


def test_built_fmus_and_ssp_carry_no_hook(built):
    for name in ("RobustAdaptiveController.fmu", "AircraftShortPeriod.fmu", "PitchCommand.fmu",
                 "ClosedLoop.fmu", "ClosedLoop.ssp"):
        assert binary_problems(built / name) == [], name


def test_check_reports_an_unpatched_binary(built, tmp_path, original):
    bad = _with_binary(built / "PitchCommand.fmu", original, tmp_path / "PitchCommand.fmu")
    problems = binary_problems(bad)
    assert len(problems) == 1
    assert "PitchCommand_pythonfmu.so: runs pythonfmu's exit hook" in problems[0]


_LOAD_AND_EXIT = """
import sys
from fmpy import simulate_fmu
simulate_fmu(sys.argv[1], stop_time=0.05, output_interval=0.01)
"""


def _valgrind_errors_in(fmu: Path, tmp_path: Path) -> list[str]:
    """Valgrind error headers whose stack runs through the FMU's binary."""
    script = tmp_path / "load_and_exit.py"
    script.write_text(_LOAD_AND_EXIT)
    res = subprocess.run(
        ["valgrind", "--error-limit=no", sys.executable, str(script), str(fmu)],
        capture_output=True, text=True, timeout=600,
    )
    assert res.returncode == 0, res.stderr[-2000:]
    so_name = fmu.stem + "_pythonfmu.so"
    blocks: list[list[str]] = [[]]
    for line in res.stderr.splitlines():
        text = re.sub(r"^==\d+== ?", "", line)
        if text.strip():
            blocks[-1].append(text)
        elif blocks[-1]:
            blocks.append([])
    return [b[0] for b in blocks
            if b and b[0].startswith("Invalid") and any(so_name in x for x in b)]


valgrind = pytest.mark.skipif(shutil.which("valgrind") is None, reason="valgrind not installed")


@valgrind
def test_valgrind_sees_the_double_release_with_pythonfmus_binary(built, tmp_path, original):
    bad = _with_binary(built / "PitchCommand.fmu", original, tmp_path / "PitchCommand.fmu")
    errors = _valgrind_errors_in(bad, tmp_path)
    assert any("Invalid read" in e for e in errors), errors


@valgrind
def test_valgrind_sees_no_invalid_access_with_our_binary(built, tmp_path):
    assert _valgrind_errors_in(built / "PitchCommand.fmu", tmp_path) == []


def test_c_host_exits_cleanly_with_our_binary_whatever_the_heap_layout(built, c_host, tmp_path):
    """In a host with no Python of its own, pythonfmu's binary aborts the host at exit
    ('free(): corrupted unsorted chunks', as reported at
    github.com/NTNU-IHB/PythonFMU/issues/228): with this test's
    five runs all five aborted, but from a shell a 64-character unzip path once did not.
    It depends on the heap layout, so the abort itself is not asserted (valgrind above is
    the deterministic check). Ours must exit 0 at every layout: unzip paths of several
    lengths, each a fresh process."""
    fmu = built / "AircraftShortPeriod.fmu"
    outputs = set()
    for n in (1, 7, 23, 41, 64):
        res, _, _ = run_plant(c_host, fmu, tmp_path / ("d" * n), host_env(), stop=0.1)
        assert res.returncode == 0, (n, res.returncode, res.stderr[-2000:])
        assert res.stdout.count("\n") == 102
        outputs.add(res.stdout)
    assert len(outputs) == 1
