"""ctypes binding of the compiled plant core, and its model tables.

The compiled core (``plant_fmu/native/plant_core.cpp``, C API ``plant_core.h``) is
the one implementation of :meth:`plant_fmu.plant.PlantCore.step` used by both FMU
kinds: the pythonfmu plant through :class:`NativePlantCore` (when its library is
available: :func:`vargain.native.load_library`, built by ``vargain build``, see
docs/native.md) and the standalone C plant FMU, which compiles in the table that
:func:`model_source` writes.  The Python code of :mod:`plant_fmu.plant` stays the
readable reference, the fallback and the test oracle
(``tests/plant_fmu/test_native_core.py``).

How the robot reaches C++
-------------------------
:func:`model_record` reads the numbers of the robot's ``pinocchio.Model`` built from
its URDF (:func:`robot_models.model.load_robot`, no payload, friction unscaled):
joint type (revolute about x, y, z or an unaligned axis), parent, joint placement
(rotation and translation), spatial inertia (mass, centre of mass, rotational
inertia about it), armature, gravity, the URDF friction and effort limits, and the
tip frame (joint and position: where the payload goes).  The core rebuilds the
pinocchio model from them, adds the payload and scales the friction itself
(``vg_plant_create``), so that the same table serves every parameter set.  The
binding passes the record as a ``vg_plant_model`` struct; the standalone FMU gets
it as C source (:func:`model_source`).

The binding is ctypes (independent of the Python version, which matters because an
FMU may run in another interpreter than the one that built it).
"""

from __future__ import annotations

import ctypes
import functools
import math
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from vargain.errors import ParameterError, SimulationError
from vargain.native import load_library

if TYPE_CHECKING:
    from plant_fmu.plant import PlantParams

__all__ = [
    "HEADER",
    "SOURCE",
    "NativePlantCore",
    "library",
    "model_record",
    "model_source",
]

#: The C++ source of the core (its compiled library is found by its digest).
SOURCE = Path(__file__).resolve().parent / "native" / "plant_core.cpp"
#: Its C API.
HEADER = SOURCE.with_suffix(".h")

MAX_JOINTS = 3  # VG_PLANT_MAX_JOINTS
_API_VERSION = 1  # VG_PLANT_API_VERSION
_MESSAGE_SIZE = 512  # VG_PLANT_MESSAGE_SIZE
#: pinocchio joint short name -> enum vg_plant_joint_type.
_JOINT_TYPES = {
    "JointModelRX": 0,
    "JointModelRY": 1,
    "JointModelRZ": 2,
    "JointModelRevoluteUnaligned": 3,
}
# status codes (enum vg_plant_status)
_OK, _BAD_ARGUMENT, _NOT_FINITE = 0, 1, 2

_J = MAX_JOINTS
_D = ctypes.c_double
_PD = ctypes.POINTER(ctypes.c_double)
_P = ctypes.c_void_p


class VgPlantModel(ctypes.Structure):
    """``vg_plant_model`` of plant_core.h (field for field)."""

    _fields_ = [
        ("n", ctypes.c_int),
        ("joint_type", ctypes.c_int * _J),
        ("parent", ctypes.c_int * _J),
        ("axis", (_D * 3) * _J),
        ("placement", (_D * 12) * _J),
        ("inertia", (_D * 13) * _J),
        ("armature", _D * _J),
        ("gravity", _D * 6),
        ("viscous", _D * _J),
        ("coulomb", _D * _J),
        ("tau_max", _D * _J),
        ("tip_joint", ctypes.c_int),
        ("tip", _D * 3),
    ]


class VgPlantParams(ctypes.Structure):
    """``vg_plant_params`` of plant_core.h (field for field)."""

    _fields_ = [
        ("substeps", ctypes.c_int),
        ("friction", ctypes.c_int),
        ("saturation", ctypes.c_int),
        ("quantization", ctypes.c_int),
        ("encoder_counts_per_rev", _D * _J),
        ("payload", _D),
        ("friction_scale", _D),
        ("q0", _D * _J),
        ("dq0", _D * _J),
    ]


