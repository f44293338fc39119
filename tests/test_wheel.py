"""The installed wheel works outside the source tree: it carries the slaves, the shim
source, the shipped model and the SSP data (``pip install .``, then ``racfmu design`` and
``racfmu build`` from another folder)."""

from __future__ import annotations

import os
import subprocess
import sys
import sysconfig
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def installed(tmp_path_factory) -> tuple[Path, dict[str, str]]:
    """racfmu's wheel, built from this checkout and installed into a folder of its own; the
    dependencies come from the venv, without the .pth files of its editable install."""
    tmp = tmp_path_factory.mktemp("wheel")
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps",
                    "-q", "-w", str(tmp / "dist"), str(ROOT)], check=True, timeout=300)
    wheel = next((tmp / "dist").glob("racfmu-*.whl"))
    subprocess.run([sys.executable, "-m", "pip", "install", "--no-deps", "-q", "--target",
                    str(tmp / "site"), str(wheel)], check=True, timeout=300)
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(
        [str(tmp / "site"), sysconfig.get_paths()["purelib"]]))
    return tmp, env


def _run(tmp: Path, env: dict[str, str], *args: str) -> subprocess.CompletedProcess:
    work = tmp / "elsewhere"
    work.mkdir(exist_ok=True)
    return subprocess.run([sys.executable, "-S", "-m", "racfmu.cli", *args], cwd=work, env=env,
                          capture_output=True, text=True, timeout=600)


def test_wheel_carries_its_data(installed):
    tmp, _ = installed
    names = zipfile.ZipFile(next((tmp / "dist").glob("racfmu-*.whl"))).namelist()
    for member in ("racfmu/fmi/slaves/RobustAdaptiveController.py",
                   "racfmu/c/shim/racfmu_shim.c", "racfmu/c/loop/loop.c",
                   "racfmu/c/models/plant/model_vars.h", "racfmu/c/fmi/fmu_common.c",
                   "racfmu/data/models/gtm_m08_30kft/plant.toml",
                   "racfmu/data/models/gtm_m08_30kft/design.toml",
                   "racfmu/data/models/gtm_m08_30kft/inputs/controller_in.csv",
                   "racfmu/data/ssp/SystemStructure.ssd",
                   "racfmu/data/ssp/resources/lambda0.8-rho1.plant.ssv"):
        assert member in names, member


def test_design_and_build_from_another_folder(installed):
    """The installed racfmu (not this checkout: the module path is checked) designs and
    builds the FMUs and ClosedLoop.ssp into build/ of the folder it runs in."""
    tmp, env = installed
    res = _run(tmp, env, "design")
    assert res.returncode == 0, res.stderr
    assert "the controller FMU (racfmu build) starts from" in res.stdout
    res = _run(tmp, env, "build")
    assert res.returncode == 0, res.stderr
    out = tmp / "elsewhere" / "build"
    for name in ("RobustAdaptiveController.fmu", "AircraftShortPeriod.fmu", "PitchCommand.fmu",
                 "ClosedLoop.ssp"):
        assert (out / name).is_file(), name
    where = subprocess.run([sys.executable, "-S", "-c", "import racfmu; print(racfmu.__file__)"],
                           cwd=tmp / "elsewhere", env=env, capture_output=True, text=True)
    assert where.stdout.strip().startswith(str(tmp / "site")), where.stdout
    res = _run(tmp, env, "simulate", str(out / "ClosedLoop.ssp"), "--stop-time", "0.5",
               "--out", str(out / "run.csv"), "--quiet")
    assert res.returncode == 0, res.stderr
    assert len((out / "run.csv").read_text().splitlines()) == 502
