"""Scenario → bus run → scores → report: what `rig run` does for each case."""

from __future__ import annotations

import json
import math
import platform
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from rig import ctrlconfig, metrics, scenario
from rig.harness import CycleData, Progress, RunSpec, extract_cycles, run_bus

REPO = Path(__file__).resolve().parent.parent


@dataclass
class ChannelResult:
    channel: int
    score: metrics.Score
    source: str  # "truth" (emulator's TPDO2) or "encoder" (fallback for real drives)
    gated: bool
    violations: list[str]
    memo: metrics.MemoResult | None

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
    wall_s: float
    channels: list[ChannelResult]
    error: str | None
    controller_stats: dict[str, Any] | None
    plant_stats: dict[str, Any] | None
    data: CycleData | None = field(default=None, repr=False)
    dt_s: float = 0.02
    bounds: metrics.Bounds = field(default_factory=metrics.Bounds)

    @property
    def passed(self) -> bool:
        return self.error is None and all(c.passed for c in self.channels) and bool(self.channels)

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
        return {
            "scenario": self.name, "file": str(self.path), "mode": self.mode, "passed": self.passed,
            "error": self.error, "cycles_expected": self.cycles_expected, "cycles_done": self.cycles_done,
            "wall_s": round(self.wall_s, 3), "bus_rate_cycles_s": _num(self.bus_rate_cycles_s),
            "speed_x_realtime": _num(self.speed_x_realtime),
            "recording": str(self.out_dir / "recording.mcap"),
            "channels": [{
                "channel": c.channel, "R_w": _num(c.score.R_w), "R_wdot": _num(c.score.R_wdot),
                "delay_s": _num(c.score.delay_s), "l": c.score.l, "N": c.score.N, "source": c.source,
                "gated": c.gated, "passed": c.passed, "violations": c.violations,
                "memo": None if c.memo is None else {"delay_ms": c.memo.delay_ms, "R_w": c.memo.R_w,
                                                     "R_wdot": c.memo.R_wdot, "table": c.memo.table},
            } for c in self.channels],
            "controller_stats": self.controller_stats, "plant_stats": self.plant_stats,
        }


def _num(x: float) -> float | None:
    return None if not math.isfinite(x) else round(float(x), 6)


def versions() -> dict[str, str]:
    def git(*args: str) -> str:
        try:
            return subprocess.run(["git", *args], cwd=REPO, capture_output=True, text=True,
                                  timeout=5).stdout.strip()
        except (OSError, subprocess.TimeoutExpired):
            return "unknown"

    import can
    import cantools
    import mcap

    return {"git_commit": git("rev-parse", "HEAD") or "unknown",
            "git_dirty": str(bool(git("status", "--porcelain"))), "python": sys.version.split()[0],
            "python_can": can.__version__, "cantools": cantools.__version__,
            "mcap": getattr(mcap, "__version__", "unknown"), "numpy": np.__version__,
            "kernel": platform.release(), "host": platform.node()}


def score_cycles(scn: scenario.Scenario, data: CycleData, dt_s: float,
                 cfg: ctrlconfig.ControllerConfig) -> list[ChannelResult]:
    """Score each channel of a run (SPEC §4); truth from the emulator, else encoder fallback."""
    n = data.cycles
    ref = scenario.reference_matrix(scn, dt_s)
    ref_acc = scenario.reference_accel_matrix(scn, dt_s)
    out = []
    for c in range(4):
        w_true = data.w_true_rad_s[:n, c]
        if n and np.all(np.isfinite(w_true)):
            s = metrics.score(w_true, ref[:, c], data.a_true_rad_s2[:n, c], ref_acc[:, c], dt_s)
            source = "truth"
        else:
            s = metrics.score_from_encoder(data.counts[:n, c], cfg.channels[c].counts_per_rev, ref[:, c],
                                           ref_acc[:, c], dt_s)
            source = "encoder"
        gated = (c + 1) in scn.acceptance.channels
        viol = scn.acceptance.bounds.violations(s) if gated else []
        memo = metrics.MEMO_RESULTS.get(scn.memo_case) if scn.memo_case else None
        out.append(ChannelResult(c + 1, s, source, gated, viol, memo))
    return out


