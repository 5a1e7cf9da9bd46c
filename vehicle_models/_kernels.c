/*
 * _kernels.c - the hot loops of vehicle_models compiled: the vehicle's equations
 * (vehicle_models.vehicle) and the rack actuator's integration (vehicle_models.rack).
 *
 * Kernel: the Python face of the C vehicle model of csrc/sbw_vehicle_kernel.c (the same
 * right-hand side as VehicleModel.derivatives_python and the same classical Runge-Kutta step as
 * vehicle_models.vehicle.rk4_step; the native plant FMU steps the same C code). rack_advance:
 * the loop of RackActuator.advance_python (csrc/sbw_rack.c, which the native rack FMU steps).
 * Both are written expression for expression in the same order as the Python, so that on
 * IEEE-754 doubles with the same libm (Python's math module calls the C library's tan, atan,
 * sin, cos, exp, tanh and pow) the results are bit-identical to the Python; the test suite
 * checks that (tests/test_vehicle_kernel.py). Built with -ffp-contract=off, -fno-builtin-pow
 * and without -ffast-math (setup.py): a fused
 * multiply-add, a reassociation or pow(x, 2) turned into x * x would change the last bits.
 *
 * The Kernel takes every number from Python at construction (the constants of vehicle_models
 * too), so there is one source of each; the steering-geometry outputs (kingpin moment, rack
 * force, feedback torque) stay in Python.
 *
 * Kernel(chassis, tire, relax, fz_static, mu, road, constants) - see the type's methods below.
 * _C_API: a capsule with Kernel's right-hand side for other extensions (_kernels_api.h).
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <math.h>
#include <stdlib.h>
#include <string.h>

#include "_kernels_api.h"
#include "_pylist.h"
#include "sbw_rack.h"
#include "sbw_vehicle_kernel.h"

#define N_STATES SBW_VEHICLE_N_STATES
#define N_TIRE_K SBW_TIRE_K_COUNT
#define N_OUT SBW_VEHICLE_N_OUT
#define N_CHASSIS 31

typedef struct {
    PyObject_HEAD
    PyObject *args; /* the constructor's arguments, for pickling */
    sbw_vehicle_kernel k; /* its road tables are PyMem_Malloc'ed here */
} Kernel;

/* ------------------------------------------------------------------ Python glue */

static int read_doubles(PyObject *seq, double *dest, Py_ssize_t n, const char *what) {
    PyObject *fast = PySequence_Fast(seq, what);
    if (fast == NULL) return -1;
    if (PySequence_Fast_GET_SIZE(fast) != n) {
        PyErr_Format(PyExc_ValueError, "%s: expected %zd values, got %zd", what, n,
                     PySequence_Fast_GET_SIZE(fast));
        Py_DECREF(fast);
        return -1;
    }
    PyObject **items = PySequence_Fast_ITEMS(fast);
    for (Py_ssize_t i = 0; i < n; i++) {
        double value = PyFloat_AsDouble(items[i]);
        if (value == -1.0 && PyErr_Occurred()) {
            Py_DECREF(fast);
            return -1;
        }
        dest[i] = value;
    }
    Py_DECREF(fast);
    return 0;
}

static double *read_table(PyObject *seq, Py_ssize_t n, const char *what) {
    double *table = PyMem_Malloc(sizeof(double) * (size_t)n);
    if (table == NULL) {
        PyErr_NoMemory();
        return NULL;
    }
    if (read_doubles(seq, table, n, what) < 0) {
        PyMem_Free(table);
        return NULL;
    }
    return table;
}

/* (list of a, list of b) */
static PyObject *lists_pair(const double *a, Py_ssize_t na, const double *b, Py_ssize_t nb) {
    PyObject *first = sbw_list_of_doubles(a, na);
    if (first == NULL) return NULL;
    PyObject *second = sbw_list_of_doubles(b, nb);
    if (second == NULL) {
        Py_DECREF(first);
        return NULL;
    }
    PyObject *result = PyTuple_Pack(2, first, second);
    Py_DECREF(first);
    Py_DECREF(second);
    return result;
}

static void free_road(Kernel *self) {
    sbw_road *road = &self->k.road;
    PyMem_Free(road->zl);
    PyMem_Free(road->zr);
    PyMem_Free(road->sl);
    PyMem_Free(road->sr);
    road->zl = road->zr = road->sl = road->sr = NULL;
}

static void Kernel_dealloc(Kernel *self) {
    free_road(self);
    Py_XDECREF(self->args);
    Py_TYPE(self)->tp_free((PyObject *)self);
}

