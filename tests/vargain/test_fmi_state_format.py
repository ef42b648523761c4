"""The serialized FMU state envelope and the adapter's class rules, without building FMUs."""

from __future__ import annotations

import hashlib
import json
import math

import pytest

from vargain.fmi_adapter import (
    STATE_MAGIC,
    StateError,
    VargainSlave,
    ranges,
    state_from_bytes,
    state_to_bytes,
)

IDENTITY = ("Pd2Fmu", "0b7a-guid")
PAYLOAD = {"flat": {"k": 0.1 + 0.2, "s": "measured"}, "x": [5e-324, -0.0, 1e308], "nan": math.nan}


def _blob() -> bytes:
    return state_to_bytes(IDENTITY, PAYLOAD)


def test_a_state_reads_back_to_the_bit() -> None:
    back = state_from_bytes(_blob(), IDENTITY)
    assert back["flat"] == PAYLOAD["flat"] and math.isnan(back["nan"])
    assert [x.hex() for x in back["x"]] == [x.hex() for x in PAYLOAD["x"]]


def test_the_layout_is_magic_version_identity_length_json_and_sha256() -> None:
    blob = _blob()
    assert blob.startswith(STATE_MAGIC)
    assert hashlib.sha256(blob[:-32]).digest() == blob[-32:]
    assert json.loads(blob[12 : 12 + int.from_bytes(blob[10:12], "little")]) == list(IDENTITY)


@pytest.mark.parametrize(
    ("mangle", "reason"),
    [
        (lambda b: b"", "0 bytes are not a serialized vargain FMU state"),
        (lambda b: b"\x80\x04\x95pickle" + b[12:], "are not a serialized vargain FMU state"),
        (lambda b: b[:8] + b"\x02\x00" + b[10:], "state format version 2 is not supported"),
        (lambda b: b[:-1], "the header announces a state of"),
        (lambda b: b + b"\x00", "the header announces a state of"),
        (lambda b: b[:14], "are truncated"),
        (lambda b: b[:-40] + bytes([b[-40] ^ 1]) + b[-39:], "the checksum does not match"),
    ],
    ids=["empty", "pickle", "version", "truncated", "extended", "header only", "bit flip"],
)
def test_damaged_bytes_are_refused_with_the_reason(mangle, reason) -> None:
    with pytest.raises(StateError, match="fmi2DeSerializeFMUstate") as info:
        state_from_bytes(mangle(_blob()), IDENTITY)
    assert reason in str(info.value)


def test_a_state_of_another_fmu_or_build_is_refused() -> None:
    with pytest.raises(StateError) as info:
        state_from_bytes(_blob(), ("Pd2Fmu", "another-guid"))
    assert "are a state of FMU Pd2Fmu (GUID 0b7a-guid), not of this FMU Pd2Fmu" in str(info.value)


def test_a_checksummed_payload_that_is_not_a_record_is_refused() -> None:
    blob = state_to_bytes(IDENTITY, {"a": 1})
    body = b"[1,2]"
    ident = json.dumps(list(IDENTITY)).encode()
    head = blob[:12] + ident + len(body).to_bytes(8, "little")
    crafted = head + body + hashlib.sha256(head + body).digest()
    with pytest.raises(StateError, match="not a record"):
        state_from_bytes(crafted, IDENTITY)


def test_ranges_names_sets_of_value_references_shortly() -> None:
    assert ranges([3, 0, 1, 2, 7, 9, 10]) == "0..3, 7, 9..10"
    assert ranges([]) == "none"


def test_a_slave_may_not_override_an_fmi_entry_point() -> None:
    with pytest.raises(TypeError, match="overrides an FMI entry point"):

        class Bad(VargainSlave):  # noqa: F841 - refused at definition
            def get_real(self, vrs):
                return []


