"""Sweep throughput on Dask with 1 and 2 worker processes (a benchmark, not a test).

The same 8-run sweep (SOF-PD and classic PD of ``sofpd-vs-pd`` at 4 payloads,
2 s each) runs on a fresh ``LocalCluster`` of N single-threaded worker
processes, twice:

``cold``
    the first sweep on the new cluster: includes extracting and
    instantiating the FMUs once per worker and controller run;
``warm``
    the same sweep again into a fresh folder: every worker reuses its cached
    systems (``System.run`` resets them), i.e. the steady-state throughput of a
    long sweep.

Cluster start-up is not timed.  Usage::

    python benchmarks/bench_sweep.py [--fmus DIR] [--stop-time 2] [--points 4] [--json]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path
from typing import Any


def _spec(stop_time: float, n_points: int) -> Any:
    from orchestrator.batch.spec import sweep_from_dict

    return sweep_from_dict(
        {
            "name": "bench",
            "experiment": "sofpd-vs-pd",
            "runs": ["sofpd", "pd"],
            "stop_time": stop_time,
            "parameters": [
                {"target": "plant.payload", "range": {"start": 0.0, "stop": 1.5, "num": n_points}}
            ],
        },
        source="bench_sweep",
    )


def measure(n_workers: int, spec: Any, fmu_dir: Path) -> dict[str, float]:
    """Runs/s of a cold and a warm sweep on a new cluster of ``n_workers`` processes."""
    from orchestrator.batch.execution import local_cluster, run_sweep
    from orchestrator.batch.spec import expand

    n_runs = len(expand(spec))
    client, cluster = local_cluster(n_workers)  # what `vargain sweep --workers N` starts
    out: dict[str, float] = {"workers": n_workers, "runs": n_runs}
    try:
        with tempfile.TemporaryDirectory(prefix="vargain_bench_sweep_") as tmp:
            for phase in ("cold", "warm"):
                t0 = time.perf_counter()
                table = run_sweep(
                    spec, Path(tmp) / phase, fmu_dir=fmu_dir, client=client, progress=False
                )
                dt = time.perf_counter() - t0
                failed = [r["run_id"] for r in table if r["status"] != "ok"]
                if failed:
                    raise RuntimeError(f"benchmark runs failed: {failed}")
                out[f"{phase}_s"] = dt
                out[f"{phase}_runs_per_s"] = n_runs / dt
                # CPU the workers got / (workers x elapsed): < 1 means idle or starved workers
                cpu = sum(r.get("cpu_time_s") or 0.0 for r in table)
                out[f"{phase}_cpu_share"] = cpu / (n_workers * dt)
                out[f"{phase}_cpu_per_run_s"] = cpu / n_runs
    finally:
        client.close()
        cluster.close()
    return out


def main(argv: list[str] | None = None) -> int:
    """Measure with 1 and 2 workers and print the throughput and speed-up."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--fmus", default="fmus", help="FMU folder (built if missing)")
    parser.add_argument("--stop-time", type=float, default=2.0)
    parser.add_argument("--points", type=int, default=4, help="payload points (x 2 controllers)")
    parser.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)

    from orchestrator.batch.spec import resolved_experiment

    spec = _spec(args.stop_time, args.points)
    fmu_dir = Path(args.fmus)
    resolved_experiment(spec, fmu_dir)  # build the FMUs once, before any worker starts
    results = [measure(n, spec, fmu_dir) for n in args.workers]
    base = results[0]
    for r in results:
        for phase in ("cold", "warm"):
            r[f"{phase}_speedup"] = r[f"{phase}_runs_per_s"] / base[f"{phase}_runs_per_s"]
    if args.json:
        print(json.dumps(results, indent=2))
        return 0
    print(
        f"sweep throughput: {base['runs']:.0f} runs (sofpd + pd x {args.points} payloads), "
        f"{args.stop_time:g} s simulated each"
    )
    print(
        f"{'workers':>7}  {'cold runs/s':>11}  {'speed-up':>8}  {'warm runs/s':>11}  "
        f"{'speed-up':>8}  worker CPU share (cold / warm)  CPU s per run (cold / warm)"
    )
    for r in results:
        print(
            f"{r['workers']:7.0f}  {r['cold_runs_per_s']:11.2f}  {r['cold_speedup']:7.2f}x  "
            f"{r['warm_runs_per_s']:11.2f}  {r['warm_speedup']:7.2f}x  "
            f"{r['cold_cpu_share']:.2f} / {r['warm_cpu_share']:.2f}"
            f"                    {r['cold_cpu_per_run_s']:.3f} / {r['warm_cpu_per_run_s']:.3f}"
        )
    load = os.getloadavg()
    print(
        f"{os.cpu_count()} CPUs, load average {load[0]:.2f} {load[1]:.2f} {load[2]:.2f} "
        "(other processes on the machine lower the speed-up; a worker CPU share well below "
        "1 under a high load means the workers were starved)"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
