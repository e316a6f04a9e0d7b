/* SMPPI's running costs (toast_controller/costs.py) in float32, op by op as torch evaluates them;
 * angles wrapped as angles.wrap_angle does on a tensor: pi - remainder(pi - a, 2 pi). */
#include <math.h>
#include <stdlib.h>
#include <string.h>

#include "tc_internal.h"

#if defined(__x86_64__) && defined(__GNUC__)
#include <immintrin.h>
#define TC_HAVE_AVX512_COST 1
#else
#define TC_HAVE_AVX512_COST 0
#endif

static const float PI_F = 3.14159265358979323846f;
static const float TWO_PI_F = 6.28318530717958647692f;

/* torch.remainder on float32: fmod, moved into the divisor's sign */
static float remainder_f32(float a, float b)
{
    float r = fmodf(a, b);
    if (r != 0.0f && ((b < 0.0f) != (r < 0.0f)))
        r += b;
    return r;
}

static float wrap_f32(float a)
{
    return PI_F - remainder_f32(PI_F - a, TWO_PI_F);
}

static float bilinear(const TcCostMap *map, float outside, float px, float py)
{
    const int rows = map->rows, cols = map->cols;
    const float ppm = (float)map->pixels_per_meter;
    float fx = (px - (float)map->x_min) * ppm - 0.5f;
    float fy = (py - (float)map->y_min) * ppm - 0.5f;
    int inside = fx >= -0.5f && fx <= (float)cols - 0.5f && fy >= -0.5f && fy <= (float)rows - 0.5f;
    float j0, i0, wx, wy, m00, m01, m10, m11;
    int i, j;
    if (!inside)
        return outside; /* also NaN positions: every comparison is false */
    fx = fminf(fmaxf(fx, 0.0f), (float)cols - 1.0f);
    fy = fminf(fmaxf(fy, 0.0f), (float)rows - 1.0f);
    j0 = fminf(floorf(fx), (float)(cols - 2));
    i0 = fminf(floorf(fy), (float)(rows - 2));
    wx = fx - j0;
    wy = fy - i0;
    j = (int)j0;
    i = (int)i0;
    m00 = map->cost[(size_t)i * (size_t)cols + (size_t)j];
    m01 = map->cost[(size_t)i * (size_t)cols + (size_t)j + 1];
    m10 = map->cost[(size_t)(i + 1) * (size_t)cols + (size_t)j];
    m11 = map->cost[(size_t)(i + 1) * (size_t)cols + (size_t)j + 1];
    return (m00 * (1.0f - wx) + m01 * wx) * (1.0f - wy) + (m10 * (1.0f - wx) + m11 * wx) * wy;
}

/* atan2(y, x) for x >= 0 (the slip angle's |vx|) in float32 operations that vectorise op by op
 * (vehicle_costs_avx512 mirrors them): t = min / max of |y| and x in [0, 1]; above tan(pi / 8)
 * reduced to (t - 1) / (t + 1) plus pi / 4; atan of |z| <= tan(pi / 8) by z + z^3 P(z^2) with
 * P the cubic of Cephes' atanf; pi / 2 minus that where |y| > x; y's sign. Within 3 float32 ulps
 * of atan2, within 1 for 99.8 % of angles (tests/test_native_cost.py); atan2(+-0, 0) = +-0, NaN in -> NaN, both infinite -> pi / 4
 * as libm gives them. */
#define ATAN_TAN_PI_8 0.414213562f
#define ATAN_PI_4 0.785398163f
#define ATAN_PI_2 1.57079633f
#define ATAN_P3 8.05374449538e-2f
#define ATAN_P2 -1.38776856032e-1f
#define ATAN_P1 1.99777106478e-1f
#define ATAN_P0 -3.33329491539e-1f

static float atan2_nonneg_x(float y, float x)
{
    const float a = fabsf(y);
    const int swap = a > x;
    const float num = swap ? x : a, den = swap ? a : x;
    const float t = den == 0.0f ? 0.0f : num == den ? 1.0f : num / den;
    const int big = t > ATAN_TAN_PI_8;
    const float z = big ? (t - 1.0f) / (t + 1.0f) : t, z2 = z * z;
    float p = ATAN_P3 * z2 + ATAN_P2, r;
    p = p * z2 + ATAN_P1;
    p = p * z2 + ATAN_P0;
    r = p * z2 * z + z;
    r = big ? r + ATAN_PI_4 : r;
    r = swap ? ATAN_PI_2 - r : r;
    r = copysignf(r, y);
    return y != y || x != x ? y + x : r;
}

