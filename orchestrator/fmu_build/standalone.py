"""Build the standalone FMUs: compiled C, no Python in the host (``vargain build``).

Each standalone FMU is the twin of a pythonfmu FMU of :mod:`orchestrator.fmu_build.fmus`
with the same interface by construction: its ``modelDescription.xml`` is
generated *from the twin's* (the adapter class instantiated here, as pythonfmu's
builder does, and its ``to_xml``), with a GUID of its own,
``needsExecutionTool="false"`` and the C sources listed in ``<SourceFiles>``.
The C variable table (``vg_vars.c``, ``vg_vars.h``) is generated from that same
XML, so names, value references, types and start values cannot drift.

An FMU is compiled from (all shipped flat in ``sources/``):

* ``vargain/fmi2/fmi2_shell.c`` and ``vg_check.c`` -- the one FMI 2.0 shell;
* ``vargain/fmi2/models/<model>.c`` -- the thin model (parameters onto a core);
* the compiled cores it maps onto (``controller_fmu/laws/native/``,
  ``reference_fmu/native/``) -- the same sources the pythonfmu FMUs ship;
* generated: ``vg_vars.c``/``vg_vars.h`` and, for laws with g(q),
  ``vg_robots.h`` (each robot's joint placements, axes, masses and centres of
  mass, read from its URDF through pinocchio at build time).

The binary is ``binaries/linux64/<modelIdentifier>.so`` (gcc ``-O2 -fPIC
-shared -fvisibility=hidden -ffp-contract=off``, only the ``fmi2*`` symbols
exported, linked against libc and libm only).  ``resources/vargain_standalone.json``
records the source hash, so stale FMUs are rebuilt.  The FMUs go to
``<fmu_dir>/standalone/<name>.fmu`` (:data:`SUBDIR`).
"""

from __future__ import annotations

import hashlib
import importlib
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
import uuid
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any
from xml.etree.ElementTree import Element, SubElement, tostring

import orchestrator.fmu_build.native as native
from orchestrator.fmu_build.fmus import FmuSpec, model_identifier, source_hash, spec_by_name

#: Folder of the standalone FMUs inside an FMU folder (``fmus/standalone/``).
SUBDIR = "standalone"

ROOT = Path(__file__).resolve().parents[2]
SHELL_DIR = ROOT / "vargain" / "fmi2"
MODELS_DIR = SHELL_DIR / "models"
LAWS_NATIVE = ROOT / "controller_fmu" / "laws" / "native"
REFERENCE_NATIVE = ROOT / "reference_fmu" / "native"
PLANT_NATIVE = ROOT / "plant_fmu" / "native"

#: gcc flags of the binary (no FMA contraction, no fast math: the cores' results
#: are those of their Python twins to rounding).
CFLAGS = (
    "-O2",
    "-fPIC",
    "-shared",
    "-fvisibility=hidden",
    "-ffp-contract=off",
    "-fno-fast-math",
    "-std=gnu99",
    "-Wall",
    "-Wl,--no-undefined",
)

_LAW_FILES = (MODELS_DIR / "law_model.h", LAWS_NATIVE / "laws_core.c", LAWS_NATIVE / "laws_core.h")


@dataclass(frozen=True)
class StandaloneModel:
    """How one standalone FMU is made: its model file, the cores, extra defines."""

    model: Path
    files: tuple[Path, ...]
    defines: tuple[str, ...] = ()
    robots: bool = False
    #: the robot of a plant FMU: linked against the compiled plant core (C++ with
    #: pinocchio, compiled once into the native cache), which the FMU ships in
    #: binaries/; a plant carries no sources/
    plant: str | None = None


def _law(model: str, *defines: str) -> StandaloneModel:
    return StandaloneModel(MODELS_DIR / model, _LAW_FILES, defines, robots=True)


_SOFPD = StandaloneModel(MODELS_DIR / "sofpd.c", (LAWS_NATIVE / "sofpd_core.c",))

