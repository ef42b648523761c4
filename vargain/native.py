"""Run-time loader of the compiled cores (``native/*.c`` beside their Python).

A core's C source ships with its package; the FMU build compiles it to
``<source without suffix>.so`` beside it (tests compile the source tree's cores
with ``orchestrator.fmu_build.native.compile_tree_cores``).  :func:`load_library`
finds that prebuilt library and loads it with :mod:`ctypes` (independent of the
Python version running the FMU).  Nothing is ever compiled at run time: without
a library the caller keeps its Python path.  ``VARGAIN_NATIVE=0`` in the
environment forces the Python path everywhere.

Minimal version written for the SOF-PD and Table 3 cores (issue 17); the shared
loader of the plant core is meant to supersede it under the same name.
"""

from __future__ import annotations

import ctypes
import os
from pathlib import Path

#: Environment variable that disables every compiled core when set to ``0``.
ENV_SWITCH = "VARGAIN_NATIVE"

_LOADED: dict[Path, ctypes.CDLL | None] = {}


def native_enabled() -> bool:
    """False if ``VARGAIN_NATIVE=0`` (or ``false``/``off``/``no``) is set."""
    return os.environ.get(ENV_SWITCH, "1").strip().lower() not in ("0", "false", "off", "no")


def library_path(source: Path) -> Path:
    """Where the library compiled from ``source`` lives: ``<source without suffix>.so``."""
    return Path(source).with_suffix(".so")


def load_library(source: Path) -> ctypes.CDLL | None:
    """The prebuilt library of ``source``, or None (use the Python path).

    Parameters
    ----------
    source : pathlib.Path
        The core's C source (``.../native/sofpd_core.c``); the library is
        looked for beside it (:func:`library_path`).

    Returns
    -------
    ctypes.CDLL or None
        None if ``VARGAIN_NATIVE=0`` is set, or no library exists, or it cannot
        be loaded.  A library is loaded once per process (a rebuilt file is
        not reloaded); the switch is read at
        every call, so it can be changed between constructions of a core.
    """
    if not native_enabled():
        return None
    path = library_path(source).resolve()
    if path in _LOADED:
        return _LOADED[path]
    if not path.is_file():  # not remembered: a later build may provide it
        return None
    try:
        lib: ctypes.CDLL | None = ctypes.CDLL(str(path))
    except OSError:
        lib = None
    _LOADED[path] = lib
    return lib
