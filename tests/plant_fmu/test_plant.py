"""Tests of plant_fmu.plant against independent oracles (closed form, scipy, analytic ODEs)."""

from __future__ import annotations

import dataclasses

import numpy as np
import plant_oracle as o
import pytest
from scipy.integrate import solve_ivp

from plant_fmu.plant import PlantCore, PlantParams
from vargain.errors import ParameterError

H = 0.0025  # 2.5 ms sample period of both papers


def _run(plant: PlantCore, tau, steps: int, h: float = H) -> tuple[np.ndarray, np.ndarray]:
    """Step with constant ``tau``; return the q and dq histories (steps, n)."""
    qs, dqs = np.empty((steps, plant.n)), np.empty((steps, plant.n))
    for k in range(steps):
        plant.step(tau, h)
        qs[k], dqs[k] = plant.q, plant.dq
    return qs, dqs


# ---------------------------------------------------------------------- energy
@pytest.mark.parametrize(
    ("robot", "q0", "dq0"),
    [
        ("cicese2", (1.2, -0.7), (0.0, 3.0)),
        ("rotradi3", (0.0, 1.0, -0.8), (1.5, 0.0, 2.5)),
    ],
)
def test_energy_conserved_without_friction(robot, q0, dq0):
    plant = PlantCore(PlantParams(robot=robot, friction=False, q0=q0, dq0=dq0))
    rest = plant.robot.potential_energy(np.zeros(plant.n))  # lowest energy of the arm
    e0 = plant.total_energy()
    scale = e0 - rest  # mechanical energy above the hanging rest position
    assert scale > 5.0  # a non-trivial motion
    drift = 0.0
    for _ in range(int(round(10.0 / H))):
        plant.step(np.zeros(plant.n), H)
        drift = max(drift, abs(plant.total_energy() - e0) / scale)
    assert drift < 1e-6, drift


def test_energy_closed_form_oracle_cicese2():
    # the energy used above is the robots.md one (kinetic + potential of the closed form)
    plant = PlantCore(PlantParams(friction=False, q0=(0.4, 0.3), dq0=(1.0, -2.0)))
    q, dq = plant.q, plant.dq
    e = 0.5 * dq @ o.mass_matrix(q) @ dq + o.potential(q)
    assert plant.total_energy() == pytest.approx(e, abs=1e-10)


# ---------------------------------------------------------------------- integration accuracy
def _zoh_reference(q0: np.ndarray, taus: np.ndarray, h: float) -> np.ndarray:
    """solve_ivp DOP853 (rtol = atol = 1e-12) on the closed form, piecewise per hold."""
    x = np.concatenate([q0, np.zeros(2)])
    out = np.empty((taus.shape[0], 2))
    for k, tau in enumerate(taus):

        def rhs(_t, x, tau=tau):
            return np.concatenate([x[2:], o.forward_dynamics(x[:2], x[2:], tau)])

        sol = solve_ivp(rhs, (0.0, h), x, method="DOP853", rtol=1e-12, atol=1e-12)
        x = sol.y[:, -1]
        out[k] = x[:2]
    return out


@pytest.fixture(scope="module", params=[1, 2024])
def zoh_case(request):
    rng = np.random.default_rng(request.param)
    steps = int(round(5.0 / H))
    taus = rng.uniform(-1.0, 1.0, (steps, 2)) * np.array([30.0, 5.0])
    q0 = np.array([0.4, -0.3])
    return q0, taus, _zoh_reference(q0, taus, H)


def test_rk4_matches_solve_ivp(zoh_case):
    """Friction off: random piecewise-constant torques per 2.5 ms step, 5 s."""
    q0, taus, ref = zoh_case
    errors = {}
    for substeps in (1, 2, 4):
        plant = PlantCore(
            PlantParams(substeps=substeps, friction=False, saturation=False, q0=tuple(q0))
        )
        err = 0.0
        for k, tau in enumerate(taus):
            plant.step(tau, H)
            err = max(err, float(np.max(np.abs(plant.q - ref[k]))))
        errors[substeps] = err
    print(
        f"max |q - q_ref| over 5 s (max |dq| {np.abs(np.diff(ref, axis=0)).max() / H:.1f}"
        f" rad/s): {errors}"
    )
    assert errors[4] < 1e-7
    assert errors[2] < 1e-7
    assert errors[1] < 1e-7  # the default (PlantParams.substeps = 1)
    # 4th-order convergence: halving the substep divides the error by ~16
    assert errors[1] / errors[2] > 10 and errors[2] / errors[4] > 10


# ---------------------------------------------------------------------- Coulomb friction
@pytest.mark.parametrize("joint", [0, 1])
@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_torque_below_coulomb_holds_joint_at_q0(joint, sign):
    # cicese2 at q = 0: gravity is zero, a torque below fc must not move anything
    plant = PlantCore(PlantParams())
    tau = np.zeros(2)
    tau[joint] = sign * 0.95 * o.FC[joint]
    qs, dqs = _run(plant, tau, int(round(2.0 / H)))
    assert np.all(qs == 0.0) and np.all(dqs == 0.0)