/* The vehicle's parameters as floats, once per call */
typedef struct {
    float v_ref, tw, sw, slw, scale, slip_limit, slip_pen, crash_thr, crash_pen, outside, disc;
    int discounted;
} VehicleCost;

static VehicleCost vehicle_cost(const double *p, int t)
{
    VehicleCost v;
    v.v_ref = (float)p[0], v.tw = (float)p[1], v.sw = (float)p[2], v.slw = (float)p[3], v.scale = (float)p[4];
    v.slip_limit = (float)p[6], v.slip_pen = (float)p[7], v.crash_thr = (float)p[8], v.crash_pen = (float)p[9];
    v.outside = (float)p[10];
    v.discounted = p[5] != 1.0;
    v.disc = v.discounted ? powf((float)p[5], (float)t) : 1.0f;
    return v;
}

static float vehicle_row(const VehicleCost *v, const TcCostMap *map, const float *xk)
{
    const float vx = xk[0], vy = xk[1];
    const float m = bilinear(map, v->outside, xk[3], xk[4]);
    float track = m * v->scale, sigma, slip, crash, speed;
    if (v->discounted)
        track = track * v->disc;
    sigma = -atan2_nonneg_x(vy, fabsf(vx));
    slip = sigma * sigma + v->slip_pen * (fabsf(sigma) > v->slip_limit ? 1.0f : 0.0f);
    crash = v->crash_pen * (m >= v->crash_thr ? 1.0f : 0.0f);
    speed = (vx - v->v_ref) * (vx - v->v_ref);
    return v->tw * track + v->sw * speed + v->slw * slip + crash;
}

#if TC_HAVE_AVX512_COST
/* vehicle_row on 16 rows at a time, every operation the scalar one's (the same bits): the rows'
 * vx, vy, px, py and the map's four cells gathered (the cells only for the rows inside the map);
 * the rows past the last multiple of 16 by vehicle_row. Needs K S and the map's cell count below
 * 2^31 (int32 indices). Returns the rows done. */
