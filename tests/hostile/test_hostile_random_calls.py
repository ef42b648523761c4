"""Issue 23: random FMI call sequences and values, each sequence in a fresh process.

hypothesis draws a script of up to ``MAX_CALLS`` calls on up to three instances of one
FMU -- any call in any order, value references valid or not, values from a pool of
edge cases (NaN, inf, 1e308, subnormals, -0.0, huge integers, non-UTF-8 and ``%n``
strings), step sizes legal and not, states taken, restored, serialized, corrupted and
deserialized -- and runs it in the C host (or through fmpy).  Invariants:

* the process never dies by a signal and never hangs (``TIMEOUT`` s);
* every call returns a valid fmi2Status;
* fmi2Error and fmi2Fatal always come with a logged message that names the call;
* afterwards every instance can be freed, and a fresh instance of the same FMU in the
  same process gives the reference results.

The only rule the scripts keep is the host's own: no call on a freed instance, no state
of a freed instance.  Example counts: the ``hostile-ci`` profile (derandomized, a few
examples, no shrinking); ``HYPOTHESIS_PROFILE=hostile-deep`` for many more.
"""

from __future__ import annotations

import math

import hostile_calls as hc
import pytest
from hypothesis import Phase, given, settings
from hypothesis import strategies as st

pytestmark = [pytest.mark.hostile, pytest.mark.fmu]

MAX_CALLS = 30
TIMEOUT = 30.0
TARGETS = [("pd2", "c"), ("plant_cicese2", "c"), ("reference_table3", "c"), ("sofpd2", "fmpy")]

REALS = st.one_of(
    st.sampled_from(
        [0.0, -0.0, 0.1, 1.0, -1.0, 1e308, -1e308, 5e-324, math.inf, -math.inf, math.nan]
    ),
    st.floats(allow_nan=True, allow_infinity=True),
)
INTEGERS = st.sampled_from([0, 1, -1, 4, 2**31 - 1, -(2**31), 100_000])
BOOLEANS = st.sampled_from([0, 1, 2, -1])
STRINGS = st.sampled_from(
    [b"", b"measured", b"backward_difference", b"\xff\xfe", b"%s%s%n", b"x" * 3000, b"nan"]
)
STEPS = st.sampled_from(
    [0.0025, 0.0025, 0.005, 0.00125, 0.001, 0.0, -0.0025, math.nan, math.inf, 1e-12, 0.1, 1e300]
)
NAMES = st.sampled_from(["r", "%s%s%n", "", "x" * 500, "inst ance"])


def _vrs(fmu: hc.Fmu) -> st.SearchStrategy[int]:
    valid = sorted({fmu.vr(n) for n in fmu.variables})
    return st.one_of(st.sampled_from(valid), st.sampled_from([999_999, 2**32 - 1, len(valid)]))


@st.composite
def scripts(draw: st.DrawFn, fmu: hc.Fmu) -> hc.Script:
    """A random script on ``fmu`` (library slot 0, instance slots 0-2, states 0-3)."""
    s = hc.Script().load(0, fmu)
    live: set[int] = set()
    states: dict[int, int] = {}  # state slot -> the instance it came from
    vrs = _vrs(fmu)
    s.inst(0, 0, "first")
    live.add(0)
    for _ in range(draw(st.integers(1, MAX_CALLS))):
        if not live or draw(st.integers(0, 12)) == 0:
            free_slots = [i for i in range(3) if i not in live]
            if free_slots:
                i = draw(st.sampled_from(free_slots))
                s.inst(i, 0, draw(NAMES), logging=draw(st.booleans()))
                live.add(i)  # if NULL comes back, the host skips the commands of that slot
            continue
        i = draw(st.sampled_from(sorted(live)))
        op = draw(
            st.sampled_from(
                ["setup", "enter", "exit", "term", "reset", "set", "get", "step", "step",
                 "getstate", "setstate", "ser", "deser", "free", "init"]
            )
        )  # fmt: skip
        if op in ("setup",):
            s.setup(i, draw(st.sampled_from([0.0, -1.0, 1e300, math.nan])))
        elif op in ("enter", "exit", "term", "reset"):
            s.call(op, i)
        elif op == "init":
            s.init(i)
        elif op == "set":
            kind = draw(st.sampled_from("ribs"))
            pairs = draw(st.lists(st.tuples(vrs, REALS), min_size=1, max_size=3))
            args = []
            for vr, x in pairs:
                if kind == "r":
                    args += [vr, repr(x)]
                elif kind == "i":
                    args += [vr, draw(INTEGERS)]
                elif kind == "b":
                    args += [vr, draw(BOOLEANS)]
                else:
                    args += [vr, hc.hexstr(draw(STRINGS))]
            s.call("set" + kind, i, *args)
        elif op == "get":
            s.call("get" + draw(st.sampled_from("ribs")), i, *draw(st.lists(vrs, max_size=3)))
        elif op == "step":
            s.step(i, draw(st.sampled_from([0.0, 0.0025, -1.0])), draw(STEPS))
        elif op == "getstate":
            slot = draw(st.integers(0, 3))
            s.call("getstate", i, slot)
            states[slot] = i
        elif op == "setstate" and states:
            s.call("setstate", i, draw(st.sampled_from(sorted(states))))
        elif op == "ser" and states:
            s.call("ser", i, draw(st.sampled_from(sorted(states))), 0)
            for _ in range(draw(st.integers(0, 2))):
                s.call(draw(st.sampled_from(["half", "flip"])), 0, draw(st.integers(0, 999)))
        elif op == "deser":
            if draw(st.booleans()):
                s.buf(0, draw(st.binary(max_size=64)))
            slot = draw(st.integers(0, 3))
            s.call("deser", i, 0, slot)
            states[slot] = i
        elif op == "free":
            s.free(i)
            live.discard(i)
            for slot in [k for k, owner in states.items() if owner == i]:
                del states[slot]
    for i in sorted(live):
        s.free(i)
    return hc.fresh_cycles(s, 0, 1)


def check_invariants(run: hc.Run, reference: list[list[float]]) -> None:
    assert not run.timed_out, f"hung\n{run.describe()}"
    assert run.died_by_signal is None, run.describe()
    assert run.returncode == 0 and run.stdout.endswith("end\n"), run.describe()
    for call in run.calls:
        if call.status is not None:
            assert call.status in hc.STATUSES, f"{call.cmd} returned {call.status}"
        if call.status is not None and call.status >= hc.ERROR:
            assert hc.error_messages(call), (
                f"{call.cmd} {call.args}: {call.status} without a message"
            )
            assert hc.names_the_call(call), (
                f"{call.cmd} {call.args}: the message does not name the call: {call.log_text!r}"
            )
    hc.assert_fresh_cycles_match(run, reference)


@pytest.mark.parametrize(("target", "driver"), TARGETS, ids=[f"{t}-{d}" for t, d in TARGETS])
@pytest.mark.slow
def test_random_call_sequences_never_break_the_host(
    fmus, script_host, reference_cycle, target: str, driver: str
) -> None:
    fmu = fmus.get(target)
    reference = reference_cycle(fmu)
    profile = settings.get_profile(hc.HYPOTHESIS_PROFILE)
    phases = (
        [Phase.explicit, Phase.reuse, Phase.generate]
        if hc.HYPOTHESIS_PROFILE == "hostile-ci"
        else list(Phase)
    )

    @settings(profile, phases=phases)
    @given(script=scripts(fmu))
    def run_one(script: hc.Script) -> None:
        run = hc.run_script(script, host=script_host, driver=driver, timeout=TIMEOUT)
        check_invariants(run, reference)

    run_one()
