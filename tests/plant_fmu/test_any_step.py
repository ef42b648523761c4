"""The plant and reference FMUs accept any communication step (other masters' defaults).

fmpy's ``simulate_fmu`` doubles the 2.5 ms DefaultExperiment step until at most
1000 output points remain (5 ms for 5 s, 20 ms for 20 s); ``simulate_ssp``
uses 1 % of the stop time; other masters pick their own.  The plant integrates
each step with ``substeps`` RK4 substeps of h / substeps, the references
evaluate their closed forms at t + h, so any step works: the FMUs must match
their cores stepped with the same (uneven) steps.
"""

from __future__ import annotations

import fmu_helpers as fh  # tests/ is on sys.path (tests/conftest.py)
import numpy as np
import pytest

pytestmark = pytest.mark.fmu

STEPS = [0.0007, 0.003, 0.02, 0.0025, 0.005, 0.0013] * 10


def test_plant_accepts_any_step_and_matches_its_core(fmu_dir, open_slave) -> None:
    from plant_fmu.plant import PlantCore, PlantParams

    n = 2
    s = open_slave(fmu_dir / "plant_cicese2.fmu", "plant_any")
    fh.initialize(s, {"friction": True, "q0[1]": 0.3})
    core = PlantCore(PlantParams(robot="cicese2", friction=True, q0=(0.3, 0.0), dq0=(0.0, 0.0)))
    core.reset()
    rng = np.random.default_rng(5)
    t = 0.0
    for h in STEPS:
        tau = rng.uniform(-20.0, 20.0, n)
        fh.set_reals(s, fh.names("tau", n), tau)
        s.doStep(t, h)
        core.step(tau, h)
        t += h
        got = fh.get_reals(s, fh.names("q", n) + fh.names("dq", n))
        assert np.array_equal(got, np.concatenate([core.q_measured, core.dq]))
    assert fh.messages(s, fh.WARNING) == []
    assert np.max(np.abs(core.q - 0.3 * np.array([1.0, 0.0]))) > 0.01  # it moved


def test_reference_accepts_any_step_and_matches_its_core(fmu_dir, open_slave) -> None:
    from reference_fmu.references import Table3Trajectory

    s = open_slave(fmu_dir / "reference_table3.fmu", "ref_any")
    fh.initialize(s)
    traj = Table3Trajectory()
    t = 0.0
    for h in STEPS:
        s.doStep(t, h)
        t += h
        qd, dqd, ddqd = traj.evaluate(t)
        got = fh.get_reals(s, fh.names("qd", 2) + fh.names("dqd", 2) + fh.names("ddqd", 2))
        np.testing.assert_allclose(got, np.concatenate([qd, dqd, ddqd]), rtol=0, atol=1e-12)
    assert fh.messages(s, fh.WARNING) == []
