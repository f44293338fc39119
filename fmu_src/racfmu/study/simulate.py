"""In-process closed-loop simulation with the core (no FMUs).

The same fixed-step Gauss-Seidel scheme as the FMU master (:mod:`racfmu.cosim`):
at t_k = k h the command r(t_k) and the plant state x_p(t_k) go into the
controller, whose u(t_k) (direct feedthrough) is held by the plant over
[t_k, t_k + h]. Time is a step count, never a running sum.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from racfmu.runtime import assurance, core, plant
from racfmu.runtime import command as cmd
from racfmu.runtime.common import n_steps

#: The run-time assurance monitor's signals, recorded when the loop has a monitor.
RTA_COLUMNS = ("V", "rta_active", "rta_reason", "rta_switches")


def columns(n: int, n_theta: int, monitor: bool = False) -> tuple[str, ...]:
    """The recorded signals for an augmented state of size n and n_theta basis functions
    (time first), and :data:`RTA_COLUMNS` with a ``monitor``.
    """
    return ("time", "r", "alpha", "theta", "q", "u", "u_bl", "u_ad", "u_rc", "xe",
            *(f"xm[{i}]" for i in range(1, n + 1)), *(f"e[{i}]" for i in range(1, n + 1)),
            *(f"lambda_hat[{i}]" for i in range(1, n + 1)),
            *(f"theta_hat[{i}]" for i in range(1, n_theta + 1)),
            *(RTA_COLUMNS if monitor else ()))


#: The signals of the paper's loop (n = 4, Theta = [alpha^2, alpha^3]).
COLUMNS = columns(4, 2)


@dataclass(frozen=True)
class LoopSetup:
    """The three parts of the closed loop and their initial plant state."""

    controller: core.ControllerConfig
    plant: plant.PlantConfig
    command: cmd.CommandConfig
    xp0: tuple[float, ...] = (0.0, 0.0, 0.0)
    #: the run-time assurance monitor (None: none; its signals are not recorded)
    rta: assurance.RtaConfig | None = None


def run(setup: LoopSetup, stop_time: float, h: float) -> np.ndarray:
    """Simulate the closed loop on the grid t_k = k h, k = 0..N.

    Returns
    -------
    ndarray
        Structured array with the fields of :func:`columns` (time first), one
        row per communication point; angles in rad.
    """
    N = n_steps(stop_time, h)
    ccfg, pcfg, rcfg = setup.controller, setup.plant, setup.command
    rta = setup.rta
    names = columns(ccfg.n, len(ccfg.regressor), rta is not None)
    out = np.zeros((N + 1, len(names)))
    s = core.initial_state(ccfg)
    mon = assurance.MONITOR_START
    xp = plant.initial_state(pcfg, setup.xp0)
    n = ccfg.n
    u_prev = ua_prev = None  # the last command and the last deflection (rate limits)
    h_prev = 0.0
    for k in range(N + 1):
        t = k * h
        r = cmd.pitch_command(rcfg, t)
        y = plant.measure(pcfg, xp, t)  # measured aircraft states (not the actuator)
        if rta is None:
            co = core.control(ccfg, s, y, u_prev, h_prev)
            extra: tuple[float, ...] = ()
        else:
            sent = assurance.command(ccfg, rta, mon, s, r, y, u_prev, h_prev)
            co, extra = sent.out, (sent.V, *sent.monitor[:3])
        out[k] = (t, r, *y, co.u, co.u_bl, co.u_ad, co.u_rc, s[0], *s[1 : 1 + n], *co.e,
                  *s[1 + n : ccfg.l1_offset], *extra)
        if k == N:
            break
        if rta is None:
            s = core.step(ccfg, s, r, y, h, co.u_unlimited - co.u, co.u)
        else:
            s, mon = assurance.advance(ccfg, rta, sent, s, r, y, h, h_prev)
        ua = plant.actuate(pcfg, co.u, ua_prev, h_prev)
        xp = plant.step(pcfg, t, xp, ua, h)
        u_prev, ua_prev, h_prev = co.u, ua, h
    return np.rec.fromarrays(out.T, names=list(names))
