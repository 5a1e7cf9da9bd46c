/*
 * The driver of vehicle_models.driver in C: the open-loop steering profiles (sine, chirp, step,
 * steady_circle, csv), the ISO 3888-1 double-lane-change path follower and the PI speed keeping,
 * for the native DriverNative.fmu.
 *
 * The Python (Driver, DriverParameters, read_steering_csv and the Driver FMU of
 * fmu_src/driver.py) stays the reference: every function here is written expression for
 * expression in the same order as its Python twin, so that with the same libm the doubles are
 * the same bits, and the errors are worded as the Python's (tests/test_native_driver.py checks
 * both). The manoeuvres and their why are in vehicle_models/driver.py.
 *
 * sbw_driver (the state) holds no pointers: an FMU state is a copy of it. The csv manoeuvre's
 * table is read at initialisation into an sbw_driver_table, which is allocated, owned by the
 * caller and never changed afterwards (released with sbw_driver_table_free).
 */
#ifndef SBW_DRIVER_H
#define SBW_DRIVER_H

#include <stddef.h>

#ifndef SBW_MAX_STRING
#define SBW_MAX_STRING 1024 /* longest String parameter, bytes with the terminating NUL */
#endif

/* The parameters of the FMU (DriverParameters), fields named as its variables, SI units. No
 * defaults here: the FMU fills the struct from its variable table. */
typedef struct {
    char maneuver[SBW_MAX_STRING]; /* dlc, sine, chirp, steady_circle, step or csv */
    double target_speed;
    double sine_frequency, sine_amplitude, sine_start_time, sine_cycles;
    double chirp_end_frequency, chirp_duration;
    double step_amplitude, step_time, step_rate;
    double ramp_rate, ramp_start_time, ramp_max;
    double steer_lateral_accel;
    char csv_path[SBW_MAX_STRING];
    double course_start;
    double preview_time, preview_min_distance, driver_lag;
    double driver_understeer_gradient, driver_wheelbase, driver_steering_ratio;
    double speed_gain, speed_integral_gain, max_accel;
} sbw_driver_params;

/* The manoeuvres, in the order of vehicle_models.driver.MANEUVERS */
enum {
    SBW_DLC = 0,
    SBW_SINE = 1,
    SBW_CHIRP = 2,
    SBW_STEADY_CIRCLE = 3,
    SBW_STEP = 4,
    SBW_CSV = 5,
    SBW_N_MANEUVERS = 6
};

/* The csv manoeuvre's table: n rows, time strictly increasing (s), handwheel_angle (rad) */
typedef struct {
    size_t n;
    double *time, *angle;
} sbw_driver_table;

/* The state of a Driver */
typedef struct {
    int maneuver;          /* SBW_DLC ... SBW_CSV */
    double handwheel;      /* the handwheel command, rad */
    double speed_integral; /* the speed controller's integral, m */
    double sine_amplitude; /* the sine's (and chirp's) handwheel amplitude, rad */
    double step_amplitude; /* the step's size, rad (>= 0; the sign is step_amplitude's) */
} sbw_driver;

/* The outputs of the FMU, named as its variables */
typedef struct {
    double handwheel_angle, accel_cmd, path_lateral_reference;
} sbw_driver_outputs;

/* The index of a manoeuvre's name in MANEUVERS, or -1 */
int sbw_driver_maneuver_index(const char *name);

/* DriverParameters.__post_init__ beyond the ranges, in two parts so that the errors come in the
 * Python's order (validate checks the fields in declaration order, maneuver first, then the
 * target_speed rule): sbw_driver_check_maneuver before the range checks of the other fields,
 * sbw_driver_check_rules after them. 0, or -1 with the Python's ParameterError message in why. */
int sbw_driver_check_maneuver(const sbw_driver_params *p, char *why, size_t nwhy);
int sbw_driver_check_rules(const sbw_driver_params *p, char *why, size_t nwhy);

/* read_steering_csv(path): 0, or -1 with the message of the Python's exception in why and its
 * class name in *kind (ValueError for the file's content, FileNotFoundError, PermissionError,
 * IsADirectoryError, OSError for opening it, MemoryError). Allocates the table. */
int sbw_read_steering_csv(const char *path, sbw_driver_table *table, const char **kind,
                          char *why, size_t nwhy);
void sbw_driver_table_free(sbw_driver_table *table);

/* Driver(params): the state, and the table of the csv manoeuvre (read from csv_path; empty for
 * the others). The two checks above are repeated first (kind ParameterError); the ranges are the
 * caller's to check. 0, or -1 as sbw_read_steering_csv. */
int sbw_driver_init(sbw_driver *d, sbw_driver_table *table, const sbw_driver_params *p,
                    const char **kind, char *why, size_t nwhy);

/* Driver.steady_handwheel_angle: i_s (L + K_us u^2) a / u^2, rad (target_speed > 0) */
double sbw_driver_steady_handwheel_angle(const sbw_driver_params *p, double lateral_accel);
/* Driver.open_loop_angle at time t, rad (NaN for dlc, which has none: the Python raises) */
double sbw_driver_open_loop_angle(const sbw_driver *d, const sbw_driver_params *p,
                                  const sbw_driver_table *table, double t);
/* dlc_path: lateral position of the ISO 3888-1 reference line at x, m */
double sbw_dlc_path(double x, double course_start);
/* Driver.reference: dlc_path(x, course_start), m */
double sbw_driver_reference(const sbw_driver_params *p, double x);
/* Driver.path_following_angle: the pure-pursuit handwheel demand, rad */
double sbw_driver_path_following_angle(const sbw_driver_params *p, double x, double y, double yaw,
                                       double speed);
/* Driver.step: advance by h from t with the measured pose and speed; the handwheel angle (rad)
 * and the acceleration demand (m/s2) of the interval */
void sbw_driver_step(sbw_driver *d, const sbw_driver_params *p, const sbw_driver_table *table,
                     double t, double h, double x, double y, double yaw, double speed,
                     double *handwheel_angle, double *accel_cmd);

/* The FMU's initialize_model: sbw_driver_init, then the outputs: no command yet, the reference
 * line at the input x. 0, or -1 as sbw_driver_init. */
int sbw_driver_fmu_init(sbw_driver *d, sbw_driver_table *table, const sbw_driver_params *p,
                        double x, sbw_driver_outputs *out, const char **kind, char *why,
                        size_t nwhy);
/* The FMU's step_model from current_time by step_size with the inputs x, y, yaw, vehicle_speed */
void sbw_driver_fmu_step(sbw_driver *d, const sbw_driver_params *p, const sbw_driver_table *table,
                         double current_time, double step_size, double x, double y, double yaw,
                         double vehicle_speed, sbw_driver_outputs *out);

#endif /* SBW_DRIVER_H */
