"""The FMUs' interfaces as data: one table per FMU, written once.

Each FMU declares its variables here, in value-reference order, as :class:`Var` rows (name,
causality, type, start, unit, declared range, description, the checks a value must pass,
direct-feedthrough dependencies). Everything else is made from these tables:

- the pythonfmu adapters register exactly these variables (:meth:`AdapterSlave.register
  <racfmu.fmi.slave.AdapterSlave.register>`), so the value references are the rows' indices;
- ``racfmu build`` writes the units, ranges, exact start values and the ModelStructure
  dependencies of each modelDescription.xml from them, and each FMU's
  ``documentation/index.html`` (:mod:`racfmu.export.docs`);
- the FMU binary refuses a value outside the declared range at fmi2SetReal/Integer (it reads
  the range from the modelDescription);
- the interface table of docs/fmus.md (:mod:`racfmu.export.docs`, checked by a test).

Pure data and the standard library only: the FMUs bundle this module, and the native FMUs
(fmu_src/c) generate their modelDescription from the same tables.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any

from racfmu.runtime import assurance, common
from racfmu.runtime import command as cmd
from racfmu.runtime import plant as plant_rt
from racfmu.runtime.fmu_design import FmuDesign

# ---------------------------------------------------------------- units
#: Exponents (rad, s) of the units used by the FMUs.
Dim = tuple[int, int]
RAD: Dim = (1, 0)
RAD_S: Dim = (1, -1)  # rad/s
STATE_DIMS: tuple[Dim, ...] = (RAD, RAD, RAD_S)  # alpha, theta, q


def unit_name(dim: Dim) -> str:
    """Unit string for rad^a s^b, e.g. (1, -1) -> 'rad/s', (0, -2) -> '1/s2'."""
    num, den = [], []
    for sym, p in zip(("rad", "s"), dim, strict=True):
        if p:
            (num if p > 0 else den).append(sym + (str(abs(p)) if abs(p) != 1 else ""))
    top = ".".join(num) or "1"
    return top + ("/" + ".".join(den) if den else "")


def unit_dims(name: str) -> Dim:
    """Inverse of :func:`unit_name` for the units this package writes."""
    top, _, bottom = name.partition("/")
    dim = [0, 0]
    for part, sign in ((top, 1), (bottom, -1)):
        for tok in filter(None, part.split(".")):
            if tok == "1":
                continue
            sym = "rad" if tok.startswith("rad") else "s"
            p = int(tok[len(sym):] or 1)
            dim[0 if sym == "rad" else 1] += sign * p
    return dim[0], dim[1]


def div(a: Dim, b: Dim) -> Dim:
    """Dimension of a / b."""
    return a[0] - b[0], a[1] - b[1]


def mul(a: Dim, b: Dim) -> Dim:
    """Dimension of a * b."""
    return a[0] + b[0], a[1] + b[1]


def matrix_names(name: str, rows: int, cols: int | None = None) -> list[str]:
    """FMI structured names: ``x[1]..x[n]`` or ``A[1,1]..A[r,c]`` (row-major, 1-based)."""
    if cols is None:
        return [f"{name}[{i + 1}]" for i in range(rows)]
    return [f"{name}[{i + 1},{j + 1}]" for i in range(rows) for j in range(cols)]


# ---------------------------------------------------------------- the table
#: The run-time assurance monitor's defaults (docs/design.md, "Run-time assurance"): the
#: bound of |e|, the dwell and the fade-out [s].
RTA_E_MAX, RTA_DWELL, RTA_FADE = 0.2, 0.5, 0.02
#: Every Real must be finite: the binary refuses anything else at fmi2SetReal with
#: fmi2Error, naming the variable and the value. Inputs are checked again at each doStep:
INPUT_CHECK = "finite at every doStep, else fmi2Error with the state unchanged"
INIT = "at fmi2ExitInitializationMode (fmi2Error)"


@dataclass(frozen=True)
class Var:
    """One FMI variable.

    Attributes
    ----------
    name : str
        FMI name (structured: ``Kx[1]``, ``Ap[2,3]``).
    causality : {"parameter", "input", "output", "local"}
    type : {"Real", "Integer", "Boolean"}
    start : float, int or bool
    unit : str
        Reals only (``rad``, ``rad/s``, ``1/s``, ``1``...).
    description : str
        What it is, with the paper's equation.
    min, max : float or None
        Declared range (inclusive), refused outside at set time by the FMU binary.
    check : str
        Further conditions, and when they are checked (e.g. "> 0 at
        fmi2ExitInitializationMode"); empty when the range and finiteness say it all.
    depends : tuple of str or None
        Outputs: the inputs with direct feedthrough (None for other causalities).
    origin : str
        Where the start value comes from when it is not fixed here: ``"design"`` (the design
        ``racfmu build`` used) or ``"model"`` (the model folder's plant.toml/design.toml).
    states : tuple of str
        Outputs and state derivatives: the continuous states (Model Exchange's knowns beside
        the inputs) they depend on.
    derivative : str
        A state derivative: the name of its state (FMI's ``derivative`` attribute).
    family : str
        ``""``: every FMU family declares the variable; ``"native"``: only the native FMUs
        (the Model Exchange states and their derivatives: pythonfmu 0.7 has no Model
        Exchange). Such rows come after the others, so the value references agree.
    """

    name: str
    causality: str
    type: str = "Real"
    start: float | int | bool = 0.0
    unit: str = ""
    description: str = ""
    min: float | None = None
    max: float | None = None
    check: str = ""
    depends: tuple[str, ...] | None = None
    origin: str = ""
    states: tuple[str, ...] = ()
    derivative: str = ""
    family: str = ""

    @property
    def variability(self) -> str:
        """``fixed`` for parameters (set before initialization only), ``discrete`` for the
        other Booleans and Integers, else ``continuous``.
        """
        if self.causality == "parameter":
            return "fixed"
        return "continuous" if self.type == "Real" else "discrete"

    @property
    def base(self) -> str:
        """The name without its index: ``Kx`` of ``Kx[2]``."""
        return self.name.partition("[")[0]


@dataclass(frozen=True)
class Interface:
    """The variables of one FMU, in value-reference order, and what its documentation says.

    Attributes
    ----------
    model : str
        Model identifier (the FMU's file name).
    description : str
    equations : tuple of str
        The equations the FMU computes, one line each (for its documentation).
    variables : tuple of Var
    notes : tuple of str
        Timing and behaviour a tool user needs (for its documentation).
    """

    model: str
    description: str
    equations: tuple[str, ...]
    variables: tuple[Var, ...]
    notes: tuple[str, ...] = ()

    def for_family(self, family: str) -> Interface:
        """The table as FMU family ``family`` (``python`` or ``native``) declares it."""
        keep = tuple(v for v in self.variables if v.family in ("", family))
        return self if len(keep) == len(self.variables) else replace(self, variables=keep)

    @property
    def continuous_states(self) -> tuple[Var, ...]:
        """The Model Exchange states, in order (the variables a derivative names)."""
        names = [v.derivative for v in self.variables if v.derivative]
        by_name = {v.name: v for v in self.variables}
        return tuple(by_name[n] for n in names)

    def of(self, causality: str) -> tuple[Var, ...]:
        """The variables of one causality, in order."""
        return tuple(v for v in self.variables if v.causality == causality)

    def names(self, causality: str) -> list[str]:
        """Names of the variables of one causality, in order."""
        return [v.name for v in self.of(causality)]


def _gain_units(n_p: int) -> list[str]:
    x_dims = (*STATE_DIMS[:n_p], mul(RAD, (0, 1)))  # x = [alpha, theta, q, xe]
    return [unit_name(div(RAD, dim)) for dim in x_dims]  # u = K . x


def _theta_units(regressor: tuple[tuple, ...]) -> list[str]:
    """Units of theta_hat / theta_p: theta . Theta(x) is an angle like u (eq. 8, 32); an RBF
    is dimensionless.
    """
    return [unit_name(div(RAD, (STATE_DIMS[b[0]][0] * b[1], STATE_DIMS[b[0]][1] * b[1])))
            if len(b) == 2 else "rad" for b in regressor]


def _basis_text(states: tuple[str, ...], regressor: tuple[tuple, ...]) -> str:
    """Theta(x) in words: alpha^2, exp(-((alpha - c) / w)^2 / 2), ..."""
    return ", ".join(f"{states[b[0]]}^{b[1]}" if len(b) == 2 else
                     f"exp(-(({states[b[0]]} - {b[1]:.4g}) / {b[2]:.4g})^2 / 2)"
                     for b in regressor)


def _state_units(n_p: int) -> list[str]:
    return [unit_name(d) for d in STATE_DIMS[:n_p]]


def _plant_matrices(Ap: Any, Bp: Any, what: str, origin: str) -> list[Var]:
    n_p = len(Bp)
    out = [Var(f"Ap[{i + 1},{j + 1}]", "parameter", start=float(Ap[i][j]),
               unit=unit_name(div(div(STATE_DIMS[i], STATE_DIMS[j]), (0, 1))),
               description=f"{what}state matrix (eq. 33)", origin=origin)
           for i in range(n_p) for j in range(n_p)]
    out += [Var(f"Bp[{i + 1}]", "parameter", start=float(Bp[i]),
                unit=unit_name(div(div(STATE_DIMS[i], RAD), (0, 1))),
                description=f"{what}input vector (eq. 33)", origin=origin)
            for i in range(n_p)]
    return out


def controller(states: tuple[str, ...], regressor: tuple[tuple[int, int], ...],
               design: FmuDesign, rho_lambda: float, rho_theta: float) -> Interface:
    """The RobustAdaptiveController FMU (eq. 2-11, docs/design.md section 3).

    Parameters
    ----------
    states : tuple of str
        The plant's states (its inputs), ``("alpha", "theta", "q")``.
    regressor : tuple of (int, int)
        Theta(x) monomials (eq. 32): the length of ``theta_hat``.
    design : FmuDesign
        What the FMU is built from (:attr:`racfmu.design.Design.fmu`): the start values of
        Ap, Bp, Cp, Kx, Krc, P, q_P, l1_omega, l1_As and the step limits.
    rho_lambda, rho_theta : float
        Default adaptation gains (design.toml).
    """
    n_p = len(states)
    n = n_p + 1
    gains, thetas = _gain_units(n_p), _theta_units(regressor)
    x_units = [*_state_units(n_p), unit_name(mul(RAD, (0, 1)))]
    v: list[Var] = [Var("r", "input", unit="rad", description="pitch-angle command r(t)",
                        check=INPUT_CHECK)]
    v += [Var(s, "input", unit=u, description=f"measured plant state {s}", check=INPUT_CHECK)
          for s, u in zip(states, _state_units(n_p), strict=True)]
    # u_bl, u_ad, u_rc and u depend on x_p (not on r: r only drives the states' ODE)
    st = tuple(states)
    v += [Var("u", "output", unit="rad", depends=st,
              description="elevator command u = u_bl + u_ad + u_rc (eq. 6)"),
          Var("u_bl", "output", unit="rad", depends=st, description="baseline part Kx^T x (eq. 7)"),
          Var("u_ad", "output", unit="rad", depends=st,
              description="adaptive part lambda_hat^T x + theta_hat^T Theta(x) (eq. 8)"),
          Var("u_rc", "output", unit="rad", depends=st,
              description="robust compensator Krc e (eq. 11), nonzero in mode 2 only"),
          Var("xe", "output", unit=x_units[-1], depends=(),
              description="integral of r - theta (eq. 2)")]
    v += [Var(name, "output", unit=u, depends=(), description="reference model state (eq. 5)")
          for name, u in zip(matrix_names("xm", n), x_units, strict=True)]
    v += [Var(name, "output", unit=u, depends=(states[i],) if i < n_p else (),
              description="state error x - xm (eq. 14)")
          for i, (name, u) in enumerate(zip(matrix_names("e", n), x_units, strict=True))]
    v += [Var(name, "output", unit=u, depends=(),
              description="adaptive parameter lambda_hat (eq. 10)")
          for name, u in zip(matrix_names("lambda_hat", n), gains, strict=True)]
    v += [Var(name, "output", unit=u, depends=(),
              description="adaptive parameter theta_hat (eq. 10)")
          for name, u in zip(matrix_names("theta_hat", len(regressor)), thetas, strict=True)]
    v += [Var("u_unlimited", "output", unit="rad", depends=st,
              description="u_bl + u_ad + u_rc before the limits u_max, u_rate_max"),
          Var("limited", "output", "Boolean", start=False, depends=st,
              description="true while a limit makes u differ from u_unlimited")]
    # beyond the paper: mode 4, L1 adaptive control
    matched = common.matched_index(design.Bp)
    others = [i for i in range(n) if i != matched]
    x_names = (*states, "xe")
    um_names = ", ".join(f"{x_names[i]}'" for i in others)
    v.append(Var("sigma_m_hat", "output", unit="rad", depends=(),
                 description="mode 4: the matched uncertainty estimate held over the last "
                 "step (in u's units; C(s) cancels it), 0 in other modes"))
    v += [Var(name, "output", unit=unit_name(div(dim, (0, 1))), depends=(),
              description=f"mode 4: the unmatched uncertainty estimates along {um_names} "
              f"(this entry: {x_names[i]}'), held over the last step; 0 in other modes")
          for name, i, dim in zip(matrix_names("sigma_um_hat", n - 1), others,
                                  [(*STATE_DIMS[:n_p], mul(RAD, (0, 1)))[i] for i in others],
                                  strict=True)]
    # beyond the paper: run-time assurance (racfmu.runtime.assurance)
    v += [Var("V", "output", unit="1", depends=("r", *st),
              description="run-time assurance: V = (x - x*(r))^T rta_P_s (x - x*(r)), x = "
              "[x_p; xe], x*(r) = -A_m^-1 B_r r (the baseline's safe set is V <= c_max)"),
          Var("rta_active", "output", "Boolean", start=False, depends=st,
              description="run-time assurance: true while the baseline (mode 0) flies "
              "instead of the mode chosen"),
          Var("rta_reason", "output", "Integer", start=0, depends=st,
              description="why the baseline flies: " + "; ".join(
                  f"{k} {t}" for k, t in assurance.REASONS.items())),
          Var("rta_switches", "output", "Integer", start=0, depends=st,
              description="run-time assurance: switches to the baseline so far")]
    v.append(Var("mode", "parameter", "Integer", start=2, min=0, max=4,
                  description="0 baseline, 1 MRAC, 2 robust MRAC (the paper's), 3 CRM, 4 L1 "
                  "adaptive control (not in the paper)"))
    v += _plant_matrices(design.Ap, design.Bp, "nominal plant ", "design")
    v += [Var(f"Cp[{j + 1}]", "parameter", start=float(design.Cp[j]),
              unit=unit_name(div(RAD, STATE_DIMS[j])), description="output row (y = theta)",
              origin="design") for j in range(n_p)]
    hurwitz = f"with Ap, Bp, Cp: A_m = A + B Kx^T Hurwitz (eq. 5/7), {INIT}"
    v += [Var(name, "parameter", start=float(k), unit=u, origin="design", check=hurwitz,
              description="baseline gain (eq. 7)")
          for name, k, u in zip(matrix_names("Kx", n), design.Kx, gains, strict=True)]
    v += [Var(name, "parameter", start=float(k), unit=u, origin="design",
              description="robust gain (eq. 11)")
          for name, k, u in zip(matrix_names("Krc", n), design.Krc, gains, strict=True)]
    v += [Var(name, "parameter", start=float(p), unit="1", origin="design",
              check=f"symmetric positive definite when P_auto is false, {INIT}",
              description="adaptive-law matrix (eq. 10), used when P_auto is false")
          for name, p in zip(matrix_names("P", n, n), design.P.ravel(),
                             strict=True)]
    v += [Var("P_auto", "parameter", "Boolean", start=False,
              description="true: P solves Am^T P + P Am = -q_P I at initialization "
              "(set it when you change Kx)"),
          Var("q_P", "parameter", start=design.q_P, unit="1", min=0.0,
              origin="design", check=f"> 0, {INIT}",
              description="Q_P = q_P I of the Lyapunov equation (eq. 10), used when P_auto "
              "is true"),
          Var("rho_lambda", "parameter", start=float(rho_lambda), unit="1", min=0.0,
              origin="model", description="adaptation gain of lambda_hat, Gamma = rho I "
              "(eq. 10)"),
          Var("rho_theta", "parameter", start=float(rho_theta), unit="1", min=0.0,
              origin="model", description="adaptation gain of theta_hat (eq. 10)"),
          Var("crm_gain", "parameter", start=0.0, unit="1/s", min=0.0,
              description="CRM feedback l: xm' = Am xm + Br r + l (x - xm) in mode 3"),
          # beyond the paper: robustness modifications and limits of u
          Var("projection", "parameter", "Boolean", start=False,
              description="projection operator on lambda_hat and theta_hat (Lavretsky & Wise): "
              "|v| <= v_max sqrt(1 + projection_eps) at every communication point"),
          Var("lambda_hat_max", "parameter", start=10.0, unit="1", min=0.0,
              check=f"> 0, {INIT}", description="projection bound of |lambda_hat|"),
          Var("theta_hat_max", "parameter", start=10.0, unit="1", min=0.0,
              check=f"> 0, {INIT}", description="projection bound of |theta_hat|"),
          Var("projection_eps", "parameter", start=0.1, unit="1", min=0.0, max=1.0,
              check=f"> 0, {INIT}", description="projection tolerance eps, 0 < eps <= 1"),
          Var("sigma_mod", "parameter", start=0.0, unit="1", min=0.0,
              description="sigma-modification: adds -rho sigma_mod v to each estimate's rate"),
          Var("e_mod", "parameter", start=0.0, unit="1", min=0.0,
              description="e-modification: adds -rho e_mod |e^T P B| v to each estimate's "
              "rate"),
          Var("dead_zone", "parameter", start=0.0, unit="1", min=0.0,
              description="no adaptation while |e| <= dead_zone"),
          Var("u_max", "parameter", start=common.NONE, unit="rad", min=0.0, max=math.inf,
              check=f"> 0 (inf: no limit), {INIT}", description="limit of |u|"),
          Var("u_rate_max", "parameter", start=common.NONE, unit="rad/s", min=0.0, max=math.inf,
              check=f"> 0 (inf: no limit), {INIT}",
              description="limit of |u(t_k) - u(t_k-1)| / (t_k - t_k-1)"),
          Var("anti_windup", "parameter", "Boolean", start=True,
              description="while u is limited: conditional integration of xe and "
              "pseudo-control hedging of the reference model (xm' gets -B (u_unlimited - u))"),
          Var("x_m_init", "parameter", "Integer", start=0, min=0, max=1,
              description="the reference model's start: 0 xm(0) = 0 (the paper's), 1 the "
              "plant's state: xm = x (the inputs and xe) until the first doStep, so e(0) = 0 "
              "and u(0) has no jolt from a plant that does not start at rest")]
    v.append(Var("l1_omega", "parameter", start=design.l1_omega, unit="rad/s",
                 min=0.0, origin="design", check=f"> 0, {INIT}",
                 description="mode 4: bandwidth of the low-pass filter C(s) = omega / "
                 "(s + omega) on the matched estimate"))
    v += [Var(name, "parameter", start=float(a), unit="1/s", origin="design",
              check=f"Hurwitz, {INIT}",
              description="mode 4: the state predictor's error dynamics x_tilde' = l1_As "
              "x_tilde + ... (default A_m)")
          for name, a in zip(matrix_names("l1_As", n, n),
                             design.l1_As.ravel(), strict=True)]
    v += [Var(f"h_max[{i + 1}]", "parameter", start=float(h), unit="s", min=0.0,
              origin="design", check="doStep with a larger step in this mode logs one warning "
              "per run (status stays fmi2OK)",
              description=f"largest stable communication step of mode {i} (the frozen loop's "
              "spectral radius < 1 over the design's Lambda range, racfmu margins)")
          for i, h in enumerate(design.h_max)]
    v.append(Var("rta", "parameter", "Boolean", start=False,
                 description="run-time assurance: a monitor switches to the baseline (mode 0) "
                 "before the state leaves its safe set, and back (off: the paper's runs, bit "
                 "for bit)"))
    v += [Var(name, "parameter", start=float(a), unit="1", origin="design",
              check=f"symmetric positive definite, {INIT}",
              description="run-time assurance: P_s of V, the baseline's common Lyapunov "
              "matrix over the design's Lambda range (racfmu design)")
          for name, a in zip(matrix_names("rta_P_s", n, n), design.rta_P_s.ravel(),
                             strict=True)]
    v += [Var("rta_V_trip", "parameter", start=design.rta_V_trip, unit="1", min=0.0,
              origin="design", check=f"> 0, {INIT}",
              description="run-time assurance: to the baseline when V rises above it "
              "(default half of the design's c_max, the largest level of V inside |alpha|, "
              "|theta| <= 30 deg, |u| <= 30 deg)"),
          Var("rta_V_back", "parameter", start=design.rta_V_back, unit="1", min=0.0,
              origin="design", check=f"in (0, rta_V_trip), {INIT}",
              description="run-time assurance: back to the mode chosen only with V at most "
              "this (default a quarter of c_max)"),
          Var("rta_e_max", "parameter", start=RTA_E_MAX, unit="1", min=0.0, max=math.inf,
              check=f"> 0 (inf: none), {INIT}",
              description="run-time assurance: to the baseline when |e| (Euclidean, as the "
              "dead zone's) stays above it for longer than rta_dwell (inf: none)"),
          Var("rta_dwell", "parameter", start=RTA_DWELL, unit="s", min=0.0,
              description="run-time assurance: how long |e| > rta_e_max or a limited u may "
              "last, and the least time on the baseline before the way back"),
          Var("rta_fade", "parameter", start=RTA_FADE, unit="s", min=0.0,
              description="run-time assurance: the adaptive and robust parts of u fade out "
              "linearly over this time on the baseline (0: at once)"),
          Var("rta_latch", "parameter", "Boolean", start=False,
              description="run-time assurance: stay on the baseline once switched")]
    return Interface(
        model="RobustAdaptiveController",
        description="Robust adaptive pitch controller: LQR-PI + MRAC + H-inf compensator",
        equations=(
            "x = [x_p; x_e], x_e' = r - C_p x_p (eq. 2-4)",
            "u = u_bl + u_ad + u_rc (eq. 6); u_bl = Kx^T x (eq. 7)",
            "u_ad = lambda_hat^T x + theta_hat^T Theta(x), Theta(x) = "
            + _basis_text(states, regressor) + " (eq. 8, 32)",
            "xm' = A_m xm + B_r r, A_m = A + B Kx^T (eq. 5/7); mode 3 adds l (x - xm)",
            "lambda_hat' = -rho_lambda x e^T P B, theta_hat' = -rho_theta Theta(x) e^T P B, "
            "e = x - xm (eq. 10, 14)",
            "u_rc = Krc e (eq. 11)",
            "mode 4 (L1): x_hat' = l1_As (x_hat - x) + [Ap x_p + Bp u; xe'] + B sigma_m_hat + "
            "B_um sigma_um_hat; [B B_um] sigma_hat = -Phi(h)^-1 e^(l1_As h) (x_hat - x) at "
            "each communication point, Phi(h) = int_0^h e^(l1_As t) dt; u_ad = u_f, "
            "u_f' = l1_omega (-sigma_m_hat - u_f)",
        ),
        variables=tuple(v),
        notes=(
            "u, u_bl, u_ad, u_rc and e are computed from the inputs set at the same "
            "communication point (direct feedthrough, declared in ModelStructure): a "
            "Gauss-Seidel master adds no step of delay.",
            "doStep(t, h) advances xe, xm, lambda_hat, theta_hat with r and x_p held over "
            "[t, t + h] by the exact solution of their ODE (linear with the inputs held: one "
            "matrix exponential per step size, any h > 0).",
            "Mode 0 freezes lambda_hat and theta_hat; modes 1 and 3 add u_ad; mode 2 adds "
            "u_ad and u_rc; mode 4 (L1) freezes them too and adds the filtered matched "
            "estimate u_f as u_ad. Its adaptation period is the communication step; "
            "x_hat starts at x at the first doStep; B_um is the unit vectors of the states "
            "B does not act on most.",
        ),
    )


def plant(states: tuple[str, ...], regressor: tuple[tuple[int, int], ...], Ap: Any, Bp: Any,
          Lambda: float, theta_p: Any, disturbance: str) -> Interface:
    """The AircraftShortPeriod FMU (eq. 1, 32-34), with the model's defaults."""
    n_p = len(states)
    v: list[Var] = [Var("u", "input", unit="rad", description="elevator command",
                        check=INPUT_CHECK)]
    v += [Var(s, "output", unit=u, depends=(), states=(f"x[{i + 1}]",),
              description=f"plant state {s}")
          for i, (s, u) in enumerate(zip(states, _state_units(n_p), strict=True))]
    v += _plant_matrices(Ap, Bp, "", "model")
    v.append(Var("Lambda", "parameter", start=float(Lambda), unit="1", origin="model",
                 check=f"> 0, {INIT}", description="control effectiveness (eq. 1)"))
    v += [Var(f"theta_p[{k + 1}]", "parameter", start=float(c), unit=u, origin="model",
              description="matched uncertainty weight (eq. 34)")
          for k, (c, u) in enumerate(zip(theta_p, _theta_units(regressor), strict=True))]
    v.append(Var("d_scale", "parameter", start=1.0, unit="1",
                 description="scale of d_p(t) (eq. 34): 1 as in the paper, 0 none"))
    v += [Var(f"{s}0", "parameter", start=0.0, unit=u, description=f"initial {s}")
          for s, u in zip(states, _state_units(n_p), strict=True)]
    lo, hi = common.MAX_STEP_RANGE
    v += [Var("max_step", "parameter", start=1e-3, unit="s", min=lo, max=hi,
              check=f"a doStep needing more than {common.MAX_SUBSTEPS} substeps is refused "
              "(fmi2Error, state unchanged)", description="largest internal RK4 step"),
          Var("tau_act", "parameter", start=0.0, unit="s", min=0.0,
              description="first-order actuator time constant (not in the paper; 0 = none)"),
          Var("u_delay", "parameter", start=0.0, unit="s", min=0.0, max=plant_rt.MAX_DELAY,
              check=f"a whole number of communication steps (at most "
              f"{plant_rt.MAX_DELAY_STEPS}), the step constant: else fmi2Error at doStep",
              description="transport delay of u: the plant acts on the command received "
              "u_delay earlier, 0 before (not in the paper; racfmu margins)"),
          Var("delta_e", "output", unit="rad", depends=("u",), states=(f"x[{n_p + 1}]",),
              description="elevator deflection acting on the plant (= u without actuator "
              "or limits)"),
          # beyond the paper: in-flight failure, actuator limits, sensor noise
          Var("t_fail", "parameter", start=common.NONE, unit="s", max=math.inf,
              description="from the first communication point at or after t_fail, Lambda "
              "and theta_p are Lambda_fail and theta_p_fail (inf: never)"),
          Var("Lambda_fail", "parameter", start=float(Lambda), unit="1", origin="model",
              check=f"> 0, {INIT}", description="Lambda after the failure")]
    v += [Var(f"theta_p_fail[{k + 1}]", "parameter", start=float(c), unit=u, origin="model",
              description="theta_p after the failure")
          for k, (c, u) in enumerate(zip(theta_p, _theta_units(regressor), strict=True))]
    v += [Var("u_limit", "parameter", start=common.NONE, unit="rad", min=0.0, max=math.inf,
              check=f"> 0 (inf: none), {INIT}", description="actuator deflection limit"),
          Var("u_rate_limit", "parameter", start=common.NONE, unit="rad/s", min=0.0,
              max=math.inf, check=f"> 0 (inf: none), {INIT}",
              description="actuator rate limit between communication points")]
    v += [Var(f"noise_std[{i + 1}]", "parameter", start=0.0, unit=u, min=0.0,
              description=f"standard deviation of the sensor noise on {s}")
          for i, (s, u) in enumerate(zip(states, _state_units(n_p), strict=True))]
    v.append(Var("noise_seed", "parameter", "Integer", start=0, min=0, max=2**31 - 1,
                  description="seed of the sensor noise (a function of the seed and the "
                  "communication point)"))
    v.append(Var("theta_sin", "parameter", start=0.0, unit="rad",
                 description="weight of a matched theta_sin sin(alpha) term added to "
                 "theta_p^T Theta(x_p) (outside the paper's span)"))
    v += _plant_states(states)
    return Interface(
        model="AircraftShortPeriod",
        description="NASA GTM short-period dynamics, Mach 0.8, 30,000 ft, with uncertainties",
        equations=(
            "x_p' = A_p x_p + B_p (Lambda u + theta_p^T Theta(x_p)) + d_scale d_p(t) (eq. 1, 32)",
            "Theta(x_p) = " + _basis_text(states, regressor) + " (eq. 32)",
            f"d_p(t) = {disturbance} (eq. 34)",
            "with tau_act > 0: delta_e' = (u - delta_e) / tau_act replaces u (not in the paper)",
        ),
        variables=tuple(v),
        notes=(
            "doStep(t, h) integrates eq. 32 with u held by classical RK4 in "
            "ceil(h / max_step) equal substeps.",
            "A state beyond 1e6 in magnitude ends the run: doStep returns fmi2Discard with "
            "a warning 'diverged at t = ...' (a result, not an error).",
        ),
    )


def _plant_states(states: tuple[str, ...]) -> list[Var]:
    """The native plant's continuous states x = (alpha, theta, q, delta) and their
    derivatives (Model Exchange; local variables in co-simulation), after the other rows.

    delta, the actuator's deflection, is a state whatever tau_act (a modelDescription
    declares a fixed number of states): with tau_act = 0 it stays 0 and its derivative is 0.
    """
    n_p = len(states)
    units = [*_state_units(n_p), "rad"]
    names = [*states, "delta"]
    xs = matrix_names("x", n_p + 1)
    # the measured outputs are x[i] plus noise; delta_e is x[4] with the actuator, else u
    out = [Var(x, "local", unit=u, family="native",
               description=f"continuous state: {s}" + (
                   " (the actuator's deflection with tau_act > 0; 0 and constant without)"
                   if s == "delta" else " (without the sensor noise)"))
           for x, s, u in zip(xs, names, units, strict=True)]
    # d alpha/dt, d theta/dt, d q/dt: eq. 32 (every state through A_p and Theta(x_p), and
    # delta or u); d delta/dt = (u - delta) / tau_act
    out += [Var(f"der({x})", "local", unit=unit_name(div(unit_dims(u), (0, 1))),
                family="native", derivative=x, depends=("u",),
                states=tuple(xs) if i < n_p else (xs[-1],),
                description=f"derivative of {s}" + (" (eq. 32)" if i < n_p else
                                                     " (the actuator lag)"))
            for i, (x, s, u) in enumerate(zip(xs, names, units, strict=True))]
    return out


def command() -> Interface:
    """The PitchCommand FMU (the paper's section 4 command and three more signals)."""
    d = cmd.CommandConfig()
    v = (
        Var("r", "output", unit="rad", start=cmd.pitch_command(d, 0.0), depends=(),
            description="pitch-angle command"),
        Var("signal", "parameter", "Integer", start=d.signal, min=0, max=3,
            description="0 square wave, 1 step, 2 doublet, 3 sine"),
        Var("amplitude", "parameter", start=d.amplitude, unit="rad",
            description="amplitude (default 5 deg)"),
        Var("omega", "parameter", start=d.omega, unit="rad/s",
            check=f"> 0 for the square wave and the sine, {INIT}",
            description="square-wave / sine frequency (default pi/30: half period 30 s)"),
        Var("t0", "parameter", start=d.t0, unit="s", description="start of step, doublet, sine"),
        Var("width", "parameter", start=d.width, unit="s", check=f"> 0 for the doublet, {INIT}",
            description="duration of each doublet half"),
        Var("offset", "parameter", start=d.offset, unit="rad", description="constant offset"),
    )
    return Interface(
        model="PitchCommand",
        description="Pitch-angle command: square wave, step, doublet or sine",
        equations=(
            "square: r = offset + amplitude, sign changing every pi/omega s, starting "
            "positive (paper section 4: 5 deg, pi/30 rad/s)",
            "step: offset + amplitude for t >= t0; doublet: +amplitude on [t0, t0 + width), "
            "-amplitude on [t0 + width, t0 + 2 width); sine: amplitude sin(omega (t - t0)) "
            "for t >= t0",
        ),
        variables=v,
        notes=("r at a communication point t is r(t); doStep only advances the time.",),
    )


#: The FMUs of the closed loop, each with a table here (the controller, the plant, the
#: command), in the order ``racfmu build`` builds them.
FMU_NAMES = ("RobustAdaptiveController", "AircraftShortPeriod", "PitchCommand")


def of_model(name: str, model: Any, design: FmuDesign | None = None) -> Interface:
    """The interface of FMU ``name`` for a loaded model (and, for the controller, a design).

    Raises
    ------
    KeyError
        Unknown FMU name.
    ValueError
        The controller without a design.
    """
    p = model.plant
    if name == "RobustAdaptiveController":
        if design is None:
            raise ValueError("RobustAdaptiveController: the interface needs a design")
        return controller(tuple(p.states), design.regressor,
                          design, model.design.rho_lambda, model.design.rho_theta)
    if name == "AircraftShortPeriod":
        dist = "[" + ", ".join(
            (f"{d.amplitude:g} {d.kind} {d.omega:g}t" if d.kind != "const" else f"{d.amplitude:g}")
            for d in p.disturbance) + "]"
        return plant(tuple(p.states), tuple(p.regressor), p.Ap, p.Bp, p.Lambda, p.theta_p, dist)
    if name == "PitchCommand":
        return command()
    raise KeyError(f"unknown FMU {name!r}")
