/*
 * controller.c: the equations of the native RobustAdaptiveController (paper eq. 2-11).
 *
 * The same algorithm as racfmu.runtime.core (the Python FMU's), written again in C:
 * u = u_bl + u_ad + u_rc (eq. 6) with u_bl = Kx^T x (eq. 7), u_ad = lambda_hat^T x +
 * theta_hat^T Theta(x) (eq. 8), u_rc = Krc e (eq. 11), e = x - x_m (eq. 14), in modes 0
 * baseline, 1 MRAC, 2 robust MRAC, 3 CRM; the controller's ODE (x_e of eq. 2, x_m of eq. 5,
 * the adaptive laws of eq. 10) solved exactly over a step with the inputs held, by one
 * matrix exponential per step size; the robustness modifications (projection, sigma- and
 * e-modification, dead zone), the limits of u and the anti-windup (conditional
 * integration and pseudo-control hedging) by first-order splitting, as in the Python core.
 * Mode 4, L1 adaptive control (not in the paper): the state predictor, the piecewise-constant
 * law and the low-pass filter of racfmu.runtime.core.l1_step, exact over the step.
 */
#include "fmu_common.h"
#include "linalg.h"

#include <math.h>
#include <string.h>

enum { BASELINE = 0, MRAC = 1, ROBUST = 2, CRM = 3, L1 = 4 };

/* REGRESSOR[N_THETA]: the design's regressor (model_vars.h declares it, the build's model_data.c
 * defines it) */

#define V(c, vr)         ((c)->s.v[(vr)])
#define INIT_ERR(c, ...) (fmu_error((c), __VA_ARGS__), -1)

/* Theta(x) (eq. 32 / the RBFs of the design) of the plant states x[0..N_P-1] */
static void regressor(const double *x, double *phi)
{
    for (int k = 0; k < N_THETA; k++) {
        const Basis *b = &REGRESSOR[k];
        double xi = x[b->state];
        phi[k] = b->kind == 0 ? la_power(xi, b->a) : exp(-0.5 * la_power((xi - b->a) / b->w, 2.0));
    }
}

static int check_positive(Instance *c, unsigned vr, const char *what)
{
    double x = V(c, vr);
    if (x > 0) return 0;
    return INIT_ERR(c, "%s: exitInitializationMode: %s: expected > 0%s, got %g", c->name,
                    VARS[vr].name, what, x);
}

/* the n x n matrix parameter `name` at vr (row-major) into M, refused unless symmetric (to
   1e-9 of its largest entry, at least 1) and positive definite (the adaptive law's P, the
   monitor's P_s; racfmu.runtime.common.check_spd) */
static int read_spd(Instance *c, unsigned vr, const char *name, double M[NX][NX])
{
    double pmax = 1.0, asym = 0.0;
    for (int i = 0; i < NX; i++)
        for (int j = 0; j < NX; j++) {
            M[i][j] = V(c, vr + i * NX + j);
            pmax = fmax(pmax, fabs(M[i][j]));
        }
    for (int i = 0; i < NX; i++)
        for (int j = 0; j < NX; j++) asym = fmax(asym, fabs(M[i][j] - M[j][i]));
    if (asym > 1e-9 * pmax)
        return INIT_ERR(c,
                        "%s: exitInitializationMode: %s: expected a symmetric matrix, got %s != "
                        "%s^T (largest difference %g)",
                        c->name, name, name, name, asym);
    double lo = la_min_eig_sym(NX, &M[0][0]);
    if (!(lo > 0))
        return INIT_ERR(c,
                        "%s: exitInitializationMode: %s: expected positive definite, got "
                        "smallest eigenvalue %g",
                        c->name, name, lo);
    return 0;
}

/* run-time assurance: the monitor's parameters (racfmu.runtime.assurance.make_rta), checked
   whether it is on or not */
