/*
 * SbwTorqueEstimatorNative on the FMI layer (fmu_src/native/fmi/sbw_fmu.h): the model's data.
 *
 * The inputs, the parameters and the estimator, whose outputs are the FMU's outputs. The table
 * of variables (sbw_variables.c) is generated at build time from the Python FMU
 * SbwTorqueEstimator.fmu and sbw_estimator.params, with each variable at its place here: in.<name>,
 * p.<name>, est.out.<name>.
 */
#ifndef SBW_ESTIMATOR_FMU_H
#define SBW_ESTIMATOR_FMU_H

#include "sbw_core.h"

typedef struct {
    sbw_inputs in;
    sbw_params p;
    sbw_estimator est;
} sbw_estimator_model;

#endif /* SBW_ESTIMATOR_FMU_H */
