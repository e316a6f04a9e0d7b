/* The rollout step of toast_controller/dynamics/neural.py in float64: what tc_model.c's float32
 * forward computes (features id / sin / cos of the current and H-1 past pairs, normalisation,
 * tanh layers, residual output de-normalised and added, the integrated and planar kinematics, the
 * history shifted), in double over the float32 weights widened exactly, as torch's
 * NeuralDynamics.to(torch.float64) evaluates them (ControllerConfig(dtype="float64")).
 *
 * Plain row-by-row loops (libm's sin, cos, tanh): the point of this path is to show that the C
 * controller computes the same algorithm as the Python unit (they agree to float64 rounding,
 * docs/controller.md), not speed. Kept apart from tc_model.c's float32 forward. */
#include <math.h>
#include <stdlib.h>
#include <string.h>

#include "tc_internal.h"

static double feature64(int op, double v)
{
    return op == TC_FEAT_SIN ? sin(v) : op == TC_FEAT_COS ? cos(v) : v;
}

void tc_model_predict_row_f64(const TcModel *md, const double *x, const double *a, const double *past,
                              double *x_next)
{
    double in[TC_MAX_WIDTH], out[TC_MAX_WIDTH];
    const int n = md->n, nf = md->n_features, pd = md->n + md->m;
    int i, j, l, slot;
    /* (features - input_mean) / input_std: torch's network_input then the normalisation */
    for (slot = 0; slot < md->history; ++slot)
        for (i = 0; i < nf; ++i) {
            const int v = md->feature_var[i], k = slot * nf + i;
            const double val = slot == 0 ? (v < n ? x[v] : a[v - n]) : past[(slot - 1) * pd + v];
            in[k] = (feature64(md->feature_op[i], val) - (double)md->input_mean[k]) / (double)md->input_std[k];
        }
    for (l = 0; l <= md->n_hidden; ++l) {
        const int w_in = md->widths[l], w_out = md->widths[l + 1];
        const float *Wt = md->Wt[l], *b = md->b[l];
        for (j = 0; j < w_out; ++j)
            out[j] = (double)b[j];
        for (i = 0; i < w_in; ++i) {
            const double zi = in[i];
            const float *row = Wt + (size_t)i * (size_t)w_out;
            for (j = 0; j < w_out; ++j)
                out[j] += zi * (double)row[j];
        }
        if (l < md->n_hidden)
            for (j = 0; j < w_out; ++j)
                in[j] = tanh(out[j]);
    }
    /* residual = net * output_std + output_mean, added to the predicted states; kinematics */
    for (j = 0; j < md->n_predicted; ++j) {
        const int s = md->predicted[j];
        x_next[s] = x[s] + (out[j] * (double)md->output_std[j] + (double)md->output_mean[j]);
    }
    for (j = 0; j < md->n_integrated; ++j) {
        const int p = md->integrated[j][0], r = md->integrated[j][1];
        x_next[p] = x[p] + x[r] * md->dt;
    }
    if (md->has_planar) {
        const int *P = md->planar;
        const double vx = x[P[0]], vy = x[P[1]], r = x[P[2]], yaw = x[P[5]];
        const double c = cos(yaw), s = sin(yaw);
        x_next[P[3]] = x[P[3]] + (c * vx - s * vy) * md->dt;
        x_next[P[4]] = x[P[4]] + (s * vx + c * vy) * md->dt;
        x_next[P[5]] = yaw + r * md->dt;
    }
}

void tc_model_rollout_rows_f64(const TcModel *md, int K, const double *x, size_t x_stride, const double *a,
                               size_t a_col, size_t a_row, double *out)
{
    const int S = md->rollout_dim, n = md->n, m = md->m, pd = md->n + md->m;
    double act[TC_MAX_M];
    int k, j;
    for (k = 0; k < K; ++k) {
        const double *xk = x + (size_t)k * x_stride;
        double *ok = out + (size_t)k * (size_t)S;
        for (j = 0; j < m; ++j)
            act[j] = a[(size_t)j * a_col + (size_t)k * a_row];
        tc_model_predict_row_f64(md, xk, act, md->history > 1 ? xk + n : NULL, ok);
        if (md->history > 1) { /* [x_next, (x, a), the older pairs but the oldest] */
            memmove(ok + n + pd, xk + n, (size_t)(md->history - 2) * (size_t)pd * sizeof(double));
            memcpy(ok + n, xk, (size_t)n * sizeof(double));
            memcpy(ok + 2 * n, act, (size_t)m * sizeof(double));
        }
    }
}

int tc_model_rollout_f64(const TcModel *md, int K, const double *x, const double *a, double *out)
{
    if (md == NULL || K < 0 || (K > 0 && (x == NULL || a == NULL || out == NULL)))
        return -1;
    tc_model_rollout_rows_f64(md, K, x, (size_t)md->rollout_dim, a, 1, (size_t)md->m, out);
    return 0;
}
