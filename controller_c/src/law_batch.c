/* Batch law for sweeps; see law_batch.h. Only law.h's API is used. */
#include "law_batch.h"

#include <math.h>
#include <string.h>

int law_batch_init(law_batch_ch_t *ch, const double *p) {
    memset(ch, 0, sizeof *ch);
    ch->cfg.kp = p[0];
    ch->cfg.ki = p[1];
    for (int i = 0; i < 3; i++) {
        ch->cfg.a[i] = p[2 + i];
        ch->cfg.b[i] = p[5 + i];
    }
    ch->cfg.nl_enable = p[8] != 0.0;
    ch->cfg.nl_c = p[9];
    ch->cfg.nl_alpha = p[10];
    ch->cfg.nl_beta = p[11];
    if (!(p[12] >= 1.0 && p[12] <= 2147483647.0)) {
        return LAW_ERR_RANGE;
    }
    ch->cfg.counts_per_rev = (int32_t)p[12];
    ch->cfg.v_limit_volt = p[13];
    law_init(&ch->st, 0, 0);
    return law_prepare(&ch->cfg);
}

void law_batch_step(law_batch_ch_t *ch, size_t n, const int32_t *counts, const double *w_ref,
                    double dt_s) {
    for (size_t i = 0; i < n; i++) {
        const law_input_t in = {counts[i], 1, w_ref[i], 1};
        law_step(&ch[i].cfg, &ch[i].st, &in, dt_s, &ch[i].out);
    }
}
