"""The laws on the compiled core (``laws_core.c``) against the Python laws (the oracle).

PD, PID (eq. 34), Tanh (eq. 35), PDv (eq. 4) and SINHv (eq. 7) with g(q):
the law object built with ``VARGAIN_NATIVE=0`` runs the readable Python
(g(q) from pinocchio's ``computeGeneralizedGravity``), the one built with the
library runs every step as one call of the core (g(q) from the URDF's numbers
in C).  Back to back, per step from identical states (the compiled law is
given the Python law's state before every step) and free running over 600
samples.  Tolerances: tau, kp, kv <= 1e-9 (N m, N m/rad, N m s/rad); g(q)
alone <= 1e-12 N m; the states (previous position, PID integral) <= 1e-15.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest
from fmu_helpers import python_and_native

from controller_fmu.laws import LAWS, laws_native, make_law
from controller_fmu.laws.gravity import make_gravity
from vargain.errors import ParameterError
from vargain.records import flat_to_record, record_to_flat

T = 0.0025
TAU_TOL = 1e-9
GRAVITY_TOL = 1e-12
STATE_TOL = 1e-15

#: (law, n, record overrides): every law, both velocity sources, both dampings,
#: payloads, scales, the speed unit of eq. (33), a joint without integral.
CASES = [
    ("pd", 2, {}),
    ("pd", 2, {"gravity_compensation": True, "gravity_payload": 0.7, "damping": "velocity"}),
    ("pd", 3, {}),
    ("pd", 3, {"gravity_scale": 0.9, "velocity_source": "measured"}),
    ("pid", 3, {}),
    ("pid", 3, {"ki[2]": 0.0, "integral_fraction": 0.05, "gravity_payload": 1.5}),
    ("tanh", 3, {}),
    ("tanh", 3, {"velocity_source": "measured", "gravity_scale": 0.0}),
    ("pdv", 3, {}),
    ("pdv", 3, {"kv_speed_unit": "rad/s", "velocity_source": "measured"}),
    ("sinhv", 3, {}),
    ("sinhv", 3, {"gravity_payload": 0.3, "gravity_scale": 1.1}),
]
IDS = [f"{law}{n}-{k}" for k, (law, n, _) in enumerate(CASES)]


@pytest.fixture(autouse=True)
def _cores(native_cores):
    return native_cores


def params_of(law: str, n: int, overrides: dict[str, Any]) -> Any:
    template = LAWS[law][0].default(n)
    return flat_to_record(template, {**record_to_flat(template), **overrides})


def inputs(n: int, steps: int, seed: int) -> np.ndarray:
    """(steps, 4, n): q, dq, qd, dqd with errors up to ~1 rad and noisy velocities."""
    rng = np.random.default_rng(seed)
    t = np.arange(steps) * T
    qd = 0.8 * np.sin(np.outer(t, np.arange(1, n + 1)))
    dqd = 0.8 * np.arange(1, n + 1) * np.cos(np.outer(t, np.arange(1, n + 1)))
    q = qd - np.tanh(np.cumsum(rng.normal(0.0, 0.02, (steps, n)), axis=0))
    dq = rng.normal(0.0, 1.0, (steps, n))
    return np.stack([q, dq, qd, dqd], axis=1)


def outputs(out: Any) -> np.ndarray:
    return np.array([out.tau, out.kp, out.kv])


@pytest.mark.parametrize(("law", "n", "overrides"), CASES, ids=IDS)
def test_per_step_from_identical_states(law, n, overrides, monkeypatch):
    params = params_of(law, n, overrides)
    py, nat = python_and_native(lambda: make_law(law, params), monkeypatch)
    worst = 0.0
    for k, u in enumerate(inputs(n, 600, seed=k_seed(law, n))):
        nat.set_state(py.get_state())  # the same state before this step
        want, got = py.step(*u, T), nat.step(*u, T)
        worst = max(worst, float(np.max(np.abs(outputs(got) - outputs(want)))))
        assert worst <= TAU_TOL, k
    assert worst <= TAU_TOL


@pytest.mark.parametrize(("law", "n", "overrides"), CASES, ids=IDS)
def test_free_running_and_state_capture(law, n, overrides, monkeypatch):
    params = params_of(law, n, overrides)
    py, nat = python_and_native(lambda: make_law(law, params), monkeypatch)
    seq = inputs(n, 600, seed=k_seed(law, n) + 1)
    snap = None
    for k, u in enumerate(seq):
        if k == 300:
            snap, state = nat.snapshot(), nat.get_state()
        rows_py, rows_nat = py.step_lists(*u, T), nat.step_lists(*u, T)
        assert np.max(np.abs(np.array(rows_nat) - np.array(rows_py))) <= TAU_TOL, k
        if k == 300:
            at_300 = rows_nat
    a, b = py.get_state(), nat.get_state()
    assert a["steps"] == b["steps"] == 600
    assert _state_gap(a, b) <= STATE_TOL
    nat.restore(snap)  # the same sample again from the same state: the same bits
    assert nat.step_lists(*seq[300], T) == at_300
    nat.reset()
    nat.set_state(state)
    assert nat.step_lists(*seq[300], T) == at_300
    nat.reset()
    py.reset()
    want, got = py.step(*seq[0], T), nat.step(*seq[0], T)
    assert np.max(np.abs(outputs(got) - outputs(want))) <= TAU_TOL


@pytest.mark.parametrize(("law", "n", "overrides"), CASES[::2], ids=IDS[::2])
def test_a_snapshot_before_the_first_step(law, n, overrides, monkeypatch):
    """What the controller FMU does at every sample: restore the committed state, step."""
    params = params_of(law, n, overrides)
    py, nat = python_and_native(lambda: make_law(law, params), monkeypatch)
    committed = (py.snapshot(), nat.snapshot())  # before any step: no period in it
    for u in inputs(n, 50, seed=7):
        py.restore(committed[0])
        nat.restore(committed[1])
        py.step(*u, T), nat.step(*u, T)  # evaluated once, then again from the committed state
        py.restore(committed[0])
        nat.restore(committed[1])
        want, got = py.step(*u, T), nat.step(*u, T)
        assert np.all(np.isfinite(outputs(got)))
        assert np.max(np.abs(outputs(got) - outputs(want))) <= TAU_TOL
        committed = (py.snapshot(), nat.snapshot())


def _state_gap(a: dict, b: dict) -> float:
    """Largest difference of the previous positions and PID integrals of two states."""
    qa, qb = a["velocity"]["q_prev"], b["velocity"]["q_prev"]
    gap = float(np.max(np.abs(np.array(qa) - np.array(qb))))
    if "z" in a["extra"]:
        gap = max(gap, float(np.max(np.abs(np.array(a["extra"]["z"]) - b["extra"]["z"]))))
    return gap


@pytest.mark.parametrize(
    ("robot", "n", "payload", "scale"),
    [
        ("cicese2", 2, 0.0, 1.0),
        ("cicese2", 2, 0.7, 1.0),
        ("rotradi3", 3, 0.0, 1.0),
        ("rotradi3", 3, 1.5, 0.9),
    ],
)
def test_the_compiled_gravity_term_equals_pinocchio(robot, n, payload, scale):
    law = "pd" if n == 2 else "pid"
    params = params_of(
        law,
        n,
        {
            "robot": robot,
            "gravity_payload": payload,
            "gravity_scale": scale,
            **({"gravity_compensation": True} if law == "pd" else {}),
        },
    )
    core = laws_native.LawCore(law, params, T)
    oracle = make_gravity(params)
    rng = np.random.default_rng(11)
    worst = 0.0
    for q in rng.uniform(-math.pi, math.pi, (2000, n)):
        worst = max(worst, float(np.max(np.abs(np.array(core.gravity(q)) - oracle(q)))))
    assert worst <= GRAVITY_TOL


def test_inputs_the_core_does_not_take_run_the_python_checks(monkeypatch):
    params = params_of("pid", 3, {})
    py, nat = python_and_native(lambda: make_law("pid", params), monkeypatch)
    seq = inputs(3, 20, seed=2)
    for u in seq[:10]:
        py.step(*u, T)
        nat.step(*u, T)
    # a (1, n) array: not the core's 1-d input; the Python coerces it, with the core's state
    u = seq[10]
    want = py.step(u[0][None, :], u[1], u[2], u[3], T)
    got = nat.step(u[0][None, :], u[1], u[2], u[3], T)
    assert np.max(np.abs(outputs(got) - outputs(want))) <= TAU_TOL
    assert np.max(np.abs(nat.integral - py.integral)) <= STATE_TOL
    for bad, message in [
        ((np.array([0.0, math.nan, 0.0]), u[1], u[2], u[3], T), r"q must be finite; got q\[2\]"),
        ((u[0], u[1][:2], u[2], u[3], T), "dq must have 3 entries"),
        ((u[0], u[1], u[2], u[3], -T), "h must be"),
        ((u[0], "abc", u[2], u[3], T), "dq must be"),
    ]:
        before = nat.get_state()
        for law in (py, nat):
            with pytest.raises(ParameterError, match=message):
                law.step(*bad)
        assert nat.get_state() == before  # a refused step leaves the state alone
    for u in seq[11:]:  # and the laws go on together
        want, got = py.step(*u, T), nat.step(*u, T)
        assert np.max(np.abs(outputs(got) - outputs(want))) <= TAU_TOL


def test_a_given_gravity_callable_keeps_the_python_path():
    params = params_of("tanh", 3, {})
    law = make_law("tanh", params)
    assert law.native
    custom = LAWS["tanh"][1](params, gravity=lambda q: np.zeros(3))
    assert not custom.native
    assert np.array_equal(
        custom.step(np.zeros(3), np.zeros(3), np.zeros(3), np.zeros(3), T).tau, np.zeros(3)
    )


def test_switch_and_foreign_layout_force_python(monkeypatch):
    params = params_of("sinhv", 3, {})
    monkeypatch.setattr(laws_native, "ABI", laws_native.ABI + 1)
    assert not laws_native.available() and not make_law("sinhv", params).native
    monkeypatch.undo()
    monkeypatch.setenv("VARGAIN_NATIVE", "0")
    assert not laws_native.available() and not make_law("sinhv", params).native


def k_seed(law: str, n: int) -> int:
    """A seed per law (the inputs differ between laws)."""
    return sum(map(ord, law)) + n
