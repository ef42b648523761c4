"""ctypes binding of the compiled Table 3 evaluation (``native/table3_core.c``).

:class:`Table3Core` evaluates :meth:`Table3Trajectory.evaluate_lists
<reference_fmu.references.Table3Trajectory.evaluate_lists>` in one native call:
the core the standalone ``reference_table3`` FMU compiles into its binary.
It takes ``exp``, ``sin``, ``cos`` and ``pow`` from libm, the Python from
numpy's vectorised loops, which differ by an ulp for some arguments: the two
agree within the tolerances of tests/reference_fmu/test_table3_native.py.
"""

from __future__ import annotations

import ctypes
from pathlib import Path
from typing import Any

from vargain.native import load_library

#: The C source; its library (``table3_core.<digest>.so``, :func:`vargain.native.library_name`) is found beside it or in the native cache.
SOURCE = Path(__file__).resolve().parent / "native" / "table3_core.c"

#: Layout version the binding is written for (``TABLE3_CORE_ABI`` in table3_core.h).
ABI = 3

_P = ctypes.c_void_p


class _Ctx(ctypes.Structure):
    """``table3_ctx`` of the C: constants and I/O block."""

    _fields_ = [("cfg", _P), ("io", _P)]


def _library() -> Any:
    """The loaded core with its prototype, or None (Python path)."""
    lib = load_library(SOURCE)
    if lib is None:
        return None
    try:
        if lib.table3_core_abi() != ABI:
            return None
        fn = lib.table3_evaluate
    except AttributeError:
        return None
    fn.argtypes = [_P]
    fn.restype = ctypes.c_int
    return lib


def available() -> bool:
    """True if the compiled evaluation can be used (library present, not disabled)."""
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
        lib = _library()
        if lib is None:
            raise RuntimeError(f"the compiled Table 3 core is not available ({SOURCE.name})")
        n = len(coeffs)
        self.n = n
        cfg = [float(n)] + [float(v) for row in coeffs for v in row]
        cfg += [float(v) for v in neg_beta] + [float(v) for v in omega]
        self._cfg = (ctypes.c_double * len(cfg))(*cfg)
        self._io = (ctypes.c_double * (1 + 3 * n))()
        self._call = lib.table3_evaluate
        self._ctx = _Ctx(ctypes.addressof(self._cfg), ctypes.addressof(self._io))
        self._ctx_ptr = _P(ctypes.addressof(self._ctx))  # a c_void_p: the cheapest argument
        self._slices = (1, 1 + n, 1 + 2 * n, 1 + 3 * n)

    def evaluate_lists(self, t: float) -> tuple[list[float], list[float], list[float]]:
        """``(qd, dqd, ddqd)`` at the (checked, finite) time ``t``, as lists of floats."""
        io = self._io
        io[0] = t
        self._call(self._ctx_ptr)
        a, b, c, d = self._slices
        return io[a:b], io[b:c], io[c:d]
