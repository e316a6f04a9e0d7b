/* Version-independent core of one FMU instance (see fmu_instance.h). */
#include "fmu_instance.h"

#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#define LOG_BUFFER_SIZE 1024
/* doStep accepts a communication point within this relative tolerance of the FMU's own time. */
#define TIME_REL_TOL 1e-9
#define SNAPSHOT_MAGIC 0x534e4150u /* "SNAP" */

typedef struct {
    uint32_t magic;
    uint32_t size;
    FmuDynamicState s;
} FmuSnapshot;

/* ---------------------------------------------------------------------------------------------
 * Logging */

/* Shortest of %.15g / %.17g that reads back as the same double ("0.03", not
 * "0.029999999999999999"), for messages that quote values. */
typedef struct {
    char s[32];
} Num;

static Num num(double value)
{
    Num n;
    snprintf(n.s, sizeof n.s, "%.15g", value);
    if (isfinite(value) && strtod(n.s, NULL) != value) snprintf(n.s, sizeof n.s, "%.17g", value);
    return n;
}

void fmu_log(const FmuInstance *inst, FmuStatus status, const char *fmt, ...)
{
    char message[LOG_BUFFER_SIZE];
    va_list args;
    const char *category;
    if (inst == NULL || inst->sink == NULL) return;
    if (status == FMU_OK && !inst->logging_on) return;
    va_start(args, fmt);
    vsnprintf(message, sizeof message, fmt, args);
    va_end(args);
    category = MODEL_LOG_CATEGORIES[status >= FMU_ERROR ? 0 : status >= FMU_WARNING ? 1 : 2];
    inst->sink(inst, status, category, message);
}

static const char *mode_name(FmuMode mode)
{
    switch (mode) {
    case FMU_MODE_INSTANTIATED: return "Instantiated";
    case FMU_MODE_INITIALIZATION: return "Initialization";
    case FMU_MODE_STEP: return "Step";
    case FMU_MODE_TERMINATED: return "Terminated";
    case FMU_MODE_ERROR: return "Error";
    }
    return "unknown";
}

bool fmu_check_mode(FmuInstance *inst, const char *func, unsigned allowed)
{
    if (inst == NULL || inst->magic != FMU_INSTANCE_MAGIC) return false; /* nobody to log to */
    if (((unsigned)inst->s.mode & allowed) == 0) {
        fmu_log(inst, FMU_ERROR, "%s: not allowed in %s mode", func, mode_name(inst->s.mode));
        return false;
    }
    return true;
}

FmuStatus fmu_set_debug_logging(FmuInstance *inst, const char *func, bool on, size_t n,
                                const char *const categories[])
{
    size_t i, j;
    if (n > 0 && categories == NULL) {
        fmu_log(inst, FMU_ERROR, "%s: categories is NULL with nCategories %lu", func, (unsigned long)n);
        return FMU_ERROR;
    }
    for (i = 0; i < n; ++i) {
        bool found = false;
        for (j = 0; j < MODEL_N_LOG_CATEGORIES; ++j)
            if (categories[i] != NULL && strcmp(categories[i], MODEL_LOG_CATEGORIES[j]) == 0) found = true;
        if (!found) {
            fmu_log(inst, FMU_ERROR, "%s: unknown log category '%s' (see LogCategories in "
                    "modelDescription.xml)", func, categories[i] != NULL ? categories[i] : "(null)");
            return FMU_ERROR;
        }
    }
    inst->logging_on = on; /* categories only filter debug messages; all of ours are logEvents */
    return FMU_OK;
}

bool fmu_check_arg(const FmuInstance *inst, const char *func, bool ok, const char *what)
{
    if (!ok) fmu_log(inst, FMU_ERROR, "%s: %s", func, what);
    return ok;
}

/* ---------------------------------------------------------------------------------------------
 * Life cycle */

static void set_start(FmuInstance *inst)
{
    memset(&inst->s, 0, sizeof inst->s);
    inst->s.mode = FMU_MODE_INSTANTIATED;
    inst->s.outputs_valid = false;
    model_set_start_values(&inst->s.v);
}

FmuInstance *fmu_instance_new(const char *name, FmuLogSink sink, void *environment,
                              bool logging_on)
{
    size_t len = strlen(name);
    FmuInstance *inst = (FmuInstance *)calloc(1, sizeof *inst);
    if (inst == NULL) return NULL;
    inst->name = (char *)malloc(len + 1);
    if (inst->name == NULL) {
        free(inst);
        return NULL;
    }
    memcpy(inst->name, name, len + 1);
    inst->magic = FMU_INSTANCE_MAGIC;
    inst->sink = sink;
    inst->environment = environment;
    inst->logging_on = logging_on;
    set_start(inst);
    return inst;
}

void fmu_instance_free(FmuInstance *inst)
{
    if (inst == NULL || inst->magic != FMU_INSTANCE_MAGIC) return;
#if MODEL_DISCRETE
    model_stop(inst);
#endif
    inst->magic = 0;
    free(inst->name);
    free(inst->resource_dir);
    free(inst->callbacks);
    free(inst);
}

void fmu_instance_reset(FmuInstance *inst)
{
#if MODEL_DISCRETE
    model_stop(inst);
#endif
    set_start(inst);
}

const char *fmu_resource_dir(const FmuInstance *inst) { return inst != NULL ? inst->resource_dir : NULL; }
void *fmu_model_data(const FmuInstance *inst) { return inst != NULL ? inst->model_data : NULL; }
void fmu_set_model_data(FmuInstance *inst, void *data)
{
    if (inst != NULL) inst->model_data = data;
}

