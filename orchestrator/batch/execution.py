"""Sweep execution on Dask: worker-side runs, the cluster, resumable sweeps.

Execution: every run is a task on a Dask cluster of worker *processes* with
one thread each (pythonfmu FMUs run Python inside the host process and hold
state, so two tasks must never share an FMU instance).  Each worker keeps its
loaded :class:`~orchestrator.engine.master.System` per (experiment, run, stop time)
in a module-global cache and reuses it through ``System.run`` (which resets
the FMUs), so FMUs are extracted and instantiated once per worker.
"""

from __future__ import annotations

import hashlib
import json
import os
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from orchestrator.batch.results import _append_row, flatten_metrics, read_rows, write_tables
from orchestrator.batch.spec import SweepSpec, expand, resolved_experiment, validate_targets
from orchestrator.studies.experiments import Experiment, experiment_to_dict
from vargain.errors import ConfigurationError, SimulationError

#: Dask settings for the embedded ``LocalCluster`` (only the cluster vargain starts
#: itself; a cluster behind ``--scheduler`` keeps its own configuration).  Its
#: processes share the cores with the runs, and Dask's defaults spend ~100 ms of
#: CPU per second across the driver and two idle workers on things this cluster
#: does not use (it has no dashboard): the event-loop watchdog every 20 ms
#: (``admin.tick``), the workers' statistical profiler every 10 ms, psutil
#: system monitors every 0.5 s and the nanny's memory check every 0.1 s.  With
#: these values the background is ~20 ms/s (``benchmarks/bench_tune.py`` prints
#: it).  Work stealing stays on: it balances tasks of unequal length.
LOCAL_CLUSTER_CONFIG: dict[str, Any] = {
    "distributed.admin.tick.interval": "1s",
    "distributed.worker.profile.enabled": False,
    "distributed.admin.system-monitor.interval": "5s",
    "distributed.worker.memory.monitor-interval": "1s",
}

#: Environment variable: if set, every worker appends ``run_id pid`` to that file
#: each time it starts a run (used by the tests to prove that no run is done twice).
EXEC_LOG_ENV = "VARGAIN_SWEEP_EXEC_LOG"


# ---------------------------------------------------------------------- worker side
#: Worker-local cache of loaded systems: (experiment key, run, stop time) -> System.
_WORKER_SYSTEMS: dict[tuple[str, str, float], Any] = {}


def _log_execution(run_id: str, path: str | None = None) -> None:
    path = path or os.environ.get(EXEC_LOG_ENV)
    if path:
        with open(path, "a") as fh:
            fh.write(f"{run_id} {os.getpid()}\n")
            fh.flush()
            os.fsync(fh.fileno())


def _evict(key: tuple[str, str, float]) -> None:
    system = _WORKER_SYSTEMS.pop(key, None)
    if system is not None:
        try:
            system.close()
        except Exception:  # noqa: BLE001, S110 - best effort after a fault
            pass


