/*
 * The vehicle plant in C: what VehiclePlantModel (vehicle_models/plant.py) and the VehiclePlant
 * FMU (fmu_src/vehicle_plant.py) compute, for the native plant FMU VehiclePlantNative.fmu.
 *
 * The vehicle's equations are those of sbw_vehicle_kernel.h (the same C the Python plant's
 * compiled kernel runs), the road is sbw_road.h's, the sensors' noise is numpy's generator
 * (sbw_rng.h), and the rest (parameter checks, derived constants, steering geometry, sensors) is
 * ported here from vehicle_models, expression for expression, so that the outputs are the
 * Python's bits (tests/test_native_vehicle.py).
 *
 * Three structs, so that an FMU state is a plain copy:
 *   sbw_vehicle_plant_params   the FMU's parameters (filled by the FMI layer from its table)
 *   sbw_vehicle_plant_state    what changes in time: no pointers, copied by get/setFMUstate
 *   sbw_vehicle_plant_derived  what follows from the parameters (kernel constants, tire
 *                              coefficients, the road's tables): rebuilt, never serialized
 * A restored state is (params, state) plus sbw_vehicle_plant_rebuild(params, derived).
 */
#ifndef SBW_VEHICLE_PLANT_H
#define SBW_VEHICLE_PLANT_H

#include <stddef.h>

#include "sbw_plant_constants.h"
#include "sbw_rng.h"
#include "sbw_vehicle_kernel.h"

#ifndef SBW_MAX_STRING
#define SBW_MAX_STRING 1024 /* longest String parameter, bytes with the terminating NUL */
#endif

/* The parameters of VehiclePlant.fmu, named as its variables (SI units): double for a Real,
 * int for an Integer (FMI 2.0's Integer is 32 bits), a string for a String. The fields and their
 * order come from the Python dataclasses through the generated sbw_plant_constants.h. No
 * defaults here: the FMI layer fills the struct from its table of variables. */
typedef struct {
#define SBW_P_REAL_FIELD(name, ...) double name;
#define SBW_P_INTEGER_FIELD(name, ...) int name;
#define SBW_P_STRING_FIELD(name) char name[SBW_MAX_STRING];
    SBW_VEHICLE_PLANT_PARAMETERS(SBW_P_REAL_FIELD, SBW_P_INTEGER_FIELD, SBW_P_STRING_FIELD)
#undef SBW_P_REAL_FIELD
#undef SBW_P_INTEGER_FIELD
#undef SBW_P_STRING_FIELD
} sbw_vehicle_plant_params;

/* The coefficients of MagicFormulaTire (TIR names in lower case): the tire_* parameters, or a
 * TIR file's values when tire_file is set. */
typedef struct {
#define SBW_TIRE_FIELD(name, ...) double name;
    SBW_TIR_COEFFICIENTS(SBW_TIRE_FIELD)
#undef SBW_TIRE_FIELD
} sbw_tire;

/* vehicle_models.vehicle.VehicleOutputs: what one model evaluation reports */
typedef struct {
    double accel_x, accel_y, accel_y_imu, front_grip_utilization;
    double fz[4], fy[4], mz[4]; /* fl, fr, rl, rr */
    double kingpin_moment, rack_force, feedback_torque;
} sbw_vehicle_outputs;

/* The dynamic part of the plant (VehiclePlantModel's state, out, measured and noise): no
 * pointers, so a copy is an FMU state. */
typedef struct {
    double x[SBW_VEHICLE_N_STATES]; /* vehicle_models.vehicle.STATE_NAMES, index SBW_X_* */
    sbw_vehicle_outputs out;        /* of the last derivatives call (at the state x) */
    double measured[3];             /* speed, yaw rate, lateral acceleration (with errors) */
    sbw_rng rng;                    /* the sensors' noise, numpy.random.default_rng(sensor_seed) */
} sbw_vehicle_plant_state;

/* What follows from the parameters. Holds the road's tables (allocated): release it with
 * sbw_vehicle_plant_release. */
typedef struct {
    sbw_vehicle_plant_params params; /* the parameters it was derived from */
    sbw_tire tire;                   /* the tire in use (tire_* or tire_file) */
    sbw_vehicle_kernel kernel;       /* VehicleModel's constants and the road */
    int built;                       /* 1: the fields above are valid and own the road */
} sbw_vehicle_plant_derived;

