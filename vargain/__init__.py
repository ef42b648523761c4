"""vargain: variable-gain robot controllers as FMI 2.0 co-simulation components.

This package holds the light, dependency-free pieces shared by the FMUs and the
orchestrator (errors, parameter validation, the pythonfmu adapter) and the
command-line interface.  It must stay importable inside an FMU: importing it
must not import fmpy, matplotlib or dask.
"""

__version__ = "0.1.0"
