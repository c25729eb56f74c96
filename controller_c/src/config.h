/* Controller config (INI) parser, exactly per docs/architecture.md; rig/inputs/ctrlconfig.py is the
 * Python twin and produces byte-identical error messages. */
#ifndef CONFIG_H
#define CONFIG_H

#include <stddef.h>

#include "law.h"

/* The controller's own settings of one channel (the law's are in law_cfg_t). */
typedef struct {
    int node_id; /* CANopen node 1..NODE_ID_MAX */
} ctrl_channel_t;

typedef struct {
    double dt_s;
    double sync_timeout_s;
    double peer_timeout_s;
    double node_wait_s;
    /* Supervision (docs/faults.md), as read; main.c converts them for supervise.h. */
    double fb_missing_max_cycles; /* integer 0..1000000, 0 = off */
    double fb_speed_limit_rad_s;  /* 0 = off */
    double fb_accel_limit_rad_s2; /* 0 = off */
    double hb_consumer_s;         /* 0 = off */
    double emcy_node_id;          /* integer: the controller's own node (its EMCY COB-ID) */
    law_cfg_t ch[LAW_N_CHANNELS]; /* prepared (law_prepare() done) */
    ctrl_channel_t chan[LAW_N_CHANNELS];
} ctrl_config_t;

/* Parse path into cfg. Returns 0, or -1 with "FILE:LINE: key 'k': reason" in err. */
int config_load(const char *path, ctrl_config_t *cfg, char *err, size_t err_len);
/* Same on text in memory; name is used in messages. */
int config_parse(const char *text, size_t len, const char *name, ctrl_config_t *cfg, char *err,
                 size_t err_len);

/* Flat API for ctypes (tests compare the C and Python parsers value for value). */
size_t config_size(void);
/* out[4] = dt_s, sync_timeout_s, peer_timeout_s, node_wait_s. */
void config_get_controller(const ctrl_config_t *cfg, double *out);
/* out[5] = fb_missing_max_cycles, fb_speed_limit_rad_s, fb_accel_limit_rad_s2, hb_consumer_s,
 * emcy_node_id. */
void config_get_supervise(const ctrl_config_t *cfg, double *out);
/* out[CONFIG_N_CHANNEL_VALUES] = the law parameters in the law_channel_init() order without dt_s
 * (LAW_N_PARAMS - 1 of them), then node_id. */
#define CONFIG_N_CHANNEL_VALUES LAW_N_PARAMS
void config_get_channel(const ctrl_config_t *cfg, int ch, double *out);

#endif
