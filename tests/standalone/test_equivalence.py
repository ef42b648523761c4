"""Back to back: each standalone FMU against its Python reference, step by step.

The oracle is the readable Python (``VARGAIN_NATIVE=0``: the laws of
``controller_fmu.laws``, the references of ``reference_fmu.references``, g(q)
from pinocchio's ``computeGeneralizedGravity``), driven with the same inputs
from the same initial state; every output is compared at every step.

Tolerances: positions and velocities of the references 1e-12 rad (rad/s),
accelerations 1e-9 rad/s2; torques and gains 1e-9 N m (N m/rad, N m s/rad).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from fmu_helpers import free, get_reals, initialize, names, open_slave, set_reals

from controller_fmu.laws import LAWS, make_law
from controller_fmu.slave import fmi_name
from orchestrator.fmu_build.standalone import standalone_names
from vargain.records import flat_to_record, record_to_flat

pytestmark = pytest.mark.fmu

T = 0.0025
TAU_TOL = 1e-9
RAD_TOL = 1e-12

#: (FMU, law, n, record overrides) of every law case.
LAW_CASES = [
    ("sofpd2", "sofpd", 2, {}),
    ("sofpd2", "sofpd", 2, {"velocity_source": "measured", "rule_buffer_init": "zero"}),
    ("sofpd3", "sofpd", 3, {"qi_sign": "signed", "past_buffer_depth": 2}),
    ("pd2", "pd", 2, {}),
    (
        "pd2",
        "pd",
        2,
        {"gravity_compensation": True, "gravity_payload": 0.7, "damping": "velocity"},
    ),
    ("pd3", "pd", 3, {}),
    ("pd3", "pd", 3, {"gravity_scale": 0.9, "velocity_source": "measured"}),
    ("pid3", "pid", 3, {}),
    ("pid3", "pid", 3, {"ki[2]": 0.0, "integral_fraction": 0.05, "gravity_payload": 1.5}),
    ("tanh3", "tanh", 3, {}),
    ("pdv3", "pdv", 3, {}),
    ("pdv3", "pdv", 3, {"kv_speed_unit": "rad/s", "velocity_source": "measured"}),
    ("sinhv3", "sinhv", 3, {}),
    ("sinhv3", "sinhv", 3, {"gravity_payload": 0.3, "gravity_scale": 1.1}),
]


def _inputs(n: int, steps: int, seed: int) -> np.ndarray:
    """(steps, 4, n) inputs q, dq, qd, dqd: errors up to 0.6 rad, jumps of the
    error between samples (SOF-PD's de saturates), a smooth desired path."""
    rng = np.random.default_rng(seed)
    t = np.arange(steps) * T
    qd = 0.5 * np.sin(np.outer(t, np.arange(1, n + 1)))
    dqd = 0.5 * np.arange(1, n + 1) * np.cos(np.outer(t, np.arange(1, n + 1)))
    walk = np.cumsum(rng.normal(0.0, 0.01, (steps, n)), axis=0)
    q = qd - 0.6 * np.tanh(walk + rng.normal(0.0, 0.002, (steps, n)))
    dq = rng.normal(0.0, 1.0, (steps, n))
    return np.stack([q, dq, qd, dqd], axis=1)


def law_differences(
    path: Path, law: str, n: int, overrides: dict[str, Any], steps: int = 600
) -> dict[str, float]:
    """Max |standalone - Python| of tau, kp, kv over ``steps`` samples."""
    params_cls, _ = LAWS[law]
    template = params_cls.default(n)
    flat = {**record_to_flat(template), **overrides}
    oracle = make_law(law, flat_to_record(template, flat))
    oracle.reset()
    fmi_params = {fmi_name(k): v for k, v in overrides.items()}
    slave = open_slave(path, "b2b")
    try:
        initialize(slave, fmi_params)
        ins = [name for base in ("q", "dq", "qd", "dqd") for name in names(base, n)]
        outs = [name for base in ("tau", "kp", "kv") for name in names(base, n)]
        diff = np.zeros((3, n))
        for k, u in enumerate(_inputs(n, steps, seed=len(overrides) + 7 * n)):
            set_reals(slave, ins, u.reshape(-1))
            got = get_reals(slave, outs).reshape(3, n)
            want = oracle.step(u[0], u[1], u[2], u[3], T)
            diff = np.maximum(diff, np.abs(got - np.array([want.tau, want.kp, want.kv])))
            slave.doStep(k * T, T)
    finally:
        free(slave)
    return {sig: float(diff[row].max()) for row, sig in enumerate(("tau", "kp", "kv"))}


@pytest.mark.parametrize(("fmu", "law", "n", "overrides"), LAW_CASES)
def test_every_law_equals_its_python_reference(
    fmu: str, law: str, n: int, overrides: dict, standalone_dir: Path, monkeypatch
) -> None:
    monkeypatch.setenv("VARGAIN_NATIVE", "0")  # the oracle is the Python, not the shared core
    diffs = law_differences(standalone_dir / f"{fmu}.fmu", law, n, overrides)
    assert max(diffs.values()) <= TAU_TOL, diffs


#: (FMU, kind, n, record overrides) of every reference case.
REFERENCE_CASES = [
    ("reference_table3", "table3", 2, {}),
    ("reference_table3", "table3", 2, {"a": (0.1, -0.2), "omega": (2.0, 0.7), "beta": (3.0, 0.1)}),
    ("reference_setpoint2", "setpoint", 2, {"qd": (0.3, -1.2)}),
    ("reference_setpoint3", "setpoint", 3, {}),
    ("reference_circle", "circle", 3, {}),
    (
        "reference_circle",
        "circle",
        3,
        {"approach_time": 1.5, "direction": "cw", "elbow": "up", "phase": 0.3, "base": 0.2},
    ),
]

_REFERENCE_FMI_NAMES = {"qd": "setpoint"}


def reference_differences(
    path: Path, kind: str, n: int, overrides: dict[str, Any], steps: int = 1600
) -> dict[str, float]:
    """Max |standalone - Python| of qd, dqd, ddqd over ``steps`` communication points."""
    import dataclasses

    from reference_fmu.references import make_reference
    from reference_fmu.slave import default_reference_params

    record = dataclasses.replace(default_reference_params(kind, n), **overrides)
    fields = {f.name: getattr(record, f.name) for f in dataclasses.fields(record)}
    oracle = make_reference(kind, **fields)
    params: dict[str, float | str] = {}
    for key, value in overrides.items():
        fmi = _REFERENCE_FMI_NAMES.get(key, key)
        if isinstance(value, tuple):
            params.update({f"{fmi}[{i + 1}]": v for i, v in enumerate(value)})
        else:
            params[fmi] = value
    slave = open_slave(path, "b2b")
    outs = [name for base in ("qd", "dqd", "ddqd") for name in names(base, n)]
    diff = np.zeros((3, n))
    try:
        initialize(slave, params)
        for k in range(steps + 1):
            if k:
                slave.doStep((k - 1) * T, T)
            got = get_reals(slave, outs).reshape(3, n)
            want = np.array(oracle.evaluate(k * T))
            diff = np.maximum(diff, np.abs(got - want))
    finally:
        free(slave)
    return {sig: float(diff[row].max()) for row, sig in enumerate(("qd", "dqd", "ddqd"))}


@pytest.mark.parametrize(("fmu", "kind", "n", "overrides"), REFERENCE_CASES)
def test_every_reference_equals_its_python_reference(
    fmu: str, kind: str, n: int, overrides: dict, standalone_dir: Path, monkeypatch
) -> None:
    monkeypatch.setenv("VARGAIN_NATIVE", "0")
    diffs = reference_differences(standalone_dir / f"{fmu}.fmu", kind, n, overrides)
    assert diffs["qd"] <= RAD_TOL and diffs["dqd"] <= RAD_TOL, diffs
    assert diffs["ddqd"] <= TAU_TOL, diffs


@pytest.mark.parametrize(("fmu", "robot", "n"), [("pd2", "cicese2", 2), ("pd3", "rotradi3", 3)])
@pytest.mark.parametrize("payload", [0.0, 2.5])
def test_gravity_equals_pinocchio(
    fmu: str, robot: str, n: int, payload: float, standalone_dir: Path
) -> None:
    """With K_p = K_v = 0 the PD's torque is g(q): pinocchio's computeGeneralizedGravity."""
    from robot_models.model import load_robot

    model = load_robot(robot, payload=payload)
    rng = np.random.default_rng(3)
    params: dict[str, Any] = {"gravity_compensation": True, "gravity_payload": payload}
    params.update({f"K{g}[{i + 1}]": 0.0 for g in "pv" for i in range(n)})
    slave = open_slave(standalone_dir / f"{fmu}.fmu", "gravity")
    worst = 0.0
    try:
        initialize(slave, params)
        for k in range(200):
            q = rng.uniform(-math.pi, math.pi, n)
            set_reals(slave, names("q", n), q)
            got = get_reals(slave, names("tau", n))
            worst = max(worst, float(np.max(np.abs(got - model.gravity(q)))))
            slave.doStep(k * T, T)
    finally:
        free(slave)
    assert worst <= TAU_TOL


PLANTS = [n for n in standalone_names() if n.startswith("plant_")]


def _plant_run(path: Path, n: int, params: dict[str, Any], seed: int) -> np.ndarray:
    """Random torques (stretches of zero: sticking and break-away) over steps of
    T, T/2 and 2T; q, dq, tau_applied after every step."""
    rng = np.random.default_rng(seed)
    limit = np.array([150.0, 15.0] if n == 2 else [50.0, 150.0, 15.0])
    slave = open_slave(path, "plant")
    rows, t = [], 0.0
    outs = [name for base in ("q", "dq", "tau_applied") for name in names(base, n)]
    try:
        initialize(slave, params)
        for k in range(1200):
            tau = rng.uniform(-0.4, 0.4, n) * limit if (k // 100) % 3 else np.zeros(n)
            h = (T, T / 2, 2 * T)[k % 3]
            set_reals(slave, names("tau", n), tau)
            slave.doStep(t, h)
            t += h
            rows.append(get_reals(slave, outs))
        state = slave.getFMUstate()
        blob = slave.serializeFMUstate(state)
        tail = [get_reals(slave, outs)]
        for k in range(50):
            set_reals(slave, names("tau", n), limit * 0.2)
            slave.doStep(t + k * T, T)
            tail.append(get_reals(slave, outs))
        try:
            restored = slave.deSerializeFMUstate(blob)
            slave.setFMUstate(restored)
        except Exception as exc:
            raise AssertionError(f"{exc}; the FMU logged: {slave.log}") from exc
        again = [get_reals(slave, outs)]
        for k in range(50):
            set_reals(slave, names("tau", n), limit * 0.2)
            slave.doStep(t + k * T, T)
            again.append(get_reals(slave, outs))
        assert np.array_equal(np.array(again), np.array(tail))  # the state continues exactly
        slave.freeFMUstate(state)
        slave.freeFMUstate(restored)
    finally:
        free(slave)
    return np.array(rows)


@pytest.mark.skipif(not PLANTS, reason="the plant core has no C API (plant_core.h) in this tree")
@pytest.mark.parametrize("name", PLANTS or ["plant"])
@pytest.mark.parametrize(
    "params",
    [{}, {"payload": 1.0, "quantization": True, "substeps": 2}, {"friction": False}],
)
def test_the_plant_equals_its_pythonfmu_twin(
    name: str, params: dict, fmu_dir: Path, standalone_dir: Path
) -> None:
    from robot_models.model import robot_dof

    n = robot_dof(name.removeprefix("plant_"))
    twin = _plant_run(fmu_dir / f"{name}.fmu", n, params, seed=4)
    alone = _plant_run(standalone_dir / f"{name}.fmu", n, params, seed=4)
    q, rest = np.abs(alone - twin)[:, : 2 * n], np.abs(alone - twin)[:, 2 * n :]
    assert q.max() <= RAD_TOL and rest.max() <= TAU_TOL


@pytest.mark.parametrize(
    ("law", "n", "overrides"), [(law, n, ov) for _, law, n, ov in LAW_CASES if law != "sofpd"]
)
def test_the_compiled_law_core_equals_the_python_law(
    law: str, n: int, overrides: dict, native_cores, monkeypatch
) -> None:
    """The standalone FMUs' law core itself, driven through its binding (no FMI shell)."""
    from controller_fmu.laws import laws_native

    assert laws_native.available()
    params_cls, _ = LAWS[law]
    template = params_cls.default(n)
    params = flat_to_record(template, {**record_to_flat(template), **overrides})
    core = laws_native.LawCore(law, params, T)
    monkeypatch.setenv("VARGAIN_NATIVE", "0")
    oracle = make_law(law, params)
    worst = 0.0
    for k, u in enumerate(_inputs(n, 400, seed=k_seed(law, n))):
        if k == 200:
            snap = core.snapshot()
        got = np.array(core.run(*u))
        if k == 200:
            at_200 = got
        want = oracle.step(u[0], u[1], u[2], u[3], T)
        worst = max(worst, float(np.max(np.abs(got - np.array([want.tau, want.kp, want.kv])))))
    core.restore(snap)  # the same sample again from the same state
    assert np.array_equal(np.array(core.run(*_inputs(n, 400, seed=k_seed(law, n))[200])), at_200)
    assert core.run([math.nan] * n, [0.0] * n, [0.0] * n, [0.0] * n) is None
    assert worst <= TAU_TOL


def k_seed(law: str, n: int) -> int:
    """A seed per law (the inputs differ between laws)."""
    return sum(map(ord, law)) + n
