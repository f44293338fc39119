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
    for s in ("theta_series", "u_series"):
        try:
            n = len(unpack(row[s])) if isinstance(row[s], str) else -1
        except ValueError:
            n = -1
        if n != n_grid:
            return f"{s}: expected {n_grid} points (base64 float32), got " + (
                f"{n}" if n >= 0 else "something else")
    return None


def _fingerprint(row: dict[str, Any]) -> str:
    """What two rows of one case must agree on (everything but the timings)."""
    return json.dumps({k: v for k, v in row.items() if k not in TIMINGS}, sort_keys=True)


def read_rows(out: Path, spec: CampaignSpec, cases: CaseTable, *, repair: bool = False
              ) -> Iterator[dict[str, Any]]:
    """The rows of ``out/cases.jsonl``, validated, the first of each case (in file order).

    ``repair`` (only under the folder's lock): cut off a last line without its newline (a
    kill while it was written).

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
    seen: dict[int, str] = {}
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
            fp = _fingerprint(row)
            if k in seen:
                if seen[k] != fp:
                    raise CampaignError(f"{where}: case {k} again, with other results than "
                                        "its first row: the file mixes two campaigns")
                continue
            seen[k] = fp
            yield row


def append_row(f: Any, row: dict[str, Any]) -> None:
    """Append one row to the open cases.jsonl and sync it to the disk."""
    f.write(json.dumps(row) + "\n")
    f.flush()
    os.fsync(f.fileno())


def _replace(dest: Path, write: Any) -> None:
    tmp = dest.with_name(f".{dest.name}.{os.getpid()}.tmp")
    try:
        write(tmp)
        os.replace(tmp, dest)
    finally:
        tmp.unlink(missing_ok=True)


def write_results(spec: CampaignSpec, out: Path, cases: CaseTable) -> Path:
    """``out/results.parquet`` (one row per case, in case order) and ``out/series.npz`` from
    ``out/cases.jsonl``, each replaced whole (a reader never sees a half-written table).
    """
    import pyarrow as pa
    import pyarrow.parquet as pq

    rows = {r["case"]: r for r in read_rows(out, spec, cases)}
    order = sorted(rows)
    cols: dict[str, list[Any]] = {"case": order,
                                  "status": [rows[k]["status"] for k in order],
                                  "error": [rows[k]["error"] for k in order],
                                  "diverged_at": [rows[k]["diverged_at"] for k in order]}
    for name in parameter_names(spec):
        cols[name] = [rows[k]["params"].get(name) for k in order]
    for m in METRIC_NAMES:
        cols[m] = [rows[k].get(m, math.nan) for k in order]
    for key in TIMINGS:
        cols[key] = [rows[k][key] for k in order]
    dest = out / "results.parquet"
    table = pa.table(cols)
    _replace(dest, lambda tmp: pq.write_table(table, tmp))
    grid = series_grid(spec)
    theta = np.array([unpack(rows[k]["theta_series"]) for k in order],
                     dtype=np.float32).reshape(len(order), len(grid))
    u = np.array([unpack(rows[k]["u_series"]) for k in order], dtype=np.float32).reshape(
        len(order), len(grid))

    def npz(tmp: Path) -> None:
        with tmp.open("wb") as f:
            np.savez_compressed(f, time=grid, case=np.array(order), theta=theta, u=u)

    _replace(out / "series.npz", npz)
    return dest


def load_results(out: Path) -> dict[str, np.ndarray]:
    """``out/results.parquet`` as columns (numpy arrays)."""
    import pyarrow.parquet as pq

    table = pq.read_table(out / "results.parquet")
    return {name: table.column(name).to_numpy(zero_copy_only=False) for name in table.column_names}
