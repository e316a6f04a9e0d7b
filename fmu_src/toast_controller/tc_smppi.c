/* SMPPI (toast_controller/smppi.py) in float32 with the same buffers and order of operations:
 * noise and actions sample-minor [T][m][K], one batched model call per horizon step, the running
 * cost on every predicted state, perturbation and smoothness terms, softmax weights, the update of
 * the lifted control U and the action A, and the shift between commands. Sums over samples (the
 * weighted update) and the softmax normaliser accumulate in float64: torch's BLAS sums in float32
 * in an order of its own, so the closest one can get to it is the exact value.
 *
 * Noise: standard normals from the controller's own generator (tc_noise.c: xoshiro256** seeded
 * through splitmix64, Box-Muller), or injected per command (tc_controller_inject_noise) -- the equality
 * test injects what torch.randn drew, since the two generators differ. The controller's stream
 * gives one seed per command; each chunk of samples (fixed, whatever the thread count) draws its
 * own normals from a stream seeded by it and the chunk's index (each row of the chunk, one (t, j),
 * in pairs of its own), so the noise, its colouring and
 * both clips run in the threads with the rollout, the same bits for any thread count. */
#include <float.h>
#include <math.h>
#include <stdlib.h>
#include <string.h>

#include "tc_internal.h"

void tc_smppi_free(TcSmppi *s)
{
    tc_pool_free(&s->pool);
    tc_smppi_free_f64(s);
    free(s->thread_work);
    free(s->eps);
    memset(s, 0, sizeof *s);
}

/* Floats of a thread's work: the forward's block buffers, then its chunk's predicted states at
 * two horizon steps (the one being predicted and the one before: the rollout keeps no more, so
 * a chunk's states stay in the core's cache instead of streaming T K S floats through memory) */
static size_t thread_work_floats(const TcSmppi *s)
{
    return TC_BLOCK_WORK + 2 * (size_t)TC_CHUNK_ROWS * (size_t)s->S;
}

int tc_smppi_set_threads(TcSmppi *s, int n)
{
    float *work;
    if (n < 1 || n > TC_MAX_THREADS)
        return -1;
    if (n == s->pool.n && s->thread_work != NULL)
        return 0;
    work = malloc(sizeof(float) * thread_work_floats(s) * (size_t)n);
    if (work == NULL)
        return -1;
    /* the workers hold the pool's address: it is stopped and started in place */
    tc_pool_free(&s->pool);
    if (tc_pool_init(&s->pool, n) != 0) {
        free(work);
        return -1; /* the pool is back at one thread, whose work buffer the old one still holds */
    }
    free(s->thread_work);
    s->thread_work = work;
    return 0;
}

/* Cholesky of the m x m covariance; 0 when positive definite. */
static int cholesky(int m, const double *C, double *L)
{
    int i, j, k;
    memset(L, 0, sizeof(double) * (size_t)(m * m));
    for (i = 0; i < m; ++i)
        for (j = 0; j <= i; ++j) {
            double s = C[i * m + j];
            for (k = 0; k < j; ++k)
                s -= L[i * m + k] * L[j * m + k];
            if (i == j) {
                if (!(s > 0))
                    return -1;
                L[i * m + i] = sqrt(s);
            } else {
                L[i * m + j] = s / L[j * m + j];
            }
        }
    return 0;
}

