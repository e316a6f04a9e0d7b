/* The controller's own random numbers: xoshiro256** seeded through splitmix64, and standard
 * normals by Box-Muller. Two forms of the normals:
 *
 * - tc_rng_normal: one double at a time with libm's log, sin and cos (the float64 path, a
 *   verification path, draws these);
 * - tc_rng_normals_f32: a row of floats, pairs (r cos, r sin) of one (u1, u2) each, with log and
 *   sin / cos as polynomials in plain IEEE operations (no libm, no fused multiply-add), so the
 *   scalar loop and its AVX-512 twin give the same bits and the noise is the same on every
 *   machine and kernel. The float32 SMPPI draws these: libm's scalar log and sincos were about
 *   6 % of a vehicle command.
 *
 * Accuracy of the polynomials (far below the float32 rounding of the result): log(m) on
 * [sqrt(1/2), sqrt(2)] by its atanh series in s = (m - 1) / (m + 1) up to s^13 (remainder below
 * 5e-13); sin and cos of a in [-pi/8, pi/8] by Taylor series up to a^11 and a^10 (remainders
 * below 2e-15 and 3e-14), turned into the angle 2 pi u2 by the sine and cosine of the octant's
 * centre (q + 1/2) pi / 4 (the octant and a from 8 u2 exactly: u2 is a multiple of 2^-53). */
#include <math.h>
#include <string.h>

#include "tc_internal.h"

#if defined(__x86_64__) && defined(__GNUC__)
#include <immintrin.h>
#define TC_HAVE_AVX512_NOISE 1
#else
#define TC_HAVE_AVX512_NOISE 0
#endif

static uint64_t splitmix64(uint64_t *x)
{
    uint64_t z = (*x += 0x9e3779b97f4a7c15ull);
    z = (z ^ (z >> 30)) * 0xbf58476d1ce4e5b9ull;
    z = (z ^ (z >> 27)) * 0x94d049bb133111ebull;
    return z ^ (z >> 31);
}

void tc_rng_seed(TcRng *rng, uint64_t seed)
{
    int i;
    for (i = 0; i < 4; ++i)
        rng->s[i] = splitmix64(&seed);
    rng->has_spare = 0;
    rng->spare = 0.0;
}

static uint64_t rotl(uint64_t x, int k)
{
    return (x << k) | (x >> (64 - k));
}

uint64_t tc_rng_next(TcRng *r)
{
    uint64_t result = rotl(r->s[1] * 5, 7) * 9, t = r->s[1] << 17;
    r->s[2] ^= r->s[0];
    r->s[3] ^= r->s[1];
    r->s[1] ^= r->s[2];
    r->s[0] ^= r->s[3];
    r->s[2] ^= t;
    r->s[3] = rotl(r->s[3], 45);
    return result;
}

double tc_rng_normal(TcRng *rng)
{
    double u1, u2, rad;
    if (rng->has_spare) {
        rng->has_spare = 0;
        return rng->spare;
    }
    do
        u1 = (double)(tc_rng_next(rng) >> 11) * 0x1.0p-53;
    while (u1 <= 0.0);
    u2 = (double)(tc_rng_next(rng) >> 11) * 0x1.0p-53;
    rad = sqrt(-2.0 * log(u1));
    rng->spare = rad * sin(2.0 * TC_PI * u2);
    rng->has_spare = 1;
    return rad * cos(2.0 * TC_PI * u2);
}

/* ---- Box-Muller in plain IEEE operations ------------------------------------------------------ */

#define BM_SQRT2 0x1.6a09e667f3bcdp+0
#define BM_LN2_HI 0x1.62e42feep-1 /* ln 2 = hi + lo, hi's low bits zero: e * hi is exact */
#define BM_LN2_LO 0x1.a39ef35793c76p-33
#define BM_PI_4 0x1.921fb54442d18p-1
#define BM_S8 0x1.87de2a6aea963p-2 /* sin(pi / 8) */
#define BM_C8 0x1.d906bcf328d46p-1 /* cos(pi / 8) */

/* sin and cos of the octant centres (q + 1/2) pi / 4, q = 0..7 */
static const double bm_sin_q[8] = {BM_S8, BM_C8, BM_C8, BM_S8, -BM_S8, -BM_C8, -BM_C8, -BM_S8};
static const double bm_cos_q[8] = {BM_C8, BM_S8, -BM_S8, -BM_C8, -BM_C8, -BM_S8, BM_S8, BM_C8};

/* u1 in (0, 1], u2 in [0, 1) -> sqrt(-2 ln u1) (cos, sin)(2 pi u2). Every operation below is
 * mirrored, in the same order, by box_muller_avx512. */
