"""Pure-Python control-law cores (no FMI import) and their registry.

``LAWS`` maps a law name to ``(ParamsClass, LawClass)``; :func:`make_law` builds a
law from its name and parameter record.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from controller_fmu.laws.base import ControlLaw, LawOutput
from controller_fmu.laws.pd import PdLaw, PdParams
from controller_fmu.laws.pid import PidLaw, PidParams
from controller_fmu.laws.sofpd import SofpdLaw, SofpdParams
from controller_fmu.laws.tanh import TanhLaw, TanhParams
from controller_fmu.laws.variable_gain import PdvLaw, PdvParams, SinhvLaw, SinhvParams
from vargain.errors import ParameterError

LAWS: dict[str, tuple[type, type]] = {
    "sofpd": (SofpdParams, SofpdLaw),
    "pd": (PdParams, PdLaw),
    "pdv": (PdvParams, PdvLaw),
    "sinhv": (SinhvParams, SinhvLaw),
    "pid": (PidParams, PidLaw),
    "tanh": (TanhParams, TanhLaw),
}


def make_law(
    name: str,
    params: Any,
    gravity: Callable[[np.ndarray], np.ndarray] | None = None,
) -> ControlLaw:
    """Build the law ``name`` from its parameter record.

    Parameters
    ----------
    name : str
        One of ``LAWS``.
    params : parameter record
        Instance of ``LAWS[name][0]``.
    gravity : callable, optional
        Passed to the law (default: built from ``params`` where needed).

    Raises
    ------
    ParameterError
        Unknown name (the message lists the allowed names) or wrong record type.
    """
    if name not in LAWS:
        raise ParameterError(
            f"law must be one of {', '.join(repr(k) for k in LAWS)}; got law={name!r}"
        )
    params_cls, law_cls = LAWS[name]
    if not isinstance(params, params_cls):
        raise ParameterError(
            f"law {name!r} needs {params_cls.__name__}; got {type(params).__name__}"
        )
    return law_cls(params, gravity=gravity)


__all__ = [
    "LAWS",
    "ControlLaw",
    "LawOutput",
    "make_law",
    "PdLaw",
    "PdParams",
    "PdvLaw",
    "PdvParams",
    "PidLaw",
    "PidParams",
    "SinhvLaw",
    "SinhvParams",
    "SofpdLaw",
    "SofpdParams",
    "TanhLaw",
    "TanhParams",
]
