"""Fixtures of the standalone-FMU tests.

``standalone_dir`` is the session's folder of standalone FMUs,
``fmu_dir/standalone/`` (where ``vargain build`` puts them; ``fmu_dir`` builds
them), beside the pythonfmu twins the back-to-back tests compare with.
"""

from __future__ import annotations

import shutil
import sys
from pathlib import Path

import pytest


@pytest.fixture(scope="session")
def standalone_dir(fmu_dir: Path) -> Path:
    """``fmu_dir/standalone/``: every standalone FMU, freshly built."""
    if shutil.which("gcc") is None or not sys.platform.startswith("linux"):
        pytest.skip("standalone FMUs need gcc on Linux")
    from orchestrator.fmu_build.standalone import SUBDIR

    return fmu_dir / SUBDIR  # built with the pythonfmu FMUs (tests/conftest.py)
