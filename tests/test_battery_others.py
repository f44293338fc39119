"""The battery on FMUs we did not write, and on FMUs broken one rule at a time.

- The FMI standard's Reference FMUs (test data in ../shared/reference-fmus/, read from the
  project's root; CI has that folder): FMI 2.0 and 3.0, no error, and the checks keep working
  on them after each error they provoke.
- tests/c_fmu/defective.c: a strict FMU that breaks exactly one rule per -DDEFECT_... flag;
  each defect is named at the error level by the check that covers it, with no battery
  failure in the output; without a flag, no finding at all.
- The harness: a wrong GUID quotes the FMU's own message, an FMU that prints while it is
  unloaded does not garble the results, a hang is stopped naming the FMI call, --junit
  writes JUnit XML that a CI reads.
"""

from __future__ import annotations

import shutil
import subprocess
import sys
import zipfile
from pathlib import Path
from xml.etree import ElementTree as ET

import pytest
from racfmu.battery import findings_of, run_battery
from shared_data import REFERENCE, need, reference_fmus

C_FMU = Path(__file__).parent / "c_fmu"
GUID = "{0d3f6c41-7c1e-4b7e-9a55-defec7000001}"

MD = """<?xml version="1.0" encoding="UTF-8"?>
<fmiModelDescription fmiVersion="2.0" modelName="defective" guid="{guid}"
  numberOfEventIndicators="0">
  <ModelExchange modelIdentifier="defective" canGetAndSetFMUstate="true"
    canSerializeFMUstate="true" providesDirectionalDerivative="true"/>
  <CoSimulation modelIdentifier="defective" canGetAndSetFMUstate="true"
    canSerializeFMUstate="true"/>
  <DefaultExperiment startTime="0" stopTime="1" stepSize="0.01"/>
  <ModelVariables>
    <ScalarVariable name="x" valueReference="0" causality="output" variability="continuous"
      initial="exact"><Real start="0"/></ScalarVariable>
    <ScalarVariable name="u" valueReference="1" causality="input" variability="continuous">
      <Real start="1"/></ScalarVariable>
    <ScalarVariable name="k" valueReference="2" causality="parameter" variability="fixed">
      <Integer start="1"/></ScalarVariable>
    <ScalarVariable name="p" valueReference="3" causality="parameter" variability="fixed">
      <Real start="1"/></ScalarVariable>
    <ScalarVariable name="der(x)" valueReference="4" causality="local"
      variability="continuous" initial="calculated"><Real derivative="1"/></ScalarVariable>
  </ModelVariables>
  <ModelStructure>
    <Outputs><Unknown index="1" dependencies=""/></Outputs>
    <Derivatives><Unknown index="5" dependencies="2"/></Derivatives>
    <InitialUnknowns><Unknown index="5" dependencies="2 4"/></InitialUnknowns>
  </ModelStructure>
</fmiModelDescription>
"""

#: defect -> (the check that must name it, words of its error)
DEFECTS = {
    "STEP_BEFORE_INIT": ("sequence", "fmi2DoStep in state Instantiated"),
    "STEP_AFTER_TERMINATE": ("sequence", "fmi2DoStep in state Terminated returned OK"),
    "INIT_AFTER_TERMINATE": ("sequence", "fmi2EnterInitializationMode in state Terminated"),
    "UNKNOWN_VR": ("references", "fmi2SetReal on the unknown value reference"),
    "WRONG_TYPE": ("references", "fmi2GetInteger on Real x returned OK"),
    "SKIPPED_POINT": ("time", "(a skipped point) returned OK"),
    "ZERO_STEP": ("time", "with step size 0 returned OK"),
    "RESET": ("reset", "the run after fmi2Reset differs from the first"),
    "STATE": ("state", "after fmi2SetFMUstate, stepping on from the restored point failed"),
    "LEAK": ("leak", "one block of 65552 bytes (malloc's size of it) is lost in every cycle"),
    "LOST_INSTANCE": ("leak", "one block of 272 bytes (malloc's size of it) is lost in "
                              "every cycle"),
    "RESET_NOT_RESET": ("reset", "returned OK, the FMU refused fmi2SetupExperiment"),
    "REFUSED_READ": ("getters", "fmi2GetReal of parameter p (value reference 3) after "
                                "initialization returned status 3"),
    # Model Exchange and the partial derivatives
    "WRONG_JACOBIAN": ("directional", "d der(x) / d u: the directional derivative is 2.0, "
                                      "central finite differences give 0.99999"),
    "HISTORY_DERIVATIVES": ("me-derivatives", "the derivatives depend on the call history"),
    "SET_STATES_ANY_MODE": ("me-sequence", "fmi2SetContinuousStates in event mode"),
}
#: The checks that see a defect through the other interface too (the same rule broken in
#: co-simulation and in Model Exchange); a state restore that restores nothing also fails
#: the foreign-state continuation, and derivatives that change from call to call the
#: finite differences of the directional check.
ALSO = {"HISTORY_DERIVATIVES": {"directional"}, "RESET": {"me-reset"},
        "RESET_NOT_RESET": {"me-reset"}, "STATE": {"foreign-state", "me-state"},
        "LEAK": {"me-leak"}, "LOST_INSTANCE": {"me-leak"}}


