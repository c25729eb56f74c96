"""`rig replay LOG`: play one side of a recorded bus back onto an interface, and score what the
other side (the controller) does against the recording.

Sides (by COB-ID, docs/architecture.md):

* ``drives``     Feedback 0x180+n, Truth 0x280+n, Heartbeat 0x700+n, EMCY 0x080+n
* ``host``       Reference 0x680+n (what rig_host sends)
* ``controller`` SYNC 0x080, NMT 0x000, Command 0x200+n

Timing: ``recorded`` sends every selected frame at its recorded offset from the first one
(divided by ``speed``), open loop; ``sync`` (default, for a lock-step controller) sends the
frames recorded before the first SYNC at once (boot-up, heartbeats; the heartbeats are repeated
every second until a SYNC comes), then, on the n-th SYNC seen on the bus, the frames that followed
the n-th SYNC in the recording. Everything heard on the bus is recorded; the controller's commands
are then compared cycle by cycle with the recorded ones.

The pure parts (:func:`side_of`, :func:`select_frames`, :func:`schedule`, :func:`by_cycle`,
:func:`compare_commands`) are unit-tested; :func:`replay` runs on any python-can bus (the tests use
python-can's virtual interface; the HIL test a real vcan with the C controller).
"""

from __future__ import annotations

import math
import time
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field

import numpy as np

from protocol import HB_BOOTUP, protocol
from rig.errors import ConfigError

Frame = tuple[int, int, bytes, bool]
SIDES = ("drives", "host", "controller")
_KIND_SIDE = {
    "feedback": "drives",
    "truth": "drives",
    "heartbeat": "drives",
    "emcy": "drives",
    "reference": "host",
    "sync": "controller",
    "step_done": "drives",  # the emulator's end-of-answer marker
    "nmt": "controller",
    "command": "controller",
}


def side_of(can_id: int) -> str | None:
    """Which side of the rig's bus sends this ID (None: not the rig's protocol)."""
    cls = protocol().classify(can_id)
    return None if cls is None else _KIND_SIDE.get(cls[0])


def parse_sides(text: str) -> frozenset[str]:
    sides = frozenset(s.strip() for s in text.split(",") if s.strip())
    bad = sides - set(SIDES)
    if not sides or bad:
        raise ConfigError(
            f"--side: {', '.join(sorted(bad)) or text!r} is not a side (known: {', '.join(SIDES)})"
        )
    return sides


def select_frames(frames: Iterable[Frame], sides: frozenset[str]) -> list[Frame]:
    return [f for f in frames if side_of(f[1]) in sides]


def schedule(frames: Sequence[Frame], speed: float = 1.0) -> list[tuple[float, int, bytes]]:
    """(offset s from the first frame, id, data), offsets non-decreasing, scaled by 1/speed."""
    if speed <= 0 or not math.isfinite(speed):
        raise ConfigError(f"--speed must be > 0 (got {speed})")
    if not frames:
        return []
    t0 = frames[0][0]
    out = []
    last = 0.0
    for t, cid, data, _tx in frames:
        off = max(last, (t - t0) / 1e9 / speed)
        out.append((off, cid, data))
        last = off
    return out


def by_cycle(frames: Sequence[Frame], sides: frozenset[str]) -> tuple[list[Frame], list[list[Frame]]]:
    """(frames of the sides before the first SYNC, per SYNC of the recording the frames after it)."""
    sync_id = protocol().sync.frame_id
    pre: list[Frame] = []
    cycles: list[list[Frame]] = []
    for f in frames:
        if f[1] == sync_id and len(f[2]) == 1:
            cycles.append([])
            if "controller" in sides:
                cycles[-1].append(f)
            continue
        if side_of(f[1]) not in sides:
            continue
        (cycles[-1] if cycles else pre).append(f)
    return pre, cycles


@dataclass
class CommandComparison:
    cycles: int  # compared (present in both)
    max_abs_dV: list[float]  # per channel
    rms_dV: list[float]
    equal: list[int]  # cycles whose command is the same to the mV
    missing: list[int]  # recorded command, none in the replay

    def lines(self) -> list[str]:
        out = [
            f"commands compared over {self.cycles} cycles (replay vs recording):",
            "  ch  max|du| V   rms du V   equal   missing",
        ]
        for c in range(len(self.max_abs_dV)):
            out.append(
                f"  {c + 1:>2} {self.max_abs_dV[c]:>10.4g} {self.rms_dV[c]:>10.4g} {self.equal[c]:>7} "
                f"{self.missing[c]:>9}"
            )
        return out

    @property
    def identical(self) -> bool:
        return self.cycles > 0 and all(e == self.cycles for e in self.equal)


