/* Closed-form drag integrals along a straight pole (used by the pendulum and cart-pole models).
 *
 * Along the pole, at distance s from its pivot, the normal relative air speed is linear in s:
 * v(s) = a - b s. Quadratic drag per unit length is q |v| v with q = 0.5 rho Cd d. This header
 * integrates f(v) = |v| v exactly, splitting [0, L] where v changes sign:
 *     m0 = integral_0^L f(a - b s) ds        (net normal force / q)
 *     m1 = integral_0^L s f(a - b s) ds      (moment about the pivot / q)
 * See docs/plant_models.md for the derivation. */
#ifndef DRAG_INTEGRALS_H
#define DRAG_INTEGRALS_H

static inline double drag_p0(double a, double b, double s) { return s * (a * a - a * b * s + b * b * s * s / 3.0); }
static inline double drag_p1(double a, double b, double s)
{
    return s * s * (a * a / 2.0 - 2.0 * a * b * s / 3.0 + b * b * s * s / 4.0);
}

static inline void drag_moments(double a, double b, double L, double *m0, double *m1)
{
    double cuts[3];
    int n = 0, i;
    cuts[n++] = 0.0;
    if (b != 0.0) {
        double s0 = a / b;
        if (s0 > 0.0 && s0 < L) cuts[n++] = s0;
    }
    cuts[n++] = L;
    *m0 = 0.0;
    *m1 = 0.0;
    for (i = 0; i + 1 < n; ++i) {
        double s1 = cuts[i], s2 = cuts[i + 1];
        double vmid = a - b * 0.5 * (s1 + s2);
        double sign = vmid > 0.0 ? 1.0 : (vmid < 0.0 ? -1.0 : 0.0);
        *m0 += sign * (drag_p0(a, b, s2) - drag_p0(a, b, s1));
        *m1 += sign * (drag_p1(a, b, s2) - drag_p1(a, b, s1));
    }
}

#endif
