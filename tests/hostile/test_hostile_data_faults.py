"""Issue 23, data rows: what the host sends as data is data, non-finite results are errors,
loops are bounded.

* log messages reach the host's ``vfprintf`` logger as data: a serialized state, garbage
  bytes or an instance name holding ``%s%s%n`` is printed literally, the process lives;
* the plant driven to blow-up and finite 1e308 controller inputs: ``fmi2Error`` at the step
  that produced the non-finite value (never fmi2OK with NaN/inf);
* a step of 1e300 s, ``sample_period`` = 1e-9 s, ``substeps`` = 1e5: refused with the
  numbers in the message, no hang.
"""

from __future__ import annotations

import json
import math

import hostile_calls as hc
import pytest

pytestmark = [pytest.mark.hostile, pytest.mark.fmu]

#: The injected text; ``SENTINEL`` marks where it started, so a formatted copy is seen.
INJECTION = "SENTINEL%s%s%n%s%s%nEND"
#: Seconds after which a refused-loop case counts as hung (each finishes in ~1 s when refused).
HANG_TIMEOUT = 20.0
H = 0.0025


def _state_bytes(fmu: hc.Fmu, host) -> bytes:
    s = hc.Script().load(0, fmu).inst(0, 0, "src").init(0).set(0, hc.typical_inputs(fmu))
    s.step(0, 0.0, H).call("getstate", 0, 1).call("ser", 0, 1, 1)
    run = hc.run_script(s, host=host)
    ser = run.one("ser", 0)
    assert ser.status == hc.OK, run.describe()
    return bytes.fromhex(ser.values["bytes"])


def _crafted(state: bytes) -> bytes:
    """The state with INJECTION in every top-level value and key (JSON), or spliced in."""
    try:
        data = json.loads(state)
    except (UnicodeDecodeError, ValueError):
        mid = len(state) // 2
        return state[:mid] + INJECTION.encode() + state[mid:]
    crafted = {k: (v if isinstance(v, dict) else INJECTION) for k, v in data.items()}
    crafted[INJECTION] = INJECTION
    return json.dumps(crafted).encode()


def _assert_literal(run: hc.Run) -> None:
    """Every message that carries the injected text carries it literally."""
    for call in run.calls:
        for _, text in call.logs:
            if "SENTINEL" in text:
                assert INJECTION in text, f"the message was used as a format: {text!r}"


INJECTION_TARGETS = [
    ("pd2", "c"),
    ("plant_cicese2", "c"),
    ("reference_setpoint2", "c"),
    ("pd2", "fmpy"),
]


@pytest.mark.parametrize(
    ("target", "driver"), INJECTION_TARGETS, ids=[f"{t}-{d}" for t, d in INJECTION_TARGETS]
)
@pytest.mark.parametrize("payload", ["crafted_state", "garbage_with_percent"])
def test_format_directives_in_state_bytes_are_printed_literally(
    fmus, script_host, target: str, payload: str, driver: str
) -> None:
    fmu = fmus.get(target)
    data = (
        _crafted(_state_bytes(fmu, script_host))
        if payload == "crafted_state"
        else b"%s%s%s%s%n%n%s\xff" + INJECTION.encode()
    )
    s = hc.Script().load(0, fmu).inst(0, 0, "victim").init(0)
    s.buf(1, data).call("deser", 0, 1, 2).call("setstate", 0, 2).free(0)
    hc.fresh_cycles(s, 0, 1)
    run = hc.run_script(s, host=script_host, driver=driver)
    hc.assert_sound(run)
    _assert_literal(run)
    calls = [run.one("deser", 0)] + run.find("setstate", 0)
    refused = [c for c in calls if c.status not in (hc.OK, hc.WARNING)]
    assert refused, f"the crafted state was accepted: {[c.status for c in calls]}"
    hc.assert_refused(run, refused[0])


