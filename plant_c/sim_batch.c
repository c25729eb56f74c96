/* sim_batch_run (law_batch.h): the sim tier of rig/sim/closedloop.py for many cases at once.
 *
 * The plant is plant_py/model.py's "exact" integrator, ported in plant_exact.c (one copy, shared
 * with the emulator's C core plant_core.c); tests/unit/test_sweep_kernel.py compares the batch
 * with the Python sim tier with ==. A platform case adds the load term of platload.c at every
 * step, as rig.sim with plant_py/platload.py (tests/unit/test_sweep_platform_c.py). */
#include <math.h>
#include <string.h>

#include "law_batch.h"
#include "plant_exact.h"
#include "platload.h"

/* closedloop.c_round: C99 round() of u / 1 mV, times 1 mV. */
static double wire_voltage(double u) {
    return round(u / 1e-3) * 1e-3;
}

/* The platform's load term at the step's start (model.py Plant._apply_load): each channel runs the
 * step with its constant params + (dJ, dks, dload), the state kept; while the term holds dJ and
 * dks (platload.h) only the load changes (pch_apply_load). Returns 0, or SIM_BATCH_ERR_LOAD when a
 * channel's J <= 0, ks < 0 or load not finite (Python: PlantError). */
static int apply_load(const platload_params_t *plat, platload_state_t *ps, pch_t *pl,
                      const double *base_p, double dt_s) {
    enum { NC = SIM_BATCH_N_CH };
    double th[NC], acc[NC], dj[NC], dks[NC], dl[NC];
    for (int c = 0; c < NC; c++) {
        th[c] = pl[c].th;
        acc[c] = pl[c].accel;
    }
    platload_step(plat, ps, th, acc, dj, dks, dl);
    for (int c = 0; c < NC; c++) {
        if (pch_apply_load(&pl[c], base_p + (size_t)c * SIM_BATCH_N_PLANT, dj[c], dks[c], dl[c],
                           dt_s, NULL) != 0) {
            return SIM_BATCH_ERR_LOAD;
        }
    }
    return 0;
}

int sim_batch_run(int n_cases, int n_max, double dt_s, const double *law_p, const double *plant_p,
                  const int32_t *n_cycles, const double *ref, int wire,
                  const platload_params_t *plat, int64_t *load_errors, double *w, double *wdot,
                  double *theta, int64_t *counts, double *u, uint8_t *sat, uint8_t *stuck,
                  int32_t *status) {
    int ran = 0;
    enum { NC = SIM_BATCH_N_CH };
    for (int i = 0; i < n_cases; i++) {
        law_batch_ch_t law[NC];
        pch_t pl[NC];
        double u_hold[NC] = {0.0, 0.0, 0.0, 0.0};
        double u_next[NC];
        int32_t cts32[NC];
        status[i] = 0;
        for (int c = 0; c < NC; c++) {
            const int rc =
                law_batch_init(&law[c], law_p + ((size_t)i * NC + c) * LAW_BATCH_N_PARAMS);
            if (rc != LAW_OK && status[i] == 0) {
                status[i] = rc;
            }
            pch_init(&pl[c], plant_p + ((size_t)i * NC + c) * SIM_BATCH_N_PLANT, dt_s);
        }
        platload_state_t ps;
        if (status[i] == 0 && plat != NULL && platload_init(&plat[i], &ps) != 0) {
            status[i] = SIM_BATCH_ERR_LOAD;
        }
        if (status[i] != 0) {
            continue;
        }
        const int n = n_cycles[i];
        for (int kk = 0; kk < n; kk++) {
            const size_t row = ((size_t)i * (size_t)n_max + (size_t)kk) * NC;
            for (int c = 0; c < NC; c++) {
                const pch_t *p = &pl[c];
                const int64_t cnt = (int64_t)floor(p->th * p->cpr_2pi);
                w[row + c] = p->w;
                wdot[row + c] = p->accel;
                theta[row + c] = p->th;
                stuck[row + c] = (uint8_t)p->stuck;
                counts[row + c] = cnt;
                cts32[c] = (int32_t)(uint32_t)(uint64_t)cnt; /* rig/law/claw.py _wrap_i32 */
            }
            law_batch_step(law, NC, cts32, ref + row, dt_s);
            for (int c = 0; c < NC; c++) {
                const double uk = law[c].out.u_V;
                u[row + c] = uk;
                sat[row + c] = (uint8_t)((law[c].out.flags & LAW_FLAG_SATURATED) != 0u);
                u_next[c] = wire ? wire_voltage(uk) : uk;
            }
            if (plat != NULL) {
                const int rc = apply_load(&plat[i], &ps, pl,
                                          plant_p + (size_t)i * NC * SIM_BATCH_N_PLANT, dt_s);
                if (rc != 0) {
                    status[i] = rc;
                    break;
                }
            }
            for (int c = 0; c < NC; c++) {
                step_exact(&pl[c], dt_s, u_hold[c]);
                u_hold[c] = u_next[c];
            }
        }
        if (plat != NULL && load_errors != NULL) {
            load_errors[i] = ps.errors;
        }
        if (status[i] == 0) {
            ran++;
        }
    }
    return ran;
}
