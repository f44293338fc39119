/*
 * fmi2.c: the FMI 2.0 API of a racfmu native FMU, over fmu_common.c: co-simulation, and
 * Model Exchange for a model that defines MODEL_ME (the plant). Compiled with one model
 * file; exports the fmi2 functions (no prefix).
 */
#include "fmu_common.h"

#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi2Functions.h"

typedef struct {
    fmi2CallbackFunctions cb;
    char name[128];
} Front;

static void sink(void *front, int status, const char *category, const char *message)
{
    Front *f = (Front *)front;
    if (f->cb.logger != NULL)
        f->cb.logger(f->cb.componentEnvironment, f->name, (fmi2Status)status, category, message);
}

static Instance *as_instance(fmi2Component c)
{
    Instance *s = (Instance *)c;
    return (s != NULL && s->magic == INSTANCE_MAGIC) ? s : NULL;
}

#define ENTER(comp, call, mask)      \
    Instance *c = as_instance(comp); \
    if (c == NULL) return fmi2Error; \
    if (!fmu_allowed(c, call, mask)) return fmi2Error;

const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
const char *fmi2GetVersion(void) { return fmi2Version; }

fmi2Component fmi2Instantiate(fmi2String name, fmi2Type type, fmi2String guid, fmi2String resources,
                              const fmi2CallbackFunctions *functions, fmi2Boolean visible,
                              fmi2Boolean loggingOn)
{
    (void)visible;
    (void)resources; /* (the model needs no resources: its constants are compiled in) */
    Front tmp;
    memset(&tmp, 0, sizeof tmp);
    if (functions != NULL) tmp.cb = *functions;
    snprintf(tmp.name, sizeof tmp.name, "%s", name ? name : MODEL_NAME);
    const char *why = NULL;
    char buf[256];
    if (name == NULL || name[0] == '\0') why = "instanceName: expected a non-empty string";
#ifdef MODEL_ME
    else if (type != fmi2CoSimulation && type != fmi2ModelExchange) {
        snprintf(buf, sizeof buf,
                 "fmuType: expected fmi2ModelExchange (0) or fmi2CoSimulation (1), got %d",
                 (int)type);
        why = buf;
    }
#else
    else if (type != fmi2CoSimulation) {
        snprintf(buf, sizeof buf,
                 "fmuType: expected fmi2CoSimulation (1), got %d (%s supports "
                 "co-simulation only)",
                 (int)type, MODEL_NAME);
        why = buf;
    }
#endif
    else if (guid == NULL || strcmp(guid, MODEL_GUID) != 0) {
        snprintf(buf, sizeof buf, "fmuGUID: expected %s, got %.64s", MODEL_GUID,
                 guid ? guid : "NULL");
        why = buf;
    }
    if (why != NULL) {
        char msg[320];
        snprintf(msg, sizeof msg, "fmi2Instantiate: %s", why);
        sink(&tmp, fmi2Error, "logStatusError", msg);
        return NULL;
    }
    Front *f = (Front *)malloc(sizeof *f);
    if (f == NULL) return NULL;
    *f = tmp;
    Instance *c = fmu_new(name, 2, type == fmi2ModelExchange, sink, f, loggingOn != fmi2False);
    if (c == NULL) free(f);
    return c;
}

void fmi2FreeInstance(fmi2Component comp)
{
    Instance *c = as_instance(comp);
    if (c == NULL) return;
    free(c->front);
    fmu_free(c);
}

fmi2Status fmi2SetDebugLogging(fmi2Component comp, fmi2Boolean on, size_t n,
                               const fmi2String categories[])
{
    ENTER(comp, "fmi2SetDebugLogging", M_ANY)
    if (n > 0 && categories == NULL)
        return (fmi2Status)fmu_error(c, "fmi2SetDebugLogging: categories is NULL");
    c->logging_on = on != fmi2False;
    return fmi2OK;
}

