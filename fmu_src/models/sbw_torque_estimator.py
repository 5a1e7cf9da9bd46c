"""SbwTorqueEstimator.fmu: the product, the fusion estimator of steering feedback torque.

Runs :class:`sbw_estimator.estimator.FusionEstimator` (DR, DO, the product's fusion and the
paper's Kalman fusion) once per
communication step on the inputs set before the step; the outputs after ``doStep(t, h)`` are
the estimates from the samples at ``t`` (docs/fmu-reference.md). Parameters are the fields of
:class:`sbw_estimator.params.EstimatorParameters`, with the calibrated defaults shipped in
the FMU (``resources/sbw_estimator/data/``), and the array form of its two tables
(``keq_table_points``, ``keq_table_lateral_accel_<i>``, ... : :mod:`fmu_src.models.tables`). It does
not import the plant models.
"""

from pythonfmu.default_experiment import DefaultExperiment

from fmu_src.models.tables import MAX_BYTES, TablePoints, array_parameters, array_tables, table_rules
from fmu_src.runtime.slave_base import SbwSlave
from fmu_src.runtime.state_schema import Fields, Flag, Maybe, Real

_RATE_FILTER = Fields("sbw_estimator.dr:_RateFilter", {"previous": Maybe(Real()), "smoothed": Real(), "rate": Real()})
#: EstimatorParameters' fields added after the tables' array form: registered after the arrays, in
#: this order, so that every variable's value reference stays what it was
ADDED_PARAMETERS = ("dr_linear_consistency_ratio", "gain_limit_process_noise")
#: ForceFusion's fields a state may lack: they are set at its first active sample
_FORCE_DIAGNOSTICS = ("reliability", "specific_force", "consistency", "smooth")


class SbwTorqueEstimator(SbwSlave):
    """Steering-feedback-torque estimator: dynamics reconstruction, disturbance observer, their
    fusion (a force model and DR corrected by the DO, the default) and the paper's Kalman fusion."""

    description = (
        "Steering feedback torque estimator for steer-by-wire: a rack disturbance observer fused with a "
        "front-axle force model and an online trail (torque_fusion), the paper's Kalman fusion of "
        "dynamics reconstruction and observer (torque_fusion_paper), and a front-axle grip estimate"
    )
    default_experiment = DefaultExperiment(start_time=0.0, stop_time=2.0, step_size=1e-3)
    #: the filters' states, modes and last outputs (the native twin's STATE_FIELDS); the
    #: parameters, tables and gains derived from them, and the factors cached for the last step
    #: size, are rebuilt (the caches at the next step)
    state_schema = {
        "estimator": Fields("sbw_estimator.estimator:FusionEstimator", {
            "dr": Fields("sbw_estimator.dr:DynamicsReconstruction", {
                "logic": Fields("sbw_estimator.dr:SaturationLogic", {
                    "steer_rate": _RATE_FILTER, "jerk": _RATE_FILTER, "saturated": Flag(), "delta_emax": Real(),
                    "dwell": Real(0.0), "candidate": Real()}),
                "lookup_accel": Maybe(Real()),
            }),
            "do": Fields("sbw_estimator.do:DisturbanceObserver", {
                "z": Maybe(Real()), "last_position": Maybe(Real()),
                **dict.fromkeys(("last_force", "velocity", "friction_velocity_estimate", "disturbance",
                                 "load_force"), Real()),
            }),
            "fusion": Fields("sbw_estimator.fusion:KalmanFusion",
                             dict.fromkeys(("x1", "x2", "p11", "p12", "p22", "k1", "k2"), Real())),
            "force": Fields("sbw_estimator.force_fusion:ForceFusion", {
                **dict.fromkeys(("started", "_restart", "_restart_rough"), Flag()),
                **dict.fromkeys(("a1", "a2", "r1", "r2", "roll", "roll_rate", "phi", "gxy", "grip_trail", "relaxed",
                                 "cxy", "lag1", "lag2", "hp1", "hp2", "dr_share", "phi_model", "gain", "applied_gain",
                                 "offset_mean", "offset", "innovation", "crossover", "doubt", "q", "force_torque",
                                 "model", "model_torque", *_FORCE_DIAGNOSTICS), Real()),
                # sums of squares and a variance: never negative
                **dict.fromkeys(("gxx", "cxx", "roughness_power", "gain_variance", "force_max", "grip_utilization"),
                                Real(0.0)),
            }, optional=_FORCE_DIAGNOSTICS),
            "out": Fields("sbw_estimator.estimator:Outputs", {
                **dict.fromkeys(("torque_dr", "torque_do", "torque_fusion", "torque_fusion_paper",
                                 "front_grip_utilization", "trail_ratio", "torque_model", "keq", "delta_e"), Real()),
                **dict.fromkeys(("saturation_active", "input_fault", "model_active"), Flag()),
            }),
            "last_steer": Maybe(Real()),
            "_gap": Flag(),
        }),
    }

    max_string_bytes = MAX_BYTES  # the tables' capacity in the native twin

    @property
    def string_rules(self):  # the tables' grammar, the native twin's (a property: not in a state)
        return table_rules()

    def define_variables(self) -> None:
        from sbw_estimator.params import EstimatorParameters

        for name, unit, doc in _INPUTS:
            self.add_input(name, 0.0, unit, doc)
        for name, start, unit, doc in _OUTPUTS:
            self.add_output(name, start, unit, doc)
        self.add_parameters_from(EstimatorParameters, skip=ADDED_PARAMETERS)
        # the tables' array form (after every variable above: their value references stay)
        self.add_parameters_from(TablePoints)
        for name, unit, doc in array_parameters():
            self.add_parameter(name, 0.0, unit, doc)
        # the parameters added since, after those (the same reason)
        self.add_parameters_from(EstimatorParameters, only=ADDED_PARAMETERS)

    def initialize_model(self) -> None:
        from sbw_estimator.estimator import FusionEstimator
        from sbw_estimator.params import EstimatorParameters

        # the tables held in arrays replace their Strings (the native twin's order of checks:
        # the points' ranges, the arrays, then the estimator's parameters)
        tables = array_tables(self.collect(TablePoints), lambda name: getattr(self, name))
        self.estimator = FusionEstimator(self.collect(EstimatorParameters, replaced=tables))
        self._publish()

    def step_model(self, current_time: float, step_size: float) -> None:
        self.estimator.step(step_size, self.steer_angle, self.vehicle_speed, self.yaw_rate, self.lateral_accel,
                            self.motor_current, self.rack_position)
        self._publish()

    def _publish(self) -> None:
        o = self.estimator.out
        self.torque_dr = o.torque_dr
        self.torque_do = o.torque_do
        self.torque_fusion = o.torque_fusion
        self.torque_fusion_paper = o.torque_fusion_paper
        self.front_grip_utilization = o.front_grip_utilization
        self.trail_ratio = o.trail_ratio
        self.torque_model = o.torque_model
        self.saturation_active = o.saturation_active
        self.input_fault = o.input_fault
        self.model_active = o.model_active
        self.keq = o.keq
        self.delta_e = o.delta_e


