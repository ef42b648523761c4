"""SSP 1.0 export and loading (orchestrator.engine.ssp).

The schemas in ``tests/data/ssp/`` are the normative SSP 1.0 XSD files of the
Modelica Association Project SSP, as shipped by fmpy (``fmpy/ssp/schema``).
"""

from __future__ import annotations

import zipfile
from pathlib import Path

import numpy as np
import pytest

from orchestrator.engine.master import simulate
from orchestrator.engine.ssp import NS, load_ssp_as_spec
from orchestrator.studies.experiments import load_experiment
from orchestrator.studies.runs import system_spec
from orchestrator.studies.ssp_export import export_ssp
from vargain.errors import ConfigurationError

pytestmark = pytest.mark.fmu

SCHEMAS = Path(__file__).resolve().parents[2] / "data" / "ssp"


@pytest.fixture(scope="module")
def sofpd_ssp(fmu_dir: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    exp = load_experiment("sofpd-vs-pd")
    return export_ssp(exp, "sofpd", tmp_path_factory.mktemp("ssp") / "sofpd.ssp", fmu_dir)


@pytest.fixture(scope="module")
def regulation_pd_ssp(fmu_dir: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    exp = load_experiment("regulation")
    return export_ssp(exp, "pd", tmp_path_factory.mktemp("ssp") / "reg-pd.ssp", fmu_dir)


def _ssd(path: Path):
    from lxml import etree

    with zipfile.ZipFile(path) as zf:
        return etree.fromstring(zf.read("SystemStructure.ssd"))


def _rewrite(src: Path, dst: Path, edit=None, drop: str | None = None) -> Path:
    """Copy an .ssp, editing the .ssd text and/or dropping one member."""
    with zipfile.ZipFile(src) as zi, zipfile.ZipFile(dst, "w") as zo:
        for name in zi.namelist():
            if name == drop:
                continue
            data = zi.read(name)
            if name == "SystemStructure.ssd" and edit is not None:
                data = edit(data.decode()).encode()
            zo.writestr(name, data)
    return dst


# ---------------------------------------------------------------------- structure
@pytest.mark.parametrize("validator", ["lxml", "xmlschema"])
def test_ssd_and_ssv_validate_against_ssp10_schema(sofpd_ssp: Path, validator: str) -> None:
    with zipfile.ZipFile(sofpd_ssp) as zf:
        docs = {n: zf.read(n) for n in zf.namelist() if n.endswith((".ssd", ".ssv"))}
    assert "SystemStructure.ssd" in docs and "resources/plant.ssv" in docs
    for name, data in docs.items():
        xsd = (
            "SystemStructureDescription.xsd"
            if name.endswith(".ssd")
            else "SystemStructureParameterValues.xsd"
        )
        if validator == "lxml":
            from lxml import etree

            schema = etree.XMLSchema(file=str(SCHEMAS / xsd))
            assert schema.validate(etree.fromstring(data)), (name, schema.error_log)
        else:
            import xmlschema

            xmlschema.XMLSchema(str(SCHEMAS / xsd)).validate(data.decode())


def test_fmpy_reads_the_package(sofpd_ssp: Path) -> None:
    from fmpy.ssp.ssd import read_ssd

    ssd = read_ssd(str(sofpd_ssp), validate=True)  # fmpy validates .ssd and every .ssv
    assert [c.name for c in ssd.system.elements] == ["reference", "plant", "controller"]
    assert len(ssd.system.connections) == 10


def test_package_contents(sofpd_ssp: Path) -> None:
    root = _ssd(sofpd_ssp)
    with zipfile.ZipFile(sofpd_ssp) as zf:
        names = set(zf.namelist())
    comps = root.findall("ssd:System/ssd:Elements/ssd:Component", NS)
    for comp in comps:
        assert comp.get("source") in names
        assert comp.get("type") == "application/x-fmu-sharedlibrary"
    # every connector typed, every Real unit declared in ssd:Units
    units = {u.get("name") for u in root.findall("ssd:Units/ssc:Unit", NS)}
    connectors = root.findall(".//ssd:Connector", NS)
    assert connectors
    for c in connectors:
        typed = [t for t in c if t.tag.split("}")[0][1:] == NS["ssc"]]
        assert len(typed) == 1, c.get("name")
        if typed[0].tag.endswith("Real") and typed[0].get("unit"):
            assert typed[0].get("unit") in units
    q1 = root.find(
        "ssd:System/ssd:Elements/ssd:Component[@name='plant']/ssd:Connectors/"
        "ssd:Connector[@name='q[1]']",
        NS,
    )
    assert q1.get("kind") == "output"
    assert q1.find("ssc:Real", NS).get("unit") == "rad"
    conns = root.findall("ssd:System/ssd:Connections/ssd:Connection", NS)
    texts = {
        f"{c.get('startElement')}.{c.get('startConnector')} -> "
        f"{c.get('endElement')}.{c.get('endConnector')}"
        for c in conns
    }
    assert "controller.tau[2] -> plant.tau[2]" in texts and len(texts) == 10
    de = root.find("ssd:DefaultExperiment", NS)
    assert float(de.get("startTime")) == 0.0 and float(de.get("stopTime")) == 20.0
    ann = de.find("ssd:Annotations/ssc:Annotation", NS)
    assert ann.get("type") == "com.opensimulationplatform"
    fsa = ann.find("osp:Algorithm/osp:FixedStepAlgorithm", NS)
    assert float(fsa.get("baseStepSize")) == 0.0025
    # libcosim matches qualified names literally: the prefixes must be exactly these
    text = zipfile.ZipFile(sofpd_ssp).read("SystemStructure.ssd").decode()
    assert "<osp:Algorithm>" in text and "<osp:FixedStepAlgorithm " in text


def test_parameter_sets_carry_typed_values(regulation_pd_ssp: Path) -> None:
    from lxml import etree

    with zipfile.ZipFile(regulation_pd_ssp) as zf:
        ps = etree.fromstring(zf.read("resources/controller.ssv"))
        plant = etree.fromstring(zf.read("resources/plant.ssv"))
    robot = ps.find("ssv:Parameters/ssv:Parameter[@name='robot']/ssv:String", NS)
    assert robot.get("value") == "rotradi3"
    grav = ps.find("ssv:Parameters/ssv:Parameter[@name='gravity_compensation']/ssv:Boolean", NS)
    assert grav.get("value") == "true"
    assert plant.find("ssv:Parameters/ssv:Parameter[@name='friction']/ssv:Boolean", NS) is not None
    binding = _ssd(regulation_pd_ssp).find(
        "ssd:System/ssd:Elements/ssd:Component[@name='controller']/ssd:ParameterBindings/"
        "ssd:ParameterBinding",
        NS,
    )
    assert binding.get("source") == "resources/controller.ssv"


# ---------------------------------------------------------------------- load
def test_load_round_trip_runs_identically(fmu_dir: Path, regulation_pd_ssp: Path) -> None:
    exp = load_experiment("regulation")
    direct = system_spec(exp, "pd", fmu_dir)
    loaded = load_ssp_as_spec(regulation_pd_ssp)
    spec, stop, h = loaded
    assert (stop, h) == (10.0, 0.0025)
    assert spec.step_size == 0.0025 and spec.mode == "sampled"
    assert spec.connections == direct.connections
    assert spec.record == direct.record
    for a, b in zip(spec.components, direct.components, strict=True):
        assert a.name == b.name and a.parameters == b.parameters
    r1 = simulate(spec, 0.25)
    r2 = simulate(direct, 0.25)
    assert r1.names == r2.names
    np.testing.assert_array_equal(r1.values, r2.values)


def test_load_mode_override(regulation_pd_ssp: Path) -> None:
    assert load_ssp_as_spec(regulation_pd_ssp, mode="jacobi").spec.mode == "jacobi"


def test_missing_fmu_names_the_component(sofpd_ssp: Path, tmp_path: Path) -> None:
    bad = _rewrite(sofpd_ssp, tmp_path / "bad.ssp", drop="resources/plant.fmu")
    with pytest.raises(ConfigurationError, match=r"component 'plant'.*resources/plant.fmu"):
        load_ssp_as_spec(bad)


def test_untyped_connector_names_the_connector(sofpd_ssp: Path, tmp_path: Path) -> None:
    def edit(text: str) -> str:
        old = '<ssd:Connector name="tau[1]" kind="input">\n            <ssc:Real unit="N.m"/>\n'
        assert old in text
        return text.replace(old, '<ssd:Connector name="tau[1]" kind="input">\n', 1)

    bad = _rewrite(sofpd_ssp, tmp_path / "bad.ssp", edit)
    with pytest.raises(ConfigurationError, match=r"connector plant\.tau\[1\] has no type"):
        load_ssp_as_spec(bad)


def test_unknown_connector_in_connection(sofpd_ssp: Path, tmp_path: Path) -> None:
    def edit(text: str) -> str:
        old = 'endElement="plant" endConnector="tau[2]"'
        assert old in text
        return text.replace(old, 'endElement="plant" endConnector="torque[2]"')

    bad = _rewrite(sofpd_ssp, tmp_path / "bad.ssp", edit)
    with pytest.raises(
        ConfigurationError, match=r"connection controller\.tau\[2\] -> plant\.torque\[2\]"
    ):
        load_ssp_as_spec(bad)


def test_unknown_element_and_wrong_type(sofpd_ssp: Path, tmp_path: Path) -> None:
    def edit(text: str) -> str:
        text = text.replace(
            'endElement="plant" endConnector="tau[1]"', 'endElement="robot" endConnector="tau[1]"'
        )
        return text.replace(
            '<ssd:Connector name="q[2]" kind="output">\n            <ssc:Real unit="rad"/>',
            '<ssd:Connector name="q[2]" kind="output">\n            <ssc:Integer/>',
            1,
        )

    bad = _rewrite(sofpd_ssp, tmp_path / "bad.ssp", edit)
    with pytest.raises(ConfigurationError) as info:
        load_ssp_as_spec(bad)
    msg = str(info.value)
    assert "unknown end element 'robot'" in msg
    assert (
        "connector reference.q[2]" not in msg and "ssc:Integer but the FMU variable is Real" in msg
    )


def test_schema_violation_and_not_a_zip(sofpd_ssp: Path, tmp_path: Path) -> None:
    bad = _rewrite(
        sofpd_ssp, tmp_path / "bad.ssp", lambda t: t.replace('version="1.0"', 'version="2"', 1)
    )
    with pytest.raises(ConfigurationError, match="does not validate"):
        load_ssp_as_spec(bad)
    junk = tmp_path / "junk.ssp"
    junk.write_text("not a zip")
    with pytest.raises(ConfigurationError, match="not an SSP archive"):
        load_ssp_as_spec(junk)
    with pytest.raises(ConfigurationError, match="does not exist"):
        load_ssp_as_spec(tmp_path / "missing.ssp")


# ---------------------------------------------------------------------- CLI
def test_cli_export(fmu_dir: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from orchestrator.cli import main

    out = tmp_path / "pd.ssp"
    rc = main(
        [
            "export-ssp",
            "sofpd-vs-pd",
            "--out",
            str(out),
            "--controller",
            "pd",
            "--fmus",
            str(fmu_dir),
        ]
    )
    assert rc == 0 and out.is_file()
    assert load_ssp_as_spec(out).spec.components[2].fmu.name == "controller.fmu"
    rc = main(["export-ssp", "sofpd-vs-pd", "--out", str(out), "--fmus", str(fmu_dir)])
    assert rc == 2
    assert "--controller" in capsys.readouterr().err
    rc = main(
        [
            "export-ssp",
            "sofpd-vs-pd",
            "--out",
            str(out),
            "--controller",
            "pdx",
            "--fmus",
            str(fmu_dir),
        ]
    )
    assert rc == 2
