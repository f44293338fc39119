"""``make mutation`` is incremental on tests/mutation/baseline.json: it reruns only the
mutants of functions whose source changed since the baseline was recorded. A baseline that
lags the code makes the next ``make mutation`` rerun those mutants (the design part: about
40 min), so it must not land: every function of every mutated file has, here, the source it
had when the baseline was recorded (mutmut's own hash of each function's AST).
"""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _runner():
    spec = importlib.util.spec_from_file_location("mutation_run", ROOT / "tests" / "mutation"
                                                  / "run.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_the_mutation_baseline_covers_the_code_as_it_is():
    run = _runner()
    problems = run.stale(json.loads(run.BASELINE.read_text()))
    assert not problems, ("tests/mutation/baseline.json is stale: run make mutation and "
                          "commit it with the change:\n  " + "\n  ".join(problems[:40]))


def test_a_changed_function_makes_the_baseline_stale(tmp_path, monkeypatch):
    """The check itself: one function's body edited, one function added, one file more in a
    part: each named; the baseline as it is recorded then covers none of them."""
    run = _runner()
    src = tmp_path / "fmu_src" / "racfmu" / "runtime"
    src.mkdir(parents=True)
    (src / "m.py").write_text("def f(x):\n    return x + 1\n\n\ndef g(x):\n    return 2 * x\n")
    monkeypatch.setattr(run, "ROOT", tmp_path)
    monkeypatch.setattr(run, "PARTS", {"p": (["src/racfmu/runtime/*"], [])})
    base = {"p": {"tests": "", "files": {"src/racfmu/runtime/m.py": {
        "exit_code_by_key": {}, "hash_by_function_name": {},
        "functions": run.function_hashes((src / "m.py").read_text())}}}}
    assert run.stale(base) == []
    (src / "m.py").write_text("def f(x):\n    '''now documented'''\n    return x + 1\n\n\n"
                              "def g(x):\n    return 2 * x  # (a comment is not code)\n\n\n"
                              "def h():\n    return 0\n")
    (src / "n.py").write_text("def k():\n    return 1\n")
    assert run.stale(base) == [
        "p: src/racfmu/runtime/n.py: not in the baseline",
        "p: src/racfmu/runtime/m.py: f changed since the baseline",
        "p: src/racfmu/runtime/m.py: h added since the baseline"]
