"""Per-cycle arrays from a recording in bus order: what the scorer and the reports read."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from protocol import N_CHANNELS, protocol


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

    @property
    def cycles(self) -> int:
        return len(self.sync_t_ns)


def extract_cycles(frames: Sequence[tuple[int, int, bytes, bool]], node_ids: Sequence[int],
                   lookback: int = 3) -> CycleData:
    """Per-cycle arrays from a recording in bus order.

    Feedback, commands and references carry the SYNC counter of their cycle: each is matched to
    the most recent cycle (within `lookback` SYNCs, so a frame that arrives late in real-time mode
    is still placed right) with that counter. Truth has no counter: it is sent just before the
    same node's Feedback and takes that Feedback's cycle; when that Feedback never comes (a
    dropped-feedback fault), the cycle in which it arrived.
    """
    p = protocol()
    node_to_ch = {n: i for i, n in enumerate(node_ids)}
    rows: list[dict[str, Any]] = []
    fb_c, cmd_c, truth_c, ref_c = (p.kinds[x] for x in ("feedback", "command", "truth", "reference"))
    pending_truth: dict[int, tuple[float, float, bytes, dict[str, Any]]] = {}

    def settle(ch: int) -> None:
        tr = pending_truth.pop(ch, None)
        if tr is not None and ch not in tr[3]["w"]:
            tr[3]["w"][ch], tr[3]["a"][ch] = tr[0], tr[1]

    def row_for(counter: int) -> dict[str, Any] | None:
        for r in reversed(rows[-lookback:]):
            if r["counter"] == counter:
                return r
        return None

    for t_ns, cid, data, _tx in frames:
        cls = p.classify(cid)
        if cls is None:
            continue
        kind, node = cls
        if kind == "sync":
            if len(data) == 1:
                rows.append({"t": t_ns, "counter": data[0], "counts": {}, "w": {}, "a": {}, "ref": {},
                             "u": {}, "bytes": []})
            continue
        ch = node_to_ch.get(node)
        if ch is None or not rows:
            continue
        try:
            if kind == "truth":
                w_t, a_t = truth_c.unpack(data)
                settle(ch)  # the previous one had no feedback after it (dropped): keep its cycle
                pending_truth[ch] = (w_t, a_t, data, rows[-1])
            elif kind == "feedback":
                n_counts, _status, ctr = fb_c.unpack(data)
                r = row_for(int(ctr))
                if r is None:
                    continue
                r["counts"][ch] = int(n_counts)
                r["bytes"].append(bytes([0x18, ch]) + data)
                tr = pending_truth.pop(ch, None)
                if tr is not None:
                    r["w"][ch], r["a"][ch] = tr[0], tr[1]
                    r["bytes"].append(bytes([0x28, ch]) + tr[2])
            elif kind == "command":
                volts, ctr, _flags = cmd_c.unpack(data)
                r = row_for(int(ctr))
                if r is not None and ch not in r["u"]:
                    r["u"][ch] = volts
                    r["bytes"].append(bytes([0x20, ch]) + data)
            elif kind == "reference":
                w_r, ctr = ref_c.unpack(data)
                r = row_for(int(ctr))
                if r is not None:
                    r["ref"][ch] = w_r
        except ValueError:
            continue  # malformed (wrong length): the controller and plant count these
    for ch in list(pending_truth):
        settle(ch)
    n = len(rows)
    counts = np.zeros((n, N_CHANNELS), dtype=np.int64)
    w = np.full((n, N_CHANNELS), np.nan)
    a = np.full((n, N_CHANNELS), np.nan)
    u = np.full((n, N_CHANNELS), np.nan)
    wr = np.full((n, N_CHANNELS), np.nan)
    miss = np.zeros((n, N_CHANNELS), dtype=bool)
    last = [0] * N_CHANNELS
    for i, r in enumerate(rows):
        for c in range(N_CHANNELS):
            if c in r["counts"]:
                last[c] = r["counts"][c]
            else:
                miss[i, c] = True
            counts[i, c] = last[c]
            w[i, c] = r["w"].get(c, np.nan)
            a[i, c] = r["a"].get(c, np.nan)
            wr[i, c] = r["ref"].get(c, np.nan)
            u[i, c] = r["u"].get(c, np.nan)
    return CycleData(counts=counts, w_true_rad_s=w, a_true_rad_s2=a, u_V=u, w_ref_rad_s=wr,
                     fb_missing=miss, sync_t_ns=np.array([r["t"] for r in rows], dtype=np.int64),
                     fb_bytes=[b"".join(r["bytes"]) for r in rows])
