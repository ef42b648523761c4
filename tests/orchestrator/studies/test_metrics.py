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