def run_task(task: dict[str, Any]) -> dict[str, Any]:
    """Execute one sweep run (on a Dask worker) and return its result row.

    The loaded system is cached per (experiment, run, stop time) in the
    worker process and reused through ``System.run`` (which resets the FMUs,
    and replaces an instance that failed); only after an unexpected exception
    is the system dropped and reloaded on the next run.  Every
    exception is caught: a failed run returns a row with ``status="failed"``
    and the error message.

    Parameters
    ----------
    task : dict
        ``run_id``, ``point``, ``run``, ``values``, ``overrides`` (from
        :func:`expand`) plus ``experiment`` (with resolved FMU paths),
        ``exp_key``, ``stop_time`` and ``traces`` (bool).

    Returns
    -------
    dict
        The result row; with ``traces`` a ``_trace`` entry holding the
        recorded arrays.
    """
    from orchestrator.engine.master import System
    from orchestrator.studies.metrics import run_metrics
    from orchestrator.studies.runs import system_spec

    exp: Experiment = task["experiment"]
    run = task["run"]
    stop = float(task["stop_time"])
    key = (task["exp_key"], run, stop)
    _log_execution(task["run_id"], task.get("exec_log"))
    row: dict[str, Any] = {"run_id": task["run_id"], "point": task["point"], "run": run}
    row.update(task["values"])
    t0 = time.perf_counter()
    c0 = time.process_time()
    try:
        system = _WORKER_SYSTEMS.get(key)
        if system is None:
            system = System(system_spec(exp, run, Path(".")))
            _WORKER_SYSTEMS[key] = system
        result = system.run(stop, parameters=task["overrides"])
    except Exception as exc:  # noqa: BLE001 - a failed run is a row, never a lost task
        if not isinstance(exc, (SimulationError, ConfigurationError)):
            _evict(key)  # unexpected: reload the system for the next run
        # (System.initialize recovers from its own initialization failures.)
        row.update(
            {
                "status": "failed",
                "completed": False,
                "error": f"{type(exc).__name__}: {exc}",
                "wall_time_s": time.perf_counter() - t0,
                "cpu_time_s": time.process_time() - c0,
                "worker_pid": os.getpid(),
            }
        )
        return row
    metrics = flatten_metrics(run_metrics(exp, result))
    row["status"] = "ok" if result.completed else "failed"
    row.update(metrics)
    row["cpu_time_s"] = time.process_time() - c0  # worker CPU time, incl. loading
    row["worker_pid"] = os.getpid()
    if task.get("traces"):
        row["_trace"] = {
            "time": result.time,
            "values": result.values,
            "names": np.array(result.names),
            "units": np.array(result.units),
        }
    return row


def resumes(out_dir: Path, meta_name: str, spec_hash: str, holds: str) -> bool:
    """True if ``out_dir`` holds an earlier run of the same spec (``meta_name`` matches).

    Creates ``out_dir``.  A metadata file of another spec raises
    :class:`ConfigurationError` naming both hashes (``holds`` says what the
    folder holds, e.g. ``"results of a different sweep"``).
    """
    out_dir.mkdir(parents=True, exist_ok=True)
    meta_path = out_dir / meta_name
    if not meta_path.is_file():
        return False
    try:
        meta = json.loads(meta_path.read_text())
    except json.JSONDecodeError as exc:
        raise ConfigurationError(f"{meta_path} is not valid JSON: {exc}") from None
    if meta.get("spec_hash") != spec_hash:
        raise ConfigurationError(
            f"{out_dir} holds {holds} ({meta_name} spec_hash "
            f"{str(meta.get('spec_hash'))[:12]}, this spec {spec_hash[:12]}); "
            "use another --out folder or delete that one to start over"
        )
    return True


def write_meta(meta_path: Path, meta: dict[str, Any]) -> None:
    """Write a folder's metadata file atomically (``created`` time added)."""
    meta = {**meta, "created": time.strftime("%Y-%m-%dT%H:%M:%S%z")}
    tmp = meta_path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(meta, indent=2, allow_nan=True))
    tmp.replace(meta_path)


def _prepare_dir(
    spec: SweepSpec, out_dir: Path, n_runs: int, fmus: dict[str, Any] | None = None
) -> None:
    if resumes(out_dir, "sweep.json", spec.spec_hash, "results of a different sweep"):
        return
    if (out_dir / "rows.jsonl").exists():
        raise ConfigurationError(
            f"{out_dir} has rows.jsonl but no sweep.json; cannot tell which sweep made it"
        )
    write_meta(
        out_dir / "sweep.json",
        {
            "name": spec.name,
            "source": spec.source,
            "spec_hash": spec.spec_hash,
            "n_runs": n_runs,
            "spec": spec.to_dict(),
            **(fmus or {}),
        },
    )


