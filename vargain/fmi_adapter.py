"""The thin pythonfmu adapter shared by every vargain FMU.

Each FMU script defines exactly one :class:`pythonfmu.Fmi2Slave` subclass that
only maps FMI variables onto a pure-Python core object (a plant, a control
law, a reference).  The mapping machinery lives here, once:

* typed variable registration with units and descriptions (pythonfmu 0.7 has
  no ``unit`` attribute; :meth:`VargainSlave.to_xml` adds ``UnitDefinitions``,
  ``unit=`` attributes and a complete ``ModelStructure`` with explicit
  ``Outputs`` dependencies and ``InitialUnknowns``, so the built
  modelDescription is complete without post-processing the archive);
* exception containment and failure statuses.  pythonfmu 0.7.0 maps a
  callback's return value to ``fmi2OK``/``fmi2Discard`` (``do_step`` only) and
  a Python exception escaping a callback to ``fmi2Fatal`` -- it has no way to
  return ``fmi2Error``.  The adapter therefore contains every exception of a
  *data* fault (a non-finite input: ``fmi2Discard`` with a logged message) and
  deliberately raises for a call that must fail: invalid parameters at
  ``fmi2ExitInitializationMode``, a step size the component cannot honour at
  ``fmi2DoStep``, a missing Python package at ``fmi2Instantiate`` (which then
  returns NULL).  pythonfmu reports these as ``fmi2Fatal``; vargain's front
  library (``orchestrator/fmu_build/fmi2_teardown_shim.c``, the FMU's Linux binary) reports them as what
  they are, ``fmi2Error``, and every master stops (fmpy raises
  ``FMICallException``).  pythonfmu releases the Python objects when it
  reports the exception and again in ``fmi2FreeInstance``
  (``cleanPyObject`` does not clear its pointers); :meth:`VargainSlave._fail`
  takes one extra reference to each of them before raising, so the second
  release is harmless and ``fmi2FreeInstance`` (or any later call) is safe --
  the failed instance's Python objects are leaked instead;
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

import functools
import importlib
import math
import sys
from collections.abc import Callable, Iterable, Sequence
from typing import Any
from xml.etree.ElementTree import Element, SubElement

import numpy as np
from pythonfmu import Fmi2Causality, Fmi2Slave, Fmi2Variability
from pythonfmu.enums import Fmi2Status
from pythonfmu.variables import Boolean, Integer, Real, String

from vargain.records import flatten_record, record_to_flat, renamed

# Module dictionaries pinned against pythonfmu 0.7.0's extra Py_DECREF (see above).
_PINNED_MODULE_DICTS: list[dict[str, Any]] = []

#: Python objects of failed instances, kept alive on purpose (see ``VargainSlave._fail``).
_FAILED_INSTANCES: list[tuple[Any, ...]] = []

#: pip name of every third-party module an FMU may import (for install hints).
PIP_NAMES = {"pinocchio": "pin", "numpy": "numpy"}


class StepSizeError(ValueError):
    """A communication step the component cannot honour (``fmi2DoStep`` fails)."""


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
    implement :meth:`_do_step`.  Everything else — units, dependencies, error
    containment, logging — is handled here.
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
        module = sys.modules.get(cls.__module__)
        if module is not None:
            _PINNED_MODULE_DICTS.append(module.__dict__)

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self._units: dict[str, str] = {}
        self._depends_on: dict[str, tuple[str, ...]] = {}
        self._initial_depends_on: dict[str, tuple[str, ...] | None] = {}
        self._names: dict[str, int] = {}
        self._flat: dict[str, Any] = {}
        self._initialized = False
        # vector variables: vr -> (values source, index) / (setter, on_set callback)
        self._vector_out: dict[int, tuple[Callable[[], Sequence[float]], int, int]] = {}
        self._vector_in: dict[int, tuple[Callable[[float], None], Callable[[], None] | None]] = {}
        # vector inputs: vr -> (store, index), for the one-slice setReal plans
        self._vector_in_slot: dict[int, tuple[Any, int]] = {}
        self._get_plans: dict[tuple[int, ...], Callable[[], list[float]]] = {}
        self._set_plans: dict[tuple[int, ...], Callable[[list[float]], None]] = {}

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
        initialization is refused with an ``fmi2Error`` log message (FMI 2.0:
        ``fixed`` parameters may only change before initialization).
        """
        rename = rename or {}
        units = units or {}
        self._flat = record_to_flat(record, skip=skip)
        for var in flatten_record(record, skip=skip):
            fmi = renamed(var.name, rename)

            def getter(name: str = var.name) -> Any:
                return self._flat[name]

            def setter(value: Any, name: str = var.name, fmi: str = fmi) -> None:
                if self._initialized:
                    self.log_error(
                        f"parameter {fmi} is fixed and cannot change after initialization"
                    )
                    return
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

    # ------------------------------------------------------------------ hot path
    def get_real(self, vrs: list[int]) -> list[float]:
        """FMI getReal through a plan cached per requested ``vrs``.

        Consecutive elements of one vector variable (:meth:`add_real_vector`)
        are read with one call of its source; any other Real with its getter.
        Same values and errors as pythonfmu's loop (a bad or non-Real ``vr``
        gets pythonfmu's ``TypeError``).
        """
        key = tuple(vrs)
        plan = self._get_plans.get(key)
        if plan is None:
            try:
                plan = self._plan_get(vrs)
            except KeyError:
                return super().get_real(vrs)
            _cache_plan(self._get_plans, key, plan)
        return plan()

    def _plan_get(self, vrs: list[int]) -> Callable[[], list[float]]:
        runs: list[tuple[Callable[[], Any], list[int] | None]] = []
        for vr in vrs:
            member = self._vector_out.get(vr)
            if member is None:
                var = self.vars[vr]  # KeyError for an unknown vr
                if not isinstance(var, Real):
                    raise KeyError(vr)
                runs.append((var.getter, None))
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

    def set_real(self, vrs: list[int], values: list[float]) -> None:
        """FMI setReal through a plan cached per ``vrs`` (the mirror of :meth:`get_real`)."""
        key = tuple(vrs)
        plan = self._set_plans.get(key)
        if plan is None:
            try:
                plan = self._plan_set(vrs)
            except KeyError:
                super().set_real(vrs, values)  # pythonfmu's behaviour for a bad vr
                return
            _cache_plan(self._set_plans, key, plan)
        plan(values)

    def _plan_set(self, vrs: list[int]) -> Callable[[list[float]], None]:
        setters: list[Callable[[float], None]] = []
        callbacks: list[Callable[[], None]] = []
        for vr in vrs:
            member = self._vector_in.get(vr)
            if member is None:
                var = self.vars[vr]  # KeyError for an unknown vr
                if not isinstance(var, Real) or var.setter is None:
                    raise KeyError(vr)
                setters.append(var.setter)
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
        # pythonfmu hands the text to the host's logger as a format string.
        text = f"{self.instance_name}: {message}".replace("%", "%%")
        self.log(text, status, category)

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

    def _fail(self, exc: BaseException) -> None:
        """Raise ``exc`` into pythonfmu so that the current FMI call fails.

        The host sees ``fmi2Error`` for ``fmi2ExitInitializationMode`` and
        ``fmi2DoStep`` (the front library's mapping of pythonfmu's ``fmi2Fatal``)
        and NULL from ``fmi2Instantiate``.

        pythonfmu releases the instance's Python objects once when it reports
        the exception and once more in ``fmi2FreeInstance``; one extra
        reference per failure, kept forever, makes both releases safe (the
        failed instance is leaked, the host is not corrupted).
        """
        _FAILED_INSTANCES.append((self, type(self), self.log_queue))
        raise exc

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

    # ------------------------------------------------------------------ stepping
    def do_step(self, current_time: float, step_size: float) -> bool:
        """FMI doStep; never raises, except for a step it cannot honour (see module docstring).

        A data fault (a non-finite input, a law error) is logged and the step
        returns ``False`` (``fmi2Discard``).  A step size the component cannot
        work with (:class:`StepSizeError`) and a doStep after a failed
        initialization are logged and fail the call (``fmi2Error``, see
        :meth:`_fail`), so that masters that stop quietly on ``fmi2Discard``
        (fmpy's ``simulate_fmu``) raise instead.
        """
        if getattr(self, "_init_error", None):
            self.log_error(f"doStep at t={current_time:.6g} s refused: {self._init_error}")
            return False
        try:
            if not (math.isfinite(step_size) and step_size > 0.0):
                raise StepSizeError(
                    f"communication step size must be finite and > 0; got {step_size!r}"
                )
            self._do_step(current_time, step_size)
        except StepSizeError as exc:
            self.log_error(f"doStep at t={current_time:.6g} s failed: {exc}")
            self._fail(StepSizeError(str(exc)))
        except Exception as exc:  # noqa: BLE001 - the adapter boundary must contain everything
            self.log_error(f"doStep at t={current_time:.6g} s failed: {exc}")
            return False
        return True

    def _do_step(self, current_time: float, step_size: float) -> None:  # pragma: no cover
        raise NotImplementedError

    def exit_initialization_mode(self) -> None:
        """Build the core from the parameters; an invalid parameter fails the call.

        The error is logged with ``fmi2Error`` status (the message names the
        parameter, the value and the allowed range, and reaches the host's
        logger without debug logging) and re-raised, so
        ``fmi2ExitInitializationMode`` fails (pythonfmu 0.7.0 reports
        ``fmi2Fatal``, which the front library reports as ``fmi2Error``).  The instance stays
        safe to free (:meth:`_fail`); a non-conforming host that steps it
        anyway gets ``fmi2Discard`` with the same message.  A missing package
        (pinocchio for gravity compensation) is reported with its install
        command.
        """
        self._init_error = None
        try:
            self._initialize()
        except Exception as exc:  # noqa: BLE001 - the adapter boundary must contain everything
            detail = str(exc)
            if isinstance(exc, ImportError) and getattr(exc, "name", None):
                detail = missing_package_message(
                    exc.name.split(".")[0], self.fmu_label, "for these parameters"
                )
            self._init_error = f"initialization failed: {detail}"
            self._initialized = True
            self.log_error(self._init_error)
            if isinstance(exc, ImportError):
                self._fail(MissingPackageError(self._init_error))
            self._fail(ValueError(self._init_error))
        self._initialized = True

    def _initialize(self) -> None:  # pragma: no cover
        raise NotImplementedError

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
