"""Native parts of the FMUs: vargain's front library for pythonfmu's Linux binary, and
the compiled cores (native accelerators) of the shipped packages.

pythonfmu 0.7's ``libpythonfmu-export.so`` corrupts the heap when a process that
loaded it exits (a use-after-free in its teardown; ``fmi2_teardown_shim.c`` explains
it).  :func:`compile_teardown_shim` compiles a small C library that becomes the FMU's
``binaries/linux64/<modelIdentifier>.so``: it loads the unchanged stock library from
beside it, forwards every ``fmi2*`` call, and resets pythonfmu's interpreter state
before the stock library's static destructors run.  :func:`install_shim` rewrites a
built FMU to use it.

Compiled cores: every ``native/*.c`` or ``native/*.cpp`` of a shipped package
(:func:`core_sources`) is compiled by :func:`compile_core` into a shared library
that :func:`vargain.native.load_library` finds at run time (named after the
source's digest, :func:`vargain.native.library_name`).  What a source needs beyond
the C/C++ standard library (include folders, defines, libraries) is declared in an
optional side file ``<stem>.build.toml`` beside it (:func:`read_declaration`).
:func:`cached_core` compiles into :func:`vargain.native.cache_dir` once per digest;
``build_fmu`` copies the library beside its source in the FMU's ``resources/``, and
:func:`compile_tree` compiles the cores of the source tree (for the unit tests and
plain-loop benchmarks, which find them in the same cache).  See docs/native.md.

Host-side build tooling only: nothing here runs inside an FMU.
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import shutil
import subprocess
import sys
import zipfile
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

from vargain import native as runtime

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10
    import tomli as tomllib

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
    stock = stock_library()
    digest = hashlib.sha256(stock.read_bytes()).hexdigest() if stock.is_file() else ""
    cmd = [
        compiler(),
        "-shared",
        "-fPIC",
        "-O2",
        "-fvisibility=hidden",
        f"-I{fmi2_include_dir()}",
        # the stock library's digest: the name of its one per-process copy
        f'-DVARGAIN_STOCK_SHA256="{digest}"',
        "-o",
        str(out),
        str(SHIM_SOURCE),
        "-ldl",
        "-pthread",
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


# ---------------------------------------------------------------------------------------
# Compiled cores

#: Suffixes of the compiled cores' sources (in a ``native/`` folder of a package).
CORE_SUFFIXES = (".c", ".cpp")

#: Flags of every core: optimised (-O3: pinocchio ~15 % faster than with -O2, the same
#: bits), position independent, no symbol but the exported ones, and neither FMA
#: contraction nor fast-math, so that a core does the IEEE double operations of the
#: Python code it mirrors (no ``-march``: the SSE2 baseline, as the pin wheel's own
#: binaries, so Eigen vectorises pinocchio's algorithms the same way).
CORE_FLAGS = (
    "-shared",
    "-fPIC",
    "-O3",
    "-fvisibility=hidden",
    "-ffp-contract=off",
    "-fno-fast-math",
    "-Wl,--no-undefined",
)


class CoreUnavailableError(RuntimeError):
    """A compiled core cannot be built here (no compiler, missing headers, ...)."""


class CoreCompileError(CoreUnavailableError):
    """The compiler ran and failed on a core."""


@dataclass(frozen=True)
class CoreDeclaration:
    """What a core's source needs to compile (``<stem>.build.toml``; all optional).

    Attributes
    ----------
    language : str
        ``"c"`` or ``"c++"`` (default from the suffix).
    std : str or None
        Language standard (``-std=``), e.g. ``"c11"``, ``"c++17"``.
    include_dirs, library_dirs : tuple of str
        Folders; ``{cmeel_prefix}`` stands for the cmeel prefix of the running
        environment (where the pin wheel keeps pinocchio's headers and libraries).
    defines : tuple of str
        Preprocessor definitions (``NAME`` or ``NAME=VALUE``).
    libraries : tuple of str
        Libraries to link (``-l``).
    flags : tuple of str
        Further compiler flags.
    requires_headers : tuple of str
        Headers that must be found in ``include_dirs`` (else the core is
        unavailable here, with a message naming them).
    """

    language: str
    std: str | None = None
    include_dirs: tuple[str, ...] = ()
    library_dirs: tuple[str, ...] = ()
    defines: tuple[str, ...] = ()
    libraries: tuple[str, ...] = ()
    flags: tuple[str, ...] = ()
    requires_headers: tuple[str, ...] = ()


_DECLARATION_KEYS = {
    "language", "std", "include_dirs", "library_dirs", "defines", "libraries", "flags",
    "requires_headers",
}  # fmt: skip


def read_declaration(source: Path) -> CoreDeclaration:
    """The build declaration of ``source`` (defaults when it has no side file).

    Raises
    ------
    CoreUnavailableError
        On an unreadable declaration or an unknown key.
    """
    language = "c++" if source.suffix == ".cpp" else "c"
    path = runtime.declaration_path(source)
    if not path.is_file():
        return CoreDeclaration(language=language)
    try:
        data = tomllib.loads(path.read_text())
    except (OSError, tomllib.TOMLDecodeError) as exc:
        raise CoreUnavailableError(f"cannot read {path}: {exc}") from exc
    unknown = set(data) - _DECLARATION_KEYS
    if unknown:
        raise CoreUnavailableError(
            f"{path.name}: unknown keys {sorted(unknown)}; allowed: {sorted(_DECLARATION_KEYS)}"
        )
    lists = {
        k: tuple(str(x) for x in data.get(k, ())) for k in _DECLARATION_KEYS - {"language", "std"}
    }
    return CoreDeclaration(
        language=str(data.get("language", language)), std=data.get("std"), **lists
    )


def cmeel_prefix() -> Path | None:
    """The ``cmeel.prefix`` folder of the running environment (pin's headers/libs), or None."""
    for entry in sys.path:
        candidate = Path(entry or ".") / "cmeel.prefix"
        if (candidate / "include").is_dir():
            return candidate.resolve()
    return None


def _expand(item: str) -> str:
    if "{cmeel_prefix}" in item:
        prefix = cmeel_prefix()
        if prefix is None:
            raise CoreUnavailableError("no cmeel prefix (pip install pin) for " + item)
        item = item.replace("{cmeel_prefix}", str(prefix))
    return item


def cxx_compiler() -> str:
    """The C++ compiler to use: ``$CXX``, else ``c++``, else ``g++``."""
    for name in (os.environ.get("CXX"), "c++", "g++"):
        if name and shutil.which(name):
            return name
    raise CoreUnavailableError("no C++ compiler found (set CXX, or install g++)")


def core_sources(package_root: Path) -> list[Path]:
    """The compiled cores' sources of a package: ``**/native/*.c`` and ``**/native/*.cpp``."""
    return sorted(
        p
        for p in package_root.rglob("*")
        if p.is_file() and p.parent.name == "native" and p.suffix in CORE_SUFFIXES
    )


def compile_core(
    source: Path,
    out: Path,
    *,
    include_dirs: Sequence[str | Path] = (),
    defines: Sequence[str] = (),
    libraries: Sequence[str] = (),
    library_dirs: Sequence[str | Path] = (),
    flags: Sequence[str] = (),
) -> Path:
    """Compile the C or C++ core ``source`` into the shared library ``out``.

    The source's declaration (:func:`read_declaration`) comes first; the keyword
    arguments add to it.

    Parameters
    ----------
    source : pathlib.Path
        ``.c`` or ``.cpp`` file.
    out : pathlib.Path
        Library to write.
    include_dirs, defines, libraries, library_dirs, flags
        Extra ``-I``, ``-D``, ``-l``, ``-L`` and raw flags.

    Returns
    -------
    pathlib.Path
        ``out``.

    Raises
    ------
    CoreUnavailableError
        Not Linux, no compiler, a required header missing, or the compiler failed.
    """
    if not sys.platform.startswith("linux"):
        raise CoreUnavailableError(f"compiled cores are built on Linux only; got {sys.platform}")
    decl = read_declaration(source)
    try:
        cc = cxx_compiler() if decl.language == "c++" else compiler()
    except ShimUnavailableError as exc:
        raise CoreUnavailableError(str(exc)) from exc
    incs = [_expand(str(d)) for d in (*decl.include_dirs, *include_dirs)]
    missing = [
        hdr for hdr in decl.requires_headers if not any((Path(d) / hdr).is_file() for d in incs)
    ]
    if missing:
        raise CoreUnavailableError(
            f"{source.name} needs the headers {missing}, not found in {incs} "
            "(see its .build.toml, e.g. pip install cmeel-eigen)"
        )
    cmd = [cc, *CORE_FLAGS]
    if decl.std:
        cmd.append(f"-std={decl.std}")
    cmd += [f"-I{d}" for d in incs]
    cmd += [f"-D{d}" for d in (*decl.defines, *defines)]
    cmd += [*decl.flags, *flags, "-o", str(out), str(source)]
    cmd += [f"-L{_expand(str(d))}" for d in (*decl.library_dirs, *library_dirs)]
    cmd += [f"-l{lib}" for lib in (*decl.libraries, *libraries)]
    proc = subprocess.run(cmd, capture_output=True, text=True, check=False)
    if proc.returncode != 0:
        raise CoreCompileError(
            f"compiling {source.name} failed ({' '.join(cmd)}): {proc.stderr.strip()[-4000:]}"
        )
    return out


def digest_path(library: Path) -> Path:
    """The sidecar file holding the SHA-256 of ``library`` (``<library>.sha256``)."""
    return library.with_name(library.name + runtime.DIGEST_SUFFIX)


def write_digest(library: Path, sidecar: Path | None = None) -> str:
    """Record the SHA-256 of ``library`` in its sidecar (atomically) and return it.

    :func:`vargain.native.load_library` loads a library outside an FMU only if its
    bytes still have this digest.
    """
    sidecar = digest_path(library) if sidecar is None else sidecar
    digest = runtime.file_sha256(library)
    part = sidecar.with_name(f".{sidecar.name}.{os.getpid()}.{os.urandom(4).hex()}.part")
    try:
        part.write_text(digest + "\n")
        os.replace(part, sidecar)
    finally:
        part.unlink(missing_ok=True)
    return digest


def cached_core(source: Path, cache: Path | None = None, *, retry: bool = False) -> Path:
    """The library of ``source`` in ``cache`` (default :func:`vargain.native.cache_dir`).

    Compiled (:func:`compile_core`) only if no library of the current digest is
    there; written under a temporary name and renamed, so concurrent builds are safe.
    The SHA-256 of the library's file is recorded beside it (:func:`write_digest`;
    for a library found without one, on first use here), and the run-time loader
    checks it before loading.
    A failed compilation leaves ``<library>.failed`` (the compiler's message) beside
    it, so that later builds of the same sources do not spend minutes failing again;
    ``retry=True`` (``vargain build --force``) compiles anyway.

    Raises
    ------
    CoreUnavailableError
        If it cannot be compiled (:class:`CoreCompileError` if the compiler failed,
        now or, without ``retry``, before).
    """
    cache = runtime.cache_dir() if cache is None else cache
    name = runtime.library_name(source)
    target = cache / name
    if target.is_file():
        if not digest_path(target).is_file():  # compiled before digests were recorded
            write_digest(target)
        return target
    cache.mkdir(parents=True, exist_ok=True)
    with exclusive(cache / f".{name}.lock"):  # one compiler per library, not one per build
        if target.is_file():  # another build compiled it while this one waited
            return target
        return _compile_into_cache(source, cache, name, target, retry=retry)


@contextlib.contextmanager
def exclusive(lock_path: Path) -> Iterator[None]:
    """Hold an advisory lock on ``lock_path`` (POSIX ``flock``; no lock elsewhere).

    Concurrent builds of one library (``vargain build`` twice, test workers) then
    compile it once: the others wait and take the library (the plant core: about a
    minute and 1.1 GB of compiler memory each).  The lock goes with the process.
    """
    try:
        import fcntl
    except ImportError:  # not POSIX: concurrent builds are still safe, only wasteful
        yield
        return
    with open(lock_path, "a") as handle:
        fcntl.flock(handle, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(handle, fcntl.LOCK_UN)


def _compile_into_cache(source: Path, cache: Path, name: str, target: Path, *, retry: bool) -> Path:
    failed = cache / f"{name}.failed"
    if failed.is_file() and not retry:
        raise CoreCompileError(
            f"{failed.read_text().strip()} (earlier attempt; delete {failed} or rebuild "
            "with --force to retry)"
        )
    part = cache / f".{name}.{os.getpid()}.{os.urandom(4).hex()}.part"
    try:
        compile_core(source, part)
        write_digest(part, digest_path(target))  # the digest first: never a library without
        os.replace(part, target)
    except CoreCompileError as exc:
        failed.write_text(str(exc) + "\n")
        raise
    finally:
        part.unlink(missing_ok=True)
    failed.unlink(missing_ok=True)
    return target


def compile_tree(
    package_roots: Iterable[Path], cache: Path | None = None, *, retry: bool = False
) -> dict[Path, Path | str]:
    """Compile (if needed) the cores of the given package folders into the cache
    (:func:`cached_core`).

    Returns
    -------
    dict
        Source -> its library, or the reason it is unavailable.
    """
    result: dict[Path, Path | str] = {}
    for root in package_roots:
        for source in core_sources(root):
            try:
                result[source] = cached_core(source, cache, retry=retry)
            except CoreUnavailableError as exc:
                result[source] = str(exc)
    return result
