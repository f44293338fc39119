"""Our two co-simulation masters of ClosedLoop.ssp, one scheme (Gauss-Seidel, DESIGN §3).

- :mod:`racfmu.cosim.master`: in Python over fmpy, for any FMI 2.0 (or 3.0) co-simulation
  FMU: :func:`run_ssp`, :class:`Session`, :func:`run_parameters` (every value checked);
- :mod:`racfmu.cosim.cloop`: the same loop compiled (``loop.c`` beside it) and driven through
  ctypes, :class:`CSession`, for the native FMUs of a campaign.

This module only re-exports their public names.
"""

from racfmu.cosim.cloop import CSession
from racfmu.cosim.master import (
    MAX_RECORD_BYTES,
    MODES,
    CosimError,
    CosimResult,
    Session,
    check_record,
    record_plan,
    run_grid,
    run_parameters,
    run_ssp,
    write_csv,
)

__all__ = ["MAX_RECORD_BYTES", "MODES", "CSession", "CosimError", "CosimResult", "Session",
           "check_record", "record_plan", "run_grid",
           "run_parameters", "run_ssp", "write_csv"]
