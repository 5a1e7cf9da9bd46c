/*
 * sbw_driver.c - the driver of vehicle_models.driver in C (see sbw_driver.h).
 *
 * Each function twins a Python one, expression for expression in the Python's order (built
 * with -ffp-contract=off, without -ffast-math: a fused multiply-add or a reassociation would
 * change the last bits). Python's min(a, b) is a unless b < a, its max(a, b) a unless b > a.
 *
 * The csv reader follows what read_steering_csv does through Python's csv.DictReader (the
 * excel dialect): fields split at commas, double quotes around a field (a doubled quote inside
 * is one quote, line breaks inside are kept), records ending at \n, \r or \r\n, blank lines
 * skipped and not counted, short rows padded with None and long rows' extra fields under the
 * key None; its messages quote the row as Python prints the dict. A number is read as Python's
 * float() reads decimal text (surrounding white space, an optional sign, digits with single
 * underscores between them, a point, an exponent; inf, infinity and nan in any case), then
 * converted by strtod, which rounds correctly as Python does.
 */
#include "sbw_driver.h"

#include <errno.h>
#include <locale.h>
#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#define SBW_PI 3.141592653589793 /* math.pi */

static const char *const MANEUVERS[SBW_N_MANEUVERS] = {"dlc", "sine", "chirp", "steady_circle",
                                                       "step", "csv"};

/* ISO3888_SECTIONS (m) and ISO3888_OFFSET (m) */
static const double ISO3888_SECTIONS[6] = {15.0, 30.0, 25.0, 25.0, 15.0, 15.0};
#define ISO3888_OFFSET 3.5

static double py_max(double a, double b) { return (b > a) ? b : a; }
static double py_min(double a, double b) { return (b < a) ? b : a; }

/* ------------------------------------------------------------ messages */

/* A message being written into a caller's buffer, cut at its size (always terminated) */
typedef struct {
    char *buf;
    size_t size, len;
} text;

static void text_start(text *t, char *buf, size_t size) {
    t->buf = buf;
    t->size = size;
    t->len = 0;
    if (size > 0) buf[0] = '\0';
}

static void text_add(text *t, const char *s, size_t n) {
    for (size_t i = 0; i < n && t->len + 1 < t->size; i++) t->buf[t->len++] = s[i];
    if (t->size > 0) t->buf[t->len] = '\0';
}

static void text_put(text *t, const char *s) { text_add(t, s, strlen(s)); }

static void text_printf(text *t, const char *format, ...) {
    char piece[64];
    va_list args;
    va_start(args, format);
    vsnprintf(piece, sizeof piece, format, args);
    va_end(args);
    text_put(t, piece);
}

/* Python's repr of a str (its bytes taken as UTF-8 text): in single quotes, or in double quotes
 * if it holds a single quote and no double quote; backslash, the quote, tab, line feed and
 * carriage return escaped, other control characters as \xNN */
static void text_repr_str(text *t, const char *s, size_t n) {
    int has_single = memchr(s, '\'', n) != NULL, has_double = memchr(s, '"', n) != NULL;
    char quote = (has_single && !has_double) ? '"' : '\'';
    text_add(t, &quote, 1);
    for (size_t i = 0; i < n; i++) {
        unsigned char c = (unsigned char)s[i];
        if (c == '\\' || c == (unsigned char)quote) {
            char escaped[2] = {'\\', (char)c};
            text_add(t, escaped, 2);
        } else if (c == '\t') {
            text_put(t, "\\t");
        } else if (c == '\n') {
            text_put(t, "\\n");
        } else if (c == '\r') {
            text_put(t, "\\r");
        } else if (c < 0x20 || c == 0x7f) {
            text_printf(t, "\\x%02x", c);
        } else {
            text_add(t, (const char *)&s[i], 1);
        }
    }
    text_add(t, &quote, 1);
}

/* Python's repr of a float: the shortest digits that read back, fixed notation for decimal
 * exponents from -4 to 15 (with ".0" when integral), else d.ddde+XX */
