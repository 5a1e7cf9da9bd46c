/*
 * A seeded fuzz of one native FMU's FMI 2.0 functions, compiled together with the FMU's shipped
 * sources (its sources/ folder) under AddressSanitizer and UndefinedBehaviorSanitizer by
 * tests/test_native_fuzz.py.
 *
 *   fuzz_host SEED CALLS MUTATIONS
 *
 * 1. CALLS random calls in random order on up to MAX_INSTANCES instances and MAX_STATES FMU
 *    states: instantiate (good and bad GUIDs, types, names, callbacks) and free, setup, enter and
 *    exit initialization, sets and gets of every type on valid and invalid value references
 *    (n = 0..many, NULL arrays with n > 0, which the FMI layer checks), values with NaN, inf,
 *    denormals and huge ones, strings with bytes that are not UTF-8 and longer than allowed,
 *    doStep at good and bad times and sizes, get/set/free/serialize/deserialize of FMU states,
 *    reset, terminate, the status functions, and all of them also on NULL and freed handles
 *    (the layer finds those missing from its registry of live handles).
 * 2. MUTATIONS serialized states, each a mutation of a state serialized after some steps (or
 *    before initialization, or after a failure): bits flipped, cut short, grown, random bytes,
 *    and, under a recomputed payload length and CRC-32 so that they reach the payload's reader,
 *    flips, cuts, insertions and hostile values in the state's items (sbw_state.c's layout,
 *    walked here with the FMU's variable table). Each is deserialized; an accepted one is set,
 *    stepped, read, serialized again (the same bytes) and freed.
 *
 * The host knows the FMU's table (sbw_variables.h: the value references, types and ranges) and
 * keeps the state chart of each instance as far as it can tell it; it checks that every status
 * is one of fmi2OK .. fmi2Fatal, that a call outside the state chart or on a dead handle is
 * refused with fmi2Error, that the Real outputs are finite after a step, that a string read is
 * within its capacity, and that a state it serialized deserializes. A broken rule prints
 * "violation: ..." to stderr and exits 2. The last line on stdout is the counts as JSON.
 * Uses only its own PRNG (splitmix64), so a seed gives the same run on every machine.
 */
#include <float.h>
#include <limits.h>
#include <math.h>
#include <stdarg.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi2_types.h"
#include "sbw_variables.h" /* the FMU's table: SBW_VARIABLES, SBW_GUID, SBW_MODEL (sbw_fmu.h) */

fmi2GetTypesPlatformTYPE fmi2GetTypesPlatform;
fmi2GetVersionTYPE fmi2GetVersion;
fmi2SetDebugLoggingTYPE fmi2SetDebugLogging;
fmi2InstantiateTYPE fmi2Instantiate;
fmi2FreeInstanceTYPE fmi2FreeInstance;
fmi2SetupExperimentTYPE fmi2SetupExperiment;
fmi2EnterInitializationModeTYPE fmi2EnterInitializationMode;
fmi2ExitInitializationModeTYPE fmi2ExitInitializationMode;
fmi2TerminateTYPE fmi2Terminate;
fmi2ResetTYPE fmi2Reset;
fmi2GetRealTYPE fmi2GetReal;
fmi2GetIntegerTYPE fmi2GetInteger;
fmi2GetBooleanTYPE fmi2GetBoolean;
fmi2GetStringTYPE fmi2GetString;
fmi2SetRealTYPE fmi2SetReal;
fmi2SetIntegerTYPE fmi2SetInteger;
fmi2SetBooleanTYPE fmi2SetBoolean;
fmi2SetStringTYPE fmi2SetString;
fmi2GetFMUstateTYPE fmi2GetFMUstate;
fmi2SetFMUstateTYPE fmi2SetFMUstate;
fmi2FreeFMUstateTYPE fmi2FreeFMUstate;
fmi2SerializedFMUstateSizeTYPE fmi2SerializedFMUstateSize;
fmi2SerializeFMUstateTYPE fmi2SerializeFMUstate;
fmi2DeSerializeFMUstateTYPE fmi2DeSerializeFMUstate;
fmi2GetDirectionalDerivativeTYPE fmi2GetDirectionalDerivative;
fmi2SetRealInputDerivativesTYPE fmi2SetRealInputDerivatives;
fmi2GetRealOutputDerivativesTYPE fmi2GetRealOutputDerivatives;
fmi2DoStepTYPE fmi2DoStep;
fmi2CancelStepTYPE fmi2CancelStep;
fmi2GetStatusTYPE fmi2GetStatus;
fmi2GetRealStatusTYPE fmi2GetRealStatus;
fmi2GetIntegerStatusTYPE fmi2GetIntegerStatus;
fmi2GetBooleanStatusTYPE fmi2GetBooleanStatus;
fmi2GetStringStatusTYPE fmi2GetStringStatus;

#define MAX_INSTANCES 3
#define MAX_STATES 6
#define MAX_STALE 8
#define MAX_N 300          /* values in one get or set */
#define MAX_STRING 5000    /* bytes of a random string */
#define MAX_BYTES (1 << 16) /* of a serialized state (the largest is a few kB) */
#define H 1e-3             /* s, the usual step */

/* the FMI states as sbw_state.h numbers them; UNKNOWN: the host cannot tell (a forged state) */
enum { INSTANTIATED, INITIALIZATION, STEP_COMPLETE, STEP_FAILED, TERMINATED, ERROR, UNKNOWN = -1 };
#define ALL 0x3Fu
#define READABLE ((1u << INITIALIZATION) | (1u << STEP_COMPLETE) | (1u << STEP_FAILED) | (1u << TERMINATED) | \
                  (1u << ERROR))
#define WRITABLE ((1u << INSTANTIATED) | (1u << INITIALIZATION) | (1u << STEP_COMPLETE))

/* --- the PRNG: splitmix64 ----------------------------------------------------------------- */

static uint64_t SEED_STATE;

static uint64_t next64(void) {
    uint64_t z = (SEED_STATE += 0x9E3779B97F4A7C15ull);
    z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9ull;
    z = (z ^ (z >> 27)) * 0x94D049BB133111EBull;
    return z ^ (z >> 31);
}

static size_t below(size_t n) { return n == 0 ? 0 : (size_t)(next64() % n); }
static int chance(unsigned percent) { return below(100) < percent; }
static double uniform(double a, double b) { return a + (b - a) * ((double)(next64() >> 11) / 9007199254740992.0); }

/* --- counts and checks ------------------------------------------------------------------- */

static struct {
    unsigned long iterations, calls, by_status[5], refused, expected_refusals, null_or_freed;
    unsigned long instantiated, instantiate_refused, steps, steps_ok, states_got, serialized;
    unsigned long mutations, states_accepted, states_refused, accepted_set, accepted_stepped, logs;
} N;

