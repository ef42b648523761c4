"""Parameter sweeps (orchestrator.batch): spec validation, expansion, Dask runs,
resume after an interruption, failures, equality with a run done alone.

The interruption tests hold the sweep with a Dask worker preload
(``distributed.worker.preload``, set through the environment of the
subprocess): runs from a given point on wait until a gate file exists, so the
sweep cannot finish before the signal, whatever the machine's speed."""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest

from orchestrator.batch.execution import LOCAL_CLUSTER_CONFIG, run_sweep
from orchestrator.batch.results import flatten_metrics, part_files, read_results, write_report
from orchestrator.batch.spec import expand, load_sweep, sweep_from_dict, validate_targets
from orchestrator.studies.experiments import load_experiment
from vargain.errors import ConfigurationError

#: Columns that legitimately differ between two executions of the same run.
VOLATILE = {"wall_time_s", "cpu_time_s", "task_time_s", "worker_pid"}


def _spec(**over: Any) -> dict[str, Any]:
    data: dict[str, Any] = {
        "name": "t",
        "experiment": "sofpd-vs-pd",
        "runs": ["sofpd"],
        "stop_time": 0.5,
        "parameters": [{"target": "plant.payload", "values": [0.0, 1.0]}],
    }
    data.update(over)
    return data


def _write(path: Path, text: str) -> Path:
    path.write_text(text)
    return path


# ---------------------------------------------------------------------- no FMU
def test_shipped_robustness_sweep_expands_to_25_points_per_controller() -> None:
    spec = load_sweep("robustness")
    assert spec.runs == ("sofpd", "pd")
    assert spec.stop_time == 20.0
    runs = expand(spec)
    assert len(runs) == 50
    assert runs[0]["run_id"] == "r00000-sofpd" and runs[1]["run_id"] == "r00000-pd"
    assert runs[-1]["run_id"] == "r00024-pd"
    assert runs[-1]["overrides"] == {"plant": {"payload": 2.0, "friction_scale": 1.3}}
    payloads = sorted({r["values"]["plant.payload"] for r in runs})
    assert payloads == [0.0, 0.5, 1.0, 1.5, 2.0]


def test_grid_list_and_random_modes() -> None:
    grid = sweep_from_dict(
        _spec(
            parameters=[
                {"target": "plant.payload", "values": [0.0, 1.0]},
                {"target": "plant.friction_scale", "range": {"start": 0.5, "stop": 1.5, "num": 3}},
            ]
        )
    )
    assert [r["values"] for r in expand(grid)] == [
        {"plant.payload": p, "plant.friction_scale": f} for p in (0.0, 1.0) for f in (0.5, 1.0, 1.5)
    ]
    lst = sweep_from_dict(
        _spec(
            mode="list",
            parameters=[
                {"target": "plant.payload", "values": [0.0, 1.0, 2.0]},
                {"target": "plant.friction_scale", "range": {"start": 0.5, "stop": 1.5, "num": 3}},
            ],
        )
    )
    assert [r["values"]["plant.friction_scale"] for r in expand(lst)] == [0.5, 1.0, 1.5]
    rnd = _spec(
        mode="random",
        samples=4,
        seed=7,
        parameters=[
            {"target": "plant.payload", "distribution": "uniform", "low": 0.0, "high": 2.0},
            {"target": "plant.friction_scale", "distribution": "normal", "mean": 1.0, "std": 0.1},
        ],
    )
    a, b = expand(sweep_from_dict(rnd)), expand(sweep_from_dict(rnd))
    assert a == b and len(a) == 4  # deterministic for a seed
    assert all(0.0 <= r["values"]["plant.payload"] < 2.0 for r in a)
    assert expand(sweep_from_dict({**rnd, "seed": 8})) != a


def test_spec_hash_changes_with_the_spec_only() -> None:
    a = sweep_from_dict(_spec())
    assert a.spec_hash == sweep_from_dict(_spec(description="other words")).spec_hash
    assert a.spec_hash != sweep_from_dict(_spec(stop_time=0.75)).spec_hash


