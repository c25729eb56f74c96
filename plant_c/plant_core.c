/* plant_core.h: the emulator's per-SYNC path in C (step, latch, pack, send). The frames are
 * byte for byte plant_py/node.py's _emit without faults (tests/sim/test_plant_core.py). */
#include "plant_core.h"

#include <errno.h>
#include <math.h>
#include <string.h>
#include <sys/socket.h>
#include <time.h>

#include "actuator.h"
#include "law_batch.h"
#include "proto_bits.h"

#define ENOBUFS_TRIES 20 /* plant_py/transport.py: the queue is full for a moment, 0.1 ms apart */

int plant_core_size(void) {
    return (int)sizeof(plant_core_t);
}

int plant_core_init(plant_core_t *pc, int n, const double *params, double dt,
                    const uint32_t *truth_id, const uint32_t *fb_id, const double *lims) {
    if (n < 1 || n > PLANT_CORE_MAX_CH) {
        return -1;
    }
    memset(pc, 0, sizeof *pc);
    pc->n = n;
    pc->dt = dt;
    pc->refused_ch = -1;
    for (int i = 0; i < n; i++) {
        pch_init(&pc->ch[i], params + (size_t)i * SIM_BATCH_N_PLANT, dt);
        memcpy(pc->base[i], params + (size_t)i * SIM_BATCH_N_PLANT, sizeof pc->base[i]);
        pc->truth_id[i] = truth_id[i];
        pc->fb_id[i] = fb_id[i];
    }
    pc->w_lo = lims[PLANT_LIM_W_LO];
    pc->a_lo = lims[PLANT_LIM_A_LO];
    pc->w_hi = lims[PLANT_LIM_W_HI];
    pc->a_hi = lims[PLANT_LIM_A_HI];
    return 0;
}

void plant_core_set_step_done(plant_core_t *pc, int on) {
    pc->step_done = on != 0;
}

void plant_core_set_params(plant_core_t *pc, int ch, const double *params, double dt) {
    double st[PLANT_CORE_N_STATE];
    plant_core_get_state(pc, ch, st);
    pch_init(&pc->ch[ch], params, dt); /* (clears the state) */
    memcpy(pc->base[ch], params, sizeof pc->base[ch]);
    plant_core_set_state(pc, ch, st);
}

int plant_core_set_load(plant_core_t *pc, const platload_params_t *plat, platload_state_t *state) {
    if (plat != NULL && pc->n != PLATLOAD_N_JACKS) {
        return -1;
    }
    pc->plat = plat;
    pc->plat_state = plat != NULL ? state : NULL;
    return 0;
}

int plant_core_apply_load(plant_core_t *pc) {
    enum { NC = PLATLOAD_N_JACKS };
    if (pc->plat == NULL) {
        return 0;
    }
    double th[NC], acc[NC], dj[NC], dks[NC], dl[NC];
    for (int c = 0; c < NC; c++) {
        th[c] = pc->ch[c].th;
        acc[c] = pc->ch[c].accel;
    }
    platload_step(pc->plat, pc->plat_state, th, acc, dj, dks, dl); /* 1: counted, last loads kept */
    /* model.py: _Channel(eff), its coefficients for dt, the state kept */
    for (int c = 0; c < NC; c++) {
        double jkl[3];
        if (pch_apply_load(&pc->ch[c], pc->base[c], dj[c], dks[c], dl[c], pc->dt, jkl) != 0) {
            pc->refused_ch = c;
            memcpy(pc->refused, jkl, sizeof jkl);
            return PLANT_CORE_ERR_LOAD;
        }
    }
    return 0;
}

int plant_core_load_refused(const plant_core_t *pc, double *jkl) {
    for (int i = 0; i < 3; i++) {
        jkl[i] = pc->refused[i];
    }
    return pc->refused_ch;
}

void plant_core_set_state(plant_core_t *pc, int ch, const double *st) {
    pch_t *c = &pc->ch[ch];
    c->th = st[PLANT_ST_THETA_RAD];
    c->w = st[PLANT_ST_W_RAD_S];
    c->accel = st[PLANT_ST_ACCEL_RAD_S2];
    c->stuck = st[PLANT_ST_STUCK] != 0.0;
    c->at_stop = (int)st[PLANT_ST_AT_STOP];
}

void plant_core_get_state(const plant_core_t *pc, int ch, double *st) {
    const pch_t *c = &pc->ch[ch];
    st[PLANT_ST_THETA_RAD] = c->th;
    st[PLANT_ST_W_RAD_S] = c->w;
    st[PLANT_ST_ACCEL_RAD_S2] = c->accel;
    st[PLANT_ST_STUCK] = c->stuck;
    st[PLANT_ST_AT_STOP] = c->at_stop;
}

/* Python's min(max(x, lo), hi). */
static double clamp(double x, double lo, double hi) {
    const double m = lo > x ? lo : x; /* max(x, lo): x unless lo > x */
    return hi < m ? hi : m;
}

