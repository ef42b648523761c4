"""Sweep execution on Dask: worker-side runs, the cluster, resumable sweeps.

Execution: runs are grouped into *batches* (consecutive runs, sized from
their measured cost to :data:`BATCH_SECONDS` of work), each batch one Dask
task, at most :data:`TASKS_PER_WORKER` tasks per worker thread in flight: the
driver and the scheduler hold a bounded number of futures whatever the number
of runs.  The workers are *processes* with one thread each (pythonfmu FMUs
run Python inside the host process and hold state, so two tasks must never
share an FMU instance).  Each worker keeps its loaded
:class:`~orchestrator.engine.master.System` per (experiment, run, stop time)
in a module-global cache and reuses it through ``System.run`` (which resets
or restores the FMUs), so FMUs are extracted and instantiated once per
worker.  Every finished batch is appended to the results dataset as one
Parquet part (:class:`~orchestrator.batch.results.PartWriter`).
"""

from __future__ import annotations

import collections
import dataclasses
import hashlib
import itertools
import json
import math
import os
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from orchestrator.batch.results import (
    PartWriter,
    dataset,
    migrate_rows,
    read_results,
    rows_table,
    write_csv,
)
from orchestrator.batch.spec import SweepSpec, resolved_experiment, typed_targets
from orchestrator.studies.experiments import Experiment, experiment_to_dict
from orchestrator.studies.parameters import complete
from vargain.errors import ConfigurationError, SimulationError

if TYPE_CHECKING:
    from orchestrator.engine.master import SimulationResult

#: Lean Dask settings for the workers (and the embedded cluster's scheduler).
#: The worker processes share the cores with the runs, and Dask's defaults
#: spend ~100 ms of CPU per second across the driver and two idle workers on
#: things a sweep does not use: the event-loop watchdog every 20 ms
#: (``admin.tick``), the workers' statistical profiler every 10 ms, psutil
#: system monitors every 0.5 s and the nanny's memory check every 0.1 s.  With
#: these values the background is ~20 ms/s (``benchmarks/bench_tune.py`` prints
#: it).  The embedded cluster starts with them; on any cluster :func:`connect`
#: registers :class:`~orchestrator.batch.workers.LeanWorkerPlugin` and
#: :class:`~orchestrator.batch.workers.LeanNannyPlugin`, which
#: apply them to workers (and nannies) already running and to every worker that
#: joins later.  Work stealing stays on: it balances tasks of unequal length.
LOCAL_CLUSTER_CONFIG: dict[str, Any] = {
    "distributed.admin.tick.interval": "1s",
    "distributed.worker.profile.enabled": False,
    "distributed.admin.system-monitor.interval": "5s",
    "distributed.worker.memory.monitor-interval": "1s",
}

#: Environment variable: if set, every worker appends ``run_id pid`` to that file
#: each time it starts a run (used by the tests to prove that no run is done twice).
EXEC_LOG_ENV = "VARGAIN_SWEEP_EXEC_LOG"

#: Target worker time of one task (s): batches are sized from the measured
#: per-run cost so that a task does about this much work.
BATCH_SECONDS = 2.0
#: Most runs in one batch, however cheap they are: the driver holds a finished
#: batch's rows until its part is written, so this bounds its memory when runs
#: take a fraction of a ms.
MAX_BATCH_RUNS = 2500
#: Tasks in flight per worker thread (one running, one queued behind it).
TASKS_PER_WORKER = 2
#: Per-run costs the batch size is estimated from (the median of the last ones).
_COST_WINDOW = 256
#: Seconds between two looks at the cluster's worker threads (the window follows them).
_RESIZE_EVERY = 5.0


# ---------------------------------------------------------------------- worker side
#: Worker-local cache of loaded systems: (experiment key, run, stop time) -> System.
_WORKER_SYSTEMS: dict[tuple[str, str, float], Any] = {}


def _log_execution(run_id: str, path: str | None = None) -> None:
    """Append ``run_id pid`` to ``path`` (None: :data:`EXEC_LOG_ENV`'s file; "": none)."""
    if path is None:
        path = os.environ.get(EXEC_LOG_ENV)
    if path:
        with open(path, "a") as fh:
            fh.write(f"{run_id} {os.getpid()}\n")
            fh.flush()
            os.fsync(fh.fileno())


