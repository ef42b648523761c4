"""Sweep throughput, per-run overhead and memory vs runs (a benchmark, not a test).

A payload sweep of ``sofpd-vs-pd`` (SOF-PD and classic PD, ``--runs`` runs in
all, ``--stop-time`` simulated each) runs on a cluster of single-threaded
worker processes, once per engine tree given (``--trees``: the worktree of
this branch and, e.g., one of the previous HEAD), each in its own child
process with that tree on ``PYTHONPATH``, so both are measured side by side in
one invocation.  For every sweep it reports

``efficiency``
    ideal / wall, where ideal = the same runs stepped back to back in one
    process / workers.  The stepping time per run is measured right before
    and right after the sweep in a separate process on ``--ideal-sample`` runs
    spread over the sweep (``ideal``: the mean of the two; ``after/before``:
    their ratio, the machine's drift over the sweep) and, for reference,
    summed over the sweep's own rows (``ideal_rows``: the stepping the workers
    did);
``eff(N at once)``, ``N at once x``
    the same against the stepping of the ideal sample in N (= workers)
    processes at once, after the sweep: what the machine gives N processes
    (``N at once x``: N x alone / at once, N if its cores scale perfectly);
``overhead``
    the worker time per run that is not stepping: ``init_overhead_ms``, the
    reset and initialization of a reused ``System`` (``System.run`` minus its
    stepping, in the ideal sample); ``run_overhead_median_ms``, the run task
    minus its stepping in the sweep's workers (median; the mean, which counts
    loading the FMUs, is in the JSON; the previous engine times no task); and
    all in, ``cost_overhead_ms`` = workers x wall / runs - stepping per run;
``cpu_efficiency``, ``cpu_overhead_ms``
    the same on CPU time, which a shared machine's load does not distort:
    N x (stepping CPU per run, from the ideal sample) / CPU used by the driver,
    the scheduler and the workers (with their nannies) during the sweep; and
    that CPU per run minus the stepping CPU per run;
``first_row_s``
    from the call of ``run_sweep`` to the first row in the driver;
``driver_rss_mb``, ``scheduler_rss_mb``
    peak resident memory, sampled every 0.2 s (with the embedded cluster the
    scheduler lives in the driver process: one number); the benchmark keeps
    sums and one float per run of the rows it is handed, not the rows;
``output_mb``
    bytes in the output folder.

Cluster start-up is not timed (the embedded cluster's workers import the
engine when it starts; with ``--external`` the workers are started with
``--preload orchestrator.batch.preload`` where the tree has it); loading the
FMUs in the workers is.  A relative
``--fmus`` folder is each tree's own (its FMUs are built from its sources).
``--external`` runs the sweeps on ``dask scheduler`` + ``dask worker --nworkers N
--nthreads 1`` processes instead of the embedded cluster.  The machine is
shared: the load average is printed, compare ratios from one invocation.
Usage::

    python benchmarks/bench_sweep.py --fmus fmus --runs 1000 --stop-time 1 \\
        --trees . /path/to/previous/head [--workers 2] [--external] [--json]
"""

from __future__ import annotations

import argparse
import array
import json
import os
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any


