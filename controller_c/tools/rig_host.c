/*
 * rig_host: the harness's real-time half. Plays the velocity references on SYNC and records
 * every frame on the bus to a raw .canlog, until SIGINT/SIGTERM.
 *
 *   rig_host --interface IF --canlog OUT.canlog --refs REFS.bin [--nodes 1,2,3,4]
 *            [--progress-every N]
 *
 * Why C: in the emulated VM of SPEC §7 Python runs ~40x slower than natively and every frame
 * it touches costs ~100 us; the Python harness (rig/harness.py) orchestrates, this process does
 * the per-frame work, as the controller does. REFS.bin is written by rig/harness.py:
 * "RIGREFS1", u32 rows, u32 channels, then rows x channels int32 raw reference values
 * (REF_Velocity LSBs, scaled by the DBC on the Python side). Reference(k) carries row k-1;
 * after the last row it carries 0.
 *
 * Two sockets: one receives SYNC only and is the only one the process sleeps on, so it wakes
 * once per cycle (a wake-up per frame costs more than the frame in the emulated VM); the other
 * receives every frame, the references included (frames reach the sender's other sockets), and
 * is drained after each SYNC, so the log is the true bus order. Each record is 24 bytes: int64
 * receive time (ns, CLOCK_REALTIME, from the kernel) and the struct can_frame as read. Prints READY
 * once bound, "cycle K" every N SYNCs, and one JSON line of statistics on exit.
 */
#include <errno.h>
#include <fcntl.h>
#include <inttypes.h>
#include <linux/can.h>
#include <linux/can/raw.h>
#include <net/if.h>
#include <poll.h>
#include <signal.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/ioctl.h>
#include <sys/socket.h>
#include <time.h>
#include <unistd.h>

#include "actuator.h"

#define MAX_NODES 4
#define BATCH 64

static volatile sig_atomic_t g_stop = 0;

static void on_signal(int sig) {
    (void)sig;
    g_stop = 1;
}

typedef struct {
    uint32_t rows, channels;
    int32_t *raw; /* rows x channels */
} refs_t;

static int load_refs(const char *path, refs_t *r) {
    FILE *f = fopen(path, "rb");
    if (!f) {
        fprintf(stderr, "rig_host: %s: %s\n", path, strerror(errno));
        return -1;
    }
    char magic[8];
    uint32_t hdr[2];
    if (fread(magic, 1, 8, f) != 8 || memcmp(magic, "RIGREFS1", 8) != 0 ||
        fread(hdr, sizeof hdr[0], 2, f) != 2 || hdr[1] == 0 || hdr[1] > MAX_NODES) {
        fprintf(stderr, "rig_host: %s: not a reference file (RIGREFS1, 1..4 channels)\n", path);
        fclose(f);
        return -1;
    }
    r->rows = hdr[0];
    r->channels = hdr[1];
    size_t n = (size_t)r->rows * r->channels;
    r->raw = calloc(n ? n : 1, sizeof *r->raw);
    if (!r->raw || fread(r->raw, sizeof *r->raw, n, f) != n) {
        fprintf(stderr, "rig_host: %s: truncated reference table\n", path);
        fclose(f);
        return -1;
    }
    fclose(f);
    return 0;
}

static int parse_nodes(const char *s, int nodes[MAX_NODES]) {
    int n = 0;
    while (*s && n < MAX_NODES) {
        char *end;
        long v = strtol(s, &end, 10);
        if (end == s || v < 1 || v > 127)
            return -1;
        nodes[n++] = (int)v;
        s = (*end == ',') ? end + 1 : end;
        if (*end && *end != ',')
            return -1;
    }
    return *s ? -1 : n;
}

static void usage(FILE *to) {
    fprintf(to, "usage: rig_host --interface IF --canlog OUT.canlog --refs REFS.bin "
                "[--nodes 1,2,3,4] [--progress-every N]\n");
}

