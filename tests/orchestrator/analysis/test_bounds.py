"""Tests for orchestrator.analysis (sofpd_certificate, sofpd_search, sinh): Proposition 3.1 (SOF-PD) and the SINH conditions."""

from __future__ import annotations

import json
import math
from dataclasses import replace

import numpy as np
import pytest

from orchestrator.analysis.sinh import (
    SinhBoundInputs,
    sinh_certificate,
    sinh_designed_gains_check,
)
from orchestrator.analysis.sofpd_certificate import (
    PAPER_SOFPD_INPUTS,
    SofpdBoundInputs,
    sofpd_certificate,
    sofpd_inputs_from_robot,
)
from orchestrator.analysis.sofpd_search import (
    plot_sofpd_bound_vs_alpha,
    sofpd_alpha_for_bound,
    sofpd_best_alpha,
    sofpd_feasible_alpha_intervals,
    sofpd_tune,
)
from vargain.errors import ParameterError

P = PAPER_SOFPD_INPUTS


def hand_certificate(alpha: float) -> dict[str, float]:
    """Section 4.2 by hand: 2x2 eigenvalues in closed form (independent of the module)."""
    kM, kc, kg, lmin, lmax = 2.533, 0.336, 40.334, 0.102, 2.533
    v, acc, kpl, kpu, kvl, kvu, r, eps = 0.3985, 0.6012, 150.0, 1100.0, 10.0, 15.0, 5e4, 0.9999

    def eig(a: float, b: float, c: float) -> tuple[float, float]:
        m, h = (a + c) / 2, math.sqrt(((a - c) / 2) ** 2 + b * b)
        return m - h, m + h

    d1 = kM * acc + kg + kc * v * v
    d2 = kc * v
    k1 = eig((kpl + alpha * kvl) / 2, -alpha * lmax / 2, lmin / 2)[0]
    k2 = eig((kpu + alpha * kvu) / 2, alpha * lmax / 2, lmax / 2)[1]
    k3 = eig(alpha * kpl, -alpha * d2, kvl - d2 - alpha * (lmax + kc * r))[0]
    mu = (alpha + 1) * d1 / (k3 * eps)
    return {
        "d1": d1,
        "d2": d2,
        "k1": k1,
        "k2": k2,
        "k3": k3,
        "mu": mu,
        "bound": math.sqrt(k2 / k1) * mu,
        "limit": math.sqrt(k1 / k2) * r,
    }


def test_section_4_2_printed_numbers() -> None:
    c = sofpd_certificate(P, 5.871e-4)
    # "k_vl should be set greater than 0.1339"
    assert round(c.d2, 4) == 0.1339
    # "alpha must be smaller than 5.8718e-4": reproduced, (27) is set by alpha_2
    assert round(c.alpha_2, 8) == 5.8718e-4
    assert c.alpha_1 == pytest.approx(1.62576, abs=1e-5)
    assert c.alpha_max == c.alpha_2
    # "alpha = 5.871e-4 -> sqrt(k2/k1) mu = 4.9975e4, (28) satisfied": NOT reproduced
    assert c.cond_27 and not c.cond_28 and not c.feasible
    assert c.ultimate_bound == pytest.approx(3.25798e6, rel=1e-5)
    assert c.mu == pytest.approx(31372.57, rel=1e-6)
    assert c.mu_limit == pytest.approx(481.473, rel=1e-6)
    # the printed bound belongs to alpha ~ 5.81e-4 (typo 5.871 <- 5.81)
    c2 = sofpd_certificate(P, 5.81e-4)
    assert c2.feasible and c2.ultimate_bound == pytest.approx(4.9975e4, rel=2e-5)
    roots = sofpd_alpha_for_bound(P, 4.9975e4)
    assert len(roots) == 2
    assert roots[0] == pytest.approx(5.8099e-4, rel=1e-4)
    assert roots[1] == pytest.approx(5.8199e-4, rel=1e-4)
    assert round(roots[0], 6) == 5.81e-4


