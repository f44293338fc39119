/*
 * loop_host: a closed-loop FMI 2.0 co-simulation host in C, with no Python in it.
 *
 * It couples any FMI 2.0 co-simulation FMUs by Gauss-Seidel, the scheme of racfmu.cosim:
 * at each communication point t_k = k h every connection is evaluated in the order given
 * (get the source output, set the destination input), the recorded outputs are printed,
 * then every FMU steps in the order given. Used by the tests (the native FMUs under
 * valgrind, a host with an empty environment) and by make bench (the fastest loop).
 *
 * usage: loop_host STOP STEP FMUS... -- CONNECTIONS... -- [PARAMETERS...] -- [RECORDS...]
 *   FMUS         DIR:MODEL:GUID, the unzipped FMUs in stepping order
 *   CONNECTIONS  I.VR>J.VR, a Real output of FMU I to a Real input of FMU J (0-based)
 *   PARAMETERS   I.VR=VALUE (a Real), I.VR:=VALUE (an Integer) or I.VR?=VALUE (a Boolean,
 *                0 or 1), set in initialization mode
 *   RECORDS      I.VR, the Reals printed at every point (none: only the last point)
 * options (before STOP): --cycles N   run N times: instantiate, run, reset, run, free
 *                        --state      round-trip every FMU's state (get, serialize,
 *                                     deserialize, set, free) half-way
 *                        --quiet      print nothing but the last row
 * Prints "time,<I.VR>,..." and one row per point (%.17g); on stderr "loop_seconds=S" (the
 * stepping loop's wall time, the last cycle). Exit status 0 on success, 1 on any status
 * other than fmi2OK, with one line on stderr naming the call.
 */
#include <dlfcn.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include "fmi2FunctionTypes.h"

#define MAX_FMUS 8
#define MAX_ITEMS 256

typedef struct {
    char dir[1024], model[128], guid[128];
    void *lib;
    fmi2Component c;
    fmi2InstantiateTYPE *Instantiate;
    fmi2FreeInstanceTYPE *FreeInstance;
    fmi2SetupExperimentTYPE *SetupExperiment;
    fmi2EnterInitializationModeTYPE *EnterInit;
    fmi2ExitInitializationModeTYPE *ExitInit;
    fmi2ResetTYPE *Reset;
    fmi2TerminateTYPE *Terminate;
    fmi2GetRealTYPE *GetReal;
    fmi2SetRealTYPE *SetReal;
    fmi2SetIntegerTYPE *SetInteger;
    fmi2SetBooleanTYPE *SetBoolean;
    fmi2DoStepTYPE *DoStep;
    fmi2GetFMUstateTYPE *GetState;
    fmi2SetFMUstateTYPE *SetState;
    fmi2FreeFMUstateTYPE *FreeState;
    fmi2SerializedFMUstateSizeTYPE *StateSize;
    fmi2SerializeFMUstateTYPE *Serialize;
    fmi2DeSerializeFMUstateTYPE *Deserialize;
} Fmu;

typedef struct { int from, to; fmi2ValueReference vf, vt; } Conn;
typedef struct { int fmu; fmi2ValueReference vr; int kind; double value; } Param; /* kind 0 Real, 1 Integer, 2 Boolean */
typedef struct { int fmu; fmi2ValueReference vr; } Rec;

static void logger(fmi2ComponentEnvironment env, fmi2String instance, fmi2Status status,
                   fmi2String category, fmi2String message, ...)
{
    (void)env;
    fprintf(stderr, "[%s] status %d %s: %s\n", instance, (int)status, category ? category : "",
            message);
}

static void fail(const char *what, const char *model, double t, int status)
{
    fprintf(stderr, "loop_host: %s of %s at t = %.17g returned status %d\n", what, model, t,
            status);
    exit(1);
}

