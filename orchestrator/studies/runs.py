"""Run experiments: build/locate the FMUs, co-simulate every controller run,
compute the papers' metrics, check the claims and write the results.

``vargain run EXPERIMENT --out DIR`` writes

* ``DIR/summary.json`` — experiment, robot, step_size, stop_time and, per
  controller run, ``l2`` (rad), ``l2_per_joint``, ``l2_windows``,
  ``max_abs_tau`` (N m), ``saturated``, ``kp_range``/``kv_range``,
  ``completed`` and ``error``; plus the claims with their verdicts;
* ``DIR/<run>.csv`` — every recorded signal, time first, header
  ``name [unit]``, plus the tracking errors ``error.q[i]``;
* PNG figures and ``DIR/report.md`` (:mod:`orchestrator.report`).

Results are written even when a run fails: the CSV then stops at the fault and
``summary.json`` carries the diagnosis.
"""

from __future__ import annotations

import json
import math
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from orchestrator.experiments import PRINTED_QUANTITIES, Experiment, load_experiment
from orchestrator.master import Component, SimulationResult, System, SystemSpec, connections_from
from orchestrator.metrics import l2_norm, l2_per_joint, value_range
from vargain.errors import ConfigurationError, OutputError

TAU_MAX = {"cicese2": (150.0, 15.0), "rotradi3": (50.0, 150.0, 15.0)}


@dataclass
class RunOutcome:
    """A finished (or failed) controller run and its metrics."""

    name: str
    label: str
    result: SimulationResult
    metrics: dict[str, Any]


def resolve_fmu(name: str, fmu_dir: Path) -> Path:
    """Path of an FMU given by build name (built on demand) or by file path."""
    if name.endswith(".fmu"):
        path = Path(name)
        if not path.is_file():
            raise ConfigurationError(f"FMU file {path} does not exist")
        return path
    from vargain.build import build_all, spec_by_name

    try:
        spec_by_name(name)
    except KeyError as exc:
        raise ConfigurationError(str(exc.args[0])) from None
    return build_all(Path(fmu_dir), [name])[0]