int tc_smppi_init(TcSmppi *s, const TcModel *model, const TcCostMap *map, const TcSmppiConfig *cfg,
                  const TcCostConfig *cost, char *err, size_t err_len)
{
    const int m = model->m;
    double L[TC_MAX_M * TC_MAX_M], inv[TC_MAX_M * TC_MAX_M], C[TC_MAX_M * TC_MAX_M];
    size_t K, T, total;
    int i, j, off_diag = 0;
    memset(s, 0, sizeof *s);
    if (cfg->num_samples < 1 || cfg->num_samples > 10000000 || cfg->horizon < 1 || cfg->horizon > 10000) {
        tc_errorf(err, err_len, "smppi: num_samples = %d and horizon = %d must be integers >= 1 (at most 1e7 and 1e4)",
                  cfg->num_samples, cfg->horizon);
        return -1;
    }
    if (!(isfinite(cfg->temperature) && cfg->temperature > 0) || !(isfinite(cfg->action_dt) && cfg->action_dt > 0)) {
        tc_errorf(err, err_len, "smppi: temperature = %g and action_dt = %g must be finite positive numbers",
                  cfg->temperature, cfg->action_dt);
        return -1;
    }
    if (!(isfinite(cfg->perturbation_weight) && cfg->perturbation_weight >= 0)) {
        tc_errorf(err, err_len, "smppi: perturbation_weight = %g must be finite and >= 0", cfg->perturbation_weight);
        return -1;
    }
    if (!(cfg->pure_noise_fraction >= 0 && cfg->pure_noise_fraction < 1)) {
        tc_errorf(err, err_len, "smppi: pure_noise_fraction = %g must be in [0, 1)", cfg->pure_noise_fraction);
        return -1;
    }
    if (cfg->shift_nominal != 0 && cfg->shift_nominal != 1) {
        tc_errorf(err, err_len, "smppi: shift_nominal = %d must be 0 or 1", cfg->shift_nominal);
        return -1;
    }
    for (j = 0; j < m; ++j) {
        if (!(cfg->action_min[j] < cfg->action_max[j]) || !isfinite(cfg->action_min[j]) || !isfinite(cfg->action_max[j])) {
            tc_errorf(err, err_len, "smppi: action_min[%d] = %g must be below action_max[%d] = %g (both finite)", j,
                      cfg->action_min[j], j, cfg->action_max[j]);
            return -1;
        }
        if (!(cfg->control_min[j] < cfg->control_max[j]) || !isfinite(cfg->control_min[j]) ||
            !isfinite(cfg->control_max[j])) {
            tc_errorf(err, err_len, "smppi: control_min[%d] = %g must be below control_max[%d] = %g (both finite)", j,
                      cfg->control_min[j], j, cfg->control_max[j]);
            return -1;
        }
        if (!(isfinite(cfg->smoothness_weight[j]) && cfg->smoothness_weight[j] >= 0)) {
            tc_errorf(err, err_len, "smppi: smoothness_weight[%d] = %g must be finite and >= 0", j,
                      cfg->smoothness_weight[j]);
            return -1;
        }
        if (cfg->has_noise_mu && !isfinite(cfg->noise_mu[j])) {
            tc_errorf(err, err_len, "smppi: noise_mu[%d] = %g is not finite", j, cfg->noise_mu[j]);
            return -1;
        }
    }
    for (i = 0; i < m; ++i)
        for (j = 0; j < m; ++j) {
            double a = cfg->noise_sigma[i * m + j], b = cfg->noise_sigma[j * m + i];
            if (!isfinite(a) || a != b) {
                tc_errorf(err, err_len, "smppi: noise_sigma must be finite and symmetric (entry [%d][%d] = %g)", i, j, a);
                return -1;
            }
            C[i * m + j] = a;
            if (i != j && a != 0.0)
                off_diag = 1;
        }
    if (cholesky(m, C, L) != 0) {
        tc_errorf(err, err_len, "smppi: noise_sigma must be positive definite");
        return -1;
    }
    memset(inv, 0, sizeof inv);
    for (i = 0; i < m; ++i)
        inv[i * m + i] = 1.0;
    if (tc_lu_solve(m, C, m, inv) != 0) {
        tc_errorf(err, err_len, "smppi: noise_sigma is singular");
        return -1;
    }
    s->model = model;
    s->map = map;
    s->cfg = *cfg;
    s->cost = *cost;
    s->K = cfg->num_samples;
    s->T = cfg->horizon;
    s->m = m;
    s->S = model->rollout_dim;
    s->diagonal = !off_diag;
    for (i = 0; i < m; ++i) {
        s->noise_std[i] = (float)sqrt(cfg->noise_sigma[i * m + i]);
        s->noise_mu[i] = cfg->has_noise_mu ? (float)cfg->noise_mu[i] : 0.0f;
        for (j = 0; j < m; ++j) {
            s->chol[i * m + j] = (float)L[i * m + j];
            s->sigma_inv[i * m + j] = (float)inv[i * m + j];
            s->chol64[i * m + j] = L[i * m + j];
            s->sigma_inv64[i * m + j] = inv[i * m + j];
        }
    }
    {
        long pure = lround(cfg->pure_noise_fraction * cfg->num_samples); /* Python round: half to even */
        double exact = cfg->pure_noise_fraction * cfg->num_samples;
        if (fabs(exact - floor(exact) - 0.5) < 1e-12 && (long)floor(exact) % 2 == 0)
            pure = (long)floor(exact);
        if (pure > cfg->num_samples - 1)
            pure = cfg->num_samples - 1;
        s->n_guided = cfg->num_samples - (int)pure;
    }
    K = (size_t)s->K; T = (size_t)s->T;
    total = 3 * T * (size_t)m * K + 3 * K + 3 * T * (size_t)m;
    s->eps = malloc(total * sizeof(float));
    if (s->eps == NULL) {
        tc_errorf(err, err_len, "smppi: out of memory for K = %d, T = %d", s->K, s->T);
        return -1;
    }
    s->act = s->eps + T * (size_t)m * K;
    s->z = s->act + T * (size_t)m * K;
    s->q = s->z + T * (size_t)m * K;
    s->S_cost = s->q + K;
    s->weights = s->S_cost + K;
    s->U = s->weights + K;
    s->A = s->U + T * (size_t)m;
    s->gvec = s->A + T * (size_t)m;
    s->forward_mode = 2; /* blocked, tc_tanh_f32: the fastest, and torch's tanh rounds as it does (tc_native.h) */
    s->kernel = TC_KERNEL_DEFAULT;
    tc_pool_init(&s->pool, 1); /* no threads: cannot fail */
    if (tc_smppi_set_threads(s, TC_DEFAULT_THREADS) != 0 && tc_smppi_set_threads(s, 1) != 0) {
        tc_errorf(err, err_len, "smppi: out of memory for the rollout's work buffers");
        tc_smppi_free(s);
        return -1;
    }
    tc_rng_seed(&s->rng, 0);
    tc_smppi_reset(s, NULL);
    return 0;
}

