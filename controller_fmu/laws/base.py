"""Interface shared by all control-law cores.

The cores are pure Python/numpy: nothing here imports FMI or pythonfmu.  The FMI
adapter maps FMI variables onto the frozen parameter records generically, so every
record follows the same contract:

* fields are ``float``, ``int``, ``bool``, ``str``, per-joint ``tuple[float, ...]``
  of length ``n`` or 4x4 ``tuple[tuple[float, ...], ...]`` tables;
* ``n: int`` (number of joints) is the first field;
* every field carries ``metadata={"unit": ..., "description": ...}``;
* ``__post_init__`` validates and raises :class:`vargain.errors.ParameterError`
  naming the field;
* a classmethod ``default(n, robot=None)`` returns the documented defaults.

Every law offers ``reset()``, ``step(q, dq, qd, dqd, h) -> LawOutput``,
``get_state() -> dict`` and ``set_state(state)``.

Velocity source
---------------
Both papers estimated joint velocity by backward (Euler) differences of the
encoder position (SOF-PD paper §4.2: "joint velocities are estimated via the Euler
algorithm"; the SINH paper's platform is the same kind of encoder-only system).
Every law therefore has a ``velocity_source`` field in
``{"measured", "backward_difference"}`` whose default is
``"backward_difference"``, so that a co-simulation reproduces the papers' signal
path (including the velocity quantisation that motivated the small derivative
gains of Table 4).  ``"measured"`` uses the plant's ``dq`` directly (an ideal
tachometer), useful for studies that want to remove that effect.

At the first sample after construction or :meth:`reset` there is no previous
position; the backward difference then returns **zero** (the previous-position
memory is initialised with the first reading, exactly what a real-time loop that
primes its memory with the first encoder sample does; both papers start from
rest).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from controller_fmu.laws import laws_native
from vargain.errors import ParameterError
from vargain.validation import check_finite, check_int, check_positive

VELOCITY_SOURCES: tuple[str, ...] = ("measured", "backward_difference")
DEFAULT_VELOCITY_SOURCE = "backward_difference"


@dataclass(frozen=True)
class LawOutput:
    """Result of one control step.

    Attributes
    ----------
    tau : numpy.ndarray
        Commanded joint torques, N m, shape ``(n,)``.
    kp : numpy.ndarray
        Proportional gains used at this step (N m/rad), shape ``(n,)``.  For
        constant-gain laws the constants; for SINHv ``k_pi(q~_i)`` of eq. (30).
    kv : numpy.ndarray
        Derivative gains used at this step, shape ``(n,)``.
    """

    tau: np.ndarray
    kp: np.ndarray
    kv: np.ndarray


def param(default: Any, unit: str, description: str, *, kw_only: Any = dataclasses.MISSING) -> Any:
    """Return a dataclass field carrying the FMI ``unit`` and ``description``.

    Parameters
    ----------
    default : object
        Default value (immutable: float, int, bool, str or tuple).
    unit : str
        Unit string for the FMI model description, e.g. ``"N.m/rad"``.
    description : str
        Human-readable description, citing the paper equation/table.
    kw_only : bool
        Keyword-only field (to override a field of :class:`GravityFields`).

    Returns
    -------
    dataclasses.Field
        Field with ``metadata={"unit": unit, "description": description}``.
    """
    return dataclasses.field(
        default=default, metadata={"unit": unit, "description": description}, kw_only=kw_only
    )


def required(unit: str, description: str) -> Any:
    """Return a dataclass field without default, carrying unit and description."""
    return dataclasses.field(metadata={"unit": unit, "description": description})


def set_field(obj: object, name: str, value: object) -> None:
    """Assign ``value`` to field ``name`` of a frozen dataclass (for coercion)."""
    object.__setattr__(obj, name, value)


def check_n(n: int) -> int:
    """Validate the joint count ``n`` (an integer >= 1)."""
    return check_int("n", n, 1)


def coerce_vector(
    obj: object, name: str, n: int, *, nonneg: bool = False, positive: bool = False
) -> tuple[float, ...]:
    """Validate and coerce field ``name`` of ``obj`` to a length-``n`` float tuple.

    Parameters
    ----------
    obj : dataclass instance
        The (frozen) parameter record being validated.
    name : str
        Field name (used in error messages).
    n : int
        Required length.
    nonneg, positive : bool
        Require every entry ``>= 0`` / ``> 0``.

    Returns
    -------
    tuple of float
        The coerced value, also stored back on ``obj``.
    """
    value = getattr(obj, name)
    if isinstance(value, (str, bytes)):
        raise ParameterError(f"{name} must be a sequence of {n} numbers; got {name}={value!r}")
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise ParameterError(
            f"{name} must be a sequence of {n} numbers; got {name}={value!r}"
        ) from None
    if arr.ndim == 0:
        arr = np.full(n, float(arr))
    if arr.shape != (n,):
        raise ParameterError(f"{name} must have {n} entries (one per joint); got shape {arr.shape}")
    for i, v in enumerate(arr):
        jname = f"{name}[{i + 1}]"
        if positive:
            check_positive(jname, v)
        elif nonneg:
            check_positive(jname, v, strict=False)
        else:
            check_finite(jname, v)
    out = tuple(float(v) for v in arr)
    set_field(obj, name, out)
    return out


def check_choice(name: str, value: object, allowed: Sequence[str]) -> str:
    """Raise unless ``value`` is one of the ``allowed`` strings."""
    if not isinstance(value, str) or value not in allowed:
        raise ParameterError(
            f"{name} must be one of {', '.join(repr(a) for a in allowed)}; got {name}={value!r}"
        )
    return value


def check_bool(name: str, value: object) -> bool:
    """Raise unless ``value`` is a bool."""
    if not isinstance(value, (bool, np.bool_)):
        raise ParameterError(f"{name} must be a bool; got {name}={value!r}")
    return bool(value)


_FLOAT = np.dtype(float)


def check_input(name: str, value: object, n: int) -> np.ndarray:
    """Validate a per-joint input signal; return a float copy of shape ``(n,)``.

    Raises
    ------
    ParameterError
        If the shape is wrong or an entry is not finite; the message names the
        input and the (1-based) joint.
    """
    if (
        type(value) is np.ndarray
        and (value.dtype is _FLOAT or value.dtype == _FLOAT)
        and value.shape == (n,)
    ):
        arr = value.copy()  # the usual case: a float vector of the right size
    else:
        try:
            arr = np.array(value, dtype=float).reshape(-1)
        except (TypeError, ValueError):
            raise ParameterError(f"{name} must be {n} real numbers; got {name}={value!r}") from None
    # fast path: a NaN or inf entry makes the sum non-finite (so may an overflow,
    # which the entry-wise check below then clears)
    if arr.shape == (n,) and math.isfinite(sum(arr.tolist())):
        return arr
    if arr.shape != (n,):
        raise ParameterError(f"{name} must have {n} entries (one per joint); got {arr.size}")
    bad = ~np.isfinite(arr)
    if np.any(bad):
        i = int(np.argmax(bad))
        raise ParameterError(
            f"{name} must be finite; got {name}[{i + 1}]={float(arr[i])!r} (joint {i + 1})"
        )
    return arr


def check_period(h: object) -> float:
    """Validate the sample period ``h`` (finite, > 0) and return it as float."""
    return check_positive("h", h)  # type: ignore[arg-type]


def check_sample_period_matches(h: float, sample_period: float) -> None:
    """Raise unless ``h`` equals the configured ``sample_period`` (rel. tol. 1e-6)."""
    if not math.isclose(h, sample_period, rel_tol=1e-6, abs_tol=0.0):
        raise ParameterError(
            f"h must equal sample_period={sample_period:g} s for this law (its tuning "
            f"is per sample); got h={h:g}"
        )


def check_gravity_fields(obj: Any) -> None:
    """Validate the common ``robot``/``gravity_payload``/``gravity_scale`` fields."""
    robot = obj.robot
    if not isinstance(robot, str) or not robot:
        raise ParameterError(f"robot must be a non-empty string; got robot={robot!r}")
    check_positive("gravity_payload", obj.gravity_payload, strict=False)
    check_finite("gravity_scale", obj.gravity_scale)


@dataclasses.dataclass(frozen=True)
class LawFields:
    """The fields every law record shares: the joint count ``n`` (first, as
    the records' contract says) and where the joint velocity comes from.

    ``velocity_source`` is keyword-only, so a law's own positional fields
    follow ``n``.  Law records call :meth:`_check_shared` from their
    ``__post_init__``.
    """

    #: Units of the gains the law reports as ``kp`` and ``kv`` (the FMU's
    #: outputs ``kp[i]``, ``kv[i]``): those of the proportional and derivative
    #: terms' coefficients in the law's equation.
    GAIN_UNITS: ClassVar[tuple[str, str]] = ("N.m/rad", "N.m.s/rad")

    n: int = required("1", "number of joints")
    velocity_source: str = param(
        DEFAULT_VELOCITY_SOURCE,
        "",
        "joint velocity: 'measured' or 'backward_difference'",
        kw_only=True,
    )

    def _check_shared(self) -> None:
        check_choice("velocity_source", self.velocity_source, VELOCITY_SOURCES)


@dataclasses.dataclass(frozen=True, kw_only=True)
class GravityFields(LawFields):
    """Shared fields of the laws with a gravity term g(q) (see ``gravity.py``)."""

    robot: str = param("rotradi3", "", "robot model used for the gravity term g(q)")
    gravity_payload: float = param(0.0, "kg", "payload assumed by the gravity compensation")
    gravity_scale: float = param(1.0, "1", "multiplier on g(q) (deliberate model mismatch)")

    def _check_shared(self) -> None:
        super()._check_shared()
        check_gravity_fields(self)


class VelocityEstimator:
    """Joint-velocity source: measured ``dq`` or backward difference of ``q``.

    Parameters
    ----------
    n : int
        Number of joints.
    source : {"measured", "backward_difference"}
        Which velocity to return.  With ``"backward_difference"`` the estimate is
        ``(q(t) - q(t-T)) / h`` and zero at the first sample (see module docs).
    """

    def __init__(self, n: int, source: str) -> None:
        self.n = n
        self.source = check_choice("velocity_source", source, VELOCITY_SOURCES)
        self.q_prev: np.ndarray | None = None

    def reset(self) -> None:
        """Forget the previous position."""
        self.q_prev = None

    def __call__(self, q: np.ndarray, dq: np.ndarray, h: float) -> np.ndarray:
        """Return the velocity used by the law at this sample."""
        if self.source == "measured":
            v = dq.copy()
        elif self.q_prev is None:
            v = np.zeros(self.n)
        else:
            v = (q - self.q_prev) / h
        self.q_prev = q.copy()
        return v

    def get_state(self) -> dict[str, Any]:
        """Return a JSON-serialisable copy of the estimator state."""
        return {"q_prev": None if self.q_prev is None else [float(x) for x in self.q_prev]}

    def set_state(self, state: dict[str, Any]) -> None:
        """Restore a state produced by :meth:`get_state`."""
        qp = state["q_prev"]
        self.q_prev = None if qp is None else np.array(qp, dtype=float)


class ControlLaw:
    """Common machinery for the laws: input checks, velocity, state capture.

    Subclasses implement :meth:`_compute` and, if they hold extra state,
    :meth:`_reset_extra`, :meth:`_get_extra` and :meth:`_set_extra`.

    Compiled core: a law whose :attr:`native_law` names a law of
    ``native/laws_core.c`` calls :meth:`_attach_core` at the end of its
    ``__init__``; where that library loads (and the law uses the robot's own
    g(q), not a callable given by the caller) every :meth:`step` runs as one
    call of the core (:mod:`controller_fmu.laws.laws_native`), which then
    holds the state (previous position, PID integral).  The Python
    :meth:`_compute` is the readable reference and the test oracle, and runs
    with ``VARGAIN_NATIVE=0`` or where the core is absent, and for an input the
    core does not take (the Python's checks then raise or coerce it), with the
    state copied from and back into the core.
    """

    #: Short name used by the registry.
    name: str = ""
    #: The law of the compiled core (a key of :data:`laws_native.LAW_CODES`), "" for none.
    native_law: ClassVar[str] = ""

    def __init__(self, params: Any) -> None:
        self.params = params
        self.n: int = int(params.n)
        self._velocity = VelocityEstimator(self.n, params.velocity_source)
        self._steps = 0
        self._h_checked = math.nan  # the last sample period that passed the checks of step
        self._law_core: laws_native.LawCore | None = None

    def _attach_core(self, gravity: object) -> None:
        """Run the steps in the compiled core where it loads.

        ``gravity`` is the g(q) callable the caller gave the law (None: the
        robot's own, which the core evaluates from the URDF's numbers); with a
        given callable the Python path runs.
        """
        if gravity is not None or not self.native_law or not laws_native.available():
            return
        try:
            self._law_core = laws_native.LawCore(self.native_law, self.params, math.nan)
        except ValueError:  # more joints or other joint types than the core takes
            self._law_core = None

    @property
    def native(self) -> bool:
        """True if the steps run in the compiled core (see the class docs)."""
        return self._law_core is not None

    # -- lifecycle ----------------------------------------------------------
    def reset(self) -> None:
        """Return to the initial state (as just after construction)."""
        self._velocity.reset()
        self._steps = 0
        self._reset_extra()
        if self._law_core is not None:
            self._law_core.reset()

    def _core_step(
        self, core: laws_native.LawCore, q: Any, dq: Any, qd: Any, dqd: Any, h: float
    ) -> list[list[float]] | None:
        """One step in the compiled core: ``[tau, kp, kv]``, or None (inputs it does not take)."""
        if type(h) is not float or h != self._h_checked:
            h = check_period(h)
            self._check_h(h)
            self._h_checked = h
            core.set_period(h)
        out = core.run(q, dq, qd, dqd)
        if out is not None:
            self._steps += 1
        return out

    def _pull_core(self, core: laws_native.LawCore) -> None:
        """Copy the core's state into the Python objects."""
        q_prev = core.q_prev()
        self._velocity.q_prev = None if q_prev is None else np.array(q_prev)
        self._pull_extra(core)

    def _push_core(self, core: laws_native.LawCore) -> None:
        """Copy the Python objects' state into the core."""
        core.set_q_prev(self._velocity.q_prev)
        self._push_extra(core)

    def step(self, q: Any, dq: Any, qd: Any, dqd: Any, h: float) -> LawOutput:
        """Compute the torque for one sample (see :meth:`_python_step`)."""
        core = self._law_core
        if core is not None:
            out = self._core_step(core, q, dq, qd, dqd, h)
            if out is not None:
                return LawOutput(tau=np.array(out[0]), kp=np.array(out[1]), kv=np.array(out[2]))
            self._pull_core(core)
            result = self._python_step(q, dq, qd, dqd, h)
            self._push_core(core)
            return result
        return self._python_step(q, dq, qd, dqd, h)

    def _python_step(self, q: Any, dq: Any, qd: Any, dqd: Any, h: float) -> LawOutput:
        """Compute the torque for one sample.

        Parameters
        ----------
        q, dq : array_like, shape (n,)
            Measured joint positions (rad) and velocities (rad/s).
        qd, dqd : array_like, shape (n,)
            Desired joint positions (rad) and velocities (rad/s).
        h : float
            Sample period, s (0.0025 s in the papers).

        Returns
        -------
        LawOutput
            Torque and the gains used.

        Raises
        ------
        ParameterError
            Non-finite or wrongly shaped inputs, or an invalid ``h``.
        """
        n = self.n
        # the checks of h are pure functions of h and the (frozen) parameters: a
        # period that passed them at the previous sample passes again
        new_h = type(h) is not float or h != self._h_checked
        if new_h:
            h = check_period(h)
        q = check_input("q", q, n)
        dq = check_input("dq", dq, n)
        qd = check_input("qd", qd, n)
        dqd = check_input("dqd", dqd, n)
        if new_h:
            self._check_h(h)
            self._h_checked = h
        v = self._velocity(q, dq, h)
        out = self._compute(q, v, qd, dqd, h)
        self._steps += 1
        return out

    def bind_inputs(self, q: Any, dq: Any, qd: Any, dqd: Any) -> None:
        """Say where the inputs of the coming steps will be (the caller's stores).

        A hint only: :meth:`step` must still be given the inputs.  A law with a
        compiled core may then read these arrays in place when :meth:`step`
        receives these very objects; the default ignores it.
        """

    def step_lists(self, q: Any, dq: Any, qd: Any, dqd: Any, h: float) -> list[list[float]]:
        """:meth:`step` with the result as ``[tau, kp, kv]``, lists of floats.

        What the controller FMU needs for its outputs; a law with a compiled
        core may return them without building arrays first.
        """
        core = self._law_core
        if core is not None:
            rows = self._core_step(core, q, dq, qd, dqd, h)
            if rows is not None:
                return rows
        out = self.step(q, dq, qd, dqd, h)
        return [out.tau.tolist(), out.kp.tolist(), out.kv.tolist()]

    def get_state(self) -> dict[str, Any]:
        """Return the whole internal state as a JSON-serialisable deep copy.

        No ``copy.deepcopy`` here (it dominated the controller FMU's per-sample
        cost): :meth:`_get_extra` must return freshly built plain data (new
        lists/dicts of floats, ints, None), and :meth:`_set_extra` must not keep
        references into the state it is given.
        """
        if self._law_core is not None:
            self._pull_core(self._law_core)
        return {
            "law": self.name,
            "n": self.n,
            "steps": self._steps,
            "velocity": self._velocity.get_state(),
            "extra": self._get_extra(),
        }

    def snapshot(self) -> Any:
        """A cheap in-process copy of the whole state, for :meth:`restore`.

        Unlike :meth:`get_state` the result is opaque and not serialisable; the
        controller FMU takes one at every sample (to re-evaluate the law if the
        host changes an input again at the same instant).
        """
        if self._law_core is not None:
            return (self._steps, self._law_core.snapshot())
        return (self._steps, self._velocity.q_prev, self._snapshot_extra())

    def restore(self, snap: Any) -> None:
        """Return to a state taken by :meth:`snapshot` of this law."""
        if self._law_core is not None:
            self._steps, raw = snap
            self._law_core.restore(raw)
            return
        self._steps, self._velocity.q_prev, extra = snap
        self._restore_extra(extra)

    def set_state(self, state: dict[str, Any]) -> None:
        """Restore a state produced by :meth:`get_state` (of the same law and n)."""
        if not isinstance(state, dict) or state.get("law") != self.name:
            got = state.get("law") if isinstance(state, dict) else state
            raise ParameterError(f"state must come from a {self.name!r} law; got law={got!r}")
        if state.get("n") != self.n:
            raise ParameterError(f"state must have n={self.n}; got n={state.get('n')!r}")
        self._steps = int(state["steps"])
        self._velocity.set_state(state["velocity"])
        self._set_extra(state["extra"])
        if self._law_core is not None:
            self._push_core(self._law_core)

    # -- hooks ----------------------------------------------------------------
    def _check_h(self, h: float) -> None:
        """Law-specific consistency check of ``h`` (default: none)."""

    def _compute(
        self, q: np.ndarray, v: np.ndarray, qd: np.ndarray, dqd: np.ndarray, h: float
    ) -> LawOutput:
        raise NotImplementedError

    def _reset_extra(self) -> None:
        """Reset law-specific state."""

    def _pull_extra(self, core: laws_native.LawCore) -> None:
        """Copy law-specific state from the compiled core (default: none)."""

    def _push_extra(self, core: laws_native.LawCore) -> None:
        """Copy law-specific state into the compiled core (default: none)."""

    def _get_extra(self) -> dict[str, Any]:
        """Law-specific state as *new* plain data (no references to live state)."""
        return {}

    def _set_extra(self, extra: dict[str, Any]) -> None:
        """Restore law-specific state (copy what is kept; do not alias ``extra``)."""

    def _snapshot_extra(self) -> Any:
        """Law-specific part of :meth:`snapshot` (default: :meth:`_get_extra`).

        Laws may return a cheaper form; values the law mutates in place must
        be copied, values it only ever replaces may be shared.
        """
        return self._get_extra()

    def _restore_extra(self, extra: Any) -> None:
        """Undo :meth:`_snapshot_extra` (default: :meth:`_set_extra`)."""
        self._set_extra(extra)
