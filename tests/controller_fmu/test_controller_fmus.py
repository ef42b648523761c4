"""Built controller FMUs against independent oracles (the papers' formulas).

Every FMU is driven through fmpy's ``FMU2Slave`` exactly as a sampled loop
does: set the inputs q, dq, qd, dqd at t_k, read tau (direct feedthrough),
``fmi2DoStep(t_k, h)`` (commits the law state).  The expected torques are
computed here from the equations (gravity from the robots.md closed form, not
from pinocchio); SOF-PD is compared bit for bit with the pure core
``SofpdLaw`` fed the same inputs.
"""

from __future__ import annotations

import math
from pathlib import Path

import fmu_helpers as fh  # tests/ is on sys.path (tests/conftest.py)
import numpy as np
import pytest

pytestmark = pytest.mark.fmu

H = 0.0025

# robots.md, cicese2 link parameters (also rotradi3 shoulder/elbow)
M1, M2, L1, LC1, LC2, G = 23.902, 3.880, 0.45, 0.091, 0.048, 9.81


def g_cicese2(q: np.ndarray) -> np.ndarray:
    """Closed-form gravity vector of robots.md (q1 from the downward vertical)."""
    q1, q2 = q
    g2 = M2 * LC2 * G * math.sin(q1 + q2)
    return np.array([(M1 * LC1 + M2 * L1) * G * math.sin(q1) + g2, g2])


def g_rotradi3(q: np.ndarray) -> np.ndarray:
    """Base joint carries no gravity torque; shoulder/elbow as cicese2 with q2, q3."""
    return np.concatenate([[0.0], g_cicese2(q[1:])])


def _inputs(n: int, steps: int, seed: int, big: bool = False) -> list[dict[str, np.ndarray]]:
    rng = np.random.default_rng(seed)
    scale = 2.0 if big else 0.6
    out = []
    for k in range(steps):
        t = k * H
        qd = np.array([0.8 * math.sin(1.3 * t + i) + 0.3 * i for i in range(n)])
        out.append(
            {
                "q": qd - rng.uniform(-scale, scale, n),
                "dq": rng.uniform(-2.0, 2.0, n),
                "qd": qd,
                "dqd": rng.uniform(-0.5, 0.5, n),
            }
        )
    return out


def drive(slave, n: int, seq, *, reads: int = 1) -> dict[str, np.ndarray]:
    """Sampled-loop drive: set inputs, read outputs (``reads`` times), doStep."""
    ins = [f"{s}[{i + 1}]" for s in ("q", "dq", "qd", "dqd") for i in range(n)]
    outs = fh.names("tau", n) + fh.names("kp", n) + fh.names("kv", n)
    rows = []
    for k, u in enumerate(seq):
        fh.set_reals(slave, ins, np.concatenate([u["q"], u["dq"], u["qd"], u["dqd"]]))
        vals = fh.get_reals(slave, outs)
        for _ in range(reads - 1):
            assert np.array_equal(vals, fh.get_reals(slave, outs))
        rows.append(vals)
        slave.doStep(k * H, H)
    r = np.array(rows)
    return {"tau": r[:, :n], "kp": r[:, n : 2 * n], "kv": r[:, 2 * n :]}


def _open_init(open_slave, fmu_dir: Path, name: str, params: dict, inst: str = "ctrl"):
    s = open_slave(fmu_dir / f"{name}.fmu", inst)
    fh.initialize(s, params)
    return s


def _assert_close(got: np.ndarray, want: np.ndarray, what: str, tol: float = 1e-9) -> float:
    dev = float(np.max(np.abs(got - want) / (1.0 + np.abs(want))))
    assert dev <= tol, f"{what}: max relative deviation {dev:.3g}"
    return dev


# ---------------------------------------------------------------------- PD
def test_pd2_table6_measured_velocity(fmu_dir, open_slave) -> None:
    s = _open_init(open_slave, fmu_dir, "pd2", {"velocity_source": "measured"})
    seq = _inputs(2, 60, seed=10)
    out = drive(s, 2, seq)
    kp, kv = np.array([190.0, 170.0]), np.array([10.0, 10.0])
    want = np.array([kp * (u["qd"] - u["q"]) + kv * (u["dqd"] - u["dq"]) for u in seq])
    _assert_close(out["tau"], want, "pd2 tau", 1e-13)
    assert np.all(out["kp"] == kp) and np.all(out["kv"] == kv)


