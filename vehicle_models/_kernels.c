/*
 * _kernels.c - the hot loops of vehicle_models compiled: the vehicle's equations
 * (vehicle_models.vehicle) and the rack actuator's integration (vehicle_models.rack).
 *
 * Kernel: the same right-hand side as VehicleModel.derivatives_python and the same classical
 * Runge-Kutta step as vehicle_models.vehicle.rk4_step. rack_advance: the loop of
 * RackActuator.advance_python. Both are written expression for expression in the same order
 * as the Python, so that on IEEE-754 doubles with the same libm (Python's math module calls
 * the C library's tan, atan, sin, cos, exp, tanh and pow) the results are bit-identical to
 * the Python; the test suite checks that (tests/test_vehicle_kernel.py). Built with
 * -ffp-contract=off, -fno-builtin-pow and without -ffast-math (setup.py): a fused
 * multiply-add, a reassociation or pow(x, 2) turned into x * x would change the last bits.
 *
 * Only the camber-free Magic Formula is here (the vehicle model never cambers its tires); the
 * steering-geometry outputs (kingpin moment, rack force, feedback torque) stay in Python.
 *
 * Kernel(chassis, tire, relax, fz_static, mu, road, constants) - see _KERNEL_DOC below.
 * _C_API: a capsule with Kernel's right-hand side for other extensions (_kernels_api.h).
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <math.h>
#include <stdlib.h>
#include <string.h>

#include "_kernels_api.h"

#define N_STATES 22
#define N_TIRE_K 53
#define N_OUT 17
#define N_CHASSIS 31

typedef struct {
    PyObject_HEAD
    PyObject *args; /* the constructor's arguments, for pickling */
    /* chassis */
    double a, b, h, track_front, track_rear, mass, roll_share, kt, ct, ks, cs, ms, mu_unsprung;
    double crr, air_density, drag_area, yaw_inertia, tau;
    /* roll, bank and IMU (VehicleModel's derived constants) */
    double k_roll, c_roll, roll_ix, roll_msh, lt_geo_front, lt_geo_rear, g, cos_bank, sin_bank,
        bank, imu_x, imu_y, imu_z_axis;
    double fs[4];
    double mu;
    /* tire: MagicFormulaTire._k and the relaxation-length coefficients */
    double k[N_TIRE_K];
    double pty1, pty2, r0, lfzo;
    /* constants of vehicle_models (passed in, so there is one source of each) */
    double min_slip_speed, min_relaxation_length, brake_share_front, eps_force, eps_stiff,
        two_over_pi;
    /* road: flat, or tables of n_points + 1 entries */
    int flat;
    double inv_dx;
    Py_ssize_t n_points;
    double *zl, *zr, *sl, *sr;
} Kernel;

/* Python's max(a, b) and min(a, b) for floats: the first argument unless the second is
 * strictly greater (smaller). */
static inline double py_max(double a, double b) { return (b > a) ? b : a; }
static inline double py_min(double a, double b) { return (b < a) ? b : a; }

static inline double clamp(double value, double limit) {
    return py_max(-limit, py_min(limit, value));
}

static double relaxation_length(const Kernel *K, double fz) {
    if (fz <= 0.0) return 0.0;
    double fz0 = K->k[0];
    return K->pty1 * sin(2.0 * atan(fz / (K->pty2 * fz0))) * K->r0 * K->lfzo;
}

