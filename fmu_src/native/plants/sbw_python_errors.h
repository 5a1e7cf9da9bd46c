/*
 * Where the Python twins of the native plant FMUs raise and C computes on: the math module
 * refuses what libm answers with NaN or infinity. A native FMU's step checks the same arguments
 * in the same order as its twin evaluates them and fails with the exception the twin reports,
 * so that a bad input ends both runs with the same message (sbw_python_errors.c).
 */
#ifndef SBW_PYTHON_ERRORS_H
#define SBW_PYTHON_ERRORS_H

#include <stddef.h>

/* math.floor(x) (and round, int): 0 if x is finite, else -1 with Python's message in why
 * ("ValueError: cannot convert float NaN to integer", "OverflowError: cannot convert float
 * infinity to integer") */
int sbw_py_floor_refuses(double x, char *why, size_t n);

/* math.sin(x), math.cos(x), math.tan(x): 0 unless x is infinite, else -1 with "ValueError: math
 * domain error" (a NaN argument gives NaN, as in C) */
int sbw_py_trig_refuses(double x, char *why, size_t n);

/* open(path) for reading: 0 if the file can be opened and read, else -1 with the OSError Python
 * raises in why ("FileNotFoundError: [Errno 2] No such file or directory: 'x.tir'",
 * PermissionError, IsADirectoryError, NotADirectoryError, OSError) */
int sbw_py_open_refuses(const char *path, char *why, size_t n);

#endif /* SBW_PYTHON_ERRORS_H */
