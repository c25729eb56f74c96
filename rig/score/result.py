"""Per-scenario results: scores per channel against the bounds, the memo's values beside them."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np
import numpy.typing as npt

from protocol import N_CHANNELS
from rig.inputs.acceptance import Bounds
from rig.inputs.case import Case
from rig.inputs.memo import MEMO_RESULTS, MemoResult
from rig.score import corrupt, metrics
from rig.score.platform import CockpitResult, score_cockpit
from rig.score.reaction import ReactionResult


@dataclass
class ChannelResult:
    channel: int
    score: metrics.Score
    source: str  # "truth" (emulator's TPDO2) or "encoder" (fallback for real drives)
    gated: bool
    violations: list[str]
    memo: MemoResult | None
    corrupted_cycles: list[int] = field(default_factory=list)  # SYNC cycles k (1-based), docs/faults.md

    @property
    def passed(self) -> bool:
        return not self.gated or not self.violations


@dataclass
class ScenarioResult:
    name: str
    path: Path
    out_dir: Path
    mode: str
    cycles_expected: int
    cycles_done: int
    wall_s: float  # the control loop: from the controller's start to its exit
    channels: list[ChannelResult]
    error: str | None
    controller_stats: dict[str, Any] | None
    plant_stats: dict[str, Any] | None
    case_s: float = math.nan  # the whole case: load, processes' start-up, loop, MCAP, scoring
    data: Any = field(default=None, repr=False)  # the run's rig.record.extract.CycleData
    dt_s: float = 0.02
    bounds: Bounds = field(default_factory=Bounds)
    latency: dict[str, Any] | None = None  # rig.score.latency.chain_latency of the run
    reaction: ReactionResult | None = None  # the fault's expected reaction (rig.score.reaction), or None
    bus: dict[str, Any] | None = None  # the bit-timed bus's statistics (the gateway's "bus"), or None
    platform: CockpitResult | None = None  # a [platform] scenario's cockpit scores (score_platform)
    # every accepted parameter change (rig.record.params: t_s, cycle, node, key, old, new, source)
    param_timeline: list[dict[str, Any]] = field(default_factory=list)

    @property
    def reaction_ok(self) -> bool:
        return self.reaction is None or self.reaction.passed

    @property
    def passed(self) -> bool:
        return (self.error is None and all(c.passed for c in self.channels) and bool(self.channels)
                and self.reaction_ok and (self.platform is None or self.platform.passed))

    @property
    def bus_rate_cycles_s(self) -> float:
        """Cycles per second from the first to the last SYNC (kernel timestamps): start-up excluded."""
        if self.data is None or self.data.cycles < 2:
            return math.nan
        t = self.data.sync_t_ns
        span_s = (int(t[-1]) - int(t[0])) / 1e9
        return (self.data.cycles - 1) / span_s if span_s > 0 else math.nan

    @property
    def speed_x_realtime(self) -> float:
        return self.bus_rate_cycles_s * self.dt_s

    def summary(self) -> dict[str, Any]:
        out = self._summary()
        if self.reaction is not None:  # only scenarios with [acceptance.reaction] (rig.score.reaction)
            out["reaction"] = self.reaction.summary()
        if self.bus is not None:  # only runs on the bit-timed bus (docs/bus.md)
            out["bus"] = self.bus
        if self.platform is not None:  # only [platform] scenarios (docs/platform.md)
            out["platform"] = self.platform.summary()
        return out

    def _summary(self) -> dict[str, Any]:
        return {
            "scenario": self.name, "file": str(self.path), "mode": self.mode, "passed": self.passed,
            "error": self.error, "cycles_expected": self.cycles_expected, "cycles_done": self.cycles_done,
            "wall_s": round(self.wall_s, 3), "case_s": _num(self.case_s),
            "bus_rate_cycles_s": _num(self.bus_rate_cycles_s),
            "speed_x_realtime": _num(self.speed_x_realtime),
            "recording": str(self.out_dir / "recording.mcap"),
            "channels": [{
                "channel": c.channel, "R_w": _num(c.score.R_w), "R_wdot": _num(c.score.R_wdot),
                "delay_s": _num(c.score.delay_s), "l": c.score.l, "N": c.score.N, "source": c.source,
                "gated": c.gated, "passed": c.passed, "violations": c.violations,
                "corrupted_cycles": len(c.corrupted_cycles),
                "memo": None if c.memo is None else {"delay_ms": c.memo.delay_ms, "R_w": c.memo.R_w,
                                                     "R_wdot": c.memo.R_wdot, "table": c.memo.table},
            } for c in self.channels],
            "controller_stats": self.controller_stats, "plant_stats": self.plant_stats,
            "latency": self.latency,
            "param_timeline": self.param_timeline,
        }


def _num(x: float) -> float | None:
    return None if not math.isfinite(x) else round(float(x), 6)


class CycleArrays(Protocol):
    """What scoring reads of a run's per-cycle data (rig.record.extract.CycleData has it)."""

    counts: npt.NDArray[np.int64]  # [K, 4]
    w_true_rad_s: npt.NDArray[np.float64]  # [K, 4], NaN where no truth
    a_true_rad_s2: npt.NDArray[np.float64]

    @property
    def cycles(self) -> int: ...


