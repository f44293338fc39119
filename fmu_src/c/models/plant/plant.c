/*
 * plant.c: the equations of the native AircraftShortPeriod (paper eq. 1, 32-34).
 *
 * x_p' = A_p x_p + B_p (Lambda u + theta_p^T Theta(x_p)) + d_scale d_p(t), integrated with
 * u held by classical RK4 in ceil(h / max_step) equal substeps (the Python plant's
 * racfmu.runtime.plant.step, in the same order of operations), with what the Python
 * runtime adds beyond the paper: a first-order actuator (tau_act), an in-flight failure
 * (t_fail), actuator limits, counter-based sensor noise (splitmix64 and Box-Muller, the
 * same numbers as the Python FMU) and a matched theta_sin sin(alpha) term.
 */
#include "fmu_common.h"
#include "linalg.h"

#include <math.h>
#include <stdint.h>
#include <string.h>

/* REGRESSOR[N_THETA_P] and DIST[N_P]: the plant's matched regressor and d_p(t) of plant.toml
 * (model_vars.h declares them, the build's model_data.c defines them) */

#define V(c, vr)         ((c)->s.v[(vr)])
#define INIT_ERR(c, ...) (fmu_error((c), __VA_ARGS__), -1)
#define DIVERGENCE_BOUND 1e6
#define MAX_SUBSTEPS     100000

int model_configure(Instance *c)
{
    ModelConfig *k = &c->s.m.cfg;
    ModelState *s = &c->s.m.st;
    memset(&c->s.m, 0, sizeof c->s.m);
    for (int i = 0; i < N_P; i++) {
        for (int j = 0; j < N_P; j++) k->Ap[i][j] = V(c, VR_Ap + i * N_P + j);
        k->Bp[i] = V(c, VR_Bp + i);
    }
    k->nominal.Lambda = V(c, VR_Lambda);
    if (!(k->nominal.Lambda > 0))
        return INIT_ERR(c, "%s: exitInitializationMode: Lambda: expected > 0, got %g", c->name,
                        k->nominal.Lambda);
    for (int i = 0; i < N_THETA_P; i++) {
        k->nominal.theta_p[i] = V(c, VR_theta_p + i);
        k->failed.theta_p[i] = V(c, VR_theta_p_fail + i);
    }
    double ds = V(c, VR_d_scale);
    for (int i = 0; i < N_P; i++) k->d_amp[i] = ds * DIST[i].amplitude;
    k->max_step = V(c, VR_max_step);
    k->tau_act = V(c, VR_tau_act);
    if (k->tau_act < 0)
        return INIT_ERR(c, "%s: exitInitializationMode: tau_act: expected >= 0, got %g", c->name,
                        k->tau_act);
    k->t_fail = fmu_none_as_inf(V(c, VR_t_fail));
    if (isnan(k->t_fail) || k->t_fail == -INFINITY)
        return INIT_ERR(c,
                        "%s: exitInitializationMode: t_fail: expected a time in s (inf: "
                        "never), got %g",
                        c->name, k->t_fail);
    k->failed.Lambda = V(c, VR_Lambda_fail);
    if (!(k->failed.Lambda > 0))
        return INIT_ERR(c, "%s: exitInitializationMode: Lambda_fail: expected > 0, got %g", c->name,
                        k->failed.Lambda);
    for (int i = 0; i < N_P; i++) {
        k->noise_std[i] = V(c, VR_noise_std + i);
        if (k->noise_std[i] < 0)
            return INIT_ERR(c,
                            "%s: exitInitializationMode: noise_std[%d]: expected >= 0, got "
                            "%g",
                            c->name, i + 1, k->noise_std[i]);
    }
    k->noise_seed = (uint64_t)V(c, VR_noise_seed);
    k->u_limit = fmu_none_as_inf(V(c, VR_u_limit));
    k->u_rate_limit = fmu_none_as_inf(V(c, VR_u_rate_limit));
    if (!(k->u_limit > 0))
        return INIT_ERR(c,
                        "%s: exitInitializationMode: u_limit: expected > 0 (inf: none), "
                        "got %g",
                        c->name, k->u_limit);
    if (!(k->u_rate_limit > 0))
        return INIT_ERR(c,
                        "%s: exitInitializationMode: u_rate_limit: expected > 0 (inf: "
                        "none), got %g",
                        c->name, k->u_rate_limit);
    k->theta_sin = V(c, VR_theta_sin);
    k->u_delay = V(c, VR_u_delay);
    if (!(k->u_delay >= 0 && k->u_delay <= MAX_DELAY))
        return INIT_ERR(c,
                        "%s: exitInitializationMode: u_delay: expected a delay in [0, %g] s, "
                        "got %g",
                        c->name, MAX_DELAY, k->u_delay);
    for (int i = 0; i < N_P; i++) s->x[i] = V(c, VR_X0 + i);
    s->x[N_P] = 0.0; /* the actuator at rest */
    s->t = c->s.start_time;
    return 0;
}

