/* See gw.h. */
#include "gw.h"

#include <errno.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

static const char *const KINDS[GW_N_KINDS] = GW_KIND_NAMES;

const char *gw_kind_name(int kind) {
    return kind >= 0 && kind < GW_N_KINDS ? KINDS[kind] : "?";
}

void gw_init(gw_t *g) {
    memset(g, 0, sizeof *g);
}

/* xorshift64* (Vigna): a small, seedable, reproducible generator. */
static uint64_t rng_next(uint64_t *s) {
    uint64_t x = *s;
    x ^= x >> 12;
    x ^= x << 25;
    x ^= x >> 27;
    *s = x;
    return x * 0x2545F4914F6CDD1DULL;
}

static double rng_unit(uint64_t *s) {
    return (double)(rng_next(s) >> 11) * (1.0 / 9007199254740992.0);
}

/* ---------------------------------------------------------------- config */

static int set_err(char *err, size_t n, const char *key, const char *msg, const char *val) {
    snprintf(err, n, "%s: %s (got '%s')", key, msg, val);
    return -1;
}

static int parse_i64(const char *v, int64_t lo, int64_t hi, int64_t *out) {
    char *end;
    errno = 0;
    long long x = strtoll(v, &end, 0);
    if (errno || end == v || *end || x < lo || x > hi) {
        return -1;
    }
    *out = x;
    return 0;
}

static int parse_f64(const char *v, double lo, double hi, double *out) {
    char *end;
    errno = 0;
    double x = strtod(v, &end);
    if (errno || end == v || *end || !isfinite(x) || x < lo || x > hi) {
        return -1;
    }
    *out = x;
    return 0;
}

static int parse_ids(const char *v, uint32_t *ids, int max, int *n) {
    char buf[256];
    if (strlen(v) >= sizeof buf) {
        return -1;
    }
    strcpy(buf, v);
    *n = 0;
    for (char *save = NULL, *t = strtok_r(buf, ",", &save); t; t = strtok_r(NULL, ",", &save)) {
        int64_t id;
        if (*n >= max || parse_i64(t, 0, 0x7FF, &id) != 0) {
            return -1;
        }
        ids[(*n)++] = (uint32_t)id;
    }
    return *n > 0 ? 0 : -1;
}

static int find_kind(const char *v) {
    for (int k = 0; k < GW_N_KINDS; k++) {
        if (strcmp(v, KINDS[k]) == 0) {
            return k;
        }
    }
    return -1;
}

