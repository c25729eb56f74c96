/* INI parser of the controller config; mirrors rig/inputs/ctrlconfig.py step by step (same checks
 * in the same order, same messages). The key tables (ctrl_params.h) and rig/inputs/ctrlconfig.py's
 * come from one declaration, protocol/ctrlparams.py; tests/unit/test_ctrlparams.py regenerates the
 * header and fails when it differs. The limits that belong to the wire format (CMD_Voltage range,
 * node IDs, channels) come from proto_bits.h, which tests/unit/test_protocol.py checks against the
 * DBC. */
#include "config.h"

#include <errno.h>
#include <math.h>
#include <stdarg.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "ctrl_params.h"
#include "proto_bits.h"

/* Kinds, rules, the key tables, INT_RANGE and CHOICES: generated from protocol/ctrlparams.py. */
typedef cp_key_t key_def_t;

static const char *const SECTIONS[] = {"controller", "channel",   "channel.1",
                                       "channel.2",  "channel.3", "channel.4"};
enum { N_SECTIONS = 6, SEC_CONTROLLER = 0, SEC_CHANNEL = 1 };
_Static_assert(N_SECTIONS == 2 + LAW_N_CHANNELS, "one [channel.N] section per channel");

typedef struct {
    int set;
    double value;
    int line;
} slot_t;

typedef struct {
    /* each section uses the first N_CONTROLLER_KEYS or N_CHANNEL_KEYS */
    slot_t v[N_SECTIONS][(int)N_CONTROLLER_KEYS > (int)N_CHANNEL_KEYS ? (int)N_CONTROLLER_KEYS
                                                                      : (int)N_CHANNEL_KEYS];
    int section_line[N_SECTIONS]; /* 0 = not seen */
} parse_t;

static int fail(char *err, size_t err_len, const char *name, int line, const char *fmt, ...) {
    int n = snprintf(err, err_len, "%s:%d: ", name, line);
    if (n >= 0 && (size_t)n < err_len) {
        va_list ap;
        va_start(ap, fmt);
        vsnprintf(err + n, err_len - (size_t)n, fmt, ap);
        va_end(ap);
    }
    return -1;
}

static int is_ws(char c) {
    return c == ' ' || c == '\t' || c == '\r' || c == '\n' || c == '\v' || c == '\f';
}

static int is_digit(char c) {
    return c >= '0' && c <= '9';
}

static const char *skip_sign(const char *s) {
    return (*s == '+' || *s == '-') ? s + 1 : s;
}

static const char *skip_digits(const char *s) {
    while (is_digit(*s)) {
        s++;
    }
    return s;
}

/* [+-]?[0-9]+ */
static int match_int(const char *s) {
    s = skip_sign(s);
    return is_digit(*s) && *skip_digits(s) == '\0';
}

/* [+-]?([0-9]+(\.[0-9]*)?|\.[0-9]+)([eE][+-]?[0-9]+)? -- no inf/nan/hex, unlike strtod. */
static int match_float(const char *s) {
    s = skip_sign(s);
    if (is_digit(*s)) {
        s = skip_digits(s);
        if (*s == '.') {
            s = skip_digits(s + 1);
        }
    } else if (*s == '.' && is_digit(s[1])) {
        s = skip_digits(s + 1);
    } else {
        return 0;
    }
    if (*s == 'e' || *s == 'E') {
        s = skip_sign(s + 1);
        if (!is_digit(*s)) {
            return 0;
        }
        s = skip_digits(s);
    }
    return *s == '\0';
}

