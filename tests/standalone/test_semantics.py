"""The standalone FMUs behave as their pythonfmu twins: sampling, errors, FMU state.

Sampling and errors are compared with the twin (the pythonfmu FMU built from
the same sources) call by call; FMU-state tests check that a restored or
deserialized state continues exactly as the original, and that garbage or
foreign state bytes are refused with fmi2Error (in a subprocess, so that a
crash would fail the test rather than the session).
"""

from __future__ import annotations

import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
from fmpy.fmi1 import FMICallException
from fmu_helpers import (
    DISCARD,
    ERROR,
    get_reals,
    initialize,
    messages,
    names,
    set_reals,
    set_values,
)

pytestmark = pytest.mark.fmu

T = 0.0025

#: A step sequence with every kind of step: T, multiples (inputs held over the
#: internal samples), divisors (sample-and-hold), mixed divisors reaching a sample.
STEPS = [T, T, 2 * T, T / 2, T / 2, T, T / 4, T / 4, T / 2, 3 * T, T / 3, T / 3, T / 3, T, 5 * T]


def _drive(slave, n: int, rounds: int, seed: int) -> np.ndarray:
    """New random inputs before every step of STEPS (repeated); the outputs read
    after every input change and after every step."""
    rng = np.random.default_rng(seed)
    ins = [v for base in ("q", "dq", "qd", "dqd") for v in names(base, n)]
    outs = [v for base in ("tau", "kp", "kv") for v in names(base, n)]
    rows, t = [], 0.0
    for _ in range(rounds):
        for h in STEPS:
            set_reals(slave, ins, rng.uniform(-0.5, 0.5, 4 * n))
            rows.append(get_reals(slave, outs))
            slave.doStep(t, h)
            t += h
            rows.append(get_reals(slave, outs))
    return np.array(rows)


@pytest.mark.parametrize(("fmu", "n"), [("sofpd2", 2), ("pid3", 3), ("pdv3", 3)])
def test_every_kind_of_step_gives_the_twins_outputs(
    fmu: str, n: int, fmu_dir: Path, standalone_dir: Path, open_slave
) -> None:
    results = []
    for path in (fmu_dir / f"{fmu}.fmu", standalone_dir / f"{fmu}.fmu"):
        slave = open_slave(path, "steps")
        initialize(slave)
        results.append(_drive(slave, n, rounds=8, seed=11))
        warnings = [m for s, m in slave.log if s == 1]
        assert len(warnings) == 1 and "sampled every" in warnings[0]  # logged once
    twin, alone = results
    assert np.max(np.abs(alone - twin)) <= 1e-9


def _failing_step(slave, t: float, h: float) -> tuple[int, str]:
    with pytest.raises(FMICallException) as info:
        slave.doStep(t, h)
    return info.value.status, _reason(slave, "fmi2DoStep at")


def _reason(slave, start: str) -> str:
    """The FMU's own error message (without the instance prefix) that starts with ``start``.

    The twin's front library logs pythonfmu's report of the failure after it.
    """
    for message in messages(slave):
        text = message.split(": ", 1)[1]
        if text.startswith(start):
            return text
    raise AssertionError(f"no message starting with {start!r}: {messages(slave)}")


@pytest.mark.parametrize(
    ("before", "h"),
    [
        ([], 0.001),  # neither a multiple nor a divisor
        ([T / 2], 2 * T),  # a multiple starting between two sample instants
        ([T / 2], T * 2 / 3),  # a divisor step straddling a sample instant
        ([], -T),
        ([], float("nan")),
    ],
)
def test_a_bad_step_fails_as_in_the_twin(
    before: list[float], h: float, fmu_dir: Path, standalone_dir: Path, open_slave
) -> None:
    outcome = []
    for path in (fmu_dir / "sofpd2.fmu", standalone_dir / "sofpd2.fmu"):
        slave = open_slave(path, "bad-step")
        initialize(slave)
        t = 0.0
        for step in before:
            slave.doStep(t, step)
            t += step
        outcome.append(_failing_step(slave, t, h))
        open_slave.dead(slave)
    (twin_status, twin_msg), (status, msg) = outcome
    assert status == ERROR == twin_status
    if h == h and h > 0:  # noqa: PLR0124 - the twin formats nan/negative steps with repr
        assert msg == twin_msg


def test_the_internal_sample_limit_is_the_twins(
    fmu_dir: Path, standalone_dir: Path, open_slave
) -> None:
    """MAX_INTERNAL_STEPS = 10 000 law samples per fmi2DoStep in both kinds: a step of
    10 000 T runs, one of 10 001 T is refused with fmi2Error (the time is unchanged)."""
    from vargain.fmi_adapter import MAX_INTERNAL_STEPS

    for path in (fmu_dir / "pd2.fmu", standalone_dir / "pd2.fmu"):
        slave = open_slave(path, "huge")
        initialize(slave)
        slave.doStep(0.0, MAX_INTERNAL_STEPS * T)
        status, msg = _failing_step(slave, MAX_INTERNAL_STEPS * T, (MAX_INTERNAL_STEPS + 1) * T)
        assert status == ERROR, path
        assert "10001" in msg and "10000" in msg and "MAX_INTERNAL_STEPS" in msg, msg
        open_slave.dead(slave)


