"""VehiclePlant.fmu: the vehicle that stands in for CarSim (see docs/fmu-reference.md)."""

from pythonfmu.default_experiment import DefaultExperiment

from fmu_src.runtime.slave_base import SbwSlave
from fmu_src.runtime.state_schema import NORMAL_DRAWS, Fields, Items, Real


class VehiclePlant(SbwSlave):
    """Planar vehicle with Magic-Formula tires, uneven road, steering geometry and sensors."""

    description = (
        "Vehicle plant of the SBW bench: planar two-track dynamics with body roll, MF 5.2 tires, "
        "ISO 8608 road with bank, "
        "front quarter cars, kingpin geometry to rack force and true steering feedback torque, "
        "speed / yaw-rate / lateral-acceleration sensors"
    )
    default_experiment = DefaultExperiment(start_time=0.0, stop_time=5.0, step_size=1e-3)
    #: the 22 states of vehicle_models.vehicle.STATE_NAMES, the outputs of the last model
    #: evaluation, the measured signals and the sensors' noise; the vehicle model, its tire,
    #: road tables and compiled kernel, and the settings are the parameters'
    state_schema = {
        "plant": Fields("vehicle_models.plant:VehiclePlantModel", {
            "state": Items(Real()),  # as many as the rebuilt model's initial state
            "out": Fields("vehicle_models.vehicle:VehicleOutputs", {
                **dict.fromkeys(("accel_x", "accel_y", "accel_y_imu", "front_grip_utilization"), Real()),
                **dict.fromkeys(("fz", "fy", "mz"), Items(Real(), 4, kind=tuple)),
                **dict.fromkeys(("kingpin_moment", "rack_force", "feedback_torque"), Real()),
            }),
            "measured": Items(Real(), 3, kind=tuple),
            "noise": NORMAL_DRAWS,
        }),
    }

    def define_variables(self) -> None:
        from vehicle_models.plant import PlantSettings
        from vehicle_models.road import RoadParameters
        from vehicle_models.sensors import VehicleSensorParameters
        from vehicle_models.steering import KingpinGeometry, SteeringLinkage
        from vehicle_models.tire import default_tire
        from vehicle_models.vehicle import VehicleParameters

        self.add_input("steer_angle", 0.0, "rad", "actual road-wheel angle from the rack")
        self.add_input("accel_cmd", 0.0, "m/s2", "longitudinal acceleration demand from the driver")
        for name, unit, doc in _OUTPUTS:
            self.add_output(name, 0.0, unit, doc)
        parameter_sets = (VehicleParameters, SteeringLinkage, KingpinGeometry, RoadParameters,
                          VehicleSensorParameters, PlantSettings)
        for cls in parameter_sets:
            self.add_parameters_from(cls)
        self.add_parameters_from(default_tire(), prefix="tire_")
        self.add_parameter("tire_file", "", "-", "TIR file that replaces all tire_* coefficients (empty: use them; "
                           f"allowed a path of at most {self.max_string_bytes} bytes)")

    def initialize_model(self) -> None:
        from vehicle_models.plant import PlantSettings, VehiclePlantModel
        from vehicle_models.road import RoadParameters
        from vehicle_models.sensors import VehicleSensorParameters
        from vehicle_models.steering import KingpinGeometry, SteeringLinkage
        from vehicle_models.tire import MagicFormulaTire, read_tir
        from vehicle_models.vehicle import VehicleParameters

        tire = read_tir(self.tire_file) if self.tire_file else self.collect(MagicFormulaTire, "tire_")
        self.plant = VehiclePlantModel(
            self.collect(VehicleParameters),
            self.collect(SteeringLinkage),
            self.collect(KingpinGeometry),
            tire,
            self.collect(RoadParameters),
            self.collect(VehicleSensorParameters),
            self.collect(PlantSettings),
        )
        self._publish()

    def step_model(self, current_time: float, step_size: float) -> None:
        self.plant.advance(self.steer_angle, self.accel_cmd, step_size)
        self._publish()

    def _publish(self) -> None:
        p = self.plant
        x, o = p.state, p.out
        self.rack_force = o.rack_force
        self.feedback_torque_true = o.feedback_torque
        self.vehicle_speed, self.yaw_rate, self.lateral_accel = p.measured
        self.x, self.y, self.yaw = x[3], x[4], x[5]
        self.vehicle_speed_true = x[0]
        self.yaw_rate_true = x[2]
        self.lateral_accel_true = o.accel_y
        self.lateral_velocity = x[1]
        self.longitudinal_accel = o.accel_x
        self.kingpin_moment = o.kingpin_moment
        self.fz_fl, self.fz_fr, self.fz_rl, self.fz_rr = o.fz
        self.fy_fl, self.fy_fr, self.fy_rl, self.fy_rr = o.fy
        self.mz_fl, self.mz_fr = o.mz[0], o.mz[1]
        self.slip_angle_fl, self.slip_angle_fr = x[7], x[8]
        self.slip_angle_rl, self.slip_angle_rr = x[9], x[10]
        self.distance = x[6]
        self.roll_angle, self.roll_rate = x[12], x[13]
        self.front_grip_utilization_true = o.front_grip_utilization
        self.lateral_accel_imu_true = o.accel_y_imu


