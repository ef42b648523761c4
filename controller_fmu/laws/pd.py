"""Classic PD with constant gains (SOF-PD paper, Table 6; SINH paper's PD).

    tau = K_p q~ + K_v (dq_d - dq)  [+ g(q) if gravity_compensation]   (damping="error")
    tau = K_p q~ - K_v dq          [+ g(q) if gravity_compensation]   (damping="velocity")

``damping="error"`` (default) is eq. (3) of the SOF-PD paper with constant gains
(the Table 6 PD tracks with the velocity *error*).  ``damping="velocity"`` is
the regulator form ``K_p q~ - K_v dq + g(q)`` of the SINH paper's manually tuned
PD, the same damping as its PID (34), Tanh (35), PDv (4) and SINHv (7); for a
constant set-point (``dq_d = 0``) the two forms are identical.  The SINH
experiments (``regulation``, ``circle``) use ``"velocity"`` so that every
regulator of the circle task damps the same way (with ``"error"`` the PD gets a
velocity feed-forward ``K_v dq_d`` that no other regulator of Fig. 17 has).

Defaults
--------
* ``n = 2`` / ``robot = "cicese2"``: Table 6, ``kp = (190, 170)`` N m/rad,
  ``kv = (10, 10)`` N m s/rad, no gravity compensation (the SOF-PD paper's PD has
  none).
* ``n = 3`` / ``robot = "rotradi3"``: **placeholder** manual tuning (the SINH
  paper does not print its manual gains), ``kp = (18, 110, 11)``,
  ``kv = (6, 25, 1.5)``, gravity compensation on.  Initial torque for the step to
  (pi/2, pi/4, pi/4) from rest at 0 is ``kp q~_0`` = 28.3 / 86.4 / 8.6 N m, i.e.
  57 % of tau_max on every joint, leaving room for gravity and damping; the
  derivative gains give a damping ratio of roughly 0.7–0.8 with the Rotradi-like
  inertias (about 1.0, 2.5 and 0.1 kg m^2).  To be retuned by the orchestrator.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from controller_fmu.laws.base import (
    ControlLaw,
    GravityFields,
    LawOutput,
    check_bool,
    check_choice,
    check_n,
    coerce_vector,
    param,
    required,
)
from controller_fmu.laws.gravity import GravityFn, evaluate_gravity, make_gravity
from vargain.errors import ParameterError

#: Damping forms of the PD (see module docs).
DAMPINGS: tuple[str, ...] = ("error", "velocity")
#: Table 6 of the SOF-PD paper.
TABLE6_KP: tuple[float, float] = (190.0, 170.0)
TABLE6_KV: tuple[float, float] = (10.0, 10.0)
#: Placeholder manual tuning for rotradi3 (see module docs).
ROTRADI_PD_KP: tuple[float, float, float] = (18.0, 110.0, 11.0)
ROTRADI_PD_KV: tuple[float, float, float] = (6.0, 25.0, 1.5)


def default_robot(n: int, robot: str | None, law: str) -> str:
    """Resolve the robot for ``default(n, robot)`` (cicese2 for n=2, rotradi3 for n=3)."""
    known = {2: "cicese2", 3: "rotradi3"}
    if robot is None:
        if n not in known:
            raise ParameterError(
                f"{law} has documented defaults only for n=2 (cicese2) and n=3 (rotradi3); "
                f"got n={n!r}"
            )
        return known[n]
    if known.get(n) != robot:
        raise ParameterError(
            f"{law} has documented defaults only for (n=2, 'cicese2') and (n=3, 'rotradi3'); "
            f"got n={n!r}, robot={robot!r}"
        )
    return robot


@dataclass(frozen=True)
class PdParams(GravityFields):
    """Parameters of the classic PD (Table 6)."""

    kp: tuple[float, ...] = required("N.m/rad", "proportional gains k_pi (SOF-PD Table 6)")
    kv: tuple[float, ...] = required("N.m.s/rad", "derivative gains k_vi (SOF-PD Table 6)")
    gravity_compensation: bool = param(
        False, "", "add g(q) to the torque (False in the SOF-PD paper)"
    )
    robot: str = param("cicese2", "", "robot model used for the gravity term g(q)", kw_only=True)
    damping: str = param(
        "error",
        "",
        "'error': K_v (dq_d - dq) (SOF-PD eq. 3); 'velocity': -K_v dq (SINH paper's regulators)",
        kw_only=True,
    )

    def __post_init__(self) -> None:
        n = check_n(self.n)
        coerce_vector(self, "kp", n, nonneg=True)
        coerce_vector(self, "kv", n, nonneg=True)
        check_bool("gravity_compensation", self.gravity_compensation)
        check_choice("damping", self.damping, DAMPINGS)
        self._check_shared()

    @classmethod
    def default(cls, n: int = 2, robot: str | None = None) -> PdParams:
        """Table 6 for cicese2 (n=2); placeholder manual tuning for rotradi3 (n=3)."""
        robot = default_robot(n, robot, "PdParams")
        if robot == "cicese2":
            return cls(n=2, kp=TABLE6_KP, kv=TABLE6_KV, robot=robot)
        return cls(n=3, kp=ROTRADI_PD_KP, kv=ROTRADI_PD_KV, gravity_compensation=True, robot=robot)


class PdLaw(ControlLaw):
    """Classic PD ``tau = K_p q~ + K_v (dq_d - dq) [+ g(q)]``.

    Parameters
    ----------
    params : PdParams
        Gains and options.
    gravity : callable, optional
        ``g(q)``; only used with ``gravity_compensation=True`` (then default
        :func:`~controller_fmu.laws.gravity.make_gravity`).
    """

    name = "pd"
    native_law = "pd"

    def __init__(self, params: PdParams, gravity: GravityFn | None = None) -> None:
        if not isinstance(params, PdParams):
            raise ParameterError(f"params must be a PdParams; got {type(params).__name__}")
        super().__init__(params)
        self._kp = np.array(params.kp)
        self._kv = np.array(params.kv)
        self._track = params.damping == "error"
        self._gravity: GravityFn | None = None
        if params.gravity_compensation:
            self._gravity = gravity if gravity is not None else make_gravity(params)
        self._attach_core(gravity if params.gravity_compensation else None)

    def _compute(
        self, q: np.ndarray, v: np.ndarray, qd: np.ndarray, dqd: np.ndarray, h: float
    ) -> LawOutput:
        tau = self._kp * (qd - q) + self._kv * ((dqd - v) if self._track else -v)
        if self._gravity is not None:
            tau = tau + evaluate_gravity(self._gravity, q, self.n)
        return LawOutput(tau=tau, kp=self._kp.copy(), kv=self._kv.copy())
