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
