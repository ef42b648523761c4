"""`vargain run FILE.ssp`: an exported SSP runs in our master with the same result."""

from __future__ import annotations

import pytest

from orchestrator.studies.experiments import load_experiment
from orchestrator.studies.runs import run_experiment, run_ssp

pytestmark = pytest.mark.fmu


def test_exported_ssp_reproduces_the_experiment_run(tmp_path, fmu_dir):
    from orchestrator.studies.ssp_export import export_ssp

    exp = load_experiment("sofpd-vs-pd")
    ssp = tmp_path / "sofpd.ssp"
    export_ssp(exp, "sofpd", ssp, fmu_dir)
    direct = run_experiment(exp, tmp_path / "direct", fmu_dir=fmu_dir, stop_time=1.0, plots=False)
    via_ssp = run_ssp(ssp, tmp_path / "ssp", stop_time=1.0)
    run = via_ssp["runs"]["sofpd"]
    assert run["completed"]
    assert run["l2"] == direct["runs"]["sofpd"]["l2"]
    assert run["l2_per_joint"] == direct["runs"]["sofpd"]["l2_per_joint"]
