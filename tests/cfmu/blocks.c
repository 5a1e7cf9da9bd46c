/*
 * blocks.c - plain C FMI 2.0 co-simulation FMUs for testing the co-simulation master
 * (sim_harness/cosim/master.py) against analytic answers. Nothing here uses pythonfmu or the
 * project's FMU base class: these FMUs are written directly against the FMI 2.0 C API.
 *
 * One source, eight blocks; tests/cfmu_builder.py chooses the block and its variable table
 * with preprocessor definitions on the gcc command line:
 *
 *   BLOCK_KIND      BLOCK_RAMP, BLOCK_PASSTHROUGH, BLOCK_GAIN, BLOCK_FIRST_ORDER,
 *                   BLOCK_FEEDTHROUGH, BLOCK_COUNTER, BLOCK_BOUNCING_BALL or BLOCK_TERMINATE
 *   MODEL_GUID      the guid of the modelDescription.xml written with it (a string literal)
 *   N_REALS         number of Real variables; their value references are 0 .. N_REALS - 1
 *   REAL_KINDS      {V_INDEPENDENT, V_OUTPUT, ...}: the causality of each value reference
 *   REAL_STARTS     {0.0, INFINITY, ...}: the start value of each value reference
 *   N_INTEGERS, INTEGER_KINDS, INTEGER_STARTS, N_BOOLEANS, BOOLEAN_KINDS, BOOLEAN_STARTS,
 *   N_STRINGS, STRING_KINDS, STRING_STARTS
 *                   the same for the Integer, Boolean and String variables (value references
 *                   0 .. N - 1 within each type; a block without variables of a type leaves
 *                   them undefined)
 *   VR_<name>       the value reference of each variable the block's equations use
 *
 * so the builder's table is the only place where value references and start values are
 * written down. Every block has time (independent, s) and the parameter fail_at (s, default
 * +inf).
 *
 * What each block does in fmi2DoStep(t, h), i.e. on the communication step [t, t + h]:
 *
 *   ramp          y(t + h) = slope (t + h) + offset          (a source: no input)
 *   passthrough   y(t + h) = u                                 (u: the input as set before the step)
 *   gain          y(t + h) = k u
 *   first_order   y' = (k u - y) / tau with u held over the step; exact discretisation
 *                 y(t + h) = k u + (y(t) - k u) exp(-h / tau)
 *   feedthrough   direct feedthrough at every instant: y = k u, int_y = int_u, bool_y = bool_u,
 *                 str_y = str_u, computed whenever an output is got (also between steps)
 *   counter       count(t + h) = count(t) + increment (Integer input), count(0) = count_start;
 *                 odd = count is odd (Boolean)
 *   bouncing_ball a ball falling under gravity g from h_start (velocity v_start) that bounces
 *                 on the ground h = 0 with restitution e: v+ = -e v-. The motion between
 *                 impacts is integrated exactly (h + v s - g s^2 / 2) and every impact inside
 *                 the communication step is a state event, located exactly (the root of that
 *                 parabola) and handled where it happens: the step is cut into sub-steps at
 *                 the events. bounces counts them; a bounce slower than v_min leaves the ball
 *                 resting on the ground (h = v = 0), which also bounds the events per step.
 *   terminate     Stair-like: counter (Integer) starts at 1 and is incremented by a time event
 *                 at every multiple of period (s) after the start time; when it reaches
 *                 counter_max the FMU stops at the event: fmi2DoStep returns fmi2Discard with
 *                 fmi2LastSuccessfulTime = the event time, and fmi2GetBooleanStatus(
 *                 fmi2Terminated) = ask_to_terminate (true: the FMU asks to end the
 *                 simulation; false: the step is just discarded, the FMU cannot go on).
 *
 * What "a pass-through" means in co-simulation. An FMU only sees its input at the
 * communication points: doStep(t, h) holds u, as the master set it before the call, constant
 * over [t, t + h] (zero-order hold) and reports the output at t + h. A pass-through is then a
 * sample-and-hold: after doStep(t, h), y = the u that was set before that doStep. Setting u
 * again at t + h does not change y until the next doStep, so the output has no direct
 * feedthrough at a communication point (FMI 2.0: the Outputs dependency list is empty; only
 * the ramp's output depends on a known there, the independent variable time). Whether a
 * chain of such blocks looks instantaneous or delayed is decided by the master: Gauss-Seidel
 * in signal-flow order sets u to the upstream output at t + h before this block's doStep(t, h)
 * (no delay); Jacobi sets the upstream output at t (one communication step per connection).
 * The same holds for gain, first_order and counter. The feedthrough block is the other case:
 * its outputs follow its inputs at once (ModelStructure/Outputs lists each output's input),
 * so what a master records depends on whether it gets the outputs before or after it sets
 * new inputs. In Initialization Mode the outputs are calculated from the current inputs and
 * parameters (ModelStructure/InitialUnknowns), and frozen by fmi2ExitInitializationMode until
 * the first doStep (except the feedthrough block's).
 *
 * fail_at: a doStep(t, h) whose end t + h would pass fail_at (by more than 1e-9 h, so a step
 * that ends on fail_at up to rounding succeeds) logs "<instance>: deliberate failure at t = ..."
 * with category logStatusError through the host's logger and returns fmi2Error; the instance is
 * then in the FMI 2.0 error state, where only getters, fmi2Reset and fmi2FreeInstance are
 * allowed. The ramp and passthrough blocks also fail on purpose in their getters and
 * setters, to test how a master handles those failures: once a doStep has brought the FMU to
 * fail_get_at (s) or later, every fmi2Get* fails, and from fail_set_at every fmi2Set* fails
 * (both +inf by default: never); each logs "<instance>: deliberate failure of fmi2GetReal at
 * t = ..." (category logStatusError, or logStatusDiscard) and returns fail_status (Integer:
 * 2 fmi2Discard, which leaves the state as it was; 3 fmi2Error, the default, or 4 fmi2Fatal,
 * which put the instance in the error state). Their doStep failures (fail_at) return
 * fail_status too: fmi2Discard then leaves the state "step failed", without fmi2Terminated. After fmi2Discard (the terminate block) the instance is in the state "step failed":
 * getters, the status functions, fmi2Terminate, fmi2Reset and fmi2FreeInstance are allowed.
 *
 * The FMUs check the FMI 2.0 calling sequence (a call out of order gets fmi2Error and a log
 * message naming the call and the state), value references, the communication point and step
 * size of fmi2DoStep, and their parameters (at fmi2ExitInitializationMode, messages name the
 * parameter and the allowed range). A String value is copied into the instance (at most
 * STRING_CAPACITY - 1 bytes; a longer one is refused). canGetAndSetFMUstate is false: the FMU
 * state functions return fmi2Error. Instances are allocated with the host's allocateMemory and
 * independent of each other (no global state).
 *
 * Build (see tests/cfmu_builder.py):
 *   gcc -std=c11 -O2 -fPIC -shared -fvisibility=hidden -I fmu_src/runtime/shim <definitions>
 *       -o <modelIdentifier>.so tests/cfmu/blocks.c -lm
 */