fmi2Status fmi2SetupExperiment(fmi2Component comp, fmi2Boolean tolDefined, fmi2Real tol,
                               fmi2Real start, fmi2Boolean stopDefined, fmi2Real stop)
{
    ENTER(comp, "fmi2SetupExperiment", M(M_INSTANTIATED))
    (void)tolDefined, (void)tol;
    if (stopDefined && !(stop >= start))
        return (fmi2Status)fmu_error(c,
                                     "fmi2SetupExperiment: stopTime: expected >= startTime "
                                     "= %.17g, got %g",
                                     start, stop);
    return (fmi2Status)fmu_setup(c, "fmi2SetupExperiment", start);
}

fmi2Status fmi2EnterInitializationMode(fmi2Component comp)
{
    ENTER(comp, "fmi2EnterInitializationMode", M(M_INSTANTIATED))
    c->s.mode = M_INIT;
    return fmi2OK;
}

fmi2Status fmi2ExitInitializationMode(fmi2Component comp)
{
    ENTER(comp, "fmi2ExitInitializationMode", M(M_INIT))
    return (fmi2Status)fmu_exit_init(c, "fmi2ExitInitializationMode");
}

fmi2Status fmi2Terminate(fmi2Component comp)
{
    ENTER(comp, "fmi2Terminate", M_RUNNING | M(M_FAILED))
    c->s.mode = M_TERMINATED;
    return fmi2OK;
}

fmi2Status fmi2Reset(fmi2Component comp)
{
    ENTER(comp, "fmi2Reset", M_ANY)
    fmu_reset(c);
    return fmi2OK;
}

static int check_refs(Instance *c, const char *call, const fmi2ValueReference vr[], size_t n,
                      const void *values, VarType type)
{
    if (n > 0 && (vr == NULL || values == NULL)) {
        fmu_error(c, "%s: NULL value reference or value array for %lu variables", call,
                  (unsigned long)n);
        return 0;
    }
    for (size_t i = 0; i < n; i++)
        if (!fmu_check_get(c, call, vr[i], type)) return 0;
    return 1;
}

/* a local variable (a state, a derivative) among vr: computed on demand */
static int needs_locals(const fmi2ValueReference vr[], size_t n)
{
    for (size_t i = 0; i < n; i++)
        if (VARS[vr[i]].causality == C_LOCAL) return 1;
    return 0;
}

