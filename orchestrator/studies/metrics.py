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
from collections.abc import Sequence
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
    seg = _trapezoids(t, np.ascontiguousarray((error * error).T))
    total, per_joint = _l2_of_stack(seg[None], t, window)
    return total[0], per_joint[0]


def _trapezoids(t: np.ndarray, sq: np.ndarray) -> np.ndarray:
    """The trapezoids ``(e_k² + e_{k+1}²)/2 · (t_{k+1} − t_k)`` of every joint, shape (..., n, N−1).

    ``sq`` holds the squared errors joint by joint, shape (..., n, N), C
    order: so a window's integral is the pairwise sum of a contiguous slice of
    each row, the same additions as the trapezoidal rule applied to the
    window's samples alone (and the same for a run alone or in a stack of runs).
    """
    return 0.5 * (sq[..., 1:] + sq[..., :-1]) * np.diff(t)


def _l2_of_stack(
    seg: np.ndarray, t: np.ndarray, window: tuple[float, float] | None
) -> tuple[list[float], list[list[float]]]:
    """The L2 norms over ``window`` of each run's trapezoids ``seg[r]`` (runs, n, N):
    ``(totals, per joint)`` as lists over the runs."""
    runs, n = seg.shape[0], seg.shape[1]
    a, b = _window_slice(t, window)
    if b - a < 2:  # no two samples inside: undefined
        return [math.nan] * runs, [[math.nan] * n for _ in range(runs)]
    span = float(t[b - 1] - t[a])
    integrals = np.sum(seg[..., a : b - 1], axis=-1)  # (runs, n)
    total = integrals[:, 0].copy()
    for i in range(1, n):  # the joints left to right, as sum() adds them
        total += integrals[:, i]
    return np.sqrt(total / span).tolist(), np.sqrt(integrals / span).tolist()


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


def tip_positions(exp: Experiment, q: np.ndarray) -> np.ndarray:
    """Tip positions ``(x, z)`` (m) of the joint positions ``q`` (N, n), shape (N, 2):
    :func:`reference_fmu.references.planar_fk` of every sample (joints 2 and 3,
    the shoulder/elbow plane), as one array operation."""
    from orchestrator.studies.robots import link_lengths

    l1, l2 = link_lengths(exp.robot)
    q2, q23 = q[:, 1], q[:, 1] + q[:, 2]
    return np.column_stack(
        [l1 * np.sin(q2) + l2 * np.sin(q23), -l1 * np.cos(q2) - l2 * np.cos(q23)]
    )


def cartesian_error(exp: Experiment, result: SimulationResult) -> np.ndarray:
    """Tip position error in the shoulder/elbow plane (m), shape (N+1, 2)."""
    qd = result.signal("reference", "qd", exp.n)
    q = result.signal("plant", "q", exp.n)
    return tip_positions(exp, qd) - tip_positions(exp, q)


def run_metrics(exp: Experiment, result: SimulationResult) -> dict[str, Any]:
    """The summary.json entry of one run (:func:`run_metrics_many` of one)."""
    return run_metrics_many(exp, [result])[0]


#: Runs whose metrics :func:`run_metrics_many` computes in one stack of arrays.
STACK_RUNS = 64


def run_metrics_many(
    exp: Experiment,
    results: Sequence[SimulationResult],
    *,
    flat: bool = False,
) -> list[dict[str, Any]]:
    """The summary.json entries of several runs of ``exp``, in order.

    Runs recorded at the same times with the same signals (a sweep's runs of
    one controller) are stacked, up to :data:`STACK_RUNS` at a time: every
    metric is one array operation over the stack (:class:`_Stack`).  Per run,
    the numbers are those of the run alone (the same elementwise operations
    and the same pairwise sums along each run's rows).

    Parameters
    ----------
    flat : bool
        Each entry as :func:`orchestrator.batch.results.flatten_metrics` gives
        it (a sweep row's columns), built without the nested entry.
    """
    out: list[dict[str, Any]] = [{} for _ in results]
    groups: dict[tuple[Any, ...], list[int]] = {}
    for i, r in enumerate(results):
        t = r.time
        if len(t) < 2:
            out[i] = _header(r)  # flat as it is
            continue
        key = (len(t), float(t[0]), float(t[-1]), tuple(r.names))
        groups.setdefault(key, []).append(i)
    for members in groups.values():
        first = results[members[0]].time
        # bytewise (3 kB of a 1 s run: faster than array_equal, and stricter)
        times = first.tobytes()
        same = [i for i in members if results[i].time.tobytes() == times]
        stacked = set(same)
        rest = [[i] for i in members if i not in stacked]
        for chunk in [same[k : k + STACK_RUNS] for k in range(0, len(same), STACK_RUNS)] + rest:
            stack = _Stack(exp, [results[i] for i in chunk])
            for i, entry in zip(chunk, stack.flat() if flat else stack.entries(), strict=True):
                out[i] = entry
    return out


def _header(result: SimulationResult) -> dict[str, Any]:
    return {
        "completed": result.completed,
        "error": result.error,
        "steps": max(len(result.time) - 1, 0),
        "wall_time_s": result.wall_time,
    }


