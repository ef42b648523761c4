"""Scripts of raw FMI 2.0 calls, run in a fresh process by a C host or by fmpy.

A :class:`Script` is a list of commands for ``tests/data/fmi2_script_host.c`` (its
header documents the language); :func:`run_script` runs it in a subprocess, either in
that C host or in ``fmpy_driver.py`` (the same language through fmpy's
``FMU2Slave`` and its ctypes functions), with a timeout, and parses the output into
one :class:`Call` per FMI call.  A hang (timeout) and a death by signal are
reported in :class:`Run`, never raised, so that a test can assert on them.

pythonfmu FMUs need this interpreter's libpython preloaded and its ``sys.path`` as
``PYTHONPATH`` in a C host; standalone FMUs run under an empty environment
(``env -i``).
"""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import zipfile
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

#: fmi2Status codes.
OK, WARNING, DISCARD, ERROR, FATAL = 0, 1, 2, 3, 4
STATUSES = (OK, WARNING, DISCARD, ERROR, FATAL)

HERE = Path(__file__).resolve().parent
HOST_SOURCE = HERE.parent / "data" / "fmi2_script_host.c"
FMPY_DRIVER = HERE / "fmpy_driver.py"

#: The hypothesis profile of the hostile tests (registered in their conftest.py).
HYPOTHESIS_PROFILE = os.environ.get("HYPOTHESIS_PROFILE", "hostile-ci")

#: Seconds a script may run before it counts as hung (a Python FMU starts in < 2 s).
TIMEOUT = 60.0


# ---------------------------------------------------------------------- FMUs
@dataclass(frozen=True)
class Fmu:
    """One extracted FMU: where its binary is and its variables by name."""

    name: str
    kind: str  # "pythonfmu" or "standalone"
    path: Path  # the .fmu
    root: Path  # the extracted folder
    guid: str
    model_identifier: str
    variables: Mapping[str, Any]

    @property
    def so(self) -> Path:
        return self.root / "binaries" / "linux64" / f"{self.model_identifier}.so"

    @property
    def resources_uri(self) -> str:
        return (self.root / "resources").as_uri()

    def vr(self, name: str) -> int:
        return int(self.variables[name].valueReference)

    def names(self, causality: str, type_: str | None = None) -> list[str]:
        return [
            v.name
            for v in self.variables.values()
            if v.causality == causality and (type_ is None or v.type == type_)
        ]


def extract(fmu: Path, where: Path, kind: str) -> Fmu:
    """Extract ``fmu`` into ``where`` (a new folder) and describe it."""

    where.mkdir(parents=True, exist_ok=True)
    with zipfile.ZipFile(fmu) as zf:
        zf.extractall(where)
    return describe(fmu, where, kind)


def describe(fmu: Path, where: Path, kind: str) -> Fmu:
    """The :class:`Fmu` of ``fmu`` already extracted in ``where``."""
    from fmpy import read_model_description

    md = read_model_description(str(fmu), validate=False)
    return Fmu(
        name=fmu.stem,
        kind=kind,
        path=fmu,
        root=where,
        guid=md.guid,
        model_identifier=md.coSimulation.modelIdentifier,
        variables={v.name: v for v in md.modelVariables},
    )


# ---------------------------------------------------------------------- scripts
def hexstr(value: str | bytes | None) -> str:
    """A string argument of the script language: ``NULL`` or ``x:HEX``."""
    if value is None:
        return "NULL"
    data = value.encode("utf-8", "surrogateescape") if isinstance(value, str) else value
    return "x:" + data.hex()


def _num(value: float) -> str:
    return repr(float(value))