int model_state_ok(const Instance *c)
{
    const ModelState *s = &c->s.m.st;
    double acc = s->t + s->ua_prev + s->h_prev + s->h_delay;
    for (int i = 0; i <= N_P; i++) acc += s->x[i];
    for (long i = 0; i < s->fifo_n; i++) acc += s->fifo[(s->fifo_head + i) % MAX_DELAY_STEPS];
    return isfinite(acc) && s->h_prev >= 0 && s->fifo_n >= 0 && s->fifo_n <= MAX_DELAY_STEPS &&
           s->fifo_head >= 0 && s->fifo_head < MAX_DELAY_STEPS && (s->failed & ~1) == 0;
}

/* racfmu.runtime.plant.DELAY_TOLERANCE */
#define DELAY_TOLERANCE 1e-9

/* mirror of racfmu.runtime.plant.delay_steps: u_delay as m whole steps of h (0: none), or
   -1 with the error logged */
static long delay_steps(Instance *c, double t, double h)
{
    const double d = c->s.m.cfg.u_delay, h0 = c->s.m.st.h_delay;
    if (d == 0.0) return 0;
    if (h0 > 0.0 && fabs(h - h0) > 1e-12 * h0)
        return fmu_error(c,
                         "%s: doStep at t = %.16g: u_delay: a transport delay needs a "
                         "constant communication step: expected h = %.16g s (the first step), "
                         "got %.16g s",
                         c->name, t, h0, h),
               -1;
    double mr = floor(d / h + 0.5);
    if (mr < 1 || fabs(mr * h - d) > DELAY_TOLERANCE * d) {
        char hs[32], near[32], got[32];
        const double n = mr < 1 ? 1 : mr; /* the nearest valid delay, as it is accepted */
        return fmu_error(c,
                         "%s: doStep at t = %.16g: u_delay: expected a whole number of "
                         "communication steps of %s s (within %g relative), e.g. %s s (%.0f "
                         "step%s), got %s s (%.10g steps)",
                         c->name, t, fmu_shortest(hs, h), DELAY_TOLERANCE,
                         fmu_shortest(near, n * h), n, n == 1 ? "" : "s", fmu_shortest(got, d),
                         d / h),
               -1;
    }
    if (mr > MAX_DELAY_STEPS)
        return fmu_error(c,
                         "%s: doStep at t = %.16g: u_delay: expected at most %d "
                         "communication steps of %.6g s, got %.0f (%.6g s)",
                         c->name, t, MAX_DELAY_STEPS, h, mr, d),
               -1;
    return (long)mr;
}

/* the command acting now: u, or with u_delay the one received m points ago (0 before) */
static double command(const Instance *c)
{
    const ModelConfig *k = &c->s.m.cfg;
    const ModelState *s = &c->s.m.st;
    if (k->u_delay == 0.0) return V(c, VR_u);
    long m = s->h_delay > 0 ? (long)floor(k->u_delay / s->h_delay + 0.5) : 0;
    return m && s->fifo_n == m ? s->fifo[s->fifo_head] : 0.0;
}

/* the deflection the actuator delivers for the command acting now (its limits) */
static double applied(const Instance *c)
{
    const ModelConfig *k = &c->s.m.cfg;
    const ModelState *s = &c->s.m.st;
    double u = command(c);
    if (k->u_limit == INFINITY && k->u_rate_limit == INFINITY) return u;
    return fmu_limit(u, k->u_limit, k->u_rate_limit, s->h_prev > 0, s->ua_prev, s->h_prev);
}

static void dist(const ModelConfig *k, double t, double *d)
{
    for (int i = 0; i < N_P; i++)
        d[i] = DIST[i].kind == 0   ? k->d_amp[i] * cos(DIST[i].omega * t)
               : DIST[i].kind == 1 ? k->d_amp[i] * sin(DIST[i].omega * t)
                                   : k->d_amp[i];
}

