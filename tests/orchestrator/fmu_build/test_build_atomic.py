"""Builds are atomic, and only a complete, current FMU is taken as current."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

from orchestrator.fmu_build import fmus as build

NAME = "reference_setpoint2"


@pytest.fixture(scope="module")
def built(tmp_path_factory: pytest.TempPathFactory) -> Path:
    (path,) = build.build_all(tmp_path_factory.mktemp("fmus"), [NAME], force=True)
    return path


def _rewrite(src: Path, dst: Path, *, drop: str | None = None, edit=None) -> None:
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dst, "w", zipfile.ZIP_DEFLATED) as zout:
        for info in zin.infolist():
            if info.filename == drop:
                continue
            data = zin.read(info)
            if edit is not None:
                data = edit(info.filename, data)
            zout.writestr(info, data)


def test_a_fresh_build_is_current(built: Path) -> None:
    spec = build.spec_by_name(NAME)
    assert build.fmu_problem(built, spec) is None
    assert not list(built.parent.glob(".*.part"))  # nothing left beside it


def test_a_truncated_fmu_is_not_current(built: Path, tmp_path: Path) -> None:
    spec = build.spec_by_name(NAME)
    cut = tmp_path / built.name
    cut.write_bytes(built.read_bytes()[: built.stat().st_size * 2 // 3])
    assert "cannot be read" in build.fmu_problem(cut, spec)


@pytest.mark.parametrize(
    "member",
    [
        "binaries/linux64/ReferenceSetpoint2Fmu.so",
        "binaries/linux64/libpythonfmu-export.so",
        "modelDescription.xml",
    ],
)
def test_an_fmu_without_its_binaries_is_not_current(
    built: Path, tmp_path: Path, member: str
) -> None:
    spec = build.spec_by_name(NAME)
    bad = tmp_path / built.name
    _rewrite(built, bad, drop=member)
    assert build.fmu_problem(bad, spec) == f"lacks {member}"


def test_an_fmu_with_a_corrupt_member_is_not_current(built: Path, tmp_path: Path) -> None:
    spec = build.spec_by_name(NAME)
    data = bytearray(built.read_bytes())
    with zipfile.ZipFile(built) as zf:
        info = zf.getinfo("modelDescription.xml")
    # flip a byte inside the member's compressed data (past its local header)
    at = info.header_offset + 30 + len(info.filename) + len(info.extra) + 10
    data[at] ^= 0xFF
    bad = tmp_path / built.name
    bad.write_bytes(bytes(data))
    problem = build.fmu_problem(bad, spec)
    assert problem is not None and ("corrupt" in problem or "cannot be read" in problem)


def test_an_fmu_from_other_sources_is_not_current(built: Path, tmp_path: Path) -> None:
    spec = build.spec_by_name(NAME)

    def edit(name: str, data: bytes) -> bytes:
        if name == "resources/vargain_build.json":
            rec = json.loads(data)
            rec["source_hash"] = "0" * 64
            return json.dumps(rec).encode()
        return data

    stale = tmp_path / built.name
    _rewrite(built, stale, edit=edit)
    assert build.fmu_problem(stale, spec) == "built from other sources"


def test_build_all_replaces_a_broken_fmu(built: Path, tmp_path: Path) -> None:
    out = tmp_path / "fmus"
    out.mkdir()
    broken = out / built.name
    broken.write_bytes(built.read_bytes()[:1000])
    build.build_all(out, [NAME])
    assert build.fmu_is_current(broken, build.spec_by_name(NAME))


def test_a_failed_build_leaves_the_old_fmu_and_no_partial_file(
    built: Path, tmp_path: Path, monkeypatch
) -> None:
    out = tmp_path / "fmus"
    out.mkdir()
    old = out / built.name
    shutil.copyfile(built, old)
    before = old.read_bytes()

    def fail(*args, **kwargs):
        raise OSError("disk full (simulated)")

    monkeypatch.setattr(build.shutil, "copyfileobj", fail)
    with pytest.raises(OSError, match="disk full"):
        build.build_fmu(build.spec_by_name(NAME), out)
    assert old.read_bytes() == before
    assert sorted(p.name for p in out.iterdir()) == [built.name]


@pytest.mark.slow
def test_two_runs_sharing_an_empty_fmu_folder_both_succeed(tmp_path: Path) -> None:
    """Two ``vargain run`` processes start together on an empty ``fmus/``: both build, both run."""
    fmus = tmp_path / "fmus"
    cmd = [
        sys.executable,
        "-m",
        "orchestrator.cli",
        "run",
        "regulation",
        "--fmus",
        str(fmus),
        "--stop-time",
        "0.05",
        "--no-plots",
        "--quiet",
    ]
    procs = [
        subprocess.Popen(
            [*cmd, "--out", str(tmp_path / f"out{i}")],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        for i in range(2)
    ]
    outs = [p.communicate(timeout=300) for p in procs]
    assert [p.returncode for p in procs] == [0, 0], outs
    for i in range(2):
        assert json.loads((tmp_path / f"out{i}" / "summary.json").read_text())
    for spec in build.fmu_specs():
        path = fmus / f"{spec.name}.fmu"
        if path.exists():
            assert build.fmu_is_current(path, spec), spec.name
    assert not list(fmus.glob(".*.part"))


def test_a_pythonfmu_build_never_replaces_a_standalone_fmu(tmp_path: Path) -> None:
    """A standalone folder passed as the pythonfmu FMU folder is refused, the
    standalone FMU left as it was (resolve_fmu builds missing or stale FMUs)."""
    from orchestrator.studies.runs import resolve_fmu
    from vargain.errors import ConfigurationError

    folder = tmp_path / "standalone"
    folder.mkdir()
    target = folder / f"{NAME}.fmu"
    with zipfile.ZipFile(target, "w") as zf:
        zf.writestr("resources/vargain_standalone.json", "{}")
    before = target.read_bytes()
    with pytest.raises(ConfigurationError, match=r"is a standalone FMU.*fmu_kind='standalone'"):
        resolve_fmu(NAME, folder)
    assert target.read_bytes() == before
