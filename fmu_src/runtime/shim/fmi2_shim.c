/*
 * fmi2_shim.c - the FMU binary of the bench's pythonfmu FMUs (Linux).
 *
 * fmu_src/builder/python_fmus.py compiles this file and puts it in the FMU as
 * binaries/linux64/<modelIdentifier>.so; pythonfmu's own binary goes next to it as
 * binaries/linux64/<modelIdentifier>_pythonfmu.so. The shim exports the FMI 2.0
 * co-simulation API and forwards every call to the pythonfmu binary, fixing what pythonfmu
 * 0.7.0 gets wrong for our hosts (the behaviour every FMU owes its host):
 *
 * - pythonfmu reports every Python exception as fmi2Fatal, although the Python instance is
 *   still alive and usable (the base class has already logged a message that names the
 *   parameter, package or output). The shim returns fmi2Error instead, for every call on a
 *   live instance, and logs pythonfmu's own "fatal" message with status fmi2Error too.
 *   fmi2Instantiate returning NULL stays NULL.
 * - pythonfmu calls the host's logger with category = NULL for its own messages; the shim's
 *   logger passes "logStatusError" etc. instead (and never a NULL instance name or message).
 * - The pythonfmu binary needs libpython's symbols from the host process. If it cannot be
 *   loaded, fmi2Instantiate logs the file and dlerror() through the host's logger and returns
 *   NULL instead of the host dying on an unresolved symbol.
 * - A NULL (or already freed) component, or NULL arrays for a non-empty value-reference list,
 *   get fmi2Error.
 * - pythonfmu's exception handler (handle_py_exception, behind every fmi2Fatal) drops one
 *   reference each to the Python instance, its class and its log queue, which it does not own;
 *   left alone, the second or third failed call frees them while in use and the host dies. The
 *   shim holds a reference of its own to each (given by the slave at construction, see "The
 *   link" below), so the wrapper's drop never frees them, and gives the wrapper its reference
 *   back after every fmi2Fatal: every error path, whatever raised (the slave's own checks, a
 *   KeyboardInterrupt, a failure inside pythonfmu's C++ before Python was reached). A failed
 *   fmi2Reset leaves pythonfmu's instance without a Python instance: the shim then refuses
 *   every call but fmi2FreeInstance, and fmi2FreeInstance leaves pythonfmu's part alone (a
 *   small leak, instead of the use-after-free its destructor would do).
 * - fmi2SetString checks every string before it reaches pythonfmu: a NULL pointer, or bytes
 *   that are not UTF-8 (pythonfmu's Py_BuildValue("s") fails on them and the call used to crash
 *   the host on its third try), get fmi2Error and a message naming the variable; nothing is set.
 *
 * - A host without a Python interpreter of its own (a C program that dlopens this file, with
 *   libpython preloaded: see sim_harness/cosim/hostenv.py) can load, step and free the FMU and then
 *   exit normally. See "Interpreter lifetime" below.
 *
 * The link. While pythonfmu constructs the Python slave (in fmi2Instantiate, and in fmi2Reset,
 * which makes pythonfmu construct a new slave) the slave calls sbw_shim_link() with an SbwLink
 * (fmu_src/runtime/fast_path.py): the objects to hold (see above), its variables' names by value
 * reference (for the shim's messages) and, unless the fast path is off, its mirror. The slave
 * finds this function in the shim that is already loaded (dlopen with RTLD_NOLOAD, dlsym, and
 * dlclose at once), so it never adds a reference to the shim's file: the host's dlclose
 * unloads it, and a host that extracts the FMU anew for every run does not accumulate copies.
 * The shim holds a reference to the link object, which owns the names and the mirror's memory.
 *
 * Fast path for Real and Boolean inputs and outputs. Every pythonfmu call costs microseconds
 * (a Python list per call, PyObject_CallMethod with a format string, the log buffer), most of a
 * small FMU's step. The Python slave (fmu_src/runtime/fast_path.py) therefore keeps a mirror of its
 * Real and Boolean inputs and outputs in plain memory (SbwMirror below) and hands it to the
 * shim in the link. While
 * the slave has set mirror->fast (after initialisation, until an error), fmi2GetReal and
 * fmi2GetBoolean of those inputs and outputs and fmi2SetReal and fmi2SetBoolean of those inputs
 * are served from the mirror without calling Python; a batch with any other reference goes to
 * pythonfmu as before. The slave reads its inputs from the mirror at each step (and before any
 * other call that looks at them) and writes its outputs there after each step; an error clears
 * mirror->fast, so every later call takes the checked path.
 *
 * The pythonfmu binary is opened once (RTLD_NOW | RTLD_LOCAL) on the first fmi2Instantiate
 * and closed when the shim itself is unloaded, so it lives exactly as long as it did when the
 * host loaded it directly. Each instance is a ShimInstance, which the host gets as its
 * fmi2Component; it is allocated with calloc, not the host's allocateMemory.
 *
 * Interpreter lifetime. Left alone, pythonfmu 0.7.0 initialises Python itself when the host
 * has not (on a worker thread owned by a global std::shared_ptr<PyState>) and finalises it
 * when that shared_ptr dies. The binary cannot be unloaded (it has STB_GNU_UNIQUE symbols, so
 * dlclose leaves it mapped), so that happens inside exit(), and goes wrong twice:
 *   1. exit() runs the C++ static destructor of the shared_ptr (registered with __cxa_atexit
 *      when the binary was loaded): ~PyState joins the worker thread, which calls
 *      Py_FinalizeEx. Extension modules imported later registered their own static
 *      destructors later, so those have already run. scipy's _uarray (loaded by scipy.stats,
 *      filterpy.common, filterpy.kalman) has dropped its reference to BackendNotImplementedError
 *      (a plain static py_ref) without clearing the pointer; its module free function drops it
 *      again during Py_FinalizeEx, and the type is freed while still referenced (SIGSEGV or
 *      heap corruption in the garbage collection of finalize_modules).
 *   2. Then _dl_fini runs the binary's ELF destructor finalizePythonInterpreter(), which
 *      assigns nullptr to the already destroyed shared_ptr: it decrements the use count in
 *      the freed 128-byte control block (valgrind: invalid read in finalizePythonInterpreter,
 *      block freed in __run_exit_handlers), corrupting the heap, and a later free() aborts
 *      (seen in the finaliser of numpy's bundled libgfortran: SIGABRT).
 * Whether a given run crashes depends on the heap layout; both are there every time.
 *
 * The shim therefore owns the interpreter when the host has none. Before loading pythonfmu's
 * binary it initialises Python with Py_InitializeEx(0) (the host's signal dispositions stay as
 * they are, e.g. SIGPIPE is not ignored; importing Python's signal module later still
 * installs its SIGINT handler), makes sys.stdout and sys.stderr line-buffered and releases the
 * GIL, so pythonfmu's PyState finds an initialised interpreter and never finalises it. The
 * shim deliberately never finalises it either: the interpreter lives until the process ends,
 * which the C API allows, and the host can instantiate the FMU again (numpy and scipy cannot
 * be imported into a second interpreter after Py_Finalize). Python-level atexit handlers
 * therefore do not run in such a host. And the shim calls pythonfmu's exported
 * finalizePythonInterpreter() itself before pythonfmu's static destructor runs: from an atexit
 * handler registered after the binary was loaded (so it runs first), or from the shim's own
 * destructor if the shim is unloaded before exit. The shared_ptr is then empty, and its
 * destructor and the ELF destructor do nothing. In a host that has its own Python (fmpy
 * in-process) the interpreter is the host's, as before; only the exit-time use-after-free (2)
 * is gone there.
 * Limitation: in a process without Python, the first fmi2Instantiate of one FMU must not run
 * concurrently with the first fmi2Instantiate of another (each shim has its own lock).
 *
 * Build: gcc -O2 -fPIC -shared -pthread -o X.so fmi2_shim.c -ldl
 */
