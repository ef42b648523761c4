"""Gain design of the variable-gain regulators (SINH paper §6.1, eqs. 30–32).

This module is a public API: the stability module uses the very same functions.

Design rule (as printed)
------------------------
``k_pi(q~_i) = exp(-a_i |q~_i| + b_i)`` (30), ``b_i = log(k_pu,i)`` (31) and

    a_i = (b_i - log(tau_i^max / |f(q_di)|)) / |f(q_di)|        (32)

with ``f`` the controller's shape function (identity for PDv, ``sinh`` for SINHv).

Reading used here
-----------------
* ``tau_i^max`` in (32) is the torque the design operates at, ``fraction *
  tau_max`` with ``fraction = 0.8`` ("operate at 80% of the maximum torque");
* ``f(q_di)`` is evaluated at the **initial error** ``q~_0i = q_di - q0_i`` (the
  text's "desired position evaluated in the controller's function" is the same
  thing for the paper's start at ``q0 = 0``);
* the **denominator** of (32) is ``|q~_0i|``, not ``|f(q~_0i)|``.  Eq. (30)
  evaluates the gain at ``|q~_i|``, so only this denominator makes the design
  goal hold: ``k_pi(q~_0) = fraction * tau_max_i / |f(q~_0i)|`` exactly,
  independent of ``k_pu``, and the initial torque ``k_pi f(q~_0i)`` is exactly
  ``fraction * tau_max_i``.  For PDv (``f`` = identity) both denominators are the
  same number.  For SINHv the literal (32) with (30) as printed gives initial
  gains 37.75 / 159.03 / 17.85 N m/rad (with ``k_pu = 200, 600, 200``), i.e.
  initial torques 86.9 / 138.1 / 15.5 N m = 174 % / 92 % / 103 % of tau_max --
  the base and elbow would saturate, contradicting both the stated 80 % goal and
  the printed 17.37 / 137.18 / 13.73.  (An equivalent consistent reading is
  (30) evaluated at ``|f(q~_i)|`` with (32) literal; it has the same initial gain
  but a different gain curve.)  ``literal_denominator=True`` reproduces the
  printed formula for comparison.

Reproduction of the printed initial gains (set-point (pi/2, pi/4, pi/4) from 0,
tau_max = (50, 150, 15) N m):

=======  ======================  ======================  ====================
law      this helper             printed (§7)            deviation
=======  ======================  ======================  ====================
PDv      25.465 152.789 15.279   25.33 151.92 15.20      -0.53 -0.57 -0.52 %
SINHv    17.381 138.142 13.814   17.37 137.18 13.73      -0.07 -0.70 -0.61 %
=======  ======================  ======================  ====================

All within 1 %, all printed values *below* the design.  No ``k_pu`` can close
the gap because the initial gain does not depend on it.  The printed values
correspond to a slightly larger initial error than the nominal one: inverting
``k f(q~) = 40, 120, 12`` N m gives ``q~_0 - q_d`` = +8.4, +4.5, +4.1 mrad (PDv)
and +0.6, +4.6, +4.0 mrad (SINHv).  Joints 2 and 3 agree between the two
experiments to 0.1 mrad, so the most plausible reason is that the printed values
are the gains logged at the first sample from the robot's actual rest pose (a
few mrad away from the nominal zero, e.g. an encoder homing offset or the links
settling before the servos are enabled), not the design values; rounding of
``a_i`` in the C code is a second candidate.  The formula is not bent to hit the
printed numbers.

``k_pu`` is not printed.  The reported final PDv gains 197.6 / 592.8 / 198.1
(SINHv 196.2 / 593.7 / 198.3) are ``k_pu exp(-a |q~_f|)`` with a small residual
error, so ``k_pu = (200, 600, 200)`` N m/rad is inferred and used as default.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from vargain.errors import ParameterError
from vargain.validation import as_vector, check_range

SHAPES: tuple[str, ...] = ("pd", "sinh")

#: Defaults inferred for the SINH paper's Rotradi experiment (see module docs).
ROTRADI_SETPOINT: tuple[float, float, float] = (math.pi / 2, math.pi / 4, math.pi / 4)
ROTRADI_TAU_MAX: tuple[float, float, float] = (50.0, 150.0, 15.0)
ROTRADI_K_PU: tuple[float, float, float] = (200.0, 600.0, 200.0)


def shape_function(shape: str):
    """Return the shape function ``f`` of a variable-gain law.

    Parameters
    ----------
    shape : {"pd", "sinh"}
        ``"pd"``: identity (PDv, eq. 4); ``"sinh"``: hyperbolic sine (SINHv, eq. 7).

    Returns
    -------
    callable
        Vectorised ``f(x)``.
    """
    if shape == "pd":
        return lambda x: np.asarray(x, dtype=float) * 1.0
    if shape == "sinh":
        return np.sinh
    raise ParameterError(f"shape must be one of 'pd', 'sinh'; got shape={shape!r}")


def design_exponential_gain(
    qd: Sequence[float] | np.ndarray,
    q0: Sequence[float] | np.ndarray | float,
    tau_max: Sequence[float] | np.ndarray,
    k_pu: Sequence[float] | np.ndarray | float,
    fraction: float = 0.8,
    shape: str = "pd",
    *,
    literal_denominator: bool = False,
) -> tuple[np.ndarray, np.ndarray]:
    """Compute ``(a, b)`` of eq. (30) by eqs. (31)–(32).

    Parameters
    ----------
    qd : array_like, shape (n,)
        Desired set-point, rad.
    q0 : array_like, shape (n,), or float
        Initial position, rad (scalar broadcast).
    tau_max : array_like, shape (n,)
        Actuator limits, N m.
    k_pu : array_like, shape (n,), or float
        Upper bound of the proportional gain, N m/rad (``b = log(k_pu)``).
    fraction : float, optional
        Fraction of ``tau_max`` the initial torque is designed for (0.8, "80%").
    shape : {"pd", "sinh"}, optional
        Shape function of the regulator.
    literal_denominator : bool, optional
        If True, divide by ``|f(q~_0)|`` as printed in (32) instead of ``|q~_0|``
        (see module docs; only differs for ``shape="sinh"``).

    Returns
    -------
    a : numpy.ndarray
        Decay rates, 1/rad (``a_i >= 0``).
    b : numpy.ndarray
        ``log(k_pu)``, dimensionless.

    Raises
    ------
    ParameterError
        If a set-point equals the initial position (``f(q~_0) = 0``: eq. (32) is
        undefined), if ``k_pu`` is below the initial gain (``a_i < 0``: the gain
        would grow with the error and lose its upper bound), or for invalid
        inputs.

    Notes
    -----
    With the default reading, ``exp(-a |q~_0| + b) * |f(q~_0)| = fraction *
    tau_max`` holds exactly (up to rounding).
    """
    fn = shape_function(shape)
    qd_v = as_vector("qd", qd, int(np.size(qd)))
    n = qd_v.size
    q0_v = as_vector("q0", q0, n)
    tmax = as_vector("tau_max", tau_max, n)
    kpu = as_vector("k_pu", k_pu, n)
    fraction = check_range("fraction", fraction, 0.0, 1.0, low_inclusive=False)
    for i in range(n):
        if not tmax[i] > 0:
            raise ParameterError(f"tau_max must be > 0; got tau_max[{i + 1}]={tmax[i]:g}")
        if not kpu[i] > 0:
            raise ParameterError(f"k_pu must be > 0; got k_pu[{i + 1}]={kpu[i]:g}")
    e0 = np.abs(qd_v - q0_v)
    f0 = np.abs(fn(qd_v - q0_v))
    b = np.log(kpu)
    a = np.empty(n)
    for i in range(n):
        if not f0[i] > 0:
            raise ParameterError(
                f"qd must differ from q0 (eq. 32 divides by |f(qd - q0)|); "
                f"got qd[{i + 1}]={qd_v[i]:g}, q0[{i + 1}]={q0_v[i]:g}"
            )
        k0 = fraction * tmax[i] / f0[i]
        denom = f0[i] if literal_denominator else e0[i]
        a[i] = (b[i] - math.log(k0)) / denom
        if a[i] < 0:
            raise ParameterError(
                f"k_pu must be >= the initial gain fraction*tau_max/|f(qd-q0)| "
                f"(else a < 0 and the gain is unbounded); got k_pu[{i + 1}]={kpu[i]:g}, "
                f"initial gain={k0:g}"
            )
    return a, b


def exponential_gain(
    a: Sequence[float] | np.ndarray, b: Sequence[float] | np.ndarray, e: np.ndarray
) -> np.ndarray:
    """Evaluate eq. (30), ``exp(-a|e| + b)``, elementwise."""
    return np.exp(-np.asarray(a, dtype=float) * np.abs(e) + np.asarray(b, dtype=float))


def initial_gain(
    qd: Sequence[float] | np.ndarray,
    q0: Sequence[float] | np.ndarray | float,
    a: Sequence[float] | np.ndarray,
    b: Sequence[float] | np.ndarray,
) -> np.ndarray:
    """Gain of eq. (30) at the initial error ``qd - q0``, N m/rad."""
    e0 = np.asarray(qd, dtype=float) - np.asarray(q0, dtype=float)
    return exponential_gain(a, b, e0)


# ------------------------------------------------ sampled-data stability limit
def sampled_pd_matrix(inertia: float, kp: float, kv: float, T: float = 0.0025) -> np.ndarray:
    """Closed-loop transition matrix of one joint under a sampled PD.

    Model: a rigid joint ``J q'' = tau`` (gravity, friction and coupling
    neglected: the worst case for stability), ``tau`` held over each sample
    period (zero-order hold, as the co-simulation master does), the PD of the
    controller FMUs ``tau_k = -kp q_k - kv v_k`` with the backward-difference
    velocity ``v_k = (q_k - q_{k-1}) / T`` (``velocity_source`` default).
    State ``x_k = (q_k, dq_k, q_{k-1})``; the loop is asymptotically stable
    iff every eigenvalue of the returned matrix lies inside the unit circle.
    """
    J = check_range("inertia", inertia, 0.0, math.inf, low_inclusive=False)
    if not (T > 0 and kp >= 0 and kv >= 0):
        raise ParameterError(f"need T > 0, kp >= 0, kv >= 0; got T={T}, kp={kp}, kv={kv}")
    # tau_k = g . x_k
    g = np.array([-kp - kv / T, 0.0, kv / T])
    A = np.array([[1.0, T, 0.0], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0]])
    B = np.array([T * T / (2 * J), T / J, 0.0])
    return A + np.outer(B, g)


def sampled_pd_stable(inertia: float, kp: float, kv: float, T: float = 0.0025) -> bool:
    """True iff the sampled PD loop of :func:`sampled_pd_matrix` is stable."""
    return bool(np.max(np.abs(np.linalg.eigvals(sampled_pd_matrix(inertia, kp, kv, T)))) < 1.0)


def max_stable_kp(inertia: float, kv: float, T: float = 0.0025, kp_hi: float = 1e7) -> float:
    """Largest ``kp`` (N m/rad) for which the sampled PD loop is stable, by bisection.

    Returns 0.0 if the loop is unstable already at ``kp -> 0`` (``kv`` too large
    for the inertia: the backward-difference damping alone destabilises it,
    roughly ``kv T / J > 2``).  Use it to choose ``k_pu`` (and ``k_vu``) when
    reusing a controller FMU on another arm: ``k_pu`` must stay below
    ``max_stable_kp(lambda_min(M), k_vu)`` with margin.
    """
    lo = 1e-9
    if not sampled_pd_stable(inertia, lo, kv, T):
        return 0.0
    hi = kp_hi
    if sampled_pd_stable(inertia, hi, kv, T):
        return math.inf
    for _ in range(200):
        mid = math.sqrt(lo * hi)
        if sampled_pd_stable(inertia, mid, kv, T):
            lo = mid
        else:
            hi = mid
        if hi / lo < 1 + 1e-9:
            break
    return lo
