/*
 * fmu_common.h: what the FMI 2.0 and FMI 3.0 front ends (fmi2.c, fmi3.c) share with the
 * model files (controller.c, plant.c, command.c) of racfmu's native FMUs.
 *
 * One FMU is compiled from: one front end, fmu_common.c, linalg.c, one model file, the
 * model's table model_vars.h (committed beside the model, written again by racfmu build
 * from the FMU's interface table, racfmu.fmi.interface: the sizes and value references)
 * and model_data.c, which racfmu build generates: the variables in value-reference order
 * with their type, causality, start and declared range, the GUID, and the model's data
 * (regressor, disturbance).
 *
 * An instance holds every variable's value in v[vr] (Integers and Booleans as doubles) and
 * its model data in plain structs (no pointers), so that an FMU state is one memcpy. Nothing
 * is global: any number of instances live side by side; nothing is allocated per step.
 *
 * Written for racfmu (C99).
 */
#ifndef RACFMU_FMU_COMMON_H
#define RACFMU_FMU_COMMON_H

#include <float.h>
#include <math.h>
#include <stddef.h>
#include <stdint.h>

typedef enum { T_REAL, T_INTEGER, T_BOOLEAN } VarType;
typedef enum { C_PARAMETER, C_INPUT, C_OUTPUT, C_LOCAL } Causality;

typedef struct {
    const char *name;
    VarType type;
    Causality causality;
    int has_min, has_max;
    double min, max;
    double start;
} VarInfo;

/* A basis function of a regressor Theta(x) (eq. 32, or the design's RBFs). */
typedef struct {
    int kind;    /* 0: monomial x_i^p, 1: Gaussian RBF exp(-((x_i - c) / w)^2 / 2) */
    int state;   /* i */
    double a, w; /* p, or the centre c and the width w */
} Basis;

/* The statuses, numbered as fmi2Status and fmi3Status both are. */
typedef enum { ST_OK = 0, ST_WARNING = 1, ST_DISCARD = 2, ST_ERROR = 3, ST_FATAL = 4 } Status;

/* The life cycle both standards share: co-simulation without event mode (M_STEP), and
   Model Exchange's event and continuous-time modes (M_EVENT, M_CONT) for a model that
   defines MODEL_ME. M_FAILED: the model ended the run (a diverged state). */
typedef enum {
    M_INSTANTIATED,
    M_INIT,
    M_STEP,
    M_FAILED,
    M_TERMINATED,
    M_ERROR,
    M_EVENT,
    M_CONT
} Mode;

#include "model_vars.h" /* N_VARS, VARS, VR_*, N_OUTPUTS, OUTPUT_VRS, N_INPUTS, INPUT_VRS, the
                           model's sizes, its ModelConfig and ModelState (via its header) */

/* The model's data: its configuration (made from the parameters at initialization) and its
   state (ModelConfig and ModelState come from the model's header). */
typedef struct {
    ModelConfig cfg;
    ModelState st;
} ModelData;

/* How a front end passes a message to its host (status, category, text). */
typedef void (*LogSink)(void *front, int status, const char *category, const char *message);

#define INSTANCE_MAGIC 0x52414346u /* "RACF" */
#define STATE_MAGIC    0x52414353u /* "RACS" */
#define ERROR_LEN      512

/* Everything an FMU state holds: copied by get/set FMU state, written by serialize. */
typedef struct {
    Mode mode;
    int configured;   /* exitInitializationMode succeeded */
    int stale;        /* the outputs need computing (inputs set or a step taken) */
    int terminated;   /* the model ended the simulation (fmi2Discard / terminateSimulation) */
    int time_known;   /* a start time was given */
    int me_event;     /* Model Exchange: an event was handled at this time (newDiscreteStates) */
    int locals_stale; /* the same for the local variables (Model Exchange's states) */
    long long steps;
    double time; /* the current communication point */
    double start_time;
    char error[ERROR_LEN]; /* non-empty: a failed initialization, doStep refused until reset */
    double v[N_VARS];
    ModelData m;
} Snapshot;

typedef struct Instance {
    uint32_t magic;
    char name[128];
    LogSink sink;
    void *front; /* the front end's host callbacks */
    int logging_on;
    int fmi_version; /* 2 or 3 (for the names in messages) */
    int me;          /* instantiated for Model Exchange (else co-simulation) */
    Snapshot s;
    struct FmuState *states; /* the FMU states this instance made (freed with it) */
    double step_h;           /* the step in force, 0 before the first (fmu_step_in_force) */
} Instance;

typedef struct FmuState {
    uint32_t magic;
    Instance *owner;
    struct FmuState *next;
    Snapshot s;
} FmuState;

/* ---------------------------------------------------------------- the glue (fmu_common.c) */
void fmu_log(Instance *c, Status status, const char *fmt, ...)
#if defined(__GNUC__)
    __attribute__((format(printf, 3, 4)))
#endif
    ;
/* Log at ST_ERROR and return ST_ERROR. */
Status fmu_error(Instance *c, const char *fmt, ...)
#if defined(__GNUC__)
    __attribute__((format(printf, 2, 3)))
#endif
    ;
Instance *fmu_new(const char *name, int fmi_version, int me, LogSink sink, void *front,
                  int logging_on);
