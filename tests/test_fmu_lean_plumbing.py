"""The lean per-step plumbing of the Python FMUs: the mirror's generated ``pull`` and
``push_outputs`` (fmu_src.runtime.fast_path) and the checks of ``SbwSlave.do_step``, in this process.

The answers come from the slave's attributes read by plain Python (``struct`` bytes of each
value, ``math.isfinite`` name by name) and from the documented rules (a step size in
(0, max_step_size], a communication point within 1e-9 s plus 4 ulps of the last step's end),
not from the code under test. The FMUs behind the shim are covered by test_fmu_fast_path.py.
"""

from __future__ import annotations

import math
import re
import struct

import pytest

from fmu_src.models.vehicle_plant import VehiclePlant
from fmu_src.runtime.fast_path import Mirror
from fmu_src.runtime.slave_base import SbwSlave
from fmu_src.runtime.values import SlaveCallError


class Plant(VehiclePlant):
    """VehiclePlant (two inputs, 33 Real outputs in one run: two packed pieces) with a no-op step."""

    def step_model(self, current_time: float, step_size: float) -> None:
        pass


class Keywords(SbwSlave):
    """Variables named as Python keywords, Booleans, and Real outputs in two runs."""

    def define_variables(self) -> None:
        self.add_output("lambda", 0.0, "m", "a keyword as a name")
        self.add_input("u", 0.0, "m", "input")
        self.add_input("class", False, "", "a keyword Boolean input")
        self.add_output("y", 0.0, "m", "copy of u")
        self.add_output("flag", False, "", "class as an output")
        self.add_parameter("gap", 1.0, "m", "a parameter between the outputs")
        self.add_output("z", 0.0, "m", "after the gap")

    def step_model(self, current_time: float, step_size: float) -> None:
        setattr(self, "lambda", self.u * 2.0)
        self.y = self.u
        self.flag = getattr(self, "class")
        self.z = -self.u


def started(cls: type) -> tuple[SbwSlave, Mirror]:
    """An initialised slave of ``cls`` with a mirror switched on, as behind the shim."""
    slave = cls(instance_name="lean")
    slave.setup_experiment(0.0)
    slave.enter_initialization_mode()
    slave.exit_initialization_mode()
    mirror = Mirror(slave)
    slave._sbw_mirror = mirror
    slave._mirror_on()
    assert mirror.on and mirror.block.fast
    return slave, mirror


def refs(slave: SbwSlave) -> dict[str, int]:
    return {name: var.value_reference for name, var in slave._sbw_by_name.items()}


def real_outputs(slave: SbwSlave) -> list[str]:
    return [n for n, i in slave._sbw_info.items() if i.causality == "output" and i.kind is float]


def assert_mirrored(slave: SbwSlave, mirror: Mirror) -> None:
    """Every Real output's slot holds its attribute's bits, every Boolean output 1 or 0."""
    ref = refs(slave)
    for name in real_outputs(slave):
        assert struct.pack("d", mirror.values[ref[name]]) == struct.pack("d", getattr(slave, name)), name
    for name, info in slave._sbw_info.items():
        if info.causality == "output" and info.kind is bool:
            assert mirror.booleans[ref[name]] == (1 if getattr(slave, name) else 0), name


def test_outputs_reach_the_shared_memory_bit_for_bit():
    slave, mirror = started(Plant)
    names = real_outputs(slave)
    assert len(names) == 33
    values = [-0.0, 5e-324, 1.7976931348623157e308, -2.5, 0.1, 1e-300, 3]  # an int as well
    for k, name in enumerate(names):
        setattr(slave, name, values[k % len(values)] * (1 if k % 2 else -1))
    assert mirror.push_outputs(slave) is True
    assert_mirrored(slave, mirror)


@pytest.mark.parametrize("position", [0, 13, 23, 24, 32])  # both packed pieces, their ends
@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_a_non_finite_output_anywhere_is_caught_and_named(position, bad):
    slave, mirror = started(Plant)
    name = real_outputs(slave)[position]
    setattr(slave, name, bad)
    assert mirror.push_outputs(slave) is False
    with pytest.raises(SlaveCallError, match=f"output '{name}' is {bad!r}"):
        slave._check_outputs()


