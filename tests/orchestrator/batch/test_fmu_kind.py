"""``vargain sweep --fmu-kind standalone``: the standalone FMUs are loaded and the
sweep's results equal the pythonfmu sweep's."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import pytest
import tomli_w

from orchestrator.batch.results import read_results

pytestmark = pytest.mark.fmu

#: Columns that legitimately differ between two executions of the same run
#: (with every other ``*_time_s`` and ``*_pid`` column).
VOLATILE = {"wall_time_s", "cpu_time_s", "task_time_s", "worker_pid"}


def _sweep(spec: Path, out: Path, fmu_dir: Path, kind: str) -> list[dict]:
    cmd = [sys.executable, "-m", "orchestrator.cli", "sweep", str(spec), "--out", str(out)]
    cmd += ["--fmus", str(fmu_dir), "--workers", "1", "--quiet", "--fmu-kind", kind]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=600, check=False)
    assert proc.returncode == 0, proc.stderr
    return read_results(out)


@pytest.mark.slow
def test_sweep_fmu_kind_standalone_loads_the_standalone_fmus_and_gives_the_same_rows(
    fmu_dir: Path, tmp_path: Path
) -> None:
    spec = tmp_path / "kind.toml"
    data = {
        "name": "kind",
        "experiment": "sofpd-vs-pd",
        "runs": ["sofpd"],
        "stop_time": 0.25,
        "parameters": [{"target": "plant.payload", "values": [0.0, 1.0]}],
    }
    spec.write_text(tomli_w.dumps(data))
    rows = {k: _sweep(spec, tmp_path / k, fmu_dir, k) for k in ("pythonfmu", "standalone")}
    metas = {k: json.loads((tmp_path / k / "sweep.json").read_text()) for k in rows}
    assert metas["pythonfmu"]["fmu_kind"] == "pythonfmu"
    assert metas["standalone"]["fmu_kind"] == "standalone"
    alone = {Path(f).parent.name + "/" + Path(f).name for f in metas["standalone"]["fmu_files"]}
    assert {"standalone/sofpd2.fmu", "standalone/reference_table3.fmu"} <= alone
    assert not any("/standalone/" in f for f in metas["pythonfmu"]["fmu_files"])
    assert len(rows["pythonfmu"]) == len(rows["standalone"]) == 2
    compared = 0
    for a, b in zip(rows["pythonfmu"], rows["standalone"], strict=True):
        assert a["status"] == b["status"] == "ok"
        for key, value in a.items():
            volatile = key in VOLATILE or key.endswith(("_time_s", "_pid"))
            if volatile or not isinstance(value, float) or math.isnan(value):
                continue
            assert abs(value - b[key]) <= 1e-12, (a["run_id"], key, value, b[key])
            compared += 1
    assert compared > 10


def test_resuming_a_sweep_with_the_other_fmu_kind_is_refused(tmp_path: Path) -> None:
    """A folder of pythonfmu rows never gets standalone rows appended (and back)."""
    from types import SimpleNamespace

    from orchestrator.batch.execution import _prepare_dir
    from vargain.errors import ConfigurationError

    spec = SimpleNamespace(
        name="s", source="s.toml", spec_hash="h" * 64, targets=[], to_dict=lambda: {}
    )
    _prepare_dir(spec, tmp_path, 3, {"fmu_kind": "pythonfmu", "fmu_files": []})
    _prepare_dir(spec, tmp_path, 3, {"fmu_kind": "pythonfmu", "fmu_files": []})  # resumes
    with pytest.raises(ConfigurationError, match=r"fmu_kind='pythonfmu'.*--fmu-kind pythonfmu"):
        _prepare_dir(spec, tmp_path, 3, {"fmu_kind": "standalone", "fmu_files": []})
