"""Tests of robot_models.model against the closed form of robots.md (tests/plant_fmu/plant_oracle.py)."""

from __future__ import annotations

import xml.etree.ElementTree as ET

import numpy as np
import pinocchio as pin
import plant_oracle as o
import pytest

from robot_models.model import ROBOTS, joint_parameters, load_robot, robot_dof, urdf_path
from vargain.errors import ParameterError

N_RANDOM = 1000


@pytest.fixture(scope="module")
def cicese2():
    return load_robot("cicese2")


@pytest.fixture(scope="module")
def rotradi3():
    return load_robot("rotradi3")


def _random_states(n: int, count: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    return rng.uniform(-np.pi, np.pi, (count, n)), rng.uniform(-5.0, 5.0, (count, n))


# ---------------------------------------------------------------------- cicese2
def test_cicese2_matches_closed_form(cicese2):
    Q, DQ = _random_states(2, N_RANDOM, seed=0)
    for q, dq in zip(Q, DQ, strict=True):
        np.testing.assert_allclose(cicese2.mass_matrix(q), o.mass_matrix(q), rtol=0, atol=1e-10)
        np.testing.assert_allclose(
            cicese2.coriolis_matrix(q, dq), o.coriolis(q, dq), rtol=0, atol=1e-10
        )
        np.testing.assert_allclose(cicese2.gravity(q), o.gravity(q), rtol=0, atol=1e-10)


def test_cicese2_mass_matrix_spd_and_skew_property(cicese2):
    Q, DQ = _random_states(2, N_RANDOM, seed=1)
    for q, dq in zip(Q, DQ, strict=True):
        M = cicese2.mass_matrix(q)
        np.testing.assert_array_equal(M, M.T)
        assert np.linalg.eigvalsh(M).min() > 0.0
        # M' analytically (oracle) and by central difference along dq
        eps = 1e-6
        Mdot_fd = (cicese2.mass_matrix(q + eps * dq) - cicese2.mass_matrix(q - eps * dq)) / (
            2 * eps
        )
        np.testing.assert_allclose(Mdot_fd, o.mass_matrix_dot(q, dq), atol=1e-7)
        S = o.mass_matrix_dot(q, dq) - 2.0 * cicese2.coriolis_matrix(q, dq)
        np.testing.assert_allclose(S, -S.T, atol=1e-12)


def test_cicese2_gravity_reference_value(cicese2):
    # robots.md: g(pi/2, 0) = ((m1 lc1 + m2 l1) g + m2 lc2 g, m2 lc2 g)
    np.testing.assert_allclose(
        cicese2.gravity(np.array([np.pi / 2, 0.0])), [40.2928, 1.8270], atol=1e-4
    )


def test_cicese2_tip_and_energy(cicese2):
    Q, DQ = _random_states(2, 200, seed=2)
    for q, dq in zip(Q, DQ, strict=True):
        np.testing.assert_allclose(cicese2.tip_position(q), o.tip(q), atol=1e-12)
        np.testing.assert_allclose(
            cicese2.kinetic_energy(q, dq), 0.5 * dq @ o.mass_matrix(q) @ dq, rtol=1e-12
        )
        np.testing.assert_allclose(cicese2.potential_energy(q), o.potential(q), atol=1e-10)
    # the tip hangs straight down at q = 0
    np.testing.assert_allclose(cicese2.tip_position(np.zeros(2)), [0.0, -0.9], atol=1e-15)


def test_cicese2_attributes_from_urdf(cicese2):
    assert cicese2.name == "cicese2" and cicese2.n == 2
    np.testing.assert_array_equal(cicese2.tau_max, o.TAU_MAX)
    np.testing.assert_array_equal(cicese2.viscous, o.FV)
    np.testing.assert_array_equal(cicese2.coulomb, o.FC)
    assert cicese2.link_lengths == pytest.approx((o.L1, o.L2), abs=1e-15)
    assert cicese2.shoulder_height == 0.0


# ---------------------------------------------------------------------- rotradi3
def _rotradi_base_inertia(q: np.ndarray) -> float:
    """M11 of rotradi3 under the documented isotropic-link-inertia assumption."""
    r1 = o.LC1 * np.sin(q[1])
    r2 = o.L1 * np.sin(q[1]) + o.LC2 * np.sin(q[1] + q[2])
    return o.BASE_INERTIA + o.I1 + o.I2 + o.M1 * r1**2 + o.M2 * r2**2


def test_rotradi3_structure(rotradi3):
    Q, DQ = _random_states(3, N_RANDOM, seed=3)
    for q, dq in zip(Q, DQ, strict=True):
        M = rotradi3.mass_matrix(q)
        np.testing.assert_array_equal(M, M.T)
        assert np.linalg.eigvalsh(M).min() > 0.0
        eps = 1e-6
        Mdot = (rotradi3.mass_matrix(q + eps * dq) - rotradi3.mass_matrix(q - eps * dq)) / (2 * eps)
        S = Mdot - 2.0 * rotradi3.coriolis_matrix(q, dq)
        np.testing.assert_allclose(S, -S.T, atol=1e-7)
        g = rotradi3.gravity(q)
        assert abs(g[0]) < 1e-12  # no gravity torque about the vertical base axis
        # the shoulder/elbow sub-chain is the cicese2 arm, whatever q1 is
        np.testing.assert_allclose(g[1:], o.gravity(q[1:]), atol=1e-10)
        np.testing.assert_allclose(M[1:, 1:], o.mass_matrix(q[1:]), atol=1e-10)
        np.testing.assert_allclose(M[0, 0], _rotradi_base_inertia(q), atol=1e-10)
        # base decoupled from the planar pair in M (arm plane contains the base axis)
        np.testing.assert_allclose(M[0, 1:], 0.0, atol=1e-12)
        # with the base at rest, the planar Coriolis block is cicese2's
        dq0 = dq.copy()
        dq0[0] = 0.0
        np.testing.assert_allclose(
            rotradi3.coriolis_matrix(q, dq0)[1:, 1:], o.coriolis(q[1:], dq0[1:]), atol=1e-10
        )


def test_rotradi3_tip_position(rotradi3):
    Q, _ = _random_states(3, 200, seed=4)
    for q in Q:
        x, z = o.tip(q[1:])
        expected = [x * np.cos(q[0]), x * np.sin(q[0]), o.BASE_HEIGHT + z]
        np.testing.assert_allclose(rotradi3.tip_position(q), expected, atol=1e-12)
    assert rotradi3.shoulder_height == pytest.approx(o.BASE_HEIGHT, abs=1e-15)


def test_rotradi3_attributes_from_urdf(rotradi3):
    np.testing.assert_array_equal(rotradi3.tau_max, o.TAU_MAX3)
    np.testing.assert_array_equal(rotradi3.viscous, o.FV3)
    np.testing.assert_array_equal(rotradi3.coulomb, o.FC3)


# ---------------------------------------------------------------------- payload
@pytest.mark.parametrize("payload", [0.5, 2.0, 7.3])
def test_payload_changes_gravity_by_tip_lever(payload):
    robot = load_robot("cicese2", payload=payload)
    base = load_robot("cicese2")
    Q, _ = _random_states(2, 200, seed=5)
    for q in Q:
        s1, s12 = np.sin(q[0]), np.sin(q[0] + q[1])
        lever = np.array([o.L1 * s1 + o.L2 * s12, o.L2 * s12])
        np.testing.assert_allclose(
            robot.gravity(q) - base.gravity(q), payload * o.G * lever, atol=1e-10
        )
        np.testing.assert_allclose(robot.gravity(q), o.gravity(q, payload), atol=1e-10)
    assert robot.payload == payload


def test_payload_rotradi3_matches_cicese2_payload():
    r3, r2 = load_robot("rotradi3", payload=1.5), load_robot("cicese2", payload=1.5)
    q = np.array([0.3, 0.8, -1.1])
    np.testing.assert_allclose(r3.gravity(q)[1:], r2.gravity(q[1:]), atol=1e-10)
    np.testing.assert_allclose(r3.mass_matrix(q)[1:, 1:], r2.mass_matrix(q[1:]), atol=1e-10)


# ---------------------------------------------------------------------- loading
def test_friction_scale_and_urdf_is_single_source():
    robot = load_robot("rotradi3", friction_scale=0.5)
    np.testing.assert_allclose(robot.viscous, 0.5 * o.FV3)
    np.testing.assert_allclose(robot.coulomb, 0.5 * o.FC3)
    # pinocchio's own URDF reading agrees with our xml.etree parsing
    pm = pin.buildModelFromUrdf(str(urdf_path("rotradi3")))
    np.testing.assert_array_equal(pm.damping, o.FV3)
    np.testing.assert_array_equal(pm.friction, o.FC3)
    np.testing.assert_array_equal(pm.effortLimit, o.TAU_MAX3)


def test_joint_parameters_without_the_model_equal_the_models():
    for name in ROBOTS:
        robot = load_robot(name, friction_scale=0.7)
        tau_max, viscous, coulomb = joint_parameters(name, friction_scale=0.7)
        np.testing.assert_array_equal(tau_max, robot.tau_max)
        np.testing.assert_array_equal(viscous, robot.viscous)
        np.testing.assert_array_equal(coulomb, robot.coulomb)
        tau_max[:] = 0.0  # new arrays: the cached URDF numbers are not changed
        np.testing.assert_array_equal(joint_parameters(name)[0], robot.tau_max)
    with pytest.raises(ParameterError, match=r"^friction_scale must be >= 0"):
        joint_parameters("cicese2", friction_scale=-0.1)


def test_urdf_has_tip_frame_and_gravity():
    for name in ROBOTS:
        root = ET.parse(urdf_path(name)).getroot()
        assert "tip" in {link.get("name") for link in root.iter("link")}
        robot = load_robot(name)
        np.testing.assert_array_equal(robot.pin_model.gravity.linear, [0.0, 0.0, -9.81])
        assert robot_dof(name) == robot.n


def test_load_robot_errors():
    with pytest.raises(
        ParameterError, match=r"^robot must be one of 'cicese2', 'rotradi3'; got robot='foo'$"
    ):
        load_robot("foo")
    with pytest.raises(ValueError, match=r"^payload must be >= 0; got payload=-1$"):
        load_robot("cicese2", payload=-1)
    with pytest.raises(ParameterError, match=r"^payload must be finite; got payload=nan$"):
        load_robot("cicese2", payload=float("nan"))
    with pytest.raises(ParameterError, match=r"^friction_scale must be >= 0"):
        load_robot("cicese2", friction_scale=-0.1)


def test_forward_dynamics_matches_closed_form(cicese2):
    Q, DQ = _random_states(2, 200, seed=6)
    rng = np.random.default_rng(7)
    for q, dq in zip(Q, DQ, strict=True):
        tau = rng.uniform(-20, 20, 2)
        np.testing.assert_allclose(
            cicese2.forward_dynamics(q, dq, tau), o.forward_dynamics(q, dq, tau), atol=1e-9
        )
        ddq = cicese2.forward_dynamics(q, dq, tau)
        np.testing.assert_allclose(cicese2.inverse_dynamics(q, dq, ddq), tau, atol=1e-9)
        np.testing.assert_allclose(
            cicese2.nonlinear_effects(q, dq),
            o.coriolis(q, dq) @ dq + o.gravity(q),
            atol=1e-10,
        )
