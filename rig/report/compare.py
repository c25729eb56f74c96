"""`rig compare RUN_A RUN_B`: scores side by side and a figure of both responses and their difference."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from rig.report.data import RunData


def _f(x: float, spec: str = ".3f") -> str:
    return format(x, spec) if math.isfinite(x) else "n/a"


def compare_table(a: RunData, b: RunData) -> str:
    lines = [
        f"A: {a.name} ({a.source}, {a.cycles} cycles{', PARTIAL' if a.partial else ''})  "
        f"{'' if a.run_dir is None else a.run_dir}",
        f"B: {b.name} ({b.source}, {b.cycles} cycles{', PARTIAL' if b.partial else ''})  "
        f"{'' if b.run_dir is None else b.run_dir}",
        f"  ch | {'R_w A':>7} {'R_w B':>7} | {'R_wdot A':>8} {'R_wdot B':>8} | {'delay A':>7} "
        f"{'delay B':>7} ms"
        f" | {'max|wA-wB|':>10}",
    ]
    n = min(a.cycles, b.cycles)
    for c in range(min(len(a.channels), len(b.channels))):
        sa, sb = a.channels[c].score, b.channels[c].score
        d = float(np.nanmax(np.abs(a.w[:n, c] - b.w[:n, c]))) if n else math.nan
        lines.append(
            f"  {c + 1:>2} | {_f(sa.R_w):>7} {_f(sb.R_w):>7} | {_f(sa.R_wdot):>8} {_f(sb.R_wdot):>8} | "
            f"{sa.delay_s * 1000:>7.0f} {sb.delay_s * 1000:>7.0f}    | {_f(d, '.4g'):>10}"
        )
    lines.append(f"  A {'PASS' if a.passed else 'FAIL'}, B {'PASS' if b.passed else 'FAIL'}")
    return "\n".join(lines)


def compare_figure(a: RunData, b: RunData, path: Path) -> Path:
    """Per channel: both responses with the reference, and their difference (A − B)."""
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib.figure import Figure

    n = min(a.cycles, b.cycles)
    t = np.arange(n) * a.dt_s
    nch = min(len(a.channels), len(b.channels))
    fig = Figure(figsize=(10, 2.2 * nch), dpi=72)
    axs = fig.subplots(nch, 2, sharex=True, squeeze=False)
    for c in range(nch):
        ax, axd = axs[c]
        ax.plot(t, a.w_ref[:n, c], color="0.6", lw=1, label="reference (A)")
        ax.plot(t, a.w[:n, c], lw=1.1, label=f"A {a.name}")
        ax.plot(t, b.w[:n, c], lw=1.1, ls="--", label=f"B {b.name}")
        ax.set_ylabel(f"ch{c + 1} w (rad/s)")
        axd.plot(t, a.w[:n, c] - b.w[:n, c], color="tab:red", lw=1)
        axd.set_ylabel("A − B (rad/s)")
        sa, sb = a.channels[c].score, b.channels[c].score
        ax.set_title(f"ch{c + 1}: R_w A {_f(sa.R_w)} / B {_f(sb.R_w)}", fontsize=9)
        for x in (ax, axd):
            x.grid(True, lw=0.3)
        if c == 0:
            ax.legend(fontsize=7, loc="upper right")
    for x in axs[-1]:
        x.set_xlabel("t (s)")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    return path