/* One key=value of a fault line. */
static int fault_key(gw_fault_t *f, const char *k, const char *v, char *err, size_t n) {
    int64_t i;
    if (strcmp(k, "kind") == 0) {
        f->kind = find_kind(v);
        return f->kind < 0 ? set_err(err, n, k,
                                     "unknown fault kind (drop, delay, duplicate, reorder, "
                                     "corrupt, corrupt_dlc, babble, link_down)",
                                     v)
                           : 0;
    }
    if (strcmp(k, "dir") == 0) {
        static const char *const DIRS[] = GW_DIR_NAMES;
        f->dir = 0;
        for (int d = GW_C2D; d <= GW_BOTH; d++) {
            if (strcmp(v, DIRS[d - GW_C2D]) == 0) {
                f->dir = d;
            }
        }
        return f->dir ? 0 : set_err(err, n, k, "must be c2d, d2c or both", v);
    }
    if (strcmp(k, "ids") == 0) {
        return parse_ids(v, f->ids, GW_MAX_IDS, &f->n_ids) == 0
                   ? 0
                   : set_err(err, n, k, "must be 1..16 comma-separated 11-bit IDs", v);
    }
    struct {
        const char *name;
        int64_t lo, hi, *dst;
    } ints[] = {{"start_us", 0, INT64_MAX / 4, &f->start_us},
                {"end_us", 1, INT64_MAX / 4, &f->end_us},
                {"delay_us", 0, 60000000, &f->delay_us},
                {"delay_syncs", 0, 100000, &f->delay_syncs},
                {"hold_us", 1, 60000000, &f->hold_us}};
    for (size_t j = 0; j < sizeof ints / sizeof ints[0]; j++) {
        if (strcmp(k, ints[j].name) == 0) {
            return parse_i64(v, ints[j].lo, ints[j].hi, ints[j].dst) == 0
                       ? 0
                       : set_err(err, n, k, "must be an integer in range", v);
        }
    }
    if (strcmp(k, "count") == 0 || strcmp(k, "seed") == 0 || strcmp(k, "bits") == 0 ||
        strcmp(k, "dlc") == 0 || strcmp(k, "babble_id") == 0) {
        int64_t hi = k[0] == 'b' && k[1] == 'i' ? 64
                     : k[0] == 'd'              ? 8
                     : k[0] == 'b'              ? 0x7FF
                                                : INT64_MAX;
        if (parse_i64(v, 0, hi, &i) != 0) {
            return set_err(err, n, k, "must be an integer in range", v);
        }
        if (k[0] == 'c') {
            f->count = (uint64_t)i;
        } else if (k[0] == 's') {
            f->seed = (uint64_t)i;
        } else if (k[1] == 'i') {
            f->bits = (uint32_t)i;
        } else if (k[0] == 'd') {
            f->dlc = (uint8_t)i;
        } else {
            f->babble_id = (uint32_t)i;
        }
        return 0;
    }
    if (strcmp(k, "prob") == 0) {
        return parse_f64(v, 0.0, 1.0, &f->prob) == 0 ? 0
                                                     : set_err(err, n, k, "must be in [0, 1]", v);
    }
    if (strcmp(k, "rate_hz") == 0) {
        return parse_f64(v, 1.0, 1e6, &f->rate_hz) == 0
                   ? 0
                   : set_err(err, n, k, "must be in [1, 1e6]", v);
    }
    return set_err(err, n, k, "unknown key", v);
}

static int parse_fault(gw_t *g, char *rest, char *err, size_t n) {
    if (g->n >= GW_MAX_FAULTS) {
        snprintf(err, n, "fault: more than %d faults", GW_MAX_FAULTS);
        return -1;
    }
    gw_fault_t f;
    memset(&f, 0, sizeof f);
    f.kind = -1;
    f.dir = GW_BOTH;
    f.end_us = INT64_MAX / 4;
    f.prob = 1.0;
    f.seed = 1;
    f.hold_us = 20000;
    f.rate_hz = 8000.0; /* ~ a 1 Mbit/s classic CAN bus full of 8-byte frames */
    f.bits = 1;
    for (char *save = NULL, *t = strtok_r(rest, " \t", &save); t;
         t = strtok_r(NULL, " \t", &save)) {
        char *eq = strchr(t, '=');
        if (eq == NULL || eq == t) {
            return set_err(err, n, "fault", "expected key=value", t);
        }
        *eq = '\0';
        if (fault_key(&f, t, eq + 1, err, n) != 0) {
            return -1;
        }
    }
    if (f.kind < 0) {
        snprintf(err, n, "kind: missing");
        return -1;
    }
    if (f.end_us <= f.start_us) {
        snprintf(err, n, "end_us: must be after start_us");
        return -1;
    }
    if (f.kind == GW_CORRUPT && f.bits == 0) {
        snprintf(err, n, "bits: must be >= 1 for corrupt");
        return -1;
    }
    if (f.kind == GW_BABBLE && f.dir == GW_BOTH) {
        snprintf(err, n,
                 "dir: babble needs one side (c2d: flood on the drive side, d2c: controller)");
        return -1;
    }
    f.rng = f.seed * 0x9E3779B97F4A7C15ULL + 0x632BE59BD9B4E019ULL + (uint64_t)g->n;
    if (f.rng == 0) {
        f.rng = 1;
    }
    g->f[g->n++] = f;
    return 0;
}

