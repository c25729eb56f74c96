/* plant402.h: the emulator's cia402 per-SYNC path in C. Every formula is the Python one's, in the
 * same order of operations (built with -ffp-contract=off), so the frames are byte for byte those
 * of plant_py/canopen/drive.py (tests/unit/test_core402.py). */
#include "plant402.h"

#include <math.h>
#include <string.h>

#include "law_batch.h"
#include "proto_bits.h"

#define SUBSTEP_S 5e-4 /* plant_py/driveloop.py SUBSTEP_S: the drive's 2 kHz loop */

int plant402_size(void) {
    return (int)sizeof(plant402_t);
}

int plant402_init(plant402_t *p, int n, const double *params, double dt, int64_t sync_n) {
    if (n < 1 || n > P402_MAX_CH) {
        return -1;
    }
    memset(p, 0, sizeof *p);
    const uint32_t ids[P402_MAX_CH] = {0};
    const double lims[4] = {0};
    if (plant_core_init(&p->pc, n, params, dt, ids, ids, lims) != 0) {
        return -1;
    }
    p->sync_n = sync_n;
    return 0;
}

void plant402_set_channel(plant402_t *p, int ch, const double *d, const int64_t *iv,
                          const int64_t *slots, int n_slots) {
    p402_ch_t *c = &p->c[ch];
    memcpy(c->d, d, sizeof c->d);
    memcpy(c->iv, iv, sizeof c->iv);
    memset(c->slot, 0, sizeof c->slot);
    for (int s = 0; s < n_slots && s < P402_MAX_SLOT; s++) {
        c->slot[s] = slots[s];
    }
    c->written = 0;
    c->nt = 0;
}

void plant402_get_channel(const plant402_t *p, int ch, double *d, int64_t *iv, int64_t *slots,
                          unsigned *written) {
    const p402_ch_t *c = &p->c[ch];
    memcpy(d, c->d, sizeof c->d);
    memcpy(iv, c->iv, sizeof c->iv);
    memcpy(slots, c->slot, sizeof c->slot);
    *written = c->written;
}

static int entry_ok(int64_t off, int64_t size, int64_t pdo_size) {
    return (size == 1 || size == 2 || size == 4) && off >= 0 && off + size <= pdo_size;
}

int plant402_add_tpdo(plant402_t *p, int ch, const int64_t *desc) {
    if (ch < 0 || ch >= p->pc.n || p->c[ch].nt >= P402_MAX_TPDO || desc[P402_TD_N] < 0 ||
        desc[P402_TD_N] > P402_MAX_ENT || desc[P402_TD_SIZE] < 0 || desc[P402_TD_SIZE] > 8) {
        return -1;
    }
    p402_tpdo_t *t = &p->c[ch].t[p->c[ch].nt];
    t->cob = (uint32_t)desc[P402_TD_COB];
    t->trans = (int)desc[P402_TD_TRANS];
    t->slot = (int)desc[P402_TD_SLOT];
    t->n = (int)desc[P402_TD_N];
    t->size = (int)desc[P402_TD_SIZE];
    for (int j = 0; j < t->n; j++) {
        const int64_t *e = desc + P402_TD_LEN + P402_TE_LEN * j;
        if (!entry_ok(e[P402_TE_OFF], e[P402_TE_SIZE], t->size) || e[P402_TE_SRC] < P402_S_CONST ||
            e[P402_TE_SRC] > P402_S_TORQUE) {
            return -1;
        }
        t->e[j] = (p402_tent_t){(uint8_t)e[P402_TE_SRC],
                                (uint8_t)e[P402_TE_KIND],
                                (uint8_t)e[P402_TE_OFF],
                                (uint8_t)e[P402_TE_SIZE],
                                e[P402_TE_LO],
                                e[P402_TE_HI],
                                (uint32_t)e[P402_TE_CBYTES]};
    }
    p->c[ch].nt++;
    return 0;
}

