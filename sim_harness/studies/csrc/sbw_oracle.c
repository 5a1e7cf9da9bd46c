/*
 * sbw_oracle.c - sim_harness.studies.oracle.OracleEstimator in C (see sbw_oracle.h).
 *
 * Each function names the Python it twins. Matrices are row-major: A[i * n + j]. The filter
 * follows filterpy's UnscentedKalmanFilter as the Python calls it: MerweScaledSigmaPoints
 * (upper Cholesky factor U of (lambda + n) P, points x, x + U[k], x - U[k]), the unscented
 * transform (weighted mean, sum of W_c y y^T plus the noise), the update with the cross
 * covariance, K = P_xz S^-1, x + K y, P - K S K^T.
 */
#include "sbw_oracle.h"

#include <math.h>
#include <stdio.h>
#include <string.h>

#define NX SBW_ORACLE_NX
#define NZ SBW_ORACLE_NZ
#define NS SBW_ORACLE_NSIGMA
#define NP SBW_ORACLE_NPLANT
#define NO SBW_ORACLE_NOUT

/* oracle._PLANT_INDEX: where the first ten oracle states sit in the plant's state */
static const int PLANT_INDEX[10] = {0, 1, 2, 7, 8, 9, 10, 11, 12, 13};
/* oracle._ROAD_INDEX: the plant states the road drives */
static const int ROAD_INDEX[9] = {6, 14, 15, 16, 17, 18, 19, 20, 21};
#define ACCEL_CMD 10 /* oracle._ACCEL_CMD; then f_res and the coloured current noise */
#define KEY_LENGTH (ACCEL_CMD + 1) /* the entries the model sees (oracle._evaluate's cache key) */

/* Python's max(a, b) for floats: the first argument unless the second is strictly greater */
static double py_max(double a, double b) { return (b > a) ? b : a; }

/* ------------------------------------------------------------------ checks */

static int check_range(const char *name, double value, double low, int low_open, double high,
                       char *err, size_t err_size) {
    int ok = isfinite(value) && (low_open ? value > low : value >= low) && value <= high;
    if (!ok && err != NULL && err_size > 0)
        snprintf(err, err_size, "%s = %.17g: allowed %s%.17g, %.17g]", name, value,
                 low_open ? "(" : "[", low, high);
    return ok ? 0 : -1;
}

int sbw_oracle_init(sbw_oracle *o, const sbw_oracle_constants *c, sbw_oracle_model_fn model,
                    const void *model_data, char *err, size_t err_size) {
    const double big = 1e300;
    int i;
    char name[32];
    if (err != NULL && err_size > 0) err[0] = '\0';
    if (model == NULL) {
        if (err != NULL && err_size > 0) snprintf(err, err_size, "model: a function is needed");
        return -1;
    }
    /* what a division or a logarithm of the step needs; the rest is checked by the Python's
     * parameter sets, from which the constants come */
    if (check_range("solver_step", c->solver_step, 0.0, 1, 1.0, err, err_size) ||
        check_range("speed_scale_error", c->speed_scale_error, -0.5, 0, 0.5, err, err_size) ||
        check_range("cg_to_front_axle", c->cg_to_front_axle, 0.0, 1, 10.0, err, err_size) ||
        check_range("cg_to_rear_axle", c->cg_to_rear_axle, 0.0, 1, 10.0, err, err_size) ||
        check_range("load_transfer_time_constant", c->load_transfer_time_constant, 0.0, 1, 2.0,
                    err, err_size) ||
        check_range("tire_pty2", fabs(c->tire_pty2), 0.0, 1, big, err, err_size) ||
        check_range("tire_fz0", c->tire_fz0, 0.0, 1, big, err, err_size) ||
        check_range("min_relaxation_length", c->min_relaxation_length, 0.0, 1, 1.0, err,
                    err_size) ||
        check_range("steering_arm", c->steering_arm, 0.0, 1, 1.0, err, err_size) ||
        check_range("steering_ratio", c->steering_ratio, 1.0, 0, 100.0, err, err_size) ||
        check_range("stribeck_velocity", c->stribeck_velocity, 0.0, 1, 1.0, err, err_size) ||
        check_range("friction_smoothing_velocity", c->friction_smoothing_velocity, 0.0, 1, 1.0,
                    err, err_size) ||
        check_range("current_colored_time_constant", c->current_colored_time_constant, 0.0, 1,
                    10.0, err, err_size) ||
        check_range("sigma_scale", c->sigma_scale, 0.0, 1, big, err, err_size) ||
        check_range("min_speed", c->min_speed, 1.0, 0, 50.0, err, err_size) ||
        check_range("speed_hysteresis", c->speed_hysteresis, 0.0, 0, 1.0, err, err_size) ||
        check_range("low_speed_bandwidth", c->low_speed_bandwidth, 0.0, 1, 1e4, err, err_size) ||
        check_range("colored_variance", c->colored_variance, 0.0, 1, big, err, err_size))
        return -1;
    for (i = 0; i < NX - 1; i++) {
        snprintf(name, sizeof name, "q_density[%d]", i);
        if (check_range(name, c->q_density[i], 0.0, 0, big, err, err_size)) return -1;
    }
    for (i = 0; i < NX; i++) {
        snprintf(name, sizeof name, "p0_std[%d]", i);
        if (check_range(name, c->p0_std[i], 0.0, 1, big, err, err_size)) return -1;
    }
    for (i = 0; i < NZ; i++) {
        snprintf(name, sizeof name, "r_diag[%d]", i);
        if (check_range(name, c->r_diag[i], 0.0, 1, big, err, err_size)) return -1;
    }
    for (i = 0; i < NS; i++) {
        snprintf(name, sizeof name, "wm[%d]", i);
        if (check_range(name, c->wm[i], -big, 0, big, err, err_size)) return -1;
        snprintf(name, sizeof name, "wc[%d]", i);
        if (check_range(name, c->wc[i], -big, 0, big, err, err_size)) return -1;
    }
    memset(o, 0, sizeof *o);
    o->c = *c;
    o->model = model;
    o->model_data = model_data;
    sbw_oracle_reset(o);
    return 0;
}

