"""The conformance matrix of docs/interop.md: vargain's FMUs in masters that are not ours.

Each test is one row: the same system (or FMU) run by another master with that
master's defaults, compared with vargain's own master, and the difference
explained by an independent construction rather than a tolerance.
"""

from __future__ import annotations

import subprocess
from dataclasses import replace
from pathlib import Path

import fmu_helpers
import numpy as np
import pytest

pytest.importorskip("fmu_manipulation_toolbox")

STOP = 2.0


def _spec(fmu_dir: Path, experiment: str = "sofpd-vs-pd", run: str = "sofpd"):
    from orchestrator.studies.experiments import load_experiment
    from orchestrator.studies.runs import system_spec

    return system_spec(load_experiment(experiment), run, fmu_dir)


def with_initial_transfer(spec):
    """``spec`` whose connected inputs start at their sources' t = 0 outputs.

    That is what an FMU container does before its first step (it reads every
    embedded FMU's outputs after initialization and feeds them to the linked
    inputs); our ``jacobi`` mode and libcosim step from the inputs' start values.
    """
    from orchestrator.engine.master import System

    starts: dict[str, dict[str, float]] = {c.name: dict(c.parameters) for c in spec.components}
    with System(replace(spec, mode="jacobi")) as system:
        system.initialize(0.0)
        for k in spec.connections:
            f = system.fmus[k.src]
            starts[k.dst][k.dst_var] = f.slave.getReal([f.vr(k.src_var)])[0]
    return replace(
        spec,
        mode="jacobi",
        components=tuple(replace(c, parameters=starts[c.name]) for c in spec.components),
    )


@pytest.mark.fmu
@pytest.mark.interop
@pytest.mark.slow
@pytest.mark.parametrize(("experiment", "run"), [("sofpd-vs-pd", "sofpd"), ("regulation", "pid")])
def test_fmu_container_in_fmpy_is_jacobi_after_one_initial_transfer(
    fmu_dir: Path, tmp_path: Path, experiment: str, run: str
) -> None:
    from orchestrator.engine.interop import build_container, run_container_fmpy
    from orchestrator.engine.master import simulate

    spec = _spec(fmu_dir, experiment, run)
    fmu = build_container(spec, tmp_path / "container.fmu")
    got = run_container_fmpy(spec, STOP, output_interval=spec.step_size, container=fmu)
    n = int(round(STOP / spec.step_size)) + 1
    assert got.values.shape[0] == n
    oracle = simulate(with_initial_transfer(spec), stop_time=STOP)
    np.testing.assert_array_equal(got.time, oracle.time)
    cols = [oracle.names.index(name) for name in got.names]
    assert np.abs(got.values - oracle.values[:, cols]).max() <= 1e-12
    # ... and it does differ from plain jacobi: the start-up transfer is real
    plain = simulate(replace(spec, mode="jacobi"), stop_time=STOP)
    q = [got.names.index(f"plant.q[{i + 1}]") for i in range(2)]
    qp = [plain.names.index(f"plant.q[{i + 1}]") for i in range(2)]
    assert np.abs(got.values[:, q] - plain.values[:, qp]).max() > 1e-4


@pytest.mark.fmu
@pytest.mark.interop
@pytest.mark.slow
def test_fmu_container_with_fmpy_defaults_runs_full_length(fmu_dir: Path, tmp_path: Path) -> None:
    """fmpy's default output interval (5 ms for 5 s): the container steps 2.5 ms inside."""
    from orchestrator.engine.interop import build_container, run_container_fmpy

    spec = _spec(fmu_dir)
    fmu = build_container(spec, tmp_path / "container.fmu")
    stop = 5.0
    fine = run_container_fmpy(spec, stop, output_interval=spec.step_size, container=fmu)
    coarse = run_container_fmpy(spec, stop, container=fmu)
    assert coarse.time[-1] == pytest.approx(stop)
    every = int(round((coarse.time[1] - coarse.time[0]) / spec.step_size))
    assert every > 1
    np.testing.assert_allclose(coarse.values, fine.values[::every], rtol=0, atol=1e-12)


@pytest.mark.fmu
def test_c_host_plant_equals_fmpy(fmu_dir: Path, tmp_path: Path) -> None:
    """The plant alone, constant torque, 400 steps: the C host and fmpy.simulate_fmu agree exactly."""
    import fmpy

    host = fmu_helpers.compile_c_host(tmp_path)
    fmu = fmu_dir / "plant_cicese2.fmu"
    md = fmpy.read_model_description(str(fmu), validate=False)
    vr = {v.name: v.valueReference for v in md.modelVariables}
    args = fmu_helpers.c_host_args(host, fmu, tmp_path / "plant", steps=400)
    tau = {"tau[1]": 30.0, "tau[2]": 5.0}  # N m, inside 150 / 15
    at = args.index("--")
    args[at:at] = [f"{vr[k]}={v!r}" for k, v in tau.items()]
    p = subprocess.run(
        args, capture_output=True, text=True, env=fmu_helpers.c_host_env(), timeout=120, check=False
    )
    assert p.returncode == 0, p.stdout + p.stderr
    out = {
        int(line.split()[1]): float(line.split()[2])
        for line in p.stdout.splitlines()
        if line.startswith("out ")
    }
    rows = fmpy.simulate_fmu(str(fmu), stop_time=1.0, output_interval=0.0025, start_values=tau)
    # Not bit-identical: fmpy steps by (k+1)·h − k·h, which differs from the host's
    # constant h = 0.0025 in the last bits at some steps.
    for name in ("q[1]", "q[2]", "dq[1]", "dq[2]"):
        assert abs(out[vr[name]] - rows[name][-1]) <= 1e-12, name
    assert abs(out[vr["q[1]"]]) > 0.1  # it really moved
