"""The master's two steppers (sim_harness/cosim/stepping.py) against each other, from one table.

Both execute the same step program, the array of operations an algorithm builds from the plan:
the compiled stepper (sim_harness/cosim/_stepper.c, the FMUs' functions called through their C
addresses) and the Python one (``SBW_MASTER_LOOP=python``). :data:`CASES` lists systems,
algorithms, steps and output intervals, complete runs, every kind of failure and FMUs that end
the simulation; every case runs with each stepper, and the two runs must agree bit for bit on
every recorded signal (the bytes of each column), on the error message, on whether the run is
complete, on how it stopped and on the FMUs' log. Each case also states what the documented
semantics (docs/cosimulation.md) give, which does not come from the code under test: how many
rows, the last sample's time, and for a failure the step it happens in, the FMU, the FMI function
and the status, and the FMU's own message.

The systems: SbwTorqueEstimatorNative.fmu (two instances, one feeding the other) with the plain
C test blocks of tests/cfmu/blocks.c (tests/native_systems.py: ramps as sources, a pass-through
closing a feedback loop, the Integer counter and Boolean feedthrough, the terminate block); the
plant on its pythonfmu FMUs (systems/sbw_plant_python.ssd) and the closed loop with every FMU
native (systems/sbw_hil_native.ssd); the first-order pythonfmu test model; a ramp beside the
terminate block. Failures are the blocks' deliberate ones (fail_at, fail_get_at, fail_set_at with
fail_status) and the first-order model's NaN state.
"""

from __future__ import annotations

import ctypes
import importlib.util
from dataclasses import dataclass, field
from pathlib import Path
from types import SimpleNamespace

import native_systems
import pytest
from cfmu_builder import BUILDABLE
from first_order_host import H as FIRST_ORDER_H
from native_systems import NATIVE_FMUS

from sim_harness.cosim import stepping
from sim_harness.cosim.algorithms import BY_NAME, GaussSeidel, Jacobi
from sim_harness.cosim.instances import DO_STEP, GET_SET
from sim_harness.cosim.master import ALGORITHMS, Component, simulate, simulate_system
from sim_harness.cosim.plan import Copy, ExecutionPlan, Grid, Unit
from sim_harness.cosim.ssp import load_system
from sim_harness.cosim.stepping import Op, StepProgram

pytestmark = [*BUILDABLE, pytest.mark.skipif(importlib.util.find_spec("sim_harness.cosim._stepper") is None,
                                             reason="the compiled stepper is not built")]

STATUS = {2: "discard", 3: "error", 4: "fatal"}
PLANT_RECORD = ["vehicle.feedback_torque_true", "vehicle.yaw_rate", "vehicle.fz_fl", "rack.motor_current",
                "rack.steer_angle", "driver.handwheel_angle", "vehicle.x"]
SINE = {"driver.maneuver": "sine", "driver.sine_amplitude": 0.8, "driver.sine_frequency": 1.5,
        "driver.sine_start_time": 0.1}


@pytest.fixture(scope="module")
def native(tmp_path_factory) -> dict[str, Path]:
    """The native estimator and the C blocks with the estimator's units, built once."""
    return native_systems.build(tmp_path_factory.mktemp("native_system"))


# --- the systems: each runs one case on the fixtures it names --------------------------------

def on_native(system):
    def run(get, case, tmp_path):
        components, links = system(get("native"), case.parameters)
        return simulate(components, links, case.stop, case.step, None, algorithm=case.algorithm,
                        output_interval=case.output_interval)
    return run


def on_ssd(name: str, record=None, parameters=None):
    def run(get, case, tmp_path):
        from session_systems import system_on

        plant_fmus = get("plant_fmus")
        fmus = {n: p for n, p in plant_fmus.items() if n in NATIVE_FMUS} if "native" in name else plant_fmus
        if "native" in name and sorted(fmus) != sorted(NATIVE_FMUS):
            pytest.skip(f"not built on this branch: {', '.join(sorted(set(NATIVE_FMUS) - set(fmus)))}")
        with load_system(system_on(name, fmus, tmp_path)) as system:
            return simulate_system(system, case.stop, case.step, record=record, algorithm=case.algorithm,
                                   parameters=parameters, output_interval=case.output_interval)
    return run


def first_order(get, case, tmp_path):
    return simulate([Component("m", get("fmu_path"), case.parameters)], [], case.stop, case.step, ["m.y", "m.u"],
                    algorithm=case.algorithm, output_interval=case.output_interval)


