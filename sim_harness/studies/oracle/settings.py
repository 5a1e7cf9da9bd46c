"""The oracle's settings and the plant parameters it reads: its state layout, its tuning
(:class:`OracleSettings`) and the sorting of plant FMU parameter names into parameter sets
(:class:`OracleParameters`). The method is described in docs/oracle.md."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, fields

from vehicle_models.params import from_mapping, quantity, validate
from vehicle_models.plant import PlantSettings
from vehicle_models.rack import CurrentSensorParameters, RackParameters
from vehicle_models.road import RoadParameters
from vehicle_models.sensors import VehicleSensorParameters
from vehicle_models.steering import KingpinGeometry, SteeringLinkage
from vehicle_models.tire import MagicFormulaTire
from vehicle_models.vehicle import VehicleParameters

STATE_NAMES = (
    "u", "v", "r", "alpha_fl", "alpha_fr", "alpha_rl", "alpha_rr",
    "ax_lag", "roll_angle", "roll_rate", "accel_cmd", "f_res", "current_noise_colored",
)  # fmt: skip
"""The oracle's state, in order (units: m/s, m/s, rad/s, rad x 4, m/s2, rad, rad/s, m/s2, N, A)."""

_PLANT_INDEX = (0, 1, 2, 7, 8, 9, 10, 11, 12, 13)
"""Where the first ten oracle states sit in the plant's state vector (vehicle.STATE_NAMES)."""

_ACCEL_CMD = len(_PLANT_INDEX)
"""Index of ``accel_cmd`` in the oracle's state (then ``f_res`` and the coloured current noise)."""

_ROAD_INDEX = (6, 14, 15, 16, 17, 18, 19, 20, 21)
"""The plant states the road drives: distance and the two front quarter cars (propagated at the mean)."""

IGNORED_PARAMETERS = frozenset({"speed_init", "sensor_seed", "noise_seed", "rack_solver_step"})
"""Plant FMU parameters accepted and ignored: the initial speed (the oracle starts from the first
sample's measurements), seeds and the rack's integration step. (``solver_step``, the vehicle's RK4
step, is used for the road part.)"""


@dataclass(frozen=True)
class OracleSettings:
    """Tuning of the oracle filter (process noise as spectral densities: Q = q dt)."""

    q_speed: float = quantity(1e-8, "m2/s3", "process noise of u", low=0.0, high=1e6)
    q_lateral_velocity: float = quantity(1e-7, "m2/s3", "process noise of v", low=0.0, high=1e6)
    q_yaw_rate: float = quantity(1e-8, "rad2/s3", "process noise of r", low=0.0, high=1e6)
    q_slip_angle: float = quantity(1e-8, "rad2/s", "process noise of each relaxed slip angle", low=0.0, high=1.0)
    q_lagged_accel: float = quantity(1e-5, "m2/s5", "process noise of ax_lag", low=0.0, high=1e6)
    q_roll_angle: float = quantity(1e-12, "rad2/s", "process noise of the roll angle", low=0.0, high=1.0)
    q_roll_rate: float = quantity(1e-6, "rad2/s3", "process noise of the roll rate", low=0.0, high=1e4)
    q_accel_cmd: float = quantity(0.1, "m2/s5", "random walk of the driver's acceleration demand", low=0.0, high=1e6)
    q_residual_force: float = quantity(0.0, "N2/s", "random walk of the residual rack force f_res", low=0.0, high=1e9)
    residual_force_init: float = quantity(1.0, "N", "initial std of f_res", low=0.0, high=1e5, low_open=True)
    rack_force_floor: float = quantity(
        100.0, "N", "white-noise equivalent of the rack channel's kinematic error", low=0.0, high=1e4, low_open=True
    )
    speed_noise_floor: float = quantity(
        1e-3, "m/s", "least std of the speed measurement", low=0.0, high=1.0, low_open=True
    )
    yaw_rate_noise_floor: float = quantity(
        1e-4, "rad/s", "least std of the yaw-rate measurement", low=0.0, high=1.0, low_open=True
    )
    lateral_accel_noise_floor: float = quantity(
        1e-3, "m/s2", "least std of the a_y measurement", low=0.0, high=10.0, low_open=True
    )
    colored_noise_floor: float = quantity(
        1e-3, "A", "least std of the Gauss-Markov current state", low=0.0, high=10.0, low_open=True
    )
    sigma_alpha: float = quantity(0.5, "1", "alpha of MerweScaledSigmaPoints", low=0.0, high=1.0, low_open=True)
    sigma_beta: float = quantity(2.0, "1", "beta of MerweScaledSigmaPoints", low=0.0, high=10.0)
    sigma_kappa: float = quantity(0.0, "1", "kappa of MerweScaledSigmaPoints", low=-20.0, high=20.0)
    min_speed: float = quantity(2.0, "m/s", "the filter starts at this measured speed", low=1.0, high=50.0)
    speed_hysteresis: float = quantity(
        0.5, "m/s", "a running filter stands down below min_speed minus this", low=0.0, high=1.0
    )
    low_speed_bandwidth: float = quantity(
        40.0, "rad/s", "low pass of the rack channel used below min_speed", low=0.0, high=1e4, low_open=True
    )

    def __post_init__(self) -> None:
        validate(self)


