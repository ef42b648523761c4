"""Sweep results: rows, parquet/CSV tables, summary and ``report.md``.

Results: ``DIR/rows.jsonl`` gets one JSON line per finished run (flushed and
fsynced at once), ``DIR/results.parquet`` (and ``results.csv``) is rewritten
from it periodically and at the end, ``DIR/sweep.json`` holds the spec and its
hash.  Rerunning the same command resumes: run ids already recorded are
skipped; a different spec in the same folder is an error.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from orchestrator.batch.spec import SweepSpec, points


# ---------------------------------------------------------------------- metrics
def flatten_metrics(metrics: dict[str, Any]) -> dict[str, Any]:
    """Flatten a :func:`~orchestrator.studies.metrics.run_metrics` entry into scalar columns.

    ``l2_per_joint`` → ``l2_per_joint_1..n``; ``l2_windows[w]`` → ``l2_<w>``
    and ``l2_<w>_joint_i``; ``max_abs_tau`` → ``max_abs_tau_i``;
    ``kp_range``/``kv_range`` → ``kp_range_min_i``/``kp_range_max_i``; other
    lists → ``<key>_i``; ``cartesian_l2_windows[w]`` → ``cartesian_l2_<w>``.
    """
    out: dict[str, Any] = {}
    for key, value in metrics.items():
        if key == "l2_windows":
            for w, d in value.items():
                out[f"l2_{w}"] = d["l2"]
                for i, x in enumerate(d["l2_per_joint"]):
                    out[f"l2_{w}_joint_{i + 1}"] = x
        elif key == "cartesian_l2_windows":
            for w, x in value.items():
                out[f"cartesian_l2_{w}"] = x
        elif key.endswith("_range") and isinstance(value, list):
            for i, (lo, hi) in enumerate(value):
                out[f"{key}_min_{i + 1}"] = lo
                out[f"{key}_max_{i + 1}"] = hi
        elif isinstance(value, list):
            for i, x in enumerate(value):
                out[f"{key}_{i + 1}"] = x
        else:
            out[key] = value
    return out


# ---------------------------------------------------------------------- result files
def read_rows(path: Path) -> list[dict[str, Any]]:
    """Rows of ``rows.jsonl`` (last one per run id); a torn last line is dropped and cut off."""
    if not path.is_file():
        return []
    data = path.read_bytes()
    if data and not data.endswith(b"\n"):
        cut = data.rfind(b"\n") + 1
        with open(path, "r+b") as fh:
            fh.truncate(cut)
        data = data[:cut]
    rows: dict[str, dict[str, Any]] = {}
    for line in data.decode("utf-8").splitlines():
        if not line.strip():
            continue
        try:
            row = json.loads(line)
        except json.JSONDecodeError:
            continue
        rows[row["run_id"]] = row
    return list(rows.values())


def _append_row(path: Path, row: dict[str, Any]) -> None:
    with open(path, "a") as fh:
        fh.write(json.dumps(row, allow_nan=True) + "\n")
        fh.flush()
        os.fsync(fh.fileno())


def _columns(rows: Sequence[dict[str, Any]], targets: Sequence[str]) -> list[str]:
    first = ["run_id", "point", "run", *targets, "status", "error", "completed"]
    rest: list[str] = []
    seen = set(first)
    for r in rows:
        for k in r:
            if k not in seen:
                seen.add(k)
                rest.append(k)
    return first + rest


def write_tables(
    out_dir: Path, rows: Sequence[dict[str, Any]], targets: Sequence[str], *, csv: bool = False
) -> list[dict[str, Any]]:
    """Write ``results.parquet`` (and ``results.csv``) atomically; return the table.

    Rows are sorted by run id; every row has every column (missing → None).
    """
    import pyarrow as pa
    import pyarrow.parquet as pq

    cols = _columns(rows, targets)
    table = [{c: r.get(c) for c in cols} for r in sorted(rows, key=lambda r: r["run_id"])]
    arrays = {}
    for c in cols:
        vals = [r[c] for r in table]
        try:
            arrays[c] = pa.array(vals)
        except (pa.ArrowInvalid, pa.ArrowTypeError):
            arrays[c] = pa.array([None if v is None else str(v) for v in vals], pa.string())
    tmp = out_dir / "results.parquet.tmp"
    pq.write_table(pa.table(arrays), tmp)
    tmp.replace(out_dir / "results.parquet")
    if csv:
        import csv as _csv

        tmpc = out_dir / "results.csv.tmp"
        with open(tmpc, "w", newline="") as fh:
            w = _csv.DictWriter(fh, fieldnames=cols)
            w.writeheader()
            for r in table:
                w.writerow({k: ("" if v is None else v) for k, v in r.items()})
        tmpc.replace(out_dir / "results.csv")
    return table


def read_results(out_dir: Path) -> list[dict[str, Any]]:
    """The rows of ``DIR/results.parquet`` as a list of dicts."""
    import pyarrow.parquet as pq

    return pq.read_table(Path(out_dir) / "results.parquet").to_pylist()


# ---------------------------------------------------------------------- report
def summarize(spec: SweepSpec, table: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """Per-run L2 statistics and pairwise wins of the first run over the others.

    Returns
    -------
    dict
        ``runs``: per controller run ``n``, ``ok``, ``median``, ``max``,
        ``min`` (L2, rad); ``pairs``: per other run ``compared`` (points where
        both completed), ``wins`` (first run's L2 strictly smaller), ``losses``.
    """
    stats: dict[str, Any] = {}
    by_point: dict[int, dict[str, float]] = {}
    for run in spec.runs:
        rs = [r for r in table if r["run"] == run]
        l2 = [
            float(r["l2"])
            for r in rs
            if r.get("status") == "ok" and r.get("l2") is not None and math.isfinite(r["l2"])
        ]
        stats[run] = {
            "n": len(rs),
            "ok": len(l2),
            "median": float(np.median(l2)) if l2 else math.nan,
            "max": float(np.max(l2)) if l2 else math.nan,
            "min": float(np.min(l2)) if l2 else math.nan,
        }
        for r in rs:
            if r.get("status") == "ok" and r.get("l2") is not None:
                by_point.setdefault(int(r["point"]), {})[run] = float(r["l2"])
    pairs: dict[str, Any] = {}
    a = spec.runs[0]
    for b in spec.runs[1:]:
        both = [(p[a], p[b]) for p in by_point.values() if a in p and b in p]
        wins = sum(1 for x, y in both if x < y)
        ratios = [x / y for x, y in both if y > 0]
        pairs[b] = {
            "compared": len(both),
            "wins": wins,
            "losses": len(both) - wins,
            "max_ratio": float(max(ratios)) if ratios else math.nan,
            "median_ratio": float(np.median(ratios)) if ratios else math.nan,
        }
    return {"runs": stats, "pairs": pairs, "n_points": len(points(spec))}


def write_report(spec: SweepSpec, table: Sequence[dict[str, Any]], out_dir: Path) -> dict[str, Any]:
    """Write ``DIR/l2_distribution.png`` and ``DIR/report.md``; return :func:`summarize`."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out_dir = Path(out_dir)
    summary = summarize(spec, table)
    labels = {c.name: c.label or c.name for c in spec.experiment.controllers}
    ok = [r for r in table if r.get("status") == "ok" and r.get("l2") is not None]
    first = spec.parameters[0]
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2))
    data = [[float(r["l2"]) for r in ok if r["run"] == run] for run in spec.runs]
    ax = axes[0]
    if any(data):
        ax.boxplot([d if d else [math.nan] for d in data], showmeans=True)
        ax.set_xticks(range(1, len(spec.runs) + 1), [labels.get(r, r) for r in spec.runs])
    ax.set_ylabel("L2 norm of the tracking error [rad]")
    ax.set_title(f"{spec.name}: L2 over {summary['n_points']} parameter points")
    ax.grid(True, alpha=0.3)
    ax = axes[1]
    numeric = first.kind != "values" or all(
        isinstance(v, (int, float)) and not isinstance(v, bool) for v in first.values or ()
    )
    if numeric:
        for run in spec.runs:
            groups: dict[float, list[float]] = {}
            for r in ok:
                if r["run"] == run and r.get(first.target) is not None:
                    groups.setdefault(float(r[first.target]), []).append(float(r["l2"]))
            xs = sorted(groups)
            if not xs:
                continue
            med = [float(np.median(groups[x])) for x in xs]
            lo = [min(groups[x]) for x in xs]
            hi = [max(groups[x]) for x in xs]
            (line,) = ax.plot(xs, med, "o-", label=f"{labels.get(run, run)} (median)")
            ax.fill_between(xs, lo, hi, color=line.get_color(), alpha=0.2)
        ax.set_xlabel(first.target)
        ax.set_ylabel("L2 [rad] (median, min–max band)")
        ax.set_title(f"L2 vs {first.target}")
        ax.legend(fontsize=8)
        ax.grid(True, alpha=0.3)
    fig.tight_layout()
    fig.savefig(out_dir / "l2_distribution.png", dpi=120)
    plt.close(fig)

    lines = [f"# Sweep {spec.name}", ""]
    if spec.description:
        lines += [spec.description, ""]
    lines += [
        f"Experiment `{spec.experiment.name}` ({spec.experiment.robot}), runs "
        f"{', '.join(spec.runs)}, stop time {spec.stop_time:g} s, mode `{spec.mode}`, "
        f"{summary['n_points']} parameter points, {len(table)} runs recorded.",
        "",
        "Varied parameters:",
        "",
    ]
    for p in spec.parameters:
        vals = p.grid_values() if p.kind != "distribution" else None
        what = (
            ", ".join(f"{v:g}" if isinstance(v, float) else str(v) for v in vals)
            if vals is not None
            else f"{p.distribution}"
            + (
                f"({p.low:g}, {p.high:g})"
                if p.distribution == "uniform"
                else f"({p.mean:g}, {p.std:g})"
            )
        )
        lines.append(f"- `{p.target}`: {what}")
    lines += [
        "",
        "| run | runs ok | median L2 [rad] | min L2 [rad] | max L2 [rad] |",
        "|---|---|---|---|---|",
    ]
    for run, s in summary["runs"].items():
        lines.append(
            f"| {labels.get(run, run)} | {s['ok']}/{s['n']} | {s['median']:.5g} | "
            f"{s['min']:.5g} | {s['max']:.5g} |"
        )
    lines.append("")
    a = spec.runs[0]
    for b, pr in summary["pairs"].items():
        lines.append(
            f"**{labels.get(a, a)}** has the smaller L2 than **{labels.get(b, b)}** at "
            f"{pr['wins']} of {pr['compared']} points where both completed "
            f"(L2 ratio {a}/{b}: median {100 * pr['median_ratio']:.1f} %, worst "
            f"{100 * pr['max_ratio']:.1f} %)."
        )
        lines.append("")
    failed = [r for r in table if r.get("status") != "ok"]
    if failed:
        lines += [f"{len(failed)} run(s) failed:", ""]
        lines += [f"- `{r['run_id']}`: {r.get('error')}" for r in failed[:20]]
        lines.append("")
    if spec.claim:
        lines += ["## Claim", "", f"> {spec.claim}", ""]
        verdicts = []
        for b, pr in summary["pairs"].items():
            complete = pr["compared"] == summary["n_points"]
            holds = complete and pr["wins"] == pr["compared"] and pr["compared"] > 0
            verdicts.append(holds)
            if holds:
                lines.append(
                    f"**Holds**: {a} beats {b} at every one of the {pr['compared']} points."
                )
            elif not complete:
                lines.append(
                    f"**Not established**: only {pr['compared']} of {summary['n_points']} points "
                    f"have both runs completed; {a} wins {pr['wins']} of them."
                )
            else:
                lines.append(
                    f"**Does not hold** everywhere: {a} beats {b} at {pr['wins']} of "
                    f"{pr['compared']} points."
                )
        summary["claim_holds"] = bool(verdicts) and all(verdicts)
        lines.append("")
    lines += ["![L2 distribution](l2_distribution.png)", ""]
    (out_dir / "report.md").write_text("\n".join(lines))
    return summary
