"""The compiled plant core (``plant_fmu/native/plant_core.cpp``) back to back with the Python path.

:class:`plant_fmu.plant.PlantCore` runs the compiled core when its library exists;
the Python path (``VARGAIN_NATIVE=0``) is its oracle.  The module fixture compiles
the core into the cache of the source tree (:func:`orchestrator.fmu_build.native.cached_core`,
as ``vargain build`` does; about a minute the first time, then cached by the
source's digest) and skips where that is impossible (no C++ compiler, no Eigen
headers: ``pip install cmeel-eigen``).

Tolerances (issue 21): per step from identical states, q within 1e-12 rad, q'
within 1e-9 rad/s and the applied torque within 1e-9 N m, on every path of the
step (smooth, all sliding, sticking, break-away, stops inside a step, reversals);
where a stick–slip decision flips on one rounding, a test shows the flip and
bounds what follows.
"""

from __future__ import annotations

import ctypes
import os
import subprocess
import sys
import zlib
from pathlib import Path

import numpy as np
import pytest

from plant_fmu import native_core
from plant_fmu.plant import PlantCore, PlantParams
from vargain import native as runtime
from vargain.errors import ParameterError, SimulationError

H = 0.0025
TOL_Q = 1e-12  # rad
TOL_DQ = 1e-9  # rad/s
TOL_TAU = 1e-9  # N m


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
    """The same plant twice: compiled, and on the Python path."""
    params = PlantParams(**kw)  # type: ignore[arg-type]
    fast, ref = PlantCore(params), PlantCore(params)
    assert fast._native is not None
    ref._native = None
    return fast, ref


def test_pinocchio_in_cpp_matches_the_binding(compiled: Path) -> None:
    """aba, crba and nle of the core's own model (payload added in C++) against the
    Python binding's on 3000 random states per model."""
    rng = np.random.default_rng(17)
    worst = 0.0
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
        for _ in range(3000):
            q = rng.uniform(-4.0, 4.0, n)
            v = rng.uniform(-12.0, 12.0, n) * rng.integers(0, 2, n)  # some exact zeros
            tau = rng.uniform(-200.0, 200.0, n)
            for got, want in (
                (nat.aba(q, v, tau), model.forward_dynamics(q, v, tau)),
                (nat.crba(q), model.mass_matrix(q)),
                (nat.nle(q, v), model.nonlinear_effects(q, v)),
            ):
                err = float(np.max(np.abs(got - want) / (1.0 + np.abs(want))))
                worst = max(worst, err)
    assert worst <= 1e-13, worst


def _torques(rng: np.random.Generator, core: PlantCore, steps: int):
    """Piecewise-constant torques around gravity compensation: below, near and above
    the Coulomb levels (sticking, break-away), large ones (fast motion, saturation),
    and sign flips (stops inside a step, reversal)."""
    fc, tmax = core._fc, core._tau_max
    left = 0
    for _ in range(steps):
        if left == 0:
            left = int(rng.integers(20, 80))
            kind = int(rng.choice(5, p=[0.3, 0.25, 0.15, 0.1, 0.2]))
            scale = (0.5, 1.1, 3.0, 0.0, 1.0)[kind]
            u = rng.uniform(-1.0, 1.0, core.n) * (scale * fc + (kind == 2) * 0.4 * tmax)
            if kind == 4:  # beyond the actuator limits: the clip
                u = rng.choice([-1.5, 1.5], core.n) * tmax
        left -= 1
        yield core.robot.gravity(core.q) + u if kind != 3 else u


