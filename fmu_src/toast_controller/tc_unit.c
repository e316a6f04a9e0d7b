/* The controller unit (toast_controller/unit.py + feedback.py): SMPPI every dt_mpc, the feedback
 * every dt_feedback. At an MPC instant x0* = x, u0* = SMPPI(x0*), x1* = F(x0*, u0*) and for toast the
 * Jacobians at (x0*, u0*) (both in float64 over the float32 weights, as the Python feedback does),
 * the rate conversion A~ = a A + (1 - a) I, B~ = a B (a = dt2/dt1) and the Riccati gain; every
 * call u = clip(u0* - K wrap(x - x~*(t))), x~* = (1 - s) x0* + s x1*, s = (t - t0)/dt1 in [0, 1].
 * History models record one (x0*, mean applied action) pair per period.
 *
 * An MPC instant has three phases, so a real-time caller (the CAN node) can compute the plan on a
 * worker thread while its 10 ms feedback goes on with the current one: plan_start (the schedule and
 * the history, on the caller's thread), plan_compute (SMPPI, x1*, Jacobians, Riccati: touches only
 * the SMPPI state and the pending plan), plan_commit (the pending plan becomes the current one).
 * tc_controller_step runs the three in a row and then the feedback: the engine's and the FMU's
 * deterministic schedule. */
#include <float.h>
#include <math.h>
#include <stdlib.h>
#include <string.h>

#include "tc_internal.h"

typedef struct {
    int fallback;
    double t0, x0_star[TC_MAX_N], u0_star[TC_MAX_M], x1_star[TC_MAX_N], K[TC_MAX_M * TC_MAX_N];
    double cost_min, cost_mean, ess; /* SMPPI's statistics of this command */
    char error[TC_ERR_LEN];          /* the Riccati fallback's message, when fallback */
    double rollout_x[TC_MAX_N + 15 * (TC_MAX_N + TC_MAX_M)]; /* the rollout start it planned from */
} TcPlan;

struct TcController {
    const TcModel *model;
    TcConfig cfg;
    TcSmppi smppi;
    int n, m, H;
    int n_angles, angles[TC_MAX_N];
    double action_low[TC_MAX_M], action_high[TC_MAX_M];
    /* plan of the current period, and the one plan_compute works on */
    int has_plan, planning;
    TcPlan plan, pending;
    double pending_x[TC_MAX_N + 15 * (TC_MAX_N + TC_MAX_M)];
    int has_last_valid; /* plan_compute's own: the last gain Riccati gave */
    double last_valid_K[TC_MAX_M * TC_MAX_N];
    /* the last output */
    int has_out;
    double reference[TC_MAX_N], error[TC_MAX_N], feedback_term[TC_MAX_M], u[TC_MAX_M];
    double t0, t_last;
    long mpc_count;
    int mpc_updated, fresh_plan, fallback_count, reset_done; /* fresh_plan: committed since the last feedback */
    double past[15 * (TC_MAX_N + TC_MAX_M)];
    double applied_sum[TC_MAX_M];
    long applied_count;
    char last_error[TC_ERR_LEN];
};

size_t tc_config_size(void) { return sizeof(TcConfig); }

int tc_controller_set_forward(TcController *c, int mode)
{
    if (c == NULL) return -1;
    if (mode < 0 || mode > 2) {
        snprintf(c->last_error, sizeof c->last_error, "set_forward: mode %d is not 0, 1 or 2", mode);
        return -1;
    }
    c->smppi.forward_mode = mode;
    return 0;
}
int tc_controller_set_threads(TcController *c, int n)
{
    if (c == NULL) return -1;
    if (n < 1 || n > TC_MAX_THREADS) {
        snprintf(c->last_error, sizeof c->last_error, "set_threads: %d threads, expected 1 .. %d", n, TC_MAX_THREADS);
        return -1;
    }
    if (tc_smppi_set_threads(&c->smppi, n) != 0) {
        snprintf(c->last_error, sizeof c->last_error, "set_threads: could not start %d threads", n);
        return -1;
    }
    return 0;
}

int tc_controller_set_kernel(TcController *c, int kernel)
{
    if (c == NULL) return -1;
    if (kernel < TC_KERNEL_PLAIN || kernel > TC_KERNEL_INT8) {
        snprintf(c->last_error, sizeof c->last_error, "set_kernel: kernel %d is not 0 .. 5", kernel);
        return -1;
    }
    if (kernel >= TC_KERNEL_BF16 && !tc_kernel_available(kernel)) {
        snprintf(c->last_error, sizeof c->last_error, "set_kernel: this CPU or build has no %s",
                 kernel == TC_KERNEL_BF16 ? "AVX512_BF16" : "AVX512_VNNI");
        return -1;
    }
    c->smppi.kernel = kernel;
    return 0;
}

