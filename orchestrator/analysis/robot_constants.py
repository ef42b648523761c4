"""Robot and trajectory constants for the stability certificates, computed, not copied.

The SOF-PD certificate (Salas, Llama, Santibanez 2013, Proposition 3.1) needs
``k_M``, ``k_c``, ``k_g``, ``lambda_min{M}``, ``lambda_max{M}`` of the robot and
the maxima ``||q̇d||_M``, ``||q̈d||_M`` of the trajectory; the SINH/PDv
certificate (Limon-Diaz et al. 2016, eqs. 11, 23-24) needs ``k_c1``,
``lambda_min{M}``, ``lambda_max{M}`` and the viscous-friction matrix ``B``.

:func:`compute_robot_constants` computes them for any model with the
``robot_models.model.RobotModel`` API (``mass_matrix(q)``, ``coriolis_matrix(q, dq)``,
``gravity(q)``, ``n``) by dense sampling of the joint space followed by local
refinement (Nelder-Mead):

* ``lambda_min{M} = inf_q lambda_min(M(q))``, ``lambda_max{M} = sup_q lambda_max(M(q))``;
* ``k_M = sup_q ||M(q)||_2 = lambda_max{M}`` (``M`` is symmetric positive definite);
* ``k_c = sup_{q, ||x||=||y||=1} ||C(q, x) y||`` -- the exact (smallest) constant
  of ``||C(q,x)y|| <= k_c ||x|| ||y||``.  ``C`` is linear in ``x``, so for fixed
  ``q`` this is the spectral norm of the 3-tensor ``T[k, i, j] = C(q, e_i)[k, j]``
  (maximum of the trilinear form ``z^T C(q, x) y`` over three unit vectors),
  computed by alternating (higher-order power) iteration from several starts;
* ``k_g = sup_q ||g(q)||_2``.

Alongside them it reports the textbook over-bounds of Kelly, Santibanez and
Loria, *Control of Robot Manipulators in Joint Space* (2005), which the paper's
numbers come from:

* ``k_c_kelly = n^2 max_{q,i,j,k} |c_ijk(q)|`` (Christoffel symbols),
* ``k_g_lipschitz = n max_{q,i,j} |dg_i/dq_j|`` (the book's Lipschitz ``k_g``),
* ``k_g_sum_abs = sum_i max_q |g_i(q)|``,
* ``m_min_diag = min_i min_q M_ii(q)`` and ``lambda_min_sup = sup_q lambda_min(M(q))``.

cicese2 findings (units: kg m^2 for ``M``-type constants and ``k_c``, N m = kg
m^2/s^2 for ``k_g``; see ``docs/stability.md``)
--------------------------------------------------------------------------------

==================  =========  =========  ==================================================
constant            computed   paper      which definition the paper's number matches
==================  =========  =========  ==================================================
lambda_max{M}, k_M  2.5334     2.533      sup_q lambda_max(M(q)) at q2 = 0 -- reproduced
lambda_min{M}       0.08775    0.102      NOT inf_q lambda_min (at q2 = 0).  0.102 is
                                          M22 = m2 lc2^2 + I2 = 0.10194 (equally
                                          sup_q lambda_min = 0.10178 at q2 = pi); the
                                          paper's value over-states the true bound by 16 %
k_c                 0.13782    0.336      exact bilinear bound is 2.4x smaller; 0.336 is
                                          Kelly's n^2 max|c_ijk| = 4 m2 l1 lc2 = 0.33523
                                          with m2 l1 lc2 rounded to 0.084
k_g                 40.334     40.334     sup_q ||g(q)||_2 = sqrt((A+B)^2 + B^2),
                                          A = (m1 lc1 + m2 l1) g, B = m2 lc2 g -- reproduced
                                          (the Lipschitz k_g would be 80.59, the sum of
                                          |g_i| maxima 42.12)
==================  =========  =========  ==================================================

Trajectory maxima: see :mod:`reference_fmu.references` (``0.3985`` = sup norm,
reproduced; ``0.6012`` only with the signed maximum or a horizon of 1.13-1.44 s;
the sup norm is ``0.6931``).
"""

