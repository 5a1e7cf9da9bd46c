/*
 * The vehicle plant in C (see sbw_vehicle_plant.h). Each function names the Python it ports;
 * the equations are written in the Python's order so that the doubles are the same.
 */
#include "sbw_vehicle_plant.h"

#include <ctype.h>
#include <errno.h>
#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "sbw_road.h"

/* ------------------------------------------------------------------ messages */

static int fail(char *why, size_t nwhy, const char *format, ...) {
    if (why != NULL && nwhy > 0) {
        va_list args;
        va_start(args, format);
        vsnprintf(why, nwhy, format, args);
        va_end(args);
    }
    return -1;
}

void sbw_format_float(double value, char *out, size_t n) {
    /* Python's repr: the shortest decimal that reads back as the value, in fixed notation for
     * decimal exponents -4 <= e < 16 (with ".0" when it has no fraction), else d.ddde+XX */
    char digits[40], buffer[64];
    int precision, exponent, ndigits = 0;
    if (n == 0) return;
    if (isnan(value)) {
        snprintf(out, n, "nan");
        return;
    }
    if (isinf(value)) {
        snprintf(out, n, value > 0 ? "inf" : "-inf");
        return;
    }
    if (value == 0.0) {
        snprintf(out, n, signbit(value) ? "-0.0" : "0.0");
        return;
    }
    for (precision = 1; precision <= 17; precision++) {
        snprintf(buffer, sizeof buffer, "%.*e", precision - 1, value);
        if (strtod(buffer, NULL) == value) break;
    }
    /* buffer: [-]d[.ddd]e[+-]XX */
    const char *c = buffer;
    int negative = (*c == '-');
    if (negative) c++;
    for (; *c != 'e'; c++)
        if (isdigit((unsigned char)*c)) digits[ndigits++] = *c;
    exponent = atoi(c + 1);
    while (ndigits > 1 && digits[ndigits - 1] == '0') ndigits--; /* %.*e may pad with zeros */
    digits[ndigits] = '\0';
    char text[64];
    size_t len = 0;
    if (negative) text[len++] = '-';
    if (exponent >= -4 && exponent < 16) {
        if (exponent < 0) {
            text[len++] = '0';
            text[len++] = '.';
            for (int i = 0; i < -exponent - 1; i++) text[len++] = '0';
            for (int i = 0; i < ndigits; i++) text[len++] = digits[i];
        } else {
            for (int i = 0; i <= exponent; i++) text[len++] = i < ndigits ? digits[i] : '0';
            text[len++] = '.';
            if (ndigits > exponent + 1)
                for (int i = exponent + 1; i < ndigits; i++) text[len++] = digits[i];
            else
                text[len++] = '0';
        }
        text[len] = '\0';
    } else {
        text[len++] = digits[0];
        if (ndigits > 1) {
            text[len++] = '.';
            for (int i = 1; i < ndigits; i++) text[len++] = digits[i];
        }
        snprintf(text + len, sizeof text - len, "e%c%02d", exponent < 0 ? '-' : '+',
                 exponent < 0 ? -exponent : exponent);
    }
    snprintf(out, n, "%s", text);
}

/* ParameterError(name, value, allowed): "parameter 'name' = value is invalid: allowed ..." */
static int parameter_error(char *why, size_t nwhy, const char *prefix, const char *name,
                           const char *value, const char *allowed, const char *suffix) {
    return fail(why, nwhy, "parameter '%s%s' = %s is invalid: allowed %s%s", prefix, name, value,
                allowed, suffix);
}

static int real_error(char *why, size_t nwhy, const char *prefix, const char *name, double value,
                      const char *allowed, const char *suffix) {
    char text[40];
    sbw_format_float(value, text, sizeof text);
    return parameter_error(why, nwhy, prefix, name, text, allowed, suffix);
}

/* sbw_common.params.check_value of a float field */
static int check_real(const char *prefix, const char *name, double value, int has_low, double low,
                      int low_open, int has_high, double high, int high_open, const char *allowed,
                      const char *suffix, char *why, size_t nwhy) {
    if (!isfinite(value)) {
        char finite[160];
        snprintf(finite, sizeof finite, "a finite number in %s", allowed);
        return real_error(why, nwhy, prefix, name, value, finite, suffix);
    }
    if (has_low && (value < low || (low_open && value == low)))
        return real_error(why, nwhy, prefix, name, value, allowed, suffix);
    if (has_high && (value > high || (high_open && value == high)))
        return real_error(why, nwhy, prefix, name, value, allowed, suffix);
    return 0;
}

/* check_value of an int field (a discrete one's choices are the interval [low, high]) */
static int check_integer(const char *name, int value, int has_low, double low, int low_open,
                         int has_high, double high, int high_open, const char *allowed, char *why,
                         size_t nwhy) {
    double v = (double)value;
    if ((has_low && (v < low || (low_open && v == low))) ||
        (has_high && (v > high || (high_open && v == high)))) {
        char text[24];
        snprintf(text, sizeof text, "%d", value);
        return parameter_error(why, nwhy, "", name, text, allowed, "");
    }
    return 0;
}

#define SBW_CHECK_REAL(name, has_low, low, low_open, has_high, high, high_open, allowed)        \
    if (check_real("", #name, p->name, has_low, low, low_open, has_high, high, high_open,       \
                   allowed, "", why, nwhy) < 0)                                                 \
        return -1;
