/* A first-order lag as an FMI 3.0 FMU, for both model exchange and co-simulation:
 *
 *     tau dy/dt = k u - y,   y(0) = y0,   k = gain (mode normal) or 2 gain (mode doubled)
 *
 * Co-simulation steps it exactly for a constant u (y += (k u - y)(1 - exp(-h/tau))); model
 * exchange gives the importer dy/dt and lets its integrator do the rest.  |u| > 1000 m is
 * refused with an error in the FMU's log (the tests' failed simulation).  The value references
 * are those of modelDescription.xml (tests/integration/fmus.py writes it).  Every FMI 3.0
 * function this FMU does not support is in unsupported.c. */

#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi3Functions.h"

enum { VR_TIME, VR_TAU, VR_GAIN, VR_Y0, VR_U, VR_Y, VR_DER_Y, VR_MODE, VR_COUNT };

typedef struct {
    double values[VR_COUNT];  /* by value reference; mode is held as a double of its item value */
    fmi3InstanceEnvironment env;
    fmi3LogMessageCallback log;
    int cosimulation;
} Lag;

static void reset(Lag *lag) {
    memset(lag->values, 0, sizeof lag->values);
    lag->values[VR_TAU] = 2.0;
    lag->values[VR_GAIN] = 1.5;
    lag->values[VR_Y0] = 0.0;
    lag->values[VR_MODE] = 1.0;
}

static double target(const Lag *lag) {
    return lag->values[VR_GAIN] * lag->values[VR_MODE] * lag->values[VR_U];
}

static fmi3Status check(Lag *lag) {
    char message[128];
    if (fabs(lag->values[VR_U]) > 1000.0) {
        snprintf(message, sizeof message, "u = %g m is beyond the actuator's range of 1000 m", lag->values[VR_U]);
        lag->log(lag->env, fmi3Error, "logStatusError", message);
        return fmi3Error;
    }
    return fmi3OK;
}

static void derivative(Lag *lag) {
    lag->values[VR_DER_Y] = (target(lag) - lag->values[VR_Y]) / lag->values[VR_TAU];
}

static fmi3Instance instantiate(fmi3String token, fmi3InstanceEnvironment env, fmi3LogMessageCallback log,
                                int cosimulation) {
    if (!log) return NULL;
    if (!token || strcmp(token, INSTANTIATION_TOKEN) != 0) {
        log(env, fmi3Error, "logStatusError", "wrong instantiationToken");
        return NULL;
    }
    Lag *lag = calloc(1, sizeof(Lag));
    if (!lag) return NULL;
    lag->env = env;
    lag->log = log;
    lag->cosimulation = cosimulation;
    reset(lag);
    return lag;
}

const char *fmi3GetVersion(void) { return fmi3Version; }

fmi3Status fmi3SetDebugLogging(fmi3Instance instance, fmi3Boolean loggingOn, size_t nCategories,
                               const fmi3String categories[]) {
    (void)instance; (void)loggingOn; (void)nCategories; (void)categories;
    return fmi3OK;
}

fmi3Instance fmi3InstantiateModelExchange(fmi3String instanceName, fmi3String instantiationToken,
                                          fmi3String resourcePath, fmi3Boolean visible, fmi3Boolean loggingOn,
                                          fmi3InstanceEnvironment instanceEnvironment,
                                          fmi3LogMessageCallback logMessage) {
    (void)instanceName; (void)resourcePath; (void)visible; (void)loggingOn;
    return instantiate(instantiationToken, instanceEnvironment, logMessage, 0);
}

fmi3Instance fmi3InstantiateCoSimulation(fmi3String instanceName, fmi3String instantiationToken,
                                         fmi3String resourcePath, fmi3Boolean visible, fmi3Boolean loggingOn,
                                         fmi3Boolean eventModeUsed, fmi3Boolean earlyReturnAllowed,
                                         const fmi3ValueReference requiredIntermediateVariables[],
                                         size_t nRequiredIntermediateVariables,
                                         fmi3InstanceEnvironment instanceEnvironment,
                                         fmi3LogMessageCallback logMessage,
                                         fmi3IntermediateUpdateCallback intermediateUpdate) {
    (void)instanceName; (void)resourcePath; (void)visible; (void)loggingOn; (void)eventModeUsed;
    (void)earlyReturnAllowed; (void)requiredIntermediateVariables; (void)nRequiredIntermediateVariables;
    (void)intermediateUpdate;
    return instantiate(instantiationToken, instanceEnvironment, logMessage, 1);
}

