"""Dask plugins that give every worker of a sweep the lean settings.

:data:`orchestrator.batch.execution.LOCAL_CLUSTER_CONFIG` is what the embedded
cluster starts with.  Workers of an external cluster were started with their
own configuration; :func:`register_lean_plugins` (called by
:func:`~orchestrator.batch.execution.connect`) registers
:class:`LeanWorkerPlugin` and :class:`LeanNannyPlugin`, which set the same
values in every worker (and nanny) process, already running or joining
later, and re-time the periodic callbacks those settings drive (they were
created at start-up): the event-loop watchdog (``admin.tick``), the psutil
system monitor, the memory monitor; the statistical profiler is stopped.
The worker plugin also sets the worker's allocator (:func:`tune_allocator`).
"""

from __future__ import annotations

import ctypes
import sys
from typing import Any

from distributed.diagnostics.plugin import NannyPlugin, WorkerPlugin


def _retime(server: Any, name: str, seconds: float) -> None:
    pc = server.periodic_callbacks.get(name)
    if pc is not None:
        pc.callback_time = 1000.0 * seconds  # tornado reads it for every next call


def apply_lean(server: Any, config: dict[str, Any], *, set_config: bool = True) -> None:
    """Re-time ``server``'s periodic callbacks to ``config`` (and set it in this process)."""
    import dask
    from dask.utils import parse_timedelta

    if set_config:
        dask.config.set(config)  # for everything the process creates from now on
    tick = config.get("distributed.admin.tick.interval")
    if tick:
        seconds = parse_timedelta(tick, default="ms")
        _retime(server, "tick", seconds)
        if hasattr(server, "_tick_interval"):
            server._tick_interval = seconds
    monitor = config.get("distributed.admin.system-monitor.interval")
    if monitor:
        _retime(server, "monitor", parse_timedelta(monitor))
    memory = config.get("distributed.worker.memory.monitor-interval")
    if memory:
        _retime(server, "memory_monitor", parse_timedelta(memory))
    if config.get("distributed.worker.profile.enabled") is False:
        for name in ("profile", "profile-cycle"):
            pc = server.periodic_callbacks.pop(name, None)
            if pc is not None:
                pc.stop()


#: ``mallopt`` parameter numbers of glibc's ``malloc.h``.
M_TRIM_THRESHOLD, M_MMAP_THRESHOLD = -1, -3
#: glibc ``mallopt`` settings of a worker (bytes).  Dask's nannies start a worker with
#: ``MALLOC_TRIM_THRESHOLD_=65536`` (``distributed.nanny.pre-spawn-environ``); setting
#: it also fixes glibc's mmap threshold at 128 KiB, so every array above that (a
#: stack of 64 runs' traces for their metrics: ~4 MB) is a fresh mapping whose
#: pages fault in one by one: 28 page faults per 1 s sofpd-vs-pd run instead of
#: 2.7.  With these values arrays up to 32 MiB come from the heap, and a worker
#: gives memory back once 64 MiB are free at its top.
ALLOCATOR: dict[int, int] = {M_MMAP_THRESHOLD: 32 << 20, M_TRIM_THRESHOLD: 64 << 20}


def tune_allocator() -> bool:
    """Set :data:`ALLOCATOR` in this process (glibc only); True if it was set."""
    if not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL("libc.so.6")
        mallopt = libc.mallopt
    except (OSError, AttributeError):  # another C library (musl)
        return False
    return all(mallopt(param, value) == 1 for param, value in ALLOCATOR.items())


class LeanWorkerPlugin(WorkerPlugin):
    """Applies the lean settings and :func:`tune_allocator` inside a worker process."""

    name = "vargain-lean-worker"

    def __init__(self, config: dict[str, Any]) -> None:
        self.config = dict(config)

    def setup(self, worker: Any) -> None:
        apply_lean(worker, self.config)
        tune_allocator()


class LeanNannyPlugin(NannyPlugin):
    """Applies the lean settings inside a nanny process (its memory check)."""

    name = "vargain-lean-nanny"
    restart = False

    def __init__(self, config: dict[str, Any]) -> None:
        self.config = dict(config)

    def setup(self, nanny: Any) -> None:
        # an embedded cluster's nannies live in the driver: its configuration stays
        apply_lean(nanny, self.config, set_config=False)


def register_lean_plugins(client: Any, config: dict[str, Any]) -> None:
    """Register both plugins on ``client``'s cluster (now and for workers joining later)."""
    client.register_plugin(LeanWorkerPlugin(config))
    client.register_plugin(LeanNannyPlugin(config))
