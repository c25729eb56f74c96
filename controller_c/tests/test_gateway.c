/* The gateway's fault logic (tools/gw.c) with chosen times: every fault kind, windows, directions,
 * counts, the seeded probability, the config parser's located errors. */
#include <stdint.h>
#include <stdio.h>
#include <string.h>

#include "check.h"
#include "gw.h"

static gw_t g;

static struct can_frame frame(uint32_t id, uint8_t dlc, uint8_t b0) {
    struct can_frame f;
    memset(&f, 0, sizeof f);
    f.can_id = id;
    f.can_dlc = dlc;
    f.data[0] = b0;
    return f;
}

static void setup(const char *line) {
    char err[300];
    gw_init(&g);
    CHECK(gw_parse_line(&g, "exempt 0x281,0x282", err, sizeof err) == 0);
    if (line) {
        int rc = gw_parse_line(&g, line, err, sizeof err);
        if (rc != 0) {
            fprintf(stderr, "parse: %s\n", err);
        }
        CHECK(rc == 0);
    }
    struct can_frame sync = frame(GW_SYNC_ID, 1, 1);
    gw_process(&g, GW_C2D, &sync, 1000); /* scenario time 0 = t 1000 µs */
    gw_out_t o;
    while (gw_pop(&g, 1000, &o)) { /* the SYNC itself (unless an all-IDs fault took it) */
        CHECK(o.fr.can_id == GW_SYNC_ID && o.dir == GW_C2D);
    }
    CHECK(g.started && g.t0_us == 1000);
}

/* Send one frame at scenario time t (µs); how many came out by t + 1 (and the first in *o). */
static int through(int dir, uint32_t id, int64_t t, gw_out_t *o) {
    struct can_frame f = frame(id, 7, 0x5A);
    gw_process(&g, dir, &f, 1000 + t);
    int n = 0;
    gw_out_t tmp;
    while (gw_pop(&g, 1000 + t + 1, n ? &tmp : o)) {
        n++;
    }
    return n;
}

static void test_forward_and_window(void) {
    gw_out_t o;
    setup("fault kind=drop dir=d2c ids=0x182 start_us=100000 end_us=200000");
    CHECK(through(GW_D2C, 0x182, 99999, &o) == 1 && o.dir == GW_D2C && o.fr.data[0] == 0x5A);
    CHECK(through(GW_D2C, 0x182, 100000, &o) == 0);
    CHECK(through(GW_D2C, 0x182, 199999, &o) == 0);
    CHECK(through(GW_D2C, 0x182, 200000, &o) == 1);
    CHECK(through(GW_D2C, 0x181, 150000, &o) == 1); /* other ID */
    CHECK(through(GW_C2D, 0x182, 150000, &o) == 1); /* other direction */
    CHECK(g.st.hit[GW_DROP] == 2);
}

static void test_no_fault_before_first_sync(void) {
    char err[200];
    gw_init(&g);
    CHECK(gw_parse_line(&g, "fault kind=link_down", err, sizeof err) == 0);
    struct can_frame f = frame(0x701, 1, 0);
    gw_process(&g, GW_D2C, &f, 5);
    gw_out_t o;
    CHECK(gw_pop(&g, 5, &o) == 1); /* boot-up before SYNC passes */
    struct can_frame sync = frame(GW_SYNC_ID, 1, 1);
    gw_process(&g, GW_C2D, &sync, 10); /* the SYNC that starts the clock is itself in the window */
    CHECK(gw_pop(&g, 10, &o) == 0);
}

static void test_single_and_burst(void) {
    gw_out_t o;
    setup("fault kind=drop ids=0x182 count=1");
    CHECK(through(GW_D2C, 0x182, 10, &o) == 0);
    CHECK(through(GW_D2C, 0x182, 20, &o) == 1);
    setup("fault kind=drop ids=0x182 count=3");
    int got = 0;
    for (int i = 0; i < 6; i++) {
        got += through(GW_D2C, 0x182, 10 * (i + 1), &o);
    }
    CHECK(got == 3);
}

static void test_probability_is_seeded(void) {
    gw_out_t o;
    int a[200], b[200], passed = 0;
    setup("fault kind=drop prob=0.3 seed=42");
    for (int i = 0; i < 200; i++) {
        passed += a[i] = through(GW_D2C, 0x181, i + 1, &o);
    }
    setup("fault kind=drop prob=0.3 seed=42");
    for (int i = 0; i < 200; i++) {
        b[i] = through(GW_D2C, 0x181, i + 1, &o);
    }
    CHECK(memcmp(a, b, sizeof a) == 0);
    CHECK(passed > 110 && passed < 170); /* 140 expected */
}

static void test_exempt_ids(void) {
    gw_out_t o;
    setup("fault kind=link_down");
    CHECK(through(GW_D2C, 0x281, 10, &o) == 1); /* truth passes an all-IDs fault */
    CHECK(through(GW_D2C, 0x181, 10, &o) == 0);
    CHECK(through(GW_C2D, 0x201, 10, &o) == 0);
    setup("fault kind=drop ids=0x281");
    CHECK(through(GW_D2C, 0x281, 10, &o) == 0); /* but can be named */
}

