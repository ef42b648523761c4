"""The script language of ``tests/data/fmi2_script_host.c``, run through fmpy.

``python fmpy_driver.py SCRIPT|-``: each command calls the ctypes function of an
``fmpy.fmi2.FMU2Slave`` (``fmi2Instantiate``, ``fmi2SetReal``, ...) with the same
arguments as the C host, and prints the same output, so that one parser reads both.
The logger is fmpy's: a ctypes callback behind fmpy's native proxy
(``fmpy.logging.addLoggerProxy``, which formats the message with its variadic
arguments, as ``fmpy.simulate_fmu`` does).  One extra command:

    pyimport MODULE        import MODULE into this (the host's) Python first
"""

from __future__ import annotations

import ctypes
import importlib
import sys
from pathlib import Path
from typing import Any


def _out(line: str) -> None:
    sys.stdout.write(line + "\n")
    sys.stdout.flush()


def _str_arg(tok: str) -> bytes | None:
    if tok == "NULL":
        return None
    if not tok.startswith("x:"):
        raise ValueError(f"bad string argument {tok!r}")
    return bytes.fromhex(tok[2:])


class Driver:
    """Library, instance, state and buffer slots, as in the C host."""

    def __init__(self) -> None:
        from fmpy.fmi1 import calloc, free
        from fmpy.fmi2 import (
            fmi2CallbackAllocateMemoryTYPE,
            fmi2CallbackFreeMemoryTYPE,
            fmi2CallbackFunctions,
            fmi2CallbackLoggerTYPE,
        )
        from fmpy.logging import addLoggerProxy

        self.libs: dict[int, Any] = {}
        self.insts: dict[int, tuple[Any, Any]] = {}
        self.states: dict[int, Any] = {}
        self.bufs: dict[int, bytes] = {}

        def logger(env: Any, name: bytes, status: int, category: bytes, message: bytes) -> None:
            n = name.decode("utf-8", "replace") if name else "(null)"
            c = category.decode("utf-8", "replace") if category else "(null)"
            m = message.decode("utf-8", "replace") if message is not None else "<NULL message>"
            _out(f"log {n} {int(status)} {c}: {m}")

        self.cb = fmi2CallbackFunctions()
        self.cb.logger = fmi2CallbackLoggerTYPE(logger)
        self.cb.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
        self.cb.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
        addLoggerProxy(ctypes.byref(self.cb))

    @staticmethod
    def status(fn: Any, *args: Any) -> int:
        from fmpy.fmi1 import FMICallException

        try:
            return int(fn(*args))
        except FMICallException as exc:
            return int(exc.status)

    def command(self, tok: list[str]) -> None:
        from fmpy.fmi2 import FMU2Slave, fmi2FMUstate, fmi2ValueReference

        cmd = tok[0]
        if cmd == "echo":
            _out(f"echo {tok[1] if len(tok) > 1 else ''}")
            return
        if cmd == "pyimport":
            importlib.import_module(tok[1])
            _out(f"echo imported {tok[1]}")
            return
        a = int(tok[1])
        _out("> " + " ".join(t[:200] for t in tok))
        if cmd == "load":
            path = Path(tok[2])
            try:
                self.libs[a] = FMU2Slave(
                    guid="",
                    modelIdentifier=path.stem,
                    unzipDirectory=str(path.parent.parent.parent),
                    libraryPath=str(path),
                )
            except Exception as exc:  # noqa: BLE001 - reported like the C host's dlopen error
                _out(f"< load {a} failed {exc}")
                return
            _out(f"< load {a} ok")
            return
        if cmd == "dlclose":
            self.libs.pop(a).freeLibrary()
            _out(f"< dlclose {a} rc=0")
            return
        if cmd == "buf":
            self.bufs[a] = bytes.fromhex(tok[2])
            return
        if cmd == "half":
            self.bufs[a] = self.bufs.get(a, b"")[: len(self.bufs.get(a, b"")) // 2]
            _out(f"< half {a} size={len(self.bufs[a])}")
            return
        if cmd == "flip":
            data = bytearray(self.bufs.get(a, b""))
            if data:
                data[int(tok[2]) % len(data)] ^= 0xFF
            self.bufs[a] = bytes(data)
            _out(f"< flip {a}")
            return
        if cmd == "inst":
            lib = self.libs[int(tok[2])]
            c = lib.fmi2Instantiate(
                _str_arg(tok[3]),
                1,
                _str_arg(tok[4]),
                _str_arg(tok[5]),
                ctypes.byref(self.cb),
                int(tok[6]),
                int(tok[7]),
            )
            if c:
                self.insts[a] = (lib, c)
            _out(f"< inst {a} ptr={int(bool(c))}")
            return
        if a not in self.insts:  # fmi2Instantiate returned NULL for this slot
            _out(f"< {cmd} {a} skipped no-instance")
            return
        lib, c = self.insts[a]

        def done(st: int) -> None:
            _out(f"< {cmd} {a} status={st}")

        if cmd == "free":
            lib.fmi2FreeInstance(c)
            del self.insts[a]
            _out(f"< free {a}")
        elif cmd == "debug":
            done(self.status(lib.fmi2SetDebugLogging, c, int(tok[2]), 0, None))
        elif cmd == "setup":
            done(self.status(lib.fmi2SetupExperiment, c, 0, 0.0, float(tok[2]), 0, 0.0))
        elif cmd in ("enter", "exit", "term", "reset"):
            fn = {
                "enter": lib.fmi2EnterInitializationMode,
                "exit": lib.fmi2ExitInitializationMode,
                "term": lib.fmi2Terminate,
                "reset": lib.fmi2Reset,
            }[cmd]
            done(self.status(fn, c))
        elif cmd[:3] in ("set", "get") and len(cmd) == 4 and cmd[3] in "ribs":
            self.values(cmd, a, lib, c, tok)
        elif cmd == "step":
            done(self.status(lib.fmi2DoStep, c, float(tok[2]), float(tok[3]), 1))
        elif cmd == "run":
            steps, t0, h = int(tok[2]), float(tok[3]), float(tok[4])
            vrs = [int(v) for v in tok[5:]]
            vr = (fmi2ValueReference * max(len(vrs), 1))(*vrs)
            val = (ctypes.c_double * max(len(vrs), 1))()
            st, k = 0, 0
            while k < steps:
                st = self.status(lib.fmi2DoStep, c, t0 + k * h, h, 1)
                if st > 1:
                    break
                st = self.status(lib.fmi2GetReal, c, vr, len(vrs), val)
                if st > 1:
                    break
                _out(f"@ {k} " + " ".join(repr(val[j]) for j in range(len(vrs))))
                k += 1
            _out(f"< run {a} status={st} at={k}")
        else:
            s = int(tok[2])
            if cmd == "getstate":
                state = self.states.get(s) or fmi2FMUstate()
                st = self.status(lib.fmi2GetFMUstate, c, ctypes.byref(state))
                self.states[s] = state
                done(st)
            elif cmd == "setstate":
                done(self.status(lib.fmi2SetFMUstate, c, self.states.get(s, fmi2FMUstate())))
            elif cmd == "freestate":
                state = self.states.pop(s, fmi2FMUstate())
                done(self.status(lib.fmi2FreeFMUstate, c, ctypes.byref(state)))
            elif cmd == "ser":
                b = int(tok[3])
                size = ctypes.c_size_t()
                state = self.states.get(s, fmi2FMUstate())
                st = self.status(lib.fmi2SerializedFMUstateSize, c, state, ctypes.byref(size))
                _out(f"= size {size.value}")
                if st <= 1:
                    buf = ctypes.create_string_buffer(size.value)
                    st = self.status(lib.fmi2SerializeFMUstate, c, state, buf, size)
                    self.bufs[b] = buf.raw
                    _out(f"= bytes {buf.raw.hex()}")
                done(st)
            elif cmd == "deser":
                data = self.bufs.get(s, b"")
                target = int(tok[3])
                state = self.states.get(target) or fmi2FMUstate()
                buf = ctypes.create_string_buffer(data, max(len(data), 1))
                st = self.status(
                    lib.fmi2DeSerializeFMUstate, c, buf, len(data), ctypes.byref(state)
                )
                self.states[target] = state
                done(st)
            else:
                raise ValueError(f"unknown command {cmd}")

    def values(self, cmd: str, a: int, lib: Any, c: Any, tok: list[str]) -> None:
        from fmpy.fmi2 import fmi2Boolean, fmi2Integer, fmi2Real, fmi2String, fmi2ValueReference

        kind = cmd[3]
        ctype = {"r": fmi2Real, "i": fmi2Integer, "b": fmi2Boolean, "s": fmi2String}[kind]
        args = tok[2:]
        if cmd.startswith("set"):
            vrs = [int(v) for v in args[0::2]]
            raw = args[1::2]
            conv = {
                "r": float,
                "i": int,
                "b": int,
                "s": _str_arg,
            }[kind]
            vals = (ctype * max(len(vrs), 1))(*[conv(x) for x in raw])
            fn = {
                "r": lib.fmi2SetReal,
                "i": lib.fmi2SetInteger,
                "b": lib.fmi2SetBoolean,
                "s": lib.fmi2SetString,
            }[kind]
            st = self.status(fn, c, (fmi2ValueReference * max(len(vrs), 1))(*vrs), len(vrs), vals)
        else:
            vrs = [int(v) for v in args]
            vals = (ctype * max(len(vrs), 1))()
            fn = {
                "r": lib.fmi2GetReal,
                "i": lib.fmi2GetInteger,
                "b": lib.fmi2GetBoolean,
                "s": lib.fmi2GetString,
            }[kind]
            st = self.status(fn, c, (fmi2ValueReference * max(len(vrs), 1))(*vrs), len(vrs), vals)
            if st <= 1:
                for j, vr in enumerate(vrs):
                    v = vals[j]
                    if kind == "r":
                        text = repr(float(v))
                    elif kind == "s":
                        text = "null" if v is None else v.hex()
                    else:
                        text = str(int(v))
                    _out(f"= {vr} {text}")
        _out(f"< {cmd} {a} status={st}")


def main(argv: list[str]) -> int:
    text = sys.stdin.read() if argv[1] == "-" else Path(argv[1]).read_text()
    driver = Driver()
    for line in text.splitlines():
        tok = line.split("#", 1)[0].split()
        if tok:
            driver.command(tok)
    _out("end")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
