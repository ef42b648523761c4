"""Shared checks for the host's TOML configuration tables (experiments, sweeps).

Every error is a :class:`~vargain.errors.ConfigurationError` whose message
names the file and key (``where``), the value found and what is allowed.  The
experiment parser (:mod:`orchestrator.studies.experiments`) and the sweep
parser (:mod:`orchestrator.batch.spec`) both use these helpers; the checks that
relate several keys stay hand-written in those parsers (see
``docs/architecture.md``, "Configuration parsing", for why no validation
library is used).

May import: the standard library and :mod:`vargain.errors` only.
"""

from __future__ import annotations

import math
import sys
from pathlib import Path
from typing import Any

from vargain.errors import ConfigurationError

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

__all__ = ["check_keys", "number", "params", "parameter_tables", "read_toml", "string", "where"]


def where(source: str, key: str) -> str:
    """``"file.toml: key"``, or ``key`` alone when there is no file name."""
    return f"{source}: {key}" if source else key


def parameter_tables(data: dict[str, Any], source: str, parse: Any) -> tuple[Any, ...]:
    """The ``[[parameters]]`` array of a sweep or tuning spec, parsed and checked.

    ``parse(table, source, i)`` turns the i-th table into a record with a
    ``target``; at least one table is required and no target may repeat.
    """
    plist = data.get("parameters", [])
    if not isinstance(plist, list) or not plist:
        raise ConfigurationError(f"{where(source, 'parameters')}: need at least one [[parameters]]")
    parsed = tuple(parse(p, source, i) for i, p in enumerate(plist))
    seen: set[str] = set()
    for p in parsed:
        if p.target in seen:
            raise ConfigurationError(
                f"{where(source, 'parameters')}: target {p.target!r} is given twice"
            )
        seen.add(p.target)
    return parsed


def check_keys(table: dict[str, Any], allowed: set[str], where: str) -> None:
    """Reject keys of ``table`` outside ``allowed``, listing the allowed ones."""
    unknown = sorted(set(table) - allowed)
    if unknown:
        raise ConfigurationError(
            f"{where}: unknown key(s) {', '.join(map(repr, unknown))}; "
            f"allowed: {', '.join(sorted(allowed))}"
        )


def number(value: Any, where: str, *, integer: bool = False, positive: bool = False) -> float:
    """A finite number (booleans are not numbers); ``integer`` / ``positive`` narrow it."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ConfigurationError(f"{where} must be a number; got {value!r}")
    if integer and not isinstance(value, int):
        raise ConfigurationError(f"{where} must be an integer; got {value!r}")
    v = float(value)
    if positive and (not math.isfinite(v) or v <= 0):
        raise ConfigurationError(f"{where} must be finite and > 0; got {value!r}")
    if not math.isfinite(v):
        raise ConfigurationError(f"{where} must be finite; got {value!r}")
    return v


def string(value: Any, where: str) -> str:
    """A non-empty string."""
    if not isinstance(value, str) or not value:
        raise ConfigurationError(f"{where} must be a non-empty string; got {value!r}")
    return value


def params(value: Any, where: str) -> dict[str, Any]:
    """A table of scalar parameter values (number, boolean or string)."""
    if not isinstance(value, dict):
        raise ConfigurationError(f"{where} must be a table; got {value!r}")
    for k, v in value.items():
        if not isinstance(v, (bool, int, float, str)):
            raise ConfigurationError(f"{where}.{k} must be a number, boolean or string; got {v!r}")
    return dict(value)


def read_toml(path: Path) -> dict[str, Any]:
    """Parse a TOML file; a syntax error names the file."""
    try:
        return tomllib.loads(Path(path).read_text())
    except tomllib.TOMLDecodeError as exc:
        raise ConfigurationError(f"{path}: invalid TOML: {exc}") from None
