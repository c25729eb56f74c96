"""The emulator's cia402 profile: PDOs by mapping, the CiA 402 drive on the motor, torque mode,
the drive's own protection (plant_py/canopen/drive.py, plant_py/protection.py)."""

from __future__ import annotations

import struct
import uuid
from collections.abc import Iterator

import can
import pytest

from plant_py import ChannelParams, Plant
from plant_py.canopen.cia402 import ENABLED, FAULT, SWITCH_ON_DISABLED, state_of
from plant_py.canopen.drive import torque_mode_f
from plant_py.node import PlantNode
from plant_py.protection import EC_END_STOP, EC_HEARTBEAT, EC_OVERSPEED, EC_RPDO_TIMEOUT, Protection
from protocol import NMT_START, od, protocol

P = protocol()


class Clock:
    t = 100.0

    def __call__(self) -> float:
        return self.t


class Master:
    """A minimal test master: raw SDO expedited writes, NMT, SYNC, frames out, replies in."""

    def __init__(self, bus: can.BusABC, node: PlantNode) -> None:
        self.bus, self.node = bus, node

    def send(self, cid: int, data: bytes) -> list[can.Message]:
        self.bus.send(can.Message(arbitration_id=cid, data=data, is_extended_id=False))
        self.node.poll(0.0)
        out = []
        while (m := self.bus.recv(0.0)) is not None:
            out.append(m)
        return out

    def sdo_write(self, nd: int, index: int, sub: int, fmt: str, value: int) -> None:
        raw = struct.pack("<" + fmt, value)
        cmd = 0x23 | ((4 - len(raw)) << 2)
        r = [m for m in self.send(0x600 + nd, struct.pack("<BHB", cmd, index, sub) + raw.ljust(4, b"\0"))
             if m.arbitration_id == 0x580 + nd]
        assert r and r[0].data[0] == 0x60, f"0x{index:04X}:{sub} refused: {bytes(r[0].data).hex()}"

    def enable(self, nd: int, mode: int = od.MODE_VOLTAGE) -> None:
        self.sdo_write(nd, 0x6060, 0, "b", mode)
        for cw in (0x06, 0x07, 0x0F):
            self.sdo_write(nd, 0x6040, 0, "H", cw)

    def voltage_rpdo(self, nd: int) -> None:
        """RPDO1 -> armature voltage target 0x2010 + the rig's counter and flags: today's 6 bytes."""
        self.sdo_write(nd, 0x1400, 1, "I", 0x80000200 + nd)
        self.sdo_write(nd, 0x1600, 0, "B", 0)
        self.sdo_write(nd, 0x1600, 1, "I", od.mapping(od.VOLTAGE_TARGET, 0, 32))
        self.sdo_write(nd, 0x1600, 0, "B", 3)
        self.sdo_write(nd, 0x1400, 1, "I", 0x200 + nd)


@pytest.fixture()
def pair() -> Iterator[tuple[can.BusABC, can.BusABC]]:
    ch = f"d402-{uuid.uuid4().hex}"
    a, b = can.Bus(interface="virtual", channel=ch), can.Bus(interface="virtual", channel=ch)
    yield a, b
    a.shutdown()
    b.shutdown()


def make(pair: tuple[can.BusABC, can.BusABC], profile: str, **kw: object) -> tuple[PlantNode, Master, Clock]:
    clock = Clock()
    params = kw.pop("params", [ChannelParams()] * 4)
    node = PlantNode(pair[0], Plant(params), clock=clock, profile=profile, **kw)  # type: ignore[arg-type]
    m = Master(pair[1], node)
    node.start()
    m.bus.recv(0.0)
    while m.bus.recv(0.0) is not None:
        pass
    return node, m, clock


def _volts(k: int) -> list[float]:
    return [3.0 + 0.01 * k, -2.0, 12.5 * (-1) ** k, 0.7]


def _run(node: PlantNode, m: Master, n: int) -> list[dict[int, bytes]]:
    cycles = []
    for k in range(1, n + 1):
        frames = m.send(P.sync.frame_id, bytes([k]))
        cycles.append({f.arbitration_id: bytes(f.data) for f in frames})
        for ch, v in enumerate(_volts(k), start=1):
            m.send(P.frame_id("command", ch), P.kinds["command"].pack(v, k, 0))
    return cycles


def test_voltage_mode_equals_the_rig_profile_frame_for_frame(pair: tuple) -> None:
    rig, m, _ = make(pair, "rig")
    m.send(P.nmt.frame_id, P.nmt.pack(NMT_START, 0))
    rig_frames = _run(rig, m, 120)
    assert all(P.step_done.frame_id in c for c in rig_frames)  # the rig profile's end-of-answer marker
    want = [{i: d for i, d in c.items() if i != P.step_done.frame_id} for c in rig_frames]  # cia402: none
    ch = f"d402-{uuid.uuid4().hex}"
    pair2 = (can.Bus(interface="virtual", channel=ch), can.Bus(interface="virtual", channel=ch))
    try:
        node, m2, _ = make(pair2, "cia402")
        for nd in (1, 2, 3, 4):
            m2.voltage_rpdo(nd)
            m2.enable(nd)
        m2.send(P.nmt.frame_id, P.nmt.pack(NMT_START, 0))
        got = _run(node, m2, 120)
    finally:
        for bus in pair2:
            bus.shutdown()
    assert got == want  # every TPDO byte, every cycle, with the same physics
    assert all(len(c) == 8 for c in want)  # Truth and Feedback of 4 nodes per cycle
    assert max(abs(P.kinds["truth"].fmt.unpack(c[0x281])[0]) for c in want) > 1  # the motors moved
    assert list(got[5]) == list(want[5])  # same order too: every TPDO2 (Truth) before any TPDO1
    assert node.get_stats()["cia402"]["rpdos"] == 4 * 120


