/*
 * VehiclePlantNative: the vehicle plant of sbw_vehicle_plant.c as a model of the FMI layer
 * (fmu_src/native/fmi/sbw_fmu.h), doing what the Python FMU VehiclePlant does
 * (fmu_src/vehicle_plant.py):
 *
 * - check: none in the layer: sbw_vehicle_plant_derive checks every parameter in the order the
 *   twin builds its parameter sets (the tire first, and the tire_* parameters only without a
 *   tire_file, as the twin), with the twin's ParameterError messages;
 * - init: VehiclePlantModel(...): the derived part (kernel constants, the tire or the TIR file's,
 *   the road's tables) into the cache, then the initial state, outputs and first measurement; a
 *   TIR file that cannot be opened fails with the OSError Python's open raises;
 * - step: VehiclePlantModel.advance and _publish. A bad input is not refused: it flows into the
 *   model as in the twin; an infinite road-wheel angle fails as the twin's math.cos does
 *   (ValueError: math domain error); otherwise a non-finite output fails the step (the layer);
 * - restored: the sensors' generator words are checked.
 * The dynamic state a serialized state carries is STATE_FIELDS: the 22 states of
 * vehicle_models.vehicle.STATE_NAMES, the outputs of the last model evaluation, the measured
 * signals and the generator.
 */
#include <math.h>
#include <stddef.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "sbw_fmu.h"
#include "sbw_python_errors.h"
#include "sbw_vehicle_fmu.h"

#define D(f) {#f, SBW_F64, offsetof(sbw_vehicle_model, s.f)}
#define W(f) {#f, SBW_U64, offsetof(sbw_vehicle_model, s.f)}
static const sbw_field STATE_FIELDS[] = {
    D(x[0]), D(x[1]), D(x[2]), D(x[3]), D(x[4]), D(x[5]), D(x[6]), D(x[7]), D(x[8]), D(x[9]), D(x[10]),
    D(x[11]), D(x[12]), D(x[13]), D(x[14]), D(x[15]), D(x[16]), D(x[17]), D(x[18]), D(x[19]), D(x[20]),
    D(x[21]),
    D(out.accel_x), D(out.accel_y), D(out.accel_y_imu), D(out.front_grip_utilization),
    D(out.fz[0]), D(out.fz[1]), D(out.fz[2]), D(out.fz[3]), D(out.fy[0]), D(out.fy[1]), D(out.fy[2]),
    D(out.fy[3]), D(out.mz[0]), D(out.mz[1]), D(out.mz[2]), D(out.mz[3]),
    D(out.kingpin_moment), D(out.rack_force), D(out.feedback_torque),
    D(measured[0]), D(measured[1]), D(measured[2]),
    W(rng.state_high), W(rng.state_low), W(rng.inc_high), W(rng.inc_low),
};
#undef D
#undef W

/* the states above are vehicle_models.vehicle.STATE_NAMES: a new state needs a line here */
typedef char sbw_vehicle_fields_cover_the_states[SBW_VEHICLE_N_STATES == 22 ? 1 : -1];

static void release(void *cache) {
    sbw_vehicle_plant_release((sbw_vehicle_plant_derived *)cache);
    free(cache);
}

/* the twin's exception for a message of the plant: its ParameterError, else a ValueError */
static void with_kind(const char *text, char *why, size_t n) {
    snprintf(why, n, "%s: %s", strncmp(text, "parameter '", 11) == 0 ? "ParameterError" : "ValueError", text);
}

static int init(void *data, void **cache, char *why, size_t n) {
    sbw_vehicle_model *m = (sbw_vehicle_model *)data;
    sbw_vehicle_plant_derived *d = (sbw_vehicle_plant_derived *)calloc(1, sizeof *d);
    char text[600];
    if (d == NULL) {
        snprintf(why, n, "MemoryError: out of memory for the vehicle's derived data");
        return -1;
    }
    if (m->p.tire_file[0] != '\0' && sbw_py_open_refuses(m->p.tire_file, why, n)) { /* read_tir's first act */
        release(d);
        return -1;
    }
    if (sbw_vehicle_plant_init(&m->p, d, &m->s, text, sizeof text)) {
        with_kind(text, why, n);
        release(d);
        return -1;
    }
    *cache = d;
    sbw_vehicle_plant_outputs_of(&m->s, &m->out);
    return 0;
}

static int step(void *data, void *cache, double time, double step, char *why, size_t n) {
    sbw_vehicle_model *m = (sbw_vehicle_model *)data;
    char text[600];
    (void)time;
    /* the twin integrates (compiled), then its Python outputs take math.cos of the angle */
    if (sbw_py_trig_refuses(m->in.steer_angle, why, n)) return -1;
    if (sbw_vehicle_plant_advance((const sbw_vehicle_plant_derived *)cache, &m->s, m->in.steer_angle,
                                  m->in.accel_cmd, step, text, sizeof text)) {
        with_kind(text, why, n);
        return -1;
    }
    sbw_vehicle_plant_outputs_of(&m->s, &m->out);
    return 0;
}

static int restored(void *data, char *why, size_t n) {
    sbw_vehicle_model *m = (sbw_vehicle_model *)data;
    uint64_t words[4];
    sbw_rng_get_words(&m->s.rng, words);
    if (sbw_rng_set_words(&m->s.rng, words)) {
        snprintf(why, n, "the sensors' generator increment is even (no PCG64 state)");
        return -1;
    }
    return 0;
}

const sbw_model SBW_MODEL = {
    sizeof(sbw_vehicle_model),
    STATE_FIELDS,
    (int)(sizeof STATE_FIELDS / sizeof STATE_FIELDS[0]),
    1u,
    NULL,
    init,
    step,
    restored,
    release,
};
