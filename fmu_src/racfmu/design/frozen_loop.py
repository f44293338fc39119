"""What an integrator must know before coupling: the stable communication step and the
delay margin of the closed loop, from its frozen-parameter linearization.

The loop as our masters couple it (docs/design.md section 4): at each communication point
the controller reads the plant's state and sends u = K_x^T x + K_rc (x - x_m) (eq. 6, 7,
11; u_rc in robust MRAC only), which the plant holds over the step (zero-order hold); the
controller integrates x_e' = r - C_p x_p (eq. 2) and x_m' = A_m x_m (+ l (x - x_m) in CRM,
eq. 5) with x_p held. The adaptive estimates are frozen at their start (0) and Theta(x) is
linearized at x = 0 (its Jacobian there is 0 for the paper's alpha^2, alpha^3): what is
left is a linear sampled-data loop whose spectral radius decides stability.

- **Gauss-Seidel** (our masters, fmpy's container): u at t_k uses x_p(t_k).
- **Jacobi** (libcosim, Ecos, fmu-manipulation-toolbox): every FMU steps from the last
  exchange, so u at t_k was computed from x_p(t_{k-1}): one step of delay.

:func:`max_stable_step` is the largest h with spectral radius < 1 over the Lambda range;
:func:`delay_margin` the continuous-time loop's phase margin at the plant input and the
transport delay it allows. Both are predictions of the frozen model: the adaptive loop
moves its estimates, which :mod:`racfmu.study.cosim_margins` checks by co-simulation.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.linalg import expm

from racfmu.runtime import core
from racfmu.runtime.core import ControllerConfig
from racfmu.runtime.fmu_design import FmuDesign

#: The controller modes (runtime.core): 0 baseline, 1 MRAC, 2 robust MRAC, 3 CRM, 4 L1.
MODES = {"baseline": 0, "mrac": 1, "robust": 2, "crm": 3, "l1": 4}
ORDERS = ("gauss-seidel", "jacobi")


@dataclass(frozen=True)
class FrozenLoop:
    """The closed loop's numbers: the nominal plant, the gains, the mode.

    Attributes
    ----------
    Ap, Bp, Cp : ndarray
        The nominal plant (eq. 33), shapes (n_p, n_p), (n_p,), (n_p,).
    Kx, Krc : ndarray, shape (n,)
        The baseline gain (eq. 7) and the robust compensator's (eq. 11), n = n_p + 1.
    mode : int
        0 baseline, 1 MRAC, 2 robust MRAC (u_rc acts), 3 CRM (x_m' gets l (x - x_m)).
    crm_gain : float
        l of CRM [1/s].
    """

    Ap: np.ndarray
    Bp: np.ndarray
    Cp: np.ndarray
    Kx: np.ndarray
    Krc: np.ndarray
    mode: int = 2
    crm_gain: float = 0.0

    @property
    def n_p(self) -> int:
        """Number of plant states."""
        return len(self.Bp)

    def reference(self) -> tuple[np.ndarray, np.ndarray]:
        """(F, G) of the reference model x_m' = F x_m + G x (A_m = A + B K_x^T, eq. 5/7)."""
        n_p, n = self.n_p, self.n_p + 1
        A = np.zeros((n, n))
        A[:n_p, :n_p] = self.Ap
        A[n_p, :n_p] = -self.Cp
        B = np.zeros((n, 1))
        B[:n_p, 0] = self.Bp
        Am = A + B @ self.Kx.reshape(1, -1)
        l = self.crm_gain if self.mode == MODES["crm"] else 0.0
        return Am - l * np.eye(n), l * np.eye(n)

    def feedback(self) -> tuple[np.ndarray, np.ndarray]:
        """(K, M): u = K x + M x_m (eq. 6, 7, 11 with the estimates frozen at 0)."""
        krc = self.Krc if self.mode == MODES["robust"] else np.zeros_like(self.Krc)
        return self.Kx + krc, -krc


def sampled_loop(loop: FrozenLoop, Lambda: float, h: float, order: str = "gauss-seidel"
                 ) -> np.ndarray:
    """The matrix of the sampled-data loop over one communication step h [s].

    State [x_p, x_e, x_m] (Gauss-Seidel) or [x_p, x_e, x_m, x_p(t_k-1)] (Jacobi).

    Raises
    ------
    ValueError
        An unknown order, or h <= 0.
    """
    if order not in ORDERS or not h > 0:
        raise ValueError(f"order, h: expected one of {ORDERS} and h > 0, got {order}, {h}")
    n_p, n = loop.n_p, loop.n_p + 1
    # the plant's exact step with u held: [x_p; u] -> e^{[[Ap, Bp Lambda], [0, 0]] h}
    aug = np.zeros((n_p + 1, n_p + 1))
    aug[:n_p, :n_p] = loop.Ap
    aug[:n_p, n_p] = loop.Bp * Lambda
    E = expm(aug * h)
    Phi, Gam = E[:n_p, :n_p], E[:n_p, n_p]
    F, G = loop.reference()
    ref = np.zeros((2 * n, 2 * n))
    ref[:n, :n] = F
    ref[:n, n:] = G
    Er = expm(ref * h)
    Em, Gm = Er[:n, :n], Er[:n, n:]  # x_m(t+h) = Em x_m + Gm x (x held)
    K, M = loop.feedback()
    dim = n_p + 1 + n + (n_p if order == "jacobi" else 0)
    T = np.zeros((dim, dim))
    ix_p, ix_e, ix_m = slice(0, n_p), n_p, slice(n + 0, n + n)
    # u_k as a row over the state: K [x_p (or its last value); x_e] + M x_m
    u = np.zeros(dim)
    if order == "gauss-seidel":
        u[ix_p] = K[:n_p]
    else:
        u[n + n:] = K[:n_p]
    u[ix_e] = K[n_p]
    u[ix_m] = M
    T[ix_p, :] = np.outer(Gam, u)
    T[ix_p, ix_p] += Phi
    T[ix_e, ix_e] = 1.0
    T[ix_e, ix_p] = -h * loop.Cp
    T[ix_m, ix_m] = Em
    T[ix_m, : n] += Gm  # x = [x_p; x_e] are the state's first n entries
    if order == "jacobi":
        T[n + n:, ix_p] = np.eye(n_p)
    return T


def l1_gains(Ap: Any, Bp: Any, Cp: Any, Kx: Any, Krc: Any, l1_omega: float,
             l1_As: Any = None) -> ControllerConfig:
    """Mode 4 (L1) of the controller for a nominal plant A_p, B_p, C_p, gains K_x, K_rc and
    filter bandwidth ``l1_omega`` (``l1_As`` None: A_m), with the adaptation off.
    """
    return core.make_controller(
        Ap=Ap, Bp=np.ravel(Bp), Cp=np.ravel(Cp), Kx=np.ravel(Kx), Krc=np.ravel(Krc),
        rho_lambda=0.0, rho_theta=0.0, mode=core.L1, l1_omega=l1_omega, l1_As=l1_As)


def l1_config(fmu: FmuDesign, l1_omega: float | None = None) -> ControllerConfig:
    """Mode 4 (L1) as the controller FMU starts it from a design (its A_p, B_p, C_p, K_x,
    K_rc, l1_omega and l1_As), or at another ``l1_omega``.
    """
    return l1_gains(fmu.Ap, fmu.Bp, fmu.Cp, fmu.Kx, fmu.Krc,
                    fmu.l1_omega if l1_omega is None else l1_omega, fmu.l1_As)


def l1_controller_columns(cfg: ControllerConfig, h: float, order: str = "gauss-seidel"
                          ) -> tuple[np.ndarray, np.ndarray]:
    """L1's controller over one step h, the part of :func:`l1_sampled_loop` that depends
    neither on Lambda nor on a delay: for each unit state of [x_p, x_e, x_m, x_hat, u_f]
    (+ x_p(t_k-1) with Jacobi), then for the zero state (the last column), the u it sends
    to the plant (a row) and its next x_e, x_m, x_hat, u_f (the columns of a matrix).

    :func:`racfmu.runtime.core.control` and :func:`racfmu.runtime.core.step` applied to
    those states (the FMUs' functions); computed once for every Lambda of a step's check.

    Raises
    ------
    ValueError
        Not a mode 4 configuration, an unknown order or h <= 0.
    """
    if cfg.mode != core.L1 or cfg.l1 is None:
        raise ValueError(f"cfg: expected a mode 4 (L1) configuration, got mode {cfg.mode}")
    if order not in ORDERS or not h > 0:
        raise ValueError(f"order, h: expected one of {ORDERS} and h > 0, got {order}, {h}")
    n, n_p = cfg.n, cfg.n - 1
    i = cfg.l1_offset
    keep = [*range(0, 1 + n), *range(i, i + n + 1)]  # x_e, x_m, x_hat, u_f
    base = list(core.initial_state(cfg))
    base[-1] = 1.0  # the predictor started
    jac = order == "jacobi"
    dim = n_p + len(keep) + (n_p if jac else 0)
    sent, nxt_cols = [], []
    for w in [*np.eye(dim), np.zeros(dim)]:
        xp = tuple(float(a) for a in w[:n_p])
        st = list(base)
        for j, k in enumerate(keep):
            st[k] = float(w[n_p + j])
        old = tuple(float(a) for a in w[n_p + len(keep):]) if jac else xp
        sent.append(core.control(cfg, tuple(st), old).u)
        nxt = core.step(cfg, tuple(st), 0.0, xp, h, u=core.control(cfg, tuple(st), xp).u)
        nxt_cols.append([nxt[k] for k in keep])
    return np.array(sent), np.array(nxt_cols).T


def l1_sampled_loop(cfg: ControllerConfig, Lambda: float, h: float,
                    order: str = "gauss-seidel", delay: int = 0,
                    controller: tuple[np.ndarray, np.ndarray] | None = None) -> np.ndarray:
    """The matrix of L1's sampled-data loop over one step h (mode 4 is linear in its own
    states when the plant is: its estimates are a linear function of the prediction error).

    Not a second copy of the law: the columns are :func:`racfmu.runtime.core.control` and
    :func:`racfmu.runtime.core.step` (the FMUs' functions) applied to unit states
    (:func:`l1_controller_columns`; pass them as ``controller`` to reuse them for another
    Lambda or delay at the same h and order), with the nominal plant A_p, Lambda B_p
    stepped exactly under zero-order hold. State [x_p, x_e, x_m, x_hat, u_f] (+ x_p(t_k-1)
    with Jacobi, + the last ``delay`` commands when the plant acts on u(t_k-delay)). The
    controller steps with its inputs of t_k and its own u of them, as the FMU does; the
    plant gets the u that the coupling sends.

    Raises
    ------
    ValueError
        Not a mode 4 configuration, an unknown order, h <= 0 or delay < 0.
    """
    if delay < 0:
        raise ValueError(f"delay: expected >= 0, got {delay}")
    sent, nxt = l1_controller_columns(cfg, h, order) if controller is None else controller
    n_p = cfg.n - 1
    aug = np.zeros((n_p + 1, n_p + 1))
    aug[:n_p, :n_p] = np.array(cfg.l1.Ap)
    aug[:n_p, n_p] = np.array(cfg.B[:n_p]) * Lambda
    E = expm(aug * h)
    Phi, Gam = E[:n_p, :n_p], E[:n_p, n_p]
    jac = order == "jacobi"
    own = len(sent) - 1  # the states of the loop without the delay line
    dim = own + delay

    def column(j: int) -> np.ndarray:  # (the loop's response to unit state j)
        w = np.zeros(dim)
        w[j] = 1.0
        c = j if j < own else own  # (a command in the line: the controller's states zero)
        line = list(w[dim - delay:])
        u_plant = line[0] if delay else sent[c]
        out = [*(Phi @ w[:n_p] + Gam * u_plant), *nxt[:, c]]
        if jac:
            out += list(w[:n_p])
        if delay:
            out += [*line[1:], sent[c]]
        return np.array(out)

    return np.column_stack([column(j) for j in range(dim)])


def spectral_radius(loop: FrozenLoop | ControllerConfig, Lambda: float, h: float,
                    order: str = "gauss-seidel") -> float:
    """Max |eig| of :func:`sampled_loop` (< 1: the frozen loop is stable at step h); of
    :func:`l1_sampled_loop` for a mode 4 configuration.
    """
    T = (sampled_loop(loop, Lambda, h, order) if isinstance(loop, FrozenLoop)
         else l1_sampled_loop(loop, Lambda, h, order))
    return float(np.max(np.abs(np.linalg.eigvals(T))))


def l1_delay_margin(cfg: ControllerConfig, Lambda: float, h: float = 1e-3,
                    max_delay: float = 2.0) -> float:
    """The largest transport delay of u [s], a whole number of steps h, with which L1's
    sampled loop (:func:`l1_sampled_loop`) stays stable: doubling, then bisection on the
    number of steps; ``max_delay`` when every delay up to it is stable, 0 when none is.
    """
    controller = l1_controller_columns(cfg, h)  # (the same for every delay)

    def stable(m: int) -> bool:
        T = l1_sampled_loop(cfg, Lambda, h, delay=m, controller=controller)
        return bool(np.max(np.abs(np.linalg.eigvals(T))) < 1.0)

    top = int(round(max_delay / h))
    if not stable(0):
        return 0.0
    lo, hi = 0, 1
    while stable(hi):
        lo = hi
        if hi >= top:
            return max_delay
        hi = min(2 * hi, top)
    while hi - lo > 1:
        mid = (lo + hi) // 2
        lo, hi = (mid, hi) if stable(mid) else (lo, mid)
    return lo * h


def max_stable_step(loop: FrozenLoop | ControllerConfig, Lambda_range: tuple[float, float],
                    order: str = "gauss-seidel", h_lo: float = 1e-4, h_hi: float = 1.0,
                    n_lambda: int = 7, tol: float = 1e-3) -> float:
    """The largest communication step [s] for which the frozen loop is stable on the whole
    Lambda range (a grid of ``n_lambda`` values): the first h of a log scan from ``h_lo``
    where the spectral radius reaches 1, refined by bisection to a relative ``tol``.

    Returns ``h_hi`` when every step up to it is stable, and 0 when ``h_lo`` is not.
    """
    lams = np.linspace(Lambda_range[0], Lambda_range[1], n_lambda)

    def stable(h: float) -> bool:
        if isinstance(loop, FrozenLoop):
            return all(spectral_radius(loop, lam, h, order) < 1.0 for lam in lams)
        ctl = l1_controller_columns(loop, h, order)  # (L1's controller: once per step)
        return all(float(np.max(np.abs(np.linalg.eigvals(
            l1_sampled_loop(loop, lam, h, order, controller=ctl))))) < 1.0 for lam in lams)

    if not stable(h_lo):
        return 0.0
    grid = np.geomspace(h_lo, h_hi, 60)
    prev = h_lo
    for h in grid[1:]:
        if not stable(h):
            lo, hi = prev, h
            while hi - lo > tol * lo:
                mid = math.sqrt(lo * hi)
                lo, hi = (mid, hi) if stable(mid) else (lo, mid)
            return lo
        prev = h
    return h_hi


def loop_at_plant_input(loop: FrozenLoop, Lambda: float
                        ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The continuous-time loop broken at the plant input: (A, B, C, D) from the plant's
    input u_in to the controller's u (closing the loop is u_in = u), states [x_p, x_e, x_m].
    """
    n_p, n = loop.n_p, loop.n_p + 1
    F, G = loop.reference()
    K, M = loop.feedback()
    A = np.zeros((n_p + 1 + n, n_p + 1 + n))
    A[:n_p, :n_p] = loop.Ap
    A[n_p, :n_p] = -loop.Cp
    A[n:, n:] = F
    A[n:, :n] = G
    B = np.zeros((A.shape[0], 1))
    B[:n_p, 0] = loop.Bp * Lambda
    C = np.concatenate([K, M]).reshape(1, -1)
    return A, B, C, np.zeros((1, 1))


@dataclass(frozen=True)
class DelayMargin:
    """The frozen loop's margin against a transport delay of u at the plant input.

    Attributes
    ----------
    crossover : float
        The gain crossover |L(j w)| = 1 [rad/s] that sets the margin.
    phase_margin : float
        [deg] at that crossover.
    delay : float
        The delay margin phase_margin / crossover [s]; inf without a crossover.
    """

    crossover: float
    phase_margin: float
    delay: float


def delay_margin(loop: FrozenLoop, Lambda: float, w_min: float = 1e-3, w_max: float = 1e4,
                 n: int = 20001) -> DelayMargin:
    """The delay margin of the continuous-time frozen loop: at each gain crossover of the
    loop gain L = -(u / u_in) (negative-feedback convention), PM = 180 deg + arg L, and the
    delay that uses it up is PM / w; the smallest over the crossovers (a grid of ``n``
    frequencies, each crossover refined by bisection).
    """
    A, B, C, _ = loop_at_plant_input(loop, Lambda)
    eye = np.eye(A.shape[0])

    def L(w: float) -> complex:
        return complex(-(C @ np.linalg.solve(1j * w * eye - A, B))[0, 0])

    ws = np.geomspace(w_min, w_max, n)
    # (the grid at once: one batched solve of the same systems L solves one at a time)
    grid = np.linalg.solve(1j * ws[:, None, None] * eye - A, np.broadcast_to(B, (n, *B.shape)))
    mags = np.abs((C @ grid)[:, 0, 0])
    best = DelayMargin(math.nan, math.nan, math.inf)
    for i in np.flatnonzero(np.diff(np.sign(mags - 1.0)) != 0):
        lo, hi = ws[i], ws[i + 1]
        for _ in range(60):
            mid = math.sqrt(lo * hi)
            if (abs(L(lo)) - 1.0) * (abs(L(mid)) - 1.0) <= 0:
                hi = mid
            else:
                lo = mid
        wc = math.sqrt(lo * hi)
        pm = math.degrees(math.pi + np.angle(L(wc)))
        pm = (pm + 180.0) % 360.0 - 180.0
        tau = math.radians(pm) / wc if pm > 0 else 0.0
        if tau < best.delay:
            best = DelayMargin(wc, pm, tau)
    return best