/* Send nf frames with one sendmmsg(2) call (one syscall per cycle instead of one per frame; the
 * kernel queues them in order). A full queue (ENOBUFS) is retried for the rest, 0.1 ms apart, as
 * plant_py/transport.py does per frame; any other error drops that frame. Returns frames sent. */
static int send_frames(int fd, uint8_t *buf, int nf) {
    struct iovec iov[PLANT_CORE_MAX_FRAMES];
    struct mmsghdr msgs[PLANT_CORE_MAX_FRAMES];
    memset(msgs, 0, sizeof msgs);
    for (int j = 0; j < nf; j++) {
        iov[j].iov_base = buf + (size_t)j * PLANT_CORE_FRAME;
        iov[j].iov_len = PLANT_CORE_FRAME;
        msgs[j].msg_hdr.msg_iov = &iov[j];
        msgs[j].msg_hdr.msg_iovlen = 1;
    }
    int next = 0, lost = 0, tries = 0;
    while (next < nf) {
        const int r = sendmmsg(fd, msgs + next, (unsigned)(nf - next), 0);
        if (r > 0) {
            next += r;
            tries = 0;
            continue;
        }
        if (errno == ENOBUFS && ++tries < ENOBUFS_TRIES) {
            const struct timespec wait = {0, 100000};
            nanosleep(&wait, NULL);
            continue;
        }
        next++; /* frame msgs[next] is lost (counted by the caller); go on with the rest */
        lost++;
        tries = 0;
    }
    return nf - lost;
}

int plant_core_send(int fd, uint8_t *buf, int nf) {
    int sent = 0;
    for (int j = 0; j < nf; j += PLANT_CORE_MAX_FRAMES) {
        const int m = nf - j < PLANT_CORE_MAX_FRAMES ? nf - j : PLANT_CORE_MAX_FRAMES;
        sent += send_frames(fd, buf + (size_t)j * PLANT_CORE_FRAME, m);
    }
    return sent;
}

static void frame_header(uint8_t *f, uint32_t id, uint8_t len) {
    memset(f, 0, PLANT_CORE_FRAME);
    memcpy(f, &id, sizeof id); /* struct can_frame: native-order can_id, then len */
    f[4] = len;
}

int plant_core_sync(plant_core_t *pc, int n_steps, double h, const double *volts,
                    const uint8_t *ops, const uint8_t *cmd_missing, int k, int fd, uint8_t *out,
                    int *tx_errors) {
    uint8_t local[PLANT_CORE_MAX_FRAMES * PLANT_CORE_FRAME];
    uint8_t *buf = fd >= 0 ? local : out;
    const int n = pc->n;
    for (int s = 0; s < n_steps; s++) {
        if (plant_core_apply_load(pc) != 0) {
            return PLANT_CORE_ERR_LOAD;
        }
        for (int i = 0; i < n; i++) {
            step_exact(&pc->ch[i], h, volts[i]);
        }
    }
    int nf = 0, any_op = 0;
    unsigned answered = 0;
    for (int i = 0; i < n; i++) {
        if (!ops[i]) {
            continue;
        }
        any_op = 1;
        const pch_t *c = &pc->ch[i];
        struct actuator_truth_node1_t t = {(float)clamp(c->w, pc->w_lo, pc->w_hi),
                                           (float)clamp(c->accel, pc->a_lo, pc->a_hi)};
        uint8_t *f = buf + (size_t)nf++ * PLANT_CORE_FRAME;
        frame_header(f, pc->truth_id[i], ACTUATOR_TRUTH_NODE1_LENGTH);
        actuator_truth_node1_pack(f + 8, &t, 8);
    }
    for (int i = 0; i < n; i++) {
        if (!ops[i]) {
            continue;
        }
        const pch_t *c = &pc->ch[i];
        const int64_t cnt = (int64_t)floor(c->th * c->cpr_2pi);
        unsigned status = 0;
        if (c->at_stop) {
            status |= c->at_stop > 0 ? FB_UPPER_STOP : FB_LOWER_STOP;
        }
        if (c->stuck) {
            status |= FB_STUCK;
        }
        if (cmd_missing[i]) {
            status |= FB_CMD_MISSING;
        }
        struct actuator_feedback_node1_t fb = {(int32_t)(uint32_t)(uint64_t)cnt, (uint16_t)status,
                                               (uint8_t)k};
        uint8_t *f = buf + (size_t)nf++ * PLANT_CORE_FRAME;
        frame_header(f, pc->fb_id[i], ACTUATOR_FEEDBACK_NODE1_LENGTH);
        actuator_feedback_node1_pack(f + 8, &fb, 8);
        answered |= 1u << i;
    }
    if (pc->step_done && any_op) { /* after the last frame of the answer, in the same sendmmsg */
        struct actuator_step_done_t m = {(uint8_t)k, (uint8_t)answered};
        uint8_t *f = buf + (size_t)nf++ * PLANT_CORE_FRAME;
        frame_header(f, ACTUATOR_STEP_DONE_FRAME_ID, ACTUATOR_STEP_DONE_LENGTH);
        actuator_step_done_pack(f + 8, &m, 8);
    }
    if (fd >= 0 && nf > 0) {
        *tx_errors += nf - send_frames(fd, buf, nf);
    }
    return nf;
}

