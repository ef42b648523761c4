"""Tests for reference_fmu.references (pure Python, no FMI)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from reference_fmu.references import (
    REFERENCE_KINDS,
    CartesianCircle,
    CircleParams,
    ConstantSetpoint,
    Reference,
    Table3Params,
    Table3Trajectory,
    make_reference,
    planar_ik,
    table3_horizons_reproducing_paper,
)
from vargain.errors import ParameterError

L1 = L2 = 0.45


def fk(q2: float, q3: float) -> np.ndarray:
    """Forward kinematics typed from robots.md (independent of the module)."""
    return np.array(
        [L1 * math.sin(q2) + L2 * math.sin(q2 + q3), -L1 * math.cos(q2) - L2 * math.cos(q2 + q3)]
    )


# ---------------------------------------------------------------- Table 3


def hand_derivatives(t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Hand-derived Table 3 trajectory, written out term by term."""
    out_q, out_v, out_a = [], [], []
    for a, b, c, w, be in [(0.7854, 0.2, 0.17, 1.0, 0.5), (0.0872, 0.2, 0.2, 1.0, 0.5)]:
        E = math.exp(-be * t**3)
        q = a + b * (1 - E) + c * (1 - E) * math.sin(w * t)
        # d/dt (1 - E) = 3 be t^2 E ; d2/dt2 = 6 be t E - 9 be^2 t^4 E
        g1 = 3 * be * t**2 * E
        g2 = 6 * be * t * E - 9 * be**2 * t**4 * E
        v = b * g1 + c * g1 * math.sin(w * t) + c * (1 - E) * w * math.cos(w * t)
        acc = (
            b * g2
            + c * g2 * math.sin(w * t)
            + 2 * c * g1 * w * math.cos(w * t)
            - c * (1 - E) * w * w * math.sin(w * t)
        )
        out_q.append(q)
        out_v.append(v)
        out_a.append(acc)
    return np.array(out_q), np.array(out_v), np.array(out_a)


@pytest.mark.parametrize("t", [0.0, 0.3, 0.7, 1.136, 1.6, 2.5, 7.0, 19.3])
def test_table3_matches_hand_derivation(t: float) -> None:
    q, v, a = Table3Trajectory().evaluate(t)
    hq, hv, ha = hand_derivatives(t)
    np.testing.assert_allclose(q, hq, rtol=0, atol=1e-14)
    np.testing.assert_allclose(v, hv, rtol=0, atol=1e-13)
    np.testing.assert_allclose(a, ha, rtol=0, atol=1e-13)


@given(st.floats(0.05, 40.0))
@settings(max_examples=50, deadline=None)
def test_table3_derivatives_against_finite_differences(t: float) -> None:
    tr = Table3Trajectory()
    h = 1e-5
    fd_v = (tr.position(t + h) - tr.position(t - h)) / (2 * h)
    fd_a = (tr.velocity(t + h) - tr.velocity(t - h)) / (2 * h)
    np.testing.assert_allclose(tr.velocity(t), fd_v, atol=1e-8)
    np.testing.assert_allclose(tr.acceleration(t), fd_a, atol=1e-8)


def test_table3_initial_state_and_vectorised() -> None:
    tr = Table3Trajectory()
    q, v, a = tr.evaluate(0.0)
    np.testing.assert_allclose(q, [0.7854, 0.0872])
    np.testing.assert_allclose(v, 0.0)
    np.testing.assert_allclose(a, 0.0)
    ts = np.array([0.0, 1.0, 2.0])
    assert tr.position(ts).shape == (3, 2)
    np.testing.assert_allclose(tr.velocity(ts)[1], tr.velocity(1.0))


def test_table3_maxima_definitions() -> None:
    tr = Table3Trajectory()
    sup = tr.maxima()
    assert round(sup.dqd_max, 4) == 0.3985  # paper's value
    assert sup.ddqd_max == pytest.approx(0.69313, abs=1e-5)  # not the paper's 0.6012
    assert sup.t_ddqd == pytest.approx(1.607, abs=2e-3)
    signed = tr.maxima(definition="signed")
    assert round(signed.dqd_max, 4) == 0.3985
    assert round(signed.ddqd_max, 4) == 0.6012  # reproduces the paper
    assert signed.t_ddqd == pytest.approx(0.700, abs=2e-3)
    eu = tr.maxima(definition="euclidean")
    assert eu.dqd_max == pytest.approx(0.54148, abs=1e-5)
    assert eu.ddqd_max == pytest.approx(0.93501, abs=1e-5)
    assert set(sup.to_dict()) >= {"dqd_M", "ddqd_M", "definition", "horizon"}