def _events(before: np.ndarray, after: np.ndarray, h_stop: bool) -> set[str]:
    out = set()
    if np.all(after != 0.0) and np.all(before != 0.0) and not np.any(before * after < 0.0):
        out.add("sliding")
    if np.any((before == 0.0) & (after == 0.0)):
        out.add("stuck")
    if np.any((before == 0.0) & (after != 0.0)):
        out.add("break-away")
    if np.any((before != 0.0) & (after == 0.0)) and h_stop:
        out.add("stop")
    if np.any(before * after < 0.0):
        out.add("reversal")
    return out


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
def test_each_step_from_identical_states_agrees(compiled: Path, kw: dict) -> None:
    """4000 steps (10 s) of random torques along the Python path's trajectory: from
    each of its states both paths take one step; every path of the step is met."""
    fast, ref = _pair(**kw)
    rng = np.random.default_rng(zlib.crc32(repr(sorted(kw.items())).encode()))
    seen: dict[str, int] = {}
    flips = 0
    for k, tau in enumerate(_torques(rng, ref, 4000)):
        fast.set_state(ref.q, ref.dq)
        fast._held_at = ref._held_at  # not used by the compiled path; kept in step
        before = ref.dq.copy()
        fast.step(tau, H)
        ref.step(tau, H)
        if not np.array_equal(fast.dq == 0.0, ref.dq == 0.0):
            # a stick-slip decision differs (one rounding): bounded below, then the
            # next step starts both from the Python state again
            flips += 1
            assert np.max(np.abs(fast.q - ref.q)) <= TOL_Q, k
            assert np.max(np.abs(fast.dq - ref.dq)) <= 1e-6, k
            continue
        assert np.max(np.abs(fast.q - ref.q)) <= TOL_Q, (k, fast.q - ref.q)
        assert np.max(np.abs(fast.dq - ref.dq)) <= TOL_DQ, (k, fast.dq - ref.dq)
        assert np.max(np.abs(fast.tau_applied - ref.tau_applied)) <= TOL_TAU, k
        for e in _events(before, ref.dq, True):
            seen[e] = seen.get(e, 0) + 1
    assert fast.t == ref.t
    assert flips <= 3, flips
    if ref._coulomb:
        assert min(seen.get(e, 0) for e in ("sliding", "stuck", "break-away", "stop")) >= 3, seen
        assert seen.get("reversal", 0) > 0 or kw.get("friction_scale") == 2.0, seen
    else:
        assert seen.get("sliding", 0) > 1000, seen


def _released(core: PlantCore, q: np.ndarray, dq: np.ndarray, tau: np.ndarray, j: int) -> bool:
    core.reset()
    core.set_state(q, dq)
    core.step(tau, H)
    return bool(core.dq[j] != 0.0)


def _threshold(core: PlantCore, q: np.ndarray, dq: np.ndarray, base: np.ndarray, j: int):
    """The adjacent torques ``lo < hi`` on joint ``j`` between which one step from
    ``(q, dq)`` under ``base`` (elsewhere) starts to release it (bisection to the ulp)."""

    def torque(x: float) -> np.ndarray:
        t = base.copy()
        t[j] = x
        return t

    lo, hi = base[j], base[j] + 2.0 * core._fc[j]
    assert not _released(core, q, dq, torque(lo), j)
    assert _released(core, q, dq, torque(hi), j)
    while (mid := 0.5 * (lo + hi)) not in (lo, hi):
        if _released(core, q, dq, torque(mid), j):
            hi = mid
        else:
            lo = mid
    return torque(lo), torque(hi)