#include <math.h>
#include <stdarg.h>
#include <stdint.h>
#include <stdio.h>
#include <string.h>

#include "fmi2_types.h"

#define BLOCK_RAMP 1
#define BLOCK_PASSTHROUGH 2
#define BLOCK_GAIN 3
#define BLOCK_FIRST_ORDER 4
#define BLOCK_FEEDTHROUGH 5
#define BLOCK_COUNTER 6
#define BLOCK_BOUNCING_BALL 7
#define BLOCK_TERMINATE 8

#if !defined(BLOCK_KIND) || !defined(MODEL_GUID) || !defined(N_REALS) || !defined(REAL_KINDS) \
    || !defined(REAL_STARTS) || !defined(VR_time) || !defined(VR_fail_at)
#error "define BLOCK_KIND, MODEL_GUID, N_REALS, REAL_KINDS, REAL_STARTS, VR_time, VR_fail_at"
#endif

/* A type without variables: no value reference is valid (arrays keep one unused element). */
#ifndef N_INTEGERS
#define N_INTEGERS 0
#define INTEGER_KINDS {V_INDEPENDENT}
#define INTEGER_STARTS {0}
#endif
#ifndef N_BOOLEANS
#define N_BOOLEANS 0
#define BOOLEAN_KINDS {V_INDEPENDENT}
#define BOOLEAN_STARTS {0}
#endif
#ifndef N_STRINGS
#define N_STRINGS 0
#define STRING_KINDS {V_INDEPENDENT}
#define STRING_STARTS {""}
#endif
#define LEN(n) ((n) > 0 ? (n) : 1)
#define STRING_CAPACITY 256

#define FMI2_EXPORT __attribute__((visibility("default")))

/* Causality of a variable, which decides when fmi2Set* may change it. */
typedef enum { V_INDEPENDENT, V_OUTPUT, V_INPUT, V_PARAMETER } VarKind;

static const VarKind real_kinds[LEN(N_REALS)] = REAL_KINDS;
static const fmi2Real real_starts[LEN(N_REALS)] = REAL_STARTS;
static const VarKind integer_kinds[LEN(N_INTEGERS)] = INTEGER_KINDS;
static const fmi2Integer integer_starts[LEN(N_INTEGERS)] = INTEGER_STARTS;
static const VarKind boolean_kinds[LEN(N_BOOLEANS)] = BOOLEAN_KINDS;
static const fmi2Boolean boolean_starts[LEN(N_BOOLEANS)] = BOOLEAN_STARTS;
static const VarKind string_kinds[LEN(N_STRINGS)] = STRING_KINDS;
static const char *const string_starts[LEN(N_STRINGS)] = STRING_STARTS;

/* The FMI 2.0 co-simulation states this FMU distinguishes. */
typedef enum { ST_INSTANTIATED, ST_INIT_MODE, ST_STEP_COMPLETE, ST_STEP_FAILED, ST_TERMINATED, ST_ERROR } State;

static const char *const state_names[] = {"instantiated", "initialization mode", "step complete",
                                          "step failed", "terminated", "error"};

typedef struct {
    fmi2CallbackLogger logger;
    fmi2CallbackFreeMemory free_memory;
    fmi2ComponentEnvironment environment;
    char *name;       /* the instance name, a copy */
    State state;
    fmi2Real r[LEN(N_REALS)];       /* every Real variable, indexed by value reference */
    fmi2Integer i[LEN(N_INTEGERS)]; /* every Integer variable */
    fmi2Boolean bo[LEN(N_BOOLEANS)]; /* every Boolean variable */
    char s[LEN(N_STRINGS)][STRING_CAPACITY]; /* every String variable, a copy */
    fmi2Real start_time;   /* of fmi2SetupExperiment */
    fmi2Integer n_events;  /* terminate: time events passed (the next is at start + (n + 1) period) */
    fmi2Boolean terminated; /* terminate: the FMU asks to end the simulation */
    int resting;           /* bouncing_ball: the ball lies on the ground */
} Block;

/* The start values of every variable (fmi2Instantiate, fmi2Reset). */
static void set_start_values(Block *b) {
    memcpy(b->r, real_starts, sizeof b->r);
    memcpy(b->i, integer_starts, sizeof b->i);
    memcpy(b->bo, boolean_starts, sizeof b->bo);
    for (size_t k = 0; k < LEN(N_STRINGS); k++) {
        strncpy(b->s[k], string_starts[k], STRING_CAPACITY - 1);
        b->s[k][STRING_CAPACITY - 1] = '\0';
    }
    b->start_time = 0.0;
    b->n_events = 0;
    b->terminated = fmi2False;
    b->resting = 0;
}

/* ---- logging ------------------------------------------------------------------------------ */