#: Every standalone FMU by name (the plants follow with their compiled core).
MODELS: dict[str, StandaloneModel] = {
    "sofpd2": _SOFPD,
    "sofpd3": _SOFPD,
    "pd2": _law("pd.c"),
    "pd3": _law("pd.c"),
    "pid3": _law("pid.c"),
    "tanh3": _law("tanh.c"),
    "pdv3": _law("variable_gain.c", "VG_LAW=VG_LAW_PDV"),
    "sinhv3": _law("variable_gain.c", "VG_LAW=VG_LAW_SINHV"),
    "reference_table3": StandaloneModel(
        MODELS_DIR / "reference_table3.c",
        (REFERENCE_NATIVE / "table3_core.c", REFERENCE_NATIVE / "table3_core.h"),
    ),
    "reference_setpoint2": StandaloneModel(MODELS_DIR / "reference_setpoint.c", ()),
    "reference_setpoint3": StandaloneModel(MODELS_DIR / "reference_setpoint.c", ()),
    "reference_circle": StandaloneModel(
        MODELS_DIR / "reference_circle.c",
        (REFERENCE_NATIVE / "circle_core.c", REFERENCE_NATIVE / "circle_core.h"),
    ),
}


def _plant_models() -> dict[str, StandaloneModel]:
    """The plant FMUs, where the plant core has its C API (``plant_core.h``)."""
    if not (PLANT_NATIVE / "plant_core.h").is_file():
        return {}
    return {
        f"plant_{robot}": StandaloneModel(
            MODELS_DIR / "plant.c",
            (PLANT_NATIVE / "plant_core.h",),
            (f"VG_PLANT_MODEL=vg_plant_model_{robot}",),
            plant=robot,
        )
        for robot in ("cicese2", "rotradi3")
    }


MODELS.update(_plant_models())

_SHELL_FILES = (SHELL_DIR / "fmi2_shell.c", SHELL_DIR / "vg_check.c", SHELL_DIR / "vg_model.h")
_FMI_HEADERS = ("fmi2Functions.h", "fmi2FunctionTypes.h", "fmi2TypesPlatform.h")

_VERSION_SCRIPT = "{ global: fmi2*; local: *; };\n"


class StandaloneBuildError(RuntimeError):
    """A standalone FMU could not be built (no compiler, a compile error)."""


def standalone_names() -> list[str]:
    """Names of the FMUs that have a standalone kind."""
    return list(MODELS)


def _files(name: str) -> list[Path]:
    m = MODELS[name]
    return [*_SHELL_FILES, m.model, *m.files]


def standalone_hash(name: str) -> str:
    """Hash of everything a standalone FMU is made from (twin's sources, C, this module)."""
    h = hashlib.sha256()
    h.update(source_hash(spec_by_name(name)).encode())
    extra = [PLANT_NATIVE / "plant_core.cpp"] if MODELS[name].plant else []
    for path in [*_files(name), *extra, Path(__file__)]:
        h.update(path.name.encode())
        h.update(path.read_bytes())
    h.update(" ".join(MODELS[name].defines).encode())
    return h.hexdigest()


def standalone_path(fmu_dir: Path, name: str) -> Path:
    """Where ``vargain build`` puts the standalone FMU ``name``."""
    return Path(fmu_dir) / SUBDIR / f"{name}.fmu"


# --------------------------------------------------------------------------- XML


