"""Package layout (docs/architecture.md): the import graph of ``orchestrator.*``
is acyclic and its dependencies point one way (batch -> studies -> engine,
studies -> analysis;
engine and build import no other orchestrator package; analysis -> robot/law
cores only); the FMU packages never import host tooling.

The graph is built with :mod:`ast` from the source files, counting every import
(module level and inside functions) except those under ``if TYPE_CHECKING:``.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]

#: The co-simulation engine and the FMU build: they import no other orchestrator package.
ENGINE = {
    "orchestrator.engine",
    "orchestrator.engine.master",
    "orchestrator.engine.ssp",
    "orchestrator.engine.interop",
    "orchestrator.engine.extraction",
    "orchestrator.engine.progress",
    "orchestrator.engine.compiled_loop",
}
#: The one import across the two layers: the engine compiles its communication loop
#: with the build's compiler front (one implementation of compiling a core).
ALLOWED_ACROSS = {"orchestrator.engine.compiled_loop -> orchestrator.fmu_build.native"}
BUILD = {
    "orchestrator.fmu_build",
    "orchestrator.fmu_build.fmus",
    "orchestrator.fmu_build.native",
    "orchestrator.fmu_build.fmu_loader",
}
#: The only modules at the top of ``orchestrator/``: the command and the record formatter
#: (every other module lives in its package; no re-export modules at old paths).
TOP_LEVEL = {"orchestrator", "orchestrator.cli", "orchestrator.tomlcheck"}
FMU_PACKAGES = ("vargain", "robot_models", "plant_fmu", "controller_fmu", "reference_fmu")
FMU_PACKAGE_HOST_TOOLING: set[str] = set()


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _type_checking_nodes(tree: ast.AST) -> set[int]:
    """ids of the import nodes under ``if TYPE_CHECKING:`` blocks."""
    skip: set[int] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.If):
            test = node.test
            name = test.id if isinstance(test, ast.Name) else getattr(test, "attr", "")
            if name == "TYPE_CHECKING":
                for sub in node.body:
                    skip.update(id(n) for n in ast.walk(sub))
    return skip


def imports_of(path: Path) -> set[str]:
    """Absolute module names imported by ``path`` (``from a import b`` gives
    ``a.b`` when that is a module of the tree, else ``a``)."""
    tree = ast.parse(path.read_text(), str(path))
    skip = _type_checking_nodes(tree)
    out: set[str] = set()
    for node in ast.walk(tree):
        if id(node) in skip:
            continue
        if isinstance(node, ast.Import):
            out.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            out.add(node.module)
            out.update(f"{node.module}.{alias.name}" for alias in node.names)
    return out


def import_graph(package: str = "orchestrator") -> dict[str, set[str]]:
    """``module -> modules of the same package it imports``."""
    files = {_module_name(p): p for p in (ROOT / package).rglob("*.py")}
    return {
        mod: {m for m in imports_of(path) if m in files and m != mod} for mod, path in files.items()
    }


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One import cycle of ``graph`` (``[a, b, ..., a]``), or None."""
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(node: str) -> list[str] | None:
        state[node] = 1
        stack.append(node)
        for nxt in sorted(graph.get(node, ())):
            if state.get(nxt) == 1:
                return stack[stack.index(nxt) :] + [nxt]
            if nxt not in state and (found := visit(nxt)):
                return found
        stack.pop()
        state[node] = 2
        return None

    for node in sorted(graph):
        if node not in state and (found := visit(node)):
            return found
    return None


@pytest.fixture(scope="module")
def graph() -> dict[str, set[str]]:
    return import_graph()


def test_the_graph_sees_the_packages(graph: dict[str, set[str]]) -> None:
    assert "orchestrator.studies.runs" in graph and "orchestrator.batch.execution" in graph
    assert "orchestrator.studies.metrics" in graph["orchestrator.studies.report"]
    assert "orchestrator.engine.master" in graph["orchestrator.studies.runs"]


def test_no_import_cycles(graph: dict[str, set[str]]) -> None:
    assert find_cycle(graph) is None


