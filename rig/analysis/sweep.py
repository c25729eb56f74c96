"""Margins and stability over a grid of J and ks (memo Fig. 3.9, as a table and a map)."""

from __future__ import annotations

import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, TextIO

import numpy as np

from rig.analysis.margins import LoopReport, analyse
from rig.analysis.model import LoopController, PlantParams, build_loop
from rig.errors import AnalysisError


@dataclass(frozen=True)
class SweepResult:
    J: tuple[float, ...]
    ks: tuple[float, ...]
    reports: tuple[tuple[LoopReport, ...], ...]  # [i_J][i_ks]

    def grid(self, attr: str) -> np.ndarray:
        out = np.full((len(self.J), len(self.ks)), np.nan)
        for i, row in enumerate(self.reports):
            for j, r in enumerate(row):
                v = getattr(r, attr)
                if v is not None:
                    out[i, j] = float(v)
        return out

    def stable_grid(self) -> np.ndarray:
        return np.array([[r.stable for r in row] for row in self.reports], dtype=bool)

    def to_dict(self) -> dict[str, Any]:
        return {"J": list(self.J), "ks": list(self.ks),
                "points": [{"J": self.J[i], "ks": self.ks[j], **_brief(r)}
                           for i, row in enumerate(self.reports) for j, r in enumerate(row)]}


def _brief(r: LoopReport) -> dict[str, Any]:
    return {"status": r.status, "stable": r.stable, "pole_radius": r.pole_radius,
            "gain_margin_db": r.gain_margin_db, "gain_margin_hz": r.gain_margin_hz,
            "phase_margin_deg": r.phase_margin_deg, "phase_margin_hz": r.phase_margin_hz,
            "bandwidth_hz": r.bandwidth_hz, "phase_2hz_deg": r.phase_2hz_deg}


class Progress:
    """One-line stderr progress bar that appears only once the work has taken > delay_s."""

    def __init__(self, total: int, label: str = "sweep", stream: TextIO | None = None,
                 delay_s: float = 1.0, enabled: bool = True) -> None:
        self.total = max(total, 1)
        self.label = label
        self.stream = stream if stream is not None else sys.stderr
        self.delay_s = delay_s
        self.enabled = enabled
        self.t0 = time.monotonic()
        self.shown = False

    def update(self, done: int) -> None:
        if not self.enabled:
            return
        elapsed = time.monotonic() - self.t0
        if elapsed < self.delay_s and not self.shown:
            return
        self.shown = True
        frac = done / self.total
        width = 30
        bar = "#" * int(round(frac * width))
        eta = elapsed / frac - elapsed if frac > 0 else 0.0
        self.stream.write(f"\r{self.label} [{bar:<{width}}] {done}/{self.total} "
                          f"{elapsed:5.1f}s elapsed, {eta:5.1f}s left")
        self.stream.flush()

    def close(self) -> None:
        if self.shown:
            self.stream.write("\n")
            self.stream.flush()


def sweep(controller: LoopController, plant: PlantParams, J_values: Sequence[float],
          ks_values: Sequence[float], progress: bool = True, stream: TextIO | None = None,
          nl_small_signal: bool = False) -> SweepResult:
    """analyse() at every (J, ks); the other plant parameters are taken from plant."""
    if not J_values or not ks_values:
        raise AnalysisError("sweep grid is empty")
    bar = Progress(len(J_values) * len(ks_values), stream=stream, enabled=progress)
    rows: list[tuple[LoopReport, ...]] = []
    done = 0
    for J in J_values:
        row: list[LoopReport] = []
        for ks in ks_values:
            row.append(analyse(build_loop(controller, plant.replace(J=J, ks=ks), nl_small_signal)))
            done += 1
            bar.update(done)
        rows.append(tuple(row))
    bar.close()
    return SweepResult(tuple(float(j) for j in J_values), tuple(float(k) for k in ks_values), tuple(rows))


def grid_values(lo: float, hi: float, n: int, log: bool = False) -> list[float]:
    if n < 1:
        raise AnalysisError(f"grid needs at least one point, got {n}")
    if not (np.isfinite(lo) and np.isfinite(hi)):
        raise AnalysisError("grid bounds must be finite")
    if n == 1:
        return [float(lo)]
    if log:
        if lo <= 0 or hi <= 0:
            raise AnalysisError("a log grid needs positive bounds")
        return [float(x) for x in np.geomspace(lo, hi, n)]
    return [float(x) for x in np.linspace(lo, hi, n)]


def format_table(res: SweepResult, what: str = "gm") -> str:
    """Rows J, columns ks; cells 'GM/PM' or 'UNST' for unstable loops."""
    head = "J \\ ks".ljust(10) + "".join(f"{k:>13.3g}" for k in res.ks)
    lines = ["gain margin dB / phase margin deg ('UNSTABLE r=..' = closed-loop pole radius > 1)", head]
    for i, J in enumerate(res.J):
        cells = []
        for r in res.reports[i]:
            if not r.stable:
                cells.append(f"UNST r={r.pole_radius:.2f}".rjust(13))
            else:
                gm = "inf" if r.gain_margin_db is None else f"{r.gain_margin_db:.1f}"
                pm = "-" if r.phase_margin_deg is None else f"{r.phase_margin_deg:.0f}"
                cells.append(f"{gm}/{pm}".rjust(13))
        lines.append(f"{J:<10.3g}" + "".join(cells))
    return "\n".join(lines)