void sbw_oracle_reset(sbw_oracle *o) {
    o->active = 0;
    o->output = 0.0;
    o->has_low_speed = 0;
    o->low_speed_force = 0.0;
    o->restarts = 0;
    o->n_history = 0;
    o->started = 0;
    o->skipped = 0.0;
    memset(o->road, 0, sizeof o->road);
    memset(o->x21, 0, sizeof o->x21);
}

/* ------------------------------------------------------------------ the models */

/* vehicle_models.tire.relaxation_length */
static double relaxation_length(const sbw_oracle_constants *c, double fz) {
    if (fz <= 0.0) return 0.0;
    double fz0 = c->tire_fz0;
    return c->tire_pty1 * sin(2.0 * atan(fz / (c->tire_pty2 * fz0))) * c->tire_unloaded_radius *
           c->tire_lfzo;
}

/* oracle._lag_factor: (1 - exp(-rate dt)) / rate */
static double lag_factor(double rate, double dt) {
    double x = rate * dt;
    if (x < 1e-9) return dt;
    return -expm1(-x) / rate;
}

/* vehicle_models.rack.friction_force */
static double friction_force(const sbw_oracle_constants *c, double velocity) {
    double fc = c->coulomb_friction, fs = c->static_friction;
    double vs = c->stribeck_velocity;
    /* (velocity / vs) ** 2: CPython's float ** calls pow on the magnitude */
    double level = fc + (fs - fc) * exp(-(pow(fabs(velocity / vs), 2.0)));
    return level * tanh(velocity / c->friction_smoothing_velocity) + c->viscous_friction * velocity;
}

/* AR(1) factor of the Gauss-Markov current noise over dt (OracleEstimator._colored_phi) */
static double colored_phi(const sbw_oracle_constants *c, double dt) {
    return exp(-dt / c->current_colored_time_constant);
}

/* One model evaluation at an oracle state: what OracleEstimator._evaluate returns. */
typedef struct {
    double dx[NP];
    double out[NO];
    double rack_force, torque;
} evaluation;

/* OracleEstimator._evaluate without its cache: the plant's model at the oracle state xs (the
 * road part of o->x21 as last set), the steering geometry of VehicleModel._fill_outputs. */