void tc_smppi_reset(TcSmppi *s, const double *initial_action)
{
    int t, j;
    for (t = 0; t < s->T; ++t)
        for (j = 0; j < s->m; ++j) {
            s->U[t * s->m + j] = 0.0f;
            s->A[t * s->m + j] = initial_action ? (float)initial_action[j] : 0.0f;
            if (s->f64 != NULL) {
                s->f64->U[t * s->m + j] = 0.0;
                s->f64->A[t * s->m + j] = initial_action ? initial_action[j] : 0.0;
            }
        }
    s->shift_pending = 0;
    s->commands = 0;
    s->z_pending = 0;
}

static void shift(TcSmppi *s)
{
    const int m = s->m, T = s->T;
    if (T > 1) {
        memmove(s->U, s->U + m, sizeof(float) * (size_t)((T - 1) * m));
        memmove(s->A, s->A + m, sizeof(float) * (size_t)((T - 1) * m));
    }
    memset(s->U + (T - 1) * m, 0, sizeof(float) * (size_t)m);
    s->shift_pending = 0;
}

/* fminf(fmaxf(v, lo), hi) without the libm calls those compile to (NaN gives lo, as there) */
static inline float clampf(float v, float lo, float hi)
{
    return v > lo ? (v < hi ? v : hi) : lo;
}

static int chunk_count(int K)
{
    return (K + TC_CHUNK_ROWS - 1) / TC_CHUNK_ROWS;
}

