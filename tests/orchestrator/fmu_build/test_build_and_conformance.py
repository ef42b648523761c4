"""Conformance of every built FMU (FMI 2.0 model description) and self-containment.

Every claim is checked on the FMUs built by the session fixture ``fmu_dir``
(``orchestrator.fmu_build.build_all(..., force=True)``), reading the archives directly
(zipfile + ElementTree) so that the oracle does not share code with the
adapter that wrote them.
"""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
import textwrap
import xml.etree.ElementTree as ET
import zipfile
from pathlib import Path

import pytest

from orchestrator.fmu_build import fmu_specs

ALL_FMUS = [s.name for s in fmu_specs()]
REPO = Path(__file__).resolve().parents[3]
CONTROLLER_INPUTS = ("q", "dq", "qd", "dqd")
STRUCTURED = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*(\[\d+(,\d+)*\])?$")

pytestmark = pytest.mark.fmu


def _md_root(path: Path) -> ET.Element:
    with zipfile.ZipFile(path) as zf:
        return ET.fromstring(zf.read("modelDescription.xml"))


def _variables(root: ET.Element) -> list[ET.Element]:
    mv = root.find("ModelVariables")
    assert mv is not None
    return list(mv)


def _kind(name: str) -> str:
    if name.startswith("plant_"):
        return "plant"
    if name.startswith("reference_"):
        return "reference"
    return "controller"


def test_all_fmus_built(fmu_dir: Path) -> None:
    assert sorted(p.stem for p in fmu_dir.glob("*.fmu")) == sorted(ALL_FMUS)
    assert set(ALL_FMUS) >= {
        "plant_cicese2",
        "plant_rotradi3",
        "sofpd2",
        "pd2",
        "sofpd3",
        "pd3",
        "pdv3",
        "sinhv3",
        "pid3",
        "tanh3",
        "reference_table3",
        "reference_setpoint2",
        "reference_setpoint3",
        "reference_circle",
    }


@pytest.mark.parametrize("name", ALL_FMUS)
def test_fmpy_validation_is_clean(fmu_dir: Path, name: str) -> None:
    from fmpy.validation import validate_fmu

    assert validate_fmu(str(fmu_dir / f"{name}.fmu")) == []


_GAIN_UNIT_BUG = (
    "controller_fmu/slave.py ControllerSlave._gain_units only looks at the fields kp0/kp/k_pl/"
    "k_pu and kv0/kv/k_vl/k_vu; PDv/SINHv records (a, b, c, d) match none, so the kp[i]/kv[i] "
    "outputs get no unit (should be N.m/rad resp. N.m for kp, N.m.s/rad for kv, from field d)"
)
UNIT_CASES = list(ALL_FMUS)  # the gain-unit defect above is fixed (PDv/SINHv kp, kv units)


@pytest.mark.parametrize("name", ["pdv3", "sinhv3"])
def test_units_of_non_gain_signals_pdv_sinhv(fmu_dir: Path, name: str) -> None:
    test_units_on_every_real_input_output(fmu_dir, name, skip=("kp[", "kv["))


@pytest.mark.parametrize("name", UNIT_CASES)
def test_units_on_every_real_input_output(
    fmu_dir: Path, name: str, skip: tuple[str, ...] = ()
) -> None:
    root = _md_root(fmu_dir / f"{name}.fmu")
    defs = root.find("UnitDefinitions")
    assert defs is not None, "UnitDefinitions missing"
    declared = {u.get("name"): u for u in defs.findall("Unit")}
    for unit in declared.values():
        assert unit.find("BaseUnit") is not None, unit.get("name")
    used = set()
    for sv in _variables(root):
        real = sv.find("Real")
        if skip and sv.get("name").startswith(skip):
            continue
        if sv.get("causality") in ("input", "output") and real is not None:
            unit = real.get("unit")
            assert unit, f"{sv.get('name')} has no unit"
            assert unit in declared, f"{sv.get('name')}: unit {unit!r} not in UnitDefinitions"
            used.add(unit)
        if real is not None and real.get("unit"):
            assert real.get("unit") in declared
    # the physical signal units
    kind = _kind(name)
    expected = {
        "plant": {"rad", "rad/s", "N.m"},
        "controller": {"rad", "rad/s", "N.m"},
        "reference": {"rad", "rad/s", "rad/s2"},
    }[kind]
    assert expected <= used
    # SI decomposition of a few units (independent oracle)
    si = {
        "rad": {"rad": "1"},
        "rad/s": {"rad": "1", "s": "-1"},
        "N.m": {"kg": "1", "m": "2", "s": "-2"},
        "rad/s2": {"rad": "1", "s": "-2"},
    }
    for unit in expected:
        assert dict(declared[unit].find("BaseUnit").attrib) == si[unit]


