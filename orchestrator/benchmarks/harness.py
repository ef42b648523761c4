"""Benchmarks of the co-simulation (``vargain bench``).

Figures (each a median over ``--repeats`` runs in one process):

* ``rtf`` — real-time factor (simulated s per wall s) of sofpd-vs-pd run
  "sofpd" (cicese2, 20 s) and regulation run "sinhv" (rotradi3, 10 s), through
  :class:`orchestrator.engine.master.System` in ``sampled`` and ``jacobi`` mode;
* ``breakdown`` — µs per communication step spent in each FMI call of each
  component (``perf_counter`` around the ctypes calls of an instrumented copy
  of the sampled loop) plus the recording;
* ``boundary`` — the same cores (:class:`plant_fmu.plant.PlantCore`, the law
  of :func:`controller_fmu.laws.make_law`, the reference of
  :mod:`reference_fmu.references`) stepped in one plain Python loop with the
  sampled semantics, no FMI: FMU wall time / plain wall time;
* ``libcosim`` — libcosim (libcosimpy) running the same FMUs with its
  fixed-step Jacobi algorithm, against our master in ``jacobi`` mode (run in a
  subprocess: a crash inside libcosim cannot take the benchmark down);
* ``memory`` — peak RSS and RSS growth over 100 consecutive 1 s runs of one
  :class:`System`.
"""

from __future__ import annotations

import gc
import json
import math
import os
import platform
import shutil
import statistics
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from vargain.errors import ConfigurationError

CASES = (("sofpd-vs-pd", "sofpd"), ("regulation", "sinhv"))


# ---------------------------------------------------------------------- helpers
def _spec(
    exp_name: str, run: str, fmu_dir: Path, mode: str | None = None, fmu_kind: str = "pythonfmu"
) -> Any:
    from orchestrator.studies.experiments import load_experiment
    from orchestrator.studies.runs import system_spec

    exp = load_experiment(exp_name)
    return exp, system_spec(exp, run, fmu_dir, mode=mode, fmu_kind=fmu_kind)


def _rss_mb() -> float:
    import psutil

    return psutil.Process().memory_info().rss / 2**20


def _peak_rss_mb() -> float:
    import resource

    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


# ---------------------------------------------------------------------- RTF
def bench_rtf(
    exp_name: str,
    run: str,
    mode: str,
    fmu_dir: Path,
    repeats: int,
    stop: float | None = None,
    fmu_kind: str = "pythonfmu",
) -> dict[str, Any]:
    from orchestrator.engine.master import System

    exp, spec = _spec(exp_name, run, fmu_dir, mode, fmu_kind)
    stop = exp.stop_time if stop is None else stop
    walls = []
    with System(spec) as system:
        for _ in range(repeats):
            r = system.run(stop)
            if not r.completed:
                raise RuntimeError(f"{exp_name}/{run} failed: {r.error}")
            walls.append(r.wall_time)
    wall = statistics.median(walls)
    n_steps = round(stop / spec.step_size)
    return {
        "experiment": exp_name,
        "run": run,
        "mode": mode,
        "fmu_kind": fmu_kind,
        "fmus": {c.name: str(c.fmu) for c in spec.components},
        "last_row": dict(zip(r.names, map(float, r.values[-1]), strict=True)),
        "stop_time": stop,
        "wall_s": wall,
        "rtf": stop / wall,
        "us_per_step": wall / n_steps * 1e6,
        "walls": walls,
    }


# ---------------------------------------------------------------------- breakdown
def bench_breakdown(
    exp_name: str, run: str, fmu_dir: Path, stop: float, fmu_kind: str = "pythonfmu"
) -> dict[str, Any]:
    """Instrumented copy of the sampled loop of :meth:`System.run`."""
    from orchestrator.engine.master import System

    exp, spec = _spec(exp_name, run, fmu_dir, "sampled", fmu_kind)
    pc = time.perf_counter
    import ctypes

    from orchestrator.engine.master import _MEMMOVE

    with System(spec) as system:
        system.initialize(0.0, stop)
        h = spec.step_size
        n_steps = round(stop / h)
        t_now = ctypes.c_double(0.0)
        sweep, _, step_ops = system.call_plan(t_now, h)
        acc: dict[str, float] = {}
        # the same prebuilt calls as System.run, each timed on its own
        keys = [
            (f"{op[3]}.{op[4][4].lower()}{op[4][5:]}", "transfer (master copies)") for op in sweep
        ]
        step_keys = [f"{op[3]}.doStep" for op in step_ops]
        for key, _ in keys:
            acc[key] = 0.0
        acc["transfer (master copies)"] = 0.0
        out = system.out_all
        values = np.empty((n_steps + 1, system.n_signals))
        magnitude = np.empty(system.n_signals)
        t_start = pc()
        for k in range(n_steps + 1):
            t = k * h
            for op, (key, copy_key) in zip(sweep, keys, strict=True):
                if op[2]:
                    t0 = pc()
                    for m in op[2]:
                        _MEMMOVE(*m)
                    acc[copy_key] += pc() - t0
                t0 = pc()
                op[0](*op[1])
                acc[key] += pc() - t0
            t0 = pc()
            _ = np.maximum.reduce(np.abs(out, out=magnitude)) <= spec.divergence_limit
            values[k] = out  # as System.run
            acc["recording"] = acc.get("recording", 0.0) + pc() - t0
            if k == n_steps:
                break
            t_now.value = t
            for op, key in zip(step_ops, step_keys, strict=True):
                t0 = pc()
                op[0](*op[1])
                acc[key] = acc.get(key, 0.0) + pc() - t0
        total = pc() - t_start
    per_step = {k: v / n_steps * 1e6 for k, v in sorted(acc.items())}
    per_step["loop overhead"] = total / n_steps * 1e6 - sum(per_step.values())
    groups = {
        # the controller evaluates its law lazily when its outputs are read
        "controller (doStep+getReal)": per_step.get("controller.doStep", 0)
        + per_step.get("controller.getReal", 0),
        "plant (doStep+getReal)": per_step.get("plant.doStep", 0)
        + per_step.get("plant.getReal", 0),
        "reference (doStep+getReal)": per_step.get("reference.doStep", 0)
        + per_step.get("reference.getReal", 0),
        "data transfer (setReal + copies)": sum(
            v for k, v in per_step.items() if k.endswith("setReal") or k.startswith("transfer")
        ),
        "recording + loop": per_step["recording"] + per_step["loop overhead"],
    }
    return {
        "experiment": exp_name,
        "run": run,
        "us_per_step_total": total / n_steps * 1e6,
        "calls_us_per_step": per_step,
        "groups_us_per_step": groups,
    }