#define CHECK(call, what, f, t)                       \
    do {                                              \
        fmi2Status st_ = (call);                      \
        if (st_ != fmi2OK) fail(what, (f)->model, t, (int)st_); \
    } while (0)

static void *sym(Fmu *f, const char *name)
{
    void *p = dlsym(f->lib, name);
    if (p == NULL) {
        fprintf(stderr, "loop_host: %s not found in %s\n", name, f->model);
        exit(1);
    }
    return p;
}

static void load(Fmu *f)
{
    char path[1280];
    snprintf(path, sizeof path, "%.1023s/binaries/linux64/%.127s.so", f->dir, f->model);
    f->lib = dlopen(path, RTLD_NOW | RTLD_LOCAL);
    if (f->lib == NULL) {
        fprintf(stderr, "loop_host: cannot load %s: %s\n", path, dlerror());
        exit(1);
    }
    f->Instantiate = (fmi2InstantiateTYPE *)sym(f, "fmi2Instantiate");
    f->FreeInstance = (fmi2FreeInstanceTYPE *)sym(f, "fmi2FreeInstance");
    f->SetupExperiment = (fmi2SetupExperimentTYPE *)sym(f, "fmi2SetupExperiment");
    f->EnterInit = (fmi2EnterInitializationModeTYPE *)sym(f, "fmi2EnterInitializationMode");
    f->ExitInit = (fmi2ExitInitializationModeTYPE *)sym(f, "fmi2ExitInitializationMode");
    f->Reset = (fmi2ResetTYPE *)sym(f, "fmi2Reset");
    f->Terminate = (fmi2TerminateTYPE *)sym(f, "fmi2Terminate");
    f->GetReal = (fmi2GetRealTYPE *)sym(f, "fmi2GetReal");
    f->SetReal = (fmi2SetRealTYPE *)sym(f, "fmi2SetReal");
    f->SetInteger = (fmi2SetIntegerTYPE *)sym(f, "fmi2SetInteger");
    f->SetBoolean = (fmi2SetBooleanTYPE *)sym(f, "fmi2SetBoolean");
    f->DoStep = (fmi2DoStepTYPE *)sym(f, "fmi2DoStep");
    f->GetState = (fmi2GetFMUstateTYPE *)sym(f, "fmi2GetFMUstate");
    f->SetState = (fmi2SetFMUstateTYPE *)sym(f, "fmi2SetFMUstate");
    f->FreeState = (fmi2FreeFMUstateTYPE *)sym(f, "fmi2FreeFMUstate");
    f->StateSize = (fmi2SerializedFMUstateSizeTYPE *)sym(f, "fmi2SerializedFMUstateSize");
    f->Serialize = (fmi2SerializeFMUstateTYPE *)sym(f, "fmi2SerializeFMUstate");
    f->Deserialize = (fmi2DeSerializeFMUstateTYPE *)sym(f, "fmi2DeSerializeFMUstate");
}

static int nf, nc, np, nr, quiet, round_trip;
static Fmu fmus[MAX_FMUS];
static Conn conns[MAX_ITEMS];
static Param params[MAX_ITEMS];
static Rec recs[MAX_ITEMS];
static fmi2CallbackFunctions callbacks = {logger, calloc, free, NULL, NULL};

static void init(double t0, double stop)
{
    for (int i = 0; i < nf; i++) {
        Fmu *f = &fmus[i];
        CHECK(f->SetupExperiment(f->c, fmi2False, 0.0, t0, fmi2True, stop), "fmi2SetupExperiment", f, t0);
        CHECK(f->EnterInit(f->c), "fmi2EnterInitializationMode", f, t0);
        for (int p = 0; p < np; p++) {
            if (params[p].fmu != i) continue;
            if (params[p].kind == 1) {
                fmi2Integer v = (fmi2Integer)params[p].value;
                CHECK(f->SetInteger(f->c, &params[p].vr, 1, &v), "fmi2SetInteger", f, t0);
            } else if (params[p].kind == 2) {
                fmi2Boolean v = params[p].value != 0.0 ? fmi2True : fmi2False;
                CHECK(f->SetBoolean(f->c, &params[p].vr, 1, &v), "fmi2SetBoolean", f, t0);
            } else {
                CHECK(f->SetReal(f->c, &params[p].vr, 1, &params[p].value), "fmi2SetReal", f, t0);
            }
        }
        CHECK(f->ExitInit(f->c), "fmi2ExitInitializationMode", f, t0);
    }
}

