"""Stability conditions of the SINH / PDv controller.

SINH / PDv (Limon-Diaz, Reyes-Cortes, Gonzalez-Galvan 2016, sections 4-5)
=========================================================================
:func:`sinh_certificate` evaluates, as printed::

    (11)  k_pl lmin / lmax^2 > eps^2 > 0,   eps = eps0 / (1 + ||q~||)   (10)
    (23)  4 k_pl (k_vl + b_l) / (D1 + D2) > eps0 >= eps
    (24)  D1 = (1 + ||q~||) (k_vu + b_u)^2,   D2 = 4 k_pl (k_c1 + 2 lmax)
    (29)  ||q~(t)|| <= sqrt(k_pu ||q~(0)||^2 / k_pl)

with ``b_l, b_u = lambda_min{B}, lambda_max{B}``, ``k_vl, k_vu`` the bounds of
``K_v``.  Since ``eps <= eps0``, (11) holds for every error when
``eps0 < sqrt(k_pl lmin)/lmax``.  (23) shrinks as ``||q~||`` grows, so for an
unbounded regulator with ``k_p -> 0`` it can only be certified over a bounded
error range; the check uses the largest error of the design.  The printed
``Q(1,2) = -(eps0/2) lambda_max{K_v} + lambda_max{B}`` (22) is inconsistent with
(20) and with (23); (23) follows from ``-(eps0/2)(lambda_max{K_v} +
lambda_max{B})``, which :func:`sinh_certificate` reports as ``Q_from_20``.

:func:`sinh_designed_gains_check` takes the SINH paper's section 6 design
(``controller_fmu.gain_design.design_exponential_gain``) for rotradi3 and
reports whether the resulting gain bounds satisfy (11) and (23).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np

from orchestrator.analysis._json import jsonable as _json
from vargain.errors import ParameterError
from vargain.validation import as_vector, check_less, check_positive

# ===========================================================================
# SINH / PDv
# ===========================================================================


@dataclass(frozen=True)
class SinhBoundInputs:
    """Inputs of the SINH/PDv stability conditions (11), (23)-(24) and bound (29).

    Parameters
    ----------
    k_pl, k_pu : float
        Bounds of ``lambda{K_p}`` over the error range, N m/rad, ``0 < k_pl < k_pu``.
    k_vl, k_vu : float
        Bounds of ``lambda{K_v}`` over the velocity range, N m s/rad, ``0 < k_vl <= k_vu``.
    k_c1 : float
        Coriolis constant of Property 2, kg m^2.
    lambda_min_M, lambda_max_M : float
        Eigenvalue bounds of ``M(q)``, kg m^2.
    b_min, b_max : float
        ``lambda_min{B}``, ``lambda_max{B}`` of the viscous friction, N m s/rad (>= 0).
    error_norm : float
        Largest ``||q~||`` the certificate must cover (enters D1 of (24)), rad.
    error0_norm : float
        ``||q~(0)||`` for the bound (29), rad.
    eps0 : float, optional
        A candidate ``eps0`` to check; None checks existence only.
    """

    k_pl: float
    k_pu: float
    k_vl: float
    k_vu: float
    k_c1: float
    lambda_min_M: float  # noqa: N815
    lambda_max_M: float  # noqa: N815
    b_min: float
    b_max: float
    error_norm: float
    error0_norm: float
    eps0: float | None = None

    def __post_init__(self) -> None:
        for name in ("k_pl", "k_pu", "k_vl", "k_vu", "k_c1", "lambda_min_M", "lambda_max_M"):
            object.__setattr__(self, name, check_positive(name, getattr(self, name)))
        for name in ("b_min", "b_max", "error_norm", "error0_norm"):
            object.__setattr__(self, name, check_positive(name, getattr(self, name), strict=False))
        if self.eps0 is not None:
            object.__setattr__(self, "eps0", check_positive("eps0", self.eps0))
        check_less("k_pl", self.k_pl, "k_pu", self.k_pu)
        if self.k_vu < self.k_vl:
            raise ParameterError(
                f"k_vl must be <= k_vu; got k_vl={self.k_vl:g}, k_vu={self.k_vu:g}"
            )
        if self.b_max < self.b_min:
            raise ParameterError(
                f"b_min must be <= b_max; got b_min={self.b_min:g}, b_max={self.b_max:g}"
            )
        check_less(
            "lambda_min_M", self.lambda_min_M, "lambda_max_M", self.lambda_max_M * (1 + 1e-15)
        )

    def to_dict(self) -> dict[str, Any]:
        """Return a JSON-ready dictionary."""
        return {f.name: _json(getattr(self, f.name)) for f in fields(self)}


@dataclass(frozen=True)
class SinhCertificate:
    """Conditions (11), (23)-(24) and bound (29) of the SINH paper, by paper symbol.

    Attributes
    ----------
    inputs : SinhBoundInputs
    eps_max_11 : float
        ``sqrt(k_pl lmin)/lmax``: (11) holds for every error iff ``eps0`` is below it.
    D1, D2 : float
        Eq. (24) at ``||q~|| = error_norm``.
    eps0_max_23 : float
        Left side of (23) at ``||q~|| = error_norm``.
    eps0_max : float
        ``min(eps_max_11, eps0_max_23)``: admissible ``eps0`` are ``(0, eps0_max)``.
    eps0 : float
        Checked ``eps0`` (the given one, or ``eps0_max / 2``).
    cond_11, cond_23 : bool
        Whether (11) and (23) hold at ``eps0``.
    satisfied : bool
        Both hold.
    error_bound_29 : float
        ``sqrt(k_pu ||q~(0)||^2 / k_pl)``, rad.
    Q : numpy.ndarray
        Eq. (22) as printed at ``eps0`` and ``||q~|| = error_norm``.
    Q_from_20 : numpy.ndarray
        Eq. (22) with ``Q(1,2) = -(eps0/2)(lambda_max{K_v} + lambda_max{B})``, the
        matrix of (20) from which (23) follows.
    lambda_min_Q, lambda_min_Q_from_20 : float
        Smallest eigenvalues of the two.
    """

    inputs: SinhBoundInputs
    eps_max_11: float
    D1: float  # noqa: N815
    D2: float  # noqa: N815
    eps0_max_23: float
    eps0_max: float
    eps0: float
    cond_11: bool
    cond_23: bool
    satisfied: bool
    error_bound_29: float
    Q: np.ndarray = field(repr=False)
    Q_from_20: np.ndarray = field(repr=False)  # noqa: N815
    lambda_min_Q: float  # noqa: N815
    lambda_min_Q_from_20: float  # noqa: N815

    def to_dict(self) -> dict[str, Any]:
        """Return a JSON-ready dictionary."""
        return {f.name: _json(getattr(self, f.name)) for f in fields(self)}


def sinh_certificate(inp: SinhBoundInputs) -> SinhCertificate:
    """Evaluate the SINH/PDv conditions (11), (23)-(24) and the bound (29).

    Parameters
    ----------
    inp : SinhBoundInputs

    Returns
    -------
    SinhCertificate
    """
    lmin, lmax = inp.lambda_min_M, inp.lambda_max_M
    e = inp.error_norm
    eps_max_11 = math.sqrt(inp.k_pl * lmin / lmax**2)  # (11) with eps <= eps0
    D1 = (1.0 + e) * (inp.k_vu + inp.b_max) ** 2  # (24)
    D2 = 4.0 * inp.k_pl * (inp.k_c1 + 2.0 * lmax)  # (24)
    eps0_max_23 = 4.0 * inp.k_pl * (inp.k_vl + inp.b_min) / (D1 + D2)  # (23)
    eps0_max = min(eps_max_11, eps0_max_23)
    eps0 = inp.eps0 if inp.eps0 is not None else 0.5 * eps0_max
    # (10): eps = eps0/(1+||q~||) is largest at q~ = 0, so (11) must hold with eps = eps0
    cond_11 = bool(inp.k_pl * lmin / lmax**2 > eps0**2 > 0)
    cond_23 = bool(eps0_max_23 > eps0)
    q11 = eps0 / (1.0 + e) * inp.k_pl  # (22)
    q22 = inp.k_vl + inp.b_min - eps0 * inp.k_c1 - 2.0 * eps0 * lmax  # (22)
    q12_printed = -eps0 / 2.0 * inp.k_vu + inp.b_max  # (22) as printed
    q12_20 = -eps0 / 2.0 * (inp.k_vu + inp.b_max)  # from (20)
    Q = np.array([[q11, q12_printed], [q12_printed, q22]])
    Q20 = np.array([[q11, q12_20], [q12_20, q22]])
    return SinhCertificate(
        inputs=inp,
        eps_max_11=eps_max_11,
        D1=D1,
        D2=D2,
        eps0_max_23=eps0_max_23,
        eps0_max=eps0_max,
        eps0=eps0,
        cond_11=cond_11,
        cond_23=cond_23,
        satisfied=cond_11 and cond_23,
        error_bound_29=math.sqrt(inp.k_pu * inp.error0_norm**2 / inp.k_pl),  # (29)
        Q=Q,
        Q_from_20=Q20,
        lambda_min_Q=float(np.linalg.eigvalsh(Q)[0]),
        lambda_min_Q_from_20=float(np.linalg.eigvalsh(Q20)[0]),
    )


#: Maximum derivative gains reported in SINH paper section 7 (PDv; SINHv: 23.5, 70.6, 3.9).
PAPER_ROTRADI_KV_MAX: dict[str, tuple[float, float, float]] = {
    "pd": (24.0, 70.8, 3.9),
    "sinh": (23.5, 70.6, 3.9),
}
#: Eq. (33) constants of section 6.2 (base, shoulder, elbow).
PAPER_ROTRADI_KV_C: tuple[float, float, float] = (0.1, 0.1, 0.01)
PAPER_ROTRADI_KV_D: tuple[float, float, float] = (15.0, 60.0, 1.25)


@dataclass(frozen=True)
class SinhDesignReport:
    """Section 6 gain design of rotradi3 checked against (11), (23).

    Attributes
    ----------
    shape : str
        ``"pd"`` (PDv) or ``"sinh"`` (SINHv).
    a, b : list of float
        Eq. (30) constants from ``design_exponential_gain``.
    kp_at_initial_error : list of float
        ``k_pi(q~_0i)`` per joint, N m/rad.
    kv_max : list of float
        ``c_i dq_max_i + d_i`` per joint, N m s/rad.
    certificate : SinhCertificate
        With ``k_pl = min_i k_pi(q~_0i)``, ``k_pu = max_i k_pu_i``, ``k_vl = min_i d_i``,
        ``k_vu = max_i kv_max_i``, ``||q~|| = ||q~_0||``.
    range_consistent : bool
        Whether the bound (29) stays inside the error range on which ``k_pl`` was
        taken (it cannot when ``k_pu > k_pl``: see ``docs/stability.md``).
    constants : dict
        Robot constants used (``k_c1``, ``lambda_min_M``, ``lambda_max_M``, ``B``).
    """

    shape: str
    a: list[float]
    b: list[float]
    kp_at_initial_error: list[float]
    kv_max: list[float]
    certificate: SinhCertificate
    range_consistent: bool
    constants: dict[str, Any]

    def to_dict(self) -> dict[str, Any]:
        """Return a JSON-ready dictionary."""
        return {f.name: _json(getattr(self, f.name)) for f in fields(self)}


def sinh_designed_gains_check(
    shape: str = "sinh",
    *,
    robot: str = "rotradi3",
    qd: Sequence[float] | None = None,
    q0: Sequence[float] | float = 0.0,
    k_pu: Sequence[float] | None = None,
    fraction: float = 0.8,
    tau_max: Sequence[float] | None = None,
    kv_c: Sequence[float] = PAPER_ROTRADI_KV_C,
    kv_d: Sequence[float] = PAPER_ROTRADI_KV_D,
    dq_max: Sequence[float] | None = None,
    eps0: float | None = None,
) -> SinhDesignReport:
    """Check the SINH paper's section 6 designed gains against (11) and (23).

    The proportional gains come from
    :func:`controller_fmu.gain_design.design_exponential_gain` (not copied
    here).  ``k_pl`` is the smallest gain over the error range, i.e. eq. (30)
    at the initial error of each joint; ``k_pu`` the largest ``k_pu,i``.
    ``K_v`` is eq. (33): ``k_vl = min_i d_i`` (zero velocity) and
    ``k_vu = max_i (c_i dq_max_i + d_i)``.

    Parameters
    ----------
    shape : {"pd", "sinh"}
        PDv or SINHv design.
    robot : str
        Robot whose constants are used (computed from its URDF).
    qd, q0 : array_like
        Set-point and start (defaults: ``gain_design.ROTRADI_SETPOINT``, 0).
    k_pu : array_like, optional
        Upper gain bounds (default ``gain_design.ROTRADI_K_PU``).
    fraction : float
        Fraction of ``tau_max`` of the design (0.8).
    tau_max : array_like, optional
        Actuator limits (default: the robot model's).
    kv_c, kv_d : array_like
        Eq. (33) constants (defaults: the paper's).
    dq_max : array_like, optional
        Velocity range per joint in the unit ``kv_c`` multiplies.  Default: the
        range implied by the maximum derivative gains the paper reports
        (``PAPER_ROTRADI_KV_MAX``), i.e. ``k_vu`` = the reported maximum.
    eps0 : float, optional
        A candidate ``eps0`` to check.

    Returns
    -------
    SinhDesignReport
    """
    from controller_fmu import gain_design
    from orchestrator.analysis.robot_constants import robot_constants
    from robot_models.model import load_robot

    if shape not in ("pd", "sinh"):
        raise ParameterError(f"shape must be one of 'pd', 'sinh'; got shape={shape!r}")
    model = load_robot(robot)
    n = model.n
    qd_v = as_vector("qd", gain_design.ROTRADI_SETPOINT if qd is None else qd, n)
    q0_v = as_vector("q0", q0, n)
    kpu_v = as_vector("k_pu", gain_design.ROTRADI_K_PU if k_pu is None else k_pu, n)
    tmax = as_vector("tau_max", model.tau_max if tau_max is None else tau_max, n)
    c_v = as_vector("kv_c", kv_c, n)
    d_v = as_vector("kv_d", kv_d, n)
    if dq_max is None:
        dq_v = (np.asarray(PAPER_ROTRADI_KV_MAX[shape]) - d_v) / c_v
    else:
        dq_v = as_vector("dq_max", dq_max, n)
    a, b = gain_design.design_exponential_gain(qd_v, q0_v, tmax, kpu_v, fraction, shape)
    e0 = qd_v - q0_v
    kp0 = gain_design.exponential_gain(a, b, e0)
    kv_max = c_v * np.abs(dq_v) + d_v
    const = robot_constants(robot)
    visc = np.asarray(const.viscous if const.viscous else model.viscous, dtype=float)
    inp = SinhBoundInputs(
        k_pl=float(np.min(kp0)),
        k_pu=float(np.max(kpu_v)),
        k_vl=float(np.min(d_v)),
        k_vu=float(np.max(kv_max)),
        k_c1=const.k_c,
        lambda_min_M=const.lambda_min_M,
        lambda_max_M=const.lambda_max_M,
        b_min=float(np.min(visc)),
        b_max=float(np.max(visc)),
        error_norm=float(np.linalg.norm(e0)),
        error0_norm=float(np.linalg.norm(e0)),
        eps0=eps0,
    )
    cert = sinh_certificate(inp)
    return SinhDesignReport(
        shape=shape,
        a=[float(x) for x in a],
        b=[float(x) for x in b],
        kp_at_initial_error=[float(x) for x in kp0],
        kv_max=[float(x) for x in kv_max],
        certificate=cert,
        range_consistent=bool(cert.error_bound_29 <= inp.error_norm),
        constants={
            "k_c1": const.k_c,
            "lambda_min_M": const.lambda_min_M,
            "lambda_max_M": const.lambda_max_M,
            "B": [float(x) for x in visc],
        },
    )