static void test_delay_keeps_order(void) {
    gw_out_t o;
    setup("fault kind=delay ids=0x182 delay_us=40000");
    struct can_frame f1 = frame(0x182, 7, 1), f2 = frame(0x183, 7, 2), f3 = frame(0x182, 7, 3);
    gw_process(&g, GW_D2C, &f1, 2000);
    gw_process(&g, GW_D2C, &f2, 2000);
    gw_process(&g, GW_D2C, &f3, 2100);
    CHECK(gw_next_due(&g) == 2000);
    CHECK(gw_pop(&g, 2000, &o) == 1 && o.fr.can_id == 0x183);
    CHECK(gw_pop(&g, 41999, &o) == 0);
    CHECK(gw_next_due(&g) == 42000);
    CHECK(gw_pop(&g, 42000, &o) == 1 && o.fr.data[0] == 1);
    CHECK(gw_pop(&g, 42100, &o) == 1 && o.fr.data[0] == 3);
    CHECK(gw_next_due(&g) == INT64_MAX);
}

static void test_duplicate(void) {
    gw_out_t o;
    setup("fault kind=duplicate ids=0x201 dir=c2d");
    CHECK(through(GW_C2D, 0x201, 10, &o) == 2);
    CHECK(through(GW_D2C, 0x201, 10, &o) == 1);
}

static void test_reorder(void) {
    gw_out_t o;
    setup("fault kind=reorder ids=0x182 dir=d2c count=1 hold_us=5000");
    struct can_frame a = frame(0x182, 7, 1), b = frame(0x183, 7, 2);
    gw_process(&g, GW_D2C, &a, 2000);
    CHECK(gw_pop(&g, 2000, &o) == 0); /* held */
    gw_process(&g, GW_D2C, &b, 2100);
    CHECK(gw_pop(&g, 2100, &o) == 1 && o.fr.can_id == 0x183);
    CHECK(gw_pop(&g, 2100, &o) == 1 && o.fr.can_id == 0x182);
    CHECK(g.st.hit[GW_REORDER] == 1);
    /* nothing follows: the held frame goes out alone after hold_us */
    setup("fault kind=reorder ids=0x182 dir=d2c count=1 hold_us=5000");
    gw_process(&g, GW_D2C, &a, 2000);
    CHECK(gw_next_due(&g) == 7000);
    CHECK(gw_babble(&g, 7000, &o) == 0);
    CHECK(gw_pop(&g, 7000, &o) == 1 && o.fr.can_id == 0x182 && o.dir == GW_D2C);
}

static void test_corrupt(void) {
    gw_out_t o;
    setup("fault kind=corrupt ids=0x182 bits=1 seed=3");
    CHECK(through(GW_D2C, 0x182, 10, &o) == 1);
    CHECK(o.fr.can_dlc == 7);
    struct can_frame ref = frame(0x182, 7, 0x5A);
    int diff = 0;
    for (int i = 0; i < 8; i++) {
        diff += __builtin_popcount((unsigned)(o.fr.data[i] ^ ref.data[i]));
    }
    CHECK(diff == 1);
    setup("fault kind=corrupt_dlc ids=0x182 dlc=3 bits=0");
    CHECK(through(GW_D2C, 0x182, 10, &o) == 1);
    CHECK(o.fr.can_dlc == 3 && o.fr.data[0] == 0x5A);
    setup("fault kind=corrupt_dlc ids=0x182 dlc=8 bits=0");
    CHECK(through(GW_D2C, 0x182, 10, &o) == 1 && o.fr.can_dlc == 8 && o.fr.data[7] == 0);
}

static void test_babble(void) {
    gw_out_t o;
    setup("fault kind=babble babble_id=0x001 dir=c2d rate_hz=1000 start_us=10000 end_us=20000");
    CHECK(gw_babble(&g, 1000 + 9999, &o) == 0);
    int n = 0;
    for (int64_t t = 10000; t < 25000; t += 100) {
        while (gw_babble(&g, 1000 + t, &o)) {
            CHECK(o.fr.can_id == 0x001 && o.fr.can_dlc == 8 && o.dir == GW_C2D);
            n++;
        }
    }
    CHECK(n == 10); /* 10 ms at 1 kHz */
}

