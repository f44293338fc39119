/*
 * fmi3.c: the FMI 3.0 API of a racfmu native FMU, over fmu_common.c (the same model code and
 * semantics as fmi2.c): co-simulation without event mode, clocks or intermediate updates,
 * and Model Exchange for a model that defines MODEL_ME (the plant). Compiled with one model
 * file; exports the fmi3 functions (no prefix). The functions of what an FMU does not
 * support exist and return fmi3Error, naming why.
 */
#include "fmu_common.h"

#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi3Functions.h"

typedef struct {
    fmi3InstanceEnvironment env;
    fmi3LogMessageCallback log;
} Front;

static void sink(void *front, int status, const char *category, const char *message)
{
    Front *f = (Front *)front;
    if (f->log != NULL) f->log(f->env, (fmi3Status)status, category, message);
}

static Instance *as_instance(fmi3Instance i)
{
    Instance *s = (Instance *)i;
    return (s != NULL && s->magic == INSTANCE_MAGIC) ? s : NULL;
}

#define ENTER(inst, call, mask)      \
    Instance *c = as_instance(inst); \
    if (c == NULL) return fmi3Error; \
    if (!fmu_allowed(c, call, mask)) return fmi3Error;

#define UNSUPPORTED(inst, call, why) \
    ENTER(inst, call, M_ANY)         \
    return (fmi3Status)fmu_error(c, "%s: %s", call, why);

const char *fmi3GetVersion(void) { return fmi3Version; }

fmi3Instance fmi3InstantiateCoSimulation(fmi3String name, fmi3String token, fmi3String resourcePath,
                                         fmi3Boolean visible, fmi3Boolean loggingOn,
                                         fmi3Boolean eventModeUsed, fmi3Boolean earlyReturnAllowed,
                                         const fmi3ValueReference requiredIntermediateVariables[],
                                         size_t nRequiredIntermediateVariables,
                                         fmi3InstanceEnvironment env,
                                         fmi3LogMessageCallback logMessage,
                                         fmi3IntermediateUpdateCallback intermediateUpdate)
{
    (void)resourcePath, (void)visible, (void)earlyReturnAllowed;
    (void)requiredIntermediateVariables, (void)intermediateUpdate;
    Front tmp = {env, logMessage};
    char msg[320];
    msg[0] = '\0';
    if (name == NULL || name[0] == '\0')
        snprintf(msg, sizeof msg,
                 "fmi3InstantiateCoSimulation: instanceName: expected a "
                 "non-empty string");
    else if (token == NULL || strcmp(token, MODEL_GUID) != 0)
        snprintf(msg, sizeof msg,
                 "fmi3InstantiateCoSimulation: instantiationToken: expected "
                 "%s, got %.64s",
                 MODEL_GUID, token ? token : "NULL");
    else if (eventModeUsed)
        snprintf(msg, sizeof msg,
                 "fmi3InstantiateCoSimulation: eventModeUsed: expected false "
                 "(%s has no event mode), got true",
                 MODEL_NAME);
    else if (nRequiredIntermediateVariables > 0)
        snprintf(msg, sizeof msg,
                 "fmi3InstantiateCoSimulation: requiredIntermediateVariables: "
                 "expected none (providesIntermediateUpdate is false), got %lu",
                 (unsigned long)nRequiredIntermediateVariables);
    if (msg[0]) {
        sink(&tmp, fmi3Error, "logStatusError", msg);
        return NULL;
    }
    Front *f = (Front *)malloc(sizeof *f);
    if (f == NULL) return NULL;
    *f = tmp;
    Instance *c = fmu_new(name, 3, 0, sink, f, loggingOn);
    if (c == NULL) free(f);
    return c;
}

fmi3Instance fmi3InstantiateModelExchange(fmi3String name, fmi3String token,
                                          fmi3String resourcePath, fmi3Boolean visible,
                                          fmi3Boolean loggingOn, fmi3InstanceEnvironment env,
                                          fmi3LogMessageCallback logMessage)
{
    (void)resourcePath, (void)visible;
#ifdef MODEL_ME
    Front tmp = {env, logMessage};
    char msg[320];
    msg[0] = '\0';
    if (name == NULL || name[0] == '\0')
        snprintf(msg, sizeof msg,
                 "fmi3InstantiateModelExchange: instanceName: expected a non-empty string");
    else if (token == NULL || strcmp(token, MODEL_GUID) != 0)
        snprintf(msg, sizeof msg,
                 "fmi3InstantiateModelExchange: instantiationToken: expected %s, got %.64s",
                 MODEL_GUID, token ? token : "NULL");
    if (msg[0]) {
        sink(&tmp, fmi3Error, "logStatusError", msg);
        return NULL;
    }
    Front *f = (Front *)malloc(sizeof *f);
    if (f == NULL) return NULL;
    *f = tmp;
    Instance *c = fmu_new(name, 3, 1, sink, f, loggingOn);
    if (c == NULL) free(f);
    return c;
#else
    (void)name, (void)token, (void)loggingOn;
    if (logMessage != NULL)
        logMessage(env, fmi3Error, "logStatusError",
                   "fmi3InstantiateModelExchange: " MODEL_NAME " supports co-simulation only");
    return NULL;
#endif
}