@pytest.mark.parametrize(("robot", "j"), [("cicese2", 0), ("rotradi3", 1)])
def test_a_release_decision_that_flips_on_one_rounding_is_bounded(
    compiled: Path, robot: str, j: int
) -> None:
    """A joint held at the margin of its Coulomb level while the others slide: one ulp
    of torque flips its release, on both paths, at thresholds within a few ulps of
    each other (the holding torque ``tau - h - M_SF q''_F`` is rounded differently
    on the two paths).  What follows a flip is bounded: over the next 0.5 s the
    two sides of the threshold differ by ~1e-7 rad (a release one substep, h / 4,
    earlier or later), below 1e-6 rad; on the same side of it the two paths agree
    within 1e-9 rad."""
    fast, ref = _pair(robot=robot)
    rng = np.random.default_rng(4)
    q = rng.uniform(-1.0, 1.0, ref.n)
    dq = rng.uniform(0.5, 2.0, ref.n)
    dq[j] = 0.0
    g = ref.robot.gravity(q)
    base = g + 2.0 * ref._fc * np.sign(dq)
    base[j] = g[j]
    lo, hi = _threshold(ref, q, dq, base, j)
    lo_c, hi_c = _threshold(fast, q, dq, base, j)
    ulps = abs(lo_c[j] - lo[j]) / np.spacing(lo[j])
    assert ulps <= 4, ulps

    def run(core: PlantCore, tau: np.ndarray) -> np.ndarray:
        core.reset()
        core.set_state(q, dq)
        out = []
        for _ in range(200):  # 0.5 s
            core.step(tau, H)
            out.append(core.q.copy())
        return np.array(out)

    held, released = run(ref, lo), run(ref, hi)
    assert held[0, j] == q[j] and released[0, j] != q[j]  # one ulp apart: the flip
    flip = float(np.max(np.abs(held - released)))
    assert 0.0 < flip <= 1e-6, flip
    # each path on each side of its own threshold follows the other's
    assert np.max(np.abs(run(fast, lo_c) - held)) <= 1e-9
    assert np.max(np.abs(run(fast, hi_c) - released)) <= 1e-9


def test_reset_set_state_and_the_held_shortcut(compiled: Path) -> None:
    """Held at rest under a constant torque (the shortcut), reset, set_state."""
    fast, ref = _pair(robot="rotradi3")
    g = ref.robot.gravity(ref.q)
    for tau in [g + 0.3 * ref._fc] * 50 + [g + 3.0 * ref._fc] * 40 + [g] * 200:
        fast.step(tau, H)
        ref.step(tau, H)
        assert np.max(np.abs(fast.q - ref.q)) <= 1e-10
    assert ref._held_at is not None  # the shortcut was taken
    assert np.array_equal(fast.dq == 0.0, ref.dq == 0.0)
    for core in (fast, ref):
        core.reset()
        core.set_state([0.1, 0.4, -0.2], [0.0, 0.5, 0.0])
    for tau in [g * 0.9] * 100:
        fast.step(tau, H)
        ref.step(tau, H)
        assert np.max(np.abs(fast.q - ref.q)) <= 1e-10


def test_inputs_are_checked_as_on_the_python_path(compiled: Path) -> None:
    fast, _ = _pair(robot="cicese2")
    for tau in ([np.nan, 0.0], np.array([0.0, np.inf]), [1.0, 2.0, 3.0]):
        with pytest.raises(ParameterError, match="tau"):
            fast.step(tau, H)
    for h in (0.0, -1.0, np.inf, np.nan):
        with pytest.raises(ParameterError, match="h"):
            fast.step(np.zeros(2), h)
    assert fast.t == 0.0 and not fast.q.any()
    fast.step([1, 2], 1)  # ints: converted as on the Python path
    assert fast.t == 1.0


@pytest.mark.parametrize("native", [True, False])
def test_a_blow_up_is_an_error_and_keeps_the_state(compiled: Path, native: bool) -> None:
    """No saturation, an absurd torque: the state overflows; both paths raise and keep
    the state they had."""
    fast, ref = _pair(robot="cicese2", saturation=False, friction=False)
    core = fast if native else ref
    tau = np.array([1e300, -1e300])
    with pytest.raises(SimulationError, match=r"not finite after the step .* q\[1\]") as info:
        for _ in range(10):
            core.step(tau, H)
    q, dq, t = core.q.copy(), core.dq.copy(), core.t
    assert info.value.time == t and info.value.variable == "q"
    assert np.all(np.isfinite(q)) and np.all(np.isfinite(dq))
    with pytest.raises(SimulationError):
        core.step(tau, H)
    assert np.array_equal(core.q, q) and np.array_equal(core.dq, dq) and core.t == t
    core.set_state([0.1, 0.2], [0.0, 0.0])
    core.step(np.zeros(2), H)  # usable again
    assert np.all(np.isfinite(core.q))


