/* law.c against steps computed by hand (values to 10 digits, so a 1e-8 tolerance). */
#include <math.h>
#include <string.h>

#include "check.h"
#include "law.h"

static law_cfg_t base_cfg(void) {
    law_cfg_t c;
    memset(&c, 0, sizeof c);
    c.kp = 2.5;
    c.ki = 15.0;
    c.nl_c = 1.56;
    c.nl_alpha = 0.1;
    c.nl_beta = 0.65;
    c.counts_per_rev = 600;
    c.v_limit_volt = 47.0;
    return c;
}

static law_output_t step(const law_cfg_t *c, law_state_t *s, int32_t counts, int fb, double wref,
                         int ref) {
    law_input_t in = {counts, fb, wref, ref};
    law_output_t o;
    memset(&o, 0, sizeof o);
    law_step(c, s, &in, 0.02, &o);
    return o;
}

/* PI (D = 1), dt = 0.02 s, 2 pi/600 = 0.01047197551 rad/count. */
static void test_pi_by_hand(void) {
    law_cfg_t c = base_cfg();
    c.a[2] = 1.0;
    c.b[2] = 1.0;
    CHECK(law_prepare(&c) == LAW_OK);
    CHECK(c.n[0] == 1.0 && c.n[1] == 0.0 && c.n[2] == 0.0 && c.d[0] == 0.0 && c.d[1] == 0.0);
    law_state_t s;
    law_init(&s, 0, 1);

    /* 1: counts 0 -> w = 0; e_w = 1; I = 0.02*1 = 0.02; e = 2.5*(1 + 15*0.02) = 3.25 = u. */
    law_output_t o = step(&c, &s, 0, 1, 1.0, 1);
    CHECK_NEAR(o.w_rad_s, 0.0, 1e-12);
    CHECK_NEAR(s.integral_rad, 0.02, 1e-12);
    CHECK_NEAR(o.u_V, 3.25, 1e-12);
    CHECK(o.flags == 0);

    /* 2: counts 10 -> w = 10*0.01047197551/0.02 = 5.235987756; e_w = -4.235987756;
     *    I = 0.02 - 0.08471975512 = -0.06471975512;
     *    e = 2.5*(-4.235987756 - 0.9707963268) = -13.01696021. */
    o = step(&c, &s, 10, 1, 1.0, 1);
    CHECK_NEAR(o.w_rad_s, 5.235987756, 1e-8);
    CHECK_NEAR(o.e_w, -4.235987756, 1e-8);
    CHECK_NEAR(s.integral_rad, -0.06471975512, 1e-10);
    CHECK_NEAR(o.u_V, -13.01696021, 1e-7);

    /* 3: feedback missing -> u held, states untouched; reference 2 is held from now on. */
    o = step(&c, &s, 0, 0, 2.0, 1);
    CHECK_NEAR(o.u_V, -13.01696021, 1e-7);
    CHECK(o.flags == LAW_FLAG_FB_MISSING);
    CHECK_NEAR(s.integral_rad, -0.06471975512, 1e-10);
    CHECK(s.cycles_since_fb == 1);

    /* 4: counts 40, reference missing (held 2): 30 counts over two periods ->
     *    w = 30*0.01047197551/0.04 = 7.853981634; e_w = -5.853981634;
     *    I = -0.06471975512 - 0.1170796327 = -0.1817993878;
     *    e = 2.5*(-5.853981634 - 2.726990817) = -21.45243113. */
    o = step(&c, &s, 40, 1, 0.0, 0);
    CHECK(o.flags == LAW_FLAG_REF_MISSING);
    CHECK_NEAR(o.w_rad_s, 7.853981634, 1e-8);
    CHECK_NEAR(s.integral_rad, -0.1817993878, 1e-9);
    CHECK_NEAR(o.u_V, -21.45243113, 1e-7);
    CHECK(s.cycles_since_fb == 0);

    /* 5: w_ref 100, counts 40 (w = 0): I = -0.1817993878 + 2 = 1.818200612;
     *    e = 2.5*(100 + 27.27300918) = 318.18 -> clamped to 47, saturated. */
    o = step(&c, &s, 40, 1, 100.0, 1);
    CHECK(o.u_V == 47.0);
    CHECK(o.flags == LAW_FLAG_SATURATED);
    CHECK_NEAR(s.integral_rad, 1.818200612, 1e-9);

    /* 6: same again: saturated and e_w > 0 with u_prev > 0 -> I is NOT integrated. */
    o = step(&c, &s, 40, 1, 100.0, 1);
    CHECK(o.u_V == 47.0);
    CHECK_NEAR(s.integral_rad, 1.818200612, 1e-9);

    /* 7: w_ref -1: e_w < 0 opposes the saturation -> integrate: I = 1.798200612;
     *    e = 2.5*(-1 + 26.97300918) = 64.93252295 -> still 47. */
    o = step(&c, &s, 40, 1, -1.0, 1);
    CHECK_NEAR(s.integral_rad, 1.798200612, 1e-9);
    CHECK(o.u_V == 47.0);
}

