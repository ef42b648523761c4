"""Runtime loader of the prebuilt native accelerators (compiled C/C++ cores).

Some pure-Python hot paths have a compiled twin: a C or C++ source in a ``native/``
folder beside the Python module it accelerates (``plant_fmu/native/plant_core.cpp``
for :class:`plant_fmu.plant.PlantCore`).  The Python code stays the reference; the
compiled library is an optional accelerator, used when it exists and loads.

This module only *finds and loads* libraries; it never compiles (compilation is
host tooling, :func:`orchestrator.fmu_build.native.compile_core`, run by
``vargain build``).  A library is named after its source and the digest of that
source (:func:`library_name`), so a library built from other sources is never
loaded.  It is looked for

1. beside the source (``<source dir>/<stem>.<digest>.so``): where ``vargain build``
   puts it in an FMU's ``resources/``, next to the shipped source;
2. in the cache folder :func:`cache_dir` (``vargain build`` and the test fixtures
   compile the cores of the source tree there).

``VARGAIN_NATIVE=0`` in the environment disables every accelerator (the Python
paths run): for comparisons and tests.  Importing this module is cheap (standard
library only) and safe inside an FMU.
"""

from __future__ import annotations

import ctypes
import hashlib
import os
import sys
from pathlib import Path

__all__ = [
    "DECLARATION_SUFFIX",
    "ENV_CACHE",
    "ENV_SWITCH",
    "cache_dir",
    "enabled",
    "library_name",
    "load_library",
    "source_digest",
]

#: Environment variable that disables the native accelerators when set to ``0``.
ENV_SWITCH = "VARGAIN_NATIVE"
#: Environment variable naming the cache folder of compiled libraries.
ENV_CACHE = "VARGAIN_NATIVE_CACHE"
#: Suffix of a source's optional build declaration (``<stem>.build.toml`` beside it):
#: include folders, defines and libraries it needs (read by the build tooling only;
#: part of the digest).
DECLARATION_SUFFIX = ".build.toml"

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
        and bytes, and its declaration's bytes (if any).
    """
    source = Path(source)
    h = hashlib.sha256()
    h.update(f"{sys.platform}-{os.uname().machine if hasattr(os, 'uname') else ''}".encode())
    h.update(source.name.encode())
    h.update(source.read_bytes())
    decl = declaration_path(source)
    if decl.is_file():
        h.update(decl.read_bytes())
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


def find_library(source: str | Path) -> Path | None:
    """The prebuilt library of ``source`` (beside it, else in :func:`cache_dir`), or None."""
    source = Path(source)
    try:
        name = library_name(source)
    except OSError:
        return None
    for folder in (source.parent, cache_dir()):
        path = folder / name
        if path.is_file():
            return path
    return None


def load_library(source: str | Path) -> ctypes.CDLL | None:
    """Load the prebuilt library of ``source`` with :mod:`ctypes`, or return None.

    None when accelerators are disabled (:func:`enabled`), when no library built
    from the current ``source`` exists, or when loading it fails (wrong platform,
    missing dependency): the caller then runs its Python path.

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
        return ctypes.CDLL(str(path))
    except OSError:
        return None
