"""System Structure Packages (SSP 1.0): write a system as an ``.ssp``, read one back.

:func:`write_ssp` writes a system as an SSP 1.0 archive (for one controller run
of an experiment: :func:`orchestrator.studies.ssp_export.export_ssp`)::

    SystemStructure.ssd            the system (validates against SSP 1.0 XSD)
    resources/reference.fmu        the three FMUs, as built
    resources/plant.fmu
    resources/controller.fmu
    resources/<component>.ssv      one parameter set per component

The ``.ssd`` has

* one ``ssd:Component`` per FMU with a typed ``ssd:Connector`` for every
  input, output and bound parameter (``<ssc:Real unit="rad"/>``,
  ``<ssc:Boolean/>``, ``<ssc:String/>``, ``<ssc:Integer/>``), the units
  being declared once in ``ssd:Units``;
* the connections (``startElement``/``startConnector`` →
  ``endElement``/``endConnector``);
* an ``ssd:ParameterBinding`` per component referencing its ``.ssv``;
* ``ssd:DefaultExperiment`` with ``startTime``/``stopTime`` and the
  Open Simulation Platform annotation that libcosim reads for its fixed
  step (the element path libcosim's SSP parser looks for, prefix included,
  because it matches qualified names literally)::

      <ssd:DefaultExperiment startTime="0" stopTime="20">
        <ssd:Annotations>
          <ssc:Annotation type="com.opensimulationplatform">
            <osp:Algorithm>
              <osp:FixedStepAlgorithm baseStepSize="0.0025"/>
            </osp:Algorithm>
          </ssc:Annotation>
        </ssd:Annotations>
      </ssd:DefaultExperiment>

* a vargain annotation (``type="org.vargain.experiment"``) on the top level
  naming the experiment, the run, the robot, the step size and the stepping
  mode, so that :func:`load_ssp_as_spec` can run the package as the
  experiment it came from.

:func:`load_ssp_as_spec` reads any such package (validating the ``.ssd``
against the SSP 1.0 schema shipped with fmpy), extracts the FMUs and returns
a :class:`~orchestrator.engine.master.SystemSpec` for our own master.
"""

from __future__ import annotations

import math
import tempfile
import zipfile
from collections.abc import Iterable
from pathlib import Path
from typing import Any, NamedTuple

from orchestrator.engine.master import Component, Connection, SystemSpec
from vargain.errors import ConfigurationError

NS = {
    "ssd": "http://ssp-standard.org/SSP1/SystemStructureDescription",
    "ssc": "http://ssp-standard.org/SSP1/SystemStructureCommon",
    "ssv": "http://ssp-standard.org/SSP1/SystemStructureParameterValues",
    "osp": "http://opensimulationplatform.com/SSP/OSPAnnotations",
    "vg": "https://vargain.invalid/SSP/experiment",
}
OSP_ANNOTATION = "com.opensimulationplatform"
VARGAIN_ANNOTATION = "org.vargain.experiment"
SSD_NAME = "SystemStructure.ssd"
_TYPES = ("Real", "Integer", "Boolean", "String", "Enumeration", "Binary")


def schema_dir() -> Path:
    """Folder of the SSP 1.0 XML schemas (the normative MAP SSP files shipped with fmpy)."""
    import fmpy.ssp

    return Path(fmpy.ssp.__file__).resolve().parent / "schema"


def validate_xml(root: Any, schema_file: str, *, what: str, directory: Path | None = None) -> None:
    """Validate an lxml element against one SSP schema file.

    Raises
    ------
    ConfigurationError
        Listing every schema violation with its line.
    """
    from lxml import etree

    schema = etree.XMLSchema(file=str((directory or schema_dir()) / schema_file))
    if not schema.validate(root):
        errors = "; ".join(f"line {e.line}: {e.message}" for e in schema.error_log)
        raise ConfigurationError(f"{what} does not validate against {schema_file}: {errors}")


def _q(prefix: str, tag: str) -> str:
    return f"{{{NS[prefix]}}}{tag}"


