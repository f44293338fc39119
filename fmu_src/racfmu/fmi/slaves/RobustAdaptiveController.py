"""FMU adapter: robust adaptive pitch controller (paper eq. 2-11), FMI 2.0 co-simulation.

A thin pythonfmu facade over :mod:`racfmu.runtime.core`: FMI variables in, core functions,
FMI variables out. Defaults come from the model files bundled in resources/model/.
Interface contract: DESIGN.md section 3.
"""

from __future__ import annotations

from operator import itemgetter

from pythonfmu import Fmi2Causality
from racfmu import __version__
from racfmu.fmi.slave import (
    RAD,
    STATE_DIMS,
    AdapterSlave,
    bundled_design,
    bundled_model,
    check_package,
    div,
    matrix_names,
    mul,
    unit_name,
)
from racfmu.runtime import core

PACKAGE_DIGEST = "@@PACKAGE_DIGEST@@"  # replaced by build/build_fmus.py

P_IN, P_OUT = Fmi2Causality.input, Fmi2Causality.output
PAR = Fmi2Causality.parameter


class RobustAdaptiveController(AdapterSlave):
    """Robust MRAC (eq. 6): u = u_bl + u_ad + u_rc, with baseline, MRAC and CRM modes."""

    description = "Robust adaptive pitch controller: LQR-PI + MRAC + H-inf compensator"
    author = "racfmu"
    version = __version__
    # DefaultExperiment: written by racfmu build from ssp/SystemStructure.ssd (one place)

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        check_package(PACKAGE_DIGEST, "RobustAdaptiveController", self.resources)
        m = bundled_model(self.resources)
        p, d = m.plant, m.design
        g = bundled_design(self.resources)  # start values: the design's (racfmu build)
        n_p = len(p.states)
        self.n_p, self.n, self.n_theta = n_p, n_p + 1, len(p.regressor)
        self.regressor = p.regressor
        self.cfg: core.ControllerConfig | None = None
        self.state: tuple[float, ...] = ()
        self.inputs = ["r", *p.states]
        self.xp_of = itemgetter(*p.states)  # the measured plant state from self.values

        self.add_real("r", P_IN, 0.0, "rad", "pitch-angle command r(t)")
        for name, unit in zip(p.states, ("rad", "rad", "rad/s"), strict=True):
            self.add_real(name, P_IN, 0.0, unit, f"measured plant state {name}")
        self.add_real("u", P_OUT, 0.0, "rad", "elevator command u = u_bl + u_ad + u_rc (eq. 6)")
        self.add_real("u_bl", P_OUT, 0.0, "rad", "baseline part Kx^T x (eq. 7)")
        self.add_real("u_ad", P_OUT, 0.0, "rad", "adaptive part (eq. 8)")
        self.add_real("u_rc", P_OUT, 0.0, "rad", "robust compensator Krc e (eq. 11)")
        x_dims = (*STATE_DIMS[:n_p], mul(RAD, (0, 1)))  # x = [alpha, theta, q, xe]
        self.x_dims = x_dims
        self.add_real("xe", P_OUT, 0.0, unit_name(x_dims[-1]), "integral of r - theta (eq. 2)")
        for vec, what in (("xm", "reference model state (eq. 5)"),
                          ("e", "state error x - xm (eq. 14)")):
            for name, dim in zip(matrix_names(vec, self.n), x_dims, strict=True):
                self.add_real(name, P_OUT, 0.0, unit_name(dim), what)
        gain_units = [unit_name(div(RAD, dim)) for dim in x_dims]  # u = K . x
        theta_units = [unit_name(div(RAD, (x_dims[i][0] * pw, x_dims[i][1] * pw)))
                       for i, pw in p.regressor]  # u = theta_hat . Theta(x)
        for name, unit in zip(matrix_names("lambda_hat", self.n), gain_units, strict=True):
            self.add_real(name, P_OUT, 0.0, unit, "adaptive parameter lambda_hat (eq. 10)")
        for name, unit in zip(matrix_names("theta_hat", self.n_theta), theta_units, strict=True):
            self.add_real(name, P_OUT, 0.0, unit, "adaptive parameter theta_hat (eq. 10)")

        self.add_integer("mode", core.ROBUST,
                         "0 baseline, 1 MRAC, 2 robust MRAC (paper), 3 CRM", choices=range(4))
        for i in range(n_p):
            for j in range(n_p):  # x_i' = sum_j Ap[i,j] x_j
                self.add_real(f"Ap[{i + 1},{j + 1}]", PAR, g["Ap"][i][j],
                              unit_name(div(div(STATE_DIMS[i], STATE_DIMS[j]), (0, 1))),
                              "nominal plant state matrix (eq. 33)")
        for i in range(n_p):
            self.add_real(f"Bp[{i + 1}]", PAR, g["Bp"][i],
                          unit_name(div(div(STATE_DIMS[i], RAD), (0, 1))),
                          "nominal input vector (eq. 33)")
        for j in range(n_p):
            self.add_real(f"Cp[{j + 1}]", PAR, g["Cp"][j], unit_name(div(RAD, STATE_DIMS[j])),
                          "output row (y = theta)")
        for vec, what in (("Kx", f"baseline gain (eq. 7), design: {g['Kx_source']}"),
                          ("Krc", f"robust gain (eq. 11), design: {g['Krc_source']}")):
            for name, v, unit in zip(matrix_names(vec, self.n), g[vec], gain_units, strict=True):
                self.add_real(name, PAR, v, unit, what)
        self.add_reals(matrix_names("P", self.n, self.n), PAR,
                       [x for row in g["P"] for x in row], "1",
                       f"adaptive-law matrix (eq. 10), design: {g['P_source']}; used when "
                       "P_auto is false")
        self.add_boolean("P_auto", False, "true: P solves Am^T P + P Am = -q_P I at "
                         "initialization (set it when you change Kx)")
        self.add_real("q_P", PAR, g["q_P"], "1", "Q_P = q_P I of the Lyapunov equation "
                      "(eq. 10), used when P_auto is true", min=0.0)
        self.add_real("rho_lambda", PAR, d.rho_lambda, "1", "adaptation gain of lambda_hat",
                      min=0.0)
        self.add_real("rho_theta", PAR, d.rho_theta, "1", "adaptation gain of theta_hat",
                      min=0.0)
        self.add_real("crm_gain", PAR, 0.0, "1/s", "CRM feedback l >= 0 (mode 3)",
                      min=0.0)
        self.output_order = ("u", "u_bl", "u_ad", "u_rc", "xe", *matrix_names("xm", self.n),
                             *matrix_names("e", self.n), *matrix_names("lambda_hat", self.n),
                             *matrix_names("theta_hat", self.n_theta))
        # u and e depend directly on the inputs set at the same communication point
        deps_u = list(self.inputs)
        for name in ("u", "u_bl", "u_ad", "u_rc"):
            self.fmi_dependencies[name] = deps_u
        for name in matrix_names("e", self.n):
            self.fmi_dependencies[name] = list(p.states)
        # controller states: no direct feedthrough
        for name in ("xe", *matrix_names("xm", self.n), *matrix_names("lambda_hat", self.n),
                     *matrix_names("theta_hat", self.n_theta)):
            self.fmi_dependencies[name] = []

    def input_names(self):
        return self.inputs

    def configure(self):
        n, n_p = self.n, self.n_p
        v = self.values
        P = None if v["P_auto"] else self.matrix("P", n, n)
        self.cfg = core.make_controller(
            Ap=self.matrix("Ap", n_p, n_p),
            Bp=self.vector(matrix_names("Bp", n_p)), Cp=self.vector(matrix_names("Cp", n_p)),
            Kx=self.vector(matrix_names("Kx", n)), Krc=self.vector(matrix_names("Krc", n)),
            rho_lambda=v["rho_lambda"], rho_theta=v["rho_theta"], mode=v["mode"],
            crm_gain=v["crm_gain"], P=P, q_P=v["q_P"], regressor=self.regressor,
        )
        self.state = core.initial_state(self.cfg)

    def advance(self, t, h):
        self.state = core.step(self.cfg, self.state, self.values["r"], self.xp_of(self.values),
                               h)

    def compute_outputs(self):
        s, n = self.state, self.n
        co = core.control(self.cfg, s, self.xp_of(self.values))
        # u, u_bl, u_ad, u_rc; xe, xm; e; lambda_hat, theta_hat (in output_order)
        self.outputs.update(zip(self.output_order, (*co[:4], *s[: 1 + n], *co.e, *s[1 + n:]),
                                strict=True))

    def internal_state(self):
        return list(self.state)

    def restore_internal_state(self, data):
        self.state = tuple(float(x) for x in data)