def test_motor_is_driven_only_in_operation_enabled(pair: tuple) -> None:
    node, m, _ = make(pair, "cia402")
    m.voltage_rpdo(1)
    m.send(P.nmt.frame_id, P.nmt.pack(NMT_START, 0))
    for k in range(1, 6):
        m.send(P.sync.frame_id, bytes([k]))
        m.send(0x201, P.kinds["command"].pack(20.0, k, 0))
    assert node.plant.states[0].w_rad_s == 0.0 and node.applied_V[0] == 0.0
    assert state_of(node.co.drives[0].statusword) == SWITCH_ON_DISABLED


def test_torque_mode_is_the_plant_without_back_emf(pair: tuple) -> None:
    node, m, _ = make(pair, "cia402")
    m.enable(1, od.MODE_CST)
    m.sdo_write(1, 0x6071, 0, "h", 300)  # 30 % of 7 Nm = 2.1 Nm, through SDO
    m.send(P.nmt.frame_id, P.nmt.pack(NMT_START, 0))
    m.send(P.sync.frame_id, b"")  # SYNC without counter
    m.send(P.sync.frame_id, b"")
    p0 = ChannelParams()
    assert node.plant.params[0].f_Nms_rad == pytest.approx(p0.f_Nms_rad * 0.02 / 1.02)
    ref = Plant([ChannelParams(f_Nms_rad=torque_mode_f(p0.f_Nms_rad))])
    ref.step(0.02, [2.1 / p0.kt_ra_Nm_V])
    assert node.plant.states[0].w_rad_s == ref.states[0].w_rad_s > 0
    assert node.co.dicts[0][(0x6077, 0)] == 300


def _emcy(frames: list[can.Message], nd: int) -> list[tuple[int, int]]:
    return [struct.unpack_from("<HB", bytes(f.data)) for f in frames if f.arbitration_id == 0x80 + nd]


def test_command_timeout_faults_with_emcy_and_resets(pair: tuple) -> None:
    node, m, _ = make(pair, "cia402")
    m.voltage_rpdo(2)
    m.sdo_write(2, 0x1400, 5, "H", 100)  # RPDO deadline 100 ms
    m.enable(2)
    m.send(P.nmt.frame_id, P.nmt.pack(NMT_START, 0))
    emcy: list[tuple[int, int]] = []
    for k in range(1, 20):
        emcy += _emcy(m.send(P.sync.frame_id, bytes([k])), 2)
        if k <= 3:
            m.send(0x202, P.kinds["command"].pack(5.0, k, 0))
        if emcy:
            break
    # last RPDO in cycle 3 (t = 0.04 s): the deadline passes at SYNC 9 (t = 0.16 s > 0.14 s)
    assert emcy == [(EC_RPDO_TIMEOUT, 0x11)] and k == 9
    d = node.co.dicts[1]
    assert d[(0x1001, 0)] == 0x11 and d[(0x1003, 0)] == 1 and d[(0x1003, 1)] == EC_RPDO_TIMEOUT
    assert node.applied_V[1] == 0.0
    m.send(P.sync.frame_id, bytes([10]))
    assert state_of(node.co.drives[1].statusword) == FAULT
    m.sdo_write(2, 0x6040, 0, "H", 0x80)  # fault reset
    assert _emcy(m.send(P.sync.frame_id, bytes([11])), 2) == [(0, 0)] and d[(0x1001, 0)] == 0


def test_master_heartbeat_loss_faults_even_without_sync(pair: tuple) -> None:
    node, m, clock = make(pair, "cia402")
    m.sdo_write(1, 0x1016, 1, "I", (0x7F << 16) | 150)
    m.enable(1)
    m.send(P.nmt.frame_id, P.nmt.pack(NMT_START, 0))
    m.send(0x77F, b"\x05")
    clock.t += 0.1
    assert _emcy(m.send(0x77F, b"\x05"), 1) == []
    clock.t += 0.2
    assert _emcy(m.send(0x7F0, b""), 1) == [(EC_HEARTBEAT, 0x11)]  # any poll sees the deadline
    assert node.co.drives[0].state != ENABLED


def test_master_heartbeat_loss_faults_every_drive_that_watches_it(pair: tuple) -> None:
    """One master, four drives watching it: each faults (the loss is not consumed by the first)."""
    node, m, clock = make(pair, "cia402")
    for nd in (1, 2, 3, 4):
        m.sdo_write(nd, 0x1016, 1, "I", (0x7F << 16) | 150)
        m.enable(nd)
    m.send(P.nmt.frame_id, P.nmt.pack(NMT_START, 0))
    m.send(0x77F, b"\x05")
    clock.t += 0.3
    out = m.send(0x7F0, b"")
    assert [_emcy(out, nd) for nd in (1, 2, 3, 4)] == [[(EC_HEARTBEAT, 0x11)]] * 4
    assert all(d.state != ENABLED for d in node.co.drives)


