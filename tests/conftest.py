"""Shared fixtures: the shipped model and its design (computed once)."""

from __future__ import annotations

import pytest
from chost import compile_host
from racfmu.design import run_design
from racfmu.fmubuild import build_all
from racfmu.model import DEFAULT_MODEL_DIR, load_model


@pytest.fixture(scope="session")
def model():
    return load_model(DEFAULT_MODEL_DIR)


@pytest.fixture(scope="session")
def design(model):
    return run_design(model)


def pytest_addoption(parser):
    parser.addoption(
        "--write-regression-data", action="store_true", default=False,
        help="rewrite tests/data/*.json from the current code instead of comparing to them",
    )


@pytest.fixture
def write_regression_data(request) -> bool:
    return bool(request.config.getoption("--write-regression-data"))


@pytest.fixture(scope="session")
def built(tmp_path_factory):
    """The FMUs, ClosedLoop.ssp and ClosedLoop.fmu, built once into a temporary folder."""
    out = tmp_path_factory.mktemp("fmus")
    build_all(out)
    return out


@pytest.fixture(scope="session")
def c_host(tmp_path_factory):
    """tests/c_host/fmi2_host.c compiled (skips when there is no C compiler)."""
    exe = compile_host(tmp_path_factory.mktemp("c_host"))
    if exe is None:
        pytest.skip("no C compiler")
    return exe
