"""The plant as CANopen drive nodes on a bus it is given (docs/architecture.md, SPEC §6).

One node per channel. Start-up: boot-up frame per node, heartbeat every second (wall clock),
pre-operational until NMT start. Cycle: on SYNC(k) the physics advances to the SYNC instant,
scheduled events are applied, encoders are latched, Truth(k) and then Feedback(k) go out for
every operational node (Truth first keeps it inside cycle k's window for every listener), and from
this instant each channel applies the command received for cycle
k-1 (zero-order hold). A missing command holds the last voltage and sets FB_CMD_MISSING in the
next feedback.

Two I/O paths share one decoder (``_handle(arb_id, data)``): on a python-can ``SocketcanBus`` the
node reads and writes ``struct can_frame`` on ``bus.socket`` directly (python-can's per-frame
``Bus.recv`` path managed 380 cycles/s in the target VM against 2970 raw, SPEC §7); on any other
bus (the ``virtual`` bus of the tests) it uses ``bus.recv`` / ``bus.send``.
"""

from __future__ import annotations

import errno
import math
import select
import socket
import struct
import sys
import threading
import time
from collections.abc import Callable, Sequence
from typing import Any

import can

from plant_py.config import PlantConfig, PlantEvent, PlantFault
from plant_py.errors import PlantError
from plant_py.model import Plant
from protocol import (
    CMD_SHUTDOWN,
    FB_CMD_MISSING,
    FB_FAULT,
    FB_LOWER_STOP,
    FB_STUCK,
    FB_UPPER_STOP,
    HB_BOOTUP,
    HB_OPERATIONAL,
    HB_PREOP,
    HB_STOPPED,
    NMT_PREOP,
    NMT_START,
    NMT_STOP,
    SYNC_COUNTER_MAX,
    Protocol,
    protocol,
)

try:  # python-can imports it everywhere, but keep the node usable if a build lacks it
    from can.interfaces.socketcan import SocketcanBus
except ImportError:  # pragma: no cover
    SocketcanBus = None  # type: ignore[assignment,misc]

NMT_RESET_NODE = 0x81
NMT_RESET_COMM = 0x82
MODES = ("lockstep", "realtime")
_CAN_FRAME = struct.Struct("=IB3x8s")  # struct can_frame (linux/can.h)
_CAN_EFF_FLAG = 0x80000000
_CAN_RTR_FLAG = 0x40000000
_CAN_ERR_FLAG = 0x20000000
_CAN_EFF_MASK = 0x1FFFFFFF
_CAN_SFF_MASK = 0x7FF
_EVENT_TOL_S = 1e-9  # plant time is a float sum of dt: 150 x 0.02 may land a hair below 3.0
_POLL_S = 0.1  # longest wait before the stop event / idle timer are looked at again


def _wrap_i32(v: int) -> int:
    return ((v + (1 << 31)) & 0xFFFFFFFF) - (1 << 31)


def _prev_counter(k: int) -> int:
    return SYNC_COUNTER_MAX if k <= 1 else k - 1