static int Kernel_init(Kernel *self, PyObject *args, PyObject *kwds) {
    PyObject *chassis, *tire, *relax, *fz_static, *road, *constants;
    double mu;
    static char *kwlist[] = {"chassis", "tire", "relax", "fz_static", "mu", "road", "constants",
                             NULL};
    if (!PyArg_ParseTupleAndKeywords(args, kwds, "OOOOdOO", kwlist, &chassis, &tire, &relax,
                                     &fz_static, &mu, &road, &constants))
        return -1;
    if (self->args != NULL) {
        PyErr_SetString(PyExc_RuntimeError, "Kernel is immutable: already initialised");
        return -1;
    }
    /* a failed earlier __init__ may have left tables behind */
    free_road(self);
    sbw_vehicle_kernel *K = &self->k;
    double c[N_CHASSIS];
    if (read_doubles(chassis, c, N_CHASSIS, "chassis") < 0) return -1;
    K->a = c[0];
    K->b = c[1];
    K->h = c[2];
    K->track_front = c[3];
    K->track_rear = c[4];
    K->mass = c[5];
    K->roll_share = c[6];
    K->kt = c[7];
    K->ct = c[8];
    K->ks = c[9];
    K->cs = c[10];
    K->ms = c[11];
    K->mu_unsprung = c[12];
    K->crr = c[13];
    K->air_density = c[14];
    K->drag_area = c[15];
    K->yaw_inertia = c[16];
    K->tau = c[17];
    K->k_roll = c[18];
    K->c_roll = c[19];
    K->roll_ix = c[20];
    K->roll_msh = c[21];
    K->lt_geo_front = c[22];
    K->lt_geo_rear = c[23];
    K->g = c[24];
    K->cos_bank = c[25];
    K->sin_bank = c[26];
    K->bank = c[27];
    K->imu_x = c[28];
    K->imu_y = c[29];
    K->imu_z_axis = c[30];
    if (read_doubles(tire, K->k, N_TIRE_K, "tire") < 0) return -1;
    double rl[4];
    if (read_doubles(relax, rl, 4, "relax") < 0) return -1;
    K->pty1 = rl[0];
    K->pty2 = rl[1];
    K->r0 = rl[2];
    K->lfzo = rl[3];
    if (read_doubles(fz_static, K->fs, 4, "fz_static") < 0) return -1;
    K->mu = mu;
    double k[6];
    if (read_doubles(constants, k, 6, "constants") < 0) return -1;
    K->min_slip_speed = k[0];
    K->min_relaxation_length = k[1];
    K->brake_share_front = k[2];
    K->eps_force = k[3];
    K->eps_stiff = k[4];
    K->two_over_pi = k[5];
    if (road == Py_None) {
        K->road.flat = 1;
    } else {
        double inv_dx;
        Py_ssize_t n_points;
        PyObject *zl, *zr, *sl, *sr;
        if (!PyArg_ParseTuple(road, "dnOOOO;road: (inv_dx, n_points, zl, zr, sl, sr)", &inv_dx,
                              &n_points, &zl, &zr, &sl, &sr))
            return -1;
        if (n_points < 1) {
            PyErr_Format(PyExc_ValueError, "road: n_points = %zd, allowed >= 1", n_points);
            return -1;
        }
        if (n_points > LONG_MAX - 1) { /* the C road counts in long (32 bits on Windows) */
            PyErr_Format(PyExc_ValueError, "road: n_points = %zd, allowed <= %ld", n_points,
                         LONG_MAX - 1);
            return -1;
        }
        K->road.flat = 0;
        K->road.inv_dx = inv_dx;
        K->road.spacing = 1.0 / inv_dx; /* informative: the kernel uses inv_dx */
        K->road.n_points = (long)n_points;
        if ((K->road.zl = read_table(zl, n_points + 1, "road zl")) == NULL ||
            (K->road.zr = read_table(zr, n_points + 1, "road zr")) == NULL ||
            (K->road.sl = read_table(sl, n_points + 1, "road sl")) == NULL ||
            (K->road.sr = read_table(sr, n_points + 1, "road sr")) == NULL)
            return -1;
    }
    Py_INCREF(args);
    self->args = args;
    return 0;
}

static int read_state(PyObject *seq, double *x) { return read_doubles(seq, x, N_STATES, "x"); }

/* the arguments (x, delta, accel_cmd) of derivatives and derivatives_out */
static int read_point(PyObject *const *args, Py_ssize_t nargs, const char *usage, double *x,
                      double *delta, double *accel) {
    if (nargs != 3) {
        PyErr_SetString(PyExc_TypeError, usage);
        return -1;
    }
    if (read_state(args[0], x) < 0) return -1;
    *delta = PyFloat_AsDouble(args[1]);
    if (*delta == -1.0 && PyErr_Occurred()) return -1;
    *accel = PyFloat_AsDouble(args[2]);
    if (*accel == -1.0 && PyErr_Occurred()) return -1;
    return 0;
}

