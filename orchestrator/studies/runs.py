"""Run experiments: build/locate the FMUs, co-simulate every controller run,
compute the papers' metrics, check the claims and write the results.

``vargain run EXPERIMENT --out DIR`` writes

* ``DIR/summary.json`` — experiment, robot, step_size, stop_time and, per
  controller run, ``l2`` (rad), ``l2_per_joint``, ``l2_windows``,
  ``max_abs_tau`` (N m), ``saturated``, ``kp_range``/``kv_range``,
  ``completed`` and ``error``; plus the claims with their verdicts;
* ``DIR/<run>.csv`` — every recorded signal, time first, header
  ``name [unit]``, plus the tracking errors ``error.q[i]``;
* PNG figures and ``DIR/report.md`` (:mod:`orchestrator.studies.report`).

Results are written even when a run fails: the CSV then stops at the fault and
``summary.json`` carries the diagnosis.

``summary.json`` is written (atomically: a new file renamed over the old one) before
the first run and after each one, with ``"status": "incomplete"``, the process's
``pid`` and the ``pending`` runs; only when every output is written does it say
``"status": "complete"`` (without ``pid``: a complete summary depends on the inputs only).  A process killed on the way (SIGKILL runs no code) thus
leaves a summary with the finished runs and ``"incomplete"``; an exception or
Ctrl-C leaves ``"failed"`` or ``"interrupted"`` with the ``error``.  An experiment
that includes others (``paper``) writes its own ``summary.json`` the same way, with
each included experiment's summary under ``includes``.
"""

from __future__ import annotations

import json
import math
import os
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from orchestrator.engine.master import (
    Component,
    SimulationResult,
    System,
    SystemSpec,
    connections_from,
)
from orchestrator.studies.certificates import measured_errors, run_certificate
from orchestrator.studies.claims import check_claims
from orchestrator.studies.experiments import Experiment, load_experiment
from orchestrator.studies.metrics import l2_norm, l2_per_joint, run_metrics, tracking_error
from orchestrator.studies.parameters import complete
from vargain.errors import ConfigurationError, OutputError


@dataclass
class RunOutcome:
    """A finished (or failed) controller run and its metrics."""

    name: str
    label: str
    result: SimulationResult
    metrics: dict[str, Any]


#: The two kinds of FMU ``vargain build`` makes (docs/standalone.md).
FMU_KINDS: tuple[str, ...] = ("pythonfmu", "standalone")


def resolve_fmu(name: str, fmu_dir: Path, fmu_kind: str = "pythonfmu") -> Path:
    """Path of an FMU given by build name (built on demand) or by file path.

    With ``fmu_kind="standalone"`` a build name that has a standalone FMU
    resolves to it (``fmu_dir/standalone/NAME.fmu``); the others stay pythonfmu.

    Raises
    ------
    ConfigurationError
        ``fmu_kind`` not one of :data:`FMU_KINDS`, an unknown build name or a
        missing file.
    """
    if fmu_kind not in FMU_KINDS:
        raise ConfigurationError(f"fmu_kind must be pythonfmu or standalone; got {fmu_kind!r}")
    if name.endswith(".fmu"):
        path = Path(name)
        if not path.is_file():
            raise ConfigurationError(f"FMU file {path} does not exist")
        return path
    from orchestrator.fmu_build import build_all, spec_by_name

    try:
        spec_by_name(name)
    except KeyError as exc:
        raise ConfigurationError(str(exc.args[0])) from None
    if fmu_kind == "standalone":
        from orchestrator.fmu_build.standalone import MODELS, build_all_standalone

        if name in MODELS:
            return build_all_standalone(Path(fmu_dir), [name])[0]
    return build_all(Path(fmu_dir), [name])[0]


