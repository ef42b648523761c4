"""vargain's front library answers what a host sends wrongly (``fmi2_teardown_shim.c``).

Every case runs a scripted C host (``front_host.c``, compiled here against fmpy's FMI
2.0 headers; its logger is the usual ``vfprintf`` one) or fmpy in a subprocess, so
that a crash is a failed assertion on the exit status.  ``probe_fmu`` is a minimal
pythonfmu FMU with the front library whose step fails on request: on purpose after
logging the reason (the vargain adapter's contract), or with a bare exception (an
instance pythonfmu really loses) -- independent of the vargain adapter.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import textwrap
import zipfile
from pathlib import Path

import fmu_helpers
import pytest

from orchestrator.fmu_build import native

pytestmark = [
    pytest.mark.fmu,
    pytest.mark.skipif(not sys.platform.startswith("linux"), reason="Linux binaries"),
]

HOST_SOURCE = Path(__file__).with_name("front_host.c")

#: A deliberately hostile log text: printf conversions that read (``%s``) and write
#: (``%n``) arguments the host was never given.
HOSTILE = "%s%s%s%s%n%n%x%p"


@pytest.fixture(scope="module")
def front_host(tmp_path_factory: pytest.TempPathFactory) -> Path:
    if shutil.which("gcc") is None:
        pytest.skip("needs gcc")
    exe = tmp_path_factory.mktemp("front-host") / "front_host"
    subprocess.run(
        ["gcc", "-O1", "-Wall", "-Werror", f"-I{native.fmi2_include_dir()}", "-o", str(exe),
         str(HOST_SOURCE), "-ldl"],
        check=True,
    )  # fmt: skip
    return exe


_PROBE = '''
"""A probe FMU for the front library tests: its step fails on request."""
from pythonfmu import Fmi2Causality, Fmi2Slave, Fmi2Variability, Real
from pythonfmu.enums import Fmi2Status

_KEEP = []


class Probe(Fmi2Slave):
    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.mode = 0.0
        self.y = 0.0
        self.register_variable(
            Real("mode", causality=Fmi2Causality.parameter, variability=Fmi2Variability.tunable)
        )
        self.register_variable(Real("y", causality=Fmi2Causality.output))

    def do_step(self, current_time, step_size):
        if self.mode == 1.0:  # on purpose: log the reason, keep the instance usable, raise
            # a printf format without arguments, as pythonfmu passes it on: "%%" is one '%'
            self.log("step refused (100%% sure): HOSTILE", Fmi2Status.error, "logStatusError")
            _KEEP.append((self, type(self), self.log_queue))
            raise RuntimeError("deliberate")
        if self.mode == 2.0:  # a bare exception: pythonfmu releases the instance's objects
            raise RuntimeError("lost HOSTILE")
        self.y += step_size
        return True
'''.replace("HOSTILE", HOSTILE)


@pytest.fixture(scope="module")
def probe_fmu(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """``Probe.fmu``: the probe slave built by pythonfmu, with vargain's front library."""
    from pythonfmu.builder import FmuBuilder

    where = tmp_path_factory.mktemp("probe")
    script = where / "probe_slave.py"
    script.write_text(textwrap.dedent(_PROBE))
    try:
        shim = native.compile_teardown_shim(where / "front.so")
    except native.ShimUnavailableError as exc:
        pytest.skip(str(exc))
    try:
        fmu = FmuBuilder.build_FMU(script, dest=where)
    finally:
        sys.modules.pop("probe_slave", None)
        if str(where) in sys.path:
            sys.path.remove(str(where))
    native.install_shim(Path(fmu), shim, "Probe")
    return Path(fmu)


