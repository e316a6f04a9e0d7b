/* Track centreline made of straights and constant-radius arcs, projection of a point to arc
 * length and lateral offset, and the friction-zone table by arc length with linear blends.
 * Plain C99, no allocation: callers own every array. */
#ifndef VEHICLE_TRACK_H
#define VEHICLE_TRACK_H

/* Segment i starts at pose (x[i], y[i], psi[i]) and arc length s[i]; length len[i] > 0,
 * curvature curv[i] (1/m, left positive, 0 = straight). */
typedef struct {
    int n;
    const double *len, *curv;
    const double *x, *y, *psi, *s;
    const double *cpsi, *spsi; /* cos and sin of psi, precomputed */
    double total; /* centreline length */
} vtrack;

/* Fills the segment start poses from the first pose (x0, y0, psi0); returns the closure gap,
 * the distance between the end of the last segment and the start [m], and in *heading_gap
 * the heading mismatch wrapped to (-pi, pi]. */
double vtrack_prepare(int n, const double *len, const double *curv, double x0, double y0, double psi0,
                      double *x, double *y, double *psi, double *s, double *cpsi, double *spsi,
                      double *total, double *heading_gap);

/* Nearest centreline point of (px, py): arc length *s in [0, total), signed lateral offset *d
 * (left positive). Returns the segment index. `hint` (or -1) is a segment tried first, e.g.
 * a neighbouring point's: it only changes the speed (and which of two exactly equidistant
 * segments wins). */
int vtrack_project(const vtrack *t, double px, double py, int hint, double *s, double *d);

/* Friction zones: zone k covers arc length [s0[k], s1[k]] (s1 < s0 wraps past the start) with
 * friction mu[k]; elsewhere mu_default. Each boundary is a linear ramp of width `blend`
 * centred on it, so adjacent zones blend linearly into one another. */
typedef struct {
    int n;
    const double *s0, *s1, *mu;
    double mu_default, blend, total;
} vzones;

double vzones_mu(const vzones *z, double s);

/* Checks a zone table; returns NULL or a static message naming the problem, with *bad set to
 * the offending zone index. */
const char *vzones_check(const vzones *z, int *bad);

#endif
