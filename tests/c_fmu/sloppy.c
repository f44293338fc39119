/*
 * sloppy: a tiny FMI 2.0 co-simulation FMU that breaks the standard on purpose, for
 * tests/test_battery.py. x' = u, output x, input u. It returns fmi2OK to everything:
 * unknown value references, wrong types, a doStep before initialization or after
 * fmi2Terminate, skipped communication points, non-finite inputs, garbage states.
 * Written for racfmu's tests; compiled by the test against fmpy's FMI 2.0 headers.
 */
#include <stdlib.h>
#include <string.h>

#include "fmi2Functions.h"

typedef struct {
    double x, u;
} Model;

const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
const char *fmi2GetVersion(void) { return fmi2Version; }

fmi2Component fmi2Instantiate(fmi2String n, fmi2Type t, fmi2String g, fmi2String r,
                              const fmi2CallbackFunctions *f, fmi2Boolean v, fmi2Boolean l)
{
    (void)n, (void)t, (void)g, (void)r, (void)f, (void)v, (void)l;
    return calloc(1, sizeof(Model));
}
void fmi2FreeInstance(fmi2Component c) { free(c); }
fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean o, size_t n, const fmi2String s[])
{
    (void)c, (void)o, (void)n, (void)s;
    return fmi2OK;
}
fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean a, fmi2Real b, fmi2Real d,
                               fmi2Boolean e, fmi2Real f)
{
    (void)c, (void)a, (void)b, (void)d, (void)e, (void)f;
    return fmi2OK;
}
fmi2Status fmi2EnterInitializationMode(fmi2Component c)
{
    (void)c;
    return fmi2OK;
}
fmi2Status fmi2ExitInitializationMode(fmi2Component c)
{
    (void)c;
    return fmi2OK;
}
fmi2Status fmi2Terminate(fmi2Component c)
{
    (void)c;
    return fmi2OK;
}
fmi2Status fmi2Reset(fmi2Component c)
{
    memset(c, 0, sizeof(Model));
    return fmi2OK;
}

fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Real v[])
{
    Model *m = (Model *)c;
    for (size_t i = 0; i < n; i++) v[i] = vr[i] == 0 ? m->x : m->u;
    return fmi2OK;
}
fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Real v[])
{
    Model *m = (Model *)c;
    for (size_t i = 0; i < n; i++)
        if (vr[i] == 1) m->u = v[i];
    return fmi2OK;
}
#define ANY_OK(name, T)                                                              \
    fmi2Status name(fmi2Component c, const fmi2ValueReference vr[], size_t n, T v[]) \
    {                                                                                \
        (void)c;                                                                     \
        (void)vr;                                                                    \
        (void)n;                                                                     \
        (void)v;                                                                     \
        return fmi2OK;                                                               \
    }
ANY_OK(fmi2GetInteger, fmi2Integer)
ANY_OK(fmi2GetBoolean, fmi2Boolean)
ANY_OK(fmi2GetString, fmi2String)
ANY_OK(fmi2SetInteger, const fmi2Integer)
ANY_OK(fmi2SetBoolean, const fmi2Boolean)
ANY_OK(fmi2SetString, const fmi2String)

fmi2Status fmi2DoStep(fmi2Component c, fmi2Real t, fmi2Real h, fmi2Boolean b)
{
    Model *m = (Model *)c;
    (void)t, (void)b;
    m->x += h * m->u;
    return fmi2OK;
}
fmi2Status fmi2CancelStep(fmi2Component c)
{
    (void)c;
    return fmi2OK;
}

/* states: a copy of the model; "deserializing" anything gives a state */
fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *s)
{
    if (*s == NULL) *s = malloc(sizeof(Model));
    memcpy(*s, c, sizeof(Model));
    return fmi2OK;
}
fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate s)
{
    memcpy(c, s, sizeof(Model));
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
    *n = sizeof(Model);
    return fmi2OK;
}
fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate s, fmi2Byte b[], size_t n)
{
    (void)c;
    memcpy(b, s, n < sizeof(Model) ? n : sizeof(Model));
    return fmi2OK;
}
fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte b[], size_t n, fmi2FMUstate *s)
{
    (void)c;
    *s = calloc(1, sizeof(Model));
    memcpy(*s, b, n < sizeof(Model) ? n : sizeof(Model));
    return fmi2OK;
}

#include "fmi2_unused.h" /* the status getters and derivatives neither FMU has */