static int rta_configure(Instance *c, ModelConfig *k)
{
    if (read_spd(c, VR_rta_P_s, "rta_P_s", k->rta_P)) return -1;
    k->V_trip = V(c, VR_rta_V_trip);
    k->V_back = V(c, VR_rta_V_back);
    if (!(k->V_trip > 0))
        return INIT_ERR(c, "%s: exitInitializationMode: rta_V_trip: expected > 0, got %g", c->name,
                        k->V_trip);
    if (!(k->V_back > 0 && k->V_back < k->V_trip))
        return INIT_ERR(c,
                        "%s: exitInitializationMode: rta_V_back: expected a value in (0, "
                        "rta_V_trip = %g), got %g",
                        c->name, k->V_trip, k->V_back);
    double Am[NX * NX], mBr[NX];
    for (int i = 0; i < NX; i++) {
        for (int j = 0; j < NX; j++) Am[i * NX + j] = k->Am[i][j];
        mBr[i] = -k->Br[i];
    }
    if (la_solve(NX, 1, Am, mBr, k->rta_xr) != 0)
        return INIT_ERR(c,
                        "%s: exitInitializationMode: Kx: expected an invertible A_m (x*(r) = "
                        "-A_m^-1 B_r r)",
                        c->name);
    if (check_positive(c, VR_rta_e_max, " (inf: none)")) return -1;
    k->e_max = fmu_none_as_inf(V(c, VR_rta_e_max));
    k->dwell = V(c, VR_rta_dwell);
    k->fade = V(c, VR_rta_fade);
    if (!(k->dwell >= 0) || !(k->fade >= 0))
        return INIT_ERR(c,
                        "%s: exitInitializationMode: rta_dwell, rta_fade: expected >= 0, got "
                        "%g, %g",
                        c->name, k->dwell, k->fade);
    k->rta = V(c, VR_rta) != 0.0;
    k->rta_latch = V(c, VR_rta_latch) != 0.0;
    double root = sqrt(1.0 + k->projection_eps);
    k->lambda_bound = k->lambda_hat_max * root;
    k->theta_bound = k->theta_hat_max * root;
    c->s.m.st.mon[N_MON - 1] = 1.0; /* the weight: the active mode flies */
    return 0;
}

int model_configure(Instance *c)
{
    ModelConfig *k = &c->s.m.cfg;
    memset(&c->s.m, 0, sizeof c->s.m);
    /* the modifications first (as the Python adapter evaluates them) */
    double eps = V(c, VR_projection_eps);
    if (!(eps > 0 && eps <= 1))
        return INIT_ERR(c,
                        "%s: exitInitializationMode: projection_eps: expected a value in "
                        "(0, 1], got %g",
                        c->name, eps);
    if (check_positive(c, VR_lambda_hat_max, "") || check_positive(c, VR_theta_hat_max, "") ||
        check_positive(c, VR_u_max, " (inf: none)") ||
        check_positive(c, VR_u_rate_max, " (inf: none)"))
        return -1;
    k->projection = V(c, VR_projection) != 0.0;
    k->anti_windup = V(c, VR_anti_windup) != 0.0;
    k->lambda_hat_max = V(c, VR_lambda_hat_max);
    k->theta_hat_max = V(c, VR_theta_hat_max);
    k->projection_eps = eps;
    k->sigma_mod = V(c, VR_sigma_mod);
    k->e_mod = V(c, VR_e_mod);
    k->dead_zone = V(c, VR_dead_zone);
    k->u_max = fmu_none_as_inf(V(c, VR_u_max));
    k->u_rate_max = fmu_none_as_inf(V(c, VR_u_rate_max));
    k->law_modified = k->projection || k->sigma_mod != 0 || k->e_mod != 0 || k->dead_zone != 0;
    c->s.m.st.pending = V(c, VR_x_m_init) == 1.0 ? 1.0 : 0.0;
    k->limited = k->u_max < INFINITY || k->u_rate_max < INFINITY;

    int mode = (int)V(c, VR_mode);
    if (mode < BASELINE || mode > L1)
        return INIT_ERR(c,
                        "%s: exitInitializationMode: mode: expected one of 0, 1, 2, 3, 4, "
                        "got %d",
                        c->name, mode);
    k->mode = mode;
    k->h_max = V(c, VR_h_max + mode);
    k->warned = 0;
    k->rho_lambda = V(c, VR_rho_lambda);
    k->rho_theta = V(c, VR_rho_theta);
    k->crm_gain = V(c, VR_crm_gain);
    if (k->rho_lambda < 0 || k->rho_theta < 0 || k->crm_gain < 0)
        return INIT_ERR(c,
                        "%s: exitInitializationMode: rho_lambda, rho_theta, crm_gain: "
                        "expected >= 0, got %g, %g, %g",
                        c->name, k->rho_lambda, k->rho_theta, k->crm_gain);
    /* A, B of eq. 4 and A_m = A + B Kx^T (eq. 5/7) */
    double A[NX][NX];
    memset(A, 0, sizeof A);
    for (int i = 0; i < N_P; i++) {
        for (int j = 0; j < N_P; j++) A[i][j] = V(c, VR_Ap + i * N_P + j);
        A[N_P][i] = -V(c, VR_Cp + i);
        k->Cp[i] = V(c, VR_Cp + i);
        k->B[i] = V(c, VR_Bp + i);
    }
    k->B[N_P] = 0.0;
    for (int i = 0; i < NX; i++) {
        k->Br[i] = i == N_P ? 1.0 : 0.0;
        k->Kx[i] = V(c, VR_Kx + i);
        k->Krc[i] = V(c, VR_Krc + i);
    }
    for (int i = 0; i < NX; i++)
        for (int j = 0; j < NX; j++) k->Am[i][j] = A[i][j] + k->B[i] * k->Kx[j];
    /* A_m Hurwitz <=> A_m^T X + X A_m = -I has a positive definite solution (Lyapunov) */
    double X[NX][NX];
    if (la_lyapunov(NX, &k->Am[0][0], 1.0, &X[0][0]) != 0 || !(la_min_eig_sym(NX, &X[0][0]) > 0))
        return INIT_ERR(c,
                        "%s: exitInitializationMode: Kx: expected A_m = A + B Kx^T Hurwitz "
                        "(eq. 5/7), got an A_m with an eigenvalue of real part >= 0 (no "
                        "positive definite solution of A_m^T X + X A_m = -I) for Kx = [%g, %g, "
                        "%g, %g]",
                        c->name, k->Kx[0], k->Kx[1], k->Kx[2], k->Kx[NX - 1]);
    double q = V(c, VR_q_P);
    if (!(q > 0))
        return INIT_ERR(c, "%s: exitInitializationMode: q_P: expected > 0, got %g", c->name, q);
    if (V(c, VR_P_auto) != 0.0) {
        if (la_lyapunov(NX, &k->Am[0][0], q, &k->P[0][0]) != 0)
            return INIT_ERR(c,
                            "%s: exitInitializationMode: P: the Lyapunov equation "
                            "A_m^T P + P A_m = -q_P I is singular",
                            c->name);
    } else {
        if (read_spd(c, VR_P, "P", k->P)) return -1;
    }
    for (int i = 0; i < NX; i++) {
        double acc = 0.0;
        for (int j = 0; j < NX; j++) acc += k->P[i][j] * k->B[j];
        k->PB[i] = acc;
    }
    /* mode 4 (L1): checked in every mode, as the Python core does */
    k->l1_omega = V(c, VR_l1_omega);
    if (!(k->l1_omega > 0))
        return INIT_ERR(c, "%s: exitInitializationMode: l1_omega: expected > 0 rad/s, got %g",
                        c->name, k->l1_omega);
    for (int i = 0; i < NX; i++)
        for (int j = 0; j < NX; j++) k->As[i][j] = V(c, VR_l1_As + i * NX + j);
    if (la_lyapunov(NX, &k->As[0][0], 1.0, &X[0][0]) != 0 || !(la_min_eig_sym(NX, &X[0][0]) > 0))
        return INIT_ERR(c,
                        "%s: exitInitializationMode: l1_As: expected a Hurwitz matrix (the "
                        "L1 state predictor's error dynamics), got one with an eigenvalue of "
                        "real part >= 0 (no positive definite solution of As^T X + X As = -I)",
                        c->name);
    for (int i = 0; i < N_P; i++)
        for (int j = 0; j < N_P; j++) k->Ap[i][j] = A[i][j];
    /* B's largest entry (the first of equal ones); B != 0, as A_m Hurwitz needs */
    k->matched = 0;
    for (int i = 1; i < NX; i++)
        if (fabs(k->B[i]) > fabs(k->B[k->matched])) k->matched = i;
    return rta_configure(c, k);
}

