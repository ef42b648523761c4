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
from pathlib import Path
from typing import Annotated, Any, Literal

import numpy as np
from pydantic import AfterValidator, BeforeValidator, Field, Strict, ValidationInfo, model_validator
from pydantic.dataclasses import dataclass

from orchestrator.studies.experiments import Experiment, experiment_to_dict, load_experiment
from orchestrator.studies.parameters import complete
from orchestrator.tomlcheck import (
    RECORD,
    Integer,
    Number,
    Text,
    context_source,
    fail,
    load_record,
    read_toml,
)
from vargain.errors import ConfigurationError

#: Shipped sweep specs (package data of ``orchestrator``).
SWEEP_DIR = Path(__file__).resolve().parents[1] / "sweeps"
Mode = Literal["grid", "list", "random"]
Distribution = Literal["uniform", "normal"]
MODES: tuple[str, ...] = Mode.__args__  # type: ignore[attr-defined]
DISTRIBUTIONS: tuple[str, ...] = Distribution.__args__  # type: ignore[attr-defined]
COMPONENTS = ("reference", "plant", "controller")


# ---------------------------------------------------------------------- field types
def _target(v: str) -> str:
    comp, dot, var = v.partition(".")
    if not dot:
        raise fail(f"must read 'component.variable' (e.g. 'plant.payload'); got {v!r}")
    if comp not in COMPONENTS or not var:
        raise fail(f"{v!r}: component must be one of {', '.join(COMPONENTS)}")
    return v


def _spec_name(v: str) -> str:
    if not v or "/" in v:
        raise fail(f"must be a non-empty string without '/'; got {v!r}")
    return v


def _scalar(v: Any) -> Any:
    if not isinstance(v, (bool, int, float, str)) or (
        isinstance(v, float) and not math.isfinite(v)
    ):
        raise fail(f"must be a finite number, boolean or string; got {v!r}")
    return v


def _experiment_ref(v: Any, info: ValidationInfo) -> Any:
    """A shipped experiment name or a TOML path (relative: next to the spec file first)."""
    if isinstance(v, Experiment):
        return v
    if not isinstance(v, str) or not v:
        raise fail(f"must name a shipped experiment or a TOML path; got {v!r}")
    path = Path(v)
    source = context_source(info)
    if path.suffix and not path.is_absolute() and source:
        candidate = Path(source).parent / path
        if candidate.is_file():
            path = candidate
    return load_experiment(path if path.suffix else v)


#: ``component.variable`` of an FMU parameter, ``component`` one of :data:`COMPONENTS`.
Target = Annotated[str, Strict(), AfterValidator(_target)]
#: A spec name (the default output folder): non-empty, no ``/``.
SpecName = Annotated[str, Strict(), AfterValidator(_spec_name)]
#: A shipped experiment name or a TOML path, loaded.
ExperimentRef = Annotated[Experiment, BeforeValidator(_experiment_ref)]


def check_batch(
    experiment: Experiment, parameters: tuple[Any, ...], stop_time: float | None, verb: str
) -> None:
    """The rules that sweeps and tuning specs share (raise :func:`fail`).

    The experiment must run controllers itself (not only include others), at
    least one ``[[parameters]]`` is given and no target repeats, and a
    ``stop_time`` override is at least one step.
    """
    if experiment.include:
        raise fail(
            f"{experiment.name} only includes other experiments "
            f"({', '.join(experiment.include)}); {verb} one of those",
            at=("experiment",),
            sep=": ",
        )
    if not parameters:
        raise fail("need at least one [[parameters]]", at=("parameters",), sep=": ")
    seen: set[str] = set()
    for p in parameters:
        if p.target in seen:
            raise fail(f"target {p.target!r} is given twice", at=("parameters",), sep=": ")
        seen.add(p.target)
    if stop_time is not None and stop_time < experiment.step_size:
        raise fail(
            f"must be >= the step size {experiment.step_size} s; got stop_time={stop_time}",
            at=("stop_time",),
        )


# ---------------------------------------------------------------------- spec
@dataclass(frozen=True, config=RECORD)
class Range:
    """``range = {start, stop, num}``: ``numpy.linspace(start, stop, num)``."""

    start: Number
    stop: Number
    num: Integer

    @model_validator(mode="after")
    def _rules(self) -> Range:
        if self.num < 1:
            raise fail(f"must be >= 1; got num={self.num}", at=("num",))
        if self.num > 1 and self.start == self.stop:
            raise fail(f"is empty: start == stop == {self.start} with num={self.num}")
        return self


