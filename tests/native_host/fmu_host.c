/*
 * fmu_host.c - a small FMI 2.0 co-simulation host for FMUs with native binaries, written
 * against the FMI 2.0 C API only (fmu_src/runtime/shim/fmi2_types.h), for the tests of
 * tests/test_native_hosts.py. C99; builds with gcc on Linux (dlopen) and with
 * x86_64-w64-mingw32-gcc for win64 (LoadLibrary), where it also runs under Wine.
 *
 * It reads no XML: the caller (tests/native_host_tools.py) reads modelDescription.xml and
 * passes the model identifier, the GUID and the value references on the command line.
 *
 *   fmu_host run    DIR MODEL_ID GUID IN.csv OUT.csv [IN.csv OUT.csv ...] STEP [options]
 *       For each pair of files, a fresh instance: fmi2Instantiate, fmi2SetupExperiment (start
 *       time = the first row's time), enter and exit initialisation, then for each row of
 *       IN.csv: set the Real inputs, fmi2DoStep(t, STEP) with t the row's time, get the Real
 *       and Boolean outputs and write them as a row of OUT.csv; fmi2Terminate and
 *       fmi2FreeInstance. The library is loaded once for all pairs.
 *   fmu_host state  DIR MODEL_ID GUID IN.csv N M STEP [OUT.csv] [options]
 *       Rows 0..N-1, then fmi2GetFMUstate and its serialisation; rows N..N+M-1 recorded (and
 *       written to OUT.csv, if given); the state set back in the same instance and the M rows
 *       again; the state freed; a second instance, initialised and stepped over a few rows
 *       of its own, gets the deserialised state and does the M rows once more. The three
 *       recordings must be bit-identical.
 *   fmu_host reload DIR MODEL_ID GUID ROUNDS [IN.csv] [options]
 *       ROUNDS times: load the library, instantiate, initialise, --steps steps (inputs from
 *       the first rows of IN.csv if given), get the outputs, terminate, free, unload
 *       (dlclose / FreeLibrary). Every round's outputs must be bit-identical to the first's.
 *
 * Commands can be chained in one process with a lone "+" between them, e.g.
 * "run ... + state ... + reload ...": under Wine that saves a start-up per command.
 *
 * Options (of the command they follow):
 *   --real VR,VR,...    Real outputs to record (default: none)
 *   --bool VR,VR,...    Boolean outputs to record (default: none)
 *   --inputs VR,VR,...  value references of IN.csv's columns after time (default 0, 1, ...)
 *   --steps N           steps per reload round (default 10)
 *   --step H            step size of reload (default 0.001)
 *   --binary PATH       the shared library (default DIR/binaries/<platform>/MODEL_ID.<ext>)
 *   --logging           fmi2Instantiate with loggingOn = fmi2True
 *   --lenient-log       a message logged with status fmi2Error or fmi2Fatal is not a failure
 *   --expect-unload     reload: fail if the library is still loaded after dlclose/FreeLibrary
 *
 * IN.csv: a header line (time, then one name per input; the names are not interpreted), then
 * one row per step of numbers in any form strtod reads. OUT.csv: the header
 * "time,real:VR,...,bool:VR,..." and one row per step: t + STEP, the Reals (%.17g) and the
 * Booleans (0 or 1).
 *
 * Messages of the FMU's logger go to stderr. Exit codes: 0 every call returned fmi2OK and
 * every check held; 1 usage; 2 the library or a function could not be loaded, or the FMU is
 * not FMI 2.0; 3 a call returned a status other than fmi2OK; 4 fmi2Instantiate returned NULL;
 * 5 a file could not be read or written; 6 state: the recordings differ; 7 reload: a round's
 * outputs differ from the first's, or the library stayed loaded (--expect-unload); 8 the FMU
 * logged a message with status fmi2Error or fmi2Fatal; 9 the FMU left memory allocated
 * through the host's allocateMemory after fmi2FreeInstance and fmi2FreeFMUstate.
 */
#if !defined(_WIN32) && !defined(_XOPEN_SOURCE)
#define _XOPEN_SOURCE 700 /* realpath (POSIX.1-2008 with XSI) */
#endif
#if defined(_WIN32) && !defined(__USE_MINGW_ANSI_STDIO)
#define __USE_MINGW_ANSI_STDIO 1 /* MinGW's own printf and strtod: correctly rounded %.17g */
#endif

#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#ifdef _WIN32
#include <windows.h>
#define PLATFORM "win64"
#define LIB_SUFFIX ".dll"
#define SEP "\\"
#else
#include <dlfcn.h>
#ifdef __APPLE__
#define PLATFORM "darwin64"
#define LIB_SUFFIX ".dylib"
#else
#define PLATFORM "linux64"
#define LIB_SUFFIX ".so"
#endif
#define SEP "/"
#endif

#include "fmi2_types.h"

enum {
    EXIT_USAGE = 1,
    EXIT_LOAD = 2,
    EXIT_STATUS = 3,
    EXIT_INSTANTIATE = 4,
    EXIT_IO = 5,
    EXIT_STATE = 6,
    EXIT_RELOAD = 7,
    EXIT_LOGGED = 8,
    EXIT_LEAK = 9
};

#define MAX_VRS 256
#define MAX_PATH_TEXT 4096
#define MAX_PAIRS 64

/* ------------------------------------------------------------------ messages */

static void say(const char *format, ...) {
    va_list ap;
    va_start(ap, format);
    fputs("fmu_host: ", stderr);
    vfprintf(stderr, format, ap);
    fputc('\n', stderr);
    fflush(stderr);
    va_end(ap);
}

