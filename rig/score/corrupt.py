"""Corrupted cycles (docs/faults.md, "Scoring corrupted cycles"): truth or feedback values that no
plant can produce are counted, named and bridged, never scored as they are.

A forged or bit-flipped Truth frame can carry any float (a random-ID flood once produced
R_w = 6.4e23). A cycle is *corrupted* when a value is present but not finite, or beyond what the
emulated motor can physically do at the DBC's largest voltage (docs/reference.md §1: the no-load
speed (kT/ra) V / f is 1648 rad/s at 200 V with the nominal f; the largest acceleration
(kT/ra) V / J is 15000 rad/s² at 200 V and the smallest J of the memo's range). Corrupted samples
are replaced by linear interpolation between the nearest good neighbours, so the score covers the
good cycles only; the scenario's ``[acceptance] corrupted`` says whether any corrupted cycle fails
the channel ("fail", the default) or is only reported ("exclude").
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]

W_PHYS_MAX_RAD_S = 2000.0  # above the no-load speed at 200 V (1648 rad/s)
A_PHYS_MAX_RAD_S2 = 1.0e5  # above (kT/ra) 200 V / J for J >= 3e-4 kg m² (a tenth of the memo's range)


def bad_values(x: FloatArray, limit: float) -> BoolArray:
    """Present (not NaN) values that are infinite or beyond +-limit."""
    with np.errstate(invalid="ignore"):
        return np.asarray(~np.isnan(x) & ~(np.abs(x) <= limit), dtype=np.bool_)


def truth_mask(w: FloatArray, a: FloatArray) -> BoolArray:
    """Cycles whose truth frame was there (w or a not NaN) but is corrupted."""
    present = ~(np.isnan(w) & np.isnan(a))
    incomplete = present & (np.isnan(w) | np.isnan(a))
    return np.asarray(incomplete | bad_values(w, W_PHYS_MAX_RAD_S) | bad_values(a, A_PHYS_MAX_RAD_S2),
                      dtype=np.bool_)


def bridge(x: FloatArray, bad: BoolArray) -> FloatArray:
    """x with the bad samples replaced by linear interpolation between the good ones (0 if none)."""
    out = np.array(x, dtype=np.float64)
    if not bad.any():
        return out
    good = ~bad
    if not good.any():
        out[:] = 0.0
        return out
    idx = np.arange(out.size)
    out[bad] = np.interp(idx[bad], idx[good], out[good])
    return out


def describe(cycles: list[int], limit: int = 5) -> str:
    """ "3 corrupted cycles (17, 18, 40)": cycle numbers are SYNC cycles k = 1, 2, ..."""
    shown = ", ".join(str(c) for c in cycles[:limit]) + (", ..." if len(cycles) > limit else "")
    return f"{len(cycles)} corrupted cycle{'s' if len(cycles) != 1 else ''} ({shown})"