#define SBW_CHECK_INTEGER(name, has_low, low, low_open, has_high, high, high_open, allowed)     \
    if (check_integer(#name, p->name, has_low, low, low_open, has_high, high, high_open,        \
                      allowed, why, nwhy) < 0)                                                  \
        return -1;

/* ------------------------------------------------------------------ the tire */

/* MagicFormulaTire.__post_init__ beyond validate: PDY1 must not be zero */
static int check_tire(const sbw_tire *t, const char *prefix, const char *suffix, char *why,
                      size_t nwhy) {
#define SBW_CHECK_TIRE(name, key, has_default, default_value, has_low, low, low_open,          \
                       has_high, high, high_open, allowed)                                      \
    if (check_real(prefix, #name, t->name, has_low, low, low_open, has_high, high, high_open,   \
                   allowed, suffix, why, nwhy) < 0)                                             \
        return -1;
    SBW_TIR_COEFFICIENTS(SBW_CHECK_TIRE)
#undef SBW_CHECK_TIRE
    if (t->pdy1 == 0.0)
        return real_error(why, nwhy, prefix, "pdy1", t->pdy1, "[-3.0, 3.0] excluding 0", suffix);
    return 0;
}

void sbw_tire_constants(const sbw_tire *t, double *k) {
    double fz0 = t->fnomin * t->lfzo;
    k[SBW_TIRE_K_FZ0] = fz0;
    k[SBW_TIRE_K_INV_FZ0] = 1.0 / fz0;
    k[SBW_TIRE_K_KYA_FAC] = t->pky1 * fz0 * t->lky;
    k[SBW_TIRE_K_INV_PKY2FZ0] = 1.0 / (t->pky2 * fz0);
    k[SBW_TIRE_K_PKY3] = t->pky3;
    k[SBW_TIRE_K_PKY4] = t->pky4;
    k[SBW_TIRE_K_CY] = t->pcy1 * t->lcy;
    k[SBW_TIRE_K_PDY1] = t->pdy1;
    k[SBW_TIRE_K_PDY2] = t->pdy2;
    k[SBW_TIRE_K_PDY3] = t->pdy3;
    k[SBW_TIRE_K_PEY1] = t->pey1;
    k[SBW_TIRE_K_PEY2] = t->pey2;
    k[SBW_TIRE_K_PEY3] = t->pey3;
    k[SBW_TIRE_K_PEY4] = t->pey4;
    k[SBW_TIRE_K_LEY] = t->ley;
    k[SBW_TIRE_K_PHY1] = t->phy1 * t->lhy;
    k[SBW_TIRE_K_PHY2] = t->phy2 * t->lhy;
    k[SBW_TIRE_K_PHY3] = t->phy3;
    k[SBW_TIRE_K_PVY1] = t->pvy1 * t->lvy;
    k[SBW_TIRE_K_PVY2] = t->pvy2 * t->lvy;
    k[SBW_TIRE_K_PVY3] = t->pvy3;
    k[SBW_TIRE_K_PVY4] = t->pvy4;
    k[SBW_TIRE_K_LGAY] = t->lgay;
    k[SBW_TIRE_K_LGAZ] = t->lgaz;
    k[SBW_TIRE_K_LMUY] = t->lmuy;
    k[SBW_TIRE_K_LKY] = t->lky;
    k[SBW_TIRE_K_QBZ1] = t->qbz1;
    k[SBW_TIRE_K_QBZ2] = t->qbz2;
    k[SBW_TIRE_K_QBZ3] = t->qbz3;
    k[SBW_TIRE_K_QBZ4] = t->qbz4;
    k[SBW_TIRE_K_QBZ5] = t->qbz5;
    k[SBW_TIRE_K_QBZ9] = t->qbz9;
    k[SBW_TIRE_K_QBZ10] = t->qbz10;
    k[SBW_TIRE_K_QCZ1] = t->qcz1;
    k[SBW_TIRE_K_QDZ1] = t->qdz1;
    k[SBW_TIRE_K_QDZ2] = t->qdz2;
    k[SBW_TIRE_K_QDZ3] = t->qdz3;
    k[SBW_TIRE_K_QDZ4] = t->qdz4;
    k[SBW_TIRE_K_QDZ6] = t->qdz6 * t->lres;
    k[SBW_TIRE_K_QDZ7] = t->qdz7 * t->lres;
    k[SBW_TIRE_K_QDZ8] = t->qdz8;
    k[SBW_TIRE_K_QDZ9] = t->qdz9;
    k[SBW_TIRE_K_QEZ1] = t->qez1;
    k[SBW_TIRE_K_QEZ2] = t->qez2;
    k[SBW_TIRE_K_QEZ3] = t->qez3;
    k[SBW_TIRE_K_QEZ4] = t->qez4;
    k[SBW_TIRE_K_QEZ5] = t->qez5;
    k[SBW_TIRE_K_QHZ1] = t->qhz1;
    k[SBW_TIRE_K_QHZ2] = t->qhz2;
    k[SBW_TIRE_K_QHZ3] = t->qhz3;
    k[SBW_TIRE_K_QHZ4] = t->qhz4;
    k[SBW_TIRE_K_R0] = t->unloaded_radius;
    k[SBW_TIRE_K_DT_FAC] = t->unloaded_radius / fz0 * t->ltr;
}

