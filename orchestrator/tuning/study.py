"""Run a tuning study: Optuna ask/tell on the driver, trials on Dask workers.

The driver process owns the Optuna study and its storage (SQLite file
``DIR/study.db`` by default, any SQLAlchemy URL with ``storage=``).  It asks
an in-memory copy of the study for a parameter point, submits the run to a
Dask worker, tells the copy the result when the run comes back
(``distributed.as_completed``) and adds the finished trial to the stored study
at once (``Study.add_trial``): the RDB storage is written once per trial and
never read by the sampler, whose reads would cost SQL round trips.  Workers
only simulate; they never touch the database, so there is no locking across
processes.  Each worker keeps its loaded :class:`~orchestrator.engine.master.System`
in the sweep engine's per-worker cache (:func:`orchestrator.batch.execution.run_task`):
FMUs are instantiated once per worker.

Two trials per worker are in flight; TPE runs with ``constant_liar=True`` so
that pending asks do not pile onto one point.

Trial states: a run that completed is ``COMPLETE`` with its objective value,
and its constraint values where Optuna's samplers read them
(``FrozenTrial.constraints``), so the sampler knows which points were
infeasible; a run that failed (FMU error, divergence, a value the FMU
rejected) is ``FAIL`` with its ``error``; a run cut short by Ctrl-C is
``FAIL`` with ``interrupted = true`` and does not count towards ``--trials``.
What a trial recorded is in the user attribute ``result``
(:func:`result_of`).

Resuming: the study lives in the storage, so rerunning on the same folder
continues it until ``trials`` finished trials exist (finished = complete or
failed, not interrupted).  ``DIR/tune.json`` and a study user attribute
record the spec hash; another spec in the same folder is an error.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import os
import time
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import Any

from orchestrator.batch.execution import close, connect, resumes, run_task, write_meta
from orchestrator.batch.spec import (
    ParameterSpec,
    SweepSpec,
    resolved_experiment,
    validate_targets,
)
from orchestrator.studies.experiments import Experiment, experiment_to_dict
from orchestrator.tuning.constraints import (
    constraint_labels,
    constraint_values,
    feasible,
    objective_value,
)
from orchestrator.tuning.spec import TuneSpec
from vargain.errors import ConfigurationError

STUDY_FILE = "study.db"
#: Trials kept in flight per worker (constant liar covers the pending ones).
IN_FLIGHT_PER_WORKER = 2


# ---------------------------------------------------------------------- FMU checks
def _as_sweep(spec: TuneSpec, params: tuple[Any, ...] | None = None) -> SweepSpec:
    if params is None:
        params = spec.parameters
    return SweepSpec(
        name=spec.name,
        experiment=spec.experiment,
        runs=(spec.run,),
        parameters=tuple(
            ParameterSpec(
                p.target, values=(int(p.low), int(p.high)) if p.integer else (p.low, p.high)
            )
            for p in params
        ),
        mode="list",
        stop_time=spec.stop_time,
        source=spec.source,
    )


def validate_against_fmus(spec: TuneSpec, fmu_dir: Path) -> Experiment:
    """Check every target against the built FMUs; return the resolved experiment.

    Builds missing or stale FMUs into ``fmu_dir`` (in this process, once).  A
    target must be a ``parameter`` of the FMU; Real variables take float
    ranges, Integer variables need ``integer = true``; Boolean and String
    parameters cannot be searched.

    Raises
    ------
    ConfigurationError
        ``tune NAME: unknown parameter target 'controller.Kq[1]': run 'pd'
        (pd3.fmu) has no variable 'Kq[1]'; did you mean Kp[1], ...?`` etc.
    """
    from fmpy import read_model_description

    for p in spec.parameters:  # existence and causality, with the sweep engine's messages
        try:
            validate_targets(_as_sweep(spec, (p,)), Path(fmu_dir))
        except ConfigurationError as exc:
            msg = str(exc)
            if msg.startswith(f"sweep {spec.name}: parameter {p.target} ("):
                continue  # a type mismatch: reported below in tuning terms
            msg = msg.replace(f"sweep {spec.name}:", f"tune {spec.name}:", 1)
            msg = msg.replace("only parameters can be swept", "only parameters can be tuned")
            raise ConfigurationError(msg) from None
    sweep = _as_sweep(spec)
    exp = resolved_experiment(sweep, Path(fmu_dir))
    assert exp.reference is not None and exp.plant is not None
    fmus = {
        "reference": exp.reference.fmu,
        "plant": exp.plant.fmu,
        "controller": exp.controller(spec.run).fmu,
    }
    mds: dict[str, dict[str, Any]] = {}
    for p in spec.parameters:
        fmu = fmus[p.component]
        if fmu not in mds:
            mds[fmu] = {
                v.name: v for v in read_model_description(fmu, validate=False).modelVariables
            }
        v = mds[fmu][p.variable]
        where = f"tune {spec.name}: parameter {p.target} ({v.type} in {Path(fmu).name})"
        if v.type in ("Integer", "Enumeration") and not p.integer:
            raise ConfigurationError(f"{where}: an integer variable needs integer = true")
        if v.type not in ("Real", "Integer", "Enumeration"):
            raise ConfigurationError(
                f"{where}: only Real and Integer parameters can be tuned; got a {v.type}"
            )
    return exp


def experiment_key(exp: Experiment, run: str) -> str:
    """Worker cache key: the experiment with its FMU files (as the sweep engine computes it)."""
    assert exp.reference is not None and exp.plant is not None
    files = sorted({exp.reference.fmu, exp.plant.fmu, exp.controller(run).fmu})
    stamp = [(f, os.stat(f).st_mtime_ns, os.stat(f).st_size) for f in files]
    return hashlib.sha256(
        json.dumps([experiment_to_dict(exp), stamp], sort_keys=True).encode()
    ).hexdigest()[:16]


# ---------------------------------------------------------------------- Optuna
def _optuna() -> Any:
    import optuna

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    warnings.filterwarnings("ignore", category=optuna.exceptions.ExperimentalWarning)
    return optuna


_RESULT_KEYS = ("metrics", "worker_pid", "constraints", "feasible", "error")


def result_of(trial: Any) -> dict[str, Any]:
    """What a finished trial recorded: ``metrics``, ``worker_pid``, ``constraints``
    (values, ``<= 0`` satisfied), ``feasible``, ``error``.

    Stored as one user attribute ``result`` (one storage row per trial); studies
    written before that keep the keys as separate user attributes.
    """
    res = trial.user_attrs.get("result")
    if isinstance(res, dict):
        return res
    return {k: trial.user_attrs[k] for k in _RESULT_KEYS if k in trial.user_attrs}


def _constraints_func(trial: Any) -> tuple[float, ...]:
    return tuple(result_of(trial).get("constraints") or ())


def _has_set_constraint() -> bool:
    return hasattr(_optuna().trial.Trial, "set_constraint")


def make_sampler(spec: TuneSpec) -> Any:
    """The seeded Optuna sampler of ``spec`` (constraints wired in where supported)."""
    optuna = _optuna()
    # Optuna >= 5 reads constraints set on the trial (Trial.set_constraint); older
    # versions take a constraints_func reading them back from the user attributes.
    cf = _constraints_func if spec.constraints and not _has_set_constraint() else None
    startup = {} if spec.n_startup_trials is None else {"n_startup_trials": spec.n_startup_trials}
    if spec.sampler == "tpe":
        return optuna.samplers.TPESampler(
            seed=spec.seed, multivariate=True, constant_liar=True, constraints_func=cf, **startup
        )
    if spec.sampler == "nsga2":
        return optuna.samplers.NSGAIISampler(seed=spec.seed, constraints_func=cf)
    if spec.sampler == "cmaes":
        return optuna.samplers.CmaEsSampler(seed=spec.seed, **startup)
    return optuna.samplers.RandomSampler(seed=spec.seed)


def distributions(spec: TuneSpec) -> dict[str, Any]:
    """Optuna distributions of the search space, keyed by target."""
    optuna = _optuna()
    out = {}
    for p in spec.parameters:
        if p.integer:
            out[p.target] = optuna.distributions.IntDistribution(
                int(p.low), int(p.high), log=p.log, step=int(p.step or 1)
            )
        else:
            out[p.target] = optuna.distributions.FloatDistribution(
                p.low, p.high, log=p.log, step=p.step
            )
    return out


def storage_url(out_dir: Path, storage: str | None = None) -> str:
    """``storage`` or ``sqlite:///DIR/study.db``."""
    return storage or f"sqlite:///{(Path(out_dir) / STUDY_FILE).resolve()}"


