"""Tests of the FMU base class (fmu_src.runtime.slave_base) and the build step, on a tiny test model.

The test model (tests/fmu_models/first_order.py) is a first-order lag y' = (gain u - y) / tau
stepped exactly, so y(t) = gain u (1 - exp(-t / tau)) from y(0) = 0 is an answer that does not
come from the code under test; it also carries hidden state (a numpy Generator and a 2x2 matrix).
"""

from __future__ import annotations

import importlib.util
import math
import subprocess
import sys
import textwrap

import fmpy
import numpy as np
import pytest
from first_order_host import FMI2_ERROR, GAIN, MODEL_SCRIPT, H, Instance, analytic_y
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import FMU2Slave
from fmpy.validation import validate_fmu
from pythonfmu import Fmi2Slave

from fmu_src.builder.python_fmus import build_fmu
from fmu_src.runtime.slave_base import SbwSlave
from fmu_src.runtime.units import unit_exponents


def load_model_module():
    spec = importlib.util.spec_from_file_location("first_order_inprocess", MODEL_SCRIPT)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses look their module up there
    spec.loader.exec_module(module)
    return module


# --- modelDescription ---------------------------------------------------------------------

def test_model_description_validates(fmu_path):
    assert validate_fmu(str(fmu_path)) == []


def test_units_and_model_structure(model):
    md, _ = model
    units = {u.name: u for u in md.unitDefinitions}
    assert {"N", "s", "1", "N2"} <= set(units)
    assert (units["N"].baseUnit.kg, units["N"].baseUnit.m, units["N"].baseUnit.s) == (1, 1, -2)
    variables = {v.name: v for v in md.modelVariables}
    assert variables["tau"].unit == "s" and variables["y"].unit == "N"
    assert all(v.unit for v in md.modelVariables if v.type == "Real")
    assert variables["saturated"].variability == "discrete"
    assert variables["hold"].variability == "discrete"
    outputs = {v.name for v in md.modelVariables if v.causality == "output"}
    assert {u.variable.name for u in md.outputs} == outputs
    assert all(u.dependencies == [] for u in md.outputs)  # no direct feedthrough
    assert {u.variable.name for u in md.initialUnknowns} == outputs
    assert md.coSimulation.canGetAndSetFMUstate and md.coSimulation.canSerializeFMUstate


def test_unit_exponents():
    assert unit_exponents("N.m/A") == ({"kg": 1, "m": 2, "s": -2, "A": -1}, 1.0, 0.0)
    assert unit_exponents("m/s2") == ({"m": 1, "s": -2}, 1.0, 0.0)
    assert unit_exponents("N.s/m") == ({"kg": 1, "s": -1}, 1.0, 0.0)
    assert unit_exponents("1/m") == ({"m": -1}, 1.0, 0.0)
    assert unit_exponents("N/(m.s)") == ({"kg": 1, "s": -3}, 1.0, 0.0)
    assert unit_exponents("rad/(m.s)") == ({"rad": 1, "m": -1, "s": -1}, 1.0, 0.0)
    assert unit_exponents("kg.m2") == ({"kg": 1, "m": 2}, 1.0, 0.0)
    assert unit_exponents("Ohm") == ({"kg": 1, "m": 2, "s": -3, "A": -2}, 1.0, 0.0)
    assert unit_exponents("deg")[1] == pytest.approx(math.pi / 180)
    with pytest.raises(ValueError, match="furlong"):
        unit_exponents("furlong/s")


def test_unknown_unit_fails_the_build_not_the_constructor():
    class BadUnit(SbwSlave):
        def define_variables(self) -> None:
            self.add_output("y", 0.0, "furlong", "distance")

    slave = BadUnit(instance_name="bad")  # must not raise
    assert "furlong" in slave.log_queue[-1].msg
    with pytest.raises(RuntimeError, match="furlong"):
        slave.to_xml()


def test_guid_is_stable_across_builds(fmu_path, tmp_path):
    again = build_fmu(MODEL_SCRIPT, tmp_path)
    guid = fmpy.read_model_description(str(fmu_path)).guid
    assert fmpy.read_model_description(str(again)).guid == guid


# --- running ------------------------------------------------------------------------------

