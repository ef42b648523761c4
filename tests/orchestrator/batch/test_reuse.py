"""A System reused run after run, as a sweep worker does, gives every run's numbers
bit for bit as a freshly loaded System, whatever the sequence of start values
(reset, or restored from a kept fmi2FMUstate when a component's values repeat;
a pythonfmu component is reset by restoring its state of right after
instantiation, with fmi2Reset only after it failed)."""

from __future__ import annotations

import random
from pathlib import Path

import numpy as np
import pytest

from orchestrator.studies.experiments import load_experiment
from vargain.errors import SimulationError

#: (payload, k_pu) points; k_pu = 100 fails (k_pl = 150 must be < k_pu).
POINTS = [(p, k) for p in (0.0, 1.5) for k in (1100.0, 900.0, 100.0)]


@pytest.mark.fmu
@pytest.mark.parametrize("kind", ["pythonfmu", "standalone"])
def test_reused_system_equals_a_fresh_one_for_every_run(fmu_dir: Path, kind: str) -> None:
    """40 runs in a seeded random order of the points: values repeat, alternate and
    fail; every completed run equals the fresh run of its point (the standalone
    plant reconfigures the core it kept over fmi2Reset for each new payload)."""
    from orchestrator.engine.master import System
    from orchestrator.fmu_build.standalone import SUBDIR
    from orchestrator.studies.runs import system_spec

    if kind == "standalone" and not (fmu_dir / SUBDIR / "plant_cicese2.fmu").is_file():
        pytest.skip("no standalone FMUs (they need gcc on Linux)")
    exp = load_experiment("sofpd-vs-pd")
    spec = system_spec(exp, "sofpd", fmu_dir, fmu_kind=kind)

    def overrides(point: tuple[float, float]) -> dict[str, dict[str, float]]:
        return {"plant": {"payload": point[0]}, "controller": {"k_pu": point[1]}}

    fresh = {}
    for point in POINTS:
        if point[1] > 150.0:
            with System(spec) as system:
                fresh[point] = system.run(0.25, parameters=overrides(point)).values
    rng = random.Random(1)
    sequence = [rng.choice(POINTS) for _ in range(40)]
    restored = 0
    calls: list[tuple[str, str, bool]] = []  # (component, reset call, failed before)

    def recorded(f: object, name: str) -> object:
        real = f.fmi  # type: ignore[attr-defined]

        def fmi(function: str, *args: object) -> None:
            if function == "fmi2Reset" or (function == "fmi2SetFMUstate" and args[0] is f.pristine):  # type: ignore[attr-defined]
                calls.append((name, function, f.failed))  # type: ignore[attr-defined]
            real(function, *args)

        return fmi

    with System(spec) as reused:
        for j, point in enumerate(sequence):
            if j == 0:
                reused.run(0.25, parameters=overrides(sequence[1]))  # instantiate
                for n, f in reused.fmus.items():
                    f.fmi = recorded(f, n)  # type: ignore[method-assign]
            if point[1] < 150.0:
                with pytest.raises(SimulationError, match="k_pl must be < k_pu"):
                    reused.run(0.25, parameters=overrides(point))
                continue
            kept = {n: f.snapshot for n, f in reused.fmus.items()}
            got = reused.run(0.25, parameters=overrides(point))
            restored += sum(
                1 for n, f in reused.fmus.items() if kept[n] is not None and f.snapshot is kept[n]
            )
            assert got.completed
            assert np.array_equal(got.values, fresh[point]), (j, point, sequence[max(0, j - 4) : j])
    assert restored > 0  # some components were restored, not reset
    if kind == "standalone":  # compiled FMUs: fmi2Reset (faster than a state restore)
        assert {n for n, fn, _ in calls if fn == "fmi2Reset"} >= {"plant", "controller"}
        assert all(fn == "fmi2Reset" for _, fn, _ in calls)
        return
    # back to the instantiated state: the kept state, fmi2Reset only after a failure
    assert all(fn == "fmi2SetFMUstate" for _, fn, failed in calls if not failed)
    assert {n for n, _, failed in calls if not failed} >= {"plant", "controller"}
    assert all(fn == "fmi2Reset" for _, fn, failed in calls if failed)
    assert any(failed for _, _, failed in calls)
