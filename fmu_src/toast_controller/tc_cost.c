/* SMPPI's running costs (toast_controller/costs.py) in float32, op by op as torch evaluates them;
 * angles wrapped as angles.wrap_angle does on a tensor: pi - remainder(pi - a, 2 pi). */
#include <math.h>
#include <stdlib.h>
#include <string.h>

#include "tc_internal.h"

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

void tc_cost_rows(const TcCostConfig *cost, const TcCostMap *map, int horizon, int t, int K, int S,
                  const float *x, float *q)
{
    const double *p = cost->params;
    int k;
    (void)horizon;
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
        const float v_ref = (float)p[0], tw = (float)p[1], sw = (float)p[2], slw = (float)p[3];
        const float scale = (float)p[4], slip_limit = (float)p[6], slip_pen = (float)p[7];
        const float crash_thr = (float)p[8], crash_pen = (float)p[9], outside = (float)p[10];
        const float disc = p[5] != 1.0 ? powf((float)p[5], (float)t) : 1.0f;
        for (k = 0; k < K; ++k) {
            const float *xk = x + (size_t)k * (size_t)S;
            float vx = xk[0], vy = xk[1];
            float m = bilinear(map, outside, xk[3], xk[4]);
            float track = m * scale, sigma, slip, crash, speed;
            if (p[5] != 1.0)
                track = track * disc;
            sigma = -atan2f(vy, fabsf(vx));
            slip = sigma * sigma + slip_pen * (fabsf(sigma) > slip_limit ? 1.0f : 0.0f);
            crash = crash_pen * (m >= crash_thr ? 1.0f : 0.0f);
            speed = (vx - v_ref) * (vx - v_ref);
            q[k] = tw * track + sw * speed + slw * slip + crash;
        }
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