/* vehicle_models.tire.lateral_force_and_aligning_moment with camber = 0 */
static void magic_formula(const Kernel *K, double alpha, double fz, double mu, double *fy_out,
                          double *mz_out) {
    if (fz <= 0.0 || mu <= 0.0) {
        *fy_out = 0.0;
        *mz_out = 0.0;
        return;
    }
    const double *k = K->k;
    double fz0 = k[0], inv_fz0 = k[1], kya_fac = k[2], inv_pky2fz0 = k[3], pky3 = k[4],
           pky4 = k[5], cy = k[6], pdy1 = k[7], pdy2 = k[8], pdy3 = k[9], pey1 = k[10],
           pey2 = k[11], pey3 = k[12], pey4 = k[13], ley = k[14], phy1 = k[15], phy2 = k[16],
           phy3 = k[17], pvy1 = k[18], pvy2 = k[19], pvy3 = k[20], pvy4 = k[21],
           /* lgay = k[22], lgaz = k[23]: camber scaling, unused at zero camber */
        lmuy = k[24], lky = k[25], qbz1 = k[26], qbz2 = k[27], qbz3 = k[28], qbz4 = k[29],
           qbz5 = k[30], qbz9 = k[31], qbz10 = k[32], qcz1 = k[33], qdz1 = k[34],
           qdz2 = k[35], qdz3 = k[36], qdz4 = k[37], qdz6 = k[38], qdz7 = k[39],
           qdz8 = k[40], qdz9 = k[41], qez1 = k[42], qez2 = k[43], qez3 = k[44],
           qez4 = k[45], qez5 = k[46], qhz1 = k[47], qhz2 = k[48], qhz3 = k[49],
           qhz4 = k[50], r0 = k[51], dt_fac = k[52];

    double a = -tan(alpha);
    double cos_a = cos(alpha);
    double dfz = (fz - fz0) * inv_fz0;
    double lmu = lmuy * mu;
    double gy = 0.0, gz = 0.0;

    double kya = kya_fac * sin(pky4 * atan(fz * inv_pky2fz0)) * (1.0 - pky3 * fabs(gy));
    double shy = phy1 + phy2 * dfz + phy3 * gy;
    double svy = fz * (pvy1 + pvy2 * dfz + (pvy3 + pvy4 * dfz) * gy) * lmu;
    double ay = a + shy;
    double dy = (pdy1 + pdy2 * dfz) * (1.0 - pdy3 * gy * gy) * lmu * fz;
    double ey = (pey1 + pey2 * dfz) * (1.0 - (pey3 + pey4 * gy) * (ay >= 0.0 ? 1.0 : -1.0)) * ley;
    if (ey > 1.0) ey = 1.0;
    double cd = cy * dy;
    double by = kya / (cd >= 0.0 ? cd + K->eps_force : cd - K->eps_force);
    double x = by * ay;
    double fy = dy * sin(cy * atan(x - ey * (x - atan(x)))) + svy;

    double at = a + qhz1 + qhz2 * dfz + (qhz3 + qhz4 * dfz) * gz;
    double ar = ay + svy / (kya < 0.0 ? kya - K->eps_stiff : kya + K->eps_stiff);
    double bt = (qbz1 + (qbz2 + qbz3 * dfz) * dfz) * (1.0 + qbz4 * gz + qbz5 * fabs(gz)) * lky / lmu;
    double dt = fz * (qdz1 + qdz2 * dfz) * (1.0 + (qdz3 + qdz4 * gz) * gz) * dt_fac;
    double xt = bt * at;
    double et = (qez1 + (qez2 + qez3 * dfz) * dfz) *
                (1.0 + (qez4 + qez5 * gz) * K->two_over_pi * atan(xt * qcz1));
    if (et > 1.0) et = 1.0;
    double trail = dt * cos(qcz1 * atan(xt - et * (xt - atan(xt)))) * cos_a;
    double br = qbz9 * lky / lmu + qbz10 * by * cy;
    double dr = fz * (qdz6 + qdz7 * dfz + (qdz8 + qdz9 * dfz) * gz) * r0 * lmu;
    double mzr = dr * cos(atan(br * ar)) * cos_a;
    *fy_out = fy;
    *mz_out = mzr - trail * fy;
}

/* RoadProfile.elevation_and_slope */
static void road_at(const Kernel *K, double x, double *zl, double *zr, double *sl, double *sr) {
    if (K->flat) {
        *zl = *zr = *sl = *sr = 0.0;
        return;
    }
    double s = x * K->inv_dx;
    double i_f = floor(s);
    double f = s - i_f;
    long long i = (long long)i_f % (long long)K->n_points;
    if (i < 0) i += K->n_points; /* Python's modulo is never negative */
    long long j = i + 1;
    double a = K->zl[i], b = K->zr[i], c = K->sl[i], d = K->sr[i];
    *zl = a + f * (K->zl[j] - a);
    *zr = b + f * (K->zr[j] - b);
    *sl = c + f * (K->sl[j] - c);
    *sr = d + f * (K->sr[j] - d);
}

/* vehicle_models.vehicle._wheel_loads: fz[4] and the front tires' dynamic forces */
static void wheel_loads(const double *fs, double dlong, double dlat_f, double dlat_r,
                        double tire_l, double tire_r, double *fz, double *dyn_fl,
                        double *dyn_fr) {
    double qs_fl = fs[0] - dlong - dlat_f;
    double qs_fr = fs[1] - dlong + dlat_f;
    *dyn_fl = py_max(tire_l, -qs_fl);
    *dyn_fr = py_max(tire_r, -qs_fr);
    fz[0] = py_max(qs_fl + *dyn_fl, 0.0);
    fz[1] = py_max(qs_fr + *dyn_fr, 0.0);
    fz[2] = py_max(fs[2] + dlong - dlat_r, 0.0);
    fz[3] = py_max(fs[3] + dlong + dlat_r, 0.0);
}