def test_end_stop_and_overspeed_are_faults(pair: tuple) -> None:
    p = ChannelParams()
    node, m, _ = make(pair, "cia402", params=[p] * 4)
    node.plant.set_state(0, p.stop_rad, 0.0)
    m.enable(1)
    m.voltage_rpdo(2)
    m.sdo_write(2, 0x6080, 0, "I", 10)  # over-speed at 10 rpm = 1.05 rad/s
    m.enable(2)
    m.send(P.nmt.frame_id, P.nmt.pack(NMT_START, 0))
    codes: dict[int, list[int]] = {1: [], 2: []}
    for k in range(1, 30):
        frames = m.send(P.sync.frame_id, bytes([k]))
        for nd in (1, 2):
            codes[nd] += [c for c, _ in _emcy(frames, nd)]
        m.send(0x202, P.kinds["command"].pack(24.0, k, 0))
    assert codes == {1: [EC_END_STOP], 2: [EC_OVERSPEED]}
    assert node.co.dicts[0][(0x1001, 0)] == 0x21


def test_overspeed_faults_in_either_direction(pair: tuple) -> None:
    """0x6080 max motor speed bounds |w| (CiA 402: a speed limit of both directions): driven
    backwards past it the drive faults with EMCY 0x8400 and removes torque, as forwards."""
    node, m, _ = make(pair, "cia402")
    for nd in (2, 3):
        m.voltage_rpdo(nd)
        m.sdo_write(nd, 0x6080, 0, "I", 10)  # 10 rpm = 1.05 rad/s
        m.enable(nd)
    m.send(P.nmt.frame_id, P.nmt.pack(NMT_START, 0))
    codes: dict[int, list[int]] = {2: [], 3: []}
    for k in range(1, 30):
        frames = m.send(P.sync.frame_id, bytes([k]))
        for nd in codes:
            codes[nd] += [c for c, _ in _emcy(frames, nd)]
        m.send(0x202, P.kinds["command"].pack(-24.0, k, 0))
        m.send(0x203, P.kinds["command"].pack(24.0, k, 0))
    assert codes == {2: [EC_OVERSPEED], 3: [EC_OVERSPEED]}
    assert [node.co.drives[i].state for i in (1, 2)] == [FAULT, FAULT]
    assert node.plant.states[1].theta_rad < 0 < node.plant.states[2].theta_rad  # driven both ways


def test_protection_overspeed_is_on_the_magnitude() -> None:
    pr = Protection(1)
    pr.overspeed_rad_s[0] = 1.0
    assert pr.check_sync(0, 0.0, 0.99, 0) is None and pr.check_sync(0, 0.0, -0.99, 0) is None
    assert pr.check_sync(0, 0.0, 1.0, 0) is None and pr.check_sync(0, 0.0, -1.0, 0) is None  # above only
    assert pr.check_sync(0, 0.0, 1.01, 0) == EC_OVERSPEED
    assert pr.check_sync(0, 0.0, -1.01, 0) == EC_OVERSPEED


def test_bad_rpdos_are_counted_not_applied(pair: tuple) -> None:
    node, m, _ = make(pair, "cia402")
    m.voltage_rpdo(1)
    m.enable(1)
    m.send(P.nmt.frame_id, P.nmt.pack(NMT_START, 0))
    m.send(0x201, b"\x01\x02")  # shorter than its mapping
    m.send(0x201, struct.pack("<iBB", 300000, 1, 0))  # 300 V: outside 0x2010's limits
    m.send(0x201, struct.pack("<iBB", 1500, 1, 0) + b"\xff")  # longer: accepted
    s = node.get_stats()["cia402"]
    assert s["rpdos_rejected"] == 2 and s["rpdos"] == 1 and node.co.dicts[0][(0x2010, 0)] == 1500
    assert s["rpdos_not_operational"] == 0


def test_rpdos_outside_operational_and_emcy_frames_are_counted(pair: tuple) -> None:
    """CiA 301: a PDO is processed only in NMT operational (the others are counted, not applied);
    an EMCY is 8 bytes: error code (LE), error register, 5 manufacturer bytes (0 here)."""
    node, m, clock = make(pair, "cia402")
    m.voltage_rpdo(1)
    for _ in range(3):
        m.send(0x201, struct.pack("<iBB", 1500, 1, 0))  # pre-operational
    s = node.get_stats()["cia402"]
    assert (s["rpdos_not_operational"], s["rpdos"]) == (3, 0) and node.co.dicts[0][(0x2010, 0)] == 0
    m.sdo_write(1, 0x1016, 1, "I", (0x7F << 16) | 150)
    m.enable(1)
    m.send(P.nmt.frame_id, P.nmt.pack(NMT_START, 0))
    m.send(0x77F, b"\x05")
    clock.t += 0.3
    out = [bytes(f.data) for f in m.send(0x7F0, b"") if f.arbitration_id == 0x81]
    assert out == [struct.pack("<HB", EC_HEARTBEAT, 0x11) + bytes(5)]
    assert node.get_stats()["cia402"]["emcy"] == 1


