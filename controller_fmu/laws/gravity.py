"""Gravity-compensation term ``g(q)`` for the laws that use it.

PDv (eq. 4), SINHv (eq. 7), PID (eq. 34) and Tanh (eq. 35) of the SINH paper add
``g(q)``; the classic PD adds it only with ``gravity_compensation=True``.  The
term is built from the project's plant model so that a study of imperfect
compensation only needs to change the parameter record:

* ``robot`` selects the model (``"cicese2"`` or ``"rotradi3"``);
* ``gravity_payload`` (kg) is the payload the *controller* believes is carried;
* ``gravity_scale`` multiplies the whole vector (1.0 = the model's own gravity).

The plant model is imported lazily so that the law cores (and their unit tests)
do not depend on it.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from vargain.errors import ParameterError

GravityFn = Callable[[np.ndarray], np.ndarray]


def make_gravity(params: Any) -> GravityFn:
    """Build ``g(q) = gravity_scale * model.gravity(q)`` for ``params.robot``.

    Parameters
    ----------
    params : parameter record
        Must carry ``n``, ``robot``, ``gravity_payload`` and ``gravity_scale``.

    Returns
    -------
    callable
        ``g(q) -> ndarray`` of shape ``(n,)``, in N m.

    Raises
    ------
    ParameterError
        If the robot model cannot be loaded or its joint count differs from
        ``params.n``.
    """
    from robot_models.model import load_robot  # lazy: written by the plant engineer

    try:
        model = load_robot(params.robot, payload=float(params.gravity_payload))
    except ParameterError:
        raise
    except (KeyError, ValueError) as exc:
        raise ParameterError(f"robot {params.robot!r} cannot be loaded: {exc}") from exc
    if int(model.n) != int(params.n):
        raise ParameterError(
            f"robot {params.robot!r} has {model.n} joints but the law has n={params.n}"
        )
    scale = float(params.gravity_scale)

    def gravity(q: np.ndarray) -> np.ndarray:
        return scale * np.asarray(model.gravity(np.asarray(q, dtype=float)), dtype=float)

    return gravity


def evaluate_gravity(gravity: GravityFn, q: np.ndarray, n: int) -> np.ndarray:
    """Call ``gravity(q)`` and check that it returns ``n`` finite numbers."""
    g = np.asarray(gravity(q.copy()), dtype=float).reshape(-1)
    if g.shape != (n,):
        raise ParameterError(f"gravity(q) must return {n} values; got {g.size}")
    if not np.all(np.isfinite(g)):
        raise ParameterError(f"gravity(q) must be finite; got g={g.tolist()} at q={q.tolist()}")
    return g


def gravity_numbers(robot: str) -> dict[str, Any]:
    """The numbers of g(q) of ``robot`` from its URDF, through pinocchio's model.

    What the compiled g(q) of ``native/laws_core.c`` evaluates (its
    ``vg_gravity_model``): per joint, the parent (0-based, -1 for the base),
    the placement rotation (row-major) and translation in the parent's frame,
    the unit axis, the body mass and mass times centre of mass; the tip
    frame's joint and position (where ``gravity_payload`` sits); the gravity
    vector.  The pythonfmu laws pass them at context creation
    (:mod:`controller_fmu.laws.laws_native`), the standalone build writes them
    into ``vg_robots.h``.

    Raises
    ------
    ParameterError
        The robot cannot be loaded, or has a joint that is not revolute about
        x, y, z or an unaligned axis.
    """
    from robot_models.model import _TIP_FRAME, load_robot

    try:
        m = load_robot(robot).pin_model
    except ParameterError:
        raise
    except (KeyError, ValueError) as exc:
        raise ParameterError(f"robot {robot!r} cannot be loaded: {exc}") from exc
    joints = []
    for i in range(1, m.njoints):
        short = m.joints[i].shortname()
        if short in ("JointModelRX", "JointModelRY", "JointModelRZ"):
            axis = [1.0 if short.endswith(a) else 0.0 for a in "XYZ"]
        elif short == "JointModelRevoluteUnaligned":
            axis = [float(a) for a in m.joints[i].extract().axis]
        else:
            raise ParameterError(
                f"robot {robot!r}: joint type {short} is not supported by the compiled g(q) "
                "(revolute joints only)"
            )
        place, inertia = m.jointPlacements[i], m.inertias[i]
        joints.append(
            {
                "parent": int(m.parents[i]) - 1,
                "rot": [float(v) for v in place.rotation.reshape(-1)],
                "pos": [float(v) for v in place.translation],
                "axis": axis,
                "mass": float(inertia.mass),
                "mc": [float(v) for v in inertia.mass * inertia.lever],
            }
        )
    frame = m.frames[m.getFrameId(_TIP_FRAME)]
    return {
        "joints": joints,
        "tip_joint": int(frame.parentJoint) - 1,
        "tip": [float(v) for v in frame.placement.translation],
        "gravity": [float(v) for v in m.gravity.linear],
    }