/* Log a message through the host's logger. The logger takes a printf format: '%' in the
 * formatted text (e.g. from an instance name) is doubled so that it prints as itself. */
static void log_message(const Block *b, fmi2Status status, const char *category, const char *fmt,
                        ...) {
    char text[512], escaped[1024];
    va_list args;
    va_start(args, fmt);
    vsnprintf(text, sizeof text, fmt, args);
    va_end(args);
    size_t j = 0;
    for (size_t i = 0; text[i] != '\0' && j + 2 < sizeof escaped; i++) {
        if (text[i] == '%') escaped[j++] = '%';
        escaped[j++] = text[i];
    }
    escaped[j] = '\0';
    if (b->logger != NULL) b->logger(b->environment, b->name, status, category, escaped);
}

/* Log an error, put the instance in the error state and return fmi2Error. */
#define FAIL(b, ...)                                                                              \
    do {                                                                                          \
        log_message((b), fmi2Error, "logStatusError", __VA_ARGS__);                               \
        (b)->state = ST_ERROR;                                                                    \
        return fmi2Error;                                                                         \
    } while (0)

/* Reject a call that the FMI 2.0 state machine does not allow in the current state: log it and
 * return fmi2Error, leaving the state as it was (the call had no effect). */
static fmi2Status wrong_state(const Block *b, const char *call) {
    log_message(b, fmi2Error, "logStatusError", "%s: %s is not allowed in state %s", b->name, call,
                state_names[b->state]);
    return fmi2Error;
}

/* ---- the block's equations ---------------------------------------------------------------- */

#if BLOCK_KIND == BLOCK_FEEDTHROUGH
/* The outputs from the inputs at the same instant (direct feedthrough). */
static void feed_through(Block *b) {
    b->r[VR_y] = b->r[VR_k] * b->r[VR_u];
    b->i[VR_int_y] = b->i[VR_int_u];
    b->bo[VR_bool_y] = b->bo[VR_bool_u];
    memcpy(b->s[VR_str_y], b->s[VR_str_u], STRING_CAPACITY);
}
#endif

/* Outputs in Initialization Mode, from the current inputs and parameters (InitialUnknowns). */
static void calculate_initial_outputs(Block *b) {
    fmi2Real *r = b->r;
#if BLOCK_KIND == BLOCK_RAMP
    r[VR_y] = r[VR_slope] * r[VR_time] + r[VR_offset];
#elif BLOCK_KIND == BLOCK_PASSTHROUGH
    r[VR_y] = r[VR_u];
#elif BLOCK_KIND == BLOCK_GAIN
    r[VR_y] = r[VR_k] * r[VR_u];
#elif BLOCK_KIND == BLOCK_FIRST_ORDER
    r[VR_y] = r[VR_y_start];
#elif BLOCK_KIND == BLOCK_FEEDTHROUGH
    (void)r;
    feed_through(b);
#elif BLOCK_KIND == BLOCK_COUNTER
    (void)r;
    b->i[VR_count] = b->i[VR_count_start];
    b->bo[VR_odd] = b->i[VR_count] % 2 != 0;
#elif BLOCK_KIND == BLOCK_BOUNCING_BALL
    r[VR_h] = r[VR_h_start];
    r[VR_v] = r[VR_v_start];
    b->i[VR_bounces] = 0;
#elif BLOCK_KIND == BLOCK_TERMINATE
    (void)r;
    b->i[VR_counter] = 1;
#else
#error "unknown BLOCK_KIND"
#endif
}

/* Outputs as a getter sees them after Initialization Mode: only the feedthrough block's follow
 * their inputs between steps. */
static void update_outputs(Block *b) {
#if BLOCK_KIND == BLOCK_FEEDTHROUGH
    feed_through(b);
#else
    (void)b;
#endif
}

#if BLOCK_KIND == BLOCK_BOUNCING_BALL
/* Time s >= 0 until the ball at height h (>= 0 up to rounding) with velocity v hits the ground:
 * the positive root of h + v s - g s^2 / 2 = 0. */
static fmi2Real time_to_impact(fmi2Real h, fmi2Real v, fmi2Real g) {
    const fmi2Real s = (v + sqrt(fmax(v * v + 2.0 * g * h, 0.0))) / g;
    return fmax(s, 0.0);
}
#endif

/* Advance the block over [t, end] with the inputs held at the values set before the step; the
 * caller sets the time to end when this returns fmi2OK. */
