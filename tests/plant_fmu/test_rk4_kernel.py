"""The unrolled RK4 kernel equals the plant's general stick–slip path to the bit.

Oracle: :meth:`PlantCore._rk4_mode_reference` in the all-free mode (the readable numpy
implementation of the same substep), and a hand-written RK4 on
:meth:`RobotModel.forward_dynamics` for the event checks.
"""

from __future__ import annotations

import numpy as np
import pytest

from plant_fmu.plant import _V_STICK, PlantCore, PlantParams
from plant_fmu.rk4_kernel import _source, mode_kernel, moving_kernel

DT = 0.0025 / 4


def _kernel_args(plant: PlantCore, q, dq, tau, count: int = 1):
    return (
        list(q),
        list(dq),
        list(tau),
        DT,
        count,
        plant._aba,
        np.zeros(plant.n),
        np.zeros(plant.n),
        np.zeros(plant.n),
        plant._fv_list,
        plant._fc_list,
    )


def _general(plant: PlantCore, q, dq, tau) -> tuple[np.ndarray, np.ndarray]:
    """One all-free substep through the general path (the oracle)."""
    dq = np.asarray(dq, dtype=float)
    stuck = np.zeros(plant.n, dtype=bool)
    kin = plant._fc * np.sign(dq)
    return plant._rk4_mode_reference(
        np.asarray(q, float), dq, np.asarray(tau, float), DT, stuck, kin
    )


@pytest.mark.parametrize("robot", ["cicese2", "rotradi3"])
def test_kernel_is_bit_identical_to_general_path(robot):
    plant = PlantCore(PlantParams(robot=robot))
    kernel = moving_kernel(plant.n, _V_STICK)
    rng = np.random.default_rng(7)
    checked = 0
    for _ in range(300):
        q = rng.uniform(-np.pi, np.pi, plant.n)
        dq = rng.uniform(0.2, 3.0, plant.n) * rng.choice([-1.0, 1.0], plant.n)
        tau = rng.uniform(-1.0, 1.0, plant.n) * plant._tau_max
        done, qk, dqk = kernel(*_kernel_args(plant, q, dq, tau))
        q_ref, dq_ref = _general(plant, q, dq, tau)
        reverses = np.any(np.sign(dq_ref) != np.sign(dq)) or np.any(dq_ref == 0.0)
        if reverses:
            assert done == 0
            continue
        assert done == 1
        assert np.array_equal(np.array(qk), q_ref)  # to the bit
        assert np.array_equal(np.array(dqk), dq_ref)
        checked += 1
    assert checked > 250


def test_count_substeps_equal_repeated_single_substeps():
    plant = PlantCore(PlantParams(robot="cicese2"))
    kernel = moving_kernel(2, _V_STICK)
    q, dq, tau = [0.3, -0.4], [1.5, -2.0], [10.0, 1.0]
    done4, q4, dq4 = kernel(*_kernel_args(plant, q, dq, tau, count=4))
    assert done4 == 4
    qs, dqs = q, dq
    for _ in range(4):
        done, qs, dqs = kernel(*_kernel_args(plant, qs, dqs, tau))
        assert done == 1
    assert (q4, dq4) == (qs, dqs)


def test_kernel_stops_before_a_joint_at_rest():
    plant = PlantCore(PlantParams(robot="cicese2"))
    kernel = moving_kernel(2, _V_STICK)
    done, q, dq = kernel(*_kernel_args(plant, [0.1, 0.2], [1.0, 0.5 * _V_STICK], [0.0, 0.0], 4))
    assert (done, q, dq) == (0, (0.1, 0.2), (1.0, 0.5 * _V_STICK))


def test_kernel_discards_a_substep_in_which_a_joint_stops():
    # elbow sliding slowly against its Coulomb friction and a braking torque:
    # it stops within the first substep, so nothing is committed
    plant = PlantCore(PlantParams(robot="cicese2"))
    kernel = moving_kernel(2, _V_STICK)
    done, q, dq = kernel(*_kernel_args(plant, [0.0, 0.0], [1.0, 1e-4], [0.0, -10.0], 4))
    assert (done, q, dq) == (0, (0.0, 0.0), (1.0, 1e-4))


def test_plant_step_uses_kernel_and_matches_general_substeps():
    """Four kernel substeps inside PlantCore.step == four general-path substeps."""
    p = PlantCore(
        PlantParams(robot="rotradi3", substeps=4, q0=(0.1, 0.5, -0.3), dq0=(0.8, -1.2, 2.0))
    )
    q, dq = p.q.copy(), p.dq.copy()
    tau = np.array([5.0, 20.0, -3.0])
    p.step(tau, 4 * DT)
    for _ in range(4):
        q, dq = _general(p, q, dq, tau)
    assert np.array_equal(p.q, q) and np.array_equal(p.dq, dq)


