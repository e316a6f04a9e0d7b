/* FMI 2.0 co-simulation API over the shared instance core. Compiled with FMI_VERSION=2.
 * Exports the 34 functions a co-simulation FMU must have (common + co-simulation). */
#if FMI_VERSION == 2

#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi2Functions.h"
#include "fmu_instance.h"

typedef char vr_size_check[(sizeof(fmi2ValueReference) == sizeof(unsigned)) ? 1 : -1];

#define INST ((FmuInstance *)c)
#define ST(x) ((fmi2Status)(x))

/* The FMI 2 logger takes a printf format: pass the formatted text with '%' doubled. */
static void sink2(const FmuInstance *inst, FmuStatus status, const char *category, const char *message)
{
    const fmi2CallbackFunctions *cb = (const fmi2CallbackFunctions *)inst->callbacks;
    char escaped[2100];
    size_t i, j = 0;
    for (i = 0; message[i] != '\0' && j + 2 < sizeof escaped; ++i) {
        escaped[j++] = message[i];
        if (message[i] == '%') escaped[j++] = '%';
    }
    escaped[j] = '\0';
    cb->logger(cb->componentEnvironment, inst->name, (fmi2Status)status, category, escaped);
}

const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
const char *fmi2GetVersion(void) { return fmi2Version; }

fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean loggingOn, size_t nCategories,
                               const fmi2String categories[])
{
    if (!fmu_check_mode(INST, "fmi2SetDebugLogging", FMU_MODE_ANY)) return fmi2Error;
    return ST(fmu_set_debug_logging(INST, "fmi2SetDebugLogging", loggingOn != fmi2False, nCategories, categories));
}

fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType, fmi2String fmuGUID,
                              fmi2String fmuResourceLocation, const fmi2CallbackFunctions *functions,
                              fmi2Boolean visible, fmi2Boolean loggingOn)
{
    const char *problem = NULL;
    FmuInstance *inst;
    fmi2CallbackFunctions *copy;
    (void)visible;
    if (functions == NULL || functions->logger == NULL) return NULL; /* nobody to tell */
    if (instanceName == NULL || instanceName[0] == '\0') problem = "instanceName is NULL or empty";
    else if (fmuType != fmi2CoSimulation) problem = "fmuType is not fmi2CoSimulation (co-simulation only)";
    else if (fmuGUID == NULL || strcmp(fmuGUID, MODEL_INSTANTIATION_TOKEN) != 0)
        problem = "fmuGUID does not match this binary's " MODEL_INSTANTIATION_TOKEN
                  " (modelDescription.xml and binary from different builds?)";
    if (problem != NULL) {
        functions->logger(functions->componentEnvironment, instanceName != NULL ? instanceName : "?",
                          fmi2Error, MODEL_LOG_CATEGORIES[0], "fmi2Instantiate: %s", problem);
        return NULL;
    }
    copy = (fmi2CallbackFunctions *)malloc(sizeof *copy);
    inst = copy != NULL ? fmu_instance_new(instanceName, sink2, functions->componentEnvironment,
                                           loggingOn != fmi2False)
                        : NULL;
    if (inst == NULL) {
        free(copy);
        functions->logger(functions->componentEnvironment, instanceName, fmi2Error, MODEL_LOG_CATEGORIES[0],
                          "fmi2Instantiate: out of memory");
        return NULL;
    }
    *copy = *functions;
    inst->callbacks = copy;
    if (!fmu_instance_set_resources(inst, fmuResourceLocation, true)) {
        fmu_log(inst, FMU_ERROR, "fmi2Instantiate: out of memory");
        fmu_instance_free(inst);
        return NULL;
    }
    return inst;
}

void fmi2FreeInstance(fmi2Component c) { fmu_instance_free(INST); }

fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean toleranceDefined, fmi2Real tolerance,
                               fmi2Real startTime, fmi2Boolean stopTimeDefined, fmi2Real stopTime)
{
    (void)toleranceDefined; (void)tolerance; /* fixed-step integrator */
    if (!fmu_check_mode(INST, "fmi2SetupExperiment", FMU_MODE_INSTANTIATED)) return fmi2Error;
    INST->s.start_time = startTime;
    INST->s.stop_time_defined = stopTimeDefined != fmi2False;
    INST->s.stop_time = stopTime;
    return fmi2OK;
}

fmi2Status fmi2EnterInitializationMode(fmi2Component c)
{
    if (!fmu_check_mode(INST, "fmi2EnterInitializationMode", FMU_MODE_INSTANTIATED)) return fmi2Error;
    return ST(fmu_enter_initialization(INST, "fmi2EnterInitializationMode", INST->s.start_time, INST->s.stop_time_defined,
                                       INST->s.stop_time));
}