_SIGNATURES: dict[str, tuple[Any, list[Any]]] = {
    "vg_plant_create": (_P, [ctypes.POINTER(VgPlantModel), ctypes.POINTER(VgPlantParams),
                             ctypes.c_char_p, ctypes.c_size_t]),
    "vg_plant_configure": (ctypes.c_int, [_P, ctypes.POINTER(VgPlantModel),
                                          ctypes.POINTER(VgPlantParams), ctypes.c_char_p,
                                          ctypes.c_size_t]),
    "vg_plant_free": (None, [_P]),
    "vg_plant_reset": (None, [_P]),
    "vg_plant_step": (ctypes.c_int, [_P, _PD, _D]),
    "vg_plant_message": (ctypes.c_char_p, [_P]),
    "vg_plant_q": (_PD, [_P]),
    "vg_plant_time": (_D, [_P]),
    "vg_plant_q_measured": (None, [_P, _PD]),
    "vg_plant_set_joint_state": (ctypes.c_int, [_P, _PD, _PD]),
    "vg_plant_state_size": (ctypes.c_size_t, [_P]),
    "vg_plant_get_state": (None, [_P, _PD]),
    "vg_plant_set_state": (ctypes.c_int, [_P, _PD, ctypes.c_size_t]),
    "vg_plant_model_size": (ctypes.c_size_t, []),
    "vg_plant_params_size": (ctypes.c_size_t, []),
    "vg_plant_aba": (None, [_P, _PD, _PD, _PD, _PD]),
    "vg_plant_crba": (None, [_P, _PD, _PD]),
    "vg_plant_nle": (None, [_P, _PD, _PD, _PD]),
}  # fmt: skip


@functools.cache
def library() -> ctypes.CDLL | None:
    """The compiled core with its function signatures declared, or None (Python path).

    Loaded once per process; ``VARGAIN_NATIVE=0`` (read at the first call), a
    missing or stale library, or one whose structs have another layout than
    :class:`VgPlantModel` / :class:`VgPlantParams` gives None.
    """
    lib = load_library(SOURCE)
    if lib is None:
        return None
    try:
        for name, (restype, argtypes) in _SIGNATURES.items():
            fn = getattr(lib, name)
            fn.restype = restype
            fn.argtypes = argtypes
    except AttributeError:  # a library without the expected symbols
        return None
    if lib.vg_plant_model_size() != ctypes.sizeof(VgPlantModel) or lib.vg_plant_params_size() != (
        ctypes.sizeof(VgPlantParams)
    ):
        return None
    return lib


@functools.cache
def model_record(robot: str) -> dict[str, Any] | None:
    """The numbers of robot ``robot`` that the core rebuilds its model from.

    Parameters
    ----------
    robot : str
        One of :data:`robot_models.model.ROBOTS`.

    Returns
    -------
    dict or None
        The fields of ``vg_plant_model`` (plant_core.h) as Python numbers and
        lists, per joint: ``joint_type``, ``parent``, ``axis`` (3), ``placement``
        (rotation row-major, translation: 12), ``inertia`` (mass, centre of mass,
        rotational inertia about it row-major: 13), ``armature``, ``viscous``,
        ``coulomb``, ``tau_max``; and ``n``, ``gravity`` (linear, angular),
        ``tip_joint``, ``tip``.  None if the model has more than
        :data:`MAX_JOINTS` joints or one of another type (then the Python path
        runs).
    """
    from robot_models.model import load_robot

    rm = load_robot(robot)
    m = rm.pin_model
    n = int(m.nv)
    if n > MAX_JOINTS or int(m.nq) != n or int(m.njoints) != n + 1:
        return None
    types, axes, placements, inertias = [], [], [], []
    for j in range(1, n + 1):
        joint = m.joints[j]
        code = _JOINT_TYPES.get(joint.shortname())
        if code is None:
            return None
        types.append(code)
        axes.append(joint.extract().axis.tolist() if code == 3 else [0.0, 0.0, 0.0])
        pl = m.jointPlacements[j]
        placements.append(
            np.asarray(pl.rotation, float).ravel().tolist()
            + np.asarray(pl.translation, float).tolist()
        )
        inertia = m.inertias[j]
        inertias.append(
            [float(inertia.mass)]
            + np.asarray(inertia.lever, float).tolist()
            + np.asarray(inertia.inertia, float).ravel().tolist()
        )
    tip = m.frames[m.getFrameId("tip")]
    g = m.gravity
    return {
        "n": n,
        "joint_type": types,
        "parent": [int(p) for p in list(m.parents)[1:]],
        "axis": axes,
        "placement": placements,
        "inertia": inertias,
        "armature": np.asarray(m.armature, float).tolist(),
        "gravity": np.asarray(g.linear, float).tolist() + np.asarray(g.angular, float).tolist(),
        "viscous": rm.viscous.tolist(),
        "coulomb": rm.coulomb.tolist(),
        "tau_max": rm.tau_max.tolist(),
        "tip_joint": int(tip.parentJoint),
        "tip": np.asarray(tip.placement.translation, float).tolist(),
    }


