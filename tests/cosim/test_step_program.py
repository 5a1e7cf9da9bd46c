"""The master's step program (sim_harness/cosim/stepping.py) on systems of native FMUs only, run by
both of its interpreters: the compiled one (sim_harness/cosim/_stepper.c, the FMUs' functions
called through their C addresses) and the Python one (``SBW_MASTER_LOOP=python``).

One table (:data:`CASES`) drives both: every case runs twice and the two runs must agree bit for
bit on every recorded signal (the bytes of each column), on the error message, on whether the
run is complete and on how it stopped. Each case also states what the documented semantics
(docs/cosimulation.md) give, which does not come from the code under test: how many rows, the
last sample's time, and for a failure the step it happens in, the FMU, the FMI function and the
status, and the FMU's own message.

The systems are those of tests/native_systems.py: SbwTorqueEstimatorNative.fmu (two instances,
one feeding the other) and the plain C test blocks of tests/cfmu/blocks.c (ramps as sources, a
pass-through closing a feedback loop, the Integer counter and Boolean feedthrough, the
terminate block). Failures are the blocks' deliberate ones (fail_at, fail_get_at, fail_set_at
with fail_status).
"""

from __future__ import annotations

import importlib.util
from dataclasses import dataclass, field
from pathlib import Path
from types import SimpleNamespace

import native_systems
import pytest
from cfmu_builder import BUILDABLE
from native_systems import NATIVE_FMUS

from sim_harness.cosim import stepping
from sim_harness.cosim.master import simulate, simulate_system
from sim_harness.cosim.stepping import Op

pytestmark = [*BUILDABLE, pytest.mark.skipif(importlib.util.find_spec("sim_harness.cosim._stepper") is None,
                                             reason="the compiled loop is not built")]

H = 1e-3
STATUS = {2: "discard", 3: "error", 4: "fatal"}


@pytest.fixture(scope="module")
def native(tmp_path_factory) -> dict[str, Path]:
    """The native estimator and the C blocks with the estimator's units, built once."""
    return native_systems.build(tmp_path_factory.mktemp("native_system"))


SYSTEMS = {"estimators": native_systems.estimators, "typed": native_systems.typed}


@dataclass(frozen=True)
class Case:
    """One run of :data:`SYSTEMS` ``system``; ``error`` is None for a complete run, else the
    text the error must hold; ``last`` the last sample's time and ``rows`` the rows."""

    system: str
    algorithm: str
    rows: int
    last: float
    stop: float = 0.2
    output_interval: float | None = None
    parameters: dict = field(default_factory=dict)
    error: tuple[str, ...] | None = None
    stopped: float | None = None


def failing(comp: str, function: str, status: int, t: float) -> tuple[str, ...]:
    """What the error of a deliberate failure holds: the step, the FMU, the call and its status
    (fmpy's wording), and the FMU's own message."""
    call = f"{comp}: {function} failed with status {status} ({STATUS[status]})"
    return f"in the step from t = {t:.9g} s: {call}", f"{comp}: deliberate failure"


