"""The compiled communication loop against the Python loop (its oracle), on standalone FMUs.

``System.run`` steps systems whose FMUs all run without Python in
``orchestrator/engine/native/step_loop.c`` (:mod:`orchestrator.engine.compiled_loop`);
``System.compiled_loop = False`` runs the same call plan in the Python loop.  Both
must give the same recorded rows, times, progress reports, errors and last rows, to
the bit: they make the same FMI calls with the same arguments.
"""

from __future__ import annotations

import ctypes
import dataclasses
from pathlib import Path

import numpy as np
import pytest

from orchestrator.engine import compiled_loop
from orchestrator.engine.master import System
from orchestrator.studies.experiments import load_experiment
from orchestrator.studies.runs import system_spec

pytestmark = pytest.mark.fmu


def _standalone_spec(fmu_dir: Path, experiment: str, run: str, **spec_changes):
    spec = system_spec(load_experiment(experiment), run, fmu_dir, fmu_kind="standalone")
    return dataclasses.replace(spec, **spec_changes)


def _both(spec, stop: float, **kw):
    if compiled_loop.library() is None:
        pytest.skip("the compiled loop cannot be built here (no C compiler)")
    results = []
    with System(spec) as system:
        for compiled in (True, False):
            system.compiled_loop = compiled
            calls: list[float] = []
            r = system.run(stop, progress=calls.append, **kw)
            results.append((r, calls))
        assert not any(f.python_fmu for f in system.fmus.values())
        system.compiled_loop = True  # the first run did take the compiled loop
        assert system._compiled_plan(*system.call_plan(ctypes.c_double(0.0), 0.0025)) is not None
    return results


@pytest.mark.parametrize(
    ("experiment", "run", "mode", "record_every"),
    [
        ("sofpd-vs-pd", "sofpd", "sampled", 1),
        ("sofpd-vs-pd", "pd", "jacobi", 3),
        ("regulation", "sinhv", "sampled", 7),
        ("circle", "pd", "jacobi", 1),
    ],
)
def test_the_compiled_loop_records_what_the_python_loop_records(
    fmu_dir: Path, experiment: str, run: str, mode: str, record_every: int
) -> None:
    spec = _standalone_spec(fmu_dir, experiment, run, mode=mode)
    (fast, fast_calls), (slow, slow_calls) = _both(spec, 0.5, record_every=record_every)
    assert fast.completed and slow.completed
    assert np.array_equal(fast.time, slow.time)
    assert np.array_equal(fast.values, slow.values)
    assert fast_calls == slow_calls and len(fast_calls) == 101


def test_a_divergence_stops_both_loops_at_the_same_sample(fmu_dir: Path) -> None:
    spec = _standalone_spec(fmu_dir, "sofpd-vs-pd", "sofpd", divergence_limit=50.0)
    (fast, _), (slow, _) = _both(spec, 1.0, record_every=4)
    assert not fast.completed and fast.error == slow.error
    assert "diverged" in fast.error and "run stopped" in fast.error
    assert np.array_equal(fast.time, slow.time)
    assert np.array_equal(fast.values, slow.values)


def test_a_failing_fmu_call_stops_both_loops_with_the_same_error(fmu_dir: Path) -> None:
    """An unsaturated plant driven by a stiff PD blows up: the plant's fmi2DoStep fails
    (a non-finite state) at the same point in both loops."""
    spec = _standalone_spec(fmu_dir, "sofpd-vs-pd", "pd")
    plant = next(c for c in spec.components if c.name == "plant")
    controller = next(c for c in spec.components if c.name == "controller")
    stiff = {"Kp[1]": 1e9, "Kp[2]": 1e9}
    spec = dataclasses.replace(
        spec,
        components=tuple(
            dataclasses.replace(c, parameters={**c.parameters, "saturation": False})
            if c is plant
            else dataclasses.replace(c, parameters={**c.parameters, **stiff})
            if c is controller
            else c
            for c in spec.components
        ),
        divergence_limit=1e300,
    )
    (fast, _), (slow, _) = _both(spec, 2.0)
    assert not fast.completed and fast.error == slow.error, (fast.error, slow.error)
    assert fast.error.startswith("plant: fmi2DoStep failed"), fast.error
    assert np.array_equal(fast.time, slow.time)
    assert np.array_equal(fast.values, slow.values)


def test_without_progress_the_loop_runs_in_long_chunks_with_the_same_rows(
    fmu_dir: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    if compiled_loop.library() is None:
        pytest.skip("the compiled loop cannot be built here (no C compiler)")
    chunks: list[tuple[int, int]] = []
    real = compiled_loop.CompiledPlan.run_chunk

    def counted(self, start, h, k0, k1, *rest):
        chunks.append((k0, k1))
        return real(self, start, h, k0, k1, *rest)

    monkeypatch.setattr(compiled_loop.CompiledPlan, "run_chunk", counted)
    with System(_standalone_spec(fmu_dir, "sofpd-vs-pd", "sofpd")) as system:
        with_progress = system.run(1.0, progress=lambda t: None)  # 400 steps
        n_progress = len(chunks)
        chunks.clear()
        without = system.run(1.0)
    assert n_progress == 101  # the first point, then 1 % of the run each
    assert chunks == [(0, 1), (1, 4097)]  # the first point, then the whole run
    np.testing.assert_array_equal(without.values, with_progress.values)
    np.testing.assert_array_equal(without.time, with_progress.time)


def test_the_packed_plan_kept_for_the_next_run_starts_it_afresh(fmu_dir: Path) -> None:
    # A sweep's runs reuse the packed call plan: after a run that stopped (the
    # plant's fmi2DoStep failed, at its own row and point), the next run records
    # from row 0 and equals the same run of a fresh system.
    if compiled_loop.library() is None:
        pytest.skip("the compiled loop cannot be built here (no C compiler)")
    spec = _standalone_spec(fmu_dir, "sofpd-vs-pd", "pd")
    blow_up = {"controller": {"Kp[1]": 1e9, "Kp[2]": 1e9}, "plant": {"saturation": False}}
    with System(spec) as fresh:
        expected = fresh.run(0.5, parameters={"plant": {"payload": 0.5}})
    with System(spec) as system:
        first = system.run(0.3)
        plan = system._packed_plan
        stopped = system.run(1.0, parameters=blow_up)
        again = system.run(0.5, parameters={"plant": {"payload": 0.5}})
        assert system._packed_plan is plan  # the same instances: the same packed plan
    assert first.completed and not stopped.completed and again.completed
    np.testing.assert_array_equal(again.time, expected.time)
    np.testing.assert_array_equal(again.values, expected.values)
