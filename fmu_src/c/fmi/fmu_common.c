/*
 * fmu_common.c: the FMI semantics racfmu's native FMUs share, whatever the standard's
 * version: the life cycle, the checks of every value set (type, causality, finiteness,
 * declared range), the communication-point check, lazy outputs, FMU states and their
 * serialization. The front ends (fmi2.c, fmi3.c) map their API onto these functions; the
 * model file (controller.c, plant.c, command.c) holds the equations.
 *
 * What a caller gets for bad input: ST_ERROR with one message naming the call, the
 * variable, what was expected and what was given; the instance keeps its state.
 */
#include "fmu_common.h"

/* the tolerance of a communication point or step, in units of the double epsilon of the
   larger of the time and the step (racfmu.runtime.common.POINT_ULPS) */
#define POINT_ULPS 8.0

#include <float.h>
#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

static const char *MODE_NAMES[] = {"Instantiated", "InitializationMode",
                                   "StepMode",     "Discarded (the simulation ended)",
                                   "Terminated",   "Error",
                                   "EventMode",    "ContinuousTimeMode"};

static void vlog(Instance *c, Status status, const char *fmt, va_list args)
{
    if (c == NULL || c->sink == NULL) return;
    if (status == ST_OK && !c->logging_on) return;
    char msg[2 * ERROR_LEN];
    vsnprintf(msg, sizeof msg, fmt, args);
    c->sink(c->front, (int)status,
            status >= ST_ERROR     ? "logStatusError"
            : status == ST_WARNING ? "logStatusWarning"
            : status == ST_DISCARD ? "logStatusDiscard"
                                   : "logAll",
            msg);
}

void fmu_log(Instance *c, Status status, const char *fmt, ...)
{
    va_list args;
    va_start(args, fmt);
    vlog(c, status, fmt, args);
    va_end(args);
}

Status fmu_error(Instance *c, const char *fmt, ...)
{
    va_list args;
    va_start(args, fmt);
    vlog(c, ST_ERROR, fmt, args);
    va_end(args);
    return ST_ERROR;
}

static void defaults(Snapshot *s)
{
    memset(s, 0, sizeof *s);
    for (int i = 0; i < N_VARS; i++) s->v[i] = VARS[i].start;
    s->mode = M_INSTANTIATED;
    s->stale = 1;
    s->locals_stale = 1;
}

Instance *fmu_new(const char *name, int fmi_version, int me, LogSink sink, void *front,
                  int logging_on)
{
    Instance *c = (Instance *)calloc(1, sizeof *c);
    if (c == NULL) return NULL;
    c->magic = INSTANCE_MAGIC;
    snprintf(c->name, sizeof c->name, "%s", name);
    c->sink = sink;
    c->front = front;
    c->logging_on = logging_on;
    c->fmi_version = fmi_version;
    c->me = me;
    defaults(&c->s);
    return c;
}

void fmu_free(Instance *c)
{
    if (c == NULL) return;
    while (c->states != NULL) fmu_free_state(c, c->states);
    c->magic = 0;
    free(c);
}

/* x as a user would write it: the fewest digits that read back as x (1e-06, not
   9.9999999999999995e-07) */
const char *fmu_shortest(char *buf, double x)
{
    for (int p = 1; p < 17; p++) {
        snprintf(buf, 32, "%.*g", p, x);
        if (strtod(buf, NULL) == x) return buf;
    }
    snprintf(buf, 32, "%.17g", x);
    return buf;
}

/* Back to the state after instantiation: every variable at its start value. The FMU states
   made so far stay valid (a master may restore one after a reset). */
void fmu_reset(Instance *c)
{
    defaults(&c->s);
    c->step_h = 0.0;
}

int fmu_allowed(Instance *c, const char *call, unsigned mask)
{
    if (mask & (1u << c->s.mode)) return 1;
    fmu_error(c, "%s must not be called in state %s%s", call, MODE_NAMES[c->s.mode],
              c->s.mode == M_ERROR ? " (after an error: reset or free the instance)" : "");
    return 0;
}

double fmu_limit(double value, double bound, double rate, int has_prev, double prev, double dt)
{
    double lo = -bound, hi = bound;
    if (has_prev && dt > 0) {
        double d = rate * dt;
        lo = fmax(lo, prev - d);
        hi = fmin(hi, prev + d);
    }
    return fmin(fmax(value, lo), hi);
}