# ---------------------------------------------------------------------- plain loop
def _coerce(value: Any, like: Any) -> Any:
    if isinstance(like, bool):
        return bool(value)
    if isinstance(like, float):
        return float(value)
    if isinstance(like, int):
        return int(value)
    return value


def make_cores(exp_name: str, run: str, fmu_dir: Path) -> tuple[Any, Any, Any]:
    """The plant, law and reference cores of one run, parameterised as the FMUs are."""
    import dataclasses

    from controller_fmu.laws import LAWS, make_law
    from controller_fmu.slave import fmi_name as ctrl_fmi_name
    from orchestrator.fmu_build import spec_by_name
    from plant_fmu.plant import PlantCore, PlantParams
    from reference_fmu.references import make_reference
    from reference_fmu.slave import _fmi_name as ref_fmi_name
    from reference_fmu.slave import default_reference_params
    from robot_models.model import load_robot
    from vargain.records import flat_to_record, record_to_flat

    _, spec = _spec(exp_name, run, fmu_dir)
    comps = {c.name: c for c in spec.components}

    def attrs(name: str) -> dict[str, Any]:
        return spec_by_name(Path(comps[name].fmu).stem).attributes

    def fill(flat: dict[str, Any], params: dict[str, Any], to_fmi: Any) -> dict[str, Any]:
        by_fmi = {to_fmi(k): k for k in flat}
        for k, v in params.items():
            flat[by_fmi[k]] = _coerce(v, flat[by_fmi[k]])
        return flat

    # plant (as plant_fmu.slave.PlantSlave)
    robot = attrs("plant")["robot"]
    n = load_robot(robot).n
    tpl = PlantParams(robot=robot)
    if tpl.q0 is None or tpl.dq0 is None:
        tpl = dataclasses.replace(tpl, q0=tuple([0.0] * n), dq0=tuple([0.0] * n))
    flat = fill(record_to_flat(tpl, skip=("robot",)), comps["plant"].parameters, lambda k: k)
    plant = PlantCore(flat_to_record(tpl, flat, skip=("robot",)))
    plant.reset()
    # controller (as controller_fmu.slave.ControllerSlave)
    a = attrs("controller")
    tpl = LAWS[a["law_name"]][0].default(a["n_joints"])
    flat = record_to_flat(tpl)
    params = {k: v for k, v in comps["controller"].parameters.items() if k != "sample_period"}
    flat = fill(flat, params, ctrl_fmi_name)
    law = make_law(a["law_name"], flat_to_record(tpl, flat))
    law.reset()
    # reference (as reference_fmu.slave.ReferenceSlave)
    a = attrs("reference")
    tpl = default_reference_params(a["reference_kind"], a["n_joints"])
    flat = fill(record_to_flat(tpl, skip=()), comps["reference"].parameters, ref_fmi_name)
    rec = flat_to_record(tpl, flat, skip=())
    ref = make_reference(
        a["reference_kind"], **{f.name: getattr(rec, f.name) for f in dataclasses.fields(rec)}
    )
    return plant, law, ref


def plain_loop(plant: Any, law: Any, ref: Any, h: float, n_steps: int) -> tuple[float, np.ndarray]:
    """Sampled semantics without FMI: returns the wall time and the q trace."""
    qs = np.empty((n_steps + 1, plant.n))
    t0 = time.perf_counter()
    qd, dqd, _ = ref.evaluate(0.0)
    for k in range(n_steps + 1):
        q = plant.q_measured
        qs[k] = q
        if k == n_steps:
            break
        out = law.step(q, plant.dq, qd, dqd, h)
        plant.step(out.tau, h)
        qd, dqd, _ = ref.evaluate((k + 1) * h)
    return time.perf_counter() - t0, qs


def bench_boundary(
    exp_name: str,
    run: str,
    fmu_dir: Path,
    repeats: int,
    stop: float | None = None,
    fmu_kind: str = "pythonfmu",
) -> dict[str, Any]:
    from orchestrator.engine.master import System

    exp, spec = _spec(exp_name, run, fmu_dir, "sampled", fmu_kind)
    stop = exp.stop_time if stop is None else stop
    n_steps = round(stop / spec.step_size)
    plain, fmu = [], []
    with System(spec) as system:
        for _ in range(repeats):
            plant, law, ref = make_cores(exp_name, run, fmu_dir)
            w, qs = plain_loop(plant, law, ref, spec.step_size, n_steps)
            plain.append(w)
            r = system.run(stop)
            fmu.append(r.wall_time)
    q_fmu = r.signal("plant", "q", plant.n)
    p, f = statistics.median(plain), statistics.median(fmu)
    return {
        "experiment": exp_name,
        "run": run,
        "plain_wall_s": p,
        "fmu_wall_s": f,
        "ratio": f / p,
        "max_abs_q_difference": float(np.max(np.abs(q_fmu - qs))),
    }


