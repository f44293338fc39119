"""The interface tables (racfmu.fmi.interface) against what is built from them and what the
FMUs do: modelDescription.xml, documentation/index.html, the table of docs/fmus.md, the declared
ranges and the checks at initialization."""

from __future__ import annotations

import json
import math
import zipfile
from pathlib import Path

import lxml.html
import pytest
from fmpy import read_model_description
from racfmu.export import docs
from racfmu.fmi import interface
from racfmu.fmi.interface import FMU_NAMES
from racfmu.model import load_model
from racfmu.runtime.fmu_design import FmuDesign
from racfmu.values import admits_inf
from test_fmus import Instance

ROOT = Path(__file__).resolve().parents[1]


def _table(built: Path, name: str) -> interface.Interface:
    with zipfile.ZipFile(built / f"{name}.fmu") as z:
        design = (FmuDesign.from_json(json.loads(z.read("resources/design.json")),
                                      model_on_disk=False)
                  if name == "RobustAdaptiveController" else None)
    # (the Python FMUs: without the native plant's Model Exchange rows)
    return interface.of_model(name, load_model(), design).for_family("python")


@pytest.mark.parametrize("name", FMU_NAMES)
def test_model_description_is_the_table(built, name):
    """Every variable of the built modelDescription (read back by fmpy, not by our code) is
    the table's row of the same index: name, value reference, causality, variability, type,
    unit, exact start, min, max; and every output's dependencies are the table's."""
    table = _table(built, name)
    md = read_model_description(str(built / f"{name}.fmu"))
    assert len(md.modelVariables) == len(table.variables)
    for vr, (sv, v) in enumerate(zip(md.modelVariables, table.variables, strict=True)):
        assert (sv.name, sv.valueReference, sv.causality, sv.variability, sv.type) == \
            (v.name, vr, v.causality, v.variability, v.type)
        if v.type == "Real":
            assert sv.unit == v.unit, v.name
        # (outputs are computed at initialization: readable after exitInitializationMode)
        if v.causality == "output":
            assert sv.initial == "calculated" and sv.start is None, v.name
        elif v.type == "Boolean":
            assert sv.start == ("true" if v.start else "false"), v.name
        else:
            assert float(sv.start) == v.start, v.name
        for key in ("min", "max"):
            want = getattr(v, key)
            got = getattr(sv, key)
            if want is not None and math.isinf(want):  # (written as none; FMIL refuses INF)
                assert got is None and admits_inf(sv) == (want > 0), (v.name, key)
                continue
            assert (got is None) if want is None else float(got) == want, (v.name, key)
    deps = {o.variable.name: [d.name for d in o.dependencies] for o in md.outputs}
    assert deps == {v.name: list(v.depends) for v in table.of("output")}


@pytest.mark.parametrize("name", FMU_NAMES)
def test_documentation_lists_every_variable(built, name):
    """documentation/index.html: every variable with its value reference, the equations and
    the status of each bad input; the controller's names the design's sources."""
    with zipfile.ZipFile(built / f"{name}.fmu") as z:
        page = z.read("documentation/index.html").decode()
        design = (FmuDesign.from_json(json.loads(z.read("resources/design.json")),
                                      model_on_disk=False)
                  if name == "RobustAdaptiveController" else None)
    table = _table(built, name)
    doc = lxml.html.fromstring(page)
    rows = [[td.text_content() for td in tr.findall("td")]
            for tr in doc.get_element_by_id("variables").findall("tr")[1:]]
    assert [r[:2] for r in rows] == [[str(vr), v.name] for vr, v in enumerate(table.variables)]
    items = [li.text_content() for li in doc.iter("li")]
    for eq in table.equations:
        assert eq in items
    cells = {td.text_content() for td in doc.iter("td")}
    for what, _ in docs.STATUS_RULES:
        assert what in cells
    if design is not None:
        text = " ".join(doc.text_content().split())
        assert f"Kx {design.Kx_source}" in text and f"P {design.P_source}" in text
        # the step limits of the design, per mode, in ms
        assert "h_max [ms]" in text
        for h in design.h_max:
            assert f"{h * 1e3:.3g}" in cells
    # the stylesheet it links is beside it
    with zipfile.ZipFile(built / f"{name}.fmu") as z:
        assert "documentation/racfmu.css" in z.namelist()
    assert doc.find(".//link").get("href") == "racfmu.css"


