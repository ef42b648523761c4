"""Moved: re-exports :mod:`orchestrator.studies.report`."""

from orchestrator.studies.report import write_figures_and_report  # noqa: F401
