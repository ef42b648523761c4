"""Each FMU ships exactly the project modules it imports, and no host tooling.

The import closure of an FMU's slave module is computed from the sources with
:mod:`ast` (every import, module level or inside a function, since a lazy
import such as pinocchio's gravity model still runs inside the FMU); the FMU's
``resources/`` must hold exactly those modules (``unzip -l``), plus the data
files they read.
"""

from __future__ import annotations

import ast
import json
import zipfile
from pathlib import Path

import pytest

from orchestrator.fmu_build import fmus as build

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
    # vargain is shipped whole; its run-time loader of the compiled cores is
    # imported only by FMUs with a core (today the controllers and references)
    closure |= {"vargain.native"}
    modules, data = _shipped(fmu_dir / f"{spec.name}.fmu")
    assert modules == closure, (
        f"shipped but never imported: {sorted(modules - closure)}; "
        f"imported but not shipped: {sorted(closure - modules)}"
    )
    assert not any(m.startswith(("orchestrator", "vargain.cli", "vargain.build")) for m in modules)
    uses_robots = any(m.startswith("robot_models") for m in closure)
    urdfs = ({"robot_models/robots/cicese2.urdf", "robot_models/robots/rotradi3.urdf"}
             if uses_robots else set())
    # every compiled core of a shipped package: its C source and the library beside it
    cores = {str(src.relative_to(ROOT).with_suffix(suffix))
             for src in build.spec_core_sources(spec) for suffix in (".c", ".so")}
    assert data == urdfs | cores
    with zipfile.ZipFile(fmu_dir / f"{spec.name}.fmu") as zf:
        info = json.loads(zf.read("resources/vargain_build.json"))
    assert sorted(info["native_cores"]) == sorted(c for c in cores if c.endswith(".so"))


def test_the_cores_are_shipped_where_their_bindings_look() -> None:
    """The SOF-PD and Table 3 bindings find their libraries beside the shipped sources."""
    from controller_fmu.laws import sofpd_native
    from reference_fmu import table3_native

    def shipped(name: str) -> set[str]:
        return {str(s.relative_to(ROOT)) for s in build.spec_core_sources(build.spec_by_name(name))}

    controller, reference = shipped("sofpd2"), shipped("reference_table3")
    assert str(sofpd_native.SOURCE.relative_to(ROOT)) in controller
    assert str(table3_native.SOURCE.relative_to(ROOT)) in reference
