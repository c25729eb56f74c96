/* The exact integrator of plant_py/model.py (Plant._step_exact, _coeffs, _ecs, _w_zero_time,
 * _solve_increasing, _stop_time_exact) written again expression by expression, in Python's
 * evaluation order (left to right, a * b * c = (a * b) * c), with the same libm calls (exp, expm1,
 * sin, cos, sqrt, atan2, atanh, fmod, floor) that CPython's math module makes. One copy, used by
 * the sweep's batch kernel (sim_batch.c) and the emulator's C core (plant_core.c). Any change to
 * model.py must be repeated here: tests/unit/test_sweep_kernel.py and tests/sim/test_plant_core.py
 * compare the two with == (through stiction, reversals, saturation and the end stops). */
#include "plant_exact.h"

#include <math.h>
#include <string.h>

#define MAX_EVENTS 64
#define TWO_PI (2.0 * M_PI)

/* Python's float % (floatobject.c float_rem): the result takes the sign of the divisor. */
static double py_mod(double x, double y) {
    double m = fmod(x, y);
    if (m != 0.0) {
        if ((y < 0.0) != (m < 0.0)) {
            m += y;
        }
    } else {
        m = copysign(0.0, y);
    }
    return m;
}

static void ecs(double mu, double q2, double t, double *ec, double *es) {
    const double z = q2 * t * t;
    if (-1e-4 < z && z < 1e-4) {
        const double e = exp(mu * t);
        *ec = e * (1.0 + z * (0.5 + z * (1.0 / 24.0 + z / 720.0)));
        *es = e * t * (1.0 + z * (1.0 / 6.0 + z * (1.0 / 120.0 + z / 5040.0)));
        return;
    }
    if (q2 > 0.0) {
        const double q = sqrt(q2);
        const double a = exp((mu + q) * t);
        const double b = exp((mu - q) * t);
        *ec = 0.5 * (a + b);
        *es = 0.5 * (a - b) / q;
        return;
    }
    const double wd = sqrt(-q2);
    const double e = exp(mu * t);
    *ec = e * cos(wd * t);
    *es = e * sin(wd * t) / wd;
}

static coeffs_t coeffs(double k, double c, double t) {
    coeffs_t r;
    const double mu = -0.5 * c;
    double ec, es;
    ecs(mu, mu * mu - k, t, &ec, &es);
    const double p11 = ec - mu * es;
    const double p22 = ec + mu * es;
    const double kt2 = k * t * t;
    double psi1;
    if (kt2 >= 1e-8) {
        psi1 = (1.0 - p22 - c * es) / k;
    } else {
        const double ct = c * t;
        if (-1e-3 < ct && ct < 1e-3) {
            psi1 = t * t * (0.5 - ct * (1.0 / 6.0 - ct * (1.0 / 24.0 - ct / 120.0)));
        } else {
            psi1 = (t + expm1(-ct) / c) / c;
        }
    }
    r.p11 = p11;
    r.p12 = es;
    r.p21 = -k * es;
    r.p22 = p22;
    r.psi1 = psi1;
    r.psi2 = es;
    return r;
}

static double w_zero_time(double q2, double w0, double qq) {
    if (q2 < 0.0) {
        const double wd = sqrt(-q2);
        double r = py_mod(atan2(w0 * wd, qq), M_PI);
        if (r <= 0.0) {
            r = M_PI;
        }
        return r / wd;
    }
    if (qq == 0.0) {
        return INFINITY;
    }
    if (q2 > 0.0) {
        const double q = sqrt(q2);
        const double x = w0 * q / qq;
        return (0.0 < x && x < 1.0) ? atanh(x) / q : INFINITY;
    }
    const double t = w0 / qq;
    return t > 0.0 ? t : INFINITY;
}

typedef struct {
    double k, c, th0, w0, g, s, stop;
} stopfun_t;

static void stop_fun(const stopfun_t *a, double t, double *f, double *df) {
    const coeffs_t co = coeffs(a->k, a->c, t);
    *f = (co.p11 * a->th0 + co.p12 * a->w0 + co.psi1 * a->g - a->stop) * a->s;
    *df = (co.p21 * a->th0 + co.p22 * a->w0 + co.psi2 * a->g) * a->s;
}

static double solve_increasing(const stopfun_t *a, double hi, double tol) {
    double lo = 0.0, f_lo, f_hi, f, df, dummy;
    stop_fun(a, 0.0, &f_lo, &dummy);
    stop_fun(a, hi, &f_hi, &dummy);
    double t = f_hi > f_lo ? hi * (-f_lo) / (f_hi - f_lo) : 0.5 * hi;
    for (int i = 0; i < 100; i++) {
        stop_fun(a, t, &f, &df);
        if (-tol <= f && f <= tol) {
            return t;
        }
        if (f < 0.0) {
            lo = t;
        } else {
            hi = t;
        }
        if (hi - lo <= 1e-16 * (1e-300 > hi ? 1e-300 : hi)) {
            return hi;
        }
        const double tn = df > 0.0 ? t - f / df : -1.0;
        t = (lo < tn && tn < hi) ? tn : 0.5 * (lo + hi);
    }
    return hi;
}

/* The constants that depend on J and ks (and the step dt); c->f set. */
static void derive(pch_t *c, double J, double ks, double dt) {
    c->J = J;
    c->ks = ks;
    c->inv_J = 1.0 / J;
    c->k = ks / J;
    c->c = c->f / J;
    c->mu = -0.5 * c->c;
    c->q2 = c->mu * c->mu - c->k;
    c->half_period_s = c->q2 < 0.0 ? M_PI / sqrt(-c->q2) : INFINITY;
    c->full = coeffs(c->k, c->c, dt);
    c->full_dt = dt;
}

