/*
 * racfmu_shim.c: the FMI 2.0 co-simulation binary of every racfmu pythonfmu FMU.
 *
 * A thin C layer between the host and pythonfmu 0.7.0's binary, which the FMU carries
 * beside it as binaries/linux64/<MODEL>_pythonfmu.so. It adds what pythonfmu cannot do:
 *
 *  - load libpython itself (RTLD_GLOBAL) when the host process has no Python in it,
 *    so a C host needs no LD_PRELOAD; refuse a host that runs another Python version;
 *  - check every call against the FMI 2.0 state machine ("fmi2DoStep must not be called
 *    in state Instantiated") and the communication points ("Expected
 *    currentCommunicationPoint = X, but was Y");
 *  - check value references, types, causality and variability against the
 *    modelDescription (a table generated at build time, shim_model.h), and values against
 *    declared min/max and finiteness, before anything reaches Python (all or nothing);
 *  - map a message that the Python slave logs at fmi2Error during a call to that call's
 *    return status (pythonfmu can only return fmi2OK, fmi2Discard or fmi2Fatal);
 *  - always give pythonfmu a logger and allocator (a host may pass NULL ones);
 *  - wrap FMU states: a state pointer or serialized state that this instance did not
 *    make is refused with fmi2Error instead of being dereferenced.
 *
 * Written for racfmu; compiled by racfmu.export.shim (flags: racfmu.export.toolchain).
 */
#define _GNU_SOURCE
#include <dlfcn.h>
#include <float.h>
#include <math.h>
#include <pthread.h>
#include <stdarg.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <wchar.h>

#include "fmi2Functions.h"

typedef enum { T_REAL, T_INTEGER, T_BOOLEAN, T_STRING } VarType;
typedef enum { C_PARAMETER, C_CALCULATED, C_INPUT, C_OUTPUT, C_LOCAL, C_INDEPENDENT } Causality;
typedef enum { V_CONSTANT, V_FIXED, V_TUNABLE, V_DISCRETE, V_CONTINUOUS } Variability;

typedef struct {
    fmi2ValueReference vr;
    VarType type;
    Causality causality;
    Variability variability;
    const char *name;
    int start_settable; /* initial exact or approx: settable before initialization ends */
    int has_min, has_max;
    double min, max;
} ShimVar;

/* SHIM_MODEL, SHIM_GUID, SHIM_LIBPYTHON, SHIM_PY_VERSION, SHIM_PYTHON_HOME, SHIM_VARS: the build
 * compiles each FMU with its own table (-DSHIM_MODEL_HEADER="shim_model.h"); the committed
 * example_model.h (the controller's, placeholders for the GUID and libpython) lets the file
 * read and compile on its own */
#ifndef SHIM_MODEL_HEADER
#define SHIM_MODEL_HEADER "example_model.h"
#endif
#include SHIM_MODEL_HEADER

#define N_VARS (sizeof SHIM_VARS / sizeof SHIM_VARS[0])

/* x as a user would write it: the fewest digits that read back as x (1e-06, not
   9.9999999999999995e-07) */
static const char *shortest(char *buf, double x)
{
    for (int p = 1; p < 17; p++) {
        snprintf(buf, 32, "%.*g", p, x);
        if (strtod(buf, NULL) == x) return buf;
    }
    snprintf(buf, 32, "%.17g", x);
    return buf;
}

/* ------------------------------------------------------------------ the inner binary */
typedef struct {
    fmi2InstantiateTYPE *Instantiate;
    fmi2FreeInstanceTYPE *FreeInstance;
    fmi2SetDebugLoggingTYPE *SetDebugLogging;
    fmi2SetupExperimentTYPE *SetupExperiment;
    fmi2EnterInitializationModeTYPE *EnterInitializationMode;
    fmi2ExitInitializationModeTYPE *ExitInitializationMode;
    fmi2TerminateTYPE *Terminate;
    fmi2ResetTYPE *Reset;
    fmi2GetRealTYPE *GetReal;
    fmi2GetIntegerTYPE *GetInteger;
    fmi2GetBooleanTYPE *GetBoolean;
    fmi2GetStringTYPE *GetString;
    fmi2SetRealTYPE *SetReal;
    fmi2SetIntegerTYPE *SetInteger;
    fmi2SetBooleanTYPE *SetBoolean;
    fmi2SetStringTYPE *SetString;
    fmi2GetFMUstateTYPE *GetFMUstate;
    fmi2SetFMUstateTYPE *SetFMUstate;
    fmi2FreeFMUstateTYPE *FreeFMUstate;
    fmi2SerializedFMUstateSizeTYPE *SerializedFMUstateSize;
    fmi2SerializeFMUstateTYPE *SerializeFMUstate;
    fmi2DeSerializeFMUstateTYPE *DeSerializeFMUstate;
    fmi2DoStepTYPE *DoStep;
} InnerApi;

static pthread_mutex_t load_lock = PTHREAD_MUTEX_INITIALIZER;
static InnerApi inner_api;
static int inner_loaded = 0;

static int load_error(char *err, size_t n, const char *fmt, ...)
{
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(err, n, fmt, ap);
    va_end(ap);
    return 0;
}

/* The home of the interpreter that pythonfmu starts in a host without Python. Embedded,
   Python derives its home from the host program's name searched on PATH: in a host with an
   empty environment (env -i PATH=/usr/bin:/bin) that is /usr/bin/python3, whose standard
   library is another Python's ("No module named 'math'"). When the host says nothing
   (no PYTHONHOME) and runs no Python yet, the home this FMU was built with is given to
   Py_SetPythonHome (nothing is written to the host's environment); when that home is
   gone, the error says so and names PYTHONHOME. */
static wchar_t python_home[4096];

