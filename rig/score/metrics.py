"""Tracking measures of docs/reference.md §4 (memo §2.4): R_w, R_wdot and the average delay l dt.

For a response w(k dt) and a reference w_r(k dt), k = 0 .. N-1:

    S_w(j) = sum_k ( w(k) - w_r(k - j) )^2        w_r = 0 outside the profile (k - j < 0 or past its end)
    l      = argmin_{0 <= j <= j_max} S_w(j)      (the first minimum on ties)
    R_w    = sqrt(S_w(l)/N) / sqrt(sum_k w_r(k)^2 / N)
    R_wdot = the same with accelerations, at the same l
    delay  = l dt

N is the longer of the two records; the shorter one is padded with zeros (a response that has
stopped being recorded counts as zero, like the reference after its end). j_max defaults to
MAX_SHIFT_S = 0.5 s: eight times the 60 ms bound, so a real minimum is found, while a wildly
wrong response cannot "explain" itself by a shift of seconds. ``Score.at_limit`` flags l = j_max.
A reference of zero energy gives R = nan (nothing to track); nan never passes Bounds.

Which samples of the response are scored (the plant's instantaneous velocity, or its interval
average as the memo's sampled data has it) is the scenario's ``[acceptance] velocity``
(``scored_signals``), and so is the reference acceleration it is compared with
(``scored_reference_accel``). docs/scoring.md explains the choices, the encoder fallback and the memo's table.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from numpy.lib.stride_tricks import sliding_window_view

FloatArray = npt.NDArray[np.float64]

MAX_SHIFT_S = 0.5


@dataclass(frozen=True)
class Score:
    R_w: float
    R_wdot: float
    delay_s: float
    l: int
    N: int
    at_limit: bool = False  # l hit the maximum shift: the true optimum may lie beyond


def _pad(x: FloatArray, n: int) -> FloatArray:
    out = np.zeros(n, dtype=np.float64)
    out[: x.size] = x
    return out


def _shifted_sse(x: FloatArray, ref: FloatArray, j_max: int) -> FloatArray:
    """S(j) for j = 0..j_max: sum_k (x[k] - ref[k - j])^2, ref = 0 for k - j < 0."""
    n = x.size
    r = np.concatenate([np.zeros(j_max), ref])  # r[k + j_max - j] = ref[k - j]
    win = sliding_window_view(r, n)[::-1]  # row j starts at j_max - j
    return np.asarray(((x[None, :] - win) ** 2).sum(axis=1), dtype=np.float64)


def _ratio(sse: float, ref: FloatArray, n: int) -> float:
    den = float(np.sum(ref**2))
    if den == 0.0:
        return math.nan
    return math.sqrt(sse / n) / math.sqrt(den / n)


def score(w: npt.ArrayLike, w_ref: npt.ArrayLike, wdot: npt.ArrayLike, wdot_ref: npt.ArrayLike,
          dt_s: float, max_shift_s: float = MAX_SHIFT_S) -> Score:
    """Score (docs/reference.md §4) of a response (w, wdot) against a reference (w_ref, wdot_ref), at dt_s."""
    wa = np.asarray(w, dtype=np.float64).ravel()
    ra = np.asarray(w_ref, dtype=np.float64).ravel()
    da = np.asarray(wdot, dtype=np.float64).ravel()
    rda = np.asarray(wdot_ref, dtype=np.float64).ravel()
    if wa.size != da.size or ra.size != rda.size:
        raise ValueError("w/wdot and w_ref/wdot_ref must have matching lengths")
    if dt_s <= 0.0 or not math.isfinite(dt_s):
        raise ValueError("dt_s must be > 0")
    n = max(wa.size, ra.size)
    if n == 0:
        raise ValueError("empty signals")
    wa, ra, da, rda = (_pad(x, n) for x in (wa, ra, da, rda))
    j_max = max(0, min(n - 1, int(round(max_shift_s / dt_s))))
    s_w = _shifted_sse(wa, ra, j_max)
    l_idx = int(np.argmin(s_w))
    s_wdot = _shifted_sse(da, rda, j_max)[l_idx]
    return Score(R_w=_ratio(float(s_w[l_idx]), ra, n), R_wdot=_ratio(float(s_wdot), rda, n),
                 delay_s=l_idx * dt_s, l=l_idx, N=n, at_limit=(l_idx == j_max and j_max > 0))


VELOCITY_CONVENTIONS = ("instant", "interval")
DEFAULT_VELOCITY = "interval"  # the memo's sampled-data view: docs/scoring.md "Which velocity"


def scored_signals(w: npt.ArrayLike, wdot: npt.ArrayLike, dt_s: float,
                   velocity: str = DEFAULT_VELOCITY) -> tuple[FloatArray, FloatArray]:
    """The velocity and acceleration a score compares with the reference, from the plant's truth
    samples w(t_k), wdot(t_k-) (last axis = k), by convention ([acceptance] velocity):

    * "instant": w(t_k) and wdot(t_k-) as they are;
    * "interval": the interval average over [t_k-1, t_k], w_i(k) = (w(k) + w(k-1)) / 2 (the trapezoid
      rule, which matches (theta(t_k) - theta(t_k-1)) / dt to 1e-3 in every memo score,
      docs/scoring.md), and its simple difference wdot_i(k) = (w_i(k) - w_i(k-1)) / dt: the memo's
      differencing of sampled position, twice. Sample -1 repeats sample 0.
    """
    wa = np.asarray(w, dtype=np.float64)
    da = np.asarray(wdot, dtype=np.float64)
    if velocity == "instant":
        return wa, da
    if velocity != "interval":
        raise ValueError(f"velocity must be one of {VELOCITY_CONVENTIONS} (got {velocity!r})")
    if wa.shape[-1] == 0:
        return wa, da
    wi = (wa + np.concatenate([wa[..., :1], wa[..., :-1]], axis=-1)) / 2.0
    ai = (wi - np.concatenate([wi[..., :1], wi[..., :-1]], axis=-1)) / dt_s
    return np.asarray(wi, dtype=np.float64), np.asarray(ai, dtype=np.float64)


def scored_reference_accel(w_ref: npt.ArrayLike, wdot_ref: npt.ArrayLike, dt_s: float,
                           velocity: str = DEFAULT_VELOCITY) -> FloatArray:
    """The reference acceleration a score compares with, by the same convention as scored_signals
    (last axis = k):

    * "instant": the profile's own wdot_r(t_k), as it is;
    * "interval": the simple difference of the sampled reference velocity, (w_r(k) - w_r(k-1)) / dt,
      i.e. the second difference of the reference position that the controller integrates
      rectangularly, as the response's wdot_i is the second difference of the motor angle (memo §3.2;
      docs/scoring.md "Which velocity"). Sample -1 repeats sample 0, so wdot(0) = 0.
    """
    ra = np.asarray(w_ref, dtype=np.float64)
    if velocity == "instant":
        return np.asarray(wdot_ref, dtype=np.float64)
    if velocity != "interval":
        raise ValueError(f"velocity must be one of {VELOCITY_CONVENTIONS} (got {velocity!r})")
    if ra.shape[-1] == 0:
        return ra
    return np.asarray((ra - np.concatenate([ra[..., :1], ra[..., :-1]], axis=-1)) / dt_s, dtype=np.float64)


def encoder_velocity(counts: npt.ArrayLike, counts_per_rev: int, dt_s: float,
                     counts0: int | None = None) -> FloatArray:
    """Velocity from encoder counts by simple differencing, as the controller does (docs/reference.md §2).

    w(k) = (counts(k) - counts(k-1)) 2 pi / cpr / dt, with counts(-1) = counts0 (default counts(0),
    so w(0) = 0). Counts are unwrapped integers. It estimates the velocity at t_k - dt/2.
    """
    c = np.asarray(counts, dtype=np.int64).ravel()
    if c.size == 0:
        return np.zeros(0)
    prev = np.concatenate([[c[0] if counts0 is None else counts0], c[:-1]])
    return np.asarray((c - prev) * (2.0 * math.pi / counts_per_rev) / dt_s, dtype=np.float64)


def differentiate(w: npt.ArrayLike, dt_s: float) -> FloatArray:
    """Acceleration from a sampled velocity by centred differencing, (w(k+1) - w(k-1)) / 2dt.

    Centred so that it sits on the same time base as ``w`` (a backward difference would add half a
    sample of lag that the shared l could not remove); one-sided at the ends.
    """
    wa = np.asarray(w, dtype=np.float64).ravel()
    if wa.size < 2:
        return np.zeros_like(wa)
    return np.asarray(np.gradient(wa, dt_s), dtype=np.float64)


def score_from_encoder(counts: npt.ArrayLike, counts_per_rev: int, w_ref: npt.ArrayLike,
                       wdot_ref: npt.ArrayLike, dt_s: float, max_shift_s: float = MAX_SHIFT_S,
                       counts0: int | None = None) -> Score:
    """Fallback when plant truth is absent (a real drive): w and wdot from the encoder alone.

    The encoder velocity lags the true one by dt/2 and carries quantisation noise of one count per
    sample (2 pi / 600 / 0.02 = 0.52 rad/s); its derivative amplifies that to ~26 rad/s^2, so R_wdot
    from the encoder is noise-dominated for low-amplitude references (docs/scoring.md).
    """
    w = encoder_velocity(counts, counts_per_rev, dt_s, counts0)
    return score(w, w_ref, differentiate(w, dt_s), wdot_ref, dt_s, max_shift_s)


__all__ = ["DEFAULT_VELOCITY", "MAX_SHIFT_S", "VELOCITY_CONVENTIONS", "Score", "differentiate",
           "encoder_velocity", "score", "score_from_encoder", "scored_reference_accel", "scored_signals"]