def _run(
    host: Path,
    fmu: Path,
    where: Path,
    calls: list[str],
    *,
    name: str = "probe",
    env: dict[str, str] | None = None,
) -> subprocess.CompletedProcess:
    """Extract ``fmu`` into ``where`` and run the scripted host on it.

    ``{variable}`` in a call is the variable's value reference (``[``/``]`` as ``_``).
    """
    from fmpy import read_model_description

    if not where.exists():
        with zipfile.ZipFile(fmu) as zf:
            zf.extractall(where)
    md = read_model_description(str(fmu), validate=False)
    vrs = {
        v.name.replace("[", "_").replace("]", "").replace(",", "_"): v.valueReference
        for v in md.modelVariables
    }
    so = where / "binaries" / "linux64" / f"{md.coSimulation.modelIdentifier}.so"
    args = [str(host), str(so), md.guid, (where / "resources").as_uri(), name]
    args += [c.format(**vrs) for c in calls]
    return subprocess.run(
        args,
        capture_output=True,
        text=True,
        env=env or fmu_helpers.c_host_env(),
        timeout=300,
        check=False,
    )


def _results(p: subprocess.CompletedProcess) -> list[str]:
    """The host's "CALL -> STATUS" lines."""
    return [line for line in p.stdout.splitlines() if " -> " in line]


def _ok(p: subprocess.CompletedProcess) -> None:
    assert p.returncode == 0 and p.stdout.rstrip().endswith("done"), (
        p.returncode, p.stdout[-2000:], p.stderr[-3000:]
    )  # fmt: skip


# ---------------------------------------------------------------- messages as data
def test_a_message_with_printf_conversions_reaches_a_vfprintf_host_as_text(
    front_host: Path, probe_fmu: Path, tmp_path: Path
) -> None:
    """The adapter-style error message and pythonfmu's own Fatal text, both with
    ``%s``/``%n`` in them, are printed literally by the host's vfprintf logger."""
    p = _run(
        front_host,
        probe_fmu,
        tmp_path / "x",
        ["inst", "setup", "enter", "exit", "sr:{mode}=1", "step:0:0.1", "free",
         "inst", "setup", "enter", "exit", "sr:{mode}=2", "step:0:0.1", "free"],
    )  # fmt: skip
    _ok(p)
    assert f"3 logStatusError: step refused (100% sure): {HOSTILE}\n" in p.stderr
    assert f"lost {HOSTILE}" in p.stderr  # pythonfmu's "Fatal py exception" text


def test_a_crafted_serialized_state_is_text_in_a_vfprintf_host(
    front_host: Path, fmu_dir: Path, tmp_path: Path
) -> None:
    """The issue's case: fmi2DeSerializeFMUstate of garbage bytes with ``%`` in them.

    Before, pythonfmu's Fatal message (which repeats the bytes) was the host's printf
    format: a segfault in the C host.  Now the bytes are printed, the call fails, and
    the process goes on with a fresh instance.
    """
    garbage = (b"\xff" + HOSTILE.encode() * 4).hex()
    p = _run(
        front_host,
        fmu_dir / "pd2.fmu",
        tmp_path / "pd2",
        ["inst", "setup", "enter", "exit", f"des:{garbage}", "free",
         "inst", "setup", "enter", "exit", "step:0:0.0025", "term", "free"],
    )  # fmt: skip
    _ok(p)
    results = _results(p)
    assert results[4].endswith((" -> 3", " -> 4")), results  # refused, never OK
    assert results[-3:] == ["step:0:0.0025 -> 0", "term -> 0", "free -> 0"]
    assert HOSTILE * 2 in p.stderr


# ---------------------------------------------------------------- fmi2Instantiate
_BAD_INSTANTIATE = {
    "inst:nullname": "instanceName must be a non-empty string",
    "inst:emptyname": "instanceName must be a non-empty string",
    "inst:nullguid": "fmuGUID must not be NULL",
    "inst:badguid": 'fmuGUID "{not-the-guid}" is not this FMU\'s',
    "inst:nullres": "fmuResourceLocation must not be NULL",
    "inst:res=http://example.org/r": "it is not a file: URI of a local folder",
    "inst:res=file:///no/such/folder": "the folder /no/such/folder does not exist",
    "inst:res=file:///tmp": "/tmp has no slavemodule.txt",
    "inst:res=file:///tmp/%zz": "it has an invalid %-escape",
    "inst:me": "this FMU supports co-simulation only",
    "inst:nullfuncs": None,  # nowhere to log: NULL, silently
    "inst:nulllogger": None,
}