static void evaluate(sbw_oracle *o, const double *xs, double delta, evaluation *e) {
    const sbw_oracle_constants *c = &o->c;
    int i;
    for (i = 0; i < 10; i++) o->x21[PLANT_INDEX[i]] = xs[i];
    o->model(o->model_data, o->x21, delta, xs[ACCEL_CMD], e->dx, e->out);
    o->evaluations++;
    /* vehicle_models.steering.resisting_kingpin_moment (front left and right) */
    double fz_fl = e->out[2], fz_fr = e->out[3], fy_fl = e->out[6], fy_fr = e->out[7];
    double mz_fl = e->out[10], mz_fr = e->out[11], fx_fl = e->out[14], fx_fr = e->out[15];
    double d = c->scrub_radius;
    double sin_nu_cos = sin(c->caster_angle) * cos(delta);
    double sin_sig_sin = sin(c->kingpin_inclination) * sin(delta);
    double m_steer = -c->caster_trail * (fy_fl + fy_fr) + mz_fl + mz_fr - d * (fx_fl - fx_fr) -
                     d * fz_fl * (sin_nu_cos + sin_sig_sin) + d * fz_fr * (sin_nu_cos - sin_sig_sin);
    double m_kp = -m_steer;
    /* rack_force_from_moment, feedback_torque */
    e->rack_force = m_kp / c->steering_arm;
    e->torque = e->rack_force * c->steering_arm / c->steering_ratio;
}

/* The sigma points' cache of OracleEstimator._evaluate for one phase (prediction or update):
 * points equal in the entries the model sees share one evaluation. */
typedef struct {
    int n;
    double keys[NS][KEY_LENGTH];
    evaluation values[NS];
} evaluation_cache;

static const evaluation *evaluate_cached(sbw_oracle *o, evaluation_cache *cache, const double *xs,
                                         double delta) {
    int i, j;
    for (i = 0; i < cache->n; i++) {
        for (j = 0; j < KEY_LENGTH; j++)
            if (!(cache->keys[i][j] == xs[j])) break;
        if (j == KEY_LENGTH) return &cache->values[i];
    }
    evaluation *e = &cache->values[cache->n];
    for (j = 0; j < KEY_LENGTH; j++) cache->keys[cache->n][j] = xs[j];
    cache->n++;
    evaluate(o, xs, delta, e);
    return e;
}

/* OracleEstimator._fx: one sample of the plant's dynamics with delta held */
static void process_model(sbw_oracle *o, evaluation_cache *cache, const double *x, double dt,
                          double delta, double *out) {
    const sbw_oracle_constants *c = &o->c;
    const evaluation *e = evaluate_cached(o, cache, x, delta);
    const double *d = e->dx, *fz = e->out + 2;
    double u = x[0], r = x[2];
    double hf = 0.5 * c->track_front, hr = 0.5 * c->track_rear;
    double vx[4];
    int k;
    memcpy(out, x, sizeof(double) * NX);
    out[0] += dt * d[0];
    out[1] += dt * d[1];
    out[2] += dt * d[2];
    vx[0] = u - r * hf;
    vx[1] = u + r * hf;
    vx[2] = u - r * hr;
    vx[3] = u + r * hr;
    for (k = 0; k < 4; k++) {
        double rate = fabs(vx[k]) / py_max(relaxation_length(c, fz[k]), c->min_relaxation_length);
        out[3 + k] += d[7 + k] * lag_factor(rate, dt);
    }
    double factor = lag_factor(1.0 / c->load_transfer_time_constant, dt);
    out[7] += d[11] * factor;
    out[8] += dt * (d[12] + 0.5 * dt * d[13]);
    out[9] += dt * d[13];
    out[ACCEL_CMD + 2] *= colored_phi(c, dt);
}

/* OracleEstimator._hx: predicted measurements; the sigma point's torque into *torque */
static void measurement_model(sbw_oracle *o, evaluation_cache *cache, const double *x,
                              double delta, double *z, double *torque) {
    const sbw_oracle_constants *c = &o->c;
    const evaluation *e = evaluate_cached(o, cache, x, delta);
    double f_res = x[ACCEL_CMD + 1];
    *torque = e->torque + f_res * c->torque_per_newton;
    z[0] = x[0] * (1.0 + c->speed_scale_error);
    z[1] = x[2] + c->yaw_rate_bias;
    z[2] = e->out[16] + c->lateral_accel_bias;
    z[3] = e->rack_force + f_res + c->force_per_amp * x[ACCEL_CMD + 2];
}

