"""ctypes binding of the compiled SOF-PD core (``native/sofpd_core.c``).

:class:`SofpdCore` holds one law's constants, state and input/output block as
C doubles and runs one sample of :meth:`SofpdLaw._compute
<controller_fmu.laws.sofpd.SofpdLaw._compute>` per :meth:`SofpdCore.step`, or a
whole :meth:`SofpdLaw.step <controller_fmu.laws.sofpd.SofpdLaw.step>` (input
checks, velocity source, sample) per :meth:`SofpdCore.sample`: one native call
each.  The C repeats the Python's float operations in order, so the
results are identical to the bit (tests/controller_fmu/test_sofpd_native.py).

ctypes rather than a CPython extension: the FMU runs in the host's Python,
whatever its version, and the call with one prebuilt context pointer costs
~0.2-0.3 µs here against ~0.15 µs for an extension function doing the same
marshalling; with the copies around it the difference is ~1 µs per sample,
~2 % of a co-simulation step (BENCHMARKS.md, "compiled SOF-PD and Table 3
cores").
"""

from __future__ import annotations

import ctypes
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from vargain.native import load_library

if TYPE_CHECKING:
    from controller_fmu.laws.sofpd import SofpdParams, SofTuner

#: The C source; its library (``sofpd_core.<digest>.so``, :func:`vargain.native.library_name`) is found beside it or in the native cache.
SOURCE = Path(__file__).resolve().parent / "native" / "sofpd_core.c"

#: Layout version the binding is written for (``SOFPD_CORE_ABI`` in the C).
ABI = 4

N_RULES = 4
# indices of the constants (the C's CFG_* enum)
_CFG_N, _CFG_DEPTH, _CFG_MAGNITUDE, _CFG_QI = 0, 1, 2, 3
_CFG_WIDTH = 6
_CFG_TABLE_P = 7
_CFG_TABLE_D = _CFG_TABLE_P + 16
_CFG_K = _CFG_TABLE_D + 16  # k_pl, k_pu, k_vl, k_vu, scale_kp, scale_kv, d_kp, d_kv
_CFG_MEASURED = _CFG_K + 8
_CFG_JOINTS = _CFG_MEASURED + 1

_P = ctypes.c_void_p


class _Ctx(ctypes.Structure):
    """``sofpd_ctx`` of the C: where the constants, the state and the I/O block are."""

    _fields_ = [("cfg", _P), ("state", _P), ("io", _P), ("inputs", _P)]


def _library() -> Any:
    """The loaded core with its prototypes, or None (Python path)."""
    lib = load_library(SOURCE)
    if lib is None:
        return None
    try:
        if lib.sofpd_core_abi() != ABI:
            return None
        lib.sofpd_step, lib.sofpd_sample  # noqa: B018 - present in this build
    except AttributeError:
        return None
    for fn in (lib.sofpd_step, lib.sofpd_sample):
        fn.argtypes = [_P]
        fn.restype = ctypes.c_int
    return lib


def available() -> bool:
    """True if the compiled core can be used (library present, not disabled)."""
    return _library() is not None


