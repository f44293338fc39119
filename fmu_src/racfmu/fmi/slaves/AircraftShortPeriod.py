"""FMU adapter: NASA GTM short-period plant with uncertainties (paper eq. 1, 32-34).

A thin pythonfmu facade over :mod:`racfmu.runtime.plant`. Defaults from resources/model/.
Interface contract: DESIGN.md section 3.
"""

from __future__ import annotations

import math

from pythonfmu import Fmi2Causality
from racfmu import __version__
from racfmu.errors import Diverged
from racfmu.fmi.slave import (
    RAD,
    STATE_DIMS,
    AdapterSlave,
    bundled_model,
    check_package,
    div,
    matrix_names,
    unit_name,
)
from racfmu.runtime import core, plant

PACKAGE_DIGEST = "@@PACKAGE_DIGEST@@"  # replaced by build/build_fmus.py

P_IN, P_OUT = Fmi2Causality.input, Fmi2Causality.output
PAR = Fmi2Causality.parameter


class AircraftShortPeriod(AdapterSlave):
    """x_p' = A_p x_p + B_p (Lambda u + theta_p^T Theta(x_p)) + d_scale d_p(t) (eq. 32)."""

    description = "NASA GTM short-period dynamics, Mach 0.8, 30,000 ft, with uncertainties"
    author = "racfmu"
    version = __version__
    # DefaultExperiment: written by racfmu build from ssp/SystemStructure.ssd (one place)

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        check_package(PACKAGE_DIGEST, "AircraftShortPeriod", self.resources)
        m = bundled_model(self.resources)
        p = m.plant
        self.data = p
        n_p = len(p.states)
        self.n_p = n_p
        self.states = list(p.states)
        self.cfg: plant.PlantConfig | None = None
        self.xp: tuple[float, ...] = (0.0,) * n_p

        self.add_real("u", P_IN, 0.0, "rad", "elevator deflection")
        for name, unit in zip(p.states, ("rad", "rad", "rad/s"), strict=True):
            self.add_real(name, P_OUT, 0.0, unit, f"plant state {name}")
        for i in range(n_p):
            for j in range(n_p):
                self.add_real(f"Ap[{i + 1},{j + 1}]", PAR, p.Ap[i, j],
                              unit_name(div(div(STATE_DIMS[i], STATE_DIMS[j]), (0, 1))),
                              "state matrix (eq. 33)")
        for i in range(n_p):
            self.add_real(f"Bp[{i + 1}]", PAR, p.Bp[i],
                          unit_name(div(div(STATE_DIMS[i], RAD), (0, 1))), "input vector (eq. 33)")
        self.add_real("Lambda", PAR, p.Lambda, "1", "control effectiveness (eq. 1)")
        for k, ((i, pw), v) in enumerate(zip(p.regressor, p.theta_p, strict=True)):
            # Bp (Lambda u + theta_p . Theta(x)): theta_p[k] * x_i^pw is an angle like u
            dim = div(RAD, (STATE_DIMS[i][0] * pw, STATE_DIMS[i][1] * pw))
            self.add_real(f"theta_p[{k + 1}]", PAR, v, unit_name(dim),
                          "matched uncertainty weight (eq. 34)")
        self.add_real("d_scale", PAR, 1.0, "1", "scale of d_p(t) (eq. 34): 1 paper, 0 none")
        for name, unit in zip(p.states, ("rad", "rad", "rad/s"), strict=True):
            self.add_real(f"{name}0", PAR, 0.0, unit, f"initial {name}")
        self.add_real("max_step", PAR, 1e-3, "s", "largest internal RK4 step",
                      min=core.MAX_STEP_RANGE[0], max=core.MAX_STEP_RANGE[1])
        self.add_real("tau_act", PAR, 0.0, "s",
                      "first-order actuator time constant (not in the paper; 0 = none)", min=0.0)
        self.add_real("delta_e", P_OUT, 0.0, "rad",
                      "elevator deflection acting on the plant (= u without actuator)")
        for name in p.states:
            self.fmi_dependencies[name] = []  # states: no direct feedthrough
        self.fmi_dependencies["delta_e"] = ["u"]  # feedthrough when no actuator is modelled

    def input_names(self):
        return ["u"]

    def configure(self):
        n_p, v = self.n_p, self.values
        self.cfg = plant.make_plant(
            Ap=self.matrix("Ap", n_p, n_p),
            Bp=self.vector(matrix_names("Bp", n_p)), Lambda=v["Lambda"],
            theta_p=self.vector(matrix_names("theta_p", len(self.data.regressor))),
            regressor=self.data.regressor,
            disturbance=tuple((d.kind, d.amplitude, d.omega) for d in self.data.disturbance),
            d_scale=v["d_scale"], max_step=v["max_step"], tau_act=v["tau_act"],
        )
        x0 = self.vector([f"{s}0" for s in self.states])
        bad = self.check_inputs([f"{s}0" for s in self.states])
        if bad:
            raise plant.ParameterError(bad.replace("input ", ""))
        self.xp = plant.initial_state(self.cfg, tuple(x0))

    def advance(self, t, h):
        try:
            xp = plant.step(self.cfg, t, self.xp, self.values["u"], h)
        except OverflowError:
            xp = (math.inf,)
        if not all(abs(x) <= plant.DIVERGENCE_BOUND for x in xp):
            raise Diverged(
                f"diverged at t = {t + h:.6g} s: |x_p| left {plant.DIVERGENCE_BOUND:g} during "
                f"[{t:.6g}, {t + h:.6g}] s (last alpha = {self.xp[0]:.3g} rad); the state "
                "stays at t and the simulation ends (fmi2Discard, fmi2Terminated)")
        self.xp = xp

    def compute_outputs(self):
        for name, x in zip(self.states, self.xp[:len(self.states)], strict=True):  # not delta
            self.outputs[name] = x
        self.outputs["delta_e"] = self.xp[-1] if self.cfg.tau_act > 0 else self.values["u"]

    def internal_state(self):
        return list(self.xp)

    def restore_internal_state(self, data):
        self.xp = tuple(float(x) for x in data)