@pytest.mark.parametrize("name", ALL_FMUS)
def test_default_experiment_naming_and_capabilities(fmu_dir: Path, name: str) -> None:
    root = _md_root(fmu_dir / f"{name}.fmu")
    de = root.find("DefaultExperiment")
    assert de is not None and float(de.get("stepSize")) == 0.0025
    assert root.get("variableNamingConvention") == "structured"
    names = [sv.get("name") for sv in _variables(root)]
    assert len(names) == len(set(names))
    for n in names:
        assert STRUCTURED.match(n), n
    signals = [
        sv.get("name") for sv in _variables(root) if sv.get("causality") in ("input", "output")
    ]
    assert signals and all(re.fullmatch(r"[a-z_]+\[\d+\]", s) for s in signals)
    first = {"plant": "q[1]", "controller": "q[1]", "reference": "qd[1]"}[_kind(name)]
    assert first in names
    cs = root.find("CoSimulation")
    assert cs.get("canGetAndSetFMUstate") == "true"
    assert cs.get("canSerializeFMUstate") == "true"


@pytest.mark.parametrize("name", ALL_FMUS)
def test_model_structure_dependencies(fmu_dir: Path, name: str) -> None:
    root = _md_root(fmu_dir / f"{name}.fmu")
    variables = _variables(root)
    by_index = {i + 1: sv for i, sv in enumerate(variables)}
    outputs = {i for i, sv in by_index.items() if sv.get("causality") == "output"}
    inputs = {i for i, sv in by_index.items() if sv.get("causality") == "input"}
    ms = root.find("ModelStructure")
    assert ms is not None
    out_node = ms.find("Outputs")
    assert out_node is not None
    unknowns = out_node.findall("Unknown")
    assert {int(u.get("index")) for u in unknowns} == outputs
    kind = _kind(name)
    for u in unknowns:
        assert "dependencies" in u.attrib, f"output {u.get('index')} without explicit dependencies"
        deps = {int(x) for x in u.get("dependencies").split()}
        if kind in ("plant", "reference"):
            assert deps == set()
        else:
            dep_names = {by_index[d].get("name") for d in deps}
            n = len([i for i in inputs if by_index[i].get("name").startswith("q[")])
            assert dep_names == {f"{s}[{j}]" for s in CONTROLLER_INPUTS for j in range(1, n + 1)}
            assert deps == inputs
            kinds = u.get("dependenciesKind").split()
            assert len(kinds) == len(deps)
    init = ms.find("InitialUnknowns")
    assert init is not None
    assert {int(u.get("index")) for u in init.findall("Unknown")} == outputs
    if kind == "plant":
        assert not inputs or all(by_index[i].get("name").startswith("tau[") for i in inputs)
    if kind == "reference":
        assert inputs == set()


@pytest.mark.parametrize("name", ALL_FMUS)
def test_requirements_shipped(fmu_dir: Path, name: str) -> None:
    with zipfile.ZipFile(fmu_dir / f"{name}.fmu") as zf:
        req = zf.read("resources/requirements.txt").decode()
        files = zf.namelist()
        vendored = json.loads(zf.read("resources/vargain_build.json"))["package"]
    pkgs = {
        re.split(r"[<>=!~ ;\[]", line.strip())[0].lower()
        for line in req.splitlines()
        if line.strip() and not line.startswith("#")
    }
    # exactly what the FMU imports with its default parameters: pinocchio for the
    # robot models (plants, and controllers whose default torque has g(q)); SOF-PD,
    # PD without gravity compensation (pd2) and the references need numpy only
    # (tests/vargain/test_foreign_hosts.py runs them on a host without pinocchio)
    numpy_only = name.startswith(("reference_", "sofpd")) or name == "pd2"
    assert pkgs == ({"numpy"} if numpy_only else {"numpy", "pin"})
    if name == "pd2":  # the optional requirement is named, as a comment
        assert "# pin>=3.0  -- only with gravity_compensation = true" in req
    # whole packages, vendored under the build's own package, that hold only what
    # FMUs run (test_fmu_contents.py checks the closure), never the host-only
    # orchestrator (CLI, build, front library)
    assert f"resources/{vendored}/vargain/fmi_adapter.py" in files
    assert f"resources/{vendored}/vargain/cli.py" not in files
    assert not any("/orchestrator/" in f for f in files)


