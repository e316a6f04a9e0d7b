/* The residual tanh MLP of toast_controller/dynamics/neural.py in C: features (id, sin, cos) of
 * the current and H-1 past (state, action) pairs, input normalisation, tanh layers, residual
 * output de-normalised and added to the predicted states, the explicit kinematics (integrated
 * pairs position += rate dt, planar p += R(yaw) v dt, yaw += r dt). The rollout runs in float32
 * op by op as torch does (so the two agree to rounding); the linearisation runs in float64 and
 * differentiates in closed form: backprop through the layers, then the features and kinematics. */
#include <math.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

#if defined(__SSE2__)
#include <emmintrin.h>
#endif
/* An AVX2 kernel besides the SSE2 one, chosen at run time (the FMU must load on any x86-64):
 * GCC / Clang on x86-64 only. Plain multiply and add (no FMA), so both give the same bits. */
#if defined(__x86_64__) && defined(__GNUC__) && defined(__SSE2__)
#define TC_HAVE_AVX2_KERNEL 1
#include <immintrin.h>
#else
#define TC_HAVE_AVX2_KERNEL 0
#endif

#include "tc_internal.h"

void tc_model_free(TcModel *model)
{
    if (model == NULL)
        return;
    free(model->storage);
    free(model->bf_storage);
    free(model->int_storage);
    free(model->out4);
    free(model);
}

static int read_ints(const TcRecordFile *f, const char *name, int *out, uint32_t count, char *err,
                     size_t err_len)
{
    int32_t buf[TC_MAX_WIDTH];
    const TcRecord *r;
    uint32_t i;
    if (count > TC_MAX_WIDTH) {
        tc_errorf(err, err_len, "record '%s': %u values (at most %d)", name, (unsigned)count, TC_MAX_WIDTH);
        return -1;
    }
    r = tc_records_find(f, name, TC_REC_INT32, count, err, err_len);
    if (r == NULL || (count == 0 && r->count != 0)) {
        if (r != NULL)
            tc_errorf(err, err_len, "record '%s' has %u values, expected 0", name, (unsigned)r->count);
        return -1;
    }
    tc_record_int32(r, buf);
    for (i = 0; i < count; ++i)
        out[i] = buf[i];
    return 0;
}

static int read_floats(const TcRecordFile *f, const char *name, float *out, uint32_t count, char *err,
                       size_t err_len)
{
    const TcRecord *r = tc_records_find(f, name, TC_REC_FLOAT32, count, err, err_len);
    uint32_t i;
    if (r == NULL)
        return -1;
    tc_record_float32(r, out);
    for (i = 0; i < count; ++i)
        if (!isfinite(out[i])) {
            tc_errorf(err, err_len, "record '%s'[%u] is not finite", name, (unsigned)i);
            return -1;
        }
    return 0;
}

static int count_of(const TcRecordFile *f, const char *name, char *err, size_t err_len, uint32_t *count)
{
    const TcRecord *r = tc_records_find(f, name, TC_REC_INT32, 0, err, err_len);
    if (r == NULL)
        return -1;
    *count = r->count;
    return 0;
}

static int load_spec(TcModel *md, const TcRecordFile *f, char *err, size_t err_len)
{
    int dims[6], version, i, role[TC_MAX_N];
    uint32_t n_int, n_planar, n_ang;
    double dt;
    const TcRecord *r;
    if (read_ints(f, "format_version", &version, 1, err, err_len) != 0)
        return -1;
    if (version != 1) {
        tc_errorf(err, err_len, "format_version %d, this build reads 1", version);
        return -1;
    }
    if (read_ints(f, "dims", dims, 6, err, err_len) != 0)
        return -1;
    md->n = dims[0];
    md->m = dims[1];
    md->history = dims[2];
    md->n_features = dims[3];
    md->n_predicted = dims[4];
    md->n_hidden = dims[5];
    if (md->n < 1 || md->n > TC_MAX_N || md->m < 1 || md->m > TC_MAX_M || md->history < 1 || md->history > 16 ||
        md->n_features < 1 || md->n_predicted < 1 || md->n_predicted > md->n || md->n_hidden < 1 ||
        md->n_hidden > TC_MAX_LAYERS) {
        tc_errorf(err, err_len, "dims (n %d, m %d, history %d, features %d, predicted %d, hidden layers %d) "
                  "outside this build's limits (n <= %d, m <= %d, layers <= %d)", md->n, md->m, md->history,
                  md->n_features, md->n_predicted, md->n_hidden, TC_MAX_N, TC_MAX_M, TC_MAX_LAYERS);
        return -1;
    }
    md->input_dim = md->n_features * md->history;
    if (md->input_dim > TC_MAX_WIDTH) {
        tc_errorf(err, err_len, "network input width %d exceeds %d", md->input_dim, TC_MAX_WIDTH);
        return -1;
    }
    md->rollout_dim = md->n + (md->history - 1) * (md->n + md->m);
    md->widths[0] = md->input_dim;
    if (read_ints(f, "hidden", md->widths + 1, (uint32_t)md->n_hidden, err, err_len) != 0)
        return -1;
    for (i = 1; i <= md->n_hidden; ++i)
        if (md->widths[i] < 1 || md->widths[i] > TC_MAX_WIDTH) {
            tc_errorf(err, err_len, "hidden width %d outside 1..%d", md->widths[i], TC_MAX_WIDTH);
            return -1;
        }
    md->widths[md->n_hidden + 1] = md->n_predicted;
    if (read_ints(f, "feature_op", md->feature_op, (uint32_t)md->n_features, err, err_len) != 0 ||
        read_ints(f, "feature_var", md->feature_var, (uint32_t)md->n_features, err, err_len) != 0 ||
        read_ints(f, "predicted", md->predicted, (uint32_t)md->n_predicted, err, err_len) != 0)
        return -1;
    for (i = 0; i < md->n_features; ++i)
        if (md->feature_op[i] < TC_FEAT_ID || md->feature_op[i] > TC_FEAT_COS || md->feature_var[i] < 0 ||
            md->feature_var[i] >= md->n + md->m) {
            tc_errorf(err, err_len, "feature %d: op %d of variable %d is not id/sin/cos of a state or action", i,
                      md->feature_op[i], md->feature_var[i]);
            return -1;
        }
    md->inputs_identity = 1;
    for (i = 0; i < md->input_dim; ++i) {
        const int slot = i / md->n_features, v = md->feature_var[i % md->n_features];
        md->input_op[i] = md->feature_op[i % md->n_features];
        md->input_src[i] = slot == 0 ? (v < md->n ? v : md->rollout_dim + v - md->n)
                                     : md->n + (slot - 1) * (md->n + md->m) + v;
        md->inputs_identity &= md->input_op[i] == TC_FEAT_ID;
    }
    if (count_of(f, "integrated", err, err_len, &n_int) != 0 || count_of(f, "planar", err, err_len, &n_planar) != 0 ||
        count_of(f, "angle_states", err, err_len, &n_ang) != 0)
        return -1;
    if (n_int % 2 != 0 || n_int / 2 > TC_MAX_N || (n_planar != 0 && n_planar != 6) || n_ang > (uint32_t)md->n) {
        tc_errorf(err, err_len, "integrated (%u), planar (%u) or angle_states (%u) has a bad length",
                  (unsigned)n_int, (unsigned)n_planar, (unsigned)n_ang);
        return -1;
    }
    md->n_integrated = (int)n_int / 2;
    md->has_planar = n_planar == 6;
    md->n_angles = (int)n_ang;
    if (read_ints(f, "integrated", &md->integrated[0][0], n_int, err, err_len) != 0 ||
        read_ints(f, "planar", md->planar, n_planar, err, err_len) != 0 ||
        read_ints(f, "angle_states", md->angles, n_ang, err, err_len) != 0)
        return -1;
    /* every state has exactly one role (NeuralModelSpec.validate) */
    for (i = 0; i < md->n; ++i)
        role[i] = 0;
    for (i = 0; i < md->n_predicted; ++i) {
        if (md->predicted[i] < 0 || md->predicted[i] >= md->n || role[md->predicted[i]]++) goto roles;
    }
    for (i = 0; i < md->n_integrated; ++i) {
        int p = md->integrated[i][0], q = md->integrated[i][1];
        if (p < 0 || p >= md->n || q < 0 || q >= md->n || role[p]++) goto roles;
    }
    if (md->has_planar) {
        for (i = 0; i < 6; ++i)
            if (md->planar[i] < 0 || md->planar[i] >= md->n) goto roles;
        for (i = 3; i < 6; ++i)
            if (role[md->planar[i]]++) goto roles;
    }
    for (i = 0; i < md->n; ++i)
        if (role[i] != 1) goto roles;
    for (i = 0; i < md->n_angles; ++i)
        if (md->angles[i] < 0 || md->angles[i] >= md->n) goto roles;
    r = tc_records_find(f, "dt", TC_REC_FLOAT64, 1, err, err_len);
    if (r == NULL)
        return -1;
    tc_record_float64(r, &dt);
    if (!isfinite(dt) || dt <= 0) {
        tc_errorf(err, err_len, "dt = %g is not a positive number of seconds", dt);
        return -1;
    }
    md->dt = dt;
    md->dt_f = (float)dt;
    return 0;
roles:
    tc_errorf(err, err_len, "the predicted / integrated / planar / angle state indices do not give every "
              "state exactly one role");
    return -1;
}

/* float32 -> bfloat16 bits, round to nearest even (as vcvtne2ps2bf16 for finite values) */
static uint16_t bf16_of(float v)
{
    uint32_t u;
    memcpy(&u, &v, sizeof u);
    return (uint16_t)((u + 0x7FFFu + ((u >> 16) & 1u)) >> 16);
}

/* The layers TC_KERNEL_BF16 runs in bfloat16: hidden to hidden, widths a multiple of 32. */
static int bf16_layer(const TcModel *md, int l)
{
    return l >= 1 && l < md->n_hidden && md->widths[l] % 32 == 0 && md->widths[l + 1] % 32 == 0;
}

static int pack_bf16(TcModel *md)
{
    size_t total = 0, off = 0;
    int l, i, j;
    for (l = 0; l <= md->n_hidden; ++l)
        if (bf16_layer(md, l))
            total += (size_t)md->widths[l] * (size_t)md->widths[l + 1];
    if (total == 0)
        return 0;
    md->bf_storage = malloc(total * sizeof(uint16_t));
    if (md->bf_storage == NULL)
        return -1;
    for (l = 0; l <= md->n_hidden; ++l) {
        const int w_in = md->widths[l], w_out = md->widths[l + 1];
        if (!bf16_layer(md, l))
            continue;
        md->Wbf[l] = md->bf_storage + off;
        off += (size_t)w_in * (size_t)w_out;
        for (i = 0; i < w_in; ++i)
            for (j = 0; j < w_out; ++j)
                md->Wbf[l][((size_t)(i / 2) * (size_t)w_out + (size_t)j) * 2 + (size_t)(i % 2)] =
                    bf16_of(md->Wt[l][(size_t)i * (size_t)w_out + (size_t)j]);
    }
    return 0;
}

/* TC_KERNEL_INT8's grid for the first layer's inputs (normalised): 2^-10 */
#define I16_SCALE 1024.0f

/* TcModel's integer layers for TC_KERNEL_INT8 (tc_internal.h): per output column, its scale
 * max |w| / the largest integer (1 for a column of zeros), each weight w / scale rounded to
 * nearest even. int16's largest integer keeps every int32 sum exact: w_in * 32767 * it < 2^31. */
static int pack_int(TcModel *md)
{
    size_t total = 0, bytes[TC_MAX_LAYERS + 1];
    unsigned char *p;
    int l, i, j;
    for (l = 0; l <= md->n_hidden; ++l) {
        const int w_in = md->widths[l], w_out = md->widths[l + 1];
        md->int_kind[l] = bf16_layer(md, l) ? TC_INT_U8S8
                          : l == 0 && md->n_hidden >= 1 && bf16_layer(md, 1) ? TC_INT_S16 : TC_INT_NONE;
        md->int_steps[l] = md->int_kind[l] == TC_INT_U8S8 ? w_in / 4 : md->int_kind[l] == TC_INT_S16 ? (w_in + 1) / 2 : 0;
        bytes[l] = md->int_kind[l] == TC_INT_NONE ? 0 : 8 * (size_t)w_out + 4 * (size_t)md->int_steps[l] * (size_t)w_out;
        total += bytes[l];
    }
    if (total == 0)
        return 0;
    md->int_storage = calloc(1, total);
    if (md->int_storage == NULL)
        return -1;
    p = (unsigned char *)md->int_storage;
    for (l = 0; l <= md->n_hidden; ++l) {
        const int w_in = md->widths[l], w_out = md->widths[l + 1], kind = md->int_kind[l];
        const double top = kind == TC_INT_U8S8 ? 127.0 : floor(2147483647.0 / (32767.0 * (double)w_in));
        const double grid = kind == TC_INT_U8S8 ? 1.0 / 127.0 : 1.0 / (double)I16_SCALE;
        if (kind == TC_INT_NONE)
            continue;
        /* every block is a multiple of 32 bytes (w_out a multiple of 32): 4-byte alignment holds */
        md->int_mult[l] = (float *)(void *)p;
        md->int_offset[l] = (int32_t *)(void *)(p + 4 * (size_t)w_out); /* int16: zeros (calloc) */
        md->Wint[l] = p + 8 * (size_t)w_out;
        p += bytes[l];
        for (j = 0; j < w_out; ++j) {
            const float *row = md->W[l] + (size_t)j * (size_t)w_in;
            double big = 0.0, scale;
            int32_t sum = 0;
            for (i = 0; i < w_in; ++i)
                big = fabs((double)row[i]) > big ? fabs((double)row[i]) : big;
            scale = big > 0.0 ? big / top : 1.0;
            for (i = 0; i < w_in; ++i) {
                double q = nearbyint((double)row[i] / scale);
                q = q > top ? top : q < -top ? -top : q;
                if (kind == TC_INT_U8S8)
                    ((int8_t *)md->Wint[l])[((size_t)(i / 4) * (size_t)w_out + (size_t)j) * 4 + (size_t)(i % 4)] = (int8_t)q;
                else
                    ((int16_t *)md->Wint[l])[((size_t)(i / 2) * (size_t)w_out + (size_t)j) * 2 + (size_t)(i % 2)] = (int16_t)q;
                sum += (int32_t)q;
            }
            md->int_mult[l][j] = (float)(scale * grid);
            if (kind == TC_INT_U8S8)
                md->int_offset[l][j] = -128 * sum;
        }
    }
    l = md->n_hidden;
    if (md->widths[l + 1] <= 4 && md->int_kind[l - 1] != TC_INT_NONE) { /* the output layer, padded to four */
        const int w_in = md->widths[l], n_out = md->widths[l + 1];
        md->out4 = calloc((size_t)(4 * w_in + 4), sizeof(float));
        if (md->out4 == NULL)
            return -1;
        for (j = 0; j < n_out; ++j) {
            memcpy(md->out4 + (size_t)j * (size_t)w_in, md->W[l] + (size_t)j * (size_t)w_in, sizeof(float) * (size_t)w_in);
            md->out4[4 * w_in + j] = md->b[l][j];
        }
    }
    return 0;
}