static int state_finite(const ModelState *s)
{
    if (s->pending != 0.0 && s->pending != 1.0) return 0;
    if (s->l1_started != 0.0 && s->l1_started != 1.0) return 0;
    double acc = s->xe + s->u_prev + s->h_prev + s->uf;
    for (int i = 0; i < NX; i++) acc += s->xm[i] + s->lam[i] + s->xh[i] + s->sig[i];
    for (int i = 0; i < N_THETA; i++) acc += s->th[i];
    /* the monitor (racfmu.runtime.assurance.check_monitor) */
    const double *m = s->mon;
    if (!(m[0] == 0.0 || m[0] == 1.0) || !(m[1] >= 0 && m[1] <= 5 && m[1] == floor(m[1])) ||
        (m[1] == 0.0) != (m[0] == 0.0) || !(m[2] >= 0 && m[2] == floor(m[2])) ||
        !(m[3] >= 0 && m[4] >= 0 && m[5] >= 0 && m[6] >= 0 && m[6] <= 1))
        return 0;
    for (int i = 0; i < N_MON; i++) acc += m[i];
    return isfinite(acc) && s->h_prev >= 0;
}

int model_state_ok(const Instance *c) { return state_finite(&c->s.m.st); }

typedef struct {
    double u, u_bl, u_ad, u_rc, e[NX], u_unlimited;
    int limited;
} Control;

