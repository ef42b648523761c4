"""Discrete-time semantics of the built controller FMUs for any master's step.

The law is sampled every T = 2.5 ms.  A communication step h = T / d is
sample-and-hold (at the sample instants the outputs equal those of the h = T
run, between them the torque is held); h = m T runs the law at every internal
sample instant with the inputs held (compared with an oracle loop of the core
law); any other step fails ``fmi2DoStep`` with the reason.  fmpy's defaults
(``simulate_fmu``, the ``fmpy simulate`` CLI) give full-length results.
"""

from __future__ import annotations

import csv
import math
import subprocess
import sys
from pathlib import Path

import fmu_helpers as fh  # tests/ is on sys.path (tests/conftest.py)
import numpy as np
import pytest

pytestmark = pytest.mark.fmu

T = 0.0025
SIGNALS = ("q", "dq", "qd", "dqd")


def _u(t: float, n: int) -> dict[str, np.ndarray]:
    """A smooth input signal with a tracking error that keeps the SOF tuners busy."""
    qd = np.array([0.8 * math.sin(1.3 * t + i) + 0.3 * i for i in range(n)])
    err = np.array([0.6 * math.exp(-1.5 * t) * math.cos((5 + i) * t) for i in range(n)])
    return {
        "q": qd - err,
        "dq": np.array([math.cos(2.0 * t + i) for i in range(n)]),
        "qd": qd,
        "dqd": np.array([1.04 * math.cos(1.3 * t + i) for i in range(n)]),
    }


def _ins(n: int) -> list[str]:
    return [f"{s}[{i + 1}]" for s in SIGNALS for i in range(n)]


def _outs(n: int) -> list[str]:
    return fh.names("tau", n) + fh.names("kp", n) + fh.names("kv", n)


def _run(slave, n: int, h: float, steps: int, *, hold_inputs_every: int = 1) -> np.ndarray:
    """Sampled loop at step ``h``: set u(t_k), read the outputs, doStep; rows at every t_k.

    The time of step k is ``k * h`` (an integer counter, like fmpy).
    """
    ins, outs = _ins(n), _outs(n)
    rows = []
    for k in range(steps):
        t = k * h
        u = _u(t, n)
        fh.set_reals(slave, ins, np.concatenate([u[s] for s in SIGNALS]))
        rows.append(fh.get_reals(slave, outs))
        slave.doStep(t, h)
    return np.array(rows)


@pytest.mark.parametrize(
    ("name", "n", "params"),
    [
        ("sofpd2", 2, {}),  # SOF tuners and backward-difference velocity: stateful
        ("pd2", 2, {}),  # backward difference
        ("pid3", 3, {}),  # integral state, gravity term
    ],
)
@pytest.mark.parametrize("d", [2, 5])  # h = 1.25 ms, 0.5 ms
def test_divisor_step_is_sample_and_hold(fmu_dir, open_slave, name, n, params, d) -> None:
    samples = 400
    ref_slave = open_slave(fmu_dir / f"{name}.fmu", "ref")
    fh.initialize(ref_slave, params)
    ref = _run(ref_slave, n, T, samples)
    fine_slave = open_slave(fmu_dir / f"{name}.fmu", "fine")
    fh.initialize(fine_slave, params)
    fine = _run(fine_slave, n, T / d, samples * d)
    # at the sample instants: the h = T run, bit for bit
    assert np.array_equal(fine[::d], ref), float(np.max(np.abs(fine[::d] - ref)))
    # between them: held (the inputs changed at every sub-step, the outputs did not)
    for j in range(1, d):
        assert np.array_equal(fine[j::d], fine[::d])
    assert np.ptp(ref[:, 0]) > 1.0  # the torque really moves
    assert not fh.messages(fine_slave, fh.WARNING)


def _oracle(name: str, n: int, m: int, steps: int, calls: int | None = None) -> np.ndarray:
    """The core law run m times per communication step (of m T) with the step's inputs held.

    ``calls`` overrides how often the law runs per step (1: a wrong oracle that
    advances the state once per communication step).
    """
    from controller_fmu.laws import LAWS, make_law

    law = make_law(name, LAWS[name][0].default(n))
    law.reset()
    rows = []
    for k in range(steps):
        u = _u(k * m * T, n)
        for j in range(m if calls is None else calls):
            out = law.step(u["q"], u["dq"], u["qd"], u["dqd"], T)
            if j == 0:  # read by the host at t_k (feedthrough), before the internal samples
                rows.append(np.concatenate([out.tau, out.kp, out.kv]))
    return np.array(rows)