def twin_model_description(spec: FmuSpec) -> Element:
    """The pythonfmu twin's model description, as its build writes it.

    The adapter class is instantiated exactly as pythonfmu's builder does (a
    subclass with the spec's class attributes, in a module named after the
    FMU) and its ``to_xml`` called with the build's model options.
    """
    module = importlib.import_module(spec.base_module)
    base = getattr(module, spec.base_class)
    cls = type(model_identifier(spec), (base,), {**spec.attributes, "__module__": spec.label})
    with tempfile.TemporaryDirectory(prefix="vargain_twin_") as tmp:
        instance = cls(instance_name="dummyInstance", resources=tmp)
        root = instance.to_xml({})
    # the exact start values (the XML prints Reals with 16 digits: pi/2 is not
    # 1.570796326794897), for the C table
    for sv in root.iter("ScalarVariable"):
        var = instance.vars[int(sv.get("valueReference", "-1"))]
        if sv.get("causality") != "output" and var.getter is not None:
            value = var.getter()
            if isinstance(value, float):
                sv.set("_exact_start", value.hex())
    options = {"canGetAndSetFMUstate": True, "canSerializeFMUstate": True, **spec.options}
    cosim = root.find("CoSimulation")
    assert cosim is not None
    for key, value in options.items():
        cosim.set(key, str(value).lower())
    return root


def standalone_model_description(name: str, sources: list[str], digest: str) -> Element:
    """The standalone FMU's model description: the twin's, with its own GUID and sources."""
    spec = spec_by_name(name)
    root = twin_model_description(spec)
    root.set("guid", "{" + str(uuid.uuid5(uuid.NAMESPACE_URL, f"vargain:{name}:{digest}")) + "}")
    root.set("generationTool", "vargain standalone FMI 2.0 shell (vargain/fmi2/fmi2_shell.c)")
    description = root.get("description", "")
    if "Host:" in description:
        description = description[: description.index("Host:")].rstrip()
    root.set(
        "description",
        f"{description} Standalone FMU: compiled C, no Python needed in the host.".strip(),
    )
    cosim = root.find("CoSimulation")
    assert cosim is not None
    cosim.set("needsExecutionTool", "false")
    cosim.set("canNotUseMemoryManagementFunctions", "true")
    if sources:
        files = SubElement(cosim, "SourceFiles")
        for src in sources:
            SubElement(files, "File", {"name": src})
    return root


def _xml_text(root: Element) -> bytes:
    from xml.dom.minidom import parseString

    for sv in root.iter("ScalarVariable"):
        sv.attrib.pop("_exact_start", None)

    return parseString(tostring(root, encoding="UTF-8")).toprettyxml(indent="\t", encoding="UTF-8")


# --------------------------------------------------------------------------- C tables


def _c_string(text: str) -> str:
    return json.dumps(text, ensure_ascii=True)  # a valid C string literal for ASCII text


def _identifier(name: str) -> str:
    out = "".join(ch if ch.isalnum() or ch == "_" else "_" for ch in name)
    while "__" in out:
        out = out.replace("__", "_")
    return out.strip("_")


_CAUSALITY = {"parameter": "VG_PARAMETER", "input": "VG_INPUT", "output": "VG_OUTPUT"}
_TYPE = {"Real": "VG_REAL", "Integer": "VG_INTEGER", "Boolean": "VG_BOOLEAN", "String": "VG_STRING"}