/* "clock dt_us": windows count SYNCs (lock-step runs faster than real time); delay_syncs. */
static void test_sync_clock(void) {
    char err[200];
    gw_out_t o;
    gw_init(&g);
    CHECK(gw_parse_line(&g, "clock dt_us=20000", err, sizeof err) == 0);
    CHECK(gw_parse_line(&g, "fault kind=drop ids=0x182 start_us=40000 end_us=60000", err,
                        sizeof err) == 0);
    CHECK(gw_parse_line(&g, "fault kind=delay ids=0x183 delay_syncs=1", err, sizeof err) == 0);
    struct can_frame sync = frame(GW_SYNC_ID, 1, 1), fb = frame(0x182, 7, 0),
                     fb3 = frame(0x183, 7, 9);
    int passed[5];
    for (int k = 1; k <= 5; k++) { /* 1 ms per cycle of wall time: cycle 3 is t = 40 ms */
        gw_process(&g, GW_C2D, &sync, k * 1000);
        CHECK(gw_pop(&g, k * 1000, &o) == 1 && o.fr.can_id == GW_SYNC_ID);
        if (k > 1) { /* Feedback(k-1) of 0x183, held one SYNC, comes right after SYNC(k) */
            CHECK(gw_pop(&g, k * 1000, &o) == 1 && o.fr.can_id == 0x183);
        }
        gw_process(&g, GW_D2C, &fb, k * 1000 + 100);
        gw_process(&g, GW_D2C, &fb3, k * 1000 + 100);
        passed[k - 1] = gw_pop(&g, k * 1000 + 100, &o);
        CHECK(gw_pop(&g, k * 1000 + 100, &o) == 0);
    }
    CHECK(passed[0] && passed[1] && !passed[2] && passed[3] && passed[4]);
}

/* The end-of-answer marker ("marker 0x170"): exempt from every fault that names no IDs, behind a
 * frame delayed in µs and a reordered (held) frame, not behind one waiting for a SYNC. */
static void test_marker(void) {
    gw_out_t o;
    char err[200];
    setup("fault kind=drop");
    CHECK(through(GW_D2C, 0x170, 10, &o) == 0); /* no "marker": an ID like any other */
    setup("marker 0x170");
    CHECK(gw_parse_line(&g, "fault kind=drop", err, sizeof err) == 0);
    CHECK(gw_parse_line(&g, "fault kind=corrupt_dlc dlc=1", err, sizeof err) == 0);
    CHECK(through(GW_D2C, 0x170, 10, &o) == 1 && o.fr.can_dlc == 7); /* untouched */
    CHECK(through(GW_D2C, 0x182, 10, &o) == 0);
    setup("marker 0x170");
    CHECK(gw_parse_line(&g, "fault kind=drop ids=0x170", err, sizeof err) == 0);
    CHECK(through(GW_D2C, 0x170, 10, &o) == 0); /* but can be named */

    /* behind a delay in µs: the marker comes after the delayed feedback */
    setup("marker 0x170");
    CHECK(gw_parse_line(&g, "fault kind=delay ids=0x182 delay_us=40000", err, sizeof err) == 0);
    struct can_frame fb = frame(0x182, 7, 1), fb3 = frame(0x183, 7, 2), sd = frame(0x170, 2, 3);
    gw_process(&g, GW_D2C, &fb, 2000);
    gw_process(&g, GW_D2C, &fb3, 2000);
    gw_process(&g, GW_D2C, &sd, 2010);
    CHECK(gw_pop(&g, 2010, &o) == 1 && o.fr.can_id == 0x183);
    CHECK(gw_pop(&g, 41999, &o) == 0);
    CHECK(gw_pop(&g, 42000, &o) == 1 && o.fr.can_id == 0x182);
    CHECK(gw_pop(&g, 42000, &o) == 1 && o.fr.can_id == 0x170);
    CHECK(g.st.marker_behind == 1);
    /* the other direction's delayed frames do not hold it */
    setup("marker 0x170");
    CHECK(gw_parse_line(&g, "fault kind=delay ids=0x201 dir=c2d delay_us=40000", err, sizeof err) ==
          0);
    struct can_frame cmd = frame(0x201, 6, 1);
    gw_process(&g, GW_C2D, &cmd, 2000);
    gw_process(&g, GW_D2C, &sd, 2010);
    CHECK(gw_pop(&g, 2010, &o) == 1 && o.fr.can_id == 0x170 && g.st.marker_behind == 0);

    /* a frame held by a reorder goes out before the marker */
    setup("marker 0x170");
    CHECK(gw_parse_line(&g, "fault kind=reorder ids=0x184 dir=d2c count=1 hold_us=5000", err,
                        sizeof err) == 0);
    struct can_frame fb4 = frame(0x184, 7, 4);
    gw_process(&g, GW_D2C, &fb4, 2000);
    CHECK(gw_pop(&g, 2000, &o) == 0); /* held */
    gw_process(&g, GW_D2C, &sd, 2010);
    CHECK(gw_pop(&g, 2010, &o) == 1 && o.fr.can_id == 0x184);
    CHECK(gw_pop(&g, 2010, &o) == 1 && o.fr.can_id == 0x170);
    CHECK(g.st.marker_behind == 1);

    /* a frame waiting for the next SYNC stays behind: the marker goes now */
    setup("marker 0x170");
    CHECK(gw_parse_line(&g, "fault kind=delay ids=0x182 delay_syncs=1", err, sizeof err) == 0);
    gw_process(&g, GW_D2C, &fb, 2000);
    gw_process(&g, GW_D2C, &sd, 2010);
    CHECK(gw_pop(&g, 2010, &o) == 1 && o.fr.can_id == 0x170 && g.st.marker_behind == 0);
    struct can_frame sync = frame(GW_SYNC_ID, 1, 2);
    gw_process(&g, GW_C2D, &sync, 3000);
    CHECK(gw_pop(&g, 3000, &o) == 1 && o.fr.can_id == GW_SYNC_ID);
    CHECK(gw_pop(&g, 3000, &o) == 1 && o.fr.can_id == 0x182); /* late, in the next cycle */

    CHECK(gw_parse_line(&g, "marker 0x170,0x171", err, sizeof err) != 0);
    CHECK(gw_parse_line(&g, "marker 0x800", err, sizeof err) != 0);
}

