"""Tuning throughput on Dask with 1 and 2 worker processes (a benchmark, not a test).

The same study — seeded random sampling (default: the same trial sequence for
any worker count) or TPE (``--sampler tpe``, with the torque constraint) over
Kp[1], Kv[1] of the manual PD of ``regulation``, 10 s simulated per trial (as
in the shipped rotradi3 studies; ``--stop-time``) —
runs on a fresh ``LocalCluster`` of N single-threaded worker processes, twice:

``cold``
    the first study on the new cluster: includes loading the FMUs once per
    worker;
``warm``
    a second study (fresh folder and SQLite storage) on the same cluster:
    every worker reuses its cached system, i.e. the throughput of a long study.

The measurement is repeated ``--repeats`` times, alternating between the
worker counts, and the speed-up is the median over the rounds, so that load
from other processes on a shared machine hits both sides alike.

The driver's ask/tell and SQLite writes are inside the timing; cluster start-up
is not.  The load average of the machine is printed with the numbers.  Usage::

    python benchmarks/bench_tune.py [--fmus DIR] [--stop-time 10] [--trials 24] [--repeats 3]
                                    [--sampler random|tpe] [--json]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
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


def _cluster(n_workers: int) -> tuple[Any, Any]:
    """The cluster ``vargain tune --workers N`` starts (same Dask settings)."""
    from orchestrator.batch.execution import local_cluster

    return local_cluster(n_workers)


def _study(client: Any, spec: Any, fmu_dir: Path, out: Path, trials: int) -> dict[str, float]:
    """One study into a fresh folder: trials/s, worker CPU share, CPU per trial."""
    from orchestrator.tuning.study import finished_trials, result_of, run_tune

    n_workers = len(client.scheduler_info()["workers"])
    load0 = os.getloadavg()[0]
    c0 = time.process_time()
    t0 = time.perf_counter()
    study = run_tune(spec, out, fmu_dir=fmu_dir, trials=trials, client=client, progress=False)
    dt = time.perf_counter() - t0
    driver_cpu = time.process_time() - c0
    done = finished_trials(study)
    failed = [t.number for t in done if t.state.name != "COMPLETE"]
    if failed or len(done) != trials:
        raise RuntimeError(f"benchmark trials failed: {failed}")
    cpu = sum((result_of(t).get("metrics") or {}).get("cpu_time_s") or 0.0 for t in done)
    return {
        "trials_per_s": trials / dt,
        "cpu_share": cpu / (n_workers * dt),
        "load": (load0 + os.getloadavg()[0]) / 2,
        "driver_ms_per_trial": 1000 * driver_cpu / trials,
        "worker_cpu_per_trial_s": cpu / trials,
    }


_SPIN = "n = 0\nfor i in range({n}):\n    n += i * i % 7\n"


def machine_speedup(iterations: int = 12_000_000) -> float:
    """The machine's own 2-process speed-up: a fixed pure-Python loop, alone vs two at once.

    The ceiling the tuner's speed-up is measured against: on a VM whose two
    vCPUs do not deliver twice the work of one (a busy host, shared physical
    cores), no scheduler can reach 2x.
    """
    import subprocess

    code = _SPIN.format(n=iterations)

    def wall(k: int) -> float:
        t0 = time.perf_counter()
        procs = [subprocess.Popen([sys.executable, "-c", code]) for _ in range(k)]
        for p in procs:
            p.wait()
        return time.perf_counter() - t0

    return 2.0 * wall(1) / wall(2)


def background_ms_per_s(seconds: float = 2.0) -> float:
    """CPU per second of this process and its children while the cluster is idle."""
    from orchestrator.batch.execution import process_tree_cpu_s as cpu

    time.sleep(0.5)  # let the workers settle
    c0 = cpu()
    time.sleep(seconds)
    return 1000.0 * (cpu() - c0) / seconds


def measure(
    worker_counts: list[int], spec: Any, fmu_dir: Path, trials: int, repeats: int
) -> list[dict[str, Any]]:
    """``repeats`` rounds; each round, per worker count, a new cluster runs a cold and a warm study.

    The rounds alternate between the worker counts (one cluster up at a time,
    so no idle scheduler shares the driver process), so that each pair of
    measurements sees about the same load from other processes.
    """
    out: dict[int, dict[str, Any]] = {
        n: {"workers": n, "trials": trials, "cold": [], "warm": [], "background": []}
        for n in worker_counts
    }
    machine = []
    with tempfile.TemporaryDirectory(prefix="vargain_bench_tune_") as tmp:
        for rep in range(repeats):
            machine.append(machine_speedup())
            for n in worker_counts:
                client, cluster = _cluster(n)
                try:
                    out[n]["background"].append(background_ms_per_s())
                    for phase in ("cold", "warm"):
                        folder = Path(tmp) / f"{phase}{n}-{rep}"
                        out[n][phase].append(_study(client, spec, fmu_dir, folder, trials))
                finally:
                    client.close()
                    cluster.close()
    for n in worker_counts:
        out[n]["machine_speedups"] = machine
    return [out[n] for n in worker_counts]


def main(argv: list[str] | None = None) -> int:
    """Measure with 1 and 2 workers and print the throughput and speed-up."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--fmus", default="fmus", help="FMU folder (built if missing)")
    parser.add_argument(
        "--stop-time",
        type=float,
        default=10.0,
        help="s simulated per trial (10: the shipped studies)",
    )
    parser.add_argument("--trials", type=int, default=24)
    parser.add_argument("--repeats", type=int, default=3, help="warm studies per worker count")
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
    results = measure(args.workers, spec, fmu_dir, args.trials, args.repeats)
    base = results[0]
    for r in results:
        for phase in ("cold", "warm"):
            pairs = [
                a["trials_per_s"] / b["trials_per_s"]
                for a, b in zip(r[phase], base[phase], strict=True)
            ]
            r[f"{phase}_speedups"] = pairs
            r[f"{phase}_speedup"] = statistics.median(pairs)
            r[f"{phase}_trials_per_s"] = statistics.median(x["trials_per_s"] for x in r[phase])
    if args.json:
        print(json.dumps(results, indent=2))
        return 0
    print(
        f"tuning throughput: {args.trials} {args.sampler} trials (regulation/pd, Kp[1], Kv[1]), "
        f"{args.stop_time:g} s simulated each; medians over {args.repeats} alternating rounds"
    )
    print(
        f"{'workers':>7}  {'cold trials/s':>13}  {'speed-up':>8}  {'warm trials/s':>13}  "
        f"{'speed-up':>8}  warm speed-up per round  worker CPU share  load avg  "
        "driver CPU ms/trial  worker CPU s/trial  idle cluster CPU ms/s"
    )
    for r in results:
        w = r["warm"]
        print(
            f"{r['workers']:7.0f}  {r['cold_trials_per_s']:13.2f}  {r['cold_speedup']:7.2f}x  "
            f"{r['warm_trials_per_s']:13.2f}  {r['warm_speedup']:7.2f}x  "
            f"{' '.join(f'{x:.2f}' for x in r['warm_speedups']):23s}  "
            f"{statistics.median(x['cpu_share'] for x in w):16.2f}  "
            f"{statistics.median(x['load'] for x in w):8.1f}  "
            f"{statistics.median(x['driver_ms_per_trial'] for x in w):19.0f}  "
            f"{statistics.median(x['worker_cpu_per_trial_s'] for x in w):18.3f}  "
            f"{statistics.median(r['background']):21.0f}"
        )
    m = results[0]["machine_speedups"]
    print(
        f"machine ceiling (a pure-Python loop, 1 vs 2 processes): median "
        f"{statistics.median(m):.2f}x (per round: {' '.join(f'{x:.2f}' for x in m)})"
    )
    print(f"{os.cpu_count()} CPUs (other processes on the machine lower the speed-up)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
