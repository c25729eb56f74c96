/* platload.c on its own against golden values: the memo platform (platform/memo.toml as
 * plant_py/cbind.py platload_params makes it), two poses in a row (the second warm-started from
 * the first) and four lengths no pose has. The golden values are plant_py/platload.py's
 * PlatformLoad.terms for the same states (tests/unit/test_platload_c.py compares the two along
 * trajectories). */
#include <math.h>
#include <string.h>

#include "check.h"
#include "platload.h"

static platload_params_t memo(void) {
    platload_params_t p = {
        .base_m = {0.62, 1.153932, -0.908489, 0.62, -1.153932, -0.908489, -0.905528, 0.95,
                   -1.149338, -0.905528, -0.95, -1.149338},
        .cockpit_m = {0.62, 0.25, -0.15, 0.62, -0.25, -0.15, -0.6, 0.95, -0.15, -0.6, -0.95, -0.15},
        .guide_m = {-0.6, 0.0, 0.0},
        .com_m = {0.0, 0.0, 0.45},
        .inertia_kgm2 = {120.0, 0.0, 0.0, 0.0, 160.0, 0.0, 0.0, 0.0, 140.0},
        .mass_kg = 460.0,
        .balance_N = 460.0 * 9.80665,
        .k = {13000.0, 0.0, 0.0, 0.0},
        .rad_per_m = 2.0 * M_PI / 0.025,
        .tol_m = 1e-12,
        .max_iter = 50,
    };
    for (int i = 0; i < PLATLOAD_N_JACKS; i++) {
        double d2 = 0.0;
        for (int c = 0; c < 3; c++) {
            const double d = p.cockpit_m[3 * i + c] - p.base_m[3 * i + c];
            d2 += d * d;
        }
        p.neutral_m[i] = sqrt(d2);
    }
    return p;
}

/* relative 1e-12 (the golden values are Python's to 17 digits; C and Python agree to rounding) */
static void check_vec(const double *got, const double *want) {
    for (int i = 0; i < PLATLOAD_N_JACKS; i++) {
        CHECK_NEAR(got[i], want[i], 1e-12 * fabs(want[i]) + 1e-15);
    }
}

static void test_golden(void) {
    const platload_params_t p = memo();
    platload_state_t s;
    double dj[4], dks[4], dl[4];
    CHECK(platload_init(&p, &s) == 0);
    /* pose (0.12 m, 0.05, -0.1, 0.04 rad) */
    const double th1[4] = {24.162406301884992, 39.400624225073976, 24.34472022761841,
                           7.840770275649741};
    const double a1[4] = {3.0, -1.0, 2.0, 0.5};
    CHECK(platload_step(&p, &s, th1, a1, dj, dks, dl) == 0);
    check_vec(dj, (const double[]){0.003742662571626385, 0.0033339366198917057, 0.00245033060362798,
                                   0.002847245024795534});
    check_vec(dks, (const double[]){0.025556050524690864, 0.016011371849432823,
                                    0.014350372016657648, 0.019086226484749926});
    check_vec(dl, (const double[]){1.1484819435748894, 0.5446883020414617, 1.4273828812759448,
                                   2.3416295061537333});
    check_vec(s.q, (const double[]){0.12, 0.05, -0.1, 0.04});
    /* pose (-0.1 m, -0.05, 0.08, -0.06 rad), warm-started from the first */
    const double th2[4] = {-7.211866593767332, -36.76692941719686, -20.123230725596564,
                           -5.3223368674348475};
    const double a2[4] = {-4.0, 1.5, 0.25, -2.0};
    CHECK(platload_step(&p, &s, th2, a2, dj, dks, dl) == 0);
    check_vec(dj, (const double[]){0.004372938668080945, 0.005139710715217586, 0.00237710303862627,
                                   0.0020597651463397848});
    check_vec(dks, (const double[]){0.03049337685879063, 0.0456696762861505, 0.01742539746380598,
                                    0.013103058660827964});
    check_vec(dl, (const double[]){-1.3540295689406, -0.20980056638967962, -1.2115905947908643,
                                   -1.7433699557120952});
    CHECK(s.errors == 0);
    /* front jacks near fully retracted, rear ones near fully extended: no pose. Counted, the last
     * loads kept (dload: their springs carried to the new theta, zero accelerations). move_rad =
     * 0 here: the loads are derived at every step a jack moved (tests/unit/test_platload_c.py:
     * the hold) */
    const double bad[4] = {-45.0, -45.0, 74.0, 74.0};
    const double zero[4] = {0.0, 0.0, 0.0, 0.0};
    CHECK(platload_step(&p, &s, bad, zero, dj, dks, dl) == 1);
    CHECK(s.errors == 1);
    check_vec(dj, (const double[]){0.004372938668080945, 0.005139710715217586, 0.00237710303862627,
                                   0.0020597651463397848});
    check_vec(dl, (const double[]){2.088279471586099, 2.985785027108473, -1.1150010935253698,
                                   -1.281074582607678});
    /* a non-finite angle is no pose either (never a NaN load) */
    const double nan4[4] = {NAN, 0.0, 0.0, 0.0};
    CHECK(platload_step(&p, &s, nan4, zero, dj, dks, dl) == 1);
    CHECK(s.errors == 2);
    CHECK(isfinite(dj[0]) && isfinite(dks[0]));
}

static void test_defs_table(void) {
    const char *names[64];
    int64_t values[64];
    const int n = platload_defs(names, values, 64);
    CHECK(n > 0 && n <= 64);
    CHECK(strcmp(names[0], "PLATLOAD_N_JACKS") == 0 && values[0] == PLATLOAD_N_JACKS);
}

int main(void) {
    test_golden();
    test_defs_table();
    return check_report("platload");
}
