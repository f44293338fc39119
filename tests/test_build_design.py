"""``racfmu build --design``: the design reaches the controller FMU (issue: one source of
truth). Built through the real CLI from a non-default design, read back from the FMU's
modelDescription.xml, checked against scipy's own solvers and run by our SSP master."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path
from xml.etree import ElementTree as ET

import numpy as np
import pytest
import scipy.linalg as sla
from racfmu.cosim import run_ssp
from racfmu.design import Design
from racfmu.model import DEFAULT_MODEL_DIR, load_model
from racfmu.runtime import command, core, plant
from racfmu.runtime.linear import augment
from racfmu.study import simulate


def _cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "racfmu.cli", *args], capture_output=True,
                          text=True, timeout=300)


def _starts(fmu: Path) -> dict[str, str]:
    import zipfile

    with zipfile.ZipFile(fmu) as z:
        root = ET.fromstring(z.read("modelDescription.xml"))
    out = {}
    for sv in root.iter("ScalarVariable"):
        for child in sv:
            if "start" in child.attrib:
                out[sv.get("name")] = child.get("start")
    return out


def _build_variant(tmp: Path, edits: dict[str, str]) -> Path:
    """A copy of the shipped model with ``edits`` made in its design.toml, designed and built
    with the CLI into ``tmp/out`` (design in ``tmp/design.json``); returns the model folder."""
    mdir = tmp / "model"
    shutil.copytree(DEFAULT_MODEL_DIR, mdir)
    toml = (mdir / "design.toml").read_text()
    for old, new in edits.items():
        toml = toml.replace(old, new)
    (mdir / "design.toml").write_text(toml)
    res = _cli("design", str(mdir), "--json")
    assert res.returncode == 0, res.stderr
    (tmp / "design.json").write_text(res.stdout)
    res = _cli("build", "--design", str(tmp / "design.json"), "--out-dir", str(tmp / "out"))
    assert res.returncode == 0, res.stderr
    return mdir


@pytest.fixture(scope="module")
def lqr_build(tmp_path_factory):
    """A model copy with LQR Kx and q_P = 4, designed and built with the CLI."""
    tmp = tmp_path_factory.mktemp("lqr")
    mdir = _build_variant(tmp, {'source = "paper"': 'source = "lqr"', "q_P = 1.0": "q_P = 4.0"})
    return tmp, load_model(mdir), json.loads(res_text := (tmp / "design.json").read_text()), \
        res_text


def test_fmu_starts_from_the_design(lqr_build):
    """eq. 7: Kx = -R^-1 B^T X of scipy's CARE with the model's Q, R; eq. 10: the FMU's P
    solves A_m^T P + P A_m = -4 I (residual < 1e-9), P_auto false, q_P = 4; K_rc is the
    paper's (fmu_Krc = "paper"); Ap, Bp, Cp the model's. Every start value in the
    modelDescription equals the design's number exactly (repr round trip)."""
    tmp, model, design, _ = lqr_build
    st = _starts(tmp / "out" / "RobustAdaptiveController.fmu")
    f = design["fmu"]
    assert (f["Kx_source"], f["P_source"], f["q_P"], f["Krc_source"]) == \
        ("lqr", "lyapunov", 4.0, "paper")
    p, s = model.plant, model.design
    aug = augment(p.Ap, p.Bp, p.Cp)
    X = sla.solve_continuous_are(aug.A, aug.B, np.diag(s.Q), np.array([[s.R]]))
    Kx = -(aug.B.T @ X).ravel() / s.R
    got_kx = np.array([float(st[f"Kx[{i}]"]) for i in range(1, 5)])
    np.testing.assert_allclose(got_kx, Kx, rtol=1e-9)
    assert not np.allclose(got_kx, s.Kx_paper, rtol=1e-2)  # really not the paper's
    P = np.array([[float(st[f"P[{i},{j}]"]) for j in range(1, 5)] for i in range(1, 5)])
    Am = aug.A + aug.B @ got_kx.reshape(1, -1)
    assert np.max(np.abs(Am.T @ P + P @ Am + 4.0 * np.eye(4))) < 1e-9
    assert st["P_auto"] == "false" and float(st["q_P"]) == 4.0
    for i in range(4):
        assert float(st[f"Kx[{i + 1}]"]) == f["Kx"][i]
        assert float(st[f"Krc[{i + 1}]"]) == f["Krc"][i] == s.Krc_paper[i]
        for j in range(4):
            assert float(st[f"P[{i + 1},{j + 1}]"]) == f["P"][i][j]
    for i in range(3):
        assert float(st[f"Bp[{i + 1}]"]) == p.Bp[i]
        for j in range(3):
            assert float(st[f"Ap[{i + 1},{j + 1}]"]) == p.Ap[i, j]


def test_fmus_built_from_the_design_equal_the_inprocess_loop(lqr_build):
    """The three FMUs of ClosedLoop.ssp (our master, 5 s, robust MRAC, Lambda 0.8, rho 1)
    equal, bit for bit, the in-process loop of the core with the design's gains and P."""
    tmp, model, design, _ = lqr_build
    f = design["fmu"]
    res = run_ssp(tmp / "out" / "ClosedLoop.ssp", stop_time=5.0)
    p = model.plant
    cfg = core.make_controller(Ap=p.Ap, Bp=p.Bp, Cp=p.Cp, Kx=f["Kx"], Krc=f["Krc"],
                               P=f["P"], rho_lambda=1.0, rho_theta=1.0, mode=core.ROBUST)
    ref = simulate.run(simulate.LoopSetup(cfg, plant.plant_from_model(p, Lambda=0.8),
                                          command.make_command()), 5.0, 1e-3)
    for col in ("theta", "u", "lambda_hat[1]", "theta_hat[2]"):
        key = ("plant." if col == "theta" else "controller.") + col
        np.testing.assert_array_equal(res.data[key], ref[col])
    # and the P_auto path (P from q_P = 4 at initialization) gives the same run
    cfg_auto = core.make_controller(Ap=p.Ap, Bp=p.Bp, Cp=p.Cp, Kx=f["Kx"], Krc=f["Krc"],
                                    q_P=4.0, rho_lambda=1.0, rho_theta=1.0, mode=core.ROBUST)
    assert cfg_auto.P == cfg.P


