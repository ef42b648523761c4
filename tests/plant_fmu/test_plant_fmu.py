"""The built plant FMUs against the pure-Python ``PlantCore``, bad inputs, FMU state.

The FMU is driven through fmpy's ``FMU2Slave`` (set ``tau``, ``fmi2DoStep``,
read ``q``/``dq``/``tau_applied``); the same zero-order-hold torque sequence
goes through a ``PlantCore`` built from the same ``PlantParams`` in the test
process.  Both run the same arithmetic, so they must agree to 1e-12.
"""

from __future__ import annotations

import math
from pathlib import Path

import fmu_helpers as fh  # tests/ is on sys.path (tests/conftest.py)
import numpy as np
import pytest

pytestmark = pytest.mark.fmu

H = 0.0025
N_JOINTS = {"cicese2": 2, "rotradi3": 3}
TAU_SCALE = {"cicese2": (40.0, 8.0), "rotradi3": (20.0, 60.0, 8.0)}


def _torques(robot: str, steps: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    scale = np.array(TAU_SCALE[robot])
    # hold each random torque for 20 steps (50 ms): sticking, sliding and reversals
    base = rng.uniform(-1.0, 1.0, size=(steps // 20 + 1, len(scale))) * scale
    return np.repeat(base, 20, axis=0)[:steps]


def _flat_params(p) -> dict:
    out = {
        "substeps": p.substeps,
        "friction": p.friction,
        "saturation": p.saturation,
        "quantization": p.quantization,
        "payload": p.payload,
        "friction_scale": p.friction_scale,
    }
    counts = p.encoder_counts_per_rev
    if isinstance(counts, int):
        out["encoder_counts_per_rev"] = counts
    for i, v in enumerate(p.q0 or ()):
        out[f"q0[{i + 1}]"] = v
    for i, v in enumerate(p.dq0 or ()):
        out[f"dq0[{i + 1}]"] = v
    return out


def _run_fmu(open_slave, path: Path, params: dict, torques: np.ndarray, n: int) -> np.ndarray:
    s = open_slave(path, "plant")
    fh.initialize(s, params)
    outs = fh.names("q", n) + fh.names("dq", n) + fh.names("tau_applied", n)
    taus = fh.names("tau", n)
    rows = []
    for k, tau in enumerate(torques):
        fh.set_reals(s, taus, tau)
        s.doStep(k * H, H)
        rows.append(fh.get_reals(s, outs))
    assert fh.messages(s) == []
    return np.array(rows)


def _run_core(params, torques: np.ndarray) -> np.ndarray:
    from plant_fmu.plant import PlantCore

    core = PlantCore(params)
    rows = []
    for tau in torques:
        core.step(tau, H)
        rows.append(np.concatenate([core.q_measured, core.dq, core.tau_applied]))
    return np.array(rows)


@pytest.mark.parametrize("robot", ["cicese2", "rotradi3"])
def test_plant_fmu_matches_core_friction_on(fmu_dir, open_slave, robot) -> None:
    from plant_fmu.plant import PlantParams

    n = N_JOINTS[robot]
    q0 = (0.3, -0.2, 0.5)[:n]
    params = PlantParams(robot=robot, friction=True, q0=q0, dq0=(0.0,) * n)
    torques = _torques(robot, 800, seed=1)
    fmu = _run_fmu(open_slave, fmu_dir / f"plant_{robot}.fmu", _flat_params(params), torques, n)
    core = _run_core(params, torques)
    dev = np.max(np.abs(fmu - core))
    assert dev <= 1e-12, dev
    # the run exercised the dynamics (motion well beyond round-off)
    assert np.max(np.abs(fmu[:, :n] - np.array(q0))) > 0.05


def test_plant_fmu_matches_core_payload_and_quantization(fmu_dir, open_slave) -> None:
    from plant_fmu.plant import PlantParams

    counts = 4096
    params = PlantParams(
        robot="cicese2",
        friction=True,
        quantization=True,
        encoder_counts_per_rev=counts,
        payload=1.5,
        q0=(0.1, 0.2),
        dq0=(0.0, 0.0),
    )
    torques = _torques("cicese2", 800, seed=2)
    fmu = _run_fmu(open_slave, fmu_dir / "plant_cicese2.fmu", _flat_params(params), torques, 2)
    core = _run_core(params, torques)
    assert np.max(np.abs(fmu - core)) <= 1e-12
    # q output quantized to 2 pi / counts steps (independent check)
    res = 2.0 * math.pi / counts
    q = fmu[:, :2]
    np.testing.assert_allclose(q / res, np.round(q / res), rtol=0, atol=1e-9)
    # and the payload changes the motion (not silently ignored)
    nominal = _run_core(
        PlantParams(
            robot="cicese2",
            friction=True,
            quantization=True,
            encoder_counts_per_rev=counts,
            q0=(0.1, 0.2),
            dq0=(0.0, 0.0),
        ),
        torques,
    )
    assert np.max(np.abs(nominal[:, :2] - q)) > 10 * res


def test_plant_nan_torque_is_discarded_and_host_survives(fmu_dir, open_slave) -> None:
    from fmpy.fmi1 import FMICallException

    path = fmu_dir / "plant_cicese2.fmu"
    s = open_slave(path, "bad_plant")
    fh.initialize(s)
    fh.set_reals(s, ["tau[1]", "tau[2]"], [float("nan"), 0.0])
    with pytest.raises(FMICallException) as info:
        s.doStep(0.0, H)
    assert info.value.status == fh.DISCARD
    msgs = fh.messages(s)
    assert any("tau" in m and "nan" in m.lower() for m in msgs), msgs
    assert any("bad_plant" in m for m in msgs)
    # a new instance of the same FMU in the same process still works
    s2 = open_slave(path, "good_plant")
    fh.initialize(s2)
    for k in range(5):
        fh.set_reals(s2, ["tau[1]", "tau[2]"], [10.0, 1.0])
        s2.doStep(k * H, H)
    q = fh.get_reals(s2, ["q[1]", "q[2]"])
    assert np.all(np.isfinite(q)) and np.any(q != 0.0)


@pytest.mark.parametrize(
    ("params", "must_contain"),
    [
        ({"substeps": 0}, ("substeps", "[1, inf]", "got substeps=0")),
        ({"payload": -1.0}, ("payload", ">= 0", "got payload=-1")),
    ],
)
def test_plant_bad_parameters_fail_initialization(fmu_dir, open_slave, params, must_contain):
    path = fmu_dir / "plant_cicese2.fmu"
    msgs = fh.init_must_fail(open_slave, path, params, "bad_param_plant")
    text = " | ".join(msgs)
    for piece in must_contain:
        assert piece in text, text
    # the host survives and the FMU still works in this process
    s = open_slave(path, "after_bad_param")
    fh.initialize(s)
    s.doStep(0.0, H)
    assert np.all(np.isfinite(fh.get_reals(s, ["q[1]", "dq[2]"])))


def _plant_run(s, torques, k0):
    rows = []
    for j, tau in enumerate(torques):
        fh.set_reals(s, ["tau[1]", "tau[2]"], tau)
        s.doStep((k0 + j) * H, H)
        rows.append(
            fh.get_reals(s, ["q[1]", "q[2]", "dq[1]", "dq[2]", "tau_applied[1]", "tau_applied[2]"])
        )
    return np.array(rows)


def test_plant_fmu_state_roundtrip(fmu_dir, open_slave) -> None:
    s = open_slave(fmu_dir / "plant_cicese2.fmu", "state_plant")
    fh.initialize(s, {"q0[1]": 0.4})
    torques = _torques("cicese2", 400, seed=3)
    _plant_run(s, torques[:200], 0)
    state = s.getFMUstate()
    first = _plant_run(s, torques[200:], 200)
    s.setFMUstate(state)
    again = _plant_run(s, torques[200:], 200)
    assert np.array_equal(first, again)
    blob = s.serializeFMUstate(state)
    assert isinstance(blob, bytes) and len(blob) > 0
    state2 = s.deSerializeFMUstate(blob)
    s.setFMUstate(state2)
    third = _plant_run(s, torques[200:], 200)
    assert np.array_equal(first, third)
    # the restored state is the mid-run one (the rerun does not restart from rest)
    assert not np.array_equal(first[0], first[-1])
    s.freeFMUstate(state)
    s.freeFMUstate(state2)
