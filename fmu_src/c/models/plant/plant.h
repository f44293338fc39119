/*
 * plant.h: the model data of the native AircraftShortPeriod (plant.c). N_P, N_THETA_P and
 * the disturbance come from model_vars.h and model_data.c (the model folder's plant.toml).
 */
#ifndef RACFMU_PLANT_H
#define RACFMU_PLANT_H

typedef struct {
    int kind; /* 0 cos, 1 sin, 2 const */
    double amplitude, omega;
} DistTerm;

typedef struct {
    double Lambda, theta_p[N_THETA_P > 0 ? N_THETA_P : 1];
} Effect; /* what a failure changes */

typedef struct {
    double Ap[N_P][N_P], Bp[N_P], d_amp[N_P], theta_sin, max_step, tau_act;
    Effect nominal, failed;
    double t_fail; /* inf: never */
    double u_limit, u_rate_limit, noise_std[N_P];
    uint64_t noise_seed;
    double u_delay; /* transport delay of u [s], a whole number of steps (0: none) */
} ModelConfig;

/* mirror of racfmu.runtime.plant.MAX_DELAY_STEPS and MAX_DELAY */
#define MAX_DELAY_STEPS 4096
#define MAX_DELAY       10.0

typedef struct {
    double x[N_P + 1];      /* alpha, theta, q and, with tau_act > 0, the deflection */
    double t;               /* the time of x */
    double ua_prev, h_prev; /* the last deflection commanded and the time since (0: none) */
    /* u_delay: the commands of the last fifo_n communication points, the oldest at
       fifo[fifo_head] (a ring of MAX_DELAY_STEPS), and the run's step (0: none yet) */
    double fifo[MAX_DELAY_STEPS];
    long fifo_n, fifo_head;
    double h_delay;
    int failed; /* Model Exchange: the failure at t_fail has happened (a time event) */
} ModelState;

#endif
