"""Run vargain systems on other co-simulation masters: libcosim and fmpy's SSP master.

Everything here returns an :class:`~orchestrator.engine.master.SimulationResult`
with the signal names of our own master (``component.variable``), so results
compare column by column.  See ``docs/interop.md`` for how these masters step
and how their traces relate to ours (summary: libcosim's fixed-step algorithm
*is* our ``jacobi`` mode, row for row; fmpy's SSP master is ``jacobi`` with
zero inputs at the first step and rows shifted by one step).

libcosim is reached through libcosimpy (the optional ``vargain[interop]``
extra); the functions import it lazily and raise :class:`ConfigurationError`
when it is missing.

* :func:`run_libcosim_ssp` — ``CosimExecution.from_ssp_file`` on an ``.ssp``;
* :func:`run_libcosim_spec` — the same system built through libcosimpy's API
  (local slaves, ``connect_real_variables``, initial values, fixed step);
* :func:`run_fmpy_ssp` — :func:`fmpy.ssp.simulation.simulate_ssp`;
* :func:`libcosim_conformance` — load, initialize, step and terminate one FMU
  in libcosim and return libcosim's log.
"""

from __future__ import annotations

import ctypes
import tempfile
import time as _time
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from orchestrator.engine.master import SimulationResult, SystemSpec, needed_outputs
from vargain.errors import ConfigurationError, SimulationError

NS_PER_S = 1_000_000_000


def _libcosimpy() -> Any:
    try:
        import libcosimpy  # noqa: F401
    except ImportError:
        raise ConfigurationError(
            "libcosimpy is not installed; install the extra: pip install 'vargain[interop]'"
        ) from None
    from libcosimpy import CosimExecution as execution_module  # noqa: N813

    return execution_module


def to_ns(seconds: float) -> int:
    """Seconds to libcosim's integer nanoseconds (rounded)."""
    return int(round(float(seconds) * NS_PER_S))


# ---------------------------------------------------------------------- logging
@dataclass
class Isolated:
    """Outcome of :func:`run_isolated`."""

    value: Any
    log: str
    returncode: int

    def log_lines(self, *levels: str) -> list[str]:
        """Lines of the child's output tagged ``[level]`` (libcosim's format)."""
        tags = tuple(f"[{lv}]" for lv in levels)
        return [ln for ln in self.log.splitlines() if any(t in ln for t in tags)]


_CHILD = (
    "import pickle, sys\n"
    "from orchestrator.engine import interop\n"
    "name, args, kwargs, level = pickle.load(open(sys.argv[1], 'rb'))\n"
    "interop.set_libcosim_log_level(level)\n"
    "value = getattr(interop, name)(*args, **kwargs)\n"
    "pickle.dump(value, open(sys.argv[2], 'wb'))\n"
)


def run_isolated(
    name: str, *args: Any, log_level: str = "warning", timeout: float = 600.0, **kwargs: Any
) -> Isolated:
    """Call ``orchestrator.engine.interop.<name>(*args, **kwargs)`` in a fresh Python process.

    Why: pythonfmu FMUs run in the host's interpreter, and every vargain FMU
    ships modules of the same names (``vargain``, ``plant_fmu`` ...): the
    first FMU loaded in a process provides them to all later ones, with file
    paths inside *its* unzip folder.  libcosim deletes an execution's unzip
    folders when the execution is destroyed, so a second execution in the
    same process can find its URDF files gone.  A child process per run also
    keeps a crash of native code away from the caller, and its output holds
    libcosim's log (libcosim's C++ logger writes to *stdout*, not stderr).

    Returns
    -------
    Isolated
        The function's (pickled) return value, the child's stdout + stderr
        (libcosim's log) and exit code.

    Raises
    ------
    SimulationError
        If the child fails (its stderr tail is in the message).
    """
    import pickle
    import subprocess
    import sys

    with tempfile.TemporaryDirectory(prefix="vargain_iso_") as tmp:
        arg_file = Path(tmp) / "args.pkl"
        out_file = Path(tmp) / "out.pkl"
        arg_file.write_bytes(pickle.dumps((name, args, kwargs, log_level)))
        proc = subprocess.run(
            [sys.executable, "-c", _CHILD, str(arg_file), str(out_file)],
            capture_output=True,
            text=True,
            timeout=timeout,
            check=False,
        )
        if proc.returncode != 0 or not out_file.is_file():
            tail = "\n".join((proc.stdout + proc.stderr).strip().splitlines()[-15:])
            raise SimulationError(f"isolated {name} failed (exit code {proc.returncode}):\n{tail}")
        value = pickle.loads(out_file.read_bytes())  # noqa: S301 - our own child's output
    return Isolated(value, proc.stdout + proc.stderr, proc.returncode)


