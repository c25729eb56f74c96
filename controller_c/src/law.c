/* Control law of docs/reference.md §2; see law.h. Every expression below is written in the
 * evaluation order that rig/law/pylaw.py repeats; compile with -ffp-contract=off (CMakeLists.txt)
 * so the compiler cannot fuse a*b+c into an FMA, which would change the last bit. */
#include "law.h"

#include <math.h>
#include <string.h>

int law_prepare(law_cfg_t *cfg) {
    const double vals[] = {cfg->kp,   cfg->ki,       cfg->a[0],    cfg->a[1],
                           cfg->a[2], cfg->b[0],     cfg->b[1],    cfg->b[2],
                           cfg->nl_c, cfg->nl_alpha, cfg->nl_beta, cfg->v_limit_volt};
    for (size_t i = 0; i < sizeof vals / sizeof vals[0]; i++) {
        if (!isfinite(vals[i])) {
            return LAW_ERR_RANGE;
        }
    }
    if (cfg->counts_per_rev < 1 || !(cfg->v_limit_volt > 0.0)) {
        return LAW_ERR_RANGE;
    }
    int lead = 0;
    while (lead < 3 && cfg->a[lead] == 0.0) {
        lead++;
    }
    if (lead == 3) {
        return LAW_ERR_NO_DENOMINATOR;
    }
    for (int j = 0; j < lead; j++) {
        if (cfg->b[j] != 0.0) {
            return LAW_ERR_IMPROPER;
        }
    }
    /* D(z) = (b1 z^2 + b2 z + b3) / (a1 z^2 + a2 z + a3): divide by a_lead z^(2-lead), which
     * gives y(k) = n0 e(k) + n1 e(k-1) + n2 e(k-2) - d1 y(k-1) - d2 y(k-2). */
    const double a0 = cfg->a[lead];
    cfg->n[0] = cfg->n[1] = cfg->n[2] = 0.0;
    cfg->d[0] = cfg->d[1] = 0.0;
    for (int j = 0; j < 3 - lead; j++) {
        cfg->n[j] = cfg->b[j + lead] / a0;
    }
    for (int j = 1; j < 3 - lead; j++) {
        cfg->d[j - 1] = cfg->a[j + lead] / a0;
    }
    /* finite a and b can still overflow here (a tiny leading a: fuzz_sdo found a1 = 3.3e-308) */
    if (!isfinite(cfg->n[0]) || !isfinite(cfg->n[1]) || !isfinite(cfg->n[2]) ||
        !isfinite(cfg->d[0]) || !isfinite(cfg->d[1])) {
        return LAW_ERR_RANGE;
    }
    cfg->rad_per_count = (2.0 * M_PI) / (double)cfg->counts_per_rev;
    return LAW_OK;
}

void law_init(law_state_t *st, int32_t counts0, int has_counts0) {
    memset(st, 0, sizeof *st);
    st->counts_prev = has_counts0 ? counts0 : 0;
    st->primed = has_counts0 != 0;
}

/* The output limiter: u_raw clipped to +-v_limit_V; *sat tells whether it clipped. */
static double limit_V(double v_limit_V, double u_raw_V, int *sat) {
    *sat = 1;
    if (u_raw_V > v_limit_V) {
        return v_limit_V;
    }
    if (u_raw_V < -v_limit_V) {
        return -v_limit_V;
    }
    if (u_raw_V != u_raw_V) { /* NaN (diverged filter): 0 V, reported as saturated */
        return 0.0;
    }
    *sat = 0;
    return u_raw_V;
}

