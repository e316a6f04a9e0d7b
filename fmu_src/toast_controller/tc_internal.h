/* Internal structures of the native TOAST controller (not part of the API). */
#ifndef TC_INTERNAL_H
#define TC_INTERNAL_H

#include <pthread.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdint.h>

#include "tc_native.h"

#define TC_PI 3.14159265358979323846

/* ---- record file (tc_format.c) ---------------------------------------------------------------- */
enum { TC_REC_INT32 = 1, TC_REC_FLOAT32 = 2, TC_REC_FLOAT64 = 3, TC_REC_BYTES = 4 };

typedef struct {
    char name[64];
    int type;
    uint32_t count;
    const unsigned char *data; /* little-endian elements inside TcRecordFile.bytes */
} TcRecord;

typedef struct {
    unsigned char *bytes;
    size_t size;
    TcRecord *records;
    uint32_t n_records;
} TcRecordFile;

int tc_records_read(const char *path, TcRecordFile *file, char *err, size_t err_len);
void tc_records_free(TcRecordFile *file);
/* The record `name` of `type` with `count` elements (count 0: any); NULL after writing err. */
const TcRecord *tc_records_find(const TcRecordFile *file, const char *name, int type, uint32_t count,
                                char *err, size_t err_len);
void tc_record_int32(const TcRecord *r, int32_t *out);
void tc_record_float32(const TcRecord *r, float *out);
void tc_record_float64(const TcRecord *r, double *out);

void tc_errorf(char *err, size_t err_len, const char *fmt, ...)
#if defined(__GNUC__)
    __attribute__((format(printf, 3, 4)))
#endif
    ;

/* ---- model (tc_model.c) ----------------------------------------------------------------------- */
enum { TC_FEAT_ID = 0, TC_FEAT_SIN = 1, TC_FEAT_COS = 2 };

struct TcModel {
    int n, m, history, rollout_dim;
    int n_features, input_dim, n_predicted, n_hidden;
    int widths[TC_MAX_LAYERS + 2]; /* input_dim, hidden..., n_predicted */
    int feature_op[TC_MAX_WIDTH], feature_var[TC_MAX_WIDTH];
    /* per network input (slot * n_features + feature): its op and where a rollout row holds its
     * value (< rollout_dim: the row's state and past pairs; else the action, minus rollout_dim);
     * inputs_identity: no sin / cos among them */
    int input_op[TC_MAX_WIDTH], input_src[TC_MAX_WIDTH], inputs_identity;
    int predicted[TC_MAX_N];
    int n_integrated, integrated[TC_MAX_N][2];
    int has_planar, planar[6];
    int n_angles, angles[TC_MAX_N];
    double dt;
    float dt_f;
    float *input_mean, *input_std, *output_mean, *output_std;
    float *W[TC_MAX_LAYERS + 1];  /* [out][in] as torch stores it */
    float *Wt[TC_MAX_LAYERS + 1]; /* [in][out]: the batched forward's layout */
    float *b[TC_MAX_LAYERS + 1];
    /* bfloat16 weights for TC_KERNEL_BF16: [ceil(w_in / 2)][w_out][2] (pairs along the input,
     * as vdpbf16ps takes them), round to nearest even, for the hidden-to-hidden layers whose
     * width is a multiple of 32; NULL elsewhere (those layers stay float32) */
    uint16_t *Wbf[TC_MAX_LAYERS + 1];
    /* TC_KERNEL_INT8's integer layers: the bf16 layers in int8 (TC_INT_U8S8: [w_in / 4][w_out][4]
     * bytes, quads along the input as vpdpbusd takes them; inputs tanh values times 127, offset by
     * 128 into unsigned bytes) and the first layer, where a bf16 layer follows, in int16
     * (TC_INT_S16: [ceil(w_in / 2)][w_out][2], pairs along the input as vpdpwssd takes them, an odd
     * input's partner weight 0; inputs on a grid of 2^-10). Each output column scaled by its own
     * max |w| over the largest integer (127, or the int16 that keeps the int32 sums exact);
     * int_mult[j] = that scale times the inputs' grid step, int_offset[j] (int8: -128 times the
     * column's integer sum, what the byte offset adds; int16: 0); int_steps: 32-bit input
     * words per row. NULL / 0 elsewhere. */
    int int_kind[TC_MAX_LAYERS + 1], int_steps[TC_MAX_LAYERS + 1];
    void *Wint[TC_MAX_LAYERS + 1];
    float *int_mult[TC_MAX_LAYERS + 1];
    int32_t *int_offset[TC_MAX_LAYERS + 1];
    /* TC_KERNEL_INT8's output layer where it has at most four outputs: its weights [4][w_in] and
     * bias [4], the outputs past n_predicted zero (the last hidden layer's tiles compute it) */
    float *out4;
    float *storage;
    uint16_t *bf_storage;
    void *int_storage;
};
enum { TC_INT_NONE = 0, TC_INT_U8S8 = 1, TC_INT_S16 = 2 };