def test_pd2_backward_difference_and_custom_gains(fmu_dir, open_slave) -> None:
    params = {
        "Kp[1]": 50.0,
        "Kp[2]": 20.0,
        "Kv[1]": 3.0,
        "Kv[2]": 1.0,
        "velocity_source": "backward_difference",
    }
    s = _open_init(open_slave, fmu_dir, "pd2", params)
    seq = _inputs(2, 40, seed=11)
    out = drive(s, 2, seq)
    kp, kv = np.array([50.0, 20.0]), np.array([3.0, 1.0])
    want, q_prev = [], None
    for u in seq:
        v = np.zeros(2) if q_prev is None else (u["q"] - q_prev) / H  # zero at the first sample
        q_prev = u["q"]
        want.append(kp * (u["qd"] - u["q"]) + kv * (u["dqd"] - v))
    _assert_close(out["tau"], np.array(want), "pd2 backward difference", 1e-12)


def test_pd3_with_gravity_compensation(fmu_dir, open_slave) -> None:
    s = _open_init(open_slave, fmu_dir, "pd3", {"velocity_source": "measured"})
    seq = _inputs(3, 60, seed=12)
    out = drive(s, 3, seq)
    kp, kv = np.array([18.0, 110.0, 11.0]), np.array([6.0, 25.0, 1.5])
    want = np.array(
        [kp * (u["qd"] - u["q"]) + kv * (u["dqd"] - u["dq"]) + g_rotradi3(u["q"]) for u in seq]
    )
    _assert_close(out["tau"], want, "pd3 tau")


# ---------------------------------------------------------------------- PDv, SINHv
VG_PARAMS = {
    "a[1]": 1.2,
    "a[2]": 0.8,
    "a[3]": 2.0,
    "b[1]": 4.0,
    "b[2]": 5.5,
    "b[3]": 3.0,
    "c[1]": 0.1,
    "c[2]": 0.1,
    "c[3]": 0.01,
    "d[1]": 15.0,
    "d[2]": 60.0,
    "d[3]": 1.25,
    "velocity_source": "measured",
}


@pytest.mark.parametrize(("name", "shape"), [("pdv3", lambda e: e), ("sinhv3", np.sinh)])
@pytest.mark.parametrize(("unit", "speed"), [("deg/s", 180.0 / np.pi), ("rad/s", 1.0)])
def test_variable_gain_laws(fmu_dir, open_slave, name, shape, unit, speed) -> None:
    params = dict(VG_PARAMS)
    if unit != "deg/s":  # the default is not set, so the FMU's own default is exercised
        params["kv_speed_unit"] = unit
    s = _open_init(open_slave, fmu_dir, name, params)
    seq = _inputs(3, 60, seed=13)
    out = drive(s, 3, seq)
    a = np.array([VG_PARAMS[f"a[{i}]"] for i in (1, 2, 3)])
    b = np.array([VG_PARAMS[f"b[{i}]"] for i in (1, 2, 3)])
    c = np.array([VG_PARAMS[f"c[{i}]"] for i in (1, 2, 3)])
    d = np.array([VG_PARAMS[f"d[{i}]"] for i in (1, 2, 3)])
    kp_want, kv_want, tau_want = [], [], []
    for u in seq:
        e = u["qd"] - u["q"]
        kp = np.exp(-a * np.abs(e) + b)  # eq. (30)
        kv = c * np.abs(u["dq"] * speed) + d  # eq. (33), |dq| in kv_speed_unit
        kp_want.append(kp)
        kv_want.append(kv)
        tau_want.append(kp * shape(e) - kv * u["dq"] + g_rotradi3(u["q"]))  # eq. (4) / (7)
    _assert_close(out["kp"], np.array(kp_want), f"{name} kp", 1e-13)
    _assert_close(out["kv"], np.array(kv_want), f"{name} kv", 1e-13)
    _assert_close(out["tau"], np.array(tau_want), f"{name} tau")


