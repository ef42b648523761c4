"""Reliability: random valid experiment files round-trip, and many
instantiate/free cycles in one process leak nothing measurable."""

from __future__ import annotations

import gc
import json
import subprocess
import sys

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from orchestrator.studies.experiments import (
    experiment_from_dict,
    experiment_to_dict,
    load_experiment,
    save_experiment,
)

_names = st.from_regex(r"[a-z][a-z0-9_]{0,10}", fullmatch=True)
_values = st.one_of(
    st.floats(allow_nan=False, allow_infinity=False, width=64),
    st.booleans(),
    st.integers(-1000, 1000),
    st.text("abcxyz", min_size=1, max_size=5),
)


@st.composite
def experiments(draw):
    base = experiment_to_dict(load_experiment(draw(st.sampled_from(["sofpd-vs-pd", "regulation"]))))
    stop = draw(st.floats(0.01, 100.0))
    base["stop_time"] = stop
    base["step_size"] = draw(st.floats(1e-4, 1e-2)) if stop > 1e-2 else stop
    base["mode"] = draw(st.sampled_from(["sampled", "jacobi"]))
    base["plant"]["parameters"] = draw(st.dictionaries(_names, _values, max_size=4))
    a = draw(st.floats(0.0, stop / 2))
    base["metrics"]["windows"] = {"w": [a, draw(st.floats(a + stop / 4, stop))]}
    for claim in base["claims"]:
        if "window" in claim:
            claim["window"] = "w"
    return base


@given(experiments())
@settings(
    max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
def test_random_valid_experiment_files_round_trip(tmp_path_factory, data):
    exp = experiment_from_dict(data, source="random.toml")
    path = tmp_path_factory.mktemp("rt") / "exp.toml"
    save_experiment(exp, path)
    again = load_experiment(path)
    assert experiment_to_dict(again) == experiment_to_dict(exp)


_CYCLES = """
import gc, json, sys
import psutil
from orchestrator.engine.master import Component, LoadedFmu

proc = psutil.Process()
fmu = LoadedFmu(Component("x", sys.argv[1]))


def cycle():
    fmu.instantiate()
    fmu.slave.setupExperiment(startTime=0.0)
    fmu.slave.enterInitializationMode()
    fmu.slave.exitInitializationMode()
    fmu.slave.doStep(0.0, 0.0025)
    fmu.free()


for _ in range(300):
    cycle()
gc.collect()
before = proc.memory_info().rss
for _ in range(500):
    cycle()
gc.collect()
growth = proc.memory_info().rss - before
fmu.close()
print(json.dumps({"growth": growth}))
"""


@pytest.mark.fmu
@pytest.mark.slow
@pytest.mark.parametrize("name", ["plant_cicese2", "sofpd2", "reference_table3"])
def test_500_instantiate_free_cycles_leak_nothing_measurable(fmu_dir, name):
    # In a fresh interpreter: the RSS of a process that ran other tests before
    # depends on what their imports left in the bounded caches (measured in a
    # pytest worker: 10.3 MB over the same 500 cycles; in a fresh process 1-2 MB).
    # Warm-up: imports, allocator pools, and the bounded caches that keep copies of a
    # re-imported FMU's classes until they are evicted (each cycle frees the last
    # instance, so the next one imports the extraction again; typing's 128-entry
    # caches hold ``List[ModelOptions]`` of the vendored pythonfmu, say).  Measured:
    # 0.1-1.2 MB per cycle over the first 50-100 cycles, 1-3 kB per cycle after 200.
    out = subprocess.run(
        [sys.executable, "-c", _CYCLES, str(fmu_dir / f"{name}.fmu")],
        capture_output=True,
        text=True,
        timeout=600,
        check=False,
    )
    assert out.returncode == 0, out.stderr[-3000:]
    growth = json.loads(out.stdout.strip().splitlines()[-1])["growth"]
    assert growth < 4 * 2**20, f"RSS grew by {growth / 2**20:.1f} MB over 500 cycles"


@pytest.mark.fmu
def test_the_entry_script_imported_again_reuses_its_stub_class(fmu_dir):
    # Each cycle frees the last instance, so pythonfmu imports the entry script again
    # at the next fmi2Instantiate; the stub its findClass inspects (and leaks a list
    # of the MRO of) must be the same class every time, not a new pair per import.
    from orchestrator.engine.master import Component, LoadedFmu

    fmu = LoadedFmu(Component("x", fmu_dir / "reference_table3.fmu"))
    for _ in range(20):
        fmu.instantiate()
        fmu.slave.setupExperiment(startTime=0.0)
        fmu.slave.enterInitializationMode()
        fmu.slave.exitInitializationMode()
        fmu.free()
    fmu.close()
    gc.collect()
    stubs = [
        o
        for o in gc.get_objects()
        if isinstance(o, type)
        and o.__qualname__ == "ReferenceTable3Fmu"
        and o.__doc__ == "read by name: see fmu_class"
    ]
    assert len(stubs) == 1, stubs
