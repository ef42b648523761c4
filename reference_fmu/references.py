"""Joint-space reference trajectories for the vargain experiments.

Every reference implements the small :class:`Reference` protocol::

    qd, dqd, ddqd = ref.evaluate(t)      # numpy arrays of shape (n,)

and is built from a frozen, validated parameter dataclass.  Use
:func:`make_reference` to build one by name (``"table3"``, ``"setpoint"``,
``"circle"``).

References
----------
Table3Trajectory
    The SOF-PD paper's tracking trajectory (Salas, Llama, Santibanez 2013,
    section 4.2, Table 3) for the 2-DOF ``cicese2`` arm::

        q_di(t) = a_i + b_i [1 - exp(-beta_i t^3)] + c_i [1 - exp(-beta_i t^3)] sin(omega_i t)

    with analytic first and second derivatives.

    **Trajectory maxima.**  The paper prints ``||qd_dot||_M = 0.3985 rad/s``
    and ``||qd_ddot||_M = 0.6012 rad/s^2``.  Checked definitions (see
    :meth:`Table3Trajectory.maxima` and ``docs/stability.md``):

    =====================================================  ===========  ============
    definition                                             max |q̇d|     max |q̈d|
    =====================================================  ===========  ============
    Euclidean norm ``max_t ||v(t)||_2``                    0.5415       0.9350
    sup norm ``max_t max_i |v_i(t)|`` (any horizon >= 2s)  **0.3985**   0.6931
    signed maximum ``max_t max_i v_i(t)``                  **0.3985**   **0.6012**
    =====================================================  ===========  ============

    ``0.3985`` is the peak of ``|q̇d2|`` at ``t = 1.136 s`` (sup norm and
    signed maximum agree).  ``0.6012`` is *not* the sup of ``|q̈d|``: it is
    the first, positive, peak of ``q̈d2`` at ``t = 0.700 s``; the larger
    negative peak ``q̈d2(1.607 s) = -0.6931`` is missed.  The paper's number
    is reproduced by the *signed* maximum (max without absolute value) over
    any horizon, or by the sup norm over a horizon ``T`` that ends before
    ``|q̈d2|`` climbs back to 0.6012 on its way to the second peak (the
    interval is reported by :func:`table3_horizons_reproducing_paper`).  Read
    with the usual definition ``sup_t ||q̈d(t)||`` (sup or Euclidean norm)
    the paper's value is too small.  The default of :meth:`maxima` is the sup
    (infinity) norm with absolute values; the signed variant is the named
    alternative ``definition="signed"``.

ConstantSetpoint
    A constant joint set-point (regulation; used by the SINH/PDv paper).

CartesianCircle
    The SINH paper's circle task for the 3-DOF ``rotradi3`` arm (section 7,
    Figure 17): radius 0.20 m, centre (0.3, -0.3) m in the vertical plane of
    shoulder and elbow, coordinates ``(x, z)`` from the shoulder axis, one
    turn in 20 s, base held at its set-point.  Joint references come from
    analytic 2-link inverse kinematics (``l1 = l2 = 0.45`` m) with the
    convention of ``robots.md``: ``q2`` from the downward vertical, ``q3``
    relative to link 2::

        x =  l1 sin q2 + l2 sin(q2 + q3)
        z = -l1 cos q2 - l2 cos(q2 + q3)

    The circle point at circle time ``s`` is
    ``(xc + R cos(theta0 + w s), zc + R sin(theta0 + w s))`` with
    ``w = +-2 pi / period`` (``direction`` = ``"ccw"`` / ``"cw"`` seen with x
    to the right and z up).  With the default ``phase = 0`` the circle starts
    at its right-most point ``(0.5, -0.3)`` m.

    The robot starting at ``q = 0`` (arm hanging straight down, tip at
    ``(0, -0.9)`` m) is far from any point of the circle: a pure circle
    reference starts with a position offset of about ``(0.5, 0.6)`` m in
    ``(x, z)`` (joint offset ``q2 ≈ 0.164 rad``, ``q3 ≈ 1.732 rad`` elbow-down
    for the default phase).  The optional ``approach_time`` (s) adds an
    approach segment: a joint-space quintic from ``q_start`` that arrives at
    the circle's first point with the circle's own joint velocity and
    acceleration, so the reference is C2-continuous; the circle clock starts
    at ``t = approach_time``.  The SINH paper does not say how its robot
    reached the circle.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Literal, Protocol, runtime_checkable

import numpy as np

from reference_fmu import circle_native, table3_native
from vargain.errors import ParameterError
from vargain.validation import as_vector, check_finite, check_positive

__all__ = [
    "CartesianCircle",
    "CircleParams",
    "ConstantSetpoint",
    "Reference",
    "SetpointParams",
    "Table3Params",
    "Table3Trajectory",
    "TrajectoryMaxima",
    "make_reference",
    "planar_fk",
    "planar_ik",
    "planar_jacobian",
    "table3_horizons_reproducing_paper",
    "REFERENCE_KINDS",
]

ArrayLike = float | Sequence[float] | np.ndarray


@runtime_checkable
class Reference(Protocol):
    """Protocol shared by every reference.

    Attributes
    ----------
    n : int
        Number of joints.
    """

    n: int

    def evaluate(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Return ``(qd, dqd, ddqd)`` at time ``t`` (s), each of shape ``(n,)``."""
        ...