/* peak_lateral_force(tire, fz, mu) (with peak_friction) of vehicle_models.tire */
static double peak_lateral_force(const sbw_tire *t, const double *k, double fz, double mu) {
    if (fz <= 0.0) return 0.0;
    double dfz = (fz - k[SBW_TIRE_K_FZ0]) * k[SBW_TIRE_K_INV_FZ0];
    return fabs(t->pdy1 + t->pdy2 * dfz) * t->lmuy * mu * fz;
}

/* --- TIR files: parse_tir and read_tir of vehicle_models.tire */

/* A value of the file: a number (Python's float() of the token accepted it) or a string. */
typedef struct {
    int present, line, is_number;
    double number;
    char text[96]; /* the string (cut at 95 bytes: only quoted back in messages) */
} tir_value;

enum {
#define SBW_TIR_INDEX(name, ...) TIR_##name,
    SBW_TIR_COEFFICIENTS(SBW_TIR_INDEX)
#undef SBW_TIR_INDEX
    TIR_N_COEFFICIENTS
};

static const char *const tir_keys[] = {
#define SBW_TIR_KEY(name, key, ...) key,
    SBW_TIR_COEFFICIENTS(SBW_TIR_KEY)
#undef SBW_TIR_KEY
};
static const char *const tir_unit_keys[] = {
#define SBW_TIR_UNIT_KEY(key, accepted) key,
    SBW_TIR_UNITS(SBW_TIR_UNIT_KEY)
#undef SBW_TIR_UNIT_KEY
};
static const char *const tir_unit_accepted[] = {
#define SBW_TIR_UNIT_ACCEPTED(key, accepted) accepted,
    SBW_TIR_UNITS(SBW_TIR_UNIT_ACCEPTED)
#undef SBW_TIR_UNIT_ACCEPTED
};
#define TIR_N_UNITS ((int)(sizeof tir_unit_keys / sizeof tir_unit_keys[0]))

/* str.strip()'s ASCII whitespace (Python strips the Unicode spaces too; TIR files are ASCII) */
static int is_space(char c) {
    return c == ' ' || c == '\t' || c == '\n' || c == '\r' || c == '\v' || c == '\f' ||
           (c >= 0x1c && c <= 0x1f);
}

static void strip(const char **begin, const char **end) {
    while (*begin < *end && is_space(**begin)) (*begin)++;
    while (*end > *begin && is_space((*end)[-1])) (*end)--;
}

/* Python's float() of a stripped token: [sign] (digits [. [digits]] | . digits) [e [sign] digits]
 * with single underscores between digits, or [sign] inf / infinity / nan (any case). 1 and
 * the value if it is one, else 0. */
static int parse_python_float(const char *begin, const char *end, double *value) {
    char buffer[512];
    size_t n = 0;
    const char *c = begin;
    if (end - begin <= 0 || end - begin >= (long)sizeof buffer) return 0;
    if (*c == '+' || *c == '-') buffer[n++] = *c++;
    size_t rest = (size_t)(end - c);
    static const char *const words[] = {"inf", "infinity", "nan"};
    for (int w = 0; w < 3; w++) {
        size_t len = strlen(words[w]);
        if (rest == len) {
            size_t i = 0;
            while (i < len && tolower((unsigned char)c[i]) == words[w][i]) i++;
            if (i == len) {
                *value = w == 2 ? NAN : (buffer[0] == '-' ? -HUGE_VAL : HUGE_VAL);
                if (w == 2 && n > 0 && buffer[0] == '-') *value = -*value;
                return 1;
            }
        }
    }
    /* digit groups: a digit, then digits each after at most one underscore */
    int mantissa_digits = 0, part;
    for (part = 0; part < 2; part++) { /* integer part, fraction */
        if (part == 1) {
            if (c < end && *c == '.') {
                buffer[n++] = *c++;
            } else {
                break;
            }
        }
        if (c < end && isdigit((unsigned char)*c)) {
            buffer[n++] = *c++;
            mantissa_digits++;
            while (c < end) {
                if (*c == '_' && c + 1 < end && isdigit((unsigned char)c[1])) c++;
                if (!isdigit((unsigned char)*c)) break;
                buffer[n++] = *c++;
            }
        }
    }
    if (mantissa_digits == 0) return 0;
    if (c < end && (*c == 'e' || *c == 'E')) {
        buffer[n++] = *c++;
        if (c < end && (*c == '+' || *c == '-')) buffer[n++] = *c++;
        if (!(c < end && isdigit((unsigned char)*c))) return 0;
        buffer[n++] = *c++;
        while (c < end) {
            if (*c == '_' && c + 1 < end && isdigit((unsigned char)c[1])) c++;
            if (!isdigit((unsigned char)*c)) break;
            buffer[n++] = *c++;
        }
    }
    if (c != end) return 0;
    buffer[n] = '\0';
    *value = strtod(buffer, NULL); /* correctly rounded, as Python's float() */
    return 1;
}

static void set_value(tir_value *v, int line, const char *begin, const char *end, int quoted) {
    double number;
    v->present = 1;
    v->line = line;
    v->is_number = !quoted && parse_python_float(begin, end, &number);
    v->number = v->is_number ? number : 0.0;
    size_t len = (size_t)(end - begin);
    if (len >= sizeof v->text) len = sizeof v->text - 1;
    memcpy(v->text, begin, len);
    v->text[len] = '\0';
}

