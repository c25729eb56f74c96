"""Stability margins, closed-loop poles, bandwidth and phase of one loop (memo §3.2, Fig. 3.7-3.10).

Margins come from F_o(e^{jwT}) on a dense grid over (0, pi/T] with every crossing refined by
brentq. Stability comes only from the closed-loop characteristic polynomial (max |pole| < 1),
never from the margins.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt
from scipy.optimize import brentq

from rig.analysis.model import Loop

GRID_POINTS = 20000
#: A pole with |p| within this of 1 is "marginal", not stable.
MARGINAL_TOL = 1e-9


@dataclass(frozen=True)
class Crossing:
    """One phase crossover (F_o real negative) or gain crossover (|F_o| = 1)."""

    freq_hz: float
    value_db: float  # phase crossover: gain margin -20 log10|F_o|; gain crossover: 0
    phase_deg: float  # angle of F_o in (-180, 180]; for a gain crossover, the phase margin


@dataclass(frozen=True)
class LoopReport:
    stable: bool
    status: str  # "stable", "unstable" or "marginal"
    pole_radius: float
    gain_margin_db: float | None  # None: no phase crossover (infinite)
    gain_margin_hz: float | None
    lower_gain_margin_db: float | None  # a gain *reduction* that destabilises (conditionally stable)
    lower_gain_margin_hz: float | None
    phase_margin_deg: float | None  # None: no gain crossover
    phase_margin_hz: float | None
    bandwidth_hz: float | None  # None: unstable, or |F_CL| never drops 3 dB below DC up to Nyquist
    dc_gain: float | None
    phase_2hz_deg: float | None
    phase_crossings: list[Crossing] = field(default_factory=list)
    gain_crossings: list[Crossing] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def _wrap180(deg: float) -> float:
    """Wrap into (-180, 180]."""
    w = math.fmod(deg + 180.0, 360.0)
    if w <= 0.0:
        w += 360.0
    return w - 180.0


def frequency_grid(dt: float, n: int = GRID_POINTS) -> npt.NDArray[np.float64]:
    """Angular frequencies (rad/s), log-spaced from 1e-5 of Nyquist to Nyquist (included)."""
    wn = math.pi / dt
    return np.geomspace(wn * 1e-5, wn, n)


def _refine(fun: Callable[[float], float], lo: float, hi: float) -> float:
    flo, fhi = fun(lo), fun(hi)
    if flo == 0.0:
        return lo
    if fhi == 0.0:
        return hi
    return float(brentq(fun, lo, hi, xtol=1e-12, rtol=1e-12, maxiter=200))


def _sign_changes(y: npt.NDArray[np.float64]) -> npt.NDArray[np.intp]:
    s = np.sign(y)
    return np.nonzero((s[:-1] * s[1:] < 0) | ((s[:-1] == 0) & (s[1:] != 0)))[0]


def phase_crossings(loop: Loop, w: npt.NDArray[np.float64] | None = None) -> list[Crossing]:
    """Where F_o(e^{jwT}) crosses the negative real axis, Nyquist frequency included."""
    dt = loop.dt
    w = frequency_grid(dt) if w is None else w

    def fo(x: float) -> complex:
        return complex(loop.open_loop(np.exp(1j * x * dt)))

    f = loop.open_loop(np.exp(1j * w * dt))
    out: list[Crossing] = []
    finite = np.isfinite(f)
    im = np.where(finite, f.imag, np.nan)
    for i in _sign_changes(np.nan_to_num(im, nan=0.0)):
        if not (finite[i] and finite[i + 1]):
            continue
        x = _refine(lambda v: fo(v).imag, float(w[i]), float(w[i + 1]))
        val = fo(x)
        # A sign change through a pole (|F| -> inf) is not a crossing.
        if not np.isfinite(val) or abs(val.imag) > 1e-6 * max(1.0, abs(val)):
            continue
        if val.real < 0:
            out.append(Crossing(x / (2 * math.pi), -20.0 * math.log10(abs(val.real)), 180.0))
    # z = -1: F_o is real there (real coefficients); Im -> 0 at the end of the grid.
    wn = math.pi / dt
    val = fo(wn)
    if (np.isfinite(val) and val.real < 0
            and not any(abs(c.freq_hz - wn / (2 * math.pi)) < 1e-9 * wn for c in out)):
        out.append(Crossing(wn / (2 * math.pi), -20.0 * math.log10(abs(val.real)), 180.0))
    return out


def gain_crossings(loop: Loop, w: npt.NDArray[np.float64] | None = None) -> list[Crossing]:
    """Where |F_o(e^{jwT})| = 1; phase_deg is the phase margin 180 + angle(F_o), wrapped."""
    dt = loop.dt
    w = frequency_grid(dt) if w is None else w

    def logmag(x: float) -> float:
        return float(np.log(np.abs(loop.open_loop(np.exp(1j * x * dt)))))

    f = loop.open_loop(np.exp(1j * w * dt))
    with np.errstate(divide="ignore"):
        lm = np.log(np.abs(f))
    out: list[Crossing] = []
    for i in _sign_changes(np.nan_to_num(lm, nan=0.0, posinf=1e300, neginf=-1e300)):
        if not (np.isfinite(lm[i]) and np.isfinite(lm[i + 1])):
            continue
        x = _refine(logmag, float(w[i]), float(w[i + 1]))
        val = complex(loop.open_loop(np.exp(1j * x * dt)))
        pm = _wrap180(math.degrees(math.atan2(val.imag, val.real)) + 180.0)
        out.append(Crossing(x / (2 * math.pi), 0.0, pm))
    return out


def closed_loop_bandwidth(loop: Loop) -> tuple[float | None, float]:
    """First frequency where |F_CL| falls 3 dB below its DC value |F_CL(1)|; (None, dc) if never."""
    dt = loop.dt
    dc = float(abs(loop.closed_loop(1.0)))
    target = dc / math.sqrt(2.0)
    w = np.linspace(0.0, math.pi / dt, 8001)[1:]

    def excess(x: float) -> float:
        return float(abs(loop.closed_loop(np.exp(1j * x * dt)))) - target

    mag = np.abs(loop.closed_loop(np.exp(1j * w * dt)))
    below = np.nonzero(mag < target)[0]
    if below.size == 0:
        return None, dc
    i = int(below[0])
    if i == 0:
        return float(_refine(excess, 1e-9, float(w[0]))) / (2 * math.pi), dc
    return _refine(excess, float(w[i - 1]), float(w[i])) / (2 * math.pi), dc


def closed_loop_phase(loop: Loop, freq_hz: float) -> float | None:
    """Unwrapped phase of F_CL (deg) at freq_hz, continued from DC; None above Nyquist."""
    dt = loop.dt
    if freq_hz <= 0 or freq_hz > 0.5 / dt:
        return None
    w = np.linspace(0.0, 2 * math.pi * freq_hz, 4001)
    ph = np.unwrap(np.angle(loop.closed_loop(np.exp(1j * w * dt))))
    # F_CL(1) is real and positive for a stable loop, so start the unwrap at 0, not at +-2pi.
    ph -= 2 * math.pi * round(ph[0] / (2 * math.pi))
    return float(np.degrees(ph[-1]))


def analyse(loop: Loop, phase_at_hz: float = 2.0) -> LoopReport:
    """Margins, poles, bandwidth and phase at phase_at_hz for one loop."""
    radius = loop.pole_radius()
    notes: list[str] = []
    if radius < 1.0 - MARGINAL_TOL:
        status = "stable"
    elif radius <= 1.0 + MARGINAL_TOL:
        status = "marginal"
    else:
        status = "unstable"
    stable = status == "stable"

    pcs = phase_crossings(loop)
    gcs = gain_crossings(loop)

    gm = gm_hz = lgm = lgm_hz = None
    if pcs:
        if stable:
            upper = [c for c in pcs if c.value_db > 0]
            lower = [c for c in pcs if c.value_db < 0]
            if upper:
                c = min(upper, key=lambda c: c.value_db)
                gm, gm_hz = c.value_db, c.freq_hz
            if lower:
                c = max(lower, key=lambda c: c.value_db)
                lgm, lgm_hz = c.value_db, c.freq_hz
                notes.append("conditionally stable: reducing the gain by "
                             f"{-c.value_db:.1f} dB destabilises the loop")
        else:
            c = min(pcs, key=lambda c: abs(c.value_db))
            gm, gm_hz = c.value_db, c.freq_hz
            notes.append("closed loop is not stable: the margins describe the nearest "
                         "phase/gain crossover, they are not margins of stability")
    else:
        notes.append("no phase crossover up to Nyquist: infinite gain margin")
    pm = pm_hz = None
    if gcs:
        # The critical crossover is the one nearest -1 in angle: the least phase change (lag if
        # positive, lead if negative) that puts the locus through -1.
        c = min(gcs, key=lambda c: abs(c.phase_deg))
        pm, pm_hz = c.phase_deg, c.freq_hz
        if stable and pm < 0:
            notes.append(f"phase margin is negative with a stable loop: a phase lead of {-pm:.0f} deg at "
                         f"{pm_hz:.2f} Hz destabilises (several gain crossovers)")
    else:
        notes.append("no gain crossover: |F_o| never equals 1 (phase margin undefined)")
    if len(pcs) > 1:
        notes.append(f"{len(pcs)} phase crossovers")
    if len(gcs) > 1:
        notes.append(f"{len(gcs)} gain crossovers")

    bw: float | None = None
    dc: float | None = None
    ph2: float | None = None
    if stable:
        bw, dc = closed_loop_bandwidth(loop)
        if bw is None:
            notes.append("|F_CL| stays within 3 dB of DC up to the Nyquist frequency")
        ph2 = closed_loop_phase(loop, phase_at_hz)
    return LoopReport(stable=stable, status=status, pole_radius=radius, gain_margin_db=gm,
                      gain_margin_hz=gm_hz, lower_gain_margin_db=lgm, lower_gain_margin_hz=lgm_hz,
                      phase_margin_deg=pm, phase_margin_hz=pm_hz, bandwidth_hz=bw, dc_gain=dc,
                      phase_2hz_deg=ph2, phase_crossings=pcs, gain_crossings=gcs, notes=notes)
