"""Moved: re-exports :mod:`orchestrator.studies.metrics`."""

from orchestrator.studies.metrics import (  # noqa: F401
    cartesian_error,
    l2_norm,
    l2_per_joint,
    run_metrics,
    tracking_error,
    value_range,
)