static void violation(const char *format, ...) {
    va_list args;
    fprintf(stderr, "violation: ");
    va_start(args, format);
    vfprintf(stderr, format, args);
    va_end(args);
    fprintf(stderr, " (after %lu calls)\n", N.calls);
    exit(2);
}

static fmi2Status seen(fmi2Status status, const char *function) {
    N.calls++;
    if ((unsigned)status > (unsigned)fmi2Fatal) violation("%s returned the status %d", function, (int)status);
    N.by_status[status]++;
    if (status != fmi2OK) N.refused++;
    return status;
}

static char ENVIRONMENT; /* the componentEnvironment handed to the FMU: its address */

static void logger(fmi2ComponentEnvironment env, fmi2String name, fmi2Status status, fmi2String category,
                   fmi2String message, ...) {
    char text[4096];
    va_list args;
    if (env != NULL && env != &ENVIRONMENT) violation("a logger call with a foreign environment");
    if (name == NULL || category == NULL || message == NULL) violation("a logger call with a NULL string");
    if ((unsigned)status > (unsigned)fmi2Fatal) violation("a log message with the status %d", (int)status);
    va_start(args, message); /* the message is a format without arguments: every '%' doubled */
    vsnprintf(text, sizeof text, message, args);
    va_end(args);
    N.logs++;
}

/* --- the handles ---------------------------------------------------------------------------- */

typedef struct {
    fmi2Component c;
    int state; /* as the host tracks it, or UNKNOWN */
} instance;

typedef struct {
    fmi2FMUstate s;
    int state; /* the FMI state it holds, or UNKNOWN */
} fmu_state;

static instance I[MAX_INSTANCES];
static fmu_state S[MAX_STATES];
static void *STALE_I[MAX_STALE], *STALE_S[MAX_STALE]; /* freed handles */

static void forget_stale(void **stale, const void *handle) { /* a new handle at a freed address */
    for (int i = 0; i < MAX_STALE; i++)
        if (stale[i] == handle) stale[i] = NULL;
}

static void remember_stale(void **stale, void *handle) { stale[below(MAX_STALE)] = handle; }

/* a call's status against the tracked state: outside `allowed` it must be fmi2Error; an error
 * puts the instance in the state error */
static void charted(instance *x, const char *function, unsigned allowed, fmi2Status status) {
    if (x->state != UNKNOWN && !(allowed & (1u << x->state))) {
        N.expected_refusals++;
        if (status != fmi2Error) violation("%s returned %d in the state %d", function, (int)status, x->state);
    }
    if (status == fmi2Error) x->state = ERROR;
    else if (status != fmi2OK) x->state = UNKNOWN;
}

/* a dead handle (NULL or freed) must be refused */
static void dead(const char *function, fmi2Status status) {
    N.null_or_freed++;
    if (status != fmi2Error) violation("%s on a NULL or freed instance returned %d", function, (int)status);
}

/* --- values ------------------------------------------------------------------------------- */

static double hostile_double(void) {
    uint64_t bits;
    double x;
    switch (below(14)) {
    case 0: return NAN;
    case 1: return -NAN;
    case 2: return INFINITY;
    case 3: return -INFINITY;
    case 4: return 0.0;
    case 5: return -0.0;
    case 6: return DBL_MIN / 4.0; /* denormal */
    case 7: return -nextafter(0.0, 1.0);
    case 8: return DBL_MAX;
    case 9: return -DBL_MAX;
    case 10: return 1e300;
    case 11: return -1e17;
    case 12: return uniform(-1e6, 1e6);
    default:
        bits = next64();
        memcpy(&x, &bits, sizeof x);
        return x; /* any bits: NaNs with payloads included */
    }
}

static double real_value(const sbw_variable *v) {
    switch (below(10)) {
    case 0: case 1: case 2: return hostile_double();
    case 3: case 4: return v->start * uniform(0.5, 1.5);
    case 5:
        if (v->has_low && v->has_high) return uniform(v->low, v->high);
        return v->start + uniform(-1.0, 1.0);
    case 6: return v->has_low ? v->low : v->start;
    case 7: return v->has_high ? v->high : v->start;
    default: return v->start;
    }
}

static int int_value(const sbw_variable *v) {
    switch (below(8)) {
    case 0: return INT_MIN;
    case 1: return INT_MAX;
    case 2: return (int)(int32_t)(uint32_t)next64();
    case 3: return -1;
    case 4: return v->choices != NULL && v->n_choices > 0 ? atoi(v->choices[below((size_t)v->n_choices)])
                                                          : (int)v->start + 1;
    default: return (int)v->start;
    }
}

static int bool_value(void) {
    switch (below(6)) {
    case 0: return 2;
    case 1: return -1;
    case 2: return INT_MIN;
    case 3: return fmi2True;
    default: return fmi2False;
    }
}

/* a random string into buf (at least MAX_STRING + 1 bytes): mostly of about the variable's
 * capacity, with bytes that are not UTF-8, '%' conversions, or a start string with a few bytes
 * changed (a table that almost parses) */
static const char *string_value(const sbw_variable *v, char *buf) {
    static const char PIECES[] = "0123456789.,:-+eE naifINF%s%n\xff\xc3(\x80";
    size_t n, capacity = v != NULL ? v->size : 64;
    const char *start = v != NULL && v->start_string != NULL ? v->start_string : "";
    switch (below(8)) {
    case 0: return "";
    case 1: return start;
    case 2:
        if (v != NULL && v->choices != NULL && v->n_choices > 0) return v->choices[below((size_t)v->n_choices)];
        return "%s%n%d%%";
    case 3: /* the start string with changes */
        n = strlen(start) < MAX_STRING ? strlen(start) : MAX_STRING;
        memcpy(buf, start, n);
        buf[n] = '\0';
        for (int k = (int)below(4); k >= 0 && n > 0; k--) buf[below(n)] = PIECES[below(sizeof PIECES - 1)];
        if (chance(30) && n > 0) buf[below(n)] = '\0';
        return buf;
    case 4: n = below(MAX_STRING); break;
    default: n = below(capacity + 8 < MAX_STRING ? capacity + 8 : MAX_STRING); break;
    }
    for (size_t i = 0; i < n; i++) {
        unsigned char b = chance(50) ? (unsigned char)PIECES[below(sizeof PIECES - 1)]
                                     : (unsigned char)(1 + below(255));
        buf[i] = (char)b;
    }
    buf[n] = '\0';
    return buf;
}

/* value references: of `type` (settable ones if `settable`), of any type, or unknown */
static fmi2ValueReference BY_TYPE[4][SBW_N_VARIABLES], SETTABLE[4][SBW_N_VARIABLES];
static size_t N_BY_TYPE[4], N_SETTABLE[4];

