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

import dataclasses
import hashlib
import json
import re
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import BeforeValidator, Field, Strict, ValidationInfo, model_validator
from pydantic.dataclasses import dataclass

from orchestrator.batch.spec import COMPONENTS, ExperimentRef, SpecName, Target, check_batch
from orchestrator.studies.experiments import Experiment, experiment_to_dict
from orchestrator.tomlcheck import (
    RECORD,
    Bool,
    Integer,
    Number,
    Text,
    context_source,
    fail,
    load_record,
    read_toml,
)
from vargain.errors import ConfigurationError

TUNE_DIR = Path(__file__).resolve().parent.parent / "tunes"
Sampler = Literal["tpe", "random", "cmaes", "nsga2"]
Direction = Literal["minimize", "maximize"]
SAMPLERS: tuple[str, ...] = Sampler.__args__  # type: ignore[attr-defined]
#: Samplers that take Optuna's ``constraints_func``.
CONSTRAINED_SAMPLERS = ("tpe", "nsga2")
DIRECTIONS: tuple[str, ...] = Direction.__args__  # type: ignore[attr-defined]
OPS = ("<=", ">=", "<", ">", "==")


# ---------------------------------------------------------------------- records
@dataclass(frozen=True, config=RECORD)
class SearchParameter:
    """One searched FMU parameter: ``low <= x <= high`` (log scale, integer, step)."""

    target: Target
    low: Number
    high: Number
    log: Bool = False
    integer: Bool = False
    step: Number | None = None

    @model_validator(mode="before")
    @classmethod
    def _integers(cls, data: Any) -> Any:
        if isinstance(data, dict) and data.get("integer") is True:
            for k in ("low", "high", "step"):
                v = data.get(k)
                if isinstance(v, float):
                    raise fail(f"must be an integer; got {v!r}", at=(k,))
        return data

    @model_validator(mode="after")
    def _rules(self) -> SearchParameter:
        var, low, high, step = self.variable, self.low, self.high, self.step
        if not low < high:
            raise fail(
                f"range for {var} must have low < high; got low={low:g}, high={high:g}", sep=": "
            )
        if self.log and low <= 0:
            raise fail(f"a log-scale range for {var} must have low > 0; got low={low:g}", sep=": ")
        if step is not None:
            if step <= 0:
                raise fail(f"must be > 0; got step={step:g}", at=("step",))
            if self.log:
                raise fail("step and log = true cannot be combined (Optuna)", sep=": ")
            if step > high - low:
                raise fail(
                    f"={step:g} is larger than the range {low:g}..{high:g}", at=("step",), sep=""
                )
        return self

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


@dataclasses.dataclass(frozen=True)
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


@dataclass(frozen=True, config=RECORD)
class Constraint:
    """``lhs OP rhs``, elementwise over the joints when a side has ``[*]``.

    A ``[[constraints]]`` table (``expr``, optional ``text``) or a string (the
    ``expr``); ``lhs``, ``op`` and ``rhs`` are parsed from ``expr``.
    """

    expr: Text
    text: Text = ""
    lhs: Operand = dataclasses.field(init=False, default=Operand("number"))
    op: str = dataclasses.field(init=False, default="")
    rhs: Operand = dataclasses.field(init=False, default=Operand("number"))

    @model_validator(mode="after")
    def _parse(self) -> Constraint:
        try:
            lhs, op, rhs = parse_constraint(self.expr, "")
        except ConfigurationError as exc:
            raise fail(str(exc), sep=": ") from None
        object.__setattr__(self, "expr", self.expr.strip())
        object.__setattr__(self, "lhs", lhs)
        object.__setattr__(self, "op", op)
        object.__setattr__(self, "rhs", rhs)
        return self


@dataclass(frozen=True, config=RECORD)
class Objective:
    """``[objective]``: one scalar metric of ``summary.json`` and its direction."""

    metric: Text
    direction: Direction = "minimize"


def _table(key: str) -> Any:
    """``x = "..."`` as the table ``{key = "..."}``."""
    return BeforeValidator(lambda v: {key: v} if isinstance(v, str) else v)


