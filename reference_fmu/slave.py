"""FMI adapter of the reference generators (:mod:`reference_fmu.references`).

An FMU script names the kind and the joint count::

    class ReferenceTable3(ReferenceSlave):
        reference_kind = "table3"
        n_joints = 2

Outputs ``qd[i]`` (rad), ``dqd[i]`` (rad/s), ``ddqd[i]`` (rad/s2) at the
current communication point (after ``fmi2DoStep(t, h)`` they belong to
t + h); parameters are the fields of the reference's parameter record.  No
inputs, so nothing depends on anything but time and parameters.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from typing import Any, ClassVar

from pythonfmu import Fmi2Causality
from pythonfmu.default_experiment import DefaultExperiment

from vargain.fmi_adapter import VargainSlave, check_finite, indexed
from vargain.records import flat_to_record, renamed

_UNITS = {
    "a": "rad",
    "b": "rad",
    "c": "rad",
    "omega": "rad/s",
    "beta": "1/s",
    "qd": "rad",
    "radius": "m",
    "center": "m",
    "period": "s",
    "phase": "rad",
    "base": "rad",
    "l1": "m",
    "l2": "m",
    "approach_time": "s",
    "q_start": "rad",
}


#: Record fields whose names collide with the outputs get another FMI name.
FMI_PARAMETER_NAMES = {"qd": "setpoint"}


def _fmi_name(flat_name: str) -> str:
    return renamed(flat_name, FMI_PARAMETER_NAMES)


def default_reference_params(kind: str, n: int) -> Any:
    """Default parameter record of a reference kind (the papers' tasks)."""
    from reference_fmu.references import CircleParams, SetpointParams, Table3Params

    if kind == "table3":
        return Table3Params()
    if kind == "setpoint":
        qd = (math.pi / 2, math.pi / 4, math.pi / 4) if n == 3 else tuple([0.0] * n)
        return SetpointParams(qd=qd)
    if kind == "circle":
        return CircleParams()
    raise KeyError(kind)


class ReferenceSlave(VargainSlave):
    """Maps FMI variables onto a reference generator."""

    reference_kind: ClassVar[str] = ""
    n_joints: ClassVar[int] = 0
    default_experiment = DefaultExperiment(start_time=0.0, stop_time=20.0, step_size=0.0025)

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        n = self.n_joints
        self.description = f"{self.reference_kind} joint reference, {n} joints (vargain)"
        self._template = default_reference_params(self.reference_kind, n)
        self._ref: Any = None
        self._time = 0.0
        # qd, dqd, ddqd at the current time, as lists of floats
        self._values: list[list[float]] = [[0.0] * n, [0.0] * n, [0.0] * n]
        for row, (name, unit) in enumerate((("qd", "rad"), ("dqd", "rad/s"), ("ddqd", "rad/s2"))):
            self.add_real_vector(
                name,
                n,
                Fmi2Causality.output,
                values=functools.partial(self._output_vector, row),
                unit=unit,
                description=f"reference {name} of joint {{joint}}",
            )
        self.add_record_parameters(self._template, rename=FMI_PARAMETER_NAMES, units=_UNITS)
        outputs = [indexed(o, i) for o in ("qd", "dqd", "ddqd") for i in range(n)]
        self.declare_dependencies(outputs, [])

    def _setup_experiment(self, start_time: float) -> None:
        self._time = start_time

    def _initialize(self) -> None:
        from reference_fmu.references import make_reference

        record = flat_to_record(self._template, self._flat, skip=())
        fields = {f.name: getattr(record, f.name) for f in dataclasses.fields(record)}
        self._ref = make_reference(self.reference_kind, **fields)
        self._evaluate(self._time)

    def _evaluate(self, t: float) -> None:
        as_lists = getattr(self._ref, "evaluate_lists", None)
        if as_lists is not None:  # the same floats without the array round trip
            self._values = list(as_lists(t))
            return
        qd, dqd, ddqd = self._ref.evaluate(t)
        self._values = [qd.tolist(), dqd.tolist(), ddqd.tolist()]

    def _output_vector(self, row: int) -> list[float]:
        return self._values[row]

    def _do_step(self, current_time: float, step_size: float) -> None:
        time = current_time + step_size
        before = self._values
        self._evaluate(time)
        qd, dqd, ddqd = values = self._values
        if not math.isfinite(sum(qd) + sum(dqd) + sum(ddqd)):
            self._values = before
            check_finite(time, zip(("qd", "dqd", "ddqd"), values, strict=True))
        self._time = time

    def _state_payload(self) -> dict[str, Any]:
        return {"time": self._time}

    def _restore_payload(self, data: dict[str, Any], rebuild: bool) -> None:
        self._time = float(data["time"])
        if not self._initialized:
            self._ref = None
            return
        if rebuild or self._ref is None:
            self._initialize()
        self._evaluate(self._time)
