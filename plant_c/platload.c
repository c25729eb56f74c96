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

static void cross3(const double *a, const double *b, double *out) {
    out[0] = a[1] * b[2] - a[2] * b[1];
    out[1] = a[2] * b[0] - a[0] * b[2];
    out[2] = a[0] * b[1] - a[1] * b[0];
}

/* A pose's frame (platload.py _frame): the origin p, R = Rz(psi) Ry(theta) Rx(phi), R g, each
 * q_dot_k's angular velocity jw[k] (dR/dq_k = [jw_k]x R) and ez[k] = (jw_k x R g)_z, the z part
 * the knuckle takes out of the origin's dp/dq_k. The loads read it again at the solved pose. */
typedef struct {
    double p[3], rg[3], jw[NJ][3], ez[NJ];
    m3 r;
} frame_t;

static void frame(const platload_params_t *g, const double *q, frame_t *fr) {
    const double cf = cos(q[1]), sf = sin(q[1]);
    const double ct = cos(q[2]), st = sin(q[2]);
    const double cp = cos(q[3]), sp = sin(q[3]);
    const double sts = st * sf, stc = st * cf;
    const m3 rr = {{cp * ct, cp * sts - sp * cf, cp * stc + sp * sf},
                   {sp * ct, sp * sts + cp * cf, sp * stc - cp * sf},
                   {-st, ct * sf, ct * cf}};
    memcpy(fr->r, rr, sizeof rr);
    mv3(rr, g->guide_m, fr->rg);
    fr->p[0] = g->guide_m[0] - fr->rg[0]; /* the knuckle: G stays on its vertical line */
    fr->p[1] = g->guide_m[1] - fr->rg[1];
    fr->p[2] = q[0];
    const double jw[NJ][3] = {
        {0.0, 0.0, 0.0}, {cp * ct, sp * ct, -st}, {-sp, cp, 0.0}, {0.0, 0.0, 1.0}};
    memcpy(fr->jw, jw, sizeof jw);
    for (int k = 0; k < NJ; k++) {
        fr->ez[k] = jw[k][0] * fr->rg[1] - jw[k][1] * fr->rg[0];
    }
}

/* The lengths and Jacobian at q (platload.py _lengths_jacobian: a row is u_z, then
 * jw_k . ((R c - R g) x u) + u_z ez_k), and the frame. */
