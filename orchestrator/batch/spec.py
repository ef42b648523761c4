"""Parameter sweeps of an experiment on Dask (``vargain sweep SPEC``).

A sweep spec (TOML) names an experiment, which of its controller runs to
simulate, and the parameters to vary::

    name = "robustness"
    experiment = "sofpd-vs-pd"      # shipped name or path to a TOML file
    runs = ["sofpd", "pd"]          # default: every controller run
    stop_time = 20.0                # optional override of the experiment's
    mode = "grid"                   # "grid" | "list" | "random"

    [[parameters]]
    target = "plant.payload"        # component.variable
    range = { start = 0.0, stop = 2.0, num = 5 }

    [[parameters]]
    target = "plant.friction_scale"
    values = [0.7, 1.0, 1.3]

A parameter gives ``values = [...]``, ``range = {start, stop, num}``
(``numpy.linspace``) or ``distribution = "uniform"`` (``low``, ``high``) /
``"normal"`` (``mean``, ``std``).  ``mode = "grid"`` takes the cartesian
product, ``"list"`` zips equal-length lists, ``"random"`` draws ``samples``
points with ``seed`` (values lists are sampled uniformly, ranges as
``uniform(start, stop)``).  Every point is run once per selected controller
run; the run id ``r00042-sofpd`` is the point index and the run name.

Execution: every run is a task on a Dask cluster of worker *processes* with
one thread each (pythonfmu FMUs run Python inside the host process and hold
state, so two tasks must never share an FMU instance).  Each worker keeps its
loaded :class:`~orchestrator.master.System` per (experiment, run, stop time)
in a module-global cache and reuses it through ``System.run`` (which resets
the FMUs), so FMUs are extracted and instantiated once per worker.

Results: ``DIR/rows.jsonl`` gets one JSON line per finished run (flushed and
fsynced at once), ``DIR/results.parquet`` (and ``results.csv``) is rewritten
from it periodically and at the end, ``DIR/sweep.json`` holds the spec and its
hash.  Rerunning the same command resumes: run ids already recorded are
skipped; a different spec in the same folder is an error.
"""

from __future__ import annotations

import copy
import dataclasses
import hashlib
import itertools
import json
import math
import os
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from orchestrator.experiments import Experiment, experiment_to_dict, load_experiment
from vargain.errors import ConfigurationError, SimulationError

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

SWEEP_DIR = Path(__file__).resolve().parent / "sweeps"
MODES = ("grid", "list", "random")
DISTRIBUTIONS = ("uniform", "normal")
COMPONENTS = ("reference", "plant", "controller")
#: Environment variable: if set, every worker appends ``run_id pid`` to that file
#: each time it starts a run (used by the tests to prove that no run is done twice).
EXEC_LOG_ENV = "VARGAIN_SWEEP_EXEC_LOG"

_TOP_KEYS = {
    "name",
    "description",
    "experiment",
    "runs",
    "stop_time",
    "mode",
    "samples",
    "seed",
    "parameters",
    "claim",
}
_PARAM_KEYS = {
    "target",
    "values",
    "range",
    "distribution",
    "low",
    "high",
    "mean",
    "std",
}
_RANGE_KEYS = {"start", "stop", "num"}


# ---------------------------------------------------------------------- spec
@dataclass(frozen=True)
class ParameterSpec:
    """One varied parameter of a sweep.

    Attributes
    ----------
    target : str
        ``component.variable``, e.g. ``"plant.payload"``.
    kind : {"values", "range", "distribution"}
        How the values are given.
    values : tuple or None
        The explicit values (``kind == "values"``).
    start, stop : float or None
        Range end points (``kind == "range"``).
    num : int or None
        Number of range points.
    distribution : {"uniform", "normal"} or None
        Random distribution (``kind == "distribution"``).
    low, high, mean, std : float or None
        Distribution parameters.
    """

    target: str
    kind: str
    values: tuple[Any, ...] | None = None
    start: float | None = None
    stop: float | None = None
    num: int | None = None
    distribution: str | None = None
    low: float | None = None
    high: float | None = None
    mean: float | None = None
    std: float | None = None

    @property
    def component(self) -> str:
        """Component name (``reference``, ``plant`` or ``controller``)."""
        return self.target.partition(".")[0]

    @property
    def variable(self) -> str:
        """FMU variable name, e.g. ``payload`` or ``setpoint[1]``."""
        return self.target.partition(".")[2]

    def grid_values(self) -> list[Any]:
        """The deterministic value list (``values`` or ``range``)."""
        if self.kind == "values":
            assert self.values is not None
            return list(self.values)
        if self.kind == "range":
            assert self.start is not None and self.stop is not None and self.num is not None
            return [float(x) for x in np.linspace(self.start, self.stop, self.num)]
        raise ConfigurationError(f"parameter {self.target}: a distribution needs mode = 'random'")

    def sample(self, rng: np.random.Generator, n: int) -> list[Any]:
        """``n`` random values (mode ``random``)."""
        if self.kind == "values":
            assert self.values is not None
            idx = rng.integers(0, len(self.values), size=n)
            return [self.values[int(i)] for i in idx]
        if self.kind == "range":
            return [float(x) for x in rng.uniform(self.start, self.stop, size=n)]
        if self.distribution == "uniform":
            return [float(x) for x in rng.uniform(self.low, self.high, size=n)]
        return [float(x) for x in rng.normal(self.mean, self.std, size=n)]

    def to_dict(self) -> dict[str, Any]:
        """The TOML table of this parameter (only the keys that are set)."""
        out: dict[str, Any] = {"target": self.target}
        if self.kind == "values":
            out["values"] = list(self.values or ())
        elif self.kind == "range":
            out["range"] = {"start": self.start, "stop": self.stop, "num": self.num}
        else:
            out["distribution"] = self.distribution
            if self.distribution == "uniform":
                out["low"], out["high"] = self.low, self.high
            else:
                out["mean"], out["std"] = self.mean, self.std
        return out