static fmi2ValueReference some_vr(int type, int settable) {
    size_t n = settable ? N_SETTABLE[type] : N_BY_TYPE[type];
    unsigned r = (unsigned)below(100);
    if (r < 85 && n > 0) return settable ? SETTABLE[type][below(n)] : BY_TYPE[type][below(n)];
    if (r < 94) return (fmi2ValueReference)below(SBW_N_VARIABLES);
    if (r < 97) return (fmi2ValueReference)(SBW_N_VARIABLES + below(4));
    return (fmi2ValueReference)(uint32_t)next64();
}

static size_t some_n(void) {
    unsigned r = (unsigned)below(100);
    if (r < 8) return 0;
    if (r < 85) return 1 + below(8);
    return below(MAX_N + 1);
}

/* --- the FMI calls, on a slot or a dead handle --------------------------------------------- */

static const fmi2CallbackFunctions CALLBACKS = {logger, NULL, NULL, NULL, NULL},
    WITH_ENVIRONMENT = {logger, NULL, NULL, NULL, &ENVIRONMENT};
static const fmi2CallbackFunctions NO_LOGGER = {NULL, NULL, NULL, NULL, NULL};
static char NAME[MAX_STRING + 1], TEXT[MAX_N][MAX_STRING + 1]; /* strings handed to the FMU */

/* an instance to call: a live slot (x set), or a dead handle (x NULL) */
static fmi2Component target(instance **x) {
    size_t k = below(MAX_INSTANCES);
    *x = NULL;
    if (I[k].c != NULL && !chance(4)) {
        *x = &I[k];
        return I[k].c;
    }
    for (int tries = 0; tries < 4; tries++) {
        size_t j = below(MAX_INSTANCES);
        if (I[j].c != NULL && !chance(10)) {
            *x = &I[j];
            return I[j].c;
        }
    }
    return chance(50) ? NULL : STALE_I[below(MAX_STALE)];
}

static void do_instantiate(void) {
    size_t k = below(MAX_INSTANCES);
    int good_guid = chance(85), good_type = chance(90);
    const char *guid = good_guid ? SBW_GUID : chance(30) ? NULL : string_value(NULL, TEXT[0]);
    const char *name = chance(5) ? NULL : chance(60) ? "fuzz" : string_value(NULL, NAME);
    const fmi2CallbackFunctions *cb = chance(90) ? (chance(50) ? &CALLBACKS : &WITH_ENVIRONMENT)
                                                 : chance(50) ? &NO_LOGGER : NULL;
    fmi2Component c;
    if (I[k].c != NULL) {
        fmi2FreeInstance(I[k].c);
        N.calls++;
        remember_stale(STALE_I, I[k].c);
        I[k].c = NULL;
    }
    c = fmi2Instantiate(name, good_type ? fmi2CoSimulation : fmi2ModelExchange, guid, chance(50) ? NULL : "file:///",
                        cb, (fmi2Boolean)below(2), chance(30) ? fmi2True : fmi2False);
    N.calls++;
    if (good_guid && good_type && c == NULL) violation("fmi2Instantiate refused good arguments");
    if (!(good_guid && good_type) && c != NULL)
        violation("fmi2Instantiate accepted a bad GUID or type");
    if (c == NULL) {
        N.instantiate_refused++;
        return;
    }
    N.instantiated++;
    forget_stale(STALE_I, c);
    I[k].c = c;
    I[k].state = INSTANTIATED;
}

static void do_free(void) {
    instance *x;
    fmi2Component c = target(&x);
    fmi2FreeInstance(c); /* a dead handle is ignored */
    N.calls++;
    if (x != NULL) {
        remember_stale(STALE_I, c);
        x->c = NULL;
    }
}

#define CALL(function, allowed, expression)                \
    do {                                                   \
        fmi2Status status_ = seen((expression), function); \
        if (x != NULL) charted(x, function, allowed, status_); \
        else dead(function, status_);                      \
        last = status_;                                    \
    } while (0)

static double start_time(void) {
    switch (below(10)) {
    case 0: return hostile_double();
    case 1: return uniform(-100.0, 100.0);
    case 2: return 1e15;
    default: return 0.0;
    }
}

static void do_setup_init(void) {
    instance *x;
    fmi2Component c = target(&x);
    fmi2Status last;
    unsigned which = (unsigned)below(3);
    if (which == 0)
        CALL("fmi2SetupExperiment", 1u << INSTANTIATED,
             fmi2SetupExperiment(c, (fmi2Boolean)below(2), hostile_double(), start_time(), (fmi2Boolean)below(2),
                                 hostile_double()));
    else if (which == 1) {
        CALL("fmi2EnterInitializationMode", 1u << INSTANTIATED, fmi2EnterInitializationMode(c));
        if (x != NULL && last == fmi2OK) x->state = INITIALIZATION;
    } else {
        CALL("fmi2ExitInitializationMode", 1u << INITIALIZATION, fmi2ExitInitializationMode(c));
        if (x != NULL && last == fmi2OK) x->state = STEP_COMPLETE;
    }
}

static fmi2ValueReference VR[MAX_N];
static fmi2Real REAL[MAX_N];
static fmi2Integer INT[MAX_N];
static fmi2Boolean BOOL[MAX_N];
static fmi2String STR[MAX_N];

/* a set (set != 0) or a get of one type, on valid and invalid value references */
static void do_values(int set) {
    instance *x;
    fmi2Component c = target(&x);
    fmi2Status last;
    int type = (int)below(4);
    size_t n = some_n();
    int null_vr = chance(3), null_value = chance(3);
    const fmi2ValueReference *vr = null_vr ? NULL : VR;
    for (size_t i = 0; i < n; i++) {
        const sbw_variable *v;
        VR[i] = some_vr(type, set);
        v = VR[i] < SBW_N_VARIABLES && SBW_VARIABLES[VR[i]].type == type ? &SBW_VARIABLES[VR[i]] : NULL;
        if (!set) continue;
        if (type == SBW_REAL) REAL[i] = v != NULL ? real_value(v) : hostile_double();
        else if (type == SBW_INTEGER) INT[i] = v != NULL ? int_value(v) : 7;
        else if (type == SBW_BOOLEAN) BOOL[i] = bool_value();
        else STR[i] = chance(2) ? NULL : string_value(v, TEXT[i]);
    }
    if (set && type == SBW_REAL) CALL("fmi2SetReal", WRITABLE, fmi2SetReal(c, vr, n, null_value ? NULL : REAL));
    else if (set && type == SBW_INTEGER)
        CALL("fmi2SetInteger", WRITABLE, fmi2SetInteger(c, vr, n, null_value ? NULL : INT));
    else if (set && type == SBW_BOOLEAN)
        CALL("fmi2SetBoolean", WRITABLE, fmi2SetBoolean(c, vr, n, null_value ? NULL : BOOL));
    else if (set) CALL("fmi2SetString", WRITABLE, fmi2SetString(c, vr, n, null_value ? NULL : STR));
    else if (type == SBW_REAL) CALL("fmi2GetReal", READABLE, fmi2GetReal(c, vr, n, null_value ? NULL : REAL));
    else if (type == SBW_INTEGER)
        CALL("fmi2GetInteger", READABLE, fmi2GetInteger(c, vr, n, null_value ? NULL : INT));
    else if (type == SBW_BOOLEAN)
        CALL("fmi2GetBoolean", READABLE, fmi2GetBoolean(c, vr, n, null_value ? NULL : BOOL));
    else CALL("fmi2GetString", READABLE, fmi2GetString(c, vr, n, null_value ? NULL : STR));
    if (n > 0 && (null_vr || null_value) && last != fmi2Error)
        violation("%s with a NULL array returned %d", set ? "a set" : "a get", (int)last);
    if (set || last != fmi2OK || null_value) return;
    for (size_t i = 0; i < n; i++) {
        if (type == SBW_STRING && (STR[i] == NULL || strlen(STR[i]) >= SBW_VARIABLES[VR[i]].size))
            violation("fmi2GetString gave '%s' a string beyond its capacity", SBW_VARIABLES[VR[i]].name);
        if (type == SBW_BOOLEAN && BOOL[i] != fmi2True && BOOL[i] != fmi2False)
            violation("fmi2GetBoolean gave %d", BOOL[i]);
    }
}