def _fmt(value: float) -> str:
    return repr(float(value))


def _ssp_type(var: Any) -> str:
    return "Integer" if var.type == "Enumeration" else var.type


# ---------------------------------------------------------------------- export
def _units_of(mds: Iterable[Any]) -> dict[str, dict[str, Any]]:
    units: dict[str, dict[str, Any]] = {}
    for md in mds:
        for u in md.unitDefinitions:
            bu = u.baseUnit
            attrs: dict[str, Any] = {}
            if bu is not None:
                for k in ("kg", "m", "s", "A", "K", "mol", "cd", "rad"):
                    v = getattr(bu, k, 0)
                    if v:
                        attrs[k] = int(v)
                if getattr(bu, "factor", 1.0) != 1.0:
                    attrs["factor"] = float(bu.factor)
                if getattr(bu, "offset", 0.0) != 0.0:
                    attrs["offset"] = float(bu.offset)
            units[u.name] = attrs
    return units


def _type_element(parent: Any, var: Any, ns: str = "ssc") -> Any:
    from lxml import etree

    el = etree.SubElement(parent, _q(ns, _ssp_type(var)))
    if var.type == "Real" and var.unit:
        el.set("unit", var.unit)
    return el


def _parameter_set(name: str, values: dict[str, Any], variables: dict[str, Any]) -> Any:
    from lxml import etree

    root = etree.Element(_q("ssv", "ParameterSet"), nsmap={"ssv": NS["ssv"]})
    root.set("version", "1.0")
    root.set("name", name)
    params = etree.SubElement(root, _q("ssv", "Parameters"))
    for pname, value in values.items():
        var = variables[pname]
        p = etree.SubElement(params, _q("ssv", "Parameter"), name=pname)
        t = _ssp_type(var)
        el = etree.SubElement(p, _q("ssv", t))
        if t == "Real":
            el.set("value", _fmt(value))
            if var.unit:
                el.set("unit", var.unit)
        elif t == "Integer":
            el.set("value", str(int(value)))
        elif t == "Boolean":
            el.set("value", "true" if value else "false")
        else:
            el.set("value", str(value))
    return root