/* u = u_bl + u_ad + u_rc (eq. 6) with its parts into o, then the limits of u */
static void sum_and_limit(const ModelConfig *k, const ModelState *s, double u_bl, double u_ad,
                          double u_rc, Control *o)
{
    double u = u_bl + u_ad + u_rc;
    o->u_bl = u_bl;
    o->u_ad = u_ad;
    o->u_rc = u_rc;
    o->u_unlimited = u;
    o->u =
        k->limited ? fmu_limit(u, k->u_max, k->u_rate_max, s->h_prev > 0, s->u_prev, s->h_prev) : u;
    o->limited = o->u != u;
}

/* the control law (eq. 6-11), then the limits of u */
static void control(const ModelConfig *k, const ModelState *s, const double *xp, Control *o)
{
    double x[NX];
    for (int i = 0; i < N_P; i++) x[i] = xp[i];
    x[N_P] = s->xe;
    double u_bl = 0.0, u_ad = 0.0, u_rc = 0.0;
    for (int i = 0; i < NX; i++) {
        o->e[i] = x[i] - s->xm[i];
        u_bl += k->Kx[i] * x[i];
    }
    if (k->mode == L1) {
        u_ad = s->uf; /* the filter's output (racfmu.runtime.core.control) */
    } else if (k->mode != BASELINE) {
        double a = 0.0, b = 0.0, phi[N_THETA > 0 ? N_THETA : 1];
        for (int i = 0; i < NX; i++) a += s->lam[i] * x[i];
        regressor(x, phi);
        for (int i = 0; i < N_THETA; i++) b += s->th[i] * phi[i];
        u_ad = a + b;
    }
    if (k->mode == ROBUST)
        for (int i = 0; i < NX; i++) u_rc += k->Krc[i] * o->e[i];
    sum_and_limit(k, s, u_bl, u_ad, u_rc, o);
}

static void measured(const Instance *c, double *xp)
{
    for (int i = 0; i < N_P; i++) xp[i] = c->s.v[INPUT_VRS[1 + i]]; /* inputs: r, x_p */
}

/* ---- run-time assurance (racfmu.runtime.assurance) ---- */
enum { RTA_V_TRIP = 1, RTA_NOT_FINITE = 2, RTA_ESTIMATE = 3, RTA_ERROR = 4, RTA_SATURATED = 5 };

typedef struct {
    Control out, act; /* the command as sent, the active mode's own */
    double V, mon[N_MON];
} Sent;

/* V = (x - x*(r))^T P_s (x - x*(r)) (lyapunov_value) */
static double lyapunov_value(const ModelConfig *k, const double *x, double r)
{
    double d[NX], V = 0.0;
    for (int i = 0; i < NX; i++) d[i] = x[i] - r * k->rta_xr[i];
    for (int i = 0; i < NX; i++) {
        double acc = 0.0;
        for (int j = 0; j < NX; j++) acc += k->rta_P[i][j] * d[j];
        V += d[i] * acc;
    }
    return V;
}

static double norm(int n, const double *v)
{
    double acc = 0.0;
    for (int i = 0; i < n; i++) acc += v[i] * v[i];
    return sqrt(acc);
}

/* u = u_bl + w u_ad + w u_rc, then the limits (weighted) */
static void weighted(const ModelConfig *k, const ModelState *s, const double *xp, double w,
                     Control *o)
{
    Control a;
    control(k, s, xp, &a);
    *o = a;
    sum_and_limit(k, s, a.u_bl, w == 0.0 ? 0.0 : w * a.u_ad, w == 0.0 ? 0.0 : w * a.u_rc, o);
}

/* the command at a point under the monitor's state (command) */
static void command(const ModelConfig *k, const ModelState *s, const double *xp, double r, Sent *o)
{
    double x[NX];
    control(k, s, xp, &o->act);
    for (int i = 0; i < N_P; i++) x[i] = xp[i];
    x[N_P] = s->xe;
    o->V = lyapunov_value(k, x, r);
    memcpy(o->mon, s->mon, sizeof o->mon);
    if (!k->rta || (s->mon[0] == 0.0 && isfinite(o->act.u_unlimited))) {
        o->out = o->act;
        return;
    }
    if (s->mon[0] == 0.0) { /* a non-finite u: the baseline at once */
        o->mon[0] = 1.0;
        o->mon[1] = RTA_NOT_FINITE;
        o->mon[2] = s->mon[2] + 1.0;
        o->mon[6] = 0.0;
        weighted(k, s, xp, 0.0, &o->out);
        return;
    }
    weighted(k, s, xp, s->mon[6], &o->out);
}

static double faded(const ModelConfig *k, double w, double h)
{
    return k->fade > 0 ? fmax(0.0, w - h / k->fade) : 0.0;
}