/* Per-row float32 forward scratch: 2 * TC_MAX_WIDTH floats. `fast_tanh`: tc_tanh_f32's tanh
 * (else libm's tanhf, the reference path). */
void tc_model_predict_row_f32(const TcModel *model, const float *x, const float *a, const float *past,
                              float *x_next, float *scratch, int fast_tanh);

/* The batched forward: rows in blocks of TC_BLOCK, each layer one small GEMM over the block (the
 * same summation order per output as the row path: bias, then the inputs in order, so the sums
 * are bit-identical), tanh over the block. Row k's state is x + k * x_stride (x_stride 0: every
 * row starts from the same x), its action j is a[j * a_col + k * a_row]; out rows [S] as
 * tc_model_rollout_f32 writes them (history shifted). `work`: TC_BLOCK_WORK floats. The GEMM
 * kernel: see below. */
#define TC_BLOCK 32
/* The row stride of the block's buffers, in floats: one cache line more than the widest layer, so
 * the rows of a block (and the same rows of the next buffer) fall into different L1 sets (with a
 * stride of TC_MAX_WIDTH floats, 1 KiB, every fourth row shared one set) */
#define TC_STRIDE (TC_MAX_WIDTH + 16)
#define TC_BLOCK_WORK (3 * TC_BLOCK * TC_STRIDE + TC_BLOCK * TC_MAX_M)
/* SMPPI's chunks of samples (tc_smppi.c, tc_smppi_f64.c): TC_CHUNK_BLOCKS blocks of rows each,
 * whatever the thread count (so every row goes through the same kernel path and draws the same
 * noise), taken by the threads as they come */
#define TC_CHUNK_BLOCKS 4
#define TC_CHUNK_ROWS (TC_CHUNK_BLOCKS * TC_BLOCK)
void tc_model_rollout_block_f32(const TcModel *model, int K, const float *x, size_t x_stride, const float *a,
                                size_t a_col, size_t a_row, float *out, float *work, int fast_tanh, int kernel);
/* kernel: TC_KERNEL_* (tc_native.h). The default: AVX-512 where the CPU has it, else AVX2, else
 * SSE2 (the same bits; AVX-512 measured 1.1-1.4 x faster than AVX2 with the fast tanh on this
 * Zen 4, no different with libm's tanhf: docs/benchmarks.md). */
#define TC_KERNEL_DEFAULT TC_KERNEL_AVX512
#define TC_DEFAULT_THREADS 1

/* ---- the float64 forward (tc_model_f64.c) ------------------------------------------------------
 * x [n], a [m], past [H-1][n+m] (NULL for H = 1) -> x_next [n], in double over the widened float32
 * weights; the rows version lays out its arguments as tc_model_rollout_block_f32 does. */
void tc_model_predict_row_f64(const TcModel *model, const double *x, const double *a, const double *past,
                              double *x_next);
void tc_model_rollout_rows_f64(const TcModel *model, int K, const double *x, size_t x_stride, const double *a,
                               size_t a_col, size_t a_row, double *out);

/* ---- linear algebra (tc_linalg.c), row-major double ------------------------------------------- */
int tc_lu_solve(int n, double *M, int nrhs, double *X); /* M X = B in place (X holds B); 0 ok */
void tc_matmul(int r, int k, int c, const double *A, const double *B, double *C); /* C = A B */
double tc_spectral_radius(int n, const double *M);

/* ---- cost (tc_cost.c) --------------------------------------------------------------------------- */
struct TcCostMap {
    int rows, cols;
    double x_min, y_min, pixels_per_meter;
    float *cost;
};

/* q[k] for the K rows x [K][S] at horizon index t (vehicle discount); wide: the vehicle's rows
 * 16 at a time with AVX-512 where the CPU has it (the same bits) */
void tc_cost_rows(const TcCostConfig *cost, const TcCostMap *map, int t, int K, int S, const float *x, float *q,
                  int wide);
/* The same in float64 (tc_smppi_f64.c's rollouts). */
void tc_cost_rows_f64(const TcCostConfig *cost, const TcCostMap *map, int t, int K, int S, const double *x,
                      double *q);
int tc_cost_check(const TcCostConfig *cost, const TcCostMap *map, int n, char *err, size_t err_len);

/* ---- thread pool (tc_pool.c) ----------------------------------------------------------------- */
#define TC_MAX_THREADS 64
typedef void (*TcPoolTask)(void *data, int chunk, int chunks, int thread);
typedef struct {
    int n, started; /* threads including the caller; workers running */
    pthread_t *threads;
    void *args;
    pthread_mutex_t mu;
    pthread_cond_t go, done;
    unsigned long generation;
    int in_flight, stop, chunks, next; /* in_flight: chunks taken and not finished */
    TcPoolTask task;
    void *data;
} TcPool;

