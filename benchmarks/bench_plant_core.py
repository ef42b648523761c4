"""The compiled plant core against the Python path, side by side (docs/native.md).

1. ``PlantCore.step`` per call, compiled and Python alternating in one run, medians
   and their ratio (the machine is shared: the ratio is the figure): a step without
   friction (smooth path), one with every joint sliding, one with the first joint
   stuck (stick–slip path) and one held at rest, for cicese2 and rotradi3; with the
   largest difference of the two paths' final states.
2. Through the master (built FMUs in ``--fmus``): the plant FMU's doStep from
   ``orchestrator.benchmarks.harness.bench_breakdown`` and the run's RTF, one fresh process per
   setting (``VARGAIN_NATIVE=0`` / default), alternating.

Usage: ``python benchmarks/bench_plant_core.py [--fmus fmus] [--rounds 3]``.  The
compiled core must be in the cache (``vargain build`` puts it there).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from plant_fmu.plant import PlantCore, PlantParams

H = 0.0025


def _scenario(
    robot: str, kind: str
) -> tuple[PlantCore, PlantCore, np.ndarray, np.ndarray, np.ndarray]:
    params = PlantParams(robot=robot, friction=kind != "smooth")
    fast, ref = PlantCore(params), PlantCore(params)
    if fast._native is None:
        raise SystemExit("no compiled plant core: run `vargain build` first")
    ref._native = None
    n = fast.n
    q0 = np.linspace(0.3, 0.9, n)
    g = fast.robot.gravity(q0)
    fc = fast._fc
    if kind in ("sliding", "smooth"):
        dq0 = np.array([2.0, -1.5, 1.0][:n])
        tau = g + 1.5 * np.sign(dq0) * fc
    elif kind == "held":  # at rest under a torque below the Coulomb levels
        dq0 = np.zeros(n)
        tau = g + 0.5 * fc
    else:  # the first joint held (torque below Fc), the others sliding
        dq0 = np.array([0.0, 2.0, -1.5][:n])
        tau = g + np.where(dq0 == 0.0, 0.5 * fc, 1.5 * np.sign(dq0) * fc)
    return fast, ref, q0, dq0, tau


def _per_step(
    core: PlantCore, q0: np.ndarray, dq0: np.ndarray, tau: np.ndarray, k: int = 40
) -> float:
    core.reset()
    core.set_state(q0, dq0)
    t0 = time.perf_counter()
    for _ in range(k):
        core.step(tau, H)
    return (time.perf_counter() - t0) / k * 1e6


def micro(repeats: int = 41) -> list[dict[str, object]]:
    """Per-call medians (µs) of PlantCore.step, compiled vs Python."""
    rows = []
    for robot in ("cicese2", "rotradi3"):
        for kind in ("smooth", "sliding", "stuck", "held"):
            fast, ref, q0, dq0, tau = _scenario(robot, kind)
            a, b = [], []
            for _ in range(repeats):
                a.append(_per_step(fast, q0, dq0, tau))
                b.append(_per_step(ref, q0, dq0, tau))
            python_us, compiled_us = statistics.median(b), statistics.median(a)
            rows.append(
                {
                    "robot": robot,
                    "step": kind,
                    "python_us": round(python_us, 2),
                    "compiled_us": round(compiled_us, 2),
                    "python_over_compiled": round(python_us / compiled_us, 1),
                    "max_diff_q": float(np.max(np.abs(fast.q - ref.q))),
                    "max_diff_dq": float(np.max(np.abs(fast.dq - ref.dq))),
                    "stuck_at_end": ref.stuck.tolist(),
                }
            )
    return rows


_CHILD = r"""
import json, os, sys
from pathlib import Path
from orchestrator.benchmarks import harness as bench
fmus, exp, run = Path(sys.argv[1]), sys.argv[2], sys.argv[3]
b = bench.bench_breakdown(exp, run, fmus, 5.0)
r = bench.bench_rtf(exp, run, "sampled", fmus, 3, None)
print(json.dumps({"plant_doStep_us": b["calls_us_per_step"]["plant.doStep"],
                  "total_us": b["us_per_step_total"], "rtf": r["rtf"]}))
"""


def through_master(fmus: Path, rounds: int) -> list[dict[str, object]]:
    """plant.doStep (µs/step) and RTF per setting, alternating fresh processes."""
    rows = []
    for exp, run in (("sofpd-vs-pd", "sofpd"), ("regulation", "sinhv")):
        got: dict[str, list[dict[str, float]]] = {"0": [], "1": []}
        for _ in range(rounds):
            for switch in ("0", "1"):
                env = dict(os.environ, VARGAIN_NATIVE=switch)
                out = subprocess.run(
                    [sys.executable, "-c", _CHILD, str(fmus), exp, run],
                    env=env, capture_output=True, text=True, check=True,
                )  # fmt: skip
                got[switch].append(json.loads(out.stdout.strip().splitlines()[-1]))
        for switch, label in (("0", "python"), ("1", "compiled")):
            rows.append(
                {
                    "experiment": f"{exp}/{run}",
                    "plant": label,
                    "plant_doStep_us": statistics.median(g["plant_doStep_us"] for g in got[switch]),
                    "breakdown_total_us": statistics.median(g["total_us"] for g in got[switch]),
                    "rtf": statistics.median(g["rtf"] for g in got[switch]),
                }
            )
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--fmus", type=Path, default=Path("fmus"))
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--no-master", action="store_true", help="only the PlantCore.step figures")
    args = ap.parse_args()
    for row in micro():
        print(json.dumps(row))
    if not args.no_master:
        for row in through_master(args.fmus, args.rounds):
            print(json.dumps(row))


if __name__ == "__main__":
    main()