/* Every fault whose window, direction and IDs match acts on the frame (gw.h): a delay and a
 * duplicate of the same frame give two delayed copies; a frame dropped is not acted on further. */
static void test_faults_compose(void) {
    gw_out_t o;
    char err[200];
    setup("fault kind=delay ids=0x182 delay_us=500");
    CHECK(gw_parse_line(&g, "fault kind=duplicate ids=0x182", err, sizeof err) == 0);
    struct can_frame f = frame(0x182, 7, 1);
    gw_process(&g, GW_D2C, &f, 2000);
    CHECK(gw_pop(&g, 2499, &o) == 0);
    CHECK(gw_pop(&g, 2500, &o) == 1 && gw_pop(&g, 2500, &o) == 1 && gw_pop(&g, 9999, &o) == 0);
    CHECK(g.st.hit[GW_DELAY] == 1 && g.st.hit[GW_DUPLICATE] == 1);
    setup("fault kind=drop ids=0x182");
    CHECK(gw_parse_line(&g, "fault kind=corrupt ids=0x182", err, sizeof err) == 0);
    CHECK(through(GW_D2C, 0x182, 10, &o) == 0);
    CHECK(g.st.hit[GW_DROP] == 1 && g.st.hit[GW_CORRUPT] == 0);
}

/* A reorder of every frame of an ID: each frame is held until the next one has gone, so the frames
 * come out in swapped pairs, none lost (docs/faults.md: held until the next frame in its
 * direction has gone). */
static void test_reorder_every_frame(void) {
    gw_out_t o;
    setup("fault kind=reorder ids=0x182 dir=d2c hold_us=5000");
    uint8_t order[4];
    int n = 0;
    for (uint8_t k = 1; k <= 4; k++) {
        struct can_frame f = frame(0x182, 7, k);
        gw_process(&g, GW_D2C, &f, 2000 + 10 * k);
        while (gw_pop(&g, 2000 + 10 * k, &o) && n < 4) {
            order[n++] = o.fr.data[0];
        }
    }
    CHECK(n == 4 && order[0] == 2 && order[1] == 1 && order[2] == 4 && order[3] == 3);
    CHECK(g.st.hit[GW_REORDER] == 2);
}

/* corrupt flips bits of the payload only: never a byte beyond the DLC (docs/faults.md: "bits
 * random bit flips in the payload, DLC kept"), exactly `bits` flips when they land on distinct
 * bits, and over many frames every payload bit gets hit. */
static void test_corrupt_stays_in_the_payload(void) {
    gw_out_t o;
    setup("fault kind=corrupt ids=0x182 bits=1 seed=5");
    uint8_t seen[3] = {0, 0, 0};
    int outside = 0, not_one = 0;
    for (int i = 0; i < 400; i++) {
        struct can_frame f = frame(0x182, 3, 0x00);
        gw_process(&g, GW_D2C, &f, 2000 + i);
        CHECK(gw_pop(&g, 2000 + i, &o) == 1);
        for (int b = 3; b < 8; b++) {
            outside += o.fr.data[b] != 0;
        }
        not_one += __builtin_popcount(
                       (unsigned)(o.fr.data[0] | o.fr.data[1] << 8 | o.fr.data[2] << 16)) != 1;
        for (int b = 0; b < 3; b++) {
            seen[b] |= o.fr.data[b];
        }
        CHECK(o.fr.can_dlc == 3);
    }
    CHECK(outside == 0 && not_one == 0);
    CHECK(seen[0] == 0xFF && seen[1] == 0xFF && seen[2] == 0xFF);
}

/* Frames waiting for a SYNC go out right after it in their arrival order, ahead of frames delayed
 * in µs that are due later; a frame delayed in µs is not moved by the SYNC. */
