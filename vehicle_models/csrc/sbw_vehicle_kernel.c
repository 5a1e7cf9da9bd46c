/*
 * The vehicle model's equations in C (see sbw_vehicle_kernel.h): VehicleModel.derivatives_python,
 * the Magic Formula and relaxation length of vehicle_models.tire and rk4_step, expression for
 * expression in the Python's order. The Magic Formula is split in its lateral-force and
 * aligning-moment halves, so that derivatives() can share the first between the two
 * evaluations of a wheel and leave the second out where the Python drops it; what the inputs
 * alone fix is evaluated once per Runge-Kutta step (held_inputs). The libm calls (tan, atan, sin,
 * cos) are most of a step's cost.
 */
#include "sbw_vehicle_kernel.h"

#include <math.h>
#include <stddef.h>

void sbw_vehicle_kernel_set_constants(sbw_vehicle_kernel *K) {
    K->min_slip_speed = SBW_MIN_SLIP_SPEED;
    K->min_relaxation_length = SBW_MIN_RELAXATION_LENGTH;
    K->brake_share_front = SBW_BRAKE_SHARE_FRONT;
    K->eps_force = SBW_EPS_FORCE;
    K->eps_stiff = SBW_EPS_STIFF;
    K->two_over_pi = SBW_TWO_OVER_PI;
}

/* Python's max(a, b) and min(a, b) for floats: the first argument unless the second is
 * strictly greater (smaller). */
static inline double py_max(double a, double b) { return (b > a) ? b : a; }
static inline double py_min(double a, double b) { return (b < a) ? b : a; }

static inline double clamp(double value, double limit) {
    return py_max(-limit, py_min(limit, value));
}

double sbw_vehicle_relaxation_length(const sbw_vehicle_kernel *K, double fz) {
    if (fz <= 0.0) return 0.0;
    double fz0 = K->k[SBW_TIRE_K_FZ0];
    return K->pty1 * sin(2.0 * atan(fz / (K->pty2 * fz0))) * K->r0 * K->lfzo;
}

/* The locals of vehicle_models.tire.lateral_force_and_aligning_moment (same names) that its
 * aligning-moment half takes from its lateral-force half. */
typedef struct {
    double a;   /* the MF slip -tan(alpha) */
    double dfz; /* relative load change */
    double kya, svy, ay, by;
    double fy; /* the lateral force */
} mf_lateral;

/* The lateral-force half of lateral_force_and_aligning_moment with camber = 0, for fz > 0 and
 * mu > 0: `a` is -tan(alpha) and lmu is lmuy * mu, both the Python's expressions, evaluated by
 * the caller so that it can share them between evaluations. */
static void mf_lateral_force(const sbw_vehicle_kernel *K, double a, double fz, double lmu,
                             mf_lateral *s) {
    const double *k = K->k;
    const double fz0 = k[SBW_TIRE_K_FZ0];
    const double inv_fz0 = k[SBW_TIRE_K_INV_FZ0];
    const double kya_fac = k[SBW_TIRE_K_KYA_FAC];
    const double inv_pky2fz0 = k[SBW_TIRE_K_INV_PKY2FZ0];
    const double pky3 = k[SBW_TIRE_K_PKY3];
    const double pky4 = k[SBW_TIRE_K_PKY4];
    const double cy = k[SBW_TIRE_K_CY];
    const double pdy1 = k[SBW_TIRE_K_PDY1];
    const double pdy2 = k[SBW_TIRE_K_PDY2];
    const double pdy3 = k[SBW_TIRE_K_PDY3];
    const double pey1 = k[SBW_TIRE_K_PEY1];
    const double pey2 = k[SBW_TIRE_K_PEY2];
    const double pey3 = k[SBW_TIRE_K_PEY3];
    const double pey4 = k[SBW_TIRE_K_PEY4];
    const double ley = k[SBW_TIRE_K_LEY];
    const double phy1 = k[SBW_TIRE_K_PHY1];
    const double phy2 = k[SBW_TIRE_K_PHY2];
    const double phy3 = k[SBW_TIRE_K_PHY3];
    const double pvy1 = k[SBW_TIRE_K_PVY1];
    const double pvy2 = k[SBW_TIRE_K_PVY2];
    const double pvy3 = k[SBW_TIRE_K_PVY3];
    const double pvy4 = k[SBW_TIRE_K_PVY4];
    /* lgay (camber scaling) is unused at zero camber */

    double dfz = (fz - fz0) * inv_fz0;
    double gy = 0.0;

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
    s->a = a;
    s->dfz = dfz;
    s->kya = kya;
    s->svy = svy;
    s->ay = ay;
    s->by = by;
    s->fy = dy * sin(cy * atan(x - ey * (x - atan(x)))) + svy;
}

