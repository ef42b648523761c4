"""The ``vargain sweep`` command."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

from orchestrator.batch.execution import run_sweep
from orchestrator.batch.results import read_columns, write_report
from orchestrator.batch.spec import load_sweep


# ---------------------------------------------------------------------- CLI
def sweep_cli(args: Any) -> int:
    """``vargain sweep SPEC [--out DIR] [--fmus DIR] [--scheduler URL] [--workers N] ...``.

    Exit status 0 when every run completed, 1 when some run failed.  The
    table is not held in memory: the report reads the columns it needs from
    ``results.parquet``.
    """
    spec = load_sweep(args.spec)
    out = Path(args.out) if args.out else Path("results") / "sweeps" / spec.name
    run_sweep(
        spec,
        out,
        fmu_dir=Path(args.fmus),
        scheduler=args.scheduler,
        n_workers=args.workers,
        progress=not args.quiet,
        traces=args.traces,
        csv=args.csv,
        dashboard=getattr(args, "dashboard", None),
        batch_seconds=getattr(args, "batch_seconds", None),
        return_table=False,
    )
    summary = write_report(spec, None, out)
    statuses = read_columns(out, ["status"])["status"]
    print(f"results written to {out}/ ({len(statuses)} runs)")
    for run, s in summary["runs"].items():
        print(
            f"  {run:10s} ok {s['ok']}/{s['n']}  median L2 {s['median']:.5g} rad  "
            f"max {s['max']:.5g} rad"
        )
    for b, pr in summary["pairs"].items():
        print(f"  {spec.runs[0]} beats {b} at {pr['wins']}/{pr['compared']} points")
    n_failed = sum(1 for s in statuses if s != "ok")
    if n_failed:
        print(f"vargain: {n_failed} run(s) failed (see {out}/results.parquet)", file=sys.stderr)
        return 1
    return 0
