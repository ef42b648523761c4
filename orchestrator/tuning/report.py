"""Outputs of a tuning study.

``DIR/best.toml`` — the best feasible parameters as a ``[[controllers]]``
table of the experiment (the run's own parameters with the tuned ones on
top), ready to paste into an experiment file; ``DIR/trials.parquet`` — every
trial; ``DIR/history.png``, ``DIR/importances.png``,
``DIR/best_vs_default.png``; ``DIR/best.json`` and ``DIR/report.md``.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from orchestrator.studies.experiments import Experiment
from orchestrator.tuning.constraints import constraint_labels, constraint_values, objective_value
from orchestrator.tuning.spec import TuneSpec
from orchestrator.tuning.study import (
    _optuna,
    best_feasible,
    replace_run_params,
    result_of,
    trial_table,
    write_trial_table,
)


# ---------------------------------------------------------------------- fragment
def fragment(spec: TuneSpec, params: dict[str, Any], header: str = "") -> str:
    """The run's ``[[controllers]]`` table with ``params`` applied, as TOML text.

    Tuned ``reference.*`` parameters (rare) follow as a commented
    ``[reference]`` hint: the reference is shared by every run.
    """
    import tomli_w

    exp = replace_run_params(spec.experiment, spec.run, params)
    c = exp.controller(spec.run)
    table: dict[str, Any] = {"name": c.name, "fmu": c.fmu, "label": c.label}
    if c.parameters:
        table["parameters"] = dict(c.parameters)
    if c.plant_parameters:
        table["plant_parameters"] = dict(c.plant_parameters)
    text = tomli_w.dumps({"controllers": [table]})
    lines = [f"# {line}" if line else "#" for line in header.splitlines()]
    ref = {t: v for t, v in params.items() if t.startswith("reference.")}
    if ref:
        lines.append("# tuned reference parameters (shared by every run):")
        lines += [f"#   {t.partition('.')[2]} = {v!r}" for t, v in ref.items()]
    return "\n".join(lines) + ("\n" if lines else "") + text


# ---------------------------------------------------------------------- simulations
def simulate_point(
    spec: TuneSpec, exp: Experiment, params: dict[str, Any], fmu_dir: Path
) -> tuple[Any, dict[str, Any]]:
    """Run the tuned run once with ``params`` (here, in this process); (result, flat row)."""
    from orchestrator.batch.results import flatten_metrics
    from orchestrator.engine.master import System
    from orchestrator.studies.metrics import run_metrics
    from orchestrator.studies.runs import system_spec

    overrides: dict[str, dict[str, Any]] = {}
    for target, value in params.items():
        comp, _, var = target.partition(".")
        overrides.setdefault(comp, {})[var] = value
    with System(system_spec(exp, spec.run, fmu_dir)) as system:
        result = system.run(spec.stop_time, parameters=overrides)
    row = flatten_metrics(run_metrics(exp, result))
    row.update(params)
    row["status"] = "ok" if result.completed else "failed"
    return result, row


def default_params(spec: TuneSpec, exp: Experiment, fmu_dir: Path) -> dict[str, Any]:
    """Today's values of the searched targets (experiment value, else the FMU start value)."""
    from fmpy import read_model_description

    from orchestrator.studies.runs import resolve_fmu

    run = exp.controller(spec.run)
    assert exp.reference is not None and exp.plant is not None
    given = {
        "controller": run.parameters,
        "plant": {**exp.plant.parameters, **run.plant_parameters},
        "reference": exp.reference.parameters,
    }
    fmus = {"controller": run.fmu, "plant": exp.plant.fmu, "reference": exp.reference.fmu}
    out: dict[str, Any] = {}
    for p in spec.parameters:
        if p.variable in given[p.component]:
            out[p.target] = given[p.component][p.variable]
            continue
        md = read_model_description(str(resolve_fmu(fmus[p.component], fmu_dir)), validate=False)
        v = next(v for v in md.modelVariables if v.name == p.variable)
        out[p.target] = int(v.start) if p.integer else float(v.start)
    return out