def set_libcosim_log_level(level: str = "warning") -> None:
    """Set libcosim's output log level (trace, debug, info, warning, error, fatal)."""
    _libcosimpy()
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level

    log_output_level(CosimLogLevel[level.upper()])


# ---------------------------------------------------------------------- libcosim runs
class _Recorder:
    """A libcosim time-series observer over named Real variables."""

    def __init__(self, execution: Any, slaves: dict[str, int], refs: dict[str, dict[str, int]]):
        from libcosimpy.CosimEnums import CosimVariableType
        from libcosimpy.CosimObserver import CosimObserver

        self.execution = execution
        self.slaves = slaves
        self.refs = refs
        self.observer = CosimObserver.create_time_series()
        execution.add_observer(self.observer)
        self.names: list[str] = []
        self._kind = CosimVariableType.REAL

    def watch(self, names: list[str]) -> None:
        for name in names:
            comp, _, var = name.partition(".")
            if comp not in self.slaves or var not in self.refs[comp]:
                raise ConfigurationError(f"libcosim run: unknown signal {name!r}")
            if not self.observer.start_time_series(
                self.slaves[comp], self.refs[comp][var], self._kind
            ):
                raise SimulationError(f"libcosim: cannot observe {name}")
            self.names.append(name)

    def samples(self, n_steps: int) -> tuple[np.ndarray, np.ndarray]:
        """Samples 0..n_steps (libcosimpy's own reader drops the last sample when step 0 is read)."""
        from libcosimpy._internal import libcosimc, wrap_function
        from libcosimpy.CosimObserver import CosimObserver

        fn = wrap_function(
            lib=libcosimc(),
            funcname="cosim_observer_slave_get_real_samples",
            argtypes=[
                ctypes.POINTER(CosimObserver),
                ctypes.c_int,
                ctypes.c_uint32,
                ctypes.c_int64,
                ctypes.c_size_t,
                ctypes.POINTER(ctypes.c_double),
                ctypes.POINTER(ctypes.c_int64),
                ctypes.POINTER(ctypes.c_int64),
            ],
            restype=ctypes.c_int64,
        )
        m = n_steps + 1
        values = np.empty((m, len(self.names)))
        times = None
        for j, name in enumerate(self.names):
            comp, _, var = name.partition(".")
            vals = (ctypes.c_double * m)()
            steps = (ctypes.c_int64 * m)()
            tps = (ctypes.c_int64 * m)()
            got = fn(
                self.observer.ptr(), self.slaves[comp], self.refs[comp][var], 0, m, vals, steps, tps
            )
            if got != m:
                raise SimulationError(f"libcosim: {name}: got {got} samples, expected {m}")
            if list(steps) != list(range(m)):
                raise SimulationError(f"libcosim: {name}: samples are not steps 0..{n_steps}")
            values[:, j] = np.frombuffer(vals, dtype=np.float64)
            if times is None:
                times = np.frombuffer(tps, dtype=np.int64).astype(float) / NS_PER_S
        assert times is not None
        return times, values


def _signals_like_master(spec: SystemSpec) -> list[str]:
    """The signal columns our master records, in the same order."""
    needed = needed_outputs(spec)
    return [f"{n}.{v}" for n in needed for v in needed[n]]


def _slave_tables(execution: Any) -> tuple[dict[str, int], dict[str, dict[str, int]]]:
    slaves = {s.name.decode(): int(s.index) for s in execution.slave_infos()}
    refs = {
        name: {v.name.decode(): int(v.reference) for v in execution.slave_variables(i)}
        for name, i in slaves.items()
    }
    return slaves, refs


