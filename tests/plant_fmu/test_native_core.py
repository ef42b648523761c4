"""The compiled plant core (``plant_fmu/native/plant_core.cpp``) against the Python path.

:class:`plant_fmu.plant.PlantCore` runs the compiled core when its library exists;
the Python path is its oracle.  The module fixture compiles the core into the
cache of the source tree (:func:`orchestrator.fmu_build.native.cached_core`, as
``vargain build`` does; a few minutes the first time, then cached by the
source's digest) and skips where that is impossible (no C++ compiler, no Eigen
headers: ``pip install cmeel-eigen``).

Checked bit for bit (``numpy.array_equal``, so the max difference is 0.0):
pinocchio's ``aba``, ``crba`` and ``nonLinearEffects`` in C++ against the Python
binding on random states, and ``PlantCore.step`` over long random torque
sequences that make joints stick, break away, stop inside a step and reverse.
"""

from __future__ import annotations

import os
import subprocess
import sys
import zlib
from fractions import Fraction
from pathlib import Path

import numpy as np
import pytest

from plant_fmu import native_core
from plant_fmu.plant import PlantCore, PlantParams
from vargain import native as runtime
from vargain.errors import ParameterError

H = 0.0025


@pytest.fixture(scope="module")
def compiled() -> Path:
    """The library of the current plant_core.cpp, compiled into the cache if needed."""
    if not runtime.enabled():
        pytest.skip("VARGAIN_NATIVE=0")
    from orchestrator.fmu_build import native as build_native

    try:
        lib = build_native.cached_core(native_core.SOURCE)
    except build_native.CoreUnavailableError as exc:
        pytest.skip(f"compiled plant core unavailable here: {exc}")
    native_core.library.cache_clear()
    assert native_core.library() is not None
    return lib


def _pair(**kw: object) -> tuple[PlantCore, PlantCore]:
    """The same plant twice: compiled, and forced onto the Python path."""
    params = PlantParams(**kw)  # type: ignore[arg-type]
    fast, ref = PlantCore(params), PlantCore(params)
    assert fast._native is not None
    ref._native = None
    return fast, ref


def test_pinocchio_in_cpp_equals_the_binding(compiled: Path) -> None:
    """aba, crba (upper triangle) and nle: identical on 5000 random states per model."""
    rng = np.random.default_rng(17)
    for robot, payload in (
        ("cicese2", 0.0),
        ("cicese2", 2.0),
        ("rotradi3", 0.0),
        ("rotradi3", 1.0),
    ):
        core = PlantCore(PlantParams(robot=robot, payload=payload))
        nat, model = core._native, core.robot
        assert nat is not None
        n = core.n
        for _ in range(5000):
            q = rng.uniform(-4.0, 4.0, n)
            v = rng.uniform(-12.0, 12.0, n) * rng.integers(0, 2, n)  # some exact zeros
            tau = rng.uniform(-200.0, 200.0, n)
            assert np.array_equal(nat.aba(q, v, tau), model.forward_dynamics(q, v, tau))
            assert np.array_equal(np.triu(nat.crba(q)), np.triu(model.mass_matrix(q)))
            assert np.array_equal(nat.nle(q, v), model.nonlinear_effects(q, v))


def _torques(rng: np.random.Generator, core: PlantCore, steps: int):
    """Piecewise-constant torques around gravity compensation: below, near and above
    the Coulomb levels (sticking, break-away), large ones (fast motion, saturation),
    and sign flips (stops inside a step, reversal)."""
    fc, tmax = core._fc, core._tau_max
    left = 0
    for _ in range(steps):
        if left == 0:
            left = int(rng.integers(1, 250))
            kind = int(rng.integers(0, 5))
            scale = (0.5, 1.1, 3.0, 0.0, 1.0)[kind]
            u = rng.uniform(-1.0, 1.0, core.n) * (scale * fc + (kind == 2) * 0.4 * tmax)
            if kind == 4:  # beyond the actuator limits: the clip
                u = rng.choice([-1.5, 1.5], core.n) * tmax
        left -= 1
        yield core.robot.gravity(core.q) + u if kind != 3 else u