@dataclass(frozen=True)
class SweepSpec:
    """A validated sweep file.

    Attributes
    ----------
    name : str
        Sweep name (default output folder ``results/sweeps/NAME``).
    experiment : Experiment
        The loaded experiment (by shipped name or path).
    runs : tuple of str
        Selected controller runs of the experiment.
    parameters : tuple of ParameterSpec
        The varied parameters, in file order.
    mode : {"grid", "list", "random"}
    stop_time : float
        Stop time of every run, s (the sweep's override or the experiment's).
    samples, seed : int or None
        Random mode: number of points and seed.
    description, claim : str
        Free text; ``claim`` is quoted in ``report.md``.
    source : str
        File the spec was read from.
    """

    name: str
    experiment: Experiment
    runs: tuple[str, ...]
    parameters: tuple[ParameterSpec, ...]
    mode: str = "grid"
    stop_time: float = 20.0
    samples: int | None = None
    seed: int | None = None
    description: str = ""
    claim: str = ""
    source: str = ""

    def to_dict(self) -> dict[str, Any]:
        """Canonical JSON-able form (what the spec hash is computed from)."""
        return {
            "name": self.name,
            "experiment": experiment_to_dict(self.experiment),
            "runs": list(self.runs),
            "stop_time": self.stop_time,
            "mode": self.mode,
            "samples": self.samples,
            "seed": self.seed,
            "parameters": [p.to_dict() for p in self.parameters],
        }

    @property
    def spec_hash(self) -> str:
        """SHA-256 of :meth:`to_dict` (experiment contents included; free text excluded)."""
        text = json.dumps(self.to_dict(), sort_keys=True, allow_nan=True)
        return hashlib.sha256(text.encode()).hexdigest()

    @property
    def targets(self) -> list[str]:
        """The varied ``component.variable`` names, in file order."""
        return [p.target for p in self.parameters]


def _where(source: str, key: str) -> str:
    return f"{source}: {key}" if source else key


