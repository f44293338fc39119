"""`racfmu design`: JSON contract and every error path (exit 2, one line, no traceback)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

from racfmu.cli import main


def run_cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "racfmu.cli", *args], capture_output=True, text=True, timeout=120
    )


def test_design_json_keys_and_values():
    res = run_cli("design", "--json")
    assert res.returncode == 0, res.stderr
    d = json.loads(res.stdout)
    for key in ("Kx", "Am_eigenvalues", "P", "Krc", "gamma", "hinf_norm", "Lambda_range",
                "paper", "ultimate_bound"):
        assert key in d
    assert len(d["Kx"]) == 4 and len(d["Krc"]) == 4
    assert len(d["P"]) == 4 and all(len(r) == 4 for r in d["P"])
    assert all(len(z) == 2 and z[0] < 0 for z in d["Am_eigenvalues"])
    assert d["Lambda_range"] == [0.5, 1.0]
    assert d["hinf_norm"] <= d["gamma"] * (1 + 1e-6)
    assert d["paper"]["Krc"] == [17.9856, 251.507, 56.988, -181.7316]
    assert d["paper"]["theorem1_as_printed"]["degenerate"] is True
    assert d["paper"]["hinf_norm"] <= d["paper"]["gamma"] * (1 + 1e-6)


def test_design_summary_is_readable(capsys):
    assert main(["design"]) == 0
    out = capsys.readouterr().out
    assert "Theorem 1 as printed" in out and "degenerate" in out
    assert "||T_we||inf" in out


def _edit(path: Path, old: str, new: str) -> None:
    text = path.read_text()
    assert old in text, old
    path.write_text(text.replace(old, new, 1))


def _assert_clean_error(res: subprocess.CompletedProcess, match: str) -> None:
    assert res.returncode == 2, (res.stdout, res.stderr)
    assert "Traceback" not in res.stderr
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1, res.stderr
    assert match in lines[0], lines[0]
    assert res.stdout == ""


def test_missing_model_folder(tmp_path):
    _assert_clean_error(run_cli("design", str(tmp_path / "nope")), "model folder not found")


def test_missing_file(model_copy):
    (model_copy / "design.toml").unlink()
    _assert_clean_error(run_cli("design", str(model_copy)), "design.toml: file not found")


def test_malformed_toml(model_copy):
    _edit(model_copy / "plant.toml", "[plant]", "[plant")
    _assert_clean_error(run_cli("design", str(model_copy)), "malformed TOML")


def test_wrong_matrix_shape(model_copy):
    _edit(model_copy / "plant.toml", "Bp = [-0.0573, 0.0, -3.5352]", "Bp = [-0.0573, 0.0]")
    _assert_clean_error(run_cli("design", str(model_copy)), "plant.Bp: expected shape (3,)")


def test_non_finite_number(model_copy):
    _edit(model_copy / "plant.toml", "[-0.7018, 0.0, 0.9761]", "[-0.7018, nan, 0.9761]")
    _assert_clean_error(run_cli("design", str(model_copy)), "plant.Ap: expected finite numbers")


def test_uncontrollable_pair(model_copy):
    _edit(model_copy / "plant.toml", "Bp = [-0.0573, 0.0, -3.5352]", "Bp = [0.0, 0.0, 0.0]")
    _assert_clean_error(run_cli("design", str(model_copy)), "is not controllable")


def test_infeasible_lmi(model_copy):
    # A pole disk of 0.1 rad/s cannot hold A_m's own poles: the synthesis LMI is infeasible.
    _edit(model_copy / "design.toml", "max_pole_radius = 200.0", "max_pole_radius = 0.1")
    _assert_clean_error(run_cli("design", str(model_copy)), "robust H-inf synthesis of K_rc")


def test_bad_option_is_one_line():
    res = run_cli("design", "--solver", "MOSEK")
    _assert_clean_error(res, "invalid choice")


def test_adaptive_law_P_from_the_lmi(model_copy):
    """design.toml adaptive_law.P = "lmi": the reported P is the synthesis's X^-1, for
    which eq. 25's Q is positive definite with the synthesized K_rc (ultimate bound valid)."""
    _edit(model_copy / "design.toml", 'P = "lyapunov"', 'P = "lmi"')
    res = run_cli("design", str(model_copy), "--json")
    assert res.returncode == 0, res.stderr
    d = json.loads(res.stdout)
    assert d["P_source"] == "lmi"
    assert d["P"] == d["synthesis"]["P"]
    assert d["ultimate_bound"]["synthesized_Krc_with_its_P"]["valid"]


def test_unknown_P_source(model_copy):
    _edit(model_copy / "design.toml", 'P = "lyapunov"', 'P = "riccati"')
    _assert_clean_error(run_cli("design", str(model_copy)), "adaptive_law.P must be")
