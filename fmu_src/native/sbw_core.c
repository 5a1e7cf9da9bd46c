/*
 * The estimator's arithmetic: see sbw_core.h. Each function names the Python method it ports;
 * the order of the floating-point operations is that of the Python code, so that the results
 * are the same doubles (compile without -ffast-math and with -ffp-contract=off).
 */
#include "sbw_core.h"

#include <locale.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#define SBW_PI 3.141592653589793 /* math.pi */
#define SBW_GRAVITY 9.81         /* force_fusion.GRAVITY */
#define GRIP_INFORMATIVE 0.7
#define GRIP_ADAPT_TIME 0.3
#define GRIP_RELAX_TIME 5.0
#define DR_LINEAR_UTILIZATION 0.5
#define CONSISTENCY_FORCE 300.0
#define ROUGHNESS_LAG 0.01
#define ROUGHNESS_HIGH_PASS 0.005
#define ROUGHNESS_TIME 0.5
#define INNOVATION_FLOOR 0.4
#define INNOVATION_SCALE 1.0
#define DO_NOISE_VARIANCE 100.0
#define GAIN_PRIOR_VARIANCE 0.01

/* Python's max(a, b) and min(a, b) for floats: the first unless the second is larger (smaller). */
static double py_max(double a, double b) { return b > a ? b : a; }
static double py_min(double a, double b) { return b < a ? b : a; }

/* --- tables (params.interpolate, parse_keq_table, parse_grip_table) -------------------- */

static double interpolate(const sbw_table *t, double x) {
    int i = 0;
    double w;
    if (x <= t->x[0]) return t->y[0];
    if (x >= t->x[t->n - 1]) return t->y[t->n - 1];
    while (i + 1 < t->n && t->x[i + 1] <= x) i++; /* bisect_right(xs, x) - 1 */
    w = (x - t->x[i]) / (t->x[i + 1] - t->x[i]);
    return t->y[i] + w * (t->y[i + 1] - t->y[i]);
}

static int is_space(char c) { return c == ' ' || c == '\t' || c == '\n' || c == '\r' || c == '\v' || c == '\f'; }
static int is_digit(char c) { return c >= '0' && c <= '9'; }

/* A decimal number of the tables' grammar (fmu_src/tables.py, the Python FMU's): ASCII, as
 * Python's float() reads it (surrounding blanks, a sign, digits with single underscores between
 * them, a fraction, an exponent), of any length the string allows; 0 and *out set, or -1. Names
 * such as "inf" and "nan" are refused here, as the tables refuse them after float(). strtod is
 * given the number with the C locale's decimal point replaced by the host's, so a host that
 * set a locale with a decimal comma reads the same value. */
static int parse_number(const char *begin, const char *end, double *out) {
    char buf[SBW_MAX_STRING + 8], *stop;
    const char *point = localeconv()->decimal_point;
    size_t n = 0, plen = strlen(point);
    int digits = 0;
    while (begin < end && is_space(*begin)) begin++;
    while (end > begin && is_space(end[-1])) end--;
    for (const char *c = begin; c < end; c++) {
        if (*c == '_') {
            if (c == begin || c + 1 == end || !is_digit(c[-1]) || !is_digit(c[1])) return -1;
            continue;
        }
        if (!(is_digit(*c) || *c == '.' || *c == 'e' || *c == 'E' || *c == '+' || *c == '-')) return -1;
        if (is_digit(*c)) digits = 1;
        if (*c == '.') {
            if (n + plen >= sizeof buf) return -1;
            memcpy(buf + n, point, plen);
            n += plen;
            continue;
        }
        if (n + 1 >= sizeof buf) return -1;
        buf[n++] = *c;
    }
    if (!digits) return -1;
    buf[n] = '\0';
    {   /* the grammar: [+-] (d+ [. d*] | . d+) ([eE] [+-] d+)? */
        const char *c = begin;
        int mant = 0;
        if (*c == '+' || *c == '-') c++;
        while (c < end && (is_digit(*c) || *c == '_')) { c++; mant = 1; }
        if (c < end && *c == '.') {
            c++;
            while (c < end && (is_digit(*c) || *c == '_')) { c++; mant = 1; }
        }
        if (!mant) return -1;
        if (c < end && (*c == 'e' || *c == 'E')) {
            int exp = 0;
            c++;
            if (c < end && (*c == '+' || *c == '-')) c++;
            while (c < end && (is_digit(*c) || *c == '_')) { c++; exp = 1; }
            if (!exp) return -1;
        }
        if (c != end) return -1;
    }
    *out = strtod(buf, &stop);
    return (*stop == '\0' && isfinite(*out)) ? 0 : -1;
}

/* "x:y, x:y, ..." -> table (as _parse_pairs); 0, or -1 for anything else. */
static int parse_pairs(const char *text, sbw_table *t) {
    const char *item = text;
    t->n = 0;
    for (;;) {
        const char *comma = strchr(item, ','), *end = comma ? comma : item + strlen(item);
        const char *colon = memchr(item, ':', (size_t)(end - item));
        if (colon == NULL || memchr(colon + 1, ':', (size_t)(end - colon - 1)) != NULL) return -1;
        if (t->n >= SBW_MAX_TABLE) return -1;
        if (parse_number(item, colon, &t->x[t->n]) || parse_number(colon + 1, end, &t->y[t->n])) return -1;
        t->n++;
        if (comma == NULL) return 0;
        item = comma + 1;
    }
}

static int increasing(const double *v, int n) {
    for (int i = 1; i < n; i++)
        if (!(v[i] > v[i - 1])) return 0;
    return 1;
}

