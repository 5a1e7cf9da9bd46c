/*
 * sbw_rack.c - the rack actuator of vehicle_models.rack in C (see sbw_rack.h).
 *
 * Each function twins a Python one, expression for expression in the Python's order: a
 * different association or a fused multiply-add would change the last bits (built with
 * -ffp-contract=off, -fno-builtin-pow, without -ffast-math). Python's float ** 2 calls pow on
 * the magnitude, its int * float converts the int exactly, its min and max are the comparisons
 * written out below.
 */
#include "sbw_rack.h"

#include <math.h>
#include <stdint.h>

/* ------------------------------------------------------------ vehicle_models.sensors */

/* quantize: round to the nearest multiple of resolution (none if it is 0, nor where a finite
 * value is 2^52 resolutions or more: a resolution below the double's own leaves it as it is) */
static double quantize(double value, double resolution) {
    double steps;
    if (resolution <= 0.0) return value;
    steps = value / resolution;
    if (!(-4503599627370496.0 < steps && steps < 4503599627370496.0) && isfinite(value)) return value;
    return resolution * floor(steps + 0.5);
}

/* GaussMarkov.resample: change the sample step to h (the process keeps its value) */
static void gauss_markov_resample(sbw_gauss_markov *g, double h) {
    g->phi = g->tau > 0.0 ? exp(-h / g->tau) : 0.0;
    g->gain = g->std * sqrt(1.0 - g->phi * g->phi);
    g->h = h;
}

/* GaussMarkov(std, tau, h) */
static void gauss_markov_build(sbw_gauss_markov *g, double std, double tau, double h) {
    g->std = std;
    g->tau = tau;
    g->value = 0.0;
    gauss_markov_resample(g, h);
    g->built = 1;
}

/* GaussMarkov.same_step: h is the process's step up to a relative 1e-9 (hosts that keep time
 * in integer nanoseconds pass steps that differ in the last bits) */
static int gauss_markov_same_step(const sbw_gauss_markov *g, double h) {
    return fabs(h - g->h) <= 1e-9 * g->h;
}

/* GaussMarkov.step: advance one sample with a standard-normal draw; the new value */
static double gauss_markov_step(sbw_gauss_markov *g, double noise_draw) {
    g->value = g->phi * g->value + g->gain * noise_draw;
    return g->value;
}

/* Python's round(x) for a float: to the nearest integer, halves to even */
static double py_round(double x) {
    double r = round(x);
    if (fabs(x - r) == 0.5) r = 2.0 * round(x / 2.0);
    return r;
}

/* ------------------------------------------------------------ vehicle_models.rack */

double sbw_rack_equivalent_mass(const sbw_rack_params *p) {
    double G = p->motor_to_rack_ratio;
    return p->rack_mass + p->motor_inertia * G * G +
           2.0 * p->wheel_steer_inertia / pow(p->steering_arm, 2.0);
}

double sbw_rack_friction_force(const sbw_rack_params *p, double velocity) {
    double fc = p->coulomb_friction, fs = p->static_friction;
    double vs = p->stribeck_velocity;
    double level = fc + (fs - fc) * exp(-(pow(fabs(velocity / vs), 2.0)));
    return level * tanh(velocity / p->friction_smoothing_velocity) + p->viscous_friction * velocity;
}

void sbw_rack_rebuild(sbw_rack *r, const sbw_rack_params *p) {
    r->mass = sbw_rack_equivalent_mass(p);
    r->gk = p->motor_to_rack_ratio * p->motor_torque_constant;
    r->current_gain = 1.0 - exp(-p->rack_solver_step / p->current_loop_time_constant);
    double *k = r->k;
    k[0] = p->motor_to_rack_ratio;
    k[1] = p->motor_torque_constant;
    k[2] = p->position_kp;
    k[3] = p->position_ki;
    k[4] = p->position_kd;
    k[5] = p->max_current;
    k[6] = r->gk;
    k[7] = r->current_gain;
    k[8] = p->cogging_torque;
    k[9] = (double)p->cogging_periods;
    k[10] = 1.0 / r->mass;
    k[11] = p->coulomb_friction;
    k[12] = p->static_friction;
    k[13] = p->stribeck_velocity;
    k[14] = p->friction_smoothing_velocity;
    k[15] = p->viscous_friction;
    k[16] = 0.0; /* reserved, as in the Python's tuple */
}

void sbw_rack_init(sbw_rack *r, const sbw_rack_params *p) {
    sbw_rack_rebuild(r, p);
    sbw_rng_seed(&r->noise, (uint64_t)p->noise_seed);
    r->colored.built = 0; /* built at the first measurement, when the sample period is known */
    r->colored.std = r->colored.tau = 0.0;
    r->colored.value = r->colored.phi = r->colored.gain = r->colored.h = 0.0;
    r->position = 0.0;
    r->velocity = 0.0;
    r->current = 0.0;
    r->integral = 0.0;
}

