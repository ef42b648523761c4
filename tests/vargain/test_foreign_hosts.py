"""The built FMUs in someone else's toolchain: fmpy with its defaults, a host without pinocchio.

What a new user meets: fmpy's ``simulate_fmu`` / ``simulate_ssp`` with default
arguments and fmpy's default logger (``printLogMessage``: prints
``[STATUS] message`` to stdout) without debug logging.  Errors must fail the FMI
call they belong to and their text must reach that logger.  A host without
pinocchio is a subprocess in which every import outside the standard library,
the packages the host itself had loaded (numpy, fmpy and its dependencies) and
the packages an FMU ships is refused by a ``sys.meta_path`` blocker: an FMU
that imports anything it does not list in ``requirements.txt`` fails there.
"""

from __future__ import annotations

import json
import subprocess
import sys
import zipfile

import fmu_helpers as fh  # tests/ is on sys.path (tests/conftest.py)
import pytest

pytestmark = pytest.mark.fmu


# ------------------------------------------------------------------ fmpy's default logger
def test_bad_parameter_fails_exit_initialization_with_the_reason(fmu_dir, capsys) -> None:
    from fmpy import simulate_fmu
    from fmpy.fmi1 import FMICallException

    with pytest.raises(FMICallException) as info:
        simulate_fmu(str(fmu_dir / "sofpd2.fmu"), start_values={"k_pl": 1200.0}, stop_time=1.0)
    assert info.value.function == "fmi2ExitInitializationMode"
    assert info.value.status == fh.ERROR  # the front library: fmi2Error, not pythonfmu's Fatal
    out = capsys.readouterr().out
    assert "[ERROR]" in out
    assert "initialization failed: k_pl must be < k_pu; got k_pl=1200, k_pu=1100" in out


def test_bad_step_fails_do_step_with_the_reason(fmu_dir, capsys) -> None:
    from fmpy import simulate_fmu
    from fmpy.fmi1 import FMICallException

    with pytest.raises(FMICallException) as info:
        simulate_fmu(str(fmu_dir / "pd2.fmu"), output_interval=0.003, stop_time=1.0)
    assert info.value.function == "fmi2DoStep"
    assert info.value.status == fh.ERROR
    out = capsys.readouterr().out
    assert "[ERROR]" in out and "step size 0.003 s is neither an integer multiple" in out
    assert "[FATAL]" not in out


def test_with_debug_logging_each_error_is_reported_once(fmu_dir, capsys) -> None:
    """With debug logging on, pythonfmu forwards the message; the FMU does not repeat it."""
    from fmpy import simulate_fmu
    from fmpy.fmi1 import FMICallException

    with pytest.raises(FMICallException):
        simulate_fmu(
            str(fmu_dir / "sofpd2.fmu"),
            start_values={"k_pl": 1200.0},
            stop_time=1.0,
            debug_logging=True,
        )
    out = capsys.readouterr().out
    assert out.count("k_pl must be < k_pu; got k_pl=1200, k_pu=1100") == 1, out
    # vargain's message, then pythonfmu's trace of the exception, reported as an error
    assert out.count("[ERROR]") == 2 and out.count("[FATAL]") == 0


def test_exported_ssp_runs_in_fmpy_simulate_ssp_with_defaults(fmu_dir, tmp_path) -> None:
    """fmpy's SSP master: stop time 1 s, step 10 ms (= 4 T), Jacobi, float time += step."""
    import numpy as np
    from fmpy.ssp.simulation import simulate_ssp

    from orchestrator.studies.experiments import load_experiment
    from orchestrator.studies.ssp_export import export_ssp

    ssp = export_ssp(load_experiment("sofpd-vs-pd"), "sofpd", tmp_path / "s.ssp", fmu_dir)
    res = simulate_ssp(str(ssp))
    assert len(res) >= 100
    assert res["time"][-1] == pytest.approx(1.0, abs=0.011)
    for name in res.dtype.names:
        assert np.all(np.isfinite(res[name])), name
    tau = [n for n in res.dtype.names if "tau" in n]
    assert tau and max(float(np.ptp(res[n])) for n in tau) > 1.0  # the loop really ran


# ------------------------------------------------------------------ a host without pinocchio
_HOST = r"""
import contextlib, importlib.abc, io, json, sys
import numpy, fmpy, fmpy.fmi2, fmpy.simulation, fmpy.model_description, lxml.etree  # host side
from fmpy import simulate_fmu

assert "pinocchio" not in sys.modules
ALLOWED = (set(sys.stdlib_module_names) | {m.split(".")[0] for m in sys.modules}
           | {"vargain", "robot_models", "plant_fmu", "controller_fmu", "reference_fmu", "pythonfmu"})
refused = []

class Blocker(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        top = name.split(".")[0]
        if top in ALLOWED or top.startswith("vargain_fmu_"):
            return None
        refused.append(top)
        raise ModuleNotFoundError(f"No module named {top!r}", name=top)

sys.meta_path.insert(0, Blocker())
results = {}
for path, start_values in json.loads(sys.argv[1]):
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        try:
            r = simulate_fmu(path, stop_time=0.05, output_interval=0.0025,
                             start_values=start_values)
            result = {"rows": len(r), "error": None}
        except Exception as exc:
            result = {"rows": 0, "error": f"{type(exc).__name__}: {exc}"}
    result["log"] = out.getvalue()
    results[path + json.dumps(start_values)] = result
print(json.dumps({"results": results, "refused": sorted(set(refused))}))
"""