/* the active mode again: x_e kept, x_m = x, every estimate 0 (restart) */
static void restart(ModelState *s, const double *xp)
{
    for (int i = 0; i < N_P; i++) s->xm[i] = xp[i];
    s->xm[N_P] = s->xe;
    for (int i = 0; i < NX; i++) s->lam[i] = s->xh[i] = s->sig[i] = 0.0;
    for (int i = 0; i < N_THETA; i++) s->th[i] = 0.0;
    s->uf = 0.0;
    s->l1_started = 0.0;
}

/* the monitor's decision at the step (decide): mon for the next point; s restarted when the
   active mode takes over again */
static void decide(const ModelConfig *k, const Sent *o, ModelState *s, const double *xp, double h,
                   double h_prev, double *mon)
{
    memcpy(mon, o->mon, sizeof o->mon);
    if (!k->rta) return;
    if (mon[0] == 0.0) {
        mon[3] = norm(NX, o->act.e) > k->e_max ? mon[3] + h_prev : 0.0;
        mon[4] = o->act.limited ? mon[4] + h_prev : 0.0;
        int why = 0;
        if (o->V > k->V_trip)
            why = RTA_V_TRIP;
        else if (k->mode >= MRAC && k->mode <= CRM &&
                 (norm(NX, s->lam) > k->lambda_bound || norm(N_THETA, s->th) > k->theta_bound))
            why = RTA_ESTIMATE;
        else if (mon[3] > k->dwell)
            why = RTA_ERROR;
        else if (mon[4] > k->dwell)
            why = RTA_SATURATED;
        if (!why) {
            mon[0] = mon[1] = mon[5] = 0.0;
            mon[6] = 1.0;
            return;
        }
        mon[0] = 1.0;
        mon[1] = why;
        mon[2] = mon[2] + 1.0;
        mon[5] = h;
        mon[6] = faded(k, 1.0, h);
        return;
    }
    if (!k->rta_latch && mon[5] >= k->dwell && o->V <= k->V_back && !o->out.limited) {
        mon[0] = mon[1] = mon[3] = mon[4] = mon[5] = 0.0;
        mon[6] = 1.0;
        restart(s, xp);
        return;
    }
    mon[5] = mon[5] + h;
    mon[6] = faded(k, mon[6], h);
}

/* x_m_init = 1 before the first doStep: the reference model at the plant's state,
   x_m = x = [x_p; x_e], so e = 0 (racfmu.runtime.core.reference_from_plant) */
static void reference_from_plant(ModelState *s, const double *xp)
{
    if (s->pending == 0.0) return;
    for (int i = 0; i < N_P; i++) s->xm[i] = xp[i];
    s->xm[N_P] = s->xe;
}

void model_outputs(Instance *c, double out[])
{
    ModelState *s = &c->s.m.st;
    double xp[N_P];
    Sent sent;
    measured(c, xp);
    reference_from_plant(s, xp);
    command(&c->s.m.cfg, s, xp, c->s.v[INPUT_VRS[0]], &sent);
    const Control o = sent.out;
    /* the table's order: u, u_bl, u_ad, u_rc, xe, xm, e, lambda_hat, theta_hat,
       u_unlimited, limited, sigma_m_hat, sigma_um_hat (mode 4's, else 0), V and the monitor */
    int j = 0;
    out[j++] = o.u;
    out[j++] = o.u_bl;
    out[j++] = o.u_ad;
    out[j++] = o.u_rc;
    out[j++] = s->xe;
    for (int i = 0; i < NX; i++) out[j++] = s->xm[i];
    for (int i = 0; i < NX; i++) out[j++] = o.e[i];
    for (int i = 0; i < NX; i++) out[j++] = s->lam[i];
    for (int i = 0; i < N_THETA; i++) out[j++] = s->th[i];
    out[j++] = o.u_unlimited;
    out[j++] = o.limited ? 1.0 : 0.0;
    for (int i = 0; i < NX; i++) out[j++] = c->s.m.cfg.mode == L1 ? s->sig[i] : 0.0;
    out[j++] = sent.V; /* V, rta_active, rta_reason, rta_switches */
    for (int i = 0; i < 3; i++) out[j++] = sent.mon[i];
}

/* y = [x_m, x, r, c, I_0, J]: x_m' = (A_m - l I) x_m + l x + B_r r - B v (eq. 5, with the
   hedge v as column `extra` when >= 0), x' = c e_n (eq. 2), I_0' = e^T P B (eq. 10, 14),
   J' = I_0; E = e^{F h} */
