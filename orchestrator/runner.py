"""Moved: re-exports :mod:`orchestrator.studies.runs` (with its metrics and claims; documented public path)."""

from typing import Any

from orchestrator.studies.claims import check_claims  # noqa: F401
from orchestrator.studies.metrics import cartesian_error, run_metrics, tracking_error  # noqa: F401
from orchestrator.studies.runs import (  # noqa: F401
    RunOutcome,
    resolve_fmu,
    run_experiment,
    run_experiment_cli,
    run_ssp,
    system_spec,
    write_csv,
)


def __getattr__(name: str) -> Any:
    """``TAU_MAX`` (robot -> torque limits) now comes from the robot models."""
    if name == "TAU_MAX":
        from orchestrator.studies.robots import robot_names, torque_limits

        return {r: torque_limits(r) for r in robot_names()}
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
