"""µs per 2.5 ms step of three systems: the floor, both FMU kinds, libcosim, an fmpy loop.

Each case is :func:`orchestrator.benchmarks.harness.bench_systems` (what
``vargain bench --only systems`` runs for sofpd-vs-pd): per repeat, the floor
(the standalone components' cores in a C loop, no FMI), the pythonfmu and the
standalone system through vargain's master, libcosim and a naive fmpy loop on
the standalone FMUs, one after the other so that the machine's load hits all
alike; the report is the median of each and the ratios to the floor.

    python benchmarks/bench_standalone.py [--repeats 5] [--stop-time 5] [--fmus fmus]
"""

from __future__ import annotations

import argparse
from pathlib import Path

CASES = (("sofpd-vs-pd", "sofpd"), ("regulation", "sinhv"), ("circle", "pdv"))


def main() -> None:
    """Print the side-by-side rows of every case."""
    from orchestrator.benchmarks.harness import bench_systems, format_systems
    from orchestrator.fmu_build import build_all
    from orchestrator.fmu_build.standalone import build_all_standalone

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--stop-time", type=float, default=5.0)
    parser.add_argument("--fmus", default="fmus")
    args = parser.parse_args()
    build_all(Path(args.fmus))
    build_all_standalone(Path(args.fmus))
    for exp_name, run in CASES:
        row = bench_systems(exp_name, run, Path(args.fmus), args.repeats, args.stop_time)
        print("\n".join(format_systems(row)), end="\n\n")


if __name__ == "__main__":
    main()
