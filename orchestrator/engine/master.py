"""A fixed-step co-simulation master on fmpy.

A :class:`SystemSpec` lists components (an FMU file, an instance name and
parameter values) and declarative connections ``"plant.q[1] -> ctrl.q[1]"``.
:class:`System` loads every FMU once (extract, read the model description,
``FMU2Slave``), checks the whole system before anything runs (see
:func:`check_system`), and steps it with a fixed communication step.

Stepping modes (communication points t_k = t_0 + k h):

``sampled`` (default)
    At t_k the components are visited in the order of the direct-feedthrough
    graph (ModelStructure ``Outputs`` dependencies): each one receives its
    inputs from the outputs its sources have *at t_k* and then its outputs are
    read.  A controller whose torque depends directly on ``q`` therefore
    computes τ(t_k) from q(t_k), and the plant integrates over [t_k, t_k+h)
    with that torque: no extra delay, exactly the real 2.5 ms sampled loop
    (a Gauss–Seidel sweep in dependency order).  Then every FMU does
    ``fmi2DoStep(t_k, h)``.
``jacobi``
    At t_k every output is read first (the values left by the previous step,
    i.e. computed from the inputs each FMU had at t_{k-1}), then every input is
    set, then every FMU steps — the way libcosim and fmpy's SSP master step.
    A feedthrough controller then acts on q(t_{k-1}): one sample of delay.

Recording: row k of every trace holds the values transferred at t_k (and the
extra outputs read at t_k), for k = 0 … N; row N is a final transfer at the
stop time without stepping.  With ``record_every > 1`` the outputs that feed
no input (recorded only) are read at the recorded points only; the divergence
check covers every signal at every point with the values last read.

Calls (the hot path, :meth:`System.call_plan`).  fmpy extracts, reads the
model description, loads the binary and instantiates; each step then calls
``fmi2GetReal``/``fmi2SetReal``/``fmi2DoStep`` through function pointers of
the loaded library with every argument prebuilt (instance pointer, value
reference and value arrays, ``c_size_t`` counts, ``c_double`` times) and no
argtypes conversion: one getReal per component (every needed output into one
system output buffer, in the recorded column order), one setReal per
destination (reading that buffer in place when its sources are consecutive
there, else gathered by ``memmove``), one doStep per component.  pythonfmu
FMUs (:func:`is_python_fmu`) are called with :class:`ctypes.PyDLL` semantics
(the GIL stays held; pythonfmu's bridge takes it on entry anyway), any other
FMU with :class:`ctypes.CDLL` semantics (the GIL is released during the call).
Where no FMU of the system is a pythonfmu FMU, the call plan runs in a compiled
loop (:mod:`orchestrator.engine.compiled_loop`: the same calls, checks and
records, tested equal to the Python loop to the bit), in chunks between which
progress is reported and Ctrl-C is served: 1 % of the run with a progress
callback, else at least ``_MIN_CHUNK_STEPS`` points.
"""

from __future__ import annotations

import ctypes
import math
import re
import time as _time
import zipfile
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from orchestrator.engine import compiled_loop, extraction
from vargain.errors import ConfigurationError, SimulationError

_CONNECTION_RE = re.compile(
    r"^\s*(?P<sc>[A-Za-z_][\w]*)\.(?P<sv>[^\s]+)\s*->\s*(?P<dc>[A-Za-z_][\w]*)\.(?P<dv>[^\s]+)\s*$"
)
MODES = ("sampled", "jacobi")
#: Communication points per call of the compiled loop when no progress is reported
#: (a chunk costs ~2 µs of argument passing; 4096 points of a standalone system
#: take ~30 ms).
_MIN_CHUNK_STEPS = 4096


@dataclass(frozen=True)
class Connection:
    """``source.variable -> destination.variable``."""

    src: str
    src_var: str
    dst: str
    dst_var: str

    @classmethod
    def parse(cls, text: str) -> Connection:
        """Parse ``"plant.q[1] -> ctrl.q[1]"``."""
        m = _CONNECTION_RE.match(text)
        if not m:
            raise ConfigurationError(
                f"connection must read 'component.variable -> component.variable'; got {text!r}"
            )
        return cls(m["sc"], m["sv"], m["dc"], m["dv"])

    def __str__(self) -> str:
        return f"{self.src}.{self.src_var} -> {self.dst}.{self.dst_var}"


@dataclass(frozen=True)
class Component:
    """One FMU instance of the system."""

    name: str
    fmu: Path
    parameters: dict[str, Any] = field(default_factory=dict)
    guid: str | None = None


@dataclass(frozen=True)
class SystemSpec:
    """Components, connections and the fixed-step settings."""

    components: tuple[Component, ...]
    connections: tuple[Connection, ...]
    step_size: float = 0.0025
    mode: str = "sampled"
    record: tuple[str, ...] = ()  # extra "component.variable" outputs to record
    divergence_limit: float = 1.0e4  # |signal| above this stops the run


@dataclass
class SimulationResult:
    """Recorded signals of one run.

    Attributes
    ----------
    time : ndarray, shape (N+1,)
        Communication points, s.
    names : list of str
        ``component.variable`` of every recorded signal.
    units : list of str
        Unit of each signal ("" when the FMU declares none).
    values : ndarray, shape (N+1, len(names))
    completed : bool
        False when the run stopped early (then ``values`` stops at the fault).
    error : str or None
        Diagnosis of the fault, if any.
    """

    time: np.ndarray
    names: list[str]
    units: list[str]
    values: np.ndarray
    completed: bool = True
    error: str | None = None
    wall_time: float = 0.0

    def __getitem__(self, name: str) -> np.ndarray:
        return self.values[:, self.names.index(name)]

    def signal(self, component: str, variable: str, n: int) -> np.ndarray:
        """``component.variable[1..n]`` as an (N+1, n) array (a view of ``values`` if adjacent)."""
        names = [f"{component}.{variable}[{i + 1}]" for i in range(n)]
        first = self.names.index(names[0])
        if self.names[first : first + n] == names:  # recorded side by side: a view
            return self.values[:, first : first + n]
        return self.values[:, [self.names.index(name) for name in names]]

    def unit_of(self, name: str) -> str:
        """Unit of one recorded signal."""
        return self.units[self.names.index(name)]


