"""Probes a test runs inside Dask worker processes (``client.run``).

Shipped by value (``cloudpickle.register_pickle_by_value``): the workers need not
import this module.
"""

from __future__ import annotations

import sys


def reused_array_faults() -> float:
    """Page faults per reuse of a freed 3 MiB array, one write per 4 KiB page (768 if
    every such array is a fresh mapping: Dask's MALLOC_TRIM_THRESHOLD_).  Below 4 MiB,
    where numpy advises huge pages (then a fresh mapping may fault only twice)."""
    import resource

    import numpy as np

    np.empty(3 << 17)[::512] = 1.0
    f0 = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    for _ in range(20):
        np.empty(3 << 17)[::512] = 1.0
    return (resource.getrusage(resource.RUSAGE_SELF).ru_minflt - f0) / 20


def engine_imported() -> bool:
    """Whether this process imported what runs need (``import_run_modules``)."""
    return "orchestrator.engine.master" in sys.modules and "pandas" in sys.modules
