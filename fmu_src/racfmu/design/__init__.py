"""Offline controller design (paper sections 3.1-3.4).

State augmentation (eq. 3-4), LQR-PI baseline (eq. 7), the matrix P of the
adaptive law (eq. 10), Theorem 1 exactly as printed (eq. 16/21) and its
certificate form (eq. 19/20), a well-posed robust H-infinity synthesis of
K_rc, independent certificates of every K_rc, and the ultimate bound of
eq. 27-31.

Conventions: m = 1 (one elevator), so K_x and K_rc are stored as 1-D arrays
of length n = 4 with u_bl = K_x . x (eq. 7) and u_rc = K_rc . e (eq. 11).
The equations live by topic: :mod:`.lqr` (eq. 3-7, 10), :mod:`.hinf` (eq. 16-21 and the
synthesis), :mod:`.certificate` (norms, eq. 27-31), :mod:`.pipeline` (the whole design);
this module only re-exports them. cvxpy is imported inside :mod:`.hinf` only; the FMU
runtime never imports this package.
"""

from __future__ import annotations

from racfmu.design.certificate import (
    GainCertificate,
    certify_gain,
    parameter_error_bounds,
    ultimate_bound,
)
from racfmu.design.document import Design
from racfmu.design.hinf import (
    Synthesis,
    Theorem1Result,
    eq16_nu_max,
    eq19_gamma,
    gain_lmi_gamma,
    synthesize_krc,
    theorem1_as_printed,
)
from racfmu.design.lqr import baseline_gain, check_controllable, lqr_gain, lyapunov_P
from racfmu.design.pipeline import designed, fmu_parameters, run_design
from racfmu.design.summary import summary_text
from racfmu.runtime.linear import (
    Augmented,
    augment,
    closed_loop_matrix,
    is_hurwitz,
    lyapunov_solve,
    reference_matrix,
)

__all__ = ["Augmented", "Design", "GainCertificate", "Synthesis", "Theorem1Result", "augment",
           "baseline_gain", "certify_gain", "check_controllable", "closed_loop_matrix", "designed",
           "eq16_nu_max", "eq19_gamma", "fmu_parameters", "gain_lmi_gamma", "is_hurwitz",
           "lqr_gain", "lyapunov_P", "lyapunov_solve", "parameter_error_bounds",
           "reference_matrix", "run_design", "summary_text", "synthesize_krc",
           "theorem1_as_printed", "ultimate_bound"]
