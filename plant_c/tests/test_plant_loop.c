/* plant_loop.c on its own: the SYNC counter / gap / duplicate logic, the zero-order hold, the
 * command checks and the hand-back rules (pure part), then plant_loop_run over a socketpair (the
 * frames against the Python path: tests/sim/test_plant_core.py). */
#include <errno.h>
#include <signal.h>
#include <stddef.h>
#include <stdint.h>
#include <string.h>
#include <sys/socket.h>
#include <sys/time.h>
#include <time.h>
#include <unistd.h>

#include "check.h"
#include "law_batch.h"
#include "plant_loop.h"
#include "proto_bits.h"

#define SYNC_ID 0x80u
static plant_core_t PC;
static plant_loop_t ST;
static uint8_t OUT[PLANT_CORE_MAX_FRAMES * PLANT_CORE_FRAME];

static void frame(uint8_t *f, uint32_t id, uint8_t len, const uint8_t *data) {
    memset(f, 0, PLANT_CORE_FRAME);
    memcpy(f, &id, sizeof id);
    f[4] = len;
    if (len > 0) {
        memcpy(f + 8, data, len);
    }
}

static void setup(void) {
    const double par[2 * SIM_BATCH_N_PLANT] = {4e-3, 2.5e-2, 0.15, 1e-3, 0, 0, 0, 600, 100, 5, 0,
                                               4e-3, 2.5e-2, 0.15, 1e-3, 0, 0, 0, 600, 100, 5, 0};
    const uint32_t truth[2] = {0x401, 0x402}, fb[2] = {0x181, 0x182}, cmd[2] = {0x201, 0x202};
    const double lims[4] = {-100, -1000, 100, 1000};
    CHECK(plant_core_init(&PC, 2, par, 0.02, truth, fb, lims) == 0);
    plant_core_set_cmd_ids(&PC, cmd);
    memset(&ST, 0, sizeof ST);
    ST.counter = -1;
    ST.dt = 0.02;
    ST.time_tol = 1e-9; /* plant_py/config.py TIME_TOL_S, as plant_py/cloop.py sets it */
    ST.volt_scale = 0.001;
    ST.lockstep = 1;
    ST.loaded = 1;
    ST.sync_id = SYNC_ID;
    ST.op[0] = ST.op[1] = 1;
}

static int sync_frame(int k, double now) {
    uint8_t f[PLANT_CORE_FRAME];
    const uint8_t c = (uint8_t)k;
    frame(f, SYNC_ID, 1, &c);
    int nf = -1;
    CHECK(plant_loop_frame(&PC, &ST, f, PLANT_CORE_FRAME, now, OUT, &nf) == 1);
    return nf;
}

/* Command_Node<n>: CMD_Voltage int32 (mV, little-endian), counter, flags (6 bytes, the DBC). */
static void command(uint32_t id, int32_t raw, uint8_t counter, uint8_t flags) {
    uint8_t f[PLANT_CORE_FRAME], d[6];
    const uint32_t u = (uint32_t)raw;
    for (int b = 0; b < 4; b++) {
        d[b] = (uint8_t)(u >> (8 * b));
    }
    d[4] = counter;
    d[5] = flags;
    frame(f, id, 6, d);
    int nf = -1;
    CHECK(plant_loop_frame(&PC, &ST, f, PLANT_CORE_FRAME, 0.0, OUT, &nf) == 1);
    CHECK(nf == 0);
}

