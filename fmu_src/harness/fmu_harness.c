/* FMI call-sequence harness: dlopens one FMU binary and drives the whole co-simulation life cycle
 * and every error path the shared layer guards, checking each returned status. Run under valgrind
 * (tests/test_fmu_memcheck.py) it proves the FMU clean of memory errors and leaks on these paths.
 *
 *   fmu_harness_<Model>_fmi<V> <path to binaries/.../<Model>.so>
 *   fmu_harness_<Model>_fmi<V> --time N <path>   (ns per 10 ms doStep, best of 7 runs of N steps:
 *                                                 the FMU's own cost for toast bench fmus)
 *
 * Built per model and FMI version against the generated model_spec.h, so it knows every variable
 * (name, value reference, type, causality) without parsing XML. Exit status 0: every expectation
 * held; 1: a check failed (printed); 2: the binary could not be loaded. */
#define _POSIX_C_SOURCE 200809L /* clock_gettime */
#include <dlfcn.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#if FMI_VERSION == 3
#include "fmi3FunctionTypes.h"
#else
#include "fmi2FunctionTypes.h"
#endif
#include "model_spec.h"

typedef struct {
    int errors_logged;
    int messages;
} LogCount;

static int failures = 0;
static LogCount log_count; /* the harness is a single-threaded test program */

