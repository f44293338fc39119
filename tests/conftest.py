"""Shared fixtures: the shipped model and its design (computed once)."""

from __future__ import annotations

import pytest
from chost import compile_host
from racfmu.design import run_design
from racfmu.export.build import build_all
from racfmu.model import DEFAULT_MODEL_DIR, load_model

#: Scripts, not test modules: --doctest-modules must not import them.
collect_ignore = ["bench", "mutation"]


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
def native(built):
    """The native FMUs of that build: fmi2/, fmi3/, ClosedLoop.ssp, racloop.so."""
    return built / "native"


@pytest.fixture(scope="session")
def c_host(tmp_path_factory):
    """tests/c_host/fmi2_host.c compiled (skips when there is no C compiler)."""
    exe = compile_host(tmp_path_factory.mktemp("c_host"))
    if exe is None:
        pytest.skip("no C compiler")
    return exe


# ------------------------------------------------------------------ no silent skips
#: Skips allowed when CI=true, by the start of their reason: each says why it cannot be
#: a hidden failure. Every other skip fails a CI run (make test checks the tools first).
ALLOWED_SKIPS = {
    # only when the developer asked to rewrite the reference data (--write-regression-data)
    "regression data written": "an explicit switch, never set by .ci/run",
}


def _bad_skips(stats: dict) -> list[str]:
    """Skipped tests whose reason is not on ALLOWED_SKIPS, when CI=true (else none)."""
    import os

    if os.environ.get("CI", "").lower() != "true":
        return []
    bad = []
    for rep in stats.get("skipped", []):
        longrepr = rep.longrepr
        reason = (longrepr[2] if isinstance(longrepr, tuple) else str(longrepr))
        reason = reason.removeprefix("Skipped: ")
        if not any(reason.startswith(k) for k in ALLOWED_SKIPS):
            bad.append(f"{rep.nodeid}: {reason}")
    return bad


def pytest_sessionfinish(session, exitstatus):
    reporter = session.config.pluginmanager.get_plugin("terminalreporter")
    if exitstatus == 0 and reporter is not None and _bad_skips(reporter.stats):
        session.exitstatus = 1


def pytest_terminal_summary(terminalreporter, exitstatus, config):
    bad = _bad_skips(terminalreporter.stats)
    if bad:
        terminalreporter.write_line(f"CI=true: {len(bad)} test(s) skipped that must run "
                                    "(tests/conftest.py ALLOWED_SKIPS):", red=True)
        for line in bad:
            terminalreporter.write_line(f"  {line}", red=True)


@pytest.fixture
def model_copy(tmp_path):
    """A copy of the shipped model folder, for a test to edit."""
    import shutil

    from racfmu.model import DEFAULT_MODEL_DIR

    dst = tmp_path / "m"
    shutil.copytree(DEFAULT_MODEL_DIR, dst)
    return dst
