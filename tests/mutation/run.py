"""``make mutation``: mutmut over the equations, certificates, metrics and verdict rules.

mutmut (https://github.com/boxed/mutmut) derives module names from file paths and only knows
the ``src/`` layout, so this script stages a copy of the package as ``build/mutation/src/racfmu``
(with ``tests/`` and ``models/``), writes mutmut's configuration there and runs ``mutmut run``.
It then prints ``killed K of N mutants``, the survivors explained as equivalent in
``tests/mutation/equivalent.toml`` and those that are not (exit status 1 if any).

Incremental by default (``make mutation``): ``tests/mutation/baseline.json`` records, per part
and per mutated file, mutmut's own per-file results (each mutant's exit code and a hash of
each function's source). They are put back before ``mutmut run``, so mutmut reruns only the
mutants of functions whose source changed since the baseline (and new ones). When a part's
test files changed, its survivors are kept as recorded (a survivor is never counted killed
that was not), and ``--rerun-survivors`` reruns them against the new tests (a new test may
kill them: the part's every test runs for each survivor, minutes for the design part). A
killed mutant stays killed until its function changes, so a test that got weaker is found by
the full run, ``--full`` (``make mutation-full``), which ignores the baseline. Every run
records the new baseline; commit it with the change (tests/test_mutation_baseline.py fails
on a baseline that lags the code).

A timeout counts as killed (the mutant made a test hang: a CI run would fail on it).
``--part NAME`` runs one part and keeps the other's recorded results (and counts them).

Usage: ``python tests/mutation/run.py [--full] [--rerun-survivors] [--record-only] [--part NAME]
[--max-children N] [--keep]``
"""

from __future__ import annotations

import argparse
import ast
import difflib
import hashlib
import json
import logging
import os
import re
import shutil
import subprocess
import sys
import time
from pathlib import Path

try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10
    import tomli as tomllib

ROOT = Path(__file__).resolve().parents[2]
STAGE = ROOT / "build" / "mutation"
EQUIVALENT = Path(__file__).with_name("equivalent.toml")
BASELINE = Path(__file__).with_name("baseline.json")

#: What is mutated, in two parts, each with the fast tests that cover it (no FMU in them: an
#: FMU would load the unmutated package that the editable install points at). Two parts,
#: because the design calls the runtime's linear algebra: in one run every surviving runtime
#: mutant would also run every design test. mutmut mutates code in functions only: the rule
#: table RULES of study/claims.py is pinned by tests/test_verdicts.py instead, on both sides
#: of every threshold. runtime/common.py (parameter checks, step bookkeeping) is left out:
#: no equation there, and its refusals are tested through the FMUs (test_fmus, test_battery).
PARTS: dict[str, tuple[list[str], list[str]]] = {
    "runtime": (
        ["src/racfmu/runtime/core.py", "src/racfmu/runtime/plant.py",
         "src/racfmu/runtime/linear.py", "src/racfmu/runtime/command.py"],
        ["tests/test_core.py", "tests/test_runtime_checks.py",
         "tests/test_design.py::test_augmentation_eq4",
         "tests/test_design.py::test_non_hurwitz_Am_is_rejected",
         "tests/test_design.py::test_certify_gain_closed_form",
         "tests/test_design.py::test_ultimate_bound_closed_form",
         "tests/test_design.py::test_run_design_with_lqr_kx_and_q_p",
         # the options beyond the paper, in process (the FMU tests cannot run here)
         *(f"tests/test_robustness.py::{t}" for t in (
             "test_projection_keeps_the_bound_where_the_plain_law_drifts",
             "test_projection_operator_closed_form",
             "test_sigma_and_e_modification_against_the_closed_form",
             "test_dead_zone_stops_adaptation_below_its_threshold", "test_limits_are_checked",
             "test_actuator_limits_on_the_deflection",
             "test_sensor_noise_statistics_and_reproducibility")),
         # mode 4 (L1), in process: the independent implementation, the closed forms
         *(f"tests/test_l1.py::{t}" for t in (
             "test_l1_law_against_an_independent_implementation_on_the_gtm",
             "test_l1_law_against_an_independent_implementation_on_a_scalar_plant",
             "test_piecewise_constant_estimate_on_a_constant_disturbance",
             "test_l1_parameters_refused_just_outside_their_range",
             "test_derivatives_refuse_mode_4", "test_l1_sampled_loop_is_the_independent_one",
             "test_l1_step_details"))]),
    "design and study": (
        # (the design's equations: not document.py, the design JSON's reader, whose
        # refusals test_design_document.py pins one by one, nor summary.py, the text)
        [*(f"src/racfmu/design/{m}.py" for m in ("__init__", "certificate", "frozen_loop",
                                                  "hinf", "l1", "lqr", "norms", "pipeline")),
         "src/racfmu/study/metrics.py", "src/racfmu/study/claims.py"],
        ["tests/test_design.py", "tests/test_metrics.py", "tests/test_verdicts.py",
         # the margins' predictions (the co-simulated ones need FMUs: not here)
         *(f"tests/test_margins.py::{t}" for t in (
             "test_the_sampled_loop_is_the_scheme", "test_h_max_is_where_the_radius_crosses_one",
             "test_the_delay_margin_by_the_eigenvalues_of_the_delayed_loop",
             "test_mrac_and_crm_have_the_baseline_margins",
             "test_the_step_search_stops_at_its_upper_end",
             "test_the_design_carries_the_delay_margins")),
         # the design's JSON edge, in process
         *(f"tests/test_design_document.py::{t}" for t in (
             "test_the_document_reads_back_to_the_same_design",
             "test_a_bad_document_is_refused_naming_the_key", "test_the_fmu_part_is_frozen")),
         # run-time assurance's envelope (the LMI, c_max, the check by simulation)
         *(f"tests/test_assurance.py::{t}" for t in (
             "test_the_lmi_matrix_is_a_common_lyapunov_function",
             "test_c_max_is_the_largest_level_inside_every_slab",
             "test_the_check_by_simulation_holds_and_is_printed",
             "test_check_envelope_sees_a_set_that_is_not_invariant"))]),
}