def test_pdv3_default_design_reads_back(fmu_dir, open_slave) -> None:
    """Defaults: k_pi(0) = exp(b_i) = k_pu = (200, 600, 200) N m/rad (§6.1, inferred)."""
    s = _open_init(open_slave, fmu_dir, "pdv3", {"velocity_source": "measured"})
    b = fh.get_reals(s, ["b[1]", "b[2]", "b[3]"])
    np.testing.assert_allclose(np.exp(b), [200.0, 600.0, 200.0], rtol=1e-12)
    q = np.array([0.1, 0.2, 0.3])
    seq = [{"q": q, "dq": np.zeros(3), "qd": q, "dqd": np.zeros(3)}]
    out = drive(s, 3, seq)
    np.testing.assert_allclose(out["kp"][0], np.exp(b), rtol=1e-14)
    _assert_close(out["tau"][0], g_rotradi3(q), "pdv3 tau at zero error")


# ---------------------------------------------------------------------- PID, Tanh
def test_pid3_with_anti_windup_clamp(fmu_dir, open_slave) -> None:
    s = _open_init(open_slave, fmu_dir, "pid3", {"velocity_source": "measured"})
    # large persistent errors (2 rad) saturate every integrator within 1.25 s
    seq = _inputs(3, 700, seed=14, big=True)
    for u in seq[:600]:
        u["q"] = u["qd"] - np.array([2.0, -2.0, 1.5])
    out = drive(s, 3, seq)
    kp, ki, kv = (
        np.array([18.0, 110.0, 11.0]),
        np.array([4.0, 25.0, 2.5]),
        np.array([6.0, 25.0, 1.5]),
    )
    z_max = 0.2 * np.array([50.0, 150.0, 15.0]) / ki  # |K_i z| <= 0.2 tau_max
    z = np.zeros(3)
    want, clamped = [], np.zeros(3, dtype=bool)
    for u in seq:
        e = u["qd"] - u["q"]
        z = np.clip(z + H * e, -z_max, z_max)  # rectangle rule, then clamp
        clamped |= np.abs(z) == z_max
        want.append(kp * e + ki * z - kv * u["dq"] + g_rotradi3(u["q"]))  # eq. (34)
    assert clamped.all(), "the sequence must exercise the clamp on every joint"
    _assert_close(out["tau"], np.array(want), "pid3 tau")


def test_tanh3(fmu_dir, open_slave) -> None:
    s = _open_init(open_slave, fmu_dir, "tanh3", {"velocity_source": "measured"})
    seq = _inputs(3, 60, seed=15, big=True)
    out = drive(s, 3, seq)
    kp, kv = np.array([35.0, 85.0, 9.0]), np.array([6.0, 20.0, 1.5])
    want = np.array(
        [kp * np.tanh(u["qd"] - u["q"]) - kv * np.tanh(u["dq"]) + g_rotradi3(u["q"]) for u in seq]
    )  # eq. (35)
    _assert_close(out["tau"], want, "tanh3 tau")


# ---------------------------------------------------------------------- SOF-PD
def _sof_sequence(steps: int) -> list[dict[str, np.ndarray]]:
    """Table 3 reference with a decaying, oscillating tracking error (tuners active)."""
    from reference_fmu.references import Table3Trajectory

    traj = Table3Trajectory()
    seq = []
    for k in range(steps):
        t = k * H
        qd, dqd, _ = traj.evaluate(t)
        err = (
            np.array([0.7854, 0.0872])
            * math.exp(-2.0 * t)
            * np.array([math.cos(7 * t), math.cos(5 * t + 0.3)])
        )
        seq.append(
            {
                "q": qd - err,
                "dq": dqd + 0.01 * np.array([math.sin(9 * t), 0.0]),
                "qd": qd,
                "dqd": dqd,
            }
        )
    return seq


def _core_sofpd(seq, params=None):
    from controller_fmu.laws import SofpdLaw, SofpdParams

    law = SofpdLaw(params or SofpdParams.default(2))
    rows = []
    for u in seq:
        o = law.step(u["q"], u["dq"], u["qd"], u["dqd"], H)
        rows.append((o.tau, o.kp, o.kv))
    return {k: np.array([r[i] for r in rows]) for i, k in enumerate(("tau", "kp", "kv"))}


def test_sofpd2_bit_identical_to_core(fmu_dir, open_slave) -> None:
    seq = _sof_sequence(1200)
    s = _open_init(open_slave, fmu_dir, "sofpd2", {})
    out = drive(s, 2, seq)
    ref = _core_sofpd(seq)
    for k in ("tau", "kp", "kv"):
        assert np.array_equal(out[k], ref[k]), k
    # the tuners really moved the gains away from Table 5 and stayed in Table 4 bounds
    assert np.ptp(out["kp"][:, 0]) > 1.0 and np.ptp(out["kv"][:, 0]) > 0.01
    assert out["kp"].min() >= 150.0 and out["kp"].max() <= 1100.0
    assert out["kv"].min() >= 10.0 and out["kv"].max() <= 15.0


