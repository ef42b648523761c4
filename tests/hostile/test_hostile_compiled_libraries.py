"""Issue 23: a truncated or bit-flipped compiled core never crashes the host.

The FMU loads a compiled library only if it matches the digest recorded at build time;
otherwise it runs its Python path (the same results as ``VARGAIN_NATIVE=0``) and logs a
warning.  A corrupted library in the native cache (outside the FMU) is not loaded either.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import hostile_calls as hc
import numpy as np
import pytest

pytestmark = [pytest.mark.hostile, pytest.mark.fmu]

STEPS = 40
TARGETS = ["sofpd2", "plant_cicese2"]


def _libraries(fmu: hc.Fmu) -> list[Path]:
    return sorted((fmu.root / "resources").rglob("*.so"))


def _corrupt(lib: Path, how: str) -> None:
    data = bytearray(lib.read_bytes())
    if how == "truncated":
        data = data[: len(data) // 2]
    elif how == "truncated_to_header":
        data = data[:512]
    else:  # bit-flipped: every 7th byte of the middle half
        for k in range(len(data) // 4, 3 * len(data) // 4, 7):
            data[k] ^= 0xFF
    lib.write_bytes(bytes(data))


def _cycle(fmu: hc.Fmu) -> hc.Script:
    s = hc.Script().load(0, fmu).inst(0, 0, "core").init(0)
    inputs = hc.typical_inputs(fmu)
    if "tau[1]" in inputs:
        inputs = {"tau[1]": 20.0, "tau[2]": 8.0}
    s.set(0, inputs).run(0, STEPS, 0.0025, fmu.names("output", "Real"))
    return s.term_free(0)


def _python_path_rows(fmu: hc.Fmu, host: Path) -> np.ndarray:
    run = hc.run_script(_cycle(fmu), host=host, env={"VARGAIN_NATIVE": "0"})
    hc.assert_sound(run)
    return np.array(run.one("run", 0).rows)


@pytest.mark.parametrize("how", ["truncated", "truncated_to_header", "bit_flipped"])
@pytest.mark.parametrize("target", TARGETS)
def test_a_corrupted_core_in_the_fmu_runs_the_python_path_with_a_warning(
    pythonfmu_fmus, script_host, tmp_path: Path, target: str, how: str
) -> None:
    shipped = pythonfmu_fmus.get(target)
    copy = pythonfmu_fmus.copy(target, tmp_path / target)
    libs = _libraries(copy)
    assert libs, f"{target} ships no compiled core in resources/"
    for lib in libs:
        _corrupt(lib, how)
    run = hc.run_script(_cycle(copy), host=script_host)
    hc.assert_sound(run)
    np.testing.assert_allclose(
        np.array(run.one("run", 0).rows),
        _python_path_rows(shipped, script_host),
        rtol=1e-12,
        atol=1e-12,
    )
    warnings = [m for c in run.calls for s, m in c.logs if s == hc.WARNING]
    assert warnings, "the corrupted library was ignored without a warning"


@pytest.mark.parametrize("target", TARGETS)
def test_a_corrupted_core_in_the_cache_is_never_loaded(
    pythonfmu_fmus, script_host, tmp_path: Path, target: str
) -> None:
    shipped = pythonfmu_fmus.get(target)
    copy = pythonfmu_fmus.copy(target, tmp_path / target)
    cache = tmp_path / "cache"
    cache.mkdir()
    for lib in _libraries(copy):
        shutil.move(lib, cache / lib.name)  # the FMU ships none; the cache has a bad one
        _corrupt(cache / lib.name, "bit_flipped")
    run = hc.run_script(_cycle(copy), host=script_host, env={"VARGAIN_NATIVE_CACHE": str(cache)})
    hc.assert_sound(run)
    np.testing.assert_allclose(
        np.array(run.one("run", 0).rows),
        _python_path_rows(shipped, script_host),
        rtol=1e-12,
        atol=1e-12,
    )
