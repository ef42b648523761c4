"""Small validation helpers for frozen parameter records.

Each helper raises :class:`vargain.errors.ParameterError` with a message that
names the parameter, the offending value and the allowed range.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from vargain.errors import ParameterError


def _fmt(value: object) -> str:
    if isinstance(value, float):
        return f"{value:g}"
    if isinstance(value, np.ndarray):
        return np.array2string(value, separator=", ")
    return repr(value)


def check_finite(name: str, value: float) -> float:
    """Return ``float(value)``; raise if it is not a finite real number."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ParameterError(f"{name} must be a real number; got {name}={value!r}") from None
    if not math.isfinite(v):
        raise ParameterError(f"{name} must be finite; got {name}={_fmt(v)}")
    return v


def check_positive(name: str, value: float, *, strict: bool = True) -> float:
    """Return ``value`` if it is finite and > 0 (or >= 0 with ``strict=False``)."""
    v = check_finite(name, value)
    if strict and not v > 0:
        raise ParameterError(f"{name} must be > 0; got {name}={_fmt(v)}")
    if not strict and not v >= 0:
        raise ParameterError(f"{name} must be >= 0; got {name}={_fmt(v)}")
    return v


def check_range(
    name: str,
    value: float,
    low: float | None = None,
    high: float | None = None,
    *,
    low_inclusive: bool = True,
    high_inclusive: bool = True,
) -> float:
    """Return ``value`` if it lies in the given interval."""
    v = check_finite(name, value)
    lo_ok = low is None or (v >= low if low_inclusive else v > low)
    hi_ok = high is None or (v <= high if high_inclusive else v < high)
    if not (lo_ok and hi_ok):
        lb = "-inf" if low is None else _fmt(float(low))
        hb = "inf" if high is None else _fmt(float(high))
        lbr = "[" if (low is not None and low_inclusive) else "("
        hbr = "]" if (high is not None and high_inclusive) else ")"
        raise ParameterError(f"{name} must be in {lbr}{lb}, {hb}{hbr}; got {name}={_fmt(v)}")
    return v


def check_int(name: str, value: int, low: int | None = None, high: int | None = None) -> int:
    """Return ``value`` if it is an integer in ``[low, high]``."""
    if isinstance(value, bool) or not float(value).is_integer():
        raise ParameterError(f"{name} must be an integer; got {name}={value!r}")
    v = int(value)
    if (low is not None and v < low) or (high is not None and v > high):
        lb = "-inf" if low is None else str(low)
        hb = "inf" if high is None else str(high)
        raise ParameterError(f"{name} must be an integer in [{lb}, {hb}]; got {name}={v}")
    return v


def check_less(name_a: str, a: float, name_b: str, b: float) -> None:
    """Raise unless ``a < b`` (both already validated as finite)."""
    if not a < b:
        raise ParameterError(
            f"{name_a} must be < {name_b}; got {name_a}={_fmt(a)}, {name_b}={_fmt(b)}"
        )


_FLOAT = np.dtype(float)


def as_vector(name: str, value: Sequence[float] | np.ndarray | float, n: int) -> np.ndarray:
    """Return a finite float vector of length ``n``.

    A scalar is broadcast to all ``n`` entries.
    """
    if type(value) is np.ndarray and value.dtype == _FLOAT and value.shape == (n,):
        # the hot path (a plant's torque input every step); a NaN or inf entry makes
        # the sum non-finite, and so may an overflow, which the full check clears
        if math.isfinite(sum(value.tolist())):
            return value.copy()
    arr = np.asarray(value, dtype=float)
    if arr.ndim == 0:
        arr = np.full(n, float(arr))
    if arr.shape != (n,):
        raise ParameterError(f"{name} must have {n} entries (one per joint); got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ParameterError(f"{name} must be finite; got {name}={_fmt(arr)}")
    return arr.copy()


def check_vector_nonneg(name: str, value: np.ndarray, *, strict: bool = False) -> np.ndarray:
    """Raise unless every entry is >= 0 (> 0 with ``strict=True``)."""
    bad = value <= 0 if strict else value < 0
    if np.any(bad):
        rel = "> 0" if strict else ">= 0"
        i = int(np.argmax(bad))
        raise ParameterError(
            f"{name} must be {rel} for every joint; got {name}[{i + 1}]={_fmt(float(value[i]))}"
        )
    return value
