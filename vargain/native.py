"""Runtime loader of the prebuilt native accelerators (compiled C/C++ cores).

Some pure-Python hot paths have a compiled twin: a C or C++ source in a ``native/``
folder beside the Python module it accelerates (``plant_fmu/native/plant_core.cpp``
for :class:`plant_fmu.plant.PlantCore`).  The Python code stays the reference; the
compiled library is an optional accelerator, used when it exists and loads.

This module only *finds, checks and loads* libraries; it never compiles (compilation
is host tooling, :func:`orchestrator.fmu_build.native.compile_core`, run by
``vargain build``).  A library is named after its source and the digest of that
source (:func:`library_name`), so a library built from other sources is never
loaded, and it is loaded only if the SHA-256 of its file equals a digest recorded
when it was built (a truncated or altered library is refused with one
``RuntimeWarning`` naming it, and the Python path runs):

* inside an FMU (a ``vargain_build.json`` build record above the source, in the
  FMU's ``resources/``): only the library beside the source, with the digest the
  record lists under ``native_sha256``.  Libraries outside the FMU's ``resources/``
  are never loaded unless ``VARGAIN_NATIVE_OUTSIDE_FMU=1`` is set; then the cache
  folder is tried too (with its own recorded digests);
* elsewhere (the source tree: unit tests, benchmarks): beside the source, then the
  cache folder :func:`cache_dir`, each library with its digest in the sidecar file
  ``<library>.sha256`` that the build tooling writes beside it.

``VARGAIN_NATIVE=0`` in the environment disables every accelerator (the Python
paths run): for comparisons and tests.  Importing this module is cheap (standard
library only) and safe inside an FMU.
"""

from __future__ import annotations

import ctypes
import hashlib
import json
import os
import sys
import warnings
from pathlib import Path

__all__ = [
    "BUILD_RECORD",
    "DECLARATION_SUFFIX",
    "DIGEST_SUFFIX",
    "ENV_CACHE",
    "ENV_OUTSIDE_FMU",
    "ENV_SWITCH",
    "cache_dir",
    "enabled",
    "file_sha256",
    "library_name",
    "load_library",
    "source_digest",
    "take_refusals",
]

#: Environment variable that disables the native accelerators when set to ``0``.
ENV_SWITCH = "VARGAIN_NATIVE"
#: Environment variable naming the cache folder of compiled libraries.
ENV_CACHE = "VARGAIN_NATIVE_CACHE"
#: Suffix of a source's optional build declaration (``<stem>.build.toml`` beside it):
#: include folders, defines and libraries it needs (read by the build tooling only;
#: part of the digest).
DECLARATION_SUFFIX = ".build.toml"

#: Environment variable that lets an FMU load libraries from outside its ``resources/``
#: (the cache folder) when set to ``1``.
ENV_OUTSIDE_FMU = "VARGAIN_NATIVE_OUTSIDE_FMU"
#: The FMU's build record (in its ``resources/``): ``native_sha256`` maps each shipped
#: library (path relative to ``resources/``) to the SHA-256 of its file.
BUILD_RECORD = "vargain_build.json"
#: Suffix of the sidecar file beside a library outside an FMU (``<library>.sha256``):
#: the SHA-256 of the library, written when it was compiled.
DIGEST_SUFFIX = ".sha256"

_DIGEST_CHARS = 16


def enabled() -> bool:
    """False when ``VARGAIN_NATIVE=0`` (or ``false``/``no``/``off``) is set."""
    return os.environ.get(ENV_SWITCH, "1").strip().lower() not in ("0", "false", "no", "off")


def declaration_path(source: Path) -> Path:
    """The build declaration of ``source`` (``<stem>.build.toml``; it may not exist)."""
    return source.with_name(source.stem + DECLARATION_SUFFIX)


