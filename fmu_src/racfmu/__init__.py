"""racfmu: robust adaptive flight control packaged as FMI 2.0 co-simulation FMUs.

The package follows the paper's equation numbers (eq. N) throughout. Subpackages in the
order the data flows (each imports only from those before it):

``errors``, ``model`` (aircraft data of models/) -> ``runtime`` (numpy only: what runs in
the FMUs) -> ``design`` (offline: LQR, P, LMIs, certificates, bounds) -> ``fmi`` (the
slaves' machinery, the FMU build, checks) -> ``cosim`` (the SSP master) -> ``study``
(in-process simulation, reproduction runs, metrics, claims, report) -> ``cli``.
"""

__version__ = "0.1.0"
