"""Typed records for the host's TOML files, and one formatter for their errors.

Experiments, sweeps and tuning specs are frozen pydantic dataclasses
(:mod:`orchestrator.studies.experiments`, :mod:`orchestrator.batch.spec`,
:mod:`orchestrator.tuning.spec`).  :func:`load_record` validates a parsed TOML
table into one of them; every error pydantic reports (``loc``, ``input``,
``type``, ``ctx``) is rendered by :func:`format_errors` into the project's
message contract -- the file and key, the value found, what is allowed and,
for a misspelt key or choice, the closest allowed one::

    exp.toml: top level: unknown key(s) 'stop_tme'; allowed: ...; did you mean 'stop_time'?
    exp.toml: stop_time must be a number; got 'long'
    bad.toml: parameters[0] (plant.payload).range: missing key 'num'

A rule that relates several keys is a validator of its record that raises
:func:`fail` with the rest of the sentence; the formatter prefixes the
location.  The records are host-side only: the FMUs keep their own checks
(``tests/orchestrator/test_layout.py``).
"""

from __future__ import annotations

import dataclasses
import difflib
import functools
import re
import sys
import types
import typing
from pathlib import Path
from typing import Annotated, Any, TypeVar

from pydantic import AfterValidator, ConfigDict, Field, Strict, TypeAdapter, ValidationError
from pydantic_core import PydanticCustomError

from vargain.errors import ConfigurationError

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

__all__ = [
    "RECORD",
    "Bool",
    "Integer",
    "Number",
    "Params",
    "Text",
    "Name",
    "context_source",
    "fail",
    "format_errors",
    "load_record",
    "read_toml",
    "where",
]

#: Configuration of every record: unknown keys are errors, numbers are finite.
RECORD = ConfigDict(extra="forbid", allow_inf_nan=False)

#: Record fields that are not TOML keys (set by the loader).
INTERNAL = ("source",)

#: A finite number (an integer is accepted; a boolean or a string is not).
Number = Annotated[float, Strict()]
#: An integer (not a float, not a boolean).
Integer = Annotated[int, Strict()]
#: ``true`` or ``false``.
Bool = Annotated[bool, Strict()]
#: A string (free text).
Text = Annotated[str, Strict()]
#: A non-empty string.
Name = Annotated[str, Strict(), Field(min_length=1)]


def _scalars(value: dict[str, Any]) -> dict[str, Any]:
    for k, v in value.items():
        if not isinstance(v, (bool, int, float, str)):
            raise fail(f"must be a number, boolean or string; got {v!r}", at=(k,))
    return dict(value)


#: A table of scalar parameter values (number, boolean or string).
Params = Annotated[dict[str, Any], Strict(), AfterValidator(_scalars)]


def where(source: str, key: str) -> str:
    """``"file.toml: key"``, or ``key`` alone when there is no file name."""
    if not key:
        return source
    return f"{source}: {key}" if source else key


def fail(text: str, *, at: tuple[str | int, ...] = (), sep: str = " ") -> PydanticCustomError:
    """The error of a record's own rule: ``<location><sep><text>``.

    ``at`` extends the location of the record that raises it (``("range",)``
    names its ``range`` key); ``sep`` is ``" "`` for "x must ..." and ``": "``
    for a sentence about the table.  Raise the returned error.
    """
    return PydanticCustomError("rule", "{text}", {"text": text, "at": at, "sep": sep})


# ---------------------------------------------------------------------- formatting
def _path(loc: tuple[Any, ...], data: Any) -> str:
    """``parameters[0] (plant.payload).range.num`` from a pydantic ``loc``."""
    out = ""
    node = data
    for i, part in enumerate(loc):
        if isinstance(part, int):
            out += f"[{part}]"
            node = node[part] if isinstance(node, list) and 0 <= part < len(node) else None
            nxt = loc[i + 1] if i + 1 < len(loc) else None
            if isinstance(node, dict) and isinstance(node.get("target"), str) and nxt != "target":
                out += f" ({node['target']})"
        else:
            out += f".{part}" if out else str(part)
            node = node.get(part) if isinstance(node, dict) else None
    return out


def _unwrap(tp: Any) -> Any:
    while True:
        origin = typing.get_origin(tp)
        if origin is Annotated:
            tp = typing.get_args(tp)[0]
        elif origin in (typing.Union, types.UnionType):
            args = [a for a in typing.get_args(tp) if a is not type(None)]
            tp = args[0]
        else:
            return tp


def _type_at(root: Any, loc: tuple[Any, ...]) -> Any:
    """The declared type at ``loc`` inside record type ``root`` (None if unknown)."""
    tp = root
    for part in loc:
        tp = _unwrap(tp)
        if dataclasses.is_dataclass(tp) and isinstance(part, str):
            hints = typing.get_type_hints(tp, include_extras=True)
            if part not in hints:
                return None
            tp = hints[part]
        elif typing.get_origin(tp) in (tuple, list) and isinstance(part, int):
            tp = typing.get_args(tp)[0]
        elif typing.get_origin(tp) is dict and isinstance(part, str):
            tp = typing.get_args(tp)[1]
        else:
            return None
    return _unwrap(tp)


def _keys(tp: Any) -> list[str]:
    if not dataclasses.is_dataclass(tp):
        return []
    return sorted(f.name for f in dataclasses.fields(tp) if f.init and f.name not in INTERNAL)


def _close(word: str, choices: list[str]) -> str:
    near = difflib.get_close_matches(word, choices, n=1)
    return f"; did you mean {near[0]!r}?" if near else ""


