/*
 * The ISO 8608 road of vehicle_models.road in C (sbw_road.h).
 *
 * sbw_road_build checks the parameters as RoadParameters and RoadProfile do (the same ranges,
 * in the same order, with the same message), draws the harmonics' phases from
 * numpy.random.default_rng(road_seed) (sbw_rng.h) as vehicle_models.road._generate does, and
 * evaluates the four sums of harmonics (left and right elevation and slope) on the grid by an
 * inverse discrete Fourier transform, the sum numpy.fft.irfft computes. The two real left and
 * right signals of each pair are the real and imaginary part of one complex transform of length
 * n_points, whose spectrum is the two one-sided spectra made Hermitian.
 *
 * The transform is a mixed-radix Stockham decimation in frequency (one pass per factor between
 * two arrays, radices 4, 2, 3 and 5 written out, other primes up to MAX_RADIX by their direct
 * sum); a length with a larger prime factor is computed by Bluestein's chirp: the DFT as a cyclic
 * convolution, done by transforms of a length >= 2 n - 1 with factors 2, 3 and 5 only. Either way the cost is O(n log n) and the result
 * agrees with numpy's to rounding (not to the bit: the order of the sums differs), which
 * tests/test_native_road.py checks. All memory is allocated here, at build time; sbw_road_at
 * only reads the tables.
 */
#include "sbw_road.h"

#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "sbw_plant_constants.h"
#include "sbw_rng.h"

/* RoadParameters' declared ranges, as sbw_plant_constants.h (generated from the Python) has them */
typedef struct {
    const char *name;
    int has_low;
    double low;
    int low_open;
    int has_high;
    double high;
    int high_open;
    const char *allowed;
} RoadBound;