def build_ssd(
    spec: SystemSpec,
    *,
    name: str,
    stop_time: float,
    start_time: float = 0.0,
    sources: dict[str, str] | None = None,
    metadata: dict[str, str] | None = None,
) -> tuple[Any, dict[str, Any]]:
    """The SSD tree of a system and its parameter sets.

    Parameters
    ----------
    spec : SystemSpec
        Components (FMU paths and parameter values) and connections.
    name : str
        Name of the system structure.
    stop_time, start_time : float
        DefaultExperiment, s.
    sources : dict, optional
        Component name -> FMU path inside the archive
        (default ``resources/<component>.fmu``).
    metadata : dict, optional
        Attributes of the vargain annotation (experiment, run, mode, ...).

    Returns
    -------
    ssd : lxml element
    parameter_sets : dict
        ``resources/<component>.ssv`` -> ssv:ParameterSet element.
    """
    from fmpy import read_model_description
    from lxml import etree

    sources = sources or {c.name: f"resources/{c.name}.fmu" for c in spec.components}
    mds = {c.name: read_model_description(str(c.fmu), validate=False) for c in spec.components}
    root = etree.Element(
        _q("ssd", "SystemStructureDescription"),
        nsmap={k: NS[k] for k in ("ssd", "ssc", "ssv", "osp")},
    )
    root.set("version", "1.0")
    root.set("name", name)
    root.set("generationTool", "vargain export-ssp")
    system = etree.SubElement(root, _q("ssd", "System"), name=name)
    elements = etree.SubElement(system, _q("ssd", "Elements"))
    parameter_sets: dict[str, Any] = {}
    for comp in spec.components:
        md = mds[comp.name]
        variables = {v.name: v for v in md.modelVariables}
        unknown = sorted(set(comp.parameters) - set(variables))
        if unknown:
            raise ConfigurationError(
                f"component {comp.name}: unknown parameter(s) {', '.join(unknown)}"
            )
        el = etree.SubElement(
            elements,
            _q("ssd", "Component"),
            name=comp.name,
            type="application/x-fmu-sharedlibrary",
            source=sources[comp.name],
        )
        connectors = etree.SubElement(el, _q("ssd", "Connectors"))
        for v in md.modelVariables:
            if v.causality in ("input", "output") or v.name in comp.parameters:
                kind = v.causality if v.causality in ("input", "output") else "parameter"
                c = etree.SubElement(connectors, _q("ssd", "Connector"), name=v.name, kind=kind)
                _type_element(c, v)
        if comp.parameters:
            ssv_path = f"resources/{comp.name}.ssv"
            parameter_sets[ssv_path] = _parameter_set(comp.name, comp.parameters, variables)
            bindings = etree.SubElement(el, _q("ssd", "ParameterBindings"))
            etree.SubElement(
                bindings,
                _q("ssd", "ParameterBinding"),
                type="application/x-ssp-parameter-set",
                source=ssv_path,
            )
    connections = etree.SubElement(system, _q("ssd", "Connections"))
    for c in spec.connections:
        etree.SubElement(
            connections,
            _q("ssd", "Connection"),
            startElement=c.src,
            startConnector=c.src_var,
            endElement=c.dst,
            endConnector=c.dst_var,
        )
    units = _units_of(mds.values())
    if units:
        units_el = etree.SubElement(root, _q("ssd", "Units"))
        for uname, attrs in sorted(units.items()):
            u = etree.SubElement(units_el, _q("ssc", "Unit"), name=uname)
            etree.SubElement(u, _q("ssc", "BaseUnit"), {k: str(v) for k, v in attrs.items()})
    de = etree.SubElement(
        root, _q("ssd", "DefaultExperiment"), startTime=_fmt(start_time), stopTime=_fmt(stop_time)
    )
    annotations = etree.SubElement(de, _q("ssd", "Annotations"))
    osp = etree.SubElement(annotations, _q("ssc", "Annotation"), type=OSP_ANNOTATION)
    algorithm = etree.SubElement(osp, _q("osp", "Algorithm"))
    etree.SubElement(algorithm, _q("osp", "FixedStepAlgorithm"), baseStepSize=_fmt(spec.step_size))
    meta = {"step_size": _fmt(spec.step_size), "mode": spec.mode}
    meta.update(metadata or {})
    if spec.record:
        meta["record"] = " ".join(spec.record)
    top = etree.SubElement(root, _q("ssd", "Annotations"))
    vg = etree.SubElement(top, _q("ssc", "Annotation"), type=VARGAIN_ANNOTATION)
    etree.SubElement(vg, _q("vg", "Experiment"), nsmap={"vg": NS["vg"]}, attrib=meta)
    return root, parameter_sets


def write_ssp(
    spec: SystemSpec,
    out_file: Path | str,
    *,
    name: str,
    stop_time: float,
    metadata: dict[str, str] | None = None,
) -> Path:
    """Write a system as an SSP 1.0 archive (validated against the SSP XSDs).

    Parameters
    ----------
    spec : SystemSpec
        The system: its FMUs go into ``resources/``, its parameters into one
        ``.ssv`` per component.
    out_file : path
        The ``.ssp`` file to write (parent folders are created; written to a
        ``.part`` file and renamed into place).
    name : str
        System name.
    stop_time : float
        DefaultExperiment stop time, s.
    metadata : dict, optional
        ``vargain`` annotation entries (experiment, run, robot).

    Returns
    -------
    Path
        ``out_file``.

    Raises
    ------
    ConfigurationError
        An ``.ssd`` or ``.ssv`` that would not validate.
    """
    from lxml import etree

    root, parameter_sets = build_ssd(
        spec, name=name, stop_time=float(stop_time), metadata=metadata or {}
    )
    validate_xml(root, "SystemStructureDescription.xsd", what=SSD_NAME)
    for path, ps in parameter_sets.items():
        validate_xml(ps, "SystemStructureParameterValues.xsd", what=path)
    out = Path(out_file)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(out.name + ".part")
    with zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED) as zf:
        zf.writestr(
            SSD_NAME,
            etree.tostring(root, pretty_print=True, xml_declaration=True, encoding="UTF-8"),
        )
        for comp in spec.components:
            zf.write(comp.fmu, f"resources/{comp.name}.fmu")
        for path, ps in parameter_sets.items():
            zf.writestr(
                path, etree.tostring(ps, pretty_print=True, xml_declaration=True, encoding="UTF-8")
            )
    tmp.replace(out)
    return out


