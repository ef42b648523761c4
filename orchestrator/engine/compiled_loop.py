"""The master's communication loop in C (``native/step_loop.c``), for FMUs without Python.

:meth:`orchestrator.engine.master.System.run` executes its call plan
(:meth:`~orchestrator.engine.master.System.call_plan`) either in its Python loop or,
where every FMU of the system is a compiled one (no pythonfmu FMU, which needs
the GIL), in ``vg_run_chunk``: the same calls with the same arguments in the same
order, the same divergence check and the same recorded rows, with the GIL
released for a chunk of communication points at a time (the progress callback and
Ctrl-C are served between chunks).  The library is compiled into the native
cache on first use (:func:`orchestrator.fmu_build.native.cached_core`); where it
cannot be compiled, or ``VARGAIN_NATIVE=0``, the Python loop runs.
"""

from __future__ import annotations

import ctypes
import functools
from pathlib import Path
from typing import Any

SOURCE = Path(__file__).resolve().parent / "native" / "step_loop.c"

#: Return codes of ``vg_run_chunk``.
CHUNK_DONE, CALL_FAILED, SIGNAL, FINISHED, NO_ROW = 0, 1, 2, 3, 4


class _Move(ctypes.Structure):
    _fields_ = [("dst", ctypes.c_void_p), ("src", ctypes.c_void_p), ("n", ctypes.c_size_t)]


class _Op(ctypes.Structure):
    _fields_ = [
        ("fn", ctypes.c_void_p),
        ("component", ctypes.c_void_p),
        ("vr", ctypes.c_void_p),
        ("n", ctypes.c_size_t),
        ("values", ctypes.c_void_p),
        ("moves", ctypes.c_void_p),
        ("n_moves", ctypes.c_size_t),
    ]


class _Ops(ctypes.Structure):
    _fields_ = [("ops", ctypes.c_void_p), ("n", ctypes.c_size_t)]


class Stop(ctypes.Structure):
    """Where ``vg_run_chunk`` stopped: point, list (0 recorded sweep, 1 unrecorded
    sweep, 2 doStep), index in that list and the FMI status."""

    _fields_ = [
        ("k", ctypes.c_longlong),
        ("which", ctypes.c_int),
        ("op", ctypes.c_longlong),
        ("status", ctypes.c_int),
    ]


@functools.cache
def library() -> Any:
    """The compiled loop (``ctypes.CDLL``: the GIL is released during a chunk), or None."""
    from vargain import native as runtime

    if not runtime.enabled():
        return None
    try:
        from orchestrator.fmu_build.native import CoreUnavailableError, cached_core

        lib = ctypes.CDLL(str(cached_core(SOURCE)))
    except (OSError, CoreUnavailableError):
        return None
    fn = lib.vg_run_chunk
    fn.restype = ctypes.c_int
    fn.argtypes = [
        ctypes.POINTER(_Ops), ctypes.POINTER(_Ops), ctypes.POINTER(_Ops),
        ctypes.c_double, ctypes.c_double, ctypes.c_longlong, ctypes.c_longlong,
        ctypes.c_longlong, ctypes.c_longlong, ctypes.c_void_p, ctypes.c_size_t,
        ctypes.c_double, ctypes.c_void_p, ctypes.c_longlong, ctypes.POINTER(ctypes.c_longlong),
        ctypes.POINTER(Stop),
    ]  # fmt: skip
    return lib


def _address(obj: Any) -> int | None:
    if isinstance(obj, ctypes.c_void_p):
        return obj.value
    return ctypes.addressof(obj)


class CompiledPlan:
    """A call plan (the three lists of :meth:`System.call_plan`) as ``vg_op`` arrays."""

    def __init__(self, lib: Any, rec: list[Any], skip: list[Any], steps: list[Any]) -> None:
        self._fn = lib.vg_run_chunk
        self.lists = (rec, skip, steps)
        self._keep: list[Any] = []
        self._ops = [self._pack(ops) for ops in self.lists]
        self.stop = Stop()
        self.j = ctypes.c_longlong(0)
        # the arguments that stay the same from call to call, converted once
        self._fixed = tuple(ctypes.byref(x) for x in self._ops)
        self._results = (ctypes.byref(self.j), ctypes.byref(self.stop))
        self._buffers: tuple[Any, ...] | None = None

    def restart(self) -> None:
        """Before another run: no row recorded, no stop."""
        self.j.value = 0
        stop = self.stop  # the object the loop writes to (by reference)
        stop.k, stop.which, stop.op, stop.status = 0, 0, 0, 0

    def _pack(self, ops: list[Any]) -> _Ops:
        arr = (_Op * max(1, len(ops)))()
        for i, (fn, args, moves, _name, function) in enumerate(ops):
            fn_ptr = ctypes.cast(fn, ctypes.c_void_p).value
            if function == "fmi2DoStep":
                arr[i] = _Op(fn_ptr, _address(args[0]), None, 0, None, None, 0)
                continue
            component, vrs, n, values = args
            packed = (_Move * max(1, len(moves)))()
            for m, (dst, src, size) in enumerate(moves):
                packed[m] = _Move(dst.value, src.value, size.value)
            self._keep.append(packed)
            arr[i] = _Op(
                fn_ptr, _address(component), _address(vrs), n.value, _address(values),
                ctypes.addressof(packed), len(moves),
            )  # fmt: skip
        self._keep.append(arr)
        return _Ops(ctypes.addressof(arr), len(ops))

    def run_chunk(
        self,
        start: float,
        h: float,
        k0: int,
        k1: int,
        n_steps: int,
        every: int,
        out: Any,
        limit: float,
        values: Any,
    ) -> int:
        """Points ``k0 .. k1 - 1``; a return code (``self.stop``, ``self.j`` updated)."""
        buffers = self._buffers
        if buffers is None or buffers[0] is not out or buffers[1] is not values:
            # a run's arrays: their addresses once per run, not once per chunk
            buffers = self._buffers = (
                out, values, out.ctypes.data, out.shape[0], values.ctypes.data, values.shape[0]
            )  # fmt: skip
        return self._fn(
            *self._fixed, start, h, k0, k1, n_steps, every, buffers[2], buffers[3], limit,
            buffers[4], buffers[5], *self._results,
        )  # fmt: skip

    def failed_op(self) -> Any:
        """The call plan entry at which the chunk stopped with a failed call."""
        return self.lists[self.stop.which][self.stop.op]
