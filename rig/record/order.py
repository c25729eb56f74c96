"""Where a recording's order is not the order its frames were sent in (docs/hil.md "The recording's order").

rig_host records the bus on one more socket. Linux stamps each frame when its sender queues it
(SO_TIMESTAMPNS with the default netdev_tstamp_prequeue = 1) and delivers it to the sockets from the
CPU that sent it; frames of two senders running on two CPUs can therefore reach the recorder in
another order than they were sent, for instance a drive's Feedback(k) before the controller's
SYNC(k) that it answers, when the CPU delivering SYNC(k) is held between the drive's socket and the
recorder's (docs/reference.md §8). These functions find such places in a recording and print them,
for the lock-step comparisons (tests/lockstep_diff.py) and bench/bench_order.py.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

from protocol import protocol
from rig.record.canlog import Frame

_COUNTED = ("feedback", "command", "reference")  # the rig frames that carry their cycle's SYNC counter


def sender(cid: int) -> str:
    """Who sends this COB-ID in a rig run (the CiA 301 pre-defined connection set, docs/reference.md §8)."""
    fn, node = cid & 0x780, cid & 0x7F
    if cid in (0x000, 0x080):
        return "controller"
    if 0x680 < cid <= 0x6DF:
        return "rig_host"
    if fn in (0x180, 0x280, 0x380, 0x480, 0x580) or (fn == 0x080 and node):
        return f"drive {node}"  # TPDOs, SDO responses, EMCY
    if fn in (0x200, 0x300, 0x400, 0x500, 0x600):
        return "controller"  # RPDOs, SDO requests
    if fn == 0x700:
        return f"node {node}"  # heartbeat: a drive's, or the cia402 controller's own
    return "?"


@dataclass(frozen=True)
class Early:
    """A frame recorded before the SYNC whose counter it carries, though sent after it."""

    index: int  # position in the recording
    cycle: int  # 1-based cycle (the SYNCs recorded) of that SYNC
    cid: int
    t_ns: int
    sync_index: int
    sync_t_ns: int


def sync_positions(frames: Sequence[Frame]) -> list[int]:
    """Positions of the SYNCs with a counter (one per cycle, in recording order)."""
    sync_id = protocol().sync.frame_id
    return [i for i, (_t, cid, data, _tx) in enumerate(frames) if cid == sync_id and len(data) == 1]


def _counter(cid: int, data: bytes) -> int | None:
    p = protocol()
    cls = p.classify(cid)
    if cls is None or cls[0] not in _COUNTED:
        return None
    k = p.kinds[cls[0]]
    try:  # an end-to-end CRC byte (docs/faults.md) follows the layout: not needed for the counter
        return int(k.unpack(data[:k.length])[-2 if cls[0] == "command" else -1])
    except ValueError:
        return None


def early_frames(frames: Sequence[Frame], lookback: int = 3) -> list[Early]:
    """Counter-carrying frames that no SYNC of the last ``lookback`` before them has, recorded before
    the next SYNC with their counter, and stamped (sent) at or after that SYNC."""
    syncs = sync_positions(frames)
    out: list[Early] = []
    nxt = 0  # index into syncs of the first SYNC after position i
    for i, (t_ns, cid, data, _tx) in enumerate(frames):
        while nxt < len(syncs) and syncs[nxt] <= i:
            nxt += 1
        ctr = _counter(cid, data)
        if ctr is None or nxt >= len(syncs):
            continue
        recent = {frames[j][2][0] for j in syncs[max(0, nxt - lookback):nxt]}
        j = syncs[nxt]
        if ctr not in recent and frames[j][2][0] == ctr and t_ns >= frames[j][0]:
            out.append(Early(i, nxt + 1, cid, t_ns, j, frames[j][0]))
    return out


def inversions(frames: Sequence[Frame]) -> list[int]:
    """Positions of the frames stamped earlier than a frame recorded before them."""
    out, latest = [], None
    for i, (t_ns, _cid, _data, _tx) in enumerate(frames):
        if latest is not None and t_ns < latest:
            out.append(i)
        latest = t_ns if latest is None else max(latest, t_ns)
    return out


def window(frames: Sequence[Frame], cycle: int, before: int = 1, after: int = 1) -> tuple[int, int]:
    """[start, end) positions from SYNC(cycle - before) to the SYNC after cycle + after (1-based cycles)."""
    syncs = sync_positions(frames)
    if not syncs:
        return 0, len(frames)
    lo = syncs[max(0, min(len(syncs) - 1, cycle - 1 - before))]
    hi_k = cycle + after  # 0-based index of the SYNC that ends the window
    return lo, syncs[hi_k] if hi_k < len(syncs) else len(frames)


def format_frames(frames: Sequence[Frame], start: int, end: int, mark: frozenset[int] = frozenset()) -> str:
    """One line a frame: position, kernel time (µs after the first shown), ID, data, sender; ``!`` marks
    a frame stamped before one recorded earlier, ``<`` the positions in ``mark``."""
    if start >= end:
        return "(no frames)"
    inv = set(inversions(frames[:end]))
    t0 = frames[start][0]
    lines = []
    for i in range(start, end):
        t_ns, cid, data, _tx = frames[i]
        flag = ("!" if i in inv else " ") + ("<" if i in mark else " ")
        lines.append(f"{flag}{i:7d} {(t_ns - t0) / 1000:11.1f} us  {cid:03X} [{len(data)}] "
                     f"{data.hex(' ').upper():<23}  {sender(cid)}")
    return "\n".join(lines)


_PHASE_KINDS = ("truth", "feedback", "step_done", "reference", "command")


def cycle_phases(frames: Sequence[Frame]) -> dict[str, list[float]]:
    """Where a lock-step cycle's time goes, from the kernel's send times: for each cycle between two
    counted SYNCs, µs from SYNC(k) to the first and the last frame of each kind sent before
    SYNC(k+1) (``"feedback.first"``, ``"command.last"``, ...), and to SYNC(k+1) (``"next_sync"``).
    A kind a cycle did not send is absent from that cycle's figures. Frames are taken by kernel time,
    not recording order (see the module's docstring)."""
    p = protocol()
    sync_id = p.sync.frame_id
    by_time = sorted(frames, key=lambda f: f[0])
    out: dict[str, list[float]] = {"next_sync": []}
    t_sync: int | None = None
    seen: dict[str, list[int]] = {}

    def close(t_next: int) -> None:
        assert t_sync is not None
        out["next_sync"].append((t_next - t_sync) / 1e3)
        for kind, ts in seen.items():
            out.setdefault(f"{kind}.first", []).append((ts[0] - t_sync) / 1e3)
            out.setdefault(f"{kind}.last", []).append((ts[-1] - t_sync) / 1e3)

    for t_ns, cid, data, _tx in by_time:
        if cid == sync_id and len(data) == 1:
            if t_sync is not None:
                close(t_ns)
            t_sync, seen = t_ns, {}
            continue
        cls = p.classify(cid)
        if t_sync is not None and cls is not None and cls[0] in _PHASE_KINDS:
            seen.setdefault(cls[0], []).append(t_ns)
    return out


__all__ = ["Early", "cycle_phases", "early_frames", "format_frames", "inversions", "sender", "sync_positions",
           "window"]