static void test_hand_back(void) {
    setup();
    uint8_t f[PLANT_CORE_FRAME];
    int nf = 0;
    const uint8_t nmt[2] = {NMT_START, 0}, zero = 0, big = 241, two[2] = {1, 2};
    frame(f, 0x000, 2, nmt);
    CHECK(plant_loop_frame(&PC, &ST, f, PLANT_CORE_FRAME, 0, OUT, &nf) == 0); /* NMT */
    frame(f, SYNC_ID, 0, NULL);
    CHECK(plant_loop_frame(&PC, &ST, f, PLANT_CORE_FRAME, 0, OUT, &nf) == 0); /* no counter */
    frame(f, SYNC_ID, 1, &zero);
    CHECK(plant_loop_frame(&PC, &ST, f, PLANT_CORE_FRAME, 0, OUT, &nf) == 0); /* counter 0 */
    frame(f, SYNC_ID, 1, &big);
    CHECK(plant_loop_frame(&PC, &ST, f, PLANT_CORE_FRAME, 0, OUT, &nf) == 0); /* counter 241 */
    frame(f, SYNC_ID, 2, two);
    CHECK(plant_loop_frame(&PC, &ST, f, PLANT_CORE_FRAME, 0, OUT, &nf) == 0); /* 2 bytes */
    frame(f, SYNC_ID | 0x40000000u, 1, two);
    CHECK(plant_loop_frame(&PC, &ST, f, PLANT_CORE_FRAME, 0, OUT, &nf) == 0); /* RTR */
    frame(f, SYNC_ID, 1, two);
    CHECK(plant_loop_frame(&PC, &ST, f, 8, 0, OUT, &nf) == 0); /* short datagram */
    const uint8_t sdo[8] = {0x40, 0x00, 0x10, 0, 0, 0, 0, 0};
    frame(f, 0x603, 8, sdo);
    CHECK(plant_loop_frame(&PC, &ST, f, PLANT_CORE_FRAME, 0, OUT, &nf) == 0); /* SDO */
    ST.loaded = 0;
    frame(f, SYNC_ID, 1, two);
    CHECK(plant_loop_frame(&PC, &ST, f, PLANT_CORE_FRAME, 0, OUT, &nf) == 0); /* first SYNC */
    CHECK(ST.syncs == 0 && ST.counter == -1);
}

/* Frames the id_action table gives C are counted (or let pass) in C; the rest stay Python's. */
static void test_id_actions(void) {
    setup();
    uint8_t f[PLANT_CORE_FRAME];
    int nf = 0;
    const uint8_t b[8] = {1, 2, 3, 4, 5, 6, 7, 8};
    frame(f, 0x001, 8, b);
    CHECK(plant_loop_frame(&PC, &ST, f, PLANT_CORE_FRAME, 0, OUT, &nf) == 0); /* table empty */
    ST.id_action[0x001] = PL_ID_UNKNOWN;
    ST.id_action[0x203] = PL_ID_OTHER_NODE_COMMAND;
    ST.id_action[0x681] = PL_ID_NOT_CONSUMED;
    CHECK(plant_loop_frame(&PC, &ST, f, PLANT_CORE_FRAME, 0, OUT, &nf) == 1 && nf == 0);
    CHECK(plant_loop_frame(&PC, &ST, f, PLANT_CORE_FRAME, 0, OUT, &nf) == 1);
    frame(f, 0x203, 6, b);
    CHECK(plant_loop_frame(&PC, &ST, f, PLANT_CORE_FRAME, 0, OUT, &nf) == 1);
    frame(f, 0x681, 5, b);
    CHECK(plant_loop_frame(&PC, &ST, f, PLANT_CORE_FRAME, 0, OUT, &nf) == 1);
    CHECK(ST.unknown_ids == 2 && ST.unknown_node_commands == 1);
    frame(f, 0x001 | 0x80000000u, 8, b); /* extended (EFF): not in the table, Python's */
    CHECK(plant_loop_frame(&PC, &ST, f, PLANT_CORE_FRAME, 0, OUT, &nf) == 0);
    frame(f, 0x001 | 0x40000000u, 0, NULL); /* remote (RTR): Python's */
    CHECK(plant_loop_frame(&PC, &ST, f, PLANT_CORE_FRAME, 0, OUT, &nf) == 0);
    frame(f, 0x001, 8, b);
    CHECK(plant_loop_frame(&PC, &ST, f, 8, 0, OUT, &nf) == 0); /* a short datagram: Python's */
    f[4] = 9; /* a DLC past 8 on a counted ID: Python's (it counts it malformed), not C's */
    CHECK(plant_loop_frame(&PC, &ST, f, PLANT_CORE_FRAME, 0, OUT, &nf) == 0);
    f[4] = 15;
    CHECK(plant_loop_frame(&PC, &ST, f, PLANT_CORE_FRAME, 0, OUT, &nf) == 0);
    CHECK(ST.unknown_ids == 2 && ST.counts[0] == 0 && ST.has_pending[0] == 0);
}

