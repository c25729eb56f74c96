/* main.c packs and unpacks every node with the node-1 functions: that is only right if all node
 * messages share one layout. Assert it for nodes 1..4 (lengths, IDs = base + node, bytes). */
#include <string.h>

#include "actuator.h"
#include "check.h"

#define ID_OK(msg, n) CHECK(ACTUATOR_##msg##n##_FRAME_ID == ACTUATOR_##msg##1_FRAME_ID - 1u + (n))
#define LEN_OK(msg, n) CHECK(ACTUATOR_##msg##n##_LENGTH == ACTUATOR_##msg##1_LENGTH)

#define SAME_BYTES(lower, n, init_stmt)                                                            \
    do {                                                                                           \
        struct actuator_##lower##1_t a;                                                            \
        struct actuator_##lower##n##_t b;                                                          \
        CHECK(sizeof a == sizeof b);                                                               \
        memset(&a, 0, sizeof a);                                                                   \
        memset(&b, 0, sizeof b);                                                                   \
        init_stmt;                                                                                 \
        uint8_t da[8] = {0}, db[8] = {0};                                                          \
        int la = actuator_##lower##1_pack(da, &a, 8);                                              \
        int lb = actuator_##lower##n##_pack(db, &b, 8);                                            \
        CHECK(la == lb && la > 0 && memcmp(da, db, 8) == 0);                                       \
        struct actuator_##lower##n##_t bu;                                                         \
        struct actuator_##lower##1_t au;                                                           \
        memset(&bu, 0, sizeof bu);                                                                 \
        memset(&au, 0, sizeof au);                                                                 \
        CHECK(actuator_##lower##n##_unpack(&bu, da, (size_t)la) == 0);                             \
        CHECK(actuator_##lower##1_unpack(&au, db, (size_t)lb) == 0);                               \
        CHECK(memcmp(&au, &a, sizeof a) == 0 && memcmp(&bu, &b, sizeof b) == 0);                   \
    } while (0)

#define ALL_NODES(n)                                                                               \
    do {                                                                                           \
        ID_OK(FEEDBACK_NODE, n);                                                                   \
        ID_OK(COMMAND_NODE, n);                                                                    \
        ID_OK(REFERENCE_CH, n);                                                                    \
        ID_OK(HEARTBEAT_NODE, n);                                                                  \
        ID_OK(EMCY_NODE, n);                                                                       \
        ID_OK(TRUTH_NODE, n);                                                                      \
        LEN_OK(FEEDBACK_NODE, n);                                                                  \
        LEN_OK(COMMAND_NODE, n);                                                                   \
        LEN_OK(REFERENCE_CH, n);                                                                   \
        LEN_OK(HEARTBEAT_NODE, n);                                                                 \
        LEN_OK(EMCY_NODE, n);                                                                      \
        LEN_OK(TRUTH_NODE, n);                                                                     \
        SAME_BYTES(feedback_node, n,                                                               \
                   (a.fb_counts = b.fb_counts = -123456789, a.fb_status = b.fb_status = 0x1f,      \
                    a.fb_sync_counter = b.fb_sync_counter = 239));                                 \
        SAME_BYTES(command_node, n,                                                                \
                   (a.cmd_voltage = b.cmd_voltage = -46999,                                        \
                    a.cmd_sync_counter = b.cmd_sync_counter = 17,                                  \
                    a.cmd_flags = b.cmd_flags = 0x0b));                                            \
        SAME_BYTES(reference_ch, n,                                                                \
                   (a.ref_velocity = b.ref_velocity = 3999999,                                     \
                    a.ref_sync_counter = b.ref_sync_counter = 240));                               \
        SAME_BYTES(heartbeat_node, n, (a.hb_state = b.hb_state = 0x7f));                           \
        SAME_BYTES(emcy_node, n,                                                                   \
                   (a.emcy_error_code = b.emcy_error_code = 0x8130,                                \
                    a.emcy_error_register = b.emcy_error_register = 0x11,                          \
                    a.emcy_vendor = b.emcy_vendor = 0xdeadbeefu));                                 \
    } while (0)

int main(void) {
    ALL_NODES(1);
    ALL_NODES(2);
    ALL_NODES(3);
    ALL_NODES(4);
    return check_report("test_layout");
}