def _prepare_dir(spec: TuneSpec, out_dir: Path, storage: str) -> None:
    if resumes(out_dir, "tune.json", spec.spec_hash, "a study of a different spec"):
        return
    write_meta(
        out_dir / "tune.json",
        {
            "name": spec.name,
            "source": spec.source,
            "spec_hash": spec.spec_hash,
            "storage": storage,
            "spec": spec.to_dict(),
        },
    )


def _sqlite_pragmas(dbapi_conn: Any, _record: Any) -> None:
    cur = dbapi_conn.cursor()
    cur.execute("PRAGMA journal_mode=WAL")
    cur.execute("PRAGMA synchronous=NORMAL")
    cur.close()


def make_storage(url: str) -> Any:
    """The Optuna storage for ``url``.

    SQLite files get write-ahead logging with ``synchronous = NORMAL``: every
    committed trial survives a killed or interrupted process (what resuming
    needs), only an OS crash or power loss can take the last commits; it cuts
    the driver's time per trial about threefold (no fsync per attribute).
    """
    optuna = _optuna()
    if not url.startswith("sqlite:"):
        return url
    from sqlalchemy import event

    storage = optuna.storages.RDBStorage(url)
    event.listen(storage.engine, "connect", _sqlite_pragmas)
    storage.engine.dispose()  # reconnect with the pragmas
    return storage


