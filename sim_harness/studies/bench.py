"""The plant-only SBW bench: Driver -> SbwRackActuator -> VehiclePlant, closed loop.

The stepping order is the signal flow of the paper's HIL bench: the driver reacts to the
vehicle's pose, the steering machine to the driver's command and the rack load, the
vehicle to the road-wheel angle.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

from ..cosim.master import Component, RunResult, simulate
from ..cosim.ssp import load_system

#: the bench's SSP system; its connections are the bench's (one definition of the wiring)
SYSTEM_FILE = Path(__file__).resolve().parents[2] / "systems" / "sbw_plant.ssd"
PLANT_CONNECTIONS = tuple(load_system(SYSTEM_FILE, check_fmus=False).connections)

DEFAULT_RECORD = (
    "vehicle.x", "vehicle.y", "vehicle.yaw", "vehicle.vehicle_speed", "vehicle.yaw_rate",
    "vehicle.lateral_accel", "vehicle.rack_force", "vehicle.feedback_torque_true",
    "vehicle.vehicle_speed_true", "vehicle.yaw_rate_true", "vehicle.lateral_accel_true",
    "rack.steer_angle", "rack.rack_position", "rack.motor_current", "rack.motor_current_true",
    "driver.handwheel_angle", "driver.path_lateral_reference",
)  # fmt: skip


def plant_components(
    fmu_dir: str | Path,
    driver: Mapping[str, Any] | None = None,
    rack: Mapping[str, Any] | None = None,
    vehicle: Mapping[str, Any] | None = None,
) -> list[Component]:
    """The three plant FMUs from ``fmu_dir`` with parameter overrides, in stepping order."""
    fmu_dir = Path(fmu_dir)
    return [
        Component("driver", fmu_dir / "Driver.fmu", dict(driver or {})),
        Component("rack", fmu_dir / "SbwRackActuator.fmu", dict(rack or {})),
        Component("vehicle", fmu_dir / "VehiclePlant.fmu", dict(vehicle or {})),
    ]


def run_plant(
    fmu_dir: str | Path,
    stop_time: float,
    step_size: float = 1e-3,
    *,
    driver: Mapping[str, Any] | None = None,
    rack: Mapping[str, Any] | None = None,
    vehicle: Mapping[str, Any] | None = None,
    record=DEFAULT_RECORD,
    output_interval: float | None = None,
    algorithm: str = "gauss-seidel",
) -> RunResult:
    """Co-simulate the plant-only bench."""
    return simulate(
        plant_components(fmu_dir, driver, rack, vehicle),
        PLANT_CONNECTIONS,
        stop_time,
        step_size,
        record,
        output_interval=output_interval,
        algorithm=algorithm,
    )
