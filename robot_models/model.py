"""Rigid-body models of the two robots, built with pinocchio from their URDF files.

The robots and every number used here are specified in
``/work/shared/reference/robots.md``; the physical parameters live in ONE file per
robot, ``robot_models/robots/<name>.urdf``:

* link masses, centres of mass and inertias are read by pinocchio;
* joint friction (``<dynamics damping="fv" friction="fc">``) and actuator limits
  (``<limit effort="tau_max">``) are read here with :mod:`xml.etree.ElementTree`.

Replacing the assumed Rotradi parameters is therefore a change to
``rotradi3.urdf`` only.

The manipulator model is the standard one (SINH paper eq. (1), SOF-PD paper §3.1)::

    M(q) q'' + C(q, q') q' + g(q) + f(q') = tau,      f(q') = Fv q' + Fc sign(q')

This module provides ``M``, ``C`` (Christoffel form, so that ``M' - 2C`` is
skew-symmetric, SINH paper Property 1), ``g`` and the friction-free forward
dynamics; the friction model and the integrator are in :mod:`plant_fmu.plant`.

Inertia assumptions (also stated in the URDF comments): robots.md publishes only
each link's central moment about the axis normal to the plane of motion.  Every arm
link's central inertia is taken isotropic (``ixx = iyy = izz = I``, no products of
inertia).  This does not affect ``cicese2`` (planar motion) but does set the arm's
contribution to the ``rotradi3`` base inertia about the vertical axis.  The rotradi3
base column has 0.30 kg m² about z (robots.md); its mass (nominal 10 kg, on the
axis) and its other moments have no effect on the dynamics.

No FMI code lives here.
"""

from __future__ import annotations

import functools
import xml.etree.ElementTree as ET
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pinocchio as pin

from vargain.errors import ParameterError
from vargain.validation import check_positive

__all__ = ["ROBOTS", "RobotModel", "joint_parameters", "load_robot", "robot_dof", "urdf_path"]

#: Names of the robots that :func:`load_robot` knows.
ROBOTS: tuple[str, ...] = ("cicese2", "rotradi3")

_ROBOT_DIR = Path(__file__).resolve().parent / "robots"
_TIP_FRAME = "tip"


def urdf_path(name: str) -> Path:
    """Return the path of the URDF file of robot ``name``.

    Parameters
    ----------
    name : str
        One of :data:`ROBOTS`.

    Returns
    -------
    pathlib.Path
        ``robot_models/robots/<name>.urdf``.

    Raises
    ------
    ParameterError
        If ``name`` is not one of :data:`ROBOTS`.
    """
    if name not in ROBOTS:
        allowed = ", ".join(repr(r) for r in ROBOTS)
        raise ParameterError(f"robot must be one of {allowed}; got robot={name!r}")
    return _ROBOT_DIR / f"{name}.urdf"


def robot_dof(name: str) -> int:
    """Number of actuated (non-fixed) joints of robot ``name``, read from its URDF.

    Cheap (no pinocchio model is built); used to validate parameter records.

    Parameters
    ----------
    name : str
        One of :data:`ROBOTS`.

    Returns
    -------
    int

    Raises
    ------
    ParameterError
        If ``name`` is not one of :data:`ROBOTS`.
    """
    return _actuated_joint_count(urdf_path(name))


@functools.cache
def _actuated_joint_count(path: Path) -> int:
    # One int per URDF file and process (module copy): a plant's fmi2Reset and every
    # PlantParams check read it, 5 parses (0.8 ms) per reset otherwise.
    root = ET.parse(path).getroot()
    return sum(1 for j in root.iter("joint") if j.get("type") != "fixed")


