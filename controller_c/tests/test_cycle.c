/* cycle.c: when a cycle's wait for its inputs is over, with and without the end-of-answer marker;
 * and a lock-step run of 120 cycles, modelled on virtual time, with the marker and without it:
 * the same inputs at the end of every wait, the same supervision verdicts, the wait shortened from
 * the sync timeout to the marker's arrival in the cycles with missing feedback. */
#include <string.h>

#include "check.h"
#include "cycle.h"
#include "supervise.h"

static cycle_in_t all_in(void) {
    cycle_in_t in;
    memset(&in, 0, sizeof in);
    for (int i = 0; i < CYCLE_N; i++) {
        in.fb_valid[i] = in.ref_valid[i] = 1;
    }
    return in;
}

static void test_rule(void) {
    cycle_in_t in = all_in();
    CHECK(cycle_wait(&in) == CYCLE_COMPLETE);
    in.step_done = 1; /* a marker changes nothing when everything is in */
    CHECK(cycle_wait(&in) == CYCLE_COMPLETE);

    in = all_in();
    in.fb_valid[1] = 0; /* channel 2's feedback missing: wait ... */
    CHECK(cycle_wait(&in) == CYCLE_WAIT);
    in.step_done = 1; /* ... until the drives have answered */
    CHECK(cycle_wait(&in) == CYCLE_ANSWERED);

    in = all_in();
    in.ref_valid[3] = 0; /* a reference missing: the marker does not speak for the host */
    in.step_done = 1;
    CHECK(cycle_wait(&in) == CYCLE_WAIT);
    in.fb_valid[0] = 0;
    CHECK(cycle_wait(&in) == CYCLE_WAIT);

    in = all_in();
    in.fb_valid[1] = 0; /* a faulted channel's feedback is not waited for */
    in.faulted[1] = 1;
    CHECK(cycle_wait(&in) == CYCLE_COMPLETE);
    in.step_done = 1;
    CHECK(cycle_wait(&in) == CYCLE_COMPLETE);

    in = all_in(); /* every channel faulted (a link down) */
    for (int i = 0; i < CYCLE_N; i++) {
        in.faulted[i] = 1;
        in.fb_valid[i] = 0;
    }
    CHECK(cycle_wait(&in) == CYCLE_COMPLETE); /* nothing heard: nothing waited for */
    in.heard[2] = 1;                          /* node 3 heard again: its feedback is waited for */
    CHECK(cycle_wait(&in) == CYCLE_WAIT);
    in.step_done = 1;
    CHECK(cycle_wait(&in) == CYCLE_ANSWERED);

    CHECK(cycle_step_done_is_current(7, 7));
    CHECK(!cycle_step_done_is_current(7, 6)); /* the last cycle's: stale */
    CHECK(!cycle_step_done_is_current(0, 1)); /* before the first SYNC */
    CHECK(cycle_step_done_is_current(240, 240));
}

/* ---- a lock-step run on virtual time ---- */

#define TIMEOUT_US 500000
#define N_CYCLES 120
#define US_PER_FRAME 10 /* between two frames of one answer */

/* What the bus delivers in cycle k (1-based), in order: the references, then each drive's
 * feedback unless the fault loses it, then the marker. Channel 2's feedback is dropped in
 * cycles 51..60 and again in 80; in 100..104 it is delayed by one SYNC (it arrives in the next
 * cycle, with the old counter: late, so missing in its own cycle, as a gateway delay). */
static int fb_lost(int ch, int k) {
    return ch == 1 && ((k >= 51 && k <= 60) || k == 80 || (k >= 100 && k <= 104));
}

typedef struct {
    int fb_valid[CYCLE_N];
    unsigned verdict[CYCLE_N];
    long wait_us;
    cycle_wait_t how; /* CYCLE_WAIT here: ended by the timeout */
} cycle_out_t;