@pytest.mark.parametrize("option, state", [(0, ENABLED), (1, FAULT), (2, SWITCH_ON_DISABLED),
                                           (3, "QUICK STOP ACTIVE")])
def test_lost_master_reaction_follows_0x6007(pair: tuple, option: int, state: str) -> None:
    """CiA 402 0x6007 abort connection option code (docs/real-drives.md): 0 no action, 1 fault,
    2 disable voltage, 3 quick stop; each but 0 reports the loss (EMCY 0x8130, error register
    generic + communication, error history)."""
    node, m, clock = make(pair, "cia402")
    m.sdo_write(1, 0x6007, 0, "h", option)
    m.sdo_write(1, 0x1016, 1, "I", (0x7F << 16) | 150)
    m.enable(1)
    m.send(P.nmt.frame_id, P.nmt.pack(NMT_START, 0))
    m.send(0x77F, b"\x05")
    clock.t += 0.3
    emcy = _emcy(m.send(0x7F0, b""), 1)
    m.send(P.sync.frame_id, bytes([1]))  # a fault reaction completes at the next cycle
    d = node.co.dicts[0]
    assert node.co.drives[0].state == state
    if option == 0:
        assert emcy == [] and d[(0x1001, 0)] == 0 and d[(0x1003, 0)] == 0
    else:
        assert emcy == [(EC_HEARTBEAT, 0x11)] and d[(0x1001, 0)] == 0x11
        assert (d[(0x1003, 0)], d[(0x1003, 1)]) == (1, EC_HEARTBEAT)
        assert node.co.process.faults == {hex(EC_HEARTBEAT): 1}


def test_error_history_keeps_the_newest_eight_newest_first(pair: tuple) -> None:
    """CiA 301 0x1003: sub 1 is the newest error, sub 0 the count (at most 8 here, the subs the
    object has); older ones shift down and the 9th oldest falls off."""
    node, m, _ = make(pair, "cia402")
    proc = node.co.process
    assert proc is not None
    dr, d = node.co.drives[2], node.co.dicts[2]
    codes = [0x8400 + k for k in range(10)]  # device faults: the 0x605E reaction, FAULT
    for code in codes:
        proc.fault(2, code)
        dr.tick()
        dr.controlword(0x00)
        dr.controlword(0x80)  # fault reset
    assert d[(0x1003, 0)] == 8
    assert [d[(0x1003, s)] for s in range(1, 9)] == codes[::-1][:8]
    assert proc.faults == {hex(c): 1 for c in codes}
    assert d[(0x1001, 0)] == 0x21  # generic + device profile
    proc.fault(2, 0x8401)  # again: counted per code
    assert proc.faults[hex(0x8401)] == 2 and d[(0x1003, 1)] == 0x8401


def test_protection_heartbeat_consumer() -> None:
    """The master-heartbeat deadline of 0x1016 (CiA 301 consumer): off unless both the node and
    the time are set; armed by the first heartbeat; a fault once the last one is *older* than the
    time (not at exactly the time); once per loss, re-armed only by that node's next heartbeat."""
    pr = Protection(2)
    pr.hb_node = [0x7F, 0x7E]
    pr.hb_timeout_s = [0.25, 0.25]
    assert pr.check_wall(0, 1000.0) is None  # never heard: not armed
    pr.heartbeat_seen(0x7F, 100.0)
    pr.heartbeat_seen(0x7E, 100.0)
    assert pr.check_wall(0, 100.25) is None  # exactly the consumer time: not older
    assert pr.check_wall(0, 100.375) == EC_HEARTBEAT
    assert pr.check_wall(0, 100.5) is None  # reported once
    assert pr.check_wall(1, 100.5) == EC_HEARTBEAT  # the other drive has its own report
    pr.heartbeat_seen(0x7F, 101.0)  # re-arms drive 0 only
    assert pr.check_wall(0, 101.5) == EC_HEARTBEAT
    assert pr.check_wall(1, 101.5) is None
    off = Protection(2)
    off.hb_node = [0x7F, 0]
    off.hb_timeout_s = [0.0, 0.25]
    off.heartbeat_seen(0x7F, 100.0)
    off.heartbeat_seen(0, 100.0)
    assert off.check_wall(0, 200.0) is None and off.check_wall(1, 200.0) is None


def _slave(sent: list[tuple[int, bytes]], nodes: tuple[int, ...] = (1,), hb: list[float] | None = None):  # type: ignore[no-untyped-def]
    from plant_py import ChannelParams, Plant
    from plant_py.canopen.slave import CanopenSlave
    from protocol import HB_OPERATIONAL

    return CanopenSlave(nodes, Plant([ChannelParams()] * len(nodes)), lambda i: HB_OPERATIONAL,
                        lambda cid, data: sent.append((cid, bytes(data))),
                        (hb.append if hb is not None else (lambda s: None)), heartbeat_ms=700)


