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
