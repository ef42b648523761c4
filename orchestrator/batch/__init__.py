"""Batch: parameter sweeps of an experiment (``vargain sweep SPEC``).

* :mod:`~orchestrator.batch.spec` -- the sweep TOML: parsing and validation
  (``sweep_from_dict``, ``load_sweep``), checks against the FMUs
  (``validate_targets``) and expansion into runs (``points``, ``expand``);
* :mod:`~orchestrator.batch.execution` -- Dask: worker-side runs
  (``run_task``), the cluster (``connect``, ``close``) and resumable sweeps
  (``run_sweep``);
* :mod:`~orchestrator.batch.results` -- ``rows.jsonl``, parquet/CSV tables,
  the summary and ``report.md`` (``read_results``, ``write_report``, ...);
* :mod:`~orchestrator.batch.cli` -- ``sweep_cli``.

May import: ``orchestrator.studies`` (an experiment, its runs and metrics), the
engine (``orchestrator.engine.master``, ``.progress``), ``orchestrator.tomlcheck`` and
``vargain``.  Must not import ``orchestrator.analysis``; nothing in studies or
the engine imports batch.
"""