def test_tpdo_transmission_types_on_sync() -> None:
    """CiA 301 0x1800+n sub 2: 1..240 every n-th SYNC, 0 (acyclic synchronous) on SYNC, 241..255
    (reserved, event-driven) never on SYNC; within a SYNC the higher TPDO first (the rig's Truth
    before Feedback rule)."""
    sent: list[tuple[int, bytes]] = []
    sl = _slave(sent)
    proc = sl.enable_cia402()
    d = sl.dicts[0]

    def run(tts: tuple[int, int], syncs: range) -> list[list[int]]:
        d.set_local(0x1800, 2, tts[0])
        d.set_local(0x1801, 2, tts[1])
        proc.reconfigure(0)
        out = []
        for k in syncs:
            sent.clear()
            proc.on_sync(k, [0.0])
            out.append([cid for cid, _ in sent if cid in ids])
        return out

    ids = sorted(p.cob_id for p in proc.tpdos[0])
    assert len(ids) == 2
    t1, t2 = ids
    got = run((3, 240), range(1, 481))
    assert [k for k, s in enumerate(got, 1) if t1 in s] == list(range(3, 481, 3))
    assert [k for k, s in enumerate(got, 1) if t2 in s] == [240, 480]
    assert got[239] == [t2, t1]  # higher first
    assert run((1, 0), range(1, 4)) == [[t2, t1]] * 3
    assert run((254, 241), range(1, 4)) == [[]] * 3


def test_reset_communication_restores_the_heartbeat_period() -> None:
    """CiA 301: reset communication brings 0x1000-0x1FFF back to their defaults; the producer's
    period (0x1017) is the node's configured one again, and the heartbeat timer follows it."""
    sent: list[tuple[int, bytes]] = []
    hb: list[float] = []
    sl = _slave(sent, (1, 2), hb)
    sl.on_sdo(0, bytes([0x2B, 0x17, 0x10, 0, 0x2C, 0x01, 0, 0]))  # 0x1017 = 300 ms on node 1
    sl.on_sdo(1, bytes([0x2B, 0x17, 0x10, 0, 0xF4, 0x01, 0, 0]))  # 500 ms on node 2
    assert sl.heartbeat_ms(0) == 300 and sl.heartbeat_ms(1) == 500 and hb[-1] == 0.3
    sl.reset(0, node=False)
    assert sl.heartbeat_ms(0) == 700 and sl.heartbeat_ms(1) == 500 and hb[-1] == 0.5
    assert int(sl.dicts[0][(0x1017, 0)]) == 700
    proc = sl.enable_cia402()
    old = sl.drives[0]
    sl.reset(0, node=True)  # reset node: a new drive, which the cycle uses from now on
    assert sl.drives[0] is not old and proc.drives[0] is sl.drives[0] and sl.heartbeat_ms(0) == 700


# -- the cia402 process and the protection driven in the test's own thread (issue 26: mutation
# testing maps only that to the code) ------------------------------------------------------------

def _process(n: int = 2):  # type: ignore[no-untyped-def]
    """A CanopenSlave of nodes 1..n with its cia402 process; NMT states the test sets."""
    from plant_py.canopen.slave import CanopenSlave
    from protocol import HB_PREOP

    sent: list[tuple[int, bytes]] = []
    nmt = [HB_PREOP] * n
    sl = CanopenSlave(tuple(range(1, n + 1)), Plant([ChannelParams()] * n), lambda i: nmt[i],
                      lambda cid, data: sent.append((cid, bytes(data))))
    return sl, sl.enable_cia402(), sent, nmt


def _sdo(sl, i: int, index: int, sub: int, fmt: str, value: int) -> None:  # type: ignore[no-untyped-def]
    raw = struct.pack("<" + fmt, value)
    sent: list[bytes] = []
    send, sl._send = sl._send, lambda cid, data: sent.append(bytes(data))
    try:
        sl.on_sdo(i, struct.pack("<BHB", 0x23 | ((4 - len(raw)) << 2), index, sub) + raw.ljust(4, b"\0"))
    finally:
        sl._send = send
    assert sent and sent[0][0] == 0x60, f"0x{index:04X}:{sub} refused: {sent[0].hex()}"


def _enable(sl, i: int, mode: int = od.MODE_VOLTAGE) -> None:  # type: ignore[no-untyped-def]
    _sdo(sl, i, 0x6060, 0, "b", mode)
    for cw in (0x06, 0x07, 0x0F):
        _sdo(sl, i, 0x6040, 0, "H", cw)
    assert sl.drives[i].state == ENABLED


def test_consumer_heartbeat_of_a_named_node_and_its_time_in_ms() -> None:
    """CiA 301 0x1016 sub 1 = node << 16 | time (ms): the drive watches that node's heartbeat
    (0x700 + node) and faults (EMCY 0x8130, 0x603F) once more than the time has passed since the
    last one; at the time itself it does not."""
    from protocol import HB_OPERATIONAL

    sl, proc, sent, nmt = _process(1)
    _sdo(sl, 0, 0x1016, 1, "I", (5 << 16) | 1000)
    assert 0x705 in proc.rx and proc.rx[0x705] == (0, None)
    nmt[0] = HB_OPERATIONAL
    _enable(sl, 0)
    proc.on_frame(0x705, b"\x05", 0.0, 10.0)
    proc.poll(10.9995)
    assert sl.drives[0].state == ENABLED
    proc.on_frame(0x705, b"\x05", 0.0, 10.9)  # a heartbeat in time: watched from then on
    proc.poll(11.8995)
    assert sl.drives[0].state == ENABLED and not sent
    proc.poll(11.9005)
    assert sl.drives[0].state != ENABLED and sl.drives[0].error_code == EC_HEARTBEAT
    assert sent == [(0x81, struct.pack("<HBIx", EC_HEARTBEAT, 0x11, 0))]


