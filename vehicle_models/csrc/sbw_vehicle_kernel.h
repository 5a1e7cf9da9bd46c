/*
 * The vehicle model's equations in C: the right-hand side of VehicleModel.derivatives_python
 * and the classical Runge-Kutta step of vehicle_models.vehicle.rk4_step, for one parameter
 * set, tire, road and friction.
 *
 * This is the one C implementation of the vehicle: the CPython extension
 * (vehicle_models/_kernels.c) wraps it for the Python plant, and the native plant
 * (sbw_vehicle_plant.c) steps it inside VehiclePlantNative.fmu. Every function is written
 * expression for expression in the same order as the Python, so that on IEEE-754 doubles with
 * the same libm (Python's math module calls the C library's tan, atan, sin and cos) the results
 * are bit-identical to the Python (tests/test_vehicle_kernel.py, tests/test_native_vehicle.py).
 * It only skips work whose result the Python drops or computes again from the same arguments
 * (the aligning moment of the load-transfer estimate, a second -tan of a slip angle, what the
 * inputs alone fix within a Runge-Kutta step): tests/test_vehicle_kernel_shortcuts.py.
 * Build with -ffp-contract=off and without -ffast-math: a fused multiply-add or a reassociation
 * would change the last bits.
 *
 * Only the camber-free Magic Formula is here (the vehicle model never cambers its tires); the
 * road under the wheels is looked up by sbw_road_at (sbw_road.c). No allocation, no global
 * state: the caller owns the kernel and the road's tables.
 */
#ifndef SBW_VEHICLE_KERNEL_H
#define SBW_VEHICLE_KERNEL_H

#include "sbw_plant_constants.h"
#include "sbw_road.h"

/* The entries of the `out` vector of sbw_vehicle_derivatives: the forces that
 * VehicleModel._fill_outputs turns into the plant's outputs, in its order. */
enum {
    SBW_OUT_AX = 0,
    SBW_OUT_AY,
    SBW_OUT_FZ_FL,
    SBW_OUT_FZ_FR,
    SBW_OUT_FZ_RL,
    SBW_OUT_FZ_RR,
    SBW_OUT_FY_FL,
    SBW_OUT_FY_FR,
    SBW_OUT_FY_RL,
    SBW_OUT_FY_RR,
    SBW_OUT_MZ_FL,
    SBW_OUT_MZ_FR,
    SBW_OUT_MZ_RL,
    SBW_OUT_MZ_RR,
    SBW_OUT_FX_FL,
    SBW_OUT_FX_FR,
    SBW_OUT_A_IMU,
    SBW_VEHICLE_N_OUT
};

/* The constants of VehicleModel for one parameter set (SI units; names as in the Python). */
typedef struct {
    /* chassis: VehicleParameters */
    double a, b, h, track_front, track_rear, mass, roll_share, kt, ct, ks, cs, ms, mu_unsprung;
    double crr, air_density, drag_area, yaw_inertia, tau;
    /* roll, bank and IMU: VehicleModel's derived constants */
    double k_roll, c_roll, roll_ix, roll_msh, lt_geo_front, lt_geo_rear, g, cos_bank, sin_bank,
        bank, imu_x, imu_y, imu_z_axis;
    double fs[4]; /* VehicleModel.fz_static, N */
    double mu;    /* road friction relative to the tire's test surface */
    /* tire: MagicFormulaTire._k (layout SBW_TIRE_K_*) and the relaxation-length coefficients */
    double k[SBW_TIRE_K_COUNT];
    double pty1, pty2, r0, lfzo;
    /* constants of vehicle_models (SBW_MIN_SLIP_SPEED, ...: one source, the Python) */
    double min_slip_speed, min_relaxation_length, brake_share_front, eps_force, eps_stiff,
        two_over_pi;
    /* the road under the wheels; its tables belong to whoever built them */
    sbw_road road;
} sbw_vehicle_kernel;

/* Set the module constants of the kernel from sbw_plant_constants.h (the Python extension
 * passes the same numbers from Python instead). */
void sbw_vehicle_kernel_set_constants(sbw_vehicle_kernel *K);

/* vehicle_models.tire.relaxation_length: the lateral relaxation length at load fz, m */
double sbw_vehicle_relaxation_length(const sbw_vehicle_kernel *K, double fz);

/* vehicle_models.tire.lateral_force_and_aligning_moment with camber = 0 */
void sbw_vehicle_magic_formula(const sbw_vehicle_kernel *K, double alpha, double fz, double mu,
                               double *fy, double *mz);

/* VehicleModel.derivatives_python: dx (SBW_VEHICLE_N_STATES) at state x with road-wheel angle
 * delta (rad) and acceleration demand accel_cmd (m/s2); out (SBW_VEHICLE_N_OUT, may be NULL)
 * receives the forces of the SBW_OUT_* entries. */
void sbw_vehicle_derivatives(const sbw_vehicle_kernel *K, const double *x, double delta,
                             double accel_cmd, double *dx, double *out);

/* vehicle_models.vehicle.rk4_step of the vehicle, in place */
void sbw_vehicle_rk4_step(const sbw_vehicle_kernel *K, double *x, double h, double delta,
                          double accel_cmd);

/* VehicleModel.integrate: n rk4 steps of size h, in place (n <= 0: none) */
void sbw_vehicle_integrate(const sbw_vehicle_kernel *K, double *x, double h, long long n,
                           double delta, double accel_cmd);

/* VehicleModel.advance: sbw_vehicle_integrate, then the forces of sbw_vehicle_derivatives at the
 * new state into out (SBW_VEHICLE_N_OUT) */
void sbw_vehicle_advance(const sbw_vehicle_kernel *K, double *x, double h, long long n,
                         double delta, double accel_cmd, double *out);

#endif /* SBW_VEHICLE_KERNEL_H */
