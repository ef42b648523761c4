"""Each FMU runs the code it ships, and nothing of a freed FMU stays in the process.

Every test runs its host in a fresh Python subprocess (a crash is a failure, and
each starts with clean ``sys.modules``), on FMUs built here:

* ``pd2`` and a *modified copy* of it, built from a copy of the sources whose PD law
  returns 2 tau: in one process the two give tau and 2 tau, whichever is
  instantiated first and after the host imported ``controller_fmu`` itself;
* ``fmpy.simulate_fmu`` 20 times in one process, for a plant, a controller with a
  compiled core and a reference: the same result every time, the compiled core
  loaded from the live extraction, and after each call no module, ``sys.path``
  entry or import cache of the freed FMU (the host's ``import vargain`` finds what
  it found before);
* 500 instantiate/free cycles, and two extractions of one build alive at once
  (the first deleted while the second still imports lazily from its own folder).
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from controller_fmu.laws.pd import PdParams
from orchestrator.fmu_build import fmus as build

ROOT = Path(__file__).resolve().parents[3]
SOURCES = (
    "vargain",
    "robot_models",
    "plant_fmu",
    "controller_fmu",
    "reference_fmu",
    "orchestrator",
)
FMUS = ("pd2", "sofpd2", "plant_cicese2", "reference_table3")

pytestmark = pytest.mark.fmu


def _env(pythonpath: Path | None) -> dict[str, str]:
    env = {"PATH": os.environ.get("PATH", "/usr/bin:/bin"), "HOME": os.environ.get("HOME", "/tmp")}
    if pythonpath is not None:
        env["PYTHONPATH"] = str(pythonpath)
    for name in ("VARGAIN_NATIVE_CACHE", "TMPDIR"):
        if name in os.environ:
            env[name] = os.environ[name]
    return env


def _host(script: str, *args: str, pythonpath: Path | None = None) -> dict:
    """Run ``script`` in a fresh interpreter; its last stdout line is its JSON answer."""
    proc = subprocess.run(  # noqa: S603 - fixed interpreter, test-written script
        [sys.executable, "-c", script, *args],
        capture_output=True,
        text=True,
        timeout=900,
        env=_env(pythonpath),
        cwd="/",
    )
    assert proc.returncode == 0, f"host exited with {proc.returncode}:\n{proc.stderr[-4000:]}"
    return json.loads(proc.stdout.splitlines()[-1])


@pytest.fixture(scope="module")
def fmus(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """The FMUs of :data:`FMUS`, and ``pd2x2``: pd2 built from sources whose PD law
    (Python and compiled core) returns 2 tau."""
    out = tmp_path_factory.mktemp("fmus")
    paths = dict(zip(FMUS, build.build_all(out, list(FMUS), force=True), strict=True))
    tree = tmp_path_factory.mktemp("modified")
    for package in SOURCES:
        shutil.copytree(
            ROOT / package, tree / package, ignore=shutil.ignore_patterns("__pycache__")
        )
    law = tree / "controller_fmu" / "laws" / "pd.py"
    text = law.read_text()
    patched = text.replace("return LawOutput(tau=tau,", "return LawOutput(tau=2.0 * tau,")
    assert patched != text
    law.write_text(patched)
    # ... and its compiled core, which is what runs where it loads (one law, two paths)
    core = tree / "controller_fmu" / "laws" / "native" / "laws_core.c"
    c_text = core.read_text()
    pd_line = "t = ctx->kp[i] * e + ctx->kv[i] * (ctx->track ? (dqd[i] - v[i]) : -v[i]);"
    assert pd_line in c_text
    core.write_text(c_text.replace(pd_line, "t = 2.0 * (" + pd_line[4:-1] + ");"))
    copy = tree / "fmus"
    script = (
        "import sys; from pathlib import Path; from orchestrator.fmu_build import build_all;"
        "build_all(Path(sys.argv[1]), ['pd2'], force=True); print('{}')"
    )
    _host(script, str(copy), pythonpath=tree)
    paths["pd2x2"] = copy / "pd2.fmu"
    return paths


_TWO_PDS = r"""
import gc, json, os, sys
order = json.loads(sys.argv[1])
host_pd = None
if sys.argv[2] == "host-import":
    import controller_fmu.laws.pd as host_pd, controller_fmu.slave  # the host's own vargain
from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave

QD = [0.3, -0.2]
slaves, dirs, tau = [], [], {}
for path in order:
    md = read_model_description(path)
    unzipdir = extract(path)
    dirs.append(str(unzipdir))
    s = FMU2Slave(guid=md.guid, unzipDirectory=unzipdir,
                  modelIdentifier=md.coSimulation.modelIdentifier, instanceName=path)
    s.instantiate()
    vr = {v.name: v.valueReference for v in md.modelVariables}
    s.setupExperiment(startTime=0.0)
    s.enterInitializationMode()
    s.exitInitializationMode()
    slaves.append((s, vr))