#: Lines that are not equations: text (a line that starts with a string literal: claim texts,
#: messages), logging, and timing.
NOT_EQUATIONS = [r"^\s*[rf]*[\"']", r"^\s*Claim\([rf]*[\"']",
                 r"\blog(ger)?\.(debug|info|warning|error)\(", r"perf_counter|timings\["]

CONFIG = """\
[tool.mutmut]
source_paths = ["src"]
only_mutate = {mutate}
also_copy = ["models", "tests"]
pytest_add_cli_args_test_selection = {tests}
pytest_add_cli_args = ["-p", "no:cacheprovider", "-q", "-m", "not slow"]
mutate_only_covered_lines = true
timeout_multiplier = {timeout_multiplier}
do_not_mutate_patterns = {patterns}

[tool.pytest.ini_options]
pythonpath = ["tests"]
"""

#: mutmut stops a mutant's tests after (t + 1) x multiplier x 2 CPU-seconds, t their time on
#: the unmutated code: its default 15 gave a design mutant that loops 315 s (the design
#: tests take 9.5 s); 3 gives 63 s, still 6x their time. A timeout counts as killed.
TIMEOUT_MULTIPLIER = 3.0

log = logging.getLogger("mutation")


def stage(where: Path, mutate: list[str], tests: list[str], keep: bool) -> None:
    """Copy the package, the tests and the model into ``where`` (fresh unless ``keep``), with
    mutmut's configuration for ``mutate`` and ``tests``."""
    if where.exists() and not keep:
        shutil.rmtree(where)
    where.mkdir(parents=True, exist_ok=True)
    for src, dst in (("fmu_src/racfmu", "src/racfmu"), ("tests", "tests"), ("models", "models")):
        target = where / dst
        if target.exists():
            shutil.rmtree(target)
        shutil.copytree(ROOT / src, target,
                        ignore=shutil.ignore_patterns("__pycache__", "mutation"))
    shutil.copy2(Path(__file__).with_name("fastfirst.py"),
                 where / "tests" / "_mutation_fastfirst.py")
    with (where / "tests" / "conftest.py").open("a") as fh:  # the staged copy only
        fh.write("\nfrom _mutation_fastfirst import pytest_collection_modifyitems  # noqa\n")
    (where / "pyproject.toml").write_text(CONFIG.format(
        mutate=mutate, tests=tests, patterns=_toml_list(NOT_EQUATIONS),
        timeout_multiplier=TIMEOUT_MULTIPLIER))


