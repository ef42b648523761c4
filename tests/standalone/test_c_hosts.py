"""The standalone FMUs in C hosts without Python: our host, fmusim, fmuCheck, valgrind,
and a binary compiled from the FMU's ``sources/`` alone.

Every host runs under ``env -i`` (no ``LD_PRELOAD``, no ``PYTHONPATH``, no
``PATH``).  fmusim (Reference-FMUs v0.0.39) and the FMU Compliance Checker are
the ones ``/work/shared/tools/build-fmi-hosts.sh`` builds (``FMI_HOSTS`` points
elsewhere); the tests skip where they are missing.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import zipfile
from pathlib import Path

import fmpy
import numpy as np
import pytest

from orchestrator.fmu_build import native
from orchestrator.fmu_build.standalone import standalone_names

pytestmark = pytest.mark.fmu

NAMES = standalone_names()
HOST_SOURCE = Path(__file__).resolve().parent / "standalone_host.c"
#: ld.so's own over-read of an $ORIGIN RPATH (the plants'), not FMU code
SUPPRESSIONS = Path(__file__).resolve().parent / "ld_so.supp"
FMI_HOSTS = Path(os.environ.get("FMI_HOSTS", "/work/fmi-hosts/bin"))


@pytest.fixture(scope="module")
def host(tmp_path_factory: pytest.TempPathFactory) -> Path:
    if shutil.which("gcc") is None:
        pytest.skip("needs gcc")
    exe = tmp_path_factory.mktemp("host") / "standalone_host"
    subprocess.run(
        ["gcc", "-O1", "-Wall", "-Werror", f"-I{native.fmi2_include_dir()}", "-o", str(exe),
         str(HOST_SOURCE), "-ldl", "-lm"],
        check=True,
    )  # fmt: skip
    return exe


def _unpack(fmu: Path, where: Path) -> tuple[Path, str, str]:
    """Extract ``fmu``; return its binary, GUID and the URI of its resources folder."""
    with zipfile.ZipFile(fmu) as zf:
        zf.extractall(where)
    md = fmpy.read_model_description(str(where))
    binary = where / "binaries" / "linux64" / f"{md.coSimulation.modelIdentifier}.so"
    return binary, md.guid, (where / "resources").as_uri()


def _host_args(fmu: Path, where: Path) -> list[str]:
    """The host's SO GUID RESOURCES OUT [IN=VALUE]: OUT the first Real output, IN the
    first Real input held at 20 (a plant's tau[1] = 20 N m: its q[1] leaves rest)."""
    binary, guid, uri = _unpack(fmu, where)
    md = fmpy.read_model_description(str(where))
    reals = [v for v in md.modelVariables if v.type == "Real"]
    out = next(v for v in reals if v.causality == "output")
    held = [f"{v.valueReference}=20" for v in reals if v.causality == "input"][:1]
    return [str(binary), guid, uri, str(out.valueReference), *held]


def _host_values(stdout: str) -> tuple[float, float]:
    """OUT after the first step and at the end ("value A after one step, B")."""
    words = next(line for line in stdout.splitlines() if line.startswith("value ")).split()
    return float(words[1]), float(words[-1])


def _run_clean(cmd: list[str], cwd: Path, timeout: float = 300) -> subprocess.CompletedProcess:
    return subprocess.run(
        ["env", "-i", "HOST_QUIET=1", *cmd],
        cwd=cwd, capture_output=True, text=True, timeout=timeout, check=False,
    )  # fmt: skip


@pytest.mark.parametrize("name", NAMES)
@pytest.mark.slow
def test_a_c_host_without_python_runs_every_fmu(
    name: str, host: Path, standalone_dir: Path, tmp_path: Path
) -> None:
    binary, guid, uri, *io = _host_args(standalone_dir / f"{name}.fmu", tmp_path / "fmu")
    proc = _run_clean([str(host), binary, guid, "800", "0.0025", "3", uri, *io], tmp_path)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "libpython mapped: no" in proc.stdout
    assert proc.stdout.rstrip().endswith("done")
    if name.startswith("plant_"):  # q[1] moves under 20 N m, so the same outputs after
        # fmi2Reset (the core kept and reconfigured, not a new one) say something
        after_one, at_end = _host_values(proc.stdout)
        assert 0.0 != after_one != at_end
    # nothing but libc and libm (and, for a plant, its core with libstdc++)
    deps = subprocess.run(["ldd", str(binary)], capture_output=True, text=True, check=True).stdout
    libs = {line.split()[0] for line in deps.splitlines() if "=>" in line}
    if name.startswith("plant_"):
        cores = {lib for lib in libs if lib.startswith("plant_core.")}
        assert len(cores) == 1, libs
        libs -= cores | {"libstdc++.so.6", "libgcc_s.so.1"}
    assert libs <= {"libc.so.6", "libm.so.6"}, libs


@pytest.mark.parametrize(
    "name",
    ["sofpd2", "pid3", "sinhv3", "reference_circle", "reference_table3"]
    + [n for n in NAMES if n.startswith("plant_")],
)
@pytest.mark.slow
def test_valgrind_sees_no_invalid_access_and_no_leak_over_500_cycles(
    name: str, host: Path, standalone_dir: Path, tmp_path: Path
) -> None:
    if shutil.which("valgrind") is None:
        pytest.skip("needs valgrind")
    binary, guid, uri, *io = _host_args(standalone_dir / f"{name}.fmu", tmp_path / "fmu")
    proc = _run_clean(
        [shutil.which("valgrind"), "--leak-check=full", "--errors-for-leak-kinds=definite",
         "--error-exitcode=9", f"--suppressions={SUPPRESSIONS}", str(host), binary, guid,
         "10", "0.0025", "500", uri, *io],
        tmp_path, timeout=600,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stdout + proc.stderr[-3000:]
    assert "ERROR SUMMARY: 0 errors" in proc.stderr
    assert "definitely lost" not in proc.stderr or "definitely lost: 0 bytes" in proc.stderr


@pytest.mark.parametrize("name", NAMES)
@pytest.mark.slow
def test_fmusim_runs_the_full_length_without_python(
    name: str, standalone_dir: Path, tmp_path: Path
) -> None:
    fmusim = FMI_HOSTS / "fmusim"
    if not fmusim.is_file():
        pytest.skip(f"{fmusim} not built (see build-fmi-hosts.sh)")
    out = tmp_path / "out.csv"
    proc = _run_clean(
        [str(fmusim), "--interface-type", "cs", "--output-interval", "0.0025", "--stop-time",
         "20", "--output-file", str(out), str(standalone_dir / f"{name}.fmu")],
        tmp_path,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stdout + proc.stderr
    data = np.genfromtxt(out, delimiter=",", names=True)
    assert data["time"][-1] == pytest.approx(20.0)
    assert len(data) == 8001
    for column in data.dtype.names:
        assert np.all(np.isfinite(data[column])), column


@pytest.mark.parametrize("name", NAMES)
@pytest.mark.slow
def test_the_compliance_checker_passes_the_full_length_without_python(
    name: str, standalone_dir: Path, tmp_path: Path
) -> None:
    checker = FMI_HOSTS / "fmuCheck.linux64"
    if not checker.is_file():
        pytest.skip(f"{checker} not built (see build-fmi-hosts.sh)")
    proc = _run_clean(
        [str(checker), "-h", "0.0025", "-s", "20", "-o", str(tmp_path / "out.csv"),
         "-t", str(tmp_path), str(standalone_dir / f"{name}.fmu")],
        tmp_path,
    )  # fmt: skip
    text = proc.stdout + proc.stderr
    assert proc.returncode == 0, text
    assert "Simulation finished successfully at time 20" in text
    assert "\t0 warning(s) and error(s)" in text  # reported by the FMU
    assert "\t0 Error(s)" in text  # found by the checker


@pytest.mark.parametrize("name", ["sofpd2", "sinhv3", "reference_circle"])
@pytest.mark.slow
def test_a_binary_compiled_from_the_sources_alone_runs(
    name: str, standalone_dir: Path, tmp_path: Path
) -> None:
    """fmpy builds the binary from ``sources/`` (its CMake project) and it runs the same."""
    if shutil.which("cmake") is None:
        pytest.skip("needs cmake")
    from fmpy.build import build_platform_binary

    fmu = standalone_dir / f"{name}.fmu"
    unzipdir = tmp_path / "fmu"
    binary, _, _ = _unpack(fmu, unzipdir)
    binary.unlink()
    (tmp_path / "build").mkdir()
    build_platform_binary(unzipdir, build_dir=tmp_path / "build")
    assert binary.is_file()
    rebuilt = fmpy.simulate_fmu(str(unzipdir), step_size=0.0025, stop_time=2.0)
    shipped = fmpy.simulate_fmu(str(fmu), step_size=0.0025, stop_time=2.0)
    for column in shipped.dtype.names:
        assert np.allclose(rebuilt[column], shipped[column], rtol=0, atol=1e-12), column