def test_max_motor_speed_is_in_rpm() -> None:
    """0x6080 (rpm): a speed just above it in either direction faults with 0x8400, just below
    does not."""
    from plant_py.protection import RPM
    from protocol import HB_OPERATIONAL

    sl, proc, sent, nmt = _process(2)
    for i in (0, 1):
        _sdo(sl, i, 0x6080, 0, "I", 3000)
    assert proc.prot.overspeed_rad_s == [3000 * RPM] * 2
    nmt[:] = [HB_OPERATIONAL] * 2
    for i in (0, 1):
        _enable(sl, i)
    w = 3000 * 2 * 3.141592653589793 / 60
    sl.plant.states[0].w_rad_s, sl.plant.states[1].w_rad_s = -w * 1.001, w * 0.999
    proc.on_sync(1, [0.0, 0.0])
    assert sl.drives[0].error_code == EC_OVERSPEED and sl.drives[1].state == ENABLED


def test_remapped_rpdo_cob_id_is_no_longer_consumed() -> None:
    """After an RPDO is made invalid (0x1400 sub 1 bit 31) or moved to another COB-ID, the drive
    consumes only the new one; the other channel's RPDOs stay."""
    sl, proc, sent, nmt = _process(2)
    assert {0x201, 0x202} <= set(proc.rx)
    _sdo(sl, 0, 0x1400, 1, "I", 0x80000201)
    assert 0x201 not in proc.rx and proc.rx[0x202][0] == 1
    _sdo(sl, 0, 0x1400, 1, "I", 0x251)
    assert proc.rx[0x251][0] == 0 and 0x201 not in proc.rx and 0x202 in proc.rx
    _sdo(sl, 0, 0x1016, 1, "I", (0x7E << 16) | 500)
    assert proc.rx[0x77E] == (0, None)
    _sdo(sl, 0, 0x1016, 1, "I", 0)
    assert 0x77E not in proc.rx


def test_channels_outside_operational_get_no_input_and_no_inner_loop() -> None:
    """At a SYNC a channel whose node is not operational gets 0 V and its inner loop holds; the
    channels after it are served as usual (node 2 operational, enabled, 0x2010 = 5000 mV)."""
    from protocol import HB_OPERATIONAL

    sl, proc, sent, nmt = _process(3)
    nmt[1] = HB_OPERATIONAL
    _enable(sl, 1)
    _sdo(sl, 1, od.VOLTAGE_TARGET, 0, "i", 5000)
    applied = [9.0, 9.0, 9.0]
    proc.on_sync(1, applied)
    assert applied == [0.0, 5.0, 0.0]
    assert [lp.kind for lp in proc.loops.loops] == ["hold"] * 3 and sl.plant.inner is None
    assert proc.sync_n == 1
    proc.on_sync(2, applied)
    proc.on_sync(3, applied)
    assert proc.sync_n == 3  # counts SYNCs up, as the C path (plant_c/plant402.c) that loads it does


def test_rig_status_bits_and_velocity_actual_in_the_sample() -> None:
    """0x2100:2 carries the lower-stop and fault bits; 0x606C is 0 while w is not finite."""
    from protocol import FB_FAULT, FB_LOWER_STOP, FB_UPPER_STOP

    sl, proc, sent, nmt = _process(2)
    d0, d1 = sl.dicts
    sl.plant.states[0].at_stop = -1
    sl.drives[1].fault(0x8400)
    sl.drives[1].tick()
    proc.sample(0, d0, 7, 0)
    proc.sample(1, d1, 7, 0)
    assert d0[(0x2100, 2)] == FB_LOWER_STOP and d0[(0x2100, 3)] == 7
    assert d1[(0x2100, 2)] == FB_FAULT and d1[(0x603F, 0)] == 0x8400
    sl.plant.states[0].at_stop = 1
    proc.sample(0, d0, 8, 0)
    assert d0[(0x2100, 2)] == FB_UPPER_STOP
    for w in (float("inf"), float("-inf"), float("nan")):
        sl.plant.states[0].w_rad_s = w
        proc.sample(0, d0, 9, 0)
        assert d0[(0x606C, 0)] == 0
    sl.plant.states[0].w_rad_s = 2.0
    proc.sample(0, d0, 10, 0)
    assert d0[(0x606C, 0)] == round(2.0 * ChannelParams().counts_per_rev / (2 * 3.141592653589793))


def test_reserved_transmission_type_241_is_never_sent() -> None:
    """CiA 301: TPDO transmission types 241..251 are reserved: no synchronous transmission."""
    from protocol import HB_OPERATIONAL

    sl, proc, sent, nmt = _process(1)
    sl.dicts[0].set_local(0x1800, 2, 241)
    proc.reconfigure(0)
    nmt[0] = HB_OPERATIONAL
    applied = [0.0]
    for k in range(1, 484):
        proc.on_sync(k, applied)
    assert not any(cid == 0x181 for cid, _ in sent)
    assert any(cid == 0x281 for cid, _ in sent)  # the others still go out


