"""Old path of :mod:`orchestrator.engine.ssp` (and of the experiment-level export,
:mod:`orchestrator.studies.ssp_export`)."""

from orchestrator.engine.ssp import *  # noqa: F403
from orchestrator.studies.ssp_export import export_ssp, export_ssp_cli  # noqa: F401
