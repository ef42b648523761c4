"""Tuning studies (orchestrator.tuning): spec validation, constraint values, the
best.toml fragment, resume, Ctrl-C, and a short real study on built FMUs."""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from orchestrator.studies.experiments import experiment_from_dict, experiment_to_dict
from orchestrator.tuning.constraints import constraint_labels, constraint_values, objective_value
from orchestrator.tuning.spec import load_tune, tune_from_dict
from vargain.errors import ConfigurationError

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib


def _spec(**over: Any) -> dict[str, Any]:
    data: dict[str, Any] = {
        "name": "t",
        "experiment": "regulation",
        "run": "pd",
        "stop_time": 0.5,
        "seed": 3,
        "objective": {"metric": "l2"},
        "parameters": [
            {"target": "controller.Kp[1]", "low": 5.0, "high": 40.0},
            {"target": "controller.Kv[1]", "low": 0.5, "high": 20.0, "log": True},
        ],
        "constraints": [{"expr": "max_abs_tau[*] <= tau_max[*]"}],
    }
    data.update(over)
    return data


def _param(**kw: Any) -> list[dict[str, Any]]:
    return [{"target": "controller.Kp[1]", "low": 5.0, "high": 40.0, **kw}]


# ---------------------------------------------------------------------- validation
@pytest.mark.parametrize(
    ("over", "message"),
    [
        ({"colour": 1}, "top level: unknown key(s) 'colour'"),
        ({"run": "pdx"}, "experiment regulation has no controller run 'pdx'; runs: pd, pid"),
        ({"experiment": "nope"}, "unknown experiment 'nope'"),
        (
            {"parameters": _param(low=5, high=5)},
            "range for Kp[1] must have low < high; got low=5, high=5",
        ),
        (
            {"parameters": _param(low=9.0, high=2.0)},
            "range for Kp[1] must have low < high; got low=9, high=2",
        ),
        (
            {"parameters": _param(low=0.0, log=True)},
            "a log-scale range for Kp[1] must have low > 0; got low=0",
        ),
        ({"parameters": _param(high="big")}, "(controller.Kp[1]).high must be a number; got 'big'"),
        ({"parameters": _param(integer=True)}, ".low must be an integer; got 5.0"),
        ({"parameters": _param(step=100.0)}, "step=100 is larger than the range 5..40"),
        ({"parameters": _param(colour=2)}, "unknown key(s) 'colour'"),
        ({"parameters": [{"target": "Kp[1]", "low": 1.0, "high": 2.0}]}, "'component.variable'"),
        ({"parameters": []}, "need at least one [[parameters]]"),
        ({"parameters": _param() + _param()}, "target 'controller.Kp[1]' is given twice"),
        ({"objective": {"metric": "l3"}}, "unknown metric 'l3'; metrics of run regulation: l2,"),
        (
            {"objective": {"metric": "max_abs_tau[*]"}},
            "the objective must be one number; 'max_abs_tau[*]' is every joint",
        ),
        ({"objective": {"metric": "l2_per_joint"}}, "metric 'l2_per_joint' is per joint"),
        ({"objective": {"metric": "l2[2]"}}, "metric 'l2' is a scalar; drop [2]"),
        (
            {"objective": {"metric": "l2", "direction": "down"}},
            "direction must be one of minimize, maximize; got 'down'",
        ),
        (
            {"objective": {"metric": "l2_windows.steady"}},
            "needs the window steady = [5, 10] s, which ends after stop_time=0.5 s",
        ),
        (
            {"constraints": [{"expr": "max_abs_torque[*] <= tau_max[*]"}]},
            "unknown metric 'max_abs_torque[*]'",
        ),
        ({"constraints": [{"expr": "max_abs_tau[*] tau_max"}]}, "must read 'lhs OP rhs'"),
        ({"constraints": [{"expr": "max_abs_tau[4] <= 10"}]}, "robot rotradi3 has joints 1..3"),
        ({"constraints": [{"expr": "max_abs_tau[*] <= tau_max"}]}, "tau_max is per joint"),
        ({"constraints": [{"expr": "max_abs_tau[*] <= [1, 2]"}]}, "a list needs 1 or 3 numbers"),
        (
            {"constraints": [{"expr": "controller.Ki[1] <= 3"}]},
            "'controller.Ki[1]' is not a searched parameter",
        ),
        (
            {"constraints": ["saturated == false", "saturated == false"]},
            "constraint 'saturated == false' is given twice",
        ),
        ({"sampler": "cmaes"}, "'cmaes' does not take constraints in Optuna"),
        ({"sampler": "grid"}, "sampler must be one of tpe, random, cmaes, nsga2; got 'grid'"),
        ({"trials": 0}, "trials must be >= 1; got 0"),
        (
            {"start": [{"controller.Kp[1]": 50.0}]},
            "start[0]: controller.Kp[1] = 50 is outside its range [5, 40]",
        ),
        ({"start": [{"controller.Ki[1]": 1.0}]}, "'controller.Ki[1]' is not a searched parameter"),
    ],
)
def test_bad_specs_are_rejected_naming_key_value_and_what_is_allowed(
    over: dict[str, Any], message: str
) -> None:
    with pytest.raises(ConfigurationError) as info:
        tune_from_dict(_spec(**over), source="bad.toml")
    assert message in str(info.value)
    assert isinstance(info.value, ValueError)  # errors subclass builtins