def _num(value: Any, where: str, *, integer: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ConfigurationError(f"{where} must be a number; got {value!r}")
    if integer and not isinstance(value, int):
        raise ConfigurationError(f"{where} must be an integer; got {value!r}")
    if not math.isfinite(float(value)):
        raise ConfigurationError(f"{where} must be finite; got {value!r}")
    return float(value)


def _check_keys(table: dict[str, Any], allowed: set[str], where: str) -> None:
    unknown = sorted(set(table) - allowed)
    if unknown:
        raise ConfigurationError(
            f"{where}: unknown key(s) {', '.join(map(repr, unknown))}; "
            f"allowed: {', '.join(sorted(allowed))}"
        )


def _parameter(data: Any, source: str, i: int) -> ParameterSpec:
    where = _where(source, f"parameters[{i}]")
    if not isinstance(data, dict):
        raise ConfigurationError(f"{where} must be a table; got {data!r}")
    _check_keys(data, _PARAM_KEYS, where)
    target = data.get("target")
    if not isinstance(target, str) or "." not in target:
        raise ConfigurationError(
            f"{where}.target must read 'component.variable' (e.g. 'plant.payload'); got {target!r}"
        )
    comp, _, var = target.partition(".")
    if comp not in COMPONENTS or not var:
        raise ConfigurationError(
            f"{where}.target {target!r}: component must be one of {', '.join(COMPONENTS)}"
        )
    where = f"{where} ({target})"
    given = [k for k in ("values", "range", "distribution") if k in data]
    if len(given) != 1:
        raise ConfigurationError(
            f"{where}: give exactly one of 'values', 'range' or 'distribution'; got "
            f"{', '.join(given) or 'none'}"
        )
    kind = given[0]
    dist_keys = {"low", "high", "mean", "std"} & set(data)
    if kind != "distribution" and dist_keys:
        raise ConfigurationError(
            f"{where}: key(s) {', '.join(sorted(dist_keys))} only go with 'distribution'"
        )
    if kind == "values":
        values = data["values"]
        if not isinstance(values, list) or not values:
            raise ConfigurationError(f"{where}.values must be a non-empty list; got {values!r}")
        for v in values:
            if not isinstance(v, (bool, int, float, str)) or (
                isinstance(v, float) and not math.isfinite(v)
            ):
                raise ConfigurationError(
                    f"{where}.values: every value must be a finite number, boolean or string; "
                    f"got {v!r}"
                )
        return ParameterSpec(target, "values", values=tuple(values))
    if kind == "range":
        rng = data["range"]
        if not isinstance(rng, dict):
            raise ConfigurationError(
                f"{where}.range must be a table {{start, stop, num}}; got {rng!r}"
            )
        _check_keys(rng, _RANGE_KEYS, f"{where}.range")
        for k in sorted(_RANGE_KEYS):
            if k not in rng:
                raise ConfigurationError(f"{where}.range: missing key {k!r}")
        start = _num(rng["start"], f"{where}.range.start")
        stop = _num(rng["stop"], f"{where}.range.stop")
        num = int(_num(rng["num"], f"{where}.range.num", integer=True))
        if num < 1:
            raise ConfigurationError(f"{where}.range.num must be >= 1; got num={num}")
        if num > 1 and start == stop:
            raise ConfigurationError(
                f"{where}.range is empty: start == stop == {start} with num={num}"
            )
        return ParameterSpec(target, "range", start=start, stop=stop, num=num)
    dist = data["distribution"]
    if dist not in DISTRIBUTIONS:
        raise ConfigurationError(
            f"{where}.distribution must be one of {', '.join(DISTRIBUTIONS)}; got {dist!r}"
        )
    need = ("low", "high") if dist == "uniform" else ("mean", "std")
    wrong = sorted(dist_keys - set(need))
    if wrong:
        raise ConfigurationError(
            f"{where}: a {dist} distribution takes {' and '.join(need)}; got {', '.join(wrong)}"
        )
    for k in need:
        if k not in data:
            raise ConfigurationError(f"{where}: a {dist} distribution needs key {k!r}")
    a = _num(data[need[0]], f"{where}.{need[0]}")
    b = _num(data[need[1]], f"{where}.{need[1]}")
    if dist == "uniform":
        if a >= b:
            raise ConfigurationError(f"{where}: low must be < high; got low={a}, high={b}")
        return ParameterSpec(target, "distribution", distribution=dist, low=a, high=b)
    if b <= 0:
        raise ConfigurationError(f"{where}: std must be > 0; got std={b}")
    return ParameterSpec(target, "distribution", distribution=dist, mean=a, std=b)


def sweep_from_dict(data: dict[str, Any], source: str = "") -> SweepSpec:
    """Validate a parsed sweep table (errors name the key and ``source``).

    Parameters
    ----------
    data : dict
        The parsed TOML.
    source : str, optional
        File name used in error messages; relative experiment paths are
        resolved against its folder.

    Returns
    -------
    SweepSpec

    Raises
    ------
    ConfigurationError
        Unknown keys, wrong types, unknown experiment or runs, empty ranges,
        ``num < 1``, ``low >= high``, ``std <= 0``, list lengths that differ
        in list mode, distributions outside random mode.
    """
    if not isinstance(data, dict):
        raise ConfigurationError(f"{source or 'sweep'} must be a table")
    _check_keys(data, _TOP_KEYS, _where(source, "top level"))
    name = data.get("name")
    if not isinstance(name, str) or not name or "/" in name:
        raise ConfigurationError(
            f"{_where(source, 'name')} must be a non-empty string without '/'; got {name!r}"
        )
    exp_ref = data.get("experiment")
    if not isinstance(exp_ref, str) or not exp_ref:
        raise ConfigurationError(
            f"{_where(source, 'experiment')} must name a shipped experiment or a TOML path; "
            f"got {exp_ref!r}"
        )
    exp_path = Path(exp_ref)
    if exp_path.suffix and not exp_path.is_absolute() and source:
        candidate = Path(source).parent / exp_path
        if candidate.is_file():
            exp_path = candidate
    exp = load_experiment(exp_path if exp_path.suffix else exp_ref)
    if exp.include:
        raise ConfigurationError(
            f"{_where(source, 'experiment')}: {exp.name} only includes other experiments "
            f"({', '.join(exp.include)}); sweep one of those"
        )
    runs = data.get("runs", exp.run_names())
    if not isinstance(runs, list) or not runs or not all(isinstance(r, str) for r in runs):
        raise ConfigurationError(
            f"{_where(source, 'runs')} must be a non-empty list of controller run names"
        )
    for r in runs:
        if r not in exp.run_names():
            raise ConfigurationError(
                f"{_where(source, 'runs')}: experiment {exp.name} has no controller run {r!r}; "
                f"runs: {', '.join(exp.run_names())}"
            )
    if len(set(runs)) != len(runs):
        raise ConfigurationError(f"{_where(source, 'runs')} lists a run twice: {runs}")
    stop_time = exp.stop_time
    if "stop_time" in data:
        stop_time = _num(data["stop_time"], _where(source, "stop_time"))
        if stop_time < exp.step_size:
            raise ConfigurationError(
                f"{_where(source, 'stop_time')} must be >= the step size {exp.step_size} s; "
                f"got stop_time={stop_time}"
            )
    mode = data.get("mode", "grid")
    if mode not in MODES:
        raise ConfigurationError(
            f"{_where(source, 'mode')} must be one of {', '.join(MODES)}; got {mode!r}"
        )
    samples = seed = None
    if mode == "random":
        if "samples" not in data:
            raise ConfigurationError(
                f"{_where(source, 'samples')}: mode 'random' needs samples = N"
            )
        samples = int(_num(data["samples"], _where(source, "samples"), integer=True))
        if samples < 1:
            raise ConfigurationError(f"{_where(source, 'samples')} must be >= 1; got {samples}")
        seed = int(_num(data.get("seed", 0), _where(source, "seed"), integer=True))
    else:
        for k in ("samples", "seed"):
            if k in data:
                raise ConfigurationError(
                    f"{_where(source, k)} only applies to mode = 'random' (mode is {mode!r})"
                )
    plist = data.get("parameters", [])
    if not isinstance(plist, list) or not plist:
        raise ConfigurationError(
            f"{_where(source, 'parameters')}: need at least one [[parameters]]"
        )
    params = tuple(_parameter(p, source, i) for i, p in enumerate(plist))
    seen: set[str] = set()
    for p in params:
        if p.target in seen:
            raise ConfigurationError(
                f"{_where(source, 'parameters')}: target {p.target!r} is given twice"
            )
        seen.add(p.target)
    if mode != "random":
        for p in params:
            if p.kind == "distribution":
                raise ConfigurationError(
                    f"{_where(source, 'parameters')} ({p.target}): distribution "
                    f"{p.distribution!r} needs mode = 'random' (mode is {mode!r})"
                )
    if mode == "list":
        lengths = {p.target: len(p.grid_values()) for p in params}
        if len(set(lengths.values())) > 1:
            raise ConfigurationError(
                f"{_where(source, 'parameters')}: mode 'list' zips the value lists, which must "
                "have equal lengths; got " + ", ".join(f"{t}: {n}" for t, n in lengths.items())
            )
    return SweepSpec(
        name=name,
        experiment=exp,
        runs=tuple(runs),
        parameters=params,
        mode=mode,
        stop_time=float(stop_time),
        samples=samples,
        seed=seed,
        description=str(data.get("description", "")),
        claim=str(data.get("claim", "")),
        source=source,
    )


def load_sweep(path: str | Path, *, fmu_dir: Path | None = None) -> SweepSpec:
    """Load a shipped sweep by name, or a sweep TOML file by path.

    Parameters
    ----------
    path : str or Path
        ``"robustness"`` (shipped, ``orchestrator/sweeps/robustness.toml``)
        or a file path.
    fmu_dir : Path, optional
        If given, also check every target against the FMUs' model
        descriptions (building the FMUs there if needed), see
        :func:`validate_targets`.

    Returns
    -------
    SweepSpec

    Raises
    ------
    ConfigurationError
        Unknown file or any invalid key or value (the message names it).
    """
    p = Path(path)
    if not p.suffix and not p.exists():
        candidate = SWEEP_DIR / f"{path}.toml"
        if not candidate.is_file():
            shipped = ", ".join(sorted(x.stem for x in SWEEP_DIR.glob("*.toml")))
            raise ConfigurationError(f"unknown sweep {str(path)!r}; shipped sweeps: {shipped}")
        p = candidate
    if not p.is_file():
        raise ConfigurationError(f"sweep file {p} does not exist")
    try:
        data = tomllib.loads(p.read_text())
    except tomllib.TOMLDecodeError as exc:
        raise ConfigurationError(f"{p}: invalid TOML: {exc}") from None
    spec = sweep_from_dict(data, source=str(p))
    if fmu_dir is not None:
        spec = validate_targets(spec, Path(fmu_dir))
    return spec


# ---------------------------------------------------------------------- FMU checks
def _fmu_names(spec: SweepSpec) -> dict[str, list[str]]:
    exp = spec.experiment
    assert exp.reference is not None and exp.plant is not None
    return {
        "reference": [exp.reference.fmu],
        "plant": [exp.plant.fmu],
        "controller": [exp.controller(r).fmu for r in spec.runs],
    }


def resolved_experiment(spec: SweepSpec, fmu_dir: Path) -> Experiment:
    """The experiment with every FMU given by its built file path.

    Builds the FMUs named by build name into ``fmu_dir`` (once, in the
    calling process), so that workers never build or check sources.
    """
    from orchestrator.runner import resolve_fmu

    exp = spec.experiment
    assert exp.reference is not None and exp.plant is not None
    cache: dict[str, str] = {}

    def res(name: str) -> str:
        if name not in cache:
            cache[name] = str(Path(resolve_fmu(name, fmu_dir)).resolve())
        return cache[name]

    return dataclasses.replace(
        exp,
        reference=dataclasses.replace(exp.reference, fmu=res(exp.reference.fmu)),
        plant=dataclasses.replace(exp.plant, fmu=res(exp.plant.fmu)),
        controllers=tuple(
            dataclasses.replace(c, fmu=res(c.fmu)) if c.name in spec.runs else c
            for c in exp.controllers
        ),
    )


def validate_targets(spec: SweepSpec, fmu_dir: Path) -> SweepSpec:
    """Check every target against the model descriptions of the FMUs.

    A ``controller.*`` target must be a parameter of every selected run's
    controller FMU.  Values are converted to the variable's type (Real →
    float, Integer → int, Boolean → bool); a value that does not fit is an
    error.

    Returns
    -------
    SweepSpec
        ``spec`` with the values of every ``values`` list converted.

    Raises
    ------
    ConfigurationError
        Unknown target (the message lists close names), a target that is not
        a parameter/input, or a value of the wrong type.
    """
    from fmpy import read_model_description

    exp = resolved_experiment(spec, fmu_dir)
    assert exp.reference is not None and exp.plant is not None
    files = {
        "reference": [("reference", exp.reference.fmu)],
        "plant": [("plant", exp.plant.fmu)],
        "controller": [(r, exp.controller(r).fmu) for r in spec.runs],
    }
    mds: dict[str, Any] = {}
    new_params = []
    for p in spec.parameters:
        types = set()
        for who, fmu in files[p.component]:
            if fmu not in mds:
                mds[fmu] = {
                    v.name: v for v in read_model_description(fmu, validate=False).modelVariables
                }
            variables = mds[fmu]
            v = variables.get(p.variable)
            where = (
                f"run {who!r} ({Path(fmu).name})" if p.component == "controller" else Path(fmu).name
            )
            if v is None:
                settable = sorted(
                    n for n, x in variables.items() if x.causality in ("parameter", "input")
                )
                base = p.variable.split("[")[0].lower()
                close = [n for n in settable if n.split("[")[0].lower() == base] or [
                    n for n in settable if base[:3] in n.lower()
                ]
                hint = f"; did you mean {', '.join(close[:6])}?" if close else ""
                raise ConfigurationError(
                    f"sweep {spec.name}: unknown parameter target {p.target!r}: {where} has no "
                    f"variable {p.variable!r}{hint}"
                )
            if v.causality != "parameter":
                raise ConfigurationError(
                    f"sweep {spec.name}: target {p.target!r} is {v.causality} in {where}; "
                    "only parameters can be swept"
                )
            types.add(v.type)
        vtype = types.pop() if len(types) == 1 else "Real"
        new_params.append(_typed(p, vtype, spec.name))
    return dataclasses.replace(spec, parameters=tuple(new_params))


def _typed(p: ParameterSpec, vtype: str, sweep: str) -> ParameterSpec:
    where = f"sweep {sweep}: parameter {p.target} ({vtype})"
    if vtype == "Real":
        if p.kind == "values":
            out = []
            for v in p.values or ():
                if isinstance(v, (bool, str)):
                    raise ConfigurationError(f"{where}: values must be numbers; got {v!r}")
                out.append(float(v))
            return dataclasses.replace(p, values=tuple(out))
        return p
    if vtype in ("Integer", "Enumeration"):
        if p.kind != "values":
            raise ConfigurationError(f"{where}: an integer parameter takes a 'values' list")
        for v in p.values or ():
            if isinstance(v, bool) or not isinstance(v, int):
                raise ConfigurationError(f"{where}: values must be integers; got {v!r}")
        return p
    if vtype == "Boolean":
        if p.kind != "values" or not all(isinstance(v, bool) for v in p.values or ()):
            raise ConfigurationError(f"{where}: takes a 'values' list of true/false")
        return p
    if p.kind != "values" or not all(isinstance(v, str) for v in p.values or ()):
        raise ConfigurationError(f"{where}: takes a 'values' list of strings")
    return p


# ---------------------------------------------------------------------- expansion
def points(spec: SweepSpec) -> list[dict[str, Any]]:
    """The parameter points of the sweep: ``{target: value}`` in a fixed order."""
    targets = spec.targets
    if spec.mode == "grid":
        lists = [p.grid_values() for p in spec.parameters]
        return [dict(zip(targets, combo, strict=True)) for combo in itertools.product(*lists)]
    if spec.mode == "list":
        lists = [p.grid_values() for p in spec.parameters]
        return [dict(zip(targets, combo, strict=True)) for combo in zip(*lists, strict=True)]
    assert spec.samples is not None
    rng = np.random.default_rng(spec.seed)
    cols = [p.sample(rng, spec.samples) for p in spec.parameters]
    return [dict(zip(targets, combo, strict=True)) for combo in zip(*cols, strict=True)]


def expand(spec: SweepSpec) -> list[dict[str, Any]]:
    """Every run of the sweep, in a deterministic order.

    Returns
    -------
    list of dict
        One entry per (point, controller run), point-major:
        ``run_id`` (``"r00042-sofpd"``), ``point`` (index), ``run`` (controller
        run name), ``values`` (``{target: value}``) and ``overrides``
        (``{"plant": {...}, "controller": {...}, "reference": {...}}``, the
        form :meth:`System.run <orchestrator.master.System.run>` takes).
    """
    width = max(5, len(str(max(len(points(spec)) - 1, 0))))
    out = []
    for i, values in enumerate(points(spec)):
        overrides: dict[str, dict[str, Any]] = {}
        for target, value in values.items():
            comp, _, var = target.partition(".")
            overrides.setdefault(comp, {})[var] = value
        for run in spec.runs:
            out.append(
                {
                    "run_id": f"r{i:0{width}d}-{run}",
                    "point": i,
                    "run": run,
                    "values": dict(values),
                    "overrides": copy.deepcopy(overrides),
                }
            )
    return out


# ---------------------------------------------------------------------- metrics
def flatten_metrics(metrics: dict[str, Any]) -> dict[str, Any]:
    """Flatten a :func:`~orchestrator.runner.run_metrics` entry into scalar columns.

    ``l2_per_joint`` → ``l2_per_joint_1..n``; ``l2_windows[w]`` → ``l2_<w>``
    and ``l2_<w>_joint_i``; ``max_abs_tau`` → ``max_abs_tau_i``;
    ``kp_range``/``kv_range`` → ``kp_range_min_i``/``kp_range_max_i``; other
    lists → ``<key>_i``; ``cartesian_l2_windows[w]`` → ``cartesian_l2_<w>``.
    """
    out: dict[str, Any] = {}
    for key, value in metrics.items():
        if key == "l2_windows":
            for w, d in value.items():
                out[f"l2_{w}"] = d["l2"]
                for i, x in enumerate(d["l2_per_joint"]):
                    out[f"l2_{w}_joint_{i + 1}"] = x
        elif key == "cartesian_l2_windows":
            for w, x in value.items():
                out[f"cartesian_l2_{w}"] = x
        elif key.endswith("_range") and isinstance(value, list):
            for i, (lo, hi) in enumerate(value):
                out[f"{key}_min_{i + 1}"] = lo
                out[f"{key}_max_{i + 1}"] = hi
        elif isinstance(value, list):
            for i, x in enumerate(value):
                out[f"{key}_{i + 1}"] = x
        else:
            out[key] = value
    return out


# ---------------------------------------------------------------------- worker side
#: Worker-local cache of loaded systems: (experiment key, run, stop time) -> System.
_WORKER_SYSTEMS: dict[tuple[str, str, float], Any] = {}


def _log_execution(run_id: str, path: str | None = None) -> None:
    path = path or os.environ.get(EXEC_LOG_ENV)
    if path:
        with open(path, "a") as fh:
            fh.write(f"{run_id} {os.getpid()}\n")
            fh.flush()
            os.fsync(fh.fileno())


def _evict(key: tuple[str, str, float]) -> None:
    system = _WORKER_SYSTEMS.pop(key, None)
    if system is not None:
        try:
            system.close()
        except Exception:  # noqa: BLE001, S110 - best effort after a fault
            pass


def run_task(task: dict[str, Any]) -> dict[str, Any]:
    """Execute one sweep run (on a Dask worker) and return its result row.

    The loaded system is cached per (experiment, run, stop time) in the
    worker process and reused through ``System.run`` (which resets the FMUs,
    and replaces an instance that failed); only after an unexpected exception
    is the system dropped and reloaded on the next run.  Every
    exception is caught: a failed run returns a row with ``status="failed"``
    and the error message.

    Parameters
    ----------
    task : dict
        ``run_id``, ``point``, ``run``, ``values``, ``overrides`` (from
        :func:`expand`) plus ``experiment`` (with resolved FMU paths),
        ``exp_key``, ``stop_time`` and ``traces`` (bool).

    Returns
    -------
    dict
        The result row; with ``traces`` a ``_trace`` entry holding the
        recorded arrays.
    """
    from orchestrator.master import System
    from orchestrator.runner import run_metrics, system_spec

    exp: Experiment = task["experiment"]
    run = task["run"]
    stop = float(task["stop_time"])
    key = (task["exp_key"], run, stop)
    _log_execution(task["run_id"], task.get("exec_log"))
    row: dict[str, Any] = {"run_id": task["run_id"], "point": task["point"], "run": run}
    row.update(task["values"])
    t0 = time.perf_counter()
    c0 = time.process_time()
    try:
        system = _WORKER_SYSTEMS.get(key)
        if system is None:
            system = System(system_spec(exp, run, Path(".")))
            _WORKER_SYSTEMS[key] = system
        result = system.run(stop, parameters=task["overrides"])
    except Exception as exc:  # noqa: BLE001 - a failed run is a row, never a lost task
        if not isinstance(exc, (SimulationError, ConfigurationError)):
            _evict(key)  # unexpected: reload the system for the next run
        # (System.initialize recovers from its own initialization failures.)
        row.update(
            {
                "status": "failed",
                "completed": False,
                "error": f"{type(exc).__name__}: {exc}",
                "wall_time_s": time.perf_counter() - t0,
                "cpu_time_s": time.process_time() - c0,
                "worker_pid": os.getpid(),
            }
        )
        return row
    metrics = flatten_metrics(run_metrics(exp, result))
    row["status"] = "ok" if result.completed else "failed"
    row.update(metrics)
    row["cpu_time_s"] = time.process_time() - c0  # worker CPU time, incl. loading
    row["worker_pid"] = os.getpid()
    if task.get("traces"):
        row["_trace"] = {
            "time": result.time,
            "values": result.values,
            "names": np.array(result.names),
            "units": np.array(result.units),
        }
    return row


# ---------------------------------------------------------------------- result files
def read_rows(path: Path) -> list[dict[str, Any]]:
    """Rows of ``rows.jsonl`` (last one per run id); a torn last line is dropped and cut off."""
    if not path.is_file():
        return []
    data = path.read_bytes()
    if data and not data.endswith(b"\n"):
        cut = data.rfind(b"\n") + 1
        with open(path, "r+b") as fh:
            fh.truncate(cut)
        data = data[:cut]
    rows: dict[str, dict[str, Any]] = {}
    for line in data.decode("utf-8").splitlines():
        if not line.strip():
            continue
        try:
            row = json.loads(line)
        except json.JSONDecodeError:
            continue
        rows[row["run_id"]] = row
    return list(rows.values())


def _append_row(path: Path, row: dict[str, Any]) -> None:
    with open(path, "a") as fh:
        fh.write(json.dumps(row, allow_nan=True) + "\n")
        fh.flush()
        os.fsync(fh.fileno())


def _columns(rows: Sequence[dict[str, Any]], targets: Sequence[str]) -> list[str]:
    first = ["run_id", "point", "run", *targets, "status", "error", "completed"]
    rest: list[str] = []
    seen = set(first)
    for r in rows:
        for k in r:
            if k not in seen:
                seen.add(k)
                rest.append(k)
    return first + rest


def write_tables(
    out_dir: Path, rows: Sequence[dict[str, Any]], targets: Sequence[str], *, csv: bool = False
) -> list[dict[str, Any]]:
    """Write ``results.parquet`` (and ``results.csv``) atomically; return the table.

    Rows are sorted by run id; every row has every column (missing → None).
    """
    import pyarrow as pa
    import pyarrow.parquet as pq

    cols = _columns(rows, targets)
    table = [{c: r.get(c) for c in cols} for r in sorted(rows, key=lambda r: r["run_id"])]
    arrays = {}
    for c in cols:
        vals = [r[c] for r in table]
        try:
            arrays[c] = pa.array(vals)
        except (pa.ArrowInvalid, pa.ArrowTypeError):
            arrays[c] = pa.array([None if v is None else str(v) for v in vals], pa.string())
    tmp = out_dir / "results.parquet.tmp"
    pq.write_table(pa.table(arrays), tmp)
    tmp.replace(out_dir / "results.parquet")
    if csv:
        import csv as _csv

        tmpc = out_dir / "results.csv.tmp"
        with open(tmpc, "w", newline="") as fh:
            w = _csv.DictWriter(fh, fieldnames=cols)
            w.writeheader()
            for r in table:
                w.writerow({k: ("" if v is None else v) for k, v in r.items()})
        tmpc.replace(out_dir / "results.csv")
    return table


def read_results(out_dir: Path) -> list[dict[str, Any]]:
    """The rows of ``DIR/results.parquet`` as a list of dicts."""
    import pyarrow.parquet as pq

    return pq.read_table(Path(out_dir) / "results.parquet").to_pylist()


def _prepare_dir(spec: SweepSpec, out_dir: Path, n_runs: int) -> None:
    out_dir.mkdir(parents=True, exist_ok=True)
    meta_path = out_dir / "sweep.json"
    if meta_path.is_file():
        try:
            meta = json.loads(meta_path.read_text())
        except json.JSONDecodeError as exc:
            raise ConfigurationError(f"{meta_path} is not valid JSON: {exc}") from None
        if meta.get("spec_hash") != spec.spec_hash:
            raise ConfigurationError(
                f"{out_dir} holds results of a different sweep (sweep.json spec_hash "
                f"{str(meta.get('spec_hash'))[:12]}, this spec {spec.spec_hash[:12]}); "
                "use another --out folder or delete that one to start over"
            )
        return
    if (out_dir / "rows.jsonl").exists():
        raise ConfigurationError(
            f"{out_dir} has rows.jsonl but no sweep.json; cannot tell which sweep made it"
        )
    meta = {
        "name": spec.name,
        "source": spec.source,
        "spec_hash": spec.spec_hash,
        "n_runs": n_runs,
        "spec": spec.to_dict(),
        "created": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
    }
    tmp = meta_path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(meta, indent=2, allow_nan=True))
    tmp.replace(meta_path)