@pytest.mark.parametrize(
    ("fmu", "params"),
    [
        ("sofpd2", {"k_pl": 1200.0}),
        ("sofpd2", {"kp0[1]": 100.0}),
        ("sofpd3", {"qi_sign": "both"}),
        ("pd3", {"Kp[2]": -1.0}),
        ("pdv3", {"velocity_source": "tachometer"}),
        ("sinhv3", {"d[3]": 0.0}),
        ("pid3", {"integral_fraction": 1.5}),
        ("tanh3", {"gravity_payload": -2.0}),
        ("reference_circle", {"radius": 0.5}),
        ("reference_table3", {"omega[2]": 0.0}),
    ],
)
def test_bad_parameters_fail_exit_initialization_as_in_the_twin(
    fmu: str, params: dict, fmu_dir: Path, standalone_dir: Path, open_slave
) -> None:
    outcome = []
    for path in (fmu_dir / f"{fmu}.fmu", standalone_dir / f"{fmu}.fmu"):
        slave = open_slave(path, "bad-param")
        slave.setupExperiment(startTime=0.0)
        slave.enterInitializationMode()
        set_values(slave, params)
        with pytest.raises(FMICallException) as info:
            slave.exitInitializationMode()
        open_slave.dead(slave)
        outcome.append(
            (info.value.status, _reason(slave, "fmi2ExitInitializationMode: initialization failed"))
        )
    (twin_status, twin_msg), (status, msg) = outcome
    assert status == ERROR == twin_status
    assert msg == twin_msg
    name = next(iter(params))
    assert name in msg


def test_a_non_finite_input_discards_the_step_as_in_the_twin(
    fmu_dir: Path, standalone_dir: Path, open_slave
) -> None:
    outcome = []
    for path in (fmu_dir / "pd3.fmu", standalone_dir / "pd3.fmu"):
        slave = open_slave(path, "nan")
        initialize(slave)
        slave.doStep(0.0, T)
        set_reals(slave, ["qd[2]"], [float("inf")])
        status, msg = _failing_step(slave, T, T)
        open_slave.dead(slave)
        outcome.append((status, msg))
    assert outcome[0] == outcome[1]
    assert outcome[1] == (
        DISCARD,
        "fmi2DoStep at t=0.0025 s (step 0.0025 s): qd must be finite; got qd[2]=inf (joint 2)",
    )


def test_unknown_value_references_and_types_are_refused(standalone_dir: Path, open_slave) -> None:
    slave = open_slave(standalone_dir / "sofpd2.fmu", "vr")
    initialize(slave)
    for call in (
        lambda: slave.getReal([999]),
        lambda: slave.setReal([999], [1.0]),
        lambda: slave.getInteger([0]),  # q[1] is a Real
        lambda: slave.setReal([8], [1.0]),  # tau[1] is an output
        lambda: slave.setReal([25], [1.0]),  # k_pl is fixed after initialization
    ):
        with pytest.raises(FMICallException) as info:
            call()
        assert info.value.status == ERROR
    errors = messages(slave)
    assert "unknown value reference 999 (this FMU has 0..72)" in errors[0]
    assert "is a Real variable, not Integer" in errors[2]
    assert "tau[1] (vr 8) is an output" in errors[3]
    assert "k_pl (vr 25) is a fixed parameter" in errors[4]
    assert slave.getReal([0]) == [0.0]  # still usable


def test_an_fmu_state_continues_exactly(standalone_dir: Path, open_slave) -> None:
    """get/set and serialize/deserialize capture the whole state (SOF tuner buffers)."""
    slave = open_slave(standalone_dir / "sofpd2.fmu", "state")
    initialize(slave)
    _drive(slave, 2, rounds=2, seed=1)
    state = slave.getFMUstate()
    first = _drive(slave, 2, rounds=3, seed=2)
    slave.setFMUstate(state)
    assert np.array_equal(_drive(slave, 2, rounds=3, seed=2), first)
    data = slave.serializeFMUstate(state)
    slave.freeFMUstate(state)
    restored = slave.deSerializeFMUstate(data)
    slave.setFMUstate(restored)
    assert np.array_equal(_drive(slave, 2, rounds=3, seed=2), first)
    slave.freeFMUstate(restored)


