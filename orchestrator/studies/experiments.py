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

import dataclasses
from dataclasses import field
from pathlib import Path
from typing import Annotated, Any

from pydantic import AfterValidator, BeforeValidator, ValidationInfo, model_validator
from pydantic.dataclasses import dataclass

from orchestrator.studies.claims import (  # noqa: F401 - re-exported: part of an Experiment
    CLAIM_KINDS,
    PRINTED_QUANTITIES,
    Claim,
)
from orchestrator.studies.robots import joint_count, robot_names
from orchestrator.tomlcheck import (
    RECORD,
    Bool,
    Name,
    Number,
    Params,
    Text,
    context_source,
    fail,
    load_record,
    read_toml,
)
from vargain.errors import ConfigurationError

#: Shipped experiment files (package data of ``orchestrator``).
EXPERIMENT_DIR = Path(__file__).resolve().parents[1] / "experiments"
MODES = ("sampled", "jacobi")


def _positive(v: float) -> float:
    if v <= 0:
        raise fail(f"must be finite and > 0; got {v!r}")
    return v


def _pair(v: Any) -> Any:
    if not (isinstance(v, (list, tuple)) and len(v) == 2):
        raise fail(f"must be [start, end] in s; got {v!r}")
    return v


Positive = Annotated[Number, AfterValidator(_positive)]
#: ``[start, end]`` of a metric window, s.
Window = Annotated[tuple[Number, Number], BeforeValidator(_pair)]


@dataclass(frozen=True, config=RECORD)
class ComponentSpec:
    """An FMU (by build name or path) and its parameter values."""

    fmu: Name
    parameters: Params = field(default_factory=dict)


@dataclass(frozen=True, config=RECORD)
class ControllerRun:
    """One controller of an experiment: a co-simulation of its own."""

    name: Name
    fmu: Name
    label: Text = ""
    parameters: Params = field(default_factory=dict)
    plant_parameters: Params = field(default_factory=dict)

    @model_validator(mode="after")
    def _label(self) -> ControllerRun:
        if not self.label:
            object.__setattr__(self, "label", self.name)
        return self


@dataclass(frozen=True, config=RECORD)
class Metrics:
    """``[metrics]``: named time windows of the L2 norms, and the Cartesian error."""

    windows: dict[str, Window] = field(default_factory=dict)
    cartesian: Bool = False


@dataclass(frozen=True, config=RECORD)
class Experiment:
    """A validated experiment file."""

    name: Name
    description: Text = ""
    robot: Text = ""
    stop_time: Positive = 20.0
    step_size: Positive = 0.0025
    mode: Text = "sampled"
    connections: tuple[Text, ...] = ()
    reference: ComponentSpec | None = None
    plant: ComponentSpec | None = None
    controllers: tuple[ControllerRun, ...] = ()
    metrics: Metrics = field(default_factory=Metrics)
    claims: tuple[Claim, ...] = ()
    include: tuple[Text, ...] = ()
    record: tuple[Text, ...] = ()
    source: str = ""

    @model_validator(mode="after")
    def _rules(self, info: ValidationInfo) -> Experiment:
        if context_source(info):
            object.__setattr__(self, "source", context_source(info))
        if self.include:
            return self
        if self.robot not in robot_names():
            raise fail(
                f"must be one of {', '.join(map(repr, robot_names()))}; got robot={self.robot!r}",
                at=("robot",),
            )
        if self.step_size > self.stop_time:
            raise fail(
                f"must be <= stop_time; got step_size={self.step_size}, stop_time={self.stop_time}",
                at=("step_size",),
            )
        if self.mode not in MODES:
            raise fail(f"must be 'sampled' or 'jacobi'; got {self.mode!r}", at=("mode",))
        if not self.connections:
            raise fail("must be a non-empty list of strings", at=("connections",))
        for key in ("reference", "plant"):
            if getattr(self, key) is None:
                raise fail(f"missing table [{key}]", sep=": ")
        if not self.controllers:
            raise fail("need at least one [[controllers]]", at=("controllers",), sep=": ")
        seen: set[str] = set()
        for i, c in enumerate(self.controllers):
            if c.name in seen:
                raise fail(
                    f"controller name {c.name!r} used twice", at=("controllers", i), sep=": "
                )
            seen.add(c.name)
        for wname, (a, b) in self.windows.items():
            if not (0 <= a < b <= self.stop_time):
                raise fail(
                    f"must satisfy 0 <= start < end <= stop_time={self.stop_time}; got [{a}, {b}]",
                    at=("metrics", "windows", wname),
                )
        for i, claim in enumerate(self.claims):
            claim.check_names(seen, self.windows, at=("claims", i))
        from orchestrator.engine.master import Connection

        for text in self.expanded_connections():
            try:
                c = Connection.parse(text)
            except ConfigurationError as exc:
                raise fail(str(exc), at=("connections",), sep=": ") from None
            for comp in (c.src, c.dst):
                if comp not in ("reference", "plant", "controller"):
                    raise fail(
                        f"{text!r} names component {comp!r}; use reference, plant or controller",
                        at=("connections",),
                        sep=": ",
                    )
        return self

    @property
    def windows(self) -> dict[str, tuple[float, float]]:
        """The metric windows, ``{name: (start, end)}`` in s."""
        return self.metrics.windows

    @property
    def cartesian(self) -> bool:
        """Whether the runs report the Cartesian tip error."""
        return self.metrics.cartesian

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


def experiment_from_dict(data: dict[str, Any], source: str = "") -> Experiment:
    """Validate a parsed experiment table (errors name the key and ``source``)."""
    return load_record(Experiment, data, source, what="experiment")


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
    data = dataclasses.asdict(exp)
    data.pop("source")
    data.pop("include")
    data["claims"] = [c.to_dict() for c in exp.claims]
    data["metrics"]["windows"] = {k: list(w) for k, w in exp.windows.items()}
    for key in ("connections", "controllers", "record"):
        data[key] = list(data[key])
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
