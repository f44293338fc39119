"""The per-run cache of ``racfmu reproduce`` (``OUT/.cache``): one file per run, data only.

An entry is a ``.npz`` archive (numpy, read with ``allow_pickle=False``: nothing in it can
run code) of one JSON text ``meta`` and the kept signals as float arrays. ``meta`` says
what the entry was made for (its format, the run's key, the job) and carries the SHA-256
of everything else in the file. An entry is reused only when all of that checks out for
the run asked for; any other entry is named in one log line (``cache: ignored FILE: why``)
and the run is made again. Files of another kind in the folder (an older racfmu's pickles
among them) are never opened.
"""

from __future__ import annotations

import hashlib
import json
import logging
import math
import zipfile
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np

logger = logging.getLogger(__name__)

#: The ending of an entry (one file per run, named by its key).
SUFFIX = ".npz"
#: What an entry's ``meta`` says it is.
FORMAT = "racfmu-run-cache/1"
#: The largest entry read [bytes, uncompressed]: a 120 s run at 1 ms keeps a few MB.
MAX_BYTES = 256 * 2**20


class EntryError(Exception):
    """Why a cache entry is not reused (one line)."""


def _plain(x: Any) -> Any:
    if isinstance(x, np.generic):  # numpy scalars as the Python numbers they are
        return x.item()
    raise TypeError(f"{type(x).__name__} is not data a cache entry can hold")


def _json(x: Any) -> str:
    return json.dumps(x, sort_keys=True, allow_nan=True, separators=(",", ":"),
                      default=_plain)


def job_text(job: Any) -> str:
    """The job as the entry records it (canonical JSON of its fields)."""
    return _json(asdict(job))


def _digest(meta: dict[str, Any], arrays: dict[str, np.ndarray]) -> str:
    h = hashlib.sha256(_json({k: v for k, v in meta.items() if k != "sha256"}).encode())
    for name in sorted(arrays):
        a = np.ascontiguousarray(arrays[name])
        h.update(f"{name}:{a.dtype.str}:{a.shape}".encode())
        h.update(a.tobytes())
    return h.hexdigest()


def entry_path(cache: Path, key: str) -> Path:
    """The file of the run whose key is ``key``."""
    return cache / f"{key}{SUFFIX}"


def foreign(cache: Path) -> list[Path]:
    """Files in ``cache`` that are not entries and never read (an older racfmu's pickles,
    ``*.pkl``, among them).
    """
    if not cache.is_dir():
        return []
    return sorted(p for p in cache.iterdir()
                  if p.is_file() and p.suffix != SUFFIX and not p.name.startswith("."))


def count(cache: Path) -> int:
    """The number of entries in the folder ``cache``."""
    return len(list(cache.glob(f"*{SUFFIX}"))) if cache.is_dir() else 0


def prune(cache: Path, keep: set[str], others: int) -> int:
    """Bound the folder: every entry whose key is in ``keep`` stays, and of the others only
    the ``others`` most recently written (an earlier study's, to switch back to); the rest
    are removed. Returns how many were removed.
    """
    if not cache.is_dir():
        return 0
    old = sorted((p for p in cache.glob(f"*{SUFFIX}") if p.stem not in keep),
                 key=lambda p: p.stat().st_mtime, reverse=True)
    for p in old[others:]:
        p.unlink(missing_ok=True)
    return max(0, len(old) - others)


def write(cache: Path, key: str, job: Any, metrics: dict[str, Any], wall: float,
          signals: dict[str, np.ndarray] | None) -> Path:
    """Store one finished run (atomically: a temporary file renamed into place)."""
    arrays = {f"s{i}": np.asarray(v, dtype=float) for i, v in enumerate((signals or {}).values())}
    meta = {"format": FORMAT, "key": key, "job": json.loads(job_text(job)),
            "metrics": metrics, "wall": float(wall),
            "signals": list(signals) if signals is not None else None}
    meta["sha256"] = _digest(meta, arrays)
    cache.mkdir(parents=True, exist_ok=True)
    tmp = cache / f".{key}.tmp"
    with open(tmp, "wb") as f:
        # (stored in its own order, which the report keeps; hashed in canonical order)
        np.savez(f, meta=np.array(json.dumps(meta, allow_nan=True, default=_plain)), **arrays)
    final = entry_path(cache, key)
    tmp.replace(final)
    return final


def read(path: Path, key: str, job: Any) -> tuple[dict[str, Any], float,
                                                   dict[str, np.ndarray] | None]:
    """The metrics, wall time and signals of the entry ``path``, checked to be the run
    ``key`` of ``job``; raises EntryError saying why not.
    """
    try:
        with zipfile.ZipFile(path) as z:
            size = sum(i.file_size for i in z.infolist())
            if size > MAX_BYTES:
                raise EntryError(f"{size} bytes unpacked, more than the {MAX_BYTES} an entry "
                                 "may hold")
        with np.load(path, allow_pickle=False) as npz:
            if "meta" not in npz.files:
                raise EntryError("no meta record")
            meta = json.loads(str(npz["meta"][()]))
            arrays = {n: npz[n] for n in npz.files if n != "meta"}
    except EntryError:
        raise
    except (OSError, ValueError, zipfile.BadZipFile, EOFError, KeyError) as exc:
        raise EntryError(f"not a readable entry ({type(exc).__name__}: "
                         f"{str(exc).splitlines()[0][:120] if str(exc) else '-'})") from None
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        raise EntryError(f"format {meta.get('format') if isinstance(meta, dict) else '?'!r}, "
                         f"expected {FORMAT!r}")
    if meta.get("sha256") != _digest(meta, arrays):
        raise EntryError("its content does not match its SHA-256 (changed after it was "
                         "written)")
    if meta.get("key") != key:
        raise EntryError(f"made for run {str(meta.get('key'))[:12]}, not {key[:12]}")
    if _json(meta.get("job")) != job_text(job):
        raise EntryError(f"made for another job than {getattr(job, 'key', '?')}")
    names = meta.get("signals")
    expected = set() if names is None else {f"s{i}" for i in range(len(names))}
    if (names is not None and not isinstance(names, list)) or set(arrays) != expected:
        raise EntryError("its signal names do not match its arrays")
    metrics = meta.get("metrics")
    wall = meta.get("wall")
    if not isinstance(metrics, dict) or not isinstance(wall, float) or math.isnan(wall):
        raise EntryError("no metrics or wall time")
    signals = None if names is None else {n: arrays[f"s{i}"] for i, n in enumerate(names)}
    return metrics, wall, signals