def _split_overrides(overrides: Mapping[str, object]) -> dict[type, dict[str, object]]:
    """Sort plant FMU parameter names (and OracleSettings fields) into their parameter sets."""
    sets = (
        VehicleParameters,
        SteeringLinkage,
        KingpinGeometry,
        VehicleSensorParameters,
        RoadParameters,
        RackParameters,
        CurrentSensorParameters,
        OracleSettings,
    )
    owner = {f.name: cls for cls in sets for f in fields(cls)}
    tire_names = {f.name for f in fields(MagicFormulaTire)}
    out: dict[type, dict[str, object]] = {cls: {} for cls in (*sets, MagicFormulaTire)}
    for key, value in overrides.items():
        if key in IGNORED_PARAMETERS:
            continue
        if key.startswith("tire_") and key[5:] in tire_names:
            out[MagicFormulaTire][key[5:]] = value
        elif key in owner:
            out[owner[key]][key] = value
        else:
            raise TypeError(f"OracleEstimator: unknown parameter {key!r} (plant FMU or OracleSettings names)")
    return out


@dataclass(frozen=True)
class OracleParameters:
    """What the oracle knows of the plant: the true ``mu``, the plant's parameter sets (their
    defaults, or the overrides given under the plant FMUs' names), the vehicle's RK4 step for the
    road part, and the filter's :class:`OracleSettings`."""

    mu: float
    solver_step: float
    vehicle: VehicleParameters
    linkage: SteeringLinkage
    kingpin: KingpinGeometry
    tire: MagicFormulaTire
    sensors: VehicleSensorParameters
    road: RoadParameters
    rack: RackParameters
    current_sensor: CurrentSensorParameters
    settings: OracleSettings

    @classmethod
    def from_overrides(cls, mu: float, overrides: Mapping[str, object]) -> OracleParameters:
        """Check ``mu`` and read the overrides (see :class:`OracleEstimator`): an unknown name is a
        ``TypeError``, a value out of its range a ``ParameterError`` naming the range."""
        if isinstance(mu, bool) or not isinstance(mu, (int, float)) or not 0.0 < mu <= 1.5:
            raise ValueError(f"mu = {mu!r}: expected a number in (0, 1.5]")
        overrides = dict(overrides)
        solver_step = PlantSettings(solver_step=overrides.pop("solver_step", PlantSettings().solver_step)).solver_step
        groups = _split_overrides(overrides)
        mu = float(mu)
        return cls(
            mu=mu,
            solver_step=solver_step,
            vehicle=from_mapping(VehicleParameters, groups[VehicleParameters]),
            linkage=from_mapping(SteeringLinkage, groups[SteeringLinkage]),
            kingpin=from_mapping(KingpinGeometry, groups[KingpinGeometry]),
            tire=from_mapping(MagicFormulaTire, groups[MagicFormulaTire], prefix="tire_"),
            sensors=from_mapping(VehicleSensorParameters, groups[VehicleSensorParameters]),
            road=from_mapping(RoadParameters, {**groups[RoadParameters], "mu": mu}),
            rack=from_mapping(RackParameters, groups[RackParameters]),
            current_sensor=from_mapping(CurrentSensorParameters, groups[CurrentSensorParameters]),
            settings=from_mapping(OracleSettings, groups[OracleSettings]),
        )
