/*
 * loop_host: a closed-loop FMI 2.0 co-simulation host in C, with no Python in it.
 *
 * A command line over racfmu's C loop (fmu_src/c/loop/loop.c: the Gauss-Seidel scheme of
 * racfmu.cosim): at each point t_k = k h every connection is evaluated in the order given,
 * the recorded Reals are read, then every FMU steps in the order given. Used by the tests
 * (the native FMUs under valgrind, a host with an empty environment) and by make bench.
 *
 * usage: loop_host [options] STOP STEP FMUS... -- CONNECTIONS... -- [PARAMETERS...] -- [RECORDS...]
 *   FMUS         DIR:MODEL:GUID, the unzipped FMUs in stepping order
 *   CONNECTIONS  I.VR>J.VR, a Real output of FMU I to a Real input of FMU J (0-based)
 *   PARAMETERS   I.VR=VALUE (a Real), I.VR:=VALUE (an Integer) or I.VR?=VALUE (a Boolean,
 *                0 or 1), set in initialization mode
 *   RECORDS      I.VR, the Reals printed at every point
 * options: --cycles N  N times: load and instantiate, run, run again (after fmi2Reset), free
 *          --state     round-trip every FMU's state (get, serialize, deserialize, set, free)
 *                      half-way
 *          --quiet     print nothing but the last row
 * Prints "time,<I.VR>,..." and one row per point (%.17g); on stderr "loop_seconds=S" (the
 * first run of the last cycle). Exit status 0 on success, 1 on any failure, with one line on
 * stderr naming the call, the FMU and its last message.
 */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include "loop.h"

#define MAX_FMUS  8
#define MAX_ITEMS 256

static int nf, nc, np, nr;
static char dirs[MAX_FMUS][1024], models[MAX_FMUS][128], guids[MAX_FMUS][128];
static int conns[4 * MAX_ITEMS], pfmu[MAX_ITEMS], pkind[MAX_ITEMS], rfmu[MAX_ITEMS];
static unsigned pvr[MAX_ITEMS], rvr[MAX_ITEMS];
static const int rkind[MAX_ITEMS]; /* every record a Real */
static double pval[MAX_ITEMS];

static int bad(const char *what, const char *arg)
{
    fprintf(stderr, "loop_host: bad %s %s\n", what, arg);
    return 1;
}

int main(int argc, char **argv)
{
    int cycles = 1, flags = 0, quiet = 0, a = 1;
    for (; a < argc && strncmp(argv[a], "--", 2) == 0 && argv[a][2]; a++) {
        if (strcmp(argv[a], "--cycles") == 0 && a + 1 < argc)
            cycles = atoi(argv[++a]);
        else if (strcmp(argv[a], "--state") == 0)
            flags |= RACLOOP_ROUND_TRIP;
        else if (strcmp(argv[a], "--jacobi") == 0)
            flags |= RACLOOP_JACOBI;
        else if (strcmp(argv[a], "--quiet") == 0)
            quiet = 1;
        else
            return bad("option", argv[a]);
    }
    if (argc - a < 4) {
        fprintf(stderr, "usage: loop_host [--cycles N] [--state] [--jacobi] [--quiet] STOP STEP "
                        "DIR:MODEL:GUID... -- I.VR>J.VR... -- [I.VR=VALUE...] -- [I.VR...]\n");
        return 1;
    }
    double stop = atof(argv[a++]), h = atof(argv[a++]);
    int part = 0;
    for (; a < argc; a++) {
        const char *s = argv[a];
        if (strcmp(s, "--") == 0) {
            part++;
            continue;
        }
        if (part == 0 && nf < MAX_FMUS) {
            if (sscanf(s, "%1023[^:]:%127[^:]:%127s", dirs[nf], models[nf], guids[nf]) != 3)
                return bad("FMU", s);
            nf++;
        } else if (part == 1 && nc < MAX_ITEMS) {
            int *c = &conns[4 * nc];
            if (sscanf(s, "%d.%d>%d.%d", &c[0], &c[1], &c[2], &c[3]) != 4)
                return bad("connection", s);
            nc++;
        } else if (part == 2 && np < MAX_ITEMS) {
            pkind[np] = strstr(s, ":=") ? 1 : strstr(s, "?=") ? 2 : 0;
            const char *fmt = pkind[np] == 1   ? "%d.%u:=%lf"
                              : pkind[np] == 2 ? "%d.%u?=%lf"
                                               : "%d.%u=%lf";
            if (sscanf(s, fmt, &pfmu[np], &pvr[np], &pval[np]) != 3) return bad("parameter", s);
            np++;
        } else if (part == 3 && nr < MAX_ITEMS) {
            if (sscanf(s, "%d.%u", &rfmu[nr], &rvr[nr]) != 2) return bad("record", s);
            nr++;
        }
    }
    long n = (long)(stop / h + 0.5);
    double *out = (double *)malloc(sizeof(double) * (size_t)(n + 1) * (size_t)(1 + nr));
    if (out == NULL) return bad("size", "(out of memory)");
    const char *d[MAX_FMUS], *m[MAX_FMUS], *g[MAX_FMUS];
    for (int i = 0; i < nf; i++) d[i] = dirs[i], m[i] = models[i], g[i] = guids[i];
    char err[2048];
    double seconds = 0.0, diverged = 0.0;
    long rows = 0;
    for (int cyc = 0; cyc < cycles; cyc++) {
        RacLoop *L = racloop_open(nf, d, m, g, err, sizeof err);
        if (L == NULL) {
            fprintf(stderr, "loop_host: %s\n", err);
            return 1;
        }
        for (int run = 0; run < (cycles > 1 ? 2 : 1); run++) {
            struct timespec t0, t1;
            clock_gettime(CLOCK_MONOTONIC, &t0);
            rows = racloop_run(L, 0.0, h, n, nc, conns, np, pfmu, pvr, pkind, pval, nr, rfmu, rvr,
                               rkind, out, flags, &diverged, err, sizeof err);
            clock_gettime(CLOCK_MONOTONIC, &t1);
            if (rows < 0) {
                fprintf(stderr, "loop_host: %s\n", err);
                racloop_close(L);
                return 1;
            }
            if (run == 0)
                seconds =
                    (double)(t1.tv_sec - t0.tv_sec) + 1e-9 * (double)(t1.tv_nsec - t0.tv_nsec);
        }
        racloop_close(L);
    }
    printf("time");
    for (int j = 0; j < nr; j++) printf(",%d.%u", rfmu[j], rvr[j]);
    printf("\n");
    for (long k = quiet ? rows - 1 : 0; k < rows; k++) {
        const double *row = &out[k * (1 + nr)];
        printf("%.17g", row[0]);
        for (int j = 0; j < nr; j++) printf(",%.17g", row[1 + j]);
        printf("\n");
    }
    if (rows <= n)
        fprintf(stderr, "loop_host: the run ended at t = %.17g (an FMU ended it)\n", diverged);
    fprintf(stderr, "loop_seconds=%.9f\n", seconds);
    free(out);
    return 0;
}
