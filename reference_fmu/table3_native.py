"""ctypes binding of the compiled Table 3 evaluation (``native/table3_core.c``).

:class:`Table3Core` evaluates :meth:`Table3Trajectory.evaluate_lists
<reference_fmu.references.Table3Trajectory.evaluate_lists>` in one native call.
The Python takes ``t^3``, ``t^4``, ``exp``, ``sin`` and ``cos`` from numpy,
whose vectorised float64 loops differ from libm by an ulp for some arguments
(on this project's AVX-512 machine ``np.exp`` differs from ``math.exp`` at ~3 %
of the Table 3 samples, ``np.power`` from ``t ** 3.0`` at ~10 %).  So that the
compiled path gives the same bits, the C calls the running numpy's own inner
loops: :func:`numpy_loop` reads their function pointers from numpy's public
``PyUFuncObject`` struct (``numpy/ufuncobject.h``: ``functions``, ``data``,
``ntypes``, ``name``, ``types``), checking the ufunc's name, arity and type
signature first.  Where any of that does not hold the Python path is used.
"""

from __future__ import annotations

import ctypes
from pathlib import Path
from typing import Any

import numpy as np

from vargain.native import load_library

#: The C source; its library (``table3_core.<digest>.so``, :func:`vargain.native.library_name`) is found beside it or in the native cache.
SOURCE = Path(__file__).resolve().parent / "native" / "table3_core.c"

#: Layout version the binding is written for (``TABLE3_CORE_ABI`` in the C).
ABI = 2

_P = ctypes.c_void_p


class _Math(ctypes.Structure):
    """``table3_math`` of the C: numpy's float64 loops and their data."""

    _fields_ = [
        ("power", _P),
        ("power_data", _P),
        ("exp", _P),
        ("exp_data", _P),
        ("sin", _P),
        ("sin_data", _P),
        ("cos", _P),
        ("cos_data", _P),
    ]


class _Ctx(ctypes.Structure):
    """``table3_ctx`` of the C: constants, numpy's loops, scratch and I/O block."""

    _fields_ = [("cfg", _P), ("math", _P), ("work", _P), ("io", _P)]


class _UFunc(ctypes.Structure):
    """The leading fields of numpy's ``PyUFuncObject`` (stable since numpy 1.x)."""

    _fields_ = [
        ("ob_refcnt", ctypes.c_ssize_t),
        ("ob_type", _P),
        ("nin", ctypes.c_int),
        ("nout", ctypes.c_int),
        ("nargs", ctypes.c_int),
        ("identity", ctypes.c_int),
        ("functions", ctypes.POINTER(_P)),
        ("data", ctypes.POINTER(_P)),
        ("ntypes", ctypes.c_int),
        ("reserved1", ctypes.c_int),
        ("name", ctypes.c_char_p),
        ("types", ctypes.POINTER(ctypes.c_char)),
    ]


#: Size of CPython's object header that :class:`_UFunc` assumes.
_HEAD = ctypes.sizeof(ctypes.c_ssize_t) + ctypes.sizeof(_P)


def numpy_loop(ufunc: np.ufunc, nin: int) -> tuple[int, int] | None:
    """``(loop, data)`` pointers of ``ufunc``'s all-float64 inner loop, or None.

    The ufunc object must stay alive (numpy's own ufuncs always do).
    """
    if type(ufunc) is not np.ufunc or ufunc.nin != nin or ufunc.nout != 1:
        return None
    if object.__basicsize__ != _HEAD:  # another object header (a free-threaded build)
        return None
    raw = _UFunc.from_address(id(ufunc))
    # the plain integers first: only then are the pointers read
    if (raw.nin, raw.nout, raw.nargs) != (nin, 1, nin + 1) or raw.ntypes != ufunc.ntypes:
        return None
    if not raw.functions or not raw.types or raw.name is None:
        return None
    if raw.name.decode(errors="replace") != ufunc.__name__:
        return None
    double = np.dtype(float).num
    nargs = nin + 1
    codes = ctypes.string_at(ctypes.addressof(raw.types.contents), nargs * raw.ntypes)
    for i in range(raw.ntypes):
        if all(c == double for c in codes[i * nargs : (i + 1) * nargs]):
            loop = raw.functions[i]
            if not loop:
                return None
            data = raw.data[i] if raw.data else None
            return int(loop), int(data or 0)
    return None


def _math() -> _Math | None:
    loops = [
        numpy_loop(np.power, 2),
        numpy_loop(np.exp, 1),
        numpy_loop(np.sin, 1),
        numpy_loop(np.cos, 1),
    ]
    if any(x is None for x in loops):
        return None
    return _Math(*[p for pair in loops for p in pair])  # type: ignore[union-attr]


_MATH: list[_Math | None] = []


def _library() -> tuple[Any, _Math] | None:
    lib = load_library(SOURCE)
    if lib is None:
        return None
    try:
        if lib.table3_core_abi() != ABI:
            return None
        fn = lib.table3_evaluate
    except AttributeError:
        return None
    if not _MATH:
        _MATH.append(_math())
    if _MATH[0] is None:
        return None
    fn.argtypes = [_P]
    fn.restype = ctypes.c_int
    return lib, _MATH[0]


def available() -> bool:
    """True if the compiled evaluation can be used (library and numpy loops found)."""
    return _library() is not None


class Table3Core:
    """One Table 3 trajectory's compiled evaluation.

    Parameters
    ----------
    coeffs : sequence of tuple
        Per joint ``(a, b, c, c w, 2 c w, c w^2, 3 beta, 6 beta, 9 beta^2)`` as
        the Python forms them (``Table3Trajectory._coeffs``).
    neg_beta, omega : sequence of float
        ``-beta`` and ``omega`` per joint.

    Raises
    ------
    RuntimeError
        If the core is not available (check :func:`available` first).
    """

    def __init__(self, coeffs: Any, neg_beta: Any, omega: Any) -> None:
        found = _library()
        if found is None:
            raise RuntimeError(f"the compiled Table 3 core is not available ({SOURCE.name})")
        lib, math_loops = found
        n = len(coeffs)
        self.n = n
        cfg = [float(n)] + [float(v) for row in coeffs for v in row]
        cfg += [float(v) for v in neg_beta] + [float(v) for v in omega]
        self._cfg = (ctypes.c_double * len(cfg))(*cfg)
        self._math = math_loops  # kept alive with the core
        self._work = (ctypes.c_double * (6 + 5 * n))()
        self._io = (ctypes.c_double * (1 + 3 * n))()
        self._call = lib.table3_evaluate
        self._ctx = _Ctx(
            ctypes.addressof(self._cfg),
            ctypes.addressof(self._math),
            ctypes.addressof(self._work),
            ctypes.addressof(self._io),
        )
        self._ctx_ptr = _P(ctypes.addressof(self._ctx))  # a c_void_p: the cheapest argument
        self._slices = (1, 1 + n, 1 + 2 * n, 1 + 3 * n)

    def evaluate_lists(self, t: float) -> tuple[list[float], list[float], list[float]]:
        """``(qd, dqd, ddqd)`` at the (checked, finite) time ``t``, as lists of floats."""
        io = self._io
        io[0] = t
        self._call(self._ctx_ptr)
        a, b, c, d = self._slices
        return io[a:b], io[b:c], io[c:d]