def test_process_counters_start_at_zero_and_count_every_emcy() -> None:
    from plant_py.canopen.cia402 import FAULT_REACTION

    sl, proc, sent, nmt = _process(1)
    assert set(proc.stats.values()) == {0}
    proc.fault(0, EC_END_STOP)
    assert sl.drives[0].state == FAULT_REACTION and sl.drives[0].error_code == EC_END_STOP
    sl.drives[0].tick()
    sl.drives[0].controlword(0x80)
    proc.fault(0, EC_OVERSPEED)
    assert proc.stats["emcy"] == 2 and len(sent) == 2
    assert proc.faults == {hex(EC_END_STOP): 1, hex(EC_OVERSPEED): 1}


def test_protection_starts_with_every_check_off() -> None:
    """A fresh Protection watches nothing: a deadline of 0 is off, and a deadline runs only once
    its first RPDO has arrived; a consumer heartbeat needs both a node and a time."""
    p = Protection(2)
    p.rpdo_seen(0, 0.0)
    assert p.check_sync(0, 1e3, 0.0, 0) is None  # timeout 0: off
    p.rpdo_timeout_s[1] = 0.1
    assert p.check_sync(1, 1e3, 0.0, 0) is None  # no RPDO yet: not armed
    p.hb_timeout_s[0] = 0.5  # a time without a node
    p.heartbeat_seen(1, 0.0)
    p.heartbeat_seen(0, 0.0)
    assert p.check_wall(0, 10.0) is None
    p.hb_timeout_s[0], p.hb_node[1] = 0.0, 1  # a node without a time
    assert p.check_wall(1, 10.0) is None


def test_protection_deadline_once_per_loss_and_end_stop_on_reaching_it() -> None:
    p = Protection(1)
    p.rpdo_timeout_s[0] = 0.1
    p.rpdo_seen(0, 1.0)
    assert p.check_sync(0, 1.05, 0.0, 0) is None
    assert p.check_sync(0, 1.2, 0.0, 0) == EC_RPDO_TIMEOUT
    assert p.check_sync(0, 1.3, 0.0, 0) is None  # reported once
    p.rpdo_seen(0, 1.3)
    assert p.check_sync(0, 1.5, 0.0, 0) == EC_RPDO_TIMEOUT  # re-armed by the RPDO
    q = Protection(1)
    assert [q.check_sync(0, 0.0, 0.0, s) for s in (0, 1, 1, 0, 0, -1, -1, 0)] == \
        [None, EC_END_STOP, None, None, None, EC_END_STOP, None, None]


def test_protection_heartbeat_watched_later_by_a_second_drive() -> None:
    """Drive 1 watches node 5 and sees its heartbeat; drive 0 is set to watch node 5 afterwards:
    when node 5 falls silent both fault, once each."""
    p = Protection(2)
    p.hb_node[1], p.hb_timeout_s[1] = 5, 0.5
    p.heartbeat_seen(5, 0.0)
    p.hb_node[0], p.hb_timeout_s[0] = 5, 0.5
    assert [p.check_wall(i, 0.4) for i in (0, 1)] == [None, None]
    assert [p.check_wall(i, 0.6) for i in (0, 1)] == [EC_HEARTBEAT, EC_HEARTBEAT]
    assert [p.check_wall(i, 0.7) for i in (0, 1)] == [None, None]


def test_rpdo_values_at_the_objects_limits_are_accepted() -> None:
    """CiA 301: an RPDO value outside its object's range rejects the PDO; the limits themselves
    are in range (0x2000:1, -200000..200000 mV)."""
    from plant_py.canopen.objdict import NodeDict
    from plant_py.canopen.pdo import compile_pdo, decode

    d = NodeDict(1)
    p = compile_pdo(d, 0x1400)
    assert p is not None and p.keys[0] == (od.RIG_COMMAND, 1)
    for v, ok in ((200000, True), (200001, False), (-200000, True), (-200001, False)):
        d.set_local(od.RIG_COMMAND, 1, 7)
        assert decode(d, p, struct.pack("<iBB", v, 0, 0)) is ok, v
        assert d[(od.RIG_COMMAND, 1)] == (v if ok else 7)


def test_reset_node_gives_the_process_the_new_drive() -> None:
    """NMT reset node in the cia402 profile: the process drives the channel's new drive (switch on
    disabled) from then on; the SYNC after it runs."""
    from protocol import HB_OPERATIONAL

    sl, proc, sent, nmt = _process(2)
    nmt[:] = [HB_OPERATIONAL] * 2
    _enable(sl, 0)
    old = sl.drives[0]
    sl.reset(0, node=True)
    assert proc.drives[0] is sl.drives[0] is not old and sl.drives[0].state == SWITCH_ON_DISABLED
    applied = [1.0, 1.0]
    proc.on_sync(1, applied)
    assert applied == [0.0, 0.0] and sl.dicts[0][(0x6041, 0)] == sl.drives[0].statusword


