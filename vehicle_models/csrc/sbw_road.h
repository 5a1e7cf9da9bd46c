/*
 * The ISO 8608 road of vehicle_models.road in C: the same seeded harmonics, the same tables.
 *
 * sbw_road_build draws the phases as vehicle_models.road._generate does (two blocks of
 * numpy uniform draws on [0, 2 pi) from default_rng(road_seed), sbw_rng.h), builds the
 * one-sided spectra and evaluates them by an inverse real FFT (the same sum as numpy.fft.irfft;
 * the two agree to rounding, tests/test_native_road.py). The tables have n_points + 1 entries,
 * the last repeating the first, as RoadProfile.tables() returns them.
 */
#ifndef SBW_ROAD_H
#define SBW_ROAD_H

#include <stddef.h>
#include <stdint.h>

typedef struct {
    int flat;         /* road_class 0: no tables, elevation and slope zero */
    long n_points;    /* round(road_length / road_spacing) */
    double spacing;   /* road_length / n_points, m */
    double inv_dx;    /* 1 / spacing, 1/m */
    double *zl, *zr;  /* elevation of the left and right track, m (n_points + 1) */
    double *sl, *sr;  /* slope dz/dx of the left and right track (n_points + 1) */
} sbw_road;

/* Build the road of RoadProfile(RoadParameters(...), track_width): 0, or -1 with the reason in
 * `why` (a parameter out of its range, or out of memory). Allocates; *road is then owned by the
 * caller and released with sbw_road_free. The parameters are those of RoadParameters. */
int sbw_road_build(sbw_road *road, int road_class, uint64_t road_seed, double road_length,
                   double road_spacing, double n_min, double n_max, double coherence_decay,
                   double track_width, char *why, size_t nwhy);
void sbw_road_free(sbw_road *road);

/* RoadProfile.elevation_and_slope(x): left and right elevation (m) and slope; NaN for a
 * non-finite x (which Python refuses) */
void sbw_road_at(const sbw_road *road, double x, double *zl, double *zr, double *sl, double *sr);

#endif /* SBW_ROAD_H */
