"""``vargain run`` and ``vargain export-ssp`` with ``--fmu-kind standalone``."""

from __future__ import annotations

import zipfile
from pathlib import Path

import numpy as np
import pytest

from orchestrator.cli import main

pytestmark = pytest.mark.fmu


def _csv(path: Path) -> np.ndarray:
    return np.genfromtxt(path, delimiter=",", names=True)


def test_run_with_standalone_fmus_gives_the_pythonfmu_results(
    fmu_dir: Path, standalone_dir: Path, tmp_path: Path
) -> None:
    outs = {}
    for kind in ("pythonfmu", "standalone"):
        out = tmp_path / kind
        argv = ["run", "sofpd-vs-pd", "--stop-time", "0.5", "--no-plots", "--quiet"]
        argv += ["--fmus", str(fmu_dir), "--out", str(out), "--fmu-kind", kind]
        assert main(argv) == 0
        outs[kind] = out
    for csv in sorted(outs["pythonfmu"].glob("*.csv")):
        ref, alone = _csv(csv), _csv(outs["standalone"] / csv.name)
        for name in ref.dtype.names:
            assert np.max(np.abs(ref[name] - alone[name])) <= 1e-12, (csv.name, name)


def test_export_ssp_packs_the_standalone_fmus(
    fmu_dir: Path, standalone_dir: Path, tmp_path: Path
) -> None:
    ssp = tmp_path / "sofpd.ssp"
    argv = ["export-ssp", "sofpd-vs-pd", "--controller", "sofpd", "--out", str(ssp)]
    assert main([*argv, "--fmus", str(fmu_dir), "--fmu-kind", "standalone"]) == 0
    with zipfile.ZipFile(ssp) as zf:
        for component in ("controller", "reference"):
            with zf.open(f"resources/{component}.fmu") as member, zipfile.ZipFile(member) as fmu:
                assert "resources/vargain_standalone.json" in fmu.namelist()