/* "key 'k': must be ..., got 'text'": a value that breaks its key's rule. */
static int fail_rule(char *err, size_t err_len, const char *name, int line, const key_def_t *k,
                     const char *text) {
    switch (k->rule) {
    case RULE_POS:
        return fail(err, err_len, name, line, "key '%s': must be > 0, got '%s'", k->name, text);
    case RULE_NONNEG:
        return fail(err, err_len, name, line, "key '%s': must be >= 0, got '%s'", k->name, text);
    case RULE_VLIM:
        return fail(err, err_len, name, line,
                    "key '%s': must be > 0 and <= %d (CMD_Voltage range), got '%s'", k->name,
                    CMD_VOLTAGE_MAX_V, text);
    case RULE_BOOL:
        return fail(err, err_len, name, line, "key '%s': must be 0 or 1, got '%s'", k->name, text);
    case RULE_SYNC:
        return fail(err, err_len, name, line, "key '%s': must be 0 or 2..240, got '%s'", k->name,
                    text);
    case RULE_PROFILE:
    case RULE_DMODE:
        return fail(err, err_len, name, line, "key '%s': must be %s or %s, got '%s'", k->name,
                    CHOICES[k->rule][0], CHOICES[k->rule][1], text);
    default: /* RULE_CPR, RULE_NODE, RULE_COUNT */
        return fail(err, err_len, name, line, "key '%s': must be %lld..%lld, got '%s'", k->name,
                    INT_RANGE[k->rule].lo, INT_RANGE[k->rule].hi, text);
    }
}

int config_check_value(const cp_key_t *k, double v) {
    if (!isfinite(v)) {
        return CONFIG_VALUE_HIGH; /* NaN / inf: only an SDO write can bring one */
    }
    if (k->kind != KIND_F) {
        long long lo = k->kind == KIND_E ? 0 : INT_RANGE[k->rule].lo;
        long long hi = k->kind == KIND_E ? 1 : INT_RANGE[k->rule].hi;
        if (v < (double)lo || (k->rule == RULE_SYNC && v == 1.0)) {
            return CONFIG_VALUE_LOW;
        }
        return v > (double)hi ? CONFIG_VALUE_HIGH : CONFIG_VALUE_OK;
    }
    switch (k->rule) {
    case RULE_POS:
    case RULE_VLIM:
        if (!(v > 0.0)) {
            return CONFIG_VALUE_LOW;
        }
        return k->rule == RULE_VLIM && v > (double)CMD_VOLTAGE_MAX_V ? CONFIG_VALUE_HIGH
                                                                     : CONFIG_VALUE_OK;
    case RULE_NONNEG:
        return v >= 0.0 ? CONFIG_VALUE_OK : CONFIG_VALUE_LOW;
    default:
        return CONFIG_VALUE_OK;
    }
}

static int parse_value(const char *name, int line, const key_def_t *k, const char *text,
                       double *out, char *err, size_t err_len) {
    if (k->kind == KIND_E) {
        for (int i = 0; i < 2; i++) {
            if (strcmp(text, CHOICES[k->rule][i]) == 0) {
                *out = (double)i;
                return 0;
            }
        }
        return fail_rule(err, err_len, name, line, k, text);
    }
    if (k->kind == KIND_I) {
        if (!match_int(text)) {
            return fail(err, err_len, name, line, "key '%s': %s: '%s'", k->name,
                        match_float(text) ? "not an integer" : "not a number", text);
        }
        errno = 0;
        long long v = strtoll(text, NULL, 10);
        if (errno == ERANGE || config_check_value(k, (double)v) != CONFIG_VALUE_OK) {
            return fail_rule(err, err_len, name, line, k, text);
        }
        *out = (double)v;
        return 0;
    }
    if (!match_float(text)) {
        return fail(err, err_len, name, line, "key '%s': not a number: '%s'", k->name, text);
    }
    double v = strtod(text, NULL); /* correctly rounded (glibc), like Python's float() */
    if (!isfinite(v)) {
        return fail(err, err_len, name, line, "key '%s': not finite: '%s'", k->name, text);
    }
    if (config_check_value(k, v) != CONFIG_VALUE_OK) {
        return fail_rule(err, err_len, name, line, k, text);
    }
    *out = v;
    return 0;
}

/* Value and source line (0 = built-in default) of key for channel n (1..4). */
static slot_t chan(const parse_t *p, int n, int key) {
    const slot_t *own = &p->v[SEC_CHANNEL + n][key];
    if (own->set) {
        return *own;
    }
    if (p->v[SEC_CHANNEL][key].set) {
        return p->v[SEC_CHANNEL][key];
    }
    slot_t s = {1, key == K_NODE_ID ? (double)n : CHANNEL_KEYS[key].def, 0};
    return s;
}

#define SYNTAX_MSG "syntax: expected 'key = value' or '[section]'"