from __future__ import annotations

import hashlib
import json
import math
import os
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Protocol

import numpy as np
from scipy.optimize import minimize

from reference_fmu.references import Table3Trajectory
from vargain.errors import ParameterError
from vargain.validation import check_int

__all__ = [
    "PAPER_CICESE2",
    "DynamicsModel",
    "RobotConstants",
    "compare_sofpd_constants",
    "compute_robot_constants",
    "coriolis_bound_at",
    "robot_constants",
    "trajectory_constants",
]

#: Constants printed in the SOF-PD paper, section 4.2.
PAPER_CICESE2: dict[str, float] = {
    "k_M": 2.533,
    "k_c": 0.336,
    "k_g": 40.334,
    "lambda_min_M": 0.102,
    "lambda_max_M": 2.533,
    "dqd_M": 0.3985,
    "ddqd_M": 0.6012,
}


#: Number of decimals the paper prints for each constant.
_PAPER_DECIMALS: dict[str, int] = {
    "k_M": 3,
    "k_c": 3,
    "k_g": 3,
    "lambda_min_M": 3,
    "lambda_max_M": 3,
    "dqd_M": 4,
    "ddqd_M": 4,
}


class DynamicsModel(Protocol):
    """What :func:`compute_robot_constants` needs from a robot model."""

    n: int

    def mass_matrix(self, q: np.ndarray) -> np.ndarray: ...  # noqa: D102

    def coriolis_matrix(self, q: np.ndarray, dq: np.ndarray) -> np.ndarray: ...  # noqa: D102

    def gravity(self, q: np.ndarray) -> np.ndarray: ...  # noqa: D102


@dataclass(frozen=True)
class RobotConstants:
    """Bounds on the dynamic model over the whole joint space.

    Attributes
    ----------
    robot : str
        Robot name.
    n : int
        Degrees of freedom.
    lambda_min_M, lambda_max_M : float
        ``inf_q lambda_min(M(q))``, ``sup_q lambda_max(M(q))``, kg m^2.
    k_M : float
        ``sup_q ||M(q)||_2`` (= ``lambda_max_M``), kg m^2.
    k_c : float
        Exact ``sup ||C(q,x)y|| / (||x|| ||y||)``, kg m^2.
    k_g : float
        ``sup_q ||g(q)||_2``, N m.
    k_c_kelly : float
        ``n^2 max |c_ijk|`` (Kelly et al. 2005), kg m^2.
    k_g_lipschitz : float
        ``n max |dg_i/dq_j|`` (Kelly et al. 2005's gravity Lipschitz constant), N m/rad.
    k_g_sum_abs : float
        ``sum_i max_q |g_i(q)|``, N m.
    m_min_diag : float
        ``min_i min_q M_ii(q)``, kg m^2.
    lambda_min_sup : float
        ``sup_q lambda_min(M(q))``, kg m^2.
    viscous : tuple of float
        Viscous friction coefficients (diagonal of ``B``), N m s/rad, if known.
    q_lambda_min, q_lambda_max, q_k_c, q_k_g : tuple of float
        Configurations (rad) where the bounds are attained.
    """

    robot: str
    n: int
    lambda_min_M: float  # noqa: N815 (paper symbol)
    lambda_max_M: float  # noqa: N815 (paper symbol)
    k_M: float  # noqa: N815 (paper symbol)
    k_c: float
    k_g: float
    k_c_kelly: float
    k_g_lipschitz: float
    k_g_sum_abs: float
    m_min_diag: float
    lambda_min_sup: float
    viscous: tuple[float, ...]
    q_lambda_min: tuple[float, ...]
    q_lambda_max: tuple[float, ...]
    q_k_c: tuple[float, ...]
    q_k_g: tuple[float, ...]

    def to_dict(self) -> dict[str, Any]:
        """Return a JSON-ready dictionary."""
        d = asdict(self)
        for k, v in d.items():
            if isinstance(v, tuple):
                d[k] = [float(x) for x in v]
        return d


