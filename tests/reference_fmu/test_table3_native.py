"""The compiled Table 3 evaluation against the Python (the oracle), to the bit.

Every sample time of the experiments (20 s at 2.5 ms, the sub-steps of
sample-and-hold runs), random and out-of-order times (an FMU state restored
to an earlier time re-evaluates there), other coefficients, and numpy's loops
as the core finds them.
"""

from __future__ import annotations

import numpy as np
import pytest
from fmu_helpers import python_and_native

from reference_fmu import table3_native
from reference_fmu.references import Table3Params, Table3Trajectory

H = 0.0025


@pytest.fixture(autouse=True)
def _cores(native_cores):
    return native_cores


def pair(monkeypatch: pytest.MonkeyPatch, params: Table3Params | None = None):
    """(Python trajectory, compiled trajectory) with the same coefficients."""
    return python_and_native(lambda: Table3Trajectory(params), monkeypatch)


def same(py: Table3Trajectory, nat: Table3Trajectory, times) -> None:
    for t in times:
        a, b = py.evaluate_lists(t), nat.evaluate_lists(t)
        assert np.array(a).tobytes() == np.array(b).tobytes(), f"t={t!r}: {a} != {b}"


def test_every_sample_time_of_the_experiments(monkeypatch):
    py, nat = pair(monkeypatch)
    same(py, nat, [k * H for k in range(8001)])  # the master's t_k = k h
    same(py, nat, [k * H + H for k in range(8001)])  # doStep(t_k, h) evaluates at t_k + h
    t = 0.0
    for _ in range(8 * 8000):  # sample-and-hold: h / 8 steps, times as the FMU sums them
        t = t + H / 8
        a, b = py.evaluate_lists(t), nat.evaluate_lists(t)
        assert a == b, t


def test_random_and_out_of_order_times(monkeypatch):
    py, nat = pair(monkeypatch)
    rng = np.random.default_rng(0)
    times = np.concatenate([rng.uniform(0, 20, 20_000), rng.uniform(-3, 3600, 5000)])
    same(py, nat, times.tolist())
    same(py, nat, [3.0, 1.0, 3.0, 0.0, 19.9975, 0.0025])
    q, v, a = nat.evaluate(1.25)
    assert (q.tobytes(), v.tobytes(), a.tobytes()) == tuple(x.tobytes() for x in py.evaluate(1.25))


def test_other_coefficients_and_joint_counts(monkeypatch):
    params = Table3Params(
        a=(0.1, -0.3, 1.0),
        b=(0.5, 0.0, -0.2),
        c=(0.3, 0.25, 0.1),
        omega=(2.0, 0.5, 3.7),
        beta=(1.5, 0.05, 4.0),
    )
    py, nat = pair(monkeypatch, params)
    same(py, nat, np.random.default_rng(1).uniform(0, 30, 20_000).tolist())
    py, nat = pair(monkeypatch, Table3Params(a=0.2, b=0.1, c=0.05, omega=1.3, beta=0.7))
    same(py, nat, [k * H for k in range(4001)])


def test_numpy_loops_are_found():
    assert table3_native.numpy_loop(np.exp, 1) is not None
    assert table3_native.numpy_loop(np.power, 2) is not None
    assert table3_native.numpy_loop(np.exp, 2) is None  # wrong arity: refused


def test_switch_forces_python(monkeypatch):
    monkeypatch.setenv("VARGAIN_NATIVE", "0")
    assert not table3_native.available()
    assert not Table3Trajectory().native