/* "bus ...", "bus_node ...", "bus_answer ...": the bit-timed bus (gw.h). */
/* "bus_error key=value ...": one bit-error window (gw.h). */
static int parse_bus_error(gw_bus_t *b, char *rest, char *err, size_t n) {
    if (b->n_errs == GW_BUS_RULES) {
        return set_err(err, n, "bus_error", "too many lines of this kind", rest);
    }
    int i = b->n_errs;
    b->err_id[i] = 0xFFFFFFFFu;
    b->err_node[i] = -1;
    b->err_count[i] = 1;
    b->err_start_us[i] = 0;
    b->err_end_us[i] = INT64_MAX;
    b->err_rate[i] = 0.0;
    for (char *save = NULL, *t = strtok_r(rest, " \t", &save); t;
         t = strtok_r(NULL, " \t", &save)) {
        char *eq = strchr(t, '=');
        if (!eq) {
            return set_err(err, n, "bus_error", "expected key=value", t);
        }
        *eq = '\0';
        const char *k = t, *v = eq + 1;
        int ok = -1, nid = 0;
        if (strcmp(k, "ids") == 0) {
            ok = parse_ids(v, &b->err_id[i], 1, &nid);
        } else if (strcmp(k, "node") == 0) {
            ok = parse_i64(v, 0, 7, &b->err_node[i]);
        } else if (strcmp(k, "count") == 0) {
            ok = parse_i64(v, 0, INT64_MAX, &b->err_count[i]);
        } else if (strcmp(k, "start_us") == 0) {
            ok = parse_i64(v, 0, INT64_MAX / 2000, &b->err_start_us[i]);
        } else if (strcmp(k, "end_us") == 0) {
            ok = parse_i64(v, 0, INT64_MAX / 2000, &b->err_end_us[i]);
        } else if (strcmp(k, "rate") == 0) {
            char *end = NULL;
            errno = 0;
            double r = strtod(v, &end);
            ok = errno || end == v || *end || !(r > 0.0 && r <= 1.0) ? -1 : 0;
            b->err_rate[i] = r;
        } else {
            return set_err(err, n, k, "unknown key here (ids, node, count, start_us, end_us, rate)",
                           v);
        }
        if (ok != 0) {
            return set_err(err, n, k,
                           "bad value (ids: one 11-bit ID, node 0..7, count >= 0, times >= 0, "
                           "0 < rate <= 1)",
                           v);
        }
    }
    b->n_errs++;
    return 0;
}

