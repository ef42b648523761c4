"""Built reference FMUs against ``reference_fmu.references`` at the same times.

Outputs after initialization belong to t_0; after ``fmi2DoStep(t_k, h)`` to
t_k + h (see ``orchestrator/reference_slave.py``).
"""

from __future__ import annotations

import math

import fmu_helpers as fh  # tests/ is on sys.path (tests/conftest.py)
import numpy as np
import pytest

pytestmark = pytest.mark.fmu

H = 0.0025


def _outs(n: int) -> list[str]:
    return fh.names("qd", n) + fh.names("dqd", n) + fh.names("ddqd", n)


def _run(s, n: int, steps: int, k0: int = 0) -> np.ndarray:
    rows = []
    for k in range(k0, k0 + steps):
        s.doStep(k * H, H)
        rows.append(fh.get_reals(s, _outs(n)))
    return np.array(rows)


def _expected(ref, n: int, steps: int, k0: int = 0) -> np.ndarray:
    rows = []
    for k in range(k0, k0 + steps):
        qd, dqd, ddqd = ref.evaluate(k * H + H)
        rows.append(np.concatenate([qd, dqd, ddqd]))
    return np.array(rows)


CASES = [
    ("reference_table3", 2, {}, "table3", {}),
    (
        "reference_setpoint3",
        3,
        {"setpoint[1]": 0.3, "setpoint[2]": -0.2, "setpoint[3]": 1.1},
        "setpoint",
        {"qd": (0.3, -0.2, 1.1)},
    ),
    ("reference_setpoint2", 2, {}, "setpoint", {"qd": (0.0, 0.0)}),
    ("reference_circle", 3, {}, "circle", {}),
    (
        "reference_circle",
        3,
        {"approach_time": 2.0, "phase": 0.5, "direction": "cw"},
        "circle",
        {"approach_time": 2.0, "phase": 0.5, "direction": "cw"},
    ),
]


@pytest.mark.parametrize(("name", "n", "params", "kind", "kwargs"), CASES)
def test_reference_fmu_matches_python(fmu_dir, open_slave, name, n, params, kind, kwargs):
    from reference_fmu.references import make_reference

    s = open_slave(fmu_dir / f"{name}.fmu", "ref")
    fh.initialize(s, params)
    ref = make_reference(kind, **kwargs)
    q0, dq0, ddq0 = ref.evaluate(0.0)
    dev0 = np.max(np.abs(fh.get_reals(s, _outs(n)) - np.concatenate([q0, dq0, ddq0])))
    assert dev0 <= 1e-12
    steps = 1600  # 4 s: table3 onset, circle approach and first part of the turn
    got = _run(s, n, steps)
    want = _expected(ref, n, steps)
    assert np.max(np.abs(got - want)) <= 1e-12
    assert np.all(np.isfinite(got))
    if kind == "setpoint":
        assert np.all(got[:, :n] == np.array(kwargs["qd"])) and np.all(got[:, n:] == 0.0)
    else:
        assert np.ptp(got[:, :n], axis=0).max() > 0.05  # it moves


def test_table3_independent_formula(fmu_dir, open_slave) -> None:
    """Table 3 of the SOF-PD paper evaluated here from its printed formula."""
    s = open_slave(fmu_dir / "reference_table3.fmu", "ref_t3")
    fh.initialize(s)
    got = _run(s, 2, 800)
    a, b, c = np.array([0.7854, 0.0872]), np.array([0.2, 0.2]), np.array([0.17, 0.2])
    for k in (0, 99, 399, 799):
        t = (k + 1) * H
        s_t = 1.0 - math.exp(-0.5 * t**3)
        qd = a + b * s_t + c * s_t * math.sin(t)
        np.testing.assert_allclose(got[k, :2], qd, rtol=0, atol=1e-14)


def test_reference_table3_fmu_state(fmu_dir, open_slave) -> None:
    s = open_slave(fmu_dir / "reference_table3.fmu", "ref_state")
    fh.initialize(s)
    _run(s, 2, 200)
    state = s.getFMUstate()
    first = _run(s, 2, 200, k0=200)
    s.setFMUstate(state)
    again = _run(s, 2, 200, k0=200)
    assert np.array_equal(first, again)
    state2 = s.deSerializeFMUstate(s.serializeFMUstate(state))
    _run(s, 2, 10, k0=400)  # move on, then jump back through the deserialized state
    s.setFMUstate(state2)
    np.testing.assert_allclose(fh.get_reals(s, _outs(2)), _expected_at(200), rtol=0, atol=1e-12)
    third = _run(s, 2, 200, k0=200)
    assert np.array_equal(first, third)
    s.freeFMUstate(state)
    s.freeFMUstate(state2)


def _expected_at(k: int) -> np.ndarray:
    from reference_fmu.references import make_reference

    qd, dqd, ddqd = make_reference("table3").evaluate(k * H)
    return np.concatenate([qd, dqd, ddqd])
