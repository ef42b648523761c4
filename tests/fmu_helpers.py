"""Helpers for tests that drive built vargain FMUs through fmpy's ``FMU2Slave``.

:func:`open_slave` instantiates an FMU with a *capturing* fmi2 logger (the way
``orchestrator.engine.master.LoadedFmu.instantiate`` does it), so a test can assert on
the messages an FMU logs.  The returned object is an ordinary
``fmpy.fmi2.FMU2Slave`` with a few attributes added:

``slave.log``
    list of ``(status, message)`` tuples received by the logger callback;
``slave.md``
    the parsed model description;
``slave.vrs``
    ``{variable name: value reference}``;
``slave.types``
    ``{variable name: FMI type name}``.

Everything here is independent of the vargain library code (only fmpy/ctypes).

pythonfmu caveat (see ``vargain/fmi_adapter.py``): after a call returns
``fmi2Fatal`` (an exception escaped the Python slave) the only legal and safe
call is ``fmi2FreeInstance``; :func:`free` therefore skips ``fmi2Terminate``
when told the instance is dead.
"""

from __future__ import annotations

import os
import shutil
import sys
import tempfile
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

_UNZIPDIRS: dict[str, str] = {}

#: fmi2Status codes.
OK, WARNING, DISCARD, ERROR, FATAL = 0, 1, 2, 3, 4


def unzipdir_of(path: str | Path) -> str:
    """Extract ``path`` once per session (cached) and return the folder."""
    from fmpy import extract

    key = str(Path(path).resolve())
    if key not in _UNZIPDIRS:
        _UNZIPDIRS[key] = extract(key)
    return _UNZIPDIRS[key]


def cleanup_unzipdirs() -> None:
    """Remove every folder created by :func:`unzipdir_of`."""
    for d in _UNZIPDIRS.values():
        shutil.rmtree(d, ignore_errors=True)
    _UNZIPDIRS.clear()


def read_md(path: str | Path) -> Any:
    """Model description of ``path`` (fmpy, unvalidated: validation is tested separately)."""
    from fmpy import read_model_description

    return read_model_description(str(path), validate=False)


def open_slave(
    path: str | Path,
    instance_name: str,
    *,
    unzipdir: str | None = None,
    logging_on: bool = True,
) -> Any:
    """Instantiate ``path`` as an ``FMU2Slave`` whose logger records every message."""
    from fmpy.fmi1 import calloc, free
    from fmpy.fmi2 import (
        FMU2Slave,
        fmi2CallbackAllocateMemoryTYPE,
        fmi2CallbackFreeMemoryTYPE,
        fmi2CallbackFunctions,
        fmi2CallbackLoggerTYPE,
    )

    md = read_md(path)
    unzipdir = unzipdir or unzipdir_of(path)
    log: list[tuple[int, str]] = []

    def logger(env: Any, instance: bytes, status: int, category: bytes, message: bytes) -> None:
        log.append((int(status), message.decode("utf-8", "replace")))

    cb = fmi2CallbackFunctions()
    cb.logger = fmi2CallbackLoggerTYPE(logger)
    cb.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
    cb.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
    slave = FMU2Slave(
        guid=md.guid,
        unzipDirectory=unzipdir,
        modelIdentifier=md.coSimulation.modelIdentifier,
        instanceName=instance_name,
    )
    slave.instantiate(callbacks=cb, loggingOn=logging_on)
    slave._vg_callbacks = cb  # keep the ctypes callbacks alive as long as the slave
    slave.log = log
    slave.md = md
    slave.vrs = {v.name: v.valueReference for v in md.modelVariables}
    slave.types = {v.name: v.type for v in md.modelVariables}
    slave.unzipdir = unzipdir
    return slave


def set_values(slave: Any, values: Mapping[str, Any]) -> None:
    """Set variables by name with the right FMI type."""
    for name, value in values.items():
        vr = [slave.vrs[name]]
        kind = slave.types[name]
        if kind == "Real":
            slave.setReal(vr, [float(value)])
        elif kind in ("Integer", "Enumeration"):
            slave.setInteger(vr, [int(value)])
        elif kind == "Boolean":
            slave.setBoolean(vr, [bool(value)])
        else:
            slave.setString(vr, [str(value)])


def set_reals(slave: Any, names: Sequence[str], values: Iterable[float]) -> None:
    """``fmi2SetReal`` of several variables at once."""
    slave.setReal([slave.vrs[n] for n in names], [float(v) for v in values])


def get_reals(slave: Any, names: Sequence[str]) -> np.ndarray:
    """``fmi2GetReal`` of several variables at once, as a float array."""
    return np.array(slave.getReal([slave.vrs[n] for n in names]), dtype=float)


def initialize(
    slave: Any, params: Mapping[str, Any] | None = None, *, start_time: float = 0.0
) -> None:
    """setupExperiment, enterInitializationMode, set ``params``, exitInitializationMode."""
    slave.setupExperiment(startTime=start_time)
    slave.enterInitializationMode()
    if params:
        set_values(slave, params)
    slave.exitInitializationMode()


