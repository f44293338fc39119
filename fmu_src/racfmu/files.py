"""The folders racfmu writes into, checked before any work is done on them."""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

from racfmu.errors import RacfmuError


def writable_folder(out: Path, flag: str = "--out") -> bool:
    """Make ``out`` the folder a command writes into, before any work: made if missing
    (True then); a path that is or lies under a file, that cannot be made or is not
    writable (a file made there and removed: no permission, a read-only file system) is a
    one-line RacfmuError naming ``flag`` and the system's reason.
    """
    for parent in (out, *out.parents):
        if parent.exists() and not parent.is_dir():
            raise RacfmuError(f"{flag} {out}: {parent} is a file: expected a folder")
    created = not out.exists()
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise RacfmuError(f"{flag} {out}: cannot make that folder ({exc.strerror or exc})"
                          ) from None
    try:  # (a file made and removed: the system's own reason when it cannot be)
        fd, probe = tempfile.mkstemp(dir=out, prefix=".racfmu-probe-")
    except OSError as exc:
        raise RacfmuError(f"{flag} {out}: the folder is not writable "
                          f"({exc.strerror or exc})") from None
    os.close(fd)
    os.unlink(probe)
    return created


#: All the C of racfmu (its README.md names each file): ``fmu_src/c`` in a checkout,
#: ``racfmu/c`` in a wheel. ``fmi/``: the FMI 2.0 and 3.0 fronts and their shared glue;
#: ``models/``: each native model in a folder of its own with its committed variable table
#: (``model_vars.h``), and linalg; ``shim/``: the pythonfmu FMUs' own binary; ``loop/``:
#: the C co-simulation loop.
_PKG = Path(__file__).resolve().parent
C_SRC = (_PKG.parent / "c") if (_PKG.parent / "c").is_dir() else _PKG / "c"
#: The checkout's build folder (where make fmus writes), found from any folder.
CHECKOUT_BUILD = _PKG.parents[1] / "build"


def default_build_dir() -> Path:
    """``build/`` of the current folder if it has one, else the checkout's (the way
    ``racfmu design`` finds its model: from any folder).
    """
    here = Path("build")
    if here.is_dir():
        return here
    return CHECKOUT_BUILD if CHECKOUT_BUILD.is_dir() else here


def product_folder() -> Path | None:
    """Where products keyed by content are kept (:mod:`racfmu.products`): ``cache/`` of
    :func:`default_build_dir` when that folder exists; None (keep nothing) otherwise.
    """
    build = default_build_dir()
    return build / "cache" if build.is_dir() else None


def default_ssp(given: str | Path | None, *parts: str) -> Path:
    """The SSP given, or ``parts`` under :func:`default_build_dir` (an error saying where it
    looked when there is none).
    """
    if given is not None:
        return Path(given)
    path = default_build_dir().joinpath(*parts)
    if not path.is_file():
        raise RacfmuError(f"no {'/'.join(parts)}: looked in {Path('build').resolve()} and "
                          f"{CHECKOUT_BUILD}: run make fmus, or give the SSP file")
    return path
