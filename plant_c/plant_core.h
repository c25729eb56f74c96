/* The emulator's per-SYNC work in C for the `rig` profile (plant_py/core.py loads it with ctypes):
 * step the exact plant of every channel, latch the encoders, pack Truth(k) then Feedback(k) with
 * the DBC-generated codec and write them on the node's own socket (or into a buffer for the caller
 * to send). NMT, heartbeats, commands, the zero-order hold and the scenario stay in Python
 * (plant_py/node.py); docs/plant.md "The emulator's C core". */
#ifndef PLANT_CORE_H
#define PLANT_CORE_H

#include <stdint.h>

#include "plant_defs.h" /* sizes, PC_*, the state and limit orders (generated, protocol/cdefs.py) */
#include "plant_exact.h"
#include "platload.h"

/* plant_core_sync / plant402_sync: a channel's J + dJ <= 0, ks + dks < 0 or load not finite under
 * the platform's load term (Python: the PlantError of model.py Plant._apply_load). */
#define PLANT_CORE_ERR_LOAD (-1)

typedef struct {
    int n;
    pch_t ch[PLANT_CORE_MAX_CH];
    uint32_t truth_id[PLANT_CORE_MAX_CH], fb_id[PLANT_CORE_MAX_CH], cmd_id[PLANT_CORE_MAX_CH];
    double w_lo, w_hi, a_lo,
        a_hi;      /* Truth's signal ranges from the DBC (the node clamps to them) */
    int step_done; /* lock-step: the end-of-answer marker after the Feedback (docs/controller.md) */
    double dt;     /* the nominal step (pch_init's) */
    /* The platform's load term (NULL: none; plant_core_set_load): at every step's start each
     * channel runs with base + (dJ, dks, dload), as model.py Plant._apply_load. base: the
     * channels' constant parameters (ChannelParams, Plant.params). The caller owns both structs. */
    const platload_params_t *plat;
    platload_state_t *plat_state;
    double base[PLANT_CORE_MAX_CH][SIM_BATCH_N_PLANT];
    int refused_ch;    /* the channel of the last step the load term refused, -1: none */
    double refused[3]; /* its effective J_kgm2, ks_Nm_rad, load_Nm */
} plant_core_t;

/* Bytes a caller allocates for one plant_core_t (ctypes does not see the struct). */
int plant_core_size(void);
/* n channels (1..4), params [n][SIM_BATCH_N_PLANT], ids of Truth and Feedback per channel,
 * lims [PLANT_CORE_N_LIMS] in the PLANT_LIM_* order. Returns 0, or -1 for n out of range. */
int plant_core_init(plant_core_t *pc, int n, const double *params, double dt,
                    const uint32_t *truth_id, const uint32_t *fb_id, const double *lims);
/* on != 0: every SYNC's answer ends with the end-of-answer marker StepDone(k, answered nodes), in
 * the same send batch (plant_py/node.py _emit; the node asks for it in lock-step only). */
void plant_core_set_step_done(plant_core_t *pc, int on);
/* Channel ch's parameters [SIM_BATCH_N_PLANT] (a scenario event changed them in Python); its
 * state is kept. */
void plant_core_set_params(plant_core_t *pc, int ch, const double *params, double dt);
/* The platform's load term at the start of every step from now on (plat and state owned by the
 * caller, which keeps them alive; NULL, NULL: none). Returns 0, or -1 unless the core has
 * PLATLOAD_N_JACKS channels. */
int plant_core_set_load(plant_core_t *pc, const platload_params_t *plat, platload_state_t *state);
/* The load term's share for the step about to run (nothing without one): platload_step from the
 * channels' theta and accel, then each channel's coefficients for base + (dJ, dks, dload), its
 * state kept (sim_batch.c apply_load, the same arithmetic). Returns 0 or PLANT_CORE_ERR_LOAD. */
int plant_core_apply_load(plant_core_t *pc);
/* After PLANT_CORE_ERR_LOAD: the refused channel (0-based; -1: none refused) and its effective
 * J_kgm2, ks_Nm_rad, load_Nm into jkl[3] (model.py Plant._apply_load's message names them). */
int plant_core_load_refused(const plant_core_t *pc, double *jkl);
/* State of channel ch as PLANT_CORE_N_STATE doubles in the PLANT_ST_* order (model.py
 * ChannelState). */
void plant_core_set_state(plant_core_t *pc, int ch, const double *st);
void plant_core_get_state(const plant_core_t *pc, int ch, double *st);
/* One SYNC with counter k: n_steps steps of h s with volts held (h > 0; n_steps 0: no step), each
 * after the load term's share (plant_core_apply_load; PLANT_CORE_ERR_LOAD returned before the step
 * it refuses, nothing sent),
 * then Truth then Feedback of every channel with ops[i] != 0 (then the marker when step_done is
 * on and a channel is operational: bit i of its mask = channel i's Feedback went out);
 * cmd_missing[i] sets the FB_CMD_MISSING status bit. fd >= 0: the frames are sent on fd (ENOBUFS
 * retried as plant_py/transport.py does) and *tx_errors counts the failures; fd < 0: the frames go
 * to out (PLANT_CORE_MAX_FRAMES * 16 bytes). One sendmmsg(2) per call. Returns the frames built. */
int plant_core_sync(plant_core_t *pc, int n_steps, double h, const double *volts,
                    const uint8_t *ops, const uint8_t *cmd_missing, int k, int fd, uint8_t *out,
                    int *tx_errors);

/* Send nf frames of buf (16 bytes each) on fd, PLANT_CORE_MAX_FRAMES per sendmmsg(2), ENOBUFS
 * retried as plant_core_sync does. Returns the frames sent. */
int plant_core_send(int fd, uint8_t *buf, int nf);

/* The receive side (plant_py/core.py CCore.poll): the node's RPDO1 (Command) frames are decoded
 * here; every other frame goes back to Python in bus order. */
/* PLANT_CORE_RX_BATCH frames per read; the counts PC_* (plant_defs.h). */

/* The Command IDs of the channels (plant_py/node.py _cmd_index). */
void plant_core_set_cmd_ids(plant_core_t *pc, const uint32_t *cmd_id);
/* Up to max frames already queued on fd (recvmmsg, MSG_DONTWAIT) into buf (16 bytes each), their
 * lengths into lens and, when stamps is not NULL, their SO_TIMESTAMPNS receive stamps on
 * CLOCK_MONOTONIC's time line in s into stamps (0.0: none): stamp - (CLOCK_REALTIME -
 * CLOCK_MONOTONIC), the offset read once after the read (plant_py/latch.py to_monotonic_s, the
 * same integer nanoseconds). Returns the number read, 0 when none is queued, -errno on an error. */
int plant_core_recv(int fd, uint8_t *buf, int *lens, double *stamps, int max);
/* Frames buf[from..n) in order while each is a classic data frame (no flags) with one of this
 * node's Command IDs, as plant_py/node.py _on_command: a length other than the DBC's counts
 * malformed; a channel not in op_mask (NMT operational) counts not operational; a counter other
 * than counter (-1: no SYNC yet) counts stale; else pending[i] = 0 when CMD_SHUTDOWN, else the raw
 * voltage times volt_scale, and bit i of *got is set. counts[PC_N_COUNTS] are incremented.
 * Returns the index of the first frame that is not a command (n when all were). */
int plant_core_commands(const plant_core_t *pc, const uint8_t *buf, const int *lens, int from,
                        int n, int counter, unsigned op_mask, double volt_scale, double *pending,
                        unsigned *got, int *counts);

#endif