static fmi2Status advance(Block *b, fmi2Real t, fmi2Real h, fmi2Real end) {
    fmi2Real *r = b->r;
    (void)t;
#if BLOCK_KIND == BLOCK_RAMP
    (void)h;
    r[VR_y] = r[VR_slope] * end + r[VR_offset];
#elif BLOCK_KIND == BLOCK_PASSTHROUGH
    (void)h;
    (void)end;
    r[VR_y] = r[VR_u];
#elif BLOCK_KIND == BLOCK_GAIN
    (void)h;
    (void)end;
    r[VR_y] = r[VR_k] * r[VR_u];
#elif BLOCK_KIND == BLOCK_FIRST_ORDER
    (void)end;
    const fmi2Real target = r[VR_k] * r[VR_u];
    r[VR_y] = target + (r[VR_y] - target) * exp(-h / r[VR_tau]);
#elif BLOCK_KIND == BLOCK_FEEDTHROUGH
    (void)r;
    (void)h;
    (void)end;
    feed_through(b);
#elif BLOCK_KIND == BLOCK_COUNTER
    (void)r;
    (void)h;
    (void)end;
    const int64_t count = (int64_t)b->i[VR_count] + b->i[VR_increment];
    if (count < INT32_MIN || count > INT32_MAX)
        FAIL(b, "%s: count %d + increment %d = %lld leaves the 32-bit range of an FMI Integer", b->name,
             b->i[VR_count], b->i[VR_increment], (long long)count);
    b->i[VR_count] = (fmi2Integer)count;
    b->bo[VR_odd] = count % 2 != 0;
#elif BLOCK_KIND == BLOCK_BOUNCING_BALL
    (void)h;
    const fmi2Real g = r[VR_g];
    fmi2Real now = t;
    while (!b->resting) { /* one sub-step per state event */
        const fmi2Real s = time_to_impact(r[VR_h], r[VR_v], g);
        if (now + s > end) break; /* no impact in the rest of the step */
        const fmi2Real v_impact = r[VR_v] - g * s;
        now += s;
        r[VR_h] = 0.0;
        r[VR_v] = -r[VR_e] * v_impact;
        b->i[VR_bounces]++;
        if (r[VR_v] < r[VR_v_min]) { /* too slow to leave the ground again */
            r[VR_v] = 0.0;
            b->resting = 1;
        }
    }
    if (!b->resting) {
        const fmi2Real s = end - now;
        r[VR_h] = fmax(r[VR_h] + r[VR_v] * s - 0.5 * g * s * s, 0.0);
        r[VR_v] = r[VR_v] - g * s;
    }
#elif BLOCK_KIND == BLOCK_TERMINATE
    (void)r;
    for (;;) { /* time events at start + (n + 1) period */
        const fmi2Real t_event = b->start_time + (fmi2Real)(b->n_events + 1) * r[VR_period];
        if (t_event > end + 1e-9 * h) break;
        b->n_events++;
        b->i[VR_counter]++;
        if (b->i[VR_counter] >= b->i[VR_counter_max]) {
            r[VR_time] = fmin(t_event, end);
            b->state = ST_STEP_FAILED;
            b->terminated = b->bo[VR_ask_to_terminate];
            if (b->terminated)
                log_message(b, fmi2OK, "logEvents", "%s: counter = %d = counter_max at t = %.15g s: the FMU "
                            "asks to end the simulation (fmi2Discard, fmi2Terminated = true)", b->name,
                            b->i[VR_counter], r[VR_time]);
            else
                log_message(b, fmi2Discard, "logStatusDiscard", "%s: counter = %d = counter_max at t = %.15g "
                            "s: the step is discarded (fmi2Discard, fmi2Terminated = false)", b->name,
                            b->i[VR_counter], r[VR_time]);
            return fmi2Discard;
        }
    }
#endif
    return fmi2OK;
}

/* The parameters' allowed ranges: log the first one out of range and return fmi2Error. */
static fmi2Status check_parameters(Block *b) {
    const fmi2Real *r = b->r;
    if (isnan(r[VR_fail_at]) || r[VR_fail_at] == -INFINITY)
        FAIL(b, "%s: fail_at = %g s: allowed (-inf, inf] s", b->name, r[VR_fail_at]);
#ifdef VR_fail_status
    if (isnan(r[VR_fail_get_at]) || r[VR_fail_get_at] == -INFINITY)
        FAIL(b, "%s: fail_get_at = %g s: allowed (-inf, inf] s", b->name, r[VR_fail_get_at]);
    if (isnan(r[VR_fail_set_at]) || r[VR_fail_set_at] == -INFINITY)
        FAIL(b, "%s: fail_set_at = %g s: allowed (-inf, inf] s", b->name, r[VR_fail_set_at]);
    if (b->i[VR_fail_status] < fmi2Discard || b->i[VR_fail_status] > fmi2Fatal)
        FAIL(b, "%s: fail_status = %d: allowed 2 (fmi2Discard), 3 (fmi2Error) or 4 (fmi2Fatal)", b->name,
             (int)b->i[VR_fail_status]);
#endif
#if BLOCK_KIND == BLOCK_RAMP
    if (!isfinite(r[VR_slope])) FAIL(b, "%s: slope = %g 1/s: allowed (-inf, inf) 1/s", b->name, r[VR_slope]);
    if (!isfinite(r[VR_offset])) FAIL(b, "%s: offset = %g: allowed (-inf, inf)", b->name, r[VR_offset]);
#endif
#if BLOCK_KIND == BLOCK_GAIN || BLOCK_KIND == BLOCK_FIRST_ORDER || BLOCK_KIND == BLOCK_FEEDTHROUGH
    if (!isfinite(r[VR_k])) FAIL(b, "%s: k = %g: allowed (-inf, inf)", b->name, r[VR_k]);
#endif
#if BLOCK_KIND == BLOCK_FIRST_ORDER
    if (!(r[VR_tau] > 0.0) || !isfinite(r[VR_tau]))
        FAIL(b, "%s: tau = %g s: allowed (0, inf) s", b->name, r[VR_tau]);
    if (!isfinite(r[VR_y_start]))
        FAIL(b, "%s: y_start = %g: allowed (-inf, inf)", b->name, r[VR_y_start]);
#endif
#if BLOCK_KIND == BLOCK_BOUNCING_BALL
    if (!(r[VR_g] > 0.0) || !isfinite(r[VR_g])) FAIL(b, "%s: g = %g m/s2: allowed (0, inf) m/s2", b->name, r[VR_g]);
    if (!(r[VR_e] >= 0.0 && r[VR_e] <= 1.0)) FAIL(b, "%s: e = %g: allowed [0, 1]", b->name, r[VR_e]);
    if (!(r[VR_h_start] >= 0.0) || !isfinite(r[VR_h_start]))
        FAIL(b, "%s: h_start = %g m: allowed [0, inf) m", b->name, r[VR_h_start]);
    if (!isfinite(r[VR_v_start])) FAIL(b, "%s: v_start = %g m/s: allowed (-inf, inf) m/s", b->name, r[VR_v_start]);
    if (!(r[VR_v_min] > 0.0) || !isfinite(r[VR_v_min]))
        FAIL(b, "%s: v_min = %g m/s: allowed (0, inf) m/s", b->name, r[VR_v_min]);
#endif
#if BLOCK_KIND == BLOCK_TERMINATE
    if (!(r[VR_period] > 0.0) || !isfinite(r[VR_period]))
        FAIL(b, "%s: period = %g s: allowed (0, inf) s", b->name, r[VR_period]);
    if (b->i[VR_counter_max] < 2) FAIL(b, "%s: counter_max = %d: allowed 2 .. %d", b->name, b->i[VR_counter_max],
                                       INT32_MAX);
#endif
    return fmi2OK;
}