def joint_parameters(
    name: str, *, friction_scale: float = 1.0
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Actuator limits and friction of robot ``name``, without building its model.

    The same arrays as :attr:`RobotModel.tau_max`, :attr:`RobotModel.viscous` and
    :attr:`RobotModel.coulomb` of ``load_robot(name, friction_scale=...)``.

    Parameters
    ----------
    name : str
        One of :data:`ROBOTS`.
    friction_scale : float, optional
        Factor (>= 0) applied to the viscous and Coulomb coefficients.

    Returns
    -------
    tau_max, viscous, coulomb : numpy.ndarray
        N m, N m s/rad, N m per joint, in pinocchio's joint order (new arrays).

    Raises
    ------
    ParameterError
        Unknown robot, negative or non-finite ``friction_scale``.
    """
    path = urdf_path(name)
    friction_scale = check_positive("friction_scale", friction_scale, strict=False)
    tau_max, fv, fc = _read_joint_parameters(path, _joint_names(path))
    return tau_max.copy(), fv * friction_scale, fc * friction_scale


@functools.cache
def _joint_names(path: Path) -> tuple[str, ...]:
    # the actuated joints in pinocchio's order (a few names per URDF file and process)
    return tuple(pin.buildModelFromUrdf(str(path)).names[1:])


@functools.cache
def _read_joint_parameters(
    path: Path, joint_names: tuple[str, ...]
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Read ``tau_max``, ``fv`` and ``fc`` of the named joints from a URDF file.

    Parameters
    ----------
    path : pathlib.Path
        URDF file.
    joint_names : tuple of str
        Actuated joints, in pinocchio's joint order.

    Returns
    -------
    tau_max, fv, fc : numpy.ndarray
        ``<limit effort>``, ``<dynamics damping>`` and ``<dynamics friction>`` of each
        joint.  A missing ``<dynamics>`` element or attribute means zero friction (the
        URDF default); a missing ``<limit effort>`` is an error.  Read once per
        file and process (a plant's fmi2Reset needs them): read-only arrays.
    """
    root = ET.parse(path).getroot()
    joints = {j.get("name"): j for j in root.iter("joint")}
    n = len(joint_names)
    tau_max, fv, fc = np.zeros(n), np.zeros(n), np.zeros(n)
    for i, jname in enumerate(joint_names):
        elem = joints.get(jname)
        limit = None if elem is None else elem.find("limit")
        if limit is None or limit.get("effort") is None:
            raise ParameterError(
                f"joint {jname!r} in {path.name} must have <limit effort=...>; got none"
            )
        tau_max[i] = check_positive(f"{jname} effort limit", float(limit.get("effort")))
        dyn = elem.find("dynamics")
        if dyn is not None:
            fv[i] = check_positive(f"{jname} damping", float(dyn.get("damping", 0.0)), strict=False)
            fc[i] = check_positive(
                f"{jname} friction", float(dyn.get("friction", 0.0)), strict=False
            )
    for arr in (tau_max, fv, fc):
        arr.setflags(write=False)
    return tau_max, fv, fc


class RobotModel:
    """Rigid-body dynamics of one robot (pinocchio), plus its friction and limits.

    Create instances with :func:`load_robot`.  The hot-path methods
    (:meth:`mass_matrix`, :meth:`nonlinear_effects`, :meth:`forward_dynamics`, ...)
    reuse one pinocchio ``Data`` and do not validate their arguments: pass float
    arrays of length :attr:`n` (pinocchio raises ``ValueError`` on a wrong size).
    Every method returns a new array.

    Parameters
    ----------
    name : str
        Robot name, one of :data:`ROBOTS`.
    model : pinocchio.Model
        Kinematic/dynamic model (payload already added).
    tau_max, viscous, coulomb : numpy.ndarray
        Actuator limits [N m], viscous [N m s/rad] and Coulomb [N m] friction
        coefficients (already scaled).
    payload : float
        Point mass at the tip [kg].

    Attributes
    ----------
    name : str
        Robot name.
    n : int
        Number of joints (2 for cicese2, 3 for rotradi3).
    tau_max : numpy.ndarray
        Actuator limits, N m (``<limit effort>``).
    viscous : numpy.ndarray
        Viscous friction ``Fv``, N m s/rad (``<dynamics damping>`` × friction_scale).
    coulomb : numpy.ndarray
        Coulomb friction ``Fc``, N m (``<dynamics friction>`` × friction_scale).
    link_lengths : tuple of float
        ``(l1, l2)`` of the shoulder/elbow planar pair, m: elbow axis to shoulder axis,
        tip to elbow axis.
    shoulder_height : float
        Height of the shoulder axis above the world origin, m (0 for cicese2, 0.30 for
        rotradi3).
    payload : float
        Tip payload, kg.
    joint_names : tuple of str
        Names of the actuated joints in the URDF.
    pin_model : pinocchio.Model
        The underlying pinocchio model (read only, please).
    """

    def __init__(
        self,
        name: str,
        model: pin.Model,
        tau_max: np.ndarray,
        viscous: np.ndarray,
        coulomb: np.ndarray,
        payload: float,
    ) -> None:
        self.name = name
        self.pin_model = model
        self._data = model.createData()
        self.n = int(model.nv)
        self._lower = np.tril_indices(self.n, -1)
        # pinocchio's Python binding of CRBA returns the full symmetric matrix in the
        # versions we tested; check once here and mirror the upper triangle otherwise.
        q_test = np.linspace(0.3, 1.1, self.n)
        M_test = pin.crba(model, self._data, q_test)
        self._mirror = not np.array_equal(M_test, M_test.T)
        self.joint_names = tuple(model.names[1:])
        self.tau_max = np.asarray(tau_max, dtype=float).copy()
        self.viscous = np.asarray(viscous, dtype=float).copy()
        self.coulomb = np.asarray(coulomb, dtype=float).copy()
        self.payload = float(payload)
        self._tip_id = model.getFrameId(_TIP_FRAME)
        if self._tip_id >= model.nframes:
            raise ParameterError(f"robot {name!r} URDF must define a frame {_TIP_FRAME!r}")
        # Planar pair = the last two joints (shoulder, elbow).
        elbow = model.njoints - 1
        l1 = float(np.linalg.norm(model.jointPlacements[elbow].translation))
        l2 = float(np.linalg.norm(model.frames[self._tip_id].placement.translation))
        self.link_lengths: tuple[float, float] = (l1, l2)
        pin.forwardKinematics(model, self._data, pin.neutral(model))
        self.shoulder_height = float(self._data.oMi[elbow - 1].translation[2])

    def __repr__(self) -> str:
        return (
            f"RobotModel(name={self.name!r}, n={self.n}, payload={self.payload:g}, "
            f"tau_max={self.tau_max.tolist()})"
        )

    # ------------------------------------------------------------------ dynamics
    def mass_matrix(self, q: np.ndarray) -> np.ndarray:
        """Inertia matrix ``M(q)`` (symmetric positive definite), by CRBA.

        Parameters
        ----------
        q : numpy.ndarray, shape (n,)
            Joint positions, rad.

        Returns
        -------
        numpy.ndarray, shape (n, n)
        """
        M = pin.crba(self.pin_model, self._data, q)
        if self._mirror:
            # CRBA itself fills only the upper triangle: mirror it.
            M[self._lower] = M.T[self._lower]
        return M

    def coriolis_matrix(self, q: np.ndarray, dq: np.ndarray) -> np.ndarray:
        """Coriolis/centripetal matrix ``C(q, q')`` in Christoffel form.

        ``M'(q) - 2 C(q, q')`` is skew-symmetric (SINH paper Property 1).

        Parameters
        ----------
        q, dq : numpy.ndarray, shape (n,)
            Joint positions (rad) and velocities (rad/s).

        Returns
        -------
        numpy.ndarray, shape (n, n)
        """
        return np.array(pin.computeCoriolisMatrix(self.pin_model, self._data, q, dq))

    def gravity(self, q: np.ndarray) -> np.ndarray:
        """Gravity torque ``g(q) = dU/dq``, N m.

        Parameters
        ----------
        q : numpy.ndarray, shape (n,)

        Returns
        -------
        numpy.ndarray, shape (n,)
        """
        return pin.computeGeneralizedGravity(self.pin_model, self._data, q)

    def nonlinear_effects(self, q: np.ndarray, dq: np.ndarray) -> np.ndarray:
        """``h(q, q') = C(q, q') q' + g(q)``, N m (RNEA with zero acceleration).

        Parameters
        ----------
        q, dq : numpy.ndarray, shape (n,)

        Returns
        -------
        numpy.ndarray, shape (n,)
        """
        return pin.nonLinearEffects(self.pin_model, self._data, q, dq)

    def forward_dynamics(self, q: np.ndarray, dq: np.ndarray, tau: np.ndarray) -> np.ndarray:
        """Joint accelerations ``M^-1 (tau - C q' - g)`` by ABA, WITHOUT friction.

        Parameters
        ----------
        q, dq : numpy.ndarray, shape (n,)
            Joint positions and velocities.
        tau : numpy.ndarray, shape (n,)
            Net joint torque (subtract friction before calling, if any), N m.

        Returns
        -------
        numpy.ndarray, shape (n,)
            ``q''``, rad/s².
        """
        return pin.aba(self.pin_model, self._data, q, dq, tau)

    def forward_dynamics_function(
        self,
    ) -> Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray]:
        """:meth:`forward_dynamics` as ``pinocchio.aba`` bound to this model and its data.

        The same call without the Python frame of the method, for hot loops (the
        plant's RK4 calls it 16 times per 2.5 ms step).  Shares this model's
        ``pinocchio.Data``.
        """
        return functools.partial(pin.aba, self.pin_model, self._data)

    def crba_nle_functions(
        self,
    ) -> tuple[Callable[[np.ndarray], np.ndarray], Callable[[np.ndarray, np.ndarray], np.ndarray]]:
        """``pinocchio.crba`` and ``pinocchio.nonLinearEffects`` bound to this model.

        For hot loops, as :meth:`forward_dynamics_function`.  ``crba`` fills only
        the upper triangle of ``M`` (:meth:`mass_matrix` mirrors it); both share
        this model's ``pinocchio.Data`` and return views into it, so read the
        result before the next call.
        """
        return (
            functools.partial(pin.crba, self.pin_model, self._data),
            functools.partial(pin.nonLinearEffects, self.pin_model, self._data),
        )

    def inverse_dynamics(self, q: np.ndarray, dq: np.ndarray, ddq: np.ndarray) -> np.ndarray:
        """Torque ``M q'' + C q' + g`` by RNEA, without friction.

        Parameters
        ----------
        q, dq, ddq : numpy.ndarray, shape (n,)

        Returns
        -------
        numpy.ndarray, shape (n,)
        """
        return pin.rnea(self.pin_model, self._data, q, dq, ddq)

    # ------------------------------------------------------------------ energy
    def kinetic_energy(self, q: np.ndarray, dq: np.ndarray) -> float:
        """Kinetic energy ``q'^T M(q) q' / 2``, J."""
        return float(pin.computeKineticEnergy(self.pin_model, self._data, q, dq))

    def potential_energy(self, q: np.ndarray) -> float:
        """Gravitational potential energy ``U(q)``, J, zero at the world origin height."""
        return float(pin.computePotentialEnergy(self.pin_model, self._data, q))

    def total_energy(self, q: np.ndarray, dq: np.ndarray) -> float:
        """Kinetic plus potential energy, J."""
        return self.kinetic_energy(q, dq) + self.potential_energy(q)

    # ------------------------------------------------------------------ kinematics
    def tip_position(self, q: np.ndarray) -> np.ndarray:
        """Position of the ``tip`` frame.

        Parameters
        ----------
        q : numpy.ndarray, shape (n,)

        Returns
        -------
        numpy.ndarray
            cicese2: ``(x, vertical)`` in the plane of motion, measured from the shoulder
            axis, ``x = l1 sin q1 + l2 sin(q1+q2)``, ``vertical = -l1 cos q1 - l2 cos(q1+q2)``
            (robots.md).  rotradi3: ``(x, y, z)`` in the world frame (base axis = world z
            axis, shoulder axis at ``z = 0.30``).
        """
        model, data = self.pin_model, self._data
        pin.forwardKinematics(model, data, q)
        p = pin.updateFramePlacement(model, data, self._tip_id).translation
        if self.n == 2:
            return np.array([p[0], p[2]])
        return np.array(p)