def test_table3_maxima_refinement_beats_grid() -> None:
    tr = Table3Trajectory()
    coarse = tr.maxima(samples=301)
    fine = tr.maxima(samples=200_001)
    assert coarse.dqd_max == pytest.approx(fine.dqd_max, abs=1e-9)
    assert coarse.ddqd_max == pytest.approx(fine.ddqd_max, abs=1e-9)


def test_table3_paper_horizon_window() -> None:
    lo, hi = table3_horizons_reproducing_paper()
    assert 1.12 < lo < 1.14
    assert 1.43 < hi < 1.46
    m = Table3Trajectory().maxima(horizon=1.3)
    assert round(m.dqd_max, 4) == 0.3985 and round(m.ddqd_max, 4) == 0.6012


def test_table3_params_validation() -> None:
    with pytest.raises(ParameterError, match="beta"):
        Table3Params(beta=(0.5, 0.0))
    with pytest.raises(ParameterError, match="omega"):
        Table3Params(omega=(-1.0, 1.0))
    with pytest.raises(ParameterError, match="b must have 2 entries"):
        Table3Params(b=(0.2, 0.2, 0.2))
    with pytest.raises(ParameterError, match="definition"):
        Table3Trajectory().maxima(definition="l1")  # type: ignore[arg-type]
    with pytest.raises(ParameterError, match="horizon"):
        Table3Trajectory().maxima(horizon=0.0)


# ---------------------------------------------------------------- set-point


def test_setpoint() -> None:
    ref = ConstantSetpoint([0.5, -0.2, 1.0])
    q, v, a = ref.evaluate(3.0)
    np.testing.assert_allclose(q, [0.5, -0.2, 1.0])
    assert not v.any() and not a.any()
    q[0] = 99.0
    assert ref.evaluate(0.0)[0][0] == 0.5  # no aliasing
    with pytest.raises(ParameterError, match="qd"):
        ConstantSetpoint([0.1, float("nan")])
    with pytest.raises(ParameterError, match="t must be finite"):
        ref.evaluate(float("inf"))


# ---------------------------------------------------------------- circle


@given(
    st.floats(-0.5, 0.8),  # x
    st.floats(-0.8, 0.1),  # z
    st.sampled_from(["down", "up"]),
)
@settings(max_examples=200, deadline=None)
def test_ik_inverts_fk(x: float, z: float, elbow: str) -> None:
    d = math.hypot(x, z)
    if not 0.02 < d < 0.89:
        return
    q2, q3 = planar_ik(x, z, elbow=elbow)  # type: ignore[arg-type]
    np.testing.assert_allclose(fk(q2, q3), [x, z], atol=1e-12)
    assert (q3 >= 0) if elbow == "down" else (q3 <= 0)


def test_ik_out_of_reach() -> None:
    with pytest.raises(ParameterError, match="reach"):
        planar_ik(1.0, -0.5)


def test_circle_geometry_follows_paper_task() -> None:
    ref = CartesianCircle()
    for t in np.linspace(0.0, 20.0, 41):
        q, _, _ = ref.evaluate(float(t))
        assert q[0] == 0.0
        p = fk(q[1], q[2])
        assert math.hypot(p[0] - 0.3, p[1] + 0.3) == pytest.approx(0.2, abs=1e-12)
    # starts at the right-most point and closes after one period (20 s)
    np.testing.assert_allclose(fk(*ref.evaluate(0.0)[0][1:]), [0.5, -0.3], atol=1e-12)
    np.testing.assert_allclose(ref.evaluate(20.0)[0], ref.evaluate(0.0)[0], atol=1e-12)
    # a quarter turn counter-clockwise reaches the top point
    np.testing.assert_allclose(fk(*ref.evaluate(5.0)[0][1:]), [0.3, -0.1], atol=1e-12)


def test_circle_elbow_down_is_below_the_shoulder_tip_line() -> None:
    for elbow, sign in [("down", -1.0), ("up", 1.0)]:
        ref = CartesianCircle(CircleParams(elbow=elbow))
        q = ref.evaluate(3.0)[0]
        tip = fk(q[1], q[2])
        el = np.array([L1 * math.sin(q[1]), -L1 * math.cos(q[1])])
        cross = tip[0] * el[1] - tip[1] * el[0]  # >0: elbow to the left of shoulder->tip
        # for a tip at x>0, z<0: elbow below the line <=> cross < 0
        assert math.copysign(1.0, cross) == sign


@pytest.mark.parametrize("params", [CircleParams(), CircleParams(direction="cw", phase=1.0)])
def test_circle_joint_derivatives_against_finite_differences(params: CircleParams) -> None:
    ref = CartesianCircle(params)
    h = 1e-5
    for t in [0.5, 4.0, 11.0, 17.5]:
        qp, vp, _ = ref.evaluate(t + h)
        qm, vm, _ = ref.evaluate(t - h)
        _, v, a = ref.evaluate(t)
        np.testing.assert_allclose(v, (qp - qm) / (2 * h), atol=1e-8)
        np.testing.assert_allclose(a, (vp - vm) / (2 * h), atol=1e-8)


