"""Issue 23, misuse rows: every misuse is refused at its call with fmi2Error and a message,
and the process stays sound for later instantiate/step/free cycles.

Rows: get/set of an unknown value reference or of the wrong type, setReal on an output,
setString with non-UTF-8 bytes, fmi2DeSerializeFMUstate of garbage or truncated bytes,
fmi2SetFMUstate of another FMU's state (pointer and bytes); fmi2Instantiate with a resource
URI that does not exist or NULL names; setReal on a fixed parameter after initialization.
Each case runs in a fresh C-host (or fmpy) process.
"""

from __future__ import annotations

from collections.abc import Callable

import hostile_calls as hc
import pytest

pytestmark = [pytest.mark.hostile, pytest.mark.fmu]

#: (FMU, driver) pairs the misuse rows run on: a controller and the plant in the C host,
#: the SOF-PD through fmpy.
TARGETS = [("pd2", "c"), ("plant_cicese2", "c"), ("sofpd2", "fmpy")]
#: An FMU of another kind, for the foreign-state rows.
PARTNER = {
    "pd2": ("plant_cicese2", "reference_setpoint2"),
    "plant_cicese2": ("pd2",),
    "sofpd2": ("reference_setpoint2",),
}


def _first(fmu: hc.Fmu, causality: str, type_: str) -> str | None:
    found = fmu.names(causality, type_)
    return found[0] if found else None


def _unknown_get(s: hc.Script, fmu: hc.Fmu) -> tuple[str, tuple[str, ...]]:
    s.get(0, [999_999])
    return "getr", ("999999",)


def _unknown_set(s: hc.Script, fmu: hc.Fmu) -> tuple[str, tuple[str, ...]]:
    s.call("setr", 0, 999_999, 1.0)
    return "setr", ("999999",)


def _wrong_type_get(s: hc.Script, fmu: hc.Fmu) -> tuple[str, tuple[str, ...]]:
    name = _first(fmu, "parameter", "Boolean") or _first(fmu, "parameter", "String")
    if name is None:
        pytest.skip(f"{fmu.name} has no non-Real parameter")
    s.get(0, [name], "Real")
    return "getr", (name, str(fmu.vr(name)))


def _wrong_type_set(s: hc.Script, fmu: hc.Fmu) -> tuple[str, tuple[str, ...]]:
    name = fmu.names("output", "Real")[0]
    s.call("seti", 0, fmu.vr(name), 3)
    return "seti", (name, str(fmu.vr(name)))


def _set_output(s: hc.Script, fmu: hc.Fmu) -> tuple[str, tuple[str, ...]]:
    name = fmu.names("output", "Real")[0]
    s.set(0, {name: 1.0})
    return "setr", (name, str(fmu.vr(name)))


def _non_utf8_string(s: hc.Script, fmu: hc.Fmu) -> tuple[str, tuple[str, ...]]:
    name = _first(fmu, "parameter", "String")
    if name is None:
        pytest.skip(f"{fmu.name} has no String variable")
    s.call("sets", 0, fmu.vr(name), hc.hexstr(b"\xff\xfe\xc3(%s%n"))
    # refused by fmi2SetString, or as a bad parameter by fmi2ExitInitializationMode
    return "sets|exit", (name, str(fmu.vr(name)))


def _garbage_state(s: hc.Script, fmu: hc.Fmu) -> tuple[str, tuple[str, ...]]:
    s.buf(1, b"\x00\xff\x13garbage\x80 not a state").call("deser", 0, 1, 2).call("setstate", 0, 2)
    return "deser|setstate", ()


def _truncated_state(s: hc.Script, fmu: hc.Fmu) -> tuple[str, tuple[str, ...]]:
    s.call("getstate", 0, 1).call("ser", 0, 1, 1).call("half", 1)
    s.call("deser", 0, 1, 2).call("setstate", 0, 2)
    return "deser|setstate", ()


def _bit_flipped_state(s: hc.Script, fmu: hc.Fmu) -> tuple[str, tuple[str, ...]]:
    s.call("getstate", 0, 1).call("ser", 0, 1, 1)
    for offset in (5, 17, 40, 77):
        s.call("flip", 1, offset)
    s.call("deser", 0, 1, 2).call("setstate", 0, 2)
    return "deser|setstate", ()


def _foreign_state_pointer(s: hc.Script, fmu: hc.Fmu) -> tuple[str, tuple[str, ...]]:
    s.inst(1, 1, "partner").init(1).call("getstate", 1, 3)
    s.call("setstate", 0, 3)
    return "setstate", ()


def _foreign_state_bytes(s: hc.Script, fmu: hc.Fmu) -> tuple[str, tuple[str, ...]]:
    s.inst(1, 1, "partner").init(1).call("getstate", 1, 3).call("ser", 1, 3, 4)
    s.call("deser", 0, 4, 5).call("setstate", 0, 5)
    return "deser|setstate", ()


