"""The compiled Table 3 evaluation against the Python (the oracle), within tolerance.

The core takes exp, sin, cos and the powers of t from libm, the Python from
numpy's vectorised loops; the two may differ by an ulp in those functions.
Tolerances (absolute): ``qd`` <= 1e-12 rad, ``dqd`` <= 1e-12 rad/s, ``ddqd``
<= 1e-11 rad/s^2 (the trajectory's values are O(1) rad, O(1) rad/s and
O(10) rad/s^2: these are a few ulps of each).  Every sample time of the
experiments (20 s at 2.5 ms, the sub-steps of sample-and-hold runs), random
and out-of-order times (an FMU state restored to an earlier time
re-evaluates there), other coefficients.
"""

from __future__ import annotations

import numpy as np
import pytest
from fmu_helpers import python_and_native

from reference_fmu import table3_native
from reference_fmu.references import Table3Params, Table3Trajectory

H = 0.0025
#: Largest |compiled - Python| allowed for qd (rad), dqd (rad/s), ddqd (rad/s^2).
TOL = (1e-12, 1e-12, 1e-11)


@pytest.fixture(autouse=True)
def _cores(native_cores):
    return native_cores


def pair(monkeypatch: pytest.MonkeyPatch, params: Table3Params | None = None):
    """(Python trajectory, compiled trajectory) with the same coefficients."""
    return python_and_native(lambda: Table3Trajectory(params), monkeypatch)


def close(py: Table3Trajectory, nat: Table3Trajectory, times) -> np.ndarray:
    """Assert every sample within :data:`TOL`; return the largest differences."""
    worst = np.zeros(3)
    for t in times:
        a, b = np.array(py.evaluate_lists(t)), np.array(nat.evaluate_lists(t))
        diff = np.abs(a - b).max(axis=1)
        assert np.all(diff <= TOL), f"t={t!r}: {a} vs {b}"
        worst = np.maximum(worst, diff)
    return worst


def test_every_sample_time_of_the_experiments(monkeypatch):
    py, nat = pair(monkeypatch)
    close(py, nat, [k * H for k in range(8001)])  # the master's t_k = k h
    close(py, nat, [k * H + H for k in range(8001)])  # doStep(t_k, h) evaluates at t_k + h
    times, t = [], 0.0
    for _ in range(8 * 8000):  # sample-and-hold: h / 8 steps, times as the FMU sums them
        t = t + H / 8
        times.append(t)
    close(py, nat, times)


def test_random_and_out_of_order_times(monkeypatch):
    py, nat = pair(monkeypatch)
    rng = np.random.default_rng(0)
    times = np.concatenate([rng.uniform(0, 20, 20_000), rng.uniform(-3, 3600, 5000)])
    close(py, nat, times.tolist())
    close(py, nat, [3.0, 1.0, 3.0, 0.0, 19.9975, 0.0025])
    for got, want, tol in zip(nat.evaluate(1.25), py.evaluate(1.25), TOL, strict=True):
        assert got.shape == want.shape == (2,) and np.max(np.abs(got - want)) <= tol


def test_other_coefficients_and_joint_counts(monkeypatch):
    params = Table3Params(
        a=(0.1, -0.3, 1.0),
        b=(0.5, 0.0, -0.2),
        c=(0.3, 0.25, 0.1),
        omega=(2.0, 0.5, 3.7),
        beta=(1.5, 0.05, 4.0),
    )
    py, nat = pair(monkeypatch, params)
    close(py, nat, np.random.default_rng(1).uniform(0, 30, 20_000).tolist())
    py, nat = pair(monkeypatch, Table3Params(a=0.2, b=0.1, c=0.05, omega=1.3, beta=0.7))
    close(py, nat, [k * H for k in range(4001)])


def test_a_core_of_another_layout_is_refused(monkeypatch):
    monkeypatch.setattr(table3_native, "ABI", table3_native.ABI + 1)
    assert not table3_native.available()
    assert not Table3Trajectory().native


def test_switch_forces_python(monkeypatch):
    monkeypatch.setenv("VARGAIN_NATIVE", "0")
    assert not table3_native.available()
    assert not Table3Trajectory().native
