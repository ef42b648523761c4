"""Objective and constraint values of one trial, from its result row.

A trial's row is the sweep engine's row (:func:`orchestrator.batch.execution.run_task`):
the searched parameter values under their targets plus every metric of
:func:`orchestrator.studies.metrics.run_metrics`, flattened.

Constraint values follow Optuna's convention: a value ``<= 0`` is satisfied,
``> 0`` is violated.  ``lhs <= rhs`` gives ``(lhs - rhs) / s`` with
``s = |rhs|`` (1 when ``rhs = 0``), i.e. the relative violation, after an
absolute tolerance of 1e-9 (the same as the report's ``max_tau_within``
claims); ``>=`` the mirror image; ``==`` gives ``|lhs - rhs| / s``.  A
``[*]`` side makes one constraint value per joint.
"""

from __future__ import annotations

import math
from typing import Any

from orchestrator.studies.robots import torque_limits
from orchestrator.tuning.spec import Constraint, Operand, TuneSpec, column_of, has_gains

#: Absolute tolerance of every comparison.
TOL = 1e-9


def _width(c: Constraint) -> int | None:
    for side in (c.lhs, c.rhs):
        if side.index == "*":
            return -1
        if side.kind == "number" and len(side.values) > 1:
            return -1
    return None


def _value(spec: TuneSpec, side: Operand, row: dict[str, Any], joint: int | None) -> float:
    exp = spec.experiment
    idx: int | None
    if side.index == "*":
        idx = joint
    elif side.index is None:
        idx = None
    else:
        idx = int(side.index)
    if side.kind == "number":
        if len(side.values) == 1:
            return side.values[0]
        return side.values[(joint or 1) - 1]
    if side.kind == "const":
        assert idx is not None
        return float(torque_limits(exp.robot)[idx - 1])
    if side.kind == "param":
        v = row.get(side.name)
    else:
        v = row.get(column_of(exp, side.name, idx, gains=has_gains(exp)))
    if v is None:
        return math.nan
    return float(v)


def constraint_labels(spec: TuneSpec) -> list[str]:
    """One label per constraint value (``max_abs_tau[2] <= tau_max[2]``), in order."""
    out = []
    for c in spec.constraints:
        if _width(c) is None:
            out.append(c.expr)
        else:
            out += [c.expr.replace("[*]", f"[{j}]") for j in range(1, spec.experiment.n + 1)]
    return out


def constraint_values(spec: TuneSpec, row: dict[str, Any]) -> list[float]:
    """Optuna constraint values (``<= 0`` satisfied) of a finished run's row.

    A metric that is missing or NaN gives ``+inf`` (violated): Optuna rejects
    NaN constraint values.
    """
    out: list[float] = []
    n = spec.experiment.n
    for c in spec.constraints:
        joints: list[int | None] = [None] if _width(c) is None else list(range(1, n + 1))
        for j in joints:
            a = _value(spec, c.lhs, row, j)
            b = _value(spec, c.rhs, row, j)
            if not (math.isfinite(a) and math.isfinite(b)):
                out.append(math.inf)
                continue
            scale = abs(b) if b != 0 else 1.0
            if c.op in ("<=", "<"):
                v = a - b - (TOL if c.op == "<=" else -TOL)
            elif c.op in (">=", ">"):
                v = b - a - (TOL if c.op == ">=" else -TOL)
            else:
                v = abs(a - b) - TOL
            # a satisfied constraint reports how much room is left, violated how much over
            out.append(v / scale)
    return out


def objective_value(spec: TuneSpec, row: dict[str, Any]) -> float:
    """The objective metric of a row (NaN when missing)."""
    from orchestrator.tuning.spec import _operand

    exp = spec.experiment
    op = _operand(spec.metric, "objective")
    idx = None if op.index is None else int(op.index)
    v = row.get(column_of(exp, op.name, idx, gains=has_gains(exp)))
    return math.nan if v is None else float(v)


def feasible(values: list[float]) -> bool:
    """Every constraint value ``<= 0``."""
    return all(v <= 0 for v in values)