@pytest.mark.parametrize(("law", "n"), [("sofpd", 2), ("pd", 2), ("pid", 3)])
@pytest.mark.parametrize("m", [2, 8])  # h = 5 ms, 20 ms (fmpy's defaults for 5 s, 20 s)
def test_multiple_step_runs_every_internal_sample_with_held_inputs(
    fmu_dir, open_slave, law, n, m
) -> None:
    steps = 150
    s = open_slave(fmu_dir / f"{law}{n}.fmu", "coarse")
    fh.initialize(s)
    got = _run(s, n, m * T, steps)
    want = _oracle(law, n, m, steps)
    dev = float(np.max(np.abs(got - want)))
    assert dev <= 1e-12, dev
    if law != "pd":  # PD has no state the held samples could advance (q_prev is held too)
        # the state advanced once per internal sample: one law call per step differs
        assert np.max(np.abs(got - _oracle(law, n, m, steps, calls=1))) > 1e-3
    warnings = [msg for st, msg in s.log if st == fh.WARNING]
    assert len(warnings) == 1, warnings
    assert f"= {m} x sample_period 0.0025 s" in warnings[0]
    assert "sampled every" in warnings[0]


def test_multiple_steps_without_new_inputs_are_new_samples(fmu_dir, open_slave) -> None:
    """Inputs set once, then only reads and steps of 2 T: every step runs 2 new samples.

    Without new inputs a read returns the held outputs (those of the last
    internal sample of the previous step), as after steps of T.
    """
    from controller_fmu.laws import LAWS, make_law

    n, m, steps = 3, 2, 40
    s = open_slave(fmu_dir / "pid3.fmu", "held")
    fh.initialize(s)
    u = _u(0.3, n)
    fh.set_reals(s, _ins(n), np.concatenate([u[x] for x in SIGNALS]))
    got = []
    for k in range(steps):
        got.append(fh.get_reals(s, _outs(n)))
        s.doStep(k * m * T, m * T)
    law = make_law("pid", LAWS["pid"][0].default(n))
    law.reset()
    calls = []
    for _ in range(steps * m):
        out = law.step(u["q"], u["dq"], u["qd"], u["dqd"], T)
        calls.append(np.concatenate([out.tau, out.kp, out.kv]))
    want = [calls[0]] + [calls[k * m - 1] for k in range(1, steps)]
    assert float(np.max(np.abs(np.array(got) - np.array(want)))) <= 1e-12
    assert np.ptp(np.array(got)[:, 0]) > 0.01  # the integral really moved tau


@pytest.mark.parametrize("h", [0.003, 0.0015, 0.0025 * 1.001])
def test_other_steps_fail_the_call_with_the_reason(fmu_dir, open_slave, h) -> None:
    from fmpy.fmi1 import FMICallException

    s = open_slave(fmu_dir / "sofpd2.fmu", "bad_step")
    fh.initialize(s)
    with pytest.raises(FMICallException) as info:
        s.doStep(0.0, h)
    open_slave.dead(s)
    assert info.value.status == fh.ERROR  # fmi2Error (the front library; pythonfmu: Fatal)
    text = " | ".join(fh.messages(s))
    assert f"step size {h:g} s is neither an integer multiple nor an integer divisor" in text
    assert "sample_period 0.0025 s" in text


def test_multiple_step_must_start_at_a_sample_instant(fmu_dir, open_slave) -> None:
    from fmpy.fmi1 import FMICallException

    s = open_slave(fmu_dir / "pd2.fmu", "straddle")
    fh.initialize(s)
    s.doStep(0.0, T / 2)
    with pytest.raises(FMICallException):
        s.doStep(T / 2, 2 * T)
    open_slave.dead(s)
    assert "starts between two sample instants (1/2 of a sample period" in " | ".join(
        fh.messages(s)
    )


def test_step_tolerance_is_relative_to_the_period(fmu_dir, open_slave) -> None:
    """Float noise in the step (fmpy computes t_{k+1} - t_k) is accepted; no warning at h = T."""
    s = open_slave(fmu_dir / "sofpd2.fmu", "noisy")
    fh.initialize(s)
    t = 0.0
    for k in range(200):
        t_next = (k + 1) * 0.1 / 40  # 0.0025 with float noise in the difference
        s.doStep(t, t_next - t)
        t = t_next
    assert not fh.messages(s, fh.WARNING)