int plant402_add_rpdo(plant402_t *p, const int64_t *desc) {
    if (p->nr >= P402_MAX_CH * P402_MAX_RPDO || desc[P402_RD_CH] < 0 ||
        desc[P402_RD_CH] >= p->pc.n || desc[P402_RD_N] < 0 || desc[P402_RD_N] > P402_MAX_ENT ||
        desc[P402_RD_SIZE] < 0 || desc[P402_RD_SIZE] > 8 ||
        desc[P402_RD_CW_ENTRY] >= desc[P402_RD_N]) {
        return -1;
    }
    p402_rpdo_t *r = &p->r[p->nr];
    r->cob = (uint32_t)desc[P402_RD_COB];
    r->ch = (int)desc[P402_RD_CH];
    r->n = (int)desc[P402_RD_N];
    r->size = (int)desc[P402_RD_SIZE];
    r->cw_entry = (int)desc[P402_RD_CW_ENTRY];
    for (int j = 0; j < r->n; j++) {
        const int64_t *e = desc + P402_RD_LEN + P402_RE_LEN * j;
        if (!entry_ok(e[P402_RE_OFF], e[P402_RE_SIZE], r->size) || e[P402_RE_SLOT] < 0 ||
            e[P402_RE_SLOT] >= P402_MAX_SLOT || e[P402_RE_KIND] == P402_K_REAL32) {
            return -1;
        }
        r->e[j] = (p402_rent_t){(uint8_t)e[P402_RE_SLOT],
                                (uint8_t)e[P402_RE_KIND],
                                (uint8_t)e[P402_RE_OFF],
                                (uint8_t)e[P402_RE_SIZE],
                                e[P402_RE_LO],
                                e[P402_RE_HI]};
    }
    p->nr++;
    return 0;
}

void plant402_set_ignore(plant402_t *p, const uint8_t *bits) {
    memcpy(p->ignore, bits, sizeof p->ignore);
}

void plant402_get_counts(const plant402_t *p, int64_t *out) {
    out[0] = p->sync_n;
    for (int c = 0; c < P402_N_COUNTS; c++) {
        out[1 + c] = p->counts[c];
    }
}

/* -- the plant ------------------------------------------------------------------------------ */

/* plant_py/driveloop.py current_mean: (mean torque over h, torque at h), ideal when bw <= 0. */
static double current_mean(double t0, double t_ref, double bw_hz, double h, double *t_end) {
    if (bw_hz <= 0.0) {
        *t_end = t_ref;
        return t_ref;
    }
    const double a = 2.0 * M_PI * bw_hz * h;
    const double decay = exp(-a);
    *t_end = t_ref + (t0 - t_ref) * decay;
    return t_ref + (t0 - t_ref) * (-expm1(-a)) / a;
}

/* One plant step of channel i (plant_py/driveloop.py DriveLoops.__call__, or Plant.step). */
static void step_channel(plant402_t *p, int i, double h) {
    p402_ch_t *c = &p->c[i];
    pch_t *pc = &p->pc.ch[i];
    const double u = c->d[P402_D_U];
    if (c->iv[P402_I_LOOP] != P402_LOOP_CST) {
        step_exact(pc, h, u);
        return;
    }
    const double q = ceil(h / SUBSTEP_S - 1e-9);
    const int n_sub = q < 1.0 ? 1 : (int)q;
    const double hh = h / n_sub;
    const double kt_ra = pc->kt_ra;
    for (int s = 0; s < n_sub; s++) {
        const double t_ref = u * kt_ra;
        const double mean = current_mean(c->d[P402_D_TORQUE_STATE], t_ref, c->d[P402_D_BW_HZ], hh,
                                         &c->d[P402_D_TORQUE_STATE]);
        step_exact(pc, hh, mean / kt_ra);
    }
}

/* -- TPDOs ---------------------------------------------------------------------------------- */

static void put_le(uint8_t *f, int size, uint64_t v) {
    for (int b = 0; b < size; b++) {
        f[b] = (uint8_t)(v >> (8 * b));
    }
}

static int64_t sat_i(int64_t v, const p402_tent_t *e) {
    return v < e->lo ? e->lo : v > e->hi ? e->hi : v;
}

/* An integer source as plant_py/canopen/pdo.py encode packs it: saturated, or float(v). */
static void put_int(uint8_t *f, const p402_tent_t *e, int64_t v) {
    if (e->kind == P402_K_REAL32) {
        const float x = (float)(double)v;
        uint32_t u;
        memcpy(&u, &x, sizeof u);
        put_le(f + e->off, 4, u);
        return;
    }
    put_le(f + e->off, e->size, (uint64_t)sat_i(v, e));
}

