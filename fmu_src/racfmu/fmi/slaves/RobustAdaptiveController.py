"""FMU adapter: robust adaptive pitch controller (paper eq. 2-11), FMI 2.0 co-simulation.

A thin pythonfmu facade over :mod:`racfmu.runtime.core`: the variables of
:func:`racfmu.fmi.interface.controller` in, core functions, outputs out. Start values come
from the design bundled in resources/design.json and the model in resources/model/.
Interface contract: docs/design.md section 3.
"""

from __future__ import annotations

from operator import itemgetter

from pythonfmu.enums import Fmi2Status
from racfmu import __version__
from racfmu.fmi import interface
from racfmu.fmi.slave import (
    AdapterSlave,
    bundled_design,
    bundled_model,
    check_package,
    matrix_names,
)
from racfmu.runtime import assurance, core

PACKAGE_DIGEST = "@@PACKAGE_DIGEST@@"  # replaced by racfmu build

#: The parameters of core.make_mods (robustness modifications and limits of u).
MODS = ("projection", "lambda_hat_max", "theta_hat_max", "projection_eps", "sigma_mod",
        "e_mod", "dead_zone", "u_max", "u_rate_max", "anti_windup")
#: The parameters of assurance.make_rta (run-time assurance), by its keyword.
RTA = {"rta": "rta", "V_trip": "rta_V_trip", "V_back": "rta_V_back", "e_max": "rta_e_max",
       "dwell": "rta_dwell", "fade": "rta_fade", "latch": "rta_latch"}


