"""End-to-end protection (protocol/e2e.py, controller_c/src/e2e.c, docs/faults.md): the CRC-8 of
both languages against the AUTOSAR check values, protect / check, the layout the DBC comments
state, the emulator's side, and the controller's side through the fake CAN socket."""

from __future__ import annotations

import ctypes
import json
import os
import re
import struct
from dataclasses import replace
from pathlib import Path

import pytest

from protocol import e2e, protocol
from tests.unit.test_controller_cli import FakeBus, _boot, _cfg

pytestmark = pytest.mark.unit

# AUTOSAR SWS CRC Library, CRC-8 SAE J1850 (0x1D, start and XOR 0xFF): its listed check values.
AUTOSAR_CRC8 = [(b"123456789", 0x4B), (bytes(4), 0x59), (bytes([0xF2, 0x01, 0x83]), 0x37)]


@pytest.mark.parametrize("data, crc", AUTOSAR_CRC8)
def test_python_crc8_check_values(data: bytes, crc: int) -> None:
    assert e2e.crc8(data) == crc
    assert e2e.crc8(data[2:], e2e.crc8(data[:2]), first=False) == crc  # chained as AUTOSAR does
    assert e2e.crc8(b"123456789") == e2e.CRC8_CHECK


def test_python_crc8_against_crccheck() -> None:
    """An independent implementation (crccheck's Crc8SaeJ1850) agrees on random data."""
    crccheck = pytest.importorskip("crccheck.crc")
    for n in range(64):
        d = os.urandom(n % 12)
        assert e2e.crc8(d) == crccheck.Crc8SaeJ1850.calc(d)


def test_c_and_python_crc_agree(c_build: Path) -> None:
    lib = ctypes.CDLL(str(c_build / "libactuator_law.so"))
    lib.e2e_crc8.restype = ctypes.c_uint8
    lib.e2e_crc8.argtypes = [ctypes.c_char_p, ctypes.c_size_t, ctypes.c_uint8, ctypes.c_int]
    lib.e2e_frame_crc.restype = ctypes.c_uint8
    lib.e2e_frame_crc.argtypes = [ctypes.c_uint32, ctypes.c_char_p, ctypes.c_size_t]
    for data, crc in AUTOSAR_CRC8:
        assert lib.e2e_crc8(data, len(data), 0, 1) == crc
    for i in range(200):
        d = os.urandom(i % 8)
        cid = 0x181 + i % 0x600
        assert lib.e2e_frame_crc(cid, d, len(d)) == e2e.frame_crc(cid, d)