def test_fmu_state_between_sample_instants(fmu_dir, open_slave) -> None:
    """Get/set FMU state restores the sample clock (phase between instants included)."""
    n, d = 2, 2
    s = open_slave(fmu_dir / "sofpd2.fmu", "state")
    fh.initialize(s)
    ins, outs = _ins(n), _outs(n)
    h = T / d

    def go(k0: int, k1: int) -> np.ndarray:
        rows = []
        for k in range(k0, k1):
            u = _u(k * h, n)
            fh.set_reals(s, ins, np.concatenate([u[x] for x in SIGNALS]))
            rows.append(fh.get_reals(s, outs))
            s.doStep(k * h, h)
        return np.array(rows)

    go(0, 11)  # ends half-way through a sample period
    state = s.getFMUState()
    first = go(11, 40)
    s.setFMUState(state)
    again = go(11, 40)
    s.freeFMUState(state)
    assert np.array_equal(first, again)


def test_dq_unused_is_logged_at_initialization(fmu_dir, open_slave) -> None:
    s = open_slave(fmu_dir / "sofpd2.fmu", "dq_info")
    fh.initialize(s)
    info = [msg for st, msg in s.log if "dq[1..2] are not used" in msg]
    assert len(info) == 1 and "velocity_source = 'measured'" in info[0]
    m = open_slave(fmu_dir / "pd2.fmu", "dq_used")
    fh.initialize(m, {"velocity_source": "measured"})
    assert not [msg for _, msg in m.log if "are not used" in msg]
    md = fh.read_md(fmu_dir / "pd2.fmu")
    dq = next(v for v in md.modelVariables if v.name == "dq[1]")
    assert "used only if velocity_source = 'measured'" in dq.description


# ------------------------------------------------------------------ fmpy defaults
@pytest.mark.parametrize(("stop", "rows"), [(5.0, 1001), (20.0, 1001), (1.0, 401)])
def test_fmpy_simulate_fmu_defaults_give_full_length(fmu_dir, capsys, stop, rows) -> None:
    """No output_interval: fmpy steps 2.5 ms doubled until <= 1000 points (5, 20 ms)."""
    from fmpy import simulate_fmu

    res = simulate_fmu(str(fmu_dir / "sofpd2.fmu"), stop_time=stop)
    assert len(res) == rows
    assert res["time"][-1] == pytest.approx(stop)
    printed = capsys.readouterr().out
    if rows == 1001:  # coarser than T: fmpy's default logger shows the warning once
        assert printed.count("[WARNING]") == 1 and "sampled every" in printed
    else:
        assert "[WARNING]" not in printed


def _input_csv(path: Path, n: int, stop: float) -> None:
    with path.open("w", newline="") as fh_:
        w = csv.writer(fh_)
        w.writerow(["time", *_ins(n)])
        for k in range(int(stop / 0.01) + 1):
            t = k * 0.01
            u = _u(t, n)
            w.writerow([f"{t:.6f}", *(f"{v:.12g}" for s in SIGNALS for v in u[s])])


@pytest.mark.slow
def test_fmpy_cli_defaults_give_full_length(fmu_dir, tmp_path) -> None:
    """``fmpy simulate pd2.fmu --input-file in.csv --stop-time 5`` as a new user types it."""
    inp, out = tmp_path / "in.csv", tmp_path / "out.csv"
    _input_csv(inp, 2, 5.0)
    fmpy_cli = Path(sys.executable).with_name("fmpy")
    cmd = [str(fmpy_cli)] if fmpy_cli.exists() else [sys.executable, "-m", "fmpy.cli"]
    proc = subprocess.run(  # noqa: S603 - fixed arguments
        [*cmd, "simulate", str(fmu_dir / "pd2.fmu"), "--input-file", str(inp),
         "--stop-time", "5", "--output-file", str(out)],
        capture_output=True, text=True, timeout=300, cwd=tmp_path,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    with out.open() as f:
        rows = list(csv.reader(f))
    assert len(rows) - 1 == 1001, len(rows)
    assert float(rows[-1][0]) == pytest.approx(5.0)
    assert "sampled every 0.005 s" in proc.stdout