/* n threads in all (1: none started, tasks run in the caller); 0 ok, else the pool is left at 1. */
int tc_pool_init(TcPool *pool, int n);
void tc_pool_free(TcPool *pool);
/* task(data, chunk, chunks, thread) for chunk 0 .. chunks - 1, each taken by whichever thread is
 * free (thread: 0 the caller, 1 .. n - 1 the workers); returns when all are done, without waiting
 * for a worker that took none (one the machine has not scheduled yet). */
void tc_pool_run(TcPool *pool, TcPoolTask task, void *data, int chunks);

/* ---- random numbers (tc_noise.c) --------------------------------------------------------------- */
typedef struct {
    uint64_t s[4];
    int has_spare;
    double spare;
} TcRng;

void tc_rng_seed(TcRng *rng, uint64_t seed);
uint64_t tc_rng_next(TcRng *rng);
/* one standard normal (libm's log, sin, cos; a spare kept for the next call) */
double tc_rng_normal(TcRng *rng);
/* n standard normals into z, in pairs of one (u1, u2) each (an odd n drops the last sine),
 * libm-free: the same bits with wide (AVX-512, where the CPU has it) or without */
void tc_rng_normals_f32(TcRng *rng, float *z, size_t n, int wide);

/* ---- SMPPI (tc_smppi.c) ------------------------------------------------------------------------- */

/* The float64 path's buffers (tc_smppi_f64.c), allocated when the controller is set to float64:
 * the float32 ones in double, the same layouts. */
typedef struct {
    double *eps, *act, *z, *states, *q, *S_cost, *weights, *U, *A, *gvec;
    double x0[TC_MAX_N + 15 * (TC_MAX_N + TC_MAX_M)];
} TcSmppiF64;

typedef struct {
    const TcModel *model;
    const TcCostMap *map;
    TcSmppiConfig cfg;
    TcCostConfig cost;
    int K, T, m, S, n_guided, diagonal;
    float noise_std[TC_MAX_M];
    float chol[TC_MAX_M * TC_MAX_M];
    float sigma_inv[TC_MAX_M * TC_MAX_M];
    float noise_mu[TC_MAX_M];
    float *eps, *act, *q, *S_cost, *weights, *U, *A, *z, *gvec;
    int forward_mode; /* tc_model_rollout_f32_mode's: 0 row by row + libm tanhf, 1 blocked, 2 blocked + tc_tanh_f32 */
    int kernel;       /* the blocked forward's GEMM kernel (tc_model_rollout_block_f32) */
    TcPool pool;      /* the rollout's threads: chunks of samples taken as they come */
    float *thread_work; /* per thread (at least pool.n): the forward's TC_BLOCK_WORK floats and its chunk's states */
    float x0[TC_MAX_N + 15 * (TC_MAX_N + TC_MAX_M)];
    int z_pending, shift_pending, commands;
    int noise_injected;  /* this command's eps came from tc_controller_inject_noise */
    uint64_t noise_seed; /* this command's: each chunk of samples draws its own stream from it */
    double cost_min, cost_mean, ess;
    TcRng rng;
    int precision;    /* TC_PRECISION_*: which buffers (these float32 ones or f64's) command uses */
    double chol64[TC_MAX_M * TC_MAX_M], sigma_inv64[TC_MAX_M * TC_MAX_M]; /* the float64 path's Sigma */
    TcSmppiF64 *f64;  /* NULL until the precision is first set to float64 */
} TcSmppi;

/* n threads for the rollout (1: none); 0 ok, else -1 with one thread left. */
int tc_smppi_set_threads(TcSmppi *s, int n);
int tc_smppi_init(TcSmppi *s, const TcModel *model, const TcCostMap *map, const TcSmppiConfig *cfg,
                  const TcCostConfig *cost, char *err, size_t err_len);
void tc_smppi_free(TcSmppi *s);
void tc_smppi_reset(TcSmppi *s, const double *initial_action);
void tc_smppi_command(TcSmppi *s, const double *x0, double *a0);
/* Float32 or float64 (TC_PRECISION_*) for the next commands: allocates the float64 buffers the
 * first time, carries the nominal sequences over (rounded to float32 going back) and drops noise
 * injected but not used yet. 0 ok, -1 bad value or out of memory (the precision unchanged). */
int tc_smppi_set_precision(TcSmppi *s, int precision);
void tc_smppi_command_f64(TcSmppi *s, const double *x0, double *a0);
void tc_smppi_free_f64(TcSmppi *s);

#endif