TcModel *tc_model_load(const char *path, char *err, size_t err_len)
{
    TcRecordFile f;
    TcModel *md;
    size_t total, off;
    int L, i, j, k;
    char name[64], msg[TC_ERR_LEN];
    if (tc_records_read(path, &f, err, err_len) != 0)
        return NULL;
    md = calloc(1, sizeof *md);
    if (md == NULL) {
        tc_records_free(&f);
        tc_errorf(err, err_len, "out of memory");
        return NULL;
    }
    if (load_spec(md, &f, msg, sizeof msg) != 0)
        goto fail;
    L = md->n_hidden;
    total = 2 * (size_t)md->input_dim + 2 * (size_t)md->n_predicted;
    for (i = 0; i <= L; ++i)
        total += 2 * (size_t)md->widths[i] * (size_t)md->widths[i + 1] + (size_t)md->widths[i + 1];
    md->storage = malloc(total * sizeof(float));
    if (md->storage == NULL) {
        snprintf(msg, sizeof msg, "out of memory");
        goto fail;
    }
    off = 0;
    md->input_mean = md->storage + off; off += (size_t)md->input_dim;
    md->input_std = md->storage + off; off += (size_t)md->input_dim;
    md->output_mean = md->storage + off; off += (size_t)md->n_predicted;
    md->output_std = md->storage + off; off += (size_t)md->n_predicted;
    if (read_floats(&f, "input_mean", md->input_mean, (uint32_t)md->input_dim, msg, sizeof msg) != 0 ||
        read_floats(&f, "input_std", md->input_std, (uint32_t)md->input_dim, msg, sizeof msg) != 0 ||
        read_floats(&f, "output_mean", md->output_mean, (uint32_t)md->n_predicted, msg, sizeof msg) != 0 ||
        read_floats(&f, "output_std", md->output_std, (uint32_t)md->n_predicted, msg, sizeof msg) != 0)
        goto fail;
    for (i = 0; i < md->input_dim; ++i)
        if (!(md->input_std[i] > 0)) { snprintf(msg, sizeof msg, "input_std[%d] is not positive", i); goto fail; }
    for (i = 0; i < md->n_predicted; ++i)
        if (!(md->output_std[i] > 0)) { snprintf(msg, sizeof msg, "output_std[%d] is not positive", i); goto fail; }
    for (i = 0; i <= L; ++i) {
        int w_in = md->widths[i], w_out = md->widths[i + 1];
        md->W[i] = md->storage + off; off += (size_t)w_in * (size_t)w_out;
        md->Wt[i] = md->storage + off; off += (size_t)w_in * (size_t)w_out;
        md->b[i] = md->storage + off; off += (size_t)w_out;
        snprintf(name, sizeof name, "layer%d.weight", i);
        if (read_floats(&f, name, md->W[i], (uint32_t)(w_in * w_out), msg, sizeof msg) != 0)
            goto fail;
        snprintf(name, sizeof name, "layer%d.bias", i);
        if (read_floats(&f, name, md->b[i], (uint32_t)w_out, msg, sizeof msg) != 0)
            goto fail;
        for (j = 0; j < w_out; ++j)
            for (k = 0; k < w_in; ++k)
                md->Wt[i][(size_t)k * (size_t)w_out + (size_t)j] = md->W[i][(size_t)j * (size_t)w_in + (size_t)k];
    }
    if (pack_bf16(md) != 0 || pack_int(md) != 0) {
        snprintf(msg, sizeof msg, "out of memory");
        goto fail;
    }
    tc_records_free(&f);
    return md;
fail:
    tc_errorf(err, err_len, "%s: %s", path, msg);
    tc_records_free(&f);
    tc_model_free(md);
    return NULL;
}

void tc_model_dims(const TcModel *model, int *n, int *m, int *history, int *rollout_dim)
{
    if (model == NULL)
        return;
    if (n) *n = model->n;
    if (m) *m = model->m;
    if (history) *history = model->history;
    if (rollout_dim) *rollout_dim = model->rollout_dim;
}

double tc_model_dt(const TcModel *model)
{
    return model == NULL ? NAN : model->dt;
}

/* sin and cos of a float angle (the planar kinematics' yaw, the sin / cos features), rounded to float: reduced by k pi / 2
 * in double (k the nearest integer to 2 x / pi; pi / 2 in two parts, the first of 33 bits, so
 * k pi_hi is exact for |k| < 2^20), Taylor polynomials on |r| <= pi / 4 (sin to r^11, cos to
 * r^12: remainders below 1e-11), the quadrant's swap and signs. Plain IEEE operations: the block's
 * AVX-512 twin (sincos_rows_avx512) gives the same bits. Beyond |x| = 2^19 (no yaw a rollout
 * reaches) libm's sin and cos in double. libm's sinf / cosf were 1.5 % of a vehicle command and a
 * tenth of the pendulum's forward. */
#define SC_2_PI 0x1.45f306dc9c883p-1
#define SC_PIO2_HI 0x1.921fb544p0
#define SC_PIO2_LO 0x1.0b4611a626331p-34
#define SC_BIG 524288.0

static void sincos_of_f32(float xf, float *sn, float *cs)
{
    const double x = (double)xf;
    double k, r, r2, sp, cp, sv, cv;
    int q;
    if (!(fabs(x) < SC_BIG)) { /* also NaN */
        *sn = (float)sin(x);
        *cs = (float)cos(x);
        return;
    }
    k = nearbyint(x * SC_2_PI);
    r = (x - k * SC_PIO2_HI) - k * SC_PIO2_LO;
    r2 = r * r;
    sp = -1.0 / 39916800;
    sp = sp * r2 + 1.0 / 362880;
    sp = sp * r2 - 1.0 / 5040;
    sp = sp * r2 + 1.0 / 120;
    sp = sp * r2 - 1.0 / 6;
    sv = r + r * r2 * sp;
    cp = 1.0 / 479001600;
    cp = cp * r2 - 1.0 / 3628800;
    cp = cp * r2 + 1.0 / 40320;
    cp = cp * r2 - 1.0 / 720;
    cp = cp * r2 + 1.0 / 24;
    cv = (1.0 - 0.5 * r2) + r2 * r2 * cp;
    q = (int)((long long)k & 3);
    *sn = (float)(q == 0 ? sv : q == 1 ? cv : q == 2 ? -sv : -cv);
    *cs = (float)(q == 0 ? cv : q == 1 ? -sv : q == 2 ? -cv : sv);
}

#if TC_HAVE_AVX2_KERNEL
/* sincos_of_f32 on n angles, eight lanes at a time (lanes at or beyond 2^19, or NaN, by the
 * scalar function itself); n a multiple of 8 or the tail done by the scalar function */
__attribute__((target("avx512f"))) static void sincos_rows_avx512(const float *x, float *sn, float *cs, int n)
{
    const __m512i sign = _mm512_set1_epi64((long long)0x8000000000000000ull);
    int i = 0, l;
    for (; i + 8 <= n; i += 8) {
        const __m512d xd = _mm512_cvtps_pd(_mm256_loadu_ps(x + i));
        const __mmask8 ok = _mm512_cmp_pd_mask(_mm512_abs_pd(xd), _mm512_set1_pd(SC_BIG), _CMP_LT_OQ);
        const __m512d k = _mm512_roundscale_pd(_mm512_mul_pd(xd, _mm512_set1_pd(SC_2_PI)),
                                               _MM_FROUND_TO_NEAREST_INT | _MM_FROUND_NO_EXC);
        const __m512d r = _mm512_sub_pd(_mm512_sub_pd(xd, _mm512_mul_pd(k, _mm512_set1_pd(SC_PIO2_HI))),
                                        _mm512_mul_pd(k, _mm512_set1_pd(SC_PIO2_LO)));
        const __m512d r2 = _mm512_mul_pd(r, r);
        __m512d sp = _mm512_set1_pd(-1.0 / 39916800), cp = _mm512_set1_pd(1.0 / 479001600), sv, cv, sq, cq;
        __m512i q;
        __mmask8 odd, sneg, cneg;
        sp = _mm512_add_pd(_mm512_mul_pd(sp, r2), _mm512_set1_pd(1.0 / 362880));
        sp = _mm512_sub_pd(_mm512_mul_pd(sp, r2), _mm512_set1_pd(1.0 / 5040));
        sp = _mm512_add_pd(_mm512_mul_pd(sp, r2), _mm512_set1_pd(1.0 / 120));
        sp = _mm512_sub_pd(_mm512_mul_pd(sp, r2), _mm512_set1_pd(1.0 / 6));
        sv = _mm512_add_pd(r, _mm512_mul_pd(_mm512_mul_pd(r, r2), sp));
        cp = _mm512_sub_pd(_mm512_mul_pd(cp, r2), _mm512_set1_pd(1.0 / 3628800));
        cp = _mm512_add_pd(_mm512_mul_pd(cp, r2), _mm512_set1_pd(1.0 / 40320));
        cp = _mm512_sub_pd(_mm512_mul_pd(cp, r2), _mm512_set1_pd(1.0 / 720));
        cp = _mm512_add_pd(_mm512_mul_pd(cp, r2), _mm512_set1_pd(1.0 / 24));
        cv = _mm512_add_pd(_mm512_sub_pd(_mm512_set1_pd(1.0), _mm512_mul_pd(_mm512_set1_pd(0.5), r2)),
                           _mm512_mul_pd(_mm512_mul_pd(r2, r2), cp));
        q = _mm512_cvtepi32_epi64(_mm512_cvtpd_epi32(k)); /* k is an integer: exact */
        odd = _mm512_test_epi64_mask(q, _mm512_set1_epi64(1));
        sneg = _mm512_test_epi64_mask(q, _mm512_set1_epi64(2));
        cneg = _mm512_test_epi64_mask(_mm512_add_epi64(q, _mm512_set1_epi64(1)), _mm512_set1_epi64(2));
        sq = _mm512_mask_blend_pd(odd, sv, cv);
        cq = _mm512_mask_blend_pd(odd, cv, sv);
        sq = _mm512_castsi512_pd(_mm512_mask_xor_epi64(_mm512_castpd_si512(sq), sneg, _mm512_castpd_si512(sq), sign));
        cq = _mm512_castsi512_pd(_mm512_mask_xor_epi64(_mm512_castpd_si512(cq), cneg, _mm512_castpd_si512(cq), sign));
        _mm256_storeu_ps(sn + i, _mm512_cvtpd_ps(sq));
        _mm256_storeu_ps(cs + i, _mm512_cvtpd_ps(cq));
        if (ok != 0xFF)
            for (l = 0; l < 8; ++l)
                if (!(ok & (1u << l))) sincos_of_f32(x[i + l], sn + i + l, cs + i + l);
    }
    for (; i < n; ++i) sincos_of_f32(x[i], sn + i, cs + i);
}
#endif

static float feature_f32(int op, float v)
{
    float sn, cs;
    if (op == TC_FEAT_ID)
        return v;
    sincos_of_f32(v, &sn, &cs);
    return op == TC_FEAT_SIN ? sn : cs;
}

/* ---- tanh ----------------------------------------------------------------------------------
 * The float32 rollouts' tanh, in float32 arithmetic (16 lanes per AVX-512 vector; a float64
 * version, correctly rounded, took twice the time and was a third of the pendulum's forward):
 * tanh|x| = m / (m + 2) with m = e^(2|x|) - 1 and 2|x| clamped to 18 (tanh(9) rounds to 1).
 * m without cancellation at small |x|: 2|x| = n ln2 + r, |r| <= ln2 / 2, s = 2^n (in the
 * exponent bits), m = s (e^r - 1) + (s - 1), where e^r - 1 is its Taylor polynomial to r^7
 * (remainder below 2^-25 of it) and s - 1 is exact where it matters (n <= 24). Every multiply-add
 * is one fused multiply-add and the division is IEEE's, in the scalar function (fmaf), the AVX2
 * loop (the scalar function vectorised) and the AVX-512 one alike: the same bits in every path.
 * Within 3 float32 ulps of tanh (tested on 3.2 million arguments). NaN stays NaN, +-inf gives
 * +-1, -0 stays -0. No branches. */
#define TANH_SHIFT 12582912.0f       /* 1.5 * 2^23: adding it rounds to an integer */
#define TANH_LOG2E 0x1.715476p+0f    /* 1 / ln2 */
#define TANH_LN2_HI 0x1.62e400p-1f   /* ln2, its last 10 bits zero: n * hi is exact */
#define TANH_LN2_LO 0x1.7f7d1cp-20f  /* ln2 - hi */

/* (inlined where it is called: into the AVX2 and FMA loop below its fmaf() are instructions, and
 * the loop vectorises; elsewhere they are libm's fmaf, which rounds the same) */
__attribute__((always_inline)) static inline float tanh32(float x)
{
    float ax = fabsf(x), z, kf, r, q, s, m;
    uint32_t ki, bits;
    ax = ax > 9.0f ? 9.0f : ax;
    z = 2.0f * ax;
    kf = fmaf(z, TANH_LOG2E, TANH_SHIFT);
    memcpy(&ki, &kf, sizeof ki); /* the low bits of ki hold n (0 <= n <= 26) */
    kf -= TANH_SHIFT;
    r = fmaf(-kf, TANH_LN2_LO, fmaf(-kf, TANH_LN2_HI, z));
    q = fmaf(r, fmaf(r, fmaf(r, fmaf(r, fmaf(r, fmaf(r, 1.0f / 5040, 1.0f / 720), 1.0f / 120), 1.0f / 24),
                               1.0f / 6), 0.5f), 1.0f);
    q = r * q;
    bits = (ki - 0x4B400000u + 127u) << 23;
    memcpy(&s, &bits, sizeof s);
    m = fmaf(s, q, s - 1.0f);
    return copysignf(m / (m + 2.0f), x);
}

