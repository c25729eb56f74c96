/* platload.h: plant_py/platload.py's scalar functions line for line (same operation order, so the
 * two agree to rounding). */
#include "platload.h"

#include <math.h>
#include <string.h>

enum { NJ = PLATLOAD_N_JACKS };
#define G_M_S2 9.80665 /* plant_py/platform.py G_M_S2 */

typedef double m3[3][3];

static void mul3(const m3 a, const m3 b, m3 out) {
    for (int i = 0; i < 3; i++) {
        for (int j = 0; j < 3; j++) {
            out[i][j] = a[i][0] * b[0][j] + a[i][1] * b[1][j] + a[i][2] * b[2][j];
        }
    }
}

static void mv3(const m3 a, const double *v, double *out) {
    for (int i = 0; i < 3; i++) {
        out[i] = a[i][0] * v[0] + a[i][1] * v[1] + a[i][2] * v[2];
    }
}

static double dot3(const double *a, const double *b) {
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
}

/* (p, R, dp/dq_k, dR/dq_k) of pose q, R = Rz(psi) Ry(theta) Rx(phi) (platload.py _frame). */
static void frame(const platload_params_t *g, const double *q, double p[3], m3 r, double dp[NJ][3],
                  m3 dr[NJ]) {
    const double cf = cos(q[1]), sf = sin(q[1]);
    const double ct = cos(q[2]), st = sin(q[2]);
    const double cp = cos(q[3]), sp = sin(q[3]);
    const double sts = st * sf, stc = st * cf;
    const m3 rr = {{cp * ct, cp * sts - sp * cf, cp * stc + sp * sf},
                   {sp * ct, sp * sts + cp * cf, sp * stc - cp * sf},
                   {-st, ct * sf, ct * cf}};
    memcpy(r, rr, sizeof rr);
    memset(dr, 0, sizeof(m3) * NJ);
    const m3 d1 = {{0.0, rr[0][2], -cp * sts + sp * cf},
                   {0.0, rr[1][2], -sp * sts - cp * cf},
                   {0.0, ct * cf, -ct * sf}};
    const m3 d2 = {{-cp * st, cp * ct * sf, cp * ct * cf},
                   {-sp * st, sp * ct * sf, sp * ct * cf},
                   {-ct, -sts, -stc}};
    const m3 d3 = {
        {-rr[1][0], -rr[1][1], -rr[1][2]}, {rr[0][0], rr[0][1], rr[0][2]}, {0.0, 0.0, 0.0}};
    memcpy(dr[1], d1, sizeof d1);
    memcpy(dr[2], d2, sizeof d2);
    memcpy(dr[3], d3, sizeof d3);
    double rg[3];
    mv3(rr, g->guide_m, rg);
    p[0] = g->guide_m[0] - rg[0]; /* the knuckle: G stays on its vertical line */
    p[1] = g->guide_m[1] - rg[1];
    p[2] = q[0];
    dp[0][0] = 0.0;
    dp[0][1] = 0.0;
    dp[0][2] = 1.0;
    for (int k = 1; k < NJ; k++) {
        double d[3];
        mv3(dr[k], g->guide_m, d);
        dp[k][0] = -d[0];
        dp[k][1] = -d[1];
        dp[k][2] = 0.0;
    }
}

/* A pose's frame: what the loads read again after the forward kinematics' last iteration. */
typedef struct {
    double p[3], dp[NJ][3];
    m3 r, dr[NJ];
} frame_t;

static void lengths_jacobian(const platload_params_t *g, const double *q, double len[NJ],
                             double jac[NJ][NJ], frame_t *fr) {
    frame(g, q, fr->p, fr->r, fr->dp, fr->dr);
    const double *p = fr->p;
    const double (*dp)[3] = (const double (*)[3])fr->dp;
    const double (*r)[3] = (const double (*)[3])fr->r;
    const m3 *dr = (const m3 *)fr->dr;
    for (int i = 0; i < NJ; i++) {
        const double *c = g->cockpit_m + 3 * i, *b = g->base_m + 3 * i;
        double rc[3];
        mv3(r, c, rc);
        const double d[3] = {p[0] + rc[0] - b[0], p[1] + rc[1] - b[1], p[2] + rc[2] - b[2]};
        const double n = sqrt(dot3(d, d));
        const double u[3] = {d[0] / n, d[1] / n, d[2] / n};
        jac[i][0] = u[2];
        for (int k = 1; k < NJ; k++) {
            double drc[3];
            mv3(dr[k], c, drc);
            jac[i][k] = u[0] * (dp[k][0] + drc[0]) + u[1] * (dp[k][1] + drc[1]) + u[2] * drc[2];
        }
        len[i] = n;
    }
}

