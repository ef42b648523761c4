"""Plant core: robot dynamics with joint friction, actuator saturation and encoders.

Pure Python (numpy + pinocchio); the FMI wrapper lives elsewhere.  The plant integrates

    M(q) q'' + C(q, q') q' + g(q) + f = tau_applied                       (robots.md)

over one communication step ``[t, t + h)`` with the input torque held constant (zero-order
hold, as a 2.5 ms digital controller does), ``tau_applied = clip(tau, -tau_max, tau_max)``
when saturation is enabled, and ``f`` the joint friction below.

Integrator
----------
Fixed-step classical Runge–Kutta 4 with ``substeps`` equal substeps per communication step.
Measured against ``scipy.integrate.solve_ivp`` (DOP853, rtol = atol = 1e-12, piecewise over
each hold interval) on the closed-form cicese2 model, 5 s of random piecewise-constant
torques (uniform in ±30 N m, ±5 N m; joint speeds up to ~10 rad/s), friction off,
h = 2.5 ms (``tests/plant_fmu/test_plant.py::test_rk4_matches_solve_ivp``), the max joint
error over two torque sequences is 4.9e-8 rad with 1 substep, 3.0e-9 with 2 and 1.9e-10
with 4 (4th order: x16 per halving).  The default ``substeps=1`` meets the 1e-7 rad
requirement on that test (a harder motion than any experiment's: replaying each
experiment's applied torques open loop, 1 substep is within 2.2e-9 rad of 64 substeps
wherever 4 substeps are within 1e-11, see BENCHMARKS.md) at a quarter of the ``aba``
calls.  The stick–slip path does not follow ``substeps`` below 4: once a joint is at rest
or stops, the rest of the communication step runs in substeps of h / 4 (``_STICK_SUBSTEPS``),
so the release delay (below) stays at most 0.625 ms and the stick–slip results are those
of 4 substeps.

Compiled core
-------------
When the library of ``plant_fmu/native/plant_core.cpp`` is available (built by
``vargain build``; ``VARGAIN_NATIVE=0`` disables it), :meth:`PlantCore.step` is one
native call doing all of the above, function by function as the Python code here,
with pinocchio's C++ ``aba``/``crba``/``nonLinearEffects``; the standalone plant FMU
runs the same library (its C API: ``plant_fmu/native/plant_core.h``).  Both paths
agree within a tested tolerance (``tests/plant_fmu/test_native_core.py``: per step
from identical states within 1e-12 rad); the compiled one is much faster
(``benchmarks/bench_plant_core.py``).  This Python code is the readable reference,
the test oracle, and runs wherever the library is missing.

A step that gives a non-finite state (a blow-up: huge torques with saturation off,
say) raises :class:`~vargain.errors.SimulationError` and leaves the state as it was.

Joint friction
--------------
``f_i = Fv_i q'_i + Fc_i sign(q'_i)`` (robots.md).  The Coulomb term is a discontinuity:
a smooth ``Fc tanh(q'/eps)`` with a small ``eps`` makes the ODE stiff (its slope
``Fc/eps`` divided by the elbow inertia M22 ~ 0.1 kg m² must stay below ~2.8/dt for
explicit RK4, i.e. ``eps`` > ~4e-3 rad/s at dt = 0.625 ms) and with such a large ``eps`` a
joint under a torque below ``Fc`` creeps instead of sticking.  We therefore use a **Karnopp-type stick–slip switching model**,
evaluated at the start of every RK4 substep and at every stop event:

1. *Mode selection.*  A joint is *stuck* when its velocity is (numerically) zero
   (``|q'_i| <= 1e-12`` rad/s, snapped to exactly 0).  For the stuck set ``S`` the
   constrained dynamics are solved: ``q''_S = 0`` and, for the free set ``F``,
   ``M_FF q''_F = tau_F - h_F - f_F`` with ``h = C q' + g``.  The friction torque that
   holds each stuck joint is ``f_S = tau_S - h_S - M_SF q''_F``.  If some
   ``|f_i| > Fc_i`` the joint with the largest excess is released, with kinetic friction
   ``Fc_i sign(f_i)`` (opposing the motion the net torque produces), and the selection is
   repeated until every remaining stuck joint can be held.
2. *Integration.*  Within a substep the mode is frozen: stuck joints keep ``q'_i = 0`` and
   ``q''_i = 0`` exactly (so their position cannot drift or chatter), free joints use the
   fixed Coulomb sign of their direction of motion.  The right-hand side is therefore smooth
   inside the substep and RK4 keeps its order.  With no stuck joint the accelerations come
   from ``pinocchio.aba(q, q', tau - f)``; otherwise from CRBA + RNEA and the small solve.
3. *Stop events.*  If a moving joint's velocity would change sign within the substep, the
   instant it reaches zero is located (Illinois regula falsi on the RK4 map, velocity
   tolerance 1e-11 rad/s), the state is advanced to it, that velocity is set exactly to
   zero and the joint becomes stuck; mode selection and integration then resume for the
   rest of the substep (so a joint can stop and stick, or reverse, in the same substep).

The release test at the start of each substep means a stuck joint whose holding torque
exceeds ``Fc`` during a substep is released at the next substep (a delay below
h / max(substeps, 4) = 0.625 ms by default).  Releasing one joint at a time is the usual heuristic for the
coupled case; in the rare event that a just-released joint would move against its
release direction, its velocity is set to zero at the end of the substep.
With ``friction=False`` the plant is the pure rigid body (``pinocchio.aba``); with all
``Fc = 0`` (``friction_scale=0``) the smooth viscous model is used without any switching.

Encoders
--------
``q_measured`` is ``q`` rounded to the nearest encoder count (``2 pi / counts`` rad) when
quantization is enabled.  Rotradi: 1,024,000 counts/rev (SINH paper, Table 1).  cicese2:
the SOF-PD paper does not state its encoders; the arm uses the same Parker Compumotor
direct-drive family, so the same 1,024,000 counts/rev is the documented default
(configurable, also per joint).  Velocities are output unquantized.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from plant_fmu.native_core import NativePlantCore
from robot_models.model import ROBOTS, RobotModel, joint_parameters, load_robot, robot_dof
from vargain.errors import ParameterError, SimulationError
from vargain.validation import as_vector, check_int, check_positive

__all__ = ["PlantCore", "PlantParams", "DEFAULT_ENCODER_COUNTS"]

#: Encoder resolution, counts per revolution (Rotradi, SINH paper Table 1; assumed for
#: cicese2, see the module docstring).
DEFAULT_ENCODER_COUNTS = 1_024_000

_FLOAT = np.dtype(float)
_V_STICK = 1e-12  # |q'| below this (rad/s) counts as "at rest" for the stick test
_V_EVENT_TOL = 1e-11  # velocity tolerance of the stop-event location (rad/s)
_EVENT_ITER = 12  # max regula-falsi iterations per stop event
#: Least number of substeps per communication step in which the stick–slip path
#: (mode selection, release tests, stop events) runs once a joint is at rest or
#: stops: the release delay stays below h / 4 whatever ``substeps`` is.
_STICK_SUBSTEPS = 4


@dataclass(frozen=True)
class PlantParams:
    """Parameters of a :class:`PlantCore`.

    Parameters
    ----------
    robot : str
        ``"cicese2"`` or ``"rotradi3"``.
    substeps : int
        RK4 substeps per communication step while every joint slides (>= 1); once a
        joint is at rest or stops, the stick–slip path runs in substeps of at most
        h / 4 whatever this is.  Default 1: with h = 2.5 ms the integration error is
        4.9e-8 rad over 5 s of the test below the 1e-7 rad requirement (see the module
        docstring and BENCHMARKS.md).
    friction : bool
        Include joint friction (viscous + Coulomb, stick–slip model).
    saturation : bool
        Clip the input torque to ``±tau_max`` of the URDF.
    quantization : bool
        Quantize ``q_measured`` to encoder counts.
    encoder_counts_per_rev : int or tuple of int
        Encoder resolution, counts per revolution (>= 1), one value for all joints or
        one per joint.  Default 1,024,000 (Rotradi; assumed for cicese2).
    payload : float
        Point mass at the tip, kg (>= 0).
    friction_scale : float
        Factor (>= 0) on the URDF friction coefficients.
    q0, dq0 : tuple of float or None
        Initial joint positions (rad) and velocities (rad/s); ``None`` means zeros.
        Stored as tuples.

    Raises
    ------
    ParameterError
        On any invalid field; the message names the field and the allowed values.
    """

    robot: str = "cicese2"
    substeps: int = 1
    friction: bool = True
    saturation: bool = True
    quantization: bool = False
    encoder_counts_per_rev: int | tuple[int, ...] = DEFAULT_ENCODER_COUNTS
    payload: float = 0.0
    friction_scale: float = 1.0
    q0: tuple[float, ...] | None = None
    dq0: tuple[float, ...] | None = None

    def __post_init__(self) -> None:
        if self.robot not in ROBOTS:
            allowed = ", ".join(repr(r) for r in ROBOTS)
            raise ParameterError(f"robot must be one of {allowed}; got robot={self.robot!r}")
        n = robot_dof(self.robot)
        if isinstance(self.substeps, bool) or not isinstance(self.substeps, (int, np.integer)):
            raise ParameterError(
                f"substeps must be an integer >= 1; got substeps={self.substeps!r}"
            )
        object.__setattr__(self, "substeps", check_int("substeps", self.substeps, 1))
        for name in ("friction", "saturation", "quantization"):
            value = getattr(self, name)
            if not isinstance(value, (bool, np.bool_)):
                raise ParameterError(f"{name} must be True or False; got {name}={value!r}")
            object.__setattr__(self, name, bool(value))
        object.__setattr__(self, "encoder_counts_per_rev", self._check_counts(n))
        object.__setattr__(self, "payload", check_positive("payload", self.payload, strict=False))
        object.__setattr__(
            self,
            "friction_scale",
            check_positive("friction_scale", self.friction_scale, strict=False),
        )
        for name in ("q0", "dq0"):
            value = getattr(self, name)
            if value is not None:
                if np.ndim(value) == 0:
                    raise ParameterError(
                        f"{name} must have {n} entries (one per joint); got {name}={value!r}"
                    )
                object.__setattr__(self, name, tuple(float(v) for v in as_vector(name, value, n)))

    def _check_counts(self, n: int) -> int | tuple[int, ...]:
        value = self.encoder_counts_per_rev
        name = "encoder_counts_per_rev"
        if np.ndim(value) == 0:
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
                raise ParameterError(f"{name} must be an integer >= 1; got {name}={value!r}")
            return check_int(name, value, 1)
        items = tuple(value)  # type: ignore[arg-type]
        if len(items) != n:
            raise ParameterError(
                f"{name} must be an integer or have {n} entries (one per joint); "
                f"got {name}={value!r}"
            )
        out = []
        for v in items:
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)):
                raise ParameterError(f"{name} entries must be integers >= 1; got {name}={value!r}")
            out.append(check_int(name, v, 1))
        return tuple(out)


def _solve_free(M: np.ndarray, rhs: np.ndarray, free: tuple[int, ...]) -> np.ndarray:
    """Accelerations with the joints not in ``free`` locked: ``M_FF a_F = rhs_F``, ``a_S = 0``.

    One or two free joints (the cases with a joint stuck for n <= 3) by division and
    Cramer's rule, as the compiled core does; more by ``numpy.linalg.solve``.
    """
    acc = np.zeros(rhs.shape[0])
    if len(free) == 1:
        (i,) = free
        acc[i] = rhs[i] / M[i, i]
    elif len(free) == 2:
        i, j = free
        det = M[i, i] * M[j, j] - M[i, j] * M[i, j]
        acc[i] = (M[j, j] * rhs[i] - M[i, j] * rhs[j]) / det
        acc[j] = (M[i, i] * rhs[j] - M[i, j] * rhs[i]) / det
    else:
        idx = np.asarray(free)
        acc[idx] = np.linalg.solve(M[np.ix_(idx, idx)], rhs[idx])
    return acc


class PlantCore:
    """Robot plant integrated over zero-order-hold torque steps.

    Parameters
    ----------
    params : PlantParams, optional
        Defaults to ``PlantParams()`` (cicese2, friction and saturation on).

    Attributes
    ----------
    params : PlantParams
    robot : robot_models.model.RobotModel
        The rigid-body model (payload and friction scale applied).
    n : int
        Number of joints.
    t : float
        Simulated time since the last :meth:`reset`, s.
    q, dq : numpy.ndarray
        True joint positions (rad) and velocities (rad/s).  Treat as read only; use
        :meth:`set_state` to change them.
    tau_applied : numpy.ndarray
        Torque actually applied during the last step (after saturation), N m.
    stuck : numpy.ndarray of bool
        Joints held by static friction at the end of the last step.
    """

    def __init__(self, params: PlantParams | None = None) -> None:
        self.params = PlantParams() if params is None else params
        p = self.params
        # The pinocchio model (:attr:`robot`) is built when first used: the compiled
        # core steps without it (0.6 ms of every plant fmi2Reset otherwise).
        self.n = n = robot_dof(p.robot)
        tau_max, viscous, coulomb = joint_parameters(p.robot, friction_scale=p.friction_scale)
        self._friction = p.friction
        self._fv = viscous if p.friction else np.zeros(n)
        self._fc = coulomb if p.friction else np.zeros(n)
        self._coulomb = bool(p.friction and np.any(self._fc > 0.0))
        self._viscous = bool(p.friction and np.any(self._fv > 0.0))
        counts = np.broadcast_to(np.asarray(p.encoder_counts_per_rev, dtype=float), (n,))
        self._resolution = 2.0 * math.pi / counts
        self._tau_max = tau_max
        # substeps of the stick–slip path per substep of sliding motion (see step)
        self._refine = -(-_STICK_SUBSTEPS // p.substeps)
        # The compiled core (plant_fmu.native_core), None where unavailable or
        # disabled (VARGAIN_NATIVE=0): then the Python path below runs.
        self._native: NativePlantCore | None = NativePlantCore.create(p)
        self.reset()

    @functools.cached_property
    def robot(self) -> RobotModel:
        """The rigid-body model (payload and friction scale applied), built on first use."""
        p = self.params
        return load_robot(p.robot, payload=p.payload, friction_scale=p.friction_scale)

    # ------------------------------------------------------------------ state
    def reset(self) -> None:
        """Return to ``q0``, ``dq0`` (zeros if ``None``), ``t = 0``, zero applied torque."""
        p = self.params
        self.q = np.zeros(self.n) if p.q0 is None else np.array(p.q0, dtype=float)
        self.dq = np.zeros(self.n) if p.dq0 is None else np.array(p.dq0, dtype=float)
        self.t = 0.0
        self.tau_applied = np.zeros(self.n)
        self._held_at: tuple[np.ndarray, np.ndarray] | None = None
        if self._native is not None:
            self._native.reset()

    def set_state(self, q: Sequence[float] | np.ndarray, dq: Sequence[float] | np.ndarray) -> None:
        """Overwrite the joint state (time is kept).

        Parameters
        ----------
        q, dq : array_like, shape (n,)
            Joint positions (rad) and velocities (rad/s).

        Raises
        ------
        ParameterError
            Wrong size or non-finite values.
        """
        self.q = self._check_vector("q", q)
        self.dq = self._check_vector("dq", dq)

    @property
    def stuck(self) -> np.ndarray:
        """Joints held by static friction (bool per joint): with Coulomb friction the
        joints whose velocity is exactly zero (the integrator snaps a stopping or
        held joint's velocity to 0), else none.  Derived from :attr:`dq`."""
        if self._coulomb:
            return self.dq == 0.0
        return np.zeros(self.n, dtype=bool)

    @property
    def q_measured(self) -> np.ndarray:
        """Joint positions as read by the encoders, rad.

        Rounded to the nearest count (``2 pi / encoder_counts_per_rev``) when
        quantization is enabled, else equal to :attr:`q`.
        """
        if not self.params.quantization:
            return self.q.copy()
        res = self._resolution
        return np.round(self.q / res) * res

    @property
    def friction_torque(self) -> np.ndarray:
        """Friction torque ``f`` at the current state under :attr:`tau_applied`, N m.

        Moving joints: ``Fv q' + Fc sign(q')``; stuck joints: the static torque that holds
        them (``|f_i| <= Fc_i``); joints about to break away: ``±Fc``.
        """
        if not self._friction:
            return np.zeros(self.n)
        q, dq = self.q, self.dq.copy()
        if not self._coulomb:
            return self._fv * dq
        return self._select_mode(q, dq, self.tau_applied)[2]

    def total_energy(self) -> float:
        """Kinetic plus potential energy of the current state, J."""
        return self.robot.total_energy(self.q, self.dq)

    # ------------------------------------------------------------------ stepping
    def step(self, tau: Sequence[float] | np.ndarray, h: float) -> None:
        """Advance the plant from ``t`` to ``t + h`` with ``tau`` held constant.

        Parameters
        ----------
        tau : array_like, shape (n,)
            Commanded joint torques, N m (zero-order hold over the step).
        h : float
            Step length, s (finite, > 0).

        Raises
        ------
        ParameterError
            If ``tau`` has the wrong size or is not finite, or ``h`` is not finite > 0.
        SimulationError
            If the new state is not finite (nothing is changed).

        Notes
        -----
        With the compiled core (:mod:`plant_fmu.native_core`) the whole step is one
        native call doing what the Python path below does.
        """
        native = self._native
        if native is not None:
            if not (
                type(tau) is np.ndarray
                and tau.dtype == _FLOAT
                and tau.shape == (self.n,)
                and type(h) is float
            ):
                tau = self._check_vector("tau", tau)
                h = check_positive("h", h)
            try:
                state = native.step(self.q, self.dq, tau, h)
            except SimulationError as exc:  # the core's message, with the time here
                raise SimulationError(str(exc), variable="q", time=self.t) from None
            if state is not None:
                self.q, self.dq, self.tau_applied = state
                self.t += h
                return
            # a torque entry is not finite or h not > 0: the checks below report it
        tau_v = self._check_vector("tau", tau)
        h = check_positive("h", h)
        if self.params.saturation:
            tau_v = np.clip(tau_v, -self._tau_max, self._tau_max)
        dt = h / self.params.substeps
        q, dq = self.q, self.dq
        held_at = None
        if not self._coulomb:
            fv = self._fv if self._viscous else None
            for _ in range(self.params.substeps):
                q, dq = self._rk4_smooth(q, dq, tau_v, dt, fv)
        else:
            q, dq, held_at = self._advance_stick_slip(q, dq, tau_v, dt)
        if not (np.isfinite(q).all() and np.isfinite(dq).all()):
            i = int(np.flatnonzero(~(np.isfinite(q) & np.isfinite(dq)))[0])
            raise SimulationError(
                f"the plant state is not finite after the step from t={self.t!r} with h={h:g}: "
                f"q[{i + 1}]={q[i]:g}, dq[{i + 1}]={dq[i]:g} (tau[{i + 1}]={tau_v[i]:g}); "
                f"the state is kept at t={self.t!r}",
                variable="q",
                time=self.t,
            )
        if held_at is not None:
            self._held_at = held_at
        self.tau_applied = tau_v
        self.q, self.dq = q, dq
        self.t += h

    def _check_vector(self, name: str, value: Sequence[float] | np.ndarray) -> np.ndarray:
        if np.ndim(value) == 0:
            raise ParameterError(
                f"{name} must have {self.n} entries (one per joint); got {name}={value!r}"
            )
        return as_vector(name, value, self.n)

    # -------------------------------------------------------- smooth dynamics
    def _rk4_smooth(
        self,
        q: np.ndarray,
        dq: np.ndarray,
        tau: np.ndarray,
        dt: float,
        fv: np.ndarray | None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """One RK4 step of ``q'' = aba(q, q', tau - Fv q')`` (no Coulomb term;
        ``fv=None``: no viscous term either)."""
        fd = self.robot.forward_dynamics

        def acc(q: np.ndarray, v: np.ndarray) -> np.ndarray:
            return fd(q, v, tau if fv is None else tau - fv * v)

        a1 = acc(q, dq)
        v2 = dq + 0.5 * dt * a1
        a2 = acc(q + 0.5 * dt * dq, v2)
        v3 = dq + 0.5 * dt * a2
        a3 = acc(q + 0.5 * dt * v2, v3)
        v4 = dq + dt * a3
        a4 = acc(q + dt * v3, v4)
        s = dt / 6.0
        return q + s * (dq + 2.0 * v2 + 2.0 * v3 + v4), dq + s * (a1 + 2.0 * a2 + 2.0 * a3 + a4)

    # ------------------------------------------------------ stick–slip dynamics
    def _select_mode(
        self, q: np.ndarray, dq: np.ndarray, tau: np.ndarray, friction: bool = True
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
        """Karnopp mode selection (step 1 of the module docstring).

        ``dq`` is modified in place: velocities below ``_V_STICK`` are snapped to zero.
        With ``friction=False`` the friction torque is not formed (``None``): the
        integrator only needs the mode.

        Returns
        -------
        stuck : numpy.ndarray of bool
            Joints held by static friction.
        sgn : numpy.ndarray
            Coulomb direction of each free joint (±1; 0 for stuck joints).
        friction : numpy.ndarray or None
            Friction torque: kinetic for free joints, holding torque for stuck ones.
        """
        fv, fc = self._fv, self._fc
        stuck = np.abs(dq) <= _V_STICK
        if not stuck.any():
            sgn = np.sign(dq)
            return stuck, sgn, fv * dq + fc * sgn if friction else None
        dq[stuck] = 0.0
        sgn = np.sign(dq)
        kin = fc * sgn
        robot = self.robot
        M = robot.mass_matrix(q)
        # tau - h - Fv q' (the viscous term vanishes on stuck joints)
        rhs = tau - robot.nonlinear_effects(q, dq) - fv * dq
        held = [i for i in range(self.n) if stuck[i]]
        while True:
            free = tuple(i for i in range(self.n) if not stuck[i])
            # holding torques f_S = tau_S - h_S - M_SF q''_F  (q''_S = 0)
            hold = rhs - M @ _solve_free(M, rhs - kin, free) if free else rhs
            worst, excess = -1, 0.0
            for i in held:
                e = abs(hold[i]) - fc[i]
                if e > excess:
                    worst, excess = i, e
            if worst < 0:
                if not friction:
                    return stuck, sgn, None
                torque = fv * dq + kin
                torque[held] = hold[held]
                return stuck, sgn, torque
            # release the joint with the largest excess, kinetic friction against
            # the motion its net torque produces
            stuck[worst] = False
            held.remove(worst)
            sgn[worst] = 1.0 if hold[worst] > 0.0 else -1.0
            kin[worst] = fc[worst] * sgn[worst]
            if not held:
                return stuck, sgn, fv * dq + kin if friction else None

    def _accel_mode(
        self,
        q: np.ndarray,
        dq: np.ndarray,
        tau: np.ndarray,
        kin: np.ndarray,
        free: tuple[int, ...] | None,
    ) -> np.ndarray:
        """Accelerations in a frozen stick–slip mode (step 2 of the module docstring).

        ``kin = Fc * sgn`` is the frozen Coulomb torque of the free joints; ``free`` the
        indices of the free joints, or ``None`` when no joint is stuck.
        """
        robot = self.robot
        tau_net = tau - self._fv * dq - kin
        if free is None:
            return robot.forward_dynamics(q, dq, tau_net)
        rhs = tau_net - robot.nonlinear_effects(q, dq)
        return _solve_free(robot.mass_matrix(q), rhs, free)

    def _rk4_mode(
        self,
        q: np.ndarray,
        dq: np.ndarray,
        tau: np.ndarray,
        dt: float,
        stuck: np.ndarray,
        kin: np.ndarray,
    ) -> tuple[np.ndarray, np.ndarray]:
        """One RK4 step in a frozen mode; stuck joints stay exactly where they are."""
        if stuck.all():
            return q.copy(), np.zeros(self.n)
        any_stuck = bool(stuck.any())
        free = tuple(i for i in range(self.n) if not stuck[i]) if any_stuck else None
        acc = self._accel_mode
        a1 = acc(q, dq, tau, kin, free)
        v2 = dq + 0.5 * dt * a1
        a2 = acc(q + 0.5 * dt * dq, v2, tau, kin, free)
        v3 = dq + 0.5 * dt * a2
        a3 = acc(q + 0.5 * dt * v2, v3, tau, kin, free)
        v4 = dq + dt * a3
        a4 = acc(q + dt * v3, v4, tau, kin, free)
        s = dt / 6.0
        q_new = q + s * (dq + 2.0 * v2 + 2.0 * v3 + v4)
        dq_new = dq + s * (a1 + 2.0 * a2 + 2.0 * a3 + a4)
        # the increments of stuck joints are exactly zero already; make it explicit
        q_new[stuck] = q[stuck]
        dq_new[stuck] = 0.0
        return q_new, dq_new

    def _advance_stick_slip(
        self, q: np.ndarray, dq: np.ndarray, tau: np.ndarray, dt: float
    ) -> tuple[np.ndarray, np.ndarray, tuple[np.ndarray, np.ndarray] | None]:
        """All ``substeps`` substeps of one communication step (steps 1–3).

        A substep in which every joint slides throughout is a plain RK4 step with
        the Coulomb signs of the motion; once a joint is at rest or stops, the rest
        of the step runs :meth:`_substep_stick_slip` in substeps of at most
        h / ``_STICK_SUBSTEPS``.  Returns the new ``q``, ``q'`` and, when every
        joint was held for a whole substep, the ``(q, tau)`` it is held at (the
        shortcut of the next step, armed by the caller).
        """
        held_at = self._held_at
        if (
            held_at is not None
            and not dq.any()
            and np.array_equal(held_at[0], q)
            and np.array_equal(held_at[1], tau)
        ):
            # At rest where the last step was held under the same torque: the result
            # is a pure function of (q, q' = 0, tau), so it is held again.
            return q, np.zeros(self.n), None
        count, refine = self.params.substeps, self._refine
        not_stuck = np.zeros(self.n, dtype=bool)
        while count > 0:
            if (np.abs(dq) > _V_STICK).all():  # every joint sliding
                sgn = np.sign(dq)
                q1, dq1 = self._rk4_mode(q, dq, tau, dt, not_stuck, self._fc * sgn)
                if (sgn * dq1 > 0.0).all():  # ... throughout the substep
                    q, dq = q1, dq1
                    count -= 1
                    continue
            if refine > 1:
                # a joint is at rest or stops: the rest of the step in substeps of at
                # most h / _STICK_SUBSTEPS (exact halving: dt / 2**k)
                dt, count, refine = dt / refine, count * refine, 1
            q, dq, held = self._substep_stick_slip(q, dq, tau, dt)
            count -= 1
            if held:
                # every joint held for a whole substep; the next substeps start from
                # the same q, q' = 0 and tau, so they would hold too
                return q, dq, (q.copy(), tau.copy())
        return q, dq, None

    def _substep_stick_slip(
        self, q: np.ndarray, dq: np.ndarray, tau: np.ndarray, dt: float
    ) -> tuple[np.ndarray, np.ndarray, bool]:
        """One substep with mode selection and stop events (steps 1–3).

        Returns the new ``q``, ``q'`` and whether every joint was held throughout (the
        state is then exactly unchanged).
        """
        dq = dq.copy()
        remaining = dt
        for _ in range(2 * self.n + 2):
            stuck, sgn, _ = self._select_mode(q, dq, tau, friction=False)
            if stuck.all():
                return q, dq, remaining == dt  # everything held: state exactly unchanged
            moving = dq != 0.0  # free joints already in motion (not just released)
            kin = self._fc * sgn
            q1, dq1 = self._rk4_mode(q, dq, tau, remaining, stuck, kin)
            phi1 = sgn * dq1
            if not (moving & (phi1 <= 0.0)).any():
                # a just-released joint moving against its release direction is stopped
                dq1[~stuck & ~moving & (phi1 <= 0.0)] = 0.0
                return q1, dq1, False
            # A moving joint stops inside the interval: locate the first stop.
            theta, q, dq = self._locate_stop(q, dq, tau, remaining, stuck, kin, sgn, moving, phi1)
            remaining *= 1.0 - theta
            if remaining <= 0.0:
                return q, dq, False
        # Too many events in one substep (pathological): finish without event handling.
        stuck, sgn, _ = self._select_mode(q, dq, tau, friction=False)
        q1, dq1 = self._rk4_mode(q, dq, tau, remaining, stuck, self._fc * sgn)
        dq1[(~stuck) & (sgn * dq1 < 0.0)] = 0.0
        return q1, dq1, False

    def _locate_stop(
        self,
        q: np.ndarray,
        dq: np.ndarray,
        tau: np.ndarray,
        dt: float,
        stuck: np.ndarray,
        kin: np.ndarray,
        sgn: np.ndarray,
        moving: np.ndarray,
        phi1: np.ndarray,
    ) -> tuple[float, np.ndarray, np.ndarray]:
        """Find the fraction ``theta`` of ``dt`` at which the first moving joint stops.

        Illinois regula falsi on ``phi(theta) = min_i sgn_i q'_i(theta)`` over the moving
        joints, where ``q'(theta)`` is the RK4 map over ``theta dt`` in the frozen mode.
        Returns ``theta`` and the state there, with the stopped velocities set to 0.
        """
        a, fa = 0.0, float(np.min((sgn * dq)[moving]))
        b, fb = 1.0, float(np.min(phi1[moving]))
        side = 0
        theta = b
        for _ in range(_EVENT_ITER):
            theta = b - fb * (b - a) / (fb - fa)
            qt, dqt = self._rk4_mode(q, dq, tau, theta * dt, stuck, kin)
            ft = float(np.min((sgn * dqt)[moving]))
            if abs(ft) <= _V_EVENT_TOL:
                break
            if ft > 0.0:
                a, fa = theta, ft
                if side == 1:
                    fb *= 0.5
                side = 1
            else:
                b, fb = theta, ft
                if side == -1:
                    fa *= 0.5
                side = -1
        else:
            # not converged to tolerance: take the bracket end just past the stop
            theta = b
            qt, dqt = self._rk4_mode(q, dq, tau, theta * dt, stuck, kin)
        stop = moving & (sgn * dqt <= _V_EVENT_TOL)
        dqt[stop] = 0.0
        return theta, qt, dqt
