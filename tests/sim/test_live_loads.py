"""Live loads (docs/plant.md "Live loads"): an SDO write of a drive's plant object 0x2300 applies at
the next SYNC on every per-SYNC path, identically, and exactly as the same change scheduled as a
scenario's [[plant.events]] does.

The rig profile: three PlantNodes (python, c-core, c-loop), each on a SOCK_SEQPACKET socketpair
standing in for its CAN socket, get the same traffic in closed loop with the controller's own law
(NMT start, SYNC(k), the commands the law computes from the Python node's feedback) and, ahead of
chosen SYNCs, segmented SDO downloads of 0x2300; every frame each sends is compared with ==, then
the plant states. A fourth node on the Python path gets the same changes as scenario events at the
same plant times instead: its feedback and truth frames equal the SDO run's. The cia402 profile:
the same for cia402-python and cia402-c (the bring-up of tests/sim/test_core402_closed_loop.py).
"""

from __future__ import annotations

import dataclasses
import socket
import struct
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

from plant_py import core
from plant_py.config import PlantEvent
from plant_py.node import PlantNode
from protocol import NMT_START, od, protocol
from protocol.frames import CAN_FRAME_SIZE, pack_frame, unpack_frame
from rig.inputs.case import load_case
from rig.sim.closedloop import make_law, wire_reference, wire_voltage

REPO = Path(__file__).resolve().parents[2]
P = protocol()
pytestmark = [pytest.mark.sim]
if core.load_library()[0] is None:
    pytest.skip("libactuator_plant.so not built", allow_module_level=True)

# (cycle index k0 ahead of whose SYNC the write is queued, channel 1.., sub-index, value)
WRITES = [(40, 2, 1, 6e-3), (40, 2, 6, 0.05), (90, 1, 6, 0.3), (120, 3, 7, 1500), (150, 4, 2, 0.0)]


def sdo_download(node_id: int, index: int, sub: int, value: float | int) -> list[tuple[int, bytes]]:
    """The frames of one SDO download of 0x2300:sub (REAL64 segmented, UNSIGNED16 expedited),
    queued at once: the server answers each in turn."""
    cid = 0x600 + node_id
    if sub == od.PLANT_FRICTION_SCALE:
        return [(cid, struct.pack("<BHBH2x", 0x2B, index, sub, int(value)))]
    raw = struct.pack("<d", float(value))
    return [(cid, struct.pack("<BHBI", 0x21, index, sub, 8)), (cid, bytes([0x00]) + raw[:7]),
            (cid, bytes([0x10 | (6 << 1) | 1]) + raw[7:] + bytes(6))]


def writes_as_events(writes: list[tuple[int, int, int, float | int]], dt_s: float,
                     base: Any) -> list[PlantEvent]:
    """The same changes as scenario events: a write queued ahead of SYNC k0 applies at that SYNC,
    whose plant time is k0 dt (T_S and T_R scaled by the friction change, as the drive does)."""
    events = []
    for k0, ch, sub, v in writes:
        if sub == od.PLANT_FRICTION_SCALE:
            p = base[ch - 1]
            changes: dict[str, float | int] = {"Ts_Nm": p.Ts_Nm * (v / 1000), "Tr_Nm": p.Tr_Nm * (v / 1000)}
        else:
            changes = {od.PLANT_SUBS[sub] or "": float(v)}
        events.append(PlantEvent(k0 * dt_s, (ch,), changes))
    return events


class _Side:
    def __init__(self, case: Any, plant_core: str, profile: str = "rig",
                 events: list[PlantEvent] | None = None) -> None:
        self.socket, self.peer = socket.socketpair(socket.AF_UNIX, socket.SOCK_SEQPACKET)
        self.peer.setblocking(False)
        plant = case.scenario.plant
        if events is not None:
            plant = dataclasses.replace(plant, events=tuple(events))
        self.node = PlantNode.from_config(self, plant, case.node_ids,  # type: ignore[arg-type]
                                          mode="lockstep", dt_s=case.dt_s, raw=True, clock=lambda: 100.0,
                                          plant_core=plant_core, profile=profile)

    def set_filters(self, filters: Any) -> None:
        pass

    def close(self) -> None:
        self.socket.close()
        self.peer.close()

    def send(self, *frames: tuple[int, bytes]) -> list[bytes]:
        for cid, data in frames:
            self.peer.send(pack_frame(cid, data))
        self.node.poll(0.0)
        out = []
        while True:
            try:
                out.append(self.peer.recv(CAN_FRAME_SIZE))
            except BlockingIOError:
                return out


def _process_frames(out: list[bytes]) -> list[bytes]:
    """What the plant sends per cycle less the SDO answers (0x580 + node)."""
    return [raw for raw in out if not 0x581 <= unpack_frame(raw)[0] <= 0x5FF]


