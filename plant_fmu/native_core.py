"""ctypes binding of the compiled plant core (``plant_fmu/native/plant_core.cpp``).

:class:`plant_fmu.plant.PlantCore` runs one native call per :meth:`~PlantCore.step`
when the compiled library is available (:func:`vargain.native.load_library`: built
by ``vargain build``, see docs/native.md), else its Python path, which stays the
reference and the test oracle (``tests/plant_fmu/test_native_core.py``).

How the model reaches C++
-------------------------
The C++ core builds its own ``pinocchio::Model`` joint by joint from the numbers
of the Python ``pinocchio.Model`` (:func:`model_arrays`): joint type (revolute
about x, y, z or an unaligned axis), parent, joint placement (rotation and
translation), spatial inertia (mass, centre of mass, rotational inertia about it:
the payload is already added), armature and gravity, each double copied exactly.
The C++ ``aba``, ``crba`` and ``nonLinearEffects`` are pinocchio's, compiled from
the pin wheel's headers (header-only, so the library does not link
``libpinocchio_default`` and has no run-time dependency beyond libstdc++); the
tests check that they equal the Python binding's bit for bit on random states.

The binding is ctypes (independent of the Python version, which matters because an
FMU may run in another interpreter than the one that built it).  State crosses the
boundary through one ``6 n`` float buffer that the core owns: ``q``, ``q'``,
``tau`` in, ``q``, ``q'``, the applied torque out.
"""

from __future__ import annotations

import ctypes
import functools
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from vargain.native import load_library

if TYPE_CHECKING:
    from robot_models.model import RobotModel

__all__ = ["SOURCE", "NativePlantCore", "library", "model_arrays"]

#: The C++ source of the core (its compiled library is found by its digest).
SOURCE = Path(__file__).resolve().parent / "native" / "plant_core.cpp"

#: Joints the C++ core can rebuild: pinocchio short name -> type code of plant_core.cpp.
_JOINT_TYPES = {
    "JointModelRX": 0,
    "JointModelRY": 1,
    "JointModelRZ": 2,
    "JointModelRevoluteUnaligned": 3,
}
_MAX_JOINTS = 3  # the closed forms of the stick–slip path (plant._solve_free)

_P = ctypes.c_void_p
_D = ctypes.POINTER(ctypes.c_double)
_I = ctypes.POINTER(ctypes.c_int)


@functools.cache
def library() -> ctypes.CDLL | None:
    """The compiled core with its function signatures declared, or None (Python path).

    Loaded once per process; ``VARGAIN_NATIVE=0`` (read at the first call) or a
    missing or stale library gives None.
    """
    lib = load_library(SOURCE)
    if lib is None:
        return None
    try:
        lib.vg_plant_new.restype = _P
        lib.vg_plant_new.argtypes = [ctypes.c_int, _I, _I] + [_D] * 8 + [ctypes.c_int] * 5 + [_D]
        lib.vg_plant_free.restype = None
        lib.vg_plant_free.argtypes = [_P]
        lib.vg_plant_reset.restype = None
        lib.vg_plant_reset.argtypes = [_P]
        lib.vg_plant_step.restype = ctypes.c_int
        lib.vg_plant_step.argtypes = [_P, ctypes.c_double]
        lib.vg_plant_error.restype = ctypes.c_char_p
        lib.vg_plant_error.argtypes = [_P]
        lib.vg_plant_counts.restype = None
        lib.vg_plant_counts.argtypes = [_P, ctypes.POINTER(ctypes.c_long)]
        for name, nargs in (("vg_plant_aba", 4), ("vg_plant_crba", 2), ("vg_plant_nle", 3)):
            fn = getattr(lib, name)
            fn.restype = None
            fn.argtypes = [_P] + [_D] * nargs
    except AttributeError:  # a library without the expected symbols
        return None
    return lib


