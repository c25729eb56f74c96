/* The gateway's config parser (tools/gw.c, the directives of gw.h and docs/faults.md, docs/bus.md):
 * every key's range at both ends, the defaults, the limits on lines and IDs, and that each error
 * names its key. A scenario's fault file is user input: a value outside its range must be refused
 * with the key named, never taken as another value. */
#include <stddef.h>
#include <stdint.h>
#include <stdio.h>
#include <string.h>

#include "check.h"
#include "gw.h"

static gw_t g;
static char err[400];

/* The line parses. */
static int ok(const char *line) {
    int rc = gw_parse_line(&g, line, err, sizeof err);
    if (rc != 0) {
        fprintf(stderr, "refused: '%s': %s\n", line, err);
    }
    return rc == 0;
}

/* The line is refused and the message starts with "key:". */
static int bad(const char *line, const char *key) {
    int rc = gw_parse_line(&g, line, err, sizeof err);
    size_t n = strlen(key);
    int named = strncmp(err, key, n) == 0 && err[n] == ':';
    if (rc != -1 || !named) {
        fprintf(stderr, "'%s': rc %d, err '%s' (expected -1 and '%s:')\n", line, rc, rc ? err : "",
                key);
    }
    return rc == -1 && named; /* gw.h: 0, or -1 with "key: message" */
}

/* One fault line with one key=value (printf-formatted) after kind=K; the new fault or NULL. */
static const gw_fault_t *fault_with(const char *kind, const char *kv) {
    char line[600];
    snprintf(line, sizeof line, "fault kind=%s %s", kind, kv);
    gw_init(&g);
    return ok(line) && g.n == 1 ? &g.f[0] : NULL;
}

static int refused(const char *kind, const char *kv, const char *key) {
    char line[600];
    snprintf(line, sizeof line, "fault kind=%s %s", kind, kv);
    gw_init(&g);
    return bad(line, key) && g.n == 0;
}

static void test_kinds(void) {
    static const char *const names[GW_N_KINDS] = {
        "drop", "delay", "duplicate", "reorder", "corrupt", "corrupt_dlc", "babble", "link_down"};
    for (int k = 0; k < GW_N_KINDS; k++) {
        CHECK(strcmp(gw_kind_name(k), names[k]) == 0);
        const gw_fault_t *f = fault_with(names[k], "dir=c2d"); /* babble needs one side */
        CHECK(f && f->kind == k);
    }
    CHECK(strcmp(gw_kind_name(-1), "?") == 0);
    CHECK(strcmp(gw_kind_name(GW_N_KINDS), "?") == 0);
    CHECK(refused("dropx", "", "kind"));
    CHECK(refused("", "", "kind"));
}

/* The defaults of docs/faults.md: both directions, every ID, an open window from the first SYNC,
 * every matching frame (prob 1, no count), one bit, 8000 frames/s of babble, 20 ms of hold. */
static void test_fault_defaults(void) {
    gw_init(&g);
    CHECK(ok("fault kind=drop"));
    const gw_fault_t *f = &g.f[0];
    CHECK(f->dir == GW_BOTH && f->n_ids == 0 && f->start_us == 0 && f->end_us == INT64_MAX / 4);
    CHECK(f->prob == 1.0 && f->count == 0 && f->seed == 1 && f->bits == 1);
    CHECK(f->delay_us == 0 && f->delay_syncs == 0 && f->hold_us == 20000);
    CHECK(f->rate_hz == 8000.0 && f->dlc == 0 && f->babble_id == 0 && f->hits == 0);
    CHECK(f->rng != 0); /* xorshift64* stays at 0 from a zero state */
    /* the latest start the parser takes still leaves the default window open */
    char kv[80];
    snprintf(kv, sizeof kv, "start_us=%lld", (long long)(INT64_MAX / 4 - 1));
    f = fault_with("drop", kv);
    CHECK(f && f->start_us == INT64_MAX / 4 - 1 && f->end_us == INT64_MAX / 4);
}

/* key=lo and key=hi are taken (and stored), lo - 1 and hi + 1 refused with the key named. */
static int64_t field_at(const gw_fault_t *f, size_t off) {
    int64_t v;
    memcpy(&v, (const char *)f + off, sizeof v);
    return v;
}

