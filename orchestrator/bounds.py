"""Moved: re-exports :mod:`orchestrator.analysis` (sofpd_certificate, sofpd_search, sinh)."""

from orchestrator.analysis.sinh import (  # noqa: F401
    PAPER_ROTRADI_KV_C,
    PAPER_ROTRADI_KV_D,
    PAPER_ROTRADI_KV_MAX,
    SinhBoundInputs,
    SinhCertificate,
    SinhDesignReport,
    sinh_certificate,
    sinh_designed_gains_check,
)
from orchestrator.analysis.sofpd_certificate import (  # noqa: F401
    PAPER_SOFPD_INPUTS,
    SofpdBoundInputs,
    SofpdCertificate,
    sofpd_alpha_bounds,
    sofpd_certificate,
    sofpd_inputs_from_robot,
)
from orchestrator.analysis.sofpd_search import (  # noqa: F401
    SofpdTuning,
    plot_sofpd_bound_vs_alpha,
    sofpd_alpha_for_bound,
    sofpd_best_alpha,
    sofpd_feasible_alpha_intervals,
    sofpd_tune,
)

__all__ = [
    "PAPER_SOFPD_INPUTS",
    "SinhBoundInputs",
    "SinhCertificate",
    "SinhDesignReport",
    "SofpdBoundInputs",
    "SofpdCertificate",
    "SofpdTuning",
    "plot_sofpd_bound_vs_alpha",
    "sinh_certificate",
    "sinh_designed_gains_check",
    "sofpd_alpha_bounds",
    "sofpd_alpha_for_bound",
    "sofpd_best_alpha",
    "sofpd_certificate",
    "sofpd_feasible_alpha_intervals",
    "sofpd_inputs_from_robot",
    "sofpd_tune",
]
