"""Tuning specs (``vargain tune SPEC``): validated, before any trial runs.

A tuning spec names one controller run of an experiment, the search space, the
objective and the constraints::

    name = "pd-rotradi3"
    experiment = "regulation"       # shipped name or TOML path (relative to this file)
    run = "pd"                      # one controller run of the experiment
    stop_time = 10.0                # optional override of the experiment's
    seed = 0                        # sampler seed
    sampler = "tpe"                 # "tpe" (default) | "random" | "cmaes" | "nsga2"
    trials = 60                     # default for --trials

    [objective]
    metric = "l2"                   # any scalar metric of summary.json
    direction = "minimize"

    [[parameters]]
    target = "controller.Kp[1]"     # component.variable (FMU parameter)
    low = 5.0
    high = 60.0
    log = false                     # optional
    integer = false                 # optional (required for Integer variables)
    step = 1                        # optional, for a discretised range

    [[constraints]]
    expr = "max_abs_tau[*] <= tau_max[*]"

Metrics are named as in ``summary.json`` (``l2``, ``l2_per_joint[2]``,
``l2_windows.steady``, ``l2_windows.steady.l2_per_joint[1]``,
``max_abs_tau[3]``, ``kp_range[1].max``, ``kp_final[2]``, ``saturated``,
``saturated_fraction``, ``cartesian_l2``, ...); joints are 1-based, ``[*]``
expands over every joint.  A constraint side may also be a number, a list of
numbers, a robot constant (``tau_max``) or a parameter target.
"""

from __future__ import annotations

import hashlib
import json
import re
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from orchestrator.batch.spec import COMPONENTS, named_experiment, parameter_table
from orchestrator.studies.experiments import Experiment, experiment_to_dict
from orchestrator.tomlcheck import check_keys, number, parameter_tables, where
from vargain.errors import ConfigurationError

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

TUNE_DIR = Path(__file__).resolve().parent.parent / "tunes"
SAMPLERS = ("tpe", "random", "cmaes", "nsga2")
#: Samplers that take Optuna's ``constraints_func``.
CONSTRAINED_SAMPLERS = ("tpe", "nsga2")
DIRECTIONS = ("minimize", "maximize")
OPS = ("<=", ">=", "<", ">", "==")

_TOP_KEYS = {
    "name",
    "description",
    "experiment",
    "run",
    "stop_time",
    "seed",
    "sampler",
    "trials",
    "n_startup_trials",
    "objective",
    "parameters",
    "constraints",
    "start",
}
_PARAM_KEYS = {"target", "low", "high", "log", "integer", "step"}
_OBJ_KEYS = {"metric", "direction"}
_CONSTRAINT_KEYS = {"expr", "text"}


# ---------------------------------------------------------------------- records
@dataclass(frozen=True)
class SearchParameter:
    """One searched FMU parameter: ``low <= x <= high`` (log scale, integer, step)."""

    target: str
    low: float
    high: float
    log: bool = False
    integer: bool = False
    step: float | None = None

    @property
    def component(self) -> str:
        """``reference``, ``plant`` or ``controller``."""
        return self.target.partition(".")[0]

    @property
    def variable(self) -> str:
        """FMU variable name, e.g. ``Kp[1]``."""
        return self.target.partition(".")[2]

    def to_dict(self) -> dict[str, Any]:
        """The TOML table of this parameter."""
        out: dict[str, Any] = {"target": self.target, "low": self.low, "high": self.high}
        if self.log:
            out["log"] = True
        if self.integer:
            out["integer"] = True
        if self.step is not None:
            out["step"] = self.step
        return out