static void text_repr_double(text *t, double x) {
    char sci[40], out[48];
    int precision = 1;
    if (isnan(x)) {
        text_put(t, "nan");
        return;
    }
    if (isinf(x)) {
        text_put(t, x > 0 ? "inf" : "-inf");
        return;
    }
    for (; precision < 17; precision++) {
        snprintf(sci, sizeof sci, "%.*e", precision - 1, x);
        if (strtod(sci, NULL) == x) break;
    }
    snprintf(sci, sizeof sci, "%.*e", precision - 1, x);
    int exponent = atoi(strchr(sci, 'e') + 1);
    if (exponent < -4 || exponent >= 16) {
        text_put(t, sci);
        return;
    }
    int decimals = precision - 1 - exponent > 0 ? precision - 1 - exponent : 0;
    snprintf(out, sizeof out, "%.*f", decimals, x);
    char *point = strchr(out, localeconv()->decimal_point[0]);
    if (point != NULL && decimals > 0) *point = '.'; /* the locale's point: Python's is '.' */
    text_put(t, out);
    if (decimals == 0) text_put(t, ".0");
}

/* ------------------------------------------------------------ parameters */

int sbw_driver_maneuver_index(const char *name) {
    for (int i = 0; i < SBW_N_MANEUVERS; i++)
        if (strcmp(name, MANEUVERS[i]) == 0) return i;
    return -1;
}

int sbw_driver_check_maneuver(const sbw_driver_params *p, char *why, size_t nwhy) {
    if (sbw_driver_maneuver_index(p->maneuver) >= 0) return 0;
    text t;
    text_start(&t, why, nwhy);
    text_put(&t, "parameter 'maneuver' = ");
    text_repr_str(&t, p->maneuver, strlen(p->maneuver));
    text_put(&t, " is invalid: allowed one of ");
    for (int i = 0; i < SBW_N_MANEUVERS; i++) {
        if (i > 0) text_put(&t, ", ");
        text_repr_str(&t, MANEUVERS[i], strlen(MANEUVERS[i]));
    }
    return -1;
}

int sbw_driver_check_rules(const sbw_driver_params *p, char *why, size_t nwhy) {
    if (p->steer_lateral_accel > 0.0 && p->target_speed <= 0.0) {
        text t;
        text_start(&t, why, nwhy);
        text_put(&t, "parameter 'target_speed' = ");
        text_repr_double(&t, p->target_speed);
        text_put(&t, " is invalid: allowed > 0 m/s when steer_lateral_accel > 0 (the amplitude is "
                     "set for that speed)");
        return -1;
    }
    return 0;
}

/* ------------------------------------------------------------ read_steering_csv */

/* One record of the csv reader: its fields' text in chars, field i at start[i], length[i] */
typedef struct {
    char *chars;
    size_t nchars, cap_chars;
    size_t *start, *length;
    size_t nfields, cap_fields;
    size_t field_start; /* where the field being read began in chars */
} record;

static void record_free(record *r) {
    free(r->chars);
    free(r->start);
    free(r->length);
    memset(r, 0, sizeof *r);
}

static int record_add_char(record *r, char c) {
    if (r->nchars == r->cap_chars) {
        size_t cap = r->cap_chars ? 2 * r->cap_chars : 256;
        char *chars = realloc(r->chars, cap);
        if (chars == NULL) return -1;
        r->chars = chars;
        r->cap_chars = cap;
    }
    r->chars[r->nchars++] = c;
    return 0;
}

static int record_save_field(record *r) {
    if (r->nfields == r->cap_fields) {
        size_t cap = r->cap_fields ? 2 * r->cap_fields : 8;
        size_t *start = realloc(r->start, cap * sizeof *start);
        if (start == NULL) return -1;
        r->start = start;
        size_t *length = realloc(r->length, cap * sizeof *length);
        if (length == NULL) return -1;
        r->length = length;
        r->cap_fields = cap;
    }
    r->start[r->nfields] = r->field_start;
    r->length[r->nfields] = r->nchars - r->field_start;
    r->nfields++;
    r->field_start = r->nchars;
    return 0;
}

/* The states of the csv module's reader */
enum { START_RECORD, START_FIELD, IN_FIELD, IN_QUOTED_FIELD, QUOTE_IN_QUOTED_FIELD, EAT_CRNL };
#define END_OF_LINE (-1)

