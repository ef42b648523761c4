"""Sweep specs: parsing, validation against the FMUs, expansion into runs.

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

Execution is :mod:`orchestrator.batch.execution`, result files and the
report :mod:`orchestrator.batch.results`.
"""

from __future__ import annotations

import copy
import dataclasses
import hashlib
import itertools
import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from orchestrator.studies.experiments import Experiment, experiment_to_dict, load_experiment
from orchestrator.tomlcheck import check_keys, number, parameter_tables, read_toml
from orchestrator.tomlcheck import where as _where
from vargain.errors import ConfigurationError

#: Shipped sweep specs (package data of ``orchestrator``).
SWEEP_DIR = Path(__file__).resolve().parents[1] / "sweeps"
MODES = ("grid", "list", "random")
DISTRIBUTIONS = ("uniform", "normal")
COMPONENTS = ("reference", "plant", "controller")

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


def parameter_table(
    data: Any, source: str, i: int, allowed: set[str], example: str
) -> tuple[str, str]:
    """Check the ``[[parameters]]`` table number ``i`` of a batch spec and its ``target``.

    Returns the target (``component.variable``, ``component`` one of
    :data:`COMPONENTS`) and the ``where`` prefix for the table's other keys;
    ``example`` is the target shown in the error message.
    """
    where = _where(source, f"parameters[{i}]")
    if not isinstance(data, dict):
        raise ConfigurationError(f"{where} must be a table; got {data!r}")
    check_keys(data, allowed, where)
    target = data.get("target")
    if not isinstance(target, str) or "." not in target:
        raise ConfigurationError(
            f"{where}.target must read 'component.variable' (e.g. '{example}'); got {target!r}"
        )
    comp, _, var = target.partition(".")
    if comp not in COMPONENTS or not var:
        raise ConfigurationError(
            f"{where}.target {target!r}: component must be one of {', '.join(COMPONENTS)}"
        )
    return target, f"{where} ({target})"


def _parameter(data: Any, source: str, i: int) -> ParameterSpec:
    target, where = parameter_table(data, source, i, _PARAM_KEYS, "plant.payload")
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
        check_keys(rng, _RANGE_KEYS, f"{where}.range")
        for k in sorted(_RANGE_KEYS):
            if k not in rng:
                raise ConfigurationError(f"{where}.range: missing key {k!r}")
        start = number(rng["start"], f"{where}.range.start")
        stop = number(rng["stop"], f"{where}.range.stop")
        num = int(number(rng["num"], f"{where}.range.num", integer=True))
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
    a = number(data[need[0]], f"{where}.{need[0]}")
    b = number(data[need[1]], f"{where}.{need[1]}")
    if dist == "uniform":
        if a >= b:
            raise ConfigurationError(f"{where}: low must be < high; got low={a}, high={b}")
        return ParameterSpec(target, "distribution", distribution=dist, low=a, high=b)
    if b <= 0:
        raise ConfigurationError(f"{where}: std must be > 0; got std={b}")
    return ParameterSpec(target, "distribution", distribution=dist, mean=a, std=b)


def named_experiment(data: dict[str, Any], source: str, *, verb: str) -> tuple[str, Experiment]:
    """The ``name`` and the loaded ``experiment`` of a batch spec (sweep or tuning).

    ``experiment`` names a shipped experiment or a TOML path (relative paths
    are tried next to the spec file first); an experiment that only includes
    others cannot be batch-run (``verb`` says what the spec would do with it).
    """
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
            f"({', '.join(exp.include)}); {verb} one of those"
        )
    return name, exp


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
    check_keys(data, _TOP_KEYS, _where(source, "top level"))
    name, exp = named_experiment(data, source, verb="sweep")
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
        stop_time = number(data["stop_time"], _where(source, "stop_time"))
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
        samples = int(number(data["samples"], _where(source, "samples"), integer=True))
        if samples < 1:
            raise ConfigurationError(f"{_where(source, 'samples')} must be >= 1; got {samples}")
        seed = int(number(data.get("seed", 0), _where(source, "seed"), integer=True))
    else:
        for k in ("samples", "seed"):
            if k in data:
                raise ConfigurationError(
                    f"{_where(source, k)} only applies to mode = 'random' (mode is {mode!r})"
                )
    params = parameter_tables(data, source, _parameter)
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
    data = read_toml(p)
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
    from orchestrator.studies.runs import resolve_fmu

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
        form :meth:`System.run <orchestrator.engine.master.System.run>` takes).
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