/* The aligning-moment half of lateral_force_and_aligning_moment with camber = 0: the moment of
 * the tire whose lateral force s holds, at load fz, lmu = lmuy * mu, cos_a = cos(alpha) and
 * br_mu = qbz9 * lky / lmu (the first term of br, constant for a road). */
static double mf_aligning_moment(const sbw_vehicle_kernel *K, const mf_lateral *s, double fz,
                                 double lmu, double cos_a, double br_mu) {
    const double *k = K->k;
    const double cy = k[SBW_TIRE_K_CY];
    const double lky = k[SBW_TIRE_K_LKY];
    const double qbz1 = k[SBW_TIRE_K_QBZ1];
    const double qbz2 = k[SBW_TIRE_K_QBZ2];
    const double qbz3 = k[SBW_TIRE_K_QBZ3];
    const double qbz4 = k[SBW_TIRE_K_QBZ4];
    const double qbz5 = k[SBW_TIRE_K_QBZ5];
    const double qbz10 = k[SBW_TIRE_K_QBZ10];
    const double qcz1 = k[SBW_TIRE_K_QCZ1];
    const double qdz1 = k[SBW_TIRE_K_QDZ1];
    const double qdz2 = k[SBW_TIRE_K_QDZ2];
    const double qdz3 = k[SBW_TIRE_K_QDZ3];
    const double qdz4 = k[SBW_TIRE_K_QDZ4];
    const double qdz6 = k[SBW_TIRE_K_QDZ6];
    const double qdz7 = k[SBW_TIRE_K_QDZ7];
    const double qdz8 = k[SBW_TIRE_K_QDZ8];
    const double qdz9 = k[SBW_TIRE_K_QDZ9];
    const double qez1 = k[SBW_TIRE_K_QEZ1];
    const double qez2 = k[SBW_TIRE_K_QEZ2];
    const double qez3 = k[SBW_TIRE_K_QEZ3];
    const double qez4 = k[SBW_TIRE_K_QEZ4];
    const double qez5 = k[SBW_TIRE_K_QEZ5];
    const double qhz1 = k[SBW_TIRE_K_QHZ1];
    const double qhz2 = k[SBW_TIRE_K_QHZ2];
    const double qhz3 = k[SBW_TIRE_K_QHZ3];
    const double qhz4 = k[SBW_TIRE_K_QHZ4];
    const double r0 = k[SBW_TIRE_K_R0];
    const double dt_fac = k[SBW_TIRE_K_DT_FAC];
    /* lgaz (camber scaling) is unused at zero camber */

    double a = s->a, dfz = s->dfz, kya = s->kya, svy = s->svy, ay = s->ay, by = s->by;
    double gz = 0.0;
    double at = a + qhz1 + qhz2 * dfz + (qhz3 + qhz4 * dfz) * gz;
    double ar = ay + svy / (kya < 0.0 ? kya - K->eps_stiff : kya + K->eps_stiff);
    double bt = (qbz1 + (qbz2 + qbz3 * dfz) * dfz) * (1.0 + qbz4 * gz + qbz5 * fabs(gz)) * lky / lmu;
    double dt = fz * (qdz1 + qdz2 * dfz) * (1.0 + (qdz3 + qdz4 * gz) * gz) * dt_fac;
    double xt = bt * at;
    double et = (qez1 + (qez2 + qez3 * dfz) * dfz) *
                (1.0 + (qez4 + qez5 * gz) * K->two_over_pi * atan(xt * qcz1));
    if (et > 1.0) et = 1.0;
    double trail = dt * cos(qcz1 * atan(xt - et * (xt - atan(xt)))) * cos_a;
    double br = br_mu + qbz10 * by * cy;
    double dr = fz * (qdz6 + qdz7 * dfz + (qdz8 + qdz9 * dfz) * gz) * r0 * lmu;
    double mzr = dr * cos(atan(br * ar)) * cos_a;
    return mzr - trail * s->fy;
}