#define _GNU_SOURCE
#include <dlfcn.h>
#include <limits.h>
#include <pthread.h>
#include <stdarg.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi2_types.h"

#ifndef SBW_MODEL_IDENTIFIER
#define SBW_MODEL_IDENTIFIER "" /* fmu_src/builder/python_fmus.py compiles the FMU's own in */
#endif
#ifndef SBW_GUID
#define SBW_GUID "" /* the FMU's GUID; "" (a test build of the shim alone): not checked */
#endif

#define SHIM_EXPORT __attribute__((visibility("default")))
#define SHIM_MAGIC 0x53425753u /* "SBWS": tells a live ShimInstance from garbage */
#define REAL_SUFFIX "_pythonfmu.so"

/* Every function of the pythonfmu binary the shim forwards to: X(name). */
#define SHIM_REAL_FUNCTIONS(X)                                                                 \
    X(fmi2Instantiate) X(fmi2FreeInstance) X(fmi2SetDebugLogging) X(fmi2SetupExperiment)       \
    X(fmi2EnterInitializationMode) X(fmi2ExitInitializationMode) X(fmi2Terminate)              \
    X(fmi2Reset) X(fmi2GetReal) X(fmi2GetInteger) X(fmi2GetBoolean) X(fmi2GetString)          \
    X(fmi2SetReal) X(fmi2SetInteger) X(fmi2SetBoolean) X(fmi2SetString) X(fmi2GetFMUstate)    \
    X(fmi2SetFMUstate) X(fmi2FreeFMUstate) X(fmi2SerializedFMUstateSize)                      \
    X(fmi2SerializeFMUstate) X(fmi2DeSerializeFMUstate) X(fmi2GetDirectionalDerivative)       \
    X(fmi2SetRealInputDerivatives) X(fmi2GetRealOutputDerivatives) X(fmi2DoStep)              \
    X(fmi2CancelStep) X(fmi2GetStatus) X(fmi2GetRealStatus) X(fmi2GetIntegerStatus)           \
    X(fmi2GetBooleanStatus) X(fmi2GetStringStatus)

typedef struct {
#define X(name) name##TYPE *name;
    SHIM_REAL_FUNCTIONS(X)
#undef X
} RealApi;

/* The slave's mirror of its Real and Boolean inputs and outputs (ctypes.Structure MirrorBlock
 * in fmu_src/runtime/fast_path.py: the same layout). Its memory belongs to the link object, which the
 * shim holds a reference to as long as it may read the mirror. */
#define MIRROR_MAGIC 0x4D574253u /* "SBWM" */
#define MIRROR_VERSION 2u
enum {
    MIRROR_NONE,
    MIRROR_REAL_INPUT,
    MIRROR_REAL_OUTPUT,
    MIRROR_BOOLEAN_INPUT,
    MIRROR_BOOLEAN_OUTPUT
};
typedef struct {
    uint32_t magic;
    uint32_t version;
    volatile int32_t fast; /* 1: serve get/set from here; 0: forward everything */
    uint32_t n;            /* value references 0 .. n-1 are described by kind */
    double *real;          /* the value of each mirrored Real, by value reference */
    uint8_t *kind;         /* per value reference: MIRROR_* */
    int32_t *boolean;      /* the value (0 or 1) of each mirrored Boolean, by value reference */
} SbwMirror;

/* What the slave hands the shim while it is constructed (ctypes.Structure LinkBlock in
 * fmu_src/runtime/fast_path.py: the same layout). The objects are PyObject pointers. */
#define LINK_MAGIC 0x4C574253u /* "SBWL" */
#define LINK_VERSION 1u
enum { GUARD_SLAVE, GUARD_CLASS, GUARD_QUEUE, GUARD_LINK, GUARDS };
#define GUARDS_DROPPED 3 /* the first three: what pythonfmu's exception handler drops */
typedef struct {
    uint32_t magic;
    uint32_t version;
    void *objects[GUARDS];    /* the slave, its class, its log queue, the link object */
    SbwMirror *mirror;        /* the fast path's mirror, or NULL */
    uint32_t n_names;         /* names[0 .. n_names-1] */
    const char *const *names; /* per value reference: the variable's name, or NULL */
} SbwLink;

typedef struct {
    unsigned magic;
    fmi2CallbackFunctions host;    /* the host's callbacks (a copy) */
    fmi2CallbackFunctions wrapped; /* given to pythonfmu: componentEnvironment = this struct */
    fmi2Component real;            /* pythonfmu's component; NULL during its fmi2Instantiate */
    char *instance_name;
    SbwMirror *mirror;             /* the slave's mirror, or NULL (no fast path) */
    void *guard[GUARDS];           /* references the shim holds (SbwLink.objects), or NULLs */
    uint32_t n_names;
    const char *const *names;      /* the link's names (owned by guard[GUARD_LINK]) */
    int broken;                    /* pythonfmu's instance is unusable (a failed fmi2Reset) */
} ShimInstance;

/* The instance whose slave pythonfmu is constructing on this thread (fmi2Instantiate,
 * fmi2Reset): sbw_shim_link() links it, once. */
static __thread ShimInstance *attaching;

/* libpython's reference counting and GIL functions, from the process (NULL without libpython:
 * then no slave can link, and there is nothing to hold). Set by python_api(). */
static struct {
    void (*incref)(void *);
    void (*decref)(void *);
    int (*ensure)(void);
    void (*release)(int);
} py;

