"""Old path of :mod:`orchestrator.engine.interop`."""

from orchestrator.engine.interop import *  # noqa: F403
