/* When a cycle's wait for its inputs is over (main.c run_lockstep / run_realtime), as a pure
 * function of what has arrived: no I/O, no clock, like supervise.c; tests/test_cycle.c.
 *
 * A cycle k waits for every channel's Feedback(k) and Reference(k). A faulted channel's feedback
 * is not waited for, unless every channel is faulted and this one's node is heard again (a
 * feedback frame of any cycle, this or the last): then nothing else paces the loop, it would
 * outrun the drives and their feedback, always of a past cycle, could never restart a channel (a
 * link down, docs/faults.md). While nothing is heard (the link still down) nothing is waited for.
 *
 * Lock-step only, the end-of-answer marker (StepDone, 0x170, docs/controller.md "End of answer"):
 * the emulator sends it after the last frame it sends in answer to SYNC(k). Once the marker of k
 * is in and every Reference(k) is in, no Feedback(k) still missing can come in this cycle: the
 * wait is over, and what is missing is handled as at the sync timeout (the caller does nothing
 * else differently). The references come from the host, not the emulator: they are always waited
 * for. */
#ifndef CYCLE_H
#define CYCLE_H

#include "law.h"

#ifdef __cplusplus
extern "C" {
#endif

#define CYCLE_N LAW_N_CHANNELS

typedef enum {
    CYCLE_WAIT = 0,     /* inputs still missing: wait (until the sync timeout) */
    CYCLE_COMPLETE = 1, /* every input that is waited for is in */
    CYCLE_ANSWERED = 2  /* feedback is missing, but the marker says the drives have answered */
} cycle_wait_t;

typedef struct {
    int fb_valid[CYCLE_N];  /* Feedback(k) accepted */
    int ref_valid[CYCLE_N]; /* Reference(k) accepted */
    int faulted[CYCLE_N];   /* the channel's supervision has it faulted (sup_chan_t.faulted) */
    int heard[CYCLE_N];     /* a feedback frame of any cycle, this or the last */
    int step_done;          /* the end-of-answer marker of this cycle's counter is in */
} cycle_in_t;

/* What the cycle waits for now. */
cycle_wait_t cycle_wait(const cycle_in_t *in);

/* The marker with counter marker_counter arrives in the cycle with counter cycle_counter (0:
 * before the first SYNC): 1 if it is this cycle's, 0 if it is stale (of another cycle). */
int cycle_step_done_is_current(unsigned cycle_counter, unsigned marker_counter);

#ifdef __cplusplus
}
#endif

#endif
