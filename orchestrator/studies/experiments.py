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

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from orchestrator.studies.claims import (  # noqa: F401 - re-exported: part of an Experiment
    CLAIM_KINDS,
    PRINTED_QUANTITIES,
    Claim,
    claim_from_table,
)
from orchestrator.studies.robots import joint_count, robot_names
from orchestrator.tomlcheck import check_keys, number, params, read_toml, string
from orchestrator.tomlcheck import where as _where
from vargain.errors import ConfigurationError

#: Shipped experiment files (package data of ``orchestrator``).
EXPERIMENT_DIR = Path(__file__).resolve().parents[1] / "experiments"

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
        return joint_count(self.robot)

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
def _component(value: Any, source: str, key: str) -> ComponentSpec:
    if not isinstance(value, dict):
        raise ConfigurationError(f"{_where(source, key)} must be a table with 'fmu'; got {value!r}")
    check_keys(value, _COMPONENT_KEYS, _where(source, key))
    if "fmu" not in value:
        raise ConfigurationError(f"{_where(source, key)}: missing key 'fmu'")
    return ComponentSpec(
        string(value["fmu"], _where(source, f"{key}.fmu")),
        params(value.get("parameters", {}), _where(source, f"{key}.parameters")),
    )


def experiment_from_dict(data: dict[str, Any], source: str = "") -> Experiment:
    """Validate a parsed experiment table (errors name the key and ``source``)."""
    if not isinstance(data, dict):
        raise ConfigurationError(f"{source or 'experiment'} must be a table")
    check_keys(data, _TOP_KEYS, _where(source, "top level"))
    name = string(data.get("name", ""), _where(source, "name"))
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
    if robot not in robot_names():
        raise ConfigurationError(
            f"{_where(source, 'robot')} must be one of {', '.join(map(repr, robot_names()))}; "
            f"got robot={robot!r}"
        )
    stop_time = number(data.get("stop_time", 20.0), _where(source, "stop_time"), positive=True)
    step_size = number(data.get("step_size", 0.0025), _where(source, "step_size"), positive=True)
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
        check_keys(c, _CONTROLLER_KEYS, _where(source, where))
        for req in ("name", "fmu"):
            if req not in c:
                raise ConfigurationError(f"{_where(source, where)}: missing key {req!r}")
        cname = string(c["name"], _where(source, f"{where}.name"))
        if cname in seen:
            raise ConfigurationError(
                f"{_where(source, where)}: controller name {cname!r} used twice"
            )
        seen.add(cname)
        controllers.append(
            ControllerRun(
                name=cname,
                fmu=string(c["fmu"], _where(source, f"{where}.fmu")),
                label=str(c.get("label", cname)),
                parameters=params(c.get("parameters", {}), _where(source, f"{where}.parameters")),
                plant_parameters=params(
                    c.get("plant_parameters", {}), _where(source, f"{where}.plant_parameters")
                ),
            )
        )
    metrics = data.get("metrics", {})
    if not isinstance(metrics, dict):
        raise ConfigurationError(f"{_where(source, 'metrics')} must be a table")
    check_keys(metrics, _METRIC_KEYS, _where(source, "metrics"))
    windows: dict[str, tuple[float, float]] = {}
    for wname, w in metrics.get("windows", {}).items():
        key = f"metrics.windows.{wname}"
        if not (isinstance(w, list) and len(w) == 2):
            raise ConfigurationError(f"{_where(source, key)} must be [start, end] in s; got {w!r}")
        a = number(w[0], _where(source, key))
        b = number(w[1], _where(source, key))
        if not (0 <= a < b <= stop_time):
            raise ConfigurationError(
                f"{_where(source, key)} must satisfy 0 <= start < end <= stop_time={stop_time}; "
                f"got [{a}, {b}]"
            )
        windows[wname] = (a, b)
    cartesian = metrics.get("cartesian", False)
    if not isinstance(cartesian, bool):
        raise ConfigurationError(f"{_where(source, 'metrics.cartesian')} must be true or false")
    claims = [
        claim_from_table(cl, source, f"claims[{i}]", runs=seen, windows=windows)
        for i, cl in enumerate(data.get("claims", []))
    ]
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
    from orchestrator.engine.master import Connection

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
    data = read_toml(path)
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
            data = read_toml(path)
        except ConfigurationError:
            continue
        out.append((path.stem, str(data.get("description", ""))))
    return out
