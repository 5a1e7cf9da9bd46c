/* The benchmark's C timing loop for the vehicle kernel (vehicle_models/csrc/sbw_vehicle_kernel.c):
 * n classical Runge-Kutta steps of one kernel between two clock_gettime(CLOCK_MONOTONIC) reads,
 * the road-wheel angle and acceleration demand of step k taken from the tables delta[k],
 * accel[k], so that no Python (ctypes) overhead is in the figure.
 *
 * The step function is passed as a pointer, so that one library can time two builds of the
 * kernel side by side (benchmarks/bench_vehicle_kernel.py links the current kernel and a
 * baseline's, renamed, into one library and alternates them in the same run).
 */

#define _POSIX_C_SOURCE 199309L

#include <stdint.h>
#include <time.h>

#include "sbw_vehicle_plant.h"

typedef void (*rk4_fn)(const sbw_vehicle_kernel *, double *, double, double, double);

static int64_t now_ns(void) {
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (int64_t)ts.tv_sec * 1000000000 + ts.tv_nsec;
}

/* The kernel of a derived native plant (its constants and road) */
const sbw_vehicle_kernel *sbw_bench_kernel(const sbw_vehicle_plant_derived *d) { return &d->kernel; }

/* n steps of size h of the state x (in place) by the step function `step` (the current or the
 * baseline's sbw_vehicle_rk4_step); the wall time of the n steps, ns. */
int64_t sbw_bench_rk4(rk4_fn step, const sbw_vehicle_kernel *K, double *x, double h, long n,
                      const double *delta, const double *accel) {
    int64_t start = now_ns();
    for (long k = 0; k < n; k++) step(K, x, h, delta[k], accel[k]);
    return now_ns() - start;
}
