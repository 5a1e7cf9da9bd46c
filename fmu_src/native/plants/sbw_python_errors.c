/*
 * The Python math module's refusals: see sbw_python_errors.h.
 */
#include "sbw_python_errors.h"

#include <errno.h>
#include <math.h>
#include <stdio.h>
#include <string.h>

#include "sbw_repr.h"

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

int sbw_py_open_refuses(const char *path, char *why, size_t n) {
    FILE *f;
    int code = 0;
    char shown[300];
    errno = 0;
    f = fopen(path, "rb");
    if (f == NULL) {
        code = errno ? errno : ENOENT;
    } else {
        errno = 0;
        if (getc(f) == EOF && ferror(f)) code = errno ? errno : EIO; /* a directory opens, but does not read */
        fclose(f);
    }
    if (code == 0) return 0;
    snprintf(why, n, "%s: [Errno %d] %s: %s",
             code == ENOENT ? "FileNotFoundError" : code == EACCES || code == EPERM ? "PermissionError"
             : code == EISDIR ? "IsADirectoryError" : code == ENOTDIR ? "NotADirectoryError" : "OSError",
             code, strerror(code), sbw_repr_string(path, shown, sizeof shown));
    return -1;
}
