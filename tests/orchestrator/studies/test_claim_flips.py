"""Every paper claim can fail: each verdict flips on a deliberately wrong result.

Two layers:

* fast: every claim of every shipped experiment is evaluated on the metrics
  recorded from a full ``vargain run paper`` (``tests/data/claims/*.json``),
  then on a copy perturbed so that the claim's statement is false (or true, for
  a claim the model does not reproduce) -- e.g. the gain clip removed, a torque
  above its limit, the L2 order swapped, a printed number hit exactly -- and the
  verdict must flip.  This tests that each claim reads the metric it names and
  that its tolerance is finite;
* slow: at least one claim of every kind is re-run on the real FMUs with a
  wrong variant (the other eq. (33) reading, frozen SOF-PD gains, Table 4 bounds
  on the Table 7 run, ...) and the verdict of the shipped variant flips.
"""

from __future__ import annotations

import copy
import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

from orchestrator.studies.claims import _bounds, _l2_of, _quantity, check_claims
from orchestrator.studies.experiments import ControllerRun, load_experiment
from orchestrator.studies.runs import run_experiment

DATA = Path(__file__).resolve().parents[2] / "data" / "claims"
EXPERIMENTS = ["sofpd-vs-pd", "sofpd-table7", "regulation", "circle"]


def _recorded(name: str) -> dict:
    return json.loads((DATA / f"{name}.json").read_text())["runs"]


def _set_l2(m: dict, window: str, value: float) -> None:
    """Scale a run's error so that its L2 over ``window`` becomes ``value``."""
    old = _l2_of(m, window, False)
    k = value / old
    if window == "whole":
        m["l2"] = value
        m["l2_per_joint"] = [x * k for x in m["l2_per_joint"]]
    else:
        w = m["l2_windows"][window]
        w["l2"] = value
        w["l2_per_joint"] = [x * k for x in w["l2_per_joint"]]


def _args(exp, claim) -> dict:
    """The claim's arguments with the bounds it reads from the runs' parameters filled in."""
    a = dict(claim.args)
    if claim.kind == "gains_within":
        a = {**_bounds(exp, a["run"]), **a}
    if claim.kind == "gain_max_above" and "above" not in a:
        a["above"] = _bounds(exp, a["bound_of"])[a.get("gain", "kp")][1]
    return a


def _perturb(kind: str, a: dict, runs: dict, holds: bool) -> dict:
    """A copy of ``runs`` on which the claim's statement is false (holds=True) or true."""
    r = copy.deepcopy(runs)
    window = a.get("window", "whole")
    if kind == "printed_values":
        want = np.asarray(a["printed"], dtype=float)
        tol = np.broadcast_to(np.asarray(a["tol"], dtype=float), want.shape)
        target = want + 2 * tol + 1e-3 if holds else want
        q = a["quantity"]
        if q == "kv_max":
            r[a["run"]]["kv_range"] = [
                [lo, float(t)] for (lo, _), t in zip(r[a["run"]]["kv_range"], target, strict=True)
            ]
        elif q == "l2_ratio":
            m = r[a["run"]]
            b = np.asarray(_l2_of(r[a["b"]], window, True))
            per = [float(x) for x in target * b]
            if window == "whole":
                m["l2_per_joint"] = per
            else:
                m["l2_windows"][window]["l2_per_joint"] = per
        else:
            r[a["run"]][q] = [float(x) for x in target]
        np.testing.assert_allclose(_quantity(r, a), target)
    elif kind == "l2_less":
        others = [a["b"]] if "b" in a else list(a["runs"])
        lbs = [_l2_of(r[o], window, False) for o in others]
        if holds:  # a no better than any of them
            _set_l2(r[a["a"]], window, 1.01 * max(lbs))
        else:  # a better than all of them
            _set_l2(r[a["a"]], window, 0.99 * min(lbs))
    elif kind == "l2_ratio_below":
        per_joint = bool(a.get("per_joint", True))
        m = r[a["a"]]
        b = np.atleast_1d(_l2_of(r[a["b"]], window, per_joint))
        scale = 1.01 if holds else 0.99
        new = b * float(a["ratio"]) * scale
        if per_joint:
            if window == "whole":
                m["l2_per_joint"] = [float(x) for x in new]
            else:
                m["l2_windows"][window]["l2_per_joint"] = [float(x) for x in new]
        else:
            _set_l2(m, window, float(new[0]))
    elif kind == "l2_largest":
        lbs = [_l2_of(r[o], window, False) for o in a["runs"]]
        _set_l2(r[a["a"]], window, 0.99 * max(lbs) if holds else 1.01 * max(lbs))
    elif kind == "gains_within":  # the clip removed: a gain leaves its range
        m = r[a["run"]]
        if holds:
            m["kp_range"][0][1] = float(a["kp"][1]) * 1.2
        else:
            m["kp_range"] = [[float(a["kp"][0]), float(a["kp"][1])] for _ in m["kp_range"]]
            m["kv_range"] = [[float(a["kv"][0]), float(a["kv"][1])] for _ in m["kv_range"]]
    elif kind == "gain_max_above":
        m = r[a["run"]]
        g = a.get("gain", "kp")
        for rng in m[f"{g}_range"]:
            rng[1] = float(a["above"]) * (0.99 if holds else 1.01)
    elif kind in ("max_tau_within", "max_tau_exceeds"):
        lim = np.asarray(a["limits"], dtype=float)
        exceed = holds == (kind == "max_tau_within")
        for run in a["runs"]:
            r[run]["max_abs_tau"] = [float(x) for x in lim * (1.05 if exceed else 0.5)]
    elif kind == "cartesian_l2_less":
        ratio = float(a.get("ratio", 1.0))
        lbs = [r[o]["cartesian_l2"] for o in a["runs"]]
        r[a["a"]]["cartesian_l2"] = ratio * (1.01 * max(lbs) if holds else 0.99 * min(lbs))
    else:  # pragma: no cover
        raise AssertionError(f"no perturbation for claim kind {kind}")
    return r


