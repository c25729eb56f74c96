/* plant_loop.h: the emulator's receive / SYNC loop in C. The pure part is plant_loop_on_sync and
 * plant_loop_frame (state, frame and time in; state and frames to send out); plant_loop_run is the
 * only I/O (ppoll, recvmmsg, sendmmsg, CLOCK_MONOTONIC). tests/sim/test_plant_core.py compares it
 * frame for frame and statistic for statistic with the Python path; tests/test_plant_loop.c
 * checks the pure part. */
#include "plant_loop.h"

#include <errno.h>
#include <math.h>
#include <poll.h>
#include <stddef.h>
#include <string.h>
#include <time.h>

#include "proto_bits.h"

/* time.monotonic() as CPython computes it: nanoseconds as a double, divided by 1e9. */
static double monotonic_s(void) {
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (double)((int64_t)ts.tv_sec * 1000000000 + ts.tv_nsec) / 1e9;
}

/* plant_py/node.py _zoh_switch: from SYNC(k) on, each channel applies the command for cycle k-1. */
static void zoh_switch(plant_loop_t *st, int n, int k, int prev) {
    const int want = k <= 1 ? (int)SYNC_COUNTER_MAX : k - 1;
    for (int i = 0; i < n; i++) {
        if (!st->op[i]) {
            st->has_pending[i] = 0;
            st->cmd_missing[i] = 0;
            continue;
        }
        if (st->has_pending[i] && prev == want) {
            st->applied_v[i] = st->pending_v[i];
            st->cmd_missing[i] = 0;
        } else if (prev >= 0) {
            st->missing[i]++; /* hold the last voltage */
            st->cmd_missing[i] = 1;
        }
        st->has_pending[i] = 0;
    }
}

/* SYNC(k)'s steps (plant_py/core.py CCore.on_sync): -1 for a duplicate, else the number of steps
 * and their length into *n_steps and *h. */
static int sync_steps(const plant_loop_t *st, int k, double now, int *n_steps, double *h) {
    const int prev = st->counter;
    *n_steps = 0;
    *h = st->dt;
    if (prev < 0) {
        return 0;
    }
    if (k == prev) {
        return -1;
    }
    const int m = (int)SYNC_COUNTER_MAX;
    const int gap = ((k - prev - 1) % m + m) % m + 1; /* Python's (k - prev - 1) % m + 1 */
    if (st->lockstep) {
        *n_steps = gap; /* dt per SYNC, one plant step each */
    } else {
        const double d = now - st->t_last_sync;
        *h = d > 0.0 ? d : 0.0; /* max(0.0, d) */
        *n_steps = *h > 0.0 ? 1 : 0;
    }
    return gap;
}

int plant_loop_sync_instant(const plant_loop_t *st, double stamp, double now, double *instant) {
    *instant = now;
    if (!(isfinite(stamp) && stamp > 0.0)) {
        return PL_LATCH_ABSENT;
    }
    if (stamp > now || now - stamp > st->latch_max_age) {
        return PL_LATCH_OUT_OF_RANGE;
    }
    if (st->counter >= 0 && stamp <= st->t_last_sync) {
        return PL_LATCH_NON_MONOTONIC;
    }
    *instant = stamp;
    return PL_LATCH_STAMPED;
}

int plant_loop_python_needed(const plant_loop_t *st, int k, double now) {
    int n_steps;
    double h;
    if (sync_steps(st, k, now, &n_steps, &h) < 0) {
        return 0;
    }
    double t = st->t_plant;
    if (st->py_event && n_steps == 0 && st->py_event_t <= t + st->time_tol) {
        return 1; /* no step: Python applies what is due now (the first SYNC; h == 0 in real time)
                   */
    }
    for (int s = 0; s < n_steps; s++) {
        t += h; /* as Plant.step adds it */
        if (st->py_event && st->py_event_t <= t + st->time_tol) {
            return 1;
        }
    }
    for (int w = 0; w < st->py_n && w < PLANT_LOOP_MAX_WIN; w++) {
        if (st->py_lo[w] <= t && t < st->py_hi[w]) {
            return 1;
        }
    }
    return 0;
}

int plant_loop_on_sync(plant_core_t *pc, plant_loop_t *st, int k, double now, uint8_t *out) {
    const int prev = st->counter;
    int n_steps;
    double h;
    const int gap = sync_steps(st, k, now, &n_steps, &h);
    if (gap < 0) {
        st->sync_duplicates++;
        return 0;
    }
    if (gap > 0) {
        st->sync_gaps += gap - 1;
    }
    st->counter = k;
    st->t_last_sync = now;
    st->syncs++;
    int unused = 0;
    const int nf = plant_core_sync(pc, n_steps, h, st->applied_v, st->op, st->cmd_missing, k, -1,
                                   out, &unused);
    if (nf < 0) {
        return nf; /* the load term refused a step: plant_loop_run ends with PL_LOAD_REFUSED */
    }
    for (int s = 0; s < n_steps; s++) {
        st->t_plant += h; /* as Plant.step adds it, step by step */
    }
    for (int i = 0; i < pc->n && i < PLANT_CORE_MAX_CH; i++) {
        st->op_synced[i] |= st->op[i] != 0; /* Python's path would have ended a freeze here */
    }
    zoh_switch(st, pc->n, k, prev);
    return nf;
}