/* the tables' rules, worded as fmu_src/tables.py (KEQ_ALLOWED, GRIP_ALLOWED) words them */
#define STR(x) #x
#define TABLE_LIMITS(pairs, bytes) "at most " STR(pairs) " pairs and " STR(bytes) " bytes; numbers in ASCII decimal"
#define LIMITS TABLE_LIMITS(64, 4095)
typedef char sbw_limits_are_the_worded_ones[SBW_MAX_TABLE == 64 && SBW_MAX_STRING == 4096 ? 1 : -1];
static const char KEQ_ALLOWED[] =
    "'ay:k, ay:k, ...' with ay >= 0 m/s2 strictly increasing and k > 0 N/rad (at least one pair, " LIMITS ")";
static const char GRIP_ALLOWED[] =
    "'util:ratio, util:ratio, ...' with utilisation in [0, 1] strictly increasing and the trail "
    "ratio in [0, 2] strictly decreasing (at least two pairs, " LIMITS ")";

static int parse_keq(const char *text, sbw_table *t) {
    if (parse_pairs(text, t) || t->n < 1 || !increasing(t->x, t->n)) return -1;
    for (int i = 0; i < t->n; i++)
        if (!(t->x[i] >= 0.0 && t->y[i] > 0.0)) return -1;
    return 0;
}

/* the grip table as GripTable holds it: trail ratio increasing -> utilisation */
static int parse_grip(const char *text, sbw_table *t) {
    sbw_table raw;
    if (parse_pairs(text, &raw) || raw.n < 2 || !increasing(raw.x, raw.n)) return -1;
    for (int i = 0; i < raw.n; i++) {
        if (!(raw.x[i] >= 0.0 && raw.x[i] <= 1.0 && raw.y[i] >= 0.0 && raw.y[i] <= 2.0)) return -1;
        if (i > 0 && !(raw.y[i] < raw.y[i - 1])) return -1;
    }
    t->n = raw.n;
    for (int i = 0; i < raw.n; i++) {
        t->x[i] = raw.y[raw.n - 1 - i];
        t->y[i] = raw.x[raw.n - 1 - i];
    }
    return 0;
}

/* the refusal of a table, as fmu_src/tables.py words it: the first 200 bytes of the value, each
 * byte outside printable ASCII as '?', and "..." if it is longer */
static void refuse_text(char *why, unsigned long n, const char *name, const char *value, const char *allowed) {
    char shown[201];
    size_t i = 0;
    for (; value[i] != '\0' && i < 200; i++) {
        unsigned char c = (unsigned char)value[i];
        shown[i] = c >= 32 && c < 127 ? (char)c : '?';
    }
    shown[i] = '\0';
    snprintf(why, n, "parameter '%s' = '%s%s' is invalid: allowed %s", name, shown, value[i] != '\0' ? "..." : "",
             allowed);
}

/* --- the tables as arrays of Real parameters (fmu_src/tables.py: TableArrays, array_table) --- */

typedef char sbw_array_pairs_are_the_worded_ones[SBW_ARRAY_PAIRS == 32 ? 1 : -1];
typedef struct {
    const char *table, *points, *x, *y, *allowed;
    int min_pairs, keq; /* keq: the keq table's rule, else the grip table's */
} table_arrays;
static const table_arrays KEQ_ARRAYS = {
    "keq_table", "keq_table_points", "keq_table_lateral_accel", "keq_table_keq",
    "pairs i = 1..keq_table_points of keq_table_lateral_accel_i : keq_table_keq_i with keq_table_lateral_accel_i "
    ">= 0 m/s2 strictly increasing and keq_table_keq_i > 0 N/rad, finite (at least one pair, at most 32)",
    1, 1};
static const table_arrays GRIP_ARRAYS = {
    "grip_table", "grip_table_points", "grip_table_utilization", "grip_table_trail_ratio",
    "pairs i = 1..grip_table_points of grip_table_utilization_i : grip_table_trail_ratio_i with "
    "grip_table_utilization_i in [0, 1] strictly increasing and grip_table_trail_ratio_i in [0, 2] strictly "
    "decreasing, finite (at least two pairs, at most 32)",
    2, 0};

/* pairs 0..n-1 of xs, ys against the table's rule: 0, or -1 with the message (as array_table) */
static int check_arrays(const table_arrays *a, int n, const double *xs, const double *ys, char *why,
                        unsigned long size) {
    char value[40];
    if (n < a->min_pairs) {
        snprintf(why, size, "parameter '%s' = %d is invalid: allowed 0 (the String %s holds the table) or %d to %d %s",
                 a->points, n, a->table, a->min_pairs, SBW_ARRAY_PAIRS, a->allowed);
        return -1;
    }
    for (int i = 0; i < n; i++) {
        double x = xs[i], y = ys[i];
        int x_ok, y_ok;
        if (a->keq) {
            x_ok = isfinite(x) && x >= 0.0 && (i == 0 || x > xs[i - 1]);
            y_ok = isfinite(y) && y > 0.0;
        } else {
            x_ok = isfinite(x) && 0.0 <= x && x <= 1.0 && (i == 0 || x > xs[i - 1]);
            y_ok = isfinite(y) && 0.0 <= y && y <= 2.0 && (i == 0 || y < ys[i - 1]);
        }
        if (!x_ok || !y_ok) {
            snprintf(why, size, "parameter '%s_%d' = %s (pair %d of %s = %d) is invalid: allowed %s",
                     x_ok ? a->y : a->x, i + 1, sbw_repr(x_ok ? y : x, value), i + 1, a->points, n, a->allowed);
            return -1;
        }
    }
    return 0;
}

