"""What the controller, the plant and the command share: parameter checks, the step
bookkeeping of the FMUs and the simulator, and the regressor Theta(x) of eq. 32.
"""

from __future__ import annotations

import math
import sys
from typing import Any

import numpy as np

from racfmu.errors import ParameterError

Vec = tuple[float, ...]

#: "None" ("no limit", "never") as an FMU declares it: the largest double. FMI Library's
#: FMI 3.0 parser refuses start="INF" (a valid xs:double), so the five limits and times
#: whose default is none start here, and every value >= NONE (inf included) means none.
NONE = sys.float_info.max


def none_as_inf(value: float) -> float:
    """``value`` with "none" (>= :data:`NONE`, the largest double, or +inf) as +inf, the
    kernels' one word for it; any other value unchanged (nan stays nan, for the checks).
    """
    x = float(value)
    return math.inf if x >= NONE else x


def is_number(x: Any) -> bool:
    """A number as JSON has it: an int or a float (inf and nan included), not a boolean."""
    return isinstance(x, (int, float)) and not isinstance(x, bool)


def check_array(name: str, value: object, shape: tuple[int, ...]) -> np.ndarray:
    """``value`` as a float array of ``shape`` with finite entries, else ParameterError
    naming the first bad entry (1-based, as the FMU variables).
    """
    arr = np.asarray(value, dtype=float)
    if arr.shape != shape:
        raise ParameterError(f"{name}: expected shape {shape}, got {arr.shape}")
    bad = ~np.isfinite(arr)
    if bad.any():
        idx = tuple(int(i) + 1 for i in np.argwhere(bad)[0])
        label = name + "[" + ",".join(str(i) for i in idx) + "]"
        raise ParameterError(f"{label}: expected a finite number, got {arr[bad][0]}")
    return arr


def check_spd(name: str, value: object, n: int) -> np.ndarray:
    """``value`` as an n x n symmetric positive definite matrix, else ParameterError naming
    it: finite entries, symmetric to 1e-9 of its largest entry (at least 1), the smallest
    eigenvalue of its symmetric part > 0 (the adaptive law's P, the monitor's P_s; the C
    twin is ``read_spd``).
    """
    P = check_array(name, value, (n, n))
    if np.max(np.abs(P - P.T)) > 1e-9 * max(1.0, float(np.max(np.abs(P)))):
        raise ParameterError(f"{name}: expected a symmetric matrix, got {name} != {name}^T")
    lam_min = float(np.min(np.linalg.eigvalsh(0.5 * (P + P.T))))
    if lam_min <= 0:
        raise ParameterError(f"{name}: expected positive definite, got smallest eigenvalue "
                             f"{lam_min:g}")
    return P


def check_scalar(name: str, value: float, *, lo: float | None = None) -> float:
    """``value`` as a finite float (>= ``lo`` if given), else ParameterError."""
    x = float(value)
    if not math.isfinite(x):
        raise ParameterError(f"{name}: expected a finite number, got {x}")
    if lo is not None and x < lo:
        raise ParameterError(f"{name}: expected >= {lo:g}, got {x:g}")
    return x


def check_limit(name: str, value: float) -> float:
    """A limit or a time: a number > 0, where +inf (or :data:`NONE`, returned as +inf)
    means none ("no limit", "never"); nan, 0 and negative values raise ParameterError.
    """
    x = none_as_inf(value)
    if not x > 0:  # (nan compares false)
        raise ParameterError(f"{name}: expected > 0 (inf: none), got {x:g}")
    return x


def limit(value: float, bound: float, rate: float, prev: float | None, dt: float) -> float:
    """``value`` within +-``bound`` and within ``rate`` dt of ``prev`` (the value at the
    previous communication point, dt ago; None or dt = 0: no rate limit). inf: no limit.
    """
    lo, hi = -bound, bound
    if prev is not None and dt > 0:
        d = rate * dt
        lo, hi = max(lo, prev - d), min(hi, prev + d)
    return min(max(value, lo), hi)


def check_flag(name: str, value: object) -> bool:
    """A Boolean parameter: True, False, 1 or 0; anything else raises ParameterError."""
    if value in (True, False) and not isinstance(value, float):
        return bool(value)
    raise ParameterError(f"{name}: expected true or false, got {value!r}")


#: Admissible internal step [s] of the FMUs' integrators (declared as min/max of max_step).
MAX_STEP_RANGE = (1e-6, 1.0)
#: The most internal steps one doStep may take: a larger communication step is refused,
#: so that no call runs for longer than about a second.
MAX_SUBSTEPS = 100_000


def check_max_step(value: float) -> float:
    """Validate ``max_step`` against :data:`MAX_STEP_RANGE`; raises ParameterError."""
    hmax = check_scalar("max_step", value)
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


#: The tolerance of a communication point or step, in units of the double epsilon of the
#: larger of the time and the step (both families; fmu_common.c uses the same 8)
POINT_ULPS = 8.0


