"""Reference generators of the papers' experiments and their FMU adapter.

``reference_fmu.references`` holds the pure cores (Table 3 trajectory,
constant set-point, the Cartesian circle of the SINH paper);
``reference_fmu.slave`` maps them onto FMI variables.  Kept apart from the
orchestrator so that the reference FMUs ship only FMU-side packages and never
shadow the host's ``orchestrator`` package.
"""