#if TC_HAVE_AVX2_KERNEL
/* the same loop compiled for AVX2 and FMA (eight lanes): the same operations, the same bits
 * (tanh_fast picks it where the CPU has both) */
__attribute__((target("avx2,fma"))) static void tanh_avx2(const float *restrict in, float *restrict out, size_t n,
                                                      int rows, size_t stride)
{
    size_t i;
    int r;
    for (r = 0; r < rows; ++r, in += stride, out += stride)
        for (i = 0; i < n; ++i) out[i] = tanh32(in[i]);
}

/* sixteen lanes of tanh32: the same operations in the same order */
__attribute__((target("avx512f"))) static inline __m512 tanh16_avx512(__m512 x)
{
    const __m512i abs_mask = _mm512_set1_epi32(0x7FFFFFFF);
    const __m512 shift = _mm512_set1_ps(TANH_SHIFT), one = _mm512_set1_ps(1.0f);
    const __m512i xi = _mm512_castps_si512(x);
    __m512 ax = _mm512_castsi512_ps(_mm512_and_si512(xi, abs_mask)), z, kf, r, q, s, m, t;
    __m512i ki;
    ax = _mm512_min_ps(_mm512_set1_ps(9.0f), ax); /* ax > 9 ? 9 : ax, NaN included (vminps: the second if unordered) */
    z = _mm512_mul_ps(_mm512_set1_ps(2.0f), ax);
    kf = _mm512_fmadd_ps(z, _mm512_set1_ps(TANH_LOG2E), shift);
    ki = _mm512_castps_si512(kf);
    kf = _mm512_sub_ps(kf, shift);
    r = _mm512_fnmadd_ps(kf, _mm512_set1_ps(TANH_LN2_LO), _mm512_fnmadd_ps(kf, _mm512_set1_ps(TANH_LN2_HI), z));
    q = _mm512_fmadd_ps(r, _mm512_set1_ps(1.0f / 5040), _mm512_set1_ps(1.0f / 720));
    q = _mm512_fmadd_ps(r, q, _mm512_set1_ps(1.0f / 120));
    q = _mm512_fmadd_ps(r, q, _mm512_set1_ps(1.0f / 24));
    q = _mm512_fmadd_ps(r, q, _mm512_set1_ps(1.0f / 6));
    q = _mm512_fmadd_ps(r, q, _mm512_set1_ps(0.5f));
    q = _mm512_fmadd_ps(r, q, one);
    q = _mm512_mul_ps(r, q);
    s = _mm512_castsi512_ps(_mm512_slli_epi32(_mm512_add_epi32(ki, _mm512_set1_epi32((int)(127u - 0x4B400000u))), 23));
    m = _mm512_fmadd_ps(s, q, _mm512_sub_ps(s, one));
    t = _mm512_div_ps(m, _mm512_add_ps(m, _mm512_set1_ps(2.0f)));
    /* copysign: t >= 0 or NaN; x's sign bit onto it */
    return _mm512_castsi512_ps(_mm512_or_si512(_mm512_castps_si512(t), _mm512_andnot_si512(abs_mask, xi)));
}

/* 32 floats per iteration (two independent halves), then 16, then a masked tail; `rows` rows of
 * n values `stride` floats apart */
__attribute__((target("avx512f"))) static void tanh_avx512(const float *restrict in, float *restrict out, size_t n,
                                                         int rows, size_t stride)
{
    int row;
    for (row = 0; row < rows; ++row, in += stride, out += stride) {
        size_t i = 0;
        for (; i + 32 <= n; i += 32) {
            const __m512 a = _mm512_loadu_ps(in + i), b = _mm512_loadu_ps(in + i + 16);
            _mm512_storeu_ps(out + i, tanh16_avx512(a));
            _mm512_storeu_ps(out + i + 16, tanh16_avx512(b));
        }
        for (; i < n; i += 16) {
            const __mmask16 lanes = n - i >= 16 ? (__mmask16)0xFFFF : (__mmask16)((1u << (n - i)) - 1u);
            _mm512_mask_storeu_ps(out + i, lanes, tanh16_avx512(_mm512_maskz_loadu_ps(lanes, in + i)));
        }
    }
}
#endif

#if TC_HAVE_AVX2_KERNEL
/* The bf16 kernel's tanh in AVX-512 intrinsics, 16 lanes, shortened to what a bfloat16 input
 * needs: x clamped to [-5.5, 5.5], then x P(x^2) / Q(x^2) with P quadratic and Q cubic in x^2
 * (a rational fitted to the relative error of tanh on [0, 5.5]: below 4.1e-6 in float64), the
 * division by vrcp14ps (relative error below 2^-14); beyond 5.5 exactly +-1 (tanh(5.5) is
 * 1 - 3.3e-5). Relative error below 1e-4, 20 x below the bfloat16 rounding of the next layer's
 * input (half an ulp, 2e-3; the test bounds it). 15 operations per 16 values (the exp-based
 * formula took 20). NaN stays NaN (vmaxps / vminps return their second operand, x, when it is
 * NaN), +-inf gives +-1, -0 stays -0. */
#define TANH_BF16_CLAMP 5.5f
#define TANH_BF16_A0 0.999995975f
#define TANH_BF16_A1 0.115750623f
#define TANH_BF16_A2 0.00157607086f
#define TANH_BF16_B1 0.449054322f
#define TANH_BF16_B2 0.0179644200f
#define TANH_BF16_B3 6.02902057e-05f

__attribute__((target("avx512f"))) static inline __m512 tanh16_bf16(__m512 x)
{
    const __m512 c = _mm512_set1_ps(TANH_BF16_CLAMP), one = _mm512_set1_ps(1.0f);
    const __m512i sign = _mm512_set1_epi32((int)0x80000000u);
    const __m512 xc = _mm512_min_ps(c, _mm512_max_ps(_mm512_set1_ps(-TANH_BF16_CLAMP), x));
    const __m512 x2 = _mm512_mul_ps(xc, xc);
    const __mmask16 beyond = _mm512_cmp_ps_mask(_mm512_castsi512_ps(_mm512_andnot_si512(sign, _mm512_castps_si512(x))),
                                                c, _CMP_GT_OQ);
    __m512 p = _mm512_fmadd_ps(_mm512_set1_ps(TANH_BF16_A2), x2, _mm512_set1_ps(TANH_BF16_A1));
    __m512 q = _mm512_fmadd_ps(_mm512_set1_ps(TANH_BF16_B3), x2, _mm512_set1_ps(TANH_BF16_B2));
    p = _mm512_mul_ps(_mm512_fmadd_ps(p, x2, _mm512_set1_ps(TANH_BF16_A0)), xc);
    q = _mm512_fmadd_ps(_mm512_fmadd_ps(q, x2, _mm512_set1_ps(TANH_BF16_B1)), x2, one);
    p = _mm512_mul_ps(p, _mm512_rcp14_ps(q));
    /* beyond the clamp: 1 with x's sign (sign ? x : one, bit by bit) */
    return _mm512_mask_mov_ps(p, beyond, _mm512_castsi512_ps(_mm512_ternarylogic_epi32(
                                             _mm512_castps_si512(one), _mm512_castps_si512(x), sign, 0xD8)));
}

__attribute__((target("avx512f"))) static void tanh_f32_avx512(const float *restrict in, float *restrict out,
                                                              size_t n, int rows, size_t stride)
{
    size_t i;
    int row;
    for (row = 0; row < rows; ++row, in += stride, out += stride)
        for (i = 0; i < n; i += 16) {
            const __mmask16 lanes = n - i >= 16 ? (__mmask16)0xFFFF : (__mmask16)((1u << (n - i)) - 1u);
            _mm512_mask_storeu_ps(out + i, lanes, tanh16_bf16(_mm512_maskz_loadu_ps(lanes, in + i)));
        }
}
#endif

/* tanh32 over `rows` rows of n values `stride` floats apart, with the widest vectors
 * `kernel` allows (the same bits); one dispatch per layer of a block, not per row */
static void tanh_fast(const float *in, float *out, size_t n, int rows, size_t stride, int kernel)
{
    size_t i;
    int r;
#if TC_HAVE_AVX2_KERNEL
    if (in != out && kernel >= TC_KERNEL_AVX512 && __builtin_cpu_supports("avx512f")) {
        tanh_avx512(in, out, n, rows, stride);
        return;
    }
    if (in != out && kernel >= TC_KERNEL_AVX2 && __builtin_cpu_supports("avx2") && __builtin_cpu_supports("fma")) {
        tanh_avx2(in, out, n, rows, stride);
        return;
    }
#endif
    (void)kernel;
    for (r = 0; r < rows; ++r, in += stride, out += stride)
        for (i = 0; i < n; ++i) out[i] = tanh32(in[i]);
}

void tc_tanh_f32(const float *in, float *out, size_t n)
{
    if (in == NULL || out == NULL) return;
    tanh_fast(in, out, n, 1, 0, TC_KERNEL_AVX512);
}

/* the bf16 kernel's tanh over `rows` rows of n values `stride` floats apart: AVX-512 where the
 * CPU has it (the bf16 and int8 kernels need it anyway), else the float32 path's tanh (tanh32,
 * within 3 ulps: more than a bfloat16 input needs; only tc_tanh_f32_bf16 gets there, as both
 * kernels are refused without AVX-512); `in` and `out` do not overlap */
static void tanh_bf16(const float *in, float *out, size_t n, int rows, size_t stride)
{
#if TC_HAVE_AVX2_KERNEL
    if (__builtin_cpu_supports("avx512f")) {
        tanh_f32_avx512(in, out, n, rows, stride);
        return;
    }
#endif
    tanh_fast(in, out, n, rows, stride, TC_KERNEL_AVX512);
}

void tc_tanh_f32_bf16(const float *in, float *out, size_t n)
{
    if (in == NULL || out == NULL || in == out) return;
    tanh_bf16(in, out, n, 1, 0);
}

/* dst = tanh(src) over `rows` rows of n values `stride` floats apart, the two not overlapping */
static void tanh_rows(const float *restrict src, float *restrict dst, size_t n, int rows, size_t stride, int fast,
                      int kernel)
{
    size_t i;
    int r;
    if (fast && (kernel == TC_KERNEL_BF16 || kernel == TC_KERNEL_INT8)) {
        tanh_bf16(src, dst, n, rows, stride);
        return;
    }
    if (fast) {
        tanh_fast(src, dst, n, rows, stride, kernel);
        return;
    }
    for (r = 0; r < rows; ++r, src += stride, dst += stride)
        for (i = 0; i < n; ++i) dst[i] = tanhf(src[i]);
}

/* The network's input row before normalisation: the features of the current and past pairs,
 * through the model's input table (input_src: the state below n, the past pairs below
 * rollout_dim, the action above) */
static void input_features(const TcModel *md, const float *x, const float *a, const float *past, float *in)
{
    const int d = md->input_dim, n = md->n, S = md->rollout_dim;
    int i;
    for (i = 0; i < d; ++i) {
        const int src = md->input_src[i];
        const float val = src < n ? x[src] : src < S ? past[src - n] : a[src - S];
        in[i] = md->inputs_identity ? val : feature_f32(md->input_op[i], val);
    }
}

/* input_features for the B rows of a block: row r's state and past pairs at x + r * x_stride, its
 * action at act + r * TC_MAX_M, its inputs into X's row r */
static void input_features_block(const TcModel *md, int B, const float *x, size_t x_stride, const float *act,
                                 float *X, int kernel)
{
    int r;
#if TC_HAVE_AVX2_KERNEL
    /* sin / cos features: input by input over the block's rows, eight lanes at a time (the same
     * bits as feature_f32); an input of the angle the previous one took reuses its sin and cos */
    if (!md->inputs_identity && kernel >= TC_KERNEL_AVX512 && __builtin_cpu_supports("avx512f")) {
        const int S = md->rollout_dim; /* below S: the row's state and past pairs */
        float ang[TC_BLOCK], sn[TC_BLOCK], cs[TC_BLOCK];
        int i, last = -1;
        for (i = 0; i < md->input_dim; ++i) {
            const int src = md->input_src[i], op = md->input_op[i];
            for (r = 0; r < B; ++r) {
                const float *xr = x + (size_t)r * x_stride;
                ang[r] = src < S ? xr[src] : act[(size_t)r * TC_MAX_M + src - S];
            }
            if (op == TC_FEAT_ID) {
                for (r = 0; r < B; ++r) X[(size_t)r * TC_STRIDE + i] = ang[r];
                continue;
            }
            if (src != last)
                sincos_rows_avx512(ang, sn, cs, B);
            last = src;
            for (r = 0; r < B; ++r) X[(size_t)r * TC_STRIDE + i] = op == TC_FEAT_SIN ? sn[r] : cs[r];
        }
        return;
    }
#endif
    (void)kernel;
    for (r = 0; r < B; ++r) {
        const float *xr = x + (size_t)r * x_stride;
        input_features(md, xr, act + (size_t)r * TC_MAX_M, xr + md->n, X + (size_t)r * TC_STRIDE);
    }
}

/* (in - mean) / std over `rows` rows `stride` floats apart: the same IEEE operations at any
 * vector width (a division per input was most of the input's cost in scalar code) */
static inline void normalise_body(const TcModel *md, float *restrict in, int rows, size_t stride)
{
    const float *restrict mean = md->input_mean, *restrict sd = md->input_std;
    const int d = md->input_dim;
    int r, i;
    for (r = 0; r < rows; ++r) {
        float *restrict row = in + (size_t)r * stride;
        for (i = 0; i < d; ++i) row[i] = (row[i] - mean[i]) / sd[i];
    }
}

#if TC_HAVE_AVX2_KERNEL
__attribute__((target("avx512f"))) static void normalise_avx512(const TcModel *md, float *in, int rows, size_t stride)
{
    normalise_body(md, in, rows, stride);
}
#endif

static void normalise(const TcModel *md, float *in, int rows, size_t stride, int kernel)
{
#if TC_HAVE_AVX2_KERNEL
    if (kernel >= TC_KERNEL_AVX512 && __builtin_cpu_supports("avx512f")) {
        normalise_avx512(md, in, rows, stride);
        return;
    }
#endif
    (void)kernel;
    normalise_body(md, in, rows, stride);
}