/* A float source: float32 as struct's 'f', or int(v) (toward zero) saturated. */
static void put_real(uint8_t *f, const p402_tent_t *e, double v) {
    if (e->kind == P402_K_REAL32) {
        const float x = (float)v;
        uint32_t u;
        memcpy(&u, &x, sizeof u);
        put_le(f + e->off, 4, u);
        return;
    }
    const double t = trunc(v);
    const int64_t i = !(t == t)            ? 0
                      : t <= (double)e->lo ? e->lo
                      : t >= (double)e->hi ? e->hi
                                           : (int64_t)t;
    put_le(f + e->off, e->size, (uint64_t)i);
}

static void put_entry(uint8_t *f, const p402_tent_t *e, const pch_t *pc, const p402_ch_t *c,
                      int k) {
    switch (e->src) {
    case P402_S_COUNTS: {
        const int64_t cnt = (int64_t)floor(pc->th * pc->cpr_2pi);
        put_int(f, e, (int64_t)(int32_t)(uint32_t)(uint64_t)cnt);
        break;
    }
    case P402_S_STATUS: {
        int64_t st = pc->at_stop > 0 ? FB_UPPER_STOP : pc->at_stop < 0 ? FB_LOWER_STOP : 0;
        put_int(f, e, st | (pc->stuck ? FB_STUCK : 0));
        break;
    }
    case P402_S_K:
        put_int(f, e, k);
        break;
    case P402_S_W:
        put_real(f, e, pc->w);
        break;
    case P402_S_ACCEL:
        put_real(f, e, pc->accel);
        break;
    case P402_S_VEL: {
        const double vel = pc->w * c->d[P402_D_CPR] / (2 * M_PI);
        const double r = isfinite(vel) ? nearbyint(vel) : 0.0; /* Python round(): half to even */
        const int64_t v = r <= -9.2e18 ? INT64_MIN : r >= 9.2e18 ? INT64_MAX : (int64_t)r;
        put_int(f, e, v);
        break;
    }
    case P402_S_TORQUE:
        put_int(f, e, c->iv[P402_I_TQ_ACT]);
        break;
    default:
        put_le(f + e->off, e->size, e->cbytes);
        break;
    }
}

static int build_tpdos(plant402_t *p, int k, uint8_t *buf) {
    int nf = 0;
    for (int slot = P402_MAX_TPDO - 1; slot >= 0; slot--) {
        for (int i = 0; i < p->pc.n; i++) {
            const p402_ch_t *c = &p->c[i];
            for (int t = 0; t < c->nt; t++) {
                const p402_tpdo_t *d = &c->t[t];
                if (d->slot != slot || d->trans > 240 ||
                    (d->trans != 0 && p->sync_n % d->trans != 0)) {
                    continue;
                }
                uint8_t *f = buf + (size_t)nf++ * PLANT_CORE_FRAME;
                memset(f, 0, PLANT_CORE_FRAME);
                memcpy(f, &d->cob, sizeof d->cob);
                f[4] = (uint8_t)d->size;
                for (int j = 0; j < d->n; j++) {
                    put_entry(f + 8, &d->e[j], &p->pc.ch[i], c, k);
                }
            }
        }
    }
    return nf;
}

/* -- the drive ------------------------------------------------------------------------------ */

/* plant_py/protection.py Protection.check_sync. */
static int check_sync(p402_ch_t *c, const pch_t *pc, double t_s) {
    const double tmo = c->d[P402_D_RPDO_TIMEOUT_S];
    if (tmo != 0.0 && c->iv[P402_I_ARMED] && t_s - c->d[P402_D_LAST_RPDO_S] > tmo) {
        c->iv[P402_I_ARMED] = 0;
        return P402_TRIP_RPDO_TIMEOUT;
    }
    if (fabs(pc->w) > c->d[P402_D_OVERSPEED]) {
        return P402_TRIP_OVERSPEED;
    }
    const int64_t was = c->iv[P402_I_AT_STOP];
    c->iv[P402_I_AT_STOP] = pc->at_stop;
    if (pc->at_stop && pc->at_stop != was) {
        return P402_TRIP_END_STOP;
    }
    return P402_TRIP_NONE;
}

/* plant_py/canopen/drive.py _motor_input for an enabled drive in voltage mode or CST. */
static void motor_input(p402_ch_t *c, const pch_t *pc) {
    if (c->iv[P402_I_MODE] == P402_MODE_VOLTAGE) {
        c->d[P402_D_U] = (double)c->slot[c->iv[P402_I_VOLT_SLOT]] * 1e-3;
        return;
    }
    const int64_t mx = c->iv[P402_I_MAX_PM], t = c->slot[c->iv[P402_I_TORQUE_SLOT]];
    const int64_t pm = t > mx ? mx : t < -mx ? -mx : t;
    c->iv[P402_I_TQ_ACT] = pm;
    const double torque_Nm = (double)pm * 1e-3 * c->d[P402_D_RATED_NM];
    c->d[P402_D_U] = torque_Nm / pc->kt_ra;
}