def test_step_returns_new_arrays(compiled: Path) -> None:
    fast, _ = _pair(robot="cicese2")
    q, dq, ta = fast.q, fast.dq, fast.tau_applied
    fast.step(np.array([30.0, 5.0]), H)
    assert fast.q is not q and fast.dq is not dq and fast.tau_applied is not ta
    q1 = fast.q.copy()
    fast.step(np.array([30.0, 5.0]), H)
    assert not np.array_equal(fast.q, q1)


def test_assigned_state_is_the_one_stepped_from(compiled: Path) -> None:
    """What the FMU adapter does to restore a state: assign q and dq."""
    fast, ref = _pair(robot="cicese2")
    tau = np.array([20.0, 2.0])
    for _ in range(20):
        fast.step(tau, H)
    for core in (fast, ref):
        core.q = np.array([0.3, -0.2])
        core.dq = np.array([1.0, 0.5])
        core.step(tau, H)
    assert np.max(np.abs(fast.q - ref.q)) <= TOL_Q


def test_flat_state_roundtrip_and_refusals(compiled: Path) -> None:
    fast, _ = _pair(robot="rotradi3")
    nat = fast._native
    assert nat is not None
    g = fast.robot.gravity(fast.q)
    for _ in range(30):
        fast.step(g, H)
    state = nat.get_state()
    assert state.shape == (4 + 5 * 3,) and state[0] == 1 and state[1] == 3
    assert state[3 + 3 * 3] == 1.0  # held at rest: the shortcut is armed
    nat.reset()
    nat.set_state(state)
    assert np.array_equal(nat.get_state(), state)
    for bad, match in (
        (state[:-1], "has 19 values; got 18"),
        (np.concatenate([[2.0], state[1:]]), "not one of this plant"),
        (np.concatenate([state[:1], [2.0], state[2:]]), "not one of this plant"),
        (np.where(np.arange(state.size) == 5, np.nan, state), "non-finite"),
        (np.where(np.arange(state.size) == 12, 0.5, state), "held flag"),
        (np.random.default_rng(0).standard_normal(state.size), "not one of this plant"),
    ):
        with pytest.raises(ValueError, match=match):
            nat.set_state(bad)
    assert np.array_equal(nat.get_state(), state)  # nothing changed


def test_the_c_api_refuses_null_pointers(compiled: Path) -> None:
    fast, _ = _pair(robot="cicese2")
    nat = fast._native
    assert nat is not None
    lib, handle = native_core.library(), nat._handle
    assert lib.vg_plant_step(handle, None, H) == 1
    assert lib.vg_plant_message(handle) == b"tau must not be NULL"
    assert lib.vg_plant_set_joint_state(handle, None, None) == 1
    assert lib.vg_plant_set_state(handle, None, 19) == 1
    assert lib.vg_plant_step(None, None, H) == 1
    assert lib.vg_plant_set_state(None, None, 0) == 1
    assert lib.vg_plant_message(None) == b"no plant (NULL)"
    lib.vg_plant_reset(None)
    lib.vg_plant_free(None)
    fast.step(np.zeros(2), H)  # the plant is unharmed
    assert fast.t == H


