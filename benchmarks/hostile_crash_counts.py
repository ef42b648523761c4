"""Crash counts of the hostile-host cases (issue 23), each case in many fresh processes.

    python benchmarks/hostile_crash_counts.py [--fmus DIR] [--kind K] [--driver c|fmpy]
        [-n 20] [--timeout 60] [--loop-timeout 10] [--only TEXT] [CASE ...]

Each case is a script of raw FMI calls from the hostile-host suite (``tests/hostile``):
the misuse (on ``pd2``; ``@plant_cicese2``: on the plant), then three ordinary
instantiate/step/free cycles in the same process.  It is run ``-n`` times, each in a
fresh C-host process (``tests/data/fmi2_script_host.c``, the standard ``vfprintf``
logger; ``--driver fmpy``: ``tests/hostile/fmpy_driver.py``).  The table gives per case
the processes, how many died by a signal (which signals), how many hung (killed at
``--timeout`` s; ``--loop-timeout`` for the ``loop:`` cases, whose calls never return
where they are not bounded), how many did not reach the end of the script otherwise, and
the statuses the case's call returned (``3x2`` = fmi2Error twice).  The FMUs are those
of ``--fmus`` (default ``fmus/``; run ``vargain build`` first) and of its
``standalone/`` folder where it has FMUs (``--kind`` picks one kind).
"""

from __future__ import annotations

import argparse
import collections
import signal
import sys
import tempfile
from collections.abc import Callable
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "tests" / "hostile"))

import hostile_calls as hc  # noqa: E402
import pytest  # noqa: E402  (the suite's case builders skip where an FMU lacks a variable)
import test_hostile_compiled_libraries as test_compiled_libraries  # noqa: E402
import test_hostile_data_faults as test_data_faults  # noqa: E402
import test_hostile_misuse as test_misuse  # noqa: E402


class _Extracted:
    """``get(name)``: the FMU ``name`` of one kind, extracted once."""

    def __init__(self, kind: str, folder: Path, scratch: Path) -> None:
        self.kind, self.folder, self.scratch = kind, folder, scratch
        self.cache: dict[str, hc.Fmu] = {}

    def __call__(self, name: str) -> hc.Fmu:
        if name not in self.cache:
            path = self.folder / f"{name}.fmu"
            self.cache[name] = hc.extract(path, self.scratch / name, self.kind)
        return self.cache[name]


Case = Callable[["_Extracted", Path], tuple[hc.Script, str]]


def _misuse(name: str, target: str = "pd2") -> Case:
    def build(get: _Extracted, scratch: Path) -> tuple[hc.Script, str]:
        fmu = get(target)
        s = hc.Script().load(0, fmu)
        if name in test_misuse.NEEDS_PARTNER:
            partners = test_misuse.PARTNER[target]
            have = [p for p in partners if (get.folder / f"{p}.fmu").is_file()]
            s.load(1, get(have[0] if have else partners[0]))
        s.inst(0, 0, "victim").setup(0).call("enter", 0)
        if name in test_misuse.IN_INITIALIZATION:
            cmds, _ = test_misuse.MISUSES[name](s, fmu)
            s.call("exit", 0)
        else:
            s.call("exit", 0).set(0, hc.typical_inputs(fmu))
            cmds, _ = test_misuse.MISUSES[name](s, fmu)
        for slot in sorted(s.of):
            s.free(slot)
        return hc.fresh_cycles(s, 0, 3), cmds

    return build


def _injection(get: _Extracted, scratch: Path) -> tuple[hc.Script, str]:
    fmu = get("pd2")
    s = hc.Script().load(0, fmu).inst(0, 0, "victim").init(0)
    data = b"%s%s%s%s%n%n%s\xff" + test_data_faults.INJECTION.encode()
    s.buf(1, data).call("deser", 0, 1, 2).call("setstate", 0, 2).free(0)
    return hc.fresh_cycles(s, 0, 3), "deser|setstate"


def _instantiate(**bad: str | None) -> Case:
    def build(get: _Extracted, scratch: Path) -> tuple[hc.Script, str]:
        fmu = get("pd2")
        args = {"name": "badinst", "guid": True, "uri": True, **bad}
        s = hc.Script().load(0, fmu).inst(0, 0, args["name"], guid=args["guid"], uri=args["uri"])
        return hc.fresh_cycles(s, 0, 3), "inst"

    return build


def _corrupted_core(how: str) -> Case:
    def build(get: _Extracted, scratch: Path) -> tuple[hc.Script, str]:
        shipped = get("sofpd2")
        where = scratch / f"sofpd2-{how}"
        if not where.exists():
            hc.extract(shipped.path, where, shipped.kind)
            for lib in sorted((where / "resources").rglob("*.so")):
                test_compiled_libraries._corrupt(lib, how)
        copy = hc.describe(shipped.path, where, shipped.kind)
        return hc.fresh_cycles(test_compiled_libraries._cycle(copy), 0, 2), "exit|run"

    return build