def open_study(spec: TuneSpec, out_dir: Path, storage: str | None = None) -> Any:
    """Create or load the study of ``spec`` in ``out_dir`` (checks the spec hash)."""
    optuna = _optuna()
    url = storage_url(out_dir, storage)
    _prepare_dir(spec, Path(out_dir), url)
    study = optuna.create_study(
        study_name=spec.name,
        storage=make_storage(url),
        sampler=make_sampler(spec),
        direction=spec.direction,
        load_if_exists=True,
    )
    have = study.user_attrs.get("spec_hash")
    if have is None:
        study.set_user_attr("spec_hash", spec.spec_hash)
        study.set_user_attr("constraint_labels", constraint_labels(spec))
    elif have != spec.spec_hash:
        raise ConfigurationError(
            f"storage {url} holds a study {spec.name!r} of a different spec "
            f"(spec_hash {have[:12]}, this spec {spec.spec_hash[:12]})"
        )
    return study


def finished_trials(study: Any) -> list[Any]:
    """Trials that count towards ``--trials``: complete or failed, not interrupted."""
    optuna = _optuna()
    states = (optuna.trial.TrialState.COMPLETE, optuna.trial.TrialState.FAIL)
    return [
        t
        for t in study.get_trials(deepcopy=False)
        if t.state in states and not t.user_attrs.get("interrupted")
    ]


def _close_stale(study: Any) -> int:
    """Trials left RUNNING by a killed driver: FAIL with ``interrupted``.

    (WAITING trials are the spec's enqueued start points: ``ask`` takes them.)
    """
    optuna = _optuna()
    n = 0
    for t in study.get_trials(deepcopy=False):
        if t.state == optuna.trial.TrialState.RUNNING:
            study._storage.set_trial_user_attr(t._trial_id, "interrupted", True)
            study.tell(t.number, state=optuna.trial.TrialState.FAIL)
            n += 1
    return n


def best_feasible(study: Any, spec: TuneSpec) -> Any | None:
    """The best COMPLETE trial whose constraints all hold (None if there is none)."""
    optuna = _optuna()
    ok = [
        t
        for t in study.get_trials(deepcopy=False)
        if t.state == optuna.trial.TrialState.COMPLETE
        and result_of(t).get("feasible", True)
        and t.value is not None
        and math.isfinite(t.value)
    ]
    if not ok:
        return None
    key = (lambda t: t.value) if spec.direction == "minimize" else (lambda t: -t.value)
    return min(ok, key=key)