@pytest.mark.parametrize("delta", [(0.9, 0.0), (0.0, -0.9), (-0.9, 0.9), (0.5, -0.5)])
def test_gravity_balanced_torque_below_coulomb_holds(delta):
    q0 = np.array([0.9, -0.6])
    plant = PlantCore(PlantParams(q0=tuple(q0)))
    tau = o.gravity(q0) + np.array(delta) * o.FC
    qs, dqs = _run(plant, tau, int(round(2.0 / H)))
    np.testing.assert_allclose(qs, np.broadcast_to(q0, qs.shape), rtol=0, atol=1e-12)
    assert np.all(dqs == 0.0)
    assert np.all(plant.stuck)
    # the friction torque holds the joint: f = tau - g, within the Coulomb level
    np.testing.assert_allclose(plant.friction_torque, tau - o.gravity(q0), atol=1e-9)


@pytest.mark.parametrize("joint", [0, 1])
@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_torque_above_coulomb_moves_in_its_direction(joint, sign):
    q0 = np.array([0.9, -0.6])
    plant = PlantCore(PlantParams(q0=tuple(q0)))
    tau = o.gravity(q0)
    tau[joint] += sign * 1.2 * o.FC[joint]
    qs, dqs = _run(plant, tau, 20)  # 50 ms
    assert sign * (qs[-1, joint] - q0[joint]) > 0
    assert sign * dqs[0, joint] > 0  # breaks away in the first step already


def test_held_joint_breaks_away_when_the_torque_rises_after_holding():
    """A held state is re-held only under the same torque (the plant's held-state reuse)."""
    q0 = np.array([0.9, -0.6])
    plant = PlantCore(PlantParams(q0=tuple(q0)))
    hold = o.gravity(q0) + np.array([0.5, 0.0]) * o.FC
    _run(plant, hold, 10)
    assert np.all(plant.stuck) and np.array_equal(plant.q, q0)
    push = hold + np.array([0.7, 0.0]) * o.FC  # 1.2 Fc above gravity at the base
    qs, dqs = _run(plant, push, 5)
    assert dqs[0, 0] > 0 and qs[-1, 0] > q0[0]
    # and a fresh plant from the same state does the same, bit for bit
    fresh = PlantCore(PlantParams(q0=tuple(q0)))
    qs2, dqs2 = _run(fresh, push, 5)
    assert np.array_equal(qs, qs2) and np.array_equal(dqs, dqs2)


def test_rotradi3_base_holds_and_breaks_away():
    plant = PlantCore(PlantParams(robot="rotradi3"))
    qs, dqs = _run(plant, [0.99 * o.FC3[0], 0.0, 0.0], 400)
    assert np.all(qs == 0.0) and np.all(dqs == 0.0)
    qs, _ = _run(plant, [-1.05 * o.FC3[0], 0.0, 0.0], 40)
    assert qs[-1, 0] < 0 and np.all(qs[:, 1:] == 0.0)


@pytest.mark.parametrize("tau1", [0.0, 1.0, -1.5])  # all below fc1 = 2 N m
def test_sliding_base_stops_at_analytic_time_and_stays(tau1):
    """rotradi3 base, arm hanging: J q'' = tau - fv q' - fc while q' > 0.

    Oracle: J = base 0.30 + I1 + I2 (isotropic link inertias, arm on the axis), and
    q'(t) = (v0 + c) exp(-fv t / J) - c with c = (fc - tau) / fv.
    """
    v0 = 1.0
    J = o.BASE_INERTIA + o.I1 + o.I2
    fv, fc = o.FV3[0], o.FC3[0]
    c = (fc - tau1) / fv
    t_stop = J / fv * np.log(1.0 + v0 / c)
    q_stop = (v0 + c) * J / fv * (1.0 - np.exp(-fv * t_stop / J)) - c * t_stop

    plant = PlantCore(PlantParams(robot="rotradi3", dq0=(v0, 0.0, 0.0)))
    steps = int(round(3.0 / H))
    qs, dqs = _run(plant, [tau1, 0.0, 0.0], steps)
    k_stop = int(np.argmax(dqs[:, 0] == 0.0))
    assert dqs[k_stop, 0] == 0.0
    t_first_zero = (k_stop + 1) * H
    assert t_stop <= t_first_zero < t_stop + H
    np.testing.assert_allclose(qs[-1, 0], q_stop, atol=1e-9)
    # ... and stays there: no drift, no chatter
    assert np.all(dqs[k_stop:] == 0.0)
    assert np.all(qs[k_stop:, 0] == qs[k_stop, 0])
    assert np.all(qs[:, 1:] == 0.0) and np.all(dqs[:, 1:] == 0.0)