def _check_time(t: float) -> float:
    return check_finite("t", t)


# ---------------------------------------------------------------------------
# Table 3 trajectory (SOF-PD paper, section 4.2)
# ---------------------------------------------------------------------------


@dataclass(frozen=True)
class Table3Params:
    """Coefficients of the SOF-PD paper's Table 3 (defaults are the paper's).

    Parameters
    ----------
    a, b, c : tuple of float
        Offsets and amplitudes, rad.
    omega : tuple of float
        Angular frequencies, rad/s (> 0).
    beta : tuple of float
        Onset rates of ``1 - exp(-beta t^3)``, 1/s^3 (> 0).
    """

    a: tuple[float, ...] = (0.7854, 0.0872)
    b: tuple[float, ...] = (0.2, 0.2)
    c: tuple[float, ...] = (0.17, 0.2)
    omega: tuple[float, ...] = (1.0, 1.0)
    beta: tuple[float, ...] = (0.5, 0.5)

    def __post_init__(self) -> None:
        n = len(np.atleast_1d(np.asarray(self.a, dtype=float)))
        if n < 1:
            raise ParameterError("a must have at least one entry; got a=()")
        for name in ("a", "b", "c", "omega", "beta"):
            vec = as_vector(name, getattr(self, name), n)
            object.__setattr__(self, name, tuple(float(v) for v in vec))
        for name in ("omega", "beta"):
            for i, v in enumerate(getattr(self, name)):
                if not v > 0:
                    raise ParameterError(
                        f"{name} must be > 0 for every joint; got {name}[{i + 1}]={v:g}"
                    )

    @property
    def n(self) -> int:
        """Number of joints."""
        return len(self.a)


@dataclass(frozen=True)
class TrajectoryMaxima:
    """Maxima of a trajectory's velocity and acceleration over a horizon.

    Attributes
    ----------
    dqd_max, ddqd_max : float
        ``||q̇d||_M`` (rad/s) and ``||q̈d||_M`` (rad/s^2) under ``definition``.
    t_dqd, t_ddqd : float
        Times (s) at which they are attained.
    definition : str
        ``"sup"`` (max over joints of the absolute value), ``"euclidean"``
        (2-norm of the vector) or ``"signed"`` (max over joints of the signed
        value, no absolute value).
    horizon : float
        Horizon ``T`` (s) of ``[0, T]``.
    """

    dqd_max: float
    ddqd_max: float
    t_dqd: float
    t_ddqd: float
    definition: str
    horizon: float

    def to_dict(self) -> dict[str, float | str]:
        """Return a JSON-ready dictionary."""
        return {
            "dqd_M": self.dqd_max,
            "ddqd_M": self.ddqd_max,
            "t_dqd": self.t_dqd,
            "t_ddqd": self.t_ddqd,
            "definition": self.definition,
            "horizon": self.horizon,
        }


