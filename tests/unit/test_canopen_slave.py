"""The emulator as a CiA 301 slave, checked with python-canopen's own SDO client, PDO and NMT code
(third-party master) on a python-can virtual bus, and the pure pieces (dictionary, SDO server,
CiA 402 state machine) on their own (docs/reference.md §8, docs/real-drives.md)."""

from __future__ import annotations

import math
import struct
import threading
import time
import uuid
from collections.abc import Iterator

import can
import pytest

from plant_py import ChannelParams, Plant
from plant_py.canopen import cia402
from plant_py.canopen.objdict import (
    ABORT_COMMAND,
    ABORT_HIGH,
    ABORT_LENGTH,
    ABORT_LENGTH_HIGH,
    ABORT_LENGTH_LOW,
    ABORT_LOW,
    ABORT_NO_OBJECT,
    ABORT_NO_SUB,
    ABORT_NOT_MAPPABLE,
    ABORT_PDO_LENGTH,
    ABORT_READ_ONLY,
    ABORT_STATE,
    ABORT_TOGGLE,
    ABORT_UNSUPPORTED,
    ABORT_VALUE,
    ABORT_WRITE_ONLY,
    NodeDict,
    SdoAbort,
)
from plant_py.canopen.sdo import SdoServer, abort_frame
from plant_py.node import PlantNode
from protocol import HB_OPERATIONAL, HB_PREOP, gen_eds, od

canopen = pytest.importorskip("canopen")
EDS = str(gen_eds.EDS_PATH)


@pytest.fixture()
def net() -> Iterator[tuple[object, PlantNode]]:
    """A python-canopen Network and a served PlantNode (nodes 1..4) on one virtual bus."""
    ch = f"co-{uuid.uuid4().hex}"
    bus = can.Bus(interface="virtual", channel=ch, receive_own_messages=False)
    node = PlantNode(bus, Plant([ChannelParams()] * 4))
    stop = threading.Event()
    th = threading.Thread(target=node.run, args=(stop,), daemon=True)
    network = canopen.Network()
    network.connect(interface="virtual", channel=ch)
    th.start()
    try:
        yield network, node
    finally:
        stop.set()
        th.join(5)
        network.disconnect()
        bus.shutdown()
    assert not th.is_alive()


def _abort(fn: object) -> int:
    with pytest.raises(canopen.SdoAbortedError) as ei:
        fn()  # type: ignore[operator]
    return int(ei.value.code)


def test_sdo_reads_of_the_mandatory_objects(net: tuple) -> None:
    network, _ = net
    n = network.add_node(2, EDS)
    assert n.sdo[0x1000].raw == 0x192 and n.sdo[0x1001].raw == 0
    assert [n.sdo[0x1018][s].raw for s in (1, 2, 3, 4)] == [od.VENDOR_ID, od.PRODUCT_CODE, od.REVISION, 2]
    assert n.sdo[0x1008].raw == "actuator-hil emulated DC motor drive"  # segmented upload (36 bytes)
    assert n.sdo[0x1017].raw == 1000 and n.sdo[0x1019].raw == 240 and n.sdo[0x6502].raw == od.SUPPORTED_MODES


def test_sdo_aborts_change_nothing(net: tuple) -> None:
    network, node = net
    n = network.add_node(1, EDS)
    sdo = n.sdo
    assert _abort(lambda: sdo.upload(0x1234, 0)) == ABORT_NO_OBJECT
    assert _abort(lambda: sdo.upload(0x1018, 9)) == ABORT_NO_SUB
    assert _abort(lambda: sdo.download(0x1000, 0, b"\x00\x00\x00\x00")) == ABORT_READ_ONLY
    assert _abort(lambda: sdo.download(0x1017, 0, b"\x01")) == ABORT_LENGTH_LOW
    assert _abort(lambda: sdo.download(0x1017, 0, b"\x01\x02\x03\x04\x05", force_segment=True)) \
        == ABORT_LENGTH_HIGH
    assert _abort(lambda: sdo.download(0x6071, 0, struct.pack("<h", 1001))) == ABORT_HIGH
    assert _abort(lambda: sdo.download(0x6071, 0, struct.pack("<h", -1001))) == ABORT_LOW
    assert sdo[0x1017].raw == 1000 and sdo[0x6071].raw == 0
    network.nmt.send_command(0x01)
    time.sleep(0.05)
    assert node.nmt_state[0] == HB_OPERATIONAL
    assert _abort(lambda: sdo[0x1800][1].__setattr__("raw", 0x80000181)) == ABORT_STATE
    assert sdo[0x1800][1].raw == 0x181


def test_sdo_download_expedited_and_segmented_and_heartbeat_period(net: tuple) -> None:
    network, node = net
    n = network.add_node(3, EDS)
    n.sdo[0x6071].raw = -250
    n.sdo.download(0x60FF, 0, struct.pack("<i", 123456), force_segment=True)
    assert n.sdo[0x6071].raw == -250 and n.sdo[0x60FF].raw == 123456
    n.sdo[0x1017].raw = 100
    assert node.heartbeat_s == pytest.approx(0.1)
    beats: list[float] = []
    n.nmt.add_heartbeat_callback(lambda st: beats.append(time.monotonic()))
    time.sleep(0.55)
    assert 3 <= len(beats) <= 7  # every 100 ms (the other nodes too: the shortest period rules)


def test_pdo_read_and_remap_through_save_in_preoperational(net: tuple) -> None:
    network, node = net
    n = network.add_node(4, EDS)
    n.tpdo.read()
    n.rpdo.read()
    assert [v.index for v in n.tpdo[1]] == [0x2100] * 3 and n.tpdo[1].cob_id == 0x184
    assert [v.length for v in n.rpdo[1]] == [32, 8, 8] and not n.rpdo[2].enabled
    n.tpdo[3].clear()
    n.tpdo[3].add_variable(0x6041)
    n.tpdo[3].add_variable(0x6064)
    n.tpdo[3].enabled = True
    n.tpdo[3].save()
    d = node.co.dicts[3]
    assert d[(0x1A02, 0)] == 2 and d[(0x1A02, 1)] == 0x60410010 and d[(0x1802, 1)] == 0x384
    n.tpdo[3].read()
    assert [v.index for v in n.tpdo[3]] == [0x6041, 0x6064] and n.tpdo[3].enabled
    # a mapping that does not fit: the target is not mappable / not an object
    n.sdo[0x1802][1].raw = 0x80000384
    n.sdo[0x1A02][0].raw = 0
    assert _abort(lambda: n.sdo[0x1A02][1].__setattr__("raw", 0x10000020)) == ABORT_NOT_MAPPABLE
    assert _abort(lambda: n.sdo[0x1A02][1].__setattr__("raw", 0x60410020)) == ABORT_NOT_MAPPABLE
    n.sdo[0x1802][1].raw = 0x384
    assert _abort(lambda: n.sdo[0x1A02][0].__setattr__("raw", 1)) == ABORT_UNSUPPORTED  # valid PDO


def test_nmt_resets_restore_defaults(net: tuple) -> None:
    network, node = net
    n = network.add_node(1, EDS)
    n.sdo[0x1017].raw = 300
    n.sdo[0x6060].raw = 10
    n.nmt.send_command(0x82)  # reset communication: 0x1000-0x1FFF only
    time.sleep(0.05)
    assert n.sdo[0x1017].raw == 1000 and n.sdo[0x6060].raw == 10 and n.sdo[0x6061].raw == 10
    n.nmt.send_command(0x81)  # reset node: everything
    time.sleep(0.05)
    assert n.sdo[0x6060].raw == od.MODE_VOLTAGE and node.nmt_state[0] == HB_PREOP


