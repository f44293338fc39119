"""Products keyed by the content of their inputs (racfmu.products): a second run with nothing
changed reuses them, a change of one input makes again exactly what depends on it, and a kept
file is trusted only after its checks.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import shutil
import subprocess
import sys

import pytest
from racfmu.design import pipeline
from racfmu.errors import RacfmuError
from racfmu.model import load_model
from racfmu.products import KEEP, Products, digest, source_digest
from test_cli_design import _edit


def test_a_kept_value_reads_back_and_a_tampered_one_is_refused(tmp_path, caplog):
    """store -> load is the value; an edited value (its SHA-256 no longer matches), another
    kind or key in the file, a file that is not JSON: each is ignored with one log line
    naming the file and why, and None comes back (the product is made again)."""
    p = Products(tmp_path)
    path = p.store("thing", "k" * 64, {"a": [1.0, float("inf")], "b": "x"})
    assert p.load("thing", "k" * 64) == {"a": [1.0, float("inf")], "b": "x"}
    doc = json.loads(path.read_text())
    doc["value"]["b"] = "y"
    path.write_text(json.dumps(doc))
    with caplog.at_level(logging.WARNING, logger="racfmu.products"):
        assert p.load("thing", "k" * 64) is None
    assert str(path) in caplog.text and "SHA-256" in caplog.text
    other = p.store("other", "k" * 64, 1)
    shutil.copy(other, path)  # a file that says it was made for something else
    assert p.load("thing", "k" * 64) is None
    assert "made for 'other'" in caplog.text
    path.write_text("{not json")
    assert p.load("thing", "k" * 64) is None
    assert Products(tmp_path, force=True).load("other", "k" * 64) is None
    assert Products(None).load("other", "k" * 64) is None


def test_the_folder_keeps_the_newest_few_of_each_kind(tmp_path):
    p = Products(tmp_path)
    for i in range(KEEP + 3):
        p.store("thing", digest(i), i)
    assert len(list(tmp_path.glob("thing-*.json"))) == KEEP
    assert p.load("thing", digest(KEEP + 2)) == KEEP + 2


def test_keys_follow_the_content(tmp_path):
    """digest: the same data gives the same key, a number's last bit another; a source
    digest changes with a file's content and refuses a pattern matching nothing."""
    assert digest({"a": 1.0, "b": [1, 2]}) == digest({"b": [1, 2], "a": 1.0})
    assert digest(0.1 + 0.2) != digest(0.3)
    (tmp_path / "m.py").write_text("x = 1\n")
    before = source_digest((tmp_path,))
    (tmp_path / "m.py").write_text("x = 2\n")
    assert source_digest((tmp_path,)) != before
    with pytest.raises(RacfmuError, match="no source file matches"):
        source_digest(("no_such_room/*.py",))


def test_the_design_is_made_again_exactly_when_an_input_changes(tmp_path, model_copy,
                                                               monkeypatch):
    """Each input of the design in turn: the same model again is reused (the same
    document); a comment in design.toml changes no number and is reused; q_P in
    design.toml, a number of plant.toml and the design's source each make it again."""
    p = Products(tmp_path / "cache")

    def design() -> tuple[str, str]:
        d = pipeline.designed(load_model(model_copy), products=p)
        return p.said[-1], json.dumps(d.to_json(), sort_keys=True)

    said, first = design()
    assert ": made in" in said
    said, again = design()
    assert said.endswith("reused (inputs unchanged)") and again == first
    with (model_copy / "design.toml").open("a") as fh:
        fh.write("# a note of the user's\n")
    assert design()[0].endswith("reused (inputs unchanged)")
    _edit(model_copy / "design.toml", "q_P = 1.0", "q_P = 2.0")
    assert ": made in" in design()[0]
    assert design()[0].endswith("reused (inputs unchanged)")
    _edit(model_copy / "plant.toml", "theta_p = [0.1, 0.2]", "theta_p = [0.1, 0.25]")
    assert ": made in" in design()[0]
    code = tmp_path / "code"
    code.mkdir()
    (code / "extra.py").write_text("x = 1\n")
    monkeypatch.setattr(pipeline, "DESIGN_SOURCES", (*pipeline.DESIGN_SOURCES, code))
    assert ": made in" in design()[0]
    assert design()[0].endswith("reused (inputs unchanged)")
    (code / "extra.py").write_text("x = 2\n")
    assert ": made in" in design()[0]