@dataclass(frozen=True, config=RECORD)
class ParameterSpec:
    """One varied parameter of a sweep (one ``[[parameters]]`` table).

    Attributes
    ----------
    target : str
        ``component.variable``, e.g. ``"plant.payload"``.
    values : tuple or None
        The explicit values.
    range : Range or None
        ``{start, stop, num}`` (``numpy.linspace``).
    distribution : {"uniform", "normal"} or None
        Random distribution (mode ``random`` only).
    low, high, mean, std : float or None
        Distribution parameters (``low``/``high`` uniform, ``mean``/``std`` normal).
    """

    target: Target
    values: (
        Annotated[tuple[Annotated[Any, AfterValidator(_scalar)], ...], Field(min_length=1)] | None
    ) = None
    range: Range | None = None
    distribution: Distribution | None = None
    low: Number | None = None
    high: Number | None = None
    mean: Number | None = None
    std: Number | None = None

    @model_validator(mode="before")
    @classmethod
    def _one_kind(cls, data: Any) -> Any:
        if isinstance(data, dict):
            given = [k for k in ("values", "range", "distribution") if data.get(k) is not None]
            if len(given) != 1:
                raise fail(
                    "give exactly one of 'values', 'range' or 'distribution'; got "
                    f"{', '.join(given) or 'none'}",
                    sep=": ",
                )
        return data

    @model_validator(mode="after")
    def _rules(self) -> ParameterSpec:
        dist_keys = sorted(
            k for k in ("low", "high", "mean", "std") if getattr(self, k) is not None
        )
        if self.distribution is None:
            if dist_keys:
                raise fail(f"key(s) {', '.join(dist_keys)} only go with 'distribution'", sep=": ")
            return self
        dist = self.distribution
        need = ("low", "high") if dist == "uniform" else ("mean", "std")
        wrong = sorted(set(dist_keys) - set(need))
        if wrong:
            raise fail(
                f"a {dist} distribution takes {' and '.join(need)}; got {', '.join(wrong)}",
                sep=": ",
            )
        for k in need:
            if getattr(self, k) is None:
                raise fail(f"a {dist} distribution needs key {k!r}", sep=": ")
        if dist == "uniform" and not self.low < self.high:  # type: ignore[operator]
            raise fail(f"low must be < high; got low={self.low}, high={self.high}", sep=": ")
        if dist == "normal" and not self.std > 0:  # type: ignore[operator]
            raise fail(f"std must be > 0; got std={self.std}", sep=": ")
        return self

    @property
    def kind(self) -> str:
        """How the values are given: ``"values"``, ``"range"`` or ``"distribution"``."""
        if self.values is not None:
            return "values"
        return "range" if self.range is not None else "distribution"

    @property
    def start(self) -> float | None:
        """Range start point."""
        return None if self.range is None else self.range.start

    @property
    def stop(self) -> float | None:
        """Range end point."""
        return None if self.range is None else self.range.stop

    @property
    def num(self) -> int | None:
        """Number of range points."""
        return None if self.range is None else self.range.num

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
        if self.values is not None:
            return list(self.values)
        if self.range is not None:
            r = self.range
            return [float(x) for x in np.linspace(r.start, r.stop, r.num)]
        raise ConfigurationError(f"parameter {self.target}: a distribution needs mode = 'random'")

    def sample(self, rng: np.random.Generator, n: int) -> list[Any]:
        """``n`` random values (mode ``random``)."""
        if self.values is not None:
            idx = rng.integers(0, len(self.values), size=n)
            return [self.values[int(i)] for i in idx]
        if self.range is not None:
            return [float(x) for x in rng.uniform(self.range.start, self.range.stop, size=n)]
        if self.distribution == "uniform":
            return [float(x) for x in rng.uniform(self.low, self.high, size=n)]
        return [float(x) for x in rng.normal(self.mean, self.std, size=n)]

    def to_dict(self) -> dict[str, Any]:
        """The TOML table of this parameter (only the keys that are set)."""
        out: dict[str, Any] = {"target": self.target}
        if self.values is not None:
            out["values"] = list(self.values)
        elif self.range is not None:
            out["range"] = dataclasses.asdict(self.range)
        else:
            out["distribution"] = self.distribution
            if self.distribution == "uniform":
                out["low"], out["high"] = self.low, self.high
            else:
                out["mean"], out["std"] = self.mean, self.std
        return out