/* vehicle_models.tire.lateral_force_and_aligning_moment with camber = 0 */
void sbw_vehicle_magic_formula(const sbw_vehicle_kernel *K, double alpha, double fz, double mu,
                               double *fy_out, double *mz_out) {
    if (fz <= 0.0 || mu <= 0.0) {
        *fy_out = 0.0;
        *mz_out = 0.0;
        return;
    }
    const double *k = K->k;
    double lmu = k[SBW_TIRE_K_LMUY] * mu;
    mf_lateral s;
    mf_lateral_force(K, -tan(alpha), fz, lmu, &s);
    *fy_out = s.fy;
    *mz_out = mf_aligning_moment(K, &s, fz, lmu, cos(alpha), k[SBW_TIRE_K_QBZ9] * k[SBW_TIRE_K_LKY] / lmu);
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

/* What VehicleModel.derivatives_python computes from the inputs and the constants alone, the
 * same in every call of a Runge-Kutta step (and of the steps of one integrate call): evaluated
 * once per step by the caller, with the Python's expressions. */
typedef struct {
    double delta, cdl, sdl;  /* road-wheel angle, rad, its cosine and sine */
    double drive_r, brake_f; /* drive force of a rear wheel, brake force of a front wheel, N */
    double lim;              /* the longitudinal force limit per newton of load */
    double lmu, br_mu;       /* the Magic Formula's lmuy * mu and qbz9 * lky / lmu */
} held_inputs;

static void hold_inputs(const sbw_vehicle_kernel *K, double delta, double accel_cmd,
                        held_inputs *in) {
    double mu = K->mu, m = K->mass;
    in->delta = delta;
    in->cdl = cos(delta);
    in->sdl = sin(delta);
    if (accel_cmd >= 0.0) {
        in->drive_r = 0.5 * m * accel_cmd;
        in->brake_f = 0.0;
    } else {
        in->drive_r = 0.5 * m * accel_cmd * (1.0 - K->brake_share_front);
        in->brake_f = 0.5 * m * accel_cmd * K->brake_share_front;
    }
    in->lim = 0.9 * mu;
    in->lmu = K->k[SBW_TIRE_K_LMUY] * mu;
    in->br_mu = K->k[SBW_TIRE_K_QBZ9] * K->k[SBW_TIRE_K_LKY] / in->lmu;
}

/* VehicleModel.derivatives_python with the inputs held in `in`; out (N_OUT entries, may be
 * NULL): ax, ay, fz[4], fy[4], mz[4], fx_fl, fx_fr, a_imu.
 *
 * The Python evaluates the Magic Formula eight times: at the elastic-only loads for the lateral
 * force estimate of the load transfer (only fy is used), then at the final loads. Here the same
 * values come cheaper: the first four evaluations stop after fy, the MF slip -tan(alpha) of a
 * wheel (the same slip angle state in both) is computed once, and a wheel whose load the fixed
 * point left unchanged keeps the lateral force of the first evaluation (the same arguments give
 * the same bits). */
static void derivatives(const sbw_vehicle_kernel *K, const held_inputs *in, const double *x,
                        double *dx, double *out) {
    double mu = K->mu;
    double u = x[0], v = x[1], r = x[2], yaw = x[5], s = x[6];
    double a = K->a, b = K->b;
    double L = a + b, h = K->h;
    double hf = 0.5 * K->track_front, hr = 0.5 * K->track_rear;
    double m = K->mass;
    double delta = in->delta, lmu = in->lmu;

    double axl = x[11], phi = x[12], phid = x[13];
    double dlong = 0.5 * m * axl * h / L;
    double share = K->roll_share;
    double roll_moment = K->k_roll * phi + K->c_roll * phid;
    double el_f = share * roll_moment / K->track_front;
    double el_r = (1.0 - share) * roll_moment / K->track_rear;
    const double *fs = K->fs;
    double zl, zr, sl, sr;
    sbw_road_at(&K->road, s + a, &zl, &zr, &sl, &sr);
    double kt = K->kt, ct = K->ct;
    double tire_l = kt * (zl - x[16]) + ct * (sl * u - x[17]);
    double tire_r = kt * (zr - x[20]) + ct * (sr * u - x[21]);
    double cdl = in->cdl, sdl = in->sdl;
    /* the MF's slip angle of each wheel: the right-side tires are the left one's mirror image */
    const double alpha[4] = {x[7], -x[8], x[9], -x[10]};
    double fz1[4], fz[4], dyn_fl, dyn_fr, f[4];
    int live1[4], i;
    mf_lateral mf1[4], mf[4];
    wheel_loads(fs, dlong, el_f, el_r, tire_l, tire_r, fz1, &dyn_fl, &dyn_fr);
    for (i = 0; i < 4; i++) {
        live1[i] = !(fz1[i] <= 0.0 || mu <= 0.0); /* else the MF gives 0 */
        if (live1[i]) {
            mf_lateral_force(K, -tan(alpha[i]), fz1[i], lmu, &mf1[i]);
            f[i] = mf1[i].fy;
        } else {
            f[i] = 0.0;
        }
    }
    double fy_est = ((f[0] - f[1]) * cdl + f[2] - f[3]) / m;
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
    double d_al_fl = fabs(vx_fl) / py_max(sbw_vehicle_relaxation_length(K, fz_fl), sig) * (alpha_fl - x[7]);
    double d_al_fr = fabs(vx_fr) / py_max(sbw_vehicle_relaxation_length(K, fz_fr), sig) * (alpha_fr - x[8]);
    double d_al_rl = fabs(vx_rl) / py_max(sbw_vehicle_relaxation_length(K, fz_rl), sig) * (alpha_rl - x[9]);
    double d_al_rr = fabs(vx_rr) / py_max(sbw_vehicle_relaxation_length(K, fz_rr), sig) * (alpha_rr - x[10]);

    double fyw[4], mzw[4];
    for (i = 0; i < 4; i++) {
        if (fz[i] <= 0.0 || mu <= 0.0) {
            fyw[i] = 0.0;
            mzw[i] = 0.0;
            continue;
        }
        if (live1[i] && fz[i] == fz1[i]) {
            mf[i] = mf1[i]; /* the same load: the same lateral force */
        } else {
            mf_lateral_force(K, live1[i] ? mf1[i].a : -tan(alpha[i]), fz[i], lmu, &mf[i]);
        }
        fyw[i] = mf[i].fy;
        mzw[i] = mf_aligning_moment(K, &mf[i], fz[i], lmu, cos(alpha[i]), in->br_mu);
    }
    double fy_fl = fyw[0], mz_fl = mzw[0];
    double fy_fr = -fyw[1], mz_fr = -mzw[1];
    double fy_rl = fyw[2], mz_rl = mzw[2];
    double fy_rr = -fyw[3], mz_rr = -mzw[3];

    double sgn = u >= 0.0 ? 1.0 : -1.0;
    double crr = K->crr;
    double lim = in->lim;
    double drive_r = in->drive_r, brake_f = in->brake_f;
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
        out[SBW_OUT_AX] = ax;
        out[SBW_OUT_AY] = ay;
        out[SBW_OUT_FZ_FL] = fz_fl;
        out[SBW_OUT_FZ_FR] = fz_fr;
        out[SBW_OUT_FZ_RL] = fz_rl;
        out[SBW_OUT_FZ_RR] = fz_rr;
        out[SBW_OUT_FY_FL] = fy_fl;
        out[SBW_OUT_FY_FR] = fy_fr;
        out[SBW_OUT_FY_RL] = fy_rl;
        out[SBW_OUT_FY_RR] = fy_rr;
        out[SBW_OUT_MZ_FL] = mz_fl;
        out[SBW_OUT_MZ_FR] = mz_fr;
        out[SBW_OUT_MZ_RL] = mz_rl;
        out[SBW_OUT_MZ_RR] = mz_rr;
        out[SBW_OUT_FX_FL] = fx_fl;
        out[SBW_OUT_FX_FR] = fx_fr;
        double y_b = K->imu_y, z_b = K->imu_z_axis;
        out[SBW_OUT_A_IMU] = (v_dot + u * r + r_dot * K->imu_x - r * r * (y_b * c_phi - z_b * s_phi)) * c_phi -
                  phidd * z_b - phid * phid * y_b + g * sin(phi + K->bank);
    }
}

