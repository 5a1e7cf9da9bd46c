/*
 * FMU states: see sbw_state.h. The serialized layout (all integers little endian, floats as
 * IEEE 754 binary64 little endian), the same envelope as the Python FMUs' states:
 *
 *   offset  size  field
 *   0       8     magic "SBWSTATE"
 *   8       4     envelope version (uint32) = 1
 *   12      4     length of the model identifier (uint32)
 *   16      4     length of the GUID (uint32)
 *   20      8     length of the payload (uint64)
 *   28      4     CRC-32 of the payload (uint32, zlib's)
 *   32      ...   model identifier, GUID, payload; nothing after it
 *
 * The payload, in this order and nothing else:
 *   u32 layout version (SBW_LAYOUT_VERSION)
 *   u8 FMI state (0 instantiated .. 5 error), u8 initialized, f64 time, str first error
 *   every variable in value-reference order: f64 (Real), u8 0/1 (Boolean), str (String)
 *   the estimator's state: the fields of STATE_FIELDS below, in order, f64 or u8 0/1
 * where str is a u32 length (< SBW_MAX_STRING) and that many bytes (no NUL). The constants the
 * estimator derives from the parameters are not in the state: reading rebuilds them from the
 * state's parameters, as fmi2ExitInitializationMode does, and then fills in the fields.
 * Reading checks every length against the bytes left, every flag for 0/1, the time and the
 * estimator's floats for finiteness, the outputs for finiteness, the parameters of an
 * initialized state as exitInitializationMode does, and refuses a byte left over.
 */
#include "sbw_state.h"

#include <math.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "sbw_variables.h"

#define STATE_MAGIC "SBWSTATE"
#define ENVELOPE_VERSION 1u
#define SBW_LAYOUT_VERSION 2u
#define HANDLE_MAGIC 0x53424e53u /* "SBNS" */

typedef struct {
    unsigned magic;
    sbw_model m;
} sbw_handle;

sbw_model *sbw_state_new(void) {
    sbw_handle *h = (sbw_handle *)calloc(1, sizeof *h);
    if (h == NULL) return NULL;
    h->magic = HANDLE_MAGIC;
    return &h->m;
}

void *sbw_state_handle(sbw_model *m) { return (char *)m - offsetof(sbw_handle, m); }

sbw_model *sbw_state_check(void *handle) {
    sbw_handle *h = (sbw_handle *)handle;
    return h != NULL && h->magic == HANDLE_MAGIC ? &h->m : NULL;
}

void sbw_state_free(void *handle) {
    sbw_handle *h = (sbw_handle *)handle;
    if (h == NULL || h->magic != HANDLE_MAGIC) return;
    h->magic = 0;
    free(h);
}

/* --- the estimator's state ---------------------------------------------------------------- */

enum { F64 = 0, U8 = 1 };
typedef struct {
    const char *name;
    int kind;
    size_t offset; /* in sbw_estimator */
} sbw_field;

#define D(f) {#f, F64, offsetof(sbw_estimator, f)}
#define B(f) {#f, U8, offsetof(sbw_estimator, f)}
static const sbw_field STATE_FIELDS[] = {
    B(dob.has_z), B(dob.has_last_position), D(dob.z), D(dob.last_force), D(dob.velocity), D(dob.friction_velocity_estimate),
    D(dob.last_position), D(dob.disturbance), D(dob.load_force),
    B(dr.has_lookup), D(dr.lookup_accel),
    B(dr.logic.saturated), D(dr.logic.delta_emax), D(dr.logic.dwell), D(dr.logic.candidate),
    B(dr.logic.steer_rate.has_previous), D(dr.logic.steer_rate.previous), D(dr.logic.steer_rate.smoothed),
    D(dr.logic.steer_rate.rate),
    B(dr.logic.jerk.has_previous), D(dr.logic.jerk.previous), D(dr.logic.jerk.smoothed), D(dr.logic.jerk.rate),
    D(kalman.x1), D(kalman.x2), D(kalman.p11), D(kalman.p12), D(kalman.p22), D(kalman.k1), D(kalman.k2),
    B(force.started), B(force.restart), B(force.restart_rough), D(force.a1), D(force.a2), D(force.r1),
    D(force.r2), D(force.roll), D(force.roll_rate), D(force.force_max), D(force.phi), D(force.gxx), D(force.gxy),
    D(force.grip_trail), D(force.relaxed), D(force.cxx), D(force.cxy), D(force.lag1), D(force.lag2),
    D(force.hp1), D(force.hp2), D(force.roughness_power), D(force.phi_model), D(force.gain),
    D(force.gain_variance), D(force.applied_gain), D(force.offset_mean), D(force.offset), D(force.innovation),
    D(force.q), D(force.force_torque), D(force.model_torque), D(force.specific_force), D(force.consistency),
    D(force.smooth), D(force.dr_share), D(force.reliability), D(force.crossover), D(force.model), D(force.doubt),
    B(has_last_steer), B(gap), D(last_steer),
};
#undef D
#undef B
#define N_FIELDS ((int)(sizeof STATE_FIELDS / sizeof STATE_FIELDS[0]))