def test_sliding_pendulum_comes_to_rest_within_friction_band():
    plant = PlantCore(PlantParams(dq0=(2.0, -1.0)))
    qs, dqs = _run(plant, [0.0, 0.0], int(round(5.0 / H)))
    last = int(round(1.0 / H))
    assert np.all(dqs[-last:] == 0.0)
    assert np.all(qs[-last:] == qs[-1])
    # at rest, static friction balances gravity: |g_i(q)| <= fc_i
    assert np.all(np.abs(o.gravity(qs[-1])) <= o.FC + 1e-9)
    assert np.all(plant.stuck)


def test_friction_dissipates_energy():
    plant = PlantCore(PlantParams(q0=(1.0, 0.5), dq0=(0.0, 2.0)))
    energies = [plant.total_energy()]
    for _ in range(800):
        plant.step([0.0, 0.0], H)
        energies.append(plant.total_energy())
    assert np.all(np.diff(energies) <= 1e-9)


def test_friction_scale_zero_is_frictionless():
    a = PlantCore(PlantParams(friction_scale=0.0, q0=(1.0, 0.0)))
    b = PlantCore(PlantParams(friction=False, q0=(1.0, 0.0)))
    for _ in range(100):
        a.step([1.0, 0.0], H)
        b.step([1.0, 0.0], H)
    np.testing.assert_array_equal(a.q, b.q)


# ---------------------------------------------------------------------- saturation
def test_saturation_clips_and_exposes_applied_torque():
    plant = PlantCore(PlantParams(friction=False))
    plant.step([200.0, -20.0], H)
    np.testing.assert_array_equal(plant.tau_applied, [150.0, -15.0])
    ref = PlantCore(PlantParams(friction=False))
    ref.step([150.0, -15.0], H)
    np.testing.assert_array_equal(plant.q, ref.q)
    plant.step([10.0, -3.0], H)
    np.testing.assert_array_equal(plant.tau_applied, [10.0, -3.0])

    rot = PlantCore(PlantParams(robot="rotradi3"))
    rot.step([-80.0, 151.0, 14.0], H)
    np.testing.assert_array_equal(rot.tau_applied, [-50.0, 150.0, 14.0])

    free = PlantCore(PlantParams(saturation=False))
    free.step([200.0, -20.0], H)
    np.testing.assert_array_equal(free.tau_applied, [200.0, -20.0])


# ---------------------------------------------------------------------- quantization
def test_quantization_rounds_to_counts():
    counts = 1_024_000
    res = 2 * np.pi / counts
    plant = PlantCore(PlantParams(quantization=True, friction=False, q0=(0.123456789, -2.5)))
    for _ in range(50):
        plant.step([3.0, -0.4], H)
        qm = plant.q_measured
        np.testing.assert_array_equal(qm, np.round(plant.q / res) * res)
        assert np.all(np.abs(qm - plant.q) <= res / 2 + 1e-15)
    off = PlantCore(PlantParams(q0=(0.123456789, -2.5)))
    np.testing.assert_array_equal(off.q_measured, off.q)


def test_quantization_per_joint_counts():
    plant = PlantCore(
        PlantParams(
            robot="cicese2", quantization=True, encoder_counts_per_rev=(4, 8), q0=(0.5, 0.5)
        )
    )
    np.testing.assert_allclose(plant.q_measured, [0.0, np.pi / 4])


# ---------------------------------------------------------------------- state and params
def test_reset_and_defaults():
    p = PlantParams()
    assert (p.robot, p.substeps, p.friction, p.saturation, p.quantization) == (
        "cicese2",
        1,
        True,
        True,
        False,
    )
    assert p.encoder_counts_per_rev == 1_024_000 and p.payload == 0.0
    plant = PlantCore(PlantParams(q0=[0.1, 0.2], dq0=np.array([0.0, 1.0])))
    assert plant.params.q0 == (0.1, 0.2)
    plant.step([5.0, 0.0], H)
    assert plant.t == pytest.approx(H)
    plant.reset()
    np.testing.assert_array_equal(plant.q, [0.1, 0.2])
    np.testing.assert_array_equal(plant.dq, [0.0, 1.0])
    assert plant.t == 0.0
    with pytest.raises(dataclasses.FrozenInstanceError):
        p.substeps = 3  # type: ignore[misc]