def test_a_kept_design_that_does_not_check_is_made_again(tmp_path, caplog):
    """A kept design whose document was edited consistently (its SHA-256 recomputed, so
    only Design.from_json can tell): refused with the key it names, and made again."""
    from racfmu import products as products_mod

    model = load_model()
    p = Products(tmp_path)
    pipeline.designed(model, products=p)
    path = p.path("design", pipeline.design_key(model))
    doc = json.loads(path.read_text())
    doc["value"]["fmu"]["Kx"] = [0.0, 0.0, 0.0, 0.0]
    doc["sha256"] = __import__("hashlib").sha256(
        products_mod.canonical(doc["value"]).encode()).hexdigest()
    path.write_text(json.dumps(doc))
    with caplog.at_level(logging.WARNING, logger="racfmu.products"):
        d = pipeline.designed(model, products=p)
    assert "fmu.Kx: expected" in caplog.text and ": made in" in p.said[-1]
    assert d.fmu.Kx.tolist() != [0.0] * 4


def test_racfmu_design_says_what_it_reused(tmp_path, model_copy):
    """racfmu design from a folder with a build/: the first run makes and keeps the design,
    the second says it reused it and prints the same, --force makes it again."""
    (tmp_path / "build").mkdir()

    def run(*extra: str) -> subprocess.CompletedProcess:
        return subprocess.run([sys.executable, "-m", "racfmu.cli", "design", str(model_copy),
                               "--json", *extra], capture_output=True, text=True, timeout=300,
                              cwd=tmp_path)

    first, second, forced = run(), run(), run("--force")
    assert "made in" in first.stderr and "kept in build/cache" in first.stderr, first.stderr
    assert "reused (inputs unchanged)" in second.stderr
    assert second.stdout == first.stdout
    assert "made in" in forced.stderr and "(--force)" in forced.stderr
    assert list((tmp_path / "build" / "cache").glob("design-*.json"))


def test_the_margins_read_back_as_they_were_made(model, design):
    """The margins kept as data (predicted only: no co-simulation) read back to the same
    report rows and JSON; a damaged one is refused naming the field."""
    from racfmu.study.cosim_margins import (
        margins,
        margins_from_json,
        margins_to_data,
        report_rows,
        to_json,
    )

    m = margins(model, design.fmu, ("mrac", "l1"))
    back = margins_from_json(json.loads(json.dumps(margins_to_data(m))))
    assert report_rows(back) == report_rows(m)
    assert json.dumps(to_json(back, (0.5, 1.0), 1.0), sort_keys=True) == \
        json.dumps(to_json(m, (0.5, 1.0), 1.0), sort_keys=True)  # (nan as nan)
    bad = margins_to_data(m)
    bad["mrac"]["h_max"] = {"gauss-seidel": "fast"}
    with pytest.raises(ValueError, match="mrac.h_max"):
        margins_from_json(bad)
    assert dataclasses.is_dataclass(back["mrac"])


def test_the_run_cache_keeps_this_study_and_one_study_back(tmp_path):
    """runcache.prune: every entry of the current keys stays, whatever its age; of the
    others only the newest ``others``; files that are not entries are never touched."""
    import os

    from racfmu.study import runcache

    for i in range(10):
        p = runcache.entry_path(tmp_path, f"k{i}")
        p.write_bytes(b"x")
        os.utime(p, (1000 + i, 1000 + i))  # k9 the newest
    (tmp_path / "planted.pkl").write_bytes(b"never opened")
    assert runcache.prune(tmp_path, {"k0", "k1"}, 3) == 5
    left = sorted(p.stem for p in tmp_path.glob("*.npz"))
    assert left == ["k0", "k1", "k7", "k8", "k9"]
    assert (tmp_path / "planted.pkl").is_file()
    assert runcache.prune(tmp_path / "none", set(), 0) == 0
