/* The emulator's whole 50 Hz path in C for the `rig` profile (plant_py/cloop.py): wait on the
 * node's raw socket (and one more descriptor), decode the node's Command frames
 * (plant_core_commands), handle its SYNC frames (the counter / gap / duplicate logic of
 * plant_py/core.py CCore.on_sync, plant_core_sync's step + pack, the zero-order-hold switch of
 * plant_py/node.py _zoh_switch) and send, without returning to Python. Every other frame, the
 * extra descriptor and the caller's deadline return to Python (docs/plant.md "The emulator's C
 * loop"). The pure part (plant_loop_frame, plant_loop_on_sync) is a function of (state, frame,
 * time passed in); the I/O (ppoll, recvmmsg, sendmmsg, clock_gettime) is in plant_loop_run. */
#ifndef PLANT_LOOP_H
#define PLANT_LOOP_H

#include <stdint.h>

#include "plant_core.h"

/* PLANT_LOOP_MAX_WIN, PLANT_LOOP_IDS, the id_action values PL_ID_*, the return reasons PL_* and
 * plant_loop_t, the node's state while C runs it (plant_py/plant_defs.py LoopState, field for
 * field): plant_defs.h, generated from protocol/cdefs.py. A SYNC whose steps reach the next pending
 * event (py_event && py_event_t <= t + time_tol) or end in a fault window (py_lo[w] <= t <
 * py_hi[w]: PlantFault.active) goes back to Python, which applies faults and events
 * (plant_py/faults.py); all zero: nothing is left to Python. id_action: per 11-bit ID that none of
 * the node's handlers takes, what PlantNode._handle does with it (plant_py/node.py
 * other_frame_action, filled by plant_py/cloop.py), so a flood of unknown IDs (a babbling node)
 * costs no return to Python per frame. */

/* plant_loop_t's size and field offsets as built: the generated table plant_defs() (plant_defs.h),
 * which plant_py/cbind.py checks at load. */

/* The instant of a SYNC received at stamp (its receive stamp on CLOCK_MONOTONIC's time line, 0.0:
 * none) and handled at now, into *instant, and the stamp's verdict PL_LATCH_* (plant_defs.h):
 * plant_py/latch.py sync_instant, its Python twin. A stamp that is absent (<= 0, not finite), later
 * than now or older than st->latch_max_age, or not later than the previous SYNC's instant (when
 * st->counter >= 0) is bad: the instant is now. No I/O. */
int plant_loop_sync_instant(const plant_loop_t *st, double stamp, double now, double *instant);

/* 1 when SYNC(k) at time now must go to Python: its steps reach the next pending event or end
 * in a fault window (with the plant times Python's path would compute, step by step); 0 for a
 * duplicate (nothing happens) and a SYNC without faults or events in its way. No I/O. */
int plant_loop_python_needed(const plant_loop_t *st, int k, double now);

/* One SYNC with counter k (1..240) at time now: the duplicate / gap logic, the steps, Truth(k)
 * then Feedback(k) into out (PLANT_CORE_MAX_FRAMES * 16 bytes), then the zero-order-hold switch.
 * Returns the frames built (0 for a duplicate; PLANT_CORE_ERR_LOAD when the platform's load term
 * refused a step). No I/O. */
int plant_loop_on_sync(plant_core_t *pc, plant_loop_t *st, int k, double now, uint8_t *out);

/* One received frame (len bytes at f, 16 for a struct can_frame) at time now: a Command of this
 * node or a SYNC with a counter (when loaded) is handled here (frames to send go to out, their
 * number to *nf); anything else is left alone. Returns 1 when handled, 0 when it is Python's. */
int plant_loop_frame(plant_core_t *pc, plant_loop_t *st, const uint8_t *f, int len, double now,
                     uint8_t *out, int *nf);

/* Serve fd until one of the PL_* reasons (or -errno on a socket error): frames already in the
 * receive buffer rx (PLANT_CORE_RX_BATCH * 16 bytes, lens, stamps: plant_core_recv's) from
 * st->rx_pos first, then recvmmsg,
 * waiting with ppoll on fd and extra_fd (-1: none) until timeout_s from the call has passed. The
 * deadline is looked at only with the buffer drained, so nothing is left in it on a return other
 * than PL_FRAME. With st->latch, a SYNC's time is plant_loop_sync_instant's (counted in
 * st->latch_counts when C handles the SYNC; one it hands to Python is Python's to count).
 * PL_LOAD_REFUSED: the platform's load term refused a step (PLANT_CORE_ERR_LOAD;
 * plant_core_load_refused says which channel, with which values). */
int plant_loop_run(plant_core_t *pc, plant_loop_t *st, int fd, int extra_fd, double timeout_s,
                   uint8_t *rx, int *lens, double *stamps);

#endif