def model_arrays(model: object) -> dict[str, np.ndarray] | None:
    """The numbers of a ``pinocchio.Model`` that the C++ core rebuilds it from.

    Parameters
    ----------
    model : pinocchio.Model
        A model whose joints are all 1-DOF revolute (``RX``, ``RY``, ``RZ`` or
        ``RevoluteUnaligned``), with ``nq == nv``.

    Returns
    -------
    dict or None
        ``types``, ``parents`` (int32), ``axes`` (3 per joint), ``placements``
        (rotation row-major then translation, 12 per joint), ``inertias`` (mass,
        lever, rotational inertia row-major: 13 per joint), ``armature`` and
        ``gravity`` (linear, angular); None if some joint is of another type.
    """
    m = model  # pinocchio.Model (typed loosely: pinocchio has no stubs)
    n = int(m.nv)  # type: ignore[attr-defined]
    if int(m.nq) != n or int(m.njoints) != n + 1:  # type: ignore[attr-defined]
        return None
    types, axes = [], []
    for j in range(1, n + 1):
        joint = m.joints[j]  # type: ignore[attr-defined]
        code = _JOINT_TYPES.get(joint.shortname())
        if code is None:
            return None
        types.append(code)
        axes.extend(joint.extract().axis.tolist() if code == 3 else (0.0, 0.0, 0.0))
    placements, inertias = [], []
    for j in range(1, n + 1):
        pl = m.jointPlacements[j]  # type: ignore[attr-defined]
        placements.extend(np.asarray(pl.rotation, dtype=float).ravel().tolist())
        placements.extend(np.asarray(pl.translation, dtype=float).tolist())
        inertia = m.inertias[j]  # type: ignore[attr-defined]
        inertias.append(float(inertia.mass))
        inertias.extend(np.asarray(inertia.lever, dtype=float).tolist())
        inertias.extend(np.asarray(inertia.inertia, dtype=float).ravel().tolist())
    g = m.gravity  # type: ignore[attr-defined]
    return {
        "types": np.array(types, dtype=np.int32),
        "parents": np.array(list(m.parents)[1:], dtype=np.int32),  # type: ignore[attr-defined]
        "axes": np.array(axes, dtype=float),
        "placements": np.array(placements, dtype=float),
        "inertias": np.array(inertias, dtype=float),
        "armature": np.array(m.armature, dtype=float),  # type: ignore[attr-defined]
        "gravity": np.concatenate([np.asarray(g.linear), np.asarray(g.angular)]).astype(float),
    }


def _ptr(a: np.ndarray) -> ctypes._Pointer:  # type: ignore[type-arg]
    ctype = ctypes.c_int if a.dtype == np.int32 else ctypes.c_double
    return a.ctypes.data_as(ctypes.POINTER(ctype))


