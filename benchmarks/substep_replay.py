"""Integration error of the plant's substep count on every experiment's own motion.

For each controller run of sofpd-vs-pd, regulation, circle and sofpd-table7:
simulate it (the default plant), take the torque the plant applied at every
step, and replay that torque sequence open loop into plants with
``substeps`` = 1, 2, 4 and 64 (64: the converged reference); print the max
|q - q_64| over the run (rad) for 1, 2 and 4.  Usage::

    python benchmarks/substep_replay.py [--fmus DIR] [--stop S]

(BENCHMARKS.md, "Plant substeps", reports one such run.)
"""

from __future__ import annotations

import argparse
import dataclasses
import json
from pathlib import Path

import numpy as np

from orchestrator.benchmarks.harness import _spec, make_cores
from orchestrator.engine.master import System
from orchestrator.fmu_build import build_all
from orchestrator.studies.experiments import load_experiment
from plant_fmu.plant import PlantCore

EXPERIMENTS = ("sofpd-vs-pd", "regulation", "circle", "sofpd-table7")


def replay(exp_name: str, run: str, fmu_dir: Path, stop: float | None) -> dict[int, float]:
    exp = load_experiment(exp_name)
    _, spec = _spec(exp_name, run, fmu_dir)
    with System(spec) as system:
        res = system.run(exp.stop_time if stop is None else stop)
    plant, _, _ = make_cores(exp_name, run, fmu_dir)
    taus = res.signal("plant", "tau_applied", plant.n)  # row k+1: the torque over [t_k, t_k+1)
    h = spec.step_size
    qs = {}
    for substeps in (1, 2, 4, 64):
        p = PlantCore(dataclasses.replace(plant.params, substeps=substeps))
        p.reset()
        out = np.empty((len(taus) - 1, p.n))
        for k in range(len(taus) - 1):
            p.step(taus[k + 1], h)
            out[k] = p.q
        qs[substeps] = out
    return {s: float(np.max(np.abs(qs[s] - qs[64]))) for s in (1, 2, 4)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--fmus", default="fmus")
    ap.add_argument("--stop", type=float, default=None)
    args = ap.parse_args()
    fmu_dir = Path(args.fmus)
    build_all(fmu_dir)
    out = {}
    for exp_name in EXPERIMENTS:
        for c in load_experiment(exp_name).controllers:
            out[f"{exp_name}/{c.name}"] = replay(exp_name, c.name, fmu_dir, args.stop)
            print(f"{exp_name}/{c.name}", json.dumps(out[f"{exp_name}/{c.name}"]), flush=True)


if __name__ == "__main__":
    main()
