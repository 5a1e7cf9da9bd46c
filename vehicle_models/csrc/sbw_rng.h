/*
 * The random streams of the bench in C: numpy's default generator, draw for draw.
 *
 * numpy.random.default_rng(seed) is PCG64 (128-bit LCG, XSL-RR output) seeded through
 * numpy's SeedSequence; Generator.standard_normal is its 256-layer ziggurat and
 * Generator.uniform(low, high) is low + (high - low) * next_double. This module implements
 * the same three algorithms from their published descriptions, so that the native FMUs draw
 * the numbers the Python FMUs draw (tests/test_native_rng.py checks them against numpy).
 * The state holds no pointers: an FMU state copies it, and its four words serialize it.
 */
#ifndef SBW_RNG_H
#define SBW_RNG_H

#include <stddef.h>
#include <stdint.h>

typedef struct {
    uint64_t state_high, state_low; /* the LCG's 128-bit state */
    uint64_t inc_high, inc_low;     /* its 128-bit increment (odd) */
} sbw_rng;

/* the generator of numpy.random.default_rng(seed), 0 <= seed < 2^64 */
void sbw_rng_seed(sbw_rng *r, uint64_t seed);
/* the next raw 64-bit output (numpy: bit_generator.random_raw()) */
uint64_t sbw_rng_next_uint64(sbw_rng *r);
/* a double in [0, 1): (next_uint64 >> 11) * 2^-53 (numpy: Generator.random()) */
double sbw_rng_next_double(sbw_rng *r);
/* a standard-normal draw (numpy: Generator.standard_normal()) */
double sbw_rng_standard_normal(sbw_rng *r);
/* low + (high - low) * next_double (numpy: Generator.uniform(low, high)) */
double sbw_rng_uniform(sbw_rng *r, double low, double high);

/* n draws into out[0 .. n-1], the same numbers as n single draws (numpy's blocks: random_raw(n),
 * standard_normal(n), uniform(low, high, n)) */
void sbw_rng_fill_uint64(sbw_rng *r, uint64_t *out, size_t n);
void sbw_rng_fill_standard_normal(sbw_rng *r, double *out, size_t n);
void sbw_rng_fill_uniform(sbw_rng *r, double low, double high, double *out, size_t n);

/* The state as four words (state high, state low, increment high, increment low: numpy's
 * bit_generator.state, split in 64-bit halves), for an FMU's serialized state; set_words
 * refuses (-1, state unchanged) an even increment, which no seeding produces. */
void sbw_rng_get_words(const sbw_rng *r, uint64_t words[4]);
int sbw_rng_set_words(sbw_rng *r, const uint64_t words[4]);

#endif /* SBW_RNG_H */
