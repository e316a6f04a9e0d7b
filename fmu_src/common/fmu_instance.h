/* Version-independent core of one FMU instance: the state machine, value access with checks,
 * the fixed-step RK4 communication step and FMU-state snapshots. The FMI 3 and FMI 2 API files
 * are thin adapters over these functions. */
#ifndef FMU_INSTANCE_H
#define FMU_INSTANCE_H

#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>

#include "fmu_model.h"

typedef enum {
    FMU_MODE_INSTANTIATED = 1 << 0,
    FMU_MODE_INITIALIZATION = 1 << 1,
    FMU_MODE_STEP = 1 << 2,
    FMU_MODE_TERMINATED = 1 << 3,
    FMU_MODE_ERROR = 1 << 4
} FmuMode;

#define FMU_MODE_ANY                                                                                \
    (FMU_MODE_INSTANTIATED | FMU_MODE_INITIALIZATION | FMU_MODE_STEP | FMU_MODE_TERMINATED |        \
     FMU_MODE_ERROR)

/* The master's logger, wrapped so the core does not depend on the FMI version. */
typedef void (*FmuLogSink)(const FmuInstance *inst, FmuStatus status, const char *category,
                           const char *message);

#define FMU_STATE_COUNT (MODEL_N_STATES > 0 ? MODEL_N_STATES : 1)

/* Everything that changes while simulating; copied whole by FMU-state get/set. */
typedef struct {
    FmuMode mode;
    bool outputs_valid; /* outputs in v match (time, x, inputs) */
    bool stop_time_defined;
    double start_time;
    double stop_time;
    ModelVariables v;
    double x[FMU_STATE_COUNT];
} FmuDynamicState;

struct FmuInstance {
    uint32_t magic;
    char *name;
    FmuLogSink sink;
    void *environment; /* the master's instance environment, passed back to its logger */
    void (*callbacks_fn)(void); /* FMI 3: the master's fmi3LogMessageCallback */
    void *callbacks;            /* FMI 2: a copy of the master's fmi2CallbackFunctions */
    bool logging_on;
    char *resource_dir; /* file-system path of the resources folder, ending in '/', or NULL */
    void *model_data;   /* a discrete model's heap data (model_start / model_stop), or NULL */
    FmuDynamicState s;
};

#define FMU_INSTANCE_MAGIC 0x544f4153u /* "TOAS" */

FmuInstance *fmu_instance_new(const char *name, FmuLogSink sink, void *environment,
                              bool logging_on);
void fmu_instance_free(FmuInstance *inst);
/* Records the resources folder: `location` is a path (FMI 3 resourcePath) or, with `is_uri`, a
 * file: URI (FMI 2 fmuResourceLocation, percent-decoded). NULL or "" records none; another URI
 * scheme is logged as a warning and ignored. False only when out of memory. */
bool fmu_instance_set_resources(FmuInstance *inst, const char *location, bool is_uri);
void fmu_instance_reset(FmuInstance *inst);

/* Checks that `inst` is a live instance and in one of `allowed` modes; logs and returns false
 * otherwise. `func` names the FMI function for the message. */
bool fmu_check_mode(FmuInstance *inst, const char *func, unsigned allowed);

/* fmiXSetDebugLogging: every category must be one the modelDescription lists. */
FmuStatus fmu_set_debug_logging(FmuInstance *inst, const char *func, bool on, size_t n,
                                const char *const categories[]);

/* Argument check helper: logs "<func>: <what>" and returns false when `ok` is false. */
bool fmu_check_arg(const FmuInstance *inst, const char *func, bool ok, const char *what);

FmuStatus fmu_enter_initialization(FmuInstance *inst, const char *func, double start_time, bool stop_time_defined,
                                   double stop_time);
FmuStatus fmu_exit_initialization(FmuInstance *inst, const char *func);
FmuStatus fmu_do_step(FmuInstance *inst, const char *func, double t, double h);

/* Value access. `n_values` is the caller's element count (FMI 3 nValues; FMI 2: = nvr). */
FmuStatus fmu_get_float64(FmuInstance *inst, const char *func, const unsigned vr[], size_t nvr,
                          double values[], size_t n_values);
FmuStatus fmu_set_float64(FmuInstance *inst, const char *func, const unsigned vr[], size_t nvr,
                          const double values[], size_t n_values);
FmuStatus fmu_get_int32(FmuInstance *inst, const char *func, const unsigned vr[], size_t nvr,
                        int32_t values[], size_t n_values);
FmuStatus fmu_set_int32(FmuInstance *inst, const char *func, const unsigned vr[], size_t nvr,
                        const int32_t values[], size_t n_values);
FmuStatus fmu_get_boolean(FmuInstance *inst, const char *func, const unsigned vr[], size_t nvr,
                          bool values[], size_t n_values);
FmuStatus fmu_set_boolean(FmuInstance *inst, const char *func, const unsigned vr[], size_t nvr,
                          const bool values[], size_t n_values);
/* String variables: got values point into the instance (valid until the next call on it). */
FmuStatus fmu_get_string(FmuInstance *inst, const char *func, const unsigned vr[], size_t nvr,
                         const char *values[], size_t n_values);
FmuStatus fmu_set_string(FmuInstance *inst, const char *func, const unsigned vr[], size_t nvr,
                         const char *const values[], size_t n_values);
/* For value types the layer has no variables of (Float32, Int8, String, Binary, ...). */
FmuStatus fmu_no_variables_of_type(FmuInstance *inst, const char *func, const unsigned vr[],
                                   size_t nvr, const char *type_name);
FmuStatus fmu_unsupported(FmuInstance *inst, const char *func, const char *why);

/* FMU-state snapshots (opaque to the master). */
FmuStatus fmu_get_state(FmuInstance *inst, const char *func, void **state);
FmuStatus fmu_set_state(FmuInstance *inst, const char *func, const void *state);
FmuStatus fmu_free_state(FmuInstance *inst, const char *func, void **state);
FmuStatus fmu_serialized_size(FmuInstance *inst, const char *func, const void *state, size_t *size);
FmuStatus fmu_serialize_state(FmuInstance *inst, const char *func, const void *state,
                              unsigned char *buffer, size_t size);
FmuStatus fmu_deserialize_state(FmuInstance *inst, const char *func, const unsigned char *buffer,
                                size_t size, void **state);

#endif
