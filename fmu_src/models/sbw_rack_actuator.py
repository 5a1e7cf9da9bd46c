"""SbwRackActuator.fmu: the steer-by-wire steering machine (see docs/fmu-reference.md)."""

from pythonfmu.default_experiment import DefaultExperiment

from fmu_src.runtime.slave_base import SbwSlave
from fmu_src.runtime.state_schema import NORMAL_DRAWS, Fields, Maybe, Real


def _colored_noise(actuator, values):
    """The Gauss-Markov current noise of ``actuator`` (built at its first measurement), for the
    sample step ``values["h"]``: its correlation time and level are the parameters'."""
    from vehicle_models.sensors import GaussMarkov

    sp = actuator.sp
    return GaussMarkov(sp.current_colored_noise, sp.current_colored_time_constant, values["h"])


class SbwRackActuator(SbwSlave):
    """Rack with motor, friction and position control, and its current and position sensors."""

    description = (
        "SBW rack actuator: rack plus reflected motor and wheel inertia, Coulomb/Stribeck/viscous "
        "friction, PID rack-position control of the handwheel command, current loop, and a motor-"
        "current sensor with white, coloured, commutation-ripple noise, offset and quantisation"
    )
    default_experiment = DefaultExperiment(start_time=0.0, stop_time=2.0, step_size=1e-3)
    #: the motion and the controller's integral, the sensor's noise and the coloured noise
    #: process (its value and sample step: its factors follow from them and the parameters)
    state_schema = {
        "actuator": Fields("vehicle_models.rack:RackActuator", {
            **dict.fromkeys(("position", "velocity", "current", "integral"), Real()),
            "noise": NORMAL_DRAWS,
            "colored": Maybe(Fields("vehicle_models.sensors:GaussMarkov",
                                    {"value": Real(), "h": Real(0.0, SbwSlave.max_step_size, low_open=True)},
                                    build=_colored_noise)),
        }),
    }

    def define_variables(self) -> None:
        from vehicle_models.rack import CurrentSensorParameters, RackParameters
        from vehicle_models.steering import SteeringLinkage

        self.add_input("handwheel_angle", 0.0, "rad", "driver's handwheel angle (SBW command)")
        self.add_input("rack_force", 0.0, "N", "load force from the vehicle")
        for name, unit, doc in _OUTPUTS:
            self.add_output(name, 0.0, unit, doc)
        self.add_parameters_from(RackParameters)
        self.add_parameters_from(CurrentSensorParameters)
        self.add_parameters_from(SteeringLinkage)

    def initialize_model(self) -> None:
        from vehicle_models.rack import CurrentSensorParameters, RackActuator, RackParameters
        from vehicle_models.steering import SteeringLinkage

        self.actuator = RackActuator(
            self.collect(RackParameters), self.collect(CurrentSensorParameters), self.collect(SteeringLinkage)
        )
        self._publish(None)

    def step_model(self, current_time: float, step_size: float) -> None:
        self.actuator.advance(self.handwheel_angle, self.rack_force, step_size)
        self._publish(step_size)

    def _publish(self, sample_period: float | None) -> None:
        a = self.actuator
        self.steer_angle = a.steer_angle
        self.rack_position = a.measure_position()
        self.motor_current = a.measure_current(sample_period) if sample_period else a.current
        self.motor_current_true = a.current
        self.rack_position_true = a.position
        self.rack_velocity = a.velocity
        self.rack_position_reference = a.reference(self.handwheel_angle)


_OUTPUTS = (
    ("steer_angle", "rad", "actual road-wheel angle"),
    ("rack_position", "m", "measured rack displacement"),
    ("motor_current", "A", "measured motor current (noise model applied)"),
    ("motor_current_true", "A", "true motor current"),
    ("rack_position_true", "m", "true rack displacement"),
    ("rack_velocity", "m/s", "true rack velocity"),
    ("rack_position_reference", "m", "rack position demand l_arm theta / i_s"),
)
