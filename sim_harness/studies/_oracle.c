/*
 * _oracle.c - the oracle's filter step compiled (csrc/sbw_oracle.c) for
 * sim_harness.studies.oracle: CompiledOracle runs it, OracleEstimator is its reference.
 *
 * Oracle(constants, kernel): constants is the dict of OracleEstimator.compiled_constants (every
 * field of sbw_oracle_constants by name, arrays as sequences), kernel the VehicleModel's compiled
 * Kernel (vehicle_models._kernels), whose right-hand side is called through its C interface
 * (vehicle_models/_kernels_api.h), without a Python object per model evaluation.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <stddef.h>

#include "_kernels_api.h"
#include "_pylist.h"
#include "sbw_oracle.h"

typedef struct {
    PyObject_HEAD
    PyObject *kernel; /* keeps the model alive */
    int ready;
    sbw_oracle oracle;
} Oracle;

static const sbw_kernels_api *kernels_api = NULL;

/* the C interface of vehicle_models._kernels, checked once */
static const sbw_kernels_api *get_kernels_api(void) {
    if (kernels_api != NULL) return kernels_api;
    const sbw_kernels_api *api = PyCapsule_Import(SBW_KERNELS_API_NAME, 0);
    if (api == NULL) return NULL;
    if (api->version != SBW_KERNELS_API_VERSION || api->n_states != SBW_ORACLE_NPLANT ||
        api->n_out != SBW_ORACLE_NOUT) {
        PyErr_Format(PyExc_ImportError,
                     "vehicle_models._kernels: C interface version %d with %d states and %d outputs, "
                     "expected version %d with %d and %d (rebuild the extensions)",
                     api->version, api->n_states, api->n_out, SBW_KERNELS_API_VERSION,
                     SBW_ORACLE_NPLANT, SBW_ORACLE_NOUT);
        return NULL;
    }
    kernels_api = api;
    return api;
}

/* ------------------------------------------------------------------ the constants by name */

typedef struct {
    const char *name;
    size_t offset;
    int count; /* 0: the int flat_road; 1: a double; n: an array of n doubles */
} field;

#define SCALAR(f) {#f, offsetof(sbw_oracle_constants, f), 1}
#define ARRAY(f, n) {#f, offsetof(sbw_oracle_constants, f), n}

static const field FIELDS[] = {
    {"flat_road", offsetof(sbw_oracle_constants, flat_road), 0},
    SCALAR(solver_step),
    SCALAR(speed_scale_error),
    SCALAR(yaw_rate_bias),
    SCALAR(lateral_accel_bias),
    SCALAR(cg_to_front_axle),
    SCALAR(cg_to_rear_axle),
    SCALAR(track_front),
    SCALAR(track_rear),
    SCALAR(load_transfer_time_constant),
    SCALAR(roll_gradient),
    SCALAR(tire_pty1),
    SCALAR(tire_pty2),
    SCALAR(tire_fz0),
    SCALAR(tire_unloaded_radius),
    SCALAR(tire_lfzo),
    SCALAR(min_relaxation_length),
    SCALAR(caster_trail),
    SCALAR(scrub_radius),
    SCALAR(caster_angle),
    SCALAR(kingpin_inclination),
    SCALAR(steering_arm),
    SCALAR(steering_ratio),
    SCALAR(motor_to_rack_ratio),
    SCALAR(motor_pole_pairs),
    SCALAR(cogging_torque),
    SCALAR(cogging_periods),
    SCALAR(coulomb_friction),
    SCALAR(static_friction),
    SCALAR(stribeck_velocity),
    SCALAR(friction_smoothing_velocity),
    SCALAR(viscous_friction),
    SCALAR(current_offset),
    SCALAR(commutation_ripple),
    SCALAR(current_colored_time_constant),
    SCALAR(torque_per_newton),
    SCALAR(force_per_amp),
    SCALAR(mass_rack),
    ARRAY(q_density, SBW_ORACLE_NX - 1),
    SCALAR(colored_variance),
    ARRAY(p0_std, SBW_ORACLE_NX),
    ARRAY(r_diag, SBW_ORACLE_NZ),
    ARRAY(wm, SBW_ORACLE_NSIGMA),
    ARRAY(wc, SBW_ORACLE_NSIGMA),
    SCALAR(sigma_scale),
    SCALAR(min_speed),
    SCALAR(speed_hysteresis),
    SCALAR(low_speed_bandwidth),
};
#define N_FIELDS ((Py_ssize_t)(sizeof FIELDS / sizeof FIELDS[0]))

