"""SOF-PD gain-bound tuning (section 4.1): searching alpha over Proposition 3.1.

:func:`sofpd_best_alpha`, :func:`sofpd_feasible_alpha_intervals`,
:func:`sofpd_alpha_for_bound`, :func:`sofpd_tune` and
:func:`plot_sofpd_bound_vs_alpha` scan the certificate of
:mod:`orchestrator.analysis.sofpd_certificate` over alpha.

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

With computed constants (``orchestrator.analysis.robot_constants``: exact k_c = 0.1378,
lambda_min = 0.0877, sup ||q̈d|| = 0.6931) the best bound at r = 5e4 is 2.23e4 and
r_min drops to 912, mostly because the exact k_c is 2.4x smaller than the paper's;
the true lambda_min or sup ||q̈d|| alone would make r = 5e4 infeasible (see
``docs/stability.md``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
from scipy.optimize import brentq, minimize_scalar

from orchestrator.analysis._json import jsonable as _json
from orchestrator.analysis.sofpd_certificate import (
    SofpdBoundInputs,
    SofpdCertificate,
    sofpd_alpha_bounds,
    sofpd_certificate,
)
from vargain.errors import ParameterError
from vargain.validation import check_positive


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
        lambda a: _bound_of_alpha(inp, a),
        bounds=(lo, hi),
        method="bounded",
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
                float(
                    brentq(
                        lambda a: _bound_of_alpha(inp, a) - target, grid[i], grid[i + 1], xtol=1e-18
                    )
                )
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
        if (
            c is not None
            and c.feasible
            and (best is None or c.ultimate_bound < best.ultimate_bound)
        ):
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
                r_min = float(
                    10.0 ** brentq(g, math.log10(rs[k - 1]), math.log10(rs[k]), xtol=1e-10)
                )
            except ValueError:
                pass
            else:
                # the bound tends to r_min from above: certify just above it
                c = sofpd_best_alpha(replace(inp, r=r_min * (1.0 + 1e-7)))
                if (
                    c is not None
                    and c.feasible
                    and (best is None or c.ultimate_bound < best.ultimate_bound)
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