def _step_and_collect(
    execution: Any, recorder: _Recorder, n_steps: int, h_ns: int, units: list[str]
) -> SimulationResult:
    t0 = _time.perf_counter()
    ok = execution.step(n_steps)
    wall = _time.perf_counter() - t0
    status = execution.status()
    if not ok:
        from libcosimpy._internal import get_last_error_message

        raise SimulationError(
            f"libcosim: step failed at t={status.current_time / NS_PER_S:g} s: "
            f"{get_last_error_message()}"
        )
    if status.current_time != n_steps * h_ns:
        raise SimulationError(
            f"libcosim stepped to {status.current_time} ns after {n_steps} steps; expected "
            f"{n_steps * h_ns} ns (step size {h_ns} ns not applied?)"
        )
    times, values = recorder.samples(n_steps)
    return SimulationResult(times, list(recorder.names), units, values, wall_time=wall)


def _units_of(spec: SystemSpec, names: list[str]) -> list[str]:
    from fmpy import read_model_description

    units: dict[str, dict[str, str]] = {}
    for c in spec.components:
        md = read_model_description(str(c.fmu), validate=False)
        units[c.name] = {v.name: (v.unit or "") for v in md.modelVariables}
    return [units[n.partition(".")[0]][n.partition(".")[2]] for n in names]


def run_libcosim_ssp(
    ssp: Path | str,
    stop_time: float | None = None,
    *,
    signals: list[str] | None = None,
    step_size: float | None = None,
    _keep_alive: list[Any] | None = None,
) -> SimulationResult:
    """Run an ``.ssp`` with ``CosimExecution.from_ssp_file`` and record every step.

    Parameters
    ----------
    ssp : path
        The archive (libcosim unpacks it itself).
    stop_time : float, optional
        Default: the DefaultExperiment's stop time.
    signals : list of str, optional
        ``component.variable`` to record (default: the columns our master
        records for the same package, see :func:`orchestrator.engine.ssp.load_ssp_as_spec`).
    step_size : float, optional
        Only used to check libcosim's step: by default the step read from the
        OSP ``FixedStepAlgorithm`` annotation must be the one libcosim applies.

    Returns
    -------
    SimulationResult
        Row k holds the outputs after k steps, at t_k = k h (row 0: after
        initialization), like our master.
    """
    from orchestrator.engine.ssp import load_ssp_as_spec

    execution_mod = _libcosimpy()
    loaded = load_ssp_as_spec(ssp)
    h = step_size or loaded.step_size
    stop = loaded.stop_time if stop_time is None else float(stop_time)
    names = signals or _signals_like_master(loaded.spec)
    units = _units_of(loaded.spec, names)
    try:
        execution = execution_mod.CosimExecution.from_ssp_file(str(Path(ssp).resolve()))
    except AssertionError:  # libcosimpy asserts on a null execution
        from libcosimpy._internal import get_last_error_message

        raise SimulationError(f"libcosim cannot load {ssp}: {get_last_error_message()}") from None
    slaves, refs = _slave_tables(execution)
    recorder = _Recorder(execution, slaves, refs)
    recorder.watch(names)
    n_steps = int(round(stop / h))
    result = _step_and_collect(execution, recorder, n_steps, to_ns(h), units)
    if _keep_alive is not None:
        _keep_alive.append((execution, recorder))
    return result