def test_payload_in_plant():
    plant = PlantCore(PlantParams(payload=2.0, q0=(np.pi / 2, 0.0)))
    np.testing.assert_allclose(plant.robot.gravity(plant.q), o.gravity(plant.q, 2.0), atol=1e-10)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"robot": "foo"}, r"^robot must be one of 'cicese2', 'rotradi3'; got robot='foo'$"),
        ({"substeps": 0}, r"^substeps must be an integer in \[1, inf\]; got substeps=0$"),
        ({"substeps": -1}, r"^substeps must be an integer in \[1, inf\]; got substeps=-1$"),
        ({"substeps": 2.5}, r"^substeps must be an integer >= 1; got substeps=2.5$"),
        ({"substeps": True}, r"^substeps must be an integer >= 1; got substeps=True$"),
        ({"payload": -1}, r"^payload must be >= 0; got payload=-1$"),
        ({"friction_scale": -0.5}, r"^friction_scale must be >= 0; got friction_scale=-0.5$"),
        ({"friction": "yes"}, r"^friction must be True or False; got friction='yes'$"),
        ({"encoder_counts_per_rev": 0}, r"^encoder_counts_per_rev must be an integer in \[1"),
        ({"encoder_counts_per_rev": (1, 2, 3)}, r"^encoder_counts_per_rev must be an integer or"),
        ({"q0": (0.0,)}, r"^q0 must have 2 entries \(one per joint\); got shape \(1,\)$"),
        ({"q0": 0.0}, r"^q0 must have 2 entries"),
        ({"dq0": (0.0, np.nan)}, r"^dq0 must be finite; got dq0="),
    ],
)
def test_params_errors(kwargs, match):
    with pytest.raises(ParameterError, match=match):
        PlantParams(**kwargs)


def test_step_errors():
    plant = PlantCore(PlantParams())
    with pytest.raises(ParameterError, match=r"^tau must have 2 entries \(one per joint\); got"):
        plant.step([1.0, 2.0, 3.0], H)
    with pytest.raises(ParameterError, match=r"^tau must have 2 entries"):
        plant.step(1.0, H)
    with pytest.raises(ValueError, match=r"^tau must be finite; got tau=\[nan,"):
        plant.step([np.nan, 0.0], H)
    with pytest.raises(ParameterError, match=r"^tau must be finite"):
        plant.step([0.0, np.inf], H)
    with pytest.raises(ParameterError, match=r"^h must be > 0; got h=0$"):
        plant.step([0.0, 0.0], 0.0)
    with pytest.raises(ParameterError, match=r"^h must be finite; got h=nan$"):
        plant.step([0.0, 0.0], float("nan"))
    # a rejected call leaves the state untouched
    assert plant.t == 0.0 and np.all(plant.q == 0.0)


# ---------------------------------------------------------------------- substeps
def test_stick_slip_steps_of_one_substep_equal_four():
    """A step that starts with a joint at rest, or in which one stops, runs in h/4
    substeps whatever ``substeps`` is (the release delay stays below h/4)."""
    for q0, dq0, tau in (
        ((0.9, -0.6), (0.0, 0.0), (30.0, 2.0)),  # both at rest, released
        ((0.9, -0.6), (0.5, 0.0), (0.0, 0.5)),  # one at rest, one sliding
        ((0.9, -0.6), (1e-4, 0.2), (-40.0, 0.0)),  # a joint stops within the step
    ):
        one = PlantCore(PlantParams(substeps=1, q0=q0, dq0=dq0))
        four = PlantCore(PlantParams(substeps=4, q0=q0, dq0=dq0))
        steps = 0
        while steps == 0 or (one.stuck.any() and steps < 40):  # every step that starts stuck
            one.step(tau, H)
            four.step(tau, H)
            steps += 1
            assert np.array_equal(one.q, four.q) and np.array_equal(one.dq, four.dq)


def test_sliding_steps_are_rk4_with_the_coulomb_signs_of_the_motion():
    """Every joint sliding throughout: ``substeps`` classical RK4 steps of
    ``q'' = M^-1 (tau - C q' - g - Fv q' - Fc sign(q'))`` on the closed form."""
    fv, fc = o.FV, o.FC
    q, dq = np.array([0.4, -0.3]), np.array([1.5, -2.0])
    tau = np.array([10.0, 1.0])
    for substeps in (1, 3):
        plant = PlantCore(PlantParams(substeps=substeps, q0=tuple(q), dq0=tuple(dq)))
        plant.step(tau, H)

        def f(x: np.ndarray) -> np.ndarray:
            qq, vv = x[:2], x[2:]
            return np.concatenate(
                [vv, o.forward_dynamics(qq, vv, tau - fv * vv - fc * np.sign(dq))]
            )

        x, dt = np.concatenate([q, dq]), H / substeps
        for _ in range(substeps):
            k1 = f(x)
            k2 = f(x + 0.5 * dt * k1)
            k3 = f(x + 0.5 * dt * k2)
            k4 = f(x + dt * k3)
            x = x + dt / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
        np.testing.assert_allclose(plant.q, x[:2], rtol=0, atol=1e-12)
        np.testing.assert_allclose(plant.dq, x[2:], rtol=0, atol=1e-9)
