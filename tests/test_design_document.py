"""The design as one type and its JSON edge (racfmu.design.document, racfmu.runtime.fmu_design).

A design is a ``Design`` from run_design to the report; JSON appears only where a file is
written or read, and what is read is checked key by key before anything trusts it.
"""

from __future__ import annotations

import ast
import copy
import json
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest
from racfmu.design import Design, summary_text
from racfmu.errors import RacfmuError
from racfmu.runtime.fmu_design import KEYS, FmuDesign

ROOT = Path(__file__).resolve().parents[1]


def _text(doc: dict) -> str:
    return json.dumps(doc, sort_keys=True)


def test_the_document_reads_back_to_the_same_design(design):
    """to_json -> from_json -> to_json is the identity, to the last bit of every number, and
    what racfmu design prints from the read design is what it prints from the computed one
    (a field that to_json drops or from_json maps to another would differ)."""
    doc = design.to_json()
    again = Design.from_json(json.loads(json.dumps(doc)))
    assert _text(again.to_json()) == _text(doc)
    assert summary_text(again) == summary_text(design)
    np.testing.assert_array_equal(again.Am, design.Am)
    np.testing.assert_array_equal(again.theorem1.P, design.theorem1.P)
    assert again.fmu.regressor == design.fmu.regressor
    assert again.Lambda_range == design.Lambda_range


def test_the_cli_prints_the_document_a_build_reads(tmp_path):
    """racfmu design --json writes a document that Design.read accepts; its fmu block has
    the keys of FmuDesign in order."""
    res = subprocess.run([sys.executable, "-m", "racfmu.cli", "design", "--json"],
                         capture_output=True, text=True, timeout=300, check=True)
    (tmp_path / "d.json").write_text(res.stdout)
    d = Design.read(tmp_path / "d.json")
    doc = json.loads(res.stdout)
    assert (doc["kind"], doc["version"]) == ("racfmu design", 1)
    assert tuple(doc["fmu"]) == KEYS
    assert _text(d.to_json()) == _text(doc)


@pytest.mark.parametrize("edit,match", [
    (lambda d: d.pop("kind"), "expected the output of 'racfmu design --json' .*got no kind"),
    (lambda d: d.__setitem__("kind", "racfmu campaign"), "got 'racfmu campaign'"),
    (lambda d: d.__setitem__("version", 0), "version: expected 1, got 0"),
    (lambda d: d["paper"]["theorem1_as_printed"].pop("nu"),
     "paper.theorem1_as_printed.nu: expected a number, got no such key"),
    (lambda d: d.__setitem__("Kx", "fast"), "Kx: expected a vector of finite numbers, got 'fast'"),
    (lambda d: d.__setitem__("Am", [[1.0, float("nan")]]), "Am: expected a matrix"),
    (lambda d: d["certificate"].__setitem__("stable", 1), "certificate.stable: expected true"),
    (lambda d: d.__setitem__("Lambda_range", [0.5]), "Lambda_range: expected \\[Lambda_min"),
    (lambda d: d["fmu"].__setitem__("h_max", [1e-3] * 4), "fmu.h_max: expected 5 positive"),
    (lambda d: d["fmu"].__setitem__("regressor", [[7, 2]]), "fmu.regressor\\[1\\]: expected"),
    (lambda d: d["fmu"].__setitem__("Krc_source", 3), "fmu.Krc_source: expected a string"),
    (lambda d: d["fmu"].__setitem__("l1_As", np.eye(4).tolist()), "fmu.l1_As"),
])
def test_a_bad_document_is_refused_naming_the_key(design, edit, match):
    """Each broken document (from the real one, one edit) is refused with a RacfmuError that
    names the key path and what was expected."""
    doc = copy.deepcopy(design.to_json())
    edit(doc)
    with pytest.raises(RacfmuError, match=match):
        Design.from_json(doc, "d.json")


def test_the_fmu_part_is_frozen(design):
    """A Design and its FmuDesign cannot be changed after the checks: no attribute can be set,
    and the arrays are read-only (a change would bypass from_json's checks)."""
    with pytest.raises(AttributeError):
        design.fmu.q_P = 2.0  # type: ignore[misc]
    with pytest.raises(ValueError):
        design.fmu.Kx[0] = 0.0


def test_the_controller_fmu_carries_its_design_checked(built, design):
    """The controller FMU's resources/design.json is the design's fmu block, and it reads as
    an FmuDesign without the build machine's model folder (the FMU carries its model)."""
    with zipfile.ZipFile(built / "RobustAdaptiveController.fmu") as z:
        doc = json.loads(z.read("resources/design.json"))
    bundled = FmuDesign.from_json(doc, "design.json", model_on_disk=False)
    assert _text(bundled.to_json()) == _text(design.fmu.to_json())
    doc["model_dir"] = "/nonexistent"
    FmuDesign.from_json(doc, "design.json", model_on_disk=False)
    with pytest.raises(RacfmuError, match="model_dir: expected a model folder"):
        FmuDesign.from_json(doc, "design.json")


def _annotations_named_design() -> list[str]:
    """Every parameter or return named like a design whose annotation says dict."""
    found = []
    for path in sorted((ROOT / "fmu_src" / "racfmu").rglob("*.py")):
        tree = ast.parse(path.read_text())
        for node in ast.walk(tree):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                args = [*node.args.posonlyargs, *node.args.args, *node.args.kwonlyargs]
                for a in args:
                    if "design" in a.arg and a.annotation is not None and \
                            "dict" in ast.unparse(a.annotation):
                        found.append(f"{path.name}:{node.lineno} {node.name}({a.arg})")
                if "design" in node.name and node.returns is not None and \
                        ast.unparse(node.returns).startswith("dict"):
                    found.append(f"{path.name}:{node.lineno} {node.name} -> dict")
    return found


def test_no_dict_crosses_a_module_boundary_as_a_design():
    """A design is a Design (or its FmuDesign) in every signature of racfmu: no parameter
    named design is annotated as a dict, and no function named for a design returns one."""
    assert _annotations_named_design() == []
