/* libFuzzer harness for the FMI entry points of one model, FMI 3 or FMI 2 (FMI_VERSION).
 * Compiled per model with the model's sources and the shared layer linked in directly
 * (tools/fuzz_fmus.py: clang -fsanitize=fuzzer,address,undefined). The fuzz input is decoded
 * into a call sequence: instantiate with fuzzed arguments, then up to MAX_OPS calls of set/get
 * (every type, fuzzed value references, nValues, values incl. NaN/Inf/huge/denormal), enter/exit
 * initialization with fuzzed times, doStep with fuzzed points and sizes, FMU-state get/set/free,
 * serialize, deserialize of mutated real states (checksum repaired or not) and of raw bytes,
 * reset, terminate, debug logging, the unsupported functions, free and re-instantiate.
 * A crash, sanitizer report or per-input timeout is a finding; the FMU's answers are not judged
 * (an error status is a fine answer to nonsense). */
#include <float.h>
#include <math.h>
#include <stdarg.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#if FMI_VERSION == 3
#include "fmi3Functions.h"
#else
#include "fmi2Functions.h"
#endif
#include "fmu_instance.h"

#define MAX_OPS 48
#define MAX_VALUES 256
#define N_SLOTS 2
/* doStep calls needing more RK4 sub-steps than this are skipped: valid but slow (the layer's
 * own limit is 1e9), and the fuzzer would report them as timeouts. */
#define MAX_SUBSTEPS 400.0

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size);

typedef struct {
    const uint8_t *p;
    size_t n;
} Reader;

static unsigned u8(Reader *r)
{
    unsigned v;
    if (r->n == 0) return 0;
    v = r->p[0];
    r->p++;
    r->n--;
    return v;
}
static unsigned u16(Reader *r) { unsigned a = u8(r); return a | (u8(r) << 8); }
static uint32_t u32(Reader *r) { uint32_t a = u16(r); return a | ((uint32_t)u16(r) << 16); }

static double f64(Reader *r, double start)
{
    static const double table[] = {0.0, -0.0, 1.0, -1.0, 0.5, 2.0, 10.0, 100.0, 1e3, 1e6, 1e300, -1e300,
                                   1e-300, 5e-324, 1e-3, 1e-2, 0.1, 1e-9, DBL_MAX, -DBL_MAX, 3.14159,
                                   0.35, 24.0, 32.0, 50.0, -50.0, 1e-4, 2e-3};
    const size_t nt = sizeof table / sizeof table[0];
    unsigned sel = u8(r);
    if (sel < nt) return table[sel];
    if (sel < nt + 8) return sel % 3 == 0 ? NAN : sel % 3 == 1 ? INFINITY : -INFINITY;
    if (sel < 160) return start;
    if (sel < 200) return start * (double)((int)u8(r) - 128) / 16.0;
    {
        uint64_t bits = (uint64_t)u32(r) | ((uint64_t)u32(r) << 32);
        double d;
        memcpy(&d, &bits, sizeof d);
        return d;
    }
}