def ramp_and_stair(get, case, tmp_path):
    fmus = get("fmus")
    components = [Component("ramp", fmus["ramp"]), Component("stair", fmus["terminate"], case.parameters)]
    return simulate(components, [], case.stop, case.step, None, algorithm=case.algorithm,
                    output_interval=case.output_interval)


SYSTEMS = {"estimators": on_native(native_systems.estimators), "typed": on_native(native_systems.typed),
           "plant": on_ssd("sbw_plant_python.ssd", PLANT_RECORD, SINE),
           "closed loop, native": on_ssd("sbw_hil_native.ssd", None, SINE),
           "first order": first_order, "ramp and stair": ramp_and_stair}


@dataclass(frozen=True)
class Case:
    """One run of :data:`SYSTEMS` ``system``: ``rows`` samples, the last at ``last``; ``error``
    None for a complete run, else the texts the error must hold; ``stopped`` the time an FMU
    ended the simulation at."""

    system: str
    algorithm: str
    step: float
    stop: float
    rows: int
    last: float
    output_interval: float | None = None
    parameters: dict = field(default_factory=dict)
    error: tuple[str, ...] | None = None
    stopped: float | None = None


def failing(comp: str, function: str, status: int, t: float) -> tuple[str, ...]:
    """What the error of a deliberate failure holds: the step, the FMU, the call and its status
    (fmpy's wording), and the FMU's own message."""
    call = f"{comp}: {function} failed with status {status} ({STATUS[status]})"
    return f"in the step from t = {t:.9g} s: {call}", f"{comp}: deliberate failure"