static int hex_digit(char c)
{
    if (c >= '0' && c <= '9') return c - '0';
    if (c >= 'a' && c <= 'f') return c - 'a' + 10;
    if (c >= 'A' && c <= 'F') return c - 'A' + 10;
    return -1;
}

bool fmu_instance_set_resources(FmuInstance *inst, const char *location, bool is_uri)
{
    const char *p = location;
    size_t len, i, j = 0;
    char *dir;
    if (location == NULL || location[0] == '\0') return true;
    if (is_uri) {
        if (strncmp(p, "file://", 7) == 0) {
            p += 7;
            if (strncmp(p, "localhost/", 10) == 0) p += 9;
        } else if (strncmp(p, "file:/", 6) == 0) {
            p += 5;
        } else {
            fmu_log(inst, FMU_WARNING, "resource location '%s' is not a file: URI; no resources", location);
            return true;
        }
    }
    len = strlen(p);
    dir = (char *)malloc(len + 2);
    if (dir == NULL) return false;
    for (i = 0; i < len; ++i) {
        int hi, lo;
        if (is_uri && p[i] == '%' && i + 2 < len && (hi = hex_digit(p[i + 1])) >= 0 &&
            (lo = hex_digit(p[i + 2])) >= 0) {
            dir[j++] = (char)(hi * 16 + lo);
            i += 2;
        } else {
            dir[j++] = p[i];
        }
    }
    if (j == 0 || dir[j - 1] != '/') dir[j++] = '/';
    dir[j] = '\0';
    free(inst->resource_dir);
    inst->resource_dir = dir;
    return true;
}

FmuStatus fmu_enter_initialization(FmuInstance *inst, const char *func, double start_time,
                                   bool stop_time_defined, double stop_time)
{
    if (!isfinite(start_time)) {
        fmu_log(inst, FMU_ERROR, "%s: startTime %s is not finite", func, num(start_time).s);
        return FMU_ERROR;
    }
    if (stop_time_defined && !(isfinite(stop_time) && stop_time >= start_time)) {
        fmu_log(inst, FMU_ERROR, "%s: stopTime %s must be finite and >= startTime %s", func,
                num(stop_time).s, num(start_time).s);
        return FMU_ERROR;
    }
    inst->s.start_time = start_time;
    inst->s.stop_time_defined = stop_time_defined;
    inst->s.stop_time = stop_time;
    inst->s.v.time = start_time;
    inst->s.mode = FMU_MODE_INITIALIZATION;
    inst->s.outputs_valid = false;
    fmu_log(inst, FMU_OK, "%s: startTime %.17g", func, start_time);
    return FMU_OK;
}

/* Outputs must never carry a NaN silently: check every Float64 output/local after computing. */
static FmuStatus check_outputs_finite(FmuInstance *inst, const char *func)
{
    size_t i, k;
    for (i = 0; i < MODEL_N_VARIABLES; ++i) {
        const FmuVariable *var = &MODEL_VARIABLES[i];
        const double *p;
        if (var->type != FMU_TYPE_FLOAT64) continue;
        if (var->causality != FMU_CAUSALITY_OUTPUT && var->causality != FMU_CAUSALITY_LOCAL) continue;
        p = (const double *)((const char *)&inst->s.v + var->offset);
        for (k = 0; k < var->count; ++k) {
            if (!isfinite(p[k])) {
                fmu_log(inst, FMU_ERROR, "%s: output '%s'%s value %s is not finite at t=%s",
                        func, var->name, var->count > 1 ? " (an element)" : "", num(p[k]).s,
                        num(inst->s.v.time).s);
                return FMU_ERROR;
            }
        }
    }
    return FMU_OK;
}

static FmuStatus check_states_finite(FmuInstance *inst, const char *func, const double x[], double t)
{
    int i;
    for (i = 0; i < MODEL_N_STATES; ++i) {
        if (!isfinite(x[i])) {
            fmu_log(inst, FMU_ERROR, "%s: state '%s' is %s at t=%s", func, MODEL_STATE_NAMES[i],
                    num(x[i]).s, num(t).s);
            return FMU_ERROR;
        }
    }
    return FMU_OK;
}

/* Brings outputs up to date with (time, x, inputs). In initialization mode the states come from
 * the start-value parameters. */
static FmuStatus update_outputs(FmuInstance *inst, const char *func)
{
    FmuStatus status;
    if (inst->s.outputs_valid || inst->s.mode == FMU_MODE_ERROR) return FMU_OK;
    if (inst->s.mode == FMU_MODE_INITIALIZATION) {
        status = model_initialize(inst, &inst->s.v, inst->s.x);
        if (status > FMU_WARNING) return status;
        if (check_states_finite(inst, func, inst->s.x, inst->s.v.time) != FMU_OK) return FMU_ERROR;
    }
    model_outputs(inst, &inst->s.v, inst->s.v.time, inst->s.x);
    if (check_outputs_finite(inst, func) != FMU_OK) return FMU_ERROR;
    inst->s.outputs_valid = true;
    return FMU_OK;
}

FmuStatus fmu_exit_initialization(FmuInstance *inst, const char *func)
{
    FmuStatus status;
    inst->s.outputs_valid = false;
    status = update_outputs(inst, func);
    if (status > FMU_WARNING) return status; /* stays in initialization mode: fix and retry */
#if MODEL_DISCRETE
    {
        FmuStatus started;
        model_stop(inst);
        started = model_start(inst, &inst->s.v);
        if (started > FMU_WARNING) return started; /* stays in initialization mode */
        if (started > status) status = started;
    }
#endif
    inst->s.mode = FMU_MODE_STEP;
    fmu_log(inst, FMU_OK, "%s: step mode at t=%.17g", func, inst->s.v.time);
    return status;
}

