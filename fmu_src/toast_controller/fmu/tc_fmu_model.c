/* The native TOAST controller as a discrete-time model of the shared FMI layer (fmu_model.h):
 * FMI 3.0 and FMI 2.0 co-simulation FMUs with the variables of the pythonfmu3 controller FMU.
 *
 * The per-plant spec (model.toml) is generated at export time by
 * toast_controller/export/native_fmu.py from toast_controller/export/interface.py, so the variable
 * names, order and types equal the pythonfmu3 FMU's: inputs (the plant's states), outputs (actions,
 * feedback terms, u0*, reference, gain_norm, mpc_updated, mpc_cost_min, mpc_cost_mean,
 * riccati_fallback_count) and the parameters. This file does not know the names: it walks the
 * generated variable table in its order (inputs, outputs, parameters by their interface.py
 * prefixes) and checks the counts against the model's n and m.
 *
 * Resources: weights.bin (the model, toast_controller/export/native_weights.py), controller.bin
 * (the TcConfig the exporter derived from the plant's ControllerConfig: periods, cost, angle
 * indices, flip columns, ...; the parameters override their fields) and, for a race plant,
 * cost_map.bin. Timing as the pythonfmu3 FMU's: doStep(t, h) reads the state at t and outputs the
 * action for [t, t + h); the unit is reset at the first doStep. Heap state (the controller):
 * canGetAndSetFMUState = false. */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmu_model.h"
#include "tc_internal.h"
#include "tc_native.h"

typedef struct {
    TcModel *model;
    TcCostMap *map;
    TcController *ctl;
    int n, m;
    int needs_reset;
} TcFmuData;

/* ---- the variable table in its order --------------------------------------------------------- */

static int collect(FmuCausality causality, const FmuVariable **out, int max)
{
    size_t i;
    int k = 0;
    for (i = 0; i < MODEL_N_VARIABLES; ++i)
        if (MODEL_VARIABLES[i].causality == causality) {
            if (k < max) out[k] = &MODEL_VARIABLES[i];
            ++k;
        }
    return k;
}

#define AT(v, var) ((char *)(v) + (var)->offset)
#define F64(v, var) (*(double *)(void *)AT(v, var))
#define I32(v, var) (*(int32_t *)(void *)AT(v, var))
#define BOOL(v, var) (*(bool *)(void *)AT(v, var))
#define STR(v, var) ((const char *)AT(v, var))

static int starts_with(const char *s, const char *prefix) { return strncmp(s, prefix, strlen(prefix)) == 0; }

static int lookup_kind(const char *value, const char *const *names, int count)
{
    int i;
    for (i = 0; i < count; ++i)
        if (strcmp(value, names[i]) == 0) return i;
    return -1;
}

static const char *const FEEDBACK_NAMES[] = {"none", "low_gain", "high_gain", "toast"};
static const char *const TARGET_NAMES[] = {"up", "down"};

/* Counts of the per-state / per-action parameter groups, in interface.py's order. */
enum { G_Q, G_R, G_LOW, G_HIGH, G_AMIN, G_AMAX, G_CMIN, G_CMAX, G_SIGMA, G_SMOOTH, G_COUNT };
static const char *const GROUP_PREFIX[G_COUNT] = {
    "Q_", "R_", "low_gain_", "high_gain_", "smppi_action_min_", "smppi_action_max_",
    "smppi_control_min_", "smppi_control_max_", "smppi_noise_sigma_", "smppi_smoothness_weight_"};

/* Applies the parameters in v onto cfg and *precision (cfg NULL: only checks them). n, m < 0:
 * not known yet (model_initialize), the group counts are checked for consistency only. Logs and
 * returns 0 on a bad value. */
