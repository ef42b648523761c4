"""Moved: re-exports :mod:`orchestrator.analysis.robot_constants`."""

from orchestrator.analysis.robot_constants import *  # noqa: F403
from orchestrator.analysis.robot_constants import __all__  # noqa: F401
