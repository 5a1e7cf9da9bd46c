"""The shim's fast path for Real inputs and outputs (fmu_src/runtime/shim/fmi2_shim.c, fmu_src.runtime.fast_path).

After initialisation, fmi2GetReal of Real inputs and outputs and fmi2SetReal of Real inputs are
served by the shim from memory the Python slave shares with it, without a call into Python.
These tests count the slave's Python calls (by wrapping its methods on the instance, which is
where pythonfmu's wrapper looks them up) and check that the fast path gives the answers of the
checked path: the analytic first-order response, the same run with the fast path off
(``SBW_FMU_FAST_PATH=0``), FMU states, reset, and errors, after which every call is checked again.
"""

from __future__ import annotations

import gc
import math

import pytest
from first_order_host import GAIN, TAU, H, Instance, analytic_y
from fmpy.fmi1 import FMICallException

from fmu_src.runtime import fast_path, slave_base


def slave_of(name: str, besides=None):
    """The Python slave behind the FMU instance called ``name`` (the host runs it in-process);
    ``besides``: one to leave out (a slave that failed a call outlives its reset: see
    pythonfmu_070.ACTIVE)."""
    found = [o for o in gc.get_objects()
             if isinstance(o, slave_base.SbwSlave) and o.instance_name == name and o is not besides]
    assert len(found) == 1, found
    return found[0]


def count_calls(slave, *methods: str) -> dict[str, int]:
    counts = dict.fromkeys(methods, 0)
    for name in methods:
        method = getattr(slave, name)

        def counted(*args, _method=method, _name=name):
            counts[_name] += 1
            return _method(*args)

        setattr(slave, name, counted)  # pythonfmu looks the method up on the instance
    return counts


def test_real_inputs_and_outputs_skip_python_after_initialisation(model):
    inst = Instance(model, "fast1")
    slave = slave_of("fast1")
    assert slave._sbw_mirror is not None and not slave._sbw_mirror.block.fast
    calls = count_calls(slave, "get_real", "set_real", "get_boolean", "set_boolean")
    inst.init(u=1.0)
    assert calls == {"get_real": 0, "set_real": 1, "get_boolean": 0, "set_boolean": 0}  # the checked path
    assert slave._sbw_mirror.block.fast
    vr = inst.vr
    y10 = analytic_y(10 * H)
    for k in range(1, 21):
        u_k = 1.0 if k <= 10 else 0.5  # a step of the input at t = 0.1 s, set without Python
        inst.fmu.setReal([vr["u"]], [u_k])
        inst.fmu.doStep(currentCommunicationPoint=(k - 1) * H, communicationStepSize=H)
        y, u = inst.fmu.getReal([vr["y"], vr["u"]])
        decay = math.exp(-(k - 10) * H / TAU)
        expected = analytic_y(k * H) if k <= 10 else y10 * decay + GAIN * 0.5 * (1.0 - decay)
        assert y == pytest.approx(expected, abs=1e-12) and u == u_k
    # Booleans too: holding the state (an input) freezes y; saturated (an output) follows |y| > 1
    inst.fmu.setBoolean([vr["hold"]], [True])
    inst.fmu.doStep(currentCommunicationPoint=20 * H, communicationStepSize=H)
    assert inst.fmu.getReal([vr["y"]]) == [y] and inst.fmu.getBoolean([vr["hold"], vr["saturated"]]) == [True, y > 1]
    inst.fmu.setBoolean([vr["hold"]], [False])
    inst.fmu.setReal([vr["u"]], [1.0])
    for k in range(21, 200):
        inst.fmu.doStep(currentCommunicationPoint=k * H, communicationStepSize=H)
    assert inst.fmu.getBoolean([vr["saturated"]]) == [True]  # y -> gain u = 2
    assert calls == {"get_real": 0, "set_real": 1, "get_boolean": 0, "set_boolean": 0}
    # a batch with a parameter, or a non-Real, takes the checked path and sees the same values
    inst.fmu.setReal([vr["u"]], [0.75])
    assert inst.fmu.getReal([vr["u"], vr["gain"]]) == [0.75, 2.0]
    assert calls["get_real"] == 1
    assert inst.fmu.getInteger([vr["step_count"]]) == [200]
    inst.free()


def test_inputs_set_on_the_fast_path_reach_the_model_and_its_states(model):
    inst = Instance(model, "fast2")
    inst.init()
    vr = inst.vr
    inst.fmu.setReal([vr["u"]], [0.25])
    state = inst.fmu.getFMUstate()  # the state must hold u = 0.25, set without Python
    inst.fmu.setReal([vr["u"]], [4.0])
    inst.step(3)
    inst.fmu.setFMUstate(state)
    inst.n = 0  # the state's time
    assert inst.fmu.getReal([vr["u"]]) == [0.25]
    rows = inst.step(10)
    assert rows[-1][0] == pytest.approx(analytic_y(10 * H) * 0.25, abs=1e-12)
    inst.fmu.freeFMUstate(state)
    inst.free()


def test_after_an_error_every_call_is_checked_again(model):
    inst = Instance(model, "fast3")
    inst.init(nan_time=0.05)
    inst.step(5)
    with pytest.raises(FMICallException):
        inst.step()  # y becomes NaN: the step fails, and the instance is in the state error
    slave = slave_of("fast3")
    assert not slave._sbw_mirror.block.fast
    with pytest.raises(FMICallException):
        inst.fmu.setReal([inst.vr["u"]], [1.0])  # refused, as without the fast path
    assert "fmi2SetReal: not allowed in the state error" in inst.log_text()
    inst.fmu.reset()  # pythonfmu builds a new slave, which attaches a new mirror
    fresh = slave_of("fast3", besides=slave)
    assert fresh._sbw_mirror is not None and not fresh._sbw_mirror.block.fast
    inst.init()
    assert fresh._sbw_mirror.block.fast
    assert inst.step(4)[-1][0] == pytest.approx(analytic_y(4 * H), abs=1e-12)
    inst.free()


def test_the_fast_path_changes_no_result(plant_ssd, monkeypatch):
    """The plant's closed loop (three FMUs, 1 s) with and without the fast path: identical."""
    from sim_harness.cosim.master import simulate_system
    from sim_harness.cosim.ssp import load_system

    record = ["vehicle.feedback_torque_true", "vehicle.yaw_rate", "rack.motor_current", "rack.steer_angle",
              "driver.handwheel_angle", "vehicle.x"]
    parameters = {"driver.maneuver": "sine", "driver.sine_amplitude": 0.8, "driver.sine_frequency": 1.5,
                  "driver.sine_start_time": 0.1}
    runs = []
    for flag in ("1", "0"):
        monkeypatch.setenv(fast_path.FAST_PATH_ENV, flag)
        with load_system(plant_ssd) as system:
            result = simulate_system(system, 1.0, 1e-3, record=record, parameters=parameters)
        assert result.complete, result.error
        runs.append(result.columns)
    for name in ["time", *record]:
        assert runs[0][name].tolist() == runs[1][name].tolist(), name
    assert max(abs(runs[0]["rack.steer_angle"])) > 0.01  # the loop really moved