void fmu_free(Instance *c);
void fmu_reset(Instance *c);
const VarInfo *fmu_var(unsigned vr);
/* value checks of a set (type, causality, life cycle, finiteness, declared range) */
int fmu_check_set(Instance *c, const char *call, unsigned vr, VarType type, double x);
int fmu_check_get(Instance *c, const char *call, unsigned vr, VarType type);
/* the outputs, computed first when stale (ST_ERROR when they are not finite) */
Status fmu_refresh(Instance *c, const char *call);
Status fmu_setup(Instance *c, const char *call, double start);
Status fmu_exit_init(Instance *c, const char *call);
Status fmu_do_step(Instance *c, const char *call, double t, double h);
FmuState *fmu_get_state(Instance *c, FmuState *reuse);
int fmu_owns_state(const Instance *c, const FmuState *st);
Status fmu_set_state(Instance *c, const char *call, const Snapshot *s);
void fmu_free_state(Instance *c, FmuState *st);
size_t fmu_serialized_size(void);
void fmu_serialize(const FmuState *st, unsigned char *bytes);
Status fmu_deserialize(Instance *c, const char *call, const unsigned char *bytes, size_t size,
                       Snapshot *out);
int fmu_allowed(Instance *c, const char *call, unsigned mask);
/* value within +-bound and within rate dt of prev (has_prev false or dt = 0: no rate
   limit; inf: no limit), racfmu.runtime.common.limit */
double fmu_limit(double value, double bound, double rate, int has_prev, double prev, double dt);
/* "none" (no limit, never) as the FMUs declare it, the largest double (FMI Library's FMI 3.0
   parser refuses start="INF"), and inf: both as INFINITY, the kernels' one word for it;
   racfmu.runtime.common.none_as_inf */
static inline double fmu_none_as_inf(double x) { return x >= DBL_MAX ? INFINITY : x; }
/* x as a user would write it into buf (32 bytes): the fewest digits that read back as x,
   as Python's repr */
const char *fmu_shortest(char *buf, double x);
#define M(x) (1u << (x))
#define M_ANY                                                                                 \
    (M(M_INSTANTIATED) | M(M_INIT) | M(M_STEP) | M(M_FAILED) | M(M_TERMINATED) | M(M_ERROR) | \
     M(M_EVENT) | M(M_CONT))
/* after initialization, before the end: where inputs may be set and the run goes on */
#define M_RUNNING (M(M_STEP) | M(M_EVENT) | M(M_CONT))

/* ---------------------------------------------------------------- the model file */
/* Validate the parameters in c->s.v and set the model's configuration and initial state;
   on a bad value log it (fmu_error: variable, expected, got) and return nonzero. */
int model_configure(Instance *c);
/* The outputs' values at the current point, in OUTPUT_VRS order (the glue checks that
   they are finite before storing them). */
void model_outputs(Instance *c, double out[]);
/* One communication step [t, t + h] with the inputs held: ST_OK, ST_ERROR (logged, state
   unchanged) or ST_DISCARD (the model ended the run, logged as a warning). */
Status model_step(Instance *c, double t, double h);
/* Nonzero when a restored model state is usable (finite where it must be). */
int model_state_ok(const Instance *c);

#ifdef MODEL_ME
/* ---------------------------------------------------------------- Model Exchange
   A model with continuous states defines MODEL_ME, N_X (the states), VR_STATES and
   VR_DERIVATIVES (the value references of the first state and of its derivative: the
   local variables x[1..N_X] and der(x[1..N_X])) in its model_vars.h, and these: */
/* Refuse, at exitInitializationMode of a Model Exchange instance, a parameter that has no
   meaning there (logged: variable, expected, got); nonzero on refusal. */
int model_me_configure(Instance *c);
void model_me_get_x(const Instance *c, double x[N_X]);
void model_me_set_x(Instance *c, const double x[N_X]);
/* the time of the model state (the outputs' and derivatives' time) */
void model_me_set_time(Instance *c, double t);
/* the state derivatives at the current time, state and inputs */
void model_me_derivatives(const Instance *c, double dx[N_X]);
/* the exact partial derivatives of (the state derivatives, the outputs in OUTPUT_VRS order)
   in (the states, the inputs in INPUT_VRS order) */
void model_me_jacobian(const Instance *c, double J[N_X + N_OUTPUTS][N_X + N_INPUTS]);
/* a time event at the current time: handle it (nonzero: a value changed) */
int model_me_event(Instance *c);
/* the next time event after the current time (INFINITY: none) */
double model_me_next_event(const Instance *c);
/* nonzero (and logged as a warning) when the state left the model's bound: the run ends */
int model_me_diverged(Instance *c);

Status fmu_me_set_time(Instance *c, const char *call, double t);
Status fmu_me_set_x(Instance *c, const char *call, const double x[], size_t n);
Status fmu_me_get_x(Instance *c, const char *call, double x[], size_t n);
Status fmu_me_get_dx(Instance *c, const char *call, double dx[], size_t n);
Status fmu_me_nominals(Instance *c, const char *call, double x[], size_t n);
Status fmu_me_event_indicators(Instance *c, const char *call, size_t n);
/* the newDiscreteStates / updateDiscreteStates step of event mode */
Status fmu_me_update(Instance *c, const char *call, int *values_changed, int *next_defined,
                     double *next_time, int *terminate);
Status fmu_me_completed_step(Instance *c, const char *call, int *terminate);
#endif
/* The directional derivative of the unknowns in the knowns (seed over the knowns,
   sensitivity over the unknowns), or with adjoint the adjoint (seed over the unknowns,
   sensitivity over the knowns); ST_ERROR naming the call and the variable for what is not
   an unknown or a known. Only a model with MODEL_ME has them. */
Status fmu_directional(Instance *c, const char *call, const unsigned unknowns[], size_t nu,
                       const unsigned knowns[], size_t nk, const double seed[], size_t ns,
                       double sens[], size_t nsens, int adjoint);
/* the locals (states, derivatives) computed first when stale, where the model has them */
Status fmu_refresh_locals(Instance *c, const char *call);

#endif
