"""Shared fixtures: the shipped model and its design (computed once)."""

from __future__ import annotations

import pytest
from racfmu.design import run_design
from racfmu.model import DEFAULT_MODEL_DIR, load_model


@pytest.fixture(scope="session")
def model():
    return load_model(DEFAULT_MODEL_DIR)


@pytest.fixture(scope="session")
def design(model):
    return run_design(model)