static void state_round_trip(double t)
{
    for (int i = 0; i < nf; i++) {
        Fmu *f = &fmus[i];
        fmi2FMUstate s = NULL, back = NULL;
        size_t n = 0;
        CHECK(f->GetState(f->c, &s), "fmi2GetFMUstate", f, t);
        CHECK(f->StateSize(f->c, s, &n), "fmi2SerializedFMUstateSize", f, t);
        fmi2Byte *bytes = (fmi2Byte *)malloc(n);
        CHECK(f->Serialize(f->c, s, bytes, n), "fmi2SerializeFMUstate", f, t);
        CHECK(f->Deserialize(f->c, bytes, n, &back), "fmi2DeSerializeFMUstate", f, t);
        CHECK(f->SetState(f->c, back), "fmi2SetFMUstate", f, t);
        CHECK(f->FreeState(f->c, &s), "fmi2FreeFMUstate", f, t);
        CHECK(f->FreeState(f->c, &back), "fmi2FreeFMUstate", f, t);
        free(bytes);
    }
}

/* one run from t0: returns the loop's wall time; prints the rows when print_rows */
static double run(double t0, double h, long n, int print_rows)
{
    double row[MAX_ITEMS];
    struct timespec a, b;
    clock_gettime(CLOCK_MONOTONIC, &a);
    for (long k = 0; k <= n; k++) {
        double t = t0 + (double)k * h;
        for (int j = 0; j < nc; j++) {
            double v;
            Fmu *src = &fmus[conns[j].from], *dst = &fmus[conns[j].to];
            CHECK(src->GetReal(src->c, &conns[j].vf, 1, &v), "fmi2GetReal", src, t);
            CHECK(dst->SetReal(dst->c, &conns[j].vt, 1, &v), "fmi2SetReal", dst, t);
        }
        if (print_rows || k == n) {
            for (int j = 0; j < nr; j++) {
                Fmu *f = &fmus[recs[j].fmu];
                CHECK(f->GetReal(f->c, &recs[j].vr, 1, &row[j]), "fmi2GetReal", f, t);
            }
            printf("%.17g", t);
            for (int j = 0; j < nr; j++) printf(",%.17g", row[j]);
            printf("\n");
        }
        if (k == n) break;
        if (round_trip && k == n / 2) state_round_trip(t);
        for (int i = 0; i < nf; i++)
            CHECK(fmus[i].DoStep(fmus[i].c, t, h, fmi2True), "fmi2DoStep", &fmus[i], t);
    }
    clock_gettime(CLOCK_MONOTONIC, &b);
    return (double)(b.tv_sec - a.tv_sec) + 1e-9 * (double)(b.tv_nsec - a.tv_nsec);
}