int tc_controller_set_precision(TcController *c, int precision)
{
    if (c == NULL) return -1;
    if (precision != TC_PRECISION_FLOAT32 && precision != TC_PRECISION_FLOAT64) {
        snprintf(c->last_error, sizeof c->last_error, "set_precision: precision %d is not 0 (float32) or 1 (float64)",
                 precision);
        return -1;
    }
    if (c->planning == 1) {
        snprintf(c->last_error, sizeof c->last_error, "set_precision: a plan is started and not computed yet");
        return -1;
    }
    if (tc_smppi_set_precision(&c->smppi, precision) != 0) {
        snprintf(c->last_error, sizeof c->last_error, "set_precision: out of memory for the float64 buffers "
                 "(K = %d, T = %d)", c->smppi.K, c->smppi.T);
        return -1;
    }
    return 0;
}

int tc_controller_precision(const TcController *c)
{
    return c == NULL ? -1 : c->smppi.precision;
}

size_t tc_internals_size(void) { return sizeof(TcInternals); }

void tc_config_default(TcConfig *cfg)
{
    int i;
    if (cfg == NULL)
        return;
    memset(cfg, 0, sizeof *cfg);
    cfg->feedback = TC_FEEDBACK_TOAST;
    cfg->dt_mpc = 0.1;
    cfg->dt_feedback = 0.01;
    cfg->gain_flip_angle = -1;
    for (i = 0; i < 3; ++i)
        cfg->gain_vehicle_frame[i] = -1;
    cfg->history_linearisation = TC_HISTORY_ZERO_PAST;
    cfg->n_angle_states = -1;
    cfg->initial_action = TC_INITIAL_NONE;
    cfg->smppi.num_samples = 1000;
    cfg->smppi.horizon = 15;
    for (i = 0; i < TC_MAX_M; ++i) {
        cfg->smppi.action_min[i] = -2.0;
        cfg->smppi.action_max[i] = 2.0;
        cfg->smppi.control_min[i] = -8.0;
        cfg->smppi.control_max[i] = 8.0;
        cfg->smppi.smoothness_weight[i] = 0.03;
    }
    for (i = 0; i < TC_MAX_M; ++i)
        cfg->smppi.noise_sigma[i * TC_MAX_M + i] = 0.01; /* callers set it for their m (row-major m x m) */
    cfg->smppi.temperature = 0.3;
    cfg->smppi.perturbation_weight = 0.1;
    cfg->smppi.action_dt = 1.0;
    cfg->smppi.pure_noise_fraction = 0.01;
    cfg->smppi.shift_nominal = 1;
    cfg->cost.kind = TC_COST_PENDULUM;
    cfg->cost.params[0] = 1.0;
    cfg->cost.params[1] = 0.1;
}

const char *tc_controller_error(const TcController *c)
{
    return c == NULL ? "no controller" : c->last_error;
}

void tc_controller_free(TcController *c)
{
    if (c == NULL)
        return;
    tc_smppi_free(&c->smppi);
    free(c);
}

static int all_finite(const double *v, int len)
{
    int i;
    for (i = 0; i < len; ++i)
        if (!isfinite(v[i]))
            return 0;
    return 1;
}