def test_plant_substeps_beyond_the_internal_step_limit_are_refused(
    standalone_dir: Path, open_slave
) -> None:
    """The bound and the message of the pythonfmu twin (plant_fmu/slave.py)."""
    slave = open_slave(standalone_dir / "plant_cicese2.fmu", "substeps")
    initialize(slave, {"substeps": 10_000})  # the bound itself is allowed
    slave = open_slave(standalone_dir / "plant_cicese2.fmu", "substeps")
    slave.setupExperiment(startTime=0.0)
    slave.enterInitializationMode()
    set_values(slave, {"substeps": 100_000})
    with pytest.raises(FMICallException) as info:
        slave.exitInitializationMode()
    open_slave.dead(slave)
    assert info.value.status == ERROR
    assert _reason(slave, "fmi2ExitInitializationMode: initialization failed") == (
        "fmi2ExitInitializationMode: initialization failed: substeps must be <= 10000 (MAX_INTERNAL_STEPS: RK4 substeps "
        "one fmi2DoStep may run); got substeps=100000"
    )


def _plant_run(slave, t0: float, steps: int) -> np.ndarray:
    outs = [v for base in ("q", "dq", "tau_applied") for v in names(base, 2)]
    set_reals(slave, ["tau[1]", "tau[2]"], [20.0, 8.0])
    rows = []
    for k in range(steps):
        slave.doStep(t0 + k * T, T)
        rows.append(get_reals(slave, outs))
    return np.array(rows)


@pytest.mark.parametrize("via", ["pointer", "bytes"])
def test_a_restored_plant_state_carries_its_parameters(
    via: str, standalone_dir: Path, open_slave
) -> None:
    """A state of a plant with payload = 2 kg restored into one with payload = 0
    continues exactly as its source, and reports the source's payload."""
    path = standalone_dir / "plant_cicese2.fmu"
    source, other = open_slave(path, "source"), open_slave(path, "other")
    initialize(source, {"payload": 2.0})
    initialize(other)
    _plant_run(source, 0.0, 40)
    _plant_run(other, 0.0, 7)
    state = source.getFMUstate()
    if via == "bytes":
        restored = other.deSerializeFMUstate(source.serializeFMUstate(state))
        other.setFMUstate(restored)
        other.freeFMUstate(restored)
    else:
        other.setFMUstate(state)
    source.freeFMUstate(state)
    assert other.getReal([other.vrs["payload"]]) == [2.0]
    expected = _plant_run(source, 40 * T, 100)
    assert np.array_equal(_plant_run(other, 40 * T, 100), expected)
    # and back: the default parameters' state into the payload instance
    fresh = open_slave(path, "fresh")
    initialize(fresh)
    state = fresh.getFMUstate()
    source.setFMUstate(state)
    fresh.freeFMUstate(state)
    assert np.array_equal(_plant_run(source, 0.0, 50), _plant_run(fresh, 0.0, 50))


_GARBAGE_SCRIPT = textwrap.dedent(
    """
    import sys, random
    sys.path.insert(0, sys.argv[3])
    from fmu_helpers import open_slave, initialize, messages
    from fmpy.fmi1 import FMICallException
    a = open_slave(sys.argv[1], "a"); initialize(a)
    b = open_slave(sys.argv[2], "b"); initialize(b)
    a.doStep(0.0, 0.0025)
    good = bytearray(a.serializeFMUstate(a.getFMUstate()))
    foreign = bytes(b.serializeFMUstate(b.getFMUstate()))
    rng = random.Random(5)
    cases = [b"", b"x" * 7, bytes(good[:-1]), bytes(good) + b"\\0", foreign,
             bytes(rng.getrandbits(8) for _ in range(len(good)))]
    for k in (0, 9, 20, 100, len(good) // 2, len(good) - 1):
        bad = bytearray(good); bad[k] ^= 0x40; cases.append(bytes(bad))
    refused = 0
    for case in cases:
        try:
            a.deSerializeFMUstate(case)
        except FMICallException as exc:
            refused += exc.status == 3
    print("refused", refused, "of", len(cases))
    print(messages(a)[-1])
    a.setFMUstate(a.deSerializeFMUstate(bytes(good)))
    a.doStep(0.0025, 0.0025)
    print("alive")
    """
)


def test_garbage_or_foreign_state_bytes_are_refused(standalone_dir: Path, tmp_path: Path) -> None:
    script = tmp_path / "garbage.py"
    script.write_text(_GARBAGE_SCRIPT)
    tests = str(Path(__file__).resolve().parents[1])
    proc = subprocess.run(
        [sys.executable, str(script), str(standalone_dir / "sofpd2.fmu"),
         str(standalone_dir / "sofpd3.fmu"), tests],
        capture_output=True, text=True, timeout=120, check=False,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    lines = proc.stdout.splitlines()
    assert lines[0] == "refused 12 of 12"
    assert "fmi2DeSerializeFMUstate: the" in lines[1] and "Sofpd2Fmu" in lines[1]
    assert lines[-1] == "alive"