const VarInfo *fmu_var(unsigned vr) { return vr < N_VARS ? &VARS[vr] : NULL; }

static const char *type_name(const Instance *c, VarType t)
{
    if (c->fmi_version == 3) return t == T_REAL ? "Float64" : t == T_INTEGER ? "Int32" : "Boolean";
    return t == T_REAL ? "Real" : t == T_INTEGER ? "Integer" : "Boolean";
}

int fmu_check_get(Instance *c, const char *call, unsigned vr, VarType type)
{
    const VarInfo *v = fmu_var(vr);
    if (v != NULL && v->type == type) return 1;
    fmu_error(c, "%s: value reference %u is not a%s %s variable of %s%s%s%s", call, vr,
              type == T_INTEGER ? "n" : "", type_name(c, type), MODEL_NAME, v ? " (it is " : "",
              v ? v->name : "", v ? ")" : "");
    return 0;
}

int fmu_check_set(Instance *c, const char *call, unsigned vr, VarType type, double x)
{
    if (!fmu_check_get(c, call, vr, type)) return 0;
    const VarInfo *v = &VARS[vr];
    Mode m = c->s.mode;
    /* outputs (initial exact): their start may be set before initialization ends; it is
       replaced by the computed value at exitInitializationMode */
    int ok = v->causality == C_INPUT   ? (m == M_INSTANTIATED || m == M_INIT || m == M_STEP ||
                                          m == M_EVENT || m == M_CONT)
             : v->causality == C_LOCAL ? 0
                                       : (m == M_INSTANTIATED || m == M_INIT);
    if (!ok) {
        fmu_error(
            c, "%s: %s %s", call, v->name,
            v->causality == C_PARAMETER
                ? "is a fixed parameter: set it before exitInitializationMode (or after reset)"
            : v->causality == C_INPUT ? "is an input: settable from instantiation until "
                                        "the simulation ends"
            : v->causality == C_LOCAL ? "is a local variable (a continuous state or its "
                                        "derivative): not settable (Model Exchange sets the "
                                        "states with SetContinuousStates)"
                                      : "is an output: its start can be set only before "
                                        "exitInitializationMode");
        return 0;
    }
    if (type == T_BOOLEAN) {
        if (x != 0.0 && x != 1.0) {
            fmu_error(c, "%s: %s: expected true (1) or false (0), got %g", call, v->name, x);
            return 0;
        }
        return 1;
    }
    /* +inf is a value only where the declared max is INF ("no limit", "never") */
    int inf_ok = v->has_max && isinf(v->max) && isinf(x) && x > 0;
    if (!isfinite(x) && !inf_ok) {
        fmu_error(c, "%s: %s: expected a finite number%s, got %g", call, v->name,
                  v->has_max && isinf(v->max) ? " or +inf" : "", x);
        return 0;
    }
    if ((v->has_min && x < v->min) || (v->has_max && x > v->max)) {
        char range[96], lo[32], hi[32], got[32];
        if (v->has_min && v->has_max)
            snprintf(range, sizeof range, "a value in [%s, %s]", fmu_shortest(lo, v->min),
                     fmu_shortest(hi, v->max));
        else if (v->has_min)
            snprintf(range, sizeof range, ">= %s", fmu_shortest(lo, v->min));
        else
            snprintf(range, sizeof range, "<= %s", fmu_shortest(hi, v->max));
        fmu_error(c, "%s: %s: expected %s, got %s", call, v->name, range, fmu_shortest(got, x));
        return 0;
    }
    return 1;
}

/* "r = 0.0872665, alpha = ..." for messages */
static void inputs_text(const Instance *c, char *buf, size_t n)
{
    buf[0] = '\0';
    size_t len = 0;
    for (int i = 0; i < N_INPUTS && len + 1 < n; i++)
        len += (size_t)snprintf(buf + len, n - len, "%s%s = %.6g", i ? ", " : "",
                                VARS[INPUT_VRS[i]].name, c->s.v[INPUT_VRS[i]]);
    if (N_INPUTS == 0) snprintf(buf, n, "(none)");
}