def _fixed_parameter_after_init(s: hc.Script, fmu: hc.Fmu) -> tuple[str, tuple[str, ...]]:
    name = _first(fmu, "parameter", "Real")
    s.set(0, {name: 1.5})
    return "setr", (name, str(fmu.vr(name)))


MISUSES: dict[str, Callable[[hc.Script, hc.Fmu], tuple[str, tuple[str, ...]]]] = {
    "get_unknown_vr": _unknown_get,
    "set_unknown_vr": _unknown_set,
    "get_real_of_a_non_real": _wrong_type_get,
    "set_integer_of_a_real": _wrong_type_set,
    "set_real_on_an_output": _set_output,
    "set_string_non_utf8": _non_utf8_string,
    "deserialize_garbage": _garbage_state,
    "deserialize_truncated": _truncated_state,
    "deserialize_bit_flipped": _bit_flipped_state,
    "set_state_of_another_fmu": _foreign_state_pointer,
    "set_state_bytes_of_another_fmu": _foreign_state_bytes,
    "set_fixed_parameter_after_init": _fixed_parameter_after_init,
}
#: Misuses that take a state from an instance of another FMU (library slot 1).
NEEDS_PARTNER = {"set_state_of_another_fmu", "set_state_bytes_of_another_fmu"}
#: Misuses made in initialization mode (between enter and exit); the others in step mode.
IN_INITIALIZATION = {"set_string_non_utf8"}


@pytest.mark.parametrize(("target", "driver"), TARGETS, ids=[f"{t}-{d}" for t, d in TARGETS])
@pytest.mark.parametrize("misuse", list(MISUSES))
def test_misuse_is_an_error_at_its_call_and_the_process_stays_sound(
    fmus, script_host, reference_cycle, target: str, driver: str, misuse: str
) -> None:
    fmu = fmus.get(target)
    s = hc.Script().load(0, fmu)
    if misuse in NEEDS_PARTNER:
        s.load(1, fmus.first(*PARTNER[target]))
    s.inst(0, 0, "victim").setup(0).call("enter", 0)
    if misuse in IN_INITIALIZATION:
        cmds, words = MISUSES[misuse](s, fmu)
        s.call("exit", 0)
    else:
        s.call("exit", 0).set(0, hc.typical_inputs(fmu))
        cmds, words = MISUSES[misuse](s, fmu)
    for slot in sorted(s.of):
        s.free(slot)  # after an error fmi2FreeInstance must be safe (no terminate: may be dead)
    hc.fresh_cycles(s, 0, 3)
    run = hc.run_script(s, host=script_host, driver=driver)
    assert run.died_by_signal is None and not run.timed_out, run.describe()
    victims = [c for c in run.calls if c.slot == 0 and c.cmd in cmds.split("|")]
    assert victims, run.describe()
    refused = [c for c in victims if c.status not in (hc.OK, hc.WARNING)]
    assert refused, f"{misuse}: every call returned OK: {[c.status for c in victims]}"
    call = refused[0]
    hc.assert_refused(run, call)
    if words:
        assert any(w in call.log_text for w in words), (
            f"the message names none of {words}: {call.log_text!r}"
        )
    assert hc.names_the_call(call), f"the message does not name {call.cmd}: {call.log_text!r}"
    hc.assert_fresh_cycles_match(run, reference_cycle(fmu))


BAD_INSTANTIATE = {
    "resource_uri_does_not_exist": {"uri": "file:///nonexistent/vargain/resources"},
    "resource_uri_not_a_file_uri": {"uri": "http://example.invalid/resources"},
    "resource_uri_garbage": {"uri": "\x01%s%n::"},
    "resource_uri_null": {"uri": None},
    "instance_name_null": {"name": None},
    "guid_null": {"guid": None},
}


@pytest.mark.parametrize("case", list(BAD_INSTANTIATE))
def test_bad_instantiate_arguments_give_null_and_a_message(
    fmus, script_host, reference_cycle, case: str
) -> None:
    fmu = fmus.get("pd2")
    args = {"name": "badinst", "guid": True, "uri": True, **BAD_INSTANTIATE[case]}
    s = hc.Script().load(0, fmu).inst(0, 0, args["name"], guid=args["guid"], uri=args["uri"])
    hc.fresh_cycles(s, 0, 2)
    run = hc.run_script(s, host=script_host)
    assert run.died_by_signal is None and not run.timed_out, run.describe()
    call = run.one("inst", 0)
    assert call.ptr is False, f"fmi2Instantiate returned an instance for {case}\n{run.describe()}"
    assert hc.error_messages(call), f"NULL without a message for {case}\n{run.describe()}"
    hc.assert_fresh_cycles_match(run, reference_cycle(fmu))