def _spec_dict(n_runs: int, stop_time: float) -> dict[str, Any]:
    points = max(1, n_runs // 2)
    return {
        "name": "bench",
        "experiment": "sofpd-vs-pd",
        "runs": ["sofpd", "pd"],
        "stop_time": stop_time,
        "parameters": [
            {"target": "plant.payload", "range": {"start": 0.0, "stop": 1.5, "num": points}}
        ],
    }


# ---------------------------------------------------------------------- child: ideal
def _ideal(args: argparse.Namespace) -> dict[str, Any]:
    """Stepping time per run, runs back to back in this process (a sample of the sweep)."""
    from orchestrator.batch.spec import expand, resolved_experiment, sweep_from_dict
    from orchestrator.engine.master import System
    from orchestrator.studies.runs import system_spec

    spec = sweep_from_dict(_spec_dict(args.runs, args.stop_time), source="bench_sweep")
    exp = resolved_experiment(spec, Path(args.fmus), args.fmu_kind)
    runs = expand(spec)
    k = min(len(runs), args.ideal_sample)
    sample = [runs[(i * len(runs)) // k] for i in range(k)]
    systems: dict[str, Any] = {}
    stepping = 0.0
    for run in spec.runs:  # warm: loading is neither stepping nor per-run overhead
        systems[run] = System(system_spec(exp, run, Path(".")))
        systems[run].run(spec.stop_time)
    stepping_cpu = 0.0
    t0, c0 = time.perf_counter(), time.process_time()
    try:
        for r in sample:
            w1, c1 = time.perf_counter(), time.process_time()
            res = systems[r["run"]].run(spec.stop_time, parameters=r["overrides"])
            wall, cpu = time.perf_counter() - w1, time.process_time() - c1
            stepping += res.wall_time
            stepping_cpu += cpu * res.wall_time / wall  # the stepping's share of the run's CPU
    finally:
        for s in systems.values():
            s.close()
    return {
        "sample": k,
        "stepping_per_run_s": stepping / k,
        "stepping_cpu_per_run_s": stepping_cpu / k,
        "init_overhead_s": (time.perf_counter() - t0 - stepping) / k,
        "init_overhead_cpu_s": (time.process_time() - c0 - stepping_cpu) / k,
    }


def _tree_cpu_s(roots: list[int]) -> float:
    """CPU seconds of some processes and all their descendants (those alive now)."""
    import psutil

    seen: set[int] = set()
    total = 0.0
    for pid in roots:
        try:
            root = psutil.Process(pid)
            procs = [root, *root.children(recursive=True)]
        except psutil.Error:
            continue
        for proc in procs:
            if proc.pid in seen:
                continue
            seen.add(proc.pid)
            try:
                t = proc.cpu_times()
            except psutil.Error:
                continue
            total += t.user + t.system
    return total


# ---------------------------------------------------------------------- child: sweep
class _Peak:
    """Peak RSS of some processes, sampled in a thread."""

    def __init__(self, pids: dict[str, int | None]) -> None:
        import psutil

        self.procs = {k: psutil.Process(p) for k, p in pids.items() if p}
        self.peak = dict.fromkeys(self.procs, 0)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, daemon=True)
        self._thread.start()

    def _loop(self) -> None:
        while not self._stop.wait(0.2):
            self.sample()

    def sample(self) -> None:
        for k, p in self.procs.items():
            try:
                self.peak[k] = max(self.peak[k], p.memory_info().rss)
            except Exception:  # noqa: BLE001, S112 - a process that just exited
                continue

    def stop(self) -> dict[str, float]:
        self._stop.set()
        self._thread.join()
        self.sample()
        return {f"{k}_rss_mb": v / 2**20 for k, v in self.peak.items()}


def _external(args: argparse.Namespace, tmp: Path) -> tuple[str, list[Any], int]:
    dask_bin = Path(sys.executable).with_name("dask")
    sched_file = tmp / "scheduler.json"
    env = dict(os.environ)
    sched = subprocess.Popen(
        [str(dask_bin), "scheduler", "--no-dashboard", "--port", "0",
         "--scheduler-file", str(sched_file)],
        env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True,
    )  # fmt: skip
    deadline = time.monotonic() + 60
    while not sched_file.is_file() and time.monotonic() < deadline:
        time.sleep(0.1)
    address = json.loads(sched_file.read_text())["address"]
    preload = ["--preload", "orchestrator.batch.preload"] if _has_preload() else []
    workers = subprocess.Popen(
        [str(dask_bin), "worker", address, "--nworkers", str(args.workers), "--nthreads", "1",
         "--no-dashboard", *preload],
        env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True,
    )  # fmt: skip
    return address, [workers, sched], sched.pid


def _sweep(args: argparse.Namespace) -> dict[str, Any]:
    import inspect

    from distributed import Client

    from orchestrator.batch import execution
    from orchestrator.batch.spec import resolved_experiment, sweep_from_dict

    spec = sweep_from_dict(_spec_dict(args.runs, args.stop_time), source="bench_sweep")
    resolved_experiment(spec, Path(args.fmus))  # build the FMUs before any worker starts
    tmp = Path(tempfile.mkdtemp(prefix="vargain_bench_sweep_"))
    procs: list[Any] = []
    scheduler_pid = None
    try:
        if args.external:
            address, procs, scheduler_pid = _external(args, tmp)
            client = Client(address, timeout=30)
            client.wait_for_workers(args.workers, timeout=60)
            cluster = None
            if _has_plugins():  # this branch's workers get the lean settings
                from orchestrator.batch.workers import register_lean_plugins

                register_lean_plugins(client, execution.LOCAL_CLUSTER_CONFIG)
        else:
            client, cluster = execution.local_cluster(args.workers)
        first: list[float] = []
        # sums and one float per run, not the rows: the driver's memory is measured
        tally = {"runs": 0, "failed": 0, "stepping": 0.0, "timed": 0}
        over = array.array("d")

        def on_row(row: dict[str, Any]) -> None:
            if not first:
                first.append(time.perf_counter())
            tally["runs"] += 1
            tally["failed"] += row.get("status") != "ok"
            stepping = row.get("wall_time_s") or 0.0
            tally["stepping"] += stepping
            if row.get("task_time_s") is not None:
                tally["timed"] += 1
                over.append(row["task_time_s"] - stepping)

        def on_batch(table: Any) -> None:  # the same sums from the columns
            if not first:
                first.append(time.perf_counter())
            cols = table.select(["status", "wall_time_s", "task_time_s"]).to_pydict()
            for status, stepping, task in zip(*cols.values(), strict=True):
                tally["runs"] += 1
                tally["failed"] += status != "ok"
                tally["stepping"] += stepping or 0.0
                tally["timed"] += 1
                over.append(task - (stepping or 0.0))

        peak = _Peak({"driver": os.getpid(), "scheduler": scheduler_pid})
        kwargs: dict[str, Any] = {"client": client, "progress": False}
        params = inspect.signature(execution.run_sweep).parameters
        if "on_batch" in params:  # this branch: the rows of a batch as an Arrow table
            kwargs["on_batch"] = on_batch
        else:
            kwargs["on_row"] = on_row
        if "return_table" in params:
            kwargs["return_table"] = False
        if args.fmu_kind != "pythonfmu":
            kwargs["fmu_kind"] = args.fmu_kind
        out = tmp / "out"
        roots = [os.getpid(), *(p.pid for p in procs)]
        cpu0 = _tree_cpu_s(roots)
        t0 = time.perf_counter()
        execution.run_sweep(spec, out, fmu_dir=Path(args.fmus), **kwargs)
        wall = time.perf_counter() - t0
        tree_cpu = _tree_cpu_s(roots) - cpu0
        mem = peak.stop()
        client.close()
        if cluster is not None:
            cluster.close()
    finally:
        for p in procs:
            p.terminate()
        for p in procs:
            try:
                p.wait(timeout=30)
            except subprocess.TimeoutExpired:
                p.kill()
    size = sum(f.stat().st_size for f in out.rglob("*") if f.is_file())
    parts = len(list(out.glob("results.parquet/part-*.parquet")))
    shutil.rmtree(tmp, ignore_errors=True)
    failed = tally["failed"]
    n = tally["runs"]
    stepping = tally["stepping"]
    if tally["timed"] == n:
        ordered = sorted(over)
        run_over, run_over_median = sum(ordered) / n, ordered[n // 2]
    else:  # the previous engine times no task: see the ideal child's init_overhead_ms
        run_over = run_over_median = None
    return {
        "runs": n,
        "failed": failed,
        "wall_s": wall,
        "first_row_s": first[0] - t0 if first else None,
        "stepping_per_run_s": stepping / n,
        "ideal_rows_s": stepping / args.workers,
        "run_overhead_ms": None if run_over is None else 1e3 * run_over,
        "run_overhead_median_ms": None if run_over_median is None else 1e3 * run_over_median,
        "cost_overhead_ms": 1e3 * (args.workers * wall / n - stepping / n),
        "output_mb": size / 2**20,
        "parts": parts,
        "tree_cpu_s": tree_cpu,
        **mem,
    }


def _has_preload() -> bool:
    import importlib.util

    return importlib.util.find_spec("orchestrator.batch.preload") is not None


def _has_plugins() -> bool:
    try:
        import orchestrator.batch.workers  # noqa: F401
    except ImportError:
        return False
    return True


# ---------------------------------------------------------------------- parent
def _child(tree: Path, mode: str, args: argparse.Namespace) -> dict[str, Any]:
    return _children(tree, mode, args, 1)[0]


def _children(tree: Path, mode: str, args: argparse.Namespace, n: int) -> list[dict[str, Any]]:
    """``n`` children running ``mode`` at the same time."""
    env = {**os.environ, "PYTHONPATH": str(tree)}
    cmd = [sys.executable, str(Path(__file__).resolve()), "--child", mode,
           "--fmus", str((tree / args.fmus).resolve()), "--runs", str(args.runs),
           "--stop-time", str(args.stop_time), "--workers", str(args.workers),
           "--ideal-sample", str(args.ideal_sample)]  # fmt: skip
    if args.external:
        cmd.append("--external")
    if args.fmu_kind != "pythonfmu":
        cmd += ["--fmu-kind", args.fmu_kind]
    procs = [
        subprocess.Popen(
            cmd, env=env, cwd=str(tree), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
        )
        for _ in range(n)
    ]
    results = []
    for p in procs:
        out, err = p.communicate()
        if p.returncode != 0:
            raise RuntimeError(f"{mode} in {tree} failed:\n{err[-3000:]}")
        results.append(json.loads(out.strip().splitlines()[-1]))
    return results


def main(argv: list[str] | None = None) -> int:
    """Run the sweep once per tree (each after its ideal sample) and print the table."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--fmus", default="fmus", help="FMU folder (built if missing; relative: in each tree)"
    )
    parser.add_argument("--runs", type=int, default=1000, help="runs (sofpd + pd, payload grid)")
    parser.add_argument("--stop-time", type=float, default=1.0)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--external", action="store_true", help="dask scheduler + dask worker")
    parser.add_argument("--fmu-kind", default="pythonfmu", choices=("pythonfmu", "standalone"))
    parser.add_argument("--ideal-sample", type=int, default=100, help="runs stepped for ideal")
    parser.add_argument("--trees", nargs="+", default=["."], help="engine trees to compare")
    parser.add_argument("--json", action="store_true")
    parser.add_argument("--child", choices=("ideal", "sweep"), help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.child == "ideal":
        print(json.dumps(_ideal(args)))
        return 0
    if args.child == "sweep":
        print(json.dumps(_sweep(args)))
        return 0
    results = []
    for tree in args.trees:
        load0 = os.getloadavg()[0]
        # the ideal sample before and after the sweep (the machine's speed drifts by
        # ±20 % over minutes): their mean is the ideal, their ratio is printed
        before = _child(Path(tree).resolve(), "ideal", args)
        res = _child(Path(tree).resolve(), "sweep", args)
        after = _child(Path(tree).resolve(), "ideal", args)
        ideal = {k: (before[k] + after[k]) / 2 for k in before}
        res["ideal_drift"] = after["stepping_per_run_s"] / before["stepping_per_run_s"]
        # what this machine gives `workers` processes stepping at once (its cores
        # may not scale: shared caches, SMT siblings, a hypervisor)
        together = _children(Path(tree).resolve(), "ideal", args, args.workers)
        res["together_stepping_per_run_ms"] = (
            1e3 * sum(c["stepping_per_run_s"] for c in together) / len(together)
        )
        ideal_s = ideal["stepping_per_run_s"] * res["runs"] / args.workers
        res.update(
            tree=str(tree),
            ideal_s=ideal_s,
            efficiency=ideal_s / res["wall_s"],
            efficiency_rows=res["ideal_rows_s"] / res["wall_s"],
            efficiency_together=res["together_stepping_per_run_ms"]
            * 1e-3
            * res["runs"]
            / args.workers
            / res["wall_s"],
            machine_scaling=args.workers
            * ideal["stepping_per_run_s"]
            / (1e-3 * res["together_stepping_per_run_ms"]),
            ideal_stepping_per_run_ms=1e3 * ideal["stepping_per_run_s"],
            init_overhead_ms=1e3 * ideal["init_overhead_s"],
            init_overhead_cpu_ms=1e3 * ideal["init_overhead_cpu_s"],
            cpu_efficiency=ideal["stepping_cpu_per_run_s"] * res["runs"] / res["tree_cpu_s"],
            cpu_per_run_ms=1e3 * res["tree_cpu_s"] / res["runs"],
            cpu_overhead_ms=1e3
            * (res["tree_cpu_s"] / res["runs"] - ideal["stepping_cpu_per_run_s"]),
            stepping_cpu_per_run_ms=1e3 * ideal["stepping_cpu_per_run_s"],
            load_before=load0,
            load_after=os.getloadavg()[0],
        )
        results.append(res)
    if args.json:
        print(json.dumps(results, indent=2))
        return 0
    where = "external dask scheduler + workers" if args.external else "embedded LocalCluster"
    print(
        f"sweep: {args.runs} runs x {args.stop_time:g} s (sofpd-vs-pd payload grid), "
        f"{args.workers} workers, {where}"
    )
    cols = (
        ("wall_s", "wall s", "8.1f"),
        ("ideal_s", "ideal s", "8.1f"),
        ("efficiency", "eff", "5.2f"),
        ("efficiency_rows", "eff(rows)", "9.2f"),
        ("efficiency_together", "eff(N at once)", "14.2f"),
        ("machine_scaling", "N at once x", "11.2f"),
        ("first_row_s", "1st row s", "9.2f"),
        ("cpu_efficiency", "cpu eff", "7.2f"),
        ("cpu_overhead_ms", "cpu ovh ms", "10.2f"),
        ("init_overhead_cpu_ms", "init cpu ms", "11.2f"),
        ("run_overhead_median_ms", "run ovh ms", "10.2f"),
        ("cost_overhead_ms", "all ovh ms", "10.2f"),
        ("ideal_stepping_per_run_ms", "step ms", "7.2f"),
        ("ideal_drift", "after/before", "12.2f"),
        ("driver_rss_mb", "driver MB", "9.0f"),
        ("scheduler_rss_mb", "sched MB", "8.0f"),
        ("output_mb", "out MB", "7.2f"),
        ("load_before", "load", "5.1f"),
    )
    print("  ".join(f"{head:>{max(len(head), 6)}}" for _, head, _ in cols) + "  tree")
    for r in results:
        cells = []
        for key, head, fmt in cols:
            v = r.get(key)
            cells.append(f"{'-' if v is None else format(v, fmt):>{max(len(head), 6)}}")
        print("  ".join(cells) + f"  {r['tree']}")
    if len(results) > 1:
        base = results[-1]
        for r in results[:-1]:
            print(
                f"{r['tree']} vs {base['tree']}: wall x{base['wall_s'] / r['wall_s']:.2f} faster, "
                f"efficiency {r['efficiency']:.2f} vs {base['efficiency']:.2f}"
            )
    print(f"{os.cpu_count()} CPUs; load average {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