/* --- writing ------------------------------------------------------------------------------- */

static size_t header_size(void) { return 32 + strlen(SBW_MODEL_IDENTIFIER) + strlen(SBW_GUID); }

static size_t payload_size(const sbw_model *m) {
    size_t n = 4 + 1 + 1 + 8 + 4 + strlen(m->error);
    for (int i = 0; i < SBW_N_VARIABLES; i++) {
        const sbw_variable *v = &SBW_VARIABLES[i];
        n += v->type == SBW_REAL ? 8 : v->type == SBW_BOOLEAN ? 1 : 4 + strlen((const char *)m + v->offset);
    }
    for (int i = 0; i < N_FIELDS; i++) n += STATE_FIELDS[i].kind == F64 ? 8 : 1;
    return n;
}

size_t sbw_state_size(const sbw_model *m) { return header_size() + payload_size(m); }

static uint32_t crc32_of(const unsigned char *p, size_t n) { /* zlib's CRC-32 */
    uint32_t crc = 0xFFFFFFFFu;
    for (size_t i = 0; i < n; i++) {
        crc ^= p[i];
        for (int k = 0; k < 8; k++) crc = (crc >> 1) ^ (0xEDB88320u & (0u - (crc & 1u)));
    }
    return ~crc;
}

static unsigned char *put_uint(unsigned char *out, uint64_t v, int bytes) {
    for (int i = 0; i < bytes; i++) out[i] = (unsigned char)(v >> (8 * i));
    return out + bytes;
}

static unsigned char *put_f64(unsigned char *out, double x) {
    uint64_t bits;
    memcpy(&bits, &x, 8);
    return put_uint(out, bits, 8);
}

static unsigned char *put_str(unsigned char *out, const char *s) {
    size_t n = strlen(s);
    out = put_uint(out, n, 4);
    memcpy(out, s, n);
    return out + n;
}

void sbw_state_write(const sbw_model *m, unsigned char *out) {
    size_t model = strlen(SBW_MODEL_IDENTIFIER), guid = strlen(SBW_GUID), payload = payload_size(m);
    unsigned char *body = out + 32 + model + guid, *p = body;
    const char *est = (const char *)&m->est;
    p = put_uint(p, SBW_LAYOUT_VERSION, 4);
    p = put_uint(p, (uint64_t)m->state, 1);
    p = put_uint(p, (uint64_t)(m->initialized != 0), 1);
    p = put_f64(p, m->time);
    p = put_str(p, m->error);
    for (int i = 0; i < SBW_N_VARIABLES; i++) {
        const sbw_variable *v = &SBW_VARIABLES[i];
        const char *at = (const char *)m + v->offset;
        if (v->type == SBW_REAL) p = put_f64(p, *(const double *)at);
        else if (v->type == SBW_BOOLEAN) p = put_uint(p, (uint64_t)(*(const int *)at != 0), 1);
        else p = put_str(p, at);
    }
    for (int i = 0; i < N_FIELDS; i++) {
        const char *at = est + STATE_FIELDS[i].offset;
        if (STATE_FIELDS[i].kind == F64) p = put_f64(p, *(const double *)at);
        else p = put_uint(p, (uint64_t)(*(const int *)at != 0), 1);
    }
    memcpy(out, STATE_MAGIC, 8);
    put_uint(out + 8, ENVELOPE_VERSION, 4);
    put_uint(out + 12, model, 4);
    put_uint(out + 16, guid, 4);
    put_uint(out + 20, payload, 8);
    put_uint(out + 28, crc32_of(body, payload), 4);
    memcpy(out + 32, SBW_MODEL_IDENTIFIER, model);
    memcpy(out + 32 + model, SBW_GUID, guid);
}

