"""The adapter's guard on built FMUs: every refused FMI call fails with its reason, and
the host stays sound.

Each hostile call runs in a subprocess (raw ``fmpy.fmi2.FMU2Slave`` calls): a
reference-count fault there would show up as a crash of that process, in the
garbage collector, during the ordinary instantiate/step/free cycles that follow.
Before the guard, every case below crashed 17 to 20 of 20 such processes.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import fmu_helpers as fh  # tests/ is on sys.path (tests/conftest.py)
import numpy as np
import pytest

pytestmark = pytest.mark.fmu

TESTS = str(Path(__file__).resolve().parents[1])

#: The subprocess: one hostile call on an initialized pd2 (``argv[2]``), then the
#: same instance steps on, is reset, and ordinary cycles run with gc.collect().
_HOSTILE = """
import ctypes, gc, json, sys
sys.path.insert(0, sys.argv[3])
import fmu_helpers as fh
from fmpy.fmi1 import FMICallException

fmus, case = sys.argv[1], sys.argv[2]
s = fh.open_slave(f"{fmus}/pd2.fmu", "hostile")
fh.initialize(s)
v = s.vrs
other = fh.open_slave(f"{fmus}/sofpd2.fmu", "other")
fh.initialize(other)
twin = fh.open_slave(f"{fmus}/pd2.fmu", "twin")  # a second live instance of the FMU
fh.initialize(twin)