static const char *status_name(fmi2Status s) {
    switch (s) {
    case fmi2OK: return "fmi2OK";
    case fmi2Warning: return "fmi2Warning";
    case fmi2Discard: return "fmi2Discard";
    case fmi2Error: return "fmi2Error";
    case fmi2Fatal: return "fmi2Fatal";
    case fmi2Pending: return "fmi2Pending";
    }
    return "an unknown fmi2Status";
}

/* ------------------------------------------------------------------ callbacks */

static long logged_errors;    /* messages with status fmi2Error or fmi2Fatal */
static int fatal_seen;        /* a call returned fmi2Fatal: no further call is allowed */
static long live_allocations; /* blocks from allocateMemory not yet given to freeMemory */

static void logger(fmi2ComponentEnvironment env, fmi2String instance, fmi2Status status,
                   fmi2String category, fmi2String message, ...) {
    va_list ap;
    (void)env;
    if (status == fmi2Error || status == fmi2Fatal) logged_errors++;
    fprintf(stderr, "[%s] %s %s: ", status_name(status), instance ? instance : "(null instance)",
            category ? category : "(null category)");
    if (message != NULL) {
        va_start(ap, message);
        vfprintf(stderr, message, ap);
        va_end(ap);
    } else {
        fputs("(null message)", stderr);
    }
    fputc('\n', stderr);
    fflush(stderr);
}

static void *allocate(size_t n, size_t size) {
    void *p = calloc(n, size);
    if (p != NULL) live_allocations++;
    return p;
}

static void release(void *p) {
    if (p == NULL) return;
    live_allocations--;
    free(p);
}

static const fmi2CallbackFunctions callbacks = {logger, allocate, release, NULL, NULL};

/* ------------------------------------------------------------------ the library */

typedef void (*Function)(void);

typedef struct {
#ifdef _WIN32
    HMODULE handle;
#else
    void *handle;
#endif
    char path[MAX_PATH_TEXT];
    fmi2GetVersionTYPE *getVersion;
    fmi2GetTypesPlatformTYPE *getTypesPlatform;
    fmi2InstantiateTYPE *instantiate;
    fmi2FreeInstanceTYPE *freeInstance;
    fmi2SetupExperimentTYPE *setupExperiment;
    fmi2EnterInitializationModeTYPE *enterInitializationMode;
    fmi2ExitInitializationModeTYPE *exitInitializationMode;
    fmi2TerminateTYPE *terminate;
    fmi2SetRealTYPE *setReal;
    fmi2GetRealTYPE *getReal;
    fmi2GetBooleanTYPE *getBoolean;
    fmi2DoStepTYPE *doStep;
    fmi2GetFMUstateTYPE *getFMUstate;
    fmi2SetFMUstateTYPE *setFMUstate;
    fmi2FreeFMUstateTYPE *freeFMUstate;
    fmi2SerializedFMUstateSizeTYPE *serializedFMUstateSize;
    fmi2SerializeFMUstateTYPE *serializeFMUstate;
    fmi2DeSerializeFMUstateTYPE *deSerializeFMUstate;
} Library;

static Function lookup(Library *lib, const char *name) {
#ifdef _WIN32
    FARPROC p = GetProcAddress(lib->handle, name);
    Function f = (Function)p;
#else
    void *p = dlsym(lib->handle, name);
    Function f = NULL;
    memcpy(&f, &p, sizeof f); /* POSIX: a dlsym result converts to a function pointer */
#endif
    if (f == NULL) say("%s: the function %s is missing", lib->path, name);
    return f;
}

static int library_is_loaded(const char *path) {
#ifdef _WIN32
    return GetModuleHandleA(path) != NULL;
#else
#ifdef RTLD_NOLOAD
    void *h = dlopen(path, RTLD_NOW | RTLD_NOLOAD);
    if (h != NULL) dlclose(h);
    return h != NULL;
#else
    (void)path;
    return 0;
#endif
#endif
}

static void unload(Library *lib) {
    if (lib->handle == NULL) return;
#ifdef _WIN32
    FreeLibrary(lib->handle);
#else
    dlclose(lib->handle);
#endif
    lib->handle = NULL;
}

