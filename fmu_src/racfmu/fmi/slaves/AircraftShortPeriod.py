"""FMU adapter: NASA GTM short-period plant with uncertainties (paper eq. 1, 32-34).

A thin pythonfmu facade over :mod:`racfmu.runtime.plant`. Defaults from resources/model/.
Interface contract: docs/design.md section 3.
"""

from __future__ import annotations

import math
from collections import deque

from racfmu import __version__
from racfmu.errors import Diverged
from racfmu.fmi import interface
from racfmu.fmi.slave import AdapterSlave, bundled_model, check_package, matrix_names
from racfmu.runtime import plant

PACKAGE_DIGEST = "@@PACKAGE_DIGEST@@"  # replaced by racfmu build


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
        self.register(interface.of_model("AircraftShortPeriod", m))
        p = m.plant
        self.data = p
        self.n_p = len(p.states)
        self.states = list(p.states)
        self.cfg: plant.PlantConfig | None = None
        self.xp: tuple[float, ...] = (0.0,) * self.n_p
        self.t0 = self.t = 0.0  # start time, and the time of the state xp
        self.ua_prev, self.h_prev = 0.0, 0.0  # the last deflection and the time since (0: none)
        # u_delay: the commands of the last m communication points (the oldest first) and
        # the run's step (0: no step yet)
        self.fifo: deque[float] = deque()
        self.h_delay = 0.0

    def setup_experiment(self, start_time, stop_time, tolerance):
        """fmi2SetupExperiment: the start time of the plant's state."""
        self.t0 = float(start_time)

    def configure(self):
        """The plant of eq. 32-34 (and the robustness options) from the parameters; x_p at x0."""
        n_p, v = self.n_p, self.values
        self.cfg = plant.make_plant(
            Ap=self.matrix("Ap", n_p, n_p),
            Bp=self.vector(matrix_names("Bp", n_p)), Lambda=v["Lambda"],
            theta_p=self.vector(matrix_names("theta_p", len(self.data.regressor))),
            regressor=self.data.regressor,
            disturbance=tuple((d.kind, d.amplitude, d.omega) for d in self.data.disturbance),
            d_scale=v["d_scale"], max_step=v["max_step"], tau_act=v["tau_act"],
            t_fail=v["t_fail"], Lambda_fail=v["Lambda_fail"],
            theta_p_fail=self.vector(matrix_names("theta_p_fail", len(self.data.regressor))),
            u_limit=v["u_limit"], u_rate_limit=v["u_rate_limit"],
            noise_std=self.vector(matrix_names("noise_std", n_p)), noise_seed=v["noise_seed"],
            theta_sin=v["theta_sin"], u_delay=v["u_delay"],
        )
        self.t = self.t0
        self.ua_prev, self.h_prev = 0.0, 0.0
        self.fifo, self.h_delay = deque(), 0.0
        x0 = self.vector([f"{s}0" for s in self.states])
        bad = self.check_inputs([f"{s}0" for s in self.states])
        if bad:
            raise plant.ParameterError(bad.replace("input ", ""))
        self.xp = plant.initial_state(self.cfg, tuple(x0))

    def _command(self) -> float:
        """The command acting now: u, or with u_delay the one received m communication
        points ago (0 before the m-th: :func:`racfmu.runtime.plant.delay_steps`).
        """
        if self.cfg.u_delay == 0.0:
            return self.values["u"]
        m = plant.delay_steps(self.cfg.u_delay, self.h_delay, self.h_delay) \
            if self.h_delay > 0 else 0  # (the run's step passed this check at its first doStep)
        return self.fifo[0] if m and len(self.fifo) == m else 0.0

    def _applied(self) -> float:
        """The deflection the actuator delivers for the command acting now (its limits)."""
        return plant.actuate(self.cfg, self._command(),
                             self.ua_prev if self.h_prev > 0 else None, self.h_prev)

    def advance(self, t, h):
        """x_p over [t, t + h] with the delivered deflection (eq. 32); Diverged past the bound."""
        m = plant.delay_steps(self.cfg.u_delay, h, self.h_delay)
        if m and self.h_delay == 0.0:
            self.h_delay = h
        ua = self._applied()
        try:
            xp = plant.step(self.cfg, t, self.xp, ua, h)
        except OverflowError:
            xp = (math.inf,)
        # (max may pass over a nan: the sum does not)
        if not (max(map(abs, xp)) <= plant.DIVERGENCE_BOUND and math.isfinite(sum(xp))):
            raise Diverged(
                f"diverged at t = {t + h:.6g} s: |x_p| left {plant.DIVERGENCE_BOUND:g} during "
                f"[{t:.6g}, {t + h:.6g}] s (last alpha = {self.xp[0]:.3g} rad); the state "
                "stays at t and the simulation ends (fmi2Discard, fmi2Terminated)")
        self.xp = xp
        self.t, self.ua_prev, self.h_prev = t + h, ua, h
        if m:  # the command of t joins the line; the one of t - m h has acted
            self.fifo.append(self.values["u"])
            if len(self.fifo) > m:
                self.fifo.popleft()

    def compute_outputs(self):
        """alpha, theta, q as measured (sensor noise) and delta_e."""
        # the table's order: alpha, theta, q (measured: with the sensor noise), delta_e
        delta = self.xp[-1] if self.cfg.tau_act > 0 else self._applied()
        return (*plant.measure(self.cfg, self.xp, self.t), delta)

    def internal_state(self):
        """x_p, t, the last deflection and its age, the delay's step and line of commands."""
        return [float(len(self.xp)), *self.xp, self.t, self.ua_prev, self.h_prev,
                self.h_delay, *self.fifo]

    def restore_internal_state(self, data):
        """Set what :meth:`internal_state` returned."""
        data = [float(x) for x in data]
        n = int(data[0])
        self.xp = tuple(data[1: 1 + n])
        self.t, self.ua_prev, self.h_prev, self.h_delay = data[1 + n: 5 + n]
        self.fifo = deque(data[5 + n:])
