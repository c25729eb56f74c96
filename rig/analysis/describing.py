"""Coulomb-friction describing function on an inertial load and the transformed loop (memo §3.3).

Nonlinear block (memo Fig. 3.15): a torque T sin(wt) drives the inertia J against running
friction T_R sgn(w). Its describing function N is the fundamental of the resulting shaft angle
divided by the frictionless response T sin(wt)/(J (jw)^2); it depends on lambda = T_R/T only:

    N(lambda) = 1 - (4 lambda/pi) e^{-j phi},   cos(phi) = pi lambda / 2
              = 1 - 2 lambda^2 + j (4 lambda/pi) sqrt(1 - (pi lambda/2)^2)

valid while the motion does not stick: at each velocity reversal the drive T sin(phi) must
exceed the static friction T_S, i.e. lambda <= lambda_max = 1/sqrt((T_S/T_R)^2 + pi^2/4)
(0.537 for T_S = T_R, 0.498 for the memo's T_S/T_R = 1.25). Derivation in docs/analysis.md.

Linear part seen by the block: the torque fed back from the shaft angle,

    K(jw) = (kT/ra) D~(jw) H(jw) + ks + j f w,   D~ = L(z) D(z) at z = e^{jwT},
    H(jw) = (1 - e^{-jwT}) / (jwT)   (sampler + zero-order hold),

and harmonic balance J(jw)^2 theta = -K theta + friction gives 1 + N b~ = 0 with

    b~(jw) = -K(jw) / (J w^2)        (memo: b~ = -(kT/r) G~ / (J w^2), G~ = K / (kT/r)).

A limit cycle is predicted where b~(jw) = -1/N(lambda).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt
from scipy.optimize import brentq

from rig.analysis.model import Loop
from rig.errors import AnalysisError


def lambda_max(ts: float, tr: float) -> float:
    """Largest lambda = T_R/T with continuous (non-sticking) motion; T_S >= T_R assumed."""
    if tr <= 0:
        return 0.0
    sigma = max(ts / tr, 1.0)
    return 1.0 / math.sqrt(sigma * sigma + math.pi ** 2 / 4.0)


def friction_df(lam: npt.ArrayLike) -> npt.NDArray[np.complex128]:
    """N(lambda) for 0 <= lambda <= 2/pi (continuous-motion formula)."""
    lam_arr = np.asarray(lam, dtype=float)
    if np.any(lam_arr < 0) or np.any(lam_arr > 2 / math.pi + 1e-12):
        raise AnalysisError("describing function parameter lambda must be in [0, 2/pi]")
    c = math.pi * lam_arr / 2.0
    s = np.sqrt(np.clip(1.0 - c * c, 0.0, None))
    return np.asarray(1.0 - (4.0 * lam_arr / math.pi) * (c - 1j * s), dtype=complex)


def transformed_loop(loop: Loop, w: npt.ArrayLike) -> npt.NDArray[np.complex128]:
    """b~(jw) = -[(kT/ra) D~(jw) H(jw) + ks + j f w] / (J w^2), w in rad/s (> 0)."""
    ww = np.asarray(w, dtype=float)
    p = loop.plant
    T = loop.dt
    z = np.exp(1j * ww * T)
    hold = (1.0 - np.exp(-1j * ww * T)) / (1j * ww * T)
    k = p.kt_ra * loop.controller_response(z) * hold + p.ks + 1j * p.f * ww
    return np.asarray(-k / (p.J * ww * ww), dtype=complex)


@dataclass(frozen=True)
class LimitCycle:
    freq_hz: float
    lam: float  # T_R / T at the intersection
    torque_amplitude_Nm: float  # T = T_R / lambda, amplitude of the fundamental drive torque
    angle_amplitude_rad: float  # fundamental of the shaft angle
    velocity_amplitude_rad_s: float
    #: Loeb's criterion: "stable" (an oscillation that persists), "unstable" (an amplitude
    #: threshold: larger oscillations grow, smaller ones die out), "divergent" (unstable on
    #: both sides) or "undetermined".
    kind: str = "undetermined"


@dataclass(frozen=True)
class DFReport:
    ts: float
    tr: float
    lambda_max: float
    limit_cycles: list[LimitCycle] = field(default_factory=list)
    min_distance: float = math.inf  # closest approach of b~ to the -1/N locus (complex plane)
    min_distance_hz: float | None = None
    min_distance_lambda: float | None = None
    #: The closed b~ contour encircles -1 = -1/N(0), i.e. the continuous-time approximation says
    #: the linear loop is unstable (a cross-check of the z-domain poles). None: not evaluated.
    linear_point_enclosed: bool | None = None
    note: str = ""

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        if not math.isfinite(self.min_distance):
            d["min_distance"] = None
        return d


def _seg_intersect(p1: complex, p2: complex, q1: complex, q2: complex) -> tuple[float, float] | None:
    """Parameters (t, u) in [0, 1]^2 where segment p1p2 meets q1q2, or None."""
    r = p2 - p1
    s = q2 - q1
    den = r.real * s.imag - r.imag * s.real
    if den == 0.0:
        return None
    qp = q1 - p1
    t = (qp.real * s.imag - qp.imag * s.real) / den
    u = (qp.real * r.imag - qp.imag * r.real) / den
    if 0.0 <= t <= 1.0 and 0.0 <= u <= 1.0:
        return t, u
    return None


def df_locus(ts: float, tr: float,
             n: int = 400) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.complex128]]:
    """(lambda, -1/N(lambda)) for lambda in [0, lambda_max]."""
    lam = np.linspace(0.0, lambda_max(ts, tr), n)
    return lam, -1.0 / friction_df(lam)


def analyse_df(loop: Loop, f_lo_hz: float = 0.05, n_freq: int = 6000, n_lambda: int = 400) -> DFReport:
    """Intersections of b~(jw) (w up to Nyquist) with -1/N(lambda), lambda in [0, lambda_max]."""
    p = loop.plant
    lmax = lambda_max(p.Ts, p.Tr)
    if p.Tr == 0.0:
        return DFReport(p.Ts, p.Tr, 0.0, note="T_R = 0: no Coulomb friction, nothing to analyse")
    wn = math.pi / loop.dt
    w = np.geomspace(2 * math.pi * f_lo_hz, wn, n_freq)
    b = transformed_loop(loop, w)
    lam, q = df_locus(p.Ts, p.Tr, n_lambda)

    # closest approach (coarse, over the grids)
    dist = np.abs(b[:, None] - q[None, :])
    i, j = np.unravel_index(int(np.argmin(dist)), dist.shape)

    contour = nyquist_contour(loop)
    enclosed_lin: bool | None = None
    if contour is not None:
        enclosed_lin = bool(winding_numbers(contour, [-1.0])[0] != 0)
    found: list[LimitCycle] = []
    # Candidate segment pairs: bounding boxes overlap (vectorised prefilter).
    qre0, qre1 = np.minimum(q.real[:-1], q.real[1:]), np.maximum(q.real[:-1], q.real[1:])
    qim0, qim1 = np.minimum(q.imag[:-1], q.imag[1:]), np.maximum(q.imag[:-1], q.imag[1:])
    bre0, bre1 = np.minimum(b.real[:-1], b.real[1:]), np.maximum(b.real[:-1], b.real[1:])
    bim0, bim1 = np.minimum(b.imag[:-1], b.imag[1:]), np.maximum(b.imag[:-1], b.imag[1:])
    qbox = (q.real.min(), q.real.max(), q.imag.min(), q.imag.max())
    cand_b = np.nonzero((bre1 >= qbox[0]) & (bre0 <= qbox[1]) & (bim1 >= qbox[2]) & (bim0 <= qbox[3]))[0]
    for bi in cand_b:
        hit = np.nonzero((qre1 >= bre0[bi]) & (qre0 <= bre1[bi]) & (qim1 >= bim0[bi]) & (qim0 <= bim1[bi]))[0]
        for qj in hit:
            tu = _seg_intersect(complex(b[bi]), complex(b[bi + 1]), complex(q[qj]), complex(q[qj + 1]))
            if tu is None:
                continue
            t, u = tu
            lam0 = float(lam[qj] + u * (lam[qj + 1] - lam[qj]))
            w0 = float(w[bi] * (w[bi + 1] / w[bi]) ** t)
            w0, lam0 = _polish(loop, w0, lam0, float(w[bi]), float(w[bi + 1]), lmax)
            found.append(_cycle(loop, w0, lam0, contour, lmax))
    # de-duplicate (a crossing at a grid vertex can be found twice)
    uniq: list[LimitCycle] = []
    for c in sorted(found, key=lambda c: c.freq_hz):
        if not any(abs(c.freq_hz - u.freq_hz) < 1e-6 * c.freq_hz and abs(c.lam - u.lam) < 1e-6 for u in uniq):
            uniq.append(c)
    note = ("no intersection: no predicted limit cycle" if not uniq else
            f"{len(uniq)} intersection(s): limit cycle predicted (describing-function approximation)")
    return DFReport(p.Ts, p.Tr, lmax, uniq, float(dist[i, j]), float(w[i] / (2 * math.pi)), float(lam[j]),
                    enclosed_lin, note)


def _polish(loop: Loop, w0: float, lam0: float, wlo: float, whi: float, lmax: float) -> tuple[float, float]:
    """Refine an intersection: find w where arg/|.| of -1/b~ matches N on the DF curve."""

    def n_of(x: float) -> complex:
        return complex(-1.0 / transformed_loop(loop, np.array([x]))[0])

    # Along w the required N_req(w) = -1/b~(w); on the DF curve Re N = 1 - 2 lam^2 fixes lam,
    # and the residual is Im N_req - Im N(lam).
    def resid(x: float) -> float:
        nr = n_of(x)
        lam2 = (1.0 - nr.real) / 2.0
        lam = math.sqrt(max(lam2, 0.0))
        lam = min(lam, 2 / math.pi)
        return nr.imag - float(friction_df(np.array([lam]))[0].imag)

    try:
        ra, rb = resid(wlo), resid(whi)
        if ra * rb < 0:
            w0 = float(brentq(resid, wlo, whi, xtol=1e-12))
            nr = n_of(w0)
            lam0 = min(math.sqrt(max((1.0 - nr.real) / 2.0, 0.0)), lmax)
    except (ValueError, ZeroDivisionError):
        pass
    return w0, lam0


def _b_of_s(loop: Loop, s: npt.NDArray[np.complex128]) -> npt.NDArray[np.complex128]:
    """b~ continued to complex s: K(s) / (J s^2) (equals -K/(J w^2) at s = jw)."""
    p = loop.plant
    T = loop.dt
    hold = (1.0 - np.exp(-s * T)) / (s * T)
    k = p.kt_ra * loop.controller_response(np.exp(s * T)) * hold + p.ks + p.f * s
    return np.asarray(k / (p.J * s * s), dtype=complex)


def nyquist_contour(loop: Loop, n: int = 20000) -> npt.NDArray[np.complex128] | None:
    """b~ along the closed Nyquist contour (j axis, indented right of the poles at s = 0).

    None when D(z) itself has poles outside the unit circle (open-loop unstable b~: the
    encirclement count alone would not decide stability).
    """
    if loop.c_den.size > 1 and np.any(np.abs(np.roots(loop.c_den)) >= 1.0):
        return None
    wn = math.pi / loop.dt
    eps = wn * 1e-6
    w = np.geomspace(eps, 40 * wn, n)
    upper = _b_of_s(loop, np.asarray(1j * w, dtype=complex))
    theta = np.linspace(-math.pi / 2, math.pi / 2, 4001)
    arc = _b_of_s(loop, np.asarray(eps * np.exp(1j * theta), dtype=complex))
    return np.concatenate([np.conj(upper[::-1]), arc, upper])


def winding_numbers(contour: npt.NDArray[np.complex128], points: npt.ArrayLike) -> npt.NDArray[np.int_]:
    """Counter-clockwise winding number of the closed contour around each point."""
    pts = np.atleast_1d(np.asarray(points, dtype=complex))
    out = np.empty(pts.size, dtype=int)
    closed = np.append(contour, contour[0])
    for i, pt in enumerate(pts):
        ang = np.angle(closed - pt)
        d = np.diff(ang)
        d = (d + math.pi) % (2 * math.pi) - math.pi
        out[i] = int(round(float(d.sum()) / (2 * math.pi)))
    return out


def _cycle(loop: Loop, w0: float, lam0: float, contour: npt.NDArray[np.complex128] | None,
           lmax: float) -> LimitCycle:
    p = loop.plant
    torque = p.Tr / lam0 if lam0 > 0 else math.inf
    n = complex(friction_df(np.array([lam0]))[0])
    ang = abs(n) * torque / (p.J * w0 * w0)
    kind = "undetermined"
    if contour is not None:
        d = 0.02 * lmax
        lo, hi = max(lam0 - d, 0.0), min(lam0 + d, lmax)
        if lo < lam0 < hi:
            # Larger amplitude = smaller lambda. Loeb: the cycle is stable when a larger
            # oscillation lies in the stable (unencircled) region and a smaller one does not.
            # Only local: -1/N is complex, so far from the positive-frequency branch of b~ the
            # winding number is not a stability test (see docs/analysis.md).
            big, small = winding_numbers(contour, -1.0 / friction_df(np.array([lo, hi])))
            if big == 0 and small != 0:
                kind = "stable"
            elif big != 0 and small == 0:
                kind = "unstable"
            elif big != 0 and small != 0:
                kind = "divergent"  # unstable on both sides: the DF predicts growth, not a cycle
    return LimitCycle(w0 / (2 * math.pi), lam0, torque, ang, ang * w0, kind)