/* the Real outputs after a step: finite */
static void check_outputs(fmi2Component c) {
    fmi2Real out[SBW_N_REAL_OUTPUTS];
    fmi2ValueReference vr[SBW_N_REAL_OUTPUTS];
    for (int i = 0; i < SBW_N_REAL_OUTPUTS; i++) vr[i] = SBW_REAL_OUTPUTS[i];
    if (seen(fmi2GetReal(c, vr, SBW_N_REAL_OUTPUTS, out), "fmi2GetReal") != fmi2OK)
        violation("the Real outputs cannot be read after a step");
    for (int i = 0; i < SBW_N_REAL_OUTPUTS; i++)
        if (!isfinite(out[i])) violation("output '%s' is not finite after a step", SBW_VARIABLES[vr[i]].name);
}

static double step_size(void) {
    switch (below(20)) {
    case 0: return hostile_double();
    case 1: return uniform(0.0, SBW_MAX_STEP_SIZE * 0.05);
    case 2: return SBW_MAX_STEP_SIZE * uniform(0.9, 1.1);
    case 3: return 1e-9;
    case 4: return -H;
    default: return H * (double)(1 + below(5));
    }
}

/* one step of a live instance at its own time; fmi2OK or the failure */
static fmi2Status step_at_its_time(instance *x, double h) {
    fmi2Real t = NAN;
    fmi2Status last;
    fmi2Component c = x->c;
    seen(fmi2GetRealStatus(c, fmi2LastSuccessfulTime, &t), "fmi2GetRealStatus");
    N.steps++;
    CALL("fmi2DoStep", 1u << STEP_COMPLETE, fmi2DoStep(c, t, h, fmi2False));
    if (last == fmi2OK) {
        N.steps_ok++;
        check_outputs(c);
        if (x->state == UNKNOWN) x->state = STEP_COMPLETE;
    }
    return last;
}

static void do_step(void) {
    instance *x;
    fmi2Component c = target(&x);
    fmi2Status last;
    fmi2Real t = 0.0;
    if (x != NULL && chance(85)) {
        step_at_its_time(x, step_size());
        return;
    }
    if (x != NULL) seen(fmi2GetRealStatus(c, fmi2LastSuccessfulTime, &t), "fmi2GetRealStatus");
    switch (below(6)) {
    case 0: t = hostile_double(); break;
    case 1: t += 1e-3; break;
    case 2: t -= 1e-3; break;
    case 3: t += 5e-10; break; /* within the tolerance */
    default: t = uniform(-10.0, 10.0); break;
    }
    N.steps++;
    CALL("fmi2DoStep", 1u << STEP_COMPLETE, fmi2DoStep(c, t, step_size(), (fmi2Boolean)below(2)));
    if (last == fmi2OK) {
        N.steps_ok++;
        check_outputs(c);
        if (x != NULL && x->state == UNKNOWN) x->state = STEP_COMPLETE;
    }
}

static void do_terminate_reset(void) {
    instance *x;
    fmi2Component c = target(&x);
    fmi2Status last;
    if (chance(50)) {
        CALL("fmi2Terminate", (1u << STEP_COMPLETE) | (1u << STEP_FAILED), fmi2Terminate(c));
        if (x != NULL && last == fmi2OK) x->state = TERMINATED;
    } else {
        CALL("fmi2Reset", ALL, fmi2Reset(c));
        if (x != NULL && last == fmi2OK) x->state = INSTANTIATED;
    }
}

static void do_misc(void) {
    instance *x;
    fmi2Component c = target(&x);
    fmi2Status last, status;
    fmi2Real r;
    fmi2Integer k;
    fmi2Boolean b;
    fmi2String s;
    fmi2StatusKind kind = (fmi2StatusKind)below(4);
    int null_value = chance(30);
    switch (below(9)) {
    case 0:
        STR[0] = "logAll";
        STR[1] = string_value(NULL, TEXT[1]);
        last = seen(fmi2SetDebugLogging(c, (fmi2Boolean)below(2), below(3), chance(50) ? STR : NULL),
                    "fmi2SetDebugLogging");
        if (x == NULL) dead("fmi2SetDebugLogging", last);
        break;
    case 1: CALL("fmi2CancelStep", ALL, fmi2CancelStep(c)); break;
    case 2:
        VR[0] = some_vr(SBW_REAL, 0);
        INT[0] = 1;
        CALL("fmi2SetRealInputDerivatives", ALL, fmi2SetRealInputDerivatives(c, VR, 1, INT, REAL));
        break;
    case 3:
        VR[0] = some_vr(SBW_REAL, 0);
        INT[0] = 1;
        CALL("fmi2GetRealOutputDerivatives", ALL, fmi2GetRealOutputDerivatives(c, VR, 1, INT, REAL));
        break;
    case 4:
        VR[0] = some_vr(SBW_REAL, 0);
        VR[1] = some_vr(SBW_REAL, 0);
        REAL[0] = 1.0;
        CALL("fmi2GetDirectionalDerivative", ALL, fmi2GetDirectionalDerivative(c, VR, 1, VR + 1, 1, REAL, REAL + 1));
        break;
    default: /* the status functions change nothing */
        if (below(4) == 0) status = fmi2GetStatus(c, kind, null_value ? NULL : &last);
        else if (below(3) == 0) status = fmi2GetRealStatus(c, kind, null_value ? NULL : &r);
        else if (below(2) == 0) status = fmi2GetIntegerStatus(c, kind, null_value ? NULL : &k);
        else if (below(2) == 0) status = fmi2GetBooleanStatus(c, kind, null_value ? NULL : &b);
        else status = fmi2GetStringStatus(c, kind, null_value ? NULL : &s);
        seen(status, "fmi2Get*Status");
        if (x == NULL) dead("fmi2Get*Status", status);
        if (strcmp(fmi2GetTypesPlatform(), "default") != 0 || strcmp(fmi2GetVersion(), "2.0") != 0)
            violation("fmi2GetTypesPlatform or fmi2GetVersion");
        break;
    }
}

