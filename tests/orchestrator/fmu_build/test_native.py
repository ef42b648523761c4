"""vargain's front library for pythonfmu's Linux binary (``orchestrator.fmu_build.native``).

The stock pythonfmu 0.7 library corrupts the heap at process exit (a use-after-
free in its teardown, docs/fmus.md "Native teardown").  These tests run the
built FMUs in hosts that are not vargain's master: a C host compiled here from
the FMI 2.0 headers that fmpy ships, and fresh Python processes, and count the
processes that do not exit cleanly.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import fmu_helpers
import pytest

from orchestrator.fmu_build import fmus as build
from orchestrator.fmu_build import native

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="Linux binaries")


@pytest.fixture(scope="module")
def c_host(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return fmu_helpers.compile_c_host(tmp_path_factory.mktemp("host"))


_host_env = fmu_helpers.c_host_env
_host_args = fmu_helpers.c_host_args


def test_front_library_forwards_every_fmi2_function_of_the_stock_library(tmp_path: Path) -> None:
    if shutil.which("nm") is None:
        pytest.skip("needs nm")
    try:
        shim = native.compile_teardown_shim(tmp_path / "front.so")
    except native.ShimUnavailableError as exc:
        pytest.skip(str(exc))
    import pythonfmu

    stock = (
        Path(pythonfmu.__file__).parent
        / "resources"
        / "binaries"
        / "linux64"
        / "libpythonfmu-export.so"
    )

    def fmi2(lib: Path) -> set[str]:
        out = subprocess.run(
            ["nm", "-D", "--defined-only", str(lib)], capture_output=True, text=True, check=True
        ).stdout
        return {line.split()[-1] for line in out.splitlines() if " fmi2" in line}

    assert fmi2(stock) and fmi2(shim) == fmi2(stock)
    flags = subprocess.run(
        ["readelf", "-d", str(shim)], capture_output=True, text=True, check=True
    ).stdout
    # the exit handler lives in the stock library, so the front library itself can be
    # unloaded (a host that loads it from a new folder per run does not keep copies)
    assert "NODELETE" not in flags


@pytest.mark.fmu
def test_every_fmu_carries_the_front_library_and_the_stock_library(fmu_dir: Path) -> None:
    for spec in build.fmu_specs():
        with zipfile.ZipFile(fmu_dir / f"{spec.name}.fmu") as zf:
            names = set(zf.namelist())
            record = zf.read("resources/vargain_build.json").decode()
        ident = build.model_identifier(spec)
        assert f"binaries/linux64/{ident}.so" in names, spec.name
        assert "binaries/linux64/libpythonfmu-export.so" in names, spec.name
        assert f"binaries/win64/{ident}.dll" in names, spec.name  # stock, see docs/fmus.md
        assert '"linux64_binary": "vargain-front"' in record


@pytest.mark.fmu
@pytest.mark.slow
def test_c_host_runs_every_fmu_and_exits_cleanly(
    fmu_dir: Path, c_host: Path, tmp_path: Path
) -> None:
    """instantiate -> init -> 400 steps -> terminate -> free -> dlclose -> exit, exit 0 always."""
    env = _host_env()
    runs = {"pd2": 6, "sofpd2": 3, "plant_cicese2": 3}  # the rest twice each
    failures = []
    total = 0
    for spec in build.fmu_specs():
        args = _host_args(c_host, fmu_dir / f"{spec.name}.fmu", tmp_path / spec.name)
        for _ in range(runs.get(spec.name, 2)):
            total += 1
            p = subprocess.run(
                args, capture_output=True, text=True, env=env, timeout=120, check=False
            )
            if p.returncode != 0 or "out " not in p.stdout:
                failures.append((spec.name, p.returncode, p.stdout[-300:], p.stderr[-500:]))
    assert total >= 30
    assert failures == [], failures


def _invalid_accesses(valgrind_log: str) -> list[str]:
    """valgrind's invalid read/write/free reports, without ld.so's known strncmp noise."""
    blocks, current = [], None
    for line in valgrind_log.splitlines():
        body = line.split("== ", 1)[-1] if line.startswith("==") else line
        if body.startswith(("Invalid read", "Invalid write", "Invalid free")):
            current = [body]
            blocks.append(current)
        elif current is not None and body.strip():
            current.append(body)
        else:
            current = None
    return ["\n".join(b) for b in blocks if not any("dl-load.c" in x for x in b)]


@pytest.mark.fmu
@pytest.mark.slow
def test_valgrind_sees_the_stock_use_after_free_and_none_with_ours(
    fmu_dir: Path, c_host: Path, tmp_path: Path
) -> None:
    """The same C host and FMU under valgrind, with the front library and with the stock one.

    Deterministic where an abort is not (glibc notices the damage only for some heap
    layouts): the stock library reads freed memory in ``finalizePythonInterpreter``
    during exit; the front library makes no invalid access at all.
    """
    if shutil.which("valgrind") is None:
        pytest.skip("needs valgrind")
    env = _host_env()
    env["PYTHONMALLOC"] = "malloc"  # let valgrind see Python's allocations too
    args = _host_args(c_host, fmu_dir / "pd2.fmu", tmp_path / "pd2", steps=4)
    so = Path(args[1])

    def under_valgrind() -> tuple[int, str, list[str]]:
        p = subprocess.run(
            ["valgrind", "--error-exitcode=0", *args],
            capture_output=True,
            text=True,
            env=env,
            timeout=300,
            check=False,
        )
        return p.returncode, p.stdout, _invalid_accesses(p.stderr)

    code, out, ours = under_valgrind()
    assert code == 0 and "out 8 " in out
    assert ours == [], ours
    shutil.copyfile(so.with_name("libpythonfmu-export.so"), so)  # back to the stock binary
    _, out, stock = under_valgrind()
    assert "out 8 " in out  # it computes the same torques ...
    assert any("finalizePythonInterpreter" in b and "free'd" in b for b in stock), stock


@pytest.mark.fmu
def test_c_host_without_libpython_is_told_why(fmu_dir: Path, c_host: Path, tmp_path: Path) -> None:
    """fmi2Instantiate fails through the host's logger, naming the fix (no dlopen error)."""
    args = _host_args(c_host, fmu_dir / "pd2.fmu", tmp_path / "pd2")
    p = subprocess.run(
        args, capture_output=True, text=True, env=_host_env(preload=False), timeout=120, check=False
    )
    assert p.returncode == 3, p.stdout + p.stderr  # loaded, but instantiate returned NULL
    assert "instantiate failed" in p.stdout
    assert "undefined symbol" in p.stderr and "LD_PRELOAD" in p.stderr
    assert "logStatusError" in p.stderr  # a declared FMI log category, status fmi2Error