static pthread_mutex_t load_lock = PTHREAD_MUTEX_INITIALIZER;
static void *real_library; /* handle of <name>_pythonfmu.so, once loaded */
static RealApi real;       /* its functions, set together with real_library */
/* pythonfmu's finalizePythonInterpreter(): drops its PyState (see the top of this file);
 * NULL once called, or if the binary does not export it. Read and cleared atomically (it is
 * called at exit, when another thread might hold load_lock). */
static void (*real_release)(void);
static int release_registered; /* release_pythonfmu_state is registered with atexit */

/* ---- logging ------------------------------------------------------------------------------ */

static const char *category_of(fmi2Status status) {
    switch (status) {
    case fmi2OK: return "logAll";
    case fmi2Warning: return "logStatusWarning";
    case fmi2Discard: return "logStatusDiscard";
    case fmi2Error: return "logStatusError";
    case fmi2Fatal: return "logStatusFatal";
    case fmi2Pending: return "logStatusPending";
    }
    return "logAll";
}

/* A live instance is never fatal to the host: see the top of this file. */
static fmi2Status downgrade(fmi2Status status) {
    return status == fmi2Fatal ? fmi2Error : status;
}

/* The logger pythonfmu gets. Its messages are already formatted (it passes no arguments), so
 * the message is handed on unchanged, as pythonfmu would have done. */
static void shim_logger(fmi2ComponentEnvironment env, fmi2String instanceName,
                        fmi2Status status, fmi2String category, fmi2String message, ...) {
    ShimInstance *s = env;
    if (s == NULL || s->host.logger == NULL) return;
    if (s->real != NULL) status = downgrade(status); /* NULL only inside fmi2Instantiate */
    s->host.logger(s->host.componentEnvironment,
                   instanceName != NULL ? instanceName : s->instance_name, status,
                   category != NULL ? category : category_of(status),
                   message != NULL ? message : "");
}

/* The shim's own messages (printf-style here, passed on formatted). */
__attribute__((format(printf, 3, 4))) static void shim_log(const ShimInstance *s,
                                                           fmi2Status status,
                                                           const char *format, ...) {
    char text[2 * PATH_MAX + 256];
    va_list args;
    if (s == NULL || s->host.logger == NULL) return;
    va_start(args, format);
    vsnprintf(text, sizeof text, format, args);
    va_end(args);
    s->host.logger(s->host.componentEnvironment, s->instance_name, status, category_of(status),
                   text);
}

static void shim_step_finished(fmi2ComponentEnvironment env, fmi2Status status) {
    ShimInstance *s = env;
    if (s != NULL && s->host.stepFinished != NULL)
        s->host.stepFinished(s->host.componentEnvironment, downgrade(status));
}

static void *shim_calloc(size_t nobj, size_t size) { return calloc(nobj, size); }
static void shim_free(void *obj) { free(obj); }

/* ---- loading the pythonfmu binary ------------------------------------------------------------ */

/* <dir>/<name>_pythonfmu.so from this file's own path <dir>/<name>.so; 0 if it cannot. */
static int real_library_path(char *path, size_t size) {
    Dl_info info;
    size_t len;
    if (dladdr((void *)&real_library_path, &info) == 0 || info.dli_fname == NULL) return 0;
    len = strlen(info.dli_fname);
    if (len > 3 && strcmp(info.dli_fname + len - 3, ".so") == 0) len -= 3;
    if (len + sizeof REAL_SUFFIX > size) return 0;
    memcpy(path, info.dli_fname, len);
    memcpy(path + len, REAL_SUFFIX, sizeof REAL_SUFFIX);
    return 1;
}

/* ---- the Python interpreter (see "Interpreter lifetime" at the top of this file) ----------- */

/* Run in the new interpreter: print() output must not wait for a Py_Finalize that never comes. */
#define LINE_BUFFERED_STDIO                                                                    \
    "import sys\n"                                                                             \
    "for _stream in (sys.stdout, sys.stderr):\n"                                               \
    "    if _stream is not None and hasattr(_stream, 'reconfigure'):\n"                        \
    "        _stream.reconfigure(line_buffering=True)\n"                                       \
    "del sys, _stream\n"

/* Initialise Python if the process has libpython but no interpreter yet, and release the GIL.
 * Returns 0 (after logging why) only if that was needed and failed. Without libpython in the
 * process it does nothing: loading the pythonfmu binary then fails with a readable message. */
static int ensure_interpreter(const ShimInstance *s, int verbose) {
    int (*is_initialized)(void);
    void (*initialize_ex)(int);
    int (*run_simple_string)(const char *);
    void *(*save_thread)(void);
    Dl_info info;

    *(void **)&is_initialized = dlsym(RTLD_DEFAULT, "Py_IsInitialized");
    if (is_initialized == NULL || is_initialized()) return 1; /* no libpython, or the host's */
    *(void **)&initialize_ex = dlsym(RTLD_DEFAULT, "Py_InitializeEx");
    *(void **)&run_simple_string = dlsym(RTLD_DEFAULT, "PyRun_SimpleString");
    *(void **)&save_thread = dlsym(RTLD_DEFAULT, "PyEval_SaveThread");
    if (initialize_ex == NULL || run_simple_string == NULL || save_thread == NULL) {
        shim_log(s, fmi2Error, "FMU shim: the libpython in this process lacks Py_InitializeEx, "
                               "PyRun_SimpleString or PyEval_SaveThread");
        return 0;
    }
    if (dladdr((void *)is_initialized, &info) == 0 || info.dli_fname == NULL)
        info.dli_fname = "?";
    if (verbose)
        shim_log(s, fmi2OK,
                 "FMU shim: the host has no Python interpreter: initialising the one of %s "
                 "(PYTHONHOME=%s); it stays alive until the process exits",
                 info.dli_fname,
                 getenv("PYTHONHOME") != NULL ? getenv("PYTHONHOME") : "(unset)");
    initialize_ex(0); /* 0: do not install Python's signal handlers (nor ignore SIGPIPE) */
    if (run_simple_string(LINE_BUFFERED_STDIO) != 0)
        shim_log(s, fmi2Warning, "FMU shim: could not make Python's stdout line-buffered");
    save_thread(); /* release the GIL: pythonfmu takes it with PyGILState_Ensure per call */
    return 1;
}

/* Empty pythonfmu's shared_ptr<PyState> while it is still alive (at most once). */
static void release_pythonfmu_state(void) {
    void (*release)(void) = __atomic_exchange_n(&real_release, NULL, __ATOMIC_ACQ_REL);
    if (release != NULL) release();
}

/* Load the pythonfmu binary once per process; on failure log why (for s's host) and return 0.
 * verbose: the host's loggingOn (for the shim's fmi2OK message). */
