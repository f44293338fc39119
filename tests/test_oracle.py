"""Independent oracles at the FMU level: the FMUs, run by a real master, against
tests/reference_ct.py (the paper's closed loop as one ODE, written without racfmu).

The core-vs-FMU bit-identity tests (test_fmus.py) prove the adapters; these would fail
when an equation of racfmu is wrong (checked: the adaptive law's sign flipped, the
disturbance frequency 10 -> 11 rad/s).
"""

from __future__ import annotations

import numpy as np
import pytest


@pytest.mark.parametrize("mode,name", [(0, "baseline"), (1, "mrac"), (2, "robust"),
                                       (3, "crm")])
def test_fmus_through_the_ssp_match_the_continuous_time_reference(built, mode, name):
    """The three FMUs co-simulated through ClosedLoop.ssp (our master, Lambda 0.8, rho 1)
    in every controller mode against tests/reference_ct.py, the paper's closed loop
    (eq. 1-14) solved as one ODE without racfmu. Holding u over a communication step is a
    first-order error: the tolerance is 0.1 rad/s * h (measured up to 0.015 rad/s * h)
    and halving h must halve the error (ratio 1.6-2.4), which a wrong equation would not
    give; lambda_hat[1] and theta_hat[1] (eq. 10) are held to 10 % of their range.
    Caught: the adaptive law's sign flipped (mrac, robust, crm), the disturbance frequency
    10 -> 11 rad/s (all four). CRM with l = 10 rad/s."""
    import reference_ct as ref
    from racfmu.cosim import run_ssp

    over = {"controller": {"crm_gain": 10.0}} if name == "crm" else None
    errs = {}
    for h, stop in ((1e-3, 10.0), (5e-4, 2.0)):
        data = run_ssp(built / "ClosedLoop.ssp", mode=name, stop_time=stop, step_size=h,
                       overrides=over).data
        z = ref.solve(0.8, 1.0, mode == 2, np.asarray(data["time"]), mode=mode,
                      crm_gain=10.0 if name == "crm" else 0.0)
        errs[h] = np.abs(data["plant.theta"] - z[:, 1])
        assert np.max(errs[h]) < 0.1 * h, (h, np.max(errs[h]))
        assert np.max(np.abs(z[:, 1])) > 0.02  # theta moved: not a trivial comparison
        for col, k in (("controller.lambda_hat[1]", 8), ("controller.theta_hat[1]", 12)):
            # eq. 10: within 10 % of the estimate's range (measured <= 3 % at 1 ms; in
            # robust MRAC the estimates stay small, so an absolute bound would see nothing)
            scale = np.max(np.abs(z[:, k]))
            assert (scale == 0) == (mode == 0), (col, scale)
            dev = np.max(np.abs(data[col] - z[:, k]))
            assert dev <= 0.1 * scale, (col, h, dev, scale)
    n = 2001  # the first 2 s of the 1 ms run, against the 0.5 ms run
    ratio = np.max(errs[1e-3][:n]) / np.max(errs[5e-4])
    assert 1.6 < ratio < 2.4, ratio