def _grid(n: int, points: int, active: np.ndarray | None = None) -> np.ndarray:
    """Uniform grid over ``[-pi, pi)^n``; inactive joints are held at 0."""
    full = np.linspace(-math.pi, math.pi, points, endpoint=False)
    axes = [full if (active is None or active[j]) else np.zeros(1) for j in range(n)]
    mesh = np.meshgrid(*axes, indexing="ij")
    return np.stack([m.ravel() for m in mesh], axis=1)


def _active_joints(fn, n: int, probes: int = 6) -> np.ndarray:
    """Joints on which ``fn(q)`` (an array) depends, found by random probing.

    A joint is inactive (e.g. the rotradi3 base for ``M`` and ``g``) when moving it
    alone never changes ``fn``; the sampling grid then holds it at 0.
    """
    rng = np.random.default_rng(2024)
    active = np.zeros(n, dtype=bool)
    for _ in range(probes):
        q = rng.uniform(-math.pi, math.pi, n)
        base = np.asarray(fn(q))
        for j in range(n):
            if active[j]:
                continue
            qj = q.copy()
            qj[j] += rng.uniform(0.3, 2.5)
            other = np.asarray(fn(qj))
            if np.max(np.abs(other - base)) > 1e-12 * (1.0 + np.max(np.abs(base))):
                active[j] = True
    return active


def _refine_max(f, q0: np.ndarray, value0: float) -> tuple[np.ndarray, float]:
    """Locally maximise ``f`` from ``q0`` (Nelder-Mead); keep the better of start and result."""
    res = minimize(
        lambda q: -f(q),
        q0,
        method="Nelder-Mead",
        options={"xatol": 1e-10, "fatol": 1e-13, "maxiter": 4000},
    )
    if -res.fun > value0:
        return np.asarray(res.x), float(-res.fun)
    return q0, value0


def _coriolis_tensor(model: DynamicsModel, q: np.ndarray) -> np.ndarray:
    """``T[k, i, j] = C(q, e_i)[k, j]`` (= Christoffel symbol ``c_ijk`` for Christoffel C)."""
    n = model.n
    eye = np.eye(n)
    return np.stack([model.coriolis_matrix(q, eye[i]) for i in range(n)], axis=1)


def _tensor_spectral_norm(T: np.ndarray, starts: int = 12, iters: int = 200) -> float:
    """``max z^T T(x, y)`` over unit ``x, y, z`` by alternating power iteration.

    The maximum of the trilinear form equals ``max ||C(q,x)y||`` over unit ``x, y``.
    """
    n = T.shape[0]
    rng = np.random.default_rng(12345)
    X = rng.standard_normal((starts, n))
    Y = rng.standard_normal((starts, n))
    eye = np.eye(n)
    X[:n] = eye
    Y[: min(n, starts - n)] = eye[: min(n, starts - n)]
    X /= np.linalg.norm(X, axis=1, keepdims=True)
    Y /= np.linalg.norm(Y, axis=1, keepdims=True)

    def unit(v: np.ndarray) -> np.ndarray:
        nv = np.linalg.norm(v, axis=1, keepdims=True)
        return np.where(nv > 0, v / np.where(nv > 0, nv, 1.0), v)

    Z = unit(np.einsum("kij,si,sj->sk", T, X, Y))
    for _ in range(iters):
        X = unit(np.einsum("kij,sk,sj->si", T, Z, Y))
        Y = unit(np.einsum("kij,sk,si->sj", T, Z, X))
        Z = unit(np.einsum("kij,si,sj->sk", T, X, Y))
    vals = np.linalg.norm(np.einsum("kij,si,sj->sk", T, X, Y), axis=1)
    return float(np.max(vals))


