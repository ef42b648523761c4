"""Exception types used across vargain.

All subclass builtins so that callers can catch them as ``ValueError`` /
``RuntimeError`` (the python-control convention).  Messages name the offending
value and what is allowed, e.g.::

    k_pl must be < k_pu; got k_pl=1200, k_pu=1100
"""

from __future__ import annotations


class ParameterError(ValueError):
    """A parameter record got a value outside its allowed range."""


class ConfigurationError(ValueError):
    """An experiment, sweep or system description is invalid."""


class SimulationError(RuntimeError):
    """A co-simulation stopped because of a fault during the run.

    Attributes
    ----------
    component, variable : str or None
        Where the fault was detected.
    time : float or None
        Simulated time of the fault, in seconds.
    """

    def __init__(
        self,
        message: str,
        *,
        component: str | None = None,
        variable: str | None = None,
        time: float | None = None,
    ) -> None:
        super().__init__(message)
        self.component = component
        self.variable = variable
        self.time = time


class OutputError(OSError):
    """Results could not be written (full disk, unwritable folder, ...).

    The message names the file; everything written before it stays on disk.
    """
