/* SMPPI in float64 (tc_controller_set_precision(c, TC_PRECISION_FLOAT64)): tc_smppi.c's command
 * with every buffer in double, as toast_controller/smppi.py runs with dtype torch.float64
 * (ControllerConfig(dtype="float64")): the noise (the controller's generator's doubles, or what
 * torch drew in float64, tc_controller_inject_noise_f64), the clips, the float64 rollouts of
 * tc_model_f64.c, the running costs (tc_cost_rows_f64), the perturbation and smoothness terms,
 * the softmax weights and the update of U and A. The bounds, temperature and weights are used as
 * the doubles the config holds (torch takes them as Python floats), Sigma's Cholesky factor and
 * inverse in double.
 *
 * Why it exists: float32 C and float32 torch round differently (summation orders, tanh), and the
 * unstable 15-step rollouts amplify that to a few 1e-5 of the action; in float64 the same
 * algorithm agrees with torch to about 1e-12 (docs/controller.md, tests/test_native_controller.py).
 * The rows are split among the rollout threads in the chunks the float32 path uses; every row's
 * sums keep their order, so the actions do not depend on the thread count either. */
#include <float.h>
#include <math.h>
#include <stdlib.h>
#include <string.h>

#include "tc_internal.h"

void tc_smppi_free_f64(TcSmppi *s)
{
    if (s->f64 != NULL) {
        free(s->f64->eps);
        free(s->f64);
        s->f64 = NULL;
    }
}

static int alloc_f64(TcSmppi *s)
{
    const size_t K = (size_t)s->K, T = (size_t)s->T, m = (size_t)s->m, S = (size_t)s->S;
    const size_t total = 3 * T * m * K + T * K * S + 3 * K + 3 * T * m;
    TcSmppiF64 *f = calloc(1, sizeof *f);
    if (f == NULL)
        return -1;
    f->eps = calloc(total, sizeof(double));
    if (f->eps == NULL) {
        free(f);
        return -1;
    }
    f->act = f->eps + T * m * K;
    f->z = f->act + T * m * K;
    f->states = f->z + T * m * K;
    f->q = f->states + T * K * S;
    f->S_cost = f->q + K;
    f->weights = f->S_cost + K;
    f->U = f->weights + K;
    f->A = f->U + T * m;
    f->gvec = f->A + T * m;
    s->f64 = f;
    return 0;
}

int tc_smppi_set_precision(TcSmppi *s, int precision)
{
    const int len = s->T * s->m;
    int i;
    if (precision != TC_PRECISION_FLOAT32 && precision != TC_PRECISION_FLOAT64)
        return -1;
    if (precision == s->precision)
        return 0;
    if (precision == TC_PRECISION_FLOAT64) {
        if (s->f64 == NULL && alloc_f64(s) != 0)
            return -1;
        for (i = 0; i < len; ++i) {
            s->f64->U[i] = (double)s->U[i];
            s->f64->A[i] = (double)s->A[i];
        }
    } else {
        for (i = 0; i < len; ++i) {
            s->U[i] = (float)s->f64->U[i];
            s->A[i] = (float)s->f64->A[i];
        }
    }
    s->precision = precision;
    s->z_pending = 0;
    return 0;
}

static void shift_f64(TcSmppi *s)
{
    const int m = s->m, T = s->T;
    double *U = s->f64->U, *A = s->f64->A;
    if (T > 1) {
        memmove(U, U + m, sizeof(double) * (size_t)((T - 1) * m));
        memmove(A, A + m, sizeof(double) * (size_t)((T - 1) * m));
    }
    memset(U + (T - 1) * m, 0, sizeof(double) * (size_t)m);
    s->shift_pending = 0;
}

static double clamp64(double v, double lo, double hi)
{
    return fmin(fmax(v, lo), hi);
}

/* The rows of one chunk over the horizon and their costs: the running cost summed over t in
 * order, then eps_eff' g, then the smoothness term (as tc_smppi.c's sample_costs). */