int plant402_sync(plant402_t *p, int n_steps, double h, double t_s, int k, int fd, uint8_t *out,
                  int *tx_errors, int *codes, unsigned *trips) {
    uint8_t local[P402_MAX_FRAMES * PLANT_CORE_FRAME];
    uint8_t *buf = fd >= 0 ? local : out;
    const int n = p->pc.n;
    for (int s = 0; s < n_steps; s++) {
        if (plant_core_apply_load(&p->pc) != 0) { /* Plant.step: the load term, then drive.inner */
            return PLANT_CORE_ERR_LOAD;
        }
        for (int i = 0; i < n; i++) {
            step_channel(p, i, h);
        }
    }
    p->sync_n++;
    const int nf = build_tpdos(p, k, buf);
    p->counts[P402_C_TPDOS] += nf;
    if (fd >= 0 && nf > 0) {
        *tx_errors += nf - plant_core_send(fd, buf, nf);
    }
    *trips = 0;
    for (int i = 0; i < n; i++) {
        codes[i] = check_sync(&p->c[i], &p->pc.ch[i], t_s);
        if (codes[i] != P402_TRIP_NONE) {
            *trips |= 1u << i;
            continue;
        }
        motor_input(&p->c[i], &p->pc.ch[i]);
    }
    return nf;
}

/* -- RPDOs ---------------------------------------------------------------------------------- */

static int64_t get_le(const uint8_t *f, const p402_rent_t *e) {
    uint64_t v = 0;
    for (int b = 0; b < e->size; b++) {
        v |= (uint64_t)f[e->off + b] << (8 * b);
    }
    if (e->kind == P402_K_SIGNED && e->size < 8 && (v >> (8 * e->size - 1) & 1u)) {
        v |= ~0ull << (8 * e->size);
    }
    return (int64_t)v;
}

int plant402_rpdos(plant402_t *p, const uint8_t *buf, const int *lens, int from, int n, double t_s,
                   int *cw_out, unsigned *cw_got) {
    for (int j = from; j < n; j++) {
        const uint8_t *f = buf + (size_t)j * PLANT_CORE_FRAME;
        uint32_t id;
        memcpy(&id, f, sizeof id);
        if (lens[j] != PLANT_CORE_FRAME || f[4] > 8) {
            return j;
        }
        int r = 0;
        while (r < p->nr && p->r[r].cob != id) { /* the COB-IDs have no flag bits */
            r++;
        }
        if (r == p->nr) {
            if (id < 0x800 && (p->ignore[id >> 3] >> (id & 7) & 1)) {
                continue; /* as _handle: traffic this node does not consume, nothing counted */
            }
            return j;
        }
        const p402_rpdo_t *d = &p->r[r];
        p402_ch_t *c = &p->c[d->ch];
        if (f[4] < d->size) {
            p->counts[P402_C_REJECTED]++;
            continue;
        }
        int64_t v[P402_MAX_ENT] = {0};
        int ok = 1;
        for (int e = 0; e < d->n; e++) {
            v[e] = get_le(f + 8, &d->e[e]);
            ok &= v[e] >= d->e[e].lo && v[e] <= d->e[e].hi;
        }
        if (!ok) {
            p->counts[P402_C_REJECTED]++;
            continue;
        }
        if (d->cw_entry >= 0) {
            const int64_t cw = v[d->cw_entry];
            if (!(cw & 0x80) && (cw & 0x0F) != 0x0F) {
                return j; /* leaves operation enabled: the state machine is Python's */
            }
        }
        for (int e = 0; e < d->n; e++) {
            c->slot[d->e[e].slot] = v[e];
            c->written |= 1u << d->e[e].slot;
        }
        p->counts[P402_C_RPDOS]++;
        c->d[P402_D_LAST_RPDO_S] = t_s;
        c->iv[P402_I_ARMED] = 1;
        if (d->cw_entry >= 0 && v[d->cw_entry] != c->iv[P402_I_CW]) {
            c->iv[P402_I_CW] = v[d->cw_entry];
            cw_out[d->ch] = (int)c->iv[P402_I_CW];
            *cw_got |= 1u << d->ch;
        }
    }
    return n;
}
