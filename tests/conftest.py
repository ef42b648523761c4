"""Session fixtures shared by the FMU integration tests.

``fmu_dir`` builds every FMU of both kinds once per test run
(``orchestrator.fmu_build.build_all`` and ``build_all_standalone`` with ``force=True``)
into a temporary folder; under pytest-xdist (``-n``) the workers share one build, made
by the first worker that needs it while the others wait.  Tests that need no FMU run
first (:func:`pytest_collection_modifyitems`), so that the build overlaps with them.
``open_slave`` instantiates an FMU with a capturing logger and frees it at teardown.
The helpers themselves live in ``tests/fmu_helpers.py`` (importable from any test
folder: this file puts ``tests/`` on ``sys.path``).
"""

from __future__ import annotations

import os
import shutil
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

# Import the real packages first: tests/vargain, tests/plant_fmu, ... are folders
# without __init__.py and would otherwise be found as namespace packages once
# tests/ is on sys.path (the editable-install finder comes after PathFinder).
import controller_fmu  # noqa: E402, F401
import orchestrator  # noqa: E402, F401
import plant_fmu  # noqa: E402, F401
import vargain  # noqa: E402, F401

_TESTS = str(Path(__file__).resolve().parent)
if _TESTS not in sys.path:
    sys.path.append(_TESTS)

import fmu_helpers  # noqa: E402


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    """Tests without built FMUs first (a stable sort: file order otherwise kept)."""

    def needs_fmus(item: pytest.Item) -> bool:
        marked = any(item.get_closest_marker(m) for m in ("fmu", "hostile"))
        return marked or "fmu_dir" in getattr(item, "fixturenames", ())

    items.sort(key=needs_fmus)


def _build_every_fmu(out: Path) -> None:
    from orchestrator.fmu_build import build_all

    build_all(out, force=True)
    if shutil.which("gcc") is not None and sys.platform.startswith("linux"):
        from orchestrator.fmu_build.standalone import build_all_standalone

        build_all_standalone(out, force=True)


@pytest.fixture(scope="session")
def fmu_dir(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Path]:
    """Folder holding every freshly built FMU: ``<name>.fmu`` and ``standalone/<name>.fmu``
    (the standalone ones where gcc is available)."""
    if os.environ.get("PYTEST_XDIST_WORKER") is None:
        out = tmp_path_factory.mktemp("fmus")
        _build_every_fmu(out)
    else:  # one build for all workers, in the folder they share
        shared = tmp_path_factory.getbasetemp().parent
        out, complete = shared / "fmus", shared / "fmus.complete"
        from orchestrator.fmu_build.native import exclusive

        with exclusive(shared / "fmus.lock"):
            if not complete.is_file():
                shutil.rmtree(out, ignore_errors=True)
                out.mkdir()
                _build_every_fmu(out)
                complete.touch()
    yield out
    fmu_helpers.cleanup_unzipdirs()


@pytest.fixture
def open_slave():
    """``open_slave(path, instance_name, **kw)`` -> FMU2Slave; freed at teardown.

    Instances a test frees itself (``fmu_helpers.free``) must be reported with
    ``open_slave.forget(slave)``; instances that returned fmi2Fatal with
    ``open_slave.dead(slave)`` (then only ``fmi2FreeInstance`` is called).
    """
    opened: list[list] = []

    def _open(path, instance_name, **kw):
        slave = fmu_helpers.open_slave(path, instance_name, **kw)
        opened.append([slave, True])
        return slave

    def _forget(slave):
        opened[:] = [e for e in opened if e[0] is not slave]

    def _dead(slave):
        for e in opened:
            if e[0] is slave:
                e[1] = False

    _open.forget = _forget
    _open.dead = _dead
    yield _open
    for slave, alive in reversed(opened):
        if alive:
            try:
                slave.terminate()
            except Exception:  # noqa: BLE001, S110 - teardown is best effort
                pass
        slave.freeInstance()


@pytest.fixture(scope="session")
def native_cores() -> list[Path]:
    """Compile the source tree's C cores (the laws, the references) into the native cache.

    :func:`vargain.native.load_library` finds them there
    (:func:`vargain.native.cache_dir`, git-ignored).  Skips the test where they
    cannot be compiled (no C compiler).
    """
    from orchestrator.fmu_build.native import compile_tree

    root = Path(__file__).resolve().parent.parent
    built = compile_tree([root / "controller_fmu", root / "reference_fmu"])
    missing = {src.name: why for src, why in built.items() if not isinstance(why, Path)}
    if missing:
        pytest.skip(f"compiled cores unavailable: {missing}")
    from controller_fmu.laws import laws_native, sofpd_native
    from reference_fmu import circle_native, table3_native

    # compiled but not usable (a symbol not exported, an ABI mismatch) is a bug, not a skip
    for binding in (sofpd_native, laws_native, table3_native, circle_native):
        assert binding.available(), f"built {built} but {binding.SOURCE.name} does not load"
    return sorted(built.values())