static void sample_costs_f64(void *data, int chunk, int chunks, int thread)
{
    TcSmppi *s = (TcSmppi *)data;
    TcSmppiF64 *f = s->f64;
    const int K = s->K, T = s->T, m = s->m, S = s->S;
    const TcSmppiConfig *cfg = &s->cfg;
    const double *act = f->act, *eps = f->eps;
    double *Sc = f->S_cost, *q = f->q;
    const int lo = chunk * TC_CHUNK_ROWS, hi = lo + TC_CHUNK_ROWS < K ? lo + TC_CHUNK_ROWS : K;
    int t, j, k;
    size_t i;
    (void)chunks;
    (void)thread;
    if (hi <= lo)
        return;
    for (t = 0; t < T; ++t) {
        double *xt = f->states + (size_t)t * (size_t)K * (size_t)S;
        const double *xp = t == 0 ? NULL : f->states + (size_t)(t - 1) * (size_t)K * (size_t)S;
        tc_model_rollout_rows_f64(s->model, hi - lo, xp ? xp + (size_t)lo * (size_t)S : f->x0, xp ? (size_t)S : 0,
                                  act + (size_t)t * (size_t)m * (size_t)K + lo, (size_t)K, 1,
                                  xt + (size_t)lo * (size_t)S);
        tc_cost_rows_f64(&s->cost, s->map, t, hi - lo, S, xt + (size_t)lo * (size_t)S, q + lo);
        if (t == 0)
            memcpy(Sc + lo, q + lo, sizeof(double) * (size_t)(hi - lo));
        else
            for (k = lo; k < hi; ++k) Sc[k] += q[k];
    }
    if (cfg->perturbation_weight != 0.0) { /* S += eps_eff' g */
        for (k = lo; k < hi; ++k) {
            double acc = 0.0;
            for (i = 0; i < (size_t)T * (size_t)m; ++i)
                acc += eps[i * (size_t)K + (size_t)k] * f->gvec[i];
            Sc[k] += acc;
        }
    }
    if (T > 1) { /* S += sum_t (a_{t+1} - a_t)' W (a_{t+1} - a_t) */
        for (k = lo; k < hi; ++k) {
            double acc = 0.0;
            for (t = 0; t + 1 < T; ++t)
                for (j = 0; j < m; ++j) {
                    double d = act[((size_t)(t + 1) * m + j) * K + k] - act[((size_t)t * m + j) * K + k];
                    d = d * d;
                    acc += d * cfg->smoothness_weight[j];
                }
            Sc[k] += acc;
        }
    }
}