class RobustAdaptiveController(AdapterSlave):
    """Robust MRAC (eq. 6): u = u_bl + u_ad + u_rc, with baseline, MRAC, CRM and L1 modes."""

    description = "Robust adaptive pitch controller: LQR-PI + MRAC + H-inf compensator"
    author = "racfmu"
    version = __version__
    # DefaultExperiment: written by racfmu build from ssp/SystemStructure.ssd (one place)

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        check_package(PACKAGE_DIGEST, "RobustAdaptiveController", self.resources)
        m = bundled_model(self.resources)
        g = bundled_design(self.resources)
        self.register(interface.of_model("RobustAdaptiveController", m, g))
        p = m.plant
        self.n_p, self.n = len(p.states), len(p.states) + 1
        self.regressor = g.regressor  # the design's Theta(x)
        self.cfg: core.ControllerConfig | None = None
        self.state: tuple[float, ...] = ()
        self.xp_of = itemgetter(*p.states)  # the measured plant state from self.values
        self.co: core.ControlOutput | None = None  # the outputs at the current point
        self.sent: assurance.Command | None = None  # (the same, with the monitor's view)
        self.rta: assurance.RtaConfig | None = None
        self.monitor = assurance.MONITOR_START
        self.u_prev, self.h_prev = 0.0, 0.0  # the last command and the time since (0: none)
        self.pending = False  # x_m_init = 1 before the first doStep: x_m follows x

    def configure(self):
        """The controller of the mode chosen (eq. 2-21, or L1) from the parameters."""
        n, n_p = self.n, self.n_p
        v = self.values
        P = None if v["P_auto"] else self.matrix("P", n, n)
        self.cfg = core.make_controller(
            Ap=self.matrix("Ap", n_p, n_p),
            Bp=self.vector(matrix_names("Bp", n_p)), Cp=self.vector(matrix_names("Cp", n_p)),
            Kx=self.vector(matrix_names("Kx", n)), Krc=self.vector(matrix_names("Krc", n)),
            rho_lambda=v["rho_lambda"], rho_theta=v["rho_theta"], mode=v["mode"],
            crm_gain=v["crm_gain"], P=P, q_P=v["q_P"], regressor=self.regressor,
            mods=core.make_mods(**{k: v[k] for k in MODS}),
            l1_omega=v["l1_omega"], l1_As=self.matrix("l1_As", n, n),
        )
        self.rta = assurance.make_rta(self.cfg, P_s=self.matrix("rta_P_s", n, n),
                                      **{k: v[name] for k, name in RTA.items()})
        self.monitor = assurance.MONITOR_START
        self.state = core.initial_state(self.cfg)
        self.u_prev, self.h_prev = 0.0, 0.0
        self.pending = v["x_m_init"] == 1
        self.h_max = v[f"h_max[{int(v['mode']) + 1}]"]  # this mode's stable-step limit
        self.warned = False

    def advance(self, t, h):
        """The controller's states (x_e, x_m, the adaptive gains) over [t, t + h] (eq. 4, 9-10)."""
        if h > self.h_max and not self.warned:  # once per run: a master's step, not an error
            self.warned = True
            self.log(f"{self.instance_name}: doStep: communication step h = {h:g} s is above "
                     f"h_max = {self.h_max:g} s of mode {int(self.values['mode'])} (the "
                     "frozen loop's stability limit, racfmu margins): the closed loop may "
                     "diverge", Fmi2Status.warning)
        if self.pending:  # the first doStep starts from x_m = x (compute_outputs set it)
            self.compute_checked()
        if self.rta.enabled:  # the monitor's decision, then the step (runtime.assurance)
            if self.stale or self.sent is None:
                self.compute_checked()
            self.u_prev = self.sent.out.u
            self.state, self.monitor = assurance.advance(
                self.cfg, self.rta, self.sent, self.state, self.values["r"],
                self.xp_of(self.values), h, self.h_prev)
            self.h_prev = h
            self.pending = False
            return
        hedge, u = 0.0, None
        if self.cfg.mods.limited or self.cfg.mode == core.L1:
            # the command u sent at t (L1's predictor is driven by it), its limiting, the hedge
            if self.stale or self.co is None:
                self.compute_checked()
            co = self.co
            hedge, u = co.u_unlimited - co.u, co.u
            self.u_prev = co.u
        self.state = core.step(self.cfg, self.state, self.values["r"], self.xp_of(self.values),
                               h, hedge, u)
        self.h_prev = h
        self.pending = False

    def compute_outputs(self):
        """U = u_bl + u_ad + u_rc (eq. 2, 8, 11) and the signals beside it, now."""
        if self.pending:
            self.state = core.reference_from_plant(self.state, self.xp_of(self.values))
        s, n, i = self.state, self.n, self.cfg.l1_offset
        self.sent = sent = assurance.command(
            self.cfg, self.rta, self.monitor, s, self.values["r"], self.xp_of(self.values),
            self.u_prev if self.h_prev > 0 else None, self.h_prev)
        self.co = co = sent.out
        # the table's order: u, u_bl, u_ad, u_rc, xe, xm, e, lambda_hat, theta_hat,
        # u_unlimited, limited, sigma_m_hat, sigma_um_hat (mode 4's, else 0), V, rta_active,
        # rta_reason, rta_switches
        sigma = s[i + n + 1 : i + 2 * n + 1] if self.cfg.mode == core.L1 else (0.0,) * n
        return (*co[:4], *s[: 1 + n], *co.e, *s[1 + n : i], co.u_unlimited, float(co.limited),
                *sigma, sent.V, *sent.monitor[:3])

    def internal_state(self):
        """The controller's states, the last u and its age, the pending x_m start and the
        run-time assurance monitor's state.
        """
        return [*self.state, self.u_prev, self.h_prev, float(self.pending), *self.monitor]

    def restore_internal_state(self, data):
        """Set what :meth:`internal_state` returned (its size checked against the mode, the
        monitor's state checked).
        """
        values = [float(x) for x in data]
        k = self.cfg.state_size
        if len(values) != k + 3 + assurance.MONITOR_SIZE:
            raise ValueError(f"FMU state: expected {k} controller states for mode "
                             f"{self.cfg.mode}, the last u, its age, the x_m start and "
                             f"{assurance.MONITOR_SIZE} numbers of the monitor, got "
                             f"{len(values)} numbers")
        monitor = tuple(values[k + 3 :])
        bad = assurance.check_monitor(monitor)
        if bad:
            raise ValueError(f"FMU state: the run-time assurance monitor: {bad}")
        u_prev, h_prev, pending = values[k : k + 3]
        self.u_prev, self.h_prev = u_prev, h_prev
        self.state = tuple(values[:k])
        self.pending = pending != 0.0
        self.monitor = monitor
        self.co = self.sent = None