def step_in_force(prev: float | None, h: float, t: float) -> float:
    """The step size a model integrates over: ``prev`` (the last one) when ``h`` differs
    from it by no more than the communication-point tolerance, else ``h``.

    A master that computes each step as t_(k+1) - t_k (fmusim does: (k+1)h - kh) hands a
    step that differs from h by an ulp of t in most steps. That is rounding, not a new
    step: the model goes on with the step in force, and its maps over h (the controller's
    matrix exponentials) are not computed again; a master with exact steps is not affected
    at all. The C twin is ``fmu_step_in_force`` (fmu_common.c).
    """
    if prev is not None and abs(h - prev) <= POINT_ULPS * sys.float_info.epsilon * max(
            abs(t), prev):
        return prev
    return h


#: The most communication steps of one run (10^8: about 30 hours simulated at 1 ms), so
#: that a mistyped stop time or step size is refused before the run, not after hours.
MAX_STEPS = 10**8


def n_steps(stop_time: float, h: float) -> int:
    """Number of steps of size h in [0, stop_time]; h must divide stop_time."""
    if not h > 0:
        raise ParameterError(f"step size: expected > 0, got {h:g}")
    if not stop_time > 0:
        raise ParameterError(f"stop time: expected > 0, got {stop_time:g}")
    if not (math.isfinite(stop_time) and math.isfinite(h)) or stop_time / h > MAX_STEPS:
        raise ParameterError(
            f"stop time / step size: expected at most {MAX_STEPS:.0e} steps, got "
            f"{stop_time:g} s / {h:g} s = {stop_time / h:.3g}")
    k = round(stop_time / h)
    if k < 1 or abs(k * h - stop_time) > 1e-9 * max(1.0, stop_time):
        raise ParameterError(
            f"step size: expected a divisor of the stop time {stop_time:g}, got {h:g}"
        )
    return k


#: A basis function of Theta(x): a monomial (i, p): x_i ** p (eq. 32), or a Gaussian radial
#: basis function (i, c, w): exp(-((x_i - c) / w)^2 / 2).
Basis = tuple


def power(x: float, a: float) -> float:
    """x^a, for an integral a in [0, 64] as the product x * x * ... * x (left to right).

    The same bits on every platform: ``x ** a`` calls the C library's pow(), which need not
    be correctly rounded (mingw-w64's is not: theta_hat[2] of the win64 FMUs differed by up
    to 4 ulp). The native FMUs' ``la_power`` is the same function.

    Parameters
    ----------
    x : float
        The base.
    a : float
        The exponent; a non-integral or larger one goes to pow().

    Examples
    --------
    >>> power(0.1, 3) == 0.1 * 0.1 * 0.1, power(2.0, 0), power(4.0, 0.5)
    (True, 1.0, 2.0)
    """
    if 0 <= a <= 64 and a == int(a):
        r = 1.0
        for _ in range(int(a)):
            r *= x
        return r
    return x ** a


def regressor_values(regressor: tuple[Basis, ...], x: Vec) -> Vec:
    """Theta(x) (eq. 32: the paper's [alpha^2, alpha^3] are the monomials (0, 2), (0, 3)).

    Examples
    --------
    >>> regressor_values(((0, 2), (0, 0.0, 0.5)), (0.5, 1.0))
    (0.25, 0.6065306597126334)
    """
    return tuple([power(x[b[0]], b[1]) if len(b) == 2 else
                  math.exp(-0.5 * power((x[b[0]] - b[1]) / b[2], 2)) for b in regressor])


def matched_index(B: Any) -> int:
    """The state that mode 4 (L1) takes as the matched direction: the first of the largest
    |B_i| (B_um is then the unit vectors of the other states; the C twin's rule too).

    Examples
    --------
    >>> matched_index((-0.0573, 0.0, -3.5352, 0.0))
    2
    """
    b = [abs(float(x)) for x in B]
    return b.index(max(b))


def check_regressor(regressor: object, n_states: int) -> tuple[Basis, ...]:
    """Validate a regressor: each entry a monomial (state index, power >= 0) or an RBF
    (state index, finite centre, width > 0); raises ParameterError naming the entry.
    """
    out = []
    entry: Any
    for k, entry in enumerate(regressor):  # type: ignore[arg-type]
        b: tuple[Any, ...] = tuple(entry)
        ok = len(b) in (2, 3) and isinstance(b[0], int) and 0 <= b[0] < n_states
        if ok and len(b) == 2:
            ok = b[1] >= 0
        elif ok:
            ok = math.isfinite(b[1]) and math.isfinite(b[2]) and b[2] > 0
        if not ok:
            raise ParameterError(f"regressor[{k + 1}]: expected (state, power >= 0) or "
                                 f"(state, centre, width > 0) with state < {n_states}, got {b}")
        out.append(b if len(b) == 2 else (b[0], float(b[1]), float(b[2])))
    return tuple(out)