# ---------------------------------------------------------------------- FMU wrapper
def is_python_fmu(unzipdir: str | Path, md: Any) -> bool:
    """Whether an extracted FMU runs pythonfmu's export library (it takes the GIL itself).

    Any one of: vargain's build record ``resources/vargain_build.json``,
    pythonfmu's ``resources/slavemodule.txt`` or ``libpythonfmu-export`` next to
    the binary, or a ``generationTool`` that names PythonFMU.
    """
    root = Path(unzipdir)
    if (root / "resources" / "vargain_build.json").is_file():
        return True
    if (root / "resources" / "slavemodule.txt").is_file():
        return True
    binaries = root / "binaries"
    if binaries.is_dir() and any(binaries.glob("*/libpythonfmu-export.*")):
        return True
    return "pythonfmu" in (getattr(md, "generationTool", None) or "").lower()


def fast_library(dll: ctypes.CDLL, *, gil: bool) -> ctypes.CDLL:
    """A second ctypes view of an already loaded FMU library, for the hot path.

    ``gil=True`` (pythonfmu FMUs): :class:`ctypes.PyDLL` semantics, the calls
    keep the GIL (pythonfmu's bridge takes it on entry anyway, so releasing and
    re-taking it is pure cost).  ``gil=False`` (any other FMU):
    :class:`ctypes.CDLL` semantics, the GIL is released during the call.  The
    handle is fmpy's (no second ``dlopen``); fmpy's own function objects, with
    their argtypes, are untouched.
    """
    cls = ctypes.PyDLL if gil else ctypes.CDLL
    return cls(dll._name, handle=dll._handle)


def names_by_type(
    variables: dict[str, Any], names: Sequence[str]
) -> dict[str, tuple[list[int], list[int]]]:
    """Variables by FMI type: ``{"Real": (vrs, positions in names), "Integer": ...,
    "Boolean": ..., "String": ...}`` in the order of first appearance (an
    Enumeration is an Integer).  ``variables`` maps names to fmpy's
    model-description variables."""
    out: dict[str, tuple[list[int], list[int]]] = {}
    for i, name in enumerate(names):
        var = variables[name]
        kind = "Integer" if var.type == "Enumeration" else var.type
        vrs, picks = out.setdefault(kind, ([], []))
        vrs.append(var.valueReference)
        picks.append(i)
    return out


#: Python type of the values of each FMI type.
_CONVERT = {"Real": float, "Integer": int, "Boolean": bool, "String": str}


def start_values_by_type(
    variables: dict[str, Any], values: dict[str, Any]
) -> dict[str, tuple[list[int], list[Any]]]:
    """Start values by FMI type: ``{"Real": (vrs, floats), "Integer": ..., "Boolean": ...,
    "String": ...}``, each in the order given (:func:`names_by_type`)."""
    given = list(values.values())
    return {
        kind: (vrs, [_CONVERT[kind](given[i]) for i in picks])
        for kind, (vrs, picks) in names_by_type(variables, list(values)).items()
    }


#: The FMI functions of a (re)initialization that :meth:`LoadedFmu.fmi` calls directly.
_INIT_CALLS = (
    "fmi2Reset",
    "fmi2SetupExperiment",
    "fmi2EnterInitializationMode",
    "fmi2ExitInitializationMode",
    "fmi2SetFMUstate",
    "fmi2SetReal",
    "fmi2SetInteger",
    "fmi2SetBoolean",
)


#: Sets of start-value names whose call plan a :class:`LoadedFmu` keeps.
_MAX_START_PLANS = 64


