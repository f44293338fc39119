"""The one check of a value given to an FMU variable, where values enter.

A value reaches an FMU from a campaign spec, ``racfmu simulate --set``, an SSV parameter
set or a design file. Before any FMU call it passes :func:`parameter_value`: an Integer
parameter takes only an integral value in its declared range (and in the 32-bit range of
fmi2Integer), a Boolean only true/false (or 0/1), a Real a number; an output, an input
or a local variable is refused naming its causality. Both engines (the Python master and
the C loop) call it through :func:`racfmu.cosim.run_parameters`, so the message is the same
whichever runs the case, and the value that runs is the value that was given.
"""

from __future__ import annotations

import math
from typing import Any, Protocol

from racfmu.errors import RacfmuError
from racfmu.runtime.common import NONE

#: fmi2Integer / fmi3Int32 is a 32-bit signed integer.
INT32 = (-(2**31), 2**31 - 1)


class ValueRefused(RacfmuError, ValueError):
    """A value is not one its variable can take."""


class Variable(Protocol):
    """What a variable declares (fmpy's ScalarVariable has these attributes)."""

    name: str
    type: str
    causality: str
    min: Any
    max: Any
    start: Any


def number_text(x: float | int) -> str:
    """A number as a user would write it (shortest repr: 1e-06, not 9.9999999999999995e-07)."""
    if isinstance(x, bool):
        return "true" if x else "false"
    if isinstance(x, int):
        return str(x)
    return repr(float(x)) if math.isfinite(x) else str(x)


def _bound(text: Any) -> float | None:
    if text is None:
        return None
    try:
        return float(text)
    except (TypeError, ValueError):
        return None


#: What the description of a Real with a finite start says when +inf is "none" for it.
INF_NONE = "(inf: none)"


def admits_inf(var: Variable) -> bool:
    """Whether +inf is a value of its own for the Real ``var`` ("none": no failure, no
    limit): where its description says so, by a declared max="INF", or by no max and a
    start of none, INF or the largest double (ours write no infinite bound and start at
    the largest double, since FMI Library's FMI 3.0 parser refuses INF in either).
    """
    hi = _bound(var.max)
    start = _bound(var.start)
    said = INF_NONE in (getattr(var, "description", None) or "")
    return var.type in ("Real", "Float64") and (
        hi == math.inf or (hi is None and (said or start is not None and start >= NONE)))


def parameter_value(where: str, var: Variable, value: Any) -> bool | int | float:
    """The value ``value`` for the parameter ``var``, as the FMU will take it.

    Parameters
    ----------
    where : str
        Names the value in a message, e.g. ``"controller.mode"``.
    var : Variable
        The variable as its modelDescription declares it.
    value : bool, int, float or str
        What was given (a string from the command line: ``"2"``, ``"true"``, ``"0.5"``).

    Returns
    -------
    bool, int or float
        The same number in the variable's type (2.0 -> 2 for an Integer).

    Raises
    ------
    ValueRefused
        The variable is not a parameter, or the value is not one of its type and range:
        the message names the variable, what it expects and what it got.
    """
    if var.causality != "parameter":
        raise ValueRefused(f"{where}: is an {var.causality}, not a parameter: it cannot be set"
                          if var.causality in ("input", "output", "independent")
                          else f"{where}: is a {var.causality} variable, not a parameter: it "
                          "cannot be set")
    if isinstance(value, str):
        value = _parse(where, value)
    if var.type == "Boolean":
        if isinstance(value, bool):
            return value
        if isinstance(value, (int, float)) and value in (0, 1):
            return bool(value)
        got = number_text(value) if isinstance(value, (int, float)) else repr(value)
        raise ValueRefused(f"{where}: Boolean parameter: expected true or false (1 or 0), got "
                           f"{got}")
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ValueRefused(f"{where}: {var.type} parameter: expected a number, got {value!r}")
    if var.type == "Integer":
        lo, hi = _bound(var.min), _bound(var.max)
        lo = INT32[0] if lo is None else max(lo, INT32[0])
        hi = INT32[1] if hi is None else min(hi, INT32[1])
        if not (math.isfinite(value) and value == math.floor(value) and lo <= value <= hi):
            raise ValueRefused(f"{where}: Integer parameter: expected an integer in "
                              f"[{int(lo)}, {int(hi)}], got {number_text(value)}")
        return int(value)
    x = float(value)
    lo, hi = _bound(var.min), _bound(var.max)
    inf_ok = admits_inf(var)
    if math.isnan(x) or (math.isinf(x) and not (x > 0 and inf_ok)):
        raise ValueRefused(f"{where}: Real parameter: expected a finite number"
                           f"{' (or inf: none)' if inf_ok else ''}, got {number_text(x)}")
    if (lo is not None and x < lo) or (hi is not None and x > hi):
        raise ValueRefused(f"{where}: Real parameter: expected a number in "
                           f"[{number_text(lo if lo is not None else -math.inf)}, "
                           f"{number_text(hi if hi is not None else math.inf)}], got "
                           f"{number_text(x)}")
    return x


def _parse(where: str, text: str) -> bool | int | float:
    """A value written on the command line: true/false, an integer, or a float."""
    low = text.strip().lower()
    if low in ("true", "false"):
        return low == "true"
    try:
        return int(low)
    except ValueError:
        pass
    try:
        return float(low)
    except ValueError:
        raise ValueRefused(f"{where}: expected a number or true/false, got {text!r}") from None