#: Modules a worker imports for its first batch (numpy, fmpy, pydantic and the
#: engine: ~0.3 s), imported ahead by :func:`import_run_modules`.
_RUN_MODULES = (
    "orchestrator.studies.experiments",
    "orchestrator.studies.runs",
    "orchestrator.studies.metrics",
    "orchestrator.engine.master",
    "fmpy",
)


def import_run_modules() -> None:
    """On a worker: import :data:`_RUN_MODULES` and make a table of one row
    (pyarrow imports pandas on its first conversion: ~0.4 s).

    The embedded cluster's workers do it when the cluster starts
    (:func:`local_cluster`); ``dask worker --preload orchestrator.batch.preload``
    does it in the workers of an external cluster; in workers that did neither,
    :func:`run_sweep` has it done while the driver prepares the sweep.
    """
    import importlib

    for name in _RUN_MODULES:
        importlib.import_module(name)
    rows_table([{"run_id": "", "x": 0.0}])


def _warm_workers(client: Any) -> None:
    """Have every worker import what its first run needs; nothing waits for it.

    The driver validates, resolves and opens the results meanwhile; otherwise
    the workers' imports come after that, when the run table is scattered and
    the first batches arrive.  ``Client.run`` (in a thread of the driver's: it
    returns when the workers have imported) runs outside the task queue, so
    the batches still start in the order they are submitted.
    """

    def warm() -> None:
        try:
            client.run(import_run_modules)
        except Exception:  # noqa: BLE001, S110 - an optimisation only: the runs import anyway
            pass

    threading.Thread(target=warm, name="vargain-warm-workers", daemon=True).start()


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
        :func:`~orchestrator.batch.spec.expand`) plus ``experiment`` (with
        resolved FMU paths), ``exp_key``, ``stop_time`` and ``traces`` (bool).

    Returns
    -------
    dict
        The result row; with ``traces`` a ``_trace`` entry holding the
        recorded arrays.
    """
    row, result, _ = execute_run(task)
    (row,) = _with_metrics(task["experiment"], [(row, result)], traces=bool(task.get("traces")))
    return row


def execute_run(task: dict[str, Any]) -> tuple[dict[str, Any], SimulationResult | None, float]:
    """Run one sweep run: its row without the metrics, its result, and the seconds
    spent loading the system (0 if the worker had it).

    The row of a run that raised is complete (``status="failed"``, the error)
    and comes with no result.  See :func:`run_task`.
    """
    from orchestrator.engine.master import System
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
    loading = 0.0
    try:
        system = _WORKER_SYSTEMS.get(key)
        if system is None:
            system = System(system_spec(exp, run, Path(".")))
            _WORKER_SYSTEMS[key] = system
            loading = time.perf_counter() - t0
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
        return row, None, loading
    row["status"] = "ok" if result.completed else "failed"
    row["cpu_time_s"] = time.process_time() - c0  # worker CPU time, incl. loading
    row["worker_pid"] = os.getpid()
    return row, result, loading


def _with_metrics(
    exp: Experiment,
    done: list[tuple[dict[str, Any], SimulationResult | None]],
    *,
    traces: bool,
) -> list[dict[str, Any]]:
    """The rows of runs :func:`execute_run` did, with their metrics as columns (one
    stack of arrays, :func:`~orchestrator.studies.metrics.run_metrics_many` with
    ``flat=True``), in order.

    The time the metrics took is shared equally among the rows' ``cpu_time_s``
    and ``task_time_s`` (where present).
    """
    from orchestrator.studies.metrics import run_metrics_many

    ran = [(row, result) for row, result in done if result is not None]
    w0, c0 = time.perf_counter(), time.process_time()
    metrics = run_metrics_many(exp, [result for _, result in ran], flat=True)
    wall, cpu = time.perf_counter() - w0, time.process_time() - c0
    for (row, result), entry in zip(ran, metrics, strict=True):
        # the metrics go between the status and the worker's figures (the columns' order)
        tail = {k: row.pop(k) for k in ("cpu_time_s", "worker_pid", "task_time_s") if k in row}
        row.update(entry)  # the columns of flatten_metrics
        tail["cpu_time_s"] += cpu / len(ran)
        if "task_time_s" in tail:
            tail["task_time_s"] += wall / len(ran)
        row.update(tail)
        if traces:
            row["_trace"] = {
                "time": result.time,
                "values": result.values,
                "names": np.array(result.names),
                "units": np.array(result.units),
            }
    return [row for row, _ in done]


@dataclasses.dataclass
class Batch:
    """What a worker sends back for a batch of runs (:func:`run_batch`)."""

    #: The rows, one per run in order, as an Arrow table (:func:`~orchestrator.batch.results.rows_table`).
    table: Any
    #: Per run, its worker time without the loading of a system (s): what the
    #: driver sizes the next batches from.
    costs: list[float]
    #: Recorded arrays by run id (with ``traces``).
    traces: dict[str, dict[str, Any]] = dataclasses.field(default_factory=dict)


def run_batch(batch: dict[str, Any], exp: Experiment, table: RunTable) -> Batch:
    """Execute a batch of sweep runs one after the other (on a Dask worker).

    The metrics of every :data:`~orchestrator.studies.metrics.STACK_RUNS`
    runs are computed together (one stack of arrays), then their results are
    dropped: the memory is that of those runs, whatever the batch's size.
    The rows go back as one Arrow table: the driver writes it as it is, with
    no conversion per row.

    Parameters
    ----------
    batch : dict
        ``ranges``: the runs' indices in ``table`` as ``(start, stop)`` pairs, and
        what :func:`run_task` needs besides (``exp_key``, ``stop_time``,
        ``traces``, ``exec_log``).  A task carries indices, not runs: the
        scheduler keeps the last messages it sent to each worker
        (``distributed.admin.low-level-log-length``, 1000 by default), so run
        entries in the task would stay in its memory (~300 bytes per run).
    exp : Experiment
        With resolved FMU paths (scattered once to every worker).
    table : RunTable
        The sweep's runs (scattered once to every worker).

    Returns
    -------
    Batch
        One row per run, in order; ``task_time_s`` is the worker's wall time
        for the run (``wall_time_s`` of it is stepping, the rest is overhead,
        a share of the metrics of its stack included).
    """
    from orchestrator.studies.metrics import STACK_RUNS

    common = {k: v for k, v in batch.items() if k != "ranges"}
    common["experiment"] = exp
    common["exec_log"] = batch.get("exec_log") or os.environ.get(EXEC_LOG_ENV, "")
    traces = bool(batch.get("traces"))
    rows: list[dict[str, Any]] = []
    costs: list[float] = []
    done: list[tuple[dict[str, Any], SimulationResult | None]] = []
    for start, stop in batch["ranges"]:
        for i in range(start, stop):
            t0 = time.perf_counter()
            row, result, loading = execute_run({**common, **table[i]})
            row["task_time_s"] = time.perf_counter() - t0
            costs.append(row["task_time_s"] - loading)
            done.append((row, result))
            if len(done) == STACK_RUNS:
                rows += _with_metrics(exp, done, traces=traces)
                done = []
    rows += _with_metrics(exp, done, traces=traces)
    recorded = {row["run_id"]: row.pop("_trace") for row in rows if "_trace" in row}
    return Batch(rows_table(rows), costs, recorded)


def index_ranges(indices: list[int]) -> list[tuple[int, int]]:
    """``(start, stop)`` pairs of the runs of consecutive integers in ``indices``.

    Examples
    --------
    >>> index_ranges([3, 4, 5, 9, 11, 12])
    [(3, 6), (9, 10), (11, 13)]
    """
    ranges: list[tuple[int, int]] = []
    for i in indices:
        if ranges and ranges[-1][1] == i:
            ranges[-1] = (ranges[-1][0], i + 1)
        else:
            ranges.append((i, i + 1))
    return ranges


# ---------------------------------------------------------------------- the runs
class RunTable:
    """The runs of a sweep by index, without holding them all.

    ``table[i]`` equals ``expand(spec)[i]`` (tested), derived controller
    parameters included, but is computed on demand: a grid keeps its value
    lists, a list or random sweep its value columns.  Run ``i`` is point ``i // len(runs)``, controller run
    ``runs[i % len(runs)]``.
    """

    def __init__(self, spec: SweepSpec) -> None:
        self.spec = spec
        self.runs = tuple(spec.runs)
        self.targets = list(spec.targets)
        self.grid = spec.mode == "grid"
        if spec.mode == "random":
            assert spec.samples is not None
            rng = np.random.default_rng(spec.seed)
            self.lists = [p.sample(rng, spec.samples) for p in spec.parameters]
        else:
            self.lists = [p.grid_values() for p in spec.parameters]
        self.sizes = [len(v) for v in self.lists]
        self.n_points = math.prod(self.sizes) if self.grid else len(self.lists[0])
        self.width = max(5, len(str(max(self.n_points - 1, 0))))

    def __len__(self) -> int:
        return self.n_points * len(self.runs)

    def values(self, point: int) -> dict[str, Any]:
        """``{target: value}`` of one point (the first target varies slowest)."""
        if not self.grid:
            return {t: vals[point] for t, vals in zip(self.targets, self.lists, strict=True)}
        picks = []
        rest = point
        for size in reversed(self.sizes):
            rest, j = divmod(rest, size)
            picks.append(j)
        picks.reverse()
        return {t: vals[j] for t, vals, j in zip(self.targets, self.lists, picks, strict=True)}

    def __getitem__(self, i: int) -> dict[str, Any]:
        point, k = divmod(i, len(self.runs))
        values = self.values(point)
        overrides: dict[str, dict[str, Any]] = {}
        for target, value in values.items():
            comp, _, var = target.partition(".")
            overrides.setdefault(comp, {})[var] = value
        run = self.runs[k]
        if "controller" in overrides:  # a varied k_pu carries its derived scale_kp along
            ctrl = self.spec.experiment.controller(run)
            given = {**ctrl.parameters, **overrides["controller"]}
            base = complete(ctrl.fmu, dict(ctrl.parameters))
            overrides["controller"].update(
                {
                    name: value
                    for name, value in complete(ctrl.fmu, given).items()
                    if name not in given and value != base.get(name)
                }
            )
        return {
            "run_id": f"r{point:0{self.width}d}-{run}",
            "point": point,
            "run": run,
            "values": values,
            "overrides": overrides,
        }

    def index(self, run_id: Any) -> int | None:
        """The index of a run id of this sweep, None for any other string."""
        if not isinstance(run_id, str) or not run_id.startswith("r"):
            return None
        digits, _, run = run_id[1:].partition("-")
        if len(digits) != self.width or not digits.isdigit() or run not in self.runs:
            return None
        point = int(digits)
        return point * len(self.runs) + self.runs.index(run) if point < self.n_points else None


def done_mask(out_dir: Path, table: RunTable, *, retry_failed: bool = False) -> bytearray:
    """One byte per run of ``table``: 1 if ``DIR/results.parquet`` records it.

    Reads only the ``run_id`` column, part by part (and ``status`` with
    ``retry_failed``: then only a run whose newest row is ``ok`` counts).
    """
    mask = bytearray(len(table))
    data = dataset(out_dir)
    if data is None:
        return mask
    seen = bytearray(len(table))
    cols = ["run_id", "status"] if retry_failed else ["run_id"]
    for frag in data.get_fragments():  # newest part first
        part = frag.to_table(columns=cols, schema=data.schema).to_pydict()
        statuses = part["status"] if retry_failed else itertools.repeat("ok")
        for run_id, status in zip(part["run_id"], statuses, strict=False):
            i = table.index(run_id)
            if i is None or seen[i]:
                continue
            seen[i] = 1
            if status == "ok" or not retry_failed:
                mask[i] = 1
    return mask


# ---------------------------------------------------------------------- folders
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
        kind = (fmus or {}).get("fmu_kind")
        held = json.loads((out_dir / "sweep.json").read_text()).get("fmu_kind", "pythonfmu")
        if kind is not None and kind != held:
            raise ConfigurationError(
                f"{out_dir} holds results of fmu_kind={held!r}; this sweep asks for "
                f"fmu_kind={kind!r}: resume with --fmu-kind {held} or use another --out folder"
            )
        migrate_rows(out_dir, spec.targets)  # a folder of the one-file layout
        return
    if (out_dir / "rows.jsonl").exists() or (out_dir / "results.parquet").exists():
        raise ConfigurationError(
            f"{out_dir} has sweep results but no sweep.json; cannot tell which sweep made them"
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


def local_cluster(n_workers: int | None = None, *, dashboard: str | None = None) -> tuple[Any, Any]:
    """A client on a new ``LocalCluster`` of single-threaded worker processes.

    Parameters
    ----------
    n_workers : int, optional
        Worker processes (default: the CPU count).
    dashboard : str, optional
        Address of the scheduler's dashboard (e.g. ``":8787"``; needs bokeh).
        Default: no dashboard; the scheduler's plain HTTP endpoints then
        listen on a free port of 127.0.0.1 (no clash with another cluster's
        8787).

    Returns
    -------
    (Client, LocalCluster)
        Started with :data:`LOCAL_CLUSTER_CONFIG`; the nannies hand that
        configuration to their worker processes, and the lean plugins
        (:func:`orchestrator.batch.workers.register_lean_plugins`) set the
        workers' allocator.  The workers have imported what runs need
        (:func:`import_run_modules`).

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
    from orchestrator.batch.workers import register_lean_plugins

    http = {} if dashboard is not None else {"dashboard_address": "127.0.0.1:0"}
    with dask.config.set(LOCAL_CLUSTER_CONFIG):
        cluster = LocalCluster(
            n_workers=n,
            threads_per_worker=1,
            processes=True,
            dashboard_address=dashboard,
            scheduler_kwargs=http,
            silence_logs=40,
        )
        client = Client(cluster)
    register_lean_plugins(client, LOCAL_CLUSTER_CONFIG)  # the worker's allocator
    client.run(import_run_modules)  # ready for runs, as a preloaded external worker
    return client, cluster


