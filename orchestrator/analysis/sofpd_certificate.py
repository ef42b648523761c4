"""Stability certificates and gain-bound tuning of the two variable-gain controllers.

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

Reproduction of section 4.2 (paper constants, Table 4 bounds 150/1100/10/15,
r = 5e4, eps = 0.9999); details in ``docs/stability.md``:

* ``d2 = k_c ||q̇d||_M = 0.1339`` -- reproduced ("k_vl > 0.1339").
* ``alpha < 5.8718e-4`` -- reproduced: ``alpha_2 = 5.87180e-4`` (``alpha_1 = 1.6258``).
* ``alpha = 5.871e-4 -> sqrt(k2/k1) mu = 4.9975e4``, "(28) satisfied" -- **not
  reproduced**.  As printed, alpha = 5.871e-4 lies 0.014 % below alpha_2, where
  ``Q(2,2)`` is almost zero: ``k3 = 1.337e-3``, ``mu = 3.137e4`` and the bound is
  ``3.258e6``; (28) fails (``mu = 3.1e4 > sqrt(k1/k2) r = 481.47``).  The printed
  number belongs to ``alpha = 5.81e-4`` (bound 4.9974e4, mu = 481.23 < 481.47,
  (28) holds): the two roots of ``bound(alpha) = 4.9975e4`` are
  ``alpha = 5.8099e-4`` and ``5.8199e-4``.  The most plausible explanation is a
  typo, ``5.871`` for ``5.81`` (a digit 7 carried over from 5.8718).
  :func:`sofpd_alpha_for_bound` is the named tool that shows this; the
  formulas are not changed.
* The best bound for r = 5e4 is 4.9898e4 at alpha = 5.8194e-4.  Over r, (28)
  is feasible only for r > 4.127e4 and the bound grows like 0.99 r: the
  certificate bounds ``||x||`` (rad, rad/s) by about 4.5e4 at best, which is
  physically vacuous, because ``k_c r`` in Q(2,2) forces alpha ~ 1/r.

With computed constants (``orchestrator.robot_constants``: exact k_c = 0.1378,
lambda_min = 0.0877, sup ||q̈d|| = 0.6931) the best bound at r = 5e4 is 2.23e4 and
r_min drops to 912, mostly because the exact k_c is 2.4x smaller than the paper's;
the true lambda_min or sup ||q̈d|| alone would make r = 5e4 infeasible (see
``docs/stability.md``).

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
from dataclasses import dataclass, field, fields, replace
from typing import Any

import numpy as np
from scipy.optimize import brentq, minimize_scalar

from vargain.errors import ParameterError
from vargain.validation import as_vector, check_less, check_positive, check_range

__all__ = [
    "PAPER_SOFPD_INPUTS",
    "SinhBoundInputs",
    "SinhCertificate",
    "SinhDesignReport",
    "SofpdBoundInputs",
    "SofpdCertificate",
    "SofpdTuning",
    "plot_sofpd_bound_vs_alpha",
    "sinh_certificate",
    "sinh_designed_gains_check",
    "sofpd_alpha_bounds",
    "sofpd_alpha_for_bound",
    "sofpd_best_alpha",
    "sofpd_certificate",
    "sofpd_feasible_alpha_intervals",
    "sofpd_inputs_from_robot",
    "sofpd_tune",
]


def _json(v: Any) -> Any:
    """Convert to JSON-ready values (arrays to lists, non-finite floats to None)."""
    if isinstance(v, np.ndarray):
        return [_json(x) for x in v.tolist()]
    if isinstance(v, (list, tuple)):
        return [_json(x) for x in v]
    if isinstance(v, dict):
        return {k: _json(x) for k, x in v.items()}
    if isinstance(v, (bool, np.bool_)):
        return bool(v)
    if isinstance(v, (float, np.floating)):
        f = float(v)
        return f if math.isfinite(f) else None
    if isinstance(v, (int, np.integer)):
        return int(v)
    if hasattr(v, "to_dict"):
        return v.to_dict()
    return v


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
            check_range("epsilon", self.epsilon, 0.0, 1.0, low_inclusive=False, high_inclusive=False),
        )
        check_less("lambda_min_M", self.lambda_min_M, "lambda_max_M", self.lambda_max_M * (1 + 1e-15))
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
    dqd_M=0.3985,
    ddqd_M=0.6012,
    k_pl=150.0,
    k_pu=1100.0,
    k_vl=10.0,
    k_vu=15.0,
    r=5e4,
    epsilon=0.9999,
)


def sofpd_inputs_from_robot(
    robot: str = "cicese2",
    *,
    k_pl: float = 150.0,
    k_pu: float = 1100.0,
    k_vl: float = 10.0,
    k_vu: float = 15.0,
    r: float = 5e4,
    epsilon: float = 0.9999,
    maxima_definition: str = "sup",
    horizon: float = 30.0,
) -> SofpdBoundInputs:
    """Inputs with robot constants computed from the URDF and Table 3 maxima computed.

    Parameters
    ----------
    robot : str
        Robot name for :func:`orchestrator.robot_constants.robot_constants`.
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
    from orchestrator.robot_constants import robot_constants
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


