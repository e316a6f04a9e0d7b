/* Track geometry and friction zones: see vehicle_track.h. */
#include "vehicle_track.h"

#include <math.h>
#include <stddef.h>

#define VT_PI 3.14159265358979323846

static double wrap_pi(double a)
{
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
    return hypot(cx - x0, cy - y0);
}

int vtrack_project(const vtrack *t, double px, double py, double *s_out, double *d_out)
{
    double best = INFINITY, best_s = 0.0, best_d = 0.0;
    int best_i = 0, i;
    for (i = 0; i < t->n; i++) {
        const double c = t->cpsi[i], sn = t->spsi[i];
        const double rx = px - t->x[i], ry = py - t->y[i];
        const double k = t->curv[i], L = t->len[i];
        double u, dist, d;
        if (fabs(k) < 1e-12) {
            const double along = rx * c + ry * sn;
            d = -rx * sn + ry * c;
            u = along < 0.0 ? 0.0 : (along > L ? L : along);
            dist = hypot(along - u, d);
        } else {
            /* centre of the arc to the left (k > 0) or right (k < 0) of the start */
            const double R = 1.0 / fabs(k);
            const double side = (k > 0.0) ? 1.0 : -1.0;
            const double ax = -side * (-sn) * R, ay = -side * c * R; /* start point minus centre */
            const double wx = rx + ax, wy = ry + ay;                  /* point minus centre */
            const double phi = atan2(ax * wy - ay * wx, ax * wx + ay * wy) * side; /* swept angle */
            const double r = hypot(wx, wy);
            const double sweep = L / R;
            double ph = phi;
            if (ph < 0.0 && ph < -(2.0 * VT_PI - sweep) * 0.5) ph += 2.0 * VT_PI;
            if (ph < 0.0) ph = 0.0;
            if (ph > sweep) ph = sweep;
            u = ph * R;
            d = side * (R - r); /* left of the centreline is positive */
            if (ph == phi) dist = fabs(R - r);
            else {
                /* distance to the clamped end point C + Rot(side ph) (A - C) */
                const double th = side * ph, ct = cos(th), st = sin(th);
                const double qx = ax * ct - ay * st, qy = ax * st + ay * ct;
                dist = hypot(wx - qx, wy - qy);
            }
        }
        if (dist < best) {
            best = dist;
            best_i = i;
            best_s = t->s[i] + u;
            best_d = d;
        }
    }
    if (best_s >= t->total) best_s -= t->total;
    *s_out = best_s;
    *d_out = best_d;
    return best_i;
}

static double ramp(double v) { return v < 0.0 ? 0.0 : (v > 1.0 ? 1.0 : v); }

static double wrap_len(double v, double total)
{
    if (total <= 0.0) return v;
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
        if (k > 0 && z->s0[k] < z->s1[k - 1] && z->s1[k - 1] > z->s0[k - 1])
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