/* --- reading -------------------------------------------------------------------------------- */

typedef struct {
    const unsigned char *p;
    size_t left;
    char *why;
    unsigned long nwhy;
} reader;

static uint64_t get_uint(const unsigned char *p, int bytes) {
    uint64_t v = 0;
    for (int i = bytes - 1; i >= 0; i--) v = (v << 8) | p[i];
    return v;
}

static int refuse(reader *r, const char *what) {
    snprintf(r->why, r->nwhy, "%s", what);
    return -1;
}

static int take(reader *r, size_t n, const unsigned char **at, const char *what) {
    char text[200];
    if (n > r->left) {
        snprintf(text, sizeof text, "truncated: %s needs %lu bytes, %lu left", what, (unsigned long)n,
                 (unsigned long)r->left);
        return refuse(r, text);
    }
    *at = r->p;
    r->p += n;
    r->left -= n;
    return 0;
}

static int read_flag(reader *r, int *out, const char *what) {
    const unsigned char *at;
    char text[200];
    if (take(r, 1, &at, what)) return -1;
    if (*at > 1) {
        snprintf(text, sizeof text, "%s is %u, not 0 or 1", what, *at);
        return refuse(r, text);
    }
    *out = *at;
    return 0;
}

static int read_f64(reader *r, double *out, const char *what, int finite) {
    const unsigned char *at;
    uint64_t bits;
    char text[200];
    if (take(r, 8, &at, what)) return -1;
    bits = get_uint(at, 8);
    memcpy(out, &bits, 8);
    if (finite && !isfinite(*out)) {
        snprintf(text, sizeof text, "%s is not finite", what);
        return refuse(r, text);
    }
    return 0;
}

static int read_str(reader *r, char *out, size_t capacity, const char *what) {
    const unsigned char *at;
    size_t n;
    char text[200];
    if (take(r, 4, &at, what)) return -1;
    n = (size_t)get_uint(at, 4);
    if (n >= capacity) {
        snprintf(text, sizeof text, "%s has %lu bytes: at most %lu allowed", what, (unsigned long)n,
                 (unsigned long)(capacity - 1));
        return refuse(r, text);
    }
    if (take(r, n, &at, what)) return -1;
    if (memchr(at, 0, n) != NULL) {
        snprintf(text, sizeof text, "%s holds a NUL byte", what);
        return refuse(r, text);
    }
    memcpy(out, at, n);
    out[n] = '\0';
    return 0;
}

/* at most n bytes of `src` with every byte that is not printable ASCII as '?' (a forged state's
 * names must not put bytes into a message that a host cannot decode) */
static const char *printable(char *dst, const unsigned char *src, size_t n) {
    size_t i = 0;
    for (; i < n && i < 100; i++) dst[i] = (src[i] >= 32 && src[i] < 127) ? (char)src[i] : '?';
    dst[i] = '\0';
    return dst;
}

static int read_envelope(reader *r) {
    const unsigned char *h, *name;
    uint64_t model, guid, payload;
    char text[400];
    if (r->left < 8 || memcmp(r->p, STATE_MAGIC, 8) != 0)
        return refuse(r, "not a serialized FMU state of this project (no SBWSTATE magic)");
    if (take(r, 32, &h, "the header")) return -1;
    if (get_uint(h + 8, 4) != ENVELOPE_VERSION) {
        snprintf(text, sizeof text, "format version %u, this FMU reads version %u", (unsigned)get_uint(h + 8, 4),
                 ENVELOPE_VERSION);
        return refuse(r, text);
    }
    model = get_uint(h + 12, 4);
    guid = get_uint(h + 16, 4);
    payload = get_uint(h + 20, 8);
    if (model > 256 || guid > 256) return refuse(r, "a model identifier or GUID longer than 256 bytes");
    if (take(r, (size_t)model, &name, "the model identifier")) return -1;
    if (model != strlen(SBW_MODEL_IDENTIFIER) || memcmp(name, SBW_MODEL_IDENTIFIER, (size_t)model) != 0) {
        char shown[101];
        snprintf(text, sizeof text, "a state of model '%s', not of '%s'", printable(shown, name, (size_t)model),
                 SBW_MODEL_IDENTIFIER);
        return refuse(r, text);
    }
    if (take(r, (size_t)guid, &name, "the GUID")) return -1;
    if (guid != strlen(SBW_GUID) || memcmp(name, SBW_GUID, (size_t)guid) != 0) {
        char shown[101];
        snprintf(text, sizeof text, "a state with GUID %s, but this FMU's GUID is %s (another build of the model)",
                 printable(shown, name, (size_t)guid), SBW_GUID);
        return refuse(r, text);
    }
    if (payload != r->left) {
        snprintf(text, sizeof text, "%s: the header announces %llu bytes of payload, %lu follow",
                 payload > r->left ? "truncated" : "trailing bytes after the end of the state",
                 (unsigned long long)payload,
                 (unsigned long)r->left);
        return refuse(r, text);
    }
    if (crc32_of(r->p, r->left) != (uint32_t)get_uint(h + 28, 4)) return refuse(r, "corrupted: bad CRC-32");
    return 0;
}

