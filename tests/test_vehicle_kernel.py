"""The compiled kernels (vehicle_models/_kernels.c) against the Python equations.

The reference is :meth:`VehicleModel.derivatives_python` with :func:`rk4_step`, and
:meth:`RackActuator.advance_python`: the models as written in Python. The kernels must give the
same bits (``==``, not a tolerance) on random states that cover the branches (flat and uneven
road, rolling forward and backward, braking and driving, wheels lifted, slip-speed and
relaxation-length floors; the rack's current limit, cogging, Stribeck friction).
"""

from __future__ import annotations

import copy
import math
import pickle
import random
import zipfile

import pytest

from vehicle_models import kernels
from vehicle_models.plant import PlantSettings, VehiclePlantModel
from vehicle_models.rack import CurrentSensorParameters, RackActuator, RackParameters
from vehicle_models.road import RoadParameters, RoadProfile
from vehicle_models.sensors import VehicleSensorParameters
from vehicle_models.steering import KingpinGeometry, SteeringLinkage
from vehicle_models.tire import default_tire
from vehicle_models.vehicle import N_STATES, VehicleModel, VehicleOutputs, VehicleParameters, rk4_step

pytestmark = pytest.mark.skipif(kernels.compiled() is None, reason="kernels not built")


#: a banked road, raised roll centres and an IMU off every axis: every term of the roll, bank and IMU equations
TILTED = {"road_bank_angle": 0.12, "roll_centre_height_front": 0.06, "roll_centre_height_rear": 0.11,
          "imu_position_x": 0.4, "imu_position_y": -0.3, "imu_position_z": 0.25}  # fmt: skip


def model(road_class: int = 0, mu: float = 0.8, **changes) -> VehicleModel:
    bank = changes.pop("road_bank_angle", 0.0)
    road = RoadProfile(RoadParameters(road_class=road_class, mu=mu, road_seed=3, road_bank_angle=bank), 1.5)
    return VehicleModel(VehicleParameters(**changes), SteeringLinkage(), KingpinGeometry(), default_tire(), road, mu)


def random_state(rng: random.Random) -> list[float]:
    x = [rng.uniform(-0.3, 0.3) for _ in range(N_STATES)]
    x[0] = rng.choice((rng.uniform(-3.0, 45.0), rng.uniform(-0.5, 1.5)))  # near the slip floor too
    x[1], x[2] = rng.uniform(-3.0, 3.0), rng.uniform(-1.5, 1.5)
    x[3], x[4], x[5] = rng.uniform(-1e3, 1e3), rng.uniform(-1e3, 1e3), rng.uniform(-10.0, 10.0)
    x[6] = rng.uniform(-200.0, 2000.0)  # distance, negative too (road index wraps)
    x[11] = rng.uniform(-12.0, 12.0)  # up to lifted wheels
    x[12], x[13] = rng.uniform(-0.15, 0.15), rng.uniform(-2.0, 2.0)  # roll up to lifted wheels
    for j in (14, 16, 18, 20):
        x[j] = rng.uniform(-0.08, 0.08)
    for j in (15, 17, 19, 21):
        x[j] = rng.uniform(-1.0, 1.0)
    return x


@pytest.mark.parametrize(("road_class", "mu", "tilted"), [(0, 0.8, False), (3, 0.8, False), (5, 0.2, False),
                                                     (2, 1.2, False), (0, 0.8, True), (3, 1.0, True)])
def test_derivatives_are_bit_identical_to_the_python(road_class, mu, tilted):
    m = model(road_class, mu, **(TILTED if tilted else {}))
    assert m.backend == "c"
    rng = random.Random(road_class * 100 + int(mu * 10))
    lifted = 0
    for _ in range(4000):
        x = random_state(rng)
        delta, accel = rng.uniform(-0.6, 0.6), rng.uniform(-9.0, 4.0)
        ref_out, out = VehicleOutputs(), VehicleOutputs()
        ref = m.derivatives_python(x, delta, accel, ref_out)
        assert m.derivatives(x, delta, accel) == ref
        assert m.derivatives(x, delta, accel, out) == ref
        assert out == ref_out
        lifted += min(ref_out.fz) == 0.0
    assert lifted > 0  # the wheel-lift branch was exercised


@pytest.mark.parametrize("tilted", [False, True])
def test_integrate_is_bit_identical_to_rk4_steps_of_the_python(tilted):
    m = model(3, **(TILTED if tilted else {}))
    x = m.initial_state(25.0)
    ref = x
    for k in range(300):
        delta = 0.08 * math.sin(0.02 * k)
        ref = rk4_step(m.derivatives_python, ref, 2.5e-4, delta, -0.5)
        x = m.integrate(x, 2.5e-4, 1, delta, -0.5)
        assert x == ref
    assert m.integrate(x, 1e-3, 4, 0.01, 0.2) == m.integrate(m.integrate(x, 1e-3, 2, 0.01, 0.2), 1e-3, 2, 0.01, 0.2)
    assert m.integrate(x, 1e-3, 0, 0.01, 0.2) == x
    out, ref_out = VehicleOutputs(), VehicleOutputs()
    after = m.advance(x, 1e-3, 3, 0.02, -1.0, out)
    ref = x
    for _ in range(3):
        ref = rk4_step(m.derivatives_python, ref, 1e-3, 0.02, -1.0)
    m.derivatives_python(ref, 0.02, -1.0, ref_out)
    assert (after, out) == (ref, ref_out)