def flipped(blob):
    b = bytearray(blob)
    b[len(b) // 2] ^= 4
    return bytes(b)

calls = {
    "getReal unknown": lambda: s.getReal([999]),
    "getReal wrong type": lambda: s.getReal([v["velocity_source"]]),
    "setReal output": lambda: s.setReal([v["tau[1]"]], [1.0]),
    "setReal fixed": lambda: s.setReal([v["Kp[1]"]], [5.0]),
    "getInteger unknown": lambda: s.getInteger([999]),
    "setInteger unknown": lambda: s.setInteger([999], [1]),
    "getBoolean wrong type": lambda: s.getBoolean([v["q[1]"]]),
    "setBoolean wrong type": lambda: s.setBoolean([v["q[1]"]], [True]),
    "getString unknown": lambda: s.getString([999]),
    "setString wrong type": lambda: s.setString([v["q[1]"]], ["x"]),
    "setString fixed": lambda: s.setString([v["velocity_source"]], ["measured"]),
    "deserialize garbage": lambda: s.deSerializeFMUstate(b"garbage %s%n \\xff"),
    "deserialize truncated": lambda: s.deSerializeFMUstate(
        s.serializeFMUstate(s.getFMUstate())[:-10]),
    "deserialize bit-flipped": lambda: s.deSerializeFMUstate(
        flipped(s.serializeFMUstate(s.getFMUstate()))),
    "deserialize foreign": lambda: s.deSerializeFMUstate(
        other.serializeFMUstate(other.getFMUstate())),
    "setFMUstate foreign": lambda: s.setFMUstate(other.getFMUstate()),
    # refused at deserialization, or (two instances sharing one class) when set
    "deserialize garbage and set": lambda: s.setFMUstate(s.deSerializeFMUstate(b"garbage")),
    "doStep huge": lambda: s.doStep(0.0, 1e300),
    "doStep tiny": lambda: s.doStep(0.0, 1e-300),
    "setupExperiment inf": lambda: (s.reset(), s.setupExperiment(startTime=float("inf"))),
}
status = "OK"
try:
    calls[case]()
except FMICallException as exc:
    status = exc.status
errors = fh.messages(s)
if case.startswith("setupExperiment"):  # the instance was reset for the call
    fh.initialize(s)
# the instance is still usable: it steps, reads, serializes and resets
fh.set_reals(s, ["q[1]", "qd[1]"], [0.1, 0.5])
tau = s.getReal([v["tau[1]"]])[0]
s.doStep(0.0, 0.0025)
s.deSerializeFMUstate(s.serializeFMUstate(s.getFMUstate()))
s.reset()
fh.initialize(s)
s.doStep(0.0, 0.0025)
fh.free(s)
fh.free(other)
twin.doStep(0.0, 0.0025)
fh.free(twin)
for i in range(10):
    c = fh.open_slave(f"{fmus}/pd2.fmu", f"c{i}")
    fh.initialize(c)
    for k in range(20):
        c.doStep(k * 0.0025, 0.0025)
    fh.free(c)
    gc.collect()
print(json.dumps({"status": status, "errors": errors, "tau": tau}))
"""

#: (case, text the logged fmi2Error message must contain; a tuple: one of them, where
#: the front library refuses the call before the adapter sees it)
CASES = [
    ("getReal unknown", "fmi2GetReal: value reference 999 is not a variable of pd2 (Real variables: 0..14, 17..22)"),
    ("getReal wrong type", "fmi2GetReal: value reference 15 is velocity_source, a String variable of pd2"),
    ("setReal output", "fmi2SetReal: tau[1] (value reference 8, causality output) of pd2 cannot be set (Real inputs and parameters: 0..7, 14, 17..22)"),
    ("setReal fixed", "fmi2SetReal: parameter Kp[1] (value reference 19) is fixed and cannot change after initialization"),
    ("getInteger unknown", "fmi2GetInteger: value reference 999 is not a variable of pd2 (Integer variables: none)"),
    ("setInteger unknown", "fmi2SetInteger: value reference 999 is not a variable of pd2"),
    ("getBoolean wrong type", "fmi2GetBoolean: value reference 0 is q[1], a Real variable of pd2 (Boolean variables: 23)"),
    ("setBoolean wrong type", "fmi2SetBoolean: value reference 0 is q[1], a Real variable of pd2"),
    ("getString unknown", "fmi2GetString: value reference 999 is not a variable of pd2 (String variables: 15..16, 24)"),
    ("setString wrong type", "fmi2SetString: value reference 0 is q[1], a Real variable of pd2"),
    ("setString fixed", "fmi2SetString: parameter velocity_source (value reference 15) is fixed"),
    ("deserialize garbage", "fmi2DeSerializeFMUstate: 14 bytes are not a serialized vargain FMU state (they start with b'garbage "),
    ("deserialize truncated", "bytes: the header announces a state of"),
    ("deserialize bit-flipped", "the checksum does not match; the bytes were altered"),
    ("deserialize foreign", "are a state of FMU Sofpd2Fmu (GUID "),
    ("setFMUstate foreign", ("fmi2SetFMUstate: the state belongs to FMU Sofpd2Fmu (GUID ", "fmi2SetFMUstate: FMUstate 0x")),
    ("deserialize garbage and set", "7 bytes are not a serialized vargain FMU state"),
    ("doStep huge", "step size 1e+300 s = 4e+302 x sample_period 0.0025 s would run 4e+302 law samples in one call"),
    ("doStep tiny", "step size 1e-300 s = sample_period 0.0025 s / 2.5e+297: at most 10000 steps per sample period (MAX_INTERNAL_STEPS), i.e. steps down to 2.5e-07 s"),
    ("setupExperiment inf", "fmi2SetupExperiment: startTime must be finite; got inf"),
]  # fmt: skip


def _run_hostile(fmu_dir: Path, case: str) -> dict:
    proc = subprocess.run(  # noqa: S603 - fixed arguments
        [sys.executable, "-c", _HOSTILE, str(fmu_dir), case, TESTS],
        capture_output=True, text=True, timeout=600, check=False,
    )  # fmt: skip
    assert proc.returncode == 0, (case, proc.returncode, proc.stderr[-3000:])
    return json.loads(proc.stdout.strip().splitlines()[-1])


@pytest.mark.slow
@pytest.mark.parametrize(("case", "reason"), CASES, ids=[c for c, _ in CASES])
def test_a_refused_call_fails_with_its_reason_and_the_host_stays_sound(fmu_dir, case, reason):
    """The call fails (never fmi2OK), the reason is logged with fmi2Error status and
    names the call and the variable or value, the instance stays usable (steps,
    serializes, resets), and 10 ordinary cycles in the same process run clean."""
    got = _run_hostile(fmu_dir, case)
    assert got["status"] == fh.ERROR, got  # the front library reports the failure as fmi2Error
    reasons = reason if isinstance(reason, tuple) else (reason,)  # the front's or the adapter's
    assert any(r in m for r in reasons for m in got["errors"]), got["errors"]
    assert np.isfinite(got["tau"])


# ---------------------------------------------------------------------- non-finite results
def _steps_until_failure(slave, steps: int, h: float = 0.0025):
    from fmpy.fmi1 import FMICallException

    for k in range(steps):
        try:
            slave.doStep(k * h, h)
        except FMICallException as exc:
            return k, exc.status
    return None, None


@pytest.mark.parametrize(
    ("params", "inputs", "variable"),
    [
        ({"saturation": False}, {"tau[1]": 1e8}, "q[1]"),
        ({"dq0[1]": 1e4}, {}, "q[1]"),
    ],
    ids=["no saturation, tau=1e8", "dq0[1]=1e4"],
)
def test_a_plant_blow_up_fails_the_step_that_produced_it(
    fmu_dir, open_slave, params, inputs, variable
):
    """The plant's state never becomes NaN with fmi2OK: the step that would produce it
    fails with the variable, its value and the time, and the state stays as before."""
    s = open_slave(fmu_dir / "plant_cicese2.fmu", "blowup")
    fh.initialize(s, params)
    fh.set_values(s, inputs)
    outs = fh.names("q", 2) + fh.names("dq", 2)
    k, status = _steps_until_failure(s, 400)
    assert k is not None, "the blow-up was reported as fmi2OK"
    assert status == fh.ERROR
    text = fh.messages(s)[0]
    assert f"fmi2DoStep at t={k * 0.0025:.6g} s" in text and variable in text, text
    assert "not finite" in text and "nan" in text, text
    assert np.all(np.isfinite(fh.get_reals(s, outs)))  # the state before the failed step


@pytest.mark.parametrize(
    ("fmu", "params", "inputs", "variable"),
    [
        ("sofpd2", {}, {"q[1]": -1e308, "q[2]": -1e308, "qd[1]": 1e308, "qd[2]": 1e308}, "tau[1] = inf"),
        ("pdv3", {"b[1]": 800.0}, {"q[1]": 1.0}, "tau[1] = -inf"),
    ],
    ids=["sofpd2 finite 1e308 inputs", "pdv3 b[1]=800"],
)  # fmt: skip
def test_a_non_finite_torque_fails_the_call_that_computed_it(
    fmu_dir, open_slave, fmu, params, inputs, variable
):
    """Finite inputs that overflow the law: fmi2GetReal of tau (the feedthrough
    computes it) and fmi2DoStep fail with the output, its value and the time."""
    from fmpy.fmi1 import FMICallException

    s = open_slave(fmu_dir / f"{fmu}.fmu", "overflow")
    fh.initialize(s, params)
    fh.set_values(s, inputs)
    with pytest.raises(FMICallException) as info:
        s.getReal([s.vrs["tau[1]"]])
    assert info.value.status >= fh.ERROR
    with pytest.raises(FMICallException) as info:
        s.doStep(0.0, 0.0025)
    assert info.value.status == fh.ERROR
    text = " | ".join(fh.messages(s))
    assert f"fmi2GetReal: {variable} at t=0 s is not finite" in text, text
    assert f"fmi2DoStep at t=0 s (step 0.0025 s): {variable} at t=0 s is not finite" in text


# ---------------------------------------------------------------------- bounded loops
@pytest.mark.parametrize(
    ("fmu", "params", "reason"),
    [
        ("sofpd2", {"sample_period": 1e-9}, "sample_period must be in [2.5e-07, 25] s; got sample_period=1e-09: the default communication step of 0.0025 s would need 2.5e+06 samples per step (at most 10000, MAX_INTERNAL_STEPS)"),
        ("pd2", {"sample_period": 1e3}, "sample_period must be in [2.5e-07, 25] s; got sample_period=1000.0"),
        ("plant_cicese2", {"substeps": 100000}, "substeps must be <= 10000 (MAX_INTERNAL_STEPS: RK4 substeps one fmi2DoStep may run); got substeps=100000"),
    ],
    ids=["sample_period=1e-9", "sample_period=1e3", "substeps=1e5"],
)  # fmt: skip
def test_internal_steps_beyond_the_bound_are_refused_at_initialization(
    fmu_dir, open_slave, fmu, params, reason
):
    msgs = fh.init_must_fail(open_slave, fmu_dir / f"{fmu}.fmu", params, "bounded")
    assert any(reason in m for m in msgs), msgs


def test_a_step_of_more_samples_than_the_bound_is_refused_with_the_numbers(fmu_dir, open_slave):
    """h = 1e300 on a controller is refused at once; the largest allowed multiple runs."""
    from fmpy.fmi1 import FMICallException

    s = open_slave(fmu_dir / "pd2.fmu", "huge_step")
    fh.initialize(s)
    with pytest.raises(FMICallException) as info:
        s.doStep(0.0, 1e300)
    assert info.value.status == fh.ERROR
    text = fh.messages(s)[0]
    assert (
        "law samples in one call; at most 10000 (MAX_INTERNAL_STEPS), i.e. steps up to 25 s" in text
    )
    s.doStep(0.0, 10_000 * 0.0025)  # the bound itself is allowed
    with pytest.raises(FMICallException):
        s.doStep(25.0, 10_001 * 0.0025)


# ---------------------------------------------------------------------- FMU states
def _drive(slave, inputs: list[str], outputs: list[str], values: np.ndarray, k0: int) -> np.ndarray:
    rows = []
    for j, u in enumerate(values):
        fh.set_reals(slave, inputs, u)
        slave.doStep((k0 + j) * 0.0025, 0.0025)
        rows.append(fh.get_reals(slave, outputs))
    return np.array(rows)


@pytest.mark.parametrize(
    ("fmu", "params", "inputs", "outputs"),
    [
        ("plant_cicese2", {"payload": 2.0}, fh.names("tau", 2), fh.names("q", 2) + fh.names("dq", 2)),
        ("pd2", {"Kp[1]": 90.0, "Kv[2]": 3.0}, [f"{x}[{i}]" for x in ("q", "dq", "qd") for i in (1, 2)], fh.names("tau", 2)),
        ("reference_circle", {"radius": 0.05}, [], fh.names("qd", 3)),
    ],
    ids=["plant_cicese2 payload", "pd2 gains", "reference_circle radius"],
)  # fmt: skip
@pytest.mark.parametrize("serialized", [False, True], ids=["state", "bytes"])
def test_a_restored_state_continues_with_the_parameters_it_was_taken_with(
    fmu_dir, open_slave, fmu, params, inputs, outputs, serialized
):
    """Oracle: the source instance stepped on.  The target instance, built with
    the default parameters, continues to the bit like the source after
    fmi2SetFMUstate of the source's state, and reports the source's parameters."""
    rng = np.random.default_rng(3)
    values = rng.normal(scale=5.0, size=(120, len(inputs)))
    src = open_slave(fmu_dir / f"{fmu}.fmu", "source")
    dst = open_slave(fmu_dir / f"{fmu}.fmu", "target")
    fh.initialize(src, params)
    fh.initialize(dst)
    _drive(src, inputs, outputs, values[:60], 0)
    _drive(dst, inputs, outputs, values[60:], 0)
    state = src.getFMUstate()
    if serialized:
        state = dst.deSerializeFMUstate(src.serializeFMUstate(state))
    dst.setFMUstate(state)
    names = list(params)
    assert np.array_equal(fh.get_reals(dst, names), fh.get_reals(src, names))
    oracle = _drive(src, inputs, outputs, values[60:], 60)
    got = _drive(dst, inputs, outputs, values[60:], 60)
    assert np.array_equal(got, oracle)
    assert not fh.messages(dst)


def test_serialized_states_are_a_checked_envelope_around_json(fmu_dir, open_slave):
    """Magic, format version, identity (model identifier + GUID), length, JSON, SHA-256;
    no pickle anywhere."""
    import hashlib
    import struct

    s = open_slave(fmu_dir / "sofpd2.fmu", "format")
    fh.initialize(s)
    s.doStep(0.0, 0.0025)
    blob = s.serializeFMUstate(s.getFMUstate())
    magic, version, ident_len = struct.unpack_from("<8sHH", blob)
    assert (magic, version) == (b"VGFMUST\x00", 1)
    identity = json.loads(blob[12 : 12 + ident_len])
    assert identity == ["Sofpd2Fmu", s.md.guid]
    (body_len,) = struct.unpack_from("<Q", blob, 12 + ident_len)
    body = blob[20 + ident_len : 20 + ident_len + body_len]
    assert len(blob) == 20 + ident_len + body_len + 32
    assert hashlib.sha256(blob[:-32]).digest() == blob[-32:]
    payload = json.loads(body)
    assert payload["initialized"] is True and payload["flat"]["k_pu"] == 1100.0


@pytest.mark.slow
@pytest.mark.parametrize("fmu", ["sofpd2", "plant_cicese2"])
def test_state_round_trips_2000_cycles_bit_identical_and_reset_is_a_fresh_instance(
    fmu_dir, open_slave, fmu
):
    """get/serialize/deserialize/set at every one of 2000 steps changes nothing (to the
    bit), and after fmi2Reset the instance gives a fresh instance's results."""
    n = 2
    inputs = fh.names("tau", n) if fmu.startswith("plant") else [
        f"{x}[{i}]" for x in ("q", "dq", "qd", "dqd") for i in (1, 2)
    ]  # fmt: skip
    outputs = fh.names("q", n) + fh.names("dq", n) if fmu.startswith("plant") else (
        fh.names("tau", n) + fh.names("kp", n) + fh.names("kv", n)
    )  # fmt: skip
    values = np.random.default_rng(7).normal(scale=2.0, size=(2000, len(inputs)))
    plain = open_slave(fmu_dir / f"{fmu}.fmu", "plain")
    fh.initialize(plain)
    oracle = _drive(plain, inputs, outputs, values, 0)
    cycled = open_slave(fmu_dir / f"{fmu}.fmu", "cycled")
    fh.initialize(cycled)
    rows = []
    for k, u in enumerate(values):
        state = cycled.getFMUstate()
        restored = cycled.deSerializeFMUstate(cycled.serializeFMUstate(state))
        cycled.setFMUstate(restored)
        cycled.freeFMUstate(state)
        cycled.freeFMUstate(restored)
        rows.append(_drive(cycled, inputs, outputs, [u], k)[0])
    assert np.array_equal(np.array(rows), oracle)
    cycled.reset()
    fh.initialize(cycled)
    assert np.array_equal(_drive(cycled, inputs, outputs, values[:300], 0), oracle[:300])


_LEAK = """
import gc, sys
sys.path.insert(0, sys.argv[2])
import fmu_helpers as fh
from fmpy.fmi1 import FMICallException

for i in range(30):
    s = fh.open_slave(f"{sys.argv[1]}/pd2.fmu", f"f{i}")
    fh.initialize(s)
    for bad in (lambda: s.getReal([999]), lambda: s.setReal([s.vrs["tau[1]"]], [1.0]),
                lambda: s.deSerializeFMUstate(b"xx")):
        try:
            bad()
        except FMICallException:
            pass
    s.doStep(0.0, 0.0025)
    fh.free(s)
gc.collect()
print(sum(1 for o in gc.get_objects() if type(o).__name__ == "Pd2Fmu"))
"""


def test_instances_whose_calls_failed_are_freed_by_free_instance(fmu_dir):
    """The balancing references are exactly what pythonfmu takes away: nothing leaks."""
    proc = subprocess.run(  # noqa: S603 - fixed arguments
        [sys.executable, "-c", _LEAK, str(fmu_dir), TESTS],
        capture_output=True, text=True, timeout=600, check=False,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert proc.stdout.strip().splitlines()[-1] == "0"