# ---------------------------------------------------------------------- load
class LoadedSsp(NamedTuple):
    """What :func:`load_ssp_as_spec` returns."""

    spec: SystemSpec
    stop_time: float
    step_size: float


def _typed_value(el: Any, where: str) -> Any:
    t = el.tag.split("}")[-1]
    raw = el.get("value")
    if raw is None:
        raise ConfigurationError(f"{where}: ssv:{t} has no value")
    try:
        if t == "Real":
            return float(raw)
        if t in ("Integer", "Enumeration"):
            return int(raw)
        if t == "Boolean":
            if raw not in ("true", "false", "1", "0"):
                raise ValueError(raw)
            return raw in ("true", "1")
        if t == "String":
            return raw
    except ValueError:
        raise ConfigurationError(f"{where}: invalid {t} value {raw!r}") from None
    raise ConfigurationError(f"{where}: unsupported parameter type ssv:{t}")


def _read_parameter_set(ps: Any, where: str) -> dict[str, Any]:
    values: dict[str, Any] = {}
    for p in ps.findall("ssv:Parameters/ssv:Parameter", NS):
        pname = p.get("name")
        typed = [c for c in p if isinstance(c.tag, str)]
        if not typed:
            raise ConfigurationError(f"{where}: parameter {pname!r} has no type element")
        values[pname] = _typed_value(typed[0], f"{where}: parameter {pname!r}")
    return values


def _osp_step(de: Any) -> float | None:
    if de is None:
        return None
    for ann in de.findall("ssd:Annotations/ssc:Annotation", NS):
        if ann.get("type") == OSP_ANNOTATION:
            fsa = ann.find("osp:Algorithm/osp:FixedStepAlgorithm", NS)
            if fsa is not None and fsa.get("baseStepSize") is not None:
                return float(fsa.get("baseStepSize"))
    return None