def system_spec(
    exp: Experiment,
    run_name: str,
    fmu_dir: Path,
    *,
    mode: str | None = None,
    overrides: dict[str, dict[str, Any]] | None = None,
    fmu_kind: str = "pythonfmu",
) -> SystemSpec:
    """The co-simulation system of one controller run of ``exp`` (FMUs of ``fmu_kind``)."""
    run = exp.controller(run_name)
    overrides = overrides or {}
    assert exp.reference is not None and exp.plant is not None
    ref_params = {**exp.reference.parameters, **overrides.get("reference", {})}
    plant_params = {**exp.plant.parameters, **run.plant_parameters, **overrides.get("plant", {})}
    # derived parameters (scale_kp = 2/k_pu, ...) unless set: orchestrator.studies.parameters
    ctrl_params = complete(run.fmu, {**run.parameters, **overrides.get("controller", {})})
    components = (
        Component("reference", resolve_fmu(exp.reference.fmu, fmu_dir, fmu_kind), ref_params),
        Component("plant", resolve_fmu(exp.plant.fmu, fmu_dir, fmu_kind), plant_params),
        Component("controller", resolve_fmu(run.fmu, fmu_dir, fmu_kind), ctrl_params),
    )
    record: list[str] = []
    for r in exp.record:
        record += [r.replace("[*]", f"[{i + 1}]") for i in range(exp.n)] if "[*]" in r else [r]
    return SystemSpec(
        components=components,
        connections=connections_from(exp.expanded_connections()),
        step_size=exp.step_size,
        mode=mode or exp.mode,
        record=tuple(record),
    )


def write_csv(path: Path, exp: Experiment, result: SimulationResult) -> None:
    """All recorded signals plus the tracking errors, time first, with units."""
    names = ["time"] + result.names
    units = ["s"] + result.units
    cols = [result.time[:, None], result.values]
    if len(result.time) and "reference.qd[1]" in result.names:
        e = tracking_error(exp, result)
        names += [f"error.q[{i + 1}]" for i in range(exp.n)]
        units += ["rad"] * exp.n
        cols.append(e)
    data = np.hstack(cols) if len(result.time) else np.empty((0, len(names)))
    header = ",".join(f"{n} [{u}]" if u else n for n, u in zip(names, units, strict=True))
    np.savetxt(path, data, delimiter=",", header=header, comments="", fmt="%.17g")


class _Progress:
    def __init__(self, label: str, total: float, quiet: bool) -> None:
        from orchestrator.engine.progress import Progress

        self.bar = None
        if not quiet:
            self.bar = Progress(
                label,
                round(total, 6),
                "s",
                bar_format="{desc:28s} {percentage:3.0f}%|{bar}| "
                "{n:.1f}/{total:.1f} s [{elapsed}<{remaining}]",
            )

    def __call__(self, t: float) -> None:
        if self.bar is not None:
            self.bar.set(round(t, 6))

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


def run_experiment(
    exp: Experiment,
    out_dir: Path,
    *,
    fmu_dir: Path = Path("fmus"),
    mode: str | None = None,
    stop_time: float | None = None,
    plots: bool = True,
    quiet: bool = True,
    fmu_kind: str = "pythonfmu",
) -> dict[str, Any]:
    """Run every controller of ``exp``, write the outputs, return the summary.

    ``fmu_kind="standalone"`` runs the standalone FMUs where they exist
    (:func:`resolve_fmu`).
    """
    if exp.include:
        _make_out_dir(out_dir)
        summary: dict[str, Any] = {"experiment": exp.name, "includes": {}}
        with _tracked(out_dir / "summary.json", summary, pending=list(exp.include)):
            for name in exp.include:
                summary["includes"][name] = run_experiment(
                    load_experiment(name),
                    out_dir / name,
                    fmu_dir=fmu_dir,
                    mode=mode,
                    stop_time=stop_time,
                    plots=plots,
                    quiet=quiet,
                    fmu_kind=fmu_kind,
                )
                _finished(out_dir / "summary.json", summary, name)
        return summary
    _make_out_dir(out_dir)
    stop = exp.stop_time if stop_time is None else float(stop_time)
    if not (math.isfinite(stop) and stop > 0):
        raise ConfigurationError(f"stop_time must be finite and > 0; got {stop_time!r}")
    outcomes: list[RunOutcome] = []
    specs = {
        run.name: system_spec(exp, run.name, fmu_dir, mode=mode, fmu_kind=fmu_kind)
        for run in exp.controllers
    }
    summary = {
        "experiment": exp.name,
        "description": exp.description,
        "robot": exp.robot,
        "step_size": exp.step_size,
        "stop_time": stop,
        "mode": mode or exp.mode,
        "runs": {},
    }
    path = out_dir / "summary.json"
    with _tracked(path, summary, pending=[run.name for run in exp.controllers]):
        for run in exp.controllers:
            progress = _Progress(f"{exp.name}: {run.name}", stop, quiet)
            try:
                with System(specs[run.name]) as system:
                    result = system.run(stop, progress=progress)
            finally:
                progress.close()
            metrics = run_metrics(exp, result)
            metrics["label"] = run.label
            if metrics["completed"]:  # the theory of the parameters this run simulated
                cert = run_certificate(exp, run.name, measured_errors(exp, result), metrics)
                if cert is not None:
                    summary.setdefault("certificates", {})[run.name] = cert
            summary["runs"][run.name] = metrics
            with _writing(out_dir / f"{run.name}.csv", summary):
                write_csv(out_dir / f"{run.name}.csv", exp, result)
            outcomes.append(RunOutcome(run.name, run.label, result, metrics))
            _finished(path, summary, run.name)
        complete = all(o.metrics["completed"] for o in outcomes)
        summary["claims"] = check_claims(exp, summary["runs"]) if complete else []
        with _writing(path, summary):
            _write_json(path, summary)
        if plots:
            from orchestrator.studies.report import write_figures_and_report

            with _writing(out_dir / "figures and report.md", summary):
                write_figures_and_report(exp, outcomes, summary, out_dir)
    return summary