# ---------------------------------------------------------------------- fmpy loop
def fmpy_loop_once(spec: Any, system: Any, stop: float) -> tuple[float, np.ndarray]:
    """One run of a hand-written fmpy loop on the FMUs of ``spec``: (wall s, values).

    fmpy's ``FMU2Slave`` convenience methods (``getReal``/``setReal``/``doStep``
    with Python lists), the sampled sweep of :class:`System` (reference, plant,
    then the controller's inputs and outputs, then the plant's torque), every
    connected and recorded output read once per step into a preallocated array.
    ``system`` (a :class:`System` of ``spec``) gives the order, the transfers
    and the start values.
    """
    from fmpy import extract, read_model_description
    from fmpy.fmi2 import FMU2Slave

    from orchestrator.engine.master import start_values_by_type

    h = spec.step_size
    n_steps = round(stop / h)
    order, needed = system.order, system.out_names
    fmus = {c.name: c for c in spec.components}
    md = {n: read_model_description(str(c.fmu)) for n, c in fmus.items()}
    vr = {n: {v.name: v.valueReference for v in md[n].modelVariables} for n in fmus}
    conns = {d: [c for c in spec.connections if c.dst == d] for d in fmus}
    names = [f"{n}.{v}" for n in fmus for v in needed[n]]
    slaves = {}
    dirs = []
    for n, c in fmus.items():
        d = extract(str(c.fmu))
        dirs.append(d)
        s = FMU2Slave(
            guid=md[n].guid,
            unzipDirectory=d,
            modelIdentifier=md[n].coSimulation.modelIdentifier,
            instanceName=n,
        )
        s.instantiate()
        s.setupExperiment(startTime=0.0, stopTime=stop)
        s.enterInitializationMode()
        for kind, (vrs, vals) in start_values_by_type(
            system.fmus[n].variables, c.parameters
        ).items():
            getattr(s, f"set{kind}")(vrs, vals)
        s.exitInitializationMode()
        slaves[n] = s
    out_vrs = {n: [vr[n][v] for v in needed[n]] for n in fmus}
    rank = {n: i for i, n in enumerate(order)}
    in_plans = {}
    for d in fmus:
        for part in ("early", "late"):
            cs = [c for c in conns[d] if (rank[c.src] < rank[d]) == (part == "early")]
            if cs:
                in_plans[(d, part)] = (
                    [vr[d][c.dst_var] for c in cs],
                    [(c.src, needed[c.src].index(c.src_var)) for c in cs],
                )
    values = np.empty((n_steps + 1, len(names)))
    cur: dict[str, list[float]] = {n: [] for n in fmus}
    t0 = time.perf_counter()
    for k in range(n_steps + 1):
        t = k * h
        for n in order:
            plan = in_plans.get((n, "early"))
            if plan is not None:
                slaves[n].setReal(plan[0], [cur[s][i] for s, i in plan[1]])
            if out_vrs[n]:
                cur[n] = slaves[n].getReal(out_vrs[n])
        for (n, part), plan in in_plans.items():
            if part == "late":
                slaves[n].setReal(plan[0], [cur[s][i] for s, i in plan[1]])
        values[k] = [x for n in fmus for x in cur[n]]
        if k == n_steps:
            break
        for n in order:
            slaves[n].doStep(t, h)
    wall = time.perf_counter() - t0
    for s in slaves.values():
        s.terminate()
        s.freeInstance()
    for d in dirs:
        shutil.rmtree(d, ignore_errors=True)
    return wall, values


def bench_fmpy_loop(
    exp_name: str,
    run: str,
    fmu_dir: Path,
    repeats: int,
    stop: float | None = None,
    fmu_kind: str = "pythonfmu",
) -> dict[str, Any]:
    """:func:`fmpy_loop_once` against our master (sampled) on the same FMUs."""
    from orchestrator.engine.master import System

    exp, spec = _spec(exp_name, run, fmu_dir, "sampled", fmu_kind)
    stop = exp.stop_time if stop is None else stop
    walls = []
    with System(spec) as system:
        for _ in range(repeats):
            wall, values = fmpy_loop_once(spec, system, stop)
            walls.append(wall)
        ours = system.run(stop)
    same = bool(np.array_equal(ours.values, values))
    wall = statistics.median(walls)
    master = bench_rtf(exp_name, run, "sampled", fmu_dir, repeats, stop, fmu_kind)
    return {
        "experiment": exp_name,
        "run": run,
        "stop_time": stop,
        "fmpy_loop_wall_s": wall,
        "fmpy_loop_rtf": stop / wall,
        "master_wall_s": master["wall_s"],
        "master_rtf": master["rtf"],
        "ratio": wall / master["wall_s"],
        "same_trace": same,
    }


# ---------------------------------------------------------------------- libcosim
_LIBCOSIM_CHILD = r"""
import json, sys, time
from pathlib import Path
from libcosimpy.CosimExecution import CosimExecution
from libcosimpy.CosimSlave import CosimLocalSlave
from orchestrator.benchmarks.harness import _spec
exp_name, run, fmu_dir, stop, repeats, fmu_kind = sys.argv[1:7]
stop = float(stop)
exp, spec = _spec(exp_name, run, Path(fmu_dir), "jacobi", fmu_kind)
h = spec.step_size
walls = []
for _ in range(int(repeats)):
    ex = CosimExecution.from_step_size(step_size=int(round(h * 1e9)))
    idx, vr = {}, {}
    for c in spec.components:
        idx[c.name] = ex.add_local_slave(CosimLocalSlave(fmu_path=str(Path(c.fmu).resolve()),
                                                         instance_name=c.name))
        vr[c.name] = {v.name.decode(): (v.reference, v.type)
                      for v in ex.slave_variables(idx[c.name])}
    for c in spec.components:
        for name, value in c.parameters.items():
            ref, typ = vr[c.name][name]
            t = int(typ)
            if t == 0:
                ex.real_initial_value(idx[c.name], ref, float(value))
            elif t == 1:
                ex.integer_initial_value(idx[c.name], ref, int(value))
            elif t == 2:
                ex.boolean_initial_value(idx[c.name], ref, bool(value))
            else:
                ex.string_initial_value(idx[c.name], ref, str(value))
    for c in spec.connections:
        ex.connect_real_variables(idx[c.src], vr[c.src][c.src_var][0],
                                  idx[c.dst], vr[c.dst][c.dst_var][0])
    n_steps = int(round(stop / h))
    ex.step(1)  # initialization + first step outside the timing (as our wall_time)
    t0 = time.perf_counter()
    ok = ex.step(n_steps - 1)
    walls.append(time.perf_counter() - t0)
    del ex
print(json.dumps({"walls": walls, "ok": bool(ok)}))
"""