static int check_config(const TcModel *md, const TcConfig *cfg, char *err, size_t err_len)
{
    const int n = md->n, m = md->m;
    double ratio;
    int i, j;
    if (cfg->feedback < TC_FEEDBACK_NONE || cfg->feedback > TC_FEEDBACK_TOAST) {
        tc_errorf(err, err_len, "feedback = %d, expected 0 none, 1 low_gain, 2 high_gain or 3 toast", cfg->feedback);
        return -1;
    }
    if (!(isfinite(cfg->dt_mpc) && cfg->dt_mpc > 0) || !(isfinite(cfg->dt_feedback) && cfg->dt_feedback > 0)) {
        tc_errorf(err, err_len, "dt_mpc = %g and dt_feedback = %g must be positive numbers of seconds", cfg->dt_mpc,
                  cfg->dt_feedback);
        return -1;
    }
    ratio = cfg->dt_mpc / cfg->dt_feedback;
    if (ratio < 1 - 1e-9 || fabs(ratio - floor(ratio + 0.5)) > 1e-6) {
        tc_errorf(err, err_len, "dt_mpc (%g s) must be an integer multiple of dt_feedback (%g s)", cfg->dt_mpc,
                  cfg->dt_feedback);
        return -1;
    }
    if (fabs(md->dt - cfg->dt_mpc) > 1e-9 * fmax(md->dt, cfg->dt_mpc)) {
        tc_errorf(err, err_len, "model step dt = %g s differs from dt_mpc = %g s; the model must predict one MPC period",
                  md->dt, cfg->dt_mpc);
        return -1;
    }
    if (cfg->history_linearisation != TC_HISTORY_ZERO_PAST && cfg->history_linearisation != TC_HISTORY_EQUAL_LAG) {
        tc_errorf(err, err_len, "history_linearisation = %d, expected 0 zero_past or 1 equal_lag",
                  cfg->history_linearisation);
        return -1;
    }
    if (cfg->initial_action != TC_INITIAL_NONE && cfg->initial_action != TC_INITIAL_STRAIGHT_AHEAD) {
        tc_errorf(err, err_len, "initial_action = %d, expected 0 none or 1 straight_ahead", cfg->initial_action);
        return -1;
    }
    if (cfg->initial_action == TC_INITIAL_STRAIGHT_AHEAD && m != 2) {
        tc_errorf(err, err_len, "initial_action straight_ahead needs the actions (steer, v_des), the model has %d", m);
        return -1;
    }
    if (cfg->n_angle_states > n) {
        tc_errorf(err, err_len, "n_angle_states = %d exceeds the %d states", cfg->n_angle_states, n);
        return -1;
    }
    for (i = 0; i < cfg->n_angle_states; ++i)
        if (cfg->angle_states[i] < 0 || cfg->angle_states[i] >= n) {
            tc_errorf(err, err_len, "angle_states: index %d outside the %d states", cfg->angle_states[i], n);
            return -1;
        }
    if (cfg->feedback == TC_FEEDBACK_TOAST) {
        /* Q symmetric positive semi-definite and R positive definite: checked through Cholesky */
        double Rc[TC_MAX_M * TC_MAX_M], Qc[TC_MAX_N * TC_MAX_N];
        if (!all_finite(cfg->Q, n * n) || !all_finite(cfg->R, m * m)) {
            tc_errorf(err, err_len, "Q and R must be finite");
            return -1;
        }
        for (i = 0; i < m * m; ++i)
            Rc[i] = cfg->R[i];
        for (i = 0; i < m; ++i) {
            for (j = 0; j < m; ++j)
                if (Rc[i * m + j] != Rc[j * m + i]) {
                    tc_errorf(err, err_len, "R must be symmetric (R[%d][%d] = %g)", i, j, Rc[i * m + j]);
                    return -1;
                }
            if (!(Rc[i * m + i] > 0)) {
                tc_errorf(err, err_len, "R must be positive definite (R[%d][%d] = %g)", i, i, Rc[i * m + i]);
                return -1;
            }
        }
        for (i = 0; i < n * n; ++i)
            Qc[i] = cfg->Q[i];
        for (i = 0; i < n; ++i) {
            if (!(Qc[i * n + i] >= 0)) {
                tc_errorf(err, err_len, "Q must be positive semi-definite (Q[%d][%d] = %g)", i, i, Qc[i * n + i]);
                return -1;
            }
            for (j = 0; j < n; ++j)
                if (Qc[i * n + j] != Qc[j * n + i]) {
                    tc_errorf(err, err_len, "Q must be symmetric (Q[%d][%d] = %g)", i, j, Qc[i * n + j]);
                    return -1;
                }
        }
    }
    if (cfg->feedback == TC_FEEDBACK_LOW_GAIN || cfg->feedback == TC_FEEDBACK_HIGH_GAIN) {
        const double *G = cfg->feedback == TC_FEEDBACK_LOW_GAIN ? cfg->low_gain : cfg->high_gain;
        if (!all_finite(G, m * n)) {
            tc_errorf(err, err_len, "%s must be a finite (%d x %d) matrix (actions x states)",
                      cfg->feedback == TC_FEEDBACK_LOW_GAIN ? "low_gain" : "high_gain", m, n);
            return -1;
        }
    }
    if (cfg->gain_flip_angle < -1 || cfg->gain_flip_angle >= n || cfg->n_gain_flip_columns < 0 ||
        cfg->n_gain_flip_columns > n) {
        tc_errorf(err, err_len, "gain_flip_angle = %d / %d flip columns outside the %d states", cfg->gain_flip_angle,
                  cfg->n_gain_flip_columns, n);
        return -1;
    }
    for (i = 0; i < cfg->n_gain_flip_columns; ++i)
        if (cfg->gain_flip_columns[i] < 0 || cfg->gain_flip_columns[i] >= n) {
            tc_errorf(err, err_len, "gain_flip_columns: index %d outside the %d states", cfg->gain_flip_columns[i], n);
            return -1;
        }
    if (cfg->gain_vehicle_frame[0] != -1 || cfg->gain_vehicle_frame[1] != -1 || cfg->gain_vehicle_frame[2] != -1) {
        const int *f = cfg->gain_vehicle_frame;
        for (i = 0; i < 3; ++i)
            if (f[i] < 0 || f[i] >= n) {
                tc_errorf(err, err_len, "gain_vehicle_frame: index %d outside the %d states", f[i], n);
                return -1;
            }
        if (f[0] == f[1] || f[0] == f[2] || f[1] == f[2]) {
            tc_errorf(err, err_len, "gain_vehicle_frame must be three distinct indices (px, py, yaw)");
            return -1;
        }
    }
    return 0;
}

