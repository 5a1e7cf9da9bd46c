"""Driver.fmu: manoeuvres, open loop and closed loop (see docs/fmu-reference.md)."""

from pythonfmu.default_experiment import DefaultExperiment

from fmu_src.runtime.slave_base import SbwSlave
from fmu_src.runtime.state_schema import Fields, Real


class Driver(SbwSlave):
    """Open-loop steering profiles and an ISO 3888-1 double-lane-change path follower."""

    description = (
        "Driver of the SBW bench: sine, step, steady-circle ramp and CSV handwheel profiles, a "
        "pure-pursuit ISO 3888-1 double-lane-change path follower, and PI speed keeping"
    )
    default_experiment = DefaultExperiment(start_time=0.0, stop_time=10.0, step_size=1e-3)
    #: the steering lag's and the speed controller's states; the manoeuvre, its amplitudes and
    #: its csv table (read again from the file) are the parameters'
    state_schema = {"driver": Fields("vehicle_models.driver:Driver", {"handwheel": Real(), "speed_integral": Real()})}

    def define_variables(self) -> None:
        from vehicle_models.driver import DriverParameters

        self.add_input("x", 0.0, "m", "x position of the vehicle CG in the ground frame")
        self.add_input("y", 0.0, "m", "y position of the vehicle CG in the ground frame")
        self.add_input("yaw", 0.0, "rad", "vehicle yaw angle")
        self.add_input("vehicle_speed", 0.0, "m/s", "vehicle speed")
        self.add_output("handwheel_angle", 0.0, "rad", "handwheel command")
        self.add_output("accel_cmd", 0.0, "m/s2", "speed-keeping acceleration demand")
        self.add_output("path_lateral_reference", 0.0, "m", "lateral position of the DLC reference line at x")
        self.add_parameters_from(DriverParameters)

    def initialize_model(self) -> None:
        from vehicle_models.driver import Driver as DriverModel
        from vehicle_models.driver import DriverParameters

        self.driver = DriverModel(self.collect(DriverParameters))
        self.handwheel_angle = 0.0
        self.accel_cmd = 0.0
        self.path_lateral_reference = self.driver.reference(self.x)

    def step_model(self, current_time: float, step_size: float) -> None:
        self.handwheel_angle, self.accel_cmd = self.driver.step(
            current_time, step_size, self.x, self.y, self.yaw, self.vehicle_speed
        )
        self.path_lateral_reference = self.driver.reference(self.x)
