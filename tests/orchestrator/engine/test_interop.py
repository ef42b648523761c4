"""vargain FMUs on other masters: libcosim (libcosimpy) and fmpy's SSP master.

Every libcosim or fmpy-SSP run happens in a child process
(:func:`orchestrator.engine.interop.run_isolated`): pythonfmu FMUs share the host's
interpreter, and a master that deletes an FMU's unzip folder (libcosim and
fmpy's SSP master both do) would break later FMUs of this test process that
import the same module names.  See ``docs/interop.md`` for the relationships
checked here.
"""

from __future__ import annotations

import dataclasses
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest

from orchestrator.engine import interop
from orchestrator.engine.master import simulate
from orchestrator.studies.experiments import ComponentSpec, load_experiment
from orchestrator.studies.runs import system_spec
from orchestrator.studies.ssp_export import export_ssp

ROOT = Path(__file__).resolve().parents[3]
RUNS = [("sofpd-vs-pd", r) for r in ("sofpd", "pd")] + [
    ("regulation", r) for r in ("pd", "pid", "tanh", "pdv", "sinhv")
]
STOP = 2.0
TOL = 1e-9  # rad


def _q_names(result) -> list[str]:
    return [n for n in result.names if n.startswith("plant.q[")]


def _max_dq(a, b, **kw) -> float:
    return max(interop.max_abs_diff(a, b, _q_names(a), **kw).values())


@pytest.fixture(scope="module")
def ssp_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp("interop_ssp")


# ---------------------------------------------------------------------- libcosim
@pytest.mark.interop
@pytest.mark.fmu
@pytest.mark.parametrize(("experiment", "run"), RUNS, ids=[f"{e}/{r}" for e, r in RUNS])
@pytest.mark.slow
def test_libcosim_equals_jacobi(fmu_dir: Path, ssp_dir: Path, experiment: str, run: str) -> None:
    """libcosim (from the .ssp, and built through the API) == our jacobi mode, row for row."""
    pytest.importorskip("libcosimpy")
    exp = load_experiment(experiment)
    spec = system_spec(exp, run, fmu_dir, mode="jacobi")
    jacobi = simulate(spec, STOP)
    ssp = export_ssp(exp, run, ssp_dir / f"{experiment}-{run}.ssp", fmu_dir, stop_time=STOP)
    from_ssp, from_api = interop.run_isolated("run_libcosim_both", str(ssp), spec, STOP).value
    n = int(round(STOP / spec.step_size)) + 1
    for lc in (from_ssp, from_api):
        assert lc.names == jacobi.names
        assert len(lc.time) == n
        np.testing.assert_allclose(lc.time, jacobi.time, rtol=0, atol=1e-12)
        assert _max_dq(lc, jacobi) < TOL
        # every recorded signal (torques, gains, applied torque), not only q
        scale = np.maximum(1.0, np.max(np.abs(jacobi.values), axis=0))
        assert np.max(np.abs(lc.values - jacobi.values) / scale) < 1e-9
    np.testing.assert_array_equal(from_ssp.values, from_api.values)


@pytest.mark.interop
@pytest.mark.fmu
def test_libcosim_initialization_transfer(fmu_dir: Path) -> None:
    """libcosim transfers outputs to inputs during initialization.

    A start value given to a *connected* controller input is therefore
    overwritten before the first step in libcosim, while our jacobi mode
    evaluates the law on it once (the torque read at t0): with
    ``qd[1] = 0.5`` the first jacobi torque is Kp*0.5, libcosim's is the
    controller's initialization-mode output (0), and libcosim equals jacobi
    *without* that start value.
    """
    pytest.importorskip("libcosimpy")
    exp = load_experiment("regulation")
    spec = system_spec(exp, "pd", fmu_dir, mode="jacobi")
    start = {"controller": {"qd[1]": 0.5}}
    jac_start = simulate(spec, 0.5, parameters=start)
    jac_plain = simulate(spec, 0.5)
    lc = interop.run_isolated("run_libcosim_spec", spec, 0.5, parameters=start).value
    assert lc["controller.tau[1]"][0] == 0.0
    assert jac_start["controller.tau[1]"][0] > 0.0  # Kp[1] * 0.5 (+ g(0))
    assert _max_dq(lc, jac_start) > 1e-4
    assert _max_dq(lc, jac_plain) < TOL


@pytest.mark.interop
@pytest.mark.fmu
def test_libcosim_conformance_every_fmu(fmu_dir: Path) -> None:
    """Every built FMU loads, initializes, steps and terminates in libcosim, log clean."""
    pytest.importorskip("libcosimpy")
    fmus = sorted(fmu_dir.glob("*.fmu"))
    assert len(fmus) >= 14
    bad = {}
    for fmu in fmus:
        report = interop.libcosim_conformance(fmu)
        if not report.ok:
            bad[fmu.name] = (report.error, report.warnings[:3])
    assert not bad