def coriolis_bound_at(model: DynamicsModel, q: np.ndarray) -> float:
    """``max_{||x||=||y||=1} ||C(q, x) y||`` at one configuration ``q``.

    Parameters
    ----------
    model : DynamicsModel
        Robot model.
    q : numpy.ndarray
        Configuration, rad.

    Returns
    -------
    float
        Bilinear bound at ``q``, kg m^2.
    """
    return _tensor_spectral_norm(_coriolis_tensor(model, np.asarray(q, dtype=float)))


def compute_robot_constants(
    model: DynamicsModel,
    name: str = "robot",
    *,
    grid_points: int | None = None,
    coriolis_grid_points: int | None = None,
) -> RobotConstants:
    """Compute the model bounds of the stability analyses (see module docstring).

    Parameters
    ----------
    model : DynamicsModel
        Object with ``n``, ``mass_matrix``, ``coriolis_matrix``, ``gravity``.
    name : str
        Label stored in the result.
    grid_points : int, optional
        Grid points per joint for ``M`` and ``g`` (default 72 for n <= 2, 24 otherwise).
    coriolis_grid_points : int, optional
        Grid points per joint for ``k_c`` (default 36 for n <= 2, 12 otherwise).

    Returns
    -------
    RobotConstants
    """
    n = check_int("n", model.n, 1, 6)
    gp = check_int("grid_points", grid_points if grid_points else (72 if n <= 2 else 24), 4)
    cgp = check_int(
        "coriolis_grid_points",
        coriolis_grid_points if coriolis_grid_points else (36 if n <= 2 else 12),
        4,
    )
    eye = np.eye(n)
    act_m = _active_joints(model.mass_matrix, n)
    act_g = _active_joints(model.gravity, n)
    act_c = _active_joints(lambda q: _coriolis_tensor(model, q), n)
    Q = _grid(n, gp, act_m)
    Qg = _grid(n, gp, act_g)

    def lam(q: np.ndarray) -> np.ndarray:
        return np.linalg.eigvalsh(model.mass_matrix(np.asarray(q, dtype=float)))

    lams = np.array([lam(q) for q in Q])
    diag = np.array([np.diag(model.mass_matrix(q)) for q in Q])
    grav = np.array([model.gravity(q) for q in Qg])

    i = int(np.argmin(lams[:, 0]))
    q_lmin, neg_lmin = _refine_max(lambda q: -lam(q)[0], Q[i], -lams[i, 0])
    i = int(np.argmax(lams[:, -1]))
    q_lmax, lmax = _refine_max(lambda q: lam(q)[-1], Q[i], lams[i, -1])
    i = int(np.argmax(lams[:, 0]))
    _, lmin_sup = _refine_max(lambda q: lam(q)[0], Q[i], lams[i, 0])
    gnorm = np.linalg.norm(grav, axis=1)
    i = int(np.argmax(gnorm))
    q_kg, kg = _refine_max(lambda q: float(np.linalg.norm(model.gravity(q))), Qg[i], gnorm[i])
    g_sum = 0.0
    for j in range(n):
        i = int(np.argmax(np.abs(grav[:, j])))
        _, gj = _refine_max(lambda q, j=j: abs(float(model.gravity(q)[j])), Qg[i], abs(grav[i, j]))
        g_sum += gj
    m_min_diag = float(np.min(diag))

    # Gravity Jacobian by central differences on the grid (Kelly's Lipschitz k_g).
    h = 1e-6
    dg_max = 0.0
    for q in _grid(n, max(cgp, 8), act_g):
        for j in range(n):
            dg = (model.gravity(q + h * eye[j]) - model.gravity(q - h * eye[j])) / (2 * h)
            dg_max = max(dg_max, float(np.max(np.abs(dg))))

    # Coriolis: exact bilinear bound and Kelly's Christoffel bound.
    Qc = _grid(n, cgp, act_c)
    best_kc, q_kc, max_c = -1.0, Qc[0], 0.0
    for q in Qc:
        T = _coriolis_tensor(model, q)
        max_c = max(max_c, float(np.max(np.abs(T))))
        v = _tensor_spectral_norm(T, starts=6, iters=60)
        if v > best_kc:
            best_kc, q_kc = v, q
    q_kc, kc = _refine_max(lambda q: coriolis_bound_at(model, q), q_kc, best_kc)
    _, max_c = _refine_max(lambda q: float(np.max(np.abs(_coriolis_tensor(model, q)))), q_kc, max_c)

    viscous = tuple(float(v) for v in getattr(model, "viscous", ()))
    return RobotConstants(
        robot=name,
        n=n,
        lambda_min_M=float(-neg_lmin),
        lambda_max_M=float(lmax),
        k_M=float(lmax),
        k_c=float(kc),
        k_g=float(kg),
        k_c_kelly=float(n * n * max_c),
        k_g_lipschitz=float(n * dg_max),
        k_g_sum_abs=float(g_sum),
        m_min_diag=m_min_diag,
        lambda_min_sup=float(lmin_sup),
        viscous=viscous,
        q_lambda_min=tuple(float(x) for x in q_lmin),
        q_lambda_max=tuple(float(x) for x in q_lmax),
        q_k_c=tuple(float(x) for x in q_kc),
        q_k_g=tuple(float(x) for x in q_kg),
    )


