"""What the controller FMU is built from: the ``fmu`` part of a design, typed and checked.

:class:`FmuDesign` is the part of :class:`racfmu.design.Design` that ``racfmu build`` puts into
the controller FMU (its parameters' start values, eq. 2-11, 33) and that the FMU reads back
from its ``resources/design.json``. It lives here, beside the core, because the FMU runtime
reads it and imports nothing of the design tools. JSON appears only at the file edge:
:meth:`FmuDesign.from_json` checks what it reads the way the controller checks its
parameters, :meth:`FmuDesign.to_json` writes the same keys back.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from racfmu.errors import RacfmuError
from racfmu.runtime import assurance, core
from racfmu.runtime.common import is_number

#: The keys of the JSON form, in the order they are written.
KEYS = ("model_dir", "Ap", "Bp", "Cp", "Kx", "Kx_source", "Krc", "Krc_source", "P",
        "P_source", "q_P", "regressor", "regressor_source", "h_max", "h_max_source",
        "delay_margin", "l1_omega", "l1_As", "rta_P_s", "rta_c_max", "rta_V_trip", "rta_V_back")

#: The keys that hold a word saying where a value came from.
_SOURCES = ("Kx_source", "Krc_source", "P_source", "regressor_source", "h_max_source")

#: The controller's modes (core.MODE_NAMES): one step limit and one delay margin each.
N_MODES = len(core.MODE_NAMES)


def _frozen(a: Any) -> np.ndarray:
    """A read-only float copy of ``a``: a frozen design cannot be changed through an array."""
    out = np.array(a, dtype=float)
    out.setflags(write=False)
    return out


@dataclass(frozen=True, eq=False)
class FmuDesign:
    """The design as the controller FMU starts from it (``racfmu build``, resources/design.json).

    Attributes
    ----------
    model_dir : Path
        The model folder the design was made for (its plant.toml and design.toml).
    Ap, Bp, Cp : ndarray, shapes (n_p, n_p), (n_p,), (n_p,)
        The nominal plant (eq. 33).
    Kx : ndarray, shape (n,)
        The baseline gain, u_bl = K_x . x (eq. 7); ``Kx_source`` says how it was made.
    Krc : ndarray, shape (n,)
        The robust gain, u_rc = K_rc . e (eq. 11); ``Krc_source``: "paper" or "synthesized".
    P : ndarray, shape (n, n)
        The adaptive law's matrix (eq. 10); ``P_source`` and ``q_P`` say how it was made.
    regressor : tuple of tuple
        Theta(x): monomials (state, power) (eq. 32) or Gaussian RBFs (state, centre, width);
        ``regressor_source`` names the basis.
    h_max : tuple of float
        The largest stable communication step [s] of each mode 0-4; ``h_max_source`` says how.
    delay_margin : tuple of float
        The delay margin [s] at the plant input of each mode 0-4 (inf: no crossover).
    l1_omega : float
        Mode 4's filter bandwidth [rad/s].
    l1_As : ndarray, shape (n, n)
        Mode 4's predictor matrix (A_m by default).
    rta_P_s : ndarray, shape (n, n)
        Run-time assurance: P_s of V(x) = (x - x*(r))^T P_s (x - x*(r)), the baseline loop's
        common Lyapunov matrix over the Lambda range (:mod:`racfmu.runtime.assurance`).
    rta_c_max : float
        The largest level of V inside the envelope.
    rta_V_trip, rta_V_back : float
        The monitor's levels: to the baseline above V_trip, back below V_back (fractions of
        c_max).
    """

    model_dir: Path
    Ap: np.ndarray
    Bp: np.ndarray
    Cp: np.ndarray
    Kx: np.ndarray
    Kx_source: str
    Krc: np.ndarray
    Krc_source: str
    P: np.ndarray
    P_source: str
    q_P: float
    regressor: tuple[tuple[Any, ...], ...]
    regressor_source: str
    h_max: tuple[float, ...]
    h_max_source: str
    delay_margin: tuple[float, ...]
    l1_omega: float
    l1_As: np.ndarray
    rta_P_s: np.ndarray
    rta_c_max: float
    rta_V_trip: float
    rta_V_back: float

    @classmethod
    def from_json(cls, obj: Any, where: str = "design", model_on_disk: bool = True
                  ) -> FmuDesign:
        """Check the JSON form of an ``fmu`` block and make it a :class:`FmuDesign`.

        Parameters
        ----------
        obj : dict
            The block, as :meth:`to_json` writes it.
        where : str
            What the block is read from, for the messages (``<file>: fmu``).
        model_on_disk : bool
            Also check that ``model_dir`` is a model folder (true where a build reads it;
            false inside an FMU, which carries its own copy of the model).

        Raises
        ------
        RacfmuError
            A key missing, a word that is not a string, a value the controller would refuse
            (shape, non-finite, A_m not Hurwitz, P not symmetric positive definite, l1_As not
            Hurwitz), or step limits and delay margins that are not one positive number per
            mode: the message names the key, what was expected and what was given.
        """
        if not isinstance(obj, dict):
            raise RacfmuError(f"{where}: expected the fmu block of 'racfmu design --json' "
                              f"(an object), got {type(obj).__name__}")
        missing = [k for k in KEYS if k not in obj]
        if missing:
            raise RacfmuError(f"{where}: expected keys {', '.join(missing)}, got none (made by "
                              "an older racfmu? run racfmu design again)")
        for k in (*_SOURCES, "model_dir"):
            if not isinstance(obj[k], str):
                raise RacfmuError(f"{where}.{k}: expected a string, got {obj[k]!r}")
        if model_on_disk and not (Path(obj["model_dir"]) / "plant.toml").is_file():
            raise RacfmuError(f"{where}.model_dir: expected a model folder with plant.toml, "
                              f"got {obj['model_dir']}")
        reg = obj["regressor"]
        if not (isinstance(reg, list) and all(isinstance(b, list) for b in reg)):
            raise RacfmuError(f"{where}.regressor: expected a list of [state, power] monomials "
                              f"(eq. 32) or [state, centre, width] RBFs, got {reg!r}")
        try:
            cfg = core.make_controller(Ap=obj["Ap"], Bp=obj["Bp"], Cp=obj["Cp"], Kx=obj["Kx"],
                                 Krc=obj["Krc"], P=obj["P"], q_P=obj["q_P"], rho_lambda=1.0,
                                 rho_theta=1.0, regressor=tuple(tuple(b) for b in reg),
                                 l1_omega=obj["l1_omega"], l1_As=obj["l1_As"])
        except (RacfmuError, TypeError, ValueError) as exc:
            raise RacfmuError(f"{where}.{exc}") from None
        h = obj["h_max"]
        if not (isinstance(h, list) and len(h) == N_MODES and all(
                is_number(x) and x > 0 and math.isfinite(x) for x in h)):
            raise RacfmuError(f"{where}.h_max: expected {N_MODES} positive step limits in s "
                              f"(modes 0 to {N_MODES - 1}), got {h!r}")
        d = obj["delay_margin"]
        if not (isinstance(d, list) and len(d) == N_MODES and all(
                is_number(x) and x > 0 for x in d)):
            raise RacfmuError(f"{where}.delay_margin: expected {N_MODES} positive delays in s "
                              f"(modes 0 to {N_MODES - 1}, inf: none), got {d!r}")
        try:
            assurance.make_rta(cfg, rta=False, P_s=obj["rta_P_s"], V_trip=obj["rta_V_trip"],
                               V_back=obj["rta_V_back"], e_max=math.inf, dwell=0.0, fade=0.0,
                               latch=False)
        except (RacfmuError, TypeError, ValueError) as exc:
            raise RacfmuError(f"{where}.{exc}") from None
        c_max = obj["rta_c_max"]
        if not (is_number(c_max) and math.isfinite(c_max) and c_max >= obj["rta_V_trip"]):
            raise RacfmuError(f"{where}.rta_c_max: expected a finite level >= rta_V_trip = "
                              f"{obj['rta_V_trip']!r}, got {c_max!r}")
        return cls(
            model_dir=Path(obj["model_dir"]), Ap=_frozen(obj["Ap"]), Bp=_frozen(obj["Bp"]),
            Cp=_frozen(obj["Cp"]), Kx=_frozen(obj["Kx"]), Kx_source=obj["Kx_source"],
            Krc=_frozen(obj["Krc"]), Krc_source=obj["Krc_source"], P=_frozen(obj["P"]),
            P_source=obj["P_source"], q_P=float(obj["q_P"]), regressor=cfg.regressor,
            regressor_source=obj["regressor_source"], h_max=tuple(float(x) for x in h),
            h_max_source=obj["h_max_source"], delay_margin=tuple(float(x) for x in d),
            l1_omega=float(obj["l1_omega"]), l1_As=_frozen(obj["l1_As"]),
            rta_P_s=_frozen(obj["rta_P_s"]), rta_c_max=float(c_max),
            rta_V_trip=float(obj["rta_V_trip"]), rta_V_back=float(obj["rta_V_back"]),
        )

    def to_json(self) -> dict[str, Any]:
        """The JSON form (nested lists and numbers), the keys of :data:`KEYS` in order."""
        return {
            "model_dir": str(self.model_dir), "Ap": self.Ap.tolist(), "Bp": self.Bp.tolist(),
            "Cp": self.Cp.tolist(), "Kx": self.Kx.tolist(), "Kx_source": self.Kx_source,
            "Krc": self.Krc.tolist(), "Krc_source": self.Krc_source, "P": self.P.tolist(),
            "P_source": self.P_source, "q_P": self.q_P,
            "regressor": [list(b) for b in self.regressor],
            "regressor_source": self.regressor_source, "h_max": list(self.h_max),
            "h_max_source": self.h_max_source, "delay_margin": list(self.delay_margin),
            "l1_omega": self.l1_omega, "l1_As": self.l1_As.tolist(),
            "rta_P_s": self.rta_P_s.tolist(), "rta_c_max": self.rta_c_max,
            "rta_V_trip": self.rta_V_trip, "rta_V_back": self.rta_V_back,
        }