def variable_table(
    root: Element, name: str, n_joints: int, defines: tuple[str, ...]
) -> tuple[str, str]:
    """``(vg_vars.h, vg_vars.c)`` generated from a model description.

    Raises
    ------
    StandaloneBuildError
        If the value references are not 0..N-1 in order, a causality or type is
        not one the shell knows, or a vector's elements are not consecutive.
    """
    variables = list(root.iter("ScalarVariable"))
    rows: list[str] = []
    macros: dict[str, int] = {}
    sample_period = -1
    for k, sv in enumerate(variables):
        vr = int(sv.get("valueReference", "-1"))
        var_name = sv.get("name", "")
        if vr != k:
            raise StandaloneBuildError(
                f"{name}: value references must be 0..N-1 in order; {var_name} has {vr}"
            )
        causality = sv.get("causality", "local")
        if causality not in _CAUSALITY:
            raise StandaloneBuildError(
                f"{name}: causality {causality!r} of {var_name} is not supported"
            )
        typ = sv[0]
        if typ.tag not in _TYPE:
            raise StandaloneBuildError(f"{name}: type {typ.tag} of {var_name} is not supported")
        start = typ.get("start")
        real, integer, string = "0.0", "0", "NULL"
        if typ.tag == "Real" and start is not None:
            real = sv.get("_exact_start") or float(start).hex()
        elif typ.tag == "Integer" and start is not None:
            integer = str(int(start))
        elif typ.tag == "Boolean" and start is not None:
            integer = "1" if start == "true" else "0"
        elif typ.tag == "String":
            string = _c_string(start or "")
        rows.append(
            f"    {{{_c_string(var_name)}, {_TYPE[typ.tag]}, {_CAUSALITY[causality]}, "
            f"{real}, {integer}, {string}}},"
        )
        ident = _identifier(var_name)
        macros[ident] = vr
        if "[" in var_name:
            base = _identifier(var_name.split("[")[0])
            if base not in macros:
                macros[base] = vr
            elif vr != macros[base] + sum(
                1
                for s in variables[:k]
                if s.get("name", "").split("[")[0] == var_name.split("[")[0]
            ):
                raise StandaloneBuildError(f"{name}: the elements of {base} are not consecutive")
        if var_name == "sample_period":
            sample_period = vr
    guid = root.get("guid", "")
    ident = root.find("CoSimulation").get("modelIdentifier", "")  # type: ignore[union-attr]
    header = [
        f"/* Generated by orchestrator/fmu_build/standalone.py for {name} from the model description. */",
        "#ifndef VG_VARS_H",
        "#define VG_VARS_H",
        f"#define VG_FMU_NAME {_c_string(name)}",
        f"#define VG_N_JOINTS {n_joints}",
        f"#define VG_N_VARS {len(variables)}",
    ]
    for d in defines:
        key, _, value = d.partition("=")
        header.append(f"#define {key} {value}")
    header += [f"#define VR_{m} {vr}" for m, vr in macros.items()]
    header.append("#endif")
    source = "\n".join(
        [
            f"/* Generated by orchestrator/fmu_build/standalone.py for {name} from the model description. */",
            '#include "vg_model.h"',
            "",
            f"static const vg_var VARS[{len(variables)}] = {{",
            *rows,
            "};",
            "",
            f"const vg_model_vars vg_vars = {{{_c_string(ident)}, {_c_string(guid)}, "
            f"{len(variables)}, VARS, {sample_period}}};",
            "",
        ]
    )
    return "\n".join(header) + "\n", source


def gravity_numbers(robot: str) -> dict[str, Any]:
    """The numbers of g(q) of ``robot`` (:func:`controller_fmu.laws.gravity.gravity_numbers`).

    Raises
    ------
    StandaloneBuildError
        A joint that is not revolute about x, y, z or an unaligned axis.
    """
    from controller_fmu.laws.gravity import gravity_numbers as numbers
    from vargain.errors import ParameterError

    try:
        return numbers(robot)
    except ParameterError as exc:
        raise StandaloneBuildError(str(exc)) from exc


