"""Progress on stderr that a terminal and a log file can both hold.

On a terminal, a tqdm bar that redraws in place.  When stderr is not a terminal
(``vargain run paper > log 2>&1``, CI, a Dask worker's log), tqdm's redraws
would each become a line; there :class:`Progress` draws nothing while the work
runs and writes one line when it is done.
"""

from __future__ import annotations

import sys
import time
from typing import Any, TextIO


def _is_terminal(stream: TextIO) -> bool:
    try:
        return bool(stream.isatty())
    except (AttributeError, ValueError):  # closed or not a real file
        return False


class Progress:
    """A progress bar over ``total`` units, or one line at :meth:`close` off a terminal.

    Parameters
    ----------
    label : str
        What is being done (``"circle: pd"``).
    total : float
        Amount of work, in ``unit``.
    unit : str
        Unit of ``total`` (``"s"`` of simulated time, ``"run"``).
    stream : file, optional
        Where to write (default: ``sys.stderr`` at construction).
    bar_format : str, optional
        tqdm's ``bar_format`` on a terminal.
    line_per_update : bool
        Off a terminal, also write one line at every :meth:`update` (a sweep:
        one line per finished run), not only at :meth:`close`.
    """

    def __init__(
        self,
        label: str,
        total: float,
        unit: str,
        *,
        stream: TextIO | None = None,
        bar_format: str | None = None,
        line_per_update: bool = False,
    ) -> None:
        self.label = label
        self.total = total
        self.unit = unit
        self.n: float = 0
        self.stream = stream if stream is not None else sys.stderr
        self.postfix: dict[str, Any] = {}
        self.line_per_update = line_per_update
        self._start = time.monotonic()
        self._closed = False
        self.bar: Any = None
        if _is_terminal(self.stream):
            from tqdm import tqdm

            kw: dict[str, Any] = {"bar_format": bar_format} if bar_format else {}
            self.bar = tqdm(total=total, desc=label, unit=unit, file=self.stream, leave=True, **kw)

    def set(self, n: float) -> None:
        """Set the amount done."""
        self.n = n
        if self.bar is not None:
            self.bar.n = n
            self.bar.refresh()

    def update(self, dn: float = 1) -> None:
        """Add ``dn`` to the amount done."""
        self.n += dn
        if self.bar is not None:
            self.bar.update(dn)
        elif self.line_per_update:
            self._line()

    def set_postfix(self, **values: Any) -> None:
        """Counters shown after the bar (and in the closing line)."""
        self.postfix.update(values)
        if self.bar is not None:
            self.bar.set_postfix(refresh=False, **values)

    def close(self) -> None:
        """Finish the bar, or write the one line that stands for it."""
        if self._closed:
            return
        self._closed = True
        if self.bar is not None:
            self.bar.close()
            return
        if not (self.line_per_update and self.n):  # the last update wrote the last line
            self._line()

    def _line(self) -> None:
        extra = "".join(f", {k} {v}" for k, v in self.postfix.items())
        print(
            f"{self.label}: {self.n:g}/{self.total:g} {self.unit}{extra} in "
            f"{time.monotonic() - self._start:.1f} s",
            file=self.stream,
            flush=True,
        )