def _pad(values: list[Any], fill: Any) -> list[Any]:
    return list(values) + [fill] * (MAX_JOINTS - len(values))


@functools.cache
def _model_struct(robot: str) -> VgPlantModel | None:
    """``vg_plant_model`` of ``robot``, filled once (read only: ``vg_plant_create`` copies it)."""
    record = model_record(robot)
    if record is None:
        return None
    s = VgPlantModel()
    s.n = record["n"]
    s.tip_joint = record["tip_joint"]
    s.gravity[:] = record["gravity"]
    s.tip[:] = record["tip"]
    for name in ("joint_type", "parent", "armature", "viscous", "coulomb", "tau_max"):
        getattr(s, name)[:] = _pad(record[name], 0)
    for name, width in (("axis", 3), ("placement", 12), ("inertia", 13)):
        rows = _pad(record[name], [0.0] * width)
        for j, row in enumerate(rows):
            getattr(s, name)[j][:] = row
    return s


def _params_struct(params: PlantParams, n: int) -> VgPlantParams:
    s = VgPlantParams()
    s.substeps = params.substeps
    s.friction = int(params.friction)
    s.saturation = int(params.saturation)
    s.quantization = int(params.quantization)
    counts = params.encoder_counts_per_rev
    per_joint = [counts] * n if isinstance(counts, int) else list(counts)
    s.encoder_counts_per_rev[:] = _pad([float(c) for c in per_joint], 1.0)
    s.payload = params.payload
    s.friction_scale = params.friction_scale
    s.q0[:] = _pad(list(params.q0 or [0.0] * n), 0.0)
    s.dq0[:] = _pad(list(params.dq0 or [0.0] * n), 0.0)
    return s


def _c_double(x: float) -> str:
    """A C literal of ``x`` that reads back as the same double."""
    if not math.isfinite(x):
        raise ValueError(f"model numbers must be finite; got {x!r}")
    text = repr(float(x))
    return text if ("." in text or "e" in text) else text + ".0"


def model_source(robot: str, symbol: str) -> str:
    """C source of the model table of ``robot`` for the standalone plant FMU.

    Parameters
    ----------
    robot : str
        One of :data:`robot_models.model.ROBOTS`.
    symbol : str
        Name of the ``const vg_plant_model`` it defines (a C identifier).

    Returns
    -------
    str
        ``#include "plant_core.h"`` and ``const vg_plant_model <symbol> = {...};``
        with the numbers of :func:`model_record`, each double printed so that it
        reads back exactly.

    Raises
    ------
    ParameterError
        If ``symbol`` is not a C identifier or the robot's model is not one the
        core supports.
    """
    if not symbol.isidentifier() or not symbol.isascii():
        raise ParameterError(f"symbol must be a C identifier; got symbol={symbol!r}")
    record = model_record(robot)
    if record is None:
        raise ParameterError(
            f"the plant core supports up to {MAX_JOINTS} revolute joints; robot {robot!r} "
            "has another structure"
        )

    def vec(values: list[float]) -> str:
        return "{" + ", ".join(_c_double(v) for v in values) + "}"

    def rows(name: str) -> str:
        return "{" + ", ".join(vec(r) for r in record[name]) + "}"

    def ints(values: list[int]) -> str:
        return "{" + ", ".join(str(int(v)) for v in values) + "}"

    from robot_models.model import urdf_path

    fields = [
        f".n = {record['n']}",
        f".joint_type = {ints(record['joint_type'])}",
        f".parent = {ints(record['parent'])}",
        f".axis = {rows('axis')}",
        f".placement = {rows('placement')}",
        f".inertia = {rows('inertia')}",
        f".armature = {vec(record['armature'])}",
        f".gravity = {vec(record['gravity'])}",
        f".viscous = {vec(record['viscous'])}",
        f".coulomb = {vec(record['coulomb'])}",
        f".tau_max = {vec(record['tau_max'])}",
        f".tip_joint = {record['tip_joint']}",
        f".tip = {vec(record['tip'])}",
    ]
    body = ",\n  ".join(fields)
    return (
        f"/* Model table of the {robot} plant for plant_core.h, generated by\n"
        f" * plant_fmu.native_core.model_source from {urdf_path(robot).name} through\n"
        " * pinocchio (no payload, friction unscaled).  Do not edit. */\n"
        '#include "plant_core.h"\n\n'
        f"const vg_plant_model {symbol} = {{\n  {body}\n}};\n"
    )


