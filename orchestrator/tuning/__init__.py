"""Parameter tuning of one experiment run with Optuna on Dask (``vargain tune SPEC``).

- :mod:`orchestrator.tuning.spec` — the tuning spec (search space, objective,
  constraints) and its validation;
- :mod:`orchestrator.tuning.constraints` — objective and constraint values of a
  trial's result row;
- :mod:`orchestrator.tuning.study` — the ask/tell loop over Dask workers, the
  Optuna storage, resuming;
- :mod:`orchestrator.tuning.report` — ``best.toml``, ``trials.parquet``,
  figures and ``report.md``.

See ``docs/tuning.md``.
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

from orchestrator.tuning.spec import TuneSpec, load_tune, tune_from_dict

__all__ = ["TuneSpec", "load_tune", "run_tune", "tune_cli", "tune_from_dict", "write_outputs"]


def run_tune(*args: Any, **kwargs: Any) -> Any:
    """See :func:`orchestrator.tuning.study.run_tune`."""
    from orchestrator.tuning.study import run_tune as _run

    return _run(*args, **kwargs)


def write_outputs(*args: Any, **kwargs: Any) -> Any:
    """See :func:`orchestrator.tuning.report.write_outputs`."""
    from orchestrator.tuning.report import write_outputs as _write

    return _write(*args, **kwargs)


def tune_cli(args: Any) -> int:
    """``vargain tune SPEC --out DIR [--trials N] [--workers N | --scheduler URL] ...``."""
    from orchestrator.tuning.report import write_outputs as _write
    from orchestrator.tuning.study import run_tune as _run

    spec = load_tune(args.spec)
    out = Path(args.out) if args.out else Path("results") / "tunes" / spec.name
    fmus = Path(args.fmus)
    try:
        study = _run(
            spec,
            out,
            fmu_dir=fmus,
            trials=args.trials,
            scheduler=args.scheduler,
            n_workers=args.workers,
            progress=not args.quiet,
            storage=args.storage,
        )
    except KeyboardInterrupt:
        # every finished trial is in the storage; write what there is, then exit 130
        from orchestrator.tuning.study import open_study, trial_table, write_trial_table

        try:
            write_trial_table(out, trial_table(open_study(spec, out, args.storage), spec))
        except Exception:  # noqa: BLE001, S110 - best effort while interrupted
            pass
        raise
    summary = _write(spec, study, out, fmu_dir=fmus, simulate=not args.no_simulate)
    c = summary["counts"]
    print(
        f"results written to {out}/ ({summary['trials']} trials: {c['feasible']} feasible, "
        f"{c['infeasible']} infeasible, {c['failed']} failed)"
    )
    best = summary["best"]
    if best is None:
        print(f"vargain: no feasible trial in {out}", file=sys.stderr)
        return 1
    print(f"  best trial #{best['trial']}: {spec.metric} = {best['value']:.6g}")
    for k, v in best["params"].items():
        print(f"    {k} = {v:.6g}" if isinstance(v, float) else f"    {k} = {v}")
    d = summary.get("default")
    if d is not None:
        print(
            f"  current defaults: {spec.metric} = {d['value']:.6g}"
            + ("" if d.get("feasible", True) else " (infeasible)")
        )
    print(f"  fragment: {out}/best.toml")
    return 0