static void test_sync_logic(void) {
    setup();
    CHECK(sync_frame(1, 10.0) == 4); /* Truth + Feedback of two nodes, no step */
    CHECK(ST.counter == 1 && ST.syncs == 1 && ST.missing[0] == 0 && ST.t_plant == 0.0);
    command(0x201, 2500, 1, 0); /* 2.5 V for cycle 1 */
    CHECK(ST.has_pending[0] && ST.pending_v[0] == 2500 * 0.001 && ST.counts[PC_COMMANDS] == 1);
    CHECK(sync_frame(2, 10.02) == 4);
    CHECK(ST.applied_v[0] == 2.5 && !ST.cmd_missing[0] && !ST.has_pending[0]);
    CHECK(ST.missing[1] == 1 && ST.cmd_missing[1] && ST.applied_v[1] == 0.0);
    CHECK(ST.t_plant == 0.02);
    /* Feedback of node 2 at SYNC 3 carries FB_CMD_MISSING: frames 2, 3 are Feedback 1, 2 */
    command(0x202, -1000, 2, 0);
    command(0x201, 0, 1, 0); /* late: its SYNC is past */
    CHECK(ST.counts[PC_STALE] == 1);
    CHECK(sync_frame(3, 10.04) == 4);
    CHECK(OUT[3 * PLANT_CORE_FRAME + 8 + 4] & FB_CMD_MISSING);
    CHECK(!(OUT[2 * PLANT_CORE_FRAME + 8 + 4] & FB_CMD_MISSING));
    CHECK(ST.applied_v[1] == -1.0 && ST.missing[0] == 1); /* channel 1 got nothing for cycle 2 */
    CHECK(sync_frame(3, 10.06) == 0 && ST.sync_duplicates == 1 && ST.syncs == 3);
    CHECK(sync_frame(6, 10.1) == 4 && ST.sync_gaps == 2); /* 4 and 5 lost: three steps */
    CHECK_NEAR(ST.t_plant, 0.02 * 6 - 0.02, 1e-12);
    CHECK(sync_frame(2, 10.12) == 4 && ST.sync_gaps == 2 + 235); /* wrap: 7..240, 1 lost */
    command(0x202, 100, 2, CMD_SHUTDOWN);
    CHECK(ST.pending_v[1] == 0.0);
    const uint8_t bad[3] = {1, 2, 3};
    uint8_t f[PLANT_CORE_FRAME];
    int nf = 0;
    frame(f, 0x201, 3, bad);
    CHECK(plant_loop_frame(&PC, &ST, f, PLANT_CORE_FRAME, 0, OUT, &nf) == 1);
    CHECK(ST.counts[PC_MALFORMED] == 1);
}

static void test_not_operational_and_realtime(void) {
    setup();
    ST.lockstep = 0;
    ST.op[1] = 0;
    CHECK(sync_frame(1, 5.0) == 2); /* only node 1 answers */
    command(0x202, 100, 1, 0);
    CHECK(ST.counts[PC_NOT_OPERATIONAL] == 1);
    CHECK(sync_frame(2, 5.013) == 2);
    CHECK(ST.t_plant == 5.013 - 5.0);
    CHECK(ST.missing[1] == 0 && !ST.cmd_missing[1]); /* not operational: never missing */
    const double t = ST.t_plant;
    CHECK(sync_frame(3, 5.0) == 2); /* the clock went back: no step */
    CHECK(ST.t_plant == t && ST.t_last_sync == 5.0);
}

/* Lock-step's end-of-answer marker: last, counter k, bit i = channel i's Feedback went out; none
 * when no channel is operational, none when it is off. */
static void test_step_done(void) {
    setup();
    plant_core_set_step_done(&PC, 1);
    CHECK(sync_frame(7, 0) == 5); /* 2 Truth, 2 Feedback, the marker */
    uint32_t id;
    memcpy(&id, OUT + 4 * PLANT_CORE_FRAME, sizeof id);
    CHECK(id == 0x170u && OUT[4 * PLANT_CORE_FRAME + 4] == 2);
    CHECK(OUT[4 * PLANT_CORE_FRAME + 8] == 7 && OUT[4 * PLANT_CORE_FRAME + 9] == 0x3);
    ST.op[0] = 0;
    CHECK(sync_frame(8, 0) == 3); /* node 2 only: its bit */
    memcpy(&id, OUT + 2 * PLANT_CORE_FRAME, sizeof id);
    CHECK(id == 0x170u && OUT[2 * PLANT_CORE_FRAME + 8] == 8 &&
          OUT[2 * PLANT_CORE_FRAME + 9] == 0x2);
    ST.op[1] = 0;
    CHECK(sync_frame(9, 0) == 0); /* nobody in operation: no answer at all */
    ST.op[0] = ST.op[1] = 1;
    plant_core_set_step_done(&PC, 0);
    CHECK(sync_frame(10, 0) == 4);
}

