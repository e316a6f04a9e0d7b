/* Calls twelve libm functions through both symbol versions, the GLIBC_2.2.5 one that
 * fmu_src/common/glibc_compat.h binds the FMUs to and the default one a plain build binds, and
 * counts the arguments where the results differ in any bit (tests/test_fmu_portability.py;
 * fmu_src/README.md "Portable binaries"). Arguments: uniform over each function's interesting
 * range, overflow and underflow included, and random bit patterns (NaN, Inf, subnormals), from a
 * fixed xorshift seed. Usage: libm_versions [n]; prints one line "<function> <differing>" each. */
#include <math.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#define OLD1(fn, T) T fn##_old(T); __asm__(".symver " #fn "_old," #fn "@GLIBC_2.2.5");
#define OLD2(fn, T) T fn##_old(T, T); __asm__(".symver " #fn "_old," #fn "@GLIBC_2.2.5");
OLD1(exp, double) OLD1(exp2, double) OLD1(log, double) OLD1(log2, double) OLD2(pow, double)
OLD2(fmod, double) OLD1(expf, float) OLD1(exp2f, float) OLD1(logf, float) OLD1(log2f, float)
OLD2(powf, float) OLD2(fmodf, float)

typedef struct { uint64_t s; } Rng;
static uint64_t next(Rng *r) { r->s ^= r->s << 13; r->s ^= r->s >> 7; r->s ^= r->s << 17; return r->s; }
static double uniform(Rng *r, double lo, double hi) { return lo + (hi - lo) * (double)(next(r) >> 11) / 9007199254740992.0; }
static double bits(Rng *r) { uint64_t b = next(r); double d; memcpy(&d, &b, sizeof d); return d; }
static int differ(double a, double b) { return memcmp(&a, &b, sizeof a) != 0 && !(isnan(a) && isnan(b)); }
static int differf(float a, float b) { return memcmp(&a, &b, sizeof a) != 0 && !(isnan(a) && isnan(b)); }

int main(int argc, char **argv)
{
    static const char *names[12] = {"exp", "exp2", "log", "log2", "pow", "fmod",
                                    "expf", "exp2f", "logf", "log2f", "powf", "fmodf"};
    long n = argc > 1 ? atol(argv[1]) : 1000000, i, d[12] = {0};
    Rng r = {0x9E3779B97F4A7C15ull};
    int k;
    for (i = 0; i < n; ++i) {
        const double x = (i & 1) ? uniform(&r, -750.0, 750.0) : bits(&r);
        const double y = uniform(&r, -50.0, 50.0);
        const double p = (i & 2) ? uniform(&r, 0.0, 1e3) : fabs(bits(&r));
        const float xf = (float)uniform(&r, -110.0, 110.0), pf = (float)p, yf = (float)y;
        d[0] += differ(exp(x), exp_old(x));
        d[1] += differ(exp2(x), exp2_old(x));
        d[2] += differ(log(p), log_old(p));
        d[3] += differ(log2(p), log2_old(p));
        d[4] += differ(pow(p, y), pow_old(p, y));
        d[5] += differ(fmod(x, y), fmod_old(x, y));
        d[6] += differf(expf(xf), expf_old(xf));
        d[7] += differf(exp2f(xf), exp2f_old(xf));
        d[8] += differf(logf(pf), logf_old(pf));
        d[9] += differf(log2f(pf), log2f_old(pf));
        d[10] += differf(powf(pf, yf), powf_old(pf, yf));
        d[11] += differf(fmodf(xf, yf), fmodf_old(xf, yf));
    }
    for (k = 0; k < 12; ++k) printf("%s %ld\n", names[k], d[k]);
    return 0;
}