/* One run; marker: the emulator sends the end-of-answer marker. */
static void run(int marker, cycle_out_t out[N_CYCLES + 1], uint64_t *faults, uint64_t *restarts) {
    sup_cfg_t cfg = {3, 0.0, 0.0, 0};
    sup_chan_t sup[CYCLE_N];
    for (int i = 0; i < CYCLE_N; i++) {
        sup_init(&sup[i]);
    }
    for (int k = 1; k <= N_CYCLES; k++) {
        cycle_in_t in;
        memset(&in, 0, sizeof in);
        for (int i = 0; i < CYCLE_N; i++) {
            in.faulted[i] = sup[i].faulted != 0; /* as the last cycle's supervision left it */
        }
        long t_us = 0;
        cycle_wait_t w = CYCLE_WAIT;
        /* frames in bus order; after each, the controller looks (as after each drain) */
        int n_frames = 2 * CYCLE_N + (marker ? 1 : 0);
        for (int f = 0; f < n_frames && (w = cycle_wait(&in)) == CYCLE_WAIT; f++) {
            t_us += US_PER_FRAME;
            if (f < CYCLE_N) {
                in.ref_valid[f] = 1;
            } else if (f < 2 * CYCLE_N) {
                int ch = f - CYCLE_N;
                if (!fb_lost(ch, k)) {
                    in.fb_valid[ch] = 1;
                    in.heard[ch] = 1;
                }
            } else {
                in.step_done = 1;
            }
        }
        w = cycle_wait(&in);
        if (w == CYCLE_WAIT) {
            t_us = TIMEOUT_US; /* nothing more comes: the sync timeout ends the wait */
        }
        out[k].wait_us = t_us;
        out[k].how = w;
        for (int i = 0; i < CYCLE_N; i++) {
            law_input_t li = {1000 + k, in.fb_valid[i], 0.0, in.ref_valid[i]};
            out[k].fb_valid[i] = in.fb_valid[i];
            out[k].verdict[i] = sup_step(&cfg, &sup[i], &li, 0.02, 0.01, 0);
        }
    }
    *faults = sup[1].faults;
    *restarts = sup[1].restarts;
}

static void test_run_with_and_without_marker(void) {
    static cycle_out_t a[N_CYCLES + 1], b[N_CYCLES + 1];
    uint64_t fa, ra, fb, rb;
    run(1, a, &fa, &ra);
    run(0, b, &fb, &rb);
    long wait_a = 0, wait_b = 0;
    int ended_by_marker = 0;
    for (int k = 1; k <= N_CYCLES; k++) {
        for (int i = 0; i < CYCLE_N; i++) {
            CHECK(a[k].fb_valid[i] == b[k].fb_valid[i]);
            CHECK(a[k].verdict[i] == b[k].verdict[i]);
        }
        if (b[k].how == CYCLE_WAIT) { /* the timeout ended it without the marker */
            CHECK(a[k].how == CYCLE_ANSWERED);
            CHECK(a[k].wait_us < 1000);
            ended_by_marker++;
        } else {
            CHECK(a[k].how == CYCLE_COMPLETE && b[k].how == CYCLE_COMPLETE);
        }
        wait_a += a[k].wait_us;
        wait_b += b[k].wait_us;
    }
    /* fb_missing_max_cycles = 3: missing cycles 51..54 are waited for (the 4th faults the
     * channel), 55..60 are not (faulted), 80 once, 100..103 (104: faulted again). */
    CHECK(ended_by_marker == 4 + 1 + 4);
    CHECK(fa == fb && ra == rb && fa == 2 && ra == 2);
    CHECK(wait_b >= 9L * TIMEOUT_US);
    CHECK(wait_a < 120L * 1000);
    printf("cycle: %d waits ended by the marker; %ld us waited with it, %ld us without\n",
           ended_by_marker, wait_a, wait_b);
}

int main(void) {
    test_rule();
    test_run_with_and_without_marker();
    return check_report("test_cycle");
}
