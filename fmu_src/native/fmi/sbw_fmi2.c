/*
 * The FMI 2.0 co-simulation functions of every native FMU of the bench, for the model of
 * sbw_fmu.h (SBW_MODEL and its generated variable table).
 *
 * The behaviour is that of the Python FMUs (fmu_src/slave_base.py), the model's twins:
 * - the FMI 2.0 state chart: a call outside it fails with fmi2Error and a message naming the
 *   function and the state; any fmi2Error puts the instance in the state error, from which
 *   only getters, FMU states, reset and free are allowed;
 * - sets are all or nothing; outputs cannot be set, parameters only before the end of
 *   initialization; an unknown value reference or one of another type is an error;
 * - bad parameters fail fmi2ExitInitializationMode with a message naming the parameter and its
 *   allowed range (the table's ranges and choices, then the model's check, set by set); what a
 *   bad input does is the model's step's decision;
 * - a communication step must be > 0 and at most SBW_MAX_STEP_SIZE s, span at least 256
 *   spacings of doubles at its time, and start at the end of the last one within 1e-9 s plus 4
 *   such spacings (see TIME_TOLERANCE); a start time where no step is long enough is refused; a failed step, and a Real output that is not finite after one, fail the call
 *   with the Python FMU's message.
 * An instance is one calloc'd block, plus the model's cache if it has one; doStep allocates
 * nothing. The only global is the registry of live instances and states (sbw_live.c): every
 * call finds its instance there before it reads it, so a host's double fmi2FreeInstance, or a
 * call on a freed instance, touches no freed memory. FMU states: sbw_state.c.
 */
#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi2_types.h"
#include "sbw_fmu.h"
#include "sbw_live.h"
#include "sbw_state.h"
#include "sbw_variables.h"

#if defined(_WIN32)
#define SBW_EXPORT __declspec(dllexport)
#else
#define SBW_EXPORT __attribute__((visibility("default")))
#endif

#define INSTANCE_MAGIC 0x53424e49u /* "SBNI": tells a live instance from garbage */

/* The time checks of the Python FMUs (fmu_src/slave_base.py): a step's communication point is the
 * end of the last one within TIME_TOLERANCE s plus TIME_ULPS spacings of doubles at that time,
 * and the step spans at least STEP_ULPS of those spacings (else t + h does not advance by h). */
#define TIME_TOLERANCE 1e-9
#define TIME_ULPS 4.0
#define STEP_ULPS 256.0

typedef struct {
    sbw_live link; /* first: the instance's handle is its address in the registry */
    unsigned magic;
    char *name;
    fmi2CallbackLogger logger;
    fmi2ComponentEnvironment env;
    int logging_on;
    sbw_snapshot *m;        /* the instance's status and model data */
    sbw_snapshot *fresh;    /* the same just after fmi2Instantiate, for fmi2Reset */
    sbw_snapshot *cache_of; /* the values the model's cache was built from (its parameters count) */
    void *cache;            /* the model's cache (SBW_MODEL.init), or NULL */
    int has_cache;          /* init has run for cache_of's parameters */
    char message[1024];
} sbw_instance;

static const char *const STATE_NAMES[SBW_N_STATES] = {
    "instantiated", "initializationMode", "stepComplete", "stepFailed", "terminated", "error"};

/* The states in which the standard's state chart allows each call (bit i: state i). */
#define ALL_STATES 0x3Fu
#define READABLE ((1u << SBW_INITIALIZATION) | (1u << SBW_STEP_COMPLETE) | (1u << SBW_STEP_FAILED) | \
                  (1u << SBW_TERMINATED) | (1u << SBW_ERROR))
#define WRITABLE ((1u << SBW_INSTANTIATED) | (1u << SBW_INITIALIZATION) | (1u << SBW_STEP_COMPLETE))

/* the instance of a handle, or NULL if it is not one of ours that is live (a freed one is found
 * missing from the registry without reading its memory) */
static sbw_instance *live(fmi2Component c) {
    sbw_instance *s = (sbw_instance *)c;
    return sbw_live_has(SBW_LIVE_INSTANCES, c) && s->magic == INSTANCE_MAGIC ? s : NULL;
}

/* The message is passed as the format with every '%' doubled: a host that formats it prints the
 * text, and one that cannot format varargs (ctypes, fmpy) gets the text itself. */
