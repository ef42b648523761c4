"""Every experiment of ``paper`` through vargain's master: standalone controllers and
references (and the pythonfmu plant) against the all-pythonfmu system.

Tolerances over the whole run: joint positions 1e-12 rad, torques 1e-9 N m.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from orchestrator.engine.master import simulate
from orchestrator.studies.experiments import load_experiment
from orchestrator.studies.runs import system_spec

pytestmark = [pytest.mark.fmu, pytest.mark.slow]

PAPER = load_experiment("paper").include


def closed_loop_differences(exp_name: str, fmu_dir: Path) -> dict[str, dict[str, float]]:
    """Per controller run: max |standalone - pythonfmu| of q (rad) and tau (N m)."""
    exp = load_experiment(exp_name)
    out: dict[str, dict[str, float]] = {}
    for run in exp.controllers:
        results = {}
        for kind in ("pythonfmu", "standalone"):
            spec = system_spec(exp, run.name, fmu_dir, fmu_kind=kind)
            results[kind] = simulate(spec, exp.stop_time)
        ref, alone = results["pythonfmu"], results["standalone"]
        assert ref.completed and alone.completed, (ref.error, alone.error)
        assert np.array_equal(ref.time, alone.time)
        diff = {}
        for group, prefix in (("q", "plant.q["), ("tau", "controller.tau[")):
            names = [n for n in ref.names if n.startswith(prefix)]
            diff[group] = max(float(np.max(np.abs(ref[n] - alone[n]))) for n in names)
        out[run.name] = diff
    return out


@pytest.mark.parametrize("exp_name", PAPER)
def test_every_paper_experiment_matches_the_pythonfmu_run(
    exp_name: str, fmu_dir: Path, standalone_dir: Path
) -> None:
    diffs = closed_loop_differences(exp_name, fmu_dir)
    for run, d in diffs.items():
        assert d["q"] <= 1e-12, (run, d)
        assert d["tau"] <= 1e-9, (run, d)