@pytest.mark.parametrize("edit,match", [
    (lambda d: d.pop("fmu"), "fmu: expected an object, got no such key"),
    (lambda d: d["fmu"].pop("P"), "fmu: expected keys P"),
    (lambda d: d["fmu"].__setitem__("Kx", [0.0, 0.0, 0.0, 0.0]),
     "fmu.Kx: expected A_m = A \\+ B Kx\\^T Hurwitz"),
    (lambda d: d["fmu"].__setitem__("P", [[1.0, 0, 0, 0]] * 4), "fmu.P: expected"),
    (lambda d: d["fmu"].__setitem__("Krc", [1.0, 2.0]), "fmu.Krc: expected shape \\(4,\\)"),
    (lambda d: d["fmu"].__setitem__("model_dir", "/nonexistent"), "fmu.model_dir: expected"),
])
def test_bad_design_is_refused_with_the_key(lqr_build, tmp_path, edit, match):
    """A broken design.json: racfmu build exits 2 with one line naming the key; nothing
    is written."""
    _, _, _, text = lqr_build
    d = json.loads(text)
    edit(d)
    with pytest.raises(Exception, match=match):
        Design.from_json(d)
    (tmp_path / "bad.json").write_text(json.dumps(d))
    res = _cli("build", "--design", str(tmp_path / "bad.json"), "--out-dir", str(tmp_path / "o"))
    assert res.returncode == 2, res.stderr
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in res.stderr, res.stderr
    assert not (tmp_path / "o").exists()


def test_not_json_is_refused(tmp_path):
    (tmp_path / "d.json").write_text("{not json")
    res = _cli("build", "--design", str(tmp_path / "d.json"), "--out-dir", str(tmp_path / "o"))
    assert res.returncode == 2 and "not JSON" in res.stderr, res.stderr


@pytest.fixture(scope="module")
def rbf_build(tmp_path_factory):
    """A model copy whose controller regressor is the RBF network of design.toml."""
    tmp = tmp_path_factory.mktemp("rbf")
    mdir = _build_variant(tmp, {'regressor = "paper"': 'regressor = "rbf"'})
    return tmp, load_model(mdir), json.loads((tmp / "design.json").read_text())


def test_rbf_regressor_reaches_the_fmu(rbf_build):
    """The RBF regressor: theta_hat[1..5] follows the design's five RBFs (unit rad, an RBF
    being dimensionless); the plant keeps the paper's theta_p; the FMU loop equals the
    in-process loop with that regressor, on the plant with the matched sin(alpha) term;
    Theta(x) of an RBF is exp(-((alpha - c) / w)^2 / 2) (written here by hand)."""
    import math

    from fmpy import read_model_description
    from racfmu.runtime.common import regressor_values

    tmp, model, design = rbf_build
    f = design["fmu"]
    assert f["regressor_source"] == "rbf" and len(f["regressor"]) == 5
    centres = [math.degrees(b[1]) for b in f["regressor"]]
    assert centres == pytest.approx([-8.0, -4.0, 0.0, 4.0, 8.0])
    md = read_model_description(str(tmp / "out" / "RobustAdaptiveController.fmu"))
    th = [v for v in md.modelVariables if v.name.startswith("theta_hat[")]
    assert [v.name for v in th] == [f"theta_hat[{i}]" for i in range(1, 6)]
    assert {v.unit for v in th} == {"rad"}
    a = 0.03
    want = [math.exp(-0.5 * ((a - b[1]) / b[2]) ** 2) for b in f["regressor"]]
    assert regressor_values(tuple(tuple(b) for b in f["regressor"]), (a, 0.0, 0.0)) == \
        pytest.approx(want, rel=1e-15)
    res = run_ssp(tmp / "out" / "ClosedLoop.ssp", scenario="sin-lambda0.8-rho1",
                  stop_time=5.0)
    p = model.plant
    cfg = core.make_controller(Ap=p.Ap, Bp=p.Bp, Cp=p.Cp, Kx=f["Kx"], Krc=f["Krc"], P=f["P"],
                               rho_lambda=1.0, rho_theta=1.0, mode=core.ROBUST,
                               regressor=tuple(tuple(b) for b in f["regressor"]))
    pc = plant.make_plant(Ap=p.Ap, Bp=p.Bp, Lambda=0.8, theta_p=p.theta_p,
                          regressor=p.regressor, theta_sin=1.0,
                          disturbance=tuple((d.kind, d.amplitude, d.omega)
                                            for d in p.disturbance))
    ref = simulate.run(simulate.LoopSetup(cfg, pc, command.make_command()), 5.0, 1e-3)
    for col in ("theta", "u", "theta_hat[5]"):
        key = ("plant." if col == "theta" else "controller.") + col
        np.testing.assert_array_equal(res.data[key], ref[col])
    assert np.max(np.abs(ref["theta_hat[3]"])) > 0  # the RBF at 0 deg adapts