/* ---------------------------------------------------------------------------------------------
 * The communication step: fixed-step RK4, inputs held over the step (a discrete model: its
 * model_step instead). */

#if !MODEL_DISCRETE
static bool rk4_step(FmuInstance *inst, double t, double dt, double x[])
{
    double k1[FMU_STATE_COUNT], k2[FMU_STATE_COUNT], k3[FMU_STATE_COUNT], k4[FMU_STATE_COUNT];
    double xt[FMU_STATE_COUNT];
    const ModelVariables *v = &inst->s.v;
    int i;
    if (!model_derivatives(inst, v, t, x, k1)) return false;
    for (i = 0; i < MODEL_N_STATES; ++i) xt[i] = x[i] + 0.5 * dt * k1[i];
    if (!model_derivatives(inst, v, t + 0.5 * dt, xt, k2)) return false;
    for (i = 0; i < MODEL_N_STATES; ++i) xt[i] = x[i] + 0.5 * dt * k2[i];
    if (!model_derivatives(inst, v, t + 0.5 * dt, xt, k3)) return false;
    for (i = 0; i < MODEL_N_STATES; ++i) xt[i] = x[i] + dt * k3[i];
    if (!model_derivatives(inst, v, t + dt, xt, k4)) return false;
    for (i = 0; i < MODEL_N_STATES; ++i) x[i] += dt / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]);
    return true;
}
#endif

FmuStatus fmu_do_step(FmuInstance *inst, const char *func, double t, double h)
{
    double now = inst->s.v.time;
    double tol = TIME_REL_TOL * fmax(1.0, fabs(now));
#if !MODEL_DISCRETE
    double x_saved[FMU_STATE_COUNT];
    double n_real, dt;
    unsigned long n, k;
#endif

    if (!(isfinite(h) && h > 0.0)) {
        fmu_log(inst, FMU_ERROR, "%s: communicationStepSize %s must be positive and finite", func, num(h).s);
        return FMU_ERROR;
    }
    if (!isfinite(t) || fabs(t - now) > tol) {
        fmu_log(inst, FMU_ERROR,
                "%s: currentCommunicationPoint %s differs from the FMU's time %s "
                "(the master must pass t = k*h)", func, num(t).s, num(now).s);
        return FMU_ERROR;
    }
    if (inst->s.stop_time_defined && t + h > inst->s.stop_time + tol) {
        fmu_log(inst, FMU_ERROR, "%s: step to %s goes past stopTime %s", func, num(t + h).s,
                num(inst->s.stop_time).s);
        return FMU_ERROR;
    }
#if MODEL_DISCRETE
    if (model_step(inst, &inst->s.v, t, h) > FMU_WARNING) {
        inst->s.mode = FMU_MODE_ERROR;
        return FMU_ERROR;
    }
#else
    n_real = ceil(h / inst->s.v.internal_step - 1e-9);
    if (n_real < 1.0) n_real = 1.0;
    /* at most 1e6 sub-steps (0.4 s of RK4 for the pendulum, 9.5 s for the vehicle): a step the master cannot
       interrupt stays bounded; also NaN, an internal_step that is not a positive number (set and restore
       refuse one) */
    if (!(n_real <= 1e6)) {
        fmu_log(inst, FMU_ERROR, "%s: communicationStepSize %s needs %.3g sub-steps of "
                "internal_step %s (limit 1e6)", func, num(h).s, n_real, num(inst->s.v.internal_step).s);
        return FMU_ERROR;
    }
    n = (unsigned long)n_real;
    dt = h / (double)n;
    memcpy(x_saved, inst->s.x, sizeof x_saved);
    for (k = 0; k < n; ++k) {
        double tk = t + (double)k * dt;
        if (!rk4_step(inst, tk, dt, inst->s.x) ||
            check_states_finite(inst, func, inst->s.x, tk + dt) != FMU_OK) {
            memcpy(inst->s.x, x_saved, sizeof x_saved);
            inst->s.mode = FMU_MODE_ERROR;
            return FMU_ERROR;
        }
    }
#endif
    inst->s.v.time = t + h;
    inst->s.outputs_valid = false;
    if (update_outputs(inst, func) != FMU_OK) {
        inst->s.mode = FMU_MODE_ERROR;
        return FMU_ERROR;
    }
    if (inst->logging_on) { /* the arguments cost more than the check */
#if MODEL_DISCRETE
        fmu_log(inst, FMU_OK, "%s: t=%s h=%s", func, num(t).s, num(h).s);
#else
        fmu_log(inst, FMU_OK, "%s: t=%s h=%s in %lu RK4 sub-steps", func, num(t).s, num(h).s, n);
#endif
    }
    return FMU_OK;
}

/* ---------------------------------------------------------------------------------------------
 * Value access */

static const char *type_name(FmuType type)
{
    switch (type) {
    case FMU_TYPE_FLOAT64: return "Float64";
    case FMU_TYPE_INT32: return "Int32";
    case FMU_TYPE_BOOLEAN: return "Boolean";
    case FMU_TYPE_STRING: return "String";
    }
    return "unknown";
}