@pytest.mark.fmu
def test_c_host_gets_fmi2error_and_the_reason_without_debug_logging(
    fmu_dir: Path, c_host: Path, tmp_path: Path
) -> None:
    """A bad parameter: fmi2ExitInitializationMode returns fmi2Error (not pythonfmu's Fatal)."""
    from fmpy import read_model_description

    md = read_model_description(str(fmu_dir / "sofpd2.fmu"), validate=False)
    vr = {v.name: v.valueReference for v in md.modelVariables}
    args = _host_args(c_host, fmu_dir / "sofpd2.fmu", tmp_path / "sofpd2")
    at = args.index("--")
    args[at:at] = [f"{vr['k_pl']}=1200"]
    env = _host_env()
    env["FMI2_HOST_LOGGING"] = "0"
    p = subprocess.run(args, capture_output=True, text=True, env=env, timeout=120, check=False)
    assert p.returncode == 4, p.stdout + p.stderr
    assert "fmi2ExitInitializationMode_(c) returned 3" in p.stdout  # fmi2Error
    assert "] 3 logStatusError: " in p.stderr
    assert "k_pl must be < k_pu; got k_pl=1200, k_pu=1100" in p.stderr
    assert "Fatal py exception" not in p.stderr  # pythonfmu's trace: debug logging only
    env["FMI2_HOST_LOGGING"] = "1"
    p = subprocess.run(args, capture_output=True, text=True, env=env, timeout=120, check=False)
    assert "Fatal py exception" in p.stderr and "] 4 " not in p.stderr  # an error, not fatal