def _loop(case: str) -> Case:
    def build(get: _Extracted, scratch: Path) -> tuple[hc.Script, str]:
        name, params, h, _ = test_data_faults.LOOPS[case]
        fmu = get(name)
        s = hc.Script().load(0, fmu).inst(0, 0, "loop").init(0, params)
        s.set(0, hc.typical_inputs(fmu)).run(0, 4, h, fmu.names("output", "Real")[:1]).free(0)
        return hc.fresh_cycles(s, 0, 1), "exit|run"

    return build


CASES: dict[str, Case] = {
    **{f"misuse:{m}": _misuse(m) for m in test_misuse.MISUSES},
    **{f"misuse:{m}@plant_cicese2": _misuse(m, "plant_cicese2") for m in test_misuse.MISUSES},
    "format:state_bytes": _injection,
    "instantiate:uri_does_not_exist": _instantiate(uri="file:///nonexistent/vargain"),
    "instantiate:uri_null": _instantiate(uri=None),
    "instantiate:name_null": _instantiate(name=None),
    "core:truncated": _corrupted_core("truncated"),
    "core:bit_flipped": _corrupted_core("bit_flipped"),
    **{f"loop:{c}": _loop(c) for c in test_data_faults.LOOPS},
}


def _statuses(run: hc.Run, cmds: str) -> list[str]:
    calls = [c for c in run.calls if c.slot == 0 and c.cmd in cmds.split("|")]
    bad = [c for c in calls if c.status not in (hc.OK, hc.WARNING)] or calls[:1]
    if not bad:
        return ["-"]
    c = bad[0]
    if c.cmd == "inst":
        return ["NULL" if c.ptr is False else "ptr" if c.ptr else "no-return"]
    return [str(c.status) if c.status is not None else "no-return"]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("cases", nargs="*", help=f"default: all of {', '.join(CASES)}")
    ap.add_argument("--only", default="", help="run the cases whose name contains this")
    ap.add_argument("--fmus", type=Path, default=ROOT / "fmus")
    ap.add_argument("--kind", choices=["all", "pythonfmu", "standalone"], default="all")
    ap.add_argument("--driver", choices=["c", "fmpy"], default="c", help="the host (default c)")
    ap.add_argument("-n", type=int, default=20, help="processes per case (default 20)")
    ap.add_argument("--timeout", type=float, default=60.0, help="seconds before 'hung'")
    ap.add_argument("--loop-timeout", type=float, default=10.0, help="the same, loop: cases")
    args = ap.parse_args()
    unknown = [c for c in args.cases if c not in CASES]
    if unknown:
        ap.error(f"unknown cases {unknown}; known: {', '.join(CASES)}")
    kinds = {"pythonfmu": args.fmus}
    if sorted((args.fmus / "standalone").glob("*.fmu")):
        kinds["standalone"] = args.fmus / "standalone"
    if args.kind != "all":
        kinds = {k: v for k, v in kinds.items() if k == args.kind}
    with tempfile.TemporaryDirectory(prefix="hostile-bench-") as tmp:
        scratch = Path(tmp)
        host = hc.compile_host(scratch)
        print(f"{'kind':<11} {'case':<42} {'processes':>9} {'crashed':>8} {'hung':>5} "
              f"{'other':>6}  statuses (signals)")  # fmt: skip
        for kind, folder in kinds.items():
            get = _Extracted(kind, folder, scratch / kind)
            for case in [c for c in args.cases or list(CASES) if args.only in c]:
                try:
                    script, cmds = CASES[case](get, get.scratch)
                except (FileNotFoundError, KeyError, pytest.skip.Exception) as exc:
                    print(f"{kind:<11} {case:<42} skipped: {exc}")
                    continue
                crashed, hung, other = 0, 0, 0
                statuses: collections.Counter[str] = collections.Counter()
                signals: collections.Counter[str] = collections.Counter()
                for _ in range(args.n):
                    limit = args.loop_timeout if case.startswith("loop:") else args.timeout
                    run = hc.run_script(script, host=host, driver=args.driver, timeout=limit)
                    statuses.update(_statuses(run, cmds))
                    if run.timed_out:
                        hung += 1
                    elif run.died_by_signal:
                        crashed += 1
                        signals[signal.Signals(run.died_by_signal).name] += 1
                    elif not run.sound:
                        other += 1
                st = " ".join(f"{k}x{v}" for k, v in sorted(statuses.items()))
                sg = " ".join(f"{k}x{v}" for k, v in sorted(signals.items()))
                print(
                    f"{kind:<11} {case:<42} {args.n:>9} {crashed:>8} {hung:>5} {other:>6}  "
                    f"{st}{f' ({sg})' if sg else ''}",
                    flush=True,
                )
    return 0


if __name__ == "__main__":
    sys.exit(main())
