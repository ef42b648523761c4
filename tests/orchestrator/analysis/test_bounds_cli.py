"""Tests of the ``vargain bound`` entry points, called with argv lists."""

from __future__ import annotations

import json

import pytest

from orchestrator.analysis.bounds_cli import bound_sinh_main, bound_sofpd_main


def run_json(capsys, argv: list[str], main=bound_sofpd_main) -> dict:
    assert main(argv + ["--json"]) == 0
    return json.loads(capsys.readouterr().out)


def test_sofpd_evaluate_paper_alpha(capsys) -> None:
    d = run_json(capsys, ["--paper-constants", "--alpha", "5.871e-4"])
    c = d["certificate"]
    assert d["mode"] == "evaluate" and d["constants"] == "paper"
    assert c["alpha_2"] == pytest.approx(5.87180e-4, rel=1e-5)
    assert c["feasible"] is False and c["ultimate_bound"] == pytest.approx(3.25798e6, rel=1e-5)
    for key in ["alpha_1", "k1", "k2", "k3", "d1", "d2", "b", "mu", "P1", "P2", "Q"]:
        assert key in c


def test_sofpd_search_default(capsys) -> None:
    d = run_json(capsys, [])
    assert d["mode"] == "search"
    assert d["certificate"]["feasible"] is True
    assert d["certificate"]["ultimate_bound"] == pytest.approx(49898.1, rel=1e-5)
    assert len(d["feasible_alpha_intervals"]) == 1


def test_sofpd_robot_and_r_search(capsys) -> None:
    d = run_json(capsys, ["--robot", "cicese2", "--r-search"])
    assert d["constants"] == "computed:cicese2"
    assert d["inputs"]["lambda_min_M"] == pytest.approx(0.08775, abs=1e-5)
    assert d["tuning"]["feasible_any"] is True


def test_sofpd_table_and_plot(capsys, tmp_path) -> None:
    png = tmp_path / "p.png"
    assert bound_sofpd_main(["--alpha", "5.81e-4", "--plot", str(png)]) == 0
    out = capsys.readouterr().out
    assert "ultimate bound (29)" in out and "feasible" in out and png.exists()


@pytest.mark.parametrize(
    ("argv", "msg"),
    [
        (["--kpl", "1200"], "k_pl must be < k_pu; got k_pl=1200, k_pu=1100"),
        (["--epsilon", "1.5"], "epsilon must be in (0, 1)"),
        (["--r", "-1"], "r must be > 0"),
        (["--alpha", "0"], "alpha must be > 0"),
        (["--kpl", "abc"], "invalid float value"),
        (["--robot", "puma"], "robot must be one of"),
        (["--robot", "cicese2", "--paper-constants"], "not allowed with"),
    ],
)
def test_sofpd_bad_input(capsys, argv: list[str], msg: str) -> None:
    assert bound_sofpd_main(argv) == 2
    err = capsys.readouterr().err
    assert msg in err and err.count("\n") == 1 and "Traceback" not in err


@pytest.mark.slow  # rotradi3 constants from the URDF
def test_sinh_json_and_table(capsys) -> None:
    d = run_json(capsys, ["--shape", "pd"], main=bound_sinh_main)
    assert d["shape"] == "pd" and d["certificate"]["satisfied"] is True
    assert d["certificate"]["inputs"]["k_vu"] == 70.8
    assert bound_sinh_main([]) == 0
    assert "(23) holds" in capsys.readouterr().out
    d = run_json(capsys, ["--eps0", "0.5"], main=bound_sinh_main)
    assert d["certificate"]["satisfied"] is False


def test_sinh_bad_input(capsys) -> None:
    assert bound_sinh_main(["--shape", "tanh"]) == 2
    assert "invalid choice" in capsys.readouterr().err
    assert bound_sinh_main(["--fraction", "1.5"]) == 2
    assert "fraction" in capsys.readouterr().err
