"""Tuning throughput on Dask with 1 and 2 worker processes (a benchmark, not a test).

The same study — seeded random sampling (default: the same trial sequence for
any worker count) or TPE (``--sampler tpe``, with the torque constraint) over
Kp[1], Kv[1] of the manual PD of ``regulation``, 2 s simulated per trial —
runs on a fresh ``LocalCluster`` of N single-threaded worker processes, twice:

``cold``
    the first study on the new cluster: includes loading the FMUs once per
    worker;
``warm``
    a second study (fresh folder and SQLite storage) on the same cluster:
    every worker reuses its cached system, i.e. the throughput of a long study.

The driver's ask/tell and SQLite writes are inside the timing; cluster start-up
is not.  The load average of the machine is printed with the numbers.  Usage::

    python benchmarks/bench_tune.py [--fmus DIR] [--stop-time 2] [--trials 24] [--json]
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


def _spec(stop_time: float, trials: int, sampler: str = "random") -> Any:
    from orchestrator.tuning.spec import tune_from_dict

    constrained = sampler in ("tpe", "nsga2")
    return tune_from_dict(
        {
            "sampler": sampler,
            "name": "bench",
            "experiment": "regulation",
            "run": "pd",
            "stop_time": stop_time,
            "seed": 0,
            "trials": trials,
            **({"n_startup_trials": 8} if sampler in ("tpe", "cmaes") else {}),
            "objective": {"metric": "l2"},
            "parameters": [
                {"target": "controller.Kp[1]", "low": 2.0, "high": 100.0, "log": True},
                {"target": "controller.Kv[1]", "low": 0.2, "high": 40.0, "log": True},
            ],
            "constraints": [{"expr": "max_abs_tau[*] <= tau_max[*]"}] if constrained else [],
        },
        source="bench_tune",
    )


def measure(n_workers: int, spec: Any, fmu_dir: Path, trials: int) -> dict[str, float]:
    """Trials/s of a cold and a warm study on a new cluster of ``n_workers`` processes."""
    from distributed import Client, LocalCluster

    from orchestrator.tuning.study import finished_trials, result_of, run_tune

    cluster = LocalCluster(
        n_workers=n_workers,
        threads_per_worker=1,
        processes=True,
        dashboard_address=None,
        silence_logs=40,
    )
    client = Client(cluster)
    out: dict[str, float] = {"workers": n_workers, "trials": trials}
    try:
        with tempfile.TemporaryDirectory(prefix="vargain_bench_tune_") as tmp:
            for phase in ("cold", "warm"):
                load0 = os.getloadavg()[0]
                c0 = time.process_time()
                t0 = time.perf_counter()
                study = run_tune(
                    spec,
                    Path(tmp) / phase,
                    fmu_dir=fmu_dir,
                    trials=trials,
                    client=client,
                    progress=False,
                )
                dt = time.perf_counter() - t0
                driver_cpu = time.process_time() - c0
                done = finished_trials(study)
                failed = [t.number for t in done if t.state.name != "COMPLETE"]
                if failed or len(done) != trials:
                    raise RuntimeError(f"benchmark trials failed: {failed}")
                cpu = sum(
                    (result_of(t).get("metrics") or {}).get("cpu_time_s") or 0.0 for t in done
                )
                out[f"{phase}_s"] = dt
                out[f"{phase}_trials_per_s"] = trials / dt
                out[f"{phase}_cpu_share"] = cpu / (n_workers * dt)
                out[f"{phase}_load"] = (load0 + os.getloadavg()[0]) / 2
                out[f"{phase}_driver_ms_per_trial"] = 1000 * driver_cpu / trials
                out[f"{phase}_worker_cpu_per_trial_s"] = cpu / trials
    finally:
        client.close()
        cluster.close()
    return out


def main(argv: list[str] | None = None) -> int:
    """Measure with 1 and 2 workers and print the throughput and speed-up."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--fmus", default="fmus", help="FMU folder (built if missing)")
    parser.add_argument("--stop-time", type=float, default=2.0)
    parser.add_argument("--trials", type=int, default=24)
    parser.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    parser.add_argument(
        "--sampler",
        default="random",
        choices=("random", "tpe"),
        help="random (default): the same trial sequence for every worker count, so "
        "the numbers compare equal work; tpe: the shipped studies' sampler (its trials "
        "depend on the order results arrive)",
    )
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)

    from orchestrator.tuning.study import validate_against_fmus

    spec = _spec(args.stop_time, args.trials, args.sampler)
    fmu_dir = Path(args.fmus)
    validate_against_fmus(spec, fmu_dir)  # build the FMUs once, before any worker starts
    results = [measure(n, spec, fmu_dir, args.trials) for n in args.workers]
    base = results[0]
    for r in results:
        for phase in ("cold", "warm"):
            r[f"{phase}_speedup"] = r[f"{phase}_trials_per_s"] / base[f"{phase}_trials_per_s"]
    if args.json:
        print(json.dumps(results, indent=2))
        return 0
    print(
        f"tuning throughput: {args.trials} {args.sampler} trials (regulation/pd, Kp[1], Kv[1]), "
        f"{args.stop_time:g} s simulated each"
    )
    print(
        f"{'workers':>7}  {'cold trials/s':>13}  {'speed-up':>8}  {'warm trials/s':>13}  "
        f"{'speed-up':>8}  worker CPU share (cold / warm)  load avg (cold / warm)  "
        "driver CPU ms/trial (warm)  worker CPU s/trial (warm)"
    )
    for r in results:
        print(
            f"{r['workers']:7.0f}  {r['cold_trials_per_s']:13.2f}  {r['cold_speedup']:7.2f}x  "
            f"{r['warm_trials_per_s']:13.2f}  {r['warm_speedup']:7.2f}x  "
            f"{r['cold_cpu_share']:.2f} / {r['warm_cpu_share']:.2f}"
            f"                      {r['cold_load']:.1f} / {r['warm_load']:.1f}"
            f"              {r['warm_driver_ms_per_trial']:.0f}"
            f"                         {r['warm_worker_cpu_per_trial_s']:.3f}"
        )
    print(f"{os.cpu_count()} CPUs (other processes on the machine lower the speed-up)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
