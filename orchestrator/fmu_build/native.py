"""Native parts of the FMUs: vargain's front library for pythonfmu's Linux binary.

pythonfmu 0.7's ``libpythonfmu-export.so`` corrupts the heap when a process that
loaded it exits (a use-after-free in its teardown; ``fmi2_teardown_shim.c`` explains
it).  :func:`compile_teardown_shim` compiles a small C library that becomes the FMU's
``binaries/linux64/<modelIdentifier>.so``: it loads the unchanged stock library from
beside it, forwards every ``fmi2*`` call, and resets pythonfmu's interpreter state
before the stock library's static destructors run.  :func:`install_shim` rewrites a
built FMU to use it.

The compiled cores of the laws and references (``native/*.c`` inside a shipped
package, e.g. ``controller_fmu/laws/native/sofpd_core.c``) are compiled by
:func:`compile_core` to ``<source without suffix>.so`` beside their source, where
:func:`vargain.native.load_library` finds them; :func:`core_sources` lists them
and :func:`compile_tree_cores` builds them in the source tree (for tests and
benchmarks; the ``.so`` files are git-ignored).  Host-side build tooling only:
nothing here runs inside an FMU.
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


#: Flags of every compiled core: no fused multiply-add contraction (the cores
#: must reproduce the Python's float operations to the bit), no -ffast-math.
CORE_FLAGS = ("-O2", "-fPIC", "-shared", "-ffp-contract=off", "-fno-fast-math")


def compile_core(source: Path, out: Path) -> Path:
    """Compile one core's C source to the shared library ``out`` and return it.

    Raises
    ------
    ShimUnavailableError
        If there is no C compiler or the compiler fails.
    """
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(f".{out.name}.{os.getpid()}.tmp")
    cmd = [compiler(), *CORE_FLAGS, "-o", str(tmp), str(source), "-lm"]
    proc = subprocess.run(cmd, capture_output=True, text=True, check=False)
    if proc.returncode != 0:
        tmp.unlink(missing_ok=True)
        raise ShimUnavailableError(
            f"compiling {source.name} failed ({' '.join(cmd)}): {proc.stderr.strip()}"
        )
    os.replace(tmp, out)  # atomic: a concurrent loader never sees a half-written file
    return out


def core_sources(package_root: Path) -> list[Path]:
    """The compiled cores' C sources of a package: every ``native/*.c`` under it."""
    return sorted(p for p in package_root.rglob("native/*.c") if "__pycache__" not in p.parts)


def compile_tree_cores(*, force: bool = False) -> list[Path]:
    """Compile the cores of the source tree beside their sources; return the libraries.

    A library newer than its source is kept unless ``force``.
    """
    import controller_fmu
    import reference_fmu

    libs = []
    for package in (controller_fmu, reference_fmu):
        for source in core_sources(Path(package.__file__).resolve().parent):
            lib = source.with_suffix(".so")
            if force or not lib.is_file() or lib.stat().st_mtime < source.stat().st_mtime:
                compile_core(source, lib)
            libs.append(lib)
    return libs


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
