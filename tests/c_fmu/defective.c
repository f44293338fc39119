/*
 * defective: a small FMI 2.0 FMU, co-simulation and Model Exchange, that follows the standard
 * strictly (the state machines of sections 4.2.4 and 3.2.3 as the Reference FMUs enforce
 * them: after fmi2Error only the getters, fmi2Reset and fmi2FreeInstance), and that breaks
 * exactly one rule when compiled with one -DDEFECT_... flag, for tests/test_battery.py.
 * x' = p u, output x (vr 0, the state), input u (vr 1), Integer parameter k (vr 2), fixed
 * Real parameter p (vr 3), der(x) (vr 4); its directional derivative d der(x) / d u = p.
 * Written for racfmu's tests; compiled by the test against fmpy's FMI 2.0 headers.
 */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi2Functions.h"

#ifndef GUID
#define GUID "{0d3f6c41-7c1e-4b7e-9a55-defec7000001}"
#endif

typedef enum { S_INSTANTIATED, S_INIT, S_STEP, S_TERMINATED, S_ERROR, S_EVENT, S_CONT } State;
typedef struct {
    State state;
    double x, u, p, t;
    int k;
    int me;           /* instantiated as Model Exchange */
    long evaluations; /* of the derivatives (DEFECT_HISTORY_DERIVATIVES) */
    void *leak;
    const fmi2CallbackFunctions *cb;
    char name[192]; /* (the struct is 256 bytes on 64-bit platforms) */
} Model;

#define M(s) (1u << (s))
static fmi2Status fail(Model *m, const char *msg)
{
    if (m->cb && m->cb->logger)
        m->cb->logger(m->cb->componentEnvironment, m->name, fmi2Error, "error", "%s", msg);
    m->state = S_ERROR;
    return fmi2Error;
}
static int allowed(Model *m, unsigned mask, const char *call)
{
    if (mask & M(m->state)) return 1;
    char msg[128];
    snprintf(msg, sizeof msg, "%s: illegal call sequence", call);
    fail(m, msg);
    return 0;
}
#define ENTER(mask, call)  \
    Model *m = (Model *)c; \
    if (!allowed(m, (mask), (call))) return fmi2Error;

const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
const char *fmi2GetVersion(void) { return fmi2Version; }

static void defaults(Model *m)
{
    m->state = S_INSTANTIATED;
    m->x = 0.0;
    m->u = 1.0;
    m->p = 1.0;
    m->t = 0.0;
    m->k = 1;
    m->evaluations = 0;
}

fmi2Component fmi2Instantiate(fmi2String n, fmi2Type t, fmi2String g, fmi2String r,
                              const fmi2CallbackFunctions *f, fmi2Boolean v, fmi2Boolean l)
{
    (void)r, (void)v, (void)l;
    if ((t != fmi2CoSimulation && t != fmi2ModelExchange) || g == NULL || strcmp(g, GUID) != 0) {
        if (f && f->logger)
            f->logger(f->componentEnvironment, n, fmi2Error, "error",
                      "defective: wrong GUID %s, this binary is %s", g ? g : "(null)", GUID);
        return NULL;
    }
    Model *m = (Model *)calloc(1, sizeof(Model));
    if (m == NULL) return NULL;
    m->cb = f;
    snprintf(m->name, sizeof m->name, "%s", n ? n : "");
    defaults(m);
    m->me = t == fmi2ModelExchange;
#ifdef DEFECT_LEAK
    m->leak = malloc(64 * 1024); /* never touched, never freed */
#endif
    return m;
}

void fmi2FreeInstance(fmi2Component c)
{
#ifndef DEFECT_LEAK
    if (c) free(((Model *)c)->leak);
#endif
#ifdef DEFECT_LOST_INSTANCE
    (void)c; /* the whole instance is lost, every cycle */
#else
    free(c);
#endif
}

#ifdef DEFECT_STDOUT_UNLOAD
__attribute__((destructor)) static void goodbye(void)
{
    printf("defective: unloaded, goodbye\n{\"not\": \"json\"\n");
    fflush(stdout);
}
#endif

fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean o, size_t n, const fmi2String s[])
{
    (void)c, (void)o, (void)n, (void)s;
    return fmi2OK;
}

fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean a, fmi2Real b, fmi2Real start,
                               fmi2Boolean e, fmi2Real f)
{
    ENTER(M(S_INSTANTIATED), "fmi2SetupExperiment")
    (void)a, (void)b, (void)e, (void)f;
    m->t = start;
    return fmi2OK;
}
fmi2Status fmi2EnterInitializationMode(fmi2Component c)
{
#ifdef DEFECT_INIT_AFTER_TERMINATE
    ENTER(M(S_INSTANTIATED) | M(S_TERMINATED), "fmi2EnterInitializationMode")
#else
    ENTER(M(S_INSTANTIATED), "fmi2EnterInitializationMode")
#endif
    m->state = S_INIT;
    return fmi2OK;
}
fmi2Status fmi2ExitInitializationMode(fmi2Component c)
{
    ENTER(M(S_INIT), "fmi2ExitInitializationMode")
    m->state = m->me ? S_EVENT : S_STEP;
    return fmi2OK;
}
fmi2Status fmi2Terminate(fmi2Component c)
{
    ENTER(M(S_STEP) | M(S_EVENT) | M(S_CONT), "fmi2Terminate")
    m->state = S_TERMINATED;
    return fmi2OK;
}
fmi2Status fmi2Reset(fmi2Component c)
{
    Model *m = (Model *)c;
#ifdef DEFECT_RESET
    double x = m->x;
    defaults(m);
    m->x = x; /* the state survives the reset */
#elif defined(DEFECT_RESET_NOT_RESET)
    m->state = S_TERMINATED; /* OK returned, the instance left as it was (terminated) */
#else
    int me = m->me;
    defaults(m);
    m->me = me;
#endif
    return fmi2OK;
}

