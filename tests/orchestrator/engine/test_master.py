"""The fmpy master on built FMUs: stepping semantics against closed forms,
system checks, bad input, faults and determinism."""

from __future__ import annotations

import dataclasses
import shutil
import zipfile
from pathlib import Path

import numpy as np
import pytest

from orchestrator.engine.master import (
    Component,
    Connection,
    System,
    SystemSpec,
    connections_from,
    simulate,
)
from vargain.errors import ConfigurationError, SimulationError

pytestmark = pytest.mark.fmu

FIXTURES = Path(__file__).parent / "fixtures"
K = 20.0  # proportional gain of the test loop, N m/rad (here: 1/s for the integrator)
R = 0.5  # set-point, rad
X0 = -0.2  # initial state, rad
H = 0.0025


@pytest.fixture(scope="module")
def integrator_fmu(tmp_path_factory) -> Path:
    from pythonfmu.builder import FmuBuilder

    import vargain

    out = tmp_path_factory.mktemp("integrator")
    script_dir = out / "src"
    script_dir.mkdir()
    shutil.copy(FIXTURES / "integrator_plant.py", script_dir / "vargain_test_integrator.py")
    path = FmuBuilder.build_FMU(
        script_dir / "vargain_test_integrator.py",
        dest=out,
        project_files=[Path(vargain.__file__).parent],
    )
    return Path(path)


@pytest.fixture(scope="module")
def fmus(request) -> Path:
    return request.getfixturevalue("fmu_dir")


def _loop_spec(integrator: Path, fmus: Path, mode: str) -> SystemSpec:
    """Integrator plant + PD controller (Kv = 0, measured velocity) + set-point."""
    conns = connections_from(
        [
            "reference.qd[1] -> controller.qd[1]",
            "plant.q[1] -> controller.q[1]",
            "plant.dq[1] -> controller.dq[1]",
            "controller.tau[1] -> plant.tau[1]",
        ]
    )
    return SystemSpec(
        components=(
            Component("reference", fmus / "reference_setpoint2.fmu", {"setpoint[1]": R}),
            Component("plant", integrator, {"x0": X0}),
            Component(
                "controller",
                fmus / "pd2.fmu",
                {"Kp[1]": K, "Kv[1]": 0.0, "velocity_source": "measured"},
            ),
        ),
        connections=conns,
        step_size=H,
        mode=mode,
    )


def test_sampled_mode_matches_closed_form(integrator_fmu, fmus):
    """Sampled: tau_k = K (r - x_k) acts over [t_k, t_k+h): x_k = r - (1 - hK)^k (r - x0)."""
    res = simulate(_loop_spec(integrator_fmu, fmus, "sampled"), stop_time=0.5)
    k = np.arange(len(res.time))
    expected = R - (1 - H * K) ** k * (R - X0)
    np.testing.assert_allclose(res["plant.q[1]"], expected, rtol=0, atol=1e-12)
    np.testing.assert_allclose(res["controller.tau[1]"], K * (R - expected), atol=1e-11)


def test_jacobi_mode_has_one_sample_delay(integrator_fmu, fmus):
    """Jacobi: the plant steps with the torque computed from x_{k-1}:
    x_1 = x_0 (the controller's output at t_0 is its start value, 0), then
    x_{k+1} = x_k + hK (r - x_{k-1})."""
    res = simulate(_loop_spec(integrator_fmu, fmus, "jacobi"), stop_time=0.5)
    n = len(res.time)
    x = np.empty(n)
    x[0] = X0
    x[1] = X0
    for j in range(1, n - 1):
        x[j + 1] = x[j] + H * K * (R - x[j - 1])
    np.testing.assert_allclose(res["plant.q[1]"], x, rtol=0, atol=1e-12)
    # and it differs from the sampled loop (the delay is real)
    sampled = simulate(_loop_spec(integrator_fmu, fmus, "sampled"), stop_time=0.5)
    assert np.max(np.abs(sampled["plant.q[1]"] - res["plant.q[1]"])) > 1e-3


def test_rerun_is_bit_identical(integrator_fmu, fmus):
    spec = _loop_spec(integrator_fmu, fmus, "sampled")
    with System(spec) as system:
        a = system.run(0.25)
        b = system.run(0.25)  # reuse: fmi2Reset between runs
    c = simulate(spec, 0.25)
    assert np.array_equal(a.values, b.values)
    assert np.array_equal(a.values, c.values)


