/* ns per 4-channel law step (the controller's per-cycle compute), memo_nl config (exp on).
 * Prints the figure; no assertion. Target < 2 µs natively. */
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include "config.h"
#include "law.h"

static int64_t now_ns(void) {
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (int64_t)ts.tv_sec * 1000000000LL + ts.tv_nsec;
}

int main(int argc, char **argv) {
    const char *text = "[channel]\nnl_enable = 1\n";
    ctrl_config_t cfg;
    char err[512];
    if (config_parse(text, strlen(text), "bench", &cfg, err, sizeof err) != 0) {
        fprintf(stderr, "%s\n", err);
        return 1;
    }
    long iters = argc > 1 ? atol(argv[1]) : 2000000;
    law_state_t st[LAW_N_CHANNELS];
    law_input_t in[LAW_N_CHANNELS];
    law_output_t out[LAW_N_CHANNELS];
    for (int i = 0; i < LAW_N_CHANNELS; i++) {
        law_init(&st[i], 0, 1);
    }
    double sink = 0.0;
    uint32_t rng = 12345u;
    int64_t t0 = now_ns();
    for (long k = 0; k < iters; k++) {
        for (int i = 0; i < LAW_N_CHANNELS; i++) {
            rng = rng * 1664525u + 1013904223u; /* LCG: inputs the compiler cannot precompute */
            in[i].counts = st[i].counts_prev + (int32_t)(rng >> 28) - 8;
            in[i].fb_valid = 1;
            in[i].w_ref_rad_s = (double)(rng & 0xffu) * 0.01;
            in[i].ref_valid = 1;
        }
        law_step4(cfg.ch, st, in, cfg.dt_s, out);
        sink += out[0].u_V;
    }
    int64_t t1 = now_ns();
    printf("bench_controller: %.1f ns per 4-channel step (%ld steps, nl on; checksum %g)\n",
           (double)(t1 - t0) / (double)iters, iters, sink);
    return 0;
}