void law_step(const law_cfg_t *cfg, law_state_t *st, const law_input_t *in, double dt_s,
              law_output_t *out) {
    unsigned flags = 0;
    if (in->ref_valid) {
        st->w_ref_held_rad_s = in->w_ref_rad_s;
    } else {
        flags |= LAW_FLAG_REF_MISSING;
    }
    if (!in->fb_valid) {
        /* Hold u_prev; integrator and D(z) states stay untouched. out->w_rad_s / e_w keep the
         * values of the last valid step (the caller's out struct is reused per channel). */
        st->cycles_since_fb++;
        flags |= LAW_FLAG_FB_MISSING;
        if (st->saturated_prev) {
            flags |= LAW_FLAG_SATURATED;
        }
        out->u_V = st->u_prev_V;
        out->flags = flags;
        return;
    }
    if (!st->primed) {
        st->counts_prev = in->counts;
        st->cycles_since_fb = 0;
        st->primed = 1;
    }
    /* Wrap-safe difference: modulo 2^32, then back to signed (GCC: two's complement). */
    const int32_t dcounts = (int32_t)((uint32_t)in->counts - (uint32_t)st->counts_prev);
    /* After missed feedback the difference spans several periods. */
    const double span_s = dt_s * (double)(st->cycles_since_fb + 1u);
    const double w = ((double)dcounts * cfg->rad_per_count) / span_s;
    const double e_w = st->w_ref_held_rad_s - w;

    /* Anti-windup by conditional integration: while the output is saturated, do not integrate
     * an error that would drive it further into saturation. */
    const int windup = st->saturated_prev &&
                       ((e_w > 0.0 && st->u_prev_V > 0.0) || (e_w < 0.0 && st->u_prev_V < 0.0));
    if (!windup) {
        st->integral_rad = st->integral_rad + dt_s * e_w;
    }

    /* The nonlinear stiction term (memo §5) is part of the control law L, ahead of D(z): it is
     * compensated and delayed like the kp term, whose stiction calibration (memo §3.1) its C
     * mirrors (docs/controller.md). Added after D(z) it would make the loop unstable near w = 0. */
    double e = cfg->kp * (e_w + cfg->ki * st->integral_rad);
    if (cfg->nl_enable) {
        const double arg = -(cfg->nl_alpha * (e_w * e_w)) - cfg->nl_beta * (w * w);
        e = e + (cfg->nl_c * e_w) * exp(arg);
    }
    double y = cfg->n[0] * e;
    y = y + cfg->n[1] * st->e1;
    y = y + cfg->n[2] * st->e2;
    y = y - cfg->d[0] * st->y1;
    y = y - cfg->d[1] * st->y2;

    int sat;
    const double u = limit_V(cfg->v_limit_volt, y, &sat);

    st->e2 = st->e1;
    st->e1 = e;
    st->y2 = st->y1;
    st->y1 = y;
    st->u_prev_V = u;
    st->saturated_prev = sat;
    st->counts_prev = in->counts;
    st->cycles_since_fb = 0;

    if (sat) {
        flags |= LAW_FLAG_SATURATED;
    }
    out->u_V = u;
    out->flags = flags;
    out->w_rad_s = w;
    out->e_w = e_w;
}

int law_step_retune(const law_cfg_t *old_cfg, const law_cfg_t *new_cfg, law_state_t *st,
                    const law_input_t *in, double dt_s, law_output_t *out) {
    law_state_t probe = *st;
    law_step(old_cfg, &probe, in, dt_s, out);
    if (!in->fb_valid) {
        *st = probe;
        return LAW_RETUNE_HELD;
    }
    if (new_cfg->kp == 0.0 || new_cfg->ki == 0.0 || new_cfg->n[0] == 0.0) {
        law_step(new_cfg, st, in, dt_s, out);
        return LAW_RETUNE_PLAIN;
    }
    /* The D(z) input the new filter needs, from its history as it stands, to give y_old(k). */
    const double y_old = probe.y1;
    double e_need = y_old - new_cfg->n[1] * st->e1;
    e_need = e_need - new_cfg->n[2] * st->e2;
    e_need = e_need + new_cfg->d[0] * st->y1;
    e_need = e_need + new_cfg->d[1] * st->y2;
    e_need = e_need / new_cfg->n[0];
    /* The integrator that makes kp (e_w + ki I) + NL(e_w, w) equal it with the new gains. */
    const double e_w = out->e_w, w = out->w_rad_s;
    double nl = 0.0;
    if (new_cfg->nl_enable) {
        const double arg = -(new_cfg->nl_alpha * (e_w * e_w)) - new_cfg->nl_beta * (w * w);
        nl = (new_cfg->nl_c * e_w) * exp(arg);
    }
    *st = probe;
    st->integral_rad = ((e_need - nl) / new_cfg->kp - e_w) / new_cfg->ki;
    st->e1 = e_need;
    int sat;
    const double u = limit_V(new_cfg->v_limit_volt, y_old, &sat);
    st->u_prev_V = u;
    st->saturated_prev = sat;
    out->u_V = u;
    out->flags = (out->flags & ~(unsigned)LAW_FLAG_SATURATED) | (sat ? LAW_FLAG_SATURATED : 0u);
    return LAW_RETUNE_REBASED;
}

void law_step4(const law_cfg_t cfg[LAW_N_CHANNELS], law_state_t st[LAW_N_CHANNELS],
               const law_input_t in[LAW_N_CHANNELS], double dt_s,
               law_output_t out[LAW_N_CHANNELS]) {
    for (int i = 0; i < LAW_N_CHANNELS; i++) {
        law_step(&cfg[i], &st[i], &in[i], dt_s, &out[i]);
    }
}