@dataclass(frozen=True)
class Operand:
    """One side of a constraint.

    ``kind`` is ``"metric"`` (``name`` a summary.json path), ``"param"`` (a
    parameter target), ``"const"`` (a robot constant such as ``tau_max``) or
    ``"number"`` (``values``).  ``index`` is a 1-based joint, ``"*"`` (every
    joint) or None (scalar).
    """

    kind: str
    name: str = ""
    index: int | str | None = None
    values: tuple[float, ...] = ()
    suffix: str = ""  # e.g. ".max" of kp_range[1].max

    def text(self) -> str:
        """Printable form."""
        if self.kind == "number":
            return ", ".join(f"{v:g}" for v in self.values)
        idx = "" if self.index is None else f"[{self.index}]"
        if self.kind == "metric" and "." in self.name and self.index is not None:
            head, _, tail = self.name.rpartition(".")
            return f"{head}.{tail}{idx}{self.suffix}"
        return f"{self.name}{idx}{self.suffix}"


@dataclass(frozen=True)
class Constraint:
    """``lhs OP rhs``, elementwise over the joints when a side has ``[*]``."""

    expr: str
    lhs: Operand
    op: str
    rhs: Operand
    text: str = ""


@dataclass(frozen=True)
class TuneSpec:
    """A validated tuning spec."""

    name: str
    experiment: Experiment
    run: str
    parameters: tuple[SearchParameter, ...]
    objective: str
    direction: str = "minimize"
    constraints: tuple[Constraint, ...] = ()
    stop_time: float = 20.0
    seed: int = 0
    sampler: str = "tpe"
    trials: int = 50
    n_startup_trials: int | None = None
    start: tuple[dict[str, Any], ...] = ()
    description: str = ""
    source: str = ""

    def to_dict(self) -> dict[str, Any]:
        """Canonical JSON-able form (what the spec hash covers; not ``trials`` or text)."""
        out = {
            "name": self.name,
            "experiment": experiment_to_dict(self.experiment),
            "run": self.run,
            "stop_time": self.stop_time,
            "seed": self.seed,
            "sampler": self.sampler,
            "n_startup_trials": self.n_startup_trials,
            "objective": {"metric": self.objective, "direction": self.direction},
            "parameters": [p.to_dict() for p in self.parameters],
            "constraints": [c.expr for c in self.constraints],
        }
        if self.start:  # only when given: specs without start points keep their hash
            out["start"] = [dict(p) for p in self.start]
        return out

    @property
    def spec_hash(self) -> str:
        """SHA-256 of :meth:`to_dict`."""
        text = json.dumps(self.to_dict(), sort_keys=True, allow_nan=True)
        return hashlib.sha256(text.encode()).hexdigest()

    @property
    def targets(self) -> list[str]:
        """The searched targets, in file order."""
        return [p.target for p in self.parameters]


# ---------------------------------------------------------------------- metrics
_LIST_METRICS = (
    "l2_per_joint",
    "max_abs_tau",
    "final_error",
    "kp_initial",
    "kp_final",
    "kv_initial",
    "kv_final",
)
_RANGE_METRICS = ("kp_range", "kv_range")
_SCALAR_METRICS = ("l2", "saturated", "saturated_fraction", "completed", "steps")
_CARTESIAN_SCALARS = ("cartesian_l2", "cartesian_max_error")
#: Robot constants a constraint may name.
CONSTANTS = ("tau_max",)

_TERM = re.compile(
    r"^(?P<name>[A-Za-z_][A-Za-z0-9_.]*?)(?:\[(?P<index>\*|\d+)\])?(?P<suffix>\.(?:min|max))?$"
)


def _metric_columns(exp: Experiment, gains: bool) -> dict[str, tuple[str, bool]]:
    """summary.json metric path → (row column, is per joint); per-joint names end in ``[]``."""
    out: dict[str, tuple[str, bool]] = {}
    for m in _SCALAR_METRICS:
        out[m] = (m, False)
    for m in _LIST_METRICS:
        if m.startswith("k") and not gains:
            continue
        out[m] = (f"{m}_{{i}}", True)
    if gains:
        for m in _RANGE_METRICS:
            out[f"{m}.min"] = (f"{m}_min_{{i}}", True)
            out[f"{m}.max"] = (f"{m}_max_{{i}}", True)
    for w in exp.windows:
        out[f"l2_windows.{w}"] = (f"l2_{w}", False)
        out[f"l2_windows.{w}.l2"] = (f"l2_{w}", False)
        out[f"l2_windows.{w}.l2_per_joint"] = (f"l2_{w}_joint_{{i}}", True)
    if exp.cartesian:
        for m in _CARTESIAN_SCALARS:
            out[m] = (m, False)
        for w in exp.windows:
            out[f"cartesian_l2_windows.{w}"] = (f"cartesian_l2_{w}", False)
    return out