# ---------------------------------------------------------------------- Dask
def connect(
    scheduler: str | None, n_workers: int | None, *, timeout: float = 5.0
) -> tuple[Any, Any]:
    """A Dask client on ``scheduler`` or on a new embedded ``LocalCluster``.

    Parameters
    ----------
    scheduler : str or None
        ``tcp://HOST:PORT`` of a running scheduler; None starts a
        ``LocalCluster(n_workers, threads_per_worker=1, processes=True)``.
    n_workers : int or None
        Local worker processes (default: the CPU count); ignored with
        ``scheduler``.
    timeout : float
        Seconds to wait for the scheduler to answer.

    Returns
    -------
    (Client, LocalCluster or None)

    Raises
    ------
    ConfigurationError
        The scheduler does not answer, has no workers, or a worker has more
        than one thread or shares its process with another worker.
    """
    from distributed import Client, LocalCluster

    cluster = None
    if scheduler is None:
        n = int(n_workers or os.cpu_count() or 1)
        if n < 1:
            raise ConfigurationError(f"--workers must be >= 1; got {n_workers}")
        cluster = LocalCluster(
            n_workers=n,
            threads_per_worker=1,
            processes=True,
            dashboard_address=None,
            silence_logs=40,
        )
        client = Client(cluster)
    else:
        try:
            client = Client(scheduler, timeout=timeout)
        except (OSError, TimeoutError) as exc:
            raise ConfigurationError(f"cannot reach Dask scheduler {scheduler}: {exc}") from None
        try:
            client.wait_for_workers(1, timeout=timeout)
        except (OSError, TimeoutError) as exc:
            client.close()
            raise ConfigurationError(f"Dask scheduler {scheduler} has no workers: {exc}") from None
    try:
        workers = client.scheduler_info(n_workers=-1)["workers"]
    except TypeError:  # older distributed
        workers = client.scheduler_info()["workers"]
    threaded = [a for a, w in workers.items() if w.get("nthreads", 1) != 1]
    pids = client.run(os.getpid)
    shared = len(set(pids.values())) != len(pids)
    if threaded or shared:
        close(client, cluster)
        why = (
            f"workers {', '.join(threaded)} have more than one thread"
            if threaded
            else "several workers share one process"
        )
        raise ConfigurationError(
            f"Dask scheduler {scheduler}: {why}; pythonfmu FMUs need one worker process per "
            "thread (start them with `dask worker --nthreads 1 --nworkers N ...`)"
        )
    return client, cluster


