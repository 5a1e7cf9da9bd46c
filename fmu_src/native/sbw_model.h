/*
 * What an instance of SbwTorqueEstimatorNative holds, and the description of its variables.
 *
 * sbw_model is everything an FMU state holds: the FMI state of the instance, its time, its
 * first error, the inputs, the parameters and the estimator (whose outputs are the FMU's
 * outputs). It holds no pointers, so a state is a copy of it. The table of variables
 * (sbw_variables.h) is generated at build time from the Python FMU SbwTorqueEstimator.fmu and
 * sbw_estimator.params, so the two FMUs have the same variables, value references, units,
 * defaults and ranges.
 */
#ifndef SBW_MODEL_H
#define SBW_MODEL_H

#include <stddef.h>

#include "sbw_core.h"

/* The states of FMI 2.0's co-simulation state chart the FMU can be in (never stepInProgress:
 * doStep returns after the step). The numbers are those of the serialized state. */
enum {
    SBW_INSTANTIATED = 0,
    SBW_INITIALIZATION = 1,
    SBW_STEP_COMPLETE = 2,
    SBW_STEP_FAILED = 3,
    SBW_TERMINATED = 4,
    SBW_ERROR = 5,
    SBW_N_STATES = 6
};

#define SBW_MAX_ERROR 512

typedef struct {
    int state;       /* one of the SBW_* states above */
    int initialized; /* exitInitializationMode has built the estimator */
    double time;     /* the end of the last step */
    char error[SBW_MAX_ERROR]; /* the call that put the instance in the state error ("" if none) */
    sbw_inputs in;
    sbw_params p;
    sbw_estimator est;
} sbw_model;

enum { SBW_REAL = 0, SBW_BOOLEAN = 1, SBW_STRING = 2, SBW_INTEGER = 3 /* no variable has it */ };
enum { SBW_INPUT = 0, SBW_OUTPUT = 1, SBW_PARAMETER = 2 };

typedef struct {
    const char *name;
    int type;      /* SBW_REAL, SBW_BOOLEAN or SBW_STRING */
    int causality; /* SBW_INPUT, SBW_OUTPUT or SBW_PARAMETER */
    size_t offset; /* of the value in sbw_model: double, int or char[SBW_MAX_STRING] */
    double start;  /* Real and Boolean start value */
    const char *start_string;
    int has_low, low_open, has_high, high_open; /* the allowed range of a Real parameter */
    double low, high;
    const char *allowed; /* the allowed range as the Python FMU words it, e.g. "(0.0, 100000.0] kg" */
} sbw_variable;

#endif /* SBW_MODEL_H */
