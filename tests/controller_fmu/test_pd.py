"""Classic PD (Table 6): hand-computed torques, gravity option, registry."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from controller_fmu.laws import LAWS, make_law
from controller_fmu.laws.pd import PdLaw, PdParams
from vargain.errors import ParameterError


def test_table6_defaults_and_torque():
    p = PdParams.default(2)
    assert p.kp == (190.0, 170.0) and p.kv == (10.0, 10.0) and not p.gravity_compensation
    law = PdLaw(dataclasses.replace(p, velocity_source="measured"))
    out = law.step([0.1, 0.2], [0.5, -1.0], [0.3, 0.1], [1.0, 0.0], 0.0025)
    # 190*0.2 + 10*(1-0.5) = 43 ; 170*(-0.1) + 10*(0+1) = -7
    np.testing.assert_allclose(out.tau, [43.0, -7.0])


def test_velocity_damping_is_the_regulator_form():
    """damping='velocity': -K_v dq (SINH paper's regulators), no K_v dq_d feed-forward."""
    p = dataclasses.replace(PdParams.default(2), velocity_source="measured", damping="velocity")
    out = PdLaw(p).step([0.1, 0.2], [0.5, -1.0], [0.3, 0.1], [1.0, 0.0], 0.0025)
    # 190*0.2 - 10*0.5 = 33 ; 170*(-0.1) + 10*1 = -7 (dq_d = 1 on joint 1 is ignored)
    np.testing.assert_allclose(out.tau, [33.0, -7.0])
    with pytest.raises(ParameterError, match="damping must be one of 'error', 'velocity'"):
        dataclasses.replace(p, damping="viscous")


def test_gravity_compensation_optional():
    p = PdParams(
        n=2, kp=(1.0, 1.0), kv=(0.0, 0.0), gravity_compensation=True, velocity_source="measured"
    )
    law = PdLaw(p, gravity=lambda q: np.array([5.0, -1.0]))
    out = law.step([0, 0], [0, 0], [1.0, 2.0], [0, 0], 0.0025)
    np.testing.assert_allclose(out.tau, [6.0, 1.0])


def test_registry_and_errors():
    assert set(LAWS) == {"sofpd", "pd", "pdv", "sinhv", "pid", "tanh"}
    with pytest.raises(ParameterError, match="law must be one of 'sofpd', 'pd', 'pdv'"):
        make_law("lqr", PdParams.default(2))
    with pytest.raises(ParameterError, match="needs PdParams"):
        make_law("pd", object())
    law = make_law("pd", PdParams.default(2))
    with pytest.raises(ParameterError, match=r"q must be finite; got q\[2\]=nan \(joint 2\)"):
        law.step([0.0, float("nan")], [0, 0], [0, 0], [0, 0], 0.0025)
    with pytest.raises(ParameterError, match=r"dqd must be finite; got dqd\[1\]=inf"):
        law.step([0, 0], [0, 0], [0, 0], [float("inf"), 0], 0.0025)
    with pytest.raises(ParameterError, match="h must be > 0; got h=0"):
        law.step([0, 0], [0, 0], [0, 0], [0, 0], 0.0)
    with pytest.raises(ParameterError, match="h must be finite"):
        law.step([0, 0], [0, 0], [0, 0], [0, 0], float("nan"))
    with pytest.raises(ParameterError, match=r"kp\[1\] must be >= 0"):
        PdParams(n=2, kp=(-1.0, 1.0), kv=(1.0, 1.0))
    with pytest.raises(ParameterError, match="documented defaults only"):
        PdParams.default(4)


def test_metadata_on_every_field():
    for params_cls, _ in LAWS.values():
        fields = dataclasses.fields(params_cls)
        assert fields[0].name == "n"
        for f in fields:
            assert "unit" in f.metadata and f.metadata["description"], (params_cls, f.name)