int plant_loop_frame(plant_core_t *pc, plant_loop_t *st, const uint8_t *f, int len, double now,
                     uint8_t *out, int *nf) {
    *nf = 0;
    if (len != PLANT_CORE_FRAME || f[4] > 8) {
        return 0;
    }
    uint32_t id;
    memcpy(&id, f, sizeof id);
    if (id == st->sync_id) { /* a classic data frame (no flag bits) with the SYNC's ID */
        if (!st->loaded || f[4] != 1 || f[8] < 1 || f[8] > SYNC_COUNTER_MAX ||
            plant_loop_python_needed(st, f[8], now)) {
            return 0; /* the first SYNC, one without counter, a malformed one, a fault's or an
                       * event's: Python's */
        }
        *nf = plant_loop_on_sync(pc, st, f[8], now, out);
        return 1;
    }
    unsigned op_mask = 0, got = 0;
    for (int i = 0; i < pc->n; i++) {
        op_mask |= (unsigned)(st->op[i] != 0) << i;
    }
    int lens = len, counts[PC_N_COUNTS] = {0};
    double pending[PLANT_CORE_MAX_CH];
    if (plant_core_commands(pc, f, &lens, 0, 1, st->counter, op_mask, st->volt_scale, pending, &got,
                            counts) == 0) {
        if (id < PLANT_LOOP_IDS && st->id_action[id] != PL_ID_PYTHON) { /* a classic data frame */
            st->unknown_ids += st->id_action[id] == PL_ID_UNKNOWN;
            st->unknown_node_commands += st->id_action[id] == PL_ID_OTHER_NODE_COMMAND;
            return 1; /* counted (or not consumed) as _handle would: nothing else happens */
        }
        return 0; /* not one of this node's commands, nor a frame C counts: Python's */
    }
    for (int c = 0; c < PC_N_COUNTS; c++) {
        st->counts[c] += counts[c];
    }
    const int n = pc->n < PLANT_CORE_MAX_CH ? pc->n : PLANT_CORE_MAX_CH;
    for (int i = 0; i < n; i++) {
        if (got >> i & 1u) {
            st->pending_v[i] = pending[i];
            st->has_pending[i] = 1;
        }
    }
    return 1;
}

#define GO_ON 100 /* wait_io: read fd */

/* Wait for fd or extra_fd up to left seconds: PL_EXTRA, PL_SIGNAL, -errno, or GO_ON. */
static int wait_io(int fd, int extra_fd, double left) {
    struct pollfd p[2] = {{fd, POLLIN, 0}, {extra_fd, POLLIN, 0}};
    const nfds_t n = extra_fd >= 0 ? 2 : 1;
    const time_t sec = (time_t)left;
    const struct timespec ts = {sec, (long)((left - (double)sec) * 1e9)};
    const int r = ppoll(p, n, &ts, NULL);
    if (r < 0) {
        return errno == EINTR ? PL_SIGNAL : -errno;
    }
    if (n == 2 && p[1].revents) {
        return PL_EXTRA;
    }
    if (p[0].revents & POLLNVAL) {
        return -EBADF;
    }
    if ((p[0].revents & POLLHUP) && !(p[0].revents & (POLLIN | POLLERR))) {
        return -EPIPE; /* the other end is gone (a socketpair); a CAN socket never hangs up */
    }
    return GO_ON;
}

int plant_loop_run(plant_core_t *pc, plant_loop_t *st, int fd, int extra_fd, double timeout_s,
                   uint8_t *rx, int *lens, double *stamps) {
    const double t_end = monotonic_s() + (timeout_s > 0.0 ? timeout_s : 0.0);
    uint8_t out[PLANT_CORE_MAX_FRAMES * PLANT_CORE_FRAME];
    int read_any = 0;
    for (;;) {
        while (st->rx_pos < st->rx_n) {
            const int j = st->rx_pos++;
            const uint8_t *f = rx + (size_t)j * PLANT_CORE_FRAME;
            uint32_t id;
            memcpy(&id, f, sizeof id);
            const int is_sync = id == st->sync_id;
            double now = st->use_fixed_now ? st->now_fixed : is_sync ? monotonic_s() : 0.0;
            int verdict = -1;
            if (is_sync && st->latch) {
                verdict = plant_loop_sync_instant(st, stamps != NULL ? stamps[j] : 0.0, now, &now);
            }
            int nf = 0;
            if (!plant_loop_frame(pc, st, f, lens[j], now, out, &nf)) {
                st->hand = j;
                return PL_FRAME;
            }
            if (nf < 0) {
                return PL_LOAD_REFUSED; /* plant_py/cloop.py raises the PlantError */
            }
            if (verdict >= 0) {
                st->latch_counts[verdict]++; /* a SYNC C handled (Python counts the ones it gets) */
            }
            if (nf > 0) {
                const int sent = plant_core_send(fd, out, nf);
                st->frames_sent += sent;
                st->tx_errors += nf - sent;
            }
        }
        st->rx_pos = st->rx_n = 0;
        if (read_any && !st->idle_return && monotonic_s() >= t_end) {
            /* a busy bus does not hold off the caller's deadline, nor the extra descriptor */
            struct pollfd x = {extra_fd, POLLIN, 0};
            return extra_fd >= 0 && poll(&x, 1, 0) > 0 && x.revents ? PL_EXTRA : PL_TIMEOUT;
        }
        const int n = plant_core_recv(fd, rx, lens, stamps, PLANT_CORE_RX_BATCH);
        if (n < 0) {
            return n;
        }
        if (n > 0) {
            st->rx_n = n;
            st->frames_received += n;
            st->last_rx = st->use_fixed_now ? st->now_fixed : monotonic_s();
            read_any = 1;
            continue;
        }
        if (st->idle_return && read_any) {
            return PL_TIMEOUT; /* PlantNode.poll: every queued frame handled */
        }
        const double left = t_end - monotonic_s();
        if (left <= 0.0) {
            return PL_TIMEOUT;
        }
        const int w = wait_io(fd, extra_fd, left);
        if (w != GO_ON) {
            return w;
        }
    }
}