static void check_range(const char *kind, const char *key, long long lo, long long hi, size_t off) {
    char kv[80];
    snprintf(kv, sizeof kv, "%s=%lld", key, lo);
    const gw_fault_t *f = fault_with(kind, kv);
    CHECK(f != NULL);
    CHECK(f && field_at(f, off) == lo);
    snprintf(kv, sizeof kv, "%s=%lld", key, hi);
    f = fault_with(kind, kv);
    CHECK(f != NULL);
    CHECK(f && field_at(f, off) == hi);
    if (lo > INT64_MIN) {
        snprintf(kv, sizeof kv, "%s=%lld", key, lo - 1);
        CHECK(refused(kind, kv, key));
    }
    if (hi < INT64_MAX) {
        snprintf(kv, sizeof kv, "%s=%lld", key, hi + 1);
        CHECK(refused(kind, kv, key));
    }
}

static void test_integer_ranges(void) {
    const gw_fault_t *f = fault_with("drop", "start_us=0");
    CHECK(f && f->start_us == 0);
    CHECK(refused("drop", "start_us=-1", "start_us"));
    /* start_us = INT64_MAX / 4 is in range, but leaves the default window empty */
    CHECK(refused("drop", "start_us=2305843009213693951", "end_us"));
    check_range("drop", "end_us", 1, INT64_MAX / 4, offsetof(gw_fault_t, end_us));
    check_range("delay", "delay_us", 0, 60000000, offsetof(gw_fault_t, delay_us));
    check_range("delay", "delay_syncs", 0, 100000, offsetof(gw_fault_t, delay_syncs));
    check_range("reorder", "hold_us", 1, 60000000, offsetof(gw_fault_t, hold_us));
    /* end_us=0 is out of range (its own message), not "before start_us" */
    CHECK(refused("drop", "end_us=0", "end_us") && strstr(err, "range"));
    CHECK(refused("drop", "start_us=2305843009213693952", "start_us")); /* INT64_MAX / 4 + 1 */
    /* the unsigned keys: count and seed up to INT64_MAX, bits 0..64, dlc 0..8, babble_id 11 bits */
    f = fault_with("corrupt", "count=9223372036854775807 seed=0 bits=64");
    CHECK(f && f->count == (uint64_t)INT64_MAX && f->seed == 0 && f->bits == 64 && f->rng != 0);
    f = fault_with("corrupt_dlc", "count=0 seed=9223372036854775807 dlc=8 bits=0");
    CHECK(f && f->count == 0 && f->seed == (uint64_t)INT64_MAX && f->dlc == 8 && f->bits == 0);
    f = fault_with("babble", "dir=d2c babble_id=0x7FF count=5");
    CHECK(f && f->babble_id == 0x7FF && f->count == 5 && f->dir == GW_D2C);
    f = fault_with("corrupt_dlc", "dlc=0");
    CHECK(f && f->dlc == 0);
    CHECK(refused("corrupt", "bits=65", "bits"));
    CHECK(refused("corrupt_dlc", "dlc=9", "dlc"));
    CHECK(refused("babble", "dir=c2d babble_id=0x800", "babble_id"));
    CHECK(refused("drop", "count=-1", "count"));
    CHECK(refused("drop", "seed=-1", "seed"));
    CHECK(refused("drop", "count=9223372036854775808", "count")); /* beyond int64 */
    /* numbers in C's forms; anything else around them refused */
    f = fault_with("drop", "count=0x10");
    CHECK(f && f->count == 16);
    CHECK(refused("drop", "count=5x", "count"));
    CHECK(refused("drop", "count=", "count"));
    CHECK(refused("delay", "delay_us=1.5", "delay_us"));
}

