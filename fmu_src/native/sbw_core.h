/*
 * The steering-feedback-torque estimator in C99: a port of the Python package sbw_estimator
 * (which stays the reference), operation for operation, so that both give the same doubles.
 *
 *   sbw_estimator/do.py           -> sbw_do_*       disturbance observer on the rack
 *   sbw_estimator/dr.py           -> sbw_dr_*       dynamics reconstruction + saturation logic
 *   sbw_estimator/fusion.py       -> sbw_kalman_*   the paper's Kalman fusion (torque_fusion_paper)
 *   sbw_estimator/force_fusion.py -> sbw_force_*    the product's fusion (torque_fusion)
 *   sbw_estimator/estimator.py    -> sbw_estimator_* the whole estimator, one sample at a time
 *
 * The why of every equation is in those Python modules and in docs/; this file keeps the
 * structure of the Python classes (one struct per class, one function per method) so that a
 * change there maps onto one place here. Everything lives in the caller's structs: no global
 * mutable state, no allocation, libc and libm only.
 */
#ifndef SBW_CORE_H
#define SBW_CORE_H

#include "sbw_repr.h" /* sbw_repr, for the messages */

#define SBW_MAX_TABLE 64    /* most pairs in keq_table or grip_table */
#define SBW_MAX_STRING 4096 /* longest String parameter, bytes with the terminating NUL */
#define SBW_ARRAY_PAIRS 32  /* most pairs of a table held in arrays (fmu_src/tables.py ARRAY_PAIRS) */

/* The parameters: the fields of sbw_estimator.params.EstimatorParameters, same names and SI
 * units. The generated table sbw_model.h maps each FMU variable onto a field here. */
typedef struct {
    double mass, yaw_inertia, cg_to_front_axle, cg_to_rear_axle;
    double roll_gradient, roll_frequency, roll_damping_ratio;
    double imu_position_x, imu_height_above_roll_axis;
    double steering_ratio, steering_arm;
    double rack_equivalent_mass, motor_to_rack_ratio, motor_torque_constant;
    double coulomb_friction, static_friction, stribeck_velocity, viscous_friction, friction_velocity;
    double friction_velocity_time_constant;
    double total_trail;
    char keq_table[SBW_MAX_STRING];
    double keq_lookup_time_constant;
    int saturation_logic;
    double derivative_time_constant, steer_rate_dead_band, lateral_jerk_dead_band;
    double follow_fraction, saturation_dwell_time;
    double observer_bandwidth, velocity_time_constant;
    double process_noise_v, process_noise_r, measurement_noise;
    double model_trail, model_time_constant, accel_time_constant, trail_memory, gain_process_noise;
    double gain_limit_process_noise;
    double gain_significance, offset_memory, current_offset, grip_memory;
    double trail_prior_force, fusion_crossover, doubt_crossover, innovation_time_constant;
    double stiction_factor, stiction_velocity;
    double dr_relaxation_length, dr_weight, dr_consistency_ratio, dr_linear_consistency_ratio, dr_consistency_time;
    double roughness_threshold, roughness_width, front_force_limit;
    char grip_table[SBW_MAX_STRING];
    double min_speed;
    double max_steer_angle, max_speed, max_yaw_rate, max_lateral_accel, max_motor_current;
    double max_rack_position;
    /* The tables' array form: the FMU's parameters, not EstimatorParameters' (fmu_src/tables.py).
     * <table>_points = n > 0: pairs 0..n-1 of the two arrays are the table, the String is not
     * read. The variables keq_table_lateral_accel_1.._32 are keq_table_lateral_accel[0..31]. */
    int keq_table_points, grip_table_points;
    double keq_table_lateral_accel[SBW_ARRAY_PAIRS], keq_table_keq[SBW_ARRAY_PAIRS];
    double grip_table_utilization[SBW_ARRAY_PAIRS], grip_table_trail_ratio[SBW_ARRAY_PAIRS];
} sbw_params;

typedef struct {
    double steer_angle, vehicle_speed, yaw_rate, lateral_accel, motor_current, rack_position;
} sbw_inputs;