def test_simulate_default_experiment(fmu_path):
    result = fmpy.simulate_fmu(str(fmu_path))
    assert result["time"][-1] == pytest.approx(2.0)
    expected = [analytic_y(t) for t in result["time"]]
    np.testing.assert_allclose(result["y"], expected, rtol=0, atol=1e-12)
    assert result["step_count"][-1] == len(result) - 1


def test_many_instantiate_free_cycles(model):
    # fmpy's freeInstance() also unloads the shared library, so each cycle loads it anew.
    md, unzipdir = model
    vr_y = next(v.valueReference for v in md.modelVariables if v.name == "y")
    finals = []
    for _ in range(100):
        fmu = FMU2Slave(guid=md.guid, unzipDirectory=unzipdir,
                        modelIdentifier=md.coSimulation.modelIdentifier, instanceName="cycle")
        fmu.instantiate()
        fmu.setupExperiment(startTime=0.0)
        fmu.enterInitializationMode()
        fmu.exitInitializationMode()
        for n in range(5):
            fmu.doStep(currentCommunicationPoint=n * H, communicationStepSize=H)
        finals.append(fmu.getReal([vr_y])[0])
        fmu.terminate()
        fmu.freeInstance()
    assert len(set(finals)) == 1
    assert finals[0] == pytest.approx(analytic_y(5 * H), abs=1e-12)


def test_two_instances_are_independent(model):
    a, b = Instance(model, "a"), Instance(model, "b")
    a.init(gain=1.0)
    b.init(gain=3.0)
    for _ in range(20):
        ya = a.step()[0][0]
        yb = b.step()[0][0]
    assert ya == pytest.approx(analytic_y(20 * H, gain=1.0), abs=1e-12)
    assert yb == pytest.approx(analytic_y(20 * H, gain=3.0), abs=1e-12)
    a.free()
    b.free()


# --- FMU state ----------------------------------------------------------------------------

def test_restored_state_reproduces_the_run_exactly(model):
    inst = Instance(model)
    inst.init()
    inst.step(20)
    state = inst.fmu.getFMUstate()
    n_saved = inst.n
    first = inst.step(30)
    replays = []
    for _ in range(2):  # restoring twice from the same state must work
        inst.fmu.setFMUstate(state)
        inst.n = n_saved
        replays.append(inst.step(30))
    assert replays[0] == first and replays[1] == first  # bit-identical, noise included
    assert len({row[1] - row[0] for row in first}) > 1  # the hidden generator does matter

    data = inst.fmu.serializeFMUstate(state)
    copy_of_state = inst.fmu.deSerializeFMUstate(data)
    inst.fmu.setFMUstate(copy_of_state)
    inst.n = n_saved
    assert inst.step(30) == first
    inst.fmu.freeFMUstate(copy_of_state)
    inst.fmu.freeFMUstate(state)
    inst.free()


def _run_in_process(get_state, set_state) -> tuple[list, list]:
    module = load_model_module()
    slave = module.FirstOrder(instance_name="inprocess")
    slave.setup_experiment(0.0)
    slave.enter_initialization_mode()
    slave.exit_initialization_mode()
    for n in range(20):
        slave.do_step(n * H, H)
    state = get_state(slave)
    first = []
    for n in range(20, 50):
        slave.do_step(n * H, H)
        first.append((slave.y, slave.y_measured, slave.p11))
    set_state(slave, state)
    replay = []
    for n in range(20, 50):
        slave.do_step(n * H, H)
        replay.append((slave.y, slave.y_measured, slave.p11))
    return first, replay


def test_stock_pythonfmu_state_loses_hidden_state():
    """Why the base class saves everything: pythonfmu's own state misses the generator etc."""
    def stock_get(slave):  # plus the step clock, so that only the model's state is missing
        return Fmi2Slave._get_fmu_state(slave), slave._sbw_time

    def stock_set(slave, state):
        Fmi2Slave._set_fmu_state(slave, state[0])
        slave._sbw_time = state[1]

    first, replay = _run_in_process(stock_get, stock_set)
    assert replay != first
    first, replay = _run_in_process(SbwSlave._get_fmu_state, SbwSlave._set_fmu_state)
    assert replay == first


# --- errors -------------------------------------------------------------------------------

