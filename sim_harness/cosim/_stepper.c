/*
 * _stepper.c - the master's stepping loop compiled (sim_harness.cosim.stepping.run_plan).
 *
 * The same sequence of FMI calls as the Python loop of sim_harness/cosim/stepping.py, for a plan the
 * Python builds once per run (ctypes structures, same layout as below): per communication step,
 * in Gauss-Seidel each FMU takes its connected inputs (element copies from the outputs it reads),
 * sets them (one fmi2Set* per type), steps and gets its outputs (one fmi2Get* per type); in
 * Jacobi every FMU steps first, then all outputs are got, then (the sample, if one is due) all
 * inputs are copied and set. A sample is due every `every` steps and after the last step of
 * the run (k + 1 == k_last, which need not be a multiple of `every`): the recording's own gets
 * (when they are not among the outputs'), then each recorded batch copied whole into its row of
 * a history array, and the time. In Gauss-Seidel it comes at the end of the step, in Jacobi
 * before the transfers (what the connections carry, as libcosim samples).
 * The time of step k is t0 + k h, as in the Python. The GIL is released while the loop runs (the
 * FMUs take it themselves if they need it, as they do when fmpy calls them through ctypes).
 * A call that returns more than fmi2Warning stops the loop and is reported: its unit, its kind
 * and its index, and the status (so fmi2Discard, 2, is told from fmi2Error, 3); the caller
 * raises the error the Python loop would have, or, for an fmi2DoStep that returned fmi2Discard
 * from an FMU asking to end the simulation, finishes the step as the Python loop does.
 * INTERFACE is the version of run's arguments and results (stepping.py checks it).
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <stdint.h>
#include <string.h>

typedef int (*GetSetFn)(void *component, const unsigned int *vr, size_t n, void *values);
typedef int (*DoStepFn)(void *component, double t, double h, int no_set_prior_state);

typedef struct {
    GetSetFn fn;
    void *component;
    const unsigned int *vr;
    size_t n;
    void *values;
} Call;

typedef struct {
    void *dst;
    const void *src;
    size_t size; /* bytes: 8 (Real) or 4 (Integer, Boolean) */
} Copy;

typedef struct {
    DoStepFn do_step;
    void *component;
    const Copy *copies;
    size_t n_copies;
    const Call *sets;
    size_t n_sets;
    const Call *gets;
    size_t n_gets;
} Unit;

typedef struct {
    char *history;    /* row 0 of a C-contiguous (rows, batch) array */
    size_t row_bytes; /* bytes of one row = of the batch */
    const void *src;  /* the batch's values */
} Record;

#define INTERFACE 2 /* run(..., k_end, k_last, every, ...): the last step samples too */

/* which call failed; the same numbers as sim_harness/cosim/stepping.py's Failed */
enum { FAILED_SET = 0, FAILED_DO_STEP = 1, FAILED_GET = 2, FAILED_RECORD_GET = 3 };

typedef struct {
    int64_t k;      /* steps done (the failing step's index if status > 1) */
    int64_t row;    /* rows recorded */
    int64_t unit;   /* failing unit, or -1 */
    int64_t what;   /* FAILED_* */
    int64_t index;  /* index of the failing call in its list */
    int64_t status; /* the failing call's status, or 0 */
} Outcome;

/* Make the n calls; at the first that fails, record it (as `what` of `unit`) and return 0. */
static int call_all(const Call *calls, size_t n, Outcome *o, int64_t unit, int64_t what) {
    for (size_t i = 0; i < n; i++) {
        const Call *c = &calls[i];
        int status = c->fn(c->component, c->vr, c->n, c->values);
        if (status > 1) {
            o->unit = unit, o->what = what, o->index = (int64_t)i, o->status = status;
            return 0;
        }
    }
    return 1;
}

static int take_inputs(const Unit *u, Outcome *o, int64_t unit) {
    for (size_t i = 0; i < u->n_copies; i++)
        memcpy(u->copies[i].dst, u->copies[i].src, u->copies[i].size);
    return call_all(u->sets, u->n_sets, o, unit, FAILED_SET);
}

static int give_outputs(const Unit *u, Outcome *o, int64_t unit) {
    return call_all(u->gets, u->n_gets, o, unit, FAILED_GET);
}

static int step(const Unit *u, Outcome *o, int64_t unit, double t, double h) {
    int status = u->do_step(u->component, t, h, 1);
    if (status > 1) {
        o->unit = unit, o->what = FAILED_DO_STEP, o->index = 0, o->status = status;
        return 0;
    }
    return 1;
}