@pytest.mark.parametrize(
    ("over", "message"),
    [
        ({"colour": "red"}, "unknown key(s) 'colour'"),
        ({"mode": "sobol"}, "mode must be one of grid, list, random; got 'sobol'"),
        ({"runs": ["sofpd", "pid"]}, "has no controller run 'pid'"),
        ({"experiment": "no-such-experiment"}, "unknown experiment 'no-such-experiment'"),
        ({"parameters": []}, "need at least one [[parameters]]"),
        (
            {"parameters": [{"target": "plant.payload", "values": []}]},
            "parameters[0] (plant.payload).values must be a non-empty list",
        ),
        (
            {
                "parameters": [
                    {"target": "plant.payload", "range": {"start": 1, "stop": 1, "num": 3}}
                ]
            },
            "range is empty: start == stop == 1.0 with num=3",
        ),
        (
            {
                "parameters": [
                    {"target": "plant.payload", "range": {"start": 0, "stop": 1, "num": 0}}
                ]
            },
            "range.num must be >= 1; got num=0",
        ),
        (
            {"parameters": [{"target": "plant.payload", "range": {"start": 0, "stop": 1}}]},
            "range: missing key 'num'",
        ),
        (
            {"parameters": [{"target": "plant.payload", "values": [1], "range": {}}]},
            "give exactly one of 'values', 'range' or 'distribution'; got values, range",
        ),
        (
            {"parameters": [{"target": "payload", "values": [1.0]}]},
            "target must read 'component.variable'",
        ),
        (
            {"parameters": [{"target": "robot.payload", "values": [1.0]}]},
            "component must be one of reference, plant, controller",
        ),
        (
            {
                "mode": "random",
                "samples": 3,
                "parameters": [
                    {"target": "plant.payload", "distribution": "uniform", "low": 2, "high": 1}
                ],
            },
            "low must be < high; got low=2.0, high=1.0",
        ),
        (
            {
                "mode": "random",
                "samples": 3,
                "parameters": [
                    {"target": "plant.payload", "distribution": "normal", "mean": 1, "std": 0}
                ],
            },
            "std must be > 0; got std=0.0",
        ),
        (
            {
                "parameters": [
                    {"target": "plant.payload", "distribution": "uniform", "low": 0, "high": 1}
                ]
            },
            "distribution 'uniform' needs mode = 'random'",
        ),
        (
            {
                "mode": "list",
                "parameters": [
                    {"target": "plant.payload", "values": [0.0, 1.0]},
                    {"target": "plant.friction_scale", "values": [1.0, 1.1, 1.2]},
                ],
            },
            "must have equal lengths; got plant.payload: 2, plant.friction_scale: 3",
        ),
        ({"mode": "random"}, "mode 'random' needs samples = N"),
        ({"seed": 3}, "seed only applies to mode = 'random'"),
    ],
)
def test_bad_specs_are_rejected_naming_the_key(over: dict[str, Any], message: str) -> None:
    with pytest.raises(ConfigurationError) as info:
        sweep_from_dict(_spec(**over), source="bad.toml")
    assert message in str(info.value)


def test_load_sweep_errors(tmp_path: Path) -> None:
    with pytest.raises(
        ConfigurationError, match="unknown sweep 'nope'; shipped sweeps: robustness"
    ):
        load_sweep("nope")
    bad = _write(tmp_path / "bad.toml", "name = [")
    with pytest.raises(ConfigurationError, match="invalid TOML"):
        load_sweep(bad)


def test_flatten_metrics() -> None:
    m = {
        "l2": 1.0,
        "l2_per_joint": [0.5, 0.25],
        "l2_windows": {"steady": {"l2": 2.0, "l2_per_joint": [3.0, 4.0], "window": [2, 20]}},
        "max_abs_tau": [10.0, 1.0],
        "kp_range": [[150.0, 600.0], [150.0, 700.0]],
        "saturated": False,
    }
    assert flatten_metrics(m) == {
        "l2": 1.0,
        "l2_per_joint_1": 0.5,
        "l2_per_joint_2": 0.25,
        "l2_steady": 2.0,
        "l2_steady_joint_1": 3.0,
        "l2_steady_joint_2": 4.0,
        "max_abs_tau_1": 10.0,
        "max_abs_tau_2": 1.0,
        "kp_range_min_1": 150.0,
        "kp_range_max_1": 600.0,
        "kp_range_min_2": 150.0,
        "kp_range_max_2": 700.0,
        "saturated": False,
    }