def _run_rig(sides: list[_Side], case: Any, n: int, extra: Callable[[int], list[tuple[int, bytes]]],
             n_extra: int | None = None) -> list[list[bytes]]:
    """Closed loop, the commands from the first side's feedback; every side's frames. ``extra`` goes
    to the first ``n_extra`` sides (all by default)."""
    n_extra = len(sides) if n_extra is None else n_extra
    laws = [make_law("c", ch, case.dt_s) for ch in case.controller.channels]
    per_side: list[list[bytes]] = [[] for _ in sides]
    for s in sides:
        s.node.start()
        s.send((P.nmt.frame_id, P.nmt.pack(NMT_START, 0)))
    for k0 in range(n):
        k = k0 % 240 + 1
        outs = [s.send(*(extra(k0) if j < n_extra else []), (P.sync.frame_id, P.sync.pack(k)))
                for j, s in enumerate(sides)]
        for acc, out in zip(per_side, outs, strict=True):
            acc += out
        fb = {}
        for raw in outs[0]:
            cid, dlc, data = unpack_frame(raw)
            kind = P.classify(cid)
            if kind is not None and kind[0] == "feedback":
                fb[kind[1]] = P.kinds["feedback"].fmt.unpack(data[:dlc])[0]
        for i, nd in enumerate(case.node_ids):
            u = laws[i].step(fb.get(nd), wire_reference(float(case.w_ref_rad_s[k0, i])))
            cmd = P.kinds["command"].pack(wire_voltage(u), k, 0)
            for acc, s in zip(per_side, sides, strict=True):
                acc += s.send((P.frame_id("command", nd), cmd))
    return per_side


Frames = list[tuple[int, bytes]]


def _extra(case: Any, writes: list[tuple[int, int, int, float | int]]) -> Callable[[int], Frames]:
    def at(k0: int) -> list[tuple[int, bytes]]:
        out: list[tuple[int, bytes]] = []
        for kw, ch, sub, v in writes:
            if kw == k0:
                out += sdo_download(case.node_ids[ch - 1], od.PLANT_PARAMS, sub, v)
        return out
    return at


def test_a_write_applies_at_the_next_sync_on_every_rig_path_as_a_scenario_event_does() -> None:
    case = load_case(REPO / "scenarios" / "nominal_wr1.toml")
    n = 200
    sdo_sides = [_Side(case, pc) for pc in ("python", "c-core", "c-loop")]
    events = writes_as_events(WRITES, case.dt_s, case.scenario.plant.channels)
    ev_side = _Side(case, "python", events=events)
    sides = [*sdo_sides, ev_side]
    try:
        assert [s.node.path.name for s in sides] == ["python", "c-core", "c-loop", "python"]
        frames = _run_rig(sides, case, n, lambda k0: [])  # a baseline the writes must change
        for s in sides:
            s.close()
        sdo_sides = [_Side(case, pc) for pc in ("python", "c-core", "c-loop")]
        ev_side = _Side(case, "python", events=events)
        sides = [*sdo_sides, ev_side]
        got = _run_rig(sides, case, n, _extra(case, WRITES), n_extra=3)
        assert got[0] == got[1] == got[2], "the SDO run's frames differ between paths"
        answers = [raw for raw in got[0] if 0x581 <= unpack_frame(raw)[0] <= 0x5FF]
        assert len(answers) == 13 and all(unpack_frame(a)[2][0] != 0x80 for a in answers)  # none refused
        assert _process_frames(got[0]) == got[3], "the SDO writes differ from the same scenario events"
        assert _process_frames(got[0]) != frames[0], "the writes changed nothing"
        st = [s.node.get_stats() for s in sides]  # (the C paths' state back into the plant first)
        states = [s.node.plant.states for s in sides]
        assert states[0] == states[1] == states[2] == states[3]
        params = [s.node.plant.params for s in sides]
        assert params[0] == params[1] == params[2] == params[3]
        assert params[0][1].J_kgm2 == 6e-3 and params[0][1].load_Nm == 0.05 and params[0][0].load_Nm == 0.3
        assert params[0][2].Ts_Nm == 0.25 * 1.5 and params[0][3].ks_Nm_rad == 0.0
        assert [x["sdo_changes_applied"] for x in st] == [4, 4, 4, 0]  # (two writes of one cycle: one event)
        assert st[2]["c_loop"]["syncs"] > n - 10  # the C loop ran every SYNC but the writes' ones
    finally:
        for s in sides:
            s.close()