static void log_text(fmi2CallbackLogger logger, fmi2ComponentEnvironment env, const char *name,
                     fmi2Status status, const char *category, const char *text) {
    char format[2 * 1024 + 1];
    size_t n = 0;
    for (const char *c = text; *c && n + 2 < sizeof format; c++) {
        if (*c == '%') format[n++] = '%';
        format[n++] = *c;
    }
    format[n] = '\0';
    logger(env, name, status, category, format);
}

static void log_message(sbw_instance *s, fmi2Status status, const char *category, const char *text) {
    if (s->logger != NULL && (s->logging_on || status >= fmi2Warning))
        log_text(s->logger, s->env, s->name, status, category, text);
}

#define repr sbw_repr

static void vfail_text(sbw_instance *s, const char *function, const char *format, va_list args) {
    char why[768];
    vsnprintf(why, sizeof why, format, args);
    snprintf(s->message, sizeof s->message, "%s: %s: %s", s->name, function, why);
}

/* Refuse a call that has not touched the instance (bytes that are not a state): log it, the
 * state stays, as the Python FMU's shim does. */
static fmi2Status refuse_call(sbw_instance *s, const char *function, const char *format, ...) {
    va_list args;
    va_start(args, format);
    vfail_text(s, function, format, args);
    va_end(args);
    log_message(s, fmi2Error, "logStatusError", s->message);
    return fmi2Error;
}

/* Fail the call: log "<instance>: <function>: <why>", enter the state error. */
static fmi2Status fail(sbw_instance *s, const char *function, const char *format, ...) {
    va_list args;
    va_start(args, format);
    vfail_text(s, function, format, args);
    va_end(args);
    if (s->m->state != SBW_ERROR) {
        s->m->state = SBW_ERROR;
        size_t n = strlen(s->message);
        if (n >= sizeof s->m->error) n = sizeof s->m->error - 1; /* a long message is cut */
        memcpy(s->m->error, s->message, n);
        s->m->error[n] = '\0';
    }
    log_message(s, fmi2Error, "logStatusError", s->message);
    return fmi2Error;
}

/* The state chart: fmi2OK if `function` is allowed in the instance's state, else a failure. */
static fmi2Status allowed(sbw_instance *s, const char *function, unsigned states) {
    char list[160] = "";
    if (states & (1u << s->m->state)) return fmi2OK;
    for (int i = 0; i < SBW_N_STATES; i++) {
        if (!(states & (1u << i))) continue;
        if (list[0]) strcat(list, ", ");
        strcat(list, STATE_NAMES[i]);
    }
    if (s->m->state == SBW_ERROR && s->m->error[0])
        return fail(s, function, "not allowed in the state error (allowed in: %s); the instance failed "
                                 "earlier (%s): reset it or restore a state", list, s->m->error);
    return fail(s, function, "not allowed in the state %s (allowed in: %s)", STATE_NAMES[s->m->state], list);
}

#define ENTER(function, states)                               \
    sbw_instance *s = live(c);                                \
    if (s == NULL) return fmi2Error;                          \
    if (allowed(s, function, states) != fmi2OK) return fmi2Error

static double *real_at(void *data, const sbw_variable *v) { return (double *)((char *)data + v->offset); }
static int *int_at(void *data, const sbw_variable *v) { return (int *)((char *)data + v->offset); }
static char *string_at(void *data, const sbw_variable *v) { return (char *)data + v->offset; }

static const char *const TYPE_NAMES[] = {"float", "bool", "str", "int"}; /* as the Python FMU names them */

/* the variable of a value reference of `type`, or NULL after a failure */
static const sbw_variable *variable(sbw_instance *s, const char *function, fmi2ValueReference vr, int type) {
    const sbw_variable *v;
    if (vr >= SBW_N_VARIABLES) {
        fail(s, function, "unknown value reference %u (valid: 0..%d)", vr, SBW_N_VARIABLES - 1);
        return NULL;
    }
    v = &SBW_VARIABLES[vr];
    if (v->type != type) {
        fail(s, function, "value reference %u ('%s') is a %s, not a %s", vr, v->name, TYPE_NAMES[v->type],
             TYPE_NAMES[type]);
        return NULL;
    }
    return v;
}

/* the variable of a value reference a set call may write, or NULL after a failure */
static const sbw_variable *settable(sbw_instance *s, const char *function, fmi2ValueReference vr, int type) {
    const sbw_variable *v = variable(s, function, vr, type);
    if (v == NULL) return NULL;
    if (v->causality == SBW_OUTPUT) {
        fail(s, function, "'%s' is an output and cannot be set", v->name);
        return NULL;
    }
    if (v->causality == SBW_PARAMETER && s->m->state != SBW_INSTANTIATED && s->m->state != SBW_INITIALIZATION) {
        fail(s, function, "parameter '%s' is fixed after initialization (this instance is in the state %s)",
             v->name, STATE_NAMES[s->m->state]);
        return NULL;
    }
    return v;
}