def run_libcosim_spec(
    spec: SystemSpec,
    stop_time: float,
    *,
    parameters: dict[str, dict[str, Any]] | None = None,
    _keep_alive: list[Any] | None = None,
) -> SimulationResult:
    """Build ``spec`` through libcosimpy's API and run it with libcosim's fixed-step algorithm.

    Each component becomes a local slave, its parameters initial values
    (typed from the model description), each connection a
    ``connect_real_variables``; the execution steps ``spec.step_size``.

    Returns
    -------
    SimulationResult
        Same columns and row convention as :func:`orchestrator.engine.master.simulate`.
    """
    from fmpy import read_model_description

    execution_mod = _libcosimpy()
    from libcosimpy.CosimSlave import CosimLocalSlave

    h_ns = to_ns(spec.step_size)
    execution = execution_mod.CosimExecution.from_step_size(h_ns)
    keep: list[Any] = []  # slaves must outlive the execution's use of them
    slaves: dict[str, int] = {}
    variables: dict[str, dict[str, Any]] = {}
    for comp in spec.components:
        slave = CosimLocalSlave(str(Path(comp.fmu).resolve()), comp.name)
        keep.append(slave)
        index = execution.add_local_slave(slave)
        if index < 0:
            from libcosimpy._internal import get_last_error_message

            raise SimulationError(f"libcosim: cannot add {comp.name}: {get_last_error_message()}")
        slaves[comp.name] = index
        md = read_model_description(str(comp.fmu), validate=False)
        variables[comp.name] = {v.name: v for v in md.modelVariables}
        values = dict(comp.parameters)
        values.update((parameters or {}).get(comp.name, {}))
        for name, value in values.items():
            var = variables[comp.name].get(name)
            if var is None:
                raise ConfigurationError(f"component {comp.name}: unknown parameter {name!r}")
            vr = var.valueReference
            if var.type == "Real":
                ok = execution.real_initial_value(index, vr, float(value))
            elif var.type in ("Integer", "Enumeration"):
                ok = execution.integer_initial_value(index, vr, int(value))
            elif var.type == "Boolean":
                ok = execution.boolean_initial_value(index, vr, bool(value))
            else:
                ok = execution.string_initial_value(index, vr, str(value))
            if not ok:
                raise SimulationError(f"libcosim: cannot set {comp.name}.{name} = {value!r}")
    for c in spec.connections:
        src = variables[c.src][c.src_var]
        dst = variables[c.dst][c.dst_var]
        rc = execution.connect_real_variables(
            slaves[c.src], src.valueReference, slaves[c.dst], dst.valueReference
        )
        if rc != 0:
            from libcosimpy._internal import get_last_error_message

            raise SimulationError(f"libcosim: cannot connect {c}: {get_last_error_message()}")
    refs = {n: {v: variables[n][v].valueReference for v in variables[n]} for n in variables}
    recorder = _Recorder(execution, slaves, refs)
    names = _signals_like_master(spec)
    recorder.watch(names)
    n_steps = int(round(stop_time / spec.step_size))
    result = _step_and_collect(execution, recorder, n_steps, h_ns, _units_of(spec, names))
    if _keep_alive is not None:
        _keep_alive.append((execution, recorder, keep))
    return result


def run_libcosim_both(
    ssp: Path | str, spec: SystemSpec, stop_time: float
) -> tuple[SimulationResult, SimulationResult]:
    """:func:`run_libcosim_ssp` and :func:`run_libcosim_spec` in one process.

    The first execution is kept alive until the second has finished, so that
    its unzip folders (which provide the shared Python modules, see
    :func:`run_isolated`) still exist.  Call it through :func:`run_isolated`.
    """
    alive: list[Any] = []
    from_ssp = run_libcosim_ssp(ssp, stop_time, _keep_alive=alive)
    from_api = run_libcosim_spec(spec, stop_time, _keep_alive=alive)
    alive.clear()
    return from_ssp, from_api