static int read_double(PyObject *value, const char *name, double *dest) {
    double v = PyFloat_AsDouble(value);
    if (v == -1.0 && PyErr_Occurred()) {
        PyErr_Format(PyExc_TypeError, "constants[%s]: expected a number", name);
        return -1;
    }
    *dest = v;
    return 0;
}

/* constants (a dict with exactly the FIELDS) into c */
static int read_constants(PyObject *dict, sbw_oracle_constants *c) {
    if (!PyDict_Check(dict)) {
        PyErr_SetString(PyExc_TypeError, "constants: expected a dict (OracleEstimator.compiled_constants)");
        return -1;
    }
    if (PyDict_Size(dict) != N_FIELDS) {
        PyErr_Format(PyExc_ValueError, "constants: %zd entries, expected the %zd fields of "
                     "sbw_oracle_constants", PyDict_Size(dict), N_FIELDS);
        return -1;
    }
    memset(c, 0, sizeof *c);
    for (Py_ssize_t i = 0; i < N_FIELDS; i++) {
        const field *f = &FIELDS[i];
        PyObject *value = PyDict_GetItemString(dict, f->name); /* borrowed */
        if (value == NULL) {
            PyErr_Format(PyExc_KeyError, "constants: %s missing", f->name);
            return -1;
        }
        char *dest = (char *)c + f->offset;
        if (f->count == 0) {
            int truth = PyObject_IsTrue(value);
            if (truth < 0) return -1;
            *(int *)dest = truth;
        } else if (f->count == 1) {
            if (read_double(value, f->name, (double *)dest) < 0) return -1;
        } else {
            PyObject *fast = PySequence_Fast(value, f->name);
            if (fast == NULL) return -1;
            if (PySequence_Fast_GET_SIZE(fast) != f->count) {
                PyErr_Format(PyExc_ValueError, "constants[%s]: %zd values, expected %d", f->name,
                             PySequence_Fast_GET_SIZE(fast), f->count);
                Py_DECREF(fast);
                return -1;
            }
            for (int k = 0; k < f->count; k++)
                if (read_double(PySequence_Fast_GET_ITEM(fast, k), f->name, (double *)dest + k) < 0) {
                    Py_DECREF(fast);
                    return -1;
                }
            Py_DECREF(fast);
        }
    }
    return 0;
}

/* ------------------------------------------------------------------ the type */

static void Oracle_dealloc(Oracle *self) {
    Py_XDECREF(self->kernel);
    Py_TYPE(self)->tp_free((PyObject *)self);
}

static int Oracle_init(Oracle *self, PyObject *args, PyObject *kwds) {
    PyObject *constants, *kernel;
    static char *kwlist[] = {"constants", "kernel", NULL};
    if (!PyArg_ParseTupleAndKeywords(args, kwds, "OO", kwlist, &constants, &kernel)) return -1;
    const sbw_kernels_api *api = get_kernels_api();
    if (api == NULL) return -1;
    if ((const void *)Py_TYPE(kernel) != api->kernel_type) {
        PyErr_Format(PyExc_TypeError, "kernel: expected a vehicle_models._kernels.Kernel, got %s",
                     Py_TYPE(kernel)->tp_name);
        return -1;
    }
    sbw_oracle_constants c;
    if (read_constants(constants, &c) < 0) return -1;
    char err[256];
    if (sbw_oracle_init(&self->oracle, &c, api->derivatives, kernel, err, sizeof err) < 0) {
        PyErr_Format(PyExc_ValueError, "Oracle: %s", err);
        self->ready = 0;
        return -1;
    }
    Py_INCREF(kernel);
    Py_XSETREF(self->kernel, kernel);
    self->ready = 1;
    return 0;
}

