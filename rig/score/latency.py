"""The latency chain of a run, from the recording's kernel receive timestamps (docs/realtime.md).

rig_host records every frame with SO_TIMESTAMPNS; on vcan a frame is timestamped when the sender
writes it, so the differences below are the bus's own view of the cycle k (docs/reference.md §6):

* SYNC(k) → Feedback(k) of each channel, and → the last Feedback(k) of the four;
* SYNC(k) → Command(k) of each channel;
* SYNC(k) → the instant Command(k) is applied: by the zero-order-hold contract, the next SYNC
  (SYNC(k+1)) when the command came before it; a command that came after SYNC(k+1) is *late* (the
  plant holds the last voltage and counts it missing);
* per channel: feedback *late* (it came after the controller had sent Command(k) without it, at the
  half-period deadline) and *missing* (never came), command late and missing;
* real-time runs: the SYNC period and each SYNC's lateness against its grid point, relative to the
  best-placed SYNC of the run (an offset-free estimate of the timer's wake-up latency, the figure
  cyclictest measures), the late SYNCs (later than half a period: the plant then integrates the
  longer interval, see docs/realtime.md) and the skipped grid points (the controller's overruns).

Figures are nearest-rank p50 / p99 and max, in µs (the controller's statistics use the same rule).
Frames are (t_ns, can_id, payload, sent-by-host) tuples as rig.record.canlog gives them.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from protocol import N_CHANNELS, protocol

FloatArray = npt.NDArray[np.float64]
FrameT = tuple[int, int, bytes, bool]
LOOKBACK = 3  # a late frame is placed in the most recent cycle with its counter among the last 3


@dataclass
class ChainArrays:
    """Per cycle (row k-1 = SYNC(k)), in ns relative to that SYNC; NaN where the frame never came."""

    sync_t_ns: npt.NDArray[np.int64]  # [K]
    feedback: FloatArray  # [K, 4]
    command: FloatArray  # [K, 4]

    @property
    def cycles(self) -> int:
        return len(self.sync_t_ns)


def chain_arrays(frames: Sequence[FrameT], node_ids: Sequence[int], e2e: bool = False) -> ChainArrays:
    """First arrival of Feedback(k) and Command(k) per channel, relative to SYNC(k).

    ``e2e``: the frames carry the CRC byte after the DBC layout (protocol/e2e.py; not checked here)."""
    p = protocol()
    sync_id = p.sync.frame_id
    fb_ch = {p.frame_id("feedback", n): i for i, n in enumerate(node_ids)}
    cmd_ch = {p.frame_id("command", n): i for i, n in enumerate(node_ids)}
    fb_len, cmd_len = p.kinds["feedback"].length, p.kinds["command"].length
    fb_ctr, cmd_ctr = fb_len - 1, cmd_len - 2
    fb_len, cmd_len = fb_len + int(e2e), cmd_len + int(e2e)
    syncs: list[tuple[int, int]] = []  # (t_ns, counter)
    fb: list[list[float]] = []
    cmd: list[list[float]] = []
    for t_ns, cid, data, _tx in frames:
        if cid == sync_id:
            if len(data) == 1:
                syncs.append((t_ns, data[0]))
                fb.append([math.nan] * N_CHANNELS)
                cmd.append([math.nan] * N_CHANNELS)
            continue
        if cid in fb_ch and len(data) == fb_len:
            rows, ch, ctr = fb, fb_ch[cid], data[fb_ctr]
        elif cid in cmd_ch and len(data) == cmd_len:
            rows, ch, ctr = cmd, cmd_ch[cid], data[cmd_ctr]
        else:
            continue
        for r in range(len(syncs) - 1, max(-1, len(syncs) - 1 - LOOKBACK), -1):
            if syncs[r][1] == ctr:
                if math.isnan(rows[r][ch]):
                    rows[r][ch] = float(t_ns - syncs[r][0])
                break
    return ChainArrays(np.array([t for t, _ in syncs], dtype=np.int64),
                       np.array(fb, dtype=float).reshape(-1, N_CHANNELS),
                       np.array(cmd, dtype=float).reshape(-1, N_CHANNELS))


def figures_us(x_ns: npt.ArrayLike) -> dict[str, float | int | None]:
    """n, p50, p99 (nearest rank) and max in µs of the finite values."""
    v = np.sort(np.asarray(x_ns, dtype=float)[np.isfinite(np.asarray(x_ns, dtype=float))])
    if not len(v):
        return {"n": 0, "p50": None, "p99": None, "max": None}

    def rank(q: float) -> float:
        return round(float(v[max(0, math.ceil(q * len(v)) - 1)]) / 1e3, 1)

    return {"n": int(len(v)), "p50": rank(0.50), "p99": rank(0.99), "max": round(float(v[-1]) / 1e3, 1)}


def _grid_offsets(sync_t_ns: npt.ArrayLike, dt_s: float) -> FloatArray:
    """Each SYNC's offset from the grid t_1 + (k-1) dt, minus the smallest offset of the run."""
    t = np.asarray(sync_t_ns, dtype=np.int64)
    if not len(t):
        return np.zeros(0)
    off = (t - t[0]).astype(float) - np.arange(len(t)) * dt_s * 1e9
    return off - off.min()


def sync_lateness_ns(sync_t_ns: npt.ArrayLike, dt_s: float) -> FloatArray:
    """Each SYNC's lateness against its grid point, relative to the best-placed SYNC of the run.

    The controller's timer keeps an absolute grid; a wake-up later than a whole period skips the
    grid points it missed (counted as overruns) and sends SYNC on the last one, so the lateness of
    a SYNC is its offset modulo the period.
    """
    return np.mod(_grid_offsets(sync_t_ns, dt_s), dt_s * 1e9)


