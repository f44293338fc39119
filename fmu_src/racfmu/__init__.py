"""racfmu: robust adaptive flight control packaged as FMI 2.0 co-simulation FMUs.

The package follows the paper's equation numbers (eq. N) throughout. Subpackages in the
order the data flows (each imports only from those before it):

``errors``, ``model`` (aircraft data of models/) -> ``runtime`` (numpy only: what runs in
the FMUs) -> ``design`` (offline: LQR, P, LMIs, certificates, bounds) -> ``fmi`` (the
slaves' machinery, the FMU build, checks) -> ``cosim`` (the SSP master) -> ``study``
(in-process simulation, reproduction runs, metrics, claims, report) -> ``cli``.
"""

from __future__ import annotations

import importlib
from typing import Any

__version__ = "0.1.0"

#: The public API (docs/api.md), each name from the module that defines it. Imported when
#: first asked for (``racfmu.run_ssp``), so that ``import racfmu``, which every FMU does
#: for its runtime, stays as light as the runtime itself.
_API = {
    "RacfmuError": "racfmu.errors",
    "load_model": "racfmu.model",
    "Design": "racfmu.design",
    "run_design": "racfmu.design",
    "FmuDesign": "racfmu.runtime.fmu_design",
    "safe_envelope": "racfmu.design.envelope",
    "check_envelope": "racfmu.design.envelope",
    "make_rta": "racfmu.runtime.assurance",
    "build_all": "racfmu.export.build",
    "run_ssp": "racfmu.cosim",
    "Session": "racfmu.cosim",
    "CSession": "racfmu.cosim",
    "CosimResult": "racfmu.cosim",
    "run_battery": "racfmu.battery.harness",
    "read_spec": "racfmu.campaign",
    "run_campaign": "racfmu.campaign",
    "load_results": "racfmu.campaign",
}
__all__ = ["__version__", *_API]


def __getattr__(name: str) -> Any:
    """The public API's names, imported on first use (PEP 562)."""
    if name in _API:
        value = getattr(importlib.import_module(_API[name]), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'racfmu' has no attribute {name!r}")


def __dir__() -> list[str]:
    """The module's names and the public API's."""
    return sorted({*globals(), *_API})
