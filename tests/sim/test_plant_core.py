"""The emulator's C core (plant_py/core.py, plant_c/plant_core.c) and its C loop
(plant_py/cloop.py, plant_c/plant_loop.c) send the same frames as the Python node, byte
for byte, over whole scenarios in closed loop with the controller's own law.

Three PlantNodes, the Python path, the C core without the C loop (``plant_core="c-core"``) and the C
core with it, are fed the same bus traffic (NMT start, SYNC(k), the commands the C law computes
from the Python node's feedback) and every frame each sends is compared with ==: through the
raw-socket path (the C core writes on the node's socket; a SOCK_SEQPACKET socketpair stands in
for the CAN socket) and through python-can's send (the C core hands the frames back).
"""

from __future__ import annotations

import ctypes
import json
import operator
import os
import random
import select
import socket
import struct
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

from plant_py import cbind, core, selector
from plant_py.node import PlantNode
from protocol import NMT_PREOP, NMT_RESET_COMM, NMT_RESET_NODE, NMT_START, NMT_STOP, protocol
from protocol.frames import CAN_EFF_FLAG, CAN_RTR_FLAG, pack_frame, unpack_frame
from rig.inputs.case import load_case
from rig.sim.closedloop import make_law, wire_reference, wire_voltage
from tests.pairnode import PairNode, recv_all

REPO = Path(__file__).resolve().parents[2]
P = protocol()
CORES = ("python", "c", "c-loop")  # c: the C core's per-frame path (plant_core="c-core"); c-loop: the C loop


class _Side(PairNode):
    """One node and the controller's end of its bus."""

    def __init__(self, case: Any, plant_core: str, mode: str, clock: Any, step_done: bool = True) -> None:
        super().__init__(case.scenario.plant, case.node_ids, mode=mode, dt_s=case.dt_s, clock=clock,
                         step_done=step_done, plant_core="c-core" if plant_core == "c" else plant_core)
        core_ = self.node.core
        assert plant_core == "python" or core_ is None or (getattr(core_, "loop", None) is not None) == (
            plant_core == "c-loop")


def _run(scenario: str | Path, mode: str = "lockstep", cycles: int | None = None,
         step_done: bool = True, extra: Callable[[int], list[bytes]] | None = None
         ) -> tuple[list[PlantNode], int]:
    """The scenario in closed loop on every core, frame for frame; ``extra(cycle)``: datagrams queued
    ahead of each SYNC (traffic the node does not consume: a flood)."""
    case = load_case(REPO / "scenarios" / scenario)  # (an absolute path stays itself)
    t = [100.0]
    rng = random.Random(7)
    sides = [_Side(case, pc, mode, lambda: t[0], step_done) for pc in CORES]
    marker = mode == "lockstep" and step_done
    laws = [make_law("c", ch, case.dt_s) for ch in case.controller.channels]
    n = case.cycles if cycles is None else cycles
    frames = 0
    try:
        for s in sides:
            s.node.start()
        boot = [s.send(P.nmt.frame_id, P.nmt.pack(NMT_START, 0)) for s in sides]
        assert boot[0] == boot[1] == boot[2]
        for k0 in range(n):
            k = k0 % 240 + 1
            t[0] += case.dt_s * (1.0 if mode == "lockstep" else rng.uniform(0.6, 1.4))
            sync = pack_frame(P.sync.frame_id, P.sync.pack(k))
            out = [s.send_raw((extra(k0) if extra is not None else []) + [sync]) for s in sides]
            assert out[0] == out[1] == out[2], f"{scenario}: cycle {k0 + 1}: frames differ"
            ids = [unpack_frame(raw)[0] for raw in out[0]]
            # lock-step: the answer ends with the end-of-answer marker, every node answered
            assert ids.count(P.step_done.frame_id) == int(marker)
            if marker:
                answered = 0  # (a malformed_frames fault's junk frame on a feedback ID is no answer)
                for raw in out[0]:
                    cid, dlc, _ = unpack_frame(raw)
                    if (P.classify(cid) or ("",))[0] == "feedback" and dlc == P.kinds["feedback"].fmt.size:
                        answered |= 1 << case.node_ids.index(P.classify(cid)[1])  # type: ignore[index]
                assert out[0][-1] == pack_frame(P.step_done.frame_id, bytes((k, answered)))
            frames += len(out[0])
            fb = {}
            for raw in out[0]:
                cid, dlc, data = unpack_frame(raw)
                kind = P.classify(cid)
                if kind is not None and kind[0] == "feedback" and dlc == P.kinds["feedback"].fmt.size:
                    fb[kind[1]] = P.kinds["feedback"].fmt.unpack(data[:dlc])[0]  # (not the junk frame)
            for i, nd in enumerate(case.node_ids):
                u = laws[i].step(fb.get(nd), wire_reference(float(case.w_ref_rad_s[k0, i])))
                cmd = P.kinds["command"].pack(wire_voltage(u), k, 0)
                got = [s.send(P.frame_id("command", nd), cmd) for s in sides]
                assert got[0] == got[1] == got[2]
        _assert_same_state(sides)
        return [s.node for s in sides], frames
    finally:
        for s in sides:
            s.close()


