"""Per-cycle arrays from a recording in bus order: what the scorer and the reports read."""

from __future__ import annotations

import struct
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from protocol import N_CHANNELS, protocol
from protocol.e2e import PROTECTED_KINDS
from protocol.e2e import check as e2e_check
from rig.record.canlog import Frame
from rig.record.legacy import legacy_reference_map

_COUNTED = ("feedback", "command", "reference")  # the kinds that carry the SYNC counter of their cycle

@dataclass
class CycleData:
    """Per-cycle arrays extracted from a recording; row k-1 is SYNC(k), t = (k-1)·dt."""

    counts: np.ndarray  # [K, 4] int64, NaN-free; missing -> previous value
    w_true_rad_s: np.ndarray  # [K, 4], NaN where the emulator sent no truth
    a_true_rad_s2: np.ndarray
    u_V: np.ndarray  # [K, 4] command computed for cycle k (NaN if missing)
    w_ref_rad_s: np.ndarray  # [K, 4] as sent on the bus (NaN if missing)
    fb_missing: np.ndarray  # [K, 4] bool
    sync_t_ns: np.ndarray  # [K]
    fb_bytes: list[bytes]  # per cycle: concatenated feedback+truth+command payloads, for bit-exact checks
    early_frames: int = 0  # frames recorded before the SYNC they answer, taken for it (see extract_cycles)

    @property
    def cycles(self) -> int:
        return len(self.sync_t_ns)


@dataclass
class _Cycle:
    """What one SYNC window gathered, per channel index."""

    t_ns: int
    counter: int
    counts: dict[int, int] = field(default_factory=dict)
    w: dict[int, float] = field(default_factory=dict)
    a: dict[int, float] = field(default_factory=dict)
    ref: dict[int, float] = field(default_factory=dict)
    u: dict[int, float] = field(default_factory=dict)
    raw: list[bytes] = field(default_factory=list)


class _Matcher:
    """Places each frame of a recording in its cycle (see extract_cycles)."""

    def __init__(self, node_ids: Sequence[int], lookback: int, drive_profile: str = "rig",
                 e2e: bool = False) -> None:
        p = protocol()
        self.e2e = e2e
        self.cia402 = drive_profile == "cia402"
        self.p = p
        self.node_to_ch = {n: i for i, n in enumerate(node_ids)}
        self.lookback = lookback
        self.rows: list[_Cycle] = []
        self.fb, self.cmd, self.truth, self.ref = (p.kinds[x] for x in ("feedback", "command", "truth",
                                                                        "reference"))
        # truth waiting for the same node's feedback: (w, a, payload, cycle it arrived in or None)
        self.pending_truth: dict[int, tuple[float, float, bytes, _Cycle | None]] = {}
        # frames with a counter that no recorded SYNC has yet, since the last SYNC: (t_ns, kind, ch,
        # payload, counter); the next SYNC takes those sent after it (docs/hil.md "The recording's order")
        self.early: list[tuple[int, str, int, bytes, int]] = []
        self.early_taken = 0  # how many such frames went to the SYNC they answer

    def settle(self, ch: int) -> None:
        """A truth frame whose feedback never came (a dropped feedback) keeps the cycle it arrived in."""
        tr = self.pending_truth.pop(ch, None)
        if tr is not None and tr[3] is not None and ch not in tr[3].w:
            tr[3].w[ch], tr[3].a[ch] = tr[0], tr[1]

    def row_for(self, counter: int) -> _Cycle | None:
        for r in reversed(self.rows[-self.lookback:]):
            if r.counter == counter:
                return r
        return None

    def add(self, t_ns: int, cid: int, data: bytes) -> None:
        cls = self.p.classify(cid)
        if cls is None:
            return
        kind, node = cls
        if kind == "sync":
            if len(data) == 1:
                self.rows.append(_Cycle(t_ns, data[0]))
                self._take_early()
            return
        ch = self.node_to_ch.get(node)
        if ch is None or not (self.rows or kind in _COUNTED or kind == "truth"):
            return
        if self.e2e and kind in PROTECTED_KINDS:
            plain = e2e_check(cid, data, self.p.kinds[kind].length)
            if plain is None:
                return  # a wrong CRC or length: the controller or the plant counted it (e2e_errors)
            data = plain
        try:
            self._add_kind(kind, ch, data, t_ns)
        except ValueError:
            return  # malformed (wrong length): the controller and plant count these

    def _take_early(self) -> None:
        """The SYNC just recorded takes the frames recorded before it that carry its counter and were
        sent after it (kernel time stamped at send: not before the SYNC's own); the others stay
        unmatched, as before."""
        early, self.early = self.early, []
        r = self.rows[-1]
        for t_ns, kind, ch, data, ctr in early:
            if ctr == r.counter and t_ns >= r.t_ns:
                self.early_taken += 1
                self._add_kind(kind, ch, data, t_ns)

    def _row_or_early(self, ctr: int, t_ns: int, kind: str, ch: int, data: bytes) -> _Cycle | None:
        """The cycle of a counter within the lookback, else None (and the frame waits for the next SYNC)."""
        r = self.row_for(ctr)
        if r is None:
            self.early.append((t_ns, kind, ch, data, ctr))
        return r

    def _add_kind(self, kind: str, ch: int, data: bytes, t_ns: int = 0) -> None:
        if kind == "truth":
            w_t, a_t = self.truth.unpack(data)
            self.settle(ch)  # the previous one had no feedback after it (dropped): keep its cycle
            self.pending_truth[ch] = (w_t, a_t, data, self.rows[-1] if self.rows else None)
        elif kind == "feedback":
            n_counts, _status, ctr = self.fb.unpack(data)
            r = self._row_or_early(int(ctr), t_ns, kind, ch, data)
            if r is None:
                return
            r.counts[ch] = int(n_counts)
            r.raw.append(bytes([0x18, ch]) + data)
            tr = self.pending_truth.pop(ch, None)
            if tr is not None:
                r.w[ch], r.a[ch] = tr[0], tr[1]
                r.raw.append(bytes([0x28, ch]) + tr[2])
        elif kind == "command" and self.cia402:
            if self.rows:
                self._add_cia402_command(ch, data, t_ns)
        elif kind == "command":
            volts, ctr, _flags = self.cmd.unpack(data)
            r = self._row_or_early(int(ctr), t_ns, kind, ch, data)
            if r is not None and ch not in r.u:
                r.u[ch] = volts
                r.raw.append(bytes([0x20, ch]) + data)
        elif kind == "reference":
            w_r, ctr = self.ref.unpack(data)
            r = self._row_or_early(int(ctr), t_ns, kind, ch, data)
            if r is not None:
                r.ref[ch] = w_r


    def _add_cia402_command(self, ch: int, data: bytes, t_ns: int) -> None:
        """cia402 RPDO: controlword + 0x2010 (mV, 6 bytes; CST's 4 bytes carry a torque, not a
        voltage: u stays NaN). No counter: the command belongs to the cycle of the last SYNC sent
        before it, by kernel time (within the lookback; the last SYNC recorded when none is)."""
        r = next((x for x in reversed(self.rows[-self.lookback:]) if x.t_ns <= t_ns), self.rows[-1])
        if len(data) == 6 and ch not in r.u:
            r.u[ch] = struct.unpack("<Hi", data)[1] * 0.001
            r.raw.append(bytes([0x20, ch]) + data)