/* Steps 1-3 of a command for the samples [lo, hi): the noise (drawn from the chunk's own stream,
 * or the injected one), coloured, around U for the guided samples, clipped to the control bounds;
 * integrated into the actions, clipped; the effective noise after both clips. */
static void sample_actions(TcSmppi *s, int chunk, int lo, int hi)
{
    const int K = s->K, T = s->T, m = s->m;
    const TcSmppiConfig *cfg = &s->cfg;
    const float dt_a = (float)cfg->action_dt;
    float *eps = s->eps, *act = s->act;
    const float *U = s->U, *A = s->A;
    int t, j, k, r;
    if (!s->noise_injected) {
        TcRng rng;
        tc_rng_seed(&rng, s->noise_seed ^ (0x9e3779b97f4a7c15ull * (uint64_t)(chunk + 1)));
        for (t = 0; t < T; ++t)
            for (j = 0; j < m; ++j)
                tc_rng_normals_f32(&rng, eps + ((size_t)t * m + j) * K + lo, (size_t)(hi - lo),
                                   s->kernel >= TC_KERNEL_AVX512);
    }
    for (t = 0; t < T; ++t) {
        float *e = eps + (size_t)t * (size_t)m * (size_t)K;
        if (s->diagonal) {
            for (j = 0; j < m; ++j)
                for (k = lo; k < hi; ++k)
                    e[(size_t)j * K + k] *= s->noise_std[j];
        } else {
            for (k = lo; k < hi; ++k) {
                float col[TC_MAX_M];
                for (j = 0; j < m; ++j)
                    col[j] = e[(size_t)j * K + k];
                for (j = 0; j < m; ++j) {
                    float acc = 0.0f;
                    for (r = 0; r < m; ++r)
                        acc += s->chol[j * m + r] * col[r];
                    e[(size_t)j * K + k] = acc;
                }
            }
        }
        for (j = 0; j < m; ++j) {
            float *ej = e + (size_t)j * K, u = U[t * m + j], mu = s->noise_mu[j];
            const float clo = (float)cfg->control_min[j], chi = (float)cfg->control_max[j];
            const int guided = s->n_guided < hi ? s->n_guided : hi;
            if (cfg->has_noise_mu)
                for (k = lo; k < hi; ++k) ej[k] += mu;
            for (k = lo; k < guided; ++k) ej[k] += u;
            for (k = lo; k < hi; ++k) ej[k] = clampf(ej[k], clo, chi);
        }
        for (j = 0; j < m; ++j) {
            float *ej = e + (size_t)j * K, *aj = act + ((size_t)t * m + j) * K, Atj = A[t * m + j], u = U[t * m + j];
            const float lo_a = (float)cfg->action_min[j], hi_a = (float)cfg->action_max[j];
            for (k = lo; k < hi; ++k) {
                float a = dt_a == 1.0f ? Atj + ej[k] : Atj + dt_a * ej[k];
                aj[k] = clampf(a, lo_a, hi_a);
                ej[k] = aj[k] - Atj;
                if (dt_a != 1.0f)
                    ej[k] /= dt_a;
                ej[k] -= u;
            }
        }
    }
}

/* One chunk: its samples' actions (sample_actions), then their rollout over the horizon and
 * their costs S_cost[k]: the running cost summed over t in order, then eps_eff' g (the
 * perturbation term), then the smoothness term; each row's sums in the same order as one thread
 * would take them. */