/* One character c (or END_OF_LINE) of the excel dialect; 0, or -1 when out of memory */
static int csv_char(record *r, int *state, int c) {
    switch (*state) {
    case START_RECORD:
        if (c == END_OF_LINE) return 0; /* an empty line: the record [] */
        if (c == '\n' || c == '\r') {
            *state = EAT_CRNL;
            return 0;
        }
        *state = START_FIELD;
        /* fall through - a character that starts a field */
    case START_FIELD:
        if (c == '\n' || c == '\r' || c == END_OF_LINE) {
            if (record_save_field(r)) return -1;
            *state = c == END_OF_LINE ? START_RECORD : EAT_CRNL;
        } else if (c == '"') {
            *state = IN_QUOTED_FIELD;
        } else if (c == ',') {
            if (record_save_field(r)) return -1;
        } else {
            if (record_add_char(r, (char)c)) return -1;
            *state = IN_FIELD;
        }
        return 0;
    case IN_FIELD:
        if (c == '\n' || c == '\r' || c == END_OF_LINE) {
            if (record_save_field(r)) return -1;
            *state = c == END_OF_LINE ? START_RECORD : EAT_CRNL;
        } else if (c == ',') {
            if (record_save_field(r)) return -1;
            *state = START_FIELD;
        } else if (record_add_char(r, (char)c)) {
            return -1;
        }
        return 0;
    case IN_QUOTED_FIELD:
        if (c == END_OF_LINE) return 0; /* the field goes on on the next line */
        if (c == '"') {
            *state = QUOTE_IN_QUOTED_FIELD;
        } else if (record_add_char(r, (char)c)) {
            return -1;
        }
        return 0;
    case QUOTE_IN_QUOTED_FIELD:
        if (c == '"') { /* "" is one quote */
            if (record_add_char(r, '"')) return -1;
            *state = IN_QUOTED_FIELD;
        } else if (c == ',') {
            if (record_save_field(r)) return -1;
            *state = START_FIELD;
        } else if (c == '\n' || c == '\r' || c == END_OF_LINE) {
            if (record_save_field(r)) return -1;
            *state = c == END_OF_LINE ? START_RECORD : EAT_CRNL;
        } else { /* not strict: the field goes on unquoted */
            if (record_add_char(r, (char)c)) return -1;
            *state = IN_FIELD;
        }
        return 0;
    default: /* EAT_CRNL: a line ends only at its line break, so only END_OF_LINE follows */
        if (c == END_OF_LINE) *state = START_RECORD;
        return 0;
    }
}

/* The next record of buf[*pos ...] read line by line (a line ends after \n, \r or \r\n) as the
 * csv module reads the lines of a file opened with newline="": 1, 0 at the end of the data, or
 * -1 when out of memory */
static int csv_record(const char *buf, size_t n, size_t *pos, record *r) {
    int state = START_RECORD;
    size_t i = *pos;
    r->nchars = r->nfields = r->field_start = 0;
    for (;;) {
        if (i >= n) { /* the end of the data: a quoted field left open ends the record */
            if (r->nchars != r->field_start || state == IN_QUOTED_FIELD) {
                if (record_save_field(r)) return -1;
                break;
            }
            return 0;
        }
        size_t end = i;
        while (end < n && buf[end] != '\n' && buf[end] != '\r') end++;
        if (end < n) end += (buf[end] == '\r' && end + 1 < n && buf[end + 1] == '\n') ? 2 : 1;
        for (size_t k = i; k < end; k++)
            if (csv_char(r, &state, (unsigned char)buf[k])) return -1;
        if (csv_char(r, &state, END_OF_LINE)) return -1;
        i = end;
        if (state == START_RECORD) break;
    }
    *pos = i;
    return 1;
}

static int py_space(char c) {
    return c == ' ' || c == '\t' || c == '\n' || c == '\v' || c == '\f' || c == '\r' ||
           (c >= 0x1c && c <= 0x1f);
}

static int is_digit(char c) { return c >= '0' && c <= '9'; }

/* Case-insensitive: s[0 .. n) is the lower-case word w */
static int is_word(const char *s, size_t n, const char *w) {
    if (strlen(w) != n) return 0;
    for (size_t i = 0; i < n; i++) {
        char c = s[i];
        if (c >= 'A' && c <= 'Z') c = (char)(c - 'A' + 'a');
        if (c != w[i]) return 0;
    }
    return 1;
}

/* Copy the digits of s[*i ...] (digit, then digits with at most one underscore between two) to
 * out, the underscores dropped; the number of digits, or -1 for a misplaced underscore */
