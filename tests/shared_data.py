"""Test data that lives beside the repository, in ../shared (never in the repository).

A clone with nothing beside it has none of it: each test that needs it skips, with a reason
that names the missing folder; under ``CI=true`` such a skip fails the run
(tests/conftest.py ``ALLOWED_SKIPS``), as a missing required tool does. No test calls a
command with an empty list of files because the folder is absent.

- ``reference-fmus/``: the FMI standard's Reference FMUs (FMI 2.0 and 3.0, ME and CS);
- ``tools/``: the source of fmusim 0.0.39 and FMI Library, with their build scripts.
"""

from __future__ import annotations

from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
#: The shared test data beside the repository.
SHARED = ROOT.parent / "shared"
REFERENCE = SHARED / "reference-fmus"
TOOLS = SHARED / "tools"


def missing_reason(path: Path) -> str:
    """The skip reason for test data that is not there: it names the folder."""
    return (f"needs ../shared/{path.relative_to(SHARED)} beside the clone (test data, not "
            f"in the repository): {path} does not exist")


def need(path: Path) -> Path:
    """``path`` (under ../shared) if it exists, else skip the calling test naming it."""
    if not path.exists():
        pytest.skip(missing_reason(path))
    return path


def reference_fmus(pattern: str = "fmi*/*.fmu") -> list:
    """The Reference FMUs matching ``pattern``, as pytest parameters; when the folder is
    absent, one parameter that skips naming it (never an empty parameter set)."""
    found = sorted(REFERENCE.glob(pattern)) if REFERENCE.is_dir() else []
    if found:
        return found
    return [pytest.param(None, id="no-reference-fmus",
                         marks=pytest.mark.skip(reason=missing_reason(REFERENCE)))]
