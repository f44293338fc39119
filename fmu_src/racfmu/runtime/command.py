"""Pitch-angle command signals r(t) (paper section 4: a 5 deg square wave).

Standard library only; used by the ``PitchCommand`` FMU and the simulator.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from racfmu.errors import ParameterError

SQUARE, STEP, DOUBLET, SINE = 0, 1, 2, 3
SIGNAL_NAMES = {SQUARE: "square", STEP: "step", DOUBLET: "doublet", SINE: "sine"}

#: Tolerance on switching instants, so that t = k h lands on the intended side
#: of a switch despite round-off in k h (e.g. 30000 * 0.001).
_SWITCH_TOL = 1e-9


@dataclass(frozen=True)
class CommandConfig:
    """Pitch command parameters.

    Attributes
    ----------
    signal : int
        0 square wave (default), 1 step, 2 doublet, 3 sine.
    amplitude : float
        [rad]; default 5 deg.
    omega : float
        [rad/s] of the square wave and the sine; default pi/30 (half period 30 s).
    t0 : float
        Start time [s] of the step, doublet and sine.
    width : float
        Duration [s] of each half of the doublet.
    offset : float
        Constant added to the signal [rad].
    """

    signal: int = SQUARE
    amplitude: float = math.radians(5.0)
    omega: float = math.pi / 30.0
    t0: float = 0.0
    width: float = 1.0
    offset: float = 0.0


def make_command(**kwargs: Any) -> CommandConfig:
    """Validate command parameters; raises :class:`ParameterError` naming the bad one."""
    cfg = CommandConfig(**kwargs)
    if cfg.signal not in SIGNAL_NAMES:
        raise ParameterError(f"signal: expected one of 0, 1, 2, 3, got {cfg.signal}")
    for name in ("amplitude", "omega", "t0", "width", "offset"):
        v = float(getattr(cfg, name))
        if not math.isfinite(v):
            raise ParameterError(f"{name}: expected a finite number, got {v}")
    if cfg.signal in (SQUARE, SINE) and cfg.omega <= 0:
        raise ParameterError(f"omega: expected > 0, got {cfg.omega:g}")
    if cfg.signal == DOUBLET and cfg.width <= 0:
        raise ParameterError(f"width: expected > 0, got {cfg.width:g}")
    return cfg


def pitch_command(cfg: CommandConfig, t: float) -> float:
    """r(t) [rad].

    Square wave: +amplitude on [0, pi/omega), -amplitude on [pi/omega, 2 pi/omega), ...
    (starting positive, as in the paper's Figures 1, 5, 9).
    """
    a = cfg.amplitude
    if cfg.signal == SQUARE:
        k = math.floor(t * cfg.omega / math.pi + _SWITCH_TOL)
        return cfg.offset + (a if k % 2 == 0 else -a)
    if cfg.signal == STEP:
        return cfg.offset + (a if t >= cfg.t0 - _SWITCH_TOL else 0.0)
    if cfg.signal == DOUBLET:
        tau = t - cfg.t0
        if tau < -_SWITCH_TOL or tau >= 2 * cfg.width - _SWITCH_TOL:
            return cfg.offset
        return cfg.offset + (a if tau < cfg.width - _SWITCH_TOL else -a)
    return cfg.offset + (a * math.sin(cfg.omega * (t - cfg.t0)) if t >= cfg.t0 else 0.0)