static int apply_parameters(const FmuInstance *inst, const ModelVariables *v, TcConfig *cfg, int *precision, int n,
                            int m)
{
    const FmuVariable *par[512];
    int n_par = collect(FMU_CAUSALITY_PARAMETER, par, 512), i, g, count[G_COUNT] = {0};
    if (n_par > 512) {
        fmu_log(inst, FMU_ERROR, "controller FMU: %d parameters, at most 512", n_par);
        return 0;
    }
    for (i = 0; i < n_par; ++i) {
        const FmuVariable *var = par[i];
        const char *name = var->name;
        if (strcmp(name, "feedback") == 0 || strcmp(name, "target") == 0) {
            int feedback = strcmp(name, "feedback") == 0;
            int k = feedback ? lookup_kind(STR(v, var), FEEDBACK_NAMES, 4) : lookup_kind(STR(v, var), TARGET_NAMES, 2);
            if (k < 0) {
                fmu_log(inst, FMU_ERROR, "controller FMU: parameter %s = '%s', expected one of %s", name,
                        STR(v, var), feedback ? "none, low_gain, high_gain, toast" : "up, down");
                return 0;
            }
            if (cfg != NULL && feedback) cfg->feedback = k;
            if (cfg != NULL && !feedback && cfg->cost.kind != TC_COST_VEHICLE) cfg->cost.target_down = k;
        } else if (strcmp(name, "dtype") == 0) { /* SMPPI's precision (tc_controller_set_precision) */
            const int f64 = strcmp(STR(v, var), "float64") == 0;
            if (!f64 && strcmp(STR(v, var), "float32") != 0) {
                fmu_log(inst, FMU_ERROR, "controller FMU: parameter dtype = '%s', expected one of float32, float64",
                        STR(v, var));
                return 0;
            }
            if (precision != NULL) *precision = f64 ? TC_PRECISION_FLOAT64 : TC_PRECISION_FLOAT32;
        } else if (strcmp(name, "seed") == 0) {
            if (cfg != NULL) cfg->seed = (uint64_t)(int64_t)I32(v, var);
        } else if (strcmp(name, "torch_threads") == 0) {
            if (I32(v, var) < 0) {
                fmu_log(inst, FMU_ERROR, "controller FMU: parameter torch_threads = %d must be >= 0 "
                        "(the native controller ignores it)", (int)I32(v, var));
                return 0;
            }
        } else if (strcmp(name, "smppi_num_samples") == 0 || strcmp(name, "smppi_horizon") == 0) {
            const int samples = strcmp(name, "smppi_num_samples") == 0, limit = samples ? 1000000 : 1000;
            const int32_t value = I32(v, var);
            if (value < 1 || value > limit) {
                fmu_log(inst, FMU_ERROR, "controller FMU: parameter %s = %d is out of range (1 .. %d)", name,
                        (int)value, limit);
                return 0;
            }
            if (cfg != NULL) *(samples ? &cfg->smppi.num_samples : &cfg->smppi.horizon) = value;
        } else if (strcmp(name, "smppi_shift_nominal") == 0) {
            if (cfg != NULL) cfg->smppi.shift_nominal = BOOL(v, var) ? 1 : 0;
        } else if (strcmp(name, "smppi_temperature") == 0) {
            if (cfg != NULL) cfg->smppi.temperature = F64(v, var);
        } else if (strcmp(name, "smppi_perturbation_weight") == 0) {
            if (cfg != NULL) cfg->smppi.perturbation_weight = F64(v, var);
        } else if (strcmp(name, "smppi_action_dt") == 0) {
            if (cfg != NULL) cfg->smppi.action_dt = F64(v, var);
        } else if (strcmp(name, "smppi_pure_noise_fraction") == 0) {
            if (cfg != NULL) cfg->smppi.pure_noise_fraction = F64(v, var);
        } else {
            for (g = 0; g < G_COUNT; ++g)
                if (starts_with(name, GROUP_PREFIX[g])) break;
            if (g == G_COUNT || var->type != FMU_TYPE_FLOAT64) {
                fmu_log(inst, FMU_ERROR, "controller FMU: parameter '%s' is not one this controller knows", name);
                return 0;
            }
            if (cfg != NULL) {
                int k = count[g];
                double value = F64(v, var);
                int limit = (g == G_Q) ? n : (g == G_LOW || g == G_HIGH) ? m * n : m;
                if (k >= limit) {
                    fmu_log(inst, FMU_ERROR, "controller FMU: parameter '%s' beyond the model's %d states, %d "
                            "actions", name, n, m);
                    return 0;
                }
                switch (g) {
                case G_Q: cfg->Q[k * n + k] = value; break;
                case G_R: cfg->R[k * m + k] = value; break;
                case G_LOW: cfg->low_gain[k] = value; break;
                case G_HIGH: cfg->high_gain[k] = value; break;
                case G_AMIN: cfg->smppi.action_min[k] = value; break;
                case G_AMAX: cfg->smppi.action_max[k] = value; break;
                case G_CMIN: cfg->smppi.control_min[k] = value; break;
                case G_CMAX: cfg->smppi.control_max[k] = value; break;
                case G_SIGMA: cfg->smppi.noise_sigma[k * m + k] = value; break;
                case G_SMOOTH: cfg->smppi.smoothness_weight[k] = value; break;
                }
            }
            count[g] += 1;
        }
    }
    if (cfg != NULL) {
        for (g = 0; g < G_COUNT; ++g) {
            int want = (g == G_Q) ? n : (g == G_LOW || g == G_HIGH) ? m * n : m;
            if (count[g] != want) {
                fmu_log(inst, FMU_ERROR, "controller FMU: %d '%s*' parameters, the model has %d states and %d "
                        "actions (FMU and weights from different exports?)", count[g], GROUP_PREFIX[g], n, m);
                return 0;
            }
        }
    }
    return 1;
}