/* VehicleModel.derivatives_python; out (N_OUT entries, may be NULL): ax, ay, fz[4], fy[4],
 * mz[4], fx_fl, fx_fr, a_imu. */
static void derivatives(const Kernel *K, const double *x, double delta, double accel_cmd,
                        double *dx, double *out) {
    double mu = K->mu;
    double u = x[0], v = x[1], r = x[2], yaw = x[5], s = x[6];
    double a = K->a, b = K->b;
    double L = a + b, h = K->h;
    double hf = 0.5 * K->track_front, hr = 0.5 * K->track_rear;
    double m = K->mass;

    double axl = x[11], phi = x[12], phid = x[13];
    double dlong = 0.5 * m * axl * h / L;
    double share = K->roll_share;
    double roll_moment = K->k_roll * phi + K->c_roll * phid;
    double el_f = share * roll_moment / K->track_front;
    double el_r = (1.0 - share) * roll_moment / K->track_rear;
    const double *fs = K->fs;
    double zl, zr, sl, sr;
    road_at(K, s + a, &zl, &zr, &sl, &sr);
    double kt = K->kt, ct = K->ct;
    double tire_l = kt * (zl - x[16]) + ct * (sl * u - x[17]);
    double tire_r = kt * (zr - x[20]) + ct * (sr * u - x[21]);
    double cdl = cos(delta), sdl = sin(delta);
    double fz[4], dyn_fl, dyn_fr, f1, f2, f3, f4, unused;
    wheel_loads(fs, dlong, el_f, el_r, tire_l, tire_r, fz, &dyn_fl, &dyn_fr);
    magic_formula(K, x[7], fz[0], mu, &f1, &unused);
    magic_formula(K, -x[8], fz[1], mu, &f2, &unused);
    magic_formula(K, x[9], fz[2], mu, &f3, &unused);
    magic_formula(K, -x[10], fz[3], mu, &f4, &unused);
    double fy_est = ((f1 - f2) * cdl + f3 - f4) / m;
    double dlat_f = el_f + K->lt_geo_front * fy_est;
    double dlat_r = el_r + K->lt_geo_rear * fy_est;
    wheel_loads(fs, dlong, dlat_f, dlat_r, tire_l, tire_r, fz, &dyn_fl, &dyn_fr);
    double fz_fl = fz[0], fz_fr = fz[1], fz_rl = fz[2], fz_rr = fz[3];

    double vx_fl = u - r * hf, vx_fr = u + r * hf;
    double vx_rl = u - r * hr, vx_rr = u + r * hr;
    double vy_f = v + r * a, vy_r = v - r * b;
    double mss = K->min_slip_speed;
    double alpha_fl = delta - atan(vy_f / py_max(vx_fl, mss));
    double alpha_fr = delta - atan(vy_f / py_max(vx_fr, mss));
    double alpha_rl = -atan(vy_r / py_max(vx_rl, mss));
    double alpha_rr = -atan(vy_r / py_max(vx_rr, mss));
    double sig = K->min_relaxation_length;
    double d_al_fl = fabs(vx_fl) / py_max(relaxation_length(K, fz_fl), sig) * (alpha_fl - x[7]);
    double d_al_fr = fabs(vx_fr) / py_max(relaxation_length(K, fz_fr), sig) * (alpha_fr - x[8]);
    double d_al_rl = fabs(vx_rl) / py_max(relaxation_length(K, fz_rl), sig) * (alpha_rl - x[9]);
    double d_al_rr = fabs(vx_rr) / py_max(relaxation_length(K, fz_rr), sig) * (alpha_rr - x[10]);

    double fy_fl, mz_fl, fy_fr, mz_fr, fy_rl, mz_rl, fy_rr, mz_rr;
    magic_formula(K, x[7], fz_fl, mu, &fy_fl, &mz_fl);
    magic_formula(K, -x[8], fz_fr, mu, &fy_fr, &mz_fr);
    magic_formula(K, x[9], fz_rl, mu, &fy_rl, &mz_rl);
    magic_formula(K, -x[10], fz_rr, mu, &fy_rr, &mz_rr);
    fy_fr = -fy_fr;
    mz_fr = -mz_fr;
    fy_rr = -fy_rr;
    mz_rr = -mz_rr;

    double sgn = u >= 0.0 ? 1.0 : -1.0;
    double crr = K->crr;
    double lim = 0.9 * mu;
    double drive_r, brake_f;
    if (accel_cmd >= 0.0) {
        drive_r = 0.5 * m * accel_cmd;
        brake_f = 0.0;
    } else {
        drive_r = 0.5 * m * accel_cmd * (1.0 - K->brake_share_front);
        brake_f = 0.5 * m * accel_cmd * K->brake_share_front;
    }
    double fx_fl = clamp(brake_f, lim * fz_fl) - sgn * crr * fz_fl;
    double fx_fr = clamp(brake_f, lim * fz_fr) - sgn * crr * fz_fr;
    double fx_rl = clamp(drive_r, lim * fz_rl) - sgn * crr * fz_rl;
    double fx_rr = clamp(drive_r, lim * fz_rr) - sgn * crr * fz_rr;

    double fxb_fl = fx_fl * cdl - fy_fl * sdl, fyb_fl = fx_fl * sdl + fy_fl * cdl;
    double fxb_fr = fx_fr * cdl - fy_fr * sdl, fyb_fr = fx_fr * sdl + fy_fr * cdl;
    double drag = 0.5 * K->air_density * K->drag_area * u * fabs(u);
    double sum_fx = fxb_fl + fxb_fr + fx_rl + fx_rr - drag;
    double sum_fy = fyb_fl + fyb_fr + fy_rl + fy_rr;
    double yaw_moment = a * (fyb_fl + fyb_fr) - b * (fy_rl + fy_rr) - hf * (fxb_fl - fxb_fr) -
                        hr * (fx_rl - fx_rr) + mz_fl + mz_fr + mz_rl + mz_rr;
    double ax = sum_fx / m, ay = sum_fy / m;
    double tau = K->tau;

    double ks = K->ks, cs = K->cs;
    double ms = K->ms, mu_ = K->mu_unsprung;
    double susp_l = ks * (x[14] - x[16]) + cs * (x[15] - x[17]);
    double susp_r = ks * (x[18] - x[20]) + cs * (x[19] - x[21]);

    double g = K->g, cb = K->cos_bank, sb = K->sin_bank;
    double c_phi = cos(phi), s_phi = sin(phi);
    double phidd = (K->roll_msh * (ay * c_phi + g * cb * s_phi) - roll_moment) / K->roll_ix;
    double v_dot = -u * r + ay - g * sb;
    double r_dot = yaw_moment / K->yaw_inertia;

    double cyw = cos(yaw), syw = sin(yaw);
    dx[0] = v * r + ax;
    dx[1] = v_dot;
    dx[2] = r_dot;
    dx[3] = u * cyw - v * syw;
    dx[4] = u * syw + v * cyw;
    dx[5] = r;
    dx[6] = u;
    dx[7] = d_al_fl;
    dx[8] = d_al_fr;
    dx[9] = d_al_rl;
    dx[10] = d_al_rr;
    dx[11] = (ax - axl) / tau;
    dx[12] = phid;
    dx[13] = phidd;
    dx[14] = x[15];
    dx[15] = -susp_l / ms;
    dx[16] = x[17];
    dx[17] = (susp_l + dyn_fl) / mu_;
    dx[18] = x[19];
    dx[19] = -susp_r / ms;
    dx[20] = x[21];
    dx[21] = (susp_r + dyn_fr) / mu_;

    if (out != NULL) {
        out[0] = ax;
        out[1] = ay;
        out[2] = fz_fl;
        out[3] = fz_fr;
        out[4] = fz_rl;
        out[5] = fz_rr;
        out[6] = fy_fl;
        out[7] = fy_fr;
        out[8] = fy_rl;
        out[9] = fy_rr;
        out[10] = mz_fl;
        out[11] = mz_fr;
        out[12] = mz_rl;
        out[13] = mz_rr;
        out[14] = fx_fl;
        out[15] = fx_fr;
        double y_b = K->imu_y, z_b = K->imu_z_axis;
        out[16] = (v_dot + u * r + r_dot * K->imu_x - r * r * (y_b * c_phi - z_b * s_phi)) * c_phi -
                  phidd * z_b - phid * phid * y_b + g * sin(phi + K->bank);
    }
}