@pytest.mark.parametrize("layer", ["engine", "build"])
def test_engine_and_build_import_no_other_orchestrator_package(
    graph: dict[str, set[str]], layer: str
) -> None:
    own = ENGINE if layer == "engine" else BUILD
    assert own <= set(graph)
    out = {
        f"{a} -> {b}"
        for a in own
        for b in graph.get(a, ())
        if b not in own and b.startswith("orchestrator.")
    }
    assert out - ALLOWED_ACROSS == set()


def test_the_cycle_check_catches_runner_and_report_importing_each_other(
    graph: dict[str, set[str]],
) -> None:
    # report taking tracking_error from the runs module: runs -> report (lazy), report -> runs
    g = dict(graph)
    g["orchestrator.studies.report"] = g["orchestrator.studies.report"] | {
        "orchestrator.studies.runs"
    }
    cycle = find_cycle(g)
    assert cycle is not None
    assert {"orchestrator.studies.report", "orchestrator.studies.runs"} <= set(cycle)


def _imports_into(graph: dict[str, set[str]], src: str, prefixes: tuple[str, ...]) -> set[str]:
    return {
        f"{a} -> {b}"
        for a, bs in graph.items()
        if a == src or a.startswith(src + ".")
        for b in bs
        if any(b == p or b.startswith(p + ".") for p in prefixes)
    }


def test_studies_do_not_import_batch(graph: dict[str, set[str]]) -> None:
    """Studies build on the engine and use the analysis (each run's certificate), not batch."""
    banned = ("orchestrator.batch", "orchestrator.benchmarks")
    assert _imports_into(graph, "orchestrator.studies", banned) == set()


def test_batch_does_not_import_analysis(graph: dict[str, set[str]]) -> None:
    banned = ("orchestrator.analysis", "orchestrator.benchmarks")
    assert _imports_into(graph, "orchestrator.batch", banned) == set()


def test_tuning_builds_on_batch_and_imports_no_old_path_or_analysis(
    graph: dict[str, set[str]],
) -> None:
    banned = ("orchestrator.analysis", "orchestrator.benchmarks")
    assert _imports_into(graph, "orchestrator.tuning", banned) == set()


def test_analysis_imports_only_itself(graph: dict[str, set[str]]) -> None:
    others = tuple(m for m in graph if not m.startswith("orchestrator.analysis"))
    others = tuple(m for m in others if m != "orchestrator")
    assert _imports_into(graph, "orchestrator.analysis", others) == set()


def test_the_shared_toml_checks_import_no_orchestrator_module(graph: dict[str, set[str]]) -> None:
    assert graph["orchestrator.tomlcheck"] == set()


def test_the_top_of_orchestrator_holds_only_the_command_and_the_formatter(
    graph: dict[str, set[str]],
) -> None:
    top = {m for m in graph if m.count(".") <= 1 and not (ROOT / m.replace(".", "/")).is_dir()}
    top |= {"orchestrator"} & set(graph)
    assert top == TOP_LEVEL


def test_fmu_packages_never_import_host_tooling() -> None:
    bad = []
    for package in FMU_PACKAGES:
        for path in (ROOT / package).rglob("*.py"):
            mod = _module_name(path)
            if mod in FMU_PACKAGE_HOST_TOOLING:
                continue
            for m in imports_of(path):
                top = m.split(".")[0]
                if top in ("orchestrator", "pydantic", "msgspec", "cattrs"):
                    bad.append(f"{mod} -> {m}")
    assert bad == []


def test_the_fmu_loader_imports_the_standard_library_only() -> None:
    """Its source heads every FMU's entry script, which runs before any vendored package."""
    import ast
    import sys

    path = ROOT / "orchestrator" / "fmu_build" / "fmu_loader.py"
    tops = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            tops |= {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom):
            assert node.level == 0
            tops.add((node.module or "").split(".")[0])
    assert tops and tops <= set(sys.stdlib_module_names) | {"__future__"}, tops