static void sample_costs(void *data, int chunk, int chunks, int thread)
{
    TcSmppi *s = (TcSmppi *)data;
    const int K = s->K, T = s->T, m = s->m, S = s->S;
    const TcSmppiConfig *cfg = &s->cfg;
    const float *act = s->act, *eps = s->eps;
    float *Sc = s->S_cost, *q = s->q, *work = s->thread_work + (size_t)thread * thread_work_floats(s);
    float *states[2]; /* the chunk's rows at steps t and t - 1, alternating (thread_work_floats) */
    float scratch[2 * TC_MAX_WIDTH], a_row[TC_MAX_M];
    double acc[TC_CHUNK_ROWS];
    const int lo = chunk * TC_CHUNK_ROWS;
    const int hi = lo + TC_CHUNK_ROWS < K ? lo + TC_CHUNK_ROWS : K;
    int t, j, k;
    size_t i;
    (void)chunks;
    if (hi <= lo)
        return;
    states[0] = work + TC_BLOCK_WORK;
    states[1] = states[0] + (size_t)TC_CHUNK_ROWS * (size_t)S;
    sample_actions(s, chunk, lo, hi);
    for (t = 0; t < T; ++t) {
        float *xt = states[t & 1]; /* row k of the chunk at xt + (k - lo) S */
        const float *xp = t == 0 ? NULL : states[(t - 1) & 1];
        if (s->forward_mode > 0) {
            tc_model_rollout_block_f32(s->model, hi - lo, xp ? xp : s->x0, xp ? (size_t)S : 0,
                                       act + (size_t)t * m * K + lo, (size_t)K, 1, xt, work,
                                       s->forward_mode == 2, s->kernel);
        } else {
            for (k = lo; k < hi; ++k) { /* the reference path: row by row, libm's tanhf */
                const float *xk = xp ? xp + (size_t)(k - lo) * S : s->x0;
                float *ok = xt + (size_t)(k - lo) * S;
                for (j = 0; j < m; ++j)
                    a_row[j] = act[((size_t)t * m + j) * K + k];
                tc_model_predict_row_f32(s->model, xk, a_row, s->model->history > 1 ? xk + s->model->n : NULL, ok,
                                         scratch, 0);
                if (s->model->history > 1) {
                    const int n = s->model->n, pd = n + m;
                    memmove(ok + n + pd, xk + n, (size_t)(s->model->history - 2) * (size_t)pd * sizeof(float));
                    memcpy(ok + n, xk, (size_t)n * sizeof(float));
                    memcpy(ok + 2 * n, a_row, (size_t)m * sizeof(float));
                }
            }
        }
        tc_cost_rows(&s->cost, s->map, t, hi - lo, S, xt, q + lo, s->kernel >= TC_KERNEL_AVX512);
        if (t == 0)
            memcpy(Sc + lo, q + lo, sizeof(float) * (size_t)(hi - lo));
        else
            for (k = lo; k < hi; ++k) Sc[k] += q[k];
    }
    /* the two sums per sample, the samples innermost (each sample's terms in the same order as a
     * loop over its own (t, j) would add them, over contiguous rows of eps and act) */
    if (cfg->perturbation_weight != 0.0) { /* S += eps_eff' g */
        const float *gv = s->gvec;
        for (k = lo; k < hi; ++k) acc[k - lo] = 0.0;
        for (i = 0; i < (size_t)T * (size_t)m; ++i) {
            const float *ei = eps + i * (size_t)K;
            const double g = (double)gv[i];
            for (k = lo; k < hi; ++k) acc[k - lo] += (double)ei[k] * g;
        }
        for (k = lo; k < hi; ++k) Sc[k] += (float)acc[k - lo];
    }
    if (T > 1) {
        for (k = lo; k < hi; ++k) acc[k - lo] = 0.0;
        for (t = 0; t + 1 < T; ++t)
            for (j = 0; j < m; ++j) {
                const float *a1 = act + ((size_t)(t + 1) * m + j) * K, *a0 = act + ((size_t)t * m + j) * K;
                const double w = (double)(float)cfg->smoothness_weight[j];
                for (k = lo; k < hi; ++k) {
                    float d = a1[k] - a0[k];
                    d = d * d;
                    acc[k - lo] += (double)d * w;
                }
            }
        for (k = lo; k < hi; ++k) Sc[k] += (float)acc[k - lo];
    }
}