def test_cia402_state_machine_through_sdo(net: tuple) -> None:
    network, _ = net
    n = network.add_node(2, EDS)
    assert cia402.state_of(n.sdo[0x6041].raw) == cia402.SWITCH_ON_DISABLED
    for cw, want in ((0x06, cia402.READY), (0x07, cia402.SWITCHED_ON), (0x0F, cia402.ENABLED),
                     (0x07, cia402.SWITCHED_ON), (0x0F, cia402.ENABLED), (0x02, cia402.QUICK_STOP),
                     (0x00, cia402.SWITCH_ON_DISABLED)):
        n.sdo[0x6040].raw = cw
        assert cia402.state_of(n.sdo[0x6041].raw) == want, hex(cw)


def test_sync_without_counter_gives_feedback(net: tuple) -> None:
    network, node = net
    got: list[can.Message] = []
    network.subscribe(0x181, lambda cid, data, ts: got.append(bytes(data)))
    network.nmt.send_command(0x01)
    time.sleep(0.05)
    for _ in range(3):
        network.send_message(0x80, b"")
        time.sleep(0.05)
    assert [d[6] for d in got] == [1, 2, 3]  # each counter-less SYNC is the next cycle
    assert node.stats["syncs"] == 3 and node.stats["malformed_frames"] == 0


# -- the pure pieces ---------------------------------------------------------------------------

def test_write_only_and_toggle_and_short_frames() -> None:
    d = NodeDict(1)
    d.objs[0x2300] = od.Obj(0x2300, "test", od.VAR, {0: od.Entry("wo", od.UNSIGNED8, "wo")})
    d.values[(0x2300, 0)] = 0
    with pytest.raises(SdoAbort) as ei:
        d.read(0x2300, 0)
    assert ei.value.code == ABORT_WRITE_ONLY
    srv = SdoServer(d)
    assert srv.handle(b"\x40\x08\x10\x00\x00\x00\x00\x00")[0] == 0x41  # segmented upload starts
    r = srv.handle(b"\x70" + bytes(7))  # toggle 1 first: wrong
    assert r[0] == 0x80 and struct.unpack_from("<I", r, 4)[0] == ABORT_TOGGLE
    assert srv.handle(b"\x40\x00") is not None and srv.handle(b"\x40\x00")[0] == 0x80
    assert srv.handle(b"\xa0" + bytes(7))[0] == 0x80  # block upload: not supported, aborted
    assert srv.handle(b"\x80" + bytes(7)) is None  # client abort: no answer


def test_fault_reaction_and_reset() -> None:
    dr = cia402.Drive402()
    dr.power_up()
    for cw in (6, 7, 15):
        dr.controlword(cw)
    assert dr.enabled and dr.statusword & 0x6F == 0x27
    assert dr.fault(0x8130) and not dr.enabled and cia402.state_of(dr.statusword) == cia402.FAULT_REACTION
    dr.tick()
    assert cia402.state_of(dr.statusword) == cia402.FAULT and dr.error_code == 0x8130
    dr.controlword(15)
    assert dr.state == cia402.FAULT  # no rising edge of bit 7
    dr.controlword(0x80)
    assert dr.state == cia402.SWITCH_ON_DISABLED and dr.error_code == 0


def test_fault_reset_is_the_rising_edge_of_bit_7_only() -> None:
    """CiA 402: transition 15 is on the 0 -> 1 edge of controlword bit 7; a level held through a
    new fault resets nothing, so a master must clear the bit and set it again."""
    dr = cia402.Drive402()
    dr.power_up()
    dr.fault(0x8400)
    dr.tick()
    dr.controlword(0x80)
    assert dr.state == cia402.SWITCH_ON_DISABLED
    dr.fault(0x8400)  # again while 0x80 is still held
    dr.tick()
    dr.controlword(0x80)  # the same level: no edge
    assert dr.state == cia402.FAULT and dr.error_code == 0x8400
    dr.controlword(0x00)
    assert dr.state == cia402.FAULT
    dr.controlword(0x80)  # a new edge
    assert dr.state == cia402.SWITCH_ON_DISABLED and dr.error_code == 0


def _string_object(d: NodeDict, value: str = "") -> None:
    """A writable VISIBLE_STRING at 0x2301 (the shipped dictionary has only constant strings)."""
    d.objs[0x2301] = od.Obj(0x2301, "test string", od.VAR, {0: od.Entry("s", od.VISIBLE_STRING, "rw")})
    d.values[(0x2301, 0)] = value


def _upload(srv: SdoServer, index: int, sub: int) -> tuple[int, list[bytes]]:
    """A segmented upload as a CiA 301 client runs it: (indicated size, the segment responses)."""
    r = srv.handle(struct.pack("<BHB", 0x40, index, sub) + bytes(4))
    assert r is not None and r[0] == 0x41, r  # segmented, size indicated
    size = struct.unpack_from("<I", r, 4)[0]
    segs: list[bytes] = []
    t = 0
    while True:
        r = srv.handle(bytes([0x60 | (t << 4)]) + bytes(7))
        assert r is not None and r[0] >> 5 == 0 and (r[0] >> 4) & 1 == t, r  # scs 0, toggle echoed
        segs.append(r)
        if r[0] & 1:  # c: no more segments
            return size, segs
        assert len(segs) < 10
        t ^= 1