def _is_number(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _one(err: dict[str, Any], data: Any, source: str, root: Any) -> str:
    """One pydantic error in the message contract."""
    kind, loc, value = err["type"], tuple(err["loc"]), err.get("input")
    ctx = err.get("ctx") or {}
    at = where(source, _path(loc, data))
    if kind == "rule":
        return f"{where(source, _path(loc + tuple(ctx['at']), data))}{ctx['sep']}{ctx['text']}"
    if kind == "value_error" and isinstance(ctx.get("error"), ConfigurationError):
        return str(ctx["error"])  # a complete message (e.g. of a referenced experiment)
    if kind == "missing":
        parent = where(source, _path(loc[:-1], data)) or "top level"
        key = loc[-1]
        if dataclasses.is_dataclass(_type_at(root, loc)):
            return f"{parent}: missing table [{key}]"
        return f"{parent}: missing key {key!r}"  # several of one table: merged by format_errors
    if kind in ("float_type", "float_parsing"):
        return f"{at} must be a number; got {value!r}"
    if kind in ("int_type", "int_parsing", "int_from_float"):
        what = "an integer" if _is_number(value) else "a number"
        return f"{at} must be {what}; got {value!r}"
    if kind == "finite_number":
        return f"{at} must be finite; got {value!r}"
    if kind == "bool_type":
        return f"{at} must be true or false; got {value!r}"
    if kind == "string_type":
        return f"{at} must be a string; got {value!r}"
    if kind == "string_too_short":
        return f"{at} must be a non-empty string; got {value!r}"
    if kind in ("tuple_type", "list_type"):
        return f"{at} must be a list; got {value!r}"
    if kind == "too_short" and ctx.get("min_length") == 1:
        return f"{at} must be a non-empty list; got {value!r}"
    if kind in ("too_short", "too_long"):
        return (
            f"{at} must have {ctx.get('min_length', ctx.get('max_length'))} entries; got {value!r}"
        )
    if kind in ("dict_type", "dataclass_type", "dataclass_args_type", "model_type"):
        return f"{at} must be a table; got {value!r}"
    if kind == "literal_error":
        choices = re.findall(r"'([^']*)'", str(ctx.get("expected", "")))
        return (
            f"{at} must be one of {', '.join(choices)}; got {value!r}"
            f"{_close(str(value), choices) if isinstance(value, str) else ''}"
        )
    ops = {
        "greater_than_equal": (">=", "ge"),
        "greater_than": (">", "gt"),
        "less_than_equal": ("<=", "le"),
        "less_than": ("<", "lt"),
    }
    if kind in ops:
        op, key = ops[kind]
        return f"{at} must be {op} {ctx[key]}; got {value!r}"
    return f"{at}: {err['msg']}; got {value!r}"  # pragma: no cover - a type not used yet


def format_errors(exc: ValidationError, data: Any, source: str, root: Any) -> str:
    """All errors of ``exc`` in the message contract, one line each.

    Unknown keys of one table are one line listing what that table allows.
    """
    lines: list[str] = []
    unknown: dict[tuple[Any, ...], list[str]] = {}
    missing: dict[tuple[Any, ...], list[str]] = {}
    for err in exc.errors():
        if err["type"] in ("extra_forbidden", "unexpected_keyword_argument"):
            unknown.setdefault(tuple(err["loc"][:-1]), []).append(str(err["loc"][-1]))
            continue
        if err["type"] == "missing" and not dataclasses.is_dataclass(_type_at(root, err["loc"])):
            keys = missing.setdefault(tuple(err["loc"][:-1]), [])
            keys.append(str(err["loc"][-1]))
            if len(keys) > 1:
                continue
        line = _one(err, data, source, root)
        if line not in lines:
            lines.append(line)
    for parent, keys in missing.items():
        if len(keys) > 1:
            label = where(source, _path(parent, data)) or "top level"
            first = f"{label}: missing key {keys[0]!r}"
            lines[lines.index(first)] = f"{label}: missing keys {', '.join(map(repr, keys))}"
    for parent, keys in unknown.items():
        allowed = _keys(_type_at(root, parent))
        label = where(source, _path(parent, data) or "top level")
        hint = "".join(_close(k, allowed) for k in keys[:1])
        lines.insert(
            0,
            f"{label}: unknown key(s) {', '.join(map(repr, sorted(keys)))}; "
            f"allowed: {', '.join(allowed)}{hint}",
        )
    return "\n".join(lines)


R = TypeVar("R")


@functools.cache
def _adapter(cls: type) -> TypeAdapter[Any]:
    return TypeAdapter(cls)


def load_record(cls: type[R], data: Any, source: str = "", *, what: str = "file") -> R:
    """Validate ``data`` (a parsed TOML table) into record ``cls``.

    Raises
    ------
    ConfigurationError
        Every problem pydantic finds, in the message contract
        (:func:`format_errors`); ``source`` names the file.
    """
    if not isinstance(data, dict):
        raise ConfigurationError(f"{source or what} must be a table")
    internal = sorted(set(INTERNAL) & set(data))
    if internal:
        label = where(source, "top level")
        raise ConfigurationError(
            f"{label}: unknown key(s) {', '.join(map(repr, internal))}; "
            f"allowed: {', '.join(_keys(cls))}"
        )
    try:
        return _adapter(cls).validate_python(data, context={"source": source})
    except ValidationError as exc:
        raise ConfigurationError(format_errors(exc, data, source, cls)) from None


def context_source(info: Any) -> str:
    """The file name a record is being loaded from ("" outside :func:`load_record`)."""
    ctx = getattr(info, "context", None) or {}
    return str(ctx.get("source", ""))


def read_toml(path: Path) -> dict[str, Any]:
    """Parse a TOML file; a syntax error names the file."""
    try:
        return tomllib.loads(Path(path).read_text())
    except tomllib.TOMLDecodeError as exc:
        raise ConfigurationError(f"{path}: invalid TOML: {exc}") from None