/* ---- the FMI 2.0 API ---------------------------------------------------------------------- */

/* Declared with the standard's function types, so that the compiler checks each signature. */
FMI2_EXPORT fmi2GetTypesPlatformTYPE fmi2GetTypesPlatform;
FMI2_EXPORT fmi2GetVersionTYPE fmi2GetVersion;
FMI2_EXPORT fmi2SetDebugLoggingTYPE fmi2SetDebugLogging;
FMI2_EXPORT fmi2InstantiateTYPE fmi2Instantiate;
FMI2_EXPORT fmi2FreeInstanceTYPE fmi2FreeInstance;
FMI2_EXPORT fmi2SetupExperimentTYPE fmi2SetupExperiment;
FMI2_EXPORT fmi2EnterInitializationModeTYPE fmi2EnterInitializationMode;
FMI2_EXPORT fmi2ExitInitializationModeTYPE fmi2ExitInitializationMode;
FMI2_EXPORT fmi2TerminateTYPE fmi2Terminate;
FMI2_EXPORT fmi2ResetTYPE fmi2Reset;
FMI2_EXPORT fmi2GetRealTYPE fmi2GetReal;
FMI2_EXPORT fmi2GetIntegerTYPE fmi2GetInteger;
FMI2_EXPORT fmi2GetBooleanTYPE fmi2GetBoolean;
FMI2_EXPORT fmi2GetStringTYPE fmi2GetString;
FMI2_EXPORT fmi2SetRealTYPE fmi2SetReal;
FMI2_EXPORT fmi2SetIntegerTYPE fmi2SetInteger;
FMI2_EXPORT fmi2SetBooleanTYPE fmi2SetBoolean;
FMI2_EXPORT fmi2SetStringTYPE fmi2SetString;
FMI2_EXPORT fmi2GetFMUstateTYPE fmi2GetFMUstate;
FMI2_EXPORT fmi2SetFMUstateTYPE fmi2SetFMUstate;
FMI2_EXPORT fmi2FreeFMUstateTYPE fmi2FreeFMUstate;
FMI2_EXPORT fmi2SerializedFMUstateSizeTYPE fmi2SerializedFMUstateSize;
FMI2_EXPORT fmi2SerializeFMUstateTYPE fmi2SerializeFMUstate;
FMI2_EXPORT fmi2DeSerializeFMUstateTYPE fmi2DeSerializeFMUstate;
FMI2_EXPORT fmi2GetDirectionalDerivativeTYPE fmi2GetDirectionalDerivative;
FMI2_EXPORT fmi2SetRealInputDerivativesTYPE fmi2SetRealInputDerivatives;
FMI2_EXPORT fmi2GetRealOutputDerivativesTYPE fmi2GetRealOutputDerivatives;
FMI2_EXPORT fmi2DoStepTYPE fmi2DoStep;
FMI2_EXPORT fmi2CancelStepTYPE fmi2CancelStep;
FMI2_EXPORT fmi2GetStatusTYPE fmi2GetStatus;
FMI2_EXPORT fmi2GetRealStatusTYPE fmi2GetRealStatus;
FMI2_EXPORT fmi2GetIntegerStatusTYPE fmi2GetIntegerStatus;
FMI2_EXPORT fmi2GetBooleanStatusTYPE fmi2GetBooleanStatus;
FMI2_EXPORT fmi2GetStringStatusTYPE fmi2GetStringStatus;

/* The component as a Block, or NULL (the caller returns fmi2Error: there is no logger). */
#define BLOCK_OR_RETURN(c)                                                                        \
    Block *b = (Block *)(c);                                                                      \
    if (b == NULL) return fmi2Error

const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }

const char *fmi2GetVersion(void) { return fmi2Version; }

static const char *const log_categories[] = {"logStatusError", "logStatusDiscard", "logEvents"};

fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean loggingOn, size_t nCategories,
                               const fmi2String categories[]) {
    BLOCK_OR_RETURN(c);
    for (size_t i = 0; i < nCategories; i++) {
        int known = 0;
        for (size_t j = 0; categories != NULL && categories[i] != NULL && j < 3; j++)
            known |= strcmp(categories[i], log_categories[j]) == 0;
        if (!known) {
            log_message(b, fmi2Error, "logStatusError", "%s: fmi2SetDebugLogging: unknown log category "
                        "'%s': allowed logStatusError, logStatusDiscard, logEvents", b->name,
                        categories && categories[i] ? categories[i] : "(null)");
            return fmi2Error;
        }
    }
    (void)loggingOn; /* every category is always logged (the blocks log rarely) */
    return fmi2OK;
}

fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType, fmi2String fmuGUID,
                              fmi2String fmuResourceLocation, const fmi2CallbackFunctions *functions,
                              fmi2Boolean visible, fmi2Boolean loggingOn) {
    (void)fmuResourceLocation;
    (void)visible;
    if (functions == NULL || functions->allocateMemory == NULL || functions->freeMemory == NULL)
        return NULL; /* no way to allocate, and maybe no logger to say so */
    Block probe = {.logger = functions->logger, .environment = functions->componentEnvironment,
                   .name = (char *)(instanceName ? instanceName : "(null)")};
    if (instanceName == NULL || instanceName[0] == '\0') {
        log_message(&probe, fmi2Error, "logStatusError", "fmi2Instantiate: the instance name is empty");
        return NULL;
    }
    if (fmuType != fmi2CoSimulation) {
        log_message(&probe, fmi2Error, "logStatusError",
                    "%s: fmi2Instantiate: this FMU supports co-simulation only", instanceName);
        return NULL;
    }
    if (fmuGUID == NULL || strcmp(fmuGUID, MODEL_GUID) != 0) {
        log_message(&probe, fmi2Error, "logStatusError", "%s: fmi2Instantiate: guid %s does not match "
                    "the binary's %s", instanceName, fmuGUID ? fmuGUID : "(null)", MODEL_GUID);
        return NULL;
    }
    Block *b = functions->allocateMemory(1, sizeof *b);
    char *name = functions->allocateMemory(strlen(instanceName) + 1, 1);
    if (b == NULL || name == NULL) {
        log_message(&probe, fmi2Error, "logStatusError", "%s: fmi2Instantiate: out of memory", instanceName);
        functions->freeMemory(b);
        functions->freeMemory(name);
        return NULL;
    }
    strcpy(name, instanceName);
    b->logger = functions->logger;
    b->free_memory = functions->freeMemory;
    b->environment = functions->componentEnvironment;
    b->name = name;
    (void)loggingOn;
    b->state = ST_INSTANTIATED;
    set_start_values(b);
    return b;
}