/* The outputs of VehiclePlant.fmu (fmu_src/vehicle_plant.py: _OUTPUTS), in its order. */
#define SBW_VEHICLE_PLANT_OUTPUTS(X)                                                            \
    X(rack_force) X(feedback_torque_true) X(vehicle_speed) X(yaw_rate) X(lateral_accel) X(x)    \
    X(y) X(yaw) X(vehicle_speed_true) X(yaw_rate_true) X(lateral_accel_true)                    \
    X(lateral_velocity) X(longitudinal_accel) X(kingpin_moment) X(fz_fl) X(fz_fr) X(fz_rl)      \
    X(fz_rr) X(fy_fl) X(fy_fr) X(fy_rl) X(fy_rr) X(mz_fl) X(mz_fr) X(slip_angle_fl)             \
    X(slip_angle_fr) X(slip_angle_rl) X(slip_angle_rr) X(distance) X(roll_angle) X(roll_rate)   \
    X(front_grip_utilization_true) X(lateral_accel_imu_true)

typedef struct {
#define SBW_O_FIELD(name) double name;
    SBW_VEHICLE_PLANT_OUTPUTS(SBW_O_FIELD)
#undef SBW_O_FIELD
} sbw_vehicle_plant_outputs;

/* --- the plant ------------------------------------------------------------------------- */

/* Check the parameters as the Python dataclasses do (ranges and their __post_init__ checks, in
 * the order VehiclePlant.initialize_model builds them), read tire_file if set, derive every
 * constant and build the road. d must be zeroed or released. 0, or -1 with the reason in `why`
 * (worded as the Python's ParameterError: "parameter 'mass' = 0.0 is invalid: allowed ...").
 * Allocates the road's tables. */
int sbw_vehicle_plant_derive(const sbw_vehicle_plant_params *p, sbw_vehicle_plant_derived *d,
                             char *why, size_t nwhy);

/* For a restored FMU state: make d the derivation of p, keeping d as it is if it was derived
 * from the same parameter values, else releasing it and deriving again. d must be zeroed or
 * hold an earlier derivation. 0, or -1 with the reason (d is then released). */
int sbw_vehicle_plant_rebuild(const sbw_vehicle_plant_params *p, sbw_vehicle_plant_derived *d,
                              char *why, size_t nwhy);

/* Free the road's tables; d is then zeroed (released). */
void sbw_vehicle_plant_release(sbw_vehicle_plant_derived *d);

/* VehiclePlantModel(...): sbw_vehicle_plant_derive, then the initial state at speed_init, one
 * derivatives call for the outputs and the sensors' first measurement. 0 or -1 (why). */
int sbw_vehicle_plant_init(const sbw_vehicle_plant_params *p, sbw_vehicle_plant_derived *d,
                           sbw_vehicle_plant_state *s, char *why, size_t nwhy);

/* VehiclePlantModel.advance: integrate over `duration` s (n = max(1, ceil(duration /
 * solver_step - slack)) steps of duration / n) with the road-wheel angle delta (rad) and the
 * acceleration demand accel_cmd (m/s2) held, then sample the sensors. No allocation. 0, or -1
 * (why) if an input is not finite or the duration is negative or too long. */
int sbw_vehicle_plant_advance(const sbw_vehicle_plant_derived *d, sbw_vehicle_plant_state *s,
                              double delta, double accel_cmd, double duration, char *why,
                              size_t nwhy);

/* The FMU's outputs of the state (VehiclePlant._publish) */
void sbw_vehicle_plant_outputs_of(const sbw_vehicle_plant_state *s, sbw_vehicle_plant_outputs *o);

/* --- parts, for the plant and its tests ------------------------------------------------ */

/* MagicFormulaTire.__post_init__: the constant vector _k (SBW_TIRE_K_COUNT) of a tire */
void sbw_tire_constants(const sbw_tire *t, double *k);

/* read_tir: the coefficients of a TIR file, with read_tir's defaults for the ones it omits and
 * MagicFormulaTire's checks. 0, or -1 with the reason (naming the file, the line, the key). */
int sbw_tire_read(const char *path, sbw_tire *t, char *why, size_t nwhy);

/* The table of the parameters (for the FMI layer and tests): name, type, offset in
 * sbw_vehicle_plant_params. */
enum { SBW_PARAM_REAL = 0, SBW_PARAM_INTEGER = 1, SBW_PARAM_STRING = 2 };
typedef struct {
    const char *name;
    int type;
    size_t offset;
} sbw_vehicle_plant_param_field;
extern const sbw_vehicle_plant_param_field sbw_vehicle_plant_param_fields[];
extern const int sbw_vehicle_plant_n_params;
/* the names of sbw_vehicle_plant_outputs' fields, in order (all double) */
extern const char *const sbw_vehicle_plant_output_names[];
extern const int sbw_vehicle_plant_n_outputs;
/* sizeof the structs, for a caller that cannot see them (ctypes) */
size_t sbw_vehicle_plant_sizeof(int which); /* 0 params, 1 state, 2 derived, 3 outputs */

/* Python's repr of a float ("0.1", "1e-05", "100000.0", "inf"), for messages */
void sbw_format_float(double value, char *out, size_t n);

#endif /* SBW_VEHICLE_PLANT_H */