static void test_sync_release_order(void) {
    char err[200];
    gw_out_t o;
    setup("fault kind=delay ids=0x181 delay_syncs=1");
    CHECK(gw_parse_line(&g, "fault kind=delay ids=0x182 delay_us=3000", err, sizeof err) == 0);
    CHECK(gw_parse_line(&g, "fault kind=delay ids=0x183 delay_syncs=1", err, sizeof err) == 0);
    CHECK(gw_parse_line(&g, "fault kind=delay ids=0x184 delay_us=1500", err, sizeof err) == 0);
    struct can_frame a = frame(0x181, 7, 1), b = frame(0x182, 7, 2), c = frame(0x183, 7, 3),
                     d = frame(0x184, 7, 4), sync = frame(GW_SYNC_ID, 1, 2);
    gw_process(&g, GW_D2C, &a, 2000);
    gw_process(&g, GW_D2C, &b, 2000); /* due 5000 */
    gw_process(&g, GW_D2C, &c, 2100);
    gw_process(&g, GW_D2C, &d, 2200); /* due 3700 */
    CHECK(gw_pop(&g, 2999, &o) == 0);
    gw_process(&g, GW_C2D, &sync, 3000);
    uint32_t ids[6];
    int64_t at[6];
    int n = 0;
    for (int64_t t = 3000; t <= 6000 && n < 6; t += 100) {
        while (n < 6 && gw_pop(&g, t, &o)) {
            ids[n] = o.fr.can_id;
            at[n++] = t;
        }
    }
    CHECK(n == 5);
    CHECK(ids[0] == GW_SYNC_ID && ids[1] == 0x181 && ids[2] == 0x183 && ids[3] == 0x184 &&
          ids[4] == 0x182);
    CHECK(at[1] == 3000 && at[2] == 3000 && at[3] == 3700 && at[4] == 5000);
}

/* A reorder's held frame released after hold_us goes out once: the next frame is not followed by
 * a second copy. */
static void test_reorder_release_once(void) {
    gw_out_t o;
    setup("fault kind=reorder ids=0x182 dir=d2c count=1 hold_us=5000");
    struct can_frame a = frame(0x182, 7, 1), b = frame(0x183, 7, 2);
    gw_process(&g, GW_D2C, &a, 2000);
    CHECK(gw_babble(&g, 7000, &o) == 0 && gw_pop(&g, 7000, &o) == 1 && o.fr.data[0] == 1);
    gw_process(&g, GW_D2C, &b, 8000);
    CHECK(gw_pop(&g, 8000, &o) == 1 && o.fr.can_id == 0x183 && gw_pop(&g, 9000, &o) == 0);
    CHECK(gw_next_due(&g) == INT64_MAX);
}

/* A babble flood: the first frame at the window's first instant, the next due one period later
 * (gw_next_due tells the loop when), each a plain classic frame (reserved bytes 0: a nonzero
 * len8_dlc would be a DLC 9..15 frame where the interface allows it). */
static void test_babble_timing_and_frame(void) {
    gw_out_t o;
    setup("fault kind=babble babble_id=0x005 dir=d2c rate_hz=1000 start_us=10000");
    CHECK(gw_babble(&g, 1000 + 9999, &o) == 0);
    CHECK(gw_babble(&g, 1000 + 10000, &o) == 1 && o.fr.can_id == 0x005 && o.dir == GW_D2C);
    CHECK(o.fr.__pad == 0 && o.fr.__res0 == 0 && o.fr.len8_dlc == 0 && o.seq == 0 &&
          o.due_sync == 0);
    CHECK(o.due_us == 11000);
    CHECK(gw_next_due(&g) == 12000);
    CHECK(gw_babble(&g, 11999, &o) == 0 && gw_babble(&g, 12000, &o) == 1);
    CHECK(gw_next_due(&g) == 13000);
}

/* Edge cases of the fault logic: a dropped SYNC still counts and releases the frames waiting for
 * it (to the front of the queue), corrupt on a frame without payload changes nothing (and does not
 * crash), "clock dt_us=1" counts SYNCs like any other dt. */
static void test_fault_edges(void) {
    char err[200];
    gw_out_t o;
    setup("fault kind=delay ids=0x181 delay_syncs=1");
    CHECK(gw_parse_line(&g, "fault kind=delay ids=0x182 delay_us=3000", err, sizeof err) == 0);
    CHECK(gw_parse_line(&g, "fault kind=drop ids=0x080 dir=c2d", err, sizeof err) == 0);
    struct can_frame a = frame(0x181, 7, 1), b = frame(0x182, 7, 2), sync = frame(GW_SYNC_ID, 1, 2);
    gw_process(&g, GW_D2C, &b, 2000);    /* due 5000 */
    gw_process(&g, GW_D2C, &a, 2100);    /* waits for the next SYNC */
    gw_process(&g, GW_C2D, &sync, 3000); /* dropped, counted */
    CHECK(g.syncs == 2);
    CHECK(gw_pop(&g, 3000, &o) == 1 && o.fr.can_id == 0x181);
    CHECK(gw_pop(&g, 4999, &o) == 0 && gw_pop(&g, 5000, &o) == 1 && o.fr.can_id == 0x182);

    setup("fault kind=corrupt ids=0x182 bits=8");
    struct can_frame empty = frame(0x182, 0, 0);
    gw_process(&g, GW_D2C, &empty, 2000);
    CHECK(gw_pop(&g, 2000, &o) == 1 && o.fr.can_dlc == 0 && o.fr.data[0] == 0 &&
          g.st.hit[GW_CORRUPT] == 1);

    gw_init(&g);
    CHECK(gw_parse_line(&g, "clock dt_us=1", err, sizeof err) == 0);
    CHECK(gw_parse_line(&g, "fault kind=drop ids=0x182 start_us=2 end_us=3", err, sizeof err) == 0);
    int passed[5];
    for (int k = 1; k <= 5; k++) { /* 1 ms of wall time per cycle; cycle k is t = k - 1 µs */
        gw_process(&g, GW_C2D, &sync, k * 1000);
        CHECK(gw_pop(&g, k * 1000, &o) == 1);
        struct can_frame fb = frame(0x182, 7, (uint8_t)k);
        gw_process(&g, GW_D2C, &fb, k * 1000 + 100);
        passed[k - 1] = gw_pop(&g, k * 1000 + 100, &o);
    }
    CHECK(passed[0] && passed[1] && !passed[2] && passed[3] && passed[4]);
}

