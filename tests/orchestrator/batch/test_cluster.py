"""The sweep's Dask clusters: the embedded one starts no dashboard unless asked, and
the lean worker settings reach the workers of an external cluster too."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest
import worker_probes

from orchestrator.batch.execution import LOCAL_CLUSTER_CONFIG, close, connect

ROOT = Path(__file__).resolve().parents[3]

_NO_DASHBOARD_PROBE = """
import json, socket, warnings
from orchestrator.batch.execution import close, local_cluster

if __name__ == "__main__":
    holder = socket.socket()
    try:  # whoever holds 8787 (this probe or another cluster on the machine)
        holder.bind(("", 8787))
        holder.listen()
    except OSError:
        pass
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        client, cluster = local_cluster(1)
        try:
            sockets = [
                s.getsockname()[:2] for s in cluster.scheduler.http_server._sockets.values()
            ]
        finally:
            close(client, cluster)
    print(json.dumps({"warnings": [str(w.message) for w in caught], "http": sockets}))
"""


def _env() -> dict[str, str]:
    return {
        **os.environ,
        "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]),
    }


@pytest.mark.slow
def test_embedded_cluster_starts_no_dashboard_and_takes_no_well_known_port(
    tmp_path: Path,
) -> None:
    script = tmp_path / "probe.py"
    script.write_text(_NO_DASHBOARD_PROBE)
    p = subprocess.run(
        [sys.executable, str(script)], capture_output=True, text=True, timeout=120, env=_env(),
        check=False,
    )  # fmt: skip
    assert p.returncode == 0, p.stderr
    res = json.loads(p.stdout.strip().splitlines()[-1])
    assert not [w for w in res["warnings"] if "8787" in w or "dashboard" in w.lower()]
    assert "8787" not in p.stderr
    # the scheduler's plain HTTP endpoints only, on a free port of the loopback interface
    assert res["http"] and all(host == "127.0.0.1" and port != 8787 for host, port in res["http"])


def _lean_state(dask_worker: Any) -> dict[str, Any]:
    import dask

    pcs = dask_worker.periodic_callbacks
    return {
        "config": {key: dask.config.get(key) for key in LOCAL_CLUSTER_CONFIG},
        "tick_ms": pcs["tick"].callback_time,
        "monitor_ms": pcs["monitor"].callback_time,
        "profiling": "profile" in pcs,
    }


def _huge_pages_always() -> bool:
    try:
        return "[always]" in Path("/sys/kernel/mm/transparent_hugepage/enabled").read_text()
    except OSError:
        return False


def _nanny_memory_ms(dask_worker: Any) -> float | None:
    pc = dask_worker.periodic_callbacks.get("memory_monitor")
    return None if pc is None else pc.callback_time


@pytest.mark.slow
def test_external_workers_get_the_lean_settings(tmp_path: Path) -> None:
    """``dask scheduler`` + ``dask worker --nworkers 2 --nthreads 1`` with Dask's
    defaults: after ``connect``, both workers (already running) run with
    LOCAL_CLUSTER_CONFIG, their periodic callbacks re-timed, the profiler off and
    big arrays reused without page faults, and their nannies check memory every
    second instead of every 0.1 s.  Started with the vargain preload, they have
    imported what runs need."""
    dask_bin = Path(sys.executable).with_name("dask")
    sched_file = tmp_path / "scheduler.json"
    env = {k: v for k, v in _env().items() if not k.startswith("DASK_")}
    procs = [
        subprocess.Popen(
            [
                str(dask_bin),
                "scheduler",
                "--no-dashboard",
                "--port",
                "0",
                "--scheduler-file",
                str(sched_file),
            ],
            env=env,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )  # fmt: skip
    ]
    client = None
    try:
        deadline = time.monotonic() + 60
        while not sched_file.is_file() and time.monotonic() < deadline:
            time.sleep(0.05)
        address = json.loads(sched_file.read_text())["address"]
        procs.append(
            subprocess.Popen(
                [
                    str(dask_bin),
                    "worker",
                    address,
                    "--nworkers",
                    "2",
                    "--nthreads",
                    "1",
                    "--no-dashboard",
                    "--preload",
                    "orchestrator.batch.preload",
                ],
                env=env,
                stdout=subprocess.DEVNULL,
                stderr=subprocess.DEVNULL,
            )  # fmt: skip
        )
        import cloudpickle
        from distributed import Client

        # the probes travel by value: the workers cannot import the test modules
        for module in (sys.modules[__name__], worker_probes):
            cloudpickle.register_pickle_by_value(module)
        with Client(address, timeout=30) as probe:
            probe.wait_for_workers(2, timeout=60)
            before = list(probe.run(_lean_state).values())
            faults_before = list(probe.run(worker_probes.reused_array_faults).values())
            preloaded = list(probe.run(worker_probes.engine_imported).values())
        assert preloaded == [True, True]  # --preload orchestrator.batch.preload
        assert before[0]["profiling"] and before[0]["tick_ms"] == 20  # Dask's defaults
        if not _huge_pages_always():  # (with 2 MiB pages a fresh mapping faults twice)
            assert min(faults_before) > 256
        client, _ = connect(address, None)
        after = list(client.run(_lean_state).values())
        assert [a["config"] for a in after] == [LOCAL_CLUSTER_CONFIG] * 2
        assert all(a["tick_ms"] == 1000 and a["monitor_ms"] == 5000 for a in after)
        assert not any(a["profiling"] for a in after)
        assert set(client.run(_nanny_memory_ms, nanny=True).values()) == {1000}
        # the allocator keeps freed arrays up to 32 MiB for reuse (tune_allocator)
        assert max(client.run(worker_probes.reused_array_faults).values()) < 16
    finally:
        import cloudpickle

        for module in (sys.modules[__name__], worker_probes):
            cloudpickle.unregister_pickle_by_value(module)
        if client is not None:
            close(client, None)
        for p in reversed(procs):
            p.terminate()
        for p in procs:
            try:
                p.wait(timeout=30)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
