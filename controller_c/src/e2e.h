/* End-to-end protection of the rig's own frames (docs/faults.md "End-to-end protection"), in the
 * spirit of AUTOSAR E2E profile 1: a CRC-8 (SAE J1850, polynomial 0x1D, start value and final XOR
 * 0xFF: AUTOSAR Crc_CalculateCRC8, check value 0x4B for "123456789", docs/reference.md §8) over
 * the data ID (the frame's COB-ID, low byte then high byte) and the payload, which already holds
 * the SYNC counter. The CRC is one byte appended after the DBC layout: a protected frame has
 * DLC = the DBC length + 1 (actuator.dbc, the comments of Command and Feedback). Off by default;
 * protocol/e2e.py is the Python twin. */
#ifndef E2E_H
#define E2E_H

#include <stddef.h>
#include <stdint.h>

/* CRC-8 SAE J1850 of len bytes, as AUTOSAR Crc_CalculateCRC8(data, len, start, first): a first
 * call starts from 0xFF and ignores start; a later call continues from start, the result of the
 * previous call (its final XOR undone). The result has the final XOR 0xFF applied. */
uint8_t e2e_crc8(const uint8_t *data, size_t len, uint8_t start, int first);
/* The frame's CRC: over the data ID (low, high byte) then the len payload bytes. */
uint8_t e2e_frame_crc(uint32_t data_id, const uint8_t *payload, size_t len);
/* Append the CRC to a payload of len bytes (buf holds len + 1). Returns len + 1, or -1 when
 * len + 1 > 8. */
int e2e_protect(uint32_t data_id, uint8_t *buf, int len);
/* 1 if a received frame of dlc bytes is a protected frame of the plain length plain_len (dlc =
 * plain_len + 1) with a correct CRC, else 0. */
int e2e_check(uint32_t data_id, const uint8_t *data, int dlc, int plain_len);

#endif
