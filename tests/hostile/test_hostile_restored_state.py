"""Issue 23: fmi2SetFMUstate of a state taken from an instance with other parameters.

The restored instance continues exactly as the source instance does (the oracle: step the
source on), or the restore is refused with fmi2Error and a message.  Through the state
pointer and through serialized bytes.
"""

from __future__ import annotations

import hostile_calls as hc
import numpy as np
import pytest

pytestmark = [pytest.mark.hostile, pytest.mark.fmu]

H = 0.0025
BEFORE, AFTER = 40, 100
CASES = {
    "plant_cicese2": ({"payload": 2.0}, {"tau[1]": 20.0, "tau[2]": 8.0}),
    "pd2": ({"Kp[1]": 380.0, "Kv[2]": 3.0}, {"qd[1]": 0.5, "q[2]": 0.1, "qd[2]": 0.3}),
}


@pytest.mark.parametrize("via", ["pointer", "bytes"])
@pytest.mark.parametrize("target", list(CASES))
def test_a_restored_state_continues_as_its_source(fmus, script_host, target: str, via: str) -> None:
    fmu = fmus.get(target)
    params, inputs = CASES[target]
    outs = fmu.names("output", "Real")
    s = hc.Script().load(0, fmu)
    s.inst(0, 0, "source").init(0, params).set(0, inputs).run(0, BEFORE, H, outs)
    s.call("getstate", 0, 1)
    s.inst(1, 0, "other").init(1)  # the default parameters
    if via == "bytes":
        s.call("ser", 0, 1, 1).call("deser", 1, 1, 2).call("setstate", 1, 2)
    else:
        s.call("setstate", 1, 1)
    for i in (0, 1):
        s.set(i, inputs).run(i, AFTER, H, outs, t0=BEFORE * H)
    s.free(0).free(1)
    run = hc.run_script(s, host=script_host)
    hc.assert_sound(run)
    restore = run.one("setstate", 1)
    if restore.status == hc.ERROR:
        hc.assert_refused(run, restore)  # refused, with a message: allowed by the goal
        return
    assert restore.status == hc.OK, run.describe()
    oracle, restored = run.find("run", 0)[1], run.one("run", 1)
    assert oracle.at == AFTER and restored.at == AFTER, run.describe()
    a, b = np.array(oracle.rows), np.array(restored.rows)
    worst = float(np.max(np.abs(a - b)))
    np.testing.assert_allclose(
        b, a, rtol=1e-12, atol=1e-12, err_msg=f"the restored instance differs by up to {worst:g}"
    )
