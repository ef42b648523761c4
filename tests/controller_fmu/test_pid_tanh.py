"""PID (eq. 34, clamped integral) and Tanh (eq. 35): hand-computed torques."""

from __future__ import annotations

import math

import numpy as np
import pytest

from controller_fmu.laws.pid import PidLaw, PidParams
from controller_fmu.laws.tanh import TanhLaw, TanhParams
from vargain.errors import ParameterError

ZERO3 = [0.0, 0.0, 0.0]


def g3(q):
    return np.array([0.0, 10.0, 1.0])


def test_pid_hand_computed_and_antiwindup():
    p = PidParams(
        n=3,
        kp=(2.0, 3.0, 4.0),
        ki=(10.0, 0.0, 1.0),
        kv=(1.0, 1.0, 1.0),
        tau_max=(50.0, 150.0, 15.0),
        integral_fraction=0.2,
        velocity_source="measured",
    )
    law = PidLaw(p, gravity=g3)
    out = law.step([0, 0, 0], [1.0, 0, 0], [1.0, 1.0, 1.0], ZERO3, 0.1)
    # z = 0.1 * e = 0.1 ; tau1 = 2*1 + 10*0.1 - 1*1 + 0 = 2 ; tau2 = 3 + 0 + 10 ; tau3 = 4 + 0.1 + 1
    np.testing.assert_allclose(out.tau, [2.0, 13.0, 5.1])
    for _ in range(200):
        out = law.step(ZERO3, ZERO3, [1.0, 1.0, 1.0], ZERO3, 0.1)
    # clamp: |ki z| <= 0.2 tau_max -> z1 <= 1.0, z3 <= 3.0
    np.testing.assert_allclose(law.integral, [1.0, 0.0, 3.0])
    np.testing.assert_allclose(out.tau, [2.0 + 10.0, 3.0 + 10.0, 4.0 + 3.0 + 1.0])
    law.reset()
    np.testing.assert_allclose(law.integral, ZERO3)


def test_pid_defaults_initial_torque_below_limits():
    p = PidParams.default(3)
    law = PidLaw(p, gravity=lambda q: np.zeros(3))
    out = law.step(ZERO3, ZERO3, [math.pi / 2, math.pi / 4, math.pi / 4], ZERO3, 0.0025)
    assert np.all(np.abs(out.tau) < 0.8 * np.array(p.tau_max))
    bound = np.array(p.kp) * [math.pi / 2, math.pi / 4, math.pi / 4] + 0.2 * np.array(p.tau_max)
    assert np.all(bound < np.array(p.tau_max))


def test_tanh_hand_computed():
    p = TanhParams(n=3, kp=(35.0, 85.0, 9.0), kv=(6.0, 20.0, 1.5), velocity_source="measured")
    law = TanhLaw(p, gravity=g3)
    q, dq, qd = [0.1, 0.2, -0.3], [0.5, -1.0, 2.0], [1.0, 0.0, 0.0]
    out = law.step(q, dq, qd, ZERO3, 0.0025)
    expect = [
        35 * math.tanh(0.9) - 6 * math.tanh(0.5),
        85 * math.tanh(-0.2) - 20 * math.tanh(-1.0) + 10.0,
        9 * math.tanh(0.3) - 1.5 * math.tanh(2.0) + 1.0,
    ]
    np.testing.assert_allclose(out.tau, expect, rtol=1e-12)


def test_tanh_default_worst_case_bound():
    p = TanhParams.default(3)
    gmax = np.array(
        [0.0, (23.902 * 0.091 + 3.88 * 0.45) * 9.81 + 3.88 * 0.048 * 9.81, 3.88 * 0.048 * 9.81]
    )
    assert np.all(np.array(p.kp) + np.array(p.kv) + gmax < [50.0, 150.0, 15.0])


def test_errors():
    with pytest.raises(ParameterError, match=r"integral_fraction must be in \[0, 1\]"):
        PidParams(n=1, kp=(1.0,), ki=(1.0,), kv=(1.0,), tau_max=(1.0,), integral_fraction=2.0)
    with pytest.raises(ParameterError, match=r"tau_max\[1\] must be > 0"):
        PidParams(n=1, kp=(1.0,), ki=(1.0,), kv=(1.0,), tau_max=(0.0,))
    with pytest.raises(ParameterError, match="gravity_payload must be >= 0"):
        TanhParams(n=1, kp=(1.0,), kv=(1.0,), gravity_payload=-1.0)
    with pytest.raises(ParameterError, match="documented defaults only"):
        TanhParams.default(2)
