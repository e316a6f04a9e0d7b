/* The native TOAST controller: the C library under the controller FMU and the ctypes binding
 * (toast_controller/native.py). It reproduces toast_controller/unit.py + smppi.py + feedback.py
 * in float32 (model, SMPPI; float64 on request: tc_controller_set_precision) and float64 (feedback,
 * Jacobians, Riccati), without Python.
 *
 * Files: tc_format.c (the record file of the weights / cost map), tc_model.c (MLP forward, closed-
 * form Jacobians), tc_model_f64.c (the float64 forward), tc_linalg.c (LU, discrete Riccati by
 * doubling, spectral radius), tc_cost.c (running costs), tc_smppi.c (SMPPI), tc_smppi_f64.c (its
 * float64 path), tc_unit.c (schedule, feedback kinds, history).
 * No global mutable state: everything lives in the objects below. Errors: functions return 0 on
 * success and write a message into the caller's buffer (or the object's last_error). */
#ifndef TC_NATIVE_H
#define TC_NATIVE_H

#include <stddef.h>
#include <stdint.h>

/* Exported from libtoast_native.so; the controller FMU compiles the sources with -DTC_API= so
 * that it exports the fmi2* / fmi3* functions only. */
#ifndef TC_API
#if defined(__GNUC__)
#define TC_API __attribute__((visibility("default")))
#else
#define TC_API
#endif
#endif

#define TC_MAX_N 16      /* physical states */
#define TC_MAX_M 4       /* actions */
#define TC_MAX_LAYERS 8  /* hidden layers */
#define TC_MAX_WIDTH 256 /* widest layer (input or hidden) */
#define TC_ERR_LEN 512

typedef struct TcModel TcModel;
typedef struct TcCostMap TcCostMap;
typedef struct TcController TcController;

enum { TC_FEEDBACK_NONE = 0, TC_FEEDBACK_LOW_GAIN = 1, TC_FEEDBACK_HIGH_GAIN = 2, TC_FEEDBACK_TOAST = 3 };
enum { TC_COST_PENDULUM = 0, TC_COST_CARTPOLE = 1, TC_COST_VEHICLE = 2 };
enum { TC_HISTORY_ZERO_PAST = 0, TC_HISTORY_EQUAL_LAG = 1 };
enum { TC_INITIAL_NONE = 0, TC_INITIAL_STRAIGHT_AHEAD = 1 };

/* SMPPIConfig (toast_controller/smppi.py); noise_sigma is the full m x m covariance, row-major. */
typedef struct {
    int32_t num_samples;
    int32_t horizon;
    double action_min[TC_MAX_M];
    double action_max[TC_MAX_M];
    double control_min[TC_MAX_M];
    double control_max[TC_MAX_M];
    double noise_sigma[TC_MAX_M * TC_MAX_M];
    double noise_mu[TC_MAX_M];
    int32_t has_noise_mu;
    double temperature;
    double perturbation_weight;
    double smoothness_weight[TC_MAX_M];
    double action_dt;
    double pure_noise_fraction;
    int32_t shift_nominal;
} TcSmppiConfig;

/* The running cost (toast_controller/costs.py). params by kind:
 *   pendulum: [theta_weight, theta_dot_weight]
 *   cartpole: [x_weight, x_dot_weight, theta_weight, theta_dot_weight]
 *   vehicle:  [v_ref, track_weight, speed_weight, slip_weight, track_scale, discount, slip_limit,
 *              slip_penalty, crash_threshold, crash_penalty, outside] (discount over the horizon) */
typedef struct {
    int32_t kind;
    int32_t target_down; /* 0: up, 1: down (pendulum, cart-pole) */
    double params[12];
} TcCostConfig;