BOTH = ("gauss-seidel", "jacobi")
MS = 1e-3
CASES = {
    # complete runs: every step sampled (Gauss-Seidel then merges the recording into the outputs'
    # gets), an interval that does not divide the run (the stop time is the last sample)
    **{a: Case("estimators", a, MS, 0.2, 201, 0.2) for a in BOTH},
    **{f"{a}, 7 ms": Case("estimators", a, MS, 0.2, 30, 0.2, output_interval=7e-3) for a in BOTH},
    **{f"{a}, 2 ms steps, 6 ms": Case("estimators", a, 2e-3, 0.3, 51, 0.3, output_interval=6e-3) for a in BOTH},
    "typed, gauss-seidel": Case("typed", "gauss-seidel", MS, 0.1, 101, 0.1),
    "typed, jacobi, 3 ms": Case("typed", "jacobi", MS, 0.1, 35, 0.1, output_interval=3e-3),
    # the plant on pythonfmu FMUs: 7 ms does not divide 0.6 s (85 intervals and 5 ms)
    **{f"plant, {a}, {oi}": Case("plant", a, MS, 0.6, 1 + -(-600 // round((oi or MS) / MS)), 0.6,
                                 output_interval=oi)
       for a, oi in [("gauss-seidel", None), ("jacobi", None), ("gauss-seidel", 3e-3), ("jacobi", 5e-3),
                     ("gauss-seidel", 7e-3), ("jacobi", 7e-3)]},
    **{f"closed loop, native, {a}, {oi}": Case("closed loop, native", a, MS, 0.6, 1 + -(-600 // round((oi or MS) / MS)),
                                               0.6, output_interval=oi)
       for a, oi in [("gauss-seidel", None), ("jacobi", None), ("gauss-seidel", 7e-3)]},
    # a doStep that fails with each status (a Discard without fmi2Terminated is a failure)
    **{f"doStep {STATUS[s]}, {a}": Case("estimators", a, MS, 0.2, 51, 0.05,
                                         parameters={"speed": {"fail_at": 0.0505, "fail_status": s}},
                                         error=failing("speed", "fmi2DoStep", s, 0.05))
       for s in (2, 3, 4) for a in BOTH},
    # a pythonfmu FMU's failing doStep (its state turns NaN)
    **{f"first order, NaN, {a}": Case("first order", a, FIRST_ORDER_H, 0.2, 6, 0.05, parameters={"nan_time": 0.05},
                                      error=("in the step from t = 0.05 s: m: fmi2DoStep",))
       for a in BOTH},
    # a get that fails after the FMU's step: the step's sample is not taken
    **{f"get {STATUS[s]}, {a}": Case("estimators", a, MS, 0.2, 51, 0.05,
                                      parameters={"steer": {"fail_get_at": 0.0505, "fail_status": s}},
                                      error=failing("steer", "fmi2GetReal", s, 0.05))
       for s in (2, 3, 4) for a in BOTH},
    # a set that fails once the pass-through is at 0.051 s: in Gauss-Seidel just before its doStep
    # in the next step; in Jacobi in the transfers after the step's sample (the sample is kept)
    **{f"set {STATUS[s]}, gauss-seidel": Case("estimators", "gauss-seidel", MS, 0.2, 52, 0.051,
                                              parameters={"hold": {"fail_set_at": 0.0505, "fail_status": s}},
                                              error=failing("hold", "fmi2SetReal", s, 0.051))
       for s in (2, 3, 4)},
    **{f"set {STATUS[s]}, jacobi": Case("estimators", "jacobi", MS, 0.2, 52, 0.051,
                                        parameters={"hold": {"fail_set_at": 0.0505, "fail_status": s}},
                                        error=failing("hold", "fmi2SetReal", s, 0.05))
       for s in (2, 3, 4)},
    # the recording's own get (the FMU is connected to nothing): the first sample due after it
    # is at 0.0505 s or later fails, the one at 0.06 s
    **{f"record get, {a}, 10 ms": Case("estimators", a, MS, 0.2, 6, 0.05, output_interval=1e-2,
                                       parameters={"lone": {"fail_get_at": 0.0505}},
                                       error=failing("lone", "fmi2GetReal", 3, 0.059))
       for a in BOTH},
    # every step sampled in Gauss-Seidel: the recorded value is among the outputs' gets
    "record get merged, gauss-seidel": Case("estimators", "gauss-seidel", MS, 0.2, 51, 0.05,
                                            parameters={"lone": {"fail_get_at": 0.0505}},
                                            error=failing("lone", "fmi2GetReal", 3, 0.05)),
    "typed, get in jacobi": Case("typed", "jacobi", MS, 0.1, 31, 0.03,
                                 parameters={"ramp": {"fail_get_at": 0.0305, "fail_status": 4}},
                                 error=failing("ramp", "fmi2GetReal", 4, 0.03)),
    # an FMU that ends the simulation at 0.1005 s, inside the step from 0.1 s: the others
    # complete that step, the last sample is at the FMU's time
    **{f"stop inside a step, {a}": Case("estimators", a, MS, 0.2, 102, 0.1005,
                                        parameters={"stair": {"period": 0.05025, "counter_max": 3}},
                                        stopped=0.1005)
       for a in BOTH},
    **{f"stop inside a step, {a}, 4 ms": Case("estimators", a, MS, 0.2, 27, 0.1005, output_interval=4e-3,
                                              parameters={"stair": {"period": 0.05025, "counter_max": 3}},
                                              stopped=0.1005)
       for a in BOTH},
    # events every 0.3 s, counter_max 4: the stair stops at 0.9 s, inside the step from 0.8 s,
    # between two samples 0.4 s apart
    **{f"ramp and stair, {a}, 0.4 s": Case("ramp and stair", a, 0.2, 3.0, 4, 0.9, output_interval=0.4,
                                           parameters={"period": 0.3, "counter_max": 4}, stopped=0.9)
       for a in BOTH},
}


def run_case(request, tmp_path, case: Case, stepper: str):
    return SYSTEMS[case.system](request.getfixturevalue, case, tmp_path / stepper)


@pytest.mark.parametrize("name", list(CASES))
def test_both_steppers_record_the_same_bits(request, tmp_path, monkeypatch, name):
    case = CASES[name]
    runs = {}
    for stepper in ("python", "compiled"):
        monkeypatch.setenv(stepping.LOOP_ENV, stepper)
        if stepper == "compiled":  # the compiled stepper must really run these FMUs, not fall back

            def no_python_stepper(*args):
                raise AssertionError("the Python stepper ran")

            monkeypatch.setattr(stepping.PythonStepper, "run", no_python_stepper)
        runs[stepper] = run_case(request, tmp_path, case, stepper)
    python, compiled = runs["python"], runs["compiled"]
    assert (compiled.complete, compiled.error) == (python.complete, python.error)
    assert compiled.metadata.get("stopped") == python.metadata.get("stopped")
    assert compiled.log == python.log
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
    if case.system in ("plant", "closed loop, native"):
        assert max(abs(compiled.columns["rack.steer_angle"])) > 0.01


@pytest.mark.parametrize("stepper", ["compiled", "python"])
def test_the_wall_time_limit_stops_either_stepper(plant_ssd, monkeypatch, stepper):
    monkeypatch.setenv(stepping.LOOP_ENV, stepper)
    with load_system(plant_ssd) as system:
        result = simulate_system(system, 600.0, 1e-3, record=PLANT_RECORD, parameters=SINE, timeout=0.5)
    assert not result.complete and result.error.startswith("timeout: ")
    stopped = result.columns["time"][-1]
    assert 0.0 < stopped < 600.0 and len(result.columns["time"]) == 1 + round(stopped / 1e-3)


# --- the program itself: the documented order of the calls, on the plan's arrays --------------

def fake_plan() -> ExecutionPlan:
    """Two FMUs: ``a`` feeds ``b``; ``b`` has one input batch, two output batches and a record
    batch. Their functions are at made-up addresses, never called."""
    def inst(name, address):
        return SimpleNamespace(name=name, do_step=DO_STEP(address), component_arg=ctypes.c_void_p(address + 1))

    def batch(owner, typ, address):
        vr, values = (ctypes.c_uint * 1)(address), (ctypes.c_double * 1)()
        return SimpleNamespace(typ=typ, inst=owner, get_fn=GET_SET(address), set_fn=GET_SET(address + 1), vr=vr,
                               values=values, n=1)

    a, b = inst("a", 0x1000), inst("b", 0x2000)
    a_y, b_u = batch(a, "Real", 0x1100), batch(b, "Real", 0x2100)
    units = (Unit("a", a, (), (), (), (a_y,), (), ()),
             Unit("b", b, (), (Copy(b_u, 0, a_y, 0),), (b_u,),
                  (batch(b, "Real", 0x2200), batch(b, "Integer", 0x2300)), (batch(b, "Real", 0x2400),), (0,)))
    return ExecutionPlan(units, Grid(0.0, 1.0, 1, 1), (), False, (), ())


def program_of(algorithm) -> StepProgram:
    return algorithm.program(fake_plan(), None)


def test_gauss_seidel_takes_inputs_steps_and_gives_outputs_fmu_by_fmu_then_samples():
    assert program_of(GaussSeidel()).listing() == [
        ("DO_STEP", 0, "fmi2DoStep", False), ("GET", 0, "fmi2GetReal", False),
        ("COPY", 1, "copy", False), ("SET", 1, "fmi2SetReal", False), ("DO_STEP", 1, "fmi2DoStep", False),
        ("GET", 1, "fmi2GetReal", False), ("GET", 1, "fmi2GetInteger", False),
        ("GET", 1, "fmi2GetReal", True), ("SAMPLE", -1, "sample", True)]


def test_jacobi_steps_all_gets_all_samples_then_transfers():
    assert program_of(Jacobi()).listing() == [
        ("DO_STEP", 0, "fmi2DoStep", False), ("DO_STEP", 1, "fmi2DoStep", False),
        ("GET", 0, "fmi2GetReal", False), ("GET", 1, "fmi2GetReal", False), ("GET", 1, "fmi2GetInteger", False),
        ("GET", 1, "fmi2GetReal", True), ("SAMPLE", -1, "sample", True),
        ("COPY", 1, "copy", False), ("SET", 1, "fmi2SetReal", False)]


def test_the_operations_hold_the_addresses_of_the_plans_functions_and_arrays():
    plan = fake_plan()
    program = GaussSeidel().program(plan, None)
    ops = [program.ops[i] for i in range(program.n)]
    a, b = plan.units
    address = ctypes.addressof
    assert [(op.do_step, op.component) for op in ops if op.kind == Op.DO_STEP] == [(0x1000, 0x1001),
                                                                                 (0x2000, 0x2001)]
    (s,) = [op for op in ops if op.kind == Op.SET]
    assert (s.get_set, s.component, s.a, s.b, s.n) == (0x2101, 0x2001, address(b.inputs[0].vr),
                                                       address(b.inputs[0].values), 1)
    (c,) = [op for op in ops if op.kind == Op.COPY]
    assert (c.a, c.b, c.n) == (address(b.inputs[0].values), address(a.outputs[0].values), 8)
    assert ops[-1].kind == Op.SAMPLE and [op.sampled for op in ops] == [0] * 7 + [1, 1]


def test_the_algorithms_are_the_ones_the_inputs_are_checked_against():
    assert tuple(BY_NAME) == ALGORITHMS
    assert GaussSeidel().records_with_outputs(Grid(0.0, 1.0, 4, 1))
    assert not GaussSeidel().records_with_outputs(Grid(0.0, 1.0, 4, 2))
    assert not Jacobi().records_with_outputs(Grid(0.0, 1.0, 4, 1))
