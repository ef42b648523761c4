"""Performance metrics of the papers, computed from recorded traces.

The L2 norm of the tracking error (SOF-PD paper §4.4, after [43])::

    L2[q̃] = sqrt( 1/(T - t0) ∫_{t0}^{T} q̃ᵀ q̃ dt )

is evaluated with the trapezoidal rule on the 2.5 ms samples.  The per-joint
norm replaces q̃ᵀq̃ by q̃_i².

:func:`run_metrics` is the ``summary.json`` entry of one controller run (and a
sweep row's metrics): L2 norms over the experiment's windows, torque peaks and
saturation against the robot's own limits (:mod:`orchestrator.studies.robots`),
gain ranges and, where asked, the Cartesian error.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

import numpy as np

from orchestrator.studies.robots import torque_limits

if TYPE_CHECKING:
    from orchestrator.engine.master import SimulationResult
    from orchestrator.studies.experiments import Experiment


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


def l2_norms(
    t: np.ndarray, error: np.ndarray, window: tuple[float, float] | None = None
) -> tuple[float, list[float]]:
    """:func:`l2_norm` and :func:`l2_per_joint` of an (N, n) error trace in one pass.

    The same trapezoidal integrals, all joints in one array operation (a sweep
    computes them for every run); the total is the root of the summed joint
    integrals, equal to :func:`l2_norm` up to the order of the additions.  The
    squares are laid out joint by joint first, so the sums (and the result, to
    the bit) do not depend on the memory layout of ``error``.
    """
    return _l2_of_segments(_segments(t, error), t, window)


def _segments(t: np.ndarray, error: np.ndarray) -> np.ndarray:
    """The trapezoids of an (N, n) error trace, see :func:`_trapezoids`."""
    return _trapezoids(t, np.ascontiguousarray((error * error).T))


def _trapezoids(t: np.ndarray, sq: np.ndarray) -> np.ndarray:
    """The trapezoids ``(e_k² + e_{k+1}²)/2 · (t_{k+1} − t_k)`` of every joint, shape (n, N−1).

    ``sq`` holds the squared errors joint by joint, shape (n, N), C order: so
    a window's integral is the pairwise sum of a contiguous slice of each row,
    the same additions as the trapezoidal rule applied to the window's samples
    alone.
    """
    return 0.5 * (sq[:, 1:] + sq[:, :-1]) * np.diff(t)


def _joint_rows(result: SimulationResult, component: str, variable: str, n: int) -> np.ndarray:
    """``component.variable[1..n]`` one joint per row, shape (n, N+1), C order.

    Reductions over time then run along contiguous rows (over the recorded
    (N+1, n) columns they are several times slower).
    """
    return np.ascontiguousarray(result.signal(component, variable, n).T)


def _l2_of_segments(
    seg: np.ndarray, t: np.ndarray, window: tuple[float, float] | None
) -> tuple[float, list[float]]:
    a, b = _window_slice(t, window)
    if b - a < 2:
        return float("nan"), [float("nan")] * seg.shape[0]
    integrals = np.sum(seg[:, a : b - 1], axis=1).tolist()
    span = float(t[b - 1] - t[a])
    return math.sqrt(sum(integrals) / span), [math.sqrt(x / span) for x in integrals]


#: Samples within this distance (s) of a window's ends belong to the window.
_WINDOW_TOLERANCE = 1e-9


def _window_slice(t: np.ndarray, window: tuple[float, float] | None) -> tuple[int, int]:
    """``(start, stop)`` indices of the samples of the sorted times ``t`` inside ``window``."""
    if window is None:
        return 0, len(t)
    lo, hi = window
    start = int(np.searchsorted(t, lo - _WINDOW_TOLERANCE, side="left"))
    stop = int(np.searchsorted(t, hi + _WINDOW_TOLERANCE, side="right"))
    return start, max(start, stop)


def _window(
    t: np.ndarray, y: np.ndarray, window: tuple[float, float] | None
) -> tuple[np.ndarray, np.ndarray]:
    a, b = _window_slice(t, window)
    return t[a:b], y[a:b]


def tracking_error(exp: Experiment, result: SimulationResult) -> np.ndarray:
    """q̃ = qd − q (rad), shape (N+1, n)."""
    n = exp.n
    return result.signal("reference", "qd", n) - result.signal("plant", "q", n)


def cartesian_error(exp: Experiment, result: SimulationResult) -> np.ndarray:
    """Tip position error in the shoulder/elbow plane (m), shape (N+1, 2)."""
    from orchestrator.studies.robots import link_lengths
    from reference_fmu.references import planar_fk

    qd = result.signal("reference", "qd", exp.n)
    q = result.signal("plant", "q", exp.n)
    l1, l2 = link_lengths(exp.robot)
    pd = np.array([planar_fk(a[1], a[2], l1, l2) for a in qd])
    pa = np.array([planar_fk(a[1], a[2], l1, l2) for a in q])
    return pd - pa


def run_metrics(exp: Experiment, result: SimulationResult) -> dict[str, Any]:
    """The summary.json entry of one run."""
    n = exp.n
    t = result.time
    out: dict[str, Any] = {
        "completed": result.completed,
        "error": result.error,
        "steps": max(len(t) - 1, 0),
        "wall_time_s": result.wall_time,
    }
    if len(t) < 2:
        return out
    # q̃ = qd − q one joint per row, shape (n, N+1): the same numbers as tracking_error
    e = _joint_rows(result, "reference", "qd", n) - _joint_rows(result, "plant", "q", n)
    seg = _trapezoids(t, e * e)  # once: every window sums a slice of it
    out["l2"], out["l2_per_joint"] = _l2_of_segments(seg, t, None)
    out["l2_windows"] = {}
    for name, w in exp.windows.items():
        total, per_joint = _l2_of_segments(seg, t, w)
        out["l2_windows"][name] = {"l2": total, "l2_per_joint": per_joint, "window": list(w)}
    abs_tau = np.abs(_joint_rows(result, "controller", "tau", n))
    limits = np.asarray(torque_limits(exp.robot), dtype=float) + 1e-12
    over = np.logical_or.reduce(abs_tau > limits[:, None], axis=0)  # some joint saturated
    out["max_abs_tau"] = abs_tau.max(axis=1).tolist()
    out["saturated"] = bool(over.any())
    out["saturated_fraction"] = np.count_nonzero(over) / len(over)
    for gain in ("kp", "kv"):
        name = f"controller.{gain}[1]"
        if name in result.names:
            g = _joint_rows(result, "controller", gain, n)
            lo, hi = g.min(axis=1).tolist(), g.max(axis=1).tolist()
            out[f"{gain}_range"] = [[a, b] for a, b in zip(lo, hi, strict=True)]
            out[f"{gain}_initial"] = g[:, 0].tolist()  # gain at t0 (first sample)
            out[f"{gain}_final"] = g[:, -1].tolist()  # gain at the stop time
    out["final_error"] = e[:, -1].tolist()
    if exp.cartesian:
        ce = cartesian_error(exp, result)
        out["cartesian_l2"] = l2_norm(t, ce)
        out["cartesian_l2_windows"] = {name: l2_norm(t, ce, w) for name, w in exp.windows.items()}
        out["cartesian_max_error"] = float(np.max(np.linalg.norm(ce, axis=1)))
    return out
