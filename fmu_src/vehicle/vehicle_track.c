/* Track geometry and friction zones: see vehicle_track.h. */
#include "vehicle_track.h"

#include <math.h>
#include <stddef.h>

#define VT_PI 3.14159265358979323846

/* sqrt(x^2 + y^2) without hypot's overflow care (track coordinates are small) */
static double vt_norm(double x, double y) { return sqrt(x * x + y * y); }

static double wrap_pi(double a)
{
    /* the loops below take |a| / 2 pi turns and never end for an infinite or huge a (a track of
     * 1e300 m): reduce such values first (NaN passes through the loops untouched) */
    if (!(fabs(a) <= 64.0 * VT_PI)) a = fmod(a, 2.0 * VT_PI);
    while (a > VT_PI) a -= 2.0 * VT_PI;
    while (a <= -VT_PI) a += 2.0 * VT_PI;
    return a;
}

static void segment_end(double len, double curv, double x, double y, double psi,
                        double *xe, double *ye, double *psie)
{
    if (fabs(curv) < 1e-12) {
        *xe = x + len * cos(psi);
        *ye = y + len * sin(psi);
        *psie = psi;
    } else {
        const double dpsi = len * curv;
        *xe = x + (sin(psi + dpsi) - sin(psi)) / curv;
        *ye = y - (cos(psi + dpsi) - cos(psi)) / curv;
        *psie = psi + dpsi;
    }
}

double vtrack_prepare(int n, const double *len, const double *curv, double x0, double y0, double psi0,
                      double *x, double *y, double *psi, double *s, double *cpsi, double *spsi,
                      double *total, double *heading_gap)
{
    double cx = x0, cy = y0, cp = psi0, cs = 0.0;
    int i;
    for (i = 0; i < n; i++) {
        x[i] = cx; y[i] = cy; psi[i] = cp; s[i] = cs;
        cpsi[i] = cos(cp); spsi[i] = sin(cp);
        segment_end(len[i], curv[i], cx, cy, cp, &cx, &cy, &cp);
        cs += len[i];
    }
    *total = cs;
    *heading_gap = wrap_pi(cp - psi0);
    return vt_norm(cx - x0, cy - y0);
}

/* Distance from (px, py) to segment i if it can beat `best` (else INFINITY), with the lateral
 * offset. A lower bound (perpendicular distance for a straight, distance to the full circle for
 * an arc) is checked first; arcs use cross products for the sector test, so the search needs no
 * trigonometry. *u_out (arc length along the segment) is set for straights only; arcs leave it
 * to segment_arc_length, called for the winner. */
static double segment_distance(const vtrack *t, int i, double px, double py, double best,
                               double *u_out, double *d_out)
{
    const double c = t->cpsi[i], sn = t->spsi[i];
    const double rx = px - t->x[i], ry = py - t->y[i];
    const double k = t->curv[i], L = t->len[i];
    if (fabs(k) < 1e-12) {
        const double along = rx * c + ry * sn;
        const double d = -rx * sn + ry * c;
        double u;
        if (fabs(d) >= best) return INFINITY;
        u = along < 0.0 ? 0.0 : (along > L ? L : along);
        *u_out = u;
        *d_out = d;
        return (u == along) ? fabs(d) : vt_norm(along - u, d);
    } else {
        const double R = 1.0 / fabs(k);
        const double side = (k > 0.0) ? 1.0 : -1.0;
        const double ax = side * sn * R, ay = -side * c * R; /* start point minus centre */
        const double wx = rx + ax, wy = ry + ay;             /* point minus centre */
        const double r = vt_norm(wx, wy);
        const double sweep = L / R;
        if (fabs(R - r) >= best) return INFINITY;
        *d_out = side * (R - r); /* left of the centreline is positive */
        if (sweep < VT_PI) {
            /* end point (the next segment's start) minus centre */
            const int nx = (i + 1 < t->n) ? i + 1 : 0;
            const double bx = t->x[nx] - t->x[i] + ax, by = t->y[nx] - t->y[i] + ay;
            const double c1 = (ax * wy - ay * wx) * side, c2 = (wx * by - wy * bx) * side;
            if (c1 >= 0.0 && c2 >= 0.0) return fabs(R - r);
            {
                const double da = vt_norm(wx - ax, wy - ay), db = vt_norm(wx - bx, wy - by);
                return da < db ? da : db;
            }
        }
        {
            /* long arcs: by angle */
            double phi = atan2(ax * wy - ay * wx, ax * wx + ay * wy) * side, ph = phi;
            if (ph < 0.0 && ph < -(2.0 * VT_PI - sweep) * 0.5) ph += 2.0 * VT_PI;
            if (ph < 0.0) ph = 0.0;
            if (ph > sweep) ph = sweep;
            if (ph == phi) return fabs(R - r);
            {
                const double th = side * ph, ct = cos(th), st = sin(th);
                const double qx = ax * ct - ay * st, qy = ax * st + ay * ct;
                return vt_norm(wx - qx, wy - qy);
            }
        }
    }
}