def _assert_same_state(sides: list[_Side]) -> None:
    """Statistics, plant states and the node state the C loop copies back: equal on every side."""
    stats = [s.node.get_stats() for s in sides]
    loop = getattr(sides[-1].node.core, "loop", None)
    if loop is not None:
        assert stats[-1].pop("c_loop") == {"syncs": loop.syncs, "returns": loop.returns}
    for st in stats:
        st.pop("plant_core")
        st.pop("plant_path")
        st.pop("io")
    assert stats[0] == stats[1] == stats[2]
    assert sides[0].node.plant.states == sides[1].node.plant.states == sides[2].node.plant.states
    for attr in ("sync.counter", "sync.t_last_sync_s", "applied_V", "sync.pending_V", "sync.cmd_missing",
                 "nmt_state", "last_rx"):
        vals = [operator.attrgetter(attr)(s.node) for s in sides]
        assert vals[0] == vals[1] == vals[2], attr
    assert sides[0].node.plant.t_s == sides[2].node.plant.t_s


def test_nominal_scenario_frames_equal_byte_for_byte() -> None:
    nodes, frames = _run("nominal_wr1.toml")
    assert nodes[1].core is not None and nodes[1].core.io == "c-write"
    assert nodes[1].get_stats()["plant_core"] == "c"
    assert nodes[2].get_stats()["c_loop"]["syncs"] == 317  # every SYNC but the first (it loads the plant)
    assert frames >= 8 * 300


def _flood(k0: int) -> list[bytes]:
    """A babbling node and other traffic no handler takes, every cycle: unknown IDs (0x001, 0x7F0),
    another node's Command, a Reference, a Feedback, an extended and a remote frame."""
    ids = [0x001] * 6 + [0x7F0, P.frame_id("command", 1) + 4, P.frame_id("reference", 1), 0x185]
    out = [pack_frame(i, bytes([k0 % 256] * 8)) for i in ids]
    out.append(pack_frame(0x001 | CAN_EFF_FLAG, b"\x01\x02"))  # EFF: Python's, unknown_ids
    out.append(pack_frame(0x7F1 | CAN_RTR_FLAG, b""))  # RTR: Python's
    return out


def test_a_flood_of_frames_no_handler_takes_is_counted_in_c_as_in_python() -> None:
    """The C loop counts unknown IDs and other nodes' commands itself (plant_loop_t.id_action) and
    lets references and other feedback pass, as PlantNode._handle does: frames, statistics and
    state equal on every path, and the loop does not return to Python per flood frame."""
    nodes, _ = _run("nominal_wr1.toml", extra=_flood)
    st = nodes[0].get_stats()
    n = 318  # the cycles of nominal_wr1
    assert st["unknown_ids"] == 8 * n and st["unknown_node_commands"] == n  # (EFF counted too)
    loop = nodes[2].core.loop  # type: ignore[union-attr]
    assert loop is not None and loop.syncs == n - 1
    # a return per poll (four Commands, the SYNC with its flood) and for the EFF and RTR frames: 7 a
    # cycle; handed to Python, the ten flood frames C counts would make it 17
    assert loop.returns <= 7 * n + 5, loop.returns


def test_no_step_done_on_every_path() -> None:
    """step_done=False (the emulator's --no-step-done): no marker on any path, the rest the same."""
    nodes, frames = _run("nominal_wr1.toml", cycles=60, step_done=False)
    assert not any(nd.step_done for nd in nodes) and 8 * 60 <= frames < 9 * 60  # (+ heartbeats)


@pytest.mark.parametrize("scenario", ["j2e-3_wr2.toml", "ks0_wr1.toml", "mixed_channels.toml"])
def test_other_scenarios_frames_equal(scenario: str) -> None:
    nodes, _ = _run(scenario)
    assert nodes[1].core is not None


def test_realtime_jittered_steps_equal() -> None:
    """Real time: the step is the wall-clock time between SYNCs (new coefficients each SYNC)."""
    nodes, _ = _run("nominal_wr1.toml", mode="realtime", cycles=200)
    assert nodes[1].core is not None