void tc_smppi_command_f64(TcSmppi *s, const double *x0, double *a0)
{
    TcSmppiF64 *f = s->f64;
    const int K = s->K, T = s->T, m = s->m, S = s->S;
    const TcSmppiConfig *cfg = &s->cfg;
    const double dt_a = cfg->action_dt, big = DBL_MAX / 4.0;
    const size_t TMK = (size_t)T * (size_t)m * (size_t)K;
    double *eps = f->eps, *act = f->act, *U = f->U, *A = f->A, *Sc = f->S_cost, *w = f->weights;
    double smin, sum, noise_std[TC_MAX_M];
    size_t i;
    int t, j, k, r;
    if (s->shift_pending && cfg->shift_nominal)
        shift_f64(s);
    for (j = 0; j < m; ++j)
        noise_std[j] = sqrt(cfg->noise_sigma[j * m + j]);
    memcpy(f->x0, x0, sizeof(double) * (size_t)S);
    /* 1. noise, coloured, around U for the guided samples, clipped to the control bounds */
    if (s->z_pending) {
        memcpy(eps, f->z, TMK * sizeof(double));
        s->z_pending = 0;
    } else {
        for (i = 0; i < TMK; ++i)
            eps[i] = tc_rng_normal(&s->rng);
    }
    for (t = 0; t < T; ++t) {
        double *e = eps + (size_t)t * (size_t)m * (size_t)K;
        if (s->diagonal) {
            for (j = 0; j < m; ++j)
                for (k = 0; k < K; ++k)
                    e[(size_t)j * K + k] *= noise_std[j];
        } else {
            for (k = 0; k < K; ++k) {
                double col[TC_MAX_M];
                for (j = 0; j < m; ++j)
                    col[j] = e[(size_t)j * K + k];
                for (j = 0; j < m; ++j) {
                    double acc = 0.0;
                    for (r = 0; r < m; ++r)
                        acc += s->chol64[j * m + r] * col[r];
                    e[(size_t)j * K + k] = acc;
                }
            }
        }
        for (j = 0; j < m; ++j) {
            double *ej = e + (size_t)j * K, u = U[t * m + j];
            if (cfg->has_noise_mu)
                for (k = 0; k < K; ++k) ej[k] += cfg->noise_mu[j];
            for (k = 0; k < s->n_guided; ++k) ej[k] += u;
            for (k = 0; k < K; ++k) ej[k] = clamp64(ej[k], cfg->control_min[j], cfg->control_max[j]);
        }
        /* 2.-3. integrate, clip; effective noise after both clips. (torch adds A + dt_a eps with a
         * fused multiply-add where it vectorises: the same value for dt_a = 1, every plant's) */
        for (j = 0; j < m; ++j) {
            double *ej = e + (size_t)j * K, *aj = act + ((size_t)t * m + j) * K, Atj = A[t * m + j], u = U[t * m + j];
            for (k = 0; k < K; ++k) {
                double a = dt_a == 1.0 ? Atj + ej[k] : Atj + dt_a * ej[k];
                aj[k] = clamp64(a, cfg->action_min[j], cfg->action_max[j]);
                ej[k] = aj[k] - Atj;
                if (dt_a != 1.0)
                    ej[k] /= dt_a;
                ej[k] -= u;
            }
        }
    }
    /* 4.-5. rollouts and sample costs, split among the threads */
    if (cfg->perturbation_weight != 0.0) /* g = gamma (U Sigma^-1), [T][m] */
        for (t = 0; t < T; ++t)
            for (j = 0; j < m; ++j) {
                double gj = 0.0;
                for (r = 0; r < m; ++r)
                    gj += U[t * m + r] * s->sigma_inv64[r * m + j];
                f->gvec[t * m + j] = gj * cfg->perturbation_weight;
            }
    tc_pool_run(&s->pool, sample_costs_f64, s, (K + TC_CHUNK_ROWS - 1) / TC_CHUNK_ROWS);
    smin = INFINITY;
    sum = 0.0;
    for (k = 0; k < K; ++k) {
        if (!isfinite(Sc[k]))
            Sc[k] = big;
        smin = fmin(smin, Sc[k]);
        sum += Sc[k];
    }
    s->cost_min = smin;
    s->cost_mean = sum / K;
    /* 6. softmax(-(S - min S) / lambda) */
    {
        const double neg_inv_lambda = -1.0 / cfg->temperature;
        double wmax = -INFINITY, wsum = 0.0, inv, w2 = 0.0;
        for (k = 0; k < K; ++k) {
            w[k] = (Sc[k] - smin) * neg_inv_lambda;
            wmax = fmax(wmax, w[k]);
        }
        for (k = 0; k < K; ++k) {
            w[k] = exp(w[k] - wmax);
            wsum += w[k];
        }
        inv = 1.0 / wsum;
        for (k = 0; k < K; ++k) {
            w[k] *= inv;
            w2 += w[k] * w[k];
        }
        s->ess = 1.0 / w2;
    }
    /* 7. U += eps_eff w; A += U dt_a, clipped */
    for (t = 0; t < T; ++t)
        for (j = 0; j < m; ++j) {
            const double *ej = eps + ((size_t)t * m + j) * K;
            double acc = 0.0, a;
            for (k = 0; k < K; ++k)
                acc += ej[k] * w[k];
            U[t * m + j] += acc;
            a = dt_a == 1.0 ? A[t * m + j] + U[t * m + j] : A[t * m + j] + dt_a * U[t * m + j];
            A[t * m + j] = clamp64(a, cfg->action_min[j], cfg->action_max[j]);
        }
    s->shift_pending = 1;
    s->commands += 1;
    for (j = 0; j < m; ++j)
        a0[j] = A[j];
}
