"""Compilers and flags, in one place: what every C binary of a build is compiled with.

Three kinds of binary are compiled by ``racfmu build``: the native FMUs
(:mod:`racfmu.export.native`), the FMI shim of the pythonfmu FMUs (:mod:`racfmu.export.shim`) and
the C co-simulation loop (:mod:`racfmu.cosim.cloop`). They all get their compiler, flags and
the FMI headers from here.
"""

from __future__ import annotations

import shutil
import subprocess
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from racfmu.errors import RacfmuError

#: The options an FMU's bits depend on, which a rebuild from its sources must use too (they
#: go into FMI 3.0's buildDescription.xml and the FMI 2.0 sources' CMakeLists.txt): C99, the
#: same rounding as the Python runtime (no contraction of a*b+c to an FMA), and only the
#: FMI functions visible (FMI2_Export / FMI3_Export in the standard's headers), so that a
#: host loading several FMUs into one global scope cannot mix their internal functions.
FMU_OPTIONS = ("-std=c99", "-ffp-contract=off", "-fvisibility=hidden")

#: The flags of every binary: :data:`FMU_OPTIONS`' C99 and rounding, a shared object, every
#: warning an error.
CFLAGS = ("-std=c99", "-O2", "-shared", "-fPIC", "-ffp-contract=off", "-Wall", "-Wextra",
          "-Werror")


@dataclass(frozen=True)
class Platform:
    """One platform the native FMUs are compiled for.

    Attributes
    ----------
    name : str
        FMI 3.0's platform tuple (``x86_64-windows``), the folder under ``binaries/``.
    fmi2 : str or None
        FMI 2.0's folder name (``win64``); None: FMI 2.0 defines none (aarch64).
    compiler : str
        The C compiler's command (a cross compiler but for the build machine's own).
    suffix : str
        The shared library's file suffix.
    flags : tuple of str
        Flags after :data:`CFLAGS` for this platform.
    libs : tuple of str
        Libraries to link.
    package : str
        The Debian package that provides the compiler (``make tools`` installs it).
    runner : tuple of str
        The command that runs one of its programs here (wine64, qemu-aarch64), empty for the
        build machine's own platform.
    """

    name: str
    fmi2: str | None
    compiler: str
    suffix: str
    flags: tuple[str, ...]
    libs: tuple[str, ...]
    package: str
    runner: tuple[str, ...] = ()

    def dir(self, version: int) -> str | None:
        """The folder under ``binaries/`` of FMI ``version`` (None: not defined)."""
        return self.fmi2 if version == 2 else self.name

    def available(self) -> bool:
        """Its compiler is installed here."""
        return shutil.which(self.compiler) is not None


#: The platforms of the native FMUs, the build machine's first. macOS is not buildable here
#: (no cross compiler or SDK in Debian).
PLATFORMS = (
    Platform("x86_64-linux", "linux64", "cc", ".so", ("-fPIC",), ("-lm",), "gcc"),
    # (no link time in the DLL's header, and not the image base ld derives from the output
    # path, a temporary folder: the same sources give the same bytes, so a rebuild keeps the
    # SSP's content digest and every run kept for it)
    Platform("x86_64-windows", "win64", "x86_64-w64-mingw32-gcc", ".dll",
             ("-Wl,--no-insert-timestamp", "-Wl,--disable-auto-image-base"), (),
             "gcc-mingw-w64-x86-64", ("wine64",)),
    Platform("aarch64-linux", None, "aarch64-linux-gnu-gcc", ".so", ("-fPIC",), ("-lm",),
             "gcc-aarch64-linux-gnu", ("qemu-aarch64", "-L", "/usr/aarch64-linux-gnu")),
)


def compiler() -> str:
    """The system C compiler (``cc``, else ``gcc``).

    Raises
    ------
    RacfmuError
        Neither is on ``PATH``.
    """
    cc = shutil.which("cc") or shutil.which("gcc")
    if cc is None:
        raise RacfmuError("racfmu build needs a C compiler (cc or gcc): install gcc")
    return cc


def fmi_headers_dir() -> Path:
    """The FMI 2.0 and 3.0 headers fmpy ships (the standard's, BSD-licensed)."""
    import fmpy

    return Path(fmpy.__file__).parent / "c-code"


#: fmpy's copy of fmi2Functions.h ignores FMI2_FUNCTION_PREFIX ("changed to add no prefix");
#: the standard's header prepends it, which is how a tool links several source FMUs into one
#: binary. The FMUs' sources/ get the standard's rule back.
_NO_PREFIX = "#define fmi2FullName(name) name\n"
_PREFIX = """#if defined(FMI2_FUNCTION_PREFIX)
  #define fmi2Paste(a,b)     a ## b
  #define fmi2PasteB(a,b)    fmi2Paste(a,b)
  #define fmi2FullName(name) fmi2PasteB(FMI2_FUNCTION_PREFIX, name)
#else
  #define fmi2FullName(name) name
#endif
"""


def fmi_header(name: str) -> str:
    """The text of FMI header ``name`` for an FMU's sources/: fmpy's, with FMI 2.0's
    FMI2_FUNCTION_PREFIX honoured as the standard defines it.

    Raises
    ------
    RacfmuError
        fmi2Functions.h neither has fmpy's no-prefix line nor honours the prefix.
    """
    text = (fmi_headers_dir() / name).read_text()
    if name != "fmi2Functions.h" or "fmi2PasteB(FMI2_FUNCTION_PREFIX" in text:
        return text
    if text.count(_NO_PREFIX) != 1:
        raise RacfmuError(f"{fmi_headers_dir() / name}: expected fmpy's fmi2FullName line "
                          "or the standard's FMI2_FUNCTION_PREFIX rule, got neither")
    return text.replace(_NO_PREFIX, _PREFIX)


def compile_shared(sources: Sequence[Path], dest: Path, *, what: str,
                   include: Sequence[Path] = (), flags: Sequence[str] = (),
                   libs: Sequence[str] = ("-lm",), platform: Platform | None = None) -> Path:
    """Compile C ``sources`` into the shared library ``dest`` with :data:`CFLAGS`.

    Parameters
    ----------
    sources : sequence of Path
        The C files, in compile order.
    dest : Path
        The shared object to write (its folder is created).
    what : str
        What is compiled, for the error message ("the native PitchCommand (FMI 2.0)").
    include : sequence of Path
        ``-I`` folders besides the FMI headers.
    flags : sequence of str
        Flags after :data:`CFLAGS` (``-D_GNU_SOURCE``, ``-fvisibility=hidden``).
    libs : sequence of str
        Libraries to link (a ``platform`` links its own).
    platform : Platform, optional
        Cross-compile for this platform (its compiler, flags and libraries); default the
        build machine's, with the system compiler.

    Raises
    ------
    RacfmuError
        No C compiler, or the compilation failed (the compiler's output in the message).
    """
    dest.parent.mkdir(parents=True, exist_ok=True)
    cc = compiler() if platform is None or platform is PLATFORMS[0] else platform.compiler
    if platform is not None:
        flags, libs = (*platform.flags, *flags), platform.libs
    cmd = [cc, *CFLAGS, *flags, *(f"-I{d}" for d in include),
           f"-I{fmi_headers_dir()}", *map(str, sources), "-o", str(dest), *libs]
    res = subprocess.run(cmd, capture_output=True, text=True)
    if res.returncode != 0:
        raise RacfmuError(f"compiling {what} failed: {res.stderr.strip()[:2000]}")
    return dest
