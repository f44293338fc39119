"""In-process closed-loop simulation with the core (no FMUs).

The same fixed-step Gauss-Seidel scheme as the FMU master (:mod:`racfmu.cosim`):
at t_k = k h the command r(t_k) and the plant state x_p(t_k) go into the
controller, whose u(t_k) (direct feedthrough) is held by the plant over
[t_k, t_k + h]. Time is a step count, never a running sum.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from racfmu.runtime import command as cmd
from racfmu.runtime import core, plant
from racfmu.runtime.common import n_steps

#: Recorded signals, in column order (time first).
COLUMNS = (
    "time", "r", "alpha", "theta", "q", "u", "u_bl", "u_ad", "u_rc", "xe",
    "xm[1]", "xm[2]", "xm[3]", "xm[4]", "e[1]", "e[2]", "e[3]", "e[4]",
    "lambda_hat[1]", "lambda_hat[2]", "lambda_hat[3]", "lambda_hat[4]",
    "theta_hat[1]", "theta_hat[2]",
)


@dataclass(frozen=True)
class LoopSetup:
    """The three parts of the closed loop and their initial plant state."""

    controller: core.ControllerConfig
    plant: plant.PlantConfig
    command: cmd.CommandConfig
    xp0: tuple[float, ...] = (0.0, 0.0, 0.0)


def run(setup: LoopSetup, stop_time: float, h: float) -> np.ndarray:
    """Simulate the closed loop on the grid t_k = k h, k = 0..N.

    Returns
    -------
    ndarray
        Structured array with the fields :data:`COLUMNS` (time first), one
        row per communication point; angles in rad.
    """
    N = n_steps(stop_time, h)
    ccfg, pcfg, rcfg = setup.controller, setup.plant, setup.command
    out = np.zeros((N + 1, len(COLUMNS)))
    s = core.initial_state(ccfg)
    xp = plant.initial_state(pcfg, setup.xp0)
    n, n_p = ccfg.n, pcfg.n_p
    noisy = any(pcfg.noise_std)
    u_prev = ua_prev = None  # the last command and the last deflection (rate limits)
    h_prev = 0.0
    for k in range(N + 1):
        t = k * h
        r = cmd.pitch_command(rcfg, t)
        y = xp[:n_p]  # measured aircraft states (not the actuator)
        if noisy:
            y = tuple(a + b for a, b in zip(y, plant.sensor_noise(pcfg, t), strict=True))
        co = core.control(ccfg, s, y, u_prev, h_prev)
        out[k] = (t, r, *y, co.u, co.u_bl, co.u_ad, co.u_rc, s[0], *s[1 : 1 + n], *co.e,
                  *s[1 + n :])
        if k == N:
            break
        s = core.step(ccfg, s, r, y, h, co.u_unlimited - co.u)
        ua = plant.actuate(pcfg, co.u, ua_prev, h_prev)
        xp = plant.step(pcfg, t, xp, ua, h)
        u_prev, ua_prev, h_prev = co.u, ua, h
    return np.rec.fromarrays(out.T, names=[c for c in COLUMNS])
