"""The FMU adapters on the compiled cores against the Python path, in process.

The controller and reference slaves are driven through the same sequence of
FMI calls with ``VARGAIN_NATIVE=0`` and with the compiled cores: steps of T,
T / 2, T / 4 (sample-and-hold), 2 T and 3 T (internal samples), inputs set
again at the same instant after a read (re-evaluation from the committed
snapshot), and FMU states taken, serialised and restored.  Every output read
of the SOF-PD controller must be identical to the bit (the core repeats the
scalar arithmetic); the references' (Table 3, circle: libm in the core, numpy
in the Python) must agree within 1e-12 rad, 1e-12 rad/s and 1e-11 rad/s^2.
"""

from __future__ import annotations

import numpy as np
import pytest

from controller_fmu.slave import ControllerSlave
from reference_fmu.slave import ReferenceSlave

T = 0.0025


@pytest.fixture(autouse=True)
def _cores(native_cores):
    return native_cores


class Sofpd2(ControllerSlave):
    law_name = "sofpd"
    n_joints = 2


class Table3(ReferenceSlave):
    reference_kind = "table3"
    n_joints = 2


class Circle(ReferenceSlave):
    reference_kind = "circle"
    n_joints = 3


#: Largest |compiled - Python| of the references' qd, dqd, ddqd.
REFERENCE_TOL = (1e-12, 1e-12, 1e-11)


def _start(cls, monkeypatch, native: bool, params: dict[str, float]):
    with monkeypatch.context() as m:
        if not native:
            m.setenv("VARGAIN_NATIVE", "0")
        s = cls(instance_name="x", resources="/tmp", visible=False)
        vr = {v.name: k for k, v in s.vars.items()}
        s.setup_experiment(0.0, None, None)
        s.enter_initialization_mode()
        for name, value in params.items():
            s.set_real([vr[name]], [value])
        s.exit_initialization_mode()
    return s, vr


def same(a: list[float], b: list[float]) -> bool:
    """Equal to the bit (signed zeros and NaN payloads included)."""
    return np.array(a).tobytes() == np.array(b).tobytes()


def _round_trip(s):
    return s._fmu_state_from_bytes(s._fmu_state_to_bytes(s._get_fmu_state()))


@pytest.mark.parametrize(
    "params", [{}, {"k_pu": 3500.0, "scale_kp": 0.0005714285714285715}], ids=["table4", "table7"]
)
def test_controller_slave_bit_identical(monkeypatch, params):
    py, vr = _start(Sofpd2, monkeypatch, False, params)
    nat, _ = _start(Sofpd2, monkeypatch, True, params)
    assert not py._law.native and nat._law.native
    ins = [vr[f"{n}[{i}]"] for n in ("q", "dq", "qd", "dqd") for i in (1, 2)]
    outs = [vr[f"{n}[{i}]"] for n in ("tau", "kp", "kv") for i in (1, 2)]
    assert nat._law._core._bound  # the core reads the slave's input stores in place
    assert nat._contiguous_span(ins) is not None and nat._contiguous_span(ins[::-1]) is None
    rng = np.random.default_rng(5)
    t, saved = 0.0, None
    plan = [T] * 40 + [T / 2] * 8 + [T / 4] * 8 + [2 * T, 3 * T] + [T] * 20
    for k in range(1500):
        h = plan[k % len(plan)]
        x = (rng.normal(size=8) * 10.0 ** rng.uniform(-4, 0)).tolist()
        order = ins if k % 5 else ins[::-1]  # reversed: the element-wise setReal plan
        values = x if k % 5 else x[::-1]
        for s in (py, nat):
            s.set_real(order, values)
        assert same(py.get_real(outs), nat.get_real(outs)), k
        if k % 3 == 0:  # the host changes an input again at the same instant
            x[0] += 1e-3
            for s in (py, nat):
                s.set_real(ins[:1], x[:1])
            assert same(py.get_real(outs), nat.get_real(outs)), k
        if k % 250 == 10:
            saved = (_round_trip(py), _round_trip(nat), t)
        if k % 250 == 60 and saved is not None:  # back to the saved instant
            py._set_fmu_state(saved[0])
            nat._set_fmu_state(saved[1])
            t = saved[2]
            assert same(py.get_real(outs), nat.get_real(outs)), k
        for s in (py, nat):
            assert s.do_step(t, h)
        t += h
        assert same(py.get_real(outs), nat.get_real(outs)), k
    assert py._law.get_state() == nat._law.get_state()


def close(a: list[float], b: list[float], n: int) -> bool:
    """qd, dqd, ddqd (n each) within :data:`REFERENCE_TOL`."""
    diff = np.abs(np.array(a) - np.array(b)).reshape(3, n).max(axis=1)
    return bool(np.all(diff <= REFERENCE_TOL))


@pytest.mark.parametrize("cls", [Table3, Circle], ids=["table3", "circle"])
def test_reference_slave_within_tolerance(monkeypatch, cls):
    py, vr = _start(cls, monkeypatch, False, {})
    nat, _ = _start(cls, monkeypatch, True, {})
    assert not py._ref.native and nat._ref.native
    n = cls.n_joints
    outs = [vr[f"{v}[{i}]"] for v in ("qd", "dqd", "ddqd") for i in range(1, n + 1)]
    t, saved = 0.0, None
    plan = [T] * 30 + [T / 8] * 16 + [2 * T]
    for k in range(6000):
        h = plan[k % len(plan)]
        for s in (py, nat):
            assert s.do_step(t, h)
        t += h
        assert close(py.get_real(outs), nat.get_real(outs), n), k
        if k % 1000 == 5:
            saved = (_round_trip(py), _round_trip(nat), t)
        if k % 1000 == 400:
            py._set_fmu_state(saved[0])
            nat._set_fmu_state(saved[1])
            t = saved[2]
            assert close(py.get_real(outs), nat.get_real(outs), n), k