class NativePlantCore:
    """One compiled plant core (a C++ ``Plant`` with its own pinocchio model and data).

    Create with :meth:`create`; :class:`plant_fmu.plant.PlantCore` holds one and
    calls :meth:`step`.

    Parameters
    ----------
    lib : ctypes.CDLL
        :func:`library`.
    handle : int
        The C++ object.
    io : numpy.ndarray
        Its ``6 n`` exchange buffer (kept alive here).
    n : int
        Number of joints.
    """

    def __init__(self, lib: ctypes.CDLL, handle: int, io: np.ndarray, n: int) -> None:
        self._lib = lib
        self._handle = handle
        self._io = io
        self.n = n
        self._in_q, self._in_dq, self._in_tau = io[:n], io[n : 2 * n], io[2 * n : 3 * n]
        self._out = io[3 * n :]
        self._step = lib.vg_plant_step
        self._free = lib.vg_plant_free

    @classmethod
    def create(
        cls,
        robot: RobotModel,
        *,
        fv: np.ndarray,
        fc: np.ndarray,
        tau_max: np.ndarray,
        substeps: int,
        refine: int,
        saturation: bool,
        coulomb: bool,
        viscous: bool,
    ) -> NativePlantCore | None:
        """A core for ``robot`` with the plant's friction, limits and step settings.

        Returns None when the library is unavailable (:func:`library`) or cannot
        rebuild the model (more than 3 joints, another joint type).
        """
        lib = library()
        if lib is None or robot.n > _MAX_JOINTS:
            return None
        arrays = model_arrays(robot.pin_model)
        if arrays is None:
            return None
        n = robot.n
        io = np.zeros(6 * n)
        vecs = [np.ascontiguousarray(v, dtype=float) for v in (fv, fc, tau_max)]
        a = {k: np.ascontiguousarray(v) for k, v in arrays.items()}
        handle = lib.vg_plant_new(
            n, _ptr(a["types"]), _ptr(a["parents"]), _ptr(a["axes"]), _ptr(a["placements"]),
            _ptr(a["inertias"]), _ptr(a["armature"]), _ptr(a["gravity"]),
            *(_ptr(v) for v in vecs),
            int(substeps), int(refine), int(saturation), int(coulomb), int(viscous), _ptr(io),
        )  # fmt: skip
        if not handle:
            return None
        return cls(lib, handle, io, n)

    def __reduce__(self) -> Any:
        # copy.copy / deepcopy / pickle would share (and free twice) the C++ object
        raise TypeError("a compiled plant core cannot be copied or pickled")

    def __del__(self) -> None:
        handle, self._handle = getattr(self, "_handle", None), None
        if handle:
            self._free(handle)

    def reset(self) -> None:
        """Forget the held-at-rest shortcut (``PlantCore.reset``)."""
        self._lib.vg_plant_reset(self._handle)

    def step(
        self, q: np.ndarray, dq: np.ndarray, tau: np.ndarray, h: float
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
        """One ``PlantCore.step``: the new ``q``, ``q'`` and applied torque (new arrays).

        Returns None, changing nothing, if a torque entry is not finite (the caller
        reports it).

        Raises
        ------
        ValueError
            Where the Python path's mode kernel raises (every joint stuck after the
            pathological event fallback).
        RuntimeError
            If pinocchio raised inside the core.
        """
        self._in_q[:] = q
        self._in_dq[:] = dq
        self._in_tau[:] = tau
        rc = self._step(self._handle, h)
        if rc:
            if rc == 1:
                return None
            if rc == 2:
                raise ValueError("free must be 1 or 2 sorted joints with one stuck; got ()")
            raise RuntimeError(
                "plant core: " + self._lib.vg_plant_error(self._handle).decode(errors="replace")
            )
        out = self._out.copy()
        n = self.n
        return out[:n], out[n : 2 * n], out[2 * n :]

    # ------------------------------------------------------------ test hooks
    def counts(self) -> dict[str, tuple[int, int]]:
        """Calls of pinocchio's algorithms since construction, and how many of them
        the core answered from its memo of the last arguments: ``{name: (calls, hits)}``."""
        out = (ctypes.c_long * 6)()
        self._lib.vg_plant_counts(self._handle, out)
        return {name: (out[k], out[3 + k]) for k, name in enumerate(("aba", "crba", "nle"))}

    def _call(self, name: str, *args: np.ndarray, shape: tuple[int, ...]) -> np.ndarray:
        out = np.zeros(shape)
        arrays = [np.ascontiguousarray(a, dtype=float) for a in args]
        getattr(self._lib, name)(self._handle, *(_ptr(a) for a in arrays), _ptr(out))
        return out

    def aba(self, q: np.ndarray, v: np.ndarray, tau: np.ndarray) -> np.ndarray:
        """pinocchio's ``aba`` on the core's model (``LOCAL`` convention, as the binding)."""
        return self._call("vg_plant_aba", q, v, tau, shape=(self.n,))

    def crba(self, q: np.ndarray) -> np.ndarray:
        """pinocchio's ``crba`` on the core's model (upper triangle mirrored)."""
        return self._call("vg_plant_crba", q, shape=(self.n, self.n))

    def nle(self, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        """pinocchio's ``nonLinearEffects`` on the core's model."""
        return self._call("vg_plant_nle", q, v, shape=(self.n,))