def system_spec(
    exp: Experiment,
    run_name: str,
    fmu_dir: Path,
    *,
    mode: str | None = None,
    overrides: dict[str, dict[str, Any]] | None = None,
) -> SystemSpec:
    """The co-simulation system of one controller run of ``exp``."""
    run = exp.controller(run_name)
    overrides = overrides or {}
    assert exp.reference is not None and exp.plant is not None
    ref_params = {**exp.reference.parameters, **overrides.get("reference", {})}
    plant_params = {**exp.plant.parameters, **run.plant_parameters, **overrides.get("plant", {})}
    ctrl_params = {**run.parameters, **overrides.get("controller", {})}
    components = (
        Component("reference", resolve_fmu(exp.reference.fmu, fmu_dir), ref_params),
        Component("plant", resolve_fmu(exp.plant.fmu, fmu_dir), plant_params),
        Component("controller", resolve_fmu(run.fmu, fmu_dir), ctrl_params),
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


def tracking_error(exp: Experiment, result: SimulationResult) -> np.ndarray:
    """q̃ = qd − q (rad), shape (N+1, n)."""
    n = exp.n
    return result.signal("reference", "qd", n) - result.signal("plant", "q", n)


def cartesian_error(exp: Experiment, result: SimulationResult) -> np.ndarray:
    """Tip position error in the shoulder/elbow plane (m), shape (N+1, 2)."""
    from reference_fmu.references import planar_fk

    qd = result.signal("reference", "qd", exp.n)
    q = result.signal("plant", "q", exp.n)
    pd = np.array([planar_fk(a[1], a[2]) for a in qd])
    pa = np.array([planar_fk(a[1], a[2]) for a in q])
    return pd - pa


def run_metrics(exp: Experiment, result: SimulationResult) -> dict[str, Any]:
    """The summary.json entry of one run."""
    n = exp.n
    t = result.time
    out: dict[str, Any] = {
        "completed": result.completed,
        "error": result.error,
        "steps": max(len(t) - 1, 0),
        "wall_time_s": result.wall_time,
    }
    if len(t) < 2:
        return out
    e = tracking_error(exp, result)
    out["l2"] = l2_norm(t, e)
    out["l2_per_joint"] = l2_per_joint(t, e)
    out["l2_windows"] = {
        name: {"l2": l2_norm(t, e, w), "l2_per_joint": l2_per_joint(t, e, w), "window": list(w)}
        for name, w in exp.windows.items()
    }
    tau = result.signal("controller", "tau", n)
    limits = np.asarray(TAU_MAX[exp.robot])
    out["max_abs_tau"] = [float(x) for x in np.max(np.abs(tau), axis=0)]
    out["saturated"] = bool(np.any(np.abs(tau) > limits + 1e-12))
    out["saturated_fraction"] = float(np.mean(np.any(np.abs(tau) > limits + 1e-12, axis=1)))
    for gain in ("kp", "kv"):
        name = f"controller.{gain}[1]"
        if name in result.names:
            g = result.signal("controller", gain, n)
            out[f"{gain}_range"] = value_range(g)
            out[f"{gain}_initial"] = [float(x) for x in g[0]]  # gain at t0 (first sample)
            out[f"{gain}_final"] = [float(x) for x in g[-1]]  # gain at the stop time
    out["final_error"] = [float(x) for x in e[-1]]
    if exp.cartesian:
        ce = cartesian_error(exp, result)
        out["cartesian_l2"] = l2_norm(t, ce)
        out["cartesian_l2_windows"] = {name: l2_norm(t, ce, w) for name, w in exp.windows.items()}
        out["cartesian_max_error"] = float(np.max(np.linalg.norm(ce, axis=1)))
    return out


def _l2_of(metrics: dict[str, Any], window: str, per_joint: bool) -> Any:
    if window == "whole":
        return metrics["l2_per_joint"] if per_joint else metrics["l2"]
    w = metrics["l2_windows"][window]
    return w["l2_per_joint"] if per_joint else w["l2"]


def _quantity(runs: dict[str, dict[str, Any]], a: dict[str, Any]) -> np.ndarray:
    """Per-joint value of ``a["quantity"]`` for run ``a["run"]``."""
    q = a["quantity"]
    m = runs[a["run"]]
    if q == "kv_max":
        return np.array([r[1] for r in m["kv_range"]])
    if q == "l2_ratio":
        window = a.get("window", "whole")
        return np.asarray(_l2_of(m, window, True)) / np.asarray(
            _l2_of(runs[a["b"]], window, True)
        )
    if q not in PRINTED_QUANTITIES:
        raise ValueError(f"unknown quantity {q!r}")
    return np.asarray(m[q], dtype=float)


def _fmt(v: Any) -> str:
    return ", ".join(f"{x:.4g}" for x in np.atleast_1d(v))


def _evaluate(kind: str, a: dict[str, Any], runs: dict[str, dict[str, Any]]) -> dict[str, Any]:
    """Verdict of one claim: ``ok``, ``detail`` and, where they exist, ``printed``/``value``."""
    printed = value = ""
    if kind == "l2_less":
        window = a.get("window", "whole")
        others = [a["b"]] if "b" in a else list(a["runs"])
        la = _l2_of(runs[a["a"]], window, False)
        lbs = {r: _l2_of(runs[r], window, False) for r in others}
        quant = a.get("quantifier", "all")
        hits = [la < lb for lb in lbs.values()]
        ok = all(hits) if quant == "all" else any(hits)
        detail = f"L2 ({window}) {a['a']} = {la:.6g} rad vs " + ", ".join(
            f"{r} = {v:.6g} rad" for r, v in lbs.items()
        )
        if quant == "any":
            detail += " (smaller than at least one)"
        value = f"{la:.4g} rad"
    elif kind == "l2_ratio_below":
        window = a.get("window", "whole")
        per_joint = bool(a.get("per_joint", True))
        la = np.atleast_1d(_l2_of(runs[a["a"]], window, per_joint))
        lb = np.atleast_1d(_l2_of(runs[a["b"]], window, per_joint))
        ratio = la / lb
        ok = bool(np.all(ratio < float(a["ratio"])))
        value = ", ".join(f"{100 * r:.1f} %" for r in ratio)
        printed = f"< {100 * float(a['ratio']):.4g} %"
        detail = f"{a['a']}/{a['b']} L2 ratio ({window}{', per joint' if per_joint else ''}) = {value}"
    elif kind == "l2_largest":
        window = a.get("window", "whole")
        la = _l2_of(runs[a["a"]], window, False)
        lbs = {r: _l2_of(runs[r], window, False) for r in a["runs"]}
        ok = all(la > lb for lb in lbs.values())
        detail = f"L2 ({window}) {a['a']} = {la:.6g} rad vs " + ", ".join(
            f"{r} = {v:.6g} rad" for r, v in lbs.items()
        )
        value = f"{la:.4g} rad, rank {1 + sum(lb > la for lb in lbs.values())} of {1 + len(lbs)}"
        printed = "largest"
    elif kind == "printed_values":
        got = _quantity(runs, a)
        want = np.asarray(a["printed"], dtype=float)
        tol = np.broadcast_to(np.asarray(a["tol"], dtype=float), want.shape)
        dev = got - want
        ok = bool(np.all(np.abs(dev) <= tol))
        printed = _fmt(want)
        value = _fmt(got)
        rel = [f"{100 * d / w:+.1f} %" if w else f"{d:+.3g}" for d, w in zip(dev, want, strict=True)]
        detail = (
            f"{a['quantity']} of {a['run']}: {value} vs printed {printed} "
            f"(deviation {', '.join(rel)}; tolerance ±{_fmt(tol)})"
        )
    elif kind == "gains_within":
        m = runs[a["run"]]
        ok = True
        parts = []
        for gain in ("kp", "kv"):
            if gain in a:
                lo, hi = a[gain]
                rng = m[f"{gain}_range"]
                inside = all(lo - 1e-9 <= r[0] and r[1] <= hi + 1e-9 for r in rng)
                ok = ok and inside
                parts.append(
                    f"{gain} ranges {[[round(x, 4) for x in r] for r in rng]} in [{lo}, {hi}]"
                )
        detail = "; ".join(parts)
    elif kind == "gain_max_above":
        m = runs[a["run"]]
        gain = a.get("gain", "kp")
        highs = [r[1] for r in m[f"{gain}_range"]]
        ok = any(h > float(a["above"]) for h in highs)
        value = _fmt(highs)
        printed = f"> {a['above']:g} on some joint"
        detail = f"max {gain} of {a['run']} per joint = {value} (threshold {a['above']:g})"
    elif kind in ("max_tau_within", "max_tau_exceeds"):
        limits = np.asarray(a["limits"], dtype=float)
        worst = {r: runs[r]["max_abs_tau"] for r in a["runs"]}
        within = {r: bool(np.all(np.asarray(v) <= limits + 1e-9)) for r, v in worst.items()}
        ok = all(within.values()) if kind == "max_tau_within" else not any(within.values())
        value = "; ".join(f"{r}: {_fmt(v)}" for r, v in worst.items())
        printed = ("≤ " if kind == "max_tau_within" else "> ") + _fmt(limits) + " N m"
        detail = f"max |tau| [N m] {value}"
    elif kind == "cartesian_l2_less":
        ratio = float(a.get("ratio", 1.0))
        la = runs[a["a"]]["cartesian_l2"]
        lbs = {r: runs[r]["cartesian_l2"] for r in a["runs"]}
        ok = all(la < ratio * lb for lb in lbs.values())
        value = ", ".join(f"{100 * la / v:.1f} % of {r}" for r, v in lbs.items())
        printed = f"< {100 * ratio:.4g} %" if ratio != 1.0 else "less"
        detail = f"Cartesian L2 {a['a']} = {la:.4g} m vs " + ", ".join(
            f"{r} = {v:.4g} m" for r, v in lbs.items()
        )
    elif kind == "completed":
        ok = all(m.get("completed", False) for m in runs.values())
        detail = ""
    else:  # pragma: no cover - validated at load time
        raise ValueError(f"unknown claim kind {kind!r}")
    return {"ok": bool(ok), "detail": detail, "printed": printed, "value": value}


def check_claims(exp: Experiment, runs: dict[str, dict[str, Any]]) -> list[dict[str, Any]]:
    """Evaluate every claim of ``exp`` against the run metrics.

    Each verdict carries ``status``: ``"reproduced"``, ``"not reproduced"`` or,
    for a claim the TOML marks ``by_construction`` (it holds for every state of
    the shipped code, so the simulation cannot contradict it),
    ``"holds by construction"`` -- such a claim is reported, but it is not
    evidence for the paper.  A by-construction claim whose check fails is
    ``"not reproduced"`` (a bug in the construction).
    """
    verdicts = []
    for claim in exp.claims:
        a = claim.args
        try:
            v = _evaluate(claim.kind, a, runs)
        except (KeyError, TypeError, ValueError, IndexError) as exc:
            v = {"ok": False, "detail": f"could not be evaluated: {exc!r}", "printed": "", "value": ""}
        ok = v["ok"]
        construction = a.get("by_construction", "")
        status = (
            ("holds by construction" if construction else "reproduced") if ok else "not reproduced"
        )
        verdicts.append(
            {
                "kind": claim.kind,
                "text": claim.text,
                "reproduced": bool(ok),
                "status": status,
                "detail": v["detail"],
                "printed": v["printed"],
                "value": v["value"],
                "tolerance": a.get("tolerance", ""),
                "note": a.get("note", ""),
                "by_construction": construction,
            }
        )
    return verdicts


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
        from orchestrator.progress import Progress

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
) -> dict[str, Any]:
    """Run every controller of ``exp``, write the outputs, return the summary."""
    if exp.include:
        return {
            "experiment": exp.name,
            "includes": {
                name: run_experiment(
                    load_experiment(name),
                    out_dir / name,
                    fmu_dir=fmu_dir,
                    mode=mode,
                    stop_time=stop_time,
                    plots=plots,
                    quiet=quiet,
                )
                for name in exp.include
            },
        }
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ConfigurationError(f"cannot create output folder {out_dir}: {exc}") from None
    _check_writable(out_dir)
    stop = exp.stop_time if stop_time is None else float(stop_time)
    if not (math.isfinite(stop) and stop > 0):
        raise ConfigurationError(f"stop_time must be finite and > 0; got {stop_time!r}")
    outcomes: list[RunOutcome] = []
    specs = {run.name: system_spec(exp, run.name, fmu_dir, mode=mode) for run in exp.controllers}
    summary: dict[str, Any] = {
        "experiment": exp.name,
        "description": exp.description,
        "robot": exp.robot,
        "step_size": exp.step_size,
        "stop_time": stop,
        "mode": mode or exp.mode,
        "runs": {},
    }
    for run in exp.controllers:
        progress = _Progress(f"{exp.name}: {run.name}", stop, quiet)
        try:
            with System(specs[run.name]) as system:
                result = system.run(stop, progress=progress)
        finally:
            progress.close()
        metrics = run_metrics(exp, result)
        metrics["label"] = run.label
        summary["runs"][run.name] = metrics
        with _writing(out_dir / f"{run.name}.csv", summary):
            write_csv(out_dir / f"{run.name}.csv", exp, result)
        outcomes.append(RunOutcome(run.name, run.label, result, metrics))
        with _writing(out_dir / "summary.json", summary):
            _write_json(out_dir / "summary.json", summary)
    complete = all(o.metrics["completed"] for o in outcomes)
    summary["claims"] = check_claims(exp, summary["runs"]) if complete else []
    with _writing(out_dir / "summary.json", summary):
        _write_json(out_dir / "summary.json", summary)
    if plots:
        from orchestrator.report import write_figures_and_report

        with _writing(out_dir / "figures and report.md", summary):
            write_figures_and_report(exp, outcomes, summary, out_dir)
    return summary


@contextmanager
def _writing(path: Path, summary: dict[str, Any]) -> Iterator[None]:
    """Turn an OSError while writing ``path`` into an OutputError naming it."""
    try:
        yield
    except OSError as exc:
        done = ", ".join(summary["runs"]) or "none"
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
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(data, indent=2, allow_nan=True))
    tmp.replace(path)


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
    from orchestrator.ssp import load_ssp_as_spec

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
