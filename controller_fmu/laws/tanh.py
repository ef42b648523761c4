"""Hyperbolic-tangent regulator with constant gains (SINH paper, eq. 35).

    tau = K_p tanh(q~) - K_v tanh(dq) + g(q)

(eq. 35 prints ``tanh(\\ddot q)``; read the position error ``q~``.)  ``dq_d`` is
not used (the law is a regulator, as printed).

Defaults (``n = 3``, rotradi3) -- **placeholders** for the orchestrator engineer:
``kp = (35, 85, 9)`` N m, ``kv = (6, 20, 1.5)`` N m.  They are chosen so that the
torque limit holds for *every* state, not only for the step:
``|tau_i| <= kp_i + kv_i + max|g_i|`` = 41 / 145.3 / 12.3 N m < 50 / 150 / 15 N m
with the Rotradi-like gravity (max |g| = 0, 40.3, 1.83 N m, payload 0).  For the
step to (pi/2, pi/4, pi/4) the initial torque is 32.1 / 55.8 / 5.9 N m.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from controller_fmu.laws.base import (
    ControlLaw,
    GravityFields,
    LawOutput,
    check_n,
    coerce_vector,
    required,
)
from controller_fmu.laws.gravity import GravityFn, evaluate_gravity, make_gravity
from controller_fmu.laws.pd import default_robot
from vargain.errors import ParameterError

ROTRADI_TANH_KP: tuple[float, float, float] = (35.0, 85.0, 9.0)
ROTRADI_TANH_KV: tuple[float, float, float] = (6.0, 20.0, 1.5)


@dataclass(frozen=True)
class TanhParams(GravityFields):
    """Parameters of the Tanh regulator (eq. 35)."""

    GAIN_UNITS: ClassVar[tuple[str, str]] = ("N.m", "N.m")  # both multiply a tanh

    kp: tuple[float, ...] = required("N.m", "proportional gains K_p of eq. 35 (torque bound)")
    kv: tuple[float, ...] = required("N.m", "derivative gains K_v of eq. 35 (torque bound)")

    def __post_init__(self) -> None:
        n = check_n(self.n)
        coerce_vector(self, "kp", n, nonneg=True)
        coerce_vector(self, "kv", n, nonneg=True)
        self._check_shared()

    @classmethod
    def default(cls, n: int = 3, robot: str | None = None) -> TanhParams:
        """Placeholder manual tuning for rotradi3 (n=3); see module docs."""
        robot = default_robot(n, robot, "TanhParams")
        if robot != "rotradi3":
            raise ParameterError(
                f"TanhParams has documented defaults only for n=3, robot='rotradi3'; "
                f"got n={n!r}, robot={robot!r}"
            )
        return cls(n=3, kp=ROTRADI_TANH_KP, kv=ROTRADI_TANH_KV, robot=robot)


class TanhLaw(ControlLaw):
    """``tau = K_p tanh(q~) - K_v tanh(dq) + g(q)`` (eq. 35).

    Parameters
    ----------
    params : TanhParams
        Gains and options.
    gravity : callable, optional
        ``g(q)``; default :func:`~controller_fmu.laws.gravity.make_gravity`.
    """

    name = "tanh"
    native_law = "tanh"

    def __init__(self, params: TanhParams, gravity: GravityFn | None = None) -> None:
        if not isinstance(params, TanhParams):
            raise ParameterError(f"params must be a TanhParams; got {type(params).__name__}")
        super().__init__(params)
        self._kp = np.array(params.kp)
        self._kv = np.array(params.kv)
        self._gravity = gravity if gravity is not None else make_gravity(params)
        self._attach_core(gravity)

    def _compute(
        self, q: np.ndarray, v: np.ndarray, qd: np.ndarray, dqd: np.ndarray, h: float
    ) -> LawOutput:
        g = evaluate_gravity(self._gravity, q, self.n)
        tau = self._kp * np.tanh(qd - q) - self._kv * np.tanh(v) + g  # eq. (35)
        return LawOutput(tau=tau, kp=self._kp.copy(), kv=self._kv.copy())