static void test_real_ranges(void) {
    const gw_fault_t *f = fault_with("drop", "prob=0");
    CHECK(f && f->prob == 0.0);
    f = fault_with("drop", "prob=1");
    CHECK(f && f->prob == 1.0);
    f = fault_with("drop", "prob=0.25");
    CHECK(f && f->prob == 0.25);
    CHECK(refused("drop", "prob=1.0001", "prob"));
    CHECK(refused("drop", "prob=-0.0001", "prob"));
    CHECK(refused("drop", "prob=nan", "prob"));
    CHECK(refused("drop", "prob=0.5x", "prob"));
    CHECK(refused("drop", "prob=", "prob"));
    CHECK(refused("drop", "prob=1e999", "prob")); /* out of double range: ERANGE */
    f = fault_with("babble", "dir=c2d rate_hz=1");
    CHECK(f && f->rate_hz == 1.0);
    f = fault_with("babble", "dir=c2d rate_hz=1e6");
    CHECK(f && f->rate_hz == 1e6);
    CHECK(refused("babble", "dir=c2d rate_hz=0.999", "rate_hz"));
    CHECK(refused("babble", "dir=c2d rate_hz=1000001", "rate_hz"));
    CHECK(refused("babble", "dir=c2d rate_hz=inf", "rate_hz"));
}

static void test_ids(void) {
    const gw_fault_t *f = fault_with("drop", "ids=0x000,0x7FF,0x182");
    CHECK(f && f->n_ids == 3 && f->ids[0] == 0 && f->ids[1] == 0x7FF && f->ids[2] == 0x182);
    char kv[300] = "ids=";
    for (int i = 0; i < GW_MAX_IDS; i++) {
        snprintf(kv + strlen(kv), sizeof kv - strlen(kv), "%s0x%X", i ? "," : "", 0x100 + i);
    }
    f = fault_with("drop", kv); /* GW_MAX_IDS (16) IDs */
    CHECK(f && f->n_ids == GW_MAX_IDS && f->ids[GW_MAX_IDS - 1] == 0x100 + GW_MAX_IDS - 1);
    strcat(kv, ",0x1FF");
    CHECK(refused("drop", kv, "ids")); /* one more */
    CHECK(refused("drop", "ids=0x800", "ids"));
    CHECK(refused("drop", "ids=-1", "ids"));
    CHECK(refused("drop", "ids=", "ids"));
    CHECK(refused("drop", "ids=,", "ids"));
    CHECK(refused("drop", "ids=0x182,x", "ids"));
    char longv[400] = "ids=0x1";
    while (strlen(longv) < 4 + 256) {
        strcat(longv, "0"); /* 0x1000...: far too long a value for the ID buffer */
    }
    CHECK(refused("drop", longv, "ids"));
    /* the longest value the ID buffer takes: 255 characters (one ID in leading zeros), not 256 */
    char zeros[300] = "ids=";
    memset(zeros + 4, '0', 254);
    strcpy(zeros + 4 + 254, "1");
    f = fault_with("drop", zeros);
    CHECK(f && f->n_ids == 1 && f->ids[0] == 1);
    memmove(zeros + 5, zeros + 4, strlen(zeros + 4) + 1);
    CHECK(strlen(zeros + 4) == 256 && refused("drop", zeros, "ids"));
}

static void test_fault_rules(void) {
    CHECK(fault_with("drop", "start_us=5 end_us=6") != NULL);
    CHECK(refused("drop", "start_us=6 end_us=5", "end_us"));
    CHECK(refused("drop", "start_us=5 end_us=5", "end_us"));
    CHECK(refused("corrupt", "bits=0", "bits"));
    CHECK(fault_with("corrupt", "bits=1") != NULL);
    CHECK(fault_with("corrupt_dlc", "bits=0") != NULL);
    CHECK(refused("babble", "dir=both", "dir"));
    CHECK(refused("babble", "", "dir"));
    CHECK(fault_with("drop", "dir=both") != NULL);
    CHECK(refused("drop", "dir=", "dir"));
    CHECK(refused("drop", "dir=c2dx", "dir"));
    CHECK(refused("drop", "bogus=1", "bogus"));
    CHECK(refused("drop", "=1", "fault"));
    CHECK(refused("drop", "count", "fault"));
    /* a later key wins; the line's keys in any order */
    const gw_fault_t *f = fault_with("drop", "dir=c2d dir=d2c");
    CHECK(f && f->dir == GW_D2C);
    gw_init(&g);
    CHECK(ok("fault dir=c2d kind=delay delay_us=5"));
    CHECK(g.n == 1 && g.f[0].kind == GW_DELAY && g.f[0].dir == GW_C2D && g.f[0].delay_us == 5);
    /* GW_MAX_FAULTS lines, not one more */
    gw_init(&g);
    int all = 1;
    for (int i = 0; i < GW_MAX_FAULTS; i++) {
        all &= gw_parse_line(&g, "fault kind=drop count=1", err, sizeof err) == 0;
    }
    CHECK(all && g.n == GW_MAX_FAULTS);
    CHECK(bad("fault kind=drop", "fault") && g.n == GW_MAX_FAULTS);
    /* the same seed on two lines: each fault draws a stream of its own */
    gw_init(&g);
    CHECK(ok("fault kind=drop prob=0.5 seed=7") && ok("fault kind=drop prob=0.5 seed=7"));
    CHECK(g.f[0].rng != g.f[1].rng);
}

