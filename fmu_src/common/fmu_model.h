/* The interface between the shared FMI layer and one model (fmu_src/<model>/model.c).
 *
 * A model provides exactly three functions; everything else (FMI 3 / FMI 2 API, state machine,
 * argument and value checks, logging, FMU-state snapshots, the fixed-step RK4 loop) is the shared
 * layer's. ModelVariables, MODEL_N_STATES and the STATE_<name> indices come from the header that
 * fmu_codegen.py generates from the model's model.toml.
 */
#ifndef FMU_MODEL_H
#define FMU_MODEL_H

#include <stdbool.h>

#include "model_spec.h" /* generated: ModelVariables, MODEL_N_STATES, STATE_* */

/* Same numbering as fmi3Status / fmi2Status. */
typedef enum { FMU_OK = 0, FMU_WARNING = 1, FMU_DISCARD = 2, FMU_ERROR = 3, FMU_FATAL = 4 } FmuStatus;

typedef struct FmuInstance FmuInstance;

/* Log through the master's logger callback. Errors and warnings are always passed on; FMU_OK
 * messages only with debug logging on. printf-style. */
void fmu_log(const FmuInstance *inst, FmuStatus status, const char *fmt, ...)
#if defined(__GNUC__)
    __attribute__((format(printf, 3, 4)))
#endif
    ;

/* Called when initialization mode is left (and when outputs are read during initialization):
 * check cross-parameter conditions the spec cannot express, then set the initial states x[] from
 * the (start-value) parameters. Single-variable checks (finite, positive, min, max) are already
 * done by the layer when values are set. Return FMU_ERROR after logging what is wrong. */
FmuStatus model_initialize(const FmuInstance *inst, ModelVariables *v, double x[]);

#if MODEL_DISCRETE
/* A discrete-time model (model.toml: [model] discrete = true; the controller FMU) has no states
 * and no RK4 loop; instead of model_derivatives it provides:
 *   model_start: leaving initialization mode, after model_initialize passed: allocate what the
 *                model keeps on the heap (fmu_set_model_data), e.g. from files in the resources.
 *   model_step:  one communication step [t, t + h): read inputs, write outputs in v. Return
 *                FMU_ERROR after logging (the instance then enters the error state).
 *   model_stop:  free what model_start allocated (called on free, reset and before a new start;
 *                must accept an instance with no model data).
 * Heap data cannot be copied by the memcpy snapshots: such a model sets fmu_state = false. */
FmuStatus model_start(FmuInstance *inst, ModelVariables *v);
FmuStatus model_step(FmuInstance *inst, ModelVariables *v, double t, double h);
void model_stop(FmuInstance *inst);
#else
/* dx/dt at time t for state x with the current inputs and parameters in v. Must not write to v.
 * Return false (after logging) if the derivatives cannot be computed. */
bool model_derivatives(const FmuInstance *inst, const ModelVariables *v, double t, const double x[],
                       double dx[]);
#endif

/* Write every output (and calculated local) in v from time t and state x. */
void model_outputs(const FmuInstance *inst, ModelVariables *v, double t, const double x[]);

/* The FMU's resources folder as a file-system path ending in '/' (FMI 3 resourcePath, FMI 2
 * fmuResourceLocation decoded from its file: URI), or NULL when the master gave none. */
const char *fmu_resource_dir(const FmuInstance *inst);
/* The model's heap data (discrete models, model_start / model_stop). */
void *fmu_model_data(const FmuInstance *inst);
void fmu_set_model_data(FmuInstance *inst, void *data);

#endif
