/* libFuzzer harness: the controller's INI parser (config.c) on arbitrary bytes. Invariants: it
 * returns 0 or -1; on -1 the message starts with the name and a line number; on 0 every channel's
 * law config is prepared (finite, v_limit_volt within the CMD_Voltage range). */
#include <math.h>
#include <stddef.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

#include "config.h"
#include "proto_bits.h"

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size) {
    static ctrl_config_t cfg;
    char err[512];
    err[0] = '\0';
    int rc = config_parse((const char *)data, size, "fuzz.ini", &cfg, err, sizeof err);
    if (rc == 0) {
        for (int i = 0; i < LAW_N_CHANNELS; i++) {
            const law_cfg_t *c = &cfg.ch[i];
            if (!(c->v_limit_volt > 0.0 && c->v_limit_volt <= CMD_VOLTAGE_MAX_V) ||
                !isfinite(c->n[0]) || !isfinite(c->d[0]) || c->counts_per_rev < 1) {
                abort();
            }
        }
        if (!(cfg.dt_s > 0.0) || !isfinite(cfg.hb_consumer_s)) {
            abort();
        }
    } else if (rc != -1 || strncmp(err, "fuzz.ini:", 9) != 0) {
        abort();
    }
    return 0;
}