def test_instantiate_refuses_bad_arguments_with_null_and_a_message(
    front_host: Path, probe_fmu: Path, tmp_path: Path
) -> None:
    """pythonfmu aborts (std::logic_error) or segfaults on each of these."""
    calls = list(_BAD_INSTANTIATE)
    p = _run(front_host, probe_fmu, tmp_path / "x", [*calls, "inst", "setup", "enter", "exit"])
    _ok(p)
    assert _results(p) == [f"{c} -> NULL" for c in calls] + [
        "inst -> instance", "setup -> 0", "enter -> 0", "exit -> 0"
    ]  # fmt: skip
    errors = [
        line for line in p.stderr.splitlines() if " 3 logStatusError: fmi2Instantiate: " in line
    ]
    expected = [m for m in _BAD_INSTANTIATE.values() if m]
    assert len(errors) == len(expected), errors
    for line, message in zip(errors, expected, strict=True):
        assert message in line, (line, message)


def test_instantiate_accepts_the_other_spellings_of_a_file_uri(
    front_host: Path, probe_fmu: Path, tmp_path: Path
) -> None:
    where = tmp_path / "with space"
    folder = where / "resources"
    p = _run(front_host, probe_fmu, where, ["inst"])  # extracts; file:///...%20...
    _ok(p)
    for uri in (f"file:{folder}", f"file://localhost{folder}", f"file://{folder}/"):
        p = _run(front_host, probe_fmu, where, [f"inst:res={uri}", "setup", "enter", "exit"])
        _ok(p)
        assert _results(p)[0] == f"inst:res={uri} -> instance", p.stderr


# ---------------------------------------------------------------- calls and arguments
def test_calls_out_of_sequence_and_bad_arguments_are_errors_in_the_front(
    front_host: Path, probe_fmu: Path, tmp_path: Path
) -> None:
    script = [
        "inst", "step:0:0.1", "gr:{y}", "setup", "enter", "gr:null", "garbage:gr", "gst:null",
        "sst:null", "sst:garbage", "des:null", "des:0", "ss:{y}=ff41", "ss:{y}=null", "exit",
        "gst", "ser:null", "ser:small", "ser", "des", "sst", "fst", "sst", "step:0:0.1", "term",
        "sr:{mode}=1", "free", "freed:gr",
    ]  # fmt: skip
    p = _run(front_host, probe_fmu, tmp_path / "x", script)
    _ok(p)
    got = [line.split(" -> ")[1] for line in _results(p)]
    want = ["instance", "3", "3", "0", "0", "3", "3", "3", "3", "3", "3", "3", "3", "3", "0",
            "0", "3", "3", "0", "0", "0", "0", "3", "0", "0", "3", "0", "3"]  # fmt: skip
    assert got == want, list(zip(script, got, strict=False))
    for text in (
        "fmi2DoStep is not allowed in state Instantiated",
        "fmi2GetReal is not allowed in state Instantiated",
        "fmi2GetReal: vr is NULL with nvr = 1",
        "fmi2GetFMUstate: FMUstate must not be NULL",
        "fmi2SetFMUstate: FMUstate (nil) is not a state of this FMU",
        "fmi2DeSerializeFMUstate: serializedState must not be NULL",
        "fmi2DeSerializeFMUstate: size is 0",
        "is not valid UTF-8",
        "is NULL",
        "fmi2SerializeFMUstate: the buffer has",
        "fmi2SetReal is not allowed in state Terminated",
    ):
        assert text in p.stderr, text
    assert p.stderr.count("fmi2SetFMUstate: FMUstate 0x") == 1  # the garbage pointer
    assert p.stderr.count("fmi2SetFMUstate: FMUstate (nil)") == 2  # NULL; freed (set to NULL)