def test_docs_table_is_the_tables():
    """The interface table of docs/fmus.md is made from the tables (regenerate it with
    ``python -m racfmu.export.docs docs/fmus.md``)."""
    text = (ROOT / "docs" / "fmus.md").read_text()
    assert docs.replace_block(text, docs.interface_table()) == text, \
        "docs/fmus.md's interface table differs: run python -m racfmu.export.docs docs/fmus.md"
    with pytest.raises(ValueError, match="expected the markers"):
        docs.replace_block("no markers", "x")


#: A value inside the declared range that the check at exitInitializationMode refuses,
#: for every table row whose check is made there (a new check without a case here fails).
INIT_CASES = {
    ("RobustAdaptiveController", "Kx"): ({"Kx[1]": 0, "Kx[2]": 0, "Kx[3]": 0, "Kx[4]": 0},
                                         "Kx: expected A_m = A + B Kx^T Hurwitz"),
    ("RobustAdaptiveController", "P"): ({"P[1,1]": -1.0}, "P: expected positive definite"),
    ("RobustAdaptiveController", "q_P"): ({"q_P": 0.0, "P_auto": True},
                                          "q_P: expected > 0, got 0"),
    ("AircraftShortPeriod", "Lambda"): ({"Lambda": 0.0}, "Lambda: expected > 0, got 0"),
    ("PitchCommand", "omega"): ({"omega": 0.0}, "omega: expected > 0, got 0"),
    ("PitchCommand", "width"): ({"signal": 2, "width": 0.0}, "width: expected > 0, got 0"),
    ("RobustAdaptiveController", "lambda_hat_max"): ({"lambda_hat_max": 0.0},
                                                      "lambda_hat_max: expected > 0, got 0"),
    ("RobustAdaptiveController", "theta_hat_max"): ({"theta_hat_max": 0.0},
                                                     "theta_hat_max: expected > 0, got 0"),
    ("RobustAdaptiveController", "projection_eps"): (
        {"projection_eps": 0.0}, "projection_eps: expected a value in (0, 1], got 0"),
    ("RobustAdaptiveController", "u_max"): ({"u_max": 0.0}, "u_max: expected > 0"),
    ("RobustAdaptiveController", "u_rate_max"): ({"u_rate_max": 0.0},
                                                  "u_rate_max: expected > 0"),
    ("AircraftShortPeriod", "Lambda_fail"): ({"Lambda_fail": 0.0},
                                             "Lambda_fail: expected > 0, got 0"),
    ("AircraftShortPeriod", "u_limit"): ({"u_limit": 0.0}, "u_limit: expected > 0"),
    # mode 4 (L1): checked in every mode, as the other modes' parameters are
    ("RobustAdaptiveController", "l1_omega"): ({"l1_omega": 0.0},
                                               "l1_omega: expected > 0 rad/s, got 0"),
    ("RobustAdaptiveController", "l1_As"): ({"l1_As[1,1]": 100.0},
                                            "l1_As: expected a Hurwitz matrix"),
    ("AircraftShortPeriod", "u_rate_limit"): ({"u_rate_limit": 0.0},
                                              "u_rate_limit: expected > 0"),
    # run-time assurance: checked whether the monitor is on or not
    ("RobustAdaptiveController", "rta_P_s"): ({"rta_P_s[1,2]": 9.0},
                                              "rta_P_s: expected a symmetric matrix"),
    ("RobustAdaptiveController", "rta_V_trip"): ({"rta_V_trip": 0.0},
                                                 "rta_V_trip: expected > 0, got 0"),
    ("RobustAdaptiveController", "rta_V_back"): ({"rta_V_back": 0.75}, "rta_V_back: expected "
                                                 "a value in (0, rta_V_trip = 0.5"),
    ("RobustAdaptiveController", "rta_e_max"): ({"rta_e_max": 0.0, "rta": True},
                                                "rta_e_max: expected > 0 (inf: none), got 0"),
}


def _init_checked(built: Path) -> set[tuple[str, str]]:
    return {(name, v.base) for name in FMU_NAMES for v in _table(built, name).variables
            if interface.INIT in v.check}


def test_every_initialization_check_has_a_case(built):
    assert _init_checked(built) == set(INIT_CASES)


