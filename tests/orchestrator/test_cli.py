"""The vargain command line: exit codes, one-line errors, no tracebacks."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from orchestrator.cli import main


def _run(*args: str, cwd=None) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "orchestrator.cli", *args],
        capture_output=True,
        text=True,
        cwd=cwd,
        timeout=600,
    )


def test_help_everywhere():
    for cmd in ([], ["build"], ["run"], ["list"], ["sweep"], ["export-ssp"], ["bench"]):
        with pytest.raises(SystemExit) as info:
            main([*cmd, "--help"])
        assert info.value.code == 0


def test_list_names_the_experiments(capsys):
    assert main(["list"]) == 0
    out = capsys.readouterr().out
    for name in ("sofpd-vs-pd", "sofpd-table7", "regulation", "circle", "paper"):
        assert name in out


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["run", "sofpd-vs-dp"], "unknown experiment 'sofpd-vs-dp'"),
        (["run", "nowhere/exp.toml"], "experiment file nowhere/exp.toml does not exist"),
        (["build", "plant_puma"], "unknown FMU 'plant_puma'"),
    ],
)
def test_user_mistakes_exit_2_with_one_line(args, message, tmp_path):
    proc = _run(*args, cwd=tmp_path)
    assert proc.returncode == 2, proc.stderr
    assert message in proc.stderr
    assert "Traceback" not in proc.stderr
    assert proc.stderr.strip().startswith("vargain: error:")


def test_bad_experiment_key_exits_2(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text('name = "x"\nrobot = "cicese2"\nstop_tme = 2.0\n')
    proc = _run("run", str(bad), cwd=tmp_path)
    assert proc.returncode == 2
    assert "unknown key(s) 'stop_tme'" in proc.stderr and "Traceback" not in proc.stderr


def test_bound_json(capsys):
    assert main(["bound", "sofpd", "--paper-constants", "--alpha", "5.81e-4", "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    text = json.dumps(data)
    for key in ("alpha_1", "alpha_2", "k1", "k2", "k3", "mu", "ultimate_bound", "feasible"):
        assert key in text


def test_bound_sofpd_of_an_experiments_run(capsys):
    argv = ["bound", "sofpd", "--experiment", "sofpd-table7", "--run", "sofpd_t7"]
    assert main([*argv, "--paper-constants"]) == 0
    out = capsys.readouterr().out
    assert out.startswith("## Stability certificates")
    assert "### `sofpd_t7`: SOF-PD, Proposition 3.1 (seed 000)" in out
    assert "k_p in [150, 3500] N m/rad" in out and "(28) mu < sqrt(k1/k2) r" in out
    assert main(["bound", "sofpd", "--experiment", "nope"]) == 2
    assert "unknown experiment 'nope'" in capsys.readouterr().err


@pytest.mark.fmu
def test_run_writes_results(tmp_path, fmu_dir):
    out = tmp_path / "res"
    code = main(
        [
            "run",
            "sofpd-vs-pd",
            "--out",
            str(out),
            "--fmus",
            str(fmu_dir),
            "--stop-time",
            "0.5",
            "--quiet",
            "--no-plots",
        ]
    )
    assert code == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["stop_time"] == 0.5 and set(summary["runs"]) == {"sofpd", "pd", "pd_at_bounds"}
    assert (out / "sofpd.csv").is_file()


@pytest.mark.fmu
def test_run_into_unwritable_folder_is_a_clear_error(tmp_path, fmu_dir, capsys):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    code = main(
        [
            "run",
            "sofpd-vs-pd",
            "--out",
            str(blocker / "sub"),
            "--fmus",
            str(fmu_dir),
            "--stop-time",
            "0.1",
            "--quiet",
        ]
    )
    assert code == 2
    assert "vargain: error:" in capsys.readouterr().err


def _variant(tmp_path, mutate):
    import tomli_w

    from orchestrator.studies.experiments import experiment_to_dict, load_experiment

    data = experiment_to_dict(load_experiment("sofpd-vs-pd"))
    data["stop_time"] = 0.05
    data["metrics"]["windows"] = {}
    data["claims"] = []
    mutate(data, tmp_path)
    path = tmp_path / "variant.toml"
    path.write_text(tomli_w.dumps(data))
    return path


def _junk_fmu(d, tmp_path):
    junk = tmp_path / "junk.fmu"
    junk.write_text("not an archive")
    d["plant"]["fmu"] = str(junk)


@pytest.mark.fmu
@pytest.mark.parametrize(
    ("mutate", "code", "message"),
    [
        (lambda d, p: d["controllers"][0].update(fmu="sofpd9"), 2, "unknown FMU 'sofpd9'"),
        (lambda d, p: d["plant"].update(fmu=str(p / "missing.fmu")), 2, "does not exist"),
        (_junk_fmu, 2, "is not an FMU (not a zip archive)"),
        (
            lambda d, p: d.update(connections=["plant.q[*] -> controller.dq[*]"]),
            2,
            "unit mismatch rad -> rad/s",
        ),
        (
            lambda d, p: d["controllers"][0].update(parameters={"k_pl": 1200.0, "k_pu": 1100.0}),
            1,
            "k_pl must be < k_pu; got k_pl=1200, k_pu=1100",
        ),
        (
            lambda d, p: d["plant"].update(parameters={"payload": -1.0}),
            1,
            "payload must be >= 0; got payload=-1",
        ),
        (
            lambda d, p: d["controllers"][0].update(parameters={"k_nope": 1.0}),
            2,
            "unknown parameter 'k_nope'",
        ),
    ],
)
def test_bad_experiment_inputs_on_the_cli(tmp_path, fmu_dir, mutate, code, message):
    path = _variant(tmp_path, mutate)
    proc = _run(
        "run",
        str(path),
        "--fmus",
        str(fmu_dir),
        "--out",
        str(tmp_path / "out"),
        "--quiet",
        "--no-plots",
        cwd=tmp_path,
    )
    assert proc.returncode == code, proc.stderr
    assert message in proc.stderr, proc.stderr
    assert "Traceback" not in proc.stderr