Status fmu_refresh(Instance *c, const char *call)
{
    Snapshot *s = &c->s;
    if (!s->stale || !s->configured) return ST_OK;
    double out[N_OUTPUTS > 0 ? N_OUTPUTS : 1];
    model_outputs(c, out);
    for (int i = 0; i < N_OUTPUTS; i++) {
        if (!isfinite(out[i])) {
            char given[256];
            inputs_text(c, given, sizeof given);
            return fmu_error(c,
                             "%s: %s: output %s: expected finite, got %g for the inputs "
                             "%s at step %lld",
                             c->name, call, VARS[OUTPUT_VRS[i]].name, out[i], given, s->steps);
        }
    }
    for (int i = 0; i < N_OUTPUTS; i++) s->v[OUTPUT_VRS[i]] = out[i];
    s->stale = 0;
    return ST_OK;
}

Status fmu_setup(Instance *c, const char *call, double start)
{
    if (!isfinite(start))
        return fmu_error(c, "%s: startTime: expected a finite number, got %g", call, start);
    c->s.start_time = c->s.time = start;
    c->s.time_known = 1;
    return ST_OK;
}

/* The step size a model integrates over: the one in force (prev) when h differs from it by
   no more than the communication-point tolerance, else h (racfmu.runtime.common
   .step_in_force: a master that steps by t_(k+1) - t_k, as fmusim does, hands steps an
   ulp of t off h; that is rounding, and the controller's maps over h are kept). */
static double fmu_step_in_force(double prev, double h, double t)
{
    if (prev > 0.0 && fabs(h - prev) <= POINT_ULPS * DBL_EPSILON * fmax(fabs(t), prev)) return prev;
    return h;
}

Status fmu_exit_init(Instance *c, const char *call)
{
    Snapshot *s = &c->s;
    c->step_h = 0.0;
    s->error[0] = '\0';
    if (!s->time_known) s->start_time = s->time = 0.0;
    s->time_known = 1;
    s->steps = 0;
    s->configured = 0;
    if (model_configure(c) != 0) {
        snprintf(s->error, sizeof s->error, "%s failed", call);
        s->mode = M_ERROR;
        return ST_ERROR;
    }
#ifdef MODEL_ME
    if (c->me && model_me_configure(c) != 0) {
        snprintf(s->error, sizeof s->error, "%s failed", call);
        s->mode = M_ERROR;
        return ST_ERROR;
    }
#endif
    s->configured = 1;
    s->stale = 1;
    s->locals_stale = 1;
    if (fmu_refresh(c, call) != ST_OK) {
        snprintf(s->error, sizeof s->error, "%s: the outputs are not finite", call);
        s->configured = 0;
        s->mode = M_ERROR;
        return ST_ERROR;
    }
    /* Model Exchange: initialization ends in event mode (FMI 2.0 3.2.2, FMI 3.0 3.2.3) */
    s->mode = c->me ? M_EVENT : M_STEP;
    return ST_OK;
}

Status fmu_do_step(Instance *c, const char *call, double t, double h)
{
    Snapshot *s = &c->s;
    if (s->error[0])
        return fmu_error(c, "%s: %s refused after an error: %s", c->name, call, s->error);
    if (!(isfinite(h) && h > 0.0))
        return fmu_error(c, "%s: communicationStepSize: expected a finite number > 0, got %g", call,
                         h);
    /* the point the master gives is the last one plus the last step, to a few ulps of the
       larger of the two times and the step (a master may compute t_k = t_0 + k h, or sum the
       steps, or convert integer nanoseconds): never a fraction of h */
    const double tol = POINT_ULPS * DBL_EPSILON * fmax(fmax(fabs(t), fabs(s->time)), h);
    if (!isfinite(t) || fabs(t - s->time) > tol)
        return fmu_error(c,
                         "%s: Expected currentCommunicationPoint = %.16g, but was %.16g "
                         "(a step was skipped or repeated; restore an FMU state to go back)",
                         call, s->time, t);
    for (int i = 0; i < N_INPUTS; i++) {
        double x = s->v[INPUT_VRS[i]];
        if (!isfinite(x))
            return fmu_error(c,
                             "%s: %s at t = %.16g: input %s: expected a finite number, got "
                             "%g",
                             c->name, call, t, VARS[INPUT_VRS[i]].name, x);
    }
    const double hm = fmu_step_in_force(c->step_h, h, t);
    Status st = model_step(c, t, hm);
    if (st == ST_OK) {
        c->step_h = hm;
        s->time = t + h;
        s->steps++;
        s->stale = 1;
        s->locals_stale = 1;
    } else if (st == ST_DISCARD) {
        s->mode = M_FAILED;
        s->terminated = 1;
    }
    return st;
}