/* --- the model ---------------------------------------------------------------------------- */

static size_t aligned(size_t n) { return (n + 15u) / 16u * 16u; }

static void model_defaults(sbw_snapshot *m) {
    void *data = sbw_data(m);
    m->model = &SBW_MODEL;
    m->state = SBW_INSTANTIATED;
    memset(data, 0, SBW_MODEL.size);
    for (int i = 0; i < SBW_N_VARIABLES; i++) {
        const sbw_variable *v = &SBW_VARIABLES[i];
        if (v->type == SBW_REAL) *real_at(data, v) = v->start;
        else if (v->type == SBW_INTEGER) *int_at(data, v) = (int)v->start;
        else if (v->type == SBW_BOOLEAN) *int_at(data, v) = v->start != 0.0;
        else snprintf(string_at(data, v), v->size, "%s", v->start_string);
    }
}

/* check one parameter as sbw_common.params.check_value does: choices first, then finiteness
 * and the range; 0, or -1 with the ParameterError's text */
static int check_variable(const void *data, const sbw_variable *v, char *why, size_t n) {
    char value[40], shown[300];
    double x;
    if (v->type == SBW_BOOLEAN) return 0;
    if (v->type == SBW_STRING) {
        const char *text = (const char *)data + v->offset;
        if (v->choices == NULL) return 0;
        for (int i = 0; i < v->n_choices; i++)
            if (strcmp(text, v->choices[i]) == 0) return 0;
        snprintf(why, n, "parameter '%s' = %s is invalid: allowed %s", v->name,
                 sbw_repr_string(text, shown, sizeof shown), v->allowed);
        return -1;
    }
    if (v->type == SBW_INTEGER) {
        int k = *(const int *)((const char *)data + v->offset);
        snprintf(value, sizeof value, "%d", k);
        if (v->choices != NULL) {
            for (int i = 0; i < v->n_choices; i++)
                if (strcmp(value, v->choices[i]) == 0) return 0;
            snprintf(why, n, "parameter '%s' = %s is invalid: allowed %s", v->name, value, v->allowed);
            return -1;
        }
        x = (double)k; /* exact: an int has at most 32 bits */
    } else {
        x = *(const double *)((const char *)data + v->offset);
        if (!isfinite(x)) {
            snprintf(why, n, "parameter '%s' = %s is invalid: allowed a finite number in %s", v->name,
                     isnan(x) ? "nan" : x > 0 ? "inf" : "-inf", v->allowed);
            return -1;
        }
        repr(x, value);
    }
    if ((v->has_low && (x < v->low || (v->low_open && x == v->low))) ||
        (v->has_high && (x > v->high || (v->high_open && x == v->high)))) {
        snprintf(why, n, "parameter '%s' = %s is invalid: allowed %s", v->name, value, v->allowed);
        return -1;
    }
    return 0;
}

int sbw_check_parameters(const void *data, char *why, size_t n) {
    for (int group = 0; group < SBW_N_GROUPS; group++) {
        for (int i = 0; i < SBW_N_VARIABLES; i++) {
            const sbw_variable *v = &SBW_VARIABLES[i];
            if (v->causality == SBW_PARAMETER && v->group == group && check_variable(data, v, why, n)) return -1;
        }
        if (SBW_MODEL.check != NULL && SBW_MODEL.check(data, group, why, n)) return -1;
    }
    return 0;
}

/* the first Real output that is not finite, or NULL */
static const sbw_variable *not_finite_output(void *data) {
    for (int i = 0; i < SBW_N_REAL_OUTPUTS; i++) {
        const sbw_variable *v = &SBW_VARIABLES[SBW_REAL_OUTPUTS[i]];
        if (!isfinite(*real_at(data, v))) return v;
    }
    return NULL;
}

/* the parameters of two model data are the same values (a cache built for one serves the other) */
static int same_parameters(const void *a, const void *b) {
    for (int i = 0; i < SBW_N_VARIABLES; i++) {
        const sbw_variable *v = &SBW_VARIABLES[i];
        const char *x = (const char *)a + v->offset, *y = (const char *)b + v->offset;
        if (v->causality != SBW_PARAMETER) continue;
        if (v->type == SBW_STRING ? strcmp(x, y) != 0 : memcmp(x, y, v->size) != 0) return 0;
    }
    return 1;
}

