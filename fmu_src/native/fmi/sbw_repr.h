/*
 * Numbers and strings written as Python's repr writes them, so that the native FMUs' messages
 * read as their Python twins' (sbw_repr.c).
 */
#ifndef SBW_REPR_H
#define SBW_REPR_H

#include <stddef.h>

/* A double as Python's repr writes it (the shortest digits that read back to it; fixed notation
 * for exponents -4 to 15, ".0" on an integral value). `out` holds at least 32 bytes; returns it. */
const char *sbw_repr(double x, char *out);

/* A string as Python's repr writes it: in single quotes (double quotes if it holds a single
 * quote and no double one), with backslash escapes for the backslash, the quote, tab, newline,
 * carriage return and the other control characters (\xNN). Bytes of 0x80 and above are passed
 * through, which is Python's output for printable UTF-8 text. `out` holds n bytes; a longer repr
 * is cut and ends in "...". Returns out. */
const char *sbw_repr_string(const char *s, char *out, size_t n);

#endif /* SBW_REPR_H */