static void test_lines(void) {
    gw_init(&g);
    CHECK(ok("") && ok("   ") && ok("\t\r") && ok("# a comment") && ok("  # indented") && g.n == 0);
    CHECK(ok("fault\tkind=drop\tcount=2") && g.n == 1 && g.f[0].count == 2);
    CHECK(ok("  fault kind=delay delay_us=7 \t\r") && g.n == 2 && g.f[1].delay_us == 7);
    CHECK(ok("fault kind=drop count=3 # the rest is a comment count=4") && g.f[2].count == 3);
    CHECK(ok("fault kind=drop count=4\r") && g.f[3].count == 4); /* a CRLF file */
    CHECK(ok("fault kind=drop  count=5") && g.f[4].count == 5);  /* two spaces between keys */
    CHECK(bad("faultkind=drop", "directive"));
    CHECK(bad("fault", "directive"));
    CHECK(bad("Fault kind=drop", "directive"));
    CHECK(bad("frobnicate 1", "directive"));
    /* a line of 1023 characters is taken, of 1024 refused */
    char line[1100];
    memset(line, ' ', sizeof line);
    memcpy(line, "fault kind=drop", 15);
    line[1023] = '\0';
    gw_init(&g);
    CHECK(ok(line) && g.n == 1);
    line[1023] = ' ';
    line[1024] = '\0';
    CHECK(bad(line, "line") && g.n == 1);
    CHECK(strcmp(err, "line: longer than 1023 characters") == 0);
    /* trailing blanks end no value: "clock dt_us=5 \t" is dt_us 5 */
    gw_init(&g);
    CHECK(ok("clock dt_us=5 \t") && g.dt_us == 5);
    CHECK(ok("clock dt_us=6\t") && g.dt_us == 6);
    CHECK(ok("clock dt_us=7 ") && g.dt_us == 7);
}

static void test_clock_exempt_marker(void) {
    gw_init(&g);
    CHECK(ok("clock dt_us=1") && g.dt_us == 1);
    CHECK(ok("clock dt_us=10000000") && g.dt_us == 10000000);
    CHECK(ok("clock dt_us=20000") && g.dt_us == 20000);
    CHECK(bad("clock dt_us=0", "clock") && bad("clock dt_us=10000001", "clock"));
    CHECK(bad("clock dt_us=", "clock") && bad("clock dt_us=20ms", "clock"));
    CHECK(bad("clock dt=5", "directive"));

    gw_init(&g);
    CHECK(ok("exempt 0x281,0x282"));
    CHECK(ok("exempt\t0x283"));
    CHECK(ok("exempt   0x284")); /* spaces before the list */
    CHECK(g.n_exempt == 4 && g.exempt[0] == 0x281 && g.exempt[1] == 0x282 && g.exempt[2] == 0x283 &&
          g.exempt[3] == 0x284);
    CHECK(bad("exempt 0x800", "exempt") && strstr(err, "(got '0x800')"));
    CHECK(bad("exempt", "directive") && bad("exempt ", "directive"));
    CHECK(bad("exempts 0x1", "directive"));
    CHECK(g.n_exempt == 4);
    for (int i = 0; i < 2 * GW_MAX_EXEMPT && g.n_exempt < GW_MAX_EXEMPT; i++) { /* over lines */
        char l[40];
        snprintf(l, sizeof l, "exempt 0x%X", 0x300 + g.n_exempt);
        CHECK(ok(l));
    }
    CHECK(g.n_exempt == GW_MAX_EXEMPT && g.exempt[GW_MAX_EXEMPT - 1] == 0x300 + GW_MAX_EXEMPT - 1);
    CHECK(bad("exempt 0x400", "exempt") && g.n_exempt == GW_MAX_EXEMPT);
    CHECK(bad("marker 0x170", "marker") && !g.has_marker); /* the marker needs an exempt slot */

    gw_init(&g);
    CHECK(ok("marker\t 0x170") && g.has_marker && g.marker_id == 0x170);
    CHECK(g.n_exempt == 1 && g.exempt[0] == 0x170);
    CHECK(bad("marker", "directive") && bad("markers 0x170", "directive"));
    gw_init(&g);
    CHECK(bad("marker 0x170,0x171", "marker") && !g.has_marker && g.n_exempt == 0);
    CHECK(strstr(err, "(got '0x170,0x171')"));
    CHECK(bad("clock dt_us=0", "clock") && strstr(err, "(got '0')"));
    CHECK(bad("marker ", "directive"));
    /* GW_MAX_EXEMPT - 1 exempt IDs leave room for the marker */
    gw_init(&g);
    for (int i = 0; i < 2 * GW_MAX_EXEMPT && g.n_exempt < GW_MAX_EXEMPT - 1; i++) {
        char l[40];
        snprintf(l, sizeof l, "exempt 0x%X", 0x300 + g.n_exempt);
        CHECK(ok(l));
    }
    CHECK(ok("marker 0x170") && g.n_exempt == GW_MAX_EXEMPT &&
          g.exempt[GW_MAX_EXEMPT - 1] == 0x170);
}

