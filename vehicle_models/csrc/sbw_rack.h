/*
 * The steer-by-wire rack actuator of vehicle_models.rack in C: rack, motor, friction, position
 * control and the current and position sensors, for the native SbwRackActuatorNative.fmu.
 *
 * The Python (RackActuator and the SbwRackActuator FMU of fmu_src/sbw_rack_actuator.py) stays
 * the reference: every function here is written expression for expression in the same order as
 * its Python twin, so that with the same libm the doubles are the same bits
 * (tests/test_native_rack.py checks that). The equations and their why are in
 * vehicle_models/rack.py.
 *
 * sbw_rack holds no pointers: an FMU state is a copy of it. Its derived constants (mass, gk,
 * current_gain, the integration's constant array) follow from the parameters and are rebuilt by
 * sbw_rack_rebuild; sbw_rack_init also resets the motion, the noise process and the generator.
 */
#ifndef SBW_RACK_H
#define SBW_RACK_H

#include <stddef.h>

#include "sbw_rng.h"

/* The parameters of the FMU, fields named as its variables: RackParameters,
 * CurrentSensorParameters and SteeringLinkage of vehicle_models (SI units; int for the FMU's
 * Integer parameters). No defaults here: the FMU fills the struct from its variable table. */
typedef struct {
    /* RackParameters */
    double rack_mass, wheel_steer_inertia, motor_inertia, motor_to_rack_ratio, motor_torque_constant;
    int motor_pole_pairs;
    double current_loop_time_constant, max_current;
    double coulomb_friction, static_friction, stribeck_velocity, viscous_friction,
        friction_smoothing_velocity;
    double cogging_torque;
    int cogging_periods;
    double position_kp, position_ki, position_kd, rack_solver_step;
    /* CurrentSensorParameters */
    double current_noise, current_colored_noise, current_colored_time_constant, commutation_ripple;
    double current_offset, current_resolution, rack_position_resolution;
    int noise_seed;
    /* SteeringLinkage */
    double steering_ratio, steering_arm;
} sbw_rack_params;

/* The number of constants of the integration (RackActuator.kernel_constants) */
#define SBW_RACK_N_CONSTANTS 17

/* vehicle_models.sensors.GaussMarkov: x+ = phi x + gain w, gain = std sqrt(1 - phi^2), sampled
 * at step h; built = 0 until the first measurement fixes the sample step. */
typedef struct {
    int built;
    double std, tau;
    double value, phi, gain, h;
} sbw_gauss_markov;

typedef struct {
    /* the motion: rack position (m), velocity (m/s), motor current (A), controller integral (m.s) */
    double position, velocity, current, integral;
    sbw_gauss_markov colored; /* the coloured current noise (RackActuator.colored) */
    sbw_rng noise;            /* the sensors' generator, default_rng(noise_seed) */
    /* derived from the parameters (sbw_rack_rebuild) */
    double mass;         /* equivalent mass, kg */
    double gk;           /* G K, N/A */
    double current_gain; /* 1 - exp(-rack_solver_step / current_loop_time_constant) */
    double k[SBW_RACK_N_CONSTANTS]; /* RackActuator.kernel_constants */
} sbw_rack;

/* The outputs of the FMU, named as its variables */
typedef struct {
    double steer_angle, rack_position, motor_current, motor_current_true, rack_position_true,
        rack_velocity, rack_position_reference;
} sbw_rack_outputs;

/* equivalent_mass: M = m_rack + J_m G^2 + 2 J_w / l_arm^2, kg */
double sbw_rack_equivalent_mass(const sbw_rack_params *p);
/* friction_force: F_f(v), N */
double sbw_rack_friction_force(const sbw_rack_params *p, double velocity);

/* The derived constants from the parameters (the motion and the noise are left as they are). */
void sbw_rack_rebuild(sbw_rack *r, const sbw_rack_params *p);
/* RackActuator(...): derived constants, the rack at rest at 0, the noise process not yet built
 * and the generator seeded with noise_seed (>= 0). */
void sbw_rack_init(sbw_rack *r, const sbw_rack_params *p);

/* The integration loop of RackActuator.advance_python (and of the compiled rack_advance of
 * vehicle_models/_kernels.c, same arguments): k = RackActuator.kernel_constants, state =
 * {x, xd, cur, integ} advanced in place by n steps of h with x_ref and rack_force held. */
void sbw_rack_advance(const double k[SBW_RACK_N_CONSTANTS], double state[4], double x_ref,
                      double rack_force, double h, ptrdiff_t n);

/* RackActuator.reference: the rack position demand l_arm theta / i_s, m */
double sbw_rack_reference(const sbw_rack_params *p, double handwheel_angle);
/* RackActuator.advance: integrate over duration s in round(duration / rack_solver_step) (at
 * least 1) equal steps with the inputs held */
void sbw_rack_advance_duration(sbw_rack *r, const sbw_rack_params *p, double handwheel_angle,
                               double rack_force, double duration);
/* RackActuator.steer_angle: road-wheel angle X / l_arm, rad */
double sbw_rack_steer_angle(const sbw_rack *r, const sbw_rack_params *p);
/* RackActuator.measure_current: one sample of the current sensor, A (two normal draws) */
double sbw_rack_measure_current(sbw_rack *r, const sbw_rack_params *p, double sample_period);
/* RackActuator.measure_position: the rack position quantised, m */
double sbw_rack_measure_position(const sbw_rack *r, const sbw_rack_params *p);

/* The FMU's _publish: the outputs after initialisation (sample_period 0: motor_current is the
 * true current, no draw) or after a step of sample_period s (the measured current). */
void sbw_rack_publish(sbw_rack *r, const sbw_rack_params *p, double handwheel_angle,
                      double sample_period, sbw_rack_outputs *out);
/* The FMU's initialize_model: sbw_rack_init, then the outputs published with no draw. */
void sbw_rack_fmu_init(sbw_rack *r, const sbw_rack_params *p, double handwheel_angle,
                       sbw_rack_outputs *out);
/* The FMU's step_model: advance by step_size with the inputs held, then publish. */
void sbw_rack_fmu_step(sbw_rack *r, const sbw_rack_params *p, double handwheel_angle,
                       double rack_force, double step_size, sbw_rack_outputs *out);

#endif /* SBW_RACK_H */
