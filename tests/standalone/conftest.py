"""Fixtures of the standalone-FMU tests.

``standalone_dir`` builds every standalone FMU once per session into the
session's FMU folder (``fmu_dir/standalone/``, where ``vargain build`` puts
them), beside the pythonfmu twins the back-to-back tests compare with.
"""

from __future__ import annotations

import shutil
import sys
from pathlib import Path

import pytest


@pytest.fixture(scope="session")
def standalone_dir(fmu_dir: Path) -> Path:
    """``fmu_dir/standalone/`` with every standalone FMU freshly built."""
    if shutil.which("gcc") is None or not sys.platform.startswith("linux"):
        pytest.skip("standalone FMUs need gcc on Linux")
    from orchestrator.fmu_build.standalone import SUBDIR, build_all_standalone

    build_all_standalone(fmu_dir, force=True)
    return fmu_dir / SUBDIR
