/*
 * The Python math module's refusals: see sbw_python_errors.h.
 */
#include "sbw_python_errors.h"

#include <math.h>
#include <stdio.h>

int sbw_py_floor_refuses(double x, char *why, size_t n) {
    if (isnan(x)) {
        snprintf(why, n, "ValueError: cannot convert float NaN to integer");
        return -1;
    }
    if (isinf(x)) {
        snprintf(why, n, "OverflowError: cannot convert float infinity to integer");
        return -1;
    }
    return 0;
}

int sbw_py_trig_refuses(double x, char *why, size_t n) {
    if (isinf(x)) {
        snprintf(why, n, "ValueError: math domain error");
        return -1;
    }
    return 0;
}