/* ---- controller.bin: the exported TcConfig ----------------------------------------------------- */

typedef struct {
    const char *name;
    int type; /* TC_REC_INT32 or TC_REC_FLOAT64 */
    size_t offset;
    uint32_t count;
} ConfigField;

#define CF_I(field, k) {#field, TC_REC_INT32, offsetof(TcConfig, field), k}
#define CF_D(field, k) {#field, TC_REC_FLOAT64, offsetof(TcConfig, field), k}
static const ConfigField CONFIG_FIELDS[] = {
    CF_I(feedback, 1), CF_D(dt_mpc, 1), CF_D(dt_feedback, 1), CF_D(Q, TC_MAX_N * TC_MAX_N),
    CF_D(R, TC_MAX_M * TC_MAX_M), CF_D(low_gain, TC_MAX_M * TC_MAX_N), CF_D(high_gain, TC_MAX_M * TC_MAX_N),
    CF_I(gain_flip_angle, 1), CF_I(gain_flip_columns, TC_MAX_N), CF_I(n_gain_flip_columns, 1),
    CF_I(gain_vehicle_frame, 3), CF_I(history_linearisation, 1), CF_I(angle_states, TC_MAX_N),
    CF_I(n_angle_states, 1), CF_I(initial_action, 1),
    CF_I(smppi.num_samples, 1), CF_I(smppi.horizon, 1), CF_D(smppi.action_min, TC_MAX_M),
    CF_D(smppi.action_max, TC_MAX_M), CF_D(smppi.control_min, TC_MAX_M), CF_D(smppi.control_max, TC_MAX_M),
    CF_D(smppi.noise_sigma, TC_MAX_M * TC_MAX_M), CF_D(smppi.noise_mu, TC_MAX_M), CF_I(smppi.has_noise_mu, 1),
    CF_D(smppi.temperature, 1), CF_D(smppi.perturbation_weight, 1), CF_D(smppi.smoothness_weight, TC_MAX_M),
    CF_D(smppi.action_dt, 1), CF_D(smppi.pure_noise_fraction, 1), CF_I(smppi.shift_nominal, 1),
    CF_I(cost.kind, 1), CF_I(cost.target_down, 1), CF_D(cost.params, 12),
};