class _Stack:
    """The metrics of runs recorded at the same times with the same signals (>= 2
    samples), as lists over the runs: each computed once for the whole stack."""

    def __init__(self, exp: Experiment, results: Sequence[SimulationResult]) -> None:
        n = self.n = exp.n
        self.exp, self.results = exp, results
        t = self.t = results[0].time
        names = results[0].names
        # one signal per row, (runs, signals, N+1) in C order: the reductions over
        # time run along contiguous rows (one transposing copy per run)
        signals = np.empty((len(results), len(names), len(t)))
        for k, r in enumerate(results):
            signals[k] = r.values.T

        def rows(component: str, variable: str) -> np.ndarray:
            """``component.variable[1..n]`` one joint per row: (runs, n, N+1)."""
            wanted = [f"{component}.{variable}[{i + 1}]" for i in range(n)]
            first = names.index(wanted[0])
            if names[first : first + n] == wanted:
                return signals[:, first : first + n, :]
            return signals[:, [names.index(w) for w in wanted], :]

        e = rows("reference", "qd") - rows("plant", "q")  # q̃ = qd − q, as tracking_error
        seg = _trapezoids(t, e * e)  # once: every window sums a slice of it
        self.l2 = _l2_of_stack(seg, t, None)
        self.windows = {name: _l2_of_stack(seg, t, w) for name, w in exp.windows.items()}
        abs_tau = np.abs(rows("controller", "tau"))
        self.max_abs_tau = abs_tau.max(axis=2).tolist()
        limits = np.asarray(torque_limits(exp.robot), dtype=float) + 1e-12
        over = np.logical_or.reduce(abs_tau > limits[:, None], axis=1)  # (runs, N+1)
        self.samples_over = np.count_nonzero(over, axis=1).tolist()
        self.gains: dict[str, list[list[list[float]]]] = {}
        for gain in ("kp", "kv"):
            if f"controller.{gain}[1]" in names:
                g = rows("controller", gain)
                # min, max, at t0 (first sample), at the stop time
                self.gains[gain] = [
                    x.tolist() for x in (g.min(axis=2), g.max(axis=2), g[:, :, 0], g[:, :, -1])
                ]
        self.final_error = e[:, :, -1].tolist()
        self.cartesian: list[tuple[float, dict[str, float], float]] = []
        if exp.cartesian:
            for result in results:
                ce = cartesian_error(exp, result)
                self.cartesian.append(
                    (
                        l2_norm(t, ce),
                        {name: l2_norm(t, ce, w) for name, w in exp.windows.items()},
                        float(np.max(np.linalg.norm(ce, axis=1))),
                    )
                )

    def entries(self) -> list[dict[str, Any]]:
        """The summary.json entries."""
        samples = len(self.t)
        entries = [_header(r) for r in self.results]
        for k, entry in enumerate(entries):
            entry["l2"], entry["l2_per_joint"] = self.l2[0][k], self.l2[1][k]
            entry["l2_windows"] = {
                name: {"l2": total[k], "l2_per_joint": per_joint[k], "window": list(w)}
                for (name, (total, per_joint)), w in zip(
                    self.windows.items(), self.exp.windows.values(), strict=True
                )
            }
            entry["max_abs_tau"] = self.max_abs_tau[k]
            entry["saturated"] = self.samples_over[k] > 0
            entry["saturated_fraction"] = self.samples_over[k] / samples
            for gain, (lo, hi, first, last) in self.gains.items():
                entry[f"{gain}_range"] = [[a, b] for a, b in zip(lo[k], hi[k], strict=True)]
                entry[f"{gain}_initial"] = first[k]
                entry[f"{gain}_final"] = last[k]
            entry["final_error"] = self.final_error[k]
            if self.cartesian:
                total, windows, peak = self.cartesian[k]
                entry["cartesian_l2"] = total
                entry["cartesian_l2_windows"] = windows
                entry["cartesian_max_error"] = peak
        return entries

    def flat(self) -> list[dict[str, Any]]:
        """The entries as :func:`orchestrator.batch.results.flatten_metrics` lays them
        out (a sweep's columns), built column by column."""
        results, samples = self.results, len(self.t)
        joints = range(1, self.n + 1)
        keys: list[str] = ["completed", "error", "steps", "wall_time_s"]
        columns: list[Any] = [
            [r.completed for r in results],
            [r.error for r in results],
            [max(len(r.time) - 1, 0) for r in results],
            [r.wall_time for r in results],
        ]

        def per_joint(key: str, rows: list[list[float]]) -> None:
            keys.extend(key.format(i) for i in joints)
            columns.extend(zip(*rows, strict=True))

        keys.append("l2")
        columns.append(self.l2[0])
        per_joint("l2_per_joint_{}", self.l2[1])
        for name, (total, rows) in self.windows.items():
            keys.append(f"l2_{name}")
            columns.append(total)
            per_joint(f"l2_{name}_joint_{{}}", rows)
        per_joint("max_abs_tau_{}", self.max_abs_tau)
        keys += ["saturated", "saturated_fraction"]
        columns += [[k > 0 for k in self.samples_over], [k / samples for k in self.samples_over]]
        for gain, (lo, hi, first, last) in self.gains.items():
            for i in joints:
                keys += [f"{gain}_range_min_{i}", f"{gain}_range_max_{i}"]
                columns += [[row[i - 1] for row in lo], [row[i - 1] for row in hi]]
            per_joint(f"{gain}_initial_{{}}", first)
            per_joint(f"{gain}_final_{{}}", last)
        per_joint("final_error_{}", self.final_error)
        if self.cartesian:
            keys.append("cartesian_l2")
            columns.append([c[0] for c in self.cartesian])
            for name in self.exp.windows:
                keys.append(f"cartesian_l2_{name}")
                columns.append([c[1][name] for c in self.cartesian])
            keys.append("cartesian_max_error")
            columns.append([c[2] for c in self.cartesian])
        return [dict(zip(keys, row, strict=True)) for row in zip(*columns, strict=True)]
