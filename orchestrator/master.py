"""Old path of :mod:`orchestrator.engine.master` (``orchestrator.master.simulate`` stays public)."""

from orchestrator.engine.master import *  # noqa: F403
from orchestrator.engine.master import __doc__ as _doc  # noqa: F401