def run_part(where: Path, max_children: int, env: dict[str, str]
             ) -> tuple[dict[str, str], dict[str, tuple[str, list[str]]]] | None:
    """``mutmut run`` in a staged folder: each mutant's status and mutated lines."""
    mutmut = [sys.executable, "-m", "mutmut"]
    run = subprocess.run([*mutmut, "run", "--max-children", str(max_children)], cwd=where,
                         env=env)
    if run.returncode != 0:
        log.error("mutmut run failed in %s (exit %d)", where, run.returncode)
        return None
    return part_results(where, env)


def part_results(where: Path, env: dict[str, str]
                 ) -> tuple[dict[str, str], dict[str, tuple[str, list[str]]]]:
    """The results of a staged part as mutmut recorded them (after each mutant: an
    interrupted run keeps the mutants it finished): each mutant's status and mutated lines."""
    mutmut = [sys.executable, "-m", "mutmut"]
    res = subprocess.run([*mutmut, "results", "--all", "true"], cwd=where, env=env,
                         capture_output=True, text=True, check=True)
    status: dict[str, str] = {}
    for line in res.stdout.splitlines():
        m = re.match(r"\s*(\S+__mutmut_\d+):\s*(.+)$", line)
        if m:
            status[m.group(1)] = m.group(2).strip()
    return status, mutated_lines(where / "mutants")


def tests_digest(tests: list[str]) -> str:
    """SHA-256 of the tests a part selects (a test added to the selection changes it), the
    files they are in (``file.py::test`` reads ``file.py``) and the test helpers and plugin
    beside them."""
    files = sorted({t.split("::")[0] for t in tests} | {"tests/conftest.py"})
    h = hashlib.sha256("\n".join(sorted(tests)).encode())
    for f in files:
        h.update(f.encode())
        h.update((ROOT / f).read_bytes())
    h.update(Path(__file__).with_name("fastfirst.py").read_bytes())
    return h.hexdigest()


def restore_baseline(where: Path, recorded: dict, digest: str, rerun_survivors: bool
                     ) -> tuple[int, int]:
    """Put a part's recorded mutmut results back under ``where/mutants``; returns how many
    mutant results were restored, and how many of them are survivors kept though the
    part's tests changed (with ``rerun_survivors`` those are dropped instead: rerun against
    the new tests, which may kill them)."""
    n = kept = 0
    changed = recorded.get("tests") != digest
    for rel, meta in recorded.get("files", {}).items():
        codes = dict(meta["exit_code_by_key"])
        if changed and rerun_survivors:
            codes = {k: (None if v == 0 else v) for k, v in codes.items()}
        elif changed:
            kept += sum(v == 0 for v in codes.values())
        path = where / "mutants" / f"{rel}.meta"
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps({  # the keys mutmut's SourceFileMutationData.load reads
            "exit_code_by_key": codes, "hash_by_function_name": meta["hash_by_function_name"],
            "durations_by_key": {}, "estimated_durations_by_key": {}}))
        n += sum(v is not None for v in codes.values())
    return n, kept


def record_baseline(where: Path, digest: str) -> dict:
    """A part's mutmut results after a run, to record: per file, each mutant's exit code and
    each mutated function's source hash (from mutmut's .meta files), and the hash of every
    function of the file as it was (:func:`function_hashes`: what :func:`stale` compares)."""
    root = where / "mutants"
    files = {}
    for p in sorted(root.rglob("*.py.meta")):
        meta = json.loads(p.read_text())
        rel = str(p.relative_to(root))[: -len(".meta")]
        files[rel] = {
            "exit_code_by_key": meta["exit_code_by_key"],
            "hash_by_function_name": meta["hash_by_function_name"],
            "functions": function_hashes((where / rel).read_text())}
    return {"tests": digest, "files": files}


def function_hashes(source: str) -> dict[str, str]:
    """Every function of a module's source (mutmut's key, e.g. ``x_run_design``) and
    mutmut's own hash of it (12 hex digits of the SHA-256 of its AST: a docstring counts, a
    comment does not)."""
    from mutmut.mutation.file_mutation import compute_function_hashes

    return compute_function_hashes(source)