/* vehicle_models.vehicle.rk4_step, in place */
static void rk4_step(const Kernel *K, double *x, double h, double delta, double accel_cmd) {
    double k1[N_STATES], k2[N_STATES], k3[N_STATES], k4[N_STATES], xs[N_STATES];
    int i;
    derivatives(K, x, delta, accel_cmd, k1, NULL);
    for (i = 0; i < N_STATES; i++) xs[i] = x[i] + 0.5 * h * k1[i];
    derivatives(K, xs, delta, accel_cmd, k2, NULL);
    for (i = 0; i < N_STATES; i++) xs[i] = x[i] + 0.5 * h * k2[i];
    derivatives(K, xs, delta, accel_cmd, k3, NULL);
    for (i = 0; i < N_STATES; i++) xs[i] = x[i] + h * k3[i];
    derivatives(K, xs, delta, accel_cmd, k4, NULL);
    double h6 = h / 6.0;
    for (i = 0; i < N_STATES; i++)
        x[i] = x[i] + h6 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]);
}

/* ------------------------------------------------------------------ Python glue */

static int read_doubles(PyObject *seq, double *dest, Py_ssize_t n, const char *what) {
    PyObject *fast = PySequence_Fast(seq, what);
    if (fast == NULL) return -1;
    if (PySequence_Fast_GET_SIZE(fast) != n) {
        PyErr_Format(PyExc_ValueError, "%s: expected %zd values, got %zd", what, n,
                     PySequence_Fast_GET_SIZE(fast));
        Py_DECREF(fast);
        return -1;
    }
    PyObject **items = PySequence_Fast_ITEMS(fast);
    for (Py_ssize_t i = 0; i < n; i++) {
        double value = PyFloat_AsDouble(items[i]);
        if (value == -1.0 && PyErr_Occurred()) {
            Py_DECREF(fast);
            return -1;
        }
        dest[i] = value;
    }
    Py_DECREF(fast);
    return 0;
}