__attribute__((target("avx512f"))) static int vehicle_costs_avx512(const VehicleCost *v, const TcCostMap *map, int K,
                                                                  int S, const float *x, float *q)
{
    const __m512 zero = _mm512_setzero_ps(), one = _mm512_set1_ps(1.0f), half = _mm512_set1_ps(0.5f);
    const __m512 ppm = _mm512_set1_ps((float)map->pixels_per_meter);
    const __m512 x_min = _mm512_set1_ps((float)map->x_min), y_min = _mm512_set1_ps((float)map->y_min);
    const __m512 cols_hi = _mm512_set1_ps((float)map->cols - 0.5f), rows_hi = _mm512_set1_ps((float)map->rows - 0.5f);
    const __m512 cols_1 = _mm512_set1_ps((float)map->cols - 1.0f), rows_1 = _mm512_set1_ps((float)map->rows - 1.0f);
    const __m512 cols_2 = _mm512_set1_ps((float)(map->cols - 2)), rows_2 = _mm512_set1_ps((float)(map->rows - 2));
    const __m512i cols = _mm512_set1_epi32(map->cols);
    const __m512i lane = _mm512_mullo_epi32(_mm512_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15),
                                            _mm512_set1_epi32(S));
    const __m512i abs_mask = _mm512_set1_epi32(0x7FFFFFFF), sign_mask = _mm512_set1_epi32((int)0x80000000u);
    int k;
    for (k = 0; k + 16 <= K; k += 16) {
        const float *xk = x + (size_t)k * (size_t)S;
        const __m512 vx = _mm512_i32gather_ps(lane, xk, 4), vy = _mm512_i32gather_ps(lane, xk + 1, 4);
        const __m512 px = _mm512_i32gather_ps(lane, xk + 3, 4), py = _mm512_i32gather_ps(lane, xk + 4, 4);
        __m512 fx = _mm512_sub_ps(_mm512_mul_ps(_mm512_sub_ps(px, x_min), ppm), half);
        __m512 fy = _mm512_sub_ps(_mm512_mul_ps(_mm512_sub_ps(py, y_min), ppm), half);
        const __mmask16 inside = _mm512_cmp_ps_mask(fx, _mm512_set1_ps(-0.5f), _CMP_GE_OQ) &
                                 _mm512_cmp_ps_mask(fx, cols_hi, _CMP_LE_OQ) &
                                 _mm512_cmp_ps_mask(fy, _mm512_set1_ps(-0.5f), _CMP_GE_OQ) &
                                 _mm512_cmp_ps_mask(fy, rows_hi, _CMP_LE_OQ);
        __m512 j0, i0, wx, wy, m00, m01, m10, m11, m, track, ax, a, num, den, t, z, z2, p, r, sigma, slip, crash, speed;
        __mmask16 swap, big;
        __m512i idx;
        fx = _mm512_min_ps(_mm512_max_ps(fx, zero), cols_1);
        fy = _mm512_min_ps(_mm512_max_ps(fy, zero), rows_1);
        j0 = _mm512_min_ps(_mm512_roundscale_ps(fx, _MM_FROUND_TO_NEG_INF | _MM_FROUND_NO_EXC), cols_2);
        i0 = _mm512_min_ps(_mm512_roundscale_ps(fy, _MM_FROUND_TO_NEG_INF | _MM_FROUND_NO_EXC), rows_2);
        wx = _mm512_sub_ps(fx, j0);
        wy = _mm512_sub_ps(fy, i0);
        idx = _mm512_add_epi32(_mm512_mullo_epi32(_mm512_cvttps_epi32(i0), cols), _mm512_cvttps_epi32(j0));
        m00 = _mm512_mask_i32gather_ps(zero, inside, idx, map->cost, 4);
        m01 = _mm512_mask_i32gather_ps(zero, inside, idx, map->cost + 1, 4);
        m10 = _mm512_mask_i32gather_ps(zero, inside, idx, map->cost + map->cols, 4);
        m11 = _mm512_mask_i32gather_ps(zero, inside, idx, map->cost + map->cols + 1, 4);
        m = _mm512_add_ps(_mm512_mul_ps(_mm512_add_ps(_mm512_mul_ps(m00, _mm512_sub_ps(one, wx)), _mm512_mul_ps(m01, wx)),
                                        _mm512_sub_ps(one, wy)),
                          _mm512_mul_ps(_mm512_add_ps(_mm512_mul_ps(m10, _mm512_sub_ps(one, wx)), _mm512_mul_ps(m11, wx)),
                                        wy));
        m = _mm512_mask_blend_ps(inside, _mm512_set1_ps(v->outside), m);
        track = _mm512_mul_ps(m, _mm512_set1_ps(v->scale));
        if (v->discounted)
            track = _mm512_mul_ps(track, _mm512_set1_ps(v->disc));
        /* atan2_nonneg_x(vy, |vx|) */
        ax = _mm512_castsi512_ps(_mm512_and_si512(_mm512_castps_si512(vx), abs_mask));
        a = _mm512_castsi512_ps(_mm512_and_si512(_mm512_castps_si512(vy), abs_mask));
        swap = _mm512_cmp_ps_mask(a, ax, _CMP_GT_OQ);
        num = _mm512_mask_blend_ps(swap, a, ax);
        den = _mm512_mask_blend_ps(swap, ax, a);
        t = _mm512_div_ps(num, den);
        t = _mm512_mask_blend_ps(_mm512_cmp_ps_mask(num, den, _CMP_EQ_OQ), t, one);
        t = _mm512_mask_blend_ps(_mm512_cmp_ps_mask(den, zero, _CMP_EQ_OQ), t, zero);
        big = _mm512_cmp_ps_mask(t, _mm512_set1_ps(ATAN_TAN_PI_8), _CMP_GT_OQ);
        z = _mm512_mask_blend_ps(big, t, _mm512_div_ps(_mm512_sub_ps(t, one), _mm512_add_ps(t, one)));
        z2 = _mm512_mul_ps(z, z);
        p = _mm512_add_ps(_mm512_mul_ps(_mm512_set1_ps(ATAN_P3), z2), _mm512_set1_ps(ATAN_P2));
        p = _mm512_add_ps(_mm512_mul_ps(p, z2), _mm512_set1_ps(ATAN_P1));
        p = _mm512_add_ps(_mm512_mul_ps(p, z2), _mm512_set1_ps(ATAN_P0));
        r = _mm512_add_ps(_mm512_mul_ps(_mm512_mul_ps(p, z2), z), z);
        r = _mm512_mask_blend_ps(big, r, _mm512_add_ps(r, _mm512_set1_ps(ATAN_PI_4)));
        r = _mm512_mask_blend_ps(swap, r, _mm512_sub_ps(_mm512_set1_ps(ATAN_PI_2), r));
        r = _mm512_castsi512_ps(_mm512_ternarylogic_epi32(_mm512_castps_si512(r), _mm512_castps_si512(vy), sign_mask,
                                                          0xD8)); /* copysign: r's bits, vy's sign */
        r = _mm512_mask_blend_ps(_mm512_cmp_ps_mask(vy, ax, _CMP_UNORD_Q), r, _mm512_add_ps(vy, ax));
        sigma = _mm512_castsi512_ps(_mm512_xor_si512(_mm512_castps_si512(r), sign_mask));
        slip = _mm512_add_ps(_mm512_mul_ps(sigma, sigma),
                             _mm512_mul_ps(_mm512_set1_ps(v->slip_pen),
                                           _mm512_mask_blend_ps(_mm512_cmp_ps_mask(_mm512_castsi512_ps(_mm512_and_si512(
                                                                                      _mm512_castps_si512(sigma), abs_mask)),
                                                                                  _mm512_set1_ps(v->slip_limit), _CMP_GT_OQ),
                                                                zero, one)));
        crash = _mm512_mul_ps(_mm512_set1_ps(v->crash_pen),
                              _mm512_mask_blend_ps(_mm512_cmp_ps_mask(m, _mm512_set1_ps(v->crash_thr), _CMP_GE_OQ), zero, one));
        speed = _mm512_mul_ps(_mm512_sub_ps(vx, _mm512_set1_ps(v->v_ref)), _mm512_sub_ps(vx, _mm512_set1_ps(v->v_ref)));
        _mm512_storeu_ps(q + k, _mm512_add_ps(_mm512_add_ps(_mm512_add_ps(_mm512_mul_ps(_mm512_set1_ps(v->tw), track),
                                                                          _mm512_mul_ps(_mm512_set1_ps(v->sw), speed)),
                                                            _mm512_mul_ps(_mm512_set1_ps(v->slw), slip)),
                                              crash));
    }
    return k;
}
#endif

