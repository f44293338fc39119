"""pytest plugin of ``make mutation`` only: run the cheapest tests first, and compute the
design once per test.

mutmut runs a mutant's tests with ``-x`` in an arbitrary order; killing it with a
millisecond closed-form test before a test that needs the whole design (the session
fixture ``design``, seconds of SDP solves) is what keeps the run within its time budget.
Order: tests without the ``design`` fixture first, then by the call time mutmut measured.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

_STATS = Path("mutmut-stats.json")  # mutmut runs the tests from inside mutants/


def pytest_collection_modifyitems(session, config, items):  # noqa: ARG001
    try:
        durations = json.loads(_STATS.read_text())["duration_by_test"]
    except (OSError, ValueError, KeyError):
        return  # the stats run itself: nothing measured yet
    items.sort(key=lambda it: ("design" in it.fixturenames, durations.get(it.nodeid, 0.0)))


@pytest.fixture
def design(model):
    """The session fixture of the same name, per test: mutmut credits a function to the
    tests during which it ran, so with a session fixture only the first test that asks for
    the design would be run against the design's mutants."""
    from racfmu.design import run_design

    return run_design(model)