static void exact_map(const ModelConfig *k, double h, int hedge, double *E, int N)
{
    double F[LA_MAX * LA_MAX];
    const int n = NX, ir = 2 * NX, ic = 2 * NX + 1, i0 = 2 * NX + 2, ij = 2 * NX + 3;
    const double l = k->mode == CRM ? k->crm_gain : 0.0;
    memset(F, 0, sizeof F);
    for (int i = 0; i < n; i++) {
        for (int j = 0; j < n; j++) F[i * N + j] = k->Am[i][j] - (i == j ? l : 0.0);
        F[i * N + n + i] = l;
        if (hedge)
            F[i * N + 2 * NX + 4] = -k->B[i];
        else
            F[i * N + ir] = k->Br[i];
        F[i0 * N + n + i] = k->PB[i];
        F[i0 * N + i] = -k->PB[i];
    }
    if (!hedge) F[(2 * n - 1) * N + ic] = 1.0; /* x_e' = c */
    F[ij * N + i0] = 1.0;
    for (int i = 0; i < N * N; i++) F[i] *= h;
    la_expm(N, F, E);
}

static void step_map(ModelConfig *k, double h)
{
    if (k->map_h == h) return;
    enum { N = 2 * NX + 4 };
    double E[LA_MAX * LA_MAX];
    const int i0 = 2 * NX + 2, ij = 2 * NX + 3;
    exact_map(k, h, 0, E, N);
    for (int j = 0; j < NZ; j++) {
        for (int i = 0; i < NX; i++) k->rows[i][j] = E[i * N + j];
        k->rows[NX][j] = E[i0 * N + j];
        k->rows[NX + 1][j] = h * E[i0 * N + j] - E[ij * N + j];
    }
    k->map_h = h;
}

static void hedge_map(ModelConfig *k, double h)
{
    if (k->hedge_h == h) return;
    enum { N = 2 * NX + 5 };
    double E[LA_MAX * LA_MAX];
    const int i0 = 2 * NX + 2, ij = 2 * NX + 3, iv = 2 * NX + 4;
    exact_map(k, h, 1, E, N);
    for (int i = 0; i < NX; i++) k->hedge[i] = E[i * N + iv];
    k->hedge[NX] = E[i0 * N + iv];
    k->hedge[NX + 1] = h * E[i0 * N + iv] - E[ij * N + iv];
    k->hedge_h = h;
}

/* mode 4's maps over h (racfmu.runtime.core.l1_map): y = [x_hat, x, c, u, v] with
   x_hat' = A_s (x_hat - x) + [A_p x_p + B_p u; c] + v, x' = c e_n; E = e^{F h}. The rows of
   x_hat(t + h), the law Phi^-1 e^{A_s h} (Phi: E's v block) and the filter's e^{-omega h} */
static int l1_map(ModelConfig *k, double h)
{
    if (k->l1_h == h) return 0;
    enum { N = 3 * NX + 2 };
    const int n = NX, ic = 2 * NX, iu = 2 * NX + 1, iv = 2 * NX + 2;
    double F[LA_MAX * LA_MAX], E[LA_MAX * LA_MAX], eAs[NX * NX], Phi[NX * NX];
    memset(F, 0, sizeof F);
    for (int i = 0; i < n; i++)
        for (int j = 0; j < n; j++) {
            F[i * N + j] = k->As[i][j];
            F[i * N + n + j] = -k->As[i][j];
        }
    for (int i = 0; i < N_P; i++) {
        for (int j = 0; j < N_P; j++) F[i * N + n + j] += k->Ap[i][j];
        F[i * N + iu] = k->B[i];
    }
    F[N_P * N + ic] = 1.0;         /* x_hat_e' gets c */
    F[(2 * n - 1) * N + ic] = 1.0; /* x_e' = c */
    for (int i = 0; i < n; i++) F[i * N + iv + i] = 1.0;
    for (int i = 0; i < N * N; i++) F[i] *= h;
    la_expm(N, F, E);
    for (int i = 0; i < n; i++)
        for (int j = 0; j < N; j++) k->l1_rows[i][j] = E[i * N + j];
    for (int i = 0; i < n; i++)
        for (int j = 0; j < n; j++) {
            eAs[i * n + j] = E[i * N + j];
            Phi[i * n + j] = E[i * N + iv + j];
        }
    if (la_solve(n, n, Phi, eAs, &k->l1_law[0][0]) != 0) return -1;
    k->l1_decay = exp(-k->l1_omega * h);
    k->l1_gain = -expm1(-k->l1_omega * h);
    k->l1_h = h;
    return 0;
}

