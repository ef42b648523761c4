"""A controller run's parameters as its FMU sees them: set, derived or default.

A parameter that a paper defines from others is derived here unless the
experiment sets it on purpose: for SOF-PD ``scale_kp = 2/k_pu`` and
``scale_kv = 2/k_vu`` (:data:`controller_fmu.laws.sofpd.DERIVED`).  A value
the experiment sets is kept, and :func:`derivation_checks` says whether it
agrees with the rule, naming both values.  The FMU's law is read from the FMU's
build name (``sofpd2``; a built ``.../sofpd2.fmu`` path counts too).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from orchestrator.studies.experiments import Experiment

__all__ = ["complete", "derivation_checks", "law_of", "run_parameters"]


def law_of(fmu: str) -> tuple[str, int] | None:
    """``(law, n)`` of a controller FMU by build name or file path (None: not a controller)."""
    from orchestrator.fmu_build.fmus import CONTROLLER_FMUS

    stem = Path(fmu).name.removesuffix(".fmu")
    for law, n in CONTROLLER_FMUS:
        if stem == f"{law}{n}":
            return law, n
    return None


def _derived(fmu: str, values: dict[str, Any]) -> dict[str, float]:
    law = law_of(fmu)
    if law is None or law[0] != "sofpd":
        return {}
    from controller_fmu.laws.sofpd import derived_parameters

    return derived_parameters(values)


def complete(fmu: str, values: dict[str, Any]) -> dict[str, Any]:
    """``values`` with every derived parameter the values do not set."""
    return {**_derived(fmu, values), **values}


def derivation_checks(fmu: str, values: dict[str, Any]) -> list[dict[str, Any]]:
    """One entry per derived parameter of the FMU's law: derived or set, and whether it agrees.

    Each entry: ``parameter``, ``rule`` (e.g. ``"2/k_pu"``), ``derived`` (the
    rule's value), ``value`` (what the FMU gets), ``set`` (the experiment sets it)
    and ``agrees`` (``value`` equals ``derived`` to 1e-9 relative).
    """
    derived = _derived(fmu, values)
    if not derived:
        return []
    from controller_fmu.laws.sofpd import DERIVED

    out = []
    for name, value in derived.items():
        given = values.get(name)
        got = value if given is None else float(given)
        out.append(
            {
                "parameter": name,
                "rule": DERIVED[name][2],
                "derived": value,
                "value": got,
                "set": given is not None,
                "agrees": math.isclose(got, value, rel_tol=1e-9),
            }
        )
    return out


def run_parameters(exp: Experiment, run: str) -> dict[str, Any]:
    """Every parameter of run ``run``'s controller: law defaults, the run's values, derived ones.

    FMU variable names (``k_pu``, ``kp0[1]``); empty for an FMU whose law is
    unknown (a foreign FMU given by path).
    """
    c = exp.controller(run)
    law = law_of(c.fmu)
    if law is None:
        return dict(c.parameters)
    from controller_fmu.laws import LAWS
    from vargain.records import record_to_flat

    defaults = record_to_flat(LAWS[law[0]][0].default(law[1]))
    return {**defaults, **complete(c.fmu, dict(c.parameters))}