@pytest.mark.parametrize("value", [-1.0, math.nan])
def test_bad_parameter_fails_initialisation_with_a_message(model, value):
    inst = Instance(model)
    with pytest.raises(FMICallException) as info:
        inst.init(tau=value)
    assert info.value.status >= FMI2_ERROR  # pythonfmu 0.7.0 reports fmi2Fatal
    errors = [m for status, _, m in inst.logs if status == FMI2_ERROR]
    assert any("'tau'" in m and "(0.0, inf) s" in m for m in errors), inst.logs
    inst.fmu.reset()  # and the instance is usable again
    inst.init()
    assert inst.step()[0][0] == pytest.approx(analytic_y(H), abs=1e-12)
    inst.free()


def test_missing_package_is_a_readable_error(model):
    inst = Instance(model)
    inst.fmu.setupExperiment(startTime=0.0)
    inst.fmu.enterInitializationMode()
    inst.fmu.setString([inst.vr["extra_module"]], ["no_such_package_sbw"])
    with pytest.raises(FMICallException):
        inst.fmu.exitInitializationMode()
    assert "missing Python package 'no_such_package_sbw'" in inst.log_text()
    inst.free(terminate=False)


def test_nan_in_the_model_state_fails_the_step(model):
    inst = Instance(model)
    inst.init(nan_time=0.05)
    inst.step(5)
    with pytest.raises(FMICallException):
        inst.step()
    assert "output 'y' is nan after the step at t=0.05" in inst.log_text()
    with pytest.raises(FMICallException):  # and it stays failed until reset
        inst.step()
    assert "fmi2DoStep: not allowed in the state error" in inst.log_text()
    inst.free(terminate=False)


def test_bad_step_arguments_fail(model):
    inst = Instance(model)
    inst.init()
    with pytest.raises(FMICallException):
        inst.fmu.doStep(currentCommunicationPoint=0.0, communicationStepSize=-H)
    assert "step size" in inst.log_text()
    inst.fmu.reset()
    inst.init()
    inst.step(3)
    with pytest.raises(FMICallException):
        inst.fmu.doStep(currentCommunicationPoint=0.0, communicationStepSize=H)
    assert "does not match the end of the last step" in inst.log_text()
    inst.free(terminate=False)


def test_unknown_value_reference_is_an_error(model):
    """An unknown reference or a wrong type is fmi2Error, and (FMI 2.0) the instance is then in
    the state error until it is reset."""
    inst = Instance(model)
    calls = [
        lambda: inst.fmu.getReal([9999]),
        lambda: inst.fmu.getInteger([9999]),
        lambda: inst.fmu.getBoolean([9999]),
        lambda: inst.fmu.getString([9999]),
        lambda: inst.fmu.setReal([9999], [1.0]),
        lambda: inst.fmu.getReal([inst.vr["saturated"]]),  # wrong type
    ]
    for call in calls:
        inst.init()
        inst.logs.clear()
        with pytest.raises(FMICallException):
            call()
        assert "value reference 9999 (valid: 0.." in inst.log_text() or "is a bool" in inst.log_text()
        with pytest.raises(FMICallException):
            inst.step()
        assert "fmi2DoStep: not allowed in the state error" in inst.log_text()
        inst.fmu.reset()
    inst.init()  # after a reset the instance works again
    assert inst.step()[0][0] == pytest.approx(analytic_y(H), abs=1e-12)
    inst.free()


def test_process_survives_many_failed_calls(fmu_path):
    """pythonfmu 0.7.0 drops references on every Python exception; a few used to crash."""
    script = textwrap.dedent(f"""
        import fmpy
        from fmpy.fmi1 import FMICallException
        from fmpy.fmi2 import FMU2Slave
        md = fmpy.read_model_description({str(fmu_path)!r})
        unzipdir = fmpy.extract({str(fmu_path)!r})
        for cycle in range(3):
            fmu = FMU2Slave(guid=md.guid, unzipDirectory=unzipdir,
                            modelIdentifier=md.coSimulation.modelIdentifier, instanceName="x")
            fmu.instantiate(loggingOn=True)
            for _ in range(25):
                try:
                    fmu.getReal([9999])
                except FMICallException:
                    pass
            fmu.reset()  # the failed calls left it in the state error
            fmu.setupExperiment(startTime=0.0)
            fmu.enterInitializationMode()
            fmu.exitInitializationMode()
            fmu.doStep(0.0, 0.01)
            fmu.terminate()
            fmu.freeInstance()
        print("survived")
    """)
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                          timeout=120)
    assert done.returncode == 0, done.stderr[-2000:]
    assert "survived" in done.stdout