/* eq. 32 for the three states, with Lambda u (or Lambda delta) given as lu */
static void rhs(const ModelConfig *k, const Effect *f, double lu, const double *x, const double *d,
                double *dx)
{
    double acc = 0.0;
    for (int i = 0; i < N_THETA_P; i++)
        acc += f->theta_p[i] * la_power(x[REGRESSOR[i].state], REGRESSOR[i].a);
    if (k->theta_sin != 0.0) acc += k->theta_sin * sin(x[0]);
    double v = lu + acc;
    for (int i = 0; i < N_P; i++) {
        double a = 0.0;
        for (int j = 0; j < N_P; j++) a += k->Ap[i][j] * x[j];
        dx[i] = a + k->Bp[i] * v + d[i];
    }
}

/* mirror of racfmu.runtime.common.sensor_noise: splitmix64's finalizer */
static uint64_t mix(uint64_t x)
{
    x += 0x9E3779B97F4A7C15ull;
    x = (x ^ (x >> 30)) * 0xBF58476D1CE4E5B9ull;
    x = (x ^ (x >> 27)) * 0x94D049BB133111EBull;
    return x ^ (x >> 31);
}

void model_outputs(Instance *c, double out[])
{
    const ModelConfig *k = &c->s.m.cfg;
    const ModelState *s = &c->s.m.st;
    /* the table's order: alpha, theta, q (measured: with the sensor noise), delta_e */
    int noisy = 0;
    for (int ch = 0; ch < N_P; ch++) noisy |= k->noise_std[ch] != 0.0;
    uint64_t tb;
    memcpy(&tb, &s->t, 8); /* the noise is a function of (seed, t, channel) */
    for (int ch = 0; ch < N_P; ch++) {
        if (!noisy) {
            out[ch] = s->x[ch];
            continue;
        }
        uint64_t k1 = mix(mix(mix(k->noise_seed) ^ tb) ^ (uint64_t)ch), k2 = mix(k1);
        double u1 = ((double)(k1 >> 11) + 0.5) / 9007199254740992.0; /* in (0, 1) */
        double u2 = (double)(k2 >> 11) / 9007199254740992.0;
        out[ch] =
            s->x[ch] + k->noise_std[ch] * sqrt(-2.0 * log(u1)) * cos(2.0 * 3.141592653589793 * u2);
    }
    out[N_P] = k->tau_act > 0 ? s->x[N_P] : applied(c);
}

