"""Derived, not typed: the SOF-PD scalings from the formulas of docs/controllers.md,
scale_kp = 2/k_pu from each run's bounds, and claims that read a run's bounds."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from controller_fmu.laws.sofpd import DQD_MAX, K_PU, T_PAPER, TABLE3_A, SofpdParams
from orchestrator.batch.spec import expand, sweep_from_dict
from orchestrator.studies.claims import check_claims
from orchestrator.studies.experiments import load_experiment
from orchestrator.studies.parameters import complete, derivation_checks, law_of, run_parameters
from orchestrator.studies.robots import link_lengths
from reference_fmu.references import CircleParams, Table3Params, Table3Trajectory


def test_the_default_scalings_are_the_documented_formulas_unrounded() -> None:
    p = SofpdParams.default(2)
    # oracle: the formulas as docs/controllers.md prints them, from the paper's numbers
    assert p.scale_e == pytest.approx((6 / 0.7854, 6 / 0.0872), rel=1e-15)
    assert p.scale_de_i == p.scale_de_f == pytest.approx((6 / (0.3985 * 0.0025),) * 2, rel=1e-15)
    assert p.scale_kp == 2 / 1100 and p.scale_kv == 2 / 15
    assert p.scale_e[0] != 7.64 and p.scale_de_i[0] != 6000.0  # not the rounded values


def test_the_scalings_constants_are_those_of_table3_and_its_trajectory() -> None:
    assert Table3Params().a == TABLE3_A
    assert T_PAPER == 0.0025
    sup = Table3Trajectory().maxima(horizon=20.0, definition="sup").dqd_max
    assert round(sup, 4) == DQD_MAX  # the printed ||dq_d||_M is the rounded sup norm


def test_scale_kp_follows_the_runs_k_pu_unless_set() -> None:
    exp = load_experiment("sofpd-table7")
    assert "scale_kp" not in exp.controller("sofpd_t7").parameters
    p = run_parameters(exp, "sofpd_t7")
    assert p["k_pu"] == 3500.0 and p["scale_kp"] == 2 / 3500
    assert run_parameters(exp, "sofpd")["scale_kp"] == 2 / K_PU
    assert complete("sofpd2", {"k_pu": 2000.0})["scale_kp"] == 2 / 2000
    assert complete("sofpd2", {"k_pu": 2000.0, "scale_kp": 0.004})["scale_kp"] == 0.004
    assert complete("pd2", {"Kp[1]": 1.0}) == {"Kp[1]": 1.0}
    assert law_of("/tmp/x/sofpd3.fmu") == ("sofpd", 3) and law_of("plant_cicese2") is None


def test_a_set_scale_kp_that_disagrees_is_reported_with_both_values() -> None:
    (kp, kv) = derivation_checks("sofpd2", {"k_pu": 3500.0, "scale_kp": 2 / 1100})
    assert kp == {
        "parameter": "scale_kp",
        "rule": "2/k_pu",
        "derived": 2 / 3500,
        "value": 2 / 1100,
        "set": True,
        "agrees": False,
    }
    assert kv["set"] is False and kv["agrees"] is True and kv["value"] == 2 / 15


def test_a_swept_k_pu_carries_its_scale_kp_along() -> None:
    spec = sweep_from_dict(
        {
            "name": "kpu",
            "experiment": "sofpd-table7",
            "runs": ["sofpd", "pd"],
            "parameters": [{"target": "controller.k_pu", "values": [2000.0]}],
        }
    )
    by_run = {r["run"]: r["overrides"]["controller"] for r in expand(spec)}
    assert by_run["sofpd"] == {"k_pu": 2000.0, "scale_kp": 2 / 2000}


def test_gains_within_reads_the_runs_bounds() -> None:
    exp = load_experiment("sofpd-table7")
    claim = next(c for c in exp.claims if c.kind == "gains_within")
    assert "kp" not in claim.args
    rng = [[150.0, 3400.0], [150.0, 1200.0]]
    runs = {"sofpd_t7": {"kp_range": rng, "kv_range": [[10.0, 15.0]] * 2}}
    (v,) = check_claims(dataclasses.replace(exp, claims=(claim,)), runs)
    assert v["reproduced"] and "in [150.0, 3500.0]" in v["detail"]
    rng[0][1] = 3600.0
    (v,) = check_claims(dataclasses.replace(exp, claims=(claim,)), runs)
    assert not v["reproduced"]


def test_gain_max_above_reads_the_other_runs_bound() -> None:
    exp = load_experiment("sofpd-table7")
    claim = next(c for c in exp.claims if c.kind == "gain_max_above")
    one = dataclasses.replace(exp, claims=(claim,))
    for top, ok in ((1101.0, True), (1100.0, False)):
        runs = {"sofpd_t7": {"kp_range": [[150.0, top], [150.0, float(np.float64(900))]]}}
        (v,) = check_claims(one, runs)
        assert (
            v["reproduced"] is ok and "threshold 1100, the kp upper bound of sofpd" in v["detail"]
        )


def test_the_circle_references_link_lengths_are_the_urdfs() -> None:
    """The reference FMU cannot read the URDF (its closure excludes robot_models):
    its default link lengths must be those of the robot the circle runs on."""
    exp = load_experiment("circle")
    p = CircleParams()
    assert (p.l1, p.l2) == link_lengths(exp.robot) == link_lengths("cicese2")
