"""Performance metrics of the papers, computed from recorded traces.

The L2 norm of the tracking error (SOF-PD paper §4.4, after [43])::

    L2[q̃] = sqrt( 1/(T - t0) ∫_{t0}^{T} q̃ᵀ q̃ dt )

is evaluated with the trapezoidal rule on the 2.5 ms samples.  The per-joint
norm replaces q̃ᵀq̃ by q̃_i².
"""

from __future__ import annotations

import numpy as np


def _trapezoid(y: np.ndarray, t: np.ndarray) -> float:
    return float(np.sum(0.5 * (y[1:] + y[:-1]) * np.diff(t)))


def l2_norm(t: np.ndarray, error: np.ndarray, window: tuple[float, float] | None = None) -> float:
    """L2 norm of an (N, n) error trace over ``window`` (s), same units as the error."""
    t, e = _window(t, error, window)
    if len(t) < 2:
        return float("nan")
    sq = np.sum(np.atleast_2d(e.T).T ** 2, axis=1) if e.ndim == 2 else e**2
    return float(np.sqrt(_trapezoid(sq, t) / (t[-1] - t[0])))


def l2_per_joint(
    t: np.ndarray, error: np.ndarray, window: tuple[float, float] | None = None
) -> list[float]:
    """Per-joint L2 norms of an (N, n) error trace."""
    return [l2_norm(t, error[:, i], window) for i in range(error.shape[1])]


def _window(
    t: np.ndarray, y: np.ndarray, window: tuple[float, float] | None
) -> tuple[np.ndarray, np.ndarray]:
    if window is None:
        return t, y
    a, b = window
    tol = 1e-9
    mask = (t >= a - tol) & (t <= b + tol)
    return t[mask], y[mask]


def value_range(x: np.ndarray) -> list[list[float]]:
    """Per-column [min, max] of an (N, n) array."""
    return [[float(np.min(x[:, i])), float(np.max(x[:, i]))] for i in range(x.shape[1])]