static void test_run_over_socketpair(void) {
    setup();
    int sv[2], pipefd[2];
    CHECK(socketpair(AF_UNIX, SOCK_SEQPACKET, 0, sv) == 0);
    CHECK(pipe(pipefd) == 0);
    uint8_t rx[PLANT_CORE_RX_BATCH * PLANT_CORE_FRAME], f[PLANT_CORE_FRAME];
    int lens[PLANT_CORE_RX_BATCH];
    const uint8_t k1 = 1, nmt[2] = {NMT_STOP, 0};
    frame(f, SYNC_ID, 1, &k1);
    CHECK(write(sv[1], f, sizeof f) == (ssize_t)sizeof f);
    frame(f, 0x000, 2, nmt);
    CHECK(write(sv[1], f, sizeof f) == (ssize_t)sizeof f);
    CHECK(plant_loop_run(&PC, &ST, sv[0], pipefd[0], 0.0, rx, lens, NULL) == PL_FRAME);
    CHECK(ST.hand == 1 && ST.frames_received == 2 && ST.syncs == 1 && ST.frames_sent == 4);
    CHECK(ST.last_rx > 0.0 && ST.t_last_sync > 0.0);
    int got = 0;
    while (recv(sv[1], f, sizeof f, MSG_DONTWAIT) == (ssize_t)sizeof f) {
        got++;
    }
    CHECK(got == 4);
    CHECK(plant_loop_run(&PC, &ST, sv[0], pipefd[0], 0.01, rx, lens, NULL) == PL_TIMEOUT);
    CHECK(write(pipefd[1], "x", 1) == 1);
    CHECK(plant_loop_run(&PC, &ST, sv[0], pipefd[0], 1.0, rx, lens, NULL) == PL_EXTRA);
    /* a busy bus: the deadline passes while frames are queued; the readable pipe is still seen */
    const uint8_t cmd[6] = {0, 0, 0, 0, 1, 0};
    for (int i = 0; i < 5; i++) {
        frame(f, 0x201, 6, cmd);
        CHECK(write(sv[1], f, sizeof f) == (ssize_t)sizeof f);
    }
    const int64_t before =
        ST.counts[PC_COMMANDS] + ST.counts[PC_STALE] + ST.counts[PC_NOT_OPERATIONAL];
    CHECK(plant_loop_run(&PC, &ST, sv[0], pipefd[0], 0.0, rx, lens, NULL) == PL_EXTRA);
    CHECK(ST.counts[PC_COMMANDS] + ST.counts[PC_STALE] + ST.counts[PC_NOT_OPERATIONAL] ==
          before + 5);
    char c;
    CHECK(read(pipefd[0], &c, 1) == 1);
    for (int i = 0; i < 5; i++) {
        CHECK(write(sv[1], f, sizeof f) == (ssize_t)sizeof f);
    }
    CHECK(plant_loop_run(&PC, &ST, sv[0], pipefd[0], 0.0, rx, lens, NULL) == PL_TIMEOUT);
    ST.idle_return = 1;
    ST.use_fixed_now = 1;
    ST.now_fixed = 42.0;
    const uint8_t k2 = 2;
    frame(f, SYNC_ID, 1, &k2);
    CHECK(write(sv[1], f, sizeof f) == (ssize_t)sizeof f);
    CHECK(plant_loop_run(&PC, &ST, sv[0], -1, 1.0, rx, lens, NULL) == PL_TIMEOUT);
    CHECK(ST.syncs == 2 && ST.t_last_sync == 42.0 && ST.last_rx == 42.0);
    close(sv[1]);
    ST.idle_return = 0;
    const int r = plant_loop_run(&PC, &ST, sv[0], -1, 1.0, rx, lens, NULL);
    CHECK(r == -ECONNRESET || r == -EPIPE); /* the other end closed: an error, not a spin */
    close(sv[0]);
    close(pipefd[0]);
    close(pipefd[1]);
}