/* Remove trailing whitespace from s[0..len); returns the new length. */
static size_t rtrim(char *s, size_t len) {
    while (len > 0 && is_ws(s[len - 1])) {
        s[--len] = '\0';
    }
    return len;
}

/* Cut the comment off and trim: the line's content, *len its length. */
static char *strip_line(char *line, size_t *len) {
    /* A ';' or '#' preceded by whitespace starts a comment (so "a#b" stays a value). */
    size_t n = strlen(line);
    for (size_t i = 1; i < n; i++) {
        if ((line[i] == ';' || line[i] == '#') && (line[i - 1] == ' ' || line[i - 1] == '\t')) {
            line[i] = '\0';
            n = i;
            break;
        }
    }
    n = rtrim(line, n);
    while (is_ws(*line)) {
        line++;
        n--;
    }
    *len = n;
    return line;
}

/* "[name]" (line trimmed, len >= 1): the current section becomes name. */
static int parse_section(parse_t *p, int *section, const char *name, int lineno, char *line,
                         size_t len, char *err, size_t err_len) {
    if (line[len - 1] != ']' || len < 2) {
        return fail(err, err_len, name, lineno, SYNTAX_MSG);
    }
    line[len - 1] = '\0';
    char *sec = line + 1;
    while (is_ws(*sec)) {
        sec++;
    }
    rtrim(sec, strlen(sec));
    int found = -1;
    for (int i = 0; i < N_SECTIONS; i++) {
        if (strcmp(sec, SECTIONS[i]) == 0) {
            found = i;
        }
    }
    if (found < 0) {
        return fail(err, err_len, name, lineno,
                    "section '%s': unknown section (expected controller, channel, "
                    "channel.1..%d)",
                    sec, LAW_N_CHANNELS);
    }
    if (p->section_line[found]) {
        return fail(err, err_len, name, lineno,
                    "section '%s': duplicate section (first at line %d)", sec,
                    p->section_line[found]);
    }
    p->section_line[found] = lineno;
    *section = found;
    return 0;
}

/* Index of key in the key table of section, or -1. */
static int find_key(int section, const char *key) {
    const key_def_t *table = section == SEC_CONTROLLER ? CONTROLLER_KEYS : CHANNEL_KEYS;
    int n_keys = section == SEC_CONTROLLER ? N_CONTROLLER_KEYS : N_CHANNEL_KEYS;
    for (int i = 0; i < n_keys; i++) {
        if (strcmp(key, table[i].name) == 0) {
            return i;
        }
    }
    return -1;
}

/* "key = value" (line trimmed) in the current section. */
static int parse_key_value(parse_t *p, int section, const char *name, int lineno, char *line,
                           char *err, size_t err_len) {
    char *eq = strchr(line, '=');
    if (eq == NULL) {
        return fail(err, err_len, name, lineno, SYNTAX_MSG);
    }
    *eq = '\0';
    char *key = line;
    char *val = eq + 1;
    size_t kl = rtrim(key, strlen(key));
    while (is_ws(*val)) {
        val++;
    }
    if (kl == 0) {
        return fail(err, err_len, name, lineno, SYNTAX_MSG);
    }
    if (section < 0) {
        return fail(err, err_len, name, lineno, "key '%s': outside any section", key);
    }
    int k = find_key(section, key);
    if (k < 0) {
        return fail(err, err_len, name, lineno, "key '%s': unknown key in [%s]", key,
                    SECTIONS[section]);
    }
    slot_t *slot = &p->v[section][k];
    if (slot->set) {
        return fail(err, err_len, name, lineno,
                    "key '%s': duplicate key in [%s] (first at line %d)", key, SECTIONS[section],
                    slot->line);
    }
    const key_def_t *def = section == SEC_CONTROLLER ? &CONTROLLER_KEYS[k] : &CHANNEL_KEYS[k];
    double v = 0.0;
    if (parse_value(name, lineno, def, val, &v, err, err_len) != 0) {
        return -1;
    }
    *slot = (slot_t){1, v, lineno};
    return 0;
}

static int parse_line(parse_t *p, int *section, const char *name, int lineno, char *raw, char *err,
                      size_t err_len) {
    size_t len;
    char *line = strip_line(raw, &len);
    if (len == 0 || line[0] == '#' || line[0] == ';') {
        return 0;
    }
    if (line[0] == '[') {
        return parse_section(p, section, name, lineno, line, len, err, err_len);
    }
    return parse_key_value(p, *section, name, lineno, line, err, err_len);
}