# ---------------------------------------------------------------------- figures
def _plt() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_history(spec: TuneSpec, table: list[dict[str, Any]], path: Path) -> None:
    """Objective per trial (feasible / infeasible / failed) and the best feasible so far."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(8, 4.2))
    feas = [(r["trial"], r["value"]) for r in table if r["status"] == "feasible"]
    infeas = [(r["trial"], r["value"]) for r in table if r["status"] == "infeasible"]
    failed = [r["trial"] for r in table if r["status"] == "failed"]
    if feas:
        ax.plot(*zip(*feas, strict=True), "o", ms=4, color="tab:blue", label="feasible")
    if infeas:
        ax.plot(*zip(*infeas, strict=True), "x", ms=5, color="tab:red", label="infeasible")
    best: list[tuple[int, float]] = []
    cur = math.inf if spec.direction == "minimize" else -math.inf
    for r in sorted(table, key=lambda r: r["trial"]):
        if r["status"] == "feasible":
            v = r["value"]
            cur = min(cur, v) if spec.direction == "minimize" else max(cur, v)
        if math.isfinite(cur):
            best.append((r["trial"], cur))
    if best:
        ax.step(*zip(*best, strict=True), where="post", color="k", label="best feasible so far")
    vals = [v for _, v in feas + infeas if v is not None and math.isfinite(v)]
    if vals and min(vals) > 0 and max(vals) / min(vals) > 20:
        ax.set_yscale("log")
    for t in failed:
        ax.axvline(t, color="0.8", lw=0.8, zorder=0)
    ax.set_xlabel("trial")
    ax.set_ylabel(spec.metric)
    title = f"tune {spec.name}: {len(table)} trials"
    if failed:
        title += f" ({len(failed)} failed: grey lines)"
    ax.set_title(title)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def importances(study: Any) -> dict[str, float]:
    """Optuna's parameter importances (its default evaluator); {} with too few trials."""
    optuna = _optuna()
    try:
        return dict(optuna.importance.get_param_importances(study))
    except (RuntimeError, ValueError, ZeroDivisionError):
        return {}


def plot_importances(imp: dict[str, float], path: Path, name: str) -> None:
    """Horizontal bar chart of the importances."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(7, 0.4 * max(len(imp), 3) + 1.2))
    if imp:
        names = list(imp)[::-1]
        ax.barh(names, [imp[n] for n in names], color="tab:blue")
        ax.set_xlabel("importance (Optuna, normalized)")
    else:
        ax.text(0.5, 0.5, "too few complete trials", ha="center", va="center")
    ax.set_title(f"tune {name}: parameter importances")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def plot_best_vs_default(
    spec: TuneSpec, exp: Experiment, best: Any, default: Any, path: Path
) -> None:
    """Tracking error and commanded torque per joint, best trial vs today's defaults."""
    from orchestrator.studies.metrics import tracking_error
    from orchestrator.studies.robots import torque_limits

    plt = _plt()
    n = exp.n
    runs = [
        (lab, r, st)
        for lab, r, st in (("default", default, "--"), ("best", best, "-"))
        if r is not None and len(r.time) >= 2
    ]
    gains = bool(runs) and all("controller.kp[1]" in r.names for _, r, _ in runs)
    gains = gains and all("controller.kv[1]" in r.names for _, r, _ in runs)
    rows = 4 if gains else 2
    fig, axes = plt.subplots(rows, n, figsize=(4.2 * n, 3.1 * rows), sharex=True, squeeze=False)
    for label, res, style in runs:
        e = tracking_error(exp, res)
        tau = res.signal("controller", "tau", n)
        for j in range(n):
            axes[0][j].plot(res.time, e[:, j], style, label=label)
            axes[1][j].plot(res.time, tau[:, j], style, label=label)
        if gains:
            kp = res.signal("controller", "kp", n)
            kv = res.signal("controller", "kv", n)
            for j in range(n):
                axes[2][j].plot(res.time, kp[:, j], style, label=label)
                axes[3][j].plot(res.time, kv[:, j], style, label=label)
    for j in range(n):
        lim = torque_limits(exp.robot)[j]
        for s in (1, -1):
            axes[1][j].axhline(s * lim, color="r", lw=0.8, ls=":")
        axes[0][j].set_title(f"joint {j + 1}")
        axes[0][j].set_ylabel("tracking error q̃ [rad]")
        axes[1][j].set_ylabel("commanded τ [N m]")
        if gains:
            axes[2][j].set_ylabel("k_p")
            axes[3][j].set_ylabel("k_v")
        axes[rows - 1][j].set_xlabel("time [s]")
        for i in range(rows):
            axes[i][j].grid(True, alpha=0.3)
        axes[0][j].legend(fontsize=8)
    fig.suptitle(f"tune {spec.name}: best trial vs current defaults (τ limits dotted)")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