def test_the_plant_gives_the_same_run_on_either_backend(monkeypatch):
    def run() -> list[tuple]:
        plant = VehiclePlantModel(VehicleParameters(), SteeringLinkage(), KingpinGeometry(), default_tire(),
                                  RoadParameters(road_class=3, mu=0.5), VehicleSensorParameters(sensor_seed=7),
                                  PlantSettings(speed_init=18.0, solver_step=5e-4))
        rows = []
        for k in range(400):
            plant.advance(0.05 * math.sin(0.01 * k), 0.3, 1e-3)
            rows.append((*plant.state, plant.out.rack_force, plant.out.feedback_torque, *plant.measured))
        return plant.model.backend, rows

    backend_c, rows_c = run()
    monkeypatch.setenv(kernels.ENV, "python")
    backend_py, rows_py = run()
    assert (backend_c, backend_py) == ("c", "python")
    assert rows_c == rows_py


def test_the_kernel_copies_and_pickles_with_its_model():
    m = model(3)
    x = random_state(random.Random(5))
    for other in (copy.deepcopy(m), pickle.loads(pickle.dumps(m))):
        assert other.backend == "c"
        assert other.derivatives(x, 0.1, 0.0) == m.derivatives(x, 0.1, 0.0)
    assert copy.deepcopy(m.kernel) is m.kernel  # immutable: shared, not copied


def test_bad_arguments_are_refused_with_what_is_wrong():
    m = model()
    with pytest.raises(ValueError, match="x: expected 22 values, got 3"):
        m.kernel.derivatives([0.0, 1.0, 2.0], 0.0, 0.0)
    with pytest.raises(TypeError):
        m.kernel.integrate(m.initial_state(10.0), "h", 1, 0.0, 0.0)
    with pytest.raises(ValueError, match="tire: expected 53 values"):
        kernels.compiled().Kernel((1.0,) * 31, (1.0,) * 5, (1.0,) * 4, (1.0,) * 4, 1.0, None, (1.0,) * 6)
    with pytest.raises(ValueError, match="n_points = 0, allowed >= 1"):
        kernels.compiled().Kernel((1.0,) * 31, (1.0,) * 53, (1.0,) * 4, (1.0,) * 4, 1.0,
                               (1.0, 0, (), (), (), ()), (1.0,) * 6)
    with pytest.raises(RuntimeError, match="immutable"):
        m.kernel.__init__((1.0,) * 31, (1.0,) * 53, (1.0,) * 4, (1.0,) * 4, 1.0, None, (1.0,) * 6)


def test_python_backend_on_request(monkeypatch):
    monkeypatch.setenv(kernels.ENV, "python")
    assert model().backend == "python"
    assert model().kernel is None
    assert rack().compiled_advance is None


def test_the_vehicle_fmu_bundles_the_kernel_and_its_source(plant_fmus):
    with zipfile.ZipFile(plant_fmus["VehiclePlant"]) as z:
        names = z.namelist()
    assert "resources/vehicle_models/_kernels.c" in names
    assert any(n.startswith("resources/vehicle_models/_kernels.") and n.endswith(".so") for n in names)


def rack(**changes) -> RackActuator:
    return RackActuator(RackParameters(**changes), CurrentSensorParameters(noise_seed=4), SteeringLinkage())


@pytest.mark.parametrize("changes", [{}, {"max_current": 5.0}, {"cogging_torque": 0.05, "cogging_periods": 12},
                                     {"rack_solver_step": 3e-4, "static_friction": 600.0}])
def test_the_rack_integration_is_bit_identical_to_the_python(changes):
    compiled_rack, python_rack = rack(**changes), rack(**changes)
    assert compiled_rack.compiled_advance is not None
    rng = random.Random(11)
    peak = 0.0
    for k in range(1500):
        # handwheel sweeps past the current limit and back, load force steps and reverses
        theta = 3.0 * math.sin(0.004 * k) + rng.uniform(-0.02, 0.02)
        force = rng.choice((0.0, 2500.0, -4000.0)) + rng.uniform(-50.0, 50.0)
        duration = rng.choice((1e-3, 1e-3, 2e-3, 7.3e-4))
        compiled_rack.advance(theta, force, duration)
        python_rack.advance_python(theta, force, duration)
        assert (compiled_rack.position, compiled_rack.velocity, compiled_rack.current, compiled_rack.integral) == (
            python_rack.position, python_rack.velocity, python_rack.current, python_rack.integral)
        peak = max(peak, abs(python_rack.current))
    if "max_current" in changes:
        assert peak > 0.99 * changes["max_current"]  # the current limit's branch ran


def test_the_rack_kernel_refuses_bad_arguments():
    r = rack()
    with pytest.raises(ValueError, match="constants: expected 17 values, got 2"):
        r.compiled_advance((1.0, 2.0), (0.0,) * 4, 0.0, 0.0, 1e-4, 10)
    with pytest.raises(TypeError, match="rack_advance"):
        r.compiled_advance(r.kernel_constants, (0.0,) * 4, 0.0)


@pytest.mark.parametrize("block", [1, 3, 1024])
def test_block_noise_draws_are_the_single_draws(block):
    """The sensors draw their noise in blocks (NormalDraws): the same values as one numpy draw
    per sample, and a copy (an FMU state) continues the same sequence."""
    import numpy as np

    from vehicle_models.sensors import NormalDraws

    single = np.random.default_rng(99)
    expected = [float(single.standard_normal()) for _ in range(2500)]
    draws = NormalDraws(np.random.default_rng(99), block=block)
    got = [draws.draw() for _ in range(1200)]
    saved = copy.deepcopy(draws)
    got += [draws.draw() for _ in range(1300)]
    assert got == expected
    assert [saved.draw() for _ in range(1300)] == expected[1200:]