def robots_header() -> str:
    """``vg_robots.h``: g(q) data of every robot, from its URDF through pinocchio.

    Per joint: parent, placement (rotation, translation), axis, body mass and
    mass times centre of mass; the tip frame (where ``gravity_payload`` sits)
    (:func:`gravity_numbers`).
    """
    from robot_models.model import ROBOTS

    def vec(values: list[float]) -> str:
        return "{" + ", ".join(float(v).hex() for v in values) + "}"

    def rows(joints: list[dict], key: str) -> str:
        return "{" + ", ".join(vec(j[key]) for j in joints) + "}"

    entries = []
    for robot in ROBOTS:
        num = gravity_numbers(robot)
        joints = num["joints"]
        parents = ", ".join(str(j["parent"]) for j in joints)
        masses = ", ".join(float(j["mass"]).hex() for j in joints)
        model = (
            f"{{{len(joints)}, {{{parents}}}, {rows(joints, 'rot')}, {rows(joints, 'pos')}, "
            f"{rows(joints, 'axis')}, {{{masses}}}, {rows(joints, 'mc')}, {vec(num['gravity'])}}}"
        )
        entries.append(
            f"    {{{_c_string(robot)}, {model}, {num['tip_joint']}, {vec(num['tip'])}}},"
        )
    names = ", ".join(f"'{r}'" for r in ROBOTS)
    return "\n".join(
        [
            "/* Generated by orchestrator/fmu_build/standalone.py from the robots' URDF files",
            " * (pinocchio's model of each URDF): the data of g(q). */",
            "#ifndef VG_ROBOTS_H",
            "#define VG_ROBOTS_H",
            '#include "laws_core.h"',
            f"#define VG_N_ROBOTS {len(ROBOTS)}",
            f"#define VG_ROBOT_NAMES {_c_string(names)}",
            "typedef struct {",
            "    const char *name;",
            "    vg_gravity_model model;",
            "    int tip_joint;   /* joint (0-based) whose body carries the tip frame */",
            "    double tip[3];   /* tip position in that joint's frame, m */",
            "} vg_robot;",
            "static const vg_robot VG_ROBOTS[VG_N_ROBOTS] = {",
            *entries,
            "};",
            "#endif",
            "",
        ]
    )


# --------------------------------------------------------------------------- build


def write_sources(name: str, dest: Path) -> tuple[Element, list[str]]:
    """Write every source of the standalone FMU ``name`` into ``dest`` (flat).

    Returns the model description and the list of ``.c`` files to compile.
    """
    spec = spec_by_name(name)
    m = MODELS[name]
    dest.mkdir(parents=True, exist_ok=True)
    for path in _files(name):
        shutil.copy2(path, dest / path.name)
    fmi_dir = native.fmi2_include_dir()
    for header in _FMI_HEADERS:
        shutil.copy2(fmi_dir / header, dest / header)
    if m.robots:
        (dest / "vg_robots.h").write_text(robots_header())
    c_files = sorted({p.name for p in _files(name) if p.suffix == ".c"} | {"vg_vars.c"})
    if m.plant:
        from plant_fmu.native_core import model_source

        (dest / "vg_plant_model.c").write_text(model_source(m.plant, f"vg_plant_model_{m.plant}"))
        c_files.append("vg_plant_model.c")
    listed = [] if m.plant else c_files  # a plant's core is C++ and pinocchio: no sources
    root = standalone_model_description(name, listed, standalone_hash(name))
    if m.plant:
        from robot_models.model import robot_dof

        n_joints = robot_dof(m.plant)
    else:
        n_joints = int(spec.attributes["n_joints"])
    header, source = variable_table(root, name, n_joints, m.defines)
    (dest / "vg_vars.h").write_text(header)
    (dest / "vg_vars.c").write_text(source)
    return root, c_files


def compile_binary(
    sources: Path, c_files: list[str], out: Path, library: Path | None = None
) -> Path:
    """Compile the FMU's binary from its ``sources/`` folder alone.

    ``library`` (the compiled plant core) is linked and found beside the binary
    (``$ORIGIN``).
    """
    try:
        cc = native.compiler()
    except native.ShimUnavailableError as exc:
        raise StandaloneBuildError(str(exc)) from exc
    with tempfile.TemporaryDirectory(prefix="vargain_sa_") as tmp:
        script = Path(tmp) / "exports.map"
        script.write_text(_VERSION_SCRIPT)
        cmd = [
            cc,
            *CFLAGS,
            f"-Wl,--version-script={script}",
            f"-I{sources}",
            "-o",
            str(out),
            *[str(sources / f) for f in c_files],
            *(
                [f"-L{library.parent}", f"-l:{library.name}", "-Wl,-rpath,$ORIGIN"]
                if library is not None
                else []
            ),
            "-lm",
        ]
        proc = subprocess.run(cmd, capture_output=True, text=True, check=False)
    if proc.returncode != 0:
        raise StandaloneBuildError(
            f"compiling {out.name} failed ({' '.join(cmd)}):\n{proc.stderr.strip()}"
        )
    return out