int main(int argc, char **argv) {
    const char *iface = NULL, *canlog = NULL, *refs_path = NULL;
    int nodes[MAX_NODES] = {1, 2, 3, 4}, n_nodes = 4;
    long progress_every = 25;
    for (int i = 1; i < argc; i++) {
        const char *a = argv[i];
        const char *v = (i + 1 < argc) ? argv[i + 1] : NULL;
        if (!strcmp(a, "--help") || !strcmp(a, "-h")) {
            usage(stdout);
            return 0;
        } else if (!v) {
            usage(stderr);
            return 2;
        } else if (!strcmp(a, "--interface")) {
            iface = v;
        } else if (!strcmp(a, "--canlog")) {
            canlog = v;
        } else if (!strcmp(a, "--refs")) {
            refs_path = v;
        } else if (!strcmp(a, "--nodes")) {
            n_nodes = parse_nodes(v, nodes);
            if (n_nodes < 1) {
                fprintf(stderr, "rig_host: --nodes: 1..4 node IDs in 1..127 expected\n");
                return 2;
            }
        } else if (!strcmp(a, "--progress-every")) {
            progress_every = strtol(v, NULL, 10);
            if (progress_every < 1) {
                fprintf(stderr, "rig_host: --progress-every: must be >= 1\n");
                return 2;
            }
        } else {
            usage(stderr);
            return 2;
        }
        i++;
    }
    if (!iface || !canlog || !refs_path) {
        usage(stderr);
        return 2;
    }
    refs_t refs;
    if (load_refs(refs_path, &refs) < 0)
        return 2;
    if ((int)refs.channels != n_nodes) {
        fprintf(stderr, "rig_host: %s has %u channels, --nodes names %d\n", refs_path,
                refs.channels, n_nodes);
        return 2;
    }

    int s = socket(PF_CAN, SOCK_RAW, CAN_RAW);  /* records everything */
    int sy = socket(PF_CAN, SOCK_RAW, CAN_RAW); /* SYNC only: wakes us, sends references */
    if (s < 0 || sy < 0) {
        fprintf(stderr, "%s: cannot open CAN socket: %s; see README\n", iface, strerror(errno));
        return 1;
    }
    unsigned ifindex = if_nametoindex(iface);
    if (ifindex == 0) {
        fprintf(stderr, "%s: no such device; see README\n", iface);
        return 1;
    }
    int one = 1, big = 64 << 20;
    /* Deep buffer: frames wait here between SYNCs or if we are descheduled; root may exceed
     * rmem_max. */
    if (setsockopt(s, SOL_SOCKET, SO_RCVBUFFORCE, &big, sizeof big) < 0 &&
        setsockopt(s, SOL_SOCKET, SO_RCVBUF, &big, sizeof big) < 0)
        perror("setsockopt SO_RCVBUF");
    if (setsockopt(s, SOL_SOCKET, SO_TIMESTAMPNS, &one, sizeof one) < 0 ||
        setsockopt(s, SOL_SOCKET, SO_RXQ_OVFL, &one, sizeof one) < 0) {
        perror("setsockopt");
        return 1;
    }
    struct can_filter sync_only = {.can_id = ACTUATOR_SYNC_FRAME_ID,
                                   .can_mask = CAN_SFF_MASK | CAN_EFF_FLAG | CAN_RTR_FLAG};
    if (setsockopt(sy, SOL_CAN_RAW, CAN_RAW_FILTER, &sync_only, sizeof sync_only) < 0) {
        perror("setsockopt CAN_RAW_FILTER");
        return 1;
    }
    struct sockaddr_can addr = {.can_family = AF_CAN, .can_ifindex = (int)ifindex};
    if (bind(s, (struct sockaddr *)&addr, sizeof addr) < 0 ||
        bind(sy, (struct sockaddr *)&addr, sizeof addr) < 0) {
        perror("bind");
        return 1;
    }
    FILE *out = fopen(canlog, "wb");
    if (!out) {
        fprintf(stderr, "rig_host: %s: %s\n", canlog, strerror(errno));
        return 1;
    }
    static char outbuf[1 << 20];
    setvbuf(out, outbuf, _IOFBF, sizeof outbuf);

    struct sigaction sa = {.sa_handler = on_signal};
    sigemptyset(&sa.sa_mask);
    sigaction(SIGINT, &sa, NULL);
    sigaction(SIGTERM, &sa, NULL);
    signal(SIGPIPE, SIG_IGN);

    uint32_t ref_ids[MAX_NODES];
    for (int c = 0; c < n_nodes; c++)
        ref_ids[c] = ACTUATOR_REFERENCE_CH1_FRAME_ID - 1u + (uint32_t)nodes[c];

    struct can_frame frames[BATCH];
    struct iovec iov[BATCH];
    struct mmsghdr msgs[BATCH];
    char ctrl[BATCH][CMSG_SPACE(sizeof(struct timespec)) + CMSG_SPACE(sizeof(uint32_t))];
    uint64_t n_frames = 0, n_syncs = 0, n_refs = 0, bad_reads = 0, tx_errors = 0;
    uint32_t dropped = 0;
    time_t last_flush = time(NULL);

    printf("READY\n");
    fflush(stdout);
    for (;;) {
        struct pollfd pfd = {.fd = sy, .events = POLLIN};
        int pr = poll(&pfd, 1, g_stop ? 0 : 200);
        if (pr < 0 && errno != EINTR) {
            perror("poll");
            break;
        }
        /* SYNC(k): Reference(k) for every channel, at once (lock-step critical path). */
        struct can_frame f;
        ssize_t got;
        while ((got = recv(sy, &f, sizeof f, MSG_DONTWAIT)) >= 0) {
            if (got != (ssize_t)sizeof f || f.can_dlc != ACTUATOR_SYNC_LENGTH)
                continue; /* short read or a SYNC of the wrong length: the controller counts it */
            n_syncs++;
            const int32_t *row =
                (n_syncs <= refs.rows) ? &refs.raw[(n_syncs - 1) * refs.channels] : NULL;
            for (int c = 0; c < n_nodes; c++) {
                struct actuator_reference_ch1_t m = {.ref_velocity = row ? row[c] : 0,
                                                     .ref_sync_counter = f.data[0]};
                struct can_frame r = {.can_id = ref_ids[c]};
                int len = actuator_reference_ch1_pack(r.data, &m, sizeof r.data);
                if (len < 0) {
                    tx_errors++;
                    continue;
                }
                r.can_dlc = (uint8_t)len;
                if (write(sy, &r, sizeof r) != (ssize_t)sizeof r)
                    tx_errors++; /* ENOBUFS etc.: the controller counts the missing reference */
                else
                    n_refs++;
            }
            if (n_syncs % (uint64_t)progress_every == 0) {
                printf("cycle %" PRIu64 "\n", n_syncs);
                fflush(stdout);
            }
        }
        if (errno != EAGAIN && errno != EWOULDBLOCK && errno != EINTR) {
            perror("recv");
            break;
        }
        /* Everything queued on the recording socket goes to the log, in bus order. */
        int n;
        do {
            for (int i = 0; i < BATCH; i++) {
                iov[i] = (struct iovec){.iov_base = &frames[i], .iov_len = sizeof frames[i]};
                msgs[i].msg_hdr = (struct msghdr){.msg_iov = &iov[i],
                                                  .msg_iovlen = 1,
                                                  .msg_control = ctrl[i],
                                                  .msg_controllen = sizeof ctrl[i]};
            }
            n = recvmmsg(s, msgs, BATCH, MSG_DONTWAIT, NULL);
            for (int i = 0; i < n; i++) {
                if (msgs[i].msg_len != sizeof(struct can_frame)) {
                    bad_reads++; /* CAN FD or short read: not a classic frame */
                    continue;
                }
                int64_t t_ns = 0;
                for (struct cmsghdr *cm = CMSG_FIRSTHDR(&msgs[i].msg_hdr); cm;
                     cm = CMSG_NXTHDR(&msgs[i].msg_hdr, cm)) {
                    if (cm->cmsg_level == SOL_SOCKET && cm->cmsg_type == SO_TIMESTAMPNS) {
                        struct timespec ts;
                        memcpy(&ts, CMSG_DATA(cm), sizeof ts);
                        t_ns = (int64_t)ts.tv_sec * 1000000000 + ts.tv_nsec;
                    } else if (cm->cmsg_level == SOL_SOCKET && cm->cmsg_type == SO_RXQ_OVFL) {
                        memcpy(&dropped, CMSG_DATA(cm), sizeof dropped);
                    }
                }
                fwrite(&t_ns, sizeof t_ns, 1, out);
                fwrite(&frames[i], sizeof frames[i], 1, out);
                n_frames++;
            }
        } while (n == BATCH);
        if (n < 0 && errno != EAGAIN && errno != EWOULDBLOCK && errno != EINTR) {
            perror("recvmmsg");
            break;
        }
        time_t now = time(NULL);
        if (now != last_flush) {
            fflush(out);
            last_flush = now;
        }
        if (g_stop && pr == 0)
            break; /* stopped, and nothing was left on either socket */
    }
    fflush(out);
    int rc = ferror(out) ? 1 : 0;
    fclose(out);
    close(s);
    close(sy);
    printf("{\"frames\":%" PRIu64 ",\"syncs\":%" PRIu64 ",\"refs_sent\":%" PRIu64
           ",\"tx_errors\":%" PRIu64 ",\"bad_reads\":%" PRIu64 ",\"dropped\":%u}\n",
           n_frames, n_syncs, n_refs, tx_errors, bad_reads, dropped);
    fflush(stdout);
    free(refs.raw);
    return rc;
}