# ---------------------------------------------------------------------- report
def _fmt(v: Any) -> str:
    if isinstance(v, bool) or v is None:
        return str(v)
    if isinstance(v, (int, np.integer)):
        return str(v)
    if isinstance(v, float):
        return f"{v:.6g}"
    return str(v)


def write_outputs(
    spec: TuneSpec, study: Any, out_dir: Path, *, fmu_dir: Path, simulate: bool = True
) -> dict[str, Any]:
    """Write the trial table, best.toml/json, figures and report.md; return a summary.

    With ``simulate`` the best point and the defaults are run once more here
    (for the best-vs-default figure and the default's metrics).
    """
    from orchestrator.tuning.study import validate_against_fmus

    out_dir = Path(out_dir)
    table = trial_table(study, spec)
    write_trial_table(out_dir, table)
    counts = {
        s: sum(1 for r in table if r["status"] == s)
        for s in ("feasible", "infeasible", "failed", "interrupted")
    }
    best = best_feasible(study, spec)
    exp = validate_against_fmus(spec, Path(fmu_dir))
    labels = constraint_labels(spec)
    summary: dict[str, Any] = {
        "name": spec.name,
        "experiment": spec.experiment.name,
        "run": spec.run,
        "objective": spec.metric,
        "direction": spec.direction,
        "trials": len(table),
        "counts": counts,
        "best": None,
        "default": None,
    }
    defaults = default_params(spec, exp, Path(fmu_dir))
    best_res = def_res = None
    def_row: dict[str, Any] | None = None
    if simulate:
        def_res, def_row = simulate_point(spec, exp, defaults, Path(fmu_dir))
        if best is not None:
            best_res, _ = simulate_point(spec, exp, dict(best.params), Path(fmu_dir))
    if def_row is not None:
        dcons = constraint_values(spec, def_row) if def_row["status"] == "ok" else []
        summary["default"] = {
            "params": defaults,
            "value": objective_value(spec, def_row),
            "constraints": dict(zip(labels, dcons, strict=False)),
            "feasible": all(c <= 0 for c in dcons) if dcons else None,
            "metrics": {k: v for k, v in def_row.items() if k not in defaults},
        }
    if best is not None:
        summary["best"] = {
            "trial": best.number,
            "params": dict(best.params),
            "value": best.value,
            "constraints": dict(
                zip(labels, result_of(best).get("constraints") or [], strict=False)
            ),
            "metrics": result_of(best).get("metrics") or {},
        }
        header = (
            f"vargain tune {spec.name}: best feasible trial #{best.number} of {len(table)}\n"
            f"{spec.metric} = {best.value:.6g} ({spec.direction}); experiment "
            f"{spec.experiment.name}, run {spec.run}, stop time {spec.stop_time:g} s\n"
            "paste into the experiment in place of its [[controllers]] entry (or rename it)"
        )
        (out_dir / "best.toml").write_text(fragment(spec, dict(best.params), header))
    imp = importances(study)
    summary["importances"] = imp
    (out_dir / "best.json").write_text(json.dumps(summary, indent=2, allow_nan=True, default=str))
    plot_history(spec, table, out_dir / "history.png")
    plot_importances(imp, out_dir / "importances.png", spec.name)
    if simulate:
        plot_best_vs_default(spec, exp, best_res, def_res, out_dir / "best_vs_default.png")
    _write_report(spec, summary, table, out_dir, simulate)
    return summary