def _ptr(a: np.ndarray) -> Any:
    return a.ctypes.data_as(_PD)


class NativePlantCore:
    """One compiled plant core (a ``vg_plant``), driven by :class:`plant_fmu.plant.PlantCore`.

    Create with :meth:`create`.  The :class:`~plant_fmu.plant.PlantCore` keeps the
    state it exposes (``q``, ``dq``, ``tau_applied``); :meth:`step` takes the state
    to step from and returns the new one (new arrays).

    Parameters
    ----------
    lib : ctypes.CDLL
        :func:`library`.
    handle : int
        The ``vg_plant``.
    n : int
        Number of joints.
    """

    def __init__(self, lib: ctypes.CDLL, handle: int, n: int) -> None:
        self._lib = lib
        self._handle = handle
        self._step = lib.vg_plant_step
        self._set = lib.vg_plant_set_joint_state
        self._free = lib.vg_plant_free
        self._bind(n)

    def _bind(self, n: int) -> None:
        self.n = n
        # live view of q, dq, tau_applied (contiguous, plant_core.h)
        self._live = np.ctypeslib.as_array(self._lib.vg_plant_q(self._handle), shape=(3 * n,))
        self._tau, self._q_in, self._dq_in = np.zeros(n), np.zeros(n), np.zeros(n)
        self._tau_p, self._q_p, self._dq_p = _ptr(self._tau), _ptr(self._q_in), _ptr(self._dq_in)
        self._last: tuple[np.ndarray, np.ndarray] | None = None  # the arrays step returned

    @classmethod
    def create(cls, params: PlantParams) -> NativePlantCore | None:
        """A core for ``params`` (checked :class:`~plant_fmu.plant.PlantParams`).

        Returns None when the library is unavailable (:func:`library`) or cannot
        rebuild the robot's model (:func:`model_record`).

        Raises
        ------
        ParameterError
            If the core refuses the parameters (with its message).
        """
        lib = library()
        if lib is None:
            return None
        model = _model_struct(params.robot)
        if model is None:
            return None
        n = model.n
        cparams = _params_struct(params, n)
        msg = ctypes.create_string_buffer(_MESSAGE_SIZE)
        handle = lib.vg_plant_create(ctypes.byref(model), ctypes.byref(cparams), msg, _MESSAGE_SIZE)
        if not handle:
            raise ParameterError(msg.value.decode(errors="replace"))
        return cls(lib, handle, n)

    def configure(self, params: PlantParams) -> None:
        """``vg_plant_configure``: this core as :meth:`create` makes one for ``params``.

        pinocchio's model and data are kept for the same robot (its inertias
        follow the payload); the core is reset to ``params.q0``, ``params.dq0``.

        Raises
        ------
        ParameterError
            If the core refuses the parameters (with its message; nothing changed).
        SimulationError
            If the core failed otherwise (it can only be configured again).
        """
        model = _model_struct(params.robot)
        if model is None:
            raise ParameterError(f"no compiled model of robot={params.robot!r}")
        cparams = _params_struct(params, model.n)
        msg = ctypes.create_string_buffer(_MESSAGE_SIZE)
        status = self._lib.vg_plant_configure(
            self._handle, ctypes.byref(model), ctypes.byref(cparams), msg, _MESSAGE_SIZE
        )
        if status == _BAD_ARGUMENT:
            raise ParameterError(msg.value.decode(errors="replace"))
        if status != _OK:
            raise SimulationError(msg.value.decode(errors="replace"))
        self._bind(model.n)

    def __reduce__(self) -> Any:
        # copy.copy / deepcopy / pickle would share (and free twice) the C++ object
        raise TypeError("a compiled plant core cannot be copied or pickled")

    def __del__(self) -> None:
        handle, self._handle = getattr(self, "_handle", None), None
        if handle:
            self._free(handle)

    def _message(self) -> str:
        return self._lib.vg_plant_message(self._handle).decode(errors="replace")

    def reset(self) -> None:
        """``vg_plant_reset``: back to ``q0``, ``dq0``; the held-at-rest shortcut is forgotten."""
        self._lib.vg_plant_reset(self._handle)
        self._last = None

    def step(
        self, q: np.ndarray, dq: np.ndarray, tau: np.ndarray, h: float
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
        """One ``PlantCore.step`` from ``q``, ``dq``: the new ``q``, ``q'`` and applied torque.

        ``q`` and ``dq`` are pushed into the core unless they are the arrays the
        previous call returned (the core holds them already).  Returns None,
        changing nothing, if ``tau`` or ``h`` is refused (the caller reports it).

        Raises
        ------
        SimulationError
            If the step gave a non-finite state (the core keeps the previous one).
        RuntimeError
            If pinocchio failed inside the core.
        """
        last = self._last
        if last is None or q is not last[0] or dq is not last[1]:
            self._q_in[:] = q
            self._dq_in[:] = dq
            if self._set(self._handle, self._q_p, self._dq_p) != _OK:
                return None
        self._tau[:] = tau
        rc = self._step(self._handle, self._tau_p, h)
        if rc != _OK:
            self._last = None
            if rc == _BAD_ARGUMENT:
                return None
            if rc == _NOT_FINITE:
                raise SimulationError(self._message(), variable="q")
            raise RuntimeError("plant core: " + self._message())
        out = self._live.copy()
        n = self.n
        new_q, new_dq = out[:n], out[n : 2 * n]
        self._last = (new_q, new_dq)
        return new_q, new_dq, out[2 * n :]

    # ------------------------------------------------------------ FMU state, diagnostics
    def get_state(self) -> np.ndarray:
        """The flat state of plant_core.h (``vg_plant_get_state``)."""
        out = np.zeros(self._lib.vg_plant_state_size(self._handle))
        self._lib.vg_plant_get_state(self._handle, _ptr(out))
        return out

    def set_state(self, state: np.ndarray) -> None:
        """Restore a flat state (``vg_plant_set_state``).

        Raises
        ------
        ValueError
            If the core refuses it (its message: size, version, joint count, values).
        """
        arr = np.ascontiguousarray(state, dtype=float)
        if self._lib.vg_plant_set_state(self._handle, _ptr(arr), arr.size) != _OK:
            raise ValueError(self._message())
        self._last = None

    def _call(self, name: str, *args: np.ndarray, shape: tuple[int, ...]) -> np.ndarray:
        out = np.zeros(shape)
        arrays = [np.ascontiguousarray(a, dtype=float) for a in args]
        getattr(self._lib, name)(self._handle, *(_ptr(a) for a in arrays), _ptr(out))
        return out

    def aba(self, q: np.ndarray, v: np.ndarray, tau: np.ndarray) -> np.ndarray:
        """pinocchio's ``aba`` on the core's model (payload included)."""
        return self._call("vg_plant_aba", q, v, tau, shape=(self.n,))

    def crba(self, q: np.ndarray) -> np.ndarray:
        """pinocchio's ``crba`` on the core's model (symmetric)."""
        return self._call("vg_plant_crba", q, shape=(self.n, self.n))

    def nle(self, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        """pinocchio's ``nonLinearEffects`` on the core's model."""
        return self._call("vg_plant_nle", q, v, shape=(self.n,))