/* Faults and events: the SYNCs they touch go back to Python, with the plant times Python's path
 * computes (the same test in Python: tests/sim/test_plant_core.py, scenario for scenario). */
static void test_python_needed(void) {
    setup();
    uint8_t f[PLANT_CORE_FRAME];
    int nf = 0;
    CHECK(sync_frame(1, 0) >= 4); /* t = 0 */
    ST.py_n = 1;
    ST.py_lo[0] = 0.06 - 1e-9; /* a fault from t = 0.06 for 0.04 s (PlantFault.active) */
    ST.py_hi[0] = 0.06 + 0.04 - 1e-9;
    CHECK(!plant_loop_python_needed(&ST, 2, 0)); /* t = 0.02 */
    CHECK(sync_frame(2, 0) >= 4);
    CHECK(!plant_loop_python_needed(&ST, 3, 0)); /* 0.04 */
    CHECK(plant_loop_python_needed(&ST, 4, 0));  /* 0.06: in the window */
    CHECK(plant_loop_python_needed(&ST, 5, 0));  /* a gap of 2 ending at 0.08 */
    CHECK(!plant_loop_python_needed(&ST, 2, 0)); /* a duplicate: nothing happens, C counts it */
    const uint8_t four = 4;
    frame(f, SYNC_ID, 1, &four);
    CHECK(plant_loop_frame(&PC, &ST, f, PLANT_CORE_FRAME, 0, OUT, &nf) == 0); /* Python's */
    CHECK(ST.counter == 2 && ST.syncs == 2);
    ST.t_plant =
        0.1; /* Python answered 3 SYNCs: t = 0.1 (a float sum in Python: the window's end) */
    ST.counter = 5;
    CHECK(!plant_loop_python_needed(&ST, 6, 0));  /* 0.12: after the window */
    CHECK(!plant_loop_python_needed(&ST, 10, 0)); /* a gap of 5 ending at 0.2 */
    ST.py_event = 1;
    ST.py_event_t = 0.16; /* an event inside that gap: Python, which applies it after its step */
    CHECK(plant_loop_python_needed(&ST, 10, 0));
    CHECK(!plant_loop_python_needed(&ST, 7, 0)); /* 0.14 */
    CHECK(plant_loop_python_needed(&ST, 8, 0));  /* 0.16 (+ the tolerance) */
    ST.py_event = 0;
    CHECK(!plant_loop_python_needed(&ST, 10, 0));
    ST.counter = -1; /* the first SYNC: no step, an event at the plant's time is due now */
    ST.py_event = 1;
    ST.py_event_t = ST.t_plant;
    CHECK(plant_loop_python_needed(&ST, 1, 0));
    ST.py_event_t = ST.t_plant + 0.001;
    CHECK(!plant_loop_python_needed(&ST, 1, 0));
    ST.py_event_t = ST.t_plant + 0.5e-9; /* within the tolerance the caller gives: due */
    CHECK(plant_loop_python_needed(&ST, 1, 0));
    ST.time_tol = 0.0;
    CHECK(!plant_loop_python_needed(&ST, 1, 0));
    ST.time_tol = 1e-9;
    ST.py_event_t = ST.t_plant + ST.time_tol; /* exactly at the tolerance's edge: still due */
    CHECK(plant_loop_python_needed(&ST, 1, 0));
    ST.counter = 1; /* one step of dt: an event exactly at its end + the tolerance is due */
    ST.py_event_t = (ST.t_plant + ST.dt) + ST.time_tol;
    CHECK(plant_loop_python_needed(&ST, 2, 0));
    ST.py_event = 0;
    ST.py_lo[0] = ST.t_plant + ST.dt; /* a window starting exactly at the step's end: in it */
    ST.py_hi[0] = ST.py_lo[0] + 0.04;
    CHECK(plant_loop_python_needed(&ST, 2, 0));
    ST.py_lo[0] = ST.t_plant;
    ST.py_hi[0] = ST.t_plant + ST.dt; /* ending exactly there: over (py_lo <= t < py_hi) */
    CHECK(!plant_loop_python_needed(&ST, 2, 0));
    ST.py_lo[1] = ST.t_plant; /* a window past py_n (stale) is not looked at */
    ST.py_hi[1] = ST.t_plant + 1.0;
    CHECK(!plant_loop_python_needed(&ST, 2, 0));
    ST.py_lo[1] = ST.py_hi[1] = 0.0;
    /* real time: one step of now - t_last_sync */
    ST.lockstep = 0;
    ST.counter = 1;
    ST.t_last_sync = 50.0;
    ST.py_event = 0;
    ST.py_lo[0] = ST.t_plant + 0.05;
    ST.py_hi[0] = ST.t_plant + 0.07;
    CHECK(!plant_loop_python_needed(&ST, 2, 50.03));
    CHECK(plant_loop_python_needed(&ST, 2, 50.06));
    CHECK(!plant_loop_python_needed(&ST, 2, 50.08));
    CHECK(!plant_loop_python_needed(&ST, 2, 49.0)); /* h = 0: no step, no event */
    /* a SYNC C answers marks its operational channels (their freeze ends, FaultInjector.report) */
    setup();
    ST.op[1] = 0;
    CHECK(sync_frame(1, 0) >= 2);
    CHECK(ST.op_synced[0] == 1 && ST.op_synced[1] == 0);
    /* and nothing of a channel past the node's n (2 here), whatever its slot holds */
    ST.op[2] = 1;
    CHECK(sync_frame(2, 0) >= 2);
    CHECK(ST.op_synced[2] == 0 && ST.missing[2] == 0 && ST.cmd_missing[2] == 0);
}