static int load_real_library(const ShimInstance *s, int verbose) {
    char path[PATH_MAX];
    void *handle;
    RealApi api;
    int ok = 0;

    pthread_mutex_lock(&load_lock);
    if (real_library != NULL) {
        ok = 1;
        goto done;
    }
    if (!ensure_interpreter(s, verbose)) goto done;
    if (!real_library_path(path, sizeof path)) {
        shim_log(s, fmi2Error, "FMU shim: cannot find its own file name to locate the pythonfmu "
                               "binary (*" REAL_SUFFIX ")");
        goto done;
    }
    dlerror();
    handle = dlopen(path, RTLD_NOW | RTLD_LOCAL);
    if (handle == NULL) {
        const char *why = dlerror();
        shim_log(s, fmi2Error,
                 "FMU shim: cannot load the pythonfmu binary %s: %s (it needs libpython3 "
                 "loaded in the host process)",
                 path, why != NULL ? why : "unknown error");
        goto done;
    }
#define X(name)                                                                                \
    *(void **)&api.name = dlsym(handle, #name);                                                \
    if (api.name == NULL) {                                                                    \
        shim_log(s, fmi2Error, "FMU shim: %s does not export %s", path, #name);                \
        dlclose(handle);                                                                       \
        goto done;                                                                             \
    }
    SHIM_REAL_FUNCTIONS(X)
#undef X
    real = api;
    real_library = handle;
    /* Registered after dlopen ran the binary's static constructors, so it runs before the
     * shared_ptr's static destructor at exit (atexit handlers run in reverse order). */
    {
        void (*release)(void);
        *(void **)&release = dlsym(handle, "finalizePythonInterpreter");
        __atomic_store_n(&real_release, release, __ATOMIC_RELEASE);
    }
    if (real_release != NULL && !release_registered) {
        if (atexit(release_pythonfmu_state) == 0)
            release_registered = 1;
        else
            shim_log(s, fmi2Warning, "FMU shim: atexit failed: the process may crash at exit");
    }
    ok = 1;
done:
    pthread_mutex_unlock(&load_lock);
    return ok;
}

/* Unloading the shim (dlclose, or exit): drop pythonfmu's PyState first, while its binary is
 * certainly mapped (this shim's atexit handler runs later when the shim is dlclosed). */
__attribute__((destructor)) static void unload_real_library(void) {
    release_pythonfmu_state();
    if (real_library != NULL) dlclose(real_library);
    real_library = NULL;
}

/* ---- the references the shim holds (see the top of this file) ------------------------------ */

/* Resolve libpython's functions once; 0 if the process has no libpython. */
static int python_api(void) {
    static int resolved; /* 1: all found; -1: not */
    int state = __atomic_load_n(&resolved, __ATOMIC_ACQUIRE);
    if (state == 0) {
        void *incref = dlsym(RTLD_DEFAULT, "Py_IncRef"), *decref = dlsym(RTLD_DEFAULT, "Py_DecRef");
        void *ensure = dlsym(RTLD_DEFAULT, "PyGILState_Ensure");
        void *release = dlsym(RTLD_DEFAULT, "PyGILState_Release");
        pthread_mutex_lock(&load_lock);
        if (incref != NULL && decref != NULL && ensure != NULL && release != NULL) {
            *(void **)&py.incref = incref, *(void **)&py.decref = decref;
            *(void **)&py.ensure = ensure, *(void **)&py.release = release;
            state = 1;
        } else {
            state = -1;
        }
        __atomic_store_n(&resolved, state, __ATOMIC_RELEASE);
        pthread_mutex_unlock(&load_lock);
    }
    return state == 1;
}

/* Add (delta 1) or drop (delta -1) one reference to each of the first n objects of `objects`
 * (NULLs skipped), under the GIL. */
static void references(void *const objects[], int n, int delta) {
    int any = 0;
    for (int i = 0; i < n; i++) any |= objects[i] != NULL;
    if (!any || !python_api()) return;
    int gil = py.ensure();
    for (int i = 0; i < n; i++)
        if (objects[i] != NULL) (delta > 0 ? py.incref : py.decref)(objects[i]);
    py.release(gil);
}

/* Drop the references the instance holds, and forget the link's pointers. */
static void unlink_instance(ShimInstance *s) {
    void *held[GUARDS];
    memcpy(held, s->guard, sizeof held);
    memset(s->guard, 0, sizeof s->guard);
    s->mirror = NULL, s->names = NULL, s->n_names = 0;
    references(held, GUARDS, -1);
}

/* A forwarded call's status for the host. pythonfmu returns fmi2Fatal exactly when its
 * exception handler ran, which dropped a reference each to the slave, its class and its log
 * queue: give them back (the shim's own reference kept them alive meanwhile). */
static fmi2Status settle(ShimInstance *s, fmi2Status status) {
    if (status == fmi2Fatal) references(s->guard, GUARDS_DROPPED, 1);
    return downgrade(status);
}

/* "'name' (value reference N)", or "value reference N" without a name, into `text`. */
static const char *variable(const ShimInstance *s, fmi2ValueReference vr, char *text,
                            size_t size) {
    if (vr < s->n_names && s->names[vr] != NULL)
        snprintf(text, size, "'%s' (value reference %u)", s->names[vr], (unsigned)vr);
    else
        snprintf(text, size, "value reference %u", (unsigned)vr);
    return text;
}

/* ---- live handles ------------------------------------------------------------------------------ */

/* The instances this library made and the FMU states each holds, by address, so that a handle
 * the host freed already (a second fmi2FreeInstance, a freed FMU state set or freed again) is
 * refused before any of its memory is read: pythonfmu would read it or free it twice, and the
 * host would die. An address malloc hands out again counts as the new handle. */
typedef struct {
    const void *handle;
    const ShimInstance *owner; /* NULL for an instance; the instance for its FMU states */
} LiveHandle;

static pthread_mutex_t live_lock = PTHREAD_MUTEX_INITIALIZER;
static LiveHandle *live_handles;
static size_t n_live, live_capacity;

/* Record a handle; 0 if memory ran out. */
static int live_add(const void *handle, const ShimInstance *owner) {
    int ok = 1;
    pthread_mutex_lock(&live_lock);
    if (n_live == live_capacity) {
        size_t capacity = live_capacity > 0 ? 2 * live_capacity : 16;
        LiveHandle *grown = realloc(live_handles, capacity * sizeof *grown);
        if (grown == NULL) {
            ok = 0;
        } else {
            live_handles = grown;
            live_capacity = capacity;
        }
    }
    if (ok) {
        live_handles[n_live].handle = handle;
        live_handles[n_live].owner = owner;
        n_live++;
    }
    pthread_mutex_unlock(&live_lock);
    return ok;
}

/* Whether `handle` is live with this owner; with `forget`, it is no longer (1 if it was). */
static int live_find(const void *handle, const ShimInstance *owner, int forget) {
    int found = 0;
    pthread_mutex_lock(&live_lock);
    for (size_t i = 0; i < n_live; i++) {
        if (live_handles[i].handle == handle && live_handles[i].owner == owner) {
            found = 1;
            if (forget) live_handles[i] = live_handles[--n_live];
            break;
        }
    }
    pthread_mutex_unlock(&live_lock);
    return found;
}

/* Forget the FMU states of a freed instance (pythonfmu's PyStates of it stay allocated). */
static void live_forget_owned(const ShimInstance *owner) {
    pthread_mutex_lock(&live_lock);
    for (size_t i = 0; i < n_live;) {
        if (live_handles[i].owner == owner)
            live_handles[i] = live_handles[--n_live];
        else
            i++;
    }
    pthread_mutex_unlock(&live_lock);
}

/* An FMU state of the instance `s` (with `forget`, no longer one), or NULL after logging why
 * not. */
static fmi2FMUstate live_state(ShimInstance *s, fmi2FMUstate state, const char *function,
                               int forget) {
    if (live_find(state, s, forget)) return state;
    shim_log(s, fmi2Error, "%s: not a live FMU state of this instance (freed already, never one, "
             "or another instance's)", function);
    return NULL;
}

/* ---- forwarding -------------------------------------------------------------------------------- */

static ShimInstance *live(fmi2Component c) {
    ShimInstance *s = c;
    if (s == NULL || !live_find(s, NULL, 0)) return NULL; /* freed already, or never ours */
    return s->magic == SHIM_MAGIC && s->real != NULL ? s : NULL;
}

/* A live instance whose pythonfmu part can take calls; NULL (after saying why, if it is a
 * broken instance) if not. */
static ShimInstance *usable(fmi2Component c, const char *function) {
    ShimInstance *s = live(c);
    if (s != NULL && s->broken) {
        shim_log(s, fmi2Error, "%s: refused: an earlier fmi2Reset failed (pythonfmu could not "
                 "construct a new instance); only fmi2FreeInstance is possible", function);
        return NULL;
    }
    return s;
}

/* Forward to pythonfmu's `name` with the real component and the given arguments. */
#define FORWARD(name, ...)                                                                     \
    do {                                                                                       \
        ShimInstance *inst_ = usable(c, #name);                                                \
        if (inst_ == NULL) return fmi2Error;                                                   \
        return settle(inst_, real.name(inst_->real, __VA_ARGS__));                             \
    } while (0)

#define FORWARD0(name)                                                                         \
    do {                                                                                       \
        ShimInstance *inst_ = usable(c, #name);                                                \
        if (inst_ == NULL) return fmi2Error;                                                   \
        return settle(inst_, real.name(inst_->real));                                          \
    } while (0)

/* Get/set of n values: NULL arrays for n > 0 are an error, not a crash. */
#define FORWARD_VALUES(name)                                                                   \
    do {                                                                                       \
        if (nvr > 0 && (vr == NULL || value == NULL)) return fmi2Error;                        \
        FORWARD(name, vr, nvr, value);                                                         \
    } while (0)

/* ---- the FMI 2.0 API ------------------------------------------------------------------------- */

SHIM_EXPORT const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }

SHIM_EXPORT const char *fmi2GetVersion(void) { return fmi2Version; }

SHIM_EXPORT fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType,
                                          fmi2String fmuGUID, fmi2String fmuResourceLocation,
                                          const fmi2CallbackFunctions *functions,
                                          fmi2Boolean visible, fmi2Boolean loggingOn) {
    ShimInstance *s = calloc(1, sizeof *s);
    if (s == NULL) return NULL;
    if (functions != NULL) memcpy(&s->host, functions, sizeof s->host);
    s->instance_name = strdup(instanceName != NULL ? instanceName : "");
    if (s->instance_name == NULL) goto fail;
    if (fmuGUID == NULL || fmuResourceLocation == NULL) {
        shim_log(s, fmi2Error, "fmi2Instantiate: fmuGUID and fmuResourceLocation must not be NULL");
        goto fail;
    }
    if (SBW_GUID[0] != '\0' && strcmp(fmuGUID, SBW_GUID) != 0) {
        shim_log(s, fmi2Error,
                 "fmi2Instantiate: the GUID %s is not this FMU's (%s): the modelDescription.xml "
                 "the host read and the binary are not from the same build",
                 fmuGUID, SBW_GUID);
        goto fail;
    }
    if (!load_real_library(s, loggingOn)) goto fail;
    {
        const fmi2CallbackFunctions wrapped = {
            shim_logger,
            s->host.allocateMemory != NULL ? s->host.allocateMemory : shim_calloc,
            s->host.freeMemory != NULL ? s->host.freeMemory : shim_free,
            s->host.stepFinished != NULL ? shim_step_finished : NULL,
            s,
        };
        memcpy(&s->wrapped, &wrapped, sizeof wrapped);
    }
    s->magic = SHIM_MAGIC;
    /* pythonfmu keeps the pointer to s->wrapped, which lives until fmi2FreeInstance. */
    attaching = s;
    s->real = real.fmi2Instantiate(s->instance_name, fmuType, fmuGUID, fmuResourceLocation,
                                   &s->wrapped, visible, loggingOn);
    attaching = NULL;
    if (s->real == NULL) goto fail;
    if (!live_add(s, NULL)) {
        shim_log(s, fmi2Error, "fmi2Instantiate: out of memory");
        real.fmi2FreeInstance(s->real);
        goto fail;
    }
    return s;
fail:
    unlink_instance(s); /* a slave that linked and then failed: pythonfmu holds nothing of it */
    s->magic = 0;
    free(s->instance_name);
    free(s);
    return NULL;
}

SHIM_EXPORT void fmi2FreeInstance(fmi2Component c) {
    ShimInstance *s = live(c);
    if (s == NULL) return; /* a second free, or not an instance: nothing is touched */
    live_find(s, NULL, 1);
    live_forget_owned(s);
    s->mirror = NULL;
    if (!s->broken) {
        real.fmi2FreeInstance(s->real); /* pythonfmu drops its references to the slave */
        unlink_instance(s);             /* then the shim: the slave and its mirror go */
    } /* else pythonfmu's part and what it points to stay allocated: see the top of this file */
    s->magic = 0;
    s->real = NULL;
    free(s->instance_name);
    free(s);
}

SHIM_EXPORT fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean loggingOn,
                                           size_t nCategories, const fmi2String categories[]) {
    if (nCategories > 0 && categories == NULL) return fmi2Error;
    FORWARD(fmi2SetDebugLogging, loggingOn, nCategories, categories);
}

SHIM_EXPORT fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean toleranceDefined,
                                           fmi2Real tolerance, fmi2Real startTime,
                                           fmi2Boolean stopTimeDefined, fmi2Real stopTime) {
    FORWARD(fmi2SetupExperiment, toleranceDefined, tolerance, startTime, stopTimeDefined,
            stopTime);
}

