"""Progress output: a tqdm bar on a terminal, one line per run in a log file."""

from __future__ import annotations

import io
import subprocess
import sys
from pathlib import Path

import pytest

from orchestrator.engine.progress import Progress


class _Tty(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_off_a_terminal_a_run_is_one_line() -> None:
    log = io.StringIO()
    p = Progress("circle: pd", 20.0, "s", stream=log)
    for k in range(1, 8001):
        p.set(k * 0.0025)
    p.close()
    lines = log.getvalue().splitlines()
    assert len(lines) == 1
    assert lines[0].startswith("circle: pd: 20/20 s in ")


def test_off_a_terminal_a_sweep_writes_one_line_per_run() -> None:
    log = io.StringIO()
    p = Progress("sweep x", 3, "run", stream=log, line_per_update=True)
    for failed in (0, 1, 1):
        p.set_postfix(failed=failed)
        p.update(1)
    p.close()
    lines = log.getvalue().splitlines()
    assert [ln.split(" in ")[0] for ln in lines] == [
        "sweep x: 1/3 run, failed 0",
        "sweep x: 2/3 run, failed 1",
        "sweep x: 3/3 run, failed 1",
    ]


def test_on_a_terminal_it_is_a_tqdm_bar() -> None:
    tty = _Tty()
    p = Progress("circle: pd", 1.0, "s", stream=tty)
    assert p.bar is not None
    for k in range(1, 5):
        p.set(k * 0.25)
    p.close()
    assert "\r" in tty.getvalue() and "100%" in tty.getvalue()


@pytest.mark.fmu
@pytest.mark.slow
def test_vargain_run_into_a_log_file_writes_one_line_per_run(fmu_dir: Path, tmp_path: Path) -> None:
    log = tmp_path / "log"
    with open(log, "w") as f:
        p = subprocess.run(
            [
                sys.executable,
                "-m",
                "orchestrator.cli",
                "run",
                "regulation",
                "--fmus",
                str(fmu_dir),
                "--stop-time",
                "0.5",
                "--no-plots",
                "--out",
                str(tmp_path / "out"),
            ],
            stdout=f,
            stderr=subprocess.STDOUT,
            check=False,
            timeout=300,
        )
    text = log.read_text()
    assert p.returncode == 0, text
    assert "\r" not in text
    progress = [ln for ln in text.splitlines() if ln.startswith("regulation: ")]
    assert [ln.split(":")[1].strip() for ln in progress] == ["pd", "pid", "tanh", "pdv", "sinhv"]
