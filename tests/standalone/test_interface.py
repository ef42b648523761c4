"""A standalone FMU has its pythonfmu twin's interface and passes fmpy's checks."""

from __future__ import annotations

import zipfile
from pathlib import Path
from xml.etree import ElementTree as ET

import fmpy
import numpy as np
import pytest
from fmpy.validation import validate_fmu

from orchestrator.fmu_build.standalone import standalone_names

pytestmark = pytest.mark.fmu

NAMES = standalone_names()


def _xml(path: Path) -> ET.Element:
    with zipfile.ZipFile(path) as zf:
        return ET.fromstring(zf.read("modelDescription.xml"))


def _variables(root: ET.Element) -> list[tuple]:
    rows = []
    for sv in root.iter("ScalarVariable"):
        typ = sv[0]
        rows.append((dict(sv.attrib), typ.tag, dict(typ.attrib)))
    return rows


def _structure(root: ET.Element) -> list[dict]:
    ms = root.find("ModelStructure")
    return [dict(u.attrib) for u in ms.iter("Unknown")]


@pytest.mark.parametrize("name", NAMES)
def test_the_interface_is_the_twins(name: str, fmu_dir: Path, standalone_dir: Path) -> None:
    twin, alone = _xml(fmu_dir / f"{name}.fmu"), _xml(standalone_dir / f"{name}.fmu")
    # every variable: name, value reference, causality, variability, description,
    # type, unit, start value
    assert _variables(alone) == _variables(twin)
    assert _structure(alone) == _structure(twin)
    for tag in ("DefaultExperiment", "LogCategories", "UnitDefinitions"):
        a, b = alone.find(tag), twin.find(tag)
        assert (a is None) == (b is None)
        if a is not None:
            assert ET.tostring(a) == ET.tostring(b), tag
    for attr in ("modelName", "variableNamingConvention", "fmiVersion"):
        assert alone.get(attr) == twin.get(attr)
    assert alone.get("guid") != twin.get("guid")
    cs_a, cs_t = alone.find("CoSimulation"), twin.find("CoSimulation")
    assert cs_a.get("modelIdentifier") == cs_t.get("modelIdentifier")
    assert cs_a.get("needsExecutionTool") == "false"
    assert cs_a.get("canGetAndSetFMUstate") == cs_a.get("canSerializeFMUstate") == "true"
    for attr in ("canHandleVariableCommunicationStepSize", "canInterpolateInputs"):
        assert cs_a.get(attr) == cs_t.get(attr)
    with zipfile.ZipFile(standalone_dir / f"{name}.fmu") as zf:
        members = set(zf.namelist())
    assert f"binaries/linux64/{cs_a.get('modelIdentifier')}.so" in members
    if name.startswith("plant_"):  # C++ with pinocchio: the compiled core is shipped, no sources
        assert cs_a.find("SourceFiles") is None
        assert any(m.startswith("binaries/linux64/plant_core.") for m in members)
    else:
        sources = [f.get("name") for f in cs_a.find("SourceFiles")]
        assert "fmi2_shell.c" in sources and "vg_vars.c" in sources
        assert all(f"sources/{s}" in members for s in sources)
    assert not any("python" in m.lower() for m in members)
    assert "Host: Python" not in alone.get("description")


@pytest.mark.parametrize("name", NAMES)
def test_fmpy_validates_and_simulates_with_its_defaults(name: str, standalone_dir: Path) -> None:
    path = standalone_dir / f"{name}.fmu"
    assert validate_fmu(str(path)) == []
    result = fmpy.simulate_fmu(str(path))
    md = fmpy.read_model_description(str(path))
    assert result["time"][-1] == pytest.approx(float(md.defaultExperiment.stopTime))
    for column in result.dtype.names:
        assert np.all(np.isfinite(result[column])), column
