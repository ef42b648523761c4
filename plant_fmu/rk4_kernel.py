"""Unrolled RK4 kernel of the plant's all-joints-moving substeps.

The hot path of :class:`plant_fmu.plant.PlantCore` is the RK4 substep in which
every joint slides (the Karnopp model's all-free mode, ``sgn = sign(q')``,
no joint stopping inside the substep: about 90 % of the substeps of a tracking
run).  For the 2- and 3-joint arms, Python arithmetic on named floats is about
seven times cheaper than list comprehensions over ``zip`` and far cheaper than
numpy on 2-element arrays, so this module writes that substep out joint by
joint, once per joint count, the way :mod:`dataclasses` generates
``__init__``: :func:`moving_kernel` builds the source text below for ``n``
joints and compiles it (cached per ``n``).

The arithmetic is, operation for operation and in the same order, that of the
general path :meth:`plant_fmu.plant.PlantCore._rk4_mode_reference` in the all-free
mode, so the results are bit-identical (``tests/plant_fmu/test_rk4_kernel.py``
checks this against the general path on random states).

Kernel signature::

    kernel(q, dq, tau, dt, count, aba, bq, bv, bt, fv, fc) -> (done, q, dq)

``q``, ``dq``, ``tau``, ``fv``, ``fc`` are sequences of ``n`` floats (``fv``,
``fc`` the viscous and Coulomb coefficients), ``aba(bq, bv, bt)`` returns the
joint accelerations (``pinocchio.aba`` through
:meth:`robot_models.model.RobotModel.forward_dynamics`) and ``bq``, ``bv``, ``bt``
are its reused argument arrays.  The kernel runs up to ``count`` substeps of
length ``dt`` with ``tau`` held and stops early, *before* a substep, when
some ``|q'_i| <= v_stick`` (a joint is at rest: mode selection is needed), or
*after computing* a substep in which a joint's velocity would reach zero or
reverse (a stop event: that substep is discarded).  It returns how many
substeps it completed and the state after them, as tuples of floats; the
caller runs the general stick–slip path from there.
"""

from __future__ import annotations

from collections.abc import Callable
from functools import cache
from typing import Any

__all__ = ["mode_kernel", "moving_kernel"]

Kernel = Callable[..., tuple[int, tuple[float, ...], tuple[float, ...]]]


def _source(n: int, v_stick: float, coulomb: bool = True, viscous: bool = True) -> str:
    """Source text of the kernel for ``n`` joints (see the module docstring).

    ``coulomb=False`` gives the smooth kernel of ``PlantCore._rk4_smooth`` (no
    rest test, no Coulomb torque, no stop test: it always completes ``count``
    substeps); ``viscous=False`` drops the ``Fv q'`` term as that method does.
    """
    r = range(n)

    def names(prefix: str) -> str:
        return ", ".join(f"{prefix}{i}" for i in r)

    def tup(prefix: str) -> str:
        return f"({names(prefix)},)"

    lines = [
        "def kernel(q, dq, tau, dt, count, aba, bq, bv, bt, fv, fc):",
        f"    {names('q')}, = q",
        f"    {names('v')}, = dq",
        f"    {names('t')}, = tau",
        f"    {names('f')}, = fv",
        f"    {names('c')}, = fc",
        "    half = 0.5 * dt",
        "    s = dt / 6.0",
        "    done = 0",
        "    while done < count:",
    ]
    if coulomb:
        lines += [
            # a joint at rest needs mode selection (PlantCore._select_mode)
            "        if " + " or ".join(f"abs(v{i}) <= {v_stick!r}" for i in r) + ":",
            "            break",
            # frozen Coulomb torque of the sliding joints, kin = Fc sign(q')
            *(f"        k{i} = c{i} if v{i} > 0.0 else -c{i}" for i in r),
        ]

    def torque(i: int, vel: str) -> str:
        if coulomb:  # tau - Fv v - kin (PlantCore._accel_mode, all free)
            return f"t{i} - f{i} * {vel} - k{i}"
        if viscous:  # tau - Fv v (PlantCore._rk4_smooth)
            return f"t{i} - f{i} * {vel}"
        return f"t{i}"

    def stage(a: str, qpos: list[str], vel: list[str]) -> list[str]:
        # accel(q, v) = aba(q, v, tau - Fv v - kin)  (PlantCore._accel_mode, all free)
        out = []
        for i in r:
            out.append(f"        bq[{i}] = {qpos[i]}")
            out.append(f"        bv[{i}] = {vel[i]}")
            out.append(f"        bt[{i}] = {torque(i, vel[i])}")
        out.append(f"        {names(a)}, = aba(bq, bv, bt).tolist()")
        return out

    lines += _rk4_stages(r, stage, "        ")
    if coulomb:
        # a joint whose velocity reaches zero or reverses: stop event, general path
        lines += [
            "        if " + " or ".join(f"(n{i} if k{i} > 0.0 else -n{i}) <= 0.0" for i in r) + ":",
            "            break",
        ]
    lines += [f"        q{i} = q{i} + s * (v{i} + 2.0 * w2_{i} + 2.0 * w3_{i} + w4_{i})" for i in r]
    lines += [f"        v{i} = n{i}" for i in r]
    lines += [
        "        done += 1",
        f"    return done, {tup('q')}, {tup('v')}",
    ]
    return "\n".join(lines) + "\n"


