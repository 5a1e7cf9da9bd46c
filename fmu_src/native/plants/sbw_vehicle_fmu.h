/*
 * VehiclePlantNative on the FMI layer (fmu_src/native/fmi/sbw_fmu.h): the model's data.
 *
 * The inputs, the parameters of VehiclePlant.fmu, the outputs and the plant's state of
 * vehicle_models/csrc/sbw_vehicle_plant.c. The generated table places each variable at
 * in.<name>, p.<name> or out.<name>. What the plant derives from the parameters (the kernel's
 * constants, the tire, the road's tables) is the instance's cache, never part of a state.
 */
#ifndef SBW_VEHICLE_FMU_H
#define SBW_VEHICLE_FMU_H

#include "sbw_vehicle_plant.h"

typedef struct {
    struct {
        double steer_angle, accel_cmd;
    } in;
    sbw_vehicle_plant_params p;
    sbw_vehicle_plant_outputs out;
    sbw_vehicle_plant_state s;
} sbw_vehicle_model;

#endif /* SBW_VEHICLE_FMU_H */