static void set_inputs(fmi2Component c, double scale);

/* --- FMU states ---------------------------------------------------------------------------- */

static unsigned char BYTES[MAX_BYTES], AGAIN[MAX_BYTES];

/* a state handle to pass: a live slot (*k set), a freed one, or NULL */
static fmi2FMUstate state_target(int *k) {
    *k = (int)below(MAX_STATES);
    if (S[*k].s != NULL && !chance(10)) return S[*k].s;
    *k = -1;
    return chance(30) ? NULL : STALE_S[below(MAX_STALE)];
}

static void state_freed(void *handle) {
    for (int i = 0; i < MAX_STATES; i++)
        if (S[i].s == handle) S[i].s = NULL;
    remember_stale(STALE_S, handle);
}

static void state_made(int k, fmi2FMUstate s, int state) {
    if (S[k].s != NULL && S[k].s != s) violation("a state slot overwritten"); /* callers free first */
    forget_stale(STALE_S, s);
    S[k].s = s;
    S[k].state = state;
}

/* The bytes of a state pass through buffers malloc'd to exactly the size the FMU is given, so
 * that AddressSanitizer sees a read or write beyond it. */
static fmi2Status deserialize(fmi2Component c, const unsigned char *bytes, size_t n, fmi2FMUstate *s) {
    fmi2Status status;
    unsigned char *exact = bytes != NULL ? (unsigned char *)malloc(n > 0 ? n : 1) : NULL;
    if (bytes != NULL && exact == NULL) violation("out of memory");
    if (exact != NULL) memcpy(exact, bytes, n);
    status = fmi2DeSerializeFMUstate(c, (const fmi2Byte *)exact, n, s);
    free(exact);
    return status;
}

/* out: NULL, or at least n bytes */
static fmi2Status serialize_into(fmi2Component c, fmi2FMUstate s, unsigned char *out, size_t n) {
    fmi2Status status;
    unsigned char *exact = out != NULL ? (unsigned char *)calloc(n > 0 ? n : 1, 1) : NULL;
    if (out != NULL && exact == NULL) violation("out of memory");
    status = fmi2SerializeFMUstate(c, s, (fmi2Byte *)exact, n);
    if (exact != NULL) memcpy(out, exact, n);
    free(exact);
    return status;
}

/* serialize a live state into BYTES: its size, or 0 */
static size_t serialize(fmi2Component c, fmi2FMUstate s) {
    size_t n = 0;
    if (seen(fmi2SerializedFMUstateSize(c, s, &n), "fmi2SerializedFMUstateSize") != fmi2OK) return 0;
    if (n == 0 || n > MAX_BYTES) violation("a serialized state of %lu bytes", (unsigned long)n);
    if (seen(serialize_into(c, s, BYTES, n), "fmi2SerializeFMUstate") != fmi2OK) return 0;
    N.serialized++;
    return n;
}

static void do_states(void) {
    instance *x;
    fmi2Component c = target(&x);
    fmi2Status last;
    fmi2FMUstate s, kept;
    int k;
    size_t n;
    switch (below(6)) {
    case 0: /* get: into a new slot, over a live state of ours, over a freed handle */
        k = (int)below(MAX_STATES);
        s = S[k].s != NULL ? S[k].s : chance(20) ? STALE_S[below(MAX_STALE)] : NULL;
        kept = S[k].s;
        CALL("fmi2GetFMUstate", ALL, fmi2GetFMUstate(c, chance(3) ? NULL : &s));
        if (last == fmi2OK) { /* a live state of ours is overwritten, a freed handle replaced by a new one */
            N.states_got++;
            if (kept != NULL && s != kept) violation("fmi2GetFMUstate replaced a live state");
            S[k].s = NULL;
            state_made(k, s, x->state);
        }
        break;
    case 1: /* set */
        s = state_target(&k);
        CALL("fmi2SetFMUstate", ALL, fmi2SetFMUstate(c, s));
        if (k < 0 && last != fmi2Error) violation("fmi2SetFMUstate accepted a dead state");
        if (x != NULL && last == fmi2OK) x->state = S[k].state;
        break;
    case 2: /* free */
        s = state_target(&k);
        kept = s;
        if (chance(5)) CALL("fmi2FreeFMUstate", ALL, fmi2FreeFMUstate(c, NULL));
        else {
            CALL("fmi2FreeFMUstate", ALL, fmi2FreeFMUstate(c, &s));
            if (last == fmi2OK && kept != NULL) {
                if (k < 0) violation("fmi2FreeFMUstate freed a dead state");
                if (s != NULL) violation("fmi2FreeFMUstate left the handle set");
                state_freed(kept);
            }
        }
        break;
    case 3: /* the size and the bytes with a bad buffer */
        s = state_target(&k);
        if (chance(50)) {
            CALL("fmi2SerializedFMUstateSize", ALL, fmi2SerializedFMUstateSize(c, s, chance(10) ? NULL : &n));
        } else {
            n = below(64);
            CALL("fmi2SerializeFMUstate", ALL,
                 serialize_into(c, s, chance(30) ? NULL : BYTES, chance(30) ? MAX_BYTES : n));
        }
        break;
    default: /* a round trip: serialized, read back, the same bytes */
        s = state_target(&k);
        if (x == NULL || k < 0) {
            CALL("fmi2SerializeFMUstate", ALL, serialize_into(c, s, BYTES, MAX_BYTES));
            if (last != fmi2Error) violation("fmi2SerializeFMUstate of a dead handle returned %d", (int)last);
            break;
        }
        n = serialize(c, s);
        if (n == 0) {
            x->state = ERROR;
            break;
        }
        kept = NULL;
        if (seen(deserialize(c, BYTES, n, &kept), "fmi2DeSerializeFMUstate") != fmi2OK)
            violation("a state serialized by the FMU is refused");
        forget_stale(STALE_S, kept);
        {
            size_t m = 0;
            memcpy(AGAIN, BYTES, n);
            if (seen(fmi2SerializedFMUstateSize(c, kept, &m), "fmi2SerializedFMUstateSize") != fmi2OK || m != n ||
                seen(serialize_into(c, kept, BYTES, m), "fmi2SerializeFMUstate") != fmi2OK ||
                memcmp(AGAIN, BYTES, n) != 0)
                violation("a state read back serializes to other bytes");
        }
        k = (int)below(MAX_STATES);
        if (S[k].s != NULL) {
            s = S[k].s;
            if (seen(fmi2FreeFMUstate(c, &s), "fmi2FreeFMUstate") != fmi2OK) violation("a live state cannot be freed");
            state_freed(S[k].s);
        }
        state_made(k, kept, UNKNOWN);
        break;
    }
}

