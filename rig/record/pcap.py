"""Frames to a pcap file of link type LINKTYPE_CAN_SOCKETCAN (227), for Wireshark / tshark.

can-utils' ``candump -L`` log is text; Wireshark reads SocketCAN captures as pcap. A record is
the 16-byte ``struct can_frame`` with the CAN ID and flags in network byte order (big-endian),
as the link type's definition asks (tcpdump.org, "LINKTYPE_CAN_SOCKETCAN"); the rest is
the classic pcap file format (magic 0xa1b2c3d4, version 2.4, microsecond timestamps). Decode
CANopen with ``tshark -r FILE -d can.subdissector,canopen`` (docs/real-drives.md).
"""

from __future__ import annotations

import struct
from collections.abc import Iterable
from pathlib import Path

LINKTYPE_CAN_SOCKETCAN = 227
_FILE_HEADER = struct.Struct("<IHHiIII")
_RECORD_HEADER = struct.Struct("<IIII")
_FRAME = struct.Struct(">IB3x8s")


def write_socketcan_pcap(path: Path, frames: Iterable[tuple[float, int, bytes]]) -> int:
    """Write (time s, CAN ID, data) frames (11-bit IDs, classic CAN); the number of frames written."""
    n = 0
    with open(path, "wb") as f:
        f.write(_FILE_HEADER.pack(0xA1B2C3D4, 2, 4, 0, 0, 65535, LINKTYPE_CAN_SOCKETCAN))
        for t_s, can_id, data in frames:
            if not 0 <= can_id <= 0x7FF or len(data) > 8:
                raise ValueError(f"frame {n + 1}: CAN ID 0x{can_id:X} / {len(data)} bytes is not a classic "
                                 "11-bit frame")
            sec = int(t_s)
            usec = min(999999, int(round((t_s - sec) * 1e6)))
            rec = _FRAME.pack(can_id, len(data), bytes(data).ljust(8, b"\0"))
            f.write(_RECORD_HEADER.pack(sec, usec, len(rec), len(rec)) + rec)
            n += 1
    return n


TSHARK_FIELDS = ("frame.number", "can.id", "canopen.function_code", "canopen.node_id", "canopen.sdo.main_idx",
                 "canopen.nmt_ctrl.cd", "canopen.em.err_code", "canopen.nmt_guard.state", "_ws.malformed")


def tshark_canopen(path: Path, tshark: str = "tshark", timeout_s: float = 600.0) -> list[dict[str, str]]:
    """Every frame of a SocketCAN pcap as Wireshark's CANopen dissector reads it: one dict a frame.

    Keys are TSHARK_FIELDS with "canopen." dropped; a field the dissector did not set is "".
    "_ws.malformed" is non-empty for a frame the dissector found malformed.
    """
    import subprocess

    cmd = [tshark, "-r", str(path), "-d", "can.subdissector,canopen", "-T", "fields", "-E", "separator=\t"]
    for fld in TSHARK_FIELDS:
        cmd += ["-e", fld]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout_s)
    if r.returncode != 0:
        raise RuntimeError(f"tshark failed ({r.returncode}): {r.stderr.strip()}")
    keys = [f.removeprefix("canopen.") for f in TSHARK_FIELDS]
    return [dict(zip(keys, line.split("\t"), strict=True)) for line in r.stdout.splitlines() if line]