def test_finite_outputs_whose_sum_overflows_pass():
    slave, mirror = started(Plant)
    for name in real_outputs(slave)[:5]:
        setattr(slave, name, 1.5e308)  # their sum is inf, every value is finite
    assert mirror.push_outputs(slave) is True
    assert_mirrored(slave, mirror)


@pytest.mark.parametrize("bad", ["text", None, [1.0]])
def test_an_output_that_is_not_a_number_fails_the_push(bad):
    slave, mirror = started(Plant)
    slave.yaw = bad
    assert mirror.push_outputs(slave) is False
    with pytest.raises(SlaveCallError, match=re.escape(f"output 'yaw' is {bad!r}")):
        slave._check_outputs()


def test_inputs_booleans_keywords_and_runs():
    slave, mirror = started(Keywords)
    ref = refs(slave)
    real = sorted(ref[name] for name in real_outputs(slave))
    assert any(b - a > 1 for a, b in zip(real, real[1:], strict=False))  # the Real outputs are in more than one run
    mirror.values[ref["u"]] = 0.3
    mirror.booleans[ref["class"]] = 7  # any non-zero int32 the shim wrote is True
    for k in range(3):
        assert slave.do_step(k * 1e-3, 1e-3) is True
    assert slave.u == 0.3 and getattr(slave, "class") is True
    assert (getattr(slave, "lambda"), slave.y, slave.z, slave.flag) == (0.6, 0.3, -0.3, True)
    assert_mirrored(slave, mirror)
    mirror.booleans[ref["class"]] = 0
    slave.do_step(3e-3, 1e-3)
    assert slave.flag is False and mirror.booleans[ref["flag"]] == 0


def test_a_property_cannot_be_mirrored():
    class Shadowed(Keywords):
        y = property(lambda self: 1.0, lambda self, value: None)

    slave = Shadowed(instance_name="shadowed")
    with pytest.raises(ValueError, match="'y' is not a plain attribute"):
        Mirror(slave)


@pytest.mark.parametrize("size", [0.0, -1e-3, math.nan, math.inf, -math.inf, 1.0 + 1e-12])
def test_do_step_refuses_a_step_size_outside_its_range(size):
    slave, _ = started(Plant)
    with pytest.raises(SlaveCallError, match="communication step size .* must be > 0 and at most 1.0 s"):
        slave.do_step(0.0, size)
    assert slave._sbw_state == "error"


def test_do_step_accepts_the_largest_step():
    slave, _ = started(Plant)
    assert slave.do_step(0.0, Plant.max_step_size) is True


@pytest.mark.parametrize("expected", [0.0, 0.5, -0.75, 100.0, -3e4])
@pytest.mark.parametrize("offset", [0.9, -0.9, 1.1, -1.1, math.nan, math.inf, -math.inf])
def test_do_step_holds_the_communication_point_to_its_tolerance(expected, offset):
    slave, _ = started(Plant)
    slave._sbw_time = expected
    tolerance = 1e-9 + 4 * math.ulp(expected)  # absolute, plus the rounding of t0 + k h
    point = expected + offset * tolerance if math.isfinite(offset) else offset
    if math.isfinite(offset) and abs(offset) < 1.0:
        assert slave.do_step(point, 1e-3) is True
        assert slave._sbw_time == point + 1e-3
    else:
        with pytest.raises(SlaveCallError, match="does not match the end of the last step"):
            slave.do_step(point, 1e-3)


def test_do_step_keeps_the_state_chart():
    slave = Plant(instance_name="chart")
    with pytest.raises(SlaveCallError, match="fmi2DoStep: not allowed in the state instantiated"):
        slave.do_step(0.0, 1e-3)
    with pytest.raises(SlaveCallError, match="not allowed in the state error .* reset it"):
        slave.do_step(0.0, 1e-3)