def test_a_refused_write_changes_nothing_on_the_c_loop() -> None:
    case = load_case(REPO / "scenarios" / "nominal_wr1.toml")
    bad = [(40, 2, 1, float("nan")), (40, 2, 1, 20.0), (40, 2, 5, 0.3), (40, 2, 1, 0.0)]  # T_R > T_S
    sides = [_Side(case, "c-loop"), _Side(case, "c-loop")]
    try:
        got = _run_rig(sides, case, 80, _extra(case, bad))
        clean = _run_rig([_Side(case, "c-loop")], case, 80, lambda k0: [])
        aborts = [unpack_frame(raw)[2] for raw in got[0] if 0x581 <= unpack_frame(raw)[0] <= 0x5FF
                  and unpack_frame(raw)[2][0] == 0x80]
        codes = [struct.unpack_from("<I", a, 4)[0] for a in aborts]
        assert codes == [0x06090030, 0x06090031, 0x06090031, 0x06090032]
        assert _process_frames(got[0]) == clean[0]
        assert sides[0].node.plant.params == _Side(case, "python").node.plant.params
    finally:
        for s in sides:
            s.close()


def _bring_up_402(s: _Side, nodes: list[int]) -> None:
    writes = [(0x1400, 1, "I", 0x80000200), (0x1600, 0, "B", 0),
              (0x1600, 1, "I", od.mapping(0x6040, 0, 16)),
              (0x1600, 2, "I", od.mapping(od.VOLTAGE_TARGET, 0, 32)),
              (0x1600, 0, "B", 2), (0x1400, 1, "I", 0x200), (0x1802, 1, "I", 0x380),
              (0x6060, 0, "b", od.MODE_VOLTAGE), (0x6040, 0, "H", 0x06), (0x6040, 0, "H", 0x07),
              (0x6040, 0, "H", 0x0F)]
    for nd in nodes:
        for index, sub, fmt, v in writes:
            v = v + nd if index in (0x1400, 0x1802) and sub == 1 else v
            raw = struct.pack("<" + fmt, v)
            s.send((0x600 + nd, struct.pack("<BHB", 0x23 | ((4 - len(raw)) << 2), index, sub)
                    + raw.ljust(4, b"\0")))
    s.send((P.nmt.frame_id, P.nmt.pack(NMT_START, 0)))


def test_a_write_applies_at_the_next_sync_on_both_cia402_paths() -> None:
    case = load_case(REPO / "scenarios" / "cia402_voltage_wr1.toml")
    sides = [_Side(case, "python", "cia402"), _Side(case, "auto", "cia402")]
    try:
        assert [s.node.path.name for s in sides] == ["cia402-python", "cia402-c"]
        laws = [make_law("c", ch, case.dt_s) for ch in case.controller.channels]
        for s in sides:
            s.node.start()
            _bring_up_402(s, list(case.node_ids))
        extra = _extra(case, WRITES)
        outs: list[list[bytes]] = [[], []]
        for k0 in range(200):
            k = k0 % 240 + 1
            got = [s.send(*extra(k0), (P.sync.frame_id, P.sync.pack(k))) for s in sides]
            assert got[0] == got[1], f"cycle {k0}: frames differ"
            pos = {}
            for raw in got[0]:
                cid, _dlc, data = unpack_frame(raw)
                if 0x381 <= cid <= 0x384:
                    pos[cid - 0x380] = struct.unpack_from("<Hi", data)[1]
            for i, nd in enumerate(case.node_ids):
                u = laws[i].step(pos.get(nd), wire_reference(float(case.w_ref_rad_s[k0, i])))
                tgt = int(min(max(round(u / 0.001), -200000), 200000))
                for o, s in zip(outs, sides, strict=True):
                    o += s.send((0x200 + nd, struct.pack("<Hi", 0x0F, tgt)))
        assert outs[0] == outs[1]
        for s in sides:
            s.node.get_stats()
        assert sides[0].node.plant.states == sides[1].node.plant.states
        assert sides[0].node.plant.params == sides[1].node.plant.params
        assert sides[1].node.plant.params[1].J_kgm2 == 6e-3
        reasons = getattr(sides[1].node.core, "reasons", {})
        assert reasons.get("a plant event at this SYNC") == 4
    finally:
        for s in sides:
            s.close()