_CACHE: dict[str, RobotConstants] = {}


def _disk_cache_path(name: str) -> Path:
    """Where the constants of robot ``name`` are kept between processes.

    The file name carries a digest of everything the numbers depend on (the
    robot's URDF, this module and the robot model loader), so a changed robot or
    analysis never reads old numbers.  Folder: ``$XDG_CACHE_HOME/vargain/robot_constants``
    (default ``~/.cache``).
    """
    import robot_models.model as robots

    digest = hashlib.sha256()
    for source in (robots.urdf_path(name), Path(__file__), Path(robots.__file__)):
        digest.update(Path(source).read_bytes())
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "vargain" / "robot_constants" / f"{name}-{digest.hexdigest()[:16]}.json"


def _read_cached(path: Path) -> RobotConstants | None:
    try:
        d = json.loads(path.read_text())
        return RobotConstants(**{k: tuple(v) if isinstance(v, list) else v for k, v in d.items()})
    except (OSError, ValueError, TypeError):
        return None


def _write_cached(path: Path, constants: RobotConstants) -> None:
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(f"{path.name}.{os.getpid()}.tmp")
        tmp.write_text(json.dumps(constants.to_dict()))
        os.replace(tmp, path)
    except OSError:
        pass  # a read-only home: the next process computes them again


def robot_constants(name: str = "cicese2") -> RobotConstants:
    """Constants of a project robot, from its URDF via ``robot_models.model.load_robot``.

    Results are cached per process and on disk (:func:`_disk_cache_path`): the
    grid search takes seconds, and every ``vargain run`` certificate needs it.

    Parameters
    ----------
    name : {"cicese2", "rotradi3"}
        Robot name.

    Returns
    -------
    RobotConstants
    """
    if name not in _CACHE:
        from robot_models.model import ROBOTS, load_robot

        if name not in ROBOTS:
            raise ParameterError(f"robot must be one of {', '.join(ROBOTS)}; got robot={name!r}")
        path = _disk_cache_path(name)
        constants = _read_cached(path)
        if constants is None or constants.robot != name:
            constants = compute_robot_constants(load_robot(name), name)
            _write_cached(path, constants)
        _CACHE[name] = constants
    return _CACHE[name]


def trajectory_constants(horizon: float = 30.0, definition: str = "sup") -> dict[str, float | str]:
    """``||q̇d||_M`` and ``||q̈d||_M`` of the SOF-PD paper's Table 3 trajectory.

    Parameters
    ----------
    horizon : float
        Horizon, s.
    definition : {"sup", "euclidean", "signed"}
        See :meth:`reference_fmu.references.Table3Trajectory.maxima`.

    Returns
    -------
    dict
        ``{"dqd_M": ..., "ddqd_M": ..., ...}``.
    """
    return Table3Trajectory().maxima(horizon=horizon, definition=definition).to_dict()  # type: ignore[arg-type]