CASES = {
    # complete runs: every step sampled (Gauss-Seidel then merges the recording into the outputs'
    # gets), an interval that does not divide the run (the stop time is the last sample)
    "gauss-seidel": Case("estimators", "gauss-seidel", 201, 0.2),
    "jacobi": Case("estimators", "jacobi", 201, 0.2),
    "gauss-seidel, 7 ms": Case("estimators", "gauss-seidel", 30, 0.2, output_interval=7e-3),
    "jacobi, 7 ms": Case("estimators", "jacobi", 30, 0.2, output_interval=7e-3),
    "typed, gauss-seidel": Case("typed", "gauss-seidel", 101, 0.1, stop=0.1),
    "typed, jacobi, 3 ms": Case("typed", "jacobi", 35, 0.1, stop=0.1, output_interval=3e-3),
    # a doStep that fails with each status (a Discard without fmi2Terminated is a failure)
    **{f"doStep {STATUS[s]}, {a}": Case("estimators", a, 51, 0.05,
                                         parameters={"speed": {"fail_at": 0.0505, "fail_status": s}},
                                         error=failing("speed", "fmi2DoStep", s, 0.05))
       for s in (2, 3, 4) for a in ("gauss-seidel", "jacobi")},
    # a get that fails after the FMU's step: the step's sample is not taken
    **{f"get {STATUS[s]}, {a}": Case("estimators", a, 51, 0.05,
                                      parameters={"steer": {"fail_get_at": 0.0505, "fail_status": s}},
                                      error=failing("steer", "fmi2GetReal", s, 0.05))
       for s in (2, 3, 4) for a in ("gauss-seidel", "jacobi")},
    # a set that fails once the pass-through is at 0.051 s: in Gauss-Seidel just before its doStep
    # in the next step; in Jacobi in the transfers after the step's sample (the sample is kept)
    **{f"set {STATUS[s]}, gauss-seidel": Case("estimators", "gauss-seidel", 52, 0.051,
                                              parameters={"hold": {"fail_set_at": 0.0505, "fail_status": s}},
                                              error=failing("hold", "fmi2SetReal", s, 0.051))
       for s in (2, 3, 4)},
    **{f"set {STATUS[s]}, jacobi": Case("estimators", "jacobi", 52, 0.051,
                                        parameters={"hold": {"fail_set_at": 0.0505, "fail_status": s}},
                                        error=failing("hold", "fmi2SetReal", s, 0.05))
       for s in (2, 3, 4)},
    # the recording's own get (the FMU is connected to nothing): the first sample due after it
    # is at 0.0505 s or later fails, the one at 0.06 s
    "record get, jacobi, 10 ms": Case("estimators", "jacobi", 6, 0.05, output_interval=1e-2,
                                      parameters={"lone": {"fail_get_at": 0.0505}},
                                      error=failing("lone", "fmi2GetReal", 3, 0.059)),
    "record get, gauss-seidel, 10 ms": Case("estimators", "gauss-seidel", 6, 0.05, output_interval=1e-2,
                                            parameters={"lone": {"fail_get_at": 0.0505}},
                                            error=failing("lone", "fmi2GetReal", 3, 0.059)),
    # every step sampled in Gauss-Seidel: the recorded value is among the outputs' gets
    "record get merged, gauss-seidel": Case("estimators", "gauss-seidel", 51, 0.05,
                                            parameters={"lone": {"fail_get_at": 0.0505}},
                                            error=failing("lone", "fmi2GetReal", 3, 0.05)),
    "typed, get in jacobi": Case("typed", "jacobi", 31, 0.03,
                                 parameters={"ramp": {"fail_get_at": 0.0305, "fail_status": 4}},
                                 error=failing("ramp", "fmi2GetReal", 4, 0.03)),
    # an FMU that ends the simulation at 0.1005 s, inside the step from 0.1 s: the others
    # complete that step, the last sample is at the FMU's time
    **{f"stop inside a step, {a}": Case("estimators", a, 102, 0.1005,
                                        parameters={"stair": {"period": 0.05025, "counter_max": 3}},
                                        stopped=0.1005)
       for a in ("gauss-seidel", "jacobi")},
}


def run_case(fmus, case: Case):
    components, links = SYSTEMS[case.system](fmus, case.parameters)
    return simulate(components, links, case.stop, H, None, algorithm=case.algorithm,
                    output_interval=case.output_interval)


@pytest.mark.parametrize("name", list(CASES))
def test_both_interpreters_record_the_same_bits(native, monkeypatch, name):
    case = CASES[name]
    runs = {}
    for loop in ("python", "compiled"):
        monkeypatch.setenv(stepping.LOOP_ENV, loop)
        if loop == "compiled":  # the compiled loop must really run these FMUs, not fall back
            monkeypatch.setattr(stepping, "python_runner", None)
        runs[loop] = run_case(native, case)
    python, compiled = runs["python"], runs["compiled"]
    assert (compiled.complete, compiled.error) == (python.complete, python.error)
    assert compiled.metadata.get("stopped") == python.metadata.get("stopped")
    assert list(compiled.columns) == list(python.columns)
    for column in python.columns:
        assert compiled.columns[column].tobytes() == python.columns[column].tobytes(), column

    times = compiled.columns["time"]
    assert len(times) == case.rows and times[-1] == pytest.approx(case.last, abs=1e-12)
    if case.error is None:
        assert compiled.complete and compiled.error is None, compiled.error
    else:
        assert not compiled.complete
        for text in case.error:
            assert text in compiled.error
    if case.stopped is not None:
        assert compiled.metadata["stopped"]["time"] == pytest.approx(case.stopped, abs=1e-12)
        assert compiled.metadata["stopped"]["component"] == "stair"
    if case.system == "estimators" and case.error is None:  # the loop really moved the estimators
        assert max(abs(compiled.columns["est2.torque_fusion"])) > 0.05
        assert max(abs(compiled.columns["hold.y"])) > 0.05


# --- the program itself: the documented order of the calls ---------------------------------

