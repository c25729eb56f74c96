/* End-to-end protection: CRC-8 SAE J1850 over the data ID and the payload (e2e.h). */
#include "e2e.h"

#define E2E_POLY 0x1Du
#define E2E_XOR 0xFFu
#define CAN_MAX_PAYLOAD 8

#define E2E_INIT 0xFFu

uint8_t e2e_crc8(const uint8_t *data, size_t len, uint8_t start, int first) {
    unsigned c = first ? E2E_INIT : (unsigned)(start ^ E2E_XOR);
    for (size_t i = 0; i < len; i++) {
        c ^= data[i];
        for (int b = 0; b < 8; b++) {
            c = (c & 0x80u) ? ((c << 1) ^ E2E_POLY) & 0xFFu : (c << 1) & 0xFFu;
        }
    }
    return (uint8_t)(c ^ E2E_XOR);
}

uint8_t e2e_frame_crc(uint32_t data_id, const uint8_t *payload, size_t len) {
    const uint8_t id[2] = {(uint8_t)(data_id & 0xFFu), (uint8_t)((data_id >> 8) & 0xFFu)};
    return e2e_crc8(payload, len, e2e_crc8(id, sizeof id, 0, 1), 0);
}

int e2e_protect(uint32_t data_id, uint8_t *buf, int len) {
    if (len < 0 || len + 1 > CAN_MAX_PAYLOAD) {
        return -1;
    }
    buf[len] = e2e_frame_crc(data_id, buf, (size_t)len);
    return len + 1;
}

int e2e_check(uint32_t data_id, const uint8_t *data, int dlc, int plain_len) {
    if (plain_len < 0 || dlc != plain_len + 1 || dlc > CAN_MAX_PAYLOAD) {
        return 0;
    }
    return data[plain_len] == e2e_frame_crc(data_id, data, (size_t)plain_len);
}