def _arrays(rows: list[_Cycle], early_frames: int = 0) -> CycleData:
    n = len(rows)
    counts = np.zeros((n, N_CHANNELS), dtype=np.int64)
    w, a, u, wr = (np.full((n, N_CHANNELS), np.nan) for _ in range(4))
    miss = np.zeros((n, N_CHANNELS), dtype=bool)
    last = [0] * N_CHANNELS
    for i, r in enumerate(rows):
        for c in range(N_CHANNELS):
            if c in r.counts:
                last[c] = r.counts[c]
            else:
                miss[i, c] = True
            counts[i, c] = last[c]
            w[i, c] = r.w.get(c, np.nan)
            a[i, c] = r.a.get(c, np.nan)
            wr[i, c] = r.ref.get(c, np.nan)
            u[i, c] = r.u.get(c, np.nan)
    return CycleData(counts=counts, w_true_rad_s=w, a_true_rad_s2=a, u_V=u, w_ref_rad_s=wr,
                     fb_missing=miss, sync_t_ns=np.array([r.t_ns for r in rows], dtype=np.int64),
                     fb_bytes=[b"".join(r.raw) for r in rows], early_frames=early_frames)


def extract_cycles(frames: Sequence[Frame], node_ids: Sequence[int], lookback: int = 3,
                   drive_profile: str = "rig", e2e: bool = False) -> CycleData:
    """Per-cycle arrays from a recording in bus order.

    Feedback, commands and references carry the SYNC counter of their cycle: each is matched to
    the most recent cycle (within `lookback` SYNCs, so a frame that arrives late in real-time mode
    is still placed right) with that counter. Truth has no counter: it is sent just before the
    same node's Feedback and takes that Feedback's cycle; when that Feedback never comes (a
    dropped-feedback fault), the cycle in which it arrived. A frame with a counter can be recorded
    *before* the SYNC it answers (the recorder is one more socket, and Linux delivers each sender's
    frames to it from that sender's CPU: docs/hil.md "The recording's order"): one that no SYNC
    within the lookback has waits for the next SYNC, which takes it when it carries that counter
    and its kernel time is not before the SYNC's (it was sent after the SYNC). A cia402 RPDO has no
    counter: it goes to the last SYNC sent before it, by kernel time. A recording made before the
    references moved to 0x680 + node has them read from 0x300 + node (rig.record.legacy).
    ``e2e``: Command and Feedback carry the CRC byte (protocol/e2e.py); one that fails is dropped.
    """
    m = _Matcher(node_ids, lookback, drive_profile, e2e)
    old_refs = legacy_reference_map(frames, node_ids)
    for t_ns, cid, data, _tx in frames:
        m.add(t_ns, old_refs.get(cid, cid), data)
    for ch in list(m.pending_truth):
        m.settle(ch)
    return _arrays(m.rows, m.early_taken)