int sbw_check_table_arrays(const sbw_params *p, char *why, unsigned long n) {
    if (p->keq_table_points > 0 &&
        check_arrays(&KEQ_ARRAYS, p->keq_table_points, p->keq_table_lateral_accel, p->keq_table_keq, why, n))
        return -1;
    if (p->grip_table_points > 0 &&
        check_arrays(&GRIP_ARRAYS, p->grip_table_points, p->grip_table_utilization, p->grip_table_trail_ratio, why,
                     n))
        return -1;
    return 0;
}

/* the keq table, from its arrays or its String (both checked) */
static void keq_table(const sbw_params *p, sbw_table *t) {
    if (p->keq_table_points <= 0) {
        parse_keq(p->keq_table, t);
        return;
    }
    t->n = p->keq_table_points;
    for (int i = 0; i < t->n; i++) {
        t->x[i] = p->keq_table_lateral_accel[i];
        t->y[i] = p->keq_table_keq[i];
    }
}

/* the grip table as parse_grip holds it (trail ratio increasing -> utilisation), from its
 * arrays or its String (both checked) */
static void grip_table(const sbw_params *p, sbw_table *t) {
    int n = p->grip_table_points;
    if (n <= 0) {
        parse_grip(p->grip_table, t);
        return;
    }
    t->n = n;
    for (int i = 0; i < n; i++) {
        t->x[i] = p->grip_table_trail_ratio[n - 1 - i];
        t->y[i] = p->grip_table_utilization[n - 1 - i];
    }
}

int sbw_check_tables(const sbw_params *p, char *why, unsigned long n) {
    sbw_table t;
    double w2h;
    if (p->keq_table_points <= 0 && parse_keq(p->keq_table, &t)) {
        refuse_text(why, n, "keq_table", p->keq_table, KEQ_ALLOWED);
        return -1;
    }
    if (p->grip_table_points <= 0 && parse_grip(p->grip_table, &t)) {
        refuse_text(why, n, "grip_table", p->grip_table, GRIP_ALLOWED);
        return -1;
    }
    w2h = pow(2.0 * SBW_PI * p->roll_frequency, 2.0) * p->imu_height_above_roll_axis;
    if (w2h * p->roll_gradient >= 0.9) {
        char value[32], bound[32];
        snprintf(why, n,
                 "parameter 'roll_gradient' = %s is invalid: allowed < 0.9 / ((2 pi roll_frequency)^2 "
                 "imu_height_above_roll_axis) = %s rad.s2/m (else the accelerometer's roll acceleration "
                 "term cannot be inverted)", sbw_repr(p->roll_gradient, value), sbw_repr(0.9 / w2h, bound));
        return -1;
    }
    return 0;
}

/* --- disturbance observer (do.py) ------------------------------------------------------ */

static void do_reset(sbw_do *d) {
    d->dt = d->beta = d->alpha = d->gamma = 0.0;
    d->has_z = 0;
    d->z = 0.0;
    d->last_force = 0.0;
    d->velocity = 0.0;
    d->friction_velocity_estimate = 0.0;
    d->has_last_position = 0;
    d->last_position = 0.0;
    d->disturbance = 0.0;
    d->load_force = 0.0;
}

static void do_init(sbw_do *d, const sbw_params *p) {
    d->L = p->observer_bandwidth;
    d->force_per_amp = p->motor_to_rack_ratio * p->motor_torque_constant;
    d->torque_per_newton = p->steering_arm / p->steering_ratio;
    do_reset(d);
}

static double do_friction(const sbw_params *p, double velocity) {
    double s = velocity / p->stribeck_velocity;
    double level = p->coulomb_friction + (p->static_friction - p->coulomb_friction) * exp(-s * s);
    return level * tanh(velocity / p->friction_velocity) + p->viscous_friction * velocity;
}

static double do_update(sbw_do *d, const sbw_params *p, double motor_current, double rack_position, double dt) {
    double u, lmv;
    if (dt != d->dt) {
        d->dt = dt;
        d->beta = exp(-dt / p->velocity_time_constant);
        d->alpha = exp(-d->L * dt);
        d->gamma = exp(-dt / p->friction_velocity_time_constant);
    }
    if (d->has_last_position && dt > 0.0) {
        double beta = d->beta, gamma = d->gamma;
        double quotient = (rack_position - d->last_position) / dt;
        d->velocity = beta * d->velocity + (1.0 - beta) * quotient;
        d->friction_velocity_estimate = gamma * d->friction_velocity_estimate + (1.0 - gamma) * quotient;
    }
    d->last_position = rack_position;
    d->has_last_position = 1;
    u = d->force_per_amp * motor_current;
    lmv = d->L * p->rack_equivalent_mass * d->velocity;
    if (!d->has_z) {
        d->z = -u - lmv;
        d->has_z = 1;
    } else {
        double alpha = d->alpha;
        d->z = alpha * d->z - (1.0 - alpha) * (0.5 * (u + d->last_force) + lmv);
    }
    d->last_force = u;
    d->disturbance = -(d->z + lmv);
    d->load_force = d->disturbance - do_friction(p, d->friction_velocity_estimate);
    return d->load_force * d->torque_per_newton;
}

/* --- dynamics reconstruction (dr.py) --------------------------------------------------- */

static void rate_init(sbw_rate_filter *f, double tau) {
    f->tau = tau;
    f->has_previous = 0;
    f->previous = f->smoothed = f->rate = 0.0;
    f->dt = f->beta = 0.0;
}