def mutated_files(mutate: list[str]) -> list[str]:
    """The files of a part (its ``src/`` patterns against ``fmu_src/``), as the baseline
    names them."""
    out = set()
    for pattern in mutate:
        for p in (ROOT / "fmu_src").glob(pattern.removeprefix("src/")):
            if p.suffix == ".py":
                out.add("src/" + str(p.relative_to(ROOT / "fmu_src")))
    return sorted(out)


def stale(baseline: dict) -> list[str]:
    """What ``baseline`` does not cover of the code as it is: a part or a file it lacks, a
    file it has that is gone, a function added, removed or changed since it was recorded
    (each names the part, file and function). Empty: the baseline is current, and ``make
    mutation`` reruns no mutant of it."""
    out = []
    for part, (mutate, _) in PARTS.items():
        rec = baseline.get(part)
        if rec is None:
            out.append(f"{part}: no results recorded")
            continue
        now = mutated_files(mutate)
        for rel in sorted(set(now) ^ set(rec["files"])):
            out.append(f"{part}: {rel}: " + ("not in the baseline" if rel in now else
                                             "in the baseline, no longer mutated"))
        for rel in sorted(set(now) & set(rec["files"])):
            was = rec["files"][rel].get("functions")
            if was is None:
                out.append(f"{part}: {rel}: recorded without its functions' hashes")
                continue
            cur = function_hashes((ROOT / "fmu_src" / rel.removeprefix("src/")).read_text())
            for key in sorted(set(was) | set(cur)):
                if was.get(key) != cur.get(key):
                    what = "added" if key not in was else "removed" if key not in cur \
                        else "changed"
                    out.append(f"{part}: {rel}: {key.removeprefix('x_')} {what} since the "
                               "baseline")
    return out


#: mutmut's statuses that count as killed: a failing test, or a test that hung.
KILLED = ("killed", "timeout")
#: mutmut's status of a mutant it has not run yet (an interrupted run).
NOT_RUN = "not checked"


def recorded_status(recorded: dict) -> dict[str, str]:
    """The statuses of a part's recorded results (exit code 0: survived; else killed;
    None: not run), for a run that keeps that part."""
    out = {}
    for meta in recorded.get("files", {}).values():
        for key, code in meta["exit_code_by_key"].items():
            if code is not None:
                out[key] = "survived" if code == 0 else "killed"
    return out


def _toml_list(items: list[str]) -> str:
    """A TOML array of basic strings (JSON's escapes are TOML's)."""
    return "[" + ", ".join(json.dumps(x) for x in items) + "]"


def mutated_lines(mutants: Path) -> dict[str, tuple[str, list[str]]]:
    """Each mutant's function (``module.function``) and the lines it adds, from mutmut's
    mutated sources (``x_f__mutmut_orig`` beside ``x_f__mutmut_N``), by AST: much faster
    than one ``mutmut show`` per mutant."""
    out: dict[str, tuple[str, list[str]]] = {}
    root = mutants / "src"
    for path in sorted((root / "racfmu").rglob("*.py")):
        src = path.read_text()
        lines = src.splitlines()
        funcs = {node.name: lines[node.lineno:node.end_lineno]
                 for node in ast.walk(ast.parse(src))
                 if isinstance(node, ast.FunctionDef) and "__mutmut_" in node.name}
        for name, body in funcs.items():
            base, _, num = name.rpartition("__mutmut_")
            if num == "orig":
                continue
            added = [ln.strip() for ln in difflib.unified_diff(
                funcs.get(base + "__mutmut_orig", []), body, lineterm="", n=0)
                if ln.startswith("+") and not ln.startswith("+++")]
            func = base.removeprefix("x_").replace("\u01c1", ".").strip(".")
            module = ".".join(path.relative_to(root).with_suffix("").parts)
            module = module.removesuffix(".__init__")
            out[f"{module}.{name}"] = (f"{module.removeprefix('racfmu.')}.{func}", added)
    return out