def _run_without_pinocchio(cases: list[tuple[str, dict]]) -> dict:
    env = {"PATH": "/usr/bin:/bin", "HOME": "/tmp"}  # no PYTHONPATH: the FMUs' own copies
    proc = subprocess.run(  # noqa: S603 - fixed arguments
        [sys.executable, "-c", _HOST, json.dumps(cases)],
        capture_output=True, text=True, timeout=600, env=env, cwd="/",
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-3000:]
    return json.loads(proc.stdout.splitlines()[-1])


def _requirements(path) -> list[str]:
    with zipfile.ZipFile(path) as zf:
        text = zf.read("resources/requirements.txt").decode()
    return [line.split("#")[0].strip() for line in text.splitlines() if line.split("#")[0].strip()]


@pytest.mark.slow
def test_each_fmu_needs_exactly_what_its_requirements_list(fmu_dir) -> None:
    """Every FMU, default parameters, on a host with numpy only: runs iff it lists no pin.

    An FMU that lists pin must fail ``fmi2Instantiate`` naming the package and
    the install command (fmpy: "Failed to instantiate model").
    """
    from orchestrator.fmu_build import fmu_specs

    paths = [str(fmu_dir / f"{s.name}.fmu") for s in fmu_specs()]
    got = _run_without_pinocchio([(p, {}) for p in paths])
    assert set(got["refused"]) <= {"pinocchio"}, got["refused"]
    needs_pin = []
    for p in paths:
        reqs = _requirements(p)
        assert all(r.split(">")[0] in ("numpy", "pin") for r in reqs), reqs
        r = got["results"][p + "{}"]
        if any(x.startswith("pin") for x in reqs):
            needs_pin.append(p)
            if p.endswith("pd3.fmu"):  # g(q) is a parameter: needed from initialization on
                assert "fmi2ExitInitializationMode failed" in r["error"], (p, r)
            else:
                assert r["error"] == "Exception: Failed to instantiate model", (p, r)
            assert "needs the Python package 'pinocchio'" in r["log"], r["log"]
            assert "pip install pin" in r["log"]
        else:
            assert r["error"] is None and r["rows"] == 21, (p, r)
            assert "[ERROR]" not in r["log"]
    # sofpd, pd2 and the references run without pinocchio; plants, pd3 and the g(q) laws do not
    assert sorted(p.rsplit("/", 1)[1] for p in needs_pin) == sorted(
        ["plant_cicese2.fmu", "plant_rotradi3.fmu", "pd3.fmu", "pdv3.fmu", "sinhv3.fmu",
         "pid3.fmu", "tanh3.fmu"]
    )  # fmt: skip


@pytest.mark.slow
def test_gravity_compensation_decides_whether_pd_needs_pinocchio(fmu_dir) -> None:
    pd2, pd3 = str(fmu_dir / "pd2.fmu"), str(fmu_dir / "pd3.fmu")
    on, off = {"gravity_compensation": True}, {"gravity_compensation": False}
    got = _run_without_pinocchio([(pd2, on), (pd3, off)])
    r = got["results"][pd2 + json.dumps(on)]
    assert "fmi2ExitInitializationMode failed" in r["error"], r
    assert "[ERROR]" in r["log"] and "needs the Python package 'pinocchio'" in r["log"]
    assert "(for these parameters)" in r["log"] and "pip install pin" in r["log"]
    r = got["results"][pd3 + json.dumps(off)]
    assert r["error"] is None and r["rows"] == 21, r


_FAIL_AND_FREE = r"""
import sys
from fmpy import extract, read_model_description
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import FMU2Slave

path = sys.argv[1]
md = read_model_description(path)
unzipdir = extract(path)
vr = {v.name: v.valueReference for v in md.modelVariables}
failures = 0
for i in range(40):
    s = FMU2Slave(guid=md.guid, unzipDirectory=unzipdir,
                  modelIdentifier=md.coSimulation.modelIdentifier, instanceName=f"i{i}")
    s.instantiate()
    s.setupExperiment(startTime=0.0)
    s.enterInitializationMode()
    if i % 2 == 0:
        s.setReal([vr["k_pl"]], [1200.0])
    try:
        s.exitInitializationMode()
        s.doStep(0.0, 0.0025)
        s.doStep(0.0025, 0.003)  # neither a multiple nor a divisor of T
    except FMICallException:
        failures += 1
    try:
        s.terminate()  # not required after a failure, but a host may call it
    except FMICallException:
        pass
    s.freeInstance()
print("failures", failures)
"""


