"""Experiment files: validation, round trip, and the papers' experiments end
to end on built FMUs (slow), asserting the paper claims from summary.json."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from orchestrator.studies.experiments import (
    experiment_from_dict,
    experiment_to_dict,
    list_experiments,
    load_experiment,
    save_experiment,
)
from orchestrator.studies.runs import resolve_fmu, run_experiment
from vargain.errors import ConfigurationError

SHIPPED = ["sofpd-vs-pd", "sofpd-table7", "regulation", "regulation-tuned", "circle", "paper"]


def test_shipped_experiments_load_and_round_trip(tmp_path):
    assert sorted(n for n, _ in list_experiments()) == sorted(SHIPPED)
    for name in SHIPPED:
        exp = load_experiment(name)
        path = tmp_path / f"{name}.toml"
        save_experiment(exp, path)
        again = load_experiment(path)
        assert experiment_to_dict(again) == experiment_to_dict(exp)


def _base() -> dict:
    return experiment_to_dict(load_experiment("sofpd-vs-pd"))


@pytest.mark.parametrize(
    ("mutate", "message"),
    [
        (lambda d: d.update(stop_tme=3.0), "unknown key(s) 'stop_tme'"),
        (
            lambda d: d.update(robot="puma"),
            "robot must be one of 'cicese2', 'rotradi3'; got robot='puma'",
        ),
        (lambda d: d.update(stop_time=-1.0), "stop_time must be finite and > 0; got -1.0"),
        (lambda d: d.update(stop_time="long"), "stop_time must be a number; got 'long'"),
        (lambda d: d.update(mode="gauss"), "mode must be 'sampled' or 'jacobi'; got 'gauss'"),
        (lambda d: d["plant"].update(fmu_name="x"), "plant: unknown key(s) 'fmu_name'"),
        (lambda d: d["controllers"][0].update(gains=1), "controllers[0]: unknown key(s) 'gains'"),
        (
            lambda d: d["controllers"].append(dict(d["controllers"][0])),
            "controller name 'sofpd' used twice",
        ),
        (
            lambda d: d["metrics"]["windows"].update(late=[5.0, 50.0]),
            "must satisfy 0 <= start < end <= stop_time=20.0",
        ),
        (lambda d: d["claims"][0].update(a="nosuch"), "names unknown controller run 'nosuch'"),
        (lambda d: d["claims"][0].update(kind="magic"), "kind must be one of"),
        (lambda d: d.update(connections=["plant.q[*] -> ctrl.q[*]"]), "names component 'ctrl'"),
        (lambda d: d.update(connections=[]), "connections must be a non-empty list"),
        (lambda d: d.pop("plant"), "missing table [plant]"),
    ],
)
def test_bad_experiment_files_name_key_and_value(mutate, message):
    data = _base()
    mutate(data)
    with pytest.raises(ConfigurationError) as info:
        experiment_from_dict(data, source="exp.toml")
    assert message in str(info.value)
    assert str(info.value).startswith("exp.toml")


def test_unknown_experiment_and_bad_toml(tmp_path):
    with pytest.raises(ConfigurationError, match="unknown experiment 'sofpd-vs-dp'; shipped"):
        load_experiment("sofpd-vs-dp")
    bad = tmp_path / "bad.toml"
    bad.write_text("name = \n")
    with pytest.raises(ConfigurationError, match="invalid TOML"):
        load_experiment(bad)


def test_an_unknown_fmu_kind_is_refused_before_anything_is_built(tmp_path):
    with pytest.raises(
        ConfigurationError, match=r"^fmu_kind must be pythonfmu or standalone; got 'c'$"
    ):
        resolve_fmu("pd2", tmp_path, "c")
    assert not any(tmp_path.iterdir())


def test_wildcard_connections_expand_per_joint():
    exp = load_experiment("regulation")
    conns = exp.expanded_connections()
    assert "plant.q[3] -> controller.q[3]" in conns and len(conns) == 15


# ---------------------------------------------------------------- end to end
R, NR, BC = "reproduced", "not reproduced", "holds by construction"


def _statuses(summary: dict) -> list[str]:
    return [c["status"] for c in summary["claims"]]


@pytest.mark.fmu
def test_rerun_gives_bit_identical_summary_and_traces(tmp_path, fmu_dir):
    exp = load_experiment("sofpd-vs-pd")
    a = run_experiment(exp, tmp_path / "a", fmu_dir=fmu_dir, stop_time=1.0, plots=False)
    b = run_experiment(exp, tmp_path / "b", fmu_dir=fmu_dir, stop_time=1.0, plots=False)

    def strip(s):
        return {k: {m: v for m, v in r.items() if m != "wall_time_s"} for k, r in s["runs"].items()}

    assert json.dumps(strip(a), sort_keys=True) == json.dumps(strip(b), sort_keys=True)  # NaN-safe
    for run in ("sofpd", "pd"):
        assert (tmp_path / "a" / f"{run}.csv").read_bytes() == (
            tmp_path / "b" / f"{run}.csv"
        ).read_bytes()


@pytest.mark.fmu
@pytest.mark.slow
def test_sofpd_vs_pd_reproduces_the_paper(tmp_path, fmu_dir):
    s = run_experiment(load_experiment("sofpd-vs-pd"), tmp_path, fmu_dir=fmu_dir)
    assert _statuses(s) == [R, R, R, BC, R, R, R], s["claims"]
    # the fixed PD at the SOF-PD upper bounds: lower L2 than SOF-PD, but ~860 N m at t = 0
    bounds = s["runs"]["pd_at_bounds"]
    assert bounds["l2"] < s["runs"]["sofpd"]["l2"] and bounds["max_abs_tau"][0] > 800.0
    sof, pd = s["runs"]["sofpd"], s["runs"]["pd"]
    assert sof["l2"] < pd["l2"]
    assert all(150.0 <= lo and hi <= 1100.0 for lo, hi in sof["kp_range"])
    assert all(10.0 <= lo and hi <= 15.0 for lo, hi in sof["kv_range"])
    assert sof["max_abs_tau"][0] <= 150.0 and sof["max_abs_tau"][1] <= 15.0
    on_disk = json.loads((tmp_path / "summary.json").read_text())
    assert on_disk["experiment"] == "sofpd-vs-pd" and on_disk["robot"] == "cicese2"
    assert on_disk["step_size"] == 0.0025 and on_disk["stop_time"] == 20.0
    for key in (
        "l2",
        "l2_per_joint",
        "l2_windows",
        "max_abs_tau",
        "saturated",
        "kp_range",
        "kv_range",
    ):
        assert key in on_disk["runs"]["sofpd"]
    header = (tmp_path / "sofpd.csv").read_text().splitlines()[0]
    assert header.startswith("time [s],") and "plant.q[1] [rad]" in header
    for fig in (
        "errors_q1.png",
        "errors_q2.png",
        "torque_sofpd.png",
        "gains_sofpd.png",
        "l2.png",
        "report.md",
    ):
        assert (tmp_path / fig).is_file()


@pytest.mark.fmu
@pytest.mark.slow
def test_sofpd_table7_beats_table4(tmp_path, fmu_dir):
    s = run_experiment(load_experiment("sofpd-table7"), tmp_path, fmu_dir=fmu_dir, plots=False)
    assert _statuses(s) == [R, R, R, BC], s["claims"]
    assert s["runs"]["sofpd_t7"]["l2"] < s["runs"]["sofpd"]["l2"]


@pytest.mark.fmu
@pytest.mark.slow
def test_regulation_verdicts(tmp_path, fmu_dir):
    """The regulation verdicts with the default eq. (33) reading (deg/s).  Printed
    gains and per-joint percentages are checked at printed precision and are not
    reproduced (deviations 0.1-9 % for the gains, docs/controllers.md)."""
    s = run_experiment(load_experiment("regulation"), tmp_path, fmu_dir=fmu_dir, plots=False)
    runs = s["runs"]
    assert _statuses(s) == [
        NR,
        NR,
        NR,
        NR,
        NR,
        NR,  # printed initial/final gains and k_v maxima
        R,
        R,
        BC,  # torques: PDv/SINHv, PD/PID, Tanh (by construction)
        NR,
        NR,  # per-joint steady-state percentages at printed precision
        NR,
        R,  # "much smaller": PDv shoulder 22.5 % > 16.3 %; SINHv below 31.5 %
        NR,  # Tanh is not the slowest in the transient with our manual tuning
        R,
        R,
        R,
        R,  # PID/Tanh better than PD in steady state; PDv/SINHv compete
    ], s["claims"]
    for v in ("pdv", "sinhv"):
        assert max(runs[v]["max_abs_tau"][i] / lim for i, lim in enumerate((50, 150, 15))) <= 1.0
        # the deg/s reading: k_v maxima within 10 % of the printed 24 / 70.8 / 3.9
        np.testing.assert_allclose([r[1] for r in runs[v]["kv_range"]], [24.0, 70.8, 3.9], rtol=0.1)


@pytest.mark.fmu
@pytest.mark.slow
def test_circle_variable_gains_track_better(tmp_path, fmu_dir):
    s = run_experiment(load_experiment("circle"), tmp_path, fmu_dir=fmu_dir, plots=True)
    assert _statuses(s) == [R, BC, R, R], s["claims"]
    assert (tmp_path / "cartesian.png").is_file()
    assert math.isfinite(s["runs"]["pdv"]["cartesian_l2"])


def test_run_refuses_an_unwritable_output_folder(tmp_path):
    target = tmp_path / "file"
    target.write_text("x")
    with pytest.raises(ConfigurationError, match=r"cannot create output folder .*file/sub"):
        run_experiment(load_experiment("sofpd-vs-pd"), target / "sub", fmu_dir=Path("nowhere"))
