"""Computed cicese2 constants vs an independent closed-form computation (robots.md)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from orchestrator.analysis.robot_constants import (
    PAPER_CICESE2,
    compare_sofpd_constants,
    compute_robot_constants,
    robot_constants,
)

# robots.md, typed in independently
L1, LC1, LC2, M1, M2, I1, I2, G = 0.45, 0.091, 0.048, 23.902, 3.880, 1.266, 0.093, 9.81
H = M2 * L1 * LC2


def mass_cf(q2: float) -> np.ndarray:
    m11 = M1 * LC1**2 + M2 * (L1**2 + LC2**2 + 2 * L1 * LC2 * math.cos(q2)) + I1 + I2
    m12 = M2 * (LC2**2 + L1 * LC2 * math.cos(q2)) + I2
    m22 = M2 * LC2**2 + I2
    return np.array([[m11, m12], [m12, m22]])


class ClosedFormCicese2:
    """The robots.md closed form, as a model object (no pinocchio)."""

    n = 2

    def mass_matrix(self, q: np.ndarray) -> np.ndarray:
        return mass_cf(float(q[1]))

    def coriolis_matrix(self, q: np.ndarray, dq: np.ndarray) -> np.ndarray:
        s = H * math.sin(q[1])
        return s * np.array([[-dq[1], -(dq[0] + dq[1])], [dq[0], 0.0]])

    def gravity(self, q: np.ndarray) -> np.ndarray:
        g1 = (M1 * LC1 + M2 * L1) * G * math.sin(q[0]) + M2 * LC2 * G * math.sin(q[0] + q[1])
        return np.array([g1, M2 * LC2 * G * math.sin(q[0] + q[1])])


def oracle() -> dict[str, float]:
    """Independent constants: 2x2 eigenvalue formula on a dense grid, analytic k_g, k_c."""
    q2 = np.linspace(-math.pi, math.pi, 200_001)
    m11 = M1 * LC1**2 + M2 * (L1**2 + LC2**2 + 2 * L1 * LC2 * np.cos(q2)) + I1 + I2
    m12 = M2 * (LC2**2 + L1 * LC2 * np.cos(q2)) + I2
    m22 = M2 * LC2**2 + I2
    tr, det = m11 + m22, m11 * m22 - m12**2
    disc = np.sqrt(tr**2 / 4 - det)
    A, B = (M1 * LC1 + M2 * L1) * G, M2 * LC2 * G
    # ||C(q,x)y|| = H |sin q2| ||(-x2 y1 - (x1 + x2) y2, x1 y1)||, max at |sin q2| = 1
    th = np.linspace(0, 2 * math.pi, 3001)
    x1, x2 = np.cos(th)[:, None], np.sin(th)[:, None]
    y1, y2 = np.cos(th)[None, :], np.sin(th)[None, :]
    kc = H * np.max(np.hypot(-x2 * y1 - (x1 + x2) * y2, x1 * y1))
    return {
        "lambda_min_M": float(np.min(tr / 2 - disc)),
        "lambda_max_M": float(np.max(tr / 2 + disc)),
        "lambda_min_sup": float(np.max(tr / 2 - disc)),
        "k_g": math.hypot(A + B, B),
        "k_g_sum_abs": (A + B) + B,
        "k_g_lipschitz": 2 * (A + B),
        "k_c": float(kc),
        "k_c_kelly": 4 * H,
        "m_min_diag": m22,
    }


@pytest.fixture(scope="module")
def urdf_constants():
    pytest.importorskip("pinocchio")
    return robot_constants("cicese2")


@pytest.mark.parametrize("source", ["urdf", "closed_form"])
@pytest.mark.slow
def test_cicese2_constants_match_closed_form_oracle(source: str, urdf_constants) -> None:
    c = urdf_constants if source == "urdf" else compute_robot_constants(ClosedFormCicese2())
    o = oracle()
    for key, tol in [
        ("lambda_min_M", 1e-7),
        ("lambda_max_M", 1e-7),
        ("lambda_min_sup", 1e-7),
        ("k_g", 1e-6),
        ("k_g_sum_abs", 1e-6),
        ("k_g_lipschitz", 1e-4),
        ("k_c", 1e-6),
        ("k_c_kelly", 1e-9),
        ("m_min_diag", 1e-9),
    ]:
        assert getattr(c, key) == pytest.approx(o[key], abs=tol, rel=tol), key
    assert c.k_M == c.lambda_max_M


def test_cicese2_values_and_paper_comparison(urdf_constants) -> None:
    c = urdf_constants
    assert round(c.lambda_max_M, 3) == PAPER_CICESE2["lambda_max_M"] == PAPER_CICESE2["k_M"]
    assert round(c.k_g, 3) == PAPER_CICESE2["k_g"]
    assert c.lambda_min_M == pytest.approx(0.087750, abs=1e-6)  # paper: 0.102
    assert c.k_c == pytest.approx(0.137821, abs=1e-6)  # paper: 0.336
    assert c.viscous == (2.288, 0.175)
    rows = {r["symbol"]: r for r in compare_sofpd_constants(c)}
    assert rows["k_M"]["matches"] == "sup_q ||M(q)||_2"
    assert rows["k_g"]["matches"] == "sup_q ||g(q)||_2"
    assert rows["k_c"]["matches"] == "Kelly n^2 round(max|c_ijk|, 3)"
    assert rows["lambda_min_M"]["matches"] == "min_q M_22 (min diagonal)"
    assert rows["dqd_M"]["matches"] == "sup norm"
    assert rows["ddqd_M"]["matches"] == "signed max"
    assert rows["ddqd_M"]["computed"] == pytest.approx(0.69313, abs=1e-5)


def test_urdf_model_agrees_with_closed_form(urdf_constants) -> None:
    from robot_models.model import load_robot

    robot = load_robot("cicese2")
    cf = ClosedFormCicese2()
    rng = np.random.default_rng(0)
    for _ in range(10):
        q, dq = rng.uniform(-3, 3, 2), rng.uniform(-2, 2, 2)
        np.testing.assert_allclose(robot.mass_matrix(q), cf.mass_matrix(q), atol=1e-9)
        np.testing.assert_allclose(
            robot.coriolis_matrix(q, dq), cf.coriolis_matrix(q, dq), atol=1e-9
        )
        np.testing.assert_allclose(robot.gravity(q), cf.gravity(q), atol=1e-9)


def test_to_dict_is_json_ready(urdf_constants) -> None:
    import json

    d = json.loads(json.dumps(urdf_constants.to_dict()))
    assert d["robot"] == "cicese2" and len(d["q_k_g"]) == 2


def test_unknown_robot() -> None:
    from vargain.errors import ParameterError

    with pytest.raises(ParameterError, match="robot must be one of"):
        robot_constants("puma560")


@pytest.mark.slow
def test_disk_cache_returns_the_computed_constants_and_survives_a_corrupt_file(
    tmp_path, monkeypatch
):
    """A process reads what an earlier one computed; an unreadable file is recomputed."""
    import orchestrator.analysis.robot_constants as rc
    from robot_models.model import load_robot

    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    monkeypatch.setattr(rc, "_CACHE", {})
    fresh = rc.compute_robot_constants(load_robot("cicese2"), "cicese2")
    assert rc.robot_constants("cicese2") == fresh
    path = rc._disk_cache_path("cicese2")
    assert path.is_file() and path.parent.parent.parent == tmp_path

    monkeypatch.setattr(rc, "_CACHE", {})
    monkeypatch.setattr(rc, "compute_robot_constants", None)  # must not be needed
    assert rc.robot_constants("cicese2") == fresh

    path.write_text("{not json")
    monkeypatch.undo()
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    monkeypatch.setattr(rc, "_CACHE", {})
    assert rc.robot_constants("cicese2") == fresh
