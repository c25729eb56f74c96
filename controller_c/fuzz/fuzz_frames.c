/* libFuzzer harness: every decoder of a frame the C programs receive (the cantools unpackers the
 * controller and rig_host call: NMT, SYNC, EMCY, Feedback, Command, Truth, Reference, Heartbeat),
 * then the decoded feedback through the supervision and the law, as main.c does per cycle; and a
 * Feedback with end-to-end protection (e2e_check, then the unpacker of the plain length).
 * Input: a sequence of records [kind, dlc, 8 data bytes]; the dlc is taken modulo 16 (a corrupt
 * DLC, as the bus fault injector makes) and the exact-length check of main.c is applied before
 * feeding the law. Invariants: the law's output is finite and within its voltage limit.
 * Build: cmake -DACTUATOR_FUZZ=ON with clang (scripts/fuzz.sh). */
#include <math.h>
#include <stddef.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

#include "actuator.h"
#include "e2e.h"
#include "law.h"
#include "supervise.h"

#define REC 10

static law_cfg_t g_cfg;
static int g_ready;

static void setup(void) {
    memset(&g_cfg, 0, sizeof g_cfg);
    g_cfg.kp = 2.5;
    g_cfg.ki = 15.0;
    const double a[3] = {12.0, -10.0, 2.0}, b[3] = {2.2, -2.5, 0.72};
    memcpy(g_cfg.a, a, sizeof a);
    memcpy(g_cfg.b, b, sizeof b);
    g_cfg.nl_enable = 1;
    g_cfg.nl_c = 1.56;
    g_cfg.nl_alpha = 0.1;
    g_cfg.nl_beta = 0.65;
    g_cfg.counts_per_rev = 600;
    g_cfg.v_limit_volt = 47.0;
    if (law_prepare(&g_cfg) != LAW_OK) {
        abort();
    }
    g_ready = 1;
}

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size) {
    if (!g_ready) {
        setup();
    }
    law_state_t law;
    law_init(&law, 0, 0);
    sup_chan_t sup;
    sup_init(&sup);
    const sup_cfg_t scfg = {3, 400.0, 500.0, 100000000};
    law_input_t in = {0, 0, 0.0, 0};
    int64_t t = 0;
    for (size_t off = 0; off + REC <= size; off += REC) {
        const uint8_t kind = data[off] % 10u;
        const size_t dlc = data[off + 1] % 16u;
        const uint8_t *d = data + off + 2;
        const size_t len = dlc > 8 ? 8 : dlc;
        switch (kind) {
        case 0: {
            struct actuator_nmt_t m;
            (void)actuator_nmt_unpack(&m, d, len);
            break;
        }
        case 1: {
            struct actuator_sync_t m;
            (void)actuator_sync_unpack(&m, d, len);
            break;
        }
        case 2: {
            struct actuator_emcy_node1_t m;
            (void)actuator_emcy_node1_unpack(&m, d, len);
            break;
        }
        case 3: {
            struct actuator_feedback_node1_t m;
            if (dlc == ACTUATOR_FEEDBACK_NODE1_LENGTH &&
                actuator_feedback_node1_unpack(&m, d, len) == 0) {
                in.counts = m.fb_counts;
                in.fb_valid = 1;
            }
            break;
        }
        case 4: {
            struct actuator_command_node1_t m;
            if (actuator_command_node1_unpack(&m, d, len) == 0) {
                (void)actuator_command_node1_cmd_voltage_decode(m.cmd_voltage);
            }
            break;
        }
        case 5: {
            struct actuator_truth_node1_t m;
            if (actuator_truth_node1_unpack(&m, d, len) == 0) {
                (void)actuator_truth_node1_truth_velocity_decode(m.truth_velocity);
            }
            break;
        }
        case 6: {
            struct actuator_reference_ch1_t m;
            if (dlc == ACTUATOR_REFERENCE_CH1_LENGTH &&
                actuator_reference_ch1_unpack(&m, d, len) == 0) {
                in.w_ref_rad_s = actuator_reference_ch1_ref_velocity_decode(m.ref_velocity);
                in.ref_valid = 1;
            }
            break;
        }
        case 7: {
            struct actuator_heartbeat_node1_t m;
            if (actuator_heartbeat_node1_unpack(&m, d, len) == 0) {
                sup_heartbeat(&sup, t);
            }
            break;
        }
        case 9: { /* E2E on: the CRC byte after the layout, checked first (main.c on_feedback) */
            struct actuator_feedback_node1_t m;
            if (e2e_check(0x182u, d, (int)dlc, ACTUATOR_FEEDBACK_NODE1_LENGTH) &&
                actuator_feedback_node1_unpack(&m, d, ACTUATOR_FEEDBACK_NODE1_LENGTH) == 0) {
                in.counts = m.fb_counts;
                in.fb_valid = 1;
            }
            break;
        }
        default: { /* end of a cycle: supervision, then the law */
            t += 20000000;
            unsigned r = sup_step(&scfg, &sup, &in, 0.02, g_cfg.rad_per_count, t);
            if (r & SUP_RESULT_RESTART) {
                law_init(&law, 0, 0);
            }
            law_output_t out;
            memset(&out, 0, sizeof out);
            law_step(&g_cfg, &law, &in, 0.02, &out);
            if (!isfinite(out.u_V) || fabs(out.u_V) > g_cfg.v_limit_volt) {
                abort();
            }
            in.fb_valid = in.ref_valid = 0;
            break;
        }
        }
    }
    return 0;
}
