"""Experiment files: TOML data, validated into frozen records.

An experiment names a robot, a reference FMU, a plant FMU, one or more
controller runs (each its own co-simulation with the same reference and
plant), the connections, the stop time, the metric windows and the paper
claims to check.  Example (``orchestrator/experiments/sofpd-vs-pd.toml``)::

    name = "sofpd-vs-pd"
    robot = "cicese2"
    stop_time = 20.0
    step_size = 0.0025
    mode = "sampled"
    connections = [
        "reference.qd[*] -> controller.qd[*]",
        "reference.dqd[*] -> controller.dqd[*]",
        "plant.q[*] -> controller.q[*]",
        "plant.dq[*] -> controller.dq[*]",
        "controller.tau[*] -> plant.tau[*]",
    ]
    [reference]
    fmu = "reference_table3"
    [plant]
    fmu = "plant_cicese2"
    [[controllers]]
    name = "sofpd"
    fmu = "sofpd2"
    [metrics.windows]
    transient = [0.0, 2.0]

``[*]`` in a connection expands to every joint 1..n.  Unknown keys and wrong
types are errors that name the key and the file; ``include = [...]`` makes an
experiment that runs others (``paper``).
"""

from __future__ import annotations

import math
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from vargain.errors import ConfigurationError

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

EXPERIMENT_DIR = Path(__file__).resolve().parent / "experiments"
ROBOT_JOINTS = {"cicese2": 2, "rotradi3": 3}
CLAIM_KINDS = (
    "l2_less",
    "gains_within",
    "max_tau_within",
    "l2_ratio_below",
    "cartesian_l2_less",
    "completed",
    "printed_values",
    "l2_largest",
    "gain_max_above",
    "max_tau_exceeds",
)

_TOP_KEYS = {
    "name",
    "description",
    "robot",
    "stop_time",
    "step_size",
    "mode",
    "connections",
    "reference",
    "plant",
    "controllers",
    "metrics",
    "claims",
    "include",
    "record",
}
_COMPONENT_KEYS = {"fmu", "parameters"}
_CONTROLLER_KEYS = {"name", "fmu", "label", "parameters", "plant_parameters"}
_METRIC_KEYS = {"windows", "cartesian"}
_CLAIM_KEYS = {
    "kind",
    "text",
    "a",
    "b",
    "run",
    "runs",
    "window",
    "kp",
    "kv",
    "limits",
    "ratio",
    "per_joint",
    "quantity",
    "printed",
    "tol",
    "gain",
    "above",
    "quantifier",
    "tolerance",
    "note",
    "by_construction",
}


@dataclass(frozen=True)
class ComponentSpec:
    """An FMU (by build name or path) and its parameter values."""

    fmu: str
    parameters: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class ControllerRun:
    """One controller of an experiment: a co-simulation of its own."""

    name: str
    fmu: str
    label: str = ""
    parameters: dict[str, Any] = field(default_factory=dict)
    plant_parameters: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class Claim:
    """A paper claim checked against ``summary.json``."""

    kind: str
    text: str
    args: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class Experiment:
    """A validated experiment file."""

    name: str
    description: str = ""
    robot: str = "cicese2"
    stop_time: float = 20.0
    step_size: float = 0.0025
    mode: str = "sampled"
    connections: tuple[str, ...] = ()
    reference: ComponentSpec | None = None
    plant: ComponentSpec | None = None
    controllers: tuple[ControllerRun, ...] = ()
    windows: dict[str, tuple[float, float]] = field(default_factory=dict)
    cartesian: bool = False
    claims: tuple[Claim, ...] = ()
    include: tuple[str, ...] = ()
    record: tuple[str, ...] = ()
    source: str = ""

    @property
    def n(self) -> int:
        """Joint count of the robot."""
        return ROBOT_JOINTS[self.robot]

    def expanded_connections(self) -> list[str]:
        """Connections with ``[*]`` expanded over the joints."""
        out: list[str] = []
        for text in self.connections:
            if "[*]" in text:
                out += [text.replace("[*]", f"[{i + 1}]") for i in range(self.n)]
            else:
                out.append(text)
        return out

    def run_names(self) -> list[str]:
        """Names of the controller runs."""
        return [c.name for c in self.controllers]

    def controller(self, name: str) -> ControllerRun:
        """The controller run called ``name``."""
        for c in self.controllers:
            if c.name == name:
                return c
        raise ConfigurationError(
            f"experiment {self.name}: no controller run {name!r}; runs: {', '.join(self.run_names())}"
        )