def libcosim_walls(
    exp_name: str, run: str, fmu_dir: Path, repeats: int, stop: float, fmu_kind: str = "pythonfmu"
) -> dict[str, Any]:
    """libcosim's wall times (all steps but the first) in a child process.

    ``{"walls": [...]}``, or ``{"error": ...}`` (with ``available`` false when
    libcosimpy is not installed).
    """
    try:
        import libcosimpy  # noqa: F401
    except ImportError as exc:
        return {"available": False, "error": str(exc)}
    proc = subprocess.run(
        [
            sys.executable,
            "-c",
            _LIBCOSIM_CHILD,
            exp_name,
            run,
            str(fmu_dir),
            str(stop),
            str(repeats),
            fmu_kind,
        ],
        capture_output=True,
        text=True,
        timeout=1800,
        check=False,
    )
    if proc.returncode != 0:
        return {"available": True, "error": (proc.stderr or proc.stdout)[-2000:]}
    return {"available": True, **json.loads(proc.stdout.strip().splitlines()[-1])}


def bench_libcosim(
    exp_name: str, run: str, fmu_dir: Path, repeats: int, stop: float, fmu_kind: str = "pythonfmu"
) -> dict[str, Any]:
    data = libcosim_walls(exp_name, run, fmu_dir, repeats, stop, fmu_kind)
    if "walls" not in data:
        return data
    lib = statistics.median(data["walls"]) * (round(stop / 0.0025)) / (round(stop / 0.0025) - 1)
    ours = bench_rtf(exp_name, run, "jacobi", fmu_dir, repeats, stop, fmu_kind)
    return {
        "available": True,
        "experiment": exp_name,
        "run": run,
        "stop_time": stop,
        "libcosim_wall_s": lib,
        "libcosim_rtf": stop / lib,
        "ours_jacobi_wall_s": ours["wall_s"],
        "ours_jacobi_rtf": ours["rtf"],
        "speedup": lib / ours["wall_s"],
    }


# ---------------------------------------------------------------------- floor vs systems
#: The rows of :func:`bench_systems`, in the order they are measured in each repeat.
SYSTEM_ROWS = ("floor", "pythonfmu", "standalone", "libcosim", "fmpy_loop")


def _load() -> dict[str, float]:
    one, five, fifteen = os.getloadavg()
    return {"load_1min": one, "load_5min": five, "load_15min": fifteen}


def _previous_pythonfmu_us(baseline: dict[str, Any], exp_name: str, run: str) -> float | None:
    """µs per step of the pythonfmu system in a previous ``vargain bench --json``."""
    for row in baseline.get("systems", []):
        if row.get("experiment") == exp_name and row.get("run") == run:
            return row["rows"]["pythonfmu"]["us_per_step"]
    for row in baseline.get("rtf", []):
        if (row.get("experiment"), row.get("run"), row.get("mode")) == (exp_name, run, "sampled"):
            return row["us_per_step"]
    return None