def test_shipped_specs_load() -> None:
    for name, run, n in [
        ("pd-rotradi3", "pd", 6),
        ("pd-rotradi3-steady", "pd", 6),
        ("pid-rotradi3", "pid", 9),
        ("tanh-rotradi3", "tanh", 6),
        ("sofpd-constants", "sofpd", 9),
    ]:
        spec = load_tune(name)
        assert spec.run == run and len(spec.parameters) == n
        assert "max_abs_tau[*] <= tau_max[*]" in [c.expr for c in spec.constraints]
    with pytest.raises(ConfigurationError, match="unknown tuning spec 'nope'; shipped: "):
        load_tune("nope")


def test_spec_hash_ignores_trials_and_text() -> None:
    a = tune_from_dict(_spec())
    assert a.spec_hash == tune_from_dict(_spec(trials=99, description="x")).spec_hash
    assert a.spec_hash != tune_from_dict(_spec(seed=4)).spec_hash


# ---------------------------------------------------------------------- constraints
def test_constraint_values_follow_optunas_sign_convention() -> None:
    spec = tune_from_dict(
        _spec(
            constraints=[
                "max_abs_tau[*] <= tau_max[*]",
                "saturated == false",
                "l2_per_joint[2] >= 0.5",
                "controller.Kp[1] <= controller.Kv[1]",
                {"expr": "kp_range[*].max <= 100", "text": "bound"},
            ]
        )
    )
    row = {
        "max_abs_tau_1": 25.0,  # limit 50: room 50 %
        "max_abs_tau_2": 300.0,  # limit 150: 100 % over
        "max_abs_tau_3": 15.0,  # exactly at the limit: satisfied
        "saturated": True,
        "l2_per_joint_2": 0.25,
        "controller.Kp[1]": 10.0,
        "controller.Kv[1]": 5.0,
        "kp_range_max_1": 50.0,
        "kp_range_max_2": None,  # missing: violated (+inf), never NaN
        "kp_range_max_3": float("nan"),
        "l2": 0.3,
    }
    labels = constraint_labels(spec)
    assert labels[:3] == [f"max_abs_tau[{j}] <= tau_max[{j}]" for j in (1, 2, 3)]
    assert labels[-3:] == [f"kp_range[{j}].max <= 100" for j in (1, 2, 3)]
    v = constraint_values(spec, row)
    assert len(v) == len(labels) == 9
    assert v[0] == pytest.approx(-0.5) and v[1] == pytest.approx(1.0) and v[2] <= 0
    assert v[3] == pytest.approx(1.0)  # saturated == false violated by 1
    assert v[4] == pytest.approx(0.5)  # 0.25 < 0.5: half of the bound short
    assert v[5] == pytest.approx(1.0)  # Kp = 10 > Kv = 5: 100 % over
    assert v[6] == pytest.approx(-0.5) and v[7] == math.inf and v[8] == math.inf
    assert not any(math.isnan(x) for x in v)
    assert objective_value(spec, row) == 0.3
    assert math.isnan(objective_value(spec, {}))


