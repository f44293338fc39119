"""Property-based tests (hypothesis) on the real FMUs.

- An FMU state saved at a random point and restored gives the same continuation, bit for
  bit, whatever the inputs before and after (fmi2GetFMUstate/fmi2SetFMUstate and the
  serialized form).
- Random valid parameters (control effectiveness, adaptation gains, disturbance scale,
  mode) keep every recorded signal of the closed loop finite: a run ends at the stop
  time or reports where it diverged, never with NaN or Inf.
"""

from __future__ import annotations

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from racfmu.cosim import run_ssp
from test_fmus import CTRL_OUT, Instance

inputs = st.tuples(st.floats(-0.2, 0.2), st.floats(-0.3, 0.3), st.floats(-0.3, 0.3),
                   st.floats(-1.0, 1.0))


def _drive(inst: Instance, k0: int, seq: list[tuple[float, ...]]) -> list[list[float]]:
    rows = []
    for k, (r, a, th, q) in enumerate(seq, k0):
        inst.set_named({"r": r, "alpha": a, "theta": th, "q": q})
        rows.append(inst.get(*CTRL_OUT))
        inst.fmu.doStep(k * 1e-3, 1e-3)
    return rows


@settings(max_examples=25, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(before=st.lists(inputs, min_size=0, max_size=40),
       after=st.lists(inputs, min_size=1, max_size=40),
       serialize=st.booleans())
def test_state_restored_at_a_random_point_continues_identically(built, before, after,
                                                                serialize):
    inst = Instance(built / "RobustAdaptiveController.fmu")
    inst.init(rho_lambda=10.0, rho_theta=10.0)
    _drive(inst, 0, before)
    state = inst.fmu.getFMUstate()
    first = _drive(inst, len(before), after)
    if serialize:
        state = inst.fmu.deSerializeFMUstate(inst.fmu.serializeFMUstate(state))
    inst.fmu.setFMUstate(state)
    second = _drive(inst, len(before), after)
    inst.close()
    assert first == second


@settings(max_examples=12, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(Lam=st.floats(0.3, 1.0), rho=st.floats(0.0, 100.0), d_scale=st.floats(0.0, 2.0),
       mode=st.sampled_from(["baseline", "mrac", "robust", "crm"]))
def test_random_valid_parameters_keep_the_closed_loop_finite(built, Lam, rho, d_scale, mode):
    res = run_ssp(built / "ClosedLoop.ssp", mode=mode, stop_time=1.0,
                  overrides={"plant": {"Lambda": Lam, "d_scale": d_scale},
                             "controller": {"rho_lambda": rho, "rho_theta": rho,
                                            "crm_gain": 10.0}})
    data = res.data
    for name in data.dtype.names:
        assert np.all(np.isfinite(data[name])), name
    assert res.diverged_at is not None or len(data) == 1001
