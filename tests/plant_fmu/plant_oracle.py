"""Independent closed-form oracle of the cicese2 arm, typed from robots.md.

Nothing here imports plant_fmu: the tests compare the package against these formulas.
"""

from __future__ import annotations

import numpy as np

# robots.md, table "cicese2"
L1 = 0.45
L2 = 0.45
LC1 = 0.091
LC2 = 0.048
M1 = 23.902
M2 = 3.880
I1 = 1.266
I2 = 0.093
G = 9.81
FV = np.array([2.288, 0.175])
FC = np.array([7.17, 1.734])
TAU_MAX = np.array([150.0, 15.0])

# robots.md, "rotradi3" (assumed base values)
BASE_HEIGHT = 0.30
BASE_INERTIA = 0.30
FV3 = np.array([1.0, 2.288, 0.175])
FC3 = np.array([2.0, 7.17, 1.734])
TAU_MAX3 = np.array([50.0, 150.0, 15.0])


def mass_matrix(q: np.ndarray) -> np.ndarray:
    """M(q) of robots.md."""
    c2 = np.cos(q[1])
    m11 = M1 * LC1**2 + M2 * (L1**2 + LC2**2 + 2 * L1 * LC2 * c2) + I1 + I2
    m12 = M2 * (LC2**2 + L1 * LC2 * c2) + I2
    m22 = M2 * LC2**2 + I2
    return np.array([[m11, m12], [m12, m22]])


def mass_matrix_dot(q: np.ndarray, dq: np.ndarray) -> np.ndarray:
    """dM/dt, differentiated by hand from M(q)."""
    s = -M2 * L1 * LC2 * np.sin(q[1]) * dq[1]
    return np.array([[2 * s, s], [s, 0.0]])


def coriolis(q: np.ndarray, dq: np.ndarray) -> np.ndarray:
    """C(q, dq) of robots.md (Christoffel form)."""
    k = M2 * L1 * LC2 * np.sin(q[1])
    return k * np.array([[-dq[1], -(dq[0] + dq[1])], [dq[0], 0.0]])


def gravity(q: np.ndarray, payload: float = 0.0) -> np.ndarray:
    """g(q) of robots.md plus a point payload at the tip (lever l1 sin q1 + l2 sin(q1+q2))."""
    s1, s12 = np.sin(q[0]), np.sin(q[0] + q[1])
    g1 = (M1 * LC1 + M2 * L1) * G * s1 + M2 * LC2 * G * s12
    g2 = M2 * LC2 * G * s12
    g1 += payload * G * (L1 * s1 + L2 * s12)
    g2 += payload * G * L2 * s12
    return np.array([g1, g2])


def potential(q: np.ndarray) -> float:
    """U(q) with zero at the shoulder-axis height (its gradient is gravity(q))."""
    return float(-(M1 * LC1 + M2 * L1) * G * np.cos(q[0]) - M2 * LC2 * G * np.cos(q[0] + q[1]))


def tip(q: np.ndarray) -> np.ndarray:
    """Forward kinematics of robots.md: (x, vertical)."""
    return np.array(
        [
            L1 * np.sin(q[0]) + L2 * np.sin(q[0] + q[1]),
            -L1 * np.cos(q[0]) - L2 * np.cos(q[0] + q[1]),
        ]
    )


def forward_dynamics(q: np.ndarray, dq: np.ndarray, tau: np.ndarray) -> np.ndarray:
    """q'' = M^-1 (tau - C dq - g), no friction."""
    return np.linalg.solve(mass_matrix(q), tau - coriolis(q, dq) @ dq - gravity(q))
