"""µs per 2.5 ms step of the same system with pythonfmu and with standalone FMUs.

Both kinds run through vargain's master (``orchestrator.engine.master.System``)
in this process, interleaved (pythonfmu, standalone, pythonfmu, ...) so that
the machine's load hits both alike; the report is the median of each and
their ratio.  Components without a standalone FMU (the plants, until the plant
core's C API is there) are the pythonfmu ones in both systems.

    python benchmarks/bench_standalone.py [--repeats 5] [--stop-time 5] [--fmus fmus]
"""

from __future__ import annotations

import argparse
import statistics
from pathlib import Path
from typing import Any

CASES = (("sofpd-vs-pd", "sofpd"), ("regulation", "sinhv"), ("circle", "pdv"))
KINDS = ("pythonfmu", "standalone")


def bench(fmu_dir: Path, repeats: int, stop: float) -> list[dict[str, Any]]:
    """Median µs per step of each case and kind, and standalone / pythonfmu."""
    from orchestrator.engine.master import System
    from orchestrator.studies.experiments import load_experiment
    from orchestrator.studies.runs import system_spec

    rows = []
    for exp_name, run in CASES:
        exp = load_experiment(exp_name)
        specs = {k: system_spec(exp, run, fmu_dir, fmu_kind=k) for k in KINDS}
        walls: dict[str, list[float]] = {k: [] for k in KINDS}
        systems = {k: System(specs[k]) for k in KINDS}
        try:
            for _ in range(repeats):
                for kind in KINDS:
                    result = systems[kind].run(stop)
                    if not result.completed:
                        raise RuntimeError(f"{exp_name}/{run} ({kind}) failed: {result.error}")
                    walls[kind].append(result.wall_time)
        finally:
            for system in systems.values():
                system.close()
        n_steps = round(stop / specs["pythonfmu"].step_size)
        us = {k: statistics.median(walls[k]) / n_steps * 1e6 for k in KINDS}
        rows.append(
            {
                "case": f"{exp_name}/{run}",
                **{f"{k}_us": us[k] for k in KINDS},
                "ratio": us["standalone"] / us["pythonfmu"],
            }
        )
    return rows


def main() -> None:
    """Print the table."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--stop-time", type=float, default=5.0)
    parser.add_argument("--fmus", default="fmus")
    args = parser.parse_args()
    rows = bench(Path(args.fmus), args.repeats, args.stop_time)
    print(f"{'case':24s} {'pythonfmu µs':>13s} {'standalone µs':>14s} {'ratio':>6s}")
    for r in rows:
        print(
            f"{r['case']:24s} {r['pythonfmu_us']:13.1f} {r['standalone_us']:14.1f} "
            f"{r['ratio']:6.2f}"
        )


if __name__ == "__main__":
    main()
