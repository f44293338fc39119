/*
 * loop.h: a Gauss-Seidel co-simulation loop over FMI 2.0 co-simulation FMUs, in C (POSIX:
 * linux64 binaries through dlopen; Windows: win64 DLLs through LoadLibrary).
 *
 * The scheme of racfmu.cosim (the Python master), for hosts that want the FMUs' own speed:
 * at each point t_k = t0 + k h every connection is evaluated in the order given (get the
 * source output, set the destination input), the recorded Reals are read, and every FMU
 * steps in the order given. Used by racfmu campaign (the native engine, through ctypes) and
 * by the C host of the tests (tests/c_host/loop_host.c). The FMUs are loaded once
 * (racloop_open) and reset between runs (racloop_run).
 */
#ifndef RACFMU_LOOP_H
#define RACFMU_LOOP_H

#include <stddef.h>

typedef struct RacLoop RacLoop;

/* Load and instantiate nf unzipped FMUs (folder, model identifier, guid each); NULL and a
   message in err on failure. */
RacLoop *racloop_open(int nf, const char *const dirs[], const char *const models[],
                      const char *const guids[], char *err, size_t errlen);

/* One run of n steps of size h from t0 (every instance reset first when it ran before).
 *   conns  nc rows of 4 ints: source FMU, source vr, destination FMU, destination vr
 *   params np parameters: FMU, vr, kind (0 Real, 1 Integer, 2 Boolean), value
 *   recs   nr values recorded at every point: FMU, vr, kind (0 Real, read by one fmi2GetReal
 *          per FMU; 1 Integer, 2 Boolean, each read on its own, as a double); out holds (n + 1) rows of 1 + nr
 *          doubles (time first), or with RACLOOP_COLUMNS the same 1 + nr columns one after
 *          the other, each of n + 1 doubles (column j of point k at out[j * (n + 1) + k])
 *   flags  RACLOOP_ROUND_TRIP: get, serialize, deserialize and set every FMU's state
 *          half-way; RACLOOP_JACOBI: after the first point, every connection's source is
 *          read before any destination is set (the exchange of libcosim and Ecos: a
 *          controller's output then reflects its inputs of the previous point); without it
 *          the connections go in their order (Gauss-Seidel: the controller's u at t_k
 *          reflects the plant's state at t_k). The first point is exchanged in order by
 *          both, as masters do at initialization; RACLOOP_COLUMNS: out column by column
 *          (each signal contiguous, what a reader of whole signals wants).
 * Returns the number of rows written (n + 1 for a complete run); fewer when an FMU ended
 * the run with Discard and terminated (then *diverged_at is the time it reached); -1 on an
 * error, with the call, the FMU and its last logged message in err. */
long racloop_run(RacLoop *L, double t0, double h, long n, int nc, const int conns[], int np,
                 const int pfmu[], const unsigned pvr[], const int pkind[], const double pval[],
                 int nr, const int rfmu[], const unsigned rvr[], const int rkind[], double out[],
                 int flags, double *diverged_at, char *err, size_t errlen);

#define RACLOOP_ROUND_TRIP 1
#define RACLOOP_JACOBI     2
#define RACLOOP_COLUMNS    4

/* The last run's fmi2Warning messages of every FMU, each once, one per line, in buf (at
   most n bytes with the terminating NUL; the FMUs whose lines do not fit are left out).
   Returns the length written. */
size_t racloop_warnings(const RacLoop *L, char *buf, size_t n);

/* Free every instance and unload the binaries. */
void racloop_close(RacLoop *L);

#endif
