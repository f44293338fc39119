"""Typed exceptions of racfmu.

Every error a user can cause is one of these, so that the CLI can print one
readable line and exit with code 2, and the FMU adapters can turn it into an
fmi2Error status with a log message.
"""

from __future__ import annotations


class RacfmuError(Exception):
    """Base class of every error racfmu raises on bad input."""


class ArchiveError(RacfmuError):
    """An FMU or SSP archive that is not a zip, or a member that leaves its folder or
    inflates past the caps (:mod:`racfmu.battery.host`).
    """


class ModelError(RacfmuError, ValueError):
    """A model or parameter file is missing, malformed or inconsistent."""


class UncontrollableError(ModelError):
    """The (augmented) pair (A, B) is not controllable (section 2 of the paper)."""


class DesignInfeasible(RacfmuError, RuntimeError):
    """A semidefinite program of the design was infeasible or not solved."""


class ParameterError(RacfmuError, ValueError):
    """A runtime parameter or input is out of its admissible range."""


class Diverged(RacfmuError, ArithmeticError):
    """The closed loop went unstable (a state overflowed): a result, not a failure."""


class NotHurwitzError(ParameterError, ModelError):
    """A_m = A + B K_x^T is not Hurwitz (eq. 5/7): a bad Kx, in a model file or an FMU."""


class ClusterLost(RacfmuError):
    """The dask cluster went away while a batch ran: the scheduler, or workers beyond
    dask's retries (what was handed on before stays handed on).
    """