void fmi2FreeInstance(fmi2Component c) {
    Block *b = (Block *)c;
    if (b == NULL) return;
    fmi2CallbackFreeMemory free_memory = b->free_memory;
    free_memory(b->name);
    free_memory(b);
}

fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean toleranceDefined, fmi2Real tolerance,
                               fmi2Real startTime, fmi2Boolean stopTimeDefined, fmi2Real stopTime) {
    (void)toleranceDefined;
    (void)tolerance;
    BLOCK_OR_RETURN(c);
    if (b->state != ST_INSTANTIATED) return wrong_state(b, "fmi2SetupExperiment");
    if (!isfinite(startTime)) FAIL(b, "%s: startTime = %g s: allowed (-inf, inf) s", b->name, startTime);
    if (stopTimeDefined && !(stopTime >= startTime))
        FAIL(b, "%s: stopTime = %g s: allowed [startTime, inf) s", b->name, stopTime);
    b->r[VR_time] = b->start_time = startTime;
    return fmi2OK;
}

fmi2Status fmi2EnterInitializationMode(fmi2Component c) {
    BLOCK_OR_RETURN(c);
    if (b->state != ST_INSTANTIATED) return wrong_state(b, "fmi2EnterInitializationMode");
    b->state = ST_INIT_MODE;
    return fmi2OK;
}

fmi2Status fmi2ExitInitializationMode(fmi2Component c) {
    BLOCK_OR_RETURN(c);
    if (b->state != ST_INIT_MODE) return wrong_state(b, "fmi2ExitInitializationMode");
    if (check_parameters(b) != fmi2OK) return fmi2Error;
    calculate_initial_outputs(b);
    b->state = ST_STEP_COMPLETE;
    return fmi2OK;
}

fmi2Status fmi2Terminate(fmi2Component c) {
    BLOCK_OR_RETURN(c);
    if (b->state != ST_STEP_COMPLETE && b->state != ST_STEP_FAILED) return wrong_state(b, "fmi2Terminate");
    b->state = ST_TERMINATED;
    return fmi2OK;
}

fmi2Status fmi2Reset(fmi2Component c) {
    BLOCK_OR_RETURN(c);
    set_start_values(b);
    b->state = ST_INSTANTIATED;
    return fmi2OK;
}

/* Check a value-reference list: non-NULL arrays for a non-empty list, each reference known. */
static fmi2Status check_refs(const Block *b, const char *call, const fmi2ValueReference vr[], size_t nvr,
                             const void *values, size_t n_known) {
    if (nvr > 0 && (vr == NULL || values == NULL)) {
        log_message(b, fmi2Error, "logStatusError", "%s: %s: NULL array for %zu value references", b->name,
                    call, nvr);
        return fmi2Error;
    }
    for (size_t i = 0; i < nvr; i++) {
        if (vr[i] >= n_known) {
            if (n_known == 0)
                log_message(b, fmi2Error, "logStatusError", "%s: %s: value reference %u: this FMU has no "
                            "variables of this type", b->name, call, vr[i]);
            else
                log_message(b, fmi2Error, "logStatusError", "%s: %s: value reference %u: allowed 0 .. %zu",
                            b->name, call, vr[i], n_known - 1);
            return fmi2Error;
        }
    }
    return fmi2OK;
}

/* A getter may run after fmi2EnterInitializationMode; it sees the outputs of the moment. */
static fmi2Status begin_get(Block *b, const char *call, const fmi2ValueReference vr[], size_t nvr,
                            const void *values, size_t n_known) {
    if (b->state == ST_INSTANTIATED) return wrong_state(b, call);
    if (check_refs(b, call, vr, nvr, values, n_known) != fmi2OK) return fmi2Error;
    if (b->state == ST_INIT_MODE)
        calculate_initial_outputs(b);
    else if (b->state == ST_STEP_COMPLETE)
        update_outputs(b);
    return fmi2OK;
}

/* A setter changes inputs (not in the states after a step failed or the end) and, before
 * fmi2ExitInitializationMode, parameters; nothing else. */
static fmi2Status begin_set(const Block *b, const char *call, const fmi2ValueReference vr[], size_t nvr,
                            const void *values, size_t n_known, const VarKind kinds[]) {
    if (b->state == ST_TERMINATED || b->state == ST_ERROR || b->state == ST_STEP_FAILED)
        return wrong_state(b, call);
    if (check_refs(b, call, vr, nvr, values, n_known) != fmi2OK) return fmi2Error;
    for (size_t i = 0; i < nvr; i++) {
        const VarKind kind = kinds[vr[i]];
        const int allowed = kind == V_INPUT || (kind == V_PARAMETER && b->state != ST_STEP_COMPLETE);
        if (!allowed) {
            log_message(b, fmi2Error, "logStatusError", "%s: %s: value reference %u is %s and "
                        "cannot be set in state %s", b->name, call, vr[i],
                        kind == V_PARAMETER ? "a fixed parameter" : kind == V_OUTPUT ? "an output" : "time",
                        state_names[b->state]);
            return fmi2Error;
        }
    }
    return fmi2OK;
}