static void lengths_jacobian(const platload_params_t *g, const double *q, double len[NJ],
                             double jac[NJ][NJ], frame_t *fr) {
    frame(g, q, fr);
    const double *p = fr->p, *rg = fr->rg;
    for (int i = 0; i < NJ; i++) {
        const double *c = g->cockpit_m + 3 * i, *b = g->base_m + 3 * i;
        double rc[3], w[3];
        mv3((const double (*)[3])fr->r, c, rc);
        const double d[3] = {p[0] + rc[0] - b[0], p[1] + rc[1] - b[1], p[2] + rc[2] - b[2]};
        const double n = sqrt(dot3(d, d));
        const double u[3] = {d[0] / n, d[1] / n, d[2] / n};
        const double v[3] = {rc[0] - rg[0], rc[1] - rg[1], rc[2] - rg[2]};
        cross3(v, u, w);
        len[i] = n;
        jac[i][0] = u[2];
        for (int k = 1; k < NJ; k++) {
            jac[i][k] = dot3(fr->jw[k], w) + u[2] * fr->ez[k];
        }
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
        /* platload.py _solve updates whole rows; columns <= col are never read again (the pivot
         * search and f read column col at its own turn only), so they are skipped here: the
         * solution's bits are the same */
        const double inv = 1.0 / t[col][col];
        for (int j = col + 1; j < w; j++) {
            t[col][j] *= inv;
        }
        for (int i = 0; i < NJ; i++) {
            if (i != col && t[i][col] != 0.0) {
                const double f = t[i][col];
                for (int j = col + 1; j < w; j++) {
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
            s->a[i * NJ + j] = a[i][j];
        }
    }
    double jv[NJ][3], iw[NJ][3], rcom[3], vc[3];
    m3 inertia, rt, tmp, i_base;
    const double (*r)[3] = (const double (*)[3])fr->r;
    const double (*jw)[3] = (const double (*)[3])fr->jw;
    mv3(r, g->com_m, rcom);
    for (int i = 0; i < 3; i++) {
        vc[i] = rcom[i] - fr->rg[i];
    }
    jv[0][0] = 0.0; /* d(CoM)/dq_k: heave, then jw_k x (R com - R g) + (0, 0, ez_k) */
    jv[0][1] = 0.0;
    jv[0][2] = 1.0;
    for (int k = 1; k < NJ; k++) {
        cross3(jw[k], vc, jv[k]);
        jv[k][2] = jv[k][2] + fr->ez[k];
    }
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
    /* the matrices are symmetric: the upper triangle, mirrored (as platload.py) */
    double m_q[NJ][NJ], force[NJ], ma[NJ][NJ], ka[NJ][NJ];
    for (int k = 0; k < NJ; k++) {
        for (int n = k; n < NJ; n++) {
            m_q[k][n] = m_q[n][k] = g->mass_kg * dot3(jv[k], jv[n]) + dot3(jw[k], iw[n]);
        }
        force[k] = -g->mass_kg * G_M_S2 * jv[k][2] - g->k[k] * q[k];
    }
    force[0] = force[0] + g->balance_N; /* the balance lifts along heave only */
    for (int k = 0; k < NJ; k++) {
        for (int j = 0; j < NJ; j++) {
            double acc = 0.0;
            for (int n = 0; n < NJ; n++) {
                acc += m_q[k][n] * a[n][j];
            }
            ma[k][j] = acc;
            ka[k][j] = a[k][j] * g->k[k];
        }
    }
    for (int i = 0; i < NJ; i++) {
        for (int j = i; j < NJ; j++) {
            double m_ij = 0.0, k_ij = 0.0;
            for (int k = 0; k < NJ; k++) {
                m_ij += a[k][i] * ma[k][j];
                k_ij += ka[k][i] * a[k][j];
            }
            s->m_th[i * NJ + j] = s->m_th[j * NJ + i] = m_ij;
            s->k_th[i * NJ + j] = s->k_th[j * NJ + i] = k_ij;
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
    int moved = 0;
    for (int i = 0; i < NJ; i++) { /* NaN-safe: an angle that is not a number re-derives */
        if (!(fabs(theta_rad[i] - s->theta_ref[i]) <= p->move_rad)) {
            moved = 1;
        }
    }
    /* not moved: the last derivation's loads, held (docs/platform.md "Re-deriving the loads") */
    if (moved) {
        double target[NJ], q[NJ], jac[NJ][NJ];
        frame_t fr;
        double d[NJ];
        for (int i = 0; i < NJ; i++) {
            target[i] = p->neutral_m[i] + theta_rad[i] / p->rad_per_m;
            d[i] = theta_rad[i] - s->theta_ref[i];
        }
        /* the start: the last pose moved by its dq/dtheta (platload.py _start) */
        for (int i = 0; i < NJ; i++) {
            double acc = 0.0;
            for (int j = 0; j < NJ; j++) {
                acc += s->a[i * NJ + j] * d[j];
            }
            q[i] = s->q[i] + acc;
        }
        /* loads() writes s only once its inverse exists, so a failed step leaves s as it was */
        if (forward(p, target, q, jac, &fr) == 0 &&
            loads(p, q, (const double (*)[NJ])jac, &fr, s) == 0) {
            memcpy(s->q, q, sizeof q);
            memcpy(s->theta_ref, theta_rad, sizeof s->theta_ref);
            s->derived++;
        } else {
            /* four lengths no pose has (jacks driven apart, e.g. by a fault): counted, and the last
             * pose's loads held, so the run goes on rather than the emulator stopping; the next
             * step tries again, from the last pose's start again */
            s->errors++;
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