static int copy_digits(const char *s, size_t n, size_t *i, char *out, size_t *o) {
    int count = 0;
    while (*i < n) {
        if (is_digit(s[*i])) {
            out[(*o)++] = s[(*i)++];
            count++;
        } else if (s[*i] == '_' && count > 0 && *i + 1 < n && is_digit(s[*i + 1])) {
            (*i)++;
        } else {
            break;
        }
    }
    if (*i < n && s[*i] == '_') return -1;
    return count;
}

/* Python's float(s[0 .. n)) for decimal text: 1 and *value, or 0 where Python raises.
 * scratch holds at least n + 1 bytes. */
static int py_float(const char *s, size_t n, char *scratch, double *value) {
    while (n > 0 && py_space(s[0])) s++, n--;
    while (n > 0 && py_space(s[n - 1])) n--;
    size_t i = 0, o = 0;
    int negative = 0;
    if (i < n && (s[i] == '+' || s[i] == '-')) {
        negative = s[i] == '-';
        scratch[o++] = s[i++];
    }
    if (is_word(s + i, n - i, "inf") || is_word(s + i, n - i, "infinity")) {
        *value = negative ? -HUGE_VAL : HUGE_VAL;
        return 1;
    }
    if (is_word(s + i, n - i, "nan")) {
        *value = NAN;
        return 1;
    }
    int whole = copy_digits(s, n, &i, scratch, &o), fraction = 0;
    if (whole < 0) return 0;
    if (i < n && s[i] == '.') {
        /* strtod reads the locale's decimal point; Python's float always a point */
        const char *point = localeconv()->decimal_point;
        size_t np = strlen(point);
        i++;
        memcpy(scratch + o, point, np);
        o += np;
        fraction = copy_digits(s, n, &i, scratch, &o);
        if (fraction < 0) return 0;
    }
    if (whole + fraction == 0) return 0;
    if (i < n && (s[i] == 'e' || s[i] == 'E')) {
        scratch[o++] = s[i++];
        if (i < n && (s[i] == '+' || s[i] == '-')) scratch[o++] = s[i++];
        if (copy_digits(s, n, &i, scratch, &o) <= 0) return 0;
    }
    if (i != n) return 0;
    scratch[o] = '\0';
    char *end;
    *value = strtod(scratch, &end);
    return *end == '\0';
}

/* The reader's context: the file's text, the header, the row, the table being filled */
typedef struct {
    const char *path;
    char *data;
    size_t size, pos;
    record header, row;
    char *scratch;
    size_t time_at, angle_at; /* the header's last column named time, handwheel_angle */
    size_t cap;               /* rows the table has room for */
} reader;

/* "{path}:" and the row as Python prints csv.DictReader's dict: the header's names in their
 * first order, each with its value in the row (the last column of that name; None where the
 * row is short), and the extra fields of a long row under the key None */
static void put_row(text *t, const reader *rd) {
    const record *h = &rd->header, *r = &rd->row;
    text_put(t, "{");
    int first = 1;
    for (size_t i = 0; i < h->nfields; i++) {
        const char *name = h->chars + h->start[i];
        size_t len = h->length[i], last = i;
        int seen = 0;
        for (size_t j = 0; j < h->nfields; j++) {
            if (h->length[j] == len && memcmp(h->chars + h->start[j], name, len) == 0) {
                if (j < i) seen = 1;
                last = j;
            }
        }
        if (seen) continue;
        if (!first) text_put(t, ", ");
        first = 0;
        text_repr_str(t, name, len);
        text_put(t, ": ");
        if (last >= r->nfields) {
            text_put(t, "None");
        } else {
            text_repr_str(t, r->chars + r->start[last], r->length[last]);
        }
    }
    if (r->nfields > h->nfields) {
        text_put(t, ", None: [");
        for (size_t j = h->nfields; j < r->nfields; j++) {
            if (j > h->nfields) text_put(t, ", ");
            text_repr_str(t, r->chars + r->start[j], r->length[j]);
        }
        text_put(t, "]");
    }
    text_put(t, "}");
}

/* The column named name (its last one), or (size_t)-1 */
static size_t column(const record *h, const char *name) {
    size_t found = (size_t)-1, len = strlen(name);
    for (size_t j = 0; j < h->nfields; j++)
        if (h->length[j] == len && memcmp(h->chars + h->start[j], name, len) == 0) found = j;
    return found;
}