# ---------------------------------------------------------------------- the study
def run_tune(
    spec: TuneSpec,
    out_dir: Path,
    *,
    fmu_dir: Path,
    trials: int | None = None,
    scheduler: str | None = None,
    n_workers: int | None = None,
    progress: bool = True,
    client: Any = None,
    storage: str | None = None,
    on_trial: Callable[[Any], None] | None = None,
) -> Any:
    """Run (or continue) the study of ``spec`` until ``trials`` trials have finished.

    Parameters
    ----------
    spec : TuneSpec
        From :func:`orchestrator.tuning.spec.load_tune`.
    out_dir : Path
        ``tune.json``, ``study.db`` (unless ``storage``) and, from
        :func:`orchestrator.tuning.report.write_outputs`, the results.
    fmu_dir : Path
        FMU folder (built there if missing or stale, in this process).
    trials : int, optional
        Total finished trials wanted (default: the spec's ``trials``);
        trials already in the study count.
    scheduler, n_workers, client
        As for :func:`orchestrator.batch.execution.run_sweep`.
    progress : bool
        Progress bar (tqdm on a terminal, one line per trial otherwise) with
        the best feasible value so far.
    storage : str, optional
        An Optuna storage URL instead of ``sqlite:///DIR/study.db``.
    on_trial : callable, optional
        Called with each finished ``FrozenTrial`` (in this process).

    Returns
    -------
    optuna.Study

    Raises
    ------
    ConfigurationError
        Bad targets, another spec in ``out_dir``, an unreachable scheduler —
        before any trial runs.
    KeyboardInterrupt
        After the trials in flight are marked interrupted; finished trials are
        in the storage.
    """
    _optuna()  # quiet logging
    out_dir = Path(out_dir)
    total = spec.trials if trials is None else int(trials)
    if total < 1:
        raise ConfigurationError(f"--trials must be >= 1; got {total}")
    exp = validate_against_fmus(spec, Path(fmu_dir))
    exp_key = experiment_key(exp, spec.run)
    own = client is None
    cluster = None
    if own and scheduler is not None:
        client, cluster = connect(scheduler, n_workers)  # checked before anything is written
    try:
        study = open_study(spec, out_dir, storage)
        _close_stale(study)
        done = len(finished_trials(study))
        todo = total - done
        if todo > 0:
            if own and client is None:
                client, cluster = connect(None, n_workers)
            _execute(study, spec, client, exp, exp_key, todo, done, total, progress, on_trial)
        return study
    finally:
        if own:
            close(client, cluster)


def _n_slots(client: Any) -> int:
    try:
        workers = client.scheduler_info(n_workers=-1)["workers"]
    except TypeError:  # older distributed
        workers = client.scheduler_info()["workers"]
    return max(1, sum(int(w.get("nthreads", 1)) for w in workers.values()))


def _run_trial(task: dict[str, Any], exp: Experiment) -> dict[str, Any]:
    """Worker side: the sweep engine's run (cached System per worker)."""
    return run_task({**task, "experiment": exp})


def _execute(
    study: Any,
    spec: TuneSpec,
    client: Any,
    exp: Experiment,
    exp_key: str,
    todo: int,
    done: int,
    total: int,
    progress: bool,
    on_trial: Callable[[Any], None] | None,
) -> None:
    from distributed import as_completed

    optuna = _optuna()
    stored = study  # the persistent study: every finished trial is added to it at once
    study = _working_copy(stored, spec)
    dists = distributions(spec)
    [exp_future] = client.scatter([exp], broadcast=True, hash=False)
    slots = _n_slots(client)
    in_flight: dict[Any, Any] = {}
    asked = 0

    def submit() -> Any:
        nonlocal asked
        trial = study.ask(dists)
        asked += 1
        overrides: dict[str, dict[str, Any]] = {}
        for target, value in trial.params.items():
            comp, _, var = target.partition(".")
            overrides.setdefault(comp, {})[var] = value
        task = {
            "run_id": f"t{trial.number:05d}",
            "point": trial.number,
            "run": spec.run,
            "values": dict(trial.params),
            "overrides": overrides,
            "exp_key": exp_key,
            "stop_time": spec.stop_time,
            "traces": False,
            "exec_log": None,
        }
        fut = client.submit(
            _run_trial,
            task,
            exp_future,
            key=f"vargain-tune-{spec.spec_hash[:10]}-{trial.number}-{time.time_ns()}",
            pure=False,
        )
        in_flight[fut] = trial
        return fut

    bar = None
    best_value: float | None = None
    if progress:
        from orchestrator.engine.progress import Progress

        bar = Progress(f"tune {spec.name}", todo, "trial", line_per_update=True)
        best = best_feasible(study, spec)
        best_value = best.value if best else None
        bar.set_postfix(best=f"{best_value:.5g}" if best else "-", done_before=done)
    n_inf = n_fail = 0
    try:
        # two trials per worker: the next task already waits on the scheduler, so
        # a worker never idles while the driver tells, stores and asks
        ac = as_completed([submit() for _ in range(min(IN_FLIGHT_PER_WORKER * slots, todo))])
        for fut in ac:
            trial = in_flight.pop(fut)
            try:
                row = fut.result()
            except Exception as exc:  # noqa: BLE001 - e.g. KilledWorker after retries
                row = {"status": "failed", "error": f"{type(exc).__name__}: {exc}"}
            frozen = _tell(study, spec, trial, row)
            stored.add_trial(frozen)  # committed before anything else happens
            if frozen.state == optuna.trial.TrialState.FAIL:
                n_fail += 1
            elif not result_of(frozen).get("feasible", True):
                n_inf += 1
            if on_trial is not None:
                on_trial(frozen)
            if bar is not None:
                best_value = _better(spec, best_value, frozen)
                bar.set_postfix(
                    best=f"{best_value:.5g}" if best_value is not None else "-",
                    infeasible=n_inf,
                    failed=n_fail,
                )
                bar.update(1)
            if asked < todo:
                ac.add(submit())
    finally:
        if bar is not None:
            bar.close()
        for fut, trial in in_flight.items():
            fut.cancel()
            trial.set_user_attr("interrupted", True)
            study.tell(trial, state=optuna.trial.TrialState.FAIL)
            stored.add_trial(study._storage.get_trial(trial._trial_id))