@dataclass
class Script:
    """Commands for the script host; the methods return ``self`` so calls chain.

    Variables are given by name and resolved against the :class:`Fmu` an
    instance slot was created from (a bare ``int`` is passed as a value reference).
    """

    lines: list[str] = field(default_factory=list)
    fmus: dict[int, Fmu] = field(default_factory=dict, repr=False)  # library slot -> FMU
    of: dict[int, Fmu] = field(default_factory=dict, repr=False)  # instance slot -> FMU

    def __repr__(self) -> str:
        short = (
            " ".join(t if len(t) <= 60 else t[:40] + f"...({len(t)})" for t in line.split())
            for line in self.lines
        )
        return "Script:\n  " + "\n  ".join(short)

    def _repr_pretty_(self, printer: Any, cycle: bool) -> None:  # hypothesis' reports
        printer.text(repr(self))

    def raw(self, line: str) -> Script:
        self.lines.append(line)
        return self

    def text(self) -> str:
        return "\n".join(self.lines) + "\n"

    def _vr(self, i: int, var: str | int) -> str:
        return str(var if isinstance(var, int) else self.of[i].vr(var))

    def load(self, lib: int, fmu: Fmu) -> Script:
        self.fmus[lib] = fmu
        return self.raw(f"load {lib} {fmu.so}")

    def inst(
        self,
        i: int,
        lib: int,
        name: str | bytes | None = "hostile",
        *,
        guid: str | None | bool = True,
        uri: str | None | bool = True,
        logging: bool = True,
    ) -> Script:
        fmu = self.fmus[lib]
        self.of[i] = fmu
        g = fmu.guid if guid is True else guid
        u = fmu.resources_uri if uri is True else uri
        return self.raw(f"inst {i} {lib} {hexstr(name)} {hexstr(g)} {hexstr(u)} 0 {int(logging)}")

    def call(self, cmd: str, i: int, *args: Any) -> Script:
        return self.raw(" ".join([cmd, str(i), *map(str, args)]))

    def setup(self, i: int, start: float = 0.0) -> Script:
        return self.call("setup", i, _num(start))

    def set(self, i: int, values: Mapping[str | int, Any], type_: str | None = None) -> Script:
        """fmi2Set<Type> of each variable (the type from the model description)."""
        for var, value in values.items():
            t = type_ or self.of[i].variables[var].type
            vr = self._vr(i, var)
            if t == "Real":
                self.call("setr", i, vr, _num(value))
            elif t in ("Integer", "Enumeration"):
                self.call("seti", i, vr, int(value))
            elif t == "Boolean":
                self.call("setb", i, vr, int(bool(value)))
            else:
                self.call("sets", i, vr, hexstr(value))
        return self

    def get(self, i: int, names: Sequence[str | int], type_: str = "Real") -> Script:
        cmd = {"Real": "getr", "Integer": "geti", "Boolean": "getb", "String": "gets"}[type_]
        return self.call(cmd, i, *(self._vr(i, n) for n in names))

    def init(self, i: int, params: Mapping[str, Any] | None = None) -> Script:
        self.setup(i).call("enter", i)
        self.set(i, params or {})
        return self.call("exit", i)

    def step(self, i: int, t: float, h: float) -> Script:
        return self.call("step", i, _num(t), _num(h))

    def run(self, i: int, steps: int, h: float, names: Sequence[str], t0: float = 0.0) -> Script:
        return self.call("run", i, steps, _num(t0), _num(h), *(self._vr(i, n) for n in names))

    def free(self, i: int) -> Script:
        return self.call("free", i)

    def term_free(self, i: int) -> Script:
        return self.call("term", i).free(i)

    def cycle(
        self,
        i: int,
        lib: int,
        params: Mapping[str, Any] | None = None,
        inputs: Mapping[str, float] | None = None,
        steps: int = 8,
        h: float = 0.0025,
        name: str = "cycle",
    ) -> Script:
        """A whole ordinary life: instantiate, initialize, set inputs, run, terminate, free."""
        fmu = self.fmus[lib]
        self.inst(i, lib, name)
        self.init(i, params)
        self.set(i, inputs or {})
        self.run(i, steps, h, fmu.names("output", "Real"))
        return self.term_free(i)

    def buf(self, b: int, data: bytes) -> Script:
        return self.raw(f"buf {b} {data.hex()}")

    def echo(self, word: str) -> Script:
        return self.raw(f"echo {word}")


# ---------------------------------------------------------------------- results
@dataclass
class Call:
    """One FMI call of a script: its status and what it logged and returned."""

    cmd: str
    slot: int
    args: list[str]
    status: int | None = None  # None: no status line (the process died in the call)
    ptr: bool | None = None  # fmi2Instantiate: did it return an instance
    logs: list[tuple[int, str]] = field(default_factory=list)  # (status, "category: text")
    values: dict[str, str] = field(default_factory=dict)
    rows: list[list[float]] = field(default_factory=list)
    at: int | None = None  # run: the step at which it stopped
    raw_out: list[str] = field(default_factory=list)

    @property
    def log_text(self) -> str:
        return "\n".join(m for _, m in self.logs)

    def real(self, vr: int) -> float:
        return float(self.values[str(vr)])


@dataclass
class Run:
    """A finished (or killed) script process."""

    returncode: int | None
    stdout: str
    stderr: str
    timed_out: bool
    calls: list[Call]

    @property
    def died_by_signal(self) -> int | None:
        rc = self.returncode
        return -rc if rc is not None and rc < 0 else None

    @property
    def sound(self) -> bool:
        """Ran to the end: no hang, no signal, exit status 0."""
        return not self.timed_out and self.returncode == 0 and self.stdout.endswith("end\n")

    def describe(self) -> str:
        how = (
            "hung (killed at the timeout)"
            if self.timed_out
            else f"died by signal {signal.Signals(self.died_by_signal).name}"
            if self.died_by_signal
            else f"exit status {self.returncode}"
        )
        return f"{how}\n--- stdout (tail)\n{self.stdout[-3000:]}\n--- stderr (tail)\n{self.stderr[-2000:]}"

    def find(self, cmd: str, slot: int | None = None) -> list[Call]:
        return [c for c in self.calls if c.cmd == cmd and (slot is None or c.slot == slot)]

    def one(self, cmd: str, slot: int | None = None, nth: int = 0) -> Call:
        found = self.find(cmd, slot)
        assert len(found) > nth, f"no {cmd} call #{nth} (slot {slot}) ran\n{self.describe()}"
        return found[nth]