/* ControllerConfig (toast_controller/unit.py); matrices row-major with the model's n, m. */
typedef struct {
    int32_t feedback;
    double dt_mpc;
    double dt_feedback;
    double Q[TC_MAX_N * TC_MAX_N];
    double R[TC_MAX_M * TC_MAX_M];
    double low_gain[TC_MAX_M * TC_MAX_N];
    double high_gain[TC_MAX_M * TC_MAX_N];
    int32_t gain_flip_angle;   /* -1: none */
    int32_t gain_flip_columns[TC_MAX_N];
    int32_t n_gain_flip_columns;
    int32_t gain_vehicle_frame[3]; /* (px, py, yaw) indices, or -1 -1 -1 */
    int32_t history_linearisation;
    int32_t angle_states[TC_MAX_N];
    int32_t n_angle_states;    /* -1: the model's angle states */
    int32_t initial_action;
    uint64_t seed;
    TcSmppiConfig smppi;
    TcCostConfig cost;
} TcConfig;

/* What step() exposes (ControllerUnit.internals()). */
typedef struct {
    double t_mpc;
    int32_t mpc_updated;
    double interp_s;
    double x0_star[TC_MAX_N];
    double u0_star[TC_MAX_M];
    double x1_star[TC_MAX_N];
    double K[TC_MAX_M * TC_MAX_N];
    double reference[TC_MAX_N];
    double error[TC_MAX_N];
    double feedback_term[TC_MAX_M];
    double u[TC_MAX_M];
    double mpc_cost_min;
    double mpc_cost_mean;
    double mpc_effective_samples;
    int32_t riccati_fallback;
    int32_t riccati_fallback_count;
} TcInternals;

/* ---- model (weights file written by toast_controller/export/native_weights.py) ---------------- */
TC_API TcModel *tc_model_load(const char *path, char *err, size_t err_len);
TC_API void tc_model_free(TcModel *model);
/* n physical states, m actions, H history, S rollout-state width (n + (H-1)(n+m)). */
TC_API void tc_model_dims(const TcModel *model, int *n, int *m, int *history, int *rollout_dim);
TC_API double tc_model_dt(const TcModel *model);
/* Rollout step (NeuralDynamics.forward) in float32 for K rows: x [K][S], a [K][m] -> out [K][S]. */
TC_API int tc_model_rollout_f32(const TcModel *model, int K, const float *x, const float *a, float *out);
/* The same by path: mode 0 = row by row with libm's tanhf (the reference, the first version),
 * 1 = blocked GEMM with libm's tanhf (bit-identical to 0; the default of tc_model_rollout_f32),
 * 2 = blocked with tc_tanh_f32 (the controller's default: 2-6 times faster than 1, within one ulp
 * of the correctly rounded tanh, as torch's own float32 tanh; the closed-loop equality with torch
 * is the same with 1 and 2: docs/controller.md). Modes 1 and 2 use the default kernel (AVX-512,
 * else AVX2, else SSE2); 3 and 4
 * are mode 1 with the plain-loop and the SSE2 kernel (the tests check that all give the same bits). */
TC_API int tc_model_rollout_f32_mode(const TcModel *model, int K, const float *x, const float *a, float *out,
                                     int mode);
/* The controller's float32 tanh on n values (in, out the same array or not overlapping;
 * vectorisable: computed in float64 with an exp
 * polynomial, rounded once; tests/test_native_controller.py checks it against libm). */
TC_API void tc_tanh_f32(const float *in, float *out, size_t n);
/* The bf16 kernel's tanh (fast forward, TC_KERNEL_BF16), float32 arithmetic throughout: with
 * AVX-512 (the bf16 kernel's own) a clamped rational, relative error below 1e-4 (5.7e-5 measured,
 * tests/test_native_controller.py); elsewhere an exp-based formula within a few float32 ulps. In
 * and out must not overlap. */
TC_API void tc_tanh_f32_bf16(const float *in, float *out, size_t n);
/* The int8 kernel's inputs (TC_KERNEL_INT8): tanh(in[i]) on a grid of 1/127 as the byte
 * 127 tanh + 128 rounded to nearest, by a clamped rational of absolute error below 1e-4 (7.4e-5
 * measured; the tests bound it); nothing where the CPU lacks AVX512_VNNI. */