@pytest.mark.interop
@pytest.mark.fmu
def test_libcosim_needs_the_osp_algorithm_annotation(fmu_dir: Path, ssp_dir: Path) -> None:
    """libcosim reads osp:Algorithm/osp:FixedStepAlgorithm@baseStepSize, nothing else."""
    pytest.importorskip("libcosimpy")
    exp = load_experiment("sofpd-vs-pd")
    good = export_ssp(exp, "pd", ssp_dir / "ann-good.ssp", fmu_dir, stop_time=0.01)
    alg = (
        "<osp:Algorithm>\n          <osp:FixedStepAlgorithm "
        'baseStepSize="0.0025"/>\n        </osp:Algorithm>'
    )
    bad = ssp_dir / "ann-master.ssp"
    with zipfile.ZipFile(good) as zi, zipfile.ZipFile(bad, "w") as zo:
        for name in zi.namelist():
            data = zi.read(name)
            if name == "SystemStructure.ssd":
                text = data.decode()
                assert alg in text
                data = text.replace(
                    alg, '<osp:FixedStepMaster description="fixed" stepSize="0.0025"/>'
                ).encode()
            zo.writestr(name, data)
    ok = interop.run_isolated("run_libcosim_ssp", str(good)).value
    assert len(ok.time) == 5 and ok.time[-1] == pytest.approx(0.01)
    with pytest.raises(interop.SimulationError, match="osp:Algorithm"):
        interop.run_isolated("run_libcosim_ssp", str(bad))


@pytest.mark.interop
@pytest.mark.fmu
@pytest.mark.slow
def test_libcosim_full_run_equals_jacobi(fmu_dir: Path, ssp_dir: Path) -> None:
    """The full 20 s sofpd-vs-pd/sofpd run from the .ssp: libcosim == jacobi."""
    pytest.importorskip("libcosimpy")
    exp = load_experiment("sofpd-vs-pd")
    spec = system_spec(exp, "sofpd", fmu_dir, mode="jacobi")
    jacobi = simulate(spec, exp.stop_time)
    ssp = export_ssp(exp, "sofpd", ssp_dir / "full.ssp", fmu_dir)
    lc = interop.run_isolated("run_libcosim_ssp", str(ssp)).value
    assert len(lc.time) == len(jacobi.time) == 8001
    assert _max_dq(lc, jacobi) < TOL


# ---------------------------------------------------------------------- fmpy SSP
def _zero_offset_experiment():
    """sofpd-vs-pd with a_i = 0: every output that feeds the controller is 0 at t0."""
    exp = load_experiment("sofpd-vs-pd")
    ref = exp.reference
    return dataclasses.replace(
        exp, reference=ComponentSpec(ref.fmu, {**ref.parameters, "a[1]": 0.0, "a[2]": 0.0})
    )


@pytest.mark.fmu
@pytest.mark.parametrize("run", ["sofpd", "pd"])
def test_fmpy_ssp_equals_jacobi_when_initial_outputs_are_zero(
    fmu_dir: Path, ssp_dir: Path, run: str
) -> None:
    """fmpy's SSP master == jacobi (one row shifted) once its zero initial connectors are right."""
    exp = _zero_offset_experiment()
    spec = system_spec(exp, run, fmu_dir, mode="jacobi")
    jacobi = simulate(spec, STOP)
    ssp = export_ssp(exp, run, ssp_dir / f"a0-{run}.ssp", fmu_dir, stop_time=STOP)
    fm = interop.run_isolated("run_fmpy_ssp", str(ssp)).value
    assert len(fm.time) == len(jacobi.time) - 1
    np.testing.assert_allclose(fm.time, jacobi.time[1:], rtol=0, atol=1e-9)
    assert np.max(np.abs(jacobi["plant.q[1]"])) > 0.1  # the run is not trivial
    assert _max_dq(fm, jacobi) < TOL


@pytest.mark.fmu
def test_fmpy_ssp_differs_by_its_zero_first_inputs(fmu_dir: Path, ssp_dir: Path) -> None:
    """With qd(0) != 0, fmpy's first controller step sees zeros instead of qd(0)."""
    exp = load_experiment("sofpd-vs-pd")
    spec = system_spec(exp, "pd", fmu_dir, mode="jacobi")
    jacobi = simulate(spec, 0.25)
    ssp = export_ssp(exp, "pd", ssp_dir / "fm-pd.ssp", fmu_dir, stop_time=0.25)
    fm = interop.run_isolated("run_fmpy_ssp", str(ssp)).value
    # fmpy's row at t1 holds the torque computed from zero inputs: PD(0, 0, 0, 0) = 0
    assert fm["controller.tau[1]"][0] == 0.0
    assert jacobi["controller.tau[1]"][1] > 100.0  # Kp * qd(0) from the real inputs
    assert _max_dq(fm, jacobi) > 1e-4