class SofpdCore:
    """One SOF-PD law's compiled sample: constants, state and I/O in C memory.

    Parameters
    ----------
    params : SofpdParams
        The law's (validated) constants.
    tuners : sequence of SofTuner
        The law's ``2n`` tuners (P tuners of joints 1..n, then D tuners): their
        state initialises the core (:meth:`load_tuners`).

    Raises
    ------
    RuntimeError
        If the library is not available (check :func:`available` first).
    """

    def __init__(self, params: SofpdParams, tuners: list[SofTuner]) -> None:
        lib = _library()
        if lib is None:
            raise RuntimeError(f"the compiled SOF-PD core is not available ({SOURCE.name})")
        n, depth = params.n, params.past_buffer_depth
        self.n, self.depth = n, depth
        self.stride = 1 + depth + N_RULES
        cfg = [0.0] * (_CFG_JOINTS + 3 * n)
        cfg[_CFG_N], cfg[_CFG_DEPTH] = float(n), float(depth)
        cfg[_CFG_MAGNITUDE] = 1.0 if params.qi_sign == "magnitude" else 0.0
        cfg[_CFG_QI : _CFG_QI + 3] = [params.qi_z, params.qi_s, params.qi_m]
        cfg[_CFG_WIDTH] = params.membership_width
        cfg[_CFG_TABLE_P:_CFG_TABLE_D] = [v for row in params.performance_index_p for v in row]
        cfg[_CFG_TABLE_D:_CFG_K] = [v for row in params.performance_index_d for v in row]
        cfg[_CFG_K:_CFG_JOINTS] = [
            params.k_pl,
            params.k_pu,
            params.k_vl,
            params.k_vu,
            params.scale_kp,
            params.scale_kv,
            params.d_kp,
            params.d_kv,
        ]
        cfg[_CFG_MEASURED] = 1.0 if params.velocity_source == "measured" else 0.0
        cfg[_CFG_JOINTS:] = [*params.scale_e, *params.scale_de_i, *params.scale_de_f]
        self._cfg = (ctypes.c_double * len(cfg))(*cfg)
        self._tuner_base = 2 + 2 * n
        self._state = (ctypes.c_double * (self._tuner_base + 2 * n * self.stride))()
        self._state_size = ctypes.sizeof(self._state)
        self._io = (ctypes.c_double * (8 * n + 1))()
        #: numpy views of the input block (q, v or dq, qd, dqd) and the outputs (3, n)
        self.inputs = np.frombuffer(self._io, dtype=float)[: 4 * n]
        self.outputs = np.frombuffer(self._io, dtype=float)[4 * n : 7 * n].reshape(3, n)
        self._out_slices = (4 * n, 5 * n, 6 * n, 7 * n)
        self._call = lib.sofpd_step
        self._call_sample = lib.sofpd_sample
        io = ctypes.addressof(self._io)
        self._ctx = _Ctx(ctypes.addressof(self._cfg), ctypes.addressof(self._state), io, io)
        self._ctx_ptr = _P(ctypes.addressof(self._ctx))  # a c_void_p: the cheapest argument
        # bind_inputs: the caller's four arrays, read in place through a second context
        self._bound: tuple[np.ndarray, ...] = ()
        self._bound_ctx = _Ctx(ctypes.addressof(self._cfg), ctypes.addressof(self._state), io, io)
        self._bound_ptr = _P(ctypes.addressof(self._bound_ctx))
        self._state_addr = ctypes.addressof(self._state)
        self.load_tuners(tuners, None)

    def step(self, q: np.ndarray, v: np.ndarray, qd: np.ndarray, dqd: np.ndarray) -> np.ndarray:
        """One sample on checked inputs and velocity ``v``; a fresh ``(3, n)`` array: tau, kp, kv."""
        np.concatenate((q, v, qd, dqd), out=self.inputs)
        self._call(self._ctx_ptr)
        return self.outputs.copy()

    def run(self, q: Any, dq: Any, qd: Any, dqd: Any) -> bool:
        """A whole law step at the period of :meth:`set_period`; outputs in :attr:`outputs`.

        Returns False, with the state untouched, unless every input is a
        1-d sequence of ``n`` finite real numbers: the caller then runs the
        Python step (whose checks raise naming the input and joint, or accept
        what they accept, such as a ``(1, n)`` array).
        """
        bound = self._bound
        if bound and q is bound[0] and dq is bound[1] and qd is bound[2] and dqd is bound[3]:
            return not self._call_sample(self._bound_ptr)  # read in place
        n = self.n
        try:  # n entries each, all 1-d (concatenate refuses other ranks), real
            if len(q) != n or len(dq) != n or len(qd) != n or len(dqd) != n:
                return False
            np.concatenate((q, dq, qd, dqd), out=self.inputs)
        except (TypeError, ValueError):  # a scalar, a 2-d input, complex entries, ...
            return False
        return not self._call_sample(self._ctx_ptr)  # 1: a non-finite input

    def bind_inputs(self, q: Any, dq: Any, qd: Any, dqd: Any) -> bool:
        """Read these four arrays in place when :meth:`run` gets these very objects.

        They must be consecutive float64 vectors of ``n`` entries in one
        C-contiguous block (the controller FMU's input stores); else nothing is
        bound and False is returned.  The block is kept alive with the core.
        """
        arrays = (q, dq, qd, dqd)
        self._bound = ()
        if not all(type(a) is np.ndarray for a in arrays):
            return False
        base = q.base if q.base is not None else q
        if not (
            type(base) is np.ndarray
            and base.dtype == np.float64
            and base.flags.c_contiguous
            and all(a.base is base or a is base for a in arrays)
            and all(a.dtype == np.float64 and a.shape == (self.n,) for a in arrays)
            and all(a.flags.c_contiguous for a in arrays)
        ):
            return False
        start = q.__array_interface__["data"][0]
        row = self.n * 8
        if any(a.__array_interface__["data"][0] != start + k * row for k, a in enumerate(arrays)):
            return False
        self._bound_ctx.inputs = start
        self._bound = (q, dq, qd, dqd, base)
        return True

    def sample(self, q: Any, dq: Any, qd: Any, dqd: Any) -> list[list[float]] | None:
        """:meth:`run`, returning ``[tau, kp, kv]`` as lists of floats (None: not run)."""
        if not self.run(q, dq, qd, dqd):
            return None
        io = self._io
        a, b, c, d = self._out_slices
        return [io[a:b], io[b:c], io[c:d]]

    def set_period(self, h: float) -> None:
        """The sample period :meth:`sample` uses (one that passed the law's checks)."""
        self._io[7 * self.n] = h

    def q_prev(self) -> np.ndarray | None:
        """The previous position of the backward difference (None before any sample)."""
        if self._state[1 + self.n] == 0.0:
            return None
        return np.array(self._state[2 + self.n : 2 + 2 * self.n])

    def set_q_prev(self, q_prev: np.ndarray | None) -> None:
        """Set the previous position (the Python velocity estimator's ``q_prev``)."""
        n = self.n
        self._state[1 + n] = 0.0 if q_prev is None else 1.0
        self._state[2 + n : 2 + 2 * n] = [0.0] * n if q_prev is None else q_prev.tolist()

    # ------------------------------------------------------------------ state
    def snapshot(self) -> bytes:
        """The whole state as bytes (for :meth:`restore`)."""
        return ctypes.string_at(self._state_addr, self._state_size)

    def restore(self, snap: bytes) -> None:
        """Return to a state of :meth:`snapshot`."""
        ctypes.memmove(self._state_addr, snap, self._state_size)

    def load_tuners(self, tuners: list[SofTuner], e_prev: list[float] | None) -> None:
        """Set the state from tuner objects (``k``, ``past``, ``rules``) and ``e(t - T)``."""
        n = self.n
        self._state[0] = 0.0 if e_prev is None else 1.0
        self._state[1 : 1 + n] = [0.0] * n if e_prev is None else [float(x) for x in e_prev]
        state: list[float] = []
        for t in tuners:
            state += [t.k, *t.past, *t.rules]
        self._state[self._tuner_base :] = state

    def store_tuners(self, tuners: list[SofTuner]) -> list[float] | None:
        """Copy the state into the tuner objects; return ``e(t - T)`` (None before any)."""
        values = self._state[:]
        n, depth, stride = self.n, self.depth, self.stride
        base = self._tuner_base
        for j, t in enumerate(tuners):
            row = values[base + j * stride : base + (j + 1) * stride]
            t.k, t.past, t.rules = row[0], tuple(row[1 : 1 + depth]), tuple(row[1 + depth :])
        return None if values[0] == 0.0 else values[1 : 1 + n]