class LoadedFmu:
    """One extracted FMU and its instance; hot-path calls go straight to ctypes."""

    def __init__(self, component: Component, unzipdir: str | None = None) -> None:
        from fmpy import read_model_description

        self.name = component.name
        self.path = Path(component.fmu)
        self.component = component
        self.md = read_model_description(str(self.path), validate=False)
        # A folder the caller gave stays the caller's; one we extract is removed
        # by release() (free() calls it), shared with other systems meanwhile.
        self._owns_unzipdir = unzipdir is None
        self.unzipdir = unzipdir if unzipdir is not None else extraction.acquire(self.path)
        self.variables = {v.name: v for v in self.md.modelVariables}
        self._start_plans: dict[tuple[str, ...], list[tuple[Any, ...]]] = {}
        self.index = {v.name: i + 1 for i, v in enumerate(self.md.modelVariables)}
        self.feedthrough: dict[str, set[str]] = {}
        by_index = {i + 1: v for i, v in enumerate(self.md.modelVariables)}
        for unknown in self.md.outputs:
            deps = unknown.dependencies
            if deps is None:  # not declared: FMI says "depends on all knowns"
                self.feedthrough[unknown.variable.name] = {
                    v.name for v in self.md.modelVariables if v.causality == "input"
                }
            else:
                self.feedthrough[unknown.variable.name] = {
                    d.name if hasattr(d, "name") else by_index[int(d)].name for d in deps
                }
        self.slave: Any = None
        self.log: list[tuple[int, str]] = []
        self.alive = False
        self.failed = False
        self.fatal = False  # an fmi2Fatal was returned: never call the instance again
        self._callbacks: Any = None
        # The initialized state of the last configuration seen twice in a row (see
        # System.initialize): (setup key, fmi2FMUstate) and the key of the last
        # initialization.  Only FMUs that declare canGetAndSetFMUstate get one.
        cs = self.md.coSimulation
        self.can_snapshot = bool(cs is not None and cs.canGetAndSetFMUstate)
        self.snapshot: tuple[Any, Any] | None = None
        self.last_setup: Any = None
        # A pythonfmu FMU's state right after fmi2Instantiate (or the last fmi2Reset):
        # restored instead of fmi2Reset while the instance has not failed (reset()).
        self.pristine: Any = None

    # ---------------------------------------------------------------- lifecycle
    def instantiate(self) -> None:
        from fmpy.fmi1 import calloc, free
        from fmpy.fmi2 import (
            FMU2Slave,
            fmi2CallbackAllocateMemoryTYPE,
            fmi2CallbackFreeMemoryTYPE,
            fmi2CallbackFunctions,
            fmi2CallbackLoggerTYPE,
        )

        def logger(env: Any, instance: bytes, status: int, category: bytes, message: bytes) -> None:
            self.log.append((int(status), message.decode("utf-8", "replace")))

        cb = fmi2CallbackFunctions()
        cb.logger = fmi2CallbackLoggerTYPE(logger)
        cb.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
        cb.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
        self._callbacks = cb
        self.slave = FMU2Slave(
            guid=self.md.guid,
            unzipDirectory=self.unzipdir,
            modelIdentifier=self.md.coSimulation.modelIdentifier,
            instanceName=self.name,
        )
        try:
            self.slave.instantiate(
                callbacks=cb, loggingOn=True
            )  # pythonfmu drops every message otherwise
        except Exception as exc:  # noqa: BLE001 - fmpy raises a bare Exception here
            self.slave = None
            raise SimulationError(
                f"{self.name}: could not instantiate {self.path.name}: {exc}{self.last_errors()}",
                component=self.name,
            ) from None
        self.alive = True
        f = self.slave._functions
        # fmpy's functions (argtypes converted on every call): kept for the benchmarks
        self._get = f["fmi2GetReal"]
        self._set = f["fmi2SetReal"]
        self._step = f["fmi2DoStep"]
        self._c = self.slave.component
        self._bind_fast_calls()

    def _bind_fast_calls(self) -> None:
        """Function pointers of the loaded library for the hot path (see :func:`fast_library`)."""
        self.python_fmu = is_python_fmu(self.unzipdir, self.md)
        lib = fast_library(self.slave.dll, gil=self.python_fmu)
        get, set_, step = lib.fmi2GetReal, lib.fmi2SetReal, lib.fmi2DoStep
        for fn in (get, set_, step):
            fn.restype = ctypes.c_int  # fmi2Status; argtypes stay None: no conversion
        self.fast_get, self.fast_set, self.fast_step = get, set_, step
        self.fast_component = ctypes.c_void_p(self.slave.component)
        # the calls of a (re)initialization, every run of a sweep (fmpy converts the
        # arguments and wraps each call: ~8 us a call, more than most FMUs take)
        self._init_calls: dict[str, Any] = {}
        for name in _INIT_CALLS:
            fn = getattr(lib, name, None)  # None: not exported (a defective FMU)
            if fn is not None:
                fn.restype = ctypes.c_int
            self._init_calls[name] = fn

    def fmi(self, function: str, *args: Any) -> None:
        """``function(component, *args)`` of :data:`_INIT_CALLS`, C arguments already built.

        Raises fmpy's ``FMICallException`` for a status above warning, as fmpy does.
        """
        fn = self._init_calls[function]
        if fn is None:
            raise SimulationError(f"{self.name}: the FMU does not export {function}")
        status = fn(self.fast_component, *args)
        if status > 1:
            from fmpy.fmi1 import FMICallException

            raise FMICallException(function=function, status=status)

    def setup_experiment(self, start_time: float, stop_time: float | None) -> None:
        """``fmi2SetupExperiment`` without a tolerance (as ``FMU2Slave.setupExperiment``)."""
        self.fmi(
            "fmi2SetupExperiment",
            0,
            ctypes.c_double(0.0),
            ctypes.c_double(start_time),
            int(stop_time is not None),
            ctypes.c_double(0.0 if stop_time is None else stop_time),
        )

    def last_errors(self) -> str:
        """Log messages with status warning or worse, formatted for a diagnosis."""
        msgs = [m for s, m in self.log if s >= 1]
        return ("; FMU log: " + " | ".join(msgs[-5:])) if msgs else ""

    def release(self) -> None:
        """Give back the extracted folder (after :meth:`free`; idempotent)."""
        if self._owns_unzipdir:
            self._owns_unzipdir = False
            extraction.release(self.unzipdir)

    def close(self) -> None:
        """Free the instance and give back the extracted folder."""
        try:
            self.free()
        finally:
            self.release()

    def free(self) -> None:
        """Free the instance (it can be instantiated again)."""
        if self.slave is None:
            return
        self.drop_snapshot()
        self.drop_pristine()
        try:
            if self.alive and not self.failed:
                self.slave.terminate()
        except Exception:  # noqa: BLE001, S110 - best effort during teardown
            pass
        if self.fatal:
            # pythonfmu 0.7.0 frees the Python objects when it reports fmi2Fatal and
            # frees them again in fmi2FreeInstance: leak the instance instead.
            self.slave = None
            self.alive = False
            return
        try:
            self.slave.freeInstance()
        except Exception:  # noqa: BLE001, S110
            pass
        self.slave = None
        self.alive = False

    # ---------------------------------------------------------------- snapshots
    def take_snapshot(self, key: Any) -> None:
        """Keep the state just initialized with ``key`` (``fmi2GetFMUstate``), best effort."""
        self.drop_snapshot()
        try:
            self.snapshot = (key, self.slave.getFMUstate())
        except Exception:  # noqa: BLE001 - then this FMU is simply reset every run
            self.can_snapshot = False

    def drop_snapshot(self) -> None:
        """Free the kept state, if any (``fmi2FreeFMUstate``)."""
        snapshot, self.snapshot = self.snapshot, None
        if snapshot is not None:
            self._free_state(snapshot[1])

    def _free_state(self, state: Any) -> None:
        if self.slave is not None and not self.fatal:
            try:
                self.slave.freeFMUstate(state)
            except Exception:  # noqa: BLE001, S110 - best effort
                pass

    def take_pristine(self) -> None:
        """Keep the state of a pythonfmu instance as it is now, just instantiated or reset."""
        self.drop_pristine()
        if self.can_snapshot and self.python_fmu:
            try:
                self.pristine = self.slave.getFMUstate()
            except Exception:  # noqa: BLE001 - then reset() calls fmi2Reset
                self.pristine = None

    def drop_pristine(self) -> None:
        pristine, self.pristine = self.pristine, None
        if pristine is not None:
            self._free_state(pristine)

    def reset(self) -> None:
        """Back to the instantiated state, as ``fmi2Reset``.

        A pythonfmu instance that has not failed since it was instantiated (or
        reset) restores the state it had then (``fmi2SetFMUstate``: FMI 2.0
        restores the call sequence's state with the rest, so initialization
        follows) and keeps its slave object, whose construction pythonfmu's
        ``fmi2Reset`` repeats (a plant: 0.84 -> 0.13 ms).  Otherwise, or if the
        restore fails, ``fmi2Reset`` (a compiled FMU resets faster than it
        restores a state).
        """
        if self.pristine is not None and not self.failed:
            try:
                self.fmi("fmi2SetFMUstate", self.pristine)
                return
            except Exception:  # noqa: BLE001 - fmpy's FMICallException: reset instead
                self.log.clear()
        self.drop_pristine()  # a state of the slave object fmi2Reset replaces
        self.fmi("fmi2Reset")
        self.take_pristine()

    # ---------------------------------------------------------------- values
    def vr(self, name: str) -> int:
        return self.variables[name].valueReference

    def set_start_values(self, values: dict[str, Any]) -> None:
        """Set parameters by name with the right FMI type (before initialization).

        One ``fmi2SetX`` call per FMI type; the value references and C array
        types of a set of names are worked out once (:meth:`_start_plan`: a sweep
        sets the same names every run).
        """
        names = tuple(values)
        plan = self._start_plans.get(names)
        if plan is None:
            plan = self._start_plan(names)
        given = list(values.values())
        for function, refs, n, array, convert, picks in plan:
            vals = [convert(given[i]) for i in picks]
            if function is None:
                self.slave.setString(list(refs), vals)
            else:
                self.fmi(function, refs, n, array(*vals))

    def _start_plan(self, names: tuple[str, ...]) -> list[tuple[Any, ...]]:
        """Per FMI type (:func:`names_by_type`): (function, value references, count,
        C array type, converter, positions in ``names``)."""
        plan = []
        for kind, (vrs, picks) in names_by_type(self.variables, names).items():
            n = len(vrs)
            if kind == "String":
                plan.append((None, tuple(vrs), n, None, str, picks))
                continue
            c_type = ctypes.c_double if kind == "Real" else ctypes.c_int
            array = c_type * n
            plan.append(
                (f"fmi2Set{kind}", (ctypes.c_uint * n)(*vrs), n, array, _CONVERT[kind], picks)
            )
        if len(self._start_plans) >= _MAX_START_PLANS:
            self._start_plans.clear()
        self._start_plans[names] = plan
        return plan

    def real_array(self, names: Sequence[str]) -> tuple[Any, Any, int]:
        n = len(names)
        vrs = (ctypes.c_uint * n)(*[self.vr(x) for x in names])
        vals = (ctypes.c_double * n)()
        return vrs, vals, n