@pytest.mark.fmu
def test_fmpy_ssp_rejects_string_parameters(fmu_dir: Path, ssp_dir: Path) -> None:
    exp = load_experiment("regulation")
    ssp = export_ssp(exp, "pd", ssp_dir / "fm-reg-pd.ssp", fmu_dir, stop_time=0.01)
    with pytest.raises(interop.SimulationError, match="String"):
        interop.run_isolated("run_fmpy_ssp", str(ssp))
    ok = interop.run_isolated("run_fmpy_ssp", str(ssp), string_parameters=True).value
    assert len(ok.time) == 4


# ---------------------------------------------------------------------- standalone + binary
@pytest.mark.fmu
def test_standalone_controller_example(fmu_dir: Path, tmp_path: Path) -> None:
    png = tmp_path / "tau.png"
    proc = subprocess.run(
        [
            sys.executable,
            str(ROOT / "examples" / "standalone_controller.py"),
            "--fmu",
            str(fmu_dir / "pd2.fmu"),
            "--plot",
            str(png),
            "--every",
            "1",
        ],
        capture_output=True,
        text=True,
        timeout=300,
        check=True,
    )
    rows = [ln.split() for ln in proc.stdout.splitlines() if ln.strip()[:1].isdigit()]
    t = np.array([float(r[0]) for r in rows])
    tau = np.array([[float(r[1]), float(r[2])] for r in rows])
    assert len(t) == 41 and t[-1] == pytest.approx(0.1)
    # tau(t_k) = Kp (qd - q) + Kv (dqd - dq) on the inputs of t_{k-1} (linear interpolation)
    data = np.loadtxt(ROOT / "examples" / "pd_inputs.csv", delimiter=",", skiprows=1)
    kp, kv = np.array([190.0, 170.0]), np.array([10.0, 10.0])
    tin = np.maximum(t - 0.0025, 0.0)
    q = np.column_stack([np.interp(tin, data[:, 0], data[:, 1 + i]) for i in range(2)])
    dq = np.column_stack([np.interp(tin, data[:, 0], data[:, 3 + i]) for i in range(2)])
    qd = np.column_stack([np.interp(tin, data[:, 0], data[:, 5 + i]) for i in range(2)])
    dqd = np.column_stack([np.interp(tin, data[:, 0], data[:, 7 + i]) for i in range(2)])
    np.testing.assert_allclose(tau, kp * (qd - q) + kv * (dqd - dq), atol=2e-6)
    assert png.is_file() and png.stat().st_size > 1000


@pytest.mark.fmu
def test_fmu_binary_does_not_link_libpython(fmu_dir: Path, tmp_path: Path) -> None:
    """Neither Linux library links libpython: the host must provide it.

    The FMU's ``<id>.so`` is vargain's front library (no Python symbols at all);
    the stock pythonfmu library beside it leaves its Py* symbols undefined.
    """
    if shutil.which("ldd") is None or not sys.platform.startswith("linux"):
        pytest.skip("needs ldd on Linux")
    with zipfile.ZipFile(fmu_dir / "pd2.fmu") as zf:
        so = sorted(
            n for n in zf.namelist() if n.startswith("binaries/linux64/") and n.endswith(".so")
        )
        assert so == ["binaries/linux64/Pd2Fmu.so", "binaries/linux64/libpythonfmu-export.so"]
        zf.extractall(tmp_path, members=so)
    for name in so:
        ldd = subprocess.run(
            ["ldd", str(tmp_path / name)], capture_output=True, text=True, check=True
        ).stdout
        assert "libpython" not in ldd
    if shutil.which("nm"):

        def undefined(name: str) -> str:
            return subprocess.run(
                ["nm", "-D", "--undefined-only", str(tmp_path / name)],
                capture_output=True,
                text=True,
                check=True,
            ).stdout

        assert "PyObject_Call" in undefined(so[1])
        assert "Py" not in undefined(so[0])