/* The number in the row's column at (0: there is none or it is not a number) */
static int row_number(reader *rd, size_t at, double *value) {
    const record *r = &rd->row;
    if (at >= r->nfields) return 0; /* float(None) */
    return py_float(r->chars + r->start[at], r->length[at], rd->scratch, value);
}

static int os_error(const char *path, int code, const char **kind, char *why, size_t nwhy) {
    text t;
    *kind = code == ENOENT ? "FileNotFoundError"
            : code == EACCES || code == EPERM ? "PermissionError"
            : code == EISDIR ? "IsADirectoryError"
            : code == ENOTDIR ? "NotADirectoryError"
            : "OSError";
    text_start(&t, why, nwhy);
    text_printf(&t, "[Errno %d] ", code);
    text_put(&t, strerror(code));
    text_put(&t, ": ");
    text_repr_str(&t, path, strlen(path));
    return -1;
}

static int out_of_memory(const char *path, const char **kind, char *why, size_t nwhy) {
    text t;
    *kind = "MemoryError";
    text_start(&t, why, nwhy);
    text_put(&t, "out of memory reading ");
    text_put(&t, path);
    return -1;
}

/* The whole file into rd->data: 0, or -1 with the error */
static int read_file(reader *rd, const char **kind, char *why, size_t nwhy) {
    errno = 0;
    FILE *f = fopen(rd->path, "rb");
    if (f == NULL) return os_error(rd->path, errno ? errno : ENOENT, kind, why, nwhy);
    size_t cap = 0;
    for (;;) {
        if (rd->size == cap) {
            cap = cap ? 2 * cap : 65536;
            char *data = realloc(rd->data, cap);
            if (data == NULL) {
                fclose(f);
                return out_of_memory(rd->path, kind, why, nwhy);
            }
            rd->data = data;
        }
        errno = 0;
        size_t got = fread(rd->data + rd->size, 1, cap - rd->size, f);
        rd->size += got;
        if (got == 0) break;
    }
    int failed = ferror(f), code = errno;
    fclose(f);
    if (failed) return os_error(rd->path, code ? code : EIO, kind, why, nwhy);
    return 0;
}

static int table_append(sbw_driver_table *table, reader *rd, double t, double a) {
    if (table->n == rd->cap) {
        size_t cap = rd->cap ? 2 * rd->cap : 1024;
        double *time = realloc(table->time, cap * sizeof *time);
        if (time == NULL) return -1;
        table->time = time;
        double *angle = realloc(table->angle, cap * sizeof *angle);
        if (angle == NULL) return -1;
        table->angle = angle;
        rd->cap = cap;
    }
    table->time[table->n] = t;
    table->angle[table->n] = a;
    table->n++;
    return 0;
}

/* The rows of the file once it is read: 0, or -1 with a ValueError (or MemoryError) */
static int read_rows(reader *rd, sbw_driver_table *table, const char **kind, char *why,
                     size_t nwhy) {
    text t;
    int got = csv_record(rd->data, rd->size, &rd->pos, &rd->header);
    if (got < 0) return out_of_memory(rd->path, kind, why, nwhy);
    rd->time_at = got ? column(&rd->header, "time") : (size_t)-1;
    rd->angle_at = got ? column(&rd->header, "handwheel_angle") : (size_t)-1;
    *kind = "ValueError";
    text_start(&t, why, nwhy);
    if (rd->time_at == (size_t)-1 || rd->angle_at == (size_t)-1) {
        text_put(&t, rd->path);
        text_put(&t, ": needs a header with columns 'time' and 'handwheel_angle'");
        return -1;
    }
    rd->scratch = malloc(rd->size + 64);
    if (rd->scratch == NULL) return out_of_memory(rd->path, kind, why, nwhy);
    for (long row_no = 2;; row_no++) {
        do {
            got = csv_record(rd->data, rd->size, &rd->pos, &rd->row);
        } while (got > 0 && rd->row.nfields == 0); /* DictReader skips blank lines */
        if (got < 0) return out_of_memory(rd->path, kind, why, nwhy);
        if (got == 0) break;
        double time, angle;
        if (!row_number(rd, rd->time_at, &time) || !row_number(rd, rd->angle_at, &angle)) {
            text_put(&t, rd->path);
            text_printf(&t, ":%ld: not a number in ", row_no);
            put_row(&t, rd);
            return -1;
        }
        if (!(isfinite(time) && isfinite(angle))) {
            text_put(&t, rd->path);
            text_printf(&t, ":%ld: non-finite value in ", row_no);
            put_row(&t, rd);
            return -1;
        }
        if (table->n > 0 && time <= table->time[table->n - 1]) {
            text_put(&t, rd->path);
            text_printf(&t, ":%ld: time must increase strictly", row_no);
            return -1;
        }
        if (table_append(table, rd, time, angle)) return out_of_memory(rd->path, kind, why, nwhy);
    }
    if (table->n == 0) {
        text_put(&t, rd->path);
        text_put(&t, ": no data rows");
        return -1;
    }
    return 0;
}

