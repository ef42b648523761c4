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

Semantics.  The law is a sampled controller with sample period T
(``sample_period``, 2.5 ms); the FMU counts samples itself (an integer
counter and the exact fraction of T reached between samples, never
accumulated floats).  At a sample instant the outputs are a *direct
feedthrough* of the inputs: after the host sets the inputs at t_k, reading
``tau`` returns the torque the law computes from them (the ModelStructure
says so).  ``fmi2DoStep(t_k, h)`` then commits the law's internal state (SOF
buffers, previous position for the backward difference, PID integrator) and:

* h = T: the torque is held over [t_k, t_k + T) (the papers' loop);
* h = m T (integer m > 1): the law also runs at the m - 1 sample instants
  inside the step, with the inputs held at their t_k values (each internal
  sample advances the law's state once); the outputs after the step are those
  of the last internal sample.  A warning is logged once: the measurement is
  sampled every h, not every T;
* h = T / d (integer d > 1): sample-and-hold.  Between sample instants the
  torque is held and inputs are only stored; at the next sample instant the
  law runs on the inputs present then, so at every sample instant the outputs
  equal those of the h = T run;
* anything else (within a relative tolerance of 1e-9 T) fails the call with
  the reason (:class:`~vargain.fmi_adapter.StepSizeError`), and so does a step
  of more than :data:`~vargain.fmi_adapter.MAX_INTERNAL_STEPS` samples or
  shorter than T / ``MAX_INTERNAL_STEPS``.  ``sample_period`` itself must
  keep the default communication step (2.5 ms) within these bounds.

A non-finite output (a law driven to overflow by finite inputs) fails the
call that computed it (``fmi2GetReal`` or ``fmi2DoStep``) with the output's
name, value and time; non-finite inputs discard the step.

If the host changes an input again at the same sample instant, the law is
re-evaluated from the committed state, so the result never depends on how
often the host reads the outputs.
"""

from __future__ import annotations

import functools
import math
import re
from fractions import Fraction
from typing import Any, ClassVar

import numpy as np
from pythonfmu import Fmi2Causality
from pythonfmu.default_experiment import DefaultExperiment

from vargain.fmi_adapter import (
    MAX_INTERNAL_STEPS,
    NonFiniteError,
    StepSizeError,
    VargainSlave,
    check_finite,
    indexed,
)
from vargain.records import flat_to_record, renamed

#: Law parameters whose field names collide with the gain outputs ``kp[i]``,
#: ``kv[i]`` take the papers' matrix names K_p, K_v, K_i (eqs. 34-35, Table 6).
FMI_PARAMETER_NAMES = {"kp": "Kp", "kv": "Kv", "ki": "Ki"}


def fmi_name(flat_name: str) -> str:
    """FMI variable name of a flattened law parameter (``kp[1]`` -> ``Kp[1]``)."""
    return renamed(flat_name, FMI_PARAMETER_NAMES)


#: Relative tolerance (of the sample period) of the step-size comparisons.
STEP_TOLERANCE = 1e-9


def uses_gravity(params: Any) -> bool:
    """True if a law with these parameters evaluates g(q) (and so imports pinocchio).

    PDv, SINHv, PID and Tanh always do; the classic PD only with
    ``gravity_compensation``; SOF-PD never.
    """
    if not hasattr(params, "gravity_payload"):
        return False
    return bool(getattr(params, "gravity_compensation", True))


def host_requirements(law_name: str, n: int) -> str:
    """What a host needs to run the controller FMU of ``law_name`` (for its description)."""
    from controller_fmu.laws import LAWS

    params = LAWS[law_name][0].default(n)
    base = "Python >= 3.10 with numpy"
    if not hasattr(params, "gravity_payload"):
        return base
    if hasattr(params, "gravity_compensation"):
        state = "on" if params.gravity_compensation else "off"
        return f"{base}; with gravity_compensation = true (default {state}) also pinocchio (pip install pin)"
    return f"{base} and pinocchio (pip install pin) for g(q)"


_DQ_DESCRIPTION = (
    "measured joint velocity; used only if velocity_source = 'measured' "
    "(the default 'backward_difference' estimates the velocity from q and ignores dq)"
)

_SIGNALS_IN = (
    ("q", "rad", "measured joint position"),
    ("dq", "rad/s", _DQ_DESCRIPTION),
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
        self._template = params_cls.default(n)
        if uses_gravity(self._template) and not hasattr(self._template, "gravity_compensation"):
            self.require_modules("pinocchio", why="for the gravity term g(q)")
        self.description = (
            f"{self.law_name} control law for {n} joints (vargain), sampled every "
            f"sample_period = 2.5 ms: communication steps must be integer multiples or "
            f"divisors of it.  Host: {host_requirements(self.law_name, n)}."
        )
        self.sample_period = 0.0025
        # Sample clock: committed samples, and the exact fraction of a sample
        # period reached since the last sample instant (divisor steps only).
        self._samples = 0
        self._phase = Fraction(0)
        self._between = False  # strictly between two sample instants: outputs held
        self._warned_coarse = False
        # q, dq, qd, dqd: consecutive rows of one block, so that a setReal of
        # all of them is one slice assignment and a law with a compiled core
        # can read them in place (ControlLaw.bind_inputs)
        self._input_block = np.zeros((len(_SIGNALS_IN), n))
        self._inputs = {name: self._input_block[k] for k, (name, _, _) in enumerate(_SIGNALS_IN)}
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
                description=(
                    "sample period T of the law (s); communication steps must be integer "
                    "multiples or divisors of it"
                ),
            )
        self.add_record_parameters(self._template, skip=("n",), rename=FMI_PARAMETER_NAMES)
        self.declare_dependencies(
            [indexed(o, i) for o, _, _ in _SIGNALS_OUT for i in range(n)],
            [indexed(s, i) for s, _, _ in _SIGNALS_IN for i in range(n)],
        )

    # ------------------------------------------------------------------ helpers
    def _inputs_changed(self) -> None:
        if not self._between:  # between sample instants the torque is held
            self._fresh = False
            self._sampled = False

    # ------------------------------------------------------------------ core
    def _initialize(self) -> None:
        from controller_fmu.laws import make_law

        if "sample_period" in self._flat:
            self.sample_period = float(self._flat["sample_period"])
        period = self.sample_period
        if not (period > 0 and np.isfinite(period)):
            raise ValueError(f"sample_period must be finite and > 0; got sample_period={period!r}")
        step = type(self).default_experiment.step_size
        low, high = step / MAX_INTERNAL_STEPS, step * MAX_INTERNAL_STEPS
        if not low <= period <= high:
            raise ValueError(
                f"sample_period must be in [{low:g}, {high:g}] s; got sample_period={period!r}: "
                f"the default communication step of {step:g} s would need "
                f"{step / period:.6g} samples per step (at most {MAX_INTERNAL_STEPS}, "
                "MAX_INTERNAL_STEPS)"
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
        ins = self._inputs
        self._law.bind_inputs(ins["q"], ins["dq"], ins["qd"], ins["dqd"])
        self._committed = None
        self._fresh = False
        self._sampled = False
        self._samples = 0
        self._phase = Fraction(0)
        self._between = False
        if params.velocity_source == "backward_difference":
            self.log_info(
                f"dq[1..{self.n_joints}] are not used: velocity_source = 'backward_difference' "
                "estimates the joint velocity from q; set velocity_source = 'measured' to use dq"
            )

    def _compute(self) -> None:
        law = self._law
        if self._committed is None:
            self._committed = law.snapshot()
        else:
            law.restore(self._committed)
        ins = self._inputs
        outputs = law.step_lists(ins["q"], ins["dq"], ins["qd"], ins["dqd"], self.sample_period)
        tau, kp, kv = outputs
        if not math.isfinite(sum(tau) + sum(kp) + sum(kv)):
            check_finite(self._time(), zip(("tau", "kp", "kv"), outputs, strict=True))
        self._outputs = outputs
        self._fresh = True
        self._sampled = True

    def _time(self) -> float:
        """The FMU's own time, s (samples counted, for messages)."""
        return float((self._samples + self._phase) * self.sample_period)

    def _output_vector(self, row: int) -> list[float]:
        """Current ``tau`` (row 0), ``kp`` (1) or ``kv`` (2), evaluating the law if due."""
        if self._law is not None and not self._fresh:
            try:
                self._compute()
            except NonFiniteError:
                raise  # fails the fmi2GetReal that computed it
            except Exception as exc:  # noqa: BLE001 - a data fault: reported at doStep (Discard)
                self._pending_error = str(exc)
                self._outputs[0] = [math.nan] * self.n_joints
                self._fresh = True
        return self._outputs[row]

    def _do_step(self, current_time: float, step_size: float) -> None:
        error = self._pending_error
        if error is not None:
            self._pending_error = None
            raise ValueError(error)
        period = self.sample_period
        if not self._between and abs(step_size - period) <= STEP_TOLERANCE * period:
            self._sample_and_commit()  # h = T: the papers' loop
            return
        multiple, divisor = self._step_ratio(step_size)
        if multiple:
            if self._between:
                raise StepSizeError(
                    f"step size {step_size:g} s (= {multiple} x sample_period {period:g} s) "
                    f"starts between two sample instants ({self._phase} of a sample period "
                    "after the last one); steps that are multiples of sample_period must "
                    "start at a sample instant"
                )
            self._sample_and_commit()
            for _ in range(multiple - 1):  # internal samples with the inputs held
                self._compute()
                self._committed = None
                self._samples += 1
            self._sampled = False  # the next doStep is a new sample, as after h = T
            if not self._warned_coarse:
                self._warned_coarse = True
                self.log_warning(
                    f"communication step {step_size:g} s = {multiple} x sample_period "
                    f"{period:g} s: the law runs {multiple} samples per step with the inputs "
                    f"held, so q, dq, qd, dqd are sampled every {step_size:g} s instead of "
                    f"every {period:g} s (logged once)"
                )
            return
        phase = self._phase + Fraction(1, divisor)
        if phase > 1:
            raise StepSizeError(
                f"step size {step_size:g} s (= sample_period/{divisor}) starting "
                f"{self._phase} of a sample period after a sample instant would cross the "
                "next sample instant; steps must not straddle a sample instant"
            )
        if not self._between:
            self._sample_and_commit()
        if phase == 1:
            self._phase = Fraction(0)
            self._between = False
            self._fresh = False  # a sample instant: the next read runs the law
            self._sampled = False
        else:
            self._phase = phase
            self._between = True

    def _sample_and_commit(self) -> None:
        if not self._sampled:
            self._compute()
        # Commit: the state after this sample becomes the reference state of the
        # next one.  The outputs stay valid (held) until an input changes; a
        # doStep without new inputs evaluates the law again (a new sample).
        self._committed = None
        self._fresh = True
        self._sampled = False
        self._samples += 1

    def _step_ratio(self, step_size: float) -> tuple[int, int]:
        """``(m, 0)`` for step = m T, ``(0, d)`` for step = T / d; else :class:`StepSizeError`."""
        period = self.sample_period
        tol = STEP_TOLERANCE * period
        ratio = step_size / period
        if ratio > MAX_INTERNAL_STEPS + 0.5:
            raise StepSizeError(
                f"step size {step_size:g} s = {ratio:.6g} x sample_period {period:g} s would "
                f"run {ratio:.6g} law samples in one call; at most {MAX_INTERNAL_STEPS} "
                f"(MAX_INTERNAL_STEPS), i.e. steps up to {MAX_INTERNAL_STEPS * period:g} s"
            )
        if ratio * (MAX_INTERNAL_STEPS + 0.5) < 1.0:
            raise StepSizeError(
                f"step size {step_size:g} s = sample_period {period:g} s / {1.0 / ratio:.6g}: "
                f"at most {MAX_INTERNAL_STEPS} steps per sample period (MAX_INTERNAL_STEPS), "
                f"i.e. steps down to {period / MAX_INTERNAL_STEPS:g} s"
            )
        m = round(ratio)
        if m >= 1 and abs(step_size - m * period) <= tol:
            return m, 0
        d = round(period / step_size)
        if d >= 2 and abs(d * step_size - period) <= tol:
            return 0, d
        raise StepSizeError(
            f"step size {step_size:g} s is neither an integer multiple nor an integer "
            f"divisor of the law's sample_period {period:g} s (relative tolerance "
            f"{STEP_TOLERANCE:g}); use e.g. {period:g}, {2 * period:g}, {4 * period:g} "
            f"or {period / 2:g} s, or set the parameter sample_period"
        )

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

    def _state_payload(self) -> dict[str, Any]:
        return {
            "sample_period": self.sample_period,
            "inputs": {k: v.tolist() for k, v in self._inputs.items()},
            "outputs": [list(row) for row in self._outputs],
            "fresh": self._fresh,
            "sampled": self._sampled,
            "clock": [
                self._samples,
                self._phase.numerator,
                self._phase.denominator,
                self._between,
                self._warned_coarse,
            ],
            "committed": self._committed_state(),
            "law": None if self._law is None else self._law.get_state(),
        }

    def _restore_payload(self, data: dict[str, Any], rebuild: bool) -> None:
        period = float(data["sample_period"])
        if not self._initialized:
            self.sample_period = period
            self._law = None
        elif rebuild or self._law is None or period != self.sample_period:
            self.sample_period = period
            self._initialize()  # the state's parameters, as initialization builds them
        n = self.n_joints
        inputs = {k: np.asarray(data["inputs"][k], dtype=float) for k in self._inputs}
        outputs = [[float(v) for v in row] for row in data["outputs"]]
        if any(v.shape != (n,) for v in inputs.values()) or [len(r) for r in outputs] != [n] * 3:
            raise ValueError(f"its inputs and outputs are not vectors of {n} joints")
        for k, v in inputs.items():
            self._inputs[k][:] = v
        self._outputs = outputs
        self._committed = None
        self._pending_error = None
        if self._law is not None:
            if data["committed"] is not None:
                self._law.set_state(data["committed"])
                self._committed = self._law.snapshot()
            self._law.set_state(data["law"])
        self._fresh = bool(data["fresh"])
        self._sampled = bool(data["sampled"])
        samples, num, den, between, warned = data["clock"]
        self._samples = int(samples)
        self._phase = Fraction(int(num), int(den))
        self._between = bool(between)
        self._warned_coarse = bool(warned)