static void do_deserialize_garbage(void) {
    instance *x;
    fmi2Component c = target(&x);
    fmi2Status last;
    fmi2FMUstate s = NULL;
    size_t n = below(200);
    for (size_t i = 0; i < n; i++) BYTES[i] = (unsigned char)next64();
    if (n >= 8 && chance(50)) memcpy(BYTES, "SBWSTATE", 8);
    const unsigned char *bytes = chance(10) ? NULL : BYTES;
    int bad_pointer = chance(3);
    if (chance(10)) n = 0;
    last = seen(deserialize(c, bytes, n, bad_pointer ? NULL : &s), "fmi2DeSerializeFMUstate");
    if (x == NULL) dead("fmi2DeSerializeFMUstate", last);
    else if (last == fmi2OK) violation("random bytes were read as a state");
    else if (last != fmi2Error) x->state = UNKNOWN;
    else if (bad_pointer || (bytes == NULL && n > 0)) x->state = ERROR; /* failed; refused bytes leave the state */
}

/* the next call of a simulation on a live instance in a state the host knows: most random calls
 * fail, and leave the instance in the state error; these lead it back to steps */
static void do_drive(void) {
    instance *x;
    fmi2Component c = target(&x);
    fmi2Status last;
    if (x == NULL || x->state == UNKNOWN) {
        do_step();
        return;
    }
    switch (x->state) {
    case INSTANTIATED:
        if (chance(30)) {
            CALL("fmi2SetupExperiment", 1u << INSTANTIATED,
                 fmi2SetupExperiment(c, fmi2False, 0.0, 0.0, fmi2False, 0.0));
        } else {
            CALL("fmi2EnterInitializationMode", 1u << INSTANTIATED, fmi2EnterInitializationMode(c));
            if (last == fmi2OK) x->state = INITIALIZATION;
        }
        break;
    case INITIALIZATION:
        CALL("fmi2ExitInitializationMode", 1u << INITIALIZATION, fmi2ExitInitializationMode(c));
        if (last == fmi2OK) x->state = STEP_COMPLETE;
        break;
    case STEP_COMPLETE:
        set_inputs(c, 0.1);
        for (int k = 1 + (int)below(20); k > 0 && step_at_its_time(x, H) == fmi2OK; k--) continue;
        break;
    default:
        CALL("fmi2Reset", ALL, fmi2Reset(c));
        if (last == fmi2OK) x->state = INSTANTIATED;
        break;
    }
}

static void random_calls(unsigned long count) {
    for (unsigned long i = 0; i < count; i++) {
        N.iterations++;
        if (chance(15)) {
            do_drive();
            continue;
        }
        switch (below(24)) {
        case 0: do_instantiate(); break;
        case 1: if (chance(30)) do_free(); else do_instantiate(); break;
        case 2: case 3: case 4: do_setup_init(); break;
        case 5: case 6: case 7: case 8: do_values(1); break;
        case 9: case 10: case 11: do_values(0); break;
        case 12: case 13: case 14: case 15: case 16: do_step(); break;
        case 17: do_terminate_reset(); break;
        case 18: case 19: case 20: do_states(); break;
        case 21: do_deserialize_garbage(); break;
        default: do_misc(); break;
        }
    }
}

/* --- mutated serialized states ------------------------------------------------------------- */

static uint32_t crc32_of(const unsigned char *p, size_t n) { /* zlib's CRC-32, as sbw_state.c */
    uint32_t crc = 0xFFFFFFFFu;
    for (size_t i = 0; i < n; i++) {
        crc ^= p[i];
        for (int k = 0; k < 8; k++) crc = (crc >> 1) ^ (0xEDB88320u & (0u - (crc & 1u)));
    }
    return ~crc;
}

static uint64_t get_le(const unsigned char *p, int bytes) {
    uint64_t v = 0;
    for (int i = bytes - 1; i >= 0; i--) v = (v << 8) | p[i];
    return v;
}

static void put_le(unsigned char *p, uint64_t v, int bytes) {
    for (int i = 0; i < bytes; i++) p[i] = (unsigned char)(v >> (8 * i));
}

static size_t head_of(const unsigned char *b) { return 32 + (size_t)get_le(b + 12, 4) + (size_t)get_le(b + 16, 4); }

/* the payload length and CRC of b (n bytes) made to fit its payload */
static void reframe(unsigned char *b, size_t n) {
    size_t head = head_of(b);
    put_le(b + 20, n - head, 8);
    put_le(b + 28, crc32_of(b + head, n - head), 4);
}

/* the items of a payload (sbw_state.c): offset, kind and size */
enum { I_U32, I_U8, I_F64, I_STR, I_I32, I_U64 };
typedef struct {
    size_t at, size;
    int kind;
    const sbw_variable *v;
} item;

static item ITEMS[SBW_N_VARIABLES + 64];

static size_t walk(const unsigned char *b, size_t n) {
    size_t at = head_of(b), count = 0;
#define ITEM(k, s, var)                                                  \
    do {                                                                 \
        if (at + (s) > n || count >= sizeof ITEMS / sizeof *ITEMS) return count; \
        ITEMS[count].at = at;                                            \
        ITEMS[count].kind = (k);                                         \
        ITEMS[count].size = (s);                                         \
        ITEMS[count++].v = (var);                                        \
        at += (s);                                                       \
    } while (0)
#define STRING(var)                                                      \
    do {                                                                 \
        if (at + 4 > n) return count;                                    \
        ITEM(I_STR, 4 + (size_t)get_le(b + at, 4), var);                 \
    } while (0)
    ITEM(I_U32, 4, NULL);
    ITEM(I_U8, 1, NULL);
    ITEM(I_U8, 1, NULL);
    ITEM(I_F64, 8, NULL);
    STRING(NULL);
    for (int i = 0; i < SBW_N_VARIABLES; i++) {
        const sbw_variable *v = &SBW_VARIABLES[i];
        if (v->type == SBW_REAL) ITEM(I_F64, 8, v);
        else if (v->type == SBW_INTEGER) ITEM(I_I32, 4, v);
        else if (v->type == SBW_BOOLEAN) ITEM(I_U8, 1, v);
        else STRING(v);
    }
    for (int i = 0; i < SBW_MODEL.n_fields; i++) {
        int kind = SBW_MODEL.fields[i].kind;
        ITEM(kind == SBW_F64 ? I_F64 : kind == SBW_U8 ? I_U8 : kind == SBW_U64 ? I_U64 : I_I32,
             kind == SBW_F64 || kind == SBW_U64 ? 8 : kind == SBW_U8 ? 1 : 4, NULL);
    }
#undef STRING
#undef ITEM
    return count;
}