void tc_cost_rows(const TcCostConfig *cost, const TcCostMap *map, int t, int K, int S, const float *x, float *q,
                  int wide)
{
    const double *p = cost->params;
    int k;
#if !TC_HAVE_AVX512_COST
    (void)wide;
#endif
    if (cost->kind == TC_COST_PENDULUM) {
        const float target = cost->target_down ? PI_F : 0.0f, wt = (float)p[0], wd = (float)p[1];
        for (k = 0; k < K; ++k) {
            const float *xk = x + (size_t)k * (size_t)S;
            float e = wrap_f32(xk[0] - target);
            q[k] = e * e * wt + wd * xk[1] * xk[1];
        }
    } else if (cost->kind == TC_COST_CARTPOLE) {
        const float target = cost->target_down ? PI_F : 0.0f;
        const float wx = (float)p[0], wv = (float)p[1], wt = (float)p[2], wr = (float)p[3];
        for (k = 0; k < K; ++k) {
            const float *xk = x + (size_t)k * (size_t)S;
            float e = wrap_f32(xk[2] - target);
            float c = e * e * wt;
            c = c + wx * xk[0] * xk[0];
            c = c + wv * xk[1] * xk[1];
            q[k] = c + wr * xk[3] * xk[3];
        }
    } else {
        const VehicleCost v = vehicle_cost(p, t);
        k = 0;
#if TC_HAVE_AVX512_COST
        if (wide && (size_t)K * (size_t)S < ((size_t)1 << 31) &&
            (size_t)map->rows * (size_t)map->cols < ((size_t)1 << 31) - (size_t)map->cols - 1 &&
            __builtin_cpu_supports("avx512f"))
            k = vehicle_costs_avx512(&v, map, K, S, x, q);
#endif
        for (; k < K; ++k)
            q[k] = vehicle_row(&v, map, x + (size_t)k * (size_t)S);
    }
}

/* ---- float64 (the SMPPI float64 path, tc_smppi_f64.c): the same costs in double, as torch
 * evaluates them on float64 tensors (the map's cells are float32 in the record file and in the
 * track's own grid: widened exactly) */

static double remainder_f64(double a, double b)
{
    double r = fmod(a, b);
    if (r != 0.0 && ((b < 0.0) != (r < 0.0)))
        r += b;
    return r;
}