# ---------------------------------------------------------------------- loading
def _where(source: str, key: str) -> str:
    return f"{source}: {key}" if source else key


def _check_keys(table: dict[str, Any], allowed: set[str], source: str, where: str) -> None:
    unknown = sorted(set(table) - allowed)
    if unknown:
        raise ConfigurationError(
            f"{_where(source, where)}: unknown key(s) {', '.join(map(repr, unknown))}; "
            f"allowed: {', '.join(sorted(allowed))}"
        )


def _number(value: Any, source: str, key: str, *, positive: bool = True) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ConfigurationError(f"{_where(source, key)} must be a number; got {value!r}")
    v = float(value)
    if not math.isfinite(v) or (positive and v <= 0):
        raise ConfigurationError(f"{_where(source, key)} must be finite and > 0; got {value!r}")
    return v


def _string(value: Any, source: str, key: str) -> str:
    if not isinstance(value, str) or not value:
        raise ConfigurationError(f"{_where(source, key)} must be a non-empty string; got {value!r}")
    return value


def _params(value: Any, source: str, key: str) -> dict[str, Any]:
    if not isinstance(value, dict):
        raise ConfigurationError(f"{_where(source, key)} must be a table; got {value!r}")
    for k, v in value.items():
        if not isinstance(v, (bool, int, float, str)):
            raise ConfigurationError(
                f"{_where(source, key)}.{k} must be a number, boolean or string; got {v!r}"
            )
    return dict(value)


def _component(value: Any, source: str, key: str) -> ComponentSpec:
    if not isinstance(value, dict):
        raise ConfigurationError(f"{_where(source, key)} must be a table with 'fmu'; got {value!r}")
    _check_keys(value, _COMPONENT_KEYS, source, key)
    if "fmu" not in value:
        raise ConfigurationError(f"{_where(source, key)}: missing key 'fmu'")
    return ComponentSpec(
        _string(value["fmu"], source, f"{key}.fmu"),
        _params(value.get("parameters", {}), source, f"{key}.parameters"),
    )


#: Quantities of a ``printed_values`` claim (see ``orchestrator.runner``).
PRINTED_QUANTITIES = (
    "kp_initial",
    "kp_final",
    "kv_initial",
    "kv_final",
    "kv_max",
    "max_abs_tau",
    "l2_ratio",
)


def _check_claim_args(kind: str, args: dict[str, Any], source: str, where: str) -> None:
    """Types of the claim keys that the verdict logic reads."""
    for key in ("tolerance", "note", "by_construction"):
        if key in args and not isinstance(args[key], str):
            raise ConfigurationError(f"{_where(source, where)}.{key} must be a string")
    if "quantifier" in args and args["quantifier"] not in ("all", "any"):
        raise ConfigurationError(
            f"{_where(source, where)}.quantifier must be 'all' or 'any'; got {args['quantifier']!r}"
        )
    if kind == "printed_values":
        for key in ("run", "quantity", "printed", "tol"):
            if key not in args:
                raise ConfigurationError(f"{_where(source, where)}: printed_values needs {key!r}")
        if args["quantity"] not in PRINTED_QUANTITIES:
            raise ConfigurationError(
                f"{_where(source, where)}.quantity must be one of {', '.join(PRINTED_QUANTITIES)}; "
                f"got {args['quantity']!r}"
            )
        if args["quantity"] == "l2_ratio" and "b" not in args:
            raise ConfigurationError(f"{_where(source, where)}: quantity 'l2_ratio' needs 'b'")
        printed = args["printed"]
        tol = args["tol"]
        if not isinstance(printed, list) or not all(
            isinstance(x, (int, float)) and not isinstance(x, bool) for x in printed
        ):
            raise ConfigurationError(f"{_where(source, where)}.printed must be a list of numbers")
        tols = tol if isinstance(tol, list) else [tol]
        if not all(isinstance(x, (int, float)) and not isinstance(x, bool) and x >= 0 for x in tols):
            raise ConfigurationError(
                f"{_where(source, where)}.tol must be a number >= 0 or a list of them"
            )
        if isinstance(tol, list) and len(tol) != len(printed):
            raise ConfigurationError(
                f"{_where(source, where)}.tol must have as many entries as printed"
            )