/* xorshift64* (Vigna, gw.c's generator) written out here: x ^= x >> 12, x ^= x << 25,
 * x ^= x >> 27, output x * 0x2545F4914F6CDD1D. A babble frame's payload is its next output. */
static uint64_t ref_xorshift(uint64_t *s) {
    uint64_t x = *s;
    x ^= x >> 12;
    x ^= x << 25;
    x ^= x >> 27;
    *s = x;
    return x * 0x2545F4914F6CDD1DULL;
}

static void test_generator_and_zero_state(void) {
    gw_out_t o;
    char err[200];
    setup("fault kind=babble babble_id=0x005 dir=d2c rate_hz=1000");
    uint64_t st = g.f[0].rng;
    for (int k = 0; k < 3; k++) {
        CHECK(gw_babble(&g, 1000 + 1000 * k, &o) == 1);
        uint64_t want = ref_xorshift(&st), got;
        memcpy(&got, o.fr.data, 8);
        CHECK(got == want);
    }
    /* the seed whose mixed state is 0 (xorshift stays 0 from there): the state is made 1 */
    gw_init(&g);
    CHECK(gw_parse_line(&g, "fault kind=drop prob=0.5 seed=7455892031829466891", err, sizeof err) ==
          0);
    CHECK(g.f[0].rng != 0);
    struct can_frame sync = frame(GW_SYNC_ID, 1, 1);
    gw_process(&g, GW_C2D, &sync, 1000);
    int passed = 0;
    for (int i = 0; i < 100; i++) {
        passed += through(GW_D2C, 0x181, i + 1, &o);
    }
    CHECK(passed > 20 && passed < 80);
}

/* The queue holds GW_QUEUE frames; one more is dropped and counted. */
static void test_queue_full(void) {
    gw_out_t o;
    setup("fault kind=delay ids=0x182 delay_us=1000000");
    struct can_frame f = frame(0x182, 7, 1);
    for (int i = 0; i < GW_QUEUE + 1; i++) {
        gw_process(&g, GW_D2C, &f, 2000);
    }
    CHECK(g.nq == GW_QUEUE && g.st.queue_full == 1);
    int n = 0;
    while (gw_pop(&g, 1002000, &o)) {
        n++;
    }
    CHECK(n == GW_QUEUE);
}

/* corrupt_dlc to a longer DLC: the bytes the frame did not have are zeros, whatever the buffer
 * held past the old DLC. */
static void test_corrupt_dlc_zeroes_the_new_bytes(void) {
    gw_out_t o;
    setup("fault kind=corrupt_dlc ids=0x182 dlc=8 bits=0");
    struct can_frame f = frame(0x182, 3, 0x11);
    memset(f.data + 1, 0xEE, 7);
    gw_process(&g, GW_D2C, &f, 2000);
    CHECK(gw_pop(&g, 2000, &o) == 1 && o.fr.can_dlc == 8 && o.fr.data[0] == 0x11);
    CHECK(o.fr.data[1] == 0xEE && o.fr.data[2] == 0xEE);
    int zeros = 0;
    for (int b = 3; b < 8; b++) {
        zeros += o.fr.data[b] == 0;
    }
    CHECK(zeros == 5);
}

/* A marker named by a reorder is held like any named frame, also by the first fault line (index
 * 0): it goes out once, after the frame that overtakes it, and is not put behind anything. */