TcController *tc_controller_new(const TcModel *model, const TcCostMap *map, const TcConfig *cfg, char *err,
                                size_t err_len)
{
    TcController *c;
    char msg[TC_ERR_LEN];
    int i;
    if (model == NULL || cfg == NULL) {
        tc_errorf(err, err_len, "tc_controller_new: model and config are required");
        return NULL;
    }
    if (check_config(model, cfg, msg, sizeof msg) != 0 ||
        tc_cost_check(&cfg->cost, map, model->n, msg, sizeof msg) != 0) {
        tc_errorf(err, err_len, "controller config: %s", msg);
        return NULL;
    }
    c = calloc(1, sizeof *c);
    if (c == NULL) {
        tc_errorf(err, err_len, "out of memory");
        return NULL;
    }
    c->model = model;
    c->cfg = *cfg;
    c->n = model->n;
    c->m = model->m;
    c->H = model->history;
    if (tc_smppi_init(&c->smppi, model, map, &cfg->smppi, &cfg->cost, msg, sizeof msg) != 0) {
        tc_errorf(err, err_len, "controller config: %s", msg);
        free(c);
        return NULL;
    }
    if (cfg->n_angle_states < 0) {
        c->n_angles = model->n_angles;
        memcpy(c->angles, model->angles, sizeof(int) * (size_t)model->n_angles);
    } else {
        c->n_angles = cfg->n_angle_states;
        for (i = 0; i < c->n_angles; ++i)
            c->angles[i] = cfg->angle_states[i];
    }
    for (i = 0; i < c->m; ++i) {
        c->action_low[i] = cfg->smppi.action_min[i];
        c->action_high[i] = cfg->smppi.action_max[i];
    }
    c->t0 = NAN;
    c->t_last = -INFINITY;
    return c;
}

static double wrap_f64(double a)
{
    /* numpy: pi - mod(pi - a, 2 pi), mod taking the divisor's sign */
    double b = 2.0 * TC_PI, r = fmod(TC_PI - a, b);
    if (r != 0.0) {
        if ((b < 0) != (r < 0))
            r += b;
    } else {
        r = copysign(0.0, b);
    }
    return TC_PI - r;
}

/* |t| small enough that doubles near it resolve the schedule's tolerance 1e-6 dt_feedback (about
 * 1.4 years of simulated time at dt_feedback = 10 ms); false for NaN and inf. */
static int time_resolved(const TcController *c, double t)
{
    return fabs(t) < 1e-6 * c->cfg.dt_feedback * 4503599627370496.0;
}

int tc_controller_reset(TcController *c, double t0, const double *x0, int reseed)
{
    double a0[TC_MAX_M];
    int i, j, use_a0 = 0;
    if (c == NULL)
        return -1;
    if (x0 == NULL || !all_finite(x0, c->n)) {
        tc_errorf(c->last_error, sizeof c->last_error, "reset: the state must be %d finite values", c->n);
        return -1;
    }
    if (!time_resolved(c, t0)) {
        tc_errorf(c->last_error, sizeof c->last_error, "reset: t0 = %.17g must be finite and below 2^52 x 1e-6 x "
                  "dt_feedback in magnitude (the schedule's resolution)", t0);
        return -1;
    }
    if (reseed)
        tc_rng_seed(&c->smppi.rng, c->cfg.seed);
    if (c->cfg.initial_action == TC_INITIAL_STRAIGHT_AHEAD) {
        a0[0] = fmin(fmax(0.0, c->action_low[0]), c->action_high[0]);
        a0[1] = fmin(fmax(x0[0], c->action_low[1]), c->action_high[1]);
        use_a0 = 1;
    }
    tc_smppi_reset(&c->smppi, use_a0 ? a0 : NULL);
    c->has_last_valid = 0;
    c->has_plan = 0;
    c->planning = 0;
    c->has_out = 0;
    c->t0 = t0;
    c->mpc_count = 0;
    c->t_last = -INFINITY;
    c->mpc_updated = 0;
    c->fresh_plan = 0;
    c->fallback_count = 0;
    c->applied_count = 0;
    for (i = 0; i < c->m; ++i)
        c->applied_sum[i] = 0.0;
    if (c->H > 1) {
        const int pd = c->n + c->m;
        for (i = 0; i < c->H - 1; ++i) {
            for (j = 0; j < c->n; ++j)
                c->past[i * pd + j] = x0[j];
            for (j = 0; j < c->m; ++j)
                c->past[i * pd + c->n + j] = use_a0 ? a0[j] : 0.5 * (c->action_low[j] + c->action_high[j]);
        }
    }
    c->reset_done = 1;
    c->last_error[0] = '\0';
    return 0;
}