int sbw_read_steering_csv(const char *path, sbw_driver_table *table, const char **kind,
                          char *why, size_t nwhy) {
    reader rd;
    memset(&rd, 0, sizeof rd);
    rd.path = path;
    table->n = 0;
    table->time = table->angle = NULL;
    int status = read_file(&rd, kind, why, nwhy);
    if (status == 0) status = read_rows(&rd, table, kind, why, nwhy);
    free(rd.data);
    free(rd.scratch);
    record_free(&rd.header);
    record_free(&rd.row);
    if (status != 0) sbw_driver_table_free(table);
    return status;
}

void sbw_driver_table_free(sbw_driver_table *table) {
    free(table->time);
    free(table->angle);
    table->time = table->angle = NULL;
    table->n = 0;
}

/* ------------------------------------------------------------ Driver */

int sbw_driver_init(sbw_driver *d, sbw_driver_table *table, const sbw_driver_params *p,
                    const char **kind, char *why, size_t nwhy) {
    table->n = 0;
    table->time = table->angle = NULL;
    if (sbw_driver_check_maneuver(p, why, nwhy) || sbw_driver_check_rules(p, why, nwhy)) {
        *kind = "ParameterError";
        return -1;
    }
    d->maneuver = sbw_driver_maneuver_index(p->maneuver);
    d->handwheel = 0.0;
    d->speed_integral = 0.0;
    if (d->maneuver == SBW_CSV && sbw_read_steering_csv(p->csv_path, table, kind, why, nwhy))
        return -1;
    d->sine_amplitude = p->sine_amplitude;
    d->step_amplitude = fabs(p->step_amplitude);
    if (p->steer_lateral_accel > 0.0 &&
        (d->maneuver == SBW_SINE || d->maneuver == SBW_CHIRP || d->maneuver == SBW_STEP))
        d->sine_amplitude = d->step_amplitude =
            sbw_driver_steady_handwheel_angle(p, p->steer_lateral_accel);
    return 0;
}

double sbw_driver_steady_handwheel_angle(const sbw_driver_params *p, double lateral_accel) {
    double u2 = p->target_speed * p->target_speed;
    return p->driver_steering_ratio * (p->driver_wheelbase + p->driver_understeer_gradient * u2) *
           lateral_accel / u2;
}

/* bisect.bisect_right(a[0 .. n), x): the first index whose value is greater than x */
static size_t bisect_right(const double *a, size_t n, double x) {
    size_t lo = 0, hi = n;
    while (lo < hi) {
        size_t mid = (lo + hi) / 2;
        if (x < a[mid]) {
            hi = mid;
        } else {
            lo = mid + 1;
        }
    }
    return lo;
}

double sbw_driver_open_loop_angle(const sbw_driver *d, const sbw_driver_params *p,
                                  const sbw_driver_table *table, double t) {
    switch (d->maneuver) {
    case SBW_SINE: {
        double tau = t - p->sine_start_time;
        if (tau < 0.0 || (p->sine_cycles > 0.0 && tau * p->sine_frequency > p->sine_cycles))
            return 0.0;
        return d->sine_amplitude * sin(2.0 * SBW_PI * p->sine_frequency * tau);
    }
    case SBW_CHIRP: {
        double tau = t - p->sine_start_time;
        if (tau < 0.0 || tau > p->chirp_duration) return 0.0;
        double f0 = p->sine_frequency, f1 = p->chirp_end_frequency;
        return d->sine_amplitude *
               sin(2.0 * SBW_PI * (f0 * tau + 0.5 * (f1 - f0) * tau * tau / p->chirp_duration));
    }
    case SBW_STEP: {
        double ramp = py_max(0.0, t - p->step_time) * p->step_rate;
        return copysign(py_min(ramp, d->step_amplitude), p->step_amplitude);
    }
    case SBW_STEADY_CIRCLE:
        return py_min(p->ramp_max, py_max(0.0, t - p->ramp_start_time) * p->ramp_rate);
    case SBW_CSV: {
        const double *times = table->time, *angles = table->angle;
        size_t n = table->n;
        if (t <= times[0]) return angles[0];
        if (t >= times[n - 1]) return angles[n - 1];
        size_t k = bisect_right(times, n, t);
        double w = (t - times[k - 1]) / (times[k] - times[k - 1]);
        return angles[k - 1] + w * (angles[k] - angles[k - 1]);
    }
    default: /* dlc: no open-loop angle */
        return NAN;
    }
}