static double *read_table(PyObject *seq, Py_ssize_t n, const char *what) {
    double *table = PyMem_Malloc(sizeof(double) * (size_t)n);
    if (table == NULL) {
        PyErr_NoMemory();
        return NULL;
    }
    if (read_doubles(seq, table, n, what) < 0) {
        PyMem_Free(table);
        return NULL;
    }
    return table;
}

static PyObject *list_from(const double *values, Py_ssize_t n) {
    PyObject *list = PyList_New(n);
    if (list == NULL) return NULL;
    for (Py_ssize_t i = 0; i < n; i++) {
        PyObject *item = PyFloat_FromDouble(values[i]);
        if (item == NULL) {
            Py_DECREF(list);
            return NULL;
        }
        PyList_SET_ITEM(list, i, item);
    }
    return list;
}

/* (list of a, list of b) */
static PyObject *lists_pair(const double *a, Py_ssize_t na, const double *b, Py_ssize_t nb) {
    PyObject *first = list_from(a, na);
    if (first == NULL) return NULL;
    PyObject *second = list_from(b, nb);
    if (second == NULL) {
        Py_DECREF(first);
        return NULL;
    }
    PyObject *result = PyTuple_Pack(2, first, second);
    Py_DECREF(first);
    Py_DECREF(second);
    return result;
}

static void Kernel_dealloc(Kernel *self) {
    PyMem_Free(self->zl);
    PyMem_Free(self->zr);
    PyMem_Free(self->sl);
    PyMem_Free(self->sr);
    Py_XDECREF(self->args);
    Py_TYPE(self)->tp_free((PyObject *)self);
}