/* x1* = F(x0*, u0*) and the Jacobians there: the float32 weights evaluated in float64, as
 * Feedback.predict and ToastFeedback.gain do (jacobians.float64_model): in float32 the sum
 * x0* + residual would round to the state's ulp, which the gain multiplies. The point is the
 * measured state and u0* as they are (no cast), the past pairs as recorded. 0 when finite. */
static int linearise_f64(const TcController *c, const double *x0, const double *u0, double *x1, double *A,
                         double *B)
{
    return tc_model_linearise(c->model, x0, u0, c->H > 1 ? c->past : NULL, c->cfg.history_linearisation, x1, A, B);
}

static void plan_period(TcController *c, TcPlan *p, double t, const double *x, const double *u0)
{
    const int n = c->n, m = c->m;
    double A[TC_MAX_N * TC_MAX_N], B[TC_MAX_N * TC_MAX_M];
    int i, j, lin_ok;
    p->t0 = t;
    memcpy(p->x0_star, x, sizeof(double) * (size_t)n);
    memcpy(p->u0_star, u0, sizeof(double) * (size_t)m);
    lin_ok = linearise_f64(c, x, u0, p->x1_star, A, B) == 0;
    if (!lin_ok) /* x and u0 are checked finite before: not expected */
        memcpy(p->x1_star, x, sizeof(double) * (size_t)n);
    p->fallback = 0;
    p->error[0] = '\0';
    memset(p->K, 0, sizeof p->K);
    if (c->cfg.feedback == TC_FEEDBACK_LOW_GAIN || c->cfg.feedback == TC_FEEDBACK_HIGH_GAIN) {
        const double *G = c->cfg.feedback == TC_FEEDBACK_LOW_GAIN ? c->cfg.low_gain : c->cfg.high_gain;
        const int *f = c->cfg.gain_vehicle_frame;
        memcpy(p->K, G, sizeof(double) * (size_t)(m * n));
        if (c->cfg.gain_flip_angle >= 0 && cos(x[c->cfg.gain_flip_angle]) < 0.0)
            for (i = 0; i < m; ++i)
                for (j = 0; j < c->cfg.n_gain_flip_columns; ++j)
                    p->K[i * n + c->cfg.gain_flip_columns[j]] *= -1.0;
        if (f[0] >= 0) {
            const double cy = cos(x[f[2]]), sy = sin(x[f[2]]);
            for (i = 0; i < m; ++i) {
                double kx = p->K[i * n + f[0]], ky = p->K[i * n + f[1]];
                p->K[i * n + f[0]] = cy * kx - sy * ky;
                p->K[i * n + f[1]] = sy * kx + cy * ky;
            }
        }
    } else if (c->cfg.feedback == TC_FEEDBACK_TOAST) {
        double Kg[TC_MAX_M * TC_MAX_N], P[TC_MAX_N * TC_MAX_N], a = c->cfg.dt_feedback / c->cfg.dt_mpc;
        char why[TC_ERR_LEN];
        int ok = lin_ok;
        if (ok) {
            for (i = 0; i < n * n; ++i)
                A[i] *= a;
            for (i = 0; i < n; ++i)
                A[i * n + i] += 1.0 - a;
            for (i = 0; i < n * m; ++i)
                B[i] *= a;
            ok = tc_dare(n, m, A, B, c->cfg.Q, c->cfg.R, Kg, P, NULL, NULL, why, sizeof why) == 0;
        } else {
            tc_errorf(why, sizeof why, "linearisation point not finite");
        }
        if (ok) {
            memcpy(p->K, Kg, sizeof(double) * (size_t)(m * n));
            memcpy(c->last_valid_K, Kg, sizeof(double) * (size_t)(m * n));
            c->has_last_valid = 1;
        } else {
            if (c->has_last_valid)
                memcpy(p->K, c->last_valid_K, sizeof(double) * (size_t)(m * n));
            p->fallback = 1;
            tc_errorf(p->error, sizeof p->error, "Riccati fallback at t = %g: %s; %s", t, why,
                      c->has_last_valid ? "keeping the previous gain" : "no previous gain, using K = 0");
        }
    }
}