@pytest.mark.parametrize("alpha", [1e-5, 2e-4, 5.81e-4, 5.871e-4])
def test_certificate_matches_hand_computation(alpha: float) -> None:
    c = sofpd_certificate(P, alpha)
    h = hand_certificate(alpha)
    for key, val in [
        ("d1", c.d1),
        ("d2", c.d2),
        ("k1", c.k1),
        ("k2", c.k2),
        ("k3", c.k3),
        ("mu", c.mu),
        ("bound", c.ultimate_bound),
        ("limit", c.mu_limit),
    ]:
        assert val == pytest.approx(h[key], rel=1e-9), key
    np.testing.assert_allclose(
        c.P1, 0.5 * np.array([[150 + alpha * 10, -alpha * 2.533], [-alpha * 2.533, 0.102]])
    )


def test_certificate_to_dict_json() -> None:
    d = json.loads(json.dumps(sofpd_certificate(P, 5.81e-4).to_dict()))
    for key in [
        "alpha",
        "alpha_1",
        "alpha_2",
        "k1",
        "k2",
        "k3",
        "d1",
        "d2",
        "b",
        "mu",
        "ultimate_bound",
        "feasible",
        "P1",
        "P2",
        "Q",
    ]:
        assert key in d
    assert d["feasible"] is True and len(d["Q"]) == 2
    assert d["inputs"]["k_pl"] == 150.0
    # alpha beyond alpha_2: k3 < 0, infeasible, still serialisable
    d = json.loads(json.dumps(sofpd_certificate(P, 1e-3).to_dict()))
    assert d["feasible"] is False and d["k3"] < 0


def test_best_alpha_and_feasible_interval() -> None:
    best = sofpd_best_alpha(P)
    assert best is not None and best.feasible
    assert best.alpha == pytest.approx(5.81936e-4, rel=1e-4)
    assert best.ultimate_bound == pytest.approx(49898.1, rel=1e-5)
    for a in np.linspace(1e-5, best.alpha_2 * 0.9999, 50):
        assert sofpd_certificate(P, float(a)).ultimate_bound >= best.ultimate_bound * (1 - 1e-9)
    ((lo, hi),) = sofpd_feasible_alpha_intervals(P)
    assert lo < 5.81e-4 < hi < 5.871e-4
    assert sofpd_certificate(P, lo * 0.999).cond_28 is False
    assert sofpd_certificate(P, lo * 1.001).feasible
    assert sofpd_certificate(P, hi * 0.9999).feasible
    assert sofpd_certificate(P, hi * 1.0001).cond_28 is False


def test_tuning_over_r() -> None:
    tu = sofpd_tune(P, np.logspace(0, 8, 33))
    assert tu.feasible_any
    assert 4.0e4 < tu.r_min < 4.3e4
    assert tu.best is not None and tu.best.feasible
    assert tu.best.ultimate_bound == pytest.approx(tu.r_min, rel=1e-5)
    small = [row for row in tu.per_r if row["r"] < 3e4]
    assert small and not any(row["feasible"] for row in small)
    json.dumps(tu.to_dict())


def test_tuning_infeasible_when_kvl_below_d2() -> None:
    inp = replace(P, k_vl=0.1, k_vu=0.2)
    assert sofpd_best_alpha(inp) is None
    assert sofpd_feasible_alpha_intervals(inp) == []
    assert not sofpd_tune(inp).feasible_any


@pytest.mark.parametrize(
    ("change", "match"),
    [
        ({"k_pl": 1200.0}, "k_pl must be < k_pu; got k_pl=1200, k_pu=1100"),
        ({"k_vl": 15.0}, "k_vl must be < k_vu; got k_vl=15, k_vu=15"),
        ({"epsilon": 1.0}, r"epsilon must be in \(0, 1\); got epsilon=1"),
        ({"epsilon": 0.0}, "epsilon"),
        ({"r": 0.0}, "r must be > 0; got r=0"),
        ({"k_pl": -1.0}, "k_pl must be > 0; got k_pl=-1"),
        ({"k_c": 0.0}, "k_c must be > 0"),
        ({"lambda_min_M": 3.0}, "lambda_min_M must be < lambda_max_M"),
    ],
)
def test_input_validation(change: dict, match: str) -> None:
    with pytest.raises(ParameterError, match=match):
        replace(P, **change)
    with pytest.raises(ParameterError, match="alpha must be > 0"):
        sofpd_certificate(P, 0.0)


def test_inputs_from_robot_computed_constants() -> None:
    inp = sofpd_inputs_from_robot("cicese2")
    assert isinstance(inp, SofpdBoundInputs)
    assert inp.lambda_min_M == pytest.approx(0.08775, abs=1e-5)
    assert inp.ddqd_M == pytest.approx(0.69313, abs=1e-5)
    c = sofpd_best_alpha(inp)
    assert c is not None and c.feasible  # r = 5e4 still works with computed constants