def test_the_c_api_checks_parameters_with_the_fmu_names(compiled: Path) -> None:
    lib = native_core.library()
    model = native_core._model_struct("cicese2")
    msg = ctypes.create_string_buffer(512)
    for field, value, want in (
        ("substeps", 0, "substeps must be an integer in [1, inf]; got substeps=0"),
        ("payload", -1.0, "payload must be >= 0; got payload=-1"),
        ("friction_scale", float("nan"), "friction_scale must be finite; got friction_scale=nan"),
        ("friction", 2, "friction must be 0 or 1"),
    ):
        params = native_core._params_struct(PlantParams(robot="cicese2"), 2)
        setattr(params, field, value)
        assert lib.vg_plant_create(ctypes.byref(model), ctypes.byref(params), msg, 512) is None
        assert msg.value.decode() == want or msg.value.decode().startswith(want)
    params = native_core._params_struct(PlantParams(robot="cicese2"), 2)
    params.q0[1] = float("inf")
    assert lib.vg_plant_create(ctypes.byref(model), ctypes.byref(params), msg, 512) is None
    assert msg.value.decode() == "q0[2] must be finite; got q0[2]=inf"
    params = native_core._params_struct(PlantParams(robot="cicese2"), 2)
    params.encoder_counts_per_rev[:] = [1000.0, 0.5, 1.0]
    assert lib.vg_plant_create(ctypes.byref(model), ctypes.byref(params), msg, 512) is None
    assert "encoder_counts_per_rev[2] must be an integer" in msg.value.decode()


def test_model_source_is_the_record_in_c(compiled: Path, tmp_path: Path) -> None:
    """The generated table compiles against plant_core.h and gives the same struct
    bytes as the binding's (the numbers read back exactly)."""
    from orchestrator.fmu_build import native as build_native

    text = native_core.model_source("rotradi3", "vg_model_test")
    assert '#include "plant_core.h"' in text and "const vg_plant_model vg_model_test" in text
    with pytest.raises(ParameterError, match="C identifier"):
        native_core.model_source("rotradi3", "not an identifier")
    want = bytes(native_core._model_struct("rotradi3"))
    tmp = tmp_path
    (tmp / "model.c").write_text(
        text + "\n#include <stdio.h>\nint main(void) {\n"
        "  fwrite(&vg_model_test, sizeof vg_model_test, 1, stdout); return 0;\n}\n"
    )
    exe = tmp / "model"
    cc = build_native.compiler()
    subprocess.run(
        [cc, "-std=c99", f"-I{native_core.HEADER.parent}", "-o", str(exe), str(tmp / "model.c")],
        check=True,
    )
    got = subprocess.run([str(exe)], capture_output=True, check=True).stdout
    assert got == want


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
def test_closed_loop_traces_on_built_fmus_agree(
    compiled: Path, fmu_dir: Path, tmp_path: Path
) -> None:
    """sofpd-vs-pd (SOF-PD, PD) and regulation (SINHv) through the master, 4 s each,
    with ``VARGAIN_NATIVE=0`` and with the compiled cores: the joint positions within
    1e-12 rad, every other recorded signal within 1e-9 (N m, rad/s)."""
    traces = {}
    for switch in ("0", "1"):
        path = tmp_path / f"native{switch}.npz"
        env = dict(os.environ, VARGAIN_NATIVE=switch)
        p = subprocess.run(
            [sys.executable, "-c", _CLOSED_LOOP, str(fmu_dir), str(path)],
            env=env,
            capture_output=True,
            text=True,
            timeout=900,
            check=False,
        )
        assert p.returncode == 0, p.stderr
        assert p.stdout.strip().endswith("native " + ("True" if switch == "1" else "False"))
        traces[switch] = np.load(path)
    for key in traces["0"].files:
        if key.endswith("/names"):
            assert np.array_equal(traces["0"][key], traces["1"][key])
            continue
        names = [str(n) for n in traces["0"][key + "/names"]]
        diff = np.abs(traces["0"][key] - traces["1"][key])
        for col, name in enumerate(names):
            tol = TOL_Q if name.startswith("plant.q[") else 1e-9
            assert np.max(diff[..., col]) <= tol, (key, name, np.max(diff[..., col]))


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
    # with its digest recorded (a sidecar), as the build tooling writes it
    (src.parent / f"{old}{runtime.DIGEST_SUFFIX}").write_text(runtime.file_sha256(src.parent / old))
    assert runtime.find_library(src) == src.parent / old
    assert runtime.load_library(src) is None  # present but not loadable: None, no error
    src.write_text("int f(void) { return 2; }\n")
    assert runtime.library_name(src) != old
    assert runtime.find_library(src) is None
    runtime.declaration_path(src).write_text('std = "c11"\n')  # the declaration counts too
    assert runtime.library_name(src) != old