def test_circle_cartesian_velocity_via_fk() -> None:
    ref = CartesianCircle()
    h = 1e-6
    t = 7.3
    p_dot = (fk(*ref.evaluate(t + h)[0][1:]) - fk(*ref.evaluate(t - h)[0][1:])) / (2 * h)
    speed = 0.2 * 2 * math.pi / 20.0
    assert np.linalg.norm(p_dot) == pytest.approx(speed, rel=1e-6)


def test_circle_approach_is_c2_and_starts_at_rest() -> None:
    T = 3.0
    ref = CartesianCircle(CircleParams(approach_time=T, base=0.4))
    q, v, a = ref.evaluate(0.0)
    np.testing.assert_allclose(q, 0.0, atol=1e-14)
    np.testing.assert_allclose(v, 0.0, atol=1e-14)
    np.testing.assert_allclose(a, 0.0, atol=1e-14)
    before = ref.evaluate(T - 1e-9)
    after = ref.evaluate(T)
    for x, y in zip(before, after, strict=True):
        np.testing.assert_allclose(x, y, atol=1e-7)
    np.testing.assert_allclose(fk(*after[0][1:]), [0.5, -0.3], atol=1e-12)
    assert after[0][0] == pytest.approx(0.4)


def test_circle_params_validation() -> None:
    with pytest.raises(ParameterError, match="radius"):
        CircleParams(radius=-0.1)
    with pytest.raises(ParameterError, match=r"\|center\| - radius must be > \|l1 - l2\|"):
        CircleParams(radius=0.5)
    with pytest.raises(ParameterError, match=r"\|center\| \+ radius must be < l1 \+ l2 = 0.9 m"):
        CircleParams(center=(0.6, -0.5))
    with pytest.raises(ParameterError, match="direction"):
        CircleParams(direction="left")
    with pytest.raises(ParameterError, match="elbow"):
        CircleParams(elbow="sideways")
    with pytest.raises(ParameterError, match="approach_time"):
        CircleParams(approach_time=-1.0)


# ---------------------------------------------------------------- factory


def test_factory_kinds_and_protocol() -> None:
    assert REFERENCE_KINDS == ("table3", "setpoint", "circle")
    refs = [
        make_reference("table3"),
        make_reference("setpoint", qd=(0.1, 0.2)),
        make_reference("circle", period=10.0),
    ]
    for ref in refs:
        assert isinstance(ref, Reference)
        out = ref.evaluate(1.0)
        assert len(out) == 3 and all(isinstance(x, np.ndarray) and x.shape == (ref.n,) for x in out)


def test_factory_errors() -> None:
    with pytest.raises(ParameterError, match="table3, setpoint, circle.*'spiral'"):
        make_reference("spiral")
    with pytest.raises(ParameterError, match="bad parameters"):
        make_reference("circle", colour="red")
    with pytest.raises(ParameterError, match="period"):
        make_reference("circle", period=0.0)


def test_table3_evaluate_equals_position_velocity_acceleration_to_the_bit():
    """The fast per-sample evaluate repeats the array formulas exactly."""
    from reference_fmu.references import Table3Trajectory

    traj = Table3Trajectory()
    for t in np.linspace(0.0, 60.0, 2001):
        qd, dqd, ddqd = traj.evaluate(float(t))
        assert np.array_equal(qd, traj.position(t))
        assert np.array_equal(dqd, traj.velocity(t))
        assert np.array_equal(ddqd, traj.acceleration(t))


@pytest.mark.parametrize("elbow", ["down", "up"])
def test_planar_ik_with_the_urdf_links_reaches_the_pinocchio_tip(elbow: str) -> None:
    """The one planar IK (the reference FMU's) against pinocchio's forward kinematics
    of rotradi3 (SINH paper section 7 circle: radius 0.2 m, centre (0.3, -0.3) m)."""
    from robot_models.model import load_robot

    robot = load_robot("rotradi3")
    l1, l2 = robot.link_lengths
    rest = robot.tip_position(np.zeros(3))  # arm hanging down: tip at (0, -(l1 + l2))
    for s in np.linspace(0.0, 2 * np.pi, 37):
        x, z = 0.3 + 0.2 * np.cos(s), -0.3 + 0.2 * np.sin(s)
        q2, q3 = planar_ik(x, z, l1, l2, elbow=elbow)  # type: ignore[arg-type]
        assert (q3 >= 0) if elbow == "down" else (q3 <= 0)
        p = robot.tip_position(np.array([0.0, q2, q3])) - rest
        np.testing.assert_allclose([p[0], p[2]], [x, z + l1 + l2], atol=1e-12)