static int32_t i32(Reader *r)
{
    static const int32_t table[] = {0, 1, 2, 3, 4, 8, 24, 25, 32, 33, -1, INT32_MAX, INT32_MIN};
    unsigned sel = u8(r);
    if (sel < sizeof table / sizeof table[0]) return table[sel];
    return (int32_t)u32(r);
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

/* Rewrites the serialized state's CRC-32 trailer (the layer's format: fmu_instance.c). */
static void fix_crc(unsigned char *buf, size_t size)
{
    uint32_t crc;
    unsigned k;
    if (size < 4) return;
    crc = crc32_update(0u, (const unsigned char *)MODEL_INSTANTIATION_TOKEN, strlen(MODEL_INSTANTIATION_TOKEN));
    crc = crc32_update(crc, buf, size - 4);
    for (k = 0; k < 4; ++k) buf[size - 4 + k] = (unsigned char)(crc >> (8u * k));
}

/* A start value for element k of a variable (the fuzzer scales it or replaces it). */
static double start_of(const FmuVariable *var)
{
    if (var->has_min && var->has_max) return 0.5 * (var->min + var->max);
    if (var->has_min) return var->min + 1.0;
    if (var->positive) return 1.0;
    return 0.0;
}

/* Picks 1..3 value references (some out of range) and an nValues near their element count. */
static size_t pick_vrs(Reader *r, unsigned vrs[3], size_t *nvr)
{
    size_t i, total = 0;
    *nvr = 1 + u8(r) % 3;
    for (i = 0; i < *nvr; ++i) {
        vrs[i] = u16(r) % (MODEL_N_VARIABLES + 2);
        if (vrs[i] < MODEL_N_VARIABLES) total += MODEL_VARIABLES[vrs[i]].count;
    }
    switch (u8(r) % 8) {
    case 0: return total + 1;
    case 1: return total > 0 ? total - 1 : 0;
    case 2: if (u8(r) % 4 == 0) *nvr = 0; return total;
    default: return total;
    }
}

static size_t logged_bytes; /* the logger's sink; read so the messages are really formatted */

#if FMI_VERSION == 3
typedef fmi3Instance Inst;
static void logger3(fmi3InstanceEnvironment env, fmi3Status status, fmi3String category, fmi3String message)
{
    (void)env; (void)status;
    logged_bytes += strlen(category) + strlen(message);
}
#else
typedef fmi2Component Inst;
static void logger2(fmi2ComponentEnvironment env, fmi2String name, fmi2Status status, fmi2String category,
                    fmi2String message, ...)
{
    char buf[2400];
    va_list args;
    (void)env; (void)status;
    va_start(args, message);
    logged_bytes += (size_t)vsnprintf(buf, sizeof buf, message, args) + strlen(name) + strlen(category);
    va_end(args);
}
static const fmi2CallbackFunctions callbacks = {logger2, calloc, free, NULL, NULL};
#endif

/* A model with resources (the native controller: its weights) gets their folder from the build
 * (-DFUZZ_RESOURCES="/abs/folder/"); the plants get none. */
#ifdef FUZZ_RESOURCES
#define RESOURCES3 FUZZ_RESOURCES
#define RESOURCES2 "file://" FUZZ_RESOURCES
#else
#define RESOURCES3 NULL
#define RESOURCES2 NULL
#endif

static Inst instantiate(Reader *r)
{
    static const char *const names[] = {"fuzz", "", "a%s%n%d", NULL};
    char token[64];
    unsigned how = u8(r);
    const char *name = names[how % 4 == 3 && (how & 0x80) ? 3 : (how & 0x40) ? (how % 3) : 0];
    snprintf(token, sizeof token, "%s", MODEL_INSTANTIATION_TOKEN);
    if ((how & 0x30) == 0x30) token[1 + u8(r) % (sizeof MODEL_INSTANTIATION_TOKEN - 2)] ^= 1;
#if FMI_VERSION == 3
    {
        fmi3ValueReference req = 1;
        return fmi3InstantiateCoSimulation(name, token, RESOURCES3, fmi3False, (how & 1) != 0, (how & 0x0c) == 0x0c,
                                           (how & 2) != 0, &req, (how & 0x0e) == 0x0e ? 1 : 0, NULL,
                                           (how & 0x08) && (how & 0x04) == 0 ? NULL : logger3, NULL);
    }
#else
    return fmi2Instantiate(name, (how & 0x0e) == 0x0e ? fmi2ModelExchange : fmi2CoSimulation, token, RESOURCES2,
                           (how & 0x0c) == 0x08 ? NULL : &callbacks, fmi2False, (how & 1) ? fmi2True : fmi2False);
#endif
}

static void free_instance(Inst inst, void *slots[N_SLOTS])
{
    int k;
    for (k = 0; k < N_SLOTS; ++k) {
#if FMI_VERSION == 3
        if (slots[k] != NULL) fmi3FreeFMUState(inst, &slots[k]);
#else
        if (slots[k] != NULL) fmi2FreeFMUstate(inst, &slots[k]);
#endif
        slots[k] = NULL;
    }
#if FMI_VERSION == 3
    fmi3FreeInstance(inst);
#else
    fmi2FreeInstance(inst);
#endif
}

#if MODEL_DISCRETE /* the native controller: no RK4, one model_step per doStep */
static double internal_step_of(Inst inst)
{
    (void)inst;
    return 0.01;
}
#else
static double internal_step_of(Inst inst) { return ((FmuInstance *)inst)->s.v.internal_step; }
#endif
static double time_of(Inst inst) { return ((FmuInstance *)inst)->s.v.time; }

/* The layer's in-memory snapshot (fmu_instance.c): the serialized bytes are this, then the CRC. */
typedef struct {
    uint32_t magic;
    uint32_t size;
    FmuDynamicState s;
} SnapshotLayout;

/* Writes a fuzzed value into one field of a serialized state, chosen by meaning: a variable's
 * element (of its type), a state, the mode, a Boolean flag or a time. */
static void mutate_field(Reader *r, unsigned char *buf, size_t size)
{
    const size_t s_at = offsetof(SnapshotLayout, s);
    unsigned which = u8(r);
    if (size != sizeof(SnapshotLayout) + 4) return;
    if (which < 160) {
        const FmuVariable *var = &MODEL_VARIABLES[u16(r) % MODEL_N_VARIABLES];
        size_t at = s_at + offsetof(FmuDynamicState, v) + var->offset, k = u8(r) % var->count;
        if (var->type == FMU_TYPE_FLOAT64) {
            double v = f64(r, start_of(var));
            memcpy(buf + at + k * sizeof v, &v, sizeof v);
        } else if (var->type == FMU_TYPE_INT32) {
            int32_t v = i32(r);
            memcpy(buf + at + k * sizeof v, &v, sizeof v);
        } else {
            buf[at + k] = (unsigned char)(u8(r) % 3);
        }
    } else if (which < 200) {
        double v = f64(r, 0.0);
        memcpy(buf + s_at + offsetof(FmuDynamicState, x) + (u8(r) % FMU_STATE_COUNT) * sizeof v, &v, sizeof v);
    } else if (which < 215) {
        int32_t mode = (which & 1) ? i32(r) : 1 << (u8(r) % 5);
        memcpy(buf + s_at + offsetof(FmuDynamicState, mode), &mode, sizeof mode);
    } else if (which < 235) {
        buf[s_at + ((which & 1) ? offsetof(FmuDynamicState, outputs_valid) : offsetof(FmuDynamicState, stop_time_defined))] =
            (unsigned char)(u8(r) % 3);
    } else {
        double v = f64(r, 1.0);
        memcpy(buf + s_at + ((which & 1) ? offsetof(FmuDynamicState, start_time) : offsetof(FmuDynamicState, stop_time)),
               &v, sizeof v);
    }
}

/* Serializes slot `k` and deserializes a mutated copy into slot `dst`. */
static void mutate_roundtrip(Inst inst, Reader *r, void *slots[N_SLOTS])
{
    size_t size = 0, m, n_mut;
    unsigned char *buf;
    unsigned src = u8(r) % N_SLOTS, dst = u8(r) % N_SLOTS, flags = u8(r);
#if FMI_VERSION == 3
    if (fmi3SerializedFMUStateSize(inst, slots[src], &size) != fmi3OK) return;
#else
    if (fmi2SerializedFMUstateSize(inst, slots[src], &size) != fmi2OK) return;
#endif
    buf = (unsigned char *)malloc(size);
    if (buf == NULL) return;
#if FMI_VERSION == 3
    if (fmi3SerializeFMUState(inst, slots[src], buf, size) != fmi3OK) { free(buf); return; }
#else
    if (fmi2SerializeFMUstate(inst, slots[src], (fmi2Byte *)buf, size) != fmi2OK) { free(buf); return; }
#endif
    n_mut = flags % 5;
    for (m = 0; m < n_mut; ++m) {
        size_t at = (size_t)u16(r) % size;
        switch (u8(r) % 6) {
        case 0: buf[at] = (unsigned char)u8(r); break;
        case 4: case 5: mutate_field(r, buf, size); break;
        case 1: {
            int32_t v = i32(r);
            at &= ~(size_t)3;
            if (at + 4 <= size) memcpy(buf + at, &v, 4);
            break;
        }
        case 2: case 3: {
            double v = f64(r, 1.0);
            at &= ~(size_t)7;
            if (at + 8 <= size) memcpy(buf + at, &v, 8);
            break;
        }
        }
    }
    if ((flags & 0x81) != 0) fix_crc(buf, size); /* mostly: the checks behind the checksum */
#if FMI_VERSION == 3
    if (fmi3DeserializeFMUState(inst, buf, size - ((flags & 0x60) == 0x60), &slots[dst]) == fmi3OK && (flags & 0x10))
        fmi3SetFMUState(inst, slots[dst]);
#else
    if (fmi2DeSerializeFMUstate(inst, (const fmi2Byte *)buf, size - ((flags & 0x60) == 0x60), &slots[dst]) == fmi2OK &&
        (flags & 0x10))
        fmi2SetFMUstate(inst, slots[dst]);
#endif
    free(buf);
}

/* Deserializes bytes from the input with a plausible header (magic, size, mode) and a valid CRC. */
static void deserialize_raw(Inst inst, Reader *r, void *slots[N_SLOTS])
{
    size_t size = 0, i;
    unsigned char *buf;
    void *tmp = NULL;
    unsigned flags = u8(r), dst = u8(r) % N_SLOTS;
#if FMI_VERSION == 3
    if (fmi3GetFMUState(inst, &tmp) != fmi3OK) return;
    fmi3SerializedFMUStateSize(inst, tmp, &size);
    fmi3FreeFMUState(inst, &tmp);
#else
    if (fmi2GetFMUstate(inst, &tmp) != fmi2OK) return;
    fmi2SerializedFMUstateSize(inst, tmp, &size);
    fmi2FreeFMUstate(inst, &tmp);
#endif
    if (size < 16) return;
    buf = (unsigned char *)calloc(1, size);
    if (buf == NULL) return;
    for (i = 0; i < size && r->n > 0; ++i) buf[i] = (unsigned char)u8(r);
    if (flags & 1) {
        const uint32_t magic = 0x534e4150u, inner = (uint32_t)(size - 4);
        const int32_t mode = 1 << (flags >> 1) % 5;
        memcpy(buf, &magic, 4);
        memcpy(buf + 4, &inner, 4);
        memcpy(buf + 8, &mode, 4);
    }
    if (flags & 0x80) fix_crc(buf, size);
#if FMI_VERSION == 3
    if (fmi3DeserializeFMUState(inst, buf, size, &slots[dst]) == fmi3OK) fmi3SetFMUState(inst, slots[dst]);
#else
    if (fmi2DeSerializeFMUstate(inst, (const fmi2Byte *)buf, size, &slots[dst]) == fmi2OK)
        fmi2SetFMUstate(inst, slots[dst]);
#endif
    free(buf);
}

static void set_values(Inst inst, Reader *r)
{
    unsigned vrs[3];
    size_t nvr, n, i, k, pos = 0;
    unsigned kind = u8(r) % 3;
    double dv[MAX_VALUES];
    n = pick_vrs(r, vrs, &nvr);
    if (n > MAX_VALUES) n = MAX_VALUES;
    for (i = 0; i < nvr && pos < MAX_VALUES; ++i) {
        const FmuVariable *var = vrs[i] < MODEL_N_VARIABLES ? &MODEL_VARIABLES[vrs[i]] : NULL;
        size_t cnt = var != NULL ? var->count : 1;
        unsigned fill = u8(r);
        double same = f64(r, var != NULL ? start_of(var) : 0.0);
        for (k = 0; k < cnt && pos < MAX_VALUES; ++k, ++pos)
            dv[pos] = (fill & 1) ? same : f64(r, var != NULL ? start_of(var) : 0.0);
    }
    for (; pos < MAX_VALUES; ++pos) dv[pos] = 0.0;
    if (kind == 0) {
#if FMI_VERSION == 3
        fmi3SetFloat64(inst, vrs, nvr, dv, n);
#else
        fmi2SetReal(inst, vrs, nvr, dv);
        (void)n;
#endif
    } else if (kind == 1) {
        int32_t iv[MAX_VALUES];
        for (i = 0; i < MAX_VALUES; ++i) iv[i] = i < 8 ? i32(r) : iv[i % 8];
#if FMI_VERSION == 3
        fmi3SetInt32(inst, vrs, nvr, iv, n);
#else
        fmi2SetInteger(inst, vrs, nvr, iv);
#endif
    } else {
#if FMI_VERSION == 3
        fmi3Boolean bv[MAX_VALUES];
        for (i = 0; i < MAX_VALUES; ++i) bv[i] = (u8(r) & 1) != 0;
        fmi3SetBoolean(inst, vrs, nvr, bv, n);
#else
        fmi2Boolean bv[MAX_VALUES];
        for (i = 0; i < MAX_VALUES; ++i) bv[i] = i < 4 ? (fmi2Boolean)i32(r) : bv[i % 4];
        fmi2SetBoolean(inst, vrs, nvr, bv);
#endif
    }
}

static void get_values(Inst inst, Reader *r)
{
    unsigned vrs[3];
    size_t nvr, n;
    unsigned kind = u8(r) % 3;
    double dv[MAX_VALUES];
    int32_t iv[MAX_VALUES];
    n = pick_vrs(r, vrs, &nvr);
    if (n > MAX_VALUES) n = MAX_VALUES;
#if FMI_VERSION == 3
    {
        fmi3Boolean bv[MAX_VALUES];
        if (kind == 0) fmi3GetFloat64(inst, vrs, nvr, dv, n);
        else if (kind == 1) fmi3GetInt32(inst, vrs, nvr, iv, n);
        else fmi3GetBoolean(inst, vrs, nvr, bv, n);
    }
#else
    {
        fmi2Boolean bv[MAX_VALUES];
        (void)n;
        if (kind == 0) fmi2GetReal(inst, vrs, nvr, dv);
        else if (kind == 1) fmi2GetInteger(inst, vrs, nvr, iv);
        else fmi2GetBoolean(inst, vrs, nvr, bv);
    }
#endif
}

static void do_step(Inst inst, Reader *r)
{
    static const double steps[] = {1e-3, 1e-2, 0.02, 0.05, 0.1, 5e-4, 1e-6, 0.0, -0.01};
    unsigned how = u8(r);
    double h = (how & 0x80) ? f64(r, 0.01) : steps[how % (sizeof steps / sizeof steps[0])];
    double t = (how & 0x40) ? f64(r, time_of(inst)) : time_of(inst);
    double is = internal_step_of(inst);
    if (isfinite(h) && h > 0.0 && isfinite(is) && is > 0.0 && h / is > MAX_SUBSTEPS) return;
#if FMI_VERSION == 3
    {
        fmi3Boolean ev, term, early;
        fmi3Float64 last;
        fmi3DoStep(inst, t, h, (how & 0x20) != 0, &ev, &term, &early, &last);
    }
#else
    fmi2DoStep(inst, t, h, (how & 0x20) ? fmi2True : fmi2False);
#endif
}

static void unsupported(Inst inst, Reader *r)
{
    unsigned vr = u16(r) % (MODEL_N_VARIABLES + 2), which = u8(r);
    double d[4] = {0, 0, 0, 0};
#if FMI_VERSION == 3
    float f = 0.0f;
    size_t nx = 0;
    fmi3String s = "x";
    fmi3Boolean b1, b2, b3, b4, b5;
    fmi3Float64 next;
    int32_t order = 1;
    switch (which % 10) {
    case 0: fmi3GetFloat32(inst, &vr, 1, &f, 1); break;
    case 1: fmi3SetString(inst, &vr, which & 0x10 ? 0 : 1, &s, 1); break;
    case 2: fmi3EnterEventMode(inst); break;
    case 3: fmi3GetDirectionalDerivative(inst, &vr, 1, &vr, 1, d, 1, d + 1, 1); break;
    case 4: fmi3EnterConfigurationMode(inst); break;
    case 5: fmi3GetNumberOfContinuousStates(inst, &nx); break;
    case 6: fmi3GetOutputDerivatives(inst, &vr, 1, &order, d, 1); break;
    case 7: fmi3UpdateDiscreteStates(inst, &b1, &b2, &b3, &b4, &b5, &next); break;
    case 8: fmi3EnterStepMode(inst); break;
    default: fmi3GetUInt64(inst, &vr, 1, NULL, 0); break;
    }
#else
    fmi2Status st;
    fmi2Integer iv;
    fmi2Boolean bv;
    fmi2String s = NULL;
    fmi2Integer order = 1;
    switch (which % 9) {
    case 0: fmi2GetString(inst, &vr, 1, &s); break;
    case 1: fmi2GetDirectionalDerivative(inst, &vr, 1, &vr, 1, d, d + 1); break;
    case 2: fmi2SetRealInputDerivatives(inst, &vr, 1, &order, d); break;
    case 3: fmi2CancelStep(inst); break;
    case 4: fmi2GetStatus(inst, (fmi2StatusKind)(which % 5), (which & 0x80) ? NULL : &st); break;
    case 5: fmi2GetRealStatus(inst, (fmi2StatusKind)(which % 5), (which & 0x80) ? NULL : d); break;
    case 6: fmi2GetIntegerStatus(inst, (fmi2StatusKind)(which % 5), &iv); break;
    case 7: fmi2GetBooleanStatus(inst, (fmi2StatusKind)(which % 5), (which & 0x80) ? NULL : &bv); break;
    default: fmi2GetStringStatus(inst, (fmi2StatusKind)(which % 5), &s); break;
    }
#endif
}

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size)
{
    Reader r;
    Inst inst;
    void *slots[N_SLOTS] = {NULL, NULL};
    int op;
    r.p = data;
    r.n = size;
    inst = instantiate(&r);
    if (inst == NULL) return 0;
    for (op = 0; op < MAX_OPS && r.n > 0; ++op) {
        unsigned code = u8(&r);
        switch (code % 16) {
        case 0: case 1: set_values(inst, &r); break;
        case 2: get_values(inst, &r); break;
        case 3: {
            unsigned how = u8(&r);
            double t0 = (how & 1) ? f64(&r, 0.0) : 0.0, t1 = (how & 2) ? f64(&r, 10.0) : 10.0;
#if FMI_VERSION == 3
            fmi3EnterInitializationMode(inst, (how & 4) != 0, 1e-6, t0, (how & 8) != 0, t1);
#else
            fmi2SetupExperiment(inst, (how & 4) ? fmi2True : fmi2False, 1e-6, t0, (how & 8) ? fmi2True : fmi2False, t1);
            if ((how & 0x10) == 0) fmi2EnterInitializationMode(inst);
#endif
            break;
        }
        case 4:
#if FMI_VERSION == 3
            fmi3ExitInitializationMode(inst);
#else
            fmi2ExitInitializationMode(inst);
#endif
            break;
        case 5: case 6: do_step(inst, &r); break;
        case 7: {
            unsigned k = u8(&r) % (N_SLOTS + 1);
#if FMI_VERSION == 3
            fmi3GetFMUState(inst, k < N_SLOTS ? &slots[k] : NULL);
#else
            fmi2GetFMUstate(inst, k < N_SLOTS ? &slots[k] : NULL);
#endif
            break;
        }
        case 8: {
            unsigned k = u8(&r) % N_SLOTS;
#if FMI_VERSION == 3
            fmi3SetFMUState(inst, slots[k]);
#else
            fmi2SetFMUstate(inst, slots[k]);
#endif
            break;
        }
        case 9: {
            unsigned k = u8(&r) % N_SLOTS;
#if FMI_VERSION == 3
            fmi3FreeFMUState(inst, &slots[k]);
#else
            fmi2FreeFMUstate(inst, &slots[k]);
#endif
            break;
        }
        case 10: mutate_roundtrip(inst, &r, slots); break;
        case 11: deserialize_raw(inst, &r, slots); break;
        case 12: {
            unsigned how = u8(&r);
#if FMI_VERSION == 3
            if (how & 1) fmi3Reset(inst);
            else fmi3Terminate(inst);
#else
            if (how & 1) fmi2Reset(inst);
            else fmi2Terminate(inst);
#endif
            break;
        }
        case 13: {
            static const char *const cats[] = {"logStatusError", "logStatusWarning", "logEvents", "nope", NULL};
            unsigned how = u8(&r);
            const char *pick[2];
            pick[0] = cats[how % 5];
            pick[1] = cats[(how >> 3) % 5];
#if FMI_VERSION == 3
            fmi3SetDebugLogging(inst, (how & 0x80) != 0, (how >> 6) & 1 ? 2 : (how & 0x40) ? 1 : 0,
                                (how & 0x20) ? NULL : pick);
#else
            fmi2SetDebugLogging(inst, (how & 0x80) ? fmi2True : fmi2False, (how >> 6) & 1 ? 2 : (how & 0x40) ? 1 : 0,
                                (how & 0x20) ? NULL : pick);
#endif
            break;
        }
        case 14: unsupported(inst, &r); break;
        default:
            free_instance(inst, slots);
            inst = instantiate(&r);
            if (inst == NULL) return 0;
            break;
        }
    }
    free_instance(inst, slots);
    return 0;
}