#define EXPECT(cond)                                                                               \
    do {                                                                                           \
        if (!(cond)) {                                                                             \
            fprintf(stderr, "harness: line %d: expectation failed: %s\n", __LINE__, #cond);        \
            ++failures;                                                                            \
        }                                                                                          \
    } while (0)

static void *must_sym(void *lib, const char *name)
{
    void *p = dlsym(lib, name);
    if (p == NULL) {
        fprintf(stderr, "harness: missing symbol %s\n", name);
        exit(2);
    }
    return p;
}

/* dlsym returns an object pointer; copy its bits into the function pointer (POSIX guarantees
 * this works, ISO C has no conversion for it). */
static void load_sym(void *lib, const char *name, void *fn_ptr, size_t size)
{
    void *p = must_sym(lib, name);
    memcpy(fn_ptr, &p, size < sizeof p ? size : sizeof p);
}

static ModelVariables defaults;

#if FMI_VERSION == 3
static double default_float64(const FmuVariable *var, size_t k)
{
    return ((const double *)((const char *)&defaults + var->offset))[k];
}
#endif

static int settable_float64_count(void)
{
    size_t i;
    int n = 0;
    for (i = 0; i < MODEL_N_VARIABLES; ++i)
        if (MODEL_VARIABLES[i].type == FMU_TYPE_FLOAT64 &&
            (MODEL_VARIABLES[i].causality == FMU_CAUSALITY_PARAMETER ||
             MODEL_VARIABLES[i].causality == FMU_CAUSALITY_INPUT))
            ++n;
    return n;
}

#if FMI_VERSION == 3
/* ============================================ FMI 3 ============================================ */

static void logger3(fmi3InstanceEnvironment env, fmi3Status status, fmi3String category, fmi3String message)
{
    (void)env;
    (void)category;
    log_count.messages++;
    if (status >= fmi3Error) log_count.errors_logged++;
    printf("  [log %d] %s\n", (int)status, message);
}

#define F(name) static name##TYPE *name
F(fmi3InstantiateCoSimulation); F(fmi3InstantiateModelExchange); F(fmi3FreeInstance);
F(fmi3EnterInitializationMode); F(fmi3ExitInitializationMode); F(fmi3DoStep); F(fmi3Terminate);
F(fmi3Reset); F(fmi3GetFloat64); F(fmi3SetFloat64); F(fmi3GetBoolean); F(fmi3SetBoolean);
F(fmi3GetFMUState); F(fmi3SetFMUState); F(fmi3FreeFMUState); F(fmi3SerializedFMUStateSize);
F(fmi3SerializeFMUState); F(fmi3DeserializeFMUState); F(fmi3EnterEventMode); F(fmi3GetFloat32);
F(fmi3SetDebugLogging); F(fmi3GetVersion); F(fmi3GetClock); F(fmi3GetDirectionalDerivative);
#undef F

#define LOAD(name) load_sym(lib, #name, &name, sizeof name)

/* Expect status `st` and, for errors, one more logged error message. */
#define EXPECT_ERR(call)                                                                           \
    do {                                                                                           \
        int before_ = log_count.errors_logged;                                                     \
        fmi3Status st_ = (call);                                                                   \
        EXPECT(st_ == fmi3Error);                                                                  \
        EXPECT(log_count.errors_logged > before_);                                                 \
    } while (0)
#define EXPECT_OK(call) EXPECT((call) == fmi3OK)

static fmi3Instance instantiate(const char *token)
{
    return fmi3InstantiateCoSimulation("harness", token, "", fmi3False, fmi3True, fmi3False, fmi3False,
                                       NULL, 0, NULL, logger3, NULL);
}

static void set_bad_values(fmi3Instance inst, int step_mode)
{
    const double bad[3] = {NAN, INFINITY, -INFINITY};
    size_t i, k;
    for (i = 0; i < MODEL_N_VARIABLES; ++i) {
        const FmuVariable *var = &MODEL_VARIABLES[i];
        double values[64];
        fmi3ValueReference vr = var->vr;
        if (var->type != FMU_TYPE_FLOAT64 || var->count > 64) continue;
        if (var->causality != FMU_CAUSALITY_PARAMETER && var->causality != FMU_CAUSALITY_INPUT) continue;
        for (k = 0; k < 3; ++k) {
            size_t j;
            for (j = 0; j < var->count; ++j) values[j] = default_float64(var, j);
            values[var->count - 1] = bad[k];
            EXPECT_ERR(fmi3SetFloat64(inst, &vr, 1, values, var->count));
        }
        if (var->positive) {
            size_t j;
            for (j = 0; j < var->count; ++j) values[j] = default_float64(var, j);
            values[0] = 0.0;
            EXPECT_ERR(fmi3SetFloat64(inst, &vr, 1, values, var->count));
            values[0] = -1.0;
            EXPECT_ERR(fmi3SetFloat64(inst, &vr, 1, values, var->count));
        }
        /* good value back (the defaults); fixed parameters refuse it in step mode */
        {
            size_t j;
            for (j = 0; j < var->count; ++j) values[j] = default_float64(var, j);
            if (step_mode && var->causality == FMU_CAUSALITY_PARAMETER &&
                var->variability != FMU_VARIABILITY_TUNABLE)
                EXPECT_ERR(fmi3SetFloat64(inst, &vr, 1, values, var->count));
            else
                EXPECT_OK(fmi3SetFloat64(inst, &vr, 1, values, var->count));
        }
    }
    {
        fmi3ValueReference unknown = (fmi3ValueReference)MODEL_N_VARIABLES + 7u;
        double one = 1.0;
        EXPECT_ERR(fmi3SetFloat64(inst, &unknown, 1, &one, 1));
        EXPECT_ERR(fmi3SetFloat64(inst, NULL, 1, &one, 1));
        EXPECT_OK(fmi3SetFloat64(inst, NULL, 0, NULL, 0));
    }
}

static int n_float64_values(fmi3ValueReference *vrs, size_t *nvr)
{
    size_t i;
    int n = 0;
    *nvr = 0;
    for (i = 0; i < MODEL_N_VARIABLES; ++i) {
        if (MODEL_VARIABLES[i].type != FMU_TYPE_FLOAT64) continue;
        vrs[(*nvr)++] = MODEL_VARIABLES[i].vr;
        n += (int)MODEL_VARIABLES[i].count;
    }
    return n;
}

static double now_ns(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (double)ts.tv_sec * 1e9 + (double)ts.tv_nsec;
}

/* Best-of-7 mean cost of one doStep(k*h, h) over n steps on a fresh instance each run. */
static double time_fmi3(void *lib, long n)
{
    double best = 1e300, h = 0.01;
    int r;
    long k;
    fmi3Boolean ev, term, early;
    double last;
    LOAD(fmi3InstantiateCoSimulation); LOAD(fmi3FreeInstance); LOAD(fmi3EnterInitializationMode);
    LOAD(fmi3ExitInitializationMode); LOAD(fmi3DoStep);
    for (r = 0; r < 7; ++r) {
        fmi3Instance inst = fmi3InstantiateCoSimulation("timing", MODEL_INSTANTIATION_TOKEN, "", fmi3False, fmi3False,
                                                        fmi3False, fmi3False, NULL, 0, NULL, logger3, NULL);
        double t0;
        if (inst == NULL) return -1.0;
        fmi3EnterInitializationMode(inst, fmi3False, 0.0, 0.0, fmi3False, 0.0);
        fmi3ExitInitializationMode(inst);
        t0 = now_ns();
        for (k = 0; k < n; ++k)
            if (fmi3DoStep(inst, (double)k * h, h, fmi3True, &ev, &term, &early, &last) != fmi3OK) return -1.0;
        t0 = (now_ns() - t0) / (double)n;
        if (t0 < best) best = t0;
        fmi3FreeInstance(inst);
    }
    return best;
}

static void run_fmi3(void *lib)
{
    fmi3Instance inst;
    fmi3ValueReference all_vr[MODEL_N_VARIABLES];
    size_t n_vr;
    int n_vals = n_float64_values(all_vr, &n_vr);
    double *vals = (double *)calloc((size_t)n_vals, sizeof(double));
    fmi3Boolean ev, term, early;
    double last, h = 0.01;
    fmi3FMUState state = NULL, state2 = NULL;
    size_t size = 0;
    unsigned char *bytes;
    int k;

    LOAD(fmi3InstantiateCoSimulation); LOAD(fmi3InstantiateModelExchange); LOAD(fmi3FreeInstance);
    LOAD(fmi3EnterInitializationMode); LOAD(fmi3ExitInitializationMode); LOAD(fmi3DoStep);
    LOAD(fmi3Terminate); LOAD(fmi3Reset); LOAD(fmi3GetFloat64); LOAD(fmi3SetFloat64);
    LOAD(fmi3GetBoolean); LOAD(fmi3SetBoolean); LOAD(fmi3GetFMUState); LOAD(fmi3SetFMUState);
    LOAD(fmi3FreeFMUState); LOAD(fmi3SerializedFMUStateSize); LOAD(fmi3SerializeFMUState);
    LOAD(fmi3DeserializeFMUState); LOAD(fmi3EnterEventMode); LOAD(fmi3GetFloat32);
    LOAD(fmi3SetDebugLogging); LOAD(fmi3GetVersion); LOAD(fmi3GetClock); LOAD(fmi3GetDirectionalDerivative);

    EXPECT(strcmp(fmi3GetVersion(), "3.0") == 0);
    EXPECT(instantiate("{wrong-token}") == NULL);
    EXPECT(fmi3InstantiateModelExchange("me", MODEL_INSTANTIATION_TOKEN, "", fmi3False, fmi3False, NULL,
                                        logger3) == NULL);
    fmi3FreeInstance(NULL);
    EXPECT(fmi3DoStep(NULL, 0.0, h, fmi3True, &ev, &term, &early, &last) == fmi3Error);

    inst = instantiate(MODEL_INSTANTIATION_TOKEN);
    EXPECT(inst != NULL);
    if (inst == NULL) return;
    EXPECT_OK(fmi3SetDebugLogging(inst, fmi3True, 0, NULL));
    {
        const char *cats[2] = {"logEvents", "logNoSuchThing"};
        EXPECT_OK(fmi3SetDebugLogging(inst, fmi3True, 1, cats));
        EXPECT_ERR(fmi3SetDebugLogging(inst, fmi3True, 2, cats));
        EXPECT_ERR(fmi3SetDebugLogging(inst, fmi3True, 1, NULL));
    }
    /* wrong state */
    EXPECT_ERR(fmi3DoStep(inst, 0.0, h, fmi3True, &ev, &term, &early, &last));
    EXPECT_ERR(fmi3ExitInitializationMode(inst));
    EXPECT_ERR(fmi3GetFloat64(inst, all_vr, n_vr, vals, (size_t)n_vals));
    set_bad_values(inst, 0);
    EXPECT_OK(fmi3EnterInitializationMode(inst, fmi3False, 0.0, 0.0, fmi3True, 10.0));
    EXPECT_ERR(fmi3EnterInitializationMode(inst, fmi3False, 0.0, 0.0, fmi3False, 0.0));
    EXPECT_OK(fmi3GetFloat64(inst, all_vr, n_vr, vals, (size_t)n_vals));
    EXPECT_ERR(fmi3GetFloat64(inst, all_vr, n_vr, vals, (size_t)n_vals - 1)); /* wrong nValues */
    EXPECT_OK(fmi3ExitInitializationMode(inst));

    /* inputs vary from step to step */
    for (k = 0; k < 100; ++k) {
        size_t i;
        for (i = 0; i < MODEL_N_VARIABLES; ++i) {
            const FmuVariable *var = &MODEL_VARIABLES[i];
            if (var->causality == FMU_CAUSALITY_INPUT && var->type == FMU_TYPE_FLOAT64 && var->count == 1) {
                double u = 0.5 * sin(0.1 * k + (double)i);
                fmi3ValueReference vr = var->vr;
                EXPECT_OK(fmi3SetFloat64(inst, &vr, 1, &u, 1));
            }
        }
        EXPECT_OK(fmi3DoStep(inst, k * h, h, fmi3True, &ev, &term, &early, &last));
        EXPECT(!ev && !term && !early && fabs(last - (k + 1) * h) < 1e-12);
        EXPECT_OK(fmi3GetFloat64(inst, all_vr, n_vr, vals, (size_t)n_vals));
    }
    /* step errors */
    EXPECT_ERR(fmi3DoStep(inst, 0.5, h, fmi3True, &ev, &term, &early, &last));   /* wrong point */
    EXPECT_ERR(fmi3DoStep(inst, 1.0, -h, fmi3True, &ev, &term, &early, &last));  /* negative */
    EXPECT_ERR(fmi3DoStep(inst, 1.0, 0.0, fmi3True, &ev, &term, &early, &last)); /* zero */
    EXPECT_ERR(fmi3DoStep(inst, 1.0, NAN, fmi3True, &ev, &term, &early, &last));
    EXPECT_ERR(fmi3DoStep(inst, 1.0, h, fmi3True, NULL, &term, &early, &last));
    EXPECT_ERR(fmi3DoStep(inst, 1.0, 20.0, fmi3True, &ev, &term, &early, &last)); /* past stop */
    set_bad_values(inst, 1); /* step mode: fixed parameters refuse any value */

    /* FMU state round trip */
    EXPECT_OK(fmi3GetFMUState(inst, &state));
    EXPECT_OK(fmi3DoStep(inst, 1.0, h, fmi3True, &ev, &term, &early, &last));
    EXPECT_OK(fmi3GetFMUState(inst, &state)); /* overwrite in place */
    EXPECT_OK(fmi3SerializedFMUStateSize(inst, state, &size));
    EXPECT_ERR(fmi3SerializedFMUStateSize(inst, NULL, &size));
    EXPECT_ERR(fmi3SerializedFMUStateSize(inst, state, NULL));
    bytes = (unsigned char *)malloc(size);
    EXPECT_OK(fmi3SerializeFMUState(inst, state, bytes, size));
    EXPECT_ERR(fmi3SerializeFMUState(inst, state, bytes, size - 1));
    EXPECT_OK(fmi3DeserializeFMUState(inst, bytes, size, &state2));
    bytes[0] ^= 0xff;
    {
        fmi3FMUState junk = NULL;
        EXPECT_ERR(fmi3DeserializeFMUState(inst, bytes, size, &junk));
        EXPECT(junk == NULL);
    }
    free(bytes);
    EXPECT_OK(fmi3DoStep(inst, 1.0 + h, h, fmi3True, &ev, &term, &early, &last));
    EXPECT_OK(fmi3SetFMUState(inst, state2));
    EXPECT_OK(fmi3DoStep(inst, 1.0 + h, h, fmi3True, &ev, &term, &early, &last));
    EXPECT_OK(fmi3FreeFMUState(inst, &state));
    EXPECT_OK(fmi3FreeFMUState(inst, &state2));
    EXPECT(state == NULL && state2 == NULL);
    EXPECT_ERR(fmi3SetFMUState(inst, NULL));

    /* capabilities this FMU does not have */
    EXPECT_ERR(fmi3EnterEventMode(inst));
    {
        fmi3ValueReference vr0 = 0;
        float f;
        fmi3Clock clk;
        double seed = 1.0, sens;
        EXPECT_ERR(fmi3GetFloat32(inst, &vr0, 1, &f, 1));
        EXPECT_OK(fmi3GetFloat32(inst, NULL, 0, NULL, 0));
        EXPECT_ERR(fmi3GetClock(inst, &vr0, 1, &clk));
        EXPECT_ERR(fmi3GetDirectionalDerivative(inst, &vr0, 1, &vr0, 1, &seed, 1, &sens, 1));
    }

    EXPECT_OK(fmi3Terminate(inst));
    EXPECT_OK(fmi3GetFloat64(inst, all_vr, n_vr, vals, (size_t)n_vals));
    EXPECT_ERR(fmi3DoStep(inst, 1.0 + 2 * h, h, fmi3True, &ev, &term, &early, &last));
    EXPECT_OK(fmi3Reset(inst));
    EXPECT_OK(fmi3EnterInitializationMode(inst, fmi3False, 0.0, 2.0, fmi3False, 0.0));
    EXPECT_OK(fmi3ExitInitializationMode(inst));
    EXPECT_OK(fmi3DoStep(inst, 2.0, h, fmi3True, &ev, &term, &early, &last));
    fmi3FreeInstance(inst);

    /* an instance without a logger must stay silent and safe */
    inst = fmi3InstantiateCoSimulation("quiet", MODEL_INSTANTIATION_TOKEN, "", fmi3False, fmi3False, fmi3False,
                                       fmi3False, NULL, 0, NULL, NULL, NULL);
    EXPECT(inst != NULL);
    if (inst != NULL) {
        double nan_value = NAN;
        fmi3ValueReference vr = MODEL_VARIABLES[1].vr;
        if (MODEL_VARIABLES[1].type == FMU_TYPE_FLOAT64 && MODEL_VARIABLES[1].count == 1)
            EXPECT(fmi3SetFloat64(inst, &vr, 1, &nan_value, 1) != fmi3OK);
        EXPECT(fmi3DoStep(inst, 0.0, h, fmi3True, &ev, &term, &early, &last) == fmi3Error);
        fmi3FreeInstance(inst);
    }
    free(vals);
}

#else
/* ============================================ FMI 2 ============================================ */

static void logger2(fmi2ComponentEnvironment env, fmi2String name, fmi2Status status, fmi2String category,
                    fmi2String message, ...)
{
    (void)env;
    (void)category;
    log_count.messages++;
    if (status >= fmi2Error) log_count.errors_logged++;
    printf("  [log %d] %s: %s\n", (int)status, name, message);
}

#define F(name) static name##TYPE *name
F(fmi2Instantiate); F(fmi2FreeInstance); F(fmi2SetupExperiment); F(fmi2EnterInitializationMode);
F(fmi2ExitInitializationMode); F(fmi2DoStep); F(fmi2Terminate); F(fmi2Reset); F(fmi2GetReal);
F(fmi2SetReal); F(fmi2GetBoolean); F(fmi2SetBoolean); F(fmi2GetFMUstate); F(fmi2SetFMUstate);
F(fmi2FreeFMUstate); F(fmi2SerializedFMUstateSize); F(fmi2SerializeFMUstate);
F(fmi2DeSerializeFMUstate); F(fmi2GetVersion); F(fmi2GetRealStatus); F(fmi2GetString);
F(fmi2SetDebugLogging);
#undef F

#define LOAD(name) load_sym(lib, #name, &name, sizeof name)
#define EXPECT_ERR(call)                                                                           \
    do {                                                                                           \
        int before_ = log_count.errors_logged;                                                     \
        fmi2Status st_ = (call);                                                                   \
        EXPECT(st_ == fmi2Error);                                                                  \
        EXPECT(log_count.errors_logged > before_);                                                 \
    } while (0)
#define EXPECT_OK(call) EXPECT((call) == fmi2OK)

static double now_ns(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (double)ts.tv_sec * 1e9 + (double)ts.tv_nsec;
}

static double time_fmi2(void *lib, long n)
{
    double best = 1e300, h = 0.01;
    int r;
    long k;
    fmi2CallbackFunctions cb;
    LOAD(fmi2Instantiate); LOAD(fmi2FreeInstance); LOAD(fmi2SetupExperiment);
    LOAD(fmi2EnterInitializationMode); LOAD(fmi2ExitInitializationMode); LOAD(fmi2DoStep);
    memset(&cb, 0, sizeof cb);
    cb.logger = logger2;
    for (r = 0; r < 7; ++r) {
        fmi2Component c = fmi2Instantiate("timing", fmi2CoSimulation, MODEL_INSTANTIATION_TOKEN, "", &cb,
                                          fmi2False, fmi2False);
        double t0;
        if (c == NULL) return -1.0;
        fmi2SetupExperiment(c, fmi2False, 0.0, 0.0, fmi2False, 0.0);
        fmi2EnterInitializationMode(c);
        fmi2ExitInitializationMode(c);
        t0 = now_ns();
        for (k = 0; k < n; ++k)
            if (fmi2DoStep(c, (double)k * h, h, fmi2True) != fmi2OK) return -1.0;
        t0 = (now_ns() - t0) / (double)n;
        if (t0 < best) best = t0;
        fmi2FreeInstance(c);
    }
    return best;
}

static void run_fmi2(void *lib)
{
    fmi2CallbackFunctions cb;
    fmi2Component c;
    fmi2ValueReference all_vr[MODEL_N_VARIABLES];
    double vals[MODEL_N_VARIABLES];
    size_t i, n = 0;
    double h = 0.01, t_last;
    fmi2FMUstate state = NULL, state2 = NULL;
    size_t size = 0;
    fmi2Byte *bytes;
    int k;
    const double bad[3] = {NAN, INFINITY, -INFINITY};

    LOAD(fmi2Instantiate); LOAD(fmi2FreeInstance); LOAD(fmi2SetupExperiment);
    LOAD(fmi2EnterInitializationMode); LOAD(fmi2ExitInitializationMode); LOAD(fmi2DoStep);
    LOAD(fmi2Terminate); LOAD(fmi2Reset); LOAD(fmi2GetReal); LOAD(fmi2SetReal); LOAD(fmi2GetBoolean);
    LOAD(fmi2SetBoolean); LOAD(fmi2GetFMUstate); LOAD(fmi2SetFMUstate); LOAD(fmi2FreeFMUstate);
    LOAD(fmi2SerializedFMUstateSize); LOAD(fmi2SerializeFMUstate); LOAD(fmi2DeSerializeFMUstate);
    LOAD(fmi2GetVersion); LOAD(fmi2GetRealStatus); LOAD(fmi2GetString); LOAD(fmi2SetDebugLogging);

    memset(&cb, 0, sizeof cb);
    cb.logger = logger2;
    for (i = 0; i < MODEL_N_VARIABLES; ++i)
        if (MODEL_VARIABLES[i].type == FMU_TYPE_FLOAT64) all_vr[n++] = MODEL_VARIABLES[i].vr;

    EXPECT(strcmp(fmi2GetVersion(), "2.0") == 0);
    EXPECT(fmi2Instantiate("h", fmi2CoSimulation, "{wrong}", "", &cb, fmi2False, fmi2False) == NULL);
    EXPECT(fmi2Instantiate("h", fmi2ModelExchange, MODEL_INSTANTIATION_TOKEN, "", &cb, fmi2False, fmi2False) == NULL);
    EXPECT(fmi2Instantiate("h", fmi2CoSimulation, MODEL_INSTANTIATION_TOKEN, "", NULL, fmi2False, fmi2False) == NULL);
    fmi2FreeInstance(NULL);
    c = fmi2Instantiate("harness", fmi2CoSimulation, MODEL_INSTANTIATION_TOKEN, "", &cb, fmi2False, fmi2True);
    EXPECT(c != NULL);
    if (c == NULL) return;
    EXPECT_OK(fmi2SetDebugLogging(c, fmi2True, 0, NULL));
    {
        const char *cats[2] = {"logStatusError", "bogus"};
        EXPECT_OK(fmi2SetDebugLogging(c, fmi2True, 1, cats));
        EXPECT_ERR(fmi2SetDebugLogging(c, fmi2True, 2, cats));
    }
    EXPECT_ERR(fmi2DoStep(c, 0.0, h, fmi2True));
    EXPECT_ERR(fmi2GetReal(c, all_vr, n, vals));
    for (i = 0; i < MODEL_N_VARIABLES; ++i) {
        const FmuVariable *var = &MODEL_VARIABLES[i];
        fmi2ValueReference vr = var->vr;
        double good = ((const double *)((const char *)&defaults + var->offset))[0];
        size_t b;
        if (var->type != FMU_TYPE_FLOAT64) continue;
        if (var->causality != FMU_CAUSALITY_PARAMETER && var->causality != FMU_CAUSALITY_INPUT) continue;
        for (b = 0; b < 3; ++b) EXPECT_ERR(fmi2SetReal(c, &vr, 1, &bad[b]));
        if (var->positive) {
            double zero = 0.0;
            EXPECT_ERR(fmi2SetReal(c, &vr, 1, &zero));
        }
        EXPECT_OK(fmi2SetReal(c, &vr, 1, &good));
    }
    EXPECT_ERR(fmi2GetString(c, all_vr, 1, NULL));
    EXPECT_OK(fmi2SetupExperiment(c, fmi2False, 0.0, 0.0, fmi2True, 10.0));
    EXPECT_OK(fmi2EnterInitializationMode(c));
    EXPECT_OK(fmi2GetReal(c, all_vr, n, vals));
    EXPECT_OK(fmi2ExitInitializationMode(c));
    for (k = 0; k < 100; ++k) {
        for (i = 0; i < MODEL_N_VARIABLES; ++i) {
            const FmuVariable *var = &MODEL_VARIABLES[i];
            if (var->causality == FMU_CAUSALITY_INPUT && var->type == FMU_TYPE_FLOAT64) {
                double u = 0.5 * sin(0.1 * k + (double)i);
                fmi2ValueReference vr = var->vr;
                EXPECT_OK(fmi2SetReal(c, &vr, 1, &u));
            }
        }
        EXPECT_OK(fmi2DoStep(c, k * h, h, fmi2True));
        EXPECT_OK(fmi2GetReal(c, all_vr, n, vals));
    }
    EXPECT_OK(fmi2GetRealStatus(c, fmi2LastSuccessfulTime, &t_last));
    EXPECT(fabs(t_last - 1.0) < 1e-12);
    EXPECT_ERR(fmi2DoStep(c, 0.5, h, fmi2True));
    EXPECT_ERR(fmi2DoStep(c, 1.0, -h, fmi2True));
    EXPECT_ERR(fmi2DoStep(c, 1.0, 0.0, fmi2True));
    EXPECT_OK(fmi2GetFMUstate(c, &state));
    EXPECT_OK(fmi2DoStep(c, 1.0, h, fmi2True));
    EXPECT_OK(fmi2SerializedFMUstateSize(c, state, &size));
    EXPECT_ERR(fmi2SerializedFMUstateSize(c, NULL, &size));
    EXPECT_ERR(fmi2SerializedFMUstateSize(c, state, NULL));
    bytes = (fmi2Byte *)malloc(size);
    EXPECT_OK(fmi2SerializeFMUstate(c, state, bytes, size));
    EXPECT_OK(fmi2DeSerializeFMUstate(c, bytes, size, &state2));
    free(bytes);
    EXPECT_OK(fmi2SetFMUstate(c, state2));
    EXPECT_OK(fmi2DoStep(c, 1.0, h, fmi2True));
    EXPECT_OK(fmi2FreeFMUstate(c, &state));
    EXPECT_OK(fmi2FreeFMUstate(c, &state2));
    EXPECT_OK(fmi2Terminate(c));
    EXPECT_ERR(fmi2DoStep(c, 1.0 + h, h, fmi2True));
    EXPECT_OK(fmi2Reset(c));
    EXPECT_OK(fmi2EnterInitializationMode(c));
    EXPECT_OK(fmi2ExitInitializationMode(c));
    EXPECT_OK(fmi2DoStep(c, 0.0, h, fmi2True));
    fmi2FreeInstance(c);
}
#endif

int main(int argc, char **argv)
{
    void *lib;
    const char *path;
    long n_time = 0;
    if (argc == 4 && strcmp(argv[1], "--time") == 0) {
        n_time = atol(argv[2]);
        path = argv[3];
        if (n_time < 1) {
            fprintf(stderr, "harness: --time N needs N >= 1, got %s\n", argv[2]);
            return 2;
        }
    } else if (argc == 2) {
        path = argv[1];
    } else {
        fprintf(stderr, "usage: %s [--time N] <FMU shared library>\n", argv[0]);
        return 2;
    }
    lib = dlopen(path, RTLD_NOW | RTLD_LOCAL);
    if (lib == NULL) {
        fprintf(stderr, "harness: dlopen %s: %s\n", path, dlerror());
        return 2;
    }
    if (n_time > 0) {
#if FMI_VERSION == 3
        double ns = time_fmi3(lib, n_time);
#else
        double ns = time_fmi2(lib, n_time);
#endif
        dlclose(lib);
        if (ns < 0) {
            fprintf(stderr, "harness: timing run failed\n");
            return 1;
        }
        printf("ns_per_step %.1f\n", ns);
        return 0;
    }
    model_set_start_values(&defaults);
    printf("harness: %s FMI %d, %d settable Float64 variables\n", MODEL_IDENTIFIER, FMI_VERSION,
           settable_float64_count());
#if FMI_VERSION == 3
    run_fmi3(lib);
#else
    run_fmi2(lib);
#endif
    dlclose(lib);
    printf("harness: %d failed expectations, %d messages logged (%d errors)\n", failures,
           log_count.messages, log_count.errors_logged);
    return failures == 0 ? 0 : 1;
}