/* The sample at t: the recording's gets, each recorded batch into its row, the time. */
static int sample(const Call *record_gets, size_t n_record_gets, const Record *records, size_t n_records,
                  double *times, double t, Outcome *o) {
    if (!call_all(record_gets, n_record_gets, o, -1, FAILED_RECORD_GET)) return 0;
    for (size_t i = 0; i < n_records; i++)
        memcpy(records[i].history + (size_t)o->row * records[i].row_bytes, records[i].src, records[i].row_bytes);
    times[o->row] = t;
    o->row++;
    return 1;
}

static void run_loop(const Unit *units, size_t n_units, int jacobi, double t0, double h,
                     int64_t k_end, int64_t k_last, int64_t every, const Call *record_gets,
                     size_t n_record_gets, const Record *records, size_t n_records, double *times,
                     Outcome *o) {
    for (; o->k < k_end; o->k++) {
        int64_t k = o->k;
        double t = t0 + (double)k * h;
        int due = (k + 1) % every == 0 || k + 1 == k_last;
        if (jacobi) {
            for (size_t j = 0; j < n_units; j++)
                if (!step(&units[j], o, (int64_t)j, t, h)) return;
            for (size_t j = 0; j < n_units; j++)
                if (!give_outputs(&units[j], o, (int64_t)j)) return;
            if (due && !sample(record_gets, n_record_gets, records, n_records, times, t0 + (double)(k + 1) * h, o))
                return;
            for (size_t j = 0; j < n_units; j++)
                if (!take_inputs(&units[j], o, (int64_t)j)) return;
        } else {
            for (size_t j = 0; j < n_units; j++) {
                const Unit *u = &units[j];
                if (!take_inputs(u, o, (int64_t)j) || !step(u, o, (int64_t)j, t, h) ||
                    !give_outputs(u, o, (int64_t)j))
                    return;
            }
            if (due && !sample(record_gets, n_record_gets, records, n_records, times, t0 + (double)(k + 1) * h, o))
                return;
        }
    }
}

/* run(units, n_units, jacobi, t0, h, k_start, k_end, k_last, every, record_gets, n_record_gets,
 *     records, n_records, times, row) -> (k, row, unit, what, index, status); pointers as ints */
static PyObject *run(PyObject *Py_UNUSED(module), PyObject *args) {
    Py_ssize_t units, record_gets, records, times;
    Py_ssize_t n_units, n_record_gets, n_records;
    int jacobi;
    double t0, h;
    long long k_start, k_end, k_last, every, row;
    if (!PyArg_ParseTuple(args, "nnpddLLLLnnnnnL", &units, &n_units, &jacobi, &t0, &h, &k_start,
                          &k_end, &k_last, &every, &record_gets, &n_record_gets, &records, &n_records,
                          &times, &row))
        return NULL;
    if (every < 1 || n_units < 0 || n_record_gets < 0 || n_records < 0 || k_start < 0 ||
        k_end < k_start || k_last < k_end || (n_units > 0 && units == 0) || times == 0) {
        PyErr_SetString(PyExc_ValueError,
                        "run: invalid plan (every >= 1, counts >= 0, k_start <= k_end <= k_last)");
        return NULL;
    }
    Outcome o = {k_start, row, -1, 0, 0, 0};
    Py_BEGIN_ALLOW_THREADS
    run_loop((const Unit *)units, (size_t)n_units, jacobi, t0, h, k_end, k_last, every,
             (const Call *)record_gets, (size_t)n_record_gets, (const Record *)records,
             (size_t)n_records, (double *)times, &o);
    Py_END_ALLOW_THREADS
    return Py_BuildValue("(LLLLLL)", (long long)o.k, (long long)o.row, (long long)o.unit,
                         (long long)o.what, (long long)o.index, (long long)o.status);
}

static PyMethodDef methods[] = {
    {"run", run, METH_VARARGS,
     "run(units, n_units, jacobi, t0, h, k_start, k_end, k_last, every, record_gets, n_record_gets, "
     "records, n_records, times, row) -> (k, row, unit, what, index, status)"},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {
    PyModuleDef_HEAD_INIT, "_stepper",
    "The co-simulation master's stepping loop, compiled (see sim_harness/cosim/stepping.py).", -1, methods,
};

PyMODINIT_FUNC PyInit__stepper(void) {
    PyObject *m = PyModule_Create(&module);
    if (m != NULL && PyModule_AddIntConstant(m, "INTERFACE", INTERFACE) < 0) {
        Py_DECREF(m);
        return NULL;
    }
    return m;
}
