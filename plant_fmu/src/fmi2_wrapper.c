/*
 * FMI 2.0 wrapper around a model.h model (scalar variables only; FMI 2.0 has
 * no arrays or structural parameters): co-simulation, and model exchange for
 * a model with continuous states (model_n_states() > 0).  The model has no
 * event indicators and no time events, so event mode changes nothing.
 */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi2Functions.h"
#include "model.h"

typedef struct {
    char *name;
    fmi2CallbackFunctions cb;
    Mode mode;
    double time;
    char msg[MODEL_MSG_LEN];
    Model *model;
} Instance;

#define INST ((Instance *)c)

static fmi2Status fail(Instance *inst, fmi2Status status, const char *msg) {
    if (inst && inst->cb.logger)
        inst->cb.logger(inst->cb.componentEnvironment, inst->name, status, "logStatusError", "%s",
                        msg);
    return status;
}

const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
const char *fmi2GetVersion(void) { return fmi2Version; }

fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean loggingOn, size_t n,
                               const fmi2String categories[]) {
    (void)c; (void)loggingOn; (void)n; (void)categories;
    return fmi2OK;
}

fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType, fmi2String guid,
                              fmi2String resourceLocation,
                              const fmi2CallbackFunctions *functions, fmi2Boolean visible,
                              fmi2Boolean loggingOn) {
    (void)resourceLocation; (void)visible; (void)loggingOn;
    Instance tmp = {0};
    tmp.name = (char *)instanceName;
    if (functions) tmp.cb = *functions;
    if (fmuType != fmi2CoSimulation && !(fmuType == fmi2ModelExchange && model_n_states() > 0)) {
        fail(&tmp, fmi2Error, "only co-simulation is supported");
        return NULL;
    }
    if (guid && strcmp(guid, MODEL_TOKEN) != 0) {
        fail(&tmp, fmi2Error, "GUID does not match the model");
        return NULL;
    }
    Instance *inst = calloc(1, sizeof(Instance));
    if (!inst) return NULL;
    inst->model = calloc(1, model_size());
    inst->name = strdup(instanceName ? instanceName : "");
    if (!inst->model || !inst->name) {
        free(inst->model);
        free(inst->name);
        free(inst);
        return NULL;
    }
    inst->cb = tmp.cb;
    inst->mode = MODE_INSTANTIATED;
    model_defaults(inst->model);
    return inst;
}

void fmi2FreeInstance(fmi2Component c) {
    if (!c) return;
    free(INST->model);
    free(INST->name);
    free(INST);
}

fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean toleranceDefined,
                               fmi2Real tolerance, fmi2Real startTime,
                               fmi2Boolean stopTimeDefined, fmi2Real stopTime) {
    (void)toleranceDefined; (void)tolerance; (void)stopTimeDefined; (void)stopTime;
    if (INST->mode != MODE_INSTANTIATED)
        return fail(INST, fmi2Error, "fmi2SetupExperiment: not in Instantiated mode");
    INST->time = startTime;
    return fmi2OK;
}

fmi2Status fmi2EnterInitializationMode(fmi2Component c) {
    if (INST->mode != MODE_INSTANTIATED)
        return fail(INST, fmi2Error, "fmi2EnterInitializationMode: not in Instantiated mode");
    INST->mode = MODE_INITIALIZATION;
    return fmi2OK;
}

fmi2Status fmi2ExitInitializationMode(fmi2Component c) {
    if (INST->mode != MODE_INITIALIZATION)
        return fail(INST, fmi2Error, "fmi2ExitInitializationMode: not in Initialization mode");
    int status = model_initialize(INST->model, INST->time, INST->msg);
    if (status > M_WARNING) return fail(INST, (fmi2Status)status, INST->msg);
    INST->mode = MODE_STEP;
    return fmi2OK;
}

fmi2Status fmi2Terminate(fmi2Component c) {
    INST->mode = MODE_TERMINATED;
    return fmi2OK;
}

