"""Analysis: stability certificates, gain-bound tuning and robot constants.

* :mod:`~orchestrator.analysis.sofpd_certificate` -- SOF-PD, Proposition 3.1:
  ``SofpdBoundInputs``, ``sofpd_certificate``, ``sofpd_alpha_bounds``, ...;
* :mod:`~orchestrator.analysis.sofpd_search` -- SOF-PD, section 4.1/4.2: the
  search over alpha (``sofpd_best_alpha``, ``sofpd_alpha_for_bound``,
  ``sofpd_tune``, ``plot_sofpd_bound_vs_alpha``, ...);
* :mod:`~orchestrator.analysis.sinh` -- SINH / PDv conditions (11), (23), (29)
  and the check of the designed gains (``sinh_certificate``,
  ``sinh_designed_gains_check``);
* :mod:`~orchestrator.analysis.robot_constants` -- k_M, k_C, k_g, lambda
  bounds of the robot models and the reference's sup norms;
* :mod:`~orchestrator.analysis.bounds_cli` -- ``vargain bound-sofpd`` /
  ``bound-sinh``.

May import: the robot and law cores only (``robot_models.model``,
``controller_fmu.gain_design``, ``reference_fmu.references``, ``vargain``);
never ``orchestrator.studies``, ``orchestrator.batch`` or the engine.
"""
