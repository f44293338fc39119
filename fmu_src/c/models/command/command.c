/*
 * command.c: the native PitchCommand, r(t) of the paper's section 4 (a 5 deg square wave,
 * half period 30 s) and a step, a doublet and a sine (racfmu.runtime.command).
 */
#include "fmu_common.h"

#include <math.h>
#include <string.h>

enum { SQUARE = 0, STEP = 1, DOUBLET = 2, SINE = 3 };

/* switching instants tolerate round-off in k h (e.g. 30000 * 0.001) */
#define SWITCH_TOL 1e-9
#define V(c, vr)   ((c)->s.v[(vr)])

int model_configure(Instance *c)
{
    ModelConfig *k = &c->s.m.cfg;
    memset(&c->s.m, 0, sizeof c->s.m);
    k->signal = (int)V(c, VR_signal);
    k->amplitude = V(c, VR_amplitude);
    k->omega = V(c, VR_omega);
    k->t0 = V(c, VR_t0);
    k->width = V(c, VR_width);
    k->offset = V(c, VR_offset);
    if (k->signal < SQUARE || k->signal > SINE) {
        fmu_error(c, "%s: exitInitializationMode: signal: expected one of 0, 1, 2, 3, got %d",
                  c->name, k->signal);
        return -1;
    }
    if ((k->signal == SQUARE || k->signal == SINE) && !(k->omega > 0)) {
        fmu_error(c, "%s: exitInitializationMode: omega: expected > 0, got %g", c->name, k->omega);
        return -1;
    }
    if (k->signal == DOUBLET && !(k->width > 0)) {
        fmu_error(c, "%s: exitInitializationMode: width: expected > 0, got %g", c->name, k->width);
        return -1;
    }
    c->s.m.st.t = c->s.start_time;
    return 0;
}

int model_state_ok(const Instance *c) { return isfinite(c->s.m.st.t); }

void model_outputs(Instance *c, double out[])
{
    const ModelConfig *k = &c->s.m.cfg;
    double t = c->s.m.st.t, a = k->amplitude, r;
    if (k->signal == SQUARE) {
        /* +a on [0, pi/omega), -a on [pi/omega, 2 pi/omega), ... */
        double n = floor(t * k->omega / 3.141592653589793 + SWITCH_TOL);
        r = k->offset + (fmod(n, 2.0) == 0.0 ? a : -a);
    } else if (k->signal == STEP) {
        r = k->offset + (t >= k->t0 - SWITCH_TOL ? a : 0.0);
    } else if (k->signal == DOUBLET) {
        double tau = t - k->t0;
        if (tau < -SWITCH_TOL || tau >= 2 * k->width - SWITCH_TOL)
            r = k->offset;
        else
            r = k->offset + (tau < k->width - SWITCH_TOL ? a : -a);
    } else {
        r = k->offset + (t >= k->t0 ? a * sin(k->omega * (t - k->t0)) : 0.0);
    }
    out[0] = r;
}

Status model_step(Instance *c, double t, double h)
{
    c->s.m.st.t = t + h;
    return ST_OK;
}