def test_on_a_class_two_components_share_a_bad_state_is_refused_when_set() -> None:
    """Where the failing instance of a class-level call cannot be known, the call does
    not fail (it cannot be balanced): the refusal comes with fmi2SetFMUstate."""
    from reference_fmu.slave import ReferenceSlave

    class Table3(ReferenceSlave):
        reference_kind = "table3"
        n_joints = 2

    first = Table3(instance_name="a", resources="/tmp", logger=1)  # two components'
    second = Table3(instance_name="b", resources="/tmp", logger=2)  # pythonfmu loggers
    assert Table3.__dict__.get("_vargain_shared") and first is not second
    rejected = Table3._fmu_state_from_bytes(b"garbage")
    with pytest.raises(StateError) as info:
        second._set_fmu_state(rejected)
    assert (
        "fmi2SetFMUstate: the state was refused when read: fmi2DeSerializeFMUstate: 7 bytes"
        in str(info.value)
    )
    assert "fmi2SetFMUstate: the state was refused" in second.log_queue[-1].msg


def test_serializing_an_object_that_is_not_a_vargain_state_is_refused() -> None:
    from reference_fmu.slave import ReferenceSlave

    class Setpoint2(ReferenceSlave):
        reference_kind = "setpoint"
        n_joints = 2

    s = Setpoint2(instance_name="a", resources="/tmp")
    with pytest.raises(StateError, match="the state is not a vargain FMU state \\(a dict\\)"):
        Setpoint2._fmu_state_to_bytes({"time": 0.0})
    assert "fmi2SerializeFMUstate: the state is not a vargain FMU state" in s.log_queue[-1].msg


def test_reading_a_state_needs_no_live_instance_of_the_class() -> None:
    """fmi2DeSerializeFMUstate runs on the class: it reads with the class's identity,
    so it works (and refuses bad bytes without an exception into pythonfmu, which a
    host would get as fmi2Fatal) even when the instance that recorded it is gone."""
    import gc

    from reference_fmu.slave import ReferenceSlave
    from vargain.fmi_adapter import RejectedState

    class Setpoint2(ReferenceSlave):
        reference_kind = "setpoint"
        n_joints = 2

    s = Setpoint2(instance_name="a", resources="/tmp", logger=1)
    blob = Setpoint2._fmu_state_to_bytes(s._get_fmu_state())
    del s
    gc.collect()
    assert Setpoint2.__dict__["_vargain_owner"]() is None
    state = Setpoint2._fmu_state_from_bytes(blob)
    assert state.identity == ("Setpoint2", "") and "flat" in state.payload
    rejected = Setpoint2._fmu_state_from_bytes(b"garbage")
    assert isinstance(rejected, RejectedState) and "7 bytes" in rejected.reason


def test_a_class_that_never_had_an_instance_reads_its_fmus_states() -> None:
    """pythonfmu may call the class-level read on another extraction's copy of the class
    (one that never had an instance): it reads a state of the same model identifier
    (the instance checks the GUID when it is set) and refuses one of another FMU."""
    from reference_fmu.slave import ReferenceSlave

    class Setpoint2(ReferenceSlave):
        reference_kind = "setpoint"
        n_joints = 2

    class Fresh(ReferenceSlave):  # a copy with the same model identifier, never instantiated
        reference_kind = "setpoint"
        n_joints = 2

    Fresh.__name__ = "Setpoint2"
    s = Setpoint2(instance_name="a", resources="/tmp", logger=1)
    blob = Setpoint2._fmu_state_to_bytes(s._get_fmu_state())
    state = Fresh._fmu_state_from_bytes(blob)
    assert state.identity == s._identity
    s._set_fmu_state(state)  # the instance takes it: same identity

    class Other(ReferenceSlave):
        reference_kind = "setpoint"
        n_joints = 2

    with pytest.raises(StateError, match="are a state of FMU Setpoint2, not of this FMU Other"):
        Other._fmu_state_from_bytes.__wrapped__(Other, blob)
