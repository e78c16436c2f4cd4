/* The first-order lag of lag3.c as an FMI 2.0 model-exchange FMU:
 *
 *     tau dy/dt = k u - y,   y(0) = y0,   k = gain (mode normal) or 2 gain (mode doubled);   y_mm = y in mm
 *
 * |u| > 1000 m is refused with an error in the FMU's log.  GUID comes from guid.h, which
 * tests/integration/fmus.py writes beside this file with the modelDescription.xml that names it. */

#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi2Functions.h"
#include "guid.h"

enum { VR_TAU, VR_GAIN, VR_Y0, VR_U, VR_Y, VR_DER_Y, VR_Y_MM, VR_MODE, VR_COUNT };

typedef struct {
    double values[VR_COUNT];
    double time;
    fmi2CallbackFunctions functions;
    fmi2String name;
} Lag;

static void reset(Lag *lag) {
    memset(lag->values, 0, sizeof lag->values);
    lag->values[VR_TAU] = 2.0;
    lag->values[VR_GAIN] = 1.5;
    lag->values[VR_MODE] = 1.0;
    lag->time = 0.0;
}

static void update(Lag *lag) {
    double k_u = lag->values[VR_GAIN] * lag->values[VR_MODE] * lag->values[VR_U];
    lag->values[VR_DER_Y] = (k_u - lag->values[VR_Y]) / lag->values[VR_TAU];
    lag->values[VR_Y_MM] = 1000.0 * lag->values[VR_Y];
}

static fmi2Status check(Lag *lag) {
    if (fabs(lag->values[VR_U]) > 1000.0) {
        lag->functions.logger(lag->functions.componentEnvironment, lag->name, fmi2Error, "logStatusError",
                              "u = %g m is beyond the actuator's range of 1000 m", lag->values[VR_U]);
        return fmi2Error;
    }
    return fmi2OK;
}

const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
const char *fmi2GetVersion(void) { return fmi2Version; }

fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean loggingOn, size_t nCategories,
                               const fmi2String categories[]) {
    (void)c; (void)loggingOn; (void)nCategories; (void)categories;
    return fmi2OK;
}

fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType, fmi2String fmuGUID,
                              fmi2String fmuResourceLocation, const fmi2CallbackFunctions *functions,
                              fmi2Boolean visible, fmi2Boolean loggingOn) {
    (void)fmuResourceLocation; (void)visible; (void)loggingOn;
    if (!functions || !functions->logger) return NULL;
    if (fmuType != fmi2ModelExchange || !fmuGUID || strcmp(fmuGUID, GUID) != 0) {
        functions->logger(functions->componentEnvironment, instanceName, fmi2Error, "logStatusError",
                          "wrong GUID or type: this FMU is %s, for model exchange", GUID);
        return NULL;
    }
    Lag *lag = calloc(1, sizeof(Lag));
    if (!lag) return NULL;
    lag->functions = *functions;
    lag->name = instanceName;
    reset(lag);
    return lag;
}

void fmi2FreeInstance(fmi2Component c) { free(c); }

fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean toleranceDefined, fmi2Real tolerance,
                               fmi2Real startTime, fmi2Boolean stopTimeDefined, fmi2Real stopTime) {
    (void)toleranceDefined; (void)tolerance; (void)stopTimeDefined; (void)stopTime;
    ((Lag *)c)->time = startTime;
    return fmi2OK;
}

fmi2Status fmi2EnterInitializationMode(fmi2Component c) { (void)c; return fmi2OK; }

fmi2Status fmi2ExitInitializationMode(fmi2Component c) {
    Lag *lag = c;
    lag->values[VR_Y] = lag->values[VR_Y0];
    update(lag);
    return fmi2OK;
}

fmi2Status fmi2Terminate(fmi2Component c) { (void)c; return fmi2OK; }
fmi2Status fmi2Reset(fmi2Component c) { reset(c); return fmi2OK; }
fmi2Status fmi2EnterEventMode(fmi2Component c) { (void)c; return fmi2OK; }
fmi2Status fmi2EnterContinuousTimeMode(fmi2Component c) { (void)c; return fmi2OK; }

fmi2Status fmi2NewDiscreteStates(fmi2Component c, fmi2EventInfo *info) {
    (void)c;
    info->newDiscreteStatesNeeded = fmi2False;
    info->terminateSimulation = fmi2False;
    info->nominalsOfContinuousStatesChanged = fmi2False;
    info->valuesOfContinuousStatesChanged = fmi2False;
    info->nextEventTimeDefined = fmi2False;
    info->nextEventTime = 0.0;
    return fmi2OK;
}

fmi2Status fmi2CompletedIntegratorStep(fmi2Component c, fmi2Boolean noSetFMUStatePriorToCurrentPoint,
                                       fmi2Boolean *enterEventMode, fmi2Boolean *terminateSimulation) {
    (void)c; (void)noSetFMUStatePriorToCurrentPoint;
    *enterEventMode = fmi2False;
    *terminateSimulation = fmi2False;
    return fmi2OK;
}

fmi2Status fmi2SetTime(fmi2Component c, fmi2Real time) { ((Lag *)c)->time = time; return fmi2OK; }

fmi2Status fmi2SetContinuousStates(fmi2Component c, const fmi2Real x[], size_t nx) {
    if (nx != 1) return fmi2Error;
    ((Lag *)c)->values[VR_Y] = x[0];
    update(c);
    return fmi2OK;
}

fmi2Status fmi2GetContinuousStates(fmi2Component c, fmi2Real x[], size_t nx) {
    if (nx != 1) return fmi2Error;
    x[0] = ((Lag *)c)->values[VR_Y];
    return fmi2OK;
}

fmi2Status fmi2GetDerivatives(fmi2Component c, fmi2Real derivatives[], size_t nx) {
    Lag *lag = c;
    if (nx != 1 || check(lag) != fmi2OK) return fmi2Error;
    update(lag);
    derivatives[0] = lag->values[VR_DER_Y];
    return fmi2OK;
}

fmi2Status fmi2GetEventIndicators(fmi2Component c, fmi2Real indicators[], size_t ni) {
    (void)c; (void)indicators;
    return ni == 0 ? fmi2OK : fmi2Error;
}

fmi2Status fmi2GetNominalsOfContinuousStates(fmi2Component c, fmi2Real nominals[], size_t nx) {
    (void)c;
    if (nx != 1) return fmi2Error;
    nominals[0] = 1.0;
    return fmi2OK;
}

fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Real value[]) {
    Lag *lag = c;
    update(lag);
    for (size_t i = 0; i < nvr; i++) {
        if (vr[i] >= VR_MODE) return fmi2Error;
        value[i] = lag->values[vr[i]];
    }
    return fmi2OK;
}

fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Real value[]) {
    Lag *lag = c;
    for (size_t i = 0; i < nvr; i++) {
        if (vr[i] > VR_U) return fmi2Error;
        lag->values[vr[i]] = value[i];
    }
    return fmi2OK;
}

fmi2Status fmi2GetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Integer value[]) {
    for (size_t i = 0; i < nvr; i++) {
        if (vr[i] != VR_MODE) return fmi2Error;
        value[i] = (fmi2Integer)((Lag *)c)->values[VR_MODE];
    }
    return fmi2OK;
}

fmi2Status fmi2SetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Integer value[]) {
    for (size_t i = 0; i < nvr; i++) {
        if (vr[i] != VR_MODE || value[i] < 1 || value[i] > 2) return fmi2Error;
        ((Lag *)c)->values[VR_MODE] = value[i];
    }
    return fmi2OK;
}