def bench_systems(
    exp_name: str,
    run: str,
    fmu_dir: Path,
    repeats: int,
    stop: float,
    baseline: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """The floor, both kinds through our master, libcosim and an fmpy loop, side by side.

    Each repeat measures every row once, in the order of :data:`SYSTEM_ROWS`
    (so the machine's load falls on all rows alike); the figures are medians
    of µs per step (sampled mode; libcosim: its fixed-step algorithm, in a
    child process, one per repeat).  libcosim and the fmpy loop run the
    standalone FMUs.  The floor is :mod:`orchestrator.benchmarks.floor`: the
    standalone components' cores in a C loop; its final plant ``q`` is
    compared with the standalone system's.
    """
    import tempfile

    from orchestrator.benchmarks.floor import build_floor, run_floor
    from orchestrator.engine.master import System

    exp = None
    specs = {}
    for kind in ("pythonfmu", "standalone"):
        exp, specs[kind] = _spec(exp_name, run, fmu_dir, "sampled", kind)
    h = specs["standalone"].step_size
    n_steps = round(stop / h)
    us: dict[str, list[float]] = {k: [] for k in SYSTEM_ROWS}
    errors: dict[str, str] = {}
    load_before = _load()
    systems = {k: System(specs[k]) for k in ("pythonfmu", "standalone")}
    try:
        with tempfile.TemporaryDirectory(prefix="vargain-floor-") as tmp:
            floor = build_floor(specs["standalone"], Path(tmp))
            for _ in range(repeats):
                fl = run_floor(floor, n_steps, h)
                us["floor"].append(fl["us_per_step"])
                for kind, system in systems.items():
                    r = system.run(stop)
                    if not r.completed:
                        raise RuntimeError(f"{exp_name}/{run} ({kind}) failed: {r.error}")
                    us[kind].append(r.wall_time / n_steps * 1e6)
                lib = libcosim_walls(exp_name, run, fmu_dir, 1, stop, "standalone")
                if "walls" in lib:
                    us["libcosim"].append(lib["walls"][0] / (n_steps - 1) * 1e6)
                else:
                    errors["libcosim"] = str(lib.get("error", ""))[:500]
                wall, _ = fmpy_loop_once(specs["standalone"], systems["standalone"], stop)
                us["fmpy_loop"].append(wall / n_steps * 1e6)
        q_diff = None
        if "plant" in floor.components:
            n = len([k for k in fl["final"] if k.startswith("plant.q[")])
            q_end = r.signal("plant", "q", n)[-1]
            q_floor = np.array([fl["final"][f"plant.q[{i + 1}]"] for i in range(n)])
            q_diff = float(np.max(np.abs(q_end - q_floor)))
    finally:
        for system in systems.values():
            system.close()
    rows = {
        k: {"us_per_step": statistics.median(v), "samples_us": v} if v else {"error": errors.get(k)}
        for k, v in us.items()
    }
    floor_us = rows["floor"]["us_per_step"]
    ratios = {
        f"{k}/floor": rows[k]["us_per_step"] / floor_us
        for k in SYSTEM_ROWS[1:]
        if "us_per_step" in rows[k]
    }
    ratios["pythonfmu/standalone"] = (
        rows["pythonfmu"]["us_per_step"] / rows["standalone"]["us_per_step"]
    )
    # the median over repeats of each repeat's ratio (rows measured moments apart)
    paired = {
        f"{k}/floor": statistics.median(a / f for a, f in zip(us[k], us["floor"], strict=False))
        for k in SYSTEM_ROWS[1:]
        if us[k] and len(us[k]) == len(us["floor"])
    }
    previous = _previous_pythonfmu_us(baseline, exp_name, run) if baseline else None
    if previous:
        ratios["pythonfmu/previous"] = rows["pythonfmu"]["us_per_step"] / previous
    return {
        "experiment": exp_name,
        "run": run,
        "stop_time": stop,
        "steps": n_steps,
        "repeats": repeats,
        "rows": rows,
        "ratios": ratios,
        "paired_ratios": paired,
        "goal_standalone_over_floor": 3.0,
        "floor_components": list(floor.components),
        "floor_missing": list(floor.missing),
        "floor_vs_standalone_max_abs_q": q_diff,
        "previous_pythonfmu_us_per_step": previous,
        "load_before": load_before,
        "load_after": _load(),
    }


# ---------------------------------------------------------------------- memory
def bench_memory(
    fmu_dir: Path, runs: int = 100, stop: float = 1.0, fmu_kind: str = "pythonfmu"
) -> dict[str, Any]:
    from orchestrator.engine.master import System

    _, spec = _spec("sofpd-vs-pd", "sofpd", fmu_dir, fmu_kind=fmu_kind)
    with System(spec) as system:
        system.run(stop)
        gc.collect()
        rss0 = _rss_mb()
        for _ in range(runs):
            system.run(stop)
        gc.collect()
        rss1 = _rss_mb()
    return {
        "runs": runs,
        "stop_time": stop,
        "rss_start_mb": rss0,
        "rss_end_mb": rss1,
        "rss_growth_mb": rss1 - rss0,
        "peak_rss_mb": _peak_rss_mb(),
    }


def bench_long_run(
    fmu_dir: Path, stop: float = 3600.0, record_every: int = 400, fmu_kind: str = "pythonfmu"
) -> dict[str, Any]:
    """One long run of sofpd-vs-pd/sofpd (default 1 h simulated, 1.44 M steps).

    Records every ``record_every``-th point (1 s by default) and samples the
    RSS at every 1 % of progress: memory must stay flat.
    """
    from orchestrator.engine.master import System

    _, spec = _spec("sofpd-vs-pd", "sofpd", fmu_dir, fmu_kind=fmu_kind)
    samples: list[tuple[float, float]] = []
    with System(spec) as system:
        system.run(1.0)  # warm-up: imports, caches
        gc.collect()
        rss0 = _rss_mb()
        res = system.run(
            stop, record_every=record_every, progress=lambda t: samples.append((t, _rss_mb()))
        )
    rss = [r for _, r in samples]
    return {
        "stop_time": stop,
        "steps": int(round(stop / spec.step_size)),
        "completed": res.completed,
        "error": res.error,
        "wall_s": res.wall_time,
        "rtf": stop / res.wall_time,
        "rss_start_mb": rss0,
        "rss_max_mb": max(rss),
        "rss_end_mb": rss[-1],
        "rss_growth_mb": rss[-1] - rss0,
        "rss_growth_second_half_mb": rss[-1] - rss[len(rss) // 2],
        "rows_recorded": len(res.time),
    }


# ---------------------------------------------------------------------- bridge floor
_NULL_SLAVE = """
from pythonfmu import Fmi2Causality, Fmi2Slave, Real


class VargainBenchNull(Fmi2Slave):
    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.x = 0.0
        self.y = 0.0
        self.register_variable(Real("x", causality=Fmi2Causality.input))
        self.register_variable(Real("y", causality=Fmi2Causality.output))

    def do_step(self, current_time, step_size):
        return True
"""


def bench_bridge_floor(calls: int = 20000) -> dict[str, Any]:
    """Cost of one FMI call into a pythonfmu FMU whose Python does nothing.

    A one-input, one-output pythonfmu slave (pythonfmu's own ``get_real`` /
    ``set_real``, an empty ``do_step``) is built in a temporary folder and
    called through fmpy's raw ctypes functions, as :class:`System` calls them:
    the part of every FMI call that no vargain code can remove.

    Runs in a child process: once a pythonfmu FMU is loaded, its ``resources/``
    folder (with pythonfmu's runtime files but no builder binaries) is first on
    ``sys.path`` and shadows the installed pythonfmu, so the build must happen in
    a process that has not loaded one.
    """
    code = (
        "import json, sys; from orchestrator.benchmarks.harness import _bridge_floor_child; "
        "print(json.dumps(_bridge_floor_child(int(sys.argv[1]))))"
    )
    proc = subprocess.run(
        [sys.executable, "-c", code, str(calls)],
        capture_output=True,
        text=True,
        timeout=600,
        check=False,
    )
    if proc.returncode != 0:
        raise RuntimeError(f"bridge-floor child failed: {(proc.stderr or proc.stdout)[-1000:]}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def _bridge_floor_child(calls: int) -> dict[str, Any]:
    import shutil as _shutil
    import tempfile

    from pythonfmu.builder import FmuBuilder

    with tempfile.TemporaryDirectory(prefix="vargain-bench-null-") as tmp:
        script = Path(tmp) / "vargain_bench_null.py"
        script.write_text(_NULL_SLAVE)
        fmu = Path(FmuBuilder.build_FMU(script, dest=tmp))
        per = _floor_of(fmu, Path(tmp) / "unzip", calls)
        # the same FMU with vargain's front library as its Linux binary (what vargain
        # ships): one more indirect call per fmi2 call
        try:
            from orchestrator.fmu_build import native

            front = Path(tmp) / "front" / fmu.name
            front.parent.mkdir()
            _shutil.copy(fmu, front)
            shim = native.compile_teardown_shim(Path(tmp) / "front.so")
            native.install_shim(front, shim, "VargainBenchNull")
        except Exception as exc:  # noqa: BLE001 - no compiler: report the stock figures only
            per["front_library"] = {"error": str(exc)[:300]}
            return per
        per["front_library"] = _floor_of(front, Path(tmp) / "unzip-front", calls)
        per["front_library"].pop("front_library", None)
    return per


def _floor_of(fmu: Path, unzipdir: Path, calls: int) -> dict[str, Any]:
    """Per-call cost of getReal(1)/setReal(1)/doStep on an empty FMU: fmpy's argtypes
    functions (as the master called them before) and the master's path."""
    import ctypes

    from fmpy import extract, read_model_description
    from fmpy.fmi2 import FMU2Slave

    from orchestrator.engine.master import fast_library

    md = read_model_description(str(fmu))
    unzip = extract(str(fmu), unzipdir=str(unzipdir))
    slave = FMU2Slave(
        guid=md.guid,
        unzipDirectory=unzip,
        modelIdentifier=md.coSimulation.modelIdentifier,
        instanceName="null",
    )
    slave.instantiate()
    try:
        slave.setupExperiment(startTime=0.0)
        slave.enterInitializationMode()
        slave.exitInitializationMode()
        vr_in = (ctypes.c_uint * 1)(0)
        vr_out = (ctypes.c_uint * 1)(1)
        value = (ctypes.c_double * 1)(0.0)
        get, set_, step, c = (
            slave.dll.fmi2GetReal,
            slave.dll.fmi2SetReal,
            slave.dll.fmi2DoStep,
            slave.component,
        )
        lib = fast_library(slave.dll, gil=True)  # the master's path (System.call_plan)
        fget, fset, fstep = lib.fmi2GetReal, lib.fmi2SetReal, lib.fmi2DoStep
        cp, one = ctypes.c_void_p(c), ctypes.c_size_t(1)
        tc, hc, yes = ctypes.c_double(0.0), ctypes.c_double(0.0025), ctypes.c_int(1)
        fmpy_calls = (
            ("getReal_us", get, (c, vr_out, 1, value)),
            ("setReal_us", set_, (c, vr_in, 1, value)),
            ("doStep_us", step, (c, 0.0, 0.0025, 1)),
        )
        fast_calls = (
            ("getReal_us", fget, (cp, vr_out, one, value)),
            ("setReal_us", fset, (cp, vr_in, one, value)),
            ("doStep_us", fstep, (cp, tc, hc, yes)),
        )
        # minimum over blocks (a shared, noisy host), fmpy and fast paths interleaved
        per: dict[str, Any] = {k: math.inf for k, _, _ in fmpy_calls}
        fast: dict[str, Any] = dict(per)
        block = max(1, calls // 10)
        pc = time.perf_counter
        for _ in range(10):
            for out, table in ((per, fmpy_calls), (fast, fast_calls)):
                for key, fn, args in table:
                    t0 = pc()
                    for _ in range(block):
                        fn(*args)
                    out[key] = min(out[key], (pc() - t0) / block * 1e6)
        slave.terminate()
    finally:
        slave.freeInstance()
    # a step of the three-FMU loop makes 3 doStep, 3 getReal and 2 setReal calls
    per["per_step_us"] = 3 * per["doStep_us"] + 3 * per["getReal_us"] + 2 * per["setReal_us"]
    fast["per_step_us"] = 3 * fast["doStep_us"] + 3 * fast["getReal_us"] + 2 * fast["setReal_us"]
    per["fast_path"] = fast  # the master's calls (PyDLL, prebuilt arguments)
    return per


# ---------------------------------------------------------------------- machine
def machine_info() -> dict[str, Any]:
    cpu = ""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        cpu = platform.processor()
    from importlib.metadata import PackageNotFoundError, version

    pkgs = {}
    for p in ("numpy", "pin", "fmpy", "pythonfmu", "libcosimpy", "scipy"):
        try:
            pkgs[p] = version(p)
        except PackageNotFoundError:
            pkgs[p] = None
    return {
        "cpu": cpu,
        "cores": os.cpu_count(),
        "python": platform.python_version(),
        "platform": platform.platform(),
        "packages": pkgs,
    }


# ---------------------------------------------------------------------- CLI
#: The sections of :func:`run_all` (``vargain bench --only``).
SECTIONS = (
    "systems",
    "rtf",
    "breakdown",
    "boundary",
    "fmpy_loop",
    "libcosim",
    "bridge_floor",
    "memory",
)


def run_all(
    fmu_dir: Path,
    repeats: int = 5,
    quick: bool = False,
    fmu_kind: str = "pythonfmu",
    baseline: dict[str, Any] | None = None,
    only: tuple[str, ...] = SECTIONS,
) -> dict[str, Any]:
    """The figures of ``only``; ``fmu_kind`` for all but ``systems`` (both kinds)."""
    from orchestrator.fmu_build import build_all
    from orchestrator.fmu_build.standalone import build_all_standalone

    build_all(Path(fmu_dir))
    build_all_standalone(Path(fmu_dir))
    short = 2.0 if quick else None
    out: dict[str, Any] = {"machine": machine_info(), "fmu_kind": fmu_kind}
    if "systems" in only:
        out["systems"] = [
            bench_systems("sofpd-vs-pd", "sofpd", fmu_dir, repeats, short or 5.0, baseline)
        ]
    for exp_name, run in CASES:
        if "rtf" in only:
            for mode in ("sampled", "jacobi"):
                out.setdefault("rtf", []).append(
                    bench_rtf(exp_name, run, mode, fmu_dir, repeats, short, fmu_kind)
                )
        if "breakdown" in only:
            out.setdefault("breakdown", []).append(
                bench_breakdown(exp_name, run, fmu_dir, short or 5.0, fmu_kind)
            )
        if "boundary" in only:
            out.setdefault("boundary", []).append(
                bench_boundary(exp_name, run, fmu_dir, repeats, short, fmu_kind)
            )
    if "fmpy_loop" in only:
        out["fmpy_loop"] = [
            bench_fmpy_loop("sofpd-vs-pd", "sofpd", fmu_dir, repeats, short, fmu_kind)
        ]
    if "libcosim" in only:
        out["libcosim"] = [
            bench_libcosim("sofpd-vs-pd", "sofpd", fmu_dir, min(repeats, 3), short or 5.0, fmu_kind)
        ]
    if "bridge_floor" in only:
        out["bridge_floor"] = bench_bridge_floor(5000 if quick else 20000)
    if "memory" in only:
        out["memory"] = bench_memory(fmu_dir, runs=20 if quick else 100, fmu_kind=fmu_kind)
    out["machine"]["load_end"] = _load()
    return out


def format_systems(row: dict[str, Any]) -> list[str]:
    """The side-by-side rows of :func:`bench_systems` as text lines."""
    lb, la = row["load_before"], row["load_after"]
    lines = [
        f"{row['experiment']}/{row['run']}, {row['steps']} steps of 2.5 ms, median of "
        f"{row['repeats']} interleaved repeats; load average {lb['load_1min']:.1f} -> "
        f"{la['load_1min']:.1f} (1 min)",
        f"  {'row':<40}{'us/step':>9}{'/ floor':>9}",
    ]
    labels = {
        "floor": "floor: cores in a C loop, no FMI",
        "pythonfmu": "pythonfmu system, our master",
        "standalone": "standalone system, our master",
        "libcosim": "libcosim, standalone FMUs",
        "fmpy_loop": "naive fmpy loop, standalone FMUs",
    }
    for key in SYSTEM_ROWS:
        r = row["rows"][key]
        if "us_per_step" not in r:
            lines.append(f"  {labels[key]:<40}  not measured ({r.get('error')})")
            continue
        ratio = 1.0 if key == "floor" else row["ratios"][f"{key}/floor"]
        lines.append(f"  {labels[key]:<40}{r['us_per_step']:>9.1f}{ratio:>8.2f}x")
    goal = row["goal_standalone_over_floor"]
    verdict = "met" if row["ratios"]["standalone/floor"] <= goal else "NOT met"
    lines.append(
        f"  standalone / floor {row['ratios']['standalone/floor']:.2f}x (goal <= {goal:g}x: "
        f"{verdict}); pythonfmu / standalone {row['ratios']['pythonfmu/standalone']:.2f}x"
    )
    paired = row.get("paired_ratios", {})
    if paired:
        lines.append(
            "  median of the per-repeat ratios to the floor: "
            + ", ".join(f"{k} {v:.2f}x" for k, v in paired.items())
        )
    if "pythonfmu/previous" in row["ratios"]:
        lines.append(
            f"  pythonfmu / previous {row['ratios']['pythonfmu/previous']:.2f}x (previous "
            f"{row['previous_pythonfmu_us_per_step']:.1f} us/step, another run)"
        )
    if row["floor_missing"]:
        lines.append(
            f"  the floor leaves out {', '.join(row['floor_missing'])} (no standalone model)"
        )
    else:
        lines.append(
            f"  floor vs standalone system: max |q| difference at the end "
            f"{row['floor_vs_standalone_max_abs_q']:.1e} rad"
        )
    return lines


def format_table(res: dict[str, Any]) -> str:
    m = res["machine"]
    lines = [f"machine: {m['cpu']}, {m['cores']} cores, Python {m['python']}", ""]
    for row in res.get("systems", []):
        lines += [*format_systems(row), ""]
    if set(res) - {"machine", "fmu_kind", "systems"}:
        lines.append(f"the figures below: {res.get('fmu_kind', 'pythonfmu')} FMUs")
    if res.get("rtf"):
        lines.append(f"{'case':<28}{'mode':<9}{'stop s':>7}{'wall s':>9}{'RTF':>8}{'us/step':>9}")
    for r in res.get("rtf", []):
        lines.append(
            f"{r['experiment'] + '/' + r['run']:<28}{r['mode']:<9}{r['stop_time']:>7g}"
            f"{r['wall_s']:>9.3f}{r['rtf']:>8.1f}{r['us_per_step']:>9.1f}"
        )
    for b in res.get("breakdown", []):
        lines += [
            "",
            f"per-step breakdown, {b['experiment']}/{b['run']} (sampled), "
            f"{b['us_per_step_total']:.1f} us/step:",
        ]
        for k, v in b["groups_us_per_step"].items():
            lines.append(f"  {k:<36}{v:8.1f} us")
        lines.append(
            "  calls: " + ", ".join(f"{k} {v:.1f}" for k, v in b["calls_us_per_step"].items())
        )
    lines.append("")
    for b in res.get("boundary", []):
        lines.append(
            f"FMU boundary {b['experiment']}/{b['run']}: FMU {b['fmu_wall_s']:.3f} s / "
            f"plain {b['plain_wall_s']:.3f} s = {b['ratio']:.2f}x "
            f"(max |q_fmu - q_plain| = {b['max_abs_q_difference']:.1e} rad)"
        )
    for c in res.get("fmpy_loop", []):
        lines.append(
            f"hand-written fmpy loop {c['experiment']}/{c['run']}: {c['fmpy_loop_wall_s']:.3f} s, "
            f"ours (sampled) {c['master_wall_s']:.3f} s: ours {c['ratio']:.2f}x faster "
            f"(same trace: {c['same_trace']})"
        )
    fl = res.get("bridge_floor")
    if fl:
        lines.append(
            f"pythonfmu bridge floor (empty FMU): getReal {fl['getReal_us']:.2f}, setReal "
            f"{fl['setReal_us']:.2f}, doStep {fl['doStep_us']:.2f} us per call = "
            f"{fl['per_step_us']:.1f} us per 3-FMU step (3 doStep + 3 getReal + 2 setReal), "
            "fmpy argtypes"
        )
        fa = fl.get("fast_path")
        if fa:
            lines.append(
                f"  master's path (PyDLL, prebuilt args): getReal {fa['getReal_us']:.2f}, "
                f"setReal {fa['setReal_us']:.2f}, doStep {fa['doStep_us']:.2f} us per call = "
                f"{fa['per_step_us']:.1f} us per 3-FMU step"
            )
        fr = fl.get("front_library", {})
        if "fast_path" in fr:
            ff = fr["fast_path"]
            lines.append(
                f"  same FMU with vargain's front library (master's path): getReal "
                f"{ff['getReal_us']:.2f}, setReal {ff['setReal_us']:.2f}, doStep "
                f"{ff['doStep_us']:.2f} us per call = {ff['per_step_us']:.1f} us per 3-FMU step"
            )
    for c in res.get("libcosim", []):
        if "speedup" in c:
            lines.append(
                f"libcosim {c['experiment']}/{c['run']} ({c['stop_time']:g} s): "
                f"libcosim {c['libcosim_wall_s']:.3f} s, ours (jacobi) "
                f"{c['ours_jacobi_wall_s']:.3f} s: ours {c['speedup']:.2f}x faster"
            )
        else:
            lines.append(f"libcosim: not measured ({c.get('error', '')[:300]})")
    mm = res.get("memory")
    if mm is None:
        return "\n".join(lines)
    lines.append(
        f"memory: {mm['runs']} x {mm['stop_time']:g} s runs: RSS "
        f"{mm['rss_start_mb']:.1f} -> {mm['rss_end_mb']:.1f} MB "
        f"(growth {mm['rss_growth_mb']:+.1f} MB), peak RSS {mm['peak_rss_mb']:.1f} MB"
    )
    return "\n".join(lines)


def _sections(only: str | None) -> tuple[str, ...]:
    if not only:
        return SECTIONS
    names = tuple(n.strip() for n in only.split(",") if n.strip())
    bad = [n for n in names if n not in SECTIONS]
    if bad or not names:
        raise ConfigurationError(
            f"--only takes a comma-separated list of {', '.join(SECTIONS)}; got {only!r}"
        )
    return names


def bench_cli(args: Any) -> int:
    """``vargain bench [--json] [--repeats N] [--quick] [--fmus DIR] [--long S]
    [--fmu-kind K] [--baseline JSON]``."""
    kind = getattr(args, "fmu_kind", "pythonfmu")
    if getattr(args, "long", None):
        from orchestrator.fmu_build import build_all

        build_all(Path(args.fmus))
        res = bench_long_run(Path(args.fmus), stop=float(args.long), fmu_kind=kind)
        if args.json:
            print(json.dumps(res, indent=1))
        else:
            print(
                f"long run sofpd-vs-pd/sofpd: {res['stop_time']:g} s simulated, {res['steps']} "
                f"steps, completed={res['completed']}, wall {res['wall_s']:.1f} s "
                f"(RTF {res['rtf']:.1f}); RSS {res['rss_start_mb']:.1f} -> "
                f"{res['rss_end_mb']:.1f} MB (max {res['rss_max_mb']:.1f}, growth "
                f"{res['rss_growth_mb']:+.1f} MB, second half {res['rss_growth_second_half_mb']:+.1f} MB)"
            )
        return 0
    repeats = max(1, int(args.repeats))
    if args.quick:
        repeats = min(repeats, 2)
    baseline = None
    if getattr(args, "baseline", None):
        try:
            baseline = json.loads(Path(args.baseline).read_text())
        except (OSError, ValueError) as exc:
            raise ConfigurationError(
                f"--baseline must be a `vargain bench --json` output; cannot read "
                f"{args.baseline}: {exc}"
            ) from None
    res = run_all(
        Path(args.fmus),
        repeats=repeats,
        quick=bool(args.quick),
        fmu_kind=kind,
        baseline=baseline,
        only=_sections(getattr(args, "only", None)),
    )
    if args.json:
        print(json.dumps(res, indent=1))
    else:
        print(format_table(res))
    return 0