static void release_cache(sbw_instance *s) {
    if (s->cache != NULL && SBW_MODEL.release != NULL) SBW_MODEL.release(s->cache);
    s->cache = NULL;
    s->has_cache = 0;
}

/* Run the model's init on the data of `m` with a new cache for the instance: 0, or -1 with the
 * message (the instance then has no cache). cache_of remembers the parameters. */
static int init_model(sbw_instance *s, sbw_snapshot *m, char *why, size_t n) {
    release_cache(s);
    if (SBW_MODEL.init(sbw_data(m), &s->cache, why, n)) {
        release_cache(s);
        return -1;
    }
    if (m != s->cache_of) sbw_snapshot_copy(s->cache_of, m);
    s->has_cache = 1;
    return 0;
}

/* --- common functions ---------------------------------------------------------------------- */

SBW_EXPORT const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
SBW_EXPORT const char *fmi2GetVersion(void) { return fmi2Version; }

SBW_EXPORT fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType, fmi2String fmuGUID,
                                         fmi2String fmuResourceLocation, const fmi2CallbackFunctions *functions,
                                         fmi2Boolean visible, fmi2Boolean loggingOn) {
    sbw_instance *s;
    char *block;
    size_t head = aligned(sizeof *s), snapshot = aligned(sbw_snapshot_bytes());
    const char *name = instanceName != NULL ? instanceName : "";
    fmi2CallbackLogger logger = functions != NULL ? functions->logger : NULL;
    fmi2ComponentEnvironment env = functions != NULL ? functions->componentEnvironment : NULL;
    (void)fmuResourceLocation;
    (void)visible;
    if (fmuType != fmi2CoSimulation || fmuGUID == NULL || strcmp(fmuGUID, SBW_GUID) != 0) {
        char text[400];
        if (fmuType != fmi2CoSimulation)
            snprintf(text, sizeof text, "%.100s: fmi2Instantiate: this FMU supports co-simulation only (fmuType %d, "
                     "not fmi2CoSimulation)", name, (int)fmuType);
        else
            snprintf(text, sizeof text, "%.100s: fmi2Instantiate: the GUID %.100s is not this FMU's (" SBW_GUID ")",
                     name, fmuGUID != NULL ? fmuGUID : "(NULL)");
        if (logger != NULL) log_text(logger, env, name, fmi2Error, "logStatusError", text);
        return NULL;
    }
    /* one block: the instance, its model data three times (current, fresh, the cache's), the name */
    block = (char *)calloc(1, head + 3 * snapshot + strlen(name) + 1);
    if (block == NULL) return NULL;
    s = (sbw_instance *)block;
    s->m = (sbw_snapshot *)(block + head);
    s->fresh = (sbw_snapshot *)(block + head + snapshot);
    s->cache_of = (sbw_snapshot *)(block + head + 2 * snapshot);
    s->name = block + head + 3 * snapshot;
    strcpy(s->name, name);
    s->magic = INSTANCE_MAGIC;
    s->logger = logger;
    s->env = env;
    s->logging_on = loggingOn != fmi2False;
    model_defaults(s->m);
    sbw_snapshot_copy(s->fresh, s->m);
    sbw_live_add(SBW_LIVE_INSTANCES, &s->link);
    return s;
}

/* A handle that is not a live instance (freed already, or never ours) is ignored: the call has
 * no status to return and no logger to tell. */
SBW_EXPORT void fmi2FreeInstance(fmi2Component c) {
    sbw_instance *s = live(c);
    if (s == NULL || !sbw_live_take(SBW_LIVE_INSTANCES, c)) return;
    release_cache(s);
    s->magic = 0; /* poisoned */
    free(s);
}

SBW_EXPORT fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean loggingOn, size_t nCategories,
                                          const fmi2String categories[]) {
    sbw_instance *s = live(c);
    (void)nCategories;
    (void)categories;
    if (s == NULL) return fmi2Error;
    s->logging_on = loggingOn != fmi2False;
    return fmi2OK;
}

