"""FMU adapter: pitch-angle command r(t) (paper section 4: 5 deg square wave, pi/30 rad/s).

A thin pythonfmu facade over :mod:`racfmu.runtime.command`.
"""

from __future__ import annotations

import math

from pythonfmu import Fmi2Causality
from racfmu import __version__
from racfmu.fmi.slave import AdapterSlave, check_package
from racfmu.runtime import command

PACKAGE_DIGEST = "@@PACKAGE_DIGEST@@"  # replaced by build/build_fmus.py

PAR = Fmi2Causality.parameter


class PitchCommand(AdapterSlave):
    """r(t): square wave (default), step, doublet or sine."""

    description = "Pitch-angle command: square wave, step, doublet or sine"
    author = "racfmu"
    version = __version__
    # DefaultExperiment: written by racfmu build from ssp/SystemStructure.ssd (one place)

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        check_package(PACKAGE_DIGEST, "PitchCommand", self.resources)
        d = command.CommandConfig()
        self.cfg: command.CommandConfig | None = None
        self.t = 0.0
        self.add_real("r", Fmi2Causality.output, command.pitch_command(d, 0.0), "rad",
                      "pitch-angle command")
        self.add_integer("signal", d.signal, "0 square wave, 1 step, 2 doublet, 3 sine",
                         choices=range(4))
        self.add_real("amplitude", PAR, d.amplitude, "rad", "amplitude (default 5 deg)")
        self.add_real("omega", PAR, d.omega, "rad/s", "square-wave / sine frequency")
        self.add_real("t0", PAR, d.t0, "s", "start time of step, doublet, sine")
        self.add_real("width", PAR, d.width, "s", "duration of each doublet half")
        self.add_real("offset", PAR, d.offset, "rad", "constant offset")
        self.fmi_dependencies["r"] = []

    def setup_experiment(self, start_time, stop_time, tolerance):
        self.t = float(start_time)

    def configure(self):
        v = self.values
        self.cfg = command.make_command(
            signal=int(v["signal"]), amplitude=v["amplitude"], omega=v["omega"], t0=v["t0"],
            width=v["width"], offset=v["offset"],
        )
        if not math.isfinite(self.t):
            raise command.ParameterError(f"start time: expected finite, got {self.t}")

    def advance(self, t, h):
        self.t = t + h

    def compute_outputs(self):
        self.outputs["r"] = command.pitch_command(self.cfg, self.t)

    def internal_state(self):
        return [self.t]

    def restore_internal_state(self, data):
        self.t = float(data[0])
