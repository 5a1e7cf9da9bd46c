/*
 * _pylist.h - a C array of doubles as a new Python list, for the project's extension modules
 * (vehicle_models/_kernels.c, sim_harness/studies/_oracle.c). Include after <Python.h>.
 */
#ifndef SBW_PYLIST_H
#define SBW_PYLIST_H

/* A new list of the n values as floats, or NULL with the Python error set. */
static PyObject *sbw_list_of_doubles(const double *values, Py_ssize_t n) {
    PyObject *list = PyList_New(n);
    if (list == NULL) return NULL;
    for (Py_ssize_t i = 0; i < n; i++) {
        PyObject *item = PyFloat_FromDouble(values[i]);
        if (item == NULL) {
            Py_DECREF(list);
            return NULL;
        }
        PyList_SET_ITEM(list, i, item);
    }
    return list;
}

#endif /* SBW_PYLIST_H */
