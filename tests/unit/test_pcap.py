"""SocketCAN pcap export and Wireshark's CANopen dissector (rig/record/pcap.py); tshark optional."""

from __future__ import annotations

import shutil
import struct
from pathlib import Path

import pytest

from rig.record.pcap import tshark_canopen, write_socketcan_pcap

FRAMES = [(0.0, 0x000, bytes([1, 0])), (0.01, 0x080, b""),
          (0.02, 0x601, bytes([0x40, 0x00, 0x10, 0, 0, 0, 0, 0])),
          (0.03, 0x581, bytes([0x43, 0x00, 0x10, 0, 0x92, 0x01, 0, 0])),
          (0.04, 0x181, bytes(7)), (0.05, 0x701, bytes([5])),
          (0.06, 0x081, struct.pack("<HB5x", 0x8250, 0x11)), (0.07, 0x681, bytes(5))]


def test_pcap_layout(tmp_path: Path) -> None:
    p = tmp_path / "a.pcap"
    assert write_socketcan_pcap(p, FRAMES) == len(FRAMES)
    raw = p.read_bytes()
    assert struct.unpack_from("<IHHiIII", raw) == (0xA1B2C3D4, 2, 4, 0, 0, 65535, 227)
    # third record: 24-byte file header, then 16 + 16 bytes a record; ID big-endian, then the DLC
    off = 24 + 2 * 32
    assert struct.unpack_from("<IIII", raw, off) == (0, 20000, 16, 16)
    assert raw[off + 16:off + 24] == bytes([0, 0, 0x06, 0x01, 8, 0, 0, 0])
    with pytest.raises(ValueError, match="frame 1"):
        write_socketcan_pcap(tmp_path / "b.pcap", [(0.0, 0x800, b"")])


@pytest.fixture
def tshark() -> str:
    exe = shutil.which("tshark")
    if exe is None:
        pytest.skip("tshark not installed (scripts/setup.sh installs it): dissector check not run")
    return exe


def test_wireshark_canopen_dissector_reads_the_frames(tmp_path: Path, tshark: str) -> None:
    p = tmp_path / "a.pcap"
    write_socketcan_pcap(p, FRAMES)
    rows = tshark_canopen(p, tshark)
    assert [int(r["can.id"]) for r in rows] == [f[1] for f in FRAMES]
    assert not any(r["_ws.malformed"] for r in rows)
    assert rows[0]["nmt_ctrl.cd"] == "0x01" and rows[2]["sdo.main_idx"] == rows[3]["sdo.main_idx"] == "0x1000"
    assert rows[5]["nmt_guard.state"] == "0x05" and rows[6]["em.err_code"] == "0x8250"
    assert int(rows[4]["function_code"], 16) == 3  # TPDO1


def test_a_truncated_frame_is_reported_malformed(tmp_path: Path, tshark: str) -> None:
    p = tmp_path / "bad.pcap"
    write_socketcan_pcap(p, [*FRAMES, (0.1, 0x601, bytes([0x40, 0x00]))])
    rows = tshark_canopen(p, tshark)
    assert [bool(r["_ws.malformed"]) for r in rows] == [False] * len(FRAMES) + [True]