/* repr of a value as Python prints it in read_tir's messages */
static void value_repr(const tir_value *v, char *out, size_t n) {
    if (v->is_number) {
        sbw_format_float(v->number, out, n);
        return;
    }
    /* a str: in single quotes unless it holds one and no double quote */
    char quote = (strchr(v->text, '\'') != NULL && strchr(v->text, '"') == NULL) ? '"' : '\'';
    size_t len = 0;
    if (n < 3) return;
    out[len++] = quote;
    for (const char *c = v->text; *c != '\0' && len + 4 < n; c++) {
        if (*c == quote || *c == '\\') out[len++] = '\\';
        out[len++] = *c;
    }
    out[len++] = quote;
    out[len] = '\0';
}

static int key_equals(const char *begin, const char *end, const char *key) {
    size_t len = strlen(key);
    if ((size_t)(end - begin) != len) return 0;
    for (size_t i = 0; i < len; i++)
        if (toupper((unsigned char)begin[i]) != key[i]) return 0;
    return 1;
}

/* the next line of text (str.splitlines: \n, \r, \r\n, \v, \f, \x1c..\x1e) */
static const char *line_end(const char *c, const char *end, const char **next) {
    while (c < end && *c != '\n' && *c != '\r' && *c != '\v' && *c != '\f' &&
           !(*c >= 0x1c && *c <= 0x1e))
        c++;
    *next = c;
    if (c < end) {
        *next = c + 1;
        if (*c == '\r' && c + 1 < end && c[1] == '\n') *next = c + 2;
    }
    return c;
}

/* parse_tir of the text, keeping the keys read_tir looks at (the last of a repeated key wins) */
static void parse_tir(const char *text, size_t size, tir_value *coefficients, tir_value *units) {
    const char *c = text, *end = text + size, *next;
    int line = 0;
    while (c < end) {
        const char *stop = line_end(c, end, &next);
        line++;
        const char *begin = c;
        strip(&begin, &stop);
        c = next;
        if (begin == stop || (*begin != '\0' && strchr("!$[{", *begin) != NULL)) continue;
        const char *equals = memchr(begin, '=', (size_t)(stop - begin));
        if (equals == NULL) continue;
        const char *key = begin, *key_end = equals;
        strip(&key, &key_end);
        const char *rest = equals + 1, *rest_end = stop;
        strip(&rest, &rest_end);
        tir_value *slot = NULL;
        for (int i = 0; i < TIR_N_COEFFICIENTS && slot == NULL; i++)
            if (key_equals(key, key_end, tir_keys[i])) slot = &coefficients[i];
        for (int i = 0; i < TIR_N_UNITS && slot == NULL; i++)
            if (key_equals(key, key_end, tir_unit_keys[i])) slot = &units[i];
        if (slot == NULL) continue;
        if (rest < rest_end && (*rest == '\'' || *rest == '"')) {
            const char *close = memchr(rest + 1, *rest, (size_t)(rest_end - rest - 1));
            set_value(slot, line, rest + 1, close != NULL ? close : rest_end, 1);
        } else {
            const char *token_end = memchr(rest, '$', (size_t)(rest_end - rest));
            if (token_end == NULL) token_end = rest_end;
            const char *token = rest;
            strip(&token, &token_end);
            set_value(slot, line, token, token_end, 0);
        }
    }
}

/* str(unit).strip().lower() in accepted ("a|b|c") */
static int unit_accepted(const tir_value *v, const char *accepted) {
    char text[96];
    if (v->is_number) {
        sbw_format_float(v->number, text, sizeof text);
    } else {
        const char *begin = v->text, *end = v->text + strlen(v->text);
        strip(&begin, &end);
        size_t len = (size_t)(end - begin);
        memcpy(text, begin, len);
        text[len] = '\0';
    }
    for (char *c = text; *c != '\0'; c++) *c = (char)tolower((unsigned char)*c);
    size_t len = strlen(text);
    for (const char *a = accepted; *a != '\0';) {
        const char *bar = strchr(a, '|');
        size_t n = bar != NULL ? (size_t)(bar - a) : strlen(a);
        if (n == len && strncmp(a, text, n) == 0) return 1;
        a += n + (bar != NULL);
    }
    return 0;
}

