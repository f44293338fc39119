/* loop.c: see loop.h. */
#include "loop.h"

#include <stdarg.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi2FunctionTypes.h"

/* The FMUs' binaries: dlopen on POSIX (linux64), LoadLibrary on Windows (win64); with
   RACLOOP_LINKED the FMUs are linked into the program (source FMUs compiled with
   FMI2_FUNCTION_PREFIX=<model>_) and the program provides their functions by name. */
#if defined(RACLOOP_LINKED)
#define PLATFORM   "linux64"
#define LIB_SUFFIX ".so"
typedef void *Library;
void *racloop_linked_symbol(const char *model, const char *name);
#elif defined(_WIN32)
#include <windows.h>
#define PLATFORM   "win64"
#define LIB_SUFFIX ".dll"
typedef HMODULE Library;
static Library lib_open(const char *path) { return LoadLibraryA(path); }
static void *lib_sym(Library lib, const char *name)
{
    return (void *)(intptr_t)GetProcAddress(lib, name);
}
static void lib_close(Library lib) { FreeLibrary(lib); }
static const char *lib_error(void)
{
    static char msg[64];
    snprintf(msg, sizeof msg, "Windows error %lu", (unsigned long)GetLastError());
    return msg;
}
#else
#include <dlfcn.h>
#define PLATFORM   "linux64"
#define LIB_SUFFIX ".so"
typedef void *Library;
static Library lib_open(const char *path) { return dlopen(path, RTLD_NOW | RTLD_LOCAL); }
static void *lib_sym(Library lib, const char *name) { return dlsym(lib, name); }
static void lib_close(Library lib) { dlclose(lib); }
static const char *lib_error(void) { return dlerror(); }
#endif

#define MAX_FMUS  8
#define MAX_RECS  512
#define MAX_CONNS 64

typedef struct {
    char model[128], guid[128], dir[1024];
    Library lib;
    fmi2Component c;
    char last[512];           /* its last message at Warning or worse */
    char warned[1024];        /* this run's fmi2Warning messages, each once, one per line */
    fmi2CallbackFunctions cb; /* (outlives the instance; its environment is this Fmu) */
    fmi2InstantiateTYPE *Instantiate;
    fmi2FreeInstanceTYPE *FreeInstance;
    fmi2SetupExperimentTYPE *SetupExperiment;
    fmi2EnterInitializationModeTYPE *EnterInit;
    fmi2ExitInitializationModeTYPE *ExitInit;
    fmi2ResetTYPE *Reset;
    fmi2TerminateTYPE *Terminate;
    fmi2GetRealTYPE *GetReal;
    fmi2GetIntegerTYPE *GetInteger;
    fmi2GetBooleanTYPE *GetBoolean;
    fmi2SetRealTYPE *SetReal;
    fmi2SetIntegerTYPE *SetInteger;
    fmi2SetBooleanTYPE *SetBoolean;
    fmi2DoStepTYPE *DoStep;
    fmi2GetBooleanStatusTYPE *GetBooleanStatus;
    fmi2GetFMUstateTYPE *GetState;
    fmi2SetFMUstateTYPE *SetState;
    fmi2FreeFMUstateTYPE *FreeState;
    fmi2SerializedFMUstateSizeTYPE *StateSize;
    fmi2SerializeFMUstateTYPE *Serialize;
    fmi2DeSerializeFMUstateTYPE *Deserialize;
} Fmu;

struct RacLoop {
    int nf, runs;
    Fmu f[MAX_FMUS];
};

static void logger(fmi2ComponentEnvironment env, fmi2String instance, fmi2Status status,
                   fmi2String category, fmi2String message, ...)
{
    Fmu *f = (Fmu *)env;
    (void)instance, (void)category;
    if (f == NULL || status < fmi2Warning || message == NULL) return;
    snprintf(f->last, sizeof f->last, "%s", message);
    size_t used = strlen(f->warned), len = strlen(message);
    if (status == fmi2Warning && strstr(f->warned, message) == NULL &&
        used + len + 2 <= sizeof f->warned) {
        memcpy(f->warned + used, message, len);
        f->warned[used + len] = '\n';
        f->warned[used + len + 1] = '\0';
    }
}

static int fail(char *err, size_t n, const char *fmt, ...)
{
    va_list a;
    va_start(a, fmt);
    if (err != NULL && n > 0) vsnprintf(err, n, fmt, a);
    va_end(a);
    return -1;
}