static PyObject *Kernel_derivatives(Kernel *self, PyObject *const *args, Py_ssize_t nargs) {
    double x[N_STATES], dx[N_STATES], delta, accel;
    if (read_point(args, nargs, "derivatives(x, delta, accel_cmd)", x, &delta, &accel) < 0)
        return NULL;
    sbw_vehicle_derivatives(&self->k, x, delta, accel, dx, NULL);
    return sbw_list_of_doubles(dx, N_STATES);
}

static PyObject *Kernel_derivatives_out(Kernel *self, PyObject *const *args, Py_ssize_t nargs) {
    double x[N_STATES], dx[N_STATES], out[N_OUT], delta, accel;
    if (read_point(args, nargs, "derivatives_out(x, delta, accel_cmd)", x, &delta, &accel) < 0)
        return NULL;
    sbw_vehicle_derivatives(&self->k, x, delta, accel, dx, out);
    return lists_pair(dx, N_STATES, out, N_OUT);
}

/* the arguments (x, h, n, delta, accel_cmd) of integrate and advance; then x after the n steps */
static int integrate_args(Kernel *self, PyObject *const *args, Py_ssize_t nargs, const char *usage,
                          double *x, double *delta, double *accel) {
    if (nargs != 5) {
        PyErr_SetString(PyExc_TypeError, usage);
        return -1;
    }
    if (read_state(args[0], x) < 0) return -1;
    double h = PyFloat_AsDouble(args[1]);
    if (h == -1.0 && PyErr_Occurred()) return -1;
    Py_ssize_t n = PyNumber_AsSsize_t(args[2], PyExc_OverflowError);
    if (n == -1 && PyErr_Occurred()) return -1;
    *delta = PyFloat_AsDouble(args[3]);
    if (*delta == -1.0 && PyErr_Occurred()) return -1;
    *accel = PyFloat_AsDouble(args[4]);
    if (*accel == -1.0 && PyErr_Occurred()) return -1;
    sbw_vehicle_integrate(&self->k, x, h, (long long)n, *delta, *accel);
    return 0;
}

static PyObject *Kernel_integrate(Kernel *self, PyObject *const *args, Py_ssize_t nargs) {
    double x[N_STATES], delta, accel;
    if (integrate_args(self, args, nargs, "integrate(x, h, n, delta, accel_cmd)", x, &delta, &accel) < 0)
        return NULL;
    return sbw_list_of_doubles(x, N_STATES);
}

static PyObject *Kernel_advance(Kernel *self, PyObject *const *args, Py_ssize_t nargs) {
    double x[N_STATES], dx[N_STATES], out[N_OUT], delta, accel;
    if (integrate_args(self, args, nargs, "advance(x, h, n, delta, accel_cmd)", x, &delta, &accel) < 0)
        return NULL;
    sbw_vehicle_derivatives(&self->k, x, delta, accel, dx, out);
    return lists_pair(x, N_STATES, out, N_OUT);
}

static PyObject *Kernel_reduce(Kernel *self, PyObject *Py_UNUSED(ignored)) {
    return Py_BuildValue("(OO)", (PyObject *)Py_TYPE(self), self->args);
}

static PyObject *Kernel_self(Kernel *self, PyObject *Py_UNUSED(ignored)) {
    Py_INCREF(self);
    return (PyObject *)self;
}

static PyMethodDef Kernel_methods[] = {
    {"derivatives", (PyCFunction)(void (*)(void))Kernel_derivatives, METH_FASTCALL,
     "derivatives(x, delta, accel_cmd) -> dx: VehicleModel.derivatives_python without out"},
    {"derivatives_out", (PyCFunction)(void (*)(void))Kernel_derivatives_out, METH_FASTCALL,
     "derivatives_out(x, delta, accel_cmd) -> (dx, [ax, ay, fz x4, fy x4, mz x4, fx_fl, "
     "fx_fr, a_imu])"},
    {"integrate", (PyCFunction)(void (*)(void))Kernel_integrate, METH_FASTCALL,
     "integrate(x, h, n, delta, accel_cmd) -> x after n rk4_step of size h"},
    {"advance", (PyCFunction)(void (*)(void))Kernel_advance, METH_FASTCALL,
     "advance(x, h, n, delta, accel_cmd) -> (x after integrate, the forces of derivatives_out "
     "there)"},
    {"__reduce__", (PyCFunction)Kernel_reduce, METH_NOARGS, "pickle support"},
    {"__copy__", (PyCFunction)Kernel_self, METH_NOARGS, "immutable: itself"},
    {"__deepcopy__", (PyCFunction)Kernel_self, METH_O, "immutable: itself"},
    {NULL, NULL, 0, NULL},
};