static size_t type_size(FmuType type)
{
    switch (type) {
    case FMU_TYPE_FLOAT64: return sizeof(double);
    case FMU_TYPE_INT32: return sizeof(int32_t);
    case FMU_TYPE_BOOLEAN: return sizeof(bool);
    case FMU_TYPE_STRING: return FMU_STRING_CAPACITY;
    }
    return 0;
}

/* Looks up all VRs, checks their type and the total element count. */
static FmuStatus lookup(FmuInstance *inst, const char *func, const unsigned vr[], size_t nvr,
                        size_t n_values, const void *values, FmuType type)
{
    size_t i, total = 0;
    if (nvr == 0) return FMU_OK;
    if (vr == NULL || values == NULL) {
        fmu_log(inst, FMU_ERROR, "%s: valueReferences or values is NULL with %lu references", func,
                (unsigned long)nvr);
        return FMU_ERROR;
    }
    for (i = 0; i < nvr; ++i) {
        if (vr[i] >= MODEL_N_VARIABLES) {
            fmu_log(inst, FMU_ERROR, "%s: unknown valueReference %u", func, vr[i]);
            return FMU_ERROR;
        }
        if (MODEL_VARIABLES[vr[i]].type != type) {
            fmu_log(inst, FMU_ERROR, "%s: variable '%s' (valueReference %u) is %s, not %s", func,
                    MODEL_VARIABLES[vr[i]].name, vr[i], type_name(MODEL_VARIABLES[vr[i]].type),
                    type_name(type));
            return FMU_ERROR;
        }
        total += MODEL_VARIABLES[vr[i]].count;
    }
    if (total != n_values) {
        /* Name the variable at which the running count passes nValues (else the last one). */
        size_t bad = nvr - 1, upto = 0;
        for (i = 0; i < nvr; ++i) {
            upto += MODEL_VARIABLES[vr[i]].count;
            if (upto > n_values) { bad = i; break; }
        }
        fmu_log(inst, FMU_ERROR,
                "%s: nValues is %lu but the value references hold %lu values (variable '%s', "
                "valueReference %u, holds %lu)", func, (unsigned long)n_values, (unsigned long)total,
                MODEL_VARIABLES[vr[bad]].name, vr[bad], (unsigned long)MODEL_VARIABLES[vr[bad]].count);
        return FMU_ERROR;
    }
    return FMU_OK;
}

static FmuStatus get_values(FmuInstance *inst, const char *func, const unsigned vr[], size_t nvr,
                            void *values, size_t n_values, FmuType type)
{
    size_t i, pos = 0, sz = type_size(type);
    FmuStatus status;
    if (!fmu_check_mode(inst, func, FMU_MODE_INITIALIZATION | FMU_MODE_STEP | FMU_MODE_TERMINATED |
                                        FMU_MODE_ERROR))
        return FMU_ERROR;
    status = lookup(inst, func, vr, nvr, n_values, values, type);
    if (status != FMU_OK) return status;
    if (nvr == 0) return FMU_OK;
    status = update_outputs(inst, func);
    if (status > FMU_WARNING) return status;
    for (i = 0; i < nvr; ++i) {
        const FmuVariable *var = &MODEL_VARIABLES[vr[i]];
        memcpy((char *)values + pos * sz, (const char *)&inst->s.v + var->offset, var->count * sz);
        pos += var->count;
    }
    return FMU_OK;
}

static bool settable(FmuInstance *inst, const char *func, const FmuVariable *var)
{
    FmuMode mode = inst->s.mode;
    bool ok;
    switch (var->causality) {
    case FMU_CAUSALITY_INPUT: ok = true; break;
    case FMU_CAUSALITY_PARAMETER:
        ok = mode != FMU_MODE_STEP || var->variability == FMU_VARIABILITY_TUNABLE;
        break;
    default: ok = false; break;
    }
    if (!ok) {
        fmu_log(inst, FMU_ERROR, "%s: variable '%s' (valueReference %u, %s) cannot be set in %s mode",
                func, var->name, var->vr,
                var->causality == FMU_CAUSALITY_PARAMETER ? "fixed parameter"
                : var->causality == FMU_CAUSALITY_OUTPUT  ? "output"
                : var->causality == FMU_CAUSALITY_LOCAL   ? "local"
                                                          : "independent",
                mode_name(mode));
    }
    return ok;
}

static bool check_float64(FmuInstance *inst, const char *func, const FmuVariable *var, size_t k,
                          double value)
{
    char elem[32] = "";
    const char *problem = NULL;
    char bound[64] = "";
    if (var->count > 1) snprintf(elem, sizeof elem, "[%lu]", (unsigned long)k);
    if (!isfinite(value)) {
        problem = "is not finite";
    } else if (var->positive && !(value > 0.0)) {
        problem = "must be positive";
    } else if (var->has_min && value < var->min) {
        snprintf(bound, sizeof bound, "is below the minimum %s", num(var->min).s);
        problem = bound;
    } else if (var->has_max && value > var->max) {
        snprintf(bound, sizeof bound, "is above the maximum %s", num(var->max).s);
        problem = bound;
    }
    if (problem != NULL) {
        fmu_log(inst, FMU_ERROR, "%s: variable '%s%s' (valueReference %u): value %s %s", func,
                var->name, elem, var->vr, num(value).s, problem);
        return false;
    }
    return true;
}