static void box_muller(double u1, double u2, double *c, double *s)
{
    uint64_t bits;
    double e, m, f, t, t2, p, ln, rad, v, qf, a, a2, sa, ca, sq, cq;
    int q;
    memcpy(&bits, &u1, sizeof bits);
    e = (double)((int)((bits >> 52) & 0x7FFu) - 1023); /* u1 >= 2^-53: a normal number */
    bits = (bits & 0x000FFFFFFFFFFFFFull) | 0x3FF0000000000000ull;
    memcpy(&m, &bits, sizeof m); /* u1 = m 2^e, m in [1, 2) */
    if (m > BM_SQRT2) {
        m = m * 0.5;
        e = e + 1.0;
    }
    f = m - 1.0;
    t = f / (2.0 + f);
    t2 = t * t;
    p = 2.0 / 13;
    p = p * t2 + 2.0 / 11;
    p = p * t2 + 2.0 / 9;
    p = p * t2 + 2.0 / 7;
    p = p * t2 + 2.0 / 5;
    p = p * t2 + 2.0 / 3;
    ln = e * BM_LN2_HI + (e * BM_LN2_LO + (2.0 * t + t * t2 * p));
    rad = sqrt(-2.0 * ln);
    v = u2 * 8.0;
    qf = floor(v);
    q = (int)qf;
    a = (v - qf - 0.5) * BM_PI_4;
    a2 = a * a;
    sa = 1.0 / 39916800;
    sa = -1.0 / 362880 + a2 * sa;
    sa = 1.0 / 5040 + a2 * sa;
    sa = -1.0 / 120 + a2 * sa;
    sa = 1.0 / 6 + a2 * sa;
    sa = a - a * a2 * sa;
    ca = 1.0 / 3628800;
    ca = -1.0 / 40320 + a2 * ca;
    ca = 1.0 / 720 + a2 * ca;
    ca = -1.0 / 24 + a2 * ca;
    ca = (1.0 - 0.5 * a2) - a2 * a2 * ca;
    sq = bm_sin_q[q];
    cq = bm_cos_q[q];
    *c = rad * (cq * ca - sq * sa);
    *s = rad * (sq * ca + cq * sa);
}

