"""PDv and SINHv regulators with variable gains (SINH paper, eqs. 4, 7, 30, 33).

One implementation with a shape function ``f``::

    tau = K_p(q~) f(q~) - K_v(dq) dq + g(q)

with ``f`` = identity (PDv, eq. 4) or ``f = sinh`` elementwise (SINHv, eq. 7),
``k_pi(q~_i) = exp(-a_i |q~_i| + b_i)`` (30) and ``k_vi(dq_i) = c_i |dq_i| + d_i``
(33).  ``a`` and ``b`` are set-point-independent constants of the record; the
classmethod ``designed`` fills them with the §6.1 rule of
:mod:`controller_fmu.gain_design`.

Units of |dq| in (33) -- ``kv_speed_unit``.  The paper prints ``c = (0.1, 0.1,
0.01)``, ``d = (15, 60, 1.25)`` and maximum derivative gains (PDv 24 / 70.8 /
3.9, SINHv 23.5 / 70.6 / 3.9) but not the unit of ``|dq_i|`` inside (33).  The
two readings:

* ``"deg/s"`` (default): ``k_vi = c_i |dq_i * 180/pi| + d_i`` -- the speed that
  enters (33) is in deg/s (as the Rotradi C code very likely had it), the gain
  itself is in N m s/rad and multiplies ``dq`` in rad/s in (4)/(7);
* ``"rad/s"``: ``k_vi = c_i |dq_i| + d_i`` with ``dq`` in rad/s (SI throughout).

With rad/s the printed maxima would need peak speeds ``(k_v - d)/c`` = 90, 108
and 265 rad/s (860-2500 rpm) -- impossible for this arm; with deg/s they are
1.6, 1.9 and 4.6 rad/s.  In co-simulation the deg/s reading reproduces the
printed maxima, the final gains and the "torques within the limits" statement
far better than rad/s (the table in docs/controllers.md, every number of §7
under both readings), so it is the default; ``"rad/s"`` is kept for comparison.
(A third reading, the whole damping term in degrees, ``d`` in N m s/deg, gives
60 N m s/deg = 3400 N m s/rad on the shoulder and is not physical.)
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from controller_fmu.gain_design import (
    ROTRADI_K_PU,
    ROTRADI_SETPOINT,
    ROTRADI_TAU_MAX,
    design_exponential_gain,
    shape_function,
)
from controller_fmu.laws.base import (
    ControlLaw,
    GravityFields,
    LawOutput,
    check_choice,
    check_n,
    coerce_vector,
    param,
    required,
)
from controller_fmu.laws.gravity import GravityFn, evaluate_gravity, make_gravity
from vargain.errors import ParameterError

#: §6.2 derivative-gain constants for Rotradi (base, shoulder, elbow).
ROTRADI_C: tuple[float, float, float] = (0.1, 0.1, 0.01)
ROTRADI_D: tuple[float, float, float] = (15.0, 60.0, 1.25)
#: Readings of the unit of |dq| in eq. (33) (see module docs).
KV_SPEED_UNITS: tuple[str, ...] = ("deg/s", "rad/s")
#: Factor from dq in rad/s to the speed that enters eq. (33), per reading.
KV_SPEED_FACTOR: dict[str, float] = {"deg/s": 180.0 / math.pi, "rad/s": 1.0}


@dataclass(frozen=True)
class VariableGainParams(GravityFields):
    """Parameters shared by PDv and SINHv (use the subclasses).

    Defaults (``default(3)``): ``a``, ``b`` designed by §6.1 for the set-point
    (pi/2, pi/4, pi/4) rad from 0 with tau_max = (50, 150, 15) N m, 80 %, and the
    inferred ``k_pu = (200, 600, 200)`` N m/rad; ``c``, ``d`` of §6.2.
    """

    a: tuple[float, ...] = required("1/rad", "decay rate a_i of k_pi = exp(-a_i|e_i|+b_i) (eq. 30)")
    b: tuple[float, ...] = required("1", "b_i = log(k_pu,i) of eq. 30/31 (k_pi <= exp(b_i))")
    c: tuple[float, ...] = param(
        ROTRADI_C, "N.m.s2/rad2", "slope c_i of k_vi = c_i|dq_i| + d_i (eq. 33, §6.2)"
    )
    d: tuple[float, ...] = param(
        ROTRADI_D, "N.m.s/rad", "offset d_i of k_vi = c_i|dq_i| + d_i (eq. 33, §6.2)"
    )
    kv_speed_unit: str = param(
        "deg/s",
        "",
        "unit of |dq_i| inside eq. (33): 'deg/s' (default, the reading the printed k_v "
        "maxima support) or 'rad/s'; k_v multiplies dq in rad/s either way",
    )

    SHAPE: ClassVar[str] = "pd"

    def __post_init__(self) -> None:
        n = check_n(self.n)
        # a_i >= 0 keeps k_pi <= exp(b_i) = k_pu,i (upper bound of Property 3)
        coerce_vector(self, "a", n, nonneg=True)
        coerce_vector(self, "b", n)
        coerce_vector(self, "c", n, nonneg=True)
        coerce_vector(self, "d", n, positive=True)
        check_choice("kv_speed_unit", self.kv_speed_unit, KV_SPEED_UNITS)
        self._check_shared()

    @property
    def k_pu(self) -> tuple[float, ...]:
        """Upper bound ``exp(b_i)`` of the proportional gains, N m/rad."""
        return tuple(math.exp(bi) for bi in self.b)

    @classmethod
    def designed(
        cls,
        setpoint: Sequence[float],
        q0: Sequence[float] | float = 0.0,
        *,
        tau_max: Sequence[float] | None = None,
        robot: str = "rotradi3",
        k_pu: Sequence[float] | float = ROTRADI_K_PU,
        fraction: float = 0.8,
        **kwargs: Any,
    ) -> VariableGainParams:
        """Build a record whose ``a``, ``b`` follow §6.1 (eqs. 31–32).

        Parameters
        ----------
        setpoint : sequence of float
            Desired position ``q_d``, rad.
        q0 : sequence of float or float, optional
            Initial position, rad.
        tau_max : sequence of float, optional
            Actuator limits, N m; default the Rotradi limits for ``robot="rotradi3"``,
            otherwise ``robot_models.model.load_robot(robot).tau_max``.
        robot : str, optional
            Robot name stored in the record (gravity term).
        k_pu : sequence of float or float, optional
            Upper bound of ``k_pi``, N m/rad.
        fraction : float, optional
            Fraction of ``tau_max`` at the initial error (0.8).
        **kwargs
            Other fields (``c``, ``d``, ``gravity_scale``, ...).

        Returns
        -------
        VariableGainParams
            Instance of ``cls``.
        """
        n = len(setpoint)
        if tau_max is None:
            if robot == "rotradi3":
                tau_max = ROTRADI_TAU_MAX
            else:
                from robot_models.model import load_robot

                tau_max = tuple(float(t) for t in load_robot(robot).tau_max)
        a, b = design_exponential_gain(setpoint, q0, tau_max, k_pu, fraction, cls.SHAPE)
        return cls(n=n, a=tuple(a.tolist()), b=tuple(b.tolist()), robot=robot, **kwargs)

    @classmethod
    def default(cls, n: int = 3, robot: str | None = None) -> VariableGainParams:
        """Documented defaults: the §6.1/§6.2 design for Rotradi (``n = 3``).

        Raises
        ------
        ParameterError
            For ``n != 3`` (the paper gives no design for other arms; use
            :meth:`designed`).
        """
        if n != 3 or robot not in (None, "rotradi3"):
            raise ParameterError(
                f"{cls.__name__}.default has documented defaults only for n=3, "
                f"robot='rotradi3'; got n={n!r}, robot={robot!r} (use {cls.__name__}.designed)"
            )
        return cls.designed(ROTRADI_SETPOINT, 0.0, tau_max=ROTRADI_TAU_MAX, robot="rotradi3")


@dataclass(frozen=True)
class PdvParams(VariableGainParams):
    """PD with variable gains (eq. 4)."""

    SHAPE: ClassVar[str] = "pd"


@dataclass(frozen=True)
class SinhvParams(VariableGainParams):
    """SINH regulator with variable gains (eq. 7)."""

    SHAPE: ClassVar[str] = "sinh"
    GAIN_UNITS: ClassVar[tuple[str, str]] = ("N.m", "N.m.s/rad")  # k_p multiplies sinh(e)


class VariableGainLaw(ControlLaw):
    """``tau = K_p(q~) f(q~) - K_v(dq) dq + g(q)`` (eqs. 4/7, 30, 33).

    Parameters
    ----------
    params : VariableGainParams
        PdvParams or SinhvParams (its ``SHAPE`` selects ``f``).
    gravity : callable, optional
        ``g(q)``; default :func:`make_gravity(params) <make_gravity>`.  A given
        callable is used as-is (``gravity_scale``/``payload`` are not applied).
    """

    name = "variable_gain"
    params_type: ClassVar[type] = VariableGainParams

    def __init__(self, params: VariableGainParams, gravity: GravityFn | None = None) -> None:
        if not isinstance(params, self.params_type):
            raise ParameterError(
                f"params must be a {self.params_type.__name__}; got {type(params).__name__}"
            )
        super().__init__(params)
        self._f: Callable[[np.ndarray], np.ndarray] = shape_function(params.SHAPE)
        self._a = np.array(params.a)
        self._b = np.array(params.b)
        # eq. (33) with |dq| in the unit of ``kv_speed_unit``: c_i |u dq_i| + d_i
        self._c = np.array(params.c) * KV_SPEED_FACTOR[params.kv_speed_unit]
        self._d = np.array(params.d)
        self._gravity = gravity if gravity is not None else make_gravity(params)
        self._attach_core(gravity)

    def _compute(
        self, q: np.ndarray, v: np.ndarray, qd: np.ndarray, dqd: np.ndarray, h: float
    ) -> LawOutput:
        e = qd - q
        kp = np.exp(-self._a * np.abs(e) + self._b)  # eq. (30)
        kv = self._c * np.abs(v) + self._d  # eq. (33), |dq| in kv_speed_unit
        g = evaluate_gravity(self._gravity, q, self.n)
        tau = kp * self._f(e) - kv * v + g  # eq. (4) / (7)
        return LawOutput(tau=tau, kp=kp, kv=kv)


class PdvLaw(VariableGainLaw):
    """PD with variable gains, eq. (4)."""

    name = "pdv"
    native_law = "pdv"
    params_type = PdvParams


class SinhvLaw(VariableGainLaw):
    """SINH regulator with variable gains, eq. (7)."""

    name = "sinhv"
    native_law = "sinhv"
    params_type = SinhvParams
