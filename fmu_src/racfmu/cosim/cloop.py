"""The C co-simulation loop (``c/loop/loop.c``) for native FMUs, from Python.

:class:`CSession` runs ClosedLoop.ssp like :class:`racfmu.cosim.master.Session` (the same
Gauss-Seidel scheme, the same connections, parameters, columns and result) but with the
stepping loop in C (``racloop.so``, loaded with ctypes): the FMUs' own cost per step, about
1 us for the three native FMUs against the Python master's 12 us. The master for the native
engine of ``racfmu campaign``; any FMI 2.0 co-simulation FMU with a linux64 binary works.

``racfmu build`` compiles ``build/native/racloop.so``
(:func:`racfmu.export.build.compile_loop`).
"""

from __future__ import annotations

import ctypes
import shutil
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from racfmu.battery.host import extract_fmu
from racfmu.cosim.master import (
    COUPLINGS,
    Columns,
    CosimError,
    CosimResult,
    check_record,
    record_plan,
    run_grid,
    run_parameters,
)
from racfmu.files import C_SRC
from racfmu.runtime.core import MODE_NAMES
from racfmu.ssp import SSPArchive

#: The loop's source: ``loop.c`` and ``loop.h`` in ``c/loop/`` (:data:`racfmu.files.C_SRC`).
LOOP_SRC = C_SRC / "loop"
KINDS = {"Real": 0, "Integer": 1, "Boolean": 2}
#: The record's layouts (:meth:`CSession.run`).
LAYOUTS = ("rows", "columns")
#: racloop_run's flags (loop.h: RACLOOP_ROUND_TRIP, RACLOOP_JACOBI, RACLOOP_COLUMNS).
ROUND_TRIP, JACOBI, BY_COLUMN = 1, 2, 4


def _bind(lib: ctypes.CDLL) -> ctypes.CDLL:
    P, I, D, U = ctypes.c_void_p, ctypes.c_int, ctypes.c_double, ctypes.c_uint
    pp = ctypes.POINTER(ctypes.c_char_p)
    lib.racloop_open.argtypes = [I, pp, pp, pp, ctypes.c_char_p, ctypes.c_size_t]
    lib.racloop_open.restype = P
    lib.racloop_run.argtypes = [P, D, D, ctypes.c_long, I, ctypes.POINTER(I), I,
                                ctypes.POINTER(I), ctypes.POINTER(U), ctypes.POINTER(I),
                                ctypes.POINTER(D), I, ctypes.POINTER(I), ctypes.POINTER(U),
                                ctypes.POINTER(I), ctypes.POINTER(D), I, ctypes.POINTER(D),
                                ctypes.c_char_p,
                                ctypes.c_size_t]
    lib.racloop_run.restype = ctypes.c_long
    lib.racloop_warnings.argtypes = [P, ctypes.c_char_p, ctypes.c_size_t]
    lib.racloop_warnings.restype = ctypes.c_size_t
    lib.racloop_close.argtypes = [P]
    lib.racloop_close.restype = None
    return lib


