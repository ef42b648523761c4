"""Each FMU ships exactly the project modules it imports, and no host tooling.

The import closure of an FMU's slave module is computed from the sources with
:mod:`ast` (every import, module level or inside a function, since a lazy
import such as pinocchio's gravity model still runs inside the FMU); the FMU's
``resources/`` must hold exactly those modules (``unzip -l``), plus the data
files they read and the compiled cores (sources, build declarations, libraries).
"""

from __future__ import annotations

import ast
import json
import zipfile
from pathlib import Path

import pytest

from orchestrator.fmu_build import fmus as build
from orchestrator.fmu_build import native
from vargain import native as runtime_native

ROOT = Path(__file__).resolve().parents[3]
PROJECT = ("vargain", "robot_models", "plant_fmu", "controller_fmu", "reference_fmu")


def _source(module: str) -> Path | None:
    base = ROOT.joinpath(*module.split("."))
    for path in (base.with_suffix(".py"), base / "__init__.py"):
        if path.is_file():
            return path
    return None


def _imports(module: str, path: Path) -> set[str]:
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    found: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            found.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                parts = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join([*parts, base] if base else parts)
            found.add(base)
            found.update(f"{base}.{a.name}" for a in node.names)  # submodules imported by name
    return found


def import_closure(start: str) -> set[str]:
    """Project modules reachable from ``start`` (with every enclosing package)."""
    seen: set[str] = set()
    todo = [start]
    while todo:
        mod = todo.pop()
        if mod in seen or mod.split(".")[0] not in PROJECT:
            continue
        path = _source(mod)
        if path is None:  # a name imported from a module, not a module
            continue
        seen.add(mod)
        parts = mod.split(".")
        todo += [".".join(parts[:i]) for i in range(1, len(parts))]
        todo += sorted(_imports(mod, path))
    return seen


def _shipped(fmu: Path) -> tuple[set[str], set[str]]:
    """Project modules and data files in the FMU's vendored package (names without it)."""
    with zipfile.ZipFile(fmu) as zf:
        package = json.loads(zf.read("resources/vargain_build.json"))["package"]
        prefix = f"resources/{package}/"
        names = [n[len(prefix) :] for n in zf.namelist() if n.startswith(prefix)]
    modules = set()
    data = set()
    for name in names:
        top = name.split("/")[0]
        if top not in PROJECT:
            continue
        if name.endswith(".py"):
            mod = name[:-3].replace("/", ".")
            modules.add(mod[: -len(".__init__")] if mod.endswith(".__init__") else mod)
        elif not name.endswith("/"):
            data.add(name)
    return modules, data


@pytest.mark.fmu
@pytest.mark.parametrize("spec", build.fmu_specs(), ids=lambda s: s.name)
def test_each_fmu_ships_exactly_the_modules_it_imports(fmu_dir: Path, spec) -> None:
    closure = import_closure(spec.base_module)
    modules, data = _shipped(fmu_dir / f"{spec.name}.fmu")
    # vargain.native, the loader of the compiled cores, is in every FMU (the vargain
    # package is shipped whole) whether or not the FMU's own modules use a core yet.
    loader = {"vargain.native"}
    assert modules - loader == closure - loader, (
        f"shipped but never imported: {sorted(modules - closure - loader)}; "
        f"imported but not shipped: {sorted(closure - modules - loader)}"
    )
    assert "vargain.native" in modules
    assert not any(m.startswith(("orchestrator", "vargain.cli", "vargain.build")) for m in modules)
    uses_robots = any(m.startswith("robot_models") for m in closure)
    expected = (
        {"robot_models/robots/cicese2.urdf", "robot_models/robots/rotradi3.urdf"}
        if uses_robots
        else set()
    )
    # the compiled cores: sources and build declarations of the shipped packages, and
    # each library the build record names, beside its source
    with zipfile.ZipFile(fmu_dir / f"{spec.name}.fmu") as zf:
        record = json.loads(zf.read("resources/vargain_build.json"))
    for package in spec.packages:
        pkg = ROOT / package
        expected |= {
            p.relative_to(ROOT).as_posix()
            for p in pkg.rglob("*")
            if p.is_file() and build._is_native_file(p)
        }
    cores = record["native_cores"]
    assert set(cores) == {
        p.relative_to(ROOT).as_posix()
        for package in spec.packages
        for p in native.core_sources(ROOT / package)
    }
    for source, lib in cores.items():
        if lib is not None:
            expected.add(f"{Path(source).parent.as_posix()}/{lib}")
            assert lib == runtime_native.library_name(ROOT / source)
    assert data == expected


