"""The ``vargain sweep`` command."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

from orchestrator.batch.execution import run_sweep
from orchestrator.batch.results import write_report
from orchestrator.batch.spec import load_sweep


# ---------------------------------------------------------------------- CLI
def sweep_cli(args: Any) -> int:
    """``vargain sweep SPEC [--out DIR] [--fmus DIR] [--scheduler URL] [--workers N] ...``."""
    spec = load_sweep(args.spec)
    out = Path(args.out) if args.out else Path("results") / "sweeps" / spec.name
    table = run_sweep(
        spec,
        out,
        fmu_dir=Path(args.fmus),
        scheduler=args.scheduler,
        n_workers=args.workers,
        progress=not args.quiet,
        traces=args.traces,
        csv=args.csv,
        fmu_kind=getattr(args, "fmu_kind", "pythonfmu"),
    )
    summary = write_report(spec, table, out)
    print(f"results written to {out}/ ({len(table)} runs)")
    for run, s in summary["runs"].items():
        print(
            f"  {run:10s} ok {s['ok']}/{s['n']}  median L2 {s['median']:.5g} rad  "
            f"max {s['max']:.5g} rad"
        )
    for b, pr in summary["pairs"].items():
        print(f"  {spec.runs[0]} beats {b} at {pr['wins']}/{pr['compared']} points")
    failed = [r for r in table if r.get("status") != "ok"]
    if failed:
        print(f"vargain: {len(failed)} run(s) failed (see {out}/results.parquet)", file=sys.stderr)
        return 1
    return 0