_INPUTS = (
    ("steer_angle", "rad", "measured road-wheel angle"),
    ("vehicle_speed", "m/s", "measured longitudinal speed"),
    ("yaw_rate", "rad/s", "measured yaw rate"),
    ("lateral_accel", "m/s2", "measured lateral acceleration"),
    ("motor_current", "A", "measured steering-motor current"),
    ("rack_position", "m", "measured rack displacement"),
)
_OUTPUTS = (
    ("torque_dr", 0.0, "N.m", "dynamics-reconstruction estimate of the steering feedback torque"),
    ("torque_do", 0.0, "N.m", "disturbance-observer estimate of the steering feedback torque"),
    ("torque_fusion", 0.0, "N.m", "fusion estimate of the steering feedback torque (the main output): the DO "
     "below the crossover, the front-axle force model with the online trail above it"),
    ("saturation_active", False, "-", "the DR saturation logic is on channel 2 (tire taken as saturated)"),
    ("input_fault", False, "-", "the last inputs were rejected (NaN, inf or out of range); outputs held"),
    ("model_active", False, "-", "speed >= min_speed: DR and the fusion run (else the output is the DO's)"),
    ("torque_fusion_paper", 0.0, "N.m", "the paper's Kalman fusion of DR and DO (the reproduction's variant)"),
    ("front_grip_utilization", 0.0, "1", "estimated front-axle friction utilisation |F_yf| / F_yf,max (0 linear, "
     "1 at the limit), from the trail ratio"),
    ("trail_ratio", 1.0, "1", "online total trail (memory grip_memory) over the calibrated linear-range trail"),
    ("torque_model", 0.0, "N.m", "the fusion's model torque, corrected by the DO's gain and offset: k_a M + c"),
    ("keq", 0.0, "N/rad", "equivalent cornering stiffness used in the last step"),
    ("delta_e", 0.0, "rad", "road-wheel angle passed on by the saturation logic"),
)