# ---------------------------------------------------------------------- Dask
def process_tree_cpu_s() -> float:
    """CPU seconds (user + system) of this process and all its children so far.

    With an embedded cluster that is the driver, its in-process scheduler and
    the worker processes: what the cluster costs the machine's cores.
    """
    import psutil

    me = psutil.Process()
    total = 0.0
    for proc in [me, *me.children(recursive=True)]:
        try:
            t = proc.cpu_times()
        except psutil.Error:  # a child that just exited
            continue
        total += t.user + t.system
    return total


def local_cluster(n_workers: int | None = None) -> tuple[Any, Any]:
    """A client on a new ``LocalCluster`` of single-threaded worker processes.

    Parameters
    ----------
    n_workers : int, optional
        Worker processes (default: the CPU count).

    Returns
    -------
    (Client, LocalCluster)
        Started with :data:`LOCAL_CLUSTER_CONFIG`; the nannies hand that
        configuration to their worker processes.

    Raises
    ------
    ConfigurationError
        ``n_workers < 1``.
    """
    import dask
    from distributed import Client, LocalCluster

    n = int(n_workers or os.cpu_count() or 1)
    if n < 1:
        raise ConfigurationError(f"--workers must be >= 1; got {n_workers}")
    with dask.config.set(LOCAL_CLUSTER_CONFIG):
        cluster = LocalCluster(
            n_workers=n,
            threads_per_worker=1,
            processes=True,
            dashboard_address=None,
            silence_logs=40,
        )
        return Client(cluster), cluster


def connect(
    scheduler: str | None, n_workers: int | None, *, timeout: float = 5.0
) -> tuple[Any, Any]:
    """A Dask client on ``scheduler`` or on a new embedded ``LocalCluster``.

    Parameters
    ----------
    scheduler : str or None
        ``tcp://HOST:PORT`` of a running scheduler; None starts a
        ``LocalCluster(n_workers, threads_per_worker=1, processes=True)``.
    n_workers : int or None
        Local worker processes (default: the CPU count); ignored with
        ``scheduler``.
    timeout : float
        Seconds to wait for the scheduler to answer.

    Returns
    -------
    (Client, LocalCluster or None)

    Raises
    ------
    ConfigurationError
        The scheduler does not answer, has no workers, or a worker has more
        than one thread or shares its process with another worker.
    """
    cluster = None
    if scheduler is None:
        client, cluster = local_cluster(n_workers)
    else:
        from distributed import Client

        try:
            client = Client(scheduler, timeout=timeout)
        except (OSError, TimeoutError) as exc:
            raise ConfigurationError(f"cannot reach Dask scheduler {scheduler}: {exc}") from None
        try:
            client.wait_for_workers(1, timeout=timeout)
        except (OSError, TimeoutError) as exc:
            client.close()
            raise ConfigurationError(f"Dask scheduler {scheduler} has no workers: {exc}") from None
    try:
        workers = client.scheduler_info(n_workers=-1)["workers"]
    except TypeError:  # older distributed
        workers = client.scheduler_info()["workers"]
    threaded = [a for a, w in workers.items() if w.get("nthreads", 1) != 1]
    pids = client.run(os.getpid)
    shared = len(set(pids.values())) != len(pids)
    if threaded or shared:
        close(client, cluster)
        why = (
            f"workers {', '.join(threaded)} have more than one thread"
            if threaded
            else "several workers share one process"
        )
        raise ConfigurationError(
            f"Dask scheduler {scheduler}: {why}; pythonfmu FMUs need one worker process per "
            "thread (start them with `dask worker --nthreads 1 --nworkers N ...`)"
        )
    return client, cluster


def close(client: Any, cluster: Any) -> None:
    """Close a client and its embedded cluster (best effort)."""
    for obj in (client, cluster):
        if obj is not None:
            try:
                obj.close()
            except Exception:  # noqa: BLE001, S110
                pass


