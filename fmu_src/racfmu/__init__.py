"""racfmu: robust adaptive flight control packaged as FMI 2.0 co-simulation FMUs.

The package follows the paper's equation numbers (eq. N) throughout:
``racfmu.model`` reads aircraft data, ``racfmu.design`` is the offline design
(eq. 2-7, 16-21, 27-31), ``racfmu.core`` and ``racfmu.plant`` are the numpy-only
runtime used by the FMUs and by the in-process simulator.
"""

__version__ = "0.1.0"
