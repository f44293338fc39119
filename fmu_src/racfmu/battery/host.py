"""What any host of an FMU needs: its archive read and extracted within caps, and the
FMI 2.0 callbacks with a logger of the host's.

Both masters (:mod:`racfmu.cosim`), the SSP reader (:mod:`racfmu.ssp`) and the battery
extract FMUs with these, so that a member that leaves its folder, or inflates past the caps,
is refused the same way everywhere (:class:`~racfmu.errors.ArchiveError`, naming the member).
"""

from __future__ import annotations

import zipfile
from collections.abc import Callable
from pathlib import Path, PurePosixPath
from typing import Any

from racfmu.errors import ArchiveError

#: Largest member of an SSP or FMU that is read or extracted [bytes] (our largest, an FMU
#: with its Python sources, is under 2 MiB); a member that claims or inflates to more is
#: refused before it reaches the memory or the disk.
MAX_MEMBER_BYTES = 64 << 20
#: Largest sum of the members of one FMU that is extracted [bytes].
MAX_EXTRACT_BYTES = 256 << 20


def read_member(z: zipfile.ZipFile, name: str, where: str, cap: int = MAX_MEMBER_BYTES,
                error: type[ArchiveError] = ArchiveError) -> bytes:
    """A zip member's bytes, refused past ``cap`` (by its header and while it inflates)."""
    info = z.getinfo(name)
    if info.file_size > cap:
        raise error(f"{where}: member {name} is {info.file_size} bytes: expected at most "
                       f"{cap} ({cap >> 20} MiB)")
    with z.open(info) as f:
        data = f.read(cap + 1)
    if len(data) > cap:
        raise error(f"{where}: member {name} inflates past {cap} bytes ({cap >> 20} MiB): "
                       "refused")
    return data


def fmu_members(z: zipfile.ZipFile, where: str) -> list[zipfile.ZipInfo]:
    """The members of an FMU, checked before anything is extracted: every name relative and
    inside the FMU's folder, their sum under :data:`MAX_EXTRACT_BYTES`.

    Raises
    ------
    ArchiveError
        Naming the member or the size.
    """
    infos = z.infolist()
    total = 0
    for info in infos:
        try:
            member_path(info.filename.rstrip("/") or "/", f"{where}: member")
        except ArchiveError:
            raise ArchiveError(f"{where}: member: expected a relative path inside the FMU, got "
                           f"{info.filename!r}") from None
        total += info.file_size
    if total > MAX_EXTRACT_BYTES:
        raise ArchiveError(f"{where}: {total} bytes when extracted: expected at most "
                       f"{MAX_EXTRACT_BYTES} ({MAX_EXTRACT_BYTES >> 20} MiB)")
    return infos


def extract_fmu(fmu: Path | bytes, dest: Path, where: str) -> Path:
    """Extract an FMU into ``dest``: every member name relative and inside it, every member
    and their sum under the caps (:data:`MAX_MEMBER_BYTES`, :data:`MAX_EXTRACT_BYTES`).

    Raises
    ------
    ArchiveError
        Not a zip archive, a member name that leaves the folder, a member too large.
    """
    import io

    try:
        z = zipfile.ZipFile(io.BytesIO(fmu) if isinstance(fmu, bytes) else fmu)
    except (zipfile.BadZipFile, OSError) as exc:
        raise ArchiveError(f"{where}: not an FMU (zip) archive ({exc})") from None
    with z:
        infos = fmu_members(z, where)
        for info in infos:
            target = dest / info.filename
            if info.is_dir():
                target.mkdir(parents=True, exist_ok=True)
                continue
            target.parent.mkdir(parents=True, exist_ok=True)
            target.write_bytes(read_member(z, info.filename, where))
    return dest


def member_path(path: str | None, where: str, inside: str = "the archive",
                error: type[ArchiveError] = ArchiveError) -> str:
    """An archive member path that stays inside the archive (no absolute path, no '..')."""
    p = PurePosixPath(path or "")
    if not path or p.is_absolute() or ".." in p.parts or "\\" in path or ":" in p.parts[0]:
        raise error(f"{where}: expected a relative path inside {inside}, got {path!r}")
    return str(p)



def logging_callbacks(on_log: Callable[[Any, bytes, int, bytes, bytes], None]) -> Any:
    """fmi2CallbackFunctions with ``on_log`` as logger (fmpy's allocators).

    Parameters
    ----------
    on_log : callable
        ``on_log(env, instance_name, status, category, message)``, the FMI 2.0 logger's
        arguments (the message already formatted by the FMU).

    Returns
    -------
    fmpy.fmi2.fmi2CallbackFunctions
        The structure to pass to ``instantiate``. It keeps the ctypes callback alive; hold on
        to it as long as the FMU instance lives.
    """
    from fmpy.fmi2 import defaultCallbacks, fmi2CallbackFunctions, fmi2CallbackLoggerTYPE

    # (no fmpy logger proxy: it has one slot per process; our FMUs pass the text itself)
    cb = fmi2CallbackFunctions()
    cb.logger = fmi2CallbackLoggerTYPE(on_log)
    cb.allocateMemory = defaultCallbacks.allocateMemory
    cb.freeMemory = defaultCallbacks.freeMemory
    return cb