static int set_python_home(char *err, size_t n)
{
    int (*initialized)(void) = (int (*)(void))dlsym(RTLD_DEFAULT, "Py_IsInitialized");
    void (*set_home)(const wchar_t *) =
        (void (*)(const wchar_t *))dlsym(RTLD_DEFAULT, "Py_SetPythonHome");
    const char *env = getenv("PYTHONHOME");
    if (initialized == NULL || initialized() || (env != NULL && env[0] != '\0') ||
        python_home[0] != L'\0')
        return 1; /* the host's Python, the host's PYTHONHOME, or set already */
    char landmark[4200];
    snprintf(landmark, sizeof landmark, "%s/lib/python%s/os.py", SHIM_PYTHON_HOME, SHIM_PY_VERSION);
    FILE *f = fopen(landmark, "r");
    if (f == NULL)
        return load_error(err, n,
                          "the Python home this FMU was built with (%s) is gone (no "
                          "%s): set PYTHONHOME to the prefix of a CPython %s",
                          SHIM_PYTHON_HOME, landmark, SHIM_PY_VERSION);
    fclose(f);
    if (set_home == NULL)
        return load_error(err, n,
                          "libpython %s has no Py_SetPythonHome: set PYTHONHOME to "
                          "%s",
                          SHIM_PY_VERSION, SHIM_PYTHON_HOME);
    if (mbstowcs(python_home, SHIM_PYTHON_HOME, sizeof python_home / sizeof python_home[0] - 1) ==
        (size_t)-1)
        return load_error(err, n, "the Python home %s is not a valid path here: set PYTHONHOME",
                          SHIM_PYTHON_HOME);
    set_home(python_home);
    return 1;
}

/* Python's symbols in the process: the host's own, else libpython loaded here. */
static int ensure_python(char *err, size_t n)
{
    const char *(*version)(void) = (const char *(*)(void))dlsym(RTLD_DEFAULT, "Py_GetVersion");
    if (version == NULL) {
        const char *env = getenv("RACFMU_LIBPYTHON");
        const char *tried[3] = {env, SHIM_LIBPYTHON, SHIM_LIBPYTHON_SONAME};
        char why[1024] = "";
        for (int i = 0; i < 3 && version == NULL; i++) {
            if (tried[i] == NULL || tried[i][0] == '\0') continue;
            if (dlopen(tried[i], RTLD_NOW | RTLD_GLOBAL) == NULL) {
                snprintf(why + strlen(why), sizeof why - strlen(why), " %s (%s);", tried[i],
                         dlerror());
                if (i == 0) break; /* an explicit RACFMU_LIBPYTHON that fails is an error */
                continue;
            }
            version = (const char *(*)(void))dlsym(RTLD_DEFAULT, "Py_GetVersion");
        }
        if (version == NULL)
            return load_error(err, n,
                              "cannot load libpython %s: tried%s set RACFMU_LIBPYTHON "
                              "to the path of libpython%s.so",
                              SHIM_PY_VERSION, why, SHIM_PY_VERSION);
    }
    const char *v = version();
    size_t k = strlen(SHIM_PY_VERSION);
    if (strncmp(v, SHIM_PY_VERSION, k) != 0 || (v[k] != '.' && v[k] != ' ' && v[k] != '\0'))
        return load_error(err, n,
                          "this FMU needs CPython %s, but the host process runs "
                          "Python %.20s",
                          SHIM_PY_VERSION, v);
    return set_python_home(err, n);
}

