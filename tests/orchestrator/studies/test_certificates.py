"""Each report carries the theory of its own run: Proposition 3.1 (SOF-PD) on the
run's gain bounds beside the measured error; a bound changed so that an
assumption fails is reported as failing."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from orchestrator.analysis.sofpd_certificate import PAPER_SOFPD_INPUTS, sofpd_alpha_bounds
from orchestrator.analysis.sofpd_search import sofpd_best_alpha
from orchestrator.studies.certificates import bound_experiment_main, run_certificate
from orchestrator.studies.experiments import load_experiment
from orchestrator.studies.report import certificate_lines
from orchestrator.studies.runs import run_experiment


def _with_params(exp, run, **params):
    ctrls = tuple(
        dataclasses.replace(c, parameters={**c.parameters, **params}) if c.name == run else c
        for c in exp.controllers
    )
    return dataclasses.replace(exp, controllers=ctrls)


def _trace(value: float) -> dict:
    t = np.linspace(0.0, 20.0, 801)
    return {"t": t, "e": np.full((801, 2), value), "de": np.zeros((801, 2))}


def test_the_certificate_is_that_of_the_runs_own_bounds() -> None:
    exp = load_experiment("sofpd-table7")
    c = run_certificate(exp, "sofpd_t7", _trace(0.01), constants="paper")
    assert c["parameters"]["k_pu"] == 3500.0
    oracle = sofpd_best_alpha(dataclasses.replace(PAPER_SOFPD_INPUTS, k_pu=3500.0))
    assert c["alpha"] == oracle.alpha and c["ultimate_bound"] == oracle.ultimate_bound
    assert c["holds"] is oracle.feasible
    assert c["measured"]["value"] == pytest.approx(0.01 * np.sqrt(2))
    assert c["measured"]["quantity"] == "max ||(q~, dq~)|| for t >= 2 s"
    assert c["inside"] is True
    assert [d["parameter"] for d in c["derived"]] == ["scale_kp", "scale_kv"]


def test_a_bound_that_breaks_an_assumption_is_reported_as_failing() -> None:
    exp = _with_params(load_experiment("sofpd-table7"), "sofpd_t7", k_vl=0.1)
    d2 = sofpd_alpha_bounds(PAPER_SOFPD_INPUTS)[3]
    assert 0.1 < d2  # the oracle: k_vl <= d2 leaves no alpha in (27)
    c = run_certificate(exp, "sofpd_t7", _trace(0.01), constants="paper")
    (kvl,) = [ch for ch in c["checks"] if ch["name"].startswith("k_vl > d2")]
    assert kvl["holds"] is False and c["holds"] is False and c["ultimate_bound"] is None
    text = "\n".join(certificate_lines({"sofpd_t7": c}))
    assert "Verdict: **a condition fails**" in text
    assert (
        "| k_vl > d2 = k_c ‖dqd‖_M (alpha_2 of (19) > 0) | **no** | k_vl = 0.1, d2 = 0.133896 |"
        in text
    )
    assert "(no bound to compare with)" in text


def test_a_gain_outside_its_bounds_fails_assumption_3_1() -> None:
    exp = load_experiment("sofpd-table7")
    metrics = {"kp_range": [[150.0, 3600.0], [150.0, 900.0]], "kv_range": [[10.0, 15.0]] * 2}
    c = run_certificate(exp, "sofpd_t7", None, metrics, constants="paper")
    (kp,) = [ch for ch in c["checks"] if "every kp" in ch["name"]]
    assert kp["holds"] is False and c["holds"] is False


def test_bound_sofpd_experiment_prints_each_runs_certificate(capsys) -> None:
    argv = ["--experiment", "sofpd-table7", "--run", "sofpd_t7", "--paper-constants", "--json"]
    assert bound_experiment_main("sofpd", argv) == 0
    out = json.loads(capsys.readouterr().out)
    assert list(out) == ["sofpd_t7"] and out["sofpd_t7"]["parameters"]["k_pu"] == 3500.0
    assert bound_experiment_main("sofpd", ["--experiment", "sofpd-table7", "--run", "pd"]) == 2
    assert "is not a SOF-PD run" in capsys.readouterr().err


@pytest.mark.fmu
@pytest.mark.slow
def test_vargain_run_reports_the_failing_assumption(tmp_path, fmu_dir) -> None:
    exp = _with_params(load_experiment("sofpd-table7"), "sofpd_t7", k_vl=0.05)
    exp = dataclasses.replace(exp, controllers=(exp.controller("sofpd_t7"),), claims=())
    s = run_experiment(exp, tmp_path, fmu_dir=fmu_dir, stop_time=2.5, plots=True)
    cert = s["certificates"]["sofpd_t7"]
    assert cert["holds"] is False and cert["measured"]["value"] > 0
    report = (tmp_path / "report.md").read_text()
    assert "### `sofpd_t7`: SOF-PD, Proposition 3.1 (seed 000)" in report
    assert "Verdict: **a condition fails**" in report
    assert "| k_vl > d2 = k_c ‖dqd‖_M (alpha_2 of (19) > 0) | **no** | k_vl = 0.05, d2 = " in report
