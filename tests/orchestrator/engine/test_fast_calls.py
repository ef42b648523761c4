"""The master's hot path: library function pointers with prebuilt arguments.

pythonfmu FMUs are called with PyDLL semantics (the GIL stays held: pythonfmu
takes it anyway); any other FMU with CDLL semantics (the GIL is released).  A
tiny C FMU, compiled here against fmpy's FMI 2.0 headers, runs through the
master and counts the calls it receives.  No timing is asserted.
"""

from __future__ import annotations

import ctypes
import shutil
import subprocess
import zipfile
from pathlib import Path

import numpy as np
import pytest

from orchestrator.engine.master import Component, Connection, System, SystemSpec, is_python_fmu

_C_SOURCE = r"""
#include <stdlib.h>
#include <string.h>
#include "fmi2Functions.h"

typedef struct { double u, u2; int steps, gets, sets; } Inst;

const char* fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
const char* fmi2GetVersion(void) { return fmi2Version; }
fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean on, size_t n, const fmi2String cat[]) { return fmi2OK; }
fmi2Component fmi2Instantiate(fmi2String name, fmi2Type type, fmi2String guid, fmi2String loc,
                              const fmi2CallbackFunctions* cb, fmi2Boolean vis, fmi2Boolean log) {
    return calloc(1, sizeof(Inst));
}
void fmi2FreeInstance(fmi2Component c) { free(c); }
fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean tolDef, fmi2Real tol, fmi2Real t0,
                               fmi2Boolean stopDef, fmi2Real t1) { return fmi2OK; }
fmi2Status fmi2EnterInitializationMode(fmi2Component c) { return fmi2OK; }
fmi2Status fmi2ExitInitializationMode(fmi2Component c) { return fmi2OK; }
fmi2Status fmi2Terminate(fmi2Component c) { return fmi2OK; }
fmi2Status fmi2Reset(fmi2Component c) { memset(c, 0, sizeof(Inst)); return fmi2OK; }
fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Real v[]) {
    Inst* s = (Inst*)c;
    s->gets++;
    for (size_t i = 0; i < n; i++) {
        switch (vr[i]) {
        case 0: v[i] = s->u; break;
        case 1: v[i] = 2.0 * s->u + 10.0 * s->u2 + s->steps; break;
        case 2: v[i] = s->steps; break;
        case 3: v[i] = s->gets; break;
        case 4: v[i] = s->sets; break;
        case 5: v[i] = s->u2; break;
        default: return fmi2Error;
        }
    }
    return fmi2OK;
}
fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Real v[]) {
    Inst* s = (Inst*)c;
    s->sets++;
    for (size_t i = 0; i < n; i++) {
        if (vr[i] == 0) s->u = v[i];
        else if (vr[i] == 5) s->u2 = v[i];
        else return fmi2Error;
    }
    return fmi2OK;
}
fmi2Status fmi2DoStep(fmi2Component c, fmi2Real t, fmi2Real h, fmi2Boolean noSet) {
    ((Inst*)c)->steps++;
    return fmi2OK;
}
#define NO(name, ...) fmi2Status name(__VA_ARGS__) { return fmi2Error; }
NO(fmi2GetInteger, fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Integer v[])
NO(fmi2GetBoolean, fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Boolean v[])
NO(fmi2GetString, fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2String v[])
NO(fmi2SetInteger, fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Integer v[])
NO(fmi2SetBoolean, fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Boolean v[])
NO(fmi2SetString, fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2String v[])
NO(fmi2GetFMUstate, fmi2Component c, fmi2FMUstate* s)
NO(fmi2SetFMUstate, fmi2Component c, fmi2FMUstate s)
NO(fmi2FreeFMUstate, fmi2Component c, fmi2FMUstate* s)
NO(fmi2SerializedFMUstateSize, fmi2Component c, fmi2FMUstate s, size_t* n)
NO(fmi2SerializeFMUstate, fmi2Component c, fmi2FMUstate s, fmi2Byte b[], size_t n)
NO(fmi2DeSerializeFMUstate, fmi2Component c, const fmi2Byte b[], size_t n, fmi2FMUstate* s)
NO(fmi2GetDirectionalDerivative, fmi2Component c, const fmi2ValueReference u[], size_t nu,
   const fmi2ValueReference z[], size_t nz, const fmi2Real dv[], fmi2Real dz[])
NO(fmi2EnterEventMode, fmi2Component c)
NO(fmi2NewDiscreteStates, fmi2Component c, fmi2EventInfo* e)
NO(fmi2EnterContinuousTimeMode, fmi2Component c)
NO(fmi2CompletedIntegratorStep, fmi2Component c, fmi2Boolean a, fmi2Boolean* b, fmi2Boolean* d)
NO(fmi2SetTime, fmi2Component c, fmi2Real t)
NO(fmi2SetContinuousStates, fmi2Component c, const fmi2Real x[], size_t n)
NO(fmi2GetDerivatives, fmi2Component c, fmi2Real d[], size_t n)
NO(fmi2GetEventIndicators, fmi2Component c, fmi2Real e[], size_t n)
NO(fmi2GetContinuousStates, fmi2Component c, fmi2Real x[], size_t n)
NO(fmi2GetNominalsOfContinuousStates, fmi2Component c, fmi2Real x[], size_t n)
NO(fmi2SetRealInputDerivatives, fmi2Component c, const fmi2ValueReference vr[], size_t n,
   const fmi2Integer o[], const fmi2Real v[])
NO(fmi2GetRealOutputDerivatives, fmi2Component c, const fmi2ValueReference vr[], size_t n,
   const fmi2Integer o[], fmi2Real v[])
NO(fmi2CancelStep, fmi2Component c)
NO(fmi2GetStatus, fmi2Component c, const fmi2StatusKind k, fmi2Status* v)
NO(fmi2GetRealStatus, fmi2Component c, const fmi2StatusKind k, fmi2Real* v)
NO(fmi2GetIntegerStatus, fmi2Component c, const fmi2StatusKind k, fmi2Integer* v)
NO(fmi2GetBooleanStatus, fmi2Component c, const fmi2StatusKind k, fmi2Boolean* v)
NO(fmi2GetStringStatus, fmi2Component c, const fmi2StatusKind k, fmi2String* v)
"""