static int Kernel_init(Kernel *self, PyObject *args, PyObject *kwds) {
    PyObject *chassis, *tire, *relax, *fz_static, *road, *constants;
    double mu;
    static char *kwlist[] = {"chassis", "tire", "relax", "fz_static", "mu", "road", "constants",
                             NULL};
    if (!PyArg_ParseTupleAndKeywords(args, kwds, "OOOOdOO", kwlist, &chassis, &tire, &relax,
                                     &fz_static, &mu, &road, &constants))
        return -1;
    if (self->args != NULL) {
        PyErr_SetString(PyExc_RuntimeError, "Kernel is immutable: already initialised");
        return -1;
    }
    /* a failed earlier __init__ may have left tables behind */
    PyMem_Free(self->zl);
    PyMem_Free(self->zr);
    PyMem_Free(self->sl);
    PyMem_Free(self->sr);
    self->zl = self->zr = self->sl = self->sr = NULL;
    double c[N_CHASSIS];
    if (read_doubles(chassis, c, N_CHASSIS, "chassis") < 0) return -1;
    self->a = c[0];
    self->b = c[1];
    self->h = c[2];
    self->track_front = c[3];
    self->track_rear = c[4];
    self->mass = c[5];
    self->roll_share = c[6];
    self->kt = c[7];
    self->ct = c[8];
    self->ks = c[9];
    self->cs = c[10];
    self->ms = c[11];
    self->mu_unsprung = c[12];
    self->crr = c[13];
    self->air_density = c[14];
    self->drag_area = c[15];
    self->yaw_inertia = c[16];
    self->tau = c[17];
    self->k_roll = c[18];
    self->c_roll = c[19];
    self->roll_ix = c[20];
    self->roll_msh = c[21];
    self->lt_geo_front = c[22];
    self->lt_geo_rear = c[23];
    self->g = c[24];
    self->cos_bank = c[25];
    self->sin_bank = c[26];
    self->bank = c[27];
    self->imu_x = c[28];
    self->imu_y = c[29];
    self->imu_z_axis = c[30];
    if (read_doubles(tire, self->k, N_TIRE_K, "tire") < 0) return -1;
    double rl[4];
    if (read_doubles(relax, rl, 4, "relax") < 0) return -1;
    self->pty1 = rl[0];
    self->pty2 = rl[1];
    self->r0 = rl[2];
    self->lfzo = rl[3];
    if (read_doubles(fz_static, self->fs, 4, "fz_static") < 0) return -1;
    self->mu = mu;
    double k[6];
    if (read_doubles(constants, k, 6, "constants") < 0) return -1;
    self->min_slip_speed = k[0];
    self->min_relaxation_length = k[1];
    self->brake_share_front = k[2];
    self->eps_force = k[3];
    self->eps_stiff = k[4];
    self->two_over_pi = k[5];
    if (road == Py_None) {
        self->flat = 1;
    } else {
        double inv_dx;
        Py_ssize_t n_points;
        PyObject *zl, *zr, *sl, *sr;
        if (!PyArg_ParseTuple(road, "dnOOOO;road: (inv_dx, n_points, zl, zr, sl, sr)", &inv_dx,
                              &n_points, &zl, &zr, &sl, &sr))
            return -1;
        if (n_points < 1) {
            PyErr_Format(PyExc_ValueError, "road: n_points = %zd, allowed >= 1", n_points);
            return -1;
        }
        self->flat = 0;
        self->inv_dx = inv_dx;
        self->n_points = n_points;
        if ((self->zl = read_table(zl, n_points + 1, "road zl")) == NULL ||
            (self->zr = read_table(zr, n_points + 1, "road zr")) == NULL ||
            (self->sl = read_table(sl, n_points + 1, "road sl")) == NULL ||
            (self->sr = read_table(sr, n_points + 1, "road sr")) == NULL)
            return -1;
    }
    Py_INCREF(args);
    self->args = args;
    return 0;
}

static int read_state(PyObject *seq, double *x) { return read_doubles(seq, x, N_STATES, "x"); }

/* the arguments (x, delta, accel_cmd) of derivatives and derivatives_out */
static int read_point(PyObject *const *args, Py_ssize_t nargs, const char *usage, double *x,
                      double *delta, double *accel) {
    if (nargs != 3) {
        PyErr_SetString(PyExc_TypeError, usage);
        return -1;
    }
    if (read_state(args[0], x) < 0) return -1;
    *delta = PyFloat_AsDouble(args[1]);
    if (*delta == -1.0 && PyErr_Occurred()) return -1;
    *accel = PyFloat_AsDouble(args[2]);
    if (*accel == -1.0 && PyErr_Occurred()) return -1;
    return 0;
}

static PyObject *Kernel_derivatives(Kernel *self, PyObject *const *args, Py_ssize_t nargs) {
    double x[N_STATES], dx[N_STATES], delta, accel;
    if (read_point(args, nargs, "derivatives(x, delta, accel_cmd)", x, &delta, &accel) < 0)
        return NULL;
    derivatives(self, x, delta, accel, dx, NULL);
    return list_from(dx, N_STATES);
}

static PyObject *Kernel_derivatives_out(Kernel *self, PyObject *const *args, Py_ssize_t nargs) {
    double x[N_STATES], dx[N_STATES], out[N_OUT], delta, accel;
    if (read_point(args, nargs, "derivatives_out(x, delta, accel_cmd)", x, &delta, &accel) < 0)
        return NULL;
    derivatives(self, x, delta, accel, dx, out);
    return lists_pair(dx, N_STATES, out, N_OUT);
}