# ---------------------------------------------------------------------- fmpy SSP
def run_fmpy_ssp(
    ssp: Path | str,
    stop_time: float | None = None,
    *,
    step_size: float | None = None,
    string_parameters: bool = False,
) -> SimulationResult:
    """Run an ``.ssp`` with :func:`fmpy.ssp.simulation.simulate_ssp`.

    fmpy's master ignores the package's parameter bindings, its
    DefaultExperiment and the step annotation, so they are read here
    (:func:`orchestrator.engine.ssp.load_ssp_as_spec`) and passed explicitly.

    Parameters
    ----------
    string_parameters : bool
        fmpy's ``set_value`` rejects String variables.  With ``True`` a
        String-capable ``set_value`` is patched in for the duration of the
        call (the only change to fmpy's algorithm); with ``False`` a String
        parameter raises :class:`ConfigurationError`.

    Returns
    -------
    SimulationResult
        Rows k = 1..N: fmpy records, under time t_k, the connector values
        *after* ``doStep(t_k, h)``, i.e. the values at t_{k+1}; here the time
        axis is shifted by one step so that row times mean what they mean in
        our master.  There is no row for t_0.
    """
    import fmpy.ssp.simulation as fsim
    from fmpy.ssp.ssd import Parameter, ParameterSet

    from orchestrator.engine.ssp import load_ssp_as_spec

    loaded = load_ssp_as_spec(ssp)
    h = float(step_size or loaded.step_size)
    stop = loaded.stop_time if stop_time is None else float(stop_time)
    pset = ParameterSet(name="vargain")
    has_strings = False
    for comp in loaded.spec.components:
        for name, value in comp.parameters.items():
            has_strings |= isinstance(value, str)
            pset.parameters.append(
                Parameter(name=f"{comp.name}.{name}", type=type(value).__name__, value=value)
            )
    if has_strings and not string_parameters:
        raise ConfigurationError(
            f"{ssp}: fmpy's SSP master cannot set String parameters "
            "(set_value: 'Unsupported type: String'); pass string_parameters=True"
        )
    original = fsim.set_value

    def set_value(component: Any, name: str, value: Any) -> None:
        variable = component.variables[name]
        if variable.type == "String":
            component.fmu.setString([variable.valueReference], [str(value)])
        else:
            original(component, name, value)

    n_steps = int(round(stop / h))
    # fmpy loops ``while time < stop_time`` with ``time += step_size``: stop half a
    # step early so that float accumulation cannot add a step.
    t0 = _time.perf_counter()
    if has_strings:
        fsim.set_value = set_value
    try:
        rows = fsim.simulate_ssp(
            str(ssp), stop_time=(n_steps - 0.5) * h, step_size=h, parameter_set=pset
        )
    finally:
        fsim.set_value = original
    wall = _time.perf_counter() - t0
    if len(rows) != n_steps:
        raise SimulationError(f"fmpy SSP master made {len(rows)} steps; expected {n_steps}")
    names = [n for n in rows.dtype.names if n != "time"]
    values = np.column_stack([rows[n].astype(float) for n in names])
    units = _units_of(loaded.spec, names)
    return SimulationResult(rows["time"] + h, names, units, values, wall_time=wall)


# ---------------------------------------------------------------------- FMU container
def _container_module() -> Any:
    try:
        from fmu_manipulation_toolbox.container import FMUContainer
    except ImportError:
        raise ConfigurationError(
            "fmu-manipulation-toolbox is not installed; install the extra: "
            "pip install 'vargain[interop]'"
        ) from None
    return FMUContainer


def build_container(spec: SystemSpec, out: Path | str, *, identifier: str = "vargain") -> Path:
    """The system as one FMU: an FMU container made by fmu-manipulation-toolbox.

    The container embeds every component's FMU, links them as ``spec.connections``
    do, applies each component's parameters as start values, steps them all with
    ``spec.step_size`` (its PARALLEL, i.e. Jacobi, schedule) and exposes every
    signal our master records as an output named ``component.variable``.

    Two components may not use the same FMU file (the container names embedded
    FMUs by file name).

    Returns
    -------
    Path
        ``out`` (a ``.fmu`` file).
    """
    import shutil

    container_cls = _container_module()
    out = Path(out)
    files = [Path(c.fmu).name for c in spec.components]
    if len(set(files)) != len(files):
        raise ConfigurationError(
            f"an FMU container names embedded FMUs by file name; got {', '.join(files)}"
        )
    by_name = {c.name: Path(c.fmu).name for c in spec.components}
    with tempfile.TemporaryDirectory(prefix="vargain_container_") as tmp:
        work = Path(tmp)
        for c in spec.components:
            shutil.copyfile(c.fmu, work / Path(c.fmu).name)
        container = container_cls(identifier, work, fmi_version=2)
        for c in spec.components:
            container.get_fmu(by_name[c.name])
        for k in spec.connections:
            container.add_link(by_name[k.src], k.src_var, by_name[k.dst], k.dst_var)
        for c in spec.components:
            for name, value in c.parameters.items():
                container.add_start_value(by_name[c.name], name, value)
        for signal in _signals_like_master(spec):
            comp, _, var = signal.partition(".")
            container.add_output(by_name[comp], var, signal)
        container.make_fmu(f"{identifier}.fmu", step_size=spec.step_size)
        out.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(work / f"{identifier}.fmu", out)
    return out


