"""The results dataset's costs vs rows per part (a benchmark, not a test).

Writes ``--runs`` synthetic sweep rows (the columns of a sofpd-vs-pd row:
identity, status, ~60 float metrics) through
:class:`orchestrator.batch.results.PartWriter` in parts of ``--rows`` rows each,
then resumes from the folder (:func:`orchestrator.batch.execution.done_mask`,
which reads only the ``run_id`` column) and reads it whole with pyarrow.  It
reports, per rows-per-part setting: the driver's time per part written (Arrow
table, Parquet, two fsyncs; wall and CPU: on a loaded machine the CPU time is
the cost, the wall time includes waiting for a core and the disk), bytes per run on disk, the resume time per part
and per run, and the peak RSS growth of reading the run ids.  These are the
numbers behind "10⁶ runs on 100 workers" in docs/sweeps.md.  Usage::

    python benchmarks/bench_sweep_parts.py [--runs 20000] [--rows 3 25 100 1000] [--dir DIR]
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import shutil
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

#: Metric columns of one sofpd-vs-pd row, roughly (floats).
_METRICS = [f"m{i}" for i in range(60)]


def _spec(n_points: int) -> Any:
    from orchestrator.batch.spec import sweep_from_dict

    payload = {"start": 0.0, "stop": 1.0, "num": n_points}
    return sweep_from_dict(
        {
            "name": "parts",
            "experiment": "sofpd-vs-pd",
            "runs": ["sofpd", "pd"],
            "stop_time": 1.0,
            "parameters": [{"target": "plant.payload", "range": payload}],
        }
    )


def _rows(table: Any, start: int, n: int, rng: np.random.Generator) -> list[dict[str, Any]]:
    rows = []
    for i in range(start, min(start + n, len(table))):
        r = table[i]
        row = {"run_id": r["run_id"], "point": r["point"], "run": r["run"], **r["values"]}
        row.update(status="ok", error=None, completed=True, steps=400, saturated=False)
        row.update(zip(_METRICS, rng.random(len(_METRICS)).tolist(), strict=True))
        rows.append(row)
    return rows


def measure(n_runs: int, rows_per_part: int, root: Path) -> dict[str, float]:
    """Write ``n_runs`` rows in parts of ``rows_per_part``, resume, read; return the costs."""
    import pyarrow.parquet as pq

    from orchestrator.batch.execution import RunTable, done_mask
    from orchestrator.batch.results import PartWriter, part_files

    spec = _spec(max(1, n_runs // 2))
    table = RunTable(spec)
    out = root / f"rows{rows_per_part}"
    shutil.rmtree(out, ignore_errors=True)
    out.mkdir(parents=True)
    writer = PartWriter(out, spec.targets)
    rng = np.random.default_rng(0)
    t_write = c_write = 0.0
    for start in range(0, len(table), rows_per_part):
        rows = _rows(table, start, rows_per_part, rng)
        t0, c0 = time.perf_counter(), time.process_time()
        writer.write(rows)
        t_write += time.perf_counter() - t0
        c_write += time.process_time() - c0
    parts = len(part_files(out))
    size = sum(p.stat().st_size for p in (out / "results.parquet").iterdir())
    rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    t0, c0 = time.perf_counter(), time.process_time()
    mask = done_mask(out, table)
    t_resume = time.perf_counter() - t0
    c_resume = time.process_time() - c0
    rss1 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    assert sum(mask) == len(table)
    t0 = time.perf_counter()
    whole = pq.read_table(out / "results.parquet")
    t_read = time.perf_counter() - t0
    assert whole.num_rows == len(table)
    shutil.rmtree(out, ignore_errors=True)
    return {
        "runs": len(table),
        "rows_per_part": rows_per_part,
        "parts": parts,
        "write_ms_per_part": 1e3 * t_write / parts,
        "write_cpu_ms_per_part": 1e3 * c_write / parts,
        "bytes_per_run": size / len(table),
        "resume_ms_per_part": 1e3 * t_resume / parts,
        "resume_us_per_run": 1e6 * t_resume / len(table),
        "resume_cpu_ms_per_part": 1e3 * c_resume / parts,
        "resume_rss_growth_mb": (rss1 - rss0) / 1024,
        "read_s": t_read,
    }


def main(argv: list[str] | None = None) -> int:
    """Measure every rows-per-part setting and print one line each."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=20000)
    parser.add_argument("--rows", type=int, nargs="+", default=[3, 25, 100, 1000])
    parser.add_argument("--dir", default=None, help="folder to write in (default: a temp dir)")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)
    root = Path(args.dir) if args.dir else Path(tempfile.mkdtemp(prefix="vargain_parts_"))
    try:
        results = [measure(args.runs, n, root) for n in args.rows]
    finally:
        if not args.dir:
            shutil.rmtree(root, ignore_errors=True)
    if args.json:
        print(json.dumps(results, indent=2))
        return 0
    print(f"{args.runs} synthetic rows (~67 columns) in {root} ({os.uname().sysname})")
    print(
        "rows/part   parts  write ms/part (CPU)  bytes/run  resume ms/part (CPU)  "
        "resume us/run  resume RSS MB  read all s"
    )
    for r in results:
        print(
            f"{r['rows_per_part']:9d}  {r['parts']:6d}  {r['write_ms_per_part']:7.2f} "
            f"({r['write_cpu_ms_per_part']:5.2f})        {r['bytes_per_run']:9.0f}  "
            f"{r['resume_ms_per_part']:8.2f} ({r['resume_cpu_ms_per_part']:5.2f})         "
            f"{r['resume_us_per_run']:13.1f}  {r['resume_rss_growth_mb']:13.1f}  "
            f"{r['read_s']:10.2f}"
        )
    print(f"load average {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