def test_pd2_through_fmpy_simulate_fmu(fmu_dir) -> None:
    """``fmpy.simulate_fmu`` with an input table gives the same torques, one sample later.

    simulate_fmu's co-simulation loop at each communication point t_k *sets*
    the inputs from the table (u(t_k)), calls ``fmi2DoStep(t_k, h)``, and only
    then *records* the outputs, at t_{k+1}.  A feedthrough controller holds
    the torque it computed from u(t_k) after the step, so the recorded row at
    t_{k+1} is tau(u(t_k)) -- the one-sample shift of a Jacobi-type master --
    while row 0 (recorded after initialization, inputs already applied) is
    tau(u(t_0)).
    """
    from fmpy import simulate_fmu

    steps = 80
    seq = _inputs(2, steps + 1, seed=16)
    names = [f"{s}[{i + 1}]" for s in ("q", "dq", "qd", "dqd") for i in range(2)]
    dtype = [("time", np.float64)] + [(n, np.float64) for n in names]
    table = np.zeros(steps + 1, dtype=dtype)
    table["time"] = np.arange(steps + 1) * H
    for j, n in enumerate(names):
        sig, i = n[:-3], int(n[-2]) - 1
        table[n] = [u[sig][i] for u in seq]
        assert j >= 0
    res = simulate_fmu(
        str(fmu_dir / "pd2.fmu"),
        start_time=0.0,
        stop_time=steps * H,
        step_size=H,
        output_interval=H,
        input=table,
        output=["tau[1]", "tau[2]"],
        start_values={"velocity_source": "measured"},
    )
    kp, kv = np.array([190.0, 170.0]), np.array([10.0, 10.0])
    want = np.array([kp * (u["qd"] - u["q"]) + kv * (u["dqd"] - u["dq"]) for u in seq])
    got = np.column_stack([res["tau[1]"], res["tau[2]"]])
    assert len(got) == steps + 1
    np.testing.assert_allclose(res["time"], table["time"], rtol=0, atol=1e-12)
    _assert_close(got[0], want[0], "row 0", 1e-9)
    _assert_close(got[1:], want[:-1], "rows 1..N = tau(u(t_{k-1}))", 1e-9)


# ---------------------------------------------------------------------- bad inputs
def _init_fails(open_slave, fmu_dir, name, params, inst="bad_ctrl") -> str:
    return " | ".join(fh.init_must_fail(open_slave, fmu_dir / f"{name}.fmu", params, inst))


def _host_still_works(open_slave, fmu_dir, name="sofpd2") -> None:
    s = _open_init(open_slave, fmu_dir, name, {}, inst="after_bad")
    out = drive(s, 2, _sof_sequence(3))
    assert np.all(np.isfinite(out["tau"]))


def test_sofpd2_bounds_inverted(fmu_dir, open_slave) -> None:
    text = _init_fails(open_slave, fmu_dir, "sofpd2", {"k_pl": 1200.0, "k_pu": 1100.0})
    assert "k_pl must be < k_pu; got k_pl=1200, k_pu=1100" in text
    _host_still_works(open_slave, fmu_dir)


def test_pd2_negative_gain(fmu_dir, open_slave) -> None:
    text = _init_fails(open_slave, fmu_dir, "pd2", {"Kp[1]": -5.0})
    assert "must be >= 0" in text and "-5" in text
    assert "kp[1]" in text.lower()
    _host_still_works(open_slave, fmu_dir, "pd2")


def test_pd2_negative_gain_message_uses_fmi_name(fmu_dir, open_slave) -> None:
    text = _init_fails(open_slave, fmu_dir, "pd2", {"Kp[1]": -5.0})
    assert "Kp[1]" in text


def test_sofpd2_nan_in_performance_table(fmu_dir, open_slave) -> None:
    text = _init_fails(open_slave, fmu_dir, "sofpd2", {"performance_index_p[2,2]": float("nan")})
    assert "performance_index_p must be finite" in text and "nan" in text
    _host_still_works(open_slave, fmu_dir)


