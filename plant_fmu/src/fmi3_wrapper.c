/*
 * FMI 3.0 wrapper around a model.h model: co-simulation, and model exchange
 * for a model with continuous states (model_n_states() > 0; no event
 * indicators, no time events).  Scheduled execution, clocks and derivatives
 * are stubs that return fmi3Error, so the library still exports every symbol
 * a generic importer may look up.
 */
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi3Functions.h"
#include "model.h"

typedef struct {
    char *name;
    fmi3InstanceEnvironment env;
    fmi3LogMessageCallback log;
    Mode mode;
    double time;
    char msg[MODEL_MSG_LEN];
    Model *model;
    int model_exchange; /* instantiated by fmi3InstantiateModelExchange */
} Instance;

/* FMU state: everything that evolves, as one flat block (model is POD). */
static fmi3Status fail(Instance *inst, fmi3Status status, const char *fmt, ...) {
    if (inst && inst->log) {
        char buf[2 * MODEL_MSG_LEN];
        va_list ap;
        va_start(ap, fmt);
        vsnprintf(buf, sizeof(buf), fmt, ap);
        va_end(ap);
        inst->log(inst->env, status, "logStatusError", buf);
    }
    return status;
}

#define INST ((Instance *)instance)

/* ---------------------------------------------------------------- lifecycle */

const char *fmi3GetVersion(void) { return fmi3Version; }

fmi3Status fmi3SetDebugLogging(fmi3Instance instance, fmi3Boolean loggingOn, size_t nCategories,
                               const fmi3String categories[]) {
    (void)instance; (void)loggingOn; (void)nCategories; (void)categories;
    return fmi3OK;
}

static Instance *new_instance(fmi3String instanceName, fmi3String instantiationToken,
                              fmi3InstanceEnvironment env, fmi3LogMessageCallback logMessage);

fmi3Instance fmi3InstantiateModelExchange(fmi3String instanceName, fmi3String instantiationToken,
                                          fmi3String resourcePath, fmi3Boolean visible,
                                          fmi3Boolean loggingOn, fmi3InstanceEnvironment env,
                                          fmi3LogMessageCallback logMessage) {
    (void)resourcePath; (void)visible; (void)loggingOn;
    if (model_n_states() == 0) {
        Instance tmp = {0};
        tmp.env = env;
        tmp.log = logMessage;
        fail(&tmp, fmi3Error, "model exchange is not supported");
        return NULL;
    }
    Instance *inst = new_instance(instanceName, instantiationToken, env, logMessage);
    if (inst) inst->model_exchange = 1;
    return inst;
}

fmi3Instance fmi3InstantiateCoSimulation(fmi3String instanceName, fmi3String instantiationToken,
                                         fmi3String resourcePath, fmi3Boolean visible,
                                         fmi3Boolean loggingOn, fmi3Boolean eventModeUsed,
                                         fmi3Boolean earlyReturnAllowed,
                                         const fmi3ValueReference requiredIntermediateVariables[],
                                         size_t nRequiredIntermediateVariables,
                                         fmi3InstanceEnvironment env,
                                         fmi3LogMessageCallback logMessage,
                                         fmi3IntermediateUpdateCallback intermediateUpdate) {
    (void)resourcePath; (void)visible; (void)loggingOn; (void)earlyReturnAllowed;
    (void)requiredIntermediateVariables; (void)nRequiredIntermediateVariables;
    (void)intermediateUpdate;
    if (eventModeUsed) {
        Instance tmp = {0};
        tmp.env = env;
        tmp.log = logMessage;
        fail(&tmp, fmi3Error, "event mode is not supported");
        return NULL;
    }
    return new_instance(instanceName, instantiationToken, env, logMessage);
}

