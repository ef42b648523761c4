"""Moved: re-exports :mod:`orchestrator.studies.experiments` (documented public path)."""

from orchestrator.studies.experiments import *  # noqa: F403
from orchestrator.studies.experiments import (  # noqa: F401
    CLAIM_KINDS,
    EXPERIMENT_DIR,
    PRINTED_QUANTITIES,
    Claim,
    ComponentSpec,
    ControllerRun,
    Experiment,
    experiment_from_dict,
    experiment_to_dict,
    list_experiments,
    load_experiment,
    save_experiment,
)
