"""The thin pythonfmu adapter shared by every vargain FMU.

Each FMU script defines exactly one :class:`pythonfmu.Fmi2Slave` subclass that
only maps FMI variables onto a pure-Python core object (a plant, a control
law, a reference).  The mapping machinery lives here, once:

* typed variable registration with units and descriptions (pythonfmu 0.7 has
  no ``unit`` attribute; :meth:`VargainSlave.to_xml` adds ``UnitDefinitions``,
  ``unit=`` attributes and a complete ``ModelStructure`` with explicit
  ``Outputs`` dependencies and ``InitialUnknowns``, so the built
  modelDescription is complete without post-processing the archive);
* **one guard for every FMI entry point** (:func:`_entry`): each method that
  pythonfmu's C++ bridge calls (``get_real`` .. ``set_string``,
  ``setup_experiment``, ``enter/exit_initialization_mode``, ``do_step``,
  ``terminate``, ``_get_fmu_state``, ``_set_fmu_state`` and the class-level
  ``_fmu_state_to_bytes`` / ``_fmu_state_from_bytes``) runs inside it.  A data
  fault in ``fmi2DoStep`` (a non-finite input) is logged with ``fmi2Error``
  status and the step returns ``fmi2Discard``; anything else that stops a call
  -- a refusal (:class:`FmiCallError`: an unknown or wrongly typed value
  reference, a write to an output or to a fixed parameter after
  initialization, an invalid parameter, a step the component cannot honour, a
  non-finite state or output, a foreign or damaged FMU state) or an
  unexpected exception -- is first logged with ``fmi2Error`` status
  (category ``logStatusError``; the message names the FMI call, the variable
  or value and what is allowed), then raised into pythonfmu through
  :meth:`VargainSlave._fail`, the only reference-safe way to fail a call
  (below).  pythonfmu 0.7.0 reports it as ``fmi2Fatal``; vargain's front
  library (``orchestrator/fmu_build/fmi2_teardown_shim.c``, the FMU's Linux
  binary) reports it as ``fmi2Error``: the instance stays usable;
* reference-safe failure.  pythonfmu's ``handle_py_exception`` releases the
  instance, its class and its log queue (``cleanPyObject``) without clearing
  its pointers, and releases them again in ``fmi2FreeInstance``.
  :meth:`VargainSlave._fail` gives each of the three one reference owned by
  nobody before raising (``Py_IncRef``), which exactly balances that extra
  release: the instance stays alive and usable after the failed call and is
  freed by ``fmi2FreeInstance`` as usual.  The class-level state calls run on
  the class, not on an instance: every instance pythonfmu creates therefore
  gets a class of its own (:meth:`VargainSlave.next_instance_class`, bound by
  the FMU's entry script at every ``findClass``; :meth:`VargainSlave._own_class`),
  whose failure path knows the instance to log to and to balance;
* FMU states (:class:`FmuState`): a state carries the FMU's identity (model
  identifier and GUID) and everything the instance needs to continue,
  parameters included; restoring rebuilds the core from the state's
  parameters where they differ.  Serialized states are a versioned binary
  envelope (:func:`state_to_bytes`) around JSON -- never pickle;
* logging that reaches the master's default logger.  pythonfmu forwards
  queued log messages only while the host enabled debug logging
  (``loggingOn`` / ``fmi2SetDebugLogging``); fmpy's ``simulate_fmu`` and
  ``fmpy simulate`` do not.  The front library keeps pythonfmu's forwarding
  on and filters: messages with status ``fmi2Warning`` or worse always reach
  the host's logger, the others only with debug logging on.  Messages use the
  declared categories ``logStatusError``, ``logStatusWarning`` and ``logInfo``;
* a work-around for pythonfmu 0.7.0's ``findClass`` (``PySlaveInstance.cpp``),
  which calls ``Py_DECREF`` on the *borrowed* module dictionary of the FMU
  script at every ``fmi2Instantiate``.  The second instantiation in one
  process then reads a freed dictionary and crashes the host.
  :meth:`VargainSlave.__init_subclass__` runs each time that code re-executes
  the script and takes one extra reference, which exactly balances the
  erroneous decrement (see ``docs/fmus.md``).

This module imports pythonfmu and must only be imported inside FMUs and by the
FMU build.
"""

from __future__ import annotations

import ctypes
import functools
import hashlib
import importlib
import json
import math
import struct
import sys
import weakref
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path
from typing import Any, NoReturn
from xml.etree.ElementTree import Element, SubElement, iterparse

import numpy as np
from pythonfmu import Fmi2Causality, Fmi2Slave, Fmi2Variability
from pythonfmu.enums import Fmi2Status
from pythonfmu.variables import Boolean, Integer, Real, String

from vargain import native
from vargain.records import flatten_record, record_to_flat, renamed

# Module dictionaries pinned against pythonfmu 0.7.0's extra Py_DECREF (see above).
_PINNED_MODULE_DICTS: list[dict[str, Any]] = []

#: pip name of every third-party module an FMU may import (for install hints).
PIP_NAMES = {"pinocchio": "pin", "numpy": "numpy"}

#: Most internal steps (law samples, RK4 substeps) one FMI call may run.  A
#: whole 20 s experiment of the papers at T = 2.5 ms is 8000 samples, so one
#: ``fmi2DoStep`` may cover any of them; at the laws' and the plant's cost per
#: internal step (tens of microseconds, BENCHMARKS.md) the bound keeps every
#: call below about a second, so no value a host sends can hang it.
MAX_INTERNAL_STEPS = 10_000

#: First bytes of a serialized vargain FMU state, and the version of its layout.
STATE_MAGIC = b"VGFMUST\x00"
STATE_FORMAT_VERSION = 1
# magic, format version, identity length | identity | payload length | payload | SHA-256
_STATE_HEAD = struct.Struct("<8sHH")
_STATE_LENGTH = struct.Struct("<Q")
_STATE_DIGEST = 32

_incref = ctypes.pythonapi.Py_IncRef
_incref.argtypes = [ctypes.py_object]
_incref.restype = None


class FmiCallError(ValueError):
    """A call the FMU refuses: logged with ``fmi2Error`` status, then the call fails."""


class StepSizeError(FmiCallError):
    """A communication step the component cannot honour (``fmi2DoStep`` fails)."""


class NonFiniteError(FmiCallError):
    """A state or output became NaN or infinite (the call that produced it fails)."""


class StateError(FmiCallError):
    """An FMU state (or its bytes) that this FMU cannot restore."""