def _rk4_stages(
    r: range, stage: Callable[[str, list[str], list[str]], list[str]], indent: str
) -> list[str]:
    """The four RK4 stages and the new velocities ``n_i``, in the order of the numpy
    expressions of ``PlantCore._rk4_mode_reference`` / ``_rk4_smooth`` (``half = 0.5 dt``)."""
    lines = stage("a1_", [f"q{i}" for i in r], [f"v{i}" for i in r])
    lines += [f"{indent}w2_{i} = v{i} + half * a1_{i}" for i in r]
    lines += [f"{indent}p2_{i} = q{i} + half * v{i}" for i in r]
    lines += stage("a2_", [f"p2_{i}" for i in r], [f"w2_{i}" for i in r])
    lines += [f"{indent}w3_{i} = v{i} + half * a2_{i}" for i in r]
    lines += [f"{indent}p3_{i} = q{i} + half * w2_{i}" for i in r]
    lines += stage("a3_", [f"p3_{i}" for i in r], [f"w3_{i}" for i in r])
    lines += [f"{indent}w4_{i} = v{i} + dt * a3_{i}" for i in r]
    lines += [f"{indent}p4_{i} = q{i} + dt * w3_{i}" for i in r]
    lines += stage("a4_", [f"p4_{i}" for i in r], [f"w4_{i}" for i in r])
    lines += [
        f"{indent}n{i} = v{i} + s * (a1_{i} + 2.0 * a2_{i} + 2.0 * a3_{i} + a4_{i})" for i in r
    ]
    return lines