double sbw_oracle_rack_channel(sbw_oracle *o, double dt, double steer_angle,
                               double motor_current) {
    const sbw_oracle_constants *c = &o->c;
    double G = c->motor_to_rack_ratio;
    double X = c->steering_arm * steer_angle;
    double *h = o->history;
    if (o->n_history == 4) {
        memmove(h, h + 1, sizeof(double) * 3);
        o->n_history = 3;
    }
    h[o->n_history++] = X;
    int n = o->n_history;
    /* h1 the newest, h2 the one before, ... (the Python's h[-1], h[-2], ...) */
    double h1 = h[n - 1], h2 = n >= 2 ? h[n - 2] : 0.0, h3 = n >= 3 ? h[n - 3] : 0.0,
           h4 = n >= 4 ? h[n - 4] : 0.0;
    double vel, acc;
    if (n >= 3)
        vel = (3.0 * h1 - 4.0 * h2 + h3) / (2.0 * dt);
    else if (n == 2)
        vel = (h1 - h2) / dt;
    else
        vel = 0.0;
    if (n >= 4)
        acc = (2.0 * h1 - 5.0 * h2 + 4.0 * h3 - h4) / (dt * dt);
    else if (n == 3)
        acc = (h1 - 2.0 * h2 + h3) / (dt * dt);
    else
        acc = 0.0;
    double current = motor_current - c->current_offset;
    double ripple = c->commutation_ripple * fabs(current) * cos(6.0 * c->motor_pole_pairs * G * X);
    double cogging = G * c->cogging_torque * sin(c->cogging_periods * G * X);
    return c->force_per_amp * (current - ripple) + cogging - friction_force(c, vel) -
           c->mass_rack * acc;
}

/* vehicle_models.vehicle.rk4_step of the model, in place */
static void rk4_step(const sbw_oracle *o, double *x, double h, double delta, double accel_cmd) {
    double k1[NP], k2[NP], k3[NP], k4[NP], xs[NP];
    int i;
    o->model(o->model_data, x, delta, accel_cmd, k1, NULL);
    for (i = 0; i < NP; i++) xs[i] = x[i] + 0.5 * h * k1[i];
    o->model(o->model_data, xs, delta, accel_cmd, k2, NULL);
    for (i = 0; i < NP; i++) xs[i] = x[i] + 0.5 * h * k2[i];
    o->model(o->model_data, xs, delta, accel_cmd, k3, NULL);
    for (i = 0; i < NP; i++) xs[i] = x[i] + h * k3[i];
    o->model(o->model_data, xs, delta, accel_cmd, k4, NULL);
    double h6 = h / 6.0;
    for (i = 0; i < NP; i++) x[i] = x[i] + h6 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]);
}

/* OracleEstimator._advance_road: distance and quarter cars over dt at the state mean */
static void advance_road(sbw_oracle *o, double dt, double steer_angle, double speed) {
    double x[NP], accel_cmd;
    int i;
    memset(x, 0, sizeof x);
    if (o->active) {
        for (i = 0; i < 10; i++) x[PLANT_INDEX[i]] = o->x[i];
        accel_cmd = o->x[ACCEL_CMD];
    } else {
        x[0] = speed / (1.0 + o->c.speed_scale_error);
        accel_cmd = 0.0;
    }
    for (i = 0; i < 9; i++) x[ROAD_INDEX[i]] = o->road[ROAD_INDEX[i]];
    double steps = ceil(dt / o->c.solver_step - 1e-9); /* as VehiclePlantModel.advance */
    long long n = steps > 1.0 ? (long long)steps : 1;
    for (long long k = 0; k < n; k++) rk4_step(o, x, dt / (double)n, steer_angle, accel_cmd);
    for (i = 0; i < 9; i++) o->road[ROAD_INDEX[i]] = x[ROAD_INDEX[i]];
}

/* OracleEstimator._set_road: the road part of the last sample into the model's state */
static void set_road(sbw_oracle *o) {
    for (int i = 0; i < 9; i++) o->x21[ROAD_INDEX[i]] = o->road[ROAD_INDEX[i]];
}