@dataclass(frozen=True, config=RECORD)
class TuneSpec:
    """A validated tuning spec (the TOML keys of the module docstring)."""

    name: SpecName
    experiment: ExperimentRef
    run: Text
    objective: Annotated[Objective, _table("metric")]
    parameters: tuple[SearchParameter, ...] = ()
    constraints: tuple[Annotated[Constraint, _table("expr")], ...] = ()
    stop_time: Number | None = None
    seed: Integer = 0
    sampler: Sampler = "tpe"
    trials: Annotated[Integer, Field(ge=1)] = 50
    n_startup_trials: Annotated[Integer, Field(ge=0)] | None = None
    start: tuple[Annotated[dict[str, Any], Strict()], ...] = ()
    description: Text = ""
    source: str = ""

    @model_validator(mode="after")
    def _rules(self, info: ValidationInfo) -> TuneSpec:
        exp = self.experiment
        if context_source(info):
            object.__setattr__(self, "source", context_source(info))
        if self.run not in exp.run_names():
            raise fail(
                f"experiment {exp.name} has no controller run {self.run!r}; "
                f"runs: {', '.join(exp.run_names())}",
                at=("run",),
                sep=": ",
            )
        check_batch(exp, self.parameters, self.stop_time, "tune")
        if self.stop_time is None:
            object.__setattr__(self, "stop_time", exp.stop_time)
        targets = self.targets
        gains = has_gains(exp)
        metric = self.objective.metric
        op = _rule(_operand, metric, at=("objective", "metric"))
        if op.kind != "metric":
            raise fail(
                f"must name a metric of summary.json; got {metric!r}", at=("objective", "metric")
            )
        _rule(check_operand, op, exp, targets, gains, at=("objective", "metric"))
        if op.index == "*":
            raise fail(
                f"the objective must be one number; {metric!r} is every joint "
                "(name one joint, e.g. [1], or a scalar such as l2)",
                at=("objective", "metric"),
                sep=": ",
            )
        for i, c in enumerate(self.constraints):
            for side in (c.lhs, c.rhs):
                _rule(
                    check_operand,
                    side,
                    exp,
                    targets,
                    gains,
                    at=("constraints", i),
                    sep=f" ({c.expr}): ",
                )
        for side in [op] + [side for c in self.constraints for side in (c.lhs, c.rhs)]:
            if side.kind == "metric" and side.name.startswith(
                ("l2_windows.", "cartesian_l2_windows.")
            ):
                w = side.name.split(".")[1]
                a, b = exp.windows[w]
                if b > self.stop_time + 1e-12:  # type: ignore[operator]
                    raise fail(
                        f"metric {side.text()!r} needs the window {w} = [{a:g}, {b:g}] s, which "
                        f"ends after stop_time={self.stop_time:g} s",
                        at=("stop_time",),
                        sep=": ",
                    )
        exprs = [c.expr for c in self.constraints]
        dup = sorted({e for e in exprs if exprs.count(e) > 1})
        if dup:
            raise fail(f"constraint {dup[0]!r} is given twice", at=("constraints",), sep=": ")
        if self.constraints and self.sampler not in CONSTRAINED_SAMPLERS:
            raise fail(
                f"{self.sampler!r} does not take constraints in Optuna; use one of "
                f"{', '.join(CONSTRAINED_SAMPLERS)} or drop the [[constraints]]",
                at=("sampler",),
                sep=": ",
            )
        object.__setattr__(self, "start", self._start_points())
        return self

    def _start_points(self) -> tuple[dict[str, Any], ...]:
        """``start = [{target = value, ...}, ...]``: points enqueued as the first trials."""
        by_target = {p.target: p for p in self.parameters}
        out = []
        for i, point in enumerate(self.start):
            clean: dict[str, Any] = {}
            for target, value in point.items():
                p = by_target.get(target)
                if p is None:
                    raise fail(
                        f"{target!r} is not a searched parameter; searched: {', '.join(by_target)}",
                        at=("start", i),
                        sep=": ",
                    )
                ok = isinstance(value, int) if p.integer else isinstance(value, (int, float))
                if isinstance(value, bool) or not ok:
                    what = "an integer" if p.integer else "a number"
                    raise fail(f"must be {what}; got {value!r}", at=("start", i, target))
                if not p.low <= value <= p.high:
                    raise fail(
                        f"{target} = {value:g} is outside its range [{p.low:g}, {p.high:g}]",
                        at=("start", i),
                        sep=": ",
                    )
                clean[target] = int(value) if p.integer else float(value)
            out.append(clean)
        return tuple(out)

    @property
    def metric(self) -> str:
        """The objective metric (a ``summary.json`` path)."""
        return self.objective.metric

    @property
    def direction(self) -> str:
        """``"minimize"`` or ``"maximize"``."""
        return self.objective.direction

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
            "objective": dataclasses.asdict(self.objective),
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
def _err(where: str, text: str) -> ConfigurationError:
    return ConfigurationError(f"{where}: {text}" if where else text)