def _working_copy(stored: Any, spec: TuneSpec) -> Any:
    """An in-memory copy of ``stored`` that the driver asks and tells.

    Optuna's RDB storage answers every sampler read with SQL round trips
    (about 170 ms of driver time per trial on SQLite, which capped a study at
    ~4 trials/s whatever the number of workers); in memory the ask/tell cycle
    takes milliseconds.  Durability stays with ``stored``: each finished trial
    is copied there with ``Study.add_trial`` as soon as it is told.  The
    spec's start points not tried yet are enqueued here.
    """
    optuna = _optuna()
    mem = optuna.create_study(
        storage=optuna.storages.InMemoryStorage(),
        sampler=make_sampler(spec),
        direction=spec.direction,
    )
    states = (optuna.trial.TrialState.COMPLETE, optuna.trial.TrialState.FAIL)
    mem.add_trials([t for t in stored.get_trials(deepcopy=False) if t.state in states])
    for point in spec.start:
        mem.enqueue_trial(point, skip_if_exists=True)
    return mem


def _better(spec: TuneSpec, best: float | None, trial: Any) -> float | None:
    """The best feasible value so far after ``trial``."""
    ok = trial.state.name == "COMPLETE" and result_of(trial).get("feasible", True)
    if not ok or trial.value is None or not math.isfinite(trial.value):
        return best
    if best is None:
        return trial.value
    return min(best, trial.value) if spec.direction == "minimize" else max(best, trial.value)


#: Row keys stored as trial user attributes besides the metrics.
_ROW_META = ("run_id", "point", "run", "status", "error", "worker_pid")


def _tell(study: Any, spec: TuneSpec, trial: Any, row: dict[str, Any]) -> Any:
    """Record a finished run in the study; return the FrozenTrial."""
    optuna = _optuna()
    metrics = {
        k: v
        for k, v in row.items()
        if k not in _ROW_META
        and k not in trial.params
        and not k.startswith("_")
        and (v is None or isinstance(v, (bool, int, float, str)))
    }
    result: dict[str, Any] = {"metrics": _json_safe(metrics), "worker_pid": row.get("worker_pid")}
    ok = row.get("status") == "ok"
    value = objective_value(spec, row) if ok else math.nan
    if not ok or not math.isfinite(value):
        err = row.get("error") or f"objective {spec.metric} is not finite ({value})"
        result["error"] = str(err)
        trial.set_user_attr("result", result)
        study.tell(trial, state=optuna.trial.TrialState.FAIL)
    else:
        cons = constraint_values(spec, row)
        result["constraints"] = cons
        result["feasible"] = feasible(cons)
        trial.set_user_attr("result", result)
        if spec.constraints and _has_set_constraint():
            _set_constraints(study, trial, spec, cons)
        study.tell(trial, value)
    return study._storage.get_trial(trial._trial_id)


