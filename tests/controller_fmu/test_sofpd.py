"""SOF-PD: hand-worked tuner trace, input section, validation, closed loop vs PD."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from controller_fmu.laws.pd import PdLaw, PdParams
from controller_fmu.laws.sofpd import (
    TABLE1_P,
    SofpdLaw,
    SofpdParams,
    SofTuner,
    quantize_f,
    quantize_i,
)
from vargain.errors import ParameterError


def p_tuner() -> SofTuner:
    return SofTuner(TABLE1_P, 150.0, 150.0, 1100.0, 2.0 / 1100.0, 0.3, 12.0, 4, "gain")


def test_quantizers_hand_values():
    assert quantize_f(1.528) == 1.5
    assert quantize_f(0.24) == 0.0
    assert quantize_f(0.25) == 0.5
    assert quantize_f(-0.25) == -0.5
    assert quantize_f(7.0) == 6.0
    assert quantize_f(-100.0) == -6.0
    assert [quantize_i(x, 0.1, 0.25, 3.0) for x in (0.05, -0.2, 1.0, -3.0)] == [1, 2, 3, 4]
    assert quantize_i(-1.0, 0.1, 0.25, 3.0, "signed") == 1


def test_one_tuner_hand_worked_trace():
    """Trace worked by hand (see the derivation in the literal numbers)."""
    t = p_tuner()
    # sample 1: e M, de S, e_QF=2, de_QF=1. k_Q = Q_F(150*2/1100=0.273) = 0.5
    k = t.update(3, 2, 2.0, 1.0)
    last = t.last
    assert last["k_q"] == 0.5 and last["p_index"] == 4.0 and last["past"] == 0.5
    assert last["rule"] == 4.5
    assert last["rules"] == [4.5, 0.5, 0.5, 0.5]
    assert last["mu_e"] == pytest.approx([0.7916667, 0.875, 0.875, 0.875])
    assert last["mu_de"] == pytest.approx([0.7083333, 0.9583333, 0.9583333, 0.9583333])
    assert last["G"] == pytest.approx([0.7083333, 0.875, 0.875, 0.875])
    assert (last["u"], last["u1"]) == (1, 2)  # tie -> the more recent rules
    assert last["dk"] == pytest.approx(0.4375)
    assert k == pytest.approx(150.13125)
    # sample 2: same inputs -> rules [4.5, 4.5, 0.5, 0.5], still the 0.875 pair
    assert t.update(3, 2, 2.0, 1.0) == pytest.approx(150.2625)
    assert (t.last["u"], t.last["u1"]) == (2, 3)
    # sample 3: one 0.5 rule left: dk = (0.875*0.5 + 0.7083333*4.5)/2 = 1.8125
    assert t.update(3, 2, 2.0, 1.0) == pytest.approx(150.80625)
    assert t.last["dk"] == pytest.approx(1.8125)
    # sample 4: all rules 4.5, G = 0.7083333 -> dk = 3.1875
    assert t.update(3, 2, 2.0, 1.0) == pytest.approx(151.7625)
    # sample 5: e S (table -2), e_QF=0.5, de_QF=0: rule -1.5,
    # G = [0.8333, 0.625, 0.625, 0.625], dk = (0.8333*-1.5 + 0.625*4.5)/2 = 0.78125
    assert t.update(2, 2, 0.5, 0.0) == pytest.approx(151.996875)
    assert t.last["rule"] == -1.5
    assert t.last["G"] == pytest.approx([0.8333333, 0.625, 0.625, 0.625])
    assert t.last["dk"] == pytest.approx(0.78125)


def test_tuner_clips_at_lower_bound():
    t = p_tuner()
    for _ in range(50):
        k = t.update(2, 2, 0.5, 0.0)  # S error: rule = -2 + 0.5 < 0
    assert k == 150.0


def test_input_section_uses_scalings():
    law = SofpdLaw(SofpdParams.default(2))
    # joint 1: scale_e = 7.64 -> 0.2 rad = 1.528 -> (M, 1.5); de = 1e-4 * 6000 = 0.6 -> (M, 0.5)
    assert law.input_section(0, 0.2, 1e-4) == (3, 3, 1.5, 0.5)


def test_first_step_torque_and_defaults():
    p = SofpdParams.default(2)
    assert (p.k_pl, p.k_pu, p.k_vl, p.k_vu) == (150.0, 1100.0, 10.0, 15.0)
    assert p.kp0 == (150.0, 150.0) and p.kv0 == (10.0, 10.0)
    law = SofpdLaw(p)
    out = law.step([0, 0], [0, 0], [0.7854, 0.0872], [0, 0], 0.0025)
    # e B, de Z at the first sample -> table 0, rules = k_Q > 0: gains creep up slightly
    assert np.all(out.kp >= 150.0) and np.all(out.kp < 151.0)
    np.testing.assert_allclose(out.tau, out.kp * np.array([0.7854, 0.0872]))


@pytest.mark.parametrize(
    ("changes", "match"),
    [
        ({"k_pl": 1200.0}, "k_pl must be < k_pu; got k_pl=1200, k_pu=1100"),
        ({"k_vl": 15.0}, "k_vl must be < k_vu; got k_vl=15, k_vu=15"),
        ({"k_pl": -1.0}, r"k_pl must be > 0; got k_pl=-1"),
        ({"kp0": (100.0, 150.0)}, r"kp0 must lie in \[k_pl, k_pu\] = \[150, 1100\]"),
        ({"membership_width": 0.0}, "membership_width must be > 0"),
        ({"scale_e": (1.0, -2.0)}, r"scale_e\[2\] must be > 0; got scale_e\[2\]=-2"),
        ({"performance_index_p": ((0.0,) * 4,) * 3}, r"performance_index_p must be a 4x4"),
        ({"past_buffer_depth": 0}, r"past_buffer_depth must be an integer in \[1, inf\]"),
        ({"qi_s": 0.05}, "qi_z must be < qi_s"),
        ({"qi_sign": "abs"}, "qi_sign must be one of 'magnitude', 'signed'"),
        ({"d_kp": -0.1}, "d_kp must be > 0"),
    ],
)
def test_validation_messages(changes, match):
    with pytest.raises(ParameterError, match=match):
        dataclasses.replace(SofpdParams.default(2), **changes)


def test_sample_period_must_match():
    law = SofpdLaw(SofpdParams.default(2))
    with pytest.raises(ParameterError, match="h must equal sample_period=0.0025"):
        law.step([0, 0], [0, 0], [0, 0], [0, 0], 0.001)


# --- closed loop on the CICESE arm (closed form of robots.md, independent oracle) ---
L1, LC1, LC2, M1, M2, I1, I2, G0 = 0.45, 0.091, 0.048, 23.902, 3.880, 1.266, 0.093, 9.81
FV = np.array([2.288, 0.175])
FC = np.array([7.17, 1.734])
TMAX = np.array([150.0, 15.0])


def _dyn(x, tau):
    q, dq = x[:2], x[2:]
    c2, s2 = np.cos(q[1]), np.sin(q[1])
    m12 = M2 * (LC2**2 + L1 * LC2 * c2) + I2
    m = np.array(
        [
            [M1 * LC1**2 + M2 * (L1**2 + LC2**2 + 2 * L1 * LC2 * c2) + I1 + I2, m12],
            [m12, M2 * LC2**2 + I2],
        ]
    )
    c = M2 * L1 * LC2 * s2 * np.array([[-dq[1], -(dq[0] + dq[1])], [dq[0], 0.0]])
    g2 = M2 * LC2 * G0 * np.sin(q[0] + q[1])
    g = np.array([(M1 * LC1 + M2 * L1) * G0 * np.sin(q[0]) + g2, g2])
    rhs = tau - c @ dq - g - FV * dq - FC * np.tanh(dq / 0.05)
    return np.concatenate([dq, np.linalg.solve(m, rhs)])


def _ref(t):
    a, b, c = np.array([0.7854, 0.0872]), np.array([0.2, 0.2]), np.array([0.17, 0.2])
    s = 1 - np.exp(-0.5 * t**3)
    ds = 1.5 * t**2 * np.exp(-0.5 * t**3)
    return a + b * s + c * s * np.sin(t), b * ds + c * ds * np.sin(t) + c * s * np.cos(t)


def _l2(law, t_end=8.0, h=0.0025):
    x = np.zeros(4)
    sq = 0.0
    gains = []
    for k in range(int(t_end / h)):
        qd, dqd = _ref(k * h)
        out = law.step(x[:2], x[2:], qd, dqd, h)
        tau = np.clip(out.tau, -TMAX, TMAX)
        e = qd - x[:2]
        sq += float(e @ e)
        gains.append(out.kp.copy())
        k1 = _dyn(x, tau)
        k2 = _dyn(x + h / 2 * k1, tau)
        k3 = _dyn(x + h / 2 * k2, tau)
        k4 = _dyn(x + h * k3, tau)
        x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return np.sqrt(sq / (t_end / h)), np.array(gains)


def test_sofpd_beats_table6_pd_in_l2_on_cicese2():
    l2_pd, _ = _l2(PdLaw(PdParams.default(2)))
    l2_sof, gains = _l2(SofpdLaw(SofpdParams.default(2)))
    assert l2_sof < 0.7 * l2_pd
    # P gains rise as the error settles and stay within Table 4
    assert gains[-1, 0] > gains[400, 0] > 150.0
    assert np.all((gains >= 150.0) & (gains <= 1100.0))
