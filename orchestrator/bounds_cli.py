"""Moved: re-exports :mod:`orchestrator.analysis.bounds_cli`."""

from orchestrator.analysis.bounds_cli import bound_sinh_main, bound_sofpd_main  # noqa: F401