def test_a_configured_core_is_the_core_create_makes(compiled: Path) -> None:
    """vg_plant_configure to other parameters (payload, friction scale, initial state,
    substeps, friction off) gives, step after step, bit for bit the states and the
    dynamics of a core created with them; the first step after it starts from q0,
    where the core just evaluated M(q) for the old payload (the memo must not serve)."""
    rng = np.random.default_rng(5)
    old = PlantParams(robot="rotradi3", q0=[0.1, 0.4, -0.2])
    for new in (
        PlantParams(robot="rotradi3", payload=1.3, q0=[0.1, 0.4, -0.2]),
        PlantParams(robot="rotradi3", payload=0.7, friction_scale=0.5, dq0=[0.0, 0.3, 0.0]),
        PlantParams(robot="rotradi3", substeps=3, friction=False, payload=2.0),
    ):
        model = PlantCore(new)  # the torques: around its gravity, over its Coulomb levels
        reused, fresh = PlantCore(old)._native, model._native
        assert reused is not None and fresh is not None
        q0 = np.array(old.q0)
        reused.step(q0, np.zeros(3), model.robot.gravity(q0), H)  # memos: the old model at q0
        reused.configure(new)
        assert np.array_equal(reused.get_state(), fresh.get_state())
        states = {id(reused): None, id(fresh): None}
        for tau in list(_torques(rng, model, 300)):
            for core in (reused, fresh):
                last = states[id(core)]
                q, dq = (model.q, model.dq) if last is None else last
                out = core.step(q, dq, tau, H)
                assert out is not None
                states[id(core)] = out[:2]
            assert np.array_equal(reused.get_state(), fresh.get_state())
        q, v, tau = rng.uniform(-2, 2, 3), rng.uniform(-3, 3, 3), rng.uniform(-50, 50, 3)
        assert np.array_equal(reused.aba(q, v, tau), fresh.aba(q, v, tau))
        assert np.array_equal(reused.crba(q), fresh.crba(q))


def test_configure_for_another_robot_builds_its_model_and_refuses_bad_parameters(
    compiled: Path,
) -> None:
    nat = PlantCore(PlantParams(robot="cicese2"))._native
    other = PlantCore(PlantParams(robot="rotradi3", payload=0.5))._native
    assert nat is not None and other is not None
    nat.configure(PlantParams(robot="rotradi3", payload=0.5))
    assert nat.n == 3
    q, v, tau = np.array([0.3, -0.2, 0.9]), np.array([0.5, 0.0, -1.0]), np.array([1.0, 2.0, 3.0])
    assert np.array_equal(nat.aba(q, v, tau), other.aba(q, v, tau))
    state = nat.get_state()
    lib, model = native_core.library(), native_core._model_struct("rotradi3")
    params = native_core._params_struct(PlantParams(robot="rotradi3"), 3)
    params.payload = -1.0
    msg = ctypes.create_string_buffer(512)
    assert (
        lib.vg_plant_configure(nat._handle, ctypes.byref(model), ctypes.byref(params), msg, 512)
        == 1
    )
    assert msg.value.decode() == "payload must be >= 0; got payload=-1"
    assert lib.vg_plant_configure(None, ctypes.byref(model), ctypes.byref(params), msg, 512) == 1
    assert msg.value.decode() == "plant must not be NULL"
    assert np.array_equal(nat.get_state(), state)  # nothing changed
    assert np.array_equal(nat.aba(q, v, tau), other.aba(q, v, tau))
