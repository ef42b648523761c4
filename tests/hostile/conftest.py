"""Fixtures of the hostile-host suite (issue 23): every FMU kind the project builds.

``kind`` is ``"pythonfmu"`` (the FMUs of the session's ``fmu_dir``, built fresh) and,
where the project builds standalone FMUs (issue 21), ``"standalone"``: built into
``fmu_dir/standalone/`` (``build_all_standalone``), else the checkout's ``fmus/standalone/``.
``fmus.get(name)`` extracts one FMU of that kind once per session into its own folder
(skipping where that kind has no FMU of that name).  ``script_host`` is the compiled
``tests/data/fmi2_script_host.c``.

hypothesis profiles: ``hostile-ci`` (the default: few examples, derandomized) and
``hostile-deep`` (``HYPOTHESIS_PROFILE=hostile-deep``: many more).
"""

from __future__ import annotations

import importlib.util
import shutil
import sys
from pathlib import Path

import pytest
from hypothesis import HealthCheck, settings

HERE = Path(__file__).resolve().parent
if str(HERE) not in sys.path:
    sys.path.insert(0, str(HERE))

import hostile_calls  # noqa: E402

REPO = HERE.parent.parent
STANDALONE_DIR = REPO / "fmus" / "standalone"  # `vargain build` output of the checkout

settings.register_profile(
    "hostile-ci",
    max_examples=4,
    deadline=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture],
)
settings.register_profile(
    "hostile-deep",
    max_examples=200,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture],
)

#: Folder of the standalone FMUs inside an FMU folder (issue 21).
STANDALONE = "standalone"


def _standalone_is_built() -> bool:
    """Does the project build standalone FMUs (its builder exists, or some were built)?"""
    return importlib.util.find_spec("orchestrator.fmu_build.standalone") is not None or bool(
        sorted(STANDALONE_DIR.glob("*.fmu"))
    )


KINDS = ["pythonfmu"] + (["standalone"] if _standalone_is_built() else [])


class FmuSet:
    """The FMUs of one kind, each extracted once per session."""

    def __init__(self, kind: str, folder: Path, scratch: Path) -> None:
        self.kind, self.folder, self.scratch = kind, folder, scratch
        self._cache: dict[str, hostile_calls.Fmu] = {}

    def path(self, name: str) -> Path:
        p = self.folder / f"{name}.fmu"
        if not p.is_file():
            pytest.skip(f"no {self.kind} FMU {name} in {self.folder}")
        return p

    def first(self, *names: str) -> hostile_calls.Fmu:
        """The first of ``names`` this kind has."""
        for name in names:
            if (self.folder / f"{name}.fmu").is_file():
                return self.get(name)
        pytest.skip(f"none of {names} in {self.folder}")

    def get(self, name: str) -> hostile_calls.Fmu:
        if name not in self._cache:
            self._cache[name] = hostile_calls.extract(
                self.path(name), self.scratch / name, self.kind
            )
        return self._cache[name]

    def copy(self, name: str, where: Path) -> hostile_calls.Fmu:
        """A private extraction (a test may modify it)."""
        return hostile_calls.extract(self.path(name), where, self.kind)


_SETS: dict[str, FmuSet] = {}


def _build_standalone(fmu_dir: Path) -> None:
    """Build the standalone FMUs into ``fmu_dir/standalone/`` where the project can."""
    if importlib.util.find_spec("orchestrator.fmu_build.standalone") is None:
        return
    if shutil.which("gcc") is None or not sys.platform.startswith("linux"):
        return
    from orchestrator.fmu_build.standalone import build_all_standalone

    build_all_standalone(fmu_dir)  # up-to-date ones (another fixture's build) are kept


@pytest.fixture(scope="session")
def script_host(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return hostile_calls.compile_host(tmp_path_factory.mktemp("script_host"))


@pytest.fixture(scope="session", params=KINDS)
def kind(request: pytest.FixtureRequest) -> str:
    return request.param


@pytest.fixture(scope="session")
def fmus(kind: str, request: pytest.FixtureRequest, tmp_path_factory) -> FmuSet:
    if kind not in _SETS:
        built = Path(request.getfixturevalue("fmu_dir"))
        if kind == "pythonfmu":
            folder = built
        else:  # the session's build of both kinds, else the checkout's `vargain build`
            _build_standalone(built)
            folder = next(
                (d for d in (built / STANDALONE, STANDALONE_DIR) if sorted(d.glob("*.fmu"))),
                None,
            )
            if folder is None:
                pytest.skip(f"no standalone FMUs in {built / STANDALONE} or {STANDALONE_DIR}")
        _SETS[kind] = FmuSet(kind, folder, tmp_path_factory.mktemp(f"x-{kind}"))
    return _SETS[kind]


@pytest.fixture(scope="session")
def pythonfmu_fmus(request: pytest.FixtureRequest, tmp_path_factory) -> FmuSet:
    """The pythonfmu FMUs only (rows that concern pythonfmu's shared interpreter)."""
    if "pythonfmu" not in _SETS:
        _SETS["pythonfmu"] = FmuSet(
            "pythonfmu",
            Path(request.getfixturevalue("fmu_dir")),
            tmp_path_factory.mktemp("x-pythonfmu"),
        )
    return _SETS["pythonfmu"]


_REFERENCE: dict[tuple[str, str], list[list[float]]] = {}


@pytest.fixture(scope="session")
def reference_cycle(script_host: Path):
    """``reference_cycle(fmu)`` -> outputs of one ordinary cycle (8 steps of 2.5 ms with
    ``typical_inputs``), run alone in a clean C-host process (cached per FMU)."""

    def _rows(fmu: hostile_calls.Fmu) -> list[list[float]]:
        key = (fmu.kind, str(fmu.root))
        if key not in _REFERENCE:
            s = hostile_calls.Script().load(0, fmu)
            s.cycle(0, 0, inputs=hostile_calls.typical_inputs(fmu))
            run = hostile_calls.run_script(s, host=script_host)
            hostile_calls.assert_sound(run)
            (rows,) = hostile_calls.rows_of(run)
            assert len(rows) == 8, run.describe()
            _REFERENCE[key] = rows
        return _REFERENCE[key]

    return _rows