Status model_step(Instance *c, double t, double h)
{
    const ModelConfig *k = &c->s.m.cfg;
    ModelState *s = &c->s.m.st;
    const long md = delay_steps(c, t, h); /* (first, as the Python plant's advance) */
    if (md < 0) return ST_ERROR;
    double m_real = ceil(h / k->max_step - 1e-9);
    long m = m_real < 1 ? 1 : (long)fmin(m_real, 2.0 * MAX_SUBSTEPS);
    if (m > MAX_SUBSTEPS)
        return fmu_error(c,
                         "%s: doStep at t = %.16g: communicationStepSize: expected <= %g s "
                         "(%d internal steps of max_step = %g s), got %g",
                         c->name, t, MAX_SUBSTEPS * k->max_step, MAX_SUBSTEPS, k->max_step, h);
    const double h_delay_before = s->h_delay;
    if (md && s->h_delay == 0.0) s->h_delay = h;
    /* a step starting at t_fail, to round-off, is after the failure */
    const Effect *f = isfinite(k->t_fail) && t >= k->t_fail - 1e-9 * fmax(1.0, fabs(k->t_fail))
                          ? &k->failed
                          : &k->nominal;
    const double ua = applied(c), lam = f->Lambda, tau = k->tau_act;
    const int act = tau > 0;
    double x[N_P], dl = act ? s->x[N_P] : ua;
    for (int i = 0; i < N_P; i++) x[i] = s->x[i];
    const double dt = h / (double)m, hd = 0.5 * dt, s6 = dt / 6.0;
    double k1[N_P], k2[N_P], k3[N_P], k4[N_P], y[N_P], d0[N_P], dm[N_P], d1[N_P];
    /* the lag is linear: with u held it decays exactly, e^(-s/tau), to u over a substep
       (an explicit RK4 of it diverges for dt / tau > 2.78) */
    const double e_half = act ? exp(-hd / tau) : 0.0, e_full = act ? exp(-dt / tau) : 0.0;
    for (long i = 0; i < m; i++) {
        double ti = t + (double)i * dt;
        dist(k, ti + hd, dm);
        dist(k, ti, d0);
        rhs(k, f, lam * dl, x, d0, k1);
        if (act) { /* RK4 for the aircraft, fed the actuator's exact value at each stage */
            double lm = lam * (ua + (dl - ua) * e_half);
            for (int j = 0; j < N_P; j++) y[j] = x[j] + hd * k1[j];
            rhs(k, f, lm, y, dm, k2);
            for (int j = 0; j < N_P; j++) y[j] = x[j] + hd * k2[j];
            rhs(k, f, lm, y, dm, k3);
            dl = ua + (dl - ua) * e_full;
            for (int j = 0; j < N_P; j++) y[j] = x[j] + dt * k3[j];
            dist(k, ti + dt, d1);
            rhs(k, f, lam * dl, y, d1, k4);
        } else {
            double lu = lam * ua;
            for (int j = 0; j < N_P; j++) y[j] = x[j] + hd * k1[j];
            rhs(k, f, lu, y, dm, k2);
            for (int j = 0; j < N_P; j++) y[j] = x[j] + hd * k2[j];
            rhs(k, f, lu, y, dm, k3);
            for (int j = 0; j < N_P; j++) y[j] = x[j] + dt * k3[j];
            dist(k, ti + dt, d1);
            rhs(k, f, lu, y, d1, k4);
        }
        for (int j = 0; j < N_P; j++)
            x[j] = x[j] + s6 * (k1[j] + 2.0 * k2[j] + 2.0 * k3[j] + k4[j]);
    }
    double worst = 0.0, acc = 0.0;
    for (int j = 0; j < N_P; j++) {
        worst = fmax(worst, fabs(x[j]));
        acc += x[j];
    }
    if (act) {
        worst = fmax(worst, fabs(dl));
        acc += dl;
    }
    if (!(worst <= DIVERGENCE_BOUND && isfinite(acc))) {
        s->h_delay = h_delay_before; /* (the state stays at t) */
        fmu_log(c, ST_WARNING,
                "%s: diverged at t = %.6g s: |x_p| left %g during [%.6g, %.6g] s "
                "(last alpha = %.3g rad); the state stays at t and the simulation ends "
                "(Discard, terminated)",
                c->name, t + h, DIVERGENCE_BOUND, t, t + h, s->x[0]);
        return ST_DISCARD;
    }
    for (int j = 0; j < N_P; j++) s->x[j] = x[j];
    s->x[N_P] = act ? dl : 0.0;
    s->t = t + h;
    s->ua_prev = ua;
    s->h_prev = h;
    if (md) {                  /* the command of t joins the line; the one of t - m h has acted */
        if (s->fifo_n == md) { /* drop the oldest */
            s->fifo_head = (s->fifo_head + 1) % MAX_DELAY_STEPS;
            s->fifo_n--;
        }
        s->fifo[(s->fifo_head + s->fifo_n) % MAX_DELAY_STEPS] = V(c, VR_u);
        s->fifo_n++;
    }
    return ST_OK;
}

/* ---------------------------------------------------------------- Model Exchange
   The same equations as model_step's (rhs, dist), evaluated where the master's solver asks:
   x = (alpha, theta, q, delta), delta the actuator's deflection (0 and constant without
   tau_act). The failure is a time event at t_fail (model_me_event); u acts through the
   deflection limit u_limit (a saturation). u_delay and u_rate_limit are defined over
   communication steps and are refused (model_me_configure). */

/* a time at t_fail, to round-off, is after the failure (as model_step's) */
static int at_or_after_failure(const ModelConfig *k, double t)
{
    return isfinite(k->t_fail) && t >= k->t_fail - 1e-9 * fmax(1.0, fabs(k->t_fail));
}

int model_me_configure(Instance *c)
{
    const ModelConfig *k = &c->s.m.cfg;
    if (k->u_delay != 0.0)
        return INIT_ERR(c,
                        "%s: exitInitializationMode: u_delay: expected 0 in Model Exchange (a "
                        "transport delay of whole communication steps has no meaning when the "
                        "master's solver integrates; use co-simulation), got %g",
                        c->name, k->u_delay);
    if (k->u_rate_limit != INFINITY)
        return INIT_ERR(c,
                        "%s: exitInitializationMode: u_rate_limit: expected none (inf) in Model "
                        "Exchange (the rate limit acts between communication points; use "
                        "co-simulation), got %g",
                        c->name, k->u_rate_limit);
    c->s.m.st.failed = at_or_after_failure(k, c->s.start_time);
    return 0;
}

void model_me_get_x(const Instance *c, double x[N_X])
{
    for (int i = 0; i < N_X; i++) x[i] = c->s.m.st.x[i];
}

void model_me_set_x(Instance *c, const double x[N_X])
{
    for (int i = 0; i < N_X; i++) c->s.m.st.x[i] = x[i];
}