def run_container_fmpy(
    spec: SystemSpec,
    stop_time: float,
    *,
    output_interval: float | None = None,
    container: Path | str | None = None,
) -> SimulationResult:
    """Build the system's FMU container and run it with :func:`fmpy.simulate_fmu`.

    ``output_interval=None`` leaves fmpy's default (DefaultExperiment's step,
    doubled until at most 1000 output points); the container then makes several
    internal steps of ``spec.step_size`` per call.  Columns carry our master's
    signal names; the row at t_k is what the container outputs after stepping
    to t_k (fmpy records t = 0 after initialization).
    """
    import fmpy

    with tempfile.TemporaryDirectory(prefix="vargain_container_run_") as tmp:
        path = (
            Path(container)
            if container is not None
            else build_container(spec, Path(tmp) / "vargain.fmu")
        )
        t0 = _time.perf_counter()
        kw = {} if output_interval is None else {"output_interval": output_interval}
        rows = fmpy.simulate_fmu(str(path), stop_time=stop_time, **kw)
        wall = _time.perf_counter() - t0
    names = _signals_like_master(spec)
    values = np.column_stack([rows[n].astype(float) for n in names])
    return SimulationResult(
        rows["time"].astype(float), names, _units_of(spec, names), values, wall_time=wall
    )


# ---------------------------------------------------------------------- conformance
@dataclass
class ConformanceReport:
    """What libcosim did with one FMU (see :func:`libcosim_conformance`)."""

    fmu: Path
    ok: bool
    log: str
    warnings: list[str]
    error: str | None = None


def _conformance_steps(fmu: str, steps: int, step_size: float) -> str | None:
    """Child side of :func:`libcosim_conformance`: ``None`` or what failed."""
    execution_mod = _libcosimpy()
    from libcosimpy.CosimSlave import CosimLocalSlave

    execution = execution_mod.CosimExecution.from_step_size(to_ns(step_size))
    slave = CosimLocalSlave(fmu, "dut")
    if execution.add_local_slave(slave) < 0:
        return "add_local_slave failed"
    if not execution.step(steps):  # the first step initializes
        return "step failed"
    if execution.status().current_time != steps * to_ns(step_size):
        return "did not reach the expected time"
    del execution  # fmi2Terminate + fmi2FreeInstance
    return None


def libcosim_conformance(
    fmu: Path | str, *, steps: int = 4, step_size: float | None = None
) -> ConformanceReport:
    """Load, initialize, step and terminate one FMU alone in libcosim; return its log.

    Runs in a child process (:func:`run_isolated`) with libcosim's log level
    at ``info``, so that libcosim and FMI Library (which parses the model
    description) report everything; ``warnings`` are the lines tagged
    ``[warning]``, ``[error]`` or ``[fatal]``.
    """
    from fmpy import read_model_description

    fmu = Path(fmu).resolve()
    md = read_model_description(str(fmu), validate=False)
    h = step_size or (md.defaultExperiment.stepSize if md.defaultExperiment else None) or 0.0025
    try:
        iso = run_isolated("_conformance_steps", str(fmu), steps, float(h), log_level="info")
    except SimulationError as exc:
        return ConformanceReport(fmu, False, str(exc), [str(exc)], "child process failed")
    warnings = iso.log_lines("warning", "error", "fatal")
    error = iso.value
    return ConformanceReport(fmu, error is None and not warnings, iso.log, warnings, error)


def ssp_fmu_names(ssp: Path | str) -> list[str]:
    """FMU members of an ``.ssp`` archive."""
    with zipfile.ZipFile(ssp) as zf:
        return [n for n in zf.namelist() if n.endswith(".fmu")]


def max_abs_diff(
    a: SimulationResult,
    b: SimulationResult,
    names: list[str] | None = None,
    *,
    rows: slice | None = None,
) -> dict[str, float]:
    """max |a − b| per signal over the rows both have at equal times.

    Rows are matched by time (to 1e-9 s); ``rows`` further restricts the
    matched rows (e.g. ``slice(1, None)``).
    """
    names = names or [n for n in a.names if n in b.names]
    ia = {round(t * 1e9): i for i, t in enumerate(a.time)}
    pairs = [(ia[round(t * 1e9)], j) for j, t in enumerate(b.time) if round(t * 1e9) in ia]
    if rows is not None:
        pairs = pairs[rows]
    if not pairs:
        raise ValueError("the two results share no time point")
    ra = np.array([p[0] for p in pairs])
    rb = np.array([p[1] for p in pairs])
    return {n: float(np.max(np.abs(a[n][ra] - b[n][rb]))) for n in names}
