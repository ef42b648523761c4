"""ctypes binding of the compiled PD, PID, Tanh, PDv and SINHv core
(``native/laws_core.c``), the one compiled implementation of these laws.

The standalone controller FMUs (``vargain/fmi2/models/``) compile the same C
into their binary; the pythonfmu controller FMUs reach it through this binding
(:class:`controller_fmu.laws.base.ControlLaw` uses it where the library loads,
``VARGAIN_NATIVE=0`` selects the Python path, which is the readable reference
citing the equations and the test oracle).  :class:`LawCore` holds one law's
``vg_law_ctx`` (constants, state and the robot's g(q) numbers) and runs one
:meth:`ControlLaw.step <controller_fmu.laws.base.ControlLaw.step>` (velocity
source and law) per :meth:`LawCore.run`: one native call.

The C evaluates the same expressions as the Python but with libm's
``exp``/``sinh``/``tanh`` and its own g(q) (the recursion of
:func:`controller_fmu.laws.gravity.gravity_numbers`' data, not pinocchio's
``computeGeneralizedGravity``), so the two agree within a tested tolerance,
not to the bit (tests/controller_fmu/test_laws_native.py, docs/native.md).
"""

from __future__ import annotations

import ctypes
import math
from pathlib import Path
from typing import Any

from vargain.native import load_library

#: The C source; its library (``laws_core.<digest>.so``, :func:`vargain.native.library_name`) is found beside it or in the native cache.
SOURCE = Path(__file__).resolve().parent / "native" / "laws_core.c"

#: Layout version the binding is written for (``LAWS_CORE_ABI`` in the C).
ABI = 1

MAXN = 6  # VG_LAW_MAXN
#: The C's ``VG_LAW_*`` codes by law name.
LAW_CODES = {"pd": 0, "pid": 1, "tanh": 2, "pdv": 3, "sinhv": 4}
_D = ctypes.c_double
_P = ctypes.c_void_p


class GravityModel(ctypes.Structure):
    """``vg_gravity_model`` of laws_core.h."""

    _fields_ = [
        ("n", ctypes.c_int),
        ("parent", ctypes.c_int * MAXN),
        ("rot", (_D * 9) * MAXN),
        ("pos", (_D * 3) * MAXN),
        ("axis", (_D * 3) * MAXN),
        ("mass", _D * MAXN),
        ("mc", (_D * 3) * MAXN),
        ("gravity", _D * 3),
    ]


class LawContext(ctypes.Structure):
    """``vg_law_ctx`` of laws_core.h."""

    _fields_ = [
        ("law", ctypes.c_int),
        ("n", ctypes.c_int),
        ("measured", ctypes.c_int),
        ("track", ctypes.c_int),
        ("gravity_on", ctypes.c_int),
        ("have_prev", ctypes.c_int),
        ("h", _D),
        ("gravity_scale", _D),
        *[
            (name, _D * MAXN)
            for name in ("q_prev", "kp", "kv", "ki", "z", "z_max", "a", "b", "c", "d")
        ],
        ("gravity", GravityModel),
    ]


def _library() -> Any:
    """The loaded core with its prototypes, or None (Python path)."""
    lib = load_library(SOURCE)
    if lib is None:
        return None
    try:
        if lib.laws_core_abi() != ABI:
            return None
        lib.vg_law_ctx_size.restype = ctypes.c_size_t
        if lib.vg_law_ctx_size() != ctypes.sizeof(LawContext):
            return None
        lib.vg_law_step, lib.vg_gravity_add_point_mass, lib.vg_gravity_eval  # noqa: B018
    except AttributeError:
        return None
    lib.vg_law_step.argtypes = [_P, _P, _P]
    lib.vg_law_step.restype = ctypes.c_int
    lib.vg_gravity_add_point_mass.argtypes = [_P, ctypes.c_int, _P, _D]
    lib.vg_gravity_add_point_mass.restype = None
    lib.vg_gravity_eval.argtypes = [_P, _P, _P]
    lib.vg_gravity_eval.restype = None
    return lib


def available() -> bool:
    """True if the compiled core can be used (library present, same layout, not disabled)."""
    return _library() is not None


