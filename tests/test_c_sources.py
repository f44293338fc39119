"""All the C in one place (fmu_src/c), readable and compilable on its own from a clean
checkout, with its generated tables committed and kept current.

The committed tables are compared with what the generator writes for a build of the shipped
model: a change of an interface table (racfmu.fmi.interface) without ``make c-tables``
fails here, as does a table edited by hand.
"""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import pytest
from racfmu.export.build import c_tables
from racfmu.export.toolchain import fmi_headers_dir
from racfmu.files import C_SRC

ROOT = Path(__file__).resolve().parents[1]
BUILD = ROOT / "build"
ROLES = ("fmi", "models", "shim", "loop")


def syntax_check(path: Path, root: Path = C_SRC) -> subprocess.CompletedProcess[str]:
    """``gcc -fsyntax-only`` on one C file as fmu_src/c/README.md says (no build folder)."""
    rel = path.relative_to(root)
    model = rel.parent if rel.parts[0] == "models" and len(rel.parts) == 3 else \
        Path("models/controller")
    cc = shutil.which("gcc") or shutil.which("cc")
    assert cc, "a C compiler"
    return subprocess.run([cc, "-fsyntax-only", "-Wall", "-Wextra", "-Werror", "-std=c99",
                           "-I", "fmi", "-I", "models", "-I", str(model),
                           "-I", str(fmi_headers_dir()), str(rel)],
                          cwd=root, capture_output=True, text=True)


def test_the_c_is_in_one_place_by_role():
    tracked = subprocess.run(["git", "ls-files", "*.c", "*.h"], cwd=ROOT, capture_output=True,
                             text=True, check=True).stdout.split()
    product = [f for f in tracked if not f.startswith("tests/")]
    assert product and all(f.startswith("fmu_src/c/") for f in product), product
    assert {Path(f).relative_to("fmu_src/c").parts[0] for f in product} == set(ROLES)


def test_the_readme_names_every_c_file():
    readme = (C_SRC / "README.md").read_text()
    for f in sorted(C_SRC.rglob("*.[ch]")):
        rel = f.relative_to(C_SRC)
        named = str(rel) if rel.parts[0] != "models" or len(rel.parts) < 3 else \
            f"{rel.parts[1]}/{rel.name}"
        assert f"`{named}`" in readme or f"`{rel.name}`" in readme or \
            rel.name == "model_vars.h" and "`<model>/model_vars.h`" in readme, rel


@pytest.mark.parametrize("path", sorted(C_SRC.rglob("*.c")), ids=lambda p: p.name)
def test_each_c_file_compiles_on_its_own(path):
    res = syntax_check(path)
    assert res.returncode == 0, res.stderr[-2000:]


def test_the_check_fails_without_a_committed_table(tmp_path):
    """The syntax check is not vacuous: without its committed model_vars.h the plant does
    not compile."""
    copy = tmp_path / "c"
    shutil.copytree(C_SRC, copy)
    (copy / "models" / "plant" / "model_vars.h").unlink()
    res = syntax_check(copy / "models" / "plant" / "plant.c", copy)
    assert res.returncode != 0 and "model_vars.h" in res.stderr


def test_the_committed_tables_are_the_generators_output():
    tables = c_tables(BUILD)
    assert len(tables) == 4
    for path, text in tables.items():
        assert path.read_text() == text, f"{path}: differs from the generator (make c-tables)"
