/* Per-channel supervision of the controller (docs/faults.md): feedback missing for too long,
 * implausible feedback samples, and a per-node heartbeat consumer (CiA 301 object 0x1016
 * semantics, docs/reference.md §8). Pure functions of (config, state, inputs, time passed in): no
 * I/O, no clock reads, like law.c; main.c calls sup_step() once per channel per cycle before the
 * law and applies the verdict. */
#ifndef SUPERVISE_H
#define SUPERVISE_H

#include <stdint.h>

#include "law.h"

#ifdef __cplusplus
extern "C" {
#endif

typedef struct {
    uint32_t fb_missing_max_cycles; /* fault when feedback is missing for more cycles; 0 = off */
    double speed_limit_rad_s;       /* reject a sample implying a faster motor; 0 = off */
    double accel_limit_rad_s2;      /* reject a sample implying a larger acceleration; 0 = off */
    int64_t hb_consumer_ns;         /* heartbeat consumer time; 0 = off (CiA 301 0x1016) */
} sup_cfg_t;

/* Why a channel is faulted (bits of sup_chan_t.faulted). */
#define SUP_FAULT_FB_MISSING 0x1u
#define SUP_FAULT_HEARTBEAT 0x2u

typedef struct {
    uint32_t missing;    /* consecutive cycles without accepted feedback */
    unsigned faulted;    /* SUP_FAULT_* bits, 0 = healthy */
    int have_last;       /* a sample has been accepted: last_counts is valid */
    int32_t last_counts; /* the last accepted sample */
    uint32_t since_last; /* cycles since it */
    int have_w;          /* w_last is valid (two samples accepted) */
    double w_last;       /* velocity between the last two accepted samples */
    int hb_seen;         /* a heartbeat has been heard: the consumer is armed */
    int64_t hb_last_ns;  /* when */
    /* counters */
    uint64_t rejected, faults, restarts, faulted_cycles, hb_timeouts;
} sup_chan_t;

/* Verdict of sup_step() (bits). REJECTED: the sample was implausible and dropped
 * (in->fb_valid = 0). RESTART: the fault ended: re-initialise the law first. */
#define SUP_RESULT_FAULTED 0x1u /* command 0 V on this channel this cycle */
#define SUP_RESULT_ENTERED 0x2u /* the fault began this cycle (report it: EMCY) */
#define SUP_RESULT_RESTART 0x4u
#define SUP_RESULT_REJECTED 0x8u

void sup_init(sup_chan_t *st);
/* A heartbeat (or boot-up) of the channel's node arrived at now_ns. */
void sup_heartbeat(sup_chan_t *st, int64_t now_ns);
/* One cycle of channel supervision, before law_step(): may clear in->fb_valid (implausible
 * sample); returns SUP_RESULT_* bits. dt_s and rad_per_count are the law's. */
unsigned sup_step(const sup_cfg_t *cfg, sup_chan_t *st, law_input_t *in, double dt_s,
                  double rad_per_count, int64_t now_ns);

#ifdef __cplusplus
}
#endif

#endif