def load_robot(name: str, *, payload: float = 0.0, friction_scale: float = 1.0) -> RobotModel:
    """Build the model of robot ``name`` from its URDF file.

    Parameters
    ----------
    name : str
        One of :data:`ROBOTS` (``"cicese2"``, ``"rotradi3"``).
    payload : float, optional
        Point mass at the ``tip`` frame of the last link, kg (>= 0).  It is added to
        the last link's spatial inertia (``pinocchio.Inertia`` of a point mass at the
        tip placement).
    friction_scale : float, optional
        Factor (>= 0) applied to both the viscous and Coulomb coefficients of the URDF.

    Returns
    -------
    RobotModel

    Raises
    ------
    ParameterError
        Unknown robot, negative or non-finite payload or friction_scale.

    Examples
    --------
    >>> robot = load_robot("cicese2")
    >>> robot.gravity(np.array([np.pi / 2, 0.0])).round(4)
    array([40.2928,  1.827 ])
    """
    path = urdf_path(name)
    payload = check_positive("payload", payload, strict=False)
    friction_scale = check_positive("friction_scale", friction_scale, strict=False)
    model = pin.buildModelFromUrdf(str(path))
    tip_id = model.getFrameId(_TIP_FRAME)
    if payload > 0.0:
        frame = model.frames[tip_id]
        point = pin.Inertia(payload, frame.placement.translation.copy(), np.zeros((3, 3)))
        jid = frame.parentJoint
        model.inertias[jid] = model.inertias[jid] + point
    tau_max, fv, fc = _read_joint_parameters(path, tuple(model.names[1:]))
    return RobotModel(name, model, tau_max, fv * friction_scale, fc * friction_scale, payload)