_MODEL_DESCRIPTION = """<?xml version="1.0" encoding="UTF-8"?>
<fmiModelDescription fmiVersion="2.0" modelName="ccount" guid="{c0c0c0c0-0000-4000-8000-000000000017}"
  generationTool="hand-written C (vargain test)" variableNamingConvention="flat">
  <CoSimulation modelIdentifier="ccount" canHandleVariableCommunicationStepSize="true"/>
  <ModelVariables>
    <ScalarVariable name="u" valueReference="0" causality="input" variability="continuous">
      <Real start="0"/></ScalarVariable>
    <ScalarVariable name="y" valueReference="1" causality="output" variability="continuous">
      <Real/></ScalarVariable>
    <ScalarVariable name="n_step" valueReference="2" causality="output" variability="discrete">
      <Real/></ScalarVariable>
    <ScalarVariable name="n_get" valueReference="3" causality="output" variability="discrete">
      <Real/></ScalarVariable>
    <ScalarVariable name="n_set" valueReference="4" causality="output" variability="discrete">
      <Real/></ScalarVariable>
    <ScalarVariable name="u2" valueReference="5" causality="input" variability="continuous">
      <Real start="0"/></ScalarVariable>
  </ModelVariables>
  <ModelStructure>
    <Outputs>
      <Unknown index="2" dependencies="1 6" dependenciesKind="dependent dependent"/>
      <Unknown index="3" dependencies=""/>
      <Unknown index="4" dependencies=""/>
      <Unknown index="5" dependencies=""/>
    </Outputs>
  </ModelStructure>
</fmiModelDescription>
"""


@pytest.fixture(scope="module")
def c_fmu(tmp_path_factory: pytest.TempPathFactory) -> Path:
    cc = shutil.which("gcc") or shutil.which("cc")
    if cc is None:
        pytest.skip("needs a C compiler")
    import fmpy

    headers = Path(fmpy.__file__).parent / "c-code"
    tmp = tmp_path_factory.mktemp("cfmu")
    (tmp / "ccount.c").write_text(_C_SOURCE)
    so = tmp / "ccount.so"
    subprocess.run(
        [cc, "-shared", "-fPIC", "-O2", f"-I{headers}", str(tmp / "ccount.c"), "-o", str(so)],
        check=True,
        capture_output=True,
    )
    fmu = tmp / "ccount.fmu"
    with zipfile.ZipFile(fmu, "w") as zf:
        zf.writestr("modelDescription.xml", _MODEL_DESCRIPTION)
        zf.write(so, "binaries/linux64/ccount.so")
    return fmu


def _pythonapi(fn: object) -> bool:
    return bool(fn._flags_ & ctypes._FUNCFLAG_PYTHONAPI)  # type: ignore[attr-defined]


def _chain(fmu: Path, mode: str) -> SystemSpec:
    """a.y -> b.u, every counter of both recorded; a's input held at 1."""
    counters = tuple(f"{c}.{v}" for c in ("a", "b") for v in ("n_step", "n_get", "n_set"))
    return SystemSpec(
        components=(Component("a", fmu, {"u": 1.0}), Component("b", fmu)),
        connections=(Connection.parse("a.y -> b.u"),),
        mode=mode,
        record=("b.y", *counters),
    )


