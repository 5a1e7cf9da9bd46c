/*
 * _stepper.c - the compiled stepper: it executes the step program, the array of operations an
 * algorithm of sim_harness/cosim/algorithms.py builds once per run from the plan
 * (sim_harness/cosim/stepping.py, StepProgram). The Python stepper (stepping.PythonStepper)
 * executes the same array; tests/cosim/test_steppers.py drives both from one table.
 *
 * The program is a list of operations, in the order they are made in every communication step:
 * copy one connected value from an output buffer into an input buffer, one fmi2Set* or fmi2Get*
 * of a batch of value references, one fmi2DoStep, and the sample (each recorded batch copied
 * whole into its row of a history array of the recorder, and the time). What Gauss-Seidel and
 * Jacobi mean (which FMU steps first, when the connections transfer, where the sample comes) is in
 * the order of the list, decided in Python; this file only makes the operations. An operation
 * marked `sampled` (the recording's own gets, and the sample itself) is made only in a step that
 * ends with a sample: every `every` steps and after the last step of the run (k + 1 == k_last,
 * which need not be a multiple of `every`). The time of step k is t0 + k h and that of its sample
 * t0 + (k + 1) h, as in the Python.
 *
 * The FMI functions are called through the function pointers of the loaded FMU libraries (fmpy
 * loads them; the plan takes their addresses), on the plan's value-reference and value arrays: no
 * Python object is touched per step. The GIL is released while the loop runs (an FMU that needs
 * it, a pythonfmu FMU or a logger callback, takes it itself, as it does when fmpy calls it through
 * ctypes).
 *
 * A call that returns more than fmi2Warning stops the loop at once and is reported by the index
 * of its operation and its status (so fmi2Discard, 2, is told from fmi2Error, 3, and fmi2Fatal,
 * 4); the Python side knows from the operation which FMU and function it was, and raises the
 * error the Python stepper would have, or, for an fmi2DoStep that returned fmi2Discard from an
 * FMU asking to end the simulation, finishes the step (sim_harness/cosim/execution.py).
 * INTERFACE is the version of run's arguments, of the structures and of the results (stepping.py
 * checks it).
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <stdint.h>
#include <string.h>

typedef int (*GetSetFn)(void *component, const unsigned int *vr, size_t n, void *values);
typedef int (*DoStepFn)(void *component, double t, double h, int no_set_prior_state);

/* the kinds of operation; the same numbers as sim_harness/cosim/stepping.py's Op (tests/cosim/test_stepper_codes.py) */
enum { OP_COPY = 0, OP_SET = 1, OP_DO_STEP = 2, OP_GET = 3, OP_SAMPLE = 4 };

typedef struct {
    int32_t kind;      /* OP_* */
    int32_t sampled;   /* 1: made only in a step that ends with a sample */
    GetSetFn get_set;  /* OP_SET, OP_GET: the fmi2Set* or fmi2Get* function */
    DoStepFn do_step;  /* OP_DO_STEP: fmi2DoStep */
    void *component;   /* OP_SET, OP_GET, OP_DO_STEP: the FMU instance */
    void *a;           /* OP_SET, OP_GET: the value references; OP_COPY: the destination */
    void *b;           /* OP_SET, OP_GET: the values; OP_COPY: the source */
    size_t n;          /* OP_SET, OP_GET: the number of values; OP_COPY: bytes (8 Real, 4 Integer or Boolean) */
} Op;

typedef struct {
    char *history;    /* row 0 of a C-contiguous (rows, batch) array */
    size_t row_bytes; /* bytes of one row = of the batch */
    const void *src;  /* the batch's values */
} Record;

typedef struct {
    const Op *ops;
    size_t n_ops;
    const Record *records;
    size_t n_records;
    double *times; /* one per row */
    int64_t rows;  /* rows of times and of every history array */
} Program;

#define INTERFACE 3 /* run(program, t0, h, k_start, k_end, k_last, every, row) -> (k, row, op, status) */

typedef struct {
    int64_t k;      /* steps done (the failing step's index if status > 1) */
    int64_t row;    /* rows recorded */
    int64_t op;     /* the failing operation's index, or -1 */
    int64_t status; /* the failing call's status, or 0 */
} Outcome;

