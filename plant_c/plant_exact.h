/* The exact plant integrator, shared by sim_batch.c and plant_core.c (plant_exact.c). */
#ifndef PLANT_EXACT_H
#define PLANT_EXACT_H

#include "plant_params.h" /* SIM_BATCH_N_PLANT, PLANT_P_* (generated) */

typedef struct {
    double p11, p12, p21, p22, psi1, psi2;
} coeffs_t;

/* One channel: constants derived from its parameters, and its state. */
typedef struct {
    double kt_ra, load, J, ks, f, Ts, Tr, inv_J, k, c, mu, q2, th_lo, th_hi, half_period_s, cpr_2pi;
    int frictionless;
    coeffs_t full;  /* coefficients for full_dt (model.py caches them per dt) */
    double full_dt; /* any other step length computes its own */
    double th, w, accel;
    int stuck, at_stop;
} pch_t;

/* p: SIM_BATCH_N_PLANT doubles (plant_params.h order); state zero (theta = w = 0, free). */
void pch_init(pch_t *c, const double *p, double dt);
/* The channel with another J (> 0), ks and load torque from now on, its state kept: what pch_init
 * of its parameters with those three changed would give (model.py: _Channel(eff), the state
 * kept). A J and ks equal to the channel's keep its derived constants (model.py likewise). */
void pch_retune(pch_t *c, double J, double ks, double load, double dt);
/* A load term's step (model.py Plant._apply_load, one channel): the channel from now on with its
 * constant parameters p plus (dj, dks, dl), by pch_retune. Returns 0, or -1 (the channel
 * unchanged) when J <= 0, ks < 0 or the load is not finite; jkl (NULL: not wanted) gets the J, ks
 * and load torque either way. */
int pch_apply_load(pch_t *c, const double *p, double dj, double dks, double dl, double dt,
                   double *jkl);
/* Advance by h > 0 with voltage v held (model.py Plant._step_exact). */
void step_exact(pch_t *c, double h, double v);

#endif