/* A node's state with bytes after it: what a read one past id_action would see. */
static struct {
    plant_loop_t st;
    uint8_t past[8];
} WRAP;

/* ID 0x800 (no CAN frame has it: 11-bit IDs end at 0x7FF) is past the id_action table: Python's,
 * whatever the byte after the table holds. */
static void test_id_past_the_table(void) {
    setup();
    WRAP.st = ST;
    uint8_t *const bytes = (uint8_t *)&WRAP;
    bytes[offsetof(plant_loop_t, id_action) + PLANT_LOOP_IDS] = PL_ID_UNKNOWN;
    uint8_t f[PLANT_CORE_FRAME];
    int nf = 0;
    const uint8_t b[8] = {0};
    frame(f, PLANT_LOOP_IDS, 8, b);
    CHECK(plant_loop_frame(&PC, &WRAP.st, f, PLANT_CORE_FRAME, 0, OUT, &nf) == 0);
    CHECK(WRAP.st.unknown_ids == 0 && WRAP.st.unknown_node_commands == 0);
}

static double clock_s(void) {
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (double)ts.tv_sec + (double)ts.tv_nsec / 1e9;
}

/* A SYNC's time is CLOCK_MONOTONIC in s (time.monotonic's line): inside the call's bracket. */
static void test_sync_time_is_the_monotonic_clock(void) {
    setup();
    int sv[2];
    CHECK(socketpair(AF_UNIX, SOCK_SEQPACKET, 0, sv) == 0);
    uint8_t rx[PLANT_CORE_RX_BATCH * PLANT_CORE_FRAME], f[PLANT_CORE_FRAME];
    int lens[PLANT_CORE_RX_BATCH];
    const uint8_t k1 = 1;
    frame(f, SYNC_ID, 1, &k1);
    CHECK(write(sv[1], f, sizeof f) == (ssize_t)sizeof f);
    ST.idle_return = 1;
    const double before = clock_s();
    CHECK(plant_loop_run(&PC, &ST, sv[0], -1, 1.0, rx, lens, NULL) == PL_TIMEOUT);
    const double after = clock_s();
    CHECK(ST.syncs == 1 && before <= ST.t_last_sync && ST.t_last_sync <= after);
    close(sv[0]);
    close(sv[1]);
}

static void on_alarm(int sig) {
    (void)sig;
}