static int parse_bus(gw_bus_t *b, const char *what, char *rest, char *err, size_t n) {
    if (strcmp(what, "bus_error") == 0) {
        return parse_bus_error(b, rest, err, n);
    }
    int is_node = strcmp(what, "bus_node") == 0, is_ans = strcmp(what, "bus_answer") == 0;
    if ((is_node && b->n_nodes == GW_BUS_NODES) || (is_ans && b->n_rules == GW_BUS_RULES)) {
        return set_err(err, n, what, "too many lines of this kind", rest);
    }
    int got_ids = 0, got_for = 0;
    for (char *save = NULL, *t = strtok_r(rest, " \t", &save); t;
         t = strtok_r(NULL, " \t", &save)) {
        char *eq = strchr(t, '=');
        if (!eq) {
            return set_err(err, n, what, "expected key=value", t);
        }
        *eq = '\0';
        const char *k = t, *v = eq + 1;
        int ok = -1;
        if (!is_node && !is_ans && strcmp(k, "bitrate") == 0) {
            ok = parse_i64(v, 1000, 1000000, &b->bitrate);
        } else if (!is_node && !is_ans && strcmp(k, "queue") == 0) {
            ok = parse_i64(v, 1, 256, &b->queue);
        } else if (!is_node && !is_ans && strcmp(k, "restart_ms") == 0) {
            ok = parse_i64(v, 0, 3600000, &b->restart_ms);
        } else if (!is_node && !is_ans && strcmp(k, "seed") == 0) {
            ok = parse_i64(v, 0, INT64_MAX, &b->seed);
        } else if (!is_node && !is_ans && strcmp(k, "clock") == 0) {
            b->lockstep = strcmp(v, "lockstep") == 0 ? 1 : strcmp(v, "realtime") == 0 ? 0 : -1;
            ok = b->lockstep < 0 ? -1 : 0;
        } else if (strcmp(k, "ids") == 0 && (is_node || is_ans)) {
            ok = parse_ids(v, is_node ? b->node_ids[b->n_nodes] : b->ans_ids[b->n_rules],
                           GW_BUS_IDS, is_node ? &b->node_n[b->n_nodes] : &b->ans_n[b->n_rules]);
            got_ids = 1;
        } else if (strcmp(k, "owner") == 0 && is_node) {
            ok = parse_i64(v, 1, 127, &b->node_owner[b->n_nodes]);
        } else if (strcmp(k, "for") == 0 && is_ans) {
            ok = parse_ids(v, b->ans_for[b->n_rules], GW_BUS_IDS, &b->for_n[b->n_rules]);
            got_for = 1;
        } else {
            return set_err(err, n, k, "unknown key here", v);
        }
        if (ok != 0) {
            return set_err(
                err, n, k,
                "bad value (bitrate 1000..1000000, queue 1..256, clock lockstep|realtime, "
                "restart_ms 0..3600000, seed >= 0, owner 1..127, ids/for: comma-separated "
                "11-bit IDs)",
                v);
        }
    }
    if ((is_node && !got_ids) || (is_ans && (!got_ids || !got_for))) {
        return set_err(err, n, what, is_node ? "needs ids=" : "needs ids= and for=", "");
    }
    b->n_nodes += is_node;
    b->n_rules += is_ans;
    if (!is_node && !is_ans && b->queue == 0) {
        b->queue = 16;
    }
    return 0;
}

int gw_parse_line(gw_t *g, const char *line, char *err, size_t errlen) {
    char buf[1024];
    if (strlen(line) >= sizeof buf) {
        snprintf(err, errlen, "line: longer than %zu characters", sizeof buf - 1);
        return -1;
    }
    strcpy(buf, line);
    char *hash = strchr(buf, '#');
    if (hash) {
        *hash = '\0';
    }
    char *p = buf + strspn(buf, " \t\r");
    size_t len = strlen(p);
    while (len && (p[len - 1] == ' ' || p[len - 1] == '\t' || p[len - 1] == '\r')) {
        p[--len] = '\0';
    }
    if (*p == '\0') {
        return 0;
    }
    if (strncmp(p, "fault", 5) == 0 && (p[5] == ' ' || p[5] == '\t')) {
        return parse_fault(g, p + 6, err, errlen);
    }
    for (int i = 0; i < 4; i++) {
        static const char *const bus_words[4] = {"bus", "bus_node", "bus_answer", "bus_error"};
        size_t w = strlen(bus_words[i]);
        if (strncmp(p, bus_words[i], w) == 0 && (p[w] == ' ' || p[w] == '\t')) {
            return parse_bus(&g->bus, bus_words[i], p + w + 1, err, errlen);
        }
    }
    if (strncmp(p, "clock dt_us=", 12) == 0) {
        return parse_i64(p + 12, 1, 10000000, &g->dt_us) == 0
                   ? 0
                   : set_err(err, errlen, "clock", "dt_us must be an integer in [1, 1e7]", p + 12);
    }
    if (strncmp(p, "exempt", 6) == 0 && (p[6] == ' ' || p[6] == '\t')) {
        int n;
        if (parse_ids(p + 7 + strspn(p + 7, " \t"), g->exempt + g->n_exempt,
                      GW_MAX_EXEMPT - g->n_exempt, &n) != 0) {
            return set_err(err, errlen, "exempt", "must be comma-separated 11-bit IDs", p + 7);
        }
        g->n_exempt += n;
        return 0;
    }
    if (strncmp(p, "marker", 6) == 0 && (p[6] == ' ' || p[6] == '\t')) {
        int n;
        if (g->n_exempt >= GW_MAX_EXEMPT ||
            parse_ids(p + 7 + strspn(p + 7, " \t"), &g->marker_id, 1, &n) != 0) {
            return set_err(err, errlen, "marker", "must be one 11-bit ID", p + 7);
        }
        g->has_marker = 1;
        g->exempt[g->n_exempt++] = g->marker_id; /* untouched by every fault that names no IDs */
        return 0;
    }
    return set_err(err, errlen, "directive",
                   "must be 'fault', 'exempt', 'marker', 'clock dt_us=N', 'bus', 'bus_node', "
                   "'bus_answer' or 'bus_error'",
                   p);
}