class MissingPackageError(ImportError):
    """A Python package an FMU needs is not installed in the host's Python."""


def missing_package_message(module: str, fmu: str, why: str = "") -> str:
    """The message of a :class:`MissingPackageError`: package, reason and install command."""
    pip_name = PIP_NAMES.get(module, module)
    reason = f" ({why})" if why else ""
    return (
        f"{fmu} needs the Python package {module!r}{reason}, which the Python "
        f"running this FMU ({sys.executable or 'embedded'}) cannot import; install it "
        f"into that Python: pip install {pip_name}"
    )


def check_finite(time: float, vectors: Iterable[tuple[str, Sequence[float]]]) -> None:
    """Raise :class:`NonFiniteError` naming the first NaN/inf element of ``vectors``.

    ``vectors`` are ``(name, values)`` pairs (``("q", [..])``); the message
    names the element (``q[2]``), its value and the time.
    """
    for name, values in vectors:
        for i, v in enumerate(values):
            if not math.isfinite(v):
                raise NonFiniteError(
                    f"{name}[{i + 1}] = {v!r} at t={time:.6g} s is not finite; "
                    "states and outputs must stay finite"
                )


def ranges(vrs: Iterable[int]) -> str:
    """``0..3, 7, 9..12``: a short text of a set of value references."""
    out: list[str] = []
    items = sorted(set(vrs))
    i = 0
    while i < len(items):
        j = i
        while j + 1 < len(items) and items[j + 1] == items[j] + 1:
            j += 1
        out.append(str(items[i]) if i == j else f"{items[i]}..{items[j]}")
        i = j + 1
    return ", ".join(out) if out else "none"


# ---------------------------------------------------------------------- FMU states
class FmuState:
    """An FMU state: the FMU's identity and the instance's data (plain JSON values).

    ``identity`` is ``(model identifier, GUID)``; ``payload`` is what
    :meth:`VargainSlave._state_payload` returned.  States are checked by
    duck typing (:func:`_state_parts`), so a state taken by another copy of the
    same FMU in the process is accepted, and one of another FMU refused.
    """

    __slots__ = ("identity", "payload")
    vargain_fmu_state = True

    def __init__(self, identity: tuple[str, str], payload: dict[str, Any]) -> None:
        self.identity = identity
        self.payload = payload


class RejectedState:
    """What ``fmi2DeSerializeFMUstate`` gives where it cannot fail (see :func:`_class_entry`)."""

    __slots__ = ("reason",)
    #: Recognized by attribute, like FmuState: a copy of this module in another
    #: extraction of the FMU has its own class.
    vargain_rejected_state = True

    def __init__(self, reason: BaseException) -> None:
        self.reason = str(reason)


def _state_parts(state: Any, call: str, label: str) -> tuple[tuple[str, str], dict[str, Any]]:
    if getattr(state, "vargain_rejected_state", False) is True:
        raise StateError(f"{call}: the state was refused when read: {state.reason}")
    if getattr(state, "vargain_fmu_state", False) is not True:
        raise StateError(
            f"{call}: the state is not a vargain FMU state (a {type(state).__name__}); "
            f"only states that {label} returned from fmi2GetFMUstate or "
            "fmi2DeSerializeFMUstate can be used"
        )
    identity, payload = state.identity, state.payload
    if not (isinstance(identity, tuple) and isinstance(payload, dict)):
        raise StateError(f"{call}: the state object is damaged")
    return identity, payload


def state_to_bytes(identity: tuple[str, str], payload: dict[str, Any]) -> bytes:
    """Serialize a state: magic, format version, identity, length, JSON payload, SHA-256.

    The JSON text of the payload writes floats with ``repr`` (shortest exact
    round trip), so a state read back continues to the bit.
    """
    ident = json.dumps(list(identity)).encode("utf-8")
    body = json.dumps(payload, separators=(",", ":")).encode("utf-8")
    head = (
        _STATE_HEAD.pack(STATE_MAGIC, STATE_FORMAT_VERSION, len(ident))
        + ident
        + _STATE_LENGTH.pack(len(body))
    )
    blob = head + body
    return blob + hashlib.sha256(blob).digest()


def state_from_bytes(data: bytes, identity: tuple[str, str]) -> dict[str, Any]:
    """The payload of serialized state ``data`` if it is an intact state of ``identity``.

    Raises
    ------
    StateError
        The bytes are not a vargain state, a state of another format version,
        truncated or altered (length or checksum), or the state of another FMU
        (model identifier or GUID differ).
    """
    what = f"fmi2DeSerializeFMUstate: {len(data)} bytes"
    if len(data) < _STATE_HEAD.size or not data.startswith(STATE_MAGIC):
        raise StateError(
            f"{what} are not a serialized vargain FMU state (they start with "
            f"{data[:48]!r}, not with {STATE_MAGIC!r})"
        )
    _, version, ident_len = _STATE_HEAD.unpack_from(data)
    if version != STATE_FORMAT_VERSION:
        raise StateError(
            f"{what}: state format version {version} is not supported "
            f"(this FMU reads version {STATE_FORMAT_VERSION})"
        )
    body_at = _STATE_HEAD.size + ident_len + _STATE_LENGTH.size
    if len(data) < body_at + _STATE_DIGEST:
        raise StateError(
            f"{what} are truncated: the header alone needs {body_at + _STATE_DIGEST} bytes"
        )
    (body_len,) = _STATE_LENGTH.unpack_from(data, body_at - _STATE_LENGTH.size)
    expected = body_at + body_len + _STATE_DIGEST
    if len(data) != expected:
        raise StateError(
            f"{what}: the header announces a state of {expected} bytes; "
            "the bytes are truncated or extended"
        )
    blob, digest = data[:-_STATE_DIGEST], data[-_STATE_DIGEST:]
    if hashlib.sha256(blob).digest() != digest:
        raise StateError(f"{what}: the checksum does not match; the bytes were altered")
    try:
        theirs = tuple(json.loads(data[_STATE_HEAD.size : _STATE_HEAD.size + ident_len]))
    except ValueError as exc:
        raise StateError(f"{what}: the identity is unreadable ({exc})") from None
    if theirs != identity:
        raise StateError(
            f"{what} are a state of FMU {theirs[0] if theirs else '?'} "
            f"(GUID {theirs[1] if len(theirs) > 1 else '?'}), not of this FMU "
            f"{identity[0]} (GUID {identity[1]}); a state can only be restored into "
            "the FMU build that took it"
        )
    try:
        payload = json.loads(data[body_at : body_at + body_len])
    except (ValueError, RecursionError) as exc:
        raise StateError(f"{what}: the state data are unreadable ({exc})") from None
    if not isinstance(payload, dict):
        raise StateError(f"{what}: the state data are not a record")
    return payload


