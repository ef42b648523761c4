"""Studies: experiments, controller runs, metrics, paper claims and reports.

* :mod:`~orchestrator.studies.experiments` -- experiment TOML files validated
  into frozen pydantic records (``load_experiment``, ``experiment_from_dict``, ...);
* :mod:`~orchestrator.studies.parameters` -- a run's parameters as its FMU sees
  them: set, derived (``scale_kp = 2/k_pu``) or default (``run_parameters``);
* :mod:`~orchestrator.studies.certificates` -- the stability certificate of a
  run's parameters beside its measured error (``run_certificate``);
* :mod:`~orchestrator.studies.claims` -- claim kinds, their load-time checks
  and verdicts (``check_claims``);
* :mod:`~orchestrator.studies.metrics` -- L2 norms, tracking errors and the
  ``summary.json`` entry of a run (``run_metrics``);
* :mod:`~orchestrator.studies.robots` -- robot names, joint counts and torque
  limits, read from the robot models (``robot_models.model``);
* :mod:`~orchestrator.studies.runs` -- ``system_spec``, ``run_experiment``,
  ``run_ssp`` and the ``vargain run`` command;
* :mod:`~orchestrator.studies.report` -- figures and ``report.md``.

May import: the engine (``orchestrator.engine.master``, ``.ssp``, ``.progress``),
``orchestrator.tomlcheck``, ``orchestrator.analysis`` (the certificates),
``vargain`` and the robot/law/reference cores.  Must not import
``orchestrator.batch``.
"""