def compare_sofpd_constants(constants: RobotConstants | None = None) -> list[dict[str, Any]]:
    """Computed cicese2 and trajectory constants beside the SOF-PD paper's (section 4.2).

    Parameters
    ----------
    constants : RobotConstants, optional
        Computed robot constants (default: ``robot_constants("cicese2")``).

    Returns
    -------
    list of dict
        One row per constant: ``symbol``, ``computed``, ``paper``, ``unit``,
        ``matches`` (which computed definition rounds to the paper's number, or
        ``None``) and ``note``.
    """
    c = constants if constants is not None else robot_constants("cicese2")
    sup = Table3Trajectory().maxima(definition="sup")
    signed = Table3Trajectory().maxima(definition="signed")
    eu = Table3Trajectory().maxima(definition="euclidean")

    def match(sym: str, candidates: dict[str, float]) -> str | None:
        paper, dec = PAPER_CICESE2[sym], _PAPER_DECIMALS[sym]
        for label, v in candidates.items():
            if abs(round(v, dec) - paper) < 1e-12:
                return label
        return None

    rows = [
        ("k_M", c.k_M, "kg m^2", {"sup_q ||M(q)||_2": c.k_M}, "= lambda_max{M}"),
        (
            "k_c",
            c.k_c,
            "kg m^2",
            {
                "exact sup ||C(q,x)y||": c.k_c,
                "Kelly n^2 max|c_ijk|": c.k_c_kelly,
                # the paper's 0.336 = 4 x 0.084: max|c_ijk| = m2 l1 lc2 rounded to 3 decimals
                "Kelly n^2 round(max|c_ijk|, 3)": c.n**2 * round(c.k_c_kelly / c.n**2, 3),
            },
            f"exact bilinear bound; Kelly's n^2 max|c_ijk| = {c.k_c_kelly:.5f}",
        ),
        (
            "k_g",
            c.k_g,
            "N m",
            {
                "sup_q ||g(q)||_2": c.k_g,
                "sum_i max|g_i|": c.k_g_sum_abs,
                "Kelly Lipschitz n max|dg_i/dq_j|": c.k_g_lipschitz,
            },
            f"sum of |g_i| maxima {c.k_g_sum_abs:.3f}; Lipschitz {c.k_g_lipschitz:.3f} N m/rad",
        ),
        (
            "lambda_min_M",
            c.lambda_min_M,
            "kg m^2",
            {
                "inf_q lambda_min(M)": c.lambda_min_M,
                "min_q M_22 (min diagonal)": c.m_min_diag,
                "sup_q lambda_min(M)": c.lambda_min_sup,
            },
            f"min diagonal {c.m_min_diag:.5f}, sup_q lambda_min {c.lambda_min_sup:.5f}",
        ),
        ("lambda_max_M", c.lambda_max_M, "kg m^2", {"sup_q lambda_max(M)": c.lambda_max_M}, ""),
        (
            "dqd_M",
            sup.dqd_max,
            "rad/s",
            {"sup norm": sup.dqd_max, "signed max": signed.dqd_max, "euclidean": eu.dqd_max},
            f"euclidean {eu.dqd_max:.4f}",
        ),
        (
            "ddqd_M",
            sup.ddqd_max,
            "rad/s^2",
            {"sup norm": sup.ddqd_max, "euclidean": eu.ddqd_max, "signed max": signed.ddqd_max},
            f"signed max {signed.ddqd_max:.4f} at t={signed.t_ddqd:.3f} s; "
            f"euclidean {eu.ddqd_max:.4f}",
        ),
    ]
    out = []
    for sym, val, unit, cands, note in rows:
        paper = PAPER_CICESE2[sym]
        m = match(sym, cands)
        out.append(
            {
                "symbol": sym,
                "computed": float(val),
                "paper": paper,
                "unit": unit,
                "matches": m,
                "note": note,
            }
        )
    return out
