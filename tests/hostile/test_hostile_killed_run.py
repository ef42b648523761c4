"""Issue 23: SIGKILL of ``vargain run``.

Its ``summary.json`` says the experiment was interrupted (the word, or ``"status":
"incomplete"`` with the runs still ``pending``: SIGKILL runs no code, so the marker must be
there before the kill), and the next ``vargain run`` (same temporary folder) removes what
the killed process left there.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import hostile_calls as hc
import pytest

pytestmark = [pytest.mark.hostile, pytest.mark.fmu]

#: Simulated seconds per controller run: long enough that the second run is still going
#: when the first run's summary.json appears (each run takes > 1 s of wall time here).
STOP_TIME = "20"
#: Wall-clock limit for the first run to finish (a failure, not a race, if exceeded).
FIRST_RUN_LIMIT = 240.0


def _vargain_run(out: Path, fmu_dir: Path, env: dict[str, str], stop_time: str) -> list[str]:
    return [
        sys.executable,
        "-m",
        "orchestrator.cli",
        "run",
        "sofpd-vs-pd",
        "--out",
        str(out),
        "--fmus",
        str(fmu_dir),
        "--no-plots",
        "--quiet",
        "--stop-time",
        stop_time,
    ]


def _entries(tmp: Path) -> set[str]:
    return {x.name for x in tmp.iterdir()}


@pytest.mark.slow
def test_a_killed_run_is_marked_interrupted_and_the_next_run_cleans_up(
    fmu_dir: Path, tmp_path: Path
) -> None:
    tmp = tmp_path / "tmp"
    tmp.mkdir()
    env = hc.fmpy_env({"TMPDIR": str(tmp)})
    out = tmp_path / "killed"
    p = subprocess.Popen(
        _vargain_run(out, fmu_dir, env, STOP_TIME),
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
    )
    try:
        deadline = time.monotonic() + FIRST_RUN_LIMIT
        # kill during the second controller run: after the first run's summary.json, once
        # the second run has put something (its extracted FMUs) in the temporary folder
        while not (out / "summary.json").exists() or not _entries(tmp):
            assert p.poll() is None, f"vargain run ended early: {p.stderr.read().decode()[-2000:]}"
            assert time.monotonic() < deadline, "the second controller run did not start"
            time.sleep(0.02)
        os.kill(p.pid, signal.SIGKILL)
    finally:
        if p.poll() is None:
            p.kill()
        p.wait()
        p.stderr.close()
    assert p.returncode == -signal.SIGKILL, f"the run was not killed (exit {p.returncode})"
    summary = json.loads((out / "summary.json").read_text())
    left = _entries(tmp)
    again = subprocess.run(
        _vargain_run(tmp_path / "next", fmu_dir, env, "0.05"),
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
        check=False,
    )
    assert again.returncode == 0, again.stderr[-2000:]
    still = sorted(left & _entries(tmp))
    problems = []
    marked = "interrupted" in json.dumps(summary) or (
        summary.get("status") == "incomplete" and summary.get("pending")
    )
    if not marked:
        problems.append(f"summary.json does not say it was interrupted: keys {sorted(summary)}")
    if still:
        problems.append(
            f"the next run left the killed run's folders {still} (before: {sorted(left)})"
        )
    assert problems == []