TC_API void tc_tanh_u8(const float *in, uint8_t *out, size_t n);
/* The float32 running cost (tc_cost.c) of K rows x [K][S] at horizon index t into q [K], the
 * vehicle's rows with the AVX-512 loop (wide != 0, where the CPU has it) or the scalar one (the
 * same bits; tests/test_native_cost.py). -1 for bad arguments (a vehicle cost needs the map). */
TC_API int tc_cost_eval_f32(const TcCostConfig *cost, const TcCostMap *map, int t, int K, int S, const float *x,
                            float *q, int wide);
/* The float32 SMPPI's normals (tc_noise.c): n of them from the stream seeded with `seed`, with
 * the AVX-512 loop (wide != 0, where the CPU has it) or the scalar one; the same bits either way
 * (tests/test_native_controller.py checks that, and the distribution). */
TC_API void tc_normals_f32(uint64_t seed, float *out, size_t n, int wide);
/* The rollout step in float64 (tc_model_f64.c: the float32 weights widened exactly, libm's sin, cos,
 * tanh; what torch computes with the model .to(torch.float64)): x [K][S], a [K][m] -> out [K][S]. */
TC_API int tc_model_rollout_f64(const TcModel *model, int K, const double *x, const double *a, double *out);
/* One step of the physical model at (x, u, past [H-1][n+m]) in float64 with its Jacobians
 * A [n][n], B [n][m] (closed-form backprop through the MLP and the kinematics). */
TC_API int tc_model_linearise(const TcModel *model, const double *x, const double *u, const double *past,
                              int history_linearisation, double *x1, double *A, double *B);

/* ---- cost map (the vehicle's track, a record file) ------------------------------------------- */
TC_API TcCostMap *tc_cost_map_load(const char *path, char *err, size_t err_len);
TC_API void tc_cost_map_free(TcCostMap *map);

/* ---- discrete Riccati ------------------------------------------------------------------------ */
/* Stabilising solution P of the DARE and K = (R + B'PB)^-1 B'PA. Returns 0 when converged and
 * stabilising, else nonzero with a reason in err. residual / radius may be NULL. */
TC_API int tc_dare(int n, int m, const double *A, const double *B, const double *Q, const double *R,
                   double *K, double *P, double *residual, double *radius, char *err, size_t err_len);

/* ---- controller ------------------------------------------------------------------------------ */
/* Fills cfg with the defaults of ControllerConfig + SMPPIConfig (the pendulum's) for n, m. */
TC_API void tc_config_default(TcConfig *cfg);
/* Checks the config against the model (messages name the field); NULL on error. The model and
 * the cost map (vehicle only, else NULL) are borrowed and must outlive the controller. */
TC_API TcController *tc_controller_new(const TcModel *model, const TcCostMap *map, const TcConfig *cfg,
                                       char *err, size_t err_len);
TC_API void tc_controller_free(TcController *c);
TC_API int tc_controller_reset(TcController *c, double t0, const double *x0, int reseed);
TC_API int tc_controller_step(TcController *c, double t, const double *x, double *u);
/* The same in phases, for a caller that computes the plan on another thread (the real-time CAN
 * node): plan_due says whether an MPC instant is due at t (1, 0; -1 before reset); plan_start takes
 * the state and advances the schedule and history (caller's thread); plan_compute runs SMPPI, x1*,
 * the Jacobians and Riccati and may run on any one thread meanwhile, while the caller goes on with
 * feedback (and internals) on the current plan; plan_commit makes it current. No
 * other plan_*, step or reset call may run during plan_compute. step = start + compute + commit
 * when due, then feedback. */
TC_API int tc_controller_plan_due(const TcController *c, double t);
TC_API int tc_controller_plan_start(TcController *c, double t, const double *x);
TC_API int tc_controller_plan_compute(TcController *c);
TC_API int tc_controller_plan_commit(TcController *c);
TC_API int tc_controller_feedback(TcController *c, double t, const double *x, double *u);
/* Standard-normal draws [T][m][K] for the next MPC command instead of the controller's own
 * generator (the equality test injects what torch drew). In float64 precision the float32 values
 * are widened; _f64 takes doubles (rounded to float32 in float32 precision). */