class LawCore:
    """One law's compiled step: the ``vg_law_ctx`` in C memory.

    Parameters
    ----------
    law : {"pd", "pid", "tanh", "pdv", "sinhv"}
        The law.
    params : parameter record
        Its validated record (:mod:`controller_fmu.laws`).
    h : float
        Sample period, s (:meth:`set_period` changes it).

    Raises
    ------
    RuntimeError
        The library is not available (check :func:`available` first).
    ValueError
        More than ``MAXN`` joints, or a robot whose g(q) the core cannot
        evaluate (:func:`controller_fmu.laws.gravity.gravity_numbers`).
    """

    def __init__(self, law: str, params: Any, h: float) -> None:
        lib = _library()
        if lib is None:
            raise RuntimeError(f"the compiled law core is not available ({SOURCE.name})")
        self._lib = lib
        n = int(params.n)
        if not 1 <= n <= MAXN:
            raise ValueError(f"the compiled law core takes 1..{MAXN} joints; got n={n}")
        ctx = LawContext()
        ctx.law, ctx.n, ctx.h = LAW_CODES[law], n, float(h)
        ctx.measured = int(params.velocity_source == "measured")
        ctx.track = int(getattr(params, "damping", "error") == "error")
        ctx.gravity_on = int(bool(getattr(params, "gravity_compensation", True)))
        ctx.gravity_scale = float(params.gravity_scale)
        for name in ("kp", "kv", "ki", "a", "b", "d"):
            for i, v in enumerate(getattr(params, name, ())):
                getattr(ctx, name)[i] = v
        if hasattr(params, "c"):  # eq. (33) with |dq| in kv_speed_unit
            factor = 180.0 / math.pi if params.kv_speed_unit == "deg/s" else 1.0
            for i, v in enumerate(params.c):
                ctx.c[i] = v * factor
        if law == "pid":  # the anti-windup clamp of PidLaw
            for i in range(n):
                ki = params.ki[i]
                ctx.z_max[i] = params.integral_fraction * params.tau_max[i] / ki if ki > 0 else 0.0
        if ctx.gravity_on:
            self._load_gravity(ctx, params.robot, float(params.gravity_payload))
        self._ctx = ctx
        self._ctx_ptr = _P(ctypes.addressof(ctx))
        self._io = (_D * (7 * n))()
        self._in_ptr = _P(ctypes.addressof(self._io))
        self._out_ptr = _P(ctypes.addressof(self._io) + 4 * n * ctypes.sizeof(_D))
        self._call = lib.vg_law_step
        self._size = ctypes.sizeof(ctx)
        self.n = n

    def _load_gravity(self, ctx: LawContext, robot: str, payload: float) -> None:
        from controller_fmu.laws.gravity import gravity_numbers

        numbers = gravity_numbers(robot)
        g = ctx.gravity
        if len(numbers["joints"]) != ctx.n:
            raise ValueError(
                f"robot {robot!r} has {len(numbers['joints'])} joints but the law has n={ctx.n}"
            )
        g.n = ctx.n
        for j, joint in enumerate(numbers["joints"]):
            g.parent[j] = joint["parent"]
            g.mass[j] = joint["mass"]
            for key in ("rot", "pos", "axis", "mc"):
                getattr(g, key)[j][:] = joint[key]
        g.gravity[:] = numbers["gravity"]
        if payload > 0.0:
            tip = (_D * 3)(*numbers["tip"])
            self._lib.vg_gravity_add_point_mass(ctypes.byref(g), numbers["tip_joint"], tip, payload)

    def set_period(self, h: float) -> None:
        """The sample period T of the backward difference and the PID integral."""
        self._ctx.h = h

    def run(self, q: Any, dq: Any, qd: Any, dqd: Any) -> list[list[float]] | None:
        """One law step; ``[tau, kp, kv]`` as lists of floats.

        Returns None, with the state untouched, unless every input is a 1-d
        sequence of ``n`` finite real numbers (the caller then runs the Python
        step, whose checks raise naming the input and joint).  An output that
        overflows is returned as it is (inf), as the Python returns it.
        """
        n, io = self.n, self._io
        if isinstance(q, (str, bytes)) or isinstance(dq, (str, bytes)):
            return None
        try:
            io[: 4 * n] = [*map(float, q), *map(float, dq), *map(float, qd), *map(float, dqd)]
            if not (len(q) == len(dq) == len(qd) == n):
                return None
        except (TypeError, ValueError):  # a wrong length, a scalar, a 2-d input, ...
            return None
        if self._call(self._ctx_ptr, self._in_ptr, self._out_ptr) == 1:
            return None  # a non-finite input
        return [io[4 * n : 5 * n], io[5 * n : 6 * n], io[6 * n : 7 * n]]

    def gravity(self, q: Any) -> list[float]:
        """``gravity_scale * g(q)`` of the core (N m) at ``q`` (n finite numbers)."""
        n = self.n
        qa, g = (_D * n)(*map(float, q)), (_D * n)()
        self._lib.vg_gravity_eval(ctypes.byref(self._ctx.gravity), qa, g)
        return [self._ctx.gravity_scale * x for x in g]

    # ------------------------------------------------------------------ state
    def reset(self) -> None:
        """Initial state: no previous position, z = 0 (``vg_law_reset``)."""
        ctx = self._ctx
        ctx.have_prev = 0
        ctx.q_prev[:] = [0.0] * MAXN
        ctx.z[:] = [0.0] * MAXN

    def q_prev(self) -> list[float] | None:
        """The previous position of the backward difference (None before any sample)."""
        ctx = self._ctx
        return ctx.q_prev[: self.n] if ctx.have_prev else None

    def set_q_prev(self, q_prev: Any) -> None:
        """Set the previous position (the Python velocity estimator's ``q_prev``)."""
        ctx = self._ctx
        ctx.have_prev = 0 if q_prev is None else 1
        ctx.q_prev[: self.n] = [0.0] * self.n if q_prev is None else [float(x) for x in q_prev]

    def integral(self) -> list[float]:
        """The PID integral state z (rad s)."""
        return self._ctx.z[: self.n]

    def set_integral(self, z: Any) -> None:
        """Set the PID integral state z (rad s)."""
        self._ctx.z[: self.n] = [float(x) for x in z]

    def snapshot(self) -> bytes:
        """The whole context as bytes (for :meth:`restore`)."""
        return ctypes.string_at(self._ctx_ptr.value, self._size)

    def restore(self, snap: bytes) -> None:
        """Return to a context of :meth:`snapshot`; the sample period stays the current one.

        (The period is a constant of the law's caller, checked once per value;
        a snapshot taken before the first step holds none.)
        """
        h = self._ctx.h
        ctypes.memmove(self._ctx_ptr.value, snap, self._size)
        self._ctx.h = h
