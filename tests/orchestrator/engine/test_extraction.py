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