typedef struct {
    double torque_dr, torque_do, torque_fusion, torque_fusion_paper;
    double front_grip_utilization, trail_ratio, torque_model, keq, delta_e;
    int saturation_active, input_fault, model_active;
} sbw_outputs;

/* A piecewise-linear table, xs strictly increasing, constant beyond its ends. */
typedef struct {
    int n;
    double x[SBW_MAX_TABLE], y[SBW_MAX_TABLE];
} sbw_table;

/* --- the state of each part (fields as in the Python classes; has_*: not None) --------- */

typedef struct {
    double L, force_per_amp, torque_per_newton; /* from the parameters */
    double dt, beta, alpha, gamma;              /* the last dt and its exp() factors */
    int has_z, has_last_position;
    double z, last_force, velocity, friction_velocity_estimate, last_position, disturbance, load_force;
} sbw_do;

typedef struct {
    double tau;
    int has_previous;
    double previous, smoothed, rate;
    double dt, beta;
} sbw_rate_filter;

typedef struct {
    int enabled;
    sbw_rate_filter steer_rate, jerk;
    double rate_band, jerk_band, fraction, dwell_time, wheelbase, understeer;
    int saturated;
    double delta_emax, dwell, candidate;
} sbw_logic;

typedef struct {
    sbw_table table;
    sbw_logic logic;
    double torque_gain, force_limit, lookup_tau;
    int has_lookup;
    double lookup_accel, dt, beta;
} sbw_dr;

typedef struct {
    double R, q_v, q_r, a[4], b[2], c, front;
    double x1, x2, p11, p12, p22, k1, k2;
} sbw_kalman;

typedef struct {
    /* from the parameters */
    double ay_gain, r_gain, w2g, w2, c1, imu_x, phi_gain, rate_gain, inverse;
    int roll_on;
    double trail0, L, force_limit, ratio;
    double dr_weight, log_ratio, log_linear, consistency_floor, rough_low, rough_high, z, dead, wc0, wdoubt;
    sbw_table grip; /* trail ratio (increasing) -> utilisation */
    /* coefficients of the last dt */
    double dt, bm, ba, bl, bg, blag, bhp, brough, ak, qk, qlim, be, bo, adapt, relax, glam, gprior;
    /* state */
    int started, restart, restart_rough;
    double a1, a2, r1, r2, roll, roll_rate, force_max, grip_utilization;
    double phi, gxx, gxy, grip_trail;
    double relaxed, cxx, cxy, lag1, lag2, hp1, hp2, roughness_power;
    double phi_model, gain, gain_variance, applied_gain, offset_mean, offset, innovation, q;
    /* outputs and diagnostics of the last sample */
    double force_torque, model, model_torque, specific_force, consistency, smooth, dr_share, reliability, crossover;
    double doubt;
} sbw_force;

typedef struct {
    double low[6], high[6]; /* the plausible range of each input */
    sbw_do dob;
    sbw_dr dr;
    sbw_kalman kalman;
    sbw_force force;
    sbw_outputs out;
    int has_last_steer, gap;
    double last_steer;
} sbw_estimator;

/* Check the parameters as EstimatorParameters.__post_init__ does beyond the per-field ranges
 * (the two tables and the roll bound; a table held in arrays is not read from its String). 0 if
 * valid; else -1 with a message naming the parameter and its allowed range in `why` (size `n`). */
int sbw_check_tables(const sbw_params *p, char *why, unsigned long n);

/* Check the tables held in arrays (those with <table>_points > 0, the points' range [0, 32]
 * checked before) as fmu_src/tables.py's array_tables does: 0, or -1 with its message. */
int sbw_check_table_arrays(const sbw_params *p, char *why, unsigned long n);

/* Build the estimator from checked parameters (FusionEstimator(p)). */
void sbw_estimator_init(sbw_estimator *e, const sbw_params *p);

/* One sample of dt seconds (FusionEstimator.step); the outputs are in e->out. */
void sbw_estimator_step(sbw_estimator *e, const sbw_params *p, double dt, const sbw_inputs *in);

/* Invalidate the exp() caches of the last dt (after a state is restored: they are functions
 * of dt and the parameters, so recomputing them gives the same doubles). */
void sbw_estimator_forget_caches(sbw_estimator *e);

#endif /* SBW_CORE_H */
