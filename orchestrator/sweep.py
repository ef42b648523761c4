"""Moved: re-exports :mod:`orchestrator.batch` (spec, execution, results, cli)."""

from orchestrator.batch.cli import sweep_cli  # noqa: F401
from orchestrator.batch.execution import (  # noqa: F401
    EXEC_LOG_ENV,
    close,
    connect,
    run_sweep,
    run_task,
)
from orchestrator.batch.results import (  # noqa: F401
    flatten_metrics,
    read_results,
    read_rows,
    summarize,
    write_report,
    write_tables,
)
from orchestrator.batch.spec import (  # noqa: F401
    COMPONENTS,
    DISTRIBUTIONS,
    MODES,
    SWEEP_DIR,
    ParameterSpec,
    SweepSpec,
    expand,
    load_sweep,
    points,
    resolved_experiment,
    sweep_from_dict,
    validate_targets,
)