def source_digest(source: str | Path) -> str:
    """Digest of a native source and its build declaration (16 hex characters).

    Parameters
    ----------
    source : str or pathlib.Path
        The C or C++ file.

    Returns
    -------
    str
        The first 16 hex digits of SHA-256 over the platform tag, the source's name
        and bytes, its declaration's bytes (if any) and the names and bytes of the
        headers beside it (``*.h``: a changed header is a new library).
    """
    source = Path(source)
    h = hashlib.sha256()
    h.update(f"{sys.platform}-{os.uname().machine if hasattr(os, 'uname') else ''}".encode())
    h.update(source.name.encode())
    h.update(source.read_bytes())
    decl = declaration_path(source)
    if decl.is_file():
        h.update(decl.read_bytes())
    for header in sorted(source.parent.glob("*.h")):
        h.update(header.name.encode())
        h.update(header.read_bytes())
    return h.hexdigest()[:_DIGEST_CHARS]


def library_name(source: str | Path) -> str:
    """File name of the compiled library of ``source``: ``<stem>.<digest>.so``."""
    source = Path(source)
    return f"{source.stem}.{source_digest(source)}.so"


def cache_dir() -> Path:
    """Folder of the libraries compiled for the source tree.

    ``$VARGAIN_NATIVE_CACHE`` if set, else ``build/native/`` in the project root when
    this module is part of a source checkout (the folder holding ``pyproject.toml``;
    ``build/`` is git-ignored), else ``~/.cache/vargain/native``.
    """
    env = os.environ.get(ENV_CACHE)
    if env:
        return Path(env)
    root = Path(__file__).resolve().parent.parent
    if (root / "pyproject.toml").is_file():
        return root / "build" / "native"
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "vargain" / "native"