def test_nan_input_discards_step_naming_input_and_joint(fmu_dir, open_slave) -> None:
    from fmpy.fmi1 import FMICallException

    s = _open_init(open_slave, fmu_dir, "sofpd2", {}, inst="nan_ctrl")
    drive(s, 2, _sof_sequence(5))
    fh.set_reals(s, ["q[1]"], [float("nan")])
    tau = fh.get_reals(s, ["tau[1]", "tau[2]"])  # reading never raises into the host
    assert np.all(np.isnan(tau))
    with pytest.raises(FMICallException) as info:
        s.doStep(5 * H, H)
    assert info.value.status == fh.DISCARD
    text = " | ".join(fh.messages(s))
    assert "q must be finite; got q[1]=nan (joint 1)" in text, text
    _host_still_works(open_slave, fmu_dir)


def test_wrong_step_size_fails_the_call(fmu_dir, open_slave) -> None:
    """A step that is neither a multiple nor a divisor of T fails doStep (see test_sampling)."""
    from fmpy.fmi1 import FMICallException

    s = _open_init(open_slave, fmu_dir, "sofpd2", {}, inst="dt_ctrl")
    u = _sof_sequence(1)[0]
    ins = [f"{n}[{i + 1}]" for n in ("q", "dq", "qd", "dqd") for i in range(2)]
    fh.set_reals(s, ins, np.concatenate([u["q"], u["dq"], u["qd"], u["dqd"]]))
    with pytest.raises(FMICallException) as info:
        s.doStep(0.0, 0.004)
    assert info.value.status == fh.ERROR  # the front library: fmi2Error (pythonfmu: Fatal)
    text = " | ".join(fh.messages(s))
    assert "step size 0.004 s is neither an integer multiple nor an integer divisor" in text, text
    _host_still_works(open_slave, fmu_dir)


# ---------------------------------------------------------------------- FMU state
def test_sofpd2_fmu_state_roundtrip(fmu_dir, open_slave) -> None:
    seq = _sof_sequence(400)
    s = _open_init(open_slave, fmu_dir, "sofpd2", {}, inst="state_ctrl")
    drive_from = _drive_at
    drive_from(s, seq[:200], 0)
    state = s.getFMUstate()
    first = drive_from(s, seq[200:], 200)
    s.setFMUstate(state)
    again = drive_from(s, seq[200:], 200)
    assert np.array_equal(first, again)
    blob = s.serializeFMUstate(state)
    state2 = s.deSerializeFMUstate(blob)
    s.setFMUstate(state2)
    third = drive_from(s, seq[200:], 200)
    assert np.array_equal(first, third)
    # the restored tuners are the mid-run ones: equal to the core run over all 400 samples
    ref = _core_sofpd(seq)
    assert np.array_equal(first[:, :2], ref["tau"][200:])
    assert np.array_equal(first[:, 2:4], ref["kp"][200:])
    s.freeFMUstate(state)
    s.freeFMUstate(state2)


def _drive_at(s, seq, k0: int, n: int = 2) -> np.ndarray:
    ins = [f"{x}[{i + 1}]" for x in ("q", "dq", "qd", "dqd") for i in range(n)]
    outs = fh.names("tau", n) + fh.names("kp", n) + fh.names("kv", n)
    rows = []
    for j, u in enumerate(seq):
        fh.set_reals(s, ins, np.concatenate([u["q"], u["dq"], u["qd"], u["dqd"]]))
        rows.append(fh.get_reals(s, outs))
        s.doStep((k0 + j) * H, H)
    return np.array(rows)


# ---------------------------------------------------------------------- isolation
def test_two_instances_do_not_share_state(fmu_dir, open_slave) -> None:
    seq_a = _sof_sequence(300)
    seq_b = [{k: v * 0.5 + 0.1 for k, v in u.items()} for u in _sof_sequence(300)]
    a = _open_init(open_slave, fmu_dir, "sofpd2", {}, inst="A")
    b = _open_init(open_slave, fmu_dir, "sofpd2", {"kp0[1]": 400.0}, inst="B")
    rows_a, rows_b = [], []
    for k in range(300):  # interleaved
        rows_a.append(_drive_at(a, [seq_a[k]], k)[0])
        rows_b.append(_drive_at(b, [seq_b[k]], k)[0])
    solo_a = _drive_at(_open_init(open_slave, fmu_dir, "sofpd2", {}, inst="A_solo"), seq_a, 0)
    import dataclasses

    from controller_fmu.laws import SofpdParams

    pb = dataclasses.replace(SofpdParams.default(2), kp0=(400.0, 150.0))
    ref_b = _core_sofpd(seq_b, pb)
    assert np.array_equal(np.array(rows_a), solo_a)
    assert np.array_equal(np.array(rows_b)[:, :2], ref_b["tau"])
    assert not np.array_equal(np.array(rows_a), np.array(rows_b))