# ---------------------------------------------------------------------- self-contained
_SUBPROCESS = textwrap.dedent(
    r"""
    import importlib, json, os, sys
    repo = os.path.realpath(sys.argv[1])
    fmu = sys.argv[2]
    package = sys.argv[3]
    inputs = json.loads(sys.argv[4])

    def under_repo(p):
        p = os.path.realpath(p or os.getcwd())
        # the checkout itself, but not a virtual environment that lives inside
        # it (CI creates .venv in the clone): third-party packages must stay
        if "site-packages" in p or "dist-packages" in p:
            return False
        return p == repo or p.startswith(repo + os.sep)

    sys.meta_path[:] = [f for f in sys.meta_path if "editable" not in repr(f).lower()]
    sys.path_hooks[:] = [h for h in sys.path_hooks if "editable" not in repr(h).lower()]
    sys.path[:] = [p for p in sys.path if not under_repo(p) and "editable" not in p.lower()]
    sys.path_importer_cache.clear()
    for m in list(sys.modules):
        if m.split(".")[0] in ("vargain", "plant_fmu", "controller_fmu", "orchestrator"):
            del sys.modules[m]
    importlib.invalidate_caches()
    import importlib.machinery
    import importlib.util

    OURS = ("vargain", "plant_fmu", "controller_fmu", "orchestrator")

    class HideInstalledCopies:
        # A non-editable install puts our packages in site-packages: hide
        # those, so that only a copy shipped in an FMU's resources/ can load.

        def find_spec(self, name, path=None, target=None):
            if path is None and name in OURS:
                paths = [p for p in sys.path if "site-packages" not in p
                         and "dist-packages" not in p]
                return importlib.machinery.PathFinder.find_spec(name, paths)
            return None

    class Deny:
        def find_spec(self, name, path=None, target=None):
            if path is None and name in OURS:
                raise ModuleNotFoundError(f"No module named {name!r} (hidden)")
            return None

    sys.meta_path[:0] = [HideInstalledCopies()]
    sys.meta_path.insert(1, Deny())
    for pkg in OURS:
        try:
            found = importlib.util.find_spec(pkg)
        except ModuleNotFoundError:
            found = None
        assert found is None, f"{pkg} still importable from the host"

    from fmpy import extract, read_model_description
    from fmpy.fmi2 import FMU2Slave

    md = read_model_description(fmu)
    unzipdir = os.path.realpath(extract(fmu))
    slave = FMU2Slave(guid=md.guid, unzipDirectory=unzipdir,
                      modelIdentifier=md.coSimulation.modelIdentifier, instanceName="iso")
    slave.instantiate()
    vr = {v.name: v.valueReference for v in md.modelVariables}
    slave.setupExperiment(startTime=0.0)
    slave.enterInitializationMode()
    slave.exitInitializationMode()
    outs = [v.name for v in md.modelVariables if v.causality == "output"]
    rows = []
    for k in range(10):
        if inputs:
            slave.setReal([vr[n] for n in inputs], [0.1 * (k + 1)] * len(inputs))
        rows.append(list(slave.getReal([vr[n] for n in outs])))
        slave.doStep(k * 0.0025, 0.0025)
    rows.append(list(slave.getReal([vr[n] for n in outs])))
    def loaded(name):  # the FMU's copy, under its vendored package's name
        (mod,) = [m for n, m in sys.modules.items()
                  if n.startswith("vargain_fmu_") and n.endswith("." + name)]
        return os.path.realpath(mod.__file__)

    file = loaded(package)
    ok = file.startswith(unzipdir + os.sep)
    assert ok, (file, unzipdir)
    vg = loaded("vargain")
    assert vg.startswith(unzipdir + os.sep), (vg, unzipdir)
    slave.terminate()
    slave.freeInstance()
    print(json.dumps({"file": file, "unzipdir": unzipdir, "rows": rows}))
    """
)


@pytest.mark.parametrize(
    ("name", "package", "inputs"),
    [
        ("plant_cicese2", "plant_fmu", ["tau[1]", "tau[2]"]),
        ("sofpd2", "controller_fmu", ["qd[1]", "qd[2]"]),
    ],
)
def test_fmu_is_self_contained(
    fmu_dir: Path, tmp_path: Path, name: str, package: str, inputs: list[str]
) -> None:
    import shutil

    dest = tmp_path / "isolated" / f"{name}.fmu"
    dest.parent.mkdir()
    shutil.copy2(fmu_dir / f"{name}.fmu", dest)
    script = tmp_path / "run_isolated.py"
    script.write_text(_SUBPROCESS)
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    proc = subprocess.run(
        [sys.executable, str(script), str(REPO), str(dest), package, json.dumps(inputs)],
        cwd=tmp_path,
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    result = json.loads(proc.stdout.strip().splitlines()[-1])
    assert not result["file"].startswith(str(REPO))
    assert len(result["rows"]) == 11
    assert all(all(x == x for x in row) for row in result["rows"])  # finite, not NaN
    if package == "plant_fmu":
        # torque applied: the arm moved
        assert result["rows"][-1] != result["rows"][0]
    else:
        # qd > 0, q = 0: positive torque on both joints
        assert all(t > 0 for t in result["rows"][0][:2])
