"""Sweep results: rows, parquet/CSV tables, summary and ``report.md``.

Results: ``DIR/results.parquet/`` is a Parquet dataset of part files, one
appended (fsynced, never rewritten) per finished batch of runs
(:class:`PartWriter`); ``results.csv`` is written from it at the end;
``DIR/sweep.json`` holds the spec and its hash.  Rerunning the same command
resumes: run ids already recorded are skipped (reading only that column); a
different spec in the same folder is an error.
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
#: The results dataset: a folder of Parquet part files (one per batch of runs).
RESULTS = "results.parquet"
#: Part file names: ``part-<99999999 - n>.parquet`` for the n-th part of the folder,
#: so that the newest part sorts first.  Each part carries every column seen so
#: far in the folder, so a reader that takes the schema from the first file
#: (``pyarrow.parquet.read_table(DIR)``, ``pandas.read_parquet(DIR)``) sees them all.
PART_PREFIX = "part-"
_PART_TOP = 99_999_999
#: Columns every part has, with fixed types (the targets' types come from the values).
_IDENTITY = (
    ("run_id", "string"),
    ("point", "int64"),
    ("run", "string"),
)
_STATUS = (("status", "string"), ("error", "string"), ("completed", "bool"))
_FIXED_TYPES = dict(_IDENTITY + _STATUS)


def read_rows(path: Path) -> list[dict[str, Any]]:
    """Rows of a ``rows.jsonl`` of the one-file layout (last one per run id).

    A torn last line is dropped and cut off.  Only used to move such a folder to
    the dataset layout (:func:`migrate_rows`).
    """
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


def part_files(out_dir: Path) -> list[Path]:
    """The part files of ``DIR/results.parquet``, newest first (an empty list if none)."""
    root = Path(out_dir) / RESULTS
    if not root.is_dir():
        return []
    return sorted(p for p in root.iterdir() if _part_number(p.name) is not None)


def _part_number(name: str) -> int | None:
    if not (name.startswith(PART_PREFIX) and name.endswith(".parquet")):
        return None
    digits = name[len(PART_PREFIX) : -len(".parquet")]
    return _PART_TOP - int(digits) if digits.isdigit() else None


def _fsync_dir(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _arrow_type(value: Any) -> Any:
    import pyarrow as pa

    if isinstance(value, bool):
        return pa.bool_()
    if isinstance(value, (int, np.integer)):
        return pa.int64()
    if isinstance(value, (float, np.floating)):
        return pa.float64()
    return pa.string()


def _array(values: Sequence[Any], typ: Any) -> Any:
    """``values`` as an Arrow array of type ``typ``; those that do not convert are null
    (a string column keeps their text)."""
    import pyarrow as pa

    if not (pa.types.is_integer(typ) and any(isinstance(v, float) for v in values)):
        try:
            return pa.array(values, type=typ)
        except (pa.ArrowInvalid, pa.ArrowTypeError, OverflowError):
            pass
    # (pyarrow would truncate a float into an integer column)
    return pa.array([_convert(v, typ) for v in values], type=typ)


def rows_table(rows: Sequence[dict[str, Any]]) -> Any:
    """Result rows as an Arrow table (what a worker sends back for a batch).

    One column per key, in the order the keys first appear; the identity and
    status columns have their fixed types, every other column the type of its
    first non-null value (bool, int64, float64, else string), and a column of
    nulls only Arrow's null type (its type is fixed by a later part).  A value
    that does not convert to its column's type is null (a string column keeps
    its text).
    """
    import pyarrow as pa

    names = list(dict.fromkeys(k for r in rows for k in r))
    arrays = []
    for name in names:
        values = [r.get(name) for r in rows]
        if name in _FIXED_TYPES:
            typ = pa.type_for_alias(_FIXED_TYPES[name])
        else:
            first = next((v for v in values if v is not None), None)
            typ = pa.null() if first is None else _arrow_type(first)
        arrays.append(_array(values, typ))
    return pa.Table.from_arrays(arrays, names=names)


class PartWriter:
    """Appends one Parquet part file per batch to ``DIR/results.parquet/``.

    Nothing written is rewritten.  Each part is written to a hidden temporary
    name, fsynced, renamed into place and the folder fsynced: a part is either
    complete or absent after a crash.  The schema grows as new columns appear
    (a column's type is fixed by the first part with a non-null value in it,
    see :func:`rows_table`; values that do not convert to it are stored as
    null); every part carries the whole schema so far, and the newest part
    sorts first (see :data:`PART_PREFIX`).

    Parameters
    ----------
    out_dir : Path
        The sweep folder.
    targets : sequence of str
        The swept targets (columns after ``run``).
    """

    def __init__(self, out_dir: Path, targets: Sequence[str]) -> None:
        import pyarrow as pa
        import pyarrow.parquet as pq

        self.root = Path(out_dir) / RESULTS
        self.root.mkdir(parents=True, exist_ok=True)
        existing = part_files(out_dir)
        self.n_parts = max((_part_number(p.name) or 0 for p in existing), default=0)
        self.schema = pq.read_schema(existing[0]) if existing else pa.schema([])
        self._targets = list(targets)
        self.bytes_written = 0

    def _grow(self, batch: Any) -> None:
        import pyarrow as pa

        names = set(self.schema.names)
        order = [c for c, _ in _IDENTITY] + self._targets + [c for c, _ in _STATUS]
        fields = list(self.schema)
        have = set(batch.column_names)
        for col in dict.fromkeys(order + batch.column_names):
            if col in names:
                continue
            if col in _FIXED_TYPES:
                typ = pa.type_for_alias(_FIXED_TYPES[col])
            elif col in have and not pa.types.is_null(batch.schema.field(col).type):
                typ = batch.schema.field(col).type
            else:
                continue  # no type yet: stored as null until a value shows one
            fields.append(pa.field(col, typ))
            names.add(col)
        self.schema = pa.schema(fields)

    def conform(self, batch: Any) -> Any:
        """A batch's table (:func:`rows_table`) in the (grown) schema: every column so
        far, in order, each of its type (a column the batch lacks is null)."""
        import pyarrow as pa

        self._grow(batch)
        have = set(batch.column_names)
        arrays = []
        for field in self.schema:
            if field.name not in have:
                arrays.append(pa.nulls(batch.num_rows, field.type))
                continue
            col = batch.column(field.name).combine_chunks()
            if col.type != field.type:
                try:
                    col = col.cast(field.type)
                except (pa.ArrowInvalid, pa.ArrowNotImplementedError, pa.ArrowTypeError):
                    col = _array(col.to_pylist(), field.type)
            arrays.append(col)
        return pa.Table.from_arrays(arrays, schema=self.schema)

    def write(self, rows: Sequence[dict[str, Any]]) -> Path:
        """Write the rows as the next part file (durable when this returns)."""
        return self.write_table(rows_table(rows))

    def write_table(self, batch: Any) -> Path:
        """Write a batch's table (:func:`rows_table`) as the next part file (durable
        when this returns)."""
        import pyarrow.parquet as pq

        table = self.conform(batch)
        n = self.n_parts + 1
        path = self.root / f"{PART_PREFIX}{_PART_TOP - n:08d}.parquet"
        tmp = self.root / f".{path.name}.tmp"
        with open(tmp, "wb") as fh:
            # statistics and dictionaries only where they pay: a part's footer carries
            # them per column, a third of a small part's bytes otherwise
            pq.write_table(
                table,
                fh,
                write_statistics=["run_id", "point"],
                use_dictionary=["run", "status", "error"],
            )
            fh.flush()
            os.fsync(fh.fileno())
        tmp.replace(path)
        _fsync_dir(self.root)
        self.n_parts = n
        self.bytes_written += path.stat().st_size
        return path


def _convert(value: Any, typ: Any) -> Any:
    import pyarrow as pa

    if isinstance(value, float) and pa.types.is_integer(typ):
        return int(value) if value.is_integer() else None
    try:
        return pa.scalar(value, type=typ).as_py()
    except (pa.ArrowInvalid, pa.ArrowTypeError, OverflowError, TypeError, ValueError):
        return str(value) if pa.types.is_string(typ) else None


def dataset(out_dir: Path) -> Any:
    """``pyarrow.dataset`` over the part files, with the newest part's (whole) schema.

    None if there is no part (then ``pyarrow.dataset``, ~0.3 s to import, is not).
    """
    parts = part_files(out_dir)
    if not parts:
        return None
    import pyarrow.dataset as ds
    import pyarrow.parquet as pq

    return ds.dataset([str(p) for p in parts], schema=pq.read_schema(parts[0]), format="parquet")


def read_columns(out_dir: Path, columns: Sequence[str]) -> dict[str, list[Any]]:
    """Some columns of the results (one row per run id: the newest part's), as lists.

    Reads only those columns of every part; a column no part has is all None.
    """
    data = dataset(out_dir)
    cols = list(dict.fromkeys(["run_id", *columns]))
    if data is None:
        return {c: [] for c in cols}
    have = [c for c in cols if c in data.schema.names]
    out: dict[str, list[Any]] = {c: [] for c in cols}
    seen: set[str] = set()
    for frag in data.get_fragments():  # newest first: its row of a run id wins
        part = frag.to_table(columns=have, schema=data.schema).to_pydict()
        keep = []
        for i, run_id in enumerate(part["run_id"]):
            if run_id not in seen:
                seen.add(run_id)
                keep.append(i)
        for c in cols:
            values = part.get(c)
            out[c].extend([None] * len(keep) if values is None else [values[i] for i in keep])
    return out


def read_results(out_dir: Path) -> list[dict[str, Any]]:
    """Every row of ``DIR/results.parquet`` as dicts sorted by run id (one per run id)."""
    data = dataset(out_dir)
    if data is None:
        return []
    cols = read_columns(out_dir, data.schema.names)
    names = list(cols)
    rows = [dict(zip(names, vals, strict=True)) for vals in zip(*cols.values(), strict=True)]
    return sorted(rows, key=lambda r: r["run_id"])


def migrate_rows(out_dir: Path, targets: Sequence[str]) -> bool:
    """Move a folder of the one-file layout (``rows.jsonl`` + a ``results.parquet``
    file) to the dataset layout: its rows become the first part.  True if it did."""
    out_dir = Path(out_dir)
    old = out_dir / RESULTS
    rows_path = out_dir / "rows.jsonl"
    if not rows_path.is_file() or old.is_dir():
        return False
    rows = read_rows(rows_path)
    if old.is_file():
        old.unlink()
    if rows:
        PartWriter(out_dir, targets).write(rows)
    rows_path.rename(out_dir / "rows.jsonl.migrated")
    return True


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


def write_csv(out_dir: Path, rows: Sequence[dict[str, Any]], targets: Sequence[str]) -> None:
    """Write ``DIR/results.csv`` (sorted by run id) atomically."""
    import csv as _csv

    cols = _columns(rows, targets)
    tmpc = Path(out_dir) / "results.csv.tmp"
    with open(tmpc, "w", newline="") as fh:
        w = _csv.DictWriter(fh, fieldnames=cols)
        w.writeheader()
        for r in sorted(rows, key=lambda r: r["run_id"]):
            w.writerow({k: ("" if r.get(k) is None else r.get(k)) for k in cols})
    tmpc.replace(Path(out_dir) / "results.csv")


# ---------------------------------------------------------------------- report
#: Columns the summary and the report read.
_REPORT_COLUMNS = ("run_id", "point", "run", "status", "error", "l2")


def report_columns(
    spec: SweepSpec, table: Sequence[dict[str, Any]] | None, out_dir: Path | None = None
) -> dict[str, list[Any]]:
    """The columns :func:`summarize` and :func:`write_report` need (and the first target).

    From ``table`` (rows as dicts) or, when it is None, read from the dataset
    in ``out_dir`` (only those columns: memory linear in the runs, a few
    values per run).
    """
    cols = [*_REPORT_COLUMNS, spec.parameters[0].target]
    if table is None:
        assert out_dir is not None
        return read_columns(out_dir, cols)
    return {c: [r.get(c) for r in table] for c in cols}


def summarize(
    spec: SweepSpec, table: Sequence[dict[str, Any]] | dict[str, list[Any]]
) -> dict[str, Any]:
    """Per-run L2 statistics and pairwise wins of the first run over the others.

    Parameters
    ----------
    spec : SweepSpec
    table : list of dict or dict of lists
        The rows, or their :func:`report_columns`.

    Returns
    -------
    dict
        ``runs``: per controller run ``n``, ``ok``, ``median``, ``max``,
        ``min`` (L2, rad); ``pairs``: per other run ``compared`` (points where
        both completed), ``wins`` (first run's L2 strictly smaller), ``losses``.
    """
    cols = table if isinstance(table, dict) else report_columns(spec, table)
    stats: dict[str, Any] = {}
    by_point: dict[int, dict[str, float]] = {}
    l2_of: dict[str, list[float]] = {run: [] for run in spec.runs}
    n_of = dict.fromkeys(spec.runs, 0)
    for run, status, l2, point in zip(
        cols["run"], cols["status"], cols["l2"], cols["point"], strict=True
    ):
        if run not in n_of:
            continue
        n_of[run] += 1
        if status == "ok" and l2 is not None:
            by_point.setdefault(int(point), {})[run] = float(l2)
            if math.isfinite(l2):
                l2_of[run].append(float(l2))
    for run in spec.runs:
        l2 = l2_of[run]
        stats[run] = {
            "n": n_of[run],
            "ok": len(l2),
            "median": float(np.median(l2)) if l2 else math.nan,
            "max": float(np.max(l2)) if l2 else math.nan,
            "min": float(np.min(l2)) if l2 else math.nan,
        }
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


def write_report(
    spec: SweepSpec, table: Sequence[dict[str, Any]] | None, out_dir: Path
) -> dict[str, Any]:
    """Write ``DIR/l2_distribution.png`` and ``DIR/report.md``; return :func:`summarize`.

    ``table`` None reads the needed columns from ``DIR/results.parquet``.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out_dir = Path(out_dir)
    cols = report_columns(spec, table, out_dir)
    n_recorded = len(cols["run_id"])
    summary = summarize(spec, cols)
    labels = {c.name: c.label or c.name for c in spec.experiment.controllers}
    first = spec.parameters[0]
    ok = [
        {"run": run, "l2": l2, first.target: x}
        for run, status, l2, x in zip(
            cols["run"], cols["status"], cols["l2"], cols[first.target], strict=True
        )
        if status == "ok" and l2 is not None
    ]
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
        f"{summary['n_points']} parameter points, {n_recorded} runs recorded.",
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
    failed = [
        (run_id, error)
        for run_id, status, error in zip(cols["run_id"], cols["status"], cols["error"], strict=True)
        if status != "ok"
    ]
    if failed:
        lines += [f"{len(failed)} run(s) failed:", ""]
        lines += [f"- `{run_id}`: {error}" for run_id, error in sorted(failed)[:20]]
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


def write_tables(
    out_dir: Path, rows: Sequence[dict[str, Any]], targets: Sequence[str], *, csv: bool = False
) -> list[dict[str, Any]]:
    """Append ``rows`` to ``DIR/results.parquet`` as one part (and write ``results.csv``
    from them with ``csv``); return them sorted by run id."""
    if rows:
        PartWriter(out_dir, targets).write(rows)
    if csv:
        write_csv(out_dir, rows, targets)
    return sorted(rows, key=lambda r: r["run_id"])
