"""The robot models both papers use, from URDF files, with pinocchio.

:mod:`robot_models.model` loads ``robots/<name>.urdf`` (the 2-DOF CICESE arm
``cicese2`` and the 3-DOF ``rotradi3``) into :class:`~robot_models.model.RobotModel`
records (mass matrix, Coriolis, gravity, friction and torque limits).  Shared by
the plant FMUs (dynamics), the controller FMUs (gravity compensation g(q)) and
the host-side analysis; shipped inside the FMUs that import it.
"""