# ---------------------------------------------------------------------- FMU fixtures


def _same(a: Any, b: Any) -> bool:
    """Equal, NaN equal to NaN (bit-for-bit floats otherwise)."""
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return True
    return type(a) is type(b) and a == b


def _row_diff(a: dict[str, Any], b: dict[str, Any]) -> dict[str, tuple[Any, Any]]:
    """The non-volatile columns where two rows differ, with both values."""
    keys = (set(a) | set(b)) - VOLATILE
    return {k: (a.get(k), b.get(k)) for k in sorted(keys) if not _same(a.get(k), b.get(k))}


def _same_rows(a: dict[str, Any], b: dict[str, Any]) -> bool:
    return not _row_diff(a, b)


def _exec_log(path: Path) -> list[str]:
    if not path.is_file():
        return []
    return [line.split()[0] for line in path.read_text().splitlines() if line.strip()]


def _load(tmp_path: Path, data: dict[str, Any], name: str = "sweep.toml") -> Any:
    import tomli_w

    return load_sweep(_write(tmp_path / name, tomli_w.dumps(data)))


# ---------------------------------------------------------------------- FMU tests
@pytest.mark.fmu
def test_unknown_target_is_reported_before_any_run(fmu_dir: Path, tmp_path: Path) -> None:
    spec = sweep_from_dict(
        _spec(parameters=[{"target": "plant.paylod", "values": [1.0]}]), source="s.toml"
    )
    with pytest.raises(ConfigurationError) as info:
        validate_targets(spec, fmu_dir)
    msg = str(info.value)
    assert "unknown parameter target 'plant.paylod'" in msg
    assert "plant_cicese2.fmu has no variable 'paylod'" in msg
    # controller targets must exist in every selected run's FMU
    both = sweep_from_dict(
        _spec(runs=["sofpd", "pd"], parameters=[{"target": "controller.k_pu", "values": [1e3]}])
    )
    with pytest.raises(ConfigurationError, match=r"run 'pd' \(pd2.fmu\) has no variable 'k_pu'"):
        run_sweep(both, tmp_path / "out", fmu_dir=fmu_dir, progress=False)
    assert not (tmp_path / "out").exists()
    # outputs cannot be swept; Real values must be numbers
    out = sweep_from_dict(_spec(parameters=[{"target": "controller.kp[1]", "values": [1.0]}]))
    with pytest.raises(ConfigurationError, match="'controller.kp\\[1\\]' is output"):
        validate_targets(out, fmu_dir)
    typed = sweep_from_dict(_spec(parameters=[{"target": "plant.payload", "values": ["heavy"]}]))
    with pytest.raises(ConfigurationError, match="values must be numbers; got 'heavy'"):
        validate_targets(typed, fmu_dir)


@pytest.mark.fmu
def test_unreachable_scheduler_fails_before_any_run(fmu_dir: Path, tmp_path: Path) -> None:
    spec = sweep_from_dict(_spec())
    log = tmp_path / "exec.log"
    t0 = time.monotonic()
    with pytest.raises(ConfigurationError) as info:
        run_sweep(
            spec,
            tmp_path / "out",
            fmu_dir=fmu_dir,
            scheduler="tcp://127.0.0.1:1",
            progress=False,
            exec_log=log,
        )
    assert str(info.value).startswith("cannot reach Dask scheduler tcp://127.0.0.1:1: ")
    assert time.monotonic() - t0 < 30
    assert not log.exists() and not (tmp_path / "out").exists()