def experiment_from_dict(data: dict[str, Any], source: str = "") -> Experiment:
    """Validate a parsed experiment table (errors name the key and ``source``)."""
    if not isinstance(data, dict):
        raise ConfigurationError(f"{source or 'experiment'} must be a table")
    _check_keys(data, _TOP_KEYS, source, "top level")
    name = _string(data.get("name", ""), source, "name")
    include = data.get("include", [])
    if not isinstance(include, list) or not all(isinstance(x, str) for x in include):
        raise ConfigurationError(f"{_where(source, 'include')} must be a list of experiment names")
    if include:
        return Experiment(
            name=name,
            description=str(data.get("description", "")),
            include=tuple(include),
            source=source,
        )
    robot = data.get("robot", "")
    if robot not in ROBOT_JOINTS:
        raise ConfigurationError(
            f"{_where(source, 'robot')} must be one of {', '.join(map(repr, ROBOT_JOINTS))}; "
            f"got robot={robot!r}"
        )
    stop_time = _number(data.get("stop_time", 20.0), source, "stop_time")
    step_size = _number(data.get("step_size", 0.0025), source, "step_size")
    if step_size > stop_time:
        raise ConfigurationError(
            f"{_where(source, 'step_size')} must be <= stop_time; got step_size={step_size}, "
            f"stop_time={stop_time}"
        )
    mode = data.get("mode", "sampled")
    if mode not in ("sampled", "jacobi"):
        raise ConfigurationError(
            f"{_where(source, 'mode')} must be 'sampled' or 'jacobi'; got {mode!r}"
        )
    conns = data.get("connections", [])
    if not isinstance(conns, list) or not conns or not all(isinstance(c, str) for c in conns):
        raise ConfigurationError(
            f"{_where(source, 'connections')} must be a non-empty list of strings"
        )
    for key in ("reference", "plant"):
        if key not in data:
            raise ConfigurationError(f"{_where(source, key)}: missing table [{key}]")
    reference = _component(data["reference"], source, "reference")
    plant = _component(data["plant"], source, "plant")
    ctrl_list = data.get("controllers", [])
    if not isinstance(ctrl_list, list) or not ctrl_list:
        raise ConfigurationError(
            f"{_where(source, 'controllers')}: need at least one [[controllers]]"
        )
    controllers = []
    seen: set[str] = set()
    for i, c in enumerate(ctrl_list):
        where = f"controllers[{i}]"
        if not isinstance(c, dict):
            raise ConfigurationError(f"{_where(source, where)} must be a table")
        _check_keys(c, _CONTROLLER_KEYS, source, where)
        for req in ("name", "fmu"):
            if req not in c:
                raise ConfigurationError(f"{_where(source, where)}: missing key {req!r}")
        cname = _string(c["name"], source, f"{where}.name")
        if cname in seen:
            raise ConfigurationError(
                f"{_where(source, where)}: controller name {cname!r} used twice"
            )
        seen.add(cname)
        controllers.append(
            ControllerRun(
                name=cname,
                fmu=_string(c["fmu"], source, f"{where}.fmu"),
                label=str(c.get("label", cname)),
                parameters=_params(c.get("parameters", {}), source, f"{where}.parameters"),
                plant_parameters=_params(
                    c.get("plant_parameters", {}), source, f"{where}.plant_parameters"
                ),
            )
        )
    metrics = data.get("metrics", {})
    if not isinstance(metrics, dict):
        raise ConfigurationError(f"{_where(source, 'metrics')} must be a table")
    _check_keys(metrics, _METRIC_KEYS, source, "metrics")
    windows: dict[str, tuple[float, float]] = {}
    for wname, w in metrics.get("windows", {}).items():
        key = f"metrics.windows.{wname}"
        if not (isinstance(w, list) and len(w) == 2):
            raise ConfigurationError(f"{_where(source, key)} must be [start, end] in s; got {w!r}")
        a = _number(w[0], source, key, positive=False)
        b = _number(w[1], source, key, positive=False)
        if not (0 <= a < b <= stop_time):
            raise ConfigurationError(
                f"{_where(source, key)} must satisfy 0 <= start < end <= stop_time={stop_time}; "
                f"got [{a}, {b}]"
            )
        windows[wname] = (a, b)
    cartesian = metrics.get("cartesian", False)
    if not isinstance(cartesian, bool):
        raise ConfigurationError(f"{_where(source, 'metrics.cartesian')} must be true or false")
    claims = []
    for i, cl in enumerate(data.get("claims", [])):
        where = f"claims[{i}]"
        if not isinstance(cl, dict):
            raise ConfigurationError(f"{_where(source, where)} must be a table")
        _check_keys(cl, _CLAIM_KEYS, source, where)
        kind = cl.get("kind")
        if kind not in CLAIM_KINDS:
            raise ConfigurationError(
                f"{_where(source, where)}.kind must be one of {', '.join(CLAIM_KINDS)}; got {kind!r}"
            )
        args = {k: v for k, v in cl.items() if k not in ("kind", "text")}
        for k in ("a", "b", "run"):
            if k in args and args[k] not in seen:
                raise ConfigurationError(
                    f"{_where(source, where)}.{k} names unknown controller run {args[k]!r}"
                )
        for r in args.get("runs", []):
            if r not in seen:
                raise ConfigurationError(f"{_where(source, where)}.runs names unknown run {r!r}")
        _check_claim_args(kind, args, source, where)
        if "window" in args and args["window"] not in windows and args["window"] != "whole":
            raise ConfigurationError(
                f"{_where(source, where)}.window must be 'whole' or one of "
                f"{', '.join(windows) or '(none defined)'}; got {args['window']!r}"
            )
        claims.append(Claim(kind=kind, text=str(cl.get("text", kind)), args=args))
    record = data.get("record", [])
    if not isinstance(record, list) or not all(isinstance(r, str) for r in record):
        raise ConfigurationError(
            f"{_where(source, 'record')} must be a list of 'component.variable'"
        )
    exp = Experiment(
        name=name,
        description=str(data.get("description", "")),
        robot=robot,
        stop_time=stop_time,
        step_size=step_size,
        mode=mode,
        connections=tuple(conns),
        reference=reference,
        plant=plant,
        controllers=tuple(controllers),
        windows=windows,
        cartesian=cartesian,
        claims=tuple(claims),
        record=tuple(record),
        source=source,
    )
    from orchestrator.master import Connection

    for text in exp.expanded_connections():
        c = Connection.parse(text)
        for comp in (c.src, c.dst):
            if comp not in ("reference", "plant", "controller"):
                raise ConfigurationError(
                    f"{_where(source, 'connections')}: {text!r} names component {comp!r}; "
                    "use reference, plant or controller"
                )
    return exp