def close(client: Any, cluster: Any) -> None:
    """Close a client and its embedded cluster (best effort)."""
    for obj in (client, cluster):
        if obj is not None:
            try:
                obj.close()
            except Exception:  # noqa: BLE001, S110
                pass


# ---------------------------------------------------------------------- the sweep
def run_sweep(
    spec: SweepSpec,
    out_dir: Path,
    *,
    fmu_dir: Path,
    scheduler: str | None = None,
    n_workers: int | None = None,
    progress: bool = True,
    traces: bool = False,
    csv: bool = False,
    retry_failed: bool = False,
    flush_every: float = 10.0,
    client: Any = None,
    on_row: Callable[[dict[str, Any]], None] | None = None,
    exec_log: Path | None = None,
) -> list[dict[str, Any]]:
    """Run every run of ``spec`` on Dask and write the results table.

    Parameters
    ----------
    spec : SweepSpec
        From :func:`load_sweep`.
    out_dir : Path
        Output folder: ``sweep.json``, ``rows.jsonl``, ``results.parquet``
        (``results.csv`` with ``csv``), ``traces/<run_id>.npz`` with ``traces``.
    fmu_dir : Path
        FMU folder; FMUs named by build name are built there first (in this
        process, before any worker starts).
    scheduler : str, optional
        ``tcp://HOST:PORT`` of an existing Dask scheduler (checked before any
        run); default: an embedded ``LocalCluster``.
    n_workers : int, optional
        Worker processes of the embedded cluster (default: CPU count).
    progress : bool
        Show a tqdm bar with ETA on stderr.
    traces, csv : bool
        Also write per-run traces / ``results.csv``.
    retry_failed : bool
        On resume, run again the runs recorded as failed (default: skip
        every recorded run id).
    flush_every : float
        Seconds between rewrites of ``results.parquet`` while running.
    client : distributed.Client, optional
        Use this client (its workers must be single-threaded processes)
        instead of ``scheduler``/``n_workers``; it is not closed.
    on_row : callable, optional
        Called with each finished row (in this process).
    exec_log : Path, optional
        Every worker appends ``run_id pid`` to this file when it starts a run
        (default: the ``VARGAIN_SWEEP_EXEC_LOG`` environment variable, if set).

    Returns
    -------
    list of dict
        The whole table (every run of the sweep recorded so far), sorted by
        run id.

    Raises
    ------
    ConfigurationError
        Invalid targets or values, a different sweep in ``out_dir``, an
        unreachable scheduler — all before any run starts.
    KeyboardInterrupt
        After the rows finished so far are written.
    """
    out_dir = Path(out_dir)
    spec = validate_targets(spec, Path(fmu_dir))  # builds the FMUs here, once
    exp = resolved_experiment(spec, Path(fmu_dir))
    # Worker cache key: the experiment with its FMU files (a rebuilt FMU is a new system).
    assert exp.reference is not None and exp.plant is not None
    fmu_files = sorted(
        {exp.reference.fmu, exp.plant.fmu, *(exp.controller(r).fmu for r in spec.runs)}
    )
    stamp = [(f, os.stat(f).st_mtime_ns, os.stat(f).st_size) for f in fmu_files]
    exp_key = hashlib.sha256(
        json.dumps([experiment_to_dict(exp), stamp], sort_keys=True).encode()
    ).hexdigest()[:16]
    runs = expand(spec)
    own = client is None
    cluster = None
    # An external scheduler is checked before anything is written.
    if own and scheduler is not None:
        client, cluster = connect(scheduler, n_workers)
    try:
        _prepare_dir(spec, out_dir, len(runs))
        rows_path = out_dir / "rows.jsonl"
        done = {r["run_id"]: r for r in read_rows(rows_path)}
        if retry_failed:
            done = {k: r for k, r in done.items() if r.get("status") == "ok"}
        valid_ids = {r["run_id"] for r in runs}
        todo = [r for r in runs if r["run_id"] not in done]
        rows = [r for k, r in done.items() if k in valid_ids]
        if todo:
            if own and client is None:
                client, cluster = connect(None, n_workers)
            if traces:
                (out_dir / "traces").mkdir(exist_ok=True)
            _execute(
                client,
                todo,
                exp,
                exp_key,
                spec,
                out_dir,
                rows,
                progress=progress,
                traces=traces,
                csv=csv,
                flush_every=flush_every,
                on_row=on_row,
                exec_log=exec_log,
            )
        return write_tables(out_dir, rows, spec.targets, csv=csv)
    finally:
        if own:
            close(client, cluster)