#define LOOKUP(field, name)                                                                       \
    if ((lib->field = (name##TYPE *)lookup(lib, #name)) == NULL) ok = 0

/* Load the library and every function the host calls; 0 or EXIT_LOAD. With state, the FMU
 * state functions too. */
static int load(Library *lib, const char *path, int state) {
    int ok = 1;
    memset(lib, 0, sizeof *lib);
    snprintf(lib->path, sizeof lib->path, "%s", path);
#ifdef _WIN32
    lib->handle = LoadLibraryExA(path, NULL, LOAD_WITH_ALTERED_SEARCH_PATH);
    if (lib->handle == NULL) {
        say("cannot load %s: LoadLibraryEx failed with error %lu", path,
            (unsigned long)GetLastError());
        return EXIT_LOAD;
    }
#else
    lib->handle = dlopen(path, RTLD_NOW | RTLD_LOCAL);
    if (lib->handle == NULL) {
        say("cannot load %s: %s", path, dlerror());
        return EXIT_LOAD;
    }
#endif
    LOOKUP(getVersion, fmi2GetVersion);
    LOOKUP(getTypesPlatform, fmi2GetTypesPlatform);
    LOOKUP(instantiate, fmi2Instantiate);
    LOOKUP(freeInstance, fmi2FreeInstance);
    LOOKUP(setupExperiment, fmi2SetupExperiment);
    LOOKUP(enterInitializationMode, fmi2EnterInitializationMode);
    LOOKUP(exitInitializationMode, fmi2ExitInitializationMode);
    LOOKUP(terminate, fmi2Terminate);
    LOOKUP(setReal, fmi2SetReal);
    LOOKUP(getReal, fmi2GetReal);
    LOOKUP(getBoolean, fmi2GetBoolean);
    LOOKUP(doStep, fmi2DoStep);
    if (state) {
        LOOKUP(getFMUstate, fmi2GetFMUstate);
        LOOKUP(setFMUstate, fmi2SetFMUstate);
        LOOKUP(freeFMUstate, fmi2FreeFMUstate);
        LOOKUP(serializedFMUstateSize, fmi2SerializedFMUstateSize);
        LOOKUP(serializeFMUstate, fmi2SerializeFMUstate);
        LOOKUP(deSerializeFMUstate, fmi2DeSerializeFMUstate);
    }
    if (ok) {
        const char *version = lib->getVersion(), *platform = lib->getTypesPlatform();
        if (version == NULL || strcmp(version, fmi2Version) != 0) {
            say("%s: fmi2GetVersion() is \"%s\", expected \"%s\"", path,
                version ? version : "(null)", fmi2Version);
            ok = 0;
        } else if (platform == NULL || strcmp(platform, fmi2TypesPlatform) != 0) {
            say("%s: fmi2GetTypesPlatform() is \"%s\", expected \"%s\"", path,
                platform ? platform : "(null)", fmi2TypesPlatform);
            ok = 0;
        }
    }
    if (!ok) {
        unload(lib);
        return EXIT_LOAD;
    }
    return 0;
}

/* ------------------------------------------------------------------ options */

typedef struct {
    const char *dir, *model_id, *guid;
    fmi2ValueReference real_vr[MAX_VRS], bool_vr[MAX_VRS], input_vr[MAX_VRS];
    size_t n_real, n_bool, n_input;
    int inputs_given, logging, lenient_log, expect_unload;
    long steps;
    double step;
    char binary[MAX_PATH_TEXT];
    char resources_uri[3 * MAX_PATH_TEXT + 32];
} Options;

static int parse_vrs(const char *text, fmi2ValueReference *vrs, size_t *n) {
    const char *p = text;
    *n = 0;
    if (*p == '\0') return 1; /* an empty list */
    for (;;) {
        char *end = NULL;
        unsigned long v;
        if (*p < '0' || *p > '9') return 0;
        v = strtoul(p, &end, 10);
        if (end == p || v > 0xFFFFFFFFul || *n == MAX_VRS) return 0;
        vrs[(*n)++] = (fmi2ValueReference)v;
        if (*end == '\0') return 1;
        if (*end != ',') return 0;
        p = end + 1;
    }
}

static int parse_double(const char *text, double *value) {
    char *end = NULL;
    *value = strtod(text, &end);
    return end != text && *end == '\0';
}

static int parse_long(const char *text, long *value) {
    char *end = NULL;
    *value = strtol(text, &end, 10);
    return end != text && *end == '\0';
}

/* The percent-encoded file URI of path (absolute) + suffix. */
static void file_uri(char *out, size_t size, const char *path, const char *suffix) {
    static const char hex[] = "0123456789ABCDEF";
    size_t k = 0;
    const char *parts[2] = {path, suffix};
    const char *start = "file://";
#ifdef _WIN32
    start = "file:///"; /* file:///C:/... */
#endif
    k = (size_t)snprintf(out, size, "%s", start);
    for (int part = 0; part < 2; part++) {
        for (const char *p = parts[part]; *p != '\0' && k + 4 < size; p++) {
            unsigned char ch = (unsigned char)*p;
            if (ch == '\\') ch = '/';
            if ((ch >= 'A' && ch <= 'Z') || (ch >= 'a' && ch <= 'z') || (ch >= '0' && ch <= '9') ||
                ch == '/' || ch == '-' || ch == '_' || ch == '.' || ch == '~' || ch == ':') {
                out[k++] = (char)ch;
            } else {
                out[k++] = '%';
                out[k++] = hex[ch >> 4];
                out[k++] = hex[ch & 15];
            }
        }
    }
    out[k] = '\0';
}

/* Fill in the binary's path and the resource URI from the FMU folder; 0 or EXIT_IO. */
static int locate(Options *o) {
    char absolute[MAX_PATH_TEXT];
#ifdef _WIN32
    DWORD n = GetFullPathNameA(o->dir, (DWORD)sizeof absolute, absolute, NULL);
    if (n == 0 || n >= sizeof absolute) {
        say("%s: cannot make the path absolute (error %lu)", o->dir, (unsigned long)GetLastError());
        return EXIT_IO;
    }
#else
    char *r = realpath(o->dir, NULL);
    if (r == NULL || strlen(r) >= sizeof absolute) {
        say("%s: not an existing folder (realpath failed)", o->dir);
        free(r);
        return EXIT_IO;
    }
    strcpy(absolute, r);
    free(r);
#endif
    {
        size_t len = strlen(absolute);
        while (len > 1 && (absolute[len - 1] == '/' || absolute[len - 1] == '\\')) absolute[--len] = '\0';
    }
    if (o->binary[0] == '\0')
        snprintf(o->binary, sizeof o->binary, "%s" SEP "binaries" SEP PLATFORM SEP "%s" LIB_SUFFIX,
                 absolute, o->model_id);
    file_uri(o->resources_uri, sizeof o->resources_uri, absolute, "/resources");
    return 0;
}

/* ------------------------------------------------------------------ tables */

typedef struct {
    size_t rows, cols; /* cols includes time */
    double *v;         /* row-major */
} Table;

static void free_table(Table *t) {
    free(t->v);
    t->v = NULL;
    t->rows = t->cols = 0;
}

/* Read a whole line into *buf (grown as needed), without its end of line; 0 at end of file. */
static int read_line(FILE *f, char **buf, size_t *cap) {
    size_t len = 0;
    if (*buf == NULL) {
        *cap = 1024;
        *buf = malloc(*cap);
        if (*buf == NULL) return 0;
    }
    for (;;) {
        if (fgets(*buf + len, (int)(*cap - len), f) == NULL) {
            if (len == 0) return 0;
            break;
        }
        len += strlen(*buf + len);
        if (len > 0 && (*buf)[len - 1] == '\n') break;
        if (len + 1 < *cap) break; /* the last line, without an end of line */
        {
            char *bigger = realloc(*buf, *cap * 2);
            if (bigger == NULL) return 0;
            *buf = bigger;
            *cap *= 2;
        }
    }
    while (len > 0 && ((*buf)[len - 1] == '\n' || (*buf)[len - 1] == '\r')) len--;
    (*buf)[len] = '\0';
    return 1;
}

static size_t count_fields(const char *line) {
    size_t n = 1;
    for (; *line != '\0'; line++) n += *line == ',';
    return n;
}

/* Read IN.csv: 0 or EXIT_IO with a message. */
static int read_table(const char *path, Table *t) {
    FILE *f = fopen(path, "rb");
    char *line = NULL;
    size_t cap = 0, capacity = 0, lineno = 1;
    int rc = 0;
    memset(t, 0, sizeof *t);
    if (f == NULL) {
        say("%s: cannot open the inputs file", path);
        return EXIT_IO;
    }
    if (!read_line(f, &line, &cap)) {
        say("%s: empty file (a header line is needed)", path);
        rc = EXIT_IO;
        goto done;
    }
    if (strncmp(line, "time", 4) != 0 || (line[4] != ',' && line[4] != '\0' && line[4] != ' ')) {
        say("%s:1: the header's first column must be time", path);
        rc = EXIT_IO;
        goto done;
    }
    t->cols = count_fields(line);
    while (read_line(f, &line, &cap)) {
        char *p = line;
        lineno++;
        if (line[0] == '\0') continue;
        if (count_fields(line) != t->cols) {
            say("%s:%zu: %zu fields, the header has %zu", path, lineno, count_fields(line), t->cols);
            rc = EXIT_IO;
            goto done;
        }
        if ((t->rows + 1) * t->cols > capacity) {
            size_t bigger = capacity ? 2 * capacity : 1024 * t->cols;
            double *v = realloc(t->v, bigger * sizeof *v);
            if (v == NULL) {
                say("%s: out of memory", path);
                rc = EXIT_IO;
                goto done;
            }
            t->v = v;
            capacity = bigger;
        }
        for (size_t j = 0; j < t->cols; j++) {
            char *end = NULL;
            double x = strtod(p, &end);
            while (end != NULL && *end == ' ') end++;
            if (end == p || (*end != ',' && *end != '\0')) {
                say("%s:%zu: field %zu is not a number", path, lineno, j + 1);
                rc = EXIT_IO;
                goto done;
            }
            t->v[t->rows * t->cols + j] = x;
            p = end + (*end == ',');
        }
        t->rows++;
    }
    if (t->rows == 0) {
        say("%s: no rows after the header", path);
        rc = EXIT_IO;
    }
done:
    free(line);
    fclose(f);
    if (rc != 0) free_table(t);
    return rc;
}

typedef struct {
    size_t rows, n_real, n_bool;
    const fmi2ValueReference *real_vr, *bool_vr;
    double *time, *real;
    fmi2Boolean *boolean;
} Recording;

static int new_recording(Recording *r, size_t rows, const Options *o) {
    r->rows = 0;
    r->n_real = o->n_real;
    r->n_bool = o->n_bool;
    r->real_vr = o->real_vr;
    r->bool_vr = o->bool_vr;
    r->time = calloc(rows + 1, sizeof *r->time);
    r->real = calloc(rows * o->n_real + 1, sizeof *r->real);
    r->boolean = calloc(rows * o->n_bool + 1, sizeof *r->boolean);
    if (r->time == NULL || r->real == NULL || r->boolean == NULL) {
        say("out of memory for a recording of %zu rows", rows);
        return EXIT_IO;
    }
    return 0;
}

static void free_recording(Recording *r) {
    free(r->time);
    free(r->real);
    free(r->boolean);
    memset(r, 0, sizeof *r);
}

static int write_recording(const char *path, const Recording *r, const Options *o) {
    FILE *f = fopen(path, "wb");
    int ok;
    if (f == NULL) {
        say("%s: cannot open the outputs file for writing", path);
        return EXIT_IO;
    }
    fputs("time", f);
    for (size_t j = 0; j < o->n_real; j++) fprintf(f, ",real:%u", o->real_vr[j]);
    for (size_t j = 0; j < o->n_bool; j++) fprintf(f, ",bool:%u", o->bool_vr[j]);
    fputc('\n', f);
    for (size_t i = 0; i < r->rows; i++) {
        fprintf(f, "%.17g", r->time[i]);
        for (size_t j = 0; j < r->n_real; j++) fprintf(f, ",%.17g", r->real[i * r->n_real + j]);
        for (size_t j = 0; j < r->n_bool; j++) fprintf(f, ",%d", r->boolean[i * r->n_bool + j] ? 1 : 0);
        fputc('\n', f);
    }
    ok = !ferror(f);
    if (fclose(f) != 0) ok = 0;
    if (!ok) {
        say("%s: writing failed", path);
        return EXIT_IO;
    }
    return 0;
}

/* 0 if a and b are bit-identical, else code, with the first difference. */
static int compare_recordings(const Recording *a, const Recording *b, const char *what, int code) {
    if (a->rows != b->rows) {
        say("%s: %zu rows against %zu", what, b->rows, a->rows);
        return code;
    }
    for (size_t i = 0; i < a->rows; i++) {
        for (size_t j = 0; j < a->n_real; j++) {
            const double x = a->real[i * a->n_real + j], y = b->real[i * b->n_real + j];
            if (memcmp(&x, &y, sizeof x) != 0) {
                say("%s: row %zu (t = %.17g s), the Real of value reference %u: %.17g, expected %.17g "
                    "(not bit-identical)", what, i, a->time[i], a->real_vr[j], y, x);
                return code;
            }
        }
        for (size_t j = 0; j < a->n_bool; j++) {
            const fmi2Boolean x = a->boolean[i * a->n_bool + j], y = b->boolean[i * b->n_bool + j];
            if ((x != 0) != (y != 0)) {
                say("%s: row %zu (t = %.17g s), the Boolean of value reference %u: %d, expected %d", what,
                    i, a->time[i], a->bool_vr[j], y != 0, x != 0);
                return code;
            }
        }
    }
    return 0;
}

/* ------------------------------------------------------------------ FMU calls */

#define CALL(expr, ...)                                                                           \
    do {                                                                                          \
        fmi2Status status_ = (expr);                                                              \
        if (status_ != fmi2OK) {                                                                  \
            say(__VA_ARGS__);                                                                     \
            say("  ... returned %s (%d), expected fmi2OK", status_name(status_), (int)status_);  \
            fatal_seen |= status_ == fmi2Fatal;                                                   \
            return EXIT_STATUS;                                                                   \
        }                                                                                         \
    } while (0)

static int instantiate(const Library *lib, const Options *o, const char *name, fmi2Component *c) {
    *c = lib->instantiate(name, fmi2CoSimulation, o->guid, o->resources_uri, &callbacks, fmi2False,
                          o->logging ? fmi2True : fmi2False);
    if (*c == NULL) {
        say("fmi2Instantiate(\"%s\", fmi2CoSimulation, \"%s\", \"%s\") returned NULL", name, o->guid,
            o->resources_uri);
        return EXIT_INSTANTIATE;
    }
    return 0;
}

static int initialise(const Library *lib, fmi2Component c, double start) {
    CALL(lib->setupExperiment(c, fmi2False, 0.0, start, fmi2False, 0.0),
         "fmi2SetupExperiment(startTime = %.17g)", start);
    CALL(lib->enterInitializationMode(c), "fmi2EnterInitializationMode");
    CALL(lib->exitInitializationMode(c), "fmi2ExitInitializationMode");
    return 0;
}

/* Rows first..first+count-1 of the inputs (or, with no table, count steps without inputs from
 * t0); each recorded into rec, if not NULL. */
static int step_rows(const Library *lib, fmi2Component c, const Options *o, const Table *in,
                     size_t first, size_t count, double t0, double h, fmi2Boolean no_set_prior,
                     Recording *rec) {
    for (size_t k = first; k < first + count; k++) {
        double t = t0 + (double)k * h;
        if (in != NULL) {
            const double *row = in->v + k * in->cols;
            t = row[0];
            CALL(lib->setReal(c, o->input_vr, o->n_input, row + 1),
                 "fmi2SetReal of the inputs of row %zu (t = %.17g s)", k, t);
        }
        CALL(lib->doStep(c, t, h, no_set_prior), "fmi2DoStep(%.17g, %.17g) (row %zu)", t, h, k);
        if (rec != NULL) {
            size_t i = rec->rows;
            rec->time[i] = t + h;
            if (o->n_real > 0)
                CALL(lib->getReal(c, o->real_vr, o->n_real, rec->real + i * o->n_real),
                     "fmi2GetReal of the Real outputs after the step at t = %.17g s", t);
            if (o->n_bool > 0)
                CALL(lib->getBoolean(c, o->bool_vr, o->n_bool, rec->boolean + i * o->n_bool),
                     "fmi2GetBoolean of the Boolean outputs after the step at t = %.17g s", t);
            rec->rows++;
        }
    }
    return 0;
}

static int finish(const Library *lib, fmi2Component *c) {
    if (*c == NULL) return 0;
    {
        fmi2Status s = lib->terminate(*c);
        if (s != fmi2OK) {
            say("fmi2Terminate returned %s (%d), expected fmi2OK", status_name(s), (int)s);
            fatal_seen |= s == fmi2Fatal;
            if (!fatal_seen) lib->freeInstance(*c);
            *c = NULL;
            return EXIT_STATUS;
        }
    }
    lib->freeInstance(*c);
    *c = NULL;
    return 0;
}

/* After a failure: free the instance if the standard still allows it (not after fmi2Fatal,
 * which the CALL message reported; freeing is allowed in every other state). */
static void discard(const Library *lib, fmi2Component *c) {
    if (*c != NULL && !fatal_seen) lib->freeInstance(*c);
    *c = NULL;
}

static int check_inputs(const Options *o, const Table *in, const char *path) {
    if (in->cols - 1 > MAX_VRS) {
        say("%s: %zu input columns, at most %d are supported", path, in->cols - 1, MAX_VRS);
        return EXIT_IO;
    }
    if (!o->inputs_given) return 0;
    if (in->cols - 1 != o->n_input) {
        say("%s: %zu input columns after time, but --inputs lists %zu value references", path,
            in->cols - 1, o->n_input);
        return EXIT_IO;
    }
    return 0;
}

static void default_inputs(Options *o, const Table *in) {
    if (o->inputs_given) return;
    o->n_input = in->cols - 1; /* <= MAX_VRS: check_inputs */
    for (size_t j = 0; j < o->n_input; j++) o->input_vr[j] = (fmi2ValueReference)j;
}

/* ------------------------------------------------------------------ run */

static int run_pair(const Library *lib, Options *o, const char *in_path, const char *out_path,
                    double h, int index) {
    Table in;
    Recording rec = {0};
    fmi2Component c = NULL;
    char name[32];
    int rc = read_table(in_path, &in);
    if (rc != 0) return rc;
    if ((rc = check_inputs(o, &in, in_path)) != 0) goto done;
    default_inputs(o, &in);
    if ((rc = new_recording(&rec, in.rows, o)) != 0) goto done;
    snprintf(name, sizeof name, "run%d", index);
    if ((rc = instantiate(lib, o, name, &c)) != 0) goto done;
    if ((rc = initialise(lib, c, in.v[0])) != 0) goto done;
    if ((rc = step_rows(lib, c, o, &in, 0, in.rows, 0.0, h, fmi2True, &rec)) != 0) goto done;
    if ((rc = finish(lib, &c)) != 0) goto done;
    rc = write_recording(out_path, &rec, o);
done:
    discard(lib, &c);
    free_recording(&rec);
    free_table(&in);
    return rc;
}

static int cmd_run(Options *o, int argc, char **argv) {
    double h;
    Library lib;
    int rc;
    if (argc < 3 || argc % 2 == 0 || !parse_double(argv[argc - 1], &h) || !(h > 0.0)) {
        say("usage: run DIR MODEL_ID GUID IN.csv OUT.csv [IN.csv OUT.csv ...] STEP [options]");
        return EXIT_USAGE;
    }
    if ((rc = load(&lib, o->binary, 0)) != 0) return rc;
    for (int i = 0; i + 1 < argc - 1 && rc == 0; i += 2) rc = run_pair(&lib, o, argv[i], argv[i + 1], h, i / 2);
    unload(&lib);
    if (rc == 0) say("run: %d input file(s) stepped, outputs written", (argc - 1) / 2);
    return rc;
}

/* ------------------------------------------------------------------ state */

static int cmd_state(Options *o, int argc, char **argv) {
    long n = 0, m = 0;
    double h = 0.0;
    Table in = {0};
    Library lib = {0};
    Recording first = {0}, again = {0}, other = {0};
    fmi2Component a = NULL, b = NULL;
    fmi2FMUstate state = NULL, restored = NULL;
    fmi2Byte *bytes = NULL;
    size_t size = 0, own;
    int rc;
    if ((argc != 4 && argc != 5) || !parse_long(argv[1], &n) || !parse_long(argv[2], &m) ||
        !parse_double(argv[3], &h) || n < 0 || m < 1 || !(h > 0.0)) {
        say("usage: state DIR MODEL_ID GUID IN.csv N M STEP [OUT.csv] [options] (N >= 0, M >= 1)");
        return EXIT_USAGE;
    }
    if ((rc = read_table(argv[0], &in)) != 0) return rc;
    if ((rc = check_inputs(o, &in, argv[0])) != 0) goto done;
    default_inputs(o, &in);
    if ((size_t)(n + m) > in.rows) {
        say("%s: %zu rows, N + M = %ld are needed", argv[0], in.rows, n + m);
        rc = EXIT_USAGE;
        goto done;
    }
    if ((rc = new_recording(&first, (size_t)m, o)) != 0 || (rc = new_recording(&again, (size_t)m, o)) != 0 ||
        (rc = new_recording(&other, (size_t)m, o)) != 0)
        goto done;
    if ((rc = load(&lib, o->binary, 1)) != 0) goto done;
    if ((rc = instantiate(&lib, o, "saved", &a)) != 0) goto done;
    if ((rc = initialise(&lib, a, in.v[0])) != 0) goto done;
    if ((rc = step_rows(&lib, a, o, &in, 0, (size_t)n, 0.0, h, fmi2False, NULL)) != 0) goto done;

#define STATE_CALL(expr, ...)                                                                     \
    do {                                                                                          \
        fmi2Status status_ = (expr);                                                              \
        if (status_ != fmi2OK) {                                                                  \
            say(__VA_ARGS__);                                                                     \
            say("  ... returned %s (%d), expected fmi2OK", status_name(status_), (int)status_);  \
            fatal_seen |= status_ == fmi2Fatal;                                                   \
            rc = EXIT_STATUS;                                                                     \
            goto done;                                                                            \
        }                                                                                         \
    } while (0)

    STATE_CALL(lib.getFMUstate(a, &state), "fmi2GetFMUstate after %ld steps", n);
    if (state == NULL) {
        say("fmi2GetFMUstate returned fmi2OK and a NULL state");
        rc = EXIT_STATUS;
        goto done;
    }
    STATE_CALL(lib.serializedFMUstateSize(a, state, &size), "fmi2SerializedFMUstateSize");
    bytes = malloc(size > 0 ? size : 1);
    if (bytes == NULL) {
        say("out of memory for a serialised state of %zu bytes", size);
        rc = EXIT_IO;
        goto done;
    }
    STATE_CALL(lib.serializeFMUstate(a, state, bytes, size), "fmi2SerializeFMUstate(%zu bytes)", size);
    if ((rc = step_rows(&lib, a, o, &in, (size_t)n, (size_t)m, 0.0, h, fmi2False, &first)) != 0) goto done;

    STATE_CALL(lib.setFMUstate(a, state), "fmi2SetFMUstate (the same instance)");
    if ((rc = step_rows(&lib, a, o, &in, (size_t)n, (size_t)m, 0.0, h, fmi2False, &again)) != 0) goto done;
    STATE_CALL(lib.freeFMUstate(a, &state), "fmi2FreeFMUstate");
    if (state != NULL) say("note: fmi2FreeFMUstate left the state pointer non-NULL");
    state = NULL;
    if ((rc = compare_recordings(&first, &again, "state restored in the same instance", EXIT_STATE)) != 0)
        goto done;

    /* a second instance, alive with the first, with a short history of its own */
    if ((rc = instantiate(&lib, o, "restored", &b)) != 0) goto done;
    if ((rc = initialise(&lib, b, in.v[0])) != 0) goto done;
    own = in.rows < 7 ? in.rows : 7;
    if ((rc = step_rows(&lib, b, o, &in, 0, own, 0.0, h, fmi2False, NULL)) != 0) goto done;
    STATE_CALL(lib.deSerializeFMUstate(b, bytes, size, &restored), "fmi2DeSerializeFMUstate(%zu bytes)",
               size);
    STATE_CALL(lib.setFMUstate(b, restored), "fmi2SetFMUstate (the deserialised state, a new instance)");
    STATE_CALL(lib.freeFMUstate(b, &restored), "fmi2FreeFMUstate (the deserialised state)");
    restored = NULL;
    if ((rc = step_rows(&lib, b, o, &in, (size_t)n, (size_t)m, 0.0, h, fmi2False, &other)) != 0) goto done;
    if ((rc = compare_recordings(&first, &other, "state deserialised into a new instance", EXIT_STATE)) != 0)
        goto done;
    if ((rc = finish(&lib, &a)) != 0 || (rc = finish(&lib, &b)) != 0) goto done;
    if (argc == 5 && (rc = write_recording(argv[4], &first, o)) != 0) goto done;
    say("state: %ld steps, saved (%zu bytes serialised), %ld steps; restored in the same instance "
        "and deserialised into a new one: bit-identical", n, size, m);
done:
    if (state != NULL && a != NULL && !fatal_seen) lib.freeFMUstate(a, &state);
    if (restored != NULL && b != NULL && !fatal_seen) lib.freeFMUstate(b, &restored);
    if (lib.handle != NULL) {
        discard(&lib, &a);
        discard(&lib, &b);
        unload(&lib);
    }
    free(bytes);
    free_recording(&first);
    free_recording(&again);
    free_recording(&other);
    free_table(&in);
    return rc;
}

/* ------------------------------------------------------------------ reload */

static int reload_round(Options *o, const Table *in, long round, Recording *rec) {
    Library lib;
    fmi2Component c = NULL;
    char name[32];
    int rc = load(&lib, o->binary, 0);
    if (rc != 0) return rc;
    snprintf(name, sizeof name, "round%ld", round);
    rec->rows = 0;
    if ((rc = instantiate(&lib, o, name, &c)) == 0 && (rc = initialise(&lib, c, in ? in->v[0] : 0.0)) == 0 &&
        (rc = step_rows(&lib, c, o, in, 0, (size_t)o->steps, 0.0, o->step, fmi2True, rec)) == 0)
        rc = finish(&lib, &c);
    discard(&lib, &c);
    unload(&lib);
    if (rc == 0 && live_allocations != 0) {
        say("reload round %ld: %ld block(s) from allocateMemory not freed after fmi2FreeInstance", round,
            live_allocations);
        rc = EXIT_LEAK;
    }
    if (rc == 0 && o->expect_unload && library_is_loaded(o->binary)) {
        say("reload round %ld: %s is still loaded after it was unloaded", round, o->binary);
        rc = EXIT_RELOAD;
    }
    return rc;
}

static int cmd_reload(Options *o, int argc, char **argv) {
    long rounds = 0;
    Table in = {0}, *inputs = NULL;
    Recording first = {0}, later = {0};
    int rc = 0;
    if ((argc != 1 && argc != 2) || !parse_long(argv[0], &rounds) || rounds < 1 || o->steps < 1 ||
        !(o->step > 0.0)) {
        say("usage: reload DIR MODEL_ID GUID ROUNDS [IN.csv] [--steps N] [--step H] [options]");
        return EXIT_USAGE;
    }
    if (argc == 2) {
        if ((rc = read_table(argv[1], &in)) != 0) return rc;
        if ((rc = check_inputs(o, &in, argv[1])) != 0) goto done;
        default_inputs(o, &in);
        if ((size_t)o->steps > in.rows) {
            say("%s: %zu rows, --steps %ld needs as many", argv[1], in.rows, o->steps);
            rc = EXIT_USAGE;
            goto done;
        }
        inputs = &in;
    }
    if ((rc = new_recording(&first, (size_t)o->steps, o)) != 0 ||
        (rc = new_recording(&later, (size_t)o->steps, o)) != 0)
        goto done;
    for (long round = 1; round <= rounds && rc == 0; round++) {
        char what[64];
        rc = reload_round(o, inputs, round, round == 1 ? &first : &later);
        snprintf(what, sizeof what, "reload round %ld against round 1", round);
        if (rc == 0 && round > 1) rc = compare_recordings(&first, &later, what, EXIT_RELOAD);
    }
    if (rc == 0)
        say("reload: %ld rounds of load, instantiate, %ld steps, free, unload; the same outputs in each%s",
            rounds, o->steps, library_is_loaded(o->binary) ? " (the library stays loaded)" : "");
done:
    free_recording(&first);
    free_recording(&later);
    free_table(&in);
    return rc;
}

/* ------------------------------------------------------------------ main */

static void usage(void) {
    fputs("usage: fmu_host run    DIR MODEL_ID GUID IN.csv OUT.csv [IN.csv OUT.csv ...] STEP [options]\n"
          "       fmu_host state  DIR MODEL_ID GUID IN.csv N M STEP [OUT.csv] [options]\n"
          "       fmu_host reload DIR MODEL_ID GUID ROUNDS [IN.csv] [options]\n"
          "       (several commands in one process: COMMAND ... + COMMAND ...)\n"
          "options: --real VRS --bool VRS --inputs VRS --steps N --step H --binary PATH --logging\n"
          "         --lenient-log --expect-unload (VRS: comma-separated value references)\n",
          stderr);
}

/* One command: argv[0] is its name; options are taken out, the rest are its arguments. */
static int command(int argc, char **argv) {
    static Options o; /* large: not on the stack */
    static char *args[2 * MAX_PAIRS + 8];
    int nargs = 0, rc;
    memset(&o, 0, sizeof o);
    o.steps = 10;
    o.step = 1e-3;
    for (int i = 1; i < argc; i++) {
        const char *a = argv[i];
        int has_value = i + 1 < argc;
        if (strcmp(a, "--real") == 0 && has_value) {
            if (!parse_vrs(argv[++i], o.real_vr, &o.n_real)) goto bad;
        } else if (strcmp(a, "--bool") == 0 && has_value) {
            if (!parse_vrs(argv[++i], o.bool_vr, &o.n_bool)) goto bad;
        } else if (strcmp(a, "--inputs") == 0 && has_value) {
            if (!parse_vrs(argv[++i], o.input_vr, &o.n_input)) goto bad;
            o.inputs_given = 1;
        } else if (strcmp(a, "--steps") == 0 && has_value) {
            if (!parse_long(argv[++i], &o.steps)) goto bad;
        } else if (strcmp(a, "--step") == 0 && has_value) {
            if (!parse_double(argv[++i], &o.step)) goto bad;
        } else if (strcmp(a, "--binary") == 0 && has_value) {
            snprintf(o.binary, sizeof o.binary, "%s", argv[++i]);
        } else if (strcmp(a, "--logging") == 0) {
            o.logging = 1;
        } else if (strcmp(a, "--lenient-log") == 0) {
            o.lenient_log = 1;
        } else if (strcmp(a, "--expect-unload") == 0) {
            o.expect_unload = 1;
        } else if (strncmp(a, "--", 2) == 0) {
            say("unknown option %s (or its value is missing)", a);
            return EXIT_USAGE;
        } else {
            if (nargs == (int)(sizeof args / sizeof args[0])) {
                say("too many arguments");
                return EXIT_USAGE;
            }
            args[nargs++] = argv[i];
        }
        continue;
    bad:
        say("%s %s: not a valid value", a, argv[i]);
        return EXIT_USAGE;
    }
    if (nargs < 3) {
        usage();
        return EXIT_USAGE;
    }
    o.dir = args[0];
    o.model_id = args[1];
    o.guid = args[2];
    if ((rc = locate(&o)) != 0) return rc;
    logged_errors = 0;
    if (strcmp(argv[0], "run") == 0) {
        rc = cmd_run(&o, nargs - 3, args + 3);
    } else if (strcmp(argv[0], "state") == 0) {
        rc = cmd_state(&o, nargs - 3, args + 3);
    } else if (strcmp(argv[0], "reload") == 0) {
        rc = cmd_reload(&o, nargs - 3, args + 3);
    } else {
        say("unknown command %s", argv[0]);
        usage();
        return EXIT_USAGE;
    }
    if (rc == 0 && logged_errors > 0 && !o.lenient_log) {
        say("%s: the FMU logged %ld message(s) with status fmi2Error or fmi2Fatal", argv[0], logged_errors);
        rc = EXIT_LOGGED;
    }
    if (rc == 0 && live_allocations != 0) {
        say("%s: %ld block(s) from allocateMemory were not freed by fmi2FreeInstance / fmi2FreeFMUstate",
            argv[0], live_allocations);
        rc = EXIT_LEAK;
    }
    return rc;
}

int main(int argc, char **argv) {
    int start = 1, rc = 0;
    if (argc < 2) {
        usage();
        return EXIT_USAGE;
    }
    while (start < argc && rc == 0) {
        int end = start;
        while (end < argc && strcmp(argv[end], "+") != 0) end++;
        if (end == start || end == argc - 1) { /* an empty command, or a "+" at the end */
            usage();
            return EXIT_USAGE;
        }
        rc = command(end - start, argv + start);
        start = end + 1;
    }
    if (rc == 0) say("ok");
    return rc;
}