fmi3Instance fmi3InstantiateScheduledExecution(fmi3String name, fmi3String token,
                                               fmi3String resourcePath, fmi3Boolean visible,
                                               fmi3Boolean loggingOn, fmi3InstanceEnvironment env,
                                               fmi3LogMessageCallback logMessage,
                                               fmi3ClockUpdateCallback clockUpdate,
                                               fmi3LockPreemptionCallback lock,
                                               fmi3UnlockPreemptionCallback unlock)
{
    (void)name, (void)token, (void)resourcePath, (void)visible, (void)loggingOn;
    (void)clockUpdate, (void)lock, (void)unlock;
    if (logMessage != NULL)
        logMessage(env, fmi3Error, "logStatusError",
                   "fmi3InstantiateScheduledExecution: " MODEL_NAME " supports co-simulation only");
    return NULL;
}

void fmi3FreeInstance(fmi3Instance inst)
{
    Instance *c = as_instance(inst);
    if (c == NULL) return;
    free(c->front);
    fmu_free(c);
}

fmi3Status fmi3SetDebugLogging(fmi3Instance inst, fmi3Boolean on, size_t n,
                               const fmi3String categories[])
{
    ENTER(inst, "fmi3SetDebugLogging", M_ANY)
    if (n > 0 && categories == NULL)
        return (fmi3Status)fmu_error(c, "fmi3SetDebugLogging: categories is NULL");
    c->logging_on = on;
    return fmi3OK;
}

fmi3Status fmi3EnterInitializationMode(fmi3Instance inst, fmi3Boolean toleranceDefined,
                                       fmi3Float64 tolerance, fmi3Float64 startTime,
                                       fmi3Boolean stopTimeDefined, fmi3Float64 stopTime)
{
    ENTER(inst, "fmi3EnterInitializationMode", M(M_INSTANTIATED))
    (void)toleranceDefined, (void)tolerance;
    if (stopTimeDefined && !(stopTime >= startTime))
        return (fmi3Status)fmu_error(c,
                                     "fmi3EnterInitializationMode: stopTime: expected >= "
                                     "startTime = %.17g, got %g",
                                     startTime, stopTime);
    Status st = fmu_setup(c, "fmi3EnterInitializationMode", startTime);
    if (st == ST_OK) c->s.mode = M_INIT;
    return (fmi3Status)st;
}

fmi3Status fmi3ExitInitializationMode(fmi3Instance inst)
{
    ENTER(inst, "fmi3ExitInitializationMode", M(M_INIT))
    return (fmi3Status)fmu_exit_init(c, "fmi3ExitInitializationMode");
}

#ifdef MODEL_ME
#define ME_ENTER(inst, call, mask)                                                           \
    ENTER(inst, call, mask)                                                                  \
    if (!c->me)                                                                              \
        return (fmi3Status)fmu_error(c,                                                      \
                                     "%s: the instance is co-simulation without event mode " \
                                     "(instantiate it with fmi3InstantiateModelExchange)",   \
                                     call);

fmi3Status fmi3EnterEventMode(fmi3Instance inst)
{
    ME_ENTER(inst, "fmi3EnterEventMode", M(M_EVENT) | M(M_CONT))
    c->s.mode = M_EVENT;
    return fmi3OK;
}
#else
fmi3Status fmi3EnterEventMode(fmi3Instance inst){
    UNSUPPORTED(inst, "fmi3EnterEventMode", "the FMU has no event mode (hasEventMode false)")}
#endif

fmi3Status fmi3Terminate(fmi3Instance inst)
{
    ENTER(inst, "fmi3Terminate", M_RUNNING | M(M_FAILED))
    c->s.mode = M_TERMINATED;
    return fmi3OK;
}

fmi3Status fmi3Reset(fmi3Instance inst)
{
    ENTER(inst, "fmi3Reset", M_ANY)
    fmu_reset(c);
    return fmi3OK;
}

/* The independent variable time has the value reference N_VARS, after the table's (the
   modelDescription declares it there). FMI 3.0 section 2.4.7.4: "The actual value may be
   inquired with fmi3Get{VariableType}": fmi3GetFloat64 reads it (the time of the last
   communication point); no fmi3Set may set it. */
