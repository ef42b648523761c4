"""Issue 23, isolation rows (pythonfmu FMUs: they share the host's Python).

* two builds of ``pd2`` in one process -- the shipped one and a copy whose law returns
  2 tau -- each give their own result, in both load orders, in a C host and through fmpy,
  also after the host imported ``controller_fmu`` itself;
* ``fmpy.simulate_fmu`` twice in one process gives the same result twice, and nothing of
  the freed FMUs stays reachable (no module of the host bound to a deleted folder);
* 1000 ``fmpy.simulate_fmu`` calls in one process: RSS growth and the mappings of the
  FMUs' libraries stay under documented bounds.
"""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import hostile_calls as hc
import pytest

pytestmark = [pytest.mark.hostile, pytest.mark.fmu]

#: pd2 with qd[1] = 0.5 and everything else 0: tau[1] = K_p[1] * 0.5 (Table 6, K_p[1] = 190).
TAU_SHIPPED, TAU_DOUBLED = 95.0, 190.0
SIMULATE_CALLS = 1000
WARM_UP_CALLS = 20
#: RSS growth allowed over SIMULATE_CALLS calls after a warm-up (KiB): the bound
#: docs/fmus.md documents, 64 KiB per call (pythonfmu 0.7's own per-instantiate
#: allocations; measured ~21 KiB per call on pd2).
RSS_GROWTH_BOUND_KIB = 64 * SIMULATE_CALLS
#: New mappings of an FMU binary allowed over those calls (nothing of a freed FMU stays).
MAPPINGS_GROWTH_BOUND = 0

_LAW = re.compile(r"return\s+LawOutput\(\s*tau\s*=\s*tau\s*,")


def doubled_pd_copy(fmu: hc.Fmu, where: Path) -> hc.Fmu:
    """Extract ``fmu`` again and make its PD law return 2 tau.

    The law is found where the FMU ships it: every Python file under ``resources/``
    defining ``class PdLaw`` has the ``return LawOutput(tau=tau, ...)`` of that class
    rewritten to ``tau=2.0 * tau``.  Where its compiled core loads, the PD law runs
    in ``laws_core.c``, not in that Python: the copy drops its compiled laws core
    (a missing library is no library: the Python path runs), so what runs is the
    copy's own patched law, while the shipped FMU runs its own compiled core.
    """
    copy = hc.extract(fmu.path, where, fmu.kind)
    patched = []
    for py in sorted((copy.root / "resources").rglob("*.py")):
        text = py.read_text()
        start = text.find("class PdLaw")
        if start < 0:
            continue
        body = text[start:]
        end = re.search(r"\nclass ", body[1:])
        cls = body if end is None else body[: end.start() + 1]
        new_cls, n = _LAW.subn("return LawOutput(tau=2.0 * tau,", cls, count=1)
        if n:
            py.write_text(text[:start] + new_cls + text[start + len(cls) :])
            patched.append(py)
    for lib in (copy.root / "resources").rglob("laws_core.*.so"):
        lib.unlink()
    for cache in (copy.root / "resources").rglob("__pycache__"):
        for pyc in cache.glob("*.pyc"):
            pyc.unlink()
    assert patched, f"no PD law (class PdLaw returning LawOutput(tau=tau, ...)) in {copy.root}"
    return copy


@pytest.fixture(scope="module")
def two_pd2(pythonfmu_fmus, tmp_path_factory) -> tuple[hc.Fmu, hc.Fmu]:
    shipped = pythonfmu_fmus.get("pd2")
    return shipped, doubled_pd_copy(shipped, tmp_path_factory.mktemp("pd2_doubled"))


CASES = {
    "c-shipped-first": ("c", False, False),
    "c-doubled-first": ("c", True, False),
    "fmpy-shipped-first": ("fmpy", False, False),
    "fmpy-doubled-first": ("fmpy", True, False),
    "fmpy-after-host-import": ("fmpy", False, True),
    "fmpy-doubled-first-after-host-import": ("fmpy", True, True),
}