def has_gains(exp: Experiment) -> bool:
    """Whether the runs record the controller gains (``kp_range``, ``kp_final``, ... exist)."""
    rec = set(exp.record)
    return bool({"controller.kp[*]", "controller.kp[1]"} & rec) and bool(
        {"controller.kv[*]", "controller.kv[1]"} & rec
    )


def metric_names(exp: Experiment, gains: bool = True) -> list[str]:
    """Every metric path a spec may name for ``exp`` (``[i]`` marks per-joint ones)."""
    return [k + ("[i]" if pj else "") for k, (_, pj) in _metric_columns(exp, gains).items()]


def column_of(exp: Experiment, name: str, index: int | None, *, gains: bool = True) -> str:
    """Row column of metric ``name`` (joint ``index``, 1-based, for per-joint metrics)."""
    col, per_joint = _metric_columns(exp, gains)[name]
    return col.format(i=index) if per_joint else col


# ---------------------------------------------------------------------- parsing
_where = where
_check_keys = check_keys


def _num(value: Any, where: str, *, integer: bool = False) -> float:
    return number(value, where, integer=integer)


def _bool(value: Any, where: str) -> bool:
    if not isinstance(value, bool):
        raise ConfigurationError(f"{where} must be true or false; got {value!r}")
    return value


def _parameter(data: Any, source: str, i: int) -> SearchParameter:
    target, where = parameter_table(data, source, i, _PARAM_KEYS, "controller.Kp[1]")
    var = target.partition(".")[2]
    for k in ("low", "high"):
        if k not in data:
            raise ConfigurationError(f"{where}: missing key {k!r} (the range is low..high)")
    integer = _bool(data.get("integer", False), f"{where}.integer")
    log = _bool(data.get("log", False), f"{where}.log")
    low = _num(data["low"], f"{where}.low", integer=integer)
    high = _num(data["high"], f"{where}.high", integer=integer)
    if not low < high:
        raise ConfigurationError(
            f"{where}: range for {var} must have low < high; got low={low:g}, high={high:g}"
        )
    if log and low <= 0:
        raise ConfigurationError(
            f"{where}: a log-scale range for {var} must have low > 0; got low={low:g}"
        )
    step = None
    if "step" in data:
        step = _num(data["step"], f"{where}.step", integer=integer)
        if step <= 0:
            raise ConfigurationError(f"{where}.step must be > 0; got step={step:g}")
        if log:
            raise ConfigurationError(f"{where}: step and log = true cannot be combined (Optuna)")
        if step > high - low:
            raise ConfigurationError(
                f"{where}.step={step:g} is larger than the range {low:g}..{high:g}"
            )
    return SearchParameter(target, low, high, log=log, integer=integer, step=step)