@pytest.mark.parametrize(
    "kw",
    [
        {"robot": "cicese2"},
        {"robot": "rotradi3"},
        {"robot": "cicese2", "substeps": 4, "payload": 1.5},
        {"robot": "rotradi3", "substeps": 3, "friction_scale": 2.0},
        {"robot": "rotradi3", "saturation": False, "payload": 0.5},
        {"robot": "cicese2", "friction": False},
        {"robot": "rotradi3", "friction_scale": 0.0},
    ],
    ids=lambda kw: "-".join(f"{k}={v}" for k, v in kw.items()),
)
def test_step_is_bit_identical_to_the_python_path(compiled: Path, kw: dict) -> None:
    """12,000 steps (30 s) of random torques: every q, q', applied torque identical."""
    fast, ref = _pair(**kw)
    rng = np.random.default_rng(zlib.crc32(repr(sorted(kw.items())).encode()))
    events = {"stuck": 0, "release": 0, "stop": 0, "reversal": 0}
    prev_dq = ref.dq.copy()
    for k, tau in enumerate(_torques(rng, ref, 12_000)):
        fast.step(tau, H)
        ref.step(tau, H)
        assert np.array_equal(fast.q, ref.q), (k, fast.q - ref.q)
        assert np.array_equal(fast.dq, ref.dq), (k, fast.dq - ref.dq)
        assert np.array_equal(fast.tau_applied, ref.tau_applied), k
        assert np.array_equal(fast.stuck, ref.stuck), k
        dq = ref.dq
        events["stuck"] += int(np.sum(dq == 0.0))
        events["release"] += int(np.sum((prev_dq == 0.0) & (dq != 0.0)))
        events["stop"] += int(np.sum((prev_dq != 0.0) & (dq == 0.0)))
        events["reversal"] += int(np.sum(prev_dq * dq < 0.0))
        prev_dq = dq.copy()
    assert fast.t == ref.t
    if ref._coulomb:
        assert min(events.values()) > 10, events


def test_reset_set_state_and_the_held_shortcut(compiled: Path) -> None:
    """Held at rest under a constant torque, reset, set_state: still identical."""
    fast, ref = _pair(robot="rotradi3")
    g = ref.robot.gravity(ref.q)
    for tau in [g + 0.3 * ref._fc] * 50 + [g + 3.0 * ref._fc] * 40 + [g] * 200:
        fast.step(tau, H)
        ref.step(tau, H)
        assert np.array_equal(fast.q, ref.q) and np.array_equal(fast.dq, ref.dq)
    assert ref._held_at is not None  # the shortcut was taken
    for core in (fast, ref):
        core.reset()
        core.set_state([0.1, 0.4, -0.2], [0.0, 0.5, 0.0])
    for tau in [g * 0.9] * 100:
        fast.step(tau, H)
        ref.step(tau, H)
        assert np.array_equal(fast.q, ref.q) and np.array_equal(fast.dq, ref.dq)


def test_inputs_are_checked_as_on_the_python_path(compiled: Path) -> None:
    fast, _ = _pair(robot="cicese2")
    for tau in ([np.nan, 0.0], np.array([0.0, np.inf]), [1.0, 2.0, 3.0]):
        with pytest.raises(ParameterError, match="tau"):
            fast.step(tau, H)
    with pytest.raises(ParameterError, match="h"):
        fast.step(np.zeros(2), 0.0)
    assert fast.t == 0.0 and not fast.q.any()
    fast.step([1, 2], 1)  # ints: converted as on the Python path
    assert fast.t == 1.0


def test_step_returns_new_arrays(compiled: Path) -> None:
    fast, _ = _pair(robot="cicese2")
    q, dq, ta = fast.q, fast.dq, fast.tau_applied
    fast.step(np.array([30.0, 5.0]), H)
    assert fast.q is not q and fast.dq is not dq and fast.tau_applied is not ta
    q1 = fast.q.copy()
    fast.step(np.array([30.0, 5.0]), H)
    assert np.array_equal(q1, q1) and not np.array_equal(fast.q, q1)


