"""The run-time loader of the compiled cores loads a library only with its recorded
digest (``vargain.native``), and an FMU only from its own ``resources/``.

A damaged library (truncated, one byte flipped) would crash the host when loaded or
called; it is refused with one warning and the Python path runs.  Each case uses
its own folder: a library loaded once stays loaded in the process.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import warnings
from pathlib import Path

import pytest

from orchestrator.fmu_build import native
from vargain import native as runtime

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="Linux libraries")

_CORE = '__attribute__((visibility("default"))) int vg_twice(int x) { return 2 * x; }\n'


def _source(folder: Path) -> Path:
    src = folder / "pkg" / "native" / "twice.c"
    src.parent.mkdir(parents=True)
    src.write_text(_CORE)
    return src


def _damage(path: Path, how: str) -> None:
    data = bytearray(path.read_bytes())
    if how == "truncate":
        data = data[: len(data) // 2]
    else:  # one bit in the middle of the file
        data[len(data) // 2] ^= 0x10
    path.write_bytes(bytes(data))


def _load_warnings(src: Path) -> tuple[object, list[str]]:
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        lib = runtime.load_library(src)
    return lib, [str(w.message) for w in caught if issubclass(w.category, RuntimeWarning)]


@pytest.fixture
def cache(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    folder = tmp_path / "cache"
    monkeypatch.setenv(runtime.ENV_CACHE, str(folder))
    monkeypatch.delenv(runtime.ENV_OUTSIDE_FMU, raising=False)
    monkeypatch.delenv(runtime.ENV_SWITCH, raising=False)
    return folder


def _compiled(src: Path) -> Path:
    try:
        return native.cached_core(src)
    except native.CoreUnavailableError as exc:
        pytest.skip(str(exc))


def test_a_cached_library_is_loaded_with_the_digest_compile_recorded(
    tmp_path: Path, cache: Path
) -> None:
    src = _source(tmp_path)
    lib_path = _compiled(src)
    sidecar = native.digest_path(lib_path)
    assert sidecar.read_text().strip() == runtime.file_sha256(lib_path)
    lib, caught = _load_warnings(src)
    assert lib is not None and lib.vg_twice(21) == 42 and caught == []


@pytest.mark.parametrize("how", ["truncate", "flip"])
def test_a_damaged_cached_library_is_refused_once_with_a_warning(
    tmp_path: Path, cache: Path, how: str
) -> None:
    src = _source(tmp_path)
    lib_path = _compiled(src)
    _damage(lib_path, how)
    runtime.take_refusals()  # earlier tests' refusals
    lib, caught = _load_warnings(src)
    assert lib is None
    assert len(caught) == 1 and str(lib_path) in caught[0] and "SHA-256" in caught[0], caught
    assert runtime.take_refusals() == caught and runtime.take_refusals() == []
    lib, caught = _load_warnings(src)  # asked again: still refused, no second warning
    assert lib is None and caught == []


def test_a_library_without_a_recorded_digest_is_not_loaded(tmp_path: Path, cache: Path) -> None:
    src = _source(tmp_path)
    lib_path = _compiled(src)
    native.digest_path(lib_path).unlink()
    lib, caught = _load_warnings(src)
    assert lib is None and len(caught) == 1 and "no digest was recorded" in caught[0]
    assert native.cached_core(src) == lib_path  # the build tooling records it again
    assert native.digest_path(lib_path).is_file()


def _fake_fmu(tmp_path: Path, *, digest: str | None = "right") -> tuple[Path, Path]:
    """A source with its library in ``resources/`` of an extracted FMU, and a build record."""
    resources = tmp_path / "fmu" / "resources"
    src = _source(resources)
    lib = src.parent / runtime.library_name(src)
    try:
        native.compile_core(src, lib)
    except native.CoreUnavailableError as exc:
        pytest.skip(str(exc))
    rel = lib.relative_to(resources).as_posix()
    recorded = runtime.file_sha256(lib) if digest == "right" else digest
    record = {"native_cores": {"pkg/native/twice.c": lib.name}, "native_sha256": {}}
    if recorded is not None:
        record["native_sha256"][rel] = recorded
    (resources / runtime.BUILD_RECORD).write_text(json.dumps(record))
    return src, lib


def test_an_fmu_loads_its_own_library_with_the_recorded_digest(tmp_path: Path, cache: Path) -> None:
    src, lib_path = _fake_fmu(tmp_path)
    lib, caught = _load_warnings(src)
    assert lib is not None and lib.vg_twice(4) == 8 and caught == []


@pytest.mark.parametrize("digest", ["0" * 64, None])
def test_an_fmu_refuses_its_library_without_the_recorded_digest(
    tmp_path: Path, cache: Path, digest: str | None
) -> None:
    src, lib_path = _fake_fmu(tmp_path, digest=digest)
    lib, caught = _load_warnings(src)
    assert lib is None and len(caught) == 1 and str(lib_path) in caught[0], caught


def test_an_fmu_never_loads_from_outside_its_resources_unless_asked(
    tmp_path: Path, cache: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The same core compiled in the cache (with its digest) but not shipped in the FMU."""
    src, lib_path = _fake_fmu(tmp_path)
    cached = _compiled(src)  # the cache copy of the same source, digest recorded
    lib_path.unlink()
    lib, caught = _load_warnings(src)
    assert lib is None and caught == []  # an FMU without its library: the Python path
    monkeypatch.setenv(runtime.ENV_OUTSIDE_FMU, "1")
    lib, caught = _load_warnings(src)
    assert lib is not None and caught == []
    assert runtime.find_library(src) == cached