/* _quintic: the minimum-jerk blend 0 -> 1 on s in [0, 1] */
static double quintic(double s) {
    if (s <= 0.0) return 0.0;
    if (s >= 1.0) return 1.0;
    return s * s * s * (10.0 - 15.0 * s + 6.0 * s * s);
}

double sbw_dlc_path(double x, double course_start) {
    double l1 = ISO3888_SECTIONS[0], l2 = ISO3888_SECTIONS[1], l3 = ISO3888_SECTIONS[2],
           l4 = ISO3888_SECTIONS[3];
    double xi = x - course_start;
    if (xi < l1 + l2 + l3) return ISO3888_OFFSET * quintic((xi - l1) / l2);
    return ISO3888_OFFSET * (1.0 - quintic((xi - l1 - l2 - l3) / l4));
}

double sbw_driver_reference(const sbw_driver_params *p, double x) {
    return sbw_dlc_path(x, p->course_start);
}

double sbw_driver_path_following_angle(const sbw_driver_params *p, double x, double y, double yaw,
                                       double speed) {
    double look = py_max(p->preview_min_distance, p->preview_time * speed);
    double cy = cos(yaw), sy = sin(yaw);
    /* preview point: `look` ahead along the path's x axis from the car's front */
    double xp = x + look * cy;
    double yp = sbw_driver_reference(p, xp);
    double dx = (xp - x) * cy + (yp - y) * sy;
    double dy = -(xp - x) * sy + (yp - y) * cy;
    double kappa = 2.0 * dy / (dx * dx + dy * dy);
    double delta = (p->driver_wheelbase + p->driver_understeer_gradient * speed * speed) * kappa;
    return p->driver_steering_ratio * delta;
}

void sbw_driver_step(sbw_driver *d, const sbw_driver_params *p, const sbw_driver_table *table,
                     double t, double h, double x, double y, double yaw, double speed,
                     double *handwheel_angle, double *accel_cmd) {
    if (d->maneuver == SBW_DLC) {
        double demand = sbw_driver_path_following_angle(p, x, y, yaw, speed);
        double w = p->driver_lag > 0.0 ? 1.0 - exp(-h / p->driver_lag) : 1.0;
        d->handwheel += (demand - d->handwheel) * w;
    } else {
        d->handwheel = sbw_driver_open_loop_angle(d, p, table, t + h);
    }
    double err = p->target_speed - speed;
    double accel = p->speed_gain * err + p->speed_integral_gain * d->speed_integral;
    if (fabs(accel) < p->max_accel) d->speed_integral += err * h;
    accel = py_max(-p->max_accel, py_min(p->max_accel, accel));
    *handwheel_angle = d->handwheel;
    *accel_cmd = accel;
}

/* ------------------------------------------------------------ the Driver FMU */

int sbw_driver_fmu_init(sbw_driver *d, sbw_driver_table *table, const sbw_driver_params *p,
                        double x, sbw_driver_outputs *out, const char **kind, char *why,
                        size_t nwhy) {
    if (sbw_driver_init(d, table, p, kind, why, nwhy)) return -1;
    out->handwheel_angle = 0.0;
    out->accel_cmd = 0.0;
    out->path_lateral_reference = sbw_driver_reference(p, x);
    return 0;
}

void sbw_driver_fmu_step(sbw_driver *d, const sbw_driver_params *p, const sbw_driver_table *table,
                         double current_time, double step_size, double x, double y, double yaw,
                         double vehicle_speed, sbw_driver_outputs *out) {
    sbw_driver_step(d, p, table, current_time, step_size, x, y, yaw, vehicle_speed,
                    &out->handwheel_angle, &out->accel_cmd);
    out->path_lateral_reference = sbw_driver_reference(p, x);
}