def score_channel(data: CycleArrays, c: int, w_ref: npt.NDArray[np.float64], a_ref: npt.NDArray[np.float64],
                  dt_s: float, counts_per_rev: int,
                  velocity: str = metrics.DEFAULT_VELOCITY) -> tuple[metrics.Score, str]:
    """Channel index c's score against these references: from the emulator's truth when every cycle
    has it (by the ``velocity`` convention), else from the encoder counts (a real drive).
    Returns (score, "truth" | "encoder")."""
    s, source, _ = score_channel_checked(data, c, w_ref, a_ref, dt_s, counts_per_rev, velocity)
    return s, source


def score_channel_checked(data: CycleArrays, c: int, w_ref: npt.NDArray[np.float64],
                          a_ref: npt.NDArray[np.float64], dt_s: float, counts_per_rev: int,
                          velocity: str = metrics.DEFAULT_VELOCITY) -> tuple[metrics.Score, str, list[int]]:
    """score_channel, with the corrupted cycles (rig.score.corrupt) bridged and returned (1-based)."""
    n = data.cycles
    w_true = data.w_true_rad_s[:n, c]
    a_true = data.a_true_rad_s2[:n, c]
    bad = corrupt.truth_mask(w_true, a_true)
    if n and np.all(~np.isnan(w_true) | bad):
        w_b, a_b = metrics.scored_signals(corrupt.bridge(w_true, bad), corrupt.bridge(a_true, bad), dt_s,
                                          velocity)
        a_ref_s = metrics.scored_reference_accel(w_ref, a_ref, dt_s, velocity)
        s = metrics.score(w_b, w_ref, a_b, a_ref_s, dt_s)
        return s, "truth", [int(k) + 1 for k in np.flatnonzero(bad)]
    w = metrics.encoder_velocity(data.counts[:n, c], counts_per_rev, dt_s)
    bad = corrupt.bad_values(w, corrupt.W_PHYS_MAX_RAD_S)
    w = corrupt.bridge(w, bad)
    s = metrics.score(w, w_ref, metrics.differentiate(w, dt_s), a_ref, dt_s)
    return s, "encoder", [int(k) + 1 for k in np.flatnonzero(bad)]


def score_cycles(case: Case, data: CycleArrays) -> list[ChannelResult]:
    """Score each channel of a run (docs/reference.md §4); truth from the emulator, else the encoder."""
    ref, ref_acc = case.w_ref_rad_s, case.wdot_ref_rad_s2
    acc = case.scenario.acceptance
    memo = MEMO_RESULTS.get(case.scenario.memo_case) if case.scenario.memo_case else None
    out = []
    for c in range(N_CHANNELS):
        s, source, bad = score_channel_checked(data, c, ref[:, c], ref_acc[:, c], case.dt_s,
                                               case.controller.channels[c].counts_per_rev, acc.velocity)
        gated = (c + 1) in acc.channels
        violations = acc.bounds.violations(s) if gated else []
        if gated and bad and acc.corrupted == "fail":
            violations.append(corrupt.describe(bad))
        out.append(ChannelResult(c + 1, s, source, gated, violations, memo, bad))
    return out


def score_platform(case: Case, data: CycleArrays) -> CockpitResult | None:
    """A [platform] scenario's cockpit (rig.score.platform.score_cockpit) from the run's encoder
    counts; None for any other scenario."""
    plat = case.scenario.platform
    if plat is None:
        return None
    cprs = {ch.counts_per_rev for ch in case.controller.channels}
    if len(cprs) != 1:
        why = f"the jacks' encoders differ ({sorted(cprs)} counts/rev): the pose needs one resolution"
        return CockpitResult([], plat.bounds, error=why)
    counts = data.counts[: data.cycles]
    return score_cockpit(plat.geometry, plat.cue, counts, cprs.pop(), case.dt_s, plat.bounds)