def connect(
    scheduler: str | None,
    n_workers: int | None,
    *,
    timeout: float = 5.0,
    dashboard: str | None = None,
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
    dashboard : str, optional
        Dashboard address of the embedded cluster (default: none).

    Returns
    -------
    (Client, LocalCluster or None)
        The lean worker settings are registered on the cluster
        (:func:`orchestrator.batch.workers.register_lean_plugins`).

    Raises
    ------
    ConfigurationError
        The scheduler does not answer, has no workers, or a worker has more
        than one thread or shares its process with another worker.
    """
    cluster = None
    if scheduler is None:
        client, cluster = local_cluster(n_workers, dashboard=dashboard)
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
    if cluster is None:
        from orchestrator.batch.workers import register_lean_plugins

        register_lean_plugins(client, LOCAL_CLUSTER_CONFIG)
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
    client: Any = None,
    on_batch: Callable[[Any], None] | None = None,
    exec_log: Path | None = None,
    batch_seconds: float | None = None,
    tasks_per_worker: int = TASKS_PER_WORKER,
    dashboard: str | None = None,
    return_table: bool = True,
    fmu_kind: str = "pythonfmu",
) -> list[dict[str, Any]] | None:
    """Run every run of ``spec`` on Dask and stream the results to a Parquet dataset.

    Parameters
    ----------
    spec : SweepSpec
        From :func:`load_sweep`.
    out_dir : Path
        Output folder: ``sweep.json``, ``results.parquet/`` (one part file per
        batch), ``results.csv`` with ``csv``, ``traces/<run_id>.npz`` with
        ``traces``.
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
        Also write per-run traces / ``results.csv`` (at the end, from the
        dataset: it holds the whole table in memory).
    retry_failed : bool
        On resume, run again the runs recorded as failed (default: skip
        every recorded run id).
    client : distributed.Client, optional
        Use this client (its workers must be single-threaded processes)
        instead of ``scheduler``/``n_workers``; it is not closed.
    on_batch : callable, optional
        Called in this process with the rows of each batch as soon as they are
        written: a ``pyarrow.Table`` as the worker made it (one row per run;
        ``table.to_pylist()`` gives them as dicts).
    exec_log : Path, optional
        Every worker appends ``run_id pid`` to this file when it starts a run
        (default: the ``VARGAIN_SWEEP_EXEC_LOG`` environment variable, if set).
    batch_seconds : float, optional
        Worker time per task the batches are sized for (default: the spec's
        ``batch_seconds`` if it has one, else :data:`BATCH_SECONDS`).
    tasks_per_worker : int
        Tasks in flight per worker thread.
    dashboard : str, optional
        Dashboard address of the embedded cluster (default: none).
    return_table : bool
        Return the whole table (rows as dicts, memory linear in the runs);
        False returns None (the results are in ``out_dir``).
    fmu_kind : str
        ``"standalone"`` runs the standalone FMUs where a component has one
        (:func:`orchestrator.studies.runs.resolve_fmu`); default pythonfmu.

    Returns
    -------
    list of dict or None
        The whole table (every run of the sweep recorded so far), sorted by
        run id.

    Raises
    ------
    ConfigurationError
        Invalid targets or values, a different sweep in ``out_dir``, an
        unreachable scheduler — all before any run starts.
    KeyboardInterrupt
        After the batches finished so far are written.
    """
    out_dir = Path(out_dir)
    if client is not None:
        _warm_workers(client)
    exp = resolved_experiment(spec, Path(fmu_dir), fmu_kind)  # builds the FMUs here, once
    spec = typed_targets(spec, exp)
    # Worker cache key: the experiment with its FMU files (a rebuilt FMU is a new system).
    assert exp.reference is not None and exp.plant is not None
    fmu_files = sorted(
        {exp.reference.fmu, exp.plant.fmu, *(exp.controller(r).fmu for r in spec.runs)}
    )
    stamp = [(f, os.stat(f).st_mtime_ns, os.stat(f).st_size) for f in fmu_files]
    exp_key = hashlib.sha256(
        json.dumps([experiment_to_dict(exp), stamp], sort_keys=True).encode()
    ).hexdigest()[:16]
    table = RunTable(spec)
    if batch_seconds is None:
        batch_seconds = float(getattr(spec, "batch_seconds", None) or BATCH_SECONDS)
    if not (math.isfinite(batch_seconds) and batch_seconds > 0):
        raise ConfigurationError(f"batch_seconds must be > 0; got {batch_seconds!r}")
    own = client is None
    cluster = None
    # An external scheduler is checked before anything is written.
    if own and scheduler is not None:
        client, cluster = connect(scheduler, n_workers)
        _warm_workers(client)
    try:
        _prepare_dir(spec, out_dir, len(table), {"fmu_kind": fmu_kind, "fmu_files": fmu_files})
        writer = PartWriter(out_dir, spec.targets)
        done = done_mask(out_dir, table, retry_failed=retry_failed)
        n_todo = len(done) - sum(done)
        try:
            if n_todo:
                if own and client is None:
                    client, cluster = connect(None, n_workers, dashboard=dashboard)
                if traces:
                    (out_dir / "traces").mkdir(exist_ok=True)
                _Execution(
                    client,
                    table,
                    done,
                    exp,
                    exp_key,
                    spec,
                    out_dir,
                    writer,
                    traces=traces,
                    on_batch=on_batch,
                    exec_log=exec_log,
                    batch_seconds=batch_seconds,
                    tasks_per_worker=tasks_per_worker,
                ).run(progress=progress, n_skipped=len(done) - n_todo)
        finally:
            if csv:  # also after an interrupt: the rows recorded so far
                write_csv(out_dir, read_results(out_dir), spec.targets)
        return read_results(out_dir) if return_table else None
    finally:
        if own:
            close(client, cluster)


class _CostEstimate:
    """Batch sizes from the median worker time of the last runs."""

    def __init__(self, batch_seconds: float) -> None:
        self.batch_seconds = batch_seconds
        self.times: collections.deque[float] = collections.deque(maxlen=_COST_WINDOW)

    def add(self, costs: list[float]) -> None:
        self.times.extend(costs)

    def size(self, unsubmitted: int, window: int) -> int:
        """Runs in the next batch: ~``batch_seconds`` of work, 1 until a run was
        measured, at most :data:`MAX_BATCH_RUNS` and at most 1/``window`` of what
        is left (a balanced tail)."""
        if not self.times:
            return 1
        per_run = max(float(np.median(self.times)), 1e-6)
        want = max(1, int(self.batch_seconds / per_run))
        tail = max(1, -(-unsubmitted // window))
        return min(want, tail, MAX_BATCH_RUNS)


class _Execution:
    """The driver's loop: a window of batches in flight, one part per finished batch."""

    def __init__(
        self,
        client: Any,
        table: RunTable,
        done: bytearray,
        exp: Experiment,
        exp_key: str,
        spec: SweepSpec,
        out_dir: Path,
        writer: PartWriter,
        *,
        traces: bool,
        on_batch: Callable[[Any], None] | None,
        exec_log: Path | None,
        batch_seconds: float,
        tasks_per_worker: int,
    ) -> None:
        self.client = client
        self.table = table
        self.done = done
        self.spec = spec
        self.out_dir = out_dir
        self.writer = writer
        self.traces = traces
        self.on_batch = on_batch
        self.common = {
            "exp_key": exp_key,
            "stop_time": spec.stop_time,
            "traces": traces,
            "exec_log": str(exec_log) if exec_log else None,
        }
        self.exp_future, self.table_future = client.scatter(
            [exp, table], broadcast=True, hash=False
        )
        self.tasks_per_worker = max(1, int(tasks_per_worker))
        self.window = 1
        self._sized_at = -math.inf
        self._resize()
        self.cost = _CostEstimate(batch_seconds)
        self.pending: Iterator[int] = (i for i, d in enumerate(done) if not d)
        self.unsubmitted = len(done) - sum(done)
        self.singles: collections.deque[int] = collections.deque()  # split failed batches
        self.in_flight: dict[Any, list[int]] = {}
        self.n_failed = 0
        self.n_submitted = 0
        self.group = f"vargain-sweep-{spec.spec_hash[:10]}-{time.time_ns()}"
        self.bar: Any = None

    def _submit(self, ac: Any) -> bool:
        if self.singles:
            idxs = [self.singles.popleft()]
        else:
            size = self.cost.size(self.unsubmitted, self.window)
            idxs = list(itertools.islice(self.pending, size))
            self.unsubmitted -= len(idxs)
        if not idxs:
            return False
        self.n_submitted += 1
        fut = self.client.submit(
            run_batch,
            {**self.common, "ranges": index_ranges(idxs)},
            self.exp_future,
            self.table_future,
            key=(self.group, self.n_submitted),  # one Dask task group for the sweep
            pure=False,
        )
        self.in_flight[fut] = idxs
        ac.add(fut)
        return True

    def _resize(self) -> None:
        """The window from the worker threads now (workers may join or leave: adaptive
        clusters, dask-jobqueue), asked at most every :data:`_RESIZE_EVERY` s."""
        now = time.monotonic()
        if now - self._sized_at < _RESIZE_EVERY:
            return
        self._sized_at = now
        slots = max(1, sum(self.client.nthreads().values()))
        self.window = self.tasks_per_worker * slots

    def _fill(self, ac: Any) -> None:
        self._resize()
        while len(self.in_flight) < self.window and self._submit(ac):
            pass

    def _record(self, batch: Batch, idxs: list[int]) -> None:
        for run_id, trace in batch.traces.items():
            np.savez_compressed(self.out_dir / "traces" / f"{run_id}.npz", **trace)
        self.writer.write_table(batch.table)  # durable from here on
        for i in idxs:
            self.done[i] = 1
        self.cost.add(batch.costs)
        self.n_failed += sum(s != "ok" for s in batch.table.column("status").to_pylist())
        if self.on_batch is not None:
            self.on_batch(batch.table)
        if self.bar is not None:
            self.bar.set_postfix(failed=self.n_failed)
            self.bar.update(batch.table.num_rows)

    def _failed_batch(self, idxs: list[int], exc: BaseException) -> Batch:
        rows = []
        for i in idxs:
            r = self.table[i]
            rows.append(
                {
                    "run_id": r["run_id"],
                    "point": r["point"],
                    "run": r["run"],
                    **r["values"],
                    "status": "failed",
                    "completed": False,
                    "error": f"{type(exc).__name__}: {exc}",
                }
            )
        return Batch(rows_table(rows), [])

    def run(self, *, progress: bool, n_skipped: int) -> None:
        from distributed import as_completed

        if progress:
            from orchestrator.engine.progress import Progress

            self.bar = Progress(
                f"sweep {self.spec.name}", self.unsubmitted, "run", line_per_update=True
            )
            if n_skipped:
                self.bar.set_postfix(skipped=n_skipped)
        ac = as_completed()
        try:
            self._fill(ac)
            for fut in ac:
                idxs = self.in_flight.pop(fut)
                batch: Batch | None
                try:
                    batch = fut.result()
                except Exception as exc:  # noqa: BLE001 - e.g. KilledWorker after retries
                    if len(idxs) > 1:  # find the run that kills its worker: one by one
                        self.singles.extend(idxs)
                        batch = None
                    else:
                        batch = self._failed_batch(idxs, exc)
                fut.release()
                if batch is not None:
                    self._record(batch, idxs)
                self._fill(ac)
        finally:
            if self.bar is not None:
                self.bar.close()
            # batches that finished while the loop was interrupted are written too
            for fut, idxs in list(self.in_flight.items()):
                if fut.status == "finished":
                    try:
                        self._record(fut.result(), idxs)
                    except Exception:  # noqa: BLE001, S112 - rerun on resume
                        continue
                else:
                    fut.cancel()
            self.in_flight.clear()