# ---------------------------------------------------------------------- the sweep
def run_sweep(
    spec: SweepSpec,
    out_dir: Path,
    *,
    fmu_dir: Path,
    scheduler: str | None = None,
    n_workers: int | None = None,
    progress: bool = True,
    traces: bool = False,
    csv: bool = False,
    retry_failed: bool = False,
    flush_every: float = 10.0,
    client: Any = None,
    on_row: Callable[[dict[str, Any]], None] | None = None,
    exec_log: Path | None = None,
    fmu_kind: str = "pythonfmu",
) -> list[dict[str, Any]]:
    """Run every run of ``spec`` on Dask and write the results table.

    Parameters
    ----------
    spec : SweepSpec
        From :func:`load_sweep`.
    out_dir : Path
        Output folder: ``sweep.json``, ``rows.jsonl``, ``results.parquet``
        (``results.csv`` with ``csv``), ``traces/<run_id>.npz`` with ``traces``.
    fmu_dir : Path
        FMU folder; FMUs named by build name are built there first (in this
        process, before any worker starts).
    scheduler : str, optional
        ``tcp://HOST:PORT`` of an existing Dask scheduler (checked before any
        run); default: an embedded ``LocalCluster``.
    n_workers : int, optional
        Worker processes of the embedded cluster (default: CPU count).
    progress : bool
        Show a tqdm bar with ETA on stderr.
    traces, csv : bool
        Also write per-run traces / ``results.csv``.
    retry_failed : bool
        On resume, run again the runs recorded as failed (default: skip
        every recorded run id).
    flush_every : float
        Seconds between rewrites of ``results.parquet`` while running.
    client : distributed.Client, optional
        Use this client (its workers must be single-threaded processes)
        instead of ``scheduler``/``n_workers``; it is not closed.
    on_row : callable, optional
        Called with each finished row (in this process).
    exec_log : Path, optional
        Every worker appends ``run_id pid`` to this file when it starts a run
        (default: the ``VARGAIN_SWEEP_EXEC_LOG`` environment variable, if set).
    fmu_kind : {"pythonfmu", "standalone"}
        Which FMUs the runs load (standalone where a component has one).

    Returns
    -------
    list of dict
        The whole table (every run of the sweep recorded so far), sorted by
        run id.

    Raises
    ------
    ConfigurationError
        Invalid targets or values, a different sweep in ``out_dir``, an
        unreachable scheduler — all before any run starts.
    KeyboardInterrupt
        After the rows finished so far are written.
    """
    out_dir = Path(out_dir)
    spec = validate_targets(spec, Path(fmu_dir), fmu_kind)  # builds the FMUs here, once
    exp = resolved_experiment(spec, Path(fmu_dir), fmu_kind)
    # Worker cache key: the experiment with its FMU files (a rebuilt FMU is a new system).
    assert exp.reference is not None and exp.plant is not None
    fmu_files = sorted(
        {exp.reference.fmu, exp.plant.fmu, *(exp.controller(r).fmu for r in spec.runs)}
    )
    stamp = [(f, os.stat(f).st_mtime_ns, os.stat(f).st_size) for f in fmu_files]
    exp_key = hashlib.sha256(
        json.dumps([experiment_to_dict(exp), stamp], sort_keys=True).encode()
    ).hexdigest()[:16]
    runs = expand(spec)
    own = client is None
    cluster = None
    # An external scheduler is checked before anything is written.
    if own and scheduler is not None:
        client, cluster = connect(scheduler, n_workers)
    try:
        _prepare_dir(spec, out_dir, len(runs), {"fmu_kind": fmu_kind, "fmu_files": fmu_files})
        rows_path = out_dir / "rows.jsonl"
        done = {r["run_id"]: r for r in read_rows(rows_path)}
        if retry_failed:
            done = {k: r for k, r in done.items() if r.get("status") == "ok"}
        valid_ids = {r["run_id"] for r in runs}
        todo = [r for r in runs if r["run_id"] not in done]
        rows = [r for k, r in done.items() if k in valid_ids]
        if todo:
            if own and client is None:
                client, cluster = connect(None, n_workers)
            if traces:
                (out_dir / "traces").mkdir(exist_ok=True)
            _execute(
                client,
                todo,
                exp,
                exp_key,
                spec,
                out_dir,
                rows,
                progress=progress,
                traces=traces,
                csv=csv,
                flush_every=flush_every,
                on_row=on_row,
                exec_log=exec_log,
            )
        return write_tables(out_dir, rows, spec.targets, csv=csv)
    finally:
        if own:
            close(client, cluster)


