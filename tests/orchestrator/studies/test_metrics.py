"""The papers' L2 norm (SOF-PD §4.4): the one-pass form against the definition."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import trapezoid

from orchestrator.studies.metrics import l2_norm, l2_norms, l2_per_joint


@pytest.mark.parametrize("window", [None, (0.5, 1.5), (1.9, 2.0), (3.0, 4.0)])
def test_one_pass_l2_equals_the_definition(window) -> None:
    rng = np.random.default_rng(7)
    t = np.arange(801) * 0.0025
    e = rng.normal(size=(801, 3)) * np.array([1e-3, 0.2, 5.0])
    total, per_joint = l2_norms(t, e, window)
    if window == (3.0, 4.0):  # no sample inside: undefined
        assert math.isnan(total) and all(math.isnan(x) for x in per_joint)
        return
    a, b = window or (0.0, 2.0)
    inside = (t >= a - 1e-9) & (t <= b + 1e-9)
    ti, ei = t[inside], e[inside]
    oracle = math.sqrt(trapezoid(np.sum(ei**2, axis=1), ti) / (ti[-1] - ti[0]))
    assert total == pytest.approx(oracle, rel=1e-13)
    assert total == pytest.approx(l2_norm(t, e, window), rel=1e-13)
    assert per_joint == pytest.approx(l2_per_joint(t, e, window), rel=1e-13)


def test_one_pass_l2_does_not_depend_on_the_memory_layout() -> None:
    rng = np.random.default_rng(3)
    t = np.arange(1001) * 0.0025
    e = rng.normal(size=(1001, 2))
    assert l2_norms(t, e) == l2_norms(t, np.asfortranarray(e))
    assert l2_norms(t, e) == l2_norms(t, np.hstack([e, e])[:, :2])  # a strided view


def _result(rng, n_samples: int, *, gains: bool, completed: bool = True, n: int = 2):
    from orchestrator.engine.master import SimulationResult

    joints = range(1, n + 1)
    names = [f"reference.qd[{i}]" for i in joints] + [f"plant.q[{i}]" for i in joints]
    names += [f"controller.tau[{i}]" for i in joints]
    if gains:
        names += [f"controller.{g}[{i}]" for g in ("kp", "kv") for i in joints]
    values = rng.normal(size=(n_samples, len(names))) * 50.0  # some torques saturate
    return SimulationResult(
        time=np.arange(n_samples) * 0.0025,
        names=names,
        units=[""] * len(names),
        values=values,
        completed=completed,
        error=None if completed else "stopped",
        wall_time=0.01,
    )


def test_metrics_of_a_stack_of_runs_are_those_of_each_run_alone() -> None:
    """A sweep's batch (two controllers, a run cut short, one of one sample) in one call:
    every entry equals, to the bit, the run's metrics alone, and those equal the
    definitions (L2 of the trapezoidal rule, peaks, saturation against the limits)."""
    from orchestrator.studies.experiments import load_experiment
    from orchestrator.studies.metrics import STACK_RUNS, run_metrics, run_metrics_many
    from orchestrator.studies.robots import torque_limits

    exp = load_experiment("sofpd-vs-pd")
    rng = np.random.default_rng(11)
    results = [_result(rng, 1001, gains=i % 2 == 0) for i in range(STACK_RUNS + 5)]
    results.insert(7, _result(rng, 300, gains=True, completed=False))
    results.insert(9, _result(rng, 1, gains=False))
    many = run_metrics_many(exp, results)
    assert len(many) == len(results)
    for entry, result in zip(many, results, strict=True):
        alone = run_metrics(exp, result)
        assert repr(entry) == repr(alone)  # the same numbers (nan included), the same keys
        if len(result.time) < 2:
            assert "l2" not in entry and entry["steps"] == 0
            continue
        t = result.time
        e = result.signal("reference", "qd", 2) - result.signal("plant", "q", 2)
        assert entry["l2"] == pytest.approx(l2_norm(t, e), rel=1e-13)
        assert entry["l2_windows"]["transient"]["l2"] == pytest.approx(
            l2_norm(t, e, (0.0, 2.0)), rel=1e-13
        )
        tau = np.abs(result.signal("controller", "tau", 2))
        assert entry["max_abs_tau"] == tau.max(axis=0).tolist()
        over = (tau > np.asarray(torque_limits(exp.robot)) + 1e-12).any(axis=1)
        assert entry["saturated_fraction"] == over.mean()
        assert entry["final_error"] == e[-1].tolist()
        if "controller.kp[1]" in result.names:
            kp = result.signal("controller", "kp", 2)
            assert entry["kp_range"] == [[kp[:, i].min(), kp[:, i].max()] for i in range(2)]
            assert entry["kp_initial"] == kp[0].tolist()
        else:
            assert "kp_range" not in entry


@pytest.mark.parametrize("name", ["sofpd-vs-pd", "circle"])
def test_flat_entries_are_the_flattened_entries(name: str) -> None:
    """``flat=True`` (a sweep row's columns, built column by column) gives exactly
    flatten_metrics of each nested entry, keys in the same order, for a mixed batch."""
    from orchestrator.batch.results import flatten_metrics
    from orchestrator.studies.experiments import load_experiment
    from orchestrator.studies.metrics import run_metrics_many

    exp = load_experiment(name)
    rng = np.random.default_rng(2)
    results = [_result(rng, 801, gains=i % 3 != 0, n=exp.n) for i in range(9)]
    results.insert(4, _result(rng, 120, gains=True, completed=False, n=exp.n))
    results.insert(2, _result(rng, 1, gains=True, n=exp.n))
    nested = run_metrics_many(exp, results)
    flat = run_metrics_many(exp, results, flat=True)
    assert repr(flat) == repr([flatten_metrics(e) for e in nested])
    assert [list(f) for f in flat] == [list(flatten_metrics(e)) for e in nested]


def test_tip_positions_are_the_planar_forward_kinematics_of_each_sample() -> None:
    """The vectorized tip positions against reference_fmu.references.planar_fk, the
    papers' planar arm, sample by sample (to rounding: NumPy's sin and cos)."""
    from orchestrator.studies.experiments import load_experiment
    from orchestrator.studies.metrics import tip_positions
    from orchestrator.studies.robots import link_lengths
    from reference_fmu.references import planar_fk

    exp = load_experiment("circle")
    l1, l2 = link_lengths(exp.robot)
    q = np.random.default_rng(4).uniform(-4.0, 4.0, size=(500, 3))
    want = np.array([planar_fk(a[1], a[2], l1, l2) for a in q])
    np.testing.assert_allclose(tip_positions(exp, q), want, rtol=0, atol=1e-15)