static int read_config(const char *path, TcConfig *cfg, char *err, size_t err_len)
{
    TcRecordFile file;
    size_t i;
    if (tc_records_read(path, &file, err, err_len) != 0) return -1;
    tc_config_default(cfg);
    for (i = 0; i < sizeof CONFIG_FIELDS / sizeof CONFIG_FIELDS[0]; ++i) {
        const ConfigField *f = &CONFIG_FIELDS[i];
        const TcRecord *r = tc_records_find(&file, f->name, f->type, f->count, err, err_len);
        if (r == NULL) {
            tc_records_free(&file);
            return -1;
        }
        if (f->type == TC_REC_INT32) tc_record_int32(r, (int32_t *)(void *)((char *)cfg + f->offset));
        else tc_record_float64(r, (double *)(void *)((char *)cfg + f->offset));
    }
    tc_records_free(&file);
    return 0;
}

/* ---- the model callbacks ----------------------------------------------------------------------- */

FmuStatus model_initialize(const FmuInstance *inst, ModelVariables *v, double x[])
{
    (void)x;
    return apply_parameters(inst, v, NULL, NULL, -1, -1) ? FMU_OK : FMU_ERROR;
}

void model_outputs(const FmuInstance *inst, ModelVariables *v, double t, const double x[])
{
    (void)inst; (void)v; (void)t; (void)x; /* outputs are held: model_step writes them */
}

static void free_data(TcFmuData *d)
{
    if (d == NULL) return;
    tc_controller_free(d->ctl);
    tc_model_free(d->model);
    tc_cost_map_free(d->map);
    free(d);
}

void model_stop(FmuInstance *inst)
{
    free_data((TcFmuData *)fmu_model_data(inst));
    fmu_set_model_data(inst, NULL);
}

static int resource(const FmuInstance *inst, const char *file, char *path, size_t len)
{
    const char *dir = fmu_resource_dir(inst);
    if (dir == NULL) {
        fmu_log(inst, FMU_ERROR, "controller FMU: the master gave no resource location (needs %s)", file);
        return 0;
    }
    if ((size_t)snprintf(path, len, "%s%s", dir, file) >= len) {
        fmu_log(inst, FMU_ERROR, "controller FMU: resource path too long: %s%s", dir, file);
        return 0;
    }
    return 1;
}

FmuStatus model_start(FmuInstance *inst, ModelVariables *v)
{
    char path[4096], err[TC_ERR_LEN];
    const FmuVariable *vars[64];
    TcConfig cfg;
    TcFmuData *d;
    int history, rollout_dim, n_in, n_out, precision = TC_PRECISION_FLOAT32;

    d = (TcFmuData *)calloc(1, sizeof *d);
    if (d == NULL) {
        fmu_log(inst, FMU_ERROR, "controller FMU: out of memory");
        return FMU_ERROR;
    }
    if (!resource(inst, "controller.bin", path, sizeof path)) goto fail;
    if (read_config(path, &cfg, err, sizeof err) != 0) {
        fmu_log(inst, FMU_ERROR, "controller FMU: %s: %s", path, err);
        goto fail;
    }
    if (!resource(inst, "weights.bin", path, sizeof path)) goto fail;
    d->model = tc_model_load(path, err, sizeof err);
    if (d->model == NULL) {
        fmu_log(inst, FMU_ERROR, "controller FMU: %s: %s", path, err);
        goto fail;
    }
    tc_model_dims(d->model, &d->n, &d->m, &history, &rollout_dim);
    if (cfg.cost.kind == TC_COST_VEHICLE) {
        if (!resource(inst, "cost_map.bin", path, sizeof path)) goto fail;
        d->map = tc_cost_map_load(path, err, sizeof err);
        if (d->map == NULL) {
            fmu_log(inst, FMU_ERROR, "controller FMU: %s: %s", path, err);
            goto fail;
        }
    }
    n_in = collect(FMU_CAUSALITY_INPUT, vars, 64);
    n_out = collect(FMU_CAUSALITY_OUTPUT, vars, 64);
    if (n_in != d->n || n_out != 3 * d->m + d->n + 5) {
        fmu_log(inst, FMU_ERROR, "controller FMU: %d inputs and %d outputs, but the model has %d states and %d "
                "actions (FMU and weights from different exports?)", n_in, n_out, d->n, d->m);
        goto fail;
    }
    if (!apply_parameters(inst, v, &cfg, &precision, d->n, d->m)) goto fail;
    d->ctl = tc_controller_new(d->model, d->map, &cfg, err, sizeof err);
    if (d->ctl == NULL) {
        fmu_log(inst, FMU_ERROR, "controller FMU: cannot build the controller: %s", err);
        goto fail;
    }
    if (tc_controller_set_precision(d->ctl, precision) != 0) {
        fmu_log(inst, FMU_ERROR, "controller FMU: %s", tc_controller_error(d->ctl));
        goto fail;
    }
    d->needs_reset = 1;
    fmu_set_model_data(inst, d);
    return FMU_OK;
fail:
    free_data(d);
    return FMU_ERROR;
}

