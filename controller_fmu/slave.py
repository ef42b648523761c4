"""FMI adapter for every control law (one class shared by all controller FMUs).

An FMU script only names the law and the joint count::

    class SofpdController2(ControllerSlave):
        law_name = "sofpd"
        n_joints = 2

Variables (structured names, SI units):

* inputs ``q[i]`` (rad), ``dq[i]`` (rad/s), ``qd[i]`` (rad), ``dqd[i]`` (rad/s);
* outputs ``tau[i]`` (N.m), ``kp[i]``, ``kv[i]`` (the current gains);
* every field of the law's parameter record as a parameter (see
  :mod:`vargain.records`), plus ``sample_period`` (s).

Semantics.  The outputs are a *direct feedthrough* of the inputs at the same
communication point: after the host sets the inputs at t_k, reading ``tau``
returns the torque the law computes from those inputs (the ModelStructure says
so).  ``fmi2DoStep(t_k, h)`` then commits the law's internal state (SOF
buffers, previous position for the backward difference, PID integrator) and
the torque is held over [t_k, t_k + h).  If the host changes an input again at
the same instant, the law is re-evaluated from the committed state, so the
result never depends on how often the host reads the outputs.
"""

from __future__ import annotations

import functools
import math
import re
from typing import Any, ClassVar

import numpy as np
from pythonfmu import Fmi2Causality
from pythonfmu.default_experiment import DefaultExperiment

from vargain.fmi_adapter import VargainSlave, indexed
from vargain.records import flat_to_record, renamed

#: Law parameters whose field names collide with the gain outputs ``kp[i]``,
#: ``kv[i]`` take the papers' matrix names K_p, K_v, K_i (eqs. 34-35, Table 6).
FMI_PARAMETER_NAMES = {"kp": "Kp", "kv": "Kv", "ki": "Ki"}


def fmi_name(flat_name: str) -> str:
    """FMI variable name of a flattened law parameter (``kp[1]`` -> ``Kp[1]``)."""
    return renamed(flat_name, FMI_PARAMETER_NAMES)


_SIGNALS_IN = (
    ("q", "rad", "measured joint position"),
    ("dq", "rad/s", "measured joint velocity"),
    ("qd", "rad", "desired joint position"),
    ("dqd", "rad/s", "desired joint velocity"),
)
_SIGNALS_OUT = (
    ("tau", "N.m", "commanded joint torque"),
    ("kp", None, "current proportional gain"),
    ("kv", None, "current derivative gain"),
)


