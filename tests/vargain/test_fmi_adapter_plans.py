"""The adapter's cached getReal/setReal plans on a built FMU (vargain.fmi_adapter).

Oracle: the same variables read or written one at a time (a plan of one element
has no grouping to get wrong), and the control law computed directly.
"""

from __future__ import annotations

import fmu_helpers as fh
import numpy as np
import pytest

from controller_fmu.laws import LAWS, make_law

pytestmark = pytest.mark.fmu
H = 0.0025
N = 2
INS = [f"{s}[{i + 1}]" for s in ("q", "dq", "qd", "dqd") for i in range(N)]
OUTS = fh.names("tau", N) + fh.names("kp", N) + fh.names("kv", N)


def _open(open_slave, fmu_dir):
    s = open_slave(fmu_dir / "sofpd2.fmu", "plans")
    fh.initialize(s)
    return s


def test_any_request_order_reads_the_values_of_single_reads(open_slave, fmu_dir):
    s = _open(open_slave, fmu_dir)
    rng = np.random.default_rng(3)
    fh.set_reals(s, INS, rng.uniform(-0.5, 0.5, len(INS)))
    singles = {name: float(fh.get_reals(s, [name])[0]) for name in OUTS + INS + ["k_pl"]}
    for _ in range(20):
        # vector elements in scrambled order, mixed with inputs and a scalar parameter
        names = list(rng.permutation(OUTS + INS + ["k_pl"]))[: rng.integers(1, 15)]
        assert fh.get_reals(s, names).tolist() == [singles[n] for n in names]


def test_partial_and_scrambled_writes_match_the_law(open_slave, fmu_dir):
    s = _open(open_slave, fmu_dir)
    params = LAWS["sofpd"][0].default(N)
    law = make_law("sofpd", params)
    law.reset()
    rng = np.random.default_rng(4)
    values = dict.fromkeys(INS, 0.0)
    for k in range(30):
        # each sample writes a random subset of the inputs, in a random order
        names = list(rng.permutation(INS))[: rng.integers(1, len(INS) + 1)]
        new = rng.uniform(-0.3, 0.3, len(names))
        fh.set_reals(s, names, new)
        values.update(zip(names, new.tolist(), strict=True))
        got = fh.get_reals(s, OUTS)
        vec = {
            sig: np.array([values[f"{sig}[{i + 1}]"] for i in range(N)])
            for sig in "q dq qd dqd".split()
        }
        out = law.step(vec["q"], vec["dq"], vec["qd"], vec["dqd"], H)
        assert np.array_equal(got, np.concatenate([out.tau, out.kp, out.kv])), k
        s.doStep(k * H, H)
