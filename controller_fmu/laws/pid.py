"""PID regulator with constant gains (SINH paper, eq. 34).

    tau = K_p q~ + K_i z - K_v dq + g(q),    z ~ integral of q~ dt

(eq. 34 prints ``\\ddot q``; read the position error ``q~``.)  ``dq_d`` is not
used (the law is a regulator, as printed).

Integration and anti-windup
---------------------------
``z`` is integrated by the rectangle rule at the sample instants,
``z(t) = z(t - T) + h q~(t)``, and then **clamped** per joint to
``|z_i| <= integral_fraction * tau_max_i / k_i,i`` so that the integral torque
``|K_i z|`` never exceeds ``integral_fraction`` (default 0.2) of the actuator
limit.  Clamping was chosen over conditional integration because it bounds the
integral action for any state (so the worst-case torque is easy to state), it
is memoryless apart from ``z`` (simple FMU state capture), and 20 % of tau_max
(10 / 30 / 3 N m on Rotradi) still exceeds the Coulomb friction the integrator
has to remove (2.0 / 7.17 / 1.73 N m on the Rotradi-like model).  A joint with
``k_i = 0`` keeps ``z_i = 0``.

Defaults (``n = 3``, rotradi3) -- **placeholders** for the orchestrator engineer:
``kp = (18, 110, 11)`` N m/rad and ``kv = (6, 25, 1.5)`` N m s/rad (the placeholder
PD of :mod:`controller_fmu.laws.pd`), ``ki = (4, 25, 2.5)`` N m/(rad s),
``integral_fraction = 0.2``.  For the step to (pi/2, pi/4, pi/4) from rest the
initial torque is 28.3 / 86.4 / 8.6 N m; the integral can add at most 10 / 30 /
3 N m, and the damping term opposes the motion while approaching.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from controller_fmu.laws import laws_native
from controller_fmu.laws.base import (
    ControlLaw,
    GravityFields,
    LawOutput,
    check_n,
    coerce_vector,
    param,
    required,
)
from controller_fmu.laws.gravity import GravityFn, evaluate_gravity, make_gravity
from controller_fmu.laws.pd import (
    ROTRADI_PD_KP,
    ROTRADI_PD_KV,
    default_robot,
)
from vargain.errors import ParameterError
from vargain.validation import check_range

ROTRADI_PID_KI: tuple[float, float, float] = (4.0, 25.0, 2.5)
ROTRADI_TAU_MAX: tuple[float, float, float] = (50.0, 150.0, 15.0)


@dataclass(frozen=True)
class PidParams(GravityFields):
    """Parameters of the PID regulator (eq. 34)."""

    kp: tuple[float, ...] = required("N.m/rad", "proportional gains K_p (eq. 34)")
    ki: tuple[float, ...] = required("N.m/(rad.s)", "integral gains K_i (eq. 34)")
    kv: tuple[float, ...] = required("N.m.s/rad", "derivative gains K_v (eq. 34)")
    tau_max: tuple[float, ...] = required("N.m", "actuator limits used by the anti-windup clamp")
    integral_fraction: float = param(
        0.2, "1", "anti-windup: |K_i z| is clamped to integral_fraction*tau_max"
    )

    def __post_init__(self) -> None:
        n = check_n(self.n)
        coerce_vector(self, "kp", n, nonneg=True)
        coerce_vector(self, "ki", n, nonneg=True)
        coerce_vector(self, "kv", n, nonneg=True)
        coerce_vector(self, "tau_max", n, positive=True)
        check_range("integral_fraction", self.integral_fraction, 0.0, 1.0)
        self._check_shared()

    @classmethod
    def default(cls, n: int = 3, robot: str | None = None) -> PidParams:
        """Placeholder manual tuning for rotradi3 (n=3); see module docs."""
        robot = default_robot(n, robot, "PidParams")
        if robot != "rotradi3":
            raise ParameterError(
                f"PidParams has documented defaults only for n=3, robot='rotradi3'; "
                f"got n={n!r}, robot={robot!r}"
            )
        return cls(
            n=3,
            kp=ROTRADI_PD_KP,
            ki=ROTRADI_PID_KI,
            kv=ROTRADI_PD_KV,
            tau_max=ROTRADI_TAU_MAX,
            robot=robot,
        )


class PidLaw(ControlLaw):
    """``tau = K_p q~ + K_i z - K_v dq + g(q)`` with a clamped integral (eq. 34).

    Parameters
    ----------
    params : PidParams
        Gains and options.
    gravity : callable, optional
        ``g(q)``; default :func:`~controller_fmu.laws.gravity.make_gravity`.
    """

    name = "pid"
    native_law = "pid"

    def __init__(self, params: PidParams, gravity: GravityFn | None = None) -> None:
        if not isinstance(params, PidParams):
            raise ParameterError(f"params must be a PidParams; got {type(params).__name__}")
        super().__init__(params)
        self._kp = np.array(params.kp)
        self._ki = np.array(params.ki)
        self._kv = np.array(params.kv)
        lim = np.zeros(self.n)
        nz = self._ki > 0
        lim[nz] = params.integral_fraction * np.array(params.tau_max)[nz] / self._ki[nz]
        self._z_max = lim
        self._gravity = gravity if gravity is not None else make_gravity(params)
        self._z = np.zeros(self.n)
        self._attach_core(gravity)

    @property
    def integral(self) -> np.ndarray:
        """Current integral state ``z`` (rad s), a copy."""
        if self._law_core is not None:
            return np.array(self._law_core.integral())
        return self._z.copy()

    def _pull_extra(self, core: laws_native.LawCore) -> None:
        self._z = np.array(core.integral())

    def _push_extra(self, core: laws_native.LawCore) -> None:
        core.set_integral(self._z.tolist())

    def _compute(
        self, q: np.ndarray, v: np.ndarray, qd: np.ndarray, dqd: np.ndarray, h: float
    ) -> LawOutput:
        e = qd - q
        self._z = np.clip(self._z + h * e, -self._z_max, self._z_max)  # anti-windup clamp
        g = evaluate_gravity(self._gravity, q, self.n)
        tau = self._kp * e + self._ki * self._z - self._kv * v + g  # eq. (34)
        return LawOutput(tau=tau, kp=self._kp.copy(), kv=self._kv.copy())

    def _reset_extra(self) -> None:
        self._z = np.zeros(self.n)

    def _get_extra(self) -> dict[str, Any]:
        return {"z": [float(x) for x in self._z]}

    def _set_extra(self, extra: dict[str, Any]) -> None:
        self._z = np.array(extra["z"], dtype=float)