static int check_ready(Oracle *self) {
    if (!self->ready) {
        PyErr_SetString(PyExc_RuntimeError, "Oracle: not initialised");
        return -1;
    }
    return 0;
}

#define N_INPUTS 7 /* dt, steer_angle, vehicle_speed, yaw_rate, lateral_accel, motor_current, rack_position */

static PyObject *Oracle_step(Oracle *self, PyObject *const *args, Py_ssize_t nargs) {
    double v[N_INPUTS];
    if (check_ready(self) < 0) return NULL;
    if (nargs != N_INPUTS) {
        PyErr_SetString(PyExc_TypeError, "step(dt, steer_angle, vehicle_speed, yaw_rate, "
                                         "lateral_accel, motor_current, rack_position)");
        return NULL;
    }
    for (int i = 0; i < N_INPUTS; i++) {
        v[i] = PyFloat_AsDouble(args[i]);
        if (v[i] == -1.0 && PyErr_Occurred()) return NULL;
    }
    return PyFloat_FromDouble(sbw_oracle_step(&self->oracle, v[0], v[1], v[2], v[3], v[4], v[5], v[6]));
}

/* run(dts, steer_angle, ...): step over equal-length sequences, the estimates as a list */
static PyObject *Oracle_run(Oracle *self, PyObject *const *args, Py_ssize_t nargs) {
    PyObject *fast[N_INPUTS] = {NULL};
    PyObject *result = NULL;
    Py_ssize_t n = 0;
    int i;
    if (check_ready(self) < 0) return NULL;
    if (nargs != N_INPUTS) {
        PyErr_SetString(PyExc_TypeError, "run(dts, steer_angle, vehicle_speed, yaw_rate, "
                                         "lateral_accel, motor_current, rack_position): sequences");
        return NULL;
    }
    for (i = 0; i < N_INPUTS; i++) {
        fast[i] = PySequence_Fast(args[i], "run: expected sequences of numbers");
        if (fast[i] == NULL) goto done;
        Py_ssize_t len = PySequence_Fast_GET_SIZE(fast[i]);
        if (i == 0) n = len;
        if (len != n) {
            PyErr_Format(PyExc_ValueError, "run: argument %d has %zd samples, the first %zd", i + 1,
                         len, n);
            goto done;
        }
    }
    result = PyList_New(n);
    if (result == NULL) goto done;
    for (Py_ssize_t k = 0; k < n; k++) {
        double v[N_INPUTS];
        for (i = 0; i < N_INPUTS; i++) {
            v[i] = PyFloat_AsDouble(PySequence_Fast_GET_ITEM(fast[i], k));
            if (v[i] == -1.0 && PyErr_Occurred()) {
                Py_CLEAR(result);
                goto done;
            }
        }
        double t = sbw_oracle_step(&self->oracle, v[0], v[1], v[2], v[3], v[4], v[5], v[6]);
        PyObject *item = PyFloat_FromDouble(t);
        if (item == NULL) {
            Py_CLEAR(result);
            goto done;
        }
        PyList_SET_ITEM(result, k, item);
    }
done:
    for (i = 0; i < N_INPUTS; i++) Py_XDECREF(fast[i]);
    return result;
}

static PyObject *Oracle_rack_channel(Oracle *self, PyObject *args) {
    double dt, steer, current;
    if (check_ready(self) < 0) return NULL;
    if (!PyArg_ParseTuple(args, "ddd:rack_channel", &dt, &steer, &current)) return NULL;
    return PyFloat_FromDouble(sbw_oracle_rack_channel(&self->oracle, dt, steer, current));
}

static PyObject *Oracle_reset(Oracle *self, PyObject *Py_UNUSED(ignored)) {
    if (check_ready(self) < 0) return NULL;
    sbw_oracle_reset(&self->oracle);
    Py_RETURN_NONE;
}