int sbw_state_read(sbw_model *m, const unsigned char *bytes, size_t n, char *why, unsigned long nwhy) {
    reader r = {bytes, n, why, nwhy};
    const unsigned char *at;
    sbw_outputs outputs;
    sbw_estimator dynamic;
    char text[700];
    int state;
    if (read_envelope(&r) || take(&r, 4, &at, "the layout version")) return -1;
    if (get_uint(at, 4) != SBW_LAYOUT_VERSION) {
        snprintf(text, sizeof text, "payload layout version %u, this FMU reads version %u",
                 (unsigned)get_uint(at, 4), SBW_LAYOUT_VERSION);
        return refuse(&r, text);
    }
    memset(m, 0, sizeof *m);
    if (take(&r, 1, &at, "the FMI state")) return -1;
    state = *at;
    if (state >= SBW_N_STATES) {
        snprintf(text, sizeof text, "FMI state %d is not one of 0..%d", state, SBW_N_STATES - 1);
        return refuse(&r, text);
    }
    m->state = state;
    if (read_flag(&r, &m->initialized, "the initialized flag") || read_f64(&r, &m->time, "the time", 1) ||
        read_str(&r, m->error, SBW_MAX_ERROR, "the error message"))
        return -1;
    for (int i = 0; i < SBW_N_VARIABLES; i++) {
        const sbw_variable *v = &SBW_VARIABLES[i];
        char *target = (char *)m + v->offset;
        int ok;
        snprintf(text, sizeof text, "variable '%s'", v->name);
        if (v->type == SBW_REAL) ok = read_f64(&r, (double *)target, text, v->causality == SBW_OUTPUT);
        else if (v->type == SBW_BOOLEAN) ok = read_flag(&r, (int *)target, text);
        else ok = read_str(&r, target, SBW_MAX_STRING, text);
        if (ok) return -1;
    }
    /* the fields, read aside; then the estimator rebuilt from the parameters and filled */
    memset(&dynamic, 0, sizeof dynamic);
    for (int i = 0; i < N_FIELDS; i++) {
        char *target = (char *)&dynamic + STATE_FIELDS[i].offset;
        snprintf(text, sizeof text, "the estimator's %s", STATE_FIELDS[i].name);
        if (STATE_FIELDS[i].kind == F64 ? read_f64(&r, (double *)target, text, 1) : read_flag(&r, (int *)target, text))
            return -1;
    }
    if (r.left != 0) return refuse(&r, "trailing bytes after the estimator's state");
    outputs = m->est.out; /* read with the variables */
    if (m->initialized) {
        if (sbw_check_parameters(&m->p, text, sizeof text)) {
            snprintf(why, nwhy, "its parameters do not build the model: %s", text);
            return -1;
        }
        sbw_estimator_init(&m->est, &m->p);
        for (int i = 0; i < N_FIELDS; i++) {
            size_t size = STATE_FIELDS[i].kind == F64 ? sizeof(double) : sizeof(int);
            memcpy((char *)&m->est + STATE_FIELDS[i].offset, (char *)&dynamic + STATE_FIELDS[i].offset, size);
        }
    } else if (state == SBW_STEP_COMPLETE || state == SBW_STEP_FAILED || state == SBW_TERMINATED) {
        return refuse(&r, "a state after initialization without an initialized estimator");
    }
    m->est.out = outputs;
    sbw_estimator_forget_caches(&m->est);
    return 0;
}