def _state_identity(data: bytes) -> tuple[str, str] | None:
    """The (model identifier, GUID) a serialized state names, unchecked (None if unreadable)."""
    try:
        _, _, ident_len = _STATE_HEAD.unpack_from(data)
        ident = json.loads(data[_STATE_HEAD.size : _STATE_HEAD.size + ident_len])
        return (str(ident[0]), str(ident[1]))
    except (struct.error, ValueError, TypeError, IndexError, KeyError, RecursionError):
        return None


@functools.cache
def _build_guid(resources: str) -> str:
    """The GUID in ``modelDescription.xml`` beside ``resources`` ('' if there is none)."""
    path = Path(resources).parent / "modelDescription.xml"
    try:
        for _, element in iterparse(path, events=("start",)):
            return element.get("guid", "")
    except (OSError, SyntaxError):
        return ""
    return ""


# ---------------------------------------------------------------------- the guard
def _entry(call: str) -> Callable[[Callable[..., Any]], Callable[..., Any]]:
    """Run an instance method pythonfmu calls inside the guard (see module docstring)."""

    def wrap(method: Callable[..., Any]) -> Callable[..., Any]:
        @functools.wraps(method)
        def entry(self: VargainSlave, *args: Any) -> Any:
            try:
                return method(self, *args)
            except BaseException as exc:  # noqa: BLE001 - nothing may escape unbalanced
                return self._refuse(call, exc, args)

        entry.fmi_call = call  # type: ignore[attr-defined]
        return entry

    return wrap


def _class_entry(
    call: str, fallback: Callable[[BaseException], Any]
) -> Callable[[Callable[..., Any]], classmethod]:
    """The guard for the class-level state calls: the failure goes to the class's instance.

    If two live instances share the class (:meth:`VargainSlave._own_class`), or
    no live instance of the class is known, the failing one cannot be told: the
    call then returns ``fallback(exc)`` instead of failing, and the refusal comes
    at the next instance call that uses the result (never an exception into
    pythonfmu with no reason logged, which the host would see as fmi2Fatal).
    """

    def wrap(method: Callable[..., Any]) -> classmethod:
        @functools.wraps(method)
        def entry(cls: type[VargainSlave], *args: Any) -> Any:
            try:
                return method(cls, *args)
            except BaseException as exc:  # noqa: BLE001 - nothing may escape unbalanced
                owner = cls.__dict__.get("_vargain_owner")
                instance = owner() if owner is not None else None
                if instance is None or cls.__dict__.get("_vargain_shared"):
                    return fallback(exc)
                return instance._refuse(call, exc, args)

        entry.fmi_call = call  # type: ignore[attr-defined]
        return classmethod(entry)

    return wrap


#: SI decomposition of every unit vargain declares (FMI 2.0 BaseUnit exponents).
UNIT_DEFINITIONS: dict[str, dict[str, int]] = {
    "rad": {"rad": 1},
    "rad/s": {"rad": 1, "s": -1},
    "rad/s2": {"rad": 1, "s": -2},
    "rad.s": {"rad": 1, "s": 1},
    "N.m": {"kg": 1, "m": 2, "s": -2},
    "N.m/rad": {"kg": 1, "m": 2, "s": -2, "rad": -1},
    "N.m.s/rad": {"kg": 1, "m": 2, "s": -1, "rad": -1},
    "N.m/(rad.s)": {"kg": 1, "m": 2, "s": -3, "rad": -1},
    "N.m.s": {"kg": 1, "m": 2, "s": -1},
    "kg": {"kg": 1},
    "kg.m2": {"kg": 1, "m": 2},
    "m": {"m": 1},
    "s": {"s": 1},
    "1/rad": {"rad": -1},
    "s/rad": {"s": 1, "rad": -1},
    "1/s": {"s": -1},
    "rad/(N.m)": {"rad": 1, "kg": -1, "m": -2, "s": 2},
    "rad/(N.m.s)": {"rad": 1, "kg": -1, "m": -2, "s": 3},
    "N.m.s2/rad2": {"kg": 1, "m": 2, "rad": -2},
}


def _item(store: Any, i: int) -> float:
    return float(store[i])


def _item_of(values: Callable[[], Sequence[float]], i: int) -> float:
    return float(values()[i])


def _set_and_notify(
    setter: Callable[[float], None], on_set: Callable[[], None] | None, value: float
) -> None:
    setter(value)
    if on_set is not None:
        on_set()


#: Most distinct value-reference lists whose plans an instance keeps (a master
#: uses a handful; a host reading ever new combinations must not grow memory).
_MAX_PLANS = 64


def _cache_plan(cache: dict[tuple[int, ...], Any], key: tuple[int, ...], plan: Any) -> None:
    if len(cache) >= _MAX_PLANS:
        cache.clear()
    cache[key] = plan


def indexed(name: str, i: int) -> str:
    """Structured FMI name of the ``i``-th (0-based) element: ``q[1]`` for ``i=0``."""
    return f"{name}[{i + 1}]"


