/* FMI 3.0 co-simulation API over the shared instance core. Compiled with FMI_VERSION=3.
 * Every one of the 75 fmi3* functions is exported; those outside this FMU's capabilities
 * (model exchange, scheduled execution, event mode, clocks, derivatives) log and return fmi3Error. */
#if FMI_VERSION == 3

#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi3Functions.h"
#include "fmu_instance.h"

/* The core stores value references as unsigned int. */
typedef char vr_size_check[(sizeof(fmi3ValueReference) == sizeof(unsigned)) ? 1 : -1];

#define INST ((FmuInstance *)instance)
#define ST(x) ((fmi3Status)(x))

static void sink3(const FmuInstance *inst, FmuStatus status, const char *category, const char *message)
{
    fmi3LogMessageCallback log = (fmi3LogMessageCallback)inst->callbacks_fn;
    char buffer[1200];
    snprintf(buffer, sizeof buffer, "%s: %s", inst->name, message);
    log(inst->environment, (fmi3Status)status, category, buffer);
}

const char *fmi3GetVersion(void) { return fmi3Version; }

fmi3Status fmi3SetDebugLogging(fmi3Instance instance, fmi3Boolean loggingOn, size_t nCategories,
                               const fmi3String categories[])
{
    if (!fmu_check_mode(INST, "fmi3SetDebugLogging", FMU_MODE_ANY)) return fmi3Error;
    return ST(fmu_set_debug_logging(INST, "fmi3SetDebugLogging", loggingOn, nCategories, categories));
}

fmi3Instance fmi3InstantiateModelExchange(fmi3String instanceName, fmi3String instantiationToken,
                                          fmi3String resourcePath, fmi3Boolean visible,
                                          fmi3Boolean loggingOn, fmi3InstanceEnvironment instanceEnvironment,
                                          fmi3LogMessageCallback logMessage)
{
    (void)instantiationToken; (void)resourcePath; (void)visible; (void)loggingOn;
    if (logMessage != NULL)
        logMessage(instanceEnvironment, fmi3Error, MODEL_LOG_CATEGORIES[0],
                   MODEL_IDENTIFIER ": fmi3InstantiateModelExchange: this FMU supports co-simulation only");
    (void)instanceName;
    return NULL;
}

fmi3Instance fmi3InstantiateCoSimulation(fmi3String instanceName, fmi3String instantiationToken,
                                         fmi3String resourcePath, fmi3Boolean visible,
                                         fmi3Boolean loggingOn, fmi3Boolean eventModeUsed,
                                         fmi3Boolean earlyReturnAllowed,
                                         const fmi3ValueReference requiredIntermediateVariables[],
                                         size_t nRequiredIntermediateVariables,
                                         fmi3InstanceEnvironment instanceEnvironment,
                                         fmi3LogMessageCallback logMessage,
                                         fmi3IntermediateUpdateCallback intermediateUpdate)
{
    const char *problem = NULL;
    FmuInstance *inst;
    (void)visible; (void)earlyReturnAllowed; (void)requiredIntermediateVariables;
    (void)intermediateUpdate;
    if (instanceName == NULL || instanceName[0] == '\0') problem = "instanceName is NULL or empty";
    else if (instantiationToken == NULL || strcmp(instantiationToken, MODEL_INSTANTIATION_TOKEN) != 0)
        problem = "instantiationToken does not match this binary's " MODEL_INSTANTIATION_TOKEN
                  " (modelDescription.xml and binary from different builds?)";
    else if (eventModeUsed) problem = "eventModeUsed = true, but this FMU has no event mode";
    else if (nRequiredIntermediateVariables > 0) problem = "intermediate variables are not provided";
    if (problem != NULL) {
        if (logMessage != NULL) {
            char buffer[512];
            snprintf(buffer, sizeof buffer, "%s: fmi3InstantiateCoSimulation: %s", MODEL_IDENTIFIER, problem);
            logMessage(instanceEnvironment, fmi3Error, MODEL_LOG_CATEGORIES[0], buffer);
        }
        return NULL;
    }
    inst = fmu_instance_new(instanceName, logMessage != NULL ? sink3 : NULL, instanceEnvironment,
                            loggingOn);
    if (inst == NULL) {
        if (logMessage != NULL)
            logMessage(instanceEnvironment, fmi3Error, MODEL_LOG_CATEGORIES[0],
                       MODEL_IDENTIFIER ": fmi3InstantiateCoSimulation: out of memory");
        return NULL;
    }
    inst->callbacks_fn = (void (*)(void))logMessage;
    if (!fmu_instance_set_resources(inst, resourcePath, false)) {
        fmu_log(inst, FMU_ERROR, "fmi3InstantiateCoSimulation: out of memory");
        fmu_instance_free(inst);
        return NULL;
    }
    return inst;
}

