/* The emulator's per-SYNC work in C for the `cia402` profile (plant_py/core402.py loads it with
 * ctypes), while every drive is in operation enabled in voltage mode (-1) or CST (10): decode the
 * RPDOs by their mapping, step the exact plant (CST's first-order current loop sub-stepped as
 * plant_py/driveloop.py does), sample the process values, pack the TPDOs by their mapping and send
 * them, check the drive's per-SYNC protection (plant_py/protection.py check_sync) and compute the
 * next motor input (plant_py/canopen/drive.py _motor_input). The layouts are not known here: the
 * Python side compiles them from the mapping objects (0x1600+n / 0x1A00+n) at each start of C
 * operation and hands them over as descriptors. SDO, NMT, state machine transitions, EMCY, faults
 * and remapping stay in Python; whatever this file does not own goes back there (docs/plant.md
 * "The cia402 profile's C path"). Pure apart from the one send per SYNC; time is passed in. */
#ifndef PLANT402_H
#define PLANT402_H

#include <stdint.h>

#include "plant_core.h"

/* The sizes P402_MAX_*, the entry sources P402_S_*, modes P402_MODE_*, loops P402_LOOP_*, trip
 * codes P402_TRIP_*, counts P402_C_*, the per-channel orders P402_D_* / P402_I_* and the wire kinds
 * P402_K_*: plant_defs.h (via plant_core.h), generated from protocol/cdefs.py. */

typedef struct {
    uint8_t src, kind, off, size;
    int64_t lo, hi;  /* integers: the type's range (encode saturates, never wraps) */
    uint32_t cbytes; /* P402_S_CONST: the little-endian bytes */
} p402_tent_t;

typedef struct {
    uint32_t cob;
    int trans, slot, n, size;
    p402_tent_t e[P402_MAX_ENT];
} p402_tpdo_t;

typedef struct {
    uint8_t slot, kind, off, size; /* integers only */
    int64_t lo, hi;                /* the object's limits (the type's range when it has none) */
} p402_rent_t;

typedef struct {
    uint32_t cob;
    int ch, n, size, cw_entry; /* cw_entry: the entry holding 0x6040, -1 when none */
    p402_rent_t e[P402_MAX_ENT];
} p402_rpdo_t;

typedef struct {
    double d[P402_N_D];
    int64_t iv[P402_N_I];
    int nt;
    p402_tpdo_t t[P402_MAX_TPDO];
    int64_t slot[P402_MAX_SLOT]; /* the RPDO-mapped objects' values (and both targets) */
    unsigned written;            /* slots an RPDO wrote since the load */
} p402_ch_t;

typedef struct {
    plant_core_t pc; /* first: plant_core_set_state / get_state work on a plant402_t too */
    p402_ch_t c[P402_MAX_CH];
    int nr;
    p402_rpdo_t r[P402_MAX_CH * P402_MAX_RPDO];
    int64_t sync_n;
    int64_t counts[P402_N_COUNTS];
    uint8_t ignore[0x800 / 8]; /* 11-bit IDs the node's _handle ignores without a count */
} plant402_t;

int plant402_size(void);
/* n channels (1..4), params [n][SIM_BATCH_N_PLANT] (the channel states are zero: set them),
 * sync_n the drive's SYNC count so far. Returns 0, or -1 for n out of range. */
int plant402_init(plant402_t *p, int n, const double *params, double dt, int64_t sync_n);
void plant402_set_channel(plant402_t *p, int ch, const double *d, const int64_t *iv,
                          const int64_t *slots, int n_slots);
/* Also the slots' values, and the bit mask of the slots an RPDO wrote since the load. */
void plant402_get_channel(const plant402_t *p, int ch, double *d, int64_t *iv, int64_t *slots,
                          unsigned *written);
/* TPDO of channel ch: desc = the head P402_TD_* then n entries P402_TE_*; RPDO: desc = the head
 * P402_RD_* then n entries P402_RE_* (plant_defs.h: the orders, with plant_py/plant_defs.py).
 * Return 0, or -1 when the table is full or a descriptor is out of range. */
int plant402_add_tpdo(plant402_t *p, int ch, const int64_t *desc);
int plant402_add_rpdo(plant402_t *p, const int64_t *desc);
/* Bit id of bits (0x800 bits): a classic data frame with that ID is traffic the node does not
 * consume (another node's PDOs, the host's references, ...): plant402_rpdos passes over it. */
void plant402_set_ignore(plant402_t *p, const uint8_t *bits);
/* sync_n and the counts since the load (P402_C_*), into out[1 + P402_N_COUNTS]. */
void plant402_get_counts(const plant402_t *p, int64_t *out);

/* One SYNC(k): n_steps steps of h s under each channel's input, then (plant time t_s) the TPDOs
 * (TPDO3 of every node, then TPDO2, then TPDO1, as due by transmission type), then per channel
 * the protection check and the motor input for the next cycle. A channel whose check trips gets
 * codes[ch] = P402_TRIP_* and bit ch of *trips, and keeps its input: the caller applies the
 * fault (its CiA error code and reaction) in Python. fd >= 0: the frames are sent (*tx_errors
 * counts the failures); fd < 0: they go to out (P402_MAX_FRAMES * 16 bytes). Each step starts
 * with the platform's load term when one is set (plant_core_set_load on &p->pc, after
 * plant402_init); PLANT_CORE_ERR_LOAD before a step it refuses. Returns the frames built. */
int plant402_sync(plant402_t *p, int n_steps, double h, double t_s, int k, int fd, uint8_t *out,
                  int *tx_errors, int *codes, unsigned *trips);
/* Frames buf[from..n) (plant_core_recv) in order while each is an RPDO this core owns: a
 * classic data frame on one of the RPDO COB-IDs whose controlword, if mapped, keeps the drive in
 * operation enabled (bit 7 set, or bits 0-3 set). Shorter than the mapping or a value outside an
 * object's limits: counted rejected (nothing written). Else the slots are written, the RPDO
 * counted and its time (t_s) noted; a controlword that differs from the last one goes to
 * cw_out[ch] with bit ch of *cw_got. A frame on an ignored ID (plant402_set_ignore) is passed
 * over. Returns the index of the first frame not owned. */
int plant402_rpdos(plant402_t *p, const uint8_t *buf, const int *lens, int from, int n, double t_s,
                   int *cw_out, unsigned *cw_got);

#endif