class VargainSlave(Fmi2Slave):
    """Base class of every vargain FMU (an adapter: no physics or control here).

    Subclasses register their variables with :meth:`add_real` and friends, and
    implement the hooks :meth:`_initialize`, :meth:`_do_step`,
    :meth:`_state_payload` and :meth:`_restore_payload` (and optionally
    :meth:`_setup_experiment`).  The FMI entry points themselves are defined
    here only, each inside the guard (:func:`_entry`); a subclass that
    overrides one is refused when it is defined.  Everything else -- units,
    dependencies, error containment, logging, FMU states -- is handled here.
    """

    author = "vargain"
    license = "MIT"
    version = "0.1.0"
    log_categories = {
        **Fmi2Slave.log_categories,
        "logInfo": "Information on how the FMU uses its inputs and parameters (fmi2OK).",
    }

    def __init_subclass__(cls, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        for name, attr in vars(cls).items():
            if getattr(getattr(VargainSlave, name, None), "fmi_call", None) and not getattr(
                getattr(attr, "__func__", attr), "fmi_call", None
            ):
                raise TypeError(
                    f"{cls.__name__}.{name} overrides an FMI entry point of VargainSlave; "
                    "implement the hook it calls instead"
                )
        if cls.__dict__.get("_vargain_per_instance"):
            return  # made by _own_class: findClass never executes it
        module = sys.modules.get(cls.__module__)
        if module is not None:
            _PINNED_MODULE_DICTS.append(module.__dict__)

    def __init__(self, **kwargs: Any) -> None:
        # pythonfmu's C++ bridge passes its logger (one per component); nothing
        # else (the FMU build, tests calling the class) does.  Only then do
        # failures need balancing.  _own_class comes first: see there.
        self._under_pythonfmu = "logger" in kwargs
        self._logger_id = kwargs.get("logger")
        self._own_class()
        super().__init__(**kwargs)
        self._units: dict[str, str] = {}
        self._depends_on: dict[str, tuple[str, ...]] = {}
        self._initial_depends_on: dict[str, tuple[str, ...] | None] = {}
        self._names: dict[str, int] = {}
        self._flat: dict[str, Any] = {}
        self._initialized = False
        self._init_error: str | None = None
        # vector variables: vr -> (values source, index) / (setter, on_set callback)
        self._vector_out: dict[int, tuple[Callable[[], Sequence[float]], int, int]] = {}
        self._vector_in: dict[int, tuple[Callable[[float], None], Callable[[], None] | None]] = {}
        # vector inputs: vr -> (store, index), for the one-slice setReal plans
        self._vector_in_slot: dict[int, tuple[Any, int]] = {}
        self._get_plans: dict[tuple[int, ...], Callable[[], list[float]]] = {}
        self._set_plans: dict[tuple[int, ...], Callable[[list[float]], None]] = {}
        self._identity = (type(self).__name__, _build_guid(str(self.resources or "/")))
        type(self)._vargain_identity = self._identity  # the class-level state calls read it
        self._log_refused_cores()

    def _log_refused_cores(self) -> None:
        """Log the compiled cores :mod:`vargain.native` refused (damaged, no digest) as warnings.

        Cores load when the FMU's modules are imported (before ``fmi2Instantiate``
        returns) or when a core is built from the parameters; both paths end here.
        """
        for message in native.take_refusals():
            self.log_warning(message)

    def _own_class(self) -> None:
        """Make the class pythonfmu's ``findClass`` hands out next a new one of its own.

        pythonfmu calls the state (de)serialization on the instance's class, so
        that class must know its single instance (its failure is logged to it
        and balanced for it, :meth:`_fail`).  The first instance gets the
        class of the FMU script, each later one a fresh subclass with the same
        name (the model identifier); ``fmi2Reset`` re-creates the instance from
        the same class and takes its place (same component, same logger).

        It runs first in ``__init__``, right after ``findClass``; should two
        threads' instantiations still interleave there, two live components
        share a class: it is marked, and its class-level calls then never
        fail (:func:`_class_entry`).
        """
        cls = type(self)
        previous = cls.__dict__.get("_vargain_owner")
        previous = previous() if previous is not None else None
        if (
            self._under_pythonfmu
            and previous is not None
            and getattr(previous, "_logger_id", None) != self._logger_id
        ):
            cls._vargain_shared = True
        cls._vargain_owner = weakref.ref(self)
        if not self._under_pythonfmu:
            return
        module = sys.modules.get(cls.__module__)
        if module is not None and module.__dict__.get(cls.__name__) is cls:
            setattr(module, cls.__name__, cls.next_instance_class())

    @classmethod
    def next_instance_class(cls) -> type[VargainSlave]:
        """A fresh subclass of the FMU's class, with its name, for the next instance.

        What pythonfmu's ``findClass`` should hand to the next ``fmi2Instantiate``
        (:meth:`_own_class` binds it where the FMU script's class was; a loader
        that binds the class itself at every ``findClass`` binds this instead).
        """
        base = cls.__bases__[0] if cls.__dict__.get("_vargain_per_instance") else cls
        return type(
            cls.__name__,
            (base,),
            {
                "_vargain_per_instance": True,
                "__module__": cls.__module__,
                "__qualname__": cls.__qualname__,
            },
        )

    # ------------------------------------------------------------------ variables
    def _register(self, var: Any, unit: str | None) -> None:
        if unit is not None:
            if unit not in UNIT_DEFINITIONS:
                raise KeyError(f"unit {unit!r} is not in UNIT_DEFINITIONS")
            self._units[var.name] = unit
        self._names[var.name] = len(self.vars)
        self.register_variable(var, nested=False)
        self._get_plans.clear()
        self._set_plans.clear()

    def add_real(
        self,
        name: str,
        causality: Fmi2Causality,
        getter: Callable[[], float],
        setter: Callable[[float], None] | None = None,
        *,
        unit: str | None = None,
        description: str | None = None,
        variability: Fmi2Variability | None = None,
    ) -> None:
        """Register a Real variable backed by ``getter`` / ``setter``."""
        if variability is None:
            variability = (
                Fmi2Variability.fixed
                if causality == Fmi2Causality.parameter
                else Fmi2Variability.continuous
            )
        self._register(
            Real(
                name,
                causality=causality,
                variability=variability,
                description=description,
                getter=getter,
                setter=setter,
            ),
            unit,
        )

    def add_real_vector(
        self,
        name: str,
        n: int,
        causality: Fmi2Causality,
        *,
        values: Callable[[], Sequence[float]] | None = None,
        store: Any = None,
        on_set: Callable[[], None] | None = None,
        unit: str | None = None,
        description: str | None = None,
    ) -> None:
        """Register the Real variables ``name[1]`` .. ``name[n]`` of one signal vector.

        Outputs give ``values``, a callable returning the current ``n`` floats:
        one ``fmi2GetReal`` calls it once for all the elements it reads.
        Inputs give ``store``, a mutable sequence of ``n`` floats the elements
        are written into, and optionally ``on_set``, called once after every
        ``fmi2SetReal`` that wrote into it.  The variables are ordinary
        scalars to pythonfmu and the host; only the hot path is vectorised.
        A ``{joint}`` in ``description`` becomes the element's 1-based index.
        """
        template = description
        for i in range(n):
            var_name = indexed(name, i)
            if template is not None:
                description = template.replace("{joint}", str(i + 1))
            if causality == Fmi2Causality.input:
                if store is None:
                    raise ValueError(f"input vector {name} needs a store")
                setter = functools.partial(store.__setitem__, i)
                self.add_real(
                    var_name,
                    causality,
                    getter=functools.partial(_item, store, i),
                    setter=functools.partial(_set_and_notify, setter, on_set),
                    unit=unit,
                    description=description,
                )
                self._vector_in[self._names[var_name]] = (setter, on_set)
                self._vector_in_slot[self._names[var_name]] = (store, i)
            else:
                if values is None:
                    raise ValueError(f"output vector {name} needs a values source")
                self.add_real(
                    var_name,
                    causality,
                    getter=functools.partial(_item_of, values, i),
                    unit=unit,
                    description=description,
                )
                self._vector_out[self._names[var_name]] = (values, i, n)

    def add_parameter(
        self,
        name: str,
        kind: str,
        getter: Callable[[], Any],
        setter: Callable[[Any], None],
        *,
        unit: str | None = None,
        description: str | None = None,
    ) -> None:
        """Register a fixed parameter of FMI type ``kind`` (real/integer/boolean/string)."""
        types = {"real": Real, "integer": Integer, "boolean": Boolean, "string": String}
        var = types[kind](
            name,
            causality=Fmi2Causality.parameter,
            variability=Fmi2Variability.fixed,
            description=description,
            getter=getter,
            setter=setter,
        )
        self._register(var, unit if kind == "real" else None)

    def add_record_parameters(
        self,
        record: Any,
        *,
        skip: tuple[str, ...] = (),
        rename: dict[str, str] | None = None,
        units: dict[str, str | None] | None = None,
    ) -> None:
        """Expose every field of a frozen parameter record as fixed FMI parameters.

        The values live in ``self._flat`` (flat name -> value, see
        :mod:`vargain.records`); the core is built from them at
        ``fmi2ExitInitializationMode``.  ``rename`` maps field names to FMI base
        names where a field would collide with an output (``kp`` -> ``Kp``);
        ``units`` overrides a field's unit.  Setting a parameter after
        initialization fails the call (FMI 2.0: ``fixed`` parameters may only
        change before initialization; :meth:`_check_access`).
        """
        rename = rename or {}
        units = units or {}
        self._flat = record_to_flat(record, skip=skip)
        for var in flatten_record(record, skip=skip):
            fmi = renamed(var.name, rename)

            def getter(name: str = var.name) -> Any:
                return self._flat[name]

            def setter(value: Any, name: str = var.name) -> None:
                self._flat[name] = value

            self.add_parameter(
                fmi,
                var.kind,
                getter,
                setter,
                unit=units.get(var.field, var.unit),
                description=var.description,
            )

    def declare_dependencies(
        self,
        outputs: Iterable[str],
        inputs: Iterable[str],
        *,
        initial: Iterable[str] | None = None,
    ) -> None:
        """Declare that ``outputs`` depend directly on ``inputs`` (FMI ModelStructure).

        ``initial`` lists the knowns an output depends on during initialization
        (defaults to the same inputs plus every parameter).
        """
        ins = tuple(inputs)
        init = None if initial is None else tuple(initial)
        for out in outputs:
            self._depends_on[out] = ins
            self._initial_depends_on[out] = init

    # ------------------------------------------------------------------ variable access
    def _check_access(self, call: str, kind: type, vrs: Sequence[int], write: bool) -> list[Any]:
        """The variables ``vrs`` of FMI type ``kind``, or :class:`FmiCallError` naming the bad one.

        A value reference must exist and have the call's type; a write must go
        to an input or a parameter, and to a parameter only before
        ``fmi2ExitInitializationMode`` (FMI 2.0 ``fixed`` variability).
        """
        out = []
        for vr in vrs:
            var = self.vars.get(vr)
            if var is None or not isinstance(var, kind):
                of_kind = ranges(k for k, v in self.vars.items() if isinstance(v, kind))
                what = (
                    "is not a variable"
                    if var is None
                    else f"is {var.name}, a {type(var).__name__} variable"
                )
                raise FmiCallError(
                    f"{call}: value reference {vr} {what} of {self.fmu_label} "
                    f"({kind.__name__} variables: {of_kind})"
                )
            if write:
                settable = (Fmi2Causality.input, Fmi2Causality.parameter)
                if var.causality not in settable or var.setter is None:
                    can = ranges(
                        k
                        for k, v in self.vars.items()
                        if isinstance(v, kind) and v.causality in settable
                    )
                    raise FmiCallError(
                        f"{call}: {var.name} (value reference {vr}, causality "
                        f"{var.causality.name}) of {self.fmu_label} cannot be set "
                        f"({kind.__name__} inputs and parameters: {can})"
                    )
                if var.causality == Fmi2Causality.parameter and self._initialized:
                    raise FmiCallError(
                        f"{call}: parameter {var.name} (value reference {vr}) is fixed and "
                        "cannot change after initialization (FMI 2.0: fixed parameters "
                        "are set before fmi2ExitInitializationMode)"
                    )
            out.append(var)
        return out

    def _get(self, call: str, kind: type, convert: Callable[[Any], Any], vrs: list[int]) -> list:
        return [convert(var.getter()) for var in self._check_access(call, kind, vrs, False)]

    def _set(self, call: str, kind: type, vrs: list[int], values: list) -> None:
        variables = self._check_access(call, kind, vrs, True)
        for var, value in zip(variables, values):  # noqa: B905 - pythonfmu passes equal lengths
            if kind is String and not isinstance(value, str):
                raise FmiCallError(f"{call}: {var.name} needs a string; got {value!r}")
            var.setter(value)

    @_entry("fmi2GetInteger")
    def get_integer(self, vrs: list[int]) -> list[int]:
        """FMI getInteger (checked by :meth:`_check_access`)."""
        return self._get("fmi2GetInteger", Integer, int, vrs)

    @_entry("fmi2GetBoolean")
    def get_boolean(self, vrs: list[int]) -> list[bool]:
        """FMI getBoolean (checked by :meth:`_check_access`)."""
        return self._get("fmi2GetBoolean", Boolean, bool, vrs)

    @_entry("fmi2GetString")
    def get_string(self, vrs: list[int]) -> list[str]:
        """FMI getString (checked by :meth:`_check_access`)."""
        return self._get("fmi2GetString", String, str, vrs)

    @_entry("fmi2SetInteger")
    def set_integer(self, vrs: list[int], values: list[int]) -> None:
        """FMI setInteger (checked by :meth:`_check_access`)."""
        self._set("fmi2SetInteger", Integer, vrs, values)

    @_entry("fmi2SetBoolean")
    def set_boolean(self, vrs: list[int], values: list[bool]) -> None:
        """FMI setBoolean (checked by :meth:`_check_access`)."""
        self._set("fmi2SetBoolean", Boolean, vrs, values)

    @_entry("fmi2SetString")
    def set_string(self, vrs: list[int], values: list[str]) -> None:
        """FMI setString (checked by :meth:`_check_access`)."""
        self._set("fmi2SetString", String, vrs, values)

    @_entry("fmi2GetReal")
    def get_real(self, vrs: list[int]) -> list[float]:
        """FMI getReal through a plan cached per requested ``vrs``.

        Consecutive elements of one vector variable (:meth:`add_real_vector`)
        are read with one call of its source; any other Real with its getter.
        The plan is made (and ``vrs`` checked, :meth:`_check_access`) once per
        distinct ``vrs``.
        """
        key = tuple(vrs)
        plan = self._get_plans.get(key)
        if plan is None:
            self._check_access("fmi2GetReal", Real, vrs, False)
            plan = self._plan_get(vrs)
            _cache_plan(self._get_plans, key, plan)
        return plan()

    def _plan_get(self, vrs: list[int]) -> Callable[[], list[float]]:
        runs: list[tuple[Callable[[], Any], list[int] | None]] = []
        for vr in vrs:
            member = self._vector_out.get(vr)
            if member is None:
                runs.append((self.vars[vr].getter, None))  # checked by _check_access
            elif runs and runs[-1][0] is member[0] and runs[-1][1] is not None:
                runs[-1][1].append(member[1])
            else:
                runs.append((member[0], [member[1]]))
        sizes = {id(m[0]): m[2] for m in self._vector_out.values()}
        # idx () marks a run that reads a whole vector in order (extended as is)
        frozen = tuple(
            (src, None if idx is None else () if idx == list(range(sizes[id(src)])) else tuple(idx))
            for src, idx in runs
        )
        if len(frozen) > 0 and all(idx == () for _, idx in frozen):
            sources = tuple(src for src, _ in frozen)

            def plan_whole() -> list[float]:  # whole vectors only: the common case
                out: list[float] = []
                for src in sources:
                    out += src()
                return out

            return plan_whole

        def plan() -> list[float]:
            out: list[float] = []
            for src, idx in frozen:
                if idx is None:
                    out.append(float(src()))
                elif idx:
                    vals = src()
                    out.extend([vals[i] for i in idx])
                else:
                    out += src()
            return out

        return plan

    @_entry("fmi2SetReal")
    def set_real(self, vrs: list[int], values: list[float]) -> None:
        """FMI setReal through a plan cached per ``vrs`` (the mirror of :meth:`get_real`).

        The plans are dropped whenever the instance is initialized or restored,
        so a plan checked before initialization never writes a fixed parameter
        after it.
        """
        key = tuple(vrs)
        plan = self._set_plans.get(key)
        if plan is None:
            self._check_access("fmi2SetReal", Real, vrs, True)
            plan = self._plan_set(vrs)
            _cache_plan(self._set_plans, key, plan)
        plan(values)

    def _set_initialized(self, initialized: bool) -> None:
        self._initialized = initialized
        self._set_plans.clear()  # their access checks depend on it

    def _plan_set(self, vrs: list[int]) -> Callable[[list[float]], None]:
        setters: list[Callable[[float], None]] = []
        callbacks: list[Callable[[], None]] = []
        for vr in vrs:
            member = self._vector_in.get(vr)
            if member is None:
                setters.append(self.vars[vr].setter)  # checked by _check_access
            else:
                setters.append(member[0])
                if member[1] is not None and member[1] not in callbacks:
                    callbacks.append(member[1])
        frozen_setters, frozen_callbacks = tuple(setters), tuple(callbacks)
        span = self._contiguous_span(vrs)
        if span is not None:
            flat, start, stop = span

            def plan_span(values: list[float]) -> None:  # one slice of one float block
                flat[start:stop] = values
                for callback in frozen_callbacks:
                    callback()

            return plan_span

        def plan(values: list[float]) -> None:
            for setter, value in zip(frozen_setters, values):  # noqa: B905 - equal lengths
                setter(value)
            for callback in frozen_callbacks:
                callback()

        return plan

    def _contiguous_span(self, vrs: list[int]) -> tuple[np.ndarray, int, int] | None:
        """``(flat, start, stop)`` if ``vrs`` are, in order, consecutive elements of
        one float64 block (vector-input stores that are views of one array,
        such as the controller's), else None.

        Writing ``flat[start:stop] = values`` is then what the element setters
        do, in one call (a list of floats assigned to float64 elements).
        """
        addresses = []
        base = None
        for vr in vrs:
            slot = self._vector_in_slot.get(vr)
            if slot is None:
                return None
            store, i = slot
            if type(store) is not np.ndarray or store.dtype != np.float64 or store.ndim != 1:
                return None
            root = store if store.base is None else store.base
            if base is None:
                base = root
            if root is not base:
                return None
            addresses.append(store.__array_interface__["data"][0] + i * store.strides[0])
        if (
            base is None
            or type(base) is not np.ndarray
            or base.dtype != np.float64
            or not base.flags.c_contiguous
        ):
            return None
        step = base.itemsize
        if any(b - a != step for a, b in zip(addresses, addresses[1:])):  # noqa: B905
            return None
        flat = base.reshape(-1)  # a view: writes reach the stores
        start = (addresses[0] - base.__array_interface__["data"][0]) // step
        return flat, start, start + len(vrs)

    # ------------------------------------------------------------------ logging
    @property
    def fmu_label(self) -> str:
        """The FMU's name (``pdv3``), from its entry module ``vargain_fmu_pdv3``."""
        module = type(self).__module__
        prefix = "vargain_fmu_"
        return module[len(prefix) :] if module.startswith(prefix) else type(self).__name__

    def _emit(self, status: Fmi2Status, category: str, message: str) -> None:
        # pythonfmu hands the text on as a printf format; the front library
        # passes it to the host as text (every '%' doubled there, once).
        self.log(f"{self.instance_name}: {message}", status, category)

    def log_error(self, message: str) -> None:
        """Log ``message`` with ``fmi2Error`` status (category logStatusError).

        Reaches the host's logger whether or not debug logging is on.
        """
        self._emit(Fmi2Status.error, "logStatusError", message)

    def log_warning(self, message: str) -> None:
        """Log ``message`` with ``fmi2Warning`` status (category logStatusWarning).

        Reaches the host's logger whether or not debug logging is on.
        """
        self._emit(Fmi2Status.warning, "logStatusWarning", message)

    def log_info(self, message: str) -> None:
        """Log ``message`` with ``fmi2OK`` status (category logInfo; debug logging only)."""
        self._emit(Fmi2Status.ok, "logInfo", message)

    def _fail(self, exc: BaseException) -> NoReturn:
        """Raise ``exc`` into pythonfmu so that the current FMI call fails, reference-safely.

        The host sees ``fmi2Error`` (the front library's mapping of pythonfmu's
        ``fmi2Fatal``), and NULL from ``fmi2Instantiate``.  pythonfmu releases
        the instance, its class and its log queue once when it reports the
        exception and once more in ``fmi2FreeInstance``; one reference owned by
        nobody per failure (``Py_IncRef``) balances the first release, so the
        instance stays usable and is freed as usual.  During ``__init__``
        (``fmi2Instantiate``) pythonfmu holds no instance yet and releases only
        its own reference to the class: nothing to balance.
        """
        if self._under_pythonfmu and getattr(self, "_constructed", False):
            for obj in (self, type(self), self.log_queue):
                _incref(obj)
        raise exc

    def _get_log_queue(self) -> list[Any]:
        """The log queue, for pythonfmu: it then holds the instance (see :meth:`_fail`)."""
        self._constructed = True
        return self.log_queue

    def _refuse(self, call: str, exc: BaseException, args: tuple[Any, ...]) -> bool:
        """What the guard does with an exception that stopped FMI call ``call``.

        A data fault in ``fmi2DoStep`` (any exception but :class:`FmiCallError`
        and :class:`MissingPackageError`) is logged and the step discarded
        (returns False); everything else is logged and fails the call
        (:meth:`_fail`).  The message starts with the call (and for a step its
        time and size).
        """
        where = call
        if call == "fmi2DoStep" and len(args) == 2:
            where = f"{call} at t={args[0]:.6g} s (step {args[1]:.6g} s)"
        text = str(exc) or type(exc).__name__
        if text.startswith(call + ": "):
            text = text[len(call) + 2 :]
        text = f"{where}: {text}"
        self.log_error(text)
        if (
            call == "fmi2DoStep"
            and isinstance(exc, Exception)
            and not isinstance(exc, (FmiCallError, MissingPackageError))
        ):
            return False
        if not isinstance(exc, (FmiCallError, MissingPackageError)):
            exc = FmiCallError(text)
        self._fail(exc)

    def require_modules(self, *modules: str, why: str = "") -> None:
        """Import ``modules`` now; if one is missing, fail ``fmi2Instantiate``.

        Called from an adapter's ``__init__``: the error is logged (naming the
        package and the install command) and :class:`MissingPackageError`
        raised, so ``fmi2Instantiate`` returns NULL.
        """
        for module in modules:
            try:
                importlib.import_module(module)
            except ImportError as exc:
                message = missing_package_message(module, self.fmu_label, why)
                message += f"; the import failed with: {exc}"
                self.log_error(f"fmi2Instantiate failed: {message}")
                self._fail(MissingPackageError(message))

    # ------------------------------------------------------------------ life cycle
    @_entry("fmi2SetupExperiment")
    def setup_experiment(
        self, start_time: float, stop_time: float | None = None, tolerance: float | None = None
    ) -> None:
        """FMI setupExperiment: a finite start time, then :meth:`_setup_experiment`."""
        if not math.isfinite(start_time):
            raise FmiCallError(f"fmi2SetupExperiment: startTime must be finite; got {start_time!r}")
        self._setup_experiment(float(start_time))

    def _setup_experiment(self, start_time: float) -> None:
        """Hook: use the start time (default: ignored)."""

    @_entry("fmi2EnterInitializationMode")
    def enter_initialization_mode(self) -> None:
        """FMI enterInitializationMode (nothing to do: parameters are read at exit)."""

    @_entry("fmi2Terminate")
    def terminate(self) -> None:
        """FMI terminate (nothing to release: pythonfmu frees the instance)."""

    @_entry("fmi2DoStep")
    def do_step(self, current_time: float, step_size: float) -> bool:
        """FMI doStep inside the guard.

        A data fault (a non-finite input, a law error) is logged and the step
        returns ``False`` (``fmi2Discard``).  A step size the component cannot
        work with (:class:`StepSizeError`), a non-finite state or output
        (:class:`NonFiniteError`) and a doStep before or after a failed
        initialization fail the call (``fmi2Error``), so that masters that stop
        quietly on ``fmi2Discard`` (fmpy's ``simulate_fmu``) raise instead.
        """
        if self._init_error is not None:
            raise FmiCallError(f"fmi2DoStep: refused, {self._init_error}")
        if not self._initialized:
            raise FmiCallError(
                "fmi2DoStep: the instance is not initialized (call "
                "fmi2ExitInitializationMode first)"
            )
        if not (math.isfinite(step_size) and step_size > 0.0):
            raise StepSizeError(
                f"communication step size must be finite and > 0; got {step_size!r}"
            )
        self._do_step(current_time, step_size)
        return True

    def _do_step(self, current_time: float, step_size: float) -> None:  # pragma: no cover
        raise NotImplementedError

    @_entry("fmi2ExitInitializationMode")
    def exit_initialization_mode(self) -> None:
        """Build the core from the parameters; an invalid parameter fails the call.

        The error is logged with ``fmi2Error`` status (the message names the
        parameter, the value and the allowed range, and reaches the host's
        logger without debug logging) and the call fails.  The instance stays
        usable: a non-conforming host that steps it anyway gets ``fmi2Error``
        with the same message.  A missing package (pinocchio for gravity
        compensation) is reported with its install command.
        """
        self._init_error = None
        try:
            self._initialize()
        except Exception as exc:  # noqa: BLE001 - every failure is reported as one message
            detail = str(exc)
            if isinstance(exc, ImportError) and getattr(exc, "name", None):
                detail = missing_package_message(
                    exc.name.split(".")[0], self.fmu_label, "for these parameters"
                )
            self._init_error = f"initialization failed: {detail}"
            self._set_initialized(True)
            self._log_refused_cores()
            kind = MissingPackageError if isinstance(exc, ImportError) else FmiCallError
            raise kind(f"fmi2ExitInitializationMode: {self._init_error}") from None
        self._set_initialized(True)
        self._log_refused_cores()

    def _initialize(self) -> None:  # pragma: no cover
        raise NotImplementedError

    # ------------------------------------------------------------------ FMU state
    @_entry("fmi2GetFMUstate")
    def _get_fmu_state(self) -> FmuState:
        """FMI getFMUstate: the identity and a deep copy of everything needed to continue."""
        return FmuState(self._identity, self._full_payload())

    def _full_payload(self) -> dict[str, Any]:
        return {
            "initialized": self._initialized,
            "init_error": self._init_error,
            "flat": dict(self._flat),
            "slave": self._state_payload(),
        }

    @_entry("fmi2SetFMUstate")
    def _set_fmu_state(self, state: Any) -> None:
        """FMI setFMUstate: restore a state of this FMU, parameters included.

        A state of another FMU (or not a state) is refused.  If restoring fails
        half way (a crafted state), the instance returns to where it was.
        """
        identity, payload = _state_parts(state, "fmi2SetFMUstate", self.fmu_label)
        if identity != self._identity:
            raise StateError(
                f"fmi2SetFMUstate: the state belongs to FMU {identity[0]} (GUID "
                f"{identity[1]}), not to this FMU {self._identity[0]} (GUID "
                f"{self._identity[1]})"
            )
        before = self._full_payload()
        try:
            self._apply_payload(payload)
        except BaseException as exc:  # noqa: BLE001 - roll back, then report
            self._apply_payload(before)
            raise StateError(f"fmi2SetFMUstate: the state cannot be restored ({exc})") from None

    def _apply_payload(self, payload: dict[str, Any]) -> None:
        flat = payload["flat"]
        if not isinstance(flat, dict) or set(flat) != set(self._flat):
            raise StateError("its parameters are not those of this FMU")
        rebuild = flat != self._flat or not self._initialized
        self._flat = dict(flat)
        self._init_error = payload["init_error"]
        self._set_initialized(bool(payload["initialized"]))
        self._restore_payload(payload["slave"], rebuild and self._initialized)

    def _state_payload(self) -> dict[str, Any]:
        """Hook: the slave's dynamic state as plain JSON data (fresh objects)."""
        raise FmiCallError(f"{self.fmu_label} does not support FMU states")

    def _restore_payload(self, data: dict[str, Any], rebuild: bool) -> None:
        """Hook: restore :meth:`_state_payload` data; ``rebuild``: the parameters changed.

        ``self._flat`` already holds the state's parameters; with ``rebuild``
        the slave rebuilds its core from them as initialization does.
        """
        raise FmiCallError(f"{self.fmu_label} does not support FMU states")

    @_class_entry("fmi2SerializeFMUstate", lambda exc: b"")
    def _fmu_state_to_bytes(cls, state: Any) -> bytes:  # noqa: N805 - a classmethod
        """FMI serializeFMUstate (and its size): :func:`state_to_bytes`."""
        identity, payload = _state_parts(state, "fmi2SerializeFMUstate", cls.__name__)
        return state_to_bytes(identity, payload)

    @_class_entry("fmi2DeSerializeFMUstate", RejectedState)
    def _fmu_state_from_bytes(cls, data: bytes) -> FmuState:  # noqa: N805 - a classmethod
        """FMI deSerializeFMUstate: :func:`state_from_bytes` for this FMU's identity.

        The identity (model identifier, GUID) is the class's own, recorded by its
        instance (:meth:`__init__`): reading a state needs no live instance.
        """
        data = bytes(data)
        identity = getattr(cls, "_vargain_identity", None)
        if identity is None:
            # pythonfmu calls this on the class it found at fmi2Instantiate, which can be
            # another extraction's copy than the instance's own (never instantiated):
            # the state's own identity is read, its model identifier checked here and
            # its GUID by fmi2SetFMUstate on the instance.
            identity = _state_identity(data) or (cls.__name__, "")
            if identity[0] != cls.__name__:
                raise StateError(
                    f"fmi2DeSerializeFMUstate: {len(data)} bytes are a state of FMU "
                    f"{identity[0]}, not of this FMU {cls.__name__}"
                )
        payload = state_from_bytes(data, identity)
        return FmuState(identity, payload)

    # ------------------------------------------------------------------ XML
    def to_xml(self, model_options: dict[str, str] | None = None) -> Element:
        """Model description with units and a complete ModelStructure."""
        root = super().to_xml(model_options or {})
        self._add_units(root)
        self._rebuild_model_structure(root)
        return root

    def _add_units(self, root: Element) -> None:
        used = sorted(set(self._units.values()))
        if used:
            unit_defs = Element("UnitDefinitions")
            for unit in used:
                u = SubElement(unit_defs, "Unit", {"name": unit})
                SubElement(u, "BaseUnit", {k: str(v) for k, v in UNIT_DEFINITIONS[unit].items()})
            # FMI 2.0 order: UnitDefinitions come right after the model-type element.
            position = [child.tag for child in root].index("CoSimulation") + 1
            root.insert(position, unit_defs)
        variables = root.find("ModelVariables")
        assert variables is not None
        for sv in variables:
            unit = self._units.get(sv.get("name", ""))
            real = sv.find("Real")
            if unit is not None and real is not None:
                real.set("unit", unit)

    def _rebuild_model_structure(self, root: Element) -> None:
        old = root.find("ModelStructure")
        if old is not None:
            root.remove(old)
        structure = SubElement(root, "ModelStructure")
        index = {name: i + 1 for name, i in self._names.items()}
        outputs = [v for v in self.vars.values() if v.causality == Fmi2Causality.output]
        parameters = [
            index[v.name] for v in self.vars.values() if v.causality == Fmi2Causality.parameter
        ]
        inputs = [index[v.name] for v in self.vars.values() if v.causality == Fmi2Causality.input]
        if outputs:
            node = SubElement(structure, "Outputs")
            for v in outputs:
                deps = sorted(index[n] for n in self._depends_on.get(v.name, ()))
                attrs = {"index": str(index[v.name]), "dependencies": " ".join(map(str, deps))}
                if deps:
                    attrs["dependenciesKind"] = " ".join("dependent" for _ in deps)
                SubElement(node, "Unknown", attrs)
            init_node = SubElement(structure, "InitialUnknowns")
            for v in outputs:
                explicit = self._initial_depends_on.get(v.name)
                if explicit is None:
                    direct = [index[n] for n in self._depends_on.get(v.name, ())]
                    deps = sorted(
                        set(direct) | set(parameters) | (set(inputs) if direct else set())
                    )
                else:
                    deps = sorted(index[n] for n in explicit)
                attrs = {"index": str(index[v.name]), "dependencies": " ".join(map(str, deps))}
                if deps:
                    attrs["dependenciesKind"] = " ".join("dependent" for _ in deps)
                SubElement(init_node, "Unknown", attrs)
