"""Built pythonfmu FMUs, ``VARGAIN_NATIVE=0`` against the compiled cores, step by step.

Each law FMU (pd2, pd3, pid3, tanh3, pdv3, sinhv3) is driven by ``fmpy`` with
the same 600 random input samples on both sides, so both start every step
from the same state (the laws' state is the previous position and the PID
integral, both functions of the inputs); the reference FMUs (Table 3,
circle) are sampled for 25 s.  Each side runs in a fresh process (the FMU's
Python reads ``VARGAIN_NATIVE`` there).  Tolerances: tau, kp, kv <= 1e-9;
qd <= 1e-12 rad, dqd <= 1e-12 rad/s, ddqd <= 1e-11 rad/s^2.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

pytestmark = pytest.mark.fmu

T = 0.0025
LAW_FMUS = {"pd2": 2, "pd3": 3, "pid3": 3, "tanh3": 3, "pdv3": 3, "sinhv3": 3}
REFERENCE_FMUS = {"reference_table3": 2, "reference_circle": 3}
TAU_TOL = 1e-9
REFERENCE_TOL = {"qd": 1e-12, "dqd": 1e-12, "ddqd": 1e-11}


def _names(base: str, n: int) -> list[str]:
    return [f"{base}[{i}]" for i in range(1, n + 1)]


def _law_inputs(n: int, steps: int, seed: int) -> np.ndarray:
    """Structured fmpy input: time and q, dq, qd, dqd with errors up to ~1 rad."""
    rng = np.random.default_rng(seed)
    fields = [_names(v, n) for v in ("q", "dq", "qd", "dqd")]
    dtype = [("time", float)] + [(name, float) for group in fields for name in group]
    signals = np.zeros(steps, dtype=dtype)
    signals["time"] = np.arange(steps) * T
    for name in fields[0] + fields[2]:
        signals[name] = np.cumsum(rng.normal(0.0, 0.02, steps))
    for name in fields[1] + fields[3]:
        signals[name] = rng.normal(0.0, 1.0, steps)
    return signals


def child(fmu_dir: str, out: str) -> None:
    """Run every FMU of :data:`LAW_FMUS` and :data:`REFERENCE_FMUS`; save the outputs."""
    from fmpy import simulate_fmu

    results = {}
    for k, (name, n) in enumerate(LAW_FMUS.items()):
        outputs = [x for v in ("tau", "kp", "kv") for x in _names(v, n)]
        res = simulate_fmu(
            str(Path(fmu_dir) / f"{name}.fmu"),
            step_size=T,
            stop_time=599 * T,
            output_interval=T,
            input=_law_inputs(n, 600, seed=k),
            output=outputs,
        )
        results[name] = np.array([res[x] for x in outputs])
    for name, n in REFERENCE_FMUS.items():
        outputs = [x for v in ("qd", "dqd", "ddqd") for x in _names(v, n)]
        res = simulate_fmu(
            str(Path(fmu_dir) / f"{name}.fmu"),
            step_size=T,
            stop_time=25.0,
            output_interval=T,
            output=outputs,
        )
        results[name] = np.array([res[x] for x in outputs])
    np.savez(out, **results)


def _run(fmu_dir: Path, tmp_path: Path, native: bool) -> dict[str, np.ndarray]:
    out = tmp_path / f"{'native' if native else 'python'}.npz"
    here = Path(__file__).resolve().parent
    code = (
        f"import sys; sys.path[:0] = [{str(here)!r}, {str(here.parent)!r}]; "
        f"import test_native_fmus as m; m.child({str(fmu_dir)!r}, {str(out)!r})"
    )
    env = dict(os.environ, VARGAIN_NATIVE="1" if native else "0")
    subprocess.run([sys.executable, "-c", code], env=env, check=True, timeout=600)
    with np.load(out) as data:
        return {k: data[k] for k in data.files}


def test_built_fmus_compiled_against_python_per_step(fmu_dir, native_cores, tmp_path):
    py, nat = _run(fmu_dir, tmp_path, False), _run(fmu_dir, tmp_path, True)
    assert set(py) == set(nat) == set(LAW_FMUS) | set(REFERENCE_FMUS)
    for name in LAW_FMUS:
        assert py[name].shape == nat[name].shape and py[name].shape[1] >= 600, name
        assert np.all(np.isfinite(py[name]))
        assert np.max(np.abs(py[name] - nat[name])) <= TAU_TOL, name
    for name, n in REFERENCE_FMUS.items():
        diff = np.abs(py[name] - nat[name]).reshape(3, n, -1)
        assert diff.shape[2] >= 10_000, name
        for k, (signal, tol) in enumerate(REFERENCE_TOL.items()):
            assert diff[k].max() <= tol, f"{name} {signal}: {diff[k].max():g}"