void fmi3FreeInstance(fmi3Instance instance) { free(instance); }

fmi3Status fmi3EnterInitializationMode(fmi3Instance instance, fmi3Boolean toleranceDefined, fmi3Float64 tolerance,
                                       fmi3Float64 startTime, fmi3Boolean stopTimeDefined, fmi3Float64 stopTime) {
    (void)toleranceDefined; (void)tolerance; (void)stopTimeDefined; (void)stopTime;
    ((Lag *)instance)->values[VR_TIME] = startTime;
    return fmi3OK;
}

fmi3Status fmi3ExitInitializationMode(fmi3Instance instance) {
    Lag *lag = instance;
    if (!(lag->values[VR_TAU] > 0)) {
        lag->log(lag->env, fmi3Error, "logStatusError", "tau must be above 0 s");
        return fmi3Error;
    }
    lag->values[VR_Y] = lag->values[VR_Y0];
    derivative(lag);
    return check(lag);
}

fmi3Status fmi3EnterEventMode(fmi3Instance instance) { (void)instance; return fmi3OK; }
fmi3Status fmi3EnterContinuousTimeMode(fmi3Instance instance) { (void)instance; return fmi3OK; }
fmi3Status fmi3EnterStepMode(fmi3Instance instance) { (void)instance; return fmi3OK; }
fmi3Status fmi3Terminate(fmi3Instance instance) { (void)instance; return fmi3OK; }
fmi3Status fmi3Reset(fmi3Instance instance) { reset(instance); return fmi3OK; }

fmi3Status fmi3UpdateDiscreteStates(fmi3Instance instance, fmi3Boolean *discreteStatesNeedUpdate,
                                    fmi3Boolean *terminateSimulation, fmi3Boolean *nominalsChanged,
                                    fmi3Boolean *valuesChanged, fmi3Boolean *nextEventTimeDefined,
                                    fmi3Float64 *nextEventTime) {
    (void)instance;
    *discreteStatesNeedUpdate = fmi3False;
    *terminateSimulation = fmi3False;
    *nominalsChanged = fmi3False;
    *valuesChanged = fmi3False;
    *nextEventTimeDefined = fmi3False;
    *nextEventTime = 0.0;
    return fmi3OK;
}

fmi3Status fmi3GetFloat64(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, fmi3Float64 values[],
                          size_t nValues) {
    Lag *lag = instance;
    if (nvr != nValues) return fmi3Error;
    derivative(lag);
    for (size_t i = 0; i < nvr; i++) {
        if (vr[i] >= VR_COUNT || vr[i] == VR_MODE) return fmi3Error;
        values[i] = lag->values[vr[i]];
    }
    return fmi3OK;
}

fmi3Status fmi3SetFloat64(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr,
                          const fmi3Float64 values[], size_t nValues) {
    Lag *lag = instance;
    if (nvr != nValues) return fmi3Error;
    for (size_t i = 0; i < nvr; i++) {
        if (vr[i] == VR_TIME || vr[i] == VR_Y || vr[i] == VR_DER_Y || vr[i] >= VR_MODE) return fmi3Error;
        lag->values[vr[i]] = values[i];
    }
    return fmi3OK;
}

fmi3Status fmi3GetInt64(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, fmi3Int64 values[],
                        size_t nValues) {
    Lag *lag = instance;
    if (nvr != nValues) return fmi3Error;
    for (size_t i = 0; i < nvr; i++) {
        if (vr[i] != VR_MODE) return fmi3Error;
        values[i] = (fmi3Int64)lag->values[VR_MODE];
    }
    return fmi3OK;
}