/* Arc length along arc segment i of the nearest point to (px, py). */
static double segment_arc_length(const vtrack *t, int i, double px, double py)
{
    const double c = t->cpsi[i], sn = t->spsi[i], k = t->curv[i];
    const double R = 1.0 / fabs(k);
    const double side = (k > 0.0) ? 1.0 : -1.0;
    const double ax = side * sn * R, ay = -side * c * R;
    const double wx = px - t->x[i] + ax, wy = py - t->y[i] + ay;
    const double sweep = t->len[i] / R;
    double ph = atan2(ax * wy - ay * wx, ax * wx + ay * wy) * side;
    if (ph < 0.0 && ph < -(2.0 * VT_PI - sweep) * 0.5) ph += 2.0 * VT_PI;
    if (ph < 0.0) ph = 0.0;
    if (ph > sweep) ph = sweep;
    return ph * R;
}

int vtrack_project(const vtrack *t, double px, double py, int hint, double *s_out, double *d_out)
{
    double best = INFINITY, best_u = 0.0, best_d = 0.0, best_s;
    int best_i = 0, j;
    for (j = -1; j < t->n; j++) {
        const int i = (j < 0) ? hint : j;
        double u = 0.0, d = 0.0, dist;
        if (i < 0 || i >= t->n || (j >= 0 && i == hint)) continue;
        dist = segment_distance(t, i, px, py, best, &u, &d);
        if (dist < best) {
            best = dist;
            best_i = i;
            best_u = u;
            best_d = d;
        }
    }
    if (t->n > 0 && fabs(t->curv[best_i]) >= 1e-12) best_u = segment_arc_length(t, best_i, px, py);
    best_s = t->s[best_i] + best_u;
    if (best_s >= t->total) best_s -= t->total;
    *s_out = best_s;
    *d_out = best_d;
    return best_i;
}

static double ramp(double v) { return v < 0.0 ? 0.0 : (v > 1.0 ? 1.0 : v); }

static double wrap_len(double v, double total)
{
    if (total <= 0.0) return v;
    if (v >= 0.0 && v < total) return v; /* the usual case: no division */
    v = fmod(v, total);
    return v < 0.0 ? v + total : v;
}

double vzones_mu(const vzones *z, double s)
{
    double mu = z->mu_default;
    int k;
    for (k = 0; k < z->n; k++) {
        const double lz = (z->s1[k] > z->s0[k]) ? z->s1[k] - z->s0[k] : z->s1[k] - z->s0[k] + z->total;
        /* position relative to the zone start, in [-blend, total - blend) */
        double sig = wrap_len(s - z->s0[k] + z->blend, z->total) - z->blend;
        double w;
        if (z->blend > 0.0)
            w = ramp(sig / z->blend + 0.5) * ramp((lz - sig) / z->blend + 0.5);
        else
            w = (sig >= 0.0 && sig < lz) ? 1.0 : 0.0;
        mu += w * (z->mu[k] - z->mu_default);
    }
    return mu;
}

const char *vzones_check(const vzones *z, int *bad)
{
    int k;
    *bad = -1;
    if (!(z->mu_default > 0.0)) return "mu_default must be > 0";
    if (!(z->blend >= 0.0)) return "zone_blend must be >= 0";
    for (k = 0; k < z->n; k++) {
        *bad = k;
        if (!(z->mu[k] > 0.0)) return "zone_mu must be > 0";
        if (!(z->s0[k] >= 0.0 && z->s0[k] <= z->total && z->s1[k] >= 0.0 && z->s1[k] <= z->total))
            return "zone_s_start / zone_s_end must lie in [0, track length]";
        if (z->s0[k] == z->s1[k]) return "zone has zero length";
        {
            const double lz = (z->s1[k] > z->s0[k]) ? z->s1[k] - z->s0[k] : z->s1[k] - z->s0[k] + z->total;
            if (lz < z->blend) return "zone is shorter than zone_blend";
        }
        if (k > 0 && z->s1[k - 1] < z->s0[k - 1]) { *bad = k - 1; return "only the last zone may wrap past the start line"; }
        if (k > 0 && z->s0[k] < z->s1[k - 1])
            return "zones must be sorted by zone_s_start and must not overlap";
        if (k > 0 && z->s0[k] < z->s0[k - 1])
            return "zones must be sorted by zone_s_start";
    }
    /* a zone that wraps past the start must be the last and end before the first begins */
    if (z->n > 1) {
        const int last = z->n - 1;
        if (z->s1[last] < z->s0[last] && z->s1[last] > z->s0[0]) { *bad = last; return "last zone wraps into the first"; }
    }
    *bad = -1;
    return NULL;
}