static void test_marker_held_by_the_first_reorder(void) {
    gw_out_t o;
    char err[200];
    setup("marker 0x170");
    CHECK(gw_parse_line(&g, "fault kind=reorder ids=0x170 dir=d2c count=1 hold_us=5000", err,
                        sizeof err) == 0);
    CHECK(g.n == 1);
    struct can_frame sd = frame(0x170, 2, 3), other = frame(0x183, 7, 5);
    gw_process(&g, GW_D2C, &sd, 2000);
    CHECK(gw_pop(&g, 2000, &o) == 0); /* held */
    gw_process(&g, GW_D2C, &other, 2100);
    CHECK(gw_pop(&g, 2100, &o) == 1 && o.fr.can_id == 0x183);
    CHECK(gw_pop(&g, 2100, &o) == 1 && o.fr.can_id == 0x170);
    CHECK(gw_pop(&g, 9000, &o) == 0); /* once */
    CHECK(g.st.marker_behind == 0 && g.st.hit[GW_REORDER] == 1);
    /* held, it is not also put behind a delayed frame: it goes out alone hold_us after it came */
    setup("marker 0x170");
    CHECK(gw_parse_line(&g, "fault kind=reorder ids=0x170 dir=d2c count=1 hold_us=5000", err,
                        sizeof err) == 0);
    CHECK(gw_parse_line(&g, "fault kind=delay ids=0x182 delay_us=40000", err, sizeof err) == 0);
    struct can_frame fb = frame(0x182, 7, 1);
    gw_process(&g, GW_D2C, &fb, 2000);
    gw_process(&g, GW_D2C, &sd, 2010);
    CHECK(gw_next_due(&g) == 7010);
    CHECK(gw_babble(&g, 7010, &o) == 0);
    CHECK(gw_pop(&g, 7010, &o) == 1 && o.fr.can_id == 0x170);
    CHECK(gw_pop(&g, 42000, &o) == 1 && o.fr.can_id == 0x182);
    CHECK(g.st.marker_behind == 0);
}

/* The marker releases a held frame once; a later frame is not followed by a second copy. It waits
 * behind a delayed frame even when that is the only one queued. Babble ends with its window: no
 * more wake-ups for it; a sender that fell behind resumes without a burst. */
static void test_marker_and_babble_more(void) {
    gw_out_t o;
    char err[200];
    setup("marker 0x170");
    CHECK(gw_parse_line(&g, "fault kind=reorder ids=0x184 dir=d2c count=1 hold_us=5000", err,
                        sizeof err) == 0);
    struct can_frame fb4 = frame(0x184, 7, 4), sd = frame(0x170, 2, 3), other = frame(0x185, 7, 5);
    gw_process(&g, GW_D2C, &fb4, 2000);
    gw_process(&g, GW_D2C, &sd, 2010);
    CHECK(gw_pop(&g, 2010, &o) == 1 && o.fr.can_id == 0x184 && gw_pop(&g, 2010, &o) == 1);
    gw_process(&g, GW_D2C, &other, 2020);
    CHECK(gw_pop(&g, 2020, &o) == 1 && o.fr.can_id == 0x185 && gw_pop(&g, 9000, &o) == 0);

    setup("marker 0x170");
    CHECK(gw_parse_line(&g, "fault kind=delay ids=0x182 delay_us=40000", err, sizeof err) == 0);
    struct can_frame fb = frame(0x182, 7, 1);
    gw_process(&g, GW_D2C, &fb, 2000);
    gw_process(&g, GW_D2C, &sd, 2010);
    CHECK(gw_pop(&g, 41999, &o) == 0 && gw_pop(&g, 42000, &o) == 1 && o.fr.can_id == 0x182);
    CHECK(gw_pop(&g, 42000, &o) == 1 && o.fr.can_id == 0x170);

    setup("fault kind=babble babble_id=0x001 dir=c2d rate_hz=1000 start_us=0 end_us=5000");
    int n = 0;
    for (int64_t t = 0; t <= 8000; t += 500) {
        while (gw_babble(&g, 1000 + t, &o)) {
            n++;
        }
    }
    CHECK(n == 5 && gw_next_due(&g) == INT64_MAX);
    setup("fault kind=babble babble_id=0x001 dir=c2d rate_hz=1000");
    CHECK(gw_babble(&g, 1000, &o) == 1);
    n = 0;
    while (gw_babble(&g, 1000 + 40000, &o)) { /* 40 ms later: one now, not forty */
        n++;
    }
    CHECK(n == 1 && gw_next_due(&g) == 42000);
    /* 10 ms late exactly is not yet behind: the missed frames follow at once */
    setup("fault kind=babble babble_id=0x001 dir=c2d rate_hz=1000");
    CHECK(gw_babble(&g, 1000, &o) == 1);
    n = 0;
    while (gw_babble(&g, 1000 + 11000, &o)) {
        n++;
    }
    CHECK(n == 11);
    /* 10 ms and 1 µs late is behind: one frame, then on the new grid */
    setup("fault kind=babble babble_id=0x001 dir=c2d rate_hz=1000");
    CHECK(gw_babble(&g, 1000, &o) == 1);
    n = 0;
    while (gw_babble(&g, 1000 + 11001, &o)) {
        n++;
    }
    CHECK(n == 1 && gw_next_due(&g) == 13001);

    /* count=3: at most three flood frames (gw.h: at most this many frames hit) */
    setup("fault kind=babble babble_id=0x001 dir=c2d rate_hz=1000 count=3");
    n = 0;
    for (int64_t t = 0; t <= 8000; t += 500) {
        while (gw_babble(&g, 1000 + t, &o)) {
            n++;
        }
    }
    CHECK(n == 3 && g.st.hit[GW_BABBLE] == 3 && gw_next_due(&g) == INT64_MAX);

    /* ID 0x000 (NMT) is a frame like others: an all-IDs fault hits it (it is not exempt), a fault
     * naming other IDs does not */
    setup("fault kind=drop");
    CHECK(through(GW_C2D, 0x000, 10, &o) == 0);
    setup("fault kind=drop ids=0x182");
    CHECK(through(GW_C2D, 0x000, 10, &o) == 1 && through(GW_D2C, 0x182, 20, &o) == 0);

    /* a dropped SYNC releases the only frame waiting for it */
    setup("fault kind=delay ids=0x181 delay_syncs=1");
    CHECK(gw_parse_line(&g, "fault kind=drop ids=0x080 dir=c2d", err, sizeof err) == 0);
    struct can_frame a = frame(0x181, 7, 1), sync = frame(GW_SYNC_ID, 1, 2);
    gw_process(&g, GW_D2C, &a, 2100);
    gw_process(&g, GW_C2D, &sync, 3000);
    CHECK(gw_pop(&g, 3000, &o) == 1 && o.fr.can_id == 0x181);
}