#define VR_TIME ((fmi3ValueReference)N_VARS)

static int check_refs(Instance *c, const char *call, const fmi3ValueReference vr[], size_t n,
                      const void *values, size_t nValues, VarType type, int time_ok)
{
    if (n > 0 && (vr == NULL || values == NULL)) {
        fmu_error(c, "%s: NULL value reference or value array for %lu variables", call,
                  (unsigned long)n);
        return 0;
    }
    if (nValues != n) {
        fmu_error(c,
                  "%s: nValues: expected %lu (one per value reference: every variable is a "
                  "scalar), got %lu",
                  call, (unsigned long)n, (unsigned long)nValues);
        return 0;
    }
    for (size_t i = 0; i < n; i++)
        if (!(time_ok && vr[i] == VR_TIME) && !fmu_check_get(c, call, vr[i], type)) return 0;
    return 1;
}

#define GETTER(T, TY, TAG, CONV)                                                                   \
    fmi3Status fmi3Get##T(fmi3Instance inst, const fmi3ValueReference vr[], size_t n, TY values[], \
                          size_t nValues)                                                          \
    {                                                                                              \
        ENTER(inst, "fmi3Get" #T, M_ANY)                                                           \
        if (!check_refs(c, "fmi3Get" #T, vr, n, values, nValues, TAG, 0)) return fmi3Error;        \
        Status st = fmu_refresh(c, "fmi3Get" #T);                                                  \
        for (size_t i = 0; i < n; i++) values[i] = CONV(c->s.v[vr[i]]);                            \
        return (fmi3Status)st;                                                                     \
    }

#define AS_INT(x)  ((fmi3Int32)(x))
#define AS_BOOL(x) ((x) != 0.0)
GETTER(Int32, fmi3Int32, T_INTEGER, AS_INT)
GETTER(Boolean, fmi3Boolean, T_BOOLEAN, AS_BOOL)

fmi3Status fmi3GetFloat64(fmi3Instance inst, const fmi3ValueReference vr[], size_t n,
                          fmi3Float64 values[], size_t nValues)
{
    ENTER(inst, "fmi3GetFloat64", M_ANY)
    if (!check_refs(c, "fmi3GetFloat64", vr, n, values, nValues, T_REAL, 1)) return fmi3Error;
    Status st = fmu_refresh(c, "fmi3GetFloat64");
    for (size_t i = 0; st == ST_OK && i < n; i++)
        if (vr[i] != VR_TIME && VARS[vr[i]].causality == C_LOCAL)
            st = fmu_refresh_locals(c, "fmi3GetFloat64");
    if (st != ST_OK) return (fmi3Status)st;
    for (size_t i = 0; i < n; i++) values[i] = vr[i] == VR_TIME ? c->s.time : c->s.v[vr[i]];
    return (fmi3Status)st;
}

static int refuse_time(Instance *c, const char *call, const fmi3ValueReference vr[], size_t n)
{
    for (size_t i = 0; vr != NULL && i < n; i++)
        if (vr[i] == VR_TIME) {
            fmu_error(c,
                      "%s: value reference %u is the independent variable time of %s: "
                      "the master sets it only through fmi3EnterInitializationMode and "
                      "fmi3DoStep, never with fmi3Set (FMI 3.0 section 2.4.7.4)",
                      call, (unsigned)vr[i], MODEL_NAME);
            return 1;
        }
    return 0;
}

#define SETTER(T, TY, TAG)                                                                        \
    fmi3Status fmi3Set##T(fmi3Instance inst, const fmi3ValueReference vr[], size_t n,             \
                          const TY values[], size_t nValues)                                      \
    {                                                                                             \
        ENTER(inst, "fmi3Set" #T, M(M_INSTANTIATED) | M(M_INIT) | M_RUNNING | M(M_FAILED))        \
        if (refuse_time(c, "fmi3Set" #T, vr, n)) return fmi3Error;                                \
        if (!check_refs(c, "fmi3Set" #T, vr, n, values, nValues, TAG, 0)) return fmi3Error;       \
        for (size_t i = 0; i < n; i++) /* all or nothing */                                       \
            if (!fmu_check_set(c, "fmi3Set" #T, vr[i], TAG, (double)values[i])) return fmi3Error; \
        for (size_t i = 0; i < n; i++) c->s.v[vr[i]] = (double)values[i];                         \
        if (n > 0) c->s.stale = c->s.locals_stale = 1;                                            \
        return fmi3OK;                                                                            \
    }

SETTER(Float64, fmi3Float64, T_REAL)
SETTER(Int32, fmi3Int32, T_INTEGER)
SETTER(Boolean, fmi3Boolean, T_BOOLEAN)

/* the types this FMU has no variable of: any value reference is refused */
#define NO_TYPE(DIR, T, TY, CONST)                                                      \
    fmi3Status fmi3##DIR##T(fmi3Instance inst, const fmi3ValueReference vr[], size_t n, \
                            CONST TY values[], size_t nValues)                          \
    {                                                                                   \
        ENTER(inst, "fmi3" #DIR #T, M_ANY)                                              \
        (void)values, (void)nValues;                                                    \
        if (n == 0) return fmi3OK;                                                      \
        return (fmi3Status)fmu_error(c,                                                 \
                                     "fmi3" #DIR #T ": value reference %u is not a " #T \
                                     " variable of %s (it has none)",                   \
                                     vr ? (unsigned)vr[0] : 0u, MODEL_NAME);            \
    }
#define NO_TYPES(T, TY) NO_TYPE(Get, T, TY, ) NO_TYPE(Set, T, TY, const)
NO_TYPES(Float32, fmi3Float32)
NO_TYPES(Int8, fmi3Int8)
NO_TYPES(UInt8, fmi3UInt8)
NO_TYPES(Int16, fmi3Int16)
NO_TYPES(UInt16, fmi3UInt16)
NO_TYPES(UInt32, fmi3UInt32)
NO_TYPES(Int64, fmi3Int64)
NO_TYPES(UInt64, fmi3UInt64)
NO_TYPES(String, fmi3String)

fmi3Status fmi3GetBinary(fmi3Instance inst, const fmi3ValueReference vr[], size_t n, size_t sizes[],
                         fmi3Binary values[], size_t nValues)
{
    (void)vr, (void)n, (void)sizes, (void)values, (void)nValues;
    UNSUPPORTED(inst, "fmi3GetBinary", "the FMU has no Binary variable")
}

fmi3Status fmi3SetBinary(fmi3Instance inst, const fmi3ValueReference vr[], size_t n,
                         const size_t sizes[], const fmi3Binary values[], size_t nValues)
{
    (void)vr, (void)n, (void)sizes, (void)values, (void)nValues;
    UNSUPPORTED(inst, "fmi3SetBinary", "the FMU has no Binary variable")
}

fmi3Status fmi3GetClock(fmi3Instance inst, const fmi3ValueReference vr[], size_t n,
                        fmi3Clock values[])
{
    (void)vr, (void)n, (void)values;
    UNSUPPORTED(inst, "fmi3GetClock", "the FMU has no clock")
}

fmi3Status fmi3SetClock(fmi3Instance inst, const fmi3ValueReference vr[], size_t n,
                        const fmi3Clock values[])
{
    (void)vr, (void)n, (void)values;
    UNSUPPORTED(inst, "fmi3SetClock", "the FMU has no clock")
}

fmi3Status fmi3GetNumberOfVariableDependencies(fmi3Instance inst, fmi3ValueReference vr, size_t *n)
{
    (void)vr, (void)n;
    UNSUPPORTED(inst, "fmi3GetNumberOfVariableDependencies",
                "not provided: the dependencies are in modelDescription.xml")
}

fmi3Status fmi3GetVariableDependencies(fmi3Instance inst, fmi3ValueReference dependent, size_t a[],
                                       fmi3ValueReference b[], size_t d[], fmi3DependencyKind k[],
                                       size_t n)
{
    (void)dependent, (void)a, (void)b, (void)d, (void)k, (void)n;
    UNSUPPORTED(inst, "fmi3GetVariableDependencies",
                "not provided: the dependencies are in modelDescription.xml")
}

/* ---------------------------------------------------------------- FMU states */
fmi3Status fmi3GetFMUState(fmi3Instance inst, fmi3FMUState *p)
{
    ENTER(inst, "fmi3GetFMUState", M_ANY)
    if (p == NULL) return (fmi3Status)fmu_error(c, "fmi3GetFMUState: FMUState pointer is NULL");
    FmuState *reuse = NULL;
    if (*p != NULL) {
        if (!fmu_owns_state(c, (FmuState *)*p))
            return (fmi3Status)fmu_error(c,
                                         "fmi3GetFMUState: FMUState %p is not a state of "
                                         "this instance (pass NULL for a new one)",
                                         *p);
        reuse = (FmuState *)*p;
    }
    FmuState *st = fmu_get_state(c, reuse);
    if (st == NULL) return (fmi3Status)fmu_error(c, "fmi3GetFMUState: out of memory");
    *p = st;
    return fmi3OK;
}

fmi3Status fmi3SetFMUState(fmi3Instance inst, fmi3FMUState p)
{
    ENTER(inst, "fmi3SetFMUState", M_ANY)
    if (!fmu_owns_state(c, (FmuState *)p))
        return (fmi3Status)fmu_error(c,
                                     "fmi3SetFMUState: FMUState %p is not a state of this "
                                     "instance (made by fmi3GetFMUState or fmi3DeserializeFMUState "
                                     "of this instance, or freed)",
                                     p);
    return (fmi3Status)fmu_set_state(c, "fmi3SetFMUState", &((FmuState *)p)->s);
}

fmi3Status fmi3FreeFMUState(fmi3Instance inst, fmi3FMUState *p)
{
    ENTER(inst, "fmi3FreeFMUState", M_ANY)
    if (p == NULL || *p == NULL) return fmi3OK;
    if (!fmu_owns_state(c, (FmuState *)*p))
        return (fmi3Status)fmu_error(c,
                                     "fmi3FreeFMUState: FMUState %p is not a state of this "
                                     "instance",
                                     *p);
    fmu_free_state(c, (FmuState *)*p);
    *p = NULL;
    return fmi3OK;
}

fmi3Status fmi3SerializedFMUStateSize(fmi3Instance inst, fmi3FMUState p, size_t *size)
{
    ENTER(inst, "fmi3SerializedFMUStateSize", M_ANY)
    if (!fmu_owns_state(c, (FmuState *)p) || size == NULL)
        return (fmi3Status)fmu_error(c,
                                     "fmi3SerializedFMUStateSize: FMUState %p is not a "
                                     "state of this instance",
                                     p);
    *size = fmu_serialized_size();
    return fmi3OK;
}

fmi3Status fmi3SerializeFMUState(fmi3Instance inst, fmi3FMUState p, fmi3Byte bytes[], size_t size)
{
    ENTER(inst, "fmi3SerializeFMUState", M_ANY)
    if (!fmu_owns_state(c, (FmuState *)p))
        return (fmi3Status)fmu_error(c,
                                     "fmi3SerializeFMUState: FMUState %p is not a state of "
                                     "this instance",
                                     p);
    if (bytes == NULL || size != fmu_serialized_size())
        return (fmi3Status)fmu_error(c,
                                     "fmi3SerializeFMUState: size: expected %lu bytes, got "
                                     "%lu",
                                     (unsigned long)fmu_serialized_size(), (unsigned long)size);
    fmu_serialize((FmuState *)p, (unsigned char *)bytes);
    return fmi3OK;
}

fmi3Status fmi3DeserializeFMUState(fmi3Instance inst, const fmi3Byte bytes[], size_t size,
                                   fmi3FMUState *p)
{
    ENTER(inst, "fmi3DeserializeFMUState", M_ANY)
    if (p == NULL)
        return (fmi3Status)fmu_error(c, "fmi3DeserializeFMUState: FMUState pointer is NULL");
    Snapshot *snap = (Snapshot *)malloc(sizeof *snap);
    if (snap == NULL) return (fmi3Status)fmu_error(c, "fmi3DeserializeFMUState: out of memory");
    Status st =
        fmu_deserialize(c, "fmi3DeserializeFMUState", (const unsigned char *)bytes, size, snap);
    if (st == ST_OK) {
        FmuState *fs = (*p != NULL && fmu_owns_state(c, (FmuState *)*p)) ? (FmuState *)*p
                                                                         : fmu_get_state(c, NULL);
        if (fs == NULL)
            st = fmu_error(c, "fmi3DeserializeFMUState: out of memory");
        else {
            fs->s = *snap;
            *p = fs;
        }
    }
    free(snap);
    return (fmi3Status)st;
}

/* ---------------------------------------------------------------- partial derivatives */
fmi3Status fmi3GetDirectionalDerivative(fmi3Instance inst, const fmi3ValueReference u[], size_t nu,
                                        const fmi3ValueReference k[], size_t nk,
                                        const fmi3Float64 s[], size_t ns, fmi3Float64 d[],
                                        size_t nd)
{
    ENTER(inst, "fmi3GetDirectionalDerivative", M_ANY)
    return (fmi3Status)fmu_directional(c, "fmi3GetDirectionalDerivative", u, nu, k, nk, s, ns, d,
                                       nd, 0);
}

fmi3Status fmi3GetAdjointDerivative(fmi3Instance inst, const fmi3ValueReference u[], size_t nu,
                                    const fmi3ValueReference k[], size_t nk, const fmi3Float64 s[],
                                    size_t ns, fmi3Float64 d[], size_t nd)
{
    ENTER(inst, "fmi3GetAdjointDerivative", M_ANY)
    return (fmi3Status)fmu_directional(c, "fmi3GetAdjointDerivative", u, nu, k, nk, s, ns, d, nd,
                                       1);
}

fmi3Status fmi3EnterConfigurationMode(fmi3Instance inst){
    UNSUPPORTED(inst, "fmi3EnterConfigurationMode", "the FMU has no structural parameters")}

fmi3Status fmi3ExitConfigurationMode(fmi3Instance inst){
    UNSUPPORTED(inst, "fmi3ExitConfigurationMode", "the FMU has no structural parameters")}

#define NO_CLOCK "the FMU has no clock"
fmi3Status fmi3GetIntervalDecimal(fmi3Instance inst, const fmi3ValueReference vr[], size_t n,
                                  fmi3Float64 intervals[], fmi3IntervalQualifier q[])
{
    (void)vr, (void)n, (void)intervals, (void)q;
    UNSUPPORTED(inst, "fmi3GetIntervalDecimal", NO_CLOCK)
}

fmi3Status fmi3GetIntervalFraction(fmi3Instance inst, const fmi3ValueReference vr[], size_t n,
                                   fmi3UInt64 counters[], fmi3UInt64 res[],
                                   fmi3IntervalQualifier q[])
{
    (void)vr, (void)n, (void)counters, (void)res, (void)q;
    UNSUPPORTED(inst, "fmi3GetIntervalFraction", NO_CLOCK)
}

fmi3Status fmi3GetShiftDecimal(fmi3Instance inst, const fmi3ValueReference vr[], size_t n,
                               fmi3Float64 shifts[])
{
    (void)vr, (void)n, (void)shifts;
    UNSUPPORTED(inst, "fmi3GetShiftDecimal", NO_CLOCK)
}

fmi3Status fmi3GetShiftFraction(fmi3Instance inst, const fmi3ValueReference vr[], size_t n,
                                fmi3UInt64 counters[], fmi3UInt64 res[])
{
    (void)vr, (void)n, (void)counters, (void)res;
    UNSUPPORTED(inst, "fmi3GetShiftFraction", NO_CLOCK)
}

fmi3Status fmi3SetIntervalDecimal(fmi3Instance inst, const fmi3ValueReference vr[], size_t n,
                                  const fmi3Float64 intervals[])
{
    (void)vr, (void)n, (void)intervals;
    UNSUPPORTED(inst, "fmi3SetIntervalDecimal", NO_CLOCK)
}

fmi3Status fmi3SetIntervalFraction(fmi3Instance inst, const fmi3ValueReference vr[], size_t n,
                                   const fmi3UInt64 counters[], const fmi3UInt64 res[])
{
    (void)vr, (void)n, (void)counters, (void)res;
    UNSUPPORTED(inst, "fmi3SetIntervalFraction", NO_CLOCK)
}

fmi3Status fmi3SetShiftDecimal(fmi3Instance inst, const fmi3ValueReference vr[], size_t n,
                               const fmi3Float64 shifts[])
{
    (void)vr, (void)n, (void)shifts;
    UNSUPPORTED(inst, "fmi3SetShiftDecimal", NO_CLOCK)
}

fmi3Status fmi3SetShiftFraction(fmi3Instance inst, const fmi3ValueReference vr[], size_t n,
                                const fmi3UInt64 counters[], const fmi3UInt64 res[])
{
    (void)vr, (void)n, (void)counters, (void)res;
    UNSUPPORTED(inst, "fmi3SetShiftFraction", NO_CLOCK)
}

fmi3Status fmi3EvaluateDiscreteStates(fmi3Instance inst){
    UNSUPPORTED(inst, "fmi3EvaluateDiscreteStates", "the FMU has no event mode")}

#ifdef MODEL_ME
fmi3Status fmi3UpdateDiscreteStates(fmi3Instance inst, fmi3Boolean *discreteStatesNeedUpdate,
                                    fmi3Boolean *terminateSimulation,
                                    fmi3Boolean *nominalsOfContinuousStatesChanged,
                                    fmi3Boolean *valuesOfContinuousStatesChanged,
                                    fmi3Boolean *nextEventTimeDefined, fmi3Float64 *nextEventTime)
{
    ME_ENTER(inst, "fmi3UpdateDiscreteStates", M(M_EVENT))
    int changed, defined, term;
    double next;
    Status st = fmu_me_update(c, "fmi3UpdateDiscreteStates", &changed, &defined, &next, &term);
    if (discreteStatesNeedUpdate) *discreteStatesNeedUpdate = fmi3False;
    if (terminateSimulation) *terminateSimulation = term ? fmi3True : fmi3False;
    if (nominalsOfContinuousStatesChanged) *nominalsOfContinuousStatesChanged = fmi3False;
    /* (the failure changes Lambda and theta_p, not the states) */
    if (valuesOfContinuousStatesChanged) *valuesOfContinuousStatesChanged = fmi3False;
    if (nextEventTimeDefined) *nextEventTimeDefined = defined ? fmi3True : fmi3False;
    if (nextEventTime) *nextEventTime = next;
    return (fmi3Status)st;
}

fmi3Status fmi3EnterContinuousTimeMode(fmi3Instance inst)
{
    ME_ENTER(inst, "fmi3EnterContinuousTimeMode", M(M_EVENT))
    c->s.mode = M_CONT;
    return fmi3OK;
}

fmi3Status fmi3CompletedIntegratorStep(fmi3Instance inst, fmi3Boolean noSet, fmi3Boolean *enter,
                                       fmi3Boolean *term)
{
    ME_ENTER(inst, "fmi3CompletedIntegratorStep", M(M_CONT))
    (void)noSet;
    if (enter == NULL || term == NULL)
        return (fmi3Status)fmu_error(c, "fmi3CompletedIntegratorStep: a result pointer is NULL");
    int t;
    Status st = fmu_me_completed_step(c, "fmi3CompletedIntegratorStep", &t);
    *enter = fmi3False; /* (no state events; the time event is announced) */
    *term = t ? fmi3True : fmi3False;
    return (fmi3Status)st;
}

fmi3Status fmi3SetTime(fmi3Instance inst, fmi3Float64 time)
{
    ME_ENTER(inst, "fmi3SetTime", M(M_EVENT) | M(M_CONT))
    return (fmi3Status)fmu_me_set_time(c, "fmi3SetTime", time);
}

fmi3Status fmi3SetContinuousStates(fmi3Instance inst, const fmi3Float64 x[], size_t n)
{
    ME_ENTER(inst, "fmi3SetContinuousStates", M(M_CONT))
    return (fmi3Status)fmu_me_set_x(c, "fmi3SetContinuousStates", x, n);
}

#define ME_READ (M(M_INIT) | M_RUNNING | M(M_FAILED) | M(M_TERMINATED))
fmi3Status fmi3GetContinuousStateDerivatives(fmi3Instance inst, fmi3Float64 d[], size_t n)
{
    ME_ENTER(inst, "fmi3GetContinuousStateDerivatives", ME_READ)
    if (!c->s.configured)
        return (fmi3Status)fmu_error(c, "fmi3GetContinuousStateDerivatives: the derivatives "
                                        "exist after fmi3ExitInitializationMode");
    return (fmi3Status)fmu_me_get_dx(c, "fmi3GetContinuousStateDerivatives", d, n);
}

fmi3Status fmi3GetEventIndicators(fmi3Instance inst, fmi3Float64 z[], size_t n)
{
    ME_ENTER(inst, "fmi3GetEventIndicators", ME_READ)
    (void)z;
    return (fmi3Status)fmu_me_event_indicators(c, "fmi3GetEventIndicators", n);
}

fmi3Status fmi3GetContinuousStates(fmi3Instance inst, fmi3Float64 x[], size_t n)
{
    ME_ENTER(inst, "fmi3GetContinuousStates", ME_READ)
    if (!c->s.configured)
        return (fmi3Status)fmu_error(c, "fmi3GetContinuousStates: the states exist after "
                                        "fmi3ExitInitializationMode");
    return (fmi3Status)fmu_me_get_x(c, "fmi3GetContinuousStates", x, n);
}

fmi3Status fmi3GetNominalsOfContinuousStates(fmi3Instance inst, fmi3Float64 x[], size_t n)
{
    ME_ENTER(inst, "fmi3GetNominalsOfContinuousStates", M_ANY)
    return (fmi3Status)fmu_me_nominals(c, "fmi3GetNominalsOfContinuousStates", x, n);
}

fmi3Status fmi3GetNumberOfEventIndicators(fmi3Instance inst, size_t *n)
{
    ME_ENTER(inst, "fmi3GetNumberOfEventIndicators", M_ANY)
    if (n == NULL) return (fmi3Status)fmu_error(c, "fmi3GetNumberOfEventIndicators: n is NULL");
    *n = 0;
    return fmi3OK;
}

fmi3Status fmi3GetNumberOfContinuousStates(fmi3Instance inst, size_t *n)
{
    ME_ENTER(inst, "fmi3GetNumberOfContinuousStates", M_ANY)
    if (n == NULL) return (fmi3Status)fmu_error(c, "fmi3GetNumberOfContinuousStates: n is NULL");
    *n = N_X;
    return fmi3OK;
}
#else
fmi3Status fmi3UpdateDiscreteStates(fmi3Instance inst, fmi3Boolean *a, fmi3Boolean *b,
                                    fmi3Boolean *d, fmi3Boolean *e, fmi3Boolean *f, fmi3Float64 *g)
{
    (void)a, (void)b, (void)d, (void)e, (void)f, (void)g;
    UNSUPPORTED(inst, "fmi3UpdateDiscreteStates", "the FMU has no event mode")
}

#define ME_ONLY "model exchange is not supported (co-simulation only)"
fmi3Status fmi3EnterContinuousTimeMode(fmi3Instance inst){
    UNSUPPORTED(inst, "fmi3EnterContinuousTimeMode", ME_ONLY)}

fmi3Status fmi3CompletedIntegratorStep(fmi3Instance inst, fmi3Boolean noSet, fmi3Boolean *enter,
                                       fmi3Boolean *term)
{
    (void)noSet, (void)enter, (void)term;
    UNSUPPORTED(inst, "fmi3CompletedIntegratorStep", ME_ONLY)
}

fmi3Status fmi3SetTime(fmi3Instance inst, fmi3Float64 time)
{
    (void)time;
    UNSUPPORTED(inst, "fmi3SetTime", ME_ONLY)
}

fmi3Status fmi3SetContinuousStates(fmi3Instance inst, const fmi3Float64 x[], size_t n)
{
    (void)x, (void)n;
    UNSUPPORTED(inst, "fmi3SetContinuousStates", ME_ONLY)
}

fmi3Status fmi3GetContinuousStateDerivatives(fmi3Instance inst, fmi3Float64 d[], size_t n)
{
    (void)d, (void)n;
    UNSUPPORTED(inst, "fmi3GetContinuousStateDerivatives", ME_ONLY)
}

fmi3Status fmi3GetEventIndicators(fmi3Instance inst, fmi3Float64 z[], size_t n)
{
    (void)z, (void)n;
    UNSUPPORTED(inst, "fmi3GetEventIndicators", ME_ONLY)
}

fmi3Status fmi3GetContinuousStates(fmi3Instance inst, fmi3Float64 x[], size_t n)
{
    (void)x, (void)n;
    UNSUPPORTED(inst, "fmi3GetContinuousStates", ME_ONLY)
}

fmi3Status fmi3GetNominalsOfContinuousStates(fmi3Instance inst, fmi3Float64 x[], size_t n)
{
    (void)x, (void)n;
    UNSUPPORTED(inst, "fmi3GetNominalsOfContinuousStates", ME_ONLY)
}

fmi3Status fmi3GetNumberOfEventIndicators(fmi3Instance inst, size_t *n)
{
    (void)n;
    UNSUPPORTED(inst, "fmi3GetNumberOfEventIndicators", ME_ONLY)
}

fmi3Status fmi3GetNumberOfContinuousStates(fmi3Instance inst, size_t *n)
{
    (void)n;
    UNSUPPORTED(inst, "fmi3GetNumberOfContinuousStates", ME_ONLY)
}

#endif

fmi3Status fmi3EnterStepMode(fmi3Instance inst){
    UNSUPPORTED(inst, "fmi3EnterStepMode",
                "the FMU has no event mode: exitInitializationMode "
                "enters step mode")}

fmi3Status fmi3GetOutputDerivatives(fmi3Instance inst, const fmi3ValueReference vr[], size_t n,
                                    const fmi3Int32 orders[], fmi3Float64 values[], size_t nValues)
{
    (void)vr, (void)n, (void)orders, (void)values, (void)nValues;
    UNSUPPORTED(inst, "fmi3GetOutputDerivatives", "maxOutputDerivativeOrder is 0")
}

fmi3Status fmi3DoStep(fmi3Instance inst, fmi3Float64 t, fmi3Float64 h, fmi3Boolean noSetPrior,
                      fmi3Boolean *eventHandlingNeeded, fmi3Boolean *terminateSimulation,
                      fmi3Boolean *earlyReturn, fmi3Float64 *lastSuccessfulTime)
{
    ENTER(inst, "fmi3DoStep", M(M_STEP))
    (void)noSetPrior;
    Status st = fmu_do_step(c, "fmi3DoStep", t, h);
    if (eventHandlingNeeded) *eventHandlingNeeded = fmi3False;
    if (earlyReturn) *earlyReturn = fmi3False;
    if (terminateSimulation) *terminateSimulation = c->s.terminated != 0;
    if (lastSuccessfulTime) *lastSuccessfulTime = c->s.time;
    return (fmi3Status)st;
}

fmi3Status fmi3ActivateModelPartition(fmi3Instance inst, fmi3ValueReference clock, fmi3Float64 time)
{
    (void)clock, (void)time;
    UNSUPPORTED(inst, "fmi3ActivateModelPartition", "scheduled execution is not supported")
}