def test_reset_reproduces_the_first_run(model):
    inst = Instance(model)
    inst.init(gain=3.0)
    first = inst.step(25)
    inst.fmu.reset()
    inst.fmu.setupExperiment(startTime=0.0)
    inst.fmu.enterInitializationMode()  # values can be read from here on
    assert inst.fmu.getReal([inst.vr["gain"]]) == [GAIN]  # parameters back to defaults
    assert inst.fmu.getInteger([inst.vr["step_count"]]) == [0]
    inst.fmu.reset()
    inst.init(gain=3.0)
    assert inst.step(25) == first
    inst.fmu.reset()
    inst.init()
    assert inst.step(25)[-1][0] == pytest.approx(analytic_y(25 * H), abs=1e-12)
    inst.free()


def test_python_level_reset_restores_fresh_state():
    """For wrappers that call reset() on the object instead of re-creating it."""
    slave = load_model_module().FirstOrder(instance_name="py")
    slave.gain = 5.0
    slave.setup_experiment(0.0)
    slave.enter_initialization_mode()
    slave.exit_initialization_mode()
    slave.do_step(0.0, H)
    slave.reset()
    assert slave.gain == GAIN and slave.step_count == 0 and not hasattr(slave, "rng")


def test_batched_get_and_set_keep_every_check_on_a_repeated_batch():
    """get_real/set_real remember a checked list of references (the master repeats its batches
    every step): a repeated batch still reads current values, still names a value that is not a
    number, and still refuses a parameter after initialisation and a wrong type."""
    from fmu_src.runtime.slave_base import SlaveCallError

    module = load_model_module()
    slave = module.FirstOrder(instance_name="batch")
    vr = {v.name: v.value_reference for v in slave.vars.values()}
    for _ in range(2):  # the second call of each takes the remembered batch
        slave.set_real([vr["gain"], vr["u"]], [3.0, 0.5])
    assert (slave.gain, slave.u) == (3.0, 0.5)
    slave.setup_experiment(0.0)
    slave.enter_initialization_mode()
    slave.exit_initialization_mode()
    for _ in range(2):
        slave.do_step(slave._sbw_time, H)
        assert slave.get_real([vr["y"], vr["p11"], vr["y"]]) == [slave.y, slave.p11, slave.y]
        assert slave.get_integer([vr["step_count"]]) == [slave.step_count]
    with pytest.raises(SlaveCallError, match="parameter 'gain' is fixed after initialization"):
        slave.set_real([vr["gain"], vr["u"]], [4.0, 0.5])  # the same batch, remembered before init
    assert (slave.gain, slave.u) == (3.0, 0.5)  # all or nothing: u was not set either
    slave._sbw_state = "stepComplete"  # (each failure puts it in the state error; go on here)
    slave.set_real([vr["u"]], [0.25])
    slave.set_real([vr["u"]], [0.75])
    assert slave.u == 0.75
    with pytest.raises(SlaveCallError, match="is a int, not a float"):
        slave.get_real([vr["step_count"]])  # remembered as an Integer batch, not a Real one
    slave.y = None  # a model bug: the remembered batch must still name the variable
    with pytest.raises(SlaveCallError, match="cannot read 'y'"):
        slave.get_real([vr["y"], vr["p11"], vr["y"]])


def test_a_non_finite_output_is_named_after_the_fast_check():
    module = load_model_module()
    slave = module.FirstOrder(instance_name="finite")
    slave.setup_experiment(0.0)
    slave.enter_initialization_mode()
    slave.exit_initialization_mode()
    slave.do_step(0.0, H)
    slave.p11 = "text"  # not a number at all
    with pytest.raises(Exception, match="output 'p11' is 'text' after the step at t=0.01"):
        slave._check_outputs(0.01)
    slave.p11 = float("inf")
    with pytest.raises(Exception, match="output 'p11' is inf$"):
        slave._check_outputs()
