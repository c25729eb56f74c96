/* Status / flag bits, CiA 301 constants and ranges of the DBC (actuator.dbc); the Python side has
 * the same values in protocol/__init__.py (tests/unit/test_protocol.py checks both against the
 * DBC). */
#ifndef PROTO_BITS_H
#define PROTO_BITS_H

#define FB_LOWER_STOP 0x01u
#define FB_UPPER_STOP 0x02u
#define FB_STUCK 0x04u
#define FB_FAULT 0x08u
#define FB_CMD_MISSING 0x10u

#define CMD_SATURATED 0x01u
#define CMD_FB_MISSING 0x02u
#define CMD_REF_MISSING 0x04u
#define CMD_SHUTDOWN 0x08u
#define CMD_FAULTED                                                                                \
    0x10u /* channel faulted by the controller's supervision: 0 V (docs/faults.md) */

/* CiA 301 emergency error codes the controller sends from its own node (docs/faults.md). */
#define EMCY_CODE_RESET 0x0000u      /* error reset / no error */
#define EMCY_CODE_FB_MISSING 0x8100u /* communication, generic: feedback PDO missing */
#define EMCY_CODE_HEARTBEAT 0x8130u  /* life guard or heartbeat error */

#define NMT_START 0x01u
#define NMT_STOP 0x02u
#define NMT_PREOP 0x80u

#define HB_BOOTUP 0x00u
#define HB_STOPPED 0x04u
#define HB_OPERATIONAL 0x05u
#define HB_PREOP 0x7Fu

#define SYNC_COUNTER_MAX 240u /* CiA 301: 1..240, wraps to 1 */
#define NODE_ID_MAX 127u      /* CiA 301: node IDs 1..127 */

#define N_CHANNELS 4          /* the DBC's per-node messages: Command_Node1..4, Reference_Ch1..4 */
#define CMD_VOLTAGE_MAX_V 200 /* CMD_Voltage range [-200|200] V in the DBC */

#endif