def _all_claims():
    for name in EXPERIMENTS:
        exp = load_experiment(name)
        for i, c in enumerate(exp.claims):
            yield pytest.param(name, i, id=f"{name}-{i}-{c.kind}")


@pytest.mark.parametrize(("name", "index"), list(_all_claims()))
def test_every_shipped_claim_flips_on_a_perturbed_result(name, index):
    exp = load_experiment(name)
    claim = exp.claims[index]
    one = dataclasses.replace(exp, claims=(claim,))
    runs = _recorded(name)
    before = check_claims(one, runs)[0]
    assert "could not be evaluated" not in before["detail"], before
    perturbed = _perturb(claim.kind, _args(exp, claim), runs, before["reproduced"])
    after = check_claims(one, perturbed)[0]
    assert after["reproduced"] is not before["reproduced"], (before, after)
    assert "could not be evaluated" not in after["detail"], after


@pytest.mark.parametrize(("name", "index"), list(_all_claims()))
def test_every_shipped_claim_states_its_tolerance(name, index):
    claim = load_experiment(name).claims[index]
    assert claim.args.get("tolerance", "").strip(), claim.text


def test_by_construction_is_reported_as_such_and_still_checked():
    exp = load_experiment("sofpd-vs-pd")
    claim = next(c for c in exp.claims if c.kind == "gains_within")
    one = dataclasses.replace(exp, claims=(claim,))
    runs = _recorded("sofpd-vs-pd")
    v = check_claims(one, runs)[0]
    assert v["status"] == "holds by construction" and v["reproduced"]
    v = check_claims(one, _perturb("gains_within", _args(exp, claim), runs, True))[0]
    assert v["status"] == "not reproduced"


# ------------------------------------------------------------------ real FMUs
def _variant(name, runs, claims, stop_time, tmp_path, fmu_dir, **params):
    """Run a subset of ``name``'s controllers (with extra parameters) and
    evaluate the claims whose text contains one of ``claims``."""
    exp = load_experiment(name)
    ctrls = []
    for run in runs:
        c = exp.controller(run)
        ctrls.append(
            ControllerRun(
                c.name, c.fmu, c.label, {**c.parameters, **params.get(run, {})}, c.plant_parameters
            )
        )
    picked = tuple(c for c in exp.claims if any(k in c.text for k in claims))
    assert picked, claims
    windows = {k: w for k, w in exp.windows.items() if w[1] <= stop_time}
    metrics = dataclasses.replace(exp.metrics, windows=windows)
    exp = dataclasses.replace(exp, controllers=tuple(ctrls), claims=picked, metrics=metrics)
    s = run_experiment(exp, tmp_path, fmu_dir=fmu_dir, stop_time=stop_time, plots=False)
    return [c["reproduced"] for c in s["claims"]], s


def _flip(name, runs, claims, stop_time, tmp_path, fmu_dir, wrong):
    right, _ = _variant(name, runs, claims, stop_time, tmp_path / "right", fmu_dir)
    bad, s = _variant(name, runs, claims, stop_time, tmp_path / "wrong", fmu_dir, **wrong)
    assert all(r is not b for r, b in zip(right, bad, strict=True)), (right, bad, s["claims"])
    return right, bad, s


@pytest.mark.fmu
@pytest.mark.slow
def test_torque_claim_selects_the_eq33_reading(tmp_path, fmu_dir):
    """max_tau_within: the rad/s reading of eq. (33) drives the elbow to ~21 N m."""
    right, bad, s = _flip(
        "regulation",
        ["pdv", "sinhv"],
        ["applied torques of PDv and SINHv"],
        1.0,
        tmp_path,
        fmu_dir,
        {"pdv": {"kv_speed_unit": "rad/s"}, "sinhv": {"kv_speed_unit": "rad/s"}},
    )
    assert right == [True] and bad == [False]
    assert 20.0 < s["runs"]["pdv"]["max_abs_tau"][2] < 22.0  # 21.2 N m (issue 14)


