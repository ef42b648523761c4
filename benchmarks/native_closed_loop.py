"""Closed loop on built FMUs with the compiled cores against the Python path.

Runs every controller run of every experiment of ``paper`` twice, each in a
fresh process: with ``VARGAIN_NATIVE=0`` (the Python laws, references and
plant step) and with the compiled cores the FMUs ship, then compares every
recorded trace (all connected signals and the recorded gains and torques) and
prints the largest difference of the angles (rad: ``q``, ``qd``), of the
torques (N m: ``tau``, ``tau_applied``) and of every signal, and the wall
times.  Usage::

    python benchmarks/native_closed_loop.py [--fmus DIR] [--json]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

EXPERIMENTS = ("sofpd-vs-pd", "sofpd-table7", "regulation", "circle")
#: The bindings whose ``available()`` each side reports.
BINDINGS = (
    "controller_fmu.laws.sofpd_native",
    "controller_fmu.laws.laws_native",
    "reference_fmu.table3_native",
    "reference_fmu.circle_native",
)


def _child(fmu_dir: Path, out: Path) -> None:
    """Run every run of :data:`EXPERIMENTS`; save the traces and what ran to ``out``."""
    from orchestrator.engine.master import System
    from orchestrator.studies.experiments import load_experiment
    from orchestrator.studies.runs import system_spec

    arrays: dict[str, np.ndarray] = {}
    walls: dict[str, float] = {}
    for name in EXPERIMENTS:
        exp = load_experiment(name)
        for run in exp.controllers:
            spec = system_spec(exp, run.name, fmu_dir)
            with System(spec) as system:
                t0 = time.perf_counter()
                result = system.run(exp.stop_time)
                walls[f"{name}/{run.name}"] = time.perf_counter() - t0
            if not result.completed:
                raise RuntimeError(f"{name}/{run.name} failed: {result.error}")
            arrays[f"{name}/{run.name}"] = result.values
            arrays[f"{name}/{run.name}/names"] = np.array(result.names)
    import importlib

    info: dict[str, Any] = {"walls": walls}
    for module in BINDINGS:
        info[module.rsplit(".", 1)[1]] = importlib.import_module(module).available()
    np.savez(out, **arrays)
    out.with_suffix(".json").write_text(json.dumps(info))


def run_traces(fmu_dir: Path, native: bool) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """Traces of every run in a fresh process, with or without the compiled cores."""
    env = dict(os.environ, VARGAIN_NATIVE="1" if native else "0")
    with tempfile.TemporaryDirectory(prefix="vargain_native_loop_") as tmp:
        out = Path(tmp) / "traces.npz"
        subprocess.run(
            [sys.executable, __file__, "--child", str(out), "--fmus", str(fmu_dir)],
            env=env,
            check=True,
        )
        with np.load(out) as data:
            traces = {k: data[k] for k in data.files}
        info = json.loads(out.with_suffix(".json").read_text())
    return traces, info


def compare(fmu_dir: Path) -> dict[str, Any]:
    """Max |difference| of every run's traces, Python path against compiled cores."""
    py, py_info = run_traces(fmu_dir, native=False)
    nat, nat_info = run_traces(fmu_dir, native=True)
    runs: dict[str, Any] = {}
    for key, values in py.items():
        if key.endswith("/names"):
            continue
        other = nat[key]
        names = [str(x) for x in py[key + "/names"]]
        assert names == [str(x) for x in nat[key + "/names"]]
        diff = np.abs(values - other)
        angles = [k for k, x in enumerate(names) if x.split(".")[-1].startswith(("q[", "qd["))]
        torques = [k for k, x in enumerate(names) if x.split(".")[-1].startswith("tau")]
        runs[key] = {
            "max_abs_diff": float(np.max(diff)) if values.size else 0.0,
            "max_angle_diff_rad": float(np.max(diff[:, angles])) if angles else 0.0,
            "max_torque_diff_nm": float(np.max(diff[:, torques])) if torques else 0.0,
            "bit_identical": values.tobytes() == other.tobytes(),
            "samples": int(values.shape[0]),
            "signals": int(values.shape[1]),
            "wall_python_s": py_info["walls"][key],
            "wall_native_s": nat_info["walls"][key],
        }
    return {"python": py_info, "native": nat_info, "runs": runs}


def main(argv: list[str] | None = None) -> int:
    """Command line: see the module docstring."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--fmus", type=Path, default=Path("fmus"))
    parser.add_argument("--json", action="store_true")
    parser.add_argument("--child", type=Path, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.child is not None:
        _child(args.fmus, args.child)
        return 0
    res = compare(args.fmus)
    if args.json:
        print(json.dumps(res, indent=2))
        return 0
    print(f"python path: {res['python']}\ncompiled:    {res['native']}")
    for key, r in res["runs"].items():
        print(
            f"{key:28s} max|d| rad {r['max_angle_diff_rad']:.3g} N m "
            f"{r['max_torque_diff_nm']:.3g} all {r['max_abs_diff']:.3g} "
            f"identical={r['bit_identical']} "
            f"wall {r['wall_python_s']:.2f} s -> {r['wall_native_s']:.2f} s"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
