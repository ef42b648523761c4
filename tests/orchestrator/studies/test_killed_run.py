"""A ``vargain run`` killed with SIGKILL: its summary says so, the next run cleans its folders.

A real ``vargain run regulation`` (five controller runs) runs in a subprocess with
a temporary folder of its own (``TMPDIR``); once its ``summary.json`` lists the first
finished run, and the folders of the next one are extracted, it is killed.  The summary must then hold that run, say
``"status": "incomplete"`` and list the runs still pending; the killed process's
extraction folders are still in the temporary folder (it ran no exit handler),
and the next ``vargain run`` removes them, and only them.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from orchestrator.engine import extraction

ROOT = Path(__file__).resolve().parents[3]

pytestmark = pytest.mark.fmu


def _vargain(tmp: Path, *args: str) -> subprocess.Popen:
    env = {**os.environ, "PYTHONPATH": str(ROOT), "TMPDIR": str(tmp)}
    return subprocess.Popen(  # noqa: S603 - fixed interpreter and arguments
        [sys.executable, "-m", "orchestrator.cli", "run", *args, "--quiet", "--no-plots"],
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        cwd=tmp,
    )


def _summary(path: Path) -> dict | None:
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        return None  # atomic writes: a summary that exists is always whole


def _folders(tmp: Path, pid: int) -> list[str]:
    return sorted(p.name for p in tmp.iterdir() if p.name.startswith(f"vargain-{pid}-"))


def _wait_for(condition, proc: subprocess.Popen, what: str, limit: float = 600.0):
    """Poll ``condition()`` (a file's content) until it holds; fail if the process ends first."""
    deadline = time.monotonic() + limit
    while time.monotonic() < deadline:
        value = condition()
        if value:
            return value
        if proc.poll() is not None:
            pytest.fail(f"vargain run ended ({proc.returncode}) before {what}: "
                        f"{proc.stderr.read().decode()[-2000:]}")  # fmt: skip
        time.sleep(0.02)
    pytest.fail(f"no {what} within {limit} s")


@pytest.mark.slow
def test_a_killed_run_says_incomplete_and_the_next_run_cleans_up(
    fmu_dir: Path, tmp_path: Path
) -> None:
    tmp = tmp_path / "tmp"
    tmp.mkdir()
    out = tmp_path / "killed"
    # a live process's folder (this one's) and one of a concurrent vargain: both stay
    mine = tmp / f"vargain-{extraction.owner_tag()}-{'a' * 16}"
    mine.mkdir()
    proc = _vargain(tmp, "regulation", "--out", str(out), "--fmus", str(fmu_dir),
                    "--stop-time", "1.0")  # fmt: skip
    try:
        first = _wait_for(
            lambda: (s := _summary(out / "summary.json")) is not None and s["runs"] and s,
            proc,
            "the first finished run",
        )
        _wait_for(lambda: _folders(tmp, proc.pid), proc, "the next run's extraction folders")
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        proc.stderr.close()
    assert proc.returncode == -signal.SIGKILL
    summary = _summary(out / "summary.json")
    assert summary is not None and summary["status"] == "incomplete"
    assert summary["pid"] == proc.pid
    assert set(first["runs"]) <= set(summary["runs"])
    assert summary["pending"] and set(summary["runs"]).isdisjoint(summary["pending"])
    assert set(summary["runs"]) | set(summary["pending"]) == {"pd", "pid", "tanh", "pdv", "sinhv"}
    assert all(m["completed"] for m in summary["runs"].values())
    assert not list(out.glob(".*.tmp"))  # no half-written summary beside it
    left = _folders(tmp, proc.pid)
    assert left  # the run killed with its FMUs extracted

    second = tmp_path / "next"
    nxt = _vargain(tmp, "sofpd-vs-pd", "--out", str(second), "--fmus", str(fmu_dir),
                   "--stop-time", "0.01")  # fmt: skip
    _, err = nxt.communicate(timeout=600)
    assert nxt.returncode == 0, err.decode()[-2000:]
    assert _summary(second / "summary.json")["status"] == "complete"
    names = {p.name for p in tmp.iterdir()}
    assert names.isdisjoint(left)  # the killed process's folders are gone
    assert mine.name in names  # a live process's folder is kept
    assert not _folders(tmp, nxt.pid)  # and it removed its own at exit