def _set_constraints(study: Any, trial: Any, spec: TuneSpec, cons: list[float]) -> None:
    """The trial's constraint values where Optuna's samplers read them.

    One storage write of the tuple under Optuna's ``constraints`` system
    attribute (the form its samplers' ``constraints_func`` path writes and
    ``FrozenTrial.constraints`` reads); ``Trial.set_constraint`` per value if
    that key is not available.
    """
    try:
        from optuna.study._constrained_optimization import _CONSTRAINTS_KEY
    except ImportError:  # pragma: no cover - other Optuna layouts
        for label, c in zip(constraint_labels(spec), cons, strict=True):
            trial.set_constraint(label, c)
        return
    study._storage.set_trial_system_attr(trial._trial_id, _CONSTRAINTS_KEY, tuple(cons))


def _json_safe(d: dict[str, Any]) -> dict[str, Any]:
    out = {}
    for k, v in d.items():
        if isinstance(v, float) and not math.isfinite(v):
            out[k] = None
        else:
            out[k] = v
    return out


def trial_table(study: Any, spec: TuneSpec) -> list[dict[str, Any]]:
    """One row per trial: number, state, status, value, parameters, constraints, metrics."""
    optuna = _optuna()
    labels = constraint_labels(spec)
    rows = []
    for t in study.get_trials(deepcopy=False):
        res = result_of(t)
        if t.user_attrs.get("interrupted"):
            status = "interrupted"
        elif t.state == optuna.trial.TrialState.FAIL:
            status = "failed"
        elif t.state == optuna.trial.TrialState.COMPLETE:
            status = "feasible" if res.get("feasible", True) else "infeasible"
        else:
            status = t.state.name.lower()
        row: dict[str, Any] = {
            "trial": t.number,
            "state": t.state.name,
            "status": status,
            "value": t.value,
            "error": res.get("error"),
        }
        for target in spec.targets:
            row[target] = t.params.get(target)
        cons = res.get("constraints") or [None] * len(labels)
        for label, c in zip(labels, cons, strict=False):
            row[f"constraint: {label}"] = c
        row["duration_s"] = t.duration.total_seconds() if t.duration else None
        row["worker_pid"] = res.get("worker_pid")
        for k, v in (res.get("metrics") or {}).items():
            row.setdefault(k, v)
        rows.append(row)
    return rows


def write_trial_table(out_dir: Path, rows: list[dict[str, Any]]) -> Path:
    """``DIR/trials.parquet`` (atomic); every row has every column."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    cols: list[str] = []
    for r in rows:
        for k in r:
            if k not in cols:
                cols.append(k)
    arrays = {}
    for c in cols:
        vals = [r.get(c) for r in rows]
        try:
            arrays[c] = pa.array(vals)
        except (pa.ArrowInvalid, pa.ArrowTypeError):
            arrays[c] = pa.array([None if v is None else str(v) for v in vals], pa.string())
    path = Path(out_dir) / "trials.parquet"
    tmp = path.with_suffix(".parquet.tmp")
    pq.write_table(pa.table(arrays) if cols else pa.table({}), tmp)
    tmp.replace(path)
    return path


def read_trials(out_dir: Path) -> list[dict[str, Any]]:
    """Rows of ``DIR/trials.parquet``."""
    import pyarrow.parquet as pq

    return pq.read_table(Path(out_dir) / "trials.parquet").to_pylist()


def replace_run_params(exp: Experiment, run: str, params: dict[str, Any]) -> Experiment:
    """``exp`` with ``params`` (``{target: value}``) applied to run ``run``."""
    ctrl = exp.controller(run)
    c_over = {t.partition(".")[2]: v for t, v in params.items() if t.startswith("controller.")}
    p_over = {t.partition(".")[2]: v for t, v in params.items() if t.startswith("plant.")}
    r_over = {t.partition(".")[2]: v for t, v in params.items() if t.startswith("reference.")}
    new_ctrl = dataclasses.replace(
        ctrl,
        parameters={**ctrl.parameters, **c_over},
        plant_parameters={**ctrl.plant_parameters, **p_over},
    )
    assert exp.reference is not None
    return dataclasses.replace(
        exp,
        controllers=tuple(new_ctrl if c.name == run else c for c in exp.controllers),
        reference=dataclasses.replace(
            exp.reference, parameters={**exp.reference.parameters, **r_over}
        ),
    )