fmi2Status fmi2ExitInitializationMode(fmi2Component c)
{
    if (!fmu_check_mode(INST, "fmi2ExitInitializationMode", FMU_MODE_INITIALIZATION)) return fmi2Error;
    return ST(fmu_exit_initialization(INST, "fmi2ExitInitializationMode"));
}

fmi2Status fmi2Terminate(fmi2Component c)
{
    if (!fmu_check_mode(INST, "fmi2Terminate", FMU_MODE_STEP)) return fmi2Error;
    INST->s.mode = FMU_MODE_TERMINATED;
    return fmi2OK;
}

fmi2Status fmi2Reset(fmi2Component c)
{
    if (!fmu_check_mode(INST, "fmi2Reset", FMU_MODE_ANY)) return fmi2Error;
    fmu_instance_reset(INST);
    return fmi2OK;
}

/* ---- getters and setters (FMI 2: one value per value reference) ------------------------------- */

fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Real value[])
{
    return ST(fmu_get_float64(INST, "fmi2GetReal", vr, nvr, value, nvr));
}
fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Real value[])
{
    return ST(fmu_set_float64(INST, "fmi2SetReal", vr, nvr, value, nvr));
}

typedef char int_size_check[(sizeof(fmi2Integer) == sizeof(int32_t)) ? 1 : -1];

fmi2Status fmi2GetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Integer value[])
{
    return ST(fmu_get_int32(INST, "fmi2GetInteger", vr, nvr, (int32_t *)value, nvr));
}
fmi2Status fmi2SetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                          const fmi2Integer value[])
{
    return ST(fmu_set_int32(INST, "fmi2SetInteger", vr, nvr, (const int32_t *)value, nvr));
}

fmi2Status fmi2GetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Boolean value[])
{
    bool *tmp;
    size_t i;
    FmuStatus status;
    if (!fmu_check_mode(INST, "fmi2GetBoolean", FMU_MODE_ANY)) return fmi2Error;
    if (nvr == 0) return ST(fmu_get_boolean(INST, "fmi2GetBoolean", vr, 0, NULL, 0));
    if (!fmu_check_arg(INST, "fmi2GetBoolean", value != NULL, "value is NULL")) return fmi2Error;
    tmp = (bool *)malloc(nvr * sizeof *tmp);
    if (!fmu_check_arg(INST, "fmi2GetBoolean", tmp != NULL, "out of memory")) return fmi2Error;
    status = fmu_get_boolean(INST, "fmi2GetBoolean", vr, nvr, tmp, nvr);
    if (status <= FMU_WARNING)
        for (i = 0; i < nvr; ++i) value[i] = tmp[i] ? fmi2True : fmi2False;
    free(tmp);
    return ST(status);
}
fmi2Status fmi2SetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                          const fmi2Boolean value[])
{
    bool *tmp;
    size_t i;
    FmuStatus status;
    if (!fmu_check_mode(INST, "fmi2SetBoolean", FMU_MODE_ANY)) return fmi2Error;
    if (nvr == 0) return ST(fmu_set_boolean(INST, "fmi2SetBoolean", vr, 0, NULL, 0));
    if (!fmu_check_arg(INST, "fmi2SetBoolean", value != NULL, "value is NULL")) return fmi2Error;
    tmp = (bool *)malloc(nvr * sizeof *tmp);
    if (!fmu_check_arg(INST, "fmi2SetBoolean", tmp != NULL, "out of memory")) return fmi2Error;
    for (i = 0; i < nvr; ++i) tmp[i] = value[i] != fmi2False;
    status = fmu_set_boolean(INST, "fmi2SetBoolean", vr, nvr, tmp, nvr);
    free(tmp);
    return ST(status);
}

fmi2Status fmi2GetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2String value[])
{
    return ST(fmu_get_string(INST, "fmi2GetString", vr, nvr, value, nvr));
}
fmi2Status fmi2SetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2String value[])
{
    return ST(fmu_set_string(INST, "fmi2SetString", vr, nvr, value, nvr));
}

/* ---- FMU state --------------------------------------------------------------------------------- */

fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *FMUstate)
{
    return ST(fmu_get_state(INST, "fmi2GetFMUstate", FMUstate));
}
fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate FMUstate)
{
    return ST(fmu_set_state(INST, "fmi2SetFMUstate", FMUstate));
}
fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *FMUstate)
{
    return ST(fmu_free_state(INST, "fmi2FreeFMUstate", FMUstate));
}
fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate FMUstate, size_t *size)
{
    return ST(fmu_serialized_size(INST, "fmi2SerializedFMUstateSize", FMUstate, size));
}
fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate FMUstate, fmi2Byte serializedState[], size_t size)
{
    return ST(fmu_serialize_state(INST, "fmi2SerializeFMUstate", FMUstate, (unsigned char *)serializedState, size));
}
fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte serializedState[], size_t size,
                                   fmi2FMUstate *FMUstate)
{
    return ST(fmu_deserialize_state(INST, "fmi2DeSerializeFMUstate", (const unsigned char *)serializedState,
                                    size, FMUstate));
}

fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference vUnknown_ref[],
                                        size_t nUnknown, const fmi2ValueReference vKnown_ref[], size_t nKnown,
                                        const fmi2Real dvKnown[], fmi2Real dvUnknown[])
{
    (void)vUnknown_ref; (void)nUnknown; (void)vKnown_ref; (void)nKnown; (void)dvKnown; (void)dvUnknown;
    return ST(fmu_unsupported(INST, "fmi2GetDirectionalDerivative", "providesDirectionalDerivative = false"));
}

/* ---- co-simulation ---------------------------------------------------------------------------- */

fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                       const fmi2Integer order[], const fmi2Real value[])
{
    (void)vr; (void)nvr; (void)order; (void)value;
    return ST(fmu_unsupported(INST, "fmi2SetRealInputDerivatives", "canInterpolateInputs = false"));
}
fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                        const fmi2Integer order[], fmi2Real value[])
{
    (void)vr; (void)nvr; (void)order; (void)value;
    return ST(fmu_unsupported(INST, "fmi2GetRealOutputDerivatives", "maxOutputDerivativeOrder = 0"));
}

fmi2Status fmi2DoStep(fmi2Component c, fmi2Real currentCommunicationPoint, fmi2Real communicationStepSize,
                      fmi2Boolean noSetFMUStatePriorToCurrentPoint)
{
    (void)noSetFMUStatePriorToCurrentPoint;
    if (!fmu_check_mode(INST, "fmi2DoStep", FMU_MODE_STEP)) return fmi2Error;
    return ST(fmu_do_step(INST, "fmi2DoStep", currentCommunicationPoint, communicationStepSize));
}

fmi2Status fmi2CancelStep(fmi2Component c)
{
    return ST(fmu_unsupported(INST, "fmi2CancelStep", "doStep never returns fmi2Pending"));
}

fmi2Status fmi2GetStatus(fmi2Component c, const fmi2StatusKind s, fmi2Status *value)
{
    if (!fmu_check_mode(INST, "fmi2GetStatus", FMU_MODE_ANY)) return fmi2Error;
    if (!fmu_check_arg(INST, "fmi2GetStatus", value != NULL, "value is NULL")) return fmi2Error;
    if (s == fmi2DoStepStatus) {
        *value = INST->s.mode == FMU_MODE_ERROR ? fmi2Error : fmi2OK;
        return fmi2OK;
    }
    fmu_log(INST, FMU_ERROR, "fmi2GetStatus: status kind %d is not provided", (int)s);
    return fmi2Discard;
}
fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind s, fmi2Real *value)
{
    if (!fmu_check_mode(INST, "fmi2GetRealStatus", FMU_MODE_ANY)) return fmi2Error;
    if (!fmu_check_arg(INST, "fmi2GetRealStatus", value != NULL, "value is NULL")) return fmi2Error;
    if (s == fmi2LastSuccessfulTime) {
        *value = INST->s.v.time;
        return fmi2OK;
    }
    fmu_log(INST, FMU_ERROR, "fmi2GetRealStatus: status kind %d is not provided", (int)s);
    return fmi2Discard;
}
fmi2Status fmi2GetIntegerStatus(fmi2Component c, const fmi2StatusKind s, fmi2Integer *value)
{
    (void)value;
    if (!fmu_check_mode(INST, "fmi2GetIntegerStatus", FMU_MODE_ANY)) return fmi2Error;
    fmu_log(INST, FMU_ERROR, "fmi2GetIntegerStatus: status kind %d is not provided", (int)s);
    return fmi2Discard;
}
fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind s, fmi2Boolean *value)
{
    if (!fmu_check_mode(INST, "fmi2GetBooleanStatus", FMU_MODE_ANY)) return fmi2Error;
    if (!fmu_check_arg(INST, "fmi2GetBooleanStatus", value != NULL, "value is NULL")) return fmi2Error;
    if (s == fmi2Terminated) {
        *value = fmi2False;
        return fmi2OK;
    }
    fmu_log(INST, FMU_ERROR, "fmi2GetBooleanStatus: status kind %d is not provided", (int)s);
    return fmi2Discard;
}
fmi2Status fmi2GetStringStatus(fmi2Component c, const fmi2StatusKind s, fmi2String *value)
{
    (void)value;
    if (!fmu_check_mode(INST, "fmi2GetStringStatus", FMU_MODE_ANY)) return fmi2Error;
    fmu_log(INST, FMU_ERROR, "fmi2GetStringStatus: status kind %d is not provided", (int)s);
    return fmi2Discard;
}

#endif /* FMI_VERSION == 2 */