def test_result_has_names_units_and_time(integrator_fmu, fmus):
    res = simulate(_loop_spec(integrator_fmu, fmus, "sampled"), stop_time=0.1)
    assert res.time[0] == 0.0 and abs(res.time[-1] - 0.1) < 1e-12
    assert len(res.time) == 41
    assert res.unit_of("plant.q[1]") == "rad"
    assert res.unit_of("controller.tau[1]") == "N.m"
    assert res.completed and res.error is None


# ---------------------------------------------------------------- system checks
def _spec_with(fmus: Path, integrator: Path, connections: list[str], **kw) -> SystemSpec:
    base = _loop_spec(integrator, fmus, "sampled")
    return SystemSpec(components=base.components, connections=connections_from(connections), **kw)


def test_every_problem_is_reported_at_once(integrator_fmu, fmus):
    spec = _spec_with(
        fmus,
        integrator_fmu,
        [
            "reference.qd[1] -> controller.nosuch[1]",  # unknown variable
            "plant.q[1] -> reference.qd[2]",  # destination is an output
            "plant.q[1] -> controller.tau[1]",  # destination is an output
            "reference.qd[1] -> controller.qd[2]",
            "plant.q[1] -> controller.qd[2]",  # driven twice
            "reference.qd[1] -> controller.dq[1]",  # unit mismatch rad -> rad/s
            "ghost.x -> controller.q[1]",  # unknown component
        ],
    )
    with pytest.raises(ConfigurationError) as info:
        System(spec)
    msg = str(info.value)
    assert "controller has no variable 'nosuch[1]'" in msg
    assert "reference.qd[2] is output, a connection destination must be an input" in msg
    assert "controller.tau[1] is output" in msg
    assert "input controller.qd[2] is driven twice" in msg
    assert "unit mismatch rad -> rad/s" in msg
    assert "unknown component 'ghost'" in msg


def test_algebraic_loop_is_detected():
    """Two feedthrough components feeding each other form a loop; a plant in
    between (no feedthrough) breaks it."""
    from types import SimpleNamespace

    from orchestrator.engine.master import find_algebraic_loop

    ft = {"y": {"u"}}
    fmus = {
        "a": SimpleNamespace(feedthrough=ft),
        "b": SimpleNamespace(feedthrough=ft),
        "p": SimpleNamespace(feedthrough={"y": set()}),
    }
    loop = SystemSpec((), connections_from(["a.y -> b.u", "b.y -> a.u"]))
    found = find_algebraic_loop(loop, fmus)
    assert found[0] == found[-1] and {"a.u", "a.y", "b.u", "b.y"} <= set(found)
    broken = SystemSpec((), connections_from(["a.y -> p.u", "p.y -> b.u", "b.y -> a.u"]))
    assert find_algebraic_loop(broken, fmus) == []


def test_unknown_parameter_and_bad_mode(integrator_fmu, fmus):
    base = _loop_spec(integrator_fmu, fmus, "sampled")
    comps = (
        base.components[0],
        base.components[1],
        Component("controller", fmus / "pd2.fmu", {"k_nope": 1.0}),
    )
    with pytest.raises(ConfigurationError) as info:
        System(SystemSpec(comps, base.connections, mode="gauss"))
    assert "unknown parameter 'k_nope'" in str(info.value)
    assert "mode must be one of sampled, jacobi; got mode='gauss'" in str(info.value)


def test_connection_syntax_error():
    with pytest.raises(ConfigurationError, match="component.variable -> component.variable"):
        Connection.parse("plant.q[1] => controller.q[1]")


def test_missing_corrupt_and_non_fmu_files(tmp_path, integrator_fmu, fmus):
    base = _loop_spec(integrator_fmu, fmus, "sampled")
    missing = tmp_path / "missing.fmu"
    text = tmp_path / "text.fmu"
    text.write_text("not a zip")
    truncated = tmp_path / "truncated.fmu"
    truncated.write_bytes((fmus / "pd2.fmu").read_bytes()[:5000])
    nomd = tmp_path / "nomd.fmu"
    with zipfile.ZipFile(nomd, "w") as zf:
        zf.writestr("hello.txt", "hi")
    for path, expected in (
        (missing, "does not exist"),
        (text, "is not an FMU (not a zip archive)"),
        (truncated, "not an FMU"),
        (nomd, "has no modelDescription.xml"),
    ):
        comps = (base.components[0], base.components[1], Component("controller", path))
        with pytest.raises(ConfigurationError, match="component controller: ") as info:
            System(SystemSpec(comps, base.connections))
        assert expected in str(info.value), str(info.value)


def test_guid_mismatch(integrator_fmu, fmus):
    base = _loop_spec(integrator_fmu, fmus, "sampled")
    comps = (
        base.components[0],
        base.components[1],
        Component("controller", fmus / "pd2.fmu", {}, guid="00000000-dead-beef"),
    )
    with pytest.raises(ConfigurationError, match="GUID mismatch: expected 00000000-dead-beef"):
        System(SystemSpec(comps, base.connections))