void tc_smppi_command(TcSmppi *s, const double *x0, double *a0)
{
    const int K = s->K, T = s->T, m = s->m, S = s->S;
    const TcSmppiConfig *cfg = &s->cfg;
    const float dt_a = (float)cfg->action_dt;
    const size_t TMK = (size_t)T * (size_t)m * (size_t)K;
    float *eps = s->eps, *U = s->U, *A = s->A, *Sc = s->S_cost, *w = s->weights;
    float lo[TC_MAX_M], hi[TC_MAX_M];
    float big = FLT_MAX / 4.0f, smin, neg_inv_lambda;
    double sum, mean;
    int t, j, k, r;
    if (s->precision == TC_PRECISION_FLOAT64) { /* tc_smppi_f64.c */
        tc_smppi_command_f64(s, x0, a0);
        return;
    }
    if (s->shift_pending && cfg->shift_nominal)
        shift(s);
    for (j = 0; j < m; ++j) {
        lo[j] = (float)cfg->action_min[j];
        hi[j] = (float)cfg->action_max[j];
    }
    for (j = 0; j < S; ++j)
        s->x0[j] = (float)x0[j];
    /* 1.-3. noise, actions, effective noise: per chunk, in the threads (sample_actions) */
    s->noise_injected = s->z_pending;
    if (s->z_pending) {
        memcpy(eps, s->z, TMK * sizeof(float));
        s->z_pending = 0;
    } else {
        s->noise_seed = (uint64_t)tc_rng_next(&s->rng);
    }
    /* 4. rollout; 5. running cost summed over the horizon in order; the perturbation and
     * smoothness terms: every sample's own, so the samples are split among the threads */
    if (cfg->perturbation_weight != 0.0) { /* g = gamma (U Sigma^-1), [T][m] */
        float *gv = s->gvec;
        for (t = 0; t < T; ++t)
            for (j = 0; j < m; ++j) {
                float gj = 0.0f;
                for (r = 0; r < m; ++r)
                    gj += U[t * m + r] * s->sigma_inv[r * m + j];
                gv[t * m + j] = gj * (float)cfg->perturbation_weight;
            }
    }
    tc_pool_run(&s->pool, sample_costs, s, chunk_count(K));
    smin = INFINITY;
    sum = 0.0;
    for (k = 0; k < K; ++k) {
        if (!isfinite(Sc[k]))
            Sc[k] = big;
        smin = fminf(smin, Sc[k]);
        sum += Sc[k];
    }
    mean = sum / K;
    s->cost_min = smin;
    s->cost_mean = mean;
    /* 6. softmax(-(S - min S) / lambda) */
    neg_inv_lambda = (float)(-1.0 / cfg->temperature);
    {
        float wmax = -INFINITY, inv;
        double wsum = 0.0, w2 = 0.0;
        for (k = 0; k < K; ++k) {
            w[k] = (Sc[k] - smin) * neg_inv_lambda;
            wmax = fmaxf(wmax, w[k]);
        }
        for (k = 0; k < K; ++k) {
            w[k] = expf(w[k] - wmax);
            wsum += w[k];
        }
        inv = (float)(1.0 / wsum);
        for (k = 0; k < K; ++k) {
            w[k] *= inv;
            w2 += (double)w[k] * (double)w[k];
        }
        s->ess = 1.0 / w2;
    }
    /* 7. U += eps_eff w; A += U dt_a, clipped */
    for (t = 0; t < T; ++t)
        for (j = 0; j < m; ++j) {
            const float *ej = eps + ((size_t)t * m + j) * K;
            double acc = 0.0;
            float a;
            for (k = 0; k < K; ++k)
                acc += (double)ej[k] * (double)w[k];
            U[t * m + j] += (float)acc;
            a = dt_a == 1.0f ? A[t * m + j] + U[t * m + j] : A[t * m + j] + dt_a * U[t * m + j];
            A[t * m + j] = clampf(a, lo[j], hi[j]);
        }
    s->shift_pending = 1;
    s->commands += 1;
    for (j = 0; j < m; ++j)
        a0[j] = A[j];
}