@pytest.mark.parametrize("n", [5, 7, 13, 14, 15, 21])
def test_sdo_segmented_upload_segment_count_and_last_flag(n: int) -> None:
    """CiA 301: ceil(n / 7) segments; c = 1 on the last one only, and n (the unused bytes) counts
    what that last one leaves empty. A multiple of 7 gets no empty extra segment."""
    d = NodeDict(1)
    text = "".join(chr(0x41 + i % 26) for i in range(n))
    _string_object(d, text)
    size, segs = _upload(SdoServer(d), 0x2301, 0)
    assert size == n
    assert len(segs) == -(-n // 7)
    assert [s[0] & 1 for s in segs] == [0] * (len(segs) - 1) + [1]
    unused = (segs[-1][0] >> 1) & 7
    assert unused == 7 * len(segs) - n
    assert b"".join(s[1:8] for s in segs)[:n] == text.encode()


def _download(srv: SdoServer, index: int, sub: int, data: bytes, sized: bool = True) -> int | None:
    """A segmented download as a CiA 301 client runs it (toggle 0, 1, 0, ...): None when the
    server confirmed every segment, else the abort code."""
    cmd = 0x21 if sized else 0x20
    r = srv.handle(struct.pack("<BHBI", cmd, index, sub, len(data) if sized else 0))
    assert r is not None
    if r[0] == 0x80:
        return int(struct.unpack_from("<I", r, 4)[0])
    assert r[0] == 0x60, r
    t = 0
    for off in range(0, len(data), 7):
        chunk = data[off:off + 7]
        last = off + 7 >= len(data)
        r = srv.handle(bytes([(t << 4) | ((7 - len(chunk)) << 1) | int(last)]) + chunk.ljust(7, b"\0"))
        assert r is not None
        if r[0] == 0x80:
            return int(struct.unpack_from("<I", r, 4)[0])
        assert r[0] == 0x20 | (t << 4), r  # scs 1, the segment's toggle echoed
        t ^= 1
    return None


@pytest.mark.parametrize("n", [8, 14, 15, 30])
def test_sdo_segmented_download_of_several_segments(n: int) -> None:
    """CiA 301: the client alternates the toggle from 0; the server follows it. 8 bytes and more
    are two segments or more."""
    d = NodeDict(1)
    _string_object(d)
    text = "".join(chr(0x61 + i % 26) for i in range(n)).encode()
    assert _download(SdoServer(d), 0x2301, 0, text) is None
    assert d[(0x2301, 0)] == text.decode()
    assert _download(SdoServer(d), 0x2301, 0, text[:9], sized=False) is None  # size not indicated
    assert d[(0x2301, 0)] == text[:9].decode()


def test_sdo_segmented_download_too_long_or_wrong_toggle_aborts() -> None:
    """Too long for the object: 0x06070012 (length too high), not a toggle error; a real toggle
    error (the same toggle twice) is 0x05030000; a size indication that the data does not match is
    0x06070010."""
    d = NodeDict(1)
    assert _download(SdoServer(d), 0x1017, 0, bytes(8)) == ABORT_LENGTH_HIGH  # UNSIGNED16, 8 bytes
    assert d[(0x1017, 0)] == od.resolve_default(d.entry(0x1017, 0).default, 1)  # unchanged
    _string_object(d, "x")
    srv = SdoServer(d)
    assert srv.handle(struct.pack("<BHBI", 0x21, 0x2301, 0, 14))[0] == 0x60
    assert srv.handle(b"\x00" + b"abcdefg") == b"\x20" + bytes(7)
    r = srv.handle(b"\x01" + b"hijklmn")  # toggle 0 again
    assert r is not None and r[0] == 0x80 and struct.unpack_from("<I", r, 4)[0] == ABORT_TOGGLE
    assert d[(0x2301, 0)] == "x"
    srv = SdoServer(d)
    assert srv.handle(struct.pack("<BHBI", 0x21, 0x2301, 0, 9))[0] == 0x60
    assert srv.handle(b"\x00" + b"abcdefg") is not None
    r = srv.handle(b"\x11" + b"hijklmn")  # 14 bytes against 9 indicated
    assert r is not None and struct.unpack_from("<I", r, 4)[0] == ABORT_LENGTH and d[(0x2301, 0)] == "x"


def _write(srv: SdoServer, index: int, sub: int, value: int, size: int = 4) -> bytes:
    """An expedited download with the size indicated (CiA 301); the server's whole response."""
    r = srv.handle(struct.pack("<BHB", 0x23 | ((4 - size) << 2), index, sub) + value.to_bytes(4, "little"))
    assert r is not None
    return r


def _ok(r: bytes) -> bool:
    return r == b"\x60" + r[1:4] + bytes(4)


def test_pdo_mapping_rules_abort_with_the_requests_own_index_and_sub() -> None:
    """CiA 301 PDO mapping: remap only while the PDO's COB-ID is invalid and its count 0; only
    PDO-mappable objects of the right length, a read-only one into a TPDO only; at most 64 bits.
    Every refusal is the abort frame of the request's own index and sub-index."""
    d = NodeDict(1)
    srv = SdoServer(d)
    assert _write(srv, 0x1A00, 0, 0, 1) == abort_frame(0x1A00, 0, ABORT_UNSUPPORTED)  # TPDO1 valid
    assert _write(srv, 0x1A00, 2, 0x60410010) == abort_frame(0x1A00, 2, ABORT_UNSUPPORTED)
    assert _ok(_write(srv, 0x1800, 1, 0x80000181))  # TPDO1 invalid: may be remapped
    assert _write(srv, 0x1A00, 1, 0x60410010) == abort_frame(0x1A00, 1, ABORT_UNSUPPORTED)  # count 3
    assert _ok(_write(srv, 0x1A00, 0, 0, 1))
    assert _ok(_write(srv, 0x1A00, 1, 0x60410010))  # statusword (ro) into a TPDO, TPDO1 itself
    assert _write(srv, 0x1A00, 2, 0x3FFF0020) == abort_frame(0x1A00, 2, ABORT_NOT_MAPPABLE)  # no object
    assert _write(srv, 0x1A00, 2, 0x60410120) == abort_frame(0x1A00, 2, ABORT_NOT_MAPPABLE)  # no sub 1
    assert _write(srv, 0x1A00, 2, 0x10000020) == abort_frame(0x1A00, 2, ABORT_NOT_MAPPABLE)  # not PDO
    assert _write(srv, 0x1A00, 2, 0x60410020) == abort_frame(0x1A00, 2, ABORT_NOT_MAPPABLE)  # 32 != 16 bits
    assert _write(srv, 0x1A00, 2, 0x60720010) == abort_frame(0x1A00, 2, ABORT_NOT_MAPPABLE)  # not mappable
    assert _ok(_write(srv, 0x1A00, 2, 0x60640020))
    assert _ok(_write(srv, 0x1A00, 3, 0x60640020))
    # 16 + 32 + 32 = 80 bits: too long as a count of 3, fine as a count of 2 (48 bits)
    assert _write(srv, 0x1A00, 0, 3, 1) == abort_frame(0x1A00, 0, ABORT_PDO_LENGTH)
    assert _ok(_write(srv, 0x1A00, 0, 2, 1))
    assert d.pdo_map(0x1A00) == [(0x6041, 0, d.entry(0x6041, 0)), (0x6064, 0, d.entry(0x6064, 0))]
    # every entry counts: 32 + 32 + 8 = 72 bits is too long (the last one alone, or the first
    # one left out, would fit)
    assert _ok(_write(srv, 0x1A00, 0, 0, 1))
    for sub, m in ((1, 0x60640020), (2, 0x60640020), (3, 0x21000308)):
        assert _ok(_write(srv, 0x1A00, sub, m)), hex(m)
    assert _write(srv, 0x1A00, 0, 3, 1) == abort_frame(0x1A00, 0, ABORT_PDO_LENGTH)
    assert _ok(_write(srv, 0x1A00, 0, 2, 1))  # exactly 64 bits
    # an RPDO takes only objects it may write: the statusword (ro) is refused, the controlword not
    assert _ok(_write(srv, 0x1400, 1, 0x80000201))
    assert _ok(_write(srv, 0x1600, 0, 0, 1))
    assert _write(srv, 0x1600, 1, 0x60410010) == abort_frame(0x1600, 1, ABORT_NOT_MAPPABLE)
    assert _ok(_write(srv, 0x1600, 1, 0x60400010))


def test_sdo_responses_byte_for_byte() -> None:
    """CiA 301 SDO responses as whole frames: expedited upload (e = s = 1, n = unused bytes) up to
    4 bytes, segmented from 5; a segment outside a transfer, a toggle error or a length mismatch is
    the abort of that transfer's index and sub (ABORT_COMMAND without a transfer: index 0); every
    response 8 bytes; the server counts its requests and aborts."""
    d = NodeDict(1)
    d.objs[0x2302] = od.Obj(0x2302, "wo", od.VAR, {0: od.Entry("wo", od.UNSIGNED8, "wo")})
    d.values[(0x2302, 0)] = 0
    _string_object(d, "abcd")
    srv = SdoServer(d)
    up = b"\x40"
    assert srv.handle(up + struct.pack("<HB", 0x1001, 0) + bytes(4)) == b"\x4f\x01\x10\x00" + bytes(4)
    hb = struct.pack("<H", int(d[(0x1017, 0)]))
    assert srv.handle(up + struct.pack("<HB", 0x1017, 0) + bytes(4)) == b"\x4b\x17\x10\x00" + hb + bytes(2)
    assert srv.handle(up + struct.pack("<HB", 0x2301, 0) + bytes(4)) == b"\x43\x01\x23\x00abcd"  # 4 bytes
    assert srv.handle(b"\x40\x02\x23\x00" + bytes(4)) == abort_frame(0x2302, 0, ABORT_WRITE_ONLY)
    assert srv.handle(b"\x60" + bytes(7)) == abort_frame(0, 0, ABORT_COMMAND)  # no upload running
    assert srv.handle(b"\x00" + bytes(7)) == abort_frame(0, 0, ABORT_COMMAND)  # no download running
    d.values[(0x2301, 0)] = "abcdefghij"  # 10 bytes: two segments
    assert srv.handle(up + struct.pack("<HB", 0x2301, 0) + bytes(4)) == b"\x41\x01\x23\x00\x0a" + bytes(3)
    assert srv.handle(b"\x70" + bytes(7)) == abort_frame(0x2301, 0, ABORT_TOGGLE)
    assert srv.handle(up + struct.pack("<HB", 0x2301, 0) + bytes(4))[0] == 0x41
    assert srv.handle(b"\x60" + bytes(7)) == b"\x00abcdefg"
    assert srv.handle(b"\x70" + bytes(7)) == b"\x19hij" + bytes(4)  # t = 1, n = 4, c = 1
    assert srv.handle(b"\x60" + bytes(7)) == abort_frame(0, 0, ABORT_COMMAND)  # the upload is over
    # download: toggle error and size mismatch name the transfer; each segment confirmed in 8 bytes
    assert srv.handle(struct.pack("<BHBI", 0x21, 0x2301, 0, 8)) == b"\x60\x01\x23\x00" + bytes(4)
    assert srv.handle(b"\x10" + b"abcdefg") == abort_frame(0x2301, 0, ABORT_TOGGLE)
    assert srv.handle(struct.pack("<BHBI", 0x21, 0x2301, 0, 0)) is not None  # size 0 indicated
    assert srv.handle(b"\x0d" + b"x" + bytes(6)) == abort_frame(0x2301, 0, ABORT_LENGTH)  # 1 byte, last
    assert srv.handle(struct.pack("<BHBI", 0x21, 0x2301, 0, 8)) is not None
    assert srv.handle(b"\x00" + b"abcdefg") == b"\x20" + bytes(7)
    assert srv.handle(b"\x1d" + b"h" + bytes(6)) == b"\x30" + bytes(7)
    assert d[(0x2301, 0)] == "abcdefgh"
    assert srv.stats == {"requests": 19, "aborts": 7}


def test_state_of_reads_only_the_bits_of_the_cia402_masks() -> None:
    """CiA 402 statusword table: each state is its value under its mask (0x4F or 0x6F); every
    other bit (voltage enabled, warning, remote, target reached, ...) is don't-care."""
    table = {cia402.NOT_READY: (0x4F, 0x00), cia402.SWITCH_ON_DISABLED: (0x4F, 0x40),
             cia402.READY: (0x6F, 0x21), cia402.SWITCHED_ON: (0x6F, 0x23), cia402.ENABLED: (0x6F, 0x27),
             cia402.QUICK_STOP: (0x6F, 0x07), cia402.FAULT_REACTION: (0x4F, 0x0F), cia402.FAULT: (0x4F, 0x08)}
    for state, (mask, value) in table.items():
        free = 0xFFFF & ~mask
        for extra in (0, free, free & 0x00F0, free & 0xFF00, 0x0200, 0x0010):
            assert cia402.state_of(value | extra) == state, (state, hex(value | extra))
    assert cia402.state_of(0x0001) == "UNKNOWN" and cia402.state_of(0x0061) == "UNKNOWN"


def test_a_new_transfer_ends_the_other_one() -> None:
    """One SDO server channel runs one transfer: an upload started during a segmented download
    ends it (its next segment is a command error), and so does a finished download."""
    d = NodeDict(1)
    _string_object(d, "x")
    srv = SdoServer(d)
    assert srv.handle(struct.pack("<BHBI", 0x21, 0x2301, 0, 9))[0] == 0x60
    assert srv.handle(b"\x40\x01\x23\x00" + bytes(4))[0] == 0x4F  # an upload: the download is over
    assert srv.handle(b"\x00" + b"abcdefg") == abort_frame(0, 0, ABORT_COMMAND)
    assert srv.handle(struct.pack("<BHBI", 0x21, 0x2301, 0, 2))[0] == 0x60
    assert srv.handle(b"\x0b" + b"ab" + bytes(5)) == b"\x20" + bytes(7)  # n = 5, c = 1: done
    assert srv.handle(b"\x10" + b"abcdefg") == abort_frame(0, 0, ABORT_COMMAND)
    assert d[(0x2301, 0)] == "ab"


def test_object_rules_abort_with_the_requests_index_and_sub() -> None:
    """CiA 301 value rules of the communication objects and CiA 402's mode: a PDO COB-ID (sub 1)
    takes 11-bit IDs only (bit 29, the 29-bit frame, and ID bits above 0x7FF are refused; bit 31
    valid and bit 30 RTR are flags); 0x1019 = 1 is reserved; 0x6060 takes the modes 0x6502 lists."""
    d = NodeDict(1)
    srv = SdoServer(d)
    for index in (0x1400, 0x1401, 0x1800, 0x1802):
        base = int(d[(index, 1)]) & 0x7FF
        assert _write(srv, index, 1, (1 << 29) | base) == abort_frame(index, 1, ABORT_VALUE), hex(index)
        assert _write(srv, index, 1, 0x800 | base) == abort_frame(index, 1, ABORT_VALUE)
        assert _write(srv, index, 1, 0x10000000 | base) == abort_frame(index, 1, ABORT_VALUE)
        assert _ok(_write(srv, index, 1, 0xC0000000 | base))  # invalid + no RTR: flags, fine
        assert d[(index, 1)] == 0xC0000000 | base
        assert _ok(_write(srv, index, 2, 1, 1))  # the transmission type is no COB-ID
    assert _write(srv, 0x1019, 0, 1, 1) == abort_frame(0x1019, 0, ABORT_VALUE)
    assert _ok(_write(srv, 0x1019, 0, 2, 1)) and _ok(_write(srv, 0x1019, 0, 0, 1))
    assert _write(srv, 0x6060, 0, 0x7E, 1) == abort_frame(0x6060, 0, ABORT_VALUE)
    assert _ok(_write(srv, 0x6060, 0, 10, 1))  # cyclic synchronous torque


# -- the state machine's commands, the slave's process values and the dictionary's aborts, each
# checked in the test's own thread (issue 26: mutation testing maps only those to the code) ------

def _drive_in(state: str) -> cia402.Drive402:
    """A drive brought to ``state`` by the CiA 402 commands a master sends."""
    dr = cia402.Drive402()
    dr.power_up()
    path = {cia402.SWITCH_ON_DISABLED: (), cia402.READY: (0x06,), cia402.SWITCHED_ON: (0x06, 0x07),
            cia402.ENABLED: (0x06, 0x07, 0x0F), cia402.QUICK_STOP: (0x06, 0x07, 0x0F, 0x02)}[state]
    for cw in path:
        dr.controlword(cw)
    assert dr.state == state
    return dr


def test_controlword_commands_by_the_cia402_bit_patterns() -> None:
    """CiA 402 device control: disable voltage is bit 1 clear (xxxx xx0x) whatever bits 0, 2, 3
    say; quick stop is bits 2..1 = 01 (xxxx x01x) whatever bit 0 says; with bit 7 set no command but
    fault reset is given; in fault reaction active the controlword is not obeyed."""
    for state in (cia402.READY, cia402.SWITCHED_ON, cia402.ENABLED):
        for cw in (0x01, 0x05, 0x0D, 0x09):  # bit 1 clear: disable voltage (7, 9, 10)
            dr = _drive_in(state)
            dr.controlword(cw)
            assert dr.state == cia402.SWITCH_ON_DISABLED, (state, hex(cw))
    for cw in (0x02, 0x03, 0x0B):  # quick stop with bit 0 set or clear
        dr = _drive_in(cia402.ENABLED)
        dr.controlword(cw)
        assert dr.state == cia402.QUICK_STOP and not dr.enabled, hex(cw)
    for state in (cia402.READY, cia402.SWITCHED_ON):  # quick stop outside operation: 7 / 10
        dr = _drive_in(state)
        dr.controlword(0x02)
        assert dr.state == cia402.SWITCH_ON_DISABLED, state
    for state in (cia402.SWITCH_ON_DISABLED, cia402.READY, cia402.SWITCHED_ON, cia402.ENABLED):
        for cw in (0x86, 0x87, 0x8F, 0x80):  # bit 7 set: a fault reset outside fault does nothing
            dr = _drive_in(state)
            dr.controlword(cw)
            assert dr.state == state, (state, hex(cw))
    dr = _drive_in(cia402.ENABLED)
    assert dr.fault(0x8400)
    for cw in (0x06, 0x07, 0x0F, 0x00):
        dr.controlword(cw)
        assert dr.state == cia402.FAULT_REACTION, hex(cw)


def test_quick_stop_active_leaves_by_enable_or_completes() -> None:
    """CiA 402 from quick stop active: enable operation goes back to operation enabled (16); quick
    stop again completes it (torque off at once) into switch on disabled (12); switch on disabled
    does not enable operation (no transition 4 from there)."""
    dr = _drive_in(cia402.QUICK_STOP)
    dr.controlword(0x0F)
    assert dr.state == cia402.ENABLED and dr.enabled
    dr = _drive_in(cia402.QUICK_STOP)
    dr.controlword(0x02)
    assert dr.state == cia402.SWITCH_ON_DISABLED
    dr = _drive_in(cia402.SWITCH_ON_DISABLED)
    dr.controlword(0x0F)
    assert dr.state == cia402.SWITCH_ON_DISABLED and not dr.enabled
    assert dr.transitions == 1  # power-up only


def _bare_slave(nodes: tuple[int, ...] = (3, 5)) -> tuple[object, list[tuple[int, bytes]]]:
    from plant_py.canopen.slave import CanopenSlave

    sent: list[tuple[int, bytes]] = []
    sl = CanopenSlave(nodes, Plant([ChannelParams()] * len(nodes)), lambda i: HB_PREOP,
                      lambda cid, data: sent.append((cid, bytes(data))))
    return sl, sent


def _sdo_read(sl: object, sent: list[tuple[int, bytes]], i: int, index: int, sub: int) -> bytes:
    """An expedited upload through CanopenSlave.on_sdo: the response's data bytes (4)."""
    sent.clear()
    sl.on_sdo(i, struct.pack("<BHB", 0x40, index, sub) + bytes(4))  # type: ignore[attr-defined]
    (cid, r), = sent
    node = sl.nodes[i]  # type: ignore[attr-defined]
    assert cid == 0x580 + node and r[0] & 0xE3 == 0x43 and r[1:4] == struct.pack("<HB", index, sub), r.hex()
    return r[4:8]


def test_sdo_upload_of_process_values_reads_the_plant_now() -> None:
    """docs/reference.md §8: an SDO upload of a process value gives the plant's value at that
    moment: 0x6041 statusword and 0x603F error code of the drive, 0x6064 and 0x2100:1 the encoder
    counts (INTEGER32, wrapped), 0x606C counts/s (round(w cpr / 2 pi), 0 when w is not finite),
    0x2200:1/2 the shaft's w and dw/dt (REAL32); every channel its own."""
    sl, sent = _bare_slave()
    plant = sl.plant  # type: ignore[attr-defined]
    cpr = plant.params[1].counts_per_rev
    st = plant.states[1]
    st.theta_rad = 3.25 * 2 * math.pi  # 3.25 turns
    st.w_rad_s, st.accel_rad_s2 = -12.5, 40.25
    counts = plant.counts()[1]
    assert counts == math.floor(3.25 * cpr) != 0
    sl.drives[1].fault(0x8400)  # type: ignore[attr-defined]
    sl.drives[1].tick()  # type: ignore[attr-defined]
    i32 = struct.Struct("<i")
    assert struct.unpack("<H", _sdo_read(sl, sent, 1, 0x6041, 0)[:2])[0] == sl.drives[1].statusword  # type: ignore[attr-defined]
    assert cia402.state_of(struct.unpack("<H", _sdo_read(sl, sent, 1, 0x6041, 0)[:2])[0]) == cia402.FAULT
    assert struct.unpack("<H", _sdo_read(sl, sent, 1, 0x603F, 0)[:2])[0] == 0x8400
    assert i32.unpack(_sdo_read(sl, sent, 1, 0x6064, 0))[0] == counts
    assert i32.unpack(_sdo_read(sl, sent, 1, 0x2100, 1))[0] == counts
    assert i32.unpack(_sdo_read(sl, sent, 1, 0x606C, 0))[0] == round(-12.5 * cpr / (2 * math.pi)) == -1194
    assert struct.unpack("<f", _sdo_read(sl, sent, 1, 0x2200, 1))[0] == -12.5
    assert struct.unpack("<f", _sdo_read(sl, sent, 1, 0x2200, 2))[0] == 40.25
    # channel 0 is untouched: its own values
    assert i32.unpack(_sdo_read(sl, sent, 0, 0x6064, 0))[0] == 0
    assert struct.unpack("<H", _sdo_read(sl, sent, 0, 0x603F, 0)[:2])[0] == 0
    assert cia402.state_of(struct.unpack("<H", _sdo_read(sl, sent, 0, 0x6041, 0)[:2])[0]) \
        == cia402.SWITCH_ON_DISABLED
    # the wire's INTEGER32: counts past 2^31 wrap, negative counts stay negative
    st.theta_rad = ((1 << 31) + 5) * 2 * math.pi / cpr
    wrapped = ((plant.counts()[1] + (1 << 31)) & 0xFFFFFFFF) - (1 << 31)
    assert wrapped < 0
    assert i32.unpack(_sdo_read(sl, sent, 1, 0x6064, 0))[0] == wrapped
    assert i32.unpack(_sdo_read(sl, sent, 1, 0x2100, 1))[0] == wrapped
    st.theta_rad = -7.5 * 2 * math.pi / cpr
    assert i32.unpack(_sdo_read(sl, sent, 1, 0x6064, 0))[0] == plant.counts()[1] == -8
    st.w_rad_s = math.inf
    assert i32.unpack(_sdo_read(sl, sent, 1, 0x606C, 0))[0] == 0
    st.w_rad_s = math.nan
    assert i32.unpack(_sdo_read(sl, sent, 1, 0x606C, 0))[0] == 0


def _real(srv: SdoServer, index: int, sub: int, v: float) -> bytes:
    """A REAL64 (8 bytes) written by segmented download, size indicated: the last response."""
    data = struct.pack("<d", v)
    r = srv.handle(struct.pack("<BHBI", 0x21, index, sub, 8))
    assert r is not None and r[0] == 0x60, r
    r = srv.handle(b"\x00" + data[:7])
    assert r is not None and r[0] == 0x20, r
    r = srv.handle(bytes([0x10 | (6 << 1) | 1]) + data[7:] + bytes(6))
    assert r is not None
    return r


def _seg_ok(r: bytes) -> bool:
    return r == b"\x30" + bytes(7)


def test_dictionary_aborts_name_the_requests_index_and_sub() -> None:
    """CiA 301: every abort frame carries the multiplexer (index, sub) of the refused request,
    here with sub-indices other than 0: write-only, read-only, wrong NMT state, length, range, a
    non-finite REAL32."""
    d = NodeDict(1)
    d.objs[0x2303] = od.Obj(0x2303, "test", od.RECORD, {0: od.Entry("n", od.UNSIGNED8, "ro", 2),
                                                         1: od.Entry("wo", od.UNSIGNED8, "wo"),
                                                         2: od.Entry("flag", od.BOOLEAN, "rw")})
    d.values.update({(0x2303, 0): 2, (0x2303, 1): 0, (0x2303, 2): 0})
    srv = SdoServer(d)
    assert srv.handle(b"\x40\x03\x23\x01" + bytes(4)) == abort_frame(0x2303, 1, ABORT_WRITE_ONLY)
    assert _write(srv, 0x1018, 1, 5) == abort_frame(0x1018, 1, ABORT_READ_ONLY)
    assert _write(srv, 0x1800, 2, 2, 2) == abort_frame(0x1800, 2, ABORT_LENGTH_HIGH)  # 2 bytes to a U8
    assert _write(srv, 0x1400, 5, 2, 1) == abort_frame(0x1400, 5, ABORT_LENGTH_LOW)  # 1 byte to a U16
    assert _write(srv, 0x2000, 1, 300000) == abort_frame(0x2000, 1, ABORT_HIGH)
    assert _write(srv, 0x2000, 1, (-300000) & 0xFFFFFFFF) == abort_frame(0x2000, 1, ABORT_LOW)
    for bad in (math.nan, math.inf, -math.inf):
        assert _real(srv, od.PLANT_PARAMS, 1, bad) == abort_frame(od.PLANT_PARAMS, 1, ABORT_VALUE)
    d.nmt_state = lambda: HB_OPERATIONAL
    assert _write(srv, 0x1800, 1, 0x80000181) == abort_frame(0x1800, 1, ABORT_STATE)
    assert srv.stats["aborts"] == 10


def test_accepted_writes_store_the_value_of_their_type_and_tell_the_sub() -> None:
    """A BOOLEAN written as 1 reads back 1; a REAL32 keeps its fraction; every accepted write
    calls the on_write hooks with its own (index, sub)."""
    d = NodeDict(1)
    d.objs[0x2303] = od.Obj(0x2303, "test", od.RECORD, {0: od.Entry("n", od.UNSIGNED8, "ro", 1),
                                                         1: od.Entry("flag", od.BOOLEAN, "rw")})
    d.values.update({(0x2303, 0): 1, (0x2303, 1): 0})
    seen: list[tuple[int, int]] = []
    d.on_write.append(lambda index, sub: seen.append((index, sub)))
    srv = SdoServer(d)
    assert _ok(_write(srv, 0x2303, 1, 1, 1))
    assert d[(0x2303, 1)] == 1 and d.read(0x2303, 1) == b"\x01"
    assert _seg_ok(_real(srv, od.PLANT_PARAMS, 1, 2.5e-3))
    assert d[(od.PLANT_PARAMS, 1)] == 2.5e-3
    assert _ok(_write(srv, 0x1800, 2, 7, 1))
    assert seen == [(0x2303, 1), (od.PLANT_PARAMS, 1), (0x1800, 2)]




def test_friction_pair_keeps_running_friction_not_above_static() -> None:
    """0x2300 sub 4 (T_S) and sub 5 (T_R): T_R <= T_S at every write (equal is allowed); T_S below
    T_R is refused as too low, T_R above T_S as too high, each at its own sub; nothing changes."""
    d = NodeDict(1)
    srv = SdoServer(d)
    P = od.PLANT_PARAMS
    ts0, tr0 = float(d[(P, 4)]), float(d[(P, 5)])
    assert tr0 < ts0
    assert _real(srv, P, 5, ts0 + 0.125) == abort_frame(P, 5, ABORT_HIGH)
    assert _real(srv, P, 4, tr0 - 0.125) == abort_frame(P, 4, ABORT_LOW)
    assert (d[(P, 4)], d[(P, 5)]) == (ts0, tr0)
    assert _seg_ok(_real(srv, P, 5, ts0))  # T_R == T_S
    assert d[(P, 5)] == ts0
    assert _seg_ok(_real(srv, P, 4, ts0))  # T_S == T_R
    assert _seg_ok(_real(srv, P, 4, 1.0))  # T_S up
    assert _seg_ok(_real(srv, P, 5, 0.5))  # T_R up, below T_S
    assert _real(srv, P, 4, 0.25) == abort_frame(P, 4, ABORT_LOW)  # below the new T_R
    assert (d[(P, 4)], d[(P, 5)]) == (1.0, 0.5)
    # 1 is refused for 0x1019 only (reserved), not as a value of other objects
    assert _ok(_write(srv, 0x1800, 2, 1, 1)) and _ok(_write(srv, 0x6071, 0, 1, 2))
    assert d[(0x1800, 2)] == 1 and d[(0x6071, 0)] == 1


def test_expedited_download_without_size_takes_the_objects_size() -> None:
    """CiA 301 expedited download with e = 1, s = 0 (0x22): the size is not indicated; the server
    takes as many bytes as the object has (1, 2 or 4), as CANopenNode does, and ignores the rest."""
    d = NodeDict(1)
    srv = SdoServer(d)

    def w(index: int, sub: int, data: bytes) -> bytes | None:
        return srv.handle(struct.pack("<BHB", 0x22, index, sub) + data)

    assert w(0x1017, 0, b"\x2c\x01\xee\xff") == b"\x60\x17\x10\x00" + bytes(4)  # UNSIGNED16
    assert d[(0x1017, 0)] == 300
    assert w(0x1800, 2, b"\x05\xee\xff\xdd") == b"\x60\x00\x18\x02" + bytes(4)  # UNSIGNED8
    assert d[(0x1800, 2)] == 5
    assert w(0x2000, 1, struct.pack("<i", -150000)) == b"\x60\x00\x20\x01" + bytes(4)  # INTEGER32
    assert d[(0x2000, 1)] == -150000
    assert w(0x6071, 0, struct.pack("<h", -7) + b"\x99\x99") is not None and d[(0x6071, 0)] == -7
    assert w(0x1234, 0, bytes(4)) == abort_frame(0x1234, 0, ABORT_NO_OBJECT)


def test_transfer_aborts_at_a_sub_index_name_it() -> None:
    """A toggle error of an upload or download and a length mismatch name the transfer's own
    index and sub-index (here sub 1); a download started during a segmented upload ends it."""
    d = NodeDict(1)
    d.objs[0x2304] = od.Obj(0x2304, "test", od.RECORD, {0: od.Entry("n", od.UNSIGNED8, "ro", 1),
                                                         1: od.Entry("s", od.VISIBLE_STRING, "rw")})
    d.values.update({(0x2304, 0): 1, (0x2304, 1): "abcdefghij"})
    srv = SdoServer(d)
    assert srv.handle(b"\x40\x04\x23\x01" + bytes(4)) == b"\x41\x04\x23\x01\x0a" + bytes(3)
    assert srv.handle(b"\x70" + bytes(7)) == abort_frame(0x2304, 1, ABORT_TOGGLE)
    assert srv.handle(struct.pack("<BHBI", 0x21, 0x2304, 1, 8)) == b"\x60\x04\x23\x01" + bytes(4)
    assert srv.handle(b"\x10" + b"abcdefg") == abort_frame(0x2304, 1, ABORT_TOGGLE)
    assert srv.handle(struct.pack("<BHBI", 0x21, 0x2304, 1, 3)) is not None
    assert srv.handle(b"\x03" + b"abcd" + bytes(3)) == abort_frame(0x2304, 1, ABORT_LENGTH)  # 4 of 3
    assert d[(0x2304, 1)] == "abcdefghij"
    # a segmented upload runs; an expedited download in between ends it
    assert srv.handle(b"\x40\x04\x23\x01" + bytes(4))[0] == 0x41
    assert srv.handle(b"\x2f\x00\x18\x02\x07" + bytes(3)) == b"\x60\x00\x18\x02" + bytes(4)
    assert srv.handle(b"\x60" + bytes(7)) == abort_frame(0, 0, ABORT_COMMAND)
    assert srv.handle(b"\x40\x04\x23\x01" + bytes(4))[0] == 0x41
    assert srv.handle(struct.pack("<BHBI", 0x21, 0x2304, 1, 2))[0] == 0x60  # a segmented one too
    assert srv.handle(b"\x60" + bytes(7)) == abort_frame(0, 0, ABORT_COMMAND)


def test_can_error_states_give_the_cia301_emcys() -> None:
    """docs/bus.md "Error states", in the test's thread: error passive -> EMCY 0x8120 with 0x1001
    bits 0 and 4 and the code in 0x1003 (once per passive period); error active again -> bit 4
    cleared and, nothing else left, EMCY 0x0000 with register 0; a warning is counted only; an
    error frame whose data[0] names a node concerns that drive only; bus-off sets bit 4 and sends
    nothing (and no passive EMCY while off); the restart gives 0x8140 then the reset EMCY; another
    error bit still set keeps the register and sends no reset; an invalid EMCY COB-ID sends nothing."""
    from plant_py.canopen.errstate import (
        CAN_ERR_BUSOFF,
        CAN_ERR_CRTL,
        CAN_ERR_RESTARTED,
        CRTL_ACTIVE,
        CRTL_RX_PASSIVE,
        CRTL_RX_WARNING,
        CRTL_TX_PASSIVE,
        CRTL_TX_WARNING,
        CanErrorState,
    )

    dicts = [NodeDict(1), NodeDict(2)]
    sent: list[tuple[int, bytes]] = []
    es = CanErrorState(dicts, lambda cid, data: sent.append((cid, bytes(data))))

    def frame(can_id: int, ctrl: int = 0, owner: int = 0) -> list[tuple[int, int, int]]:
        sent.clear()
        es.on_error_frame(can_id, bytes([owner, ctrl]) + bytes(6))
        return [(cid, *struct.unpack("<HBIx", data)[:2]) for cid, data in sent]

    emcy = [(0x81, 0x8120, 0x11), (0x82, 0x8120, 0x11)]
    assert frame(CAN_ERR_CRTL, CRTL_TX_PASSIVE) == emcy
    assert [d[(0x1001, 0)] for d in dicts] == [0x11, 0x11]
    assert [(d[(0x1003, 0)], d[(0x1003, 1)]) for d in dicts] == [(1, 0x8120)] * 2
    assert frame(CAN_ERR_CRTL, CRTL_RX_PASSIVE) == []  # still passive: once
    assert frame(CAN_ERR_CRTL, CRTL_TX_WARNING) == [] and frame(CAN_ERR_CRTL, CRTL_RX_WARNING) == []
    assert es.stats["warnings"] == 4  # two frames, each concerning both drives
    assert frame(CAN_ERR_CRTL, CRTL_ACTIVE) == [(0x81, 0, 0), (0x82, 0, 0)]
    assert [d[(0x1001, 0)] for d in dicts] == [0, 0] and es.passive == [False, False]
    assert frame(CAN_ERR_CRTL, CRTL_ACTIVE) == []  # active already
    assert frame(CAN_ERR_CRTL, CRTL_RX_PASSIVE, owner=2) == [(0x82, 0x8120, 0x11)]
    assert es.passive == [False, True]
    assert frame(CAN_ERR_BUSOFF, owner=1) == [] and es.busoff == [True, False]
    assert dicts[0][(0x1001, 0)] == 0x11
    assert frame(CAN_ERR_BUSOFF, owner=1) == [] and es.stats["busoffs"] == 1
    assert frame(CAN_ERR_CRTL, CRTL_TX_PASSIVE, owner=1) == []  # off: no passive EMCY
    assert frame(CAN_ERR_RESTARTED, owner=1) == [(0x81, 0x8140, 0x11), (0x81, 0, 0)]
    assert dicts[0][(0x1001, 0)] == 0 and es.busoff == [False, False] and es.passive == [False, True]
    assert [dicts[0][(0x1003, s)] for s in (0, 1, 2)] == [2, 0x8140, 0x8120]
    assert frame(CAN_ERR_RESTARTED, owner=1) == []  # not off: nothing to recover from
    dicts[1].set_local(0x1001, 0, 0x11 | 0x20)  # a device profile error besides
    assert frame(CAN_ERR_CRTL, CRTL_ACTIVE, owner=2) == []
    assert dicts[1][(0x1001, 0)] == 0x21
    dicts[0].set_local(0x1014, 0, 0x80000081)
    assert frame(CAN_ERR_CRTL, CRTL_TX_PASSIVE, owner=1) == [] and es.passive[0]
    assert dicts[0][(0x1001, 0)] == 0x11 and dicts[0][(0x1003, 1)] == 0x8120
    assert es.stats == {"error_frames": 14, "warnings": 4, "passives": 4, "busoffs": 1, "restarts": 1,
                        "emcy_sent": 7}
    for _ in range(9):  # the history keeps the newest 8
        es.passive[0] = False
        frame(CAN_ERR_CRTL, CRTL_TX_PASSIVE, owner=1)
    assert dicts[0][(0x1003, 0)] == 8 and [dicts[0][(0x1003, s)] for s in range(1, 9)] == [0x8120] * 8


def test_plant_object_writes_stage_the_changes_they_mean() -> None:
    """docs/plant.md "Live loads": an accepted write of 0x2300 stages its ChannelParams change for
    the channel; T_S or T_R stage both (T_R <= T_S holds at each step), scaled by the friction change
    (sub 7, per mille; 1000 leaves them as written); the apply-at time (sub 8) alone stages nothing."""
    from plant_py.canopen.slave import CanopenSlave

    staged: list[tuple[int, dict[str, float], float]] = []
    sl = CanopenSlave((1, 2), Plant([ChannelParams()] * 2), lambda i: HB_PREOP, lambda cid, data: None,
                      stage=lambda i, ch, t: staged.append((i, dict(ch), t)))
    P = od.PLANT_PARAMS
    srv = sl.servers[1]
    assert _seg_ok(_real(srv, P, 8, 2.5))  # apply at t = 2.5 s: nothing yet
    assert staged == []
    assert _seg_ok(_real(srv, P, 1, 5e-3))
    assert staged == [(1, {"J_kgm2": 5e-3}, 2.5)]
    ts, tr = float(sl.dicts[1][(P, 4)]), float(sl.dicts[1][(P, 5)])
    assert _seg_ok(_real(srv, P, 5, tr / 2))
    assert staged[-1] == (1, {"Ts_Nm": ts, "Tr_Nm": tr / 2}, 2.5)
    assert _ok(_write(srv, P, 7, 500, 2))  # friction at half
    assert staged[-1] == (1, {"Ts_Nm": ts * 0.5, "Tr_Nm": tr / 2 * 0.5}, 2.5)
    assert _seg_ok(_real(srv, P, 4, 0.3))
    assert staged[-1] == (1, {"Ts_Nm": 0.3 * 0.5, "Tr_Nm": tr / 2 * 0.5}, 2.5)
    assert _seg_ok(_real(srv, P, 6, -0.75))
    assert staged[-1] == (1, {"load_Nm": -0.75}, 2.5)
    assert _ok(_write(srv, P, 7, 1000, 2))
    assert staged[-1] == (1, {"Ts_Nm": 0.3, "Tr_Nm": tr / 2}, 2.5)
    assert all(i == 1 for i, _, _ in staged) and len(staged) == 6
    sl.reset(1, node=True)  # the objects describe the plant again
    assert float(sl.dicts[1][(P, 1)]) == ChannelParams().J_kgm2 and int(sl.dicts[1][(P, 7)]) == 1000


def test_can_error_frames_short_or_of_other_classes_and_repeated_bus_off() -> None:
    """An error frame shorter than 2 bytes carries no controller status (nothing read past its
    end); data[1] is the controller status only for the CAN_ERR_CRTL class; every bus-off and
    restart counts; the EMCY is code, register and 5 zero bytes (CiA 301)."""
    from plant_py.canopen.errstate import (
        CAN_ERR_BUSOFF,
        CAN_ERR_CRTL,
        CAN_ERR_RESTARTED,
        CRTL_TX_PASSIVE,
        CanErrorState,
    )

    dicts = [NodeDict(1)]
    sent: list[tuple[int, bytes]] = []
    es = CanErrorState(dicts, lambda cid, data: sent.append((cid, bytes(data))))
    for data in (b"", b"\x01", b"\x00"):
        es.on_error_frame(CAN_ERR_CRTL, data)
    assert sent == [] and es.passive == [False]
    es.on_error_frame(CAN_ERR_CRTL, bytes([0, CRTL_TX_PASSIVE]))  # 2 bytes: the status is there
    assert sent == [(0x81, b"\x20\x81\x11" + bytes(5))]
    sent.clear()
    es.passive[0] = False
    es.on_error_frame(0x008, bytes([0, CRTL_TX_PASSIVE]) + bytes(6))  # CAN_ERR_PROT: no CRTL status
    assert sent == [] and es.passive == [False]
    for _ in range(2):
        es.on_error_frame(CAN_ERR_BUSOFF, b"")
        es.on_error_frame(CAN_ERR_RESTARTED, b"")
    assert es.stats["busoffs"] == 2 and es.stats["restarts"] == 2
    assert sent[-2:] == [(0x81, b"\x40\x81\x11" + bytes(5)), (0x81, bytes(8))]


def test_raising_a_pdo_count_over_an_unmapped_slot_aborts_at_sub_0() -> None:
    """CiA 301: writing a mapping count checks every entry it takes in; a slot never mapped (0)
    is no mappable object: 0x06040041 at the count's own index and sub 0, nothing changed."""
    d = NodeDict(1)
    srv = SdoServer(d)
    assert _ok(_write(srv, 0x1800, 1, 0x80000181))
    n = int(d[(0x1A00, 0)])
    assert _ok(_write(srv, 0x1A00, 0, 0, 1))
    assert int(d[(0x1A00, n + 1)]) == 0
    assert _write(srv, 0x1A00, 0, n + 1, 1) == abort_frame(0x1A00, 0, ABORT_NOT_MAPPABLE)
    assert d[(0x1A00, 0)] == 0
    assert _ok(_write(srv, 0x1A00, 0, n, 1))


def test_error_history_is_cleared_by_writing_0_only() -> None:
    """CiA 301 0x1003: writing 0 to sub 0 clears the whole history (subs 1..8); any other value is
    refused with 0x06090030; the standard error fields themselves are read-only."""
    d = NodeDict(1)
    for s in range(1, 9):
        d.set_local(0x1003, s, 0x8100 + s)
    d.set_local(0x1003, 0, 8)
    srv = SdoServer(d)
    for v in (1, 8):
        assert _write(srv, 0x1003, 0, v, 1) == abort_frame(0x1003, 0, ABORT_VALUE)
    assert [d[(0x1003, s)] for s in range(9)] == [8] + [0x8100 + s for s in range(1, 9)]
    assert _write(srv, 0x1003, 1, 0) == abort_frame(0x1003, 1, ABORT_READ_ONLY)
    assert _ok(_write(srv, 0x1003, 0, 0, 1))
    assert [d[(0x1003, s)] for s in range(9)] == [0] * 9
    assert [d.read(0x1003, s) for s in (1, 8)] == [bytes(4)] * 2


def test_sdo_server_frames_outside_a_transfer_and_client_aborts() -> None:
    """A frame shorter than 8 bytes is aborted at 0:0; a client abort ends the transfer (its next
    segment is a command error); an unknown command specifier (block transfer) is aborted with
    the request's own index and sub; no-object and no-sub aborts name the request's sub."""
    d = NodeDict(1)
    _string_object(d, "abcdefghij")
    srv = SdoServer(d)
    assert srv.handle(b"\x40\x00") == abort_frame(0, 0, ABORT_COMMAND)
    assert srv.handle(b"\x40\x01\x23\x00" + bytes(4))[0] == 0x41
    assert srv.handle(b"\x80\x01\x23\x00" + bytes(4)) is None  # client abort
    assert srv.handle(b"\x60" + bytes(7)) == abort_frame(0, 0, ABORT_COMMAND)
    assert srv.handle(struct.pack("<BHBI", 0x21, 0x2301, 0, 9))[0] == 0x60
    assert srv.handle(b"\x80\x01\x23\x00" + bytes(4)) is None
    assert srv.handle(b"\x00" + b"abcdefg") == abort_frame(0, 0, ABORT_COMMAND)
    # block download and block upload
    assert srv.handle(b"\xc0\x18\x10\x02" + bytes(4)) == abort_frame(0x1018, 2, ABORT_COMMAND)
    assert srv.handle(b"\xa0\x18\x10\x03" + bytes(4)) == abort_frame(0x1018, 3, ABORT_COMMAND)
    assert srv.handle(b"\x40\x34\x12\x05" + bytes(4)) == abort_frame(0x1234, 5, ABORT_NO_OBJECT)
    assert srv.handle(b"\x40\x18\x10\x09" + bytes(4)) == abort_frame(0x1018, 9, ABORT_NO_SUB)
    assert _write(srv, 0x1018, 9, 1) == abort_frame(0x1018, 9, ABORT_NO_SUB)


def test_drive_counts_each_transition() -> None:
    dr = _drive_in(cia402.ENABLED)  # power-up, 2, 3, 4
    assert dr.transitions == 4
    dr.controlword(0x0F)  # no change: not counted
    assert dr.transitions == 4


def test_slave_defaults_and_plant_objects_at_start_and_after_reset() -> None:
    """The node's heartbeat period is its configured one (1000 ms unless given) on every node;
    CAN error EMCYs go out through the node's send; 0x2300 describes each channel's plant at start
    and again after an NMT reset node (friction change 1000, apply-at 0), in the cia402 profile
    with sub 3 the voltage mode's f even while a torque mode is in the plant."""
    from plant_py.canopen.errstate import CAN_ERR_CRTL, CRTL_TX_PASSIVE
    from plant_py.canopen.slave import CanopenSlave

    sl, sent = _bare_slave()
    assert [sl.heartbeat_ms(i) for i in (0, 1)] == [1000, 1000]  # type: ignore[attr-defined]
    sl.can_errors.on_error_frame(CAN_ERR_CRTL, bytes([5, CRTL_TX_PASSIVE]))  # type: ignore[attr-defined]
    assert [cid for cid, _ in sent] == [0x85]
    P = od.PLANT_PARAMS
    params = [ChannelParams(), ChannelParams(J_kgm2=6e-3, ks_Nm_rad=0.5, f_Nms_rad=0.03, Ts_Nm=0.4,
                                             Tr_Nm=0.3, load_Nm=0.1)]
    sl = CanopenSlave((1, 2), Plant(params), lambda i: HB_PREOP, lambda cid, data: None, heartbeat_ms=700)
    assert [sl.heartbeat_ms(i) for i in (0, 1)] == [700, 700]

    def plant_objs(i: int) -> list[float]:
        return [float(sl.dicts[i][(P, s)]) for s in range(1, 9)]

    want = [6e-3, 0.5, 0.03, 0.4, 0.3, 0.1, 1000.0, 0.0]
    assert plant_objs(1) == want
    assert _seg_ok(_real(sl.servers[1], P, 8, 2.5)) and _ok(_write(sl.servers[1], P, 7, 500, 2))
    proc = sl.enable_cia402()
    sl.dicts[1].set_local(0x6060, 0, od.MODE_CST)
    proc.motor_input(1, sl.dicts[1])  # the torque mode's kD share goes into the plant
    assert sl.plant.params[1].f_Nms_rad != 0.03
    sl.reset(1, node=False)  # reset communication: the plant's objects are refreshed too
    assert plant_objs(1) == want
    assert _seg_ok(_real(sl.servers[1], P, 8, 2.5)) and _ok(_write(sl.servers[1], P, 7, 500, 2))
    sl.reset(1, node=True)
    assert plant_objs(1) == want and plant_objs(0)[:3] == [ChannelParams().J_kgm2, ChannelParams().ks_Nm_rad,
                                                           ChannelParams().f_Nms_rad]


def test_a_fresh_server_answers_segments_with_a_command_error() -> None:
    """Before any transfer an upload or download segment is aborted 0x05040001 at 0:0."""
    d = NodeDict(1)
    assert SdoServer(d).handle(b"\x60" + bytes(7)) == abort_frame(0, 0, ABORT_COMMAND)
    assert SdoServer(d).handle(b"\x00" + bytes(7)) == abort_frame(0, 0, ABORT_COMMAND)
