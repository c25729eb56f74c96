/* See cycle.h. */
#include "cycle.h"

cycle_wait_t cycle_wait(const cycle_in_t *in) {
    int all_faulted = 1, refs = 1, fb = 1;
    for (int i = 0; i < CYCLE_N; i++) {
        all_faulted &= in->faulted[i] != 0;
    }
    for (int i = 0; i < CYCLE_N; i++) {
        refs &= in->ref_valid[i] != 0;
        if (!in->fb_valid[i] && (!in->faulted[i] || (all_faulted && in->heard[i]))) {
            fb = 0;
        }
    }
    if (!refs) {
        return CYCLE_WAIT; /* the host's frames: the marker says nothing about them */
    }
    if (fb) {
        return CYCLE_COMPLETE;
    }
    return in->step_done ? CYCLE_ANSWERED : CYCLE_WAIT;
}

int cycle_step_done_is_current(unsigned cycle_counter, unsigned marker_counter) {
    return cycle_counter != 0 && marker_counter == cycle_counter;
}
