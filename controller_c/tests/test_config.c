/* Config parser: the shipped configs load; each bad config gives a message naming file, line and
 * key, and the controller binary exits 2 on it before it opens any socket.
 * argv[1] = actuator_controller, argv[2] = controller_c/config. */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/wait.h>
#include <unistd.h>

#include "check.h"
#include "config.h"

typedef struct {
    const char *text;
    const char *expect; /* substring of the message */
} bad_t;

static const bad_t BAD[] = {
    {"[channel]\nkp = abc\n", "x.ini:2: key 'kp': not a number: 'abc'"},
    {"[channel]\nkp = inf\n", "x.ini:2: key 'kp': not a number: 'inf'"},
    {"[channel]\nki = 1e999\n", "x.ini:2: key 'ki': not finite: '1e999'"},
    {"[channel]\nkq = 1\n", "x.ini:2: key 'kq': unknown key in [channel]"},
    {"[chanel]\n", "x.ini:1: section 'chanel': unknown section"},
    {"[channel.5]\n", "x.ini:1: section 'channel.5': unknown section"},
    {"[controller]\ndt_s = 0\n", "x.ini:2: key 'dt_s': must be > 0, got '0'"},
    {"[controller]\nsync_timeout_s = -1\n", "key 'sync_timeout_s': must be > 0"},
    {"[controller]\nkp = 1\n", "x.ini:2: key 'kp': unknown key in [controller]"},
    {"[channel]\ncounts_per_rev = 0\n", "key 'counts_per_rev': must be 1..2147483647, got '0'"},
    {"[channel]\ncounts_per_rev = 600.5\n", "key 'counts_per_rev': not an integer: '600.5'"},
    {"[channel]\nv_limit_volt = 0\n", "key 'v_limit_volt': must be > 0 and <= 200"},
    {"[channel]\nv_limit_volt = 250\n", "key 'v_limit_volt': must be > 0 and <= 200"},
    {"[channel]\nnl_enable = 2\n", "key 'nl_enable': must be 0 or 1, got '2'"},
    {"[channel]\nnl_alpha = -0.1\n", "key 'nl_alpha': must be >= 0"},
    {"[channel.2]\nnode_id = 128\n", "x.ini:2: key 'node_id': must be 1..127, got '128'"},
    {"[channel.2]\nnode_id = 0\n", "key 'node_id': must be 1..127, got '0'"},
    {"[channel.3]\nnode_id = 1\n", "x.ini:2: key 'node_id': node_id 1 used by channels 1 and 3"},
    {"[channel]\na1 = 0\na2 = 0\na3 = 0\n",
     "x.ini:4: key 'a3': a1 = a2 = a3 = 0 in channel 1 (D(z) has no denominator)"},
    {"[channel]\na1 = 0\n",
     "x.ini:2: key 'a1': numerator degree exceeds denominator degree in channel 1"},
    {"[channel]\nkp = 1\nkp = 2\n",
     "x.ini:3: key 'kp': duplicate key in [channel] (first at line 2)"},
    {"kp = 1\n", "x.ini:1: key 'kp': outside any section"},
    {"[channel]\njust words\n", "x.ini:2: syntax: expected 'key = value' or '[section]'"},
    {"[channel]\n[channel]\n", "x.ini:2: section 'channel': duplicate section (first at line 1)"},
    {"[channel]\nkp =\n", "x.ini:2: key 'kp': not a number: ''"},
};

static void test_messages(void) {
    for (size_t i = 0; i < sizeof BAD / sizeof BAD[0]; i++) {
        ctrl_config_t cfg;
        char err[512] = "";
        int rc = config_parse(BAD[i].text, strlen(BAD[i].text), "x.ini", &cfg, err, sizeof err);
        if (rc == 0 || strstr(err, BAD[i].expect) == NULL) {
            fprintf(stderr, "case %zu: rc %d, got \"%s\", expected \"%s\"\n", i, rc, err,
                    BAD[i].expect);
            g_failures++;
        }
    }
}