static PyObject *Oracle_state(Oracle *self, PyObject *Py_UNUSED(ignored)) {
    if (check_ready(self) < 0) return NULL;
    const sbw_oracle *o = &self->oracle;
    PyObject *x = sbw_list_of_doubles(o->x, SBW_ORACLE_NX);
    PyObject *P = sbw_list_of_doubles(o->P, SBW_ORACLE_NX * SBW_ORACLE_NX);
    PyObject *road = sbw_list_of_doubles(o->road, SBW_ORACLE_NPLANT);
    PyObject *low = o->has_low_speed ? PyFloat_FromDouble(o->low_speed_force) : Py_NewRef(Py_None);
    PyObject *result = NULL;
    if (x != NULL && P != NULL && road != NULL && low != NULL)
        result = Py_BuildValue("{sOsOsOsOsdsOslsl}", "x", x, "P", P, "road", road, "active",
                               o->active ? Py_True : Py_False, "output", o->output,
                               "low_speed_force", low, "restarts", o->restarts, "evaluations",
                               o->evaluations);
    Py_XDECREF(low);
    Py_XDECREF(x);
    Py_XDECREF(P);
    Py_XDECREF(road);
    return result;
}

static PyMethodDef Oracle_methods[] = {
    {"step", (PyCFunction)(void (*)(void))Oracle_step, METH_FASTCALL,
     "step(dt, steer_angle, vehicle_speed, yaw_rate, lateral_accel, motor_current, rack_position)"
     " -> torque estimate, N.m (OracleEstimator.step)"},
    {"run", (PyCFunction)(void (*)(void))Oracle_run, METH_FASTCALL,
     "run(dts, steer_angle, vehicle_speed, yaw_rate, lateral_accel, motor_current, rack_position)"
     " -> list of estimates: step over sequences of samples"},
    {"rack_channel", (PyCFunction)Oracle_rack_channel, METH_VARARGS,
     "rack_channel(dt, steer_angle, motor_current) -> N (OracleEstimator.rack_channel)"},
    {"reset", (PyCFunction)Oracle_reset, METH_NOARGS, "OracleEstimator.reset"},
    {"state", (PyCFunction)Oracle_state, METH_NOARGS,
     "state() -> dict: x, P (row-major), road, active, output, low_speed_force, restarts, "
     "evaluations"},
    {NULL, NULL, 0, NULL},
};

static PyTypeObject OracleType = {
    PyVarObject_HEAD_INIT(NULL, 0).tp_name = "sim_harness.studies._oracle.Oracle",
    .tp_doc = "Oracle(constants, kernel): OracleEstimator's filter in C (csrc/sbw_oracle.c).",
    .tp_basicsize = sizeof(Oracle),
    .tp_itemsize = 0,
    .tp_flags = Py_TPFLAGS_DEFAULT,
    .tp_new = PyType_GenericNew,
    .tp_init = (initproc)Oracle_init,
    .tp_dealloc = (destructor)Oracle_dealloc,
    .tp_methods = Oracle_methods,
};

static PyObject *constant_names(PyObject *Py_UNUSED(module), PyObject *Py_UNUSED(ignored)) {
    PyObject *names = PyTuple_New(N_FIELDS);
    if (names == NULL) return NULL;
    for (Py_ssize_t i = 0; i < N_FIELDS; i++) {
        PyObject *name = PyUnicode_FromString(FIELDS[i].name);
        if (name == NULL) {
            Py_DECREF(names);
            return NULL;
        }
        PyTuple_SET_ITEM(names, i, name);
    }
    return names;
}

static PyMethodDef module_methods[] = {
    {"constant_names", constant_names, METH_NOARGS,
     "constant_names() -> the names Oracle's constants dict must hold"},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef oracle_module = {
    PyModuleDef_HEAD_INIT, "_oracle",
    "The oracle's filter step compiled: Oracle (sim_harness.studies.oracle.CompiledOracle).", -1,
    module_methods,
};

PyMODINIT_FUNC PyInit__oracle(void) {
    if (PyType_Ready(&OracleType) < 0) return NULL;
    PyObject *m = PyModule_Create(&oracle_module);
    if (m == NULL) return NULL;
    Py_INCREF(&OracleType);
    if (PyModule_AddObject(m, "Oracle", (PyObject *)&OracleType) < 0) {
        Py_DECREF(&OracleType);
        Py_DECREF(m);
        return NULL;
    }
    return m;
}