SBW_EXPORT fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean toleranceDefined, fmi2Real tolerance,
                                          fmi2Real startTime, fmi2Boolean stopTimeDefined, fmi2Real stopTime) {
    ENTER("fmi2SetupExperiment", 1u << SBW_INSTANTIATED);
    (void)toleranceDefined;
    (void)tolerance;
    (void)stopTimeDefined;
    (void)stopTime;
    char text[32], spacing_text[32], step_text[32];
    double spacing = nextafter(fabs(startTime), HUGE_VAL) - fabs(startTime);
    if (!isfinite(startTime))
        return fail(s, "fmi2SetupExperiment", "start time %s is not finite", repr(startTime, text));
    if (!(SBW_MAX_STEP_SIZE >= STEP_ULPS * spacing))
        return fail(s, "fmi2SetupExperiment", "start time %s s is too far from t = 0: doubles there are %s s "
                    "apart, and no step of at most %s s (max_step_size) spans 256 of them", repr(startTime, text),
                    repr(spacing, spacing_text), repr(SBW_MAX_STEP_SIZE, step_text));
    s->m->time = startTime;
    return fmi2OK;
}

SBW_EXPORT fmi2Status fmi2EnterInitializationMode(fmi2Component c) {
    ENTER("fmi2EnterInitializationMode", 1u << SBW_INSTANTIATED);
    s->m->state = SBW_INITIALIZATION;
    return fmi2OK;
}

SBW_EXPORT fmi2Status fmi2ExitInitializationMode(fmi2Component c) {
    char why[600];
    const sbw_variable *bad;
    ENTER("fmi2ExitInitializationMode", 1u << SBW_INITIALIZATION);
    if (sbw_check_parameters(sbw_data(s->m), why, sizeof why))
        /* worded as the Python FMU's (its error kind, ParameterError, included) */
        return fail(s, "fmi2ExitInitializationMode", "initialization failed: ParameterError: %s", why);
    if (init_model(s, s->m, why, sizeof why))
        return fail(s, "fmi2ExitInitializationMode", "initialization failed: %s", why);
    if ((bad = not_finite_output(sbw_data(s->m))) != NULL) {
        char text[32];
        return fail(s, "fmi2ExitInitializationMode", "output '%s' is %s", bad->name,
                    repr(*real_at(sbw_data(s->m), bad), text));
    }
    s->m->initialized = 1;
    s->m->state = SBW_STEP_COMPLETE;
    return fmi2OK;
}

SBW_EXPORT fmi2Status fmi2Terminate(fmi2Component c) {
    ENTER("fmi2Terminate", (1u << SBW_STEP_COMPLETE) | (1u << SBW_STEP_FAILED));
    s->m->state = SBW_TERMINATED;
    return fmi2OK;
}

SBW_EXPORT fmi2Status fmi2Reset(fmi2Component c) {
    ENTER("fmi2Reset", ALL_STATES);
    release_cache(s);
    sbw_snapshot_copy(s->m, s->fresh);
    return fmi2OK;
}

/* --- getters and setters ------------------------------------------------------------------- */

#define CHECK_ARRAYS(function)                                                   \
    if (nvr > 0 && (vr == NULL || value == NULL))                                \
        return fail(s, function, "NULL value reference or value array for %lu values", (unsigned long)nvr)

SBW_EXPORT fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Real value[]) {
    ENTER("fmi2GetReal", READABLE);
    CHECK_ARRAYS("fmi2GetReal");
    for (size_t i = 0; i < nvr; i++) {
        const sbw_variable *v = variable(s, "fmi2GetReal", vr[i], SBW_REAL);
        if (v == NULL) return fmi2Error;
        value[i] = *real_at(sbw_data(s->m), v);
    }
    return fmi2OK;
}

SBW_EXPORT fmi2Status fmi2GetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                     fmi2Integer value[]) {
    ENTER("fmi2GetInteger", READABLE);
    CHECK_ARRAYS("fmi2GetInteger");
    for (size_t i = 0; i < nvr; i++) {
        const sbw_variable *v = variable(s, "fmi2GetInteger", vr[i], SBW_INTEGER);
        if (v == NULL) return fmi2Error;
        value[i] = *int_at(sbw_data(s->m), v);
    }
    return fmi2OK;
}

SBW_EXPORT fmi2Status fmi2GetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                     fmi2Boolean value[]) {
    ENTER("fmi2GetBoolean", READABLE);
    CHECK_ARRAYS("fmi2GetBoolean");
    for (size_t i = 0; i < nvr; i++) {
        const sbw_variable *v = variable(s, "fmi2GetBoolean", vr[i], SBW_BOOLEAN);
        if (v == NULL) return fmi2Error;
        value[i] = *int_at(sbw_data(s->m), v) ? fmi2True : fmi2False;
    }
    return fmi2OK;
}