/* The sample at t: each recorded batch into its row, and the time; 0 if the rows are full. */
static int sample(const Program *p, double t, Outcome *o) {
    if (o->row >= p->rows) return 0;
    for (size_t i = 0; i < p->n_records; i++) {
        const Record *r = &p->records[i];
        memcpy(r->history + (size_t)o->row * r->row_bytes, r->src, r->row_bytes);
    }
    p->times[o->row] = t;
    o->row++;
    return 1;
}

static void run_program(const Program *p, double t0, double h, int64_t k_end, int64_t k_last, int64_t every,
                        Outcome *o) {
    for (; o->k < k_end; o->k++) {
        int64_t k = o->k;
        double t = t0 + (double)k * h;
        int due = (k + 1) % every == 0 || k + 1 == k_last;
        for (size_t i = 0; i < p->n_ops; i++) {
            const Op *op = &p->ops[i];
            int status = 0;
            if (op->sampled && !due) continue;
            switch (op->kind) {
            case OP_COPY:
                memcpy(op->a, op->b, op->n);
                break;
            case OP_SET:
            case OP_GET:
                status = op->get_set(op->component, (const unsigned int *)op->a, op->n, op->b);
                break;
            case OP_DO_STEP:
                status = op->do_step(op->component, t, h, 1);
                break;
            default: /* OP_SAMPLE: the rows were counted in Python; -1 says they were too few */
                if (!sample(p, t0 + (double)(k + 1) * h, o)) status = -1;
                break;
            }
            if (status > 1 || status < 0) {
                o->op = (int64_t)i, o->status = status;
                return;
            }
        }
    }
}

/* A program whose operations can all be made: known kinds, functions where they are called. */
static const char *invalid_op(const Program *p) {
    for (size_t i = 0; i < p->n_ops; i++) {
        const Op *op = &p->ops[i];
        switch (op->kind) {
        case OP_COPY:
            if (op->a == NULL || op->b == NULL) return "a copy without its source or destination";
            break;
        case OP_SET:
        case OP_GET:
            if (op->get_set == NULL || op->a == NULL || op->b == NULL) return "a get or set without its function or arrays";
            break;
        case OP_DO_STEP:
            if (op->do_step == NULL) return "a doStep without its function";
            break;
        case OP_SAMPLE:
            break;
        default:
            return "an operation of unknown kind (0 to 4 allowed)";
        }
    }
    return NULL;
}

/* run(program, t0, h, k_start, k_end, k_last, every, row) -> (k, row, op, status); the program's
 * address as an int. status -1: a sample found no row left (the Python counted them wrong). */
static PyObject *run(PyObject *Py_UNUSED(module), PyObject *args) {
    Py_ssize_t address;
    double t0, h;
    long long k_start, k_end, k_last, every, row;
    if (!PyArg_ParseTuple(args, "nddLLLLL", &address, &t0, &h, &k_start, &k_end, &k_last, &every, &row))
        return NULL;
    const Program *p = (const Program *)address;
    if (p == NULL || every < 1 || k_start < 0 || k_end < k_start || k_last < k_end || row < 0 ||
        (p->n_ops > 0 && p->ops == NULL) || (p->n_records > 0 && p->records == NULL) || p->times == NULL) {
        PyErr_SetString(PyExc_ValueError, "run: invalid program or steps (every >= 1, row >= 0, "
                                          "0 <= k_start <= k_end <= k_last, arrays given)");
        return NULL;
    }
    const char *bad = invalid_op(p);
    if (bad != NULL) {
        PyErr_Format(PyExc_ValueError, "run: invalid program: %s", bad);
        return NULL;
    }
    Outcome o = {k_start, row, -1, 0};
    Py_BEGIN_ALLOW_THREADS
    run_program(p, t0, h, k_end, k_last, every, &o);
    Py_END_ALLOW_THREADS
    return Py_BuildValue("(LLLL)", (long long)o.k, (long long)o.row, (long long)o.op, (long long)o.status);
}

static PyMethodDef methods[] = {
    {"run", run, METH_VARARGS, "run(program, t0, h, k_start, k_end, k_last, every, row) -> (k, row, op, status)"},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {
    PyModuleDef_HEAD_INIT, "_stepper",
    "The co-simulation master's step program, executed compiled (see sim_harness/cosim/stepping.py).", -1, methods,
    NULL, NULL, NULL, NULL,
};

PyMODINIT_FUNC PyInit__stepper(void) {
    PyObject *m = PyModule_Create(&module);
    if (m != NULL && PyModule_AddIntConstant(m, "INTERFACE", INTERFACE) < 0) {
        Py_DECREF(m);
        return NULL;
    }
    return m;
}