int gw_load(gw_t *g, const char *path, char *err, size_t errlen) {
    FILE *fh = fopen(path, "r");
    if (fh == NULL) {
        snprintf(err, errlen, "%s: cannot open: %s", path, strerror(errno));
        return -1;
    }
    char line[1100], msg[400];
    int lineno = 0, rc = 0;
    while (fgets(line, sizeof line, fh)) {
        lineno++;
        line[strcspn(line, "\n")] = '\0';
        if (gw_parse_line(g, line, msg, sizeof msg) != 0) {
            snprintf(err, errlen, "%s:%d: %s", path, lineno, msg);
            rc = -1;
            break;
        }
    }
    fclose(fh);
    return rc;
}

/* ---------------------------------------------------------------- processing */

static int exempt(const gw_t *g, uint32_t id) {
    for (int i = 0; i < g->n_exempt; i++) {
        if (g->exempt[i] == id) {
            return 1;
        }
    }
    return 0;
}

/* Window, direction, ID and count of fault f for a frame of ID id going dir at scenario time t. */
static int matches(const gw_t *g, const gw_fault_t *f, int dir, uint32_t id, int64_t t) {
    if (!g->started || t < f->start_us || t >= f->end_us || !(f->dir & dir)) {
        return 0;
    }
    if (f->count && f->hits >= f->count) {
        return 0;
    }
    if (f->n_ids == 0) {
        return !exempt(g, id);
    }
    for (int i = 0; i < f->n_ids; i++) {
        if (f->ids[i] == id) {
            return 1;
        }
    }
    return 0;
}

/* matches() and the fault's probability draw (one draw per matching frame). */
static int hit(gw_t *g, gw_fault_t *f, int dir, uint32_t id, int64_t t) {
    if (!matches(g, f, dir, id, t)) {
        return 0;
    }
    if (f->prob < 1.0 && !(rng_unit(&f->rng) < f->prob)) {
        return 0;
    }
    f->hits++;
    g->st.hit[f->kind]++;
    return 1;
}

static void enqueue_at(gw_t *g, const struct can_frame *fr, int dir, int64_t due_us,
                       uint64_t due_sync) {
    if (g->nq >= GW_QUEUE) {
        g->st.queue_full++;
        return;
    }
    size_t i = g->nq;
    while (i > 0 && g->q[i - 1].due_us > due_us) { /* stable: after every entry due no later */
        i--;
    }
    memmove(&g->q[i + 1], &g->q[i], (g->nq - i) * sizeof g->q[0]);
    g->q[i] = (gw_out_t){*fr, dir, due_us, g->seq++, due_sync};
    g->nq++;
}

static void enqueue(gw_t *g, const struct can_frame *fr, int dir, int64_t due_us) {
    enqueue_at(g, fr, dir, due_us, 0);
}

/* After SYNC number g->syncs was queued: the frames waiting for it are due now, after it (in
 * their arrival order), then the queue is put back in (due, seq) order by an insertion sort. */