def test_a_state_restores_the_call_sequence_state_it_was_taken_in(
    front_host: Path, probe_fmu: Path, tmp_path: Path
) -> None:
    """FMI 2.0: fmi2SetFMUstate restores the whole state, so a state taken right after
    fmi2Instantiate initializes again (what vargain's master does instead of
    fmi2Reset), and one taken after initialization steps in a reset instance."""
    before_init = ["inst", "gst", "setup", "enter", "exit", "step:0:0.1", "gr:{y}", "sst",
                   "gr:{y}", "setup", "enter", "exit", "step:0:0.1", "gr:{y}", "fst", "free"]  # fmt: skip
    p = _run(front_host, probe_fmu, tmp_path / "x", before_init)
    _ok(p)
    got = [line.split(" -> ")[1] for line in _results(p)]
    assert got == ["instance"] + ["0"] * 7 + ["3"] + ["0"] * 7, list(
        zip(before_init, got, strict=False)
    )
    assert (
        "fmi2GetReal is not allowed in state Instantiated" in p.stderr
    )  # restored: not initialized
    assert p.stdout.count(" = 0.10000000000000001\n") == 2  # the same first step again
    after_init = ["inst", "setup", "enter", "exit", "gst", "reset", "step:0:0.1", "sst",
                  "step:0:0.1", "gr:{y}", "fst", "free"]  # fmt: skip
    p = _run(front_host, probe_fmu, tmp_path / "y", after_init)
    _ok(p)
    got = [line.split(" -> ")[1] for line in _results(p)]
    assert got == ["instance", "0", "0", "0", "0", "0", "3", "0", "0", "0", "0", "0"], got
    assert "fmi2DoStep is not allowed in state Instantiated" in p.stderr


# ---------------------------------------------------------------- status and lost instances
_CYCLE = ["inst", "setup", "enter", "exit", "step:0:0.1", "gr:{y}", "term", "free"]


def test_a_deliberate_failure_is_fmi2error_and_the_instance_stays_usable(
    front_host: Path, probe_fmu: Path, tmp_path: Path
) -> None:
    """Logged fmi2Error, then pythonfmu's fmi2Fatal: the host sees fmi2Error (every
    call, not only doStep), and the instance goes on; 30 cycles in one process."""
    cycle = ["inst", "setup", "enter", "exit", "sr:{mode}=1", "step:0:0.1", "sr:{mode}=0",
             "step:0:0.1", "gr:{y}", "term", "free"]  # fmt: skip
    p = _run(front_host, probe_fmu, tmp_path / "x", ["loop:30", *cycle])
    _ok(p)
    got = [line.split(" -> ")[1] for line in _results(p)]
    assert got == ["instance", "0", "0", "0", "0", "3", "0", "0", "0", "0", "0"] * 30
    assert p.stdout.count(" = 0.10000000000000001\n") == 30  # the step after the refused one
    assert " 4 " not in p.stderr and "Fatal py exception" not in p.stderr  # debug only


def test_a_real_fatal_marks_the_instance_lost_and_the_process_stays_sound(
    front_host: Path, probe_fmu: Path, tmp_path: Path
) -> None:
    """A bare exception (pythonfmu released the instance's objects): fmi2Fatal once, then
    fmi2Error from the front for every call but fmi2FreeInstance, which frees nothing
    of pythonfmu's.  Forwarding the free released the objects twice: later cycles in
    the same process crashed."""
    lost = ["inst", "setup", "enter", "exit", "sr:{mode}=2", "step:0:0.1", "gr:{y}",
            "step:0:0.1", "reset", "free"]  # fmt: skip
    p = _run(front_host, probe_fmu, tmp_path / "x", ["loop:30", *lost, *_CYCLE])
    _ok(p)
    got = [line.split(" -> ")[1] for line in _results(p)]
    assert got == (["instance", "0", "0", "0", "0", "4", "3", "3", "3", "0"]
                   + ["instance", "0", "0", "0", "0", "0", "0", "0"]) * 30  # fmt: skip
    assert (
        p.stderr.count(
            "4 logStatusError: instance 'probe' is lost after fmi2Fatal in fmi2DoStep; only "
            "fmi2FreeInstance is allowed"
        )
        == 30
    )
    assert (
        p.stderr.count(
            "fmi2GetReal refused: instance 'probe' is lost after fmi2Fatal in fmi2DoStep"
        )
        == 30
    )