def _make_out_dir(out_dir: Path) -> None:
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ConfigurationError(f"cannot create output folder {out_dir}: {exc}") from None
    _check_writable(out_dir)


@contextmanager
def _tracked(path: Path, summary: dict[str, Any], *, pending: list[str]) -> Iterator[None]:
    """``summary`` says ``incomplete`` in ``path`` from now until the block completes."""
    summary.update(status="incomplete", pid=os.getpid(), pending=list(pending))
    with _writing(path, summary):
        _write_json(path, summary)
    try:
        yield
    except BaseException as exc:
        summary["status"] = "interrupted" if isinstance(exc, KeyboardInterrupt) else "failed"
        summary["error"] = f"{type(exc).__name__}: {exc}"
        try:
            _write_json(path, summary)
        except OSError:
            pass  # the error being raised says more than this one
        raise
    summary.update(status="complete", pending=[])
    summary.pop("pid")  # an incomplete summary's only: which process was writing it
    with _writing(path, summary):
        _write_json(path, summary)


def _finished(path: Path, summary: dict[str, Any], name: str) -> None:
    summary["pending"].remove(name)
    with _writing(path, summary):
        _write_json(path, summary)


@contextmanager
def _writing(path: Path, summary: dict[str, Any]) -> Iterator[None]:
    """Turn an OSError while writing ``path`` into an OutputError naming it."""
    try:
        yield
    except OSError as exc:
        done = ", ".join(summary.get("runs") or summary.get("includes") or {}) or "none"
        raise OutputError(
            f"cannot write {path}: {exc.strerror or exc}; runs finished before: {done} "
            f"(files already written in {path.parent} are kept)"
        ) from None


def _check_writable(out_dir: Path) -> None:
    probe = out_dir / ".vargain_write_test"
    try:
        probe.write_text("ok")
        probe.unlink()
    except OSError as exc:
        raise ConfigurationError(f"output folder {out_dir} is not writable: {exc}") from None