fmi2Status fmi2Reset(fmi2Component c) {
    model_defaults(INST->model);
    INST->time = 0.0;
    INST->mode = MODE_INSTANTIATED;
    return fmi2OK;
}

/* ------------------------------------------------------------ get and set */

static int settable(Instance *inst, SetKind kind) {
    switch (kind) {
    case SET_INPUT:
        return inst->mode == MODE_INSTANTIATED || inst->mode == MODE_INITIALIZATION ||
               inst->mode == MODE_STEP;
    case SET_PARAMETER:
        return inst->mode == MODE_INSTANTIATED || inst->mode == MODE_INITIALIZATION;
    default:
        return 0;
    }
}

fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                       fmi2Real value[]) {
    /* In initialization mode the calculated outputs follow the values set so far, as FMI
     * asks: a master that reads them there (an SSP system's initial transfer) sees them. */
    if (INST->mode == MODE_INITIALIZATION &&
        model_initialize(INST->model, INST->time, INST->msg) > M_WARNING)
        return fail(INST, fmi2Error, INST->msg);
    for (size_t i = 0; i < nvr; i++) {
        size_t n;
        SetKind kind;
        if (model_var_type(vr[i], &n, &kind) != VT_FLOAT64 || n != 1)
            return fail(INST, fmi2Error, "fmi2GetReal: not a scalar Real variable");
        value[i] = *model_float64(INST->model, vr[i]);
    }
    return fmi2OK;
}

fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                       const fmi2Real value[]) {
    for (size_t i = 0; i < nvr; i++) {
        size_t n;
        SetKind kind;
        if (model_var_type(vr[i], &n, &kind) != VT_FLOAT64 || n != 1)
            return fail(INST, fmi2Error, "fmi2SetReal: not a scalar Real variable");
        if (!settable(INST, kind))
            return fail(INST, fmi2Error, "fmi2SetReal: variable is not settable now");
        *model_float64(INST->model, vr[i]) = value[i];
    }
    return fmi2OK;
}

fmi2Status fmi2GetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                          fmi2Integer value[]) {
    for (size_t i = 0; i < nvr; i++) {
        size_t n;
        SetKind kind;
        if (model_var_type(vr[i], &n, &kind) != VT_INT32 || n != 1)
            return fail(INST, fmi2Error, "fmi2GetInteger: not a scalar Integer variable");
        value[i] = (fmi2Integer)*model_int(INST->model, vr[i]);
    }
    return fmi2OK;
}

fmi2Status fmi2SetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                          const fmi2Integer value[]) {
    for (size_t i = 0; i < nvr; i++) {
        size_t n;
        SetKind kind;
        if (model_var_type(vr[i], &n, &kind) != VT_INT32 || n != 1)
            return fail(INST, fmi2Error, "fmi2SetInteger: not a scalar Integer variable");
        if (!settable(INST, kind))
            return fail(INST, fmi2Error, "fmi2SetInteger: variable is not settable now");
        *model_int(INST->model, vr[i]) = value[i];
    }
    return fmi2OK;
}

fmi2Status fmi2GetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                          fmi2Boolean value[]) {
    (void)vr; (void)value;
    return nvr ? fail(INST, fmi2Error, "fmi2GetBoolean: no Boolean variables") : fmi2OK;
}

fmi2Status fmi2SetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                          const fmi2Boolean value[]) {
    (void)vr; (void)value;
    return nvr ? fail(INST, fmi2Error, "fmi2SetBoolean: no Boolean variables") : fmi2OK;
}

fmi2Status fmi2GetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                         fmi2String value[]) {
    (void)vr; (void)value;
    return nvr ? fail(INST, fmi2Error, "fmi2GetString: no String variables") : fmi2OK;
}

fmi2Status fmi2SetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                         const fmi2String value[]) {
    (void)vr; (void)value;
    return nvr ? fail(INST, fmi2Error, "fmi2SetString: no String variables") : fmi2OK;
}

/* ------------------------------------------------------------- FMU state */

fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *state) {
    Snapshot *s = snapshot_save(*state, INST->mode, INST->time, INST->model);
    if (!s) return fail(INST, fmi2Error, "fmi2GetFMUstate: out of memory");
    *state = s;
    return fmi2OK;
}

fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate state) {
    if (!snapshot_restore(state, &INST->mode, &INST->time, INST->model))
        return fail(INST, fmi2Error, "fmi2SetFMUstate: bad state");
    return fmi2OK;
}

fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *state) {
    (void)c;
    if (state) {
        free(*state);
        *state = NULL;
    }
    return fmi2OK;
}

fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate state, size_t *size) {
    (void)c; (void)state;
    *size = snapshot_bytes();
    return fmi2OK;
}

fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate state, fmi2Byte bytes[],
                                 size_t size) {
    if (size != snapshot_bytes()) return fail(INST, fmi2Error, "fmi2SerializeFMUstate: wrong size");
    memcpy(bytes, state, size);
    return fmi2OK;
}

fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte bytes[], size_t size,
                                   fmi2FMUstate *state) {
    if (size != snapshot_bytes()) return fail(INST, fmi2Error, "fmi2DeSerializeFMUstate: wrong size");
    Snapshot *s = snapshot_copy(bytes);
    if (!s) return fail(INST, fmi2Error, "fmi2DeSerializeFMUstate: out of memory");
    if (*state) free(*state);
    *state = s;
    return fmi2OK;
}

fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference u[], size_t nu,
                                        const fmi2ValueReference z[], size_t nz,
                                        const fmi2Real dv[], fmi2Real dz[]) {
    (void)u; (void)nu; (void)z; (void)nz; (void)dv; (void)dz;
    return fail(INST, fmi2Error, "fmi2GetDirectionalDerivative: not supported");
}

/* ------------------------------------------------------------ simulation */

fmi2Status fmi2DoStep(fmi2Component c, fmi2Real currentCommunicationPoint,
                      fmi2Real communicationStepSize, fmi2Boolean noSetFMUStatePriorToCurrentPoint) {
    (void)noSetFMUStatePriorToCurrentPoint;
    if (INST->mode != MODE_STEP) return fail(INST, fmi2Error, "fmi2DoStep: not in step mode");
    int status = model_do_step(INST->model, currentCommunicationPoint, communicationStepSize,
                               INST->msg);
    if (status > M_WARNING) return fail(INST, (fmi2Status)status, INST->msg);
    INST->time = currentCommunicationPoint + communicationStepSize;
    return fmi2OK;
}

fmi2Status fmi2CancelStep(fmi2Component c) {
    return fail(INST, fmi2Error, "fmi2CancelStep: asynchronous steps are not supported");
}

fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[],
                                       size_t nvr, const fmi2Integer order[],
                                       const fmi2Real value[]) {
    (void)vr; (void)nvr; (void)order; (void)value;
    return fail(INST, fmi2Error, "fmi2SetRealInputDerivatives: not supported");
}

fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[],
                                        size_t nvr, const fmi2Integer order[], fmi2Real value[]) {
    (void)vr; (void)nvr; (void)order; (void)value;
    return fail(INST, fmi2Error, "fmi2GetRealOutputDerivatives: not supported");
}

fmi2Status fmi2GetStatus(fmi2Component c, const fmi2StatusKind s, fmi2Status *value) {
    (void)s; (void)value;
    return fail(INST, fmi2Discard, "fmi2GetStatus: not supported");
}

fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind s, fmi2Real *value) {
    if (s == fmi2LastSuccessfulTime) {
        *value = INST->time;
        return fmi2OK;
    }
    return fail(INST, fmi2Discard, "fmi2GetRealStatus: not supported");
}

fmi2Status fmi2GetIntegerStatus(fmi2Component c, const fmi2StatusKind s, fmi2Integer *value) {
    (void)s; (void)value;
    return fail(INST, fmi2Discard, "fmi2GetIntegerStatus: not supported");
}

fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind s, fmi2Boolean *value) {
    (void)s; (void)value;
    return fail(INST, fmi2Discard, "fmi2GetBooleanStatus: not supported");
}

fmi2Status fmi2GetStringStatus(fmi2Component c, const fmi2StatusKind s, fmi2String *value) {
    (void)s; (void)value;
    return fail(INST, fmi2Discard, "fmi2GetStringStatus: not supported");
}

/* ----------------------------------------------------------- model exchange */

static fmi2Status me_ready(Instance *inst, const char *name, size_t n, size_t expected) {
    const char *why = model_n_states() == 0      ? "model exchange is not supported"
                      : inst->mode != MODE_STEP ? "not after initialization"
                      : n != expected           ? "wrong number of states or event indicators"
                                                : NULL;
    if (!why) return fmi2OK;
    snprintf(inst->msg, MODEL_MSG_LEN, "%s: %s", name, why);
    return fail(inst, fmi2Error, inst->msg);
}

fmi2Status fmi2EnterEventMode(fmi2Component c) {
    return me_ready(INST, "fmi2EnterEventMode", 0, 0);
}

fmi2Status fmi2NewDiscreteStates(fmi2Component c, fmi2EventInfo *info) {
    fmi2Status status = me_ready(INST, "fmi2NewDiscreteStates", 0, 0);
    info->newDiscreteStatesNeeded = fmi2False;
    info->terminateSimulation = fmi2False;
    info->nominalsOfContinuousStatesChanged = fmi2False;
    info->valuesOfContinuousStatesChanged = fmi2False;
    info->nextEventTimeDefined = fmi2False;
    info->nextEventTime = 0.0;
    return status;
}

fmi2Status fmi2EnterContinuousTimeMode(fmi2Component c) {
    return me_ready(INST, "fmi2EnterContinuousTimeMode", 0, 0);
}

fmi2Status fmi2CompletedIntegratorStep(fmi2Component c, fmi2Boolean noSetFMUStatePrior,
                                       fmi2Boolean *enterEventMode,
                                       fmi2Boolean *terminateSimulation) {
    (void)noSetFMUStatePrior;
    *enterEventMode = fmi2False;
    *terminateSimulation = fmi2False;
    return me_ready(INST, "fmi2CompletedIntegratorStep", 0, 0);
}

fmi2Status fmi2SetTime(fmi2Component c, fmi2Real time) {
    if (model_n_states() == 0) return fail(INST, fmi2Error, "model exchange is not supported");
    INST->time = time;
    model_set_time(INST->model, time);
    return fmi2OK;
}

fmi2Status fmi2SetContinuousStates(fmi2Component c, const fmi2Real x[], size_t nx) {
    fmi2Status status = me_ready(INST, "fmi2SetContinuousStates", nx, model_n_states());
    if (status == fmi2OK) model_set_states(INST->model, x);
    return status;
}

fmi2Status fmi2GetDerivatives(fmi2Component c, fmi2Real d[], size_t nx) {
    fmi2Status status = me_ready(INST, "fmi2GetDerivatives", nx, model_n_states());
    if (status == fmi2OK) model_derivatives(INST->model, d);
    return status;
}

fmi2Status fmi2GetEventIndicators(fmi2Component c, fmi2Real e[], size_t ni) {
    (void)e;
    return me_ready(INST, "fmi2GetEventIndicators", ni, 0);
}

fmi2Status fmi2GetContinuousStates(fmi2Component c, fmi2Real x[], size_t nx) {
    fmi2Status status = me_ready(INST, "fmi2GetContinuousStates", nx, model_n_states());
    if (status == fmi2OK) model_get_states(INST->model, x);
    return status;
}

fmi2Status fmi2GetNominalsOfContinuousStates(fmi2Component c, fmi2Real x[], size_t nx) {
    fmi2Status status = me_ready(INST, "fmi2GetNominalsOfContinuousStates", nx, model_n_states());
    for (size_t i = 0; status == fmi2OK && i < nx; i++) x[i] = 1.0;
    return status;
}