def file_sha256(path: str | Path) -> str:
    """SHA-256 (hex) of a file's bytes."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _truthy(name: str) -> bool:
    return os.environ.get(name, "").strip().lower() in ("1", "true", "yes", "on")


def fmu_record(source: str | Path) -> tuple[Path, dict] | None:
    """``(resources folder, build record)`` of the FMU that ships ``source``, or None.

    The record is the nearest ``vargain_build.json`` in a folder above the source
    (an FMU's ``resources/``); the source tree has none.  An unreadable record is
    an empty one (nothing is then loaded from that FMU).
    """
    for folder in Path(source).resolve().parents:
        record = folder / BUILD_RECORD
        if record.is_file():
            try:
                data = json.loads(record.read_text(encoding="utf-8"))
            except (OSError, ValueError):
                data = {}
            return folder, data if isinstance(data, dict) else {}
    return None


def _sidecar_digest(library: Path) -> str | None:
    try:
        return library.with_name(library.name + DIGEST_SUFFIX).read_text().strip() or None
    except OSError:
        return None


def candidates(source: str | Path) -> list[tuple[Path, str | None]]:
    """Where the library of ``source`` may be loaded from, with its recorded digest.

    Returns
    -------
    list of (pathlib.Path, str or None)
        Library paths in the order they are tried, each with the SHA-256 recorded
        for it (None: nothing recorded, so it is not loaded).  See the module
        docstring for the rules inside and outside an FMU.
    """
    source = Path(source)
    name = library_name(source)
    found = fmu_record(source)
    if found is not None:
        resources, record = found
        beside = source.parent / name
        try:
            rel = beside.resolve().relative_to(resources).as_posix()
        except ValueError:
            rel = ""
        digests = record.get("native_sha256")
        digest = digests.get(rel) if isinstance(digests, dict) else None
        out = [(beside, digest if isinstance(digest, str) else None)]
        if _truthy(ENV_OUTSIDE_FMU):
            cached = cache_dir() / name
            out.append((cached, _sidecar_digest(cached)))
        return out
    return [
        (folder / name, _sidecar_digest(folder / name)) for folder in (source.parent, cache_dir())
    ]


#: Libraries already checked in this process: path -> (file identity, digest).
_checked: dict[Path, tuple[tuple[int, int, int, int], str]] = {}
#: Libraries refused in this process (one warning each).
_refused: set[Path] = set()


#: Refusal messages not yet taken by :func:`take_refusals`.
_pending: list[str] = []


def take_refusals() -> list[str]:
    """The messages of the libraries refused since the last call (for an FMU's logger).

    Each refusal is also a ``RuntimeWarning``; an FMU adapter logs these messages
    as ``fmi2Warning`` so that the host's logger sees them.
    """
    taken = list(_pending)
    _pending.clear()
    return taken


def _refuse(path: Path, why: str) -> None:
    if path not in _refused:
        _refused.add(path)
        message = (
            f"not loading the compiled core {path}: {why}; the Python path runs (same "
            "results, slower). Rebuild it with `vargain build --force`."
        )
        _pending.append(message)
        warnings.warn(message, RuntimeWarning, stacklevel=3)


def verified(path: Path, digest: str | None) -> bool:
    """True if the file ``path`` exists and its SHA-256 is ``digest`` (else a warning).

    A missing file is no library (no warning); a file without a recorded digest, or
    whose bytes do not match it, is refused with one ``RuntimeWarning`` per file.
    """
    try:
        st = path.stat()
    except OSError:
        return False
    if digest is None:
        _refuse(path, "no digest was recorded for it when it was built")
        return False
    ident = (st.st_dev, st.st_ino, st.st_size, st.st_mtime_ns)
    seen = _checked.get(path)
    if seen is not None and seen == (ident, digest):
        return True
    try:
        actual = file_sha256(path)
    except OSError as exc:
        _refuse(path, f"it cannot be read ({exc})")
        return False
    if actual != digest:
        _refuse(
            path, f"its SHA-256 is {actual}, the build recorded {digest} (truncated or altered)"
        )
        return False
    _checked[path] = (ident, digest)
    return True


def find_library(source: str | Path) -> Path | None:
    """The prebuilt, digest-checked library of ``source`` (:func:`candidates`), or None."""
    try:
        tried = candidates(source)
    except OSError:
        return None
    for path, digest in tried:
        if verified(path, digest):
            return path
    return None


def load_library(source: str | Path) -> ctypes.CDLL | None:
    """Load the prebuilt library of ``source`` with :mod:`ctypes`, or return None.

    None when accelerators are disabled (:func:`enabled`), when no library built
    from the current ``source`` with a matching recorded digest exists
    (:func:`find_library`), or when loading it fails (wrong platform, missing
    dependency): the caller then runs its Python path.

    Parameters
    ----------
    source : str or pathlib.Path
        The C or C++ source the library was compiled from.

    Returns
    -------
    ctypes.CDLL or None
    """
    if not enabled():
        return None
    path = find_library(source)
    if path is None:
        return None
    try:
        return ctypes.CDLL(str(shared_copy(path, _checked[path][1])))
    except OSError:
        return None


def shared_copy(path: Path, digest: str) -> Path:
    """The copy of the verified library ``path`` that every FMU of the process loads.

    A library stays mapped until the process exits (ctypes never unloads one), and
    each extraction of an FMU is a new folder: loading every extraction's own file
    would map the same bytes again per ``fmpy.simulate_fmu`` call (1.1 MB for the
    plant core).  The library is therefore loaded from a per-user copy named by its
    SHA-256, ``$XDG_CACHE_HOME/vargain/cores/<sha256>.so`` (default ``~/.cache``),
    written atomically and checked against ``digest`` before every load, so the
    process maps each distinct library once.  Where the copy cannot be written,
    ``path`` itself is loaded.
    """
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    target = Path(base) / "vargain" / "cores" / f"{digest}{path.suffix}"
    try:
        if target.is_file() and file_sha256(target) == digest:
            return target
        target.parent.mkdir(parents=True, exist_ok=True)
        tmp = target.with_name(f".{target.name}.{os.getpid()}.tmp")
        tmp.write_bytes(path.read_bytes())
        os.replace(tmp, target)
    except OSError:
        return path
    return target if file_sha256(target) == digest else path