# ---------------------------------------------------------------------- checks
def _endpoint_problems(
    fmus: dict[str, LoadedFmu], comp: str, var: str, role: str, text: str
) -> tuple[list[str], Any]:
    if comp not in fmus:
        return [f"{text}: unknown component {comp!r} (components: {', '.join(fmus)})"], None
    f = fmus[comp]
    if var not in f.variables:
        return [f"{text}: {comp} has no variable {var!r}"], None
    v = f.variables[var]
    wanted = "output" if role == "source" else "input"
    if v.causality != wanted:
        return [
            f"{text}: {comp}.{var} is {v.causality}, a connection {role} must be an {wanted}"
        ], v
    return [], v


def check_system(spec: SystemSpec, fmus: dict[str, LoadedFmu]) -> list[str]:
    """Every problem of the system at once (an empty list means it can run).

    Checks: connection endpoints exist with the right causality and type,
    units agree, every input is driven at most once, parameters exist, the
    step size and mode are valid, and no algebraic loop runs through
    direct-feedthrough paths (ModelStructure ``Outputs`` dependencies).
    """
    problems: list[str] = []
    if spec.mode not in MODES:
        problems.append(f"mode must be one of {', '.join(MODES)}; got mode={spec.mode!r}")
    if not (math.isfinite(spec.step_size) and spec.step_size > 0):
        problems.append(f"step_size must be finite and > 0; got step_size={spec.step_size!r}")
    driven: dict[tuple[str, str], str] = {}
    for c in spec.connections:
        text = f"connection '{c}'"
        p1, v1 = _endpoint_problems(fmus, c.src, c.src_var, "source", text)
        p2, v2 = _endpoint_problems(fmus, c.dst, c.dst_var, "destination", text)
        problems += p1 + p2
        if v1 is not None and v2 is not None and not (p1 or p2):
            if v1.type != v2.type:
                problems.append(f"{text}: type mismatch {v1.type} -> {v2.type}")
            u1, u2 = v1.unit or "", v2.unit or ""
            if u1 != u2:
                problems.append(f"{text}: unit mismatch {u1 or 'none'} -> {u2 or 'none'}")
        key = (c.dst, c.dst_var)
        if key in driven:
            problems.append(
                f"input {c.dst}.{c.dst_var} is driven twice: by '{driven[key]}' and by '{c}'"
            )
        else:
            driven[key] = str(c)
    for comp in spec.components:
        f = fmus.get(comp.name)
        if f is None:
            continue
        for name in comp.parameters:
            v = f.variables.get(name)
            if v is None:
                problems.append(f"component {comp.name}: unknown parameter {name!r}")
            elif v.causality not in ("parameter", "input"):
                problems.append(
                    f"component {comp.name}: {name} is {v.causality}, only parameters and "
                    "inputs take start values"
                )
    for rec in spec.record:
        comp, _, var = rec.partition(".")
        if comp not in fmus or var not in fmus[comp].variables:
            problems.append(f"record: unknown signal {rec!r}")
    if not problems:
        loop = find_algebraic_loop(spec, fmus)
        if loop:
            problems.append("algebraic loop through direct-feedthrough paths: " + " -> ".join(loop))
    return problems


def find_algebraic_loop(spec: SystemSpec, fmus: dict[str, LoadedFmu]) -> list[str]:
    """Return one cycle of the variable-level feedthrough graph, or ``[]``."""
    graph: dict[str, list[str]] = {}
    for c in spec.connections:
        graph.setdefault(f"{c.src}.{c.src_var}", []).append(f"{c.dst}.{c.dst_var}")
    for name, f in fmus.items():
        for out, ins in f.feedthrough.items():
            for i in ins:
                graph.setdefault(f"{name}.{i}", []).append(f"{name}.{out}")
    color: dict[str, int] = {}
    stack: list[str] = []

    def visit(node: str) -> list[str]:
        color[node] = 1
        stack.append(node)
        for nxt in graph.get(node, ()):
            if color.get(nxt) == 1:
                return stack[stack.index(nxt) :] + [nxt]
            if color.get(nxt) is None:
                found = visit(nxt)
                if found:
                    return found
        stack.pop()
        color[node] = 2
        return []

    for node in list(graph):
        if color.get(node) is None:
            found = visit(node)
            if found:
                return found
    return []


