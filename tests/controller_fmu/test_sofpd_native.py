"""The compiled SOF-PD core against the Python law (the oracle), to the bit.

Long random input sequences (errors of every scale, so every Q_I class, Q_F
saturation and gain bound is visited), the default 2-DOF parameters, the
Table 7 parameters of ``sofpd-table7`` and the other options, and the
snapshot/restore and get_state/set_state paths the controller FMU uses.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from fmu_helpers import python_and_native

from controller_fmu.laws import sofpd_native
from controller_fmu.laws.sofpd import SofpdLaw, SofpdParams
from vargain.errors import ParameterError

H = 0.0025
TABLE7 = {"k_pu": 3500.0, "scale_kp": 0.0005714285714285715}  # sofpd-table7.toml


@pytest.fixture(autouse=True)
def _cores(native_cores):
    return native_cores


def pair(params: SofpdParams, monkeypatch: pytest.MonkeyPatch) -> tuple[SofpdLaw, SofpdLaw]:
    """(Python law, compiled law) with the same parameters."""
    return python_and_native(lambda: SofpdLaw(params), monkeypatch)


def inputs(n: int, steps: int, seed: int) -> np.ndarray:
    """``(steps, 4, n)``: q, dq, qd, dqd with tracking errors from 1e-6 to 2 rad."""
    rng = np.random.default_rng(seed)
    t = np.arange(steps) * H
    qd = 0.8 * np.sin(np.outer(t, 0.7 + np.arange(n)))
    dqd = np.gradient(qd, H, axis=0)
    scale = 10.0 ** rng.uniform(-6, 0.3, size=(steps // 50 + 1, n)).repeat(50, axis=0)[:steps]
    err = np.cumsum(rng.normal(size=(steps, n)), axis=0) / np.sqrt(steps) * scale
    err[rng.random(steps) < 0.01] *= 50.0  # occasional jumps: B errors, Q_F saturation
    q = qd - err
    dq = dqd + rng.normal(scale=0.1, size=(steps, n))
    return np.stack([q, dq, qd, dqd], axis=1)


def bits(out) -> bytes:
    return out.tau.tobytes() + out.kp.tobytes() + out.kv.tobytes()


def run_both(params: SofpdParams, monkeypatch, steps: int = 20_000, seed: int = 0) -> None:
    py, nat = pair(params, monkeypatch)
    for k, (q, dq, qd, dqd) in enumerate(inputs(params.n, steps, seed)):
        a, b = py.step(q, dq, qd, dqd, H), nat.step(q, dq, qd, dqd, H)
        assert bits(a) == bits(b), f"sample {k}: {a} != {b}"
    assert py.get_state() == nat.get_state()


CASES = {
    "default": {},
    "table7": TABLE7,
    "measured-signed-zero": {
        "velocity_source": "measured",
        "qi_sign": "signed",
        "rule_buffer_init": "zero",
    },
    "depth1-narrow": {"past_buffer_depth": 1, "membership_width": 1.5, "d_kp": 3.0},
    "depth7": {"past_buffer_depth": 7, "kp0": (600.0, 1100.0), "kv0": (15.0, 12.0)},
}


@pytest.mark.parametrize("case", CASES, ids=list(CASES))
def test_random_sequences_bit_identical(case, monkeypatch):
    params = dataclasses.replace(SofpdParams.default(2), **CASES[case])
    run_both(params, monkeypatch, seed=len(case))


def test_three_joints_bit_identical(monkeypatch):
    run_both(SofpdParams.default(3), monkeypatch, steps=5000, seed=3)


def test_snapshot_restore_and_state_round_trip(monkeypatch):
    """The controller FMU's paths: re-evaluation from a snapshot, FMU state copies."""
    params = dataclasses.replace(SofpdParams.default(2), **TABLE7)
    py, nat = pair(params, monkeypatch)
    seq = inputs(2, 4000, 7)
    rng = np.random.default_rng(1)
    for k, (q, dq, qd, dqd) in enumerate(seq):
        if k % 5 == 0:  # a first evaluation with other inputs, then from the snapshot again
            snaps = py.snapshot(), nat.snapshot()
            py.step(q + 0.1, dq, qd, dqd, H)
            nat.step(q + 0.1, dq, qd, dqd, H)
            py.restore(snaps[0])
            nat.restore(snaps[1])
        if k % 97 == 0:  # serialised state into a fresh law of the other kind
            state = nat.get_state()
            assert state == py.get_state()
            with monkeypatch.context() as m:
                m.setenv("VARGAIN_NATIVE", "0")
                py = SofpdLaw(params)
            py.set_state(state)
            fresh = SofpdLaw(params)
            fresh.set_state(py.get_state())
            nat = fresh
        a, b = py.step(q, dq, qd, dqd, H), nat.step(q, dq, qd, dqd, H)
        assert bits(a) == bits(b), f"sample {k}"
        if rng.random() < 0.002:
            py.reset()
            nat.reset()
    assert py.p_tuners[1].get_state() == nat.p_tuners[1].get_state()
    assert py.v_tuners[0].get_state() == nat.v_tuners[0].get_state()