# ---------------------------------------------------------------- one stock copy
_LOADS = r"""
import sys
from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave
paths = sys.argv[1:]
for i, path in enumerate(paths * 3):  # three fresh extraction folders per FMU
    md = read_model_description(path, validate=False)
    s = FMU2Slave(guid=md.guid, unzipDirectory=extract(path),
                  modelIdentifier=md.coSimulation.modelIdentifier, instanceName=f"i{i}")
    s.instantiate()
    s.setupExperiment(startTime=0.0)
    s.enterInitializationMode()
    s.exitInitializationMode()
    s.doStep(0.0, 0.0025)
    s.terminate()
    s.freeInstance()
maps = sorted({l.split()[-1] for l in open("/proc/self/maps") if "libpythonfmu-export" in l})
print("stock", len(maps), *maps)
"""


@pytest.mark.parametrize("cache", ["writable", "unwritable", "corrupt"])
def test_every_extraction_of_every_fmu_shares_one_stock_library(
    fmu_dir: Path, tmp_path: Path, cache: str
) -> None:
    """The stock library is loaded from its digest-named cache copy: one per process.

    Where the cache cannot be written, each folder loads its own copy (as before); a
    cache copy that does not match the digest (truncated) is replaced, never loaded.
    """
    folder = tmp_path / "cache"
    env = {**os.environ, "VARGAIN_PYTHONFMU_CACHE": str(folder)}
    digest = __import__("hashlib").sha256(native.stock_library().read_bytes()).hexdigest()
    cached = folder / digest / native.STOCK_LIBRARY
    if cache == "unwritable":
        env["VARGAIN_PYTHONFMU_CACHE"] = "/proc/no-such-cache"
    if cache == "corrupt":
        cached.parent.mkdir(parents=True)
        cached.write_bytes(native.stock_library().read_bytes()[:4096])
    fmus = [str(fmu_dir / "pd2.fmu"), str(fmu_dir / "reference_setpoint2.fmu")]
    p = subprocess.run(
        [sys.executable, "-c", _LOADS, *fmus],
        capture_output=True, text=True, env=env, timeout=300, check=False,
    )  # fmt: skip
    assert p.returncode == 0, p.stderr[-3000:]
    line = next(x for x in p.stdout.splitlines() if x.startswith("stock "))
    if cache == "unwritable":
        assert line.startswith("stock 6 "), line  # a copy per extraction folder
    else:
        assert line == f"stock 1 {cached}", line
        assert cached.read_bytes() == native.stock_library().read_bytes()


# ---------------------------------------------------------------- memory
_SIMULATE_LOOP = r"""
import sys
from fmpy import simulate_fmu
path, n = sys.argv[1], int(sys.argv[2])
def rss():
    return next(int(l.split()[1]) for l in open("/proc/self/status") if l.startswith("VmRSS"))
def maps():
    lines = open("/proc/self/maps").read().splitlines()
    return sum("libpythonfmu-export" in l for l in lines), sum("Fmu.so" in l for l in lines)
for _ in range(50):  # warm up: caches, first-use allocations (the allocator's arenas grow for ~35 calls)
    simulate_fmu(path, stop_time=0.01, output_interval=0.0025)
r0, m0 = rss(), maps()
for _ in range(n):
    simulate_fmu(path, stop_time=0.01, output_interval=0.0025)
r1, m1 = rss(), maps()
print("rss_kib", r0, r1, "stock_maps", m0[0], m1[0], "front_maps", m0[1], m1[1])
"""

#: The documented bound (docs/fmus.md, "One copy per process"): RSS growth per
#: ``simulate_fmu`` call of one FMU, after warm-up.
RSS_PER_CALL_KIB = 64


@pytest.mark.slow
def test_simulate_fmu_in_a_loop_keeps_one_stock_copy_and_bounded_memory(
    fmu_dir: Path,
) -> None:
    """Each call extracts the FMU into a fresh folder; before, each left a copy of the
    stock library mapped (6 mappings, +320 KiB per call)."""
    n = 150
    p = subprocess.run(
        [sys.executable, "-c", _SIMULATE_LOOP, str(fmu_dir / "reference_setpoint2.fmu"), str(n)],
        capture_output=True, text=True, timeout=900, check=False,
    )  # fmt: skip
    assert p.returncode == 0, p.stderr[-3000:]
    words = p.stdout.split()
    r0, r1, s0, s1, f0, f1 = (int(words[i]) for i in (1, 2, 4, 5, 7, 8))
    assert s1 == s0 and f1 == f0 == 0, p.stdout  # the front library is unloaded after each run
    assert r1 - r0 <= RSS_PER_CALL_KIB * n, p.stdout