#define ROAD_BOUND_REAL(name, has_low, low, low_open, has_high, high, high_open, allowed)               \
    {#name, has_low, low, low_open, has_high, high, high_open, allowed},
#define ROAD_BOUND_INTEGER(name, has_low, low, low_open, has_high, high, high_open, allowed)
static const RoadBound ROAD_BOUNDS[] = {SBW_PARAMS_ROAD(ROAD_BOUND_REAL, ROAD_BOUND_INTEGER)};
#undef ROAD_BOUND_REAL
#undef ROAD_BOUND_INTEGER

#define SBW_PI 3.141592653589793 /* numpy.pi */
#define N0 0.1                   /* vehicle_models.road.N0, cycle/m */
#define MAX_POINTS 2000000L      /* vehicle_models.road._MAX_POINTS */
#define MIN_POINTS 16L
#define MAX_RADIX 31 /* larger prime factors go to Bluestein's algorithm */
#define MAX_FACTORS 64

/* vehicle_models.road.ISO8608_GD_N0: G_d(n0) of classes A..E (1..5), m^3 */
static const double GD_N0[6] = {0.0, 16e-6, 64e-6, 256e-6, 1024e-6, 4096e-6};

/* --- messages -------------------------------------------------------------------------- */

/* repr(v) of a Python float: the shortest digits that read back as v, in fixed notation for
 * decimal exponents -4 .. 15 (with ".0" when there is no fraction), else d.ddde+XX. */
static void py_repr(double v, char *buf, size_t size) {
    char tmp[40], digits[24];
    int p, nd = 0, exponent, i;
    size_t n = 0;
    const char *c;
    if (isnan(v)) { snprintf(buf, size, "nan"); return; }
    if (isinf(v)) { snprintf(buf, size, v > 0 ? "inf" : "-inf"); return; }
    if (v == 0.0) { snprintf(buf, size, signbit(v) ? "-0.0" : "0.0"); return; }
    for (p = 1; p < 17; p++) {
        snprintf(tmp, sizeof tmp, "%.*e", p - 1, v);
        if (strtod(tmp, NULL) == v) break; /* printed and read in the same locale */
    }
    if (p == 17) snprintf(tmp, sizeof tmp, "%.16e", v);
    for (c = tmp; *c && *c != 'e' && *c != 'E'; c++)
        if (*c >= '0' && *c <= '9') digits[nd++] = *c;
    exponent = atoi(c + 1);
    while (nd > 1 && digits[nd - 1] == '0') nd--;
    if (size < 32) { snprintf(buf, size, "?"); return; }
#define PUT(ch) (buf[n++] = (ch))
    if (v < 0) PUT('-');
    if (exponent < -4 || exponent >= 16) {
        PUT(digits[0]);
        if (nd > 1) {
            PUT('.');
            for (i = 1; i < nd; i++) PUT(digits[i]);
        }
        snprintf(buf + n, size - n, "e%c%02d", exponent < 0 ? '-' : '+', abs(exponent));
        return;
    }
    if (exponent < 0) {
        PUT('0');
        PUT('.');
        for (i = 0; i < -exponent - 1; i++) PUT('0');
        for (i = 0; i < nd; i++) PUT(digits[i]);
    } else {
        for (i = 0; i <= exponent; i++) PUT(i < nd ? digits[i] : '0');
        PUT('.');
        if (nd > exponent + 1)
            for (i = exponent + 1; i < nd; i++) PUT(digits[i]);
        else
            PUT('0');
    }
    buf[n] = '\0';
#undef PUT
}

/* ParameterError's message: parameter 'name' = value is invalid: allowed ... (value as text) */
static int refuse_text(char *why, size_t nwhy, const char *name, const char *value, const char *allowed) {
    if (why && nwhy) snprintf(why, nwhy, "parameter '%s' = %s is invalid: allowed %s", name, value, allowed);
    return -1;
}

static int refuse(char *why, size_t nwhy, const char *name, double value, const char *allowed) {
    char text[40];
    py_repr(value, text, sizeof text);
    return refuse_text(why, nwhy, name, text, allowed);
}

/* sbw_common.params.check_value for a float field with bounds lo, hi (the allowed text given) */
static int check_range(char *why, size_t nwhy, const char *name, double value, double lo, int lo_open,
                       double hi, const char *allowed) {
    char finite[80];
    if (!isfinite(value)) {
        snprintf(finite, sizeof finite, "a finite number in %s", allowed);
        return refuse(why, nwhy, name, value, finite);
    }
    if (value < lo || (lo_open && value == lo) || value > hi) return refuse(why, nwhy, name, value, allowed);
    return 0;
}

/* `value` of RoadParameters' Real field `name` in its declared range (each of those checked here
 * has both bounds and a closed upper one); 0, or -1 with the message */
static int check_road(char *why, size_t nwhy, const char *name, double value) {
    for (size_t i = 0; i < sizeof ROAD_BOUNDS / sizeof ROAD_BOUNDS[0]; i++) {
        const RoadBound *b = &ROAD_BOUNDS[i];
        if (strcmp(b->name, name) == 0 && b->has_low && b->has_high && !b->high_open)
            return check_range(why, nwhy, name, value, b->low, b->low_open, b->high, b->allowed);
    }
    return refuse(why, nwhy, name, value, "a declared road parameter (internal error)");
}

/* Python's round(x) of a non-negative finite x: to the nearest integer, halves to even */
static double round_half_even(double x) {
    double r = floor(x), d = x - r;
    if (d > 0.5 || (d == 0.5 && fmod(r, 2.0) != 0.0)) r += 1.0;
    return r;
}

/* --- the transform ----------------------------------------------------------------------- */

typedef struct {
    double re, im;
} cpx;

static cpx cmul(cpx a, cpx b) {
    cpx c;
    c.re = a.re * b.re - a.im * b.im;
    c.im = a.re * b.im + a.im * b.re;
    return c;
}

/* The unnormalized inverse DFT of length n in place, x[j] <- sum_k x[k] exp(+2 pi i j k / n),
 * with a work array of n entries */
typedef struct fft_plan {
    long n;
    int nf, factors[MAX_FACTORS];
    cpx *tw; /* exp(+2 pi i j / n), j < n */
    /* Bluestein (nf == 0): chirp[k] = exp(i pi k^2 / n) (k < n), the transform of the
     * conjugate chirp and a convolution array (length m), and the plan of length m */
    long m;
    cpx *chirp, *chirp_ft, *conv, *conv_work;
    struct fft_plan *sub;
} fft_plan;

static void plan_free(fft_plan *p) {
    if (!p) return;
    free(p->tw);
    free(p->chirp);
    free(p->chirp_ft);
    free(p->conv);
    free(p->conv_work);
    plan_free(p->sub);
    free(p);
}

/* the factors of n (4s first, then 2, 3, 5, 7, ...), 0 if one exceeds MAX_RADIX */
static int factorize(long n, int *factors) {
    int nf = 0;
    long p;
    while (n % 4 == 0) { factors[nf++] = 4; n /= 4; }
    for (p = 2; p <= MAX_RADIX && n > 1; p++)
        while (n % p == 0) { factors[nf++] = (int)p; n /= p; }
    return n == 1 ? nf : 0;
}

static long smooth_length(long at_least) { /* the least 2^a 3^b 5^c >= at_least */
    long best = 1, a, b, c;
    while (best < at_least) best *= 2;
    for (a = 1; a < 2 * at_least; a *= 2)
        for (b = a; b < 2 * at_least; b *= 3)
            for (c = b; c < 2 * at_least; c *= 5)
                if (c >= at_least && c < best) best = c;
    return best;
}

/* exp(i pi num / den) */
static cpx unit(double num, double den) {
    cpx c;
    double angle = SBW_PI * num / den;
    c.re = cos(angle);
    c.im = sin(angle);
    return c;
}

static void fft_run(const fft_plan *p, cpx *x, cpx *work);

static fft_plan *plan_new(long n) {
    fft_plan *p = calloc(1, sizeof *p);
    long j;
    if (!p) return NULL;
    p->n = n;
    p->nf = factorize(n, p->factors);
    if (p->nf > 0) {
        p->tw = malloc((size_t)n * sizeof *p->tw);
        if (!p->tw) { plan_free(p); return NULL; }
        /* exp(2 pi i j / n) and its conjugate exp(2 pi i (n - j) / n) */
        for (j = 0; 2 * j <= n; j++) {
            p->tw[j] = unit(2.0 * (double)j, (double)n);
            if (j > 0 && j < n - j) {
                p->tw[n - j].re = p->tw[j].re;
                p->tw[n - j].im = -p->tw[j].im;
            }
        }
        return p;
    }
    p->m = smooth_length(2 * n - 1);
    p->sub = plan_new(p->m);
    p->chirp = malloc((size_t)n * sizeof *p->chirp);
    p->chirp_ft = malloc((size_t)p->m * sizeof *p->chirp_ft);
    p->conv = malloc((size_t)p->m * sizeof *p->conv);
    p->conv_work = malloc((size_t)p->m * sizeof *p->conv_work);
    if (!p->sub || !p->chirp || !p->chirp_ft || !p->conv || !p->conv_work) { plan_free(p); return NULL; }
    for (j = 0; j < n; j++) {
        /* k^2 mod 2n exactly, so that the angle keeps its precision for large k */
        long long k2 = ((long long)j * (long long)j) % (2LL * n);
        p->chirp[j] = unit((double)k2, (double)n);
    }
    /* b[k] = conj(chirp[|k|]) on the circle of length m, and its transform */
    for (j = 0; j < p->m; j++) p->chirp_ft[j].re = p->chirp_ft[j].im = 0.0;
    for (j = 0; j < n; j++) {
        p->chirp_ft[j].re = p->chirp_ft[(p->m - j) % p->m].re = p->chirp[j].re;
        p->chirp_ft[j].im = p->chirp_ft[(p->m - j) % p->m].im = -p->chirp[j].im;
    }
    fft_run(p->sub, p->chirp_ft, p->conv_work);
    return p;
}

/* One Stockham pass (decimation in frequency, self-sorting) of radix r over the sub-problems of
 * length len = r mm: sub-problem q (q < s) is x[q + s t], t < len; with t = pp + j mm,
 * y[q + s (r pp + u)] = exp(2 pi i pp u / len) sum_j x[q + s (pp + j mm)] exp(2 pi i j u / r)
 * makes r s sub-problems of length mm, y[q + s u + (r s) pp] (Van Loan, Computational Frameworks
 * for the Fast Fourier Transform, 1992, ch. 1.7). */
static void pass(const fft_plan *p, const cpx *x, cpx *y, long s, long mm, int r) {
    long pp, q, len = mm * r, step = p->n / len, w_r = p->n / r;
    int j, u;
    cpx w[MAX_RADIX], a[MAX_RADIX];
    for (pp = 0; pp < mm; pp++) {
        for (u = 1; u < r; u++) w[u] = p->tw[pp * u * step];
        for (q = 0; q < s; q++) {
            const cpx *in = x + q + s * pp;
            cpx *out = y + q + s * r * pp;
            for (j = 0; j < r; j++) a[j] = in[s * mm * j];
            if (r == 2) {
                cpx d;
                out[0].re = a[0].re + a[1].re;
                out[0].im = a[0].im + a[1].im;
                d.re = a[0].re - a[1].re;
                d.im = a[0].im - a[1].im;
                out[s] = cmul(d, w[1]);
            } else if (r == 4) {
                /* exp(2 pi i / 4) = i */
                cpx b0, b1, b2, b3;
                double sre = a[0].re + a[2].re, sim = a[0].im + a[2].im;
                double dre = a[0].re - a[2].re, dim = a[0].im - a[2].im;
                double tre = a[1].re + a[3].re, tim = a[1].im + a[3].im;
                double ire = -(a[1].im - a[3].im), iim = a[1].re - a[3].re; /* i (a1 - a3) */
                b0.re = sre + tre;
                b0.im = sim + tim;
                b1.re = dre + ire;
                b1.im = dim + iim;
                b2.re = sre - tre;
                b2.im = sim - tim;
                b3.re = dre - ire;
                b3.im = dim - iim;
                out[0] = b0;
                out[s] = cmul(b1, w[1]);
                out[2 * s] = cmul(b2, w[2]);
                out[3 * s] = cmul(b3, w[3]);
            } else if (r == 3) {
                /* exp(2 pi i / 3) = -1/2 + i h */
                const double h = 0.86602540378443864676;
                cpx b1, b2;
                double sre = a[1].re + a[2].re, sim = a[1].im + a[2].im;
                double ire = -h * (a[1].im - a[2].im), iim = h * (a[1].re - a[2].re);
                double mre = a[0].re - 0.5 * sre, mim = a[0].im - 0.5 * sim;
                out[0].re = a[0].re + sre;
                out[0].im = a[0].im + sim;
                b1.re = mre + ire;
                b1.im = mim + iim;
                b2.re = mre - ire;
                b2.im = mim - iim;
                out[s] = cmul(b1, w[1]);
                out[2 * s] = cmul(b2, w[2]);
            } else if (r == 5) {
                /* exp(2 pi i / 5) = c1 + i s1, exp(4 pi i / 5) = c2 + i s2 */
                const double c1 = 0.30901699437494742410, s1 = 0.95105651629515357212;
                const double c2 = -0.80901699437494742410, s2 = 0.58778525229247312917;
                cpx b;
                double a1re = a[1].re + a[4].re, a1im = a[1].im + a[4].im;
                double b1re = a[1].re - a[4].re, b1im = a[1].im - a[4].im;
                double a2re = a[2].re + a[3].re, a2im = a[2].im + a[3].im;
                double b2re = a[2].re - a[3].re, b2im = a[2].im - a[3].im;
                double u1re = a[0].re + c1 * a1re + c2 * a2re, u1im = a[0].im + c1 * a1im + c2 * a2im;
                double u2re = a[0].re + c2 * a1re + c1 * a2re, u2im = a[0].im + c2 * a1im + c1 * a2im;
                /* i (s1 b1 + s2 b2) and i (s2 b1 - s1 b2) */
                double v1re = -(s1 * b1im + s2 * b2im), v1im = s1 * b1re + s2 * b2re;
                double v2re = -(s2 * b1im - s1 * b2im), v2im = s2 * b1re - s1 * b2re;
                out[0].re = a[0].re + a1re + a2re;
                out[0].im = a[0].im + a1im + a2im;
                b.re = u1re + v1re;
                b.im = u1im + v1im;
                out[s] = cmul(b, w[1]);
                b.re = u2re + v2re;
                b.im = u2im + v2im;
                out[2 * s] = cmul(b, w[2]);
                b.re = u2re - v2re;
                b.im = u2im - v2im;
                out[3 * s] = cmul(b, w[3]);
                b.re = u1re - v1re;
                b.im = u1im - v1im;
                out[4 * s] = cmul(b, w[4]);
            } else {
                for (u = 0; u < r; u++) {
                    cpx sum = a[0];
                    for (j = 1; j < r; j++) {
                        cpx term = cmul(a[j], p->tw[(long)((j * u) % r) * w_r]);
                        sum.re += term.re;
                        sum.im += term.im;
                    }
                    out[u * s] = u == 0 ? sum : cmul(sum, w[u]);
                }
            }
        }
    }
}

static void mixed_radix(const fft_plan *p, cpx *x, cpx *work) {
    cpx *from = x, *to = work, *swap;
    long s = 1, len = p->n;
    int f;
    for (f = 0; f < p->nf; f++) {
        int r = p->factors[f];
        pass(p, from, to, s, len / r, r);
        s *= r;
        len /= r;
        swap = from;
        from = to;
        to = swap;
    }
    if (from != x) memcpy(x, from, (size_t)p->n * sizeof *x);
}

/* Bluestein: j k = (j^2 + k^2 - (j - k)^2) / 2, so x[j] <- chirp[j] sum_k a[k] conj(chirp[j - k])
 * with a[k] = x[k] chirp[k]: a cyclic convolution of length m, by transforms of length m (the
 * forward transform as the conjugate of the inverse one of the conjugate) */
static void bluestein(const fft_plan *p, cpx *x) {
    long j, n = p->n, m = p->m;
    double scale = 1.0 / (double)m;
    cpx *a = p->conv;
    for (j = 0; j < n; j++) a[j] = cmul(x[j], p->chirp[j]);
    for (j = n; j < m; j++) a[j].re = a[j].im = 0.0;
    fft_run(p->sub, a, p->conv_work);
    for (j = 0; j < m; j++) {
        cpx c = cmul(a[j], p->chirp_ft[j]);
        a[j].re = c.re;
        a[j].im = -c.im;
    }
    fft_run(p->sub, a, p->conv_work);
    for (j = 0; j < n; j++) {
        cpx c;
        c.re = a[j].re * scale;
        c.im = -a[j].im * scale;
        x[j] = cmul(c, p->chirp[j]);
    }
}

static void fft_run(const fft_plan *p, cpx *x, cpx *work) {
    if (p->nf > 0)
        mixed_radix(p, x, work);
    else
        bluestein(p, x);
}

/* --- the road ---------------------------------------------------------------------------- */

static void clear(sbw_road *road) {
    road->flat = 1;
    road->n_points = 0;
    road->spacing = 0.0;
    road->inv_dx = 0.0;
    road->zl = road->zr = road->sl = road->sr = NULL;
}

void sbw_road_free(sbw_road *road) {
    if (!road) return;
    free(road->zl); /* one block holds the four tables */
    clear(road);
}

/* RoadParameters' and RoadProfile's checks, in their order (mu and the bank angle are not
 * parameters of the road's tables); 0 and *points set, or -1 with the message */
static int check_parameters(int road_class, double road_length, double road_spacing, double n_min,
                            double n_max, double coherence_decay, double track_width, long *points,
                            char *why, size_t nwhy) {
    char allowed[80], text[40];
    double ratio;
    if (road_class < 0 || road_class > 5) {
        snprintf(text, sizeof text, "%d", road_class);
        return refuse_text(why, nwhy, "road_class", text, "one of 0, 1, 2, 3, 4, 5");
    }
    if (check_road(why, nwhy, "road_length", road_length)) return -1;
    if (check_road(why, nwhy, "road_spacing", road_spacing)) return -1;
    if (check_road(why, nwhy, "n_min", n_min)) return -1;
    if (check_road(why, nwhy, "n_max", n_max)) return -1;
    if (check_road(why, nwhy, "coherence_decay", coherence_decay)) return -1;
    ratio = road_length / road_spacing;
    ratio = ratio <= (double)MAX_POINTS + 1.0 ? round_half_even(ratio) : ratio;
    if (!(ratio >= (double)MIN_POINTS && ratio <= (double)MAX_POINTS)) {
        snprintf(allowed, sizeof allowed, "road_length / road_spacing in [%ld, %ld]", MIN_POINTS, MAX_POINTS);
        return refuse(why, nwhy, "road_spacing", road_spacing, allowed);
    }
    if (n_max <= n_min) {
        py_repr(n_min, text, sizeof text);
        snprintf(allowed, sizeof allowed, "(n_min = %s, 100.0] 1/m", text);
        return refuse(why, nwhy, "n_max", n_max, allowed);
    }
    if (!(0.0 < track_width && track_width <= 10.0)) return refuse(why, nwhy, "track_width", track_width, "(0, 10] m");
    *points = (long)ratio;
    return 0;
}

/* The spectrum whose transform holds a left and a right sum of harmonics: bin k carries
 * (left_k + i right_k) / 2 and bin n - k its Hermitian partner (conj(left_k) + i conj(right_k)) / 2,
 * so that the transform's real part is sum_k Re(left_k e^{2 pi i k j / n}), which is
 * irfft(0.5 n left), and its imaginary part the same of right. */
static void put_pair(cpx *spectrum, long n, long k, cpx left, cpx right) {
    spectrum[k].re = 0.5 * (left.re - right.im);
    spectrum[k].im = 0.5 * (left.im + right.re);
    spectrum[n - k].re = 0.5 * (left.re + right.im);
    spectrum[n - k].im = 0.5 * (-left.im + right.re);
}

/* _generate's spectra left = A e^{i phi} and right = A (c e^{i phi} + sqrt(1 - c^2) e^{i psi}) of
 * the elevation (slope = 0), or the same times the derivative 2 pi i n_k (slope = 1) */
static void fill_spectrum(cpx *spectrum, long n, const double *phi, const double *psi, int road_class,
                          double length, double n_min, double n_max, double coherence_decay,
                          double track_width, int slope) {
    long k, half = n / 2;
    double nyquist = 0.5 * (double)n / length;
    for (k = 0; k < n; k++) spectrum[k].re = spectrum[k].im = 0.0;
    for (k = 1; k < half; k++) {
        double nk = (double)k / length, amp, coh, mix;
        cpx left, right;
        if (!(nk >= n_min && nk <= n_max && nk < nyquist)) continue;
        amp = sqrt(2.0 * (GD_N0[road_class] * pow(nk / N0, -2.0)) / length);
        coh = exp(-coherence_decay * nk * track_width);
        mix = sqrt(1.0 - coh * coh);
        left.re = amp * cos(phi[k]);
        left.im = amp * sin(phi[k]);
        right.re = amp * (coh * cos(phi[k]) + mix * cos(psi[k]));
        right.im = amp * (coh * sin(phi[k]) + mix * sin(psi[k]));
        if (slope) {
            cpx d;
            d.re = 0.0;
            d.im = 2.0 * SBW_PI * nk;
            left = cmul(d, left);
            right = cmul(d, right);
        }
        put_pair(spectrum, n, k, left, right);
    }
}

int sbw_road_build(sbw_road *road, int road_class, uint64_t road_seed, double road_length,
                   double road_spacing, double n_min, double n_max, double coherence_decay,
                   double track_width, char *why, size_t nwhy) {
    long n, k, bins;
    double *phi = NULL, *psi = NULL, *block = NULL, *tables[4];
    cpx *spectrum = NULL, *work = NULL;
    fft_plan *plan = NULL;
    sbw_rng rng;
    int status = -1, slope;

    clear(road);
    if (why && nwhy) why[0] = '\0';
    if (check_parameters(road_class, road_length, road_spacing, n_min, n_max, coherence_decay, track_width,
                         &n, why, nwhy))
        return -1;
    road->n_points = n;
    road->spacing = road_length / (double)n;
    road->inv_dx = 1.0 / road->spacing;
    if (road_class == 0) return 0; /* flat: no tables */

    bins = n / 2 + 1;
    phi = malloc((size_t)bins * sizeof *phi);
    psi = malloc((size_t)bins * sizeof *psi);
    spectrum = malloc((size_t)n * sizeof *spectrum);
    work = malloc((size_t)n * sizeof *work);
    block = malloc(4 * (size_t)(n + 1) * sizeof *block);
    plan = plan_new(n);
    if (!phi || !psi || !spectrum || !work || !block || !plan) {
        if (why && nwhy) snprintf(why, nwhy, "out of memory for a road of %ld points", n);
        goto done;
    }

    /* every harmonic's phases, so that the band limits do not shift the random stream */
    sbw_rng_seed(&rng, road_seed);
    sbw_rng_fill_uniform(&rng, 0.0, 2.0 * SBW_PI, phi, (size_t)bins);
    sbw_rng_fill_uniform(&rng, 0.0, 2.0 * SBW_PI, psi, (size_t)bins);
    for (k = 0; k < 4; k++) tables[k] = block + k * (n + 1);
    for (slope = 0; slope < 2; slope++) {
        double *left = tables[2 * slope], *right = tables[2 * slope + 1];
        fill_spectrum(spectrum, n, phi, psi, road_class, road_length, n_min, n_max, coherence_decay,
                      track_width, slope);
        fft_run(plan, spectrum, work);
        for (k = 0; k < n; k++) {
            left[k] = spectrum[k].re;
            right[k] = spectrum[k].im;
        }
        /* the periodic extra entry: the last repeats the first */
        left[n] = left[0];
        right[n] = right[0];
    }
    road->zl = tables[0];
    road->zr = tables[1];
    road->sl = tables[2];
    road->sr = tables[3];
    road->flat = 0;
    block = NULL; /* now the road's */
    status = 0;

done:
    free(phi);
    free(psi);
    free(spectrum);
    free(work);
    free(block);
    plan_free(plan);
    return status;
}

/* RoadProfile.elevation_and_slope: linear interpolation in the periodic tables. Python's
 * floor and its non-negative modulo (fmod is exact, and keeps a huge x in range); a
 * non-finite x, which Python refuses, gives NaN. */
void sbw_road_at(const sbw_road *road, double x, double *zl, double *zr, double *sl, double *sr) {
    double s, i_f, f, a, b, c, d;
    long i, j;
    if (road->flat) {
        *zl = *zr = *sl = *sr = 0.0;
        return;
    }
    s = x * road->inv_dx;
    if (!isfinite(s)) {
        *zl = *zr = *sl = *sr = NAN;
        return;
    }
    i_f = floor(s);
    f = s - i_f;
    i_f = fmod(i_f, (double)road->n_points);
    if (i_f < 0) i_f += (double)road->n_points;
    i = (long)i_f;
    j = i + 1;
    a = road->zl[i];
    b = road->zr[i];
    c = road->sl[i];
    d = road->sr[i];
    *zl = a + f * (road->zl[j] - a);
    *zr = b + f * (road->zr[j] - b);
    *sl = c + f * (road->sl[j] - c);
    *sr = d + f * (road->sr[j] - d);
}
