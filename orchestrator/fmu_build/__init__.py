"""Host tooling that makes the FMUs (``vargain build``); nothing here runs inside an FMU.

* :mod:`~orchestrator.fmu_build.fmus` -- what each FMU is (:class:`FmuSpec`), the
  pythonfmu build, atomic replacement, :func:`fmu_problem` / :func:`fmu_is_current`;
* :mod:`~orchestrator.fmu_build.native` -- vargain's front library for pythonfmu's
  Linux binary (``fmi2_teardown_shim.c``), compiled at build time.

May import: ``vargain`` (the ground layer), pythonfmu, fmpy (for the FMI
headers).  Must not import the engine, studies, batch or analysis.
"""

from orchestrator.fmu_build.fmus import (
    CONTROLLER_FMUS,
    FmuSpec,
    build_all,
    build_fmu,
    fmu_is_current,
    fmu_problem,
    fmu_specs,
    front_library,
    model_identifier,
    source_hash,
    spec_by_name,
)

__all__ = [
    "CONTROLLER_FMUS",
    "FmuSpec",
    "build_all",
    "build_fmu",
    "fmu_is_current",
    "fmu_problem",
    "fmu_specs",
    "front_library",
    "model_identifier",
    "source_hash",
    "spec_by_name",
]