/* replace bytes [at, at + old) of b (n bytes) by `add` bytes; the new length */
static size_t splice(unsigned char *b, size_t n, size_t at, size_t old, const unsigned char *add, size_t nadd) {
    if (n - old + nadd > MAX_BYTES) return n;
    memmove(b + at + nadd, b + at + old, n - at - old);
    memcpy(b + at, add, nadd);
    return n - old + nadd;
}

/* one item of a payload with a hostile value: the new length of b */
static size_t mutate_item(unsigned char *b, size_t n, const item *it) {
    unsigned char value[MAX_STRING + 8];
    double x;
    uint64_t bits;
    switch (it->kind) {
    case I_F64:
        x = it->v != NULL && chance(60) ? real_value(it->v) : hostile_double();
        memcpy(&bits, &x, 8);
        put_le(b + it->at, bits, 8);
        return n;
    case I_I32:
        put_le(b + it->at, (uint64_t)(uint32_t)(it->v != NULL ? int_value(it->v) : (int)next64()), 4);
        return n;
    case I_U8: b[it->at] = (unsigned char)(chance(50) ? below(2) : chance(50) ? below(8) : next64()); return n;
    case I_U32: put_le(b + it->at, chance(50) ? (uint64_t)(uint32_t)next64() : get_le(b + it->at, 4) ^ 1u, 4);
        return n;
    case I_U64: put_le(b + it->at, chance(20) ? 0 : next64(), 8); return n;
    default: { /* a string: new bytes, and a length that tells the truth or lies */
        const char *text = string_value(it->v, (char *)value + 4);
        size_t len = strlen(text);
        if (text != (char *)value + 4) memmove(value + 4, text, len);
        if (chance(5) && len > 0) value[4 + below(len)] = 0; /* a NUL inside */
        put_le(value, chance(85) ? len : (uint64_t)(uint32_t)next64(), 4);
        return splice(b, n, it->at, it->size, value, 4 + len);
    }
    }
}

#define N_KINDS 10

/* a mutation of base (n bytes) into b: its length */
static size_t mutate(unsigned char *b, const unsigned char *base, size_t n, int kind) {
    size_t head = head_of(base), m = n, count;
    unsigned char extra[64];
    memcpy(b, base, n);
    switch (kind) {
    case 0: /* bits flipped, the CRC as it was */
        for (int k = 1 + (int)below(8); k > 0; k--) b[below(n)] ^= (unsigned char)(1u << below(8));
        return m;
    case 1: return below(n); /* cut short */
    case 2: /* grown */
        for (size_t i = 0, add = 1 + below(64); i < add; i++) b[m++] = (unsigned char)next64();
        return m;
    case 3: /* random bytes after the magic or not */
        m = below(2 * n);
        for (size_t i = 0; i < m; i++) b[i] = (unsigned char)next64();
        if (m >= 8 && chance(70)) memcpy(b, "SBWSTATE", 8);
        if (m >= 32 && chance(50)) memcpy(b + 8, base + 8, 24);
        return m;
    case 4: /* the payload's bits flipped, the CRC recomputed */
        for (int k = 1 + (int)below(4); k > 0; k--) b[head + below(n - head)] ^= (unsigned char)(1u << below(8));
        break;
    case 5: /* bytes inserted into or cut out of the payload */
        for (size_t i = 0; i < sizeof extra; i++) extra[i] = (unsigned char)next64();
        {
            size_t at = head + below(n - head), old = chance(50) ? below(n - at < 16 ? n - at : 16) : 0;
            m = splice(b, n, at, old, extra, chance(50) ? below(16) : 0);
        }
        break;
    case 6: /* one to three items with hostile values */
    case 7:
        for (int k = 1 + (int)below(3); k > 0; k--) {
            count = walk(b, m);
            if (count == 0) break;
            m = mutate_item(b, m, &ITEMS[below(count)]);
        }
        break;
    case 8: /* the header: version, lengths, names */
        switch (below(5)) {
        case 0: put_le(b + 8, next64() & 3u, 4); break;
        case 1:
            put_le(b + 12 + 4 * below(2), chance(50) ? (uint64_t)(uint32_t)next64() : get_le(b + 12, 4) + 1, 4);
            break;
        case 2: put_le(b + 20, next64(), 8); break;
        case 3: b[32 + below(head - 32)] ^= (unsigned char)(1u + below(255)); break;
        default: put_le(b + 28, (uint32_t)next64(), 4); break;
        }
        if (chance(50) && head_of(b) <= m) put_le(b + 28, crc32_of(b + head_of(b), m - head_of(b)), 4);
        return m;
    default: /* the payload cut short or grown, the header fitted */
        if (chance(50)) m = head + below(n - head);
        else
            for (size_t i = 0, add = 1 + below(16); i < add; i++) b[m++] = (unsigned char)next64();
        break;
    }
    reframe(b, m);
    return m;
}

#define N_BASES 5
static unsigned char BASES[N_BASES][MAX_BYTES], MUTATED[MAX_BYTES + 64];
static size_t BASE_N[N_BASES];

static void set_inputs(fmi2Component c, double scale) {
    for (size_t i = 0; i < N_SETTABLE[SBW_REAL]; i++) {
        const sbw_variable *v = &SBW_VARIABLES[SETTABLE[SBW_REAL][i]];
        if (v->causality != SBW_INPUT) continue;
        VR[0] = SETTABLE[SBW_REAL][i];
        REAL[0] = v->start + scale * uniform(-1.0, 1.0);
        seen(fmi2SetReal(c, VR, 1, REAL), "fmi2SetReal");
    }
}

static void base_from(int b, fmi2Component c) {
    fmi2FMUstate s = NULL;
    if (seen(fmi2GetFMUstate(c, &s), "fmi2GetFMUstate") != fmi2OK) violation("fmi2GetFMUstate failed");
    BASE_N[b] = serialize(c, s);
    if (BASE_N[b] == 0) violation("a state cannot be serialized");
    memcpy(BASES[b], BYTES, BASE_N[b]);
    seen(fmi2FreeFMUstate(c, &s), "fmi2FreeFMUstate");
}