class PlantNode:
    """Drive nodes (one per channel) around a Plant, on a python-can bus the caller owns."""

    def __init__(self, bus: can.BusABC, plant: Plant, nodes: Sequence[int] = (1, 2, 3, 4),
                 mode: str = "lockstep", dt_s: float = 0.02, events: Sequence[PlantEvent] = (),
                 faults: Sequence[PlantFault] = (), heartbeat_s: float = 1.0,
                 clock: Callable[[], float] = time.monotonic, raw: bool | None = None,
                 proto: Protocol | None = None) -> None:
        if mode not in MODES:
            raise PlantError(f"mode: must be one of {', '.join(MODES)} (got {mode!r})", field="mode")
        if not (math.isfinite(dt_s) and dt_s > 0):
            raise PlantError(f"dt_s: must be > 0 (got {dt_s!r})", field="dt_s")
        if len(nodes) != plant.n_channels:
            raise PlantError(f"nodes: {plant.n_channels} node IDs expected (got {len(nodes)})", field="nodes")
        if len(set(nodes)) != len(nodes) or not all(1 <= n <= 127 for n in nodes):
            raise PlantError(f"nodes: distinct IDs in 1..127 expected (got {list(nodes)})", field="nodes")
        self.bus = bus
        self.plant = plant
        self.nodes = tuple(nodes)
        self.mode = mode
        self.dt_s = float(dt_s)
        self.heartbeat_s = heartbeat_s
        self.clock = clock
        self.p = proto or protocol()
        n = len(nodes)
        self._events = sorted(events, key=lambda e: e.t_s)
        self._next_event = 0
        self._faults = list(faults)

        p = self.p
        self._fb_codec = p.kinds["feedback"]
        self._truth_codec = p.kinds["truth"]
        self._cmd_codec = p.kinds["command"]
        self._volt_scale = self._cmd_codec.scales[0]  # V per LSB, from the DBC
        self._truth_lims = (self._truth_codec.mins, self._truth_codec.maxs)
        self._fb_ids = [p.frame_id("feedback", nd) for nd in nodes]
        self._truth_ids = [p.frame_id("truth", nd) for nd in nodes]
        self._hb_ids = [p.frame_id("heartbeat", nd) for nd in nodes]
        self._cmd_index = {p.frame_id("command", nd): i for i, nd in enumerate(nodes)}
        self._cmd_base = p.bases["command"]
        self._sync_id = p.sync.frame_id
        self._nmt_id = p.nmt.frame_id
        self._unknown_id = next(cid for cid in range(0x7FF, 0, -1) if p.classify(cid) is None)
        # Whole struct can_frame in one pack (header + DBC payload + padding): the per-frame cost is
        # what limits lock-step speed in the emulated VM. The payload layout is the DBC's; "=" is
        # native order, so this is only used on little-endian hosts (the DBC is little-endian).
        self._fast_frames = sys.byteorder == "little"
        self._fb_frame = struct.Struct("=IB3x" + self._fb_codec.fmt.format.lstrip("<=")
                                       + "x" * (8 - self._fb_codec.length))
        self._truth_frame = struct.Struct("=IB3x" + self._truth_codec.fmt.format.lstrip("<=")
                                          + "x" * (8 - self._truth_codec.length))

        self.nmt_state = [HB_PREOP] * n
        self.applied_V = [0.0] * n  # voltage applied from the last SYNC on
        self._pending_V: list[float | None] = [None] * n  # command received for the current cycle
        self._cmd_missing = [False] * n
        self._frozen: list[int | None] = [None] * n
        self._counter: int | None = None  # counter of the last SYNC processed
        self._t_last_sync: float | None = None
        self._started = False
        self._next_hb = 0.0
        self.last_rx = clock()
        self._t0 = clock()

        self.stats: dict[str, Any] = {
            "syncs": 0, "sync_gaps": 0, "sync_duplicates": 0, "missing_commands": [0] * n,
            "stale_commands": 0, "commands": 0, "commands_not_operational": 0, "unknown_node_commands": 0,
            "malformed_frames": 0, "unknown_ids": 0, "nmt_commands": 0, "events_applied": 0,
            "faults_active": 0, "fault_cycles": {}, "frames_sent": 0, "frames_received": 0,
            "tx_errors": 0,
        }

        if raw is None:
            raw = SocketcanBus is not None and isinstance(bus, SocketcanBus)
        self.raw = bool(raw)
        self._sock: socket.socket | None = None
        if self.raw:
            self._sock = bus.socket  # type: ignore[attr-defined]
            self._set_kernel_filters()

    @classmethod
    def from_config(cls, bus: can.BusABC, cfg: PlantConfig, nodes: Sequence[int] = (1, 2, 3, 4),
                    integrator: str | None = None, **kw: Any) -> PlantNode:
        """Node for the first len(nodes) channels of a scenario's plant section."""
        if not 1 <= len(nodes) <= len(cfg.channels):
            raise PlantError(f"nodes: 1..{len(cfg.channels)} node IDs expected (got {len(nodes)})",
                             field="nodes")
        plant = Plant(cfg.channels[:len(nodes)], integrator or cfg.integrator)
        n = len(nodes)
        events = [e for e in cfg.events if any(c <= n for c in e.channels)]
        faults = [f for f in cfg.faults if any(c <= n for c in f.channels)]
        return cls(bus, plant, nodes, events=events, faults=faults, **kw)

    # -- I/O ------------------------------------------------------------------------------------

    def _set_kernel_filters(self) -> None:
        """Let through everything except the per-node kinds this node never consumes.

        Unknown IDs still arrive (and are counted); the 4 references, and other nodes' feedback,
        truth, heartbeats and EMCYs per cycle do not wake the process. Blocks are 0x80 wide
        (one function code), derived from the protocol's bases.
        """
        p = self.p
        drop = {p.bases[k] for k in ("feedback", "truth", "reference", "heartbeat", "emcy")}
        if any(b % 0x80 for b in drop) or p.bases["command"] in drop:
            return  # layout this scheme cannot express: keep everything, the decoder ignores it
        filters: list[dict[str, Any]] = [{"can_id": b, "can_mask": 0x780, "extended": False}
                                         for b in range(0, 0x800, 0x80) if b not in drop]
        filters.append({"can_id": self._sync_id, "can_mask": _CAN_SFF_MASK, "extended": False})
        filters.append({"can_id": 0, "can_mask": 0, "extended": True})  # every 29-bit frame: unknown
        self.bus.set_filters(filters)  # type: ignore[arg-type]

    def _send(self, arb_id: int, data: bytes) -> None:
        if self._sock is not None:
            frame = _CAN_FRAME.pack(arb_id, len(data), data)
            for attempt in range(20):
                try:
                    self._sock.send(frame)
                    break
                except OSError as exc:
                    # ENOBUFS: the interface queue is full for a moment; anything else is final
                    if exc.errno != errno.ENOBUFS or attempt == 19:
                        self.stats["tx_errors"] += 1
                        return
                    time.sleep(1e-4)
        else:
            try:
                self.bus.send(can.Message(arbitration_id=arb_id, data=data, is_extended_id=False))
            except can.CanError:
                self.stats["tx_errors"] += 1
                return
        self.stats["frames_sent"] += 1

    def poll(self, timeout_s: float = 0.0) -> int:
        """Wait up to timeout_s for a frame, then handle every frame already queued.

        Sends heartbeats when due. Returns the number of frames handled.
        """
        if not self._started:
            self.start()
        self._heartbeat_if_due()
        n = 0
        if self._sock is not None:
            sock = self._sock
            if timeout_s > 0:
                r, _, _ = select.select([sock], [], [], timeout_s)
                if not r:
                    return 0
            while True:
                try:
                    raw = sock.recv(16, socket.MSG_DONTWAIT)
                except (BlockingIOError, InterruptedError):
                    break
                n += 1
                if len(raw) != 16:
                    self.stats["malformed_frames"] += 1
                    continue
                can_id, dlc, data = _CAN_FRAME.unpack(raw)
                if can_id & (_CAN_RTR_FLAG | _CAN_ERR_FLAG) or dlc > 8:
                    self.stats["malformed_frames"] += 1
                    continue
                self._handle(can_id & (_CAN_EFF_FLAG | _CAN_EFF_MASK), data[:dlc])
        else:
            msg = self.bus.recv(timeout_s)
            while msg is not None:
                n += 1
                if msg.is_remote_frame or msg.is_error_frame or msg.is_fd and len(msg.data) > 8:
                    self.stats["malformed_frames"] += 1
                else:
                    aid = msg.arbitration_id | (_CAN_EFF_FLAG if msg.is_extended_id else 0)
                    self._handle(aid, bytes(msg.data))
                msg = self.bus.recv(0.0)
        if n:
            self.stats["frames_received"] += n
            self.last_rx = self.clock()
        return n

    def start(self) -> None:
        """Send the boot-up frame of every node; the first heartbeat follows heartbeat_s later."""
        self._started = True
        for i in range(len(self.nodes)):
            if not self._silenced(i):
                self._send(self._hb_ids[i], bytes([HB_BOOTUP]))
        self._next_hb = self.clock() + self.heartbeat_s

    def run(self, stop_event: threading.Event | None = None,
            idle_exit_s: float | None = None) -> dict[str, Any]:
        """Serve the bus until stop_event is set or nothing was received for idle_exit_s."""
        if not self._started:
            self.start()
        while stop_event is None or not stop_event.is_set():
            now = self.clock()
            wait = min(_POLL_S, max(0.0, self._next_hb - now))
            if idle_exit_s is not None:
                left = self.last_rx + idle_exit_s - now
                if left <= 0:
                    break
                wait = min(wait, left)
            self.poll(wait)
        return self.get_stats()

    def get_stats(self) -> dict[str, Any]:
        s = dict(self.stats)
        s["missing_commands"] = list(self.stats["missing_commands"])
        s["fault_cycles"] = dict(self.stats["fault_cycles"])
        s.update(wall_s=round(self.clock() - self._t0, 6), t_plant_s=round(self.plant.t_s, 9),
                 mode=self.mode, integrator=self.plant.integrator,
                 io="raw-socket" if self.raw else "python-can",
                 nodes=list(self.nodes), nmt_state=list(self.nmt_state))
        return s

    # -- protocol -------------------------------------------------------------------------------

    def _heartbeat_if_due(self) -> None:
        now = self.clock()
        if now < self._next_hb:
            return
        # catch up without a burst if the process was stalled
        self._next_hb = max(self._next_hb + self.heartbeat_s, now + 0.5 * self.heartbeat_s)
        for i, st in enumerate(self.nmt_state):
            if not self._silenced(i):
                self._send(self._hb_ids[i], bytes([st]))

    def _handle(self, arb_id: int, data: bytes) -> None:
        """Decode one frame (11-bit ID, or 29-bit with the EFF flag set). Never raises on content."""
        cmd_i = self._cmd_index.get(arb_id)
        if cmd_i is not None:
            self._on_command(cmd_i, data)
        elif arb_id == self._sync_id:
            if len(data) != 1 or not 1 <= data[0] <= SYNC_COUNTER_MAX:
                self.stats["malformed_frames"] += 1
            else:
                self._on_sync(data[0])
        elif arb_id == self._nmt_id:
            self._on_nmt(data)
        elif arb_id & _CAN_EFF_FLAG:
            self.stats["unknown_ids"] += 1
        else:
            kind = self.p.classify(arb_id)
            if kind is None:
                self.stats["unknown_ids"] += 1
            elif kind[0] == "command":
                self.stats["unknown_node_commands"] += 1  # another node's drive: not ours
            # other kinds (references, other nodes' feedback, ...) are traffic we do not consume

    def _on_command(self, i: int, data: bytes) -> None:
        c = self._cmd_codec
        if len(data) != c.length:
            self.stats["malformed_frames"] += 1
            return
        raw_v, counter, flags = c.fmt.unpack(data)
        if self.nmt_state[i] != HB_OPERATIONAL:
            self.stats["commands_not_operational"] += 1
            return
        if counter != self._counter:
            self.stats["stale_commands"] += 1
            return
        self.stats["commands"] += 1
        self._pending_V[i] = 0.0 if flags & CMD_SHUTDOWN else raw_v * self._volt_scale

    def _on_nmt(self, data: bytes) -> None:
        if len(data) != 2:
            self.stats["malformed_frames"] += 1
            return
        cmd, target = data[0], data[1]
        idx = [i for i, nd in enumerate(self.nodes) if target in (0, nd)]
        if not idx:
            return  # addressed to another node
        new = {NMT_START: HB_OPERATIONAL, NMT_STOP: HB_STOPPED, NMT_PREOP: HB_PREOP,
               NMT_RESET_NODE: HB_PREOP, NMT_RESET_COMM: HB_PREOP}.get(cmd)
        if new is None:
            self.stats["malformed_frames"] += 1
            return
        self.stats["nmt_commands"] += 1
        for i in idx:
            if new != HB_OPERATIONAL:
                self.applied_V[i] = 0.0  # a drive that is not operational does not drive the motor
            self._pending_V[i] = None
            self.nmt_state[i] = new
            if cmd in (NMT_RESET_NODE, NMT_RESET_COMM):
                self._cmd_missing[i] = False
                if not self._silenced(i):
                    self._send(self._hb_ids[i], bytes([HB_BOOTUP]))

    def _apply_events(self) -> None:
        ev = self._events
        t = self.plant.t_s + _EVENT_TOL_S
        n = self.plant.n_channels
        while self._next_event < len(ev) and ev[self._next_event].t_s <= t:
            e = ev[self._next_event]
            for ch in e.channels:
                if ch <= n:
                    self.plant.set_params(ch - 1, **e.changes)
            self._next_event += 1
            self.stats["events_applied"] += 1

    def _silenced(self, i: int) -> bool:
        t = self.plant.t_s
        ch = i + 1
        return any(f.kind == "silence" and ch in f.channels and f.active(t) for f in self._faults)

    def _on_sync(self, k: int) -> None:
        now = self.clock()
        plant = self.plant
        prev = self._counter
        if prev is not None:
            if k == prev:
                self.stats["sync_duplicates"] += 1
                return
            gap = (k - prev - 1) % SYNC_COUNTER_MAX + 1
            self.stats["sync_gaps"] += gap - 1
            volts = self.applied_V
            if self.mode == "lockstep":
                for _ in range(gap):  # dt per SYNC, one plant step each: bit-identical to stepping Plant
                    plant.step(self.dt_s, volts)
                    if self._next_event < len(self._events):
                        self._apply_events()
            else:
                assert self._t_last_sync is not None
                plant.step(max(0.0, now - self._t_last_sync), volts)
                if self._next_event < len(self._events):
                    self._apply_events()
        elif self._next_event < len(self._events):
            self._apply_events()  # events at t = 0
        self._counter = k
        self._t_last_sync = now
        self.stats["syncs"] += 1

        if self._faults or self._sock is None or not self._fast_frames:
            self._emit_general(k)
        else:
            self._emit_fast(k)
        self._zoh_switch(k, prev)

    def _emit_fast(self, k: int) -> None:
        """Truth(k) then Feedback(k) for every operational node: no faults configured, raw socket."""
        plant = self.plant
        counts = plant.counts()
        states = plant.states
        ops = self.nmt_state
        (wlo, alo), (whi, ahi) = self._truth_lims
        tr_pack, tr_len, tr_ids = self._truth_frame.pack, self._truth_codec.length, self._truth_ids
        fb_pack, fb_len, fb_ids = self._fb_frame.pack, self._fb_codec.length, self._fb_ids
        frames = []
        for i, st in enumerate(states):
            if ops[i] == HB_OPERATIONAL:
                frames.append(tr_pack(tr_ids[i], tr_len, min(max(st.w_rad_s, wlo), whi),
                                      min(max(st.accel_rad_s2, alo), ahi)))
        for i, st in enumerate(states):
            if ops[i] != HB_OPERATIONAL:
                continue
            status = FB_CMD_MISSING if self._cmd_missing[i] else 0
            if st.at_stop:
                status |= FB_UPPER_STOP if st.at_stop > 0 else FB_LOWER_STOP
            if st.stuck:
                status |= FB_STUCK
            frames.append(fb_pack(fb_ids[i], fb_len, _wrap_i32(counts[i]), status, k))
        send = self._sock.send  # type: ignore[union-attr]
        sent = 0
        for fr in frames:
            try:
                send(fr)
                sent += 1
            except OSError:
                can_id, dlc, data = _CAN_FRAME.unpack(fr)
                self._send(can_id, data[:dlc])  # the retrying path counts its own result
        self.stats["frames_sent"] += sent

    def _emit_general(self, k: int) -> None:
        """Truth(k) then Feedback(k), with fault injection."""
        plant = self.plant
        n = len(self.nodes)
        active: list[list[PlantFault]] = [[] for _ in range(n)]
        if self._faults:
            t = plant.t_s
            for f in self._faults:
                if f.active(t):
                    for ch in f.channels:
                        if ch <= n:
                            active[ch - 1].append(f)
                            fc = self.stats["fault_cycles"]
                            fc[f.kind] = fc.get(f.kind, 0) + 1
                            self.stats["faults_active"] += 1
        counts = plant.counts()
        states = plant.states
        send = self._send
        pack_fb = self._fb_codec.fmt.pack
        operational = [st == HB_OPERATIONAL for st in self.nmt_state]
        silent = [any(f.kind == "silence" for f in a) for a in active]
        # Truth(k) goes out before Feedback(k): the controller sends SYNC(k+1) only after it has every
        # Feedback(k), and the bus keeps one sender's frames in order, so every listener sees Truth(k)
        # inside cycle k's window (after SYNC(k), before SYNC(k+1)).
        pack_tr = self._truth_codec.fmt.pack
        (wlo, alo), (whi, ahi) = self._truth_lims
        for i in range(n):
            if not operational[i] or silent[i]:
                continue
            st = states[i]
            send(self._truth_ids[i], pack_tr(min(max(st.w_rad_s, wlo), whi),
                                             min(max(st.accel_rad_s2, alo), ahi)))

        for i in range(n):
            if not operational[i] or silent[i]:
                continue
            c = counts[i]
            a = active[i]
            status = 0
            if a:
                status |= FB_FAULT
                for f in a:
                    if f.kind == "freeze_encoder":
                        if self._frozen[i] is None:
                            self._frozen[i] = c
                        c = self._frozen[i]  # type: ignore[assignment]
                    elif f.kind == "encoder_glitch":
                        c += f.counts
                    elif f.kind == "malformed_frames":
                        send(self._fb_ids[i], b"\x00\x00\x00")  # wrong DLC on a feedback ID
                        send(self._unknown_id, b"\xde\xad")
                if not any(f.kind == "freeze_encoder" for f in a):
                    self._frozen[i] = None
                if any(f.kind == "drop_feedback" for f in a):
                    continue
            else:
                self._frozen[i] = None
            st = states[i]
            if st.at_stop:
                status |= FB_UPPER_STOP if st.at_stop > 0 else FB_LOWER_STOP
            if st.stuck:
                status |= FB_STUCK
            if self._cmd_missing[i]:
                status |= FB_CMD_MISSING
            send(self._fb_ids[i], pack_fb(_wrap_i32(c), status, k))

    def _zoh_switch(self, k: int, prev: int | None) -> None:
        """From this SYNC on, each channel applies the command for cycle k-1 (zero-order hold)."""
        want = _prev_counter(k)
        missing = self.stats["missing_commands"]
        for i, state in enumerate(self.nmt_state):
            if state != HB_OPERATIONAL:
                self._pending_V[i] = None
                self._cmd_missing[i] = False
                continue
            v = self._pending_V[i]
            if v is not None and prev == want:
                self.applied_V[i] = v
                self._cmd_missing[i] = False
            elif prev is not None:
                missing[i] += 1  # hold the last voltage
                self._cmd_missing[i] = True
            self._pending_V[i] = None