static FmuStatus set_values(FmuInstance *inst, const char *func, const unsigned vr[], size_t nvr,
                            const void *values, size_t n_values, FmuType type)
{
    size_t i, k, pos = 0, sz = type_size(type);
    FmuStatus status;
    if (!fmu_check_mode(inst, func, FMU_MODE_INSTANTIATED | FMU_MODE_INITIALIZATION | FMU_MODE_STEP))
        return FMU_ERROR;
    status = lookup(inst, func, vr, nvr, n_values, values, type);
    if (status != FMU_OK || nvr == 0) return status;
    /* Check everything first: a rejected call changes nothing. */
    for (i = 0; i < nvr; ++i) {
        const FmuVariable *var = &MODEL_VARIABLES[vr[i]];
        if (!settable(inst, func, var)) return FMU_ERROR;
        if (type == FMU_TYPE_FLOAT64) {
            for (k = 0; k < var->count; ++k)
                if (!check_float64(inst, func, var, k, ((const double *)values)[pos + k]))
                    return FMU_ERROR;
        }
        pos += var->count;
    }
    pos = 0;
    for (i = 0; i < nvr; ++i) {
        const FmuVariable *var = &MODEL_VARIABLES[vr[i]];
        memcpy((char *)&inst->s.v + var->offset, (const char *)values + pos * sz, var->count * sz);
        pos += var->count;
    }
    inst->s.outputs_valid = false;
    return FMU_OK;
}

FmuStatus fmu_get_float64(FmuInstance *inst, const char *func, const unsigned vr[], size_t nvr,
                          double values[], size_t n_values)
{
    return get_values(inst, func, vr, nvr, values, n_values, FMU_TYPE_FLOAT64);
}
FmuStatus fmu_set_float64(FmuInstance *inst, const char *func, const unsigned vr[], size_t nvr,
                          const double values[], size_t n_values)
{
    return set_values(inst, func, vr, nvr, values, n_values, FMU_TYPE_FLOAT64);
}
FmuStatus fmu_get_int32(FmuInstance *inst, const char *func, const unsigned vr[], size_t nvr,
                        int32_t values[], size_t n_values)
{
    return get_values(inst, func, vr, nvr, values, n_values, FMU_TYPE_INT32);
}
FmuStatus fmu_set_int32(FmuInstance *inst, const char *func, const unsigned vr[], size_t nvr,
                        const int32_t values[], size_t n_values)
{
    return set_values(inst, func, vr, nvr, values, n_values, FMU_TYPE_INT32);
}
FmuStatus fmu_get_boolean(FmuInstance *inst, const char *func, const unsigned vr[], size_t nvr,
                          bool values[], size_t n_values)
{
    return get_values(inst, func, vr, nvr, values, n_values, FMU_TYPE_BOOLEAN);
}
FmuStatus fmu_set_boolean(FmuInstance *inst, const char *func, const unsigned vr[], size_t nvr,
                          const bool values[], size_t n_values)
{
    return set_values(inst, func, vr, nvr, values, n_values, FMU_TYPE_BOOLEAN);
}

FmuStatus fmu_get_string(FmuInstance *inst, const char *func, const unsigned vr[], size_t nvr,
                         const char *values[], size_t n_values)
{
    size_t i;
    FmuStatus status;
    if (!fmu_check_mode(inst, func, FMU_MODE_INITIALIZATION | FMU_MODE_STEP | FMU_MODE_TERMINATED |
                                        FMU_MODE_ERROR))
        return FMU_ERROR;
    status = lookup(inst, func, vr, nvr, n_values, values, FMU_TYPE_STRING);
    if (status != FMU_OK || nvr == 0) return status;
    for (i = 0; i < nvr; ++i) values[i] = (const char *)&inst->s.v + MODEL_VARIABLES[vr[i]].offset;
    return FMU_OK;
}

FmuStatus fmu_set_string(FmuInstance *inst, const char *func, const unsigned vr[], size_t nvr,
                         const char *const values[], size_t n_values)
{
    size_t i;
    FmuStatus status;
    if (!fmu_check_mode(inst, func, FMU_MODE_INSTANTIATED | FMU_MODE_INITIALIZATION | FMU_MODE_STEP))
        return FMU_ERROR;
    status = lookup(inst, func, vr, nvr, n_values, values, FMU_TYPE_STRING);
    if (status != FMU_OK || nvr == 0) return status;
    for (i = 0; i < nvr; ++i) { /* check everything first: a rejected call changes nothing */
        const FmuVariable *var = &MODEL_VARIABLES[vr[i]];
        if (!settable(inst, func, var)) return FMU_ERROR;
        if (values[i] == NULL) {
            fmu_log(inst, FMU_ERROR, "%s: variable '%s' (valueReference %u): value is NULL", func, var->name,
                    var->vr);
            return FMU_ERROR;
        }
        if (strlen(values[i]) >= FMU_STRING_CAPACITY) {
            fmu_log(inst, FMU_ERROR, "%s: variable '%s' (valueReference %u): value of %lu bytes is longer "
                    "than %d", func, var->name, var->vr, (unsigned long)strlen(values[i]),
                    FMU_STRING_CAPACITY - 1);
            return FMU_ERROR;
        }
    }
    for (i = 0; i < nvr; ++i) {
        char *dst = (char *)&inst->s.v + MODEL_VARIABLES[vr[i]].offset;
        memset(dst, 0, FMU_STRING_CAPACITY);
        memcpy(dst, values[i], strlen(values[i]));
    }
    inst->s.outputs_valid = false;
    return FMU_OK;
}