static double rate_update(sbw_rate_filter *f, double value, double dt) {
    double beta, first, second;
    if (!f->has_previous || !(dt > 0.0)) {
        f->previous = f->smoothed = value;
        f->has_previous = 1;
        return f->rate;
    }
    if (dt != f->dt) {
        f->dt = dt;
        f->beta = exp(-dt / f->tau);
    }
    beta = f->beta;
    f->previous = first = beta * f->previous + (1.0 - beta) * value;
    second = beta * f->smoothed + (1.0 - beta) * first;
    f->rate = (second - f->smoothed) / dt;
    f->smoothed = second;
    return f->rate;
}

static void logic_init(sbw_logic *s, const sbw_params *p, double k0) {
    s->enabled = p->saturation_logic;
    rate_init(&s->steer_rate, p->derivative_time_constant);
    rate_init(&s->jerk, p->derivative_time_constant);
    s->rate_band = p->steer_rate_dead_band;
    s->jerk_band = p->lateral_jerk_dead_band;
    s->fraction = p->follow_fraction;
    s->dwell_time = p->saturation_dwell_time;
    s->wheelbase = p->cg_to_front_axle + p->cg_to_rear_axle;
    s->understeer = py_max(p->mass * (p->cg_to_rear_axle - p->cg_to_front_axle) / (s->wheelbase * k0), 0.0);
    s->saturated = 0;
    s->delta_emax = 0.0;
    s->dwell = 0.0;
    s->candidate = 0.0;
}

static double logic_update(sbw_logic *s, double steer_angle, double lateral_accel, double dt, double speed) {
    double rate = rate_update(&s->steer_rate, steer_angle, dt);
    double jerk = rate_update(&s->jerk, lateral_accel, dt);
    double expected;
    if (!s->enabled) return steer_angle;
    expected = 1.0 / (s->wheelbase / (speed * speed) + s->understeer) * fabs(rate);
    if (fabs(rate) > s->rate_band && expected > s->jerk_band) {
        if (copysign(1.0, rate) * jerk > py_max(s->fraction * expected, s->jerk_band)) {
            s->saturated = 0;
            s->delta_emax = 0.0;
            s->dwell = 0.0;
        } else if (!s->saturated) {
            if (s->dwell == 0.0) s->candidate = steer_angle;
            s->dwell += dt;
            if (s->dwell >= s->dwell_time - 1e-9 * py_max(s->dwell_time, dt)) {
                s->saturated = 1;
                s->delta_emax = s->candidate;
            }
        }
    }
    return s->saturated ? s->delta_emax : steer_angle;
}

static void logic_restart(sbw_logic *s) {
    s->steer_rate.has_previous = 0;
    s->jerk.has_previous = 0;
}

static void logic_reset(sbw_logic *s) {
    logic_restart(s);
    s->steer_rate.rate = s->jerk.rate = 0.0;
    s->saturated = 0;
    s->delta_emax = 0.0;
    s->dwell = 0.0;
}

static void dr_reset(sbw_dr *r) {
    r->has_lookup = 0;
    r->lookup_accel = 0.0;
    r->dt = r->beta = 0.0;
}

static void dr_init(sbw_dr *r, const sbw_params *p) {
    double wheelbase, top;
    keq_table(p, &r->table); /* checked by sbw_check_table_arrays and sbw_check_tables */
    logic_init(&r->logic, p, r->table.y[0]);
    r->torque_gain = p->total_trail / p->steering_ratio;
    wheelbase = p->cg_to_front_axle + p->cg_to_rear_axle;
    top = r->table.x[r->table.n - 1];
    r->force_limit = top > 0.0 ? p->mass * p->cg_to_rear_axle / wheelbase * top : HUGE_VAL;
    r->lookup_tau = p->keq_lookup_time_constant;
    dr_reset(r);
}

static double dr_lookup(sbw_dr *r, double lateral_accel, double dt) {
    if (!r->has_lookup) {
        r->lookup_accel = lateral_accel;
        r->has_lookup = 1;
        return lateral_accel;
    }
    if (dt != r->dt) {
        r->dt = dt;
        r->beta = exp(-dt / r->lookup_tau);
    }
    r->lookup_accel = r->beta * r->lookup_accel + (1.0 - r->beta) * lateral_accel;
    return r->lookup_accel;
}

typedef struct {
    double keq, delta_e, torque, torque_linear;
} sbw_reconstruction;

/* 0 below min_speed (the logic reset), 1 with *rec set */
static int dr_reconstruct(sbw_dr *r, const sbw_params *p, const sbw_inputs *in, double dt, sbw_reconstruction *rec) {
    double delta_e, k, a, b, r_over_u, v_over_u, alpha_f, force;
    if (in->vehicle_speed < p->min_speed) {
        logic_reset(&r->logic);
        dr_reset(r);
        return 0;
    }
    delta_e = logic_update(&r->logic, in->steer_angle, in->lateral_accel, dt, in->vehicle_speed);
    k = interpolate(&r->table, fabs(dr_lookup(r, in->lateral_accel, dt)));
    a = p->cg_to_front_axle;
    b = p->cg_to_rear_axle;
    r_over_u = in->yaw_rate / in->vehicle_speed;
    v_over_u = 0.5 * (delta_e - (a - b) * r_over_u - p->mass * in->lateral_accel / k);
    alpha_f = delta_e - v_over_u - a * r_over_u;
    force = py_min(py_max(k * alpha_f, -r->force_limit), r->force_limit);
    rec->keq = k;
    rec->delta_e = delta_e;
    rec->torque = r->torque_gain * force;
    if (delta_e == in->steer_angle) {
        rec->torque_linear = rec->torque;
    } else {
        double d = in->steer_angle;
        double alpha_lin = d - 0.5 * (d - (a - b) * r_over_u - p->mass * in->lateral_accel / k) - a * r_over_u;
        rec->torque_linear = r->torque_gain * py_min(py_max(k * alpha_lin, -r->force_limit), r->force_limit);
    }
    return 1;
}