static void release_syncs(gw_t *g, int64_t now_us) {
    for (size_t i = 0; i < g->nq; i++) {
        if (g->q[i].due_us == INT64_MAX && g->q[i].due_sync <= g->syncs) {
            g->q[i].due_us = now_us;
            g->q[i].seq = g->seq++;
        }
    }
    for (size_t i = 1; i < g->nq; i++) {
        gw_out_t o = g->q[i];
        size_t j = i;
        while (j > 0 && (g->q[j - 1].due_us > o.due_us ||
                         (g->q[j - 1].due_us == o.due_us && g->q[j - 1].seq > o.seq))) {
            g->q[j] = g->q[j - 1];
            j--;
        }
        g->q[j] = o;
    }
}

static int64_t scn_time(const gw_t *g, int64_t now_us) {
    return g->dt_us > 0 ? (int64_t)(g->syncs - 1) * g->dt_us : now_us - g->t0_us;
}

static void corrupt(gw_fault_t *f, struct can_frame *fr, int change_dlc) {
    if (change_dlc) {
        uint8_t old = fr->can_dlc > 8 ? 8 : fr->can_dlc;
        fr->can_dlc = f->dlc;
        /* what a receiver of the longer frame would see: zeros (the bound is the array's own) */
        memset(fr->data + old, 0, sizeof fr->data - old);
    }
    int nbits = (fr->can_dlc > 8 ? 8 : fr->can_dlc) * 8;
    for (uint32_t i = 0; i < f->bits && nbits > 0; i++) {
        uint64_t bit = rng_next(&f->rng) % (uint64_t)nbits;
        fr->data[bit / 8] ^= (uint8_t)(1u << (bit % 8));
    }
}

void gw_process(gw_t *g, int dir, const struct can_frame *in, int64_t now_us) {
    g->st.rx[dir]++;
    uint32_t id = in->can_id & CAN_SFF_MASK;
    int plain = !(in->can_id & (CAN_EFF_FLAG | CAN_RTR_FLAG | CAN_ERR_FLAG));
    int is_sync = dir == GW_C2D && plain && id == GW_SYNC_ID && in->can_dlc == 1;
    if (is_sync) {
        g->syncs++;
        if (!g->started) {
            g->started = 1;
            g->t0_us = now_us;
        }
    }
    int64_t t = scn_time(g, now_us);
    struct can_frame fr = *in;
    int64_t due = now_us;
    uint64_t due_sync = 0;
    int copies = 1;
    int held_by = -1;
    for (int i = 0; i < g->n; i++) {
        gw_fault_t *f = &g->f[i];
        if (f->kind == GW_REORDER && f->held && f->held_dir == dir) {
            continue; /* this frame releases the held one (below); it is not held itself */
        }
        if (f->kind == GW_BABBLE || !hit(g, f, dir, id, t)) {
            continue;
        }
        switch (f->kind) {
        case GW_DROP:
        case GW_LINK_DOWN:
            copies = 0;
            break;
        case GW_DELAY:
            due += f->delay_us;
            if (f->delay_syncs) {
                due_sync = g->syncs + (uint64_t)f->delay_syncs;
            }
            break;
        case GW_DUPLICATE:
            copies = copies ? 2 : 0;
            break;
        case GW_CORRUPT:
        case GW_CORRUPT_DLC:
            corrupt(f, &fr, f->kind == GW_CORRUPT_DLC);
            break;
        case GW_REORDER:
            held_by = i;
            break;
        default:
            break;
        }
        if (copies == 0) {
            break;
        }
    }
    if (copies && held_by < 0 && g->has_marker && plain && id == g->marker_id) {
        /* The end-of-answer marker says the frames before it are out: it must not pass them. */
        int behind_any = 0;
        for (int i = 0; i < g->n; i++) {
            gw_fault_t *f = &g->f[i];
            if (f->kind == GW_REORDER && f->held && f->held_dir == dir) {
                enqueue(g, &f->held_fr, dir, due);
                f->held = 0;
                behind_any = 1;
            }
        }
        int64_t behind = due;
        for (size_t j = 0; j < g->nq; j++) {
            if (g->q[j].dir == dir && g->q[j].due_us != INT64_MAX && g->q[j].due_us > behind) {
                behind = g->q[j].due_us;
            }
        }
        if (behind > due) {
            behind_any = 1;
            due = behind;
        }
        g->st.marker_behind += (uint64_t)behind_any;
    }
    if (copies && held_by >= 0) {
        gw_fault_t *f = &g->f[held_by];
        f->held = 1;
        f->held_dir = dir;
        f->held_fr = fr;
        f->held_until_us = due + f->hold_us;
        copies = 0;
    }
    for (int c = 0; c < copies; c++) {
        enqueue_at(g, &fr, dir, due_sync ? INT64_MAX : due, due_sync);
    }
    if (is_sync) {
        release_syncs(g, now_us);
    }
    for (int i = 0; i < g->n; i++) { /* a frame in the held one's direction: it goes after it */
        gw_fault_t *f = &g->f[i];
        if (f->kind == GW_REORDER && f->held && i != held_by && f->held_dir == dir) {
            enqueue(g, &f->held_fr, dir, due);
            f->held = 0;
        }
    }
}