@pytest.mark.fmu
def test_plant_fmus_carry_the_compiled_core(fmu_dir: Path) -> None:
    """Where the core compiles here, both plant FMUs ship its library."""
    try:
        native.cached_core(ROOT / "plant_fmu" / "native" / "plant_core.cpp")
    except native.CoreUnavailableError as exc:
        pytest.skip(str(exc))
    for robot in ("cicese2", "rotradi3"):
        with zipfile.ZipFile(fmu_dir / f"plant_{robot}.fmu") as zf:
            record = json.loads(zf.read("resources/vargain_build.json"))
        assert record["native_cores"]["plant_fmu/native/plant_core.cpp"] is not None


def test_the_cores_are_shipped_where_their_bindings_look() -> None:
    """Each binding's SOURCE is a core source of the FMUs that use it."""
    from controller_fmu.laws import laws_native, sofpd_native
    from plant_fmu import native_core
    from reference_fmu import circle_native, table3_native

    def shipped(name: str) -> set[Path]:
        spec = build.spec_by_name(name)
        return {src for p in spec.packages for src in native.core_sources(ROOT / p)}

    assert sofpd_native.SOURCE.resolve() in shipped("sofpd2")
    assert table3_native.SOURCE.resolve() in shipped("reference_table3")
    for law in ("pd2", "pd3", "pid3", "tanh3", "pdv3", "sinhv3"):
        assert laws_native.SOURCE.resolve() in shipped(law)
    assert circle_native.SOURCE.resolve() in shipped("reference_circle")
    assert native_core.SOURCE.resolve() in shipped("plant_cicese2")


def test_the_closure_follows_lazy_imports() -> None:
    """An oracle check of the closure itself: gravity compensation's lazy pinocchio model."""
    closure = import_closure("controller_fmu.slave")
    assert "robot_models.model" in closure  # imported inside a function of laws/gravity.py
    assert "plant_fmu.plant" not in closure
    assert import_closure("reference_fmu.slave").isdisjoint({"robot_models", "controller_fmu"})


@pytest.mark.fmu
@pytest.mark.parametrize("spec", build.fmu_specs(), ids=lambda s: s.name)
def test_resources_hold_no_name_a_host_could_import(fmu_dir: Path, spec) -> None:
    """resources/ holds the entry script, the vendored package and data, nothing else;
    no shipped module imports a project package (or pythonfmu) by its absolute name."""
    with zipfile.ZipFile(fmu_dir / f"{spec.name}.fmu") as zf:
        record = json.loads(zf.read("resources/vargain_build.json"))
        names = [n[len("resources/") :] for n in zf.namelist() if n.startswith("resources/")]
        package, entry = record["package"], record["entry_module"]
        assert package == build.vendor_package(record["source_hash"])
        assert entry == build.entry_module(spec, record["source_hash"])
        assert zf.read("resources/slavemodule.txt").decode() == entry
        tops = {n.split("/")[0] for n in names}
        assert tops == {
            f"{entry}.py",
            package,
            "slavemodule.txt",
            "requirements.txt",
            "vargain_build.json",
        }
        assert f"{package}/pythonfmu/fmi2slave.py" in names  # pythonfmu is vendored too
        for name in names:
            if not name.endswith(".py") or name == f"{entry}.py":
                continue
            tree = ast.parse(zf.read(f"resources/{name}").decode())
            for node in ast.walk(tree):
                if isinstance(node, ast.Import):
                    tops_imported = {a.name.split(".")[0] for a in node.names}
                elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                    tops_imported = {node.module.split(".")[0]}
                else:
                    continue
                assert not tops_imported & set(build.VENDORABLE), (name, node.lineno)


def test_vendoring_rewrites_only_the_module_part_of_each_import() -> None:
    """The rewriting on the forms the sources use (and a refusal), line numbers kept."""
    text = (
        "import numpy as np\n"
        "from vargain.errors import ParameterError\n"
        "from controller_fmu.laws.base import (\n    A,\n    B,\n)\n"
        "import vargain.native as vn, os\n"
        "import pythonfmu\n"
        "def f():\n    from robot_models.model import load_robot  # lazy\n"
        "from . import sibling\n"
    )
    shipped = ("vargain", "controller_fmu", "robot_models", "pythonfmu")
    out = build.vendor_source(text, "controller_fmu.laws.pd", shipped)
    assert out.splitlines() == [
        "import numpy as np",
        "from ...vargain.errors import ParameterError",
        "from ...controller_fmu.laws.base import (",
        "    A,",
        "    B,",
        ")",
        "from ...vargain import native as vn; import os",
        "from ... import pythonfmu",
        "def f():",
        "    from ...robot_models.model import load_robot  # lazy",
        "from . import sibling",
    ]
    init = build.vendor_source("from vargain.errors import E\n", "vargain.__init__", shipped)
    assert init == "from ..vargain.errors import E\n"
    with pytest.raises(ValueError, match="imports plant_fmu.plant, which this FMU does not ship"):
        build.vendor_source("from plant_fmu.plant import P\n", "controller_fmu.slave", shipped)
    with pytest.raises(ValueError, match="write 'from vargain import native'"):
        build.vendor_source("import vargain.native\n", "controller_fmu.slave", shipped)