def free(slave: Any, *, alive: bool = True) -> None:
    """Terminate (if ``alive``) and free the instance (always safe)."""
    if alive:
        try:
            slave.terminate()
        except Exception:  # noqa: BLE001, S110 - a failed terminate must not leak the instance
            pass
    slave.freeInstance()


def messages(slave: Any, min_status: int = ERROR) -> list[str]:
    """Logged messages with status >= ``min_status``."""
    return [m for s, m in slave.log if s >= min_status]


def names(base: str, n: int) -> list[str]:
    """Structured names ``base[1] ... base[n]``."""
    return [f"{base}[{i + 1}]" for i in range(n)]


def fresh_tmp_copy(path: str | Path) -> Path:
    """Copy an FMU into a new temporary folder (caller removes ``result.parent``)."""
    d = Path(tempfile.mkdtemp(prefix="vargain_fmu_copy_"))
    dest = d / Path(path).name
    shutil.copy2(path, dest)
    return dest


def init_must_fail(open_slave: Any, path: str | Path, params: dict, instance: str) -> list[str]:
    """Initialize with bad ``params``; assert the FMU refuses; return the logged errors.

    Accepts both adapter behaviours: ``fmi2ExitInitializationMode`` failing
    (pythonfmu: fmi2Fatal; then only ``fmi2FreeInstance`` is called), or
    returning with an ``fmi2Error`` message logged and every ``fmi2DoStep``
    discarded.
    """
    import pytest
    from fmpy.fmi1 import FMICallException

    s = open_slave(path, instance)
    s.setupExperiment(startTime=0.0)
    s.enterInitializationMode()
    set_values(s, params)
    try:
        s.exitInitializationMode()
    except FMICallException as exc:
        assert exc.status >= ERROR
        open_slave.dead(s)
    else:
        with pytest.raises(FMICallException) as info:
            s.doStep(0.0, 0.0025)
        assert info.value.status >= DISCARD
    msgs = messages(s)
    assert msgs, "no error logged"
    return msgs


# ---------------------------------------------------------------------- a C host
C_HOST_SOURCE = Path(__file__).resolve().parent / "data" / "fmi2_host.c"


def compile_c_host(where: Path) -> Path:
    """Compile ``tests/data/fmi2_host.c`` (skips the test without gcc)."""
    import shutil
    import subprocess

    import pytest

    from orchestrator.fmu_build import native

    if shutil.which("gcc") is None or not sys.platform.startswith("linux"):
        pytest.skip("needs gcc on Linux")
    exe = where / "fmi2_host"
    subprocess.run(
        [
            "gcc",
            "-O1",
            "-Wall",
            "-Werror",
            f"-I{native.fmi2_include_dir()}",
            "-o",
            str(exe),
            str(C_HOST_SOURCE),
            "-ldl",
        ],
        check=True,
    )
    return exe


def libpython() -> Path | None:
    """This interpreter's shared libpython, if it has one."""
    import sysconfig

    libdir, ldlib = sysconfig.get_config_var("LIBDIR"), sysconfig.get_config_var("LDLIBRARY")
    lib = Path(libdir or "") / (ldlib or "")
    return lib if lib.is_file() and ".so" in lib.name else None


def c_host_env(preload: bool = True) -> dict[str, str]:
    """Environment for the C host: this interpreter's sys.path, libpython preloaded."""
    import pytest

    env = {k: v for k, v in os.environ.items() if k != "LD_PRELOAD"}
    env["PYTHONPATH"] = os.pathsep.join(p for p in sys.path if p)
    if preload:
        lib = libpython()
        if lib is None:
            pytest.skip("this Python has no shared libpython to preload")
        env["LD_PRELOAD"] = str(lib)
    return env


def c_host_args(
    host: Path, fmu: Path, where: Path, steps: int = 400, step: float = 0.0025
) -> list[str]:
    """Extract ``fmu`` into ``where``; the C host's command line (prints every output)."""
    import zipfile

    from fmpy import read_model_description

    with zipfile.ZipFile(fmu) as zf:
        zf.extractall(where)
    md = read_model_description(str(fmu), validate=False)
    so = where / "binaries" / "linux64" / f"{md.coSimulation.modelIdentifier}.so"
    outputs = [str(v.valueReference) for v in md.modelVariables if v.causality == "output"]
    return [
        str(host),
        str(so),
        md.guid,
        (where / "resources").as_uri(),
        str(steps),
        repr(step),
        "--",
        *outputs,
    ]


def python_and_native(make: Any, monkeypatch: Any) -> tuple[Any, Any]:
    """``(make() on the Python path, make() with its compiled core)``.

    The first is built with ``VARGAIN_NATIVE=0``; asserts that the objects'
    ``native`` flags say so (the compiled one really uses its library).
    """
    with monkeypatch.context() as m:
        m.setenv("VARGAIN_NATIVE", "0")
        py = make()
    nat = make()
    assert not py.native and nat.native
    return py, nat
