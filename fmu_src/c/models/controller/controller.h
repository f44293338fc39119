/*
 * controller.h: the model data of the native RobustAdaptiveController (controller.c).
 * N_P and N_THETA come from model_vars.h (the design's plant and regressor).
 */
#ifndef RACFMU_CONTROLLER_H
#define RACFMU_CONTROLLER_H

#define NX (N_P + 1)    /* x = [x_p; x_e] (eq. 3) */
#define NZ (2 * NX + 2) /* z = [x_m, x, r, c] of the step map */

typedef struct {
    int mode;
    double Cp[N_P], Am[NX][NX], Kx[NX], Krc[NX], P[NX][NX], PB[NX], Br[NX], B[NX];
    double rho_lambda, rho_theta, crm_gain;
    /* the robustness modifications and limits (beyond the paper; defaults: the paper's law) */
    int projection, anti_windup, law_modified, limited;
    double lambda_hat_max, theta_hat_max, projection_eps, sigma_mod, e_mod, dead_zone;
    double u_max, u_rate_max;
    /* the exact step map of the last step size (0: none yet), and the hedge's column */
    double map_h, rows[NX + 2][NZ];
    double hedge_h, hedge[NX + 2];
    /* mode 4 (L1): the filter bandwidth, the predictor's A_s and nominal A_p, the index of
       B's largest entry (B_um: the other unit vectors) and the maps of the last step size */
    double l1_omega, As[NX][NX], Ap[N_P][N_P];
    int matched;
    double l1_h, l1_rows[NX][3 * NX + 2], l1_law[NX][NX], l1_decay, l1_gain;
    /* the active mode's stable-step limit h_max[mode + 1] and whether this run warned */
    double h_max;
    int warned;
    /* run-time assurance (racfmu.runtime.assurance): on, P_s, x*(1) = -A_m^-1 B_r, the levels,
       the bound of |e|, the dwell, the fade-out, the latch, the estimates' bounds */
    int rta, rta_latch;
    double rta_P[NX][NX], rta_xr[NX], V_trip, V_back, e_max, dwell, fade;
    double lambda_bound, theta_bound;
} ModelConfig;

/* the monitor's state: active, reason, switches, t_e, t_sat, t_base, weight */
#define N_MON 7

typedef struct {
    double xe, xm[NX], lam[NX], th[N_THETA];
    double u_prev, h_prev; /* the command at the last point and the time since (0: none) */
    double pending;        /* 1: x_m_init = 1 before the first doStep (x_m follows x), else 0 */
    /* mode 4 (L1): the predictor, the filter's output, [sigma_m_hat, sigma_um_hat] held over
       the last step, and 1 once the predictor has met the plant */
    double xh[NX], uf, sig[NX], l1_started;
    double mon[N_MON]; /* run-time assurance: the monitor's state (racfmu.runtime.assurance) */
} ModelState;

#endif
