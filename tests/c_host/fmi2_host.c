/*
 * fmi2_host: a minimal FMI 2.0 co-simulation host in C, with no Python in it.
 *
 * It checks what the README tells the user of a non-Python host: the FMU's
 * binary loads libpython itself (no LD_PRELOAD), and the embedded interpreter
 * needs numpy on its path (PYTHONPATH).
 *
 * usage: fmi2_host DIR MODEL GUID STOP STEP OUT_VRS [VR=VALUE ...]
 *   DIR      the unzipped FMU
 *   MODEL    its model identifier (binaries/linux64/MODEL.so)
 *   GUID     the guid of its modelDescription.xml
 *   STOP     stop time [s]; STEP communication step [s], time = k * STEP
 *   OUT_VRS  comma-separated value references of the Reals to print
 *   VR=VALUE Reals set before initialization (parameters, inputs held)
 * Prints "time,<vr>,..." then one row per communication point, %.17g.
 * Exit status 0 on success, 1 on any FMI status other than fmi2OK or a load
 * failure, with one line on stderr saying which call failed.
 *
 * Compiled by tests/test_interop.py against the FMI 2.0 headers fmpy ships.
 */
#include <dlfcn.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi2FunctionTypes.h"

#define MAX_VARS 64

static void logger(fmi2ComponentEnvironment env, fmi2String instance, fmi2Status status,
                   fmi2String category, fmi2String message, ...)
{
    va_list args;
    (void)env;
    va_start(args, message);
    fprintf(stderr, "[%s] status %d %s: ", instance, (int)status, category ? category : "");
    vfprintf(stderr, message, args);
    fputc('\n', stderr);
    va_end(args);
}

static void *lookup(void *lib, const char *name)
{
    void *f = dlsym(lib, name);
    if (f == NULL) {
        fprintf(stderr, "fmi2_host: %s not found in the binary\n", name);
        exit(1);
    }
    return f;
}

static void check(fmi2Status status, const char *call, double t)
{
    if (status != fmi2OK) {
        fprintf(stderr, "fmi2_host: %s at t = %.17g returned status %d\n", call, t, (int)status);
        exit(1);
    }
}

static size_t parse_vrs(const char *text, fmi2ValueReference *vrs)
{
    size_t n = 0;
    const char *p = text;
    while (*p != '\0' && n < MAX_VARS) {
        char *end;
        vrs[n++] = (fmi2ValueReference)strtoul(p, &end, 10);
        p = (*end == ',') ? end + 1 : end;
        if (end == p && *end != '\0') break;
    }
    return n;
}

int main(int argc, char **argv)
{
    if (argc < 7) {
        fprintf(stderr, "usage: fmi2_host DIR MODEL GUID STOP STEP OUT_VRS [VR=VALUE ...]\n");
        return 2;
    }
    const char *dir = argv[1], *model = argv[2], *guid = argv[3];
    const double stop = atof(argv[4]), step = atof(argv[5]);
    fmi2ValueReference out[MAX_VARS];
    fmi2Real values[MAX_VARS];
    const size_t n_out = parse_vrs(argv[6], out);

    char path[4096], resources[4096];
    snprintf(path, sizeof path, "%s/binaries/linux64/%s.so", dir, model);
    snprintf(resources, sizeof resources, "file://%s/resources", dir);

    void *lib = dlopen(path, RTLD_NOW | RTLD_LOCAL);
    if (lib == NULL) {
        fprintf(stderr, "fmi2_host: cannot load %s: %s\n", path, dlerror());
        return 1;
    }
    fmi2InstantiateTYPE *instantiate = (fmi2InstantiateTYPE *)lookup(lib, "fmi2Instantiate");
    fmi2SetupExperimentTYPE *setup = (fmi2SetupExperimentTYPE *)lookup(lib, "fmi2SetupExperiment");
    fmi2EnterInitializationModeTYPE *enter =
        (fmi2EnterInitializationModeTYPE *)lookup(lib, "fmi2EnterInitializationMode");
    fmi2ExitInitializationModeTYPE *exit_init =
        (fmi2ExitInitializationModeTYPE *)lookup(lib, "fmi2ExitInitializationMode");
    fmi2SetRealTYPE *set_real = (fmi2SetRealTYPE *)lookup(lib, "fmi2SetReal");
    fmi2GetRealTYPE *get_real = (fmi2GetRealTYPE *)lookup(lib, "fmi2GetReal");
    fmi2DoStepTYPE *do_step = (fmi2DoStepTYPE *)lookup(lib, "fmi2DoStep");
    fmi2TerminateTYPE *terminate = (fmi2TerminateTYPE *)lookup(lib, "fmi2Terminate");
    fmi2FreeInstanceTYPE *free_instance = (fmi2FreeInstanceTYPE *)lookup(lib, "fmi2FreeInstance");

    fmi2CallbackFunctions callbacks = {logger, calloc, free, NULL, NULL};
    fmi2Component c =
        instantiate("host", fmi2CoSimulation, guid, resources, &callbacks, fmi2False, fmi2False);
    if (c == NULL) {
        fprintf(stderr, "fmi2_host: fmi2Instantiate returned NULL\n");
        return 1;
    }
    check(setup(c, fmi2False, 0.0, 0.0, fmi2True, stop), "fmi2SetupExperiment", 0.0);
    check(enter(c), "fmi2EnterInitializationMode", 0.0);
    for (int i = 7; i < argc; i++) {
        fmi2ValueReference vr = (fmi2ValueReference)strtoul(argv[i], NULL, 10);
        const char *eq = strchr(argv[i], '=');
        fmi2Real v = eq ? atof(eq + 1) : 0.0;
        check(set_real(c, &vr, 1, &v), "fmi2SetReal", 0.0);
    }
    check(exit_init(c), "fmi2ExitInitializationMode", 0.0);

    printf("time");
    for (size_t i = 0; i < n_out; i++) printf(",%u", out[i]);
    printf("\n");
    const long n_steps = (long)(stop / step + 0.5);
    for (long k = 0; k <= n_steps; k++) {
        const double t = k * step;
        check(get_real(c, out, n_out, values), "fmi2GetReal", t);
        printf("%.17g", t);
        for (size_t i = 0; i < n_out; i++) printf(",%.17g", values[i]);
        printf("\n");
        if (k < n_steps) check(do_step(c, t, step, fmi2True), "fmi2DoStep", t);
    }
    check(terminate(c), "fmi2Terminate", stop);
    free_instance(c);
    dlclose(lib);
    return 0;
}