@pytest.mark.parametrize("case", list(CASES))
def test_two_builds_of_one_fmu_each_run_their_own_code(two_pd2, script_host, case: str) -> None:
    driver, doubled_first, host_import = CASES[case]
    shipped, doubled = two_pd2
    order = [(doubled, TAU_DOUBLED), (shipped, TAU_SHIPPED)]
    if not doubled_first:
        order.reverse()
    s = hc.Script()
    if host_import:
        s.raw("pyimport controller_fmu")
    for i, (fmu, _) in enumerate(order):
        s.load(i, fmu).inst(i, i, f"build{i}").init(i).set(i, {"qd[1]": 0.5})
        s.run(i, 3, 0.0025, ["tau[1]"])
    for i in range(len(order)):
        s.term_free(i)
    run = hc.run_script(s, host=script_host, driver=driver)
    hc.assert_sound(run)
    got = [run.one("run", i).rows[-1][0] for i in range(len(order))]
    want = [tau for _, tau in order]
    assert got == want, (
        f"tau[1] of ({', '.join(f.root.name for f, _ in order)}): {got}, want {want}"
    )


_SIMULATE_TWICE = r"""
import json, sys
from pathlib import Path
import fmpy
import numpy as np
path = sys.argv[1]
r = [fmpy.simulate_fmu(path, stop_time=0.05, step_size=0.0025, output_interval=0.0025)
     for _ in range(2)]
import gc
gc.collect()  # a freed instance in a reference cycle goes at the next collection
stale = sorted({m.__file__ for m in list(sys.modules.values())
                if getattr(m, "__file__", None) and not Path(m.__file__).exists()})
import vargain
print(json.dumps({
    "same": bool(all(np.array_equal(r[0][n], r[1][n]) for n in r[0].dtype.names)),
    "rows": [len(x) for x in r],
    "stale": stale,
    "vargain": vargain.__file__,
}))
"""


@pytest.mark.parametrize("target", ["plant_cicese2", "sofpd2"])
def test_simulate_fmu_twice_in_one_process(pythonfmu_fmus, target: str) -> None:
    path = pythonfmu_fmus.path(target)
    p = subprocess.run(
        [sys.executable, "-c", _SIMULATE_TWICE, str(path)],
        capture_output=True,
        text=True,
        env=hc.fmpy_env(),
        timeout=hc.TIMEOUT,
        check=False,
    )
    assert p.returncode == 0 and p.stdout.strip(), f"exit {p.returncode}\n{p.stderr[-3000:]}"
    out = json.loads(p.stdout.strip().splitlines()[-1])
    assert out["rows"][0] == out["rows"][1] and out["same"], out
    assert out["stale"] == [], f"modules bound to deleted folders: {out['stale']}"
    assert Path(out["vargain"]).exists(), out["vargain"]


_SIMULATE_MANY = r"""
import json, sys
import fmpy, psutil
path, warm, n = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
proc = psutil.Process()
def mappings():
    with open("/proc/self/maps") as f:
        return sum("libpythonfmu-export" in line or "Fmu.so" in line for line in f)
def once():
    fmpy.simulate_fmu(path, stop_time=0.01, step_size=0.0025, output_interval=0.0025)
for _ in range(warm):
    once()
rss0, maps0 = proc.memory_info().rss, mappings()
for _ in range(n):
    once()
print(json.dumps({"rss_kib": (proc.memory_info().rss - rss0) / 1024,
                  "mappings": mappings() - maps0}))
"""


@pytest.mark.slow
def test_simulate_fmu_1000_times_stays_within_the_memory_bound(pythonfmu_fmus) -> None:
    path = pythonfmu_fmus.path("pd2")
    p = subprocess.run(
        [sys.executable, "-c", _SIMULATE_MANY, str(path), str(WARM_UP_CALLS), str(SIMULATE_CALLS)],
        capture_output=True,
        text=True,
        env=hc.fmpy_env(),
        timeout=900,
        check=False,
    )
    assert p.returncode == 0, f"exit {p.returncode}\n{p.stderr[-3000:]}"
    out = json.loads(p.stdout.strip().splitlines()[-1])
    assert out["mappings"] <= MAPPINGS_GROWTH_BOUND, out
    assert out["rss_kib"] <= RSS_GROWTH_BOUND_KIB, out
