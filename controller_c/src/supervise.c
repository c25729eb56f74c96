/* Channel supervision; see supervise.h and docs/faults.md. */
#include "supervise.h"

#include <math.h>
#include <string.h>

void sup_init(sup_chan_t *st) {
    memset(st, 0, sizeof *st);
}

void sup_heartbeat(sup_chan_t *st, int64_t now_ns) {
    st->hb_seen = 1;
    st->hb_last_ns = now_ns;
}

/* Velocity implied by in->counts since the last accepted sample (which must exist). */
static double implied_w(const sup_chan_t *st, const law_input_t *in, double dt_s,
                        double rad_per_count) {
    const int32_t d = (int32_t)((uint32_t)in->counts - (uint32_t)st->last_counts);
    return ((double)d * rad_per_count) / (dt_s * (double)(st->since_last + 1u));
}

/* 1 if the sample implies a speed, or a change of speed, beyond the motor's limits. */
static int implausible(const sup_cfg_t *cfg, const sup_chan_t *st, double w, double dt_s) {
    if (!st->have_last) {
        return 0;
    }
    if (cfg->speed_limit_rad_s > 0.0 && !(fabs(w) <= cfg->speed_limit_rad_s)) {
        return 1;
    }
    const double span_s = dt_s * (double)(st->since_last + 1u);
    return cfg->accel_limit_rad_s2 > 0.0 && st->have_w &&
           !(fabs(w - st->w_last) <= cfg->accel_limit_rad_s2 * span_s);
}

unsigned sup_step(const sup_cfg_t *cfg, sup_chan_t *st, law_input_t *in, double dt_s,
                  double rad_per_count, int64_t now_ns) {
    unsigned res = 0;
    const double w = st->have_last ? implied_w(st, in, dt_s, rad_per_count) : 0.0;
    /* While faulted for missing feedback every sample is taken: a persistent jump of the counts
     * (a re-homed encoder) becomes the new baseline at the restart instead of faulting forever. */
    if (in->fb_valid && !(st->faulted & SUP_FAULT_FB_MISSING) && implausible(cfg, st, w, dt_s)) {
        in->fb_valid = 0;
        st->rejected++;
        res |= SUP_RESULT_REJECTED;
    }
    if (in->fb_valid) {
        st->missing = 0;
        st->have_w = st->have_last;
        st->w_last = w;
        st->have_last = 1;
        st->last_counts = in->counts;
        st->since_last = 0;
    } else {
        st->missing++;
        st->since_last++;
    }
    unsigned why = 0;
    if (cfg->fb_missing_max_cycles && st->missing > cfg->fb_missing_max_cycles) {
        why |= SUP_FAULT_FB_MISSING;
    }
    if (cfg->hb_consumer_ns > 0 && st->hb_seen && now_ns - st->hb_last_ns >= cfg->hb_consumer_ns) {
        if (!(st->faulted & SUP_FAULT_HEARTBEAT)) {
            st->hb_timeouts++;
        }
        why |= SUP_FAULT_HEARTBEAT;
    }
    if (why && !st->faulted) {
        st->faults++;
        res |= SUP_RESULT_ENTERED;
    }
    if (!why && st->faulted) {
        /* Healthy again with a valid sample this cycle: the law restarts from it. */
        st->restarts++;
        st->have_w = 0; /* the velocity before the fault says nothing about the one after it */
        res |= SUP_RESULT_RESTART;
    }
    st->faulted = why;
    if (why) {
        st->faulted_cycles++;
        res |= SUP_RESULT_FAULTED;
    }
    return res;
}