MaximaDefinition = Literal["sup", "euclidean", "signed"]
_MAXIMA_DEFINITIONS = ("sup", "euclidean", "signed")


def _reduce(values: np.ndarray, definition: str) -> np.ndarray:
    """Reduce ``(m, n)`` samples to ``(m,)`` scalars according to ``definition``."""
    if definition == "sup":
        return np.max(np.abs(values), axis=-1)
    if definition == "euclidean":
        return np.linalg.norm(values, axis=-1)
    if definition == "signed":
        return np.max(values, axis=-1)
    raise ParameterError(
        f"definition must be one of {', '.join(_MAXIMA_DEFINITIONS)}; got definition={definition!r}"
    )


def _maximize(
    f: Callable[[np.ndarray], np.ndarray], horizon: float, samples: int
) -> tuple[float, float]:
    """Maximise a scalar function of time on ``[0, horizon]``: dense grid + Brent refinement."""
    t = np.linspace(0.0, horizon, samples)
    y = f(t)
    k = int(np.argmax(y))
    best_t, best_y = float(t[k]), float(y[k])
    lo = t[max(k - 1, 0)]
    hi = t[min(k + 1, samples - 1)]
    if hi > lo:
        from scipy.optimize import minimize_scalar  # lazy: keeps FMU instantiation fast

        res = minimize_scalar(
            lambda s: -float(f(np.array([s]))[0]),
            bounds=(float(lo), float(hi)),
            method="bounded",
            options={"xatol": 1e-12},
        )
        if -res.fun > best_y:
            best_t, best_y = float(res.x), float(-res.fun)
    return best_t, best_y


_POWERS_3_4 = np.array([3.0, 4.0])