/* The schedule: is an MPC instant due at t (to within tol)? */
static int mpc_due(const TcController *c, double t)
{
    return t >= c->t0 + (double)c->mpc_count * c->cfg.dt_mpc - 1e-6 * c->cfg.dt_feedback;
}

/* The checks every call at a time t does; 0 when t and x may be used. */
static int check_call(TcController *c, const char *what, double t, const double *x)
{
    int i;
    if (x == NULL) {
        tc_errorf(c->last_error, sizeof c->last_error, "%s: a state buffer is required", what);
        return -1;
    }
    for (i = 0; i < c->n; ++i)
        if (!isfinite(x[i])) {
            tc_errorf(c->last_error, sizeof c->last_error, "%s: state[%d] = %g is not finite", what, i, x[i]);
            return -1;
        }
    if (!isfinite(t)) {
        tc_errorf(c->last_error, sizeof c->last_error, "%s: time must be finite, got %g", what, t);
        return -1;
    }
    if (!c->reset_done) {
        tc_errorf(c->last_error, sizeof c->last_error, "%s called before reset(t0, x0)", what);
        return -1;
    }
    if (t < c->t_last) {
        tc_errorf(c->last_error, sizeof c->last_error, "%s: time went backwards (%.17g after %.17g)", what, t,
                  c->t_last);
        return -1;
    }
    /* the schedule compares t with t0 + count * dt_mpc to within tol: doubles that far out must
     * still resolve tol (found by the FMU fuzzer: a doStep at t = 1e300, or t0 = 1e20, made the
     * period count below loop for ever) */
    if (!time_resolved(c, t)) {
        tc_errorf(c->last_error, sizeof c->last_error, "%s: t = %.17g must be below 2^52 x 1e-6 x dt_feedback in "
                  "magnitude (the schedule's resolution)", what, t);
        return -1;
    }
    return 0;
}

int tc_controller_plan_due(const TcController *c, double t)
{
    if (c == NULL || !c->reset_done || !isfinite(t) || !time_resolved(c, t))
        return -1;
    return mpc_due(c, t);
}

int tc_controller_plan_start(TcController *c, double t, const double *x)
{
    const int n = c == NULL ? 0 : c->n, m = c == NULL ? 0 : c->m, pd = n + m;
    const double dt1 = c == NULL ? 0.0 : c->cfg.dt_mpc, tol = c == NULL ? 0.0 : 1e-6 * c->cfg.dt_feedback;
    double skip;
    int i;
    if (c == NULL || check_call(c, "plan_start", t, x) != 0)
        return -1;
    if (c->planning) {
        tc_errorf(c->last_error, sizeof c->last_error, "plan_start at t = %g: the plan started at t = %g is not "
                  "committed yet", t, c->pending.t0);
        return -1;
    }
    c->t_last = t;
    if (c->H > 1 && c->has_plan) {
        memmove(c->past + pd, c->past, sizeof(double) * (size_t)((c->H - 2) * pd));
        for (i = 0; i < n; ++i)
            c->past[i] = c->plan.x0_star[i];
        for (i = 0; i < m; ++i)
            c->past[n + i] = c->applied_sum[i] / (double)(c->applied_count > 0 ? c->applied_count : 1);
    }
    for (i = 0; i < m; ++i)
        c->applied_sum[i] = 0.0;
    c->applied_count = 0;
    memcpy(c->pending_x, x, sizeof(double) * (size_t)n);
    if (c->H > 1)
        memcpy(c->pending_x + n, c->past, sizeof(double) * (size_t)((c->H - 1) * pd));
    c->pending.t0 = t;
    /* periods skipped by a long step: jump to just below the next one, then count as before */
    skip = floor((t + tol - c->t0) / dt1) - 2.0;
    if (skip > (double)c->mpc_count) c->mpc_count = (long)skip;
    while (c->t0 + (double)c->mpc_count * dt1 <= t + tol)
        c->mpc_count += 1;
    c->planning = 1;
    return 0;
}

