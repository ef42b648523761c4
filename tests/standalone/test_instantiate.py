"""fmi2Instantiate of the standalone shell: bad arguments give NULL and a message.

A resource location that is not the file: URI of an existing folder, a NULL or
empty instance name and a NULL or foreign GUID are refused (fmi2Instantiate
returns NULL, the logger gets fmi2Error naming the argument); the spellings of
a local file: URI that RFC 8089 allows are accepted.
"""

from __future__ import annotations

import shutil
from ctypes import byref
from pathlib import Path

import pytest
from fmu_helpers import initialize, messages

pytestmark = pytest.mark.fmu

FMU = "pd2"


def _instantiate(slave, name: bytes | None, guid: bytes | None, uri: bytes | None) -> bool:
    """Call fmi2Instantiate of ``slave``'s library; True if it returned an instance
    (which is freed at once)."""
    c = slave.fmi2Instantiate(name, 1, guid, uri, byref(slave._vg_callbacks), 0, 1)  # 1: CS
    if c:
        slave.fmi2FreeInstance(c)
    return bool(c)


@pytest.fixture
def pd2(standalone_dir: Path, open_slave):
    return open_slave(standalone_dir / f"{FMU}.fmu", "host")


def _resources(slave) -> Path:
    return Path(slave.unzipdir) / "resources"


@pytest.mark.parametrize(
    ("uri", "reason"),
    [
        (None, "fmuResourceLocation NULL is NULL"),
        (b"http://example.invalid/resources", "is not a file: URI"),
        (b"file:///nonexistent/vargain/resources", "names a folder that does not exist"),
        (b"file://otherhost/tmp", "names a host other than localhost"),
        (b"file:relative/resources", "is not an absolute file: URI"),
        (b"file:///tmp/%zz", "has a malformed %XX escape"),
        (b"file:///tmp/%+1", "has a malformed %XX escape"),
        (b"file:///tmp/%00", "has an escaped NUL byte"),
        (b"\x01%s%n::", "is not a file: URI"),
    ],
)
def test_a_bad_resource_location_gives_null_and_names_it(pd2, uri, reason: str) -> None:
    assert not _instantiate(pd2, b"bad", pd2.md.guid.encode(), uri)
    (error,) = messages(pd2)
    assert error.startswith("bad: fmi2Instantiate: fmuResourceLocation ")
    assert reason in error.replace("%%", "%")  # the shell doubles '%' for formatting loggers


def test_a_resource_location_that_is_a_file_is_refused(pd2, tmp_path: Path) -> None:
    (tmp_path / "resources").write_text("not a folder")
    assert not _instantiate(
        pd2, b"bad", pd2.md.guid.encode(), (tmp_path / "resources").as_uri().encode()
    )
    assert "does not name a folder" in messages(pd2)[0]


def test_every_spelling_of_a_local_file_uri_is_accepted(pd2, tmp_path: Path) -> None:
    odd = tmp_path / "a b%c"  # as_uri() escapes both
    shutil.copytree(_resources(pd2), odd)
    path = str(_resources(pd2))
    guid = pd2.md.guid.encode()
    for uri in (
        _resources(pd2).as_uri(),
        _resources(pd2).as_uri() + "/",
        "file:" + path,
        "file://localhost" + path,
        odd.as_uri(),
    ):
        assert _instantiate(pd2, b"ok", guid, uri.encode()), (uri, messages(pd2))
    assert messages(pd2) == []


@pytest.mark.parametrize(
    ("name", "guid", "reason"),
    [
        (None, "own", "?: fmi2Instantiate: instanceName must be a non-empty string; got NULL"),
        (b"", "own", '?: fmi2Instantiate: instanceName must be a non-empty string; got ""'),
        (b"i", None, "i: fmi2Instantiate: wrong GUID NULL"),
        (b"i", b"{00000000-0000-0000-0000-000000000000}", "i: fmi2Instantiate: wrong GUID {0000"),
    ],
)
def test_a_bad_name_or_guid_gives_null_and_a_message(pd2, name, guid, reason: str) -> None:
    own = pd2.md.guid.encode()
    assert not _instantiate(
        pd2, name, own if guid == "own" else guid, _resources(pd2).as_uri().encode()
    )
    (error,) = messages(pd2)
    assert error.startswith(reason)


def test_the_refusals_leave_the_library_usable(pd2) -> None:
    for _ in range(3):
        assert not _instantiate(pd2, b"bad", pd2.md.guid.encode(), None)
    assert len(messages(pd2)) == 3
    initialize(pd2)
    pd2.doStep(0.0, 0.0025)
    assert len(messages(pd2)) == 3  # nothing new went wrong