class Table3Trajectory:
    """SOF-PD paper's desired trajectory (section 4.2, Table 3).

    Parameters
    ----------
    params : Table3Params, optional
        Coefficients; the paper's Table 3 by default.

    Notes
    -----
    With ``s(t) = 1 - exp(-beta t^3)``:
    ``s' = 3 beta t^2 e``, ``s'' = (6 beta t - 9 beta^2 t^4) e`` with
    ``e = exp(-beta t^3)``, and

    * ``q_d  = a + (b + c sin wt) s``
    * ``q̇_d = (b + c sin wt) s' + c w cos(wt) s``
    * ``q̈_d = (b + c sin wt) s'' + 2 c w cos(wt) s' - c w^2 sin(wt) s``

    Where the library compiled from ``native/table3_core.c`` is present (FMU
    builds ship it; ``VARGAIN_NATIVE=0`` disables it), :meth:`evaluate_lists`
    (and so :meth:`evaluate`) is one call of that core
    (:mod:`reference_fmu.table3_native`), the core the standalone FMU runs too;
    it takes exp, sin, cos and the powers of t from libm, and agrees with the
    Python below within a tested tolerance (docs/native.md).  The array
    methods (:meth:`position`, ...) stay in numpy.
    """

    def __init__(self, params: Table3Params | None = None) -> None:
        self.params = params if params is not None else Table3Params()
        p = self.params
        self.n = p.n
        self._a = np.asarray(p.a)
        self._b = np.asarray(p.b)
        self._c = np.asarray(p.c)
        self._w = np.asarray(p.omega)
        self._beta = np.asarray(p.beta)
        self._neg_beta = -self._beta
        # per-joint constant products of :meth:`evaluate`, the leading factors of
        # the expressions in _parts/velocity/acceleration (left to right)
        self._coeffs = tuple(
            (a, b, c, c * w, 2.0 * c * w, c * w**2, 3.0 * beta, 6.0 * beta, 9.0 * beta**2)
            for a, b, c, w, beta in zip(p.a, p.b, p.c, p.omega, p.beta, strict=True)
        )
        # the compiled evaluate_lists (None: the Python below runs it)
        self._core = (
            table3_native.Table3Core(self._coeffs, self._neg_beta, self._w)
            if table3_native.available()
            else None
        )

    @property
    def native(self) -> bool:
        """True if :meth:`evaluate_lists` runs in the compiled core (see the notes)."""
        return self._core is not None

    def _parts(self, t: ArrayLike) -> tuple[np.ndarray, ...]:
        tt = np.asarray(t, dtype=float)[..., None]
        e = np.exp(-self._beta * tt**3)
        s = 1.0 - e
        ds = 3.0 * self._beta * tt**2 * e
        dds = (6.0 * self._beta * tt - 9.0 * self._beta**2 * tt**4) * e
        sn = np.sin(self._w * tt)
        cs = np.cos(self._w * tt)
        return s, ds, dds, sn, cs

    def position(self, t: ArrayLike) -> np.ndarray:
        """Desired positions ``q_d(t)`` (rad); shape ``(..., n)`` for array ``t``."""
        s, _, _, sn, _ = self._parts(t)
        return self._a + (self._b + self._c * sn) * s

    def velocity(self, t: ArrayLike) -> np.ndarray:
        """Desired velocities ``q̇_d(t)`` (rad/s), analytic."""
        s, ds, _, sn, cs = self._parts(t)
        return (self._b + self._c * sn) * ds + self._c * self._w * cs * s

    def acceleration(self, t: ArrayLike) -> np.ndarray:
        """Desired accelerations ``q̈_d(t)`` (rad/s^2), analytic."""
        s, ds, dds, sn, cs = self._parts(t)
        w = self._w
        return (
            (self._b + self._c * sn) * dds + 2.0 * self._c * w * cs * ds - self._c * w**2 * sn * s
        )

    def evaluate(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Return ``(qd, dqd, ddqd)`` at time ``t`` (s).

        One pass over the shared parts, written per joint in plain floats (this
        runs every 2.5 ms sample); exp/sin/cos and the powers of t are the numpy
        evaluations of :meth:`_parts`, and the rest repeats its expressions in the
        same order, so the Python path's values equal those of :meth:`position`,
        :meth:`velocity` and :meth:`acceleration` to the bit.
        """
        qd, dqd, ddqd = self.evaluate_lists(t)
        return np.array(qd), np.array(dqd), np.array(ddqd)

    def evaluate_lists(self, t: float) -> tuple[list[float], list[float], list[float]]:
        """:meth:`evaluate` as lists of floats (the FMU's outputs; no array round trip)."""
        t = _check_time(t)
        core = self._core
        if core is not None:  # the same floats in one native call
            return core.evaluate_lists(t)
        t3, t4 = np.power(t, _POWERS_3_4).tolist()  # as tt**3, tt**4 (same numpy power)
        t2 = t * t  # numpy's tt**2 is the square t * t
        e = np.exp(self._neg_beta * t3).tolist()
        wt = self._w * t
        sn = np.sin(wt).tolist()
        cs = np.cos(wt).tolist()
        qd, dqd, ddqd = [], [], []
        for (a, b, c, cw, cw2x2, cw2, beta3, beta6, beta2x9), ei, sni, csi in zip(
            self._coeffs, e, sn, cs, strict=True
        ):
            s = 1.0 - ei
            ds = beta3 * t2 * ei  # 3.0 * beta * t2 * ei
            dds = (beta6 * t - beta2x9 * t4) * ei  # (6 beta t - 9 beta^2 t^4) e
            amp = b + c * sni
            qd.append(a + amp * s)
            dqd.append(amp * ds + cw * csi * s)
            ddqd.append(amp * dds + cw2x2 * csi * ds - cw2 * sni * s)
        return qd, dqd, ddqd

    def maxima(
        self,
        horizon: float = 30.0,
        definition: MaximaDefinition = "sup",
        samples: int = 200_001,
    ) -> TrajectoryMaxima:
        """Maxima ``||q̇d||_M`` and ``||q̈d||_M`` over ``t in [0, horizon]``.

        Dense sampling followed by bounded Brent refinement around the best
        sample.

        Parameters
        ----------
        horizon : float
            End of the time window, s (> 0).
        definition : {"sup", "euclidean", "signed"}
            ``"sup"``: ``max_t max_i |v_i(t)|`` (default); ``"euclidean"``:
            ``max_t ||v(t)||_2``; ``"signed"``: ``max_t max_i v_i(t)`` (the
            reading that reproduces the paper's 0.6012, see module docstring).
        samples : int
            Number of grid points.

        Returns
        -------
        TrajectoryMaxima
        """
        horizon = check_positive("horizon", horizon)
        _reduce(np.zeros((1, self.n)), definition)  # validates ``definition``
        tv, v = _maximize(lambda t: _reduce(self.velocity(t), definition), horizon, samples)
        ta, a = _maximize(lambda t: _reduce(self.acceleration(t), definition), horizon, samples)
        return TrajectoryMaxima(v, a, tv, ta, definition, horizon)


def table3_horizons_reproducing_paper(
    traj: Table3Trajectory | None = None, tol: float = 5e-5
) -> tuple[float, float]:
    """Horizons ``T`` for which the sup-norm maxima round to the paper's values.

    Returns the interval ``[T_lo, T_hi]`` of horizons for which
    ``max_{[0,T]} max_i |q̇di|`` rounds to 0.3985 and
    ``max_{[0,T]} max_i |q̈di|`` rounds to 0.6012 (within ``tol``).

    Parameters
    ----------
    traj : Table3Trajectory, optional
        Trajectory (the paper's by default).
    tol : float
        Half-width of the rounding window.

    Returns
    -------
    tuple of float
        ``(T_lo, T_hi)`` in seconds; ``(nan, nan)`` if no horizon works.
    """
    traj = traj if traj is not None else Table3Trajectory()
    t = np.linspace(0.0, 5.0, 500_001)
    v = np.maximum.accumulate(_reduce(traj.velocity(t), "sup"))
    a = np.maximum.accumulate(_reduce(traj.acceleration(t), "sup"))
    ok = (np.abs(v - 0.3985) <= tol) & (np.abs(a - 0.6012) <= tol)
    if not np.any(ok):
        return (math.nan, math.nan)
    idx = np.flatnonzero(ok)
    return float(t[idx[0]]), float(t[idx[-1]])


# ---------------------------------------------------------------------------
# Constant set-point
# ---------------------------------------------------------------------------


@dataclass(frozen=True)
class SetpointParams:
    """Parameters of :class:`ConstantSetpoint`.

    Parameters
    ----------
    qd : tuple of float
        Joint set-point, rad.
    """

    qd: tuple[float, ...]

    def __post_init__(self) -> None:
        arr = np.atleast_1d(np.asarray(self.qd, dtype=float))
        if arr.ndim != 1 or arr.size < 1:
            raise ParameterError(f"qd must be a non-empty vector; got qd={self.qd!r}")
        arr = as_vector("qd", arr, arr.size)
        object.__setattr__(self, "qd", tuple(float(v) for v in arr))


class ConstantSetpoint:
    """Constant joint set-point: ``(qd, 0, 0)`` at every time.

    Parameters
    ----------
    qd : sequence of float or SetpointParams
        Joint set-point, rad.
    """

    def __init__(self, qd: Sequence[float] | np.ndarray | SetpointParams) -> None:
        self.params = qd if isinstance(qd, SetpointParams) else SetpointParams(tuple(qd))
        self._qd = np.asarray(self.params.qd)
        self.n = self._qd.size

    def evaluate(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Return ``(qd, 0, 0)``."""
        _check_time(t)
        return self._qd.copy(), np.zeros(self.n), np.zeros(self.n)


# ---------------------------------------------------------------------------
# Planar 2-link kinematics (shoulder/elbow of rotradi3, cicese2 link lengths)
# ---------------------------------------------------------------------------


def planar_fk(q2: float, q3: float, l1: float = 0.45, l2: float = 0.45) -> np.ndarray:
    """Tip position ``(x, z)`` of the planar arm (robots.md convention)."""
    return np.array(
        [
            l1 * math.sin(q2) + l2 * math.sin(q2 + q3),
            -l1 * math.cos(q2) - l2 * math.cos(q2 + q3),
        ]
    )


def planar_jacobian(q2: float, q3: float, l1: float = 0.45, l2: float = 0.45) -> np.ndarray:
    """Jacobian ``d(x, z)/d(q2, q3)``."""
    c2, s2 = math.cos(q2), math.sin(q2)
    c23, s23 = math.cos(q2 + q3), math.sin(q2 + q3)
    return np.array([[l1 * c2 + l2 * c23, l2 * c23], [l1 * s2 + l2 * s23, l2 * s23]])


def _jacobian_dot(q2: float, q3: float, dq2: float, dq3: float, l1: float, l2: float) -> np.ndarray:
    c2, s2 = math.cos(q2), math.sin(q2)
    c23, s23 = math.cos(q2 + q3), math.sin(q2 + q3)
    w23 = dq2 + dq3
    return np.array(
        [
            [-l1 * s2 * dq2 - l2 * s23 * w23, -l2 * s23 * w23],
            [l1 * c2 * dq2 + l2 * c23 * w23, l2 * c23 * w23],
        ]
    )


def planar_ik(
    x: float,
    z: float,
    l1: float = 0.45,
    l2: float = 0.45,
    elbow: Literal["down", "up"] = "down",
) -> tuple[float, float]:
    """Analytic inverse kinematics of the planar 2-link arm.

    Parameters
    ----------
    x, z : float
        Tip position from the shoulder axis, m (z up).
    l1, l2 : float
        Link lengths, m.
    elbow : {"down", "up"}
        ``"down"`` picks ``q3 >= 0``, ``"up"`` picks ``q3 <= 0``.  For a tip
        with ``x > 0`` (the circle task) ``q3 >= 0`` puts the elbow below the
        shoulder-tip line, hence the name.

    Returns
    -------
    tuple of float
        ``(q2, q3)`` in rad.

    Raises
    ------
    ParameterError
        If the point is out of reach.
    """
    rho2 = x * x + z * z
    cos3 = (rho2 - l1 * l1 - l2 * l2) / (2.0 * l1 * l2)
    if not -1.0 <= cos3 <= 1.0:
        raise ParameterError(
            f"distance of (x, z) from the shoulder axis must be within reach"
            f" [{abs(l1 - l2):g}, {l1 + l2:g}] m; got distance={math.sqrt(rho2):g}"
        )
    q3 = math.acos(cos3)
    if elbow == "up":
        q3 = -q3
    elif elbow != "down":
        raise ParameterError(f"elbow must be 'down' or 'up'; got elbow={elbow!r}")
    phi = math.atan2(x, -z)  # direction of the tip from the downward vertical
    q2 = phi - math.atan2(l2 * math.sin(q3), l1 + l2 * math.cos(q3))
    return q2, q3


# ---------------------------------------------------------------------------
# Cartesian circle (SINH paper, section 7)
# ---------------------------------------------------------------------------


@dataclass(frozen=True)
class CircleParams:
    """Parameters of :class:`CartesianCircle` (defaults are the SINH paper's task).

    Parameters
    ----------
    radius : float
        Circle radius, m (paper: 0.20).
    center : tuple of float
        Centre ``(x, z)`` from the shoulder axis, m (paper: (0.3, -0.3)).
    period : float
        Time for one turn, s (paper: 20).
    phase : float
        Start angle ``theta0`` on the circle, rad; 0 = right-most point.
    direction : {"ccw", "cw"}
        Sense of travel, seen with x to the right and z up.
    elbow : {"down", "up"}
        IK branch, see :func:`planar_ik`.
    base : float
        Base (joint 1) set-point, rad, held constant.
    l1, l2 : float
        Link lengths, m (cicese2: 0.45, 0.45).
    approach_time : float
        Duration (s) of the optional C2 approach segment from ``q_start``;
        0 (default) disables it and the circle starts at ``t = 0``.
    q_start : tuple of float
        Start configuration of the approach (rad, 3 joints); default rest at 0.
    """

    radius: float = 0.2
    center: tuple[float, float] = (0.3, -0.3)
    period: float = 20.0
    phase: float = 0.0
    direction: str = "ccw"
    elbow: str = "down"
    base: float = 0.0
    l1: float = 0.45
    l2: float = 0.45
    approach_time: float = 0.0
    q_start: tuple[float, float, float] = field(default=(0.0, 0.0, 0.0))

    def __post_init__(self) -> None:
        check_positive("radius", self.radius)
        check_positive("period", self.period)
        check_finite("phase", self.phase)
        check_finite("base", self.base)
        check_positive("l1", self.l1)
        check_positive("l2", self.l2)
        check_positive("approach_time", self.approach_time, strict=False)
        c = as_vector("center", self.center, 2)
        object.__setattr__(self, "center", (float(c[0]), float(c[1])))
        qs = as_vector("q_start", self.q_start, 3)
        object.__setattr__(self, "q_start", tuple(float(v) for v in qs))
        if self.direction not in ("ccw", "cw"):
            raise ParameterError(
                f"direction must be 'ccw' or 'cw'; got direction={self.direction!r}"
            )
        if self.elbow not in ("down", "up"):
            raise ParameterError(f"elbow must be 'down' or 'up'; got elbow={self.elbow!r}")
        # whole circle must stay strictly inside the annulus of reach, away from singularities
        d = math.hypot(*self.center)
        inner, outer = abs(self.l1 - self.l2), self.l1 + self.l2
        if not d - self.radius > inner:
            raise ParameterError(
                f"|center| - radius must be > |l1 - l2| = {inner:g} m (circle within reach);"
                f" got |center| - radius={d - self.radius:g}"
            )
        if not d + self.radius < outer:
            raise ParameterError(
                f"|center| + radius must be < l1 + l2 = {outer:g} m (circle within reach);"
                f" got |center| + radius={d + self.radius:g}"
            )


class CartesianCircle:
    """Circle in the shoulder/elbow plane of ``rotradi3``, as joint references.

    Parameters
    ----------
    params : CircleParams, optional
        Circle parameters (the SINH paper's task by default).

    Notes
    -----
    Joint velocities are ``q̇ = J^{-1} ṗ`` and accelerations
    ``q̈ = J^{-1} (p̈ - J̇ q̇)`` with the analytic Jacobian of
    :func:`planar_jacobian`.  The base reference is constant (``params.base``)
    on the circle.  See the module docstring for the start point and the
    approach segment.

    Where the library compiled from ``native/circle_core.c`` is present (FMU
    builds ship it; ``VARGAIN_NATIVE=0`` disables it), :meth:`evaluate_lists`
    (and so :meth:`evaluate`) is one call of that core
    (:mod:`reference_fmu.circle_native`), the core the standalone FMU runs
    too; this Python is the readable reference and its test oracle.
    """

    n = 3

    def __init__(self, params: CircleParams | None = None) -> None:
        self.params = params if params is not None else CircleParams()
        p = self.params
        self._omega = (2.0 * math.pi / p.period) * (1.0 if p.direction == "ccw" else -1.0)
        self._approach: np.ndarray | None = None
        if p.approach_time > 0:
            q0, dq0, ddq0 = self._circle(0.0)
            self._approach = _quintic_coefficients(
                np.asarray(p.q_start), np.zeros(3), np.zeros(3), q0, dq0, ddq0, p.approach_time
            )
        # the compiled evaluate_lists (None: the Python below runs it)
        self._core = circle_native.CircleCore(p) if circle_native.available() else None

    @property
    def native(self) -> bool:
        """True if :meth:`evaluate_lists` runs in the compiled core (see the notes)."""
        return self._core is not None

    def cartesian(self, s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Tip position, velocity and acceleration ``(x, z)`` at circle time ``s``."""
        p = self.params
        th = p.phase + self._omega * s
        w = self._omega
        c, sn = math.cos(th), math.sin(th)
        pos = np.array([p.center[0] + p.radius * c, p.center[1] + p.radius * sn])
        vel = p.radius * w * np.array([-sn, c])
        acc = -p.radius * w * w * np.array([c, sn])
        return pos, vel, acc

    def _circle(self, s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        p = self.params
        pos, vel, acc = self.cartesian(s)
        q2, q3 = planar_ik(pos[0], pos[1], p.l1, p.l2, p.elbow)  # type: ignore[arg-type]
        J = planar_jacobian(q2, q3, p.l1, p.l2)
        dq = np.linalg.solve(J, vel)
        Jd = _jacobian_dot(q2, q3, dq[0], dq[1], p.l1, p.l2)
        ddq = np.linalg.solve(J, acc - Jd @ dq)
        return (
            np.array([p.base, q2, q3]),
            np.array([0.0, dq[0], dq[1]]),
            np.array([0.0, ddq[0], ddq[1]]),
        )

    def evaluate(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Return ``(qd, dqd, ddqd)`` (base, shoulder, elbow) at time ``t`` (s)."""
        if self._core is not None:
            qd, dqd, ddqd = self.evaluate_lists(t)
            return np.array(qd), np.array(dqd), np.array(ddqd)
        return self._evaluate_python(_check_time(t))

    def evaluate_lists(self, t: float) -> tuple[list[float], list[float], list[float]]:
        """:meth:`evaluate` as lists of floats (the FMU's outputs)."""
        t = _check_time(t)
        core = self._core
        if core is not None:
            out = core.evaluate_lists(t)
            if out is not None:
                return out
        qd, dqd, ddqd = self._evaluate_python(t)  # out of reach: the Python raises naming it
        return qd.tolist(), dqd.tolist(), ddqd.tolist()

    def _evaluate_python(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The readable reference of :meth:`evaluate` (``t`` checked)."""
        T = self.params.approach_time
        if self._approach is not None and t < T:
            return _quintic_eval(self._approach, max(t, 0.0))
        return self._circle(t - T)


def _quintic_coefficients(
    q0: np.ndarray,
    v0: np.ndarray,
    a0: np.ndarray,
    q1: np.ndarray,
    v1: np.ndarray,
    a1: np.ndarray,
    T: float,
) -> np.ndarray:
    """Coefficients ``c[k, j]`` of ``q_j(t) = sum_k c[k, j] t^k`` matching both end states."""
    A = np.array(
        [
            [1, 0, 0, 0, 0, 0],
            [0, 1, 0, 0, 0, 0],
            [0, 0, 2, 0, 0, 0],
            [1, T, T**2, T**3, T**4, T**5],
            [0, 1, 2 * T, 3 * T**2, 4 * T**3, 5 * T**4],
            [0, 0, 2, 6 * T, 12 * T**2, 20 * T**3],
        ],
        dtype=float,
    )
    rhs = np.vstack([q0, v0, a0, q1, v1, a1])
    return np.linalg.solve(A, rhs)


def _quintic_eval(c: np.ndarray, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    k = np.arange(6)
    pw = np.array([t**i for i in k])
    q = pw @ c
    dpw = np.array([i * t ** (i - 1) if i >= 1 else 0.0 for i in k])
    ddpw = np.array([i * (i - 1) * t ** (i - 2) if i >= 2 else 0.0 for i in k])
    return q, dpw @ c, ddpw @ c


# ---------------------------------------------------------------------------
# Factory
# ---------------------------------------------------------------------------

REFERENCE_KINDS = ("table3", "setpoint", "circle")


def make_reference(kind: str, **params: object) -> Reference:
    """Build a reference by name.

    Parameters
    ----------
    kind : {"table3", "setpoint", "circle"}
        Reference kind.
    **params
        Fields of :class:`Table3Params`, :class:`SetpointParams` (``qd``) or
        :class:`CircleParams`.

    Returns
    -------
    Reference

    Raises
    ------
    ParameterError
        Unknown kind or parameter, or a parameter out of range.
    """
    builders: dict[str, tuple[type, Callable[[object], Reference]]] = {
        "table3": (Table3Params, lambda p: Table3Trajectory(p)),  # type: ignore[arg-type]
        "setpoint": (SetpointParams, lambda p: ConstantSetpoint(p)),  # type: ignore[arg-type]
        "circle": (CircleParams, lambda p: CartesianCircle(p)),  # type: ignore[arg-type]
    }
    if kind not in builders:
        raise ParameterError(f"kind must be one of {', '.join(REFERENCE_KINDS)}; got kind={kind!r}")
    cls, build = builders[kind]
    try:
        record = cls(**params)
    except TypeError as exc:
        raise ParameterError(f"bad parameters for reference kind {kind!r}: {exc}") from None
    return build(record)