def compare_commands(
    recorded: Sequence[Frame], replayed: Sequence[Frame], node_ids: Sequence[int] = (1, 2, 3, 4)
) -> CommandComparison:
    from rig.record.extract import extract_cycles

    a = extract_cycles(list(recorded), node_ids).u_V
    b = extract_cycles(list(replayed), node_ids).u_V
    n = min(len(a), len(b))
    a, b = a[:n], b[:n]
    d = np.abs(a - b)
    both = np.isfinite(d)
    mx, rms, eq, miss = [], [], [], []
    for c in range(a.shape[1]):
        dc = d[both[:, c], c]
        mx.append(float(dc.max()) if dc.size else math.nan)
        rms.append(float(np.sqrt(np.mean(dc**2))) if dc.size else math.nan)
        eq.append(int(np.sum(dc < 5e-4)))
        miss.append(int(np.sum(np.isfinite(a[:, c]) & ~np.isfinite(b[:, c]))))
    return CommandComparison(n, mx, rms, eq, miss)


@dataclass
class ReplayResult:
    sent: int
    heard: list[Frame] = field(default_factory=list)
    cycles_played: int = 0
    timed_out: bool = False

    def bus_frames(self, sent_frames: Sequence[Frame]) -> list[Frame]:
        return sorted([*self.heard, *sent_frames], key=lambda f: f[0])


def _msg(cid: int, data: bytes) -> object:
    import can

    return can.Message(arbitration_id=cid, data=data, is_extended_id=False)


def replay(
    bus: object,
    frames: Sequence[Frame],
    sides: frozenset[str] = frozenset({"drives"}),
    timing: str = "sync",
    speed: float = 1.0,
    timeout_s: float = 5.0,
    sent_log: list[Frame] | None = None,
) -> ReplayResult:
    """Play the sides' frames of a recording onto a python-can bus; returns what was heard."""
    import can

    assert isinstance(bus, can.BusABC)
    res = ReplayResult(sent=0)
    log = sent_log if sent_log is not None else []

    def send(cid: int, data: bytes) -> None:
        bus.send(_msg(cid, data))  # type: ignore[arg-type]
        log.append((time.time_ns(), cid, data, True))
        res.sent += 1

    def hear(timeout: float) -> can.Message | None:
        m = bus.recv(timeout)
        if m is not None and not m.is_error_frame:
            res.heard.append((int(m.timestamp * 1e9), m.arbitration_id, bytes(m.data), False))
        return m

    if timing == "recorded":
        t_start = time.monotonic()
        for off, cid, data in schedule(select_frames(frames, sides), speed):
            while (wait := t_start + off - time.monotonic()) > 0:
                hear(min(wait, 0.01))
            send(cid, data)
        end = time.monotonic() + 0.2
        while time.monotonic() < end:
            hear(0.02)
        return res
    if timing != "sync":
        raise ConfigError(f"--timing must be 'sync' or 'recorded' (got {timing!r})")
    sync_id = protocol().sync.frame_id
    pre, cycles = by_cycle(frames, sides)
    hb_base = protocol().bases["heartbeat"]
    for _t, cid, data, _tx in pre:
        send(cid, data)
    heartbeats = {
        cid: (bytes([0x7F]) if data == bytes([HB_BOOTUP]) else data)
        for _t, cid, data, _tx in pre
        if 1 <= cid - hb_base <= 127
    }
    next_hb = time.monotonic() + 1.0
    deadline = time.monotonic() + timeout_s
    while res.cycles_played < len(cycles):
        m = hear(0.02)
        now = time.monotonic()
        if m is not None and m.arbitration_id == sync_id and len(m.data) == 1:
            for _t, cid, data, _tx in cycles[res.cycles_played]:
                if cid != sync_id:
                    send(cid, data)
            res.cycles_played += 1
            deadline = now + timeout_s
        elif now > deadline:
            res.timed_out = True
            break
        if now >= next_hb and res.cycles_played == 0:
            for cid, data in heartbeats.items():
                send(cid, data)
            next_hb = now + 1.0
    end = time.monotonic() + 0.2
    while time.monotonic() < end:
        hear(0.02)
    return res