def _write_report(
    spec: TuneSpec,
    summary: dict[str, Any],
    table: list[dict[str, Any]],
    out_dir: Path,
    simulate: bool,
) -> None:
    c = summary["counts"]
    lines = [f"# Tuning study {spec.name}", ""]
    if spec.description:
        lines += [spec.description, ""]
    lines += [
        f"Experiment `{spec.experiment.name}` ({spec.experiment.robot}), run `{spec.run}`, stop "
        f"time {spec.stop_time:g} s; objective: {spec.direction} `{spec.metric}`; sampler "
        f"`{spec.sampler}` (seed {spec.seed}).",
        "",
        f"{len(table)} trials: {c['feasible']} feasible, {c['infeasible']} infeasible, "
        f"{c['failed']} failed"
        + (f", {c['interrupted']} interrupted" if c["interrupted"] else "")
        + ".",
        "",
        "Search space:",
        "",
    ]
    for p in spec.parameters:
        extra = ", log" if p.log else ""
        extra += ", integer" if p.integer else ""
        extra += f", step {p.step:g}" if p.step else ""
        lines.append(f"- `{p.target}` in [{p.low:g}, {p.high:g}]{extra}")
    if spec.constraints:
        lines += ["", "Constraints (value <= 0 is satisfied; relative to the right-hand side):", ""]
        lines += [
            f"- `{con.expr}`" + (f" — {con.text}" if con.text else "") for con in spec.constraints
        ]
    best, default = summary["best"], summary["default"]
    lines += [""]
    if best is None:
        lines += ["**No feasible trial.**", ""]
    else:
        lines += [f"## Best feasible trial: #{best['trial']}", ""]
        lines += ["| parameter | default | best |", "|---|---|---|"]
        for t in spec.targets:
            d = default["params"].get(t) if default else None
            lines.append(f"| `{t}` | {_fmt(d)} | {_fmt(best['params'][t])} |")
        lines += ["", "| | default | best |", "|---|---|---|"]
        dv = default["value"] if default else None
        rel = ""
        if dv and isinstance(dv, float) and math.isfinite(dv) and dv != 0:
            rel = f" ({100 * (best['value'] - dv) / abs(dv):+.1f} %)"
        lines.append(f"| `{spec.metric}` | {_fmt(dv)} | {_fmt(best['value'])}{rel} |")
        for label, v in best["constraints"].items():
            dvc = default["constraints"].get(label) if default else None
            lines.append(f"| constraint `{label}` | {_fmt(dvc)} | {_fmt(v)} |")
        m = best["metrics"]
        dm = default["metrics"] if default else {}
        for k in ("l2", "l2_transient", "l2_steady", "saturated"):
            if k in m and f"`{k}`" != f"`{spec.metric}`":
                lines.append(f"| `{k}` | {_fmt(dm.get(k))} | {_fmt(m.get(k))} |")
        for k in sorted(m):
            if k.startswith(("max_abs_tau_", "kp_final_", "kv_final_")):
                unit = " [N m]" if k.startswith("max_abs_tau_") else ""
                lines.append(f"| `{k}`{unit} | {_fmt(dm.get(k))} | {_fmt(m.get(k))} |")
        if default and default.get("feasible") is False:
            lines += ["", "The current defaults violate the constraints."]
        lines += [
            "",
            "Fragment for the experiment (`best.toml`):",
            "",
            "```toml",
            (out_dir / "best.toml").read_text().rstrip(),
            "```",
            "",
        ]
    imp = summary.get("importances") or {}
    if imp:
        lines += ["Parameter importances (Optuna's default evaluator):", ""]
        lines += [f"- `{k}`: {v:.3f}" for k, v in imp.items()]
        lines.append("")
    failed = [r for r in table if r["status"] == "failed"]
    if failed:
        lines += [f"{len(failed)} failed trial(s):", ""]
        lines += [f"- #{r['trial']}: {r.get('error')}" for r in failed[:10]]
        lines.append("")
    lines += ["![history](history.png)", "", "![importances](importances.png)", ""]
    if simulate:
        lines += ["![best vs default](best_vs_default.png)", ""]
    (out_dir / "report.md").write_text("\n".join(lines))