#if TC_HAVE_AVX2_KERNEL
/* input_features_block and normalise in one AVX-512 pass, for a model whose inputs are the
 * rollout row's values as they are (no sin / cos), at most 32 of them from a row of at most 32
 * floats: each row's state and past pairs in two registers, its actions in a third, the inputs
 * picked out by two permutes per 16 inputs (the table, input_src, turned into lane indices
 * once per block), then (v - mean) / std as normalise_body computes it (the same bits). */
static int inputs_permutable(const TcModel *md)
{
    return md->inputs_identity && md->input_dim <= 32 && md->rollout_dim <= 32 && md->m <= 16;
}

/* inputs_block_avx512's lane tables, made once per block */
typedef struct {
    __m512i lane[2];
    __m512 mean[2], sd[2];
    __mmask16 from_act[2], lanes[2], row_lo, row_hi, act_lanes;
    int nv;
} InputLanes;

__attribute__((target("avx512f"), always_inline)) static inline void input_lanes(const TcModel *md, InputLanes *L)
{
    const int d = md->input_dim, S = md->rollout_dim;
    int32_t idx[32] = {0};
    int i, v;
    L->nv = (d + 15) / 16;
    L->row_lo = S >= 16 ? (__mmask16)0xFFFF : (__mmask16)((1u << S) - 1u);
    L->row_hi = S > 16 ? (__mmask16)((1u << (S - 16)) - 1u) : 0;
    L->act_lanes = (__mmask16)((1u << md->m) - 1u);
    L->from_act[0] = L->from_act[1] = 0;
    for (i = 0; i < d; ++i) {
        const int src = md->input_src[i];
        idx[i] = src < S ? src : src - S;
        if (src >= S) L->from_act[i / 16] |= (__mmask16)(1u << (i % 16));
    }
    for (v = 0; v < L->nv; ++v) {
        const int left = d - 16 * v;
        L->lanes[v] = left >= 16 ? (__mmask16)0xFFFF : (__mmask16)((1u << left) - 1u);
        L->lane[v] = _mm512_loadu_si512((const void *)(idx + 16 * v));
        L->mean[v] = _mm512_maskz_loadu_ps(L->lanes[v], md->input_mean + 16 * v);
        L->sd[v] = _mm512_mask_loadu_ps(_mm512_set1_ps(1.0f), L->lanes[v], md->input_std + 16 * v);
    }
}

/* one row's normalised inputs, 16 per vector (the lanes past input_dim 0) */
__attribute__((target("avx512f"), always_inline)) static inline void input_vectors(const InputLanes *L, const float *xr,
                                                                                  const float *ar, __m512 *out)
{
    const __m512 lo = _mm512_maskz_loadu_ps(L->row_lo, xr), hi = _mm512_maskz_loadu_ps(L->row_hi, xr + 16);
    const __m512 a = _mm512_maskz_loadu_ps(L->act_lanes, ar);
    int v;
    for (v = 0; v < L->nv; ++v) {
        __m512 in = _mm512_permutex2var_ps(lo, L->lane[v], hi);
        in = _mm512_mask_permutexvar_ps(in, L->from_act[v], L->lane[v], a);
        out[v] = _mm512_maskz_div_ps(L->lanes[v], _mm512_sub_ps(in, L->mean[v]), L->sd[v]);
    }
}

__attribute__((target("avx512f"))) static void inputs_block_avx512(const TcModel *md, int B, const float *x,
                                                                  size_t x_stride, const float *act, float *X)
{
    InputLanes L;
    __m512 in[2];
    int v, r;
    input_lanes(md, &L);
    for (r = 0; r < B; ++r) {
        input_vectors(&L, x + (size_t)r * x_stride, act + (size_t)r * TC_MAX_M, in);
        for (v = 0; v < L.nv; ++v) _mm512_mask_storeu_ps(X + (size_t)r * TC_STRIDE + 16 * v, L.lanes[v], in[v]);
    }
}
#endif

/* The network's input row (features of the current and past pairs, normalised) into in[]. */
static void input_row(const TcModel *md, const float *x, const float *a, const float *past, float *in)
{
    input_features(md, x, a, past, in);
    normalise_body(md, in, 1, 0);
}

/* x_next from the network's output row (residual, integrated and planar kinematics). */
static void output_row_sc(const TcModel *md, const float *x, const float *net, float *x_next, float s, float c)
{
    int j;
    for (j = 0; j < md->n_predicted; ++j) {
        int s = md->predicted[j];
        float delta = net[j] * md->output_std[j] + md->output_mean[j];
        x_next[s] = x[s] + delta;
    }
    for (j = 0; j < md->n_integrated; ++j) {
        int p = md->integrated[j][0], r = md->integrated[j][1];
        x_next[p] = x[p] + x[r] * md->dt_f;
    }
    if (md->has_planar) {
        const int *P = md->planar;
        float vx = x[P[0]], vy = x[P[1]], r = x[P[2]], yaw = x[P[5]];
        x_next[P[3]] = x[P[3]] + (c * vx - s * vy) * md->dt_f;
        x_next[P[4]] = x[P[4]] + (s * vx + c * vy) * md->dt_f;
        x_next[P[5]] = yaw + r * md->dt_f;
    }
}

/* output_row_sc with the yaw's sin and cos computed here (the row path) */
static void output_row(const TcModel *md, const float *x, const float *net, float *x_next)
{
    float s = 0.0f, c = 1.0f;
    if (md->has_planar)
        sincos_of_f32(x[md->planar[5]], &s, &c);
    output_row_sc(md, x, net, x_next, s, c);
}

/* x [n], a [m], past [H-1][n+m] (NULL for H = 1) -> x_next [n]. */
void tc_model_predict_row_f32(const TcModel *md, const float *x, const float *a, const float *past,
                              float *x_next, float *scratch, int fast_tanh)
{
    float *in = scratch, *out = scratch + TC_MAX_WIDTH;
    int i, j, l;
    input_row(md, x, a, past, in);
    for (l = 0; l <= md->n_hidden; ++l) {
        const int w_in = md->widths[l], w_out = md->widths[l + 1];
        const float *Wt = md->Wt[l];
        for (j = 0; j < w_out; ++j)
            out[j] = md->b[l][j];
        for (i = 0; i < w_in; ++i) {
            const float zi = in[i];
            const float *row = Wt + (size_t)i * (size_t)w_out;
            for (j = 0; j < w_out; ++j)
                out[j] += zi * row[j];
        }
        if (l < md->n_hidden)
            tanh_rows(out, in, (size_t)w_out, 1, 0, fast_tanh, TC_KERNEL_DEFAULT);
    }
    output_row(md, x, out, x_next);
}

/* Y [B][w_out] = bias + X [B][w_in] Wt [w_in][w_out], each output summed as the row path sums it
 * (bias first, then i = 0, 1, ...; separate multiply and add, so the sums are bit-identical).
 * With SSE2 (every x86-64), four rows by eight columns are held in eight registers across the i
 * loop, the weights of row i read once per four rows; elsewhere, and for the rows and columns
 * left over, plain loops in the same order. */
#if TC_HAVE_AVX2_KERNEL
/* Four rows by sixteen columns in eight 256-bit registers; returns the rows it did (a multiple
 * of four), the columns past the last multiple of 16 left to the caller's kernel (*j_done). */
__attribute__((target("avx2"))) static int layer_block_avx2(int B, int w_in, int w_out, const float *X,
                                                            const float *Wt, const float *bias, float *Y,
                                                            int *j_done)
{
    int r = 0, i, j = 0;
    for (; r + 4 <= B; r += 4) {
        const float *x0 = X + (size_t)r * TC_STRIDE, *x1 = x0 + TC_STRIDE, *x2 = x1 + TC_STRIDE,
                    *x3 = x2 + TC_STRIDE;
        float *y0 = Y + (size_t)r * TC_STRIDE, *y1 = y0 + TC_STRIDE, *y2 = y1 + TC_STRIDE,
              *y3 = y2 + TC_STRIDE;
        for (j = 0; j + 16 <= w_out; j += 16) {
            const __m256 b0 = _mm256_loadu_ps(bias + j), b1 = _mm256_loadu_ps(bias + j + 8);
            __m256 a00 = b0, a01 = b1, a10 = b0, a11 = b1, a20 = b0, a21 = b1, a30 = b0, a31 = b1;
            const float *w = Wt + j;
            for (i = 0; i < w_in; ++i, w += w_out) {
                const __m256 w0 = _mm256_loadu_ps(w), w1 = _mm256_loadu_ps(w + 8);
                __m256 v = _mm256_set1_ps(x0[i]);
                a00 = _mm256_add_ps(a00, _mm256_mul_ps(v, w0));
                a01 = _mm256_add_ps(a01, _mm256_mul_ps(v, w1));
                v = _mm256_set1_ps(x1[i]);
                a10 = _mm256_add_ps(a10, _mm256_mul_ps(v, w0));
                a11 = _mm256_add_ps(a11, _mm256_mul_ps(v, w1));
                v = _mm256_set1_ps(x2[i]);
                a20 = _mm256_add_ps(a20, _mm256_mul_ps(v, w0));
                a21 = _mm256_add_ps(a21, _mm256_mul_ps(v, w1));
                v = _mm256_set1_ps(x3[i]);
                a30 = _mm256_add_ps(a30, _mm256_mul_ps(v, w0));
                a31 = _mm256_add_ps(a31, _mm256_mul_ps(v, w1));
            }
            _mm256_storeu_ps(y0 + j, a00); _mm256_storeu_ps(y0 + j + 8, a01);
            _mm256_storeu_ps(y1 + j, a10); _mm256_storeu_ps(y1 + j + 8, a11);
            _mm256_storeu_ps(y2 + j, a20); _mm256_storeu_ps(y2 + j + 8, a21);
            _mm256_storeu_ps(y3 + j, a30); _mm256_storeu_ps(y3 + j + 8, a31);
        }
    }
    *j_done = w_out - w_out % 16;
    return r;
}
#endif

#if TC_HAVE_AVX2_KERNEL
/* Four rows by 32 columns in eight 512-bit registers: the AVX2 kernel twice as wide, the same
 * operations per output in the same order (the same bits). The columns past the last multiple
 * of 32 are left to the caller's kernels (*j_done). */
__attribute__((target("avx512f"))) static int layer_block_avx512(int B, int w_in, int w_out, const float *X,
                                                                 const float *Wt, const float *bias, float *Y,
                                                                 int *j_done)
{
    int r = 0, i, j = 0;
    for (; r + 4 <= B; r += 4) {
        const float *x0 = X + (size_t)r * TC_STRIDE, *x1 = x0 + TC_STRIDE, *x2 = x1 + TC_STRIDE,
                    *x3 = x2 + TC_STRIDE;
        float *y0 = Y + (size_t)r * TC_STRIDE, *y1 = y0 + TC_STRIDE, *y2 = y1 + TC_STRIDE,
              *y3 = y2 + TC_STRIDE;
        for (j = 0; j + 32 <= w_out; j += 32) {
            const __m512 b0 = _mm512_loadu_ps(bias + j), b1 = _mm512_loadu_ps(bias + j + 16);
            __m512 a00 = b0, a01 = b1, a10 = b0, a11 = b1, a20 = b0, a21 = b1, a30 = b0, a31 = b1;
            const float *w = Wt + j;
            for (i = 0; i < w_in; ++i, w += w_out) {
                const __m512 w0 = _mm512_loadu_ps(w), w1 = _mm512_loadu_ps(w + 16);
                __m512 v = _mm512_set1_ps(x0[i]);
                a00 = _mm512_add_ps(a00, _mm512_mul_ps(v, w0));
                a01 = _mm512_add_ps(a01, _mm512_mul_ps(v, w1));
                v = _mm512_set1_ps(x1[i]);
                a10 = _mm512_add_ps(a10, _mm512_mul_ps(v, w0));
                a11 = _mm512_add_ps(a11, _mm512_mul_ps(v, w1));
                v = _mm512_set1_ps(x2[i]);
                a20 = _mm512_add_ps(a20, _mm512_mul_ps(v, w0));
                a21 = _mm512_add_ps(a21, _mm512_mul_ps(v, w1));
                v = _mm512_set1_ps(x3[i]);
                a30 = _mm512_add_ps(a30, _mm512_mul_ps(v, w0));
                a31 = _mm512_add_ps(a31, _mm512_mul_ps(v, w1));
            }
            _mm512_storeu_ps(y0 + j, a00); _mm512_storeu_ps(y0 + j + 16, a01);
            _mm512_storeu_ps(y1 + j, a10); _mm512_storeu_ps(y1 + j + 16, a11);
            _mm512_storeu_ps(y2 + j, a20); _mm512_storeu_ps(y2 + j + 16, a21);
            _mm512_storeu_ps(y3 + j, a30); _mm512_storeu_ps(y3 + j + 16, a31);
        }
    }
    *j_done = w_out - w_out % 32;
    return r;
}

/* TC_KERNEL_BF16 (hidden-to-hidden layers, w_in and w_out multiples of 32): the layer's float
 * input rows rounded to bfloat16 (round to nearest even) into Xb, the rows past B up to a
 * multiple of four zeros. */
__attribute__((target("avx512f,avx512bw,avx512bf16"))) static void rows_to_bf16(int B, int w_in, const float *X,
                                                                                uint16_t *Xb)
{
    const int B4 = (B + 3) & ~3;
    int r, i;
    for (r = 0; r < B4; ++r) {
        uint16_t *xb = Xb + (size_t)r * TC_STRIDE;
        if (r < B) {
            const float *xr = X + (size_t)r * TC_STRIDE;
            for (i = 0; i < w_in; i += 32) {
                const __m512bh h = _mm512_cvtne2ps_pbh(_mm512_loadu_ps(xr + i + 16), _mm512_loadu_ps(xr + i));
                _mm512_storeu_si512((void *)(xb + i), (__m512i)h);
            }
        } else {
            memset(xb, 0, sizeof(uint16_t) * (size_t)w_in);
        }
    }
}

/* What bf16_gemm does with a layer's sums: hand them on as they are (float rows), through the
 * bf16 kernel's tanh (float rows, for a float32 layer next), or through that tanh rounded to
 * bfloat16 (the next bf16 layer's input rows: no float pass in between) */
enum { BF16_SUMS = 0, BF16_TANH = 1, BF16_TANH_BF16 = 2 };

