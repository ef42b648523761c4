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
    with zipfile.ZipFile(fmu) as zf:
        names = [n[len("resources/"):] for n in zf.namelist() if n.startswith("resources/")]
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
    from controller_fmu.laws import sofpd_native
    from plant_fmu import native_core
    from reference_fmu import table3_native

    def shipped(name: str) -> set[Path]:
        spec = build.spec_by_name(name)
        return {src for p in spec.packages for src in native.core_sources(ROOT / p)}

    assert sofpd_native.SOURCE.resolve() in shipped("sofpd2")
    assert table3_native.SOURCE.resolve() in shipped("reference_table3")
    assert native_core.SOURCE.resolve() in shipped("plant_cicese2")


def test_the_closure_follows_lazy_imports() -> None:
    """An oracle check of the closure itself: gravity compensation's lazy pinocchio model."""
    closure = import_closure("controller_fmu.slave")
    assert "robot_models.model" in closure  # imported inside a function of laws/gravity.py
    assert "plant_fmu.plant" not in closure
    assert import_closure("reference_fmu.slave").isdisjoint({"robot_models", "controller_fmu"})