def sync_grid_skips(sync_t_ns: npt.ArrayLike, dt_s: float) -> int:
    """Grid points that got no SYNC (the controller's overruns, as the recording shows them)."""
    off = _grid_offsets(sync_t_ns, dt_s)
    return int(np.round((off - np.mod(off, dt_s * 1e9)) / (dt_s * 1e9)).max()) if len(off) else 0


def _channel(a: ChainArrays, c: int, period: FloatArray) -> dict[str, Any]:
    fb, cmd = a.feedback[:, c], a.command[:, c]
    on_time = np.isfinite(cmd) & np.isfinite(period) & (cmd < period)
    late_cmd = np.isfinite(cmd) & np.isfinite(period) & (cmd >= period)
    late_fb = np.isfinite(fb) & (~np.isfinite(cmd) | (fb > cmd))
    return {"channel": c + 1, "sync_to_feedback_us": figures_us(fb), "sync_to_command_us": figures_us(cmd),
            "sync_to_applied_us": figures_us(np.where(on_time, period, np.nan)),
            "feedback_late": int(late_fb.sum()), "feedback_missing": int((~np.isfinite(fb)).sum()),
            # the last cycle has no next SYNC: its command is neither on time nor late
            "command_late": int(late_cmd.sum()), "command_missing": int((~np.isfinite(cmd)[:-1]).sum())}


def summarize(a: ChainArrays, dt_s: float, mode: str) -> dict[str, Any]:
    """The latency chain of a run as summary.json carries it."""
    k = a.cycles
    period = np.full(k, np.nan)
    if k > 1:
        period[:-1] = np.diff(a.sync_t_ns).astype(float)
    last_fb = np.where(np.all(np.isfinite(a.feedback), axis=1), np.max(a.feedback, axis=1, initial=-np.inf),
                       np.nan) if k else np.zeros(0)
    out: dict[str, Any] = {"cycles": k, "dt_us": round(dt_s * 1e6, 1), "mode": mode,
                           "sync_period_us": figures_us(period),
                           "sync_to_last_feedback_us": figures_us(last_fb),
                           "channels": [_channel(a, c, period) for c in range(N_CHANNELS)]}
    if mode == "realtime":
        late = sync_lateness_ns(a.sync_t_ns, dt_s)
        out["sync_lateness_us"] = figures_us(late)
        out["late_syncs"] = int((late > 0.5 * dt_s * 1e9).sum())
        out["skipped_syncs"] = sync_grid_skips(a.sync_t_ns, dt_s)
    return out


def chain_latency(frames: Sequence[FrameT], node_ids: Sequence[int], dt_s: float, mode: str,
                  controller_stats: dict[str, Any] | None = None,
                  plant_stats: dict[str, Any] | None = None, e2e: bool = False) -> dict[str, Any]:
    """summarize(chain_arrays(...)) plus what the two processes counted themselves."""
    out = summarize(chain_arrays(frames, node_ids, e2e), dt_s, mode)
    cs, ps = controller_stats or {}, plant_stats or {}
    out["controller"] = {k: cs.get(k) for k in ("late_feedback", "missing_feedback", "late_reference",
                                                "missing_reference", "overruns", "tx_dropped")}
    out["plant"] = {k: ps.get(k) for k in ("missing_commands", "stale_commands", "sync_gaps")}
    out["rt"] = {"controller": cs.get("rt"), "plant": ps.get("rt")}
    return out


def _f(d: dict[str, Any]) -> str:
    """p50/p99/max of figures in µs, printed in ms."""
    if d.get("p50") is None:
        return "n/a"
    return f"{d['p50'] / 1e3:.2f}/{d['p99'] / 1e3:.2f}/{d['max'] / 1e3:.2f}"


def latency_lines(lat: dict[str, Any] | None) -> list[str]:
    """The latency chain as lines of the text report (rig.score.report)."""
    if not lat:
        return []
    lines = [f"  latency ms p50/p99/max | SYNC period {_f(lat['sync_period_us'])}, SYNC -> last feedback "
             f"{_f(lat['sync_to_last_feedback_us'])}"
             + (f", SYNC lateness {_f(lat['sync_lateness_us'])}, late SYNCs {lat['late_syncs']}, "
               f"skipped {lat.get('skipped_syncs')}"
                if "sync_lateness_us" in lat else "")]
    lines.append(f"  {'ch':>2} {'SYNC->feedback':>17} {'SYNC->command':>17} {'SYNC->applied':>17}  "
                 "fb late/missing  cmd late/missing")
    for c in lat["channels"]:
        lines.append(f"  {c['channel']:>2} {_f(c['sync_to_feedback_us']):>17} "
                     f"{_f(c['sync_to_command_us']):>17} "
                     f"{_f(c['sync_to_applied_us']):>17}  {c['feedback_late']:>7}/{c['feedback_missing']:<7} "
                     f"{c['command_late']:>8}/{c['command_missing']}")
    ctl = lat.get("controller") or {}
    if ctl.get("overruns") is not None:
        lines.append(f"  controller: timer overruns {ctl['overruns']}, late feedback {ctl['late_feedback']}, "
                     f"missing feedback {ctl['missing_feedback']}; plant: missing commands "
                     f"{(lat.get('plant') or {}).get('missing_commands')}")
    return lines