def build_standalone_fmu(name: str, out_dir: Path) -> Path:
    """Build the standalone FMU ``name`` into ``out_dir / name.fmu`` (atomically)."""
    spec = spec_by_name(name)
    ident = model_identifier(spec)
    out_dir.mkdir(parents=True, exist_ok=True)
    dest_file = out_dir / f"{name}.fmu"
    with tempfile.TemporaryDirectory(prefix="vargain_standalone_") as tmp:
        stage = Path(tmp) / "fmu"
        plant = MODELS[name].plant
        sources = Path(tmp) / "sources" if plant else stage / "sources"
        root, c_files = write_sources(name, sources)
        binary = stage / "binaries" / native.PLATFORM / f"{ident}.so"
        binary.parent.mkdir(parents=True)
        library = None
        if plant:
            try:
                core = native.cached_core(PLANT_NATIVE / "plant_core.cpp")
            except native.CoreUnavailableError as exc:
                raise StandaloneBuildError(
                    f"{name}: the plant core cannot be built: {exc}"
                ) from exc
            library = binary.parent / core.name
            shutil.copy2(core, library)
        compile_binary(sources, c_files, binary, library)
        (stage / "modelDescription.xml").write_bytes(_xml_text(root))
        resources = stage / "resources"
        resources.mkdir()
        (resources / "vargain_standalone.json").write_text(
            json.dumps(
                {"fmu": name, "kind": "standalone", "source_hash": standalone_hash(name)}, indent=2
            )
        )
        part = out_dir / f".{name}.{os.getpid()}.{os.urandom(4).hex()}.fmu.part"
        try:
            with zipfile.ZipFile(part, "x", zipfile.ZIP_DEFLATED) as zf:
                for path in sorted(stage.rglob("*")):
                    if path.is_file():
                        zf.write(path, path.relative_to(stage).as_posix())
            os.replace(part, dest_file)
        except BaseException:
            part.unlink(missing_ok=True)
            raise
    return dest_file


def standalone_is_current(path: Path, name: str) -> bool:
    """True if ``path`` is a complete standalone FMU built from the current sources."""
    try:
        with zipfile.ZipFile(path) as zf:
            if zf.testzip() is not None:
                return False
            info = json.loads(zf.read("resources/vargain_standalone.json"))
            ident = model_identifier(spec_by_name(name))
            zf.getinfo(f"binaries/{native.PLATFORM}/{ident}.so")
    except (OSError, KeyError, ValueError, zipfile.BadZipFile, EOFError):
        return False
    return info.get("source_hash") == standalone_hash(name)


def build_all_standalone(
    fmu_dir: Path, names: list[str] | None = None, *, force: bool = False, progress: bool = False
) -> list[Path]:
    """Build the named standalone FMUs (default: all) into ``fmu_dir/standalone/``."""
    todo = standalone_names() if not names else [n for n in names if n in MODELS]
    if any(MODELS[n].plant for n in todo) and progress:
        print("compiling the plant core once (if not in the native cache)", file=sys.stderr)
    out_dir = Path(fmu_dir) / SUBDIR
    paths = []
    for name in todo:
        path = out_dir / f"{name}.fmu"
        if force or not standalone_is_current(path, name):
            start = time.perf_counter()
            if progress:
                print(
                    f"compiling standalone {path} ({MODELS[name].model.name})",
                    file=sys.stderr,
                    flush=True,
                )
            build_standalone_fmu(name, out_dir)
            if progress:
                print(
                    f"  built in {time.perf_counter() - start:.1f} s", file=sys.stderr, flush=True
                )
        paths.append(path)
    return paths