def _rule(check: Any, *args: Any, at: tuple[str | int, ...], sep: str = ": ") -> Any:
    """``check(*args, "")``, its :class:`ConfigurationError` as a record error at ``at``."""
    try:
        return check(*args, "")
    except ConfigurationError as exc:
        raise fail(str(exc), at=at, sep=sep) from None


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
            raise _err(where, f"{text!r} is not a list of numbers") from None
        if not vals:
            raise _err(where, f"empty list {text!r}")
        return Operand("number", values=vals)
    comp = text.partition(".")[0]
    if comp in COMPONENTS:
        return Operand("param", name=text)
    m = _TERM.match(text)
    if not m:
        raise _err(
            where,
            f"cannot read {text!r}; write a metric (e.g. max_abs_tau[*], "
            "l2_windows.steady), a number, a list [a, b], tau_max[*] or a parameter target",
        )
    index: int | str | None = m["index"]
    if index is not None and index != "*":
        index = int(index)
        if index < 1:
            raise _err(where, f"joints are numbered from 1; got {text!r}")
    name = m["name"] + (m["suffix"] or "")
    if m["name"] in CONSTANTS:
        return Operand("const", name=m["name"], index=index)
    return Operand("metric", name=name, index=index)


def parse_constraint(expr: str, where: str = "constraint") -> tuple[Operand, str, Operand]:
    """Parse ``"lhs OP rhs"`` into ``(lhs, OP, rhs)`` (names: :func:`check_operand`)."""
    if not expr.strip():
        raise _err(where, f"{expr!r} must read 'lhs OP rhs' (e.g. 'max_abs_tau[*] <= tau_max[*]')")
    m = re.match(r"^(.*?)\s*(<=|>=|==|<|>)\s*(.*)$", expr.strip())
    if not m or not m[1] or not m[3]:
        raise _err(
            where,
            f"{expr!r} must read 'lhs OP rhs' with OP one of {', '.join(OPS)} "
            "(e.g. 'max_abs_tau[*] <= tau_max[*]')",
        )
    lhs = _operand(m[1], where)
    rhs = _operand(m[3], where)
    if lhs.kind == "number" and rhs.kind == "number":
        raise _err(where, f"{expr!r} compares two numbers")
    return lhs, m[2], rhs


def check_operand(
    op: Operand, exp: Experiment, targets: list[str], gains: bool, where: str
) -> None:
    """Unknown metric / parameter / constant, or a bad joint index: ConfigurationError."""
    n = exp.n
    if op.kind == "number":
        if len(op.values) not in (1, n):
            raise _err(
                where, f"a list needs 1 or {n} numbers (one per joint); got {len(op.values)}"
            )
        return
    if op.kind == "param":
        if op.name not in targets:
            raise _err(
                where, f"{op.name!r} is not a searched parameter; searched: {', '.join(targets)}"
            )
        return
    if op.kind == "const":
        if op.index is None:
            raise _err(where, f"{op.name} is per joint; write {op.name}[*] or [i]")
        if op.index != "*" and int(op.index) > n:
            raise _err(where, f"{op.name}[{op.index}]: robot {exp.robot} has joints 1..{n}")
        return
    cols = _metric_columns(exp, gains)
    if op.name not in cols:
        raise _err(
            where,
            f"unknown metric {op.text()!r}; metrics of run {exp.name}: "
            f"{', '.join(metric_names(exp, gains))}",
        )
    per_joint = cols[op.name][1]
    if per_joint and op.index is None:
        raise _err(where, f"metric {op.name!r} is per joint; write {op.name}[*] or {op.name}[i]")
    if not per_joint and op.index is not None:
        raise _err(where, f"metric {op.name!r} is a scalar; drop [{op.index}]")
    if per_joint and op.index != "*" and int(op.index) > n:  # type: ignore[arg-type]
        raise _err(where, f"{op.text()}: robot {exp.robot} has joints 1..{n}")


def tune_from_dict(data: dict[str, Any], source: str = "") -> TuneSpec:
    """Validate a parsed tuning spec (syntax, experiment, run, ranges, metric names).

    FMU-level checks (targets exist, types) need the built FMUs:
    :func:`orchestrator.tuning.study.validate_against_fmus`.

    Raises
    ------
    ConfigurationError
        Naming the key, the value and what is allowed.
    """
    return load_record(TuneSpec, data, source, what="tune spec")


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
    return tune_from_dict(read_toml(p), source=str(p))
