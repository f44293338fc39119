"""Remove pythonfmu 0.7.0's exit-time double release from a linux64 FMU binary.

pythonfmu 0.7.0's ``libpythonfmu-export.so`` (copied into every FMU as
``binaries/linux64/<Model>.so``) keeps its interpreter state in a static
``std::shared_ptr<PyState>`` and also registers a library destructor,
``(anonymous namespace)::onLibraryUnload``, that moves that pointer out and
releases it. The library has ``STB_GNU_UNIQUE`` symbols, so the loader marks it
NODELETE: ``dlclose`` never unloads it and both clean-ups run at process exit,
in this order: the static destructor (from ``exit``'s handlers) releases the
state, then the library destructor (from ``_dl_fini``) reads the stale
pointer and decrements a count inside the freed block. Whether that aborts
the host depends on what the allocator has put there; we saw
``corrupted double-linked list`` after ``racfmu check`` on CI, and valgrind
shows the invalid read in ``finalizePythonInterpreter`` on every run.

The fix here is the smallest one that leaves pythonfmu's code untouched: drop
the destructor's slot (the last one) from the dynamic section's
``DT_FINI_ARRAYSZ``, so that the state is released once, by the static
destructor, as it would be without the hook. Nothing else changes: a
NODELETE library never reaches the unload path the hook was written for.

Only a binary whose layout we recognize is patched: the hook found by its
symbol, its slot found through its ``R_X86_64_RELATIVE`` relocation, and that
slot last in ``.fini_array``; anything else raises :class:`RacfmuError`.
"""

from __future__ import annotations

import io
import struct
from dataclasses import dataclass

from racfmu.errors import RacfmuError

#: Mangled name of pythonfmu 0.7.0's library destructor.
EXIT_HOOK = "_ZN12_GLOBAL__N_115onLibraryUnloadEv"

_DT_FINI_ARRAYSZ = 28
_R_X86_64_RELATIVE = 8


@dataclass(frozen=True)
class ExitHook:
    """Where the exit hook sits in a binary.

    Attributes
    ----------
    address : int
        The hook's address (its symbol value).
    slot : int
        Its index in ``.fini_array``.
    slots : int
        Entries of ``.fini_array`` the loader runs (``DT_FINI_ARRAYSZ / 8``).
    size_offset : int
        File offset of the ``d_val`` of ``DT_FINI_ARRAYSZ``.
    """

    address: int
    slot: int
    slots: int
    size_offset: int


def find_exit_hook(so: bytes) -> ExitHook | None:
    """Locate pythonfmu's exit hook in an ELF64 shared object.

    Parameters
    ----------
    so : bytes
        The shared object's contents.

    Returns
    -------
    ExitHook or None
        None when the binary has no such symbol, or when the loader will not
        run it (it is outside ``DT_FINI_ARRAYSZ``: already patched).

    Raises
    ------
    RacfmuError
        If the file is not an ELF64 x86-64 object or the hook is present but
        not where this module knows how to remove it from.
    """
    from elftools.common.exceptions import ELFError
    from elftools.elf.elffile import ELFFile

    try:
        elf = ELFFile(io.BytesIO(so))
        if elf.elfclass != 64 or elf["e_machine"] != "EM_X86_64":
            raise RacfmuError("not an ELF64 x86-64 shared object")
        symtab = elf.get_section_by_name(".symtab")
        if symtab is None:
            return None
        hooks = symtab.get_symbol_by_name(EXIT_HOOK)
        if not hooks:
            return None
        address = hooks[0]["st_value"]
        fini = elf.get_section_by_name(".fini_array")
        dynamic = elf.get_section_by_name(".dynamic")
        rela = elf.get_section_by_name(".rela.dyn")
        if fini is None or dynamic is None or rela is None:
            raise RacfmuError("exit hook present but .fini_array, .dynamic or .rela.dyn missing")
        start, size = fini["sh_addr"], fini["sh_size"]
        slots_of_hook = [
            (r["r_offset"] - start) // 8 for r in rela.iter_relocations()
            if r["r_info_type"] == _R_X86_64_RELATIVE and start <= r["r_offset"] < start + size
            and r["r_addend"] == address
        ]
        if len(slots_of_hook) != 1:
            raise RacfmuError(f"exit hook referenced {len(slots_of_hook)} times in .fini_array")
        entsize = dynamic["sh_entsize"]
        for i, tag in enumerate(dynamic.iter_tags()):
            if tag.entry.d_tag == "DT_FINI_ARRAYSZ":
                # Elf64_Dyn is {d_tag: int64, d_val: uint64}: d_val 8 bytes in.
                size_offset = dynamic["sh_offset"] + i * entsize + 8
                slots = tag.entry.d_val // 8
                break
        else:
            raise RacfmuError("exit hook present but no DT_FINI_ARRAYSZ entry")
    except ELFError as exc:
        raise RacfmuError(f"not a readable ELF file ({exc})") from exc
    slot = slots_of_hook[0]
    if slot >= slots:
        return None
    if slot != slots - 1:
        raise RacfmuError(f"exit hook in .fini_array slot {slot} of {slots}; "
                          "only the last slot can be dropped")
    (stored,) = struct.unpack_from("<Q", so, size_offset)
    if stored != slots * 8:
        raise RacfmuError("DT_FINI_ARRAYSZ not where the section table says")
    return ExitHook(address=address, slot=slot, slots=slots, size_offset=size_offset)


def drop_exit_hook(so: bytes) -> bytes:
    """Return ``so`` with pythonfmu's exit hook no longer run by the loader.

    Parameters
    ----------
    so : bytes
        A linux64 binary as pythonfmu 0.7.0 copies it into an FMU.

    Returns
    -------
    bytes
        The same bytes with ``DT_FINI_ARRAYSZ`` one slot shorter; unchanged if
        the hook is absent or already dropped.
    """
    hook = find_exit_hook(so)
    if hook is None:
        return so
    out = bytearray(so)
    struct.pack_into("<Q", out, hook.size_offset, (hook.slots - 1) * 8)
    return bytes(out)
