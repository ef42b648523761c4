"""PDv / SINHv: hand-computed torques, defaults, validation."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from controller_fmu.laws import make_law
from controller_fmu.laws.variable_gain import PdvLaw, PdvParams, SinhvLaw, SinhvParams
from vargain.errors import ParameterError


def grav(q):
    return np.array([0.0, 30.0 * math.sin(q[1]), 2.0 * math.sin(q[1] + q[2])])


DEG = 180.0 / math.pi  # eq. (33) default reading: |dq| in deg/s inside k_v


def hand(shape, a, b, c, d, q, dq, qd, speed=DEG):
    out = []
    for i in range(3):
        e = qd[i] - q[i]
        kp = math.exp(-a[i] * abs(e) + b[i])
        kv = c[i] * abs(dq[i] * speed) + d[i]
        f = e if shape == "pd" else math.sinh(e)
        out.append(kp * f - kv * dq[i] + grav(q)[i])
    return out


@pytest.mark.parametrize(
    ("law_cls", "params_cls", "shape"), [(PdvLaw, PdvParams, "pd"), (SinhvLaw, SinhvParams, "sinh")]
)
@pytest.mark.parametrize(("unit", "speed"), [("deg/s", DEG), ("rad/s", 1.0)])
def test_hand_computed_torque(law_cls, params_cls, shape, unit, speed):
    p = params_cls(
        n=3,
        a=(1.0, 2.0, 0.5),
        b=(5.0, 6.0, 4.0),
        c=(0.1, 0.1, 0.01),
        d=(15.0, 60.0, 1.25),
        velocity_source="measured",
        kv_speed_unit=unit,
    )
    law = law_cls(p, gravity=grav)
    q, dq, qd = [0.3, -0.2, 0.1], [1.0, -2.0, 0.5], [1.0, 0.5, -0.4]
    out = law.step(q, dq, qd, [0, 0, 0], 0.0025)
    want = hand(shape, p.a, p.b, p.c, p.d, q, dq, qd, speed)
    np.testing.assert_allclose(out.tau, want, rtol=1e-12)
    # literal check of one joint: e=0.7, kp=exp(-0.7+5), dq=1 rad/s = 57.2958 deg/s,
    # kv = 0.1*57.2958+15 = 20.7296 (deg/s reading) or 0.1*1+15 = 15.1 (rad/s)
    kp1 = math.exp(4.3)
    kv1 = {"deg/s": 20.729578, "rad/s": 15.1}[unit]
    f1 = 0.7 if shape == "pd" else math.sinh(0.7)
    assert out.tau[0] == pytest.approx(kp1 * f1 - kv1 * 1.0)
    assert out.kp[0] == pytest.approx(kp1) and out.kv[0] == pytest.approx(kv1)


def test_defaults_reproduce_section_6():
    p = PdvParams.default(3)
    assert p.c == (0.1, 0.1, 0.01) and p.d == (15.0, 60.0, 1.25)
    np.testing.assert_allclose(p.k_pu, (200.0, 600.0, 200.0))
    law = make_law("pdv", p, gravity=lambda q: np.zeros(3))
    out = law.step([0, 0, 0], [0, 0, 0], [math.pi / 2, math.pi / 4, math.pi / 4], [0] * 3, 0.0025)
    np.testing.assert_allclose(out.tau, [40.0, 120.0, 12.0], rtol=1e-12)
    s = make_law("sinhv", SinhvParams.default(3), gravity=lambda q: np.zeros(3))
    out = s.step([0, 0, 0], [0, 0, 0], [math.pi / 2, math.pi / 4, math.pi / 4], [0] * 3, 0.0025)
    np.testing.assert_allclose(out.tau, [40.0, 120.0, 12.0], rtol=1e-12)
    np.testing.assert_allclose(out.kp, [17.37, 137.18, 13.73], rtol=0.01)


def test_backward_difference_velocity():
    p = dataclasses.replace(PdvParams.default(3), velocity_source="backward_difference")
    law = PdvLaw(p, gravity=lambda q: np.zeros(3))
    out0 = law.step([0, 0, 0], [9, 9, 9], [0, 0, 0], [0, 0, 0], 0.0025)
    np.testing.assert_allclose(out0.kv, p.d)  # first sample: velocity 0, measured dq ignored
    out1 = law.step([0.0025, 0, 0], [9, 9, 9], [0.0025, 0, 0], [0, 0, 0], 0.0025)
    assert out1.kv[0] == pytest.approx(0.1 * DEG + 15.0)  # 1 rad/s read in deg/s (eq. 33)
    assert out1.tau[0] == pytest.approx(-(0.1 * DEG + 15.0) * 1.0)


def test_validation():
    with pytest.raises(ParameterError, match=r"a\[2\] must be >= 0; got a\[2\]=-1"):
        PdvParams(n=3, a=(1.0, -1.0, 1.0), b=(1.0, 1.0, 1.0))
    with pytest.raises(ParameterError, match=r"d must have 3 entries"):
        PdvParams(n=3, a=(1.0,) * 3, b=(1.0,) * 3, d=(1.0, 2.0))
    with pytest.raises(ParameterError, match="velocity_source must be one of"):
        PdvParams(n=3, a=(1.0,) * 3, b=(1.0,) * 3, velocity_source="euler")
    with pytest.raises(ParameterError, match=r"kv_speed_unit must be one of 'deg/s', 'rad/s'"):
        PdvParams(n=3, a=(1.0,) * 3, b=(1.0,) * 3, kv_speed_unit="rpm")
    with pytest.raises(ParameterError, match="documented defaults only for n=3"):
        SinhvParams.default(2)
    with pytest.raises(ParameterError, match=r"params must be a SinhvParams"):
        SinhvLaw(PdvParams.default(3), gravity=lambda q: np.zeros(3))
