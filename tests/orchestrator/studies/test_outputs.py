"""Results survive output faults, and runs are deterministic across processes."""

from __future__ import annotations

import errno
import json
import subprocess
import sys

import numpy as np
import pytest

from orchestrator.cli import main
from orchestrator.studies import runs as runner
from orchestrator.studies.experiments import load_experiment
from vargain.errors import OutputError

pytestmark = pytest.mark.fmu


def test_full_disk_keeps_what_was_written_and_names_the_file(tmp_path, fmu_dir, monkeypatch):
    real = np.savetxt
    calls = []

    def savetxt(path, *args, **kwargs):
        calls.append(path)
        if len(calls) == 2:  # the second run's CSV
            raise OSError(errno.ENOSPC, "No space left on device")
        return real(path, *args, **kwargs)

    monkeypatch.setattr(runner.np, "savetxt", savetxt)
    exp = load_experiment("sofpd-vs-pd")
    with pytest.raises(OutputError) as info:
        runner.run_experiment(exp, tmp_path, fmu_dir=fmu_dir, stop_time=0.2, plots=False)
    msg = str(info.value)
    assert f"cannot write {tmp_path / 'pd.csv'}: No space left on device" in msg
    assert "runs finished before: sofpd, pd" in msg
    assert (tmp_path / "sofpd.csv").is_file()
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["runs"]["sofpd"]["completed"]


def test_cli_reports_an_output_error_with_exit_1(tmp_path, fmu_dir, monkeypatch, capsys):
    def savetxt(*args, **kwargs):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(runner.np, "savetxt", savetxt)
    code = main(
        [
            "run",
            "sofpd-vs-pd",
            "--out",
            str(tmp_path),
            "--fmus",
            str(fmu_dir),
            "--stop-time",
            "0.1",
            "--quiet",
            "--no-plots",
        ]
    )
    assert code == 1
    err = capsys.readouterr().err
    assert err.startswith("vargain: output error: cannot write") and "Traceback" not in err


@pytest.mark.slow
def test_runs_are_bit_identical_across_processes(tmp_path, fmu_dir):
    outs = []
    for name in ("a", "b"):
        out = tmp_path / name
        subprocess.run(
            [
                sys.executable,
                "-m",
                "orchestrator.cli",
                "run",
                "regulation",
                "--out",
                str(out),
                "--fmus",
                str(fmu_dir),
                "--stop-time",
                "0.5",
                "--quiet",
                "--no-plots",
            ],
            check=True,
            capture_output=True,
            timeout=600,
        )
        outs.append(out)
    for run in ("pd", "pid", "tanh", "pdv", "sinhv"):
        assert (outs[0] / f"{run}.csv").read_bytes() == (outs[1] / f"{run}.csv").read_bytes()
    a, b = (json.loads((o / "summary.json").read_text()) for o in outs)
    for run in a["runs"]:
        a["runs"][run].pop("wall_time_s")
        b["runs"][run].pop("wall_time_s")
    assert json.dumps(a, sort_keys=True) == json.dumps(b, sort_keys=True)
