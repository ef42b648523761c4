"""The floor of ``vargain bench``: a system's compiled cores stepped by a C loop.

:func:`build_floor` compiles, for each component of a system that has a
standalone FMU, its standalone sources without the FMI shell (the thin model,
its cores, the generated variable table: :func:`orchestrator.fmu_build.
standalone.write_sources`) into a shared object, plus the C driver
``floor_driver.c`` with the system's parameters and connections generated into
``floor_config.h``.  :func:`run_floor` runs it: µs per step of a loop with the
master's sampled semantics and no FMI call, and the final value of every
connected output (which the benchmark compares with the master's run).

A component without a standalone model (a plant where the plant core has no C
API) is left out: its inputs are never read and the outputs the others read
from it keep their start values; ``FloorProgram.missing`` names it.
"""

from __future__ import annotations

import json
import subprocess
from dataclasses import dataclass
from pathlib import Path
from typing import Any

HERE = Path(__file__).resolve().parent
DRIVER = HERE / "floor_driver.c"

_API = """#include "vg_model.h"
__attribute__((visibility("default"))) void vg_floor_api(const vg_model_vars **vars,
                                                          const vg_model_impl **impl)
{
    *vars = &vg_vars;
    *impl = &vg_model;
}
"""

_TYPE = {bool: 2, int: 1, float: 0, str: 3}  # vg_type: REAL, INTEGER, BOOLEAN, STRING


@dataclass(frozen=True)
class FloorProgram:
    """A compiled floor: the driver and what it covers."""

    driver: Path
    components: tuple[str, ...]
    missing: tuple[str, ...]


def _c_string(text: str) -> str:
    return json.dumps(text)  # a JSON string literal is a valid C string literal here


def _build_component(name: str, work: Path) -> Path:
    from orchestrator.fmu_build import native
    from orchestrator.fmu_build.standalone import CFLAGS, MODELS, PLANT_NATIVE, write_sources

    src = work / name
    _, c_files = write_sources(name, src)
    (src / "vg_floor_api.c").write_text(_API)
    files = [f for f in c_files if f != "fmi2_shell.c"] + ["vg_floor_api.c"]
    out = work / f"floor_{name}.so"
    cmd = [native.compiler(), *CFLAGS, f"-I{src}", "-o", str(out), *[str(src / f) for f in files]]
    if MODELS[name].plant:
        core = native.cached_core(PLANT_NATIVE / "plant_core.cpp")
        cmd += [f"-L{core.parent}", f"-l:{core.name}", f"-Wl,-rpath,{core.parent}"]
    cmd.append("-lm")
    proc = subprocess.run(cmd, capture_output=True, text=True, check=False)
    if proc.returncode != 0:
        raise RuntimeError(f"compiling the floor of {name} failed:\n{proc.stderr.strip()}")
    return out


def build_floor(spec: Any, work: Path) -> FloorProgram:
    """Compile the floor of ``spec`` (a :class:`SystemSpec`, sampled) into ``work``."""
    from orchestrator.fmu_build import native
    from orchestrator.fmu_build.standalone import MODELS, SHELL_DIR

    work.mkdir(parents=True, exist_ok=True)
    names = {c.name: Path(c.fmu).stem for c in spec.components}
    present = [c.name for c in spec.components if names[c.name] in MODELS]
    missing = tuple(c.name for c in spec.components if names[c.name] not in MODELS)
    index = {n: i for i, n in enumerate(present)}
    libs = [_build_component(names[n], work) for n in present]
    params, conns = [], []
    for comp in spec.components:
        if comp.name not in index:
            continue
        for var, value in comp.parameters.items():
            kind = _TYPE[type(value)] if type(value) in _TYPE else 0
            r = float(value) if kind == 0 else 0.0
            i = int(value) if kind in (1, 2) else 0
            s = _c_string(str(value)) if kind == 3 else "NULL"
            params.append(f"{{{index[comp.name]}, {_c_string(var)}, {kind}, {r!r}, {i}, {s}}}")
    for c in spec.connections:
        if c.src in index and c.dst in index:
            conns.append(
                f"{{{index[c.src]}, {_c_string(c.src_var)}, {index[c.dst]}, {_c_string(c.dst_var)}}}"
            )
    header = [
        f"#define N_COMP {len(present)}",
        f"#define N_PARAMS {len(params)}",
        f"#define N_CONNS {len(conns)}",
        "static const char *LIBS[] = {" + ", ".join(_c_string(str(p)) for p in libs) + "};",
        "static const char *COMP_NAMES[] = {" + ", ".join(map(_c_string, present)) + "};",
        "static const int RANK[] = {" + ", ".join(str(i) for i in range(len(present))) + "};",
        "static const floor_param PARAMS[] = {" + (", ".join(params) or "{0}") + "};",
        "static const floor_conn CONNS[] = {" + (", ".join(conns) or "{0}") + "};",
        "",
    ]
    (work / "floor_config.h").write_text("\n".join(header))
    driver = work / "floor_driver"
    cmd = [native.compiler(), "-O2", "-std=gnu99", "-Wall", f"-I{work}", f"-I{SHELL_DIR}"]
    cmd += ["-o", str(driver), str(DRIVER), "-ldl", "-lm"]
    proc = subprocess.run(cmd, capture_output=True, text=True, check=False)
    if proc.returncode != 0:
        raise RuntimeError(f"compiling the floor driver failed:\n{proc.stderr.strip()}")
    return FloorProgram(driver, tuple(present), missing)


def run_floor(program: FloorProgram, n_steps: int, step_size: float) -> dict[str, Any]:
    """Run the floor for ``n_steps``: ``us_per_step``, ``wall_s``, ``final`` outputs."""
    proc = subprocess.run(
        [str(program.driver), str(n_steps), repr(step_size)],
        capture_output=True,
        text=True,
        timeout=600,
        check=False,
    )
    if proc.returncode != 0:
        raise RuntimeError(f"the floor driver failed: {proc.stderr.strip()[-1000:]}")
    return json.loads(proc.stdout.strip().splitlines()[-1])