def test_protect_and_check() -> None:
    plain = struct.pack("<iHB", 1000, 0, 7)  # Feedback_Node2: counts 1000, status 0, counter 7
    frame = e2e.protect(0x182, plain)
    # by hand: CRC-8 over 82 01 e8 03 00 00 00 00 07 (crccheck's Crc8SaeJ1850 gives 0x42 too)
    assert frame == bytes.fromhex("e803000000000742")
    assert e2e.check(0x182, frame, 7) == plain
    assert e2e.check(0x183, frame, 7) is None  # the data ID: another node's frame
    assert e2e.check(0x182, plain, 7) is None  # unprotected: wrong length
    for bit in range(64):  # every single bit flip, the CRC byte included
        bad = bytearray(frame)
        bad[bit // 8] ^= 1 << bit % 8
        assert e2e.check(0x182, bytes(bad), 7) is None
    assert e2e.protect(0x202, bytes.fromhex("102700000701")) == bytes.fromhex("102700000701d7")
    with pytest.raises(ValueError, match="no byte for the CRC"):
        e2e.protect(0x281, bytes(8))


def test_dbc_leaves_a_byte_and_says_so() -> None:
    """The CRC goes after the DBC layout of the protected kinds: room for it, and the DBC's
    comment of every Command and Feedback message states it."""
    p = protocol()
    for kind in e2e.PROTECTED_KINDS:
        assert p.kinds[kind].length + 1 <= 8
        for node in range(1, 5):
            msg = p.db.get_frame_message_by_frame_id(p.frame_id(kind, node)) \
                if hasattr(p.db, "get_frame_message_by_frame_id") else p.db.get_message_by_frame_id(
                    p.frame_id(kind, node))
            assert f"DLC {p.kinds[kind].length + 1}: CRC-8 SAE J1850" in (msg.comment or "")


def _feedback(ch: int, counts: int, counter: int) -> bytes:
    return e2e.protect(0x181 + ch, struct.pack("<iHB", counts, 0, counter))


def test_controller_e2e_through_fakecan(c_build: Path, tmp_path: Path) -> None:
    """e2e = 1: the controller's commands carry a correct CRC; a feedback frame with a flipped bit
    (DLC kept) or without its CRC is counted (e2e_errors) and missing, so the channel faults after
    fb_missing_max_cycles (3) as for lost feedback (0 V, CMD_FAULTED); the other channels go on."""
    cfg = replace(_cfg(sync_timeout_s=0.1), e2e=1)
    n_cycles = 12
    bus = FakeBus(c_build, tmp_path, cfg, "--cycles", str(n_cycles))
    _boot(bus)
    assert bus.recv() == (0x000, bytes([1, 0]))
    flags_ch2 = []
    emcy: list[tuple[int, int]] = []  # (cycle, error code) from the controller's node 0x80 + 127

    def recv() -> tuple[int, bytes]:
        while True:
            can_id, data = bus.recv()
            if can_id != 0x0FF:
                return can_id, data
            emcy.append((k, struct.unpack("<HBI", data[:7])[0]))

    for k in range(1, n_cycles + 1):
        assert bus.recv() == (0x080, bytes([k]))
        for ch in range(4):
            fb = _feedback(ch, 100 * k, k)
            if ch == 1 and 3 <= k <= 8:
                bad = bytearray(fb)
                bad[0] ^= 0x10  # a flipped count bit: ID, DLC and counter kept
                fb = bytes(bad) if k % 2 else fb[:7]  # or the CRC byte missing
            bus.send(0x181 + ch, fb)
            bus.send(0x681 + ch, struct.pack("<iB", 0, k))
        for ch in range(4):
            can_id, data = recv()
            assert can_id == 0x201 + ch and len(data) == 7, (k, ch, data)
            assert e2e.check(can_id, data, 6) is not None, (k, ch)
            if ch == 1:
                flags_ch2.append(data[5])
    for _ch in range(4):
        recv()  # the shutdown commands
    recv()
    rc, _out, err = bus.finish()
    assert rc == 0, err
    assert emcy == [(6, 0x8100), (9, 0x0000)]  # feedback missing on ch2, then its error reset
    stats = json.loads(bus.stats.read_text())
    assert stats["e2e_errors"] == [0, 6, 0, 0]
    assert stats["missing_feedback"] == [0, 6, 0, 0]
    assert stats["malformed_frames"] == 0
    assert stats["supervision"]["channel_faults"] == [0, 1, 0, 0]
    assert stats["supervision"]["restarts"] == [0, 1, 0, 0]
    # cycles 3..5 held (missing), 6..8 faulted (0 V, CMD_FAULTED), 9 the restart baseline
    assert [bool(f & 0x10) for f in flags_ch2[5:8]] == [True, True, True]
    assert not flags_ch2[1] & 0x10 and not flags_ch2[10] & 0x10


def test_controller_e2e_off_by_default_sends_the_dbc_length(c_build: Path, tmp_path: Path) -> None:
    bus = FakeBus(c_build, tmp_path, _cfg(sync_timeout_s=0.1), "--cycles", "2")
    _boot(bus)
    assert bus.recv() == (0x000, bytes([1, 0]))
    for k in (1, 2):
        assert bus.recv() == (0x080, bytes([k]))
        for ch in range(4):
            bus.send(0x181 + ch, struct.pack("<iHB", 0, 0, k))
            bus.send(0x681 + ch, struct.pack("<iB", 0, k))
        for ch in range(4):
            can_id, data = bus.recv()
            assert can_id == 0x201 + ch and len(data) == 6
    rc, _out, err = bus.finish()
    assert rc == 0, err
    assert json.loads(bus.stats.read_text())["e2e_errors"] == [0, 0, 0, 0]


def test_controller_e2e_needs_the_rig_profile(c_build: Path, tmp_path: Path) -> None:
    cfg = replace(_cfg(), e2e=1, profile="cia402")
    bus = FakeBus(c_build, tmp_path, cfg)
    rc, _out, err = bus.finish()
    assert rc == 2
    assert "e2e = 1 needs profile = rig (CiA 402 drives have no E2E)" in err
    assert not bus.stats.exists()  # refused before anything is written


def test_emulator_e2e(capsys: pytest.CaptureFixture[str]) -> None:
    """The emulator with e2e: Feedback carries a correct CRC (DLC 8), a Command with a wrong CRC
    (or none) is counted and missing (the drive holds, FB_CMD_MISSING), a good one is applied;
    the C core is not used (one line on stderr)."""
    import uuid

    import can

    from plant_py import ChannelParams, Plant
    from plant_py.node import PlantNode
    from protocol import FB_CMD_MISSING, NMT_START

    p = protocol()
    ch = f"e2e-{uuid.uuid4().hex}"
    a, b = can.Bus(interface="virtual", channel=ch), can.Bus(interface="virtual", channel=ch)
    try:
        node = PlantNode(a, Plant([ChannelParams()] * 4), e2e=True, plant_core="c")
        assert "plant core: python (E2E protection" in capsys.readouterr().err

        def send(arb_id: int, data: bytes) -> list[can.Message]:
            b.send(can.Message(arbitration_id=arb_id, data=data, is_extended_id=False))
            node.poll(0.0)
            out = []
            while (m := b.recv(0.0)) is not None:
                out.append(m)
            return out

        node.start()
        send(p.nmt.frame_id, p.nmt.pack(NMT_START, 0))
        fbs = [m for m in send(p.sync.frame_id, p.sync.pack(1))
               if p.classify(m.arbitration_id) == ("feedback", m.arbitration_id - 0x180)]
        assert len(fbs) == 4
        for m in fbs:
            assert len(m.data) == 8 and e2e.check(m.arbitration_id, bytes(m.data), 7) is not None
        cmd = p.kinds["command"]
        for n in (1, 2, 3, 4):
            plain = cmd.pack(5.0, 1, 0)
            data = e2e.protect(p.frame_id("command", n), plain)
            if n == 2:
                data = bytes([data[0] ^ 1]) + data[1:]  # a flipped bit, DLC kept
            if n == 3:
                data = plain  # no CRC
            send(p.frame_id("command", n), data)
        send(p.sync.frame_id, p.sync.pack(2))
        assert node.applied_V == [5.0, 0.0, 0.0, 5.0]
        fb = {p.classify(m.arbitration_id)[1]: p.kinds["feedback"].unpack(bytes(m.data)[:7])
              for m in send(p.sync.frame_id, p.sync.pack(3)) if p.classify(m.arbitration_id)[0] == "feedback"}
        # the feedback of SYNC(3) reports cycle 1's commands: the two rejected ones are missing
        assert [bool(int(fb[n][1]) & FB_CMD_MISSING) for n in (1, 2, 3, 4)] == [False, True, True, False]
        s = node.get_stats()
        assert s["e2e_errors"] == [0, 1, 1, 0]
        assert s["malformed_frames"] == 0 and s["plant_core"] == "python"
    finally:
        a.shutdown()
        b.shutdown()


REPO = Path(__file__).resolve().parents[2]
CFG = REPO / "controller_c" / "config"


@pytest.mark.parametrize("ini, table, message", [
    ("faults.ini", "[e2e]\nenabled = true\n", "e2e.enabled: true, but the controller config"),
    ("faults_e2e.ini", "", "e2e.enabled: false (or no [e2e] table), but the controller config"),
    ("faults_e2e.ini", "[e2e]\nenabled = 1\n", "e2e.enabled: must be true or false (got 1)"),
    ("faults_e2e.ini", "[e2e]\nenable = true\n", "e2e.enable: unknown key (allowed: enabled)"),
    ("faults_e2e.ini", "e2e = true\n", "e2e: must be a table"),
])
def test_scenario_e2e_errors(tmp_path: Path, ini: str, table: str, message: str) -> None:
    from rig.errors import ConfigError
    from rig.inputs import scenario

    f = tmp_path / "s.toml"
    top, _, rest = table.partition("[e2e]")
    f.write_text(f'controller = "{CFG / ini}"\n{top}[profile]\nkind = "wr1"\n'
                 + (f"[e2e]{rest}" if "[e2e]" in table else ""))
    with pytest.raises(ConfigError, match=re.escape(message)) as exc:
        scenario.load(f)
    assert str(exc.value).startswith(f"{f}: e2e")


def test_plan_passes_e2e_to_the_emulator(tmp_path: Path) -> None:
    from rig.bus.plan import plan_case
    from rig.inputs.case import load_case

    case = load_case(REPO / "scenarios" / "faults" / "gw_corrupt_e2e_ch2.toml")
    plan = plan_case(case, "vcan0", tmp_path)
    assert plan.e2e and "--e2e" in plan.plant_cmd()
    plain = plan_case(load_case(REPO / "scenarios" / "faults" / "gw_corrupt_ch2.toml"), "vcan0", tmp_path)
    assert not plain.e2e and "--e2e" not in plain.plant_cmd()


def test_extract_cycles_strips_and_drops(tmp_path: Path) -> None:
    """The recording's reader with e2e: a good CRC is stripped, a bad one makes the sample missing."""
    from rig.record.extract import extract_cycles

    frames = [(0, 0x080, bytes([1]), False)]
    for ch in range(4):
        fb = e2e.protect(0x181 + ch, struct.pack("<iHB", 10 + ch, 0, 1))
        if ch == 2:
            fb = bytes([fb[0] ^ 4]) + fb[1:]
        frames.append((1, 0x181 + ch, fb, False))
        frames.append((2, 0x201 + ch, e2e.protect(0x201 + ch, struct.pack("<iBB", 1000, 1, 0)), True))
    d = extract_cycles(frames, (1, 2, 3, 4), e2e=True)
    assert list(d.fb_missing[0]) == [False, False, True, False]
    assert list(d.counts[0]) == [10, 11, 0, 13]
    assert list(d.u_V[0]) == [1.0] * 4
    off = extract_cycles(frames, (1, 2, 3, 4))  # without: every protected frame is the wrong length
    assert off.fb_missing[0].all()


def test_report_flags_read_protected_frames() -> None:
    from rig.report.data import per_cycle_flags

    frames = [(0, 0x080, bytes([1]), False)]
    for ch in range(4):  # status 4: stuck; flags 1: saturated
        frames.append((1, 0x181 + ch, e2e.protect(0x181 + ch, struct.pack("<iHB", 0, 4, 1)), False))
        frames.append((2, 0x201 + ch, e2e.protect(0x201 + ch, struct.pack("<iBB", 0, 1, 1)), True))
    stuck, _fault, sat = per_cycle_flags(frames, [1, 2, 3, 4], 1, e2e=True)
    assert stuck.all() and sat.all()
    stuck, _fault, sat = per_cycle_flags(frames, [1, 2, 3, 4], 1)
    assert not stuck.any() and not sat.any()