def _component_order(spec: SystemSpec, fmus: dict[str, LoadedFmu]) -> list[str]:
    """Components sorted so that feedthrough destinations come after their sources."""
    deps: dict[str, set[str]] = {c.name: set() for c in spec.components}
    for c in spec.connections:
        f = fmus[c.dst]
        if any(c.dst_var in ins for ins in f.feedthrough.values()) and c.src != c.dst:
            deps[c.dst].add(c.src)
    order: list[str] = []
    done: set[str] = set()
    remaining = [c.name for c in spec.components]
    while remaining:
        ready = [n for n in remaining if deps[n] <= done]
        if not ready:
            raise ConfigurationError(
                "sampled mode needs a component order compatible with the feedthrough graph; "
                f"components {', '.join(remaining)} depend on each other (use mode='jacobi')"
            )
        for n in ready:
            order.append(n)
            done.add(n)
            remaining.remove(n)
    return order


def needed_outputs(spec: SystemSpec) -> dict[str, list[str]]:
    """Per component, every output a connection or the recording needs.

    Connected outputs first (in connection order), then record-only ones; the
    recorded signal columns of a run are ``component.variable`` in this order.
    """
    needed: dict[str, list[str]] = {c.name: [] for c in spec.components}
    for c in spec.connections:
        if c.src in needed and c.src_var not in needed[c.src]:
            needed[c.src].append(c.src_var)
    for rec in spec.record:
        comp, _, var = rec.partition(".")
        if comp in needed and var not in needed[comp]:
            needed[comp].append(var)
    return needed


