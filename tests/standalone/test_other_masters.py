"""The standalone FMUs in masters that are not ours: libcosim and an FMU container.

libcosim (its fixed-step algorithm, in a child process) runs the system with
the standalone controller and reference and gives our master's jacobi mode; an
FMU container made by fmu-manipulation-toolbox from the standalone FMUs, run
by fmpy, gives the container made from the pythonfmu FMUs.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from orchestrator.engine import interop
from orchestrator.engine.master import simulate
from orchestrator.studies.experiments import load_experiment
from orchestrator.studies.runs import system_spec

pytestmark = [pytest.mark.fmu, pytest.mark.interop]

STOP = 2.0
CASES = [("sofpd-vs-pd", "sofpd"), ("regulation", "sinhv")]


def _q_diff(a, b) -> float:
    names = [n for n in a.names if n.startswith("plant.q[")]
    return max(interop.max_abs_diff(a, b, names).values())


@pytest.mark.parametrize(("experiment", "run"), CASES)
def test_libcosim_runs_the_standalone_system_as_our_master(
    experiment: str, run: str, fmu_dir: Path, standalone_dir: Path
) -> None:
    pytest.importorskip("libcosimpy")
    spec = system_spec(
        load_experiment(experiment), run, fmu_dir, mode="jacobi", fmu_kind="standalone"
    )
    assert "standalone" in str(spec.components[2].fmu)
    ours = simulate(spec, STOP)
    theirs = interop.run_isolated("run_libcosim_spec", spec, STOP).value
    assert theirs.names == ours.names and len(theirs.time) == len(ours.time)
    assert _q_diff(theirs, ours) <= 1e-12


@pytest.mark.parametrize(("experiment", "run"), CASES)
def test_an_fmu_container_of_standalone_fmus_gives_the_pythonfmu_containers_results(
    experiment: str, run: str, fmu_dir: Path, standalone_dir: Path, tmp_path: Path
) -> None:
    pytest.importorskip("fmu_manipulation_toolbox")
    exp = load_experiment(experiment)
    results = {}
    for kind in ("pythonfmu", "standalone"):
        spec = system_spec(exp, run, fmu_dir, fmu_kind=kind)
        fmu = interop.build_container(spec, tmp_path / f"{kind}.fmu")
        results[kind] = interop.run_container_fmpy(
            spec, STOP, output_interval=spec.step_size, container=fmu
        )
    ref, alone = results["pythonfmu"], results["standalone"]
    np.testing.assert_array_equal(ref.time, alone.time)
    assert _q_diff(alone, ref) <= 1e-12