class CSession:
    """ClosedLoop.ssp under the C loop: extracted and instantiated once, reset between runs
    (the API of :class:`racfmu.cosim.Session`).
    """

    def __init__(self, ssp: str | Path, library: str | Path) -> None:
        from fmpy import read_model_description

        self.arch = SSPArchive(ssp)
        ssd = self.arch.ssd
        self.order = list(ssd.components)  # the SSD's order: command, controller, plant
        for need in ("command", "controller", "plant"):
            if need not in ssd.components:
                raise CosimError(f"{self.arch.path}: component '{need}' missing from the SSD")
        self.work = Path(tempfile.mkdtemp(prefix="racfmu_cloop_"))
        self.handle = None
        try:
            self.lib = _bind(ctypes.CDLL(str(library)))
            self.vars: dict[str, dict[str, Any]] = {}
            dirs, models, guids = [], [], []
            for name in self.order:
                c = ssd.components[name]
                if c.implementation not in ("any", "CoSimulation"):
                    raise CosimError(f"{self.arch.path}: {name}: implementation "
                                     f"{c.implementation}: the C loop couples co-simulation "
                                     "FMUs only (the Python master, engine python, "
                                     "integrates a Model Exchange one)")
                fmu = self.work / Path(c.source).name
                fmu.write_bytes(self.arch.files[c.source])
                md = read_model_description(str(fmu), validate=False)
                d = extract_fmu(fmu, self.work / name, f"{name}: {fmu.name}")
                self.vars[name] = {v.name: v for v in md.modelVariables}
                dirs.append(str(d).encode())
                models.append(md.coSimulation.modelIdentifier.encode())
                guids.append(md.guid.encode())
            arr = ctypes.c_char_p * len(dirs)
            err = ctypes.create_string_buffer(2048)
            self.handle = self.lib.racloop_open(len(dirs), arr(*dirs), arr(*models),
                                                arr(*guids), err, len(err))
            if not self.handle:
                raise CosimError(f"{self.arch.path}: {err.value.decode(errors='replace')}")
        except BaseException:
            self.close()
            raise
        self._plan()

    def _plan(self) -> None:
        ssd, idx = self.arch.ssd, {n: i for i, n in enumerate(self.order)}
        # the stepping order of racfmu.cosim: command, controller, plant (the SSD lists them so)
        if self.order != ["command", "controller", "plant"]:
            raise CosimError(f"{self.arch.path}: expected the components command, controller, "
                             f"plant in this order, got {', '.join(self.order)}")
        # racfmu.cosim's evaluation order: the controller's inputs, then the plant's
        conns = sorted(ssd.connections, key=lambda c: c[2] != "controller")
        flat = []
        for se, sc, de, dc in conns:
            flat += [idx[se], self._vr(se, sc), idx[de], self._vr(de, dc)]
        self.conns = (ctypes.c_int * len(flat))(*flat)
        self.nc = len(conns)
        cmd_out, plant_out, ctrl_in, ctrl_rec, plant_in, ctrl_disc = record_plan(
            ssd, self.vars["controller"])
        recs = ([("command", x) for x in cmd_out] + [("plant", x) for x in plant_out]
                + [("controller", x) for x in ctrl_in] + [("controller", x) for x in ctrl_rec]
                + [("plant", x) for x in plant_in] + [("controller", x) for x in ctrl_disc])
        self.columns = ["time"] + [f"{c}.{x}" for c, x in recs]
        self.rfmu = (ctypes.c_int * len(recs))(*[idx[c] for c, _ in recs])
        self.rvr = (ctypes.c_uint * len(recs))(*[self._vr(c, x) for c, x in recs])
        self.rkind = (ctypes.c_int * len(recs))(*[KINDS[self.vars[c][x].type] for c, x in recs])

    def _vr(self, comp: str, name: str) -> int:
        v = self.vars[comp].get(name)
        if v is None:
            raise CosimError(f"{comp}: no variable '{name}' in the FMU")
        return v.valueReference

    def __enter__(self) -> CSession:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def run(self, *, scenario: str | None = None, mode: str | None = None,
            stop_time: float | None = None, step_size: float | None = None,
            overrides: dict[str, dict[str, Any]] | None = None,
            round_trip: bool = False, record: list[str] | None = None,
            coupling: str = "gauss-seidel", layout: str = "rows") -> CosimResult:
        """One co-simulation (the parameters of :func:`racfmu.cosim.run_ssp`).

        ``record``: the columns to record (``component.variable``; default all of
        :func:`racfmu.cosim.record_plan`): fewer columns, a faster run. ``coupling``:
        ``"gauss-seidel"`` (the connections in order: the controller's u at t_k reflects
        x(t_k)) or ``"jacobi"`` (every output read before any input is set, as libcosim
        and Ecos exchange: u at t_k reflects x(t_{k-1})). ``layout``: ``"rows"`` (the
        result's data a structured array, a row per point, as :class:`racfmu.cosim.Session`
        returns) or ``"columns"`` (a :class:`racfmu.cosim.master.Columns`, each signal
        contiguous: the campaign's metrics read whole signals).
        """
        if coupling not in COUPLINGS:
            raise CosimError(f"coupling: expected one of {', '.join(COUPLINGS)}, got "
                             f"{coupling!r}")
        if layout not in LAYOUTS:
            raise CosimError(f"layout: expected one of {', '.join(LAYOUTS)}, got {layout!r}")
        ssd = self.arch.ssd
        params = run_parameters(self.arch, scenario, mode, overrides, self.vars)
        h, N = run_grid(self.arch, stop_time, step_size)
        idx = {n: i for i, n in enumerate(self.order)}
        pf, pv, pk, pval = [], [], [], []
        for comp, values in params.items():
            for name, value in values.items():  # (checked and typed by run_parameters)
                v = self.vars[comp][name]
                pf.append(idx[comp])
                pv.append(v.valueReference)
                pk.append(KINDS[v.type])
                pval.append(float(value))
        n = len(pf)
        columns, rfmu, rvr, rkind = self.columns, self.rfmu, self.rvr, self.rkind
        if record is not None:
            unknown = [c for c in record if c not in self.columns]
            if unknown:
                raise CosimError(f"record: no column {unknown[0]!r}: expected some of "
                                 f"{', '.join(self.columns[1:])}")
            pick = [self.columns.index(c) - 1 for c in record]
            columns = ["time", *record]
            rfmu = (ctypes.c_int * len(pick))(*[self.rfmu[i] for i in pick])
            rvr = (ctypes.c_uint * len(pick))(*[self.rvr[i] for i in pick])
            rkind = (ctypes.c_int * len(pick))(*[self.rkind[i] for i in pick])
        check_record(N, len(columns))
        by_column = layout == "columns"
        out = np.empty((len(columns), N + 1) if by_column else (N + 1, len(columns)))
        div = ctypes.c_double(0.0)
        err = ctypes.create_string_buffer(2048)
        rows = self.lib.racloop_run(
            self.handle, ssd.start_time, h, N, self.nc, self.conns, n, (ctypes.c_int * n)(*pf),
            (ctypes.c_uint * n)(*pv), (ctypes.c_int * n)(*pk), (ctypes.c_double * n)(*pval),
            len(rvr), rfmu, rvr, rkind, out.ctypes.data_as(ctypes.POINTER(ctypes.c_double)),
            (ROUND_TRIP if round_trip else 0) | (JACOBI if coupling == "jacobi" else 0)
            | (BY_COLUMN if by_column else 0), ctypes.byref(div), err, len(err))
        if rows < 0:
            raise CosimError(err.value.decode(errors="replace"))
        data: np.ndarray | Columns
        if by_column:  # (the points written; each column keeps its N + 1 places)
            data = Columns(out.T[:rows], columns)
        else:  # the rows as records without a copy (every field a float64, a row per point)
            data = out[:rows].view(np.dtype([(c, "f8") for c in columns])).reshape(
                rows).view(np.recarray)
        mode_code = params["controller"].get("mode", 2)
        said = ctypes.create_string_buffer(4096)
        self.lib.racloop_warnings(self.handle, said, len(said))
        warnings = tuple(w for w in said.value.decode(errors="replace").split("\n") if w)
        return CosimResult(data=data, scenario=scenario, mode=MODE_NAMES.get(mode_code, "?"),
                           step_size=h, parameters=params,
                           diverged_at=div.value if rows <= N else None, warnings=warnings)

    def close(self) -> None:
        """Free the instances, unload the binaries, remove the extraction."""
        if self.handle:
            self.lib.racloop_close(self.handle)
            self.handle = None
        shutil.rmtree(self.work, ignore_errors=True)