/* the arguments (x, h, n, delta, accel_cmd) of integrate and advance; then x after the n steps */
static int integrate_args(Kernel *self, PyObject *const *args, Py_ssize_t nargs, const char *usage,
                          double *x, double *delta, double *accel) {
    if (nargs != 5) {
        PyErr_SetString(PyExc_TypeError, usage);
        return -1;
    }
    if (read_state(args[0], x) < 0) return -1;
    double h = PyFloat_AsDouble(args[1]);
    if (h == -1.0 && PyErr_Occurred()) return -1;
    Py_ssize_t n = PyNumber_AsSsize_t(args[2], PyExc_OverflowError);
    if (n == -1 && PyErr_Occurred()) return -1;
    *delta = PyFloat_AsDouble(args[3]);
    if (*delta == -1.0 && PyErr_Occurred()) return -1;
    *accel = PyFloat_AsDouble(args[4]);
    if (*accel == -1.0 && PyErr_Occurred()) return -1;
    for (Py_ssize_t i = 0; i < n; i++) rk4_step(self, x, h, *delta, *accel);
    return 0;
}

static PyObject *Kernel_integrate(Kernel *self, PyObject *const *args, Py_ssize_t nargs) {
    double x[N_STATES], delta, accel;
    if (integrate_args(self, args, nargs, "integrate(x, h, n, delta, accel_cmd)", x, &delta, &accel) < 0)
        return NULL;
    return list_from(x, N_STATES);
}

static PyObject *Kernel_advance(Kernel *self, PyObject *const *args, Py_ssize_t nargs) {
    double x[N_STATES], dx[N_STATES], out[N_OUT], delta, accel;
    if (integrate_args(self, args, nargs, "advance(x, h, n, delta, accel_cmd)", x, &delta, &accel) < 0)
        return NULL;
    derivatives(self, x, delta, accel, dx, out);
    return lists_pair(x, N_STATES, out, N_OUT);
}

static PyObject *Kernel_reduce(Kernel *self, PyObject *Py_UNUSED(ignored)) {
    return Py_BuildValue("(OO)", (PyObject *)Py_TYPE(self), self->args);
}

static PyObject *Kernel_self(Kernel *self, PyObject *Py_UNUSED(ignored)) {
    Py_INCREF(self);
    return (PyObject *)self;
}

static PyMethodDef Kernel_methods[] = {
    {"derivatives", (PyCFunction)(void (*)(void))Kernel_derivatives, METH_FASTCALL,
     "derivatives(x, delta, accel_cmd) -> dx: VehicleModel.derivatives_python without out"},
    {"derivatives_out", (PyCFunction)(void (*)(void))Kernel_derivatives_out, METH_FASTCALL,
     "derivatives_out(x, delta, accel_cmd) -> (dx, [ax, ay, fz x4, fy x4, mz x4, fx_fl, "
     "fx_fr, a_imu])"},
    {"integrate", (PyCFunction)(void (*)(void))Kernel_integrate, METH_FASTCALL,
     "integrate(x, h, n, delta, accel_cmd) -> x after n rk4_step of size h"},
    {"advance", (PyCFunction)(void (*)(void))Kernel_advance, METH_FASTCALL,
     "advance(x, h, n, delta, accel_cmd) -> (x after integrate, the forces of derivatives_out "
     "there)"},
    {"__reduce__", (PyCFunction)Kernel_reduce, METH_NOARGS, "pickle support"},
    {"__copy__", (PyCFunction)Kernel_self, METH_NOARGS, "immutable: itself"},
    {"__deepcopy__", (PyCFunction)Kernel_self, METH_O, "immutable: itself"},
    {NULL, NULL, 0, NULL},
};

static PyTypeObject KernelType = {
    PyVarObject_HEAD_INIT(NULL, 0).tp_name = "vehicle_models._kernels.Kernel",
    .tp_doc = "The vehicle model's equations for one parameter set, tire, road and friction "
              "(immutable). Built by vehicle_models.vehicle.VehicleModel.",
    .tp_basicsize = sizeof(Kernel),
    .tp_itemsize = 0,
    .tp_flags = Py_TPFLAGS_DEFAULT,
    .tp_new = PyType_GenericNew,
    .tp_init = (initproc)Kernel_init,
    .tp_dealloc = (destructor)Kernel_dealloc,
    .tp_methods = Kernel_methods,
};