def fake_units():
    """Two FMUs: ``a`` feeds ``b``; ``b`` has one input batch and two output batches."""
    def inst(name):
        return SimpleNamespace(name=name, do_step=f"{name}.doStep", component_arg=name)

    def buffer(owner, typ, n):
        return SimpleNamespace(typ=typ, inst=owner, get_fn=f"get{n}", set_fn=f"set{n}", args=(owner.name, n, 1, n))

    a, b = inst("a"), inst("b")
    copy = ("b.u", 0, "a.y", 0)
    units = [(a, (), [], [buffer(a, "Real", "a.y")]),
             (b, (copy,), [buffer(b, "Real", "b.u")], [buffer(b, "Real", "b.y"), buffer(b, "Integer", "b.n")])]
    return units, buffer(b, "Real", "b.rec")


def listing(program):
    return [(op.kind.name, op.unit, op.function, op.sampled) for op in program]


def test_gauss_seidel_takes_inputs_steps_and_gives_outputs_fmu_by_fmu_then_samples():
    units, record = fake_units()
    assert listing(stepping.step_program(units, False, [record])) == [
        ("DO_STEP", 0, "fmi2DoStep", False), ("GET", 0, "fmi2GetReal", False),
        ("COPY", 1, "copy", False), ("SET", 1, "fmi2SetReal", False), ("DO_STEP", 1, "fmi2DoStep", False),
        ("GET", 1, "fmi2GetReal", False), ("GET", 1, "fmi2GetInteger", False),
        ("GET", 1, "fmi2GetReal", True), ("SAMPLE", -1, "sample", True)]


def test_jacobi_steps_all_gets_all_samples_then_transfers():
    units, record = fake_units()
    assert listing(stepping.step_program(units, True, [record])) == [
        ("DO_STEP", 0, "fmi2DoStep", False), ("DO_STEP", 1, "fmi2DoStep", False),
        ("GET", 0, "fmi2GetReal", False), ("GET", 1, "fmi2GetReal", False), ("GET", 1, "fmi2GetInteger", False),
        ("GET", 1, "fmi2GetReal", True), ("SAMPLE", -1, "sample", True),
        ("COPY", 1, "copy", False), ("SET", 1, "fmi2SetReal", False)]


def test_the_operations_carry_their_calls():
    units, _ = fake_units()
    program = stepping.step_program(units, False, [])
    assert [op.args for op in program if op.kind == Op.DO_STEP] == [("a.doStep", "a"), ("b.doStep", "b")]
    assert [op.args for op in program if op.kind == Op.SET] == [("setb.u", "b", "b.u", 1, "b.u")]
    assert [op.args for op in program if op.kind == Op.COPY] == [("b.u", 0, "a.y", 0)]
    assert program[-1].kind == Op.SAMPLE and not any(op.sampled for op in program[:-1])


# --- the bench with every FMU native --------------------------------------------------------

def all_native_system(plant_fmus, folder: Path) -> Path:
    """systems/sbw_hil_native.ssd, the closed loop with every FMU native, on this session's FMUs."""
    from session_systems import system_on

    return system_on("sbw_hil_native.ssd", {n: plant_fmus[n] for n in NATIVE_FMUS}, folder)


@pytest.mark.parametrize(("algorithm", "output_interval"), [("gauss-seidel", None), ("jacobi", None),
                                                             ("gauss-seidel", 7e-3)])
def test_the_all_native_closed_loop_records_the_same_bits_both_ways(plant_fmus, tmp_path, monkeypatch, algorithm,
                                                                    output_interval):
    missing = sorted(n for n in NATIVE_FMUS if n not in plant_fmus)
    if missing:
        pytest.skip(f"not built on this branch: {', '.join(missing)}")
    from sim_harness.cosim.ssp import load_system

    ssd = all_native_system(plant_fmus, tmp_path)
    sine = {"driver.maneuver": "sine", "driver.sine_amplitude": 0.8, "driver.sine_frequency": 1.5,
            "driver.sine_start_time": 0.1}
    runs = {}
    for loop in ("python", "compiled"):
        monkeypatch.setenv(stepping.LOOP_ENV, loop)
        with load_system(ssd) as system:
            assert all("Native" in Path(c.fmu).name for c in system.components), [c.fmu for c in system.components]
            runs[loop] = simulate_system(system, 0.6, 1e-3, algorithm=algorithm, parameters=sine,
                                         output_interval=output_interval)
    python, compiled = runs["python"], runs["compiled"]
    assert python.complete and compiled.complete, (python.error, compiled.error)
    assert list(compiled.columns) == list(python.columns)
    for column in python.columns:
        assert compiled.columns[column].tobytes() == python.columns[column].tobytes(), column
    assert max(abs(compiled.columns["rack.steer_angle"])) > 0.01  # the loop really moved
