"""Flatten frozen parameter records into FMI scalar variables and back.

A record field becomes one or more FMI parameters:

* ``float`` / ``int`` / ``bool`` / ``str`` -> one scalar named like the field;
* a tuple of floats (one per joint) -> ``name[1] ... name[n]``;
* a tuple of tuples (a table, e.g. Table 1 of the SOF-PD paper) ->
  ``name[1,1] ... name[r,c]``.

Units and descriptions come from ``dataclasses.field(metadata={...})``.
This module has no FMI dependency; the adapter and the orchestrator share it.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any


@dataclass(frozen=True)
class FlatVariable:
    """One scalar FMI parameter derived from a record field."""

    name: str
    field: str
    index: tuple[int, ...]
    kind: str  # "real" | "integer" | "boolean" | "string"
    unit: str | None
    description: str | None


def _kind(value: Any) -> str:
    if isinstance(value, bool):
        return "boolean"
    if isinstance(value, int):
        return "integer"
    if isinstance(value, float):
        return "real"
    if isinstance(value, str):
        return "string"
    raise TypeError(f"unsupported record field value {value!r}")


def flatten_record(record: Any, *, skip: tuple[str, ...] = ("n",)) -> list[FlatVariable]:
    """List the scalar variables of ``record`` (a frozen dataclass instance)."""
    out: list[FlatVariable] = []
    for f in dataclasses.fields(record):
        if f.name in skip:
            continue
        value = getattr(record, f.name)
        unit = f.metadata.get("unit")
        if unit in ("1", ""):
            unit = None
        desc = f.metadata.get("description")
        if isinstance(value, tuple) and value and isinstance(value[0], tuple):
            for r, row in enumerate(value):
                for c, item in enumerate(row):
                    out.append(
                        FlatVariable(
                            f"{f.name}[{r + 1},{c + 1}]",
                            f.name,
                            (r, c),
                            "real" if isinstance(item, (int, float)) else _kind(item),
                            unit,
                            desc,
                        )
                    )
        elif isinstance(value, tuple):
            for i, item in enumerate(value):
                kind = (
                    "real"
                    if isinstance(item, (int, float)) and not isinstance(item, bool)
                    else _kind(item)
                )
                out.append(FlatVariable(f"{f.name}[{i + 1}]", f.name, (i,), kind, unit, desc))
        elif value is None:
            continue
        else:
            out.append(FlatVariable(f.name, f.name, (), _kind(value), unit, desc))
    return out


def renamed(flat_name: str, rename: dict[str, str]) -> str:
    """Apply a field-name map to a flat name: ``renamed("kp[1]", {"kp": "Kp"}) == "Kp[1]"``."""
    base, bracket, rest = flat_name.partition("[")
    return rename.get(base, base) + bracket + rest


def record_to_flat(record: Any, *, skip: tuple[str, ...] = ("n",)) -> dict[str, Any]:
    """Map every flat variable name of ``record`` to its value."""
    values: dict[str, Any] = {}
    for var in flatten_record(record, skip=skip):
        value = getattr(record, var.field)
        for i in var.index:
            value = value[i]
        values[var.name] = float(value) if var.kind == "real" else value
    return values


def flat_to_record(template: Any, flat: dict[str, Any], *, skip: tuple[str, ...] = ("n",)) -> Any:
    """Return ``template`` with the values of ``flat`` substituted (re-validated).

    Unknown names raise ``KeyError`` listing them.
    """
    variables = {v.name: v for v in flatten_record(template, skip=skip)}
    unknown = sorted(set(flat) - set(variables))
    if unknown:
        raise KeyError(f"unknown parameter(s) {', '.join(unknown)}")
    changes: dict[str, Any] = {}
    for name, value in flat.items():
        var = variables[name]
        current = changes.get(var.field, getattr(template, var.field))
        if not var.index:
            changes[var.field] = value
        elif len(var.index) == 1:
            seq = list(current)
            seq[var.index[0]] = float(value) if var.kind == "real" else value
            changes[var.field] = tuple(seq)
        else:
            rows = [list(row) for row in current]
            rows[var.index[0]][var.index[1]] = float(value)
            changes[var.field] = tuple(tuple(row) for row in rows)
    return dataclasses.replace(template, **changes)