_PY_HOST = r"""
import sys
from pathlib import Path
from orchestrator.studies.experiments import load_experiment
from orchestrator.studies.runs import system_spec
from orchestrator.engine.master import simulate
spec = system_spec(load_experiment("sofpd-vs-pd"), "sofpd", Path(sys.argv[1]))
r = simulate(spec, stop_time=0.05)
print("rows", len(r.time), flush=True)
"""


@pytest.mark.fmu
@pytest.mark.slow
def test_python_host_processes_exit_cleanly(fmu_dir: Path) -> None:
    """Fresh Python processes load three FMUs, simulate, exit: every exit status is 0."""
    codes = []
    for _ in range(16):
        p = subprocess.run(
            [sys.executable, "-c", _PY_HOST, str(fmu_dir)],
            capture_output=True,
            text=True,
            timeout=120,
            check=False,
        )
        assert "rows 21" in p.stdout, p.stdout + p.stderr
        codes.append(p.returncode)
    assert codes == [0] * len(codes)


def test_build_without_a_compiler_falls_back_to_the_stock_binary(
    tmp_path: Path, monkeypatch
) -> None:
    monkeypatch.setenv("CC", "no-such-compiler")
    monkeypatch.setattr(native.shutil, "which", lambda name: None)
    monkeypatch.setenv("VARGAIN_NATIVE_CACHE", str(tmp_path / "empty-cache"))  # nothing prebuilt
    with pytest.warns(RuntimeWarning) as caught:
        (path,) = build.build_all(tmp_path, ["reference_setpoint2"], force=True)
    messages = [str(w.message) for w in caught]
    assert any("stock Linux binary: no C compiler found" in m for m in messages)
    # the compiled cores are left out too: the FMU runs their Python path
    assert any(
        "shipping reference_fmu/native/table3_core.c without its compiled library" in m
        for m in messages
    )
    with zipfile.ZipFile(path) as zf:
        names = set(zf.namelist())
        record = zf.read("resources/vargain_build.json").decode()
    assert "binaries/linux64/libpythonfmu-export.so" not in names
    assert '"linux64_binary": "pythonfmu-stock"' in record
    assert not any("/reference_fmu/native/table3_core." in n and n.endswith(".so") for n in names)
    assert json.loads(record)["native_cores"] == {
        "reference_fmu/native/circle_core.c": None,
        "reference_fmu/native/table3_core.c": None,
    }
    assert build.fmu_is_current(path, build.spec_by_name("reference_setpoint2"))


# ---------------------------------------------------------------- compiled cores


def test_a_c_core_with_a_declaration_compiles_and_loads(tmp_path: Path, monkeypatch) -> None:
    """The generic path the cores share: declaration, cache by digest, run-time loader."""
    from vargain import native as runtime

    monkeypatch.setenv(runtime.ENV_CACHE, str(tmp_path / "cache"))
    src = tmp_path / "pkg" / "native" / "twice.c"
    src.parent.mkdir(parents=True)
    # every core is compiled with -fvisibility=hidden: exported functions say so
    src.write_text(
        '__attribute__((visibility("default"))) int vg_twice(int x) { return FACTOR * x; }\n'
    )
    runtime.declaration_path(src).write_text('std = "c11"\ndefines = ["FACTOR=2"]\n')
    assert native.core_sources(tmp_path / "pkg") == [src]
    try:
        lib_path = native.cached_core(src)
    except native.CoreUnavailableError as exc:
        pytest.skip(str(exc))
    assert lib_path == tmp_path / "cache" / runtime.library_name(src)
    lib = runtime.load_library(src)
    assert lib is not None and lib.vg_twice(21) == 42
    monkeypatch.setenv(runtime.ENV_SWITCH, "0")
    assert runtime.load_library(src) is None