#ifdef RACLOOP_LINKED
#define FIND(f, name) racloop_linked_symbol((f)->model, name)
#else
#define FIND(f, name) lib_sym((f)->lib, name)
#endif
#define SYM(f, field, name)                                                                     \
    do {                                                                                        \
        *(void **)(&(f)->field) = FIND(f, name);                                                \
        if ((f)->field == NULL) return fail(err, errlen, "%s: %s not found", (f)->model, name); \
    } while (0)

static int load(Fmu *f, char *err, size_t errlen)
{
    char path[1280];
    snprintf(path, sizeof path, "%.1023s/binaries/" PLATFORM "/%.127s" LIB_SUFFIX, f->dir,
             f->model);
#ifdef RACLOOP_LINKED
    (void)path; /* (nothing to load) */
#else
    f->lib = lib_open(path);
    if (f->lib == NULL) return fail(err, errlen, "cannot load %s: %s", path, lib_error());
#endif
    SYM(f, Instantiate, "fmi2Instantiate");
    SYM(f, FreeInstance, "fmi2FreeInstance");
    SYM(f, SetupExperiment, "fmi2SetupExperiment");
    SYM(f, EnterInit, "fmi2EnterInitializationMode");
    SYM(f, ExitInit, "fmi2ExitInitializationMode");
    SYM(f, Reset, "fmi2Reset");
    SYM(f, Terminate, "fmi2Terminate");
    SYM(f, GetReal, "fmi2GetReal");
    SYM(f, GetInteger, "fmi2GetInteger");
    SYM(f, GetBoolean, "fmi2GetBoolean");
    SYM(f, SetReal, "fmi2SetReal");
    SYM(f, SetInteger, "fmi2SetInteger");
    SYM(f, SetBoolean, "fmi2SetBoolean");
    SYM(f, DoStep, "fmi2DoStep");
    SYM(f, GetBooleanStatus, "fmi2GetBooleanStatus");
    SYM(f, GetState, "fmi2GetFMUstate");
    SYM(f, SetState, "fmi2SetFMUstate");
    SYM(f, FreeState, "fmi2FreeFMUstate");
    SYM(f, StateSize, "fmi2SerializedFMUstateSize");
    SYM(f, Serialize, "fmi2SerializeFMUstate");
    SYM(f, Deserialize, "fmi2DeSerializeFMUstate");
    return 0;
}

RacLoop *racloop_open(int nf, const char *const dirs[], const char *const models[],
                      const char *const guids[], char *err, size_t errlen)
{
    if (nf < 1 || nf > MAX_FMUS) {
        fail(err, errlen, "expected 1 to %d FMUs, got %d", MAX_FMUS, nf);
        return NULL;
    }
    RacLoop *L = (RacLoop *)calloc(1, sizeof *L);
    if (L == NULL) return NULL;
    for (int i = 0; i < nf; i++) {
        Fmu *f = &L->f[i];
        snprintf(f->dir, sizeof f->dir, "%s", dirs[i]);
        snprintf(f->model, sizeof f->model, "%s", models[i]);
        snprintf(f->guid, sizeof f->guid, "%s", guids[i]);
        if (load(f, err, errlen) != 0) {
            racloop_close(L);
            return NULL;
        }
        L->nf = i + 1;
        char uri[1100];
        snprintf(uri, sizeof uri, "file://%.1023s/resources", f->dir);
        f->cb.logger = logger;
        f->cb.allocateMemory = calloc;
        f->cb.freeMemory = free;
        f->cb.componentEnvironment = f;
        f->c =
            f->Instantiate(f->model, fmi2CoSimulation, f->guid, uri, &f->cb, fmi2False, fmi2False);
        if (f->c == NULL) {
            fail(err, errlen, "%s: fmi2Instantiate failed: %s", f->model, f->last);
            racloop_close(L);
            return NULL;
        }
    }
    return L;
}

size_t racloop_warnings(const RacLoop *L, char *buf, size_t n)
{
    size_t k = 0;
    if (n == 0) return 0;
    buf[0] = '\0';
    for (int i = 0; i < L->nf; i++) {
        size_t len = strlen(L->f[i].warned);
        if (k + len + 1 > n) break;
        memcpy(buf + k, L->f[i].warned, len + 1);
        k += len;
    }
    return k;
}

