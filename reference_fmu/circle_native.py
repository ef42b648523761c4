"""ctypes binding of the compiled Cartesian circle (``native/circle_core.c``).

:class:`CircleCore` evaluates :meth:`CartesianCircle.evaluate_lists
<reference_fmu.references.CartesianCircle.evaluate_lists>` (circle, inverse
kinematics, Jacobian solves, optional quintic approach) in one native call:
the core the standalone ``reference_circle`` FMU compiles into its binary.
The C solves the 2x2 systems and the approach's end conditions in closed form
(the Python with ``numpy.linalg.solve``): the two agree within the tolerances
of tests/reference_fmu/test_circle_native.py.
"""

from __future__ import annotations

import ctypes
from pathlib import Path
from typing import Any

from vargain.native import load_library

#: The C source; its library (``circle_core.<digest>.so``, :func:`vargain.native.library_name`) is found beside it or in the native cache.
SOURCE = Path(__file__).resolve().parent / "native" / "circle_core.c"

#: Layout version the binding is written for (``CIRCLE_CORE_ABI`` in circle_core.h).
ABI = 1

_D = ctypes.c_double
_P = ctypes.c_void_p


class CircleContext(ctypes.Structure):
    """``circle_ctx`` of circle_core.h."""

    _fields_ = [
        ("radius", _D),
        ("center", _D * 2),
        ("period", _D),
        ("phase", _D),
        ("base", _D),
        ("l1", _D),
        ("l2", _D),
        ("approach_time", _D),
        ("q_start", _D * 3),
        ("ccw", ctypes.c_int),
        ("elbow_down", ctypes.c_int),
        ("omega", _D),
        ("has_approach", ctypes.c_int),
        ("coeffs", (_D * 3) * 6),
    ]


def _library() -> Any:
    """The loaded core with its prototypes, or None (Python path)."""
    lib = load_library(SOURCE)
    if lib is None:
        return None
    try:
        if lib.circle_core_abi() != ABI:
            return None
        lib.circle_init, lib.circle_evaluate  # noqa: B018 - present in this build
    except AttributeError:
        return None
    lib.circle_init.argtypes = [_P]
    lib.circle_init.restype = None
    lib.circle_evaluate.argtypes = [_P, _D, _P, _P, _P]
    lib.circle_evaluate.restype = ctypes.c_int
    return lib


def available() -> bool:
    """True if the compiled circle can be used (library present, not disabled)."""
    return _library() is not None


class CircleCore:
    """One circle reference's compiled evaluation.

    Parameters
    ----------
    params : CircleParams
        The (validated) circle.

    Raises
    ------
    RuntimeError
        If the core is not available (check :func:`available` first).
    """

    def __init__(self, params: Any) -> None:
        lib = _library()
        if lib is None:
            raise RuntimeError(f"the compiled circle core is not available ({SOURCE.name})")
        ctx = CircleContext()
        ctx.radius, ctx.period, ctx.phase = params.radius, params.period, params.phase
        ctx.center[:] = params.center
        ctx.base, ctx.l1, ctx.l2 = params.base, params.l1, params.l2
        ctx.approach_time = params.approach_time
        ctx.q_start[:] = params.q_start
        ctx.ccw = int(params.direction == "ccw")
        ctx.elbow_down = int(params.elbow == "down")
        lib.circle_init(ctypes.byref(ctx))
        self._ctx = ctx
        self._out = (_D * 9)()
        base = ctypes.addressof(self._out)
        size = ctypes.sizeof(_D)
        self._args = (_P(ctypes.addressof(ctx)), _P(base), _P(base + 3 * size), _P(base + 6 * size))
        self._call = lib.circle_evaluate

    def evaluate_lists(self, t: float) -> tuple[list[float], list[float], list[float]] | None:
        """``(qd, dqd, ddqd)`` at the (checked, finite) time ``t``; None if out of reach."""
        ctx, qd, dqd, ddqd = self._args
        if self._call(ctx, t, qd, dqd, ddqd) != 0:
            return None
        out = self._out
        return out[0:3], out[3:6], out[6:9]
