/*
 * fmi2_unused.h: the FMI 2.0 co-simulation functions that the test FMUs of tests/c_fmu/ do
 * not implement (status getters: fmi2Discard; derivatives: fmi2Error). Included once at the
 * end of each FMU's source, after fmi2Functions.h.
 */
#define STATUS(name, T)                                            \
    fmi2Status name(fmi2Component c, const fmi2StatusKind k, T *v) \
    {                                                              \
        (void)c;                                                   \
        (void)k;                                                   \
        (void)v;                                                   \
        return fmi2Discard;                                        \
    }
STATUS(fmi2GetStatus, fmi2Status)
STATUS(fmi2GetRealStatus, fmi2Real)
STATUS(fmi2GetIntegerStatus, fmi2Integer)
STATUS(fmi2GetBooleanStatus, fmi2Boolean)
STATUS(fmi2GetStringStatus, fmi2String)

#ifndef HAS_DIRECTIONAL_DERIVATIVE
fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference a[], size_t b,
                                        const fmi2ValueReference d[], size_t e, const fmi2Real f[],
                                        fmi2Real g[])
{
    (void)c, (void)a, (void)b, (void)d, (void)e, (void)f, (void)g;
    return fmi2Error;
}
#endif
fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference a[], size_t b,
                                       const fmi2Integer d[], const fmi2Real e[])
{
    (void)c, (void)a, (void)b, (void)d, (void)e;
    return fmi2Error;
}
fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference a[], size_t b,
                                        const fmi2Integer d[], fmi2Real e[])
{
    (void)c, (void)a, (void)b, (void)d, (void)e;
    return fmi2Error;
}