void racloop_close(RacLoop *L)
{
    if (L == NULL) return;
    for (int i = 0; i < L->nf; i++) {
        if (L->f[i].c != NULL) L->f[i].FreeInstance(L->f[i].c);
#ifndef RACLOOP_LINKED
        if (L->f[i].lib != NULL) lib_close(L->f[i].lib);
#endif
    }
    free(L);
}

#define CALL(f, call, what, t)                                                                \
    do {                                                                                      \
        fmi2Status st_ = (call);                                                              \
        if (st_ != fmi2OK)                                                                    \
            return fail(err, errlen, "%s: %s at t = %.6g returned status %d: %s", (f)->model, \
                        what, t, (int)st_, (f)->last);                                        \
    } while (0)

static int round_trip_states(RacLoop *L, double t, char *err, size_t errlen)
{
    for (int i = 0; i < L->nf; i++) {
        Fmu *f = &L->f[i];
        fmi2FMUstate s = NULL, back = NULL;
        size_t n = 0;
        CALL(f, f->GetState(f->c, &s), "fmi2GetFMUstate", t);
        CALL(f, f->StateSize(f->c, s, &n), "fmi2SerializedFMUstateSize", t);
        fmi2Byte *bytes = (fmi2Byte *)malloc(n);
        if (bytes == NULL) return fail(err, errlen, "out of memory");
        fmi2Status a = f->Serialize(f->c, s, bytes, n);
        fmi2Status b = a == fmi2OK ? f->Deserialize(f->c, bytes, n, &back) : a;
        free(bytes);
        CALL(f, b, "fmi2SerializeFMUstate/fmi2DeSerializeFMUstate", t);
        CALL(f, f->SetState(f->c, back), "fmi2SetFMUstate", t);
        CALL(f, f->FreeState(f->c, &s), "fmi2FreeFMUstate", t);
        CALL(f, f->FreeState(f->c, &back), "fmi2FreeFMUstate", t);
    }
    return 0;
}