#if TC_HAVE_AVX512_NOISE
/* box_muller on eight lanes: getexp / getmant give the scalar code's e and m exactly */
__attribute__((target("avx512f"))) static void box_muller_avx512(const double *u1s, const double *u2s, double *cs,
                                                                double *ss, int count)
{
    const __m512d one = _mm512_set1_pd(1.0), two = _mm512_set1_pd(2.0), half = _mm512_set1_pd(0.5);
    const __m512d sin_q = _mm512_loadu_pd(bm_sin_q), cos_q = _mm512_loadu_pd(bm_cos_q);
    int i;
    for (i = 0; i < count; i += 8) {
        const __m512d u1 = _mm512_loadu_pd(u1s + i), u2 = _mm512_loadu_pd(u2s + i);
        __m512d e = _mm512_getexp_pd(u1), m = _mm512_getmant_pd(u1, _MM_MANT_NORM_1_2, _MM_MANT_SIGN_zero);
        const __mmask8 big = _mm512_cmp_pd_mask(m, _mm512_set1_pd(BM_SQRT2), _CMP_GT_OQ);
        __m512d f, t, t2, p, ln, rad, v, qf, a, a2, sa, ca, sq, cq;
        __m512i q;
        m = _mm512_mask_mul_pd(m, big, m, half);
        e = _mm512_mask_add_pd(e, big, e, one);
        f = _mm512_sub_pd(m, one);
        t = _mm512_div_pd(f, _mm512_add_pd(two, f));
        t2 = _mm512_mul_pd(t, t);
        p = _mm512_set1_pd(2.0 / 13);
        p = _mm512_add_pd(_mm512_mul_pd(p, t2), _mm512_set1_pd(2.0 / 11));
        p = _mm512_add_pd(_mm512_mul_pd(p, t2), _mm512_set1_pd(2.0 / 9));
        p = _mm512_add_pd(_mm512_mul_pd(p, t2), _mm512_set1_pd(2.0 / 7));
        p = _mm512_add_pd(_mm512_mul_pd(p, t2), _mm512_set1_pd(2.0 / 5));
        p = _mm512_add_pd(_mm512_mul_pd(p, t2), _mm512_set1_pd(2.0 / 3));
        ln = _mm512_add_pd(_mm512_mul_pd(e, _mm512_set1_pd(BM_LN2_HI)),
                           _mm512_add_pd(_mm512_mul_pd(e, _mm512_set1_pd(BM_LN2_LO)),
                                         _mm512_add_pd(_mm512_mul_pd(two, t), _mm512_mul_pd(_mm512_mul_pd(t, t2), p))));
        rad = _mm512_sqrt_pd(_mm512_mul_pd(_mm512_set1_pd(-2.0), ln));
        v = _mm512_mul_pd(u2, _mm512_set1_pd(8.0));
        qf = _mm512_roundscale_pd(v, _MM_FROUND_TO_NEG_INF | _MM_FROUND_NO_EXC);
        q = _mm512_cvtepi32_epi64(_mm512_cvttpd_epi32(qf));
        a = _mm512_mul_pd(_mm512_sub_pd(_mm512_sub_pd(v, qf), half), _mm512_set1_pd(BM_PI_4));
        a2 = _mm512_mul_pd(a, a);
        sa = _mm512_set1_pd(1.0 / 39916800);
        sa = _mm512_add_pd(_mm512_set1_pd(-1.0 / 362880), _mm512_mul_pd(a2, sa));
        sa = _mm512_add_pd(_mm512_set1_pd(1.0 / 5040), _mm512_mul_pd(a2, sa));
        sa = _mm512_add_pd(_mm512_set1_pd(-1.0 / 120), _mm512_mul_pd(a2, sa));
        sa = _mm512_add_pd(_mm512_set1_pd(1.0 / 6), _mm512_mul_pd(a2, sa));
        sa = _mm512_sub_pd(a, _mm512_mul_pd(_mm512_mul_pd(a, a2), sa));
        ca = _mm512_set1_pd(1.0 / 3628800);
        ca = _mm512_add_pd(_mm512_set1_pd(-1.0 / 40320), _mm512_mul_pd(a2, ca));
        ca = _mm512_add_pd(_mm512_set1_pd(1.0 / 720), _mm512_mul_pd(a2, ca));
        ca = _mm512_add_pd(_mm512_set1_pd(-1.0 / 24), _mm512_mul_pd(a2, ca));
        ca = _mm512_sub_pd(_mm512_sub_pd(one, _mm512_mul_pd(half, a2)), _mm512_mul_pd(_mm512_mul_pd(a2, a2), ca));
        sq = _mm512_permutexvar_pd(q, sin_q);
        cq = _mm512_permutexvar_pd(q, cos_q);
        _mm512_storeu_pd(cs + i, _mm512_mul_pd(rad, _mm512_sub_pd(_mm512_mul_pd(cq, ca), _mm512_mul_pd(sq, sa))));
        _mm512_storeu_pd(ss + i, _mm512_mul_pd(rad, _mm512_add_pd(_mm512_mul_pd(sq, ca), _mm512_mul_pd(cq, sa))));
    }
}
#endif

#define BM_BATCH 64 /* pairs per batch: a multiple of the eight lanes */

void tc_rng_normals_f32(TcRng *rng, float *z, size_t n, int wide)
{
    double u1[BM_BATCH], u2[BM_BATCH], c[BM_BATCH], s[BM_BATCH];
    size_t done = 0;
    int i;
#if TC_HAVE_AVX512_NOISE
    wide = wide && __builtin_cpu_supports("avx512f");
#else
    wide = 0;
#endif
    while (done < n) {
        const size_t left = n - done;
        const int pairs = left >= 2 * BM_BATCH ? BM_BATCH : (int)((left + 1) / 2);
        for (i = 0; i < pairs; ++i) {
            u1[i] = (double)((tc_rng_next(rng) >> 11) + 1) * 0x1.0p-53; /* (0, 1] */
            u2[i] = (double)(tc_rng_next(rng) >> 11) * 0x1.0p-53;       /* [0, 1) */
        }
#if TC_HAVE_AVX512_NOISE
        if (wide) {
            const int lanes = (pairs + 7) & ~7;
            for (i = pairs; i < lanes; ++i) u1[i] = 1.0, u2[i] = 0.0; /* lanes past the row's end */
            box_muller_avx512(u1, u2, c, s, lanes);
        } else
#endif
            for (i = 0; i < pairs; ++i) box_muller(u1[i], u2[i], c + i, s + i);
        for (i = 0; i < pairs; ++i) {
            z[done + 2 * (size_t)i] = (float)c[i];
            if (2 * (size_t)i + 1 < left)
                z[done + 2 * (size_t)i + 1] = (float)s[i];
        }
        done += left < 2 * (size_t)pairs ? left : 2 * (size_t)pairs;
    }
}

void tc_normals_f32(uint64_t seed, float *out, size_t n, int wide)
{
    TcRng rng;
    if (out == NULL) return;
    tc_rng_seed(&rng, seed);
    tc_rng_normals_f32(&rng, out, n, wide);
}