void sbw_vehicle_derivatives(const sbw_vehicle_kernel *K, const double *x, double delta,
                             double accel_cmd, double *dx, double *out) {
    held_inputs in;
    hold_inputs(K, delta, accel_cmd, &in);
    derivatives(K, &in, x, dx, out);
}

/* vehicle_models.vehicle.rk4_step with the inputs held in `in`, in place */
static void rk4_step(const sbw_vehicle_kernel *K, const held_inputs *in, double *x, double h) {
    double k1[SBW_VEHICLE_N_STATES], k2[SBW_VEHICLE_N_STATES], k3[SBW_VEHICLE_N_STATES], k4[SBW_VEHICLE_N_STATES], xs[SBW_VEHICLE_N_STATES];
    int i;
    derivatives(K, in, x, k1, NULL);
    for (i = 0; i < SBW_VEHICLE_N_STATES; i++) xs[i] = x[i] + 0.5 * h * k1[i];
    derivatives(K, in, xs, k2, NULL);
    for (i = 0; i < SBW_VEHICLE_N_STATES; i++) xs[i] = x[i] + 0.5 * h * k2[i];
    derivatives(K, in, xs, k3, NULL);
    for (i = 0; i < SBW_VEHICLE_N_STATES; i++) xs[i] = x[i] + h * k3[i];
    derivatives(K, in, xs, k4, NULL);
    double h6 = h / 6.0;
    for (i = 0; i < SBW_VEHICLE_N_STATES; i++)
        x[i] = x[i] + h6 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]);
}

void sbw_vehicle_rk4_step(const sbw_vehicle_kernel *K, double *x, double h, double delta,
                          double accel_cmd) {
    held_inputs in;
    hold_inputs(K, delta, accel_cmd, &in);
    rk4_step(K, &in, x, h);
}

void sbw_vehicle_integrate(const sbw_vehicle_kernel *K, double *x, double h, long long n,
                           double delta, double accel_cmd) {
    held_inputs in;
    hold_inputs(K, delta, accel_cmd, &in);
    for (long long i = 0; i < n; i++) rk4_step(K, &in, x, h);
}

void sbw_vehicle_advance(const sbw_vehicle_kernel *K, double *x, double h, long long n,
                         double delta, double accel_cmd, double *out) {
    double dx[SBW_VEHICLE_N_STATES];
    held_inputs in;
    hold_inputs(K, delta, accel_cmd, &in);
    for (long long i = 0; i < n; i++) rk4_step(K, &in, x, h);
    derivatives(K, &in, x, dx, out);
}