/* mode 4's part of the state at t + h (racfmu.runtime.core.l1_step) */
static void l1_advance(const ModelConfig *k, const ModelState *s, const double *x, double c,
                       double u, ModelState *o)
{
    const int n = NX;
    double xh[NX], xt[NX], v[NX], z[3 * NX + 2];
    for (int i = 0; i < n; i++) {
        xh[i] = s->l1_started != 0.0 ? s->xh[i] : x[i];
        xt[i] = xh[i] - x[i];
    }
    for (int i = 0; i < n; i++) {
        double acc = 0.0;
        for (int j = 0; j < n; j++) acc += k->l1_law[i][j] * xt[j];
        v[i] = -acc;
    }
    for (int i = 0; i < n; i++) {
        z[i] = xh[i];
        z[n + i] = x[i];
        z[2 * n + 2 + i] = v[i];
    }
    z[2 * n] = c;
    z[2 * n + 1] = u;
    for (int i = 0; i < n; i++) {
        double acc = 0.0;
        for (int j = 0; j < 3 * n + 2; j++) acc += k->l1_rows[i][j] * z[j];
        o->xh[i] = acc;
    }
    const int m = k->matched;
    double sm = v[m] / k->B[m];
    o->sig[0] = sm;
    for (int j = 0, q = 1; j < n; j++)
        if (j != m) o->sig[q++] = v[j] - k->B[j] * sm;
    o->uf = k->l1_decay * s->uf + k->l1_gain * -sm;
    o->l1_started = 1.0;
}

/* v0 + Proj(v0, dv) with f(v) = (|v|^2 - vmax^2) / (eps vmax^2), then |v| <= vmax
   sqrt(1 + eps) (Lavretsky & Wise; racfmu.runtime.core._project) */
static void project(int n, const double *v0, double *dv, double vmax, double eps, double *v1)
{
    double nn = 0.0, out = 0.0, norm2 = 0.0;
    for (int i = 0; i < n; i++) nn += v0[i] * v0[i];
    double f = (nn - vmax * vmax) / (eps * vmax * vmax);
    for (int i = 0; i < n; i++) out += dv[i] * v0[i];
    if (f > 0 && out > 0) {
        double kk = f * out / nn;
        for (int i = 0; i < n; i++) dv[i] = dv[i] - kk * v0[i];
    }
    for (int i = 0; i < n; i++) {
        v1[i] = v0[i] + dv[i];
        norm2 += v1[i] * v1[i];
    }
    double bound = vmax * sqrt(1.0 + eps), norm = sqrt(norm2);
    if (norm > bound)
        for (int i = 0; i < n; i++) v1[i] = v1[i] * (bound / norm);
}

/* the controller state at t + h with r and x_p held (racfmu.runtime.core.step) */
static void advance(ModelConfig *k, const ModelState *s, double r, const double *xp, double h,
                    double hedge, double u, ModelState *o)
{
    const int n = NX;
    double xe = s->xe, cs = 0.0;
    for (int i = 0; i < N_P; i++) cs += k->Cp[i] * xp[i];
    double c = r - cs; /* x_e' (eq. 2) */
    int hedging = hedge != 0.0 && k->anti_windup;
    if (hedging) {
        double dudxe = k->Kx[n - 1] + (k->mode >= MRAC && k->mode <= CRM ? s->lam[n - 1] : 0.0) +
                       (k->mode == ROBUST ? k->Krc[n - 1] : 0.0);
        if (hedge * dudxe * c > 0) c = 0.0; /* conditional integration */
    }
    double z[NZ];
    for (int i = 0; i < n; i++) z[i] = s->xm[i];
    for (int i = 0; i < N_P; i++) z[n + i] = xp[i];
    z[2 * n - 1] = xe;
    z[2 * n] = r;
    z[2 * n + 1] = c;
    step_map(k, h);
    double y[NX + 2];
    for (int i = 0; i < n + 2; i++) {
        double acc = 0.0;
        for (int j = 0; j < NZ; j++) acc += k->rows[i][j] * z[j];
        y[i] = acc;
    }
    double w0 = y[n], w1 = y[n + 1];
    if (hedging) {
        hedge_map(k, h);
        for (int i = 0; i < n; i++) y[i] = y[i] + k->hedge[i] * hedge;
        w0 = w0 + k->hedge[n] * hedge;
        w1 = w1 + k->hedge[n + 1] * hedge;
    }
    *o = *s;
    o->xe = xe + c * h;
    for (int i = 0; i < n; i++) o->xm[i] = y[i];
    if (k->mode == BASELINE) return;
    if (k->mode == L1) { /* lambda_hat, theta_hat kept; the maps were made by model_step */
        double x[NX];
        for (int i = 0; i < N_P; i++) x[i] = xp[i];
        x[N_P] = xe;
        l1_advance(k, s, x, c, u, o);
        return;
    }
    double gl = -k->rho_lambda * w0, gt = -k->rho_theta * w0;
    double dlam[NX], dth[N_THETA > 0 ? N_THETA : 1], phi[N_THETA > 0 ? N_THETA : 1];
    double lam[NX], th[N_THETA > 0 ? N_THETA : 1];
    for (int i = 0; i < N_P; i++) dlam[i] = gl * xp[i];
    dlam[n - 1] = -k->rho_lambda * (xe * w0 + c * w1);
    regressor(xp, phi);
    for (int i = 0; i < N_THETA; i++) dth[i] = gt * phi[i];
    memcpy(lam, s->lam, sizeof lam);
    memcpy(th, s->th, sizeof(double) * N_THETA);
    double leak = 0.0;
    if (k->law_modified) {
        double e0[NX], en = 0.0, ePB = 0.0;
        for (int i = 0; i < N_P; i++) e0[i] = xp[i] - s->xm[i];
        e0[n - 1] = xe - s->xm[n - 1];
        for (int i = 0; i < n; i++) en += e0[i] * e0[i];
        if (k->dead_zone != 0 && sqrt(en) <= k->dead_zone) return; /* no adaptation */
        for (int i = 0; i < n; i++) ePB += e0[i] * k->PB[i];
        leak = k->sigma_mod + k->e_mod * fabs(ePB);
    }
    if (leak != 0.0) {
        double kl = exp(-k->rho_lambda * leak * h), kt = exp(-k->rho_theta * leak * h);
        for (int i = 0; i < n; i++) lam[i] = lam[i] * kl;
        for (int i = 0; i < N_THETA; i++) th[i] = th[i] * kt;
    }
    if (k->projection) {
        project(n, lam, dlam, k->lambda_hat_max, k->projection_eps, o->lam);
        project(N_THETA, th, dth, k->theta_hat_max, k->projection_eps, o->th);
        return;
    }
    for (int i = 0; i < n; i++) o->lam[i] = lam[i] + dlam[i];
    for (int i = 0; i < N_THETA; i++) o->th[i] = th[i] + dth[i];
}