@pytest.mark.parametrize("key", sorted(INIT_CASES))
def test_initialization_checks_of_the_table(built, key):
    """Each check the table states "at fmi2ExitInitializationMode" is made there, with the
    variable, the expectation and the value in the message; fmi2Reset recovers."""
    name, _ = key
    values, message = INIT_CASES[key]
    inst = Instance(built / f"{name}.fmu")
    inst.fmu.setupExperiment(startTime=0.0)
    inst.set(**values)
    inst.fmu.enterInitializationMode()
    with pytest.raises(Exception, match="status 3"):
        inst.fmu.exitInitializationMode()
    assert any(message in m for s, m in inst.log if s == 3), inst.log
    inst.fmu.reset()
    inst.init()
    inst.close()


@pytest.mark.parametrize("name", FMU_NAMES)
def test_declared_ranges_are_enforced_at_set(built, name):
    """Every declared min/max: a value just outside is refused at set with the range in the
    message and not applied; the bound itself is accepted."""
    table = _table(built, name)
    inst = Instance(built / f"{name}.fmu")
    for v in table.variables:
        for key, sign in (("min", -1), ("max", 1)):
            bound = getattr(v, key)
            if bound is None or bound == float("inf"):  # (+inf: "none", accepted)
                continue
            bad = bound + sign * (1 if v.type == "Integer" else max(1e-3, abs(bound) * 1e-3))
            n_errors = sum(1 for s, _ in inst.log if s == 3)
            with pytest.raises(Exception, match="status 3"):
                inst.set(**{v.name: bad})
            errors = [m for s, m in inst.log if s == 3][n_errors:]
            assert errors and v.name in errors[0] and "expected" in errors[0], (v.name, errors)
            inst.set(**{v.name: bound})
            assert (inst.fmu.getInteger if v.type == "Integer" else inst.fmu.getReal)(
                [inst.vars[v.name].valueReference])[0] == bound
            inst.set(**{v.name: v.start})
    inst.init()
    inst.close()


#: Values that move each FMU's outputs away from the table's starts at initialization:
#: (parameters set before exitInitializationMode, inputs set there).
MOVED = {
    "AircraftShortPeriod": {"alpha0": 0.05, "theta0": 0.1, "q0": -0.02, "u": 0.01},
    "RobustAdaptiveController": {"alpha": 0.05, "theta": 0.05, "q": 0.01, "r": 0.02},
    "PitchCommand": {"amplitude": 0.2, "offset": 0.01},
}


def _outputs_after_initialization(fmu: Path, values: dict[str, float]) -> dict[str, float]:
    from fmpy import extract
    from fmpy.fmi2 import FMU2Slave

    md = read_model_description(str(fmu))
    where = extract(str(fmu))
    vr = {v.name: v for v in md.modelVariables}
    s = FMU2Slave(guid=md.guid, unzipDirectory=where,
                  modelIdentifier=md.coSimulation.modelIdentifier, instanceName="init")
    s.instantiate()
    try:
        s.setupExperiment(startTime=0.0)
        s.enterInitializationMode()
        s.setReal([vr[k].valueReference for k in values], list(values.values()))
        s.exitInitializationMode()
        outs = [v for v in md.modelVariables if v.causality == "output" and v.type == "Real"]
        got = dict(zip((v.name for v in outs), s.getReal([v.valueReference for v in outs]),
                       strict=True))
        s.terminate()
    finally:
        s.freeInstance()
    return got


@pytest.mark.parametrize("family", ["python", "native"])
@pytest.mark.parametrize("name", FMU_NAMES)
def test_outputs_after_initialization_are_what_the_description_promises(built, name, family):
    """Every output read right after exitInitializationMode. An output declared
    initial="exact" must read its start; every output that reads another value than the
    table's start (theta0 = 0.1 moves the plant's theta, an input the controller's u) must be
    declared "calculated" and listed among the InitialUnknowns (FMI 2.0 section 2.2.8)."""
    fmu = built / f"{name}.fmu" if family == "python" else built / "native" / "fmi2" / \
        f"{name}.fmu"
    md = read_model_description(str(fmu))
    table = {v.name: v for v in _table(built, name).variables}
    got = _outputs_after_initialization(fmu, MOVED[name])
    declared = {v.name: v for v in md.modelVariables}
    moved = [n for n, x in got.items() if x != table[n].start]
    assert moved, "the values of MOVED should move at least one output"
    for n, x in got.items():
        v = declared[n]
        if v.initial in ("exact", None):
            assert v.start is not None and x == float(v.start), n
    for n in moved:
        assert declared[n].initial == "calculated", n
    initial_unknowns = {u.variable.name for u in md.initialUnknowns}
    # (and the native plant's continuous states and their derivatives: FMI 2.0 2.2.8)
    states = {n for u in md.derivatives for n in (u.variable.name, u.variable.derivative.name)}
    assert initial_unknowns == {n for n, v in declared.items() if v.causality == "output"
                                and v.initial in ("calculated", "approx")} | states


