/*
 * DriverNative: the driver of sbw_driver.c as a model of the FMI layer
 * (fmu_src/native/fmi/sbw_fmu.h), doing what the Python FMU Driver does (fmu_src/driver.py):
 *
 * - check: the maneuver's choices and the ranges are the layer's (maneuver first, as
 *   DriverParameters validates its fields in order), then the target_speed rule;
 * - init: Driver(params): the csv manoeuvre's table is read from csv_path into the cache (a
 *   state does not carry it: it is read again when a state with other parameters is set or a
 *   serialized state is read); the outputs: no command yet, the reference line at x;
 * - step: Driver.step. A bad input is not refused: it flows into the commands as in the twin,
 *   which raises only in the path follower (math.cos of an infinite yaw; a preview point on the
 *   car, where the curvature divides by zero); the step fails with that exception, checked in
 *   the twin's order; otherwise a non-finite output fails the step (the layer).
 * The dynamic state a serialized state carries is STATE_FIELDS; the manoeuvre's index and the
 * amplitudes follow from the parameters.
 */
#include <math.h>
#include <stddef.h>
#include <stdio.h>
#include <stdlib.h>

#include "sbw_driver_fmu.h"
#include "sbw_fmu.h"
#include "sbw_python_errors.h"

#define D(f) {#f, SBW_F64, offsetof(sbw_driver_model, driver.f)}
static const sbw_field STATE_FIELDS[] = {D(handwheel), D(speed_integral)};
#undef D

static const sbw_driver_table NO_TABLE = {0, NULL, NULL};

static int check(const void *data, int group, char *why, size_t n) {
    (void)group; /* one group: DriverParameters */
    return sbw_driver_check_rules(&((const sbw_driver_model *)data)->p, why, n);
}

static void release(void *cache) {
    sbw_driver_table_free((sbw_driver_table *)cache);
    free(cache);
}

static int init(void *data, void **cache, char *why, size_t n) {
    sbw_driver_model *m = (sbw_driver_model *)data;
    sbw_driver_table *table = (sbw_driver_table *)calloc(1, sizeof *table);
    const char *kind = "MemoryError";
    char text[600];
    if (table == NULL || sbw_driver_fmu_init(&m->driver, table, &m->p, m->in.x, &m->out, &kind, text, sizeof text)) {
        snprintf(why, n, "%s: %s", kind, table == NULL ? "out of memory for the csv table" : text);
        if (table != NULL) release(table);
        return -1;
    }
    if (table->n == 0) release(table); /* no csv manoeuvre: no cache */
    else *cache = table;
    return 0;
}

/* Driver.path_following_angle's refusals in the twin's order: math.cos(yaw), then the
 * curvature's division (the same expressions as sbw_driver_path_following_angle) */
static int path_follower_refuses(const sbw_driver_params *p, double x, double y, double yaw, double speed,
                                 char *why, size_t n) {
    double look, cy, sy, xp, yp, dx, dy;
    if (sbw_py_trig_refuses(yaw, why, n)) return -1;
    look = p->preview_time * speed > p->preview_min_distance ? p->preview_time * speed : p->preview_min_distance;
    cy = cos(yaw);
    sy = sin(yaw);
    xp = x + look * cy;
    yp = sbw_driver_reference(p, xp);
    dx = (xp - x) * cy + (yp - y) * sy;
    dy = -(xp - x) * sy + (yp - y) * cy;
    if (dx * dx + dy * dy == 0.0) {
        snprintf(why, n, "ZeroDivisionError: float division by zero");
        return -1;
    }
    return 0;
}

static int step(void *data, void *cache, double time, double step, char *why, size_t n) {
    sbw_driver_model *m = (sbw_driver_model *)data;
    if (m->driver.maneuver == SBW_DLC &&
        path_follower_refuses(&m->p, m->in.x, m->in.y, m->in.yaw, m->in.vehicle_speed, why, n))
        return -1;
    sbw_driver_fmu_step(&m->driver, &m->p, cache != NULL ? (const sbw_driver_table *)cache : &NO_TABLE, time, step,
                        m->in.x, m->in.y, m->in.yaw, m->in.vehicle_speed, &m->out);
    return 0;
}

const sbw_model SBW_MODEL = {
    sizeof(sbw_driver_model),
    STATE_FIELDS,
    (int)(sizeof STATE_FIELDS / sizeof STATE_FIELDS[0]),
    1u,
    check,
    init,
    step,
    NULL,
    release,
};