def test_a_failing_core_is_compiled_once_until_retried(tmp_path: Path) -> None:
    cache = tmp_path / "cache"
    src = tmp_path / "native" / "broken.c"
    src.parent.mkdir()
    src.write_text("int f(void) { return }\n")
    if shutil.which("cc") is None and shutil.which("gcc") is None:
        pytest.skip("needs a C compiler")
    with pytest.raises(native.CoreCompileError, match="compiling broken.c failed"):
        native.cached_core(src, cache)
    with pytest.raises(native.CoreCompileError, match="earlier attempt"):
        native.cached_core(src, cache)
    with pytest.raises(native.CoreCompileError, match="compiling broken.c failed"):
        native.cached_core(src, cache, retry=True)
    src.write_text("int f(void) { return 1; }\n")  # new sources, new digest: compiled
    assert native.cached_core(src, cache).is_file()


_COMPILE_COUNTING = """
import os, sys, time
from pathlib import Path
from orchestrator.fmu_build import native

real = native.compile_core

def counted(source, target):
    with open(sys.argv[3], "a") as log:
        log.write(f"{os.getpid()}\\n")
    time.sleep(1.0)  # a slow compiler: the other build arrives while this one compiles
    return real(source, target)

native.compile_core = counted
print(native.cached_core(Path(sys.argv[1]), Path(sys.argv[2])))
"""


def test_concurrent_builds_compile_a_core_once(tmp_path: Path) -> None:
    """Two processes that need the same uncompiled core: one compiles, the other
    waits for it and takes the same library (the plant core costs a minute and
    1.1 GB of compiler memory per compilation)."""
    if shutil.which("cc") is None and shutil.which("gcc") is None:
        pytest.skip("needs a C compiler")
    src = tmp_path / "native" / "once.c"
    src.parent.mkdir()
    src.write_text('__attribute__((visibility("default"))) int vg_once(void) { return 1; }\n')
    script, log, cache = tmp_path / "build.py", tmp_path / "compiles.log", tmp_path / "cache"
    script.write_text(_COMPILE_COUNTING)
    procs = [
        subprocess.Popen(
            [sys.executable, str(script), str(src), str(cache), str(log)],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )  # fmt: skip
        for _ in range(2)
    ]
    outs = [p.communicate(timeout=120) for p in procs]
    assert [p.returncode for p in procs] == [0, 0], [err for _, err in outs]
    assert len({out.strip() for out, _ in outs}) == 1
    assert len(log.read_text().split()) == 1


@pytest.mark.filterwarnings("ignore:building the FMUs with pythonfmu's stock Linux binary")
def test_a_plant_built_without_a_cxx_compiler_ships_no_core(tmp_path: Path, monkeypatch) -> None:
    """No compiler: a warning, the FMU without the library (its Python path runs)."""
    from vargain import native as runtime

    monkeypatch.setenv(runtime.ENV_CACHE, str(tmp_path / "empty-cache"))
    monkeypatch.setattr(native.shutil, "which", lambda name: None)
    with pytest.warns(RuntimeWarning, match="without its compiled library"):
        (path,) = build.build_all(tmp_path / "fmus", ["plant_cicese2"], force=True)
    with zipfile.ZipFile(path) as zf:
        names = set(zf.namelist())
        record = json.loads(zf.read("resources/vargain_build.json"))
    assert record["native_cores"] == {"plant_fmu/native/plant_core.cpp": None}
    assert f"resources/{record['package']}/plant_fmu/native/plant_core.cpp" in names
    assert not any(n.endswith(".so") for n in names if n.startswith("resources/"))
    assert build.fmu_is_current(path, build.spec_by_name("plant_cicese2"))