int gw_pop(gw_t *g, int64_t now_us, gw_out_t *out) {
    if (g->nq == 0 || g->q[0].due_us > now_us) {
        return 0;
    }
    *out = g->q[0];
    g->nq--;
    memmove(&g->q[0], &g->q[1], g->nq * sizeof g->q[0]);
    g->st.tx[out->dir]++;
    return 1;
}

int64_t gw_next_due(const gw_t *g) {
    int64_t next = g->nq ? g->q[0].due_us : INT64_MAX;
    for (int i = 0; i < g->n; i++) {
        const gw_fault_t *f = &g->f[i];
        if (f->kind == GW_REORDER && f->held && f->held_until_us < next) {
            next = f->held_until_us;
        }
        if (f->kind != GW_BABBLE || !g->started || (f->count && f->hits >= f->count)) {
            continue;
        }
        if (f->babbling && f->next_babble_us < next) {
            next = f->next_babble_us; /* the opening of a window is seen at the next wake-up */
        }
    }
    return next;
}

int gw_babble(gw_t *g, int64_t now_us, gw_out_t *out) {
    for (int i = 0; i < g->n; i++) {
        gw_fault_t *f = &g->f[i];
        if (f->kind == GW_REORDER && f->held && f->held_until_us <= now_us) {
            enqueue(g, &f->held_fr, f->held_dir, now_us);
            f->held = 0; /* nothing followed within hold_us: sent late, alone */
        }
    }
    if (!g->started) {
        return 0;
    }
    int64_t t = scn_time(g, now_us);
    for (int i = 0; i < g->n; i++) {
        gw_fault_t *f = &g->f[i];
        if (f->kind != GW_BABBLE) {
            continue;
        }
        int open = t >= f->start_us && t < f->end_us && !(f->count && f->hits >= f->count);
        if (!open) {
            f->babbling = 0;
            continue;
        }
        int64_t period = (int64_t)llround(1e6 / f->rate_hz);
        if (period < 1) {
            period = 1;
        }
        if (!f->babbling || f->next_babble_us < now_us - 10000) {
            f->babbling = 1;
            f->next_babble_us = now_us; /* window opened, or the sender fell behind: no burst */
        }
        if (f->next_babble_us > now_us) {
            continue;
        }
        f->next_babble_us += period;
        f->hits++;
        g->st.hit[GW_BABBLE]++;
        memset(out, 0, sizeof *out);
        out->fr.can_id = f->babble_id;
        out->fr.can_dlc = 8;
        uint64_t r = rng_next(&f->rng);
        memcpy(out->fr.data, &r, 8);
        out->dir = f->dir;
        out->due_us = now_us;
        g->st.tx[f->dir]++;
        return 1;
    }
    return 0;
}