def _build(tmp: Path, defect: str | None, guid: str = GUID) -> Path:
    import fmpy

    cc = shutil.which("cc") or shutil.which("gcc")
    assert cc, "a C compiler is needed (make test checks for one)"
    d = tmp / (defect or "clean")
    d.mkdir()
    so = d / "defective.so"
    flags = [f"-DDEFECT_{x}" for x in defect.split("+")] if defect else []
    subprocess.run([cc, "-std=c99", "-shared", "-fPIC", "-O1", "-Wall", "-Werror", *flags,
                    f"-I{Path(fmpy.__file__).parent / 'c-code'}", str(C_FMU / "defective.c"),
                    "-o", str(so)], check=True)
    fmu = d / "defective.fmu"
    with zipfile.ZipFile(fmu, "w") as z:
        z.writestr("modelDescription.xml", MD.format(guid=guid))
        z.write(so, "binaries/linux64/defective.so")
    return fmu


# ------------------------------------------------------------------ the Reference FMUs
@pytest.mark.parametrize("fmu", reference_fmus(),
                         ids=lambda p: f"{p.parent.name}-{p.stem}" if p else "none")
def test_reference_fmus_have_no_error(fmu):
    """No error and no battery failure on the standard's own FMUs, co-simulation and Model
    Exchange (warnings are advice: a NaN input passed through, a NaN step size that loops, a
    fixed parameter set after initialization; Clocks has neither interface: not checked, a
    warning), but for the one defect the battery finds in them (:data:`REFERENCE_DEFECTS`)."""
    results = run_battery(fmu)
    found = findings_of(results)
    known = REFERENCE_DEFECTS.get((fmu.parent.name, fmu.stem))
    bad = [f.line() for f in found if f.level != "warning"
           and not (known and f.check == known[0] and known[1] in f.message)]
    assert bad == []
    if known:  # (and it is there: the battery sees it)
        assert any(f.check == known[0] and known[1] in f.message for f in found)
    if fmu.stem == "Clocks":
        assert [f.check for f in found] == ["read"]
    else:
        ifaces = {r.interface for r in results}
        assert ifaces == {"co-simulation", "model exchange"}, ifaces


#: What the battery finds in the Reference FMUs, checked by hand. Roberts (FMI 3.0) computes
#: y3 = 1 - y1 - y2 from its two states, but its directional derivatives hold y3 fixed
#: (d der(y1) / d y1 = -0.04 where y1' = -0.04 y1 + 1e4 y2 y3 gives -0.04 - 1e4 y2, -0.404 at
#: the battery's point, as the finite differences of its own derivatives), and its output y3
#: declares no dependency on y1, y2.
REFERENCE_DEFECTS = {("fmi3", "Roberts"): ("directional", "")}


def test_reference_fmus_through_the_cli_exit_0(tmp_path):
    """One check set over all the FMUs at once, with --junit (the command a CI job runs)."""
    fmus = sorted(str(p) for p in need(REFERENCE).glob("fmi*/*.fmu"))
    assert fmus, f"no FMU in {REFERENCE}"
    res = subprocess.run([sys.executable, "-m", "racfmu.cli", "check", "--battery", *fmus,
                          "--checks", "sequence,references,state,reset", "--junit",
                          str(tmp_path / "j.xml")], capture_output=True, text=True,
                         timeout=900)
    assert res.returncode == 0, res.stdout + res.stderr
    root = ET.parse(tmp_path / "j.xml").getroot()
    assert root.tag == "testsuites"
    suites = root.findall("testsuite")
    assert len(suites) == len({Path(f).name for f in fmus})  # (one per FMU name)
    assert not root.findall(".//failure") and not root.findall(".//error")


# ------------------------------------------------------------------ one defect each
@pytest.fixture(scope="module")
def clean(tmp_path_factory):
    return _build(tmp_path_factory.mktemp("clean"), None)


