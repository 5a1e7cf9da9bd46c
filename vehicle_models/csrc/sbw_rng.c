/*
 * The random streams of the bench: numpy's default generator, draw for draw (sbw_rng.h).
 *
 * Seeding is numpy's SeedSequence (a pool of four 32-bit words mixed from the seed's 32-bit
 * words by multiply-xorshift hashes, then hashed out into as many words as the generator asks
 * for) followed by PCG64's set-seed procedure. The generator is PCG64: a 128-bit linear
 * congruential step and the XSL-RR output (the two halves xored, rotated by the top six bits).
 * Normal draws are numpy's 256-layer ziggurat with the tables of sbw_ziggurat.h. The 128-bit
 * arithmetic uses the compiler's unsigned __int128 where it has one (gcc and MinGW-w64 on
 * 64-bit targets), else two 64-bit words; define SBW_RNG_NO_INT128 to force the latter (the
 * tests build both).
 */
#include "sbw_rng.h"

#include <math.h>

#include "sbw_ziggurat.h"

/* PCG64's multiplier, 0x2360ed051fc65da44385df649fccf645 */
#define MULT_HIGH 0x2360ed051fc65da4ULL
#define MULT_LOW 0x4385df649fccf645ULL

/* SeedSequence's hash constants (32-bit) */
#define INIT_A 0x43b0d7e5u
#define MULT_A 0x931e8875u
#define INIT_B 0x8b51f9ddu
#define MULT_B 0x58f38dedu
#define MIX_MULT_L 0xca01f9ddu
#define MIX_MULT_R 0x4973f715u
#define XSHIFT 16 /* half the bits of a word */
#define POOL_SIZE 4

/* --- 128-bit step: state = state * MULT + inc (mod 2^128) ---------------------------- */

#if defined(__SIZEOF_INT128__) && !defined(SBW_RNG_NO_INT128)
__extension__ typedef unsigned __int128 u128;

static void step(sbw_rng *r) {
    const u128 mult = ((u128)MULT_HIGH << 64) | MULT_LOW;
    u128 state = ((u128)r->state_high << 64) | r->state_low;
    u128 inc = ((u128)r->inc_high << 64) | r->inc_low;
    state = state * mult + inc;
    r->state_high = (uint64_t)(state >> 64);
    r->state_low = (uint64_t)state;
}
#else
/* the full 128-bit product of two 64-bit words, from four 32 x 32 -> 64-bit products */
static void mul_64x64(uint64_t a, uint64_t b, uint64_t *high, uint64_t *low) {
    uint64_t a0 = a & 0xffffffffu, a1 = a >> 32, b0 = b & 0xffffffffu, b1 = b >> 32;
    uint64_t p00 = a0 * b0, p01 = a0 * b1, p10 = a1 * b0, p11 = a1 * b1;
    uint64_t middle = (p00 >> 32) + (p01 & 0xffffffffu) + (p10 & 0xffffffffu);
    *low = (middle << 32) | (p00 & 0xffffffffu);
    *high = p11 + (p01 >> 32) + (p10 >> 32) + (middle >> 32);
}

static void step(sbw_rng *r) {
    uint64_t high, low;
    mul_64x64(r->state_low, MULT_LOW, &high, &low);
    /* the cross terms only reach the upper word (mod 2^128) */
    high += r->state_high * MULT_LOW + r->state_low * MULT_HIGH;
    low += r->inc_low;
    high += r->inc_high + (low < r->inc_low);
    r->state_high = high;
    r->state_low = low;
}
#endif

/* --- SeedSequence -------------------------------------------------------------------- */

static uint32_t hashmix(uint32_t value, uint32_t *hash_const) {
    value ^= *hash_const;
    *hash_const *= MULT_A;
    value *= *hash_const;
    value ^= value >> XSHIFT;
    return value;
}

static uint32_t mix(uint32_t x, uint32_t y) {
    uint32_t result = MIX_MULT_L * x - MIX_MULT_R * y;
    result ^= result >> XSHIFT;
    return result;
}

/* SeedSequence(seed).generate_state(n / 2, uint64) as n 32-bit words: the seed's words (least
 * significant first, one word for seeds below 2^32, including 0) mixed into the pool, then the
 * pool hashed out, cycling through its words. */