SHIM_EXPORT fmi2Status fmi2EnterInitializationMode(fmi2Component c) {
    FORWARD0(fmi2EnterInitializationMode);
}

SHIM_EXPORT fmi2Status fmi2ExitInitializationMode(fmi2Component c) {
    FORWARD0(fmi2ExitInitializationMode);
}

SHIM_EXPORT fmi2Status fmi2Terminate(fmi2Component c) { FORWARD0(fmi2Terminate); }

SHIM_EXPORT fmi2Status fmi2Reset(fmi2Component c) {
    void *previous[GUARDS];
    ShimInstance *s = usable(c, "fmi2Reset");
    if (s == NULL) return fmi2Error;
    /* pythonfmu 0.7.0 drops the slave and constructs a new one, which links anew; the old
     * slave's references are dropped once that is done */
    memcpy(previous, s->guard, sizeof previous);
    memset(s->guard, 0, sizeof s->guard);
    s->mirror = NULL, s->names = NULL, s->n_names = 0;
    attaching = s;
    fmi2Status status = real.fmi2Reset(s->real);
    attaching = NULL;
    if (status == fmi2Fatal) {
        /* pythonfmu's instance now has no Python instance (and its handler dropped references
         * it had given up already): keep every reference, refuse every call */
        s->broken = 1;
        return fmi2Error;
    }
    references(previous, GUARDS, -1);
    return downgrade(status);
}