def _irregular_batch(cyc: int, k: int, rng: random.Random, node_ids: list[int]) -> tuple[list[bytes], int]:
    """One cycle's datagrams, queued together before one poll: SYNC(k) (with gaps, duplicates, a
    SYNC without counter), the four commands for it, and mid-batch the frames C hands back."""
    sync, cmd = P.sync.frame_id, P.kinds["command"]
    if cyc % 37 == 5:
        k = (k + rng.randint(1, 3) - 1) % 240 + 1  # lost SYNCs
    first = pack_frame(sync, b"") if cyc % 53 == 17 else pack_frame(sync, P.sync.pack(k))  # 0x1019 = 0
    batch = [first]
    if cyc % 29 == 7:
        batch.append(pack_frame(sync, P.sync.pack(k)))  # duplicate
    cmds = [pack_frame(P.frame_id("command", nd), cmd.pack(2.5 * (-1) ** ((cyc + i) // 23), k, 0))
            for i, nd in enumerate(node_ids)]
    if cyc % 31 == 11:  # channel 1's command comes late: after the SYNC that follows it
        late = cmds[0]
        cmds[0] = pack_frame(P.sync.frame_id, P.sync.pack(k % 240 + 1))
        cmds = cmds[1:] + [cmds[0], late]
        k = k % 240 + 1
    if cyc % 41 == 13:
        cmds[2] = pack_frame(P.frame_id("command", node_ids[2]), cmd.pack(-1.0, k, 8))  # CMD_SHUTDOWN
    nmt = {100: (NMT_STOP, node_ids[1]), 120: (NMT_START, node_ids[1]), 200: (NMT_STOP, 0),
           210: (NMT_START, 0)}
    if cyc in nmt:
        cmds.insert(1, pack_frame(P.nmt.frame_id, P.nmt.pack(*nmt[cyc])))
    if cyc in (50, 150, 250):  # SDO upload of 0x6064 position actual / 0x2200:1 velocity, mid-batch
        idx, sub = (0x6064, 0) if cyc != 150 else (0x2200, 1)
        upload = bytes([0x40, idx & 0xFF, idx >> 8, sub, 0, 0, 0, 0])
        cmds.insert(2, pack_frame(0x600 + node_ids[cyc // 100], upload))
    junk = {60: b"\x00" * 8,  # a short datagram
            61: pack_frame(P.frame_id("command", node_ids[3]), b"\x01\x02\x03"),  # wrong DLC
            62: pack_frame(sync, b"\x05\x06"), 63: pack_frame(sync, b"\x00"),  # malformed SYNCs
            64: pack_frame(sync | CAN_RTR_FLAG, b""), 65: pack_frame(CAN_EFF_FLAG | 0x123456, b"\x01"),
            66: pack_frame(0x7F0, b"\x01"), 67: struct.pack("=IB3x8s", P.frame_id("command", node_ids[0]), 9,
                                                              bytes(8))}
    if cyc in junk:
        cmds.insert(rng.randint(0, len(cmds)), junk[cyc])
    return batch + cmds, k


@pytest.mark.parametrize("mode", ["lockstep", "realtime"])
def test_irregular_traffic_equal(mode: str) -> None:
    """Gaps, duplicates, late commands, NMT stop/start, SDO reads and malformed frames mid-batch, a
    SYNC without counter; real time with jittered SYNCs (one at the same instant: no step)."""
    case = load_case(REPO / "scenarios" / "nominal_wr1.toml")
    t = [100.0]
    rng, jitter = random.Random(5), random.Random(9)
    sides = [_Side(case, pc, mode, lambda: t[0]) for pc in CORES]
    try:
        for s in sides:
            s.node.start()
        boot = [s.send(P.nmt.frame_id, P.nmt.pack(NMT_START, 0)) for s in sides]
        assert boot[0] == boot[1] == boot[2]
        k, sent = 0, 0
        for cyc in range(300):
            if cyc != 77:
                t[0] += case.dt_s * (1.0 if mode == "lockstep" else jitter.uniform(0.5, 1.5))
            frames, k = _irregular_batch(cyc, k % 240 + 1, rng, list(case.node_ids))
            if cyc % 53 == 17:
                k = 1 if sides[0].node.sync.counter is None else sides[0].node.sync.counter % 240 + 1
            out = [s.send_raw(frames) for s in sides]
            assert out[0] == out[1] == out[2], f"cycle {cyc}: frames differ"
            sent += len(out[0])
        _assert_same_state(sides)
        st = sides[2].node.get_stats()
        assert st["sync_gaps"] > 0 and st["sync_duplicates"] > 0 and st["stale_commands"] > 0
        assert st["malformed_frames"] >= 6 and st["unknown_ids"] >= 2 and st["nmt_commands"] == 5
        assert st["commands_not_operational"] > 0 and sum(st["missing_commands"]) > 0
        assert 0 < st["c_loop"]["syncs"] < st["syncs"]  # the SYNCs without counter went through Python
        assert sent > 8 * 250
    finally:
        for s in sides:
            s.close()


def _random_datagram(rng: random.Random, k: int, node_ids: list[int]) -> tuple[bytes, int]:
    """One random datagram for a node whose next SYNC counter is k (no SDO: a download could change
    the plant, which the C core does not see: plant_py/core.py)."""
    sync = P.sync.frame_id
    r = rng.random()
    if r < 0.25:
        k = rng.choice([k, k, k, k % 240 + 1, k - 1 or 240, rng.randint(1, 240)])
        return pack_frame(sync, P.sync.pack(k)), k % 240 + 1
    if r < 0.6:
        nd = rng.choice(node_ids)
        counter = rng.choice([k - 1 or 240, k - 1 or 240, k, rng.randint(0, 255)])
        # the DBC layout: CMD_Voltage int32 mV, counter, flags (a counter outside 1..240 too)
        raw_cmd = struct.pack("<iBB", rng.randint(-20000, 20000), counter, rng.choice([0, 0, 8, 1]))
        return pack_frame(P.frame_id("command", nd), raw_cmd), k
    if r < 0.66:
        nmt = rng.choice([NMT_START, NMT_START, NMT_STOP, NMT_PREOP, NMT_RESET_COMM, NMT_RESET_NODE, 0x55])
        return pack_frame(P.nmt.frame_id, P.nmt.pack(nmt, rng.choice([0, *node_ids, 99]))), k
    if r < 0.7:
        return pack_frame(sync, b""), k % 240 + 1  # SYNC without counter (approximately the next)
    if r < 0.8:  # junk on a known ID: wrong lengths, bad SYNC counters
        cid = rng.choice([sync, P.frame_id("command", rng.choice(node_ids)), P.nmt.frame_id])
        return pack_frame(cid, bytes(rng.randrange(256) for _ in range(rng.randint(0, 8)))), k
    if r < 0.9:  # other traffic: references, other nodes, unknown 11- and 29-bit IDs, RTR
        cid = rng.choice([P.frame_id("reference", 1), 0x7F0, 0x181, 0x205, CAN_EFF_FLAG | 0x80,
                          CAN_RTR_FLAG | sync, CAN_RTR_FLAG | P.frame_id("command", node_ids[0])])
        return pack_frame(cid, bytes(rng.randint(0, 8))), k
    n = rng.choice([0, 1, 8, 15, 17])  # a datagram that is not a struct can_frame
    raw = struct.pack("=IB3x8s", rng.choice([sync, P.frame_id("command", node_ids[0])]), rng.randint(0, 15),
                      bytes(8))
    return (raw[:n] if n <= 16 else raw + b"\x00"), k


@pytest.mark.parametrize("seed, mode", [(1, "lockstep"), (2, "realtime"), (3, "lockstep"), (4, "realtime")])
def test_random_traffic_equal(seed: int, mode: str) -> None:
    """Seeded random traffic in random batches: every frame, statistic and state equal on the
    three paths."""
    case = load_case(REPO / "scenarios" / "nominal_wr1.toml")
    t = [50.0]
    rng = random.Random(seed)
    sides = [_Side(case, pc, mode, lambda: t[0]) for pc in CORES]
    try:
        for s in sides:
            s.node.start()
        k = 1
        for _ in range(400):
            batch = []
            for _ in range(rng.randint(1, 8)):
                f, k = _random_datagram(rng, k, list(case.node_ids))
                batch.append(f)
            t[0] += rng.choice([0.0, case.dt_s * rng.uniform(0.2, 2.0)])
            out = [s.send_raw(batch) for s in sides]
            assert out[0] == out[1] == out[2]
        _assert_same_state(sides)
        assert sides[2].node.get_stats()["c_loop"]["syncs"] > 50
    finally:
        for s in sides:
            s.close()


def _peer(sock: socket.socket, traffic: list[bytes], out: list[bytes], stop: threading.Event) -> None:
    """The controller's end in a thread: send the traffic in order, collect what the node sends."""
    todo = list(traffic)
    while not (stop.is_set() and not todo):
        select.select([sock], [sock] if todo else [], [], 0.02)
        while todo:
            try:
                sock.send(todo[0])
            except BlockingIOError:
                break
            todo.pop(0)
        out.extend(recv_all(sock))
    out.extend(recv_all(sock))


def test_run_serves_queued_traffic_equal() -> None:
    """PlantNode.run (the C loop's serve: ppoll until the deadline, back for heartbeats and the idle
    timer) answers a queued run of traffic as the Python path's run does; the real clock."""
    case = load_case(REPO / "scenarios" / "nominal_wr1.toml")
    rng = random.Random(3)
    traffic = [pack_frame(P.nmt.frame_id, P.nmt.pack(NMT_START, 0))]
    k = 0
    for cyc in range(120):
        frames, k = _irregular_batch(cyc, k % 240 + 1, rng, list(case.node_ids))
        traffic += frames
    outs: list[list[bytes]] = []
    stats = []
    for pc in ("python", "c-loop"):
        side = _Side(case, pc, "lockstep", time.monotonic)
        got: list[bytes] = []
        stop = threading.Event()
        th = threading.Thread(target=_peer, args=(side.bus.peer, traffic, got, stop))
        side.node.heartbeat_s = 100.0  # no heartbeat inside the run: the frames do not depend on timing
        th.start()
        try:
            t0 = time.monotonic()
            st = side.node.run(idle_exit_s=0.5)
            assert 0.5 <= time.monotonic() - t0 < 10.0
            time.sleep(0.1)
        finally:
            stop.set()
            th.join()
            side.close()
        outs.append(got)
        for key in ("plant_core", "plant_path", "io", "wall_s"):
            st.pop(key)
        stats.append(st)
    c_loop = stats[1].pop("c_loop")
    assert c_loop["syncs"] > 100 and c_loop["returns"] < c_loop["syncs"] / 2
    assert outs[0] == outs[1] and len(outs[0]) > 8 * 100
    assert stats[0] == stats[1]


def test_run_on_the_c_loop_returns_to_python_only_for_heartbeats_and_the_idle_timer() -> None:
    """A node on the C loop that only signals stop (a process's own emulator) waits in C until its
    next heartbeat, not every _POLL_S: each return to Python pauses the 50 Hz path (milliseconds
    in the emulated VM). 1.2 s of SYNCs at 50 Hz real time: 9 returns here (the NMT start, the
    first SYNC, which loads the plant, heartbeats, the idle timer), 18 when it looked every 0.1 s."""
    case = load_case(REPO / "scenarios" / "nominal_wr1.toml")
    side = _Side(case, "c-loop", "realtime", time.monotonic)
    side.node.heartbeat_s = 1.0
    stop = threading.Event()

    def paced() -> None:
        side.bus.peer.send(pack_frame(P.nmt.frame_id, P.nmt.pack(NMT_START, 0)))
        t = time.monotonic()
        for k in range(60):
            t += 0.02
            time.sleep(max(0.0, t - time.monotonic()))
            side.bus.peer.send(pack_frame(P.sync.frame_id, P.sync.pack(k % 240 + 1)))
            recv_all(side.bus.peer)
        while not stop.is_set():
            recv_all(side.bus.peer)
            time.sleep(0.02)

    th = threading.Thread(target=paced)
    th.start()
    try:
        st = side.node.run(idle_exit_s=0.3)
    finally:
        stop.set()
        th.join()
        side.close()
    assert st["c_loop"]["syncs"] >= 55
    assert st["c_loop"]["returns"] <= 12, st["c_loop"]


def _served_run(pc: str, traffic: list[bytes], capsys: pytest.CaptureFixture[str]) -> tuple[list[bytes], Any]:
    """plant_py/serve.py's run loop (Server._serve_run) on a socketpair node, a pipe as its request
    line: the traffic, then {"end": true}. (frames without heartbeats, the stats reply)"""
    from plant_py import serve

    case = load_case(REPO / "scenarios" / "nominal_wr1.toml")
    side = _Side(case, pc, "lockstep", time.monotonic)
    side.node.heartbeat_s = serve.PREOP_HEARTBEAT_S  # as serve._open_node builds a rig node
    r, w = os.pipe()
    srv = serve.Server.__new__(serve.Server)
    srv.interface, srv.plant_core, srv.bustype, srv.stopping = "pair", pc, "socketcan", False
    srv.lines = serve._Lines(r)
    os.set_blocking(r, False)
    got: list[bytes] = []
    stop = threading.Event()
    th = threading.Thread(target=_peer, args=(side.bus.peer, traffic, got, stop))
    run = threading.Thread(target=srv._serve_run, args=({}, side.node, "pair"))
    try:
        capsys.readouterr()
        run.start()
        th.start()
        deadline = time.monotonic() + 20.0
        while side.node.stats["frames_received"] < len(traffic) and time.monotonic() < deadline:
            time.sleep(0.02)
        time.sleep(0.1)
        os.write(w, b'{"end": true}\n')
        run.join(20.0)
        assert not run.is_alive()
    finally:
        stop.set()
        th.join()
        os.close(r)
        os.close(w)
        side.close()
    replies = [json.loads(ln) for ln in capsys.readouterr().out.splitlines()]
    assert replies[0] == {"started": True}
    hb = {P.frame_id("heartbeat", nd) for nd in case.node_ids}
    return [f for f in got if unpack_frame(f)[0] not in hb], replies[-1]["stats"]


def test_served_loop_equal(capsys: pytest.CaptureFixture[str]) -> None:
    """The served emulator's loop (the C loop's serve with the request line as its extra descriptor)
    sends what the Python path's served loop sends, and ends on {"end": true}."""
    rng = random.Random(8)
    traffic = [pack_frame(P.nmt.frame_id, P.nmt.pack(NMT_START, 0))]
    k = 0
    for cyc in range(150):
        frames, k = _irregular_batch(cyc, k % 240 + 1, rng, [1, 2, 3, 4])
        traffic += frames
    (fa, sa), (fb, sb) = (_served_run(pc, traffic, capsys) for pc in ("python", "c-loop"))
    assert sb.pop("c_loop")["syncs"] > 100
    for st in (sa, sb):
        for key in ("plant_core", "plant_path", "io", "wall_s", "frames_sent"):  # (frames_sent: heartbeats)
            st.pop(key)
    assert fa == fb and len(fa) > 8 * 120
    assert sa == sb


def test_injected_clock_waits_in_python() -> None:
    """A node with another clock than time.monotonic: poll(timeout) and serve wait in Python and
    read the clock after the wait, as the Python path does (real time: the step is that clock's)."""
    case = load_case(REPO / "scenarios" / "nominal_wr1.toml")
    t = [10.0]
    sides = [_Side(case, pc, "realtime", lambda: t[0]) for pc in ("python", "c-loop", "c-loop")]
    loop = sides[2].node.core.loop  # type: ignore[union-attr]
    try:
        for s in sides:
            s.node.start()
        boot = [s.send(P.nmt.frame_id, P.nmt.pack(NMT_START, 0)) for s in sides]
        assert boot[0] == boot[1] == boot[2]
        for k in range(1, 120):
            t[0] += 0.013 * (1 + k % 3)
            outs = []
            for i, s in enumerate(sides):
                s.bus.peer.send(pack_frame(P.sync.frame_id, P.sync.pack(k)))
                t0 = time.monotonic()
                if i == 2:
                    assert loop.serve(s.node, 5.0) is False
                else:
                    assert s.node.poll(5.0) == 1
                assert time.monotonic() - t0 < 2.0  # back at the wake-up, not at the 5 s timeout
                outs.append(recv_all(s.bus.peer))
            assert outs[0] == outs[1] == outs[2]
            assert len([f for f in outs[0] if unpack_frame(f)[0] < 0x700]) == 8  # (heartbeats: that clock's)
        for s in sides[1:]:
            s.node.get_stats()  # the C state back into the Python plant
            assert s.node.plant.t_s == sides[0].node.plant.t_s
            assert s.node.plant.states == sides[0].node.plant.states
    finally:
        for s in sides:
            s.close()


def test_serve_returns_for_extra_fd_deadline_and_heartbeat() -> None:
    case = load_case(REPO / "scenarios" / "nominal_wr1.toml")
    side = _Side(case, "c-loop", "lockstep", time.monotonic)
    node = side.node
    loop = node.core.loop  # type: ignore[union-attr]
    r, w = os.pipe()
    try:
        node.heartbeat_s = 0.2
        node.start()
        t0 = time.monotonic()
        assert loop.serve(node, 0.05, r) is False  # nothing on the bus: back at the deadline
        assert 0.05 <= time.monotonic() - t0 < 1.0
        os.write(w, b"x")
        t0 = time.monotonic()
        assert loop.serve(node, 5.0, r) is True and time.monotonic() - t0 < 1.0
        os.read(r, 1)
        t0 = time.monotonic()
        while time.monotonic() - t0 < 0.5:  # a 5 s wait still comes back for every heartbeat
            assert loop.serve(node, 5.0, r) is False
        hb = [f for f in recv_all(side.bus.peer) if unpack_frame(f)[0] == P.frame_id("heartbeat", 1)]
        assert len(hb) >= 3  # boot-up + at least two heartbeats in 0.5 s at 0.2 s
    finally:
        os.close(r)
        os.close(w)
        side.close()


# Every fault kind and event, one after another and overlapping, at t = 0 and inside the run: the
# SYNCs they touch are answered in Python, the ones between them in C (plant_py/core.py
# python_needed, plant_c/plant_loop.c plant_loop_python_needed).
_ALL_FAULTS = """
[[plant.events]]
t_s = 0.0
channel = 3
set = { load_Nm = 1.0 }  # above static friction: it moves in the first step

[[plant.events]]
t_s = 1.3
channel = 1
set = { load_Nm = 0.2, J_kgm2 = 5e-3 }

[[plant.events]]
t_s = 4.2  # 210 lock-step steps of 0.02 sum to 4.199999999999998: due only within TIME_TOL_S
channel = 2
set = { load_Nm = 0.3 }

"""
_FAULT_ROWS = (("freeze_encoder", 1, 0.04, 0.1, ""), ("freeze_encoder", 1, 0.5, 0.2, ""),
               ("encoder_glitch", 1, 0.6, 0.3, "counts = -40\n"), ("malformed_frames", 4, 2.0, 0.06, ""),
               ("silence", 2, 3.0, 0.5, ""), ("drop_feedback", 3, 4.0, 0.1, ""))
_ALL_FAULTS += "".join(f'\n[[plant.faults]]\nkind = "{kind}"\nchannel = {ch}\nt_s = {t}\n'
                       f'duration_s = {d}\n{extra}' for kind, ch, t, d, extra in _FAULT_ROWS)


@pytest.mark.parametrize("scenario", ["fault_injection.toml", "load_change.toml", "faults/fb_drop_ch2.toml",
                                      "faults/fb_silence_ch2.toml", "faults/glitch_ch2.toml", "all_faults"])
@pytest.mark.parametrize("mode", ["lockstep", "realtime"])
def test_fault_and_event_scenarios_run_in_c_between_them_and_send_the_same_frames(
        scenario: str, mode: str, tmp_path: Path, capfd: pytest.CaptureFixture[str]) -> None:
    path: str | Path = scenario
    if scenario == "all_faults":
        text = (REPO / "scenarios" / "nominal_wr1.toml").read_text()
        path = tmp_path / "all_faults.toml"
        path.write_text(text.replace("[acceptance]", _ALL_FAULTS + "\n[acceptance]", 1).replace(
            'controller = "../', f'controller = "{REPO}/'))
    nodes, _ = _run(path, mode=mode)
    # only the node that asked for it is on the Python path (the selector's one line per node)
    assert [ln for ln in capfd.readouterr().err.splitlines() if "plant core: python" in ln] == [
        "plant_py: plant core: python (asked for: --plant-core python)"]
    py, c, c_loop = nodes
    assert py.core is None and c.core is not None and c_loop.core is not None
    st = py.get_stats()
    assert st["faults_active"] + st["events_applied"] > 0, "the scenario's faults and events happened"
    assert c_loop.core.loop is not None
    loop_syncs = c_loop.core.loop.syncs
    assert 0 < loop_syncs < st["syncs"] - 1, "C answered the SYNCs between the faults, Python the others"


_PLATFORM_FAULTS = """
[[plant.faults]]
kind = "drop_feedback"
channel = 2
t_s = 1.0
duration_s = 0.2

[[plant.events]]
t_s = 2.0
channel = 3
set = { load_Nm = 0.5 }

"""


@pytest.mark.parametrize("mode", ["lockstep", "realtime"])
@pytest.mark.parametrize("faults", [False, True])
def test_platform_scenario_frames_equal_on_every_path(mode: str, faults: bool, tmp_path: Path) -> None:
    """The platform's load term at every step: the C paths (plant_c/platload.c) send the Python
    path's frames (plant_py/platload.py). With a fault window and an event, the SYNCs they touch
    are the node's Python path's, stepping the C paths' term (one state, nothing copied)."""
    path: str | Path = "platform/heave_pitch.toml"
    if faults:
        text = (REPO / "scenarios" / "platform" / "heave_pitch.toml").read_text()
        path = tmp_path / "heave_pitch_faults.toml"
        path.write_text(text.replace("[platform]", _PLATFORM_FAULTS + "[platform]", 1).replace(
            'controller = "../../', f'controller = "{REPO}/'))
    nodes, _ = _run(path, mode=mode, cycles=300)
    py, c, c_loop = nodes
    assert type(py.plant.load).__name__ == "PlatformLoad"
    assert all(isinstance(n.plant.load, cbind.CPlatformLoad) for n in (c, c_loop))
    st = py.get_stats()
    assert st["platform_load_errors"] == 0
    assert c_loop.core is not None and c_loop.core.loop is not None
    if faults:
        assert st["faults_active"] > 0 and st["events_applied"] == 1
        assert 0 < c_loop.core.loop.syncs < st["syncs"] - 1, "C between the fault and event, Python at them"
    else:
        assert c_loop.core.loop.syncs == st["syncs"] - 1


def test_a_sync_the_c_loop_answered_ends_a_freeze_as_python_would(tmp_path: Path) -> None:
    """FaultInjector.report ends a channel's freeze at every fault-free cycle it is operational in;
    for the cycles C answered, the loop says which channels were (op_synced) and _store ends them."""
    text = (REPO / "scenarios" / "faults" / "fb_drop_ch2.toml").read_text()
    path = tmp_path / "s.toml"
    path.write_text(text.replace('controller = "../../', f'controller = "{REPO}/'))
    side = _Side(load_case(path), "c-loop", "lockstep", lambda: 0.0)
    try:
        loop = side.node.core.loop  # type: ignore[union-attr]
        assert loop is not None
        side.node.faults._frozen = [5, 6, 7, 8]
        loop.st.op_synced[0] = loop.st.op_synced[2] = 1
        loop._store(side.node)
        assert side.node.faults._frozen == [None, 6, None, 8]
        assert list(loop.st.op_synced) == [0, 0, 0, 0]
    finally:
        side.close()


def test_more_fault_windows_than_c_holds_keep_the_python_path(tmp_path: Path,
                                                              capfd: pytest.CaptureFixture[str]) -> None:
    text = (REPO / "scenarios" / "nominal_wr1.toml").read_text().replace('controller = "../',
                                                                          f'controller = "{REPO}/')
    many = "".join(f"\n[[plant.faults]]\nkind = \"drop_feedback\"\nchannel = 2\nt_s = {0.2 * i:.1f}\n"
                   f"duration_s = 0.02\n" for i in range(1, core.MAX_FAULT_WINDOWS + 2))
    path = tmp_path / "many.toml"
    path.write_text(text.replace("[acceptance]", many + "\n[acceptance]", 1))
    nodes, _ = _run(path, cycles=60)
    assert nodes[1].core is None and nodes[2].core is None
    assert f"plant core: python (more than {core.MAX_FAULT_WINDOWS} faults" in capfd.readouterr().err


def test_python_can_send_path_equal() -> None:
    """A bus without a raw socket: the C core hands the frames back to python-can's send."""
    import can

    case = load_case(REPO / "scenarios" / "nominal_wr1.toml")
    chan = f"pc-{random.random()}"
    buses = [can.Bus(interface="virtual", channel=chan, receive_own_messages=False) for _ in range(3)]
    try:
        nodes = [PlantNode.from_config(b, case.scenario.plant, case.node_ids, dt_s=case.dt_s, plant_core=pc)
                 for b, pc in zip(buses[:2], ("python", "c"), strict=True)]
        assert nodes[1].core is not None and nodes[1].core.io == "python-send"
        ctl = buses[2]

        def send(arb_id: int, data: bytes) -> list[list[tuple[int, bytes]]]:
            ctl.send(can.Message(arbitration_id=arb_id, data=data, is_extended_id=False))
            res: list[list[tuple[int, bytes]]] = [[], []]
            for nd in nodes:
                nd.poll(0.0)
            while (m := ctl.recv(0.0)) is not None:
                res[0].append((m.arbitration_id, bytes(m.data)))
            return res

        for nd in nodes:
            nd.start()
        send(P.nmt.frame_id, P.nmt.pack(NMT_START, 0))
        for k in range(1, 60):
            got = send(P.sync.frame_id, P.sync.pack(k))[0]
            # both nodes answer on the same channel: each Truth/Feedback frame twice, same bytes, and
            # each answer ends with the end-of-answer marker
            assert len(got) == 18 and all(got.count(f) == 2 for f in got)
            assert got[8] == got[17] == (P.step_done.frame_id, bytes((k, 0x0F)))
            for i, nd_id in enumerate(case.node_ids):
                volt = 1.5 * (i + 1) * (-1) ** (k // 20)
                send(P.frame_id("command", nd_id), P.kinds["command"].pack(volt, k, 0))
    finally:
        for b in buses:
            b.shutdown()


def test_missing_library_is_loud(monkeypatch: pytest.MonkeyPatch, capfd: pytest.CaptureFixture[str],
                                 tmp_path: Path) -> None:
    monkeypatch.setenv("ACTUATOR_PLANT_LIB", str(tmp_path / "nope.so"))
    case = load_case(REPO / "scenarios" / "nominal_wr1.toml")
    side = _Side(case, "c", "lockstep", lambda: 0.0)
    try:
        assert side.node.core is None
        assert "WARNING: C plant core unavailable, falling back to the Python path" in capfd.readouterr().err
    finally:
        side.close()
    with pytest.raises(ValueError, match="plant core"):
        selector.select(side.node, "fortran")


def test_a_library_of_other_definitions_is_an_error(monkeypatch: pytest.MonkeyPatch) -> None:
    """A library whose plant_loop_t differs from plant_py/plant_defs.py's LoopState: a PlantError
    naming the struct at load, not a warning and a slower path."""
    from plant_py import cbind, plant_defs
    from plant_py.errors import PlantError

    class Short(ctypes.Structure):
        _fields_ = [("counter", ctypes.c_int32)]

    monkeypatch.setattr(plant_defs, "LoopState", Short)
    cbind._load.cache_clear()  # loaded (and checked) by earlier tests
    case = load_case(REPO / "scenarios" / "nominal_wr1.toml")
    try:
        with pytest.raises(PlantError, match=r"libactuator_plant.so was built from other definitions than "
                                             r"plant_py/plant_defs.py: plant_loop_t.counter is 112 in the "
                                             r"library, 0 here"):
            PairNode(case.scenario.plant, case.node_ids, dt_s=case.dt_s, plant_core="auto").close()
    finally:  # (the failed construction closed its socket pair)
        cbind._load.cache_clear()


def test_the_emulator_stops_on_a_library_without_the_definitions(c_build: Path) -> None:
    """python -m plant_py with a library built before the generated definitions (here: the law's,
    which has no plant_defs table): exit 2 and the reason, before serving anything."""
    import subprocess
    import sys

    env = {**os.environ, "ACTUATOR_PLANT_LIB": str(c_build / "libactuator_law.so")}
    r = subprocess.run([sys.executable, "-m", "plant_py", "--interface", "vcan-none", "--bustype", "virtual",
                        "--plant-core", "auto", "--idle-exit-s", "1"], capture_output=True, text=True,
                       cwd=REPO, env=env, timeout=60)
    assert r.returncode == 2, r.stderr
    assert "libactuator_law.so has no plant_defs(): built before the definitions were generated" in r.stderr


def test_cli_rejects_a_bad_plant_core() -> None:
    import os
    import subprocess
    import sys

    base = [sys.executable, "-m", "plant_py", "--interface", "vcan-none", "--bustype", "virtual"]
    r = subprocess.run(base + ["--plant-core", "fortran"], capture_output=True, text=True, cwd=REPO,
                       timeout=60)
    assert r.returncode == 2 and "--plant-core" in r.stderr
    env = dict(os.environ, PLANT_PY_CORE="fortran")
    r = subprocess.run(base, capture_output=True, text=True, cwd=REPO, env=env, timeout=60)
    assert r.returncode == 2 and "PLANT_PY_CORE" in r.stderr and "fortran" in r.stderr
