"""§6.1 gain design: reproduction of the printed initial gains and the 80 % torque."""

from __future__ import annotations

import math

import numpy as np
import pytest

from controller_fmu.gain_design import design_exponential_gain, initial_gain
from vargain.errors import ParameterError

QD = (math.pi / 2, math.pi / 4, math.pi / 4)
TMAX = (50.0, 150.0, 15.0)
KPU = (200.0, 600.0, 200.0)
PRINTED = {"pd": (25.33, 151.92, 15.20), "sinh": (17.37, 137.18, 13.73)}


@pytest.mark.parametrize("shape", ["pd", "sinh"])
def test_reproduces_printed_initial_gains_within_1_percent(shape):
    a, b = design_exponential_gain(QD, 0.0, TMAX, KPU, 0.8, shape)
    k0 = initial_gain(QD, 0.0, a, b)
    np.testing.assert_allclose(k0, PRINTED[shape], rtol=0.01)
    np.testing.assert_allclose(b, np.log(KPU))


@pytest.mark.parametrize(("shape", "f"), [("pd", lambda x: x), ("sinh", math.sinh)])
def test_initial_torque_is_80_percent_of_tau_max(shape, f):
    a, b = design_exponential_gain(QD, 0.0, TMAX, KPU, 0.8, shape)
    k0 = initial_gain(QD, 0.0, a, b)
    torque = k0 * np.array([f(x) for x in QD])
    np.testing.assert_allclose(torque, 0.8 * np.array(TMAX), rtol=1e-12)
    # independent of k_pu
    a2, b2 = design_exponential_gain(QD, 0.0, TMAX, (400.0, 900.0, 300.0), 0.8, shape)
    np.testing.assert_allclose(initial_gain(QD, 0.0, a2, b2), k0, rtol=1e-12)


def test_pd_hand_values():
    a, b = design_exponential_gain(QD, 0.0, TMAX, KPU, 0.8, "pd")
    # a1 = (log 200 - log(40/(pi/2))) / (pi/2)
    assert a[0] == pytest.approx((math.log(200) - math.log(40 / (math.pi / 2))) / (math.pi / 2))
    np.testing.assert_allclose(a, [1.312086, 1.741631, 3.274576], rtol=1e-6)


def test_literal_denominator_for_sinh_exceeds_torque_limit():
    a, b = design_exponential_gain(QD, 0.0, TMAX, KPU, 0.8, "sinh", literal_denominator=True)
    k0 = initial_gain(QD, 0.0, a, b)
    np.testing.assert_allclose(k0, [37.745, 159.026, 17.848], rtol=1e-4)
    assert k0[0] * math.sinh(QD[0]) > TMAX[0]


def test_errors():
    with pytest.raises(ParameterError, match=r"qd must differ from q0"):
        design_exponential_gain((1.0, 0.0), 0.0, (1.0, 1.0), 10.0)
    with pytest.raises(ParameterError, match=r"k_pu must be >= the initial gain"):
        design_exponential_gain(QD, 0.0, TMAX, (10.0, 600.0, 200.0))
    with pytest.raises(ParameterError, match=r"fraction must be in \(0, 1\]"):
        design_exponential_gain(QD, 0.0, TMAX, KPU, fraction=1.5)
    with pytest.raises(ParameterError, match="shape must be one of"):
        design_exponential_gain(QD, 0.0, TMAX, KPU, shape="tanh")


# ------------------------------------------------ sampled-data stability limit
def _simulate_sampled_pd(J, kp, kv, T=0.0025, steps=4000):
    """Independent oracle: step a double integrator exactly over each held
    sample (q += T dq + T^2 tau / 2J, dq += T tau / J) under the backward-
    difference PD, from q = 1 mrad; return |q| at the end relative to the start."""
    q, dq, q_prev = 1e-3, 0.0, 1e-3
    for _ in range(steps):
        tau = -kp * q - kv * (q - q_prev) / T
        q_prev = q
        q, dq = q + T * dq + T * T * tau / (2 * J), dq + T * tau / J
    return abs(q) / 1e-3


@pytest.mark.parametrize(("J", "kv"), [(0.01, 1.0), (0.05, 15.0), (0.102, 10.0), (2.533, 15.0)])
def test_max_stable_kp_separates_decaying_from_growing_loops(J, kv):
    from controller_fmu.gain_design import max_stable_kp

    k = max_stable_kp(J, kv)
    assert 0.0 < k < math.inf
    assert _simulate_sampled_pd(J, 0.9 * k, kv) < 1.0  # decays below the limit
    assert _simulate_sampled_pd(J, 1.1 * k, kv, steps=20000) > 10.0  # grows above it


def test_light_joint_with_sofpd_damping_is_unstable_for_every_kp():
    """J = 0.01 kg m^2 with k_v = 10-15 N m s/rad: kv T / J > 2, no kp is stable."""
    from controller_fmu.gain_design import max_stable_kp

    assert max_stable_kp(0.01, 15.0) == 0.0 and max_stable_kp(0.01, 10.0) == 0.0
    assert _simulate_sampled_pd(0.01, 150.0, 15.0, steps=400) > 1e3