static Instance *new_instance(fmi3String instanceName, fmi3String instantiationToken,
                              fmi3InstanceEnvironment env, fmi3LogMessageCallback logMessage) {
    Instance tmp = {0};
    tmp.env = env;
    tmp.log = logMessage;
    if (instantiationToken && strcmp(instantiationToken, MODEL_TOKEN) != 0) {
        fail(&tmp, fmi3Error, "instantiationToken %s does not match %s", instantiationToken,
             MODEL_TOKEN);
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
    inst->env = env;
    inst->log = logMessage;
    inst->mode = MODE_INSTANTIATED;
    model_defaults(inst->model);
    return inst;
}

fmi3Instance fmi3InstantiateScheduledExecution(fmi3String instanceName,
                                               fmi3String instantiationToken,
                                               fmi3String resourcePath, fmi3Boolean visible,
                                               fmi3Boolean loggingOn,
                                               fmi3InstanceEnvironment env,
                                               fmi3LogMessageCallback logMessage,
                                               fmi3ClockUpdateCallback clockUpdate,
                                               fmi3LockPreemptionCallback lockPreemption,
                                               fmi3UnlockPreemptionCallback unlockPreemption) {
    (void)instanceName; (void)instantiationToken; (void)resourcePath; (void)visible;
    (void)loggingOn; (void)env; (void)logMessage; (void)clockUpdate; (void)lockPreemption;
    (void)unlockPreemption;
    return NULL;
}

void fmi3FreeInstance(fmi3Instance instance) {
    if (!instance) return;
    free(INST->model);
    free(INST->name);
    free(INST);
}

fmi3Status fmi3EnterInitializationMode(fmi3Instance instance, fmi3Boolean toleranceDefined,
                                       fmi3Float64 tolerance, fmi3Float64 startTime,
                                       fmi3Boolean stopTimeDefined, fmi3Float64 stopTime) {
    (void)toleranceDefined; (void)tolerance; (void)stopTimeDefined; (void)stopTime;
    if (INST->mode != MODE_INSTANTIATED)
        return fail(INST, fmi3Error, "fmi3EnterInitializationMode: not in Instantiated mode");
    INST->time = startTime;
    INST->mode = MODE_INITIALIZATION;
    return fmi3OK;
}

fmi3Status fmi3ExitInitializationMode(fmi3Instance instance) {
    if (INST->mode != MODE_INITIALIZATION)
        return fail(INST, fmi3Error, "fmi3ExitInitializationMode: not in Initialization mode");
    int status = model_initialize(INST->model, INST->time, INST->msg);
    if (status > M_WARNING) return fail(INST, (fmi3Status)status, "%s", INST->msg);
    INST->mode = MODE_STEP;
    return fmi3OK;
}

fmi3Status fmi3EnterEventMode(fmi3Instance instance) {
    if (!INST->model_exchange)
        return fail(INST, fmi3Error, "fmi3EnterEventMode: event mode is not supported");
    return INST->mode == MODE_STEP ? fmi3OK
                                   : fail(INST, fmi3Error, "fmi3EnterEventMode: not initialized");
}

fmi3Status fmi3Terminate(fmi3Instance instance) {
    INST->mode = MODE_TERMINATED;
    return fmi3OK;
}

fmi3Status fmi3Reset(fmi3Instance instance) {
    model_defaults(INST->model);
    INST->time = 0.0;
    INST->mode = MODE_INSTANTIATED;
    return fmi3OK;
}

/* ------------------------------------------------------------ get and set */

static int settable(Instance *inst, SetKind kind) {
    switch (kind) {
    case SET_INPUT:
        return inst->mode == MODE_INSTANTIATED || inst->mode == MODE_INITIALIZATION ||
               inst->mode == MODE_STEP;
    case SET_PARAMETER:
        return inst->mode == MODE_INSTANTIATED || inst->mode == MODE_INITIALIZATION;
    case SET_STRUCTURAL:
        return inst->mode == MODE_CONFIGURATION;
    default:
        return 0;
    }
}

fmi3Status fmi3GetFloat64(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr,
                          fmi3Float64 values[], size_t nValues) {
    /* In initialization mode the calculated outputs follow the values set so far, as FMI
     * asks: a master that reads them there (an SSP system's initial transfer) sees them. */
    if (INST->mode == MODE_INITIALIZATION &&
        model_initialize(INST->model, INST->time, INST->msg) > M_WARNING)
        return fail(INST, fmi3Error, "%s", INST->msg);
    size_t k = 0;
    for (size_t i = 0; i < nvr; i++) {
        size_t n;
        SetKind kind;
        if (model_var_type(vr[i], &n, &kind) != VT_FLOAT64)
            return fail(INST, fmi3Error, "fmi3GetFloat64: %u is not a Float64 variable", vr[i]);
        if (k + n > nValues) return fail(INST, fmi3Error, "fmi3GetFloat64: nValues too small");
        memcpy(values + k, model_float64(INST->model, vr[i]), n * sizeof(double));
        k += n;
    }
    return k == nValues ? fmi3OK : fail(INST, fmi3Error, "fmi3GetFloat64: nValues mismatch");
}

fmi3Status fmi3SetFloat64(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr,
                          const fmi3Float64 values[], size_t nValues) {
    size_t k = 0;
    for (size_t i = 0; i < nvr; i++) {
        size_t n;
        SetKind kind;
        if (model_var_type(vr[i], &n, &kind) != VT_FLOAT64)
            return fail(INST, fmi3Error, "fmi3SetFloat64: %u is not a Float64 variable", vr[i]);
        if (!settable(INST, kind))
            return fail(INST, fmi3Error, "fmi3SetFloat64: variable %u is not settable now", vr[i]);
        if (k + n > nValues) return fail(INST, fmi3Error, "fmi3SetFloat64: nValues too small");
        memcpy(model_float64(INST->model, vr[i]), values + k, n * sizeof(double));
        k += n;
    }
    return k == nValues ? fmi3OK : fail(INST, fmi3Error, "fmi3SetFloat64: nValues mismatch");
}

/* Integer variables are stored as int64_t; one getter/setter per FMI type. */
#define INT_ACCESSORS(TYPE, VT)                                                                  \
    fmi3Status fmi3Get##TYPE(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr,   \
                             fmi3##TYPE values[], size_t nValues) {                              \
        size_t k = 0;                                                                            \
        for (size_t i = 0; i < nvr; i++) {                                                       \
            size_t n;                                                                            \
            SetKind kind;                                                                        \
            if (model_var_type(vr[i], &n, &kind) != VT)                                          \
                return fail(INST, fmi3Error, "fmi3Get" #TYPE ": %u has another type", vr[i]);    \
            if (k + n > nValues) return fail(INST, fmi3Error, "fmi3Get" #TYPE ": nValues");      \
            const int64_t *p = model_int(INST->model, vr[i]);                                    \
            for (size_t j = 0; j < n; j++) values[k++] = (fmi3##TYPE)p[j];                       \
        }                                                                                        \
        return k == nValues ? fmi3OK : fail(INST, fmi3Error, "fmi3Get" #TYPE ": nValues");       \
    }                                                                                            \
    fmi3Status fmi3Set##TYPE(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr,   \
                             const fmi3##TYPE values[], size_t nValues) {                        \
        size_t k = 0;                                                                            \
        for (size_t i = 0; i < nvr; i++) {                                                       \
            size_t n;                                                                            \
            SetKind kind;                                                                        \
            if (model_var_type(vr[i], &n, &kind) != VT)                                          \
                return fail(INST, fmi3Error, "fmi3Set" #TYPE ": %u has another type", vr[i]);    \
            if (!settable(INST, kind))                                                           \
                return fail(INST, fmi3Error, "fmi3Set" #TYPE ": %u not settable now", vr[i]);    \
            if (k + n > nValues) return fail(INST, fmi3Error, "fmi3Set" #TYPE ": nValues");      \
            int64_t *p = model_int(INST->model, vr[i]);                                          \
            for (size_t j = 0; j < n; j++) p[j] = (int64_t)values[k++];                          \
        }                                                                                        \
        return k == nValues ? fmi3OK : fail(INST, fmi3Error, "fmi3Set" #TYPE ": nValues");       \
    }

INT_ACCESSORS(Int32, VT_INT32)
INT_ACCESSORS(UInt64, VT_UINT64)

/* Types this model family never uses. */
#define UNSUPPORTED_ACCESSORS(TYPE)                                                              \
    fmi3Status fmi3Get##TYPE(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr,   \
                             fmi3##TYPE values[], size_t nValues) {                              \
        (void)vr; (void)nvr; (void)values; (void)nValues;                                        \
        return fail(INST, fmi3Error, "fmi3Get" #TYPE ": no variables of this type");             \
    }                                                                                            \
    fmi3Status fmi3Set##TYPE(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr,   \
                             const fmi3##TYPE values[], size_t nValues) {                        \
        (void)vr; (void)nvr; (void)values; (void)nValues;                                        \
        return fail(INST, fmi3Error, "fmi3Set" #TYPE ": no variables of this type");             \
    }

UNSUPPORTED_ACCESSORS(Float32)
UNSUPPORTED_ACCESSORS(Int8)
UNSUPPORTED_ACCESSORS(UInt8)
UNSUPPORTED_ACCESSORS(Int16)
UNSUPPORTED_ACCESSORS(UInt16)
UNSUPPORTED_ACCESSORS(UInt32)
UNSUPPORTED_ACCESSORS(Int64)
UNSUPPORTED_ACCESSORS(Boolean)
UNSUPPORTED_ACCESSORS(String)

fmi3Status fmi3GetBinary(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr,
                         size_t valueSizes[], fmi3Binary values[], size_t nValues) {
    (void)vr; (void)nvr; (void)valueSizes; (void)values; (void)nValues;
    return fail(INST, fmi3Error, "fmi3GetBinary: no variables of this type");
}

fmi3Status fmi3SetBinary(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr,
                         const size_t valueSizes[], const fmi3Binary values[], size_t nValues) {
    (void)vr; (void)nvr; (void)valueSizes; (void)values; (void)nValues;
    return fail(INST, fmi3Error, "fmi3SetBinary: no variables of this type");
}

fmi3Status fmi3GetClock(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr,
                        fmi3Clock values[]) {
    (void)vr; (void)nvr; (void)values;
    return fail(INST, fmi3Error, "fmi3GetClock: no clocks");
}

fmi3Status fmi3SetClock(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr,
                        const fmi3Clock values[]) {
    (void)vr; (void)nvr; (void)values;
    return fail(INST, fmi3Error, "fmi3SetClock: no clocks");
}

/* ------------------------------------------------------------- FMU state */

fmi3Status fmi3GetFMUState(fmi3Instance instance, fmi3FMUState *state) {
    Snapshot *s = snapshot_save(*state, INST->mode, INST->time, INST->model);
    if (!s) return fail(INST, fmi3Error, "fmi3GetFMUState: out of memory");
    *state = s;
    return fmi3OK;
}

fmi3Status fmi3SetFMUState(fmi3Instance instance, fmi3FMUState state) {
    if (!snapshot_restore(state, &INST->mode, &INST->time, INST->model))
        return fail(INST, fmi3Error, "fmi3SetFMUState: bad state");
    return fmi3OK;
}

fmi3Status fmi3FreeFMUState(fmi3Instance instance, fmi3FMUState *state) {
    (void)instance;
    if (state) {
        free(*state);
        *state = NULL;
    }
    return fmi3OK;
}

fmi3Status fmi3SerializedFMUStateSize(fmi3Instance instance, fmi3FMUState state, size_t *size) {
    (void)instance; (void)state;
    *size = snapshot_bytes();
    return fmi3OK;
}

fmi3Status fmi3SerializeFMUState(fmi3Instance instance, fmi3FMUState state, fmi3Byte bytes[],
                                 size_t size) {
    if (size != snapshot_bytes()) return fail(INST, fmi3Error, "fmi3SerializeFMUState: wrong size");
    memcpy(bytes, state, size);
    return fmi3OK;
}

fmi3Status fmi3DeserializeFMUState(fmi3Instance instance, const fmi3Byte bytes[], size_t size,
                                   fmi3FMUState *state) {
    if (size != snapshot_bytes()) return fail(INST, fmi3Error, "fmi3DeserializeFMUState: wrong size");
    Snapshot *s = snapshot_copy(bytes);
    if (!s) return fail(INST, fmi3Error, "fmi3DeserializeFMUState: out of memory");
    if (*state) free(*state);
    *state = s;
    return fmi3OK;
}

/* ----------------------------------------------------- configuration mode */

fmi3Status fmi3EnterConfigurationMode(fmi3Instance instance) {
    if (INST->mode != MODE_INSTANTIATED)
        return fail(INST, fmi3Error, "fmi3EnterConfigurationMode: not in Instantiated mode");
    INST->mode = MODE_CONFIGURATION;
    return fmi3OK;
}

fmi3Status fmi3ExitConfigurationMode(fmi3Instance instance) {
    if (INST->mode != MODE_CONFIGURATION)
        return fail(INST, fmi3Error, "fmi3ExitConfigurationMode: not in Configuration mode");
    INST->mode = MODE_INSTANTIATED;
    return fmi3OK;
}

/* ------------------------------------------------------------ simulation */

fmi3Status fmi3DoStep(fmi3Instance instance, fmi3Float64 currentCommunicationPoint,
                      fmi3Float64 communicationStepSize,
                      fmi3Boolean noSetFMUStatePriorToCurrentPoint,
                      fmi3Boolean *eventHandlingNeeded, fmi3Boolean *terminateSimulation,
                      fmi3Boolean *earlyReturn, fmi3Float64 *lastSuccessfulTime) {
    (void)noSetFMUStatePriorToCurrentPoint;
    *eventHandlingNeeded = fmi3False;
    *terminateSimulation = fmi3False;
    *earlyReturn = fmi3False;
    *lastSuccessfulTime = INST->time;
    if (INST->mode != MODE_STEP) return fail(INST, fmi3Error, "fmi3DoStep: not in Step mode");
    int status = model_do_step(INST->model, currentCommunicationPoint, communicationStepSize,
                               INST->msg);
    if (status > M_WARNING) return fail(INST, (fmi3Status)status, "%s", INST->msg);
    INST->time = currentCommunicationPoint + communicationStepSize;
    *lastSuccessfulTime = INST->time;
    return fmi3OK;
}

fmi3Status fmi3EnterStepMode(fmi3Instance instance) {
    return fail(INST, fmi3Error, "fmi3EnterStepMode: event mode is not supported");
}

/* --------------------------------------------- unsupported (ME, SE, clocks) */

#define NOT_SUPPORTED(NAME) return fail(INST, fmi3Error, NAME ": not supported")

fmi3Status fmi3GetNumberOfVariableDependencies(fmi3Instance instance, fmi3ValueReference vr,
                                               size_t *n) {
    (void)vr; (void)n;
    NOT_SUPPORTED("fmi3GetNumberOfVariableDependencies");
}

fmi3Status fmi3GetVariableDependencies(fmi3Instance instance, fmi3ValueReference dependent,
                                       size_t elementIndicesOfDependent[],
                                       fmi3ValueReference independents[],
                                       size_t elementIndicesOfIndependents[],
                                       fmi3DependencyKind dependencyKinds[], size_t n) {
    (void)dependent; (void)elementIndicesOfDependent; (void)independents;
    (void)elementIndicesOfIndependents; (void)dependencyKinds; (void)n;
    NOT_SUPPORTED("fmi3GetVariableDependencies");
}

fmi3Status fmi3GetDirectionalDerivative(fmi3Instance instance, const fmi3ValueReference u[],
                                        size_t nu, const fmi3ValueReference k[], size_t nk,
                                        const fmi3Float64 s[], size_t ns, fmi3Float64 sens[],
                                        size_t nsens) {
    (void)u; (void)nu; (void)k; (void)nk; (void)s; (void)ns; (void)sens; (void)nsens;
    NOT_SUPPORTED("fmi3GetDirectionalDerivative");
}

fmi3Status fmi3GetAdjointDerivative(fmi3Instance instance, const fmi3ValueReference u[],
                                    size_t nu, const fmi3ValueReference k[], size_t nk,
                                    const fmi3Float64 s[], size_t ns, fmi3Float64 sens[],
                                    size_t nsens) {
    (void)u; (void)nu; (void)k; (void)nk; (void)s; (void)ns; (void)sens; (void)nsens;
    NOT_SUPPORTED("fmi3GetAdjointDerivative");
}

fmi3Status fmi3GetIntervalDecimal(fmi3Instance instance, const fmi3ValueReference vr[],
                                  size_t nvr, fmi3Float64 intervals[],
                                  fmi3IntervalQualifier qualifiers[]) {
    (void)vr; (void)nvr; (void)intervals; (void)qualifiers;
    NOT_SUPPORTED("fmi3GetIntervalDecimal");
}

fmi3Status fmi3GetIntervalFraction(fmi3Instance instance, const fmi3ValueReference vr[],
                                   size_t nvr, fmi3UInt64 counters[], fmi3UInt64 resolutions[],
                                   fmi3IntervalQualifier qualifiers[]) {
    (void)vr; (void)nvr; (void)counters; (void)resolutions; (void)qualifiers;
    NOT_SUPPORTED("fmi3GetIntervalFraction");
}

fmi3Status fmi3GetShiftDecimal(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr,
                               fmi3Float64 shifts[]) {
    (void)vr; (void)nvr; (void)shifts;
    NOT_SUPPORTED("fmi3GetShiftDecimal");
}

fmi3Status fmi3GetShiftFraction(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr,
                                fmi3UInt64 counters[], fmi3UInt64 resolutions[]) {
    (void)vr; (void)nvr; (void)counters; (void)resolutions;
    NOT_SUPPORTED("fmi3GetShiftFraction");
}

fmi3Status fmi3SetIntervalDecimal(fmi3Instance instance, const fmi3ValueReference vr[],
                                  size_t nvr, const fmi3Float64 intervals[]) {
    (void)vr; (void)nvr; (void)intervals;
    NOT_SUPPORTED("fmi3SetIntervalDecimal");
}

fmi3Status fmi3SetIntervalFraction(fmi3Instance instance, const fmi3ValueReference vr[],
                                   size_t nvr, const fmi3UInt64 counters[],
                                   const fmi3UInt64 resolutions[]) {
    (void)vr; (void)nvr; (void)counters; (void)resolutions;
    NOT_SUPPORTED("fmi3SetIntervalFraction");
}

fmi3Status fmi3SetShiftDecimal(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr,
                               const fmi3Float64 shifts[]) {
    (void)vr; (void)nvr; (void)shifts;
    NOT_SUPPORTED("fmi3SetShiftDecimal");
}

fmi3Status fmi3SetShiftFraction(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr,
                                const fmi3UInt64 counters[], const fmi3UInt64 resolutions[]) {
    (void)vr; (void)nvr; (void)counters; (void)resolutions;
    NOT_SUPPORTED("fmi3SetShiftFraction");
}

fmi3Status fmi3EvaluateDiscreteStates(fmi3Instance instance) {
    NOT_SUPPORTED("fmi3EvaluateDiscreteStates");
}

/* --------------------------------------------------------- model exchange */

static fmi3Status me_ready(Instance *inst, const char *name, size_t n, size_t expected) {
    if (!inst->model_exchange) return fail(inst, fmi3Error, "%s: not a model-exchange instance", name);
    if (inst->mode != MODE_STEP) return fail(inst, fmi3Error, "%s: not after initialization", name);
    if (n != expected) return fail(inst, fmi3Error, "%s: %zu given, %zu expected", name, n, expected);
    return fmi3OK;
}

fmi3Status fmi3UpdateDiscreteStates(fmi3Instance instance, fmi3Boolean *discreteStatesNeedUpdate,
                                    fmi3Boolean *terminateSimulation,
                                    fmi3Boolean *nominalsOfContinuousStatesChanged,
                                    fmi3Boolean *valuesOfContinuousStatesChanged,
                                    fmi3Boolean *nextEventTimeDefined,
                                    fmi3Float64 *nextEventTime) {
    *discreteStatesNeedUpdate = fmi3False;
    *terminateSimulation = fmi3False;
    *nominalsOfContinuousStatesChanged = fmi3False;
    *valuesOfContinuousStatesChanged = fmi3False;
    *nextEventTimeDefined = fmi3False;
    *nextEventTime = 0.0;
    return me_ready(INST, "fmi3UpdateDiscreteStates", 0, 0);
}

fmi3Status fmi3EnterContinuousTimeMode(fmi3Instance instance) {
    return me_ready(INST, "fmi3EnterContinuousTimeMode", 0, 0);
}

fmi3Status fmi3CompletedIntegratorStep(fmi3Instance instance,
                                       fmi3Boolean noSetFMUStatePriorToCurrentPoint,
                                       fmi3Boolean *enterEventMode,
                                       fmi3Boolean *terminateSimulation) {
    (void)noSetFMUStatePriorToCurrentPoint;
    *enterEventMode = fmi3False;
    *terminateSimulation = fmi3False;
    return me_ready(INST, "fmi3CompletedIntegratorStep", 0, 0);
}

fmi3Status fmi3SetTime(fmi3Instance instance, fmi3Float64 time) {
    fmi3Status status = me_ready(INST, "fmi3SetTime", 0, 0);
    if (status == fmi3OK) {
        INST->time = time;
        model_set_time(INST->model, time);
    }
    return status;
}

fmi3Status fmi3SetContinuousStates(fmi3Instance instance, const fmi3Float64 x[], size_t nx) {
    fmi3Status status = me_ready(INST, "fmi3SetContinuousStates", nx, model_n_states());
    if (status == fmi3OK) model_set_states(INST->model, x);
    return status;
}

fmi3Status fmi3GetContinuousStateDerivatives(fmi3Instance instance, fmi3Float64 d[], size_t n) {
    fmi3Status status = me_ready(INST, "fmi3GetContinuousStateDerivatives", n, model_n_states());
    if (status == fmi3OK) model_derivatives(INST->model, d);
    return status;
}

fmi3Status fmi3GetEventIndicators(fmi3Instance instance, fmi3Float64 e[], size_t n) {
    (void)e;
    return me_ready(INST, "fmi3GetEventIndicators", n, 0);
}

fmi3Status fmi3GetContinuousStates(fmi3Instance instance, fmi3Float64 x[], size_t nx) {
    fmi3Status status = me_ready(INST, "fmi3GetContinuousStates", nx, model_n_states());
    if (status == fmi3OK) model_get_states(INST->model, x);
    return status;
}

fmi3Status fmi3GetNominalsOfContinuousStates(fmi3Instance instance, fmi3Float64 x[], size_t nx) {
    fmi3Status status = me_ready(INST, "fmi3GetNominalsOfContinuousStates", nx, model_n_states());
    for (size_t i = 0; status == fmi3OK && i < nx; i++) x[i] = 1.0;
    return status;
}

fmi3Status fmi3GetNumberOfEventIndicators(fmi3Instance instance, size_t *n) {
    *n = 0;
    return me_ready(INST, "fmi3GetNumberOfEventIndicators", 0, 0);
}

fmi3Status fmi3GetNumberOfContinuousStates(fmi3Instance instance, size_t *n) {
    *n = model_n_states();
    return INST->model_exchange ? fmi3OK
        : fail(INST, fmi3Error, "fmi3GetNumberOfContinuousStates: not a model-exchange instance");
}

fmi3Status fmi3GetOutputDerivatives(fmi3Instance instance, const fmi3ValueReference vr[],
                                    size_t nvr, const fmi3Int32 order[], fmi3Float64 values[],
                                    size_t nValues) {
    (void)vr; (void)nvr; (void)order; (void)values; (void)nValues;
    NOT_SUPPORTED("fmi3GetOutputDerivatives");
}

fmi3Status fmi3ActivateModelPartition(fmi3Instance instance, fmi3ValueReference clockReference,
                                      fmi3Float64 activationTime) {
    (void)clockReference; (void)activationTime;
    NOT_SUPPORTED("fmi3ActivateModelPartition");
}