/* x with a x = rhs (4 x 4 a, 4 x m rhs, m <= 4, row-major [4][m]) by Gauss-Jordan with partial
 * pivoting (platload.py _solve). Returns 0, or -1 when singular. */
static int solve(const double a[NJ][NJ], const double *rhs, int m, double *x) {
    double t[NJ][2 * NJ];
    double scale = 0.0;
    for (int i = 0; i < NJ; i++) {
        for (int j = 0; j < NJ; j++) {
            t[i][j] = a[i][j];
            if (fabs(a[i][j]) > scale) {
                scale = fabs(a[i][j]);
            }
        }
        for (int j = 0; j < m; j++) {
            t[i][NJ + j] = rhs[i * m + j];
        }
    }
    const int w = NJ + m;
    for (int col = 0; col < NJ; col++) {
        int piv = col;
        for (int i = col + 1; i < NJ; i++) {
            if (fabs(t[i][col]) > fabs(t[piv][col])) {
                piv = i;
            }
        }
        if (!(fabs(t[piv][col]) > 1e-12 * scale)) {
            return -1;
        }
        if (piv != col) {
            for (int j = 0; j < w; j++) {
                const double v = t[col][j];
                t[col][j] = t[piv][j];
                t[piv][j] = v;
            }
        }
        const double inv = 1.0 / t[col][col];
        for (int j = 0; j < w; j++) {
            t[col][j] *= inv;
        }
        for (int i = 0; i < NJ; i++) {
            if (i != col && t[i][col] != 0.0) {
                const double f = t[i][col];
                for (int j = 0; j < w; j++) {
                    t[i][j] = t[i][j] - f * t[col][j];
                }
            }
        }
    }
    for (int i = 0; i < NJ; i++) {
        for (int j = 0; j < m; j++) {
            x[i * m + j] = t[i][NJ + j];
        }
    }
    return 0;
}

/* The pose with jack lengths target, Newton from q (in place), and the Jacobian and frame there.
 * Returns 0, or -1 (singular or not converged). */
static int forward(const platload_params_t *g, const double *target, double q[NJ],
                   double jac[NJ][NJ], frame_t *fr) {
    for (int it = 0; it < g->max_iter; it++) {
        double len[NJ], res[NJ], step[NJ];
        lengths_jacobian(g, q, len, jac, fr);
        double worst = 0.0;
        for (int i = 0; i < NJ; i++) {
            res[i] = len[i] - target[i];
            /* NaN-safe: a non-finite residual never passes the test below */
            if (!(fabs(res[i]) <= worst)) {
                worst = isnan(res[i]) ? INFINITY : fabs(res[i]);
            }
        }
        if (worst <= g->tol_m) {
            return 0;
        }
        if (solve((const double (*)[NJ])jac, res, 1, step) != 0) {
            return -1;
        }
        for (int i = 0; i < NJ; i++) {
            q[i] = q[i] - step[i];
        }
    }
    return -1;
}

/* (M_theta, K_theta, tau) at pose q (jac, fr: the Jacobian and frame at q) into s. Returns 0, or
 * -1: singular. */