fmi3Instance fmi3InstantiateScheduledExecution(fmi3String instanceName, fmi3String instantiationToken,
                                               fmi3String resourcePath, fmi3Boolean visible,
                                               fmi3Boolean loggingOn,
                                               fmi3InstanceEnvironment instanceEnvironment,
                                               fmi3LogMessageCallback logMessage,
                                               fmi3ClockUpdateCallback clockUpdate,
                                               fmi3LockPreemptionCallback lockPreemption,
                                               fmi3UnlockPreemptionCallback unlockPreemption)
{
    (void)instanceName; (void)instantiationToken; (void)resourcePath; (void)visible; (void)loggingOn;
    (void)clockUpdate; (void)lockPreemption; (void)unlockPreemption;
    if (logMessage != NULL)
        logMessage(instanceEnvironment, fmi3Error, MODEL_LOG_CATEGORIES[0],
                   MODEL_IDENTIFIER ": fmi3InstantiateScheduledExecution: this FMU supports co-simulation only");
    return NULL;
}

void fmi3FreeInstance(fmi3Instance instance) { fmu_instance_free(INST); }

fmi3Status fmi3EnterInitializationMode(fmi3Instance instance, fmi3Boolean toleranceDefined,
                                       fmi3Float64 tolerance, fmi3Float64 startTime,
                                       fmi3Boolean stopTimeDefined, fmi3Float64 stopTime)
{
    (void)toleranceDefined; (void)tolerance; /* fixed-step integrator: tolerance has no meaning */
    if (!fmu_check_mode(INST, "fmi3EnterInitializationMode", FMU_MODE_INSTANTIATED)) return fmi3Error;
    return ST(fmu_enter_initialization(INST, "fmi3EnterInitializationMode", startTime, stopTimeDefined, stopTime));
}

fmi3Status fmi3ExitInitializationMode(fmi3Instance instance)
{
    if (!fmu_check_mode(INST, "fmi3ExitInitializationMode", FMU_MODE_INITIALIZATION)) return fmi3Error;
    return ST(fmu_exit_initialization(INST, "fmi3ExitInitializationMode"));
}

fmi3Status fmi3EnterEventMode(fmi3Instance instance)
{
    return ST(fmu_unsupported(INST, "fmi3EnterEventMode", "hasEventMode = false"));
}

fmi3Status fmi3Terminate(fmi3Instance instance)
{
    if (!fmu_check_mode(INST, "fmi3Terminate", FMU_MODE_STEP)) return fmi3Error;
    INST->s.mode = FMU_MODE_TERMINATED;
    return fmi3OK;
}

fmi3Status fmi3Reset(fmi3Instance instance)
{
    if (!fmu_check_mode(INST, "fmi3Reset", FMU_MODE_ANY)) return fmi3Error;
    fmu_instance_reset(INST);
    return fmi3OK;
}

/* ---- getters and setters -------------------------------------------------------------------- */

fmi3Status fmi3GetFloat64(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                          size_t nValueReferences, fmi3Float64 values[], size_t nValues)
{
    return ST(fmu_get_float64(INST, "fmi3GetFloat64", valueReferences, nValueReferences, values, nValues));
}
fmi3Status fmi3SetFloat64(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                          size_t nValueReferences, const fmi3Float64 values[], size_t nValues)
{
    return ST(fmu_set_float64(INST, "fmi3SetFloat64", valueReferences, nValueReferences, values, nValues));
}
fmi3Status fmi3GetInt32(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                        size_t nValueReferences, fmi3Int32 values[], size_t nValues)
{
    return ST(fmu_get_int32(INST, "fmi3GetInt32", valueReferences, nValueReferences, values, nValues));
}
fmi3Status fmi3SetInt32(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                        size_t nValueReferences, const fmi3Int32 values[], size_t nValues)
{
    return ST(fmu_set_int32(INST, "fmi3SetInt32", valueReferences, nValueReferences, values, nValues));
}
fmi3Status fmi3GetBoolean(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                          size_t nValueReferences, fmi3Boolean values[], size_t nValues)
{
    return ST(fmu_get_boolean(INST, "fmi3GetBoolean", valueReferences, nValueReferences, values, nValues));
}
fmi3Status fmi3SetBoolean(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                          size_t nValueReferences, const fmi3Boolean values[], size_t nValues)
{
    return ST(fmu_set_boolean(INST, "fmi3SetBoolean", valueReferences, nValueReferences, values, nValues));
}