def test_vargain_native_0_selects_the_python_path(compiled: Path) -> None:
    code = "from plant_fmu.plant import PlantCore; print(PlantCore()._native is None)"
    env = dict(os.environ, VARGAIN_NATIVE="0")
    out = subprocess.run(
        [sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True
    )
    assert out.stdout.strip() == "True"
    env["VARGAIN_NATIVE"] = "1"
    out = subprocess.run(
        [sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True
    )
    assert out.stdout.strip() == "False"


def test_a_library_of_other_sources_is_never_loaded(tmp_path: Path, monkeypatch) -> None:
    """The library name carries the source's digest: an edited source finds nothing."""
    monkeypatch.setenv(runtime.ENV_CACHE, str(tmp_path / "cache"))
    src = tmp_path / "native" / "core.c"
    src.parent.mkdir()
    src.write_text("int f(void) { return 1; }\n")
    old = runtime.library_name(src)
    (src.parent / old).write_bytes(b"not a library")
    assert runtime.find_library(src) == src.parent / old
    assert runtime.load_library(src) is None  # present but not loadable: None, no error
    src.write_text("int f(void) { return 2; }\n")
    assert runtime.library_name(src) != old
    assert runtime.find_library(src) is None
    runtime.declaration_path(src).write_text('std = "c11"\n')  # the declaration counts too
    assert runtime.library_name(src) != old


_CLOSED_LOOP = r"""
import sys
from pathlib import Path
import numpy as np
from orchestrator.studies.experiments import load_experiment
from orchestrator.studies.runs import system_spec
from orchestrator.engine.master import simulate
from plant_fmu import native_core
out = {}
for exp_name, run in (("sofpd-vs-pd", "sofpd"), ("sofpd-vs-pd", "pd"), ("regulation", "sinhv")):
    r = simulate(system_spec(load_experiment(exp_name), run, Path(sys.argv[1])), stop_time=4.0)
    assert r.completed, r.error
    out[f"{exp_name}/{run}"] = r.values
    out[f"{exp_name}/{run}/names"] = np.array(r.names)
np.savez(sys.argv[2], **out)
print("native", native_core.library() is not None)
"""


@pytest.mark.fmu
@pytest.mark.slow
def test_closed_loop_traces_on_built_fmus_are_identical(
    compiled: Path, fmu_dir: Path, tmp_path: Path
) -> None:
    """sofpd-vs-pd (SOF-PD, PD) and regulation (SINHv) through the master, 4 s each,
    with ``VARGAIN_NATIVE=0`` and with the compiled core: every recorded signal equal."""
    traces = {}
    for switch in ("0", "1"):
        path = tmp_path / f"native{switch}.npz"
        env = dict(os.environ, VARGAIN_NATIVE=switch)
        p = subprocess.run(
            [sys.executable, "-c", _CLOSED_LOOP, str(fmu_dir), str(path)],
            env=env,
            capture_output=True,
            text=True,
            timeout=600,
            check=False,
        )
        assert p.returncode == 0, p.stderr
        assert p.stdout.strip().endswith("native " + ("True" if switch == "1" else "False"))
        traces[switch] = np.load(path)
    for key in traces["0"].files:
        assert np.array_equal(traces["0"][key], traces["1"][key]), key


def _fma(a: float, b: float, c: float) -> float:
    """Correctly rounded a * b + c (math.fma is Python >= 3.13)."""
    return float(Fraction(a) * Fraction(b) + Fraction(c))


def test_numpy_matvec_rounds_as_the_core_assumes() -> None:
    """The Python path's holding torques use numpy's ``M @ a`` (OpenBLAS dgemv); the
    core reproduces its operation order on x86-64 with FMA (``Plant::mat_vec``).  If
    this fails, numpy rounds differently on this machine: a release decision of the
    compiled core could then differ from the Python path's when a holding torque is
    within an ulp of its Coulomb level (the state arithmetic is unaffected)."""
    rng = np.random.default_rng(3)
    for n in (2, 3):
        for _ in range(1500):
            a = rng.standard_normal((n, n))
            M = np.ascontiguousarray(a @ a.T)
            x = rng.standard_normal(n)
            if rng.integers(2):
                x[rng.integers(n)] = 0.0  # a stuck joint's zero acceleration
            y = M @ x
            for i in range(n):
                m = M[i].tolist()
                xs = x.tolist()
                want = _fma(m[0], xs[0], m[1] * xs[1])
                if n == 3:
                    want = _fma(m[2], xs[2], want)
                assert y[i] == want, (n, M, x)
