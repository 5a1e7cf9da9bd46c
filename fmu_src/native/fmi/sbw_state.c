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
 *   u32 layout version (the model's, SBW_MODEL.layout_version)
 *   u8 FMI state (0 instantiated .. 5 error), u8 initialized, f64 time, str first error
 *   every variable in value-reference order: f64 (Real), i32 (Integer), u8 0/1 (Boolean),
 *   str (String)
 *   the model's dynamic state: the fields of SBW_MODEL.fields, in order: f64, u8 0/1, u64 or i32
 * where str is a u32 length (less than the variable's capacity) and that many bytes (no NUL),
 * and i32 is two's complement. What the model derives from the parameters is not in the state:
 * reading rebuilds it from the state's parameters, as fmi2ExitInitializationMode does (the
 * model's init), and then fills in the fields and the variables.
 * Reading checks every length against the bytes left, every flag for 0/1, the time, the f64
 * fields and the Real outputs for finiteness, the parameters of an initialized state as
 * exitInitializationMode does, and refuses a byte left over.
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
#define HANDLE_MAGIC 0x53424e53u /* "SBNS" */
#define ALIGN 16u                /* of the data after the status: enough for any field */

/* --- snapshots in memory ------------------------------------------------------------------ */

static size_t data_offset(void) { return (sizeof(sbw_snapshot) + ALIGN - 1) / ALIGN * ALIGN; }

size_t sbw_snapshot_bytes(void) { return data_offset() + SBW_MODEL.size; }

void *sbw_data(sbw_snapshot *s) { return (char *)s + data_offset(); }

const void *sbw_const_data(const sbw_snapshot *s) { return (const char *)s + data_offset(); }

void sbw_snapshot_copy(sbw_snapshot *dst, const sbw_snapshot *src) {
    dst->model = src->model;
    dst->state = src->state;
    dst->initialized = src->initialized;
    dst->time = src->time;
    memcpy(dst->error, src->error, sizeof dst->error);
    memcpy(sbw_data(dst), sbw_const_data(src), SBW_MODEL.size);
}

sbw_snapshot *sbw_state_new(void) {
    sbw_snapshot *s = (sbw_snapshot *)calloc(1, sbw_snapshot_bytes());
    if (s == NULL) return NULL;
    s->magic = HANDLE_MAGIC;
    s->model = &SBW_MODEL;
    sbw_live_add(SBW_LIVE_STATES, &s->link);
    return s;
}

sbw_snapshot *sbw_state_check(void *handle) {
    sbw_snapshot *s = (sbw_snapshot *)handle;
    return sbw_live_has(SBW_LIVE_STATES, handle) && s->magic == HANDLE_MAGIC && s->model == &SBW_MODEL ? s : NULL;
}

void sbw_state_free(void *handle) {
    sbw_snapshot *s = sbw_state_check(handle);
    if (s == NULL || !sbw_live_take(SBW_LIVE_STATES, handle)) return;
    s->magic = 0; /* poisoned */
    free(s);
}

/* --- writing ------------------------------------------------------------------------------- */

static size_t header_size(void) { return 32 + strlen(SBW_MODEL_IDENTIFIER) + strlen(SBW_GUID); }

static size_t field_size(int kind) { return kind == SBW_F64 || kind == SBW_U64 ? 8 : kind == SBW_U8 ? 1 : 4; }

static size_t payload_size(const sbw_snapshot *s) {
    const char *data = (const char *)sbw_const_data(s);
    size_t n = 4 + 1 + 1 + 8 + 4 + strlen(s->error);
    for (int i = 0; i < SBW_N_VARIABLES; i++) {
        const sbw_variable *v = &SBW_VARIABLES[i];
        n += v->type == SBW_REAL ? 8 : v->type == SBW_INTEGER ? 4 : v->type == SBW_BOOLEAN ? 1
             : 4 + strlen(data + v->offset);
    }
    for (int i = 0; i < SBW_MODEL.n_fields; i++) n += field_size(SBW_MODEL.fields[i].kind);
    return n;
}

size_t sbw_state_size(const sbw_snapshot *s) { return header_size() + payload_size(s); }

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

static unsigned char *put_i32(unsigned char *out, int x) {
    return put_uint(out, (uint64_t)(uint32_t)x, 4); /* two's complement, as uint32 */
}

static unsigned char *put_str(unsigned char *out, const char *s) {
    size_t n = strlen(s);
    out = put_uint(out, n, 4);
    memcpy(out, s, n);
    return out + n;
}

void sbw_state_write(const sbw_snapshot *s, unsigned char *out) {
    size_t model = strlen(SBW_MODEL_IDENTIFIER), guid = strlen(SBW_GUID), payload = payload_size(s);
    unsigned char *body = out + 32 + model + guid, *p = body;
    const char *data = (const char *)sbw_const_data(s);
    p = put_uint(p, SBW_MODEL.layout_version, 4);
    p = put_uint(p, (uint64_t)s->state, 1);
    p = put_uint(p, (uint64_t)(s->initialized != 0), 1);
    p = put_f64(p, s->time);
    p = put_str(p, s->error);
    for (int i = 0; i < SBW_N_VARIABLES; i++) {
        const sbw_variable *v = &SBW_VARIABLES[i];
        const char *at = data + v->offset;
        if (v->type == SBW_REAL) p = put_f64(p, *(const double *)at);
        else if (v->type == SBW_INTEGER) p = put_i32(p, *(const int *)at);
        else if (v->type == SBW_BOOLEAN) p = put_uint(p, (uint64_t)(*(const int *)at != 0), 1);
        else p = put_str(p, at);
    }
    for (int i = 0; i < SBW_MODEL.n_fields; i++) {
        const sbw_field *f = &SBW_MODEL.fields[i];
        const char *at = data + f->offset;
        if (f->kind == SBW_F64) p = put_f64(p, *(const double *)at);
        else if (f->kind == SBW_U8) p = put_uint(p, (uint64_t)(*(const int *)at != 0), 1);
        else if (f->kind == SBW_U64) p = put_uint(p, *(const uint64_t *)at, 8);
        else p = put_i32(p, *(const int *)at);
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
    size_t nwhy;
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
    char text[400];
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
    char text[400];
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
    char text[400];
    if (take(r, 8, &at, what)) return -1;
    bits = get_uint(at, 8);
    memcpy(out, &bits, 8);
    if (finite && !isfinite(*out)) {
        snprintf(text, sizeof text, "%s is not finite", what);
        return refuse(r, text);
    }
    return 0;
}

static int read_u64(reader *r, uint64_t *out, const char *what) {
    const unsigned char *at;
    if (take(r, 8, &at, what)) return -1;
    *out = get_uint(at, 8);
    return 0;
}

static int read_i32(reader *r, int *out, const char *what) {
    const unsigned char *at;
    uint32_t bits;
    if (take(r, 4, &at, what)) return -1;
    bits = (uint32_t)get_uint(at, 4);
    *out = bits <= 0x7FFFFFFFu ? (int)bits : -(int)(~bits) - 1; /* two's complement, portably */
    return 0;
}

static int read_str(reader *r, char *out, size_t capacity, const char *what) {
    const unsigned char *at;
    size_t n;
    char text[400];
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
                 (unsigned long long)payload, (unsigned long)r->left);
        return refuse(r, text);
    }
    if (crc32_of(r->p, r->left) != (uint32_t)get_uint(h + 28, 4)) return refuse(r, "corrupted: bad CRC-32");
    return 0;
}

/* the variables, then the fields, of the payload into `data` (after the status) */
static int read_values(reader *r, char *data) {
    char text[200]; /* what is read, for the messages */
    for (int i = 0; i < SBW_N_VARIABLES; i++) {
        const sbw_variable *v = &SBW_VARIABLES[i];
        char *target = data + v->offset;
        int failed;
        snprintf(text, sizeof text, "variable '%s'", v->name);
        if (v->type == SBW_REAL) failed = read_f64(r, (double *)target, text, v->causality == SBW_OUTPUT);
        else if (v->type == SBW_INTEGER) failed = read_i32(r, (int *)target, text);
        else if (v->type == SBW_BOOLEAN) failed = read_flag(r, (int *)target, text);
        else failed = read_str(r, target, v->size, text);
        if (failed) return -1;
    }
    for (int i = 0; i < SBW_MODEL.n_fields; i++) {
        const sbw_field *f = &SBW_MODEL.fields[i];
        char *target = data + f->offset;
        int failed;
        snprintf(text, sizeof text, "the state field %s", f->name);
        if (f->kind == SBW_F64) failed = read_f64(r, (double *)target, text, 1);
        else if (f->kind == SBW_U8) failed = read_flag(r, (int *)target, text);
        else if (f->kind == SBW_U64) failed = read_u64(r, (uint64_t *)target, text);
        else failed = read_i32(r, (int *)target, text);
        if (failed) return -1;
    }
    if (r->left != 0) return refuse(r, "trailing bytes after the model's state fields");
    return 0;
}

/* copy every variable and field of `from` into `to` (both model data) */
static void copy_values(char *to, const char *from) {
    for (int i = 0; i < SBW_N_VARIABLES; i++) {
        const sbw_variable *v = &SBW_VARIABLES[i];
        memcpy(to + v->offset, from + v->offset, v->size);
    }
    for (int i = 0; i < SBW_MODEL.n_fields; i++) {
        const sbw_field *f = &SBW_MODEL.fields[i];
        size_t size = f->kind == SBW_F64 ? sizeof(double) : f->kind == SBW_U64 ? sizeof(uint64_t) : sizeof(int);
        memcpy(to + f->offset, from + f->offset, size);
    }
}

int sbw_state_read(sbw_snapshot *s, const unsigned char *bytes, size_t n, char *why, size_t nwhy) {
    reader r = {bytes, n, why, nwhy};
    const unsigned char *at;
    char text[700], *read, *data = (char *)sbw_data(s);
    int state, failed;
    if (read_envelope(&r) || take(&r, 4, &at, "the layout version")) return -1;
    if (get_uint(at, 4) != SBW_MODEL.layout_version) {
        snprintf(text, sizeof text, "payload layout version %u, this FMU reads version %u",
                 (unsigned)get_uint(at, 4), SBW_MODEL.layout_version);
        return refuse(&r, text);
    }
    if (take(&r, 1, &at, "the FMI state")) return -1;
    state = *at;
    if (state >= SBW_N_STATES) {
        snprintf(text, sizeof text, "FMI state %d is not one of 0..%d", state, SBW_N_STATES - 1);
        return refuse(&r, text);
    }
    s->state = state;
    if (read_flag(&r, &s->initialized, "the initialized flag") || read_f64(&r, &s->time, "the time", 1) ||
        read_str(&r, s->error, SBW_MAX_ERROR, "the error message"))
        return -1;
    /* the values, read aside; then the model rebuilt from the parameters and filled in */
    read = (char *)calloc(1, SBW_MODEL.size);
    if (read == NULL) return refuse(&r, "out of memory");
    failed = read_values(&r, read);
    if (!failed && s->initialized) {
        void *cache = NULL;
        memset(data, 0, SBW_MODEL.size);
        copy_values(data, read); /* the parameters, for the checks and init */
        if (sbw_check_parameters(data, text, sizeof text)) {
            snprintf(why, nwhy, "its parameters do not build the model: %s", text);
            failed = -1;
        } else if (SBW_MODEL.init(data, &cache, text, sizeof text)) {
            snprintf(why, nwhy, "its parameters do not build the model: %s", text);
            failed = -1;
        }
        if (cache != NULL && SBW_MODEL.release != NULL) SBW_MODEL.release(cache);
        if (!failed) {
            copy_values(data, read);
            if (SBW_MODEL.restored != NULL && SBW_MODEL.restored(data, text, sizeof text)) {
                snprintf(why, nwhy, "its state fields are not valid: %s", text);
                failed = -1;
            }
        }
    } else if (!failed) {
        if (state == SBW_STEP_COMPLETE || state == SBW_STEP_FAILED || state == SBW_TERMINATED)
            failed = refuse(&r, "a state after initialization without an initialized model");
        else
            memcpy(data, read, SBW_MODEL.size); /* before initialization: the variables are all there is */
    }
    free(read);
    return failed;
}