/* ---- flat API ---- */

typedef struct {
    law_cfg_t cfg;
    law_state_t st;
    law_output_t out;
    double dt_s;
    law_cfg_t next; /* law_channel_retune: applied by the next step with feedback */
    int armed;
} law_channel_t;

size_t law_channel_size(void) {
    return sizeof(law_channel_t);
}

int law_cfg_from_params(law_cfg_t *cfg, const double *p) {
    cfg->kp = p[LAW_P_KP];
    cfg->ki = p[LAW_P_KI];
    for (int i = 0; i < 3; i++) {
        cfg->a[i] = p[LAW_P_A1 + i];
        cfg->b[i] = p[LAW_P_B1 + i];
    }
    cfg->nl_enable = p[LAW_P_NL_ENABLE] != 0.0;
    cfg->nl_c = p[LAW_P_NL_C];
    cfg->nl_alpha = p[LAW_P_NL_ALPHA];
    cfg->nl_beta = p[LAW_P_NL_BETA];
    if (!(p[LAW_P_COUNTS_PER_REV] >= 1.0 && p[LAW_P_COUNTS_PER_REV] <= 2147483647.0)) {
        return LAW_ERR_RANGE;
    }
    cfg->counts_per_rev = (int32_t)p[LAW_P_COUNTS_PER_REV];
    cfg->v_limit_volt = p[LAW_P_V_LIMIT_VOLT];
    return 0;
}

int law_channel_init(void *obj, const double *p, size_t n_params, int32_t counts0,
                     int has_counts0) {
    law_channel_t *ch = obj;
    if (n_params != LAW_N_PARAMS) {
        return LAW_ERR_RANGE;
    }
    memset(ch, 0, sizeof *ch);
    if (law_cfg_from_params(&ch->cfg, p) != 0) {
        return LAW_ERR_RANGE;
    }
    ch->dt_s = p[LAW_P_DT_S];
    if (!(ch->dt_s > 0.0) || !isfinite(ch->dt_s)) {
        return LAW_ERR_RANGE;
    }
    law_init(&ch->st, counts0, has_counts0);
    return law_prepare(&ch->cfg);
}

int law_channel_retune(void *obj, const double *p, size_t n_params) {
    law_channel_t *ch = obj;
    law_cfg_t next;
    memset(&next, 0, sizeof next);
    if (n_params != LAW_N_PARAMS || law_cfg_from_params(&next, p) != 0) {
        return LAW_ERR_RANGE;
    }
    int rc = law_prepare(&next);
    if (rc == LAW_OK) {
        ch->next = next;
        ch->armed = 1;
    }
    return rc;
}

unsigned law_channel_step(void *obj, int32_t counts, int fb_valid, double w_ref_rad_s,
                          int ref_valid, double *out) {
    law_channel_t *ch = obj;
    const law_input_t in = {counts, fb_valid, w_ref_rad_s, ref_valid};
    if (ch->armed) { /* as tune_step does in the controller */
        if (law_step_retune(&ch->cfg, &ch->next, &ch->st, &in, ch->dt_s, &ch->out) !=
            LAW_RETUNE_HELD) {
            ch->cfg = ch->next;
            ch->armed = 0;
        }
    } else {
        law_step(&ch->cfg, &ch->st, &in, ch->dt_s, &ch->out);
    }
    out[LAW_O_U_V] = ch->out.u_V;
    out[LAW_O_W_RAD_S] = ch->out.w_rad_s;
    out[LAW_O_E_W] = ch->out.e_w;
    out[LAW_O_FLAGS] = (double)ch->out.flags;
    return ch->out.flags;
}

void law_channel_state(const void *obj, double *s) {
    const law_channel_t *ch = obj;
    s[LAW_S_INTEGRAL] = ch->st.integral_rad;
    s[LAW_S_E1] = ch->st.e1;
    s[LAW_S_E2] = ch->st.e2;
    s[LAW_S_Y1] = ch->st.y1;
    s[LAW_S_Y2] = ch->st.y2;
    s[LAW_S_U_PREV] = ch->st.u_prev_V;
    s[LAW_S_SATURATED_PREV] = (double)ch->st.saturated_prev;
    s[LAW_S_CYCLES_SINCE_FB] = (double)ch->st.cycles_since_fb;
    s[LAW_S_W_REF_HELD] = ch->st.w_ref_held_rad_s;
    s[LAW_S_COUNTS_PREV] = (double)ch->st.counts_prev;
    s[LAW_S_PRIMED] = (double)ch->st.primed;
}
