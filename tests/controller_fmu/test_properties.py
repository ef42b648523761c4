"""Hypothesis properties shared by all laws."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from controller_fmu.laws import LAWS, make_law
from controller_fmu.laws.sofpd import SofpdParams

H = 0.0025
finite = st.floats(-3.0, 3.0, allow_nan=False)


def zero_gravity(n):
    return lambda q: np.zeros(n)


def default_params(name):
    params_cls, _ = LAWS[name]
    n = 2 if name in ("sofpd", "pd") else 3
    return params_cls.default(n)


def build(name, **changes):
    p = dataclasses.replace(default_params(name), **changes)
    return make_law(name, p, gravity=zero_gravity(p.n))


sof_params = st.builds(
    lambda kpl, span, kvl, vspan, f0, fv, w, depth, dkp, dkv, se, sde, init, sign: SofpdParams(
        n=2,
        k_pl=kpl,
        k_pu=kpl + span,
        k_vl=kvl,
        k_vu=kvl + vspan,
        kp0=(kpl + f0 * span,) * 2,
        kv0=(kvl + fv * vspan,) * 2,
        scale_e=(se, se),
        scale_de_i=(sde, sde),
        scale_de_f=(sde, sde),
        membership_width=w,
        past_buffer_depth=depth,
        d_kp=dkp,
        d_kv=dkv,
        rule_buffer_init=init,
        qi_sign=sign,
    ),
    st.floats(1.0, 500.0),
    st.floats(1.0, 3000.0),
    st.floats(0.5, 20.0),
    st.floats(0.1, 20.0),
    st.floats(0.0, 1.0),
    st.floats(0.0, 1.0),
    st.floats(0.5, 20.0),
    st.integers(1, 8),
    st.floats(0.01, 100.0),
    st.floats(0.001, 10.0),
    st.floats(0.1, 100.0),
    st.floats(10.0, 1e4),
    st.sampled_from(["gain", "zero"]),
    st.sampled_from(["magnitude", "signed"]),
)


@settings(max_examples=40, deadline=None)
@given(sof_params, st.lists(st.tuples(finite, finite, finite, finite), min_size=1, max_size=60))
def test_sof_gains_stay_within_bounds(p, refs):
    law = make_law("sofpd", p)
    for q1, q2, r1, r2 in refs:
        out = law.step([q1, q2], [0.0, 0.0], [r1, r2], [r1 - q1, 0.0], H)
        assert np.all((out.kp >= p.k_pl) & (out.kp <= p.k_pu))
        assert np.all((out.kv >= p.k_vl) & (out.kv <= p.k_vu))
        assert np.all(np.isfinite(out.tau))


@settings(max_examples=30, deadline=None)
@given(st.sampled_from(sorted(LAWS)), st.lists(finite, min_size=12, max_size=12))
def test_tau_finite_for_finite_inputs(name, xs):
    law = build(name, velocity_source="measured")
    n = law.n
    v = np.array(xs[: 4 * n]).reshape(4, n)
    out = law.step(v[0], v[1], v[2], v[3], H)
    assert out.tau.shape == (n,) and np.all(np.isfinite(out.tau))


@settings(max_examples=30, deadline=None)
@given(st.sampled_from(sorted(LAWS)), st.lists(finite, min_size=3, max_size=3))
def test_zero_error_zero_velocity_zero_action(name, qs):
    law = build(name)
    n = law.n
    q = np.array(qs[:n])
    for _ in range(3):  # with backward differences too: constant q gives zero velocity
        out = law.step(q, np.zeros(n), q, np.zeros(n), H)
        np.testing.assert_array_equal(out.tau, np.zeros(n))


def _trajectory(n, k):
    t = k * H
    q = 0.3 * np.sin(np.arange(1, n + 1) * t)
    return q, np.zeros(n), q + 0.2 * np.cos(t), np.full(n, 0.1)


@settings(max_examples=12, deadline=None)
@given(st.sampled_from(sorted(LAWS)), st.integers(1, 50), st.integers(1, 50))
def test_state_round_trip_bit_identical(name, n_before, n_after):
    law = build(name)
    for k in range(n_before):
        law.step(*_trajectory(law.n, k), H)
    state = json.loads(json.dumps(law.get_state()))  # JSON-serialisable
    first = [law.step(*_trajectory(law.n, n_before + k), H) for k in range(n_after)]
    law.set_state(state)
    again = [law.step(*_trajectory(law.n, n_before + k), H) for k in range(n_after)]
    for a, b in zip(first, again, strict=True):
        assert a.tau.tobytes() == b.tau.tobytes()
        assert a.kp.tobytes() == b.kp.tobytes() and a.kv.tobytes() == b.kv.tobytes()


@settings(max_examples=12, deadline=None)
@given(st.sampled_from(sorted(LAWS)), st.integers(1, 50), st.integers(1, 50))
def test_snapshot_restore_bit_identical_and_reusable(name, n_before, n_after):
    """snapshot()/restore() (the controller FMU's per-sample checkpoint) is exact,
    agrees with get_state(), and one snapshot can be restored more than once."""
    law = build(name)
    for k in range(n_before):
        law.step(*_trajectory(law.n, k), H)
    reference_state = law.get_state()
    snap = law.snapshot()
    runs = []
    for _ in range(2):
        runs.append([law.step(*_trajectory(law.n, n_before + k), H) for k in range(n_after)])
        law.restore(snap)
        assert law.get_state() == reference_state
    for a, b in zip(*runs, strict=True):
        assert a.tau.tobytes() == b.tau.tobytes()
        assert a.kp.tobytes() == b.kp.tobytes() and a.kv.tobytes() == b.kv.tobytes()


def test_sof_snapshot_survives_changes_of_every_buffer():
    # a coarse k_Q scaling and a large d_k make the past-state buffers move every
    # few samples, so a snapshot that aliased a buffer would be caught
    law = build("sofpd", scale_kp=0.02, d_kp=3.0)
    for k in range(20):
        law.step(*_trajectory(law.n, k), H)
    reference_state = law.get_state()
    snap = law.snapshot()
    for k in range(20):
        law.step(*_trajectory(law.n, 20 + k), H)
    moved = law.get_state()["extra"]["p_tuners"]
    before = reference_state["extra"]["p_tuners"]
    assert any(m["past"] != b["past"] for m, b in zip(moved, before, strict=True))
    assert any(m["rules"] != b["rules"] for m, b in zip(moved, before, strict=True))
    law.restore(snap)
    assert law.get_state() == reference_state


@settings(max_examples=12, deadline=None)
@given(st.sampled_from(sorted(LAWS)), st.integers(1, 30))
def test_instances_do_not_share_state_and_reset(name, steps):
    a, b = build(name), build(name)
    fresh = b.get_state()
    for k in range(steps):
        a.step(*_trajectory(a.n, k), H)
    assert b.get_state() == fresh
    a.reset()
    assert a.get_state() == fresh
    # the returned state is a deep copy
    s = a.get_state()
    if s["velocity"]["q_prev"] is not None:
        s["velocity"]["q_prev"][0] = 99.0
    assert a.get_state() == fresh


def test_set_state_rejects_foreign_state():
    import pytest

    from vargain.errors import ParameterError

    with pytest.raises(ParameterError, match="state must come from a 'pd' law; got law='pid'"):
        build("pd").set_state(build("pid").get_state())
