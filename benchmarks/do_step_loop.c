/* The benchmarks' C timing loop: calls an FMU's fmi2DoStep (and fmi2SetReal) N times between two
 * clock_gettime(CLOCK_MONOTONIC) reads, so that no Python (ctypes) overhead is in the figure.
 *
 * Built by benchmarks/bench_estimator_fmu.py into a temporary folder (gcc -O2 -shared -fPIC) and
 * loaded with ctypes.CDLL, which releases the GIL for the call, as fmpy and the harness's compiled
 * stepping loop do: a pythonfmu FMU stepped from here takes the GIL in each of its calls, as in a
 * master. The function pointers and the component come from fmpy's FMU2Slave.
 *
 * Every function returns the worst fmi2Status it saw and stops at the first status above
 * fmi2Warning (then *done says how many steps were made). Time: step k is at t0 + k h.
 */

#define _POSIX_C_SOURCE 199309L

#include <stddef.h>
#include <stdint.h>
#include <time.h>

typedef int (*do_step_fn)(void *, double, double, int);
typedef int (*set_real_fn)(void *, const unsigned int *, size_t, const double *);

static int64_t now_ns(void) {
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (int64_t)ts.tv_sec * 1000000000 + ts.tv_nsec;
}

/* n doSteps, the inputs held as they are; *elapsed_ns: their total wall time. */
int sbw_loop_do_step(void *do_step, void *component, double t0, double h, long n, int64_t *elapsed_ns,
                     long *done) {
    do_step_fn step = (do_step_fn)do_step;
    int worst = 0;
    long k = 0;
    int64_t start = now_ns();
    for (; k < n; k++) {
        int status = step(component, t0 + (double)k * h, h, 1);
        if (status > worst) worst = status;
        if (status > 1) break;
    }
    *elapsed_ns = now_ns() - start;
    *done = k;
    return worst;
}

/* n steps of fmi2SetReal(nvr values: row k of values, n rows) then fmi2DoStep, as a master. */
int sbw_loop_set_do_step(void *do_step, void *set_real, void *component, const unsigned int *vr, size_t nvr,
                         const double *values, double t0, double h, long n, int64_t *elapsed_ns, long *done) {
    do_step_fn step = (do_step_fn)do_step;
    set_real_fn set = (set_real_fn)set_real;
    int worst = 0;
    long k = 0;
    int64_t start = now_ns();
    for (; k < n; k++) {
        int status = set(component, vr, nvr, values + (size_t)k * nvr);
        if (status > worst) worst = status;
        if (status > 1) break;
        status = step(component, t0 + (double)k * h, h, 1);
        if (status > worst) worst = status;
        if (status > 1) break;
    }
    *elapsed_ns = now_ns() - start;
    *done = k;
    return worst;
}

/* n calls of fmi2SetReal alone (row k of values), no step: what sbw_loop_set_do_step spends setting. */
int sbw_loop_set(void *set_real, void *component, const unsigned int *vr, size_t nvr, const double *values, long n,
                 int64_t *elapsed_ns, long *done) {
    set_real_fn set = (set_real_fn)set_real;
    int worst = 0;
    long k = 0;
    int64_t start = now_ns();
    for (; k < n; k++) {
        int status = set(component, vr, nvr, values + (size_t)k * nvr);
        if (status > worst) worst = status;
        if (status > 1) break;
    }
    *elapsed_ns = now_ns() - start;
    *done = k;
    return worst;
}

/* n steps of fmi2SetReal (untimed) then fmi2DoStep, each doStep timed alone: per_call_ns[k]; the
 * cost of the two clock reads is not removed (sbw_clock_pair_ns measures it). */
int sbw_loop_set_do_step_each(void *do_step, void *set_real, void *component, const unsigned int *vr, size_t nvr,
                              const double *values, double t0, double h, long n, int64_t *per_call_ns, long *done) {
    do_step_fn step = (do_step_fn)do_step;
    set_real_fn set = (set_real_fn)set_real;
    int worst = 0;
    long k = 0;
    for (; k < n; k++) {
        int status = set(component, vr, nvr, values + (size_t)k * nvr);
        if (status > worst) worst = status;
        if (status > 1) break;
        int64_t start = now_ns();
        status = step(component, t0 + (double)k * h, h, 1);
        per_call_ns[k] = now_ns() - start;
        if (status > worst) worst = status;
        if (status > 1) break;
    }
    *done = k;
    return worst;
}

/* n back-to-back pairs of clock reads: per_pair_ns[k], what sbw_loop_set_do_step_each adds per call. */
void sbw_clock_pair_ns(long n, int64_t *per_pair_ns) {
    for (long k = 0; k < n; k++) {
        int64_t start = now_ns();
        per_pair_ns[k] = now_ns() - start;
    }
}