/* Rows r..r+3, columns j..j+16 NV of bias + Xb Wbf: one float32 accumulator per row and 16
 * columns, each step adding the exact products of one pair of inputs (vdpbf16ps), the pairs in
 * order; then `out` (above) into Y or Yb. NV (2 or 4) is a constant where this is inlined. */
__attribute__((target("avx512f,avx512bw,avx512bf16"), always_inline)) static inline void
bf16_tile(const int NV, int w_in, int w_out, int r, int j, const uint16_t *Xb, const uint16_t *Wbf,
          const float *bias, int out, float *Y, uint16_t *Yb)
{
    __m512 acc[4][4];
    const uint16_t *w = Wbf + (size_t)j * 2;
    const int pairs = w_in / 2;
    int i, c, q;
    for (c = 0; c < NV; ++c) {
        const __m512 b = _mm512_loadu_ps(bias + j + 16 * c);
        for (q = 0; q < 4; ++q) acc[q][c] = b;
    }
    for (i = 0; i < pairs; ++i, w += (size_t)w_out * 2) {
        __m512bh wv[4];
        for (c = 0; c < NV; ++c) wv[c] = (__m512bh)_mm512_loadu_si512((const void *)(w + 32 * c));
        for (q = 0; q < 4; ++q) {
            uint32_t p;
            __m512bh v;
            memcpy(&p, Xb + (size_t)(r + q) * TC_STRIDE + 2 * (size_t)i, sizeof p);
            v = (__m512bh)_mm512_set1_epi32((int)p);
            for (c = 0; c < NV; ++c) acc[q][c] = _mm512_dpbf16_ps(acc[q][c], v, wv[c]);
        }
    }
    for (q = 0; q < 4; ++q) {
        if (out == BF16_TANH_BF16) {
            uint16_t *yb = Yb + (size_t)(r + q) * TC_STRIDE + j;
            for (c = 0; c < NV; c += 2) {
                const __m512bh h = _mm512_cvtne2ps_pbh(tanh16_bf16(acc[q][c + 1]), tanh16_bf16(acc[q][c]));
                _mm512_storeu_si512((void *)(yb + 16 * c), (__m512i)h);
            }
        } else {
            float *y = Y + (size_t)(r + q) * TC_STRIDE + j;
            for (c = 0; c < NV; ++c)
                _mm512_storeu_ps(y + 16 * c, out == BF16_TANH ? tanh16_bf16(acc[q][c]) : acc[q][c]);
        }
    }
}

/* One bf16 layer over the block's B rows (Xb from rows_to_bf16 or from the previous layer's
 * BF16_TANH_BF16, rows padded to a multiple of four): tiles of four rows by 64 columns (16
 * accumulators, four weight vectors per pair of inputs), the last 32 columns of an odd count of
 * 32 by 32. Not the float32 kernels' bits: an opt-in precision (tests/test_native_controller.py
 * bounds its error against float32). The tanh, where fused here, is tanh_f32_avx512's to the bit. */
__attribute__((target("avx512f,avx512bw,avx512bf16"))) static void bf16_layer_block(int B, int w_in, int w_out,
                                                                                    const uint16_t *Xb,
                                                                                    const uint16_t *Wbf,
                                                                                    const float *bias, int out,
                                                                                    float *Y, uint16_t *Yb)
{
    const int B4 = (B + 3) & ~3;
    int r, j;
    for (r = 0; r < B4; r += 4) {
        for (j = 0; j + 64 <= w_out; j += 64)
            bf16_tile(4, w_in, w_out, r, j, Xb, Wbf, bias, out, Y, Yb);
        if (j < w_out)
            bf16_tile(2, w_in, w_out, r, j, Xb, Wbf, bias, out, Y, Yb);
    }
}
#endif

/* TC_KERNEL_INT8's inputs: tanh(x) as the unsigned byte 127 tanh(x) + 128 rounded to nearest
 * (even), i.e. tanh on a grid of 1/127. The tanh is a clamped rational made for that grid:
 * x P(x^2) / Q(x^2), P and Q quadratic, fitted for the absolute error on [0, 5.5] (7.4e-5 in
 * float32, 50 x below the grid's half step of 3.9e-3; beyond 5.5 it is its value there, 1 +
 * 4e-5, byte 255), the division by vrcp14ps, 127 folded into P and 128 into the last
 * multiply-add: 11 operations per 16 values against 20 for bf16's tanh and the conversion. A NaN
 * gives a byte like any other input (255 on the Zen 4 measured): the int8 kernel carries no NaN
 * through its hidden layers. */
#define TANH_INT_CLAMP 5.5f
#define TANH_INT_A0 0.9996853470802307f
#define TANH_INT_A1 0.10005246847867966f
#define TANH_INT_A2 0.0006084119668230414f
#define TANH_INT_B1 0.4325438439846039f
#define TANH_INT_B2 0.012153343297541142f

__attribute__((target("avx512f,avx512dq"))) static inline __m128i tanh_u8_16(__m512 x)
{
    /* x's sign times min(|x|, the clamp) in one vrangeps (imm 2: the smaller absolute value, the
     * first operand's sign) */
    const __m512 xc = _mm512_range_ps(x, _mm512_set1_ps(TANH_INT_CLAMP), 2);
    const __m512 x2 = _mm512_mul_ps(xc, xc);
    const __m512 p = _mm512_mul_ps(_mm512_fmadd_ps(_mm512_fmadd_ps(_mm512_set1_ps(127.0f * TANH_INT_A2), x2,
                                                                   _mm512_set1_ps(127.0f * TANH_INT_A1)),
                                                   x2, _mm512_set1_ps(127.0f * TANH_INT_A0)),
                                   xc);
    const __m512 q = _mm512_fmadd_ps(_mm512_fmadd_ps(_mm512_set1_ps(TANH_INT_B2), x2, _mm512_set1_ps(TANH_INT_B1)), x2,
                                     _mm512_set1_ps(1.0f));
    const __m512 v = _mm512_fmadd_ps(p, _mm512_rcp14_ps(q), _mm512_set1_ps(128.0f));
    return _mm512_cvtepi32_epi8(_mm512_cvtps_epi32(v));
}
/* tanh_u8_16's rational as floats, the int8 kernel's tanh before its float output layer: absolute
 * error 7.4e-5 (the bf16 kernel's tanh: relative 5.7e-5, 15 operations against 9). A NaN gives a
 * number like any other input. */
__attribute__((target("avx512f,avx512dq"))) static inline __m512 tanh16_int(__m512 x)
{
    const __m512 xc = _mm512_range_ps(x, _mm512_set1_ps(TANH_INT_CLAMP), 2);
    const __m512 x2 = _mm512_mul_ps(xc, xc);
    const __m512 p = _mm512_mul_ps(_mm512_fmadd_ps(_mm512_fmadd_ps(_mm512_set1_ps(TANH_INT_A2), x2,
                                                                   _mm512_set1_ps(TANH_INT_A1)),
                                                   x2, _mm512_set1_ps(TANH_INT_A0)),
                                   xc);
    const __m512 q = _mm512_fmadd_ps(_mm512_fmadd_ps(_mm512_set1_ps(TANH_INT_B2), x2, _mm512_set1_ps(TANH_INT_B1)), x2,
                                     _mm512_set1_ps(1.0f));
    return _mm512_mul_ps(p, _mm512_rcp14_ps(q));
}

/* tanh_u8_16 over the block's B rows of w_in floats (a multiple of 16) into bytes, the rows past
 * B up to a multiple of four the byte of 0 */
__attribute__((target("avx512f,avx512dq"))) static void rows_tanh_u8(int B, int w_in, const float *X, uint8_t *Xu)
{
    const int B4 = (B + 3) & ~3;
    int r, i;
    for (r = 0; r < B4; ++r) {
        uint8_t *xu = Xu + (size_t)r * TC_STRIDE;
        if (r < B) {
            const float *xr = X + (size_t)r * TC_STRIDE;
            for (i = 0; i < w_in; i += 16)
                _mm_storeu_si128((__m128i *)(void *)(xu + i), tanh_u8_16(_mm512_loadu_ps(xr + i)));
        } else {
            memset(xu, 128, (size_t)w_in);
        }
    }
}

void tc_tanh_u8(const float *in, uint8_t *out, size_t n)
{
    float pad[16];
    uint8_t bytes[16];
    size_t i;
    if (in == NULL || out == NULL || !tc_kernel_available(TC_KERNEL_INT8))
        return;
    for (i = 0; i < n; i += 16) {
        const size_t k = n - i < 16 ? n - i : 16;
        memset(pad, 0, sizeof pad);
        memcpy(pad, in + i, k * sizeof(float));
        rows_tanh_u8(1, 16, pad, bytes);
        memcpy(out + i, bytes, k);
    }
}

/* The integer tiles of TC_KERNEL_INT8: rows r..r+3 by 64 columns, 16 int32 accumulators, each
 * step adding the exact products of 32 bits of a row's inputs (broadcast) with the step's weights
 * for those columns: four unsigned bytes times four signed ones (vpdpbusd, the hidden layers) or
 * two int16 times two int16 (vpdpwssd, the first layer), the steps in order. In assembly: GCC
 * kept moving the accumulators between registers, or spilling the weight vectors, whatever the C
 * looked like. acc[4 q + c]: row q, columns 16 c .., starting at init[16 c ..] (and stored there
 * at the end); steps >= 1; the rows x_stride bytes apart. One body for both: the instruction is
 * the macro's parameter. */
#define INT_LOOP(NAME, INSN)                                                                        \
    __attribute__((target("avx512f,avx512vnni"))) static void NAME(__m512i *acc, const int32_t *init,       \
                                                                   const void *w, size_t w_step,          \
                                                                   const void *x0, size_t x_stride,       \
                                                                   long steps)                            \
    {                                                                                                \
        const char *x1 = (const char *)x0 + x_stride, *x2 = x1 + x_stride, *x3 = x2 + x_stride;      \
        __asm__ volatile(                                                                            \
            "vmovdqu64 0(%[init]), %%zmm0\n\t"                                                              \
            "vmovdqu64 64(%[init]), %%zmm1\n\t"                                                             \
            "vmovdqu64 128(%[init]), %%zmm2\n\t"                                                            \
            "vmovdqu64 192(%[init]), %%zmm3\n\t"                                                            \
            "vmovdqa64 %%zmm0, %%zmm4\n\t"                                                                  \
            "vmovdqa64 %%zmm1, %%zmm5\n\t"                                                                  \
            "vmovdqa64 %%zmm2, %%zmm6\n\t"                                                                  \
            "vmovdqa64 %%zmm3, %%zmm7\n\t"                                                                  \
            "vmovdqa64 %%zmm0, %%zmm8\n\t"                                                                  \
            "vmovdqa64 %%zmm1, %%zmm9\n\t"                                                                  \
            "vmovdqa64 %%zmm2, %%zmm10\n\t"                                                                 \
            "vmovdqa64 %%zmm3, %%zmm11\n\t"                                                                 \
            "vmovdqa64 %%zmm0, %%zmm12\n\t"                                                                 \
            "vmovdqa64 %%zmm1, %%zmm13\n\t"                                                                 \
            "vmovdqa64 %%zmm2, %%zmm14\n\t"                                                                 \
            "vmovdqa64 %%zmm3, %%zmm15\n\t"                                                                 \
            "1:\n\t"                                                                                        \
            "vmovdqu64 0(%[w]), %%zmm16\n\t"                                                                \
            "vmovdqu64 64(%[w]), %%zmm17\n\t"                                                               \
            "vmovdqu64 128(%[w]), %%zmm18\n\t"                                                              \
            "vmovdqu64 192(%[w]), %%zmm19\n\t"                                                              \
            "add %[ws], %[w]\n\t"                                                                           \
            "vpbroadcastd (%[x0]), %%zmm20\n\t"                                                             \
            INSN " %%zmm16, %%zmm20, %%zmm0\n\t"                                                            \
            INSN " %%zmm17, %%zmm20, %%zmm1\n\t"                                                            \
            INSN " %%zmm18, %%zmm20, %%zmm2\n\t"                                                            \
            INSN " %%zmm19, %%zmm20, %%zmm3\n\t"                                                            \
            "vpbroadcastd (%[x1]), %%zmm20\n\t"                                                             \
            INSN " %%zmm16, %%zmm20, %%zmm4\n\t"                                                            \
            INSN " %%zmm17, %%zmm20, %%zmm5\n\t"                                                            \
            INSN " %%zmm18, %%zmm20, %%zmm6\n\t"                                                            \
            INSN " %%zmm19, %%zmm20, %%zmm7\n\t"                                                            \
            "vpbroadcastd (%[x2]), %%zmm20\n\t"                                                             \
            INSN " %%zmm16, %%zmm20, %%zmm8\n\t"                                                            \
            INSN " %%zmm17, %%zmm20, %%zmm9\n\t"                                                            \
            INSN " %%zmm18, %%zmm20, %%zmm10\n\t"                                                           \
            INSN " %%zmm19, %%zmm20, %%zmm11\n\t"                                                           \
            "vpbroadcastd (%[x3]), %%zmm20\n\t"                                                             \
            INSN " %%zmm16, %%zmm20, %%zmm12\n\t"                                                           \
            INSN " %%zmm17, %%zmm20, %%zmm13\n\t"                                                           \
            INSN " %%zmm18, %%zmm20, %%zmm14\n\t"                                                           \
            INSN " %%zmm19, %%zmm20, %%zmm15\n\t"                                                           \
            "add $4, %[x0]\n\t"                                                                             \
            "add $4, %[x1]\n\t"                                                                             \
            "add $4, %[x2]\n\t"                                                                             \
            "add $4, %[x3]\n\t"                                                                             \
            "dec %[n]\n\t"                                                                                  \
            "jnz 1b\n\t"                                                                                    \
            "vmovdqu64 %%zmm0, 0(%[acc])\n\t"                                                               \
            "vmovdqu64 %%zmm1, 64(%[acc])\n\t"                                                              \
            "vmovdqu64 %%zmm2, 128(%[acc])\n\t"                                                             \
            "vmovdqu64 %%zmm3, 192(%[acc])\n\t"                                                             \
            "vmovdqu64 %%zmm4, 256(%[acc])\n\t"                                                             \
            "vmovdqu64 %%zmm5, 320(%[acc])\n\t"                                                             \
            "vmovdqu64 %%zmm6, 384(%[acc])\n\t"                                                             \
            "vmovdqu64 %%zmm7, 448(%[acc])\n\t"                                                             \
            "vmovdqu64 %%zmm8, 512(%[acc])\n\t"                                                             \
            "vmovdqu64 %%zmm9, 576(%[acc])\n\t"                                                             \
            "vmovdqu64 %%zmm10, 640(%[acc])\n\t"                                                            \
            "vmovdqu64 %%zmm11, 704(%[acc])\n\t"                                                            \
            "vmovdqu64 %%zmm12, 768(%[acc])\n\t"                                                            \
            "vmovdqu64 %%zmm13, 832(%[acc])\n\t"                                                            \
            "vmovdqu64 %%zmm14, 896(%[acc])\n\t"                                                            \
            "vmovdqu64 %%zmm15, 960(%[acc])\n\t"                                                            \
            : [w] "+r"(w), [x0] "+r"(x0), [x1] "+r"(x1), [x2] "+r"(x2), [x3] "+r"(x3), [n] "+r"(steps) \
            : [acc] "r"(acc), [init] "r"(init), [ws] "r"(w_step)                                        \
            : "memory", "cc", "xmm0", "xmm1", "xmm2", "xmm3", "xmm4", "xmm5", "xmm6", "xmm7", "xmm8", "xmm9", "xmm10", "xmm11", "xmm12", "xmm13", "xmm14", "xmm15", "xmm16", "xmm17", "xmm18", "xmm19", "xmm20"); \
    }