def test_the_strict_fmu_without_defect_has_no_finding(clean):
    assert [f.line() for f in findings_of(run_battery(clean))] == []


@pytest.mark.parametrize("defect", list(DEFECTS))
def test_each_defect_is_an_error_of_the_check_that_covers_it(tmp_path, defect):
    check, words = DEFECTS[defect]
    found = findings_of(run_battery(_build(tmp_path, defect)))
    errors = [f for f in found if f.level == "error"]
    assert [f.line() for f in found if f.level == "battery"] == []
    assert any(f.check == check and words in f.message and f.rule for f in errors), \
        [f.line() for f in found]
    # the defect is named by its check, and no check accuses the FMU of anything else
    allowed = {check} | ALSO.get(defect, set())
    assert {f.check for f in errors} <= allowed, [f.line() for f in errors]


def test_garbage_state_accepted_is_a_warning(tmp_path):
    found = findings_of(run_battery(_build(tmp_path, "GARBAGE_STATE"), ["foreign-state"]))
    assert found and all(f.level == "warning" and "DeSerializeFMUstate" in f.message
                         for f in found), [f.line() for f in found]


# ------------------------------------------------------------------ the harness
def test_wrong_guid_quotes_the_fmus_own_message(tmp_path):
    fmu = _build(tmp_path, None, guid="{00000000-0000-0000-0000-000000000000}")
    found = findings_of(run_battery(fmu))
    # (one error per interface: co-simulation and Model Exchange each instantiate first)
    assert [(f.level, f.check) for f in found] == [("error", "instantiate"),
                                                   ("error", "me-instantiate")]
    assert all("defective: wrong GUID {00000000-0000-0000-0000-000000000000}" in f.message
               for f in found)


def test_stdout_while_unloading_does_not_garble_the_results(tmp_path):
    fmu = _build(tmp_path, "STDOUT_UNLOAD")
    results = run_battery(fmu, ["reset", "sequence"])
    assert findings_of(results) == []
    assert all("goodbye" in r.output for r in results)
    res = subprocess.run([sys.executable, "-m", "racfmu.cli", "-v", "check", "--battery",
                          str(fmu), "--checks", "reset"], capture_output=True, text=True,
                         timeout=300)
    assert res.returncode == 0 and "goodbye" in res.stdout, res.stdout + res.stderr


@pytest.mark.parametrize("defect, words", [
    ("HANG", "no answer within 2 s (in fmi2DoStep): the FMU hangs"),
    ("HANG_GET", "no answer within 2 s (in fmi2GetReal): the FMU hangs"),
    ("EXIT", "ended the host process with exit status 3 (in fmi2DoStep)"),
    ("SEGFAULT", "crashed the host: signal 11 (in fmi2DoStep)"),
])
def test_an_fmu_that_hangs_exits_or_crashes_is_its_error(tmp_path, monkeypatch, defect,
                                                         words):
    """A hang (a call limit, --call-timeout, here 2 s), an exit() and a segfault in the
    FMU are errors of the check, naming the FMI call they happened in; the other checks go
    on; no temporary folder is left behind, whatever the child did."""
    import tempfile

    fmu = _build(tmp_path, defect)
    tmp = tmp_path / "tmp"
    tmp.mkdir()
    monkeypatch.setenv("TMPDIR", str(tmp))
    monkeypatch.setattr(tempfile, "tempdir", None)
    monkeypatch.setenv("RACFMU_CALL_TIMEOUT", "2")
    results = run_battery(fmu, ["reuse", "references"])
    first, second = findings_of(results[:1]), findings_of(results[1:])
    assert len(first) == 1 and first[0].level == "error" and words in first[0].message, \
        [f.line() for f in first]
    assert second == [], [f.line() for f in second]  # (references never steps past 0.1)
    assert list(tmp.iterdir()) == []


def test_an_fmu_that_prints_100_mb_costs_neither_memory_nor_report(tmp_path):
    """An FMU that prints 100 MB: the battery keeps the last 64 KiB of it, its reports stay
    small and its processes' memory too (ru_maxrss of the command and its children)."""
    fmu = _build(tmp_path, "NOISY")
    probe = (
        "import resource, subprocess, sys\n"
        "r = subprocess.run([sys.executable, '-m', 'racfmu.cli', 'check', '--battery', "
        f"{str(fmu)!r}, '--checks', 'reuse', '--json', {str(tmp_path / 'j.json')!r}, "
        f"'--junit', {str(tmp_path / 'j.xml')!r}], capture_output=True)\n"
        "print(r.returncode, resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss, "
        "len(r.stdout) + len(r.stderr))\n")
    res = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True,
                         timeout=600)
    rc, max_rss_kib, printed = (int(x) for x in res.stdout.split())
    assert rc == 0 and printed < 10_000, res.stdout
    assert max_rss_kib < 200 * 1024, max_rss_kib
    for report in ("j.json", "j.xml"):
        assert (tmp_path / report).stat().st_size < 2**20
    import json

    (data,) = json.loads((tmp_path / "j.json").read_text())
    head = data["output"].splitlines()[0]  # (100 MiB from each of the 3 loaded copies)
    assert head == "[314572800 bytes of output: the last 65536 kept]", head
    assert len(data["output"]) < 70_000