/* ---------------------------------------------------------------- FMU states */
FmuState *fmu_get_state(Instance *c, FmuState *reuse)
{
    fmu_refresh(c, "getFMUState"); /* (outputs of the state: as a get would see them) */
    FmuState *st = reuse;
    if (st == NULL) {
        st = (FmuState *)calloc(1, sizeof *st);
        if (st == NULL) return NULL;
        st->magic = STATE_MAGIC;
        st->owner = c;
        st->next = c->states;
        c->states = st;
    }
    st->s = c->s;
    return st;
}

int fmu_owns_state(const Instance *c, const FmuState *st)
{
    for (const FmuState *p = c->states; p != NULL; p = p->next)
        if (p == st) return p->magic == STATE_MAGIC && p->owner == c;
    return 0;
}

void fmu_free_state(Instance *c, FmuState *st)
{
    FmuState **p = &c->states;
    while (*p != NULL && *p != st) p = &(*p)->next;
    if (*p == st) *p = st->next;
    st->magic = 0;
    free(st);
}

/* What makes a snapshot one that the life cycle cannot reach (NULL: none): a state is
   restored only if its mode, its flags, its time and its step count agree (a state with a
   recomputed checksum is still checked). */
static const char *state_inconsistency(const Snapshot *s, int me)
{
    /* me: the instance is Model Exchange (no steps; the time is the master's) */
    const int stepping = s->mode == M_STEP || s->mode == M_FAILED || s->mode == M_TERMINATED ||
                         s->mode == M_EVENT || s->mode == M_CONT;
    if ((s->configured | s->stale | s->locals_stale | s->terminated | s->time_known | s->me_event) &
        ~1)
        return "a flag that is neither 0 nor 1";
    if (stepping && !(s->configured && s->time_known)) return "stepping but not initialized";
    if ((s->mode == M_INSTANTIATED || s->mode == M_INIT) && (s->configured || s->steps != 0))
        return "not initialized but configured or stepped";
    if (s->terminated && !(s->mode == M_FAILED || s->mode == M_TERMINATED || s->mode == M_ERROR))
        return "terminated by the model but not in a state after it";
    if (s->mode == M_FAILED && !s->terminated) return "failed without the model ending the run";
    if (s->error[0] != '\0' && s->mode != M_ERROR)
        return "an initialization error outside the error state";
    if (memchr(s->error, '\0', ERROR_LEN) == NULL) return "an unterminated error message";
    if (s->steps < 0 || !isfinite(s->start_time)) return "a negative step count";
    if (me && s->steps != 0) return "steps counted in Model Exchange";
    if (me && !(s->time >= s->start_time)) return "a time before the start time";
    if (!me && s->steps == 0 && s->time != s->start_time)
        return "time != start time before any step";
    if (s->steps > 0 && !(s->time > s->start_time)) return "stepped but time <= start time";
    return NULL;
}

/* A state is applied all or nothing: its values checked as a set would check them, its
   configuration made again from its parameters, its model state checked. */
Status fmu_set_state(Instance *c, const char *call, const Snapshot *s)
{
    if ((unsigned)s->mode > M_CONT)
        return fmu_error(c, "%s: FMU state: mode %d is not a state of the life cycle", call,
                         (int)s->mode);
    if (c->me ? s->mode == M_STEP : (s->mode == M_EVENT || s->mode == M_CONT))
        return fmu_error(c,
                         "%s: FMU state: a state of %s (mode %s), this instance is %s: "
                         "refused",
                         call, c->me ? "co-simulation" : "Model Exchange", MODE_NAMES[s->mode],
                         c->me ? "Model Exchange" : "co-simulation");
    for (int i = 0; i < N_VARS; i++) {
        const VarInfo *v = &VARS[i];
        double x = s->v[i];
        int inf_ok = v->has_max && isinf(v->max) && isinf(x) && x > 0;
        if ((!isfinite(x) && !inf_ok) || (v->type == T_BOOLEAN && x != 0.0 && x != 1.0) ||
            (v->type == T_INTEGER && (x != floor(x) || fabs(x) > 2147483647.0)))
            return fmu_error(c, "%s: FMU state: %s: expected a finite %s, got %g", call, v->name,
                             v->type == T_REAL      ? "number"
                             : v->type == T_INTEGER ? "integer"
                                                    : "Boolean",
                             x);
    }
    if (!isfinite(s->time))
        return fmu_error(c, "%s: FMU state: time: expected a finite number, got %g", call, s->time);
    const char *bad = state_inconsistency(s, c->me);
    if (bad != NULL)
        return fmu_error(c, "%s: FMU state: not a state this FMU can be in (%s): refused", call,
                         bad);
    Instance *tmp = (Instance *)malloc(sizeof *tmp);
    if (tmp == NULL) return fmu_error(c, "%s: out of memory", call);
    *tmp = *c;
    tmp->s = *s;
    tmp->s.error[ERROR_LEN - 1] = '\0';
    if (s->configured) {
        /* the configuration from the state's parameters, then the state's own model state */
        ModelState saved = s->m.st;
        int refused = model_configure(tmp) != 0;
#ifdef MODEL_ME
        refused = refused || (c->me && model_me_configure(tmp) != 0);
#endif
        if (refused) {
            free(tmp);
            return fmu_error(c, "%s: FMU state: its parameters are refused (see above)", call);
        }
        tmp->s.m.st = saved;
        if (!model_state_ok(tmp)) {
            free(tmp);
            return fmu_error(c, "%s: FMU state: its model state is not finite", call);
        }
    }
    c->s = tmp->s;
    free(tmp);
    return ST_OK;
}