INT_LOOP(int_loop_u8s8, "vpdpbusd")
INT_LOOP(int_loop_s16, "vpdpwssd")
#undef INT_LOOP

/* What an integer layer does with its int32 sums: y = bias + mult * sums, handed on as float sums
 * (INT_SUMS), through tanh16_int as floats (INT_TANH: a float32 layer next), through
 * tanh_u8_16 as the next int8 layer's bytes (INT_TANH_U8), or through tanh16_int into the
 * output layer, computed here where it has at most four outputs (INT_OUT: TcModel.out4; its
 * sums by fused multiply-adds in 16 lanes per row and output, then added across the lanes) */
enum { INT_SUMS = 0, INT_TANH = 1, INT_TANH_U8 = 2, INT_OUT = 3 };

/* 16 vectors to one whose lane 4 L + t is the sum of v[4 t + L]'s lanes: halves, quarters, pairs
 * and single lanes added in a tree of shuffles (45 operations for 16 sums) */
__attribute__((target("avx512f"))) static inline __m512 sum16_avx512(const __m512 *v)
{
    __m512 a[8], b[4], c[2];
    int i;
    for (i = 0; i < 8; ++i) /* lanes 0-7: v[2i]'s eight partial sums, 8-15: v[2i + 1]'s */
        a[i] = _mm512_add_ps(_mm512_shuffle_f32x4(v[2 * i], v[2 * i + 1], 0x44),
                             _mm512_shuffle_f32x4(v[2 * i], v[2 * i + 1], 0xEE));
    for (i = 0; i < 4; ++i) /* 128-bit lane L: v[4i + L]'s four */
        b[i] = _mm512_add_ps(_mm512_shuffle_f32x4(a[2 * i], a[2 * i + 1], 0x88),
                             _mm512_shuffle_f32x4(a[2 * i], a[2 * i + 1], 0xDD));
    for (i = 0; i < 2; ++i) /* lane L: v[8i + L]'s two, then v[8i + 4 + L]'s two */
        c[i] = _mm512_add_ps(_mm512_shuffle_ps(b[2 * i], b[2 * i + 1], 0x44), _mm512_shuffle_ps(b[2 * i], b[2 * i + 1], 0xEE));
    return _mm512_add_ps(_mm512_shuffle_ps(c[0], c[1], 0x88), _mm512_shuffle_ps(c[0], c[1], 0xDD));
}

/* the tile's last part (inlined with `out` a constant: the tanh's constants stay in the registers
 * the loop's assembly leaves alone) */
__attribute__((target("avx512f,avx512bw,avx512dq"), always_inline)) static inline void int_tile_out(int NV, const __m512i *acc, int r, int j,
                                                                               const float *mult, const float *bias,
                                                                               int out, float *Y, uint8_t *Yu,
                                                                               const float *out4, int w_out,
                                                                               __m512 *part)
{
    int c, q, o;
    for (q = 0; q < 4; ++q)
        for (c = 0; c < NV; ++c) {
            const __m512 y = _mm512_fmadd_ps(_mm512_cvtepi32_ps(acc[4 * q + c]), _mm512_loadu_ps(mult + j + 16 * c),
                                             _mm512_loadu_ps(bias + j + 16 * c));
            if (out == INT_OUT) {
                const __m512 h = tanh16_int(y);
                for (o = 0; o < 4; ++o)
                    part[4 * q + o] = _mm512_fmadd_ps(h, _mm512_loadu_ps(out4 + (size_t)o * (size_t)w_out + j + 16 * c),
                                                      part[4 * q + o]);
            } else if (out == INT_TANH_U8)
                _mm_storeu_si128((__m128i *)(void *)(Yu + (size_t)(r + q) * TC_STRIDE + j + 16 * c), tanh_u8_16(y));
            else
                _mm512_storeu_ps(Y + (size_t)(r + q) * TC_STRIDE + j + 16 * c, out == INT_TANH ? tanh16_int(y) : y);
        }
}

/* One integer layer over the block's B rows, rows padded to a multiple of four: the input rows X8
 * (TC_STRIDE bytes apart: bytes from rows_tanh_u8 or the previous int8 layer, or int16 pairs from
 * rows_to_i16) times W ([steps][w_out][4 bytes]), the int32 sums starting at `offset`;
 * tiles of four rows by 64 columns, the last 32 of an odd count of 32 by a plain loop. */
__attribute__((target("avx512f,avx512bw,avx512dq,avx512vnni"), always_inline)) static inline void
int_layer_body(int B, int steps, int w_out, int s16, const void *X8, const void *W, const int32_t *offset,
               const float *mult, const float *bias, const int out, float *Y, uint8_t *Yu, const float *out4)
{
    const int B4 = (B + 3) & ~3;
    const unsigned char *x = (const unsigned char *)X8, *w = (const unsigned char *)W;
    __m512i acc[16];
    __m512 part[16];
    int r, j, c, q, i;
    for (r = 0; r < B4; r += 4) {
        if (out == INT_OUT)
            for (i = 0; i < 16; ++i) part[i] = _mm512_setzero_ps();
        for (j = 0; j < w_out; j += 64) {
            const int NV = w_out - j >= 64 ? 4 : 2;
            if (NV == 4) {
                if (s16)
                    int_loop_s16(acc, offset + j, w + (size_t)j * 4, (size_t)w_out * 4, x + (size_t)r * TC_STRIDE, TC_STRIDE,
                                 steps);
                else
                    int_loop_u8s8(acc, offset + j, w + (size_t)j * 4, (size_t)w_out * 4, x + (size_t)r * TC_STRIDE,
                                  TC_STRIDE, steps);
            } else {
                for (c = 0; c < 2; ++c) {
                    const __m512i o = _mm512_loadu_si512((const void *)(offset + j + 16 * c));
                    for (q = 0; q < 4; ++q) acc[4 * q + c] = o;
                }
                for (i = 0; i < steps; ++i) {
                    const unsigned char *wi = w + ((size_t)i * (size_t)w_out + (size_t)j) * 4;
                    for (q = 0; q < 4; ++q) {
                        uint32_t p;
                        __m512i v;
                        memcpy(&p, x + (size_t)(r + q) * TC_STRIDE + 4 * (size_t)i, sizeof p);
                        v = _mm512_set1_epi32((int)p);
                        for (c = 0; c < 2; ++c) {
                            const __m512i wv = _mm512_loadu_si512((const void *)(wi + 64 * c));
                            acc[4 * q + c] = s16 ? _mm512_dpwssd_epi32(acc[4 * q + c], v, wv)
                                                 : _mm512_dpbusd_epi32(acc[4 * q + c], v, wv);
                        }
                    }
                }
            }
            int_tile_out(NV, acc, r, j, mult, bias, out, Y, Yu, out4, w_out, part);
        }
        if (out == INT_OUT) { /* the four rows' outputs: bias + the sum of the lanes */
            float sums[16];
            int o;
            _mm512_storeu_ps(sums, sum16_avx512(part));
            for (q = 0; q < 4; ++q)
                for (o = 0; o < 4; ++o) Y[(size_t)(r + q) * TC_STRIDE + (size_t)o] = out4[4 * w_out + o] + sums[4 * o + q];
        }
    }
}

/* int_layer_body with `out` a constant, one copy per kind of output */
__attribute__((target("avx512f,avx512bw,avx512dq,avx512vnni"))) static void int_layer_block(int B, int steps, int w_out,
                                                                                          int s16, const void *X8,
                                                                                          const void *W,
                                                                                          const int32_t *offset,
                                                                                          const float *mult,
                                                                                          const float *bias, int out,
                                                                                          float *Y, uint8_t *Yu,
                                                                                          const float *out4)
{
    if (out == INT_TANH_U8)
        int_layer_body(B, steps, w_out, s16, X8, W, offset, mult, bias, INT_TANH_U8, Y, Yu, out4);
    else if (out == INT_OUT)
        int_layer_body(B, steps, w_out, s16, X8, W, offset, mult, bias, INT_OUT, Y, Yu, out4);
    else if (out == INT_TANH)
        int_layer_body(B, steps, w_out, s16, X8, W, offset, mult, bias, INT_TANH, Y, Yu, out4);
    else
        int_layer_body(B, steps, w_out, s16, X8, W, offset, mult, bias, INT_SUMS, Y, Yu, out4);
}

/* The first layer's float inputs (normalised) to int16 on a grid of 1 / I16_SCALE, within
 * +-32767 (the grid's range, +-32 standard deviations, clamped beyond; a NaN gives -32767): rows
 * of 2 ceil(w_in / 2) values TC_STRIDE bytes apart, the odd input's partner and the rows past B
 * up to a multiple of four zeros. */
__attribute__((target("avx512f,avx512bw,avx512vl"), always_inline)) static inline __m256i i16_of16(__m512 v)
{
    v = _mm512_mul_ps(v, _mm512_set1_ps(I16_SCALE));
    v = _mm512_min_ps(_mm512_max_ps(v, _mm512_set1_ps(-32767.0f)), _mm512_set1_ps(32767.0f));
    return _mm512_cvtepi32_epi16(_mm512_cvtps_epi32(v));
}

__attribute__((target("avx512f,avx512bw,avx512vl"))) static void rows_to_i16(int B, int w_in, const float *X, int16_t *Xw)
{
    const int B4 = (B + 3) & ~3, w2 = (w_in + 1) & ~1;
    int r, i;
    for (r = 0; r < B4; ++r) {
        int16_t *xw = (int16_t *)(void *)((char *)Xw + (size_t)r * TC_STRIDE);
        if (r < B) {
            const float *xr = X + (size_t)r * TC_STRIDE;
            for (i = 0; i < w2; i += 16) {
                const __mmask16 in = w_in - i >= 16 ? (__mmask16)0xFFFF : (__mmask16)((1u << (w_in - i)) - 1u);
                const __mmask16 store = w2 - i >= 16 ? (__mmask16)0xFFFF : (__mmask16)((1u << (w2 - i)) - 1u);
                _mm256_mask_storeu_epi16(xw + i, store, i16_of16(_mm512_maskz_loadu_ps(in, xr + i)));
            }
        } else {
            memset(xw, 0, sizeof(int16_t) * (size_t)w2);
        }
    }
}

/* inputs_block_avx512 and rows_to_i16 in one pass (the same int16 values) */
__attribute__((target("avx512f,avx512bw,avx512vl"))) static void inputs_block_i16(const TcModel *md, int B, const float *x,
                                                                                size_t x_stride, const float *act,
                                                                                int16_t *Xw)
{
    const int B4 = (B + 3) & ~3, d = md->input_dim, w2 = (d + 1) & ~1;
    InputLanes L;
    __m512 in[2];
    int v, r;
    input_lanes(md, &L);
    for (r = 0; r < B4; ++r) {
        int16_t *xw = (int16_t *)(void *)((char *)Xw + (size_t)r * TC_STRIDE);
        if (r < B) {
            input_vectors(&L, x + (size_t)r * x_stride, act + (size_t)r * TC_MAX_M, in);
            for (v = 0; v < L.nv; ++v) {
                const int left = w2 - 16 * v;
                _mm256_mask_storeu_epi16(xw + 16 * v, left >= 16 ? (__mmask16)0xFFFF : (__mmask16)((1u << left) - 1u),
                                         i16_of16(in[v]));
            }
        } else {
            memset(xw, 0, sizeof(int16_t) * (size_t)w2);
        }
    }
}

int tc_kernel_available(int kernel)
{
    switch (kernel) {
    case TC_KERNEL_PLAIN:
        return 1;
    case TC_KERNEL_SSE2:
#if defined(__SSE2__)
        return 1;
#else
        return 0;
#endif
#if TC_HAVE_AVX2_KERNEL
    case TC_KERNEL_AVX2:
        return __builtin_cpu_supports("avx2") ? 1 : 0;
    case TC_KERNEL_AVX512:
        return __builtin_cpu_supports("avx512f") ? 1 : 0;
    case TC_KERNEL_BF16:
        return __builtin_cpu_supports("avx512f") && __builtin_cpu_supports("avx512bw") &&
               __builtin_cpu_supports("avx512bf16");
    case TC_KERNEL_INT8:
        return __builtin_cpu_supports("avx512f") && __builtin_cpu_supports("avx512bw") &&
               __builtin_cpu_supports("avx512vl") && __builtin_cpu_supports("avx512dq") &&
               __builtin_cpu_supports("avx512vnni");
#endif
    default:
        return 0;
    }
}

/* Columns [j0, w_out) of rows [0, B): the rows as vector lanes (X transposed into Xt, w_in x
 * TC_BLOCK), each output summed as the row path sums it (bias, then i = 0, 1, ...; separate
 * multiply and add): the same bits, without the scalar loop per row the few columns of the
 * output layer would take. */