FmuStatus model_step(FmuInstance *inst, ModelVariables *v, double t, double h)
{
    TcFmuData *d = (TcFmuData *)fmu_model_data(inst);
    const FmuVariable *in[TC_MAX_N], *out[3 * TC_MAX_M + TC_MAX_N + 5];
    double x[TC_MAX_N], u[TC_MAX_M], gain = 0.0;
    TcInternals it;
    int i, k = 0, n_out;
    (void)h;
    if (d == NULL || d->ctl == NULL) {
        fmu_log(inst, FMU_ERROR, "controller FMU: doStep without a controller (initialization failed)");
        return FMU_ERROR;
    }
    collect(FMU_CAUSALITY_INPUT, in, TC_MAX_N);
    n_out = collect(FMU_CAUSALITY_OUTPUT, out, 3 * TC_MAX_M + TC_MAX_N + 5);
    for (i = 0; i < d->n; ++i) {
        x[i] = F64(v, in[i]);
        if (!isfinite(x[i])) { /* the layer refuses such inputs; a guard all the same */
            fmu_log(inst, FMU_ERROR, "controller FMU: input '%s' is not finite at t = %.17g", in[i]->name, t);
            return FMU_ERROR;
        }
    }
    if (d->needs_reset) {
        if (tc_controller_reset(d->ctl, t, x, 1) != 0) {
            fmu_log(inst, FMU_ERROR, "controller FMU: reset at t = %.17g failed: %s", t, tc_controller_error(d->ctl));
            return FMU_ERROR;
        }
        d->needs_reset = 0;
    }
    if (tc_controller_step(d->ctl, t, x, u) != 0) {
        fmu_log(inst, FMU_ERROR, "controller FMU: step at t = %.17g failed: %s", t, tc_controller_error(d->ctl));
        return FMU_ERROR;
    }
    tc_controller_internals(d->ctl, &it);
    for (i = 0; i < d->m * d->n; ++i) gain += it.K[i] * it.K[i];
    for (i = 0; i < d->m; ++i) F64(v, out[k++]) = u[i];
    for (i = 0; i < d->m; ++i) F64(v, out[k++]) = it.feedback_term[i];
    for (i = 0; i < d->m; ++i) F64(v, out[k++]) = it.u0_star[i];
    for (i = 0; i < d->n; ++i) F64(v, out[k++]) = it.reference[i];
    F64(v, out[k++]) = sqrt(gain);
    F64(v, out[k++]) = (double)it.mpc_updated;
    F64(v, out[k++]) = it.mpc_cost_min;
    F64(v, out[k++]) = it.mpc_cost_mean;
    F64(v, out[k++]) = (double)it.riccati_fallback_count;
    return k == n_out ? FMU_OK : FMU_ERROR;
}