/* --- the paper's Kalman fusion (fusion.py) --------------------------------------------- */

static void kalman_reset(sbw_kalman *f) {
    f->x1 = f->x2 = 0.0;
    f->p11 = f->p12 = f->p22 = 0.0;
    f->k1 = f->k2 = 0.0;
}

static void kalman_init(sbw_kalman *f, const sbw_params *p) {
    double a = p->cg_to_front_axle, b = p->cg_to_rear_axle, m = p->mass, iz = p->yaw_inertia;
    f->R = p->measurement_noise;
    f->q_v = p->process_noise_v;
    f->q_r = p->process_noise_r;
    f->a[0] = -2.0 / m;
    f->a[1] = -(a - b) / m;
    f->a[2] = -(a - b) / iz;
    f->a[3] = -(a * a + b * b) / iz;
    f->b[0] = 1.0 / m;
    f->b[1] = a / iz;
    f->c = p->total_trail / p->steering_ratio;
    f->front = a;
    kalman_reset(f);
}

static double kalman_step(sbw_kalman *f, double steer_prev, double speed, double keq, double delta_e,
                          double torque_do, double dt) {
    double a11 = f->a[0], a12 = f->a[1], a21 = f->a[2], a22 = f->a[3];
    double ku = keq / speed;
    double e11 = a11 * ku * dt, e12 = (a12 * ku - speed) * dt, e21 = a21 * ku * dt, e22 = a22 * ku * dt;
    double s11 = 0.5 * (e11 * e11 + e12 * e21), s12 = 0.5 * (e11 * e12 + e12 * e22);
    double s21 = 0.5 * (e21 * e11 + e22 * e21), s22 = 0.5 * (e21 * e12 + e22 * e22);
    double f11 = 1.0 + e11 + s11, f12 = e12 + s12, f21 = e21 + s21, f22 = 1.0 + e22 + s22;
    double b1 = f->b[0] * keq, b2 = f->b[1] * keq;
    double g1 = dt * (b1 + 0.5 * (e11 * b1 + e12 * b2)), g2 = dt * (b2 + 0.5 * (e21 * b1 + e22 * b2));
    double c = f->c * keq;
    double h1 = -c / speed, h2 = -c * f->front / speed;
    double x1, x2, p11, p12, p22, fp11, fp12, fp21, fp22, y, ph1, ph2, s, k1, k2;
    double m11, m12, m21, m22, mp11, mp12, mp21, mp22, r;
    x1 = f11 * f->x1 + f12 * f->x2 + g1 * steer_prev;
    x2 = f21 * f->x1 + f22 * f->x2 + g2 * steer_prev;
    p11 = f->p11;
    p12 = f->p12;
    p22 = f->p22;
    fp11 = f11 * p11 + f12 * p12;
    fp12 = f11 * p12 + f12 * p22;
    fp21 = f21 * p11 + f22 * p12;
    fp22 = f21 * p12 + f22 * p22;
    p11 = fp11 * f11 + fp12 * f12 + f->q_v * dt;
    p12 = fp11 * f21 + fp12 * f22;
    p22 = fp21 * f21 + fp22 * f22 + f->q_r * dt;
    c = f->c * keq;
    y = torque_do - c * delta_e - (h1 * x1 + h2 * x2);
    ph1 = p11 * h1 + p12 * h2;
    ph2 = p12 * h1 + p22 * h2;
    s = h1 * ph1 + h2 * ph2 + f->R;
    k1 = ph1 / s;
    k2 = ph2 / s;
    x1 += k1 * y;
    x2 += k2 * y;
    m11 = 1.0 - k1 * h1;
    m12 = -k1 * h2;
    m21 = -k2 * h1;
    m22 = 1.0 - k2 * h2;
    mp11 = m11 * p11 + m12 * p12;
    mp12 = m11 * p12 + m12 * p22;
    mp21 = m21 * p11 + m22 * p12;
    mp22 = m21 * p12 + m22 * p22;
    r = f->R;
    f->p11 = mp11 * m11 + mp12 * m12 + r * k1 * k1;
    f->p12 = mp11 * m21 + mp12 * m22 + r * k1 * k2;
    f->p22 = mp21 * m21 + mp22 * m22 + r * k2 * k2;
    f->x1 = x1;
    f->x2 = x2;
    f->k1 = k1;
    f->k2 = k2;
    return h1 * x1 + h2 * x2 + c * delta_e;
}

/* --- the product's fusion (force_fusion.py) -------------------------------------------- */

static void force_limit(sbw_force *f);

static void force_reset(sbw_force *f) {
    f->started = f->restart = f->restart_rough = 0;
    f->a1 = f->a2 = f->r1 = f->r2 = 0.0;
    f->roll = f->roll_rate = 0.0;
    f->force_max = f->force_limit;
    f->grip_utilization = 0.0;
    f->phi = f->gxx = f->gxy = 0.0;
    f->grip_trail = f->trail0;
    f->relaxed = f->cxx = f->cxy = 0.0;
    f->lag1 = f->lag2 = f->hp1 = f->hp2 = f->roughness_power = 0.0;
    f->dr_share = 0.0;
    f->phi_model = 0.0;
    f->gain = 1.0;
    f->gain_variance = GAIN_PRIOR_VARIANCE;
    f->applied_gain = 1.0;
    f->offset_mean = f->offset = 0.0;
    f->innovation = 0.0;
    f->crossover = f->wc0;
    f->doubt = 0.0;
    f->q = 0.0;
    f->force_torque = 0.0;
    f->model = f->model_torque = 0.0;
}