long racloop_run(RacLoop *L, double t0, double h, long n, int nc, const int conns[], int np,
                 const int pfmu[], const unsigned pvr[], const int pkind[], const double pval[],
                 int nr, const int rfmu[], const unsigned rvr[], const int rkind[], double out[],
                 int flags, double *diverged_at, char *err, size_t errlen)
{
    const int round_trip = flags & RACLOOP_ROUND_TRIP, jacobi = flags & RACLOOP_JACOBI;
    /* where column j of point k goes: out[k * rs + j * cs] */
    const long rs = (flags & RACLOOP_COLUMNS) ? 1 : 1 + nr,
               cs = (flags & RACLOOP_COLUMNS) ? n + 1 : 1;
    double cval[MAX_CONNS];
    if (nc > MAX_CONNS)
        return fail(err, errlen, "expected at most %d connections, got %d", MAX_CONNS, nc);
    if (nr > MAX_RECS)
        return fail(err, errlen, "expected at most %d records, got %d", MAX_RECS, nr);
    double t = t0;
    int used = L->runs++; /* (counted before any call: a run that fails still resets next) */
    for (int i = 0; i < L->nf; i++) {
        Fmu *f = &L->f[i];
        f->last[0] = f->warned[0] = '\0';
        if (used) CALL(f, f->Reset(f->c), "fmi2Reset", t);
        CALL(f, f->SetupExperiment(f->c, fmi2False, 0.0, t0, fmi2False, 0.0), "fmi2SetupExperiment",
             t);
        CALL(f, f->EnterInit(f->c), "fmi2EnterInitializationMode", t);
        for (int p = 0; p < np; p++) {
            if (pfmu[p] != i) continue;
            if (pkind[p] == 1) {
                fmi2Integer v = (fmi2Integer)pval[p];
                CALL(f, f->SetInteger(f->c, &pvr[p], 1, &v), "fmi2SetInteger", t);
            } else if (pkind[p] == 2) {
                fmi2Boolean v = pval[p] != 0.0 ? fmi2True : fmi2False;
                CALL(f, f->SetBoolean(f->c, &pvr[p], 1, &v), "fmi2SetBoolean", t);
            } else {
                CALL(f, f->SetReal(f->c, &pvr[p], 1, &pval[p]), "fmi2SetReal", t);
            }
        }
        CALL(f, f->ExitInit(f->c), "fmi2ExitInitializationMode", t);
    }
    /* the Real records grouped per FMU: one fmi2GetReal each per point; the Integer and
       Boolean ones (rkind 1, 2) read one by one */
    fmi2ValueReference gvr[MAX_FMUS][MAX_RECS];
    int gcol[MAX_FMUS][MAX_RECS], gn[MAX_FMUS], dj[MAX_RECS], nd = 0;
    double gval[MAX_RECS];
    memset(gn, 0, sizeof gn);
    for (int j = 0; j < nr; j++) {
        int i = rfmu[j];
        if (i < 0 || i >= L->nf) return fail(err, errlen, "record %d: no FMU %d", j, i);
        if (rkind[j] < 0 || rkind[j] > 2)
            return fail(err, errlen, "record %d: kind %d, expected 0, 1 or 2", j, rkind[j]);
        if (rkind[j] != 0) {
            dj[nd++] = j;
            continue;
        }
        gvr[i][gn[i]] = rvr[j];
        gcol[i][gn[i]++] = j;
    }
    *diverged_at = 0.0;
    for (long k = 0; k <= n; k++) {
        t = t0 + (double)k * h;
        if (jacobi && k > 0) { /* every source read first, then every destination set */
            for (int j = 0; j < nc; j++) {
                const int *c = &conns[4 * j];
                Fmu *src = &L->f[c[0]];
                fmi2ValueReference vf = (fmi2ValueReference)c[1];
                CALL(src, src->GetReal(src->c, &vf, 1, &cval[j]), "fmi2GetReal", t);
            }
            for (int j = 0; j < nc; j++) {
                const int *c = &conns[4 * j];
                Fmu *dst = &L->f[c[2]];
                fmi2ValueReference vt = (fmi2ValueReference)c[3];
                CALL(dst, dst->SetReal(dst->c, &vt, 1, &cval[j]), "fmi2SetReal", t);
            }
        } else {
            for (int j = 0; j < nc; j++) {
                const int *c = &conns[4 * j];
                Fmu *src = &L->f[c[0]], *dst = &L->f[c[2]];
                fmi2ValueReference vf = (fmi2ValueReference)c[1], vt = (fmi2ValueReference)c[3];
                double v;
                CALL(src, src->GetReal(src->c, &vf, 1, &v), "fmi2GetReal", t);
                CALL(dst, dst->SetReal(dst->c, &vt, 1, &v), "fmi2SetReal", t);
            }
        }
        double *row = &out[k * rs];
        row[0] = t;
        for (int i = 0; i < L->nf; i++) {
            if (!gn[i]) continue;
            Fmu *f = &L->f[i];
            CALL(f, f->GetReal(f->c, gvr[i], (size_t)gn[i], gval), "fmi2GetReal", t);
            for (int j = 0; j < gn[i]; j++) row[(1 + gcol[i][j]) * cs] = gval[j];
        }
        for (int d = 0; d < nd; d++) {
            const int j = dj[d];
            Fmu *f = &L->f[rfmu[j]];
            if (rkind[j] == 1) {
                fmi2Integer v = 0;
                CALL(f, f->GetInteger(f->c, &rvr[j], 1, &v), "fmi2GetInteger", t);
                row[(1 + j) * cs] = (double)v;
            } else {
                fmi2Boolean v = fmi2False;
                CALL(f, f->GetBoolean(f->c, &rvr[j], 1, &v), "fmi2GetBoolean", t);
                row[(1 + j) * cs] = v ? 1.0 : 0.0;
            }
        }
        if (k == n) break;
        if (round_trip && k == n / 2 && round_trip_states(L, t, err, errlen) != 0) return -1;
        for (int i = 0; i < L->nf; i++) {
            Fmu *f = &L->f[i];
            fmi2Status st = f->DoStep(f->c, t, h, fmi2True);
            if (st == fmi2Discard) {
                fmi2Boolean term = fmi2False;
                if (f->GetBooleanStatus(f->c, fmi2Terminated, &term) == fmi2OK && term) {
                    *diverged_at = t + h; /* the FMU ended the run: a result */
                    for (int m = 0; m < L->nf; m++) L->f[m].Terminate(L->f[m].c);
                    return k + 1;
                }
            }
            CALL(f, st, "fmi2DoStep", t);
        }
    }
    for (int i = 0; i < L->nf; i++)
        CALL(&L->f[i], L->f[i].Terminate(L->f[i].c), "fmi2Terminate", t);
    return n + 1;
}
