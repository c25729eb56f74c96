/* The emulator's per-SYNC work in C for the `rig` profile (plant_py/core.py loads it with ctypes):
 * step the exact plant of every channel, latch the encoders, pack Truth(k) then Feedback(k) with
 * the DBC-generated codec and write them on the node's own socket (or into a buffer for the caller
 * to send). NMT, heartbeats, commands, the zero-order hold and the scenario stay in Python
 * (plant_py/node.py); docs/hil.md "The emulator's C core". */
#ifndef PLANT_CORE_H
#define PLANT_CORE_H

#include <stdint.h>

#include "plant_exact.h"

#define PLANT_CORE_MAX_CH 4
#define PLANT_CORE_FRAME 16 /* sizeof(struct can_frame) */
#define PLANT_CORE_MAX_FRAMES (2 * PLANT_CORE_MAX_CH)

typedef struct {
    int n;
    pch_t ch[PLANT_CORE_MAX_CH];
    uint32_t truth_id[PLANT_CORE_MAX_CH], fb_id[PLANT_CORE_MAX_CH];
    double w_lo, w_hi, a_lo,
        a_hi; /* Truth's signal ranges from the DBC (the node clamps to them) */
} plant_core_t;

/* Bytes a caller allocates for one plant_core_t (ctypes does not see the struct). */
int plant_core_size(void);
/* n channels (1..4), params [n][SIM_BATCH_N_PLANT], ids of Truth and Feedback per channel,
 * lims = {w_lo, a_lo, w_hi, a_hi}. Returns 0, or -1 for n out of range. */
int plant_core_init(plant_core_t *pc, int n, const double *params, double dt,
                    const uint32_t *truth_id, const uint32_t *fb_id, const double *lims);
/* State of channel ch as {theta, w, accel, stuck, at_stop} (model.py ChannelState order). */
void plant_core_set_state(plant_core_t *pc, int ch, const double *st);
void plant_core_get_state(const plant_core_t *pc, int ch, double *st);
/* One SYNC with counter k: n_steps steps of h s with volts held (h > 0; n_steps 0: no step),
 * then Truth then Feedback of every channel with ops[i] != 0; cmd_missing[i] sets the
 * FB_CMD_MISSING status bit. fd >= 0: the frames are sent on fd (ENOBUFS retried as
 * plant_py/transport.py does) and *tx_errors counts the failures; fd < 0: the frames go to out
 * (PLANT_CORE_MAX_FRAMES * 16 bytes). One sendmmsg(2) per call. Returns the frames built. */
int plant_core_sync(plant_core_t *pc, int n_steps, double h, const double *volts,
                    const uint8_t *ops, const uint8_t *cmd_missing, int k, int fd, uint8_t *out,
                    int *tx_errors);

#endif
