"""The design as one type: :class:`Design`, what ``racfmu design`` produces, and its JSON edge.

A :class:`Design` flows from :func:`racfmu.design.run_design` through the build (its
:attr:`Design.fmu`, a :class:`racfmu.runtime.fmu_design.FmuDesign`) into the FMU
documentation and the reports. JSON appears only where a design is written to or read from
a file (``racfmu design --json``, ``racfmu build --design``, ``racfmu margins --design``):
:meth:`Design.to_json` writes the document, :meth:`Design.from_json` and :meth:`Design.read`
check it key by key before anything trusts it.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from racfmu.design.certificate import GainCertificate
from racfmu.design.hinf import Synthesis, Theorem1Result
from racfmu.errors import RacfmuError
from racfmu.runtime.common import is_number
from racfmu.runtime.fmu_design import FmuDesign

#: What a design document says it is: its ``kind`` and the ``version`` of its layout (the
#: layout changes: the version goes up, and an older file is refused with what to do).
KIND, VERSION = "racfmu design", 1

#: The note of an older or foreign file: what the user does about it.
_AGAIN = "made by an older racfmu? run racfmu design --json again"


class _Reader:
    """Typed access to a JSON document, each failure naming the key path, what was expected
    and what was found.
    """

    def __init__(self, doc: Any, where: str) -> None:
        self.doc, self.where = doc, where

    def get(self, path: str, check: Callable[[Any], bool], expected: str) -> Any:
        """The value at the dotted ``path``, when ``check`` accepts it."""
        node = self.doc
        for i, key in enumerate(path.split(".")):
            if not isinstance(node, dict) or key not in node:
                at = ".".join(path.split(".")[:i + 1])
                raise RacfmuError(f"{self.where}: {at}: expected {expected}, got no such key "
                                  f"({_AGAIN})")
            node = node[key]
        if not check(node):
            raise RacfmuError(f"{self.where}: {path}: expected {expected}, got {_short(node)}")
        return node

    def number(self, path: str, optional: bool = False) -> float | None:
        """A number (``None`` allowed when ``optional``)."""
        ok = (lambda v: v is None or is_number(v)) if optional else is_number
        v = self.get(path, ok, "a number" + (" or null" if optional else ""))
        return None if v is None else float(v)

    def array(self, path: str, ndim: int) -> np.ndarray:
        """A finite vector (``ndim`` 1) or matrix (``ndim`` 2) of numbers."""
        def ok(v: Any) -> bool:
            try:
                a = np.array(v, dtype=float)
            except (TypeError, ValueError):
                return False
            return a.ndim == ndim and a.size > 0 and bool(np.all(np.isfinite(a)))
        what = "a vector of finite numbers" if ndim == 1 else "a matrix of finite numbers"
        return np.array(self.get(path, ok, what), dtype=float)

    def text(self, path: str) -> str:
        """A string."""
        return self.get(path, lambda v: isinstance(v, str), "a string")

    def table(self, path: str) -> dict[str, Any]:
        """An object (kept as the JSON it is: solver records, bounds)."""
        return self.get(path, lambda v: isinstance(v, dict), "an object")

    def certificate(self, path: str) -> GainCertificate:
        """A :class:`GainCertificate` written by :func:`_certificate_json`."""
        return GainCertificate(
            hinf_norm=self.number(f"{path}.hinf_norm"),  # type: ignore[arg-type]
            hinf_norm_sweep=self.number(f"{path}.hinf_norm_sweep"),  # type: ignore[arg-type]
            worst_Lambda=self.number(f"{path}.worst_Lambda"),  # type: ignore[arg-type]
            omega_peak=self.number(f"{path}.omega_peak"),  # type: ignore[arg-type]
            stable=self.get(f"{path}.stable", lambda v: isinstance(v, bool), "true or false"),
            fastest_pole=self.number(f"{path}.fastest_pole"),  # type: ignore[arg-type]
            eigenvalues=self.table(f"{path}.closed_loop_eigenvalues"),
        )


def _short(v: Any) -> str:
    """``v`` in at most 60 characters."""
    text = repr(v)
    return text if len(text) <= 60 else text[:57] + "..."


def _certificate_json(c: GainCertificate) -> dict[str, Any]:
    """The JSON form of a gain certificate (eq. 15 measured)."""
    return {
        "hinf_norm": c.hinf_norm, "hinf_norm_sweep": c.hinf_norm_sweep,
        "worst_Lambda": c.worst_Lambda, "omega_peak": c.omega_peak,
        "stable": c.stable, "fastest_pole": c.fastest_pole,
        "closed_loop_eigenvalues": c.eigenvalues,
    }


@dataclass(frozen=True, eq=False)
class Design:
    """Everything the offline design produces (:func:`racfmu.design.run_design`).

    Attributes
    ----------
    model : str
        The plant's name.
    Kx, Kx_source : ndarray, str
        The baseline gain (eq. 7) and how it was made.
    Am : ndarray
        The reference model A_m = A + B K_x^T (eq. 5).
    P, P_source : ndarray, str
        The adaptive law's matrix (eq. 10) and how it was made.
    synthesis : Synthesis
        Our well-posed H-infinity synthesis of K_rc (eq. 11, 15, 20).
    certificate, paper_certificate : GainCertificate
        eq. 15 measured for our K_rc and the paper's.
    paper_Krc : ndarray
        The paper's K_rc.
    gamma_we, paper_gamma : float
        eq. 20's bound for our K_rc and the paper's.
    paper_eq19_gamma : dict
        eq. 19's gamma with the adaptive law's P at each end of the Lambda range (None: none).
    theorem1 : Theorem1Result
        Theorem 1 solved as printed (eq. 16/21).
    theorem1_certificate : dict
        eq. 16 with the adaptive law's P.
    ultimate : dict
        The ultimate bounds (eq. 25-31) of each gain and P, by name.
    Lambda_range : (float, float)
        The range of the input uncertainty the design covers.
    w_u, max_pole_radius : float
        The synthesis' control weight and pole disk.
    fmu : FmuDesign
        What the controller FMU is built from.
    timings : dict
        Seconds per part of the design.
    certified_P : ndarray or None
        The common P of eq. 20's LMI for the shipped K_rc over the Lambda range
        (adaptive_law.P = "krc_lmi" ships it): the P that certifies the shipped pair (eq. 25-31).
    l1 : dict
        The L1 adaptive controller's filter condition
        (:func:`racfmu.design.pipeline.l1_filter_condition`).
    rta : dict
        Run-time assurance: the baseline's envelope (P_s, c_max, each slab's level, the LMI's
        decay and margin) and its check by simulation
        (:func:`racfmu.design.pipeline.rta_envelope`).
    """

    model: str
    Kx: np.ndarray
    Kx_source: str
    Am: np.ndarray
    P: np.ndarray
    P_source: str
    synthesis: Synthesis
    certificate: GainCertificate
    paper_Krc: np.ndarray
    paper_certificate: GainCertificate
    gamma_we: float
    paper_gamma: float
    paper_eq19_gamma: dict[str, float | None]
    theorem1: Theorem1Result
    theorem1_certificate: dict[str, Any]
    ultimate: dict[str, Any]
    Lambda_range: tuple[float, float]
    w_u: float
    max_pole_radius: float
    fmu: FmuDesign
    timings: dict[str, float] = field(default_factory=dict)
    certified_P: np.ndarray | None = None
    l1: dict[str, Any] = field(default_factory=dict)
    rta: dict[str, Any] = field(default_factory=dict)

    @property
    def am_eigenvalues(self) -> list[tuple[float, float]]:
        """eig(A_m) (eq. 5) as (real, imaginary) pairs, sorted by real then imaginary part."""
        ev = np.linalg.eigvals(self.Am)
        ev = ev[np.lexsort((ev.imag, ev.real))]
        return [(float(z.real), float(z.imag)) for z in ev]

    @property
    def theorem1_degenerate(self) -> bool:
        """Theorem 1 as printed returned K_rc = 0 and no gamma (docs/design.md section 6)."""
        return bool(np.linalg.norm(self.theorem1.Krc) < 1e-4 and self.theorem1.gamma is None)

    @property
    def shipped_pair_certified(self) -> bool:
        """The shipped K_rc with the shipped P satisfies eq. 25-31."""
        return bool(self.ultimate["fmu"]["valid"])

    def to_json(self) -> dict[str, Any]:
        """The design document (``racfmu design --json``): nested lists and numbers."""
        t1 = self.theorem1
        return {
            "kind": KIND, "version": VERSION,
            "model": self.model,
            "Kx": self.Kx.tolist(),
            "Kx_source": self.Kx_source,
            "Am": self.Am.tolist(),
            "Am_eigenvalues": [list(z) for z in self.am_eigenvalues],
            "P": self.P.tolist(),
            "P_source": self.P_source,
            "Krc": self.synthesis.Krc.tolist(),
            "gamma": self.gamma_we,
            "hinf_norm": self.certificate.hinf_norm,
            "Lambda_range": list(self.Lambda_range),
            "certificate": _certificate_json(self.certificate),
            "synthesis": {
                "gamma_wz": self.synthesis.gamma,
                "w_u": self.w_u,
                "max_pole_radius": self.max_pole_radius,
                "P": self.synthesis.P.tolist(),
                "solver": self.synthesis.info,
            },
            "paper": {
                "Krc": self.paper_Krc.tolist(),
                "gamma": self.paper_gamma,
                "hinf_norm": self.paper_certificate.hinf_norm,
                "certificate": _certificate_json(self.paper_certificate),
                "eq19_gamma_with_adaptive_law_P": self.paper_eq19_gamma,
                "theorem1_certificate": self.theorem1_certificate,
                "theorem1_as_printed": {
                    "Krc": t1.Krc.tolist(),
                    "Krc_norm": float(np.linalg.norm(t1.Krc)),
                    "nu": t1.nu,
                    "gamma_inv_sq": t1.gamma_inv_sq,
                    "gamma": t1.gamma,
                    "P": t1.P.tolist(),
                    "degenerate": self.theorem1_degenerate,
                    "solver": t1.info,
                },
            },
            "ultimate_bound": self.ultimate,
            "certified": {
                "P": None if self.certified_P is None else self.certified_P.tolist(),
                "source": "the common P of eq. 20's LMI for the shipped K_rc over the Lambda "
                          "range (adaptive_law.P = 'krc_lmi')",
                "ultimate_bound": self.ultimate.get("fmu_Krc_with_its_lmi_P"),
                "shipped_pair_certified": self.shipped_pair_certified,
            },
            "l1": self.l1,
            "rta": self.rta,
            "fmu": self.fmu.to_json(),
            "timings": self.timings,
        }

    @classmethod
    def from_json(cls, doc: Any, where: str = "design", model_on_disk: bool = True) -> Design:
        """Check a design document (:meth:`to_json`) key by key and make it a :class:`Design`.

        Parameters
        ----------
        doc : dict
            The document.
        where : str
            What it is read from, for the messages.
        model_on_disk : bool
            Also check that ``fmu.model_dir`` is a model folder (:meth:`FmuDesign.from_json`).

        Raises
        ------
        RacfmuError
            Not a design document of this layout (``kind``, ``version``), a key missing or of
            the wrong type, or an ``fmu`` block the controller would refuse: the message names
            the key, what was expected and what was found.
        """
        if not isinstance(doc, dict) or doc.get("kind") != KIND:
            got = doc.get("kind") if isinstance(doc, dict) else type(doc).__name__
            raise RacfmuError(f"{where}: expected the output of 'racfmu design --json' (kind "
                              f"{KIND!r}), got {'no kind' if got is None else repr(got)} "
                              f"({_AGAIN})")
        if doc.get("version") != VERSION:
            raise RacfmuError(f"{where}: version: expected {VERSION}, got "
                              f"{doc.get('version')!r} ({_AGAIN})")
        r = _Reader(doc, where)
        lam = r.get("Lambda_range", lambda v: isinstance(v, list) and len(v) == 2 and all(
            is_number(x) and math.isfinite(x) for x in v), "[Lambda_min, Lambda_max]")
        cert_P = r.get("certified.P", lambda v: v is None or isinstance(v, list),
                       "a matrix or null")
        eq19 = r.table("paper.eq19_gamma_with_adaptive_law_P")
        if not all(v is None or is_number(v) for v in eq19.values()):
            raise RacfmuError(f"{where}: paper.eq19_gamma_with_adaptive_law_P: expected "
                              f"numbers or null, got {_short(eq19)}")
        ultimate = r.table("ultimate_bound")
        r.get("ultimate_bound.fmu.valid", lambda v: isinstance(v, bool), "true or false")
        r.get("rta.check.holds", lambda v: isinstance(v, bool), "true or false")
        timings = r.table("timings")
        if not all(is_number(v) for v in timings.values()):
            raise RacfmuError(f"{where}: timings: expected seconds, got {_short(timings)}")
        fmu = FmuDesign.from_json(r.table("fmu"), f"{where}: fmu", model_on_disk)
        return cls(
            model=r.text("model"), Kx=r.array("Kx", 1), Kx_source=r.text("Kx_source"),
            Am=r.array("Am", 2), P=r.array("P", 2), P_source=r.text("P_source"),
            synthesis=Synthesis(Krc=r.array("Krc", 1),
                                gamma=r.number("synthesis.gamma_wz"),  # type: ignore[arg-type]
                                P=r.array("synthesis.P", 2), info=r.table("synthesis.solver")),
            certificate=r.certificate("certificate"), paper_Krc=r.array("paper.Krc", 1),
            paper_certificate=r.certificate("paper.certificate"),
            gamma_we=r.number("gamma"),  # type: ignore[arg-type]
            paper_gamma=r.number("paper.gamma"),  # type: ignore[arg-type]
            paper_eq19_gamma={k: None if v is None else float(v) for k, v in eq19.items()},
            theorem1=Theorem1Result(
                Krc=r.array("paper.theorem1_as_printed.Krc", 1),
                nu=r.number("paper.theorem1_as_printed.nu"),  # type: ignore[arg-type]
                gamma_inv_sq=r.number(  # type: ignore[arg-type]
                    "paper.theorem1_as_printed.gamma_inv_sq"),
                gamma=r.number("paper.theorem1_as_printed.gamma", optional=True),
                P=r.array("paper.theorem1_as_printed.P", 2),
                info=r.table("paper.theorem1_as_printed.solver")),
            theorem1_certificate=r.table("paper.theorem1_certificate"),
            ultimate=ultimate, Lambda_range=(float(lam[0]), float(lam[1])),
            w_u=r.number("synthesis.w_u"),  # type: ignore[arg-type]
            max_pole_radius=r.number("synthesis.max_pole_radius"),  # type: ignore[arg-type]
            fmu=fmu, timings={k: float(v) for k, v in timings.items()},
            certified_P=None if cert_P is None else r.array("certified.P", 2),
            l1=r.table("l1"), rta=r.table("rta"),
        )

    @classmethod
    def read(cls, path: Path) -> Design:
        """The design in the file ``path`` (``racfmu design --json > path``), checked.

        Raises
        ------
        RacfmuError
            The file cannot be read, is not JSON, or does not check (:meth:`from_json`).
        """
        try:
            doc = json.loads(Path(path).read_text())
        except OSError as exc:
            raise RacfmuError(f"{path}: cannot read ({exc.strerror})") from None
        except (json.JSONDecodeError, UnicodeDecodeError) as exc:
            raise RacfmuError(f"{path}: not JSON ({exc})") from None
        return cls.from_json(doc, str(path))