typedef struct {
    const char *key;
    int line;
} cand_t;

/* The key set last in the file among cands (first on ties): the line that made the error. */
static cand_t latest(const cand_t *c, int n) {
    cand_t best = c[0];
    for (int i = 1; i < n; i++) {
        if (c[i].line > best.line) {
            best = c[i];
        }
    }
    return best;
}

/* D(z) of channel n must have a denominator and be causal: the error names the key set last. */
static int check_dz(const law_cfg_t *c, const slot_t a[3], const slot_t b[3], int n,
                    const char *name, char *err, size_t err_len) {
    static const char *const A_KEYS[] = {"a1", "a2", "a3"};
    static const char *const B_KEYS[] = {"b1", "b2", "b3"};
    if (c->a[0] == 0.0 && c->a[1] == 0.0 && c->a[2] == 0.0) {
        cand_t cands[3] = {{"a1", a[0].line}, {"a2", a[1].line}, {"a3", a[2].line}};
        cand_t bad = latest(cands, 3);
        return fail(err, err_len, name, bad.line,
                    "key '%s': a1 = a2 = a3 = 0 in channel %d (D(z) has no denominator)", bad.key,
                    n);
    }
    int lead = 0;
    while (c->a[lead] == 0.0) {
        lead++;
    }
    for (int j = 0; j < lead; j++) {
        if (c->b[j] != 0.0) {
            cand_t cands[4];
            int nc = 0;
            for (int i = 0; i < lead; i++) {
                cands[nc++] = (cand_t){A_KEYS[i], a[i].line};
            }
            cands[nc++] = (cand_t){B_KEYS[j], b[j].line};
            cand_t bad = latest(cands, nc);
            return fail(err, err_len, name, bad.line,
                        "key '%s': numerator degree exceeds denominator degree in channel %d "
                        "(D(z) not causal)",
                        bad.key, n);
        }
    }
    return 0;
}

/* The [controller] fields of cfg in CONTROLLER_KEYS order. */
static void controller_fields(ctrl_config_t *cfg, double *out[N_CONTROLLER_KEYS]) {
    double *ctl[] = {&cfg->dt_s,
                     &cfg->sync_timeout_s,
                     &cfg->peer_timeout_s,
                     &cfg->node_wait_s,
                     &cfg->fb_missing_max_cycles,
                     &cfg->fb_speed_limit_rad_s,
                     &cfg->fb_accel_limit_rad_s2,
                     &cfg->hb_consumer_s,
                     &cfg->emcy_node_id,
                     &cfg->profile,
                     &cfg->drive_mode,
                     &cfg->sync_counter,
                     &cfg->hb_producer_ms,
                     &cfg->drive_hb_ms,
                     &cfg->drive_hb_timeout_ms,
                     &cfg->rpdo_deadline_ms,
                     &cfg->sdo_timeout_ms,
                     &cfg->sdo_config,
                     &cfg->rpdo,
                     &cfg->tpdo,
                     &cfg->drive_fault_stop_all,
                     &cfg->enable_timeout_s,
                     &cfg->kt_over_ra,
                     &cfg->ke_v_s_rad,
                     &cfg->rated_torque_mnm,
                     &cfg->e2e,
                     &cfg->sdo_node_id};
    _Static_assert(sizeof ctl / sizeof ctl[0] == N_CONTROLLER_KEYS, "one field per key");
    memcpy(out, ctl, sizeof ctl);
}