SBW_EXPORT fmi2Status fmi2GetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                    fmi2String value[]) {
    ENTER("fmi2GetString", READABLE);
    CHECK_ARRAYS("fmi2GetString");
    for (size_t i = 0; i < nvr; i++) {
        const sbw_variable *v = variable(s, "fmi2GetString", vr[i], SBW_STRING);
        if (v == NULL) return fmi2Error;
        value[i] = string_at(sbw_data(s->m), v); /* valid until the next call on this instance */
    }
    return fmi2OK;
}

SBW_EXPORT fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                  const fmi2Real value[]) {
    ENTER("fmi2SetReal", WRITABLE);
    CHECK_ARRAYS("fmi2SetReal");
    for (size_t i = 0; i < nvr; i++) /* all or nothing: every reference checked first */
        if (settable(s, "fmi2SetReal", vr[i], SBW_REAL) == NULL) return fmi2Error;
    for (size_t i = 0; i < nvr; i++) *real_at(sbw_data(s->m), &SBW_VARIABLES[vr[i]]) = value[i];
    return fmi2OK;
}

SBW_EXPORT fmi2Status fmi2SetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                     const fmi2Integer value[]) {
    ENTER("fmi2SetInteger", WRITABLE);
    CHECK_ARRAYS("fmi2SetInteger");
    for (size_t i = 0; i < nvr; i++)
        if (settable(s, "fmi2SetInteger", vr[i], SBW_INTEGER) == NULL) return fmi2Error;
    for (size_t i = 0; i < nvr; i++) *int_at(sbw_data(s->m), &SBW_VARIABLES[vr[i]]) = value[i];
    return fmi2OK;
}

SBW_EXPORT fmi2Status fmi2SetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                     const fmi2Boolean value[]) {
    ENTER("fmi2SetBoolean", WRITABLE);
    CHECK_ARRAYS("fmi2SetBoolean");
    for (size_t i = 0; i < nvr; i++)
        if (settable(s, "fmi2SetBoolean", vr[i], SBW_BOOLEAN) == NULL) return fmi2Error;
    for (size_t i = 0; i < nvr; i++) *int_at(sbw_data(s->m), &SBW_VARIABLES[vr[i]]) = value[i] != fmi2False;
    return fmi2OK;
}

SBW_EXPORT fmi2Status fmi2SetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                    const fmi2String value[]) {
    ENTER("fmi2SetString", WRITABLE);
    CHECK_ARRAYS("fmi2SetString");
    for (size_t i = 0; i < nvr; i++) {
        const sbw_variable *v = settable(s, "fmi2SetString", vr[i], SBW_STRING);
        if (v == NULL) return fmi2Error;
        if (value[i] == NULL) return fail(s, "fmi2SetString", "a NULL string for '%s'", v->name);
        if (strlen(value[i]) >= v->size)
            return fail(s, "fmi2SetString", "the string for '%s' has %lu bytes: allowed at most %lu", v->name,
                        (unsigned long)strlen(value[i]), (unsigned long)(v->size - 1));
    }
    for (size_t i = 0; i < nvr; i++) {
        char *target = string_at(sbw_data(s->m), &SBW_VARIABLES[vr[i]]);
        if (target != value[i]) memmove(target, value[i], strlen(value[i]) + 1); /* may be our own */
    }
    return fmi2OK;
}

/* --- co-simulation ------------------------------------------------------------------------- */