int sbw_tire_read(const char *path, sbw_tire *t, char *why, size_t nwhy) {
    FILE *file = fopen(path, "rb");
    if (file == NULL)
        return fail(why, nwhy, "tire_file '%s' cannot be read: %s", path, strerror(errno));
    char *text = NULL;
    size_t size = 0, capacity = 0;
    for (;;) {
        if (size + 4096 > capacity) {
            capacity = 2 * capacity + 8192;
            char *grown = realloc(text, capacity);
            if (grown == NULL) {
                free(text);
                fclose(file);
                return fail(why, nwhy, "tire_file '%s': out of memory", path);
            }
            text = grown;
        }
        size_t got = fread(text + size, 1, capacity - size, file);
        size += got;
        if (got == 0) break;
    }
    int bad = ferror(file);
    fclose(file);
    if (bad) {
        free(text);
        return fail(why, nwhy, "tire_file '%s' cannot be read", path);
    }
    tir_value coefficients[TIR_N_COEFFICIENTS], units[TIR_N_UNITS];
    memset(coefficients, 0, sizeof coefficients);
    memset(units, 0, sizeof units);
    parse_tir(text, size, coefficients, units);
    free(text);

    char shown[200];
    for (int i = 0; i < TIR_N_UNITS; i++) {
        if (units[i].present && !unit_accepted(&units[i], tir_unit_accepted[i])) {
            value_repr(&units[i], shown, sizeof shown);
            return fail(why, nwhy, "%s, line %d: [UNITS] %s = %s is not supported (SI only)", path,
                        units[i].line, tir_unit_keys[i], shown);
        }
    }
#define SBW_TIR_TAKE(name, key, has_default, default_value, ...)                                \
    {                                                                                           \
        const tir_value *v = &coefficients[TIR_##name];                                         \
        if (v->present) {                                                                       \
            if (!v->is_number) {                                                                \
                value_repr(v, shown, sizeof shown);                                             \
                return fail(why, nwhy, "%s, line %d: %s = %s is not a number", path, v->line,  \
                            key, shown);                                                        \
            }                                                                                   \
            t->name = v->number;                                                                \
        } else if (has_default) {                                                               \
            t->name = default_value;                                                            \
        } else {                                                                                \
            return fail(why, nwhy, "%s: required Magic Formula coefficient %s is missing",     \
                        path, key);                                                             \
        }                                                                                       \
    }
    SBW_TIR_COEFFICIENTS(SBW_TIR_TAKE)
#undef SBW_TIR_TAKE
    char suffix[SBW_MAX_STRING + 16];
    snprintf(suffix, sizeof suffix, " (in %s)", path);
    return check_tire(t, "", suffix, why, nwhy);
}

/* ------------------------------------------------------------------ parameters */

/* VehicleParameters.roll_axis_height(x) */
static double roll_axis_height(const sbw_vehicle_plant_params *p, double x) {
    double hf = p->roll_centre_height_front, hr = p->roll_centre_height_rear;
    return hr + (hf - hr) * (x + p->cg_to_rear_axle) / (p->cg_to_front_axle + p->cg_to_rear_axle);
}

static double sprung_mass(const sbw_vehicle_plant_params *p) {
    return p->mass - 2.0 * (p->unsprung_mass_front + p->unsprung_mass_rear);
}

static double roll_lever(const sbw_vehicle_plant_params *p) {
    return p->sprung_cg_height - roll_axis_height(p, 0.0);
}

/* VehicleParameters(...): validate, then __post_init__ */
static int check_vehicle(const sbw_vehicle_plant_params *p, char *why, size_t nwhy) {
    SBW_PARAMS_VEHICLE(SBW_CHECK_REAL, SBW_CHECK_INTEGER)
    if (sprung_mass(p) <= 0.0)
        return real_error(why, nwhy, "", "mass", p->mass,
                          "> 2 (unsprung_mass_front + unsprung_mass_rear) kg", "");
    double weight_moment = sprung_mass(p) * p->gravity * roll_lever(p);
    if (p->roll_stiffness <= weight_moment) {
        char limit[40], allowed[200];
        sbw_format_float(weight_moment, limit, sizeof limit);
        snprintf(allowed, sizeof allowed,
                 "> m_s g h' = %s N.m/rad (else the body rolls over under its own weight)", limit);
        return real_error(why, nwhy, "", "roll_stiffness", p->roll_stiffness, allowed, "");
    }
    return 0;
}

/* RoadParameters(...): validate, then __post_init__ (n_points: round(length / spacing)) */
static int check_road(const sbw_vehicle_plant_params *p, char *why, size_t nwhy) {
    SBW_PARAMS_ROAD(SBW_CHECK_REAL, SBW_CHECK_INTEGER)
    double points = p->road_length / p->road_spacing;
    /* Python's round() rounds half to even, as nearbyint does in the default rounding mode */
    if (!(points < 4.0 * SBW_ROAD_MAX_POINTS) || nearbyint(points) < SBW_ROAD_MIN_POINTS ||
        nearbyint(points) > SBW_ROAD_MAX_POINTS) {
        char allowed[120];
        snprintf(allowed, sizeof allowed, "road_length / road_spacing in [%ld, %ld]",
                 SBW_ROAD_MIN_POINTS, SBW_ROAD_MAX_POINTS);
        return real_error(why, nwhy, "", "road_spacing", p->road_spacing, allowed, "");
    }
    if (p->n_max <= p->n_min) {
        char low[40], allowed[120];
        sbw_format_float(p->n_min, low, sizeof low);
        snprintf(allowed, sizeof allowed, "(n_min = %s, 100.0] 1/m", low);
        return real_error(why, nwhy, "", "n_max", p->n_max, allowed, "");
    }
    return 0;
}

static int check_parameters(const sbw_vehicle_plant_params *p, sbw_tire *tire, char *why,
                            size_t nwhy) {
    /* VehiclePlant.initialize_model: the tire first (the file's or the tire_* parameters) */
    if (p->tire_file[0] != '\0') {
        if (memchr(p->tire_file, '\0', SBW_MAX_STRING) == NULL)
            return fail(why, nwhy, "parameter 'tire_file' is longer than %d bytes",
                        SBW_MAX_STRING - 1);
        if (sbw_tire_read(p->tire_file, tire, why, nwhy) < 0) return -1;
    } else {
#define SBW_TIRE_COPY(name, ...) tire->name = p->tire_##name;
        SBW_TIR_COEFFICIENTS(SBW_TIRE_COPY)
#undef SBW_TIRE_COPY
        if (check_tire(tire, "tire_", "", why, nwhy) < 0) return -1;
    }
    if (check_vehicle(p, why, nwhy) < 0) return -1;
    SBW_PARAMS_LINKAGE(SBW_CHECK_REAL, SBW_CHECK_INTEGER)
    SBW_PARAMS_KINGPIN(SBW_CHECK_REAL, SBW_CHECK_INTEGER)
    if (check_road(p, why, nwhy) < 0) return -1;
    SBW_PARAMS_SENSORS(SBW_CHECK_REAL, SBW_CHECK_INTEGER)
    SBW_PARAMS_SETTINGS(SBW_CHECK_REAL, SBW_CHECK_INTEGER)
    /* RoadProfile(road, track_width=track_front) */
    if (!(p->track_front > 0.0 && p->track_front <= 10.0))
        return real_error(why, nwhy, "", "track_width", p->track_front, "(0, 10] m", "");
    return 0;
}

/* ------------------------------------------------------------------ derivation */

void sbw_vehicle_plant_release(sbw_vehicle_plant_derived *d) {
    if (d->built) sbw_road_free(&d->kernel.road);
    memset(d, 0, sizeof *d);
}

int sbw_vehicle_plant_derive(const sbw_vehicle_plant_params *p, sbw_vehicle_plant_derived *d,
                             char *why, size_t nwhy) {
    memset(d, 0, sizeof *d);
    if (check_parameters(p, &d->tire, why, nwhy) < 0) return -1;
    memcpy(&d->params, p, sizeof *p);
    sbw_vehicle_kernel *K = &d->kernel;

    /* VehicleModel.__init__ */
    double bank = p->road_bank_angle;
    double cb = cos(bank), sb = sin(bank);
    double L = p->cg_to_front_axle + p->cg_to_rear_axle; /* wheelbase */
    double w = p->mass * p->gravity;                     /* static_axle_loads */
    double fzf = w * p->cg_to_rear_axle / L, fzr = w * p->cg_to_front_axle / L;
    K->fs[0] = 0.5 * fzf * cb;
    K->fs[1] = 0.5 * fzf * cb;
    K->fs[2] = 0.5 * fzr * cb;
    K->fs[3] = 0.5 * fzr * cb;
    double m_s = sprung_mass(p);
    double h = roll_lever(p);
    K->roll_msh = m_s * h;
    K->roll_ix = p->roll_inertia + m_s * h * h; /* roll_axis_inertia */
    double h_u = p->wheel_radius;
    K->lt_geo_front = (m_s * p->cg_to_rear_axle / L * p->roll_centre_height_front +
                       2.0 * p->unsprung_mass_front * h_u) /
                      p->track_front;
    K->lt_geo_rear = (m_s * p->cg_to_front_axle / L * p->roll_centre_height_rear +
                      2.0 * p->unsprung_mass_rear * h_u) /
                     p->track_rear;
    K->imu_z_axis = p->cg_height + p->imu_position_z - roll_axis_height(p, p->imu_position_x);

    /* VehicleModel._make_kernel */
    K->a = p->cg_to_front_axle;
    K->b = p->cg_to_rear_axle;
    K->h = p->cg_height;
    K->track_front = p->track_front;
    K->track_rear = p->track_rear;
    K->mass = p->mass;
    K->roll_share = p->roll_stiffness_front_share;
    K->kt = p->tire_vertical_stiffness;
    K->ct = p->tire_vertical_damping;
    K->ks = p->suspension_stiffness_front;
    K->cs = p->suspension_damping_front;
    K->ms = p->sprung_mass_front;
    K->mu_unsprung = p->unsprung_mass_front;
    K->crr = p->rolling_resistance;
    K->air_density = p->air_density;
    K->drag_area = p->drag_area;
    K->yaw_inertia = p->yaw_inertia;
    K->tau = p->load_transfer_time_constant;
    K->k_roll = p->roll_stiffness;
    K->c_roll = p->roll_damping;
    K->g = p->gravity;
    K->cos_bank = cb;
    K->sin_bank = sb;
    K->bank = bank;
    K->imu_x = p->imu_position_x;
    K->imu_y = p->imu_position_y;
    sbw_tire_constants(&d->tire, K->k);
    K->pty1 = d->tire.pty1;
    K->pty2 = d->tire.pty2;
    K->r0 = d->tire.unloaded_radius;
    K->lfzo = d->tire.lfzo;
    K->mu = p->mu;
    sbw_vehicle_kernel_set_constants(K);

    /* RoadProfile(road, track_width=track_front) */
    if (sbw_road_build(&K->road, p->road_class, (uint64_t)p->road_seed, p->road_length,
                       p->road_spacing, p->n_min, p->n_max, p->coherence_decay, p->track_front,
                       why, nwhy) < 0) {
        memset(d, 0, sizeof *d);
        return -1;
    }
    d->built = 1;
    return 0;
}

/* the parameters equal field by field (Reals compared bit for bit) */
static int same_parameters(const sbw_vehicle_plant_params *a, const sbw_vehicle_plant_params *b) {
#define SBW_SAME_REAL(name, ...)                                                                \
    if (memcmp(&a->name, &b->name, sizeof(double)) != 0) return 0;
#define SBW_SAME_INTEGER(name, ...)                                                             \
    if (a->name != b->name) return 0;
#define SBW_SAME_STRING(name)                                                                   \
    if (strncmp(a->name, b->name, SBW_MAX_STRING) != 0) return 0;
    SBW_VEHICLE_PLANT_PARAMETERS(SBW_SAME_REAL, SBW_SAME_INTEGER, SBW_SAME_STRING)
#undef SBW_SAME_REAL
#undef SBW_SAME_INTEGER
#undef SBW_SAME_STRING
    return 1;
}

int sbw_vehicle_plant_rebuild(const sbw_vehicle_plant_params *p, sbw_vehicle_plant_derived *d,
                              char *why, size_t nwhy) {
    if (d->built && same_parameters(p, &d->params)) return 0;
    sbw_vehicle_plant_release(d);
    return sbw_vehicle_plant_derive(p, d, why, nwhy);
}

/* ------------------------------------------------------------------ stepping */

/* VehicleModel._fill_outputs: out from the kernel's forces and the steering geometry */
static void fill_outputs(const sbw_vehicle_plant_derived *d, sbw_vehicle_outputs *out,
                         double delta, const double *forces) {
    const sbw_vehicle_plant_params *p = &d->params;
    double fz_fl = forces[SBW_OUT_FZ_FL], fz_fr = forces[SBW_OUT_FZ_FR];
    double fy_fl = forces[SBW_OUT_FY_FL], fy_fr = forces[SBW_OUT_FY_FR];
    double mz_fl = forces[SBW_OUT_MZ_FL], mz_fr = forces[SBW_OUT_MZ_FR];
    double fx_fl = forces[SBW_OUT_FX_FL], fx_fr = forces[SBW_OUT_FX_FR];
    /* steering.resisting_kingpin_moment */
    double dk = p->scrub_radius;
    double sin_nu_cos = sin(p->caster_angle) * cos(delta);
    double sin_sig_sin = sin(p->kingpin_inclination) * sin(delta);
    double m_steer = -p->caster_trail * (fy_fl + fy_fr) + mz_fl + mz_fr - dk * (fx_fl - fx_fr) -
                     dk * fz_fl * (sin_nu_cos + sin_sig_sin) +
                     dk * fz_fr * (sin_nu_cos - sin_sig_sin);
    double m_kp = -m_steer;
    double f_rack = m_kp / p->steering_arm; /* steering.rack_force_from_moment */
    out->accel_x = forces[SBW_OUT_AX];
    out->accel_y = forces[SBW_OUT_AY];
    out->accel_y_imu = forces[SBW_OUT_A_IMU];
    const double *k = d->kernel.k;
    double peak = peak_lateral_force(&d->tire, k, fz_fl, d->kernel.mu) +
                  peak_lateral_force(&d->tire, k, fz_fr, d->kernel.mu);
    out->front_grip_utilization = peak > 0.0 ? fabs(fy_fl + fy_fr) / peak : 0.0;
    out->fz[0] = fz_fl;
    out->fz[1] = fz_fr;
    out->fz[2] = forces[SBW_OUT_FZ_RL];
    out->fz[3] = forces[SBW_OUT_FZ_RR];
    out->fy[0] = fy_fl;
    out->fy[1] = fy_fr;
    out->fy[2] = forces[SBW_OUT_FY_RL];
    out->fy[3] = forces[SBW_OUT_FY_RR];
    out->mz[0] = mz_fl;
    out->mz[1] = mz_fr;
    out->mz[2] = forces[SBW_OUT_MZ_RL];
    out->mz[3] = forces[SBW_OUT_MZ_RR];
    out->kingpin_moment = m_kp;
    out->rack_force = f_rack;
    out->feedback_torque = f_rack * p->steering_arm / p->steering_ratio; /* feedback_torque */
}

/* sensors.measure */
static double measure(double true_value, double noise_draw, double std, double bias,
                      double scale) {
    return true_value * (1.0 + scale) + bias + std * noise_draw;
}

/* VehiclePlantModel._measure */
static void sample_sensors(const sbw_vehicle_plant_params *p, sbw_vehicle_plant_state *s) {
    double w0 = sbw_rng_standard_normal(&s->rng);
    double w1 = sbw_rng_standard_normal(&s->rng);
    double w2 = sbw_rng_standard_normal(&s->rng);
    s->measured[0] = measure(s->x[SBW_X_U], w0, p->speed_noise, 0.0, p->speed_scale_error);
    s->measured[1] = measure(s->x[SBW_X_R], w1, p->yaw_rate_noise, p->yaw_rate_bias, 0.0);
    s->measured[2] = measure(s->out.accel_y_imu, w2, p->lateral_accel_noise,
                             p->lateral_accel_bias, 0.0);
}

int sbw_vehicle_plant_init(const sbw_vehicle_plant_params *p, sbw_vehicle_plant_derived *d,
                           sbw_vehicle_plant_state *s, char *why, size_t nwhy) {
    if (sbw_vehicle_plant_derive(p, d, why, nwhy) < 0) return -1;
    memset(s, 0, sizeof *s);
    sbw_rng_seed(&s->rng, (uint64_t)p->sensor_seed);
    s->x[SBW_X_U] = p->speed_init; /* VehicleModel.initial_state */
    double dx[SBW_VEHICLE_N_STATES], forces[SBW_VEHICLE_N_OUT];
    sbw_vehicle_derivatives(&d->kernel, s->x, 0.0, 0.0, dx, forces);
    fill_outputs(d, &s->out, 0.0, forces);
    sample_sensors(p, s);
    return 0;
}

#define SBW_MAX_SUBSTEPS 1e12 /* more Runge-Kutta steps in one call is a mistake (days of CPU) */

int sbw_vehicle_plant_advance(const sbw_vehicle_plant_derived *d, sbw_vehicle_plant_state *s,
                              double delta, double accel_cmd, double duration, char *why,
                              size_t nwhy) {
    const sbw_vehicle_plant_params *p = &d->params;
    char text[40];
    if (!d->built) return fail(why, nwhy, "the vehicle plant is not initialised");
    /* A NaN or infinite input is not refused: it flows through the model as in
     * VehiclePlantModel.advance (the road lookup is NaN-safe), so that the native FMU fails, or
     * runs on, where its twin does. */
    double steps = duration / p->solver_step - SBW_STEP_COUNT_SLACK;
    if (!(duration >= 0.0) || !(steps <= SBW_MAX_SUBSTEPS)) {
        char limit[40];
        sbw_format_float(duration, text, sizeof text);
        sbw_format_float(p->solver_step * SBW_MAX_SUBSTEPS, limit, sizeof limit);
        return fail(why, nwhy, "step size = %s s is invalid: allowed [0.0, %s] s", text, limit);
    }
    /* n = max(1, ceil(duration / solver_step - slack)), h = duration / n */
    double ceiling = ceil(steps);
    long long n = ceiling > 1.0 ? (long long)ceiling : 1;
    double h = duration / (double)n;
    double forces[SBW_VEHICLE_N_OUT];
    sbw_vehicle_advance(&d->kernel, s->x, h, n, delta, accel_cmd, forces);
    fill_outputs(d, &s->out, delta, forces);
    sample_sensors(p, s);
    return 0;
}

void sbw_vehicle_plant_outputs_of(const sbw_vehicle_plant_state *s, sbw_vehicle_plant_outputs *o) {
    const double *x = s->x;
    const sbw_vehicle_outputs *out = &s->out;
    o->rack_force = out->rack_force;
    o->feedback_torque_true = out->feedback_torque;
    o->vehicle_speed = s->measured[0];
    o->yaw_rate = s->measured[1];
    o->lateral_accel = s->measured[2];
    o->x = x[SBW_X_X];
    o->y = x[SBW_X_Y];
    o->yaw = x[SBW_X_YAW];
    o->vehicle_speed_true = x[SBW_X_U];
    o->yaw_rate_true = x[SBW_X_R];
    o->lateral_accel_true = out->accel_y;
    o->lateral_velocity = x[SBW_X_V];
    o->longitudinal_accel = out->accel_x;
    o->kingpin_moment = out->kingpin_moment;
    o->fz_fl = out->fz[0];
    o->fz_fr = out->fz[1];
    o->fz_rl = out->fz[2];
    o->fz_rr = out->fz[3];
    o->fy_fl = out->fy[0];
    o->fy_fr = out->fy[1];
    o->fy_rl = out->fy[2];
    o->fy_rr = out->fy[3];
    o->mz_fl = out->mz[0];
    o->mz_fr = out->mz[1];
    o->slip_angle_fl = x[SBW_X_ALPHA_FL];
    o->slip_angle_fr = x[SBW_X_ALPHA_FR];
    o->slip_angle_rl = x[SBW_X_ALPHA_RL];
    o->slip_angle_rr = x[SBW_X_ALPHA_RR];
    o->distance = x[SBW_X_DISTANCE];
    o->roll_angle = x[SBW_X_ROLL_ANGLE];
    o->roll_rate = x[SBW_X_ROLL_RATE];
    o->front_grip_utilization_true = out->front_grip_utilization;
    o->lateral_accel_imu_true = out->accel_y_imu;
}

/* ------------------------------------------------------------------ tables */

const sbw_vehicle_plant_param_field sbw_vehicle_plant_param_fields[] = {
#define SBW_FIELD_REAL(name, ...) {#name, SBW_PARAM_REAL, offsetof(sbw_vehicle_plant_params, name)},
#define SBW_FIELD_INTEGER(name, ...)                                                            \
    {#name, SBW_PARAM_INTEGER, offsetof(sbw_vehicle_plant_params, name)},
#define SBW_FIELD_STRING(name) {#name, SBW_PARAM_STRING, offsetof(sbw_vehicle_plant_params, name)},
    SBW_VEHICLE_PLANT_PARAMETERS(SBW_FIELD_REAL, SBW_FIELD_INTEGER, SBW_FIELD_STRING)
#undef SBW_FIELD_REAL
#undef SBW_FIELD_INTEGER
#undef SBW_FIELD_STRING
};
const int sbw_vehicle_plant_n_params =
    (int)(sizeof sbw_vehicle_plant_param_fields / sizeof sbw_vehicle_plant_param_fields[0]);

const char *const sbw_vehicle_plant_output_names[] = {
#define SBW_OUTPUT_NAME(name) #name,
    SBW_VEHICLE_PLANT_OUTPUTS(SBW_OUTPUT_NAME)
#undef SBW_OUTPUT_NAME
};
const int sbw_vehicle_plant_n_outputs =
    (int)(sizeof sbw_vehicle_plant_output_names / sizeof sbw_vehicle_plant_output_names[0]);

size_t sbw_vehicle_plant_sizeof(int which) {
    switch (which) {
    case 0: return sizeof(sbw_vehicle_plant_params);
    case 1: return sizeof(sbw_vehicle_plant_state);
    case 2: return sizeof(sbw_vehicle_plant_derived);
    case 3: return sizeof(sbw_vehicle_plant_outputs);
    default: return 0;
    }
}