# ---------------------------------------------------------------------- fragment
def test_fragment_round_trips_through_the_experiment_loader() -> None:
    from orchestrator.tuning.report import fragment

    spec = tune_from_dict(
        _spec(parameters=_param() + [{"target": "plant.payload", "low": 0.0, "high": 1.0}])
    )
    params = {"controller.Kp[1]": 23.456789012345678, "plant.payload": 0.25}
    text = fragment(spec, params, header="best trial #7\nl2 = 0.1")
    assert text.startswith("# best trial #7\n# l2 = 0.1\n[[controllers]]")
    table = tomllib.loads(text)["controllers"][0]
    data = experiment_to_dict(spec.experiment)
    data["controllers"] = [table if c["name"] == "pd" else c for c in data["controllers"]]
    exp = experiment_from_dict(data, source="pasted.toml")
    pd = exp.controller("pd")
    assert pd.parameters["Kp[1]"] == params["controller.Kp[1]"]  # full precision
    assert pd.plant_parameters["payload"] == 0.25
    # the run's own parameters are kept
    assert pd.parameters["damping"] == "velocity" and pd.parameters["robot"] == "rotradi3"
    assert pd.fmu == "pd3" and pd.label == spec.experiment.controller("pd").label


# ---------------------------------------------------------------------- FMU tests


@pytest.mark.fmu
def test_fmu_level_errors_come_before_any_trial(fmu_dir: Path, tmp_path: Path) -> None:
    from orchestrator.tuning.study import run_tune, validate_against_fmus

    bad = tune_from_dict(
        _spec(parameters=[{"target": "controller.Kp[9]", "low": 1.0, "high": 2.0}])
    )
    with pytest.raises(ConfigurationError) as info:
        run_tune(bad, tmp_path / "out", fmu_dir=fmu_dir, progress=False)
    msg = str(info.value)
    assert msg.startswith("tune t: unknown parameter target 'controller.Kp[9]'")
    assert "run 'pd' (pd3.fmu) has no variable 'Kp[9]'; did you mean Kp[1]" in msg
    out = tune_from_dict(
        _spec(parameters=[{"target": "controller.kp[1]", "low": 1.0, "high": 2.0}])
    )
    with pytest.raises(
        ConfigurationError, match=r"'controller.kp\[1\]' is output .*only parameters"
    ):
        validate_against_fmus(out, fmu_dir)
    sofpd = {"experiment": "sofpd-vs-pd", "run": "sofpd", "constraints": []}
    depth = tune_from_dict(
        _spec(
            **sofpd,
            parameters=[{"target": "controller.past_buffer_depth", "low": 1.0, "high": 8.0}],
        )
    )
    with pytest.raises(ConfigurationError, match="an integer variable needs integer = true"):
        validate_against_fmus(depth, fmu_dir)
    string = tune_from_dict(
        _spec(**sofpd, parameters=[{"target": "controller.qi_sign", "low": 1.0, "high": 2.0}])
    )
    with pytest.raises(ConfigurationError, match="only Real and Integer parameters can be tuned"):
        validate_against_fmus(string, fmu_dir)
    assert not (tmp_path / "out").exists()
    # an unreachable scheduler: nothing written, no trial
    with pytest.raises(ConfigurationError, match="^cannot reach Dask scheduler tcp://127.0.0.1:1"):
        run_tune(
            tune_from_dict(_spec()),
            tmp_path / "out",
            fmu_dir=fmu_dir,
            scheduler="tcp://127.0.0.1:1",
            progress=False,
        )
    assert not (tmp_path / "out").exists()


def _numbers(study: Any) -> list[tuple[int, str, Any, dict[str, Any]]]:
    return [(t.number, t.state.name, t.value, dict(t.params)) for t in study.trials]


