"""Third-party decoding of cia402 traffic: can-utils' candump records python-canopen driving the
emulator over vcan; cantools (with our DBC) and Wireshark's CANopen dissector (tshark) decode it.

The session is test_canopen's (SDO reads, PDO remap in pre-operational, NMT start, SYNC without
counter, CiA 402 to OPERATION ENABLED in CST, torque, a command-timeout EMCY, fault reset).
``candump -L`` writes the log; cantools' own candump parser reads it back; the rig's PDOs (the
default TPDO1 feedback and TPDO2 truth, heartbeats, EMCY, NMT) decode with protocol/actuator.dbc;
the log becomes a SocketCAN pcap (rig/record/pcap.py) and tshark decodes every frame as CANopen
(SDO, NMT, EMCY, heartbeat, PDO) without a malformed frame (docs/real-drives.md).
"""

from __future__ import annotations

import shutil
import signal
import struct
import subprocess
import time
from collections import Counter
from pathlib import Path

import pytest

from protocol import DBC_PATH
from rig.record.pcap import tshark_canopen, write_socketcan_pcap
from tests.hil import test_canopen
from tests.hil.test_canopen import emulator  # noqa: F401  (the fixture)

cantools = pytest.importorskip("cantools")
_session = test_canopen.test_python_canopen_master_drives_the_emulator  # not collected twice here


def _candump(iface: str, log: Path) -> subprocess.Popen[bytes]:
    exe = shutil.which("candump")
    if exe is None:
        pytest.fail("candump (can-utils) is not installed: scripts/setup.sh installs it", pytrace=False)
    with log.open("wb") as out:  # the child keeps its own descriptor
        proc = subprocess.Popen([exe, "-L", iface], stdout=out, stderr=subprocess.PIPE)
    time.sleep(1.0)  # the VM is slow: let candump bind before the session starts
    assert proc.poll() is None, proc.stderr.read() if proc.stderr else b""
    return proc


def _stop(proc: subprocess.Popen[bytes]) -> None:
    proc.send_signal(signal.SIGINT)
    try:
        proc.wait(timeout=30)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()
    if proc.stderr is not None:
        proc.stderr.close()


def _read_log(log: Path) -> list[tuple[float, int, bytes]]:
    """The candump -L log through cantools' candump parser (a reader that is not ours)."""
    frames, bad = [], []
    with log.open() as f:
        for line, fr in cantools.logreader.Parser(f).iterlines(keep_unknowns=True):
            if fr is None:
                bad.append(line)
                continue
            frames.append((fr.timestamp.timestamp(), fr.frame_id, bytes(fr.data)))
    assert not bad, f"lines cantools could not parse: {bad[:3]}"
    return frames


def _dbc_decode(frames: list[tuple[float, int, bytes]]) -> Counter[str]:
    """Decode every frame whose ID and length are the DBC's; count what is what."""
    db = cantools.database.load_file(str(DBC_PATH))
    by_id = {m.frame_id: m for m in db.messages}
    seen: Counter[str] = Counter()
    for _t, cid, data in frames:
        m = by_id.get(cid)
        if m is None:
            seen["not in the DBC"] += 1
        elif len(data) != m.length:
            seen[f"{m.name}: remapped or counter-less ({len(data)} bytes)"] += 1
        else:
            sig = m.decode(data)  # raises on a frame that does not fit
            seen[m.name] += 1
            if m.name == "Truth_Node1" and sig["TRUTH_Velocity"] > 1.0:
                seen["truth: the motor turned"] += 1
    return seen


def test_candump_of_python_canopen_decodes_with_cantools_and_tshark(
        emulator: tuple[str, Path], tmp_path: Path) -> None:  # noqa: F811
    iface, _ = emulator
    log = tmp_path / "canopen.log"
    dump = _candump(iface, log)
    try:
        _session(emulator)
    finally:
        _stop(dump)
    frames = _read_log(log)
    assert len(frames) > 100

    seen = _dbc_decode(frames)
    for name in ("Feedback_Node1", "Truth_Node1", "Heartbeat_Node1", "EMCY_Node1", "NMT",
                 "truth: the motor turned"):
        assert seen[name] > 0, (name, seen)
    # SYNC without counter (python-canopen's producer) and RPDO1 remapped to controlword + torque
    assert seen["SYNC: remapped or counter-less (0 bytes)"] > 10, seen
    assert seen["Command_Node1: remapped or counter-less (4 bytes)"] > 10, seen
    torques = {struct.unpack("<Hh", d)[1] for _t, c, d in frames if c == 0x201 and len(d) == 4}
    assert 100 in torques  # the master's 10 % torque, read by the RPDO's mapping (0x6040, 0x6071)

    tshark = shutil.which("tshark")
    if tshark is None:
        pytest.fail("tshark is not installed: scripts/setup.sh installs it (see docs/real-drives.md)",
                    pytrace=False)
    pcap = tmp_path / "canopen.pcap"
    assert write_socketcan_pcap(pcap, frames) == len(frames)
    rows = tshark_canopen(pcap, tshark)
    assert len(rows) == len(frames)
    malformed = [r for r in rows if r["_ws.malformed"]]
    assert not malformed, malformed[:3]
    fc = Counter(int(r["function_code"], 16) for r in rows)
    assert fc[0x0] > 0 and fc[0x1] > 10 and fc[0xE] > 0  # NMT, SYNC/EMCY, NMT error control
    assert fc[0xB] > 5 and fc[0xC] > 5  # SDO server -> client and client -> server
    assert fc[0x3] > 10 and fc[0x4] > 10 and fc[0x5] > 0  # TPDO1, RPDO1, TPDO2
    sdo_idx = {r["sdo.main_idx"] for r in rows if r["sdo.main_idx"]}
    assert {"0x1000", "0x1018", "0x1600", "0x1a02", "0x6060"} <= sdo_idx, sdo_idx
    assert "0x8250" in {r["em.err_code"] for r in rows}
    assert {"0x05", "0x7f"} <= {r["nmt_guard.state"] for r in rows}
