"""Fixtures shared by the orchestrator's tests."""

from __future__ import annotations

import pytest


@pytest.fixture(scope="module")
def cluster_client():
    """A real Dask cluster as ``vargain sweep/tune --workers 2`` starts it
    (:func:`orchestrator.batch.execution.local_cluster`: 2 worker processes, 1 thread each)."""
    from orchestrator.batch.execution import close, local_cluster

    client, cluster = local_cluster(2)
    yield client
    close(client, cluster)
