"""Products keyed by the content of their inputs: what a second run with nothing changed reuses.

A product (a design, the margins, a report) is stored in a folder as one JSON file per
kind and key: ``<kind>-<key[:16]>.json`` holding ``{"format", "kind", "key", "sha256",
"value"}``. The key is the SHA-256 of everything the product is computed from (the model's
data, the SSP's content, the source of the code that computes it, the libraries' versions:
:func:`digest`, :func:`source_digest`), so that a change of one input recomputes what
depends on it and nothing else. A file is reused only when its format, kind, key and the
SHA-256 of its value check out and the caller's own reader accepts the value; anything else
is named in one log line (``products: ignored FILE: why``) and the product is made again.
JSON only: nothing read here can run code.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import logging
import os
import tempfile
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any, TypeVar

from racfmu.errors import RacfmuError

logger = logging.getLogger(__name__)

#: What a product file says it is.
FORMAT = "racfmu-product/1"
#: Files kept per kind (the newest): a few earlier inputs stay reusable, the folder bounded.
KEEP = 4
#: The largest product file read [bytes].
MAX_BYTES = 64 * 2**20
#: racfmu's package folder: source files are named relative to it.
PACKAGE = Path(__file__).resolve().parent

T = TypeVar("T")


def _plain(x: Any) -> Any:
    """Data of a key as JSON: arrays as lists, numpy scalars as numbers, paths as text,
    dataclasses as their fields.
    """
    if dataclasses.is_dataclass(x) and not isinstance(x, type):
        return {f.name: getattr(x, f.name) for f in dataclasses.fields(x)}
    if hasattr(x, "tolist"):  # numpy arrays and scalars
        return x.tolist()
    if isinstance(x, Path):
        return str(x)
    if isinstance(x, (set, frozenset)):
        return sorted(x)
    raise TypeError(f"{type(x).__name__} is not data a product key can hold")


def canonical(x: Any) -> str:
    """``x`` as canonical JSON text (sorted keys, every float to its last bit)."""
    return json.dumps(x, sort_keys=True, allow_nan=True, separators=(",", ":"), default=_plain)


def digest(*parts: Any) -> str:
    """The SHA-256 of ``parts`` as canonical JSON: the key of a product made from them."""
    return hashlib.sha256(canonical(list(parts)).encode()).hexdigest()


def source_digest(patterns: Iterable[str | Path]) -> str:
    """The SHA-256 of racfmu's source files matching ``patterns``: globs relative to the
    package (e.g. ``"design/*.py"``), or folders (every file under them, e.g. the C
    sources): each file's name and content, in name order.

    Raises
    ------
    RacfmuError
        A pattern that matches no file (a key would silently stop covering that code).
    """
    h = hashlib.sha256()
    for pattern in patterns:
        if isinstance(pattern, Path):
            root = pattern
            files = sorted(p for p in pattern.rglob("*") if p.is_file())
        else:
            root = PACKAGE
            files = sorted(p for p in PACKAGE.glob(pattern) if p.is_file())
        if not files:
            raise RacfmuError(f"products: no source file matches {str(pattern)!r}")
        for f in files:
            h.update(f"{f.relative_to(root)}\n".encode())
            h.update(f.read_bytes())
    return h.hexdigest()


def library_versions(names: Iterable[str]) -> dict[str, str]:
    """The installed version of each distribution in ``names`` (its results depend on it)."""
    from importlib import metadata

    out = {}
    for name in names:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = "not installed"
    return out


class Products:
    """A folder of products keyed by content (``None``: keep nothing, make every product).

    Parameters
    ----------
    folder : Path or None
        Where the product files are (made on the first store).
    force : bool
        Make every product again (and store it), whatever is in the folder.
    say : callable, optional
        Told each line of :attr:`said` as it is said (the user's terminal).
    """

    def __init__(self, folder: Path | None, force: bool = False,
                 say: Callable[[str], None] | None = None) -> None:
        self.folder = None if folder is None else Path(folder)
        self.force = force
        self._say = say
        #: One line per product asked for: what was reused and what was made.
        self.said: list[str] = []

    def tell(self, line: str) -> None:
        """Record ``line`` in :attr:`said` and tell it."""
        self.said.append(line)
        if self._say is not None:
            self._say(line)

    def path(self, kind: str, key: str) -> Path:
        """The file of product ``kind`` made from inputs whose key is ``key``."""
        if self.folder is None:
            raise RacfmuError("products: no folder to keep products in")
        return self.folder / f"{kind}-{key[:16]}.json"

    def load(self, kind: str, key: str) -> Any | None:
        """The stored value of ``kind`` for ``key``, checked; None when there is none, when
        ``force``, or when the file does not check (named in one log line).
        """
        if self.folder is None or self.force:
            return None
        path = self.path(kind, key)
        if not path.is_file():
            return None
        try:
            if path.stat().st_size > MAX_BYTES:
                raise ValueError(f"larger than {MAX_BYTES} bytes")
            doc = json.loads(path.read_text())
            if not isinstance(doc, dict) or doc.get("format") != FORMAT:
                raise ValueError(f"not a racfmu product (format {FORMAT!r} expected)")
            if doc.get("kind") != kind or doc.get("key") != key:
                raise ValueError(f"made for {doc.get('kind')!r} {str(doc.get('key'))[:16]}, "
                                 f"not for {kind!r} {key[:16]}")
            text = canonical(doc.get("value"))
            if hashlib.sha256(text.encode()).hexdigest() != doc.get("sha256"):
                raise ValueError("its value does not match its SHA-256 (edited or damaged)")
        except (OSError, ValueError) as exc:  # (json's errors are ValueErrors)
            logger.warning("products: ignored %s: %s; made again", path, exc)
            return None
        return doc["value"]

    def store(self, kind: str, key: str, value: Any) -> Path | None:
        """Keep ``value`` (JSON data) as product ``kind`` for ``key``, atomically; the oldest
        files of the kind beyond :data:`KEEP` go. None when there is no folder.
        """
        if self.folder is None:
            return None
        text = canonical(value)
        doc = {"format": FORMAT, "kind": kind, "key": key,
               "sha256": hashlib.sha256(text.encode()).hexdigest(), "value": value}
        path = self.path(kind, key)
        try:
            self.folder.mkdir(parents=True, exist_ok=True)
            fd, tmp = tempfile.mkstemp(dir=self.folder, prefix=f".{kind}-", suffix=".tmp")
            with os.fdopen(fd, "w") as fh:
                json.dump(doc, fh, allow_nan=True, default=_plain)
            os.replace(tmp, path)
        except OSError as exc:  # (the product is made; only keeping it failed: said)
            logger.warning("products: could not keep %s in %s (%s); it will be made again "
                           "next time", kind, self.folder, exc.strerror or exc)
            return None
        older = sorted((p for p in self.folder.glob(f"{kind}-*.json") if p != path),
                       key=lambda p: p.stat().st_mtime, reverse=True)
        for p in older[KEEP - 1:]:
            p.unlink(missing_ok=True)
        return path

    def reuse(self, kind: str, key: str, from_json: Callable[[Any], T]) -> T | None:
        """The kept product ``kind`` for ``key`` when it checks (:meth:`load`) and
        ``from_json`` accepts its value; None otherwise (a refusal named in one log line).
        """
        value = self.load(kind, key)
        if value is None:
            return None
        try:
            return from_json(value)
        except (RacfmuError, ValueError, TypeError, KeyError) as exc:
            logger.warning("products: ignored %s: %s; made again", self.path(kind, key), exc)
            return None

    def get(self, kind: str, key: str, make: Callable[[], T], to_json: Callable[[T], Any],
            from_json: Callable[[Any], T], what: str) -> T:
        """Product ``kind`` for ``key``: the stored one when it checks and ``from_json``
        accepts it, else ``make()`` (then stored through ``to_json``). Records one line in
        :attr:`said` naming ``what`` and whether it was reused.

        Raises
        ------
        Whatever ``make`` raises (a failed product is never stored).
        """
        import time

        kept = self.reuse(kind, key, from_json)
        if kept is not None:
            self.tell(f"{what}: reused (inputs unchanged)")
            return kept
        t0 = time.perf_counter()
        out = make()
        where = self.store(kind, key, to_json(out))
        self.tell(f"{what}: made in {time.perf_counter() - t0:.1f} s"
                         + ("" if where is None else f", kept in {where.parent}")
                         + (" (--force)" if self.force else ""))
        return out
