"""The compiled Cartesian circle (``circle_core.c``) against the Python (the oracle).

The core solves the 2x2 Jacobian systems and the approach's end conditions in
closed form, the Python with ``numpy.linalg.solve``.  Tolerances (absolute):
``qd`` <= 1e-12 rad, ``dqd`` <= 1e-12 rad/s, ``ddqd`` <= 1e-11 rad/s^2, at every
sample of 30 s of the circle (both directions, both elbows, with and without
the quintic approach, before t = 0 and out of order).
"""

from __future__ import annotations

import numpy as np
import pytest
from fmu_helpers import python_and_native

from reference_fmu import circle_native
from reference_fmu.references import CartesianCircle, CircleParams

H = 0.0025
#: Largest |compiled - Python| allowed for qd (rad), dqd (rad/s), ddqd (rad/s^2).
TOL = (1e-12, 1e-12, 1e-11)

CASES = [
    CircleParams(),
    CircleParams(direction="cw", elbow="up", phase=1.0, base=0.3),
    CircleParams(approach_time=2.0, q_start=(0.1, -0.2, 0.4)),
    CircleParams(radius=0.1, center=(0.2, -0.5), period=5.0, approach_time=0.5, elbow="up"),
]


@pytest.fixture(autouse=True)
def _cores(native_cores):
    return native_cores


@pytest.mark.parametrize("params", CASES, ids=["paper", "cw-up", "approach", "small-fast"])
def test_every_sample_within_tolerance(monkeypatch, params):
    py, nat = python_and_native(lambda: CartesianCircle(params), monkeypatch)
    rng = np.random.default_rng(3)
    times = [k * H for k in range(-40, 12001)] + rng.uniform(-1, 60, 2000).tolist()
    for t in times:
        a, b = np.array(py.evaluate_lists(t)), np.array(nat.evaluate_lists(t))
        assert np.all(np.abs(a - b).max(axis=1) <= TOL), f"t={t!r}: {a} vs {b}"
    for got, want, tol in zip(nat.evaluate(1.5), py.evaluate(1.5), TOL, strict=True):
        assert got.shape == want.shape == (3,) and np.max(np.abs(got - want)) <= tol


def test_bad_time_is_refused_on_both_paths(monkeypatch):
    py, nat = python_and_native(CartesianCircle, monkeypatch)
    for ref in (py, nat):
        with pytest.raises(ValueError, match="t must be finite"):
            ref.evaluate_lists(float("nan"))


def test_switch_forces_python(monkeypatch):
    monkeypatch.setenv("VARGAIN_NATIVE", "0")
    assert not circle_native.available()
    assert not CartesianCircle().native