_FATAL_THEN_CYCLES = r"""
import gc, sys
import fmu_helpers as fh
fmu = sys.argv[1]
s = fh.open_slave(fmu, "bad")
fh.initialize(s)
try:
    s.getReal([99999])  # no such value reference
except Exception as exc:  # noqa: BLE001
    print("getReal:", exc)
s.freeInstance()
for k in range(30):
    t = fh.open_slave(fmu, f"ok{k}", unzipdir=s.unzipdir)
    fh.initialize(t)
    for i in range(20):
        t.doStep(i * 0.0025, 0.0025)
    fh.free(t)
    gc.collect()
print("done")
"""


@pytest.mark.slow
def test_instances_after_a_failed_call_and_its_free_run_in_a_sound_process(
    fmu_dir: Path,
) -> None:
    """The issue's case through fmpy: getReal of an unknown value reference, free, then
    30 ordinary cycles in the same process (before: 17 of 20 processes segfaulted in
    Python's garbage collector).  Three fresh processes, each must exit 0."""
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(p for p in sys.path if p)}
    for _ in range(3):
        p = subprocess.run(
            [sys.executable, "-c", _FATAL_THEN_CYCLES, str(fmu_dir / "pd2.fmu")],
            capture_output=True, text=True, env=env, timeout=300, check=False,
        )  # fmt: skip
        assert p.returncode == 0 and p.stdout.rstrip().endswith("done"), p.stderr[-3000:]


def test_a_damaged_stock_library_is_refused_with_a_message(
    front_host: Path, probe_fmu: Path, tmp_path: Path
) -> None:
    """No usable cache copy and a truncated libpythonfmu-export.so in the extracted FMU:
    fmi2Instantiate says so and returns NULL (loading it would crash the host)."""
    where = tmp_path / "x"
    with zipfile.ZipFile(probe_fmu) as zf:
        zf.extractall(where)
    stock = where / "binaries" / "linux64" / native.STOCK_LIBRARY
    stock.write_bytes(stock.read_bytes()[:50_000])
    env = {**fmu_helpers.c_host_env(), "VARGAIN_PYTHONFMU_CACHE": "/proc/no-such-cache"}
    p = _run(front_host, probe_fmu, where, ["inst"], env=env)
    _ok(p)
    assert _results(p) == ["inst -> NULL"]
    assert f"the pythonfmu library {stock} is damaged: its SHA-256 is" in p.stderr


_FOREIGN_STATE = r"""
import sys
import fmu_helpers as fh
from fmpy.fmi1 import FMICallException
a = fh.open_slave(sys.argv[1], "a")
b = fh.open_slave(sys.argv[2], "b")
for s in (a, b):
    fh.initialize(s)
state = a.getFMUstate()
try:
    b.setFMUstate(state)
except FMICallException as exc:
    print("status", exc.status)
print("messages", fh.messages(b))
b.doStep(0.0, 0.0025)  # b goes on
a.setFMUstate(state)  # a's own state: accepted
a.freeFMUstate(state)
for s in (a, b):
    fh.free(s)
print("done")
"""


def test_an_fmu_state_of_another_fmu_is_refused_by_the_front(fmu_dir: Path) -> None:
    """fmpy, in a subprocess: pd2's state restored into sofpd2 (before: pythonfmu's
    fmi2Fatal, then a crash)."""
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(p for p in sys.path if p)}
    p = subprocess.run(
        [sys.executable, "-c", _FOREIGN_STATE, str(fmu_dir / "pd2.fmu"),
         str(fmu_dir / "sofpd2.fmu")],
        capture_output=True, text=True, env=env, timeout=300, check=False,
    )  # fmt: skip
    assert p.returncode == 0 and p.stdout.rstrip().endswith("done"), p.stderr[-3000:]
    assert "status 3" in p.stdout
    assert "fmi2SetFMUstate: FMUstate 0x" in p.stdout and "is not a state of this FMU" in p.stdout
