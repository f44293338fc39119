"""Runtime controller math (numpy and the standard library only).

The control law of eq. 6-11 in four modes, and the controller's own ODE
(integral state x_e, reference model x_m, adaptive parameters lambda_hat,
theta_hat) integrated over one communication step with the inputs held.
The FMU ``RobustAdaptiveController`` and the in-process simulator both call
this module; nothing else implements these equations.

The per-step path works on tuples of Python floats: for 4-vectors that is
several times faster than numpy (measured in ``tests/bench``).

Controller state vector, length n + n + n + s = 4 + 4 + 4 + 2 (flat tuple)::

    s = [x_e, x_m (n), lambda_hat (n), theta_hat (s)]

with n = n_p + 1 and x = [x_p; x_e] (eq. 3).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .errors import ParameterError

#: Modes of the ``mode`` parameter (DESIGN.md section 3).
BASELINE, MRAC, ROBUST, CRM = 0, 1, 2, 3
MODE_NAMES = {BASELINE: "baseline", MRAC: "mrac", ROBUST: "robust", CRM: "crm"}

Vec = tuple[float, ...]


@dataclass(frozen=True)
class ControllerConfig:
    """Validated controller parameters, flattened for the per-step path.

    Attributes
    ----------
    mode : int
        0 baseline, 1 MRAC, 2 robust MRAC, 3 CRM.
    Cp : tuple of float, length n_p
        Output row (y = theta).
    Am : tuple of tuple of float, (n, n)
        A + B K_x^T (eq. 5/7).
    Kx, Krc : tuple of float, length n
        Baseline (eq. 7) and robust (eq. 11) gains.
    PB : tuple of float, length n
        P B of the adaptive law (eq. 10).
    P : tuple of tuple of float, (n, n)
    rho_lambda, rho_theta : float
        Adaptation gains, Gamma = rho I (eq. 10).
    crm_gain : float
        l >= 0 of the closed-loop reference model (mode 3).
    regressor : tuple of (int, int)
        Theta(x) as (state index, power) monomials (eq. 32).
    max_step : float
        Largest internal RK4 step [s]; a communication step is cut in
        ceil(h / max_step) equal substeps.
    """

    mode: int
    Cp: Vec
    Am: tuple[Vec, ...]
    Kx: Vec
    Krc: Vec
    PB: Vec
    P: tuple[Vec, ...]
    rho_lambda: float
    rho_theta: float
    crm_gain: float
    regressor: tuple[tuple[int, int], ...]
    max_step: float

    @property
    def n(self) -> int:
        """Size of the augmented state x = [x_p; x_e]."""
        return len(self.Kx)

    @property
    def state_size(self) -> int:
        """Length of the controller state vector."""
        return 1 + 2 * self.n + len(self.regressor)


def _check_array(name: str, value: object, shape: tuple[int, ...]) -> np.ndarray:
    arr = np.asarray(value, dtype=float)
    if arr.shape != shape:
        raise ParameterError(f"{name}: expected shape {shape}, got {arr.shape}")
    bad = ~np.isfinite(arr)
    if bad.any():
        idx = tuple(int(i) + 1 for i in np.argwhere(bad)[0])
        label = name + "[" + ",".join(str(i) for i in idx) + "]"
        raise ParameterError(f"{label}: expected a finite number, got {arr[bad][0]}")
    return arr


def _check_scalar(name: str, value: float, *, lo: float | None = None) -> float:
    x = float(value)
    if not math.isfinite(x):
        raise ParameterError(f"{name}: expected a finite number, got {x}")
    if lo is not None and x < lo:
        raise ParameterError(f"{name}: expected >= {lo:g}, got {x:g}")
    return x


def lyapunov_solve(Am: np.ndarray, q: float = 1.0) -> np.ndarray:
    """Solve A_m^T P + P A_m = -q I with numpy only (Kronecker form).

    Same equation as :func:`racfmu.design.lyapunov_P` (which uses scipy);
    this one keeps the FMU runtime free of scipy.
    """
    n = Am.shape[0]
    I = np.eye(n)
    K = np.kron(I, Am.T) + np.kron(Am.T, I)
    P = np.linalg.solve(K, (-q * I).reshape(-1, order="F")).reshape((n, n), order="F")
    return 0.5 * (P + P.T)


def make_controller(
    *, Ap: object, Bp: object, Cp: object, Kx: object, Krc: object,
    rho_lambda: float, rho_theta: float, mode: int = ROBUST, crm_gain: float = 0.0,
    P: object | None = None, regressor: tuple[tuple[int, int], ...] = ((0, 2), (0, 3)),
    max_step: float = 1e-3,
) -> ControllerConfig:
    """Validate parameters and build a :class:`ControllerConfig`.

    Forms A, B of eq. 4 from the nominal plant, A_m = A + B K_x^T (eq. 5/7)
    and, when ``P`` is None, P from A_m^T P + P A_m = -I.

    Raises
    ------
    ParameterError
        Naming the parameter, what was expected and what was given: wrong
        shape, non-finite value, negative rho or crm_gain, unknown mode,
        A_m not Hurwitz, P not symmetric positive definite.
    """
    if isinstance(mode, bool) or int(mode) != mode or int(mode) not in MODE_NAMES:
        raise ParameterError(f"mode: expected one of 0, 1, 2, 3, got {mode}")
    Ap_ = _check_array("Ap", Ap, np.shape(Ap) if np.ndim(Ap) == 2 else (3, 3))
    n_p = Ap_.shape[0]
    if Ap_.shape != (n_p, n_p):
        raise ParameterError(f"Ap: expected a square matrix, got shape {Ap_.shape}")
    Bp_ = _check_array("Bp", Bp, (n_p,))
    Cp_ = _check_array("Cp", Cp, (n_p,))
    n = n_p + 1
    Kx_ = _check_array("Kx", Kx, (n,))
    Krc_ = _check_array("Krc", Krc, (n,))
    rl = _check_scalar("rho_lambda", rho_lambda, lo=0.0)
    rt = _check_scalar("rho_theta", rho_theta, lo=0.0)
    l = _check_scalar("crm_gain", crm_gain, lo=0.0)
    hmax = check_max_step(max_step)
    A = np.zeros((n, n))
    A[:n_p, :n_p] = Ap_
    A[n_p, :n_p] = -Cp_
    B = np.zeros(n)
    B[:n_p] = Bp_
    Am = A + np.outer(B, Kx_)
    eig = np.linalg.eigvals(Am)
    if np.max(eig.real) >= 0:
        raise ParameterError(
            "Kx: expected A_m = A + B Kx^T Hurwitz, got eigenvalue real parts "
            f"{np.round(np.sort(eig.real), 6).tolist()}"
        )
    if P is None:
        P_ = lyapunov_solve(Am)
    else:
        P_ = _check_array("P", P, (n, n))
        if np.max(np.abs(P_ - P_.T)) > 1e-9 * max(1.0, float(np.max(np.abs(P_)))):
            raise ParameterError("P: expected a symmetric matrix, got P != P^T")
        lam_min = float(np.min(np.linalg.eigvalsh(0.5 * (P_ + P_.T))))
        if lam_min <= 0:
            raise ParameterError(
                f"P: expected positive definite, got smallest eigenvalue {lam_min:g}"
            )
    for idx, power in regressor:
        if not 0 <= idx < n_p or power < 0:
            raise ParameterError(f"regressor: invalid monomial (state {idx}, power {power})")

    def tup(v: np.ndarray) -> Vec:
        return tuple(float(x) for x in v)

    return ControllerConfig(
        mode=int(mode), Cp=tup(Cp_), Am=tuple(tup(r) for r in Am), Kx=tup(Kx_), Krc=tup(Krc_),
        PB=tup(P_ @ B), P=tuple(tup(r) for r in P_), rho_lambda=rl, rho_theta=rt,
        crm_gain=l, regressor=tuple(regressor), max_step=hmax,
    )


def initial_state(cfg: ControllerConfig) -> Vec:
    """Zero controller state: x_e = 0, x_m = 0, lambda_hat = 0, theta_hat = 0."""
    return (0.0,) * cfg.state_size


def regressor_values(regressor: tuple[tuple[int, int], ...], x: Vec) -> Vec:
    """Theta(x) = [x_i ** p for (i, p) in regressor] (eq. 32: [alpha^2, alpha^3])."""
    return tuple(x[i] ** p for i, p in regressor)


@dataclass(frozen=True)
class ControlOutput:
    """The control signal and its parts at one instant (eq. 6-11)."""

    u: float
    u_bl: float
    u_ad: float
    u_rc: float
    e: Vec


def control(cfg: ControllerConfig, state: Vec, xp: Vec) -> ControlOutput:
    r"""Control law u = u_bl + u_ad + u_rc (eq. 6).

    .. math::
        u_{bl} = K_x^T x \;(7), \quad
        u_{ad} = \hat\lambda^T x + \hat\theta^T \Theta(x) \;(8), \quad
        u_{rc} = K_{rc} e \;(11), \quad e = x - x_m \;(14)

    Mode 0 uses u_bl only, modes 1 and 3 u_bl + u_ad, mode 2 all three.

    Parameters
    ----------
    cfg : ControllerConfig
    state : tuple of float
        Controller state [x_e, x_m, lambda_hat, theta_hat].
    xp : tuple of float, length n_p
        Measured plant state [alpha (rad), theta (rad), q (rad/s)].
    """
    n = cfg.n
    x = (*xp, state[0])
    xm = state[1 : 1 + n]
    e = tuple(a - b for a, b in zip(x, xm))
    u_bl = sum(k * v for k, v in zip(cfg.Kx, x))
    mode = cfg.mode
    if mode == BASELINE:
        u_ad = 0.0
    else:
        lam = state[1 + n : 1 + 2 * n]
        th = state[1 + 2 * n :]
        phi = regressor_values(cfg.regressor, x)
        u_ad = sum(a * b for a, b in zip(lam, x)) + sum(a * b for a, b in zip(th, phi))
    u_rc = sum(k * v for k, v in zip(cfg.Krc, e)) if mode == ROBUST else 0.0
    return ControlOutput(u=u_bl + u_ad + u_rc, u_bl=u_bl, u_ad=u_ad, u_rc=u_rc, e=e)


def derivatives(cfg: ControllerConfig, state: Vec, r: float, xp: Vec) -> Vec:
    r"""Time derivative of the controller state with r and x_p held.

    .. math::
        \dot x_e = r - C_p x_p \;(2), \quad
        \dot x_m = A_m x_m + B_r r \;[+\, l (x - x_m)\ \text{in CRM}] \;(5),

        \dot{\hat\lambda} = -\rho_\lambda x\, e^T P B, \quad
        \dot{\hat\theta} = -\rho_\theta \Theta(x)\, e^T P B \;(10)

    The adaptive parameters are frozen in mode 0 (baseline).
    """
    n = cfg.n
    x = (*xp, state[0])
    xm = state[1 : 1 + n]
    e = tuple(a - b for a, b in zip(x, xm))
    dxe = r - sum(c * v for c, v in zip(cfg.Cp, xp))
    dxm = [sum(a * v for a, v in zip(row, xm)) for row in cfg.Am]
    dxm[n - 1] += r  # B_r = [0; 1]
    if cfg.mode == CRM and cfg.crm_gain:
        l = cfg.crm_gain
        dxm = [d + l * ei for d, ei in zip(dxm, e)]
    if cfg.mode == BASELINE:
        return (dxe, *dxm) + (0.0,) * (n + len(cfg.regressor))
    ePB = sum(a * b for a, b in zip(e, cfg.PB))
    gl = -cfg.rho_lambda * ePB
    gt = -cfg.rho_theta * ePB
    phi = regressor_values(cfg.regressor, x)
    return (dxe, *dxm, *(gl * v for v in x), *(gt * v for v in phi))


#: Admissible internal step [s] of the FMUs' integrators (declared as min/max of max_step).
MAX_STEP_RANGE = (1e-6, 1.0)
#: The most internal steps one doStep may take: a larger communication step is refused,
#: so that no call runs for longer than about a second.
MAX_SUBSTEPS = 100_000


def check_max_step(value: float) -> float:
    """Validate ``max_step`` against :data:`MAX_STEP_RANGE`; raises ParameterError."""
    hmax = _check_scalar("max_step", value)
    lo, hi = MAX_STEP_RANGE
    if not lo <= hmax <= hi:
        raise ParameterError(f"max_step: expected a value in [{lo:g}, {hi:g}] s, got {hmax:g}")
    return hmax


def substeps(h: float, max_step: float) -> int:
    """Number of equal internal steps of a communication step h (at least 1).

    Raises
    ------
    ParameterError
        More than :data:`MAX_SUBSTEPS` would be needed.
    """
    m = max(1, math.ceil(h / max_step - 1e-9))
    if m > MAX_SUBSTEPS:
        raise ParameterError(
            f"communicationStepSize: expected <= {MAX_SUBSTEPS * max_step:g} s "
            f"({MAX_SUBSTEPS} internal steps of max_step = {max_step:g} s), got {h:g}")
    return m


def step(cfg: ControllerConfig, state: Vec, r: float, xp: Vec, h: float) -> Vec:
    """Integrate the controller state over [t, t + h] with r, x_p held (RK4).

    The step is cut into :func:`substeps` equal substeps, each no longer
    than ``cfg.max_step``.
    """
    m = substeps(h, cfg.max_step)
    dt = h / m
    s = state
    for _ in range(m):
        k1 = derivatives(cfg, s, r, xp)
        k2 = derivatives(cfg, tuple(a + 0.5 * dt * b for a, b in zip(s, k1)), r, xp)
        k3 = derivatives(cfg, tuple(a + 0.5 * dt * b for a, b in zip(s, k2)), r, xp)
        k4 = derivatives(cfg, tuple(a + dt * b for a, b in zip(s, k3)), r, xp)
        s = tuple(
            a + dt / 6.0 * (b1 + 2.0 * b2 + 2.0 * b3 + b4)
            for a, b1, b2, b3, b4 in zip(s, k1, k2, k3, k4)
        )
    return s
