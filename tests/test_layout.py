"""Issue 21 (part): the house a newcomer can walk.

No module imports another module's private name (``from racfmu.x import _y``): what is
shared across modules is public and documented there. The design lives by topic (lqr,
hinf, certificate, pipeline) and ``racfmu.design`` only re-exports; the campaign by stage
(spec, store, runner, report).
"""

from __future__ import annotations

import ast
from pathlib import Path

import racfmu

PACKAGE = Path(racfmu.__file__).resolve().parent


def _imports(path: Path):
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.module and \
                node.module.startswith("racfmu"):
            yield node


def test_no_private_name_is_imported_across_modules():
    offenders = []
    for f in sorted(PACKAGE.rglob("*.py")):
        for node in _imports(f):
            private = [a.name for a in node.names
                       if a.name.startswith("_") and not a.name.startswith("__")]
            if private:
                offenders.append(f"{f.relative_to(PACKAGE)}: from {node.module} import "
                                 f"{', '.join(private)}")
    assert offenders == []


def test_design_init_only_re_exports():
    """racfmu/design/__init__.py defines nothing: every name comes from a topic module."""
    tree = ast.parse((PACKAGE / "design" / "__init__.py").read_text())
    defined = [n.name for n in tree.body if isinstance(n, (ast.FunctionDef, ast.ClassDef))]
    assert defined == []
    import racfmu.design as design

    for name in design.__all__:
        obj = getattr(design, name)
        assert getattr(obj, "__module__", "").startswith(("racfmu.design.", "racfmu.runtime.")), \
            name


def test_campaign_by_stage():
    assert {p.stem for p in (PACKAGE / "campaign").glob("*.py")} == {
        "__init__", "spec", "store", "runner", "report"}
    tree = ast.parse((PACKAGE / "campaign" / "__init__.py").read_text())
    assert [n for n in tree.body if isinstance(n, (ast.FunctionDef, ast.ClassDef))] == []
