/*
 * Python's repr of a float and of a str in C: see sbw_repr.h.
 */
#include "sbw_repr.h"

#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

const char *sbw_repr(double x, char *out) {
    char sci[40];
    int precision = 1, exponent;
    if (!isfinite(x)) {
        strcpy(out, isnan(x) ? "nan" : x > 0 ? "inf" : "-inf");
        return out;
    }
    for (; precision < 17; precision++) { /* the shortest digits that read back */
        snprintf(sci, sizeof sci, "%.*e", precision - 1, x);
        if (strtod(sci, NULL) == x) break;
    }
    snprintf(sci, sizeof sci, "%.*e", precision - 1, x);
    exponent = atoi(strpbrk(sci, "eE") + 1);
    if (exponent < -4 || exponent >= 16) {
        strcpy(out, sci);
        return out;
    }
    snprintf(out, 32, "%.*f", precision - 1 - exponent > 0 ? precision - 1 - exponent : 0, x);
    if (strpbrk(out, ".,") == NULL) strcat(out, ".0");
    return out;
}


const char *sbw_repr_string(const char *s, char *out, size_t n) {
    const char quote = (strchr(s, '\'') != NULL && strchr(s, '"') == NULL) ? '"' : '\'';
    size_t k = 0;
    char piece[5];
    if (n < 6) { /* no room for a quoted "..." */
        if (n > 0) out[0] = '\0';
        return out;
    }
    out[k++] = quote;
    for (const unsigned char *c = (const unsigned char *)s; *c; c++) {
        size_t m;
        if (*c == '\\' || *c == (unsigned char)quote) snprintf(piece, sizeof piece, "\\%c", *c);
        else if (*c == '\t') strcpy(piece, "\\t");
        else if (*c == '\n') strcpy(piece, "\\n");
        else if (*c == '\r') strcpy(piece, "\\r");
        else if (*c < 0x20 || *c == 0x7f) snprintf(piece, sizeof piece, "\\x%02x", *c);
        else {
            piece[0] = (char)*c;
            piece[1] = '\0';
        }
        m = strlen(piece);
        if (k + m + 2 > n) { /* this piece and the closing quote do not fit: cut */
            while (k + 4 > n) k--;
            memcpy(out + k, "...", 4);
            return out;
        }
        memcpy(out + k, piece, m);
        k += m;
    }
    out[k++] = quote;
    out[k] = '\0';
    return out;
}