static int resolve(const parse_t *p, const char *name, ctrl_config_t *cfg, char *err,
                   size_t err_len) {
    double *ctl[N_CONTROLLER_KEYS];
    controller_fields(cfg, ctl);
    for (int k = 0; k < N_CONTROLLER_KEYS; k++) {
        const slot_t *s = &p->v[SEC_CONTROLLER][k];
        *ctl[k] = s->set ? s->value : CONTROLLER_KEYS[k].def;
    }
    int node_line[LAW_N_CHANNELS];
    for (int n = 1; n <= LAW_N_CHANNELS; n++) {
        law_cfg_t *c = &cfg->ch[n - 1];
        memset(c, 0, sizeof *c);
        slot_t a[3], b[3];
        for (int i = 0; i < 3; i++) {
            a[i] = chan(p, n, K_A1 + i);
            b[i] = chan(p, n, K_B1 + i);
            c->a[i] = a[i].value;
            c->b[i] = b[i].value;
        }
        if (check_dz(c, a, b, n, name, err, err_len) != 0) {
            return -1;
        }
        slot_t node = chan(p, n, K_NODE_ID);
        node_line[n - 1] = node.line;
        cfg->chan[n - 1].node_id = (int)node.value;
        c->kp = chan(p, n, K_KP).value;
        c->ki = chan(p, n, K_KI).value;
        c->nl_enable = chan(p, n, K_NL_ENABLE).value != 0.0;
        c->nl_c = chan(p, n, K_NL_C).value;
        c->nl_alpha = chan(p, n, K_NL_ALPHA).value;
        c->nl_beta = chan(p, n, K_NL_BETA).value;
        c->counts_per_rev = (int32_t)chan(p, n, K_COUNTS_PER_REV).value;
        c->v_limit_volt = chan(p, n, K_V_LIMIT_VOLT).value;
    }
    for (int j = 0; j < LAW_N_CHANNELS; j++) {
        for (int i = 0; i < j; i++) {
            if (cfg->chan[i].node_id == cfg->chan[j].node_id) {
                int line = node_line[i] > node_line[j] ? node_line[i] : node_line[j];
                return fail(err, err_len, name, line,
                            "key 'node_id': node_id %d used by channels %d and %d",
                            cfg->chan[j].node_id, i + 1, j + 1);
            }
        }
    }
    const slot_t *emcy = &p->v[SEC_CONTROLLER][KC_EMCY_NODE_ID];
    for (int i = 0; i < LAW_N_CHANNELS; i++) {
        if (cfg->chan[i].node_id == (int)cfg->emcy_node_id) {
            int line = emcy->line > node_line[i] ? emcy->line : node_line[i];
            return fail(err, err_len, name, line,
                        "key 'emcy_node_id': node_id %d used by channel %d and the controller",
                        cfg->chan[i].node_id, i + 1);
        }
    }
    const slot_t *sdo = &p->v[SEC_CONTROLLER][KC_SDO_NODE_ID];
    for (int i = 0; i < LAW_N_CHANNELS; i++) {
        if (cfg->chan[i].node_id == (int)cfg->sdo_node_id) {
            int line = sdo->line > node_line[i] ? sdo->line : node_line[i];
            return fail(err, err_len, name, line,
                        "key 'sdo_node_id': node_id %d used by channel %d and the controller's "
                        "SDO server",
                        cfg->chan[i].node_id, i + 1);
        }
    }
    for (int n = 0; n < LAW_N_CHANNELS; n++) {
        if (law_prepare(&cfg->ch[n]) != LAW_OK) { /* finite a, b whose quotients overflow */
            return fail(err, err_len, name, 0, "channel %d: rejected by law_prepare", n + 1);
        }
    }
    return 0;
}

int config_parse(const char *text, size_t len, const char *name, ctrl_config_t *cfg, char *err,
                 size_t err_len) {
    static parse_t p; /* large-ish; parse once at start-up */
    memset(&p, 0, sizeof p);
    int section = -1;
    int lineno = 0;
    size_t pos = 0;
    char *buf = malloc(len + 1);
    if (buf == NULL) {
        return fail(err, err_len, name, 0, "out of memory");
    }
    int rc = 0;
    for (;;) {
        lineno++;
        size_t end = pos;
        while (end < len && text[end] != '\n') {
            end++;
        }
        memcpy(buf, text + pos, end - pos);
        buf[end - pos] = '\0';
        if (memchr(buf, '\0', end - pos) != NULL) { /* would silently cut the line */
            rc = fail(err, err_len, name, lineno, "syntax: NUL byte in the line");
            break;
        }
        if (parse_line(&p, &section, name, lineno, buf, err, err_len) != 0) {
            rc = -1;
            break;
        }
        if (end >= len) {
            break;
        }
        pos = end + 1;
    }
    free(buf);
    if (rc != 0) {
        return rc;
    }
    return resolve(&p, name, cfg, err, err_len);
}