def test_members_that_leave_the_fmu_are_its_error(tmp_path):
    """'..' and absolute member names are the FMU's error (FMU Distribution), before any
    extraction: nothing is written outside."""
    clean = _build(tmp_path, None)
    for bad in ("../escaped.txt", "/tmp/racfmu-absolute.txt"):
        fmu = tmp_path / "bad.fmu"
        with zipfile.ZipFile(clean) as zin, zipfile.ZipFile(fmu, "w") as zout:
            for item in zin.infolist():
                zout.writestr(item, zin.read(item.filename))
            zout.writestr(bad, "x")
        found = findings_of(run_battery(fmu))
        assert len(found) == 1 and found[0].level == "error" and found[0].check == "read", \
            [f.line() for f in found]
        assert "expected a relative path inside the FMU" in found[0].message
        assert not (tmp_path.parent / "escaped.txt").exists()


def test_junit_and_json_carry_the_levels(tmp_path):
    fmu = _build(tmp_path, "UNKNOWN_VR+GARBAGE_STATE")
    res = subprocess.run([sys.executable, "-m", "racfmu.cli", "check", "--battery", str(fmu),
                          "--checks", "references,foreign-state", "--junit",
                          str(tmp_path / "j.xml"),
                          "--json", str(tmp_path / "j.json")], capture_output=True, text=True,
                         timeout=300)
    assert res.returncode == 1
    root = ET.parse(tmp_path / "j.xml").getroot()
    cases = {c.get("name"): c for c in root.iter("testcase")}
    assert set(cases) == {"references", "foreign-state"}
    fail = cases["references"].find("failure")
    assert fail is not None and "unknown value reference" in fail.get("message")
    assert "FMI 2.0 section 2.1.7" in fail.get("type")
    warn = [p.get("value") for p in cases["foreign-state"].iter("property")
            if p.get("name") == "warning"]
    assert cases["foreign-state"].find("failure") is None
    assert any("random bytes" in w for w in warn), warn
    import json

    data = json.loads((tmp_path / "j.json").read_text())
    assert {r["check"] for r in data} == {"references", "foreign-state"}
    for strict, rc in (([], 0), (["--strict"], 1)):  # warnings fail only with --strict
        res = subprocess.run([sys.executable, "-m", "racfmu.cli", "check", "--battery",
                              str(fmu), "--checks", "foreign-state", *strict],
                             capture_output=True, text=True, timeout=300)
        assert res.returncode == rc and ": warning: " in res.stdout, res.stdout


def test_the_reports_say_which_interfaces_were_checked(tmp_path, clean):
    """Text, JUnit and JSON say, for each FMU, which interface each check used: the strict
    FMU has co-simulation and Model Exchange; the directional derivatives are checked in
    Model Exchange."""
    import json

    res = subprocess.run([sys.executable, "-m", "racfmu.cli", "check", "--battery", str(clean),
                          "--checks", "references,me-sequence,directional", "--junit",
                          str(tmp_path / "j.xml"), "--json", str(tmp_path / "j.json")],
                         capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stdout + res.stderr
    assert "defective.fmu: checked co-simulation (1 check), model exchange (2 checks)" in \
        res.stdout, res.stdout
    root = ET.parse(tmp_path / "j.xml").getroot()
    suite = root.find("testsuite")
    assert [p.get("value") for p in suite.find("properties")] == ["co-simulation",
                                                                  "model exchange"]
    per_case = {c.get("name"): c.find("properties/property[@name='interface']").get("value")
                for c in suite.iter("testcase")}
    assert per_case == {"references": "co-simulation", "me-sequence": "model exchange",
                        "directional": "model exchange"}
    data = json.loads((tmp_path / "j.json").read_text())
    assert {r["check"]: r["interface"] for r in data} == per_case
    pairs = next(r for r in data if r["check"] == "directional")["measured"]["pairs_checked"]
    assert pairs == 1  # (d der(x) / d u: x's output is the state itself)
