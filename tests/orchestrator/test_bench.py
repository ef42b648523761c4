"""The benchmark's measurement pieces compute what they claim (no timing asserted)."""

from __future__ import annotations

import math

import pytest

from orchestrator.benchmarks.harness import bench_boundary, bench_bridge_floor, format_table


@pytest.mark.fmu
@pytest.mark.parametrize(("exp_name", "run"), [("sofpd-vs-pd", "sofpd"), ("regulation", "sinhv")])
def test_boundary_plain_loop_runs_the_same_simulation(fmu_dir, exp_name, run):
    # the "plain loop" side of the FMU-boundary ratio steps the same cores with the
    # same parameters: the joint trajectories agree to rounding
    res = bench_boundary(exp_name, run, fmu_dir, repeats=1, stop=0.5)
    assert res["max_abs_q_difference"] <= 1e-12
    assert res["ratio"] > 0.0


@pytest.mark.fmu
def test_bridge_floor_builds_and_calls_an_empty_pythonfmu_fmu():
    fl = bench_bridge_floor(calls=200)
    for key in ("getReal_us", "setReal_us", "doStep_us"):
        assert math.isfinite(fl[key]) and fl[key] > 0.0
    expected = 3 * fl["doStep_us"] + 3 * fl["getReal_us"] + 2 * fl["setReal_us"]
    assert fl["per_step_us"] == pytest.approx(expected)
    table = format_table(
        {
            "machine": {"cpu": "x", "cores": 2, "python": "3"},
            "rtf": [],
            "breakdown": [],
            "boundary": [],
            "libcosim": [],
            "bridge_floor": fl,
            "memory": {
                "runs": 1,
                "stop_time": 1.0,
                "rss_start_mb": 1.0,
                "rss_end_mb": 1.0,
                "rss_growth_mb": 0.0,
                "peak_rss_mb": 1.0,
            },
        }
    )
    assert "pythonfmu bridge floor (empty FMU)" in table


def _bench_json(fmu_dir, *args):
    import json
    import subprocess
    import sys

    cmd = [sys.executable, "-m", "orchestrator.cli", "bench", "--json", "--quick"]
    cmd += ["--repeats", "1", "--fmus", str(fmu_dir), *args]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=900, check=False)
    assert proc.returncode == 0, proc.stderr
    return json.loads(proc.stdout)


@pytest.mark.fmu
def test_bench_json_systems_has_every_row_side_by_side(fmu_dir, tmp_path):
    """`vargain bench --json --only systems`: the floor, both kinds through the
    master, libcosim and the fmpy loop, each a median of its repeats, the
    ratios to the floor, the load; the floor steps the same system."""
    from orchestrator.benchmarks.harness import SYSTEM_ROWS, format_systems

    baseline = tmp_path / "previous.json"
    baseline.write_text(
        '{"rtf": [{"experiment": "sofpd-vs-pd", "run": "sofpd", "mode": "sampled",'
        ' "us_per_step": 50.0}]}'
    )
    res = _bench_json(fmu_dir, "--only", "systems", "--baseline", str(baseline))
    assert set(res) == {"machine", "fmu_kind", "systems"}
    (row,) = res["systems"]
    assert (row["experiment"], row["run"], row["steps"], row["repeats"]) == (
        "sofpd-vs-pd",
        "sofpd",
        800,
        1,
    )
    assert tuple(row["rows"]) == SYSTEM_ROWS
    for key in SYSTEM_ROWS:
        r = row["rows"][key]
        assert len(r["samples_us"]) == 1 and r["us_per_step"] == r["samples_us"][0] > 0
    for key in SYSTEM_ROWS[1:]:
        ratio = row["rows"][key]["us_per_step"] / row["rows"]["floor"]["us_per_step"]
        assert row["ratios"][f"{key}/floor"] == pytest.approx(ratio)
        assert row["paired_ratios"][f"{key}/floor"] == pytest.approx(ratio)  # one repeat
    assert row["ratios"]["pythonfmu/previous"] == pytest.approx(
        row["rows"]["pythonfmu"]["us_per_step"] / 50.0
    )
    assert {"reference", "controller"} <= set(row["floor_components"])
    if "plant" in row["floor_components"]:  # the plant has a standalone model
        assert row["floor_vs_standalone_max_abs_q"] <= 1e-12
    else:
        assert row["floor_missing"] == ["plant"]
    for when in ("load_before", "load_after"):
        assert set(row[when]) == {"load_1min", "load_5min", "load_15min"}
    text = "\n".join(format_systems(row))
    assert "floor: cores in a C loop, no FMI" in text and "standalone / floor" in text


@pytest.mark.fmu
def test_bench_fmu_kind_standalone_loads_the_standalone_fmus(fmu_dir):
    """`vargain bench --fmu-kind standalone --only rtf`: the standalone FMUs are the
    ones run, and every recorded signal ends where the pythonfmu run's does."""
    res = {
        k: _bench_json(fmu_dir, "--only", "rtf", "--fmu-kind", k)
        for k in ("pythonfmu", "standalone")
    }
    for kind, out in res.items():
        assert out["fmu_kind"] == kind and len(out["rtf"]) == 4
    for a, b in zip(res["pythonfmu"]["rtf"], res["standalone"]["rtf"], strict=True):
        assert b["fmu_kind"] == "standalone"
        for comp in ("controller", "reference"):
            assert "/standalone/" in b["fmus"][comp] and "/standalone/" not in a["fmus"][comp]
        assert a["last_row"].keys() == b["last_row"].keys()
        for name, value in a["last_row"].items():
            assert abs(value - b["last_row"][name]) <= 1e-12, (a["experiment"], name)