TC_API int tc_controller_inject_noise(TcController *c, const float *z, size_t count);
TC_API int tc_controller_inject_noise_f64(TcController *c, const double *z, size_t count);
TC_API void tc_controller_internals(const TcController *c, TcInternals *out);
TC_API const char *tc_controller_error(const TcController *c);
/* The nominal sequences U, A [T][m] of the last command (in float32 precision float32 values as
 * doubles). */
TC_API void tc_controller_sequences(const TcController *c, double *U, double *A);
/* The rollout start of the committed plan (the state it planned from and the past pairs, the
 * model's rollout_dim values): with the last command's A, the states the plan expects (for
 * displays). 0, or -1 without a committed plan or with len below rollout_dim. */
TC_API int tc_controller_plan_rollout_start(const TcController *c, double *x, int len);
/* Overwrite the nominal sequences U, A [T][m] (rounded to float32 in float32 precision): the
 * equality test starts each command from the Python controller's sequences, so rounding
 * differences do not accumulate. */
TC_API int tc_controller_set_sequences(TcController *c, const double *U, const double *A);
/* The forward path of the controller's rollouts: 0, 1, 2 as tc_model_rollout_f32_mode (default 2;
 * x1* and the Jacobians are float64). The benchmark times all three in one run. */
TC_API int tc_controller_set_forward(TcController *c, int mode);
/* Threads for the rollout of each SMPPI command (1 .. 64; default 1, docs/benchmarks.md): the
 * samples are split into fixed chunks of 128, which the threads take as they come; every sum
 * stays in its order, so the actions are bit-identical to one thread's for any count. */
TC_API int tc_controller_set_threads(TcController *c, int n);
/* The GEMM kernel of the blocked forward (modes 1 and 2), TC_KERNEL_*: plain loops, SSE2, AVX2
 * and AVX-512 (the default) give the same bits (each falls back to the next narrower one the
 * CPU lacks); TC_KERNEL_BF16 (the hidden-to-hidden layers' matmuls on bfloat16 inputs with
 * float32 sums, AVX512_BF16; with mode 2 the float32 tc_tanh_f32_bf16) and TC_KERNEL_INT8 (the
 * same layers on tanh values quantised to 1/127 and int8 weights, int32 sums, AVX512_VNNI; the
 * same tanh) are opt-in precision trade-offs, refused where the CPU lacks the instructions. */
enum { TC_KERNEL_PLAIN = 0, TC_KERNEL_SSE2 = 1, TC_KERNEL_AVX2 = 2, TC_KERNEL_AVX512 = 3, TC_KERNEL_BF16 = 4,
       TC_KERNEL_INT8 = 5 };
TC_API int tc_controller_set_kernel(TcController *c, int kernel);
/* 1 when this CPU and build run `kernel` as itself (not a fallback). */
TC_API int tc_kernel_available(int kernel);
/* The blocked forward with an explicit tanh (0 libm's tanhf, 1 tc_tanh_f32) and kernel. */
TC_API int tc_model_rollout_f32_kernel(const TcModel *model, int K, const float *x, const float *a, float *out,
                                       int fast_tanh, int kernel);
/* SMPPI's precision (TC_PRECISION_*): float32 (the default: the rollouts, costs, weights and
 * command in float32, the sums over samples in float64) or float64 (all of SMPPI in double, as
 * toast_controller/smppi.py with dtype float64: ControllerConfig(dtype="float64"); plain loops,
 * several times slower, docs/controller.md). x1*, the Jacobians and Riccati are float64 in both.
 * Between commands (not during plan_compute); the nominal sequences carry over (rounded to
 * float32 going back), noise injected and not used yet is dropped. The float64 buffers (about
 * twice the float32 ones) are allocated at the first switch: -1 with a message if they cannot be. */
enum { TC_PRECISION_FLOAT32 = 0, TC_PRECISION_FLOAT64 = 1 };
TC_API int tc_controller_set_precision(TcController *c, int precision);
TC_API int tc_controller_precision(const TcController *c);
TC_API size_t tc_config_size(void);
TC_API size_t tc_internals_size(void);

#endif