Status model_step(Instance *c, double t, double h)
{
    ModelConfig *k = &c->s.m.cfg;
    ModelState cur = c->s.m.st, next, *s = &cur; /* (the instance's state changes on success) */
    if (h > k->h_max && !k->warned) {            /* once per run: a master's step, not an error */
        k->warned = 1;
        fmu_log(c, ST_WARNING,
                "%s: doStep: communication step h = %g s is above h_max = %g s "
                "of mode %d (the frozen loop's stability limit, racfmu margins): the closed "
                "loop may diverge",
                c->name, h, k->h_max, k->mode);
    }
    double xp[N_P], hedge = 0.0;
    measured(c, xp);
    reference_from_plant(s, xp);
    s->pending = 0.0;
    double u_prev = s->u_prev, u = 0.0, mon[N_MON];
    ModelState s0 = *s; /* the state the step starts from (restarted by the monitor) */
    memcpy(mon, s->mon, sizeof mon);
    if (k->rta) { /* the monitor's decision, then the step (racfmu.runtime.assurance.advance) */
        Sent sent;
        command(k, s, xp, c->s.v[INPUT_VRS[0]], &sent);
        decide(k, &sent, &s0, xp, h, s->h_prev, mon);
        hedge = sent.out.u_unlimited - sent.out.u;
        u_prev = u = sent.out.u;
    } else if (k->limited || k->mode == L1) {
        /* the command u sent at t (L1's predictor is driven by it), its limiting, the hedge */
        Control o;
        control(k, s, xp, &o);
        hedge = o.u_unlimited - o.u;
        u_prev = u = o.u;
    }
    if (k->mode == L1 && l1_map(k, h) != 0)
        return fmu_error(c,
                         "%s: doStep at t = %.16g: l1_As: Phi(h) = int_0^h e^(A_s t) dt is "
                         "singular at h = %g s: expected an invertible Phi (a Hurwitz l1_As); "
                         "state unchanged",
                         c->name, t, h);
    advance(k, &s0, c->s.v[INPUT_VRS[0]], xp, h, hedge, u, &next);
    if (mon[0] != 0.0) { /* the baseline flies: the estimates frozen (freeze) */
        memcpy(next.lam, s0.lam, sizeof next.lam);
        memcpy(next.th, s0.th, sizeof next.th);
        memcpy(next.xh, s0.xh, sizeof next.xh);
        memcpy(next.sig, s0.sig, sizeof next.sig);
        next.uf = s0.uf;
        next.l1_started = s0.l1_started;
    }
    memcpy(next.mon, mon, sizeof mon);
    next.u_prev = u_prev;
    next.h_prev = h;
    if (!state_finite(&next))
        return fmu_error(c,
                         "%s: doStep at t = %.16g: the state would not stay finite over "
                         "[%.16g, %.16g] s; state unchanged",
                         c->name, t, t, t + h);
    next.pending = 0.0;
    c->s.m.st = next;
    return ST_OK;
}