int tc_controller_plan_compute(TcController *c)
{
    double u0[TC_MAX_M];
    if (c == NULL)
        return -1;
    if (c->planning != 1) /* no error text: last_error belongs to the caller's thread meanwhile */
        return -1;
    tc_smppi_command(&c->smppi, c->pending_x, u0);
    plan_period(c, &c->pending, c->pending.t0, c->pending_x, u0);
    memcpy(c->pending.rollout_x, c->pending_x, sizeof c->pending.rollout_x);
    c->pending.cost_min = c->smppi.cost_min;
    c->pending.cost_mean = c->smppi.cost_mean;
    c->pending.ess = c->smppi.ess;
    c->planning = 2;
    return 0;
}

int tc_controller_plan_commit(TcController *c)
{
    if (c == NULL)
        return -1;
    if (c->planning != 2) {
        tc_errorf(c->last_error, sizeof c->last_error, "plan_commit: %s", c->planning ? "the plan is not computed yet"
                  : "no plan was started");
        return -1;
    }
    c->plan = c->pending;
    c->has_plan = 1;
    c->planning = 0;
    c->fresh_plan = 1;
    if (c->plan.fallback) {
        c->fallback_count += 1;
        memcpy(c->last_error, c->plan.error, sizeof c->last_error);
    }
    return 0;
}

int tc_controller_feedback(TcController *c, double t, const double *x, double *u)
{
    const int n = c == NULL ? 0 : c->n, m = c == NULL ? 0 : c->m;
    const TcPlan *p = c == NULL ? NULL : &c->plan;
    double s;
    int i, j;
    if (c == NULL || check_call(c, "feedback", t, x) != 0)
        return -1;
    if (u == NULL || !c->has_plan) {
        tc_errorf(c->last_error, sizeof c->last_error, "feedback: %s", u == NULL ? "an action buffer is required"
                  : "no plan committed yet");
        return -1;
    }
    c->t_last = t;
    c->mpc_updated = c->fresh_plan; /* this output is the first on a new plan */
    c->fresh_plan = 0;
    s = fmin(fmax((t - p->t0) / c->cfg.dt_mpc, 0.0), 1.0);
    for (i = 0; i < n; ++i) {
        c->reference[i] = (1.0 - s) * p->x0_star[i] + s * p->x1_star[i];
        c->error[i] = x[i] - c->reference[i];
    }
    for (i = 0; i < c->n_angles; ++i)
        c->error[c->angles[i]] = wrap_f64(c->error[c->angles[i]]);
    for (i = 0; i < m; ++i) {
        double fb = 0.0;
        for (j = 0; j < n; ++j)
            fb += p->K[i * n + j] * c->error[j];
        c->feedback_term[i] = -fb;
        c->u[i] = fmin(fmax(p->u0_star[i] + c->feedback_term[i], c->action_low[i]), c->action_high[i]);
        c->applied_sum[i] += c->u[i];
        u[i] = c->u[i];
    }
    c->applied_count += 1;
    c->has_out = 1;
    return 0;
}

int tc_controller_step(TcController *c, double t, const double *x, double *u)
{
    if (c == NULL)
        return -1;
    if (x == NULL || u == NULL) {
        tc_errorf(c->last_error, sizeof c->last_error, "step: state and action buffers are required");
        return -1;
    }
    if (check_call(c, "step", t, x) != 0)
        return -1;
    if (c->planning) {
        tc_errorf(c->last_error, sizeof c->last_error, "step: a plan started at t = %g is not committed (the "
                  "plan_* calls and step do not mix)", c->pending.t0);
        return -1;
    }
    if (mpc_due(c, t) && (tc_controller_plan_start(c, t, x) != 0 || tc_controller_plan_compute(c) != 0
                          || tc_controller_plan_commit(c) != 0))
        return -1;
    return tc_controller_feedback(c, t, x, u);
}

/* inject_noise's count check (both precisions): 0 when z holds the T*m*K values of a command */
static int check_noise_count(TcController *c, const void *z, size_t count)
{
    const size_t need = (size_t)c->smppi.T * (size_t)c->smppi.m * (size_t)c->smppi.K;
    if (z == NULL || count != need) {
        tc_errorf(c->last_error, sizeof c->last_error, "inject_noise: %zu values given, T*m*K = %zu expected", count, need);
        return -1;
    }
    return 0;
}

int tc_controller_inject_noise(TcController *c, const float *z, size_t count)
{
    size_t i;
    if (c == NULL || check_noise_count(c, z, count) != 0)
        return -1;
    for (i = 0; i < count; ++i)
        if (!isfinite(z[i])) {
            tc_errorf(c->last_error, sizeof c->last_error, "inject_noise: value %zu is not finite", i);
            return -1;
        }
    if (c->smppi.precision == TC_PRECISION_FLOAT64)
        for (i = 0; i < count; ++i) c->smppi.f64->z[i] = (double)z[i];
    else
        memcpy(c->smppi.z, z, count * sizeof(float));
    c->smppi.z_pending = 1;
    return 0;
}