@pytest.mark.fmu
@pytest.mark.slow
def test_sweep_end_to_end_on_dask_with_a_failing_run(
    fmu_dir: Path, tmp_path: Path, cluster_client: Any
) -> None:
    """6 runs on 2 worker processes; the k_pu < k_pl points fail, the others succeed;
    a run inside the sweep equals the same run done alone, bit for bit."""
    from orchestrator.engine.master import System
    from orchestrator.studies.metrics import run_metrics
    from orchestrator.studies.runs import run_experiment, system_spec

    spec = _load(
        tmp_path,
        _spec(
            parameters=[
                {"target": "plant.payload", "values": [0.0, 1.5]},
                {"target": "controller.k_pu", "values": [1100.0, 900.0, 100.0]},
            ]
        ),
    )
    out = tmp_path / "out"
    log = tmp_path / "exec.log"
    handed: list[dict[str, Any]] = []
    table = run_sweep(
        spec,
        out,
        fmu_dir=fmu_dir,
        client=cluster_client,
        progress=False,
        csv=True,
        traces=True,
        exec_log=log,
        on_batch=lambda batch: handed.extend(batch.to_pylist()),
    )
    assert [r["run_id"] for r in table] == [f"r{i:05d}-sofpd" for i in range(6)]
    # every batch handed over as it was written: the same rows, once each
    assert sorted(r["run_id"] for r in handed) == [r["run_id"] for r in table]
    by_id = {r["run_id"]: r for r in table}
    assert all(_same_rows(by_id[r["run_id"]], r) for r in handed)
    assert sorted(_exec_log(log)) == [r["run_id"] for r in table]  # each run exactly once
    assert len({r["worker_pid"] for r in table}) == 2  # both worker processes took runs
    failed = [r for r in table if r["status"] == "failed"]
    assert [r["controller.k_pu"] for r in failed] == [100.0, 100.0]
    for r in failed:
        assert "k_pl must be < k_pu; got k_pl=150, k_pu=100" in r["error"]
        assert r["completed"] is False and r["l2"] is None
    ok = [r for r in table if r["status"] == "ok"]
    assert len(ok) == 4 and all(r["completed"] and r["error"] is None for r in ok)
    assert all(math.isfinite(r["l2"]) and r["l2"] > 0 for r in ok)
    for col in ("l2_per_joint_2", "l2_transient_joint_1", "max_abs_tau_2", "kp_range_max_1"):
        assert col in ok[0]
    # files
    stored = read_results(out)
    assert len(stored) == len(table) and all(map(_same_rows, stored, table))
    assert (
        (out / "results.csv")
        .read_text()
        .splitlines()[0]
        .startswith("run_id,point,run,plant.payload,controller.k_pu,status,error,completed")
    )
    assert sorted(p.name for p in (out / "traces").iterdir()) == [f"{r['run_id']}.npz" for r in ok]
    meta = json.loads((out / "sweep.json").read_text())
    assert meta["spec_hash"] == spec.spec_hash and meta["n_runs"] == 6

    # the same runs done alone: System.run in this process, bit for bit
    exp = load_experiment("sofpd-vs-pd")
    for r in ok:
        overrides = {
            "plant": {"payload": r["plant.payload"]},
            "controller": {"k_pu": r["controller.k_pu"]},
        }
        with System(system_spec(exp, "sofpd", fmu_dir, overrides=overrides)) as system:
            alone = flatten_metrics(run_metrics(exp, system.run(0.5)))
        for k, v in alone.items():
            if k in VOLATILE:
                continue
            assert _same(r[k], v), k
    # ... and the nominal point with run_experiment
    summary = run_experiment(exp, tmp_path / "alone", fmu_dir=fmu_dir, stop_time=0.5, plots=False)
    nominal = flatten_metrics(summary["runs"]["sofpd"])
    row0 = table[0]
    assert (row0["plant.payload"], row0["controller.k_pu"]) == (0.0, 1100.0)
    for k, v in nominal.items():
        if k in VOLATILE or k == "label":
            continue
        assert _same(row0[k], v), k

    # report
    summary = write_report(spec, table, out)
    assert (out / "l2_distribution.png").stat().st_size > 1000
    assert "2 run(s) failed" in (out / "report.md").read_text()
    assert summary["runs"]["sofpd"]["ok"] == 4

    # streaming: one part per batch, every part with every column so far; the
    # folder reads as one table with pyarrow (what pandas.read_parquet calls)
    import pyarrow.parquet as pq

    parts = part_files(out)
    assert 1 <= len(parts) <= 6
    whole = pq.read_table(out / "results.parquet")
    assert whole.num_rows == 6 and set(whole.column_names) == set(stored[0])

    # resume: removing parts (and a torn temporary part, as after a kill during a
    # write) re-runs exactly the runs of those parts
    import pyarrow.dataset as ds

    dropped = [
        rid for p in parts[:-1] for rid in ds.dataset(str(p)).to_table()["run_id"].to_pylist()
    ]
    (out / "results.parquet" / f".{parts[0].name}.tmp").write_bytes(b"PAR1 torn")
    for p in parts[:-1]:
        p.unlink()
    log.unlink()
    table2 = run_sweep(
        spec, out, fmu_dir=fmu_dir, client=cluster_client, progress=False, exec_log=log
    )
    assert sorted(_exec_log(log)) == sorted(dropped)
    assert [r["run_id"] for r in table2] == [r["run_id"] for r in table]
    assert [_row_diff(a, b) for a, b in zip(table, table2, strict=True)] == [{}] * 6
    assert len(read_results(out)) == 6
    # a third run does nothing
    log.unlink()
    run_sweep(spec, out, fmu_dir=fmu_dir, client=cluster_client, progress=False, exec_log=log)
    assert _exec_log(log) == []
    # retry_failed runs the two failed runs again, and their newest rows win
    run_sweep(
        spec,
        out,
        fmu_dir=fmu_dir,
        client=cluster_client,
        progress=False,
        exec_log=log,
        retry_failed=True,
    )
    assert sorted(_exec_log(log)) == sorted(r["run_id"] for r in failed)
    assert [r["run_id"] for r in read_results(out)] == [r["run_id"] for r in table]
    log.unlink()

    # a different spec into the same folder is an error, before any run
    other = _load(tmp_path, _spec(stop_time=0.25), name="other.toml")
    with pytest.raises(ConfigurationError, match="holds results of a different sweep"):
        run_sweep(other, out, fmu_dir=fmu_dir, client=cluster_client, progress=False, exec_log=log)
    assert _exec_log(log) == []


