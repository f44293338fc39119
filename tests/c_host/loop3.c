/*
 * loop3.c: the C loop's API (fmu_src/c/loop/loop.h) over FMI 3.0 co-simulation FMUs.
 *
 * The Gauss-Seidel scheme of fmu_src/c/loop/loop.c, the same calls in FMI 3.0's words
 * (fmi3InstantiateCoSimulation, fmi3EnterInitializationMode with the start time,
 * fmi3Get/SetFloat64, fmi3DoStep's terminateSimulation flag for a run the FMU ended). Linked
 * with loop_host.c it gives a closed-loop FMI 3.0 host, which the tests compile for the
 * platforms FMI 2.0 has no name for (aarch64-linux, run under qemu-aarch64) and for FMI 3.0's
 * x86_64-windows (under wine64). Written for the tests: a test host, not a master we ship.
 */
#include "loop.h"

#include <stdarg.h>
#include <stdbool.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi3FunctionTypes.h"

#define MAX_FMUS 8
#define MAX_RECS 256

/* The binaries of the platform this host is compiled for. */
#ifdef _WIN32
#include <windows.h>
#define PLATFORM3  "x86_64-windows"
#define LIB_SUFFIX ".dll"
typedef HMODULE Library;
static Library lib_open(const char *path) { return LoadLibraryA(path); }
static void *lib_sym(Library lib, const char *name)
{
    return (void *)(intptr_t)GetProcAddress(lib, name);
}
static void lib_close(Library lib) { FreeLibrary(lib); }
static const char *lib_error(void) { return "LoadLibrary failed"; }
#else
#include <dlfcn.h>
#if defined(__aarch64__)
#define PLATFORM3 "aarch64-linux"
#else
#define PLATFORM3 "x86_64-linux"
#endif
#define LIB_SUFFIX ".so"
typedef void *Library;
static Library lib_open(const char *path) { return dlopen(path, RTLD_NOW | RTLD_LOCAL); }
static void *lib_sym(Library lib, const char *name) { return dlsym(lib, name); }
static void lib_close(Library lib) { dlclose(lib); }
static const char *lib_error(void) { return dlerror(); }
#endif

typedef struct {
    char model[128], token[128], dir[1024];
    Library lib;
    fmi3Instance c;
    char last[512];
    fmi3InstantiateCoSimulationTYPE *Instantiate;
    fmi3FreeInstanceTYPE *FreeInstance;
    fmi3EnterInitializationModeTYPE *EnterInit;
    fmi3ExitInitializationModeTYPE *ExitInit;
    fmi3ResetTYPE *Reset;
    fmi3TerminateTYPE *Terminate;
    fmi3GetFloat64TYPE *GetFloat64;
    fmi3SetFloat64TYPE *SetFloat64;
    fmi3SetInt32TYPE *SetInt32;
    fmi3SetBooleanTYPE *SetBoolean;
    fmi3DoStepTYPE *DoStep;
} Fmu;

struct RacLoop {
    int nf, runs;
    Fmu f[MAX_FMUS];
};

static int fail(char *err, size_t n, const char *fmt, ...)
{
    va_list a;
    va_start(a, fmt);
    if (err != NULL && n > 0) vsnprintf(err, n, fmt, a);
    va_end(a);
    return -1;
}

static void logger(fmi3InstanceEnvironment env, fmi3Status status, fmi3String category,
                   fmi3String message)
{
    (void)category;
    Fmu *f = (Fmu *)env;
    if (status >= fmi3Warning) snprintf(f->last, sizeof f->last, "%s", message);
}

#define SYM(f, field, name)                                                                     \
    do {                                                                                        \
        *(void **)(&(f)->field) = lib_sym((f)->lib, name);                                      \
        if ((f)->field == NULL) return fail(err, errlen, "%s: %s not found", (f)->model, name); \
    } while (0)

static int load(Fmu *f, char *err, size_t errlen)
{
    char path[1280];
    snprintf(path, sizeof path, "%.1023s/binaries/" PLATFORM3 "/%.127s" LIB_SUFFIX, f->dir,
             f->model);
    f->lib = lib_open(path);
    if (f->lib == NULL) return fail(err, errlen, "cannot load %s: %s", path, lib_error());
    SYM(f, Instantiate, "fmi3InstantiateCoSimulation");
    SYM(f, FreeInstance, "fmi3FreeInstance");
    SYM(f, EnterInit, "fmi3EnterInitializationMode");
    SYM(f, ExitInit, "fmi3ExitInitializationMode");
    SYM(f, Reset, "fmi3Reset");
    SYM(f, Terminate, "fmi3Terminate");
    SYM(f, GetFloat64, "fmi3GetFloat64");
    SYM(f, SetFloat64, "fmi3SetFloat64");
    SYM(f, SetInt32, "fmi3SetInt32");
    SYM(f, SetBoolean, "fmi3SetBoolean");
    SYM(f, DoStep, "fmi3DoStep");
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
        snprintf(f->token, sizeof f->token, "%s", guids[i]);
        if (load(f, err, errlen) != 0) {
            racloop_close(L);
            return NULL;
        }
        L->nf = i + 1;
        f->c = f->Instantiate(f->model, f->token, NULL, fmi3False, fmi3False, fmi3False, fmi3False,
                              NULL, 0, f, logger, NULL);
        if (f->c == NULL) {
            fail(err, errlen, "%s: fmi3InstantiateCoSimulation failed: %s", f->model, f->last);
            racloop_close(L);
            return NULL;
        }
    }
    return L;
}