static int load_inner(char *err, size_t n)
{
    int ok = 1;
    pthread_mutex_lock(&load_lock);
    if (!inner_loaded) {
        Dl_info info;
        char path[4096];
        ok = 0;
        if (!dladdr((void *)&load_inner, &info) || info.dli_fname == NULL) {
            load_error(err, n, "cannot locate the FMU binary (dladdr failed)");
        } else if (ensure_python(err, n)) {
            const char *slash = strrchr(info.dli_fname, '/');
            size_t dir = slash ? (size_t)(slash - info.dli_fname + 1) : 0;
            snprintf(path, sizeof path, "%.*s%s_pythonfmu.so", (int)dir, info.dli_fname,
                     SHIM_MODEL);
            /* this binary stays loaded from now on (RTLD_NODELETE), as pythonfmu's, which
               is never unloaded, does anyway: the instance pool below outlives a host's
               dlclose, so a host that loads the FMU for every instance (fmpy's container)
               takes its instances back too */
            if (dlopen(info.dli_fname, RTLD_NOW | RTLD_NOLOAD | RTLD_NODELETE) == NULL) {
                load_error(err, n, "cannot keep %s loaded: %s", info.dli_fname, dlerror());
                pthread_mutex_unlock(&load_lock);
                return 0;
            }
            void *h = dlopen(path, RTLD_NOW | RTLD_LOCAL);
            if (h == NULL) {
                load_error(err, n, "cannot load %s: %s", path, dlerror());
            } else {
                ok = 1;
#define BIND(f)                                                             \
    if (ok && (inner_api.f = (fmi2##f##TYPE *)dlsym(h, "fmi2" #f)) == NULL) \
    ok = load_error(err, n, "fmi2" #f " missing in %s", path)
                BIND(Instantiate);
                BIND(FreeInstance);
                BIND(SetDebugLogging);
                BIND(SetupExperiment);
                BIND(EnterInitializationMode);
                BIND(ExitInitializationMode);
                BIND(Terminate);
                BIND(Reset);
                BIND(GetReal);
                BIND(GetInteger);
                BIND(GetBoolean);
                BIND(GetString);
                BIND(SetReal);
                BIND(SetInteger);
                BIND(SetBoolean);
                BIND(SetString);
                BIND(GetFMUstate);
                BIND(SetFMUstate);
                BIND(FreeFMUstate);
                BIND(SerializedFMUstateSize);
                BIND(SerializeFMUstate);
                BIND(DeSerializeFMUstate);
                BIND(DoStep);
#undef BIND
                inner_loaded = ok;
            }
        }
    }
    pthread_mutex_unlock(&load_lock);
    return ok;
}

/* ------------------------------------------------------------------ instances */
typedef enum { S_INSTANTIATED, S_INIT, S_STEP, S_FAILED, S_TERMINATED, S_ERROR } Mode;
static const char *MODE_NAMES[] = {"Instantiated", "InitializationMode", "StepComplete",
                                   "StepFailed",   "Terminated",         "Error"};

#define STATE_MAGIC 0x52414346u /* 'RACF' */
#define SER_MAGIC   "RACFMUS1"

typedef struct State {
    uint32_t magic;
    struct Instance *owner;
    fmi2FMUstate inner;
    Mode mode;
    double time;
    int time_known;
    int terminated;
    struct State *next;
} State;

typedef struct Instance {
    uint32_t magic;
    fmi2Component inner;
    fmi2CallbackFunctions host;
    fmi2CallbackFunctions own;
    char name[256];
    Mode mode;
    double time; /* the next expected communication point */
    int time_known;
    int terminated; /* the slave asked to end the simulation (fmi2Discard) */
    int logging_on;
    fmi2Status worst; /* worst status the slave logged during the current call */
    State *states;
    char *resources; /* the fmuResourceLocation the inner instance was made with */
    struct Instance *next_idle;
} Instance;

#define INSTANCE_MAGIC 0x52414349u /* 'RACI' */

/* The host's logger gets the message as its format string with every '%' doubled and no
 * arguments: right in hosts that format (as the standard says) and readable in hosts
 * that print the format as it is (fmpy's ctypes loggers without its proxy). */
static void forward(const Instance *s, fmi2Status status, const char *category, const char *msg)
{
    char esc[8192];
    size_t j = 0;
    for (size_t i = 0; msg[i] != '\0' && j + 2 < sizeof esc; i++) {
        if (msg[i] == '%') esc[j++] = '%';
        esc[j++] = msg[i];
    }
    esc[j] = '\0';
    s->host.logger(s->host.componentEnvironment, s->name, status, category, esc);
}

static void host_log(const Instance *s, fmi2Status status, const char *category, const char *fmt,
                     ...)
{
    char msg[2048];
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(msg, sizeof msg, fmt, ap);
    va_end(ap);
    if (s != NULL && s->host.logger != NULL) forward(s, status, category, msg);
}

/* The instance being instantiated by this thread: pythonfmu logs a failure of its
 * fmi2Instantiate with a NULL componentEnvironment. */
static __thread Instance *instantiating = NULL;

/* The logger pythonfmu's binary gets: remember the worst status, forward to the host. */
static void inner_logger(fmi2ComponentEnvironment env, fmi2String instance, fmi2Status status,
                         fmi2String category, fmi2String message, ...)
{
    Instance *s = env != NULL ? (Instance *)env : instantiating;
    char msg[4096];
    va_list ap;
    (void)instance;
    va_start(ap, message);
    vsnprintf(msg, sizeof msg, message ? message : "", ap);
    va_end(ap);
    if (s == NULL) return;
    if (status > s->worst && status != fmi2Pending) s->worst = status;
    if (s->host.logger != NULL && (s->logging_on || status != fmi2OK))
        forward(s, status, category ? category : "logAll", msg);
}

/* pythonfmu 0.7.0 says nothing when its fmi2Instantiate fails (a Python exception is
 * lost): import the modules the slave needs ourselves and report the first error. */
static void diagnose_python(char *out, size_t n)
{
    typedef void *(*obj_fn)(const char *);
    int (*is_init)(void) = (int (*)(void))dlsym(RTLD_DEFAULT, "Py_IsInitialized");
    int (*ensure)(void) = (int (*)(void))dlsym(RTLD_DEFAULT, "PyGILState_Ensure");
    void (*release)(int) = (void (*)(int))dlsym(RTLD_DEFAULT, "PyGILState_Release");
    obj_fn import = (obj_fn)dlsym(RTLD_DEFAULT, "PyImport_ImportModule");
    void (*fetch)(void **, void **, void **) =
        (void (*)(void **, void **, void **))dlsym(RTLD_DEFAULT, "PyErr_Fetch");
    void *(*str)(void *) = (void *(*)(void *))dlsym(RTLD_DEFAULT, "PyObject_Str");
    const char *(*utf8)(void *) = (const char *(*)(void *))dlsym(RTLD_DEFAULT, "PyUnicode_AsUTF8");
    void (*decref)(void *) = (void (*)(void *))dlsym(RTLD_DEFAULT, "Py_DecRef");
    void (*clear)(void) = (void (*)(void))dlsym(RTLD_DEFAULT, "PyErr_Clear");
    void *(*getattr)(void *, const char *) =
        (void *(*)(void *, const char *))dlsym(RTLD_DEFAULT, "PyObject_GetAttrString");
    snprintf(out, n, "pythonfmu 0.7.0 gives no reason");
    if (!is_init || !ensure || !release || !import || !fetch || !str || !utf8 || !decref ||
        !clear || !getattr || !is_init())
        return;
    int gil = ensure();
    /* the slave's own reason, recorded by racfmu.fmi.slave (if racfmu got that far) */
    void *support = import("racfmu.fmi.slave");
    if (support != NULL) {
        void *why = getattr(support, "LAST_INIT_ERROR");
        void *text = why ? str(why) : NULL;
        const char *msg = text ? utf8(text) : NULL;
        if (msg != NULL && strcmp(msg, "None") != 0) snprintf(out, n, "%s", msg);
        if (text) decref(text);
        if (why) decref(why);
        decref(support);
    }
    clear();
    const char *mods[] = {"numpy", "pythonfmu"};
    for (int i = 0; i < 2; i++) {
        void *m = import(mods[i]);
        if (m != NULL) {
            decref(m);
            continue;
        }
        void *type = NULL, *value = NULL, *tb = NULL;
        fetch(&type, &value, &tb);
        void *text = value ? str(value) : NULL;
        const char *msg = text ? utf8(text) : NULL;
        snprintf(out, n,
                 "the embedded Python cannot import %s (%s): put the site-packages "
                 "that hold numpy and pythonfmu on PYTHONPATH",
                 mods[i], msg ? msg : "?");
        if (text) decref(text);
        if (type) decref(type);
        if (value) decref(value);
        if (tb) decref(tb);
        clear();
        break;
    }
    release(gil);
}

static void *own_alloc(size_t n, size_t size) { return calloc(n, size); }
static void own_free(void *p) { free(p); }

#define ERR(s, ...) (host_log((s), fmi2Error, "logStatusError", __VA_ARGS__), fmi2Error)

static Instance *as_instance(fmi2Component c)
{
    Instance *s = (Instance *)c;
    return (s != NULL && s->magic == INSTANCE_MAGIC) ? s : NULL;
}

/* The status of a forwarded call: the inner status, raised to the worst logged one from
   Discard on (a logged warning, e.g. a step above h_max, is a message: the call stays OK, as
   in the native FMUs). */
static fmi2Status merged(Instance *s, fmi2Status inner)
{
    fmi2Status w = s->worst;
    s->worst = fmi2OK;
    if (inner == fmi2Fatal || w == fmi2Fatal) {
        s->mode = S_ERROR;
        return fmi2Fatal;
    }
    if (w >= fmi2Error) return fmi2Error;
    if (w == fmi2Warning) return inner;
    return inner > w ? inner : w;
}

static int allowed(Instance *s, const char *call, unsigned mask)
{
    if (mask & (1u << s->mode)) return 1;
    host_log(s, fmi2Error, "logStatusError", "%s must not be called in state %s%s", call,
             MODE_NAMES[s->mode],
             s->mode == S_ERROR ? " (after an error: call fmi2Reset or fmi2FreeInstance)" : "");
    return 0;
}

#define M(x) (1u << (x))
#define ANY (M(S_INSTANTIATED) | M(S_INIT) | M(S_STEP) | M(S_FAILED) | M(S_TERMINATED) | M(S_ERROR))

#define ENTER(c, call, mask)                       \
    Instance *s = as_instance(c);                  \
    if (s == NULL) return fmi2Error;               \
    if (!allowed(s, call, mask)) return fmi2Error; \
    s->worst = fmi2OK;

/* ------------------------------------------------------------------ variables */
static const ShimVar *find_var(fmi2ValueReference vr)
{
    size_t lo = 0, hi = N_VARS;
    while (lo < hi) {
        size_t mid = (lo + hi) / 2;
        if (SHIM_VARS[mid].vr == vr) return &SHIM_VARS[mid];
        if (SHIM_VARS[mid].vr < vr)
            lo = mid + 1;
        else
            hi = mid;
    }
    return NULL;
}

static const char *TYPE_NAMES[] = {"Real", "Integer", "Boolean", "String"};

static int check_refs(Instance *s, const char *call, const fmi2ValueReference vr[], size_t nvr,
                      const void *values, VarType type, int setting)
{
    if (nvr > 0 && (vr == NULL || values == NULL)) {
        host_log(s, fmi2Error, "logStatusError",
                 "%s: NULL value reference or value array "
                 "for %zu variables",
                 call, nvr);
        return 0;
    }
    for (size_t i = 0; i < nvr; i++) {
        const ShimVar *v = find_var(vr[i]);
        if (v == NULL || v->type != type) {
            host_log(s, fmi2Error, "logStatusError",
                     "%s: value reference %u is not a%s %s "
                     "variable of %s%s%s%s",
                     call, (unsigned)vr[i], type == T_INTEGER ? "n" : "", TYPE_NAMES[type],
                     SHIM_MODEL, v ? " (it is " : "", v ? v->name : "", v ? ")" : "");
            return 0;
        }
        if (!setting) continue;
        int ok;
        if (v->causality == C_INPUT)
            ok = s->mode != S_TERMINATED;
        else if (v->causality == C_PARAMETER && v->variability == V_TUNABLE)
            ok = 1;
        else if ((v->causality == C_PARAMETER && v->variability == V_FIXED) || v->start_settable)
            ok = s->mode == S_INSTANTIATED || s->mode == S_INIT;
        else
            ok = 0;
        if (!ok) {
            const char *why =
                v->causality == C_PARAMETER ? "is a fixed parameter: set it before "
                                              "fmi2ExitInitializationMode (or after fmi2Reset)"
                : v->causality == C_INPUT   ? "is an input: not settable after fmi2Terminate"
                : v->start_settable         ? "can be set only before fmi2ExitInitializationMode"
                                            : "is not settable (not an input or parameter)";
            host_log(s, fmi2Error, "logStatusError", "%s: %s %s", call, v->name, why);
            return 0;
        }
        double x = 0.0;
        if (type == T_REAL)
            x = ((const fmi2Real *)values)[i];
        else if (type == T_INTEGER)
            x = ((const fmi2Integer *)values)[i];
        else if (type == T_BOOLEAN) {
            fmi2Boolean b = ((const fmi2Boolean *)values)[i];
            if (b != fmi2True && b != fmi2False) {
                host_log(s, fmi2Error, "logStatusError",
                         "%s: %s: expected fmi2True (1) or "
                         "fmi2False (0), got %d",
                         call, v->name, (int)b);
                return 0;
            }
            continue;
        } else
            continue;
        /* +inf is a value only where the declared max is INF ("no limit", "never") */
        int inf_ok = v->has_max && isinf(v->max) && v->max > 0 && isinf(x) && x > 0;
        if (!isfinite(x) && !inf_ok) {
            host_log(s, fmi2Error, "logStatusError",
                     "%s: %s: expected a finite number%s, "
                     "got %g",
                     call, v->name, v->has_max && isinf(v->max) ? " or +inf" : "", x);
            return 0;
        }
        if ((v->has_min && x < v->min) || (v->has_max && x > v->max)) {
            char range[96], lo[32], hi[32], got[32];
            if (v->has_min && v->has_max)
                snprintf(range, sizeof range, "a value in [%s, %s]", shortest(lo, v->min),
                         shortest(hi, v->max));
            else if (v->has_min)
                snprintf(range, sizeof range, ">= %s", shortest(lo, v->min));
            else
                snprintf(range, sizeof range, "<= %s", shortest(hi, v->max));
            host_log(s, fmi2Error, "logStatusError", "%s: %s: expected %s, got %s", call, v->name,
                     range, shortest(got, x));
            return 0;
        }
    }
    return 1;
}

/* ------------------------------------------------------------------ the instance pool */
/* pythonfmu 0.7.0's fmi2Instantiate loses about 1.1 KB of Python objects each time (its
 * findClass keeps a list of the slave class's MRO and the reprs it matches), which its
 * fmi2Reset does not: it makes a new Python slave and keeps the class. So fmi2FreeInstance
 * keeps the inner instance (and this struct, whose address its logger's environment is) on a
 * short list, and an fmi2Instantiate with the same instanceName and fmuResourceLocation
 * takes it back through the inner fmi2Reset: what a new instance would be, with no loss per
 * cycle. At most POOL_MAX wait per loaded copy of the FMU; the others are freed. This binary
 * is kept loaded once it has loaded pythonfmu's (load_inner), which is never unloaded
 * anyway, so the list outlives a host's dlclose (fmpy's container loads its FMUs for every
 * instance). The waiting instances end with the process: at exit Python may be finalized
 * already, or held by another thread, and a call into it could crash or hang the exit. */
#define POOL_MAX 8
static pthread_mutex_t pool_lock = PTHREAD_MUTEX_INITIALIZER;
static Instance *idle = NULL;
static int n_idle = 0;

static void discard(Instance *s)
{
    if (s->inner != NULL) inner_api.FreeInstance(s->inner);
    free(s->resources);
    s->magic = 0;
    free(s);
}

/* An idle instance made with this name and resource location, taken off the list. */
static Instance *take_idle(const char *name, const char *resources)
{
    Instance *s = NULL;
    pthread_mutex_lock(&pool_lock);
    for (Instance **p = &idle; *p != NULL; p = &(*p)->next_idle) {
        if (strcmp((*p)->name, name) == 0 && strcmp((*p)->resources, resources) == 0) {
            s = *p;
            *p = s->next_idle;
            s->next_idle = NULL;
            n_idle--;
            break;
        }
    }
    pthread_mutex_unlock(&pool_lock);
    return s;
}

/* Keep s for a later fmi2Instantiate (1), or 0 when the list is full. */
static int keep_idle(Instance *s)
{
    int kept = 0;
    pthread_mutex_lock(&pool_lock);
    if (n_idle < POOL_MAX) {
        s->next_idle = idle;
        idle = s;
        n_idle++;
        kept = 1;
    }
    pthread_mutex_unlock(&pool_lock);
    return kept;
}

/* ------------------------------------------------------------------ FMI functions */
const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
const char *fmi2GetVersion(void) { return fmi2Version; }

fmi2Component fmi2Instantiate(fmi2String name, fmi2Type type, fmi2String guid, fmi2String resources,
                              const fmi2CallbackFunctions *functions, fmi2Boolean visible,
                              fmi2Boolean loggingOn)
{
    Instance tmp;
    memset(&tmp, 0, sizeof tmp);
    if (functions != NULL) tmp.host = *functions;
    snprintf(tmp.name, sizeof tmp.name, "%s", name ? name : SHIM_MODEL);
    if (name == NULL || name[0] == '\0') {
        host_log(&tmp, fmi2Error, "logStatusError",
                 "fmi2Instantiate: instanceName: expected "
                 "a non-empty string, got %s",
                 name ? "\"\"" : "NULL");
        return NULL;
    }
    if (type != fmi2CoSimulation) {
        host_log(&tmp, fmi2Error, "logStatusError",
                 "fmi2Instantiate: fmuType: expected "
                 "fmi2CoSimulation (1), got %d (%s supports co-simulation only)",
                 (int)type, SHIM_MODEL);
        return NULL;
    }
    if (guid == NULL || strcmp(guid, SHIM_GUID) != 0) {
        host_log(&tmp, fmi2Error, "logStatusError",
                 "fmi2Instantiate: fmuGUID: expected %s, "
                 "got %s",
                 SHIM_GUID, guid ? guid : "NULL");
        return NULL;
    }
    if (resources == NULL) {
        host_log(&tmp, fmi2Error, "logStatusError",
                 "fmi2Instantiate: fmuResourceLocation: "
                 "expected the file:// URI of the FMU's resources folder, got NULL");
        return NULL;
    }
    char err[2048];
    if (!load_inner(err, sizeof err)) {
        host_log(&tmp, fmi2Error, "logStatusError", "fmi2Instantiate: %s", err);
        return NULL;
    }
    Instance *s = take_idle(name, resources);
    if (s != NULL) { /* a freed instance of the same name: the inner fmi2Reset renews it */
        s->host = tmp.host;
        s->logging_on = loggingOn != fmi2False;
        s->mode = S_INSTANTIATED;
        s->time_known = 0;
        s->terminated = 0;
        s->worst = fmi2OK;
        s->magic = INSTANCE_MAGIC;
        instantiating = s;
        fmi2Status st = inner_api.Reset(s->inner);
        instantiating = NULL;
        if (st <= fmi2Warning && s->worst < fmi2Error) {
            s->worst = fmi2OK;
            return s;
        }
        discard(s); /* it did not renew: a new one below, as if there had been none */
    }
    s = (Instance *)calloc(1, sizeof *s);
    if (s == NULL) return NULL;
    *s = tmp;
    s->resources = strdup(resources);
    if (s->resources == NULL) {
        free(s);
        return NULL;
    }
    s->magic = INSTANCE_MAGIC;
    s->logging_on = loggingOn != fmi2False;
    s->own.logger = inner_logger;
    s->own.allocateMemory = own_alloc;
    s->own.freeMemory = own_free;
    s->own.componentEnvironment = s;
    s->mode = S_INSTANTIATED;
    instantiating = s;
    /* pythonfmu forwards nothing with logging off: the inner instance always logs, and this
       shim forwards what the host asked for (every non-OK message, OK ones when on) */
    s->inner = inner_api.Instantiate(name, type, guid, resources, &s->own, visible, fmi2True);
    instantiating = NULL;
    if (s->inner == NULL || s->worst >= fmi2Error) {
        char why[1024];
        diagnose_python(why, sizeof why);
        host_log(s, fmi2Error, "logStatusError",
                 "fmi2Instantiate: the Python slave of %s "
                 "failed to start: %s",
                 SHIM_MODEL, s->worst >= fmi2Error ? "see the message above" : why);
        discard(s);
        return NULL;
    }
    s->worst = fmi2OK;
    return s;
}

static void drop_state(Instance *s, State *st)
{
    State **p = &s->states;
    while (*p != NULL && *p != st) p = &(*p)->next;
    if (*p == st) *p = st->next;
    inner_api.FreeFMUstate(s->inner, &st->inner);
    st->magic = 0;
    free(st);
}

static void free_states(Instance *s)
{
    while (s->states != NULL) drop_state(s, s->states);
}

void fmi2FreeInstance(fmi2Component c)
{
    Instance *s = as_instance(c);
    if (s == NULL) return;
    free_states(s);
    s->magic = 0; /* (a stale pointer is refused while it waits) */
    s->host.logger = NULL;
    if (!keep_idle(s)) discard(s);
}

fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean on, size_t n,
                               const fmi2String categories[])
{
    ENTER(c, "fmi2SetDebugLogging", ANY)
    if (n > 0 && categories == NULL) return ERR(s, "fmi2SetDebugLogging: categories is NULL");
    s->logging_on = on != fmi2False;
    return merged(s, inner_api.SetDebugLogging(s->inner, fmi2True, n, categories));
}

fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean tolDefined, fmi2Real tol,
                               fmi2Real start, fmi2Boolean stopDefined, fmi2Real stop)
{
    ENTER(c, "fmi2SetupExperiment", M(S_INSTANTIATED))
    if (!isfinite(start))
        return ERR(s,
                   "fmi2SetupExperiment: startTime: expected a finite "
                   "number, got %g",
                   start);
    if (stopDefined && !(stop >= start))
        return ERR(s, "fmi2SetupExperiment: stopTime: expected >= startTime = %.17g, got %g", start,
                   stop);
    fmi2Status st =
        merged(s, inner_api.SetupExperiment(s->inner, tolDefined, tol, start, stopDefined, stop));
    if (st <= fmi2Warning) {
        s->time = start;
        s->time_known = 1;
    }
    return st;
}

fmi2Status fmi2EnterInitializationMode(fmi2Component c)
{
    ENTER(c, "fmi2EnterInitializationMode", M(S_INSTANTIATED))
    fmi2Status st = merged(s, inner_api.EnterInitializationMode(s->inner));
    if (st <= fmi2Warning) s->mode = S_INIT;
    return st;
}

fmi2Status fmi2ExitInitializationMode(fmi2Component c)
{
    ENTER(c, "fmi2ExitInitializationMode", M(S_INIT))
    fmi2Status st = merged(s, inner_api.ExitInitializationMode(s->inner));
    s->mode = st <= fmi2Warning ? S_STEP : S_ERROR;
    if (!s->time_known) {
        s->time = 0.0; /* fmi2SetupExperiment was not called: startTime 0 */
        s->time_known = 1;
    }
    return st;
}

fmi2Status fmi2Terminate(fmi2Component c)
{
    ENTER(c, "fmi2Terminate", M(S_STEP) | M(S_FAILED))
    fmi2Status st = merged(s, inner_api.Terminate(s->inner));
    if (st <= fmi2Warning) s->mode = S_TERMINATED;
    return st;
}

fmi2Status fmi2Reset(fmi2Component c)
{
    ENTER(c, "fmi2Reset", ANY)
    free_states(s);
    fmi2Status st = merged(s, inner_api.Reset(s->inner));
    if (st <= fmi2Warning) {
        s->mode = S_INSTANTIATED;
        s->time_known = 0;
        s->terminated = 0;
    } else {
        s->mode = S_ERROR;
    }
    return st;
}

#define GETTER(T, TY, TAG, GET)                                                                   \
    fmi2Status fmi2Get##T(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, TY value[]) \
    {                                                                                             \
        ENTER(c, "fmi2Get" #T, ANY) /* also in state Error, for diagnosis */                      \
        if (!check_refs(s, "fmi2Get" #T, vr, nvr, value, TAG, 0)) return fmi2Error;               \
        if (nvr == 0) return fmi2OK;                                                              \
        return merged(s, inner_api.GET(s->inner, vr, nvr, value));                                \
    }

GETTER(Real, fmi2Real, T_REAL, GetReal)
GETTER(Integer, fmi2Integer, T_INTEGER, GetInteger)
GETTER(Boolean, fmi2Boolean, T_BOOLEAN, GetBoolean)
GETTER(String, fmi2String, T_STRING, GetString)

#define SETTER(T, TY, TAG, SET)                                                         \
    fmi2Status fmi2Set##T(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,   \
                          const TY value[])                                             \
    {                                                                                   \
        ENTER(c, "fmi2Set" #T, M(S_INSTANTIATED) | M(S_INIT) | M(S_STEP) | M(S_FAILED)) \
        if (!check_refs(s, "fmi2Set" #T, vr, nvr, value, TAG, 1)) return fmi2Error;     \
        if (nvr == 0) return fmi2OK;                                                    \
        return merged(s, inner_api.SET(s->inner, vr, nvr, value));                      \
    }

SETTER(Real, fmi2Real, T_REAL, SetReal)
SETTER(Integer, fmi2Integer, T_INTEGER, SetInteger)
SETTER(Boolean, fmi2Boolean, T_BOOLEAN, SetBoolean)
SETTER(String, fmi2String, T_STRING, SetString)

fmi2Status fmi2DoStep(fmi2Component c, fmi2Real t, fmi2Real h, fmi2Boolean noSetPrior)
{
    ENTER(c, "fmi2DoStep", M(S_STEP))
    if (!(isfinite(h) && h > 0.0))
        return ERR(s, "fmi2DoStep: communicationStepSize: expected a finite number > 0, got %g", h);
    /* the point the master gives is the last one plus the last step, to a few ulps of the
       larger of the two times and the step (a master may compute t_k = t_0 + k h, or sum the
       steps, or convert integer nanoseconds): never a fraction of h */
    const double tol = 8.0 * DBL_EPSILON * fmax(fmax(fabs(t), fabs(s->time)), h);
    if (!isfinite(t) || fabs(t - s->time) > tol)
        return ERR(s,
                   "fmi2DoStep: Expected currentCommunicationPoint = %.16g, but was %.16g "
                   "(a step was skipped or repeated; restore an FMU state to go back)",
                   s->time, t);
    fmi2Status st = merged(s, inner_api.DoStep(s->inner, t, h, noSetPrior));
    if (st <= fmi2Warning) {
        s->time = t + h;
    } else if (st == fmi2Discard) {
        s->mode = S_FAILED; /* the slave ended the simulation: see fmi2Terminated */
        s->terminated = 1;
    }
    return st;
}

fmi2Status fmi2CancelStep(fmi2Component c)
{
    ENTER(c, "fmi2CancelStep", ANY)
    return ERR(s, "fmi2CancelStep: doStep never returns fmi2Pending (canRunAsynchronuously "
                  "is false)");
}

fmi2Status fmi2GetStatus(fmi2Component c, const fmi2StatusKind k, fmi2Status *v)
{
    ENTER(c, "fmi2GetStatus", ANY)
    (void)k, (void)v;
    return fmi2Discard; /* only meaningful after fmi2Pending, which never happens */
}

fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind k, fmi2Real *v)
{
    ENTER(c, "fmi2GetRealStatus", ANY)
    if (k != fmi2LastSuccessfulTime || v == NULL) return fmi2Discard;
    *v = s->time;
    return fmi2OK;
}

fmi2Status fmi2GetIntegerStatus(fmi2Component c, const fmi2StatusKind k, fmi2Integer *v)
{
    ENTER(c, "fmi2GetIntegerStatus", ANY)
    (void)k, (void)v;
    return fmi2Discard;
}

fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind k, fmi2Boolean *v)
{
    ENTER(c, "fmi2GetBooleanStatus", ANY)
    if (k != fmi2Terminated || v == NULL) return fmi2Discard;
    *v = s->terminated ? fmi2True : fmi2False;
    return fmi2OK;
}

fmi2Status fmi2GetStringStatus(fmi2Component c, const fmi2StatusKind k, fmi2String *v)
{
    ENTER(c, "fmi2GetStringStatus", ANY)
    (void)k, (void)v;
    return fmi2Discard;
}

/* ------------------------------------------------------------------ FMU states */
static State *find_state(Instance *s, fmi2FMUstate p)
{
    for (State *st = s->states; st != NULL; st = st->next)
        if ((void *)st == p) return st;
    return NULL;
}

static State *new_state(Instance *s, fmi2FMUstate inner)
{
    State *st = (State *)calloc(1, sizeof *st);
    if (st == NULL) return NULL;
    st->magic = STATE_MAGIC;
    st->owner = s;
    st->inner = inner;
    st->mode = s->mode;
    st->time = s->time;
    st->time_known = s->time_known;
    st->terminated = s->terminated;
    st->next = s->states;
    s->states = st;
    return st;
}

fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *out)
{
    ENTER(c, "fmi2GetFMUstate", ANY & ~M(S_ERROR))
    if (out == NULL) return ERR(s, "fmi2GetFMUstate: FMUstate pointer is NULL");
    State *old = NULL;
    if (*out != NULL && (old = find_state(s, *out)) == NULL)
        return ERR(s, "fmi2GetFMUstate: *FMUstate is neither NULL nor a state of this "
                      "instance");
    fmi2FMUstate inner = NULL;
    fmi2Status st = merged(s, inner_api.GetFMUstate(s->inner, &inner));
    if (st > fmi2Warning) return st;
    if (old != NULL) drop_state(s, old);
    State *w = new_state(s, inner);
    if (w == NULL) return ERR(s, "fmi2GetFMUstate: out of memory");
    *out = w;
    return st;
}

fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate p)
{
    ENTER(c, "fmi2SetFMUstate", ANY)
    State *st = find_state(s, p);
    if (st == NULL)
        return ERR(s,
                   "fmi2SetFMUstate: FMUstate %p was not made by fmi2GetFMUstate or "
                   "fmi2DeSerializeFMUstate of this instance (or was freed)",
                   p);
    fmi2Status r = merged(s, inner_api.SetFMUstate(s->inner, st->inner));
    if (r <= fmi2Warning) {
        s->mode = st->mode;
        s->time = st->time;
        s->time_known = st->time_known;
        s->terminated = st->terminated;
    }
    return r;
}

fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *p)
{
    ENTER(c, "fmi2FreeFMUstate", ANY)
    if (p == NULL || *p == NULL) return fmi2OK;
    State *st = find_state(s, *p);
    if (st == NULL)
        return ERR(s, "fmi2FreeFMUstate: FMUstate %p is not a state of this instance", *p);
    drop_state(s, st);
    *p = NULL;
    return fmi2OK;
}

/* Serialized: "RACFMUS1", guid (64 bytes, NUL padded), mode, time_known, terminated (u32 each),
 * time (double), inner size (u64), FNV-1a of the inner bytes (u64), the inner bytes. */
#define SER_HEAD (8 + 64 + 3 * 4 + 8 + 8 + 8)

static uint64_t fnv1a(const unsigned char *p, size_t n)
{
    uint64_t h = 1469598103934665603ull;
    for (size_t i = 0; i < n; i++) h = (h ^ p[i]) * 1099511628211ull;
    return h;
}

fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate p, size_t *size)
{
    ENTER(c, "fmi2SerializedFMUstateSize", ANY)
    State *st = find_state(s, p);
    if (st == NULL || size == NULL)
        return ERR(s,
                   "fmi2SerializedFMUstateSize: FMUstate %p is not a state of this "
                   "instance",
                   p);
    size_t n = 0;
    fmi2Status r = merged(s, inner_api.SerializedFMUstateSize(s->inner, st->inner, &n));
    if (r <= fmi2Warning) *size = SER_HEAD + n;
    return r;
}

fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate p, fmi2Byte bytes[], size_t size)
{
    ENTER(c, "fmi2SerializeFMUstate", ANY)
    State *st = find_state(s, p);
    if (st == NULL || bytes == NULL)
        return ERR(s, "fmi2SerializeFMUstate: FMUstate %p is not a state of this instance", p);
    size_t n = 0;
    fmi2Status r = merged(s, inner_api.SerializedFMUstateSize(s->inner, st->inner, &n));
    if (r > fmi2Warning) return r;
    if (size != SER_HEAD + n)
        return ERR(s, "fmi2SerializeFMUstate: size: expected %zu bytes, got %zu", SER_HEAD + n,
                   size);
    unsigned char *b = (unsigned char *)bytes;
    r = merged(s, inner_api.SerializeFMUstate(s->inner, st->inner, (fmi2Byte *)b + SER_HEAD, n));
    if (r > fmi2Warning) return r;
    uint32_t u[3] = {(uint32_t)st->mode, (uint32_t)st->time_known, (uint32_t)st->terminated};
    uint64_t len = n, sum = fnv1a(b + SER_HEAD, n);
    memset(b, 0, SER_HEAD);
    memcpy(b, SER_MAGIC, 8);
    strncpy((char *)b + 8, SHIM_GUID, 63);
    memcpy(b + 72, u, sizeof u);
    memcpy(b + 84, &st->time, 8);
    memcpy(b + 92, &len, 8);
    memcpy(b + 100, &sum, 8);
    return r;
}

fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte bytes[], size_t size,
                                   fmi2FMUstate *out)
{
    ENTER(c, "fmi2DeSerializeFMUstate", ANY)
    const unsigned char *b = (const unsigned char *)bytes;
    if (b == NULL || out == NULL || size < SER_HEAD || memcmp(b, SER_MAGIC, 8) != 0)
        return ERR(s,
                   "fmi2DeSerializeFMUstate: expected a state serialized by a racfmu FMU "
                   "(%zu bytes without its header)",
                   size);
    char guid[65] = {0};
    memcpy(guid, b + 8, 64);
    if (strcmp(guid, SHIM_GUID) != 0)
        return ERR(s, "fmi2DeSerializeFMUstate: state of FMU %s, expected one of %s (%s)", guid,
                   SHIM_MODEL, SHIM_GUID);
    uint32_t u[3];
    uint64_t len, sum;
    double time;
    memcpy(u, b + 72, sizeof u);
    memcpy(&time, b + 84, 8);
    memcpy(&len, b + 92, 8);
    memcpy(&sum, b + 100, 8);
    if (len != size - SER_HEAD || fnv1a(b + SER_HEAD, (size_t)len) != sum || u[0] > S_ERROR ||
        !isfinite(time))
        return ERR(s,
                   "fmi2DeSerializeFMUstate: state corrupted (length %zu, checksum or "
                   "header mismatch)",
                   size);
    fmi2FMUstate inner = NULL;
    fmi2Status r = merged(s, inner_api.DeSerializeFMUstate(s->inner, (const fmi2Byte *)b + SER_HEAD,
                                                           (size_t)len, &inner));
    if (r > fmi2Warning) return r;
    State *st = new_state(s, inner);
    if (st == NULL) return ERR(s, "fmi2DeSerializeFMUstate: out of memory");
    st->mode = (Mode)u[0];
    st->time_known = (int)u[1];
    st->terminated = (int)u[2];
    st->time = time;
    *out = st;
    return r;
}

/* ------------------------------------------------------------------ not supported */
fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference u[], size_t nu,
                                        const fmi2ValueReference z[], size_t nz,
                                        const fmi2Real dv[], fmi2Real dz[])
{
    ENTER(c, "fmi2GetDirectionalDerivative", ANY)
    (void)u, (void)nu, (void)z, (void)nz, (void)dv, (void)dz;
    return ERR(s, "fmi2GetDirectionalDerivative: not provided "
                  "(providesDirectionalDerivative is false)");
}

fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                       const fmi2Integer order[], const fmi2Real value[])
{
    ENTER(c, "fmi2SetRealInputDerivatives", ANY)
    (void)vr, (void)nvr, (void)order, (void)value;
    return ERR(s, "fmi2SetRealInputDerivatives: not supported (canInterpolateInputs is false)");
}

fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                        const fmi2Integer order[], fmi2Real value[])
{
    ENTER(c, "fmi2GetRealOutputDerivatives", ANY)
    (void)vr, (void)nvr, (void)order, (void)value;
    return ERR(s, "fmi2GetRealOutputDerivatives: not supported "
                  "(maxOutputDerivativeOrder is 0)");
}
