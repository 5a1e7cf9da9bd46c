/*
 * SbwTorqueEstimatorNative: the estimator of sbw_core.c as a model of the FMI layer
 * (fmu_src/native/fmi/sbw_fmu.h).
 *
 * - check: the tables' points' ranges and then the tables held in arrays (the Python FMU's
 *   TablePoints and array_tables); then the two tables (those read from their Strings) and the
 *   roll bound, after the fields' ranges (EstimatorParameters checks them in that order);
 * - init: FusionEstimator(p); no cache (the tables are parsed into the estimator's data);
 * - step: one sample; bad inputs (NaN, inf, out of the plausible range) set input_fault and hold
 *   the outputs (the estimator's own input policy, as the Python FMU's);
 * - restored: the factors cached for the last step size are recomputed at the next step.
 * The dynamic state a serialized state carries is STATE_FIELDS below (payload layout 4: since
 * the product fusion's utilisation is a state; 3 since the tables' array form added variables;
 * 2 had the DO's friction velocity and the product fusion's newer states). The tables are
 * derived: init rebuilds them from the parameters.
 */
#include <stddef.h>

#include "sbw_estimator_fmu.h"
#include "sbw_fmu.h"

#define D(f) {#f, SBW_F64, offsetof(sbw_estimator_model, est.f)}
#define B(f) {#f, SBW_U8, offsetof(sbw_estimator_model, est.f)}
static const sbw_field STATE_FIELDS[] = {
    B(dob.has_z), B(dob.has_last_position), D(dob.z), D(dob.last_force), D(dob.velocity), D(dob.friction_velocity_estimate),
    D(dob.last_position), D(dob.disturbance), D(dob.load_force),
    B(dr.has_lookup), D(dr.lookup_accel),
    B(dr.logic.saturated), D(dr.logic.delta_emax), D(dr.logic.dwell), D(dr.logic.candidate),
    B(dr.logic.steer_rate.has_previous), D(dr.logic.steer_rate.previous), D(dr.logic.steer_rate.smoothed),
    D(dr.logic.steer_rate.rate),
    B(dr.logic.jerk.has_previous), D(dr.logic.jerk.previous), D(dr.logic.jerk.smoothed), D(dr.logic.jerk.rate),
    D(kalman.x1), D(kalman.x2), D(kalman.p11), D(kalman.p12), D(kalman.p22), D(kalman.k1), D(kalman.k2),
    B(force.started), B(force.restart), B(force.restart_rough), D(force.a1), D(force.a2), D(force.r1),
    D(force.r2), D(force.roll), D(force.roll_rate), D(force.force_max), D(force.grip_utilization), D(force.phi),
    D(force.gxx), D(force.gxy),
    D(force.grip_trail), D(force.relaxed), D(force.cxx), D(force.cxy), D(force.lag1), D(force.lag2),
    D(force.hp1), D(force.hp2), D(force.roughness_power), D(force.phi_model), D(force.gain),
    D(force.gain_variance), D(force.applied_gain), D(force.offset_mean), D(force.offset), D(force.innovation),
    D(force.q), D(force.force_torque), D(force.model_torque), D(force.specific_force), D(force.consistency),
    D(force.smooth), D(force.dr_share), D(force.reliability), D(force.crossover), D(force.model), D(force.doubt),
    B(has_last_steer), B(gap), D(last_steer),
};
#undef D
#undef B

static int check(const void *data, int group, char *why, size_t n) {
    const sbw_params *p = &((const sbw_estimator_model *)data)->p;
    /* the twin's order: group 0, the tables' points (fmu_src/tables.py TablePoints), then their
     * arrays; group 1, EstimatorParameters, then its tables (those not in arrays) and roll bound */
    return group == 0 ? sbw_check_table_arrays(p, why, (unsigned long)n) : sbw_check_tables(p, why, (unsigned long)n);
}

static int init(void *data, void **cache, char *why, size_t n) {
    sbw_estimator_model *m = (sbw_estimator_model *)data;
    (void)cache, (void)why, (void)n;
    sbw_estimator_init(&m->est, &m->p);
    return 0;
}

static int step(void *data, void *cache, double time, double step, char *why, size_t n) {
    sbw_estimator_model *m = (sbw_estimator_model *)data;
    (void)cache, (void)time, (void)why, (void)n;
    sbw_estimator_step(&m->est, &m->p, step, &m->in);
    return 0;
}

static int restored(void *data, char *why, size_t n) {
    (void)why, (void)n;
    sbw_estimator_forget_caches(&((sbw_estimator_model *)data)->est);
    return 0;
}

const sbw_model SBW_MODEL = {
    sizeof(sbw_estimator_model),
    STATE_FIELDS,
    (int)(sizeof STATE_FIELDS / sizeof STATE_FIELDS[0]),
    4u,
    check,
    init,
    step,
    restored,
    NULL,
};