/* OracleEstimator._start: the filter from the measurements, straight-ahead slip, P = P0 */
static void start(sbw_oracle *o, double speed, double yaw_rate, double lateral_accel,
                  double steer_angle) {
    const sbw_oracle_constants *c = &o->c;
    double u = speed / (1.0 + c->speed_scale_error);
    double r = yaw_rate - c->yaw_rate_bias;
    double a = c->cg_to_front_axle, b = c->cg_to_rear_axle;
    double alpha_f = steer_angle - atan(a * r / u);
    double alpha_r = atan(b * r / u);
    double phi = c->roll_gradient * (lateral_accel - c->lateral_accel_bias);
    const double x0[NX] = {u, 0.0, r, alpha_f, alpha_f, alpha_r, alpha_r, 0.0, phi, 0.0, 0.0, 0.0, 0.0};
    memcpy(o->x, x0, sizeof x0);
    memset(o->P, 0, sizeof o->P);
    for (int i = 0; i < NX; i++) o->P[i * NX + i] = c->p0_std[i] * c->p0_std[i];
    o->active = 1;
}

/* ------------------------------------------------------------------ linear algebra */

/* scipy.linalg.cholesky(A) (upper): U with A = U^T U; -1 when A holds a non-finite value
 * (scipy's check_finite) or is not positive definite (LAPACK's test: a pivot <= 0 or NaN). */
static int cholesky_upper(const double *A, double *U) {
    int i, j, k;
    for (i = 0; i < NX * NX; i++)
        if (!isfinite(A[i])) return -1;
    memset(U, 0, sizeof(double) * NX * NX);
    for (j = 0; j < NX; j++) {
        double s = A[j * NX + j];
        for (k = 0; k < j; k++) s -= U[k * NX + j] * U[k * NX + j];
        if (!(s > 0.0)) return -1;
        double ujj = sqrt(s);
        U[j * NX + j] = ujj;
        for (i = j + 1; i < NX; i++) {
            double t = A[j * NX + i];
            for (k = 0; k < j; k++) t -= U[k * NX + j] * U[k * NX + i];
            U[j * NX + i] = t / ujj;
        }
    }
    return 0;
}

/* MerweScaledSigmaPoints.sigma_points: rows x, x + U[k] (k < n), x - U[k] */
static int sigma_points(const sbw_oracle *o, const double *x, const double *P, double *sigmas) {
    double A[NX * NX], U[NX * NX];
    int i, k;
    for (i = 0; i < NX * NX; i++) A[i] = o->c.sigma_scale * P[i];
    if (cholesky_upper(A, U) < 0) return -1;
    for (i = 0; i < NX; i++) sigmas[i] = x[i];
    for (k = 0; k < NX; k++)
        for (i = 0; i < NX; i++) {
            sigmas[(k + 1) * NX + i] = x[i] - -U[k * NX + i];
            sigmas[(NX + k + 1) * NX + i] = x[i] - U[k * NX + i];
        }
    return 0;
}

/* filterpy.kalman.unscented_transform: mean and covariance (plus noise) of n-vectors */
static void unscented_transform(const double *sigmas, int n, const double *wm, const double *wc,
                                const double *noise, double *mean, double *cov) {
    double y[NS * NX];
    int i, j, k;
    for (j = 0; j < n; j++) {
        double s = 0.0;
        for (i = 0; i < NS; i++) s += wm[i] * sigmas[i * n + j];
        mean[j] = s;
    }
    for (i = 0; i < NS; i++)
        for (j = 0; j < n; j++) y[i * n + j] = sigmas[i * n + j] - mean[j];
    for (j = 0; j < n; j++)
        for (k = 0; k < n; k++) {
            double s = 0.0;
            for (i = 0; i < NS; i++) s += y[i * n + j] * (wc[i] * y[i * n + k]);
            cov[j * n + k] = s + noise[j * n + k];
        }
}

/* numpy.linalg.inv of the 4 x 4 innovation covariance: LU with partial pivoting (LAPACK's
 * gesv on the identity); -1 when a pivot is exactly zero (numpy's LinAlgError). */