/* The memo's second-order design: n = (2.2, -2.5, 0.72)/12, d = (-10, 2)/12. */
static void test_memo_by_hand(void) {
    law_cfg_t c = base_cfg();
    const double a[3] = {12, -10, 2}, b[3] = {2.2, -2.5, 0.72};
    memcpy(c.a, a, sizeof a);
    memcpy(c.b, b, sizeof b);
    CHECK(law_prepare(&c) == LAW_OK);
    CHECK_NEAR(c.n[0], 0.1833333333, 1e-10);
    CHECK_NEAR(c.d[0], -0.8333333333, 1e-10);
    law_state_t s;
    law_init(&s, 0, 1);
    /* 1: e = 3.25; y = 0.1833333*3.25 = 0.5958333333. */
    law_output_t o = step(&c, &s, 0, 1, 1.0, 1);
    CHECK_NEAR(o.u_V, 0.5958333333, 1e-9);
    /* 2: I = 0.04, e = 2.5*1.6 = 4; y = 0.7333333 - 0.6770833 + 0.8333333*0.5958333
     *    = 0.05625 + 0.4965277778 = 0.5527777778. */
    o = step(&c, &s, 0, 1, 1.0, 1);
    CHECK_NEAR(o.u_V, 0.5527777778, 1e-9);
    /* 3: I = 0.06, e = 4.75; y = 0.8708333 - 0.8333333 + 0.06*3.25 + 0.8333333*0.5527778
     *    - 0.1666667*0.5958333 = 0.2325 + 0.4606481481 - 0.0993055556 = 0.5938425926. */
    o = step(&c, &s, 0, 1, 1.0, 1);
    CHECK_NEAR(o.u_V, 0.5938425926, 1e-9);
}

static void test_nl_and_lead(void) {
    law_cfg_t c = base_cfg();
    const double a[3] = {12, -10, 2}, b[3] = {2.2, -2.5, 0.72};
    memcpy(c.a, a, sizeof a);
    memcpy(c.b, b, sizeof b);
    c.nl_enable = 1;
    CHECK(law_prepare(&c) == LAW_OK);
    law_state_t s;
    law_init(&s, 0, 1);
    /* w = 0, e_w = 1: u_NL = 1.56*exp(-0.1) = 1.411546372 joins e ahead of D(z):
     * e = 3.25 + 1.411546372, u = (2.2/12) * 4.661546372 = 0.8546168349. */
    law_output_t o = step(&c, &s, 0, 1, 1.0, 1);
    CHECK_NEAR(o.u_V, 0.8546168349, 1e-9);

    /* Lead: a1 = b1 = 0 -> D = (0.4 z - 0.33)/(z - 0.33): n = (0.4, -0.33, 0), d = (-0.33, 0). */
    law_cfg_t l = base_cfg();
    const double la[3] = {0, 1.0, -0.33}, lb[3] = {0, 0.4, -0.33};
    memcpy(l.a, la, sizeof la);
    memcpy(l.b, lb, sizeof lb);
    CHECK(law_prepare(&l) == LAW_OK);
    CHECK(l.n[0] == 0.4 && l.n[1] == -0.33 && l.n[2] == 0.0);
    CHECK(l.d[0] == -0.33 && l.d[1] == 0.0);
    /* Improper (a1 = 0, b1 != 0) and empty denominator are config errors. */
    law_cfg_t bad = base_cfg();
    bad.a[1] = 1.0;
    bad.b[0] = 1.0;
    CHECK(law_prepare(&bad) == LAW_ERR_IMPROPER);
    law_cfg_t none = base_cfg();
    none.b[0] = 1.0;
    CHECK(law_prepare(&none) == LAW_ERR_NO_DENOMINATOR);
    /* finite coefficients whose quotient overflows (a tiny leading a): a range error, never an
     * infinite filter coefficient (fuzz_sdo's SDO write of a1 = 3.3e-308) */
    law_cfg_t tiny = base_cfg();
    tiny.a[0] = 1e-309; /* finite (subnormal): -1 / 1e-309 overflows */
    tiny.a[1] = -1.0;
    tiny.b[0] = 0.02;
    CHECK(law_prepare(&tiny) == LAW_ERR_RANGE);
    law_cfg_t lead_tiny = base_cfg(); /* the same one degree down: a1 = 0, a2 tiny */
    lead_tiny.a[1] = 1e-309;
    lead_tiny.a[2] = 1.0;
    lead_tiny.b[1] = 0.02;
    CHECK(law_prepare(&lead_tiny) == LAW_ERR_RANGE);
    lead_tiny.a[1] = 1e-300; /* 1e300 and 2e298: finite, accepted */
    CHECK(law_prepare(&lead_tiny) == LAW_OK);
}

static void test_wrap_and_priming(void) {
    law_cfg_t c = base_cfg();
    c.a[2] = 1.0;
    c.b[2] = 1.0;
    CHECK(law_prepare(&c) == LAW_OK);
    law_state_t s;
    /* INT32_MAX -> INT32_MIN is +1 count, not -2^32+1. */
    law_init(&s, INT32_MAX, 1);
    law_output_t o = step(&c, &s, INT32_MIN, 1, 0.0, 1);
    CHECK_NEAR(o.w_rad_s, 0.5235987756, 1e-9);
    /* Unprimed: the first valid feedback only sets the baseline. */
    law_init(&s, 0, 0);
    o = step(&c, &s, 123456, 0, 0.0, 1);
    CHECK(o.flags == LAW_FLAG_FB_MISSING && o.u_V == 0.0);
    o = step(&c, &s, 123456, 1, 0.0, 1);
    CHECK(o.w_rad_s == 0.0 && o.u_V == 0.0);
}

int main(void) {
    test_pi_by_hand();
    test_memo_by_hand();
    test_nl_and_lead();
    test_wrap_and_priming();
    return check_report("test_law");
}
