"""Extracted FMU folders, shared within a process and removed when unused.

A :class:`~orchestrator.engine.master.System` needs each FMU unzipped while its
instances live.  :func:`acquire` extracts an FMU into
``<tempdir>/vargain-<pid>-<sha256 prefix>`` (or reuses that folder when another
system of the process holds it), :func:`release` removes the folder when its
last holder lets go, and anything still held at interpreter exit is removed
then.  A sweep of a thousand runs leaves the temporary folder as it found it.

The folder name depends only on the FMU's content (and the process), so an FMU
that is extracted again later lands at the same path: the dynamic loader then
reuses the binary it already has instead of loading one more copy (vargain's
Linux binaries are never unloaded, see docs/fmus.md, "Native teardown").
"""

from __future__ import annotations

import atexit
import hashlib
import os
import shutil
import tempfile
import threading
import zipfile
from pathlib import Path

_lock = threading.Lock()
_held: dict[str, int] = {}  # folder -> number of holders
_owner_pid = os.getpid()


def _digest(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def folder_for(path: Path) -> Path:
    """Where :func:`acquire` extracts ``path`` in this process."""
    return Path(tempfile.gettempdir()) / f"vargain-{os.getpid()}-{_digest(path)[:16]}"


def _reset_after_fork() -> None:
    global _owner_pid
    if os.getpid() != _owner_pid:  # a forked child does not own its parent's folders
        _held.clear()
        _owner_pid = os.getpid()


def acquire(path: Path) -> str:
    """Extract ``path`` (or reuse its folder) and return the folder; pair with :func:`release`."""
    target = folder_for(Path(path))
    key = str(target)
    with _lock:
        _reset_after_fork()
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