#: Worker preload of the interruption tests: runs of points >= VARGAIN_TEST_HOLD_FROM wait
#: until the file VARGAIN_TEST_GATE exists (never, unless the test creates it).
_GATE = """
import os
import time
from pathlib import Path


def dask_setup(worker):
    from orchestrator.batch import execution

    real = execution.execute_run
    gate = Path(os.environ["VARGAIN_TEST_GATE"])
    hold_from = int(os.environ["VARGAIN_TEST_HOLD_FROM"])

    def gated(task):
        while task["point"] >= hold_from and not gate.exists():
            time.sleep(0.05)
        return real(task)

    execution.execute_run = gated
"""


def _held_sweep(tmp_path: Path, fmu_dir: Path, name: str, hold_from: int) -> tuple[list, dict]:
    """The command and environment of a 10-run CLI sweep whose runs of points >=
    ``hold_from`` cannot finish (they wait for a gate file that is never created)."""
    import tomli_w

    spec_path = _write(
        tmp_path / f"{name}.toml",
        tomli_w.dumps(
            _spec(
                name=name,
                stop_time=1.0,
                parameters=[{"target": "plant.payload", "values": [0.1 * i for i in range(10)]}],
            )
        ),
    )
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "orchestrator.cli", "sweep", str(spec_path), "--out", str(out)]
    cmd += ["--fmus", str(fmu_dir), "--workers", "2", "--quiet"]
    gate = _write(tmp_path / "gate_preload.py", _GATE)
    root = Path(__file__).resolve().parents[3]
    env = {
        **os.environ,
        "PYTHONPATH": os.pathsep.join([str(root), os.environ.get("PYTHONPATH", "")]),
        "DASK_DISTRIBUTED__WORKER__PRELOAD": json.dumps([str(gate)]),
        "VARGAIN_TEST_GATE": str(tmp_path / "never"),
        "VARGAIN_TEST_HOLD_FROM": str(hold_from),
    }
    return cmd, env