static void seed_sequence(uint64_t seed, uint32_t *out, int n) {
    uint32_t entropy[2];
    int n_entropy = 0, i, src, dst;
    uint32_t pool[POOL_SIZE];
    uint32_t hash_const = INIT_A;
    entropy[n_entropy++] = (uint32_t)(seed & 0xffffffffu);
    if (seed >> 32) entropy[n_entropy++] = (uint32_t)(seed >> 32);
    for (i = 0; i < POOL_SIZE; i++)
        pool[i] = hashmix(i < n_entropy ? entropy[i] : 0u, &hash_const);
    for (src = 0; src < POOL_SIZE; src++)
        for (dst = 0; dst < POOL_SIZE; dst++)
            if (src != dst) pool[dst] = mix(pool[dst], hashmix(pool[src], &hash_const));
    /* (entropy longer than the pool would be mixed in here; a 64-bit seed never is) */
    hash_const = INIT_B;
    for (i = 0; i < n; i++) {
        uint32_t value = pool[i % POOL_SIZE];
        value ^= hash_const;
        hash_const *= MULT_B;
        value *= hash_const;
        value ^= value >> XSHIFT;
        out[i] = value;
    }
}

void sbw_rng_seed(sbw_rng *r, uint64_t seed) {
    uint32_t words[8];
    uint64_t v[4];
    int i;
    seed_sequence(seed, words, 8);
    for (i = 0; i < 4; i++) v[i] = (uint64_t)words[2 * i] | ((uint64_t)words[2 * i + 1] << 32);
    /* PCG64's set-seed: state 0, increment (initseq << 1) | 1, step, add initstate, step;
     * initstate = v[0] v[1] and initseq = v[2] v[3] (high word first) */
    r->state_high = 0;
    r->state_low = 0;
    r->inc_high = (v[2] << 1) | (v[3] >> 63);
    r->inc_low = (v[3] << 1) | 1u;
    step(r);
    r->state_low += v[1];
    r->state_high += v[0] + (r->state_low < v[1]);
    step(r);
}

void sbw_rng_get_words(const sbw_rng *r, uint64_t words[4]) {
    words[0] = r->state_high;
    words[1] = r->state_low;
    words[2] = r->inc_high;
    words[3] = r->inc_low;
}

int sbw_rng_set_words(sbw_rng *r, const uint64_t words[4]) {
    if ((words[3] & 1u) == 0) return -1; /* an even increment is no PCG64 state */
    r->state_high = words[0];
    r->state_low = words[1];
    r->inc_high = words[2];
    r->inc_low = words[3];
    return 0;
}

/* --- draws --------------------------------------------------------------------------- */

uint64_t sbw_rng_next_uint64(sbw_rng *r) {
    uint64_t value;
    unsigned rot;
    step(r);
    value = r->state_high ^ r->state_low;
    rot = (unsigned)(r->state_high >> 58);
    return (value >> rot) | (value << ((64u - rot) & 63u));
}

double sbw_rng_next_double(sbw_rng *r) {
    return (double)(sbw_rng_next_uint64(r) >> 11) * (1.0 / 9007199254740992.0);
}

double sbw_rng_uniform(sbw_rng *r, double low, double high) {
    return low + (high - low) * sbw_rng_next_double(r);
}

/* numpy's random_standard_normal: layer from the low 8 bits, then the sign bit, then a 52-bit
 * magnitude; inside the layer's rectangle (most draws) that is the draw; in the base strip the
 * tail beyond r is sampled by Marsaglia's exponential method; in a wedge the point is accepted
 * under f(x) = exp(-x^2 / 2), else a new draw starts. */
double sbw_rng_standard_normal(sbw_rng *r) {
    for (;;) {
        uint64_t bits = sbw_rng_next_uint64(r);
        int idx = (int)(bits & 0xff);
        uint64_t rabs;
        double x;
        bits >>= 8;
        rabs = (bits >> 1) & 0x000fffffffffffffULL;
        x = (double)rabs * sbw_zig_wi[idx];
        if (bits & 1u) x = -x;
        if (rabs < sbw_zig_ki[idx]) return x;
        if (idx == 0) {
            for (;;) {
                /* 1 - U, so that the logarithm never sees 0 */
                double xx = -SBW_ZIG_INV_R * log1p(-sbw_rng_next_double(r));
                double yy = -log1p(-sbw_rng_next_double(r));
                if (yy + yy > xx * xx)
                    return ((rabs >> 8) & 1u) ? -(SBW_ZIG_R + xx) : SBW_ZIG_R + xx;
            }
        }
        if ((sbw_zig_fi[idx - 1] - sbw_zig_fi[idx]) * sbw_rng_next_double(r) + sbw_zig_fi[idx]
            < exp(-0.5 * x * x))
            return x;
    }
}

void sbw_rng_fill_uint64(sbw_rng *r, uint64_t *out, size_t n) {
    size_t i;
    for (i = 0; i < n; i++) out[i] = sbw_rng_next_uint64(r);
}

void sbw_rng_fill_standard_normal(sbw_rng *r, double *out, size_t n) {
    size_t i;
    for (i = 0; i < n; i++) out[i] = sbw_rng_standard_normal(r);
}

void sbw_rng_fill_uniform(sbw_rng *r, double low, double high, double *out, size_t n) {
    size_t i;
    for (i = 0; i < n; i++) out[i] = sbw_rng_uniform(r, low, high);
}