static void test_config_errors(void) {
    char err[300];
    gw_init(&g);
    CHECK(gw_parse_line(&g, "fault kind=smash", err, sizeof err) != 0 && strstr(err, "kind:"));
    CHECK(gw_parse_line(&g, "fault kind=drop prob=2", err, sizeof err) != 0 &&
          strstr(err, "prob:"));
    CHECK(gw_parse_line(&g, "fault kind=drop ids=0x800", err, sizeof err) != 0 &&
          strstr(err, "ids:"));
    CHECK(gw_parse_line(&g, "fault kind=drop start_us=5 end_us=5", err, sizeof err) != 0 &&
          strstr(err, "end_us:"));
    CHECK(gw_parse_line(&g, "fault dir=c2d", err, sizeof err) != 0 && strstr(err, "kind: missing"));
    CHECK(gw_parse_line(&g, "fault kind=babble", err, sizeof err) != 0 && strstr(err, "dir:"));
    CHECK(gw_parse_line(&g, "fault kind=drop dir=up", err, sizeof err) != 0 &&
          strstr(err, "dir: must be c2d, d2c or both"));
    /* every direction keyword (GW_DIR_NAMES, generated) gives its direction */
    const int n0 = g.n;
    CHECK(gw_parse_line(&g, "fault kind=drop dir=c2d", err, sizeof err) == 0 &&
          g.f[n0].dir == GW_C2D);
    CHECK(gw_parse_line(&g, "fault kind=drop dir=d2c", err, sizeof err) == 0 &&
          g.f[n0 + 1].dir == GW_D2C);
    CHECK(gw_parse_line(&g, "fault kind=drop dir=both", err, sizeof err) == 0 &&
          g.f[n0 + 2].dir == GW_BOTH);
    gw_init(&g);
    CHECK(gw_parse_line(&g, "fault kind=drop bogus=1", err, sizeof err) != 0 &&
          strstr(err, "bogus:"));
    CHECK(gw_parse_line(&g, "frobnicate", err, sizeof err) != 0 && strstr(err, "directive"));
    CHECK(gw_parse_line(&g, "  # comment only", err, sizeof err) == 0 && g.n == 0);
    FILE *f = fopen("test_gateway_bad.cfg", "w");
    CHECK(f != NULL);
    if (f) {
        fputs("# ok\nfault kind=drop\nfault kind=delay delay_us=-1\n", f);
        fclose(f);
        gw_init(&g);
        CHECK(gw_load(&g, "test_gateway_bad.cfg", err, sizeof err) != 0);
        CHECK(strstr(err, "test_gateway_bad.cfg:3: delay_us:") != NULL);
        remove("test_gateway_bad.cfg");
    }
}

int main(void) {
    test_forward_and_window();
    test_no_fault_before_first_sync();
    test_single_and_burst();
    test_probability_is_seeded();
    test_exempt_ids();
    test_delay_keeps_order();
    test_duplicate();
    test_reorder();
    test_corrupt();
    test_babble();
    test_sync_clock();
    test_marker();
    test_faults_compose();
    test_reorder_every_frame();
    test_corrupt_stays_in_the_payload();
    test_sync_release_order();
    test_reorder_release_once();
    test_babble_timing_and_frame();
    test_fault_edges();
    test_generator_and_zero_state();
    test_queue_full();
    test_corrupt_dlc_zeroes_the_new_bytes();
    test_marker_and_babble_more();
    test_marker_held_by_the_first_reorder();
    test_config_errors();
    return check_report("test_gateway");
}