def test_switch_forces_python(monkeypatch):
    monkeypatch.setenv("VARGAIN_NATIVE", "0")
    assert not sofpd_native.available()
    assert not SofpdLaw(SofpdParams.default(2)).native


def test_step_lists_checks_and_period_changes(monkeypatch):
    """The single-call step and every way out of it: lists, ints, bad inputs, a new h."""
    params = SofpdParams.default(2)
    py, nat = pair(params, monkeypatch)
    seq = inputs(2, 3000, 11)
    h2 = H * (1 + 1e-7)  # passes the sample-period check, changes the velocity
    for k, (q, dq, qd, dqd) in enumerate(seq):
        h = h2 if 1000 <= k < 1500 else H
        if k % 400 == 399:  # a non-finite input: the same error, the state untouched
            bad = dq.copy()
            bad[1] = np.nan
            errors = []
            for law in (py, nat):
                with pytest.raises(ParameterError) as info:
                    law.step(q, bad, qd, dqd, h)
                errors.append(str(info.value))
            assert errors[0] == errors[1] and "dq[2]" in errors[0]
        if k % 7 == 0:
            args = (q.tolist(), dq.tolist(), list(qd), dqd.reshape(1, 2))  # the checked path
        elif k % 7 == 1:
            args = (q.astype(np.float32).astype(float), dq, qd, dqd)
        else:
            args = (q, dq, qd, dqd)
        if k % 2:
            a = py.step_lists(*args, h)
            b = nat.step_lists(*args, h)
            assert np.array(a).tobytes() == np.array(b).tobytes(), f"sample {k}"
        else:
            assert bits(py.step(*args, h)) == bits(nat.step(*args, h)), f"sample {k}"
    assert py.get_state() == nat.get_state()
    with pytest.raises(ParameterError):
        nat.step(seq[0][0], seq[0][1], seq[0][2], np.array([1.0, 2.0, 3.0]), H)
    with pytest.warns(np.exceptions.ComplexWarning):  # as the Python path: real part kept
        outs = [
            law.step(seq[0][0], seq[0][1], seq[0][2], np.array([1j, 2.0]), H) for law in (py, nat)
        ]
    assert bits(outs[0]) == bits(outs[1])
    assert py.get_state() == nat.get_state()


def test_bound_input_block(monkeypatch):
    """Inputs read in place from the caller's block (the controller FMU's stores)."""
    py, nat = pair(SofpdParams.default(2), monkeypatch)
    block = np.zeros((4, 2))
    q, dq, qd, dqd = block
    nat.bind_inputs(q, dq, qd, dqd)
    assert nat._core._bound
    for k, row in enumerate(inputs(2, 3000, 21)):
        block[:] = row
        if k % 500 == 499:
            block[3, 0] = np.inf  # refused in C, then by the Python checks with the message
            with pytest.raises(ParameterError, match=r"dqd\[1\]"):
                nat.step_lists(q, dq, qd, dqd, H)
            with pytest.raises(ParameterError, match=r"dqd\[1\]"):
                py.step_lists(q, dq, qd, dqd, H)
            block[:] = row
        a, b = py.step_lists(q, dq, qd, dqd, H), nat.step_lists(q, dq, qd, dqd, H)
        assert np.array(a).tobytes() == np.array(b).tobytes(), f"sample {k}"
    assert py.get_state() == nat.get_state()
    other = np.zeros((4, 3))
    assert not nat._core.bind_inputs(*other[:, :2])  # not consecutive: not bound
    assert not nat._core.bind_inputs(q, qd, dq, dqd)  # out of order: not bound