def _operand(text: str, where: str) -> Operand:
    text = text.strip()
    try:
        return Operand("number", values=(float(text),))
    except ValueError:
        pass
    if text in ("true", "false"):
        return Operand("number", values=(1.0 if text == "true" else 0.0,))
    if text.startswith("[") and text.endswith("]"):
        try:
            vals = tuple(float(x) for x in text[1:-1].split(",") if x.strip())
        except ValueError:
            raise ConfigurationError(f"{where}: {text!r} is not a list of numbers") from None
        if not vals:
            raise ConfigurationError(f"{where}: empty list {text!r}")
        return Operand("number", values=vals)
    comp = text.partition(".")[0]
    if comp in COMPONENTS:
        return Operand("param", name=text)
    m = _TERM.match(text)
    if not m:
        raise ConfigurationError(
            f"{where}: cannot read {text!r}; write a metric (e.g. max_abs_tau[*], "
            "l2_windows.steady), a number, a list [a, b], tau_max[*] or a parameter target"
        )
    index: int | str | None = m["index"]
    if index is not None and index != "*":
        index = int(index)
        if index < 1:
            raise ConfigurationError(f"{where}: joints are numbered from 1; got {text!r}")
    name = m["name"] + (m["suffix"] or "")
    if m["name"] in CONSTANTS:
        return Operand("const", name=m["name"], index=index)
    return Operand("metric", name=name, index=index)


def parse_constraint(expr: str, where: str = "constraint") -> Constraint:
    """Parse ``"lhs OP rhs"`` (syntax only; names are checked by :func:`check_constraint`)."""
    if not isinstance(expr, str) or not expr.strip():
        raise ConfigurationError(f"{where}.expr must be a string 'lhs <= rhs'; got {expr!r}")
    m = re.match(r"^(.*?)\s*(<=|>=|==|<|>)\s*(.*)$", expr.strip())
    if not m or not m[1] or not m[3]:
        raise ConfigurationError(
            f"{where}: {expr!r} must read 'lhs OP rhs' with OP one of {', '.join(OPS)} "
            "(e.g. 'max_abs_tau[*] <= tau_max[*]')"
        )
    lhs = _operand(m[1], where)
    rhs = _operand(m[3], where)
    if lhs.kind == "number" and rhs.kind == "number":
        raise ConfigurationError(f"{where}: {expr!r} compares two numbers")
    return Constraint(expr=expr.strip(), lhs=lhs, op=m[2], rhs=rhs)


def check_operand(
    op: Operand, exp: Experiment, targets: list[str], where: str, gains: bool
) -> None:
    """Unknown metric / parameter / constant, or a bad joint index: ConfigurationError."""
    n = exp.n
    if op.kind == "number":
        if len(op.values) not in (1, n):
            raise ConfigurationError(
                f"{where}: a list needs 1 or {n} numbers (one per joint); got {len(op.values)}"
            )
        return
    if op.kind == "param":
        if op.name not in targets:
            raise ConfigurationError(
                f"{where}: {op.name!r} is not a searched parameter; searched: {', '.join(targets)}"
            )
        return
    if op.kind == "const":
        if op.index is None:
            raise ConfigurationError(f"{where}: {op.name} is per joint; write {op.name}[*] or [i]")
        if op.index != "*" and int(op.index) > n:
            raise ConfigurationError(
                f"{where}: {op.name}[{op.index}]: robot {exp.robot} has joints 1..{n}"
            )
        return
    cols = _metric_columns(exp, gains)
    if op.name not in cols:
        raise ConfigurationError(
            f"{where}: unknown metric {op.text()!r}; metrics of run {exp.name}: "
            f"{', '.join(metric_names(exp, gains))}"
        )
    per_joint = cols[op.name][1]
    if per_joint and op.index is None:
        raise ConfigurationError(
            f"{where}: metric {op.name!r} is per joint; write {op.name}[*] or {op.name}[i]"
        )
    if not per_joint and op.index is not None:
        raise ConfigurationError(f"{where}: metric {op.name!r} is a scalar; drop [{op.index}]")
    if per_joint and op.index != "*" and int(op.index) > n:  # type: ignore[arg-type]
        raise ConfigurationError(f"{where}: {op.text()}: robot {exp.robot} has joints 1..{n}")