def _execute(
    client: Any,
    todo: list[dict[str, Any]],
    exp: Experiment,
    exp_key: str,
    spec: SweepSpec,
    out_dir: Path,
    rows: list[dict[str, Any]],
    *,
    progress: bool,
    traces: bool,
    csv: bool,
    flush_every: float,
    on_row: Callable[[dict[str, Any]], None] | None,
    exec_log: Path | None = None,
) -> None:
    from distributed import as_completed

    rows_path = out_dir / "rows.jsonl"
    [exp_future] = client.scatter([exp], broadcast=True, hash=False)
    futures = {}
    for r in todo:
        task = {
            "run_id": r["run_id"],
            "point": r["point"],
            "run": r["run"],
            "values": r["values"],
            "overrides": r["overrides"],
            "exp_key": exp_key,
            "stop_time": spec.stop_time,
            "traces": traces,
            "exec_log": str(exec_log) if exec_log else None,
        }
        fut = client.submit(
            _run_scattered,
            task,
            exp_future,
            key=f"vargain-sweep-{spec.spec_hash[:10]}-{r['run_id']}-{time.time_ns()}",
            pure=False,
        )
        futures[fut] = r
    bar = None
    if progress:
        from orchestrator.engine.progress import Progress

        bar = Progress(f"sweep {spec.name}", len(todo), "run", line_per_update=True)
        if rows:
            bar.set_postfix(skipped=len(rows))
    last_flush = time.monotonic()
    n_failed = 0
    n_skipped = len(rows)
    try:
        for fut in as_completed(list(futures)):
            r = futures.pop(fut)
            try:
                row = fut.result()
            except Exception as exc:  # noqa: BLE001 - e.g. KilledWorker after retries
                row = {
                    "run_id": r["run_id"],
                    "point": r["point"],
                    "run": r["run"],
                    **r["values"],
                    "status": "failed",
                    "completed": False,
                    "error": f"{type(exc).__name__}: {exc}",
                }
            trace = row.pop("_trace", None)
            if trace is not None:
                np.savez_compressed(out_dir / "traces" / f"{row['run_id']}.npz", **trace)
            _append_row(rows_path, row)
            rows.append(row)
            if row.get("status") != "ok":
                n_failed += 1
            if on_row is not None:
                on_row(row)
            if bar is not None:
                bar.set_postfix(skipped=n_skipped, failed=n_failed)
                bar.update(1)
            if time.monotonic() - last_flush > flush_every:
                write_tables(out_dir, rows, spec.targets, csv=csv)
                last_flush = time.monotonic()
    finally:
        if bar is not None:
            bar.close()
        for fut in futures:
            fut.cancel()
        # rows.jsonl is the durable record: an interrupt that lands after a row
        # was fsynced there but before it reached ``rows`` must not lose it
        todo_ids = {r["run_id"] for r in todo}
        have = {r["run_id"] for r in rows}
        rows.extend(
            r for r in read_rows(rows_path) if r["run_id"] in todo_ids and r["run_id"] not in have
        )
        if rows:
            write_tables(out_dir, rows, spec.targets, csv=csv)


def _run_scattered(task: dict[str, Any], exp: Experiment) -> dict[str, Any]:
    return run_task({**task, "experiment": exp})