def _mode_source(n: int, free: tuple[int, ...]) -> str:
    """Source of one RK4 step in the frozen stick–slip mode with ``free`` joints sliding.

    Operation for operation ``PlantCore._rk4_mode_reference`` with some joint
    stuck: per stage ``M = crba(q)`` (upper triangle), ``h = nle(q, q')``,
    ``rhs_F = tau_F - Fv_F q'_F - kin_F - h_F`` and the closed form of
    ``plant._solve_free`` for one or two free joints; stuck joints have zero
    acceleration, and end the step exactly where they started with zero speed.
    """
    if not 1 <= len(free) <= 2 or len(free) >= n or list(free) != sorted(set(free)):
        raise ValueError(f"free must be 1 or 2 sorted joints of {n} with one stuck; got {free}")
    r = range(n)

    def names(prefix: str) -> str:
        return ", ".join(f"{prefix}{i}" for i in r)

    def stage(a: str, qpos: list[str], vel: list[str]) -> list[str]:
        out = []
        for i in r:
            out.append(f"    bq[{i}] = {qpos[i]}")
            out.append(f"    bv[{i}] = {vel[i]}")
        out.append("    m = crba(bq).tolist()")
        out.append(f"    {names('h')}, = nle(bq, bv).tolist()")
        for i in free:
            out.append(f"    r{i} = t{i} - f{i} * {vel[i]} - k{i} - h{i}")
        if len(free) == 1:
            (i,) = free
            out.append(f"    {a}{i} = r{i} / m[{i}][{i}]")
        else:
            i, j = free
            out.append(f"    ma, mc, md = m[{i}][{i}], m[{i}][{j}], m[{j}][{j}]")
            out.append("    det = ma * md - mc * mc")
            out.append(f"    {a}{i} = (md * r{i} - mc * r{j}) / det")
            out.append(f"    {a}{j} = (ma * r{j} - mc * r{i}) / det")
        out += [f"    {a}{i} = 0.0" for i in r if i not in free]
        return out

    lines = [
        "def kernel(q, dq, tau, dt, kin, crba, nle, bq, bv, fv):",
        f"    {names('q')}, = q",
        f"    {names('v')}, = dq",
        f"    {names('t')}, = tau",
        f"    {names('f')}, = fv",
        f"    {names('k')}, = kin",
        "    half = 0.5 * dt",
        "    s = dt / 6.0",
    ]
    lines += _rk4_stages(r, stage, "    ")
    new_q = []
    for i in r:
        if i in free:
            lines.append(f"    x{i} = q{i} + s * (v{i} + 2.0 * w2_{i} + 2.0 * w3_{i} + w4_{i})")
            new_q.append((f"x{i}", f"n{i}"))
        else:
            new_q.append((f"q{i}", "0.0"))
    lines.append(
        f"    return ({', '.join(x for x, _ in new_q)},), ({', '.join(v for _, v in new_q)},)"
    )
    return "\n".join(lines) + "\n"


@cache
def mode_kernel(n: int, free: tuple[int, ...]) -> Callable[..., Any]:
    """The compiled RK4 step of the frozen mode with the joints ``free`` sliding.

    ``kernel(q, dq, tau, dt, kin, crba, nle, bq, bv, fv) -> (q_new, dq_new)``
    (tuples of floats); ``crba(q)`` and ``nle(q, dq)`` are ``pinocchio.crba``
    and ``pinocchio.nonLinearEffects`` bound to the model and its data, ``kin``
    the frozen Coulomb torques, ``dq`` zero on the stuck joints.
    """
    namespace: dict[str, Any] = {}
    source = _mode_source(n, free)
    exec(compile(source, f"<rk4 mode kernel n={n} free={free}>", "exec"), namespace)  # noqa: S102
    return namespace["kernel"]


@cache
def moving_kernel(n: int, v_stick: float, coulomb: bool = True, viscous: bool = True) -> Kernel:
    """The compiled all-joints-moving RK4 kernel for ``n`` joints.

    Parameters
    ----------
    n : int
        Number of joints (>= 1).
    v_stick : float
        Speed (rad/s) at or below which a joint counts as at rest.
    coulomb : bool
        ``False``: the smooth kernel (no Coulomb friction, no rest or stop
        tests), bit-identical to ``PlantCore._rk4_smooth``.
    viscous : bool
        With ``coulomb=False``: include the viscous term ``Fv q'``.

    Returns
    -------
    callable
        ``kernel(q, dq, tau, dt, count, aba, bq, bv, bt, fv, fc)``, see the
        module docstring.
    """
    if n < 1:
        raise ValueError(f"n must be >= 1; got n={n}")
    namespace: dict[str, Any] = {}
    source = _source(n, v_stick, coulomb, viscous)
    exec(compile(source, f"<rk4 moving kernel n={n}>", "exec"), namespace)  # noqa: S102
    return namespace["kernel"]