@pytest.mark.fmu
@pytest.mark.slow
def test_printed_initial_gains_flip_with_other_initial_gains(tmp_path, fmu_dir):
    """printed_values: kp0 = Table 6's 190 instead of Table 5's 150."""
    right, bad, _ = _flip(
        "sofpd-vs-pd",
        ["sofpd"],
        ["Table 5 gains k_p"],
        0.05,
        tmp_path,
        fmu_dir,
        {"sofpd": {"kp0[1]": 190.0, "kp0[2]": 190.0}},
    )
    assert right == [True]


@pytest.mark.fmu
@pytest.mark.slow
def test_much_smaller_flips_when_the_tuner_cannot_raise_the_gains(tmp_path, fmu_dir):
    """l2_ratio_below: SOF-PD with k_pu = 151 (gains pinned at ~150) is no better than PD."""
    right, bad, _ = _flip(
        "sofpd-vs-pd",
        ["sofpd", "pd"],
        ["much smaller than those of the classic PD"],
        20.0,
        tmp_path,
        fmu_dir,
        {"sofpd": {"k_pu": 151.0, "scale_kp": 2.0 / 151.0}},
    )
    assert right == [True]


@pytest.mark.fmu
@pytest.mark.slow
def test_table7_claims_flip_with_table4_bounds(tmp_path, fmu_dir):
    """l2_less and gain_max_above: the 'Table 7' run given the Table 4 bounds."""
    right, bad, _ = _flip(
        "sofpd-table7",
        ["sofpd", "sofpd_t7"],
        ["than SOF-PD with Table 4", "beyond the Table 4"],
        20.0,
        tmp_path,
        fmu_dir,
        {"sofpd_t7": {"k_pu": 1100.0, "scale_kp": 2.0 / 1100.0}},
    )
    assert right == [True, True]


@pytest.mark.fmu
@pytest.mark.slow
def test_gains_within_flips_with_the_wrong_bounds(tmp_path, fmu_dir):
    """gains_within on a real run: the Table 7 run checked against Table 4's range."""
    exp = load_experiment("sofpd-table7")
    claim = next(c for c in exp.claims if c.kind == "gains_within")
    wrong = dataclasses.replace(claim, kp=(150.0, 1100.0))
    exp = dataclasses.replace(
        exp,
        controllers=(exp.controller("sofpd_t7"),),
        claims=(claim, wrong),
        metrics=dataclasses.replace(exp.metrics, windows={}),
    )
    s = run_experiment(exp, tmp_path, fmu_dir=fmu_dir, stop_time=20.0, plots=False)
    assert [c["reproduced"] for c in s["claims"]] == [True, False], s["claims"]


@pytest.mark.fmu
@pytest.mark.slow
def test_torque_exceeds_flips_with_table6_gains(tmp_path, fmu_dir):
    """max_tau_exceeds: the 'PD at the upper bounds' slot given Table 6's gains."""
    right, bad, _ = _flip(
        "sofpd-vs-pd",
        ["pd_at_bounds"],
        ["could not be increased"],
        0.5,
        tmp_path,
        fmu_dir,
        {"pd_at_bounds": {"Kp[1]": 190.0, "Kp[2]": 170.0, "Kv[1]": 10.0, "Kv[2]": 10.0}},
    )
    assert right == [True]


@pytest.mark.fmu
@pytest.mark.slow
def test_transient_ranking_flips_with_a_softer_tanh(tmp_path, fmu_dir):
    """l2_largest: not reproduced with the shipped Tanh; a Tanh with half the
    proportional gains is the slowest."""
    right, bad, _ = _flip(
        "regulation",
        ["pd", "pid", "tanh", "pdv", "sinhv"],
        ["Tanh is the slowest"],
        2.0,
        tmp_path,
        fmu_dir,
        {"tanh": {"Kp[1]": 17.5, "Kp[2]": 42.5, "Kp[3]": 4.5}},
    )
    assert right == [False]


@pytest.mark.fmu
@pytest.mark.slow
def test_circle_claim_flips_with_a_stiff_manual_pd(tmp_path, fmu_dir):
    """cartesian_l2_less: a manual PD with ten times the proportional gains of the
    shoulder and elbow (same damping) tracks better than PDv."""
    right, bad, _ = _flip(
        "circle",
        ["pd", "pid", "tanh", "pdv"],
        ["PDv tracks the circle"],
        6.0,
        tmp_path,
        fmu_dir,
        {"pd": {"Kp[2]": 1100.0, "Kp[3]": 110.0}},
    )
    assert right == [True]
