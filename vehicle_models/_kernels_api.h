/*
 * _kernels_api.h - the C interface of vehicle_models._kernels for other extension modules.
 *
 * The module attribute _C_API is a capsule named SBW_KERNELS_API_NAME holding the address of
 * one sbw_kernels_api: through it another extension (sim_harness/studies/_oracle.c) evaluates a
 * Kernel's right-hand side without a Python object per call. Check version, n_states and n_out,
 * and that the object's type is kernel_type, before calling derivatives with it.
 */
#ifndef SBW_KERNELS_API_H
#define SBW_KERNELS_API_H

#define SBW_KERNELS_API_NAME "vehicle_models._kernels._C_API"
#define SBW_KERNELS_API_VERSION 1

typedef struct {
    int version;        /* SBW_KERNELS_API_VERSION */
    int n_states;       /* length of x and dx: vehicle.N_STATES */
    int n_out;          /* length of out: ax, ay, fz x 4, fy x 4, mz x 4, fx_fl, fx_fr, a_imu */
    const void *kernel_type; /* the PyTypeObject of vehicle_models._kernels.Kernel */
    /* Kernel.derivatives_out without Python objects: dx and (when not NULL) out at state x,
     * road-wheel angle delta (rad) and acceleration demand accel_cmd (m/s2) */
    void (*derivatives)(const void *kernel, const double *x, double delta, double accel_cmd,
                        double *dx, double *out);
} sbw_kernels_api;

#endif /* SBW_KERNELS_API_H */