int main(int argc, char **argv)
{
    int cycles = 1, a = 1;
    for (; a < argc && strncmp(argv[a], "--", 2) == 0 && argv[a][2]; a++) {
        if (strcmp(argv[a], "--cycles") == 0 && a + 1 < argc) cycles = atoi(argv[++a]);
        else if (strcmp(argv[a], "--state") == 0) round_trip = 1;
        else if (strcmp(argv[a], "--quiet") == 0) quiet = 1;
        else { fprintf(stderr, "loop_host: unknown option %s\n", argv[a]); return 1; }
    }
    if (argc - a < 4) {
        fprintf(stderr, "usage: loop_host [--cycles N] [--state] [--quiet] STOP STEP "
                "DIR:MODEL:GUID... -- I.VR>J.VR... -- [I.VR=VALUE...] -- [I.VR...]\n");
        return 1;
    }
    double stop = atof(argv[a++]), h = atof(argv[a++]);
    int part = 0;
    for (; a < argc; a++) {
        if (strcmp(argv[a], "--") == 0) { part++; continue; }
        if (part == 0 && nf < MAX_FMUS) {
            Fmu *f = &fmus[nf++];
            if (sscanf(argv[a], "%1023[^:]:%127[^:]:%127s", f->dir, f->model, f->guid) != 3) {
                fprintf(stderr, "loop_host: bad FMU %s\n", argv[a]);
                return 1;
            }
        } else if (part == 1 && nc < MAX_ITEMS) {
            Conn *c = &conns[nc++];
            if (sscanf(argv[a], "%d.%u>%d.%u", &c->from, &c->vf, &c->to, &c->vt) != 4) {
                fprintf(stderr, "loop_host: bad connection %s\n", argv[a]);
                return 1;
            }
        } else if (part == 2 && np < MAX_ITEMS) {
            Param *p = &params[np++];
            p->kind = strstr(argv[a], ":=") ? 1 : strstr(argv[a], "?=") ? 2 : 0;
            const char *fmt = p->kind == 1 ? "%d.%u:=%lf" : p->kind == 2 ? "%d.%u?=%lf"
                                                                          : "%d.%u=%lf";
            if (sscanf(argv[a], fmt, &p->fmu, &p->vr, &p->value) != 3) {
                fprintf(stderr, "loop_host: bad parameter %s\n", argv[a]);
                return 1;
            }
        } else if (part == 3 && nr < MAX_ITEMS) {
            Rec *r = &recs[nr++];
            if (sscanf(argv[a], "%d.%u", &r->fmu, &r->vr) != 2) {
                fprintf(stderr, "loop_host: bad record %s\n", argv[a]);
                return 1;
            }
        }
    }
    long n = (long)(stop / h + 0.5);
    for (int i = 0; i < nf; i++) load(&fmus[i]);
    printf("time");
    for (int j = 0; j < nr; j++) printf(",%d.%u", recs[j].fmu, (unsigned)recs[j].vr);
    printf("\n");
    double seconds = 0.0;
    for (int cyc = 0; cyc < cycles; cyc++) {
        for (int i = 0; i < nf; i++) {
            char uri[1060];
            snprintf(uri, sizeof uri, "file://%.1023s/resources", fmus[i].dir);
            fmus[i].c = fmus[i].Instantiate(fmus[i].model, fmi2CoSimulation, fmus[i].guid, uri,
                                            &callbacks, fmi2False, fmi2False);
            if (fmus[i].c == NULL) fail("fmi2Instantiate", fmus[i].model, 0.0, -1);
        }
        int last = cyc == cycles - 1;
        init(0.0, stop);
        seconds = run(0.0, h, n, last && !quiet && nr > 0);
        for (int i = 0; i < nf; i++) {
            CHECK(fmus[i].Terminate(fmus[i].c), "fmi2Terminate", &fmus[i], stop);
            CHECK(fmus[i].Reset(fmus[i].c), "fmi2Reset", &fmus[i], stop);
        }
        if (cycles > 1) { /* and once more after the reset */
            init(0.0, stop);
            run(0.0, h, n, 0);
            for (int i = 0; i < nf; i++)
                CHECK(fmus[i].Terminate(fmus[i].c), "fmi2Terminate", &fmus[i], stop);
        }
        for (int i = 0; i < nf; i++) fmus[i].FreeInstance(fmus[i].c);
    }
    fprintf(stderr, "loop_seconds=%.9f\n", seconds);
    for (int i = 0; i < nf; i++) dlclose(fmus[i].lib);
    return 0;
}