static void force_init(sbw_force *f, const sbw_params *p) {
    double wheelbase = p->cg_to_front_axle + p->cg_to_rear_axle;
    double w = 2.0 * SBW_PI * p->roll_frequency, h = p->imu_height_above_roll_axis, regularisation;
    f->ay_gain = p->mass * p->cg_to_rear_axle / wheelbase / p->steering_ratio;
    f->r_gain = p->yaw_inertia / wheelbase / p->steering_ratio;
    f->roll_on = p->roll_gradient > 0.0;
    f->w2g = w * w * p->roll_gradient;
    f->w2 = w * w;
    f->c1 = 2.0 * p->roll_damping_ratio * w;
    f->imu_x = p->imu_position_x;
    f->phi_gain = SBW_GRAVITY + h * w * w;
    f->rate_gain = h * f->c1;
    f->inverse = f->roll_on ? 1.0 / (1.0 - h * f->w2g) : 1.0;
    f->trail0 = p->model_trail;
    f->L = p->observer_bandwidth;
    grip_table(p, &f->grip); /* checked by sbw_check_table_arrays and sbw_check_tables */
    f->force_limit = p->front_force_limit;
    f->ratio = p->steering_ratio;
    f->dr_weight = p->dr_weight;
    f->log_ratio = log(p->dr_consistency_ratio);
    f->log_linear = log(p->dr_linear_consistency_ratio);
    regularisation = CONSISTENCY_FORCE * p->model_trail / p->steering_ratio;
    f->consistency_floor = regularisation * regularisation;
    f->rough_low = p->roughness_threshold;
    f->rough_high = p->roughness_threshold + p->roughness_width;
    f->z = p->gain_significance;
    f->dead = fabs(p->current_offset) * p->motor_to_rack_ratio * p->motor_torque_constant * p->steering_arm /
              p->steering_ratio;
    f->wc0 = p->fusion_crossover;
    f->wdoubt = p->doubt_crossover;
    f->dt = -1.0;
    f->bm = f->ba = f->bl = f->bg = f->blag = f->bhp = f->brough = f->ak = f->qk = f->qlim = f->be = f->bo = 0.0;
    f->adapt = f->relax = f->glam = f->gprior = 0.0;
    f->specific_force = f->consistency = f->smooth = f->reliability = 0.0;
    force_reset(f);
}

static void force_coefficients(sbw_force *f, const sbw_params *p, double dt) {
    double prior = p->trail_prior_force / p->steering_ratio, glam;
    f->dt = dt;
    f->bm = exp(-dt / p->model_time_constant);
    f->ba = exp(-dt / p->accel_time_constant);
    f->bl = exp(-f->L * dt);
    f->bg = exp(-dt / p->dr_consistency_time);
    f->blag = exp(-dt / ROUGHNESS_LAG);
    f->bhp = exp(-dt / ROUGHNESS_HIGH_PASS);
    f->brough = exp(-dt / ROUGHNESS_TIME);
    f->ak = exp(-dt / p->trail_memory);
    f->qk = p->gain_process_noise * dt;
    f->qlim = p->gain_limit_process_noise * dt;
    f->be = 1.0 - exp(-dt / p->innovation_time_constant);
    f->bo = 1.0 - exp(-dt / p->offset_memory);
    f->adapt = 1.0 - exp(-dt / GRIP_ADAPT_TIME);
    f->relax = 1.0 - exp(-dt / GRIP_RELAX_TIME);
    f->glam = glam = exp(-dt / p->grip_memory);
    f->gprior = prior * prior / (1.0 - glam);
}

/* ForceFusion._force: F_yf / i_s from the smoothed a_y and the yaw acceleration */
static double force_force(sbw_force *f, double a2, double rate, double dt) {
    double specific = a2 - f->imu_x * rate;
    if (f->roll_on) {
        double roll = f->roll, roll_rate = f->roll_rate;
        specific = (specific - f->phi_gain * roll - f->rate_gain * roll_rate) * f->inverse;
        roll_rate += (f->w2g * specific - f->w2 * roll - f->c1 * roll_rate) * dt;
        f->roll = roll + roll_rate * dt;
        f->roll_rate = roll_rate;
    }
    f->specific_force = specific;
    f->force_torque = f->ay_gain * specific + f->r_gain * rate;
    return f->force_torque;
}

/* ForceFusion._blend */
static double force_blend(sbw_force *f, double mf, double md, double cxy, double cxx) {
    double floor = f->consistency_floor, ratio = (cxy + floor) / (cxx + floor), deviation, rough, low, high, smooth;
    double share, linear = 1.0 - f->grip_utilization / DR_LINEAR_UTILIZATION, tolerance;
    /* the tolerance: dr_consistency_ratio near the limit, wider in the linear range */
    tolerance = f->log_ratio + (linear > 0.0 ? (f->log_linear - f->log_ratio) * linear : 0.0);
    f->consistency = deviation = ratio > 0.0 ? fabs(log(ratio)) / tolerance : 1.0;
    rough = sqrt(f->roughness_power);
    low = f->rough_low;
    high = f->rough_high;
    f->smooth = smooth = rough <= low ? 1.0 : (rough >= high ? 0.0 : (high - rough) / (high - low));
    f->dr_share = share = f->dr_weight * (deviation < 1.0 ? 1.0 - deviation : 0.0) * smooth;
    return mf + share * (md - mf);
}

