/* Drives the native controller through a short closed loop and its error paths, for valgrind
 * memcheck (tests/test_native_controller.py):
 *   tc_memcheck WEIGHTS [COST_MAP]   (pendulum model: 2 states, 1 action; vehicle with a map)
 * The closed loop runs its rollouts on two threads (the pool's start, restart and teardown), in
 * float32, then in float64 (its buffers allocated, injected float64 noise used) and back. */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "tc_native.h"

int main(int argc, char **argv)
{
    char err[TC_ERR_LEN];
    TcConfig cfg;
    TcModel *model;
    TcController *c;
    TcInternals in;
    double x[2] = {3.14159, 0.0}, u[1], bad[2] = {NAN, 0.0}, *z;
    int k, n, m, H, S;
    size_t i;
    if (argc < 2) {
        fprintf(stderr, "usage: tc_memcheck WEIGHTS\n");
        return 2;
    }
    model = tc_model_load(argv[1], err, sizeof err);
    if (model == NULL) {
        fprintf(stderr, "%s\n", err);
        return 1;
    }
    tc_model_dims(model, &n, &m, &H, &S);
    if (n != 2 || m != 1) {
        fprintf(stderr, "expected the pendulum model\n");
        return 1;
    }
    tc_config_default(&cfg);
    cfg.Q[0] = 1.0; cfg.Q[3] = 0.1; cfg.R[0] = 0.001;
    cfg.smppi.num_samples = 200;
    cfg.smppi.noise_sigma[0] = 0.01;
    cfg.smppi.num_samples = 0; /* refused */
    if (tc_controller_new(model, NULL, &cfg, err, sizeof err) != NULL || strstr(err, "num_samples") == NULL)
        return 1;
    cfg.smppi.num_samples = 200;
    c = tc_controller_new(model, NULL, &cfg, err, sizeof err);
    if (c == NULL) {
        fprintf(stderr, "%s\n", err);
        return 1;
    }
    if (tc_controller_step(c, 0.0, x, u) == 0) /* before reset */
        return 1;
    /* the rollout's thread pool: started, restarted with another count, refused, kept at 2 */
    if (tc_controller_set_threads(c, 3) != 0 || tc_controller_set_threads(c, 2) != 0 ||
        tc_controller_set_threads(c, 0) == 0 || tc_controller_set_kernel(c, 99) == 0) {
        fprintf(stderr, "set_threads / set_kernel: %s\n", tc_controller_error(c));
        return 1;
    }
    if (tc_controller_reset(c, 0.0, x, 1) != 0)
        return 1;
    for (k = 0; k < 40; ++k) {
        if (tc_controller_step(c, k * 0.01, x, u) != 0) {
            fprintf(stderr, "%s\n", tc_controller_error(c));
            return 1;
        }
        x[1] += 0.01 * (7.5 * sin(x[0]) + 3.0 * u[0]);
        x[0] += 0.01 * x[1];
    }
    /* float64: refused values, then 20 steps with injected float64 noise at the first command */
    if (tc_controller_set_precision(c, 2) == 0 || tc_controller_set_precision(c, TC_PRECISION_FLOAT64) != 0 ||
        tc_controller_precision(c) != TC_PRECISION_FLOAT64) {
        fprintf(stderr, "set_precision: %s\n", tc_controller_error(c));
        return 1;
    }
    z = malloc(sizeof(double) * 15 * 200);
    if (z == NULL)
        return 1;
    for (i = 0; i < 15 * 200; ++i)
        z[i] = sin(0.37 * (double)i);
    if (tc_controller_inject_noise_f64(c, z, 3) == 0 || tc_controller_inject_noise_f64(c, z, 15 * 200) != 0) {
        free(z);
        return 1;
    }
    free(z);
    for (k = 40; k < 70; ++k) {
        if (k == 60 && tc_controller_set_precision(c, TC_PRECISION_FLOAT32) != 0) /* and back */
            return 1;
        if (tc_controller_step(c, k * 0.01, x, u) != 0) {
            fprintf(stderr, "%s\n", tc_controller_error(c));
            return 1;
        }
        x[1] += 0.01 * (7.5 * sin(x[0]) + 3.0 * u[0]);
        x[0] += 0.01 * x[1];
    }
    if (tc_controller_step(c, 0.7, bad, u) == 0)
        return 1;
    tc_controller_internals(c, &in);
    printf("u %g gain %g %g fallbacks %d\n", u[0], in.K[0], in.K[1], in.riccati_fallback_count);
    tc_controller_free(c);
    tc_model_free(model);
    return 0;
}
