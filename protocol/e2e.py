"""End-to-end protection of the rig's own frames (docs/faults.md "End-to-end protection").

In the spirit of AUTOSAR E2E profile 1: a CRC-8 SAE J1850 (polynomial 0x1D, start value and final
XOR 0xFF, AUTOSAR ``Crc_CalculateCRC8``; check value 0x4B for ``b"123456789"``, docs/reference.md
§8) over the data ID (the frame's COB-ID, low byte then high byte) and the payload, which already
holds the SYNC counter. The CRC is one byte appended after the DBC layout: a protected frame has
DLC = the DBC length + 1 (actuator.dbc, the comments of Command and Feedback). Off by default;
only Command and Feedback are protected. controller_c/src/e2e.c is the C twin.
"""

from __future__ import annotations

CRC8_POLY = 0x1D
CRC8_INIT = 0xFF
CRC8_XOR = 0xFF
CRC8_CHECK = 0x4B  # CRC of b"123456789"
PROTECTED_KINDS = ("command", "feedback")  # the DBC kinds that carry the CRC when E2E is on


def _table() -> tuple[int, ...]:
    out = []
    for i in range(256):
        c = i
        for _ in range(8):
            c = ((c << 1) ^ CRC8_POLY) & 0xFF if c & 0x80 else (c << 1) & 0xFF
        out.append(c)
    return tuple(out)


_TABLE = _table()


def crc8(data: bytes, start: int = 0, first: bool = True) -> int:
    """AUTOSAR Crc_CalculateCRC8(data, len, start, first): a later call continues from ``start``,
    the previous call's result."""
    c = CRC8_INIT if first else (start ^ CRC8_XOR)
    for b in data:
        c = _TABLE[c ^ b]
    return c ^ CRC8_XOR


def frame_crc(data_id: int, payload: bytes) -> int:
    """The CRC of one frame: over the data ID (low, high byte), then the payload."""
    return crc8(payload, crc8(bytes((data_id & 0xFF, (data_id >> 8) & 0xFF))), first=False)


def protect(data_id: int, payload: bytes) -> bytes:
    """The payload with its CRC byte appended (at most 8 bytes in all)."""
    if len(payload) + 1 > 8:
        raise ValueError(f"E2E: a {len(payload)}-byte payload leaves no byte for the CRC")
    return payload + bytes((frame_crc(data_id, payload),))


def check(data_id: int, data: bytes, plain_len: int) -> bytes | None:
    """The plain payload of a protected frame (length plain_len + 1, correct CRC), else None."""
    if len(data) != plain_len + 1 or data[plain_len] != frame_crc(data_id, data[:plain_len]):
        return None
    return data[:plain_len]