/* Called by the Python slave (through ctypes) while it is constructed: 1 if the link is taken
 * (the shim holds its objects from now on), 0 if not (no instance being constructed on this
 * thread, linked already, no libpython, or not a link). */
SHIM_EXPORT int sbw_shim_link(const SbwLink *link) {
    ShimInstance *s = attaching;
    const SbwMirror *mirror;
    if (s == NULL || link == NULL || link->magic != LINK_MAGIC || link->version != LINK_VERSION ||
        (link->n_names > 0 && link->names == NULL) || !python_api())
        return 0;
    for (int i = 0; i < GUARDS; i++)
        if (link->objects[i] == NULL) return 0;
    mirror = link->mirror;
    if (mirror != NULL &&
        (mirror->magic != MIRROR_MAGIC || mirror->version != MIRROR_VERSION ||
         (mirror->n > 0 &&
          (mirror->real == NULL || mirror->kind == NULL || mirror->boolean == NULL))))
        return 0;
    memcpy(s->guard, link->objects, sizeof s->guard);
    references(s->guard, GUARDS, 1);
    s->mirror = link->mirror;
    s->names = link->names, s->n_names = link->n_names;
    attaching = NULL; /* once per construction */
    return 1;
}

/* Whether every reference of the batch is an input (of kind `input`) or, unless `set`, an
 * output (of kind `output`) in the mirror, and the mirror is on. */
static int mirrored(const ShimInstance *s, const fmi2ValueReference vr[], size_t nvr, int set,
                    int input, int output) {
    const SbwMirror *m = s->mirror;
    if (m == NULL || !m->fast || nvr == 0 || vr == NULL) return 0;
    for (size_t i = 0; i < nvr; i++) {
        if (vr[i] >= m->n) return 0;
        int kind = m->kind[vr[i]];
        if (kind != input && (set || kind != output)) return 0;
    }
    return 1;
}

SHIM_EXPORT fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                   fmi2Real value[]) {
    ShimInstance *s = live(c);
    if (s != NULL && value != NULL &&
        mirrored(s, vr, nvr, 0, MIRROR_REAL_INPUT, MIRROR_REAL_OUTPUT)) {
        const double *real_values = s->mirror->real;
        for (size_t i = 0; i < nvr; i++) value[i] = real_values[vr[i]];
        return fmi2OK;
    }
    FORWARD_VALUES(fmi2GetReal);
}

SHIM_EXPORT fmi2Status fmi2GetInteger(fmi2Component c, const fmi2ValueReference vr[],
                                      size_t nvr, fmi2Integer value[]) {
    FORWARD_VALUES(fmi2GetInteger);
}

SHIM_EXPORT fmi2Status fmi2GetBoolean(fmi2Component c, const fmi2ValueReference vr[],
                                      size_t nvr, fmi2Boolean value[]) {
    ShimInstance *s = live(c);
    if (s != NULL && value != NULL &&
        mirrored(s, vr, nvr, 0, MIRROR_BOOLEAN_INPUT, MIRROR_BOOLEAN_OUTPUT)) {
        const int32_t *boolean_values = s->mirror->boolean;
        for (size_t i = 0; i < nvr; i++) value[i] = boolean_values[vr[i]];
        return fmi2OK;
    }
    FORWARD_VALUES(fmi2GetBoolean);
}

SHIM_EXPORT fmi2Status fmi2GetString(fmi2Component c, const fmi2ValueReference vr[],
                                     size_t nvr, fmi2String value[]) {
    FORWARD_VALUES(fmi2GetString);
}

SHIM_EXPORT fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                   const fmi2Real value[]) {
    ShimInstance *s = live(c);
    if (s != NULL && value != NULL &&
        mirrored(s, vr, nvr, 1, MIRROR_REAL_INPUT, MIRROR_REAL_OUTPUT)) {
        double *real_values = s->mirror->real;
        for (size_t i = 0; i < nvr; i++) real_values[vr[i]] = value[i];
        return fmi2OK;
    }
    FORWARD_VALUES(fmi2SetReal);
}

SHIM_EXPORT fmi2Status fmi2SetInteger(fmi2Component c, const fmi2ValueReference vr[],
                                      size_t nvr, const fmi2Integer value[]) {
    FORWARD_VALUES(fmi2SetInteger);
}

SHIM_EXPORT fmi2Status fmi2SetBoolean(fmi2Component c, const fmi2ValueReference vr[],
                                      size_t nvr, const fmi2Boolean value[]) {
    ShimInstance *s = live(c);
    if (s != NULL && value != NULL &&
        mirrored(s, vr, nvr, 1, MIRROR_BOOLEAN_INPUT, MIRROR_BOOLEAN_OUTPUT)) {
        int32_t *boolean_values = s->mirror->boolean;
        for (size_t i = 0; i < nvr; i++) boolean_values[vr[i]] = value[i] != fmi2False;
        return fmi2OK;
    }
    FORWARD_VALUES(fmi2SetBoolean);
}

/* The length of the UTF-8 sequence at p (1 to 4 bytes), or 0 if there is none: the strict
 * rules of RFC 3629, those of Python's decoder (no overlong forms, no surrogates, nothing above
 * U+10FFFF). */