_C_HOST = r"""
#include <dlfcn.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include "fmi2Functions.h"
static void logger(fmi2ComponentEnvironment e, fmi2String n, fmi2Status s, fmi2String c,
                   fmi2String m, ...) {
  va_list ap; va_start(ap, m); vfprintf(stderr, m, ap); fprintf(stderr, "\n"); va_end(ap);
}
#define SYM(T, name) T* name##_ = (T*)dlsym(h, #name)
int main(int argc, char** argv) {
  void* h = dlopen(argv[1], RTLD_NOW | RTLD_LOCAL);
  if (!h) { printf("dlopen failed: %s\n", dlerror()); fflush(stdout); return 2; }
  SYM(fmi2InstantiateTYPE, fmi2Instantiate); SYM(fmi2SetupExperimentTYPE, fmi2SetupExperiment);
  SYM(fmi2EnterInitializationModeTYPE, fmi2EnterInitializationMode);
  SYM(fmi2ExitInitializationModeTYPE, fmi2ExitInitializationMode);
  SYM(fmi2SetRealTYPE, fmi2SetReal); SYM(fmi2GetRealTYPE, fmi2GetReal);
  SYM(fmi2DoStepTYPE, fmi2DoStep); SYM(fmi2TerminateTYPE, fmi2Terminate);
  SYM(fmi2FreeInstanceTYPE, fmi2FreeInstance);
  fmi2CallbackFunctions cb = {logger, calloc, free, NULL, NULL};
  fmi2Component c = fmi2Instantiate_("pd", fmi2CoSimulation, argv[2], argv[3], &cb, 0, 0);
  if (!c) { printf("instantiate failed\n"); fflush(stdout); return 3; }
  fmi2SetupExperiment_(c, 0, 0.0, 0.0, 0, 0.0);
  fmi2EnterInitializationMode_(c);
  fmi2ValueReference in[] = {0, 1, 2, 3, 4, 5, 6, 7};
  fmi2Real v[] = {0.0, 0.0, 0.0, 0.0, 0.5, 0.2, 0.0, 0.0};
  fmi2SetReal_(c, in, 8, v);
  fmi2ExitInitializationMode_(c);
  fmi2Status s = fmi2DoStep_(c, 0.0, 0.0025, 1);
  fmi2ValueReference out[] = {8, 9}; fmi2Real tau[2];
  fmi2GetReal_(c, out, 2, tau);
  printf("status %d tau %.9g %.9g\n", s, tau[0], tau[1]);
  fflush(stdout);
  fmi2Terminate_(c); fmi2FreeInstance_(c);
  return 0;
}
"""


@pytest.mark.fmu
def test_c_host_needs_ld_preload(fmu_dir: Path, tmp_path: Path) -> None:
    """A pure C host cannot instantiate the FMU without libpython preloaded; with it, it works.

    Without it, fmi2Instantiate returns NULL and says why through the host's
    logger (tests/orchestrator/fmu_build/test_native.py checks the message and the clean exit).
    """
    import os
    import sysconfig

    import fmpy
    from fmpy import read_model_description

    libdir, ldlib = sysconfig.get_config_var("LIBDIR"), sysconfig.get_config_var("LDLIBRARY")
    libpython = Path(libdir or "") / (ldlib or "")
    if shutil.which("gcc") is None or not sys.platform.startswith("linux"):
        pytest.skip("needs gcc on Linux")
    if not (libpython.is_file() and libpython.suffix.startswith(".so")):
        pytest.skip("this Python has no shared libpython to preload")
    fmu = fmu_dir / "pd2.fmu"
    with zipfile.ZipFile(fmu) as zf:
        zf.extractall(tmp_path / "pd2")
    md = read_model_description(str(fmu), validate=False)
    vr = {v.name: v.valueReference for v in md.modelVariables}
    assert [vr[f"{n}[{i}]"] for n in ("q", "dq", "qd", "dqd") for i in (1, 2)] == list(range(8))
    assert (vr["tau[1]"], vr["tau[2]"]) == (8, 9)
    src = tmp_path / "host.c"
    src.write_text(_C_HOST)
    exe = tmp_path / "host"
    include = Path(fmpy.__file__).parent / "c-code"
    subprocess.run(["gcc", f"-I{include}", "-o", str(exe), str(src), "-ldl"], check=True)
    so = tmp_path / "pd2" / "binaries" / "linux64" / f"{md.coSimulation.modelIdentifier}.so"
    args = [str(exe), str(so), md.guid, (tmp_path / "pd2" / "resources").as_uri()]
    env = {k: v for k, v in os.environ.items() if k != "LD_PRELOAD"}
    bare = subprocess.run(args, capture_output=True, text=True, env=env, timeout=120, check=False)
    assert "instantiate failed" in bare.stdout, bare.stdout + bare.stderr
    assert "undefined symbol: _Py" in bare.stderr and "LD_PRELOAD" in bare.stderr
    env["LD_PRELOAD"] = str(libpython)
    env["PYTHONPATH"] = os.pathsep.join(p for p in sys.path if p)
    pre = subprocess.run(args, capture_output=True, text=True, env=env, timeout=120, check=False)
    assert "status 0 tau 95 34" in pre.stdout, pre.stdout + pre.stderr  # Kp e = (190*0.5, 170*0.2)
    assert pre.returncode == 0, pre.stderr  # and exits cleanly (docs/fmus.md, "Native teardown")