#define GETTERS (M(S_INIT) | M(S_STEP) | M(S_TERMINATED) | M(S_ERROR) | M(S_EVENT) | M(S_CONT))
static double derivative(Model *m)
{
    m->evaluations++;
#ifdef DEFECT_HISTORY_DERIVATIVES
    return m->p * m->u + 1e-3 * (double)m->evaluations; /* each call a little more */
#else
    return m->p * m->u;
#endif
}
fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Real v[])
{
    ENTER(GETTERS, "fmi2GetReal")
#ifdef DEFECT_HANG_GET
    if (m->state == S_STEP && m->t > 0.1)
        for (volatile int spin = 1; spin;) {}
#endif
    for (size_t i = 0; i < n; i++) {
#ifdef DEFECT_REFUSED_READ
        if (vr[i] == 3 && m->state == S_STEP) /* a parameter's value refused after init */
            return fail(m, "fmi2GetReal: p cannot be read now");
#endif
        if (vr[i] == 0)
            v[i] = m->x;
        else if (vr[i] == 1)
            v[i] = m->u;
        else if (vr[i] == 3)
            v[i] = m->p;
        else if (vr[i] == 4)
            v[i] = derivative(m);
        else
            return fail(m, "fmi2GetReal: unknown value reference");
    }
    return fmi2OK;
}
fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Real v[])
{
    ENTER(M(S_INSTANTIATED) | M(S_INIT) | M(S_STEP) | M(S_EVENT) | M(S_CONT), "fmi2SetReal")
    for (size_t i = 0; i < n; i++) {
        if (!isfinite(v[i])) return fail(m, "fmi2SetReal: expected a finite number");
        if (vr[i] == 1)
            m->u = v[i];
        else if (vr[i] == 3 && m->state != S_STEP && m->state != S_EVENT && m->state != S_CONT)
            m->p = v[i];
#ifdef DEFECT_UNKNOWN_VR
        else
            continue; /* anything else is taken silently */
#else
        else
            return fail(m, "fmi2SetReal: not a settable Real value reference");
#endif
    }
    return fmi2OK;
}
fmi2Status fmi2GetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Integer v[])
{
    ENTER(GETTERS, "fmi2GetInteger")
    for (size_t i = 0; i < n; i++) {
#ifdef DEFECT_WRONG_TYPE
        v[i] = m->k; /* any reference reads as k */
#else
        if (vr[i] != 2) return fail(m, "fmi2GetInteger: unknown value reference");
        v[i] = m->k;
#endif
    }
    return fmi2OK;
}
fmi2Status fmi2SetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                          const fmi2Integer v[])
{
    ENTER(M(S_INSTANTIATED) | M(S_INIT), "fmi2SetInteger")
    for (size_t i = 0; i < n; i++) {
        if (vr[i] != 2) return fail(m, "fmi2SetInteger: unknown value reference");
        m->k = v[i];
    }
    return fmi2OK;
}
#define NONE(name, T)                                                                \
    fmi2Status name(fmi2Component c, const fmi2ValueReference vr[], size_t n, T v[]) \
    {                                                                                \
        (void)vr;                                                                    \
        (void)v;                                                                     \
        ENTER(GETTERS | M(S_INSTANTIATED), #name)                                    \
        return n ? fail(m, #name ": no such variables") : fmi2OK;                    \
    }
NONE(fmi2GetBoolean, fmi2Boolean)
NONE(fmi2GetString, fmi2String)
NONE(fmi2SetBoolean, const fmi2Boolean)
NONE(fmi2SetString, const fmi2String)

fmi2Status fmi2DoStep(fmi2Component c, fmi2Real t, fmi2Real h, fmi2Boolean b)
{
    (void)b;
#ifdef DEFECT_STEP_BEFORE_INIT
    ENTER(M(S_INSTANTIATED) | M(S_STEP), "fmi2DoStep")
    if (m->state == S_INSTANTIATED) return fmi2OK;
#elif defined(DEFECT_STEP_AFTER_TERMINATE)
    ENTER(M(S_STEP) | M(S_TERMINATED), "fmi2DoStep")
#else
    ENTER(M(S_STEP), "fmi2DoStep")
#endif
#ifndef DEFECT_ZERO_STEP
    if (!(h > 0)) return fail(m, "fmi2DoStep: communicationStepSize must be > 0");
#endif
#ifndef DEFECT_SKIPPED_POINT
    if (fabs(t - m->t) > 1e-12 * fmax(1.0, fabs(t)))
        return fail(m, "fmi2DoStep: unexpected currentCommunicationPoint");
#endif
#ifdef DEFECT_HANG
    if (t > 0.1)
        for (volatile int spin = 1; spin;) {}
#endif
#ifdef DEFECT_EXIT
    if (t > 0.1) exit(3); /* the FMU ends its host */
#endif
#ifdef DEFECT_SEGFAULT
    if (t > 0.1) *(volatile int *)0 = 1;
#endif
#ifdef DEFECT_NOISY /* 100 MB on stdout, once per process */
    static int said = 0;
    if (!said++) {
        static char line[1024];
        memset(line, 'x', sizeof line - 1);
        for (int i = 0; i < 100 * 1024; i++) puts(line);
        fflush(stdout);
    }
#endif
    m->x += h * m->p * m->u;
    m->t = t + h;
    return fmi2OK;
}
fmi2Status fmi2CancelStep(fmi2Component c)
{
    (void)c;
    return fmi2Error;
}

/* FMU states: a copy of the model, serialized with a tag and its size */
#define TAG "DEFECT01"
#define ANY_BUT_ERROR \
    (M(S_INSTANTIATED) | M(S_INIT) | M(S_STEP) | M(S_TERMINATED) | M(S_EVENT) | M(S_CONT))
fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *s)
{
    ENTER(ANY_BUT_ERROR, "fmi2GetFMUstate")
    if (*s == NULL) *s = malloc(sizeof(Model));
    if (*s == NULL) return fail(m, "out of memory");
    memcpy(*s, c, sizeof(Model));
    return fmi2OK;
}
fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate s)
{
    ENTER(ANY_BUT_ERROR, "fmi2SetFMUstate")
    if (s == NULL) return fail(m, "fmi2SetFMUstate: no state");
#ifndef DEFECT_STATE
    Model keep = *m;
    memcpy(m, s, sizeof(Model));
    m->cb = keep.cb; /* the instance's own callbacks, name and allocation */
    memcpy(m->name, keep.name, sizeof m->name);
    m->leak = keep.leak;
#endif
    return fmi2OK;
}
fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *s)
{
    (void)c;
    free(*s);
    *s = NULL;
    return fmi2OK;
}
fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate s, size_t *n)
{
    (void)c, (void)s;
    *n = 8 + sizeof(Model);
    return fmi2OK;
}
fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate s, fmi2Byte b[], size_t n)
{
    ENTER(GETTERS | M(S_INSTANTIATED), "fmi2SerializeFMUstate")
    if (n != 8 + sizeof(Model)) return fail(m, "fmi2SerializeFMUstate: wrong size");
    memcpy(b, TAG, 8);
    memcpy(b + 8, s, sizeof(Model));
    return fmi2OK;
}
fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte b[], size_t n, fmi2FMUstate *s)
{
    ENTER(GETTERS | M(S_INSTANTIATED), "fmi2DeSerializeFMUstate")
#ifndef DEFECT_GARBAGE_STATE
    if (n != 8 + sizeof(Model) || memcmp(b, TAG, 8) != 0)
        return fail(m, "fmi2DeSerializeFMUstate: not a state of this FMU");
#endif
    *s = calloc(1, sizeof(Model));
    if (*s == NULL) return fail(m, "out of memory");
    if (n >= 8) memcpy(*s, b + 8, n - 8 < sizeof(Model) ? n - 8 : sizeof(Model));
    return fmi2OK;
}