int tc_controller_inject_noise_f64(TcController *c, const double *z, size_t count)
{
    size_t i;
    if (c == NULL || check_noise_count(c, z, count) != 0)
        return -1;
    for (i = 0; i < count; ++i)
        if (!isfinite(z[i]) || (c->smppi.precision == TC_PRECISION_FLOAT32 && fabs(z[i]) > FLT_MAX)) {
            tc_errorf(c->last_error, sizeof c->last_error, "inject_noise: value %zu is not finite%s", i,
                      isfinite(z[i]) ? " in float32" : "");
            return -1;
        }
    if (c->smppi.precision == TC_PRECISION_FLOAT64)
        memcpy(c->smppi.f64->z, z, count * sizeof(double));
    else
        for (i = 0; i < count; ++i) c->smppi.z[i] = (float)z[i];
    c->smppi.z_pending = 1;
    return 0;
}

void tc_controller_internals(const TcController *c, TcInternals *o)
{
    int i;
    if (c == NULL || o == NULL)
        return;
    memset(o, 0, sizeof *o);
    o->t_mpc = c->has_plan ? c->plan.t0 : NAN;
    o->mpc_updated = c->mpc_updated;
    o->interp_s = c->has_plan ? fmin(fmax((c->t_last - c->plan.t0) / c->cfg.dt_mpc, 0.0), 1.0) : NAN;
    for (i = 0; i < c->n; ++i) {
        o->x0_star[i] = c->has_plan ? c->plan.x0_star[i] : NAN;
        o->x1_star[i] = c->has_plan ? c->plan.x1_star[i] : NAN;
        o->reference[i] = c->has_out ? c->reference[i] : NAN;
        o->error[i] = c->has_out ? c->error[i] : NAN;
    }
    for (i = 0; i < c->m; ++i) {
        o->u0_star[i] = c->has_plan ? c->plan.u0_star[i] : NAN;
        o->feedback_term[i] = c->has_out ? c->feedback_term[i] : NAN;
        o->u[i] = c->has_out ? c->u[i] : NAN;
    }
    for (i = 0; i < c->n * c->m; ++i)
        o->K[i] = c->has_plan ? c->plan.K[i] : NAN;
    o->mpc_cost_min = c->has_plan ? c->plan.cost_min : NAN;
    o->mpc_cost_mean = c->has_plan ? c->plan.cost_mean : NAN;
    o->mpc_effective_samples = c->has_plan ? c->plan.ess : NAN;
    o->riccati_fallback = c->has_plan && c->plan.fallback;
    o->riccati_fallback_count = c->fallback_count;
}

int tc_controller_plan_rollout_start(const TcController *c, double *x, int len)
{
    const int dim = c == NULL ? 0 : c->n + (c->H > 1 ? (c->H - 1) * (c->n + c->m) : 0);
    if (c == NULL || x == NULL || !c->has_plan || len < dim)
        return -1;
    memcpy(x, c->plan.rollout_x, sizeof(double) * (size_t)dim);
    return 0;
}

void tc_controller_sequences(const TcController *c, double *U, double *A)
{
    int i;
    if (c == NULL)
        return;
    for (i = 0; i < c->smppi.T * c->smppi.m; ++i) {
        if (c->smppi.precision == TC_PRECISION_FLOAT64) {
            if (U) U[i] = c->smppi.f64->U[i];
            if (A) A[i] = c->smppi.f64->A[i];
        } else {
            if (U) U[i] = c->smppi.U[i];
            if (A) A[i] = c->smppi.A[i];
        }
    }
}

int tc_controller_set_sequences(TcController *c, const double *U, const double *A)
{
    int i, len;
    if (c == NULL)
        return -1;
    len = c->smppi.T * c->smppi.m;
    if (U == NULL || A == NULL || !all_finite(U, len) || !all_finite(A, len)) {
        tc_errorf(c->last_error, sizeof c->last_error, "set_sequences: U and A must be %d finite values each", len);
        return -1;
    }
    for (i = 0; i < len; ++i) {
        if (c->smppi.precision == TC_PRECISION_FLOAT64) {
            c->smppi.f64->U[i] = U[i];
            c->smppi.f64->A[i] = A[i];
        } else {
            c->smppi.U[i] = (float)U[i];
            c->smppi.A[i] = (float)A[i];
        }
    }
    return 0;
}