/* ------------------------------------------------------------------ rack actuator */

#define N_RACK_K 17

/* RackActuator.advance_python: k = RackActuator.kernel_constants, state = (x, xd, cur, integ) */
static PyObject *rack_advance(PyObject *Py_UNUSED(module), PyObject *const *args,
                              Py_ssize_t nargs) {
    if (nargs != 6) {
        PyErr_SetString(PyExc_TypeError,
                        "rack_advance(constants, state, x_ref, rack_force, h, n)");
        return NULL;
    }
    double k[N_RACK_K], st[4];
    if (read_doubles(args[0], k, N_RACK_K, "constants") < 0) return NULL;
    if (read_doubles(args[1], st, 4, "state") < 0) return NULL;
    double x_ref = PyFloat_AsDouble(args[2]);
    if (x_ref == -1.0 && PyErr_Occurred()) return NULL;
    double rack_force = PyFloat_AsDouble(args[3]);
    if (rack_force == -1.0 && PyErr_Occurred()) return NULL;
    double h = PyFloat_AsDouble(args[4]);
    if (h == -1.0 && PyErr_Occurred()) return NULL;
    Py_ssize_t n = PyNumber_AsSsize_t(args[5], PyExc_OverflowError);
    if (n == -1 && PyErr_Occurred()) return NULL;

    double G = k[0], K = k[1], kp = k[2], ki = k[3], kd = k[4], i_max = k[5], gk = k[6],
           cg = k[7], t_cog = k[8], n_cog = k[9], inv_m = k[10], fc = k[11], fs = k[12],
           vs = k[13], v_eps = k[14], c_visc = k[15];
    (void)k[16]; /* reserved: keeps the tuple's length a check of the Python's layout */
    double x = st[0], xd = st[1], cur = st[2], integ = st[3];
    for (Py_ssize_t i = 0; i < n; i++) {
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
        /* (v / vs) ** 2: CPython's float ** calls pow on the magnitude */
        double level = fc + (fs - fc) * exp(-(pow(fabs(xd / vs), 2.0)));
        double friction = level * tanh(xd / v_eps) + c_visc * xd;
        double acc = (G * torque - friction - rack_force) * inv_m;
        xd += acc * h;
        x += xd * h;
    }
    return Py_BuildValue("(dddd)", x, xd, cur, integ);
}

/* ------------------------------------------------------------------ C interface */

/* the derivatives of a Kernel for other extensions (_kernels_api.h) */
static void api_derivatives(const void *kernel, const double *x, double delta, double accel_cmd,
                            double *dx, double *out) {
    derivatives((const Kernel *)kernel, x, delta, accel_cmd, dx, out);
}

static const sbw_kernels_api kernels_api = {SBW_KERNELS_API_VERSION, N_STATES, N_OUT, &KernelType,
                                            api_derivatives};

static PyMethodDef module_methods[] = {
    {"rack_advance", (PyCFunction)(void (*)(void))rack_advance, METH_FASTCALL,
     "rack_advance(constants, state, x_ref, rack_force, h, n) -> state after n steps of "
     "RackActuator.advance_python"},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef kernel_module = {
    PyModuleDef_HEAD_INIT, "_kernels",
    "vehicle_models' hot loops, compiled (bit-identical to the Python): the vehicle model's "
    "right-hand side and RK4 step (Kernel) and the rack actuator's integration (rack_advance).",
    -1, module_methods,
};

PyMODINIT_FUNC PyInit__kernels(void) {
    if (PyType_Ready(&KernelType) < 0) return NULL;
    PyObject *m = PyModule_Create(&kernel_module);
    if (m == NULL) return NULL;
    Py_INCREF(&KernelType);
    if (PyModule_AddObject(m, "Kernel", (PyObject *)&KernelType) < 0) {
        Py_DECREF(&KernelType);
        Py_DECREF(m);
        return NULL;
    }
    if (PyModule_AddIntConstant(m, "N_STATES", N_STATES) < 0 ||
        PyModule_AddIntConstant(m, "N_TIRE_K", N_TIRE_K) < 0) {
        Py_DECREF(m);
        return NULL;
    }
    PyObject *api = PyCapsule_New((void *)&kernels_api, SBW_KERNELS_API_NAME, NULL);
    if (api == NULL || PyModule_AddObject(m, "_C_API", api) < 0) {
        Py_XDECREF(api);
        Py_DECREF(m);
        return NULL;
    }
    return m;
}