/* ---------------------------------------------------------------- Model Exchange */
fmi2Status fmi2EnterEventMode(fmi2Component c)
{
    ENTER(M(S_EVENT) | M(S_CONT), "fmi2EnterEventMode")
    m->state = S_EVENT;
    return fmi2OK;
}
fmi2Status fmi2NewDiscreteStates(fmi2Component c, fmi2EventInfo *e)
{
    ENTER(M(S_EVENT), "fmi2NewDiscreteStates")
    memset(e, 0, sizeof *e);
    return fmi2OK;
}
fmi2Status fmi2EnterContinuousTimeMode(fmi2Component c)
{
    ENTER(M(S_EVENT), "fmi2EnterContinuousTimeMode")
    m->state = S_CONT;
    return fmi2OK;
}
fmi2Status fmi2CompletedIntegratorStep(fmi2Component c, fmi2Boolean a, fmi2Boolean *enter,
                                       fmi2Boolean *term)
{
    ENTER(M(S_CONT), "fmi2CompletedIntegratorStep")
    (void)a;
    *enter = *term = fmi2False;
    return fmi2OK;
}
fmi2Status fmi2SetTime(fmi2Component c, fmi2Real t)
{
    ENTER(M(S_EVENT) | M(S_CONT), "fmi2SetTime")
    m->t = t;
    return fmi2OK;
}
fmi2Status fmi2SetContinuousStates(fmi2Component c, const fmi2Real x[], size_t n)
{
#ifdef DEFECT_SET_STATES_ANY_MODE
    ENTER(M(S_INIT) | M(S_EVENT) | M(S_CONT), "fmi2SetContinuousStates")
#else
    ENTER(M(S_CONT), "fmi2SetContinuousStates")
#endif
    if (n != 1) return fail(m, "fmi2SetContinuousStates: expected 1 state");
    m->x = x[0];
    return fmi2OK;
}
fmi2Status fmi2GetDerivatives(fmi2Component c, fmi2Real dx[], size_t n)
{
    ENTER(GETTERS, "fmi2GetDerivatives")
    if (n != 1) return fail(m, "fmi2GetDerivatives: expected 1 state");
    dx[0] = derivative(m);
    return fmi2OK;
}
fmi2Status fmi2GetEventIndicators(fmi2Component c, fmi2Real z[], size_t n)
{
    ENTER(GETTERS, "fmi2GetEventIndicators")
    (void)z;
    return n ? fail(m, "fmi2GetEventIndicators: there are none") : fmi2OK;
}
fmi2Status fmi2GetContinuousStates(fmi2Component c, fmi2Real x[], size_t n)
{
    ENTER(GETTERS, "fmi2GetContinuousStates")
    if (n != 1) return fail(m, "fmi2GetContinuousStates: expected 1 state");
    x[0] = m->x;
    return fmi2OK;
}
fmi2Status fmi2GetNominalsOfContinuousStates(fmi2Component c, fmi2Real x[], size_t n)
{
    ENTER(GETTERS | M(S_INSTANTIATED), "fmi2GetNominalsOfContinuousStates")
    if (n != 1) return fail(m, "fmi2GetNominalsOfContinuousStates: expected 1 state");
    x[0] = 1.0;
    return fmi2OK;
}
/* the partial derivatives of (der(x) vr 4, x vr 0) in (x vr 0, u vr 1) */
fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference z[], size_t nz,
                                        const fmi2ValueReference v[], size_t nv,
                                        const fmi2Real dv[], fmi2Real dz[])
{
    ENTER(GETTERS, "fmi2GetDirectionalDerivative")
    for (size_t i = 0; i < nz; i++) {
        dz[i] = 0.0;
        for (size_t j = 0; j < nv; j++) {
            double d;
            if (z[i] == 4 && v[j] == 1)
#ifdef DEFECT_WRONG_JACOBIAN
                d = 2.0 * m->p; /* twice the derivative */
#else
                d = m->p;
#endif
            else if ((z[i] == 4 || z[i] == 0) && (v[j] == 0 || v[j] == 1))
                d = z[i] == 0 && v[j] == 0 ? 1.0 : 0.0;
            else
                return fail(m, "fmi2GetDirectionalDerivative: not an unknown or a known");
            dz[i] += d * dv[j];
        }
    }
    return fmi2OK;
}

#define HAS_DIRECTIONAL_DERIVATIVE
#include "fmi2_unused.h" /* the status getters and derivatives neither FMU has */
