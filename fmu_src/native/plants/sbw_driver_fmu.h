/*
 * DriverNative on the FMI layer (fmu_src/native/fmi/sbw_fmu.h): the model's data.
 *
 * The inputs, the parameters (DriverParameters), the outputs and the driver of
 * vehicle_models/csrc/sbw_driver.c. The generated table places each variable of Driver.fmu at
 * in.<name>, p.<name> or out.<name>. The csv manoeuvre's table is the instance's cache.
 */
#ifndef SBW_DRIVER_FMU_H
#define SBW_DRIVER_FMU_H

#include "sbw_driver.h"

typedef struct {
    struct {
        double x, y, yaw, vehicle_speed;
    } in;
    sbw_driver_params p;
    sbw_driver_outputs out;
    sbw_driver driver;
} sbw_driver_model;

#endif /* SBW_DRIVER_FMU_H */