#ifdef VR_fail_status
/* The deliberate failure of a getter or setter: its message and fail_status; fmi2Error and
 * fmi2Fatal put the instance in the error state, fmi2Discard leaves the state as it was. */
static fmi2Status fail_on_purpose(Block *b, const char *call) {
    const fmi2Status status = (fmi2Status)b->i[VR_fail_status];
    log_message(b, status, status == fmi2Discard ? "logStatusDiscard" : "logStatusError",
                "%s: deliberate failure of %s at t = %.15g s", b->name, call, b->r[VR_time]);
    if (status != fmi2Discard) b->state = ST_ERROR;
    return status;
}

/* fmi2Get* and fmi2Set* fail on purpose once a doStep has brought the FMU to `at` or later. */
#define FAIL_IO_AT(b, call, at)                                                                   \
    do {                                                                                          \
        if ((b)->state == ST_STEP_COMPLETE && (b)->r[VR_time] >= (at)) return fail_on_purpose((b), (call)); \
    } while (0)
#define FAIL_GET(b, call) FAIL_IO_AT(b, call, (b)->r[VR_fail_get_at])
#define FAIL_SET(b, call) FAIL_IO_AT(b, call, (b)->r[VR_fail_set_at])
#else
#define FAIL_GET(b, call) ((void)0)
#define FAIL_SET(b, call) ((void)0)
#endif

fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Real value[]) {
    BLOCK_OR_RETURN(c);
    FAIL_GET(b, "fmi2GetReal");
    if (begin_get(b, "fmi2GetReal", vr, nvr, value, N_REALS) != fmi2OK) return fmi2Error;
    for (size_t i = 0; i < nvr; i++) value[i] = b->r[vr[i]];
    return fmi2OK;
}

fmi2Status fmi2GetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Integer value[]) {
    BLOCK_OR_RETURN(c);
    FAIL_GET(b, "fmi2GetInteger");
    if (begin_get(b, "fmi2GetInteger", vr, nvr, value, N_INTEGERS) != fmi2OK) return fmi2Error;
    for (size_t i = 0; i < nvr; i++) value[i] = b->i[vr[i]];
    return fmi2OK;
}

fmi2Status fmi2GetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Boolean value[]) {
    BLOCK_OR_RETURN(c);
    FAIL_GET(b, "fmi2GetBoolean");
    if (begin_get(b, "fmi2GetBoolean", vr, nvr, value, N_BOOLEANS) != fmi2OK) return fmi2Error;
    for (size_t i = 0; i < nvr; i++) value[i] = b->bo[vr[i]];
    return fmi2OK;
}

fmi2Status fmi2GetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2String value[]) {
    BLOCK_OR_RETURN(c);
    FAIL_GET(b, "fmi2GetString");
    if (begin_get(b, "fmi2GetString", vr, nvr, value, N_STRINGS) != fmi2OK) return fmi2Error;
    for (size_t i = 0; i < nvr; i++) value[i] = b->s[vr[i]]; /* valid until the variable changes */
    return fmi2OK;
}

fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Real value[]) {
    BLOCK_OR_RETURN(c);
    FAIL_SET(b, "fmi2SetReal");
    if (begin_set(b, "fmi2SetReal", vr, nvr, value, N_REALS, real_kinds) != fmi2OK) return fmi2Error;
    for (size_t i = 0; i < nvr; i++) b->r[vr[i]] = value[i];
    return fmi2OK;
}

fmi2Status fmi2SetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                          const fmi2Integer value[]) {
    BLOCK_OR_RETURN(c);
    FAIL_SET(b, "fmi2SetInteger");
    if (begin_set(b, "fmi2SetInteger", vr, nvr, value, N_INTEGERS, integer_kinds) != fmi2OK) return fmi2Error;
    for (size_t i = 0; i < nvr; i++) b->i[vr[i]] = value[i];
    return fmi2OK;
}

fmi2Status fmi2SetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                          const fmi2Boolean value[]) {
    BLOCK_OR_RETURN(c);
    FAIL_SET(b, "fmi2SetBoolean");
    if (begin_set(b, "fmi2SetBoolean", vr, nvr, value, N_BOOLEANS, boolean_kinds) != fmi2OK) return fmi2Error;
    for (size_t i = 0; i < nvr; i++) b->bo[vr[i]] = value[i] != fmi2False;
    return fmi2OK;
}

fmi2Status fmi2SetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2String value[]) {
    BLOCK_OR_RETURN(c);
    FAIL_SET(b, "fmi2SetString");
    if (begin_set(b, "fmi2SetString", vr, nvr, value, N_STRINGS, string_kinds) != fmi2OK) return fmi2Error;
    for (size_t i = 0; i < nvr; i++) { /* all or nothing: check every value first */
        if (value[i] == NULL || strlen(value[i]) >= STRING_CAPACITY) {
            log_message(b, fmi2Error, "logStatusError", "%s: fmi2SetString: value reference %u: %s", b->name,
                        vr[i], value[i] == NULL ? "NULL string" : "longer than 255 bytes");
            return fmi2Error;
        }
    }
    for (size_t i = 0; i < nvr; i++) strcpy(b->s[vr[i]], value[i]);
    return fmi2OK;
}

/* Capabilities the modelDescription does not claim: a logged fmi2Error, no state change. */
#define NOT_SUPPORTED(call, why)                                                                  \
    BLOCK_OR_RETURN(c);                                                                           \
    log_message(b, fmi2Error, "logStatusError", "%s: %s is not supported (%s)", b->name, call, why); \
    return fmi2Error

fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *FMUstate) {
    (void)FMUstate;
    NOT_SUPPORTED("fmi2GetFMUstate", "canGetAndSetFMUstate is false");
}

fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate FMUstate) {
    (void)FMUstate;
    NOT_SUPPORTED("fmi2SetFMUstate", "canGetAndSetFMUstate is false");
}

fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *FMUstate) {
    (void)FMUstate;
    NOT_SUPPORTED("fmi2FreeFMUstate", "canGetAndSetFMUstate is false");
}

fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate FMUstate, size_t *size) {
    (void)FMUstate;
    (void)size;
    NOT_SUPPORTED("fmi2SerializedFMUstateSize", "canSerializeFMUstate is false");
}

fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate FMUstate, fmi2Byte serializedState[],
                                 size_t size) {
    (void)FMUstate;
    (void)serializedState;
    (void)size;
    NOT_SUPPORTED("fmi2SerializeFMUstate", "canSerializeFMUstate is false");
}

fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte serializedState[], size_t size,
                                   fmi2FMUstate *FMUstate) {
    (void)serializedState;
    (void)size;
    (void)FMUstate;
    NOT_SUPPORTED("fmi2DeSerializeFMUstate", "canSerializeFMUstate is false");
}

fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference vUnknown_ref[],
                                        size_t nUnknown, const fmi2ValueReference vKnown_ref[], size_t nKnown,
                                        const fmi2Real dvKnown[], fmi2Real dvUnknown[]) {
    (void)vUnknown_ref;
    (void)nUnknown;
    (void)vKnown_ref;
    (void)nKnown;
    (void)dvKnown;
    (void)dvUnknown;
    NOT_SUPPORTED("fmi2GetDirectionalDerivative", "providesDirectionalDerivative is false");
}

fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                       const fmi2Integer order[], const fmi2Real value[]) {
    (void)vr;
    (void)nvr;
    (void)order;
    (void)value;
    NOT_SUPPORTED("fmi2SetRealInputDerivatives", "canInterpolateInputs is false");
}

fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                        const fmi2Integer order[], fmi2Real value[]) {
    (void)vr;
    (void)nvr;
    (void)order;
    (void)value;
    NOT_SUPPORTED("fmi2GetRealOutputDerivatives", "maxOutputDerivativeOrder is 0");
}

fmi2Status fmi2DoStep(fmi2Component c, fmi2Real currentCommunicationPoint, fmi2Real communicationStepSize,
                      fmi2Boolean noSetFMUStatePriorToCurrentPoint) {
    (void)noSetFMUStatePriorToCurrentPoint;
    BLOCK_OR_RETURN(c);
    const fmi2Real t = currentCommunicationPoint, h = communicationStepSize, now = b->r[VR_time];
    if (b->state != ST_STEP_COMPLETE) return wrong_state(b, "fmi2DoStep");
    if (!(h > 0.0) || !isfinite(h))
        FAIL(b, "%s: fmi2DoStep: communicationStepSize = %g s: allowed (0, inf) s", b->name, h);
    if (!(fabs(t - now) <= 1e-9 * fmax(fabs(now), h)))
        FAIL(b, "%s: fmi2DoStep: currentCommunicationPoint = %.17g s, but the FMU is at t = %.17g s: "
             "allowed: the end of the previous step", b->name, t, now);
    const fmi2Real end = t + h;
#ifdef VR_fail_status
    const fmi2Status fail_status = (fmi2Status)b->i[VR_fail_status];
#else
    const fmi2Status fail_status = fmi2Error;
#endif
    if (end > b->r[VR_fail_at] + 1e-9 * h) {
        log_message(b, fail_status, fail_status == fmi2Discard ? "logStatusDiscard" : "logStatusError",
                    "%s: deliberate failure at t = %.15g s: the step to %.15g s would pass fail_at = %.15g s",
                    b->name, t, end, b->r[VR_fail_at]);
        b->state = fail_status == fmi2Discard ? ST_STEP_FAILED : ST_ERROR;
        return fail_status;
    }
    const fmi2Status status = advance(b, t, h, end);
    if (status == fmi2OK) b->r[VR_time] = end;
    return status;
}

fmi2Status fmi2CancelStep(fmi2Component c) {
    NOT_SUPPORTED("fmi2CancelStep", "canRunAsynchronuously is false");
}

/* The status functions answer after a step (complete or failed) and after fmi2Terminate. */
#define STATUS_OR_RETURN(c, call)                                                                 \
    BLOCK_OR_RETURN(c);                                                                           \
    if (b->state != ST_STEP_COMPLETE && b->state != ST_STEP_FAILED && b->state != ST_TERMINATED)  \
    return wrong_state(b, call)

fmi2Status fmi2GetStatus(fmi2Component c, const fmi2StatusKind s, fmi2Status *value) {
    (void)s;
    (void)value;
    STATUS_OR_RETURN(c, "fmi2GetStatus");
    return fmi2Discard; /* doStep never returns fmi2Pending */
}

fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind s, fmi2Real *value) {
    STATUS_OR_RETURN(c, "fmi2GetRealStatus");
    if (s != fmi2LastSuccessfulTime || value == NULL) return fmi2Discard;
    *value = b->r[VR_time]; /* the end of the last step, or where a discarded step stopped */
    return fmi2OK;
}

fmi2Status fmi2GetIntegerStatus(fmi2Component c, const fmi2StatusKind s, fmi2Integer *value) {
    (void)s;
    (void)value;
    STATUS_OR_RETURN(c, "fmi2GetIntegerStatus");
    return fmi2Discard;
}

fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind s, fmi2Boolean *value) {
    STATUS_OR_RETURN(c, "fmi2GetBooleanStatus");
    if (s != fmi2Terminated || value == NULL) return fmi2Discard;
    *value = b->terminated; /* only the terminate block ever asks to end the simulation */
    return fmi2OK;
}

fmi2Status fmi2GetStringStatus(fmi2Component c, const fmi2StatusKind s, fmi2String *value) {
    (void)s;
    (void)value;
    STATUS_OR_RETURN(c, "fmi2GetStringStatus");
    return fmi2Discard;
}