def parse(stdout: str) -> list[Call]:
    """The script host's output as calls (see the host's header)."""
    calls: list[Call] = []
    current: Call | None = None
    for line in stdout.splitlines():
        if line.startswith("> "):
            tok = line[2:].split()
            current = Call(cmd=tok[0], slot=int(tok[1]), args=tok[2:])
            calls.append(current)
        elif current is None:
            continue
        elif line.startswith("log "):
            head, _, text = line[4:].partition(": ")
            parts = head.rsplit(" ", 2)
            status = int(parts[-2]) if len(parts) >= 2 and parts[-2].lstrip("-").isdigit() else -1
            current.logs.append((status, f"{parts[-1]}: {text}"))
        elif line.startswith("= "):
            key, _, value = line[2:].partition(" ")
            current.values[key] = value
        elif line.startswith("@ "):
            current.rows.append([float(x) for x in line[2:].split()[1:]])
        elif line.startswith("< "):
            for tok in line[2:].split()[2:]:
                k, _, v = tok.partition("=")
                if k == "status":
                    current.status = int(v)
                elif k == "ptr":
                    current.ptr = v == "1"
                elif k == "at":
                    current.at = int(v)
            if current.cmd == "free":
                current.status = OK
        else:
            current.raw_out.append(line)  # a message continued over several lines
            if current.logs:
                s, m = current.logs[-1]
                current.logs[-1] = (s, m + "\n" + line)
    return calls


# ---------------------------------------------------------------------- running
def compile_host(where: Path) -> Path:
    """Compile the script host (``-U_FORTIFY_SOURCE``: glibc's ``%n`` check off, as in
    many hosts' builds, so that a format injection acts instead of aborting)."""
    from orchestrator.fmu_build import native

    if shutil.which("gcc") is None or not sys.platform.startswith("linux"):
        import pytest

        pytest.skip("needs gcc on Linux")
    exe = where / "fmi2_script_host"
    subprocess.run(
        [
            "gcc",
            "-O1",
            "-U_FORTIFY_SOURCE",
            "-Wall",
            "-Wextra",
            "-Werror",
            f"-I{native.fmi2_include_dir()}",
            "-o",
            str(exe),
            str(HOST_SOURCE),
            "-ldl",
        ],
        check=True,
    )
    return exe


def libpython() -> Path | None:
    """This interpreter's shared libpython, if it has one."""
    import sysconfig

    libdir, ldlib = sysconfig.get_config_var("LIBDIR"), sysconfig.get_config_var("LDLIBRARY")
    lib = Path(libdir or "") / (ldlib or "")
    return lib if lib.is_file() and ".so" in lib.name else None


def host_env(kinds: Iterable[str], extra: Mapping[str, str] | None = None) -> dict[str, str]:
    """The C host's environment: empty for standalone FMUs, Python's for pythonfmu ones."""
    env: dict[str, str] = {}
    if "pythonfmu" in set(kinds):
        env = {k: v for k, v in os.environ.items() if k not in ("LD_PRELOAD", "PYTHONPATH")}
        env["PYTHONPATH"] = os.pathsep.join(p for p in sys.path if p)
        lib = libpython()
        if lib is None:
            import pytest

            pytest.skip("this Python has no shared libpython to preload")
        env["LD_PRELOAD"] = str(lib)
    env.update(extra or {})
    return env


def fmpy_env(extra: Mapping[str, str] | None = None) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k != "LD_PRELOAD"}
    env["PYTHONPATH"] = os.pathsep.join(p for p in sys.path if p)
    env.update(extra or {})
    return env