_OUTPUTS = (
    ("rack_force", "N", "true load force of the front tires on the rack (truth)"),
    ("feedback_torque_true", "N.m", "true steering feedback torque T_std (truth)"),
    ("vehicle_speed", "m/s", "measured longitudinal speed"),
    ("yaw_rate", "rad/s", "measured yaw rate"),
    ("lateral_accel", "m/s2", "measured lateral acceleration (IMU on the sprung mass: gravity through roll and bank)"),
    ("x", "m", "x position of the CG in the ground frame"),
    ("y", "m", "y position of the CG in the ground frame"),
    ("yaw", "rad", "yaw angle"),
    ("vehicle_speed_true", "m/s", "true longitudinal speed"),
    ("yaw_rate_true", "rad/s", "true yaw rate"),
    ("lateral_accel_true", "m/s2", "true lateral acceleration at the CG (sum of tire lateral forces / m)"),
    ("lateral_velocity", "m/s", "true lateral velocity at the CG"),
    ("longitudinal_accel", "m/s2", "true longitudinal acceleration at the CG"),
    ("kingpin_moment", "N.m", "resisting moment of both front wheels about their kingpins"),
    ("fz_fl", "N", "vertical load, front left"),
    ("fz_fr", "N", "vertical load, front right"),
    ("fz_rl", "N", "vertical load, rear left"),
    ("fz_rr", "N", "vertical load, rear right"),
    ("fy_fl", "N", "lateral tire force, front left"),
    ("fy_fr", "N", "lateral tire force, front right"),
    ("fy_rl", "N", "lateral tire force, rear left"),
    ("fy_rr", "N", "lateral tire force, rear right"),
    ("mz_fl", "N.m", "tire aligning moment, front left"),
    ("mz_fr", "N.m", "tire aligning moment, front right"),
    ("slip_angle_fl", "rad", "relaxed slip angle, front left"),
    ("slip_angle_fr", "rad", "relaxed slip angle, front right"),
    ("slip_angle_rl", "rad", "relaxed slip angle, rear left"),
    ("slip_angle_rr", "rad", "relaxed slip angle, rear right"),
    ("distance", "m", "distance travelled"),
    ("roll_angle", "rad", "roll angle of the sprung mass relative to the road (ISO 8855: right side down > 0)"),
    ("roll_rate", "rad/s", "roll rate of the sprung mass relative to the road"),
    ("front_grip_utilization_true", "1", "|Fy_fl + Fy_fr| over the sum of the front tires' Magic-Formula peak forces"),
    ("lateral_accel_imu_true", "m/s2", "noise-free, bias-free IMU lateral reading (the measured one without errors)"),
)