def test_the_timeline_from_the_bus_names_the_cycle_the_node_applied_each_change_at() -> None:
    """rig/record/params.py load_timeline on the frames of a run: every accepted write once, at the
    cycle whose SYNC changed the node's plant; a refused write and an upload are not entries; the
    apply-at time."""
    from rig.record.params import load_timeline, log_line

    case = load_case(REPO / "scenarios" / "nominal_wr1.toml")
    side = _Side(case, "c-loop")
    at = [(0x600 + 1, struct.pack("<BHBI", 0x21, od.PLANT_PARAMS, od.PLANT_APPLY_AT, 8))]
    raw = struct.pack("<d", 2.0)
    at += [(0x601, bytes([0x00]) + raw[:7]), (0x601, bytes([0x1D]) + raw[7:] + bytes(6))]
    plan = {10: sdo_download(2, od.PLANT_PARAMS, 1, 6e-3) + sdo_download(2, od.PLANT_PARAMS, 1, 50.0),
            20: [(0x602, struct.pack("<BHB4x", 0x40, od.PLANT_PARAMS, 1))]  # an upload
            + sdo_download(3, od.PLANT_PARAMS, 7, 800),
            30: at + sdo_download(1, od.PLANT_PARAMS, 6, 0.25)}
    frames: list[tuple[int, int, bytes, bool]] = []
    changed: dict[int, int] = {}
    t = [0]

    def log(cid: int, data: bytes, tx: bool) -> None:
        t[0] += 1000
        frames.append((t[0], cid, data, tx))

    try:
        side.node.start()
        side.send((P.nmt.frame_id, P.nmt.pack(NMT_START, 0)))
        before = list(side.node.plant.params)
        for k0 in range(120):
            # one frame at a time, each answer after it: a client waits for the drive's answer
            for cid, data in [*plan.get(k0, []), (P.sync.frame_id, P.sync.pack(k0 % 240 + 1))]:
                log(cid, data, True)
                for out in side.send((cid, data)):
                    ocid, dlc, odata = unpack_frame(out)
                    log(ocid, odata[:dlc], False)
            side.node.get_stats()
            now = list(side.node.plant.params)
            for ch in range(4):
                if now[ch] != before[ch]:
                    changed[ch + 1] = k0
            before = now
    finally:
        side.close()
    tl = load_timeline(frames, case.node_ids, case.dt_s, case.scenario.plant.channels)
    assert [(e["key"], e["old"], e["new"], e["cycle"]) for e in tl] == [
        ("drive2.J", 4e-3, 6e-3, 11), ("drive3.friction", 1000, 800, 21), ("drive1.load", 0.0, 0.25, 101)]
    assert changed == {2: 10, 3: 20, 1: 100}  # the 0-based SYNCs the node applied them at (cycle - 1)
    assert tl[0] == {"t_s": 0.2, "cycle": 11, "node": 2, "key": "drive2.J", "old": 4e-3, "new": 6e-3,
                     "source": "sdo"}
    assert log_line(tl[0]) == "drive2 J 0.004 → 0.006 at cycle 11"
    # the figures' markers (rig/report/data.py): one per channel and cycle the scenario did not plan
    from rig.report.data import sdo_markers

    marks = sdo_markers(frames, list(case.node_ids), case.dt_s, case.scenario)
    assert [(m.t0_s, m.channels, m.label) for m in marks] == [
        (10 * case.dt_s, (2,), "sdo J=0.006"), (20 * case.dt_s, (3,), "sdo friction=800"),
        (100 * case.dt_s, (1,), "sdo load=0.25")]
    # the MCAP's /log (rig/record/mcapfile.py log_entries): the same lines, at the SYNC's time
    from rig.record.mcapfile import log_entries

    meta = {"run": {"dt_s": repr(case.dt_s), "nodes": "1,2,3,4"},
            "scenario": {"text": (REPO / "scenarios" / "nominal_wr1.toml").read_text()}}
    t_first_sync = next(t for t, cid, _d, _tx in frames if cid == P.sync.frame_id)
    sdo_logs = [(t, text) for t, _lvl, name, text in log_entries(frames, meta) if name == "sdo"]
    assert sdo_logs == [(t_first_sync + round(e["t_s"] * 1e9), log_line(e)) for e in tl]


def test_a_written_f_in_a_torque_mode_keeps_only_the_kd_share_in_the_plant() -> None:
    """cia402, CST: the drive's current loop removes the back-EMF part of f (plant_py/canopen/drive.py
    torque_mode_f); a new f (0x2300:3, applied as an event) is the voltage mode's value there too."""
    from plant_py.canopen.drive import torque_mode_f

    case = load_case(REPO / "scenarios" / "cia402_voltage_wr1.toml")
    side = _Side(case, "python", "cia402")
    try:
        co, plant = side.node.co402, side.node.plant
        assert co is not None
        d = co.dicts[1]
        f0 = plant.params[1].f_Nms_rad
        d.set_local(0x6060, 0, od.MODE_CST)
        co.motor_input(1, d)
        assert plant.params[1].f_Nms_rad == torque_mode_f(f0)
        plant.set_params(1, f_Nms_rad=0.03)  # what the event of a write of 0x2300:3 = 0.03 does
        co.motor_input(1, d)
        assert plant.params[1].f_Nms_rad == torque_mode_f(0.03)
        d.set_local(0x6060, 0, od.MODE_VOLTAGE)
        co.motor_input(1, d)
        assert plant.params[1].f_Nms_rad == 0.03 and co.voltage_f(1) == 0.03
        side.node.co.plant_to_dict(1)
        assert d[(od.PLANT_PARAMS, 3)] == 0.03
    finally:
        side.close()