@pytest.mark.parametrize("family", ["python", "native2", "native3"])
@pytest.mark.parametrize("name", FMU_NAMES)
def test_every_fmu_carries_its_picture_and_licenses(built, name, family):
    """A tool shows model.png (FMI 2.0) or terminalsAndIcons/icon.png (FMI 3.0):
    a PNG of the block, different for each FMU; documentation/licenses/ holds racfmu's MIT
    license and the license of what else the FMU carries."""
    import struct

    fmu = {"python": built / f"{name}.fmu",
           "native2": built / "native" / "fmi2" / f"{name}.fmu",
           "native3": built / "native" / "fmi3" / f"{name}.fmu"}[family]
    icon = "terminalsAndIcons/icon.png" if family == "native3" else "model.png"
    with zipfile.ZipFile(fmu) as z:
        png = z.read(icon)
        lic = {n.rsplit("/", 1)[1]: z.read(n).decode() for n in z.namelist()
               if n.startswith("documentation/licenses/")}
    assert png[:8] == b"\x89PNG\r\n\x1a\n"
    width, height = struct.unpack(">II", png[16:24])
    assert width >= 200 and height >= 50
    assert lic["LICENSE.txt"].startswith("MIT License")
    other = "pythonfmu.txt" if family == "python" else "fmi-headers.txt"
    assert other in lic and other in lic["README.txt"]
    others = {n for n in FMU_NAMES if n != name}
    with zipfile.ZipFile(fmu.parent / f"{sorted(others)[0]}.fmu") as z:
        assert z.read(icon) != png  # each block shows its own name and ports


#: The variables whose default is "none" (no limit, never), per FMU.
NONE_DEFAULTS = {"AircraftShortPeriod": ("t_fail", "u_limit", "u_rate_limit"),
                 "RobustAdaptiveController": ("u_max", "u_rate_max")}


@pytest.mark.parametrize("family", ["pythonfmu", "fmi2", "fmi3"])
def test_none_is_written_as_the_largest_double_and_means_none(built, family):
    """"None" as every family declares it: start is the largest double, written exactly
    (FMIL's FMI 3.0 parser refuses INF), and no INF anywhere. Run by fmpy, the plant with
    that default delivers delta_e = u for a 0.5 rad command, bit for bit as with inf set,
    and a set limit of 0.1 rad clips it (the limit's meaning is kept both ways)."""
    from fmpy import simulate_fmu

    folder = built if family == "pythonfmu" else built / "native" / family
    for name, names in NONE_DEFAULTS.items():
        fmu = folder / f"{name}.fmu"
        with zipfile.ZipFile(fmu) as z:
            assert b"INF" not in z.read("modelDescription.xml"), fmu
        md = read_model_description(str(fmu))
        starts = {v.name: v.start for v in md.modelVariables if v.name in names}
        assert starts == dict.fromkeys(names, repr(1.7976931348623157e308)), (fmu, starts)
    fmu = str(folder / "AircraftShortPeriod.fmu")
    import numpy as np

    u = np.array([(0.0, 0.5), (1.0, 0.5)], dtype=[("time", float), ("u", float)])

    def run(**start):
        res = simulate_fmu(fmu, stop_time=0.05, output_interval=1e-3, input=u,
                           start_values=start, output=["delta_e", "alpha"])
        return res["delta_e"], res["alpha"]

    default, inf_set, clipped = run(), run(u_limit=math.inf, t_fail=math.inf), \
        run(u_limit=0.1)
    assert np.array_equal(default[0], inf_set[0]) and np.array_equal(default[1], inf_set[1])
    assert np.all(default[0][1:] == 0.5) and np.all(clipped[0][1:] == 0.1)