def test_a_new_f_in_torque_mode_keeps_only_its_kd_share_and_voltage_mode_gets_it_whole() -> None:
    """docs/plant.md "Torque mode": while the current loop runs (CST) the plant's damping is the
    kD share of f; an event that sets a new f in that mode leaves the kD share of the new f in the
    plant and the whole new f for the voltage mode (0x2300:3); back in voltage mode the plant has
    the whole f again. Outside operation enabled the torque actual 0x6077 is 0."""
    from protocol import HB_OPERATIONAL

    sl, proc, sent, nmt = _process(2)
    nmt[:] = [HB_OPERATIONAL] * 2
    f0 = ChannelParams().f_Nms_rad
    _enable(sl, 0, od.MODE_CST)
    _sdo(sl, 0, 0x6071, 0, "h", 300)
    applied = [0.0, 0.0]
    proc.on_sync(1, applied)
    assert sl.plant.params[0].f_Nms_rad == torque_mode_f(f0) and sl.plant.params[1].f_Nms_rad == f0
    assert sl.dicts[0][(0x6077, 0)] == 300
    sl.plant.set_params(0, f_Nms_rad=0.05)  # a scenario's event: the physical plant's new f
    proc.on_sync(2, applied)
    assert sl.plant.params[0].f_Nms_rad == torque_mode_f(0.05) and proc.voltage_f(0) == 0.05
    assert sl.plant.params[1].f_Nms_rad == f0
    proc.on_sync(3, applied)  # no new event: unchanged
    assert sl.plant.params[0].f_Nms_rad == torque_mode_f(0.05)
    _sdo(sl, 0, 0x6060, 0, "b", od.MODE_VOLTAGE)
    proc.on_sync(4, applied)
    assert sl.plant.params[0].f_Nms_rad == 0.05 and proc.voltage_f(0) == 0.05
    _sdo(sl, 0, 0x6060, 0, "b", od.MODE_CST)
    proc.on_sync(5, applied)
    assert sl.plant.params[0].f_Nms_rad == torque_mode_f(0.05)
    _sdo(sl, 0, 0x6040, 0, "H", 0x06)  # shutdown: no torque
    proc.on_sync(6, applied)
    assert applied[0] == 0.0 and sl.dicts[0][(0x6077, 0)] == 0


def test_mode_written_by_rpdo_switches_the_motor_input() -> None:
    """0x6060 is PDO-mappable: an RPDO carrying mode 10 (CST) and a target torque puts the drive
    in torque mode at the next SYNC (0x6071 per mille of 0x6076 through kT/ra)."""
    from protocol import HB_OPERATIONAL

    sl, proc, sent, nmt = _process(1)
    _sdo(sl, 0, 0x1400, 1, "I", 0x80000201)
    _sdo(sl, 0, 0x1600, 0, "B", 0)
    _sdo(sl, 0, 0x1600, 1, "I", od.mapping(0x6060, 0, 8))
    _sdo(sl, 0, 0x1600, 2, "I", od.mapping(0x6071, 0, 16))
    _sdo(sl, 0, 0x1600, 0, "B", 2)
    _sdo(sl, 0, 0x1400, 1, "I", 0x201)
    nmt[0] = HB_OPERATIONAL
    _enable(sl, 0)  # voltage mode
    assert sl.dicts[0][(0x6061, 0)] == od.MODE_VOLTAGE
    proc.on_frame(0x201, struct.pack("<bh", od.MODE_CST, 200), 0.0, 0.0)
    # CiA 402: 0x6061 (modes of operation display) shows the mode in force, whichever service wrote 0x6060
    assert sl.dicts[0][(0x6061, 0)] == od.MODE_CST
    applied = [0.0]
    proc.on_sync(1, applied)
    rated_Nm = int(sl.dicts[0][(0x6076, 0)]) * 1e-3
    assert applied[0] == 200 * 1e-3 * rated_Nm / ChannelParams().kt_ra_Nm_V
    assert sl.plant.params[0].f_Nms_rad == torque_mode_f(ChannelParams().f_Nms_rad)
    proc.on_frame(0x201, struct.pack("<bh", od.MODE_VOLTAGE, 0), 0.0, 0.0)
    assert sl.dicts[0][(0x6061, 0)] == od.MODE_VOLTAGE


def test_csv_torque_actual_is_per_mille_of_rated_torque() -> None:
    """CSV (mode 9): 0x6077 torque actual = the current loop's torque in per mille of 0x6076."""
    from protocol import HB_OPERATIONAL

    sl, proc, sent, nmt = _process(1)
    nmt[0] = HB_OPERATIONAL
    _enable(sl, 0, od.MODE_CSV)
    _sdo(sl, 0, od.VELOCITY_LOOP, 1, "I", 5000)  # kp 5 Nm s/rad: saturates at the max torque
    _sdo(sl, 0, 0x60FF, 0, "i", 60000)  # 100 turns per second: far from it after one cycle
    applied = [0.0]
    proc.on_sync(1, applied)
    sl.plant.step(0.02, applied)
    proc.on_sync(2, applied)
    rated_Nm = int(sl.dicts[0][(0x6076, 0)]) * 1e-3
    t_Nm = proc.loops.loops[0].torque_Nm
    assert t_Nm > 0
    assert sl.dicts[0][(0x6077, 0)] == round(1000 * t_Nm / rated_Nm) == int(sl.dicts[0][(0x6072, 0)])
