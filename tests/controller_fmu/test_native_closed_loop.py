"""Every experiment of ``paper`` on built FMUs: compiled cores against the Python path.

Each side runs in a fresh process (``VARGAIN_NATIVE=0``: the Python laws,
references and plant step; else the compiled cores the FMUs ship).  Every
recorded trace of every run must agree within 1e-12 rad (positions ``q``,
``qd``) and 1e-9 N m (``tau``, ``tau_applied``); gains within 1e-9.  No
quantization or stick-slip decision flips in these runs (a flip would show as
a difference far above these bounds).  ``benchmarks/native_closed_loop.py``
prints the same comparison.
"""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

pytestmark = [pytest.mark.fmu, pytest.mark.slow]

SCRIPT = Path(__file__).resolve().parents[2] / "benchmarks" / "native_closed_loop.py"
RAD_TOL = 1e-12
TAU_TOL = 1e-9
#: Samples of each experiment (stop time / 2.5 ms + 1) and its controller runs.
RUNS = {
    "sofpd-vs-pd": (8001, ("sofpd", "pd", "pd_at_bounds")),
    "sofpd-table7": (8001, ("sofpd", "sofpd_t7", "pd")),
    "regulation": (4001, ("pd", "pid", "tanh", "pdv", "sinhv")),
    "circle": (8801, ("pd", "pid", "tanh", "pdv", "sinhv")),
}


def _script():
    spec = importlib.util.spec_from_file_location("native_closed_loop", SCRIPT)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_paper_experiments_within_tolerance(fmu_dir, native_cores):
    res = _script().compare(fmu_dir)
    cores = ("sofpd_native", "laws_native", "table3_native", "circle_native")
    assert all(res["native"][c] for c in cores) and not any(res["python"][c] for c in cores)
    assert set(res["runs"]) == {f"{e}/{r}" for e, (_, runs) in RUNS.items() for r in runs}
    for key, run in res["runs"].items():
        assert run["samples"] == RUNS[key.split("/")[0]][0], key
        assert run["max_angle_diff_rad"] <= RAD_TOL, f"{key}: {run}"
        assert run["max_torque_diff_nm"] <= TAU_TOL, f"{key}: {run}"
        assert run["max_abs_diff"] <= TAU_TOL, f"{key}: {run}"