def _eig2(a: np.ndarray, b: np.ndarray, c: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Eigenvalues (min, max) of symmetric 2x2 matrices ``[[a, b], [b, c]]``."""
    m = 0.5 * (a + c)
    h = np.hypot(0.5 * (a - c), b)
    return m - h, m + h


def _scan(inp: SofpdBoundInputs, alphas: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Vectorised (29) bound and relative (28) margin; inf / -1 where (27) or k1, k3 > 0 fail.

    Same formulas as :func:`sofpd_certificate` (eqs. 7-29), for many alphas at once.
    """
    a = np.asarray(alphas, dtype=float)
    lmin, lmax = inp.lambda_min_M, inp.lambda_max_M
    alpha_1, alpha_2, d1, d2 = sofpd_alpha_bounds(inp)
    k1, _ = _eig2(0.5 * (inp.k_pl + a * inp.k_vl), -0.5 * a * lmax, 0.5 * lmin + 0 * a)  # (7, 9)
    _, k2 = _eig2(0.5 * (inp.k_pu + a * inp.k_vu), 0.5 * a * lmax, 0.5 * lmax + 0 * a)  # (8, 9)
    k3, _ = _eig2(a * inp.k_pl, -a * d2, inp.k_vl - d2 - a * (lmax + inp.k_c * inp.r))  # (18, 20)
    ok = (a < min(alpha_1, alpha_2)) & (k1 > 0) & (k3 > 0)
    with np.errstate(divide="ignore", invalid="ignore"):
        mu = (a + 1.0) * d1 / (k3 * inp.epsilon)  # (21, 25)
        bound = np.where(ok, np.sqrt(k2 / k1) * mu, np.inf)  # (29)
        limit = np.sqrt(k1 / k2) * inp.r  # (28)
        margin = np.where(ok, (limit - mu) / limit, -1.0)
    return bound, margin


def _bound_of_alpha(inp: SofpdBoundInputs, alpha: float) -> float:
    return float(_scan(inp, np.array([alpha]))[0][0])


def _margin_of_alpha(inp: SofpdBoundInputs, alpha: float) -> float:
    return float(_scan(inp, np.array([alpha]))[1][0])


def _alpha_grid(alpha_max: float, points: int = 2000) -> np.ndarray:
    """Log grid on ``(1e-6, 1 - 1e-9) alpha_max``, dense again close to ``alpha_max``."""
    low = np.logspace(-6.0, math.log10(0.9), points)
    high = 1.0 - np.logspace(-1.0, -9.0, points // 2)
    return alpha_max * np.unique(np.concatenate([low, high]))


def sofpd_best_alpha(inp: SofpdBoundInputs) -> SofpdCertificate | None:
    """Certificate at the ``alpha`` minimising the ultimate bound (29) subject to (27).

    Dense log grid on ``(1e-6, 1 - 1e-9) * min(alpha_1, alpha_2)`` and bounded
    Brent refinement.  ``None`` if ``alpha_2 <= 0`` (``k_vl <= d2``: no alpha).

    Parameters
    ----------
    inp : SofpdBoundInputs

    Returns
    -------
    SofpdCertificate or None
        The certificate may still be infeasible (check ``.feasible``).
    """
    alpha_1, alpha_2, _, _ = sofpd_alpha_bounds(inp)
    amax = min(alpha_1, alpha_2)
    if not amax > 0:
        return None
    grid = _alpha_grid(amax)
    vals = _scan(inp, grid)[0]
    k = int(np.argmin(vals))
    lo, hi = grid[max(k - 1, 0)], grid[min(k + 1, grid.size - 1)]
    res = minimize_scalar(
        lambda a: _bound_of_alpha(inp, a), bounds=(lo, hi), method="bounded",
        options={"xatol": lo * 1e-10},
    )
    best = float(res.x) if res.fun < vals[k] else float(grid[k])
    return sofpd_certificate(inp, best)


def sofpd_feasible_alpha_intervals(inp: SofpdBoundInputs) -> list[tuple[float, float]]:
    """Intervals of ``alpha`` for which (27) and (28) both hold, for the given r.

    Parameters
    ----------
    inp : SofpdBoundInputs

    Returns
    -------
    list of (float, float)
        Open intervals ``(alpha_lo, alpha_hi)``, empty if none.
    """
    alpha_1, alpha_2, _, _ = sofpd_alpha_bounds(inp)
    amax = min(alpha_1, alpha_2)
    if not amax > 0:
        return []
    grid = _alpha_grid(amax, 4000)

    def margin(a: float) -> float:
        return _margin_of_alpha(inp, a)

    m = _scan(inp, grid)[1]
    ok = m > 0
    out: list[tuple[float, float]] = []
    i = 0
    while i < grid.size:
        if not ok[i]:
            i += 1
            continue
        j = i
        while j + 1 < grid.size and ok[j + 1]:
            j += 1
        lo = brentq(margin, grid[i - 1], grid[i], xtol=1e-16) if i > 0 else float(grid[0])
        hi = brentq(margin, grid[j], grid[j + 1], xtol=1e-16) if j + 1 < grid.size else amax
        out.append((float(lo), float(hi)))
        i = j + 1
    return out


def sofpd_alpha_for_bound(inp: SofpdBoundInputs, target: float) -> list[float]:
    """Values of ``alpha`` at which the ultimate bound (29) equals ``target``.

    Used to find which alpha the paper's printed ``4.9975e4`` belongs to.

    Parameters
    ----------
    inp : SofpdBoundInputs
    target : float
        Ultimate bound to reproduce.

    Returns
    -------
    list of float
        The roots on ``(0, min(alpha_1, alpha_2))``, ascending.
    """
    target = check_positive("target", target)
    alpha_1, alpha_2, _, _ = sofpd_alpha_bounds(inp)
    amax = min(alpha_1, alpha_2)
    if not amax > 0:
        return []
    grid = _alpha_grid(amax, 4000)
    f = _scan(inp, grid)[0] - target
    roots = []
    for i in range(grid.size - 1):
        if np.isfinite(f[i]) and np.isfinite(f[i + 1]) and f[i] * f[i + 1] < 0:
            roots.append(
                float(brentq(lambda a: _bound_of_alpha(inp, a) - target, grid[i], grid[i + 1],
                             xtol=1e-18))
            )
    return roots


@dataclass(frozen=True)
class SofpdTuning:
    """Result of the section 4.1 procedure searched over alpha and r.

    Attributes
    ----------
    feasible_any : bool
        Some ``(alpha, r)`` of the search satisfies (27) and (28).
    best : SofpdCertificate or None
        Feasible certificate with the smallest ultimate bound (None if none).
    r_min : float
        Smallest r (refined) for which a feasible alpha exists (``nan`` if none
        in the range); the ultimate bound tends to ``r_min`` from above there.
    per_r : list of dict
        For each r of the grid: ``r``, best ``alpha``, ``ultimate_bound``,
        ``feasible`` and the feasible alpha intervals.
    """

    feasible_any: bool
    best: SofpdCertificate | None
    r_min: float
    per_r: list[dict[str, Any]]

    def to_dict(self) -> dict[str, Any]:
        """Return a JSON-ready dictionary."""
        return {
            "feasible_any": self.feasible_any,
            "best": None if self.best is None else self.best.to_dict(),
            "r_min": _json(self.r_min),
            "per_r": _json(self.per_r),
        }


def sofpd_tune(
    inp: SofpdBoundInputs, r_values: Sequence[float] | np.ndarray | None = None
) -> SofpdTuning:
    """Section 4.1 procedure: search alpha (and r) for the smallest ultimate bound.

    For each r, alpha is searched in ``(0, min(alpha_1, alpha_2))``
    (:func:`sofpd_best_alpha`); the feasible alpha interval is reported; the
    best feasible certificate over all r is returned.  If the grid contains a
    change from infeasible to feasible, the smallest feasible r is refined by
    bisection on ``log r``.

    Parameters
    ----------
    inp : SofpdBoundInputs
        Gain bounds etc.; ``inp.r`` is used if ``r_values`` is None.
    r_values : array_like, optional
        Radii to search, e.g. ``np.logspace(0, 8, 33)``.

    Returns
    -------
    SofpdTuning
    """
    rs = np.array([inp.r]) if r_values is None else np.asarray(r_values, dtype=float).ravel()
    if rs.size == 0:
        raise ParameterError("r_values must not be empty; got r_values=[]")
    rs = np.sort(np.array([check_positive("r", float(r)) for r in rs]))
    per_r: list[dict[str, Any]] = []
    best: SofpdCertificate | None = None
    for r in rs:
        sub = replace(inp, r=float(r))
        c = sofpd_best_alpha(sub)
        per_r.append(
            {
                "r": float(r),
                "alpha": None if c is None else c.alpha,
                "ultimate_bound": None if c is None else c.ultimate_bound,
                "feasible": bool(c is not None and c.feasible),
                "feasible_alpha_intervals": sofpd_feasible_alpha_intervals(sub),
            }
        )
        if c is not None and c.feasible and (best is None or c.ultimate_bound < best.ultimate_bound):
            best = c
    feas = np.array([row["feasible"] for row in per_r])
    r_min = math.nan
    if feas.any():
        k = int(np.argmax(feas))
        r_min = float(rs[k])
        if k > 0:

            def g(logr: float) -> float:
                c = sofpd_best_alpha(replace(inp, r=float(10.0**logr)))
                if c is None or not math.isfinite(c.ultimate_bound):
                    return 1.0
                return c.ultimate_bound / 10.0**logr - 1.0

            try:
                r_min = float(10.0 ** brentq(g, math.log10(rs[k - 1]), math.log10(rs[k]),
                                             xtol=1e-10))
            except ValueError:
                pass
            else:
                # the bound tends to r_min from above: certify just above it
                c = sofpd_best_alpha(replace(inp, r=r_min * (1.0 + 1e-7)))
                if c is not None and c.feasible and (
                    best is None or c.ultimate_bound < best.ultimate_bound
                ):
                    best = c
    return SofpdTuning(bool(feas.any()), best, r_min, per_r)


def plot_sofpd_bound_vs_alpha(
    inp: SofpdBoundInputs,
    path: str,
    *,
    points: int = 600,
    mark_alpha: float | None = None,
) -> str:
    """Plot the ultimate bound (29) and the limit r of (28) vs alpha; shade the feasible set.

    Parameters
    ----------
    inp : SofpdBoundInputs
        Inputs (radius ``inp.r``).
    path : str
        PNG file to write.
    points : int
        Number of alpha samples.
    mark_alpha : float, optional
        An alpha to mark (e.g. the paper's 5.871e-4).

    Returns
    -------
    str
        ``path``.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    alpha_1, alpha_2, _, _ = sofpd_alpha_bounds(inp)
    amax = min(alpha_1, alpha_2)
    if not amax > 0:
        raise ParameterError(
            f"no alpha satisfies (27): min(alpha_1, alpha_2) must be > 0; got {amax:g}"
        )
    grid = _alpha_grid(amax, points)
    bound = np.array([_bound_of_alpha(inp, a) for a in grid])
    fig, ax = plt.subplots(figsize=(7, 4.5))
    ax.loglog(grid, bound, label=r"ultimate bound $\sqrt{k_2/k_1}\,\mu$ (29)")
    ax.axhline(inp.r, color="k", ls="--", lw=1, label=f"r = {inp.r:g} (28)")
    ax.axvline(amax, color="r", ls=":", lw=1, label=r"$\min(\alpha_1,\alpha_2)$ (27)")
    for lo, hi in sofpd_feasible_alpha_intervals(inp):
        ax.axvspan(lo, hi, color="tab:green", alpha=0.25, label="feasible (27)+(28)")
    if mark_alpha is not None:
        ax.axvline(mark_alpha, color="tab:purple", lw=1, label=f"alpha = {mark_alpha:g}")
    ax.set_xlabel(r"$\alpha$")
    ax.set_ylabel(r"bound on $\|x\|$")
    ax.set_title("SOF-PD Proposition 3.1")
    ax.legend(fontsize=8)
    ax.grid(True, which="both", alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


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
        check_less("lambda_min_M", self.lambda_min_M, "lambda_max_M", self.lambda_max_M * (1 + 1e-15))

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
    from orchestrator.robot_constants import robot_constants
    from plant_fmu.model import load_robot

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