static void test_good(const char *dir) {
    const char *names[] = {"memo.ini", "memo_nl.ini", "lead.ini", "pi.ini"};
    for (size_t i = 0; i < 4; i++) {
        char path[4096];
        snprintf(path, sizeof path, "%s/%s", dir, names[i]);
        ctrl_config_t cfg;
        char err[512] = "";
        int rc = config_load(path, &cfg, err, sizeof err);
        if (rc != 0) {
            fprintf(stderr, "%s: %s\n", path, err);
            g_failures++;
            continue;
        }
        CHECK(cfg.dt_s == 0.02);
        for (int n = 0; n < LAW_N_CHANNELS; n++) {
            CHECK(cfg.chan[n].node_id == n + 1);
            CHECK(cfg.ch[n].counts_per_rev == 600);
        }
        CHECK(cfg.ch[0].nl_enable == (i == 1));
    }
    /* Comments, inline comments, defaults and overrides. */
    const char *t = "# c\n; c\n[channel]\nkp = 3 ; inline\n[channel.2]\nkp = 4 # inline\n"
                    "[controller]\ndt_s = 0.01\n";
    ctrl_config_t cfg;
    char err[512] = "";
    CHECK(config_parse(t, strlen(t), "t", &cfg, err, sizeof err) == 0);
    CHECK(cfg.ch[0].kp == 3.0 && cfg.ch[1].kp == 4.0 && cfg.ch[2].kp == 3.0);
    CHECK(cfg.dt_s == 0.01 && cfg.chan[3].node_id == 4 && cfg.ch[0].ki == 15.0);
    char missing[] = "/nonexistent/x.ini";
    CHECK(config_load(missing, &cfg, err, sizeof err) != 0);
    CHECK(strstr(err, "/nonexistent/x.ini: cannot open: No such file or directory") != NULL);
}

/* The binary: exit 2 and the key named on stderr, for a few bad files. */
static void test_binary(const char *exe) {
    char dir[] = "/tmp/test_config_XXXXXX";
    if (mkdtemp(dir) == NULL) {
        perror("mkdtemp");
        g_failures++;
        return;
    }
    for (size_t i = 0; i < sizeof BAD / sizeof BAD[0]; i++) {
        char ini[4200], out[4200], cmd[12800];
        snprintf(ini, sizeof ini, "%s/bad%zu.ini", dir, i);
        snprintf(out, sizeof out, "%s/bad%zu.out", dir, i);
        FILE *f = fopen(ini, "w");
        if (f == NULL) {
            g_failures++;
            continue;
        }
        fputs(BAD[i].text, f);
        fclose(f);
        snprintf(cmd, sizeof cmd, "'%s' --config '%s' --interface vcan0 >'%s' 2>&1", exe, ini, out);
        int st = system(cmd);
        char msg[1024] = "";
        f = fopen(out, "r");
        if (f) {
            size_t n = fread(msg, 1, sizeof msg - 1, f);
            msg[n] = '\0';
            fclose(f);
        }
        /* The expected text with the file name swapped: "x.ini:" -> "<ini>:". */
        const char *key = strstr(BAD[i].expect, ": ");
        key = key ? key + 2 : BAD[i].expect;
        if (!WIFEXITED(st) || WEXITSTATUS(st) != 2 || strstr(msg, ini) == NULL ||
            strstr(msg, key) == NULL) {
            fprintf(stderr, "binary case %zu: status %d, output \"%s\"\n", i, st, msg);
            g_failures++;
        }
        unlink(ini);
        unlink(out);
    }
    rmdir(dir);
}

int main(int argc, char **argv) {
    test_messages();
    test_good(argc > 2 ? argv[2] : "config");
    if (argc > 1) {
        test_binary(argv[1]);
    } else {
        fprintf(stderr, "test_config: no controller binary given\n");
        g_failures++;
    }
    return check_report("test_config");
}