static double wrap_cost_f64(double a)
{
    return TC_PI - remainder_f64(TC_PI - a, 2.0 * TC_PI);
}

static double bilinear_f64(const TcCostMap *map, double outside, double px, double py)
{
    const int rows = map->rows, cols = map->cols;
    const double ppm = map->pixels_per_meter;
    double fx = (px - map->x_min) * ppm - 0.5;
    double fy = (py - map->y_min) * ppm - 0.5;
    int inside = fx >= -0.5 && fx <= (double)cols - 0.5 && fy >= -0.5 && fy <= (double)rows - 0.5;
    double j0, i0, wx, wy, m00, m01, m10, m11;
    int i, j;
    if (!inside)
        return outside;
    fx = fmin(fmax(fx, 0.0), (double)cols - 1.0);
    fy = fmin(fmax(fy, 0.0), (double)rows - 1.0);
    j0 = fmin(floor(fx), (double)(cols - 2));
    i0 = fmin(floor(fy), (double)(rows - 2));
    wx = fx - j0;
    wy = fy - i0;
    j = (int)j0;
    i = (int)i0;
    m00 = map->cost[(size_t)i * (size_t)cols + (size_t)j];
    m01 = map->cost[(size_t)i * (size_t)cols + (size_t)j + 1];
    m10 = map->cost[(size_t)(i + 1) * (size_t)cols + (size_t)j];
    m11 = map->cost[(size_t)(i + 1) * (size_t)cols + (size_t)j + 1];
    return (m00 * (1.0 - wx) + m01 * wx) * (1.0 - wy) + (m10 * (1.0 - wx) + m11 * wx) * wy;
}

void tc_cost_rows_f64(const TcCostConfig *cost, const TcCostMap *map, int t, int K, int S, const double *x,
                      double *q)
{
    const double *p = cost->params;
    int k;
    if (cost->kind == TC_COST_PENDULUM) {
        const double target = cost->target_down ? TC_PI : 0.0;
        for (k = 0; k < K; ++k) {
            const double *xk = x + (size_t)k * (size_t)S;
            const double e = wrap_cost_f64(xk[0] - target);
            q[k] = e * e * p[0] + p[1] * xk[1] * xk[1];
        }
    } else if (cost->kind == TC_COST_CARTPOLE) {
        const double target = cost->target_down ? TC_PI : 0.0;
        for (k = 0; k < K; ++k) {
            const double *xk = x + (size_t)k * (size_t)S;
            const double e = wrap_cost_f64(xk[2] - target);
            double c = e * e * p[2];
            c = c + p[0] * xk[0] * xk[0];
            c = c + p[1] * xk[1] * xk[1];
            q[k] = c + p[3] * xk[3] * xk[3];
        }
    } else {
        const double disc = p[5] != 1.0 ? pow(p[5], (double)t) : 1.0;
        for (k = 0; k < K; ++k) {
            const double *xk = x + (size_t)k * (size_t)S;
            const double vx = xk[0], vy = xk[1], m = bilinear_f64(map, p[10], xk[3], xk[4]);
            double track = m * p[4], sigma, slip, crash, speed;
            if (p[5] != 1.0)
                track = track * disc;
            sigma = -atan2(vy, fabs(vx));
            slip = sigma * sigma + p[7] * (fabs(sigma) > p[6] ? 1.0 : 0.0);
            crash = p[9] * (m >= p[8] ? 1.0 : 0.0);
            speed = (vx - p[0]) * (vx - p[0]);
            q[k] = p[1] * track + p[2] * speed + p[3] * slip + crash;
        }
    }
}

int tc_cost_check(const TcCostConfig *cost, const TcCostMap *map, int n, char *err, size_t err_len)
{
    static const int n_params[3] = {2, 4, 11};
    static const char *names[3] = {"pendulum", "cartpole", "vehicle"};
    static const int min_states[3] = {2, 4, 6};
    int i;
    if (cost->kind < TC_COST_PENDULUM || cost->kind > TC_COST_VEHICLE) {
        tc_errorf(err, err_len, "cost.kind = %d, expected 0 (pendulum), 1 (cartpole) or 2 (vehicle)", cost->kind);
        return -1;
    }
    if (n < min_states[cost->kind]) {
        tc_errorf(err, err_len, "the %s cost needs %d states, the model has %d", names[cost->kind],
                  min_states[cost->kind], n);
        return -1;
    }
    if (cost->target_down != 0 && cost->target_down != 1) {
        tc_errorf(err, err_len, "cost.target_down = %d, expected 0 (up) or 1 (down)", cost->target_down);
        return -1;
    }
    for (i = 0; i < n_params[cost->kind]; ++i)
        if (!isfinite(cost->params[i]) || cost->params[i] < 0) {
            tc_errorf(err, err_len, "cost.params[%d] = %g must be finite and >= 0", i, cost->params[i]);
            return -1;
        }
    if (cost->kind == TC_COST_VEHICLE) {
        if (!(cost->params[5] > 0 && cost->params[5] <= 1)) {
            tc_errorf(err, err_len, "vehicle cost discount = %g must be in (0, 1]", cost->params[5]);
            return -1;
        }
        if (map == NULL) {
            tc_errorf(err, err_len, "the vehicle cost needs a cost map");
            return -1;
        }
    }
    return 0;
}