SBW_EXPORT fmi2Status fmi2DoStep(fmi2Component c, fmi2Real currentCommunicationPoint,
                                 fmi2Real communicationStepSize, fmi2Boolean noSetFMUStatePriorToCurrentPoint) {
    const sbw_variable *bad;
    double expected, spacing, tolerance;
    char a[32], b[32], why[600];
    ENTER("fmi2DoStep", 1u << SBW_STEP_COMPLETE);
    (void)noSetFMUStatePriorToCurrentPoint;
    if (!(isfinite(communicationStepSize) && 0.0 < communicationStepSize &&
          communicationStepSize <= SBW_MAX_STEP_SIZE))
        return fail(s, "fmi2DoStep", "communication step size %s s must be > 0 and at most %s s "
                    "(max_step_size, the bound on one step)", repr(communicationStepSize, a),
                    repr(SBW_MAX_STEP_SIZE, b));
    expected = s->m->time;
    spacing = nextafter(fabs(expected), HUGE_VAL) - fabs(expected);
    if (!(communicationStepSize >= STEP_ULPS * spacing)) {
        char c[32];
        return fail(s, "fmi2DoStep", "communication step size %s s cannot advance the time %s s: doubles there "
                    "are %s s apart and a step must span at least 256 of them (%s s); start nearer t = 0",
                    repr(communicationStepSize, a), repr(expected, b), repr(spacing, c),
                    repr(STEP_ULPS * spacing, why));
    }
    tolerance = TIME_TOLERANCE + TIME_ULPS * spacing;
    if (!(fabs(currentCommunicationPoint - expected) <= tolerance)) { /* NaN and inf included */
        char c[32];
        return fail(s, "fmi2DoStep", "communication point %s does not match the end of the last step %s "
                    "within %s s (restore an FMU state to go back in time)", repr(currentCommunicationPoint, a),
                    repr(expected, b), repr(tolerance, c));
    }
    if (SBW_MODEL.step(sbw_data(s->m), s->cache, currentCommunicationPoint, communicationStepSize, why, sizeof why))
        return fail(s, "fmi2DoStep", "step at t=%s failed: %s", repr(currentCommunicationPoint, a), why);
    if ((bad = not_finite_output(sbw_data(s->m))) != NULL)
        return fail(s, "fmi2DoStep", "output '%s' is %s after the step at t=%s", bad->name,
                    repr(*real_at(sbw_data(s->m), bad), b), repr(currentCommunicationPoint, a));
    s->m->time = currentCommunicationPoint + communicationStepSize;
    return fmi2OK;
}
SBW_EXPORT fmi2Status fmi2CancelStep(fmi2Component c) {
    ENTER("fmi2CancelStep", ALL_STATES);
    return fail(s, "fmi2CancelStep", "this FMU never returns fmi2Pending: there is no step to cancel");
}

SBW_EXPORT fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                                  const fmi2Integer order[], const fmi2Real value[]) {
    ENTER("fmi2SetRealInputDerivatives", ALL_STATES);
    (void)vr, (void)nvr, (void)order, (void)value;
    return fail(s, "fmi2SetRealInputDerivatives", "canInterpolateInputs is false: inputs are held over a step");
}

SBW_EXPORT fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                                   const fmi2Integer order[], fmi2Real value[]) {
    ENTER("fmi2GetRealOutputDerivatives", ALL_STATES);
    (void)vr, (void)nvr, (void)order, (void)value;
    return fail(s, "fmi2GetRealOutputDerivatives", "maxOutputDerivativeOrder is 0");
}

SBW_EXPORT fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference vUnknown_ref[],
                                                   size_t nUnknown, const fmi2ValueReference vKnown_ref[],
                                                   size_t nKnown, const fmi2Real dvKnown[], fmi2Real dvUnknown[]) {
    ENTER("fmi2GetDirectionalDerivative", ALL_STATES);
    (void)vUnknown_ref, (void)nUnknown, (void)vKnown_ref, (void)nKnown, (void)dvKnown, (void)dvUnknown;
    return fail(s, "fmi2GetDirectionalDerivative", "providesDirectionalDerivative is false");
}

SBW_EXPORT fmi2Status fmi2GetStatus(fmi2Component c, const fmi2StatusKind kind, fmi2Status *value) {
    sbw_instance *s = live(c);
    (void)kind;
    (void)value;
    return s == NULL ? fmi2Error : fmi2Discard; /* no asynchronous step: nothing to report */
}

SBW_EXPORT fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind kind, fmi2Real *value) {
    sbw_instance *s = live(c);
    if (s == NULL) return fmi2Error;
    if (kind == fmi2LastSuccessfulTime && value != NULL) {
        *value = s->m->time;
        return fmi2OK;
    }
    return fmi2Discard;
}

SBW_EXPORT fmi2Status fmi2GetIntegerStatus(fmi2Component c, const fmi2StatusKind kind, fmi2Integer *value) {
    (void)kind;
    (void)value;
    return live(c) == NULL ? fmi2Error : fmi2Discard;
}

SBW_EXPORT fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind kind, fmi2Boolean *value) {
    sbw_instance *s = live(c);
    if (s == NULL) return fmi2Error;
    if (kind == fmi2Terminated && value != NULL) {
        *value = fmi2False; /* the FMU never asks to end the simulation */
        return fmi2OK;
    }
    return fmi2Discard;
}

SBW_EXPORT fmi2Status fmi2GetStringStatus(fmi2Component c, const fmi2StatusKind kind, fmi2String *value) {
    (void)kind;
    (void)value;
    return live(c) == NULL ? fmi2Error : fmi2Discard;
}

