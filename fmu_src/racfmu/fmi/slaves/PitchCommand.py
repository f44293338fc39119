"""FMU adapter: pitch-angle command r(t) (paper section 4: 5 deg square wave, pi/30 rad/s).

A thin pythonfmu facade over :mod:`racfmu.runtime.command`; variables:
:func:`racfmu.fmi.interface.command`.
"""

from __future__ import annotations

import math

from racfmu import __version__
from racfmu.fmi import interface
from racfmu.fmi.slave import AdapterSlave, check_package
from racfmu.runtime import command

PACKAGE_DIGEST = "@@PACKAGE_DIGEST@@"  # replaced by racfmu build


class PitchCommand(AdapterSlave):
    """r(t): square wave (default), step, doublet or sine."""

    description = "Pitch-angle command: square wave, step, doublet or sine"
    author = "racfmu"
    version = __version__
    # DefaultExperiment: written by racfmu build from ssp/SystemStructure.ssd (one place)

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        check_package(PACKAGE_DIGEST, "PitchCommand", self.resources)
        self.register(interface.command())
        self.cfg: command.CommandConfig | None = None
        self.t = 0.0

    def setup_experiment(self, start_time, stop_time, tolerance):
        """fmi2SetupExperiment: the command's clock starts at the start time."""
        self.t = float(start_time)

    def configure(self):
        """The pitch command r(t) from the parameters (signal, amplitude, omega, ...)."""
        v = self.values
        self.cfg = command.make_command(
            signal=int(v["signal"]), amplitude=v["amplitude"], omega=v["omega"], t0=v["t0"],
            width=v["width"], offset=v["offset"],
        )
        if not math.isfinite(self.t):
            raise command.ParameterError(f"start time: expected finite, got {self.t}")

    def advance(self, t, h):
        """The clock to t + h (r is a function of time only)."""
        self.t = t + h

    def compute_outputs(self):
        """The command r at the current time."""
        return (command.pitch_command(self.cfg, self.t),)

    def internal_state(self):
        """The clock."""
        return [self.t]

    def restore_internal_state(self, data):
        """Set the clock."""
        self.t = float(data[0])