def _default_sigint() -> None:
    """In the child before exec: SIGINT back to its default action.

    A shell starts a background job (``pytest ... &``, some CI runners) with SIGINT
    ignored, and an ignored SIGINT is inherited: Python then installs no
    KeyboardInterrupt handler and the sweep would never see the interrupt.
    """
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def _wait_for_runs(out: Path, n: int, proc: subprocess.Popen, timeout: float = 300) -> set[str]:
    """Wait until ``out``'s dataset records ``n`` runs (or the process ends)."""
    deadline = time.monotonic() + timeout
    ids: set[str] = set()
    while time.monotonic() < deadline and proc.poll() is None:
        ids = {r["run_id"] for r in read_results(out)} if part_files(out) else set()
        if len(ids) >= n:
            break
        time.sleep(0.05)
    return ids


@pytest.mark.fmu
@pytest.mark.slow
def test_killed_cli_sweep_resumes_without_redoing_recorded_runs(
    fmu_dir: Path, tmp_path: Path
) -> None:
    """SIGKILL ``vargain sweep`` (and its workers) once its first batches are written,
    while the other runs cannot finish; rerun: every run is in the table exactly
    once, and no run recorded before the kill is executed again."""
    cmd, env = _held_sweep(tmp_path, fmu_dir, "kill", hold_from=2)
    out = tmp_path / "out"
    log1, log2 = tmp_path / "exec1.log", tmp_path / "exec2.log"
    proc = subprocess.Popen(
        cmd,
        env={**env, "VARGAIN_SWEEP_EXEC_LOG": str(log1)},
        start_new_session=True,  # its own process group: the kill reaches the workers too
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )
    try:
        # the first window holds four one-run batches: points 0 and 1 finish, 2 and 3 wait
        seen = _wait_for_runs(out, 2, proc)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
        _, err = proc.communicate(timeout=60)
    assert seen == {"r00000-sofpd", "r00001-sofpd"}, err
    before = [r["run_id"] for r in read_results(out)]
    assert before == ["r00000-sofpd", "r00001-sofpd"]  # the killed batches left nothing
    assert not (out / "results.csv").exists()
    del env["DASK_DISTRIBUTED__WORKER__PRELOAD"]
    rerun = subprocess.run(
        cmd,
        env={**env, "VARGAIN_SWEEP_EXEC_LOG": str(log2)},
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert rerun.returncode == 0, rerun.stderr
    second = _exec_log(log2)
    assert not set(second) & set(before)  # nothing recorded was done twice
    assert len(second) == len(set(second))
    table = read_results(out)
    ids = [r["run_id"] for r in table]
    assert ids == [f"r{i:05d}-sofpd" for i in range(10)]  # every run exactly once
    assert sorted(before + second) == ids
    assert all(r["status"] == "ok" for r in table)
    assert (out / "report.md").is_file() and (out / "l2_distribution.png").is_file()


@pytest.mark.fmu
@pytest.mark.slow
def test_ctrl_c_keeps_the_rows_written_so_far(fmu_dir: Path, tmp_path: Path) -> None:
    """SIGINT (KeyboardInterrupt) to ``vargain sweep`` while runs cannot finish: exit
    status 130, and results.parquet holds every row finished before the interruption."""
    cmd, env = _held_sweep(tmp_path, fmu_dir, "int", hold_from=2)
    out = tmp_path / "out"
    proc = subprocess.Popen(
        cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        preexec_fn=_default_sigint,
    )  # fmt: skip
    try:
        seen = _wait_for_runs(out, 2, proc)
        assert proc.poll() is None, "the held sweep ended by itself"
        os.kill(proc.pid, signal.SIGINT)
        _, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 130, err
    assert "vargain: interrupted" in err
    assert seen == {"r00000-sofpd", "r00001-sofpd"}
    assert sorted(r["run_id"] for r in read_results(out)) == sorted(seen)


@pytest.mark.fmu
@pytest.mark.slow
def test_interrupt_right_after_a_part_is_written_keeps_it_in_the_results(
    fmu_dir: Path, tmp_path: Path, cluster_client: Any, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The narrowest interrupt window: a part is durable, then KeyboardInterrupt
    arrives before the sweep's own bookkeeping sees it; the dataset holds every
    part written, and a rerun runs only what no part holds."""
    from orchestrator.batch.results import PartWriter

    spec = _load(
        tmp_path,
        _spec(parameters=[{"target": "plant.payload", "values": [0.0, 0.5, 1.0, 1.5]}]),
    )
    real_write = PartWriter.write_table
    written: list[str] = []

    def write_then_interrupt(self: PartWriter, batch: Any) -> Path:
        path = real_write(self, batch)
        ids = batch.column("run_id").to_pylist()
        written.extend(ids)
        if len(written) == len(ids):  # the first part only
            raise KeyboardInterrupt
        return path

    monkeypatch.setattr(PartWriter, "write_table", write_then_interrupt)
    out = tmp_path / "out"
    with pytest.raises(KeyboardInterrupt):
        run_sweep(spec, out, fmu_dir=fmu_dir, client=cluster_client, progress=False)
    on_disk = sorted(r["run_id"] for r in read_results(out))
    assert on_disk == sorted(written) and len(on_disk) >= 1
    monkeypatch.setattr(PartWriter, "write_table", real_write)
    log = tmp_path / "exec.log"
    table = run_sweep(
        spec, out, fmu_dir=fmu_dir, client=cluster_client, progress=False, exec_log=log
    )
    assert sorted(_exec_log(log)) == sorted(set(r["run_id"] for r in table) - set(on_disk))
    assert len(table) == 4


_CLUSTER_PROBE = """
import json, sys, time
import cloudpickle
import dask
import worker_probes
from orchestrator.batch.execution import LOCAL_CLUSTER_CONFIG, close, connect
from orchestrator.batch.execution import process_tree_cpu_s as cpu
from worker_probes import engine_imported, reused_array_faults


def settings():
    return {key: dask.config.get(key) for key in LOCAL_CLUSTER_CONFIG}


if __name__ == "__main__":
    cloudpickle.register_pickle_by_value(worker_probes)
    client, cluster = connect(None, 2)
    try:
        workers = client.run(settings)
        faults = list(client.run(reused_array_faults).values())
        imported = list(client.run(engine_imported).values())
        time.sleep(0.5)
        c0 = cpu()
        time.sleep(3.0)
        ms = 1000.0 * (cpu() - c0) / 3.0
        caller = dask.config.get("distributed.admin.tick.interval")
    finally:
        close(client, cluster)
    print(json.dumps({"workers": list(workers.values()), "ms_per_s": ms, "caller": caller,
                      "faults": faults, "imported": imported}))
"""


@pytest.mark.slow
def test_embedded_cluster_runs_with_the_lean_dask_settings_in_every_worker(
    tmp_path: Path,
) -> None:
    """The workers (other processes) get LOCAL_CLUSTER_CONFIG and the tuned allocator,
    and the idle cluster's background CPU (driver with its scheduler, two workers; a
    fresh process, so no other test's threads count) stays far below Dask's defaults
    (~100 ms/s measured)."""
    script = tmp_path / "probe.py"
    script.write_text(_CLUSTER_PROBE)
    root = Path(__file__).resolve().parents[3]
    path = [str(root), str(root / "tests"), os.environ.get("PYTHONPATH", "")]  # worker_probes
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(path)}
    p = subprocess.run(
        [sys.executable, str(script)], capture_output=True, text=True, timeout=120, env=env,
        check=False,
    )  # fmt: skip
    assert p.returncode == 0, p.stderr
    res = json.loads(p.stdout.strip().splitlines()[-1])
    assert res["workers"] == [LOCAL_CLUSTER_CONFIG] * 2
    assert res["caller"] != "1s"  # the driver's own configuration is left as it was
    # a freed 3 MiB array is reused without page faults (768 with Dask's allocator setting)
    assert max(res["faults"]) < 16
    assert res["imported"] == [True, True]  # ready for runs when the cluster is up
    assert res["ms_per_s"] < 60.0, f"idle cluster used {res['ms_per_s']:.0f} ms CPU per second"
