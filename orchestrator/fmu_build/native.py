"""Native parts of the FMUs: vargain's front library for pythonfmu's Linux binary.

pythonfmu 0.7's ``libpythonfmu-export.so`` corrupts the heap when a process that
loaded it exits (a use-after-free in its teardown; ``fmi2_teardown_shim.c`` explains
it).  :func:`compile_teardown_shim` compiles a small C library that becomes the FMU's
``binaries/linux64/<modelIdentifier>.so``: it loads the unchanged stock library from
beside it, forwards every ``fmi2*`` call, and resets pythonfmu's interpreter state
before the stock library's static destructors run.  :func:`install_shim` rewrites a
built FMU to use it.  Host-side build tooling only: nothing here runs inside an FMU.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import zipfile
from pathlib import Path

#: Source of the front library (shipped with the package, hashed into FMU builds).
SHIM_SOURCE = Path(__file__).with_name("fmi2_teardown_shim.c")

#: File name of the stock pythonfmu library inside ``binaries/linux64/``.
STOCK_LIBRARY = "libpythonfmu-export.so"

#: Platform folder the shim is built for (FMI 2.0 names it linux64 for x86-64 Linux).
PLATFORM = "linux64"


class ShimUnavailableError(RuntimeError):
    """The front library cannot be compiled here (no compiler, no FMI headers, ...)."""


def stock_library() -> Path:
    """pythonfmu's own Linux export library (what its builder copies into an FMU)."""
    import pythonfmu

    return (
        Path(pythonfmu.__file__).resolve().parent
        / "resources"
        / "binaries"
        / PLATFORM
        / STOCK_LIBRARY
    )


def fmi2_include_dir() -> Path:
    """The FMI 2.0 headers that fmpy ships (``fmpy/c-code``)."""
    import fmpy

    include = Path(fmpy.__file__).resolve().parent / "c-code"
    if not (include / "fmi2Functions.h").is_file():
        raise ShimUnavailableError(f"fmpy ships no FMI 2.0 headers in {include}")
    return include


def compiler() -> str:
    """The C compiler to use: ``$CC``, else ``cc``, else ``gcc``."""
    for name in (os.environ.get("CC"), "cc", "gcc"):
        if name and shutil.which(name):
            return name
    raise ShimUnavailableError("no C compiler found (set CC, or install gcc)")


def compile_teardown_shim(out: Path) -> Path:
    """Compile the front library to ``out`` and return it.

    Raises
    ------
    ShimUnavailableError
        If there is no C compiler or no FMI headers, or the compiler fails.
    """
    import sys

    if not sys.platform.startswith("linux"):
        raise ShimUnavailableError(f"the front library is built on Linux only; got {sys.platform}")
    cmd = [
        compiler(),
        "-shared",
        "-fPIC",
        "-O2",
        "-fvisibility=hidden",
        f"-I{fmi2_include_dir()}",
        "-o",
        str(out),
        str(SHIM_SOURCE),
        "-ldl",
        "-pthread",
        "-Wl,-z,nodelete",
        "-Wl,--no-undefined",
    ]
    proc = subprocess.run(cmd, capture_output=True, text=True, check=False)
    if proc.returncode != 0:
        raise ShimUnavailableError(
            f"compiling {SHIM_SOURCE.name} failed ({' '.join(cmd)}): {proc.stderr.strip()}"
        )
    return out


def install_shim(fmu: Path, shim: Path, model_identifier: str) -> None:
    """Rewrite ``fmu`` in place: the shim as ``<id>.so``, the stock library beside it."""
    target = f"binaries/{PLATFORM}/{model_identifier}.so"
    stock = f"binaries/{PLATFORM}/{STOCK_LIBRARY}"
    tmp = fmu.with_name(fmu.name + ".shim")
    with zipfile.ZipFile(fmu) as src, zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED) as dst:
        names = src.namelist()
        if target not in names:
            raise ShimUnavailableError(f"{fmu.name} has no {target}")
        for info in src.infolist():
            data = src.read(info)
            if info.filename == target:
                dst.writestr(stock, data)
                dst.write(shim, target)
            else:
                dst.writestr(info, data)
    os.replace(tmp, fmu)