def _write_json(path: Path, data: dict[str, Any]) -> None:
    """Write ``data`` to ``path`` atomically: a reader sees the old file or the new one."""
    text = json.dumps(data, indent=2, allow_nan=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.{os.urandom(4).hex()}.tmp")
    try:
        with open(tmp, "x") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def _failed_runs(summary: dict[str, Any]) -> list[str]:
    if "includes" in summary:
        return [f for s in summary["includes"].values() for f in _failed_runs(s)]
    return [
        f"{summary['experiment']}/{name}: {m['error']}"
        for name, m in summary["runs"].items()
        if not m["completed"]
    ]


def run_ssp(
    path: Path,
    out_dir: Path,
    *,
    mode: str | None = None,
    stop_time: float | None = None,
    quiet: bool = True,
) -> dict[str, Any]:
    """Run an SSP 1.0 package (e.g. from ``vargain export-ssp``) with our master.

    Writes ``DIR/<name>.csv`` (every connected signal) and ``DIR/summary.json``
    (``completed``, ``error`` and, when the package has the vargain component
    names ``reference``/``plant``/``controller``, the tracking-error L2 norm).
    """
    from orchestrator.engine.ssp import load_ssp_as_spec

    loaded = load_ssp_as_spec(path, mode=mode)
    stop = loaded.stop_time if stop_time is None else float(stop_time)
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ConfigurationError(f"cannot create output folder {out_dir}: {exc}") from None
    _check_writable(out_dir)
    progress = _Progress(f"{path.name}", stop, quiet)
    try:
        with System(loaded.spec) as system:
            result = system.run(stop, progress=progress)
    finally:
        progress.close()
    name = path.stem
    summary: dict[str, Any] = {
        "experiment": name,
        "ssp": str(path),
        "stop_time": stop,
        "step_size": loaded.spec.step_size,
        "mode": loaded.spec.mode,
        "runs": {name: {"completed": result.completed, "error": result.error}},
    }
    names = result.names
    joints = sum(1 for n in names if n.startswith("reference.qd["))
    if joints and f"plant.q[{joints}]" in names and len(result.time) > 1:
        e = result.signal("reference", "qd", joints) - result.signal("plant", "q", joints)
        summary["runs"][name]["l2"] = l2_norm(result.time, e)
        summary["runs"][name]["l2_per_joint"] = l2_per_joint(result.time, e)
    header = ",".join(
        f"{n} [{u}]" if u else n
        for n, u in zip(["time", *names], ["s", *result.units], strict=True)
    )
    data = (
        np.hstack([result.time[:, None], result.values])
        if len(result.time)
        else np.empty((0, len(names) + 1))
    )
    np.savetxt(
        out_dir / f"{name}.csv", data, delimiter=",", header=header, comments="", fmt="%.17g"
    )
    _write_json(out_dir / "summary.json", summary)
    return summary


def run_experiment_cli(args: Any) -> int:
    """``vargain run``."""
    if str(args.experiment).endswith(".ssp"):
        path = Path(args.experiment)
        if not path.is_file():
            raise ConfigurationError(f"SSP file {path} does not exist")
        out = Path(args.out) if args.out else Path("results") / path.stem
        summary = run_ssp(path, out, mode=args.mode, stop_time=args.stop_time, quiet=args.quiet)
        run = next(iter(summary["runs"].values()))
        print(f"results written to {out}/")
        if not run["completed"]:
            print(f"vargain: run failed: {run['error']}", file=sys.stderr)
            return 1
        return 0
    exp = load_experiment(args.experiment)
    out = Path(args.out) if args.out else Path("results") / exp.name
    summary = run_experiment(
        exp,
        out,
        fmu_dir=Path(args.fmus),
        mode=args.mode,
        stop_time=args.stop_time,
        plots=not args.no_plots,
        quiet=args.quiet,
        fmu_kind=getattr(args, "fmu_kind", "pythonfmu"),
    )
    failed = _failed_runs(summary)
    print(f"results written to {out}/")
    _print_summary(summary)
    if failed:
        for f in failed:
            print(f"vargain: run failed: {f}", file=sys.stderr)
        return 1
    return 0


def _print_summary(summary: dict[str, Any], indent: str = "") -> None:
    if "includes" in summary:
        for s in summary["includes"].values():
            _print_summary(s, indent)
        return
    print(f"{indent}{summary['experiment']} ({summary['robot']}, {summary['stop_time']} s):")
    for name, m in summary["runs"].items():
        if "l2" in m:
            joints = ", ".join(f"{x:.4g}" for x in m["l2_per_joint"])
            print(
                f"{indent}  {name:10s} L2 = {m['l2']:.5g} rad  (per joint {joints})"
                + ("" if m["completed"] else "  [FAILED]")
            )
    for c in summary.get("claims", []):
        mark = c.get("status", "reproduced" if c["reproduced"] else "not reproduced")
        mark = "NOT reproduced" if mark == "not reproduced" else mark
        print(f"{indent}  [{mark}] {c['text']}")