/* Serialized: "RACFMUN1", the guid (64 bytes, NUL padded), the snapshot's size and an FNV-1a
   checksum of it (8 bytes each, this platform's byte order), then the snapshot. */
#define SER_TAG  "RACFMUN1"
#define SER_HEAD (8 + 64 + 8 + 8)

static uint64_t fnv1a(const unsigned char *p, size_t n)
{
    uint64_t h = 1469598103934665603ull;
    for (size_t i = 0; i < n; i++) {
        h ^= p[i];
        h *= 1099511628211ull;
    }
    return h;
}

size_t fmu_serialized_size(void) { return SER_HEAD + sizeof(Snapshot); }

void fmu_serialize(const FmuState *st, unsigned char *b)
{
    memset(b, 0, SER_HEAD);
    memcpy(b, SER_TAG, 8);
    strncpy((char *)b + 8, MODEL_GUID, 63);
    uint64_t size = sizeof(Snapshot);
    memcpy(b + 72, &size, 8);
    memcpy(b + SER_HEAD, &st->s, sizeof(Snapshot));
    uint64_t sum = fnv1a(b + SER_HEAD, sizeof(Snapshot));
    memcpy(b + 80, &sum, 8);
}

Status fmu_deserialize(Instance *c, const char *call, const unsigned char *b, size_t size,
                       Snapshot *out)
{
    if (b == NULL || size < SER_HEAD || memcmp(b, SER_TAG, 8) != 0)
        return fmu_error(c,
                         "%s: expected a state serialized by a racfmu native FMU (tag %s), "
                         "got %lu bytes without it",
                         call, SER_TAG, (unsigned long)size);
    char guid[65];
    memcpy(guid, b + 8, 64);
    guid[64] = '\0';
    if (strcmp(guid, MODEL_GUID) != 0)
        return fmu_error(c, "%s: state of FMU %s, expected one of %s (%s)", call, guid, MODEL_NAME,
                         MODEL_GUID);
    uint64_t n, sum;
    memcpy(&n, b + 72, 8);
    memcpy(&sum, b + 80, 8);
    if (n != sizeof(Snapshot) || size != SER_HEAD + n || fnv1a(b + SER_HEAD, n) != sum)
        return fmu_error(c,
                         "%s: state corrupted (length %lu, checksum or size field wrong; "
                         "expected %lu bytes)",
                         call, (unsigned long)size, (unsigned long)fmu_serialized_size());
    memcpy(out, b + SER_HEAD, sizeof *out);
    return ST_OK;
}

/* ---------------------------------------------------------------- Model Exchange */
#ifdef MODEL_ME
/* the derivatives of the current time, state and inputs, checked finite */
static Status me_derivatives(Instance *c, const char *call, double dx[N_X])
{
    model_me_derivatives(c, dx);
    for (int i = 0; i < N_X; i++)
        if (!isfinite(dx[i]))
            return fmu_error(c, "%s: %s: %s: expected finite, got %g at t = %.16g", c->name, call,
                             VARS[VR_DERIVATIVES + i].name, dx[i], c->s.time);
    return ST_OK;
}