void model_me_set_time(Instance *c, double t) { c->s.m.st.t = t; }

/* the deflection the limit lets through, and its derivative in u (1 inside, 0 beyond) */
static double me_applied(const Instance *c, double *slope)
{
    const double u = V(c, VR_u), lim = c->s.m.cfg.u_limit;
    if (slope) *slope = (u > -lim && u < lim) ? 1.0 : 0.0;
    return fmu_limit(u, lim, INFINITY, 0, 0.0, 0.0);
}

static const Effect *me_effect(const Instance *c)
{
    return c->s.m.st.failed ? &c->s.m.cfg.failed : &c->s.m.cfg.nominal;
}

/* racfmu.runtime.plant.derivatives */
void model_me_derivatives(const Instance *c, double dx[N_X])
{
    const ModelConfig *k = &c->s.m.cfg;
    const ModelState *s = &c->s.m.st;
    const Effect *f = me_effect(c);
    const double ua = me_applied(c, NULL), tau = k->tau_act;
    const double delta = tau > 0 ? s->x[N_P] : ua;
    double d[N_P];
    dist(k, s->t, d);
    rhs(k, f, f->Lambda * delta, s->x, d, dx);
    dx[N_P] = tau > 0 ? (ua - delta) / tau : 0.0;
}

/* racfmu.runtime.plant.jacobian (the same operations in the same order), then the outputs:
   alpha, theta, q are x[1..3] plus noise that depends on t only; delta_e is x[4] with the
   actuator, else the limited u */
void model_me_jacobian(const Instance *c, double J[N_X + N_OUTPUTS][N_X + N_INPUTS])
{
    const ModelConfig *k = &c->s.m.cfg;
    const ModelState *s = &c->s.m.st;
    const Effect *f = me_effect(c);
    const double tau = k->tau_act;
    const int act = tau > 0;
    double slope;
    me_applied(c, &slope);
    memset(J, 0, sizeof(double) * (N_X + N_OUTPUTS) * (N_X + N_INPUTS));
    double g[N_P] = {0.0};
    for (int i = 0; i < N_THETA_P; i++)
        if (REGRESSOR[i].a != 0.0)
            g[REGRESSOR[i].state] += f->theta_p[i] * REGRESSOR[i].a *
                                     la_power(s->x[REGRESSOR[i].state], REGRESSOR[i].a - 1.0);
    if (k->theta_sin != 0.0) g[0] += k->theta_sin * cos(s->x[0]);
    for (int i = 0; i < N_P; i++) {
        for (int j = 0; j < N_P; j++) J[i][j] = k->Ap[i][j] + k->Bp[i] * g[j];
        if (act)
            J[i][N_P] = k->Bp[i] * f->Lambda;
        else
            J[i][N_X] = k->Bp[i] * f->Lambda * slope;
    }
    if (act) {
        J[N_P][N_P] = -1.0 / tau;
        J[N_P][N_X] = 1.0 / tau * slope;
    }
    for (int i = 0; i < N_P; i++) J[N_X + i][i] = 1.0;
    if (act)
        J[N_X + N_P][N_P] = 1.0;
    else
        J[N_X + N_P][N_X] = slope;
}

int model_me_event(Instance *c)
{
    ModelState *s = &c->s.m.st;
    if (s->failed || !at_or_after_failure(&c->s.m.cfg, s->t)) return 0;
    s->failed = 1;
    fmu_log(c, ST_OK,
            "%s: t = %.16g: the failure (t_fail = %.16g): Lambda and theta_p are "
            "Lambda_fail and theta_p_fail from now on",
            c->name, s->t, c->s.m.cfg.t_fail);
    return 1;
}

double model_me_next_event(const Instance *c)
{
    const ModelConfig *k = &c->s.m.cfg;
    return c->s.m.st.failed || !isfinite(k->t_fail) ? INFINITY : k->t_fail;
}

int model_me_diverged(Instance *c)
{
    const ModelState *s = &c->s.m.st;
    double worst = 0.0, acc = 0.0;
    for (int j = 0; j < N_X; j++) {
        worst = fmax(worst, fabs(s->x[j]));
        acc += s->x[j];
    }
    if (worst <= DIVERGENCE_BOUND && isfinite(acc)) return 0;
    fmu_log(c, ST_WARNING,
            "%s: diverged at t = %.6g s: |x| left %g (alpha = %.3g rad); the simulation ends "
            "(terminateSimulation)",
            c->name, s->t, DIVERGENCE_BOUND, s->x[0]);
    return 1;
}