@pytest.mark.slow
def test_a_failed_instance_can_still_be_terminated_and_freed(fmu_dir) -> None:
    """After a call failed (pythonfmu: fmi2Fatal), fmi2Terminate and fmi2FreeInstance are safe.

    pythonfmu 0.7.0 releases the Python objects when it reports the exception
    and again when the instance is freed; without the adapter's extra
    reference this corrupts the host's heap within a few cycles.
    """
    proc = subprocess.run(  # noqa: S603 - fixed arguments
        [sys.executable, "-c", _FAIL_AND_FREE, str(fmu_dir / "sofpd2.fmu")],
        capture_output=True, text=True, timeout=600, env={"PATH": "/usr/bin:/bin"}, cwd="/",
    )  # fmt: skip
    assert proc.returncode == 0, (proc.returncode, proc.stderr[-2000:])
    assert "failures 40" in proc.stdout, proc.stdout[-2000:]


_SIMULATE_WITH_CORES = """
import json, os, sys, zipfile
import numpy as np
from fmpy import simulate_fmu

fmus = sys.argv[1]
tau = np.array([(0.0, 30.0, 6.0), (10.0, -30.0, -4.0)],
               dtype=[("time", float), ("tau[1]", float), ("tau[2]", float)])
names = ("q[1]", "q[2]", "dq[1]", "dq[2]", "qd[1]", "qd[2]", "dqd[1]", "dqd[2]")
ctrl = np.array([(0.0, 0.1, -0.1, 0.2, 0.0, 0.5, 0.2, 0.0, 0.0)],
                dtype=[("time", float)] + [(n, float) for n in names])
out, cores = {}, {}
for name, inp in (("plant_cicese2", tau), ("sofpd2", ctrl), ("reference_table3", None)):
    r = simulate_fmu(f"{fmus}/{name}.fmu", input=inp)  # fmpy's defaults otherwise
    out[name] = [list(r.dtype.names), [list(map(float, row)) for row in r]]
    with zipfile.ZipFile(f"{fmus}/{name}.fmu") as z:
        record = json.loads(z.read("resources/vargain_build.json"))
    for path, digest in record.get("native_sha256", {}).items():
        cores[digest] = os.path.basename(path).split(".")[0]
# vargain.native loads every verified core from one copy named by its SHA-256
# (vargain.native.shared_copy); a library stays mapped until the process exits.
mapped = {os.path.basename(line.split()[-1]).split(".")[0]
          for line in open("/proc/self/maps") if "/vargain/cores/" in line}
out["loaded"] = sorted(cores[d] for d in mapped if d in cores)
print(json.dumps(out))
"""


@pytest.mark.fmu
@pytest.mark.slow
def test_compiled_cores_load_in_fmpy_simulate_fmu_and_match_the_python_path(
    fmu_dir, tmp_path
) -> None:
    """Through fmpy's own simulate_fmu (its defaults, a stick-slip plant input): the FMUs
    load their compiled cores from their resources, and every output agrees with the
    VARGAIN_NATIVE=0 run's (the Python path is the oracle): the scalar SOF-PD and
    table arithmetic to the bit, the plant (pinocchio's C++ against the Python RK4
    over numpy) within 1e-12 rad and 1e-9 rad/s, N m."""
    import os

    import numpy as np

    script = tmp_path / "sim.py"
    script.write_text(_SIMULATE_WITH_CORES)
    runs = {}
    for switch in ("1", "0"):
        p = subprocess.run(
            [sys.executable, str(script), str(fmu_dir)],
            capture_output=True, text=True, timeout=300, check=False,
            env={**os.environ, "VARGAIN_NATIVE": switch, "XDG_CACHE_HOME": str(tmp_path)},
            cwd=tmp_path,
        )  # fmt: skip
        assert p.returncode == 0, p.stderr
        runs[switch] = json.loads(p.stdout.strip().splitlines()[-1])
    compiled, python = runs["1"], runs["0"]
    assert compiled["loaded"] == ["plant_core", "sofpd_core", "table3_core"]
    assert python["loaded"] == []
    for name in ("sofpd2", "reference_table3"):
        assert len(compiled[name][1]) == 1001  # fmpy's default: 1000 output intervals
        assert compiled[name] == python[name], name
    columns, rows = compiled["plant_cicese2"]
    assert columns == python["plant_cicese2"][0] and len(rows) == 1001
    diff = np.abs(np.array(rows) - np.array(python["plant_cicese2"][1])).max(axis=0)
    for column, worst in zip(columns, diff, strict=True):
        assert worst <= (1e-12 if column.startswith("q[") else 1e-9), (column, worst)
