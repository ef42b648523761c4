"""The co-simulation engine: vargain's fmpy master and its bridges to other masters.

* :mod:`~orchestrator.engine.master` -- :class:`System` (load, check, run a
  system of FMUs, ``sampled`` / ``jacobi``), :func:`simulate`;
* :mod:`~orchestrator.engine.ssp` -- SSP 1.0 import and export of a system;
* :mod:`~orchestrator.engine.interop` -- the same systems in libcosim, fmpy's
  SSP master and an FMU container;
* :mod:`~orchestrator.engine.extraction` -- extracted FMU folders, shared and
  removed when unused;
* :mod:`~orchestrator.engine.progress` -- progress output for terminals and logs.

May import: fmpy, ``vargain`` (errors).  Knows nothing about experiments,
studies, sweeps or the stability analysis.
"""