@pytest.mark.fmu
@pytest.mark.slow
def test_resume_continues_the_study_and_ctrl_c_keeps_finished_trials(
    fmu_dir: Path, tmp_path: Path, cluster_client: Any
) -> None:
    """3 trials, then --trials 5 on the same folder: 5 in all, the first 3
    unchanged; an interrupt after the 2nd finished trial of another study keeps
    both, marks the ones in flight interrupted, and a rerun completes it."""
    from orchestrator.tuning.study import finished_trials, open_study, run_tune

    spec = tune_from_dict(_spec())
    out = tmp_path / "resume"
    s1 = run_tune(spec, out, fmu_dir=fmu_dir, trials=3, client=cluster_client, progress=False)
    first = _numbers(s1)
    assert len(finished_trials(s1)) == 3 and len(first) == 3
    assert (out / "study.db").is_file() and (out / "tune.json").is_file()
    s2 = run_tune(spec, out, fmu_dir=fmu_dir, trials=5, client=cluster_client, progress=False)
    again = _numbers(s2)
    assert len(finished_trials(s2)) == 5 and again[:3] == first

    # the FMUs were loaded once per worker: one cached system each, reused by every trial
    def cached() -> int:
        from orchestrator.batch import execution

        return len(execution._WORKER_SYSTEMS)

    assert set(cluster_client.run(cached).values()) <= {0, 1}
    assert sum(cluster_client.run(cached).values()) >= 1
    # a third call with the same target runs nothing
    s3 = run_tune(spec, out, fmu_dir=fmu_dir, trials=5, client=cluster_client, progress=False)
    assert _numbers(s3) == again
    # another spec in the same folder is an error
    with pytest.raises(ConfigurationError, match="holds a study of a different spec"):
        run_tune(tune_from_dict(_spec(seed=9)), out, fmu_dir=fmu_dir, client=cluster_client)

    # Ctrl-C after k = 2 finished trials
    out2 = tmp_path / "interrupted"
    seen: list[tuple] = []

    def interrupt(trial: Any) -> None:
        # the driver's trial numbers are the order of asking, the stored ones the
        # order of finishing: identify the trials by their parameter points
        seen.append(tuple(sorted(trial.params.items())))
        if len(seen) == 2:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        run_tune(
            spec,
            out2,
            fmu_dir=fmu_dir,
            trials=6,
            client=cluster_client,
            progress=False,
            on_trial=interrupt,
        )
    study = open_study(spec, out2)
    kept = finished_trials(study)
    assert sorted(tuple(sorted(t.params.items())) for t in kept) == sorted(seen)
    assert sorted(t.number for t in kept) == [0, 1]
    assert all(t.state.name in ("COMPLETE", "FAIL") for t in study.trials)  # nothing left RUNNING
    cut = [t for t in study.trials if t.user_attrs.get("interrupted")]
    assert all(t.state.name == "FAIL" for t in cut)
    before = {t.number: (t.value, dict(t.params)) for t in kept}
    done = run_tune(spec, out2, fmu_dir=fmu_dir, trials=4, client=cluster_client, progress=False)
    assert len(finished_trials(done)) == 4
    after = {t.number: (t.value, dict(t.params)) for t in finished_trials(done)}
    assert all(after[k] == v for k, v in before.items())


@pytest.mark.fmu
@pytest.mark.slow
def test_short_real_study_through_the_cli(fmu_dir: Path, tmp_path: Path) -> None:
    """`vargain tune` with 6 trials on 2 workers: infeasible trials are recorded
    as such (not dropped), the best is feasible, every output is written and the
    fragment runs as an experiment run."""
    import tomli_w

    from orchestrator.tuning.study import read_trials

    spec_path = tmp_path / "cli.toml"
    data = _spec(
        name="cli",
        trials=6,
        start=[{"controller.Kp[1]": 18.0, "controller.Kv[1]": 6.0}],
        constraints=[
            {"expr": "max_abs_tau[1] <= 40", "text": "a limit that Kp[1] > 25.5 breaks at t = 0"}
        ],
    )
    spec_path.write_text(tomli_w.dumps(data))
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "orchestrator.cli", "tune", str(spec_path), "--out", str(out)]
    cmd += ["--fmus", str(fmu_dir), "--workers", "2", "--quiet"]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert "best trial #" in proc.stdout
    rows = read_trials(out)
    assert len(rows) == 6 and [r["trial"] for r in rows] == list(range(6))
    # the start point was run (stored trial numbers follow the completion order)
    assert (18.0, 6.0) in {(r["controller.Kp[1]"], r["controller.Kv[1]"]) for r in rows}
    for r in rows:
        assert r["status"] in ("feasible", "infeasible")
        over = r["max_abs_tau_1"] > 40 + 1e-9
        assert (r["status"] == "infeasible") == over
        assert (r["constraint: max_abs_tau[1] <= 40"] > 0) == over
    for f in (
        "report.md",
        "best.toml",
        "best.json",
        "history.png",
        "importances.png",
        "best_vs_default.png",
        "trials.parquet",
    ):
        assert (out / f).is_file(), f
    feasible = [r for r in rows if r["status"] == "feasible"]
    if feasible:
        best = min(feasible, key=lambda r: r["value"])
        frag = tomllib.loads((out / "best.toml").read_text())["controllers"][0]
        assert frag["parameters"]["Kp[1]"] == best["controller.Kp[1]"]
        assert "Best feasible trial: #" in (out / "report.md").read_text()


