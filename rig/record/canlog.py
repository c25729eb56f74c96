"""The raw ``.canlog``: what rig_host streams during a run, 24 bytes a frame.

A record is the kernel's receive time (ns, CLOCK_REALTIME, little-endian i64) followed by the
16-byte ``struct can_frame`` as read from the socket (protocol.frames). rig_host flushes it every
second, so a run killed with SIGKILL still leaves every frame but the last partial record.
"""

from __future__ import annotations

import struct
from pathlib import Path

from protocol.frames import CAN_FRAME_SIZE, frame_id_and_payload

LOG_REC = struct.Struct(f"<q{CAN_FRAME_SIZE}s")
assert LOG_REC.size == 24

Frame = tuple[int, int, bytes, bool]  # (t_ns, can_id, payload, sent by this host)


def canlog_records(path: Path) -> list[tuple[int, bytes]]:
    """(t_ns, struct can_frame) records of a .canlog; a partial last record is ignored."""
    raw = path.read_bytes()
    return [LOG_REC.unpack_from(raw, off) for off in range(0, len(raw) - LOG_REC.size + 1, LOG_REC.size)]


def decode_records(records: list[tuple[int, bytes]], tx_ids: frozenset[int] = frozenset()) -> list[Frame]:
    """Records to (t_ns, can_id, payload, tx) in bus order; tx marks the IDs this host sent."""
    out = []
    for t_ns, frame in records:
        cid, data = frame_id_and_payload(frame)
        out.append((t_ns, cid, data, cid in tx_ids))
    return out


def read_canlog(path: Path, tx_ids: frozenset[int] = frozenset()) -> list[Frame]:
    """Frames of a raw .canlog (a partial last record, as a kill leaves it, is ignored)."""
    return decode_records(canlog_records(path), tx_ids)


__all__ = ["LOG_REC", "Frame", "canlog_records", "decode_records", "read_canlog"]