def explain(func: str, added: list[str], classes: list[dict]) -> str | None:
    """The reason of the first equivalence class matching a survivor, else None."""
    for c in classes:
        if re.search(c["function"], func) and any(re.search(c["mutated"], a) for a in added):
            return c["why"]
    return None


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--max-children", type=int, default=os.cpu_count() or 1)
    ap.add_argument("--keep", action="store_true", help="reuse build/mutation (mutmut's cache)")
    ap.add_argument("--full", action="store_true",
                    help="every mutant again, ignoring tests/mutation/baseline.json")
    ap.add_argument("--rerun-survivors", action="store_true",
                    help="rerun the recorded survivors of a part whose tests changed")
    ap.add_argument("--record-only", action="store_true",
                    help="record the baseline from build/mutation as an interrupted run left "
                         "it (every mutant mutmut finished), without running mutmut")
    ap.add_argument("--part", choices=list(PARTS), default=None,
                    help="run this part only; the other's recorded results are kept")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    env = dict(os.environ, PYTHONDONTWRITEBYTECODE="1")
    t0 = time.monotonic()
    status: dict[str, str] = {}
    diffs: dict[str, tuple[str, list[str]]] = {}
    try:
        baseline = {} if args.full else json.loads(BASELINE.read_text())
    except (OSError, ValueError):
        baseline = {}
    recorded: dict[str, dict] = {}
    for i, (part, (mutate, tests)) in enumerate(PARTS.items()):
        if args.part is not None and part != args.part:
            if part in baseline:  # kept as recorded, and counted from the record
                recorded[part] = baseline[part]
                status.update(recorded_status(baseline[part]))
                staged = STAGE / f"part{i + 1}" / "mutants"
                if staged.is_dir():  # (the mutated lines, to explain its survivors)
                    diffs.update(mutated_lines(staged))
            continue
        where = STAGE / f"part{i + 1}"
        digest = tests_digest(tests)
        before = baseline.get(part, {})
        if args.record_only:  # (the survivors were not rerun unless the tests are the same)
            got = part_results(where, env)
            status.update(got[0])
            diffs.update(got[1])
            recorded[part] = record_baseline(where, before.get("tests", digest))
            continue
        stage(where, mutate, tests, args.keep)
        reused, kept = restore_baseline(where, before, digest, args.rerun_survivors)
        log.info("make mutation, part %d: %s (%d results reused from %s)", i + 1, part, reused,
                 BASELINE.name if reused else "no baseline")
        if kept:
            log.info("  %d survivors kept as recorded though the part's tests changed "
                     "(--rerun-survivors runs them against the new tests)", kept)
        got = run_part(where, args.max_children, env)
        if got is None:
            return 2
        status.update(got[0])
        diffs.update(got[1])
        # (the tests' digest the survivors were last run against)
        recorded[part] = record_baseline(where, before["tests"] if kept else digest)
    BASELINE.write_text(json.dumps(recorded, indent=1, sort_keys=True) + "\n")
    classes = tomllib.loads(EQUIVALENT.read_text()).get("equivalent", [])
    killed = [n for n, st in status.items() if st in KILLED]
    not_run = [n for n, st in status.items() if st == NOT_RUN]
    explained, unexplained = [], []
    for name in sorted(n for n, st in status.items() if st not in (*KILLED, NOT_RUN)):
        func, added = diffs.get(name, ("?", []))
        why = explain(func, added, classes)
        (explained if why else unexplained).append((name, status[name], added, why))
    n = len(status) - len(not_run)
    log.info("")
    log.info("killed %d of %d mutants (%.1f %%) in %.0f s", len(killed), n,
             100.0 * len(killed) / max(n, 1), time.monotonic() - t0)
    if not_run:
        by_func: dict[str, int] = {}
        for name in not_run:
            func = diffs.get(name, ("?", []))[0]
            by_func[func] = by_func.get(func, 0) + 1
        log.info("not run yet (an interrupted run; make mutation runs them next): %d (%s)",
                 len(not_run), ", ".join(f"{f} {c}" for f, c in sorted(
                     by_func.items(), key=lambda fc: -fc[1])))
    log.info("equivalent (%s): %d", EQUIVALENT.relative_to(ROOT), len(explained))
    for name, st, added, why in explained:
        log.info("  %s [%s] %s (%s)", name, st, " | ".join(added)[:80], why[:50])
    log.info("survivors not explained: %d", len(unexplained))
    for name, st, added, _ in unexplained:
        log.info("  %s [%s]", name, st)
        for ln in added:
            log.info("      + %s", ln[:120])
    return 1 if unexplained or not_run else 0


if __name__ == "__main__":
    sys.exit(main())