/* ForceFusion._schedule */
static double force_schedule(sbw_force *f, double innovation, double omega) {
    double x = (fabs(innovation) - INNOVATION_FLOOR) / (INNOVATION_SCALE - INNOVATION_FLOOR), doubt, deviation, wc;
    double half;
    x = x < 0.0 ? 0.0 : (x > 1.0 ? 1.0 : x);
    doubt = x * x;
    deviation = f->consistency < 1.0 ? f->consistency : 1.0;
    if (deviation > doubt) doubt = deviation;
    if (1.0 - f->smooth > doubt) doubt = 1.0 - f->smooth;
    f->doubt = doubt;
    wc = (f->wc0 + (f->wdoubt - f->wc0) * doubt) * omega;
    half = 0.5 * f->L;
    f->crossover = wc = wc < half ? wc : half;
    return wc;
}

static double reliability(const sbw_params *p, double rack_speed) {
    double v = rack_speed / p->stiction_velocity;
    return 1.0 / (1.0 + p->stiction_factor * exp(-v * v));
}

static double force_start(sbw_force *f, const sbw_params *p, double yaw_rate, double lateral_accel,
                          double torque_do, double torque_dr, double rack_speed) {
    double specific = lateral_accel, force, mf, md, model, omega, tm, wc;
    f->restart = f->restart_rough = 0;
    f->a1 = f->a2 = lateral_accel;
    f->r1 = f->r2 = yaw_rate;
    if (f->roll_on) {
        double gain = f->w2g / f->w2;
        specific = lateral_accel / (1.0 + SBW_GRAVITY * gain);
        f->roll = gain * specific;
        f->roll_rate = 0.0;
    }
    f->specific_force = specific;
    f->force_torque = f->phi = force = f->ay_gain * specific;
    mf = f->trail0 * force;
    f->relaxed = md = torque_dr;
    f->cxy = mf * md;
    f->cxx = mf * mf;
    f->lag1 = f->lag2 = md;
    f->hp1 = f->hp2 = mf - md;
    f->roughness_power = 0.0;
    f->model = model = force_blend(f, mf, md, f->cxy, f->cxx);
    f->reliability = omega = reliability(p, rack_speed);
    f->phi_model = model;
    f->innovation = 0.0;
    f->model_torque = tm = f->applied_gain * model + f->offset;
    wc = force_schedule(f, 0.0, omega);
    f->q = -(wc / f->L) * torque_do;
    f->started = 1;
    force_limit(f);
    return tm;
}

static double clamp_trail(double v, double t0) { return v < 0.0 ? 0.0 : (v > 2.0 * t0 ? 2.0 * t0 : v); }

static double force_step(sbw_force *f, const sbw_params *p, double yaw_rate, double lateral_accel,
                         double torque_do, double dt, double speed, double torque_dr, double rack_speed) {
    double a2, rate, force, bl, phi, glam, gxx, gxy, t0, grip, mf, b, md, bg, cxy, cxx, model, omega;
    double phi_m, ak, u2, gain, var, s, k, excess, band, applied, residual, mean, dead, offset, e, tm, wc, share, bc;
    if (dt != f->dt) force_coefficients(f, p, dt);
    if (!f->started) return force_start(f, p, yaw_rate, lateral_accel, torque_do, torque_dr, rack_speed);
    if (f->restart) {
        f->restart = 0;
        f->a1 = f->a2 = a2 = lateral_accel;
        f->r1 = f->r2 = yaw_rate;
        rate = 0.0;
    } else {
        double ba = f->ba, bm = f->bm, a1, r1, r2;
        f->a1 = a1 = ba * f->a1 + (1.0 - ba) * lateral_accel;
        f->a2 = a2 = ba * f->a2 + (1.0 - ba) * a1;
        f->r1 = r1 = bm * f->r1 + (1.0 - bm) * yaw_rate;
        r2 = bm * f->r2 + (1.0 - bm) * r1;
        rate = (r2 - f->r2) / dt;
        f->r2 = r2;
    }
    force = force_force(f, a2, rate, dt);
    bl = f->bl;
    f->phi = phi = bl * f->phi + (1.0 - bl) * force;
    glam = f->glam;
    f->gxx = gxx = glam * f->gxx + phi * phi;
    f->gxy = gxy = glam * f->gxy + phi * torque_do;
    t0 = f->trail0;
    grip = (gxy + f->gprior * t0) / (gxx + f->gprior);
    f->grip_trail = clamp_trail(grip, t0);
    mf = t0 * force;
    b = exp(-dt * speed / p->dr_relaxation_length);
    f->relaxed = md = b * f->relaxed + (1.0 - b) * torque_dr;
    bg = f->bg;
    f->cxy = cxy = bg * f->cxy + (1.0 - bg) * (mf * md);
    f->cxx = cxx = bg * f->cxx + (1.0 - bg) * (mf * mf);
    if (f->restart_rough) {
        f->restart_rough = 0;
        f->lag1 = f->lag2 = md;
        f->hp1 = f->hp2 = mf - md;
    } else {
        double blag = f->blag, bhp = f->bhp, lag1, lag2, res, hp1, hp2, high, brough = f->brough;
        f->lag1 = lag1 = blag * f->lag1 + (1.0 - blag) * md;
        f->lag2 = lag2 = blag * f->lag2 + (1.0 - blag) * lag1;
        res = mf - lag2;
        f->hp1 = hp1 = bhp * f->hp1 + (1.0 - bhp) * res;
        f->hp2 = hp2 = bhp * f->hp2 + (1.0 - bhp) * hp1;
        high = res - hp2;
        f->roughness_power = brough * f->roughness_power + (1.0 - brough) * (high * high);
    }
    f->model = model = force_blend(f, mf, md, cxy, cxx);
    f->reliability = omega = reliability(p, rack_speed);
    f->phi_model = phi_m = bl * f->phi_model + (1.0 - bl) * model;
    ak = f->ak;
    gain = 1.0 + ak * (f->gain - 1.0);
    u2 = f->grip_utilization * f->grip_utilization;
    var = ak * ak * f->gain_variance + f->qk + f->qlim * (u2 * u2);
    s = phi_m * phi_m * var + DO_NOISE_VARIANCE / omega;
    k = var * phi_m / s;
    gain += k * (torque_do - gain * phi_m);
    var -= k * phi_m * var;
    f->gain = gain;
    f->gain_variance = var;
    excess = gain - 1.0;
    band = f->z * sqrt(var);
    f->applied_gain = applied = 1.0 + (excess > band ? excess - band : (excess < -band ? excess + band : 0.0));
    residual = torque_do - applied * phi_m;
    f->offset_mean = mean = f->offset_mean + f->bo * omega * (residual - f->offset_mean);
    dead = f->dead;
    f->offset = offset = mean > dead ? mean - dead : (mean < -dead ? mean + dead : 0.0);
    f->innovation = e = f->innovation + f->be * omega * ((residual - offset) - f->innovation);
    f->model_torque = tm = applied * model + offset;
    wc = force_schedule(f, e, omega);
    share = wc / f->L;
    bc = exp(-wc * dt);
    f->q = bc * f->q + (1.0 - bc) * ((1.0 - share) * torque_do - tm);
    force_limit(f);
    return tm + share * torque_do + f->q;
}

