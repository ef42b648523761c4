"""Count Python host processes that do not exit cleanly after running vargain FMUs.

    python benchmarks/exit_aborts.py FMU_DIR [N] [--experiment circle --stop-time 1]

Each process runs ``vargain run EXPERIMENT --stop-time T --no-plots --quiet`` on the FMUs
of FMU_DIR (so it loads the experiment's FMUs, simulates every controller, writes the
results, exits) and the exit statuses are tallied.  Used for the "Native teardown"
figures in docs/fmus.md: pythonfmu's stock Linux binary vs vargain's front library.
"""

from __future__ import annotations

import argparse
import collections
import subprocess
import sys
import tempfile


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("fmus")
    ap.add_argument("n", type=int, nargs="?", default=50)
    ap.add_argument("--experiment", default="circle")
    ap.add_argument("--stop-time", default="1")
    args = ap.parse_args()
    codes: collections.Counter[int] = collections.Counter()
    with tempfile.TemporaryDirectory() as out:
        for i in range(args.n):
            p = subprocess.run(
                [
                    sys.executable,
                    "-m",
                    "orchestrator.cli",
                    "run",
                    args.experiment,
                    "--fmus",
                    args.fmus,
                    "--stop-time",
                    args.stop_time,
                    "--no-plots",
                    "--quiet",
                    "--out",
                    f"{out}/{i}",
                ],
                capture_output=True,
                text=True,
                check=False,
            )
            codes[p.returncode] += 1
            if p.returncode not in (0,):
                print(
                    f"process {i}: exit {p.returncode}: {p.stderr.strip()[-200:]}", file=sys.stderr
                )
    bad = sum(c for k, c in codes.items() if k != 0)
    print(f"{args.n} processes, {bad} did not exit 0; exit statuses {dict(codes)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