class ControllerSlave(VargainSlave):
    """Maps FMI variables onto a :mod:`controller_fmu.laws` core."""

    law_name: ClassVar[str] = ""
    n_joints: ClassVar[int] = 0
    default_experiment = DefaultExperiment(start_time=0.0, stop_time=20.0, step_size=0.0025)

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        from controller_fmu.laws import LAWS

        params_cls, _ = LAWS[self.law_name]
        n = self.n_joints
        self.description = f"{self.law_name} control law for {n} joints (vargain)"
        self._template = params_cls.default(n)
        self.sample_period = 0.0025
        self._inputs = {name: np.zeros(n) for name, _, _ in _SIGNALS_IN}
        # outputs tau, kp, kv as lists of floats (rows of _SIGNALS_OUT)
        self._outputs: list[list[float]] = [[0.0] * n, [0.0] * n, [0.0] * n]
        self._law: Any = None
        # _fresh: the outputs belong to the current inputs (no recompute on read).
        # _sampled: the law has been evaluated at the current communication point.
        self._fresh = False
        self._sampled = False
        # law.snapshot() of the state committed by the last doStep (None: not taken)
        self._committed: Any = None
        self._pending_error: str | None = None

        for name, unit, desc in _SIGNALS_IN:
            self.add_real_vector(
                name,
                n,
                Fmi2Causality.input,
                store=self._inputs[name],
                on_set=self._inputs_changed,
                unit=unit,
                description=desc,
            )
        kp_unit, kv_unit = type(self._template).GAIN_UNITS
        gain_units = {"kp": kp_unit, "kv": kv_unit}
        for row, (name, unit, desc) in enumerate(_SIGNALS_OUT):
            self.add_real_vector(
                name,
                n,
                Fmi2Causality.output,
                values=functools.partial(self._output_vector, row),
                unit=gain_units.get(name, unit),
                description=desc,
            )
        if not hasattr(self._template, "sample_period"):  # laws whose T is not a record field
            self.add_real(
                "sample_period",
                Fmi2Causality.parameter,
                getter=lambda: self.sample_period,
                setter=lambda v: setattr(self, "sample_period", float(v)),
                unit="s",
                description="sample period T of the law; doStep sizes must equal it (s)",
            )
        self.add_record_parameters(self._template, skip=("n",), rename=FMI_PARAMETER_NAMES)
        self.declare_dependencies(
            [indexed(o, i) for o, _, _ in _SIGNALS_OUT for i in range(n)],
            [indexed(s, i) for s, _, _ in _SIGNALS_IN for i in range(n)],
        )

    # ------------------------------------------------------------------ helpers
    def _inputs_changed(self) -> None:
        self._fresh = False
        self._sampled = False

    # ------------------------------------------------------------------ core
    def _initialize(self) -> None:
        from controller_fmu.laws import make_law

        if "sample_period" in self._flat:
            self.sample_period = float(self._flat["sample_period"])
        if not (self.sample_period > 0 and np.isfinite(self.sample_period)):
            raise ValueError(
                f"sample_period must be finite and > 0; got sample_period={self.sample_period!r}"
            )
        try:
            params = flat_to_record(self._template, self._flat)
            self._law = make_law(self.law_name, params)
        except ValueError as exc:
            # Name the FMI parameter the user set (Kp[1]), not the record field.
            message = re.sub(
                r"\b(kp|kv|ki)(\[\d+\])",
                lambda m: FMI_PARAMETER_NAMES[m.group(1)] + m.group(2),
                str(exc),
            )
            raise type(exc)(message) from None
        self._law.reset()
        self._committed = None
        self._fresh = False
        self._sampled = False

    def _compute(self) -> None:
        law = self._law
        if self._committed is None:
            self._committed = law.snapshot()
        else:
            law.restore(self._committed)
        ins = self._inputs
        out = law.step(ins["q"], ins["dq"], ins["qd"], ins["dqd"], self.sample_period)
        self._outputs = [out.tau.tolist(), out.kp.tolist(), out.kv.tolist()]
        self._fresh = True
        self._sampled = True

    def _output_vector(self, row: int) -> list[float]:
        """Current ``tau`` (row 0), ``kp`` (1) or ``kv`` (2), evaluating the law if due."""
        if self._law is not None and not self._fresh:
            try:
                self._compute()
            except Exception as exc:  # noqa: BLE001 - report at doStep; never raise into the host
                self._pending_error = str(exc)
                self._outputs[0] = [math.nan] * self.n_joints
                self._fresh = True
        return self._outputs[row]

    def _do_step(self, current_time: float, step_size: float) -> None:
        error = self._pending_error
        if error is not None:
            self._pending_error = None
            raise ValueError(error)
        if abs(step_size - self.sample_period) > 1e-9 * self.sample_period:
            raise ValueError(
                f"step size {step_size:g} s differs from the law's sample_period "
                f"{self.sample_period:g} s; set sample_period to the communication step"
            )
        if not self._sampled:
            self._compute()
        # Commit: the state after this sample becomes the reference state of the
        # next one.  The outputs stay valid (held) until an input changes; a
        # doStep without new inputs evaluates the law again (a new sample).
        self._committed = None
        self._fresh = True
        self._sampled = False

    # ------------------------------------------------------------------ FMU state
    def _committed_state(self) -> dict[str, Any] | None:
        """The committed law state as JSON-able data (pythonfmu serialises FMU states)."""
        law = self._law
        if self._committed is None or law is None:
            return None
        current = law.snapshot()
        law.restore(self._committed)
        committed = law.get_state()
        law.restore(current)
        return committed

    def _get_fmu_state(self) -> dict[str, Any]:
        return {
            "flat": dict(self._flat),
            "sample_period": self.sample_period,
            "inputs": {k: v.tolist() for k, v in self._inputs.items()},
            "outputs": [list(row) for row in self._outputs],
            "fresh": self._fresh,
            "sampled": self._sampled,
            "committed": self._committed_state(),
            "law": None if self._law is None else self._law.get_state(),
        }

    def _set_fmu_state(self, state: dict[str, Any]) -> None:
        self._flat = dict(state["flat"])
        self.sample_period = float(state["sample_period"])
        for k, v in state["inputs"].items():
            self._inputs[k][:] = v
        self._outputs = [[float(v) for v in row] for row in state["outputs"]]
        if state["law"] is not None:
            if self._law is None:
                self._initialize()
            self._law.set_state(state["law"])
        self._committed = None
        if state["committed"] is not None and self._law is not None:
            self._law.set_state(state["committed"])
            self._committed = self._law.snapshot()
            self._law.set_state(state["law"])
        self._fresh = bool(state["fresh"])
        self._sampled = bool(state["sampled"])
