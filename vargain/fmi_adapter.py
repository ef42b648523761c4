"""The thin pythonfmu adapter shared by every vargain FMU.

Each FMU script defines exactly one :class:`pythonfmu.Fmi2Slave` subclass that
only maps FMI variables onto a pure-Python core object (a plant, a control
law, a reference).  The mapping machinery lives here, once:

* typed variable registration with units and descriptions (pythonfmu 0.7 has
  no ``unit`` attribute; :meth:`VargainSlave.to_xml` adds ``UnitDefinitions``,
  ``unit=`` attributes and a complete ``ModelStructure`` with explicit
  ``Outputs`` dependencies and ``InitialUnknowns``, so the built
  modelDescription is complete without post-processing the archive);
* exception containment: pythonfmu turns a Python exception escaping a
  callback into ``fmi2Fatal`` *and destroys the Python object*, after which any
  further call from the host dereferences freed memory.  :meth:`do_step`
  therefore never lets an exception out: it logs an ``fmi2Error`` message that
  names the instance, the simulated time and the offending value, and returns
  ``False`` (``fmi2Discard``).  Parameter errors found in
  ``fmi2ExitInitializationMode`` are logged the same way and re-raised (there
  is no other way to fail that call through pythonfmu; the host sees
  ``fmi2Fatal`` and may only free the instance, which is safe);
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

import math
import sys
from collections.abc import Callable, Iterable
from typing import Any
from xml.etree.ElementTree import Element, SubElement

from pythonfmu import Fmi2Causality, Fmi2Slave, Fmi2Variability
from pythonfmu.enums import Fmi2Status
from pythonfmu.variables import Boolean, Integer, Real, String

from vargain.records import flatten_record, record_to_flat, renamed

# Module dictionaries pinned against pythonfmu 0.7.0's extra Py_DECREF (see above).
_PINNED_MODULE_DICTS: list[dict[str, Any]] = []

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

    # ------------------------------------------------------------------ variables
    def _register(self, var: Any, unit: str | None) -> None:
        if unit is not None:
            if unit not in UNIT_DEFINITIONS:
                raise KeyError(f"unit {unit!r} is not in UNIT_DEFINITIONS")
            self._units[var.name] = unit
        self._names[var.name] = len(self.vars)
        self.register_variable(var, nested=False)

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
        """FMI getReal with a cached ``vr -> getter`` table of the Real variables.

        Same result and errors as pythonfmu's loop, without an ``isinstance``
        test and two attribute look-ups per variable.
        """
        getters = self.__dict__.get("_real_getters")
        if getters is None or self._real_getters_nvars != len(self.vars):
            getters = self._build_real_getters()
        try:
            return [float(getters[vr]()) for vr in vrs]
        except KeyError:
            return super().get_real(vrs)  # raises pythonfmu's TypeError for the bad vr

    def _build_real_getters(self) -> dict[int, Callable[[], float]]:
        getters = {vr: v.getter for vr, v in self.vars.items() if isinstance(v, Real)}
        self._real_getters = getters
        self._real_getters_nvars = len(self.vars)
        return getters

    def set_real(self, vrs: list[int], values: list[float]) -> None:
        """FMI setReal with a cached ``vr -> setter`` table (the mirror of :meth:`get_real`)."""
        setters = self.__dict__.get("_real_setters")
        if setters is None or self._real_setters_nvars != len(self.vars):
            setters = {
                vr: v.setter
                for vr, v in self.vars.items()
                if isinstance(v, Real) and v.setter is not None
            }
            self._real_setters = setters
            self._real_setters_nvars = len(self.vars)
        try:
            for vr, value in zip(vrs, values):  # noqa: B905 - pythonfmu's lengths always match
                setters[vr](value)
        except KeyError:
            super().set_real(vrs, values)  # pythonfmu's behaviour for a bad vr

    # ------------------------------------------------------------------ logging
    def log_error(self, message: str) -> None:
        """Log ``message`` with ``fmi2Error`` status (category logStatusError)."""
        self.log(f"{self.instance_name}: {message}", Fmi2Status.error)

    # ------------------------------------------------------------------ stepping
    def do_step(self, current_time: float, step_size: float) -> bool:
        """FMI doStep; never raises (see module docstring)."""
        if getattr(self, "_init_error", None):
            self.log_error(f"doStep at t={current_time:.6g} s refused: {self._init_error}")
            return False
        try:
            if not (math.isfinite(step_size) and step_size > 0.0):
                raise ValueError(
                    f"communication step size must be finite and > 0; got {step_size!r}"
                )
            self._do_step(current_time, step_size)
        except Exception as exc:  # noqa: BLE001 - the adapter boundary must contain everything
            self.log_error(f"doStep at t={current_time:.6g} s failed: {exc}")
            return False
        return True

    def _do_step(self, current_time: float, step_size: float) -> None:  # pragma: no cover
        raise NotImplementedError

    def exit_initialization_mode(self) -> None:
        """Build the core from the parameters; log parameter errors.

        An invalid parameter is logged with ``fmi2Error`` status (the message
        names the parameter, the value and the allowed range) and the instance
        is marked invalid: every following ``fmi2DoStep`` returns
        ``fmi2Discard`` with the same message.  The exception is *not*
        re-raised: pythonfmu 0.7.0 would turn it into ``fmi2Fatal`` and its
        ``fmi2FreeInstance`` then releases the Python objects a second time
        (``cleanPyObject`` does not clear its pointers), corrupting the host's
        memory.  Hosts detect the failure from the logged error (the vargain
        master does) or from the first ``fmi2DoStep``.
        """
        self._init_error = None
        try:
            self._initialize()
        except Exception as exc:  # noqa: BLE001 - the adapter boundary must contain everything
            self._init_error = f"initialization failed: {exc}"
            self.log_error(self._init_error)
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