def load_experiment(name_or_path: str | Path) -> Experiment:
    """Load a shipped experiment by name, or a TOML file by path."""
    path = Path(name_or_path)
    if not path.suffix:
        candidate = EXPERIMENT_DIR / f"{name_or_path}.toml"
        if not candidate.is_file():
            raise ConfigurationError(
                f"unknown experiment {str(name_or_path)!r}; shipped experiments: "
                f"{', '.join(n for n, _ in list_experiments())}"
            )
        path = candidate
    if not path.is_file():
        raise ConfigurationError(f"experiment file {path} does not exist")
    try:
        data = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as exc:
        raise ConfigurationError(f"{path}: invalid TOML: {exc}") from None
    return experiment_from_dict(data, source=str(path))


def experiment_to_dict(exp: Experiment) -> dict[str, Any]:
    """The TOML table of an experiment (inverse of :func:`experiment_from_dict`)."""
    if exp.include:
        return {"name": exp.name, "description": exp.description, "include": list(exp.include)}
    assert exp.reference is not None and exp.plant is not None
    data: dict[str, Any] = {
        "name": exp.name,
        "description": exp.description,
        "robot": exp.robot,
        "stop_time": exp.stop_time,
        "step_size": exp.step_size,
        "mode": exp.mode,
        "connections": list(exp.connections),
        "reference": {"fmu": exp.reference.fmu, "parameters": dict(exp.reference.parameters)},
        "plant": {"fmu": exp.plant.fmu, "parameters": dict(exp.plant.parameters)},
        "controllers": [
            {
                "name": c.name,
                "fmu": c.fmu,
                "label": c.label,
                "parameters": dict(c.parameters),
                "plant_parameters": dict(c.plant_parameters),
            }
            for c in exp.controllers
        ],
        "metrics": {
            "windows": {k: [a, b] for k, (a, b) in exp.windows.items()},
            "cartesian": exp.cartesian,
        },
        "claims": [{"kind": c.kind, "text": c.text, **c.args} for c in exp.claims],
        "record": list(exp.record),
    }
    return data


def save_experiment(exp: Experiment, path: Path) -> None:
    """Write ``exp`` as TOML."""
    import tomli_w

    path.write_text(tomli_w.dumps(experiment_to_dict(exp)))


def list_experiments() -> list[tuple[str, str]]:
    """(name, description) of every shipped experiment."""
    out = []
    for path in sorted(EXPERIMENT_DIR.glob("*.toml")):
        try:
            data = tomllib.loads(path.read_text())
        except tomllib.TOMLDecodeError:
            continue
        out.append((path.stem, str(data.get("description", ""))))
    return out
