/*
 * The vehicle model's equations in C (see sbw_vehicle_kernel.h): VehicleModel.derivatives_python,
 * the Magic Formula and relaxation length of vehicle_models.tire and rk4_step, expression for
 * expression in the Python's order.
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

/* vehicle_models.tire.lateral_force_and_aligning_moment with camber = 0 */
void sbw_vehicle_magic_formula(const sbw_vehicle_kernel *K, double alpha, double fz, double mu,
                               double *fy_out, double *mz_out) {
    if (fz <= 0.0 || mu <= 0.0) {
        *fy_out = 0.0;
        *mz_out = 0.0;
        return;
    }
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
    const double lmuy = k[SBW_TIRE_K_LMUY];
    const double lky = k[SBW_TIRE_K_LKY];
    const double qbz1 = k[SBW_TIRE_K_QBZ1];
    const double qbz2 = k[SBW_TIRE_K_QBZ2];
    const double qbz3 = k[SBW_TIRE_K_QBZ3];
    const double qbz4 = k[SBW_TIRE_K_QBZ4];
    const double qbz5 = k[SBW_TIRE_K_QBZ5];
    const double qbz9 = k[SBW_TIRE_K_QBZ9];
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
    /* lgay, lgaz (camber scaling) are unused at zero camber */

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
void sbw_vehicle_derivatives(const sbw_vehicle_kernel *K, const double *x, double delta,
                             double accel_cmd, double *dx, double *out) {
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
    sbw_road_at(&K->road, s + a, &zl, &zr, &sl, &sr);
    double kt = K->kt, ct = K->ct;
    double tire_l = kt * (zl - x[16]) + ct * (sl * u - x[17]);
    double tire_r = kt * (zr - x[20]) + ct * (sr * u - x[21]);
    double cdl = cos(delta), sdl = sin(delta);
    double fz[4], dyn_fl, dyn_fr, f1, f2, f3, f4, unused;
    wheel_loads(fs, dlong, el_f, el_r, tire_l, tire_r, fz, &dyn_fl, &dyn_fr);
    sbw_vehicle_magic_formula(K, x[7], fz[0], mu, &f1, &unused);
    sbw_vehicle_magic_formula(K, -x[8], fz[1], mu, &f2, &unused);
    sbw_vehicle_magic_formula(K, x[9], fz[2], mu, &f3, &unused);
    sbw_vehicle_magic_formula(K, -x[10], fz[3], mu, &f4, &unused);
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
    double d_al_fl = fabs(vx_fl) / py_max(sbw_vehicle_relaxation_length(K, fz_fl), sig) * (alpha_fl - x[7]);
    double d_al_fr = fabs(vx_fr) / py_max(sbw_vehicle_relaxation_length(K, fz_fr), sig) * (alpha_fr - x[8]);
    double d_al_rl = fabs(vx_rl) / py_max(sbw_vehicle_relaxation_length(K, fz_rl), sig) * (alpha_rl - x[9]);
    double d_al_rr = fabs(vx_rr) / py_max(sbw_vehicle_relaxation_length(K, fz_rr), sig) * (alpha_rr - x[10]);

    double fy_fl, mz_fl, fy_fr, mz_fr, fy_rl, mz_rl, fy_rr, mz_rr;
    sbw_vehicle_magic_formula(K, x[7], fz_fl, mu, &fy_fl, &mz_fl);
    sbw_vehicle_magic_formula(K, -x[8], fz_fr, mu, &fy_fr, &mz_fr);
    sbw_vehicle_magic_formula(K, x[9], fz_rl, mu, &fy_rl, &mz_rl);
    sbw_vehicle_magic_formula(K, -x[10], fz_rr, mu, &fy_rr, &mz_rr);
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

/* vehicle_models.vehicle.rk4_step, in place */
void sbw_vehicle_rk4_step(const sbw_vehicle_kernel *K, double *x, double h, double delta,
                          double accel_cmd) {
    double k1[SBW_VEHICLE_N_STATES], k2[SBW_VEHICLE_N_STATES], k3[SBW_VEHICLE_N_STATES], k4[SBW_VEHICLE_N_STATES], xs[SBW_VEHICLE_N_STATES];
    int i;
    sbw_vehicle_derivatives(K, x, delta, accel_cmd, k1, NULL);
    for (i = 0; i < SBW_VEHICLE_N_STATES; i++) xs[i] = x[i] + 0.5 * h * k1[i];
    sbw_vehicle_derivatives(K, xs, delta, accel_cmd, k2, NULL);
    for (i = 0; i < SBW_VEHICLE_N_STATES; i++) xs[i] = x[i] + 0.5 * h * k2[i];
    sbw_vehicle_derivatives(K, xs, delta, accel_cmd, k3, NULL);
    for (i = 0; i < SBW_VEHICLE_N_STATES; i++) xs[i] = x[i] + h * k3[i];
    sbw_vehicle_derivatives(K, xs, delta, accel_cmd, k4, NULL);
    double h6 = h / 6.0;
    for (i = 0; i < SBW_VEHICLE_N_STATES; i++)
        x[i] = x[i] + h6 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]);
}

void sbw_vehicle_integrate(const sbw_vehicle_kernel *K, double *x, double h, long long n,
                           double delta, double accel_cmd) {
    for (long long i = 0; i < n; i++) sbw_vehicle_rk4_step(K, x, h, delta, accel_cmd);
}

void sbw_vehicle_advance(const sbw_vehicle_kernel *K, double *x, double h, long long n,
                         double delta, double accel_cmd, double *out) {
    double dx[SBW_VEHICLE_N_STATES];
    sbw_vehicle_integrate(K, x, h, n, delta, accel_cmd);
    sbw_vehicle_derivatives(K, x, delta, accel_cmd, dx, out);
}