def test_default_single_substep_is_one_general_substep_while_sliding():
    """substeps=1 (the default): one kernel substep of h == one general-path substep."""
    p = PlantCore(PlantParams(robot="rotradi3", q0=(0.1, 0.5, -0.3), dq0=(0.8, -1.2, 2.0)))
    assert p.params.substeps == 1
    q, dq = p.q.copy(), p.dq.copy()
    tau = np.array([5.0, 20.0, -3.0])
    p.step(tau, DT)
    q, dq = _general(p, q, dq, tau)
    assert np.array_equal(p.q, q) and np.array_equal(p.dq, dq)


def test_stick_slip_steps_of_one_substep_equal_four():
    """A step that starts with a joint at rest runs in h/4 substeps whatever substeps is."""
    for q0, dq0, tau in (
        ((0.9, -0.6), (0.0, 0.0), (30.0, 2.0)),  # both at rest, released
        ((0.9, -0.6), (0.5, 0.0), (0.0, 0.5)),  # one at rest, one sliding
        ((0.9, -0.6), (1e-4, 0.2), (-40.0, 0.0)),  # a joint stops within the step
    ):
        one = PlantCore(PlantParams(substeps=1, q0=q0, dq0=dq0))
        four = PlantCore(PlantParams(substeps=4, q0=q0, dq0=dq0))
        steps = 0
        while steps == 0 or (one.stuck.any() and steps < 40):  # every step that starts stuck
            one.step(tau, 4 * DT)
            four.step(tau, 4 * DT)
            steps += 1
            assert np.array_equal(one.q, four.q) and np.array_equal(one.dq, four.dq)


def test_source_is_unrolled_per_joint():
    src = _source(3, 1e-12)
    assert "bt[2] = t2 - f2 * v2 - k2" in src
    assert "for " not in src  # no per-joint loops left
    with pytest.raises(ValueError, match="n must be >= 1; got n=0"):
        moving_kernel(0, 1e-12)


@pytest.mark.parametrize("robot", ["cicese2", "rotradi3"])
@pytest.mark.parametrize("viscous", [False, True])
def test_smooth_kernel_is_bit_identical_to_rk4_smooth(robot, viscous):
    plant = PlantCore(PlantParams(robot=robot, friction=False))
    fv = plant.robot.viscous if viscous else np.zeros(plant.n)
    kernel = moving_kernel(plant.n, _V_STICK, coulomb=False, viscous=viscous)
    rng = np.random.default_rng(11)
    for _ in range(100):
        q = rng.uniform(-np.pi, np.pi, plant.n)
        dq = rng.uniform(-3.0, 3.0, plant.n)
        dq[rng.integers(plant.n)] = 0.0  # no rest test: a joint at rest is integrated too
        tau = rng.uniform(-1.0, 1.0, plant.n) * plant._tau_max
        args = (list(q), list(dq), list(tau), DT, 3, plant._aba)
        bufs = (np.zeros(plant.n), np.zeros(plant.n), np.zeros(plant.n))
        done, qk, dqk = kernel(*args, *bufs, fv.tolist(), [0.0] * plant.n)
        q_ref, dq_ref = q, dq
        for _ in range(3):
            q_ref, dq_ref = plant._rk4_smooth(q_ref, dq_ref, tau, DT, fv if viscous else None)
        assert done == 3
        assert np.array_equal(np.array(qk), q_ref) and np.array_equal(np.array(dqk), dq_ref)


@pytest.mark.parametrize(
    ("robot", "stuck_joints"),
    [("cicese2", (0,)), ("cicese2", (1,)), ("rotradi3", (0,)), ("rotradi3", (1,)),
     ("rotradi3", (2,)), ("rotradi3", (0, 2)), ("rotradi3", (1, 2))],
)  # fmt: skip
def test_mode_kernel_is_bit_identical_to_numpy_reference(robot, stuck_joints):
    plant = PlantCore(PlantParams(robot=robot))
    rng = np.random.default_rng(5)
    stuck = np.zeros(plant.n, dtype=bool)
    stuck[list(stuck_joints)] = True
    for _ in range(100):
        q = rng.uniform(-np.pi, np.pi, plant.n)
        dq = rng.uniform(-3.0, 3.0, plant.n)
        dq[stuck] = 0.0
        sgn = np.sign(dq)
        kin = plant._fc * sgn
        tau = rng.uniform(-1.0, 1.0, plant.n) * plant._tau_max
        dt = DT * rng.uniform(0.1, 1.0)
        q_k, dq_k = plant._rk4_mode(q, dq, tau, dt, stuck, kin)
        q_r, dq_r = plant._rk4_mode_reference(q, dq, tau, dt, stuck, kin)
        assert np.array_equal(q_k, q_r) and np.array_equal(dq_k, dq_r)
        assert np.array_equal(q_k[stuck], q[stuck]) and np.all(dq_k[stuck] == 0.0)


def test_mode_kernel_rejects_modes_without_a_stuck_joint():
    with pytest.raises(ValueError, match="free must be 1 or 2 sorted joints"):
        mode_kernel(2, (0, 1))
