"""A campaign's results folder: one campaign at a time, rows appended, resume validated.

The folder ``DIR`` holds:

- ``.lock``: an OS lock (``flock``) held by the campaign that runs there, with its pid. A
  second campaign, or a ``--resume``, in the same folder is refused at once naming that pid;
  the lock goes with the process, so a killed campaign leaves no stale lock.
- ``campaign.json``: what the results are of (:func:`identity`): the spec's digest, the
  master, the SSP's content digest (which covers the FMUs) and the C loop's SHA-256, the FMUs'
  GUIDs.
  A resume with any of them changed is refused, naming what changed.
- ``cases.jsonl``: one JSON row per finished case, only ever appended (and synced). The one
  thing a crash can leave is a last line without its newline; a resume, holding the lock,
  cuts it off and runs that case again. Any other damage is refused with the line number.
- ``results.parquet`` and ``series.npz``: made from cases.jsonl, each written to a temporary
  file and renamed over the old one, so a reader never sees half a table.
"""

from __future__ import annotations

import base64
import fcntl
import hashlib
import json
import math
import os
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from racfmu.campaign.spec import (
    CASE_EXTRAS,
    SERIES_DT,
    CampaignError,
    CampaignSpec,
    CaseTable,
    parameter_names,
)
from racfmu.files import writable_folder
from racfmu.study.metrics import METRIC_NAMES

STATUSES = ("ok", "diverged", "failed")
#: The fields of a row that a case determines (a duplicate must agree on them).
TIMINGS = ("wall_time", "t_startup", "t_cosim", "t_metrics", "worker")
ROW_KEYS = ("case", "status", "error", "diverged_at", *TIMINGS, "params", "theta_series",
            "u_series")


def series_grid(spec: CampaignSpec) -> np.ndarray:
    """The coarse grid of the stored theta and u series (stop_time checked by read_spec)."""
    return np.arange(0.0, spec.stop_time + 1e-9, SERIES_DT)


def pack(x: np.ndarray) -> str:
    """A float series as base64 float32 (the JSONL stays small: 1.3 KB for 241 points)."""
    return base64.b64encode(np.asarray(x, np.float32).tobytes()).decode()


def unpack(text: str) -> np.ndarray:
    """The series that :func:`pack` wrote."""
    return np.frombuffer(base64.b64decode(text, validate=True), np.float32)