static void test_bus(void) {
    gw_init(&g);
    CHECK(g.bus.bitrate == 0); /* no "bus" line: the bus is not timed */
    CHECK(ok("bus bitrate=1000") && g.bus.bitrate == 1000 && g.bus.queue == 16);
    CHECK(ok("bus bitrate=1000000 queue=1 clock=lockstep") && g.bus.bitrate == 1000000 &&
          g.bus.queue == 1 && g.bus.lockstep == 1);
    CHECK(ok("bus\tqueue=256 clock=realtime") && g.bus.queue == 256 && g.bus.lockstep == 0);
    CHECK(bad("bus bitrate=999", "bitrate") && bad("bus bitrate=1000001", "bitrate"));
    CHECK(bad("bus queue=0", "queue") && bad("bus queue=257", "queue"));
    CHECK(bad("bus clock=wall", "clock"));
    CHECK(bad("bus bitrate", "bus") && bad("bus for=0x181", "for"));
    CHECK(bad("bus ids=0x181", "ids") && strstr(err, "unknown key") &&
          strstr(err, "(got '0x181')"));
    CHECK(bad("bus bitrate=5", "bitrate") && strstr(err, "bad value") && strstr(err, "(got '5')"));
    CHECK(bad("busbitrate=1000", "directive"));

    gw_init(&g);
    CHECK(ok("bus_node ids=0x681,0x682") && g.bus.n_nodes == 1 && g.bus.node_n[0] == 2 &&
          g.bus.node_ids[0][0] == 0x681 && g.bus.node_ids[0][1] == 0x682);
    CHECK(g.bus.queue == 0 && g.bus.n_rules == 0); /* a node line is not the bus's switch */
    CHECK(bad("bus_node", "directive") && bad("bus_node queue=2", "queue") &&
          bad("bus_node bitrate=1000", "bitrate") && bad("bus_node clock=lockstep", "clock"));
    CHECK(bad("bus_node for=0x1", "for") && bad("bus_node x", "bus_node"));
    CHECK(bad("bus_node ids=0x800", "ids") && g.bus.n_nodes == 1);
    gw_init(&g);
    for (int i = 0; i < GW_BUS_NODES; i++) {
        CHECK(ok("bus_node ids=0x100"));
    }
    CHECK(g.bus.n_nodes == GW_BUS_NODES);
    CHECK(bad("bus_node ids=0x100", "bus_node") && g.bus.n_nodes == GW_BUS_NODES);
    char ids[300] = "bus_node ids=";
    for (int i = 0; i < GW_BUS_IDS; i++) {
        snprintf(ids + strlen(ids), sizeof ids - strlen(ids), "%s0x%X", i ? "," : "", 0x200 + i);
    }
    gw_init(&g);
    CHECK(ok(ids) && g.bus.node_n[0] == GW_BUS_IDS);
    strcat(ids, ",0x1");
    CHECK(bad(ids, "ids"));

    gw_init(&g);
    CHECK(ok("bus_answer ids=0x201,0x202 for=0x181") && g.bus.n_rules == 1 && g.bus.ans_n[0] == 2 &&
          g.bus.for_n[0] == 1 && g.bus.ans_ids[0][1] == 0x202 && g.bus.ans_for[0][0] == 0x181);
    CHECK(g.bus.n_nodes == 0);
    CHECK(bad("bus_answer ids=0x201", "bus_answer") && bad("bus_answer for=0x181", "bus_answer"));
    CHECK(bad("bus_answer ids=0x201 for=0x800", "for") && bad("bus_answer queue=1", "queue"));
    CHECK(g.bus.n_rules == 1);
    for (int i = 1; i < GW_BUS_RULES; i++) {
        CHECK(ok("bus_answer for=0x181 ids=0x201"));
    }
    CHECK(g.bus.n_rules == GW_BUS_RULES);
    CHECK(bad("bus_answer ids=0x201 for=0x181", "bus_answer") && g.bus.n_rules == GW_BUS_RULES);
}

