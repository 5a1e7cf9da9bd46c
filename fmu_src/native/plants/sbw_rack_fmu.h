/*
 * SbwRackActuatorNative on the FMI layer (fmu_src/native/fmi/sbw_fmu.h): the model's data.
 *
 * The inputs, the parameters (RackParameters, CurrentSensorParameters, SteeringLinkage), the
 * outputs and the actuator of vehicle_models/csrc/sbw_rack.c. The generated table places each
 * variable of SbwRackActuator.fmu at in.<name>, p.<name> or out.<name>.
 */
#ifndef SBW_RACK_FMU_H
#define SBW_RACK_FMU_H

#include "sbw_rack.h"

typedef struct {
    struct {
        double handwheel_angle, rack_force;
    } in;
    sbw_rack_params p;
    sbw_rack_outputs out;
    sbw_rack rack;
} sbw_rack_model;

#endif /* SBW_RACK_FMU_H */