def _execute(
    client: Any,
    todo: list[dict[str, Any]],
    exp: Experiment,
    exp_key: str,
    spec: SweepSpec,
    out_dir: Path,
    rows: list[dict[str, Any]],
    *,
    progress: bool,
    traces: bool,
    csv: bool,
    flush_every: float,
    on_row: Callable[[dict[str, Any]], None] | None,
    exec_log: Path | None = None,
) -> None:
    from distributed import as_completed

    rows_path = out_dir / "rows.jsonl"
    [exp_future] = client.scatter([exp], broadcast=True, hash=False)
    futures = {}
    for r in todo:
        task = {
            "run_id": r["run_id"],
            "point": r["point"],
            "run": r["run"],
            "values": r["values"],
            "overrides": r["overrides"],
            "exp_key": exp_key,
            "stop_time": spec.stop_time,
            "traces": traces,
            "exec_log": str(exec_log) if exec_log else None,
        }
        fut = client.submit(
            _run_scattered,
            task,
            exp_future,
            key=f"vargain-sweep-{spec.spec_hash[:10]}-{r['run_id']}-{time.time_ns()}",
            pure=False,
        )
        futures[fut] = r
    bar = None
    if progress:
        from orchestrator.progress import Progress

        bar = Progress(f"sweep {spec.name}", len(todo), "run", line_per_update=True)
        if rows:
            bar.set_postfix(skipped=len(rows))
    last_flush = time.monotonic()
    n_failed = 0
    n_skipped = len(rows)
    try:
        for fut in as_completed(list(futures)):
            r = futures.pop(fut)
            try:
                row = fut.result()
            except Exception as exc:  # noqa: BLE001 - e.g. KilledWorker after retries
                row = {
                    "run_id": r["run_id"],
                    "point": r["point"],
                    "run": r["run"],
                    **r["values"],
                    "status": "failed",
                    "completed": False,
                    "error": f"{type(exc).__name__}: {exc}",
                }
            trace = row.pop("_trace", None)
            if trace is not None:
                np.savez_compressed(out_dir / "traces" / f"{row['run_id']}.npz", **trace)
            _append_row(rows_path, row)
            rows.append(row)
            if row.get("status") != "ok":
                n_failed += 1
            if on_row is not None:
                on_row(row)
            if bar is not None:
                bar.set_postfix(skipped=n_skipped, failed=n_failed)
                bar.update(1)
            if time.monotonic() - last_flush > flush_every:
                write_tables(out_dir, rows, spec.targets, csv=csv)
                last_flush = time.monotonic()
    finally:
        if bar is not None:
            bar.close()
        for fut in futures:
            fut.cancel()
        # rows.jsonl is the durable record: an interrupt that lands after a row
        # was fsynced there but before it reached ``rows`` must not lose it
        todo_ids = {r["run_id"] for r in todo}
        have = {r["run_id"] for r in rows}
        rows.extend(
            r for r in read_rows(rows_path) if r["run_id"] in todo_ids and r["run_id"] not in have
        )
        if rows:
            write_tables(out_dir, rows, spec.targets, csv=csv)