static int utf8_sequence(const unsigned char *p) {
    unsigned char b = p[0];
    int n;
    unsigned char low = 0x80, high = 0xBF; /* the range of the second byte */
    if (b < 0x80) return 1;
    if (b >= 0xC2 && b <= 0xDF) n = 2;
    else if (b >= 0xE0 && b <= 0xEF) n = 3, low = b == 0xE0 ? 0xA0 : 0x80, high = b == 0xED ? 0x9F : 0xBF;
    else if (b >= 0xF0 && b <= 0xF4) n = 4, low = b == 0xF0 ? 0x90 : 0x80, high = b == 0xF4 ? 0x8F : 0xBF;
    else return 0;
    if (p[1] < low || p[1] > high) return 0;
    for (int i = 2; i < n; i++)
        if (p[i] < 0x80 || p[i] > 0xBF) return 0; /* the terminating NUL stops here too */
    return n;
}

/* The offset of the first byte of `text` that does not start a UTF-8 sequence, or -1. */
static long long utf8_error(const char *text) {
    const unsigned char *p = (const unsigned char *)text;
    for (size_t i = 0; p[i] != 0;) {
        int n = utf8_sequence(p + i);
        if (n == 0) return (long long)i;
        i += (size_t)n;
    }
    return -1;
}

SHIM_EXPORT fmi2Status fmi2SetString(fmi2Component c, const fmi2ValueReference vr[],
                                     size_t nvr, const fmi2String value[]) {
    /* pythonfmu turns each string into a Python str with Py_BuildValue("s"): NULL would become
     * None, bytes that are not UTF-8 a failure inside pythonfmu. Refuse both, all or nothing. */
    ShimInstance *s = live(c);
    char name[320];
    if (s != NULL && vr != NULL && value != NULL) {
        for (size_t i = 0; i < nvr; i++) {
            long long at;
            if (value[i] == NULL) {
                shim_log(s, fmi2Error, "fmi2SetString: the value for %s is NULL, not a string; "
                         "nothing was set", variable(s, vr[i], name, sizeof name));
                return fmi2Error;
            }
            at = utf8_error(value[i]);
            if (at >= 0) {
                shim_log(s, fmi2Error, "fmi2SetString: the value for %s is not UTF-8 text "
                         "(byte 0x%02x at offset %lld does not start a valid UTF-8 sequence); "
                         "nothing was set", variable(s, vr[i], name, sizeof name),
                         (unsigned)(unsigned char)value[i][at], at);
                return fmi2Error;
            }
        }
    }
    FORWARD_VALUES(fmi2SetString);
}

SHIM_EXPORT fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *FMUstate) {
    ShimInstance *s = usable(c, "fmi2GetFMUstate");
    fmi2Status status;
    if (s == NULL || FMUstate == NULL) return fmi2Error;
    if (*FMUstate != NULL && live_find(*FMUstate, s, 1)) {
        /* an earlier state to be overwritten: pythonfmu would make a new one and leak it */
        fmi2FMUstate old = *FMUstate;
        real.fmi2FreeFMUstate(s->real, &old);
    }
    *FMUstate = NULL; /* (a freed or foreign one: a new state, as for NULL) */
    status = settle(s, real.fmi2GetFMUstate(s->real, FMUstate));
    if (status <= fmi2Warning && *FMUstate != NULL && !live_add(*FMUstate, s)) {
        real.fmi2FreeFMUstate(s->real, FMUstate);
        *FMUstate = NULL;
        shim_log(s, fmi2Error, "fmi2GetFMUstate: out of memory");
        return fmi2Error;
    }
    return status;
}

SHIM_EXPORT fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate FMUstate) {
    ShimInstance *s = usable(c, "fmi2SetFMUstate");
    if (s == NULL || FMUstate == NULL) return fmi2Error;
    if (live_state(s, FMUstate, "fmi2SetFMUstate", 0) == NULL) return fmi2Error;
    return settle(s, real.fmi2SetFMUstate(s->real, FMUstate));
}

SHIM_EXPORT fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *FMUstate) {
    ShimInstance *s = usable(c, "fmi2FreeFMUstate");
    if (s == NULL || FMUstate == NULL) return fmi2Error;
    if (*FMUstate == NULL) return fmi2OK; /* nothing to free */
    if (live_state(s, *FMUstate, "fmi2FreeFMUstate", 1) == NULL) return fmi2Error;
    return settle(s, real.fmi2FreeFMUstate(s->real, FMUstate));
}

SHIM_EXPORT fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate FMUstate,
                                                  size_t *size) {
    ShimInstance *s = usable(c, "fmi2SerializedFMUstateSize");
    if (s == NULL || FMUstate == NULL || size == NULL) return fmi2Error;
    if (live_state(s, FMUstate, "fmi2SerializedFMUstateSize", 0) == NULL) return fmi2Error;
    return settle(s, real.fmi2SerializedFMUstateSize(s->real, FMUstate, size));
}

SHIM_EXPORT fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate FMUstate,
                                             fmi2Byte serializedState[], size_t size) {
    ShimInstance *s = usable(c, "fmi2SerializeFMUstate");
    if (s == NULL || FMUstate == NULL || (size > 0 && serializedState == NULL)) return fmi2Error;
    if (live_state(s, FMUstate, "fmi2SerializeFMUstate", 0) == NULL) return fmi2Error;
    return settle(s, real.fmi2SerializeFMUstate(s->real, FMUstate, serializedState, size));
}

/* ---- serialized FMU states ------------------------------------------------------------------
 * The header of fmu_src/runtime/fmu_state.py's format, checked here before the bytes reach Python, so
 * that a foreign, truncated or corrupted state is refused by fmi2DeSerializeFMUstate itself
 * with a message (pythonfmu's wrapper calls the Python side on the class, which cannot log):
 *   magic "SBWSTATE" | uint32 version | uint32 model length | uint32 GUID length |
 *   uint64 payload length | uint32 CRC-32 of the payload | model | GUID | payload. */
#define STATE_MAGIC "SBWSTATE"
#define STATE_VERSION 1u
#define STATE_HEADER 32u
#define STATE_MAX_NAME 256u
#define STATE_MAX_PAYLOAD (1ull << 30)

static uint64_t le(const unsigned char *p, int n) {
    uint64_t v = 0;
    for (int i = n - 1; i >= 0; i--) v = (v << 8) | p[i];
    return v;
}

static uint32_t crc32_of(const unsigned char *p, size_t n) { /* zlib's CRC-32 */
    uint32_t crc = 0xFFFFFFFFu;
    for (size_t i = 0; i < n; i++) {
        crc ^= p[i];
        for (int k = 0; k < 8; k++) crc = (crc >> 1) ^ (0xEDB88320u & (0u - (crc & 1u)));
    }
    return ~crc;
}