static void test_bus_error(void) {
    gw_init(&g);
    CHECK(bad("bus_error", "directive") && g.bus.n_errs == 0);
    CHECK(ok("bus_error start_us=0") && g.bus.n_errs == 1); /* the defaults: any ID, any node, 1 */
    CHECK(ok("bus_error count=2") && g.bus.n_errs == 2);
    CHECK(g.bus.err_id[0] == 0xFFFFFFFFu && g.bus.err_node[0] == -1 && g.bus.err_count[0] == 1 &&
          g.bus.err_start_us[0] == 0 && g.bus.err_end_us[0] == INT64_MAX);
    CHECK(g.bus.err_count[1] == 2 && g.bus.err_node[1] == -1 && g.bus.err_start_us[1] == 0 &&
          g.bus.err_end_us[1] == INT64_MAX && g.bus.err_id[1] == 0xFFFFFFFFu);
    CHECK(ok("bus_error end_us=0") && g.bus.err_end_us[2] == 0);
    gw_init(&g);
    CHECK(ok("bus_error ids=0x181 node=7 count=0 start_us=0 end_us=4611686018427387"));
    CHECK(g.bus.err_id[0] == 0x181 && g.bus.err_node[0] == 7 && g.bus.err_count[0] == 0 &&
          g.bus.err_end_us[0] == INT64_MAX / 2000);
    CHECK(ok("bus_error\tnode=0 start_us=4611686018427387 count=9223372036854775807"));
    CHECK(g.bus.err_node[1] == 0 && g.bus.err_start_us[1] == INT64_MAX / 2000 &&
          g.bus.err_count[1] == INT64_MAX);
    CHECK(bad("bus_error node=8", "node") && bad("bus_error node=-1", "node"));
    CHECK(bad("bus_error count=-1", "count") && bad("bus_error start_us=-1", "start_us"));
    CHECK(bad("bus_error end_us=-1", "end_us"));
    CHECK(bad("bus_error start_us=4611686018427388", "start_us"));
    CHECK(bad("bus_error end_us=4611686018427388", "end_us"));
    CHECK(bad("bus_error ids=0x181,0x182", "ids") && bad("bus_error ids=0x800", "ids"));
    CHECK(bad("bus_error bitrate=1000", "bitrate") && strstr(err, "unknown key"));
    CHECK(bad("bus_error node", "bus_error"));
    CHECK(bad("bus_error node=9", "node") && strstr(err, "bad value") && strstr(err, "(got '9')"));
    CHECK(g.bus.n_errs == 2);
    for (int i = 2; i < GW_BUS_RULES; i++) {
        CHECK(ok("bus_error node=1"));
    }
    CHECK(g.bus.n_errs == GW_BUS_RULES);
    CHECK(bad("bus_error node=1", "bus_error") && g.bus.n_errs == GW_BUS_RULES);
}

/* The bus-error rate (0 < rate <= 1, a whole number token), the restart policy (0..3600000 ms),
 * the errors' seed (>= 0) and a node's owner (a drive's node ID, 1..127): each at its edges. */