static int invert4(const double *S, double *inv) {
    double a[NZ * NZ], b[NZ * NZ];
    int i, j, k;
    memcpy(a, S, sizeof a);
    for (i = 0; i < NZ; i++)
        for (j = 0; j < NZ; j++) b[i * NZ + j] = i == j ? 1.0 : 0.0;
    for (k = 0; k < NZ; k++) {
        int p = k;
        for (i = k + 1; i < NZ; i++)
            if (fabs(a[i * NZ + k]) > fabs(a[p * NZ + k])) p = i;
        if (a[p * NZ + k] == 0.0) return -1;
        if (p != k)
            for (j = 0; j < NZ; j++) {
                double t = a[k * NZ + j];
                a[k * NZ + j] = a[p * NZ + j];
                a[p * NZ + j] = t;
                t = b[k * NZ + j];
                b[k * NZ + j] = b[p * NZ + j];
                b[p * NZ + j] = t;
            }
        for (i = k + 1; i < NZ; i++) {
            double f = a[i * NZ + k] / a[k * NZ + k];
            for (j = k; j < NZ; j++) a[i * NZ + j] -= f * a[k * NZ + j];
            for (j = 0; j < NZ; j++) b[i * NZ + j] -= f * b[k * NZ + j];
        }
    }
    for (j = 0; j < NZ; j++)
        for (i = NZ - 1; i >= 0; i--) {
            double s = b[i * NZ + j];
            for (k = i + 1; k < NZ; k++) s -= a[i * NZ + k] * inv[k * NZ + j];
            inv[i * NZ + j] = s / a[i * NZ + i];
        }
    return 0;
}

/* ------------------------------------------------------------------ one sample */

/* The filter part of OracleEstimator.step (inside its try): prediction (unless fresh), update,
 * symmetrised P; returns the torque's posterior, or NaN where the Python raises. */
static double filter_step(sbw_oracle *o, int fresh, double dt, double steer_angle,
                          const double *z) {
    const sbw_oracle_constants *c = &o->c;
    evaluation_cache cache;
    double Q[NX * NX], R[NZ * NZ], zp[NZ], S[NZ * NZ], SI[NZ * NZ], Pxz[NX * NZ], K[NX * NZ];
    double y[NZ], KS[NX * NZ];
    int i, j, k;
    if (fresh) { /* the state is this sample's: no prediction */
        if (sigma_points(o, o->x, o->P, o->sigmas_f) < 0) return NAN;
    } else {
        /* OracleEstimator._process_noise, then UnscentedKalmanFilter.predict */
        double phi = colored_phi(c, dt);
        memset(Q, 0, sizeof Q);
        for (i = 0; i < NX - 1; i++) Q[i * NX + i] = c->q_density[i] * dt;
        Q[(NX - 1) * NX + NX - 1] = c->colored_variance * (1.0 - phi * phi);
        if (sigma_points(o, o->x, o->P, o->sigmas) < 0) return NAN;
        cache.n = 0;
        for (i = 0; i < NS; i++)
            process_model(o, &cache, o->sigmas + i * NX, dt, steer_angle, o->sigmas_f + i * NX);
        unscented_transform(o->sigmas_f, NX, c->wm, c->wc, Q, o->x, o->P);
        if (sigma_points(o, o->x, o->P, o->sigmas_f) < 0) return NAN;
    }
    set_road(o);
    /* UnscentedKalmanFilter.update */
    cache.n = 0;
    for (i = 0; i < NS; i++)
        measurement_model(o, &cache, o->sigmas_f + i * NX, steer_angle, o->sigmas_h + i * NZ,
                          &o->torques[i]);
    memset(R, 0, sizeof R);
    for (i = 0; i < NZ; i++) R[i * NZ + i] = c->r_diag[i];
    unscented_transform(o->sigmas_h, NZ, c->wm, c->wc, R, zp, S);
    if (invert4(S, SI) < 0) return NAN;
    memset(Pxz, 0, sizeof Pxz);
    for (i = 0; i < NS; i++)
        for (j = 0; j < NX; j++) {
            double dxj = o->sigmas_f[i * NX + j] - o->x[j];
            for (k = 0; k < NZ; k++)
                Pxz[j * NZ + k] += c->wc[i] * (dxj * (o->sigmas_h[i * NZ + k] - zp[k]));
        }
    for (j = 0; j < NX; j++)
        for (k = 0; k < NZ; k++) {
            double s = 0.0;
            for (i = 0; i < NZ; i++) s += Pxz[j * NZ + i] * SI[i * NZ + k];
            K[j * NZ + k] = s;
        }
    for (k = 0; k < NZ; k++) y[k] = z[k] - zp[k];
    for (j = 0; j < NX; j++) {
        double s = 0.0;
        for (k = 0; k < NZ; k++) s += K[j * NZ + k] * y[k];
        o->x[j] = o->x[j] + s;
    }
    /* P - K (S K^T): KS = K S (S symmetric up to rounding; S K^T = (K S^T)^T) */
    for (j = 0; j < NX; j++)
        for (k = 0; k < NZ; k++) {
            double s = 0.0;
            for (i = 0; i < NZ; i++) s += S[k * NZ + i] * K[j * NZ + i];
            KS[j * NZ + k] = s;
        }
    for (j = 0; j < NX; j++)
        for (k = 0; k < NX; k++) {
            double s = 0.0;
            for (i = 0; i < NZ; i++) s += K[j * NZ + i] * KS[k * NZ + i];
            o->P[j * NX + k] -= s;
        }
    /* P = (P + P^T) / 2 */
    for (j = 0; j < NX; j++)
        for (k = j + 1; k < NX; k++) {
            double m = 0.5 * (o->P[j * NX + k] + o->P[k * NX + j]);
            o->P[j * NX + k] = m;
            o->P[k * NX + j] = m;
        }
    /* OracleEstimator._torque_posterior: mean torque plus P_Tz S^-1 (z - z_hat) */
    double t_mean = 0.0, p_tz[NZ] = {0.0, 0.0, 0.0, 0.0}, v[NZ];
    for (i = 0; i < NS; i++) t_mean += c->wm[i] * o->torques[i];
    for (i = 0; i < NS; i++) {
        double wt = c->wc[i] * (o->torques[i] - t_mean);
        for (k = 0; k < NZ; k++) p_tz[k] += wt * (o->sigmas_h[i * NZ + k] - zp[k]);
    }
    for (k = 0; k < NZ; k++) {
        double s = 0.0;
        for (i = 0; i < NZ; i++) s += p_tz[i] * SI[i * NZ + k];
        v[k] = s;
    }
    double gain = 0.0;
    for (k = 0; k < NZ; k++) gain += v[k] * y[k];
    return t_mean + gain;
}

