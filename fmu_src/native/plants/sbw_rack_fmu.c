/*
 * SbwRackActuatorNative: the rack actuator of sbw_rack.c as a model of the FMI layer
 * (fmu_src/native/fmi/sbw_fmu.h), doing what the Python FMU SbwRackActuator does
 * (fmu_src/sbw_rack_actuator.py):
 *
 * - check: none beyond the ranges (the three dataclasses only validate their fields);
 * - init: RackActuator(...) and the outputs published without a draw; no cache;
 * - step: advance and publish. A bad input is not refused: it flows into the motion as in the
 *   twin, whose publishing then raises where math.floor (the sensors' quantisation) or math.cos
 *   (the commutation ripple) refuse a NaN or an infinity; the step fails with that exception,
 *   checked in the twin's order; otherwise a non-finite output fails the step (the layer);
 * - restored: the generator's words are checked (an even increment is no PCG64 state).
 * The dynamic state a serialized state carries is STATE_FIELDS: the motion, the coloured noise
 * process (built at the first measurement, from the first step size) and the generator.
 */
#include <math.h>
#include <stddef.h>
#include <stdint.h>
#include <stdio.h>

#include "sbw_fmu.h"
#include "sbw_python_errors.h"
#include "sbw_rack_fmu.h"

#define D(f) {#f, SBW_F64, offsetof(sbw_rack_model, rack.f)}
#define B(f) {#f, SBW_U8, offsetof(sbw_rack_model, rack.f)}
#define W(f) {#f, SBW_U64, offsetof(sbw_rack_model, rack.f)}
static const sbw_field STATE_FIELDS[] = {
    D(position), D(velocity), D(current), D(integral),
    B(colored.built), D(colored.std), D(colored.tau), D(colored.value), D(colored.phi), D(colored.gain),
    D(colored.h),
    W(noise.state_high), W(noise.state_low), W(noise.inc_high), W(noise.inc_low),
};
#undef D
#undef B
#undef W

static int init(void *data, void **cache, char *why, size_t n) {
    sbw_rack_model *m = (sbw_rack_model *)data;
    (void)cache, (void)why, (void)n;
    sbw_rack_fmu_init(&m->rack, &m->p, m->in.handwheel_angle, &m->out);
    return 0;
}

static int step(void *data, void *cache, double time, double step, char *why, size_t n) {
    sbw_rack_model *m = (sbw_rack_model *)data;
    const sbw_rack_params *p = &m->p;
    (void)cache, (void)time;
    sbw_rack_fmu_step(&m->rack, p, m->in.handwheel_angle, m->in.rack_force, step, &m->out);
    /* _publish in the twin's order: measure_position's floor, then measure_current's cos and
     * floor (a quantised output is not finite exactly when the floor's argument was not) */
    if (p->rack_position_resolution > 0.0 && sbw_py_floor_refuses(m->out.rack_position, why, n)) return -1;
    if (sbw_py_trig_refuses(6.0 * ((double)p->motor_pole_pairs * p->motor_to_rack_ratio * m->rack.position), why, n))
        return -1;
    if (p->current_resolution > 0.0 && sbw_py_floor_refuses(m->out.motor_current, why, n)) return -1;
    return 0;
}

static int restored(void *data, char *why, size_t n) {
    sbw_rack_model *m = (sbw_rack_model *)data;
    uint64_t words[4];
    sbw_rng_get_words(&m->rack.noise, words);
    if (sbw_rng_set_words(&m->rack.noise, words)) {
        snprintf(why, n, "the noise generator's increment is even (no PCG64 state)");
        return -1;
    }
    return 0;
}

const sbw_model SBW_MODEL = {
    sizeof(sbw_rack_model),
    STATE_FIELDS,
    (int)(sizeof STATE_FIELDS / sizeof STATE_FIELDS[0]),
    1u,
    NULL,
    init,
    step,
    restored,
    NULL,
};
