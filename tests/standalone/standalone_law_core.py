"""A ctypes binding of the compiled PD, PID, Tanh, PDv and SINHv core
(``controller_fmu/laws/native/laws_core.c``), for the tests.

The standalone controller FMUs run this core (``vargain/fmi2/models/``); the
binding drives it from Python without the FMI shell, so that the core itself
is compared with the Python laws (test_equivalence.py).  :class:`LawCore`
holds one law's ``vg_law_ctx`` (constants, state and the robot's g(q)
numbers) and runs one :meth:`ControlLaw.step
<controller_fmu.laws.base.ControlLaw.step>` per :meth:`LawCore.step`.  It is
written so that it can move into ``controller_fmu/laws/`` when the pythonfmu
laws use the core too.
"""

from __future__ import annotations

import ctypes
import math
from pathlib import Path
from typing import Any

from vargain.native import load_library

#: The C source; its library (``laws_core.<digest>.so``) is found in the native cache.
SOURCE = Path(__file__).resolve().parents[2] / "controller_fmu" / "laws" / "native" / "laws_core.c"

#: Layout version the binding is written for (``LAWS_CORE_ABI`` in the C).
ABI = 1

MAXN = 6  # VG_LAW_MAXN
LAW_CODES = {"pd": 0, "pid": 1, "tanh": 2, "pdv": 3, "sinhv": 4}
_D = ctypes.c_double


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
    lib = load_library(SOURCE)
    if lib is None:
        return None
    try:
        if lib.laws_core_abi() != ABI:
            return None
        lib.vg_law_ctx_size.restype = ctypes.c_size_t
        if lib.vg_law_ctx_size() != ctypes.sizeof(LawContext):
            return None
    except AttributeError:
        return None
    lib.vg_law_step.argtypes = [ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p]
    lib.vg_law_step.restype = ctypes.c_int
    lib.vg_gravity_add_point_mass.argtypes = [ctypes.c_void_p, ctypes.c_int, ctypes.c_void_p, _D]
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
        Sample period, s.

    Raises
    ------
    RuntimeError
        The library is not available (check :func:`available` first).
    """

    def __init__(self, law: str, params: Any, h: float) -> None:
        lib = _library()
        if lib is None:
            raise RuntimeError(f"the compiled law core is not available ({SOURCE.name})")
        self._lib = lib
        n = int(params.n)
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
        if law == "pid":
            for i in range(n):
                ki = params.ki[i]
                ctx.z_max[i] = params.integral_fraction * params.tau_max[i] / ki if ki > 0 else 0.0
        if ctx.gravity_on:
            self._load_gravity(ctx, params.robot, float(params.gravity_payload))
        self._ctx = ctx
        self._io = (_D * (7 * n))()
        self.n = n

    def _load_gravity(self, ctx: LawContext, robot: str, payload: float) -> None:
        from orchestrator.fmu_build.standalone import gravity_numbers

        numbers = gravity_numbers(robot)
        g = ctx.gravity
        g.n = len(numbers["joints"])
        for j, joint in enumerate(numbers["joints"]):
            g.parent[j] = joint["parent"]
            g.mass[j] = joint["mass"]
            for key in ("rot", "pos", "axis", "mc"):
                getattr(g, key)[j][:] = joint[key]
        g.gravity[:] = numbers["gravity"]
        if payload > 0.0:
            tip = (_D * 3)(*numbers["tip"])
            self._lib.vg_gravity_add_point_mass(ctypes.byref(g), numbers["tip_joint"], tip, payload)

    def step(self, q: Any, dq: Any, qd: Any, dqd: Any) -> list[list[float]] | None:
        """One law step; ``[tau, kp, kv]`` as lists, or None (a non-finite input or
        result: the state is unchanged only for an input)."""
        n, io = self.n, self._io
        io[: 4 * n] = [*map(float, q), *map(float, dq), *map(float, qd), *map(float, dqd)]
        out = ctypes.addressof(io) + 4 * n * ctypes.sizeof(_D)
        if self._lib.vg_law_step(ctypes.byref(self._ctx), io, out) != 0:
            return None
        return [io[4 * n : 5 * n], io[5 * n : 6 * n], io[6 * n : 7 * n]]

    def snapshot(self) -> bytes:
        """The whole context as bytes (for :meth:`restore`)."""
        return ctypes.string_at(ctypes.addressof(self._ctx), ctypes.sizeof(self._ctx))

    def restore(self, snap: bytes) -> None:
        """Return to a context of :meth:`snapshot`."""
        ctypes.memmove(ctypes.addressof(self._ctx), snap, ctypes.sizeof(self._ctx))