# ---------------------------------------------------------------- faults
def test_initialization_error_names_component_and_parameter(fmus):
    spec = SystemSpec(
        components=(
            Component("controller", fmus / "sofpd2.fmu", {"k_pl": 1200.0, "k_pu": 1100.0}),
        ),
        connections=(),
    )
    with System(spec) as system:
        with pytest.raises(SimulationError) as info:
            system.run(0.1)
    assert info.value.component == "controller"
    assert "k_pl must be < k_pu; got k_pl=1200, k_pu=1100" in str(info.value)


def test_diverging_loop_stops_with_partial_results(integrator_fmu, fmus):
    """An unstable gain (hK > 2) makes x_k grow like (1 - hK)^k: caught before overflow."""
    spec = _loop_spec(integrator_fmu, fmus, "sampled")
    comps = (
        spec.components[0],
        spec.components[1],
        Component(
            "controller",
            fmus / "pd2.fmu",
            {"Kp[1]": 1000.0, "Kv[1]": 0.0, "velocity_source": "measured"},
        ),
    )
    with System(SystemSpec(comps, spec.connections, divergence_limit=1e6)) as system:
        res = system.run(10.0)
        assert not res.completed
        assert "diverged" in res.error and "t=" in res.error
        assert len(res.time) > 5 and np.all(np.isfinite(res.values))
        # the same system still runs afterwards
        ok = system.run(0.05, parameters={"controller": {"Kp[1]": K}})
        assert ok.completed


def test_python_exception_inside_an_fmu_stops_the_run_with_a_diagnosis(integrator_fmu, fmus):
    """A Python exception inside the plant FMU becomes an fmi2Discard with a log
    message; the run stops naming component, call, time and the FMU's message,
    keeps the samples before the fault, and the same system runs again."""
    spec = _loop_spec(integrator_fmu, fmus, "sampled")
    with System(spec) as system:
        res = system.run(1.0, parameters={"plant": {"fail_at": 0.25}})
        assert not res.completed
        assert "plant: fmi2DoStep failed (discard) at t=0.25 s" in res.error
        assert "injected fault at t=0.25" in res.error
        # every sample transferred before the failing doStep is kept, t = 0 ... 0.25 s
        assert len(res.time) == 101 and res.time[-1] == pytest.approx(0.25)
        k = np.arange(len(res.time))
        np.testing.assert_allclose(res["plant.q[1]"], R - (1 - H * K) ** k * (R - X0), atol=1e-12)
        again = system.run(0.1)
        assert again.completed and len(again.time) == 41


def test_record_every_decimates_the_traces_not_the_simulation(integrator_fmu, fmus):
    spec = _loop_spec(integrator_fmu, fmus, "sampled")
    with System(spec) as system:
        full = system.run(0.5)
        every = system.run(0.5, record_every=7)
        with pytest.raises(ConfigurationError, match="record_every must be an integer >= 1"):
            system.run(0.5, record_every=0)
    rows = list(range(0, 201, 7)) + [200]  # every 7th point and the last one
    np.testing.assert_array_equal(every.time, full.time[rows])
    np.testing.assert_array_equal(every.values, full.values[rows])


@pytest.mark.fmu
def test_divergence_limit_is_max_abs_not_the_sum_of_squares(fmu_dir):
    """The loop's quick check (sum of squares <= limit^2) only ever passes rows that the
    exact one (max |x| <= limit) passes: a run whose every signal stays below the limit
    while the sum of squares exceeds limit^2 completes, and the first row above it stops."""
    from orchestrator.studies.experiments import load_experiment
    from orchestrator.studies.runs import system_spec

    spec = system_spec(load_experiment("sofpd-vs-pd"), "sofpd", fmu_dir)
    with System(spec) as system:
        free = system.run(0.5)
    peak = float(np.max(np.abs(free.values)))
    assert np.max(np.sum(free.values**2, axis=1)) > (peak * (1 + 1e-9)) ** 2  # both paths run
    for limit, completed in ((peak * (1 + 1e-9), True), (peak * (1 - 1e-9), False)):
        with System(dataclasses.replace(spec, divergence_limit=limit)) as system:
            res = system.run(0.5)
        assert res.completed is completed, res.error
        if not completed:
            first = int(np.argmax(np.max(np.abs(free.values), axis=1) > limit))
            assert len(res.time) == first + 1 and "diverged" in res.error
            np.testing.assert_array_equal(res.values, free.values[: first + 1])
