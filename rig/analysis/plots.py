"""PNG figures in the manner of the memo: Nyquist (Fig. 3.7-3.9), closed loop (Fig. 3.10),
describing-function plane (Fig. 3.16), and a J x ks stability map."""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.colors import ListedColormap  # noqa: E402

from rig.analysis.describing import DFReport, df_locus, transformed_loop  # noqa: E402
from rig.analysis.margins import LoopReport  # noqa: E402
from rig.analysis.model import Loop  # noqa: E402
from rig.analysis.sweep import SweepResult  # noqa: E402


def _title(loop: Loop, label: str) -> str:
    p = loop.plant
    return f"{label}  J={p.J:.3g} kg m², ks={p.ks:.3g} Nm/rad, Δt={loop.dt:g} s"


def nyquist(loops: Sequence[tuple[str, Loop, LoopReport]], path: Path, title: str = "") -> Path:
    """F_o(e^{jωT}) for 0 < ω ≤ π/T (solid) and its mirror (dotted), zoomed on -1."""
    fig, axes = plt.subplots(1, 2, figsize=(12, 5.6))
    for ax, span in zip(axes, (None, 2.5), strict=True):
        for name, loop, rep in loops:
            w = np.geomspace(math.pi / loop.dt * 1e-4, math.pi / loop.dt, 6000)
            f = loop.open_loop(np.exp(1j * w * loop.dt))
            lab = f"{name}: {rep.status}"
            if rep.gain_margin_db is not None:
                lab += f", GM {rep.gain_margin_db:.1f} dB"
            if rep.phase_margin_deg is not None:
                lab += f", PM {rep.phase_margin_deg:.0f}°"
            (ln,) = ax.plot(f.real, f.imag, lw=1.6, label=lab)
            ax.plot(f.real, -f.imag, ":", lw=1.0, color=ln.get_color())
            for c in rep.phase_crossings:
                ax.plot(-10 ** (-c.value_db / 20), 0, "o", color=ln.get_color(), ms=5)
        ax.plot(-1, 0, "r+", ms=14, mew=2)
        t = np.linspace(0, 2 * math.pi, 400)
        ax.plot(np.cos(t), np.sin(t), color="0.7", lw=0.8)
        ax.axhline(0, color="0.6", lw=0.6)
        ax.axvline(0, color="0.6", lw=0.6)
        ax.set_xlabel("Re F_o")
        ax.set_ylabel("Im F_o")
        ax.grid(alpha=0.3)
        if span is not None:
            ax.set_xlim(-span, span * 0.6)
            ax.set_ylim(-span * 0.8, span * 0.8)
            ax.set_title("zoom on -1 (unit circle grey)")
        else:
            ax.set_xlim(-6, 3)
            ax.set_ylim(-6, 6)
            ax.set_title("ω > 0 solid, ω < 0 dotted; dots: phase crossovers")
            ax.legend(fontsize=8, loc="lower left")
    fig.suptitle(title or "Nyquist plot of F_o(z) = L(z) D(z) G(z) on |z| = 1")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def closed_loop(loops: Sequence[tuple[str, Loop, LoopReport]], path: Path, title: str = "") -> Path:
    """|F_CL| (dB) and phase (deg) against frequency in Hz up to Nyquist (memo Fig. 3.10)."""
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(9, 7), sharex=True)
    for name, loop, rep in loops:
        fhz = np.linspace(0.01, 0.5 / loop.dt, 3000)
        h = loop.closed_loop(np.exp(2j * math.pi * fhz * loop.dt))
        lab = name
        if rep.bandwidth_hz is not None:
            lab += f": 3 dB bandwidth {rep.bandwidth_hz:.2f} Hz"
        if rep.phase_2hz_deg is not None:
            lab += f", phase at 2 Hz {rep.phase_2hz_deg:.0f}°"
        if not rep.stable:
            lab += " (UNSTABLE: not a physical response)"
        (ln,) = a1.plot(fhz, 20 * np.log10(np.abs(h)), label=lab)
        ph = np.degrees(np.unwrap(np.angle(h)))
        ph -= 360 * round(ph[0] / 360)
        a2.plot(fhz, ph, color=ln.get_color())
        if rep.bandwidth_hz is not None:
            a1.axvline(rep.bandwidth_hz, color=ln.get_color(), ls="--", lw=0.8)
    a1.axhline(-3, color="0.5", lw=0.8, ls=":")
    a1.set_ylabel("|F_CL| (dB)")
    a1.set_ylim(-30, 15)
    a1.grid(alpha=0.3)
    a1.legend(fontsize=8)
    a2.axvline(2.0, color="0.5", lw=0.8, ls=":")
    a2.set_ylabel("phase F_CL (deg)")
    a2.set_xlabel("frequency (Hz)")
    a2.grid(alpha=0.3)
    fig.suptitle(title or "Closed-loop frequency response F_CL(e^{j2πfT})")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def describing_function(loop: Loop, rep: DFReport, path: Path, title: str = "") -> Path:
    """b~(jω) against -1/N(λ), λ in [0, λ_max] (memo Fig. 3.16)."""
    fig, ax = plt.subplots(figsize=(8, 7))
    w = np.geomspace(2 * math.pi * 0.3, math.pi / loop.dt, 4000)
    b = transformed_loop(loop, w)
    ax.plot(b.real, b.imag, lw=1.6, label="b~(jω), 0.3 Hz … Nyquist")
    for fm in (1, 2, 5, 10, 20):
        if fm < 0.5 / loop.dt:
            v = transformed_loop(loop, np.array([2 * math.pi * fm]))[0]
            ax.plot(v.real, v.imag, "k.", ms=5)
            ax.annotate(f"{fm} Hz", (v.real, v.imag), fontsize=8, xytext=(4, 4), textcoords="offset points")
    lam, q = df_locus(rep.ts, rep.tr)
    ax.plot(q.real, q.imag, "r", lw=2.2, label=f"-1/N(λ), λ = T_R/T in [0, {rep.lambda_max:.3f}]")
    ax.plot(q[0].real, q[0].imag, "r+", ms=12, mew=2)
    ax.annotate("λ=0", (q[0].real, q[0].imag), fontsize=8, xytext=(-22, -14), textcoords="offset points")
    ax.annotate(f"λ={lam[-1]:.2f}", (q[-1].real, q[-1].imag), fontsize=8, xytext=(4, 4),
                textcoords="offset points")
    for c in rep.limit_cycles:
        v = transformed_loop(loop, np.array([2 * math.pi * c.freq_hz]))[0]
        ax.plot(v.real, v.imag, "ms", ms=8,
                label=f"limit cycle ({c.kind}): {c.freq_hz:.2f} Hz, λ={c.lam:.3f}, "
                      f"|w|={c.velocity_amplitude_rad_s:.3g} rad/s")
    ax.axhline(0, color="0.6", lw=0.6)
    ax.axvline(0, color="0.6", lw=0.6)
    ax.set_xlim(-4, 1.5)
    ax.set_ylim(-3, 2.5)
    ax.set_xlabel("Re")
    ax.set_ylabel("Im")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="lower left")
    ax.set_title(title or (_title(loop, "Describing-function plane (memo Fig. 3.16)") + "\n" + rep.note),
                 fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def stability_map(res: SweepResult, path: Path, title: str = "") -> Path:
    """Heat maps of gain and phase margin over J x ks; unstable cells hatched grey."""
    stable = res.stable_grid()
    fig, axes = plt.subplots(1, 2, figsize=(13, 5.5))
    for ax, attr, label, cmap, vmin, vmax, spec in (
            (axes[0], "gain_margin_db", "gain margin (dB)", "viridis", 0.0, 16.0, 8.0),
            (axes[1], "phase_margin_deg", "phase margin (deg)", "viridis", 0.0, 60.0, 45.0)):
        g = res.grid(attr)
        g = np.where(stable, g, np.nan)
        x = np.arange(len(res.ks))
        y = np.arange(len(res.J))
        im = ax.imshow(g, origin="lower", aspect="auto", cmap=cmap, vmin=vmin, vmax=vmax)
        uns = np.where(stable, np.nan, 1.0)
        ax.imshow(uns, origin="lower", aspect="auto", cmap=ListedColormap(["0.55"]))
        for i in y:
            for j in x:
                txt = "U" if not stable[i, j] else ("∞" if np.isnan(g[i, j]) else f"{g[i, j]:.0f}")
                col = "white" if not stable[i, j] or (not np.isnan(g[i, j]) and g[i, j] < spec) else "black"
                if len(x) * len(y) <= 400:
                    ax.text(j, i, txt, ha="center", va="center", fontsize=7, color=col)
        if np.any(stable) and np.nanmin(np.where(stable, g, np.inf)) < spec < np.nanmax(g):
            ax.contour(x, y, np.where(stable, g, 0.0), levels=[spec], colors="red", linewidths=1.2)
        step_x = max(1, len(x) // 8)
        step_y = max(1, len(y) // 10)
        ax.set_xticks(x[::step_x], [f"{v:.3g}" for v in res.ks[::step_x]], rotation=45, fontsize=8)
        ax.set_yticks(y[::step_y], [f"{v:.3g}" for v in res.J[::step_y]], fontsize=8)
        ax.set_xlabel("ks (Nm/rad)")
        ax.set_ylabel("J (kg m²)")
        ax.set_title(f"{label}; grey U = unstable; red: spec {spec:g}")
        fig.colorbar(im, ax=ax, shrink=0.85)
    fig.suptitle(title or "Stability map over the load range")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