FmuStatus fmu_no_variables_of_type(FmuInstance *inst, const char *func, const unsigned vr[],
                                   size_t nvr, const char *type)
{
    if (!fmu_check_mode(inst, func, FMU_MODE_ANY)) return FMU_ERROR;
    if (nvr == 0) return FMU_OK;
    if (vr == NULL) {
        fmu_log(inst, FMU_ERROR, "%s: valueReferences is NULL", func);
        return FMU_ERROR;
    }
    fmu_log(inst, FMU_ERROR, "%s: valueReference %u is not a %s variable (this model has none)",
            func, vr[0], type);
    return FMU_ERROR;
}

FmuStatus fmu_unsupported(FmuInstance *inst, const char *func, const char *why)
{
    if (!fmu_check_mode(inst, func, FMU_MODE_ANY)) return FMU_ERROR;
    fmu_log(inst, FMU_ERROR, "%s: not supported by this FMU (%s)", func, why);
    return FMU_ERROR;
}

/* ---------------------------------------------------------------------------------------------
 * FMU-state snapshots
 *
 * In memory a snapshot is an FmuSnapshot (magic, size, a copy of the instance's dynamic state).
 * Serialized, it is the snapshot's bytes followed by a CRC-32 (IEEE, as zlib.crc32; 4 bytes,
 * little-endian) over those bytes, seeded with the CRC-32 of the instantiation token: a state of
 * another model or build is refused. The bytes come from outside, so deserialization trusts
 * nothing: besides magic, size, mode and checksum it validates every field it restores
 * (validate_snapshot below) and refuses the state with a message naming the field. */

#define CRC_SIZE 4u
#define SERIALIZED_SIZE (sizeof(FmuSnapshot) + CRC_SIZE)

/* The bool checks read bytes: a bool must be one byte holding 0 or 1. */
typedef char bool_size_check[(sizeof(bool) == 1) ? 1 : -1];

static bool valid_snapshot(const FmuSnapshot *snap)
{
    if (snap == NULL || snap->magic != SNAPSHOT_MAGIC || snap->size != sizeof(FmuSnapshot)) return false;
    switch (snap->s.mode) {
    case FMU_MODE_INSTANTIATED:
    case FMU_MODE_INITIALIZATION:
    case FMU_MODE_STEP:
    case FMU_MODE_TERMINATED:
    case FMU_MODE_ERROR: return true;
    }
    return false;
}

static uint32_t crc32_update(uint32_t crc, const unsigned char *p, size_t n)
{
    size_t i;
    int k;
    crc = ~crc;
    for (i = 0; i < n; ++i) {
        crc ^= p[i];
        for (k = 0; k < 8; ++k) crc = (crc >> 1) ^ (0xEDB88320u & (0u - (crc & 1u)));
    }
    return ~crc;
}

static uint32_t snapshot_crc(const unsigned char *bytes)
{
    const char *token = MODEL_INSTANTIATION_TOKEN;
    uint32_t crc = crc32_update(0u, (const unsigned char *)token, strlen(token));
    return crc32_update(crc, bytes, sizeof(FmuSnapshot));
}

/* raw: the snapshot's bytes; a bool byte other than 0/1 is refused before any bool is read. */
static bool valid_bool_byte(FmuInstance *inst, const char *where, const unsigned char *raw, size_t offset,
                            const char *name)
{
    if (raw[offset] <= 1u) return true;
    fmu_log(inst, FMU_ERROR, "%s: %s holds byte %u, not a Boolean (0 or 1)", where, name, (unsigned)raw[offset]);
    return false;
}

static bool finite_field(FmuInstance *inst, const char *where, double value, const char *name)
{
    if (isfinite(value)) return true;
    fmu_log(inst, FMU_ERROR, "%s: %s %s is not finite", where, name, num(value).s);
    return false;
}

/* Everything a serialized state restores, against what a live instance can hold in its mode:
 * Booleans 0/1; times finite (once initialization started) and stopTime >= startTime; every
 * parameter and input finite and within its positive/min/max bounds; states, outputs and locals
 * finite (outputs, locals and, during initialization, states may be stale-non-finite where the
 * instance would recompute them before use: Initialization or Error mode with outputs_valid
 * false); once initialized, the parameters pass model_initialize's cross-parameter checks
 * (counts within the arrays, ...), and the variables model_initialize derives from them (the
 * Vehicle's track tables) hold exactly what it derives. `where` prefixes each message. */