def test_plot(tmp_path) -> None:
    out = plot_sofpd_bound_vs_alpha(P, str(tmp_path / "b.png"), mark_alpha=5.871e-4)
    data = (tmp_path / "b.png").read_bytes()
    assert out.endswith("b.png") and data[:8] == b"\x89PNG\r\n\x1a\n"


# ------------------------------------------------------------------ SINH


def sinh_inputs(**kw) -> SinhBoundInputs:
    base = dict(
        k_pl=15.0,
        k_pu=600.0,
        k_vl=1.25,
        k_vu=70.8,
        k_c1=0.672,
        lambda_min_M=0.0877,
        lambda_max_M=2.819,
        b_min=0.175,
        b_max=2.288,
        error_norm=1.9,
        error0_norm=1.9,
    )
    base.update(kw)
    return SinhBoundInputs(**base)


def test_sinh_conditions_by_hand() -> None:
    inp = sinh_inputs()
    c = sinh_certificate(inp)
    assert c.eps_max_11 == pytest.approx(math.sqrt(15 * 0.0877) / 2.819)
    D1 = 2.9 * (70.8 + 2.288) ** 2
    D2 = 4 * 15 * (0.672 + 2 * 2.819)
    assert c.D1 == pytest.approx(D1) and c.D2 == pytest.approx(D2)
    assert c.eps0_max_23 == pytest.approx(4 * 15 * (1.25 + 0.175) / (D1 + D2))
    assert c.eps0_max == min(c.eps_max_11, c.eps0_max_23)
    assert c.satisfied and c.eps0 == pytest.approx(c.eps0_max / 2)
    assert c.error_bound_29 == pytest.approx(math.sqrt(600 / 15) * 1.9)
    # (23) is exactly positive definiteness of the Q implied by (20)
    assert c.lambda_min_Q_from_20 > 0
    at_limit = sinh_certificate(sinh_inputs(eps0=c.eps0_max_23 * (1 + 1e-9)))
    assert not at_limit.cond_23 and at_limit.lambda_min_Q_from_20 < 1e-9
    # the printed Q(1,2) = -(eps0/2) k_vu + b_max is indefinite here
    assert c.lambda_min_Q < 0
    bad = sinh_certificate(sinh_inputs(eps0=0.5))
    assert not bad.cond_11 and not bad.cond_23 and not bad.satisfied


def test_sinh_validation() -> None:
    with pytest.raises(ParameterError, match="k_pl must be < k_pu"):
        sinh_inputs(k_pl=700.0)
    with pytest.raises(ParameterError, match="k_vl must be <= k_vu"):
        sinh_inputs(k_vl=80.0)
    with pytest.raises(ParameterError, match="eps0 must be > 0"):
        sinh_inputs(eps0=0.0)


@pytest.mark.slow  # computes the rotradi3 constants from the URDF (~5 s once)
@pytest.mark.parametrize("shape", ["pd", "sinh"])
def test_sinh_designed_gains_rotradi3(shape: str) -> None:
    from controller_fmu.gain_design import design_exponential_gain

    rep = sinh_designed_gains_check(shape)
    a, b = design_exponential_gain(
        (math.pi / 2, math.pi / 4, math.pi / 4), 0.0, (50, 150, 15), (200, 600, 200), 0.8, shape
    )
    np.testing.assert_allclose(rep.a, a)
    np.testing.assert_allclose(rep.b, b)
    # initial torque = 80 % of the limit at the largest error
    f = np.sinh if shape == "sinh" else (lambda x: x)
    torques = np.array(rep.kp_at_initial_error) * f(
        np.array([math.pi / 2, math.pi / 4, math.pi / 4])
    )
    np.testing.assert_allclose(torques, [40, 120, 12], rtol=1e-9)
    c = rep.certificate
    assert c.inputs.k_pl == pytest.approx(min(rep.kp_at_initial_error))
    assert c.inputs.k_vl == 1.25 and c.inputs.k_vu == (70.8 if shape == "pd" else 70.6)
    assert c.satisfied  # some eps0 exists over the design's error range
    assert 0 < c.eps0_max < 0.01
    assert not rep.range_consistent  # (29) exceeds the error range where k_pl holds
    json.dumps(rep.to_dict())
