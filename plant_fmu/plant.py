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
of 4 substeps.  Cost per 2.5 ms step (cicese2, one core, see BENCHMARKS.md): with 4
substeps ~0.06 ms without friction and ~0.08 ms with all joints sliding (the unrolled
kernels of :mod:`plant_fmu.rk4_kernel`), about a quarter of that with 1; ~0.4 ms with one
joint stuck and the other sliding (the general path below), ~0.01 ms at rest under a
torque it held at the previous step.

Compiled core
-------------
When the library of ``plant_fmu/native/plant_core.cpp`` is available (built by
``vargain build``; ``VARGAIN_NATIVE=0`` disables it), :meth:`PlantCore.step` is one
native call doing all of the above, function by function as the Python code here,
with pinocchio's C++ ``aba``/``crba``/``nonLinearEffects``: bit-identical results
(``tests/plant_fmu/test_native_core.py``), about 4.5 µs per sliding step and 9 µs
per stick–slip step on cicese2 (docs/native.md, BENCHMARKS.md).  This Python code
stays the reference and runs wherever the library is missing.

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

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from plant_fmu.native_core import NativePlantCore
from plant_fmu.rk4_kernel import mode_kernel, moving_kernel
from robot_models.model import ROBOTS, RobotModel, load_robot, robot_dof
from vargain.errors import ParameterError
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

    Closed form for one or two free joints (the only cases for n <= 3 with a joint
    stuck), to keep the per-call overhead small.
    """
    if len(free) <= 2:  # in Python floats: the same IEEE operations as on numpy scalars
        acc = [0.0] * rhs.shape[0]
        m, r = M.tolist(), rhs.tolist()
        if len(free) == 1:
            i = free[0]
            acc[i] = r[i] / m[i][i]
        else:
            i, j = free
            a, c, d = m[i][i], m[i][j], m[j][j]
            det = a * d - c * c
            acc[i] = (d * r[i] - c * r[j]) / det
            acc[j] = (a * r[j] - c * r[i]) / det
        return np.array(acc)
    acc = np.zeros(rhs.shape[0])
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
        self.robot: RobotModel = load_robot(
            p.robot, payload=p.payload, friction_scale=p.friction_scale
        )
        self.n = self.robot.n
        n = self.n
        self._friction = p.friction
        self._fv = self.robot.viscous.copy() if p.friction else np.zeros(n)
        self._fc = self.robot.coulomb.copy() if p.friction else np.zeros(n)
        self._coulomb = bool(p.friction and np.any(self._fc > 0.0))
        self._viscous = bool(p.friction and np.any(self._fv > 0.0))
        counts = np.broadcast_to(np.asarray(p.encoder_counts_per_rev, dtype=float), (n,))
        self._resolution = 2.0 * math.pi / counts
        self._tau_max = self.robot.tau_max.copy()
        self._neg_tau_max = -self._tau_max
        self._tau_max_list = self._tau_max.tolist()
        self._fv_list = self._fv.tolist()
        self._fc_list = self._fc.tolist()
        self._aba = self.robot.forward_dynamics_function()
        self._crba, self._nle = self.robot.crba_nle_functions()
        self._buf_q, self._buf_v, self._buf_t = np.zeros(n), np.zeros(n), np.zeros(n)
        # substeps of the stick–slip path per substep of sliding motion (see step)
        self._refine = -(-_STICK_SUBSTEPS // p.substeps)
        self._kernel = moving_kernel(n, _V_STICK)
        self._smooth_kernel = moving_kernel(n, _V_STICK, coulomb=False, viscous=self._viscous)
        # The compiled twin of step (plant_fmu.native_core), None where unavailable or
        # disabled (VARGAIN_NATIVE=0): then the Python path below runs.
        self._native: NativePlantCore | None = NativePlantCore.create(
            self.robot, fv=self._fv, fc=self._fc, tau_max=self._tau_max,
            substeps=p.substeps, refine=self._refine, saturation=p.saturation,
            coulomb=self._coulomb, viscous=self._viscous,
        )  # fmt: skip
        self.reset()

    # ------------------------------------------------------------------ state
    def reset(self) -> None:
        """Return to ``q0``, ``dq0`` (zeros if ``None``), ``t = 0``, zero applied torque."""
        p = self.params
        self.q = np.zeros(self.n) if p.q0 is None else np.array(p.q0, dtype=float)
        self.dq = np.zeros(self.n) if p.dq0 is None else np.array(p.dq0, dtype=float)
        self.t = 0.0
        self.tau_applied = np.zeros(self.n)
        self._held_at: tuple[list[float], list[float]] | None = None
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

        Notes
        -----
        With the compiled core (:mod:`plant_fmu.native_core`) the whole step is one
        native call doing exactly what the Python path below does (bit-identical,
        ``tests/plant_fmu/test_native_core.py``).
        """
        native = self._native
        if native is not None:
            if not (
                type(tau) is np.ndarray
                and tau.dtype == _FLOAT
                and tau.shape == (self.n,)
                and type(h) is float
                and 0.0 < h < math.inf
            ):
                tau = self._check_vector("tau", tau)
                h = check_positive("h", h)
            state = native.step(self.q, self.dq, tau, h)
            if state is not None:
                self.q, self.dq, self.tau_applied = state
                self.t += h
                return
            # a torque entry is not finite: the checks below report it
        if (
            self._coulomb
            and type(tau) is np.ndarray
            and tau.dtype == _FLOAT
            and tau.shape == (self.n,)
            and type(h) is float
            and 0.0 < h < math.inf
        ):
            taus = tau.tolist()
            if math.isfinite(sum(taus)):  # else the checks below report the bad entry
                self._step_floats(taus, h)
                return
        tau_v = self._check_vector("tau", tau)
        h = check_positive("h", h)
        if self.params.saturation:  # clip to [-tau_max, tau_max] (two ufuncs: cheaper than clip)
            np.minimum(np.maximum(tau_v, self._neg_tau_max, out=tau_v), self._tau_max, out=tau_v)
        self.tau_applied = tau_v
        dt = h / self.params.substeps
        q, dq = self.q, self.dq
        if not self._coulomb:
            # the unrolled form of _rk4_smooth (bit-identical, see plant_fmu.rk4_kernel)
            _, qs, dqs = self._smooth_kernel(
                q.tolist(), dq.tolist(), tau_v.tolist(), dt, self.params.substeps,
                self._aba, self._buf_q, self._buf_v, self._buf_t, self._fv_list, self._fc_list,
            )  # fmt: skip
            q, dq = np.array(qs), np.array(dqs)
        else:
            q, dq = self._advance_stick_slip(q, dq, tau_v, dt)
        self.q, self.dq = q, dq
        self.t += h

    def _step_floats(self, taus: list[float], h: float) -> None:
        """:meth:`step` with friction for a checked torque list (the FMU's hot path).

        The same operations as the array path: the clip as ``maximum`` then
        ``minimum`` per joint (for finite values numpy's ufuncs pick the same
        operand), and :meth:`_advance_stick_slip` on the same state.
        """
        if self.params.saturation:
            clipped = []
            for x, hi in zip(taus, self._tau_max_list, strict=True):
                lo = -hi
                x = x if x >= lo else lo  # np.maximum(tau, -tau_max)
                clipped.append(x if x <= hi else hi)  # np.minimum(., tau_max)
            taus = clipped
        tau_v = np.array(taus)
        self.tau_applied = tau_v
        q, dq = self._advance_stick_slip(self.q, self.dq, tau_v, h / self.params.substeps)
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
        """One RK4 step of ``q'' = aba(q, q', tau - Fv q')`` (no Coulomb term).

        The readable numpy form of the smooth kernel :meth:`step` runs (and its
        test oracle, ``tests/plant_fmu/test_rk4_kernel.py``).
        """
        fd = self.robot.forward_dynamics
        if fv is None:
            a1 = fd(q, dq, tau)
            v2 = dq + 0.5 * dt * a1
            a2 = fd(q + 0.5 * dt * dq, v2, tau)
            v3 = dq + 0.5 * dt * a2
            a3 = fd(q + 0.5 * dt * v2, v3, tau)
            v4 = dq + dt * a3
            a4 = fd(q + dt * v3, v4, tau)
        else:
            a1 = fd(q, dq, tau - fv * dq)
            v2 = dq + 0.5 * dt * a1
            a2 = fd(q + 0.5 * dt * dq, v2, tau - fv * v2)
            v3 = dq + 0.5 * dt * a2
            a3 = fd(q + 0.5 * dt * v2, v3, tau - fv * v3)
            v4 = dq + dt * a3
            a4 = fd(q + dt * v3, v4, tau - fv * v4)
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
        stuck_list = stuck.tolist()
        held = [i for i in range(self.n) if stuck_list[i]]
        fc_list = self._fc_list
        while True:
            free = tuple(i for i in range(self.n) if not stuck_list[i])
            # holding torques f_S = tau_S - h_S - M_SF q''_F  (q''_S = 0)
            hold = rhs - M @ _solve_free(M, rhs - kin, free) if free else rhs
            hold_list = hold.tolist()
            worst, excess = -1, 0.0
            for i in held:
                e = abs(hold_list[i]) - fc_list[i]
                if e > excess:
                    worst, excess = i, e
            if worst < 0:
                if not friction:
                    return stuck, sgn, None
                torque = fv * dq + kin
                torque[held] = hold[held]
                return stuck, sgn, torque
            stuck[worst] = False
            stuck_list[worst] = False
            held.remove(worst)
            sgn[worst] = 1.0 if hold_list[worst] > 0.0 else -1.0
            kin[worst] = fc[worst] * sgn[worst]
            if not held:
                return stuck, sgn, fv * dq + kin if friction else None

    def _select_mode_floats(
        self, q: np.ndarray, dq: np.ndarray, tau: np.ndarray
    ) -> tuple[list[bool], list[float]]:
        """:meth:`_select_mode` with ``friction=False``, as lists (the substep's hot path).

        Element for element the same operations (only ``M @ a`` stays a numpy
        product, as there); ``dq`` is snapped in place the same way.  Returns the
        stuck flags and the Coulomb directions.
        """
        dql = dq.tolist()
        st = [abs(v) <= _V_STICK for v in dql]
        if not any(st):  # np.sign of a nonzero (or NaN) velocity
            return st, [1.0 if v > 0.0 else -1.0 if v < 0.0 else v for v in dql]
        for i, s in enumerate(st):
            if s:
                dq[i] = 0.0
                dql[i] = 0.0
        sg = [1.0 if v > 0.0 else -1.0 if v < 0.0 else v for v in dql]  # np.sign, 0 when stuck
        fc_list = self._fc_list
        kin = [c * s for c, s in zip(fc_list, sg, strict=True)]
        robot = self.robot
        M = robot.mass_matrix(q)
        h = robot.nonlinear_effects(q, dq).tolist()
        # tau - h - Fv q' (the viscous term vanishes on stuck joints)
        rhs = [
            (t - hh) - f * v
            for t, hh, f, v in zip(tau.tolist(), h, self._fv_list, dql, strict=True)
        ]
        n = self.n
        held = [i for i in range(n) if st[i]]
        while True:
            free = tuple(i for i in range(n) if not st[i])
            if free:
                # holding torques f_S = tau_S - h_S - M_SF q''_F  (q''_S = 0)
                r = np.array([a - k for a, k in zip(rhs, kin, strict=True)])
                m_acc = (M @ _solve_free(M, r, free)).tolist()
                hold = [a - b for a, b in zip(rhs, m_acc, strict=True)]
            else:
                hold = rhs
            worst, excess = -1, 0.0
            for i in held:
                e = abs(hold[i]) - fc_list[i]
                if e > excess:
                    worst, excess = i, e
            if worst < 0:
                return st, sg
            st[worst] = False
            held.remove(worst)
            sg[worst] = 1.0 if hold[worst] > 0.0 else -1.0
            kin[worst] = fc_list[worst] * sg[worst]
            if not held:
                return st, sg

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
        """One RK4 step in a frozen mode; stuck joints stay exactly where they are.

        With a joint stuck this runs the unrolled kernel of
        :func:`plant_fmu.rk4_kernel.mode_kernel`, the same arithmetic as
        :meth:`_rk4_mode_reference` (bit-identical, tested).
        """
        if not stuck.any():
            return self._rk4_mode_reference(q, dq, tau, dt, stuck, kin)
        free = tuple(i for i in range(self.n) if not stuck[i])
        kernel = mode_kernel(self.n, free)
        q_new, dq_new = kernel(
            q.tolist(), dq.tolist(), tau.tolist(), dt, kin.tolist(),
            self._crba, self._nle, self._buf_q, self._buf_v, self._fv_list,
        )  # fmt: skip
        return np.array(q_new), np.array(dq_new)

    def _rk4_mode_reference(
        self,
        q: np.ndarray,
        dq: np.ndarray,
        tau: np.ndarray,
        dt: float,
        stuck: np.ndarray,
        kin: np.ndarray,
    ) -> tuple[np.ndarray, np.ndarray]:
        """One RK4 step in a frozen mode, in numpy (the readable form; test oracle)."""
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
        if any_stuck:
            # the increments are exactly zero already; make it explicit
            q_new[stuck] = q[stuck]
            dq_new[stuck] = 0.0
        return q_new, dq_new

    def _advance_stick_slip(
        self, q: np.ndarray, dq: np.ndarray, tau: np.ndarray, dt: float
    ) -> tuple[np.ndarray, np.ndarray]:
        """All ``substeps`` substeps of one communication step (steps 1–3).

        Substeps in which every joint slides throughout run in the unrolled kernel
        of :mod:`plant_fmu.rk4_kernel` (the same arithmetic as the general path, so
        bit-identical); the others take :meth:`_substep_stick_slip`.
        """
        count = self.params.substeps
        refine = self._refine
        kernel, aba, fv, fc = self._kernel, self._aba, self._fv_list, self._fc_list
        bq, bv, bt = self._buf_q, self._buf_v, self._buf_t
        qs, dqs, taus = q.tolist(), dq.tolist(), tau.tolist()
        if self._held_at is not None and not any(dqs) and self._held_at == (qs, taus):
            # At rest where the last step was held under the same torque: the result
            # is a pure function of (q, q' = 0, tau), so it is held again.
            return q, np.zeros(self.n)
        while True:
            done, qs, dqs = kernel(qs, dqs, taus, dt, count, aba, bq, bv, bt, fv, fc)
            q, dq = np.array(qs), np.array(dqs)
            count -= done
            if count == 0:
                return q, dq
            if refine > 1:
                # a joint is at rest or stops: the rest of the step in substeps of at
                # most h / _STICK_SUBSTEPS, so mode selection (release tests) runs as
                # often as with the previous default (exact halving: dt / 2**k)
                dt, count, refine = dt / refine, count * refine, 1
            q, dq, held = self._substep_stick_slip(q, dq, tau, dt)
            count -= 1
            if held:
                # every joint held for a whole substep; the next substeps start from
                # the same q, q' = 0 and tau, so they would hold too
                self._held_at = (q.tolist(), taus)
                return q, dq
            if count == 0:
                return q, dq
            qs, dqs = q.tolist(), dq.tolist()

    def _substep_stick_slip(
        self, q: np.ndarray, dq: np.ndarray, tau: np.ndarray, dt: float
    ) -> tuple[np.ndarray, np.ndarray, bool]:
        """One substep with mode selection and stop events (steps 1–3).

        Returns the new ``q``, ``q'`` and whether every joint was held throughout (the
        state is then exactly unchanged).
        """
        dq = dq.copy()
        remaining = dt
        n = self.n
        for _ in range(2 * n + 2):
            st, sg = self._select_mode_floats(q, dq, tau)
            if all(st):
                return q, dq, remaining == dt  # everything held: state exactly unchanged
            # The rest of the substep in floats, element for element the array
            # expressions of _rk4_mode and of the event tests (kin = Fc sgn,
            # moving = q' != 0, phi1 = sgn q'1), which the event path gets as arrays.
            dql = dq.tolist()
            moving = [v != 0.0 for v in dql]  # free joints already in motion (not just released)
            if any(st):  # frozen mode with a joint stuck: the unrolled kernel
                free = tuple(i for i in range(n) if not st[i])
                kin_l = [c * s for c, s in zip(self._fc_list, sg, strict=True)]
                q1l, dq1l = mode_kernel(n, free)(
                    q.tolist(), dql, tau.tolist(), remaining, kin_l,
                    self._crba, self._nle, self._buf_q, self._buf_v, self._fv_list,
                )  # fmt: skip
            else:
                stuck, sgn = np.array(st), np.array(sg)
                q1, dq1 = self._rk4_mode_reference(q, dq, tau, remaining, stuck, self._fc * sgn)
                q1l, dq1l = q1.tolist(), dq1.tolist()
            phi1 = [s * v for s, v in zip(sg, dq1l, strict=True)]
            if not any(m and p <= 0.0 for m, p in zip(moving, phi1, strict=True)):
                # a just-released joint moving against its release direction is stopped
                dq1l = [
                    0.0 if not (s or m) and p <= 0.0 else v
                    for s, m, p, v in zip(st, moving, phi1, dq1l, strict=True)
                ]
                return np.array(q1l), np.array(dq1l), False
            # A moving joint stops inside the interval: locate the first stop.
            stuck, sgn = np.array(st), np.array(sg)
            kin = self._fc * sgn
            theta, q, dq = self._locate_stop(
                q, dq, tau, remaining, stuck, kin, sgn, np.array(moving), np.array(phi1)
            )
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
