"""The master's compiled stepping loop (sim_harness/cosim/_stepper.c) against its Python loop.

Both make the same FMI calls in the same order, so every recorded value must be identical
(``==``), for Gauss-Seidel, Jacobi and a recording interval of several steps; a failing FMU
must stop both at the same step with the same message; the wall-time limit must stop both.
``SBW_MASTER_LOOP=python`` selects the Python loop.
"""

from __future__ import annotations

import importlib.util
import math

import pytest
from first_order_host import H

from sim_harness.cosim import stepping
from sim_harness.cosim.master import Component, simulate, simulate_system
from sim_harness.cosim.ssp import load_system

pytestmark = pytest.mark.skipif(importlib.util.find_spec("sim_harness.cosim._stepper") is None,
                                reason="the compiled loop is not built")

RECORD = ["vehicle.feedback_torque_true", "vehicle.yaw_rate", "vehicle.fz_fl", "rack.motor_current",
          "rack.steer_angle", "driver.handwheel_angle", "vehicle.x"]
SINE = {"driver.maneuver": "sine", "driver.sine_amplitude": 0.8, "driver.sine_frequency": 1.5,
        "driver.sine_start_time": 0.1}


def both_loops(monkeypatch, run):
    results = {}
    for loop in ("python", "compiled"):
        monkeypatch.setenv(stepping.LOOP_ENV, loop)
        results[loop] = run()
    return results["python"], results["compiled"]


@pytest.mark.parametrize(("algorithm", "output_interval"), [("gauss-seidel", None), ("jacobi", None),
                                                             ("gauss-seidel", 3e-3), ("jacobi", 5e-3),
                                                             ("gauss-seidel", 7e-3), ("jacobi", 7e-3)])
def test_the_compiled_loop_records_exactly_what_the_python_loop_does(plant_ssd, monkeypatch, algorithm,
                                                                     output_interval):
    def run():
        with load_system(plant_ssd) as system:
            return simulate_system(system, 0.6, 1e-3, record=RECORD, algorithm=algorithm, parameters=SINE,
                                   output_interval=output_interval)

    python, compiled = both_loops(monkeypatch, run)
    assert python.complete and compiled.complete, (python.error, compiled.error)
    # t0, every interval, and the stop time (7 ms does not divide 0.6 s: 85 intervals and 5 ms)
    assert len(compiled.columns["time"]) == 1 + math.ceil(round(0.6 / 1e-3) / round((output_interval or 1e-3) / 1e-3))
    assert compiled.columns["time"][-1] == 600 * 1e-3
    for name in ["time", *RECORD]:
        assert compiled.columns[name].tolist() == python.columns[name].tolist(), name
    assert max(abs(compiled.columns["rack.steer_angle"])) > 0.01  # the loop really moved


def test_a_failing_fmu_stops_both_loops_at_the_same_step_with_the_same_message(fmu_path, monkeypatch):
    def run():
        return simulate([Component("m", fmu_path, {"nan_time": 0.05})], [], 0.2, H, ["m.y", "m.u"])

    python, compiled = both_loops(monkeypatch, run)
    assert not compiled.complete and not python.complete
    assert compiled.error == python.error
    assert "in the step from t = 0.05 s: m: fmi2DoStep" in compiled.error
    assert compiled.columns["time"].tolist() == python.columns["time"].tolist()
    assert compiled.columns["m.y"].tolist() == python.columns["m.y"].tolist()


def test_the_wall_time_limit_stops_the_compiled_loop(plant_ssd, monkeypatch):
    monkeypatch.setenv(stepping.LOOP_ENV, "compiled")
    with load_system(plant_ssd) as system:
        result = simulate_system(system, 600.0, 1e-3, record=RECORD, parameters=SINE, timeout=0.5)
    assert not result.complete and result.error.startswith("timeout: ")
    stopped = result.columns["time"][-1]
    assert 0.0 < stopped < 600.0 and len(result.columns["time"]) == 1 + round(stopped / 1e-3)