double sbw_oracle_step(sbw_oracle *o, double dt, double steer_angle, double vehicle_speed,
                       double yaw_rate, double lateral_accel, double motor_current,
                       double rack_position) {
    const sbw_oracle_constants *c = &o->c;
    int i;
    if (!(isfinite(dt) && isfinite(steer_angle) && isfinite(vehicle_speed) &&
          isfinite(yaw_rate) && isfinite(lateral_accel) && isfinite(motor_current) &&
          isfinite(rack_position)) ||
        dt <= 0.0) {
        o->n_history = 0; /* do not difference across the gap */
        if (isfinite(dt) && dt > 0.0) o->skipped += dt;
        return o->output;
    }
    int first = !o->started;
    o->started = 1;
    double dt_model = dt + o->skipped;
    o->skipped = 0.0;
    double z_rack = sbw_oracle_rack_channel(o, dt, steer_angle, motor_current);
    if (!o->has_low_speed) {
        o->low_speed_force = z_rack;
        o->has_low_speed = 1;
    } else {
        double beta = exp(-c->low_speed_bandwidth * dt);
        o->low_speed_force = beta * o->low_speed_force + (1.0 - beta) * z_rack;
    }
    double low_speed_torque = o->low_speed_force * c->torque_per_newton;
    if (!(first || c->flat_road)) {
        set_road(o);
        advance_road(o, dt_model, steer_angle, vehicle_speed); /* t_k-1 -> t_k */
    }
    double threshold = c->min_speed - (o->active ? c->speed_hysteresis : 0.0);
    if (vehicle_speed < threshold) {
        o->active = 0;
        o->output = low_speed_torque;
        return o->output;
    }
    int fresh = !o->active;
    if (fresh) start(o, vehicle_speed, yaw_rate, lateral_accel, steer_angle);
    const double z[NZ] = {vehicle_speed, yaw_rate, lateral_accel, z_rack};
    double torque = filter_step(o, fresh, dt_model, steer_angle, z);
    int finite = isfinite(torque);
    for (i = 0; i < NX; i++) finite = finite && isfinite(o->x[i]);
    if (!finite) {
        o->restarts++;
        o->active = 0; /* restart from the next sample's measurements */
        torque = low_speed_torque;
    }
    o->output = torque;
    return torque;
}