_SIMULATE = r"""
import json, sys
from fmpy import simulate_fmu
res = simulate_fmu(sys.argv[1], stop_time=0.5, output_interval=0.0025)
print(json.dumps([list(map(float, row)) for row in res]))
"""


def _damaged_copy(fmu: Path, where: Path, core: str, how: str) -> tuple[Path, str]:
    """A copy of ``fmu`` whose shipped library of ``core`` is truncated or has a bit flipped."""
    record = json.loads(zipfile.ZipFile(fmu).read("resources/vargain_build.json"))
    (member,) = (
        f"resources/{lib}"
        for lib in record["native_sha256"]
        if f"/{core}." in f"/{lib.rsplit('/', 1)[-1]}"
    )
    out = where / fmu.name
    with zipfile.ZipFile(fmu) as src, zipfile.ZipFile(out, "w", zipfile.ZIP_DEFLATED) as dst:
        for info in src.infolist():
            data = src.read(info)
            if info.filename == member:
                data = bytearray(data)
                if how == "truncate":
                    data = data[: len(data) // 2]
                else:
                    data[len(data) // 2] ^= 0x10
                data = bytes(data)
            dst.writestr(info, data)
    return out, member.rsplit("/", 1)[-1]


@pytest.mark.fmu
@pytest.mark.parametrize("how", ["truncate", "flip"])
@pytest.mark.parametrize(
    ("name", "core"), [("reference_table3", "table3_core"), ("sofpd2", "sofpd_core")]
)
def test_a_damaged_core_in_a_built_fmu_is_refused_and_the_python_path_runs(
    fmu_dir: Path, tmp_path: Path, name: str, core: str, how: str
) -> None:
    """fmpy.simulate_fmu in a subprocess: exit 0, the outputs of the VARGAIN_NATIVE=0 run
    of the intact FMU, one warning naming the library (before: SIGBUS/SIGSEGV/SIGILL)."""
    damaged, library = _damaged_copy(fmu_dir / f"{name}.fmu", tmp_path, core, how)

    def simulate(path: Path, **env: str) -> tuple[list, str]:
        p = subprocess.run(
            [sys.executable, "-c", _SIMULATE, str(path)],
            capture_output=True,
            text=True,
            env={**os.environ, **env},
            timeout=300,
            check=False,
        )
        assert p.returncode == 0, p.stderr[-3000:]
        return json.loads(p.stdout.splitlines()[-1]), p.stderr

    rows, stderr = simulate(damaged)
    python, _ = simulate(fmu_dir / f"{name}.fmu", VARGAIN_NATIVE="0")
    assert len(rows) == 201 and rows == python
    assert stderr.count("not loading the compiled core") == 1, stderr[-3000:]
    assert library in stderr and "SHA-256" in stderr


@pytest.mark.fmu
def test_every_shipped_core_has_its_digest_recorded(fmu_dir: Path) -> None:
    from vargain import native as runtime

    for spec in build.fmu_specs():
        path = fmu_dir / f"{spec.name}.fmu"
        with zipfile.ZipFile(path) as zf:
            record = json.loads(zf.read("resources/vargain_build.json"))
            shipped = {
                f"{record['package']}/{Path(rel).parent.as_posix()}/{lib}"
                for rel, lib in record["native_cores"].items()
                if lib is not None
            }
            assert set(record["native_sha256"]) == shipped, spec.name
            for lib, digest in record["native_sha256"].items():
                data = zf.read(f"resources/{lib}")
                assert hashlib.sha256(data).hexdigest() == digest
                assert runtime.DIGEST_SUFFIX not in lib
        assert build.fmu_problem(path, spec) is None
