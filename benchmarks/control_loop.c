/* The bench's machine control: a fixed floating-point workload that no code of the project can
 * change, so that a figure of `make bench` divided by this one reads the same on a slow day as on
 * a fast one (benchmarks/bench_controls.py compiles and runs it, benchmarks/run_all.py divides).
 *
 *     control_loop [BLOCKS]
 *
 * One block is BLOCK_ITERATIONS steps of a dependent recurrence (the logistic map x <- r x (1 - x)
 * in its chaotic range, plus a square root of each x): multiplications, a subtraction, an
 * addition and sqrt, each step waiting for the one before, about the mix and the latency-bound
 * shape of a small model's step. BLOCKS blocks (default 4001) are timed one by one between two
 * clock_gettime(CLOCK_MONOTONIC) reads; the program prints one JSON line: the median, minimum
 * and maximum ns per block, the median cost of the two clock reads (not subtracted), and the
 * recurrence's final values (so that the compiler cannot drop the work, and as a check that the
 * arithmetic is the same everywhere).
 *
 * Build: gcc -std=c99 -O2 -ffp-contract=off -fno-fast-math -o control_loop control_loop.c -lm
 * (MinGW-w64: add -lpthread, where its clock_gettime lives).
 */

#define _POSIX_C_SOURCE 199309L

#include <math.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <time.h>

#define BLOCK_ITERATIONS 256
#define DEFAULT_BLOCKS 4001L
#define MAX_BLOCKS 1000000L

static int64_t now_ns(void) {
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (int64_t)ts.tv_sec * 1000000000 + ts.tv_nsec;
}

static int by_value(const void *a, const void *b) {
    int64_t x = *(const int64_t *)a, y = *(const int64_t *)b;
    return (x > y) - (x < y);
}

/* One block of the recurrence, continuing from *x and *sum. */
static void block(double *x, double *sum) {
    double v = *x, s = *sum;
    for (int i = 0; i < BLOCK_ITERATIONS; i++) {
        v = 3.9 * v * (1.0 - v);
        s += sqrt(v + 1.0);
    }
    *x = v;
    *sum = s;
}

int main(int argc, char **argv) {
    long blocks = DEFAULT_BLOCKS;
    if (argc > 1) {
        char *end = NULL;
        blocks = strtol(argv[1], &end, 10);
        if (end == argv[1] || *end != '\0' || blocks < 1 || blocks > MAX_BLOCKS) {
            fprintf(stderr, "control_loop: BLOCKS must be an integer in [1, %ld], not '%s'\n",
                    MAX_BLOCKS, argv[1]);
            return 2;
        }
    }
    int64_t *per_block = malloc((size_t)blocks * sizeof *per_block);
    int64_t *clock_pair = malloc((size_t)blocks * sizeof *clock_pair);
    if (per_block == NULL || clock_pair == NULL) {
        fprintf(stderr, "control_loop: out of memory for %ld blocks\n", blocks);
        return 1;
    }
    double x = 0.3, sum = 0.0;
    block(&x, &sum); /* warm up: the first block pays for page faults and caches */
    for (long k = 0; k < blocks; k++) {
        int64_t start = now_ns();
        block(&x, &sum);
        per_block[k] = now_ns() - start;
    }
    for (long k = 0; k < blocks; k++) {
        int64_t start = now_ns();
        clock_pair[k] = now_ns() - start;
    }
    qsort(per_block, (size_t)blocks, sizeof *per_block, by_value);
    qsort(clock_pair, (size_t)blocks, sizeof *clock_pair, by_value);
    printf("{\"block_iterations\": %d, \"blocks\": %ld, \"median_ns\": %lld, \"min_ns\": %lld, "
           "\"max_ns\": %lld, \"clock_pair_ns\": %lld, \"x\": %.17g, \"sum\": %.17g}\n",
           BLOCK_ITERATIONS, blocks, (long long)per_block[blocks / 2], (long long)per_block[0],
           (long long)per_block[blocks - 1], (long long)clock_pair[blocks / 2], x, sum);
    free(per_block);
    free(clock_pair);
    return 0;
}