class FolderLock:
    """The campaign's hold on its results folder (a context manager).

    Creates the folder if need be (and :attr:`created` says so, for the caller that removes
    a folder it made for a campaign that never started); takes ``flock`` on ``DIR/.lock``
    without waiting.

    Raises
    ------
    CampaignError
        The path is a file or lies under one, cannot be created, or another campaign holds
        the lock (its pid named).
    """

    def __init__(self, out: Path) -> None:
        self.out = out
        self.created = False
        self.fd: int | None = None

    def __enter__(self) -> FolderLock:
        out = self.out
        self.created = writable_folder(out)
        try:
            self.fd = os.open(out / ".lock", os.O_RDWR | os.O_CREAT, 0o644)
        except OSError as exc:
            raise CampaignError(f"--out {out}: cannot use the folder ({exc.strerror})") from None
        try:
            fcntl.flock(self.fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            pid = os.pread(self.fd, 32, 0).decode(errors="replace").strip() or "?"
            os.close(self.fd)
            self.fd = None
            raise CampaignError(f"--out {out}: a campaign is running there (pid {pid}): wait "
                                "for it to end, or use another --out") from None
        os.ftruncate(self.fd, 0)
        os.pwrite(self.fd, f"{os.getpid()}\n".encode(), 0)
        return self

    def __exit__(self, *exc: object) -> None:
        if self.fd is not None:  # (the file stays: unlinking it would let two lock twice)
            os.close(self.fd)
            self.fd = None


def sha256_file(path: Path) -> str:
    """SHA-256 of a file's bytes."""
    h = hashlib.sha256()
    with path.open("rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def identity(spec: CampaignSpec, ssp: Path, loop: Path | None, guids: dict[str, str]
             ) -> dict[str, Any]:
    """What a campaign's results are of: spec digest, master, the SSP's content (every
    member's CRC, inside the FMUs too: a rebuild with other timestamps is the same SSP), the
    loop's bytes, the FMUs' GUIDs.
    """
    from racfmu.ssp import SSPArchive

    return {"digest": spec.digest, "master": "C loop" if loop is not None else "Python",
            "ssp_content": SSPArchive(ssp).content_digest(),
            "loop_sha256": None if loop is None else sha256_file(loop), "guids": guids}


#: What a resume compares, and how a change is said.
_IDENTITY = (("digest", "the campaign spec"), ("master", "the master (--engine)"),
             ("guids", "the FMUs' GUIDs"), ("ssp_content", "the SSP's content (its FMUs or "
                                             "parameter sets)"),
             ("loop_sha256", "the C loop (racloop.so)"))


def check_identity(out: Path, new: dict[str, Any]) -> None:
    """Refuse results in ``out`` made of anything else than ``new`` (one line naming it)."""
    path = out / "campaign.json"
    try:
        old = json.loads(path.read_text())
        if not isinstance(old, dict):
            raise ValueError("not an object")
    except (OSError, UnicodeDecodeError, ValueError) as exc:
        raise CampaignError(f"{path}: unreadable ({exc}): expected the campaign.json of a "
                            "racfmu campaign") from None
    for key, what in _IDENTITY:
        if old.get(key) != new[key]:
            was, now = old.get(key), new[key]
            if key in ("digest", "ssp_content", "loop_sha256") and isinstance(was, str):
                was = was[:12]
                now = now[:12] if isinstance(now, str) else now
            raise CampaignError(f"{out}: holds results of another campaign: {what} changed "
                                f"({was} there, {now} now): use another --out")


def _row_error(row: Any, spec: CampaignSpec, cases: CaseTable, n_grid: int) -> str | None:
    """What is wrong with a row of cases.jsonl, or None."""
    if not isinstance(row, dict):
        return f"expected a JSON object, got {type(row).__name__}"
    missing = [k for k in ROW_KEYS if k not in row]
    if missing:
        return f"expected the key {missing[0]!r}, got none"
    k = row["case"]
    if isinstance(k, bool) or not isinstance(k, int) or not 0 <= k < spec.samples:
        return f"case: expected an integer in [0, {spec.samples - 1}], got {k!r}"
    if row["status"] not in STATUSES:
        return f"status: expected one of {', '.join(STATUSES)}, got {row['status']!r}"
    if row["params"] != cases[k]:
        return (f"params: expected case {k}'s parameters of this spec {cases[k]}, got "
                f"{row['params']!r}")
    for m in METRIC_NAMES:
        v = row.get(m, math.nan)
        if row["status"] == "ok" and not (isinstance(v, (int, float))
                                          and not isinstance(v, bool)):
            return f"{m}: expected a number, got {v!r}"
    for m in CASE_EXTRAS:
        v = row.get(m)
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            return f"{m}: expected a number (nan: not measured), got {v!r}"
    if not isinstance(row["error"], str):
        return f"error: expected a string, got {row['error']!r}"
    for key in ("diverged_at", *TIMINGS):
        v = row[key]
        if key == "worker" and not isinstance(v, str):
            return f"worker: expected a string, got {v!r}"
        if key != "worker" and (isinstance(v, bool) or not isinstance(v, (int, float))):
            return f"{key}: expected a number, got {v!r}"
    for s in ("theta_series", "u_series"):
        try:
            n = len(unpack(row[s])) if isinstance(row[s], str) else -1
        except ValueError:
            n = -1
        if n != n_grid:
            return f"{s}: expected {n_grid} points (base64 float32), got " + (
                f"{n}" if n >= 0 else "something else")
    return None


def _fingerprint(row: dict[str, Any]) -> bytes:
    """What two rows of one case must agree on (everything but the timings), as 16 bytes."""
    text = json.dumps({k: v for k, v in row.items() if k not in TIMINGS}, sort_keys=True)
    return hashlib.blake2b(text.encode(), digest_size=FINGERPRINT_BYTES).digest()


FINGERPRINT_BYTES = 16
#: Cases per row group of results.parquet (and per block of series.npz) when the tables are
#: written: what the driver holds of the rows at a time, whatever the number of cases.
CHUNK_CASES = 2048


def new_index(spec: CampaignSpec) -> np.ndarray:
    """Where each case's row starts in cases.jsonl (-1: not there), one int64 per sample."""
    return np.full(spec.samples, -1, np.int64)


def read_rows(out: Path, spec: CampaignSpec, cases: CaseTable, *, repair: bool = False,
              index: np.ndarray | None = None) -> Iterator[dict[str, Any]]:
    """The rows of ``out/cases.jsonl``, validated, the first of each case (in file order).

    ``repair`` (only under the folder's lock): cut off a last line without its newline (a
    kill while it was written). ``index`` (from :func:`new_index`) gets the byte offset of
    each case's row.

    What is held while reading is one fingerprint of 16 bytes per sample (to compare a
    duplicate with the first row of its case), not the rows.

    Raises
    ------
    CampaignError
        A line that is not UTF-8 or not JSON (other than that cut last line), a row that
        does not fit the spec (case out of range, parameters not the case's, a status, a
        metric or a series of the wrong kind or length), a duplicate that disagrees with the
        first row of its case: naming the line.
    """
    path = out / "cases.jsonl"
    if not path.is_file():
        return
    n_grid = len(series_grid(spec))
    seen = np.zeros(spec.samples, bool)
    prints = np.zeros((spec.samples, FINGERPRINT_BYTES), np.uint8)
    with path.open("rb") as f:
        lineno, pos = 0, 0
        for raw in f:
            lineno += 1
            start, pos = pos, pos + len(raw)
            if not raw.endswith(b"\n"):  # the last line, cut by a kill: its case runs again
                if repair:
                    os.truncate(path, start)
                return
            where = f"{path} line {lineno}"
            try:
                row = json.loads(raw.decode("utf-8"))
            except UnicodeDecodeError:
                raise CampaignError(f"{where}: not UTF-8 text: the file is damaged (move it "
                                    "away to start the campaign again)") from None
            except json.JSONDecodeError as exc:
                raise CampaignError(f"{where}: not JSON ({exc.msg}): the file is damaged "
                                    "(move it away to start the campaign again)") from None
            problem = _row_error(row, spec, cases, n_grid)
            if problem is not None:
                raise CampaignError(f"{where}: {problem}")
            k = row["case"]
            fp = np.frombuffer(_fingerprint(row), np.uint8)
            if seen[k]:
                if not np.array_equal(prints[k], fp):
                    raise CampaignError(f"{where}: case {k} again, with other results than "
                                        "its first row: the file mixes two campaigns")
                continue
            seen[k] = True
            prints[k] = fp
            if index is not None:
                index[k] = start
            yield row


def append_rows(f: Any, rows: list[dict[str, Any]]) -> list[int]:
    """Append rows to cases.jsonl (open for binary append) and sync them to the disk (one
    fsync for the rows of a block: each is durable before the caller counts it as done).

    Returns the byte offset where each row starts (for the index of :func:`write_results`).
    """
    start = f.seek(0, os.SEEK_END)
    starts = []
    for row in rows:
        line = (json.dumps(row) + "\n").encode()
        f.write(line)
        starts.append(int(start))
        start += len(line)
    f.flush()
    os.fsync(f.fileno())
    return starts


def _replace(dest: Path, write: Any) -> None:
    tmp = dest.with_name(f".{dest.name}.{os.getpid()}.tmp")
    try:
        write(tmp)
        os.replace(tmp, dest)
    finally:
        tmp.unlink(missing_ok=True)


def _chunks(out: Path, index: np.ndarray) -> Iterator[tuple[np.ndarray, list[dict[str, Any]]]]:
    """The rows of cases.jsonl in case order, :data:`CHUNK_CASES` at a time (read at the
    offsets of ``index``; the rows were validated when the index was made).
    """
    order = np.flatnonzero(index >= 0)
    with (out / "cases.jsonl").open("rb") as f:
        for i in range(0, len(order), CHUNK_CASES):
            ks = order[i:i + CHUNK_CASES]
            rows = []
            for k in ks:
                f.seek(int(index[k]))
                rows.append(json.loads(f.readline()))
            yield ks, rows


class _NpyMember:
    """One ``.npy`` member of a zip (``numpy.load`` reads it), written block by block: the
    shape is known up front, the data come in rows.
    """

    def __init__(self, zf: Any, name: str, dtype: np.dtype, shape: tuple[int, ...]) -> None:
        self.f = zf.open(name + ".npy", "w", force_zip64=True)
        self.dtype = np.dtype(dtype)
        np.lib.format.write_array_header_2_0(self.f, {
            "descr": np.lib.format.dtype_to_descr(self.dtype), "fortran_order": False,
            "shape": shape})

    def write(self, block: np.ndarray) -> None:
        self.f.write(np.ascontiguousarray(block, self.dtype).tobytes())

    def close(self) -> None:
        self.f.close()


def write_results(spec: CampaignSpec, out: Path, cases: CaseTable,
                  index: np.ndarray | None = None) -> Path:
    """``out/results.parquet`` (one row per case, in case order) and ``out/series.npz`` from
    ``out/cases.jsonl``, each replaced whole (a reader never sees a half-written table).

    ``index`` (kept by the runner as it appends rows; made by reading the file if None)
    says where each case's row is. The rows are read and written :data:`CHUNK_CASES` at a
    time, so what this holds does not grow with the number of cases: row groups of the
    Parquet file, and blocks of the series streamed into the ``.npy`` members of the zip
    (the ``u`` block spooled to a temporary file meanwhile, as a zip is written one member
    at a time).
    """
    import tempfile
    import zipfile

    import pyarrow as pa
    import pyarrow.parquet as pq

    if index is None:
        index = new_index(spec)
        for _ in read_rows(out, spec, cases, index=index):
            pass
    order = np.flatnonzero(index >= 0)
    names = parameter_names(spec)
    grid = series_grid(spec)
    shape = (len(order), len(grid))

    def columns(ks: np.ndarray, rows: list[dict[str, Any]]) -> dict[str, Any]:
        cols: dict[str, Any] = {"case": pa.array(ks, pa.int64()),
                                "status": [r["status"] for r in rows],
                                "error": pa.array([r["error"] for r in rows], pa.string()),
                                "diverged_at": pa.array([r["diverged_at"] for r in rows],
                                                        pa.float64())}
        for name in names:
            cols[name] = [r["params"].get(name) for r in rows]
        for m in (*METRIC_NAMES, *CASE_EXTRAS):
            cols[m] = pa.array([r.get(m, math.nan) for r in rows], pa.float64())
        for key in TIMINGS:
            cols[key] = pa.array([r[key] for r in rows],
                                 pa.string() if key == "worker" else pa.float64())
        return cols

    def both(parquet_tmp: Path, npz_tmp: Path) -> None:
        writer = None
        try:
            with zipfile.ZipFile(npz_tmp, "w", zipfile.ZIP_DEFLATED) as zf, \
                    tempfile.TemporaryFile(dir=out) as spool:
                zf.writestr("time.npy", _npy_bytes(grid))
                zf.writestr("case.npy", _npy_bytes(order.astype(np.int64)))
                theta = _NpyMember(zf, "theta", np.dtype(np.float32), shape)
                for ks, rows in _chunks(out, index):
                    table = pa.table(columns(ks, rows))
                    if writer is None:
                        writer = pq.ParquetWriter(parquet_tmp, table.schema)
                    writer.write_table(table.cast(writer.schema))
                    theta.write(np.array([unpack(r["theta_series"]) for r in rows]))
                    spool.write(np.array([unpack(r["u_series"]) for r in rows],
                                         np.float32).tobytes())
                theta.close()
                if writer is None:  # (no case yet: an empty table of the same columns)
                    pq.write_table(pa.table(columns(order, [])), parquet_tmp)
                u = _NpyMember(zf, "u", np.dtype(np.float32), shape)
                spool.seek(0)
                for block in iter(lambda: spool.read(1 << 20), b""):
                    u.write(np.frombuffer(block, np.float32))
                u.close()
        finally:
            if writer is not None:
                writer.close()

    dest = out / "results.parquet"  # (series.npz renamed into place first, then the table)
    _replace(dest, lambda ptmp: _replace(out / "series.npz", lambda ntmp: both(ptmp, ntmp)))
    return dest


def _npy_bytes(x: np.ndarray) -> bytes:
    """An array as the bytes of a ``.npy`` file."""
    import io

    buf = io.BytesIO()
    np.lib.format.write_array(buf, x, allow_pickle=False)
    return buf.getvalue()


def load_results(out: Path) -> dict[str, np.ndarray]:
    """``out/results.parquet`` as columns (numpy arrays)."""
    import pyarrow.parquet as pq

    table = pq.read_table(out / "results.parquet")
    return {name: table.column(name).to_numpy(zero_copy_only=False) for name in table.column_names}