static PyTypeObject KernelType = {
    PyVarObject_HEAD_INIT(NULL, 0).tp_name = "vehicle_models._kernels.Kernel",
    .tp_doc = "The vehicle model's equations for one parameter set, tire, road and friction "
              "(immutable). Built by vehicle_models.vehicle.VehicleModel.",
    .tp_basicsize = sizeof(Kernel),
    .tp_itemsize = 0,
    .tp_flags = Py_TPFLAGS_DEFAULT,
    .tp_new = PyType_GenericNew,
    .tp_init = (initproc)Kernel_init,
    .tp_dealloc = (destructor)Kernel_dealloc,
    .tp_methods = Kernel_methods,
};

/* ------------------------------------------------------------------ rack actuator */

#define N_RACK_K SBW_RACK_N_CONSTANTS

/* RackActuator.advance_python: k = RackActuator.kernel_constants, state = (x, xd, cur, integ);
 * the loop is sbw_rack.c's, the one the native rack FMU steps */
static PyObject *rack_advance(PyObject *Py_UNUSED(module), PyObject *const *args,
                              Py_ssize_t nargs) {
    if (nargs != 6) {
        PyErr_SetString(PyExc_TypeError,
                        "rack_advance(constants, state, x_ref, rack_force, h, n)");
        return NULL;
    }
    double k[N_RACK_K], st[4];
    if (read_doubles(args[0], k, N_RACK_K, "constants") < 0) return NULL;
    if (read_doubles(args[1], st, 4, "state") < 0) return NULL;
    double x_ref = PyFloat_AsDouble(args[2]);
    if (x_ref == -1.0 && PyErr_Occurred()) return NULL;
    double rack_force = PyFloat_AsDouble(args[3]);
    if (rack_force == -1.0 && PyErr_Occurred()) return NULL;
    double h = PyFloat_AsDouble(args[4]);
    if (h == -1.0 && PyErr_Occurred()) return NULL;
    Py_ssize_t n = PyNumber_AsSsize_t(args[5], PyExc_OverflowError);
    if (n == -1 && PyErr_Occurred()) return NULL;

    sbw_rack_advance(k, st, x_ref, rack_force, h, n);
    return Py_BuildValue("(dddd)", st[0], st[1], st[2], st[3]);
}

/* ------------------------------------------------------------------ C interface */

/* the derivatives of a Kernel for other extensions (_kernels_api.h) */
static void api_derivatives(const void *kernel, const double *x, double delta, double accel_cmd,
                            double *dx, double *out) {
    sbw_vehicle_derivatives(&((const Kernel *)kernel)->k, x, delta, accel_cmd, dx, out);
}

static const sbw_kernels_api kernels_api = {SBW_KERNELS_API_VERSION, N_STATES, N_OUT, &KernelType,
                                            api_derivatives};

static PyMethodDef module_methods[] = {
    {"rack_advance", (PyCFunction)(void (*)(void))rack_advance, METH_FASTCALL,
     "rack_advance(constants, state, x_ref, rack_force, h, n) -> state after n steps of "
     "RackActuator.advance_python"},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef kernel_module = {
    PyModuleDef_HEAD_INIT, "_kernels",
    "vehicle_models' hot loops, compiled (bit-identical to the Python): the vehicle model's "
    "right-hand side and RK4 step (Kernel) and the rack actuator's integration (rack_advance).",
    -1, module_methods,
};

PyMODINIT_FUNC PyInit__kernels(void) {
    if (PyType_Ready(&KernelType) < 0) return NULL;
    PyObject *m = PyModule_Create(&kernel_module);
    if (m == NULL) return NULL;
    Py_INCREF(&KernelType);
    if (PyModule_AddObject(m, "Kernel", (PyObject *)&KernelType) < 0) {
        Py_DECREF(&KernelType);
        Py_DECREF(m);
        return NULL;
    }
    if (PyModule_AddIntConstant(m, "N_STATES", N_STATES) < 0 ||
        PyModule_AddIntConstant(m, "N_TIRE_K", N_TIRE_K) < 0) {
        Py_DECREF(m);
        return NULL;
    }
    PyObject *api = PyCapsule_New((void *)&kernels_api, SBW_KERNELS_API_NAME, NULL);
    if (api == NULL || PyModule_AddObject(m, "_C_API", api) < 0) {
        Py_XDECREF(api);
        Py_DECREF(m);
        return NULL;
    }
    return m;
}
