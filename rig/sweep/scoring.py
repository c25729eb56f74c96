"""rig.score.metrics.score for many equal-length channels at once, value for value the same.

The same numpy operations as metrics.score/_shifted_sse, with a leading batch axis: every sum is
still a reduction over one contiguous row of the same length (numpy's pairwise summation per row),
so each Score equals score() on that channel alone (tests/unit/test_sweep_kernel.py checks ==).
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt
from numpy.lib.stride_tricks import sliding_window_view

from rig.score.metrics import MAX_SHIFT_S, Score

FloatArray = npt.NDArray[np.float64]


def _shifted_sse(x: FloatArray, ref: FloatArray, j_max: int) -> FloatArray:
    """[M, j_max + 1]: row m is metrics._shifted_sse(x[m], ref[m], j_max)."""
    m, n = x.shape
    r = np.concatenate([np.zeros((m, j_max)), ref], axis=1)
    win = sliding_window_view(r, n, axis=1)[:, ::-1]  # [M, j_max + 1, n]
    return np.asarray(((x[:, None, :] - win) ** 2).sum(axis=2), dtype=np.float64)


def _ratio(sse: float, den: float, n: int) -> float:
    if den == 0.0:
        return math.nan
    return math.sqrt(sse / n) / math.sqrt(den / n)


def score_many(w: FloatArray, w_ref: FloatArray, wdot: FloatArray, wdot_ref: FloatArray, dt_s: float,
               max_shift_s: float = MAX_SHIFT_S) -> list[Score]:
    """Scores of M channels, arrays [M, N] (responses and references of the same length N)."""
    wa, ra, da, rda = (np.ascontiguousarray(a, dtype=np.float64) for a in (w, w_ref, wdot, wdot_ref))
    m, n = wa.shape
    if n == 0:
        raise ValueError("empty signals")
    j_max = max(0, min(n - 1, int(round(max_shift_s / dt_s))))
    s_w = _shifted_sse(wa, ra, j_max)
    s_d = _shifted_sse(da, rda, j_max)
    den_w = (ra**2).sum(axis=1)
    den_d = (rda**2).sum(axis=1)
    out = []
    for i in range(m):
        li = int(np.argmin(s_w[i]))
        out.append(Score(R_w=_ratio(float(s_w[i, li]), float(den_w[i]), n),
                         R_wdot=_ratio(float(s_d[i, li]), float(den_d[i]), n),
                         delay_s=li * dt_s, l=li, N=n, at_limit=(li == j_max and j_max > 0)))
    return out