/* Types this layer has no variables of. */
#define NO_VARIABLES(Name, CType, Const)                                                            \
    fmi3Status fmi3##Name(fmi3Instance instance, const fmi3ValueReference valueReferences[],        \
                          size_t nValueReferences, Const CType values[], size_t nValues)            \
    {                                                                                               \
        (void)values; (void)nValues;                                                                \
        return ST(fmu_no_variables_of_type(INST, "fmi3" #Name, valueReferences, nValueReferences,   \
                                           #CType));                                                \
    }
NO_VARIABLES(GetFloat32, fmi3Float32, )
NO_VARIABLES(GetInt8, fmi3Int8, )
NO_VARIABLES(GetUInt8, fmi3UInt8, )
NO_VARIABLES(GetInt16, fmi3Int16, )
NO_VARIABLES(GetUInt16, fmi3UInt16, )
NO_VARIABLES(GetUInt32, fmi3UInt32, )
NO_VARIABLES(GetInt64, fmi3Int64, )
NO_VARIABLES(GetUInt64, fmi3UInt64, )
NO_VARIABLES(SetFloat32, fmi3Float32, const)
NO_VARIABLES(SetInt8, fmi3Int8, const)
NO_VARIABLES(SetUInt8, fmi3UInt8, const)
NO_VARIABLES(SetInt16, fmi3Int16, const)
NO_VARIABLES(SetUInt16, fmi3UInt16, const)
NO_VARIABLES(SetUInt32, fmi3UInt32, const)
NO_VARIABLES(SetInt64, fmi3Int64, const)
NO_VARIABLES(SetUInt64, fmi3UInt64, const)

fmi3Status fmi3GetString(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                         size_t nValueReferences, fmi3String values[], size_t nValues)
{
    return ST(fmu_get_string(INST, "fmi3GetString", valueReferences, nValueReferences, values, nValues));
}
fmi3Status fmi3SetString(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                         size_t nValueReferences, const fmi3String values[], size_t nValues)
{
    return ST(fmu_set_string(INST, "fmi3SetString", valueReferences, nValueReferences, values, nValues));
}

fmi3Status fmi3GetBinary(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                         size_t nValueReferences, size_t valueSizes[], fmi3Binary values[], size_t nValues)
{
    (void)valueSizes; (void)values; (void)nValues;
    return ST(fmu_no_variables_of_type(INST, "fmi3GetBinary", valueReferences, nValueReferences, "Binary"));
}
fmi3Status fmi3SetBinary(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                         size_t nValueReferences, const size_t valueSizes[], const fmi3Binary values[],
                         size_t nValues)
{
    (void)valueSizes; (void)values; (void)nValues;
    return ST(fmu_no_variables_of_type(INST, "fmi3SetBinary", valueReferences, nValueReferences, "Binary"));
}
fmi3Status fmi3GetClock(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                        size_t nValueReferences, fmi3Clock values[])
{
    (void)values;
    return ST(fmu_no_variables_of_type(INST, "fmi3GetClock", valueReferences, nValueReferences, "Clock"));
}
fmi3Status fmi3SetClock(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                        size_t nValueReferences, const fmi3Clock values[])
{
    (void)values;
    return ST(fmu_no_variables_of_type(INST, "fmi3SetClock", valueReferences, nValueReferences, "Clock"));
}

/* ---- dependencies, FMU state, derivatives ---------------------------------------------------- */

fmi3Status fmi3GetNumberOfVariableDependencies(fmi3Instance instance, fmi3ValueReference valueReference,
                                               size_t *nDependencies)
{
    (void)valueReference; (void)nDependencies;
    return ST(fmu_unsupported(INST, "fmi3GetNumberOfVariableDependencies", "dependencies are not provided"));
}
fmi3Status fmi3GetVariableDependencies(fmi3Instance instance, fmi3ValueReference dependent,
                                       size_t elementIndicesOfDependent[], fmi3ValueReference independents[],
                                       size_t elementIndicesOfIndependents[],
                                       fmi3DependencyKind dependencyKinds[], size_t nDependencies)
{
    (void)dependent; (void)elementIndicesOfDependent; (void)independents;
    (void)elementIndicesOfIndependents; (void)dependencyKinds; (void)nDependencies;
    return ST(fmu_unsupported(INST, "fmi3GetVariableDependencies", "dependencies are not provided"));
}

fmi3Status fmi3GetFMUState(fmi3Instance instance, fmi3FMUState *FMUState)
{
    return ST(fmu_get_state(INST, "fmi3GetFMUState", FMUState));
}
fmi3Status fmi3SetFMUState(fmi3Instance instance, fmi3FMUState FMUState)
{
    return ST(fmu_set_state(INST, "fmi3SetFMUState", FMUState));
}
fmi3Status fmi3FreeFMUState(fmi3Instance instance, fmi3FMUState *FMUState)
{
    return ST(fmu_free_state(INST, "fmi3FreeFMUState", FMUState));
}
fmi3Status fmi3SerializedFMUStateSize(fmi3Instance instance, fmi3FMUState FMUState, size_t *size)
{
    return ST(fmu_serialized_size(INST, "fmi3SerializedFMUStateSize", FMUState, size));
}
fmi3Status fmi3SerializeFMUState(fmi3Instance instance, fmi3FMUState FMUState, fmi3Byte serializedState[],
                                 size_t size)
{
    return ST(fmu_serialize_state(INST, "fmi3SerializeFMUState", FMUState, serializedState, size));
}
fmi3Status fmi3DeserializeFMUState(fmi3Instance instance, const fmi3Byte serializedState[], size_t size,
                                   fmi3FMUState *FMUState)
{
    return ST(fmu_deserialize_state(INST, "fmi3DeserializeFMUState", serializedState, size, FMUState));
}

fmi3Status fmi3GetDirectionalDerivative(fmi3Instance instance, const fmi3ValueReference unknowns[],
                                        size_t nUnknowns, const fmi3ValueReference knowns[], size_t nKnowns,
                                        const fmi3Float64 seed[], size_t nSeed, fmi3Float64 sensitivity[],
                                        size_t nSensitivity)
{
    (void)unknowns; (void)nUnknowns; (void)knowns; (void)nKnowns; (void)seed; (void)nSeed;
    (void)sensitivity; (void)nSensitivity;
    return ST(fmu_unsupported(INST, "fmi3GetDirectionalDerivative", "providesDirectionalDerivatives = false"));
}
fmi3Status fmi3GetAdjointDerivative(fmi3Instance instance, const fmi3ValueReference unknowns[],
                                    size_t nUnknowns, const fmi3ValueReference knowns[], size_t nKnowns,
                                    const fmi3Float64 seed[], size_t nSeed, fmi3Float64 sensitivity[],
                                    size_t nSensitivity)
{
    (void)unknowns; (void)nUnknowns; (void)knowns; (void)nKnowns; (void)seed; (void)nSeed;
    (void)sensitivity; (void)nSensitivity;
    return ST(fmu_unsupported(INST, "fmi3GetAdjointDerivative", "providesAdjointDerivatives = false"));
}

/* ---- configuration mode, clocks, discrete states: not in this FMU ----------------------------- */

fmi3Status fmi3EnterConfigurationMode(fmi3Instance instance)
{
    return ST(fmu_unsupported(INST, "fmi3EnterConfigurationMode", "no structural parameters"));
}
fmi3Status fmi3ExitConfigurationMode(fmi3Instance instance)
{
    return ST(fmu_unsupported(INST, "fmi3ExitConfigurationMode", "no structural parameters"));
}
fmi3Status fmi3GetIntervalDecimal(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                  size_t nValueReferences, fmi3Float64 intervals[],
                                  fmi3IntervalQualifier qualifiers[])
{
    (void)intervals; (void)qualifiers;
    return ST(fmu_no_variables_of_type(INST, "fmi3GetIntervalDecimal", valueReferences, nValueReferences, "Clock"));
}
fmi3Status fmi3GetIntervalFraction(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                   size_t nValueReferences, fmi3UInt64 counters[], fmi3UInt64 resolutions[],
                                   fmi3IntervalQualifier qualifiers[])
{
    (void)counters; (void)resolutions; (void)qualifiers;
    return ST(fmu_no_variables_of_type(INST, "fmi3GetIntervalFraction", valueReferences, nValueReferences, "Clock"));
}
fmi3Status fmi3GetShiftDecimal(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                               size_t nValueReferences, fmi3Float64 shifts[])
{
    (void)shifts;
    return ST(fmu_no_variables_of_type(INST, "fmi3GetShiftDecimal", valueReferences, nValueReferences, "Clock"));
}
fmi3Status fmi3GetShiftFraction(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                size_t nValueReferences, fmi3UInt64 counters[], fmi3UInt64 resolutions[])
{
    (void)counters; (void)resolutions;
    return ST(fmu_no_variables_of_type(INST, "fmi3GetShiftFraction", valueReferences, nValueReferences, "Clock"));
}
fmi3Status fmi3SetIntervalDecimal(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                  size_t nValueReferences, const fmi3Float64 intervals[])
{
    (void)intervals;
    return ST(fmu_no_variables_of_type(INST, "fmi3SetIntervalDecimal", valueReferences, nValueReferences, "Clock"));
}
fmi3Status fmi3SetIntervalFraction(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                   size_t nValueReferences, const fmi3UInt64 counters[],
                                   const fmi3UInt64 resolutions[])
{
    (void)counters; (void)resolutions;
    return ST(fmu_no_variables_of_type(INST, "fmi3SetIntervalFraction", valueReferences, nValueReferences, "Clock"));
}
fmi3Status fmi3SetShiftDecimal(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                               size_t nValueReferences, const fmi3Float64 shifts[])
{
    (void)shifts;
    return ST(fmu_no_variables_of_type(INST, "fmi3SetShiftDecimal", valueReferences, nValueReferences, "Clock"));
}
fmi3Status fmi3SetShiftFraction(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                size_t nValueReferences, const fmi3UInt64 counters[],
                                const fmi3UInt64 resolutions[])
{
    (void)counters; (void)resolutions;
    return ST(fmu_no_variables_of_type(INST, "fmi3SetShiftFraction", valueReferences, nValueReferences, "Clock"));
}
fmi3Status fmi3EvaluateDiscreteStates(fmi3Instance instance)
{
    return ST(fmu_unsupported(INST, "fmi3EvaluateDiscreteStates", "hasEventMode = false"));
}
fmi3Status fmi3UpdateDiscreteStates(fmi3Instance instance, fmi3Boolean *discreteStatesNeedUpdate,
                                    fmi3Boolean *terminateSimulation,
                                    fmi3Boolean *nominalsOfContinuousStatesChanged,
                                    fmi3Boolean *valuesOfContinuousStatesChanged,
                                    fmi3Boolean *nextEventTimeDefined, fmi3Float64 *nextEventTime)
{
    (void)discreteStatesNeedUpdate; (void)terminateSimulation; (void)nominalsOfContinuousStatesChanged;
    (void)valuesOfContinuousStatesChanged; (void)nextEventTimeDefined; (void)nextEventTime;
    return ST(fmu_unsupported(INST, "fmi3UpdateDiscreteStates", "hasEventMode = false"));
}

/* ---- model exchange: not in this FMU ---------------------------------------------------------- */

#define ME_ONLY "model exchange is not provided"
fmi3Status fmi3EnterContinuousTimeMode(fmi3Instance instance)
{
    return ST(fmu_unsupported(INST, "fmi3EnterContinuousTimeMode", ME_ONLY));
}
fmi3Status fmi3CompletedIntegratorStep(fmi3Instance instance, fmi3Boolean noSetFMUStatePriorToCurrentPoint,
                                       fmi3Boolean *enterEventMode, fmi3Boolean *terminateSimulation)
{
    (void)noSetFMUStatePriorToCurrentPoint; (void)enterEventMode; (void)terminateSimulation;
    return ST(fmu_unsupported(INST, "fmi3CompletedIntegratorStep", ME_ONLY));
}
fmi3Status fmi3SetTime(fmi3Instance instance, fmi3Float64 time)
{
    (void)time;
    return ST(fmu_unsupported(INST, "fmi3SetTime", ME_ONLY));
}
fmi3Status fmi3SetContinuousStates(fmi3Instance instance, const fmi3Float64 continuousStates[],
                                   size_t nContinuousStates)
{
    (void)continuousStates; (void)nContinuousStates;
    return ST(fmu_unsupported(INST, "fmi3SetContinuousStates", ME_ONLY));
}
fmi3Status fmi3GetContinuousStateDerivatives(fmi3Instance instance, fmi3Float64 derivatives[],
                                             size_t nContinuousStates)
{
    (void)derivatives; (void)nContinuousStates;
    return ST(fmu_unsupported(INST, "fmi3GetContinuousStateDerivatives", ME_ONLY));
}
fmi3Status fmi3GetEventIndicators(fmi3Instance instance, fmi3Float64 eventIndicators[], size_t nEventIndicators)
{
    (void)eventIndicators; (void)nEventIndicators;
    return ST(fmu_unsupported(INST, "fmi3GetEventIndicators", ME_ONLY));
}
fmi3Status fmi3GetContinuousStates(fmi3Instance instance, fmi3Float64 continuousStates[],
                                   size_t nContinuousStates)
{
    (void)continuousStates; (void)nContinuousStates;
    return ST(fmu_unsupported(INST, "fmi3GetContinuousStates", ME_ONLY));
}
fmi3Status fmi3GetNominalsOfContinuousStates(fmi3Instance instance, fmi3Float64 nominals[],
                                             size_t nContinuousStates)
{
    (void)nominals; (void)nContinuousStates;
    return ST(fmu_unsupported(INST, "fmi3GetNominalsOfContinuousStates", ME_ONLY));
}
fmi3Status fmi3GetNumberOfEventIndicators(fmi3Instance instance, size_t *nEventIndicators)
{
    (void)nEventIndicators;
    return ST(fmu_unsupported(INST, "fmi3GetNumberOfEventIndicators", ME_ONLY));
}
fmi3Status fmi3GetNumberOfContinuousStates(fmi3Instance instance, size_t *nContinuousStates)
{
    (void)nContinuousStates;
    return ST(fmu_unsupported(INST, "fmi3GetNumberOfContinuousStates", ME_ONLY));
}

/* ---- co-simulation ---------------------------------------------------------------------------- */

fmi3Status fmi3EnterStepMode(fmi3Instance instance)
{
    return ST(fmu_unsupported(INST, "fmi3EnterStepMode",
                              "no event mode: the FMU is in step mode after fmi3ExitInitializationMode"));
}

fmi3Status fmi3GetOutputDerivatives(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                    size_t nValueReferences, const fmi3Int32 orders[], fmi3Float64 values[],
                                    size_t nValues)
{
    (void)valueReferences; (void)nValueReferences; (void)orders; (void)values; (void)nValues;
    return ST(fmu_unsupported(INST, "fmi3GetOutputDerivatives", "maxOutputDerivativeOrder = 0"));
}

fmi3Status fmi3DoStep(fmi3Instance instance, fmi3Float64 currentCommunicationPoint,
                      fmi3Float64 communicationStepSize, fmi3Boolean noSetFMUStatePriorToCurrentPoint,
                      fmi3Boolean *eventHandlingNeeded, fmi3Boolean *terminateSimulation,
                      fmi3Boolean *earlyReturn, fmi3Float64 *lastSuccessfulTime)
{
    FmuStatus status;
    (void)noSetFMUStatePriorToCurrentPoint;
    if (!fmu_check_mode(INST, "fmi3DoStep", FMU_MODE_STEP)) return fmi3Error;
    if (!fmu_check_arg(INST, "fmi3DoStep",
                       eventHandlingNeeded != NULL && terminateSimulation != NULL && earlyReturn != NULL &&
                           lastSuccessfulTime != NULL,
                       "an output argument pointer is NULL"))
        return fmi3Error;
    status = fmu_do_step(INST, "fmi3DoStep", currentCommunicationPoint, communicationStepSize);
    *eventHandlingNeeded = fmi3False;
    *terminateSimulation = fmi3False;
    *earlyReturn = fmi3False;
    *lastSuccessfulTime = INST->s.v.time;
    return ST(status);
}

fmi3Status fmi3ActivateModelPartition(fmi3Instance instance, fmi3ValueReference clockReference,
                                      fmi3Float64 activationTime)
{
    (void)clockReference; (void)activationTime;
    return ST(fmu_unsupported(INST, "fmi3ActivateModelPartition", "scheduled execution is not provided"));
}

#endif /* FMI_VERSION == 3 */