static int loads(const platload_params_t *g, const double *q, const double jac[NJ][NJ],
                 const frame_t *fr, platload_state_t *s) {
    static const double ident[NJ * NJ] = {1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1};
    double inv[NJ * NJ], a[NJ][NJ];
    if (solve(jac, ident, NJ, inv) != 0) {
        return -1;
    }
    for (int i = 0; i < NJ; i++) {
        for (int j = 0; j < NJ; j++) {
            a[i][j] = inv[i * NJ + j] / g->rad_per_m; /* dq/dtheta */
        }
    }
    double jv[NJ][3], iw[NJ][3];
    m3 inertia, rt, tmp, i_base;
    const double (*dp)[3] = (const double (*)[3])fr->dp;
    const double (*r)[3] = (const double (*)[3])fr->r;
    const m3 *dr = (const m3 *)fr->dr;
    for (int k = 0; k < NJ; k++) { /* d(CoM)/dq_k */
        for (int i = 0; i < 3; i++) {
            jv[k][i] = dp[k][i] + dot3(dr[k][i], g->com_m);
        }
    }
    const double cp = cos(q[3]), sp = sin(q[3]), ct = cos(q[2]), st = sin(q[2]);
    const double jw[NJ][3] = {
        {0.0, 0.0, 0.0}, {cp * ct, sp * ct, -st}, {-sp, cp, 0.0}, {0.0, 0.0, 1.0}};
    for (int i = 0; i < 3; i++) {
        for (int j = 0; j < 3; j++) {
            inertia[i][j] = g->inertia_kgm2[3 * i + j];
            rt[i][j] = r[j][i];
        }
    }
    mul3(r, inertia, tmp);
    mul3(tmp, rt, i_base);
    for (int k = 0; k < NJ; k++) {
        mv3(i_base, jw[k], iw[k]);
    }
    double m_q[NJ][NJ], force[NJ], ma[NJ][NJ];
    for (int k = 0; k < NJ; k++) {
        for (int n = 0; n < NJ; n++) {
            m_q[k][n] = g->mass_kg * dot3(jv[k], jv[n]) + dot3(jw[k], iw[n]);
        }
        force[k] = -g->mass_kg * G_M_S2 * jv[k][2] + g->balance_N * dp[k][2] - g->k[k] * q[k];
    }
    for (int k = 0; k < NJ; k++) {
        for (int j = 0; j < NJ; j++) {
            double acc = 0.0;
            for (int n = 0; n < NJ; n++) {
                acc += m_q[k][n] * a[n][j];
            }
            ma[k][j] = acc;
        }
    }
    for (int i = 0; i < NJ; i++) {
        for (int j = 0; j < NJ; j++) {
            double m_ij = 0.0, k_ij = 0.0;
            for (int k = 0; k < NJ; k++) {
                m_ij += a[k][i] * ma[k][j];
                k_ij += a[k][i] * g->k[k] * a[k][j];
            }
            s->m_th[i * NJ + j] = m_ij;
            s->k_th[i * NJ + j] = k_ij;
        }
        double t = 0.0;
        for (int k = 0; k < NJ; k++) {
            t += a[k][i] * force[k];
        }
        s->tau[i] = -t;
    }
    return 0;
}

int platload_init(const platload_params_t *p, platload_state_t *s) {
    memset(s, 0, sizeof *s);
    double len[NJ], jac[NJ][NJ];
    frame_t fr;
    lengths_jacobian(p, s->q, len, jac, &fr);
    return loads(p, s->q, (const double (*)[NJ])jac, &fr, s) == 0 ? 0 : -1;
}

int platload_step(const platload_params_t *p, platload_state_t *s, const double *theta_rad,
                  const double *accel_rad_s2, double *d_j, double *d_ks, double *d_load) {
    int failed = 0;
    if (s->hold > 0) {
        s->hold--; /* the last derivation's loads, held (docs/platform.md "Re-deriving the loads")
                    */
    } else {
        double target[NJ], q[NJ], jac[NJ][NJ];
        frame_t fr;
        platload_state_t next = *s;
        for (int i = 0; i < NJ; i++) {
            target[i] = p->neutral_m[i] + theta_rad[i] / p->rad_per_m;
            q[i] = s->q[i] + (s->q[i] - s->q_prev[i]); /* the last two poses extrapolated */
        }
        if (forward(p, target, q, jac, &fr) == 0 &&
            loads(p, q, (const double (*)[NJ])jac, &fr, &next) == 0) {
            memcpy(next.q_prev, s->q, sizeof next.q_prev);
            memcpy(next.q, q, sizeof q);
            memcpy(next.theta_ref, theta_rad, sizeof next.theta_ref);
            next.hold = p->every > 1 ? p->every - 1 : 0;
            *s = next;
        } else {
            /* four lengths no pose has (jacks driven apart, e.g. by a fault): counted, and the last
             * pose's loads held, so the run goes on rather than the emulator stopping; the next
             * step tries again, from the last pose itself */
            s->errors++;
            memcpy(s->q_prev, s->q, sizeof s->q_prev);
            failed = 1;
        }
    }
    for (int i = 0; i < NJ; i++) {
        d_j[i] = s->m_th[i * NJ + i];
        d_ks[i] = s->k_th[i * NJ + i];
        /* the springs' change since the derivation (K_theta's off-diagonal terms: the diagonal's
         * is in d_ks) and M_theta's coupling */
        double c = 0.0;
        for (int j = 0; j < NJ; j++) {
            if (j != i) {
                c += s->k_th[i * NJ + j] * (theta_rad[j] - s->theta_ref[j]) +
                     s->m_th[i * NJ + j] * accel_rad_s2[j];
            }
        }
        d_load[i] = s->tau[i] - d_ks[i] * s->theta_ref[i] + c;
    }
    return failed;
}
