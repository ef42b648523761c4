"""Dask worker preload for sweep workers of an external cluster.

``dask worker tcp://HOST:PORT --nthreads 1 --nworkers N --preload
orchestrator.batch.preload`` has every worker import what a sweep's runs need
when it starts (:func:`orchestrator.batch.execution.import_run_modules`, ~0.7 s
of CPU), as the embedded cluster's workers do, instead of at the start of the
first sweep.
"""

from __future__ import annotations

from typing import Any


def dask_setup(worker: Any) -> None:
    """Dask's preload hook: import what runs need."""
    from orchestrator.batch.execution import import_run_modules

    import_run_modules()