Status fmu_refresh_locals(Instance *c, const char *call)
{
    Snapshot *s = &c->s;
    if (!s->locals_stale || !s->configured) return ST_OK;
    double x[N_X], dx[N_X];
    model_me_get_x(c, x);
    Status st = me_derivatives(c, call, dx);
    if (st != ST_OK) return st;
    for (int i = 0; i < N_X; i++) {
        s->v[VR_STATES + i] = x[i];
        s->v[VR_DERIVATIVES + i] = dx[i];
    }
    s->locals_stale = 0;
    return ST_OK;
}

static void touched(Instance *c)
{
    c->s.stale = 1;
    c->s.locals_stale = 1;
}

Status fmu_me_set_time(Instance *c, const char *call, double t)
{
    if (!isfinite(t) || t < c->s.start_time)
        return fmu_error(c, "%s: time: expected a finite number >= the start time %.16g, got %g",
                         call, c->s.start_time, t);
    if (t != c->s.time) c->s.me_event = 0;
    c->s.time = t;
    model_me_set_time(c, t);
    touched(c);
    return ST_OK;
}

static Status me_count(Instance *c, const char *call, const void *p, size_t n, size_t want,
                       const char *what)
{
    if (n != want)
        return fmu_error(c, "%s: nx: expected %lu (the number of %s), got %lu", call,
                         (unsigned long)want, what, (unsigned long)n);
    if (n > 0 && p == NULL) return fmu_error(c, "%s: the array is NULL", call);
    return ST_OK;
}

Status fmu_me_set_x(Instance *c, const char *call, const double x[], size_t n)
{
    if (me_count(c, call, x, n, N_X, "continuous states") != ST_OK) return ST_ERROR;
    for (size_t i = 0; i < n; i++)
        if (!isfinite(x[i]))
            return fmu_error(c, "%s: %s: expected a finite number, got %g (state unchanged)", call,
                             VARS[VR_STATES + i].name, x[i]);
    model_me_set_x(c, x);
    touched(c);
    return ST_OK;
}

Status fmu_me_get_x(Instance *c, const char *call, double x[], size_t n)
{
    if (me_count(c, call, x, n, N_X, "continuous states") != ST_OK) return ST_ERROR;
    model_me_get_x(c, x);
    return ST_OK;
}

Status fmu_me_get_dx(Instance *c, const char *call, double dx[], size_t n)
{
    if (me_count(c, call, dx, n, N_X, "continuous states") != ST_OK) return ST_ERROR;
    return me_derivatives(c, call, dx);
}

Status fmu_me_nominals(Instance *c, const char *call, double x[], size_t n)
{
    if (me_count(c, call, x, n, N_X, "continuous states") != ST_OK) return ST_ERROR;
    for (size_t i = 0; i < n; i++) x[i] = 1.0; /* (rad, rad/s: the states' natural scale) */
    return ST_OK;
}

Status fmu_me_event_indicators(Instance *c, const char *call, size_t n)
{
    /* the model has time events only (numberOfEventIndicators 0) */
    return me_count(c, call, (const void *)c, n, 0, "event indicators");
}

Status fmu_me_update(Instance *c, const char *call, int *values_changed, int *next_defined,
                     double *next_time, int *terminate)
{
    (void)call;
    int changed = 0;
    if (!c->s.me_event) { /* once per event instant: the iteration then converges */
        changed = model_me_event(c);
        c->s.me_event = 1;
    }
    if (changed) touched(c);
    double next = model_me_next_event(c);
    if (values_changed) *values_changed = changed;
    if (next_defined) *next_defined = isfinite(next);
    if (next_time) *next_time = isfinite(next) ? next : 0.0;
    if (terminate) *terminate = c->s.terminated;
    return ST_OK;
}

Status fmu_me_completed_step(Instance *c, const char *call, int *terminate)
{
    (void)call;
    if (model_me_diverged(c)) {
        c->s.terminated = 1;
        c->s.mode = M_FAILED;
    }
    if (terminate) *terminate = c->s.terminated;
    return ST_OK;
}
#else
Status fmu_refresh_locals(Instance *c, const char *call)
{
    (void)c, (void)call;
    return ST_OK;
}
#endif

