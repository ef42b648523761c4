"""The robot facts a study needs, read from the robot models (one source).

Robot names, joint counts, torque limits and link lengths come from ``robot_models.model`` (the
URDF files the plant FMUs ship), never from a table kept here.  The robot
module (which imports pinocchio) is loaded on first use, so loading an
experiment list stays cheap.
"""

from __future__ import annotations

import functools


def robot_names() -> tuple[str, ...]:
    """The robots an experiment may name (``robot_models.model.ROBOTS``)."""
    from robot_models.model import ROBOTS

    return ROBOTS


@functools.cache
def joint_count(robot: str) -> int:
    """Number of actuated joints of ``robot``, from its URDF."""
    from robot_models.model import robot_dof

    return robot_dof(robot)


@functools.cache
def torque_limits(robot: str) -> tuple[float, ...]:
    """Actuator torque limits ``tau_max`` of ``robot`` (N m), from its URDF."""
    from robot_models.model import load_robot

    return tuple(float(x) for x in load_robot(robot).tau_max)


@functools.cache
def link_lengths(robot: str) -> tuple[float, float]:
    """Lengths (m) of the shoulder and elbow links of ``robot``'s vertical plane, from its URDF."""
    from robot_models.model import load_robot

    l1, l2 = load_robot(robot).link_lengths
    return float(l1), float(l2)