static inline void narrow_sums(int B, int w_in, int w_out, int j0, const float *restrict Wt,
                               const float *restrict bias, float *restrict Y, const float *restrict Xt)
{
    float acc[TC_BLOCK];
    int r, i, j;
    for (j = j0; j < w_out; ++j) {
        for (r = 0; r < B; ++r) acc[r] = bias[j];
        for (i = 0; i < w_in; ++i) {
            const float w = Wt[(size_t)i * (size_t)w_out + (size_t)j], *xt = Xt + (size_t)i * TC_BLOCK;
            for (r = 0; r < B; ++r) acc[r] += xt[r] * w;
        }
        for (r = 0; r < B; ++r) Y[(size_t)r * TC_STRIDE + (size_t)j] = acc[r];
    }
}

static inline void narrow_body(int B, int w_in, int w_out, int j0, const float *restrict X, const float *restrict Wt,
                               const float *restrict bias, float *restrict Y, float *restrict Xt)
{
    int r, i;
    for (r = 0; r < B; ++r)
        for (i = 0; i < w_in; ++i)
            Xt[(size_t)i * TC_BLOCK + (size_t)r] = X[(size_t)r * TC_STRIDE + (size_t)i];
    narrow_sums(B, w_in, w_out, j0, Wt, bias, Y, Xt);
}

#if TC_HAVE_AVX2_KERNEL
__attribute__((target("avx2"))) static void narrow_avx2(int B, int w_in, int w_out, int j0, const float *X,
                                                        const float *Wt, const float *bias, float *Y, float *Xt)
{
    narrow_body(B, w_in, w_out, j0, X, Wt, bias, Y, Xt);
}

/* dst[c * TC_BLOCK + r] = src[r * TC_STRIDE + c] for a 16 x 16 tile, in registers: 32-bit and
 * 64-bit unpacks within the 128-bit lanes, then two rounds of 128-bit lane shuffles (64
 * shuffles against 256 scalar loads and stores) */
__attribute__((target("avx512f"))) static void transpose16_avx512(const float *src, float *dst)
{
    __m512 t[16], u[16];
    int k;
    for (k = 0; k < 16; k += 2) {
        const __m512 a = _mm512_loadu_ps(src + (size_t)k * TC_STRIDE), b = _mm512_loadu_ps(src + (size_t)(k + 1) * TC_STRIDE);
        t[k] = _mm512_unpacklo_ps(a, b);
        t[k + 1] = _mm512_unpackhi_ps(a, b);
    }
    for (k = 0; k < 16; k += 4) { /* rows k..k+3: u[k + c] holds columns c, c + 4, c + 8, c + 12 */
        u[k] = _mm512_castpd_ps(_mm512_unpacklo_pd(_mm512_castps_pd(t[k]), _mm512_castps_pd(t[k + 2])));
        u[k + 1] = _mm512_castpd_ps(_mm512_unpackhi_pd(_mm512_castps_pd(t[k]), _mm512_castps_pd(t[k + 2])));
        u[k + 2] = _mm512_castpd_ps(_mm512_unpacklo_pd(_mm512_castps_pd(t[k + 1]), _mm512_castps_pd(t[k + 3])));
        u[k + 3] = _mm512_castpd_ps(_mm512_unpackhi_pd(_mm512_castps_pd(t[k + 1]), _mm512_castps_pd(t[k + 3])));
    }
    for (k = 0; k < 4; ++k) { /* column k, k + 4, k + 8, k + 12 from the four row groups */
        const __m512 v0 = _mm512_shuffle_f32x4(u[k], u[4 + k], 0x44), v1 = _mm512_shuffle_f32x4(u[k], u[4 + k], 0xEE);
        const __m512 v2 = _mm512_shuffle_f32x4(u[8 + k], u[12 + k], 0x44);
        const __m512 v3 = _mm512_shuffle_f32x4(u[8 + k], u[12 + k], 0xEE);
        _mm512_storeu_ps(dst + (size_t)k * TC_BLOCK, _mm512_shuffle_f32x4(v0, v2, 0x88));
        _mm512_storeu_ps(dst + (size_t)(k + 4) * TC_BLOCK, _mm512_shuffle_f32x4(v0, v2, 0xDD));
        _mm512_storeu_ps(dst + (size_t)(k + 8) * TC_BLOCK, _mm512_shuffle_f32x4(v1, v3, 0x88));
        _mm512_storeu_ps(dst + (size_t)(k + 12) * TC_BLOCK, _mm512_shuffle_f32x4(v1, v3, 0xDD));
    }
}

/* X's B rows of w_in as lanes (Xt [w_in][TC_BLOCK]): in 16 x 16 tiles where they fit (the scalar
 * transpose was most of the output layer's time), the rest element by element */
__attribute__((target("avx512f"))) static void rows_as_lanes(int B, int w_in, const float *X, float *Xt)
{
    const int r16 = B - B % 16, c16 = w_in - w_in % 16;
    int r, i;
    for (r = 0; r < r16; r += 16)
        for (i = 0; i < c16; i += 16)
            transpose16_avx512(X + (size_t)r * TC_STRIDE + (size_t)i, Xt + (size_t)i * TC_BLOCK + (size_t)r);
    for (r = 0; r < B; ++r)
        for (i = r < r16 ? c16 : 0; i < w_in; ++i)
            Xt[(size_t)i * TC_BLOCK + (size_t)r] = X[(size_t)r * TC_STRIDE + (size_t)i];
}

/* the rows as lanes, then the same sums */
__attribute__((target("avx512f"))) static void narrow_avx512(int B, int w_in, int w_out, int j0, const float *X,
                                                             const float *Wt, const float *bias, float *Y, float *Xt)
{
    rows_as_lanes(B, w_in, X, Xt);
    narrow_sums(B, w_in, w_out, j0, Wt, bias, Y, Xt);
}

/* TC_KERNEL_INT8's output layer (w_out below 16): the rows as lanes, then each output's sum with
 * fused multiply-adds, four outputs by TC_BLOCK rows in eight registers (narrow_sums keeps the
 * float32 kernels' bits: a separate multiply and add, one output at a time through memory, three
 * times the operations). */
__attribute__((target("avx512f"))) static void output_fma_avx512(int B, int w_in, int w_out, const float *X,
                                                                 const float *Wt, const float *bias, float *Y,
                                                                 float *Xt)
{
    const __mmask16 m0 = B >= 16 ? (__mmask16)0xFFFF : (__mmask16)((1u << B) - 1u);
    const __mmask16 m1 = B >= 32 ? (__mmask16)0xFFFF : B > 16 ? (__mmask16)((1u << (B - 16)) - 1u) : (__mmask16)0;
    float out[4][TC_BLOCK];
    int j0, c, i, r;
    rows_as_lanes(B, w_in, X, Xt);
    for (j0 = 0; j0 < w_out; j0 += 4) {
        const int nj = w_out - j0 < 4 ? w_out - j0 : 4;
        __m512 a[4][2];
        for (c = 0; c < 4; ++c) a[c][0] = a[c][1] = _mm512_set1_ps(c < nj ? bias[j0 + c] : 0.0f);
        for (i = 0; i < w_in; ++i) {
            const __m512 x0 = _mm512_maskz_loadu_ps(m0, Xt + (size_t)i * TC_BLOCK);
            const __m512 x1 = _mm512_maskz_loadu_ps(m1, Xt + (size_t)i * TC_BLOCK + 16);
            const float *w = Wt + (size_t)i * (size_t)w_out + (size_t)j0;
            for (c = 0; c < nj; ++c) {
                const __m512 wc = _mm512_set1_ps(w[c]);
                a[c][0] = _mm512_fmadd_ps(x0, wc, a[c][0]);
                a[c][1] = _mm512_fmadd_ps(x1, wc, a[c][1]);
            }
        }
        for (c = 0; c < nj; ++c) {
            _mm512_storeu_ps(out[c], a[c][0]);
            _mm512_storeu_ps(out[c] + 16, a[c][1]);
        }
        for (r = 0; r < B; ++r)
            for (c = 0; c < nj; ++c) Y[(size_t)r * TC_STRIDE + (size_t)(j0 + c)] = out[c][r];
    }
}
#endif

static void narrow_columns(int B, int w_in, int w_out, int j0, const float *X, const float *Wt, const float *bias,
                           float *Y, float *Xt, int kernel)
{
#if TC_HAVE_AVX2_KERNEL
    if (kernel >= TC_KERNEL_AVX512 && __builtin_cpu_supports("avx512f")) {
        narrow_avx512(B, w_in, w_out, j0, X, Wt, bias, Y, Xt);
        return;
    }
    if (kernel >= TC_KERNEL_AVX2 && __builtin_cpu_supports("avx2")) {
        narrow_avx2(B, w_in, w_out, j0, X, Wt, bias, Y, Xt);
        return;
    }
#endif
    (void)kernel;
    narrow_body(B, w_in, w_out, j0, X, Wt, bias, Y, Xt);
}

/* kernel: TC_KERNEL_PLAIN the plain loops only, SSE2, AVX2 / AVX-512 where the CPU has it (else
 * the next narrower); all the same bits. (BF16 is dispatched per layer by the caller.) */
static void layer_block(int B, int w_in, int w_out, const float *X, const float *Wt, const float *bias, float *Y,
                        float *scratch, int kernel)
{
    int r = 0, i, j, j0 = 0;
#if TC_HAVE_AVX2_KERNEL
    int rows_avx = 0;
    if (kernel >= TC_KERNEL_AVX512 && w_out >= 32 && __builtin_cpu_supports("avx512f"))
        rows_avx = layer_block_avx512(B, w_in, w_out, X, Wt, bias, Y, &j0);
    else if (kernel >= TC_KERNEL_AVX2 && w_out >= 16 && __builtin_cpu_supports("avx2"))
        rows_avx = layer_block_avx2(B, w_in, w_out, X, Wt, bias, Y, &j0);
#endif
#if defined(__SSE2__)
    for (; kernel > 0 && r + 4 <= B; r += 4) {
        const float *x0 = X + (size_t)r * TC_STRIDE, *x1 = x0 + TC_STRIDE, *x2 = x1 + TC_STRIDE,
                    *x3 = x2 + TC_STRIDE;
        float *y0 = Y + (size_t)r * TC_STRIDE, *y1 = y0 + TC_STRIDE, *y2 = y1 + TC_STRIDE,
              *y3 = y2 + TC_STRIDE;
#if TC_HAVE_AVX2_KERNEL
        j = r < rows_avx ? j0 : 0; /* the AVX2 / AVX-512 kernel did these rows' first j0 columns */
#else
        j = 0;
#endif
        for (; j + 8 <= w_out; j += 8) {
            const __m128 b0 = _mm_loadu_ps(bias + j), b1 = _mm_loadu_ps(bias + j + 4);
            __m128 a00 = b0, a01 = b1, a10 = b0, a11 = b1, a20 = b0, a21 = b1, a30 = b0, a31 = b1;
            const float *w = Wt + j;
            for (i = 0; i < w_in; ++i, w += w_out) {
                const __m128 w0 = _mm_loadu_ps(w), w1 = _mm_loadu_ps(w + 4);
                __m128 v = _mm_set1_ps(x0[i]);
                a00 = _mm_add_ps(a00, _mm_mul_ps(v, w0));
                a01 = _mm_add_ps(a01, _mm_mul_ps(v, w1));
                v = _mm_set1_ps(x1[i]);
                a10 = _mm_add_ps(a10, _mm_mul_ps(v, w0));
                a11 = _mm_add_ps(a11, _mm_mul_ps(v, w1));
                v = _mm_set1_ps(x2[i]);
                a20 = _mm_add_ps(a20, _mm_mul_ps(v, w0));
                a21 = _mm_add_ps(a21, _mm_mul_ps(v, w1));
                v = _mm_set1_ps(x3[i]);
                a30 = _mm_add_ps(a30, _mm_mul_ps(v, w0));
                a31 = _mm_add_ps(a31, _mm_mul_ps(v, w1));
            }
            _mm_storeu_ps(y0 + j, a00); _mm_storeu_ps(y0 + j + 4, a01);
            _mm_storeu_ps(y1 + j, a10); _mm_storeu_ps(y1 + j + 4, a11);
            _mm_storeu_ps(y2 + j, a20); _mm_storeu_ps(y2 + j + 4, a21);
            _mm_storeu_ps(y3 + j, a30); _mm_storeu_ps(y3 + j + 4, a31);
        }
    }
    if (r > 0 && w_out % 8 != 0) /* the columns left over (the output layer: n_predicted) */
        narrow_columns(r, w_in, w_out, w_out - w_out % 8, X, Wt, bias, Y, scratch, kernel);
#endif
    (void)j0;
    (void)scratch;
    for (; r < B; ++r) { /* the rows left over (all rows without SSE2): the row path's loops */
        const float *xr = X + (size_t)r * TC_STRIDE;
        float *yr = Y + (size_t)r * TC_STRIDE;
        for (j = 0; j < w_out; ++j) yr[j] = bias[j];
        for (i = 0; i < w_in; ++i) {
            const float xi = xr[i];
            const float *w = Wt + (size_t)i * (size_t)w_out;
            for (j = 0; j < w_out; ++j) yr[j] += xi * w[j];
        }
    }
}

