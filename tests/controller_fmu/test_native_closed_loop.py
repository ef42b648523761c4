"""sofpd-vs-pd and sofpd-table7 on built FMUs: compiled cores against the Python path.

Each side runs in a fresh process (``VARGAIN_NATIVE=0`` / the compiled cores);
every recorded trace of every run must be identical to the bit
(``benchmarks/native_closed_loop.py`` prints the same comparison).
"""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

pytestmark = [pytest.mark.fmu, pytest.mark.slow]

SCRIPT = Path(__file__).resolve().parents[2] / "benchmarks" / "native_closed_loop.py"


def _script():
    spec = importlib.util.spec_from_file_location("native_closed_loop", SCRIPT)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_sofpd_experiments_bit_identical(fmu_dir, native_cores):
    res = _script().compare(fmu_dir)
    assert res["native"]["sofpd_native"] and res["native"]["table3_native"]
    assert not res["python"]["sofpd_native"] and not res["python"]["table3_native"]
    assert set(res["runs"]) == {
        "sofpd-vs-pd/sofpd",
        "sofpd-vs-pd/pd",
        "sofpd-vs-pd/pd_at_bounds",
        "sofpd-table7/sofpd",
        "sofpd-table7/sofpd_t7",
        "sofpd-table7/pd",
    }
    for key, run in res["runs"].items():
        assert run["samples"] == 8001, key
        assert run["bit_identical"], f"{key}: max |diff| {run['max_abs_diff']:g}"