@pytest.mark.parametrize("driver", ["c", "fmpy"])
def test_format_directives_in_the_instance_name_are_printed_literally(
    fmus, script_host, driver: str
) -> None:
    fmu = fmus.get("sofpd2")
    s = hc.Script().load(0, fmu).inst(0, 0, INJECTION).init(0, {"k_pl": 1200.0}).free(0)
    hc.fresh_cycles(s, 0, 1)
    run = hc.run_script(s, host=script_host, driver=driver)
    hc.assert_sound(run)
    _assert_literal(run)
    hc.assert_refused(run, run.one("exit", 0), "k_pl")


def _assert_error_at_a_step_with_finite_rows_before(run: hc.Run) -> None:
    hc.assert_sound(run)
    call = run.one("run", 0)
    for row in call.rows:
        assert all(math.isfinite(v) for v in row), (
            f"fmi2OK with a non-finite output at step {call.rows.index(row)}: {row}"
        )
    assert call.at is not None and call.at < 400, (
        f"all 400 steps returned OK (last row {call.rows[-1] if call.rows else None})"
    )
    hc.assert_refused(run, call)


PLANT_BLOWUPS = {
    "tau_1e8_unsaturated": ({"saturation": False}, {"tau[1]": 1e8, "tau[2]": -1e8}),
    "dq0_1e4": ({"dq0[1]": 1e4}, {}),
}


@pytest.mark.parametrize("case", list(PLANT_BLOWUPS))
def test_plant_blow_up_is_an_error_at_the_step(fmus, script_host, case: str) -> None:
    fmu = fmus.get("plant_cicese2")
    params, inputs = PLANT_BLOWUPS[case]
    s = hc.Script().load(0, fmu).inst(0, 0, "plant").init(0, params).set(0, inputs)
    s.run(0, 400, H, fmu.names("output", "Real")).free(0)
    _assert_error_at_a_step_with_finite_rows_before(hc.run_script(s, host=script_host))


CONTROLLER_OVERFLOWS = {
    "sofpd2": ({}, {"q[1]": 1e308, "qd[1]": -1e308, "q[2]": -1e308, "qd[2]": 1e308}),
    "pdv3": ({"b[1]": 800.0}, {"q[1]": 1e308, "qd[1]": -1e308}),
}


@pytest.mark.parametrize("target", list(CONTROLLER_OVERFLOWS))
def test_finite_1e308_inputs_overflowing_the_law_are_an_error(
    fmus, script_host, target: str
) -> None:
    fmu = fmus.get(target)
    params, inputs = CONTROLLER_OVERFLOWS[target]
    s = hc.Script().load(0, fmu).inst(0, 0, "ctl").init(0, params).set(0, inputs)
    s.run(0, 400, H, fmu.names("output", "Real")).free(0)
    _assert_error_at_a_step_with_finite_rows_before(hc.run_script(s, host=script_host))


LOOPS = {
    # FMU, parameters, step size, what the message must quote
    "step_1e300": ("sofpd2", {}, 1e300, ("1e+300", "1e300")),
    "sample_period_1e-9": ("pd2", {"sample_period": 1e-9}, H, ("1e-09", "1e-9")),
    "substeps_1e5": ("plant_cicese2", {"substeps": 100_000}, H, ("100000", "1e+05", "1e5")),
}


@pytest.mark.parametrize("case", list(LOOPS))
def test_unbounded_internal_loops_are_refused_with_the_numbers(
    fmus, script_host, case: str
) -> None:
    name, params, h, quoted = LOOPS[case]
    fmu = fmus.get(name)
    s = hc.Script().load(0, fmu).inst(0, 0, "loop").init(0, params)
    s.set(0, hc.typical_inputs(fmu)).run(0, 4, h, fmu.names("output", "Real")[:1]).free(0)
    hc.fresh_cycles(s, 0, 1)
    run = hc.run_script(s, host=script_host, timeout=HANG_TIMEOUT)
    hc.assert_sound(run)
    refused = [c for c in (run.one("exit", 0), run.one("run", 0)) if c.status != hc.OK]
    assert refused, f"{case}: initialization and every step returned OK"
    hc.assert_refused(run, refused[0])
    text = refused[0].log_text
    assert any(q in text for q in quoted), f"{case}: the message does not quote {quoted}: {text!r}"