static void test_bus_error_rate_restart_seed_owner(void) {
    gw_init(&g);
    CHECK(ok("bus_error rate=1") && g.bus.err_rate[0] == 1.0);
    CHECK(ok("bus_error rate=0.25") && g.bus.err_rate[1] == 0.25);
    CHECK(ok("bus_error rate=1e-9") && g.bus.err_rate[2] == 1e-9);
    CHECK(g.bus.n_errs == 3);
    CHECK(bad("bus_error rate=0", "rate") && bad("bus_error rate=1.0000001", "rate"));
    CHECK(bad("bus_error rate=-0.5", "rate") && bad("bus_error rate=0.5x", "rate"));
    CHECK(bad("bus_error rate=", "rate") && bad("bus_error rate=abc", "rate"));
    CHECK(bad("bus_error rate=1e-999", "rate")); /* ERANGE: underflow */
    CHECK(bad("bus_error rate=nan", "rate") && g.bus.n_errs == 3);

    gw_init(&g);
    CHECK(g.bus.restart_ms == 0 && g.bus.seed == 0);
    CHECK(ok("bus bitrate=500000 restart_ms=0 seed=0") && g.bus.restart_ms == 0 && g.bus.seed == 0);
    CHECK(ok("bus restart_ms=1 seed=1") && g.bus.restart_ms == 1 && g.bus.seed == 1);
    CHECK(ok("bus restart_ms=3600000 seed=9223372036854775807") && g.bus.restart_ms == 3600000 &&
          g.bus.seed == INT64_MAX);
    CHECK(bad("bus restart_ms=3600001", "restart_ms") && bad("bus restart_ms=-1", "restart_ms"));
    CHECK(bad("bus seed=-1", "seed") && g.bus.restart_ms == 3600000);
    CHECK(bad("bus_node ids=0x181 restart_ms=1", "restart_ms") &&
          bad("bus_answer ids=0x201 for=0x181 seed=1", "seed"));

    gw_init(&g);
    CHECK(ok("bus_node ids=0x181 owner=1") && g.bus.node_owner[0] == 1);
    CHECK(ok("bus_node ids=0x182 owner=127") && g.bus.node_owner[1] == 127);
    CHECK(ok("bus_node ids=0x183") && g.bus.node_owner[2] == 0); /* none */
    CHECK(bad("bus_node ids=0x184 owner=0", "owner") &&
          bad("bus_node ids=0x184 owner=128", "owner"));
    CHECK(bad("bus owner=1", "owner") && g.bus.n_nodes == 3);
}

static void test_load(void) {
    gw_init(&g);
    CHECK(gw_load(&g, "no_such_dir/gw.cfg", err, sizeof err) == -1);
    CHECK(strstr(err, "no_such_dir/gw.cfg: cannot open") == err);
    FILE *f = fopen("test_gw_config.cfg", "w");
    CHECK(f != NULL);
    if (!f) {
        return;
    }
    fputs("# a CRLF file\r\nexempt 0x281\r\n\r\nfault kind=drop count=2\r\nmarker 0x170\r\n", f);
    fclose(f);
    gw_init(&g);
    CHECK(gw_load(&g, "test_gw_config.cfg", err, sizeof err) == 0);
    CHECK(g.n == 1 && g.f[0].count == 2 && g.n_exempt == 2 && g.has_marker);
    f = fopen("test_gw_config.cfg", "w");
    CHECK(f != NULL);
    if (f) {
        fputs("exempt 0x281\n\n# x\nclock dt_us=20000\nfault kind=drop\nbus queue=0\nfault "
              "kind=drop\n",
              f);
        fclose(f);
        gw_init(&g);
        CHECK(gw_load(&g, "test_gw_config.cfg", err, sizeof err) == -1);
        CHECK(strstr(err, "test_gw_config.cfg:6: queue:") == err);
        CHECK(g.n == 1); /* loading stops at the bad line */
    }
    remove("test_gw_config.cfg");
}

int main(void) {
    test_kinds();
    test_fault_defaults();
    test_integer_ranges();
    test_real_ranges();
    test_ids();
    test_fault_rules();
    test_lines();
    test_clock_exempt_marker();
    test_bus();
    test_bus_error();
    test_bus_error_rate_restart_seed_owner();
    test_load();
    return check_report("test_gw_config");
}