void tc_model_rollout_block_f32(const TcModel *md, int K, const float *x, size_t x_stride, const float *a,
                                size_t a_col, size_t a_row, float *out, float *work, int fast_tanh, int kernel)
{
    const int S = md->rollout_dim, n = md->n, m = md->m, pd = md->n + md->m;
    float *X = work, *Y = work + TC_BLOCK * TC_STRIDE, *act = Y + TC_BLOCK * TC_STRIDE;
    float *scratch = act + TC_BLOCK * TC_MAX_M; /* the last third of work: the float kernels' scratch, */
    /* or two bfloat16 row buffers in the same floats (a bf16 layer's input and output) */
    uint16_t *Xb = (uint16_t *)scratch, *Xb_next = Xb + TC_BLOCK * TC_STRIDE, *tmp;
    float yaw[TC_BLOCK], yaw_s[TC_BLOCK] = {0}, yaw_c[TC_BLOCK] = {0};
    int k0, r, l, j, in_bf16, inputs_i16;
    for (k0 = 0; k0 < K; k0 += TC_BLOCK) {
        const int B = K - k0 < TC_BLOCK ? K - k0 : TC_BLOCK;
        for (r = 0; r < B; ++r)
            for (j = 0; j < m; ++j) act[r * TC_MAX_M + j] = a[(size_t)j * a_col + (size_t)(k0 + r) * a_row];
        inputs_i16 = 0;
#if TC_HAVE_AVX2_KERNEL
        if (kernel == TC_KERNEL_INT8 && md->int_kind[0] == TC_INT_S16 && inputs_permutable(md)) {
            /* the first layer's int16 inputs in one pass (where int_layer_block looks for them) */
            inputs_block_i16(md, B, x + (size_t)k0 * x_stride, x_stride, act, (int16_t *)(void *)Xb_next);
            inputs_i16 = 1;
        } else if (kernel >= TC_KERNEL_AVX512 && inputs_permutable(md) && __builtin_cpu_supports("avx512f")) {
            inputs_block_avx512(md, B, x + (size_t)k0 * x_stride, x_stride, act, X);
        } else
#endif
        {
            input_features_block(md, B, x + (size_t)k0 * x_stride, x_stride, act, X, kernel);
            normalise(md, X, B, TC_STRIDE, kernel);
        }
        in_bf16 = 0; /* the layer's input: X (float) or Xb (bfloat16, from the previous bf16 layer) */
        for (l = 0; l <= md->n_hidden; ++l) {
            const int w_in = md->widths[l], w_out = md->widths[l + 1];
#if TC_HAVE_AVX2_KERNEL
            if (kernel == TC_KERNEL_BF16 && md->Wbf[l] != NULL) { /* a hidden layer: tanh follows */
                const int next_bf16 = md->Wbf[l + 1] != NULL;
                if (!in_bf16)
                    rows_to_bf16(B, w_in, X, Xb);
                if (!fast_tanh) { /* libm's tanhf on the float sums */
                    bf16_layer_block(B, w_in, w_out, Xb, md->Wbf[l], md->b[l], BF16_SUMS, Y, NULL);
                    tanh_rows(Y, X, (size_t)w_out, B, TC_STRIDE, 0, kernel);
                    in_bf16 = 0;
                } else if (next_bf16) {
                    bf16_layer_block(B, w_in, w_out, Xb, md->Wbf[l], md->b[l], BF16_TANH_BF16, NULL, Xb_next);
                    tmp = Xb, Xb = Xb_next, Xb_next = tmp;
                    in_bf16 = 1;
                } else {
                    bf16_layer_block(B, w_in, w_out, Xb, md->Wbf[l], md->b[l], BF16_TANH, X, NULL);
                    in_bf16 = 0;
                }
                continue;
            }
            if (kernel == TC_KERNEL_INT8 && md->int_kind[l] != TC_INT_NONE) { /* the same, on integers */
                uint8_t *Xu = (uint8_t *)Xb, *Xu_next = (uint8_t *)Xb_next;
                const int next_u8 = md->int_kind[l + 1] == TC_INT_U8S8;
                /* (the sums where libm's tanhf is asked for: below, or for the next layer's grid; the
                 * output layer fused into this one where it comes next and has at most 4 outputs) */
                const int fused = fast_tanh && l + 1 == md->n_hidden && md->out4 != NULL;
                const int out = !fast_tanh ? INT_SUMS : next_u8 ? INT_TANH_U8 : fused ? INT_OUT : INT_TANH;
                const void *in;
                if (md->int_kind[l] == TC_INT_S16) { /* the first layer: its inputs to int16 in Xb_next */
                    if (!inputs_i16)
                        rows_to_i16(B, w_in, X, (int16_t *)(void *)Xu_next);
                    in = Xu_next;
                } else {
                    if (!in_bf16) /* a float layer's sums (Y) to this layer's grid */
                        rows_tanh_u8(B, w_in, Y, Xu);
                    in = Xu;
                }
                int_layer_block(B, md->int_steps[l], w_out, md->int_kind[l] == TC_INT_S16, in, md->Wint[l],
                                md->int_offset[l], md->int_mult[l], md->b[l], out, out == INT_TANH ? X : Y,
                                in == (const void *)Xu ? Xu_next : Xu, md->out4);
                in_bf16 = out == INT_TANH_U8;
                if (in_bf16 && in == (const void *)Xu)
                    tmp = Xb, Xb = Xb_next, Xb_next = tmp;
                if (out == INT_SUMS && !next_u8 && l < md->n_hidden) /* libm's tanhf, a float layer next */
                    tanh_rows(Y, X, (size_t)w_out, B, TC_STRIDE, 0, kernel);
                if (out == INT_OUT) /* the output layer is done: its sums are in Y */
                    l += 1;
                continue;
            }
#endif
#if TC_HAVE_AVX2_KERNEL
            if (kernel == TC_KERNEL_INT8 && l == md->n_hidden && w_out < 16 && B <= TC_BLOCK) {
                output_fma_avx512(B, w_in, w_out, X, md->Wt[l], md->b[l], Y, scratch);
                continue;
            }
#endif
            layer_block(B, w_in, w_out, X, md->Wt[l], md->b[l], Y, scratch, kernel);
            /* (an int8 layer next takes the sums in Y to its grid itself) */
            if (l < md->n_hidden && !(kernel == TC_KERNEL_INT8 && md->int_kind[l + 1] == TC_INT_U8S8))
                tanh_rows(Y, X, (size_t)w_out, B, TC_STRIDE, fast_tanh, kernel);
        }
        if (md->has_planar) { /* the rows' yaw sin and cos */
            for (r = 0; r < B; ++r) yaw[r] = x[(size_t)(k0 + r) * x_stride + (size_t)md->planar[5]];
#if TC_HAVE_AVX2_KERNEL
            if (kernel >= TC_KERNEL_AVX512 && __builtin_cpu_supports("avx512f"))
                sincos_rows_avx512(yaw, yaw_s, yaw_c, B);
            else
#endif
                for (r = 0; r < B; ++r) sincos_of_f32(yaw[r], yaw_s + r, yaw_c + r);
        }
        for (r = 0; r < B; ++r) {
            const size_t k = (size_t)(k0 + r);
            const float *xk = x + k * x_stride;
            float *ok = out + k * (size_t)S;
            output_row_sc(md, xk, Y + (size_t)r * TC_STRIDE, ok, yaw_s[r], yaw_c[r]);
            if (md->history > 1) {
                memmove(ok + n + pd, xk + n, (size_t)(md->history - 2) * (size_t)pd * sizeof(float));
                memcpy(ok + n, xk, (size_t)n * sizeof(float));
                memcpy(ok + 2 * n, act + r * TC_MAX_M, (size_t)m * sizeof(float));
            }
        }
    }
}

int tc_model_rollout_f32_mode(const TcModel *md, int K, const float *x, const float *a, float *out, int mode)
{
    float scratch[2 * TC_MAX_WIDTH], *work;
    const int S = md == NULL ? 0 : md->rollout_dim;
    int k;
    if (md == NULL || K < 0 || (K > 0 && (x == NULL || a == NULL || out == NULL)) || mode < 0 || mode > 4)
        return -1;
    if (mode > 0) {
        work = (float *)malloc(sizeof(float) * TC_BLOCK_WORK);
        if (work == NULL) return -1;
        tc_model_rollout_block_f32(md, K, x, (size_t)S, a, 1, (size_t)md->m, out, work, mode == 2,
                                   mode == 3 ? TC_KERNEL_PLAIN : mode == 4 ? TC_KERNEL_SSE2 : TC_KERNEL_DEFAULT);
        free(work);
        return 0;
    }
    for (k = 0; k < K; ++k) {
        const float *xk = x + (size_t)k * (size_t)S, *ak = a + (size_t)k * (size_t)md->m;
        float *ok = out + (size_t)k * (size_t)S;
        tc_model_predict_row_f32(md, xk, ak, md->history > 1 ? xk + md->n : NULL, ok, scratch, 0);
        if (md->history > 1) {
            const int pd = md->n + md->m;
            memmove(ok + md->n + pd, xk + md->n, (size_t)(md->history - 2) * (size_t)pd * sizeof(float));
            memcpy(ok + md->n, xk, (size_t)md->n * sizeof(float));
            memcpy(ok + 2 * md->n, ak, (size_t)md->m * sizeof(float));
        }
    }
    return 0;
}

int tc_model_rollout_f32_kernel(const TcModel *md, int K, const float *x, const float *a, float *out,
                                int fast_tanh, int kernel)
{
    float *work;
    if (md == NULL || K < 0 || (K > 0 && (x == NULL || a == NULL || out == NULL)) || (fast_tanh != 0 && fast_tanh != 1) ||
        kernel < TC_KERNEL_PLAIN || kernel > TC_KERNEL_INT8 || (kernel >= TC_KERNEL_BF16 && !tc_kernel_available(kernel)))
        return -1;
    work = (float *)malloc(sizeof(float) * TC_BLOCK_WORK);
    if (work == NULL) return -1;
    tc_model_rollout_block_f32(md, K, x, (size_t)md->rollout_dim, a, 1, (size_t)md->m, out, work, fast_tanh, kernel);
    free(work);
    return 0;
}

int tc_model_rollout_f32(const TcModel *md, int K, const float *x, const float *a, float *out)
{
    return tc_model_rollout_f32_mode(md, K, x, a, out, 1);
}

static double feature_f64(int op, double v)
{
    return op == TC_FEAT_SIN ? sin(v) : op == TC_FEAT_COS ? cos(v) : v;
}

static double dfeature_f64(int op, double v)
{
    return op == TC_FEAT_SIN ? cos(v) : op == TC_FEAT_COS ? -sin(v) : 1.0;
}

int tc_model_linearise(const TcModel *md, const double *x, const double *u, const double *past,
                       int history_linearisation, double *x1, double *A, double *B)
{
    double act[TC_MAX_LAYERS + 2][TC_MAX_WIDTH]; /* act[0] = normalised input, act[l] = layer l-1's tanh */
    double G[TC_MAX_N][TC_MAX_WIDTH], Gn[TC_MAX_N][TC_MAX_WIDTH], raw[TC_MAX_WIDTH];
    double out[TC_MAX_WIDTH];
    int n, m, pd, nf, i, j, l, p, slot;
    if (md == NULL || x == NULL || u == NULL || x1 == NULL || A == NULL || B == NULL ||
        (md->history > 1 && past == NULL))
        return -1;
    n = md->n; m = md->m; pd = n + m; nf = md->n_features;
    for (i = 0; i < n; ++i)
        if (!isfinite(x[i])) return -1;
    for (i = 0; i < m; ++i)
        if (!isfinite(u[i])) return -1;
    /* forward in float64, keeping the activations */
    for (slot = 0; slot < md->history; ++slot)
        for (i = 0; i < nf; ++i) {
            int v = md->feature_var[i];
            raw[slot * nf + i] = slot == 0 ? (v < n ? x[v] : u[v - n]) : past[(slot - 1) * pd + v];
            act[0][slot * nf + i] = (feature_f64(md->feature_op[i], raw[slot * nf + i]) - md->input_mean[slot * nf + i]) /
                                    md->input_std[slot * nf + i];
        }
    for (l = 0; l <= md->n_hidden; ++l) {
        const int w_in = md->widths[l], w_out = md->widths[l + 1];
        for (j = 0; j < w_out; ++j) {
            double s = md->b[l][j];
            const float *row = md->W[l] + (size_t)j * (size_t)w_in;
            for (i = 0; i < w_in; ++i)
                s += (double)row[i] * act[l][i];
            if (l < md->n_hidden)
                act[l + 1][j] = tanh(s);
            else
                out[j] = s;
        }
    }
    /* backward: G = d residual / d act[l], starting at the output layer */
    {
        const int L = md->n_hidden, w_last = md->widths[L];
        for (p = 0; p < md->n_predicted; ++p)
            for (i = 0; i < w_last; ++i)
                G[p][i] = (double)md->output_std[p] * (double)md->W[L][(size_t)p * (size_t)w_last + (size_t)i];
        for (l = L - 1; l >= 0; --l) {
            const int w_in = md->widths[l], w_out = md->widths[l + 1];
            for (p = 0; p < md->n_predicted; ++p) {
                for (i = 0; i < w_in; ++i)
                    Gn[p][i] = 0.0;
                for (j = 0; j < w_out; ++j) {
                    double g = G[p][j] * (1.0 - act[l + 1][j] * act[l + 1][j]);
                    const float *row = md->W[l] + (size_t)j * (size_t)w_in;
                    for (i = 0; i < w_in; ++i)
                        Gn[p][i] += g * (double)row[i];
                }
                for (i = 0; i < w_in; ++i)
                    G[p][i] = Gn[p][i];
            }
        }
    }
    memset(A, 0, sizeof(double) * (size_t)(n * n));
    memset(B, 0, sizeof(double) * (size_t)(n * m));
    for (p = 0; p < md->n_predicted; ++p) {
        const int s = md->predicted[p];
        x1[s] = x[s] + (out[p] * md->output_std[p] + md->output_mean[p]);
        A[s * n + s] = 1.0;
        for (slot = 0; slot < md->history; ++slot) {
            if (slot > 0 && history_linearisation != TC_HISTORY_EQUAL_LAG)
                break;
            for (i = 0; i < nf; ++i) {
                const int k = slot * nf + i, v = md->feature_var[i];
                const double d = G[p][k] / md->input_std[k] * dfeature_f64(md->feature_op[i], raw[k]);
                if (v < n)
                    A[s * n + v] += d;
                else if (slot == 0)
                    B[s * m + (v - n)] += d;
            }
        }
    }
    for (j = 0; j < md->n_integrated; ++j) {
        int q = md->integrated[j][0], r = md->integrated[j][1];
        x1[q] = x[q] + x[r] * md->dt;
        A[q * n + q] = 1.0;
        A[q * n + r] += md->dt;
    }
    if (md->has_planar) {
        const int *P = md->planar;
        const double vx = x[P[0]], vy = x[P[1]], r = x[P[2]], yaw = x[P[5]], dt = md->dt;
        const double c = cos(yaw), s = sin(yaw);
        x1[P[3]] = x[P[3]] + (c * vx - s * vy) * dt;
        x1[P[4]] = x[P[4]] + (s * vx + c * vy) * dt;
        x1[P[5]] = yaw + r * dt;
        A[P[3] * n + P[3]] = 1.0;
        A[P[3] * n + P[0]] += c * dt;
        A[P[3] * n + P[1]] += -s * dt;
        A[P[3] * n + P[5]] += (-s * vx - c * vy) * dt;
        A[P[4] * n + P[4]] = 1.0;
        A[P[4] * n + P[0]] += s * dt;
        A[P[4] * n + P[1]] += c * dt;
        A[P[4] * n + P[5]] += (c * vx - s * vy) * dt;
        A[P[5] * n + P[5]] = 1.0;
        A[P[5] * n + P[2]] += dt;
    }
    return 0;
}