# ---------------------------------------------------------------- a real core, in a subprocess
_TABLE3 = r"""
import json
from reference_fmu.references import Table3Trajectory
traj = Table3Trajectory()
rows = [traj.evaluate_lists(k * 0.0025) for k in range(400)]
print(json.dumps({"native": traj.native, "rows": rows}))
"""


@pytest.mark.parametrize("how", ["truncate", "flip"])
def test_a_damaged_core_in_the_cache_runs_the_python_path_in_a_subprocess(
    tmp_path: Path, native_cores, how: str
) -> None:
    """The Table 3 core from the native cache, damaged in a copy of the cache: exit 0,
    the VARGAIN_NATIVE=0 results, one warning naming the file."""
    source = Path(__file__).resolve().parents[2] / "reference_fmu" / "native" / "table3_core.c"
    good = native.cached_core(source)
    copy = tmp_path / "cache"
    copy.mkdir()
    for path in (good, native.digest_path(good)):
        shutil.copy2(path, copy / path.name)
    _damage(copy / good.name, how)

    def run(**env: str) -> tuple[dict, str]:
        p = subprocess.run(
            [sys.executable, "-c", _TABLE3],
            capture_output=True,
            text=True,
            env={**os.environ, runtime.ENV_CACHE: str(copy), **env},
            timeout=300,
            check=False,
        )
        assert p.returncode == 0, p.stderr[-3000:]
        return json.loads(p.stdout.splitlines()[-1]), p.stderr

    damaged, stderr = run()
    python, _ = run(**{runtime.ENV_SWITCH: "0"})
    assert not damaged["native"] and damaged["rows"] == python["rows"]
    assert stderr.count("not loading the compiled core") == 1
    assert str(copy / good.name) in stderr


def test_two_extractions_of_one_library_map_one_shared_copy(
    tmp_path: Path, cache: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Every extraction of an FMU loads the same digest-named copy: mapped once per process."""
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    (src_a, lib_a), (src_b, lib_b) = _fake_fmu(tmp_path / "a"), _fake_fmu(tmp_path / "b")
    digest = runtime.file_sha256(lib_a)
    assert runtime.file_sha256(lib_b) == digest
    a, b = runtime.load_library(src_a), runtime.load_library(src_b)
    assert a is not None and b is not None and a.vg_twice(3) == b.vg_twice(3) == 6
    shared = tmp_path / "xdg" / "vargain" / "cores" / f"{digest}.so"
    maps = Path("/proc/self/maps").read_text()
    assert str(shared) in maps
    assert str(lib_a) not in maps and str(lib_b) not in maps
    assert a._name == b._name == str(shared)


def test_a_damaged_shared_copy_is_replaced_and_an_unwritable_cache_loads_the_own_file(
    tmp_path: Path, cache: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    src, lib_path = _fake_fmu(tmp_path / "a")
    digest = runtime.file_sha256(lib_path)
    shared = tmp_path / "xdg" / "vargain" / "cores" / f"{digest}.so"
    shared.parent.mkdir(parents=True)
    shared.write_bytes(lib_path.read_bytes()[:100])  # a torn copy of an earlier process
    assert runtime.shared_copy(lib_path, digest) == shared
    assert runtime.file_sha256(shared) == digest
    (tmp_path / "not-a-folder").write_text("")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "not-a-folder"))
    assert runtime.shared_copy(lib_path, digest) == lib_path


def test_a_changed_header_beside_the_source_is_a_new_library(tmp_path: Path) -> None:
    """The cache key covers the headers a core includes from its folder: a library
    compiled against an old header is never taken for the new one."""
    from vargain import native as runtime

    src = tmp_path / "native" / "core.c"
    src.parent.mkdir()
    src.write_text('#include "core.h"\nint vg_f(void) { return VALUE; }\n')
    header = src.parent / "core.h"
    header.write_text("#define VALUE 1\n")
    before = runtime.library_name(src)
    header.write_text("#define VALUE 2\n")
    assert runtime.library_name(src) != before
