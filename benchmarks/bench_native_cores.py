"""Per-call cost of the compiled cores against the Python path (a benchmark, not a test).

Times, per sample, :meth:`SofpdLaw.step` and :meth:`SofpdLaw.step_lists` (2-DOF
defaults, Table 3 inputs) and :meth:`Table3Trajectory.evaluate_lists`, each
with ``VARGAIN_NATIVE=0`` and with the compiled cores, alternating the two in
``--rounds`` rounds and printing medians (the machine is shared and noisy).
The cores of the source tree are compiled first if needed.  Usage::

    python benchmarks/bench_native_cores.py [--rounds 7] [--calls 20000] [--json]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

H = 0.0025


def _laws_and_refs() -> dict[str, Any]:
    from controller_fmu.laws.sofpd import SofpdLaw, SofpdParams
    from reference_fmu.references import Table3Trajectory

    made: dict[str, Any] = {}
    for native in (False, True):
        os.environ["VARGAIN_NATIVE"] = "1" if native else "0"
        law = SofpdLaw(SofpdParams.default(2))
        ref = Table3Trajectory()
        assert law.native is native and ref.native is native
        made["native" if native else "python"] = (law, ref)
    os.environ.pop("VARGAIN_NATIVE")
    return made


def _per_call(fn: Callable[[int], None], calls: int) -> float:
    t0 = time.perf_counter()
    for k in range(calls):
        fn(k)
    return (time.perf_counter() - t0) / calls * 1e6


def run(rounds: int, calls: int) -> dict[str, dict[str, float]]:
    """Median µs per call of each case, Python path and compiled."""
    from orchestrator.fmu_build.native import compile_tree

    root = Path(__file__).resolve().parent.parent
    compile_tree([root / "controller_fmu", root / "reference_fmu"])
    made = _laws_and_refs()
    traj = made["python"][1]
    times = [k * H for k in range(calls)]
    rows = [traj.evaluate(t) for t in times[: min(calls, 8000)]]
    q_in = [np.asarray(qd) - 0.01 for qd, _, _ in rows]
    samples: dict[str, dict[str, list[float]]] = {}
    for _ in range(rounds):
        for mode in ("python", "native"):
            law, ref = made[mode]
            cases: dict[str, Callable[[int], None]] = {
                "SofpdLaw.step": lambda k, law=law: law.step(
                    q_in[k % len(rows)],
                    q_in[k % len(rows)],
                    rows[k % len(rows)][0],
                    rows[k % len(rows)][1],
                    H,
                ),
                "SofpdLaw.step_lists": lambda k, law=law: law.step_lists(
                    q_in[k % len(rows)],
                    q_in[k % len(rows)],
                    rows[k % len(rows)][0],
                    rows[k % len(rows)][1],
                    H,
                ),
                "Table3Trajectory.evaluate_lists": lambda k, ref=ref: ref.evaluate_lists(times[k]),
            }
            for name, fn in cases.items():
                samples.setdefault(name, {}).setdefault(mode, []).append(_per_call(fn, calls))
    return {
        name: {mode: statistics.median(v) for mode, v in by_mode.items()}
        for name, by_mode in samples.items()
    }


def main(argv: list[str] | None = None) -> int:
    """Command line: see the module docstring."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=7)
    parser.add_argument("--calls", type=int, default=20000)
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)
    res = run(args.rounds, args.calls)
    if args.json:
        print(json.dumps(res, indent=2))
        return 0
    print(f"{'µs per call (median)':34s} {'python':>8s} {'compiled':>9s} {'ratio':>6s}")
    for name, r in res.items():
        print(f"{name:34s} {r['python']:8.2f} {r['native']:9.2f} {r['python'] / r['native']:6.1f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