/* ForceFusion._limit: the limit estimate advanced by this sample, and its utilisation */
static void force_limit(sbw_force *f) {
    double from_table = interpolate(&f->grip, f->grip_trail / f->trail0), limit = f->force_limit, share;
    if (from_table >= GRIP_INFORMATIVE) {
        double target = py_min(fabs(f->phi) * f->ratio / from_table, limit);
        f->force_max += (target - f->force_max) * f->adapt;
    } else {
        f->force_max += (limit - f->force_max) * f->relax;
    }
    share = fabs(f->force_torque) * f->ratio / f->force_max;
    f->grip_utilization = share < 1.0 ? share : 1.0;
}

/* --- the estimator (estimator.py) ------------------------------------------------------ */

void sbw_estimator_init(sbw_estimator *e, const sbw_params *p) {
    const double high[6] = {p->max_steer_angle, p->max_speed, p->max_yaw_rate, p->max_lateral_accel,
                            p->max_motor_current, p->max_rack_position};
    memset(e, 0, sizeof *e);
    for (int i = 0; i < 6; i++) {
        e->low[i] = -high[i];
        e->high[i] = high[i];
    }
    e->low[1] = -1.0; /* vehicle_speed: (-1, max_speed) */
    do_init(&e->dob, p);
    dr_init(&e->dr, p);
    kalman_init(&e->kalman, p);
    force_init(&e->force, p);
    e->out.trail_ratio = 1.0; /* the other outputs start at 0 / false */
    e->has_last_steer = 0;
    e->gap = 0;
}

void sbw_estimator_forget_caches(sbw_estimator *e) {
    e->dob.dt = 0.0;          /* dt is never 0 in a step: the factors are recomputed */
    e->dr.dt = 0.0;
    e->dr.logic.steer_rate.dt = 0.0;
    e->dr.logic.jerk.dt = 0.0;
    e->force.dt = -1.0;
}

void sbw_estimator_step(sbw_estimator *e, const sbw_params *p, double dt, const sbw_inputs *in) {
    const double v[6] = {in->steer_angle, in->vehicle_speed, in->yaw_rate, in->lateral_accel,
                         in->motor_current, in->rack_position};
    sbw_outputs *out = &e->out;
    sbw_reconstruction rec;
    int valid = 0.0 < dt && dt <= 1.0; /* NaN fails every comparison */
    for (int i = 0; i < 6 && valid; i++) valid = e->low[i] <= v[i] && v[i] <= e->high[i];
    if (!valid) {
        out->input_fault = 1;
        e->gap = 1;
        return;
    }
    if (e->gap) {
        e->dob.has_last_position = 0;
        logic_restart(&e->dr.logic);
        e->force.restart = e->force.restart_rough = 1;
        e->gap = 0;
    }
    out->input_fault = 0;
    out->torque_do = do_update(&e->dob, p, in->motor_current, in->rack_position, dt);
    if (!dr_reconstruct(&e->dr, p, in, dt, &rec)) {
        kalman_reset(&e->kalman);
        force_reset(&e->force);
        out->torque_dr = 0.0;
        out->torque_fusion = out->torque_do;
        out->torque_fusion_paper = out->torque_do;
        out->torque_model = 0.0;
        out->trail_ratio = 1.0;
        out->front_grip_utilization = 0.0;
        out->saturation_active = 0;
        out->model_active = 0;
        out->keq = 0.0;
        out->delta_e = in->steer_angle;
    } else {
        double prev = (!e->has_last_steer || !out->model_active) ? in->steer_angle : e->last_steer;
        out->torque_dr = rec.torque;
        out->torque_fusion_paper = kalman_step(&e->kalman, prev, in->vehicle_speed, rec.keq, in->steer_angle,
                                               out->torque_do, dt);
        out->torque_fusion = force_step(&e->force, p, in->yaw_rate, in->lateral_accel, out->torque_do, dt,
                                        in->vehicle_speed, rec.torque_linear, fabs(e->dob.friction_velocity_estimate));
        out->torque_model = e->force.model_torque;
        out->trail_ratio = e->force.grip_trail / e->force.trail0;
        out->front_grip_utilization = e->force.grip_utilization;
        out->saturation_active = e->dr.logic.saturated;
        out->model_active = 1;
        out->keq = rec.keq;
        out->delta_e = rec.delta_e;
    }
    e->last_steer = in->steer_angle;
    e->has_last_steer = 1;
}