static bool validate_snapshot(FmuInstance *inst, const char *where, const unsigned char *raw)
{
    const FmuSnapshot *snap = (const FmuSnapshot *)(const void *)raw;
    const size_t v_at = offsetof(FmuSnapshot, s) + offsetof(FmuDynamicState, v);
    size_t i, k;
    FmuMode mode;
    bool outputs_valid, stale_outputs, stale_states;

    if (!valid_bool_byte(inst, where, raw, offsetof(FmuSnapshot, s) + offsetof(FmuDynamicState, outputs_valid),
                         "outputs_valid") ||
        !valid_bool_byte(inst, where, raw, offsetof(FmuSnapshot, s) + offsetof(FmuDynamicState, stop_time_defined),
                         "stop_time_defined"))
        return false;
    for (i = 0; i < MODEL_N_VARIABLES; ++i) {
        const FmuVariable *var = &MODEL_VARIABLES[i];
        if (var->type == FMU_TYPE_STRING && memchr(raw + v_at + var->offset, '\0', FMU_STRING_CAPACITY) == NULL) {
            fmu_log(inst, FMU_ERROR, "%s: String '%s' is not NUL-terminated", where, var->name);
            return false;
        }
        if (var->type != FMU_TYPE_BOOLEAN) continue;
        for (k = 0; k < var->count; ++k)
            if (!valid_bool_byte(inst, where, raw, v_at + var->offset + k, var->name)) return false;
    }
    mode = snap->s.mode;
    outputs_valid = snap->s.outputs_valid;
    if (mode == FMU_MODE_INSTANTIATED && outputs_valid) {
        fmu_log(inst, FMU_ERROR, "%s: outputs marked valid in Instantiated mode", where);
        return false;
    }
    /* FMI 2 stores setupExperiment's times unchecked until initialization starts */
    if (mode != FMU_MODE_INSTANTIATED) {
        if (!finite_field(inst, where, snap->s.start_time, "startTime")) return false;
        if (snap->s.stop_time_defined &&
            !(isfinite(snap->s.stop_time) && snap->s.stop_time >= snap->s.start_time)) {
            fmu_log(inst, FMU_ERROR, "%s: stopTime %s must be finite and >= startTime %s", where,
                    num(snap->s.stop_time).s, num(snap->s.start_time).s);
            return false;
        }
    }
    stale_outputs = !outputs_valid && (mode == FMU_MODE_INITIALIZATION || mode == FMU_MODE_ERROR);
    stale_states = !outputs_valid && mode == FMU_MODE_INITIALIZATION;
    for (i = 0; i < MODEL_N_VARIABLES; ++i) {
        const FmuVariable *var = &MODEL_VARIABLES[i];
        const double *p = (const double *)(const void *)((const char *)&snap->s.v + var->offset);
        if (var->type != FMU_TYPE_FLOAT64) continue;
        switch (var->causality) {
        case FMU_CAUSALITY_PARAMETER:
        case FMU_CAUSALITY_INPUT:
            for (k = 0; k < var->count; ++k)
                if (!check_float64(inst, where, var, k, p[k])) return false;
            break;
        case FMU_CAUSALITY_INDEPENDENT:
            if (!finite_field(inst, where, p[0], "time")) return false;
            break;
        case FMU_CAUSALITY_OUTPUT:
        case FMU_CAUSALITY_LOCAL:
            if (stale_outputs) break;
            for (k = 0; k < var->count; ++k)
                if (!isfinite(p[k])) {
                    fmu_log(inst, FMU_ERROR, "%s: %s '%s'%s value %s is not finite", where,
                            var->causality == FMU_CAUSALITY_OUTPUT ? "output" : "local", var->name,
                            var->count > 1 ? " (an element)" : "", num(p[k]).s);
                    return false;
                }
            break;
        }
    }
    if (!stale_states) {
        int j; /* int: MODEL_N_STATES may be 0 (a discrete model) */
        for (j = 0; j < MODEL_N_STATES; ++j)
            if (!isfinite(snap->s.x[j])) {
                fmu_log(inst, FMU_ERROR, "%s: state '%s' %s is not finite", where, MODEL_STATE_NAMES[j],
                        num(snap->s.x[j]).s);
                return false;
            }
    }
    if (mode == FMU_MODE_STEP || mode == FMU_MODE_TERMINATED || mode == FMU_MODE_ERROR ||
        (mode == FMU_MODE_INITIALIZATION && outputs_valid)) {
        /* these parameters passed model_initialize in the instance that saved the state */
        ModelVariables check;
        double x_scratch[FMU_STATE_COUNT];
        memcpy(&check, &snap->s.v, sizeof check);
        memset(x_scratch, 0, sizeof x_scratch);
        if (model_initialize(inst, &check, x_scratch) > FMU_WARNING) {
            fmu_log(inst, FMU_ERROR, "%s: its parameters fail the model's initialization checks (logged above)",
                    where);
            return false;
        }
        for (i = 0; i < MODEL_N_VARIABLES; ++i) {
            const FmuVariable *var = &MODEL_VARIABLES[i];
            if (var->causality == FMU_CAUSALITY_OUTPUT) continue; /* model_outputs' to write */
            if (memcmp((const char *)&check + var->offset, (const char *)&snap->s.v + var->offset,
                       var->count * type_size(var->type)) != 0) {
                fmu_log(inst, FMU_ERROR, "%s: variable '%s' (valueReference %u) differs from what the "
                        "parameters give at initialization", where, var->name, var->vr);
                return false;
            }
        }
    }
    return true;
}

FmuStatus fmu_get_state(FmuInstance *inst, const char *func, void **state)
{
    FmuSnapshot *snap;
    if (!fmu_check_mode(inst, func, FMU_MODE_ANY)) return FMU_ERROR;
    if (!MODEL_FMU_STATE)
        return fmu_unsupported(inst, func, "canGetAndSetFMUState = false: this model keeps heap state");
    if (!fmu_check_arg(inst, func, state != NULL, "FMUState pointer is NULL")) return FMU_ERROR;
    snap = (FmuSnapshot *)*state;
    if (snap == NULL) {
        snap = (FmuSnapshot *)calloc(1, sizeof *snap);
        if (snap == NULL) {
            fmu_log(inst, FMU_ERROR, "%s: out of memory", func);
            return FMU_ERROR;
        }
    } else if (!valid_snapshot(snap)) {
        fmu_log(inst, FMU_ERROR, "%s: *FMUState is not a state returned by this FMU", func);
        return FMU_ERROR;
    }
    snap->magic = SNAPSHOT_MAGIC;
    snap->size = (uint32_t)sizeof *snap;
    snap->s = inst->s;
    *state = snap;
    return FMU_OK;
}