def tune_from_dict(data: dict[str, Any], source: str = "") -> TuneSpec:
    """Validate a parsed tuning spec (syntax, experiment, run, ranges, metric names).

    FMU-level checks (targets exist, types) need the built FMUs:
    :func:`orchestrator.tuning.study.validate_against_fmus`.

    Raises
    ------
    ConfigurationError
        Naming the key, the value and what is allowed.
    """
    if not isinstance(data, dict):
        raise ConfigurationError(f"{source or 'tune spec'} must be a table")
    _check_keys(data, _TOP_KEYS, _where(source, "top level"))
    name, exp = named_experiment(data, source, verb="tune")
    run = data.get("run")
    if not isinstance(run, str) or run not in exp.run_names():
        raise ConfigurationError(
            f"{_where(source, 'run')}: experiment {exp.name} has no controller run {run!r}; "
            f"runs: {', '.join(exp.run_names())}"
        )
    stop_time = exp.stop_time
    if "stop_time" in data:
        stop_time = _num(data["stop_time"], _where(source, "stop_time"))
        if stop_time < exp.step_size:
            raise ConfigurationError(
                f"{_where(source, 'stop_time')} must be >= the step size {exp.step_size} s; "
                f"got stop_time={stop_time}"
            )
    seed = int(_num(data.get("seed", 0), _where(source, "seed"), integer=True))
    sampler = data.get("sampler", "tpe")
    if sampler not in SAMPLERS:
        raise ConfigurationError(
            f"{_where(source, 'sampler')} must be one of {', '.join(SAMPLERS)}; got {sampler!r}"
        )
    trials = int(_num(data.get("trials", 50), _where(source, "trials"), integer=True))
    if trials < 1:
        raise ConfigurationError(f"{_where(source, 'trials')} must be >= 1; got {trials}")
    n_startup = None
    if "n_startup_trials" in data:
        n_startup = int(
            _num(data["n_startup_trials"], _where(source, "n_startup_trials"), integer=True)
        )
        if n_startup < 0:
            raise ConfigurationError(
                f"{_where(source, 'n_startup_trials')} must be >= 0; got {n_startup}"
            )
    obj = data.get("objective")
    if isinstance(obj, str):
        obj = {"metric": obj}
    if not isinstance(obj, dict) or "metric" not in obj:
        raise ConfigurationError(
            f"{_where(source, 'objective')} must be a table with 'metric' (e.g. metric = 'l2'); "
            f"got {obj!r}"
        )
    _check_keys(obj, _OBJ_KEYS, _where(source, "objective"))
    direction = obj.get("direction", "minimize")
    if direction not in DIRECTIONS:
        raise ConfigurationError(
            f"{_where(source, 'objective.direction')} must be one of {', '.join(DIRECTIONS)}; "
            f"got {direction!r}"
        )
    params = parameter_tables(data, source, _parameter)
    targets = [p.target for p in params]
    gains = has_gains(exp)
    # The objective: one scalar metric (a per-joint metric needs its joint).
    obj_where = _where(source, "objective.metric")
    metric = obj["metric"]
    if not isinstance(metric, str):
        raise ConfigurationError(f"{obj_where} must be a string; got {metric!r}")
    op = _operand(metric, obj_where)
    if op.kind != "metric":
        raise ConfigurationError(f"{obj_where} must name a metric of summary.json; got {metric!r}")
    check_operand(op, exp, targets, obj_where, gains=gains)
    if op.index == "*":
        raise ConfigurationError(
            f"{obj_where}: the objective must be one number; {metric!r} is every joint "
            "(name one joint, e.g. [1], or a scalar such as l2)"
        )
    clist = data.get("constraints", [])
    if not isinstance(clist, list):
        raise ConfigurationError(f"{_where(source, 'constraints')} must be [[constraints]] tables")
    constraints = []
    for i, c in enumerate(clist):
        where = _where(source, f"constraints[{i}]")
        if isinstance(c, str):
            c = {"expr": c}
        if not isinstance(c, dict):
            raise ConfigurationError(f"{where} must be a table with 'expr'; got {c!r}")
        _check_keys(c, _CONSTRAINT_KEYS, where)
        con = parse_constraint(c.get("expr"), where)
        for side in (con.lhs, con.rhs):
            check_operand(side, exp, targets, f"{where} ({con.expr})", gains=gains)
        constraints.append(
            Constraint(con.expr, con.lhs, con.op, con.rhs, text=str(c.get("text", "")))
        )
    used = [op] + [side for c in constraints for side in (c.lhs, c.rhs)]
    for side in used:
        if side.kind == "metric" and side.name.startswith(("l2_windows.", "cartesian_l2_windows.")):
            w = side.name.split(".")[1]
            a, b = exp.windows[w]
            if b > stop_time + 1e-12:
                raise ConfigurationError(
                    f"{_where(source, 'stop_time')}: metric {side.text()!r} needs the window "
                    f"{w} = [{a:g}, {b:g}] s, which ends after stop_time={stop_time:g} s"
                )
    exprs = [c.expr for c in constraints]
    dup = sorted({e for e in exprs if exprs.count(e) > 1})
    if dup:
        raise ConfigurationError(
            f"{_where(source, 'constraints')}: constraint {dup[0]!r} is given twice"
        )
    if constraints and sampler not in CONSTRAINED_SAMPLERS:
        raise ConfigurationError(
            f"{_where(source, 'sampler')}: {sampler!r} does not take constraints in Optuna; "
            f"use one of {', '.join(CONSTRAINED_SAMPLERS)} or drop the [[constraints]]"
        )
    start = _start_points(data.get("start", []), params, source)
    return TuneSpec(
        name=name,
        experiment=exp,
        run=run,
        parameters=params,
        objective=metric,
        direction=direction,
        constraints=tuple(constraints),
        stop_time=float(stop_time),
        seed=seed,
        sampler=sampler,
        trials=trials,
        n_startup_trials=n_startup,
        start=start,
        description=str(data.get("description", "")),
        source=source,
    )