/* A signal ends the wait with PL_SIGNAL (Python then runs its handlers), not an error. */
static void test_signal_ends_the_wait(void) {
    setup();
    int sv[2];
    CHECK(socketpair(AF_UNIX, SOCK_SEQPACKET, 0, sv) == 0);
    uint8_t rx[PLANT_CORE_RX_BATCH * PLANT_CORE_FRAME];
    int lens[PLANT_CORE_RX_BATCH];
    struct sigaction sa, old;
    memset(&sa, 0, sizeof sa);
    sa.sa_handler = on_alarm; /* no SA_RESTART (ppoll is never restarted anyway) */
    sigemptyset(&sa.sa_mask);
    CHECK(sigaction(SIGALRM, &sa, &old) == 0);
    const struct itimerval in_50ms = {{0, 0}, {0, 50000}};
    CHECK(setitimer(ITIMER_REAL, &in_50ms, NULL) == 0);
    CHECK(plant_loop_run(&PC, &ST, sv[0], -1, 10.0, rx, lens, NULL) == PL_SIGNAL);
    CHECK(sigaction(SIGALRM, &old, NULL) == 0);
    close(sv[0]);
    close(sv[1]);
}

/* The served emulator's request line is its stdin (plant_py/serve.py): descriptor 0 as the extra
 * one is watched like any other, in the wait and on a busy bus past the deadline. */
static void test_extra_fd_zero(void) {
    setup();
    int sv[2], pipefd[2];
    CHECK(socketpair(AF_UNIX, SOCK_SEQPACKET, 0, sv) == 0);
    CHECK(pipe(pipefd) == 0);
    const int saved = dup(0);
    CHECK(saved >= 0 && dup2(pipefd[0], 0) == 0);
    uint8_t rx[PLANT_CORE_RX_BATCH * PLANT_CORE_FRAME], f[PLANT_CORE_FRAME];
    int lens[PLANT_CORE_RX_BATCH];
    CHECK(write(pipefd[1], "x", 1) == 1);
    CHECK(plant_loop_run(&PC, &ST, sv[0], 0, 5.0, rx, lens, NULL) == PL_EXTRA);
    const uint8_t cmd[6] = {0, 0, 0, 0, 1, 0};
    frame(f, 0x201, 6, cmd);
    for (int i = 0; i < 3; i++) {
        CHECK(write(sv[1], f, sizeof f) == (ssize_t)sizeof f);
    }
    CHECK(plant_loop_run(&PC, &ST, sv[0], 0, 0.0, rx, lens, NULL) == PL_EXTRA);
    CHECK(dup2(saved, 0) == 0);
    close(saved);
    close(sv[0]);
    close(sv[1]);
    close(pipefd[0]);
    close(pipefd[1]);
}

/* The generated table reports what this build has (plant_py/cbind.py compares it at load). */
static void test_defs_table(void) {
    const char *names[512];
    int64_t values[512];
    const int n = plant_defs(names, values, 512);
    CHECK(n > 100 && n <= 512);
    int seen = 0;
    for (int i = 0; i < n && i < 512; i++) {
        if (strcmp(names[i], "sizeof(plant_loop_t)") == 0) {
            CHECK(values[i] == (int64_t)sizeof(plant_loop_t));
            seen |= 1;
        } else if (strcmp(names[i], "plant_loop_t.id_action") == 0) {
            CHECK(values[i] == (int64_t)offsetof(plant_loop_t, id_action));
            seen |= 2;
        } else if (strcmp(names[i], "PLANT_LOOP_MAX_WIN") == 0) {
            CHECK(values[i] == PLANT_LOOP_MAX_WIN);
            seen |= 4;
        }
    }
    CHECK(seen == 7);
}

/* The platform's load term needs the four jacks; without one a step is the plain exact plant. */
static void test_load_term_needs_four_channels(void) {
    setup();
    platload_params_t plat;
    platload_state_t ps;
    memset(&plat, 0, sizeof plat);
    memset(&ps, 0, sizeof ps);
    CHECK(plant_core_set_load(&PC, &plat, &ps) == -1); /* 2 channels */
    CHECK(PC.plat == NULL);
    CHECK(plant_core_set_load(&PC, NULL, NULL) == 0);
    CHECK(plant_core_apply_load(&PC) == 0); /* none: nothing to do */
}

int main(void) {
    test_defs_table();
    test_load_term_needs_four_channels();
    test_python_needed();
    test_hand_back();
    test_id_actions();
    test_sync_logic();
    test_not_operational_and_realtime();
    test_step_done();
    test_run_over_socketpair();
    test_signal_ends_the_wait();
    test_extra_fd_zero();
    test_sync_time_is_the_monotonic_clock();
    test_id_past_the_table();
    return check_report("plant_loop");
}
