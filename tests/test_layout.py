"""The house a newcomer can walk.

The import graph of ``racfmu`` (every import, the function-local ones too) has no circle,
and every import between rooms goes down the floors of :data:`FLOORS` (the picture in
docs/development.md).

No module imports another module's private name (``from racfmu.x import _y``): what is
shared across modules is public and documented there. The design lives by topic (lqr,
hinf, certificate, pipeline) and ``racfmu.design`` only re-exports; the campaign by stage
(spec, store, runner, campaign_report).
"""

from __future__ import annotations

import ast
import re
import subprocess
import sys
from pathlib import Path

import racfmu

PACKAGE = Path(racfmu.__file__).resolve().parent


#: The rooms of racfmu by floor: a module imports its own room or a lower floor, never up.
FLOORS = {
    0: ("racfmu", "errors", "files", "products"),
    1: ("battery",),
    2: ("values", "model", "ssp", "runtime", "templates"),
    3: ("fmi", "design"),
    4: ("cosim",),
    5: ("study", "export"),
    6: ("campaign",),
    7: ("cli",),
}
ROOM_FLOOR = {room: floor for floor, rooms in FLOORS.items() for room in rooms}


def module_name(path: Path) -> str:
    parts = list(path.relative_to(PACKAGE.parent).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def room(module: str) -> str:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else "racfmu"


def import_graph() -> dict[str, set[str]]:
    """Module -> the racfmu modules it imports (at module level or inside functions)."""
    files = {module_name(f): f for f in PACKAGE.rglob("*.py") if "slaves" not in f.parts}
    graph: dict[str, set[str]] = {m: set() for m in files}
    for mod, f in files.items():
        for node in ast.walk(ast.parse(f.read_text())):
            if isinstance(node, ast.ImportFrom) and node.module and \
                    node.module.startswith("racfmu"):
                for a in node.names:
                    sub = f"{node.module}.{a.name}"
                    graph[mod].add(sub if sub in files else node.module)
            elif isinstance(node, ast.Import):
                graph[mod].update(a.name for a in node.names if a.name in files)
        graph[mod].discard(mod)
    return graph


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    found: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        for w in sorted(graph[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                found.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return found


def test_the_import_graph_has_no_circle():
    assert cycles(import_graph()) == []


def test_the_cycle_finder_finds_a_circle():
    """The check above can fail: a two-module circle and a three-module one are found."""
    graph = {"a": {"b"}, "b": {"a"}, "c": {"d"}, "d": {"e"}, "e": {"c"}, "f": {"a"}}
    assert cycles(graph) == [["a", "b"], ["c", "d", "e"]]


def test_every_import_goes_down_the_floors():
    graph = import_graph()
    rooms = {room(m) for m in graph}
    assert rooms <= set(ROOM_FLOOR), f"a room without a floor: {rooms - set(ROOM_FLOOR)}"
    upward = [f"{m} (floor {ROOM_FLOOR[room(m)]}) -> {t} (floor {ROOM_FLOOR[room(t)]})"
              for m, targets in sorted(graph.items()) for t in sorted(targets)
              if room(t) != room(m) and ROOM_FLOOR[room(t)] > ROOM_FLOOR[room(m)]]
    assert upward == []


def test_the_build_is_in_one_place():
    """racfmu.export.build alone puts a build together: no FMU family's builder imports another's,
    the C loop is compiled by the build (not by the native family), and compilers and the
    modelDescription writer have one module each."""
    graph = import_graph()
    families = {"racfmu.export.pythonfmus", "racfmu.export.native", "racfmu.cosim.cloop"}
    for fam in families:
        assert not graph[fam] & (families - {fam}), fam
        assert "racfmu.export.build" not in graph[fam]
    assert {"racfmu.export.pythonfmus", "racfmu.export.native"} <= graph["racfmu.export.build"]
    assert "racfmu.cosim.cloop" in graph["racfmu.export.build"]
    assert "racfmu.export.model_description" in graph["racfmu.export.pythonfmus"] & \
        graph["racfmu.export.native"]
    compilers = [m for m, f in ((module_name(f), f) for f in PACKAGE.rglob("*.py"))
                 if "shutil.which(\"cc\")" in f.read_text()]
    assert compilers == ["racfmu.export.toolchain"]


def test_both_masters_are_in_cosim():
    """Both masters (and the batch engine that runs many co-simulations on dask, and where
    a Ctrl-C stops them cleanly) in cosim/;
    reproduce and campaign submit through that one engine, no process pool of their own."""
    assert {p.name for p in (PACKAGE / "cosim").iterdir() if p.suffix in (".py", ".c", ".h")} \
        == {"__init__.py", "master.py", "cloop.py", "batch.py", "interrupt.py"}
    for f in sorted(PACKAGE.rglob("*.py")):
        text = f.read_text()
        assert "ProcessPoolExecutor" not in text and "multiprocessing.Pool" not in text, f
        if f.name != "batch.py":  # (batch.py: the launcher of dask's spawned workers)
            assert "multiprocessing" not in text, f
        if f.name != "batch.py":
            assert "LocalCluster(" not in text and ".submit(" not in text, f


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
        "__init__", "spec", "store", "runner", "campaign_report"}
    tree = ast.parse((PACKAGE / "campaign" / "__init__.py").read_text())
    assert [n for n in tree.body if isinstance(n, (ast.FunctionDef, ast.ClassDef))] == []


#: How a tracker's number reads in prose: issue or tool, a space, maybe '#', the number.
TRACKER_NUMBER = re.compile(r"\b(?:[Ii]ssues?|[Tt]ools?)\s+#?\d+")


def test_no_file_names_a_tracker_number():
    """The issues are not in the repository: a docstring or a comment says the reason or
    the finding, never the issue's number (a reader cannot look it up). Every file git
    tracks is read, the test data aside; another project's issue is cited by its address."""
    root = PACKAGE.parents[1]
    files = subprocess.run(["git", "ls-files"], cwd=root, capture_output=True, text=True,
                           check=True).stdout.split()
    hits = []
    for name in files:
        if name.startswith("tests/data/"):
            continue
        try:
            text = (root / name).read_text(encoding="utf-8")
        except (UnicodeDecodeError, FileNotFoundError):
            continue  # (binary files, images)
        for n, line in enumerate(text.splitlines(), 1):
            if TRACKER_NUMBER.search(line):
                hits.append(f"{name}:{n}: {line.strip()[:100]}")
    assert hits == []


def test_the_tracker_number_pattern_finds_what_it_must():
    for word, number in (("(issue", "24)"), ("Issue", "19, item 7"), ("tool", "#11"),
                         ("issues", "19 and 20")):
        assert TRACKER_NUMBER.search(f"{word} {number}"), word
    for fine in ("github.com/NTNU-IHB/PythonFMU/issues/228", "the tool-chain", "an issue"):
        assert not TRACKER_NUMBER.search(fine), fine


def test_the_c_is_in_the_house_style():
    """Every C file git tracks is as clang-format makes it with the repository's
    .clang-format (``make format`` applies it): one layout to read, whoever wrote it."""
    root = PACKAGE.parents[1]
    files = subprocess.run(["git", "ls-files", "*.c", "*.h"], cwd=root, capture_output=True,
                           text=True, check=True).stdout.split()
    assert len(files) > 10
    exe = Path(sys.executable).parent / "clang-format"  # (a dev dependency: pyproject.toml)
    res = subprocess.run([str(exe), "--style=file", "--dry-run", "-Werror", *files],
                         cwd=root, capture_output=True, text=True)
    assert res.returncode == 0, res.stderr[-3000:]


def test_the_style_check_sees_a_misformatted_file(tmp_path):
    root = PACKAGE.parents[1]
    (tmp_path / ".clang-format").write_bytes((root / ".clang-format").read_bytes())
    (tmp_path / "a.c").write_text("int  f( int x ){return x;}\n")
    exe = Path(sys.executable).parent / "clang-format"
    res = subprocess.run([str(exe), "--style=file", "--dry-run", "-Werror", "a.c"],
                         cwd=tmp_path, capture_output=True, text=True)
    assert res.returncode != 0 and "a.c" in res.stderr


def test_the_cli_is_thin():
    """cli.py parses arguments and hands each command to one library function: no command
    body over 30 lines, 300 lines in all (FMPy's cli.py, the model, is 213)."""
    path = PACKAGE / "cli.py"
    assert len(path.read_text().splitlines()) <= 300
    tree = ast.parse(path.read_text())
    cmds = [n for n in tree.body if isinstance(n, ast.FunctionDef) and n.name.startswith("cmd_")]
    assert {c.name for c in cmds} == {"cmd_design", "cmd_build", "cmd_simulate", "cmd_campaign",
                                      "cmd_reproduce", "cmd_margins", "cmd_check"}
    for c in cmds:
        assert c.end_lineno - c.lineno + 1 <= 30, c.name