#define GETTER(T, TY, TAG, CONV)                                                                   \
    fmi2Status fmi2Get##T(fmi2Component comp, const fmi2ValueReference vr[], size_t n, TY value[]) \
    {                                                                                              \
        ENTER(comp, "fmi2Get" #T, M_ANY)                                                           \
        if (!check_refs(c, "fmi2Get" #T, vr, n, value, TAG)) return fmi2Error;                     \
        Status st = fmu_refresh(c, "fmi2Get" #T);                                                  \
        if (st == ST_OK && needs_locals(vr, n)) st = fmu_refresh_locals(c, "fmi2Get" #T);          \
        if (st != ST_OK) return (fmi2Status)st;                                                    \
        for (size_t i = 0; i < n; i++) value[i] = CONV(c->s.v[vr[i]]);                             \
        return (fmi2Status)st;                                                                     \
    }

#define AS_REAL(x) (x)
#define AS_INT(x)  ((fmi2Integer)(x))
#define AS_BOOL(x) ((x) != 0.0 ? fmi2True : fmi2False)
GETTER(Real, fmi2Real, T_REAL, AS_REAL)
GETTER(Integer, fmi2Integer, T_INTEGER, AS_INT)
GETTER(Boolean, fmi2Boolean, T_BOOLEAN, AS_BOOL)

#define SETTER(T, TY, TAG)                                                                       \
    fmi2Status fmi2Set##T(fmi2Component comp, const fmi2ValueReference vr[], size_t n,           \
                          const TY value[])                                                      \
    {                                                                                            \
        ENTER(comp, "fmi2Set" #T, M(M_INSTANTIATED) | M(M_INIT) | M_RUNNING | M(M_FAILED))       \
        if (!check_refs(c, "fmi2Set" #T, vr, n, value, TAG)) return fmi2Error;                   \
        for (size_t i = 0; i < n; i++) /* all or nothing */                                      \
            if (!fmu_check_set(c, "fmi2Set" #T, vr[i], TAG, (double)value[i])) return fmi2Error; \
        for (size_t i = 0; i < n; i++) c->s.v[vr[i]] = (double)value[i];                         \
        if (n > 0) c->s.stale = c->s.locals_stale = 1;                                           \
        return fmi2OK;                                                                           \
    }

SETTER(Real, fmi2Real, T_REAL)
SETTER(Integer, fmi2Integer, T_INTEGER)
SETTER(Boolean, fmi2Boolean, T_BOOLEAN)

fmi2Status fmi2GetString(fmi2Component comp, const fmi2ValueReference vr[], size_t n,
                         fmi2String value[])
{
    ENTER(comp, "fmi2GetString", M_ANY)
    (void)value;
    if (n == 0) return fmi2OK;
    return (fmi2Status)fmu_error(c,
                                 "fmi2GetString: value reference %u is not a String "
                                 "variable of %s (it has none)",
                                 vr ? (unsigned)vr[0] : 0u, MODEL_NAME);
}

fmi2Status fmi2SetString(fmi2Component comp, const fmi2ValueReference vr[], size_t n,
                         const fmi2String value[])
{
    ENTER(comp, "fmi2SetString", M_ANY)
    (void)value;
    if (n == 0) return fmi2OK;
    return (fmi2Status)fmu_error(c,
                                 "fmi2SetString: value reference %u is not a String "
                                 "variable of %s (it has none)",
                                 vr ? (unsigned)vr[0] : 0u, MODEL_NAME);
}

fmi2Status fmi2DoStep(fmi2Component comp, fmi2Real t, fmi2Real h, fmi2Boolean noSetPrior)
{
    ENTER(comp, "fmi2DoStep", M(M_STEP))
    (void)noSetPrior;
    return (fmi2Status)fmu_do_step(c, "fmi2DoStep", t, h);
}

fmi2Status fmi2CancelStep(fmi2Component comp)
{
    ENTER(comp, "fmi2CancelStep", M_ANY)
    return (fmi2Status)fmu_error(c, "fmi2CancelStep: doStep never returns fmi2Pending "
                                    "(canRunAsynchronuously is false)");
}

fmi2Status fmi2GetStatus(fmi2Component comp, const fmi2StatusKind k, fmi2Status *v)
{
    ENTER(comp, "fmi2GetStatus", M_ANY)
    (void)k, (void)v;
    return fmi2Discard; /* only meaningful after fmi2Pending, which never happens */
}

fmi2Status fmi2GetRealStatus(fmi2Component comp, const fmi2StatusKind k, fmi2Real *v)
{
    ENTER(comp, "fmi2GetRealStatus", M_ANY)
    if (k != fmi2LastSuccessfulTime || v == NULL) return fmi2Discard;
    *v = c->s.time;
    return fmi2OK;
}

fmi2Status fmi2GetIntegerStatus(fmi2Component comp, const fmi2StatusKind k, fmi2Integer *v)
{
    ENTER(comp, "fmi2GetIntegerStatus", M_ANY)
    (void)k, (void)v;
    return fmi2Discard;
}

fmi2Status fmi2GetBooleanStatus(fmi2Component comp, const fmi2StatusKind k, fmi2Boolean *v)
{
    ENTER(comp, "fmi2GetBooleanStatus", M_ANY)
    if (k != fmi2Terminated || v == NULL) return fmi2Discard;
    *v = c->s.terminated ? fmi2True : fmi2False;
    return fmi2OK;
}

fmi2Status fmi2GetStringStatus(fmi2Component comp, const fmi2StatusKind k, fmi2String *v)
{
    ENTER(comp, "fmi2GetStringStatus", M_ANY)
    (void)k, (void)v;
    return fmi2Discard;
}

fmi2Status fmi2SetRealInputDerivatives(fmi2Component comp, const fmi2ValueReference vr[], size_t n,
                                       const fmi2Integer order[], const fmi2Real value[])
{
    ENTER(comp, "fmi2SetRealInputDerivatives", M_ANY)
    (void)vr, (void)n, (void)order, (void)value;
    return (fmi2Status)fmu_error(c, "fmi2SetRealInputDerivatives: canInterpolateInputs is "
                                    "false (the inputs are held over a step)");
}

fmi2Status fmi2GetRealOutputDerivatives(fmi2Component comp, const fmi2ValueReference vr[], size_t n,
                                        const fmi2Integer order[], fmi2Real value[])
{
    ENTER(comp, "fmi2GetRealOutputDerivatives", M_ANY)
    (void)vr, (void)n, (void)order, (void)value;
    return (fmi2Status)fmu_error(c, "fmi2GetRealOutputDerivatives: maxOutputDerivativeOrder "
                                    "is 0");
}

fmi2Status fmi2GetDirectionalDerivative(fmi2Component comp, const fmi2ValueReference u[], size_t nu,
                                        const fmi2ValueReference z[], size_t nz,
                                        const fmi2Real dv[], fmi2Real dz[])
{
    ENTER(comp, "fmi2GetDirectionalDerivative", M_ANY)
    /* (FMI 2.0: vUnknown_ref, nUnknown, vKnown_ref, nKnown, dvKnown, dvUnknown) */
    return (fmi2Status)fmu_directional(c, "fmi2GetDirectionalDerivative", u, nu, z, nz, dv, nz, dz,
                                       nu, 0);
}

/* ---------------------------------------------------------------- FMU states */
fmi2Status fmi2GetFMUstate(fmi2Component comp, fmi2FMUstate *p)
{
    ENTER(comp, "fmi2GetFMUstate", M_ANY)
    if (p == NULL) return (fmi2Status)fmu_error(c, "fmi2GetFMUstate: FMUstate pointer is NULL");
    FmuState *reuse = NULL;
    if (*p != NULL) {
        if (!fmu_owns_state(c, (FmuState *)*p))
            return (fmi2Status)fmu_error(c,
                                         "fmi2GetFMUstate: FMUstate %p is not a state of "
                                         "this instance (pass NULL for a new one)",
                                         *p);
        reuse = (FmuState *)*p;
    }
    FmuState *st = fmu_get_state(c, reuse);
    if (st == NULL) return (fmi2Status)fmu_error(c, "fmi2GetFMUstate: out of memory");
    *p = st;
    return fmi2OK;
}

fmi2Status fmi2SetFMUstate(fmi2Component comp, fmi2FMUstate p)
{
    ENTER(comp, "fmi2SetFMUstate", M_ANY)
    if (!fmu_owns_state(c, (FmuState *)p))
        return (fmi2Status)fmu_error(c,
                                     "fmi2SetFMUstate: FMUstate %p is not a state of this "
                                     "instance (made by fmi2GetFMUstate or fmi2DeSerializeFMUstate "
                                     "of this instance, or freed)",
                                     p);
    return (fmi2Status)fmu_set_state(c, "fmi2SetFMUstate", &((FmuState *)p)->s);
}

fmi2Status fmi2FreeFMUstate(fmi2Component comp, fmi2FMUstate *p)
{
    ENTER(comp, "fmi2FreeFMUstate", M_ANY)
    if (p == NULL || *p == NULL) return fmi2OK;
    if (!fmu_owns_state(c, (FmuState *)*p))
        return (fmi2Status)fmu_error(c,
                                     "fmi2FreeFMUstate: FMUstate %p is not a state of this "
                                     "instance",
                                     *p);
    fmu_free_state(c, (FmuState *)*p);
    *p = NULL;
    return fmi2OK;
}

fmi2Status fmi2SerializedFMUstateSize(fmi2Component comp, fmi2FMUstate p, size_t *size)
{
    ENTER(comp, "fmi2SerializedFMUstateSize", M_ANY)
    if (!fmu_owns_state(c, (FmuState *)p) || size == NULL)
        return (fmi2Status)fmu_error(c,
                                     "fmi2SerializedFMUstateSize: FMUstate %p is not a "
                                     "state of this instance",
                                     p);
    *size = fmu_serialized_size();
    return fmi2OK;
}

fmi2Status fmi2SerializeFMUstate(fmi2Component comp, fmi2FMUstate p, fmi2Byte bytes[], size_t size)
{
    ENTER(comp, "fmi2SerializeFMUstate", M_ANY)
    if (!fmu_owns_state(c, (FmuState *)p))
        return (fmi2Status)fmu_error(c,
                                     "fmi2SerializeFMUstate: FMUstate %p is not a state of "
                                     "this instance",
                                     p);
    if (bytes == NULL || size != fmu_serialized_size())
        return (fmi2Status)fmu_error(c,
                                     "fmi2SerializeFMUstate: size: expected %lu bytes, got "
                                     "%lu",
                                     (unsigned long)fmu_serialized_size(), (unsigned long)size);
    fmu_serialize((FmuState *)p, (unsigned char *)bytes);
    return fmi2OK;
}

fmi2Status fmi2DeSerializeFMUstate(fmi2Component comp, const fmi2Byte bytes[], size_t size,
                                   fmi2FMUstate *p)
{
    ENTER(comp, "fmi2DeSerializeFMUstate", M_ANY)
    if (p == NULL)
        return (fmi2Status)fmu_error(c, "fmi2DeSerializeFMUstate: FMUstate pointer is NULL");
    Snapshot *snap = (Snapshot *)malloc(sizeof *snap);
    if (snap == NULL) return (fmi2Status)fmu_error(c, "fmi2DeSerializeFMUstate: out of memory");
    Status st =
        fmu_deserialize(c, "fmi2DeSerializeFMUstate", (const unsigned char *)bytes, size, snap);
    if (st == ST_OK) {
        FmuState *fs = (*p != NULL && fmu_owns_state(c, (FmuState *)*p)) ? (FmuState *)*p
                                                                         : fmu_get_state(c, NULL);
        if (fs == NULL)
            st = fmu_error(c, "fmi2DeSerializeFMUstate: out of memory");
        else {
            fs->s = *snap;
            *p = fs;
        }
    }
    free(snap);
    return (fmi2Status)st;
}

/* ---------------------------------------------------------------- Model Exchange */
#ifdef MODEL_ME
#define ME_ENTER(comp, call, mask)                                                        \
    ENTER(comp, call, mask)                                                               \
    if (!c->me)                                                                           \
        return (fmi2Status)fmu_error(c,                                                   \
                                     "%s: the instance is co-simulation (instantiate it " \
                                     "as fmi2ModelExchange)",                             \
                                     call);

fmi2Status fmi2EnterEventMode(fmi2Component comp)
{
    ME_ENTER(comp, "fmi2EnterEventMode", M(M_EVENT) | M(M_CONT))
    c->s.mode = M_EVENT;
    return fmi2OK;
}

fmi2Status fmi2NewDiscreteStates(fmi2Component comp, fmi2EventInfo *info)
{
    ME_ENTER(comp, "fmi2NewDiscreteStates", M(M_EVENT))
    if (info == NULL) return (fmi2Status)fmu_error(c, "fmi2NewDiscreteStates: eventInfo is NULL");
    int changed, defined, term;
    double next;
    Status st = fmu_me_update(c, "fmi2NewDiscreteStates", &changed, &defined, &next, &term);
    info->newDiscreteStatesNeeded = fmi2False;
    info->terminateSimulation = term ? fmi2True : fmi2False;
    info->nominalsOfContinuousStatesChanged = fmi2False;
    info->valuesOfContinuousStatesChanged = fmi2False; /* (the failure changes Lambda only) */
    info->nextEventTimeDefined = defined ? fmi2True : fmi2False;
    info->nextEventTime = next;
    return (fmi2Status)st;
}

fmi2Status fmi2EnterContinuousTimeMode(fmi2Component comp)
{
    ME_ENTER(comp, "fmi2EnterContinuousTimeMode", M(M_EVENT))
    c->s.mode = M_CONT;
    return fmi2OK;
}

fmi2Status fmi2CompletedIntegratorStep(fmi2Component comp,
                                       fmi2Boolean noSetFMUStatePriorToCurrentPoint,
                                       fmi2Boolean *enterEventMode,
                                       fmi2Boolean *terminateSimulation)
{
    ME_ENTER(comp, "fmi2CompletedIntegratorStep", M(M_CONT))
    (void)noSetFMUStatePriorToCurrentPoint;
    if (enterEventMode == NULL || terminateSimulation == NULL)
        return (fmi2Status)fmu_error(c, "fmi2CompletedIntegratorStep: a result pointer is NULL");
    int term;
    Status st = fmu_me_completed_step(c, "fmi2CompletedIntegratorStep", &term);
    *enterEventMode = fmi2False; /* (no state events; the time event is announced) */
    *terminateSimulation = term ? fmi2True : fmi2False;
    return (fmi2Status)st;
}

fmi2Status fmi2SetTime(fmi2Component comp, fmi2Real time)
{
    ME_ENTER(comp, "fmi2SetTime", M(M_EVENT) | M(M_CONT))
    return (fmi2Status)fmu_me_set_time(c, "fmi2SetTime", time);
}

fmi2Status fmi2SetContinuousStates(fmi2Component comp, const fmi2Real x[], size_t nx)
{
    ME_ENTER(comp, "fmi2SetContinuousStates", M(M_CONT))
    return (fmi2Status)fmu_me_set_x(c, "fmi2SetContinuousStates", x, nx);
}

fmi2Status fmi2GetDerivatives(fmi2Component comp, fmi2Real dx[], size_t nx)
{
    ME_ENTER(comp, "fmi2GetDerivatives", M(M_INIT) | M_RUNNING | M(M_FAILED) | M(M_TERMINATED))
    if (!c->s.configured)
        return (fmi2Status)fmu_error(c, "fmi2GetDerivatives: the derivatives exist after "
                                        "fmi2ExitInitializationMode");
    return (fmi2Status)fmu_me_get_dx(c, "fmi2GetDerivatives", dx, nx);
}

fmi2Status fmi2GetEventIndicators(fmi2Component comp, fmi2Real z[], size_t ni)
{
    ME_ENTER(comp, "fmi2GetEventIndicators", M(M_INIT) | M_RUNNING | M(M_FAILED) | M(M_TERMINATED))
    (void)z;
    return (fmi2Status)fmu_me_event_indicators(c, "fmi2GetEventIndicators", ni);
}

fmi2Status fmi2GetContinuousStates(fmi2Component comp, fmi2Real x[], size_t nx)
{
    ME_ENTER(comp, "fmi2GetContinuousStates", M(M_INIT) | M_RUNNING | M(M_FAILED) | M(M_TERMINATED))
    if (!c->s.configured)
        return (fmi2Status)fmu_error(c, "fmi2GetContinuousStates: the states exist after "
                                        "fmi2ExitInitializationMode");
    return (fmi2Status)fmu_me_get_x(c, "fmi2GetContinuousStates", x, nx);
}

fmi2Status fmi2GetNominalsOfContinuousStates(fmi2Component comp, fmi2Real x[], size_t nx)
{
    ME_ENTER(comp, "fmi2GetNominalsOfContinuousStates", M_ANY)
    return (fmi2Status)fmu_me_nominals(c, "fmi2GetNominalsOfContinuousStates", x, nx);
}
#endif