fmi3Status fmi3SetInt64(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, const fmi3Int64 values[],
                        size_t nValues) {
    Lag *lag = instance;
    if (nvr != nValues) return fmi3Error;
    for (size_t i = 0; i < nvr; i++) {
        if (vr[i] != VR_MODE || values[i] < 1 || values[i] > 2) return fmi3Error;
        lag->values[VR_MODE] = (double)values[i];
    }
    return fmi3OK;
}

fmi3Status fmi3SetTime(fmi3Instance instance, fmi3Float64 time) {
    ((Lag *)instance)->values[VR_TIME] = time;
    return fmi3OK;
}

fmi3Status fmi3SetContinuousStates(fmi3Instance instance, const fmi3Float64 states[], size_t n) {
    if (n != 1) return fmi3Error;
    ((Lag *)instance)->values[VR_Y] = states[0];
    return fmi3OK;
}

fmi3Status fmi3GetContinuousStates(fmi3Instance instance, fmi3Float64 states[], size_t n) {
    if (n != 1) return fmi3Error;
    states[0] = ((Lag *)instance)->values[VR_Y];
    return fmi3OK;
}

fmi3Status fmi3GetContinuousStateDerivatives(fmi3Instance instance, fmi3Float64 derivatives[], size_t n) {
    Lag *lag = instance;
    if (n != 1) return fmi3Error;
    if (check(lag) != fmi3OK) return fmi3Error;
    derivative(lag);
    derivatives[0] = lag->values[VR_DER_Y];
    return fmi3OK;
}

fmi3Status fmi3GetNominalsOfContinuousStates(fmi3Instance instance, fmi3Float64 nominals[], size_t n) {
    (void)instance;
    if (n != 1) return fmi3Error;
    nominals[0] = 1.0;
    return fmi3OK;
}

fmi3Status fmi3GetEventIndicators(fmi3Instance instance, fmi3Float64 indicators[], size_t n) {
    (void)instance; (void)indicators;
    return n == 0 ? fmi3OK : fmi3Error;
}

fmi3Status fmi3GetNumberOfContinuousStates(fmi3Instance instance, size_t *n) {
    (void)instance;
    *n = 1;
    return fmi3OK;
}

fmi3Status fmi3GetNumberOfEventIndicators(fmi3Instance instance, size_t *n) {
    (void)instance;
    *n = 0;
    return fmi3OK;
}

fmi3Status fmi3CompletedIntegratorStep(fmi3Instance instance, fmi3Boolean noSetFMUStatePriorToCurrentPoint,
                                       fmi3Boolean *enterEventMode, fmi3Boolean *terminateSimulation) {
    (void)instance; (void)noSetFMUStatePriorToCurrentPoint;
    *enterEventMode = fmi3False;
    *terminateSimulation = fmi3False;
    return fmi3OK;
}

fmi3Status fmi3DoStep(fmi3Instance instance, fmi3Float64 currentCommunicationPoint,
                      fmi3Float64 communicationStepSize, fmi3Boolean noSetFMUStatePriorToCurrentPoint,
                      fmi3Boolean *eventHandlingNeeded, fmi3Boolean *terminateSimulation, fmi3Boolean *earlyReturn,
                      fmi3Float64 *lastSuccessfulTime) {
    Lag *lag = instance;
    (void)noSetFMUStatePriorToCurrentPoint;
    *eventHandlingNeeded = fmi3False;
    *terminateSimulation = fmi3False;
    *earlyReturn = fmi3False;
    *lastSuccessfulTime = currentCommunicationPoint;
    if (check(lag) != fmi3OK) return fmi3Error;
    double k_u = target(lag);
    lag->values[VR_Y] = k_u + (lag->values[VR_Y] - k_u) * exp(-communicationStepSize / lag->values[VR_TAU]);
    lag->values[VR_TIME] = currentCommunicationPoint + communicationStepSize;
    *lastSuccessfulTime = lag->values[VR_TIME];
    return fmi3OK;
}