def run_scenario(path: Path, interface: str, out_root: Path, progress: Progress | None = None,
                 mode: str | None = None, kill: tuple[str, int] | None = None) -> ScenarioResult:
    scn = scenario.load(path)
    cfg = ctrlconfig.load(scn.controller)
    dt = cfg.dt_s
    run_mode = mode or scn.mode
    cycles = int(round(scn.duration_s / dt))
    refs = scenario.reference_matrix(scn, dt)[:cycles]
    stamp = time.strftime("%Y%m%d-%H%M%S")
    out_dir = out_root / f"{stamp}-{scn.name}"
    n = 1
    while out_dir.exists():
        n += 1
        out_dir = out_root / f"{stamp}-{scn.name}-{n}"
    meta = {
        "run": {"scenario": scn.name, "mode": run_mode, "interface": interface, "dt_s": repr(dt),
                "cycles": str(cycles)},
        "scenario": {"path": str(path), "text": Path(path).read_text()},
        "controller_config": {"path": str(scn.controller), "text": Path(scn.controller).read_text()},
        "versions": versions(),
    }
    spec = RunSpec(name=scn.name, interface=interface, mode=run_mode, dt_s=dt, cycles=cycles,
                   controller_config=Path(scn.controller), node_ids=[ch.node_id for ch in cfg.channels],
                   references_rad_s=refs, out_dir=out_dir, plant_scenario=Path(path), metadata=meta,
                   kill=kill)
    bus = run_bus(spec, progress)
    data = extract_cycles(bus.frames, spec.node_ids)
    channels = score_cycles(scn, data, dt, cfg) if data.cycles else []
    error = bus.error
    if error is None and data.cycles < cycles:
        error = f"only {data.cycles} of {cycles} cycles completed"
    res = ScenarioResult(name=scn.name, path=Path(path), out_dir=out_dir, mode=run_mode,
                         cycles_expected=cycles, cycles_done=data.cycles, wall_s=bus.wall_s,
                         channels=channels, error=error, controller_stats=bus.controller_stats,
                         plant_stats=bus.plant_stats, data=data, dt_s=dt, bounds=scn.acceptance.bounds)
    (out_dir / "summary.json").write_text(json.dumps(res.summary(), indent=2) + "\n")
    from rig.report.hooks import after_run  # recording.log (candump) and figures

    after_run(res)
    return res


def format_table(res: ScenarioResult) -> str:
    """Per-channel table with pass/fail and, for memo cases, the memo's values beside ours."""
    lines = [f"{res.name} ({res.mode}, {res.cycles_done}/{res.cycles_expected} cycles, "
             f"{res.wall_s:.1f} s wall, bus at {res.speed_x_realtime:.1f}x real time): "
             f"{'PASS' if res.passed else 'FAIL'}"]
    if res.error:
        lines.append(f"  error: {res.error.splitlines()[0]}")
    hdr = f"  {'ch':>2} {'delay ms':>8} {'R_w':>7} {'R_wdot':>7} {'src':>7}  {'result':<6}"
    has_memo = any(c.memo for c in res.channels)
    if has_memo:
        hdr += f" | memo: {'delay':>5} {'R_w':>5} {'R_wdot':>6}"
    lines.append(hdr)
    for c in res.channels:
        s = c.score
        verdict = ("pass" if c.passed else "FAIL") if c.gated else "(info)"
        row = (f"  {c.channel:>2} {s.delay_s * 1000:>8.0f} {s.R_w:>7.3f} {s.R_wdot:>7.3f} {c.source:>7}  "
               f"{verdict:<6}")
        if has_memo and c.memo:
            row += f" | {c.memo.delay_ms:>11.0f} {c.memo.R_w:>5.2f} {c.memo.R_wdot:>6.2f}"
        if c.violations:
            row += "  (" + "; ".join(c.violations) + ")"
        lines.append(row)
    st = res.controller_stats or {}
    if "sync_period_us" in st:
        sp = st["sync_period_us"]
        lines.append(f"  SYNC period us: min {sp.get('min')} median {sp.get('median')} p99 {sp.get('p99')} "
                     f"max {sp.get('max')}")
    b = res.bounds
    limits = (("R_w", b.R_w_max), ("R_wdot", b.R_wdot_max), ("delay", b.delay_max_s))
    off = [name for name, v in limits if v is None]
    if off:
        lines.append(f"  not gated in this scenario (scored only): {', '.join(off)}")
    lines.append(f"  recording: {res.out_dir / 'recording.mcap'}")
    return "\n".join(lines)