/* states to mutate: before initialization, in it, after steps (two), after a failure */
static fmi2Component bases(fmi2FMUstate *good) {
    fmi2Component c = fmi2Instantiate("mutations", fmi2CoSimulation, SBW_GUID, NULL, &CALLBACKS, fmi2False, fmi2False);
    if (c == NULL) violation("fmi2Instantiate refused good arguments");
    base_from(0, c);
    seen(fmi2SetupExperiment(c, fmi2False, 0.0, 0.0, fmi2False, 0.0), "fmi2SetupExperiment");
    seen(fmi2EnterInitializationMode(c), "fmi2EnterInitializationMode");
    base_from(1, c);
    if (seen(fmi2ExitInitializationMode(c), "fmi2ExitInitializationMode") != fmi2OK)
        violation("the default parameters do not initialize");
    for (int k = 0; k < 300; k++) {
        set_inputs(c, k * 1e-3);
        if (seen(fmi2DoStep(c, k * H, H, fmi2True), "fmi2DoStep") != fmi2OK)
            violation("a step with good inputs failed");
        if (k == 50) base_from(2, c);
    }
    base_from(3, c);
    seen(fmi2DoStep(c, -1.0, H, fmi2True), "fmi2DoStep"); /* a failure: the state error */
    base_from(4, c);
    *good = NULL;
    seen(deserialize(c, BASES[3], BASE_N[3], good), "fmi2DeSerializeFMUstate");
    if (*good == NULL || seen(fmi2SetFMUstate(c, *good), "fmi2SetFMUstate") != fmi2OK)
        violation("a state serialized by the FMU is refused");
    for (int k = 0; k < MAX_STATES; k++) /* the states left by the random calls */
        if (S[k].s != NULL && seen(fmi2FreeFMUstate(c, &S[k].s), "fmi2FreeFMUstate") != fmi2OK)
            violation("a live state cannot be freed");
    return c;
}

/* every variable read, type by type */
static void read_all(instance *x) {
    fmi2Status last;
    fmi2Component c = x->c;
    CALL("fmi2GetReal", READABLE, fmi2GetReal(c, BY_TYPE[SBW_REAL], N_BY_TYPE[SBW_REAL], REAL));
    CALL("fmi2GetInteger", READABLE, fmi2GetInteger(c, BY_TYPE[SBW_INTEGER], N_BY_TYPE[SBW_INTEGER], INT));
    CALL("fmi2GetBoolean", READABLE, fmi2GetBoolean(c, BY_TYPE[SBW_BOOLEAN], N_BY_TYPE[SBW_BOOLEAN], BOOL));
    CALL("fmi2GetString", READABLE, fmi2GetString(c, BY_TYPE[SBW_STRING], N_BY_TYPE[SBW_STRING], STR));
    if (last == fmi2OK)
        for (size_t i = 0; i < N_BY_TYPE[SBW_STRING]; i++)
            if (strlen(STR[i]) >= SBW_VARIABLES[BY_TYPE[SBW_STRING][i]].size)
                violation("fmi2GetString gave a string beyond its capacity");
}

static void mutated_states(unsigned long count) {
    fmi2FMUstate good, forged, again;
    fmi2Component c = bases(&good);
    for (unsigned long i = 0; i < count; i++) {
        int b = (int)below(N_BASES), kind = (int)(i % N_KINDS);
        size_t n = mutate(MUTATED, BASES[b], BASE_N[b], kind), m;
        fmi2Status status;
        instance x = {c, UNKNOWN};
        N.mutations++;
        forged = NULL;
        status = seen(deserialize(c, n == 0 && chance(50) ? NULL : MUTATED, n, &forged),
                      "fmi2DeSerializeFMUstate");
        if (status != fmi2OK) {
            if (status != fmi2Error) violation("a refused state gave the status %d", (int)status);
            N.states_refused++;
            continue;
        }
        N.states_accepted++;
        /* accepted: it serializes to the same bytes, sets, steps, reads */
        m = 0;
        if (seen(fmi2SerializedFMUstateSize(c, forged, &m), "fmi2SerializedFMUstateSize") != fmi2OK || m != n ||
            seen(serialize_into(c, forged, BYTES, m), "fmi2SerializeFMUstate") != fmi2OK ||
            memcmp(BYTES, MUTATED, n) != 0)
            violation("an accepted state (mutation kind %d) serializes to other bytes", kind);
        again = forged;
        status = seen(fmi2SetFMUstate(c, forged), "fmi2SetFMUstate");
        if (status == fmi2OK) {
            N.accepted_set++;
            for (int k = 0; k < 3; k++)
                if (step_at_its_time(&x, H) == fmi2OK && k == 0) N.accepted_stepped++;
            read_all(&x);
        }
        if (seen(fmi2FreeFMUstate(c, &again), "fmi2FreeFMUstate") != fmi2OK || again != NULL)
            violation("an accepted state cannot be freed");
        if (seen(fmi2SetFMUstate(c, good), "fmi2SetFMUstate") != fmi2OK) violation("the good state is refused");
    }
    seen(fmi2FreeFMUstate(c, &good), "fmi2FreeFMUstate");
    fmi2FreeInstance(c);
}

/* --- main ------------------------------------------------------------------------------------ */

int main(int argc, char **argv) {
    unsigned long calls, mutations;
    char *end[3];
    if (argc == 4) {
        SEED_STATE = strtoull(argv[1], &end[0], 10);
        calls = strtoul(argv[2], &end[1], 10);
        mutations = strtoul(argv[3], &end[2], 10);
    }
    if (argc != 4 || *argv[1] == '\0' || *end[0] || *argv[2] == '\0' || *end[1] || *argv[3] == '\0' || *end[2]) {
        fprintf(stderr, "usage: fuzz_host SEED CALLS MUTATIONS (decimal numbers)\n");
        return 64;
    }
    for (int i = 0; i < SBW_N_VARIABLES; i++) {
        const sbw_variable *v = &SBW_VARIABLES[i];
        BY_TYPE[v->type][N_BY_TYPE[v->type]++] = (fmi2ValueReference)i;
        if (v->causality != SBW_OUTPUT) SETTABLE[v->type][N_SETTABLE[v->type]++] = (fmi2ValueReference)i;
    }
    random_calls(calls);
    mutated_states(mutations);
    for (int i = 0; i < MAX_INSTANCES; i++) {
        if (I[i].c == NULL) continue;
        fmi2FreeInstance(I[i].c);
        I[i].c = NULL;
    }
    printf("{\"model\": \"%s\", \"seed\": %s, \"iterations\": %lu, \"calls\": %lu, \"ok\": %lu, "
           "\"warning\": %lu, \"discard\": %lu, "
           "\"error\": %lu, \"fatal\": %lu, \"refused\": %lu, \"expected_refusals\": %lu, \"null_or_freed\": %lu, "
           "\"instantiated\": %lu, \"instantiate_refused\": %lu, \"steps\": %lu, \"steps_ok\": %lu, "
           "\"states_got\": %lu, \"serialized\": %lu, \"mutations\": %lu, \"states_accepted\": %lu, "
           "\"states_refused\": %lu, \"accepted_set\": %lu, \"accepted_stepped\": %lu, \"logs\": %lu}\n",
           SBW_MODEL_IDENTIFIER, argv[1], N.iterations, N.calls, N.by_status[0], N.by_status[1], N.by_status[2],
           N.by_status[3],
           N.by_status[4], N.refused, N.expected_refusals, N.null_or_freed, N.instantiated, N.instantiate_refused,
           N.steps, N.steps_ok, N.states_got, N.serialized, N.mutations, N.states_accepted, N.states_refused,
           N.accepted_set, N.accepted_stepped, N.logs);
    return 0;
}