# ---------------------------------------------------------------------- feedthrough
def test_feedthrough_reads_and_resets_at_same_instant(fmu_dir, open_slave) -> None:
    """Reading twice gives the same tau; re-setting an input re-evaluates from the
    committed state: the SOF buffers advance once per doStep, never per read/set."""
    seq = _sof_sequence(300)
    s = _open_init(open_slave, fmu_dir, "sofpd2", {}, inst="ft")
    ins = [f"{x}[{i + 1}]" for x in ("q", "dq", "qd", "dqd") for i in range(2)]
    outs = ["tau[1]", "tau[2]", "kp[1]", "kp[2]", "kv[1]", "kv[2]"]
    rows = []
    for k, u in enumerate(seq):
        wrong = np.concatenate([u["q"] + 0.3, u["dq"], u["qd"], u["dqd"]])
        fh.set_reals(s, ins, wrong)
        first = fh.get_reals(s, outs)
        assert np.array_equal(first, fh.get_reals(s, outs))  # read twice: same value
        fh.set_reals(s, ins, np.concatenate([u["q"], u["dq"], u["qd"], u["dqd"]]))
        r1 = fh.get_reals(s, outs)
        assert np.array_equal(r1, fh.get_reals(s, outs))
        fh.set_reals(s, ["q[1]"], [u["q"][0]])  # same value again: still no extra update
        assert np.array_equal(r1, fh.get_reals(s, outs))
        rows.append(r1)
        s.doStep(k * H, H)
    ref = _core_sofpd(seq)
    rows = np.array(rows)
    assert np.array_equal(rows[:, :2], ref["tau"])
    assert np.array_equal(rows[:, 2:4], ref["kp"])
    assert np.array_equal(rows[:, 4:], ref["kv"])


@pytest.mark.parametrize(
    ("fmu", "param", "value"),
    [("sofpd2", "k_pu", 900.0), ("plant_cicese2", "payload", 1.0), ("pd2", "velocity_source", "x")],
)
def test_fixed_parameter_cannot_change_after_initialization(fmu_dir, open_slave, fmu, param, value):
    """FMI 2.0 'fixed' parameters: a set (of any type) after initialization fails the
    call with fmi2Error and a logged reason, and leaves the value unchanged."""
    from fmpy.fmi1 import FMICallException
    from fmu_helpers import initialize, messages, set_values

    slave = open_slave(fmu_dir / f"{fmu}.fmu", "fixed")
    initialize(slave)
    read = slave.getString if isinstance(value, str) else slave.getReal
    before = read([slave.vrs[param]])[0]
    with pytest.raises(FMICallException) as info:
        set_values(slave, {param: value})
    assert info.value.status >= fh.ERROR
    assert read([slave.vrs[param]])[0] == before
    assert any(
        f"parameter {param} (value reference {slave.vrs[param]}) is fixed and cannot change "
        "after initialization" in m
        for m in messages(slave)
    ), messages(slave)
    slave.doStep(0.0, 0.0025)  # the instance stays usable


@pytest.mark.parametrize(
    ("fmu", "kp_unit", "kv_unit"),
    [
        ("sofpd2", "N.m/rad", "N.m.s/rad"),  # eq. (3): Kp q~ + Kv dq~
        ("pd3", "N.m/rad", "N.m.s/rad"),
        ("pdv3", "N.m/rad", "N.m.s/rad"),  # eq. (4)
        ("sinhv3", "N.m", "N.m.s/rad"),  # eq. (7): Kp sinh(q~)
        ("pid3", "N.m/rad", "N.m.s/rad"),  # eq. (34)
        ("tanh3", "N.m", "N.m"),  # eq. (35): Kp tanh(q~) - Kv tanh(dq)
    ],
)
def test_gain_output_units_follow_each_law_equation(fmu_dir, fmu, kp_unit, kv_unit):
    from fmpy import read_model_description

    md = read_model_description(str(fmu_dir / f"{fmu}.fmu"))
    units = {v.name: v.unit for v in md.modelVariables}
    assert units["kp[1]"] == kp_unit and units["kv[1]"] == kv_unit