def _run_scattered(task: dict[str, Any], exp: Experiment) -> dict[str, Any]:
    return run_task({**task, "experiment": exp})


# ---------------------------------------------------------------------- report
def summarize(spec: SweepSpec, table: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """Per-run L2 statistics and pairwise wins of the first run over the others.

    Returns
    -------
    dict
        ``runs``: per controller run ``n``, ``ok``, ``median``, ``max``,
        ``min`` (L2, rad); ``pairs``: per other run ``compared`` (points where
        both completed), ``wins`` (first run's L2 strictly smaller), ``losses``.
    """
    stats: dict[str, Any] = {}
    by_point: dict[int, dict[str, float]] = {}
    for run in spec.runs:
        rs = [r for r in table if r["run"] == run]
        l2 = [
            float(r["l2"])
            for r in rs
            if r.get("status") == "ok" and r.get("l2") is not None and math.isfinite(r["l2"])
        ]
        stats[run] = {
            "n": len(rs),
            "ok": len(l2),
            "median": float(np.median(l2)) if l2 else math.nan,
            "max": float(np.max(l2)) if l2 else math.nan,
            "min": float(np.min(l2)) if l2 else math.nan,
        }
        for r in rs:
            if r.get("status") == "ok" and r.get("l2") is not None:
                by_point.setdefault(int(r["point"]), {})[run] = float(r["l2"])
    pairs: dict[str, Any] = {}
    a = spec.runs[0]
    for b in spec.runs[1:]:
        both = [(p[a], p[b]) for p in by_point.values() if a in p and b in p]
        wins = sum(1 for x, y in both if x < y)
        ratios = [x / y for x, y in both if y > 0]
        pairs[b] = {
            "compared": len(both),
            "wins": wins,
            "losses": len(both) - wins,
            "max_ratio": float(max(ratios)) if ratios else math.nan,
            "median_ratio": float(np.median(ratios)) if ratios else math.nan,
        }
    return {"runs": stats, "pairs": pairs, "n_points": len(points(spec))}


def write_report(spec: SweepSpec, table: Sequence[dict[str, Any]], out_dir: Path) -> dict[str, Any]:
    """Write ``DIR/l2_distribution.png`` and ``DIR/report.md``; return :func:`summarize`."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out_dir = Path(out_dir)
    summary = summarize(spec, table)
    labels = {c.name: c.label or c.name for c in spec.experiment.controllers}
    ok = [r for r in table if r.get("status") == "ok" and r.get("l2") is not None]
    first = spec.parameters[0]
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2))
    data = [[float(r["l2"]) for r in ok if r["run"] == run] for run in spec.runs]
    ax = axes[0]
    if any(data):
        ax.boxplot([d if d else [math.nan] for d in data], showmeans=True)
        ax.set_xticks(range(1, len(spec.runs) + 1), [labels.get(r, r) for r in spec.runs])
    ax.set_ylabel("L2 norm of the tracking error [rad]")
    ax.set_title(f"{spec.name}: L2 over {summary['n_points']} parameter points")
    ax.grid(True, alpha=0.3)
    ax = axes[1]
    numeric = first.kind != "values" or all(
        isinstance(v, (int, float)) and not isinstance(v, bool) for v in first.values or ()
    )
    if numeric:
        for run in spec.runs:
            groups: dict[float, list[float]] = {}
            for r in ok:
                if r["run"] == run and r.get(first.target) is not None:
                    groups.setdefault(float(r[first.target]), []).append(float(r["l2"]))
            xs = sorted(groups)
            if not xs:
                continue
            med = [float(np.median(groups[x])) for x in xs]
            lo = [min(groups[x]) for x in xs]
            hi = [max(groups[x]) for x in xs]
            (line,) = ax.plot(xs, med, "o-", label=f"{labels.get(run, run)} (median)")
            ax.fill_between(xs, lo, hi, color=line.get_color(), alpha=0.2)
        ax.set_xlabel(first.target)
        ax.set_ylabel("L2 [rad] (median, min–max band)")
        ax.set_title(f"L2 vs {first.target}")
        ax.legend(fontsize=8)
        ax.grid(True, alpha=0.3)
    fig.tight_layout()
    fig.savefig(out_dir / "l2_distribution.png", dpi=120)
    plt.close(fig)

    lines = [f"# Sweep {spec.name}", ""]
    if spec.description:
        lines += [spec.description, ""]
    lines += [
        f"Experiment `{spec.experiment.name}` ({spec.experiment.robot}), runs "
        f"{', '.join(spec.runs)}, stop time {spec.stop_time:g} s, mode `{spec.mode}`, "
        f"{summary['n_points']} parameter points, {len(table)} runs recorded.",
        "",
        "Varied parameters:",
        "",
    ]
    for p in spec.parameters:
        vals = p.grid_values() if p.kind != "distribution" else None
        what = (
            ", ".join(f"{v:g}" if isinstance(v, float) else str(v) for v in vals)
            if vals is not None
            else f"{p.distribution}"
            + (
                f"({p.low:g}, {p.high:g})"
                if p.distribution == "uniform"
                else f"({p.mean:g}, {p.std:g})"
            )
        )
        lines.append(f"- `{p.target}`: {what}")
    lines += [
        "",
        "| run | runs ok | median L2 [rad] | min L2 [rad] | max L2 [rad] |",
        "|---|---|---|---|---|",
    ]
    for run, s in summary["runs"].items():
        lines.append(
            f"| {labels.get(run, run)} | {s['ok']}/{s['n']} | {s['median']:.5g} | "
            f"{s['min']:.5g} | {s['max']:.5g} |"
        )
    lines.append("")
    a = spec.runs[0]
    for b, pr in summary["pairs"].items():
        lines.append(
            f"**{labels.get(a, a)}** has the smaller L2 than **{labels.get(b, b)}** at "
            f"{pr['wins']} of {pr['compared']} points where both completed "
            f"(L2 ratio {a}/{b}: median {100 * pr['median_ratio']:.1f} %, worst "
            f"{100 * pr['max_ratio']:.1f} %)."
        )
        lines.append("")
    failed = [r for r in table if r.get("status") != "ok"]
    if failed:
        lines += [f"{len(failed)} run(s) failed:", ""]
        lines += [f"- `{r['run_id']}`: {r.get('error')}" for r in failed[:20]]
        lines.append("")
    if spec.claim:
        lines += ["## Claim", "", f"> {spec.claim}", ""]
        verdicts = []
        for b, pr in summary["pairs"].items():
            complete = pr["compared"] == summary["n_points"]
            holds = complete and pr["wins"] == pr["compared"] and pr["compared"] > 0
            verdicts.append(holds)
            if holds:
                lines.append(
                    f"**Holds**: {a} beats {b} at every one of the {pr['compared']} points."
                )
            elif not complete:
                lines.append(
                    f"**Not established**: only {pr['compared']} of {summary['n_points']} points "
                    f"have both runs completed; {a} wins {pr['wins']} of them."
                )
            else:
                lines.append(
                    f"**Does not hold** everywhere: {a} beats {b} at {pr['wins']} of "
                    f"{pr['compared']} points."
                )
        summary["claim_holds"] = bool(verdicts) and all(verdicts)
        lines.append("")
    lines += ["![L2 distribution](l2_distribution.png)", ""]
    (out_dir / "report.md").write_text("\n".join(lines))
    return summary


# ---------------------------------------------------------------------- CLI
def sweep_cli(args: Any) -> int:
    """``vargain sweep SPEC [--out DIR] [--fmus DIR] [--scheduler URL] [--workers N] ...``."""
    spec = load_sweep(args.spec)
    out = Path(args.out) if args.out else Path("results") / "sweeps" / spec.name
    table = run_sweep(
        spec,
        out,
        fmu_dir=Path(args.fmus),
        scheduler=args.scheduler,
        n_workers=args.workers,
        progress=not args.quiet,
        traces=args.traces,
        csv=args.csv,
    )
    summary = write_report(spec, table, out)
    print(f"results written to {out}/ ({len(table)} runs)")
    for run, s in summary["runs"].items():
        print(
            f"  {run:10s} ok {s['ok']}/{s['n']}  median L2 {s['median']:.5g} rad  "
            f"max {s['max']:.5g} rad"
        )
    for b, pr in summary["pairs"].items():
        print(f"  {spec.runs[0]} beats {b} at {pr['wins']}/{pr['compared']} points")
    failed = [r for r in table if r.get("status") != "ok"]
    if failed:
        print(f"vargain: {len(failed)} run(s) failed (see {out}/results.parquet)", file=sys.stderr)
        return 1
    return 0