/* ---------------------------------------------------------------- directional derivatives */
#ifdef MODEL_ME
/* the row of an unknown (a state derivative, an output) in the model's Jacobian, or -1 */
static int unknown_row(unsigned vr)
{
    if (vr >= VR_DERIVATIVES && vr < VR_DERIVATIVES + N_X) return (int)(vr - VR_DERIVATIVES);
    for (int i = 0; i < N_OUTPUTS; i++)
        if (OUTPUT_VRS[i] == vr) return N_X + i;
    return -1;
}

/* the column of a known (a state, an input), or -1 */
static int known_col(unsigned vr)
{
    if (vr >= VR_STATES && vr < VR_STATES + N_X) return (int)(vr - VR_STATES);
    for (int i = 0; i < N_INPUTS; i++)
        if (INPUT_VRS[i] == vr) return N_X + i;
    return -1;
}
#endif

Status fmu_directional(Instance *c, const char *call, const unsigned unknowns[], size_t nu,
                       const unsigned knowns[], size_t nk, const double seed[], size_t ns,
                       double sens[], size_t nsens, int adjoint)
{
#ifdef MODEL_ME
    if ((nu > 0 && unknowns == NULL) || (nk > 0 && knowns == NULL) || (ns > 0 && seed == NULL) ||
        (nsens > 0 && sens == NULL))
        return fmu_error(c, "%s: NULL value reference, seed or sensitivity array", call);
    if (ns != (adjoint ? nu : nk) || nsens != (adjoint ? nk : nu))
        return fmu_error(c,
                         "%s: nSeed, nSensitivity: expected %lu and %lu (the %s and the %s), "
                         "got %lu and %lu",
                         call, (unsigned long)(adjoint ? nu : nk),
                         (unsigned long)(adjoint ? nk : nu), adjoint ? "unknowns" : "knowns",
                         adjoint ? "knowns" : "unknowns", (unsigned long)ns, (unsigned long)nsens);
    if (!c->s.configured)
        return fmu_error(c, "%s: the partial derivatives exist after exitInitializationMode", call);
    for (size_t i = 0; i < nu; i++)
        if (unknown_row(unknowns[i]) < 0)
            return fmu_error(c,
                             "%s: unknown %u%s%s%s: expected the value reference of a state "
                             "derivative or an output",
                             call, unknowns[i], fmu_var(unknowns[i]) ? " (" : "",
                             fmu_var(unknowns[i]) ? fmu_var(unknowns[i])->name : "",
                             fmu_var(unknowns[i]) ? ")" : "");
    for (size_t j = 0; j < nk; j++)
        if (known_col(knowns[j]) < 0)
            return fmu_error(c,
                             "%s: known %u%s%s%s: expected the value reference of a state or "
                             "an input",
                             call, knowns[j], fmu_var(knowns[j]) ? " (" : "",
                             fmu_var(knowns[j]) ? fmu_var(knowns[j])->name : "",
                             fmu_var(knowns[j]) ? ")" : "");
    for (size_t j = 0; j < ns; j++)
        if (!isfinite(seed[j]))
            return fmu_error(c, "%s: seed[%lu]: expected a finite number, got %g", call,
                             (unsigned long)j, seed[j]);
    double J[N_X + N_OUTPUTS][N_X + N_INPUTS];
    model_me_jacobian(c, J);
    if (!adjoint) {
        for (size_t i = 0; i < nu; i++) {
            const int r = unknown_row(unknowns[i]);
            double acc = 0.0;
            for (size_t j = 0; j < nk; j++) acc += J[r][known_col(knowns[j])] * seed[j];
            sens[i] = acc;
        }
    } else {
        for (size_t j = 0; j < nk; j++) {
            const int k = known_col(knowns[j]);
            double acc = 0.0;
            for (size_t i = 0; i < nu; i++) acc += J[unknown_row(unknowns[i])][k] * seed[i];
            sens[j] = acc;
        }
    }
    for (size_t i = 0; i < nsens; i++)
        if (!isfinite(sens[i]))
            return fmu_error(c, "%s: sensitivity[%lu]: expected finite, got %g at t = %.16g", call,
                             (unsigned long)i, sens[i], c->s.time);
    return ST_OK;
#else
    (void)unknowns, (void)nu, (void)knowns, (void)nk, (void)seed, (void)ns, (void)sens;
    (void)nsens, (void)adjoint;
    return fmu_error(c, "%s: %s has no partial derivatives (%s is false)", call, MODEL_NAME,
                     c->fmi_version == 2 ? "providesDirectionalDerivative"
                                         : "providesDirectionalDerivatives");
#endif
}