void tc_cost_map_free(TcCostMap *map)
{
    if (map == NULL)
        return;
    free(map->cost);
    free(map);
}

TcCostMap *tc_cost_map_load(const char *path, char *err, size_t err_len)
{
    TcRecordFile f;
    TcCostMap *map;
    const TcRecord *r;
    int32_t shape[2];
    double v;
    char msg[TC_ERR_LEN];
    size_t i, cells;
    if (tc_records_read(path, &f, err, err_len) != 0)
        return NULL;
    map = calloc(1, sizeof *map);
    if (map == NULL) {
        tc_records_free(&f);
        tc_errorf(err, err_len, "out of memory");
        return NULL;
    }
    if ((r = tc_records_find(&f, "shape", TC_REC_INT32, 2, msg, sizeof msg)) == NULL)
        goto fail;
    tc_record_int32(r, shape);
    if (shape[0] < 2 || shape[1] < 2 || shape[0] > 100000 || shape[1] > 100000) {
        snprintf(msg, sizeof msg, "shape %d x %d: at least 2 x 2, at most 100000 per side", shape[0], shape[1]);
        goto fail;
    }
    map->rows = shape[0];
    map->cols = shape[1];
    cells = (size_t)map->rows * (size_t)map->cols;
    if ((r = tc_records_find(&f, "cost", TC_REC_FLOAT32, (uint32_t)cells, msg, sizeof msg)) == NULL)
        goto fail;
    map->cost = malloc(cells * sizeof(float));
    if (map->cost == NULL) {
        snprintf(msg, sizeof msg, "out of memory");
        goto fail;
    }
    tc_record_float32(r, map->cost);
    for (i = 0; i < cells; ++i)
        if (!isfinite(map->cost[i])) {
            snprintf(msg, sizeof msg, "cost[%zu] is not finite", i);
            goto fail;
        }
    {
        const char *names[3] = {"x_min", "y_min", "pixels_per_meter"};
        double *dst[3];
        int k;
        dst[0] = &map->x_min;
        dst[1] = &map->y_min;
        dst[2] = &map->pixels_per_meter;
        for (k = 0; k < 3; ++k) {
            if ((r = tc_records_find(&f, names[k], TC_REC_FLOAT64, 1, msg, sizeof msg)) == NULL)
                goto fail;
            tc_record_float64(r, &v);
            if (!isfinite(v) || (k == 2 && !(v > 0))) {
                snprintf(msg, sizeof msg, "%s = %g is not %s", names[k], v, k == 2 ? "positive" : "finite");
                goto fail;
            }
            *dst[k] = v;
        }
    }
    tc_records_free(&f);
    return map;
fail:
    tc_errorf(err, err_len, "%s: %s", path, msg);
    tc_records_free(&f);
    tc_cost_map_free(map);
    return NULL;
}

int tc_cost_eval_f32(const TcCostConfig *cost, const TcCostMap *map, int t, int K, int S, const float *x, float *q,
                     int wide)
{
    if (cost == NULL || K < 0 || S < 1 || (K > 0 && (x == NULL || q == NULL)) ||
        cost->kind < TC_COST_PENDULUM || cost->kind > TC_COST_VEHICLE || (cost->kind == TC_COST_VEHICLE && map == NULL) ||
        (cost->kind == TC_COST_VEHICLE && S < 5) || (cost->kind != TC_COST_VEHICLE && S < 4 - 2 * (cost->kind == TC_COST_PENDULUM)))
        return -1;
    tc_cost_rows(cost, map, t, K, S, x, q, wide);
    return 0;
}