# ---------------------------------------------------------------------- the system
class System:
    """A loaded, checked system of FMUs that can be run (and reset and rerun)."""

    def __init__(self, spec: SystemSpec, *, unzipdirs: dict[str, str] | None = None) -> None:
        self.spec = spec
        problems: list[str] = []
        names = [c.name for c in spec.components]
        for dup in sorted({n for n in names if names.count(n) > 1}):
            problems.append(f"component name {dup!r} is used twice")
        self.fmus: dict[str, LoadedFmu] = {}
        for comp in spec.components:
            try:
                self.fmus[comp.name] = self._load(comp, (unzipdirs or {}).get(comp.name))
            except ConfigurationError as exc:
                problems.append(str(exc))
        problems += check_system(spec, self.fmus) if not problems else []
        if problems:
            for f in self.fmus.values():
                f.release()
            raise ConfigurationError("the system cannot run:\n  - " + "\n  - ".join(problems))
        self.order = _component_order(spec, self.fmus)
        self._prepare_transfers()
        #: Step in the compiled loop where every FMU runs without Python
        #: (:mod:`orchestrator.engine.compiled_loop`); False: always the Python loop.
        self.compiled_loop = True
        self._packed_plan: tuple[tuple[Any, ...], compiled_loop.CompiledPlan] | None = None

    @staticmethod
    def _load(comp: Component, unzipdir: str | None) -> LoadedFmu:
        path = Path(comp.fmu)
        if not path.is_file():
            raise ConfigurationError(f"component {comp.name}: FMU file {path} does not exist")
        if not zipfile.is_zipfile(path):
            raise ConfigurationError(
                f"component {comp.name}: {path} is not an FMU (not a zip archive)"
            )
        try:
            with zipfile.ZipFile(path) as zf:
                bad = zf.testzip()
                if bad is not None:
                    raise ConfigurationError(f"component {comp.name}: {path} is corrupt ({bad})")
                if "modelDescription.xml" not in zf.namelist():
                    raise ConfigurationError(
                        f"component {comp.name}: {path} has no modelDescription.xml (not an FMU)"
                    )
            loaded = LoadedFmu(comp, unzipdir)
        except ConfigurationError:
            raise
        except Exception as exc:  # noqa: BLE001 - zip/XML errors of a user-supplied file
            raise ConfigurationError(f"component {comp.name}: cannot read {path}: {exc}") from None
        problem = None
        if loaded.md.fmiVersion != "2.0" or loaded.md.coSimulation is None:
            problem = f"component {comp.name}: {path} is not an FMI 2.0 co-simulation FMU"
        elif comp.guid is not None and comp.guid != loaded.md.guid:
            problem = (
                f"component {comp.name}: GUID mismatch: expected {comp.guid}, "
                f"{path.name} has {loaded.md.guid}"
            )
        if problem is not None:
            loaded.release()
            raise ConfigurationError(problem)
        return loaded

    # ---------------------------------------------------------------- transfers
    def _prepare_transfers(self) -> None:
        spec = self.spec
        fmus = self.fmus
        needed = needed_outputs(spec)
        self.out_names = needed
        # Outputs connected to an input come first in each component's list (the
        # order above); ``n_connected`` of them are read at every step, the
        # record-only rest at recorded steps only (see :meth:`run`).
        connected = {(c.src, c.src_var) for c in spec.connections}
        self.n_connected = {n: sum((n, v) in connected for v in vs) for n, vs in needed.items()}
        # One output buffer for the whole system, in spec order = the recorded
        # columns: every getReal writes straight into its component's block.
        self._col = {}
        col = 0
        for n in fmus:
            self._col[n] = col
            col += len(needed[n])
        self.n_signals = col
        self.out_buffer = (ctypes.c_double * max(col, 1))()
        self.out_all = np.ctypeslib.as_array(self.out_buffer)[:col]
        self.out_arrays: dict[str, tuple[Any, Any, int]] = {}
        self.out_views: dict[str, np.ndarray] = {}
        for n, names in needed.items():
            if names:
                vrs = (ctypes.c_uint * len(names))(*[fmus[n].vr(x) for x in names])
                c0 = self._col[n]
                self.out_arrays[n] = (vrs, self._out_block(c0, len(names)), len(names))
                self.out_views[n] = self.out_all[c0 : c0 + len(names)]
        # Per destination: its inputs and where each comes from.  ``in_plan`` sets
        # every input at once (jacobi).  For the sampled sweep the inputs are split:
        # ``in_early`` come from components earlier in the feedthrough order (set
        # before the destination's outputs are read), ``in_late`` from later ones
        # (set after the sweep, before stepping; by construction of the order they
        # feed no output read at t_k).
        rank = {n: i for i, n in enumerate(self.order)}
        self.in_plan: dict[str, InputPlan] = {}
        self.in_early: dict[str, InputPlan] = {}
        self.in_late: dict[str, InputPlan] = {}
        for dst in fmus:
            conns = [c for c in spec.connections if c.dst == dst]
            early = [c for c in conns if rank[c.src] < rank[dst]]
            late = [c for c in conns if rank[c.src] >= rank[dst]]
            for target, group in (
                (self.in_plan, conns),
                (self.in_early, early),
                (self.in_late, late),
            ):
                if group:
                    target[dst] = self._input_plan(dst, group)
        # Recorded columns: every needed output of every component, in spec order.
        self.signal_names = [f"{n}.{v}" for n in fmus for v in needed[n]]
        self.signal_units = []
        for n in fmus:
            for v in needed[n]:
                self.signal_units.append(fmus[n].variables[v].unit or "")

    def _out_block(self, first: int, n: int) -> Any:
        """``c_double * n`` over positions ``first ..`` of the system's output buffer."""
        return (ctypes.c_double * n).from_buffer(
            self.out_buffer, first * ctypes.sizeof(ctypes.c_double)
        )

    def _input_plan(self, dst: str, group: list[Connection]) -> InputPlan:
        """How one fmi2SetReal of ``dst`` gets its values from the output buffer.

        The inputs are ordered by the buffer position of their source.  When those
        positions are consecutive the call reads the output buffer itself (no
        copy); otherwise the values are gathered into the plan's own buffer, one
        ``memmove`` per run of consecutive positions.
        """
        f = self.fmus[dst]
        pos = sorted(
            (self._col[c.src] + self.out_names[c.src].index(c.src_var), f.vr(c.dst_var))
            for c in group
        )
        n = len(pos)
        vrs = (ctypes.c_uint * n)(*[vr for _, vr in pos])
        first = pos[0][0]
        if [p for p, _ in pos] == list(range(first, first + n)):
            return InputPlan(vrs, self._out_block(first, n), n, ())
        vals = (ctypes.c_double * n)()
        size = ctypes.sizeof(ctypes.c_double)
        runs: list[list[int]] = []  # [dst index, src position, length]
        for j, (p, _) in enumerate(pos):
            if runs and runs[-1][1] + runs[-1][2] == p:
                runs[-1][2] += 1
            else:
                runs.append([j, p, 1])
        base_dst, base_src = ctypes.addressof(vals), ctypes.addressof(self.out_buffer)
        moves = tuple(
            (
                ctypes.c_void_p(base_dst + j * size),
                ctypes.c_void_p(base_src + p * size),
                ctypes.c_size_t(length * size),
            )
            for j, p, length in runs
        )
        return InputPlan(vrs, vals, n, moves)

    # ---------------------------------------------------------------- lifecycle
    def initialize(
        self,
        start_time: float = 0.0,
        stop_time: float | None = None,
        parameters: dict[str, dict[str, Any]] | None = None,
    ) -> None:
        """Instantiate (or reset) every FMU, set parameters and initialize.

        A component initialized with the same start values, start and stop time
        as in the previous call has its initialized state kept
        (``fmi2GetFMUstate``, FMUs that declare ``canGetAndSetFMUstate`` only);
        from then on, while its values stay the same and its last run did not
        fail, it is restored with ``fmi2SetFMUstate`` instead of ``fmi2Reset``
        and a new initialization.  Any reset drops the kept state (it is only
        ever restored into the instance it was taken from).  In a sweep over
        plant parameters the controller and the reference are restored, the
        plant is reset.
        """
        parameters = parameters or {}
        for comp in self.spec.components:
            f = self.fmus[comp.name]
            swept = parameters.get(comp.name)
            values = {**comp.parameters, **swept} if swept else comp.parameters
            setup = (start_time, stop_time, _frozen(values))
            try:
                if f.slave is not None and f.fatal:
                    f.free()  # leaks the poisoned instance (see LoadedFmu.free)
                if (
                    f.snapshot is not None
                    and f.snapshot[0] == setup
                    and f.slave is not None
                    and not f.failed
                ):
                    # the same start values as the kept state: restore it instead of
                    # fmi2Reset + initialization (pythonfmu's reset rebuilds the slave)
                    f.log.clear()
                    f.fmi("fmi2SetFMUstate", f.snapshot[1])
                    continue
                if f.slave is None:
                    f.log.clear()
                    f.instantiate()
                    f.take_pristine()
                else:
                    f.log.clear()
                    # a kept state belongs to the instance it was taken from: pythonfmu's
                    # fmi2Reset (reset() falls back to it) builds a new slave object, into
                    # which an old state does not restore everything
                    f.drop_snapshot()
                    f.reset()
                f.failed = False
                f.fatal = False
                f.setup_experiment(start_time, stop_time)
                f.fmi("fmi2EnterInitializationMode")
                f.set_start_values(values)
                f.fmi("fmi2ExitInitializationMode")
                errors = [m for status, m in f.log if status == 3]
                if errors:
                    # an FMU that logged an error but returned OK: a failed initialization
                    raise SimulationError(
                        errors[0]
                        if errors[0].startswith(comp.name)
                        else f"{comp.name}: {errors[0]}",
                        component=comp.name,
                        time=start_time,
                    )
                if f.can_snapshot and f.last_setup == setup:
                    f.take_snapshot(setup)  # the second time in a row: keep it
                f.last_setup = setup
            except SimulationError:
                raise
            except Exception as exc:  # noqa: BLE001 - fmpy raises FMICallException / Exception
                f.failed = True
                f.last_setup = None
                f.fatal = getattr(exc, "status", None) == 4
                # vargain FMUs fail fmi2ExitInitializationMode (fmi2Error) after logging
                # the reason with fmi2Error status: report that reason, the first error
                # of this initialization (pythonfmu's trace of the exception follows it).
                errors = [m for status, m in f.log if status == 3]
                if errors:
                    message = (
                        errors[0]
                        if errors[0].startswith(comp.name)
                        else f"{comp.name}: {errors[0]}"
                    )
                else:
                    message = f"{comp.name}: initialization failed: {exc}{f.last_errors()}"
                raise SimulationError(message, component=comp.name, time=start_time) from None

    def close(self) -> None:
        """Free every instance and remove the extracted folders (safe after failures)."""
        for f in self.fmus.values():
            f.close()

    def __enter__(self) -> System:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ---------------------------------------------------------------- running
    def run(
        self,
        stop_time: float,
        *,
        start_time: float = 0.0,
        parameters: dict[str, dict[str, Any]] | None = None,
        progress: Callable[[float], None] | None = None,
        record_every: int = 1,
    ) -> SimulationResult:
        """Initialize and run to ``stop_time``; return every recorded signal.

        ``record_every`` keeps every k-th communication point (and the last
        one) in the result, for long runs with flat memory; every point is
        still checked for faults.  A fault during the run does not raise: the
        returned result has ``completed=False``, ``error`` set, and the signals
        up to the fault.  Initialization errors raise :class:`SimulationError`.
        """
        h = self.spec.step_size
        n_steps = int(round((stop_time - start_time) / h))
        if n_steps < 1 or not math.isfinite(stop_time):
            raise ConfigurationError(
                f"stop_time must be at least one step after start_time; got "
                f"start_time={start_time}, stop_time={stop_time}, step_size={h}"
            )
        if isinstance(record_every, bool) or not isinstance(record_every, int) or record_every < 1:
            raise ConfigurationError(
                f"record_every must be an integer >= 1; got record_every={record_every!r}"
            )
        self.initialize(start_time, stop_time, parameters)
        n_sig = self.n_signals
        every = record_every
        rec_steps = np.arange(0, n_steps + 1, every)
        if rec_steps[-1] != n_steps:
            rec_steps = np.append(rec_steps, n_steps)
        values = np.empty((len(rec_steps), n_sig))
        times = start_time + h * rec_steps
        magnitude = np.empty(n_sig)
        out = self.out_all
        j = 0  # next row of ``values``
        t_now = ctypes.c_double(start_time)
        plan = self._kept_plan()
        if plan is not None:  # the same instances as the last run: its plan
            ops_rec, ops_skip, step_ops = plan.lists
        else:
            ops_rec, ops_skip, step_ops = self.call_plan(t_now, h)
            plan = self._compiled_plan(ops_rec, ops_skip, step_ops)
        move = _MEMMOVE
        absolute, reduce_max = np.abs, np.maximum.reduce
        limit = self.spec.divergence_limit
        limit_sq, dot = limit * limit, np.dot
        error: str | None = None
        k = 0
        t = start_time
        op: Any = None
        recording = True
        t0 = _time.perf_counter()
        report_every = max(1, n_steps // 100)
        try:
            if plan is not None:  # the same loop in C (orchestrator.engine.compiled_loop)
                # Chunks end at multiples of report_every, where the loop below reports;
                # without a progress callback they are at least _MIN_CHUNK_STEPS long
                # (Ctrl-C is seen between chunks: every ~10-100 ms).
                chunk = report_every
                if progress is None:
                    chunk *= max(1, -(-_MIN_CHUNK_STEPS // report_every))
                k0 = 0
                while True:
                    k1 = k0 + 1 if k0 == 0 else k0 + chunk
                    code = plan.run_chunk(start_time, h, k0, k1, n_steps, every, out, limit, values)
                    j = plan.j.value
                    if code in (compiled_loop.CALL_FAILED, compiled_loop.SIGNAL):
                        k = plan.stop.k
                        t = start_time + h * k
                        recording = k % every == 0 or k == n_steps
                        if code == compiled_loop.SIGNAL:
                            raise _SignalError(self._bad_signal(out, limit), t)
                        op = plan.failed_op()
                        raise _FmuCallError(op[3], op[4], t, plan.stop.status)
                    if code == compiled_loop.NO_ROW:  # a stale row index: a bug here
                        raise RuntimeError(
                            f"compiled loop: no row left for point {plan.stop.k} "
                            f"(row {plan.j.value} of {len(values)})"
                        )
                    if code == compiled_loop.FINISHED:
                        k, t = n_steps, start_time + h * n_steps
                        break
                    k = k1 - 1
                    t = start_time + h * k
                    if progress is not None and k % report_every == 0:
                        progress(float(t))
                    k0 = k1
            for k in range(n_steps + 1 if plan is None else 0):
                t = start_time + h * k
                recording = k % every == 0 or k == n_steps
                for op in ops_rec if recording else ops_skip:
                    for m in op[2]:
                        move(*m)
                    st = op[0](*op[1])
                    if st > 1:
                        raise _FmuCallError(op[3], op[4], t, st)
                op = None
                # max |x| <= limit for every signal.  sum x^2 <= limit^2 implies it
                # (one dot product, half the cost of abs + max); where the sum is
                # larger, or NaN, the exact check decides (a NaN fails both).
                if not dot(out, out) <= limit_sq and not (
                    reduce_max(absolute(out, out=magnitude)) <= limit
                ):
                    raise _SignalError(self._bad_signal(out, limit), t)
                if recording:
                    values[j] = out
                    j += 1
                if k == n_steps:
                    break
                t_now.value = t
                for op in step_ops:
                    st = op[0](*op[1])
                    if st > 1:
                        raise _FmuCallError(op[3], op[4], t, st)
                if progress is not None and k % report_every == 0:
                    progress(float(t))
        except _FmuCallError as exc:
            f = self.fmus[exc.component]
            f.failed = True
            f.fatal = exc.status >= 4  # then the instance is leaked, never called again
            status = {2: "discard", 3: "error", 4: "fatal"}.get(exc.status, str(exc.status))
            error = (
                f"{exc.component}: {exc.function} failed ({status}) at t={exc.time:.6g} s"
                f"{f.last_errors()}"
            )
            values, times = values[:j], times[:j]
        except _SignalError as exc:
            error = f"{exc.message} at t={exc.time:.6g} s (limit {limit:g}); run stopped"
            # keep the offending sample as the last row
            if not recording:
                self._read_record_only(ops_rec)
            values = np.vstack([values[:j], out])
            times = np.append(times[:j], exc.time)
        except Exception as exc:  # noqa: BLE001 - never lose the recorded signals
            where = "" if op is None else f"{op[3]}: {_PHASE[op[4]]} "
            error = f"{where}raised {type(exc).__name__}: {exc} at t={t:.6g} s"
            values, times = values[:j], times[:j]
        wall = _time.perf_counter() - t0
        if progress is not None:
            progress(float(times[-1]) if len(times) else start_time)
        return SimulationResult(
            time=times,
            names=list(self.signal_names),
            units=list(self.signal_units),
            values=values,
            completed=error is None,
            error=error,
            wall_time=wall,
        )

    def _compiled_plan(
        self, ops_rec: list[Any], ops_skip: list[Any], step_ops: list[Any]
    ) -> compiled_loop.CompiledPlan | None:
        """The call plan for the compiled loop, where every FMU runs without Python."""
        if not self.compiled_loop or any(f.python_fmu for f in self.fmus.values()):
            return None
        lib = compiled_loop.library()
        if lib is None:
            return None
        plan = compiled_loop.CompiledPlan(lib, ops_rec, ops_skip, step_ops)
        self._packed_plan = (self._instances(), plan)
        return plan

    def _instances(self) -> tuple[Any, ...]:
        return tuple(f.fast_component.value for f in self.fmus.values())

    def _kept_plan(self) -> compiled_loop.CompiledPlan | None:
        """The last run's packed plan, restarted, if every instance is still the same.

        The packed plan (and the call plan it was packed from) holds the instance
        pointers and this system's buffers, nothing of a run: a sweep's runs on
        one system share it.
        """
        if (
            not self.compiled_loop
            or self._packed_plan is None
            or self._packed_plan[0] != self._instances()
        ):
            return None
        plan = self._packed_plan[1]
        plan.restart()
        return plan

    def call_plan(self, t_now: Any, h: float) -> tuple[list[Any], list[Any], list[Any]]:
        """The FMI calls of one communication step, with every argument prebuilt.

        Returns ``(sweep, sweep_unrecorded, steps)``: the getReal/setReal calls
        at t_k in the mode's order (every output read, or only the connected
        ones, for points that are not recorded), then the doStep calls.  Each
        call is ``(function, args, memmoves, component, fmi function name)``;
        ``t_now`` is the ``c_double`` that holds t_k for doStep.  Built after
        :meth:`initialize` (an instance pointer may change).
        """
        fmus = self.fmus

        def get(name: str, every_output: bool) -> tuple[Any, ...] | None:
            arr = self.out_arrays.get(name)
            n = arr[2] if arr is not None and every_output else self.n_connected[name]
            if arr is None or n == 0:
                return None
            f = fmus[name]
            args = (f.fast_component, arr[0], ctypes.c_size_t(n), arr[1])
            return (f.fast_get, args, (), name, "fmi2GetReal")

        def set_(name: str, plan: InputPlan) -> tuple[Any, ...]:
            f = fmus[name]
            args = (f.fast_component, plan.vrs, ctypes.c_size_t(plan.n), plan.vals)
            return (f.fast_set, args, plan.moves, name, "fmi2SetReal")

        sweeps = []
        for every_output in (True, False):
            ops: list[Any] = []
            if self.spec.mode == "jacobi":
                ops += [get(name, every_output) for name in self.order]
                ops += [
                    set_(name, self.in_plan[name]) for name in self.order if name in self.in_plan
                ]
            else:
                for name in self.order:
                    if name in self.in_early:
                        ops.append(set_(name, self.in_early[name]))
                    ops.append(get(name, every_output))
                ops += [set_(name, plan) for name, plan in self.in_late.items()]
            sweeps.append([o for o in ops if o is not None])
        h_c, no_rollback = ctypes.c_double(h), ctypes.c_int(1)
        steps = [
            (
                fmus[name].fast_step,
                (fmus[name].fast_component, t_now, h_c, no_rollback),
                (),
                name,
                "fmi2DoStep",
            )
            for name in self.order
        ]
        return sweeps[0], sweeps[1], steps

    def _read_record_only(self, ops_rec: list[Any]) -> None:
        """Best effort: read every output (the record-only ones too) for a fault's last row."""
        for op in ops_rec:
            if op[4] == "fmi2GetReal":
                try:
                    op[0](*op[1])
                except Exception:  # noqa: BLE001, S110 - the fault is reported anyway
                    pass

    def _bad_signal(self, row: np.ndarray, limit: float) -> str:
        bad = ~(np.abs(row) <= limit)
        j = int(np.argmax(bad))
        value = row[j]
        what = "is not finite" if not np.isfinite(value) else "diverged"
        return f"signal {self.signal_names[j]} {what} (value {value:g})"


class InputPlan(NamedTuple):
    """One fmi2SetReal of a destination: value references, value array, count, gathers."""

    vrs: Any
    vals: Any
    n: int
    moves: tuple[tuple[Any, Any, Any], ...]


def _libc_memmove() -> Any:
    """libc ``memmove`` without argtypes (arguments prebuilt as ``c_void_p``/``c_size_t``);
    ctypes' own (with argtypes) where the C library cannot be opened by ``dlopen(NULL)``."""
    try:
        fn = ctypes.PyDLL(None).memmove
    except (OSError, TypeError, AttributeError):  # e.g. Windows
        return ctypes.memmove
    fn.restype = None
    return fn


_MEMMOVE = _libc_memmove()
_PHASE = {"fmi2GetReal": "getReal", "fmi2SetReal": "setReal", "fmi2DoStep": "doStep"}


class _FmuCallError(Exception):
    def __init__(self, component: str, function: str, time: float, status: int) -> None:
        super().__init__(component)
        self.component = component
        self.function = function
        self.time = float(time)
        self.status = int(status)


class _SignalError(Exception):
    def __init__(self, message: str, time: float) -> None:
        super().__init__(message)
        self.message = message
        self.time = float(time)


def _frozen(values: dict[str, Any]) -> tuple[tuple[str, Any, type], ...]:
    """Start values as a comparable key (the type too: ``1 == 1.0 == True``)."""
    return tuple(sorted((k, v, type(v)) for k, v in values.items()))


def simulate(
    spec: SystemSpec,
    stop_time: float,
    *,
    start_time: float = 0.0,
    parameters: dict[str, dict[str, Any]] | None = None,
    progress: Callable[[float], None] | None = None,
) -> SimulationResult:
    """Load, check, run and free a system; return its recorded signals.

    Parameters
    ----------
    spec : SystemSpec
        Components, connections, step size (s) and stepping mode.
    stop_time : float
        End of the run, s.
    parameters : dict, optional
        Extra start values per component, overriding ``spec``'s.

    Returns
    -------
    SimulationResult
        ``time`` (s), ``names``, ``units`` and ``values`` of every connected
        signal and every extra recorded output.  ``completed`` is False and
        ``error`` names component, variable and time when the run failed.

    Raises
    ------
    ConfigurationError
        If the system is invalid (every problem is listed).
    SimulationError
        If an FMU cannot be instantiated or initialized.
    """
    with System(spec) as system:
        return system.run(
            stop_time, start_time=start_time, parameters=parameters, progress=progress
        )


def connections_from(texts: Iterable[str]) -> tuple[Connection, ...]:
    """Parse a list of connection strings."""
    return tuple(Connection.parse(t) for t in texts)