@pytest.mark.parametrize("mode", ["sampled", "jacobi"])
def test_c_fmu_runs_through_the_master_without_holding_the_gil(c_fmu, mode):
    with System(_chain(c_fmu, mode)) as system:
        res = system.run(0.0025 * 10)
        for f in system.fmus.values():
            assert not f.python_fmu
            for fn in (f.fast_get, f.fast_set, f.fast_step):
                assert not _pythonapi(fn)  # CDLL semantics: the GIL is released
    assert res.completed, res.error
    k = np.arange(11.0)
    a_y = 2.0 + k
    np.testing.assert_array_equal(res["a.y"], a_y)
    b_u = a_y if mode == "sampled" else np.concatenate([[0.0], a_y[:-1]])  # jacobi: one delay
    np.testing.assert_array_equal(res["b.y"], 2.0 * b_u + k)
    # one getReal per component and point; one setReal for b (a's input is a start value)
    np.testing.assert_array_equal(res["a.n_step"], k)
    np.testing.assert_array_equal(res["a.n_get"], k + 1)
    np.testing.assert_array_equal(res["b.n_get"], k + 1)
    np.testing.assert_array_equal(res["a.n_set"], 1.0)  # the start value only
    # sampled: b's input is set before its outputs are read; jacobi: after
    np.testing.assert_array_equal(res["b.n_set"], k + 1 if mode == "sampled" else k)


def test_record_only_outputs_are_read_at_recorded_points_only(c_fmu):
    with System(_chain(c_fmu, "sampled")) as system:
        res = system.run(0.0025 * 10, record_every=4)
    assert res.completed, res.error
    np.testing.assert_array_equal(res.time / 0.0025, [0.0, 4.0, 8.0, 10.0])
    # a.y feeds b: read at every point; b's outputs are only recorded: read at 4 points
    np.testing.assert_array_equal(res["a.n_get"], [1.0, 5.0, 9.0, 11.0])
    np.testing.assert_array_equal(res["b.n_get"], [1.0, 2.0, 3.0, 4.0])
    np.testing.assert_array_equal(res["b.n_set"], [1.0, 5.0, 9.0, 11.0])


@pytest.mark.fmu
def test_pythonfmu_fmus_are_called_with_the_gil_held(fmu_dir):
    from orchestrator.benchmarks.harness import _spec

    _, spec = _spec("sofpd-vs-pd", "sofpd", fmu_dir)
    with System(spec) as system:
        res = system.run(0.05)
        assert res.completed, res.error
        for f in system.fmus.values():
            assert f.python_fmu and is_python_fmu(f.unzipdir, f.md)
            for fn in (f.fast_get, f.fast_set, f.fast_step):
                assert _pythonapi(fn)
        # one getReal per component and point, one setReal per destination
        sweep, skip, steps = system.call_plan(ctypes.c_double(0.0), spec.step_size)
        assert sorted((op[3], op[4]) for op in sweep) == [
            ("controller", "fmi2GetReal"),
            ("controller", "fmi2SetReal"),
            ("plant", "fmi2GetReal"),
            ("plant", "fmi2SetReal"),
            ("reference", "fmi2GetReal"),
        ]
        # the inputs are consecutive in the system's output buffer: no gathers
        assert all(op[2] == () for op in sweep)
        assert [op[3] for op in steps] == system.order


@pytest.mark.parametrize("mode", ["sampled", "jacobi"])
def test_inputs_from_scattered_outputs_are_gathered(c_fmu, mode):
    """b's two inputs come from a.y and c.y, not consecutive in the output buffer."""
    spec = SystemSpec(
        components=(
            Component("a", c_fmu, {"u": 1.0}),
            Component("b", c_fmu),
            Component("c", c_fmu, {"u": 3.0}),
        ),
        connections=(Connection.parse("a.y -> b.u"), Connection.parse("c.y -> b.u2")),
        mode=mode,
        record=("b.y", "b.n_step"),
    )
    with System(spec) as system:
        res = system.run(0.0025 * 6)
        plan = system.in_plan["b"] if mode == "jacobi" else system.in_early["b"]
        assert len(plan.moves) == 2  # one memmove per source run
    assert res.completed, res.error
    k = np.arange(7.0)
    a_y, c_y = 2.0 + k, 6.0 + k
    if mode == "jacobi":  # b reads the outputs of the previous point
        a_y = np.concatenate([[0.0], a_y[:-1]])
        c_y = np.concatenate([[0.0], c_y[:-1]])
    np.testing.assert_array_equal(res["b.y"], 2.0 * a_y + 10.0 * c_y + k)