FmuStatus fmu_set_state(FmuInstance *inst, const char *func, const void *state)
{
    const FmuSnapshot *snap = (const FmuSnapshot *)state;
    if (!fmu_check_mode(inst, func, FMU_MODE_ANY)) return FMU_ERROR;
    if (!MODEL_FMU_STATE)
        return fmu_unsupported(inst, func, "canGetAndSetFMUState = false: this model keeps heap state");
    if (!fmu_check_arg(inst, func, valid_snapshot(snap), "FMUState is NULL or not a state returned by this FMU"))
        return FMU_ERROR;
    inst->s = snap->s;
    return FMU_OK;
}

FmuStatus fmu_free_state(FmuInstance *inst, const char *func, void **state)
{
    FmuSnapshot *snap;
    if (!fmu_check_mode(inst, func, FMU_MODE_ANY)) return FMU_ERROR;
    if (!MODEL_FMU_STATE)
        return fmu_unsupported(inst, func, "canGetAndSetFMUState = false: this model keeps heap state");
    if (state == NULL || *state == NULL) return FMU_OK;
    snap = (FmuSnapshot *)*state;
    if (!fmu_check_arg(inst, func, valid_snapshot(snap), "FMUState is not a state returned by this FMU"))
        return FMU_ERROR;
    snap->magic = 0;
    free(snap);
    *state = NULL;
    return FMU_OK;
}

FmuStatus fmu_serialized_size(FmuInstance *inst, const char *func, const void *state, size_t *size)
{
    if (!fmu_check_mode(inst, func, FMU_MODE_ANY)) return FMU_ERROR;
    if (!MODEL_FMU_STATE)
        return fmu_unsupported(inst, func, "canGetAndSetFMUState = false: this model keeps heap state");
    if (!fmu_check_arg(inst, func, size != NULL, "size is NULL")) return FMU_ERROR;
    if (!fmu_check_arg(inst, func, valid_snapshot((const FmuSnapshot *)state),
                       "FMUState is NULL or not a state returned by this FMU"))
        return FMU_ERROR;
    *size = SERIALIZED_SIZE;
    return FMU_OK;
}

FmuStatus fmu_serialize_state(FmuInstance *inst, const char *func, const void *state,
                              unsigned char *buffer, size_t size)
{
    uint32_t crc;
    unsigned k;
    if (!fmu_check_mode(inst, func, FMU_MODE_ANY)) return FMU_ERROR;
    if (!MODEL_FMU_STATE)
        return fmu_unsupported(inst, func, "canGetAndSetFMUState = false: this model keeps heap state");
    if (!fmu_check_arg(inst, func, valid_snapshot((const FmuSnapshot *)state),
                       "FMUState is NULL or not a state returned by this FMU"))
        return FMU_ERROR;
    if (buffer == NULL || size != SERIALIZED_SIZE) {
        fmu_log(inst, FMU_ERROR, "%s: buffer is NULL or its size %lu is not %lu", func,
                (unsigned long)size, (unsigned long)SERIALIZED_SIZE);
        return FMU_ERROR;
    }
    memcpy(buffer, state, sizeof(FmuSnapshot));
    crc = snapshot_crc(buffer);
    for (k = 0; k < CRC_SIZE; ++k) buffer[sizeof(FmuSnapshot) + k] = (unsigned char)(crc >> (8u * k));
    return FMU_OK;
}

FmuStatus fmu_deserialize_state(FmuInstance *inst, const char *func, const unsigned char *buffer,
                                size_t size, void **state)
{
    FmuSnapshot tmp;
    char where[128];
    uint32_t crc = 0;
    unsigned k;
    if (!fmu_check_mode(inst, func, FMU_MODE_ANY)) return FMU_ERROR;
    if (!MODEL_FMU_STATE)
        return fmu_unsupported(inst, func, "canGetAndSetFMUState = false: this model keeps heap state");
    if (buffer == NULL || state == NULL || size != SERIALIZED_SIZE) {
        fmu_log(inst, FMU_ERROR, "%s: buffer or FMUState is NULL, or size %lu is not %lu", func,
                (unsigned long)size, (unsigned long)SERIALIZED_SIZE);
        return FMU_ERROR;
    }
    if (*state != NULL && !valid_snapshot((const FmuSnapshot *)*state)) {
        fmu_log(inst, FMU_ERROR, "%s: *FMUState is not a state returned by this FMU", func);
        return FMU_ERROR;
    }
    snprintf(where, sizeof where, "%s: serialized FMU state refused", func);
    memcpy(&tmp, buffer, sizeof tmp);
    if (!valid_snapshot(&tmp)) {
        fmu_log(inst, FMU_ERROR, "%s: the bytes are not a serialized state of this FMU (magic, size or mode)", where);
        return FMU_ERROR;
    }
    for (k = 0; k < CRC_SIZE; ++k) crc |= (uint32_t)buffer[sizeof(FmuSnapshot) + k] << (8u * k);
    if (crc != snapshot_crc(buffer)) {
        fmu_log(inst, FMU_ERROR, "%s: checksum mismatch (corrupted, or saved by another model or build)", where);
        return FMU_ERROR;
    }
    if (!validate_snapshot(inst, where, (const unsigned char *)&tmp)) return FMU_ERROR;
    if (*state == NULL) {
        *state = malloc(sizeof(FmuSnapshot));
        if (*state == NULL) {
            fmu_log(inst, FMU_ERROR, "%s: out of memory", func);
            return FMU_ERROR;
        }
    }
    memcpy(*state, &tmp, sizeof tmp);
    return FMU_OK;
}