void sbw_rack_advance(const double k[SBW_RACK_N_CONSTANTS], double state[4], double x_ref,
                      double rack_force, double h, ptrdiff_t n) {
    double G = k[0], K = k[1], kp = k[2], ki = k[3], kd = k[4], i_max = k[5], gk = k[6],
           cg = k[7], t_cog = k[8], n_cog = k[9], inv_m = k[10], fc = k[11], fs = k[12],
           vs = k[13], v_eps = k[14], c_visc = k[15];
    double x = state[0], xd = state[1], cur = state[2], integ = state[3];
    for (ptrdiff_t i = 0; i < n; i++) {
        double err = x_ref - x;
        double f_cmd = kp * err + ki * integ - kd * xd;
        double i_cmd = f_cmd / gk;
        if (-i_max < i_cmd && i_cmd < i_max) {
            integ += err * h;
        } else {
            i_cmd = i_cmd > 0.0 ? i_max : -i_max;
        }
        cur += (i_cmd - cur) * cg;
        double torque = K * cur + t_cog * sin(n_cog * G * x);
        /* friction_force(rp, xd) */
        double level = fc + (fs - fc) * exp(-(pow(fabs(xd / vs), 2.0)));
        double friction = level * tanh(xd / v_eps) + c_visc * xd;
        double acc = (G * torque - friction - rack_force) * inv_m;
        xd += acc * h;
        x += xd * h;
    }
    state[0] = x;
    state[1] = xd;
    state[2] = cur;
    state[3] = integ;
}

double sbw_rack_reference(const sbw_rack_params *p, double handwheel_angle) {
    return p->steering_arm * handwheel_angle / p->steering_ratio;
}

void sbw_rack_advance_duration(sbw_rack *r, const sbw_rack_params *p, double handwheel_angle,
                               double rack_force, double duration) {
    double steps = py_round(duration / p->rack_solver_step);
    ptrdiff_t n = steps > 1.0 ? (ptrdiff_t)steps : 1;
    double state[4] = {r->position, r->velocity, r->current, r->integral};
    sbw_rack_advance(r->k, state, sbw_rack_reference(p, handwheel_angle), rack_force,
                     duration / (double)n, n);
    r->position = state[0];
    r->velocity = state[1];
    r->current = state[2];
    r->integral = state[3];
}

double sbw_rack_steer_angle(const sbw_rack *r, const sbw_rack_params *p) {
    return r->position / p->steering_arm;
}

double sbw_rack_measure_current(sbw_rack *r, const sbw_rack_params *p, double sample_period) {
    if (!r->colored.built) {
        gauss_markov_build(&r->colored, p->current_colored_noise, p->current_colored_time_constant,
                           sample_period);
    } else if (!gauss_markov_same_step(&r->colored, sample_period)) {
        gauss_markov_resample(&r->colored, sample_period);
    }
    double w_white = sbw_rng_standard_normal(&r->noise);
    double w_col = sbw_rng_standard_normal(&r->noise);
    double electrical_angle = (double)p->motor_pole_pairs * p->motor_to_rack_ratio * r->position;
    double ripple = p->commutation_ripple * fabs(r->current) * cos(6.0 * electrical_angle);
    double colored = gauss_markov_step(&r->colored, w_col);
    double value = r->current + p->current_offset + ripple + p->current_noise * w_white + colored;
    return quantize(value, p->current_resolution);
}

double sbw_rack_measure_position(const sbw_rack *r, const sbw_rack_params *p) {
    return quantize(r->position, p->rack_position_resolution);
}

void sbw_rack_publish(sbw_rack *r, const sbw_rack_params *p, double handwheel_angle,
                      double sample_period, sbw_rack_outputs *out) {
    out->steer_angle = sbw_rack_steer_angle(r, p);
    out->rack_position = sbw_rack_measure_position(r, p);
    out->motor_current =
        sample_period != 0.0 ? sbw_rack_measure_current(r, p, sample_period) : r->current;
    out->motor_current_true = r->current;
    out->rack_position_true = r->position;
    out->rack_velocity = r->velocity;
    out->rack_position_reference = sbw_rack_reference(p, handwheel_angle);
}

void sbw_rack_fmu_init(sbw_rack *r, const sbw_rack_params *p, double handwheel_angle,
                       sbw_rack_outputs *out) {
    sbw_rack_init(r, p);
    sbw_rack_publish(r, p, handwheel_angle, 0.0, out);
}

void sbw_rack_fmu_step(sbw_rack *r, const sbw_rack_params *p, double handwheel_angle,
                       double rack_force, double step_size, sbw_rack_outputs *out) {
    sbw_rack_advance_duration(r, p, handwheel_angle, rack_force, step_size);
    sbw_rack_publish(r, p, handwheel_angle, step_size, out);
}