def load_ssp_as_spec(
    path: Path | str,
    *,
    mode: str | None = None,
    step_size: float | None = None,
    extract_dir: Path | str | None = None,
    validate: bool = True,
) -> LoadedSsp:
    """Read an SSP 1.0 archive as a system our master can run.

    Parameters
    ----------
    path : path
        The ``.ssp`` file.
    mode : str, optional
        Stepping mode; default the vargain annotation's, else ``"sampled"``.
    step_size : float, optional
        Communication step, s; default the OSP ``FixedStepAlgorithm``
        annotation's, else the vargain annotation's.
    extract_dir : path, optional
        Where the FMUs are extracted (default: a new temporary folder, left
        in place because the returned spec points into it).
    validate : bool
        Validate the ``.ssd`` (and every ``.ssv``) against the SSP 1.0 schema.

    Returns
    -------
    LoadedSsp
        ``(spec, stop_time, step_size)``.  ``spec.record`` is the vargain
        annotation's list when present, else every unconnected Real output
        connector (e.g. the gains ``kp``/``kv``).

    Raises
    ------
    ConfigurationError
        Not an SSP archive, schema violations, a component whose FMU is not in
        the archive, a connector without type or whose type or causality does
        not match its FMU variable, a connection naming an unknown element or
        connector, a parameter that is no connector, no step size or no stop
        time.  Each message names the offending element.
    """
    from fmpy import read_model_description
    from lxml import etree

    path = Path(path)
    if not path.is_file():
        raise ConfigurationError(f"SSP file {path} does not exist")
    if not zipfile.is_zipfile(path):
        raise ConfigurationError(f"{path} is not an SSP archive (not a zip file)")
    with zipfile.ZipFile(path) as zf:
        names = set(zf.namelist())
        if SSD_NAME not in names:
            raise ConfigurationError(f"{path}: no {SSD_NAME} in the archive")
        try:
            root = etree.fromstring(zf.read(SSD_NAME))
        except etree.XMLSyntaxError as exc:
            raise ConfigurationError(f"{path}: {SSD_NAME} is not well-formed XML: {exc}") from None
        if validate:
            validate_xml(root, "SystemStructureDescription.xsd", what=f"{path}: {SSD_NAME}")
        system = root.find("ssd:System", NS)
        if system is not None and system.find("ssd:Elements/ssd:System", NS) is not None:
            raise ConfigurationError(f"{path}: nested ssd:System elements are not supported")
        out_dir = (
            Path(extract_dir) if extract_dir else Path(tempfile.mkdtemp(prefix="vargain_ssp_"))
        )
        out_dir.mkdir(parents=True, exist_ok=True)
        problems: list[str] = []
        components: list[Component] = []
        connectors: dict[str, dict[str, tuple[str, str]]] = {}
        for el in system.findall("ssd:Elements/ssd:Component", NS):
            cname = el.get("name")
            source = el.get("source", "")
            where = f"component {cname!r}"
            ctype = el.get("type", "application/x-fmu-sharedlibrary")
            if ctype != "application/x-fmu-sharedlibrary":
                problems.append(f"{where}: type {ctype!r} is not an FMU")
                continue
            member = source[2:] if source.startswith("./") else source
            if member not in names:
                problems.append(f"{where}: FMU {source!r} is not in the archive")
                continue
            fmu_path = out_dir / member
            fmu_path.parent.mkdir(parents=True, exist_ok=True)
            fmu_path.write_bytes(zf.read(member))
            try:
                md = read_model_description(str(fmu_path), validate=False)
            except Exception as exc:  # noqa: BLE001 - any error of a user-supplied FMU
                problems.append(f"{where}: cannot read {source}: {exc}")
                continue
            variables = {v.name: v for v in md.modelVariables}
            conns: dict[str, tuple[str, str]] = {}
            for c in el.findall("ssd:Connectors/ssd:Connector", NS):
                name, kind = c.get("name"), c.get("kind")
                cw = f"connector {cname}.{name}"
                typed = [
                    t.tag.split("}")[-1]
                    for t in c
                    if isinstance(t.tag, str) and t.tag.split("}")[-1] in _TYPES
                ]
                if not typed:
                    problems.append(f'{cw} has no type (e.g. <ssc:Real unit="rad"/>)')
                    continue
                var = variables.get(name)
                if var is None:
                    problems.append(f"{cw}: {source} has no variable {name!r}")
                    continue
                if typed[0] != _ssp_type(var):
                    problems.append(f"{cw}: type ssc:{typed[0]} but the FMU variable is {var.type}")
                want = var.causality if var.causality in ("input", "output") else "parameter"
                if kind != want and not (kind == "inout" and want in ("input", "output")):
                    problems.append(f"{cw}: kind {kind!r} but the FMU variable is {var.causality}")
                conns[name] = (kind, typed[0])
            connectors[cname] = conns
            params: dict[str, Any] = {}
            for b in el.findall("ssd:ParameterBindings/ssd:ParameterBinding", NS):
                bw = f"{where}: parameter binding"
                src = b.get("source")
                if src is not None:
                    src_member = src[2:] if src.startswith("./") else src
                    if src_member not in names:
                        problems.append(f"{bw}: {src!r} is not in the archive")
                        continue
                    ps = etree.fromstring(zf.read(src_member))
                    if validate:
                        try:
                            validate_xml(ps, "SystemStructureParameterValues.xsd", what=src)
                        except ConfigurationError as exc:
                            problems.append(f"{bw}: {exc}")
                            continue
                    sets = [ps]
                else:
                    sets = b.findall("ssd:ParameterValues/ssv:ParameterSet", NS)
                prefix = b.get("prefix", "")
                for ps in sets:
                    try:
                        values = _read_parameter_set(ps, bw)
                    except ConfigurationError as exc:
                        problems.append(str(exc))
                        continue
                    for pname, value in values.items():
                        vname = (
                            pname[len(prefix) :] if prefix and pname.startswith(prefix) else pname
                        )
                        if vname not in conns:
                            problems.append(
                                f"{bw}: parameter {pname!r} matches no connector of {cname}"
                            )
                            continue
                        params[vname] = value
            components.append(Component(cname, fmu_path, params, guid=md.guid))
        connections: list[Connection] = []
        connected_outputs: set[tuple[str, str]] = set()
        for c in system.findall("ssd:Connections/ssd:Connection", NS):
            se, sc = c.get("startElement"), c.get("startConnector")
            ee, ec = c.get("endElement"), c.get("endConnector")
            text = f"connection {se}.{sc} -> {ee}.{ec}"
            bad = False
            for elem, conn, role in ((se, sc, "start"), (ee, ec, "end")):
                if elem is None:
                    problems.append(f"{text}: connections to system connectors are not supported")
                    bad = True
                elif elem not in connectors:
                    problems.append(f"{text}: unknown {role} element {elem!r}")
                    bad = True
                elif conn not in connectors[elem]:
                    problems.append(f"{text}: {elem} has no connector {conn!r}")
                    bad = True
            if (
                c.find("ssc:LinearTransformation", NS) is not None
                or c.find("ssd:LinearTransformation", NS) is not None
            ):
                problems.append(f"{text}: transformations are not supported")
                bad = True
            if not bad:
                connections.append(Connection(se, sc, ee, ec))
                connected_outputs.add((se, sc))
    de = root.find("ssd:DefaultExperiment", NS)
    meta_el = root.find(
        "ssd:Annotations/ssc:Annotation[@type='org.vargain.experiment']/vg:Experiment", NS
    )
    meta = dict(meta_el.attrib) if meta_el is not None else {}
    h = step_size or _osp_step(de) or (float(meta["step_size"]) if "step_size" in meta else None)
    if h is None:
        problems.append(
            "ssd:DefaultExperiment: no step size (add the com.opensimulationplatform "
            "osp:FixedStepAlgorithm annotation or pass step_size)"
        )
    start = float(de.get("startTime", 0.0)) if de is not None else 0.0
    stop_raw = de.get("stopTime") if de is not None else None
    if stop_raw is None:
        problems.append("ssd:DefaultExperiment: no stopTime")
    elif start != 0.0:
        problems.append(f"ssd:DefaultExperiment: startTime must be 0; got {start}")
    if problems:
        raise ConfigurationError(f"{path} cannot run:\n  - " + "\n  - ".join(problems))
    if "record" in meta:
        record = tuple(meta["record"].split())
        for rec in record:
            cname, _, name = rec.partition(".")
            if name not in connectors.get(cname, {}):
                raise ConfigurationError(
                    f"{path}: vargain annotation records {rec!r}, which is no connector"
                )
    else:
        record = tuple(
            f"{cname}.{name}"
            for cname, conns in connectors.items()
            for name, (kind, typ) in conns.items()
            if kind == "output" and typ == "Real" and (cname, name) not in connected_outputs
        )
    stop = float(stop_raw)  # type: ignore[arg-type]
    assert h is not None
    if not (math.isfinite(stop) and stop > 0):
        raise ConfigurationError(f"ssd:DefaultExperiment: stopTime must be > 0; got {stop_raw}")
    spec = SystemSpec(
        components=tuple(components),
        connections=tuple(connections),
        step_size=float(h),
        mode=mode or meta.get("mode", "sampled"),
        record=record,
    )
    return LoadedSsp(spec, stop, float(h))