def _start_points(
    data: Any, params: tuple[SearchParameter, ...], source: str
) -> tuple[dict[str, Any], ...]:
    """``start = [{target = value, ...}, ...]``: points enqueued as the first trials."""
    where = _where(source, "start")
    if not isinstance(data, list) or not all(isinstance(p, dict) for p in data):
        raise ConfigurationError(
            f"{where} must be a list of tables {{target = value}}; got {data!r}"
        )
    by_target = {p.target: p for p in params}
    out = []
    for i, point in enumerate(data):
        clean: dict[str, Any] = {}
        for target, value in point.items():
            p = by_target.get(target)
            if p is None:
                raise ConfigurationError(
                    f"{where}[{i}]: {target!r} is not a searched parameter; searched: "
                    f"{', '.join(by_target)}"
                )
            v = _num(value, f"{where}[{i}].{target}", integer=p.integer)
            if not p.low <= v <= p.high:
                raise ConfigurationError(
                    f"{where}[{i}]: {target} = {v:g} is outside its range [{p.low:g}, {p.high:g}]"
                )
            clean[target] = int(v) if p.integer else v
        out.append(clean)
    return tuple(out)


def load_tune(path: str | Path) -> TuneSpec:
    """Load a shipped tuning spec by name (``orchestrator/tunes/NAME.toml``) or a file."""
    p = Path(path)
    if not p.suffix and not p.exists():
        candidate = TUNE_DIR / f"{path}.toml"
        if not candidate.is_file():
            shipped = ", ".join(sorted(x.stem for x in TUNE_DIR.glob("*.toml")))
            raise ConfigurationError(f"unknown tuning spec {str(path)!r}; shipped: {shipped}")
        p = candidate
    if not p.is_file():
        raise ConfigurationError(f"tuning spec {p} does not exist")
    try:
        data = tomllib.loads(p.read_text())
    except tomllib.TOMLDecodeError as exc:
        raise ConfigurationError(f"{p}: invalid TOML: {exc}") from None
    return tune_from_dict(data, source=str(p))