# both alive: step each and read its torque
for path, (s, vr) in zip(order, slaves):
    s.setReal([vr["qd[1]"], vr["qd[2]"]], QD)
    s.doStep(0.0, 0.0025)
    s.setReal([vr["qd[1]"], vr["qd[2]"]], QD)
    tau[path] = s.getReal([vr["tau[1]"], vr["tau[2]"]])
for s, _ in slaves:
    s.terminate()
    s.freeInstance()
import shutil
for d in dirs:
    shutil.rmtree(d, ignore_errors=True)
del slaves, s
gc.collect()
left = sorted(m for m in sys.modules if m.startswith("vargain_fmu_"))
on_path = [p for p in sys.path if any(p.startswith(d) for d in dirs)]
print(json.dumps({
    "tau": tau, "left": left, "on_path": on_path,
    "host_pd": host_pd.__file__ if host_pd else None,
    "host_pd_now": sys.modules["controller_fmu.laws.pd"].__file__ if host_pd else None,
}))
"""


@pytest.mark.parametrize("host", ["bare", "host-import"])
@pytest.mark.parametrize("first", ["original", "copy"])
def test_two_builds_of_pd2_each_run_their_own_law(fmus, first: str, host: str) -> None:
    """tau from pd2, 2 tau from the modified copy: in either order, after a host import."""
    order = [str(fmus["pd2"]), str(fmus["pd2x2"])]
    if first == "copy":
        order.reverse()
    out = _host(_TWO_PDS, json.dumps(order), host, pythonpath=ROOT if host != "bare" else None)
    params = PdParams.default(2)
    # the oracle: K_p qd~ (q = 0, the backward-difference velocity 0, dqd = 0; Table 6)
    expected = np.array(params.kp) * np.array([0.3, -0.2])
    np.testing.assert_allclose(out["tau"][str(fmus["pd2"])], expected, rtol=1e-12)
    np.testing.assert_allclose(out["tau"][str(fmus["pd2x2"])], 2.0 * expected, rtol=1e-12)
    assert out["left"] == [] and out["on_path"] == []
    if host == "host-import":  # the host's own module is untouched by the FMUs
        assert out["host_pd"] == out["host_pd_now"] == str(ROOT / "controller_fmu/laws/pd.py")


_SIMULATE = r"""
import gc, importlib.util, json, sys, tempfile, os
import numpy as np
from fmpy import simulate_fmu

def where_vargain():  # what the host's own `import vargain` would load (without loading it)
    spec = importlib.util.find_spec("vargain")
    return spec.origin if spec else None

host_vargain = where_vargain()

path, core_module, calls = sys.argv[1], sys.argv[2], int(sys.argv[3])
path_before = list(sys.path)
first, failures, cores = None, [], []

def watch(time, recorder):
    if core_module and len(cores) < calls and time > 0.0:
        found = [m for n, m in sys.modules.items() if n.endswith(core_module)]
        with open("/proc/self/maps") as f:
            maps = f.read()
        cores.append([(os.path.isfile(m.SOURCE),
                       "/vargain/cores/" in maps) for m in found])
    return True

for i in range(calls):
    r = simulate_fmu(path, stop_time=0.05, output_interval=0.0025, step_finished=watch)
    rows = np.array(r.tolist())
    if first is None:
        first = rows
    elif not np.array_equal(rows, first):
        failures.append(f"call {i}: results differ")
    gc.collect()
    left = [m for m in sys.modules if m.startswith("vargain_fmu_")]
    if left:
        failures.append(f"call {i}: modules left: {left[:3]}")
    if sys.path != path_before:
        failures.append(f"call {i}: sys.path changed: {sys.path}")
    stale = [k for k in sys.path_importer_cache if isinstance(k, str) and "vargain_fmu_" in k]
    if stale:
        failures.append(f"call {i}: importer cache holds {stale[:2]}")
    if where_vargain() != host_vargain:
        failures.append(f"call {i}: import vargain would load {where_vargain()}")
print(json.dumps({"failures": failures, "cores": cores, "rows": len(first)}))
"""


@pytest.mark.parametrize(
    ("name", "core"),
    [
        ("plant_cicese2", ".plant_fmu.native_core"),
        ("sofpd2", ".controller_fmu.laws.sofpd_native"),
        ("reference_table3", ".reference_fmu.table3_native"),
    ],
)
@pytest.mark.slow
def test_simulate_fmu_20_times_in_one_process(fmus, name: str, core: str) -> None:
    """The second (and twentieth) simulate_fmu runs like the first; nothing is left behind."""
    out = _host(_SIMULATE, str(fmus[name]), core, "20")
    assert out["failures"] == []
    assert out["rows"] > 10
    # while each call ran, exactly one copy of the core's binding was loaded: the live
    # extraction's, whose source file exists, with the compiled library mapped from its
    # one digest-named copy (vargain.native.shared_copy)
    assert len(out["cores"]) == 20
    for seen in out["cores"]:
        assert len(seen) == 1 and seen[0][0], seen
    if name != "plant_cicese2" or _has_plant_core(fmus[name]):
        assert all(seen[0][1] for seen in out["cores"]), out["cores"]


def _has_plant_core(path: Path) -> bool:
    import zipfile

    with zipfile.ZipFile(path) as zf:
        record = json.loads(zf.read("resources/vargain_build.json"))
    return all(lib is not None for lib in record["native_cores"].values())


_CYCLES = r"""
import gc, json, shutil, sys
from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave

path, cycles = sys.argv[1], int(sys.argv[2])
md = read_model_description(path)
vr = {v.name: v.valueReference for v in md.modelVariables}

def slave(unzipdir, name):
    s = FMU2Slave(guid=md.guid, unzipDirectory=unzipdir,
                  modelIdentifier=md.coSimulation.modelIdentifier, instanceName=name)
    s.instantiate()
    return s

def torque(s, gravity):
    s.setupExperiment(startTime=0.0)
    s.enterInitializationMode()
    s.setBoolean([vr["gravity_compensation"]], [gravity])
    s.exitInitializationMode()
    s.setReal([vr["q[1]"], vr["q[2]"], vr["qd[1]"], vr["qd[2]"]], [0.0, 0.0, 0.0, 0.0])
    return s.getReal([vr["tau[1]"], vr["tau[2]"]])

path_before = list(sys.path)
unzipdir = extract(path)
taus = set()
for i in range(cycles):
    s = slave(unzipdir, f"cycle{i}")
    taus.add(tuple(torque(s, False)))
    s.terminate()
    s.freeInstance()
del s
gc.collect()
after_cycles = sorted(m for m in sys.modules if m.startswith("vargain_fmu_"))

# two extraction folders of the same build alive at once; the first one deleted
a, b = extract(path), extract(path)
sa, sb = slave(a, "a"), slave(b, "b")
torque(sa, False)
sa.terminate()
sa.freeInstance()
shutil.rmtree(a)
del sa
gc.collect()
g = torque(sb, True)  # imports robot_models.model (pinocchio's g(q)) now, from b
with open(f"{b}/resources/slavemodule.txt") as f:
    entry = f.read().strip()  # the build's loader, one module for all its extractions
files = sorted({m.__file__.split("/resources/")[0] for n, m in sys.modules.items()
                if n.startswith("vargain_fmu_") and n != entry and getattr(m, "__file__", None)})
sb.terminate()
sb.freeInstance()
del sb
gc.collect()
shutil.rmtree(b)
shutil.rmtree(unzipdir)
print(json.dumps({
    "taus": sorted(taus), "after_cycles": after_cycles, "gravity_tau": g, "files": files, "b": str(b),
    "left": sorted(m for m in sys.modules if m.startswith("vargain_fmu_")),
    "path_same": sys.path == path_before,
}))
"""


def test_500_cycles_and_two_extractions_of_one_build(fmus, tmp_path: Path) -> None:
    out = _host(_CYCLES, str(fmus["pd2"]), "500")
    assert out["taus"] == [[0.0, 0.0]]  # q = qd = 0: no torque, in every cycle
    assert out["after_cycles"] == [] and out["left"] == [] and out["path_same"]
    # the second extraction ran from its own folder only, with g(q) loaded after the
    # first one was gone: the oracle is the host's own gravity model
    from robot_models.model import load_robot

    g = load_robot("cicese2").gravity(np.zeros(2))
    np.testing.assert_allclose(out["gravity_tau"], np.asarray(g), rtol=1e-12)
    assert out["files"] == [out["b"]]  # while b ran, only b's folder was loaded


_OTHER_EXTRACTION = r"""
import gc, json, sys, zipfile
from orchestrator.fmu_build import fmu_loader, fmus

path, a, b = sys.argv[1:4]
for folder in (a, b):
    zipfile.ZipFile(path).extractall(folder)
with zipfile.ZipFile(path) as zf:
    record = json.loads(zf.read("resources/vargain_build.json"))
spec = fmus.spec_by_name(record["fmu"])
fmu = fmu_loader.fmu_record(**fmus._fmu_call(spec, record["package"]), entry=None)
cls_a = fmu_loader.extraction_class(f"{a}/resources", fmu)
# pythonfmu chose a's class, but the instance is b's (a concurrent fmi2Instantiate)
inst = cls_a(instance_name="x", resources=f"{b}/resources")
cls_b = fmu_loader.extraction_class(f"{b}/resources", fmu)
mine = sys.modules[type(inst).__mro__[1].__module__].__file__
out = {"is_b": type(inst) is cls_b, "file": mine, "loaded": len(fmu_loader.loaded())}
del inst, cls_b
gc.collect()
out["after"] = sorted(fmu_loader.loaded().values())
print(json.dumps(out))
"""


def test_an_instance_is_made_from_the_extraction_it_is_given(fmus, tmp_path: Path) -> None:
    """The class pythonfmu picked is another extraction's: the instance is still its own."""
    a, b = tmp_path / "a", tmp_path / "b"
    out = _host(_OTHER_EXTRACTION, str(fmus["pd2"]), str(a), str(b), pythonpath=ROOT)
    assert out["is_b"] and out["file"].startswith(str(b) + "/resources/")
    assert out["loaded"] == 2
    # b's last instance is gone: only a (whose class this script still holds) is loaded
    assert len(out["after"]) == 1