void plant_core_set_cmd_ids(plant_core_t *pc, const uint32_t *cmd_id) {
    for (int i = 0; i < pc->n; i++) {
        pc->cmd_id[i] = cmd_id[i];
    }
}

static int64_t clock_ns(clockid_t id) {
    struct timespec ts;
    clock_gettime(id, &ts);
    return (int64_t)ts.tv_sec * 1000000000 + ts.tv_nsec;
}

/* The SCM_TIMESTAMPNS stamp (CLOCK_REALTIME ns) of a received message, 0 without one. */
static int64_t stamp_ns(struct msghdr *h) {
    for (struct cmsghdr *c = CMSG_FIRSTHDR(h); c != NULL; c = CMSG_NXTHDR(h, c)) {
        if (c->cmsg_level == SOL_SOCKET && c->cmsg_type == SCM_TIMESTAMPNS &&
            c->cmsg_len >= CMSG_LEN(sizeof(struct timespec))) {
            struct timespec ts;
            memcpy(&ts, CMSG_DATA(c), sizeof ts);
            return (int64_t)ts.tv_sec * 1000000000 + ts.tv_nsec;
        }
    }
    return 0;
}

int plant_core_recv(int fd, uint8_t *buf, int *lens, double *stamps, int max) {
    struct iovec iov[PLANT_CORE_RX_BATCH];
    struct mmsghdr msgs[PLANT_CORE_RX_BATCH];
    union { /* aligned for struct cmsghdr */
        struct cmsghdr align;
        uint8_t b[CMSG_SPACE(sizeof(struct timespec))];
    } anc[PLANT_CORE_RX_BATCH];
    if (max > PLANT_CORE_RX_BATCH) {
        max = PLANT_CORE_RX_BATCH;
    }
    memset(msgs, 0, sizeof msgs);
    for (int j = 0; j < max; j++) {
        iov[j].iov_base = buf + (size_t)j * PLANT_CORE_FRAME;
        iov[j].iov_len = PLANT_CORE_FRAME;
        msgs[j].msg_hdr.msg_iov = &iov[j];
        msgs[j].msg_hdr.msg_iovlen = 1;
        if (stamps != NULL) {
            msgs[j].msg_hdr.msg_control = anc[j].b;
            msgs[j].msg_hdr.msg_controllen = sizeof anc[j].b;
        }
    }
    const int r = recvmmsg(fd, msgs, (unsigned)max, MSG_DONTWAIT, NULL);
    if (r < 0) {
        return errno == EAGAIN || errno == EWOULDBLOCK || errno == EINTR ? 0 : -errno;
    }
    /* CLOCK_REALTIME - CLOCK_MONOTONIC, once per read (plant_py/latch.py realtime_offset_ns) */
    const int64_t offset_ns =
        stamps != NULL && r > 0 ? clock_ns(CLOCK_REALTIME) - clock_ns(CLOCK_MONOTONIC) : 0;
    for (int j = 0; j < r; j++) {
        lens[j] = (int)msgs[j].msg_len;
        if (stamps != NULL) {
            const int64_t s = stamp_ns(&msgs[j].msg_hdr);
            stamps[j] = s > 0 ? (double)(s - offset_ns) / 1e9 : 0.0;
        }
    }
    return r;
}

int plant_core_commands(const plant_core_t *pc, const uint8_t *buf, const int *lens, int from,
                        int n, int counter, unsigned op_mask, double volt_scale, double *pending,
                        unsigned *got, int *counts) {
    for (int j = from; j < n; j++) {
        const uint8_t *f = buf + (size_t)j * PLANT_CORE_FRAME;
        uint32_t id;
        memcpy(&id, f, sizeof id);
        if (lens[j] != PLANT_CORE_FRAME || f[4] > 8) {
            return j;
        }
        int i = 0;
        while (i < pc->n && pc->cmd_id[i] != id) { /* id has no flag bits: a classic frame */
            i++;
        }
        if (i == pc->n) {
            return j;
        }
        if (f[4] != ACTUATOR_COMMAND_NODE1_LENGTH) {
            counts[PC_MALFORMED]++;
            continue;
        }
        struct actuator_command_node1_t c;
        actuator_command_node1_unpack(&c, f + 8, ACTUATOR_COMMAND_NODE1_LENGTH);
        if (!(op_mask >> i & 1u)) {
            counts[PC_NOT_OPERATIONAL]++;
            continue;
        }
        if ((int)c.cmd_sync_counter != counter) {
            counts[PC_STALE]++;
            continue;
        }
        counts[PC_COMMANDS]++;
        pending[i] = (c.cmd_flags & CMD_SHUTDOWN) ? 0.0 : (double)c.cmd_voltage * volt_scale;
        *got |= 1u << i;
    }
    return n;
}