void racloop_close(RacLoop *L)
{
    if (L == NULL) return;
    for (int i = 0; i < L->nf; i++) {
        if (L->f[i].c != NULL) L->f[i].FreeInstance(L->f[i].c);
        if (L->f[i].lib != NULL) lib_close(L->f[i].lib);
    }
    free(L);
}

#define CALL(f, call, what, t)                                                                \
    do {                                                                                      \
        fmi3Status st_ = (call);                                                              \
        if (st_ != fmi3OK)                                                                    \
            return fail(err, errlen, "%s: %s at t = %.6g returned status %d: %s", (f)->model, \
                        what, t, (int)st_, (f)->last);                                        \
    } while (0)

long racloop_run(RacLoop *L, double t0, double h, long n, int nc, const int conns[], int np,
                 const int pfmu[], const unsigned pvr[], const int pkind[], const double pval[],
                 int nr, const int rfmu[], const unsigned rvr[], const int rkind[], double out[],
                 int flags, double *diverged_at, char *err, size_t errlen)
{
    if (nr > MAX_RECS)
        return fail(err, errlen, "expected at most %d records, got %d", MAX_RECS, nr);
    for (int j = 0; j < nr; j++)
        if (rkind[j] != 0)
            return fail(err, errlen, "loop3: record %d: kind %d, expected 0 (Reals only)", j,
                        rkind[j]);
    if (flags & RACLOOP_ROUND_TRIP)
        return fail(err, errlen, "loop3: --state is not implemented (FMI 2.0 only)");
    if (flags & RACLOOP_JACOBI)
        return fail(err, errlen, "loop3: --jacobi is not implemented (FMI 2.0 only)");
    double t = t0;
    int used = L->runs++;
    for (int i = 0; i < L->nf; i++) {
        Fmu *f = &L->f[i];
        f->last[0] = '\0';
        if (used) CALL(f, f->Reset(f->c), "fmi3Reset", t);
        CALL(f, f->EnterInit(f->c, fmi3False, 0.0, t0, fmi3False, 0.0),
             "fmi3EnterInitializationMode", t);
        for (int p = 0; p < np; p++) {
            if (pfmu[p] != i) continue;
            if (pkind[p] == 1) {
                fmi3Int32 v = (fmi3Int32)pval[p];
                CALL(f, f->SetInt32(f->c, &pvr[p], 1, &v, 1), "fmi3SetInt32", t);
            } else if (pkind[p] == 2) {
                fmi3Boolean v = pval[p] != 0.0;
                CALL(f, f->SetBoolean(f->c, &pvr[p], 1, &v, 1), "fmi3SetBoolean", t);
            } else {
                CALL(f, f->SetFloat64(f->c, &pvr[p], 1, &pval[p], 1), "fmi3SetFloat64", t);
            }
        }
        CALL(f, f->ExitInit(f->c), "fmi3ExitInitializationMode", t);
    }
    *diverged_at = 0.0;
    const int w = 1 + nr;
    for (long k = 0; k <= n; k++) {
        t = t0 + (double)k * h;
        for (int j = 0; j < nc; j++) {
            const int *c = &conns[4 * j];
            Fmu *src = &L->f[c[0]], *dst = &L->f[c[2]];
            fmi3ValueReference vf = (fmi3ValueReference)c[1], vt = (fmi3ValueReference)c[3];
            double v;
            CALL(src, src->GetFloat64(src->c, &vf, 1, &v, 1), "fmi3GetFloat64", t);
            CALL(dst, dst->SetFloat64(dst->c, &vt, 1, &v, 1), "fmi3SetFloat64", t);
        }
        double *row = &out[k * w];
        row[0] = t;
        for (int j = 0; j < nr; j++) {
            Fmu *f = &L->f[rfmu[j]];
            fmi3ValueReference vr = (fmi3ValueReference)rvr[j];
            CALL(f, f->GetFloat64(f->c, &vr, 1, &row[1 + j], 1), "fmi3GetFloat64", t);
        }
        if (k == n) break;
        for (int i = 0; i < L->nf; i++) {
            Fmu *f = &L->f[i];
            fmi3Boolean event = false, terminate = false, early = false;
            fmi3Float64 reached = t;
            fmi3Status st = f->DoStep(f->c, t, h, fmi3True, &event, &terminate, &early, &reached);
            if (st == fmi3Discard && terminate) {
                *diverged_at = t + h; /* the FMU ended the run: a result */
                for (int m = 0; m < L->nf; m++) L->f[m].Terminate(L->f[m].c);
                return k + 1;
            }
            CALL(f, st, "fmi3DoStep", t);
        }
    }
    for (int i = 0; i < L->nf; i++)
        CALL(&L->f[i], L->f[i].Terminate(L->f[i].c), "fmi3Terminate", t);
    return n + 1;
}
