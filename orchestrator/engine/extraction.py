"""Extracted FMU folders, shared within a process and removed when unused.

A :class:`~orchestrator.engine.master.System` needs each FMU unzipped while its
instances live.  :func:`acquire` extracts an FMU into
``<tempdir>/vargain-<pid>-<start>-<sha256 prefix>`` (``<start>``: the process's
start time, :func:`owner_tag`), or reuses that folder when another system of the
process holds it; :func:`release` removes the folder when its last holder lets go,
and anything still held at interpreter exit is removed then.  A sweep of a
thousand runs leaves the temporary folder as it found it.

A process that is killed (SIGKILL, a crash) runs no exit handler; its folders stay.
The first :func:`acquire` of every process therefore removes the folders of
processes that no longer exist (:func:`remove_stale`): a folder belongs to a live
process only if a process with its pid exists *and* started at its ``<start>``, so
a reused pid does not keep a dead process's folders, and the folders of concurrent
vargain processes are never touched.

The folder name depends only on the FMU's content (and the process), so an FMU
that is extracted again later lands at the same path: the dynamic loader then
reuses the binary it already has instead of loading one more copy (vargain's
Linux binaries are never unloaded, see docs/fmus.md, "Native teardown").
"""

from __future__ import annotations

import atexit
import hashlib
import os
import re
import shutil
import tempfile
import threading
import zipfile
from pathlib import Path

_lock = threading.Lock()
_held: dict[str, int] = {}  # folder -> number of holders
_owner_pid = os.getpid()
_swept_pid: int | None = None  # the process that last ran remove_stale from acquire

#: ``vargain-<pid>-<start>-...`` (and the older ``vargain-<pid>-<16 hex>`` of a
#: previous vargain version, whose owner is known by its pid only).
_FOLDER = re.compile(r"^vargain-(?P<pid>\d+)-(?:(?P<start>\d+)-|[0-9a-f]{16}(?:\.|$))")


def _start_time(pid: int) -> str | None:
    """Start time of process ``pid`` (clock ticks since boot), None if there is none.

    ``""`` where the system has no ``/proc`` but the process exists.
    """
    try:
        with open(f"/proc/{pid}/stat", "rb") as f:
            stat = f.read().decode(errors="replace")
    except FileNotFoundError:
        if os.path.isdir("/proc/self"):
            return None
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return None
        except PermissionError:
            pass
        return ""
    except OSError:
        return ""  # unreadable: assume it lives
    # the command name (field 2) may hold spaces and parentheses: split after the last ")"
    fields = stat[stat.rindex(")") + 2 :].split()
    return fields[19]  # field 22 of proc(5): starttime


_tag: tuple[int, str] = (-1, "")


def owner_tag() -> str:
    """``<pid>-<start time>`` of this process, the owner part of its folder names."""
    global _tag
    pid = os.getpid()
    if _tag[0] != pid:
        _tag = (pid, f"{pid}-{_start_time(pid) or 0}")
    return _tag[1]


def _alive(pid: int, start: str | None) -> bool:
    now = _start_time(pid)
    if now is None:
        return False
    return start is None or now in ("", start)


def remove_stale(folder: Path | None = None) -> list[Path]:
    """Remove the ``vargain-<pid>-...`` folders of processes that no longer exist.

    Parameters
    ----------
    folder : pathlib.Path, optional
        Where to look (default: :func:`tempfile.gettempdir`).

    Returns
    -------
    list of pathlib.Path
        The folders removed.  Only the user's own folders are looked at; those of a
        live process (pid and start time) are kept.
    """
    folder = Path(folder or tempfile.gettempdir())
    removed = []
    try:
        entries = list(os.scandir(folder))
    except OSError:
        return removed
    uid = os.getuid() if hasattr(os, "getuid") else None
    for entry in entries:
        match = _FOLDER.match(entry.name)
        if match is None:
            continue
        try:
            if not entry.is_dir(follow_symlinks=False):
                continue
            if uid is not None and entry.stat(follow_symlinks=False).st_uid != uid:
                continue
        except OSError:
            continue
        if _alive(int(match["pid"]), match["start"]):
            continue
        shutil.rmtree(entry.path, ignore_errors=True)
        removed.append(Path(entry.path))
    return removed


def _digest(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def folder_for(path: Path) -> Path:
    """Where :func:`acquire` extracts ``path`` in this process."""
    return Path(tempfile.gettempdir()) / f"vargain-{owner_tag()}-{_digest(path)[:16]}"


def _reset_after_fork() -> None:
    global _owner_pid
    if os.getpid() != _owner_pid:  # a forked child does not own its parent's folders
        _held.clear()
        _owner_pid = os.getpid()


def acquire(path: Path) -> str:
    """Extract ``path`` (or reuse its folder) and return the folder; pair with :func:`release`.

    The first call of a process removes the folders that killed processes left
    (:func:`remove_stale`).
    """
    global _swept_pid
    target = folder_for(Path(path))
    key = str(target)
    with _lock:
        _reset_after_fork()
        if _swept_pid != os.getpid():
            _swept_pid = os.getpid()
            remove_stale(target.parent)
        if _held.get(key, 0) > 0 and target.is_dir():
            _held[key] += 1
            return key
        # Not held by this process: a leftover of a dead process with the same pid,
        # or nothing.  Extract next to it, then rename into place.
        shutil.rmtree(target, ignore_errors=True)
        part = Path(tempfile.mkdtemp(prefix=target.name + ".", dir=target.parent))
        try:
            with zipfile.ZipFile(path) as zf:
                zf.extractall(part)
            os.replace(part, target)
        except BaseException:
            shutil.rmtree(part, ignore_errors=True)
            raise
        _held[key] = 1
        return key


def release(folder: str) -> None:
    """Drop one hold on ``folder``; the last one removes it."""
    with _lock:
        _reset_after_fork()
        n = _held.get(folder, 0)
        if n <= 1:
            _held.pop(folder, None)
            shutil.rmtree(folder, ignore_errors=True)
        else:
            _held[folder] = n - 1


def held() -> dict[str, int]:
    """The folders this process holds, with their holder counts (for tests)."""
    with _lock:
        _reset_after_fork()
        return dict(_held)


@atexit.register
def _remove_all() -> None:
    with _lock:
        if os.getpid() != _owner_pid:
            return
        for folder in list(_held):
            shutil.rmtree(folder, ignore_errors=True)
        _held.clear()