def run_script(
    script: Script,
    *,
    host: Path | None,
    driver: str = "c",
    timeout: float = TIMEOUT,
    env: Mapping[str, str] | None = None,
    cwd: Path | None = None,
) -> Run:
    """Run ``script`` in a fresh process: ``driver`` "c" (``host``) or "fmpy"."""
    kinds = {f.kind for f in script.fmus.values()}
    if driver == "c":
        assert host is not None
        argv = [str(host), "-"]
        environment = host_env(kinds, env)
    else:
        argv = [sys.executable, str(FMPY_DRIVER), "-"]
        environment = fmpy_env(env)
    try:
        p = subprocess.run(
            argv,
            input=script.text(),
            capture_output=True,
            text=True,
            errors="replace",
            env=environment,
            timeout=timeout,
            cwd=cwd,
            check=False,
        )
    except subprocess.TimeoutExpired as exc:
        out = exc.stdout.decode("utf-8", "replace") if isinstance(exc.stdout, bytes) else ""
        err = exc.stderr.decode("utf-8", "replace") if isinstance(exc.stderr, bytes) else ""
        return Run(None, out, err, True, parse(out))
    return Run(p.returncode, p.stdout, p.stderr, False, parse(p.stdout))


# ---------------------------------------------------------------------- invariants
def error_messages(call: Call) -> list[str]:
    """Messages logged during ``call`` with status >= fmi2Warning."""
    return [m for s, m in call.logs if s >= WARNING]


def assert_refused(run: Run, call: Call, *words: str) -> None:
    """``call`` returned fmi2Error (not OK, not Fatal) with a message containing ``words``."""
    assert run.died_by_signal is None and not run.timed_out, run.describe()
    assert call.status == ERROR, (
        f"{call.cmd} {call.args} returned {call.status}, want fmi2Error (3)\n{run.describe()}"
    )
    text = "\n".join(error_messages(call))
    assert text, f"{call.cmd} returned fmi2Error with no message logged\n{run.describe()}"
    for w in words:
        assert w in text, f"{w!r} not in the message of {call.cmd}: {text!r}"


def assert_sound(run: Run) -> None:
    """The process ran every command and exited 0 (no signal, no hang)."""
    assert run.sound, run.describe()


#: What a message about each script command must mention (any one, case-insensitive):
#: the FMI function's name, with or without its fmi2 prefix / in snake case.
CALL_NAMES = {
    "inst": ("instantiate",),
    "setup": ("setupexperiment", "setup_experiment"),
    "enter": ("enterinitializationmode", "enter_initialization_mode", "initialization"),
    "exit": ("exitinitializationmode", "exit_initialization_mode", "initialization"),
    "term": ("terminate",),
    "reset": ("reset",),
    "setr": ("setreal", "set_real"),
    "getr": ("getreal", "get_real"),
    "seti": ("setinteger", "set_integer"),
    "geti": ("getinteger", "get_integer"),
    "setb": ("setboolean", "set_boolean"),
    "getb": ("getboolean", "get_boolean"),
    "sets": ("setstring", "set_string"),
    "gets": ("getstring", "get_string"),
    "step": ("dostep", "do_step"),
    "run": ("dostep", "do_step", "getreal", "get_real"),
    "getstate": ("getfmustate", "get_fmu_state", "fmustate", "state"),
    "setstate": ("setfmustate", "set_fmu_state", "fmustate", "state"),
    "freestate": ("freefmustate", "free_fmu_state", "fmustate", "state"),
    "ser": ("serialize", "fmustate", "state"),
    "deser": ("deserialize", "fmustate", "state"),
}


def names_the_call(call: Call) -> bool:
    """Some message logged during ``call`` names the FMI function (see CALL_NAMES)."""
    text = call.log_text.lower().replace(" ", "")
    return any(n.replace(" ", "") in text for n in CALL_NAMES.get(call.cmd, (call.cmd,)))


def typical_inputs(fmu: Fmu) -> dict[str, float]:
    """Small, ordinary values for every Real input (0.1, 0.2, ...)."""
    return {n: 0.1 * (k + 1) for k, n in enumerate(fmu.names("input", "Real"))}


def rows_of(run: Run, cmd: str = "run") -> list[list[list[float]]]:
    """The outputs of every ``run`` command of a finished script, in order."""
    return [c.rows for c in run.calls if c.cmd == cmd]


def assert_fresh_cycles_match(run: Run, reference: list[list[float]]) -> None:
    """Every ordinary cycle a script ran after its misuse gave the reference outputs."""
    import numpy as np

    assert_sound(run)
    cycles = [c for c in run.calls if c.cmd == "run" and c.slot >= 8]
    assert cycles, "the script ran no fresh cycle"
    for c in cycles:
        assert c.status in (OK, WARNING), run.describe()
        np.testing.assert_allclose(np.array(c.rows), np.array(reference), rtol=1e-12, atol=1e-12)


def fresh_cycles(script: Script, lib: int, n: int = 3) -> Script:
    """``n`` ordinary cycles (instance slots 8, 9, ...) with :func:`typical_inputs`."""
    fmu = script.fmus[lib]
    for k in range(n):
        script.cycle(8 + k, lib, inputs=typical_inputs(fmu), name=f"fresh{k}")
    return script