def test_samplers_and_distributions_follow_the_spec() -> None:
    import optuna

    from orchestrator.tuning.study import distributions, make_sampler

    spec = tune_from_dict(
        _spec(
            parameters=[
                {"target": "controller.Kp[1]", "low": 5.0, "high": 40.0, "step": 0.5},
                {"target": "controller.Kv[1]", "low": 0.5, "high": 20.0, "log": True},
                {"target": "plant.payload", "low": 1, "high": 4, "integer": True},
            ]
        )
    )
    d = distributions(spec)
    assert d["controller.Kp[1]"] == optuna.distributions.FloatDistribution(5.0, 40.0, step=0.5)
    assert d["controller.Kv[1]"] == optuna.distributions.FloatDistribution(0.5, 20.0, log=True)
    assert d["plant.payload"] == optuna.distributions.IntDistribution(1, 4)
    assert isinstance(make_sampler(spec), optuna.samplers.TPESampler)
    for name, cls in [
        ("nsga2", optuna.samplers.NSGAIISampler),
        ("random", optuna.samplers.RandomSampler),
        ("cmaes", optuna.samplers.CmaEsSampler),
    ]:
        over = {"sampler": name} if name == "nsga2" else {"sampler": name, "constraints": []}
        assert isinstance(make_sampler(tune_from_dict(_spec(**over))), cls)


@pytest.mark.slow
def test_tune_fmu_kind_standalone_loads_the_standalone_fmus_and_gives_the_same_trials(
    fmu_dir: Path, tmp_path: Path
) -> None:
    """`vargain tune --fmu-kind standalone`: best.json names the standalone FMUs and
    the trials (same seed, one worker) equal the pythonfmu study's within 1e-12."""
    import json

    import tomli_w

    from orchestrator.tuning.study import read_trials

    spec_path = tmp_path / "kind.toml"
    data = _spec(name="kind", experiment="sofpd-vs-pd", run="pd", stop_time=0.25, trials=2)
    data.pop("constraints")
    spec_path.write_text(tomli_w.dumps(data))
    rows, best = {}, {}
    for kind in ("pythonfmu", "standalone"):
        out = tmp_path / kind
        cmd = [sys.executable, "-m", "orchestrator.cli", "tune", str(spec_path), "--out", str(out)]
        cmd += ["--fmus", str(fmu_dir), "--workers", "1", "--quiet", "--fmu-kind", kind]
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=600, check=False)
        assert proc.returncode == 0, proc.stderr
        rows[kind] = sorted(read_trials(out), key=lambda r: r["trial"])
        best[kind] = json.loads((out / "best.json").read_text())
    assert best["standalone"]["fmu_kind"] == "standalone"
    files = best["standalone"]["fmu_files"]
    assert Path(files["controller"]).parent.name == "standalone"
    assert Path(files["reference"]).parent.name == "standalone"
    assert Path(best["pythonfmu"]["fmu_files"]["controller"]).parent.name != "standalone"
    assert len(rows["pythonfmu"]) == len(rows["standalone"]) == 2
    for a, b in zip(rows["pythonfmu"], rows["standalone"], strict=True):
        assert a["controller.Kp[1]"] == b["controller.Kp[1]"]
        assert abs(a["value"] - b["value"]) <= 1e-12
    assert (
        abs(best["pythonfmu"]["default"]["value"] - best["standalone"]["default"]["value"]) <= 1e-12
    )
