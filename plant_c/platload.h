/* The motion platform's loads on the four motors, the C twin of plant_py/platload.py
 * (PlatformLoad): pure, no I/O, no clock. docs/platform.md, "The loads in the emulator", derives
 * it.
 *
 * At the start of every plant step, from the channels' true shaft angles and accelerations: when
 * a jack angle moved more than p->move_rad from the angles theta* of the last derivation, the pose
 * q by the forward kinematics of the jack lengths (to p->tol_m, Newton from the last pose moved by
 * its dq/dtheta) and the rigid-body loads at q (M_theta, K_theta, tau), derived at theta* = theta
 * and held until the next such step; then at every step per channel i
 * dJ_i = M_theta[i][i], dks_i = K_theta[i][i], dload_i = tau_i - K_theta[i][i] theta*_i +
 * sum_{j != i} (K_theta[i][j] (theta_j - theta*_j) + M_theta[i][j] a_j). The same arithmetic in
 * the same order as the Python (tests/unit/test_platload_c.py: within 1e-9 relative along
 * trajectories). */
#ifndef PLATLOAD_H
#define PLATLOAD_H

#include "platload_defs.h" /* platload_params_t, platload_state_t (generated, protocol/cdefs.py) */

/* The state at the neutral pose (q = 0) and its loads. Returns 0, or -1 when the neutral pose is
 * singular (a geometry plant_py/platform.py would refuse). */
int platload_init(const platload_params_t *p, platload_state_t *s);

/* One step's terms from theta_rad[4], accel_rad_s2[4] (the channels' state at the step's start)
 * into d_j (kg m^2), d_ks (Nm/rad), d_load (Nm), each [4]. Returns 0, or 1 when the step derives
 * and the four lengths have no pose (or a singular one): counted in s->errors, the last pose's
 * loads used, and the next step derives again. */
int platload_step(const platload_params_t *p, platload_state_t *s, const double *theta_rad,
                  const double *accel_rad_s2, double *d_j, double *d_ks, double *d_load);

#endif