/* NULL if `b` is a whole state of this FMU; else why not (written into `why`). */
static const char *state_problem(const unsigned char *b, size_t n, char *why, size_t size) {
    uint64_t n_model, n_guid, n_payload, total;
    uint32_t crc;
    if (n < 8 || memcmp(b, STATE_MAGIC, 8) != 0)
        return "not a serialized FMU state of this project (no SBWSTATE magic)";
    if (n < STATE_HEADER) {
        snprintf(why, size, "truncated: %zu bytes, the header alone has %u", n, STATE_HEADER);
        return why;
    }
    if (le(b + 8, 4) != STATE_VERSION) {
        snprintf(why, size, "state format version %u; this FMU reads version %u",
                 (unsigned)le(b + 8, 4), STATE_VERSION);
        return why;
    }
    n_model = le(b + 12, 4), n_guid = le(b + 16, 4), n_payload = le(b + 20, 8);
    if (n_model > STATE_MAX_NAME || n_guid > STATE_MAX_NAME || n_payload > STATE_MAX_PAYLOAD)
        return "corrupted header: a length is out of range";
    total = STATE_HEADER + n_model + n_guid + n_payload;
    if (n < total) {
        snprintf(why, size, "truncated: %zu of %llu bytes", n, (unsigned long long)total);
        return why;
    }
    if (n > total) {
        snprintf(why, size, "%llu bytes after the end of the state",
                 (unsigned long long)(n - total));
        return why;
    }
    if (SBW_MODEL_IDENTIFIER[0] != '\0' &&
        (n_model != strlen(SBW_MODEL_IDENTIFIER) ||
         memcmp(b + STATE_HEADER, SBW_MODEL_IDENTIFIER, n_model) != 0)) {
        snprintf(why, size, "a state of model '%.*s', not of '%s'", (int)n_model,
                 (const char *)b + STATE_HEADER, SBW_MODEL_IDENTIFIER);
        return why;
    }
    if (SBW_GUID[0] != '\0' && (n_guid != strlen(SBW_GUID) ||
                                memcmp(b + STATE_HEADER + n_model, SBW_GUID, n_guid) != 0)) {
        snprintf(why, size, "a state with GUID %.*s, but this FMU's GUID is %s (another build "
                 "of the model)", (int)n_guid, (const char *)b + STATE_HEADER + n_model, SBW_GUID);
        return why;
    }
    crc = crc32_of(b + total - n_payload, (size_t)n_payload);
    if (crc != (uint32_t)le(b + 28, 4)) {
        snprintf(why, size, "corrupted: the payload's CRC-32 is 0x%08x, the header says 0x%08x",
                 crc, (unsigned)le(b + 28, 4));
        return why;
    }
    return NULL;
}

SHIM_EXPORT fmi2Status fmi2DeSerializeFMUstate(fmi2Component c,
                                               const fmi2Byte serializedState[], size_t size,
                                               fmi2FMUstate *FMUstate) {
    char why[512];
    const char *problem;
    ShimInstance *s = usable(c, "fmi2DeSerializeFMUstate");
    if (s == NULL || FMUstate == NULL || (size > 0 && serializedState == NULL)) return fmi2Error;
    problem = state_problem((const unsigned char *)serializedState, size, why, sizeof why);
    if (problem != NULL) {
        shim_log(s, fmi2Error, "fmi2DeSerializeFMUstate: refused %zu bytes: %s", size, problem);
        return fmi2Error;
    }
    {
        fmi2Status status =
            settle(s, real.fmi2DeSerializeFMUstate(s->real, serializedState, size, FMUstate));
        if (status <= fmi2Warning && *FMUstate != NULL && !live_add(*FMUstate, s)) {
            real.fmi2FreeFMUstate(s->real, FMUstate);
            *FMUstate = NULL;
            shim_log(s, fmi2Error, "fmi2DeSerializeFMUstate: out of memory");
            return fmi2Error;
        }
        return status;
    }
}

SHIM_EXPORT fmi2Status fmi2GetDirectionalDerivative(fmi2Component c,
                                                    const fmi2ValueReference vUnknown_ref[],
                                                    size_t nUnknown,
                                                    const fmi2ValueReference vKnown_ref[],
                                                    size_t nKnown, const fmi2Real dvKnown[],
                                                    fmi2Real dvUnknown[]) {
    FORWARD(fmi2GetDirectionalDerivative, vUnknown_ref, nUnknown, vKnown_ref, nKnown, dvKnown,
            dvUnknown);
}

SHIM_EXPORT fmi2Status fmi2SetRealInputDerivatives(fmi2Component c,
                                                   const fmi2ValueReference vr[], size_t nvr,
                                                   const fmi2Integer order[],
                                                   const fmi2Real value[]) {
    FORWARD(fmi2SetRealInputDerivatives, vr, nvr, order, value);
}

SHIM_EXPORT fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c,
                                                    const fmi2ValueReference vr[], size_t nvr,
                                                    const fmi2Integer order[],
                                                    fmi2Real value[]) {
    FORWARD(fmi2GetRealOutputDerivatives, vr, nvr, order, value);
}

SHIM_EXPORT fmi2Status fmi2DoStep(fmi2Component c, fmi2Real currentCommunicationPoint,
                                  fmi2Real communicationStepSize,
                                  fmi2Boolean noSetFMUStatePriorToCurrentPoint) {
    FORWARD(fmi2DoStep, currentCommunicationPoint, communicationStepSize,
            noSetFMUStatePriorToCurrentPoint);
}

SHIM_EXPORT fmi2Status fmi2CancelStep(fmi2Component c) { FORWARD0(fmi2CancelStep); }

SHIM_EXPORT fmi2Status fmi2GetStatus(fmi2Component c, const fmi2StatusKind s,
                                     fmi2Status *value) {
    if (value == NULL) return fmi2Error;
    FORWARD(fmi2GetStatus, s, value);
}

SHIM_EXPORT fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind s,
                                         fmi2Real *value) {
    if (value == NULL) return fmi2Error;
    FORWARD(fmi2GetRealStatus, s, value);
}

SHIM_EXPORT fmi2Status fmi2GetIntegerStatus(fmi2Component c, const fmi2StatusKind s,
                                            fmi2Integer *value) {
    if (value == NULL) return fmi2Error;
    FORWARD(fmi2GetIntegerStatus, s, value);
}

SHIM_EXPORT fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind s,
                                            fmi2Boolean *value) {
    if (value == NULL) return fmi2Error;
    FORWARD(fmi2GetBooleanStatus, s, value);
}

SHIM_EXPORT fmi2Status fmi2GetStringStatus(fmi2Component c, const fmi2StatusKind s,
                                           fmi2String *value) {
    if (value == NULL) return fmi2Error;
    FORWARD(fmi2GetStringStatus, s, value);
}
