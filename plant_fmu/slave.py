"""FMI adapter of the robot plant (one class shared by the per-robot FMUs).

An FMU script only names the robot::

    class Cicese2Plant(PlantSlave):
        robot = "cicese2"

Variables (structured names, SI units):

* inputs ``tau[i]`` (N.m), the commanded torque, held constant over each
  communication step (zero-order hold);
* outputs ``q[i]`` (rad, encoder-quantized when ``quantization`` is on),
  ``dq[i]`` (rad/s) and ``tau_applied[i]`` (N.m, the saturated torque that
  acted over the last step);
* parameters: every field of :class:`plant_fmu.plant.PlantParams` except the
  robot name (``q0[i]``, ``dq0[i]``, ``friction``, ``saturation``,
  ``quantization``, ``encoder_counts_per_rev``, ``payload``,
  ``friction_scale``, ``substeps``).

The outputs do not depend directly on the inputs (the ModelStructure says so):
``q`` at t_{k+1} results from integrating over [t_k, t_{k+1}) with the torque
set before ``fmi2DoStep(t_k, h)``.

A step whose state comes out NaN or infinite (a blow-up: no saturation and a
huge torque, a huge initial velocity) fails ``fmi2DoStep`` with the variable,
its value and the time, and leaves the state where it was before the step.
``substeps`` is at most :data:`~vargain.fmi_adapter.MAX_INTERNAL_STEPS`.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from typing import Any, ClassVar

import numpy as np
from pythonfmu import Fmi2Causality
from pythonfmu.default_experiment import DefaultExperiment

from vargain.errors import SimulationError
from vargain.fmi_adapter import (
    MAX_INTERNAL_STEPS,
    NonFiniteError,
    VargainSlave,
    check_finite,
    indexed,
)
from vargain.records import flat_to_record

_UNITS = {"q0": "rad", "dq0": "rad/s", "payload": "kg", "encoder_counts_per_rev": None}


@functools.cache
def _template(robot: str) -> Any:
    """The default :class:`~plant_fmu.plant.PlantParams` of ``robot``, zero initial state.

    Once per robot and module copy: every ``fmi2Reset`` of a pythonfmu FMU
    builds its slave again from it (a frozen record, shared).
    """
    from plant_fmu.plant import PlantParams
    from robot_models.model import robot_dof

    n = robot_dof(robot)  # from the URDF, without building the model
    template = PlantParams(robot=robot)
    if template.q0 is None or template.dq0 is None:
        template = dataclasses.replace(template, q0=tuple([0.0] * n), dq0=tuple([0.0] * n))
    return template


class PlantSlave(VargainSlave):
    """Maps FMI variables onto a :class:`plant_fmu.plant.PlantCore`."""

    robot: ClassVar[str] = ""
    default_experiment = DefaultExperiment(start_time=0.0, stop_time=20.0, step_size=0.0025)

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.require_modules("pinocchio", why="for the rigid-body dynamics")
        template = _template(self.robot)
        n = len(template.q0)
        self.n = n
        self.description = (
            f"{self.robot} robot arm, rigid-body dynamics by pinocchio (vargain); accepts any "
            "communication step (RK4 with `substeps` substeps per step).  Host: Python >= 3.10 "
            "with numpy and pinocchio (pip install pin)."
        )
        self._template = template
        self._tau = np.zeros(n)
        self._core: Any = None
        self._qm: Any = None
        self._qm_of: Any = None

        self.add_real_vector(
            "tau",
            n,
            Fmi2Causality.input,
            store=self._tau,
            unit="N.m",
            description="commanded joint torque (held over the step)",
        )
        for name, unit, desc in (
            ("q", "rad", "measured joint position"),
            ("dq", "rad/s", "joint velocity"),
            ("tau_applied", "N.m", "torque applied over the last step (after saturation)"),
        ):
            self.add_real_vector(
                name,
                n,
                Fmi2Causality.output,
                values=functools.partial(self._output_vector, name),
                unit=unit,
                description=desc,
            )
        self.add_record_parameters(template, skip=("robot",), units=_UNITS)
        outputs = [indexed(o, i) for o in ("q", "dq", "tau_applied") for i in range(n)]
        self.declare_dependencies(outputs, [])

    # ------------------------------------------------------------------ core
    def _initialize(self) -> None:
        from plant_fmu.plant import PlantCore

        params = flat_to_record(self._template, self._flat, skip=("robot",))
        if params.substeps > MAX_INTERNAL_STEPS:
            raise ValueError(
                f"substeps must be <= {MAX_INTERNAL_STEPS} (MAX_INTERNAL_STEPS: RK4 substeps "
                f"one fmi2DoStep may run); got substeps={params.substeps}"
            )
        self._core = PlantCore(params)
        self._core.reset()

    def _output_vector(self, name: str) -> list[float]:
        """Current values of the output vector ``name`` (q, dq or tau_applied)."""
        core = self._core
        if core is None:  # before initialization: report the start values
            if name in ("q", "dq"):
                return [float(self._flat[indexed(f"{name}0", i)]) for i in range(self.n)]
            return [0.0] * self.n
        if name == "q":
            # q_measured rounds the whole vector: compute it once per new state
            # (PlantCore.step and set_state replace ``core.q``, never mutate it).
            if self._qm_of is not core.q:
                self._qm = core.q_measured.tolist()
                self._qm_of = core.q
            return self._qm
        if name == "dq":
            return core.dq.tolist()
        return core.tau_applied.tolist()

    def _do_step(self, current_time: float, step_size: float) -> None:
        core = self._core
        before = (core.q, core.dq, core.t, core.tau_applied)  # step replaces, never mutates
        try:
            core.step(self._tau, step_size)
        except SimulationError as exc:  # a non-finite state: the core kept the old one
            raise NonFiniteError(str(exc)) from None
        q, dq = core.q.tolist(), core.dq.tolist()
        if not math.isfinite(sum(q) + sum(dq)):
            core.q, core.dq, core.t, core.tau_applied = before
            check_finite(current_time + step_size, (("q", q), ("dq", dq)))

    # ------------------------------------------------------------------ FMU state
    def _state_payload(self) -> dict[str, Any]:
        core = self._core
        return {
            "tau": self._tau.tolist(),
            "core": None
            if core is None
            else {
                "q": core.q.tolist(),
                "dq": core.dq.tolist(),
                "t": core.t,
                "tau_applied": core.tau_applied.tolist(),
                "stuck": core.stuck.tolist(),
            },
        }

    def _restore_payload(self, data: dict[str, Any], rebuild: bool) -> None:
        n = self.n
        c = data["core"]
        vectors = [np.asarray(data["tau"], dtype=float)]
        if self._initialized:
            vectors += [np.asarray(c[k], dtype=float) for k in ("q", "dq", "tau_applied")]
        if any(v.shape != (n,) for v in vectors):
            raise ValueError(f"its vectors do not have {n} joints")
        self._tau[:] = vectors[0]
        if not self._initialized:
            self._core = None
            return
        if rebuild or self._core is None:
            self._initialize()  # the state's parameters, as initialization builds them
        core = self._core
        core.q, core.dq, core.tau_applied = vectors[1:]
        core.t = float(c["t"])
        # c["stuck"] is kept in the state for readers; the core derives it from dq