@dataclass(frozen=True, config=RECORD)
class SweepSpec:
    """A validated sweep file.

    Attributes
    ----------
    name : str
        Sweep name (default output folder ``results/sweeps/NAME``).
    experiment : Experiment
        The loaded experiment (by shipped name or path).
    runs : tuple of str
        Selected controller runs of the experiment (default: every run).
    parameters : tuple of ParameterSpec
        The varied parameters, in file order.
    mode : {"grid", "list", "random"}
    stop_time : float
        Stop time of every run, s (the sweep's override or the experiment's).
    samples, seed : int or None
        Random mode: number of points and seed (default 0).
    description, claim : str
        Free text; ``claim`` is quoted in ``report.md``.
    source : str
        File the spec was read from.
    """

    name: SpecName
    experiment: ExperimentRef
    runs: tuple[Text, ...] | None = None
    parameters: tuple[ParameterSpec, ...] = ()
    mode: Mode = "grid"
    stop_time: Number | None = None
    samples: Integer | None = None
    seed: Integer | None = None
    description: Text = ""
    claim: Text = ""
    source: str = ""

    @model_validator(mode="after")
    def _rules(self, info: ValidationInfo) -> SweepSpec:
        exp = self.experiment
        check_batch(exp, self.parameters, self.stop_time, "sweep")
        if context_source(info):
            object.__setattr__(self, "source", context_source(info))
        if self.runs is None:
            object.__setattr__(self, "runs", tuple(exp.run_names()))
        if self.stop_time is None:
            object.__setattr__(self, "stop_time", exp.stop_time)
        runs = list(self.runs or ())
        if not runs:
            raise fail("must be a non-empty list of controller run names", at=("runs",))
        for r in runs:
            if r not in exp.run_names():
                raise fail(
                    f"experiment {exp.name} has no controller run {r!r}; "
                    f"runs: {', '.join(exp.run_names())}",
                    at=("runs",),
                    sep=": ",
                )
        if len(set(runs)) != len(runs):
            raise fail(f"lists a run twice: {runs}", at=("runs",))
        if self.mode == "random":
            if self.samples is None:
                raise fail("mode 'random' needs samples = N", at=("samples",), sep=": ")
            if self.samples < 1:
                raise fail(f"must be >= 1; got {self.samples}", at=("samples",))
            if self.seed is None:
                object.__setattr__(self, "seed", 0)
        else:
            for k in ("samples", "seed"):
                if getattr(self, k) is not None:
                    raise fail(f"only applies to mode = 'random' (mode is {self.mode!r})", at=(k,))
            for p in self.parameters:
                if p.distribution is not None:
                    raise fail(
                        f"({p.target}): distribution {p.distribution!r} needs mode = 'random' "
                        f"(mode is {self.mode!r})",
                        at=("parameters",),
                    )
        if self.mode == "list":
            lengths = {p.target: len(p.grid_values()) for p in self.parameters}
            if len(set(lengths.values())) > 1:
                raise fail(
                    "mode 'list' zips the value lists, which must have equal lengths; got "
                    + ", ".join(f"{t}: {n}" for t, n in lengths.items()),
                    at=("parameters",),
                    sep=": ",
                )
        return self

    def to_dict(self) -> dict[str, Any]:
        """Canonical JSON-able form (what the spec hash is computed from)."""
        return {
            "name": self.name,
            "experiment": experiment_to_dict(self.experiment),
            "runs": list(self.runs or ()),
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
    return load_record(SweepSpec, data, source, what="sweep")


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


def resolved_experiment(spec: SweepSpec, fmu_dir: Path, fmu_kind: str = "pythonfmu") -> Experiment:
    """The experiment with every FMU given by its built file path.

    Builds the FMUs named by build name into ``fmu_dir`` (once, in the
    calling process), so that workers never build or check sources;
    ``fmu_kind="standalone"`` takes the standalone FMUs where they exist
    (:func:`orchestrator.studies.runs.resolve_fmu`).
    """
    from orchestrator.studies.runs import resolve_fmu

    exp = spec.experiment
    assert exp.reference is not None and exp.plant is not None
    cache: dict[str, str] = {}

    def res(name: str) -> str:
        if name not in cache:
            cache[name] = str(Path(resolve_fmu(name, fmu_dir, fmu_kind)).resolve())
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


def validate_targets(spec: SweepSpec, fmu_dir: Path, fmu_kind: str = "pythonfmu") -> SweepSpec:
    """Check every target against the model descriptions of the FMUs.

    A ``controller.*`` target must be a parameter of every selected run's
    controller FMU.  Values are converted to the variable's type (Real →
    float, Integer → int, Boolean → bool); a value that does not fit is an
    error.  :func:`typed_targets` of :func:`resolved_experiment`.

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
    return typed_targets(spec, resolved_experiment(spec, fmu_dir, fmu_kind))


def typed_targets(spec: SweepSpec, exp: Experiment) -> SweepSpec:
    """:func:`validate_targets` against the FMUs of ``exp`` (from :func:`resolved_experiment`)."""
    from fmpy import read_model_description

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
        for run in spec.runs or ():
            over = copy.deepcopy(overrides)
            if "controller" in over:  # a varied k_pu carries its derived scale_kp along
                ctrl = spec.experiment.controller(run)
                given = {**ctrl.parameters, **over["controller"]}
                base = complete(ctrl.fmu, dict(ctrl.parameters))
                over["controller"].update(
                    {
                        k: v
                        for k, v in complete(ctrl.fmu, given).items()
                        if k not in given and v != base.get(k)
                    }
                )
            out.append(
                {
                    "run_id": f"r{i:0{width}d}-{run}",
                    "point": i,
                    "run": run,
                    "values": dict(values),
                    "overrides": over,
                }
            )
    return out
