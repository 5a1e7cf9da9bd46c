/*
 * The oracle of the paper report's limit column in C: one sample of
 * sim_harness.studies.oracle.OracleEstimator.step (an unscented Kalman filter on the plant's own
 * vehicle, tire, steering and rack models; read that module's docstring for the filter).
 *
 * The Python class is the reference, written on filterpy's UnscentedKalmanFilter and
 * MerweScaledSigmaPoints; this is the same filter, step for step: the rack channel and its low
 * pass, the road part of the plant advanced at the state mean, the start from the
 * measurements, the process model (exponential Euler for the lags) and the measurement model,
 * the unscented transforms, the update and the torque's posterior, the restart on a failed
 * Cholesky factorisation or a non-finite result. The model code is written expression for
 * expression as the Python; the linear algebra (Cholesky factor, unscented means and
 * covariances, the 4 x 4 inverse) sums in another order than numpy's BLAS and LAPACK, so the
 * two agree to rounding (tests/studies/test_oracle.py holds them to 1e-9), not bit for bit.
 *
 * The vehicle's right-hand side is not here: the caller hands in a function that evaluates it
 * (vehicle_models' compiled Kernel in the CPython extension _oracle.c), so that there is one
 * implementation of the vehicle's equations. No allocation, no global state.
 */
#ifndef SBW_ORACLE_H
#define SBW_ORACLE_H

#include <stddef.h>

#define SBW_ORACLE_NX 13                        /* filter states (oracle.STATE_NAMES) */
#define SBW_ORACLE_NZ 4                         /* measurements: speed, yaw rate, a_y, rack force */
#define SBW_ORACLE_NSIGMA (2 * SBW_ORACLE_NX + 1) /* Merwe's scaled sigma points */
#define SBW_ORACLE_NPLANT 22                    /* the plant's states (vehicle.STATE_NAMES) */
#define SBW_ORACLE_NOUT 17                      /* the model's forces (vehicle._fill_outputs) */

/* The vehicle model's right-hand side: dx (SBW_ORACLE_NPLANT) at the plant state x with
 * road-wheel angle delta (rad) and acceleration demand accel_cmd (m/s2); out (SBW_ORACLE_NOUT,
 * may be NULL) receives ax, ay, fz x 4, fy x 4, mz x 4, fx_fl, fx_fr, a_imu in that order (the
 * forces VehicleModel._fill_outputs reads). */
typedef void (*sbw_oracle_model_fn)(const void *model, const double *x, double delta,
                                    double accel_cmd, double *dx, double *out);

/* The constants of one OracleEstimator (SI units; names as in the Python, which computes them:
 * OracleEstimator.compiled_constants). */
typedef struct {
    int flat_road;      /* road_class == 0: the road-driven plant states stay zero */
    double solver_step; /* the plant's RK4 step for the road part, s */
    /* vehicle sensors: VehicleSensorParameters */
    double speed_scale_error, yaw_rate_bias, lateral_accel_bias;
    /* vehicle: VehicleParameters (roll_gradient: VehicleParameters.roll_gradient()) */
    double cg_to_front_axle, cg_to_rear_axle, track_front, track_rear, load_transfer_time_constant,
        roll_gradient;
    /* tire: relaxation_length's coefficients (tire_fz0 = MagicFormulaTire._k[0]) */
    double tire_pty1, tire_pty2, tire_fz0, tire_unloaded_radius, tire_lfzo, min_relaxation_length;
    /* steering: KingpinGeometry, SteeringLinkage */
    double caster_trail, scrub_radius, caster_angle, kingpin_inclination, steering_arm,
        steering_ratio;
    /* rack and current sensor: RackParameters, CurrentSensorParameters; the oracle's
     * torque_per_newton, force_per_amp and mass_rack */
    double motor_to_rack_ratio, motor_pole_pairs, cogging_torque, cogging_periods, coulomb_friction,
        static_friction, stribeck_velocity, friction_smoothing_velocity, viscous_friction;
    double current_offset, commutation_ripple, current_colored_time_constant;
    double torque_per_newton, force_per_amp, mass_rack;
    /* filter: process-noise densities of the first 12 states (Q = q dt), the coloured-noise
     * variance (Q of the last state: colored_variance (1 - phi^2)), initial stds, measurement
     * variances, the sigma points' weights and their covariance scale lambda + n */
    double q_density[SBW_ORACLE_NX - 1];
    double colored_variance;
    double p0_std[SBW_ORACLE_NX];
    double r_diag[SBW_ORACLE_NZ];
    double wm[SBW_ORACLE_NSIGMA], wc[SBW_ORACLE_NSIGMA];
    double sigma_scale;
    double min_speed, speed_hysteresis, low_speed_bandwidth;
} sbw_oracle_constants;

/* One oracle: its constants, the model and the filter's state. */
typedef struct {
    sbw_oracle_constants c;
    sbw_oracle_model_fn model;
    const void *model_data;
    /* the state OracleEstimator.reset sets */
    int active;          /* the UKF is running */
    double output;       /* the last estimate, N.m */
    int has_low_speed;   /* low_speed_force is set */
    double low_speed_force; /* low-passed rack channel, N */
    long restarts;       /* filter restarts after a numerical failure */
    double history[4];   /* last rack displacements X, oldest first */
    int n_history;
    int started;         /* the first sample has been seen */
    double skipped;      /* time of rejected samples since the last valid one, s */
    double road[SBW_ORACLE_NPLANT]; /* the road-driven plant states at the last sample */
    /* the filter */
    double x[SBW_ORACLE_NX];
    double P[SBW_ORACLE_NX * SBW_ORACLE_NX];
    /* work space of one step (kept here so that a step allocates nothing) */
    double x21[SBW_ORACLE_NPLANT]; /* the plant state handed to the model */
    double sigmas[SBW_ORACLE_NSIGMA * SBW_ORACLE_NX];
    double sigmas_f[SBW_ORACLE_NSIGMA * SBW_ORACLE_NX];
    double sigmas_h[SBW_ORACLE_NSIGMA * SBW_ORACLE_NZ];
    double torques[SBW_ORACLE_NSIGMA];
    long evaluations; /* model evaluations so far (the sigma points' cache counted as none) */
} sbw_oracle;

/* Check the constants (a message naming the first bad one and its allowed range goes into
 * err, at most err_size bytes; returns -1) and set the oracle up as OracleEstimator.__init__
 * does (then reset). model and model_data: the vehicle's right-hand side and its first argument. */
int sbw_oracle_init(sbw_oracle *o, const sbw_oracle_constants *c, sbw_oracle_model_fn model,
                    const void *model_data, char *err, size_t err_size);

/* OracleEstimator.reset: forget everything, the next sample is the plant's initial state. */
void sbw_oracle_reset(sbw_oracle *o);

/* OracleEstimator.rack_channel: rack force from the motor current through the rack equation
 * (appends X = l_arm steer_angle to the history), N. */
double sbw_oracle_rack_channel(sbw_oracle *o, double dt, double steer_angle, double motor_current);

/* OracleEstimator.step: advance one sample of dt s and return the torque estimate, N.m. */
double sbw_oracle_step(sbw_oracle *o, double dt, double steer_angle, double vehicle_speed,
                       double yaw_rate, double lateral_accel, double motor_current,
                       double rack_position);

#endif /* SBW_ORACLE_H */
