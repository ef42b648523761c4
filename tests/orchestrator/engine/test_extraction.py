"""Extracted FMU folders are shared within a process and removed when unused."""

from __future__ import annotations

import tempfile
from pathlib import Path

import pytest

from orchestrator.engine import extraction
from vargain.errors import ConfigurationError


@pytest.fixture(autouse=True)
def private_tmp(tmp_path: Path, monkeypatch) -> Path:
    """A temporary folder of this test's own, so that every leftover shows."""
    tmp = tmp_path / "tmp"
    tmp.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(tmp))
    return tmp


def _leftovers() -> set[str]:
    return {p.name for p in Path(tempfile.gettempdir()).iterdir()}


@pytest.mark.fmu
def test_a_run_leaves_no_extracted_folder(fmu_dir: Path) -> None:
    from orchestrator.engine.master import simulate
    from orchestrator.studies.experiments import load_experiment
    from orchestrator.studies.runs import system_spec

    spec = system_spec(load_experiment("sofpd-vs-pd"), "sofpd", fmu_dir)
    for _ in range(3):
        r = simulate(spec, stop_time=0.01)
        assert r.completed
        assert extraction.held() == {}
        assert _leftovers() == set()


@pytest.mark.fmu
def test_systems_alive_together_share_one_folder(fmu_dir: Path) -> None:
    from orchestrator.engine.master import System
    from orchestrator.studies.experiments import load_experiment
    from orchestrator.studies.runs import system_spec

    spec = system_spec(load_experiment("sofpd-vs-pd"), "sofpd", fmu_dir)
    with System(spec) as a:
        with System(spec) as b:
            assert a.fmus["plant"].unzipdir == b.fmus["plant"].unzipdir
            assert set(extraction.held().values()) == {2}
        assert set(extraction.held().values()) == {1}  # b closed, a still holds its folders
        assert Path(a.fmus["plant"].unzipdir).is_dir()
        assert a.run(0.01).completed
    assert extraction.held() == {}


@pytest.mark.fmu
def test_a_system_that_cannot_run_leaves_no_folder(fmu_dir: Path) -> None:
    from dataclasses import replace

    from orchestrator.engine.master import Connection, System
    from orchestrator.studies.experiments import load_experiment
    from orchestrator.studies.runs import system_spec

    spec = system_spec(load_experiment("sofpd-vs-pd"), "sofpd", fmu_dir)
    bad = replace(
        spec, connections=(*spec.connections, Connection("plant", "nope", "ctrl", "q[1]"))
    )
    with pytest.raises(ConfigurationError, match="nope"):
        System(bad)
    assert extraction.held() == {}
    assert _leftovers() == set()


@pytest.mark.fmu
def test_reextracting_reuses_the_loaded_binary(fmu_dir: Path) -> None:
    """Runs one after another load no new copy of the native libraries."""
    from orchestrator.engine.master import simulate
    from orchestrator.studies.experiments import load_experiment
    from orchestrator.studies.runs import system_spec

    def copies() -> int:
        with open("/proc/self/maps") as f:
            return len({line.split()[-1] for line in f if "libpythonfmu-export.so" in line})

    spec = system_spec(load_experiment("sofpd-vs-pd"), "sofpd", fmu_dir)
    simulate(spec, stop_time=0.01)
    n = copies()
    for _ in range(5):
        simulate(spec, stop_time=0.01)
    assert copies() == n


def _dead_pid() -> int:
    import subprocess
    import sys

    proc = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"],  # noqa: S603
                          capture_output=True, text=True, check=True)  # fmt: skip
    return int(proc.stdout)


def test_remove_stale_keeps_live_owners_and_removes_dead_ones(private_tmp: Path) -> None:
    """A folder is a live process's only if its pid lives *and* started at its start time."""
    pid, start = extraction.owner_tag().split("-")
    dead = _dead_pid()
    names = {
        f"vargain-{pid}-{start}-{'a' * 16}": True,  # this process
        f"vargain-{pid}-{start}-{'a' * 16}.x1y2": True,  # this process, being extracted
        f"vargain-{pid}-{int(start) + 1}-{'b' * 16}": False,  # its pid, reused: a dead owner
        f"vargain-{dead}-{start}-{'c' * 16}": False,  # a dead process
        f"vargain-{dead}-{'d' * 16}": False,  # an older vargain's name, a dead pid
        f"vargain-{pid}-{'e' * 16}": True,  # an older vargain's name, a live pid
        "vargain-other": True,  # not one of ours
    }
    for name in names:
        (private_tmp / name).mkdir()
    (private_tmp / f"vargain-{dead}-{start}-file").write_text("a file is never removed")
    removed = {p.name for p in extraction.remove_stale(private_tmp)}
    assert removed == {n for n, keep in names.items() if not keep}
    assert {p.name for p in private_tmp.iterdir()} == {
        *(n for n, keep in names.items() if keep),
        f"vargain-{dead}-{start}-file",
    }


def test_the_first_extraction_of_a_process_removes_dead_processes_folders(
    private_tmp: Path, tmp_path: Path, monkeypatch
) -> None:
    import zipfile

    fmu = tmp_path / "x.fmu"
    with zipfile.ZipFile(fmu, "w") as zf:
        zf.writestr("modelDescription.xml", "<x/>")
    stale = private_tmp / f"vargain-{_dead_pid()}-1-{'f' * 16}"
    stale.mkdir()
    monkeypatch.setattr(extraction, "_swept_pid", None)
    folder = extraction.acquire(fmu)
    try:
        assert not stale.exists()
        assert Path(folder).name.startswith(f"vargain-{extraction.owner_tag()}-")
    finally:
        extraction.release(folder)
