"""Stability certificate of SOF-PD (Proposition 3.1).

Stability certificates and gain-bound tuning of the two variable-gain controllers.

SOF-PD (Salas, Llama, Santibanez 2013, section 3, Proposition 3.1)
==================================================================
:func:`sofpd_certificate` implements eqs. (7)-(29) exactly as printed::

    P1 = 1/2 [[k_pl + a k_vl, -a lmax], [-a lmax, lmin]]                         (7)
    P2 = 1/2 [[k_pu + a k_vu,  a lmax], [ a lmax, lmax]]                         (8)
    k1 = lambda_min(P1),  k2 = lambda_max(P2)                                     (9)
    alpha_1 = k_vl lmin/(2 lmax^2) + [k_vl^2 lmin^2/(4 lmax^4) + k_pl lmin/lmax^2]^(1/2)  (10)
    d1 = k_M ||q̈d||_M + k_g + k_c ||q̇d||_M^2,   d2 = k_c ||q̇d||_M              (12)
    Q  = [[a k_pl, -a d2], [-a d2, k_vl - d2 - a (lmax + k_c r)]]                 (18)
    alpha_2 = (k_vl - d2) k_pl / (d2^2 + (lmax + k_c r) k_pl)                     (19)
    k3 = lambda_min(Q)                                                            (20)
    b  = (a + 1) d1                                                               (21)
    mu = b / (k3 eps)                                                             (25)
    (27) a < min(alpha_1, alpha_2),   (28) mu < sqrt(k1/k2) r,
    ultimate bound sqrt(k2/k1) mu                                                 (29)

with ``lmin = lambda_min{M}``, ``lmax = lambda_max{M}``, ``a = alpha``.

The search over alpha (section 4.1/4.2: best alpha, feasible intervals, tuning)
is :mod:`orchestrator.analysis.sofpd_search`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np

from controller_fmu.laws.sofpd import DQD_MAX, K_PL, K_PU, K_VL, K_VU
from orchestrator.analysis._json import jsonable as _json
from vargain.validation import check_less, check_positive, check_range

# ===========================================================================
# SOF-PD
# ===========================================================================


@dataclass(frozen=True)
class SofpdBoundInputs:
    """Inputs of Proposition 3.1 (SOF-PD paper).

    Parameters
    ----------
    k_M, k_c, k_g : float
        Robot constants: ``||M(q)y|| <= k_M ||y||`` (kg m^2),
        ``||C(q,x)y|| <= k_c ||x|| ||y||`` (kg m^2), ``||g(q)|| <= k_g`` (N m).
    lambda_min_M, lambda_max_M : float
        Bounds of the eigenvalues of ``M(q)``, kg m^2.
    dqd_M, ddqd_M : float
        Trajectory maxima ``||q̇d||_M`` (rad/s) and ``||q̈d||_M`` (rad/s^2), >= 0.
    k_pl, k_pu : float
        Bounds of the proportional gains, N m/rad, ``0 < k_pl < k_pu``.
    k_vl, k_vu : float
        Bounds of the derivative gains, N m s/rad, ``0 < k_vl < k_vu``.
    r : float
        Radius of the ball ``B_r`` (> 0).
    epsilon : float
        Constant of (24), in (0, 1).
    """

    k_M: float  # noqa: N815 (paper symbol)
    k_c: float
    k_g: float
    lambda_min_M: float  # noqa: N815
    lambda_max_M: float  # noqa: N815
    dqd_M: float  # noqa: N815
    ddqd_M: float  # noqa: N815
    k_pl: float
    k_pu: float
    k_vl: float
    k_vu: float
    r: float
    epsilon: float

    def __post_init__(self) -> None:
        for name in ("k_M", "k_c", "k_g", "lambda_min_M", "lambda_max_M"):
            object.__setattr__(self, name, check_positive(name, getattr(self, name)))
        for name in ("dqd_M", "ddqd_M"):
            object.__setattr__(self, name, check_positive(name, getattr(self, name), strict=False))
        for name in ("k_pl", "k_pu", "k_vl", "k_vu", "r"):
            object.__setattr__(self, name, check_positive(name, getattr(self, name)))
        object.__setattr__(
            self,
            "epsilon",
            check_range(
                "epsilon", self.epsilon, 0.0, 1.0, low_inclusive=False, high_inclusive=False
            ),
        )
        check_less(
            "lambda_min_M", self.lambda_min_M, "lambda_max_M", self.lambda_max_M * (1 + 1e-15)
        )
        check_less("k_pl", self.k_pl, "k_pu", self.k_pu)
        check_less("k_vl", self.k_vl, "k_vu", self.k_vu)

    def to_dict(self) -> dict[str, float]:
        """Return a JSON-ready dictionary."""
        return {f.name: float(getattr(self, f.name)) for f in fields(self)}


#: Section 4.2 of the SOF-PD paper: its constants, Table 4 bounds, r and epsilon.
PAPER_SOFPD_INPUTS = SofpdBoundInputs(
    k_M=2.533,
    k_c=0.336,
    k_g=40.334,
    lambda_min_M=0.102,
    lambda_max_M=2.533,
    dqd_M=DQD_MAX,
    ddqd_M=0.6012,
    k_pl=K_PL,
    k_pu=K_PU,
    k_vl=K_VL,
    k_vu=K_VU,
    r=5e4,
    epsilon=0.9999,
)


def sofpd_inputs_from_robot(
    robot: str = "cicese2",
    *,
    k_pl: float = K_PL,
    k_pu: float = K_PU,
    k_vl: float = K_VL,
    k_vu: float = K_VU,
    r: float = 5e4,
    epsilon: float = 0.9999,
    maxima_definition: str = "sup",
    horizon: float = 30.0,
) -> SofpdBoundInputs:
    """Inputs with robot constants computed from the URDF and Table 3 maxima computed.

    Parameters
    ----------
    robot : str
        Robot name for :func:`orchestrator.analysis.robot_constants.robot_constants`.
    k_pl, k_pu, k_vl, k_vu, r, epsilon : float
        Gain bounds and analysis constants (defaults: the paper's).
    maxima_definition : {"sup", "euclidean", "signed"}
        Definition of the trajectory maxima (default: sup norm).
    horizon : float
        Horizon of the maxima, s.

    Returns
    -------
    SofpdBoundInputs
    """
    from orchestrator.analysis.robot_constants import robot_constants
    from reference_fmu.references import Table3Trajectory

    c = robot_constants(robot)
    m = Table3Trajectory().maxima(horizon=horizon, definition=maxima_definition)  # type: ignore[arg-type]
    return SofpdBoundInputs(
        k_M=c.k_M,
        k_c=c.k_c,
        k_g=c.k_g,
        lambda_min_M=c.lambda_min_M,
        lambda_max_M=c.lambda_max_M,
        dqd_M=m.dqd_max,
        ddqd_M=m.ddqd_max,
        k_pl=k_pl,
        k_pu=k_pu,
        k_vl=k_vl,
        k_vu=k_vu,
        r=r,
        epsilon=epsilon,
    )


@dataclass(frozen=True)
class SofpdCertificate:
    """Every quantity of Proposition 3.1 at one ``alpha``, by its paper symbol.

    Attributes
    ----------
    inputs : SofpdBoundInputs
    alpha : float
    alpha_1, alpha_2 : float
        Eqs. (10), (19).
    alpha_max : float
        ``min(alpha_1, alpha_2)`` of (27).
    k1, k2, k3 : float
        Eqs. (9), (20).
    d1, d2 : float
        Eq. (12).
    b : float
        Eq. (21).
    mu : float
        Eq. (25); ``inf`` if ``k3 = 0``.
    mu_limit : float
        ``sqrt(k1/k2) r``, right side of (28).
    ultimate_bound : float
        ``sqrt(k2/k1) mu``, eq. (29) (``nan`` if ``k1 <= 0``).
    cond_27, cond_28 : bool
        Whether (27) and (28) hold (28 also requires ``k1, k3 > 0``).
    feasible : bool
        Both hold.
    P1, P2, Q : numpy.ndarray
        Eqs. (7), (8), (18).
    """

    inputs: SofpdBoundInputs
    alpha: float
    alpha_1: float
    alpha_2: float
    alpha_max: float
    k1: float
    k2: float
    k3: float
    d1: float
    d2: float
    b: float
    mu: float
    mu_limit: float
    ultimate_bound: float
    cond_27: bool
    cond_28: bool
    feasible: bool
    P1: np.ndarray = field(repr=False)
    P2: np.ndarray = field(repr=False)
    Q: np.ndarray = field(repr=False)

    def to_dict(self) -> dict[str, Any]:
        """Return a JSON-ready dictionary (non-finite numbers become ``None``)."""
        return {f.name: _json(getattr(self, f.name)) for f in fields(self)}


def sofpd_alpha_bounds(inp: SofpdBoundInputs) -> tuple[float, float, float, float]:
    """Return ``(alpha_1, alpha_2, d1, d2)`` of eqs. (10), (19), (12).

    Parameters
    ----------
    inp : SofpdBoundInputs

    Returns
    -------
    tuple of float
    """
    lmin, lmax = inp.lambda_min_M, inp.lambda_max_M
    d1 = inp.k_M * inp.ddqd_M + inp.k_g + inp.k_c * inp.dqd_M**2  # (12)
    d2 = inp.k_c * inp.dqd_M  # (12)
    alpha_1 = inp.k_vl * lmin / (2 * lmax**2) + math.sqrt(  # (10)
        inp.k_vl**2 * lmin**2 / (4 * lmax**4) + inp.k_pl * lmin / lmax**2
    )
    alpha_2 = (inp.k_vl - d2) * inp.k_pl / (d2**2 + (lmax + inp.k_c * inp.r) * inp.k_pl)  # (19)
    return alpha_1, alpha_2, d1, d2


def sofpd_certificate(inp: SofpdBoundInputs, alpha: float) -> SofpdCertificate:
    """Evaluate Proposition 3.1 at ``alpha`` (eqs. 7-29 as printed).

    Parameters
    ----------
    inp : SofpdBoundInputs
        Robot constants, trajectory maxima, gain bounds, r and epsilon.
    alpha : float
        Constant of the Lyapunov function (6), > 0.

    Returns
    -------
    SofpdCertificate
    """
    a = check_positive("alpha", alpha)
    lmin, lmax = inp.lambda_min_M, inp.lambda_max_M
    alpha_1, alpha_2, d1, d2 = sofpd_alpha_bounds(inp)
    P1 = 0.5 * np.array([[inp.k_pl + a * inp.k_vl, -a * lmax], [-a * lmax, lmin]])  # (7)
    P2 = 0.5 * np.array([[inp.k_pu + a * inp.k_vu, a * lmax], [a * lmax, lmax]])  # (8)
    k1 = float(np.linalg.eigvalsh(P1)[0])  # (9)
    k2 = float(np.linalg.eigvalsh(P2)[-1])  # (9)
    Q = np.array(  # (18)
        [[a * inp.k_pl, -a * d2], [-a * d2, inp.k_vl - d2 - a * (lmax + inp.k_c * inp.r)]]
    )
    k3 = float(np.linalg.eigvalsh(Q)[0])  # (20)
    b = (a + 1.0) * d1  # (21)
    mu = b / (k3 * inp.epsilon) if k3 != 0 else math.inf  # (25)
    mu_limit = math.sqrt(k1 / k2) * inp.r if k1 > 0 else math.nan  # (28), right side
    ultimate = math.sqrt(k2 / k1) * mu if k1 > 0 else math.nan  # (29)
    alpha_max = min(alpha_1, alpha_2)
    cond_27 = bool(a < alpha_max)  # (27)
    cond_28 = bool(k1 > 0 and k3 > 0 and mu < mu_limit)  # (28)
    return SofpdCertificate(
        inputs=inp,
        alpha=a,
        alpha_1=alpha_1,
        alpha_2=alpha_2,
        alpha_max=alpha_max,
        k1=k1,
        k2=k2,
        k3=k3,
        d1=d1,
        d2=d2,
        b=b,
        mu=mu,
        mu_limit=mu_limit,
        ultimate_bound=ultimate,
        cond_27=cond_27,
        cond_28=cond_28,
        feasible=cond_27 and cond_28,
        P1=P1,
        P2=P2,
        Q=Q,
    )