int config_load(const char *path, ctrl_config_t *cfg, char *err, size_t err_len) {
    FILE *f = fopen(path, "rb");
    if (f == NULL) {
        snprintf(err, err_len, "%s: cannot open: %s", path, strerror(errno));
        return -1;
    }
    char *data = NULL;
    size_t len = 0, cap = 0;
    for (;;) {
        if (len == cap) {
            cap = cap ? cap * 2 : 4096;
            char *nd = realloc(data, cap);
            if (nd == NULL) {
                free(data);
                fclose(f);
                snprintf(err, err_len, "%s: cannot read: out of memory", path);
                return -1;
            }
            data = nd;
        }
        size_t got = fread(data + len, 1, cap - len, f);
        len += got;
        if (got == 0) {
            break;
        }
    }
    if (ferror(f)) {
        int e = errno;
        free(data);
        fclose(f);
        snprintf(err, err_len, "%s: cannot read: %s", path, strerror(e));
        return -1;
    }
    fclose(f);
    int rc = config_parse(data, len, path, cfg, err, err_len);
    free(data);
    return rc;
}

size_t config_size(void) {
    return sizeof(ctrl_config_t);
}

void config_get_controller(const ctrl_config_t *cfg, double *out) {
    out[0] = cfg->dt_s;
    out[1] = cfg->sync_timeout_s;
    out[2] = cfg->peer_timeout_s;
    out[3] = cfg->node_wait_s;
}

void config_get_supervise(const ctrl_config_t *cfg, double *out) {
    out[0] = cfg->fb_missing_max_cycles;
    out[1] = cfg->fb_speed_limit_rad_s;
    out[2] = cfg->fb_accel_limit_rad_s2;
    out[3] = cfg->hb_consumer_s;
    out[4] = cfg->emcy_node_id;
}

void config_get_canopen(const ctrl_config_t *cfg, double *out) {
    const double v[CONFIG_N_CANOPEN_VALUES] = {cfg->profile,
                                               cfg->drive_mode,
                                               cfg->sync_counter,
                                               cfg->hb_producer_ms,
                                               cfg->drive_hb_ms,
                                               cfg->drive_hb_timeout_ms,
                                               cfg->rpdo_deadline_ms,
                                               cfg->sdo_timeout_ms,
                                               cfg->sdo_config,
                                               cfg->rpdo,
                                               cfg->tpdo,
                                               cfg->drive_fault_stop_all,
                                               cfg->enable_timeout_s,
                                               cfg->kt_over_ra,
                                               cfg->ke_v_s_rad,
                                               cfg->rated_torque_mnm,
                                               cfg->e2e,
                                               cfg->sdo_node_id};
    memcpy(out, v, sizeof v);
}

void config_get_channel(const ctrl_config_t *cfg, int ch, double *out) {
    const law_cfg_t *c = &cfg->ch[ch];
    const double v[CONFIG_N_CHANNEL_VALUES] = {
        c->kp,       c->ki,      c->a[0],           c->a[1],         c->a[2],
        c->b[0],     c->b[1],    c->b[2],           c->nl_enable,    c->nl_c,
        c->nl_alpha, c->nl_beta, c->counts_per_rev, c->v_limit_volt, cfg->chan[ch].node_id};
    memcpy(out, v, sizeof v);
}

void config_get_values(const ctrl_config_t *cfg, double *ctl, double *chan) {
    double *f[N_CONTROLLER_KEYS];
    controller_fields((ctrl_config_t *)cfg, f); /* read only here */
    for (int k = 0; k < N_CONTROLLER_KEYS; k++) {
        ctl[k] = *f[k];
    }
    for (int ch = 0; ch < LAW_N_CHANNELS; ch++) {
        config_get_channel(cfg, ch, chan + ch * N_CHANNEL_KEYS);
    }
}

void config_set_controller_values(ctrl_config_t *cfg, const double *ctl) {
    double *f[N_CONTROLLER_KEYS];
    controller_fields(cfg, f);
    for (int k = 0; k < N_CONTROLLER_KEYS; k++) {
        *f[k] = ctl[k];
    }
}