void pch_init(pch_t *c, const double *p, double dt) {
    memset(c, 0, sizeof *c);
    const double travel = p[PLANT_P_TRAVEL_MM], lead = p[PLANT_P_LEAD_MM];
    const double offset = p[PLANT_P_NEUTRAL_OFFSET_MM]; /* neutral above mid-stroke, mm */
    c->kt_ra = p[PLANT_P_KT_RA_NM_V];
    c->load = p[PLANT_P_LOAD_NM];
    c->f = p[PLANT_P_F_NMS_RAD];
    c->Ts = p[PLANT_P_TS_NM];
    c->Tr = p[PLANT_P_TR_NM];
    c->th_hi = (0.5 * travel - offset) * TWO_PI / lead;
    c->th_lo = -(0.5 * travel + offset) * TWO_PI / lead;
    c->frictionless = p[PLANT_P_TS_NM] == 0.0 && p[PLANT_P_TR_NM] == 0.0;
    c->cpr_2pi = p[PLANT_P_COUNTS_PER_REV] / TWO_PI;
    derive(c, p[PLANT_P_J_KGM2], p[PLANT_P_KS_NM_RAD], dt);
}

void pch_retune(pch_t *c, double J, double ks, double load, double dt) {
    c->load = load;
    if (J != c->J || ks != c->ks || dt != c->full_dt) {
        derive(c, J, ks, dt);
    }
}

int pch_apply_load(pch_t *c, const double *p, double dj, double dks, double dl, double dt,
                   double *jkl) {
    const double j_kgm2 = p[PLANT_P_J_KGM2] + dj;
    const double ks_nm_rad = p[PLANT_P_KS_NM_RAD] + dks;
    const double load_nm = p[PLANT_P_LOAD_NM] + dl;
    if (jkl != NULL) {
        jkl[0] = j_kgm2;
        jkl[1] = ks_nm_rad;
        jkl[2] = load_nm;
    }
    if (!(j_kgm2 > 0.0 && ks_nm_rad >= 0.0 && isfinite(load_nm))) {
        return -1;
    }
    pch_retune(c, j_kgm2, ks_nm_rad, load_nm, dt);
    return 0;
}

void step_exact(pch_t *c, double h, double v) {
    const double u = c->kt_ra * v - c->load;
    double th = c->th, w = c->w;
    const double Ts = c->Ts;
    if (w == 0.0) {
        const double d = u - c->ks * th;
        const int at0 = c->at_stop;
        if (at0 && d * (double)at0 >= 0.0) {
            c->stuck = 0;
            c->accel = 0.0;
            return;
        }
        if (-Ts <= d && d <= Ts) {
            c->stuck = 1;
            c->accel = 0.0;
            return;
        }
    }
    const double k = c->k, cc = c->c, mu = c->mu, q2 = c->q2;   /* mu: the free response */
    coeffs_t co = h == c->full_dt ? c->full : coeffs(k, cc, h); /* model.py: cached per dt */
    double t_left = h;
    int at = c->at_stop;
    double g = 0.0;
    int sliding = 0, stuck = 0;
    for (int ev = 0; ev < MAX_EVENTS; ev++) {
        double s;
        if (w == 0.0) {
            const double d = u - c->ks * th;
            if (at && d * (double)at >= 0.0) {
                break;
            }
            if (-Ts <= d && d <= Ts) {
                stuck = 1;
                break;
            }
            s = d > 0.0 ? 1.0 : -1.0;
            at = 0;
        } else {
            s = w > 0.0 ? 1.0 : -1.0;
        }
        g = (u - s * c->Tr) * c->inv_J;
        if (t_left != h) {
            co = coeffs(k, cc, t_left);
        }
        const double th1 = co.p11 * th + co.p12 * w + co.psi1 * g;
        const double w1 = co.p21 * th + co.p22 * w + co.psi2 * g;
        double tz = INFINITY;
        double th_end = th1;
        if (!c->frictionless && !(w1 * s > 0.0 && t_left < c->half_period_s)) {
            tz = w_zero_time(q2, w, k * th - g - mu * w);
            if (tz < t_left) {
                const coeffs_t z = coeffs(k, cc, tz);
                th_end = z.p11 * th + z.p12 * w + z.psi1 * g;
            } else {
                tz = INFINITY;
            }
        }
        const double stop = s > 0.0 ? c->th_hi : c->th_lo;
        if ((th_end - stop) * s >= 0.0) {
            const double t_hit = tz < t_left ? tz : t_left;
            const stopfun_t a = {k, cc, th, w, g, s, stop};
            const double as = fabs(stop);
            const double tc = solve_increasing(&a, t_hit, 1e-12 * (as > 1.0 ? as : 1.0));
            th = stop;
            w = 0.0;
            at = s > 0.0 ? 1 : -1;
            t_left -= tc;
            if (t_left <= 0.0) {
                break;
            }
            continue;
        }
        if (tz < t_left) {
            th = th_end;
            w = 0.0;
            t_left -= tz;
            if (t_left <= 0.0) {
                sliding = 1;
                const double d = u - c->ks * th;
                stuck = -Ts <= d && d <= Ts;
                break;
            }
            continue;
        }
        th = th1;
        w = w1;
        sliding = 1;
        if (w1 * s <= 0.0 && !c->frictionless) {
            w = 0.0;
            const double d = u - c->ks * th;
            stuck = -Ts <= d && d <= Ts;
        }
        break;
    }
    c->th = th;
    c->w = w;
    c->at_stop = at;
    c->stuck = stuck;
    c->accel = (sliding && !stuck) ? g - k * th - cc * w : 0.0;
}