/* --- FMU states ---------------------------------------------------------------------------- */

/* the refusal of a handle that is not a live state of this FMU */
#define NOT_A_STATE "not a live FMU state of %s (freed already, never one, or another FMU's)"

SBW_EXPORT fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *FMUstate) {
    sbw_snapshot *copy;
    ENTER("fmi2GetFMUstate", ALL_STATES);
    if (FMUstate == NULL) return fail(s, "fmi2GetFMUstate", "NULL pointer for the state");
    copy = *FMUstate != NULL ? sbw_state_check(*FMUstate) : NULL;
    if (copy == NULL) copy = sbw_state_new();
    if (copy == NULL) return fail(s, "fmi2GetFMUstate", "out of memory");
    sbw_snapshot_copy(copy, s->m); /* an existing state of ours is overwritten, as the standard allows */
    *FMUstate = copy;
    return fmi2OK;
}

SBW_EXPORT fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate FMUstate) {
    const sbw_snapshot *m;
    char why[600];
    ENTER("fmi2SetFMUstate", ALL_STATES);
    m = sbw_state_check(FMUstate);
    if (m == NULL) return fail(s, "fmi2SetFMUstate", NOT_A_STATE, SBW_MODEL_IDENTIFIER);
    /* the model's cache must be that of the state's parameters: kept if it is, else rebuilt by
     * init on a copy of the state (cache_of, which then holds those parameters) */
    if (m->initialized && SBW_MODEL.release != NULL &&
        !(s->has_cache && same_parameters(sbw_const_data(m), sbw_const_data(s->cache_of)))) {
        sbw_snapshot_copy(s->cache_of, m);
        if (init_model(s, s->cache_of, why, sizeof why))
            return fail(s, "fmi2SetFMUstate", "the model cannot be rebuilt from the state's parameters: %s", why);
    }
    sbw_snapshot_copy(s->m, m);
    return fmi2OK;
}

SBW_EXPORT fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *FMUstate) {
    ENTER("fmi2FreeFMUstate", ALL_STATES);
    if (FMUstate == NULL || *FMUstate == NULL) return fmi2OK;
    if (sbw_state_check(*FMUstate) == NULL)
        return fail(s, "fmi2FreeFMUstate", NOT_A_STATE, SBW_MODEL_IDENTIFIER);
    sbw_state_free(*FMUstate);
    *FMUstate = NULL;
    return fmi2OK;
}

SBW_EXPORT fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate FMUstate, size_t *size) {
    const sbw_snapshot *m;
    ENTER("fmi2SerializedFMUstateSize", ALL_STATES);
    m = sbw_state_check(FMUstate);
    if (m == NULL || size == NULL)
        return fail(s, "fmi2SerializedFMUstateSize", NOT_A_STATE, SBW_MODEL_IDENTIFIER);
    *size = sbw_state_size(m);
    return fmi2OK;
}

SBW_EXPORT fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate FMUstate, fmi2Byte serializedState[],
                                            size_t size) {
    const sbw_snapshot *m;
    ENTER("fmi2SerializeFMUstate", ALL_STATES);
    m = sbw_state_check(FMUstate);
    if (m == NULL) return fail(s, "fmi2SerializeFMUstate", NOT_A_STATE, SBW_MODEL_IDENTIFIER);
    if (serializedState == NULL || size < sbw_state_size(m))
        return fail(s, "fmi2SerializeFMUstate", "the buffer of %lu bytes is smaller than the state's %lu",
                    (unsigned long)size, (unsigned long)sbw_state_size(m));
    sbw_state_write(m, (unsigned char *)serializedState);
    return fmi2OK;
}

SBW_EXPORT fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte serializedState[], size_t size,
                                              fmi2FMUstate *FMUstate) {
    char why[700];
    sbw_snapshot *m;
    ENTER("fmi2DeSerializeFMUstate", ALL_STATES);
    if (FMUstate == NULL || (serializedState == NULL && size > 0))
        return fail(s, "fmi2DeSerializeFMUstate", "NULL pointer for the bytes or the state");
    m = sbw_state_new();
    if (m == NULL) return fail(s, "fmi2DeSerializeFMUstate", "out of memory");
    if (sbw_state_read(m, (const unsigned char *)serializedState, size, why, sizeof why)) {
        sbw_state_free(m);
        return refuse_call(s, "fmi2DeSerializeFMUstate", "refused the serialized state: %s", why);
    }
    *FMUstate = m;
    return fmi2OK;
}
